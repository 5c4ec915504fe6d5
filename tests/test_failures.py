"""consensus_agent.launch.failures (what a dead node means for a run) and the paths it drives.

1. :class:`FailurePolicy` decisions, against the documented table (issue 10 item 4).
2. ``ProcessManager.restart``: the ended process stays among the results as ``<name>.1`` with its log.
3. One real-time run of the real nodes (``scripts/launch.py``, 6 processes) in which agent3 and the
   topology manager are SIGKILLed after the start, with ``runtime.on_agent_failure: restart``:
   agent3 comes back from exactly the last sample it published, the others keep the last graph and say
   that the manager is gone, every survivor reaches the last sample, the summary names both failures.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from consensus_agent.launch import ProcessManager, ProcessSpec
from consensus_agent.launch.failures import RESTART, STOP, TOLERATE, FailurePolicy
from consensus_agent.launch.spec import Ending, ProcessResult
from waiting import wait_for

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "scripts" / "launch.py"
PAPER = ROOT / "configs" / "paper_fixed.yaml"
AGENTS = frozenset(f"agent{i}" for i in range(1, 6))


def _dead(name: str) -> ProcessResult:
    return ProcessResult(name=name, pid=1, returncode=-9, ending=Ending.EXITED, early=True, ok=False,
                         reason="was killed by SIGKILL early", log_path=Path("x.log"), wall_time=1.0)


# ------------------------------------------------------------------------------------------------ 1. policy
def test_before_the_start_every_failure_stops_the_run():
    p = FailurePolicy(AGENTS, "restart", 3)
    assert [p.decide(_dead(n), newest=-1, started=False) for n in ("agent1", "topology_manager")] == [STOP, STOP]
    assert p.tolerated == [] and not p.exit_failed


def test_stop_is_the_default_and_the_recorder_always_stops():
    assert FailurePolicy(AGENTS).decide(_dead("agent2"), newest=40, started=True) == STOP
    assert FailurePolicy(AGENTS, "continue").decide(_dead("recorder"), newest=-1, started=True) == STOP


def test_a_dead_topology_manager_is_tolerated_but_fails_the_exit_status():
    p = FailurePolicy(AGENTS)           # whatever the agents' policy
    assert p.decide(_dead("topology_manager"), newest=-1, started=True) == TOLERATE
    assert p.exit_failed and p.tolerated_names() == {"topology_manager"}
    assert "the agents kept the last graph" in p.tolerated[0]


def test_continue_gives_the_agent_up_at_its_newest_sample():
    p = FailurePolicy(AGENTS, "continue")
    assert p.decide(_dead("agent5"), newest=110, started=True) == TOLERATE
    assert p.lost == {"agent5": 110} and not p.exit_failed and p.tolerated_names() == {"agent5"}
    assert p.tolerated == ["agent5 failed (was killed by SIGKILL early) after sample 110; the others went on "
                           "without it (runtime.on_agent_failure: continue)"]


def test_restart_up_to_max_restarts_then_continue():
    p = FailurePolicy(AGENTS, "restart", 2)
    assert [p.decide(_dead("agent3"), newest=k, started=True) for k in (10, 20, 30)] == [RESTART, RESTART, TOLERATE]
    assert p.restarts == {"agent3": 2} and p.lost == {"agent3": 30}
    # the results of the two ended runs are agent3.1 and agent3.2; the third run is agent3 itself
    assert p.tolerated_names() == {"agent3", "agent3.1", "agent3.2"}
    assert "no restart left (runtime.max_restarts = 2)" in p.tolerated[-1]


# ------------------------------------------------------------------------------------------------ 2. restart
def test_process_manager_restart_keeps_the_ended_run(tmp_path):
    script = tmp_path / "child.py"
    script.write_text("import signal, sys, time\nsignal.signal(signal.SIGINT, lambda *a: sys.exit(0))\n"
                      "print('run', sys.argv[1], flush=True)\n"
                      "sys.exit(3) if sys.argv[1] == 'first' else time.sleep(60)\n")
    with ProcessManager(tmp_path / "logs", sigint_timeout=1.0, sigterm_timeout=1.0) as pm:
        pm.start(ProcessSpec("agent3", (sys.executable, str(script), "first")))
        wait_for(lambda: pm.poll(), 60, "the first run to exit")
        pm.restart(ProcessSpec("agent3", (sys.executable, str(script), "second")))
        wait_for(lambda: "run second" in pm.log_path("agent3").read_text(), 60, "the second run to start")
        assert pm.names == ["agent3.1", "agent3"] and pm.running() == ["agent3"]
        assert "run first" in (tmp_path / "logs" / "agent3.1.log").read_text()
        assert pm.spec("agent3").argv[-1] == "second"
        results = {r.name: r for r in pm.shutdown()}
    assert results["agent3.1"].returncode == 3 and not results["agent3.1"].ok
    assert results["agent3"].ok


def test_restart_of_a_running_process_is_refused(tmp_path):
    from consensus_agent.launch import LaunchError

    with ProcessManager(tmp_path / "logs", sigint_timeout=1.0, sigterm_timeout=1.0) as pm:
        spec = ProcessSpec("a", (sys.executable, "-c", "import time; time.sleep(60)"))
        pm.start(spec)
        with pytest.raises(LaunchError, match="cannot restart 'a': it is still running"):
            pm.restart(spec)


# ------------------------------------------------------------------------------------------------ 3. real run
def test_killed_agent_restarts_from_its_last_sample_and_a_killed_manager_leaves_the_graph(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, str(LAUNCH), "--config", str(PAPER), "--mode", "realtime", "--T", "4",
         "--set", "runtime.on_agent_failure=restart", "--set", "runtime.stale_policy=drop", "--out", str(out),
         "--quiet", "--timeout", "600", "--discovery-timeout", "240"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        manager_log = out / "logs" / "topology_manager.log"
        wait_for(lambda: manager_log.exists() and "started (realtime)" in manager_log.read_text()
                 or proc.poll() is not None, 300, "the run to start")
        # every agent publishes sample 0 when the manager starts the run; a second later (about 0.5 s of the
        # 4 s run after the start delay) the run is under way. This sleep only places the fault.
        time.sleep(1.0)
        pids = {p["name"]: p["pid"] for p in json.loads((out / "processes.json").read_text())["processes"]}
        reports = out / "reports"
        for victim in ("topology_manager", "agent3"):
            os.killpg(pids[victim], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 1, stdout + stderr            # a node failed (the manager): not a clean run
    summary = json.loads((out / "summary.json").read_text())
    nodes = {n["name"]: n for n in summary["nodes"]}
    assert not nodes["agent3.1"]["ok"] and nodes["agent3.1"]["returncode"] == -signal.SIGKILL
    assert not nodes["topology_manager"]["ok"]
    last = 400
    assert all(nodes[a]["ok"] and nodes[a]["samples_reached"] == last for a in AGENTS), nodes
    rel = summary["reliability"]
    assert rel["restarts"] == {"agent3": 1} and rel["lost_agents"] == {}
    assert any("topology manager failed" in w for w in rel["warnings"])
    # agent3 resumed from the sample the launcher wrote into its resume file, at a later sample
    resume = json.loads((out / "resume" / "agent3.1.json").read_text())
    joined = json.loads((reports / "agent3.json").read_text())["rejoined"]
    k0, k1 = joined["from_sample"], joined["at_sample"]
    assert k0 == resume["sample"] and k1 > k0
    from consensus_core.simulation.trajectory import load_npz

    traj = load_npz(out / "trajectory.npz")
    # the plant was not simulated while its process was down: the resumed state is the last published one,
    # bit for bit, and the samples in between are missing (NaN), counted in the trajectory's meta
    np.testing.assert_array_equal(traj.x[2][k1], traj.x[2][k0])
    np.testing.assert_array_equal(traj.x[2][k0], resume["x"])
    assert np.isnan(traj.x[2][k0 + 1:k1]).all() and not np.isnan(traj.x[2][k1:]).any()
    assert traj.meta["missing_samples"] == {"agent3": k1 - k0 - 1}
    for a in ("agent1", "agent2", "agent4", "agent5"):
        assert not np.isnan(traj.x[int(a[-1]) - 1]).any()
    # the survivors noticed the manager's end within its liveliness lease (2 s; they ran about 3.5 s more)
    # and name segment 0, the one graph of this fixed topology, as the one in force
    for a in ("agent1", "agent2", "agent4", "agent5"):
        lost = json.loads((reports / f"{a}.json").read_text())["topology_lost"]
        assert lost is not None and lost["segment"] == 0 and lost["mode"] == 0, a
