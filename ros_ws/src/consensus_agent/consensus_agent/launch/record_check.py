"""The record decides: what a recorded run's trajectory is, from the monitor and the bag. ROS-free.

In a recorded run the bag is the record. :func:`decide` takes the launcher monitor's trajectory (NaN
where it missed a sample), the samples it missed and the recorder's report (``reports/recorder.json``):

* the monitor holds every sample and the recorder says the bag is complete: the monitor's trajectory
  (nothing is read back);
* otherwise the bag is read back (:func:`consensus_core.bag.read_run`). Every sample both hold must be
  equal, value for value (they are the same CDR bytes), else the run fails naming the first sample
  that differs. The samples the bag lacks are losses, named per agent, and fail the run. Samples only
  the monitor missed are not: the trajectory is then the bag's, and the verdict says so.

Agents in ``lost`` (given up or restarted by the failure policy) may lack samples in both.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["RecordVerdict", "decide", "FIELDS"]

#: the per-sample quantities compared between the monitor and the bag (Trajectory attributes)
FIELDS = ("y", "xi_hat", "v", "u", "x", "phi")


@dataclass
class RecordVerdict:
    """What :func:`decide` found: the trajectory to save (None: none can be), where it comes from
    (``"monitor"`` or ``"bag"``), whether the run failed on it, and one line per finding."""

    trajectory: object | None
    source: str
    failed: bool = False
    note: str = ""
    warnings: list[str] = field(default_factory=list)
    bag_missing: dict[str, int] = field(default_factory=dict)
    monitor_missing: dict[str, int] = field(default_factory=dict)


def _first(ks: Sequence[int], n: int = 5) -> str:
    return f"{len(ks)} sample(s), first {list(ks[:n])}"


def decide(bag: Path, monitor_trajectory, monitor_missing: Mapping[str, Sequence[int]], *,
           recorder_report: Mapping | None, num_samples: int, lost: Collection[str] = (),
           namespace: str | None = None) -> RecordVerdict:
    """The trajectory of a recorded, complete run (see the module docstring).

    Parameters
    ----------
    bag
        The run's bag directory.
    monitor_trajectory
        The monitor's :class:`~consensus_core.simulation.trajectory.Trajectory`, rows 0..K, NaN where
        it missed a sample.
    monitor_missing
        Agent name -> the samples the monitor did not receive.
    recorder_report
        The recorder's report (``RecorderNode.summary``), or None when it wrote none.
    num_samples
        K, the run's last sample.
    lost
        Agents the failure policy gave up or restarted (their gaps are expected).
    namespace
        The run's topic namespace in the bag (None: the bag's one experiment).
    """
    from consensus_core.bag import read_run
    from consensus_core.errors import BagError

    names = list(monitor_trajectory.agent_names)
    missed = {a: list(ks) for a, ks in monitor_missing.items() if a not in lost and ks}
    monitor_counts = {a: len(ks) for a, ks in missed.items()}
    complete = bool(recorder_report and recorder_report.get("complete"))
    if not missed and complete:
        return RecordVerdict(monitor_trajectory, "monitor")
    try:
        run = read_run(bag, namespace=namespace)
    except BagError as exc:
        why = f"the bag cannot be read back: {exc}"
        return RecordVerdict(None if missed else monitor_trajectory, "monitor", failed=True, note=why,
                             warnings=[why], monitor_missing=monitor_counts)
    rec = run.trajectory
    rows = np.asarray(rec.meta.get("sample", np.arange(len(rec.t))), dtype=np.int64)
    order = {a: i for i, a in enumerate(rec.agent_names)}
    warnings: list[str] = []
    bag_missing: dict[str, int] = {}
    K1 = num_samples + 1
    in_run = (rows >= 0) & (rows < K1)
    # held[k, i]: the bag holds sample k of agent i (its y is finite: the reader leaves a missing one NaN)
    held = np.zeros((K1, len(names)), dtype=bool)
    for i, a in enumerate(names):
        if a not in order:
            continue
        y = np.asarray(rec.y)[:, order[a], :]
        held[rows[in_run], i] = np.isfinite(y[in_run]).all(axis=1)
    for i, a in enumerate(names):
        gaps = np.flatnonzero(~held[:, i]).tolist()
        if gaps and a not in lost:
            bag_missing[a] = len(gaps)
            warnings.append(f"the bag lacks {_first(gaps)} of {a!r}")
    mismatch = _first_mismatch(monitor_trajectory, rec, rows, in_run, order, names, held)
    if mismatch is not None:
        why = f"the monitor and the bag disagree on {mismatch}"
        return RecordVerdict(None, "bag", failed=True, note=why, warnings=[why, *warnings],
                             bag_missing=bag_missing, monitor_missing=monitor_counts)
    if bag_missing:
        note = "the bag lacks samples of this run: " + "; ".join(warnings)
        return RecordVerdict(None if missed else monitor_trajectory, "monitor", failed=True, note=note,
                             warnings=warnings, bag_missing=bag_missing, monitor_missing=monitor_counts)
    if not missed:
        return RecordVerdict(monitor_trajectory, "monitor")
    what = "; ".join(f"{a}: {_first(ks)}" for a, ks in missed.items())
    note = (f"the monitor missed samples ({what}); the trajectory is the bag's, which holds every sample "
            f"(equal to the monitor's on every sample both hold)")
    traj = _aligned(rec, rows, in_run, order, names, monitor_trajectory, K1)
    return RecordVerdict(traj, "bag", note=note, monitor_missing=monitor_counts)


def _values(traj, name: str, i: int):
    """The (K, width) array of one quantity of agent column i of ``traj``."""
    v = getattr(traj, name)
    return np.asarray(v[i]) if isinstance(v, list) else np.asarray(v)[:, i, :]


def _first_mismatch(mon, rec, rows, in_run, order, names, held) -> str | None:
    """The first (sample, agent, quantity) where the monitor and the bag both hold a sample and differ."""
    have = np.isfinite(np.asarray(mon.y)).all(axis=2)        # the monitor's samples (rows 0..K)
    ks = rows[in_run]
    for i, a in enumerate(names):
        if a not in order:
            continue
        j = order[a]
        both = held[ks, i] & have[ks, i]
        for q in FIELDS:
            m = _values(mon, q, i)[ks]
            b = _values(rec, q, j)[in_run]
            if m.shape[1] != b.shape[1]:
                return f"the length of {q} of {a!r}: monitor {m.shape[1]}, bag {b.shape[1]}"
            same = (m == b) | (np.isnan(m) & np.isnan(b))
            bad = np.flatnonzero(both & ~same.all(axis=1))
            if bad.size:
                k = int(ks[bad[0]])
                return (f"sample {k} of {a!r}: {q} = {m[bad[0]].tolist()} (monitor) vs {b[bad[0]].tolist()} "
                        f"(bag){f'; {bad.size} such samples' if bad.size > 1 else ''}")
    return None


def _aligned(rec, rows, in_run, order, names, like, K1):
    """The bag's trajectory as rows 0..K in the monitor's agent order, with the monitor's meta and mode."""
    import dataclasses

    ks = rows[in_run]
    t = np.full(K1, np.nan)
    t[ks] = np.asarray(rec.t)[in_run]

    def per_agent(q):
        out = []
        for i, a in enumerate(names):
            src = _values(rec, q, order[a])[in_run]
            arr = np.full((K1, src.shape[1]), np.nan)
            arr[ks] = src
            out.append(arr)
        return out

    stacked = {q: np.stack(per_agent(q), axis=1) for q in ("y", "xi_hat", "v")}
    meta = {k: v for k, v in like.meta.items() if k != "missing_samples"}
    meta.update(trajectory_source="bag", bag=str(rec.meta.get("path", "")),
                monitor_missing_samples=like.meta.get("missing_samples", {}))
    return dataclasses.replace(like, t=t, y=stacked["y"], xi_hat=stacked["xi_hat"], v=stacked["v"],
                               u=per_agent("u"), x=per_agent("x"), phi=per_agent("phi"), meta=meta)
