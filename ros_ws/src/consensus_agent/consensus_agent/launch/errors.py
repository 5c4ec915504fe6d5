"""Named errors of the process launcher (ROS-free)."""

from __future__ import annotations

__all__ = ["LaunchError", "PlanError", "ProcessStartError", "RecordedRunError"]


class LaunchError(RuntimeError):
    """Base class of every error :mod:`consensus_agent.launch` raises on purpose."""


class PlanError(LaunchError, ValueError):
    """Bad input to a run (option, configuration file, override): exit status 2 with this one line."""


class ProcessStartError(LaunchError):
    """A child process could not be started (e.g. the executable does not exist).

    Parameters
    ----------
    name
        The process' name (its :attr:`ProcessSpec.name`).
    message
        What went wrong.
    """

    def __init__(self, name: str, message: str) -> None:
        self.name = name
        super().__init__(f"cannot start {name!r}: {message}")


class RecordedRunError(LaunchError):
    """A recorded run (:func:`consensus_agent.launch.recorded.run_distributed`) failed after its retries,
    produced an incomplete bag, had bad input, or was interrupted."""
