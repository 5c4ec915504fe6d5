"""Tests of consensus_agent.agent_host (several agent nodes in one process) and the launcher's layouts.

* A lockstep run through the launcher with 3 agents per process (2 agent processes for the paper's 5
  agents, the default executor of a grouped process: events; every node loading the launcher's design
  file) equals the centralised reference run from the run's config.yaml bit for bit, and every hosted
  agent wrote its report.
* A hosted agent whose state escapes to infinity ends its process (all 5 agents, single-threaded
  executor) with exit 1; the launcher names that process as the cause, and its log names the agent.
* Bad input to the host is one line naming what is wrong (an unknown agent among the hosted ones,
  a design file made from another configuration), exit 2.
* The layout rule (ROS-free): 1 agent per process up to AUTO_SINGLE_MAX agents, then groups of
  ceil(N / (2 cores)); an explicit value wins; placement on two hosts splits a group.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from consensus_agent.launch import Console, RunPlan, agent_groups, agents_per_process, run_experiment
from consensus_agent.launch import nodes as launch_nodes

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper_fixed.yaml"


def test_grouped_lockstep_run_equals_the_reference_bit_for_bit(tmp_path):
    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.reference import simulate_reference
    from consensus_core.simulation.trajectory import load_npz

    out = tmp_path / "run"
    plan = RunPlan(config=PAPER, T=0.3, mode="lockstep", out=out, agents_per_process=3,
                   timeout=240, discovery_timeout=200, quiet=True)
    result = run_experiment(plan, console=Console(quiet=True))
    assert result.exit_status == 0, (result.cause, result.note)
    summary = json.loads((out / "summary.json").read_text())
    assert [n["name"] for n in summary["nodes"]] == ["topology_manager", "agent1..agent3", "agent4..agent5"]
    assert summary["nodes"][1]["agents"] == ["agent1", "agent2", "agent3"]
    assert all(n["samples_reached"] == 30 for n in summary["nodes"][1:])
    assert summary["reliability"]["missing_reports"] == []
    argv = json.loads((out / "processes.json").read_text())["processes"][1]["argv"]
    assert f"design:={out.resolve() / 'design.bin'}" in argv and "consensus_agent.agent_host" in argv
    assert argv[argv.index("--executor") + 1] == "events"          # the default of a grouped process
    # the layout reaches the topology manager; the hosted agents read each other through the process-local
    # bus and everyone else over DDS (fixed graph: agent1 <-> agent2, agent3 <- agent1, agent2, agent4 <- agent3,
    # agent5, agent5 <- agent2, agent4)
    manager = json.loads((out / "processes.json").read_text())["processes"][0]["argv"]
    assert "layout:=[agent1 agent2 agent3, agent4 agent5]" in manager
    ref_design = design_network(load_experiment(out / "config.yaml"))
    group = {"agent1": 0, "agent2": 0, "agent3": 0, "agent4": 1, "agent5": 1}
    for a in ref_design.agents:
        report = json.loads((out / "reports" / f"{a.name}.json").read_text())
        def hosted(js, a=a):
            return {ref_design.agents[j].name for j in js} & {n for n, g in group.items() if g == group[a.name]}
        # every co-hosted in-neighbour (whose xi_hat v_i needs) comes through the bus, and nothing from elsewhere
        assert hosted(a.in_neighbours) <= set(report["local_peers"]) <= hosted((*a.in_neighbours, *a.out_neighbours))
        assert hosted(a.in_neighbours), a.name      # in this graph every agent has a co-hosted in-neighbour
        assert report["rejected"] == {}
    traj = load_npz(out / "trajectory.npz")
    ref = simulate_reference(ref_design)
    for field in ("y", "xi_hat", "v"):
        assert np.array_equal(getattr(traj, field), getattr(ref, field)), field
    for i in range(5):
        assert np.array_equal(traj.x[i], ref.x[i]) and np.array_equal(traj.phi[i], ref.phi[i])


def test_a_failing_hosted_agent_is_named(tmp_path):
    # agent2's internal state x1' = x1**2 from x1 = 100 escapes within a few samples (A2 is the user's
    # responsibility, so the design accepts it): a SimulationError naming agent2 in process agent1..agent5
    out = tmp_path / "run"
    plan = RunPlan(config=PAPER, T=0.3, out=out, agents_per_process=5, executor="single", timeout=240,
                   discovery_timeout=200,
                   overrides=('agents.agent2.f=["x1**2 + x2", "x3", "0"]', "agents.agent2.x0=[100.0, -0.8, 0.2]"),
                   quiet=True)
    result = run_experiment(plan, console=Console(quiet=True))
    assert result.exit_status == 1 and result.cause == "agent1..agent5"
    failed = next(n for n in result.nodes if n.name == "agent1..agent5")
    assert failed.returncode == 1 and failed.agents == ("agent1", "agent2", "agent3", "agent4", "agent5")
    log = failed.log.read_text()
    assert "agent_host: " in log and "agent 'agent2': state became non-finite" in log


def _host_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "consensus_agent.agent_host", *args]


def _host(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(_host_argv(*args), capture_output=True, text=True, timeout=120)


def test_host_bad_input_is_named(tmp_path):
    from consensus_core.config import load_experiment
    from consensus_core.design.design_file import write_design
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.agent_step import prepare_for_nodes

    cfg = tmp_path / "config.yaml"
    cfg.write_text(load_experiment(PAPER).to_yaml())
    # the design file is written (sympy, in this process) while the first host process runs
    stale = tmp_path / "stale.yaml"
    stale.write_text(cfg.read_text())
    with subprocess.Popen(_host_argv("--agents", "agent1,nosuch", "--ros-args", "-p", f"config:={cfg}"),
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as first:
        try:
            computed = design_network(load_experiment(stale))
            prepare_for_nodes(computed)
            design = write_design(computed, tmp_path / "design.bin", config_file=stale)
            stale.write_text(stale.read_text() + "# edited\n")
            r = _host("--agents", "agent1,agent2", "--ros-args", "-p", f"config:={stale}", "-p", f"design:={design}")
            _, stderr = first.communicate(timeout=120)
        finally:
            if first.poll() is None:
                first.kill()
    last = stderr.strip().splitlines()[-1]
    assert first.returncode == 2 and last.startswith("agent_host: ") and "Traceback" not in stderr, stderr
    assert "agent 'nosuch' not found" in last
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 2 and last.startswith(f"agent_host: {design}: ") and "stale design" in last, r.stderr
    from consensus_agent.agent_host import parse_host_args
    from consensus_core.errors import ConfigError

    with pytest.raises(ConfigError, match="--agents is required"):
        parse_host_args(["agent_host", "--ros-args", "-p", f"config:={cfg}"])
    with pytest.raises(ConfigError, match="__node"):
        parse_host_args(["agent_host", "--agents", "agent1,agent2", "--ros-args", "-r", "__node:=x"])


def test_layout_rule(monkeypatch):
    import yaml

    from consensus_core.config import parse_experiment
    from consensus_core.config.scaled import scaled_config

    base = yaml.safe_load(PAPER.read_text())

    monkeypatch.setattr(launch_nodes, "_cores", lambda: 2)
    cfg5 = parse_experiment(scaled_config(5, T=1.0, base=base))
    cfg50 = parse_experiment(scaled_config(50, T=1.0, base=base))
    assert agents_per_process(RunPlan(config=PAPER), cfg5) == 1
    assert len(agent_groups(RunPlan(config=PAPER), cfg5)) == 5
    assert agents_per_process(RunPlan(config=PAPER), cfg50) == math.ceil(50 / 4)
    groups = agent_groups(RunPlan(config=PAPER), cfg50)
    assert [len(g) for g in groups] == [13, 13, 13, 11]
    assert [a for g in groups for a in g] == [a.name for a in cfg50.agents]
    assert agents_per_process(RunPlan(config=PAPER, agents_per_process=2), cfg50) == 2
    raw = dict(scaled_config(5, T=1.0, base=base), runtime={"agents_per_process": 4})
    assert [len(g) for g in agent_groups(RunPlan(config=PAPER), parse_experiment(raw))] == [4, 1]
    placed = RunPlan(config=PAPER, agents_per_process=5, hosts={"h1": ("ssh", "h1")}, placement={"agent3": "h1"})
    assert agent_groups(placed, cfg5) == [("agent1", "agent2"), ("agent3",), ("agent4", "agent5")]
    assert launch_nodes.group_name(("agent1", "agent2")) == "agent1..agent2"
