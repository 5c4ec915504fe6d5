"""The network impairment layer: which sample of agent j agent i uses at sample k (drop, delay, jitter).

The layer sits between an agent and its in-neighbours' data (``impairments:`` section,
:class:`~consensus_core.config.specs.ImpairmentSpec`). The transport is untouched (every message still
arrives and is checked; the lockstep flow control reads the progress reports, which the layer does not
touch); the layer decides what the control law sees.

Lockstep (a pure function, so the agent node and the centralised reference get identical numbers
whatever order they ask in): message m (sample index) on link j -> i

* is dropped with probability ``drop``: ``U(seed, i, j, m, DROP) < drop``;
* otherwise arrives at sample ``a = m + delay + floor(U(seed, i, j, m, JITTER) (jitter + 1))``;

where U is a uniform number in [0, 1) hashed (splitmix64) from its arguments only. At sample k agent i
uses the newest m with a <= k (:meth:`DelayedView.index`: the newest delivered sample is held, and with
jitter a late older sample never replaces a newer one, so reordering is absorbed). Sample 0, the initial
state, is never dropped or delayed (agents know each other's initial state before the start), so
``index(j, k)`` is defined for every k >= 0: with a fixed delay d it is max(0, k - d).

Real time: :class:`RealtimeDelivery` applies the same draws to each received sample (drop, or hold it
back for its delay of ``a - m`` samples = ``(a - m) h / time_scale`` wall seconds); the node reads the
newest released sample.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable

from ..config.specs import ImpairmentSpec, LinkImpairment

__all__ = ["uniform", "arrival", "DelayedView", "RealtimeDelivery", "DROP_STREAM", "JITTER_STREAM"]

_MASK = (1 << 64) - 1
#: The two independent draws per message: drop and jitter.
DROP_STREAM, JITTER_STREAM = 0, 1


def _mix(x: int) -> int:
    """splitmix64's finaliser: a bijection of 64-bit integers that scrambles every input bit."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


def uniform(seed: int, i: int, j: int, m: int, stream: int) -> float:
    """A uniform number in [0, 1) that depends on (seed, i, j, m, stream) only (53 bits, splitmix64)."""
    x = _mix(int(seed) & _MASK)
    for part in (i, j, m, stream):
        x = _mix(x ^ (int(part) & _MASK))
    return (x >> 11) * (1.0 / (1 << 53))


def arrival(link: LinkImpairment, seed: int, i: int, j: int, m: int) -> int | None:
    """The sample at which message m of link j -> i reaches agent i's control law, or None (dropped)."""
    if m == 0:
        return 0                                    # the initial state: always known at the start
    if link.drop > 0.0 and uniform(seed, i, j, m, DROP_STREAM) < link.drop:
        return None
    extra = int(uniform(seed, i, j, m, JITTER_STREAM) * (link.jitter + 1)) if link.jitter else 0
    return m + link.delay + extra


class DelayedView:
    """Receiver i's view of its in-neighbours through the layer: :meth:`index` (j, k) -> the sample used.

    Parameters
    ----------
    spec
        The impairment layer.
    receiver
        Agent i.
    senders
        The j that can be in-neighbours of i.
    """

    def __init__(self, spec: ImpairmentSpec, receiver: int, senders: Iterable[int]) -> None:
        self.spec = spec
        self.model = spec.model
        self.receiver = int(receiver)
        self.senders = tuple(sorted(int(j) for j in senders))
        self._links = {j: spec.link(self.receiver, j) for j in self.senders}
        self._cache: dict[int, dict[int, int]] = {j: {} for j in self.senders}   # j -> k -> index

    def index(self, j: int, k: int) -> int:
        """The newest sample m <= k of agent j that has reached agent i by sample k (non-decreasing in k)."""
        link = self._links[j]
        if link.drop == 0.0 and link.jitter == 0:
            return max(0, k - link.delay)
        cache = self._cache[j]
        got = cache.get(k)
        if got is None:
            seed, i = self.spec.seed, self.receiver
            got = 0
            for m in range(k - link.delay, 0, -1):      # arrival(m) >= m + delay: nothing newer can be in
                a = arrival(link, seed, i, j, m)
                if a is not None and a <= k:
                    got = m
                    break
            cache[k] = got
        return got

    def floor(self, k: int) -> int:
        """min_j index(j, k): samples below it are never used again (at k or later)."""
        return min((self.index(j, k) for j in self.senders), default=k)

    def forget_before(self, k: int) -> None:
        """Drop cached answers for samples < k (they are not asked for again)."""
        for cache in self._cache.values():
            for old in [q for q in cache if q < k]:
                del cache[old]


class RealtimeDelivery:
    """Real time: what link j -> i has released by a wall time (drops, delays and reordering applied).

    ``offer(m, now, item)`` takes a received sample m (wall time ``now`` [s]); ``newest(now)`` returns
    the item of the newest sample released by ``now`` (held once released: a late older sample never
    replaces it), or None. A delay of d samples holds an item for ``d h / time_scale`` s.
    """

    def __init__(self, spec: ImpairmentSpec, receiver: int, sender: int, *, h: float, time_scale: float) -> None:
        self._link = spec.link(receiver, sender)
        self._seed, self._i, self._j = spec.seed, int(receiver), int(sender)
        self._period = float(h) / float(time_scale)
        self._queue: list[tuple[float, int, object]] = []
        self._newest: tuple[int, object] | None = None
        self.offered = 0      # samples received
        self.last = -1        # the newest sample received
        self.dropped = 0      # of them dropped by the layer
        self.delivered = 0    # of them released so far

    def offer(self, m: int, now: float, item: object) -> bool:
        """A sample m was received at wall time ``now`` [s]; False if the layer drops it."""
        self.offered += 1
        self.last = max(self.last, int(m))
        a = arrival(self._link, self._seed, self._i, self._j, m)
        if a is None:
            self.dropped += 1
            return False
        heapq.heappush(self._queue, (now + (a - m) * self._period, m, item))
        return True

    def newest(self, now: float):
        """The item of the newest sample released by ``now`` [s], or None if none is yet."""
        q = self._queue
        while q and q[0][0] <= now:
            _, m, item = heapq.heappop(q)
            self.delivered += 1
            if self._newest is None or m > self._newest[0]:
                self._newest = (m, item)
        return None if self._newest is None else self._newest[1]
