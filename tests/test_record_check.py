"""The record decides (consensus_agent.launch.record_check): the trajectory of a recorded run comes from the
monitor when it holds every sample, else from the bag; losses of the bag and disagreements are named.

The bags are written by consensus_core.bag.write_trajectory_bag from a known trajectory, so every expected
value is that trajectory (or the samples left out of it)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from consensus_agent.launch.record_check import FIELDS, decide
from consensus_core.bag import Sidecar, TopologySegment, write_trajectory_bag
from consensus_core.simulation.trajectory import Trajectory

K = 20
NAMES = ("a", "b", "c")
COMPLETE = {"complete": True}


def _trajectory(seed: int = 3) -> Trajectory:
    rng = np.random.default_rng(seed)
    k1, n = K + 1, len(NAMES)
    return Trajectory(
        t=np.arange(k1) / 10, agent_names=NAMES, y=rng.normal(size=(k1, n, 1)),
        xi_hat=rng.normal(size=(k1, n, 3)), v=rng.normal(size=(k1, n, 1)),
        u=[rng.normal(size=(k1, 1)) for _ in NAMES], x=[rng.normal(size=(k1, 2)) for _ in NAMES],
        phi=[np.zeros((k1, 0)), rng.normal(size=(k1, 1)), np.zeros((k1, 0))], mode=np.zeros(k1, dtype=int),
        meta={"engine": "test"})


def _bag(tmp_path, traj, omit=()):
    segs = [TopologySegment(index=0, mode=0, valid_from=0.0, valid_until=math.inf,
                            graph_name="ring", adjacency=np.ones((3, 3)) - np.eye(3))]
    agents = "".join(f"- name: {a}\n" for a in NAMES)
    return write_trajectory_bag(tmp_path / "bag", traj, segments=segs, omit=omit,
                                experiment=Sidecar("e", f"agents:\n{agents}", "{}\n"))


def _with_gaps(traj, gaps):
    """The monitor's view: NaN in every quantity of (agent index, sample) in ``gaps``."""
    out = dataclasses.replace(traj, y=traj.y.copy(), xi_hat=traj.xi_hat.copy(), v=traj.v.copy(),
                              u=[a.copy() for a in traj.u], x=[a.copy() for a in traj.x],
                              phi=[a.copy() for a in traj.phi])
    for i, k in gaps:
        out.y[k, i] = out.xi_hat[k, i] = out.v[k, i] = np.nan
        out.u[i][k] = out.x[i][k] = out.phi[i][k] = np.nan
    return out


def _missing(gaps):
    out = {a: [] for a in NAMES}
    for i, k in gaps:
        out[NAMES[i]].append(k)
    return out


def _assert_same(a, b):
    for q in ("t", *FIELDS):
        va, vb = getattr(a, q), getattr(b, q)
        for x, y in (zip(va, vb) if isinstance(va, list) else [(va, vb)]):
            np.testing.assert_array_equal(x, y)


def test_a_complete_monitor_and_a_complete_recorder_need_no_read_back(tmp_path):
    traj = _trajectory()
    verdict = decide(tmp_path / "no-such-bag", traj, _missing([]), recorder_report=COMPLETE, num_samples=K)
    assert (verdict.source, verdict.failed, verdict.trajectory) == ("monitor", False, traj)


def test_monitor_gaps_are_filled_from_the_bag(tmp_path):
    traj = _trajectory()
    bag = _bag(tmp_path, traj)
    gaps = [(1, 3), (1, 4), (2, 20)]
    verdict = decide(bag, _with_gaps(traj, gaps), _missing(gaps), recorder_report=COMPLETE, num_samples=K)
    assert not verdict.failed and verdict.source == "bag"
    assert verdict.monitor_missing == {"b": 2, "c": 1}
    assert "'b'" not in verdict.note and "b: 2 sample(s), first [3, 4]" in verdict.note
    _assert_same(verdict.trajectory, traj)
    assert verdict.trajectory.meta["trajectory_source"] == "bag"


def test_without_a_recorder_report_the_bag_is_read_and_checked(tmp_path):
    traj = _trajectory()
    bag = _bag(tmp_path, traj)
    verdict = decide(bag, traj, _missing([]), recorder_report=None, num_samples=K)
    assert (verdict.source, verdict.failed, verdict.warnings) == ("monitor", False, [])


def test_samples_the_bag_lacks_fail_the_run_by_name(tmp_path):
    traj = _trajectory()
    bag = _bag(tmp_path, traj, omit=[(0, 7), (0, 8), (2, 0)])
    verdict = decide(bag, traj, _missing([]), recorder_report={"complete": False}, num_samples=K)
    assert verdict.failed and verdict.bag_missing == {"a": 2, "c": 1}
    assert "the bag lacks 2 sample(s), first [7, 8] of 'a'" in verdict.note
    assert "the bag lacks 1 sample(s), first [0] of 'c'" in verdict.note
    assert verdict.trajectory is traj          # the monitor's own trajectory is still whole


def test_a_sample_lost_by_both_leaves_no_trajectory(tmp_path):
    traj = _trajectory()
    bag = _bag(tmp_path, traj, omit=[(1, 5)])
    verdict = decide(bag, _with_gaps(traj, [(1, 5)]), _missing([(1, 5)]), recorder_report={"complete": False},
                     num_samples=K)
    assert verdict.failed and verdict.trajectory is None and verdict.bag_missing == {"b": 1}


@pytest.mark.parametrize("q", FIELDS[:5])
def test_a_disagreement_names_the_sample(tmp_path, q):
    traj = _trajectory()
    bag = _bag(tmp_path, traj)
    mon = _with_gaps(traj, [(0, 2)])
    value = getattr(mon, q)
    row = value[2] if isinstance(value, list) else value[:, 2]
    row[11, 0] = np.nextafter(row[11, 0], np.inf)          # one ulp: the same CDR bytes or not
    verdict = decide(bag, mon, _missing([(0, 2)]), recorder_report=COMPLETE, num_samples=K)
    assert verdict.failed and verdict.trajectory is None
    assert verdict.note.startswith(f"the monitor and the bag disagree on sample 11 of 'c': {q} = ")


def test_the_gaps_of_lost_agents_are_expected(tmp_path):
    traj = _trajectory()
    bag = _bag(tmp_path, traj, omit=[(1, k) for k in range(10, K + 1)])
    gaps = [(1, k) for k in range(12, K + 1)]
    verdict = decide(bag, _with_gaps(traj, gaps), _missing(gaps), recorder_report={"complete": False},
                     num_samples=K, lost={"b"})
    assert not verdict.failed and verdict.bag_missing == {}
