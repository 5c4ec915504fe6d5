"""The rclpy side of the wire contract (:mod:`consensus_core.wire`): QoS profiles and message classes.

Topic names, QoS choices and message encoding are defined once, in :mod:`consensus_core.wire`
(ROS-free); this module only turns its plain-data :class:`~consensus_core.wire.QosSpec` into
:class:`rclpy.qos.QoSProfile` and names the rclpy message classes, so every node (agents, topology
manager, recorder, monitors) publishes and subscribes with the same profiles. The reasons for each
QoS choice are in ``docs/topics.md``.
"""

from __future__ import annotations

from functools import lru_cache

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from consensus_core import wire

__all__ = ["profile", "state_qos", "state_writer_qos", "progress_qos", "progress_writer_qos", "topology_qos",
           "experiment_qos", "ready_qos", "diagnostics_qos", "message_types"]


def profile(spec: wire.QosSpec) -> QoSProfile:
    """The rclpy profile of a :class:`~consensus_core.wire.QosSpec` (keep last ``spec.depth``)."""
    lively = {}
    if spec.liveliness_lease > 0:
        lively = {"liveliness": LivelinessPolicy.AUTOMATIC,
                  "liveliness_lease_duration": Duration(nanoseconds=int(round(spec.liveliness_lease * 1e9)))}
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local else DurabilityPolicy.VOLATILE,
        history=HistoryPolicy.KEEP_LAST,
        depth=int(spec.depth),
        **lively,
    )


def state_qos(depth: int) -> QoSProfile:
    """``<agent>/state``: :func:`consensus_core.wire.state_qos` (reliable, transient local, keep last depth)."""
    return profile(wire.state_qos(depth))


def state_writer_qos(depth: int) -> QoSProfile:
    """The publisher of ``<agent>/state`` (and ``/exchange``): :func:`state_qos` with the writers' finite liveliness
    lease (:func:`consensus_core.wire.writer_qos`)."""
    return profile(wire.state_qos(depth, writer=True))


def progress_qos() -> QoSProfile:
    """``<agent>/progress`` (lockstep): :data:`consensus_core.wire.PROGRESS_QOS` (reliable, transient local, keep last 1)."""
    return profile(wire.PROGRESS_QOS)


def progress_writer_qos() -> QoSProfile:
    """The publisher of ``<agent>/progress``: :func:`progress_qos` with the writers' finite liveliness lease."""
    return profile(wire.writer_qos(wire.PROGRESS_QOS))


def topology_qos() -> QoSProfile:
    """``topology``: :data:`consensus_core.wire.TOPOLOGY_QOS`."""
    return profile(wire.TOPOLOGY_QOS)


def experiment_qos() -> QoSProfile:
    """``experiment``: :data:`consensus_core.wire.EXPERIMENT_QOS`."""
    return profile(wire.EXPERIMENT_QOS)


def diagnostics_qos() -> QoSProfile:
    """``diagnostics`` (diagnostic_msgs/DiagnosticArray): :data:`consensus_core.wire.DIAGNOSTICS_QOS`."""
    return profile(wire.DIAGNOSTICS_QOS)


def ready_qos() -> QoSProfile:
    """``ready`` (std_msgs/String): :data:`consensus_core.wire.READY_QOS`."""
    return profile(wire.READY_QOS)


@lru_cache(maxsize=1)
def message_types() -> wire.MessageTypes:
    """The rclpy message classes
    for :func:`consensus_core.wire.encode_topology` and :func:`~consensus_core.wire.encode_experiment`."""
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header

    from consensus_interfaces.msg import AgentExchange, AgentProgress, AgentState, Experiment, Topology

    return wire.MessageTypes(AgentState=AgentState, Topology=Topology, Experiment=Experiment,
                             AgentExchange=AgentExchange, AgentProgress=AgentProgress, Header=Header, Time=Time)
