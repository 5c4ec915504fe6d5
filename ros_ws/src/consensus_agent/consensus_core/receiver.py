"""The receive path every reader of a raw topic shares: decode, check, order, count.

A :class:`Receiver` takes the bytes received on sender j's topic and either returns the decoded
message or says why it is refused, counting each refusal per (sender, reason) in :attr:`Receiver.dropped`:

1. decode with the message type's codec (:mod:`consensus_core.cdr`); bytes it refuses are ``malformed``;
2. check the content against what the reader knows (run id, sender, lengths, stamps: the ``check_*``
   functions of :mod:`consensus_core.wire`);
3. order it against what was received before (``duplicate``, ``stale`` by :func:`newer`, or the reader's
   own rule: a lockstep hold, a monitor's received-samples table).

The neighbour links of an agent, the run monitor and the progress book (:class:`consensus_core.progress.ProgressBook`)
each own one; what they do with an accepted message (buffers, holds, trajectories, flow control) stays
theirs. The reasons are :data:`consensus_core.wire.REJECT_REASONS` and
:data:`~consensus_core.wire.PROGRESS_REJECT_REASONS`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any, Generic, TypeVar

from .cdr import Codec

__all__ = ["Problem", "Receiver", "newer"]

M = TypeVar("M")
#: why a message is refused: ``(reason, detail)``
Problem = tuple[str, str]


def newer(k: int, newest: int, *, what: str = "sample", seen: str = "received") -> Problem | None:
    """``duplicate`` (k is the newest again) or ``stale`` (older than the newest: out of order), else None.

    ``what`` / ``seen`` name the item in the detail (a ``sample`` ``received``, a ``progress`` ``reported``)."""
    if k == newest:
        return "duplicate", f"{what} {k} {seen} twice"
    if k < newest:
        return "stale", f"{what} {k} older than the newest {seen}, {newest} (out of order)"
    return None


class Receiver(Generic[M]):
    """Decode, check and order the messages of some senders; count what is refused per (sender, reason).

    Parameters
    ----------
    codec
        The message type's codec (:data:`consensus_core.cdr.STATE`, ``EXCHANGE``, ``PROGRESS``).
    senders
        The senders' names by index: the keys of :attr:`dropped` are ``(senders[j], reason)``.
    check
        ``check(msg, j)``: why the decoded message on sender j's topic is refused, or None.
    """

    def __init__(self, codec: Codec, senders: Sequence[str], check: Callable[[M, int], Problem | None]) -> None:
        self.codec = codec
        self._senders = tuple(senders)
        self._check = check
        self.dropped: Counter = Counter()

    def sender(self, j: int) -> str:
        """Sender j's name."""
        return self._senders[j]

    def check(self, j: int, msg: M, order: Callable[[M], Problem | None] | None = None) -> Problem | None:
        """Why the decoded ``msg`` on sender j's topic is refused (the check, then ``order``), or None; not counted."""
        problem = self._check(msg, j)
        if problem is None and order is not None:
            problem = order(msg)
        return problem

    def take(self, j: int, raw: Any, order: Callable[[M], Problem | None] | None = None) -> tuple[M | None, Problem | None]:
        """The bytes received on sender j's topic: ``(msg, None)`` if accepted, else ``(None, (reason,
        detail))``, counted in :attr:`dropped`. ``order(msg)``: the reader's ordering rule, run after the
        check (see :func:`newer`)."""
        msg, problem = self.codec.or_reason(raw)
        if problem is None:
            problem = self.check(j, msg, order)
        if problem is not None:
            self.dropped[(self._senders[j], problem[0])] += 1
            return None, problem
        return msg, None

    def count(self, j: int, reason: str) -> None:
        """Count a refusal the reader decided itself (after :meth:`take` accepted the message)."""
        self.dropped[(self._senders[j], reason)] += 1

    def total(self, j: int) -> int:
        """Everything refused from sender j so far."""
        name = self._senders[j]
        return sum(n for (who, _), n in self.dropped.items() if who == name)

    def rejected(self, prefix: str = "") -> dict[str, dict[str, int]]:
        """Refused messages: sender -> ``prefix + reason`` -> count."""
        out: dict[str, dict[str, int]] = {}
        for (who, reason), n in sorted(self.dropped.items()):
            out.setdefault(who, {})[prefix + reason] = n
        return out
