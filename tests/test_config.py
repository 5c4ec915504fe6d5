"""Tests of consensus_core.config: every refusal names the file, the key and (where there is one) the
agent; defaults, overrides, parameters and the to_yaml round trip."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
import yaml

from consensus_core.config import DEFAULTS, load_experiment, parse_experiment
from consensus_core.errors import ConfigError, ExpressionError
from models import PAPER_AGENTS, agent, paper_config, paper_switching_config, two_agent_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SRC = "exp.yaml"


def refused(raw, *, key, agent=None, match=None, error=ConfigError):
    """parse_experiment must raise ``error`` whose message names the source, the key and the agent."""
    with pytest.raises(error, match=match) as ei:
        parse_experiment(raw, source=SRC)
    err = ei.value
    msg = str(err)
    assert err.source == SRC and SRC in msg
    assert err.key == key and f"key {key!r}" in msg
    if agent is not None:
        assert err.agent == agent and f"agent {agent!r}" in msg
    return err


def write(tmp_path, text, name="cfg.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ------------------------------------------------------------------------------ the shipped files


@pytest.mark.parametrize("fname", ["paper_fixed.yaml", "paper_switching.yaml"])
def test_shipped_configs_are_the_papers_agents(fname):
    # configs/*.yaml must describe Section V's five agents (typed independently in tests/models.py)
    cfg = load_experiment(CONFIGS / fname)
    ref = parse_experiment(paper_config())
    assert [a.name for a in cfg.agents] == [a["name"] for a in PAPER_AGENTS]
    for got, exp in zip(cfg.agents, ref.agents):
        assert got.states == exp.states
        assert all(sp.simplify(p - q) == 0 for p, q in zip(got.f + got.g + (got.h,), exp.f + exp.g + (exp.h,)))
        np.testing.assert_array_equal(got.x0, exp.x0)
    assert cfg.design.b == (2.0, 3.0) and cfg.design.mu == cfg.design.q1 == cfg.design.r_hat == 1.0
    assert cfg.source == str(CONFIGS / fname)


def test_paper_switching_topology():
    # Section V.B: two graphs, Q = [[-1, 1], [1, -1]]
    cfg = load_experiment(CONFIGS / "paper_switching.yaml")
    assert cfg.topology.switching and [g.name for g in cfg.topology.graphs] == ["G1", "G2"]
    np.testing.assert_array_equal(cfg.topology.generator, [[-1.0, 1.0], [1.0, -1.0]])
    a1, a2 = (g.adjacency for g in cfg.topology.graphs)
    np.testing.assert_array_equal(a1 + a2, np.roll(np.eye(5), -1, axis=1))  # agent i receives from i-1 (mod 5)


def test_defaults_are_filled_in():
    raw = paper_config()
    del raw["simulation"]
    cfg = parse_experiment(raw)
    assert (cfg.simulation.T, cfg.simulation.h, cfg.simulation.substeps, cfg.simulation.seed) == (20.0, 0.01, 4, 0)
    assert cfg.runtime.mode == DEFAULTS["runtime"]["mode"] == "lockstep"
    assert cfg.runtime.namespace == "/consensus" and cfg.runtime.qos_depth == 1000
    assert cfg.topology.initial_mode == 0
    np.testing.assert_array_equal(cfg.topology.generator, [[0.0]])
    assert cfg.agents[0].phi0 is None and cfg.agents[0].params == {}
    assert cfg.simulation.num_samples == 2000   # T / h


def test_edges_become_the_adjacency_matrix():
    # [receiver, sender, weight] -> a[receiver, sender]; a missing weight is 1
    raw = two_agent_config()
    raw["topology"]["graphs"][0]["edges"] = [["a", "b", 2.5], ["b", "a"]]
    np.testing.assert_array_equal(parse_experiment(raw).topology.graphs[0].adjacency, [[0.0, 2.5], [1.0, 0.0]])


# ---------------------------------------------------------------------------------- bad input


def test_unknown_top_level_key():
    raw = paper_config()
    raw["colour"] = "blue"
    refused(raw, key="<top>", match="colour")


def test_unknown_agent_key():
    raw = paper_config()
    raw["agents"][1]["mass"] = 1.0
    refused(raw, key="agents[1]", agent="agent2", match="mass")


def test_missing_agent_key():
    raw = paper_config()
    del raw["agents"][3]["h"]
    refused(raw, key="agents[3]", agent="agent4", match="missing required key 'h'")


def test_wrong_f_length():
    raw = paper_config()
    raw["agents"][2]["f"] = ["x1", "x2"]
    refused(raw, key="agents[2].f", agent="agent3", match="expected 3 expressions")


def test_unparsable_expression():
    raw = paper_config()
    raw["agents"][0]["f"][1] = "x3 +* 2"
    refused(raw, key="agents[0].f[1]", agent="agent1", match="cannot parse", error=ExpressionError)


def test_unknown_symbol_is_listed():
    raw = paper_config()
    raw["agents"][4]["h"] = "x2 + x7"
    refused(raw, key="agents[4].h", agent="agent5", match=r"unknown symbol\(s\) x7", error=ExpressionError)


def test_non_finite_numbers_in_yaml(tmp_path):
    # YAML's .nan and .inf load as float nan/inf; they are refused where they appear
    raw = paper_config()
    raw["agents"][0]["x0"][1] = float("nan")
    text = yaml.safe_dump(raw)
    assert ".nan" in text
    with pytest.raises(ConfigError, match="finite") as ei:
        load_experiment(write(tmp_path, text))
    assert ei.value.key == "agents[0].x0[1]" and ei.value.agent == "agent1"
    assert str(tmp_path / "cfg.yaml") in str(ei.value)
    raw = paper_config(design={"mu": float("inf")})
    with pytest.raises(ConfigError, match="finite") as ei:
        load_experiment(write(tmp_path, yaml.safe_dump(raw), "inf.yaml"))
    assert ei.value.key == "design.mu" and str(tmp_path / "inf.yaml") in str(ei.value)
    raw = paper_config()
    raw["agents"][2]["f"][0] = float("inf")   # a number in an expression slot
    refused(raw, key="agents[2].f[0]", agent="agent3", match="not finite", error=ExpressionError)


def test_x0_wrong_length():
    raw = paper_config()
    raw["agents"][3]["x0"] = [0.0, 1.0]
    refused(raw, key="agents[3].x0", agent="agent4", match="expected 3 numbers, found 2")


def test_non_numeric_x0():
    raw = paper_config()
    raw["agents"][3]["x0"] = [0.0, "one", 1.0]
    refused(raw, key="agents[3].x0[1]", agent="agent4", match="expected a number")


def test_params_clashing_with_states():
    raw = paper_config()
    raw["agents"][0]["params"] = {"x1": 2.0}
    refused(raw, key="agents[0].params", agent="agent1", match="clash")


def test_duplicate_agent_names():
    raw = paper_config()
    raw["agents"][1]["name"] = "agent1"
    refused(raw, key="agents", match="duplicates")


def test_fewer_than_two_agents():
    raw = paper_config()
    raw["agents"] = raw["agents"][:1]
    refused(raw, key="agents", match="at least 2")


def test_negative_edge_weight():
    raw = paper_config()
    raw["topology"]["graphs"][0]["edges"][2] = ["agent3", "agent1", -2.0]
    refused(raw, key="topology.graphs[0].edges[2][2]", match="> 0")


def test_negative_adjacency_entry():
    raw = two_agent_config()
    raw["topology"]["graphs"][0] = {"name": "G", "adjacency": [[0.0, 1.0], [-1.0, 0.0]]}
    refused(raw, key="topology.graphs[0]", match=">= 0")


def test_adjacency_wrong_shape():
    raw = two_agent_config()
    raw["topology"]["graphs"][0] = {"name": "G", "adjacency": [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0, 0, 0]]}
    refused(raw, key="topology.graphs[0].adjacency", match="expected shape 2x2")


def test_graph_with_both_adjacency_and_edges():
    raw = two_agent_config()
    raw["topology"]["graphs"][0]["adjacency"] = [[0.0, 1.0], [1.0, 0.0]]
    refused(raw, key="topology.graphs[0]", match="exactly one")


def test_self_loop():
    raw = paper_config()
    raw["topology"]["graphs"][0]["edges"].append(["agent4", "agent4", 1.0])
    err = refused(raw, key="topology.graphs[0]", match="self-loops")
    assert "agent4" in str(err)


def test_unknown_agent_in_edges():
    raw = paper_config()
    raw["topology"]["graphs"][0]["edges"][0] = ["agent1", "agent9", 1.0]
    refused(raw, key="topology.graphs[0].edges[0]", match="unknown agent 'agent9'")


def test_duplicate_edge():
    raw = paper_config()
    raw["topology"]["graphs"][0]["edges"].append(["agent4", "agent3", 0.1])
    refused(raw, key="topology.graphs[0].edges[8]", match="appears twice")


def test_generator_wrong_shape():
    raw = paper_switching_config(topology={"generator": [[-1.0, 0.5, 0.5], [1.0, -1.0, 0.0], [1.0, 0.0, -1.0]]})
    refused(raw, key="topology.generator", match="expected shape 2x2")


def test_missing_generator_for_two_graphs():
    raw = paper_switching_config()
    del raw["topology"]["generator"]
    refused(raw, key="topology.generator", match="2 graphs need a Markov generator")


@pytest.mark.parametrize("mode", [2, -1, 1.0, "first"])
def test_initial_mode_out_of_range_or_not_an_index(mode):
    raw = paper_switching_config(topology={"initial_mode": mode})
    refused(raw, key="topology.initial_mode")


def test_initial_mode_stationary_is_accepted():
    assert parse_experiment(paper_switching_config(topology={"initial_mode": "stationary"})).topology.initial_mode \
        == "stationary"


def test_bad_gain_kind():
    refused(paper_config(design={"gain": "full"}), key="design.gain", match="rank1")


def test_q1_only_with_lqr():
    refused(paper_config(design={"Q1": np.eye(3).tolist()}), key="design.Q1", match="only used with gain: lqr")


def test_both_b_and_poles():
    refused(paper_config(design={"poles": [-1.0, -2.0]}), key="design", match="found both")


def test_neither_b_nor_poles():
    raw = paper_config()
    del raw["design"]["b"]
    refused(raw, key="design", match="found neither")


@pytest.mark.parametrize("field", ["mu", "q1", "r_hat"])
def test_non_positive_design_numbers(field):
    refused(paper_config(design={field: 0.0}), key=f"design.{field}", match="> 0")


def test_h_larger_than_T():
    refused(paper_config(simulation={"T": 0.005, "h": 0.01}), key="simulation.h", match="h <= horizon")


@pytest.mark.parametrize("value", [2.5, "4", True])
def test_non_integer_substeps(value):
    refused(paper_config(simulation={"substeps": value}), key="simulation.substeps", match="integer")


def test_bad_runtime_mode():
    refused(paper_config(runtime={"mode": "fast"}), key="runtime.mode", match="lockstep")


@pytest.mark.parametrize("ns", ["consensus", "/a b", "/1abc", 7])
def test_bad_namespace(ns):
    refused(paper_config(runtime={"namespace": ns}), key="runtime.namespace", match="namespace")


@pytest.mark.parametrize("window, depth", [(100, 100), (200, 100)])
def test_lockstep_window_not_below_qos_depth(window, depth):
    refused(paper_config(runtime={"lockstep_window": window, "qos_depth": depth}), key="runtime.lockstep_window",
            match="lockstep_window < qos_depth")


def test_unknown_runtime_key():
    refused(paper_config(runtime={"speed": 2}), key="runtime", match="speed")


def test_yaml_syntax_error_names_the_file(tmp_path):
    p = write(tmp_path, "name: x\nagents: [\n  - {name: a\n")
    with pytest.raises(ConfigError, match="not valid YAML") as ei:
        load_experiment(p)
    assert ei.value.source == str(p) and str(p) in str(ei.value)


def test_missing_file_names_the_file(tmp_path):
    p = tmp_path / "nope.yaml"
    with pytest.raises(ConfigError, match="cannot read") as ei:
        load_experiment(p)
    assert str(p) in str(ei.value)


def test_a_yaml_list_is_not_a_config(tmp_path):
    with pytest.raises(ConfigError, match="expected a mapping") as ei:
        load_experiment(write(tmp_path, "- 1\n- 2\n"))
    assert ei.value.key == "<top>"


# ------------------------------------------------------------------------ overrides, round trip


def test_overrides_merge_into_the_file():
    # nested keys replace only themselves: mu changes, b/q1/r_hat stay; T changes, h stays
    cfg = load_experiment(CONFIGS / "paper_fixed.yaml", overrides={"design": {"mu": 0.1}, "simulation": {"T": 5.0}})
    assert cfg.design.mu == 0.1 and cfg.design.b == (2.0, 3.0) and cfg.design.q1 == 1.0
    assert cfg.simulation.T == 5.0 and cfg.simulation.h == 0.01
    assert len(cfg.agents) == 5


def test_overrides_are_validated():
    with pytest.raises(ConfigError) as ei:
        load_experiment(CONFIGS / "paper_fixed.yaml", overrides={"design": {"mu": -1.0}})
    assert ei.value.key == "design.mu" and "paper_fixed.yaml" in str(ei.value)


def rich_config():
    raw = paper_switching_config(
        design={"gain": "lqr", "Q1": (2.0 * np.eye(3)).tolist(), "b": None, "poles": [-1.0, -2.0]},
        topology={"initial_mode": "stationary"},
        runtime={"mode": "realtime", "namespace": "/team/a", "time_scale": 2.0, "qos_depth": 50, "lockstep_window": 10},
    )
    raw["agents"][3] = agent("agent4", ["x1", "x2", "x3"], ["-k*x1 - x1^3 + x2", "x3", "0"], ["0", "0", "1"], "x2",
                             [0.0, 1.6, -0.5], params={"k": 4.0}, phi0=[0.1])
    return raw


@pytest.mark.parametrize("make", [paper_config, paper_switching_config, rich_config])
def test_to_yaml_round_trips(make):
    # write the validated configuration, read it back: the same configuration
    cfg = parse_experiment(make())
    again = parse_experiment(yaml.safe_load(cfg.to_yaml()))
    assert again.raw == cfg.raw
    da, db = again.design, cfg.design
    assert (da.b, da.poles, da.mu, da.q1, da.r_hat, da.gain) == (db.b, db.poles, db.mu, db.q1, db.r_hat, db.gain)
    assert (da.Q1 is None and db.Q1 is None) or np.array_equal(da.Q1, db.Q1)
    for a, b in zip(again.agents, cfg.agents):
        assert a.f == b.f and a.g == b.g and a.h == b.h
        np.testing.assert_array_equal(a.x0, b.x0)
    for ga, gb in zip(again.topology.graphs, cfg.topology.graphs):
        np.testing.assert_array_equal(ga.adjacency, gb.adjacency)
    assert again.runtime == cfg.runtime and again.simulation == cfg.simulation


def test_parse_does_not_modify_its_input():
    raw = paper_config()
    before = copy.deepcopy(raw)
    parse_experiment(raw)
    assert raw == before


def test_params_are_substituted_as_numbers():
    # a parameter k = 4 in f gives exactly the expression written with the literal 4
    raw = rich_config()
    spec = parse_experiment(raw).agents[3]
    x1, x2, x3 = spec.symbols
    assert spec.f[0] == -4 * x1 - x1**3 + x2
    assert spec.params == {"k": 4.0}
    assert not any(s.name == "k" for e in spec.f for s in e.free_symbols)
    # a non-integer parameter is substituted as that float
    raw["agents"][3]["params"] = {"k": 0.25}
    spec = parse_experiment(raw).agents[3]
    assert sp.simplify(spec.f[0] - (-0.25 * x1 - x1**3 + x2)) == 0


# ------------------------------------------------------------------------------------ runtime (issue 10)
def test_runtime_reliability_keys_defaults_and_bounds():
    rt = parse_experiment(paper_config(), source="x.yaml").runtime
    assert (rt.run_id, rt.stall_timeout, rt.stale_after, rt.stale_policy) == (0, 10.0, 0.5, "hold")
    assert DEFAULTS["runtime"]["stall_timeout"] == 10.0
    rt = parse_experiment(paper_config(runtime={"run_id": 2**64 - 1, "stall_timeout": 0, "stale_after": 1e-3}),
                          source="x.yaml").runtime
    assert (rt.run_id, rt.stall_timeout, rt.stale_after) == (2**64 - 1, 0.0, 1e-3)
    for bad, key, what in [({"run_id": 2**64}, "runtime.run_id", "< 2\\*\\*64"), ({"run_id": -1}, "runtime.run_id", ">= 0"),
                           ({"stall_timeout": -1.0}, "runtime.stall_timeout", ">= 0"),
                           ({"stale_after": 0}, "runtime.stale_after", "> 0"),
                           ({"stale_policy": "renormalise"}, "runtime.stale_policy", r"one of \['hold', 'drop'\]")]:
        with pytest.raises(ConfigError, match=rf"x.yaml.*{key}.*{what}"):
            parse_experiment(paper_config(runtime=bad), source="x.yaml")


def test_local_delivery_key():
    # the process-local bus (consensus_agent.local_bus) is on by default; a boolean only
    assert DEFAULTS["runtime"]["local_delivery"] is True
    assert parse_experiment(paper_config(), source="x.yaml").runtime.local_delivery is True
    rt = parse_experiment(paper_config(runtime={"local_delivery": False}), source="x.yaml").runtime
    assert rt.local_delivery is False
    for bad in ("yes", 1, None):
        with pytest.raises(ConfigError, match=r"x.yaml.*runtime\.local_delivery.*expected true or false"):
            parse_experiment(paper_config(runtime={"local_delivery": bad}), source="x.yaml")


def test_run_filter_key():
    # the middleware's filter by run id (consensus_agent.run_filter) is on by default; a boolean only
    assert DEFAULTS["runtime"]["run_filter"] is True
    assert parse_experiment(paper_config(), source="x.yaml").runtime.run_filter is True
    assert parse_experiment(paper_config(runtime={"run_filter": False}), source="x.yaml").runtime.run_filter is False
    for bad in ("no", 0, None):
        with pytest.raises(ConfigError, match=r"x.yaml.*runtime\.run_filter.*expected true or false"):
            parse_experiment(paper_config(runtime={"run_filter": bad}), source="x.yaml")


def test_agent_failure_policy_keys():
    # issue 10 item 4: going on without (or restarting) a dead agent is real time only; lockstep refuses it
    rt = parse_experiment(paper_config(), source="x.yaml").runtime
    assert (rt.on_agent_failure, rt.max_restarts) == ("stop", 3)
    rt = parse_experiment(paper_config(runtime={"mode": "realtime", "on_agent_failure": "restart", "max_restarts": 0}),
                          source="x.yaml").runtime
    assert (rt.on_agent_failure, rt.max_restarts) == ("restart", 0)
    for bad, what in [({"on_agent_failure": "continue"}, "expected 'stop' in lockstep mode"),
                      ({"mode": "realtime", "on_agent_failure": "ignore"}, r"one of \['stop', 'continue', 'restart'\]"),
                      ({"mode": "realtime", "max_restarts": -1}, "max_restarts.*>= 0")]:
        with pytest.raises(ConfigError, match=rf"x.yaml.*runtime.*{what}"):
            parse_experiment(paper_config(runtime=bad), source="x.yaml")


def test_scientific_notation_in_the_file_is_a_number(tmp_path):
    p = tmp_path / "sci.yaml"
    p.write_text(yaml.safe_dump(paper_config(simulation={"T": 2.0})).replace("T: 2.0", "T: 2e0"))
    assert "T: 2e0" in p.read_text()
    assert load_experiment(p).simulation.T == 2.0


def test_scaled_config_repeats_the_base_agent_types_on_a_ring_with_chords():
    from consensus_core.config.scaled import scaled_config

    base = paper_config()
    raw = scaled_config(12, T=1.0, base=base)
    cfg = parse_experiment(raw)
    assert [a.name for a in cfg.agents] == [f"agent{i}" for i in range(1, 13)]
    # agent i has the type of base agent i mod 5 (its f), and its own x0 in [-1, 1]
    assert [a["f"] for a in raw["agents"]] == [base["agents"][i % 5]["f"] for i in range(12)]
    assert all(-1.0 <= v <= 1.0 for a in raw["agents"] for v in a["x0"])
    # ring i <- i-1 (weight 1) and chord i <- i-3 (weight 0.5): every agent has in-degree 2 and weight 1.5
    A = np.asarray(cfg.topology.graphs[0].adjacency)
    assert A.shape == (12, 12) and np.all((A > 0).sum(axis=1) == 2)
    np.testing.assert_array_equal(A.sum(axis=1), np.full(12, 1.5))
    assert A[0, 11] == 1.0 and A[0, 9] == 0.5
    assert scaled_config(12, T=1.0, base=base) == raw        # the initial states are seeded by N
    # four agents or fewer: the ring alone
    assert len(scaled_config(4, T=1.0, base=base)["topology"]["graphs"][0]["edges"]) == 4
