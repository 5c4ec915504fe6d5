"""The topology segments a node has received (``Topology`` messages), and which one holds at t.

Used by the agent node (which graph holds at t_k) and by the run monitor. ROS-free apart from reading
the fields of a ``consensus_interfaces/msg/Topology`` message.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from consensus_core.design.network_design import NetworkDesign

__all__ = ["SegmentInfo", "TopologyBook"]


class SegmentInfo(NamedTuple):
    """One received ``Topology`` segment."""

    index: int
    mode: int
    graph_name: str
    adjacency: np.ndarray          # (N, N); a_ij > 0 iff i receives from j
    valid_from: float
    valid_until: float
    stamp_ns: int                  # header.stamp (wall); for segment 0 the run's start time


class TopologyBook:
    """The topology segments an agent (or monitor) has received, and which one holds at t.

    ``covering(t)`` returns the segment with ``valid_from <= t < valid_until`` (the convention of
    ``docs/ARCHITECTURE.md`` and :func:`consensus_core.network.markov.modes_on_grid`); queries with
    non-decreasing t are O(1) amortised.
    """

    def __init__(self, design: NetworkDesign) -> None:
        self._N = design.N
        self._num_graphs = len(design.adjacencies)
        self._segs: dict[int, SegmentInfo] = {}
        self._cursor = 0

    def __len__(self) -> int:
        return len(self._segs)

    def get(self, index: int) -> SegmentInfo | None:
        return self._segs.get(index)

    def newest(self) -> SegmentInfo | None:
        return self._segs[max(self._segs)] if self._segs else None

    def add(self, msg, *, check: Callable[[SegmentInfo], str | None] | None = None
            ) -> tuple[SegmentInfo | None, str | None]:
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

    def parse(self, msg) -> tuple[SegmentInfo | None, str | None]:
        """A Topology message as a SegmentInfo, or (None, what is wrong with it)."""
        n = self._N
        if msg.num_agents != n:
            return None, f"num_agents {msg.num_agents}, expected N = {n}"
        if len(msg.adjacency) != n * n:
            return None, f"adjacency of length {len(msg.adjacency)}, expected N*N = {n * n}"
        a = np.array(msg.adjacency, dtype=np.float64).reshape(n, n)
        if not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(np.diag(a) != 0):
            return None, "adjacency not finite, negative or with self-loops"
        if msg.mode >= self._num_graphs:
            return None, f"mode {msg.mode}, expected < {self._num_graphs} (the number of graphs)"
        if not (np.isfinite(msg.valid_from) and msg.valid_from >= 0 and msg.valid_until > msg.valid_from):
            return None, f"validity [{msg.valid_from}, {msg.valid_until}) is not an interval in [0, inf]"
        return SegmentInfo(int(msg.segment), int(msg.mode), str(msg.graph_name), a, float(msg.valid_from),
                           float(msg.valid_until),
                           int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)), None

    def covering(self, t: float) -> SegmentInfo | None:
        """The segment with valid_from <= t < valid_until, if received."""
        seg = self._segs.get(self._cursor)
        while seg is not None and t >= seg.valid_until:
            self._cursor += 1
            seg = self._segs.get(self._cursor)
        if seg is not None and seg.valid_from <= t:
            return seg
        return self._search(t)      # a backwards query, or the next segment has not arrived (yet)

    def _search(self, t: float) -> SegmentInfo | None:
        for seg in self._segs.values():
            if seg.valid_from <= t < seg.valid_until:
                return seg
        return None

    def latest_before(self, t: float) -> SegmentInfo | None:
        """The highest-index segment starting at or before t (real time: the newest graph known)."""
        best = None
        for seg in self._segs.values():
            if seg.valid_from <= t and (best is None or seg.index > best.index):
                best = seg
        return best

