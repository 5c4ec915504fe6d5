"""Recording and reading consensus runs as rosbag2 bags (rosbags only; no rclpy).

* :class:`BagRecorder` writes MCAP (default) or sqlite3 bags that are closed properly on any
  exception, KeyboardInterrupt included, and flushed periodically so a killed recorder's bag can be
  salvaged with :func:`recover_bag`.
* :func:`read_run` reads a bag back into a :class:`RecordedRun` (Trajectory, topology timeline,
  experiment description, per-agent communication statistics).
* :func:`write_sidecar` / :func:`read_sidecar`: ``experiment.yaml`` inside the bag directory.
* :func:`consensus_typestore`: ROS 2 Jazzy types plus ``consensus_interfaces/msg/*``.
"""

from .export import write_trajectory_bag
from .messages import agent_state_message, experiment_message, topology_message
from .reader import agent_topic, experiment_topic, read_run, topology_topic
from .records import CommStats, RecordedRun, Stats, TopologySegmentRecord, modes_at
from .recover import RecoveryReport, needs_recovery, recover_bag
from .sidecar import SIDECAR_NAME, Sidecar, read_sidecar, write_sidecar
from .typestore import (
    AGENT_STATE,
    EXPERIMENT,
    TOPOLOGY,
    consensus_typestore,
    embedded_definition,
    find_msg_dir,
    message_definitions,
)
from .writer import STORAGES, BagRecorder

__all__ = [
    "AGENT_STATE",
    "EXPERIMENT",
    "TOPOLOGY",
    "STORAGES",
    "SIDECAR_NAME",
    "BagRecorder",
    "CommStats",
    "RecordedRun",
    "RecoveryReport",
    "Sidecar",
    "Stats",
    "TopologySegmentRecord",
    "agent_topic",
    "consensus_typestore",
    "embedded_definition",
    "experiment_topic",
    "find_msg_dir",
    "message_definitions",
    "modes_at",
    "needs_recovery",
    "read_run",
    "read_sidecar",
    "recover_bag",
    "topology_topic",
    "write_sidecar",
    "write_trajectory_bag",
    "agent_state_message",
    "topology_message",
    "experiment_message",
]
