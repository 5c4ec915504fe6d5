"""The process-local bus: raw CDR bytes handed between nodes of one process (issue 11, fewer deliveries).

rclpy has no intra-process communication: a message between two nodes of the same process goes
through the middleware (Fast DDS) and the executor's wait set like any other, and in an agent host
or an in-process run those deliveries dominate the cost of a sample (BENCHMARKS.md). This bus is the
shortcut: nodes of one process (one rclpy Context) that publish and subscribe the same fully
resolved topic exchange the CDR bytes directly.

* The publisher still publishes on DDS (for the subscribers elsewhere: the launcher's monitor, the
  recorder, agents in other processes) and, through :meth:`LocalBus.publisher`, also hands the bytes
  to every local subscriber of the topic.
* A subscriber whose publisher is co-hosted (declared with :meth:`LocalBus.declare` by whoever builds
  the process's nodes: :mod:`consensus_agent.agent_host`, :mod:`consensus_agent.inprocess`) creates
  no DDS subscription for it (:func:`subscribe_raw`); it receives the identical bytes through the bus,
  so everything downstream (``cdr.decode_state``, ``wire.check_state``, the impairment layer, the
  buffers) is unchanged and a lockstep run stays bit for bit the reference. What is not declared is
  not co-hosted: the default is DDS, exactly as without the bus.
* No re-entrancy: a publish never calls a subscriber. The bytes are queued (:class:`Inbox`, FIFO over
  every local subscriber of the process) and the queue is drained from an executor callback, a
  zero-period timer of the bus (reset when the queue becomes non-empty). A drain may publish again
  (the subscriber computes and publishes its next sample): that only appends to the queue
  (trampoline). One callback delivers at most :data:`MAX_DELIVERIES_PER_CALLBACK` messages, then
  re-arms the timer, so the executor still serves DDS traffic and timers in between.
  A timer, not a guard condition: rclpy's EventsExecutor (Jazzy 7.1) refuses nodes with guard
  conditions ("Guard conditions not supported"); both executors of :mod:`consensus_agent.spinning`
  (``single``, ``events``) run timer callbacks in the spinning thread.
* Single-threaded executors only: the queue is not locked. A drain under rclpy's
  MultiThreadedExecutor raises :class:`~consensus_core.errors.ConfigError` (no project path makes one).
* Readiness: a local subscription has no DDS match to count; it counts as matched
  (:meth:`LocalSubscription.get_publisher_count`) once its publisher exists in the bus, so
  :func:`consensus_agent.readiness.unmatched_subscriptions` needs no change. The topology manager
  learns who shares a process from its ``layout`` parameter (the launcher's agent groups; the
  in-process runner's one group) and does not wait for DDS subscriptions that are local.
* Failure semantics are those of the process: co-hosted nodes live and die together (one failing
  agent ends its whole host process; :mod:`consensus_agent.agent_host`), so a local link needs no
  liveliness.
* Real time: local delivery is as soon as the executor runs the bus's timer; the sample's ``t`` is
  its own (the sender's schedule), so ``neighbor_age`` keeps its meaning.
* No history: a local subscription must exist before the topic's first publication (it does: every
  node of a process is built before the executor spins, and no agent publishes before the topology
  manager's start gate opens); one created later is refused (``RuntimeError``, a bug of the caller).

The switch: ``runtime.local_delivery: false`` makes every subscriber use DDS (the bus then carries
nothing), for debugging and for the comparison in ``scripts/benchmark.py``.

:class:`Inbox` is the queue alone (no ROS), tested on its own in ``tests/test_local_bus.py``.
"""

from __future__ import annotations

import weakref
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from . import run_filter

__all__ = ["MAX_DELIVERIES_PER_CALLBACK", "Inbox", "LocalBus", "LocalSubscription", "LocalPublisher",
           "bus_of", "open_bus", "close_bus", "subscribe_raw", "local_publisher"]

#: Messages one drain callback delivers before it yields to the executor (re-armed for the rest).
MAX_DELIVERIES_PER_CALLBACK = 200


class Inbox:
    """A FIFO of ``(callback, raw)`` deliveries, drained in bounded batches.

    ``wake()`` is called when the queue becomes non-empty while no drain is scheduled; the owner
    then arranges for :meth:`drain` to be called later (from the executor). A drain delivers at most
    ``budget`` items in order; items put during a drain are appended (delivered in this drain if the
    budget allows, else later); if items remain after the batch, ``wake()`` is called again.
    """

    def __init__(self, wake: Callable[[], None], *, budget: int = MAX_DELIVERIES_PER_CALLBACK) -> None:
        if budget < 1:
            raise ValueError(f"expected budget >= 1, found {budget}")
        self._wake = wake
        self.budget = int(budget)
        self._queue: deque[tuple[Callable[[bytes], None], bytes]] = deque()
        self._scheduled = False
        self.delivered = 0          # deliveries so far
        self.drains = 0             # drain calls that delivered something

    def __len__(self) -> int:
        return len(self._queue)

    def put(self, callback: Callable[[bytes], None], raw: bytes) -> None:
        """Queue one delivery; never calls ``callback`` (no re-entrancy)."""
        self._queue.append((callback, raw))
        if not self._scheduled:
            self._scheduled = True
            self._wake()

    def drain(self) -> int:
        """Deliver up to ``budget`` queued items in FIFO order; returns how many were delivered.
        An exception of a callback propagates (the items after it stay queued and scheduled)."""
        q = self._queue
        n = 0
        try:
            while q and n < self.budget:
                callback, raw = q.popleft()
                n += 1
                callback(raw)
        finally:
            self.delivered += n
            self.drains += n > 0
            if q:
                self._scheduled = True
                self._wake()
            else:
                self._scheduled = False
        return n


class LocalSubscription:
    """A subscription served by the bus: no DDS reader. Has what readiness and the graph checks read."""

    def __init__(self, bus: "LocalBus", topic: str, callback: Callable[[bytes], None]) -> None:
        self._bus = bus
        self.topic_name = topic
        self.callback = callback

    def get_publisher_count(self) -> int:
        """1 once the topic's publisher exists in the bus (the peer node is built), else 0."""
        return self._bus.publisher_count(self.topic_name)

    def destroy(self) -> None:
        self._bus._remove(self)


class LocalPublisher:
    """A DDS publisher whose every ``publish(raw)`` is also handed to the bus's local subscribers."""

    def __init__(self, bus: "LocalBus", publisher: Any) -> None:
        self._bus = bus
        self._pub = publisher
        self.topic_name = publisher.topic_name

    def publish(self, raw: bytes) -> None:
        self._pub.publish(raw)
        self._bus.deliver(self.topic_name, raw)

    def __getattr__(self, name: str) -> Any:      # the DDS publisher's other attributes (handle, counts...)
        return getattr(self._pub, name)


class LocalBus:
    """The bus of one rclpy Context (:func:`bus_of`); see the module docstring."""

    def __init__(self, *, budget: int = MAX_DELIVERIES_PER_CALLBACK) -> None:
        self._declared: set[str] = set()                 # fully qualified names of the co-hosted publisher nodes
        self._publishers: dict[str, int] = {}            # topic -> local publishers of it
        self._subs: dict[str, list[LocalSubscription]] = {}
        self._published: set[str] = set()               # topics published at least once
        self.inbox = Inbox(self._wake, budget=budget)
        self._timer = None
        self._owner = None

    # ------------------------------------------------------------------ layout
    def declare(self, names: Iterable[str]) -> None:
        """Nodes ``names`` are built in this process (they may not exist yet). Every node of one bus
        lives in one namespace (an agent host's, an in-process run's), so a name is enough."""
        self._declared.update(names)

    def cohosted(self, name: str) -> bool:
        """Node ``name`` is declared to live in this process."""
        return name in self._declared

    def publisher_count(self, topic: str) -> int:
        return self._publishers.get(topic, 0)

    def local_subscriptions(self, topic: str) -> int:
        """Local subscriptions of ``topic`` (tests: what DDS no longer carries)."""
        return len(self._subs.get(topic, ()))

    # ------------------------------------------------------------------ endpoints
    def publisher(self, publisher: Any) -> LocalPublisher:
        """Wrap a (raw-publishing) DDS publisher: its messages also go to the local subscribers."""
        topic = publisher.topic_name
        self._publishers[topic] = self._publishers.get(topic, 0) + 1
        return LocalPublisher(self, publisher)

    def subscribe(self, node: Any, topic: str, callback: Callable[[bytes], None]) -> LocalSubscription:
        """A local subscription of ``topic`` on ``node`` (before the topic's first publication)."""
        if topic in self._published:
            raise RuntimeError(f"a local subscription of {topic} created after its first publication (the bus "
                               f"keeps no history: build every node of the process before spinning)")
        self._attach(node)
        sub = LocalSubscription(self, topic, callback)
        self._subs.setdefault(topic, []).append(sub)
        return sub

    def deliver(self, topic: str, raw: bytes) -> None:
        """Queue ``raw`` for every local subscriber of ``topic`` (called by :class:`LocalPublisher`)."""
        self._published.add(topic)
        for sub in self._subs.get(topic, ()):
            self.inbox.put(sub.callback, raw)

    def _remove(self, sub: LocalSubscription) -> None:
        subs = self._subs.get(sub.topic_name, [])
        if sub in subs:
            subs.remove(sub)

    # ------------------------------------------------------------------ executor side
    def _attach(self, node: Any) -> None:
        """The drain timer lives on the first node that subscribes locally (all nodes of a process
        are destroyed together, at its end)."""
        if self._timer is None:
            self._owner = node
            self._timer = node.create_timer(0.0, self._on_timer, autostart=False)

    def _wake(self) -> None:
        if self._timer is not None:
            self._timer.reset()

    def _on_timer(self) -> None:
        self._timer.cancel()
        self._check_executor()
        self.inbox.drain()

    def _check_executor(self) -> None:
        from rclpy.executors import MultiThreadedExecutor  # noqa: PLC0415

        if isinstance(getattr(self._owner, "executor", None), MultiThreadedExecutor):
            from consensus_core.errors import ConfigError  # noqa: PLC0415

            raise ConfigError("the process-local bus needs a single-threaded executor (single or events), "
                              "found a MultiThreadedExecutor; set runtime.local_delivery: false",
                              key="runtime.local_delivery")


_BUSES: "weakref.WeakKeyDictionary[Any, LocalBus]" = weakref.WeakKeyDictionary()


def _context(context: Any) -> Any:
    if context is None:
        from rclpy.utilities import get_default_context  # noqa: PLC0415

        return get_default_context()
    return context


def bus_of(context: Any) -> LocalBus:
    """The bus of ``context`` (an rclpy Context; None: the default context), created on first use."""
    context = _context(context)
    bus = _BUSES.get(context)
    if bus is None:
        bus = _BUSES[context] = LocalBus()
    return bus


def open_bus(context: Any, names: Iterable[str]) -> LocalBus:
    """A fresh bus for ``context`` with the co-hosted node ``names`` declared (an in-process run in a
    context that outlives it, e.g. a test fixture's: the previous run's bus is gone with its nodes).
    Pair with :func:`close_bus`."""
    bus = _BUSES[_context(context)] = LocalBus()
    bus.declare(names)
    return bus


def close_bus(context: Any, bus: LocalBus) -> None:
    """Forget ``bus`` (if it is still ``context``'s): its nodes are destroyed."""
    context = _context(context)
    if _BUSES.get(context) is bus:
        del _BUSES[context]


def subscribe_raw(node: Any, msg_type: type, topic: str, callback: Callable[[bytes], None], profile: Any, *,
                  publisher_node: str | None, local: bool, run_id: int | None = None) -> Any:
    """A raw subscription of ``topic`` (relative to ``node``'s namespace): through the bus when ``local``
    and ``publisher_node`` (the name of the node that publishes it, in ``node``'s namespace) is declared
    co-hosted, else the DDS subscription ``node.create_subscription(..., raw=True)``, filtered by
    ``run_id`` in the middleware when given (:mod:`consensus_agent.run_filter`; the bus carries only this
    process's messages)."""
    if local and publisher_node is not None:
        bus = bus_of(node.context)
        if bus.cohosted(publisher_node):
            return bus.subscribe(node, node.resolve_topic_name(topic), callback)
    return run_filter.create_subscription(node, msg_type, topic, callback, profile, run_id=run_id, raw=True)


def local_publisher(node: Any, publisher: Any) -> LocalPublisher:
    """``publisher`` (created on ``node``) wrapped so that local subscribers get its bytes too."""
    return bus_of(node.context).publisher(publisher)
