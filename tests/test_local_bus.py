"""consensus_agent.local_bus: the process-local bus's queue without ROS (FIFO, trampoline, bounded
drain, no re-entrancy), the bus's routing with a stand-in node and its refusal of a multi-threaded
executor (the config switch runtime.local_delivery: test_config.py).

The in-process runs with and without the bus (bit for bit against the reference, no DDS subscription
between co-hosted agents) are in test_inprocess.py; the agent-host layout through the launcher in
test_agent_host.py."""

from __future__ import annotations

import pytest

from consensus_agent.local_bus import Inbox, LocalBus, LocalSubscription


class Waker:
    """Records wake-ups; the test plays the executor by calling drain when woken."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self) -> None:
        self.calls += 1


def test_put_never_calls_the_subscriber_and_drain_is_fifo():
    wake, got = Waker(), []
    box = Inbox(wake, budget=10)
    for b in (b"a", b"b", b"c"):
        box.put(got.append, b)
    assert got == [] and len(box) == 3          # no delivery inside the publisher's call
    assert wake.calls == 1                      # one wake-up for the empty -> non-empty transition
    assert box.drain() == 3
    assert got == [b"a", b"b", b"c"]            # publication order
    assert len(box) == 0


def test_drain_is_bounded_and_rearms_for_the_rest():
    wake, got = Waker(), []
    box = Inbox(wake, budget=4)
    for i in range(10):
        box.put(got.append, bytes([i]))
    assert box.drain() == 4 and got == [bytes([i]) for i in range(4)]
    assert wake.calls == 2                      # items remain: the drain asks for another callback
    assert box.drain() == 4 and box.drain() == 2
    assert got == [bytes([i]) for i in range(10)]
    assert wake.calls == 3                      # re-armed after the 1st and 2nd drains, not after the 3rd
    assert box.drain() == 0 and wake.calls == 3


def test_a_drain_may_publish_again_trampoline_around_a_ring():
    """Three subscribers in a ring; each reply is queued, never a nested call: the call depth stays 1
    and the replies come in FIFO order, one hop per delivery, up to the bound of each drain."""
    wake = Waker()
    box = Inbox(wake, budget=5)
    log, depth = [], [0]

    def node(name, nxt):
        def on(raw):
            depth[0] += 1
            assert depth[0] == 1                # never re-entered
            hop = raw[0]
            log.append((name, hop))
            if hop < 11:
                box.put(ring[nxt], bytes([hop + 1]))
            depth[0] -= 1
        return on

    ring = [node("a", 1), node("b", 2), node("c", 0)]
    box.put(ring[0], bytes([0]))
    drains = 0
    while len(box):
        box.drain()
        drains += 1
    assert log == [("abc"[h % 3], h) for h in range(12)]
    assert drains == 3                          # 12 deliveries, at most 5 per drain


def test_an_exception_propagates_and_keeps_the_rest_queued():
    wake, got = Waker(), []
    box = Inbox(wake, budget=10)

    def bad(raw):
        raise RuntimeError("agent failed")

    box.put(got.append, b"1")
    box.put(bad, b"2")
    box.put(got.append, b"3")
    with pytest.raises(RuntimeError, match="agent failed"):
        box.drain()
    assert got == [b"1"] and len(box) == 1 and wake.calls == 2
    box.drain()
    assert got == [b"1", b"3"]


def test_budget_must_be_positive():
    with pytest.raises(ValueError, match="budget >= 1"):
        Inbox(Waker(), budget=0)


class FakeTimer:
    def __init__(self, callback):
        self.callback, self.armed = callback, False

    def reset(self):
        self.armed = True

    def cancel(self):
        self.armed = False


class FakeNode:
    executor = None

    def __init__(self):
        self.timers = []

    def create_timer(self, period, callback, autostart=True):
        assert period == 0.0 and autostart is False
        self.timers.append(FakeTimer(callback))
        return self.timers[-1]


class FakePublisher:
    def __init__(self, topic):
        self.topic_name, self.sent = topic, []

    def publish(self, raw):
        self.sent.append(raw)


def test_bus_routes_to_local_subscribers_and_still_publishes_on_dds():
    bus = LocalBus(budget=100)
    bus.declare(["agent1", "agent2"])
    assert bus.cohosted("agent1") and not bus.cohosted("agent3")
    n1, n2 = FakeNode(), FakeNode()
    got1, got2 = [], []
    s1 = bus.subscribe(n1, "/ns/agent2/state", got1.append)
    s2 = bus.subscribe(n2, "/ns/agent2/state", got2.append)
    assert isinstance(s1, LocalSubscription)
    assert s1.get_publisher_count() == 0        # the peer's publisher does not exist yet: not matched
    dds = FakePublisher("/ns/agent2/state")
    pub = bus.publisher(dds)
    assert s1.get_publisher_count() == 1 and s2.get_publisher_count() == 1
    assert len(n1.timers) == 1 and n2.timers == []      # one drain timer per bus (on the first subscriber)
    timer = n1.timers[0]
    pub.publish(b"k0")
    pub.publish(b"k1")
    assert dds.sent == [b"k0", b"k1"]           # remote subscribers still get everything
    assert got1 == [] and timer.armed           # local ones only from the executor's callback
    timer.callback()
    assert got1 == [b"k0", b"k1"] and got2 == [b"k0", b"k1"] and not timer.armed
    other = FakePublisher("/ns/agent1/state")   # a topic nobody subscribes locally: DDS only, no wake-up
    bus.publisher(other).publish(b"x")
    assert other.sent == [b"x"] and not timer.armed


def test_a_late_local_subscription_is_refused():
    """The bus keeps no history: a subscription after the topic's first publication would miss it."""
    bus = LocalBus()
    bus.declare(["agent1"])
    bus.publisher(FakePublisher("/ns/agent1/state")).publish(b"k0")
    with pytest.raises(RuntimeError, match="after its first publication"):
        bus.subscribe(FakeNode(), "/ns/agent1/state", lambda raw: None)


def test_a_multithreaded_executor_is_refused(context):
    """The queue is not locked: draining under rclpy's MultiThreadedExecutor is a named error."""
    from rclpy.executors import MultiThreadedExecutor

    from consensus_core.errors import ConfigError

    bus = LocalBus()
    node = FakeNode()
    node.executor = MultiThreadedExecutor(context=context)
    try:
        bus.subscribe(node, "/ns/agent1/state", lambda raw: None)
        bus.publisher(FakePublisher("/ns/agent1/state")).publish(b"k0")
        with pytest.raises(ConfigError, match="runtime.local_delivery.*single-threaded executor"):
            node.timers[0].callback()
    finally:
        node.executor.shutdown()


from rosfixtures import context, domain  # noqa: E402,F401  (pytest fixtures)
