"""RunMonitor: watch a running experiment from any node (progress, rate, completion, trajectory).

A plain class that borrows a :class:`rclpy.node.Node`: it subscribes to every agent's state topic
and to the topology topic, tracks the newest sample per agent and the sample rate, tells when every
agent has published its last sample, and (``collect=True``) gathers the messages into a
:class:`consensus_core.simulation.trajectory.Trajectory`. It holds no control math. The in-process runner and
the multi-process launch script both use it.

A collecting monitor of a lockstep run with ``report_progress`` takes part in the flow control as an
observer (:class:`consensus_core.progress.ObserverProgress`): it reports on ``<node>/progress`` how far
it holds every agent's samples, and agents started with its name in their ``observers`` parameter stay
within the lockstep window of it, so it cannot fall out of the ``qos_depth`` history whatever its speed.
Otherwise (real time, or an agent that does not count it) it must keep up by itself. It never hides a
gap: :meth:`trajectory` raises :class:`IncompleteRun` naming the samples it did not receive. So that
discovery does not eat into the history, :meth:`RunMonitor.announce_ready_when_matched` publishes the node's name on
``<ns>/ready`` once its own subscriptions (every agent's state and the topology) have matched a
publisher; a topology manager given the node's name in ``expect_ready`` starts only after that
(:mod:`consensus_agent.readiness`).

The state subscriptions are raw: each AgentState arrives as its CDR bytes, decoded by
:mod:`consensus_core.cdr` (bytes that are not one: reason ``malformed``), checked by
:func:`consensus_core.wire.check_state` and ordered (a sample already received: ``duplicate``) in one
:class:`consensus_core.receiver.Receiver`, as the agents' links do. Where the monitor shares the process
with the agents (the in-process runner), the bytes come through the process-local bus
(:mod:`consensus_agent.local_bus`; ``runtime.local_delivery``), not DDS.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable

import numpy as np
from rclpy.node import Node

from consensus_interfaces.msg import AgentProgress, AgentState, Topology
from consensus_core import cdr, progress, wire
from consensus_core.design import NetworkDesign
from consensus_core.errors import ConsensusError
from consensus_core.receiver import Receiver
from consensus_core.simulation.memory import check_trajectory_memory
from consensus_core.simulation.trajectory import Trajectory
from consensus_core.runtime.topology_book import TopologyBook

from . import local_bus, qos, run_filter
from .throttle import LogThrottle
from .readiness import ReadinessAnnouncer, announce_ready_when_matched

__all__ = ["RunMonitor", "IncompleteRun", "age_statistics"]


class IncompleteRun(ConsensusError, RuntimeError):
    """The monitor did not receive every sample of every agent."""


def age_statistics(ages: np.ndarray) -> dict:
    """Summary of neighbour data ages [s, wall]: count, mean, p50, p95, p99, max."""
    a = np.asarray(ages, dtype=float)
    if a.size == 0:
        return {"count": 0}
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {"count": int(a.size), "mean": float(a.mean()), "p50": float(p50), "p95": float(p95),
            "p99": float(p99), "max": float(a.max()), "min": float(a.min())}


class RunMonitor:
    """Progress (and optionally the full history) of a run, from the agents' state topics.

    Parameters
    ----------
    node
        The node to create the subscriptions on.
    design
        The experiment's design (agent names and sizes; num_samples from its config).
    qos_depth
        Default: the config's ``runtime.qos_depth``. The topics (``<agent>/state``, ``topology``) are
        relative to ``node``'s namespace: create the node in the experiment's namespace.
    collect
        Keep every sample for :meth:`trajectory` (False: progress only).
    on_done
        Called once when every agent has published its last sample.
    report_progress
        Lockstep, ``collect``: publish this observer's progress on ``<node name>/progress`` (the agents
        that name the node in their ``observers`` parameter then wait for it).
    """

    def __init__(self, node: Node, design: NetworkDesign, *, qos_depth: int | None = None, collect: bool = True,
                 on_done: Callable[[], None] | None = None, report_progress: bool = False) -> None:
        cfg = design.config
        self.node = node
        self.design = design
        self.num_samples = cfg.simulation.num_samples
        self.h = cfg.simulation.h
        depth = cfg.runtime.qos_depth if qos_depth is None else qos_depth
        self.collect = collect
        self._on_done = on_done
        self.names = tuple(a.name for a in design.agents)
        self.newest = [-1] * design.N
        self._latest_y: list[np.ndarray | None] = [None] * design.N   # y of each agent's newest sample
        self.received = [0] * design.N
        self._receiver = Receiver(cdr.STATE, self.names, self._check)
        self._throttle = LogThrottle(5.0)
        self.topology = TopologyBook(design)
        self.readiness: ReadinessAnnouncer | None = None
        self.first_wall: float | None = None      # time.monotonic() of the first sample 0
        self.done_wall: float | None = None       # ... and of the last sample
        self._done = False
        self._sizes = [(a.lin.m, a.n_x, a.q) for a in design.agents]
        K1, N, r, p = self.num_samples + 1, design.N, design.xi_len, design.p
        if collect:
            check_trajectory_memory(design, what="the run monitor's trajectory buffers")
            self._t = np.full(K1, np.nan)
            self._have = np.zeros((K1, N), dtype=bool)
            self._y = np.full((K1, N, p), np.nan)
            self._xi = np.full((K1, N, r), np.nan)
            self._v = np.full((K1, N, p), np.nan)
            self._u = [np.full((K1, m), np.nan) for m, _, _ in self._sizes]
            self._x = [np.full((K1, n), np.nan) for _, n, _ in self._sizes]
            self._phi = [np.full((K1, q), np.nan) for _, _, q in self._sizes]
            self._seg = np.full((K1, N), -1, dtype=np.int64)
            self._ages: list[np.ndarray] = []
            self._used_neighbours = np.zeros((K1, N), dtype=np.int64)
        profile = qos.state_qos(depth)
        # a co-hosted agent (in-process run) through the process-local bus, the others over DDS
        self._subs = [
            local_bus.subscribe_raw(node, AgentState, wire.state_topic(name), lambda m, i=i: self._on_state(i, m),
                                    profile, publisher_node=name, local=cfg.runtime.local_delivery,
                                    run_id=run_filter.filter_id(cfg.runtime))
            for i, name in enumerate(self.names)
        ]
        self._topo_sub = run_filter.create_subscription(node, Topology, wire.TOPOLOGY_TOPIC, self._on_topology,
                                                        qos.topology_qos(), run_id=run_filter.filter_id(cfg.runtime))
        #: lockstep observer progress (None: this monitor is not counted in the agents' window)
        self.observer: progress.ObserverProgress | None = None
        self._progress_pub = None
        if report_progress and collect and cfg.runtime.mode == "lockstep":
            self.observer = progress.ObserverProgress(
                design.N, stride=progress.progress_stride(cfg.runtime.lockstep_window), last=self.num_samples)
            self._progress_pub = node.create_publisher(AgentProgress, wire.progress_topic(node.get_name()),
                                                       qos.progress_writer_qos())

    # ------------------------------------------------------------------ readiness
    @property
    def subscriptions(self) -> list:
        """The monitor's subscriptions: every agent's state topic, then the topology topic."""
        return [*self._subs, self._topo_sub]

    def announce_ready_when_matched(self, **kwargs) -> ReadinessAnnouncer:
        """Publish the node's name on ``<ns>/ready`` once every subscription of this monitor (each
        agent's state, the topology) has a matched publisher, checked on this side
        (``get_publisher_count``). Needs the node to be spun; idempotent. ``kwargs`` go to
        :class:`~consensus_agent.readiness.ReadinessAnnouncer` (``poll``, ``on_ready``, ...)."""
        if self.readiness is None:
            self.readiness = announce_ready_when_matched(self.node, self.subscriptions,
                                                         label="monitor: ", **kwargs)
        return self.readiness

    @property
    def ready(self) -> bool:
        """Readiness announced (see :meth:`announce_ready_when_matched`)."""
        return self.readiness is not None and self.readiness.ready

    # ------------------------------------------------------------------ progress
    def all_done(self, last: int | None = None, *, excluding=()) -> bool:
        """Every agent (but those named in ``excluding``: given up) has published sample ``last`` (default:
        the config's last sample, num_samples)."""
        last = self.num_samples if last is None else last
        return min((k for n, k in zip(self.names, self.newest) if n not in excluding), default=last) >= last

    def last_sample_of(self, name: str) -> dict | None:
        """The newest sample received from agent ``name`` (collect mode): {"sample", "t", "x", "u", "phi"},
        with the topology segments received ("topology"), or None (nothing yet). What a restarted agent
        resumes from."""
        i = self.names.index(name)
        k = self.newest[i]
        if not self.collect or k < 0:
            return None
        return {"sample": k, "t": float(self._t[k]), "x": self._x[i][k].tolist(), "u": self._u[i][k].tolist(),
                "phi": self._phi[i][k].tolist(), "topology": tuple(self.topology.segments())}

    def progress(self) -> dict[str, int]:
        """Agent name -> newest sample received (-1: nothing yet)."""
        return dict(zip(self.names, self.newest))

    def output_spread(self) -> list[float] | None:
        """Per output channel l, ``max_i y_i^l - min_i y_i^l`` over every agent's newest sample (the
        live disagreement the launcher shows; in lockstep the agents' newest samples are within the
        lockstep window of each other). None until every agent has published."""
        if any(y is None for y in self._latest_y):
            return None
        y = np.array(self._latest_y)
        return (y.max(axis=0) - y.min(axis=0)).tolist()

    def samples_per_second(self) -> float:
        """Lockstep steps per wall second: the slowest agent's samples since the first sample 0."""
        if self.first_wall is None:
            return 0.0
        end = self.done_wall if self.done_wall is not None else time.monotonic()
        return max(min(self.newest), 0) / max(end - self.first_wall, 1e-9)

    def agent_samples_per_second(self) -> float:
        """All agents' samples per wall second."""
        if self.first_wall is None:
            return 0.0
        end = self.done_wall if self.done_wall is not None else time.monotonic()
        return sum(max(n, 0) for n in self.newest) / max(end - self.first_wall, 1e-9)

    # ------------------------------------------------------------------ reception
    def _on_topology(self, msg: Topology) -> None:
        _, problem = self.topology.add(msg)
        if problem is not None:
            self.dropped[("topology", "malformed")] += 1
            if self._throttle("topology"):
                self.node.get_logger().warning(f"monitor: dropped topology segment {msg.segment}: {problem}")

    @property
    def dropped(self) -> Counter:
        """Rejected messages per (sender, reason); the sender ``topology`` for topology segments."""
        return self._receiver.dropped

    def _check(self, msg: wire.StateSample, i: int) -> tuple[str, str] | None:
        problem = wire.check_state(msg, i, self.names[i], self.design.xi_len, full=self.collect, sizes=self._sizes[i],
                                   outputs=self.design.p, run_id=self.design.config.runtime.run_id, h=self.h)
        if problem is None and not 0 <= msg.sample <= self.num_samples:
            problem = ("range", f"sample {msg.sample} outside 0..{self.num_samples}")
        return problem

    def _order(self, i: int, msg: wire.StateSample) -> tuple[str, str] | None:
        # the first copy stays (a second with other values would be a forgery: the bag check names it)
        if self.collect and self._have[int(msg.sample), i]:
            return "duplicate", f"sample {msg.sample} received twice (the first copy is kept)"
        return None

    def _on_state(self, i: int, raw: bytes) -> None:
        name = self.names[i]
        msg, problem = self._receiver.take(i, raw, lambda m: self._order(i, m))
        if problem is not None:
            if problem[0] != "duplicate" and self._throttle(name):
                self.node.get_logger().warning(f"monitor: dropped a message from {name!r}: {problem[1]}")
            return
        k = int(msg.sample)
        if self.first_wall is None:
            self.first_wall = time.monotonic()
        self.received[i] += 1
        if k > self.newest[i]:
            self.newest[i] = k
            self._latest_y[i] = np.array(msg.y, dtype=float)
        if self.collect:
            self._t[k] = msg.t
            self._have[k, i] = True
            self._y[k, i] = msg.y
            self._xi[k, i] = msg.xi_hat
            self._v[k, i] = msg.v
            self._u[i][k] = msg.u
            self._x[i][k] = msg.x
            self._phi[i][k] = msg.phi
            self._seg[k, i] = msg.topology_segment
            self._used_neighbours[k, i] = len(msg.neighbor_ids)
            if len(msg.neighbor_age):
                self._ages.append(np.array(msg.neighbor_age))
            if self.observer is not None:
                report = self.observer.receive(i, k)
                if report is not None:
                    self._progress_pub.publish(cdr.encode_progress(wire.ProgressSample(
                        agent_id=progress.observer_agent_id(self.design.N), name=self.node.get_name(),
                        sample=report, stamp_ns=wire.progress_stamp_ns(report, self.h),
                        run_id=self.design.config.runtime.run_id)))
        if not self._done and self.all_done():
            self._done = True
            self.done_wall = time.monotonic()
            if self._on_done is not None:
                self._on_done()

    # ------------------------------------------------------------------ results
    def neighbour_ages(self) -> np.ndarray:
        """Every neighbor_age value received (real-time mode; lockstep publishes zeros)."""
        if not self.collect or not self._ages:
            return np.zeros(0)
        return np.concatenate(self._ages)

    def missing(self) -> dict[str, list[int]]:
        """Agent name -> sample indices not received (collect mode)."""
        if not self.collect:
            return {}
        return {n: np.flatnonzero(~self._have[:, i]).tolist() for i, n in enumerate(self.names)
                if not self._have[:, i].all()}

    def trajectory(self, *, meta: dict | None = None, allow_missing=()) -> Trajectory:
        """The run as a Trajectory (row k = sample k of every agent).

        ``mode[k]`` is sigma(t_k) from the topology segments received; ``meta`` gets the monitor's
        counters (dropped messages, ages summary, segments used) on top of ``meta``. The agents named
        in ``allow_missing`` (given up or restarted by the launcher's failure policy) may lack samples:
        their rows are NaN there, and ``meta["missing_samples"]`` gives their count per agent.

        Raises
        ------
        IncompleteRun
            Some sample of some other agent was not received (named in the message).
        """
        if not self.collect:
            raise IncompleteRun("monitor was created with collect=False")
        gaps = self.missing()
        missing = {n: ks for n, ks in gaps.items() if n not in allow_missing}
        if missing:
            summary = {n: (f"{len(ks)} samples, first {ks[:5]}") for n, ks in missing.items()}
            raise IncompleteRun(f"monitor did not receive every sample: {summary}")
        mode = np.full(self.num_samples + 1, -1, dtype=np.int64)
        for k in range(self.num_samples + 1):
            seg = self.topology.covering(k * self.h)
            if seg is not None:
                mode[k] = seg.mode
        info = {
            "dropped": dict(self.dropped),
            "neighbor_age": age_statistics(self.neighbour_ages()),
            "topology_segment": self._seg.copy(),
            "neighbours_used": self._used_neighbours.copy(),
            "segments_received": len(self.topology),
            **({"missing_samples": {n: len(ks) for n, ks in gaps.items()}} if gaps else {}),
        }
        return Trajectory(t=self._t.copy(), agent_names=self.names, y=self._y.copy(), xi_hat=self._xi.copy(),
                          v=self._v.copy(), u=[a.copy() for a in self._u], x=[a.copy() for a in self._x],
                          phi=[a.copy() for a in self._phi], mode=mode, meta={**(meta or {}), **info})
