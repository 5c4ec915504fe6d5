"""The launcher's thin rclpy part: :class:`RosMonitor`, a :class:`consensus_agent.monitor.RunMonitor`
on one node in a private Context of the launching process.

Imported lazily by :mod:`consensus_agent.launch.run` (``import consensus_agent.launch`` stays
rclpy-free). No rclpy signal handlers: the launcher owns SIGINT and SIGTERM
(:class:`consensus_agent.stopping.StopLatch`). The node subscribes to every state topic (transient
local, so it also gets what was published before it matched), announces its readiness on
``<ns>/ready`` once those subscriptions (and the topology one) have matched (the topology manager
waits for it: ``expect_ready``), and listens there to show who is ready.

Topic names come from :mod:`consensus_agent.qos` (absolute, under the config's
``runtime.namespace``); ``namespace`` only places the monitor node itself.
"""

from __future__ import annotations

import contextlib

from .errors import PlanError
from .plan import MONITOR_NAME

__all__ = ["RosMonitor"]


class RosMonitor:
    """Progress, readiness and the collected trajectory of a multi-process run.

    Parameters
    ----------
    design
        The run's NetworkDesign.
    namespace
        Namespace of the monitor node, so of the topics it watches (None: the config's runtime.namespace,
        where the nodes are unless the launcher moved them).
    """

    def __init__(self, design, *, namespace: str | None = None) -> None:
        try:
            import rclpy
            from rclpy.context import Context
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.signals import SignalHandlerOptions

            from std_msgs.msg import String

            from consensus_agent import qos
            from consensus_agent.monitor import RunMonitor
            from consensus_core import wire
            from consensus_agent.readiness import parse_ready
        except ImportError as exc:
            raise PlanError(f"the progress monitor needs rclpy and consensus_agent.monitor ({exc}); "
                            f"run with the project venv (source scripts/env.sh)") from None

        self._rclpy = rclpy
        cfg = design.config
        self.context = Context()
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            ns = cfg.runtime.namespace if namespace is None else namespace
            self.node = rclpy.create_node(MONITOR_NAME, namespace=ns, context=self.context)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
            # an observer of the flow control: the agents get this node's name in their ``observers``
            self.monitor = RunMonitor(self.node, design, report_progress=True)
            self.monitor.announce_ready_when_matched()
            self.ready: set[str] = set()

            def on_ready(msg) -> None:
                name, waiting = parse_ready(msg.data)
                if waiting is None:
                    self.ready.add(name)

            self._ready_sub = self.node.create_subscription(String, wire.READY_TOPIC, on_ready, qos.ready_qos())
        except BaseException:
            rclpy.try_shutdown(context=self.context)
            raise
        self.state_topics = [wire.state_topic(a.name) for a in cfg.agents]     # relative to the node
        self.topology_topic = wire.TOPOLOGY_TOPIC

    def spin(self, timeout: float) -> None:
        """Handle what arrives within ``timeout`` s, then whatever is already queued."""
        self.executor.spin_once(timeout_sec=timeout)
        for _ in range(1000):
            before = sum(self.monitor.received)
            self.executor.spin_once(timeout_sec=0)
            if sum(self.monitor.received) == before:
                break

    def drain(self, *, quiet: float = 1.0, limit: float = 5.0) -> None:
        """Take what is still on its way: spin until nothing new arrived for ``quiet`` s (at most ``limit`` s).
        Before the launcher acts on a dead agent, so that its newest sample is the last it published."""
        import time

        end = time.monotonic() + limit
        while time.monotonic() < end:
            before = sum(self.monitor.received)
            t0 = time.monotonic()
            self.executor.spin_once(timeout_sec=quiet)
            # nothing new within the whole quiet period: done (a return before it ran another callback)
            if sum(self.monitor.received) == before and time.monotonic() - t0 >= 0.9 * quiet:
                return

    def other_nodes(self, wait: float) -> list[str]:
        """The nodes in this node's namespace but this one (``/ns/name``): the first ones discovered within
        ``wait`` s (returns as soon as there are some), else []. Nodes of other namespaces use other topics
        (every topic is relative), so they share the domain without meeting this run."""
        import time

        end = time.monotonic() + wait
        name_ns = (self.node.get_name(), self.node.get_namespace())
        own_ns = _namespace(name_ns[1])
        while True:
            found = sorted(f"{ns.rstrip('/')}/{name}" for name, ns in self.node.get_node_names_and_namespaces()
                           if (name, ns) != name_ns and _namespace(ns) == own_ns)
            if found or time.monotonic() >= end:
                return found
            self.executor.spin_once(timeout_sec=min(0.05, max(end - time.monotonic(), 0.0)))

    def newest(self) -> dict[str, int]:
        return self.monitor.progress()

    def agents_discovered(self) -> int:
        """Agents whose state publisher this node has discovered."""
        return sum(1 for t in self.state_topics if self.node.count_publishers(t) > 0)

    def samples_per_second(self) -> float:
        return self.monitor.samples_per_second()

    def output_spread(self) -> list[float] | None:
        """Per output channel, the spread of the agents' newest outputs (see RunMonitor.output_spread)."""
        return self.monitor.output_spread()

    def all_done(self, last: int, *, excluding=()) -> bool:
        return self.monitor.all_done(last, excluding=excluding)

    def last_sample_of(self, name: str) -> dict | None:
        return self.monitor.last_sample_of(name)

    def trajectory(self, meta: dict, *, allow_missing=()):
        """(Trajectory, "") or (None, why not)."""
        from consensus_agent.monitor import IncompleteRun

        try:
            return self.monitor.trajectory(meta=meta, allow_missing=allow_missing), ""
        except IncompleteRun as exc:
            return None, f"no trajectory saved: {exc}"

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.executor.shutdown(timeout_sec=1.0)
        with contextlib.suppress(Exception):
            self.node.destroy_node()
        with contextlib.suppress(Exception):
            self._rclpy.try_shutdown(context=self.context)


def _namespace(ns: str) -> str:
    """``ns`` without a trailing ``/`` (the root namespace: ``/``)."""
    return ns.rstrip("/") or "/"
