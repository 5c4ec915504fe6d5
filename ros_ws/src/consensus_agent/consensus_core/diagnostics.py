"""An agent's counters as ROS diagnostics (``diagnostic_msgs/DiagnosticStatus`` key/values), and back. ROS-free.

Every agent node publishes its report (rejected messages per sender and reason, stale-data ticks, overruns,
the failure diagnosis, ...: :meth:`consensus_agent.agent_node.AgentNode.report`) once a second, when it finishes and when it fails
as one ``DiagnosticStatus`` in a ``diagnostic_msgs/DiagnosticArray`` on ``<ns>/diagnostics``
(:data:`DIAGNOSTICS_TOPIC`). The recorder records that topic, so the counters are in the bag next to the
messages they count; ``rqt_robot_monitor`` or Foxglove show them live.

The report, a nested dict, is flattened to ``key/sub/...`` -> JSON text (:func:`report_values`);
:func:`report_from_values` undoes it exactly. The level (:func:`report_level`): ERROR with a failure
diagnosis, WARN with rejected messages, stale data, overruns, a beta warning, a lost topology manager or
samples held beyond the lockstep window (consensus_core.holding),
OK otherwise.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["DIAGNOSTICS_TOPIC", "DIAGNOSTIC_ARRAY", "OK", "WARN", "ERROR", "report_values", "report_from_values",
           "report_level", "report_message", "DIAGNOSTICS_PERIOD"]

from .wire import DIAGNOSTIC_ARRAY, DIAGNOSTICS_TOPIC

#: wall seconds between two publications of an agent's diagnostics (and one more when it ends)
DIAGNOSTICS_PERIOD = 1.0
OK, WARN, ERROR = 0, 1, 2          # DiagnosticStatus.OK / WARN / ERROR


def report_values(report: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``report`` flattened: nested dict keys joined by ``/`` (a ``/`` inside a key is not allowed), leaves as
    JSON text (non-finite floats as ``null``)."""
    out: list[tuple[str, str]] = []

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, Mapping) and value:
            for k, v in value.items():
                k = str(k)
                if "/" in k:
                    raise ValueError(f"report key {k!r} contains '/'")
                walk(f"{prefix}/{k}" if prefix else k, v)
        else:
            out.append((prefix, json.dumps(_finite(value), sort_keys=True)))

    walk("", dict(report))
    return out


def report_from_values(values: Iterable[tuple[str, str]]) -> dict[str, Any]:
    """The report of :func:`report_values` back (an empty nested dict comes back as ``{}``)."""
    out: dict[str, Any] = {}
    for key, text in values:
        *parents, leaf = key.split("/")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = json.loads(text)
    return out


def report_level(report: Mapping[str, Any]) -> int:
    """ERROR (a failure diagnosis), WARN (rejections, stale data, overruns, beta warning, lost manager, samples
    held beyond the lockstep window), or OK."""
    if report.get("failure"):
        return ERROR
    if (report.get("rejected") or report.get("stale_uses") or report.get("overruns") or report.get("beta_warning")
            or report.get("topology_lost") or report.get("topology_rejected") or report.get("topology_foreign")
            or report.get("held")):
        return WARN
    return OK


def report_message(report: Mapping[str, Any]) -> str:
    """One line for the status' ``message``."""
    if report.get("failure"):
        return str(report["failure"])
    parts = [f"sample {report.get('sample', -1)}" + (" (done)" if report.get("done") else "")]
    rejected = sum(n for by in (report.get("rejected") or {}).values() for n in by.values())
    if rejected:
        parts.append(f"{rejected} messages rejected")
    stale = sum((report.get("stale_uses") or {}).values())
    if stale:
        parts.append(f"{stale} ticks with stale data")
    if report.get("overruns"):
        parts.append(f"{report['overruns']} late ticks")
    if report.get("topology_lost"):
        parts.append("topology manager gone")
    if report.get("beta_warning"):
        parts.append("beta warning")
    return "; ".join(parts)


def _finite(value: Any) -> Any:
    if isinstance(value, float) and value != value or value in (float("inf"), float("-inf")):
        return None
    return value
