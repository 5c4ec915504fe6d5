"""topology_manager node: publishes the active communication graph of the experiment.

It samples the Markov switching signal with
``consensus_core.network.markov.sample_path_from_seed(design.generator, horizon=T,
initial_mode=topology.initial_mode, seed=simulation.seed)`` -- the call the centralised reference
makes, so both see the same path -- and publishes its segments on ``<ns>/topology``
(``consensus_interfaces/msg/Topology``; reliable, transient local, keep last 100). A fixed
topology is the one-segment case (valid_until = +inf). It also publishes the experiment
description once on ``<ns>/experiment`` (transient local) so a recording is self-contained.

Start: segment 0 is published only once the ROS graph is connected -- every agent state topic has
a publisher and its expected subscribers (its out-neighbours, the readers of its xi_hat; every
expected observer; with ``design.exchange: observer`` the agents' subscriptions are on
``<agent>/exchange`` instead, the observers' on ``<agent>/state``), in lockstep every agent progress
topic has a publisher and its expected subscribers (its in-neighbours that are not out-neighbours: their
flow control reads it, the others read its state; this manager when it runs the lockstep clock of a
switching topology), the topology topic has N +
(number of observers) subscribers,
and every expected observer has announced on ``<ns>/ready`` that ITS OWN subscriptions have matched
their publishers (:mod:`consensus_agent.readiness`). The graph counts above are what the publishers'
side sees; DDS discovery is not symmetric, and an observer (recorder, monitor: outside the lockstep
flow control) may match a publisher seconds after that publisher has matched it, which the
transient-local history covers only up to ``qos_depth`` samples. Expected observers: the node names
in ``expect_ready``, plus ``recorder`` if ``expect_recorder``. A subscriber that shares a process with
the agent it reads (parameter ``layout``: one space-separated group of node names per process, from the
launcher's agent groups or the in-process runner) gets the state (exchange) bytes through the process-local
bus (:mod:`consensus_agent.local_bus`) and has no DDS subscription, so it is not counted, unless
``runtime.local_delivery`` is false; progress reports always travel over DDS. Without ``layout``
nothing is co-hosted. On a timeout (``discovery_timeout``)
it logs which topic misses whom and which observer is not ready (with the subscriptions it reported
as lacking a publisher) and exits with code 1.

Clock:

lockstep
    (Only with more than one segment; a fixed topology needs no clock.) Segment s is released once every agent has published the sample at which it is needed, i.e.
    when valid_from(s) <= tau = min_i t_{k_i}, k_i the newest progress agent i reported on
    ``<agent>/progress`` (sparse: every S samples, and when the agent waits for a segment, so the
    slowest agent's report reaches the start of the segment it waits for; :mod:`consensus_core.progress`).
    An agent therefore always knows which graph holds at t_k before it computes sample k, and no agent
    learns a switch before the slowest one reaches it.
realtime
    Segment 0 is stamped with the common wall start time t0 = now + start_delay; segment s is
    published at wall time t0 + valid_from(s) / time_scale.

Usage::

    python -m topology_manager.topology_node --ros-args -p config:=/abs/path.yaml [-p mode:=...]
        [-p expect_recorder:=false] [-p "expect_ready:=[recorder, launch_monitor]"]
        [-p discovery_timeout:=30.0] [-p start_delay:=0.5] [-p "layout:=[agent1 agent2, agent3 agent4]"]

Exit codes: 0 clean stop, 1 discovery timeout or run-time failure, 2 bad input (one line, no traceback).
"""

from __future__ import annotations

import sys

from rclpy.node import Node
from rclpy.parameter import Parameter

from std_msgs.msg import String

from consensus_agent import params, qos, run_filter
from consensus_agent.throttle import LogThrottle
from consensus_agent.readiness import parse_ready
from consensus_agent.spinning import run_node_main
from consensus_interfaces.msg import AgentProgress, Experiment, Topology
from consensus_core import wire
from consensus_core.design import NetworkDesign
from consensus_core.errors import ConfigError, ConsensusError
from consensus_core.network.markov import sample_path_from_seed
from consensus_core.network.segment import TopologySegment
from consensus_core.progress import ProgressBook

__all__ = ["TopologyManagerNode", "DiscoveryTimeout", "NODE_NAME", "main"]

NODE_NAME = "topology_manager"
DISCOVERY_POLL = 0.1     # s between graph checks before the start


class DiscoveryTimeout(ConsensusError, TimeoutError):
    """Not every expected publisher/subscriber appeared within ``discovery_timeout``."""


def _parse_layout(groups: list[str] | None, where: str) -> dict[str, int]:
    """The ``layout`` parameter (one space-separated group of node names per process) as node -> group."""
    out: dict[str, int] = {}
    for g, text in enumerate(groups or ()):
        for name in text.split():
            if "/" in name or "," in name:
                raise ConfigError(f"expected node names separated by spaces, found {name!r} in {text!r}",
                                  source=where, key="layout")
            if name in out:
                raise ConfigError(f"node {name!r} is in two process groups", source=where, key="layout")
            out[name] = g
    return out


class TopologyManagerNode(Node):
    """Samples sigma(t) and publishes its segments; see the module docstring.

    Parameters
    ----------
    context, parameter_overrides
        As for :class:`rclpy.node.Node`.
    design
        A precomputed design (in-process runs); then the ``config`` parameter is not read.

    Raises
    ------
    ConsensusError
        Bad parameters, config or design (the node is destroyed before raising).
    """

    def __init__(self, *, node_name: str = NODE_NAME, namespace: str | None = None, context=None,
                 parameter_overrides: list[Parameter] | None = None, design: NetworkDesign | None = None,
                 cli_args: list[str] | None = None) -> None:
        namespace = params.node_namespace(namespace, design)
        super().__init__(node_name, namespace=namespace, context=context, parameter_overrides=parameter_overrides,
                         cli_args=cli_args)
        try:
            values = params.declare_and_read(self, params.MANAGER_PARAMETERS)
            where = params.parameters_of(self)
            self.settings = params.resolve_settings(values, design=design, where=where)
            for key in ("discovery_timeout", "start_delay"):
                if values[key] < 0:
                    raise ConfigError(f"expected a number >= 0, found {values[key]}", source=where, key=key)
            for name in values["expect_ready"] or ():
                if any(c in name for c in " /"):
                    raise ConfigError(f"expected node names (no spaces or slashes), found {name!r}", source=where,
                                      key="expect_ready")
            self.layout = _parse_layout(values["layout"], where)
            if not self.settings.config.runtime.local_delivery:
                self.layout = {}       # runtime.local_delivery: false -> every subscription is on DDS
        except BaseException:
            self.destroy_node()
            raise
        st = self.settings
        d = st.design
        cfg = st.config
        self.design = d
        self.mode = st.mode
        self.expect_recorder = bool(values["expect_recorder"])
        #: observer node names that must subscribe to every topic and announce readiness before segment 0
        self.observers: list[str] = list(dict.fromkeys(
            [*(values["expect_ready"] or ()), *(["recorder"] if self.expect_recorder else [])]))
        self.ready_observers: dict[str, float] = {}        # name -> s after this node's start
        self.observer_waiting: dict[str, list[str]] = {}   # name -> topics it reported without a publisher
        self.discovery_timeout = float(values["discovery_timeout"])
        self.start_delay = float(values["start_delay"])
        self.path = sample_path_from_seed(d.generator, horizon=cfg.simulation.T,
                                          initial_mode=cfg.topology.initial_mode, seed=cfg.simulation.seed)
        self.segments: list[TopologySegment] = self.path.segments(open_ended=True)
        self.released = 0               # segments published so far
        self.started = False
        self.t0_ns: int | None = None
        self._names = [a.name for a in d.agents]
        self._all_done_logged = False
        self._deadline_ns: int | None = None
        self._throttle = LogThrottle(5.0)
        self._created_ns = self.get_clock().now().nanoseconds
        self._graph_logged = False

        self._topo_pub = self.create_publisher(Topology, wire.TOPOLOGY_TOPIC, qos.topology_qos())
        self._exp_pub = self.create_publisher(Experiment, wire.EXPERIMENT_TOPIC, qos.experiment_qos())
        self._progress_subs = []
        # The lockstep clock needs the agents' progress only when there is a switch to release: from their
        # sparse progress reports (raw bytes, checked by the book), not their state streams (issue 11).
        self.tracks_progress = self.mode == "lockstep" and len(self.segments) > 1
        #: every agent's newest reported progress; rejected reports counted per sender and reason
        self.progress = ProgressBook(self._names, range(d.N) if self.tracks_progress else (),
                                     run_id=cfg.runtime.run_id, h=st.h, last=st.num_samples)
        if self.tracks_progress:
            # progress reports travel over DDS in every layout (a few per agent and window), so the manager
            # reads them the same way in process and out of it
            self._progress_subs = [
                run_filter.create_subscription(self, AgentProgress, wire.progress_topic(name),
                                               lambda raw, i=i: self._on_progress(i, raw), qos.progress_qos(),
                                               run_id=run_filter.filter_id(cfg.runtime), raw=True)
                for i, name in enumerate(self._names)
            ]
        self._ready_sub = None
        if self.observers:
            self._ready_sub = self.create_subscription(String, wire.READY_TOPIC, self._on_ready,
                                                       qos.ready_qos())
        self._discovery_timer = self.create_timer(DISCOVERY_POLL, self._check_discovery)
        self._release_timer = self.create_timer(1.0, self._on_release_timer, autostart=False)
        self._publish_experiment()
        self.get_logger().info(
            f"{cfg.name}: {self.mode}, {len(self.segments)} topology segment(s) over T = {cfg.simulation.T:g} s "
            f"(seed {cfg.simulation.seed}); waiting for {d.N} agents"
            + (f" and the readiness of {self.observers}" if self.observers else ""))

    # ------------------------------------------------------------------ discovery
    def remote(self, subscribers, publisher: str) -> list[str]:
        """The nodes of ``subscribers`` that subscribe ``publisher``'s topics over DDS: all but those
        co-hosted with it (same ``layout`` group), which get its bytes through the process-local bus."""
        group = self.layout.get(publisher)
        return [s for s in subscribers if group is None or self.layout.get(s) != group]

    def expected_subscribers(self) -> dict[str, tuple[int, list[str]]]:
        """topic -> (minimum DDS subscriber count, names of the expected agent/manager subscriber nodes);
        the count includes one subscription per expected observer (:attr:`observers`); subscribers
        co-hosted with the agent (``layout``) use the process-local bus and are not counted."""
        d = self.design
        out: dict[str, tuple[int, list[str]]] = {}
        manager = [self.get_name()] if self.tracks_progress else []     # progress reports come over DDS
        for a in d.agents:
            rec = len(self.remote(self.observers, a.name))
            # the readers of its xi_hat (theta, v): its out-neighbours, in both modes; co-hosted ones (layout)
            # get the bytes through the process-local bus
            peers = self.remote([self._names[j] for j in a.out_neighbours], a.name)
            if d.observer is None:
                out[self.resolve_topic_name(wire.state_topic(a.name))] = (len(peers) + rec, peers)
            else:       # the observer exchange: peers read <agent>/exchange, observers still <agent>/state
                out[self.resolve_topic_name(wire.exchange_topic(a.name))] = (len(peers), peers)
                out[self.resolve_topic_name(wire.state_topic(a.name))] = (rec, [])
            if self.mode == "lockstep":     # its progress, over DDS: the flow control of the in-neighbours that
                # do not read its state (an out-neighbour's state tells its progress), the manager's clock
                flow = [self._names[j] for j in a.in_neighbours if j not in a.out_neighbours]
                out[self.resolve_topic_name(wire.progress_topic(a.name))] = (len(flow) + len(manager),
                                                                             flow + manager)
        # the topology topic stays on DDS for everyone (a few messages per run)
        out[self.resolve_topic_name(wire.TOPOLOGY_TOPIC)] = (d.N + len(self.observers), list(self._names))
        return out

    def missing_endpoints(self) -> list[str]:
        """What is not discovered or not ready yet, one line per topic / observer (empty: ready to start)."""
        return self.missing_in_graph() + self.unready_observers()

    def missing_in_graph(self) -> list[str]:
        """Publishers and subscriptions not in the ROS graph yet, one line per topic (readiness aside)."""
        problems = []
        observed = {self.resolve_topic_name(wire.state_topic(a.name)) for a in self.design.agents} | \
            {self.resolve_topic_name(wire.TOPOLOGY_TOPIC)}
        publisher = {self.resolve_topic_name(kind(a.name)): a.name for a in self.design.agents
                     for kind in (wire.state_topic, wire.exchange_topic)}
        for topic, (count, names) in self.expected_subscribers().items():
            have = self.count_subscribers(topic)
            if have < count:
                present = {i.node_name for i in self.get_subscriptions_info_by_topic(topic)}
                observers = (self.remote(self.observers, publisher[topic]) if topic in publisher else self.observers)
                missing = [n for n in [*names, *(observers if topic in observed else ())] if n not in present]
                problems.append(f"{topic}: {have}/{count} subscribers, missing {missing or '(unnamed)'}")
        kinds = ((wire.state_topic,) + ((wire.exchange_topic,) if self.design.observer is not None else ())
                 + ((wire.progress_topic,) if self.mode == "lockstep" else ()))
        for a in self.design.agents:
            for kind in kinds:
                topic = self.resolve_topic_name(kind(a.name))
                if self.count_publishers(topic) < 1:
                    problems.append(f"{topic}: no publisher (agent {a.name!r})")
        return problems

    def unready_observers(self) -> list[str]:
        """One line per expected observer that has not announced readiness on ``<ns>/ready``."""
        pending = [n for n in self.observers if n not in self.ready_observers]
        if not pending:
            return []
        topic = self.resolve_topic_name(wire.READY_TOPIC)
        in_graph = set(self.get_node_names())
        lines = []
        for name in pending:
            waiting = self.observer_waiting.get(name)
            if waiting:
                why = f"its subscriptions without a matched publisher: {waiting}"
            elif waiting is not None:
                why = "it reported itself not ready"
            elif name in in_graph:
                why = "no readiness message from it yet (the node is in the ROS graph)"
            else:
                why = "no readiness message from it, and no node of that name in the ROS graph"
            lines.append(f"{topic}: observer {name!r} not ready: {why}")
        return lines

    def _on_ready(self, msg: String) -> None:
        name, waiting = parse_ready(msg.data)
        if name not in self.observers or name in self.ready_observers:
            return
        if waiting is not None:
            self.observer_waiting[name] = waiting
            return
        after = (self.get_clock().now().nanoseconds - self._created_ns) * 1e-9
        self.ready_observers[name] = after
        self.observer_waiting.pop(name, None)
        self.get_logger().info(f"observer {name!r} ready after {after:.2f} s "
                               f"({len(self.ready_observers)}/{len(self.observers)})")

    def _check_discovery(self) -> None:
        now = self.get_clock().now().nanoseconds
        if self._deadline_ns is None:
            self._deadline_ns = now + int(self.discovery_timeout * 1e9)
        in_graph, unready = self.missing_in_graph(), self.unready_observers()
        missing = in_graph + unready
        if not missing:
            self._discovery_timer.cancel()
            self._start(now)
            return
        if not in_graph and not self._graph_logged:
            self._graph_logged = True
            self.get_logger().info(f"graph connected {(now - self._created_ns) * 1e-9:.2f} s after this node's "
                                   f"start; waiting for the readiness of "
                                   f"{[n for n in self.observers if n not in self.ready_observers]}")
        if now >= self._deadline_ns:
            self._discovery_timer.cancel()
            for line in missing:
                self.get_logger().error(f"discovery timeout: {line}")
            raise DiscoveryTimeout(f"not every agent/recorder appeared within "
                                   f"{self.discovery_timeout:g} s (or an observer was not ready): "
                                   + "; ".join(missing))

    # ------------------------------------------------------------------ publication
    def _start(self, now_ns: int) -> None:
        self.started = True
        if self.mode == "lockstep":
            self.t0_ns = now_ns
            self._release(0, now_ns)
            self._release_lockstep()
        else:
            self.t0_ns = now_ns + int(round(self.start_delay * 1e9))
            self._release(0, self.t0_ns)
            self._schedule_next(now_ns)
        after = (now_ns - self._created_ns) * 1e-9
        ready = f", observers ready: {sorted(self.ready_observers)}" if self.observers else ""
        self.get_logger().info(f"all endpoints discovered{ready}; started ({self.mode}) {after:.2f} s after "
                               f"this node's start")

    def _release(self, index: int, stamp_ns: int) -> None:
        seg = self.segments[index]
        d = self.design
        self._topo_pub.publish(wire.encode_topology(qos.message_types(), wire.TopologySegment(
            index=seg.index, mode=seg.mode, graph_name=d.graph_names[seg.mode], adjacency=d.adjacencies[seg.mode],
            valid_from=seg.valid_from, valid_until=seg.valid_until, stamp_ns=int(stamp_ns),
            run_id=self.settings.config.runtime.run_id)))
        self.released = index + 1
        if index > 0 or len(self.segments) > 1:
            self.get_logger().info(f"segment {seg.index}: graph {d.graph_names[seg.mode]!r} on "
                                   f"[{seg.valid_from:.4f}, {seg.valid_until:.4f}) s")

    def _on_progress(self, i: int, raw: bytes) -> None:
        # the run, the sender, the stamp and a sample the run can have (raw subscription: the CDR bytes,
        # decoded by consensus_core.cdr and checked by wire.check_progress, in the progress book)
        problem = self.progress.receive(i, raw)
        if problem is not None:
            if self._throttle(i):
                self.get_logger().warning(f"ignored a progress report on the topic of {self._names[i]!r}: "
                                          f"{problem[1]} [{problem[0]}; {self.progress.rejected()}]")
            return
        self._release_lockstep()

    def destroy_node(self) -> None:
        book = getattr(self, "progress", None)
        if book is not None and book.dropped:
            self.get_logger().warning(f"rejected progress reports (sender: reason: count): {book.rejected()}")
        super().destroy_node()

    def _release_lockstep(self) -> None:
        if not self.started or not self.tracks_progress:
            return
        k_min = self.progress.slowest()
        if k_min < 0:
            return
        tau = k_min * self.settings.h           # the earliest time some agent still needs a graph for
        while self.released < len(self.segments) and self.segments[self.released].valid_from <= tau:
            self._release(self.released, self.get_clock().now().nanoseconds)
        if k_min >= self.settings.num_samples and not self._all_done_logged:
            self._all_done_logged = True
            self.get_logger().info(f"all {self.design.N} agents published sample {k_min}: run complete")

    def _due_ns(self, index: int) -> int:
        return self.t0_ns + int(round(self.segments[index].valid_from / self.settings.time_scale * 1e9))

    def _schedule_next(self, now_ns: int) -> None:
        if self.released >= len(self.segments):
            return
        self._release_timer.timer_period_ns = max(self._due_ns(self.released) - now_ns, 1)
        self._release_timer.reset()

    def _on_release_timer(self) -> None:
        self._release_timer.cancel()
        now = self.get_clock().now().nanoseconds
        while self.released < len(self.segments) and self._due_ns(self.released) <= now:
            self._release(self.released, now)
        self._schedule_next(now)

    def _publish_experiment(self) -> None:
        self._exp_pub.publish(wire.encode_experiment(qos.message_types(), wire.ExperimentInfo(
            name=self.settings.config.name, config_yaml=self.settings.config.to_yaml(),
            design_yaml=self.design.to_yaml(), stamp_ns=self.get_clock().now().nanoseconds)))


def main(args: list[str] | None = None) -> int:
    """Entry point (Jazzy pattern). Returns the process exit code."""
    argv = list(sys.argv if args is None else args)
    return run_node_main("topology_manager", lambda: TopologyManagerNode(namespace=params.config_namespace(argv)),
                         argv, failures=(DiscoveryTimeout,))


if __name__ == "__main__":
    sys.exit(main())
