"""Launching experiments, ROS-free at import (no rclpy import, like the ``launch`` core).

* :mod:`.plan`: :class:`RunPlan` (what to run) and :class:`RunResult` (how it went), the effective
  configuration and the run directory.
* :mod:`.run`: :func:`run_experiment`, the one run-and-record path (multi-process or in process)
  used by ``scripts/launch.py``, ``scripts/run_example.py``, the figure scripts and the benchmark.
* :mod:`.process_run`: :class:`ProcessRun`, a multi-process run in named phases (prepare, start,
  supervise, drain the recorder, shut down, decide the exit code, summarise).
* :mod:`.record_check`: a recorded run's verdict (monitor vs bag); :mod:`.reliability`: the agents'
  end-of-run reports gathered; :mod:`.failures`: what a failed node means for the run.
* :mod:`.nodes`: which node processes, with which ``--ros-args`` and environment.
* :mod:`.console`: the launcher's progress lines, summary and failure reports.
* :mod:`.ros_monitor`: the launcher's rclpy monitor (imported only when a multi-process run starts).
* Process management: :class:`ProcessSpec` says what to start, :class:`ProcessManager` starts each
  spec as its own OS process (own session, own log file), watches for early exits, and stops
  everything with SIGINT -> SIGTERM -> SIGKILL deadlines; :class:`ProcessResult` says how each ended.
"""

from .console import Console, failure_report
from .errors import LaunchError, PlanError, ProcessStartError
from .logs import tail
from .manager import DEFAULT_SIGINT_TIMEOUT, DEFAULT_SIGKILL_TIMEOUT, DEFAULT_SIGTERM_TIMEOUT, ProcessManager
from .nodes import agent_groups, agents_per_process, child_environment, node_specs, recorder_ros_args, reserved_domain, ros_args
from .plan import (
    AGENT_MODULE,
    HOST_MODULE,
    EXIT_FAILED,
    EXIT_OK,
    EXIT_SIGINT,
    EXIT_SIGTERM,
    EXIT_TIMEOUT,
    EXIT_USAGE,
    MODES,
    MONITOR_NAME,
    RECORDER_COMPLETE,
    RECORDER_MODULE,
    STORAGES,
    TOPOLOGY_MODULE,
    NodeResult,
    RunPlan,
    RunResult,
    effective_config,
)
from .procfs import group_alive, group_members, pid_alive
from .run import run_experiment
from .spec import Ending, ProcessResult, ProcessSpec, describe_returncode

__all__ = [
    "AGENT_MODULE",
    "HOST_MODULE",
    "agent_groups",
    "agents_per_process",
    "MONITOR_NAME",
    "RECORDER_COMPLETE",
    "RECORDER_MODULE",
    "STORAGES",
    "TOPOLOGY_MODULE",
    "DEFAULT_SIGINT_TIMEOUT",
    "DEFAULT_SIGKILL_TIMEOUT",
    "DEFAULT_SIGTERM_TIMEOUT",
    "EXIT_FAILED",
    "EXIT_OK",
    "EXIT_SIGINT",
    "EXIT_SIGTERM",
    "EXIT_TIMEOUT",
    "EXIT_USAGE",
    "MODES",
    "Console",
    "Ending",
    "LaunchError",
    "NodeResult",
    "PlanError",
    "ProcessManager",
    "ProcessResult",
    "ProcessSpec",
    "ProcessStartError",
    "RunPlan",
    "RunResult",
    "child_environment",
    "describe_returncode",
    "effective_config",
    "failure_report",
    "group_alive",
    "group_members",
    "node_specs",
    "pid_alive",
    "recorder_ros_args",
    "reserved_domain",
    "ros_args",
    "run_experiment",
    "tail",
]
