"""TopologySegment: one constant-topology segment, the one record of it everywhere.

The Markov path's segments (:meth:`consensus_core.network.markov.MarkovPath.segments`: index, mode and
time span), the ``consensus_interfaces/msg/Topology`` message (:mod:`consensus_core.wire`: with the graph,
its adjacency, the header stamp and the run id), a restarted agent's resume file
(:mod:`consensus_core.resume`) and the topology timeline read from a bag
(:func:`consensus_core.bag.read_run`: with the bag timestamp) are all this record; each fills the fields
it knows.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["TopologySegment"]


class TopologySegment(NamedTuple):
    """One constant-topology segment: graph ``graph_name`` (mode sigma = ``mode``) holds on
    ``[valid_from, valid_until)`` [s, simulation time].

    Attributes
    ----------
    index : int
        0, 1, 2, ... (the ``segment`` field of ``consensus_interfaces/msg/Topology``).
    mode : int
        The mode sigma on the segment (0-based index into the experiment's graph set).
    valid_from, valid_until : float
        ``[valid_from, valid_until)`` [s]. ``valid_until`` is ``inf`` while the end is not known (a live
        Topology message, the last segment of an open-ended path); the Markov path's last segment ends at
        the horizon. In a bag's timeline an open end is replaced by the next segment's ``valid_from``.
    graph_name : str
        The graph's name ("" where only the mode is known: the Markov path).
    adjacency : ndarray, shape (N, N), or None
        ``adjacency[i, j] = a_ij`` (agent i receives from j); None where only the mode is known.
    stamp_ns : int
        The Topology header stamp [ns, wall time; for segment 0 in real time, the run's common start].
    run_id : int
        The run the segment belongs to (0: none).
    recv_time_ns : int
        The bag timestamp of the message the segment was read from (the last one for this segment;
        0 outside a bag).
    """

    index: int
    mode: int
    valid_from: float
    valid_until: float
    graph_name: str = ""
    adjacency: np.ndarray | None = None
    stamp_ns: int = 0
    run_id: int = 0
    recv_time_ns: int = 0
