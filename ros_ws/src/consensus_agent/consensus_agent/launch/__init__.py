"""ROS-free process management for experiment launches (no rclpy import, like the ``launch`` core).

:class:`ProcessSpec` says what to start, :class:`ProcessManager` starts each spec as its own OS
process (own session, own log file), watches for early exits, and stops everything with
SIGINT -> SIGTERM -> SIGKILL deadlines; :class:`ProcessResult` says how each one ended.
``scripts/launch.py`` builds the specs of an experiment and adds the thin rclpy monitor.
"""

from .errors import LaunchError, ProcessStartError
from .logs import tail
from .manager import DEFAULT_SIGINT_TIMEOUT, DEFAULT_SIGKILL_TIMEOUT, DEFAULT_SIGTERM_TIMEOUT, ProcessManager
from .procfs import group_alive, group_members, pid_alive
from .spec import Ending, ProcessResult, ProcessSpec, describe_returncode

__all__ = [
    "DEFAULT_SIGINT_TIMEOUT",
    "DEFAULT_SIGKILL_TIMEOUT",
    "DEFAULT_SIGTERM_TIMEOUT",
    "Ending",
    "LaunchError",
    "ProcessManager",
    "ProcessResult",
    "ProcessSpec",
    "ProcessStartError",
    "describe_returncode",
    "group_alive",
    "group_members",
    "pid_alive",
    "tail",
]
