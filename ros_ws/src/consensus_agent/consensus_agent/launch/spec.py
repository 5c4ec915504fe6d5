"""Typed records at the launcher's boundary: what to start (:class:`ProcessSpec`) and how it ended
(:class:`ProcessResult`)."""

from __future__ import annotations

import re
import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

__all__ = ["ProcessSpec", "ProcessResult", "Ending", "describe_returncode"]

_NAME_RE = re.compile(r"^[A-Za-z0-9_.][A-Za-z0-9_.\-]*$")


class Ending:
    """How a process ended (values of :attr:`ProcessResult.ending`)."""

    #: it exited by itself, before the launcher asked it to stop
    EXITED = "exited"
    #: it exited after SIGINT (the first, polite request)
    SIGINT = "sigint"
    #: it ignored SIGINT until the deadline and exited after SIGTERM
    SIGTERM = "sigterm"
    #: it ignored SIGINT and SIGTERM and was killed with SIGKILL
    SIGKILL = "sigkill"


@dataclass(frozen=True)
class ProcessSpec:
    """One OS process to start.

    Parameters
    ----------
    name
        Unique, file-name safe name (letters, digits, ``_ . -``); the log is ``<log_dir>/<name>.log``.
    argv
        Command line, ``argv[0]`` resolved through ``PATH`` as :class:`subprocess.Popen` does.
    env
        Variables added to (or overriding) the launcher's environment for this process.
    cwd
        Working directory; the launcher's when ``None``.
    stop_stage
        Processes are stopped stage by stage in ascending order: stage 0 first; a process that must
        see every message of the others (a recorder) gets a higher stage and is stopped last.
    exit_ok
        When True, exiting with status 0 before the launcher asks is not a failure (a one-shot
        job). Long-running nodes keep the default: any early exit is a failure.
    dump_signal
        A signal that makes the process write the stack of every thread to its log and go on (our
        nodes: SIGUSR1, through :mod:`faulthandler`). The launcher sends it to a process that ignored
        SIGINT and SIGTERM, just before SIGKILL, so a hung process leaves where it hung in its log.
        None (the default): nothing is sent (its default action could end a process that has no
        handler for it).
    """

    name: str
    argv: tuple[str, ...]
    env: Mapping[str, str] = field(default_factory=dict)
    cwd: str | None = None
    stop_stage: int = 0
    exit_ok: bool = False
    dump_signal: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise ValueError(f"ProcessSpec.name: expected letters, digits, '_', '.', '-', found {self.name!r}")
        argv = tuple(self.argv)
        if not argv or not all(isinstance(a, str) for a in argv):
            raise ValueError(f"ProcessSpec {self.name!r}: expected a non-empty sequence of strings as argv, "
                             f"found {self.argv!r}")
        object.__setattr__(self, "argv", argv)
        for k, v in dict(self.env).items():
            if not isinstance(k, str) or not isinstance(v, str):
                raise ValueError(f"ProcessSpec {self.name!r}: env must map str to str, found {k!r}: {v!r}")
        if not isinstance(self.stop_stage, int):
            raise ValueError(f"ProcessSpec {self.name!r}: stop_stage must be an int, found {self.stop_stage!r}")
        if self.dump_signal is not None and self.dump_signal not in set(signal.Signals):
            raise ValueError(f"ProcessSpec {self.name!r}: dump_signal must be a signal number or None, "
                             f"found {self.dump_signal!r}")


def describe_returncode(returncode: int | None) -> str:
    """``"status 3"``, ``"signal SIGSEGV"`` (a negative Popen return code), or ``"still running"``."""
    if returncode is None:
        return "still running"
    if returncode < 0:
        try:
            return f"signal {signal.Signals(-returncode).name}"
        except ValueError:
            return f"signal {-returncode}"
    return f"status {returncode}"


@dataclass(frozen=True)
class ProcessResult:
    """How one process ended.

    Attributes
    ----------
    name, pid
        The process' name and PID (also its process-group id: each child leads its own session).
    returncode
        :attr:`subprocess.Popen.returncode` (negative: killed by that signal).
    ending
        One of :class:`Ending`: exited by itself, or after which signal.
    early
        It exited before the launcher asked anything to stop.
    ok
        False when it failed: an early exit (unless ``exit_ok`` and status 0), a non-zero status,
        a need for SIGTERM or SIGKILL, or group members that survived SIGKILL.
    reason
        One line for humans, e.g. ``"exited early with status 3"``.
    log_path
        Its combined stdout/stderr.
    wall_time
        Seconds from start to exit.
    leftover
        PIDs of its process group still alive after the last deadline (normally empty).
    """

    name: str
    pid: int
    returncode: int | None
    ending: str
    early: bool
    ok: bool
    reason: str
    log_path: Path
    wall_time: float
    leftover: tuple[int, ...] = ()
