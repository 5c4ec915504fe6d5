"""consensus_core.analysis.run_report on synthetic bags whose answers are known in closed form.

The outputs are y_i(t) = c + d_i exp(-lambda t) with sum(d_i) = 0: the disagreement is exactly
(max d - min d) exp(-lambda t), the agent mean is exactly c, and the pairwise mean squared
disagreement decays at exactly 2 lambda.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from consensus_core.analysis.run_report import (
    RunReport,
    analyse_run,
    analyse_trajectory,
    mode_occupancy,
    path_segments,
    switch_count,
)
from consensus_core.bag import Sidecar, TopologySegment, read_run, write_trajectory_bag
from consensus_core.simulation.trajectory import Trajectory

LAM = 1.3
C = 0.7
D = np.array([1.0, -0.5, -0.5])  # sums to zero: the mean over agents is c at every t
H = 0.01
K = 1000  # T = 10 s
NAMES = ("a1", "a2", "a3")
RING = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=float)
PATH = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=float)

# Known timeline: mode 0 on [0,2) and [5,6.5), mode 1 on [2,5) and [6.5, inf); T = 10.
SEGMENTS = [
    TopologySegment(index=0, mode=0, valid_from=0.0, valid_until=2.0, graph_name="ring", adjacency=RING),
    TopologySegment(index=1, mode=1, valid_from=2.0, valid_until=5.0, graph_name="path", adjacency=PATH),
    TopologySegment(index=2, mode=0, valid_from=5.0, valid_until=6.5, graph_name="ring", adjacency=RING),
    TopologySegment(index=3, mode=1, valid_from=6.5, valid_until=math.inf, graph_name="path", adjacency=PATH),
]
OCC = {0: (2.0 + 1.5) / 10.0, 1: (3.0 + 3.5) / 10.0}


def _traj(k: int = K) -> Trajectory:
    t = np.arange(k + 1) * H
    y = (C + D[None, :] * np.exp(-LAM * t)[:, None])[:, :, None]
    n = len(NAMES)
    z = np.zeros((k + 1, n, 1))
    return Trajectory(
        t=t, agent_names=NAMES, y=y, xi_hat=np.concatenate([y, z], axis=2), v=z.copy(),
        u=[np.zeros((k + 1, 1)) for _ in range(n)], x=[y[:, i, :].copy() for i in range(n)],
        phi=[np.zeros((k + 1, 0)) for _ in range(n)], mode=np.zeros(k + 1, dtype=int),
    )


def _experiment(design: dict, config_extra: dict | None = None) -> Sidecar:
    config = {"name": "synthetic", "agents": [{"name": n} for n in NAMES],
              "topology": {"graphs": [{"name": "ring"}, {"name": "path"}]}}
    if config_extra:
        config["topology"].update(config_extra)
    return Sidecar("synthetic", yaml.safe_dump(config), yaml.safe_dump(design))


DESIGN = {
    "predicted_speed": LAM,
    "predicted_speed_sampled": LAM * 1.01,
    "predicted_agreement": C,
    "predicted_ms_rate_thm4": 2.0,
    "stationary_distribution": [0.5, 0.5],
}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    bag = tmp_path_factory.mktemp("analysis") / "run"
    omit = [(1, k) for k in range(100, 105)] + [(2, 500)]
    write_trajectory_bag(bag, _traj(), segments=SEGMENTS, experiment=_experiment(DESIGN), omit=omit)
    return read_run(bag)


def test_fitted_rate_equals_lambda(run):
    rep = analyse_run(run)
    assert isinstance(rep, RunReport)
    assert rep.fit is not None
    assert rep.fit.rate == pytest.approx(LAM, rel=1e-6)
    assert rep.predicted_speed == LAM
    assert abs(rep.speed_rel_error) < 1e-6
    # The sampled-data prediction (1% higher here) is compared as well.
    assert rep.speed_rel_errors["predicted_speed_sampled"] == pytest.approx(1 / 1.01 - 1, rel=1e-5)


def test_explicit_prediction_overrides_design(run):
    rep = analyse_run(run, predicted_speed=2 * LAM, predicted_agreement=C + 1.0)
    assert rep.speed_rel_error == pytest.approx(-0.5, rel=1e-6)
    assert rep.agreement_error == pytest.approx(1.0, abs=1e-12)


def test_final_agreement_equals_c(run):
    rep = analyse_run(run)
    np.testing.assert_allclose(rep.final_agreement, [C], rtol=0, atol=1e-14)
    assert rep.agreement_error < 1e-14
    expected_final = C + D * math.exp(-LAM * K * H)
    np.testing.assert_allclose(rep.final_outputs[:, 0], expected_final, rtol=0, atol=1e-15)


def test_time_to_band_is_first_grid_time_below_eps(run):
    eps = 1e-3
    rep = analyse_run(run, eps=eps)
    # e(t) = 1.5 exp(-lambda t) <= eps from t* = ln(1.5/eps)/lambda; the report gives the grid time.
    t_star = math.log(1.5 / eps) / LAM
    k_star = math.ceil(t_star / H - 1e-9)
    assert rep.time_to_band == pytest.approx(k_star * H, abs=1e-12)
    assert analyse_run(run, eps=1e-12).time_to_band == math.inf


def test_mean_square_rate_is_twice_lambda(run):
    rep = analyse_run(run)
    assert rep.fit_mean_square.rate == pytest.approx(2 * LAM, rel=1e-6)
    assert rep.ms_rate_stated == 2.0
    assert rep.ms_rate_ratio == pytest.approx(LAM, rel=1e-6)


def test_occupancy_from_known_segments(run):
    rep = analyse_run(run)
    assert rep.mode_occupancy == pytest.approx(OCC, abs=1e-12)
    assert rep.stationary_distribution == [0.5, 0.5]
    assert rep.occupancy_error == pytest.approx(0.15, abs=1e-12)
    assert rep.switch_count == 3


def test_mode_occupancy_and_switches_directly():
    occ = mode_occupancy(SEGMENTS, 0.0, 10.0, num_modes=3)
    assert occ == pytest.approx({0: 0.35, 1: 0.65, 2: 0.0}, abs=1e-12)
    # A window inside the timeline: [1, 6] -> mode 0 on [1,2) and [5,6): 2 s of 5; mode 1: 3 s.
    assert mode_occupancy(SEGMENTS, 1.0, 6.0) == pytest.approx({0: 0.4, 1: 0.6}, abs=1e-12)
    assert switch_count(SEGMENTS, 0.0, 10.0) == 3
    assert switch_count(SEGMENTS, 2.5, 4.0) == 0
    assert switch_count(SEGMENTS, 0.0, 2.0) == 0  # the switch at t = 2 is not inside (0, 2)


def test_gap_detection_finds_removed_samples(run):
    rep = analyse_run(run)
    gaps = {c.agent_name: c.missing_samples for c in rep.comm}
    assert gaps == {"a1": (), "a2": (100, 101, 102, 103, 104), "a3": (500,)}
    assert [c.message_count for c in rep.comm] == [K + 1, K + 1 - 5, K]
    # The missing rows do not disturb the fit (NaN samples are skipped).
    assert np.isnan(rep.disagreement[100]) and np.isnan(rep.disagreement[500])


def test_stationary_distribution_from_generator_when_design_has_none(tmp_path):
    # Q = [[-2, 2], [1, -1]]: pi Q = 0 gives pi = (1/3, 2/3).
    design = {k: v for k, v in DESIGN.items() if k != "stationary_distribution"}
    exp = _experiment(design, {"generator": [[-2.0, 2.0], [1.0, -1.0]]})
    bag = write_trajectory_bag(tmp_path / "gen", _traj(200), segments=SEGMENTS, experiment=exp)
    rep = analyse_run(read_run(bag))
    assert rep.stationary_distribution == pytest.approx([1 / 3, 2 / 3], abs=1e-12)


def test_missing_predictions_are_skipped_with_notes(tmp_path):
    bag = write_trajectory_bag(tmp_path / "bare", _traj(8))  # no experiment, no topology, 9 samples
    rep = analyse_run(read_run(bag))
    assert rep.fit is None and "at least 10" in rep.fit_error
    assert rep.predicted_speed is None and rep.speed_rel_error is None
    assert rep.predicted_agreement is None and rep.mode_occupancy == {}
    assert any("predicted_speed" in n for n in rep.notes)
    assert any("topology" in n for n in rep.notes)


def test_report_json_is_strict_json(run):
    rep = analyse_run(run, eps=1e-12)  # time_to_band = inf -> null
    doc = json.loads(rep.to_json())
    assert doc["time_to_band"] is None
    assert doc["fit"]["rate"] == pytest.approx(LAM, rel=1e-6)
    assert doc["mode_occupancy"] == pytest.approx({"0": 0.35, "1": 0.65}, abs=1e-12)
    assert len(doc["disagreement"]) == K + 1 and doc["disagreement"][100] is None
    assert doc["comm"][1]["missing_samples"] == [100, 101, 102, 103, 104]


def test_trajectory_report_closed_forms():
    # no bag: analyse_trajectory on the closed-form outputs; e(T)/e(0) = exp(-lambda T) exactly, the
    # worst agent is off by max|d_i| exp(-lambda T), the relative band is reached at ln(1000)/lambda
    traj = _traj()
    T = K * H
    rep = analyse_trajectory(traj, experiment={"name": "closed", "design": {"predicted_agreement": C}},
                             band_relative=1e-3)
    assert rep.disagreement_ratio == pytest.approx(math.exp(-LAM * T), rel=1e-9)
    assert rep.agreement_error_max == pytest.approx(np.max(np.abs(D)) * math.exp(-LAM * T), rel=1e-6)
    assert rep.eps == pytest.approx(1e-3 * (D.max() - D.min()), rel=1e-12)
    t_band = math.log(1e3) / LAM
    assert t_band <= rep.time_to_band < t_band + H
    head = rep.headline()
    assert head["predicted_agreement"] == C and head["experiment"] == "closed"
    assert head["disagreement_ratio"] == rep.disagreement_ratio
    json.dumps(head, allow_nan=False)  # JSON-ready as it is


def test_switching_design_adds_exact_rates_and_path_occupancy():
    # paper_switching: the exact mean-square rate of the jump-linear network is 0.519/s (h = 0.01,
    # README results table), and the reference's own path gives the occupancy (fractions sum to 1)
    from pathlib import Path

    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.reference import simulate_reference

    d = design_network(load_experiment(Path(__file__).resolve().parents[1] / "configs" / "paper_switching.yaml"))
    traj = simulate_reference(d, T=3.0)
    rep = analyse_trajectory(traj, design=d)
    assert rep.exact_ms_rate_sampled == pytest.approx(0.5186, abs=5e-4)
    assert rep.exact_ms_rate_continuous == pytest.approx(0.5189, abs=5e-4)
    assert rep.conserved_quantity_drift is None  # no conserved quantity when the graph switches
    assert sum(rep.mode_occupancy.values()) == pytest.approx(1.0, abs=1e-12)
    segs = path_segments(traj.meta["switch_times"], traj.meta["path_modes"], 3.0, d)
    assert rep.switch_count == len(segs) - 1 == len(traj.meta["switch_times"]) - 1
    assert rep.stationary_distribution == pytest.approx([0.5, 0.5])  # Q = [[-1, 1], [1, -1]]


def test_bag_completeness_names_what_a_recorded_run_lacks():
    from types import SimpleNamespace

    from consensus_core.analysis.distributed import bag_completeness

    def run(missing, samples, y):
        return SimpleNamespace(comm=[SimpleNamespace(agent_name=n, missing_samples=m) for n, m in missing.items()],
                               trajectory=SimpleNamespace(meta={"sample": np.asarray(samples)}, t=np.zeros(len(y)),
                                                          y=np.asarray(y, dtype=float)))

    assert bag_completeness(run({"a": [], "b": []}, [0, 1, 2], [[1.0], [2.0], [3.0]]), 2) is None
    assert bag_completeness(run({"a": [], "b": [1, 2]}, [0, 1, 2], [[1.0], [2.0], [3.0]]), 2) == "b: 2 missing"
    assert bag_completeness(run({"a": []}, [0, 1], [[1.0], [math.nan]]), 2) == (
        "last sample 1, expected 2; non-finite outputs")
