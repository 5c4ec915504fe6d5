"""Run a whole experiment in one process: N agent nodes, the topology manager and a monitor node,
in one Context, on one executor. For tests and for large N (no per-process cost).

The nodes are the very classes the per-process launch runs (:class:`~consensus_agent.agent_node.AgentNode`,
and the topology manager's ``TopologyManagerNode``, found by kind through :mod:`consensus_agent.registry`:
this package never imports ``topology_manager``, which depends on it), constructed with an explicit
Context and a shared precomputed design. rclpy has no intra-process shortcut, so the agents' state
reaches the co-hosted agents and the monitor through the process-local bus
(:mod:`consensus_agent.local_bus`: the same CDR bytes, queued and delivered from the executor) and is
still published on DDS for subscribers in other processes (the sparse progress reports, which the
topology manager reads, go over DDS); ``runtime.local_delivery: false`` sends
everything through the middleware. Either way every node runs the code of the distributed run. The monitor announces its
readiness on ``<ns>/ready`` like any observer (:meth:`RunMonitor.announce_ready_when_matched`) and
the topology manager waits for it (``expect_ready=['run_monitor']``) before segment 0.

Stopping: the runner spins in the caller's thread. While it waits (:meth:`InProcessRun.spin_until`,
hence :meth:`~InProcessRun.run` and :func:`run_inprocess`) in the main thread, SIGINT/SIGTERM only set
a :class:`~consensus_agent.stopping.StopLatch`; the wait ends between two ``spin_once`` calls (never
inside rclpy), and the signal is then delivered at that safe point: to the SIGTERM handler the caller
had installed, if it is a Python function, else as :class:`RunInterrupted` (a KeyboardInterrupt saying
how far the run got). The ``with`` block / :func:`run_inprocess` then closes the nodes in order. In
another thread the latch is inert and signals keep their usual meaning in the main thread.

Example::

    traj = run_inprocess("configs/paper_fixed.yaml", overrides={"simulation": {"T": 3.0}})
"""

from __future__ import annotations

import copy
import dataclasses
import os
import signal
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from consensus_core import wire
from consensus_core.config import ExperimentConfig, load_experiment, merge_overrides, parse_experiment
from consensus_core.design.network_design import NetworkDesign, design_network
from consensus_core.errors import ConsensusError
from consensus_core.simulation.trajectory import Trajectory

from . import local_bus
from .agent_node import AgentNode
from .links import NeighbourLink
from .monitor import RunMonitor
from .registry import node_class
from .spinning import EXECUTORS, make_executor, spin_until_stopped
from .stopping import StopLatch

__all__ = ["run_inprocess", "InProcessRun", "RunTimeout", "RunInterrupted", "EXECUTORS"]

MONITOR_NODE = "run_monitor"


class RunTimeout(ConsensusError, TimeoutError):
    """The run did not complete within its deadline; the message lists each agent's progress."""


class RunInterrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM ended a wait of the runner (raised between two ``spin_once`` calls, after the
    latch handlers were restored); ``signum`` is the signal, ``exit_code`` 130 or 143."""

    def __init__(self, message: str, *, signum: int | None, exit_code: int) -> None:
        super().__init__(message)
        self.signum = signum
        self.exit_code = exit_code


def _load(config: str | Path | ExperimentConfig | NetworkDesign, overrides: dict | None,
          mode: str | None) -> NetworkDesign:
    over = merge_overrides(overrides or {}, {"runtime": {"mode": mode}}) if mode is not None else (overrides or {})
    if isinstance(config, NetworkDesign):
        if not over:
            return config
        config = config.config
    if isinstance(config, ExperimentConfig):
        cfg = parse_experiment(merge_overrides(config.raw, over), source=config.source) if over else config
    else:
        cfg = load_experiment(Path(config), overrides=over or None)
    return design_network(cfg)


def with_run_id(design: NetworkDesign, run_id: int | None = None) -> NetworkDesign:
    """``design`` with ``runtime.run_id`` set: ``run_id``, else a fresh one (:func:`consensus_core.wire.new_run_id`)
    when the config has none (0). Nothing is recomputed: only the config record changes."""
    cfg = design.config
    if run_id is None:
        if cfg.runtime.run_id != 0:
            return design
        run_id = wire.new_run_id()
    raw = copy.deepcopy(cfg.raw)
    raw.setdefault("runtime", {})["run_id"] = int(run_id)
    config = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, run_id=int(run_id)), raw=raw)
    return dataclasses.replace(design, config=config)


class InProcessRun:
    """The nodes of an in-process run; use as a context manager, or call :meth:`close`.

    ``run()`` spins until every agent published its last sample and returns the monitor's Trajectory.
    Tests that need to look inside (node counters, links) build this directly. ``expect_recorder``:
    the manager also waits for a node named ``recorder`` (e.g. a RecorderNode in the same domain).
    """

    def __init__(self, design: NetworkDesign, *, context: Context | None = None, domain_id: int | None = None,
                 executor: str = "single", expect_recorder: bool = False, discovery_timeout: float = 30.0,
                 start_delay: float = 0.5, namespace: str | None = None, link_factory=NeighbourLink) -> None:
        design = with_run_id(design)
        self.design = design
        #: every node of the run lives here (its topics are relative to it): default runtime.namespace
        self.namespace = design.config.runtime.namespace if namespace is None else namespace
        self._own_context = context is None
        if context is None:
            context = Context()
            rclpy.init(context=context, domain_id=domain_id)
        self.context = context
        self.executor_kind = executor
        self.nodes: list[Node] = []
        self.agents: list[AgentNode] = []
        self._done = False
        self.bus: local_bus.LocalBus | None = None
        try:
            self.executor = make_executor(executor, context)
            # one process: the agents' state reaches the co-hosted agents and the monitor through the
            # process-local bus (runtime.local_delivery), and DDS carries it only to other processes
            agent_names = [a.name for a in design.agents]
            self.bus = local_bus.open_bus(context, agent_names)
            # topology_manager depends on this package, not the other way: its class comes from the registry
            TopologyManagerNode = node_class("topology_manager")
            self.monitor_node = Node(MONITOR_NODE, namespace=self.namespace, context=context)
            self.nodes.append(self.monitor_node)
            self.monitor = RunMonitor(self.monitor_node, design, on_done=self._set_done, report_progress=True)
            self.monitor.announce_ready_when_matched()
            # the monitor (and the recorder) must see every sample: in lockstep the agents wait for them
            observers = [MONITOR_NODE] + (["recorder"] if expect_recorder else [])
            self.manager = TopologyManagerNode(
                namespace=self.namespace, context=context, design=design,
                parameter_overrides=[Parameter("expect_ready", value=observers),
                                     Parameter("layout", value=[" ".join([MONITOR_NODE, "topology_manager",
                                                                          *agent_names])]),
                                     Parameter("discovery_timeout", value=float(discovery_timeout)),
                                     Parameter("start_delay", value=float(start_delay))])
            self.nodes.append(self.manager)
            for a in design.agents:
                node = AgentNode(namespace=self.namespace, context=context, design=design,
                                 parameter_overrides=[Parameter("agent", value=a.name),
                                                      Parameter("observers", value=observers)],
                                 link_factory=link_factory)
                self.agents.append(node)
                self.nodes.append(node)
            for n in self.nodes:
                self.executor.add_node(n)
        except BaseException:
            self.close()
            raise

    def _set_done(self) -> None:
        self._done = True

    def spin_until(self, predicate, timeout: float) -> bool:
        """Spin until ``predicate()`` or ``timeout`` s (wall); True if the predicate holds.

        Raises
        ------
        RunInterrupted
            SIGINT/SIGTERM came while waiting (main thread), unless the caller's own Python SIGTERM
            handler, called here, raised something else (see the module docstring).
        """
        deadline = time.monotonic() + timeout
        with StopLatch() as stop:
            spin_until_stopped(self.executor, stop, context=self.context,
                               until=lambda: predicate() or time.monotonic() >= deadline)
        if stop.requested:
            self._interrupted(stop)
        return bool(predicate())

    def _interrupted(self, stop: StopLatch) -> None:
        sig = stop.signum
        handler = signal.getsignal(sig) if sig is not None else None   # the caller's, restored by the latch
        if sig == signal.SIGTERM and callable(handler):
            handler(sig, None)        # e.g. a launcher's own SIGTERM handler, now at a safe point
        name = signal.Signals(sig).name if sig is not None else "a stop request"
        prog = {a.agent.name: a.k for a in self.agents}
        raise RunInterrupted(f"run {self.design.config.name!r} interrupted by {name}; newest sample published "
                             f"per agent {prog}", signum=sig, exit_code=stop.exit_code)

    def run(self, *, timeout: float) -> Trajectory:
        """Spin until every agent published its last sample; return the Trajectory.

        Raises
        ------
        RunTimeout
            Not complete within ``timeout`` s (the message lists each agent's newest sample).
        IncompleteRun
            Complete, but the monitor missed samples.
        """
        t0 = time.monotonic()
        if not self.spin_until(lambda: self._done, timeout):
            prog = {a.agent.name: a.k for a in self.agents}
            seen = self.monitor.progress()
            raise RunTimeout(
                f"run {self.design.config.name!r} ({self.design.config.runtime.mode}) not complete after "
                f"{timeout:g} s: last sample {self.monitor.num_samples}; newest sample published per agent {prog}; "
                f"received by the monitor {seen}; topology segments released "
                f"{self.manager.released}/{len(self.manager.segments)}; manager started: {self.manager.started}"
                f"; observers ready: {sorted(self.manager.ready_observers)} of {self.manager.observers}")
        wall = time.monotonic() - t0
        meta = {
            "engine": "ros2-inprocess",
            "mode": self.design.config.runtime.mode,
            "executor": self.executor_kind,
            "config": self.design.config.name,
            "seed": self.design.config.simulation.seed,
            "wall_time_s": wall,
            "steps_per_s": self.monitor.samples_per_second(),
            "agent_samples_per_s": self.monitor.agent_samples_per_second(),
            "late_ticks": {a.agent.name: a.overruns for a in self.agents},
            "link_dropped": {a.agent.name: dict(a.link.dropped) for a in self.agents},
            "run_id": self.design.config.runtime.run_id,
            "reports": self.reports(),
        }
        return self.monitor.trajectory(meta=meta)

    def reports(self) -> dict[str, dict]:
        """Each agent's counters (:meth:`consensus_agent.agent_node.AgentNode.report`), by agent name."""
        return {a.agent.name: a.report() for a in self.agents}

    def close(self) -> None:
        ex = getattr(self, "executor", None)
        if ex is not None:
            for n in self.nodes:
                try:
                    ex.remove_node(n)
                except Exception:   # noqa: BLE001 - teardown must not mask the original error
                    pass
            ex.shutdown()
        for n in self.nodes:
            n.destroy_node()
        self.nodes = []
        if getattr(self, "bus", None) is not None:
            local_bus.close_bus(self.context, self.bus)
            self.bus = None
        if self._own_context:
            rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> "InProcessRun":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def run_inprocess(config: str | Path | ExperimentConfig | NetworkDesign, *, mode: str | None = "lockstep",
                  overrides: dict | None = None, context: Context | None = None, domain_id: int | None = None,
                  timeout: float | None = None, executor: str = "single", discovery_timeout: float = 30.0,
                  start_delay: float = 0.5, namespace: str | None = None, link_factory=NeighbourLink) -> Trajectory:
    """Run an experiment with every node in one process; return what the monitor recorded.

    Parameters
    ----------
    config
        A YAML path, an ExperimentConfig, or a NetworkDesign.
    mode
        ``"lockstep"`` or ``"realtime"`` (None: the config's runtime.mode).
    overrides
        Nested mapping merged over the config (e.g. ``{"simulation": {"T": 3.0}}``).
    context
        An initialised rclpy Context to use (not shut down here); None: a private one is created
        (with ``domain_id``, default ``ROS_DOMAIN_ID``) and shut down at the end.
    timeout
        Wall-clock deadline [s]; default: 60 s + (real time) T / time_scale.
    executor
        ``"single"`` (SingleThreadedExecutor) or ``"events"`` (rclpy.experimental.EventsExecutor).
    namespace
        The namespace of every node (so of every topic) of the run; default ``runtime.namespace``.
        Two runs in different namespaces share a ROS domain without seeing each other.
    link_factory
        The agents' neighbour transport (default :class:`~consensus_agent.links.NeighbourLink`; an
        impaired or filtering link has the same constructor).

    Raises
    ------
    RunTimeout, IncompleteRun, DiscoveryTimeout, SimulationError, ConfigError (and other design errors).
    """
    design = _load(config, overrides, mode)
    cfg = design.config
    if timeout is None:
        timeout = 60.0 + (cfg.simulation.T / cfg.runtime.time_scale + start_delay
                          if cfg.runtime.mode == "realtime" else 0.0)
    if domain_id is None and context is None and "ROS_DOMAIN_ID" in os.environ:
        domain_id = int(os.environ["ROS_DOMAIN_ID"])
    with InProcessRun(design, context=context, domain_id=domain_id, executor=executor,
                      discovery_timeout=discovery_timeout, start_delay=start_delay, namespace=namespace,
                      link_factory=link_factory) as run:
        return run.run(timeout=timeout)
