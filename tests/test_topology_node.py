"""topology_manager.topology_node: the manager in a private Context, with a driver node that plays
the agents (their publishers and the subscriptions discovery waits for).

* the expected endpoints follow the union graph: a state topic is read by the agent's out-neighbours
  (and observers), a progress topic (lockstep) by its in-neighbours and the manager's own clock;
* segment 0 waits for discovery; a missing endpoint is named on timeout (in process, and via the
  CLI: exit 1, one line);
* segment 0 also waits for the readiness of every expected observer (``expect_ready``) on
  <ns>/ready; one that never becomes ready is named, with the subscriptions it lacks;
* lockstep: segment s is released exactly when the slowest agent has reported (``<agent>/progress``)
  the sample at which it is needed, and the segments are those of
  consensus_core.network.markov.sample_path_from_seed (the reference's path); refused progress
  reports (another run, a forged sender, garbage bytes) count for nothing;
* real time: segment 0 carries the common start time, segment s is published no earlier than
  t0 + valid_from / time_scale;
* the experiment description is published once (transient local) and parses back.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from consensus_core import wire
from consensus_agent import qos
from consensus_agent.readiness import ReadinessAnnouncer
from consensus_core.config import load_experiment, parse_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError
from consensus_core.network.markov import sample_path_from_seed
from consensus_interfaces.msg import AgentProgress, AgentState, Experiment, Topology
from topology_manager.topology_node import DiscoveryTimeout, TopologyManagerNode

from rosfixtures import context, domain, no_run_filter  # noqa: E402,F401  (pytest fixtures)

ROOT = Path(__file__).resolve().parents[1]
FIXED = ROOT / "configs" / "paper_fixed.yaml"
SWITCHING = ROOT / "configs" / "paper_switching.yaml"
WAIT = 30.0          # deadline of every condition (loaded 2-core CI); never an expectation


def design_of(path, **over):
    return design_network(load_experiment(path, overrides={"simulation": {"T": 3.0}, **over}))


class Harness:
    """The manager plus a driver that provides (or not) the agents' endpoints."""

    def __init__(self, context, design, *, agents: bool = True, **params):
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.design = design
        self.manager = TopologyManagerNode(context=context, design=design, parameter_overrides=overrides)
        self.driver = Node("driver", context=context)
        ns = design.config.runtime.namespace
        depth = design.config.runtime.qos_depth
        self.received: list[tuple[float, Topology]] = []
        self.experiment: list[Experiment] = []
        self.pubs = {}
        if agents:
            expected = self.manager.expected_subscribers()
            own = 1 if self.manager.tracks_progress else 0
            for a in design.agents:
                topic = wire.resolve(ns, wire.state_topic(a.name))
                self.driver.create_publisher(AgentState, topic, qos.state_qos(depth))
                for _ in range(expected[topic][0]):
                    self.driver.create_subscription(AgentState, topic, lambda m: None, qos.state_qos(depth))
                topic = wire.resolve(ns, wire.progress_topic(a.name))
                if topic in expected:
                    self.pubs[a.index] = self.driver.create_publisher(AgentProgress, topic, qos.progress_qos())
                    for _ in range(expected[topic][0] - own):
                        self.driver.create_subscription(AgentProgress, topic, lambda m: None, qos.progress_qos())
            self.driver.create_subscription(Topology, wire.resolve(ns, wire.TOPOLOGY_TOPIC),
                                            lambda m: self.received.append((time.time(), m)), qos.topology_qos())
            for _ in range(design.N - 1):
                self.driver.create_subscription(Topology, wire.resolve(ns, wire.TOPOLOGY_TOPIC), lambda m: None,
                                                qos.topology_qos())
        self.driver.create_subscription(Experiment, wire.resolve(ns, wire.EXPERIMENT_TOPIC), self.experiment.append,
                                        qos.experiment_qos())
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.manager)
        self.executor.add_node(self.driver)
        self.extra_nodes: list[Node] = []

    def close(self):
        self.executor.shutdown()
        self.manager.destroy_node()
        self.driver.destroy_node()
        for n in self.extra_nodes:
            n.destroy_node()

    def spin_until(self, predicate, what: str, timeout: float = WAIT):
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def publish_sample(self, i: int, k: int, *, run_id=None, agent_id=None):
        """Agent i's progress report of sample k."""
        a = self.design.agents[i]
        m = AgentProgress()
        m.header.frame_id, m.agent_id, m.sample = a.name, i if agent_id is None else agent_id, k
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(wire.progress_stamp_ns(k, self.design.config.simulation.h),
                                                            1_000_000_000)
        m.run_id = self.design.config.runtime.run_id if run_id is None else run_id
        self.pubs[i].publish(m)


@pytest.fixture
def harness(context):
    made = []

    def make(design, **kw):
        h = Harness(context, design, **kw)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


def test_expected_subscribers_follow_the_union_graph(harness):
    fixed = harness(design_of(FIXED), agents=False).manager.expected_subscribers()
    # fixed graph: agent1 <- agent2; agent2 <- agent1; agent3 <- agent1, agent2; ...: agent1's state is
    # read by its out-neighbours agent2 and agent3 (their v); its progress by the in-neighbours that do
    # not read its state (flow control): none for agent1 (agent2 reads its state), agent1 and agent2 for
    # agent3; no manager clock for a single segment
    assert fixed["/consensus/agent1/state"] == (2, ["agent2", "agent3"])
    assert fixed["/consensus/agent2/state"] == (3, ["agent1", "agent3", "agent5"])
    assert fixed["/consensus/agent1/progress"] == (0, [])
    assert fixed["/consensus/agent3/progress"] == (2, ["agent1", "agent2"])
    assert fixed["/consensus/topology"] == (5, ["agent1", "agent2", "agent3", "agent4", "agent5"])
    sw = harness(design_of(SWITCHING), agents=False, expect_recorder=True).manager.expected_subscribers()
    # union ring agent1 -> agent2 -> ... -> agent5 -> agent1: the state read by the out-neighbour and one
    # recorder; the progress by the in-neighbour and the manager's lockstep clock
    assert sw["/consensus/agent1/state"] == (2, ["agent2"])
    assert sw["/consensus/agent1/progress"] == (2, ["agent5", "topology_manager"])
    assert sw["/consensus/topology"][0] == 6
    rt = harness(design_of(SWITCHING), agents=False, mode="realtime").manager.expected_subscribers()
    assert rt["/consensus/agent1/state"] == (1, ["agent2"])     # real time: readers of v only
    assert not any(t.endswith("/progress") for t in rt)         # and no progress
    # every observer is one more subscriber; expect_recorder adds 'recorder' to expect_ready
    m = harness(design_of(FIXED), agents=False, expect_recorder=True,
                expect_ready=["launch_monitor", "recorder"]).manager
    assert m.observers == ["launch_monitor", "recorder"]
    assert m.expected_subscribers()["/consensus/agent1/state"] == (4, ["agent2", "agent3"])
    assert m.expected_subscribers()["/consensus/topology"][0] == 7


def test_layout_leaves_co_hosted_subscribers_to_the_local_bus(harness):
    """``layout`` (one group per process): a subscriber in the publisher's group reads through the
    process-local bus, so the start gate does not wait for its DDS subscription; the rest is unchanged."""
    # fixed graph as above: agent1's state is read by agent2, agent3; agent2's by agent1, agent3, agent5
    m = harness(design_of(FIXED), agents=False, expect_ready=["launch_monitor"],
                layout=["agent1 agent2", "agent3 agent4 agent5"]).manager
    exp = m.expected_subscribers()
    assert exp["/consensus/agent1/state"] == (2, ["agent3"])          # + the launcher's monitor (elsewhere)
    assert exp["/consensus/agent2/state"] == (3, ["agent3", "agent5"])
    assert exp["/consensus/topology"][0] == 6                          # the topology topic stays on DDS
    # the in-process runner's one group: the manager's lockstep clock and the monitor are local too
    sw = design_of(SWITCHING)
    names = " ".join(a.name for a in sw.agents)
    one = harness(sw, agents=False, expect_ready=["run_monitor"],
                  layout=[f"run_monitor topology_manager {names}"]).manager.expected_subscribers()
    assert {t: c for t, c in one.items() if t.endswith("/state")} == {
        f"/consensus/agent{i}/state": (0, []) for i in range(1, 6)}
    assert one["/consensus/topology"][0] == 6
    # runtime.local_delivery: false -> the layout does not matter, every subscription is a DDS one
    off = harness(design_of(FIXED, runtime={"local_delivery": False}), agents=False,
                  layout=["agent1 agent2"]).manager.expected_subscribers()
    assert off["/consensus/agent1/state"] == (2, ["agent2", "agent3"])


@pytest.mark.parametrize("layout, found", [(["agent1 agent2", "agent2"], "node 'agent2' is in two process groups"),
                                           (["agent1,agent2"], "expected node names separated by spaces")])
def test_bad_layout_is_named(context, layout, found):
    with pytest.raises(ConfigError, match=f"key 'layout'.*{found}"):
        TopologyManagerNode(context=context, design=design_of(FIXED),
                            parameter_overrides=[Parameter("layout", value=layout)])


def _observer(h, name: str, waiting: list[str]) -> ReadinessAnnouncer:
    """A stand-in observer node (subscribed to the topology; the driver has one state subscription per
    observer already) whose readiness check returns (a copy of) ``waiting``."""
    node = Node(name, namespace=h.design.config.runtime.namespace, context=h.manager.context)
    node.create_subscription(Topology, wire.TOPOLOGY_TOPIC, lambda m: None, qos.topology_qos())
    h.executor.add_node(node)
    h.extra_nodes.append(node)
    return ReadinessAnnouncer(node, lambda: list(waiting), poll=0.02)


def test_start_waits_for_the_expected_observers_readiness(harness):
    h = harness(design_of(FIXED), expect_ready=["ghost"])
    m = h.manager
    waiting = ["/consensus/agent2/state"]
    _observer(h, "ghost", waiting)
    # everything else is there; the observer reports a subscription without a publisher on its side
    spin = lambda: m.observer_waiting.get("ghost") == waiting  # noqa: E731
    h.spin_until(spin, "the observer's status at the manager")
    h.spin_until(lambda: m.missing_endpoints() == [
        "/consensus/ready: observer 'ghost' not ready: its subscriptions without a matched publisher: "
        "['/consensus/agent2/state']"], "every endpoint but the observer's readiness")
    assert m.released == 0 and not m.started and h.received == []
    waiting.clear()                                 # its reader matched: it announces, the manager starts
    h.spin_until(lambda: len(h.received) == 1, "segment 0 after the observer is ready")
    assert m.started and list(m.ready_observers) == ["ghost"]


def test_observer_never_ready_is_named_on_timeout(harness):
    h = harness(design_of(FIXED), expect_ready=["ghost"], discovery_timeout=1.0)
    _observer(h, "ghost", ["/consensus/agent2/state"])
    with pytest.raises(DiscoveryTimeout) as info:
        h.spin_until(lambda: False, "the discovery timeout", timeout=WAIT)
    assert "/consensus/ready: observer 'ghost' not ready" in str(info.value)
    assert h.manager.released == 0 and h.received == []


def test_discovery_timeout_names_what_is_missing(harness):
    h = harness(design_of(SWITCHING), agents=False, discovery_timeout=0.3)
    with pytest.raises(DiscoveryTimeout) as info:
        h.spin_until(lambda: False, "the discovery timeout", timeout=WAIT)
    msg = str(info.value)
    for a in ("agent1", "agent2", "agent3", "agent4", "agent5"):
        assert f"/consensus/{a}/state: no publisher (agent '{a}')" in msg
    assert "/consensus/topology: 0/5 subscribers" in msg
    assert h.manager.released == 0


def test_lockstep_releases_each_segment_when_the_slowest_agent_needs_it(harness, no_run_filter):
    # unfiltered subscriptions: the refused reports below (another run's, garbage) reach the manager's book
    d = design_of(SWITCHING)
    h = harness(d)
    m = h.manager
    path = sample_path_from_seed(d.generator, horizon=3.0, initial_mode=d.config.topology.initial_mode,
                                 seed=d.config.simulation.seed)
    segments = path.segments(open_ended=True)
    assert m.tracks_progress and len(m.segments) == len(segments) >= 3
    h.spin_until(lambda: len(h.received) == 1, "segment 0 after discovery")
    for i in range(d.N):
        h.publish_sample(i, 0)
    h.spin_until(lambda: m.progress.slowest() == 0, "every sample 0 at the manager")
    assert m.released == 1
    hstep = d.config.simulation.h
    for s in (1, 2):
        k_s = next(k for k in range(10_000) if k * hstep >= segments[s].valid_from)   # first sample in segment s
        for i in range(d.N):
            h.publish_sample(i, k_s - 1)
        h.spin_until(lambda: m.progress.slowest() == k_s - 1, f"samples {k_s - 1}")
        assert m.released == s                       # nobody needs segment s yet
        for i in range(d.N - 1):
            h.publish_sample(i, k_s)
        h.spin_until(lambda: [m.progress.newest(i) for i in range(d.N - 1)] == [k_s] * (d.N - 1),
                     f"samples {k_s} of all but one")
        assert m.released == s                       # the slowest agent does not need it yet
        # refused reports of the slowest agent's sample k_s (another run, another agent's id, garbage) do
        # not count (one at a time: keep last 1 delivers only the newest of a burst)
        for n, bad in enumerate((lambda: h.publish_sample(d.N - 1, k_s, run_id=d.config.runtime.run_id + 1),
                                 lambda: h.publish_sample(d.N - 1, k_s, agent_id=0),
                                 lambda: h.pubs[d.N - 1].publish(b"\x00\x01\x00\x00garbage"))):
            bad()
            h.spin_until(lambda: sum(m.progress.dropped.values()) == 3 * (s - 1) + n + 1, f"refused report {n}")
        assert m.released == s and m.progress.newest(d.N - 1) == k_s - 1
        h.publish_sample(d.N - 1, k_s)
        h.spin_until(lambda: len(h.received) == s + 1, f"segment {s}")
    # the published segments are the sampled path's, with the configured graphs
    for (_, msg), seg in zip(h.received, segments):
        assert (msg.segment, msg.mode, msg.valid_from, msg.valid_until) == (seg.index, seg.mode, seg.valid_from,
                                                                            seg.valid_until)
        assert msg.graph_name == d.graph_names[seg.mode] and msg.num_agents == d.N
        np.testing.assert_array_equal(np.reshape(msg.adjacency, (d.N, d.N)), d.adjacencies[seg.mode])
    assert m.progress.rejected() == {"agent5": {"foreign_run": 2, "malformed": 2, "sender": 2}}


def test_fixed_topology_is_one_open_segment(harness):
    d = design_of(FIXED)
    h = harness(d)
    h.spin_until(lambda: len(h.received) == 1, "segment 0")
    msg = h.received[0][1]
    assert (msg.segment, msg.mode, msg.valid_from, msg.valid_until) == (0, 0, 0.0, math.inf)
    assert not h.manager.tracks_progress


def test_realtime_publishes_on_the_wall_clock(harness):
    ts = 20.0                                  # 3 s of simulated time in 0.15 s of wall time
    d = design_of(SWITCHING, runtime={"mode": "realtime", "time_scale": ts})
    h = harness(d, start_delay=0.2)
    n = len(h.manager.segments)
    h.spin_until(lambda: len(h.received) == n, f"all {n} segments")
    recv0, msg0 = h.received[0]
    t0 = msg0.header.stamp.sec + msg0.header.stamp.nanosec * 1e-9
    # segment 0 is published at once, stamped with the start time start_delay ahead
    assert 0.0 < t0 - recv0 <= 0.2 + 1e-3
    for recv, msg in h.received[1:]:
        # never before its wall time t0 + valid_from / time_scale (1 ms slack for clock rounding)
        assert recv >= t0 + msg.valid_from / ts - 1e-3
    assert [m.segment for _, m in h.received] == list(range(n))


def test_experiment_description_is_published(harness):
    d = design_of(FIXED)
    h = harness(d, agents=False, discovery_timeout=60.0)
    h.spin_until(lambda: h.experiment, "the experiment message")
    e = h.experiment[0]
    assert e.name == "paper_fixed"
    cfg = parse_experiment(yaml.safe_load(e.config_yaml))
    assert cfg.simulation.T == 3.0 and cfg.num_agents == 5
    design = yaml.safe_load(e.design_yaml)
    assert design["K"] == d.K.ravel().tolist() and design["mu"] == d.mu


# ------------------------------------------------------------------------------------------------
# command line
# ------------------------------------------------------------------------------------------------
def _cli(domain: int, *params: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    args = [x for p in params for x in ("-p", p)]
    return subprocess.run([sys.executable, "-m", "topology_manager.topology_node", "--ros-args", *args],
                          capture_output=True, text=True, timeout=120, env=env)


def test_cli_discovery_timeout_exits_1(domain):
    r = _cli(domain, f"config:={FIXED}", "discovery_timeout:=0.5")
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("topology_manager: not every agent/recorder appeared within 0.5 s")
    assert "/consensus/agent3/state: no publisher (agent 'agent3')" in last


def test_cli_observer_never_ready_exits_1(domain):
    r = _cli(domain, f"config:={FIXED}", "discovery_timeout:=0.5", "expect_ready:=[ghost]")
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("topology_manager: not every agent/recorder appeared within 0.5 s")
    assert ("/consensus/ready: observer 'ghost' not ready: no readiness message from it, and no node of that "
            "name in the ROS graph") in last
    assert "/consensus/topology: 0/6 subscribers, missing ['agent1', 'agent2', 'agent3', 'agent4', 'agent5', " \
           "'ghost']" in last


@pytest.mark.parametrize("params, expected", [
    ((f"config:={ROOT / 'nope.yaml'}",), "cannot read file"),
    ((f"config:={FIXED}", "start_delay:=-1.0"), "key 'start_delay': expected a number >= 0"),
    ((f"config:={FIXED}", "expect_recorder:=maybe"), "key 'expect_recorder': expected a bool"),
    ((f"config:={FIXED}", "expect_ready:=[1, 2]"), "key 'expect_ready': expected a string array"),
], ids=["missing-file", "negative-delay", "bool-type", "string-array"])
def test_cli_bad_input_exits_2(domain, params, expected):
    r = _cli(domain, *params)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("topology_manager:")]
    assert len(lines) == 1 and expected in lines[0], r.stderr
