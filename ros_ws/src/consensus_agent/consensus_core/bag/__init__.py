"""Recording and reading consensus runs as rosbag2 bags (rosbags only; no rclpy).

* :class:`BagRecorder` writes MCAP (default) or sqlite3 bags that are closed properly on any
  exception, KeyboardInterrupt included, and flushed periodically so a killed recorder's bag can be
  salvaged with :func:`recover_bag`.
* :func:`read_run` reads a bag back into a :class:`RecordedRun` (Trajectory, topology timeline,
  experiment description, per-agent communication statistics).
* :func:`write_trajectory_bag`: a simulated Trajectory as a bag with the runtime's topics.
* :func:`write_sidecar` / :func:`read_sidecar`: ``experiment.yaml`` inside the bag directory.
* :func:`consensus_typestore`: ROS 2 Jazzy types plus ``consensus_interfaces/msg/*``;
  :func:`message_types`: its classes for :mod:`consensus_core.wire`'s encoders.

Topic names, message types and their fields are the wire contract (:mod:`consensus_core.wire`).

The names are imported from their modules at first use, so ``from consensus_core.bag.records import
RecordedRun`` imports neither rosbags nor mcap.
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> the module of this package that defines it
_HOME = {
    "write_trajectory_bag": "export",
    "bag_namespaces": "reader", "read_run": "reader",
    "CommStats": "records", "RecordedRun": "records", "Stats": "records", "TopologySegment": "records",
    "modes_at": "records",
    "RecoveryReport": "recover", "needs_recovery": "recover", "recover_bag": "recover",
    "SIDECAR_NAME": "sidecar", "Sidecar": "sidecar", "read_sidecar": "sidecar", "write_sidecar": "sidecar",
    "consensus_typestore": "typestore", "embedded_definition": "typestore", "find_msg_dir": "typestore",
    "message_definitions": "typestore", "message_types": "typestore",
    "STORAGES": "writer", "BagRecorder": "writer",
}

__all__ = [
    "STORAGES",
    "SIDECAR_NAME",
    "BagRecorder",
    "CommStats",
    "RecordedRun",
    "RecoveryReport",
    "Sidecar",
    "Stats",
    "TopologySegment",
    "bag_namespaces",
    "consensus_typestore",
    "embedded_definition",
    "find_msg_dir",
    "message_definitions",
    "message_types",
    "modes_at",
    "needs_recovery",
    "read_run",
    "read_sidecar",
    "recover_bag",
    "write_sidecar",
    "write_trajectory_bag",
]


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{home}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
