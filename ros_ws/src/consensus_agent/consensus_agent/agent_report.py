"""Where an agent node's counters go: its report file and the ``diagnostics`` topic.

The counters themselves are :meth:`consensus_agent.agent_node.AgentNode.report` (one dict). A
:class:`ReportSink` sends that dict to two places:

* ``write()``: the JSON report file (parameter ``report``, ``<out>/reports/<agent>.json`` under the
  launcher), when the node ends or fails; a file that cannot be written is a warning, not a failure;
* ``publish()``: one ``diagnostic_msgs/DiagnosticArray`` with one ``DiagnosticStatus`` on
  ``<ns>/diagnostics`` (:data:`consensus_core.wire.DIAGNOSTICS_TOPIC`, reliable, transient local, depth
  1), every :data:`consensus_core.diagnostics.DIAGNOSTICS_PERIOD` s, at the last sample and on a
  failure, so the recorder puts the newest counters in the bag. Level, message and key/values come
  from :mod:`consensus_core.diagnostics`.
"""

from __future__ import annotations

from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from consensus_core import diagnostics, wire
from consensus_core.jsonio import write_json

from . import qos

__all__ = ["ReportSink"]


class ReportSink:
    """The report file and the diagnostics publisher of one agent node.

    Parameters
    ----------
    node
        The agent node (its publisher, timer, clock and logger).
    agent
        The agent's name: the status's ``hardware_id`` and the header's ``frame_id``; the status is
        named ``<namespace>/<agent>``.
    path
        The report file, or None (no file).
    report
        Returns the node's counters (:meth:`~consensus_agent.agent_node.AgentNode.report`).
    """

    def __init__(self, node: Node, *, agent: str, path: str | None, report: Callable[[], dict]) -> None:
        self._node, self._agent, self._path, self._report = node, agent, path, report
        self._status_name = f"{node.get_namespace().rstrip('/')}/{agent}"
        self._pub = node.create_publisher(DiagnosticArray, wire.DIAGNOSTICS_TOPIC, qos.diagnostics_qos())
        self._timer = node.create_timer(diagnostics.DIAGNOSTICS_PERIOD, self.publish)

    def publish(self) -> None:
        """The counters as one DiagnosticStatus on ``diagnostics``."""
        rep = self._report()
        status = DiagnosticStatus(level=bytes([diagnostics.report_level(rep)]), name=self._status_name,
                                  message=diagnostics.report_message(rep), hardware_id=self._agent,
                                  values=[KeyValue(key=k, value=v) for k, v in diagnostics.report_values(rep)])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.header.frame_id = self._agent
        self._pub.publish(msg)

    def write(self) -> None:
        """The counters to the report file (nothing without one; a warning if it cannot be written)."""
        if self._path is None:
            return
        try:
            write_json(self._path, self._report())
        except OSError as exc:
            self._node.get_logger().warning(f"cannot write the report {self._path}: {exc.strerror or exc}")
