"""consensus_agent.readiness: an observer announces on <ns>/ready only once ITS OWN subscriptions have
matched a publisher (reader side), in a private Context on its own ROS domain.

* no publisher: the observer keeps checking and reports what it waits for, but never announces;
* once the publisher appears it announces its node name (once), and the announcement is latched
  (a listener that joins later still gets it);
* the wire format parses back.
"""

from __future__ import annotations

import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

from consensus_core import wire
from consensus_agent import qos
from consensus_agent.readiness import announce_ready_when_matched, parse_ready, ready_text, waiting_text
from consensus_interfaces.msg import AgentState

WAIT = 30.0          # deadline of every condition (loaded 2-core CI); never an expectation
from rosfixtures import context, domain  # noqa: E402,F401  (pytest fixtures)

NS = "/ready_test"
TOPIC = wire.resolve(NS, wire.state_topic("agent1"))


def spin_until(executor, predicate, what: str, timeout: float = WAIT) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        executor.spin_once(timeout_sec=0.05)


def test_wire_format_round_trips():
    assert parse_ready(ready_text("recorder")) == ("recorder", None)
    assert parse_ready(waiting_text("launch_monitor", ["/a/state", "/b"])) == ("launch_monitor", ["/a/state", "/b"])
    assert parse_ready("recorder something else") == ("recorder", [])


def test_announces_only_after_its_own_subscription_matched(context):
    executor = SingleThreadedExecutor(context=context)
    observer = rclpy.create_node("observer", namespace=NS, context=context)
    listener = rclpy.create_node("listener", context=context)
    got: list[str] = []
    listener.create_subscription(String, wire.resolve(NS, wire.READY_TOPIC), lambda m: got.append(m.data), qos.ready_qos())
    sub = observer.create_subscription(AgentState, TOPIC, lambda m: None, qos.state_qos(10))
    counts_at_announcement: list[int] = []
    announcer = announce_ready_when_matched(observer, [sub], poll=0.02,
                                            on_ready=lambda: counts_at_announcement.append(sub.get_publisher_count()))
    nodes = [observer, listener]
    for n in nodes:
        executor.add_node(n)
    try:
        # no publisher: the observer reports what it lacks ...
        spin_until(executor, lambda: got, "the observer's first status line")
        assert parse_ready(got[0]) == ("observer", [TOPIC])
        # ... and keeps checking (at least 1 s of checks) without ever announcing
        first = announcer.checks
        spin_until(executor, lambda: announcer.checks >= first + 50, "50 more reader-side checks")
        assert not announcer.ready and announcer.last_unmatched == [TOPIC]
        assert all(parse_ready(d)[1] == [TOPIC] for d in got), got

        # the publisher appears: the observer's reader matches it, then it announces (once)
        talker = rclpy.create_node("talker", context=context)
        nodes.append(talker)
        talker.create_publisher(AgentState, TOPIC, qos.state_qos(10))
        executor.add_node(talker)
        spin_until(executor, lambda: "observer" in got, "the ready announcement")
        assert announcer.ready and announcer.ready_after is not None
        assert counts_at_announcement == [1]          # announced with the publisher matched on its side
        assert got[-1] == "observer" and got.count("observer") == 1
        assert all(parse_ready(d)[1] == [TOPIC] for d in got[:-1])   # only status lines before it
        checks = announcer.checks
        executor.spin_once(timeout_sec=0.2)
        assert announcer.checks == checks             # no more checking once announced

        # latched: a manager that joins (or matches) later still gets the announcement
        late: list[str] = []
        late_node = rclpy.create_node("late_listener", context=context)
        nodes.append(late_node)
        late_node.create_subscription(String, wire.resolve(NS, wire.READY_TOPIC), lambda m: late.append(m.data), qos.ready_qos())
        executor.add_node(late_node)
        spin_until(executor, lambda: "observer" in late, "the latched announcement at a late listener")
        assert late[-1] == "observer"
    finally:
        executor.shutdown()
        announcer.close()
        for n in nodes:
            n.destroy_node()
