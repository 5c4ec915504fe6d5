"""The topology segments a node has received (``Topology`` messages), and which one holds at t.

Used by the agent node (which graph holds at t_k) and by the run monitor. ROS-free: messages are
checked and decoded by :func:`consensus_core.wire.decode_topology` into
:class:`consensus_core.wire.TopologySegment` records.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .. import wire
from ..design import NetworkDesign

__all__ = ["TopologyBook"]


class TopologyBook:
    """The topology segments an agent (or monitor) has received, and which one holds at t.

    ``covering(t)`` returns the segment with ``valid_from <= t < valid_until`` (the convention of
    ``docs/ARCHITECTURE.md`` and :func:`consensus_core.network.markov.modes_on_grid`); queries with
    non-decreasing t are O(1) amortised. Segments of another run (``run_id`` not the design's
    ``runtime.run_id``) are refused and counted in :attr:`foreign`.
    """

    def __init__(self, design: NetworkDesign) -> None:
        self._run_id = design.config.runtime.run_id
        self.foreign = 0
        self._N = design.N
        self._num_graphs = len(design.adjacencies)
        self._segs: dict[int, wire.TopologySegment] = {}
        self._cursor = 0

    def __len__(self) -> int:
        return len(self._segs)

    def get(self, index: int) -> wire.TopologySegment | None:
        return self._segs.get(index)

    def segments(self) -> list[wire.TopologySegment]:
        """Every segment held, by index."""
        return [self._segs[i] for i in sorted(self._segs)]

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
        if problem is not None and problem.startswith("foreign run"):
            self.foreign += 1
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
        return wire.decode_topology(msg, num_agents=self._N, num_graphs=self._num_graphs, run_id=self._run_id)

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
