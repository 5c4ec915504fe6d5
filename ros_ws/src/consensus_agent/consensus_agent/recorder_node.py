"""recorder node: record an experiment's topics into a rosbag2 bag (MCAP or sqlite3), interruption-safe.

Usage (the CLI contract ``scripts/launch.py --record`` and ``scripts/record.py`` rely on)::

    python -m consensus_agent.recorder_node --ros-args -p output:=/abs/bag [-p storage:=mcap|sqlite3]
        [-p config:=/abs/experiment.yaml] [-p "topics:=['/consensus/agent1/state', ...]"]
        [-r __ns:=/consensus] [-p flush_every:=1000] [-p flush_interval:=1.0]
        [-p discovery_timeout:=30.0] [-p drain_timeout:=2.0]

What is recorded
    With ``config``: every agent's ``<ns>/<name>/state`` (AgentState), ``<ns>/topology`` (Topology) and
    ``<ns>/experiment`` (Experiment), with the QoS of :mod:`consensus_agent.qos` (reliable, transient
    local: a recorder that matches a publisher late still receives its history). At start the recorder
    also writes its own Experiment message (the config as loaded, and
    ``design_network(config).to_yaml()``) into ``<ns>/experiment`` and the ``experiment.yaml`` sidecar,
    so the bag is self-contained even if the topology manager's Experiment message never arrives
    (when it does, ``<ns>/experiment`` holds both; they carry the same texts).
    With ``topics`` (runs started some other way; may be combined with ``config``): those topics;
    each one's type comes from the ROS graph (``get_topic_names_and_types``) once it has a publisher,
    and its QoS is adapted to the publishers as ``ros2 bag record`` does (reliable / transient local
    only if all of them are; keep all, since discovery does not tell the publishers' depth).
    Every requested topic must appear within ``discovery_timeout`` seconds, else the recorder stops
    (the bag holds what was recorded until then) and exits 1.

This run only (with ``config``)
    The bag holds the messages of the config's run (``runtime.run_id``) only, although another run of the
    same experiment on the same domain and namespace publishes on the same topics. Subscriptions of a
    type with ``run_id`` (AgentState, AgentExchange, AgentProgress, Topology) carry the middleware's
    content filter (:mod:`consensus_agent.run_filter`); every message is checked again before it is
    written, and left out, counted per topic and reason in the summary (``left_out``) and the log, when
    it carries another run's id (``foreign_run``: ``run_id``, the Experiment's ``runtime.run_id``, each
    diagnostics status's ``run_id`` value), carries none (``no_run_id``: an Experiment or a diagnostics
    status without it), or cannot be decoded to find it (``malformed``). Without ``config`` no run is
    known and everything is recorded.

How
    Raw subscriptions (``raw=True``): the CDR bytes the middleware delivered go straight into
    :class:`consensus_core.bag.BagRecorder` (these equal rosbags' serialization exactly; rclpy's
    ``serialize_message`` would not); the bag timestamp is the receive time (wall clock, ns since the
    epoch, from the middleware's ``received_timestamp``). Each AgentState is also decoded
    (:mod:`consensus_core.cdr`) to know which samples of this run (its ``run_id``) the bag holds: the
    completion line, the missing samples, and (lockstep) the recorder's own progress report.

Durability (facts in :mod:`consensus_core.bag.writer`)
    The bag is flushed every ``flush_every`` messages and every ``flush_interval`` s (0 disables a
    trigger), and the node logs ``recorder: N messages flushed to disk`` after each flush: a
    SIGKILL then loses at most what came after the last such line; ``recover_bag`` salvages the rest.
    SIGINT and SIGTERM stop the spin through the node kit's latch
    (:func:`consensus_agent.spinning.run_node_main`; rclpy's handlers are off, so no signal tears a
    write); the messages already queued are drained (at most ``drain_timeout`` s; a second signal
    skips this) and the bag is closed inside its ``with`` block (:func:`recording`: index,
    ``metadata.yaml``), so nothing received is lost. Then the per-topic counts are logged.

Readiness (late matches)
    DDS discovery is not symmetric: a publisher may see the recorder's subscription (which is what the
    topology manager's graph check sees) seconds before the recorder has matched that publisher.
    So the recorder checks its own side: once every subscription it records has a matched publisher
    (``Subscription.get_publisher_count()``; with ``topics``, also once every requested topic has
    been found and subscribed), it publishes its node name on ``<ns>/ready``
    (:mod:`consensus_agent.readiness`) and logs ``recorder: ready: ...``; before that it publishes
    ``"recorder waiting for <topics>"`` status lines there. A topology manager started with
    ``expect_recorder:=true`` (or ``recorder`` in ``expect_ready``) releases segment 0 only after
    that, so no sample is published before the recorder has matched every agent, the topology and
    the experiment publisher (all of them exist before the manager's gate opens, so waiting for them
    cannot deadlock), and the bag no longer depends on the transient-local history depth. Without
    such a manager (e.g. ``scripts/record.py`` on a run started elsewhere), the history still covers
    a match up to ``runtime.qos_depth`` samples late; the progress lines name topics without a
    matched publisher (``no publisher matched yet on [...]``).

Log lines other tools rely on
    ``recorder: complete ...`` (with ``config``, once samples 0..K of every agent are recorded, and the
    final diagnostics, ``done``, of every agent that publishes diagnostics;
    ``scripts/launch.py`` waits for it), ``recorder: N messages flushed to disk``,
    ``recorder: ready: ...`` (readiness announced).

Exit codes: 0 clean stop; 1 run-time failure (topics not discovered in time, a write failed);
2 bad input (output exists, unknown storage, bad parameter or config), reported on one line without
a traceback.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

import yaml

from consensus_core import cdr, progress, wire
from consensus_core.bag import STORAGES, BagRecorder, message_types
from consensus_core.config import ExperimentConfig, load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import BagError, ConfigError, ConsensusError

from . import params, qos, run_filter
from .readiness import ReadinessAnnouncer
from .spinning import run_node_main
from .stopping import StopLatch

__all__ = [
    "NODE_NAME",
    "COMPLETE_MARKER",
    "FLUSH_MARKER",
    "RecorderError",
    "RecorderSettings",
    "TopicPlan",
    "RecorderNode",
    "open_bag",
    "to_bag_qos",
    "recording",
    "main",
]

NODE_NAME = "recorder"
#: printed once samples 0..K of every agent are in the bag (scripts/launch.py waits for it)
COMPLETE_MARKER = "recorder: complete"
#: ``recorder: <N> messages flushed to disk``: everything up to N survives a SIGKILL (recover_bag)
FLUSH_MARKER = "messages flushed to disk"
#: the optional simulation-time clock in the bag (parameter ``clock``)
CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
#: every one-line error of the recorder's main starts with this (``recorder: error: ...``)
ERROR_PREFIX = "recorder: error"
DISCOVERY_POLL = 0.1   # s between graph look-ups for topics of unknown type
DEFAULT_NAMESPACE = "/consensus"


class RecorderError(ConsensusError, RuntimeError):
    """The recording could not go on (a requested topic never appeared, a write failed)."""


# ================================================================================================
# settings
# ================================================================================================
@dataclass(frozen=True)
class TopicPlan:
    """One topic to record: its type (``pkg/msg/Name``), the QoS to subscribe with, whose state it is."""

    topic: str
    msgtype: str
    qos: QoSProfile
    agent: str | None = None          # agent name for ``<ns>/<agent>/state`` of a config
    optional: bool = False            # recorded when published, but readiness does not wait for a publisher
    reader: QoSProfile | None = None  # the subscription's, when deeper than ``qos`` (the writers' offer)


@dataclass(frozen=True)
class RecorderSettings:
    """The validated parameters of a recorder."""

    output: Path
    storage: str
    namespace: str
    flush_every: int | None           # None: no count trigger
    flush_interval: float | None      # None: no time trigger
    discovery_timeout: float
    drain_timeout: float
    config: ExperimentConfig | None
    config_path: Path | None
    design_yaml: str | None
    planned: tuple[TopicPlan, ...]    # known from the config
    requested: tuple[str, ...]        # from ``topics``, type and QoS from the graph
    clock: bool = False               # write /clock (simulation time t_k) into the bag
    report: Path | None = None        # the JSON the recorder writes when it ends (RecorderNode.write_report)

    @property
    def num_samples(self) -> int | None:
        return self.config.simulation.num_samples if self.config is not None else None


def _bad(where: str, key: str, message: str) -> ConfigError:
    return ConfigError(message, source=where, key=key)


def resolve_settings(values: dict[str, Any], *, namespace: str = DEFAULT_NAMESPACE,
                     where: str = "ROS parameters") -> RecorderSettings:
    """Check the parameter values, load the config and compute its design.

    Raises
    ------
    ConfigError
        A missing/bad parameter, an existing output, an unknown storage; errors of the config file.
    LinearizationError, AssumptionError, GraphError, MarkovError, RiccatiError
        The config's design fails.
    """
    if values.get("output") is None:
        raise _bad(where, "output", "parameter 'output' is required (the bag directory to create, "
                                    "e.g. -p output:=/abs/path/run1_bag)")
    output = Path(values["output"]).expanduser()
    output = output if output.is_absolute() else Path.cwd() / output
    if output.exists():
        raise _bad(where, "output", f"{output} exists already; a recorder never overwrites: choose a new path")
    storage = values.get("storage") or "mcap"
    if storage not in STORAGES:
        raise _bad(where, "storage", f"expected one of {list(STORAGES)}, found {storage!r}")
    flush_every = values["flush_every"]
    if flush_every < 0:
        raise _bad(where, "flush_every", f"expected an int >= 0 (0: no count trigger), found {flush_every}")
    for key in ("flush_interval", "discovery_timeout", "drain_timeout"):
        v = values[key]
        if not (math.isfinite(v) and v >= 0):
            raise _bad(where, key, f"expected a finite number >= 0, found {v!r}")
    if values.get("config") is None and values.get("topics") is None:
        raise _bad(where, "config", "nothing to record: give 'config' (an experiment YAML) and/or "
                                    "'topics' (a string array)")
    if values.get("clock") and values.get("config") is None:
        raise _bad(where, "clock", "a /clock topic needs 'config' (the sample period h gives t_k = k h)")

    config = design_yaml = config_path = None
    planned: list[TopicPlan] = []
    if values.get("config") is not None:
        config_path = Path(values["config"]).expanduser()
        config_path = config_path if config_path.is_absolute() else Path.cwd() / config_path
        config = load_experiment(config_path)
        design_yaml = design_network(config).to_yaml()
        state = qos.state_qos(config.runtime.qos_depth)
        planned = [TopicPlan(wire.resolve(namespace, wire.state_topic(a.name)), wire.AGENT_STATE, state, a.name)
                   for a in config.agents]
        planned.append(TopicPlan(wire.resolve(namespace, wire.TOPOLOGY_TOPIC), wire.TOPOLOGY, qos.topology_qos()))
        # no run_id field, so no filter in the middleware: a reader history deep enough that another run's
        # messages (or the other agents') cannot push this run's out before they are taken and checked
        planned.append(TopicPlan(wire.resolve(namespace, wire.EXPERIMENT_TOPIC), wire.EXPERIMENT,
                                 qos.experiment_qos(), reader=_deeper(qos.experiment_qos())))
        # the agents' counters (consensus_core.diagnostics); optional: a bag of other publishers has none
        planned.append(TopicPlan(wire.resolve(namespace, wire.DIAGNOSTICS_TOPIC), wire.DIAGNOSTIC_ARRAY,
                                 qos.diagnostics_qos(), optional=True, reader=_deeper(qos.diagnostics_qos())))
    known = {p.topic for p in planned}
    requested = []
    for t in values.get("topics") or ():
        name = wire.resolve(namespace, t)
        if name not in known and name not in requested:
            requested.append(name)
    return RecorderSettings(
        output=output, storage=storage, namespace=namespace,
        flush_every=flush_every or None, flush_interval=values["flush_interval"] or None,
        discovery_timeout=values["discovery_timeout"], drain_timeout=values["drain_timeout"],
        config=config, config_path=config_path, design_yaml=design_yaml,
        planned=tuple(planned), requested=tuple(requested), clock=bool(values.get("clock")),
        report=Path(values["report"]).expanduser() if values.get("report") else None)


#: the recorder's reader history on the latched topics without run_id (experiment, diagnostics)
UNFILTERED_READER_DEPTH = 100


def _deeper(profile: QoSProfile) -> QoSProfile:
    """``profile`` with a keep-last history of :data:`UNFILTERED_READER_DEPTH` (a reader may keep more than the
    writers: compatible with any of them)."""
    return QoSProfile(reliability=profile.reliability, durability=profile.durability, history=HistoryPolicy.KEEP_LAST,
                      depth=UNFILTERED_READER_DEPTH, liveliness=profile.liveliness,
                      liveliness_lease_duration=profile.liveliness_lease_duration)


def open_bag(settings: RecorderSettings) -> BagRecorder:
    """The (not yet opened) BagRecorder of ``settings``; use as ``with open_bag(s) as bag:``."""
    return BagRecorder(settings.output, storage=settings.storage, flush_every=settings.flush_every,
                       flush_interval_s=settings.flush_interval)


# ================================================================================================
# wire helpers
# ================================================================================================
def _qos_time(duration: Any) -> QosTime:
    ns = int(getattr(duration, "nanoseconds", 0))
    return QosTime(*divmod(ns, 1_000_000_000))


def to_bag_qos(profile: QoSProfile) -> Qos:
    """An rclpy QoSProfile as the rosbags record ``metadata.yaml`` stores (``offered_qos_profiles``).

    rclpy's policy enums carry the rmw values, which are also rosbag2's (and rosbags') numbering.
    """
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_qos_time(profile.deadline),
        lifespan=_qos_time(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def adapted_qos(publisher_profiles: list[QoSProfile]) -> QoSProfile:
    """A subscription QoS compatible with every publisher, as ``ros2 bag record`` adapts it
    (rosbag2's ``Rosbag2QoS::adapt_request_to_offers``): reliable / transient local only if all
    publishers are; keep last the largest reported depth if that is > 1, else keep all (Fast DDS
    discovery does not carry a remote writer's depth: the graph reports 0, hence keep all).
    """
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in publisher_profiles)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publisher_profiles)
    depth = max([int(p.depth) for p in publisher_profiles] + [0])
    history = dict(history=HistoryPolicy.KEEP_LAST, depth=depth) if depth > 1 else dict(
        history=HistoryPolicy.KEEP_ALL)
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        **history)


def message_class(msgtype: str) -> type:
    """The generated Python class of ``pkg/msg/Name``.

    Raises
    ------
    RecorderError
        The interface package is not importable here.
    """
    pkg, _, name = msgtype.rpartition("/")
    module = pkg.replace("/", ".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise RecorderError(f"message type {msgtype!r}: cannot import {module}.{name} ({exc}); "
                            f"is its interface package installed and sourced?") from None


# ================================================================================================
# which run a message belongs to
# ================================================================================================
def _decoded_or(decode: Callable[[Any], Any], raw: bytes) -> Any:
    try:
        return decode(raw)
    except Exception:                       # noqa: BLE001 - any failure to decode: "malformed"
        return None


def _by_field(decode: Callable[[bytes], Any] | None) -> Callable[[bytes, type, int], tuple[Any, str | None]]:
    def check(raw: bytes, cls: type, run_id: int) -> tuple[Any, str | None]:
        msg = _decoded_or(decode or (lambda r: deserialize_message(r, cls)), raw)
        if msg is None:
            return None, "malformed"
        return msg, (None if wire.run_id_of(msg) == run_id else "foreign_run")
    return check


def _experiment(raw: bytes, cls: type, run_id: int) -> tuple[Any, str | None]:
    """An Experiment is this run's when its configuration's ``runtime.run_id`` is."""
    msg = _decoded_or(lambda r: deserialize_message(r, cls), raw)
    if msg is None:
        return None, "malformed"
    try:
        found = (yaml.safe_load(msg.config_yaml) or {}).get("runtime", {}).get("run_id")
    except (yaml.YAMLError, AttributeError):
        return None, "malformed"
    if found is None:
        return msg, "no_run_id"
    return msg, (None if found == run_id else "foreign_run")


def _diagnostics(raw: bytes, cls: type, run_id: int) -> tuple[Any, str | None]:
    """A DiagnosticArray is this run's when every status in it carries this run's ``run_id`` value (an
    agent's report, consensus_core.diagnostics)."""
    from consensus_core.diagnostics import report_from_values

    msg = _decoded_or(lambda r: deserialize_message(r, cls), raw)
    if msg is None:
        return None, "malformed"
    for st in msg.status:
        try:
            found = report_from_values((kv.key, kv.value) for kv in st.values).get("run_id")
        except (ValueError, AttributeError, TypeError):
            return None, "malformed"
        if found is None:
            return msg, "no_run_id"
        if found != run_id:
            return msg, "foreign_run"
    return msg, None


def _no_run_id(raw: bytes, cls: type, run_id: int) -> tuple[Any, str | None]:
    """A type that cannot be tied to a run (``topics`` of other types): recorded as it is."""
    return None, None


#: per message type: (decoded, None) when the message is this run's, else (decoded or None, reason)
_RUN_CHECKS: dict[str, Callable[[bytes, type, int], tuple[Any, str | None]]] = {
    **{msgtype: _by_field(codec.decode) for msgtype, codec in cdr.CODECS.items()},
    wire.TOPOLOGY: _by_field(None),
    wire.EXPERIMENT: _experiment,
    wire.DIAGNOSTIC_ARRAY: _diagnostics,
}


# ================================================================================================
# the node
# ================================================================================================
class RecorderNode(Node):
    """Records topics into a :class:`~consensus_core.bag.BagRecorder` (see the module docstring).

    The constructor reads and checks the parameters (``self.settings``); :meth:`start` attaches an
    open bag and creates the subscriptions, so the bag's ``with`` block can live outside the node::

        node = RecorderNode(context=ctx, parameter_overrides=[Parameter("output", value=...), ...])
        with open_bag(node.settings) as bag:
            node.start(bag)
            ...spin...
            node.drain(executor)
            node.stop()
        node.log_summary()

    Raises
    ------
    ConsensusError
        Bad parameters or config (the node is destroyed before raising).
    """

    def __init__(self, *, node_name: str = NODE_NAME, namespace: str | None = None, context=None,
                 parameter_overrides: list[Parameter] | None = None, cli_args: list[str] | None = None) -> None:
        if namespace is None:    # the config's runtime.namespace (a -r __ns:= remap wins over it)
            namespace = params.namespace_of_config(params.override_value(parameter_overrides, "config"),
                                                   params.override_value(parameter_overrides, "overrides")) or "/"
        super().__init__(node_name, namespace=namespace, context=context, parameter_overrides=parameter_overrides,
                         cli_args=cli_args)
        try:
            values = params.declare_and_read(self, params.RECORDER_PARAMETERS)
            self.settings = resolve_settings(values, namespace=self.get_namespace(), where=params.parameters_of(self))
        except BaseException:
            self.destroy_node()
            raise
        st = self.settings
        self.bag: BagRecorder | None = None
        self.failure: str | None = None
        self.complete = False
        #: messages not written: (topic, reason) -> count (another run's, none's, undecodable; config mode)
        self.left_out: Counter = Counter()
        self.not_ours = 0                      # this run's AgentState on an agent's topic, another agent's id
        self._run_id = st.config.runtime.run_id if st.config is not None else None
        self._subs: dict[str, Any] = {}
        self._received: dict[str, int] = {}    # messages received per topic (the bag may hold more: our Experiment)
        self._pending = list(st.requested)     # topics of unknown type
        self._agent_of_topic = {p.topic: p.agent for p in st.planned if p.agent is not None}
        last = st.num_samples
        self._seen = {a: np.zeros(last + 1, dtype=bool) for a in self._agent_of_topic.values()} if last is not None else {}
        self._seen_count = dict.fromkeys(self._seen, 0)
        self._newest = dict.fromkeys(self._seen, -1)
        self._agent_index = {a.name: i for i, a in enumerate(st.config.agents)} if st.config is not None else {}
        #: lockstep, with a config: this observer's progress (the agents that name it in ``observers`` wait
        #: for it; consensus_core.progress, "Observers in the window")
        self.observer: progress.ObserverProgress | None = None
        self._progress_pub = None
        if st.config is not None and st.config.runtime.mode == "lockstep" and self._seen:
            from consensus_interfaces.msg import AgentProgress

            self.observer = progress.ObserverProgress(
                st.config.num_agents, stride=progress.progress_stride(st.config.runtime.lockstep_window),
                last=last)
            self._progress_pub = self.create_publisher(AgentProgress, wire.progress_topic(self.get_name()),
                                                       qos.progress_writer_qos())
        self._diag_agents: set[str] = set()    # agents whose diagnostics were recorded
        self._diag_done: set[str] = set()      # ... and whose final ("done") diagnostics were
        self._clock_sample = -1                # newest sample written to /clock
        self._flushed = 0                      # message count at the last logged flush
        self._flush_time = 0.0
        self._started_at = 0.0
        self._timers: list[Any] = []
        self.readiness: ReadinessAnnouncer | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self, bag: BagRecorder) -> None:
        """Record into ``bag`` (open): experiment message and sidecar, subscriptions, timers."""
        if self.bag is not None:
            raise RecorderError("recorder already started")
        if not bag.is_open:
            raise RecorderError(f"{bag.path}: the bag is not open")
        self.bag = bag
        st = self.settings
        self._started_at = self._flush_time = time.monotonic()
        for plan in st.planned:
            bag.add_topic(plan.topic, plan.msgtype, offered_qos=[to_bag_qos(plan.qos)])
        if st.clock:
            bag.add_topic(CLOCK_TOPIC, CLOCK_TYPE)
        if st.config is not None:
            exp = wire.resolve(st.namespace, wire.EXPERIMENT_TOPIC)
            now = time.time_ns()
            bag.write_message(exp, now, wire.encode_experiment(message_types(bag.typestore), wire.ExperimentInfo(
                name=st.config.name, config_yaml=st.config.to_yaml(), design_yaml=st.design_yaml or "",
                stamp_ns=now)))
            bag.write_sidecar(st.config.to_yaml(), st.design_yaml or "", name=st.config.name)
        for plan in st.planned:
            self._subscribe(plan.topic, plan.msgtype, plan.reader or plan.qos)
        what = [p.topic for p in st.planned] + [f"{t} (type from the graph)" for t in self._pending]
        self.get_logger().info(f"recorder: recording {len(what)} topics into {st.output} ({st.storage}): "
                               + ", ".join(what))
        if self._pending:
            self._discovery_deadline = time.monotonic() + st.discovery_timeout
            self._discovery_timer = self.create_timer(DISCOVERY_POLL, self._discover)
            self._timers.append(self._discovery_timer)
            self._discover()
        if st.flush_interval is not None:
            self._timers.append(self.create_timer(st.flush_interval, self._on_flush_timer))
        self.readiness = ReadinessAnnouncer(self, self.unready_topics, label="recorder: ")

    @property
    def ready(self) -> bool:
        """Readiness announced on ``<ns>/ready``: every recorded topic has a matched publisher."""
        return self.readiness is not None and self.readiness.ready

    def unready_topics(self) -> list[str]:
        """Topics to record that hold readiness back: not yet found (``topics``) or subscribed with no
        matched publisher on this side (``get_publisher_count() == 0``)."""
        optional = {p.topic for p in self.settings.planned if p.optional}
        return list(self._pending) + [t for t, sub in self._subs.items()
                                      if t not in optional and sub.get_publisher_count() < 1]

    def stop(self) -> None:
        """No more callbacks: destroy the subscriptions and timers (the bag stays open)."""
        for t in self._timers:
            self.destroy_timer(t)
        self._timers = []
        if self.readiness is not None:
            self.readiness.close()
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs = {}

    def drain(self, executor, *, timeout: float | None = None, quiet: float = 0.2,
              interrupted: Callable[[], bool] = lambda: False) -> int:
        """Take what is already queued: spin until ``quiet`` s pass without a message (at most
        ``timeout`` s, default ``drain_timeout``, or until ``interrupted()``). Returns messages taken."""
        timeout = self.settings.drain_timeout if timeout is None else timeout
        start = self.message_count
        now = time.monotonic()
        deadline, last_new, count = now + timeout, now, start
        while now < deadline and not interrupted():
            executor.spin_once(timeout_sec=min(0.05, max(deadline - now, 0.0)))
            now = time.monotonic()
            if self.message_count != count:
                count, last_new = self.message_count, now
            elif now - last_new >= quiet:
                break
        return self.message_count - start

    # ------------------------------------------------------------------ state
    @property
    def message_count(self) -> int:
        return self.bag.message_count if self.bag is not None else 0

    @property
    def message_counts(self) -> dict[str, int]:
        return self.bag.message_counts if self.bag is not None else {}

    def samples_recorded(self) -> dict[str, int]:
        """Config mode: distinct samples 0..K recorded per agent."""
        return dict(self._seen_count)

    def missing_samples(self, limit: int = 5) -> dict[str, list[int]]:
        """Config mode: up to ``limit`` of the samples 0..K not recorded, per agent that misses any."""
        return {a: [int(k) for k in np.flatnonzero(~s)[:limit]] for a, s in self._seen.items() if not s.all()}

    # ------------------------------------------------------------------ subscriptions
    def _subscribe(self, topic: str, msgtype: str, profile: QoSProfile) -> None:
        cls = message_class(msgtype)
        agent = self._agent_of_topic.get(topic)
        check = _RUN_CHECKS.get(msgtype, _no_run_id) if self._run_id is not None else None
        diagnostics = msgtype == wire.DIAGNOSTIC_ARRAY and bool(self._seen)

        def callback(raw: bytes, info: dict, topic: str = topic) -> None:
            decoded = None
            if check is not None:
                decoded, reason = check(raw, cls, self._run_id)
                if reason is not None:
                    self._leave_out(topic, reason)
                    return
            self._write(topic, raw, info)
            if agent is not None:
                self._note_state(agent, decoded, info)
            elif diagnostics:
                self._note_diagnostics(decoded)

        # the middleware drops other runs' messages of a type with run_id before the reader history
        filtered = (run_filter.filter_id(self.settings.config.runtime)
                    if self._run_id is not None and msgtype in wire.RUN_ID_TYPES else None)
        self._subs[topic] = run_filter.create_subscription(self, cls, topic, callback, profile, run_id=filtered,
                                                           raw=True)

    def _leave_out(self, topic: str, reason: str) -> None:
        self.left_out[(topic, reason)] += 1
        if sum(self.left_out.values()) == 1:
            self.get_logger().warning(f"recorder: left a message out of the bag on {topic}: {reason} (not of run "
                                      f"{self._run_id}; counted per topic and reason, logged once)")

    def _write(self, topic: str, raw: bytes, info: dict) -> None:
        bag = self.bag
        assert bag is not None
        stamp = int(info.get("received_timestamp") or 0) or time.time_ns()
        bag.write_raw(topic, stamp, raw)
        self._received[topic] = self._received.get(topic, 0) + 1
        st = self.settings
        if st.flush_every is not None and bag.message_count - self._flushed >= st.flush_every:
            self._flush()

    def _note_state(self, agent: str, msg: wire.StateSample, info: dict | None = None) -> None:
        """A state of this run on ``agent``'s topic (decoded, its run id checked) was written: its sample."""
        seen = self._seen.get(agent)
        if seen is None:
            return
        if msg.agent_id != self._agent_index[agent] or msg.name != agent:
            self.not_ours += 1          # not this agent's: recorded (the bag reader refuses it), no sample of it
            return
        k = int(msg.sample)
        if self.settings.clock and k > self._clock_sample and k < seen.size:
            self._write_clock(k, info or {})
        if k < seen.size and not seen[k]:
            seen[k] = True
            self._seen_count[agent] += 1
            self._newest[agent] = max(self._newest[agent], k)
            if self.observer is not None:
                self._report_progress(self.observer.receive(self._agent_index[agent], k))
            self._check_complete()

    def _report_progress(self, k: int | None) -> None:
        """Lockstep: publish that every agent's samples 0..k are in the bag (written, flushed later)."""
        if k is None:
            return
        cfg = self.settings.config
        self._progress_pub.publish(cdr.encode_progress(wire.ProgressSample(
            agent_id=progress.observer_agent_id(cfg.num_agents), name=self.get_name(), sample=k,
            stamp_ns=wire.progress_stamp_ns(k, cfg.simulation.h), run_id=cfg.runtime.run_id)))

    def _note_diagnostics(self, msg: Any) -> None:
        """An agent's diagnostics (decoded, of this run): which agents publish them, which have said they are done."""
        for st in msg.status:
            if st.hardware_id in self._seen:
                self._diag_agents.add(st.hardware_id)
                if any(kv.key == "done" and kv.value == "true" for kv in st.values):
                    self._diag_done.add(st.hardware_id)
        self._check_complete()

    def _check_complete(self) -> None:
        """Complete: samples 0..K of every agent, and the final diagnostics of every agent that publishes them."""
        if self.complete or not self._seen:
            return
        size = next(iter(self._seen.values())).size
        if any(c != size for c in self._seen_count.values()) or not self._diag_agents <= self._diag_done:
            return
        self.complete = True
        self._flush()
        self.get_logger().info(
            f"{COMPLETE_MARKER}: samples 0..{size - 1} of all {len(self._seen)} agents recorded "
            f"({self.message_count} messages, {time.monotonic() - self._started_at:.1f} s)")

    def _write_clock(self, k: int, info: dict) -> None:
        """/clock = t_k = k h (simulation time, the AgentState header stamps' time base) at the bag time
        of the first state of sample k, so a replay with use_sim_time lines up with the messages."""
        bag = self.bag
        assert bag is not None and self.settings.config is not None
        self._clock_sample = k
        ns = round(k * self.settings.config.simulation.h * 1e9)
        store = bag.typestore
        msg = store.types[CLOCK_TYPE](clock=store.types["builtin_interfaces/msg/Time"](
            sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000))
        stamp = int(info.get("received_timestamp") or 0) or time.time_ns()
        bag.write_message(CLOCK_TOPIC, stamp, msg)

    def _discover(self) -> None:
        if not self._pending:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in list(self._pending):
            names = types.get(topic)
            if not names:
                continue
            if len(names) > 1:
                self._fail(f"topic {topic!r} has several types {names}; a bag topic has one")
                return
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue  # only subscribers so far: no QoS to match yet
            msgtype = names[0]
            profile = adapted_qos([p.qos_profile for p in pubs])
            try:
                assert self.bag is not None
                self.bag.add_topic(topic, msgtype, offered_qos=[to_bag_qos(p.qos_profile) for p in pubs])
                self._subscribe(topic, msgtype, profile)
            except (BagError, RecorderError) as exc:
                self._fail(str(exc))
                return
            self._pending.remove(topic)
            history = f"keep last {profile.depth}" if profile.history == HistoryPolicy.KEEP_LAST else "keep all"
            self.get_logger().info(f"recorder: {topic}: {msgtype}, {len(pubs)} publisher(s); subscribed "
                                   f"({profile.reliability.name.lower()}, {profile.durability.name.lower()}, "
                                   f"{history})")
        if not self._pending:
            self._discovery_timer.cancel()
            return
        if time.monotonic() >= self._discovery_deadline:
            present = sorted(types)
            self._fail(f"topics not found with a publisher within discovery_timeout "
                       f"{self.settings.discovery_timeout:g} s: {self._pending}; topics in the graph: {present}")

    def _fail(self, message: str) -> None:
        if self.failure is None:
            self.failure = message
            self.get_logger().error(f"recorder: {message}")

    # ------------------------------------------------------------------ flushing and logging
    def _on_flush_timer(self) -> None:
        if self.bag is not None and self.bag.is_open and self.message_count > self._flushed:
            self._flush()

    def _flush(self) -> None:
        bag = self.bag
        if bag is None or not bag.is_open:
            return
        bag.flush()
        now = time.monotonic()
        n = bag.message_count
        rate = (n - self._flushed) / (now - self._flush_time) if now > self._flush_time else 0.0
        self._flushed, self._flush_time = n, now
        progress = ""
        if self._newest:
            progress = f"; samples recorded per agent: min {min(self._seen_count.values())}/{self.settings.num_samples + 1}"
        unmatched = self.unmatched_topics()
        if unmatched:
            progress += f"; no publisher matched yet on {unmatched}"
        self.get_logger().info(f"recorder: {n} {FLUSH_MARKER} ({rate:.0f} msg/s){progress}")

    def unmatched_topics(self) -> list[str]:
        """Subscribed topics without a matched publisher (from this side) that delivered nothing yet."""
        return [t for t, sub in self._subs.items() if not self._received.get(t) and sub.get_publisher_count() == 0]

    def summary(self) -> dict:
        """What the bag holds of this run: per agent the samples recorded and the missing ones (config mode),
        messages per topic, the failure (if any)."""
        missing = {a: np.flatnonzero(~s) for a, s in self._seen.items() if not s.all()}
        return {"output": str(self.settings.output), "complete": self.complete,
                "closed": self.bag is not None and not self.bag.is_open, "failure": self.failure,
                "num_samples": self.settings.num_samples, "samples": self.samples_recorded(),
                "missing": {a: int(ks.size) for a, ks in missing.items()},
                "missing_first": {a: [int(k) for k in ks[:5]] for a, ks in missing.items()},
                "messages": dict(self.message_counts), "left_out": self.left_out_dict(),
                "other_sender_states": self.not_ours, "run_filter": run_filter.status(self)}

    def left_out_dict(self) -> dict[str, dict[str, int]]:
        """Messages not written to the bag: topic -> reason -> count."""
        out: dict[str, dict[str, int]] = {}
        for (topic, reason), n in sorted(self.left_out.items()):
            out.setdefault(topic, {})[reason] = n
        return out

    def write_report(self) -> None:
        """Write :meth:`summary` to the ``report`` file, if one was given (an unwritable one: a log line)."""
        path = self.settings.report
        if path is None:
            return
        from consensus_core.jsonio import write_json

        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json(path, self.summary())
        except OSError as exc:
            self.get_logger().error(f"recorder: cannot write the report {path}: {exc.strerror or exc}")

    def log_summary(self) -> None:
        """Per-topic message counts (call after the bag is closed)."""
        bag = self.bag
        if bag is None:
            return
        counts = bag.message_counts
        size = sum(p.stat().st_size for p in bag.path.iterdir() if p.is_file()) if bag.path.is_dir() else 0
        elapsed = time.monotonic() - self._started_at
        state = "closed" if not bag.is_open else "NOT closed"
        lines = [f"recorder: bag {state}: {bag.path} ({self.settings.storage}, {size / 1e6:.2f} MB, "
                 f"{sum(counts.values())} messages in {elapsed:.1f} s)"]
        lines += [f"recorder:   {t}: {n}" for t, n in sorted(counts.items())]
        if self._seen and not self.complete:
            lines.append(f"recorder: incomplete: samples recorded per agent {self.samples_recorded()} of "
                         f"{self.settings.num_samples + 1}; first missing {self.missing_samples()}")
        if self.left_out:
            lines.append(f"recorder: left out of the bag (not of run {self._run_id}): {self.left_out_dict()}")
        if self.not_ours:
            lines.append(f"recorder: {self.not_ours} AgentState messages of this run with another agent's id "
                         "(recorded; the bag reader refuses them)")
        for line in lines:
            self.get_logger().info(line)


# ================================================================================================
# main
# ================================================================================================
@contextlib.contextmanager
def recording(node: RecorderNode, executor: Executor, stop: StopLatch) -> Iterator[BagRecorder]:
    """The recorder's session in :func:`~consensus_agent.spinning.run_node_main`: the bag's ``with``
    block around the spin loop.

    Opening the bag is part of building the node (an existing or unwritable output: exit 2). A write
    or subscription that fails while recording becomes ``node.failure`` (exit 1). After the spin the
    messages already queued are drained (at most ``drain_timeout`` s; skipped, or cut short, by a
    second signal), the bag is closed inside its block whatever happened, and the summary is logged.
    """
    bag = open_bag(node.settings)
    bag.open()
    with contextlib.closing(bag):       # closes (index, metadata.yaml) whatever happens inside
        try:
            try:
                node.start(bag)
            except (ConsensusError, OSError) as exc:   # an add_topic or the first write failed
                node._fail(" ".join(str(exc).split()))
            yield bag
            if node.failure is None and executor.context.ok() and not stop.repeated:
                node.drain(executor, interrupted=lambda: stop.repeated)
        except (ConsensusError, OSError) as exc:       # a write failed while spinning or draining
            node._fail(" ".join(str(exc).split()))
        finally:
            node.stop()
    node.log_summary()
    node.write_report()


def main(args: list[str] | None = None) -> int:
    """Entry point: record until SIGINT/SIGTERM; returns the exit code (0, 1 or 2)."""
    argv = list(sys.argv if args is None else args)
    return run_node_main(ERROR_PREFIX, lambda: RecorderNode(namespace=params.config_namespace(argv)), argv,
                         session=recording, failure=lambda node: node.failure)


if __name__ == "__main__":
    sys.exit(main())
