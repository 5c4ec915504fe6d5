"""The wire contract of the distributed runtime: topic names and QoS profiles, in one place.

Every node (agents, topology manager, recorder, monitors) takes its topics and QoS from here, so a
publisher and its subscribers can never disagree.

| topic                       | type            | reliability | durability      | history                 |
|-----------------------------|-----------------|-------------|-----------------|-------------------------|
| ``<ns>/<agent_name>/state`` | AgentState      | RELIABLE    | TRANSIENT_LOCAL | KEEP_LAST ``qos_depth`` |
| ``<ns>/topology``           | Topology        | RELIABLE    | TRANSIENT_LOCAL | KEEP_LAST 100           |
| ``<ns>/experiment``         | Experiment      | RELIABLE    | TRANSIENT_LOCAL | KEEP_LAST 1             |
| ``<ns>/ready``              | std_msgs/String | RELIABLE    | TRANSIENT_LOCAL | KEEP_LAST 50            |

Why these choices:

* Agent state, RELIABLE: a lockstep neighbour waits for every sample it needs; a lost sample would
  stall it. TRANSIENT_LOCAL + depth ``runtime.qos_depth`` (default 1000): a subscriber matched late
  (discovery is not instantaneous; the first messages of a volatile writer are dropped until the
  match) still receives the last ``qos_depth`` samples. The depth must exceed the lockstep window
  ``runtime.lockstep_window`` (checked by the config): an agent is never more than W samples ahead of
  any of its out-neighbours, so no sample a neighbour still needs is overwritten before it is read.
  Recorders and monitors are not part of the flow control; they keep up as long as they lag by
  fewer than ``qos_depth`` samples (the monitor reports any gap instead of hiding it). The start
  gate waits for their readiness (below), so a late discovery match does not eat into that margin.
* Topology, RELIABLE + TRANSIENT_LOCAL, depth 100: a late joiner receives the last 100 segments.
  Limit: an agent that joins after more than 100 switches misses the oldest segments. In lockstep
  mode the manager releases segments only as the slowest agent reaches them and only after every
  agent has matched, so nothing is missed; in real-time mode only the newest segment matters.
* Experiment, RELIABLE + TRANSIENT_LOCAL, depth 1: published once; a recorder started later still
  gets it, so every bag is self-contained.
* Ready, RELIABLE + TRANSIENT_LOCAL, depth 50: each observer (recorder, monitor) publishes its node
  name once its OWN subscriptions have matched the publishers it needs (reader side,
  ``Subscription.get_publisher_count()``; DDS discovery is not symmetric, so the publishers seeing
  the observer's subscription proves nothing about the observer's side), preceded by a few
  ``"<name> waiting for <topic> ..."`` status lines (:mod:`consensus_agent.readiness`). The topology
  manager (``expect_ready``) holds segment 0 back until every expected observer is ready. Latched,
  so a manager that matches an observer's writer late still gets its newest status; the depth is far
  more than the handful of lines one observer writes.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    "TOPOLOGY_DEPTH",
    "EXPERIMENT_DEPTH",
    "READY_DEPTH",
    "state_qos",
    "topology_qos",
    "experiment_qos",
    "ready_qos",
    "state_topic",
    "topology_topic",
    "experiment_topic",
    "ready_topic",
]

TOPOLOGY_DEPTH = 100
EXPERIMENT_DEPTH = 1
READY_DEPTH = 50


def _latched(depth: int) -> QoSProfile:
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
    )


def state_qos(depth: int) -> QoSProfile:
    """QoS of ``<ns>/<agent>/state``: reliable, transient local, keep last ``depth`` (runtime.qos_depth)."""
    if int(depth) < 1:
        raise ValueError(f"expected a QoS depth >= 1, found {depth}")
    return _latched(depth)


def topology_qos() -> QoSProfile:
    """QoS of ``<ns>/topology``: reliable, transient local, keep last 100."""
    return _latched(TOPOLOGY_DEPTH)


def experiment_qos() -> QoSProfile:
    """QoS of ``<ns>/experiment``: reliable, transient local, keep last 1."""
    return _latched(EXPERIMENT_DEPTH)


def ready_qos() -> QoSProfile:
    """QoS of ``<ns>/ready`` (std_msgs/String): reliable, transient local, keep last 50."""
    return _latched(READY_DEPTH)


def _join(namespace: str, *parts: str) -> str:
    ns = namespace.rstrip("/")
    return "/".join([ns, *parts]) if ns else "/" + "/".join(parts)


def state_topic(namespace: str, agent_name: str) -> str:
    """``<ns>/<agent_name>/state`` (absolute)."""
    return _join(namespace, agent_name, "state")


def topology_topic(namespace: str) -> str:
    """``<ns>/topology`` (absolute)."""
    return _join(namespace, "topology")


def experiment_topic(namespace: str) -> str:
    """``<ns>/experiment`` (absolute)."""
    return _join(namespace, "experiment")


def ready_topic(namespace: str) -> str:
    """``<ns>/ready`` (absolute): observers announce that their subscriptions have matched."""
    return _join(namespace, "ready")
