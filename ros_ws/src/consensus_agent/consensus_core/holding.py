"""What a lockstep receiver does with one sender's samples: admit them in order, hold what comes early.

A lockstep agent o reads sample k of each in-neighbour i. The window (:mod:`consensus_core.progress`)
says i cannot be beyond k_o + W, but it says so from what i knows of o's progress, and a forged or
mistaken progress report can make i believe o is further than it is: i then publishes samples beyond
k_o + W that are real. Refusing them would lose them for good (a writer sends each sample once), and o
would stall waiting for one of them. So a sample is never refused for the window alone:

* a sample within the window whose predecessors are all here is *admitted* at once (the receiver's
  buffers, its newest sample);
* a sample beyond the window (``limit``, the newest sample the sender can have reached by the
  receiver's window reasoning), or after a gap, is *held* until the receiver reaches it (the limit
  grows with the receiver's own sample) and its predecessors are here, then admitted in order;
* a copy of a sample already admitted or held is a ``duplicate`` (the first copy is kept);
* only a sample more than ``depth`` (``runtime.qos_depth``) samples beyond the limit is refused,
  ``beyond_depth``: memory per sender stays bounded by W + depth samples beyond the receiver's own.

:attr:`SampleHold.newest` is the end of the admitted prefix 0..newest: what a receiver that knows a
2-cycle partner by its states may count as the partner's progress. A held sample never moves it, so
it stays a lower bound of the sender's true progress as long as the samples are real (a forged
sample with the right identity is the sender's to the receiver; that needs authenticated transport).
"""

from __future__ import annotations

from typing import Generic, TypeVar

__all__ = ["SampleHold"]

T = TypeVar("T")

class SampleHold(Generic[T]):
    """One sender's samples at one lockstep receiver: admitted in order, held while early.

    Parameters
    ----------
    depth
        How many samples beyond the limit may be held (``runtime.qos_depth``).
    """

    def __init__(self, *, depth: int) -> None:
        if depth < 1:
            raise ValueError(f"expected a hold depth >= 1, found {depth!r}")
        self._depth = int(depth)
        self._held: dict[int, T] = {}
        self.newest = -1          # samples 0..newest are admitted
        self.ahead = 0            # samples that were beyond the limit when they arrived (held)
        self.peak = 0             # the most samples held at once

    def __len__(self) -> int:
        """How many samples are held now."""
        return len(self._held)

    @property
    def held(self) -> list[int]:
        """The samples held now, ascending."""
        return sorted(self._held)

    def refusal(self, k: int, limit: int | None) -> tuple[str, str] | None:
        """Why sample k is refused (``duplicate``, ``beyond_depth``: :data:`consensus_core.wire.REJECT_REASONS`),
        or None. ``limit``: the newest sample the sender can have reached by the window (None: nothing bounds it)."""
        if k <= self.newest or k in self._held:
            return "duplicate", f"sample {k} received twice (the first copy is kept)"
        if limit is not None and k > limit + self._depth:
            return "beyond_depth", (f"sample {k}, more than {self._depth} samples (runtime.qos_depth) beyond "
                                    f"sample {limit}, the newest the sender can have reached by this agent's "
                                    f"window: not held")
        return None

    def offer(self, k: int, item: T, limit: int | None) -> list[tuple[int, T]]:
        """Take sample k (not refused: check :meth:`refusal` first); return the samples admitted now, in order."""
        k = int(k)
        if limit is not None and k > limit:
            self.ahead += 1
        self._held[k] = item
        admitted = self.admit(limit)
        self.peak = max(self.peak, len(self._held))
        return admitted

    def admit(self, limit: int | None) -> list[tuple[int, T]]:
        """The held samples that may be admitted now (the next in order, up to ``limit``), in order."""
        out = []
        nxt = self.newest + 1
        while nxt in self._held and (limit is None or nxt <= limit):
            out.append((nxt, self._held.pop(nxt)))
            nxt += 1
        self.newest = nxt - 1
        return out
