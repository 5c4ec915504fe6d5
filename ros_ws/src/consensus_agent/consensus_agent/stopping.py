"""The one way every process of this project learns that it should stop: SIGINT/SIGTERM set a flag.

ROS-free (no rclpy import): the node mains, the recorder, the launcher and the in-process runner all
use :class:`StopLatch`. A signal never raises inside the program (no exception can tear a bag write
or leave the middleware half shut down, the race rclpy's own handler has with a ``take`` in
progress); the loop that waits checks :attr:`StopLatch.requested` between short waits and then stops
in order. A second signal calls ``on_repeat`` (e.g. "hurry: skip the rest of this wait").

Usage::

    with StopLatch() as stop:
        while not stop.requested:
            executor.spin_once(timeout_sec=0.1)
    sys.exit(stop.exit_code if stop.requested else 0)

Only the main thread can install signal handlers; in another thread the latch is inert (never set by
a signal) and :meth:`request` can still set it.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from typing import Any

__all__ = ["StopLatch", "EXIT_SIGINT", "EXIT_SIGTERM", "STOP_SIGNALS", "STACK_DUMP_SIGNAL"]

#: exit status of a process stopped by SIGINT (128 + 2) and by SIGTERM (128 + 15)
EXIT_SIGINT = 130
EXIT_SIGTERM = 143
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: makes a node write the stack of every thread to its log (stderr) and go on: faulthandler, installed by
#: :func:`consensus_agent.spinning.run_node_main`; the launcher sends it before SIGKILL
STACK_DUMP_SIGNAL = signal.SIGUSR1


class StopLatch:
    """Records SIGINT/SIGTERM instead of raising; a context manager that restores the old handlers.

    Parameters
    ----------
    on_repeat
        Called (from the signal handler: keep it to setting flags) on every signal after the first.
    signals
        The signals to latch (default SIGINT and SIGTERM).
    """

    def __init__(self, *, on_repeat: Callable[[], None] | None = None,
                 signals: tuple[int, ...] = STOP_SIGNALS) -> None:
        self.on_repeat = on_repeat
        self.signals_latched = tuple(signals)
        self.received: list[int] = []
        self._requested = False
        self._old: dict[int, Any] = {}

    # ------------------------------------------------------------------ handlers
    def install(self) -> StopLatch:
        """Install the handlers (main thread only; elsewhere a no-op). Idempotent."""
        if self._old or threading.current_thread() is not threading.main_thread():
            return self
        for s in self.signals_latched:
            self._old[s] = signal.signal(s, self._handle)
        return self

    def restore(self) -> None:
        """Put the previous handlers back."""
        for s, h in self._old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        self._old = {}

    def __enter__(self) -> StopLatch:
        return self.install()

    def __exit__(self, *exc: object) -> None:
        self.restore()

    def _handle(self, signum: int, frame: Any) -> None:
        self.received.append(signum)
        first = not self._requested
        self._requested = True
        if not first and self.on_repeat is not None:
            self.on_repeat()

    # ------------------------------------------------------------------ state
    def request(self) -> None:
        """Ask for a stop from code (as if a signal had come, without a signal number)."""
        self._requested = True

    @property
    def requested(self) -> bool:
        """A stop was asked for (signal or :meth:`request`)."""
        return self._requested

    @property
    def repeated(self) -> bool:
        """More than one signal came (the user insists)."""
        return len(self.received) > 1

    @property
    def signum(self) -> int | None:
        """The first signal received, or None."""
        return self.received[0] if self.received else None

    @property
    def exit_code(self) -> int:
        """130 after SIGINT, 143 after SIGTERM (0 when no signal came)."""
        if self.signum == signal.SIGTERM:
            return EXIT_SIGTERM
        return EXIT_SIGINT if self.signum is not None else 0
