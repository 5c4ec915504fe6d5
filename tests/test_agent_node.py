"""consensus_agent.agent_node: one agent node driven by a test node that plays its neighbours and
the topology manager (private Context, unique domain id), and the node's command line.

* lockstep: nothing before the topology; sample 0 = the initial state; sample k+1 only once the
  sample-k xi_hat of every active in-neighbour is here, and equal bit for bit to the library calls;
  flow control holds the agent within W samples of its out-neighbours' reported progress (their
  ``<o>/progress``; the agent subscribes to their state no more) and it reports its own by the rule of
  consensus_core.progress; malformed or foreign progress reports are refused by name and a stall on
  flow control names the newest progress reported; a report beyond what the out-neighbour can have
  reached is clamped (progress_clamped); an in-neighbour's sample beyond the window is held and
  admitted in order, refused only beyond qos_depth (beyond_depth), and a stall names it;
* malformed messages (wrong length, non-finite, wrong sender, stale, bad topology) are dropped and
  counted per sender; the node carries on;
* real time: a neighbour never heard from is left out of v (logged once) and the run does not stall;
  the age of the data used is published and grows while the neighbour stays silent;
* CLI: bad input exits 2 with one line naming its origin (no traceback); SIGINT exits 0.

Every wait is a condition with a deadline; absence is checked only after a barrier message the
node has provably processed.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message

from consensus_core import wire
from consensus_core.errors import StallError
from consensus_agent import qos
from consensus_agent.agent_node import AgentNode
from consensus_agent.monitor import RunMonitor
from consensus_core.simulation.agent_step import drop_stale
from consensus_core.simulation.agent_step import AgentStepper, cooperative_input
from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_interfaces.msg import AgentProgress, AgentState, Topology

from rosfixtures import context, domain, no_run_filter  # noqa: E402,F401  (pytest fixtures)

ROOT = Path(__file__).resolve().parents[1]
FIXED = ROOT / "configs" / "paper_fixed.yaml"
WAIT = 30.0          # deadline of every condition (loaded 2-core CI); never an expectation
CLI_TIMEOUT = 120.0


def small_design(**runtime):
    """paper_fixed with K = 5 samples, W = 2, depth 10 (and runtime overrides)."""
    over = {"simulation": {"T": 0.05}, "runtime": {"lockstep_window": 2, "qos_depth": 10, **runtime}}
    return design_network(load_experiment(FIXED, overrides=over))


class Harness:
    """An AgentNode plus a driver node that publishes the other agents' states and the topology."""

    def __init__(self, context, design, agent: str, **params):
        self.design = design
        self.ns = design.config.runtime.namespace
        overrides = [Parameter("agent", value=agent)] + [Parameter(k, value=v) for k, v in params.items()]
        self.agent = AgentNode(context=context, design=design, parameter_overrides=overrides)
        self.driver = Node("driver", context=context)
        depth = design.config.runtime.qos_depth
        self.pubs = {a.index: self.driver.create_publisher(AgentState, wire.resolve(self.ns, wire.state_topic(a.name)),
                                                           qos.state_qos(depth))
                     for a in design.agents if a.name != agent}
        self.topo = self.driver.create_publisher(Topology, wire.resolve(self.ns, wire.TOPOLOGY_TOPIC), qos.topology_qos())
        self.progress_pubs = {a.index: self.driver.create_publisher(
            AgentProgress, wire.resolve(self.ns, wire.progress_topic(a.name)), qos.progress_qos())
            for a in design.agents if a.name != agent}
        self.out: list[tuple[float, AgentState]] = []
        self.driver.create_subscription(AgentState, wire.resolve(self.ns, wire.state_topic(agent)),
                                        lambda m: self.out.append((time.time(), m)), qos.state_qos(depth))
        self.reports: list[int] = []          # the agent's own progress reports
        if design.config.runtime.mode == "lockstep":
            self.driver.create_subscription(AgentProgress, wire.resolve(self.ns, wire.progress_topic(agent)),
                                            lambda m: self.reports.append(m.sample), qos.state_qos(depth))
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.agent)
        self.executor.add_node(self.driver)

    def close(self):
        self.executor.shutdown()
        self.agent.destroy_node()
        self.driver.destroy_node()

    def spin_until(self, predicate, what: str, timeout: float = WAIT):
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def publish_topology(self, *, mode=0, segment=0, valid_from=0.0, valid_until=math.inf, stamp_ns=None,
                         adjacency=None, num_agents=None, run_id=None):
        d = self.design
        m = Topology()
        m.run_id = d.config.runtime.run_id if run_id is None else run_id
        ns = time.time_ns() if stamp_ns is None else stamp_ns
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        m.segment, m.mode, m.graph_name = segment, mode, d.graph_names[mode]
        m.num_agents = d.N if num_agents is None else num_agents
        m.adjacency = (d.adjacencies[mode] if adjacency is None else adjacency).ravel()
        m.valid_from, m.valid_until = valid_from, valid_until
        self.topo.publish(m)

    def publish_state(self, j: int, k: int, xi_hat, **kw):
        self.pubs[j].publish(self.state_message(j, k, xi_hat, **kw))

    def state_message(self, j: int, k: int, xi_hat, *, agent_id=None, frame_id=None, run_id=None, t=None):
        a = self.design.agents[j]
        m = AgentState()
        m.run_id = self.design.config.runtime.run_id if run_id is None else run_id
        m.header.frame_id = a.name if frame_id is None else frame_id
        m.agent_id = j if agent_id is None else agent_id
        m.sample, m.t = k, k * self.design.config.simulation.h if t is None else t
        m.xi_hat = np.asarray(xi_hat, dtype=float)
        m.y, m.v, m.u = [float(xi_hat[0])], [0.0], [0.0]
        m.x = a.x0
        m.phi = a.phi0
        return m

    def samples(self) -> list[int]:
        return [m.sample for _, m in self.out]

    def publish_progress(self, j: int, k: int, *, run_id=None, agent_id=None, frame_id=None):
        a = self.design.agents[j]
        m = AgentProgress()
        m.header.frame_id = a.name if frame_id is None else frame_id
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(wire.progress_stamp_ns(k, self.design.config.simulation.h),
                                                            1_000_000_000)
        m.agent_id = j if agent_id is None else agent_id
        m.sample = k
        m.run_id = self.design.config.runtime.run_id if run_id is None else run_id
        self.progress_pubs[j].publish(m)


@pytest.fixture
def harness(context):
    made = []

    def make(design, agent, **params):
        h = Harness(context, design, agent, **params)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


def xi(design, j, k):
    """Some xi_hat for agent j at sample k (the node must use whatever it receives)."""
    return design.agents[j].xi_hat0 + 0.01 * k


# ------------------------------------------------------------------------------------------------
# lockstep
# ------------------------------------------------------------------------------------------------
def test_lockstep_gating_and_flow_control(harness):
    d = small_design()
    h = harness(d, "agent3")                      # in-neighbours agent1, agent2; out-neighbour agent4
    node, link = h.agent, h.agent.link
    assert (node.index, node.agent.in_neighbours, node.agent.out_neighbours) == (2, (0, 1), (3,))
    K = node.num_samples
    assert K == 5 and node.window == 2
    # lockstep reads the in-neighbours' state and the out-neighbour's progress, never its state
    ns = h.ns
    assert {sub.topic_name for sub in node.subscriptions} == {
        f"{ns}/agent1/state", f"{ns}/agent2/state", f"{ns}/agent4/progress", f"{ns}/topology"}

    # no topology yet: a neighbour's sample arrives (barrier), the agent publishes nothing
    h.publish_state(0, 0, xi(d, 0, 0))
    h.spin_until(lambda: link.newest(0) == 0, "agent1 sample 0 at the agent")
    assert node.k == -1 and h.out == []

    # topology: sample 0 is the initial state, inputs zero
    h.publish_topology()
    h.spin_until(lambda: h.samples() == [0], "sample 0")
    m0 = h.out[0][1]
    a3 = d.agents[2]
    assert (m0.agent_id, m0.header.frame_id, m0.t) == (2, "agent3", 0.0)
    np.testing.assert_array_equal(m0.x, a3.x0)
    np.testing.assert_array_equal(m0.xi_hat, a3.xi_hat0)
    assert list(m0.v) == [0.0] and list(m0.u) == [0.0] and list(m0.neighbor_ids) == []

    # agent2's sample 0 is missing: an out-neighbour's progress report (barrier) does not make it advance
    h.publish_progress(3, 0)
    h.spin_until(lambda: node._progress.newest(3) == 0, "agent4's progress 0 at the agent")
    assert node.k == 0

    # agent2's sample 0 arrives: sample 1 = exactly the library's result
    h.publish_state(1, 0, xi(d, 1, 0))
    h.spin_until(lambda: len(h.out) >= 2, "sample 1")
    m1 = h.out[1][1]
    stepper = AgentStepper(a3, h=d.config.simulation.h, substeps=d.config.simulation.substeps)
    v = cooperative_input(d.K, d.mu, d.adjacencies[0][2], a3.xi_hat0, {0: xi(d, 0, 0), 1: xi(d, 1, 0)})
    s1 = stepper.advance(a3.s0, v)
    assert m1.sample == 1 and m1.t == 0.01
    np.testing.assert_array_equal(m1.v, v)
    np.testing.assert_array_equal(m1.x, s1[:3])
    np.testing.assert_array_equal(m1.xi_hat, stepper.xi_hat(s1))
    np.testing.assert_array_equal(m1.u, stepper.plant_input(s1, v))
    assert list(m1.neighbor_ids) == [0, 1] and list(m1.neighbor_age) == [0.0, 0.0]
    assert m1.topology_segment == 0

    # flow control, W = 2: with agent4's progress at sample 0 the agent may compute up to sample 2, not 3
    for k in (1, 2, 3, 4):
        h.publish_state(0, k, xi(d, 0, k))
        h.publish_state(1, k, xi(d, 1, k))
    h.spin_until(lambda: link.newest(0) == 4 and link.newest(1) == 4, "neighbour samples 1..4")
    assert node.k == 2 and h.samples()[-1] <= 2
    h.publish_progress(3, 1)
    h.spin_until(lambda: node.k == 3, "sample 3 once agent4 reported sample 1")
    h.publish_progress(3, 3)
    h.spin_until(lambda: node.done, "sample K")
    h.spin_until(lambda: h.samples() == list(range(K + 1)), "every sample at the driver")
    # W = 2: stride S = 1, so every sample is reported (each once), after its state
    h.spin_until(lambda: h.reports == list(range(K + 1)), "every progress report at the driver")
    # buffers keep only what is still needed (nothing once done)
    assert link.buffered_count() <= 2


def test_malformed_messages_are_dropped_and_counted(harness, no_run_filter):
    # the receivers' own checks: unfiltered subscriptions (with the run filter, Fast DDS drops the bytes it
    # cannot deserialize before they arrive: tests/test_isolation.py)
    d = small_design()
    h = harness(d, "agent3")
    node, link = h.agent, h.agent.link
    # the run monitor reads the same topics raw and refuses by the same checks (wire.check_state)
    mon_node = Node("monitor", namespace=h.ns, context=h.driver.context)
    mon = RunMonitor(mon_node, d, collect=False)
    h.executor.add_node(mon_node)
    good = xi(d, 0, 0)
    h.publish_state(0, 0, good[:2])                                  # wrong length
    h.publish_state(0, 0, [math.nan, 0.0, 0.0])                      # non-finite
    h.publish_state(0, 0, good, agent_id=4)                          # another agent's id on agent1's topic
    h.publish_state(0, 0, good, agent_id=17)                         # unknown agent id
    h.publish_state(0, 0, good, frame_id="agent5")                   # frame_id does not match the topic
    # raw bytes that are no AgentState (the link decodes the CDR itself): truncated, oversized, garbled
    raw = serialize_message(h.state_message(0, 0, good))
    h.pubs[0].publish(raw[:40])
    h.pubs[0].publish(raw + bytes(16))
    h.pubs[0].publish(b"\x00\x01\x00\x00" + b"\xff" * 60)
    h.publish_state(0, 0, good)                                      # valid
    h.publish_state(0, 0, good)                                      # duplicate
    h.spin_until(lambda: sum(link.dropped.values()) == 9, "nine rejections")
    assert link.newest(0) == 0
    assert dict(link.dropped) == {("agent1", "length"): 1, ("agent1", "non_finite"): 1,
                                  ("agent1", "sender"): 3, ("agent1", "malformed"): 3,
                                  ("agent1", "duplicate"): 1}
    np.testing.assert_array_equal(link.payload_at(0, 0), good)
    h.spin_until(lambda: sum(mon.dropped.values()) == 8 and mon.received[0] == 2, "the monitor's rejections")
    assert dict(mon.dropped) == {("agent1", "length"): 1, ("agent1", "non_finite"): 1, ("agent1", "sender"): 3,
                                 ("agent1", "malformed"): 3}
    h.executor.remove_node(mon_node)
    mon_node.destroy_node()

    # malformed topology (wrong N; an edge from agent5, not an in-neighbour of agent3): ignored
    h.publish_topology(num_agents=4)
    bad = d.adjacencies[0].copy()
    bad[2, 4] = 1.0
    h.publish_topology(adjacency=bad)
    h.spin_until(lambda: node.topology_dropped == 2, "both bad segments rejected")
    assert node.k == -1 and h.out == []
    h.publish_topology()
    h.spin_until(lambda: h.samples() == [0], "sample 0 after a valid topology")


def test_foreign_forged_and_impossible_samples_never_reach_the_control_law(harness, no_run_filter):
    # a message of another run, a sample beyond the run (10^9) and a time stamp from the future must all be
    # rejected, counted per sender and reason, and not block the real samples that follow. A sample beyond
    # the lockstep window (this agent has published nothing, so with W = 2 agent1 can be at sample 1 at
    # most) is held, not refused (it may be real: consensus_core.holding), and reaches nothing before this
    # agent does. The receivers' own checks: unfiltered subscriptions (with the run filter the middleware
    # drops the other run's messages before them: tests/test_isolation.py).
    d = small_design(run_id=7)
    h = harness(d, "agent3")
    node, link = h.agent, h.agent.link
    h.publish_topology(run_id=8)                                   # another run's graph: not a start
    h.publish_state(0, 0, [9.0, 9.0, 9.0], run_id=8)               # another run's agent1
    h.publish_state(0, 10**9, [9.0, 9.0, 9.0])                     # forged: beyond the last sample 5
    h.publish_state(0, 3, [9.0, 9.0, 9.0])                         # beyond the window: 3 > -1 + W
    h.publish_state(0, 0, [9.0, 9.0, 9.0], t=1.0)                  # sample 0 stamped t = 1 s
    h.spin_until(lambda: sum(link.dropped.values()) == 3 and node._topology.foreign == 1, "three rejections")
    assert dict(link.dropped) == {("agent1", "foreign_run"): 1, ("agent1", "ahead"): 1, ("agent1", "stamp"): 1}
    assert link.newest(0) == -1 and node.k == -1                  # nothing accepted, not started
    assert link.held() == {"agent1": {"ahead": 1, "now": 1, "peak": 1, "first": 3}}
    assert link.payload_at(0, 3) is None                          # held: not in the buffers
    # the real run goes on as if nothing had come: sample 1 from the real samples 0 only
    h.publish_topology()
    h.publish_state(0, 0, xi(d, 0, 0))
    h.publish_state(1, 0, xi(d, 1, 0))
    h.spin_until(lambda: len(h.out) >= 2, "sample 1")
    a3 = d.agents[2]
    v = cooperative_input(d.K, d.mu, d.adjacencies[0][2], a3.xi_hat0, {0: xi(d, 0, 0), 1: xi(d, 1, 0)})
    np.testing.assert_array_equal(h.out[1][1].v, v)
    assert h.out[1][1].run_id == 7 and h.out[0][1].run_id == 7
    report = node.report()
    assert report["rejected"] == {"agent1": {"ahead": 1, "foreign_run": 1, "stamp": 1}}
    assert report["held"] == {"agent1": {"ahead": 1, "now": 1, "peak": 1, "first": 3}}   # sample 3: not reached
    assert report["topology_foreign"] == 1


def test_bad_progress_reports_are_refused_by_name_and_a_flow_control_stall_names_the_progress(harness, no_run_filter):
    # agent4 (agent3's out-neighbour) sends only reports that must be refused: another run's, another
    # agent's, a wrong frame_id, bytes that are no AgentProgress. None counts, so with W = 2 agent3 computes
    # sample 1 (needs agent4 >= -1) and is then held (sample 2 needs >= 0) until the watchdog names it.
    # Unfiltered subscriptions, so that the other run's and the undeserializable reports reach the book.
    d = small_design(run_id=7, stall_timeout=0.5)
    h = harness(d, "agent3")
    node = h.agent
    bad = (lambda: h.publish_progress(3, 0, run_id=8), lambda: h.publish_progress(3, 0, agent_id=1),
           lambda: h.publish_progress(3, 0, frame_id="agent2"),
           lambda: h.progress_pubs[3].publish(b"\x00\x01\x00\x00" + b"\xff" * 30),
           lambda: h.progress_pubs[3].publish(b"\x00\x01"))
    for n, send in enumerate(bad):        # one at a time: keep last 1 delivers only the newest of a burst
        send()
        h.spin_until(lambda: sum(node._progress.dropped.values()) == n + 1, f"refused report {n}")
    assert node.report()["rejected"] == {"agent4": {"progress_foreign_run": 1, "progress_malformed": 2,
                                                    "progress_sender": 2}}
    assert node._progress.newest(3) == -1
    h.publish_topology()
    for k in (0, 1, 2):
        h.publish_state(0, k, xi(d, 0, k))
        h.publish_state(1, k, xi(d, 1, k))
    with pytest.raises(StallError, match=r"at sample 1: waits for out-neighbour\(s\) 'agent4' \(newest progress "
                                         r"reported: none, needs >= 0\) \(flow control, W = 2"):
        h.spin_until(lambda: False, "the watchdog", timeout=WAIT)
    assert h.samples() == [0, 1]


def test_samples_beyond_the_window_are_held_admitted_in_order_and_refused_only_beyond_the_depth(harness):
    # W = 2, qos_depth = 5: at sample 0 agent3 takes agent1's samples 0..2 at once, holds 3..7 (up to 5
    # beyond its window 0 + W) and refuses 8 (beyond_depth). As agent3 advances the held ones are admitted
    # in order, so it computes up to sample 8 from them, and then names the refused sample it waits for.
    d = design_network(load_experiment(FIXED, overrides={"simulation": {"T": 0.3}, "runtime": {
        "lockstep_window": 2, "qos_depth": 5, "stall_timeout": 0.0}}))
    h = harness(d, "agent3")
    node, link = h.agent, h.agent.link
    h.publish_topology()
    h.spin_until(lambda: node.k == 0, "sample 0")
    for k in range(9):          # one at a time: the driver's history is the depth too
        h.publish_state(0, k, xi(d, 0, k))
        h.spin_until(lambda: link.newest(0) + 1 + len(link._holds[0]) + sum(link.dropped.values()) == k + 1,
                     f"agent1's sample {k} taken")
    assert link.newest(0) == 2 and dict(link.dropped) == {("agent1", "beyond_depth"): 1}
    assert link.held() == {"agent1": {"ahead": 5, "now": 5, "peak": 5, "first": 3}}
    assert node.k == 0 and all(link.payload_at(0, k) is None for k in range(3, 8))   # held: not usable yet
    # agent2's samples as agent3 needs them, agent4's reports as far as agent3 is (never beyond what agent4
    # can have reached), each once the previous one is in
    sent, reported = -1, -1
    deadline = time.monotonic() + WAIT
    while node.k < 8:
        if node.k > sent and link.newest(1) == sent:
            sent += 1
            h.publish_state(1, sent, xi(d, 1, sent))
        if node.k > reported and node._progress.newest(3) == reported:
            reported = node.k
            h.publish_progress(3, reported)
        assert time.monotonic() < deadline, f"agent3 at sample {node.k}"
        h.executor.spin_once(timeout_sec=0.05)
    assert link.newest(0) == 7 and link.held()["agent1"]["now"] == 0     # every held sample admitted, in order
    assert node.report()["rejected"] == {"agent1": {"beyond_depth": 1}}
    h.publish_state(1, 8, xi(d, 1, 8))
    h.spin_until(lambda: link.newest(1) == 8, "agent2's sample 8 (barrier)")
    assert node.k == 8
    # what the stall watchdog would say (runtime.stall_timeout: 0 here, off)
    assert node._waiting_for() == "waits for sample 8 of 'agent1' (newest received: sample 7; 1 refused as beyond_depth)"


def test_a_forged_progress_report_is_clamped_to_what_the_out_neighbour_can_have_reached(harness):
    # agent4 reads agent3's samples, so its report of sample 5 (the last) while agent3 has published 0..1
    # claims what agent4 cannot have reached: it counts as sample 2 (agent3's 1 + 1). With W = 2 agent3 then
    # computes up to sample 4 (needs >= 3 for sample 5), not to the end, and a stall names agent4 at 2.
    d = small_design(stall_timeout=0.5)
    h = harness(d, "agent3")
    node = h.agent
    h.publish_topology()
    for k in range(6):
        h.publish_state(0, k, xi(d, 0, k))
        h.publish_state(1, k, xi(d, 1, k))
    h.spin_until(lambda: node.k == 1, "sample 1 (sample 2 needs agent4 >= 0)")
    h.publish_progress(3, 5)
    h.spin_until(lambda: node._progress.newest(3) == 2, "the claim counted as sample 2")
    assert node.report()["rejected"] == {"agent4": {"progress_clamped": 1}}
    with pytest.raises(StallError, match=r"at sample 4: waits for out-neighbour\(s\) 'agent4' \(newest progress "
                                         r"reported: sample 2, needs >= 3\)"):
        h.spin_until(lambda: False, "the watchdog", timeout=WAIT)
    assert h.samples()[-1] == 4


def test_lockstep_stall_watchdog_names_who_waits_for_whom(harness, tmp_path):
    # agent2 never sends sample 0: after stall_timeout (0.5 s here) the node ends the run with a
    # StallError naming agent3, the missing sample and its sender, and writes its report.
    d = small_design(stall_timeout=0.5)
    report = tmp_path / "agent3.json"
    h = harness(d, "agent3", report=str(report))
    h.publish_topology()
    h.publish_state(0, 0, xi(d, 0, 0))
    h.publish_state(3, 0, xi(d, 3, 0))
    t0 = time.monotonic()
    with pytest.raises(StallError, match=r"agent 'agent3' made no progress .* at sample 0: "
                                         r"waits for sample 0 of 'agent2' \(newest received: none\)"):
        h.spin_until(lambda: False, "the watchdog", timeout=WAIT)
    assert time.monotonic() - t0 >= 0.5                              # not before the deadline
    assert h.agent.k == 0
    saved = json.loads(report.read_text())
    assert saved["failure"].startswith("stalled: agent 'agent3'") and saved["sample"] == 0


def test_parameters_override_the_config(harness):
    d = small_design()
    h = harness(d, "agent1", mode="realtime", time_scale=2, qos_depth=20)   # int accepted for a float
    st = h.agent.settings
    assert (st.mode, st.time_scale, st.qos_depth) == ("realtime", 2.0, 20)
    assert h.agent.mode == "realtime"
    # real time: subscriptions to in-neighbours only (no flow control)
    assert h.agent.link.peers == (1,)


# ------------------------------------------------------------------------------------------------
# real time
# ------------------------------------------------------------------------------------------------
def test_realtime_missing_neighbour_is_left_out_and_ages_grow(harness):
    d = design_network(load_experiment(FIXED, overrides={"simulation": {"T": 0.2}, "runtime": {"mode": "realtime"}}))
    h = harness(d, "agent3")
    node = h.agent
    K, P = node.num_samples, d.config.simulation.h / d.config.runtime.time_scale
    assert K == 20
    h.publish_state(0, 0, xi(d, 0, 0))                      # agent1 speaks once; agent2 never
    h.spin_until(lambda: node.link.newest(0) == 0, "agent1 sample 0")
    t0_ns = time.time_ns() + 200_000_000
    h.publish_topology(stamp_ns=t0_ns)
    h.spin_until(lambda: node.done, "sample K (the silent neighbour must not stall the run)")
    h.spin_until(lambda: h.samples() == list(range(K + 1)), "every sample at the driver")
    assert node._warned_missing == {1}                       # agent2: logged once, left out
    msgs = [m for _, m in h.out]
    assert all(list(m.neighbor_ids) == [0] for m in msgs[1:])
    a3 = d.agents[2]
    v0 = cooperative_input(d.K, d.mu, d.adjacencies[0][2], a3.xi_hat0, {0: xi(d, 0, 0)})
    np.testing.assert_array_equal(msgs[1].v, v0)
    ages = np.array([m.neighbor_age[0] for m in msgs[1:]])
    # sample k+1 carries the age of agent1's sample 0 when v_k was computed, at wall t >= t0 + k P
    k = np.arange(K)
    assert np.all(ages >= k * P - 1e-3)
    assert np.all(np.diff(ages) > 0)
    # sample k is published at its tick, never before t0 + k P (1 ms slack for clock rounding)
    recv = np.array([t for t, _ in h.out[1:]])
    assert np.all(recv >= t0_ns / 1e9 + np.arange(1, K + 1) * P - 1e-3)


def test_realtime_sample_beyond_the_schedule_is_rejected(harness):
    # a sample the sender cannot have reached on the wall-clock schedule (t0 + k h / time_scale, 0.5 s
    # of clock slack): with t0 0.3 s ahead, nothing beyond sample 20 (0.2 s / h) is possible yet
    d = design_network(load_experiment(FIXED, overrides={"simulation": {"T": 5.0}, "runtime": {"mode": "realtime"}}))
    h = harness(d, "agent3")
    link = h.agent.link
    h.publish_topology(stamp_ns=time.time_ns() + 300_000_000)
    h.spin_until(lambda: h.agent._t0_ns is not None, "the start time")
    h.publish_state(0, 400, [9.0, 9.0, 9.0])                 # 4 s ahead of the schedule
    h.publish_state(0, 0, xi(d, 0, 0))                      # the real one
    h.spin_until(lambda: link.newest(0) == 0 and link.dropped, "the forged sample rejected, the real one kept")
    assert dict(link.dropped) == {("agent1", "ahead"): 1}
    np.testing.assert_array_equal(link.newest_sample(0).payload, xi(d, 0, 0))


def test_drop_stale_renormalises_the_remaining_weights():
    # a_i1 = 1, a_i2 = 2; agent 2 stale: agent 1's weight becomes 3 (the coupling sum is kept)
    row = np.array([0.0, 1.0, 2.0, 0.0])
    a, b = np.array([1.0, 0.0]), np.array([5.0, 5.0])
    new_row, used = drop_stale(row, {1: a, 2: b}, [2])
    np.testing.assert_array_equal(new_row, [0.0, 3.0, 2.0, 0.0])
    assert list(used) == [1] and used[1] is a
    new_row, used = drop_stale(row, {1: a, 2: b}, [1, 2])       # nothing fresh: no coupling, v = 0
    assert used == {}


@pytest.mark.parametrize("policy", ["hold", "drop"])
def test_realtime_stale_neighbours_are_flagged_and_dropped_or_held(harness, policy):
    # both in-neighbours speak once (sample 0), then fall silent: after stale_after = 0.05 s their data is
    # stale; "hold" keeps using it (v constant), "drop" leaves them out (v = 0, no neighbour listed)
    d = design_network(load_experiment(FIXED, overrides={"simulation": {"T": 0.3}, "runtime": {
        "mode": "realtime", "stale_after": 0.05, "stale_policy": policy}}))
    h = harness(d, "agent3")
    node = h.agent
    h.publish_state(0, 0, xi(d, 0, 0))
    h.publish_state(1, 0, xi(d, 1, 0))
    h.spin_until(lambda: node.link.newest(0) == 0 and node.link.newest(1) == 0, "both samples 0")
    h.publish_topology(stamp_ns=time.time_ns() + 100_000_000)
    h.spin_until(lambda: node.done, "sample K")
    h.spin_until(lambda: len(h.out) == node.num_samples + 1, "every sample at the driver")
    msgs = [m for _, m in h.out]
    late = [m for m in msgs[1:] if max(m.neighbor_age, default=1.0) > 0.05 or len(m.neighbor_ids) == 0]
    assert set(node.stale_uses) == {"agent1", "agent2"} and node.stale_uses["agent1"] >= 20   # 30 ticks, > 0.05 s
    if policy == "hold":
        assert all(list(m.neighbor_ids) == [0, 1] for m in msgs[1:])
        assert max(node.max_age.values()) > 0.2
    else:
        assert len(late) >= 20
        assert all(list(m.neighbor_ids) == [] and list(m.v) == [0.0] for m in late)
        assert max(node.max_age.values()) <= 0.05        # nothing older than stale_after entered v


# ------------------------------------------------------------------------------------------------
# command line
# ------------------------------------------------------------------------------------------------
def _cli(domain: int, *ros_args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    return subprocess.run([sys.executable, "-m", "consensus_agent.agent_node", "--ros-args", *ros_args],
                          capture_output=True, text=True, timeout=CLI_TIMEOUT, env=env)


@pytest.mark.parametrize("args, expected", [
    ((f"config:={FIXED}", "agent:=agentX"),
     f"agent_node: {FIXED}: agent 'agentX' not found; agents are ['agent1', 'agent2', 'agent3', 'agent4', 'agent5']"),
    (("config:=/nonexistent/x.yaml", "agent:=agent1"), "agent_node: /nonexistent/x.yaml: cannot read file"),
    ((f"config:={FIXED}", "agent:=agent1", "time_scale:=fast"), "key 'time_scale': expected a float"),
    ((f"config:={FIXED}", "agent:=agent1", "mode:=turbo"),
     "key 'mode': expected one of ['lockstep', 'realtime'], found 'turbo'"),
    ((f"config:={FIXED}", "agent:=agent1", "overrides:='{simulation: {h: -1.0}}'"),
     "key 'simulation.h': expected a number > 0"),
], ids=["unknown-agent", "missing-file", "parameter-type", "parameter-value", "overrides"])
def test_cli_bad_input_exits_2_with_one_line(domain, args, expected):
    r = _cli(domain, *[x for a in args for x in ("-p", a)])
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("agent_node:")]
    assert len(lines) == 1 and expected in lines[0], r.stderr


def test_cli_sigint_exits_0(domain, tmp_path):
    log = tmp_path / "agent.log"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
    with open(log, "w") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "consensus_agent.agent_node", "--ros-args",
                                 "-p", f"config:={FIXED}", "-p", "agent:=agent2", "-r", "__node:=agent2"],
                                stdout=fh, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + CLI_TIMEOUT
        while "ready" not in log.read_text():
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "agent_node did not become ready"
            time.sleep(0.05)                       # polling a file, not an assertion
        assert ".agent2]: agent" in log.read_text()  # the node is named after its agent, in its namespace (consensus.agent2)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=CLI_TIMEOUT) == 0, log.read_text()
        assert "Traceback" not in log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
