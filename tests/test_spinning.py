"""consensus_agent.spinning: the one stop path of every node main (the node kit).

* the loop (spin_until_stopped) ends when the latch is set, when the caller's condition holds and
  when the context shuts down; a callback's error is not hidden;
* node mains in subprocesses: the agent and the recorder, signalled (SIGINT, SIGTERM) once they are
  provably spinning (they answered on the ROS graph), exit 0 with no traceback; the recorder's bag
  is complete (metadata.yaml) and holds what was published;
* a node that reports a failure (the recorder) exits 1 with one line, its bag closed;
* a bad parameter of each of the three nodes, and a command line rcl rejects, exit 2 with one line
  naming the node's parameters and the key.

Every wait is a condition with a deadline (a loaded 2-core machine); nothing sleeps as an assertion.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from consensus_agent import qos
from consensus_core import wire
from consensus_agent.spinning import spin_until_stopped
from consensus_agent.stopping import StopLatch
from consensus_core.bag import read_run
from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_interfaces.msg import AgentState, Topology

from rosfixtures import context, domain  # noqa: E402,F401  (pytest fixtures)

ROOT = Path(__file__).resolve().parents[1]
FIXED = ROOT / "configs" / "paper_fixed.yaml"
DEADLINE = 120.0     # bounds every wait on a loaded machine; never an expectation


# ------------------------------------------------------------------------------------------------
# the loop, in process
# ------------------------------------------------------------------------------------------------
@pytest.fixture
def node(context):
    n = rclpy.create_node("spin_test", context=context, enable_rosout=False)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(n)
    yield n, ex
    ex.shutdown()
    n.destroy_node()


def test_loop_ends_when_the_latch_is_set(node):
    n, ex = node
    stop = StopLatch()              # not installed: request() is what a signal handler does
    ticks = []

    def tick():
        ticks.append(1)
        if len(ticks) == 3:
            stop.request()
    n.create_timer(0.001, tick)
    spin_until_stopped(ex, stop, until=lambda: len(ticks) > 100)
    assert len(ticks) == 3          # stopped at the request, not by the fallback condition


def test_loop_ends_when_the_condition_holds(node):
    n, ex = node
    ticks = []
    n.create_timer(0.001, lambda: ticks.append(1))
    spin_until_stopped(ex, StopLatch(), until=lambda: len(ticks) >= 5)
    assert len(ticks) == 5


def test_loop_ends_when_the_context_shuts_down(node):
    n, ex = node
    n.create_timer(0.001, lambda: n.context.shutdown())
    spin_until_stopped(ex, StopLatch())          # returns (no ExternalShutdownException escapes)
    assert not n.context.ok()


def test_callback_error_is_reraised(node):
    n, ex = node

    def tick():
        raise RuntimeError("a real bug")
    n.create_timer(0.001, tick)
    with pytest.raises(RuntimeError, match="a real bug"):
        spin_until_stopped(ex, StopLatch())


# ------------------------------------------------------------------------------------------------
# a slow shutdown leaves the stacks in the log
# ------------------------------------------------------------------------------------------------
SLOW_SHUTDOWN = '''
import sys, time
from rclpy.node import Node
from consensus_agent.spinning import run_node_main

def slow_destroy():
    time.sleep(1.0)

class Slow(Node):
    def __init__(self):
        super().__init__("slow", enable_rosout=False, start_parameter_services=False)
    def destroy_node(self):
        slow_destroy()
        return super().destroy_node()

sys.exit(run_node_main("slow", Slow, sys.argv, failure=lambda node: "told to stop",
                       shutdown_dump_after=float(sys.argv[1])))
'''


@pytest.mark.parametrize("after, dumped", [(0.2, True), (30.0, False)])
def test_a_shutdown_slower_than_its_limit_writes_the_stacks(domain, after, dumped):
    # the node's destroy_node takes 1 s: a limit below that writes the stacks (naming where it was), and
    # the process still ends as it would have (the failure's exit 1, one line); a limit above it writes nothing
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    out = subprocess.run([sys.executable, "-c", SLOW_SHUTDOWN, str(after)], capture_output=True, text=True,
                         timeout=DEADLINE, env=env)
    assert out.returncode == 1, out.stderr
    assert "slow: told to stop" in out.stderr
    assert ("slow_destroy" in out.stderr) is dumped, out.stderr
    assert ("Timeout" in out.stderr) is dumped, out.stderr
    assert "Traceback (most recent call last)" not in out.stderr


# ------------------------------------------------------------------------------------------------
# CONSENSUS_PROFILE: the spin loop under cProfile
# ------------------------------------------------------------------------------------------------
PROFILED = '''
import sys
from rclpy.node import Node
from consensus_agent.spinning import run_node_main

class Busy(Node):
    def __init__(self):
        super().__init__("busy", enable_rosout=False, start_parameter_services=False)
        self.calls = 0
        self.create_timer(0.01, self.busy_callback)
    def busy_callback(self):
        self.calls += 1

sys.exit(run_node_main("busy", Busy, sys.argv, failure=lambda node: "seven calls" if node.calls >= 7 else None))
'''


def test_profile_directory_gets_the_spin_loops_statistics(domain, tmp_path):
    import json
    import pstats

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), CONSENSUS_PROFILE=str(tmp_path / "prof"))
    out = subprocess.run([sys.executable, "-c", PROFILED], capture_output=True, text=True, timeout=DEADLINE, env=env)
    assert out.returncode == 1 and "busy: seven calls" in out.stderr, out.stderr
    (prof,) = (tmp_path / "prof").glob("busy-*.prof")
    calls = {func[2]: stat[1] for func, stat in pstats.Stats(str(prof)).stats.items()}
    assert calls["busy_callback"] == 7          # the loop stops at the failure poll after the 7th call
    cpu = json.loads(prof.with_suffix(".cpu.json").read_text())
    assert cpu["process_cpu_s"] >= cpu["spin_thread_cpu_s"] > 0


def test_unwritable_profile_directory_is_one_line_and_keeps_the_exit_code(domain, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), CONSENSUS_PROFILE=str(blocker / "prof"))
    out = subprocess.run([sys.executable, "-c", PROFILED], capture_output=True, text=True, timeout=DEADLINE, env=env)
    assert out.returncode == 1, out.stderr
    assert "busy: CONSENSUS_PROFILE: could not write the profile to" in out.stderr
    assert "Traceback (most recent call last)" not in out.stderr


# ------------------------------------------------------------------------------------------------
# node mains in subprocesses
# ------------------------------------------------------------------------------------------------
def _start(module: str, ros_args: list[str], domain: int, log: Path) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    with open(log, "w") as fh:
        return subprocess.Popen([sys.executable, "-m", module, "--ros-args", *ros_args],
                                stdout=fh, stderr=subprocess.STDOUT, env=env)


def _run(module: str, ros_args: list[str], domain: int) -> subprocess.CompletedProcess:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    return subprocess.run([sys.executable, "-m", module, "--ros-args", *ros_args], capture_output=True, text=True,
                          timeout=DEADLINE, env=env)


def _stop(proc: subprocess.Popen, sig: int, log: Path) -> str:
    proc.send_signal(sig)
    try:
        rc = proc.wait(timeout=DEADLINE)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = log.read_text()
    assert rc == 0, text
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text
    return text


def _spin_until(executor, predicate, what: str, proc: subprocess.Popen, log: Path):
    deadline = time.monotonic() + DEADLINE
    while not predicate():
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, f"timed out waiting for {what}: {log.read_text()}"
        executor.spin_once(timeout_sec=0.05)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_agent_main_stops_cleanly_on_signal_while_spinning(context, domain, tmp_path, sig):
    """The agent answers a topology segment with its sample 0 (a subscription callback): it spins.
    Then, while a neighbour's messages keep arriving (takes in progress), the signal: exit 0."""
    log = tmp_path / "agent.log"
    ns = "/spin_agent"
    proc = _start("consensus_agent.agent_node", ["-p", f"config:={FIXED}", "-p", "agent:=agent2",
                                                 "-r", f"__ns:={ns}", "-r", "__node:=agent2"], domain, log)
    driver = rclpy.create_node("driver", context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(driver)
    try:
        out: list[AgentState] = []
        driver.create_subscription(AgentState, wire.resolve(ns, wire.state_topic("agent2")), out.append, qos.state_qos(100))
        topo = driver.create_publisher(Topology, wire.resolve(ns, wire.TOPOLOGY_TOPIC), qos.topology_qos())
        peer = driver.create_publisher(AgentState, wire.resolve(ns, wire.state_topic("agent1")), qos.state_qos(100))
        d = design_network(load_experiment(FIXED))
        # transient local: the segment reaches the agent whenever it matches
        topo.publish(Topology(segment=0, mode=0, graph_name=d.graph_names[0], num_agents=d.N,
                              adjacency=d.adjacencies[0].ravel(), valid_from=0.0, valid_until=float("inf")))
        _spin_until(ex, lambda: any(s.sample == 0 for s in out), "the agent's sample 0", proc, log)
        a1 = d.agents[0]
        for k in range(200):           # agent1 (its in-neighbour): the agent is taking messages when signalled
            peer.publish(AgentState(agent_id=0, sample=k, t=k * 0.01, xi_hat=np.asarray(a1.xi_hat0, float),
                                    y=[0.0], v=[0.0], u=[0.0], x=a1.x0, phi=a1.phi0,
                                    header=_header("agent1")))
        ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown()
        driver.destroy_node()
    _stop(proc, sig, log)


def _header(frame: str):
    from std_msgs.msg import Header
    return Header(frame_id=frame)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_recorder_main_stops_cleanly_on_signal_while_spinning(context, domain, tmp_path, sig):
    """Topics mode: the recorder finds the topic in the graph from a timer and announces readiness
    (it spins); the signal then closes a complete bag holding every published message; exit 0."""
    log = tmp_path / "recorder.log"
    bag = tmp_path / "bag"
    topic = "/spin_rec/agent1/state"
    driver = rclpy.create_node("rec_driver", context=context)
    pub = driver.create_publisher(AgentState, topic, qos.state_qos(100))
    n = 20
    for k in range(n):                  # transient local history: the recorder gets all of them
        pub.publish(AgentState(agent_id=0, sample=k, t=0.01 * k, xi_hat=[float(k)], y=[float(k)], v=[0.0],
                               header=_header("agent1")))
    proc = _start("consensus_agent.recorder_node", ["-p", f"output:={bag}", "-p", f"topics:=[{topic}]",
                                                    "-p", "flush_every:=1"], domain, log)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(driver)
    try:
        _spin_until(ex, lambda: "recorder: ready" in log.read_text() and f"recorder: {n} messages" in log.read_text(),
                    "the recorder's readiness and its flush of every message", proc, log)
    finally:
        ex.shutdown()
        driver.destroy_node()
    text = _stop(proc, sig, log)
    assert "bag closed" in text and f"{topic}: {n}" in text, text
    assert (bag / "metadata.yaml").is_file()
    run = read_run(bag, namespace="/spin_rec")
    np.testing.assert_array_equal(run.trajectory.meta["sample"], np.arange(n))


@pytest.mark.timeout(300)
def test_recorder_main_failure_exits_1_with_a_closed_bag(domain, tmp_path):
    """A node that reports a failure (the recorder: a topic never appeared) stops the loop: its
    session still closes the bag and logs the summary, and the last line names the failure; exit 1."""
    bag = tmp_path / "bag"
    r = _run("consensus_agent.recorder_node", ["-p", f"output:={bag}", "-p", "topics:=[/spin_never/there]",
                                               "-p", "discovery_timeout:=0.5"], domain)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("recorder: error: topics not found with a publisher within discovery_timeout 0.5 s: "
                           "['/spin_never/there']"), r.stderr
    assert "recorder: bag closed" in r.stderr
    assert (bag / "metadata.yaml").is_file()


# ------------------------------------------------------------------------------------------------
# bad input: exit 2, one line
# ------------------------------------------------------------------------------------------------
@pytest.mark.timeout(300)
@pytest.mark.parametrize("module, ros_args, expected", [
    ("consensus_agent.agent_node", ["-p", f"config:={FIXED}", "-p", "agent:=agent1", "-p", "qos_depth:=deep"],
     "agent_node: ROS parameters of node 'agent1': key 'qos_depth': expected an int (agent state QoS depth "
     "(default: runtime.qos_depth)), found str 'deep'"),
    ("topology_manager.topology_node", ["-p", f"config:={FIXED}", "-p", "discovery_timeout:=soon"],
     "topology_manager: ROS parameters of node 'topology_manager': key 'discovery_timeout': expected a float "
     "(s to wait for every endpoint to be discovered before giving up), found str 'soon'"),
    ("consensus_agent.recorder_node", ["-p", "output:=/tmp/never_created_bag", "-p", "topics:=[/a]",
                                       "-p", "flush_interval:=often"],
     "recorder: error: ROS parameters of node 'recorder': key 'flush_interval': expected a float (flush the bag "
     "every S seconds when new messages came (0: never by time)), found str 'often'"),
    ("consensus_agent.recorder_node", ["-p", "output:=/tmp/never_created_bag", "-p", "topics:=[1, 2]"],
     "recorder: error: ROS parameters of node 'recorder': key 'topics': expected a string array like "
     "\"['/ns/agent1/state']\""),
], ids=["agent", "topology-manager", "recorder", "recorder-string-array"])
def test_bad_parameter_exits_2_with_one_line(domain, module, ros_args, expected):
    r = _run(module, ros_args, domain)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(expected), r.stderr
    assert not Path("/tmp/never_created_bag").exists()


@pytest.mark.timeout(300)
@pytest.mark.parametrize("module, prog", [("consensus_agent.agent_node", "agent_node:"),
                                          ("topology_manager.topology_node", "topology_manager:"),
                                          ("consensus_agent.recorder_node", "recorder: error:")])
def test_command_line_rejected_by_rcl_exits_2_with_one_line(domain, module, prog):
    r = _run(module, ["-p", "no_assignment_here"], domain)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    # rcl logs its own "[ERROR] ... [rcl]: Failed to parse global arguments" first; ours is one line, the last
    ours = [ln for ln in r.stderr.splitlines() if ln.startswith(prog)]
    assert len(ours) == 1 and r.stderr.strip().splitlines()[-1] == ours[0], r.stderr
    assert "Couldn't parse parameter override rule: '-p no_assignment_here'" in ours[0]
