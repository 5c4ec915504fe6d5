"""Tests of consensus_core.design.network_design: the whole design of the paper's example (Section V) reproduced from
independent numbers, the assumption checks (A1, A4, Markov chain, Thm 1) and the design record."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from consensus_core.config import load_experiment, parse_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import AssumptionError, ConfigError, MarkovError
from models import paper_agents, paper_config, paper_switching_config, ring_edges, two_agent_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture(scope="module")
def paper_fixed():
    return design_network(load_experiment(CONFIGS / "paper_fixed.yaml"))


@pytest.fixture(scope="module")
def paper_switching():
    return design_network(load_experiment(CONFIGS / "paper_switching.yaml"))


# --------------------------------------------------------------------------- the paper's example


def test_paper_fixed_design_numbers(paper_fixed):
    # Section V: relative degrees {2,2,3,2,2} -> r = 3; b = (2, 3), nu = [2, 3, 1]; q1 = r_hat = 1 -> K = nu^T
    d = paper_fixed
    assert d.r == 3 and d.N == 5
    assert [a.r_i for a in d.agents] == [2, 2, 3, 2, 2]
    np.testing.assert_array_equal(d.K, [[2.0, 3.0, 1.0]])
    np.testing.assert_array_equal(d.target.nu, [2.0, 3.0, 1.0])
    assert [a.comp.order for a in d.agents] == [1, 1, 0, 1, 1]   # phi_i in R^{r - r_i}
    assert not d.switching and d.mu == 1.0


def test_paper_fixed_predicted_speed(paper_fixed):
    # min{mu sqrt(q1 r_hat) B^T nu Re lambda_min(L), lambda_min(-A)} = min{1.5, 1} = 1 (the paper's text
    # says lambda_min(-A) = 2 and speed 1.5, but lambda(A) = {0, -1, -2})
    p = paper_fixed.predictions
    assert p["predicted_speed"] == pytest.approx(1.0, abs=1e-9)
    assert p["predicted_speed_formula"] == pytest.approx(1.0, abs=1e-12)
    assert p["lambda_min_neg_A"] == pytest.approx(1.0, abs=1e-12)
    assert p["lambda_min_L"] == pytest.approx([1.5, 0.0], abs=1e-9)
    # sampled (h = 0.01): the pole -1 survives sampling exactly (e^{-h}), the network modes are faster
    assert p["predicted_speed_sampled"] == pytest.approx(1.0, abs=1e-9)


def test_paper_fixed_predicted_agreement(paper_fixed):
    # w^T L = 0 with w = [0.75, 0.25, 0, 0, 0] (checked here on the configured graph);
    # y* = sum_i w_i nu^T xi_hat_i(0) / nu_1 with xi_hat_i(0) = [xi_i(x0); phi_i = 0]
    a = paper_fixed.adjacencies[0]
    L = np.diag(a.sum(axis=1)) - a
    w = np.array([0.75, 0.25, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(w @ L, 0.0, atol=1e-15)
    # agents 1, 2 (xi = (x2, x3)): x0 = (0.5, 1.0, 0.0) -> [1, 0, 0]; (-0.3, -0.8, 0.2) -> [-0.8, 0.2, 0]
    z1 = 2.0 * 1.0 + 3.0 * 0.0 + 1.0 * 0.0
    z2 = 2.0 * -0.8 + 3.0 * 0.2 + 1.0 * 0.0
    expected = (0.75 * z1 + 0.25 * z2) / 2.0      # = 0.625
    assert paper_fixed.predictions["predicted_agreement"] == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(0.625, rel=1e-15)


def test_neighbours_match_the_edges(paper_fixed):
    # receiver <- sender edges of configs/paper_fixed.yaml (0-based indices)
    edges = {(0, 1), (1, 0), (2, 0), (2, 1), (3, 2), (3, 4), (4, 1), (4, 3)}
    for a in paper_fixed.agents:
        assert set(a.in_neighbours) == {j for (i, j) in edges if i == a.index}
        assert set(a.out_neighbours) == {i for (i, j) in edges if j == a.index}
        assert list(a.in_neighbours) == sorted(a.in_neighbours)


def test_initial_states(paper_fixed):
    # s0 = [x0; phi0 = 0], xi_hat0 = [xi(x0); phi0]; agent 3: xi = [x2, x2^2 + x3, x1 + 2 x2^3 + 3 x2 x3]
    a3 = paper_fixed.agents[2]
    np.testing.assert_array_equal(a3.s0, [0.2, 0.4, -0.1])
    np.testing.assert_allclose(a3.xi_hat0, [0.4, 0.16 - 0.1, 0.2 + 2 * 0.064 + 3 * 0.4 * -0.1], rtol=1e-14)
    a1 = paper_fixed.agents[0]
    np.testing.assert_array_equal(a1.s0, [0.5, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(a1.xi_hat0, [1.0, 0.0, 0.0])


def test_paper_switching_design(paper_switching):
    # Section V.B: pi = [1/2, 1/2] for Q = [[-1, 1], [1, -1]]; Thm 4 rate 0.5 (2 - 2 cos(2 pi / 5)) (ring union)
    d = paper_switching
    assert d.switching and d.graph_names == ("G1", "G2")
    np.testing.assert_allclose(d.stationary, [0.5, 0.5], rtol=1e-12)
    assert d.predictions["predicted_ms_rate_thm4"] == pytest.approx(0.5 * (2 - 2 * np.cos(2 * np.pi / 5)), rel=1e-12)
    # subscriptions are the union graph: agent i listens to agent i-1 (mod 5)
    assert [a.in_neighbours for a in d.agents] == [(4,), (0,), (1,), (2,), (3,)]
    assert [a.out_neighbours for a in d.agents] == [(1,), (2,), (3,), (4,), (0,)]


def test_design_of_the_factory_config_matches_the_shipped_file(paper_fixed):
    # tests/models.py types the paper's example independently of configs/paper_fixed.yaml
    d = design_network(parse_experiment(paper_config()))
    np.testing.assert_array_equal(d.adjacencies[0], paper_fixed.adjacencies[0])
    assert d.predictions == paper_fixed.predictions   # same inputs, same arithmetic: identical numbers


# ------------------------------------------------------------------------------- assumptions


def test_a1_graph_without_spanning_tree():
    # agents 1 and 3 both lack in-edges from the rest: two roots, no spanning tree (assumption A1)
    cfg = paper_config()
    cfg["topology"]["graphs"][0]["edges"] = [["agent2", "agent1"], ["agent4", "agent3"], ["agent5", "agent4"]]
    with pytest.raises(AssumptionError, match="A1") as ei:
        design_network(parse_experiment(cfg))
    assert ei.value.assumption == "A1"


def test_a4_union_not_balanced():
    # dropping agent1 <- agent5 leaves the union a directed path 1 -> 2 -> ... -> 5: spanning tree, not balanced
    cfg = paper_switching_config()
    cfg["topology"]["graphs"][1]["edges"] = [["agent4", "agent3", 1.0], ["agent5", "agent4", 1.0]]
    with pytest.raises(AssumptionError, match="A4") as ei:
        design_network(parse_experiment(cfg))
    assert ei.value.assumption == "A4"
    assert "balanced" in str(ei.value)


def test_reducible_generator_is_a_markov_error():
    # mode 2 leads to mode 0 but nothing leads back to 2: not irreducible, so pi is not unique (Thm 4 needs ergodicity)
    cfg = paper_switching_config()
    cfg["topology"]["graphs"].append({"name": "G3", "edges": []})
    cfg["topology"]["generator"] = [[-1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 0.0, -1.0]]
    with pytest.raises(MarkovError, match="irreducible"):
        design_network(parse_experiment(cfg))


def test_thm1_counterexample_lqr_gain_on_a_directed_ring():
    # Thm 1 (via Prop. 1) claims consensus for ANY mu > 0 with the LQR gain. On a directed graph the
    # Laplacian eigenvalues are complex and that fails: agents 1, 2, 4, 5 of the paper (r = 2) on the
    # directed 4-ring (lambda(L) = {0, 1 - i, 2, 1 + i}), b = (1,), Q1 = diag(100, 0) (observable), r_hat = 100:
    # K = [sqrt(q r_hat), -1 + sqrt(1 + 2 sqrt(q r_hat))] = [100, sqrt(201) - 1] (closed form, test_gains), and
    # for mu = 0.1, gamma = 1 + i: s^2 + (1 + c k2) s + c k1, c = mu gamma, has a root with Re ~ +0.133
    k1, k2 = 100.0, np.sqrt(201.0) - 1.0
    c = 0.1 * (1 + 1j)
    assert np.roots([1.0, 1.0 + c * k2, c * k1]).real.max() == pytest.approx(0.1327, abs=1e-3)
    agents = [a for a in paper_agents() if a["name"] != "agent3"]
    names = [a["name"] for a in agents]
    cfg = paper_config(design={"b": [1.0], "gain": "lqr", "Q1": [[100.0, 0.0], [0.0, 0.0]], "r_hat": 100.0,
                               "mu": 0.1})
    cfg["agents"] = agents
    cfg["topology"] = {"graphs": [{"name": "ring", "edges": ring_edges(names)}]}
    with pytest.raises(AssumptionError, match="Hurwitz") as ei:
        design_network(parse_experiment(cfg))
    assert ei.value.assumption == "Thm1"
    # the same gain with mu = 1 is fine (so "lower mu" is not the cure here)
    cfg["design"]["mu"] = 1.0
    ok = design_network(parse_experiment(cfg))
    np.testing.assert_allclose(ok.K, [[k1, k2]], rtol=1e-9)
    assert ok.predictions["predicted_speed"] > 0


# ------------------------------------------------------------------------------ gains and record


def test_lqr_with_default_q1_equals_rank1():
    # gain: lqr without Q1 uses Q1 = nu q1 nu^T, whose LQR gain is the rank-1 gain sqrt(q1 r_hat) nu^T (Thm 2)
    rank1 = design_network(parse_experiment(paper_config(design={"q1": 4.0, "r_hat": 0.5})))
    lqr = design_network(parse_experiment(paper_config(design={"q1": 4.0, "r_hat": 0.5, "gain": "lqr"})))
    assert lqr.gain.kind == "lqr" and rank1.gain.kind == "rank1"
    np.testing.assert_allclose(lqr.K, rank1.K, rtol=1e-9)
    np.testing.assert_allclose(rank1.K, np.sqrt(2.0) * np.array([[2.0, 3.0, 1.0]]), rtol=1e-15)
    assert lqr.predictions["predicted_speed"] == pytest.approx(rank1.predictions["predicted_speed"], rel=1e-8)


def test_q1_of_the_wrong_shape_names_the_key():
    cfg = paper_config(design={"gain": "lqr", "Q1": [[1.0, 0.0], [0.0, 1.0]]})
    with pytest.raises(ConfigError, match="3x3") as ei:
        design_network(parse_experiment(cfg, source="q.yaml"))
    assert ei.value.key == "design.Q1" and "q.yaml" in str(ei.value)


def test_phi0_of_the_wrong_length_names_agent_and_key():
    # agent1 has r_i = 2 < r = 3, so phi0 has length 1
    cfg = paper_config()
    cfg["agents"][0]["phi0"] = [0.0, 0.0]
    with pytest.raises(ConfigError, match="length") as ei:
        design_network(parse_experiment(cfg, source="p.yaml"))
    assert ei.value.agent == "agent1" and ei.value.key == "agents[0].phi0"
    cfg["agents"][0]["phi0"] = [0.25]
    d = design_network(parse_experiment(cfg))
    np.testing.assert_array_equal(d.agents[0].s0, [0.5, 1.0, 0.0, 0.25])


def test_wrong_number_of_b_for_the_network_relative_degree():
    # two double integrators give r = 2, which needs exactly one coefficient
    with pytest.raises(ConfigError, match="expected 1") as ei:
        design_network(parse_experiment(two_agent_config(design={"b": [2.0, 3.0]})))
    assert ei.value.key == "design.b"


def test_to_yaml_round_trips(paper_fixed, paper_switching):
    for d in (paper_fixed, paper_switching):
        data = yaml.safe_load(d.to_yaml())
        assert data == d.to_dict()
    data = yaml.safe_load(paper_fixed.to_yaml())
    assert data["relative_degrees"] == [2, 2, 3, 2, 2]
    assert data["K"] == [2.0, 3.0, 1.0] and data["nu"] == [2.0, 3.0, 1.0] and data["r"] == 3
    assert data["eta_states"]["agent3"] == [] and data["eta_states"]["agent1"] == ["x1"]
    assert data["predicted_agreement"] == pytest.approx(0.625, rel=1e-12)
