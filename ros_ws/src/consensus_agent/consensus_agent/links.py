"""Transport: how an agent node receives its peers' xi_hat (and the topology segments).

The control loop of :mod:`consensus_agent.agent_node` sees only this interface:

* ``xi_hat_at(j, k)`` -- agent j's xi_hat at sample k, or None if not (yet) here;
* ``newest(j)`` -- the newest sample index received from j (-1: never heard from);
* ``newest_sample(j)`` -- that sample (k, t_k, xi_hat), or None;
* ``release_before(k)`` -- samples < k are no longer needed (buffers shrink);
* ``dropped`` -- counts of rejected messages by (sender, reason).

:class:`NeighbourLink` is the ideal transport (DDS, what arrives is used as is). An impaired link
(delay, loss, quantisation) is another class with the same constructor and methods, passed to the
node as ``link_factory``; the control loop does not change.

Also here: :class:`TopologyBook` (received Topology segments; which one holds at t) and
:class:`LogThrottle`. Messages are checked and decoded by :mod:`consensus_core.wire`.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Hashable, Iterable
from typing import NamedTuple

import numpy as np
from rclpy.node import Node

from consensus_interfaces.msg import AgentState
from consensus_core import wire
from consensus_core.design import NetworkDesign

from . import qos

__all__ = ["Sample", "NeighbourLink", "TopologyBook", "LogThrottle"]


class LogThrottle:
    """At most one log line per key and period, decided before the logger is called.

    rclpy's own ``throttle_duration_sec`` inspects the caller's frame on every call (milliseconds
    each), which is too slow for per-sample code paths; this check costs a dict lookup.
    """

    def __init__(self, period: float = 5.0) -> None:
        self.period = float(period)
        self._last: dict[Hashable, float] = {}

    def __call__(self, key: Hashable) -> bool:
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.period:
            return False
        self._last[key] = now
        return True


class Sample(NamedTuple):
    """One received sample of a peer."""

    sample: int
    t: float
    xi_hat: np.ndarray


class NeighbourLink:
    """Subscriptions to peers' ``<ns>/<name>/state`` topics, with validation and xi_hat buffers.

    Parameters
    ----------
    node
        The node that owns the subscriptions (and whose logger reports rejected messages).
    design
        The network design (agent names, r).
    peers
        Agent indices to subscribe to (lockstep: in- and out-neighbours; real time: in-neighbours).
    buffered
        The subset whose xi_hat is kept per sample (in-neighbours); for the others only the newest
        sample index is tracked (flow control needs no more).
    depth
        State QoS depth (topics are the peers' ``<name>/state``, relative to the node's namespace).
    keep_history
        True (lockstep): keep every buffered sample until :meth:`release_before`; False (real time):
        keep only the newest.
    on_receive
        Called with j after each accepted message (the node's "maybe advance" hook).
    """

    def __init__(self, node: Node, *, design: NetworkDesign, peers: Iterable[int], buffered: Iterable[int],
                 depth: int, keep_history: bool,
                 on_receive: Callable[[int], None] | None = None) -> None:
        self._node = node
        self._names = [a.name for a in design.agents]
        self._r = design.r
        self._keep_history = bool(keep_history)
        self._on_receive = on_receive
        self.peers = tuple(sorted(set(int(j) for j in peers)))
        self.buffered = frozenset(int(j) for j in buffered)
        if not self.buffered <= set(self.peers):
            raise ValueError(f"buffered peers {sorted(self.buffered)} are not all in peers {list(self.peers)}")
        self._newest = {j: -1 for j in self.peers}
        self._latest: dict[int, Sample] = {}
        self._buffers: dict[int, dict[int, np.ndarray]] = {j: {} for j in self.buffered}
        self._floor = 0
        self.dropped: Counter = Counter()
        self._throttle = LogThrottle(5.0)
        profile = qos.state_qos(depth)
        self._subs = [
            node.create_subscription(AgentState, wire.state_topic(self._names[j]),
                                     lambda msg, j=j: self._receive(j, msg), profile)
            for j in self.peers
        ]

    # ------------------------------------------------------------------ control-loop interface
    def xi_hat_at(self, j: int, k: int) -> np.ndarray | None:
        """Agent j's xi_hat at sample k, if received (and not released)."""
        if self._keep_history:
            return self._buffers[j].get(k)
        s = self._latest.get(j)
        return s.xi_hat if s is not None and s.sample == k else None

    def newest(self, j: int) -> int:
        """Newest sample index received from j; -1 if never heard from."""
        return self._newest[j]

    def newest_sample(self, j: int) -> Sample | None:
        """The newest sample received from j (real-time zero-order hold), or None."""
        return self._latest.get(j)

    def release_before(self, k: int) -> None:
        """Samples < k are not needed any more."""
        if not self._keep_history or k <= self._floor:
            return
        for buf in self._buffers.values():
            for old in range(self._floor, k):
                buf.pop(old, None)
        self._floor = k

    def buffered_count(self) -> int:
        return sum(len(b) for b in self._buffers.values())

    # ------------------------------------------------------------------ reception
    def _receive(self, j: int, msg: AgentState) -> None:
        name = self._names[j]
        problem = wire.check_state(msg, j, name, self._r)
        if problem is None and msg.sample <= self._newest[j]:
            problem = ("stale", f"sample {msg.sample} not newer than {self._newest[j]} (duplicate or out of order)")
        if problem is not None:
            self.dropped[(name, problem[0])] += 1
            if self._throttle(name):
                total = sum(n for (who, _), n in self.dropped.items() if who == name)
                self._node.get_logger().warning(
                    f"dropped a message on the topic of {name!r}: {problem[1]} [{total} dropped from {name!r} "
                    f"so far; logged at most every {self._throttle.period:g} s]")
            return
        k = int(msg.sample)
        xi = np.array(msg.xi_hat, dtype=np.float64)
        self._newest[j] = k
        self._latest[j] = Sample(k, float(msg.t), xi)
        if j in self.buffered and self._keep_history and k >= self._floor:
            self._buffers[j][k] = xi
        if self._on_receive is not None:
            self._on_receive(j)


class TopologyBook:
    """The topology segments an agent (or monitor) has received, and which one holds at t.

    ``covering(t)`` returns the segment with ``valid_from <= t < valid_until`` (the convention of
    ``docs/ARCHITECTURE.md`` and :func:`consensus_core.network.markov.modes_on_grid`); queries with
    non-decreasing t are O(1) amortised.
    """

    def __init__(self, design: NetworkDesign) -> None:
        self._N = design.N
        self._num_graphs = len(design.adjacencies)
        self._segs: dict[int, wire.TopologySegment] = {}
        self._cursor = 0

    def __len__(self) -> int:
        return len(self._segs)

    def get(self, index: int) -> wire.TopologySegment | None:
        return self._segs.get(index)

    def newest(self) -> wire.TopologySegment | None:
        return self._segs[max(self._segs)] if self._segs else None

    def add(self, msg, *, check: Callable[[wire.TopologySegment], str | None] | None = None
            ) -> tuple[wire.TopologySegment | None, str | None]:
        """Validate and store a Topology message.

        ``check`` is an extra test of the parsed segment (e.g. the agent's own row) run before
        storing. Returns ``(segment, None)`` when new, ``(None, None)`` for a repeat of a known
        segment, and ``(None, problem)`` when malformed (nothing stored).
        """
        seg, problem = self.parse(msg)
        if problem is None and check is not None:
            problem = check(seg)
        if problem is not None:
            return None, problem
        old = self._segs.get(seg.index)
        if old is not None:
            if (old.valid_from, old.valid_until, old.mode) == (seg.valid_from, seg.valid_until, seg.mode) \
                    and np.array_equal(old.adjacency, seg.adjacency):
                return None, None
            return None, f"segment {seg.index} received again with different contents"
        self._segs[seg.index] = seg
        return seg, None

    def parse(self, msg) -> tuple[wire.TopologySegment | None, str | None]:
        """A Topology message as a segment, or (None, what is wrong with it) (:func:`consensus_core.wire.decode_topology`)."""
        return wire.decode_topology(msg, num_agents=self._N, num_graphs=self._num_graphs)

    def covering(self, t: float) -> wire.TopologySegment | None:
        """The segment with valid_from <= t < valid_until, if received."""
        seg = self._segs.get(self._cursor)
        while seg is not None and t >= seg.valid_until:
            self._cursor += 1
            seg = self._segs.get(self._cursor)
        if seg is not None and seg.valid_from <= t:
            return seg
        return self._search(t)      # a backwards query, or the next segment has not arrived (yet)

    def _search(self, t: float) -> wire.TopologySegment | None:
        for seg in self._segs.values():
            if seg.valid_from <= t < seg.valid_until:
                return seg
        return None

    def latest_before(self, t: float) -> wire.TopologySegment | None:
        """The highest-index segment starting at or before t (real time: the newest graph known)."""
        best = None
        for seg in self._segs.values():
            if seg.valid_from <= t and (best is None or seg.index > best.index):
                best = seg
        return best

