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
"""

from .export import write_trajectory_bag
from .reader import bag_namespaces, read_run
from .records import CommStats, RecordedRun, Stats, TopologySegmentRecord, modes_at
from .recover import RecoveryReport, needs_recovery, recover_bag
from .sidecar import SIDECAR_NAME, Sidecar, read_sidecar, write_sidecar
from .typestore import consensus_typestore, embedded_definition, find_msg_dir, message_definitions, message_types
from .writer import STORAGES, BagRecorder

__all__ = [
    "STORAGES",
    "SIDECAR_NAME",
    "BagRecorder",
    "CommStats",
    "RecordedRun",
    "RecoveryReport",
    "Sidecar",
    "Stats",
    "TopologySegmentRecord",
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
