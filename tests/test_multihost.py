"""Across hosts over DDS: the paper's example with its nodes on different emulated hosts.

``scripts/multihost.py`` creates network namespaces with their own addresses on a private bridge
(consensus_agent.launch.hosts) and runs the launcher on host h0 with the topology manager, the
recorder and the agents placed on the other hosts (``ip netns exec``): every message between nodes on
different hosts crosses the bridge as UDP. Expectations from outside the runtime:

* lockstep with multicast discovery: the trajectory equals the centralised reference of the effective
  configuration (bit for bit; asserted to 1e-9), and the bag recorded on another host holds every
  sample of every agent;
* real time with unicast initial peers on links that carry NO multicast (so discovery can only have
  come from ROS_STATIC_PEERS): the run completes, the disagreement decays, and every agent reports
  the age of the neighbour data it used (one period, h / time_scale, is the floor by design).

Skipped, with the reason, where network namespaces cannot be created (not root, no iproute2).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from consensus_agent.launch.hosts import unavailable
from consensus_core.bag import read_run
from consensus_core.config import load_experiment
from consensus_core.design import design_network
from consensus_core.simulation.reference import simulate_reference
from consensus_core.simulation.trajectory import load_npz

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "multihost.py"
PAPER = ROOT / "configs" / "paper_fixed.yaml"
WHY = unavailable()
pytestmark = [pytest.mark.skipif(WHY is not None, reason=f"network namespaces: {WHY}"), pytest.mark.slow]
# Deadlines bound waits on a loaded 2-core machine; they are never expectations.
DEADLINE = 400


def _run(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, str(SCRIPT), "--config", str(PAPER), "--out", str(out), "--quiet",
                        "--timeout", "300", *args], capture_output=True, text=True, timeout=DEADLINE)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    return r


def _placed(out: Path) -> dict[str, str]:
    """node -> the network namespace its command ran in (processes.json)."""
    procs = json.loads((out / "processes.json").read_text())["processes"]
    return {p["name"]: p["argv"][3] for p in procs if p["argv"][:3] == ["ip", "netns", "exec"]}


@pytest.mark.timeout(600)
def test_lockstep_across_four_hosts_equals_the_reference(tmp_path):
    _run(tmp_path, "--hosts", "4", "--discovery", "multicast", "--T", "1.0", "--record")
    out = tmp_path / "run"
    placed = _placed(out)
    # every node ran on a host other than the launcher's (h0), and they are spread over h1..h3
    assert set(placed) == {"topology_manager", "recorder", "agent1", "agent2", "agent3", "agent4", "agent5"}
    assert {ns.rsplit("-", 1)[1] for ns in placed.values()} == {"h1", "h2", "h3"}
    design = design_network(load_experiment(out / "config.yaml"))
    ref = simulate_reference(design)
    traj = load_npz(out / "trajectory.npz")
    for name in ("y", "xi_hat", "v"):
        np.testing.assert_allclose(getattr(traj, name), getattr(ref, name), rtol=0, atol=1e-9, err_msg=name)
    run = read_run(out / "bag")
    assert all(not c.missing_samples for c in run.comm)
    np.testing.assert_allclose(run.trajectory.y, ref.y, rtol=0, atol=1e-9)


@pytest.mark.timeout(600)
def test_realtime_across_hosts_with_static_peers_and_no_multicast(tmp_path):
    _run(tmp_path, "--hosts", "3", "--discovery", "static_peers", "--mode", "realtime", "--T", "3.0")
    out = tmp_path / "run"
    assert len(set(_placed(out).values())) == 2                  # h1 and h2
    traj = load_npz(out / "trajectory.npz")
    e = traj.y[:, :, 0].max(axis=1) - traj.y[:, :, 0].min(axis=1)
    assert e[-1] < 0.5 * e[0]                                    # consensus is under way (reference: 0.16 e(0))
    ages = traj.meta["neighbor_age"]
    h = load_experiment(out / "config.yaml").simulation.h
    assert ages["count"] > 0 and ages["p50"] >= 0.9 * h          # at least one period old, by design
