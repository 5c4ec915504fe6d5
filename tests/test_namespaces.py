"""Topics are relative to the node namespace (consensus_core.wire): two experiments run side by side on
ONE ROS domain, in two namespaces, without seeing each other.

Each run is a separate OS process hosting a whole 5-agent experiment (consensus_agent.inprocess, every
node in ``/ns_a`` or ``/ns_b``); the two share a ROS_DOMAIN_ID and run at the same time (their wall
intervals overlap: checked). The two configurations differ (coupling strength, an initial state), so if either run received the other's messages (same topic names, had the topics been
absolute) its agents would take the other experiment's samples ("not newer" drops, a wrong xi_hat in
v) and its trajectory would leave its own reference. Expectation from outside the runtime: each run
equals the centralised reference of its own configuration (lockstep: bit for bit; asserted to 1e-9).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import domain_coordinator
import numpy as np
import pytest
import yaml

from consensus_core import wire
from consensus_core.config import load_experiment
from consensus_core.design import design_network
from consensus_core.simulation.reference import simulate_reference
from consensus_core.simulation.trajectory import load_npz

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper_fixed.yaml"
# Deadlines bound waits on a loaded 2-core machine; they are never expectations.
DEADLINE = 240.0

RUNNER = """
import json, sys, time
from consensus_agent.inprocess import run_inprocess
from consensus_core.config import load_experiment
from consensus_core.simulation.trajectory import save_npz
config, namespace, domain, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
t0 = time.time()
traj = run_inprocess(load_experiment(config), namespace=namespace, domain_id=domain, timeout=200.0)
t1 = time.time()
save_npz(traj, out + ".npz")
open(out + ".json", "w").write(json.dumps({"start": t0, "end": t1, "dropped": {str(k): v for k, v in
    traj.meta.get("link_dropped", {}).items()}}))
"""


def test_resolve_is_what_ros_does():
    # relative names under a namespace; absolute names kept; the root namespace
    assert wire.resolve("/exp2", wire.state_topic("agent1")) == "/exp2/agent1/state"
    assert wire.resolve("/", wire.TOPOLOGY_TOPIC) == "/topology"
    assert wire.resolve("/a/b/", "/x/y") == "/x/y"
    assert wire.state_topic_agent("/exp2", "/exp2/agent1/state") == "agent1"
    assert wire.state_topic_agent("/exp2", "/exp3/agent1/state") is None


@pytest.mark.timeout(600)
def test_two_experiments_share_a_domain_in_two_namespaces(tmp_path):
    configs = {}
    for ns, mu, x0_agent3 in (("/ns_a", 1.0, None), ("/ns_b", 0.5, [0.5, -1.0, 0.25])):
        data = load_experiment(PAPER).raw
        data["simulation"]["T"] = 1.5
        data["design"]["mu"] = mu
        if x0_agent3 is not None:
            data["agents"][2]["x0"] = x0_agent3
        path = tmp_path / f"{ns.strip('/')}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        configs[ns] = path
    with domain_coordinator.domain_id() as did:
        procs = {ns: subprocess.Popen([sys.executable, "-c", RUNNER, str(cfg), ns, str(did),
                                       str(tmp_path / ns.strip("/"))], stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True)
                 for ns, cfg in configs.items()}
        outputs = {}
        for ns, p in procs.items():
            try:
                outputs[ns] = p.communicate(timeout=DEADLINE)[0]
            finally:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        for ns, p in procs.items():
            assert p.returncode == 0, f"{ns}: exit {p.returncode}\n{outputs[ns][-3000:]}"
    info = {ns: json.loads((tmp_path / f"{ns.strip('/')}.json").read_text()) for ns in configs}
    # the two runs were alive at the same time (otherwise this test would prove nothing)
    assert max(i["start"] for i in info.values()) < min(i["end"] for i in info.values()), info
    refs = {}
    for ns, cfg in configs.items():
        traj = load_npz(tmp_path / f"{ns.strip('/')}.npz")
        ref = simulate_reference(design_network(load_experiment(cfg)))
        refs[ns] = ref
        assert traj.y.shape == ref.y.shape
        for name in ("y", "xi_hat", "v"):
            np.testing.assert_allclose(getattr(traj, name), getattr(ref, name), rtol=0, atol=1e-9, err_msg=f"{ns} {name}")
        for a, b in zip(traj.x, ref.x):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, err_msg=f"{ns} x")
        # nothing of the other experiment arrived (not even as a dropped, "not newer" message)
        assert all(not d for d in info[ns]["dropped"].values()), info[ns]["dropped"]
    # and the two experiments really are different (so a mix-up would have shown)
    assert np.max(np.abs(refs["/ns_a"].y - refs["/ns_b"].y)) > 0.1
