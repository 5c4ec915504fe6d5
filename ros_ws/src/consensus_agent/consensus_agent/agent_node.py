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
``<agent>/state`` and subscribes to its in-neighbours' ``<peer>/state`` and to ``topology``; in lockstep
it also publishes ``<agent>/progress`` (sparsely) and subscribes to the progress of its out-neighbours
that are not also in-neighbours (flow control, :mod:`consensus_core.progress`; the others' states it
reads anyway), never to an out-neighbour's state for flow control alone. The namespace is the config's
``runtime.namespace`` unless ``-r __ns:=...`` moves the node (and so its experiment).

Optional parameters: ``time_scale``, ``qos_depth``, ``lockstep_window`` (override the config's
``runtime`` section) and ``overrides`` (YAML merged over the config, e.g. ``'{simulation: {T: 3.0}}'``).
Exit codes: 0 clean stop (Ctrl-C / SIGTERM), 1 run-time failure (e.g. the simulation diverged),
2 bad input (config, parameters, design), reported on one line without a traceback.

With ``design.exchange: observer`` (the Remark after Thm 1) the node also publishes ``<agent>/exchange``
(AgentExchange: theta_i = C xi_hat_i and v_i) and subscribes to its peers' exchange topics instead of
their state; it keeps an observer copy of itself and of each in-neighbour
(:class:`~consensus_core.simulation.estimates.EstimateBank`, the reference's calls) and v_i uses the
estimates.

Time modes
----------
The decisions of both modes are ROS-free (:mod:`consensus_core.runtime`); the node maps its timers,
subscriptions and publishers onto them.

lockstep
    :class:`~consensus_core.runtime.lockstep.LockstepScheduler`: sample k is computed only once the
    agent holds the topology segment valid at t_k and the sample-k xi_hat of every active in-neighbour
    (a_ij(t_k) > 0). Event-driven: every received message calls :meth:`AgentNode._advance`. Flow
    control: the agent does not compute sample k+1 while an out-neighbour's known progress (its newest
    ``<o>/progress`` report; for an out-neighbour that is also an in-neighbour, its newest state
    received) is < k + 1 - W (W = runtime.lockstep_window), so no agent runs away and buffers stay
    bounded. It reports its own progress at every multiple of S = max(1, W // 2), at the last sample and
    when it waits for a topology segment (:mod:`consensus_core.progress`: why this cannot deadlock).
    Deterministic; no central clock. An out-neighbour's report beyond what it can have reached counts
    as that bound (``progress_clamped``), and an in-neighbour's sample beyond the window is held until
    the agent reaches it (:mod:`consensus_core.holding`): a forged or mistaken report can delay the run,
    not stop it.
realtime
    :class:`~consensus_core.runtime.tick_clock.TickClock`: sample k is due at wall time t0 + k h /
    time_scale (t0 = the stamp of topology segment 0). At tick k the agent publishes sample k (the state
    it reached over the previous period) and computes v_k from the newest xi_hat it holds from each
    active in-neighbour (zero-order hold; data older than ``runtime.stale_after`` held or dropped,
    :class:`~consensus_core.runtime.stale.StalePolicy`); the age of that data is published in
    ``neighbor_age``. A neighbour never heard from is left out of the sum (logged once); nothing waits,
    so missing or late neighbours degrade the run but never stall it.
"""

from __future__ import annotations

import functools
import sys
import time

import numpy as np
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter

from consensus_interfaces.msg import AgentExchange, AgentProgress, AgentState, Topology
from consensus_core import cdr, progress, wire
from consensus_core.periods import PeriodHistogram
from consensus_core.design import NetworkDesign
from consensus_core.errors import ConfigError, SimulationError, StallError
from consensus_core.network.impairments import DelayedView
from consensus_core.runtime import CLOCK_SLACK, LockstepScheduler, StalePolicy, TickClock, TopologyBook, Wait
from consensus_core.simulation.agent_step import AgentStepper, cooperative_input, gather_neighbours, impaired_input
from consensus_core.simulation.estimates import EstimateBank
from consensus_core.resume import ResumePoint, read_resume_point

from . import local_bus, params, qos, run_filter
from .agent_report import ReportSink
from .links import ImpairedLink, NeighbourLink
from .throttle import LogThrottle
from .spinning import run_node_main

__all__ = ["AgentNode", "main", "MAX_SAMPLES_PER_CALLBACK", "MAX_TICKS_PER_CALLBACK", "DEFAULT_NODE_NAME",
           "CLOCK_SLACK"]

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
        The neighbour transport (default :class:`~consensus_agent.links.NeighbourLink`; with an active
        ``impairments:`` section in real time, :class:`~consensus_agent.links.ImpairedLink`).
    services
        False: no parameter services and no type-description service (what the agent processes the
        launcher starts use: ``ros2 param`` cannot reach them, and discovery has 14 endpoints less per
        agent to match).

    Raises
    ------
    ConsensusError
        Bad parameters, config or design (the node is destroyed before raising).
    """

    def __init__(self, *, node_name: str | None = None, namespace: str | None = None, context=None,
                 parameter_overrides: list[Parameter] | None = None, design: NetworkDesign | None = None,
                 link_factory=NeighbourLink, cli_args: list[str] | None = None, services: bool = True) -> None:
        name = node_name or params.override_value(parameter_overrides, "agent") or DEFAULT_NODE_NAME
        namespace = params.node_namespace(namespace, design)
        if not services:    # no parameter / type-description services: 14 fewer DDS endpoints to discover
            parameter_overrides = [*(parameter_overrides or []),
                                   Parameter("start_type_description_service", value=False)]
        super().__init__(name, namespace=namespace, context=context, parameter_overrides=parameter_overrides,
                         cli_args=cli_args, start_parameter_services=services)
        try:
            values = params.declare_and_read(self, params.AGENT_PARAMETERS)
            where = params.parameters_of(self)
            self.settings = params.resolve_settings(values, design=design, where=where)
            self.agent = params.select_agent(self.settings, values["agent"], where=where)
        except BaseException:
            self.destroy_node()
            raise
        self._report_path = values["report"]
        try:
            self._observer_names = params.observer_names(values["observers"], self.settings.design, where=where)
        except BaseException:
            self.destroy_node()
            raise
        st = self.settings
        self._resume: ResumePoint | None = None
        if values["resume"] is not None:
            try:
                if st.mode != "realtime":
                    raise ConfigError("expected mode realtime (a lockstep agent cannot rejoin: its neighbours "
                                      "wait for every sample)", source=where, key="resume")
                self._resume = read_resume_point(values["resume"], agent=self.agent.name,
                                                 run_id=st.config.runtime.run_id)
            except BaseException:
                self.destroy_node()
                raise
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
        # run state: sample k published (lockstep: the scheduler's), state s at t_k
        self._lockstep: LockstepScheduler | None = None
        self._k = -1
        self._s = self.stepper.initial_state()
        if self._resume is not None:                # restarted: the state of the last sample published
            try:
                self._s = self.stepper.state_from(self._resume.x, self._resume.u, self._resume.phi)
            except SimulationError as exc:
                self.destroy_node()
                raise ConfigError(str(exc), source=values["resume"]) from None
        self._k0 = 0                                # the first sample this process publishes (resumed: later)
        self._xi = self.stepper.xi_hat(self._s)     # xi_hat at t_k, computed once per sample
        self._observer = d.observer                 # design.exchange: observer (None: full exchange)
        self._bank = EstimateBank(d.observer, (self.index, *self.agent.in_neighbours)) if d.observer else None
        self._v_prev = np.zeros(d.p)                # v_{k-1}, what sample k carries (observer exchange)
        self._started = False
        self.done = False
        self._warned_missing: set[int] = set()
        self._warned_late: set[int] = set()
        self.topology_dropped = 0        # malformed Topology messages
        self._throttle = LogThrottle(5.0)
        self._pending = None            # real time: (v, u, segment, ids, ages) for the next publication
        self._ticks = TickClock(h=st.h, time_scale=st.time_scale)   # real time: the schedule, overruns, lag
        self._run_id = st.config.runtime.run_id
        self._stall_timeout = st.config.runtime.stall_timeout
        self._stale_after = st.config.runtime.stale_after
        self._stale = StalePolicy(self._names, stale_after=self._stale_after,
                                  policy=st.config.runtime.stale_policy)
        self._progress_wall = time.monotonic()   # lockstep: when self.k last advanced
        self.failure: str | None = None          # the diagnosis that ended the run (stall), if any
        self._beta_logged = False
        self.rejoined: dict | None = None        # restarted: {"from_sample", "at_sample"}
        self._manager_seen = False               # a publisher on the topology topic was seen
        self._feeding = False                    # restarted: the resume file's segments are being added
        self.topology_lost: dict | None = None   # the topology manager went away: when, and which graph stays in force

        lockstep = self.mode == "lockstep"
        imp = st.config.impairments
        # network impairments: lockstep applies the layer here (a pure function of the sample indices, the
        # reference's calls) over the ideal link's history; real time uses the impaired link
        view = DelayedView(imp, self.index, self._in) if imp.active and lockstep else None
        if imp.active and not lockstep:
            if imp.model == "difference":
                self.destroy_node()
                raise ConfigError("impairments.model: difference is lockstep only; use model: neighbour in "
                                  "real time", key="impairments.model", agent=self.agent.name)
            if link_factory is NeighbourLink:
                link_factory = functools.partial(ImpairedLink, receiver=self.index, time_scale=st.time_scale)
        # lockstep flow control reads the out-neighbours' sparse progress reports (<o>/progress), not their
        # state: the link subscribes to the in-neighbours only, in both modes
        peers = set(self._in)
        self._topology = TopologyBook(d)
        self._types = qos.message_types()
        # on DDS and (to co-hosted subscribers: consensus_agent.local_bus) through the process-local bus
        self._pub = local_bus.local_publisher(self, self.create_publisher(
            AgentState, wire.state_topic(self.agent.name), qos.state_writer_qos(st.qos_depth)))
        self._exchange_pub = (local_bus.local_publisher(self, self.create_publisher(
            AgentExchange, wire.exchange_topic(self.agent.name), qos.state_writer_qos(st.qos_depth)))
            if d.observer else None)
        self._topo_sub = run_filter.create_subscription(
            self, Topology, wire.TOPOLOGY_TOPIC, self._on_topology, qos.topology_qos(),
            run_id=run_filter.filter_id(d.config.runtime),
            event_callbacks=SubscriptionEventCallbacks(liveliness=self._on_manager_liveliness))
        self.link = link_factory(self, design=d, peers=peers, buffered=self._in, depth=st.qos_depth,
                                 keep_history=lockstep, on_receive=self._on_neighbour, limit=self._sample_limit)
        # lockstep: own progress out (sparse, consensus_core.progress); the out-neighbours' progress in (raw
        # bytes), from their reports, or from their states for those that are in-neighbours too (read anyway)
        flow = tuple(o for o in self._out if o not in self._in)   # out-neighbours known by their reports
        observers = self._observer_names if lockstep else ()
        self._progress = progress.ProgressBook(self._names, flow if lockstep else (), run_id=self._run_id,
                                               h=self.h, last=self.num_samples, observers=observers)
        self._progress_pub = None
        self._progress_subs = []
        if lockstep:
            # observers that must see every sample (recorder, collecting monitor) are out-neighbours of every
            # agent for the window, as indices N, N + 1, ... (consensus_core.progress, "Observers in the window")
            self._lockstep = LockstepScheduler(
                index=self.index, names=self._names, in_neighbours=self._in, out_neighbours=self._out,
                observers=observers, window=self.window, num_samples=self.num_samples, h=self.h,
                topology=self._topology, samples=self.link, reports=self._progress, view=view)
            self._progress_pub = self.create_publisher(AgentProgress, wire.progress_topic(self.agent.name),
                                                       qos.progress_writer_qos())
            reporters = [(o, self._names[o]) for o in flow] + list(zip(self._lockstep.observers, observers))
            self._progress_subs = [
                run_filter.create_subscription(self, AgentProgress, wire.progress_topic(name),
                                               lambda raw, o=o: self._on_progress(o, raw), qos.progress_qos(),
                                               run_id=run_filter.filter_id(d.config.runtime), raw=True)
                for o, name in reporters]
        self._reports = ReportSink(self, agent=self.agent.name, path=self._report_path, report=self.report)
        self._kick = self.create_timer(0.0, self._on_kick, autostart=False)
        self._periods = PeriodHistogram(self._ticks.period)     # real time: wall periods between processed ticks
        self._tick = self.create_timer(self._ticks.period, self._on_tick, autostart=False)
        self._watchdog = None
        if lockstep and self._stall_timeout > 0:
            self._watchdog = self.create_timer(min(1.0, self._stall_timeout / 4), self._on_watchdog)
        if self._resume is not None:       # restarted: the segments the launcher had (the manager may be gone)
            self._feeding = True
            for seg in self._resume.topology:
                self._on_topology(wire.encode_topology(self._types, seg))
            self._feeding = False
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

    def _step(self, v: np.ndarray, t_k: float) -> np.ndarray:
        """One sample of the library's step; a SimulationError (non-finite state, beta_i crossing zero) is
        logged, kept as the run's failure (in the report) and re-raised (exit 1)."""
        try:
            s = self.stepper.advance(self._s, v, t=t_k)
        except SimulationError as exc:
            self.failure = str(exc)
            self.get_logger().error(self.failure)
            self._reports.publish()      # why the run ends, into the bag (before the node goes down)
            raise
        if self.stepper.beta_warning is not None and not self._beta_logged:
            self._beta_logged = True
            self.get_logger().warning(self.stepper.beta_warning)
        return s

    def _sample_limit(self, j: int) -> tuple[int, str] | None:
        """The highest sample agent j can have published by now (see :class:`~consensus_agent.links.NeighbourLink`)."""
        if self._lockstep is not None:
            return self._lockstep.limit(j)
        k_max = self._ticks.reachable(self._now_ns())
        return None if k_max is None else (k_max, f"the real-time schedule, with {CLOCK_SLACK:g} s of clock slack")

    def _check_row(self, seg: wire.TopologySegment) -> str | None:
        extra = [self._names[j] for j in np.flatnonzero(seg.adjacency[self.index] > 0) if j not in self._in]
        if extra:
            return f"agent {self.agent.name!r} would receive from {extra}, not in-neighbours in any graph of the config"
        return None

    def _on_manager_liveliness(self, info) -> None:
        """Notice (once) that the topology manager is gone (its liveliness lease, wire.TOPOLOGY_LIVELINESS_LEASE,
        expired or its publisher was destroyed): the last graph received stays in force."""
        if info.alive_count > 0:
            self._manager_seen = True
            return
        if self.done or self.topology_lost is not None or not self._manager_seen:
            return
        if self._manager_in_this_process():
            return
        seg = self._topology.newest()
        t_k = max(self.k, 0) * self.h
        self.topology_lost = {"t": t_k, "segment": None if seg is None else seg.index,
                              "mode": None if seg is None else seg.mode,
                              "valid_until": None if seg is None else seg.valid_until}
        graph = ("no segment was received" if seg is None else
                 f"segment {seg.index} (mode {seg.mode}, valid until t = {seg.valid_until:g} s)")
        then = ("real time: that graph is used from then on" if self.mode == "realtime" else
                "lockstep: a sample beyond it waits, and the stall watchdog ends the run")
        self.get_logger().warning(f"the topology manager is gone (no publisher on {wire.TOPOLOGY_TOPIC!r}) at "
                                  f"t = {t_k:.4f} s; the last graph received stays in force: {graph} ({then})")

    def _manager_in_this_process(self) -> bool:
        """True when the topology publisher still exists and belongs to this process's DDS participant (an
        in-process run). Fast DDS asserts AUTOMATIC liveliness to the readers of the writer's own participant
        only when the writer publishes, so there the lease lapses 2 s after the last segment although the
        manager lives; a node of this process cannot die alone, and a destroyed one has no publisher left."""
        managers = self.get_publishers_info_by_topic(self._topo_sub.topic_name)
        mine = self.get_publishers_info_by_topic(self._pub.topic_name)
        prefix = {bytes(i.endpoint_gid[:12]) for i in mine}     # the GUID prefix: this participant
        return bool(managers) and bool(prefix) and all(bytes(i.endpoint_gid[:12]) in prefix for i in managers)

    def _on_watchdog(self) -> None:
        """Lockstep: end the run, naming who waits for whom, after stall_timeout s without progress."""
        if not self._started or self.done:
            self._progress_wall = time.monotonic()
            return
        idle = time.monotonic() - self._progress_wall
        if idle < self._stall_timeout:
            return
        self.failure = (f"stalled: agent {self.agent.name!r} made no progress for {idle:.1f} s "
                        f"(runtime.stall_timeout = {self._stall_timeout:g} s) at sample {self.k}: "
                        f"{self._waiting_for()}")
        self.get_logger().error(self.failure)
        self._reports.write()
        self._reports.publish()
        raise StallError(self.failure)

    def _waiting_for(self) -> str:
        """What sample k+1 waits for (:meth:`~consensus_core.runtime.lockstep.LockstepScheduler.waiting_for`)."""
        return self._lockstep.waiting_for(held=self.link.held() if hasattr(self.link, "held") else {},
                                          refused=self.link.rejected(),
                                          manager_gone_at=None if self.topology_lost is None
                                          else self.topology_lost["t"])

    def report(self) -> dict:
        """The node's counters: rejected messages per sender and reason, foreign/malformed topology, real-time
        staleness and overruns, and the failure diagnosis (if any)."""
        return {"agent": self.agent.name, "run_id": self._run_id, "mode": self.mode, "sample": self.k,
                "done": self.done, "rejected": self.rejected(),
                "topology_rejected": self.topology_dropped, "topology_foreign": self._topology.foreign,
                "stale_after": self._stale_after, "stale_uses": dict(self.stale_uses),
                "max_age": dict(self.max_age), "overruns": self.overruns, "max_lag": self.max_lag,
                "failure": self.failure, "rejoined": self.rejoined, "topology_lost": self.topology_lost,
                "tick_period": self._periods.summary() if self.mode == "realtime" else None,
                "beta_warning": self.stepper.beta_warning,
                # the peers whose messages come through the process-local bus (co-hosted), not DDS
                "local_peers": [self._names[j] for j in sorted(getattr(self.link, "local_peers", ()))],
                # lockstep: in-neighbours' samples that came before this agent's window reached them (held)
                "held": self.link.held() if hasattr(self.link, "held") else {},
                # subscriptions the middleware filters by run id, and those it could not
                "run_filter": run_filter.status(self),
                **({"impaired": self.link.impaired()} if hasattr(self.link, "impaired") else {})}

    def rejected(self) -> dict[str, dict[str, int]]:
        """Rejected messages, sender -> reason -> count: the link's (state / exchange,
        :data:`consensus_core.wire.REJECT_REASONS`) and the progress reports' (``progress_<reason>``,
        :data:`consensus_core.wire.PROGRESS_REJECT_REASONS`)."""
        out = self.link.rejected()
        for who, by in self._progress.rejected(prefix="progress_").items():
            out.setdefault(who, {}).update(by)
        return {who: dict(sorted(by.items())) for who, by in sorted(out.items())}

    def destroy_node(self) -> None:
        if getattr(self, "_reports", None) is not None:
            self._reports.write()
            rej = self.rejected()
            if rej:
                self.get_logger().warning(f"rejected messages (sender: reason: count): {rej}")
        super().destroy_node()

    def _on_progress(self, o: int, raw: bytes) -> None:
        """Lockstep: a progress report of out-neighbour (or observer) o (raw bytes; checked by the progress book,
        an impossible claim clamped to what o can have reached, :meth:`~consensus_core.runtime.lockstep.LockstepScheduler.ceiling`)."""
        problem = self._progress.receive(o, raw, ceiling=self._lockstep.ceiling(o))
        if problem is not None:
            name = self._lockstep.name_of(o)
            if self._throttle(f"progress {name}"):
                what = "clamped" if problem[0] == "clamped" else "dropped"
                self.get_logger().warning(f"{what} a progress report on the topic of {name!r}: {problem[1]} "
                                          f"[{problem[0]}; logged at most every {self._throttle.period:g} s]")
            if problem[0] != "clamped":
                return
        self._advance()

    def _on_neighbour(self, j: int) -> None:
        if self.mode == "lockstep":
            self._advance()
        elif self._bank is not None:                 # real time: fold in every sample as it arrives
            s = self.link.newest_sample(j)
            self._bank.update(j, s.sample, *s.payload)

    def _estimates(self, k: int, received: dict) -> tuple[np.ndarray, dict]:
        """Observer exchange, lockstep: own and in-neighbours' check_xi at sample k from (theta, v)."""
        own = self._bank.update(self.index, k, self._observer.output(self._xi), self._v_prev)
        return own, {j: self._bank.update(j, k, *received[j]) for j in received}

    def _on_kick(self) -> None:
        self._kick.cancel()
        if self.mode == "lockstep":
            self._advance()
        else:
            self._process_due()

    # ------------------------------------------------------------------ the run's counters
    @property
    def k(self) -> int:
        """The newest sample published (-1: not started)."""
        return self._lockstep.k if self._lockstep is not None else self._k

    @property
    def overruns(self) -> int:
        """Real time: ticks processed more than one period late."""
        return self._ticks.overruns

    @property
    def max_lag(self) -> float:
        """Real time: the latest a tick was processed [s, wall] (a burst catch-up)."""
        return self._ticks.max_lag

    @property
    def stale_uses(self) -> dict[str, int]:
        """Real time: ticks that used (or, ``drop``, left out) a neighbour's data older than stale_after."""
        return self._stale.stale_uses

    @property
    def max_age(self) -> dict[str, float]:
        """Real time: the oldest data used from each neighbour [s, wall]."""
        return self._stale.max_age

    @property
    def _t0_ns(self) -> int | None:
        return self._ticks.t0_ns

    # ------------------------------------------------------------------ lockstep
    def _start_lockstep(self) -> None:
        self._started = True
        self._progress_wall = time.monotonic()
        report = self._lockstep.start()
        self.link.admit_held()                      # the window moved: held samples within it count
        self._publish(0, np.zeros(self._p), np.zeros(self._m), 0, (), ())
        self._publish_progress(report)

    def _publish_progress(self, k: int | None) -> None:
        """Lockstep: publish progress k (its state is out), when the scheduler says so (k not None)."""
        if k is None:
            return
        self._progress_pub.publish(cdr.encode_progress(wire.ProgressSample(
            agent_id=self.index, name=self.agent.name, sample=k, stamp_ns=wire.progress_stamp_ns(k, self.h),
            run_id=self._run_id)))

    def _advance(self) -> None:
        """Compute every sample the scheduler allows (at most MAX_SAMPLES_PER_CALLBACK per call)."""
        if not self._started or self.done:
            return
        sched = self._lockstep
        budget = MAX_SAMPLES_PER_CALLBACK
        while not sched.finished:
            if budget == 0:
                self._kick.reset()          # resume after the executor has served the others
                return
            step = sched.next()
            if isinstance(step, Wait):      # a segment, an out-neighbour / observer, an in-neighbour's sample
                self._publish_progress(step.report)
                return
            k, row, nb = step.k, step.row, step.neighbours
            own, used = (self._xi, nb.xi_hat) if self._bank is None else self._estimates(k, nb.xi_hat)
            if sched.view is None:
                v = cooperative_input(self._K, self._mu, row, own, used)
            else:
                sched.keep_own(k, self._xi)
                v = impaired_input(self._K, self._mu, row, own, used, view=sched.view, k=k, own_at=sched.own_at)
            self._v_prev = v
            self._s = self._step(v, k * self.h)
            self._xi = self.stepper.xi_hat(self._s)
            report = sched.completed(k + 1)
            self._progress_wall = time.monotonic()
            self._publish(k + 1, v, self.stepper.plant_input(self._s, v), step.segment.index, nb.active,
                          (0.0,) * len(nb.active))
            self._publish_progress(report)
            self.link.admit_held()                  # the window moved: held samples within it count
            budget -= 1
        self._finish()

    def _finish(self) -> None:
        if not self.done:
            self.done = True
            self._tick.cancel()
            self._reports.publish()      # the final counters, while the agent still lives (the recorder waits)
            self.get_logger().info(f"done: published sample {self.num_samples} (t = {self.num_samples * self.h:g} s)")

    # ------------------------------------------------------------------ real time
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_segment_realtime(self, seg: wire.TopologySegment) -> None:
        if not self._started:
            if self._ticks.start(seg):              # joined late: segment 0 is gone from the history
                self.get_logger().warning(f"first topology segment received is {seg.index}, not 0; "
                                          f"start time estimated from its stamp")
            self._started = True
            if self._resume is not None:
                self._rejoin(seg)
                return
            self._k = 0
            self._publish(0, np.zeros(self._p), np.zeros(self._m), 0, (), ())  # the initial state is known before the start
            delay = self._ticks.t0_ns - self._now_ns()
            if delay > 0:
                self._tick.timer_period_ns = delay   # first tick exactly at t0, then every period
            else:
                self.get_logger().warning(f"joined {-delay / 1e9:.3f} s after the common start time; "
                                          f"catching up")
            self._tick.reset()
            return
        t_k = max(self.k, 0) * self.h
        if seg.valid_from < t_k and not self._feeding:
            self.get_logger().warning(f"topology segment {seg.index} (from t = {seg.valid_from:.4f} s) arrived late: "
                                      f"this agent is already at t = {t_k:.4f} s")

    def _rejoin(self, seg: wire.TopologySegment) -> None:
        """Restarted (``resume``): publish the resumed state as the next due sample, then tick from there."""
        point = self._resume
        k = min(max(point.sample + 1, self._ticks.due_sample(self._now_ns())), self.num_samples)
        self._k = self._k0 = k
        self._ticks.skip_to(k)
        covering = self._topology.covering(k * self.h) or seg
        self._publish(k, np.zeros(self._p), np.asarray(point.u, dtype=float), covering.index, (), ())
        self.rejoined = {"from_sample": point.sample, "at_sample": k}
        self.get_logger().warning(
            f"restarted: resumed from the last published sample {point.sample} (t = {point.t:.4f} s) at sample {k} "
            f"(t = {k * self.h:.4f} s): samples {point.sample + 1}..{k - 1} were not simulated (the process was "
            f"down; the plant state is held over the outage)")
        if k >= self.num_samples:
            self._finish()
            return
        self._tick.timer_period_ns = max(1, self._ticks.due_at_ns(k) - self._now_ns())
        self._tick.reset()

    def _on_tick(self) -> None:
        period_ns = int(round(self._ticks.period * 1e9))
        if self._tick.timer_period_ns != period_ns:
            self._tick.timer_period_ns = period_ns   # after the aligned first tick
            self._tick.reset()
        self._process_due()

    def _process_due(self) -> None:
        """Process the ticks that are due (at most MAX_TICKS_PER_CALLBACK; the rest via the kick timer)."""
        budget = MAX_TICKS_PER_CALLBACK
        now = self._now_ns()
        while not self.done and self._ticks.due(now):
            if budget == 0:
                self._kick.reset()
                return
            tick = self._ticks.take(now)
            if tick.overrun and self._throttle("late"):
                self.get_logger().warning(f"tick {tick.k} processed {tick.lag_ns / 1e6:.1f} ms late "
                                          f"({self.overruns} ticks more than one period late so far)")
            self._periods.event(now * 1e-9)
            self._tick_once(tick.k, now)
            budget -= 1

    def _tick_once(self, k: int, now_ns: int) -> None:
        """Tick k: publish sample k (k >= 1), then compute v_k from the newest data and advance."""
        if k > self._k0:
            self._k = k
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
        own = self._xi
        if self._bank is None:
            nb = gather_neighbours(row, self._in, lambda j: newest[j].payload if newest[j] is not None else None)
        else:                       # the estimates at the newest sample of each (folded in on arrival)
            own = self._bank.update(self.index, k, self._observer.output(self._xi), self._v_prev)
            nb = gather_neighbours(row, self._in, self._bank.estimate)
        for j in nb.missing:
            if j not in self._warned_missing:
                self._warned_missing.add(j)
                self.get_logger().warning(f"in-neighbour {self._names[j]!r} not heard from yet at t = "
                                          f"{t_k:.4f} s; left out of v until it is (logged once)")
        choice = self._stale.apply(row, nb.xi_hat, [self._ticks.age(now_ns, newest[j].t) for j in nb.xi_hat])
        for j, age in choice.stale.items():
            name = self._names[j]
            if self._throttle(f"stale {name}"):
                what = "dropped from v, weights renormalised" if self._stale.policy == "drop" else "held"
                self.get_logger().warning(
                    f"stale data: xi_hat of {name!r} at t = {t_k:.4f} s is {age:.3f} s old (> runtime."
                    f"stale_after = {self._stale_after:g} s; {what}; {self.stale_uses[name]} stale ticks so far)")
        v = cooperative_input(self._K, self._mu, choice.row, own, choice.used)
        self._v_prev = v
        self._s = self._step(v, t_k)
        self._xi = self.stepper.xi_hat(self._s)
        self._pending = (v, self.stepper.plant_input(self._s, v), seg.index, choice.ids, choice.ages)

    # ------------------------------------------------------------------ output
    def _publish(self, k: int, v, u, segment: int, ids, ages) -> None:
        # the CDR bytes of the messages (consensus_core.cdr), published raw: no rclpy message objects
        s = self._s
        theta = ()
        if self._exchange_pub is not None:        # what out-neighbours use: theta and v (before the state)
            theta = self._observer.output(self._xi)
            self._exchange_pub.publish(cdr.encode_exchange(wire.ExchangeSample(
                agent_id=self.index, name=self.agent.name, sample=k, t=k * self.h, theta=theta, v=v,
                run_id=self._run_id)))
        self._pub.publish(cdr.encode_state(wire.StateSample(run_id=self._run_id,
            agent_id=self.index, name=self.agent.name, sample=k, t=k * self.h, xi_hat=self._xi,
            y=self.stepper.output(s), v=v, u=u, x=self.stepper.plant_state(s), phi=self.stepper.compensator_state(s),
            topology_segment=int(segment),
            neighbor_ids=ids, neighbor_age=ages, theta=theta)))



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
                                                         namespace=params.config_namespace(argv),
                                                         services=False), argv,
                         failures=(SimulationError,))


if __name__ == "__main__":
    sys.exit(main())
