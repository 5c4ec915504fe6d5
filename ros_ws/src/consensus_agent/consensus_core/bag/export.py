"""write_trajectory_bag: a simulated Trajectory as a bag with the runtime's topics and message contents.

A centralised simulation exported this way is read by :func:`~consensus_core.bag.reader.read_run`
and analysed exactly like a run recorded from the ROS nodes.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from pathlib import Path

import numpy as np
import yaml

from .. import cdr, wire
from ..errors import BagError
from ..simulation.trajectory import Trajectory
from ..network.segment import TopologySegment
from .sidecar import Sidecar
from .typestore import message_types
from .writer import BagRecorder, Storage

__all__ = ["write_trajectory_bag", "DEFAULT_START_NS"]

#: Bag (wall) timestamp of the first message of an exported run: 2023-11-14T22:13:20Z.
DEFAULT_START_NS = 1_700_000_000_000_000_000


def _segment_at(segments: Sequence[TopologySegment], t: float) -> TopologySegment | None:
    for seg in segments:
        if seg.valid_from <= t < seg.valid_until:
            return seg
    return None


def _run_id_of(experiment: Sidecar | None) -> int:
    """``runtime.run_id`` of the experiment's config (0 when there is none or it cannot be read)."""
    from ..config import yamlio

    try:
        cfg = yamlio.safe_load(experiment.config_yaml) if experiment is not None else None
        return int((cfg.get("runtime") or {}).get("run_id", 0))
    except (AttributeError, TypeError, ValueError, yaml.YAMLError):
        return 0


def write_trajectory_bag(
    path: str | Path,
    traj: Trajectory,
    *,
    segments: Sequence[TopologySegment] = (),
    experiment: Sidecar | None = None,
    storage: Storage = "mcap",
    namespace: str = "/consensus",
    start_ns: int = DEFAULT_START_NS,
    omit: Collection[tuple[int, int]] = (),
    sidecar: bool = True,
) -> Path:
    """Write ``traj`` (and its topology timeline and experiment) as a bag.

    Bag timestamps are ``start_ns + round(t_k * 1e9) + i`` for agent i's state at sample k (as if
    the run took real time), topology messages at their ``valid_from``, the experiment at ``start_ns``.
    ``neighbor_ids`` / ``topology_segment`` of sample k come from the segment in force at ``t_{k-1}``
    (``t_0`` for k = 0), following the AgentState definition; ``neighbor_age`` is zero.

    Parameters
    ----------
    path
        Bag directory to create.
    traj
        Rows are samples k = ``traj.meta["sample"]`` when present, else 0, 1, 2, ...
    segments
        Topology timeline; written to ``<ns>/topology``.
    experiment
        Written to ``<ns>/experiment`` and, with ``sidecar=True``, as ``experiment.yaml``.
    omit
        ``(agent index, sample)`` pairs to leave out (fault injection: message loss).

    Every AgentState and Topology carries the experiment's ``runtime.run_id`` (0 without an experiment
    or when its config names none), so the bag reads back as one run.

    Returns
    -------
    Path of the bag.
    """
    path = Path(path)
    n = traj.num_agents
    samples = np.asarray(traj.meta.get("sample", np.arange(traj.num_samples)), dtype=np.int64)
    if samples.shape != (traj.num_samples,):
        raise BagError(f"{path}: traj.meta['sample'] has shape {samples.shape}, expected ({traj.num_samples},)")
    skip = {(int(a), int(k)) for a, k in omit}
    run_id = _run_id_of(experiment)
    with BagRecorder(path, storage=storage) as rec:
        types = message_types(rec.typestore)
        topics = [wire.resolve(namespace, wire.state_topic(name)) for name in traj.agent_names]
        topology_topic = wire.resolve(namespace, wire.TOPOLOGY_TOPIC)
        experiment_topic = wire.resolve(namespace, wire.EXPERIMENT_TOPIC)

        def write_segment(seg: TopologySegment) -> None:
            ts = start_ns + max(0, round(seg.valid_from * 1e9))
            msg = wire.encode_topology(types, seg._replace(stamp_ns=ts, run_id=run_id))
            rec.write_message(topology_topic, ts, msg)

        if experiment is not None:
            rec.add_topic(experiment_topic, wire.EXPERIMENT)
            rec.write_message(experiment_topic, start_ns, wire.encode_experiment(types, wire.ExperimentInfo(
                name=experiment.name or "", config_yaml=experiment.config_yaml, design_yaml=experiment.design_yaml,
                stamp_ns=start_ns)))
            if sidecar:
                rec.write_sidecar(experiment.config_yaml, experiment.design_yaml, name=experiment.name)
        if segments:
            rec.add_topic(topology_topic, wire.TOPOLOGY)
        for topic in topics:
            rec.add_topic(topic, wire.AGENT_STATE)
        pending = sorted(segments, key=lambda s: s.index)
        for r in range(traj.num_samples):
            t_k = float(traj.t[r])
            while pending and pending[0].valid_from <= t_k:
                write_segment(pending.pop(0))
            t_prev = float(traj.t[r - 1]) if r > 0 else t_k
            seg = _segment_at(segments, t_prev)
            for i in range(n):
                k = int(samples[r])
                if (i, k) in skip:
                    continue
                nbrs = np.flatnonzero(seg.adjacency[i] > 0) if seg is not None else np.zeros(0, dtype=int)
                raw = cdr.encode_state(wire.StateSample(
                    agent_id=i, name=traj.agent_names[i], sample=k, t=t_k, xi_hat=traj.xi_hat[r, i],
                    y=traj.y[r, i], v=traj.v[r, i], u=traj.u[i][r], x=traj.x[i][r], phi=traj.phi[i][r],
                    topology_segment=seg.index if seg is not None else 0, neighbor_ids=nbrs,
                    neighbor_age=np.zeros(len(nbrs)), run_id=run_id))
                rec.write_raw(topics[i], start_ns + round(t_k * 1e9) + i, raw)
        for seg in pending:  # segments starting after the last sample
            write_segment(seg)
    return path
