"""The one ``main()`` of every node of this project (agent, topology manager, recorder): the node kit's
stop path.

:func:`run_node_main` does, in this order:

1. install a :class:`~consensus_agent.stopping.StopLatch` (SIGINT/SIGTERM only set a flag);
2. ``rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)``: rclpy's own handlers
   stay off, so no signal ever shuts the context down under a running executor (with them on, a
   SIGINT once made ``sub.handle.take_message`` raise ``RuntimeError: Unable to convert call argument
   '0' to Python object`` from inside ``executor.spin()``, and the agent exited 1 instead of 0);
3. build the node (``make_node()``), then enter its optional ``session`` (the recorder opens its bag
   there and closes it inside that ``with`` block);
4. :func:`spin_until_stopped`: ``executor.spin_once(timeout_sec=0.1)`` until the latch is set, the
   node reports a ``failure``, or the context is not ok -- a signal is seen between two
   ``spin_once`` calls, never inside one;
5. leave the session (the recorder: drain what is queued unless the signal was repeated, close the
   bag, log its summary), destroy the node, ``rclpy.try_shutdown()``.

A stop that hangs leaves where it hung in the process's log (stderr): the stacks of every thread are
written (:mod:`faulthandler`) when the shutdown after the session takes longer than
``shutdown_dump_after`` (:data:`SHUTDOWN_DUMP_AFTER`), and whenever the process gets
:data:`~consensus_agent.stopping.STACK_DUMP_SIGNAL` (the launcher sends it before SIGKILL). Both only
write; the process goes on.

Profiling (issue 11: where one sample's time goes, in a real process layout): with the environment
variable ``CONSENSUS_PROFILE`` naming a directory, the spin loop runs under :mod:`cProfile` with the
spinning thread's CPU clock (:func:`time.thread_time`, so a loaded machine's waiting is not counted) and
its statistics are written to ``<dir>/<prog>-<pid>.prof`` when it ends (``python -m pstats`` reads them),
beside ``<prog>-<pid>.cpu.json``: the CPU seconds of the whole process and of the spinning thread over the
spin loop (the difference is the middleware's own threads). ``scripts/benchmark.py --profile DIR`` sets
it for every node of a case.

Exit codes: 0 clean stop (signal, or the context shut down); 1 run-time failure (one of
``failures`` raised, ``failure(node)`` reported something, or a ConsensusError after the node was
built, or an OSError while spinning); 2 bad input (rcl rejecting the command line, or a ConsensusError /
OSError while building the node or entering its session). Errors are printed as one line, never a traceback.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import sys
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from typing import Any, TypeVar

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .stopping import STACK_DUMP_SIGNAL, StopLatch

__all__ = ["EXECUTORS", "SPIN_PERIOD", "SHUTDOWN_DUMP_AFTER", "make_executor", "spin_until_stopped", "run_node_main"]

#: executor kinds: rclpy's SingleThreadedExecutor, or rclpy.experimental.EventsExecutor
EXECUTORS = ("single", "events")

#: s: the longest spin_once wait, i.e. the worst-case delay between a signal and the start of the stop
SPIN_PERIOD = 0.1

#: s: a shutdown (executor, nodes, rclpy) still running this long after the session ended writes every
#: thread's stack to stderr; below the launcher's SIGINT deadline (10 s), so it comes before SIGTERM
SHUTDOWN_DUMP_AFTER = 5.0

N = TypeVar("N", bound=Node)


def make_executor(kind: str, context: Context) -> Executor:
    """The executor of ``kind`` (one of :data:`EXECUTORS`) on ``context``.

    Raises
    ------
    ConfigError
        An unknown kind.
    """
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    if kind == "events":
        from rclpy.experimental import EventsExecutor  # noqa: PLC0415

        return EventsExecutor(context=context)
    from consensus_core.errors import ConfigError  # noqa: PLC0415

    raise ConfigError(f"expected executor one of {list(EXECUTORS)}, found {kind!r}", source="executor")


def spin_until_stopped(executor: Executor, stop: StopLatch, *, until: Callable[[], Any] = lambda: None,
                       context: Context | None = None, period: float = SPIN_PERIOD) -> None:
    """``executor.spin_once(timeout_sec=period)`` until ``stop.requested``, ``until()`` is truthy, or
    ``context`` (default: the executor's) is not ok. Exceptions of callbacks propagate (``spin_once``
    re-raises them); ExternalShutdownException (the context was shut down from elsewhere) is a stop."""
    context = executor.context if context is None else context
    try:
        while not stop.requested and not until() and context.ok():
            executor.spin_once(timeout_sec=period)
    except ExternalShutdownException:
        return


@contextlib.contextmanager
def _profiled(prog: str):
    """The spin loop under cProfile when ``CONSENSUS_PROFILE`` names a directory (see the module docstring)."""
    where = os.environ.get("CONSENSUS_PROFILE")
    if not where:
        yield
        return
    import cProfile  # noqa: PLC0415
    import json  # noqa: PLC0415
    import time  # noqa: PLC0415

    prof = cProfile.Profile(time.thread_time)
    process0, thread0 = time.process_time(), time.thread_time()
    prof.enable()
    try:
        yield
    finally:
        prof.disable()
        cpu = {"process_cpu_s": time.process_time() - process0, "spin_thread_cpu_s": time.thread_time() - thread0}
        try:
            os.makedirs(where, exist_ok=True)
            base = os.path.join(where, f"{prog}-{os.getpid()}")
            prof.dump_stats(base + ".prof")
            with open(base + ".cpu.json", "w", encoding="utf-8") as f:
                json.dump(cpu, f)
        except OSError as exc:
            print(f"{prog}: CONSENSUS_PROFILE: could not write the profile to {where!r}: {exc}", file=sys.stderr)


def run_node_main(prog: str, make_node: Callable[[], N], argv: Sequence[str], *,
                  failures: tuple[type[BaseException], ...] = (),
                  session: Callable[[N, Executor, StopLatch], AbstractContextManager[Any]] | None = None,
                  failure: Callable[[N], str | None] | None = None, executor: str = "single",
                  shutdown_dump_after: float = SHUTDOWN_DUMP_AFTER) -> int:
    """Run one node until it is stopped (see the module docstring); returns the process exit code.

    Parameters
    ----------
    prog
        The prefix of every error line (``prog: message``).
    make_node
        Builds the node (after ``rclpy.init``); a ConsensusError here is bad input (exit 2).
    argv
        The command line (``sys.argv``), passed to ``rclpy.init``.
    failures
        Exception types that are run-time failures (exit 1) wherever they are raised, e.g. a diverged
        simulation or a discovery timeout.
    session
        ``session(node, executor, stop)``: a context manager around the spin loop, for a node that owns
        a resource (the recorder's bag). Errors while entering it count as building the node (exit 2);
        its exit runs before the node is destroyed, also after a failure.
    failure
        ``failure(node)``: a reason the node wants to stop with exit 1 (None: keep spinning), polled
        between ``spin_once`` calls and once more after the session ended.
    executor
        One of :data:`EXECUTORS`. ``make_node`` may also return a list of nodes (the agent host:
        several agents in one process), all spun by the one executor and destroyed at the end.
    shutdown_dump_after
        Seconds the shutdown after the session may take before every thread's stack is written to
        stderr (the process goes on).
    """
    from consensus_core.errors import ConsensusError  # noqa: PLC0415

    from . import params  # noqa: PLC0415

    argv = list(argv)
    kind = executor
    _dump_stacks_on(STACK_DUMP_SIGNAL)
    with StopLatch() as stop:
        try:
            rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        except Exception as exc:  # noqa: BLE001 - rcl rejects malformed --ros-args with a bare RCLError
            print(params.describe_error(prog, exc), file=sys.stderr)
            return 2
        node: N | None = None
        built = False
        executor: Executor | None = None
        rc = 0
        try:
            with contextlib.ExitStack() as stack:
                node = make_node()
                nodes = list(node) if isinstance(node, (list, tuple)) else [node]
                for n in nodes:
                    stack.callback(n.destroy_node)
                executor_ = make_executor(kind, nodes[0].context)
                stack.callback(executor_.shutdown, timeout_sec=1.0)
                # runs after the session's exit, before the executor and the nodes go down
                stack.callback(_watch_shutdown, shutdown_dump_after)
                for n in nodes:
                    executor_.add_node(n)
                executor = executor_
                if session is not None:
                    stack.enter_context(session(node, executor, stop))
                built = True
                with _profiled(prog):
                    spin_until_stopped(executor, stop, until=(lambda: failure(node)) if failure else (lambda: None))
            reason = failure(node) if failure is not None and node is not None else None
            if reason:
                print(params.describe_error(prog, RuntimeError(reason)), file=sys.stderr)
                rc = 1
        except (KeyboardInterrupt, ExternalShutdownException):
            rc = 0          # only if a signal came before the latch was installed, or from elsewhere
        except failures as exc:
            print(params.describe_error(prog, exc), file=sys.stderr)
            rc = 1
        except (ConsensusError, OSError) as exc:
            # before the spin: bad input (config, parameters, design, an output path); after: a failure
            print(params.describe_error(prog, exc, None if node else params.config_arg(argv)), file=sys.stderr)
            rc = 1 if built else 2
        finally:
            rclpy.try_shutdown()
            faulthandler.cancel_dump_traceback_later()
        return rc


def _dump_stacks_on(sig: int) -> None:
    """Every thread's stack to stderr on ``sig`` (the process goes on); only from the main thread."""
    try:
        faulthandler.register(sig, file=sys.stderr, all_threads=True)
    except (ValueError, RuntimeError, AttributeError, OSError):   # not the main thread, no such signal,
        pass                                                       # or stderr is not a file (embedded use)


def _watch_shutdown(after: float) -> None:
    """Every thread's stack to stderr if the shutdown that starts now is not over in ``after`` s."""
    try:
        faulthandler.dump_traceback_later(after, repeat=False, file=sys.stderr)
    except (ValueError, RuntimeError, OSError):   # stderr is not a file (embedded use)
        pass
