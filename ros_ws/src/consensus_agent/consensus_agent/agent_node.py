"""consensus_agent node: one agent of the experiment, as a ROS 2 node.

The node simulates its own plant, computes xi from x with its own feedback linearization, runs its
compensator, and computes v_i = -mu K sum_j a_ij(t) (xi_hat_i - xi_hat_j) from the xi_hat its
in-neighbours publish. It holds no control math: every sample is the same sequence of
:mod:`consensus_core.simulation.agent_step` calls the centralised reference makes
(``cooperative_input`` -> ``AgentStepper.advance`` -> ``xi_hat`` / ``output`` / ``plant_input``),
so a lockstep run equals the reference bit for bit.

Usage (the CLI contract the launch script relies on)::

    python -m consensus_agent.agent_node --ros-args -p config:=/abs/path.yaml -p agent:=agent1 \\
        [-p mode:=lockstep|realtime] [-r __ns:=/consensus] [-r __node:=agent1]

Topics are relative to the node namespace (:mod:`consensus_core.wire`): the node publishes
``<agent>/state`` and subscribes to its peers' ``<peer>/state`` and to ``topology``. The namespace is
the config's ``runtime.namespace`` unless ``-r __ns:=...`` moves the node (and so its experiment).

Optional parameters: ``time_scale``, ``qos_depth``, ``lockstep_window`` (override the config's
``runtime`` section) and ``overrides`` (YAML merged over the config, e.g. ``'{simulation: {T: 3.0}}'``).
Exit codes: 0 clean stop (Ctrl-C / SIGTERM), 1 run-time failure (e.g. the simulation diverged),
2 bad input (config, parameters, design), reported on one line without a traceback.

Time modes
----------
lockstep
    Sample k is computed only once the agent holds the topology segment valid at t_k and the
    sample-k xi_hat of every active in-neighbour (a_ij(t_k) > 0). Event-driven: every received
    message calls :meth:`AgentNode._advance`. Flow control: the agent does not compute sample k+1
    while an out-neighbour's newest sample is < k + 1 - W (W = runtime.lockstep_window), so no agent
    runs away and buffers stay bounded. Deterministic; no central clock.
realtime
    Sample k is due at wall time t0 + k h / time_scale (t0 = the stamp of topology segment 0). At
    tick k the agent publishes sample k (the state it reached over the previous period) and computes
    v_k from the newest xi_hat it holds from each active in-neighbour (zero-order hold); the age of
    that data is published in ``neighbor_age``. A neighbour never heard from is left out of the sum
    (logged once); nothing waits, so missing or late neighbours degrade the run but never stall it.
"""

from __future__ import annotations

import sys

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter

from consensus_interfaces.msg import AgentState, Topology
from consensus_core import wire
from consensus_core.design import NetworkDesign
from consensus_core.errors import SimulationError
from consensus_core.simulation.agent_step import AgentStepper, cooperative_input, gather_neighbours

from . import params, qos
from .links import NeighbourLink
from .throttle import LogThrottle
from .topology_book import TopologyBook
from .spinning import run_node_main

__all__ = ["AgentNode", "main", "MAX_SAMPLES_PER_CALLBACK", "MAX_TICKS_PER_CALLBACK", "DEFAULT_NODE_NAME"]

#: Samples one callback may compute before yielding to the executor (so, in one process, one agent
#: cannot starve the others); the rest is resumed by a zero-period one-shot timer.
MAX_SAMPLES_PER_CALLBACK = 50
#: Real time: due ticks one callback may process when behind schedule. One, so that between two
#: catch-up ticks the executor delivers what the neighbours published meanwhile (rclpy's
#: single-threaded executor takes one message per subscription per round); a late agent then
#: catches up with data as fresh as it can be.
MAX_TICKS_PER_CALLBACK = 1
DEFAULT_NODE_NAME = "consensus_agent"


class AgentNode(Node):
    """One agent. Construct with ROS parameters (per process) or with a ready ``design`` (in process).

    Parameters
    ----------
    node_name
        Default: the ``agent`` parameter override, else ``consensus_agent`` (``-r __node:=`` wins).
    namespace
        The node's namespace (its topics are relative to it); default the design's
        ``runtime.namespace`` (in process) or ``/`` (``main`` passes the config file's). A
        ``-r __ns:=...`` remap wins over both.
    context, parameter_overrides
        As for :class:`rclpy.node.Node`.
    design
        A precomputed :class:`~consensus_core.design.network_design.NetworkDesign` (in-process runs share one);
        then the ``config`` parameter is not read.
    link_factory
        The neighbour transport (default :class:`~consensus_agent.links.NeighbourLink`).

    Raises
    ------
    ConsensusError
        Bad parameters, config or design (the node is destroyed before raising).
    """

    def __init__(self, *, node_name: str | None = None, namespace: str | None = None, context=None,
                 parameter_overrides: list[Parameter] | None = None, design: NetworkDesign | None = None,
                 link_factory=NeighbourLink, cli_args: list[str] | None = None) -> None:
        name = node_name or params.override_value(parameter_overrides, "agent") or DEFAULT_NODE_NAME
        namespace = params.node_namespace(namespace, design)
        super().__init__(name, namespace=namespace, context=context, parameter_overrides=parameter_overrides,
                         cli_args=cli_args)
        try:
            values = params.declare_and_read(self, params.AGENT_PARAMETERS)
            where = params.parameters_of(self)
            self.settings = params.resolve_settings(values, design=design, where=where)
            self.agent = params.select_agent(self.settings, values["agent"], where=where)
        except BaseException:
            self.destroy_node()
            raise
        st = self.settings
        d = st.design
        self.design = d
        self.index = self.agent.index
        self.mode = st.mode
        self.num_samples = st.num_samples
        self.h = st.h
        self.window = st.lockstep_window
        self.stepper = AgentStepper(self.agent, h=st.h, substeps=st.config.simulation.substeps)
        self._K, self._mu = d.K, d.mu
        self._p, self._m = d.p, self.agent.lin.m   # v_i in R^p, u_i in R^{m_i} (row 0 of both is zero)
        self._in = self.agent.in_neighbours
        self._out = self.agent.out_neighbours
        self._names = [a.name for a in d.agents]
        # run state: sample k published, state s at t_k
        self.k = -1
        self._s = self.stepper.initial_state()
        self._xi = self.stepper.xi_hat(self._s)     # xi_hat at t_k, computed once per sample
        self._started = False
        self.done = False
        self._warned_missing: set[int] = set()
        self._warned_late: set[int] = set()
        self.overruns = 0                # real time: ticks processed more than one period late
        self.topology_dropped = 0        # malformed Topology messages
        self._throttle = LogThrottle(5.0)
        self._pending = None            # real time: (v, u, segment, ids, ages) for the next publication
        self._t0_ns: int | None = None
        self._tick_k = 0                # real time: next tick to process

        lockstep = self.mode == "lockstep"
        peers = set(self._in) | (set(self._out) if lockstep else set())
        self._topology = TopologyBook(d)
        self._types = qos.message_types()
        self._pub = self.create_publisher(AgentState, wire.state_topic(self.agent.name), qos.state_qos(st.qos_depth))
        self._topo_sub = self.create_subscription(Topology, wire.TOPOLOGY_TOPIC, self._on_topology, qos.topology_qos())
        self.link = link_factory(self, design=d, peers=peers, buffered=self._in, depth=st.qos_depth,
                                 keep_history=lockstep, on_receive=self._on_neighbour)
        self._kick = self.create_timer(0.0, self._on_kick, autostart=False)
        self._period = st.h / st.time_scale
        self._tick = self.create_timer(self._period, self._on_tick, autostart=False)
        self.get_logger().info(
            f"agent {self.agent.name!r} (index {self.index}) ready: {self.mode}, "
            f"{f'r = {d.r}, r_i = {self.agent.r_i}' if d.p == 1 else f'r_l = {[c.r for c in d.channels]}, r_il = {list(self.agent.relative_degrees)}, m_i = {self.agent.lin.m}'}, "
            f"in-neighbours {[self._names[j] for j in self._in]}, out-neighbours "
            f"{[self._names[j] for j in self._out]}, samples 0..{self.num_samples} of h = {st.h} s, "
            f"namespace {self.get_namespace()!r}, step engine {self.stepper.engine}")

    # ------------------------------------------------------------------ callbacks
    def _on_topology(self, msg: Topology) -> None:
        seg, problem = self._topology.add(msg, check=self._check_row)
        if problem is not None:
            self.topology_dropped += 1
            if self._throttle("topology"):
                self.get_logger().error(f"dropped topology segment {msg.segment}: {problem}")
            return
        if seg is None:
            return                                   # a repeat
        if self.mode == "lockstep":
            if not self._started:
                self._start_lockstep()
            self._advance()
        else:
            self._on_segment_realtime(seg)

    def _check_row(self, seg: wire.TopologySegment) -> str | None:
        extra = [self._names[j] for j in np.flatnonzero(seg.adjacency[self.index] > 0) if j not in self._in]
        if extra:
            return f"agent {self.agent.name!r} would receive from {extra}, not in-neighbours in any graph of the config"
        return None

    def _on_neighbour(self, j: int) -> None:
        if self.mode == "lockstep":
            self._advance()

    def _on_kick(self) -> None:
        self._kick.cancel()
        if self.mode == "lockstep":
            self._advance()
        else:
            self._process_due()

    # ------------------------------------------------------------------ lockstep
    def _start_lockstep(self) -> None:
        self._started = True
        self.k = 0
        self._publish(0, np.zeros(self._p), np.zeros(self._m), 0, (), ())

    def _advance(self) -> None:
        """Compute every sample whose inputs are here (at most MAX_SAMPLES_PER_CALLBACK per call)."""
        if not self._started or self.done:
            return
        budget = MAX_SAMPLES_PER_CALLBACK
        while self.k < self.num_samples:
            if budget == 0:
                self._kick.reset()          # resume after the executor has served the others
                return
            k = self.k
            t_k = k * self.h
            seg = self._topology.covering(t_k)
            if seg is None:
                return                                           # the manager has not released it yet
            for o in self._out:
                if self.link.newest(o) < k + 1 - self.window:
                    return                                       # flow control: o is too far behind
            row = seg.adjacency[self.index]
            nb = gather_neighbours(row, self._in, lambda j: self.link.xi_hat_at(j, k))
            if not nb.complete:
                return                                           # wait for the missing sample k
            v = cooperative_input(self._K, self._mu, row, self._xi, nb.xi_hat)
            self._s = self.stepper.advance(self._s, v, t=t_k)
            self._xi = self.stepper.xi_hat(self._s)
            self.k = k + 1
            self._publish(self.k, v, self.stepper.plant_input(self._s, v), seg.index, nb.active,
                          (0.0,) * len(nb.active))
            self.link.release_before(self.k)
            budget -= 1
        self._finish()

    def _finish(self) -> None:
        if not self.done:
            self.done = True
            self._tick.cancel()
            self.get_logger().info(f"done: published sample {self.num_samples} (t = {self.num_samples * self.h:g} s)")

    # ------------------------------------------------------------------ real time
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_segment_realtime(self, seg: wire.TopologySegment) -> None:
        if not self._started:
            if seg.index == 0:
                self._t0_ns = seg.stamp_ns
            else:                                   # joined late: segment 0 is gone from the history
                self._t0_ns = seg.stamp_ns - int(round(seg.valid_from / self.settings.time_scale * 1e9))
                self.get_logger().warning(f"first topology segment received is {seg.index}, not 0; "
                                          f"start time estimated from its stamp")
            self._started = True
            self.k = 0
            self._publish(0, np.zeros(self._p), np.zeros(self._m), 0, (), ())  # the initial state is known before the start
            delay = self._t0_ns - self._now_ns()
            if delay > 0:
                self._tick.timer_period_ns = delay   # first tick exactly at t0, then every period
            else:
                self.get_logger().warning(f"joined {-delay / 1e9:.3f} s after the common start time; "
                                          f"catching up")
            self._tick.reset()
            return
        t_k = max(self.k, 0) * self.h
        if seg.valid_from < t_k:
            self.get_logger().warning(f"topology segment {seg.index} (from t = {seg.valid_from:.4f} s) arrived late: "
                                      f"this agent is already at t = {t_k:.4f} s")

    def _on_tick(self) -> None:
        if self._tick.timer_period_ns != int(round(self._period * 1e9)):
            self._tick.timer_period_ns = int(round(self._period * 1e9))   # after the aligned first tick
            self._tick.reset()
        self._process_due()

    def _process_due(self) -> None:
        """Process the ticks that are due (at most MAX_TICKS_PER_CALLBACK; the rest via the kick timer)."""
        period_ns = self._period * 1e9
        budget = MAX_TICKS_PER_CALLBACK
        now = self._now_ns()
        while not self.done and self._t0_ns + self._tick_k * period_ns <= now:
            if budget == 0:
                self._kick.reset()
                return
            lag = now - (self._t0_ns + self._tick_k * period_ns)
            if lag > period_ns:
                self.overruns += 1
                if self._throttle("late"):
                    self.get_logger().warning(f"tick {self._tick_k} processed {lag / 1e6:.1f} ms late "
                                              f"({self.overruns} ticks more than one period late so far)")
            self._tick_once(self._tick_k, now)
            self._tick_k += 1
            budget -= 1

    def _tick_once(self, k: int, now_ns: int) -> None:
        """Tick k: publish sample k (k >= 1), then compute v_k from the newest data and advance."""
        if k >= 1:
            self.k = k
            self._publish(k, *self._pending)
        if k >= self.num_samples:
            self._finish()
            return
        t_k = k * self.h
        seg = self._topology.covering(t_k)
        if seg is None:
            seg = self._topology.latest_before(t_k) or self._topology.newest()
            if seg.index not in self._warned_late:
                self._warned_late.add(seg.index)
                self.get_logger().warning(f"no topology segment covers t = {t_k:.4f} s yet; using segment "
                                          f"{seg.index} (valid [{seg.valid_from:.4f}, {seg.valid_until:.4f}))")
        row = seg.adjacency[self.index]
        newest = {j: self.link.newest_sample(j) for j in self._in}
        nb = gather_neighbours(row, self._in, lambda j: newest[j].xi_hat if newest[j] is not None else None)
        for j in nb.missing:
            if j not in self._warned_missing:
                self._warned_missing.add(j)
                self.get_logger().warning(f"in-neighbour {self._names[j]!r} not heard from yet at t = "
                                          f"{t_k:.4f} s; left out of v until it is (logged once)")
        ids = list(nb.xi_hat)
        ts = self.settings.time_scale
        ages = [(now_ns - self._t0_ns) / 1e9 - newest[j].t / ts for j in ids]
        v = cooperative_input(self._K, self._mu, row, self._xi, nb.xi_hat)
        self._s = self.stepper.advance(self._s, v, t=t_k)
        self._xi = self.stepper.xi_hat(self._s)
        self._pending = (v, self.stepper.plant_input(self._s, v), seg.index, ids, ages)

    # ------------------------------------------------------------------ output
    def _publish(self, k: int, v, u, segment: int, ids, ages) -> None:
        s = self._s
        self._pub.publish(wire.encode_state(self._types, wire.StateSample(
            agent_id=self.index, name=self.agent.name, sample=k, t=k * self.h, xi_hat=self._xi,
            y=self.stepper.output(s), v=v, u=u, x=self.stepper.plant_state(s), phi=self.stepper.compensator_state(s),
            topology_segment=int(segment),
            neighbor_ids=ids, neighbor_age=ages)))


def _node_name_from_argv(argv: list[str]) -> str:
    """The ``agent`` parameter given on the command line (``-p agent:=X``), used as the node name."""
    for a, b in zip(argv, argv[1:]):
        if a in ("-p", "--param") and b.startswith("agent:="):
            name = b.split(":=", 1)[1]
            return name if name.isidentifier() else DEFAULT_NODE_NAME
    return DEFAULT_NODE_NAME


def main(args: list[str] | None = None) -> int:
    """Entry point (Jazzy pattern). Returns the process exit code."""
    argv = list(sys.argv if args is None else args)
    return run_node_main("agent_node", lambda: AgentNode(node_name=_node_name_from_argv(argv),
                                                         namespace=params.config_namespace(argv)), argv,
                         failures=(SimulationError,))


if __name__ == "__main__":
    sys.exit(main())
