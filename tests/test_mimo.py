"""MIMO affine agents (Section IV) through the library: decoupling, per-channel consensus, rank condition.

Every expectation comes from outside the code under test:

* decoupling: the output derivatives are re-derived here with sympy from the YAML strings (time
  derivatives of h_l along f + G u with u a symbol vector), independently of models/linearization.py;
  the library's controller must make d y_l^(r_il) / d u_check = e_l^T (identity) and y^(r) = 0 at
  u_check = 0 (alpha_check cancelled), and for m_i > p it must be numpy's pseudo-inverse (minimum norm);
* consensus: the exact zero-order-hold discretisation of each channel's linear network (A_l, B_l, K_l
  from the closed forms of the configured poles, L from the configured edges, xi_hat(0) re-derived
  from x0), without the plants; the decay rate from its eigenvalues; the agreement value from the
  conserved quantity w^T nu_l^T xi_hat^l (w: left null vector of L).
"""

from __future__ import annotations

import copy
import functools
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import sympy as sp
import yaml

from consensus_core.analysis import metrics
from consensus_core.analysis.bag_report import summary_lines
from consensus_core.analysis.comparison import comparison_rows
from consensus_core.analysis.run_report import analyse_run, analyse_trajectory
from consensus_core.bag import Sidecar, TopologySegment, read_run, write_trajectory_bag
from consensus_core.config import load_experiment, parse_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError, LinearizationError
from consensus_core.models.linearization import decoupling_input
from consensus_core.simulation.batch import simulate_batch
from consensus_core.simulation.reference import simulate_reference
from consensus_core.simulation.trajectory import Trajectory
from consensus_core.theory import moments
from consensus_core.theory.linear_network import output_series

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "mimo_example.yaml"
RAW = yaml.safe_load(CONFIG.read_text())
# The channels' closed loops s (s - p_l) from the YAML's poles: A_l = [[0, 1], [0, p_l]], nu_l = [-p_l, 1].
POLES = [c["poles"][0] for c in RAW["design"]["channels"]]
T, H, SUBSTEPS = 10.0, 0.01, 2


@functools.lru_cache(maxsize=None)
def _design():
    return design_network(load_experiment(CONFIG))


@functools.lru_cache(maxsize=None)
def _run():
    return simulate_reference(_design(), T=T, h=H, substeps=SUBSTEPS)


def _symbolic(agent_raw):
    """States, f, G, h of one agent, parsed here with sympy (not by the config loader)."""
    X = sp.symbols(agent_raw["states"], real=True)
    loc = {s.name: s for s in X}
    f = sp.Matrix([sp.sympify(e, locals=loc) for e in agent_raw["f"]])
    G = sp.Matrix([[sp.sympify(e, locals=loc) for e in row] for row in agent_raw["g"]])
    h = [sp.sympify(e, locals=loc) for e in agent_raw["h"]]
    return X, f, G, h


def _time_derivatives(expr, X, f, G, u, k):
    """d^k/dt^k expr along x' = f + G u (u held constant)."""
    field = f + G * u
    out = [expr]
    for _ in range(k):
        out.append(sp.expand((sp.Matrix([out[-1]]).jacobian(sp.Matrix(X)) * field)[0, 0]))
    return out


# ------------------------------------------------------------------------------------------ design
def test_example_network_has_the_documented_structure():
    d = _design()
    assert d.p == 2 and d.N == 4
    assert [a.lin.m for a in d.agents] == [2, 3, 2, 3]            # m_i = p and m_i > p in one network
    assert [a.relative_degrees for a in d.agents] == [(2, 1), (2, 1), (1, 1), (1, 2)]  # as derived in the YAML
    assert [c.r for c in d.channels] == [2, 2] and d.xi_len == 4
    assert [a.lin.eta_states for a in d.agents] == [(), ("x4",), (), ()]
    # one rank-1 gain per channel, K_l = sqrt(q1 r_hat) nu_l^T with nu_l = [-p_l, 1]
    for c, p in zip(d.channels, POLES):
        np.testing.assert_allclose(c.gain.K, [[-p, 1.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(d.K, scipy.linalg.block_diag([[-POLES[0], 1.0]], [[-POLES[1], 1.0]]), atol=1e-15)
    # the effective configuration (what the launcher hands every node) round-trips through YAML
    again = parse_experiment(yaml.safe_load(d.config.to_yaml()), source="again.yaml")
    assert again.raw == d.config.raw and again.p == 2 and [a.m for a in again.agents] == [2, 3, 2, 3]


@pytest.mark.parametrize("index", range(4))
def test_decoupling_residual_is_round_off(index):
    agent_raw = RAW["agents"][index]
    a = _design().agents[index]
    X, f, G, h = _symbolic(agent_raw)
    m, p = G.shape[1], len(h)
    u = sp.Matrix(sp.symbols(f"u1:{m + 1}", real=True))
    derivs = [_time_derivatives(h[l], X, f, G, u, a.relative_degrees[l]) for l in range(p)]
    for l in range(p):  # Definition 3 (i): y_l, ..., y_l^(r_il - 1) do not depend on u
        for expr in derivs[l][:-1]:
            assert all(sp.simplify(sp.diff(expr, uj)) == 0 for uj in u)
    top = sp.Matrix([derivs[l][-1] for l in range(p)])              # [y_l^(r_il)]_l, affine in u
    top_fn = sp.lambdify([X, list(u)], top, modules="numpy")
    rng = np.random.default_rng(index)
    states = [np.asarray(agent_raw["x0"], dtype=float)] + [rng.uniform(-1.5, 1.5, len(X)) for _ in range(4)]
    for x in states:
        alpha, Pi = a.lin.alpha(x), a.lin.beta(x)
        u0 = decoupling_input(alpha, Pi, np.zeros(p))
        # at u_check = 0 the drift alpha_check is cancelled: y^(r) = 0
        assert np.max(np.abs(np.asarray(top_fn(x, u0), dtype=float).ravel())) < 1e-12
        # the Jacobian of [y_l^(r_il)] w.r.t. u_check is the identity (u is affine in u_check)
        J = np.column_stack([np.asarray(top_fn(x, decoupling_input(alpha, Pi, e)), dtype=float).ravel()
                             for e in np.eye(p)])
        np.testing.assert_allclose(J, np.eye(p), rtol=0, atol=1e-12)
        # the right inverse is the Moore-Penrose one: the minimum-norm u (numpy's pinv, an SVD)
        e = np.array([0.7, -1.3])
        np.testing.assert_allclose(decoupling_input(alpha, Pi, e), np.linalg.pinv(Pi) @ (e - alpha),
                                   rtol=0, atol=1e-12)


# ------------------------------------------------------------------------------- consensus per channel
def _laplacian():
    names = [a["name"] for a in RAW["agents"]]
    A = np.zeros((4, 4))
    for rec, snd, w in RAW["topology"]["graphs"][0]["edges"]:
        A[names.index(rec), names.index(snd)] = w
    return np.diag(A.sum(axis=1)) - A


def _xi_hat0(l):
    """[y_l(0); y_l'(0)] for r_il = 2, [y_l(0); phi(0) = 0] for r_il = 1 (re-derived from x0)."""
    out = []
    for agent_raw in RAW["agents"]:
        X, f, G, h = _symbolic(agent_raw)
        x0 = dict(zip(X, agent_raw["x0"]))
        lie_g = (sp.Matrix([h[l]]).jacobian(sp.Matrix(X)) * G).subs(x0)
        first = float(h[l].subs(x0))
        second = float((sp.Matrix([h[l]]).jacobian(sp.Matrix(X)) * f)[0, 0].subs(x0)) if lie_g.is_zero_matrix else 0.0
        out.append([first, second])
    return np.array(out)


def _channel_ad_bd_k(l):
    p = POLES[l]
    A = np.array([[0.0, 1.0], [0.0, p]])
    B = np.array([[0.0], [1.0]])
    K = np.array([[-p, 1.0]])
    M = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * H)
    return M[:2, :2], M[:2, 2:], K


def _channel_zoh(l):
    Ad, Bd, K = _channel_ad_bd_k(l)
    return np.kron(np.eye(4), Ad) - np.kron(_laplacian(), Bd @ K)   # mu = 1


def _linear_outputs(l, num_samples):
    Phi = _channel_zoh(l)
    z = _xi_hat0(l).ravel()
    y = np.empty((num_samples + 1, 4))
    for k in range(num_samples + 1):
        y[k] = z[0::2]
        z = Phi @ z
    return y


@pytest.mark.parametrize("l", [0, 1])
def test_every_channel_follows_the_exact_sampled_linear_network(l):
    traj = _run()
    y_lin = _linear_outputs(l, traj.t.size - 1)
    assert traj.y.shape == (traj.t.size, 4, 2)
    assert np.max(np.abs(traj.y[:, :, l] - y_lin)) < 1e-6


@pytest.mark.parametrize("l", [0, 1])
def test_library_linear_network_matches_the_independent_one(l):
    # theory.linear_network.output_series (from the design) against the recursion built here from the YAML
    t, y = output_series(_design(), h=H, num_samples=500, channel=l)
    assert np.max(np.abs(y - _linear_outputs(l, 500))) < 1e-12
    assert t[-1] == pytest.approx(5.0, abs=1e-12)


@pytest.mark.parametrize("l, window", [(0, (5.0, 10.0)), (1, (3.0, 8.0))])
def test_every_channel_agrees_at_its_predicted_speed(l, window):
    # The sampled-data rate from the discretised network's disagreement eigenvalues: L has the distinct
    # eigenvalues {0, 3, 3 -+ sqrt 2}, so the disagreement modes are those of Ad - gamma Bd K for the
    # three gamma != 0. Continuous speeds min(lambda_min(L) = 3 - sqrt 2, -p_l) = 0.5 and 1.586 /s.
    Ad, Bd, K = _channel_ad_bd_k(l)
    gammas = [3.0, 3.0 - np.sqrt(2), 3.0 + np.sqrt(2)]
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(_laplacian()).real), np.sort([0.0, *gammas]), atol=1e-12)
    mags = [np.abs(np.linalg.eigvals(Ad - g * Bd @ K)).max() for g in gammas]
    rate = -np.log(max(mags)) / H
    assert rate == pytest.approx(min(3 - np.sqrt(2), -POLES[l]), rel=0.02)
    pred = _design().predictions["channels"][l]
    assert pred["predicted_speed_sampled"] == pytest.approx(rate, rel=1e-9)
    traj = _run()
    fit = metrics.fit_decay_rate(traj.t, metrics.disagreement(traj.y[:, :, l]), t_start=window[0], t_end=window[1])
    assert fit.rate == pytest.approx(rate, rel=0.01)


@pytest.mark.parametrize("l", [0, 1])
def test_every_channel_agreement_value_is_the_conserved_quantity(l):
    L = _laplacian()
    evals, evecs = np.linalg.eig(L.T)
    w = np.real(evecs[:, np.argmin(np.abs(evals))])
    w = w / w.sum()                                             # w^T L = 0, sum w = 1
    nu = np.array([-POLES[l], 1.0])
    z0 = _xi_hat0(l) @ nu
    y_star = float(w @ z0 / nu[0])
    d = _design()
    assert d.predictions["predicted_agreement"][l] == pytest.approx(y_star, abs=1e-12)
    # the exact linear network converges to y*, every agent (t = 100 s: far below 1e-9)
    Phi = np.linalg.matrix_power(_channel_zoh(l), int(100.0 / H))
    assert np.max(np.abs((Phi @ _xi_hat0(l).ravel())[0::2] - y_star)) < 1e-9
    # along the nonlinear closed loop the conserved quantity stays put (to the integrator's error)
    traj = _run()
    sl = d.channels[l].slice
    c = np.einsum("kir,r,i->k", traj.xi_hat[:, :, sl], nu, w)
    assert np.max(np.abs(c - c[0])) < 1e-9 and c[0] == pytest.approx(w @ z0, abs=1e-12)
    if l == 1:  # channel 2 (1.59/s) has agreed to 1e-6 by T = 10 s; channel 1 (0.5/s) by the linear limit above
        assert np.max(np.abs(traj.y[-1, :, l] - y_star)) < 1e-6


# ------------------------------------------------------------------------------------ errors
def _raw():
    return copy.deepcopy(RAW)


def _small_raw():
    """agent1 and agent3 of the example (the two m_i = p = 2 agents) on a two-agent cycle: cheap to design."""
    raw = _raw()
    raw["agents"] = [raw["agents"][0], raw["agents"][2]]
    raw["topology"]["graphs"][0]["edges"] = [["agent1", "agent3", 1.0], ["agent3", "agent1", 1.0]]
    raw["design"]["channels"] = [{"poles": [-0.5]}, {"poles": []}]   # r_1 = max(2, 1) = 2, r_2 = max(1, 1) = 1
    return raw


def test_rank_condition_failure_names_agent_and_rank():
    raw = _small_raw()
    # agent3: Pi = G = [[x2, 0], [0, 1]], singular at x0 where x2(0) = 0: rank 1 < p = 2
    raw["agents"][1]["g"] = [["x2", "0"], ["0", "1"]]
    raw["agents"][1]["x0"] = [0.4, 0.0]
    with pytest.raises(LinearizationError, match=r"rank Pi_i\(x0\) = 1 < p = 2") as ei:
        design_network(parse_experiment(raw, source="mimo.yaml"))
    assert ei.value.agent == "agent3" and "Definition 3 (ii)" in str(ei.value)
    assert "agent 'agent3'" in str(ei.value)
    # away from x2 = 0 the same agent is fine: the check is made at the initial state
    raw["agents"][1]["x0"] = [0.4, 0.5]
    assert design_network(parse_experiment(raw, source="mimo.yaml")).agents[1].relative_degrees == (1, 1)


def test_channel_without_any_input_is_named():
    raw = _small_raw()
    raw["agents"][0]["g"][2] = ["0", "0"]           # nothing reaches y_2 = x3 of agent1 (x3' = -x3)
    with pytest.raises(LinearizationError, match=r"output channel 1 \(h_2 = x3\): relative degree undefined") as ei:
        design_network(parse_experiment(raw, source="mimo.yaml"))
    assert ei.value.agent == "agent1"


@pytest.mark.parametrize("edit, key, agent, match", [
    (lambda r: r["agents"][1].update(h=["x1"]), "agents[1].h", "agent2", r"same number of outputs p"),
    (lambda r: r["agents"][2].update(g=[["1"], ["0"]]), "agents[2].g", "agent3", r"m_i >= p"),
    (lambda r: r["agents"][0].update(g=[["0", "0"], "1", ["0.3", "1"]]), "agents[0].g", "agent1", r"a mix"),
    (lambda r: r["agents"][0].update(g=[["0", "0"], ["1"], ["0.3", "1"]]), "agents[0].g[1]", "agent1",
     r"m = 2 entries"),
    (lambda r: r["design"].update(channels=[{"poles": [-1.0]}]), "design.channels", None, r"p = 2"),
    (lambda r: r["design"]["channels"].__setitem__(0, {"poles": [-1.0], "zeros": [1]}), "design.channels[0]",
     None, r"unknown key"),
])
def test_bad_mimo_config_is_a_named_config_error(edit, key, agent, match):
    raw = _raw()
    edit(raw)
    with pytest.raises(ConfigError, match=match) as ei:
        parse_experiment(raw, source="mimo.yaml")
    assert ei.value.source == "mimo.yaml" and ei.value.key == key and ei.value.agent == agent


def test_channel_polynomial_of_the_wrong_length_names_the_channel():
    raw = _small_raw()
    raw["design"]["channels"][1] = {"poles": [-1.0, -2.0]}
    with pytest.raises(ConfigError, match=r"output channel 1: network relative degree r_2 = .* = 1") as ei:
        design_network(parse_experiment(raw, source="mimo.yaml"))
    assert ei.value.key == "design.channels[1]"


def test_one_default_polynomial_serves_every_channel():
    raw = _small_raw()          # r_1 = max(2, 1) = 2, r_2 = max(1, 1) = 1: one pole for channel 0, none for 1
    del raw["design"]["channels"]
    raw["design"]["poles"] = [-2.0]
    with pytest.raises(ConfigError, match=r"output channel 1: .* r_2 = .* = 1, so expected 0 non-zero poles"):
        design_network(parse_experiment(raw, source="mimo.yaml"))
    raw = _raw()                # the full example: r_1 = r_2 = 2
    del raw["design"]["channels"]
    raw["design"]["poles"] = [-2.0]
    d = design_network(parse_experiment(raw, source="mimo.yaml"))
    assert [c.target.poles for c in d.channels] == [(-2.0,), (-2.0,)]


def test_run_report_has_every_channel():
    # the analysis (fit, predictions, agreement) per channel, against the test's own numbers above
    d, traj = _design(), _run()
    rep = analyse_trajectory(traj, design=d)
    assert [c.channel for c in rep.channels] == [0, 1]
    for c in rep.channels:
        e = metrics.disagreement(traj.y[:, :, c.channel])
        np.testing.assert_array_equal(c.disagreement, e)
        assert c.speed_predictions["predicted_speed"] == pytest.approx(min(3 - np.sqrt(2), -POLES[c.channel]),
                                                                       rel=1e-12)
        assert c.conserved_quantity_drift < 1e-9
    assert rep.channels[1].agreement_error < 1e-6      # channel 1 has agreed by T (see above)
    head = rep.headline()
    assert [ch["channel"] for ch in head["channels"]] == [0, 1]
    assert "channels" in rep.to_dict() and len(rep.to_dict()["channels"][0]["disagreement"]) == traj.t.size
    rows = [r[0] for r in comparison_rows(rep)]
    assert "channel 0: speed [1/s]" in rows and "channel 1: speed [1/s]" in rows
    lines = summary_lines(rep)
    assert any(line.startswith("  channel 0: speed measured") for line in lines)
    assert any(line.startswith("  channel 1: speed measured") for line in lines)


def test_bag_round_trip_keeps_every_channel(tmp_path):
    # the reference run written as a bag (the runtime's topics and messages), read back and analysed
    # from the bag alone (its embedded design_yaml): every field per channel survives, and so do the
    # per-channel predictions
    d, traj = _design(), _run()
    short = Trajectory(t=traj.t[:301], agent_names=traj.agent_names, y=traj.y[:301], xi_hat=traj.xi_hat[:301],
                       v=traj.v[:301], u=[u[:301] for u in traj.u], x=[x[:301] for x in traj.x],
                       phi=[q[:301] for q in traj.phi], mode=traj.mode[:301])
    seg = TopologySegment(index=0, mode=0, valid_from=0.0, valid_until=float("inf"),
                          graph_name=d.graph_names[0], adjacency=d.adjacencies[0])
    exp = Sidecar(d.config.name, d.config.to_yaml(), d.to_yaml())
    bag = write_trajectory_bag(tmp_path / "mimo", short, segments=[seg], experiment=exp)
    run = read_run(bag)
    for name in ("y", "xi_hat", "v"):
        np.testing.assert_array_equal(getattr(run.trajectory, name), getattr(short, name))
    for name in ("u", "x", "phi"):
        for a, b in zip(getattr(run.trajectory, name), getattr(short, name)):
            np.testing.assert_array_equal(a, b)
    rep = analyse_run(run)
    assert [c.speed_predictions["predicted_speed"] for c in rep.channels] == pytest.approx(
        [min(3 - np.sqrt(2), -p) for p in POLES], rel=1e-12)
    assert [c.predicted_agreement for c in rep.channels] == pytest.approx(d.predictions["predicted_agreement"],
                                                                          abs=1e-15)


def test_one_output_two_inputs_is_decoupled_by_the_minimum_norm_input():
    # p = 1 with m_i = 2 (Definition 3 with p < m_i) next to a one-input agent: Pi is a 1 x 2 row, the
    # right inverse Pi^T / (Pi Pi^T); the outputs follow the exact linear network as for any channel
    raw = {"name": "p1m2", "agents": [
        {"name": "a", "states": ["x1", "x2"], "f": ["x2", "-x1"], "g": [["0", "0"], ["1", "1 + x1**2"]],
         "h": "x1", "x0": [1.0, 0.0]},
        {"name": "b", "states": ["x1"], "f": ["-x1**3"], "g": ["1"], "h": "x1", "x0": [-0.5]}],
        "design": {"poles": [-2.0]},
        "topology": {"graphs": [{"edges": [["a", "b", 1.0], ["b", "a", 1.0]]}]}}
    d = design_network(parse_experiment(raw, source="p1m2.yaml"))
    a = d.agents[0]
    assert d.p == 1 and a.lin.m == 2 and a.lin.mimo and a.relative_degrees == (2,)
    x = np.array([0.3, -0.2])
    Pi = a.lin.beta(x)
    np.testing.assert_allclose(Pi, [[1.0, 1.09]], rtol=0, atol=1e-15)       # [L_g1 L_f h, L_g2 L_f h] = [1, 1 + x1^2]
    u = decoupling_input(a.lin.alpha(x), Pi, np.array([0.4]))
    np.testing.assert_allclose(u, np.linalg.pinv(Pi) @ (0.4 - a.lin.alpha(x)), rtol=0, atol=1e-14)
    traj = simulate_reference(d, T=2.0, h=0.01, substeps=2)
    assert traj.u[0].shape == (201, 2) and traj.u[1].shape == (201, 1)
    _, y = output_series(d, h=0.01, num_samples=200)
    assert np.max(np.abs(traj.y[:, :, 0] - y)) < 1e-6


def test_switching_channels_have_the_exact_mean_square_rates_of_their_siso_networks():
    # After decoupling, channel l is the jump-linear network of double integrators with the closed loop
    # s (s - p_l) on the same Markov-switching graphs: its exact mean-square rates are those of that
    # SISO network (designed separately here, x1' = x2, x2' = u, y = x1; the SISO moments are checked
    # against closed forms in test_moments.py).
    names = [a["name"] for a in RAW["agents"]]
    ring = [[names[(k + 1) % 4], names[k]] for k in range(4)]
    topology = {"graphs": [{"name": "ring", "edges": ring}, {"name": "ring_back", "edges": [e[::-1] for e in ring]}],
                "generator": [[-1.0, 1.0], [2.0, -2.0]]}
    raw = _raw()
    raw["topology"] = copy.deepcopy(topology)
    d = design_network(parse_experiment(raw, source="mimo_switching.yaml"))
    rep = analyse_trajectory(simulate_reference(d, T=0.5, substeps=1), design=d)
    for l, p in enumerate(POLES):
        siso = {"name": f"siso{l}", "agents": [
            {"name": n, "states": ["x1", "x2"], "f": ["x2", "0"], "g": ["0", "1"], "h": "x1", "x0": [float(k), 0.0]}
            for k, n in enumerate(names)], "design": {"poles": [p]}, "topology": copy.deepcopy(topology)}
        ds = design_network(parse_experiment(siso, source=f"siso{l}.yaml"))
        assert rep.channels[l].exact_ms_rate_sampled == pytest.approx(moments.ms_rate_sampled(ds, H), rel=1e-10)
        assert rep.channels[l].exact_ms_rate_continuous == pytest.approx(moments.ms_rate_continuous(ds), rel=1e-10)
        assert d.predictions["channels"][l]["predicted_ms_rate_thm4"] == pytest.approx(
            ds.predictions["predicted_ms_rate_thm4"], rel=1e-12)
    assert rep.exact_ms_rate_sampled == min(c.exact_ms_rate_sampled for c in rep.channels)


def test_batch_engine_refuses_mimo():
    with pytest.raises(ConfigError, match="single-input single-output agents only"):
        simulate_batch(_design(), runs=2, T=0.1)
