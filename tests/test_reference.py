"""consensus_core.simulation.reference against answers it does not produce itself.

* Thm 2 (eq. 13): the output disagreement on the fixed graph of paper_fixed.yaml decays at the
  consensus speed min{mu sqrt(q1 r_hat) B^T nu Re lambda_min(L), lambda_min(-A)} (1.0/s for mu = 1,
  0.15/s for mu = 0.1, 0.015/s for mu = 0.01; 1.0/s for q1 = 10, 100);
* the agreement value y* = sum_i w_i nu^T xi_hat_i(0) / nu_1 (w^T L = 0), from the conserved quantity;
* z_i = nu^T xi_hat_i obeys z_i' = v_i exactly (nu^T A = 0, nu^T B = 1), so under the zero-order hold
  z(t_{k+1}) = (I - h mu L_sigma(t_k)) z(t_k) exactly (K = nu^T for q1 = r_hat = 1): a closed form
  for every sample;
* the message conventions of Trajectory (v, u rows) recomputed from the library calls a node makes.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest

from consensus_core.analysis import metrics
from consensus_core.network import graphs
from consensus_core.design import predictions
from consensus_core.simulation.agent_step import AgentStepper, cooperative_input
from consensus_core.config import load_experiment, parse_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError, MarkovError, SimulationError
from consensus_core.network.markov import MarkovPath, sample_path_from_seed
from consensus_core.simulation.reference import reference_step, sample_times, simulate_reference

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@functools.lru_cache(maxsize=None)
def _design(name: str, mu: float | None = None, q1: float | None = None):
    design = {k: v for k, v in (("mu", mu), ("q1", q1)) if v is not None}
    return design_network(load_experiment(CONFIGS / f"{name}.yaml", overrides={"design": design} if design else None))


# Fixed-graph cases: (id, mu, q1, T, h, substeps). T is long enough for the disagreement to drop below
# 1e-3 of its initial value (3.3 decades at the slowest speed 0.015/s: T = 500 s) and, where a 1e-6
# agreement check is made, below 1e-7 (mu = 0.1: 0.15/s -> T = 120 s). h = 0.05 with 2 RK4 substeps for
# the long runs keeps them fast; test_coarse_sampling_is_accurate_enough shows why that suffices.
FIXED_CASES = [
    ("mu1", 1.0, None, 20.0, 0.01, 4),
    ("mu0.1", 0.1, None, 120.0, 0.05, 2),
    ("mu0.01", 0.01, None, 500.0, 0.05, 2),
    ("q1_10", None, 10.0, 20.0, 0.01, 4),
    ("q1_100", None, 100.0, 20.0, 0.01, 4),
]
CASE_IDS = [c[0] for c in FIXED_CASES]


@functools.lru_cache(maxsize=None)
def _fixed_run(case_id: str):
    _, mu, q1, T, h, substeps = next(c for c in FIXED_CASES if c[0] == case_id)
    d = _design("paper_fixed", mu=mu, q1=q1)
    return d, simulate_reference(d, T=T, h=h, substeps=substeps)


# ---------------------------------------------------------------- grid and record conventions


def test_sample_times_are_k_times_h_not_accumulated():
    # t_k must be the float k*h (what every node computes from its sample counter); accumulating h
    # drifts (sum of 0.1 ten times != 1.0), so compare bit for bit with k*h.
    d = _design("paper_fixed")
    traj = simulate_reference(d, T=3.0, h=0.1, substeps=1)
    assert traj.t.shape == (31,)
    assert [float(x) for x in traj.t] == [k * 0.1 for k in range(31)]
    assert np.array_equal(traj.t, sample_times(dataclasses.replace(d.config.simulation, T=3.0, h=0.1)))


def test_records_follow_the_message_convention():
    # Row k: state at t_k; v[k+1] = v_k recomputed with the exact node call; u[k+1] = plant_input at the
    # state at t_{k+1} with the held v_k; zeros in row 0. Bitwise: the same calls on the same numbers.
    d = _design("paper_switching")
    traj = simulate_reference(d, T=2.0, seed=1)
    st = [AgentStepper(a, h=d.config.simulation.h, substeps=d.config.simulation.substeps) for a in d.agents]
    assert np.all(traj.v[0] == 0.0) and all(np.all(u[0] == 0.0) for u in traj.u)
    for k in range(traj.num_samples - 1):
        a = d.adjacencies[traj.mode[k]]
        for i, ag in enumerate(d.agents):
            s = np.concatenate([traj.x[i][k], traj.phi[i][k]])
            assert np.array_equal(traj.xi_hat[k, i], st[i].xi_hat(s))
            assert np.array_equal(traj.y[k, i], st[i].output(s))
            nb = {j: traj.xi_hat[k, j] for j in ag.in_neighbours}
            v = cooperative_input(d.K, d.mu, a[i], traj.xi_hat[k, i], nb)
            assert np.array_equal(traj.v[k + 1, i], v)
            s1 = np.concatenate([traj.x[i][k + 1], traj.phi[i][k + 1]])
            assert np.array_equal(traj.u[i][k + 1], st[i].plant_input(s1, v))
    path = sample_path_from_seed(d.generator, horizon=2.0, initial_mode=0, seed=1)
    assert [traj.mode[k] for k in range(traj.num_samples)] == [path.mode_at(t) for t in traj.t]
    assert traj.meta["engine"] == "reference" and traj.meta["seed"] == 1
    assert traj.meta["switch_times"] == path.switch_times.tolist()


def test_node_style_loop_reproduces_reference_bitwise():
    # What a distributed runtime does: per agent only AgentStepper + cooperative_input with the
    # in-neighbours' xi_hat(t_k) in ascending j. It must give the reference's numbers bit for bit.
    d = _design("paper_switching")
    traj = simulate_reference(d, T=1.0, seed=3)
    sim = d.config.simulation
    steppers = [AgentStepper(a, h=sim.h, substeps=sim.substeps) for a in d.agents]
    s = [st.initial_state() for st in steppers]
    for k in range(traj.num_samples - 1):
        xi = [st.xi_hat(si) for st, si in zip(steppers, s)]
        a = d.adjacencies[traj.mode[k]]
        v = [cooperative_input(d.K, d.mu, a[i], xi[i], {j: xi[j] for j in ag.in_neighbours})
             for i, ag in enumerate(d.agents)]
        s = [st.advance(si, vi, t=k * sim.h) for st, si, vi in zip(steppers, s, v)]
    for i in range(d.N):
        assert np.array_equal(np.concatenate([traj.x[i][-1], traj.phi[i][-1]]), s[i])
    # reference_step is the same sample as a function
    s0 = [st.initial_state() for st in steppers]
    xi0, v0, s1 = reference_step(d, steppers, s0, int(traj.mode[0]), 0.0)
    assert np.array_equal(np.array(xi0), traj.xi_hat[0]) and np.array_equal(np.array(v0), traj.v[1])


def test_progress_callback_sees_every_sample():
    d = _design("paper_fixed")
    seen = []
    traj = simulate_reference(d, T=0.5, h=0.1, substeps=1, progress=lambda k, K: seen.append((k, K)))
    assert seen == [(k, 5) for k in range(1, 6)] and traj.num_samples == 6


# ---------------------------------------------------------------- fixed graph: Thm 2


@pytest.mark.parametrize("case_id", CASE_IDS)
def test_fixed_graph_reaches_output_consensus(case_id):
    # Thm 2: consensus for any mu > 0; by T the disagreement is below 1e-3 of its initial value.
    _, traj = _fixed_run(case_id)
    e = metrics.disagreement(traj.y)
    assert e[0] == pytest.approx(2.8)  # y_i(0) = x_{i,2}(0) spread over [-1.2, 1.6]
    assert e[-1] < 1e-3 * e[0]


@pytest.mark.parametrize("case_id", CASE_IDS)
def test_fixed_graph_decay_rate_matches_thm2_speed(case_id):
    # The fitted exponential rate of the output disagreement equals the consensus speed (eq. 13):
    # mu = 1: min(1.5, 1) = 1.0/s (the pole -1 of A); mu = 0.1: 0.15/s; mu = 0.01: 0.015/s;
    # q1 = 10, 100: min(1.5 sqrt(q1), 1) = 1.0/s. Within 2%. The slowest competing modes
    # (mu = 0.01: 0.02/s from the next Laplacian eigenvalue 2) bias the fit by < 2% on these windows.
    d, traj = _fixed_run(case_id)
    expected = {"mu1": 1.0, "mu0.1": 0.15, "mu0.01": 0.015, "q1_10": 1.0, "q1_100": 1.0}[case_id]
    assert d.predictions["predicted_speed"] == pytest.approx(expected, rel=1e-9)
    fit = metrics.fit_decay_rate(traj.t, metrics.disagreement(traj.y))
    assert fit.rate == pytest.approx(d.predictions["predicted_speed"], rel=0.02)
    assert fit.r_squared > 0.99


@pytest.mark.parametrize("case_id", CASE_IDS)
def test_fixed_graph_agreement_value(case_id):
    # All outputs converge to y* = sum_i w_i nu^T xi_hat_i(0) / nu_1 = 0.625 (w = [0.75, 0.25, 0, 0, 0]).
    # Where the disagreement at T is < 1e-7 the outputs must be within 1e-6 of y*; for mu = 0.01
    # (disagreement 1.5e-3 at T = 500 s) within the consensus band 1e-3 * e(0).
    d, traj = _fixed_run(case_id)
    y_star = d.predictions["predicted_agreement"]
    assert y_star == pytest.approx(0.625, abs=1e-12)
    e = metrics.disagreement(traj.y)
    dev = np.max(np.abs(traj.y[-1, :, 0] - y_star))
    if e[-1] < 1e-7:
        assert dev < 1e-6
        assert metrics.final_value(traj.y)[0] == pytest.approx(y_star, abs=1e-6)
    else:
        assert case_id == "mu0.01"
        assert dev < 1e-3 * e[0]


@pytest.mark.parametrize("case_id", CASE_IDS)
def test_conserved_quantity_along_sampled_run(case_id):
    # sum_i w_i nu^T xi_hat_i(t_k) is invariant under the ZOH scheme (w^T L = 0 and z_i' = v_i held);
    # agents 1 and 2 (w > 0) have xi linear in x, so RK4 integrates z exactly: drift is round-off.
    d, traj = _fixed_run(case_id)
    w = graphs.left_null_vector(d.adjacencies[0])
    c = (traj.xi_hat @ d.target.nu) @ w
    assert np.max(np.abs(c - c[0])) < 1e-10
    assert c[0] / d.target.nu[0] == pytest.approx(d.predictions["predicted_agreement"], abs=1e-12)


def test_coarse_sampling_is_accurate_enough():
    # Why h = 0.05 (2 substeps) is fine for the long mu = 0.1, 0.01 runs:
    # (a) the exact discretisation of the linearized network moves the disagreement rate by < 0.5%
    #     (0.38% for mu = 0.1, 0.04% for mu = 0.01; vs the 2% tolerance of the rate test);
    # (b) on the prefix [0, 100] s of mu = 0.01 the disagreement with h = 0.05 and h = 0.025 differ by
    #     < 1e-3 relative (ZOH error O(h)), far below the margins of the consensus and rate checks.
    for mu in (0.1, 0.01):
        d = _design("paper_fixed", mu=mu)
        rate = predictions.sampled_disagreement_rate(d.target.A, d.target.B, d.K, d.mu, d.adjacencies[0], 0.05)
        assert rate == pytest.approx(d.predictions["predicted_speed"], rel=5e-3)
    d, coarse = _fixed_run("mu0.01")
    fine = simulate_reference(d, T=100.0, h=0.025, substeps=2)
    n = 2001  # t = 0 .. 100 s at h = 0.05
    e_coarse = metrics.disagreement(coarse.y[:n])
    e_fine = metrics.disagreement(fine.y[::2])
    assert np.allclose(coarse.t[:n], fine.t[::2], rtol=0.0, atol=1e-12)
    assert np.max(np.abs(e_coarse - e_fine) / e_fine) < 1e-3


# ---------------------------------------------------------------- closed form of z = nu^T xi_hat


def test_zoh_recursion_of_z_is_exact():
    # z(t_{k+1}) = (I - h mu L_{sigma(t_k)}) z(t_k) for every sample (K = nu^T here). Agents with linear
    # xi(x) satisfy it to round-off; agent3 (xi nonlinear in x) to its RK4 error (~1e-13 at h = 0.01).
    d = _design("paper_switching")
    traj = simulate_reference(d, T=10.0, seed=1)
    h, mu = traj.meta["h"], d.mu
    assert np.allclose(d.K, d.target.nu[None, :])
    z = traj.xi_hat @ d.target.nu
    Ls = [graphs.laplacian(a) for a in d.adjacencies]
    pred = np.array([z[k] - h * mu * Ls[traj.mode[k]] @ z[k] for k in range(traj.num_samples - 1)])
    assert np.max(np.abs(z[1:] - pred)) < 1e-10
    assert len(set(traj.mode.tolist())) == 2  # both graphs were used


# ---------------------------------------------------------------- switching topology


def test_switching_reaches_consensus_seed1():
    # Thm 4 setting (paper_switching.yaml, seed 1, T = 30 s): neither graph has a spanning tree, their
    # union (a directed ring) does; the outputs still agree: disagreement at T < 1e-3 x initial.
    d = _design("paper_switching")
    traj = simulate_reference(d)
    e = metrics.disagreement(traj.y)
    assert traj.meta["seed"] == 1 and traj.t[-1] == pytest.approx(30.0)
    assert e[-1] < 1e-3 * e[0]


def test_same_seed_is_bitwise_reproducible_and_seeds_differ():
    d = _design("paper_switching")
    a = simulate_reference(d, T=5.0, seed=7)
    b = simulate_reference(d, T=5.0, seed=7)
    for name in ("t", "y", "xi_hat", "v", "mode"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for i in range(d.N):
        assert np.array_equal(a.x[i], b.x[i]) and np.array_equal(a.phi[i], b.phi[i]) and np.array_equal(a.u[i], b.u[i])
    c = simulate_reference(d, T=5.0, seed=8)
    assert not np.array_equal(a.mode, c.mode)
    assert not np.array_equal(a.y, c.y)


def test_explicit_path_is_used():
    # A hand-made path: G1 on [0, 1), G2 on [1, 2]. Samples at t_k >= 1 use mode 1 (right-continuous).
    d = _design("paper_switching")
    path = MarkovPath(switch_times=np.array([0.0, 1.0]), modes=np.array([0, 1]), horizon=2.0, num_modes=2)
    traj = simulate_reference(d, T=2.0, h=0.25, substeps=2, path=path)
    assert traj.mode.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 1]
    assert traj.meta["switch_times"] == [0.0, 1.0]


def test_fixed_graph_uses_mode_zero():
    d = _design("paper_fixed")
    traj = simulate_reference(d, T=1.0)
    assert np.all(traj.mode == 0) and traj.meta["switch_times"] == [0.0]


# ---------------------------------------------------------------- errors


def test_invalid_arguments_raise_named_errors():
    d = _design("paper_switching")
    with pytest.raises(ConfigError, match="h"):
        simulate_reference(d, h=0.0)
    with pytest.raises(ConfigError, match="h <= horizon"):
        simulate_reference(d, T=0.1, h=0.2)
    with pytest.raises(ConfigError, match="substeps"):
        simulate_reference(d, T=1.0, substeps=0)
    with pytest.raises(ConfigError, match="seed"):
        simulate_reference(d, T=1.0, seed=-1)
    short = MarkovPath(switch_times=np.array([0.0]), modes=np.array([0]), horizon=1.0, num_modes=2)
    with pytest.raises(MarkovError, match="covering"):
        simulate_reference(d, T=2.0, path=short)
    bad = MarkovPath(switch_times=np.array([0.0, 0.5]), modes=np.array([0, 2]), horizon=2.0)
    with pytest.raises(MarkovError, match="modes in 0..1"):
        simulate_reference(d, T=2.0, path=bad)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_finite_escape_raises_simulation_error():
    # eta' = x1**3 + x2 from x1(0) = 3 escapes in finite time (~1/18 s): the integrator must stop with a
    # SimulationError naming the agent, not return inf/NaN.
    cfg = parse_experiment({
        "name": "escape",
        "agents": [
            {"name": "bad", "states": ["x1", "x2", "x3"], "f": ["x1**3 + x2", "x3", "0"], "g": ["0", "0", "1"],
             "h": "x2", "x0": [3.0, 0.0, 0.0]},
            {"name": "good", "states": ["x1", "x2", "x3"], "f": ["-x1 + x2", "x3", "0"], "g": ["0", "0", "1"],
             "h": "x2", "x0": [0.0, 1.0, 0.0]},
        ],
        "design": {"b": [2.0]},
        "topology": {"graphs": [{"name": "G", "edges": [["bad", "good"], ["good", "bad"]]}]},
        "simulation": {"T": 2.0, "h": 0.01, "substeps": 1},
    })
    with pytest.raises(SimulationError, match="'bad'"):
        simulate_reference(design_network(cfg))


# ---------------------------------------------------------------- the example script and the facade


def test_run_report_of_the_reference_run():
    # consensus_core.analysis on the reference trajectory (what scripts/run_example.py --engine reference
    # prints): numbers recomputed here from the trajectory itself and from the paper's closed forms
    from consensus_core.analysis.run_report import analyse_trajectory

    d = _design("paper_fixed")
    traj = simulate_reference(d, T=3.0)
    rep = analyse_trajectory(traj, design=d, band_relative=1e-3)
    y = traj.y[:, :, 0]
    spread = y.max(axis=1) - y.min(axis=1)   # output disagreement, by hand
    head = rep.headline()
    assert head["disagreement_initial"] == pytest.approx(2.8, rel=1e-12)   # x0 of the config
    assert head["disagreement_final"] == pytest.approx(spread[-1], rel=1e-12)
    assert rep.disagreement_ratio == pytest.approx(spread[-1] / spread[0], rel=1e-12)
    assert rep.eps == pytest.approx(2.8e-3, rel=1e-12)
    assert head["predicted_agreement"] == pytest.approx(0.625, rel=1e-12)  # sum_i w_i nu^T xi_hat_i(0) / nu_1
    assert rep.agreement_error_max == pytest.approx(np.max(np.abs(y[-1] - 0.625)), rel=1e-12)
    # sum_i w_i nu^T xi_hat_i is invariant under the closed loop (w: left null vector of L)
    w = graphs.left_null_vector(d.adjacencies[0])
    c = (traj.xi_hat @ d.target.nu) @ w
    assert rep.conserved_quantity_drift == pytest.approx(np.max(np.abs(c - c[0])), abs=1e-15)
    assert rep.conserved_quantity_drift < 1e-12
    assert rep.exact_ms_rate_sampled is None  # fixed graph: no mean-square comparison


def test_facade_functions():
    import consensus_core

    d = _design("paper_fixed")
    a = consensus_core.simulate_reference(d, T=0.5)
    assert np.array_equal(a.y, simulate_reference(d, T=0.5).y)
