"""Typed records a recorded run is read into: communication statistics, the run (its topology segments:
:class:`consensus_core.network.segment.TopologySegment`)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ..network.segment import TopologySegment
from ..simulation.trajectory import Trajectory

__all__ = [
    "Stats",
    "TopologySegment",
    "CommStats",
    "RecordedRun",
    "modes_at",
]


class Stats(NamedTuple):
    """Summary statistics of a set of values (NaN fields when ``count == 0``)."""

    count: int
    mean: float
    std: float
    min: float
    max: float

    @classmethod
    def of(cls, values: Iterable[float] | np.ndarray) -> Stats:
        arr = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=float).ravel()
        arr = arr[np.isfinite(arr)]
        if arr.size == 0:
            nan = math.nan
            return cls(0, nan, nan, nan, nan)
        return cls(int(arr.size), float(arr.mean()), float(arr.std()), float(arr.min()), float(arr.max()))


def modes_at(segments: Sequence[TopologySegment], t: np.ndarray) -> np.ndarray:
    """Mode in force at each time: the segment with ``valid_from <= t < valid_until``; -1 where none."""
    t = np.asarray(t, dtype=float)
    out = np.full(t.shape, -1, dtype=int)
    for seg in segments:
        out[(t >= seg.valid_from) & (t < seg.valid_until)] = seg.mode
    return out


@dataclass(frozen=True)
class CommStats:
    """Communication statistics of one agent's state topic.

    Attributes
    ----------
    agent_id, agent_name, topic
        Who and where.
    message_count : int
        Messages received (duplicates included).
    missing_samples : tuple of int
        Samples ``k`` in ``0..K`` (K: the largest sample any agent reached) with no message.
    duplicate_count : int
        Messages repeating a sample already received (the first one is kept).
    recv_gap_ns : Stats
        Gaps between consecutive bag (receive) timestamps [ns, wall time].
    neighbor_age_s : Stats
        The ``neighbor_age`` entries of all messages [s, wall]; all zero in lockstep mode.
    """

    agent_id: int
    agent_name: str
    topic: str
    message_count: int
    missing_samples: tuple[int, ...]
    duplicate_count: int
    recv_gap_ns: Stats
    neighbor_age_s: Stats

    def to_dict(self) -> dict[str, Any]:
        return {
            "agent_id": self.agent_id,
            "agent_name": self.agent_name,
            "topic": self.topic,
            "message_count": self.message_count,
            "missing_samples": list(self.missing_samples),
            "duplicate_count": self.duplicate_count,
            "recv_gap_ns": self.recv_gap_ns._asdict(),
            "neighbor_age_s": self.neighbor_age_s._asdict(),
        }


@dataclass
class RecordedRun:
    """Everything :func:`~consensus_core.bag.reader.read_run` reads from one bag.

    Attributes
    ----------
    path : Path
        The bag.
    storage : str
        ``"mcap"`` or ``"sqlite3"``.
    trajectory : Trajectory
        Rows are the samples received from at least one agent, in increasing ``k``
        (``trajectory.meta["sample"]`` holds the k of each row); entries of an agent whose message for
        a row is missing are NaN. Agents are ordered by ``agent_id``, named by ``header.frame_id``.
        ``mode`` is the Markov mode from the topology segments at ``t_k`` (-1 where none is known).
    topology : list of TopologySegment
        By segment index, with the bag timestamp of each (``recv_time_ns``); an open end (``inf``) is
        replaced by the next segment's ``valid_from`` when that is earlier.
    experiment : dict or None
        ``name``, ``config_yaml``, ``design_yaml`` (verbatim), ``config`` and ``design`` (parsed, or
        None when the text is not valid YAML), ``source`` (``"topic"`` or ``"sidecar"``).
    comm : tuple of CommStats
        One per agent, in trajectory order.
    duration_s : float
        Simulated time covered, ``t[-1] - t[0]`` [s].
    wall_duration_s : float
        Wall time between the first and last message in the bag [s].
    start_time_ns : int
        Bag timestamp of the first message [ns since epoch].
    topic_counts : dict
        Messages per topic in the bag.
    rejected : dict
        AgentState and Topology messages left out, ``topic -> reason -> count`` (reasons as in
        :data:`consensus_core.wire.REJECT_REASONS`): another run's ``run_id``, a frame_id / agent_id that is
        not the topic's agent, a sample beyond the recorded run's last one, ``t`` not ``k h``, NaN/inf or
        wrong lengths. The rest is analysed; the memory used is bounded by the run's own samples.
    diagnostics : dict
        The agents' own counters, from the newest ``<ns>/diagnostics`` status each agent published
        (:mod:`consensus_core.diagnostics`): agent -> report (``rejected``, ``stale_uses``, ``overruns``,
        ``failure``, ...). Empty when the bag has no diagnostics.
    """

    path: Path
    storage: str
    trajectory: Trajectory
    topology: list[TopologySegment]
    experiment: dict[str, Any] | None
    comm: tuple[CommStats, ...]
    duration_s: float
    wall_duration_s: float
    start_time_ns: int
    topic_counts: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, dict[str, int]] = field(default_factory=dict)
    diagnostics: dict[str, dict[str, Any]] = field(default_factory=dict)
