"""The wire contract of the distributed runtime, defined once: topic names, QoS, message types, and how
each message is filled from library records and read back.

Every part that talks over the wire or reads what went over it uses this module: the agent node, the
topology manager, the monitor and the recorder (with rclpy message classes, through
:mod:`consensus_agent.qos`), and the bag exporter and reader (with rosbags message classes). It never
imports rclpy: the message classes are passed in as a :class:`MessageTypes`, and decoding only reads
attributes, which rclpy and rosbags messages both have. AgentState, AgentExchange and AgentProgress have
one codec each, :mod:`consensus_core.cdr` (their records :class:`StateSample`, :class:`ExchangeSample`,
:class:`ProgressSample` as CDR bytes and back): no node builds or parses a message object of them (the
bag reader reads a bag's messages with the definitions it embeds, into the same records), and
:func:`check_state` / :func:`check_exchange` / :func:`check_progress` check the decoded samples
(:class:`consensus_core.receiver.Receiver` runs the whole receive path). Topology and Experiment, rare
and small, are built and read here as message objects (:func:`encode_topology`, :func:`decode_topology`,
:func:`encode_experiment`, :func:`decode_experiment`).

Topics are RELATIVE to the node namespace (``runtime.namespace`` by default, ``-r __ns:=/exp2`` or the
launcher's ``--namespace`` to move a whole experiment):

===========================  ===================================  ==========================================
topic                        type                                 QoS (:class:`QosSpec`)
===========================  ===================================  ==========================================
``<agent_name>/state``       ``consensus_interfaces/msg/AgentState``  reliable, transient local, keep last
                                                                  ``runtime.qos_depth`` (:func:`state_qos`)
``<agent_name>/progress``    ``consensus_interfaces/msg/AgentProgress``  reliable, transient local, keep last 1
                                                                  (lockstep only; :data:`PROGRESS_QOS`)
``topology``                 ``consensus_interfaces/msg/Topology``    reliable, transient local, keep last 100,
                                                                  automatic liveliness, lease 2 s
``experiment``               ``consensus_interfaces/msg/Experiment``  reliable, transient local, keep last 1
``ready``                    ``std_msgs/msg/String``              reliable, transient local, keep last 50
``diagnostics``              ``diagnostic_msgs/msg/DiagnosticArray``  reliable, transient local, keep last 1
===========================  ===================================  ==========================================

The reasons for each choice are in ``docs/topics.md``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .errors import GraphError
from .network.graphs import validate_adjacency
from .network.segment import TopologySegment     # the Topology message's record, part of the contract

__all__ = [
    "PACKAGE",
    "AGENT_STATE",
    "TOPOLOGY",
    "EXPERIMENT",
    "AGENT_EXCHANGE",
    "AGENT_PROGRESS",
    "READY",
    "TOPOLOGY_TOPIC",
    "EXPERIMENT_TOPIC",
    "READY_TOPIC",
    "state_topic",
    "exchange_topic",
    "progress_topic",
    "resolve",
    "state_topic_agent",
    "QosSpec",
    "state_qos",
    "writer_qos",
    "RUN_WRITER_LEASE",
    "TOPOLOGY_QOS",
    "TOPOLOGY_LIVELINESS_LEASE",
    "EXPERIMENT_QOS",
    "READY_QOS",
    "PROGRESS_QOS",
    "MessageTypes",
    "StateSample",
    "ExchangeSample",
    "ProgressSample",
    "TopologySegment",
    "ExperimentInfo",
    "check_state",
    "check_exchange",
    "check_progress",
    "progress_stamp_ns",
    "encode_topology",
    "decode_topology",
    "encode_experiment",
    "decode_experiment",
    "stamp_ns",
    "new_run_id",
    "run_id_of",
    "RUN_ID_TYPES",
    "RUN_FILTER_EXPRESSION",
    "run_filter_parameters",
    "REJECT_REASONS",
    "PROGRESS_REJECT_REASONS",
]

# ------------------------------------------------------------------------------------------------
# message types
# ------------------------------------------------------------------------------------------------
PACKAGE = "consensus_interfaces"
AGENT_STATE = f"{PACKAGE}/msg/AgentState"
TOPOLOGY = f"{PACKAGE}/msg/Topology"
EXPERIMENT = f"{PACKAGE}/msg/Experiment"
AGENT_EXCHANGE = f"{PACKAGE}/msg/AgentExchange"
AGENT_PROGRESS = f"{PACKAGE}/msg/AgentProgress"
READY = "std_msgs/msg/String"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

# ------------------------------------------------------------------------------------------------
# topics (relative to the node namespace)
# ------------------------------------------------------------------------------------------------
TOPOLOGY_TOPIC = "topology"
EXPERIMENT_TOPIC = "experiment"
READY_TOPIC = "ready"
#: every agent's counters (consensus_core.diagnostics), relative like every topic of an experiment
DIAGNOSTICS_TOPIC = "diagnostics"
_STATE_SUFFIX = "/state"
_EXCHANGE_SUFFIX = "/exchange"
_PROGRESS_SUFFIX = "/progress"


def state_topic(agent_name: str) -> str:
    """``<agent_name>/state`` (relative): agent ``agent_name``'s AgentState topic."""
    return f"{agent_name}{_STATE_SUFFIX}"


def exchange_topic(agent_name: str) -> str:
    """``<agent_name>/exchange`` (relative): agent ``agent_name``'s AgentExchange topic (theta and v,
    ``design.exchange: observer``)."""
    return f"{agent_name}{_EXCHANGE_SUFFIX}"


def progress_topic(agent_name: str) -> str:
    """``<agent_name>/progress`` (relative): agent ``agent_name``'s AgentProgress topic (lockstep: its newest
    sample, published sparsely; read by its in-neighbours' flow control and the topology manager)."""
    return f"{agent_name}{_PROGRESS_SUFFIX}"


def resolve(namespace: str, topic: str) -> str:
    """The fully qualified name of ``topic`` under ``namespace`` (an absolute ``topic`` is kept).

    ``resolve("/consensus", "agent1/state") == "/consensus/agent1/state"``; ``resolve("/", "topology")
    == "/topology"``. This is what ROS does with a relative name on a node in that namespace.
    """
    if topic.startswith("/"):
        return "/" + topic.strip("/")
    ns = "/" + namespace.strip("/")
    return f"{ns.rstrip('/')}/{topic.strip('/')}"


def state_topic_agent(namespace: str, topic: str) -> str | None:
    """The agent name of a fully qualified state topic ``<namespace>/<agent>/state``, else None."""
    m = re.fullmatch(re.escape(resolve(namespace, "x")[:-1]) + r"([^/]+)" + re.escape(_STATE_SUFFIX), topic)
    return m.group(1) if m else None


# ------------------------------------------------------------------------------------------------
# QoS
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class QosSpec:
    """A topic's QoS as plain data (reliability, durability, keep-last depth; ``liveliness_lease`` > 0:
    automatic liveliness with that lease [s], so that subscribers learn within it that the publisher is gone)."""

    reliable: bool
    transient_local: bool
    depth: int
    liveliness_lease: float = 0.0


#: The liveliness lease [s] of every writer of a type with ``run_id`` (whose readers filter by run id): finite,
#: so that Fast DDS leaves the filtering to the readers (why: docs/topics.md, "Isolation of runs"); long, so
#: that a busy process is never reported gone because of it.
RUN_WRITER_LEASE = 3600.0


def writer_qos(spec: QosSpec) -> QosSpec:
    """``spec`` for the writer of a type with ``run_id``: its own lease if it has one, else :data:`RUN_WRITER_LEASE`
    (readers keep ``spec``: the default infinite lease they request matches any writer's)."""
    return spec if spec.liveliness_lease > 0 else dataclasses.replace(spec, liveliness_lease=RUN_WRITER_LEASE)


def state_qos(depth: int, *, writer: bool = False) -> QosSpec:
    """``<agent>/state``: reliable, transient local, keep last ``depth`` (``runtime.qos_depth``); the writer's
    with :data:`RUN_WRITER_LEASE`."""
    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 1:
        raise ValueError(f"expected a QoS depth >= 1, found {depth!r}")
    spec = QosSpec(True, True, int(depth))
    return writer_qos(spec) if writer else spec


#: The topology manager's liveliness lease [s]: an agent learns within it that the manager is gone (a
#: SIGKILLed process sends no goodbye; without a lease DDS notices only when the participant's own lease,
#: 20 s by default with Fast DDS, expires).
TOPOLOGY_LIVELINESS_LEASE = 2.0
TOPOLOGY_QOS = QosSpec(True, True, 100, liveliness_lease=TOPOLOGY_LIVELINESS_LEASE)
EXPERIMENT_QOS = QosSpec(True, True, 1)
READY_QOS = QosSpec(True, True, 50)
#: one latched status per agent (a late subscriber gets each agent's newest)
DIAGNOSTICS_QOS = QosSpec(True, True, 1)
#: ``<agent>/progress``: only the newest report matters (progress only grows), latched for a late reader;
#: reliable, so the newest report is always delivered (an overwritten older one is never needed)
PROGRESS_QOS = QosSpec(True, True, 1)

# ------------------------------------------------------------------------------------------------
# records
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MessageTypes:
    """The message classes a side of the wire builds messages with.

    rclpy: the generated ``consensus_interfaces.msg`` classes, ``std_msgs.msg.Header`` and
    ``builtin_interfaces.msg.Time`` (:func:`consensus_agent.qos.message_types`); rosbags:
    ``store.types[...]`` (:func:`consensus_core.bag.typestore.message_types`). ``uint32_array``
    converts the ``neighbor_ids`` sequence to what the class accepts (a list of int for rclpy, a
    numpy uint32 array for rosbags).
    """

    AgentState: type
    Topology: type
    Experiment: type
    Header: type
    Time: type
    AgentExchange: type | None = None
    AgentProgress: type | None = None
    uint32_array: Callable[[Any], Any] = lambda values: [int(v) for v in values]


class StateSample(NamedTuple):
    """One ``AgentState``: agent ``agent_id`` (``name``) at sample k (``consensus_interfaces/msg/AgentState``).

    Row k holds the state at t_k = k h (``xi_hat``, ``y``, ``x``, ``phi``) and the inputs applied over
    ``[t_{k-1}, t_k)`` (``v``, ``u``; zeros at k = 0). ``topology_segment`` is the segment that was in
    force over that interval, ``neighbor_ids`` the in-neighbours whose xi_hat entered v and
    ``neighbor_age`` the wall age of that data [s] (real time; zeros in lockstep). ``theta`` = C xi_hat
    at t_k with ``design.exchange: observer`` (empty otherwise).
    """

    agent_id: int
    name: str
    sample: int
    t: float
    xi_hat: np.ndarray
    y: np.ndarray
    v: np.ndarray
    u: np.ndarray
    x: np.ndarray
    phi: np.ndarray
    topology_segment: int = 0
    neighbor_ids: Sequence[int] = ()
    neighbor_age: Sequence[float] = ()
    theta: np.ndarray = ()
    run_id: int = 0


class ExchangeSample(NamedTuple):
    """One ``AgentExchange``: what agent ``agent_id`` (``name``) sends its out-neighbours at sample k with
    ``design.exchange: observer``: theta = C xi_hat at t_k and v held over ``[t_{k-1}, t_k)``."""

    agent_id: int
    name: str
    sample: int
    t: float
    theta: np.ndarray
    v: np.ndarray
    run_id: int = 0


class ProgressSample(NamedTuple):
    """One ``AgentProgress``: agent ``agent_id`` (``name``) has published its AgentState of sample ``sample``
    (lockstep). ``stamp_ns``: the header stamp, t_k in ns (simulation time)."""

    agent_id: int
    name: str
    sample: int
    stamp_ns: int
    run_id: int = 0


class ExperimentInfo(NamedTuple):
    """``consensus_interfaces/msg/Experiment``: the experiment's name, configuration and design (YAML)."""

    name: str
    config_yaml: str
    design_yaml: str
    stamp_ns: int = 0


def _time(types: MessageTypes, ns: int) -> Any:
    ns = int(ns)
    if ns < 0:
        raise ValueError(f"time stamp: expected >= 0 ns, found {ns}")
    sec, nanosec = divmod(ns, 1_000_000_000)
    return types.Time(sec=sec, nanosec=nanosec)


def stamp_ns(stamp: Any) -> int:
    """A ``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# ------------------------------------------------------------------------------------------------
# AgentState
# ------------------------------------------------------------------------------------------------
def run_id_of(msg: Any) -> int:
    """``msg.run_id``; 0 for a message of a definition without the field (a bag recorded before it)."""
    return int(getattr(msg, "run_id", 0))


def new_run_id() -> int:
    """A fresh random run id in [1, 2**63): what the launcher writes into ``runtime.run_id``."""
    import secrets

    return 1 + secrets.randbelow(2**63 - 1)


#: the message types that carry ``run_id``: every subscription of one filters by run before the reader history
RUN_ID_TYPES = frozenset({AGENT_STATE, AGENT_EXCHANGE, AGENT_PROGRESS, TOPOLOGY})
#: the DDS content filter of those subscriptions (the SQL subset of DDS 1.4 Annex B; ``%0``: the run id)
RUN_FILTER_EXPRESSION = "run_id = %0"


def run_filter_parameters(run_id: int) -> tuple[str]:
    """The parameters of :data:`RUN_FILTER_EXPRESSION` for ``run_id`` (a uint64, as decimal text)."""
    if isinstance(run_id, bool) or not isinstance(run_id, int) or not 0 <= run_id < 2**64:
        raise ValueError(f"expected a run id, an int in [0, 2**64), found {run_id!r}")
    return (str(run_id),)


#: Why a received AgentState is rejected (the keys of every per-sender rejection counter).
REJECT_REASONS = {
    "malformed": "bytes that are not an AgentState / AgentExchange (truncated, oversized, garbled: "
                 "consensus_core.cdr)",
    "foreign_run": "run_id of another experiment run",
    "sender": "agent_id / frame_id do not match the topic",
    "length": "a vector of the wrong length",
    "non_finite": "NaN or inf",
    "stamp": "t not t_k = k h of its sample k (a time stamp from the future or the past)",
    "ahead": "a sample the sender cannot have reached yet (beyond the horizon or the real-time schedule; a "
             "lockstep sample beyond the window is held, not refused: consensus_core.holding)",
    "beyond_depth": "lockstep: more than runtime.qos_depth samples beyond the newest the sender can have reached "
                    "by this agent's window (what a receiver holds is bounded by the depth)",
    "duplicate": "a sample already received (lockstep: or held; the first copy is kept)",
    "stale": "a sample older than the newest received (out of order; real time)",
}


def _check_origin(s: StateSample | ExchangeSample | ProgressSample, j: int, name: str, run_id: int | None) -> tuple[str, str] | None:
    """``foreign_run`` (``run_id`` given and not the sample's) or ``sender`` (agent_id / frame_id)."""
    if run_id is not None and s.run_id != run_id:
        return "foreign_run", f"run_id {s.run_id}, this run is {run_id}"
    if s.agent_id != j:
        return "sender", f"agent_id {s.agent_id} on the topic of agent {j} ({name!r})"
    if s.name != name:
        return "sender", f"frame_id {s.name!r} on the topic of agent {name!r}"
    return None


def _check_time(s: StateSample | ExchangeSample, h: float | None, last: int | None) -> tuple[str, str] | None:
    """``ahead`` (sample > ``last``) or ``stamp`` (t is not k h)."""
    if last is not None and s.sample > last:
        return "ahead", f"sample {s.sample} beyond the last sample {last} of the run"
    if h is not None:
        k = int(s.sample)
        if s.t != k * h:
            return "stamp", f"t = {s.t!r} s at sample {k}, expected k h = {k * h!r} s"
    return None


def check_state(s: StateSample, j: int, name: str, r: int, *, full: bool = False,
                sizes: tuple[int, int, int] | None = None, outputs: int = 1, run_id: int | None = None,
                h: float | None = None, last: int | None = None) -> tuple[str, str] | None:
    """Why the AgentState ``s`` (received on agent ``j``'s state topic) is malformed, or None if it is
    acceptable.

    ``s`` is a decoded message: :func:`consensus_core.cdr.decode_state` of its raw bytes (the nodes'
    raw subscriptions), or the bag reader's sample of a message object decoded with the bag's own
    definitions: one check for both. Returns ``(reason, detail)``: reason is one of ``foreign_run`` (``run_id`` given and not the
    message's), ``sender`` (agent_id / frame_id do not match the topic), ``length``, ``non_finite``,
    ``stamp`` (with ``h``: t is not k h, the simulation time of its sample) and ``ahead`` (with
    ``last``: sample > last, beyond the horizon); detail says what was expected and found (see
    :data:`REJECT_REASONS`). Checks the run, the sender identity, the length of xi_hat (r) and that
    xi_hat and t are finite; with ``full``, also y, v, u, x, phi: finite, y and v of length
    ``outputs``, u/x/phi of lengths ``sizes = (m, n, q)`` when given.
    """
    problem = _check_origin(s, j, name, run_id)
    if problem is not None:
        return problem
    if len(s.xi_hat) != r:
        return "length", f"xi_hat of length {len(s.xi_hat)}, expected r = {r}"
    if not math.isfinite(s.t) or not np.isfinite(s.xi_hat).all():
        return "non_finite", "non-finite t or xi_hat"
    problem = _check_time(s, h, last)
    if problem is not None:
        return problem
    if full:
        for field in ("y", "v", "u", "x", "phi"):
            if not np.isfinite(getattr(s, field)).all():
                return "non_finite", f"non-finite {field}"
        if len(s.y) != outputs or len(s.v) != outputs:
            return "length", f"y/v of length {len(s.y)}/{len(s.v)}, expected {outputs}"
        if sizes is not None:
            m, n, q = sizes
            if (len(s.u), len(s.x), len(s.phi)) != (m, n, q):
                return "length", (f"u/x/phi of lengths {len(s.u)}/{len(s.x)}/{len(s.phi)}, "
                                  f"expected {m}/{n}/{q}")
    return None


# ------------------------------------------------------------------------------------------------
# AgentExchange
# ------------------------------------------------------------------------------------------------
def check_exchange(s: ExchangeSample, j: int, name: str, theta: int, outputs: int = 1, *,
                   run_id: int | None = None, h: float | None = None,
                   last: int | None = None) -> tuple[str, str] | None:
    """Why the AgentExchange ``s`` (decoded, as in :func:`check_state`) received on agent ``j``'s exchange
    topic is rejected, or None.

    The reasons of :func:`check_state` (:data:`REJECT_REASONS`): ``foreign_run``, ``sender``,
    ``length`` (theta of length ``theta`` = c, v of length ``outputs``), ``non_finite`` (t, theta,
    v), ``ahead`` and ``stamp``.
    """
    problem = _check_origin(s, j, name, run_id)
    if problem is not None:
        return problem
    if len(s.theta) != theta or len(s.v) != outputs:
        return "length", f"theta/v of length {len(s.theta)}/{len(s.v)}, expected {theta}/{outputs}"
    if not (math.isfinite(s.t) and np.isfinite(s.theta).all() and np.isfinite(s.v).all()):
        return "non_finite", "non-finite t, theta or v"
    return _check_time(s, h, last)


# ------------------------------------------------------------------------------------------------
# AgentProgress
# ------------------------------------------------------------------------------------------------
def progress_stamp_ns(sample: int, h: float) -> int:
    """The header stamp of a progress report of ``sample``: t_k = k h rounded to ns (as AgentState's)."""
    return round(float(int(sample) * h) * 1e9)


#: Why a received AgentProgress is rejected (an agent's report counts them as ``progress_<reason>`` per
#: sender, next to its state rejections, :data:`REJECT_REASONS`).
PROGRESS_REJECT_REASONS = {
    "malformed": "bytes that are not an AgentProgress (truncated, oversized, garbled: consensus_core.cdr)",
    "foreign_run": "run_id of another experiment run",
    "sender": "agent_id / frame_id do not match the topic",
    "stamp": "the header stamp is not t_k = k h of its sample k",
    "ahead": "a sample beyond the last one of the run",
    "duplicate": "the sample of the newest report again",
    "stale": "older than the newest report received (out of order)",
    "clamped": "a sample the sender cannot have reached yet by what this agent has published (an out-neighbour "
               "needs its sample k - 1 for its sample k, an observer holds no more than it published): counted "
               "as the highest sample the sender can have reached",
}


def check_progress(s: ProgressSample, j: int, name: str, *, run_id: int | None = None, h: float | None = None,
                   last: int | None = None) -> tuple[str, str] | None:
    """Why the AgentProgress ``s`` (decoded; received on agent ``j``'s progress topic) is rejected, or None.

    Reasons (:data:`PROGRESS_REJECT_REASONS`): ``foreign_run`` (``run_id`` given and not the message's),
    ``sender`` (agent_id / frame_id), ``ahead`` (with ``last``: a sample beyond the run's last one) and
    ``stamp`` (with ``h``: the header stamp is not k h rounded to ns). ``duplicate`` and ``stale`` are
    the receiver's (it knows the newest report).
    """
    problem = _check_origin(s, j, name, run_id)
    if problem is not None:
        return problem
    if last is not None and s.sample > last:
        return "ahead", f"sample {s.sample} beyond the last sample {last} of the run"
    if h is not None and s.stamp_ns != progress_stamp_ns(s.sample, h):
        return "stamp", (f"stamp {s.stamp_ns} ns at sample {s.sample}, expected k h = "
                         f"{progress_stamp_ns(s.sample, h)} ns")
    return None


# ------------------------------------------------------------------------------------------------
# Topology
# ------------------------------------------------------------------------------------------------
def encode_topology(types: MessageTypes, seg: TopologySegment) -> Any:
    """The ``Topology`` message of ``seg`` (adjacency sent row-major, ``num_agents`` = N)."""
    adj = np.asarray(seg.adjacency, dtype=np.float64)
    if adj.ndim != 2 or adj.shape[0] != adj.shape[1]:
        raise ValueError(f"topology segment {seg.index}: expected a square adjacency matrix, found shape {adj.shape}")
    return types.Topology(
        header=types.Header(stamp=_time(types, seg.stamp_ns), frame_id=""),
        segment=int(seg.index), mode=int(seg.mode), graph_name=str(seg.graph_name), num_agents=int(adj.shape[0]),
        adjacency=np.ascontiguousarray(adj.ravel()), valid_from=float(seg.valid_from),
        valid_until=float(seg.valid_until), run_id=int(seg.run_id),
    )


def decode_topology(msg: Any, *, num_agents: int | None = None, num_graphs: int | None = None,
                    run_id: int | None = None) -> tuple[TopologySegment | None, str | None]:
    """A ``Topology`` message as a :class:`~consensus_core.network.segment.TopologySegment`, or ``(None, what
    is wrong with it)``.

    Checks that the adjacency has ``num_agents``^2 entries (``num_agents`` = N of the experiment when
    given, else the message's own), is a valid adjacency (:func:`consensus_core.network.graphs.validate_adjacency`:
    finite, non-negative, no self-loops), that ``mode < num_graphs`` when given, and that the validity
    is an interval ``[valid_from, valid_until)`` with ``valid_from >= 0``, and (``run_id`` given) that
    it belongs to that run (the detail then starts with ``foreign run``).
    """
    if run_id is not None and run_id_of(msg) != run_id:
        return None, f"foreign run: run_id {run_id_of(msg)}, this run is {run_id}"
    n = int(msg.num_agents)
    if num_agents is not None and n != num_agents:
        return None, f"num_agents {n}, expected N = {num_agents}"
    if len(msg.adjacency) != n * n:
        return None, f"adjacency of length {len(msg.adjacency)}, expected N*N = {n * n}"
    try:
        a = validate_adjacency(np.asarray(msg.adjacency, dtype=np.float64).reshape(n, n),
                               name=f"topology segment {msg.segment}")
    except (GraphError, ValueError) as exc:
        return None, str(exc)
    if num_graphs is not None and msg.mode >= num_graphs:
        return None, f"mode {msg.mode}, expected < {num_graphs} (the number of graphs)"
    if not (math.isfinite(msg.valid_from) and msg.valid_from >= 0 and msg.valid_until > msg.valid_from):
        return None, f"validity [{msg.valid_from}, {msg.valid_until}) is not an interval in [0, inf]"
    return TopologySegment(index=int(msg.segment), mode=int(msg.mode), valid_from=float(msg.valid_from),
                           valid_until=float(msg.valid_until), graph_name=str(msg.graph_name), adjacency=a,
                           stamp_ns=stamp_ns(msg.header.stamp), run_id=run_id_of(msg)), None


# ------------------------------------------------------------------------------------------------
# Experiment
# ------------------------------------------------------------------------------------------------
def encode_experiment(types: MessageTypes, info: ExperimentInfo) -> Any:
    """The ``Experiment`` message of ``info``."""
    return types.Experiment(header=types.Header(stamp=_time(types, info.stamp_ns), frame_id=""), name=str(info.name),
                            config_yaml=str(info.config_yaml), design_yaml=str(info.design_yaml))


def decode_experiment(msg: Any) -> ExperimentInfo:
    """An ``Experiment`` message as an :class:`ExperimentInfo`."""
    return ExperimentInfo(str(msg.name), str(msg.config_yaml), str(msg.design_yaml), stamp_ns(msg.header.stamp))
