"""Start named child processes, watch them, and stop them with SIGINT -> SIGTERM -> SIGKILL.

ROS-free (no rclpy import), in the spirit of the ``launch`` core that ``launch_ros`` adapts. Each
child leads its own session (``start_new_session=True``), so a terminal's Ctrl-C reaches only the
launcher, which forwards it, and every signal goes to the child's whole process group (a child's own
children included). A process counts as stopped once it has been reaped *and* its group holds no live
process any more. On Linux every child also gets ``PR_SET_PDEATHSIG`` = SIGKILL (:func:`die_with_parent`):
a launcher killed with SIGKILL, which can run no clean-up, takes its children with it, so no node of
its run outlives it on the domain it held.

Example
-------
>>> pm = ProcessManager("run/logs")                                   # doctest: +SKIP
>>> pm.start(ProcessSpec("talker", ("python", "-m", "talker")))      # doctest: +SKIP
>>> ...; failed = [r for r in pm.poll() if not r.ok]                  # doctest: +SKIP
>>> results = pm.shutdown()                                           # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping

from .errors import LaunchError, ProcessStartError
from .logs import log_header, tail
from .procfs import group_members
from .spec import Ending, ProcessResult, ProcessSpec, describe_returncode

__all__ = ["ProcessManager", "DEFAULT_SIGINT_TIMEOUT", "DEFAULT_SIGTERM_TIMEOUT", "DEFAULT_SIGKILL_TIMEOUT",
           "die_with_parent"]

_PR_SET_PDEATHSIG = 1    # <linux/prctl.h>


def _find_prctl():
    """libc's ``prctl``, resolved in the parent (the forked child must not load libraries), or None."""
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):   # pragma: no cover - not Linux
        return None


_PRCTL = _find_prctl()


def die_with_parent(parent_pid: int) -> None:
    """In a child between fork and exec: have the kernel SIGKILL it when its parent (thread) dies.

    ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` through ctypes (the setting survives exec of a non-setuid
    program, so the Python the child runs keeps it). If the parent died before the call, the child
    exits at once. No-op where prctl does not exist (not Linux).
    """
    if _PRCTL is None:                  # pragma: no cover - not Linux
        return
    _PRCTL(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:      # the parent is already gone: the signal would never come
        os._exit(1)

#: seconds a process gets to exit after SIGINT before SIGTERM is sent
DEFAULT_SIGINT_TIMEOUT = 10.0
#: seconds after SIGTERM before SIGKILL
DEFAULT_SIGTERM_TIMEOUT = 5.0
#: seconds after SIGKILL before the launcher gives up on a process group (reports leftovers)
DEFAULT_SIGKILL_TIMEOUT = 5.0
#: seconds between a hung process's stack-dump signal (ProcessSpec.dump_signal) and its SIGKILL
STACK_DUMP_WAIT = 0.5

_ORDER = {None: 0, signal.SIGINT: 1, signal.SIGTERM: 2, signal.SIGKILL: 3}
_ENDING = {None: Ending.EXITED, signal.SIGINT: Ending.SIGINT, signal.SIGTERM: Ending.SIGTERM,
           signal.SIGKILL: Ending.SIGKILL}


@dataclass
class _Child:
    spec: ProcessSpec
    popen: subprocess.Popen
    log_path: Path
    started: float
    ended: float | None = None
    returncode: int | None = None
    early: bool = False
    signal_at_exit: int | None = None     # the last signal sent before the leader exited
    strongest_signal: int | None = None   # the strongest signal the group needed
    group_empty: bool = False
    leftover: tuple[int, ...] = ()
    reported: bool = False
    signalled: list[tuple[int, float]] = field(default_factory=list)
    stacks_dumped: bool = False           # spec.dump_signal was sent before SIGKILL

    @property
    def pid(self) -> int:
        return self.popen.pid

    def reap(self, now: float, shutting_down: bool) -> bool:
        """Collect the leader's exit status; True when it has exited (now or before)."""
        if self.returncode is not None:
            return True
        rc = self.popen.poll()
        if rc is None:
            return False
        self.returncode = rc
        self.ended = now
        self.signal_at_exit = self.signalled[-1][0] if self.signalled else None
        self.early = not shutting_down
        return True

    def finished(self, now: float, shutting_down: bool) -> bool:
        """Reaped and no live process left in its group."""
        if not self.reap(now, shutting_down):
            return False
        if not self.group_empty:
            self.group_empty = not group_members(self.pid)
        return self.group_empty

    def send(self, sig: int, now: float) -> None:
        try:
            os.killpg(self.pid, sig)
        except ProcessLookupError:
            return
        except PermissionError:  # pragma: no cover - not our process any more
            return
        self.signalled.append((sig, now))
        if _ORDER[sig] > _ORDER[self.strongest_signal]:
            self.strongest_signal = sig


class ProcessManager:
    """Owns a set of named child processes, each with a log file, and stops them with escalation.

    Parameters
    ----------
    log_dir
        Directory for the per-process logs ``<name>.log`` (stdout and stderr combined); created.
    sigint_timeout, sigterm_timeout, sigkill_timeout
        Deadlines [s] of the three shutdown steps.
    env
        Base environment of every child (default: the launcher's ``os.environ`` when it starts it).
    poll_interval
        Seconds between checks while waiting for processes to exit.

    The manager is a context manager: leaving the ``with`` block stops whatever still runs.
    """

    def __init__(self, log_dir: str | os.PathLike, *, sigint_timeout: float = DEFAULT_SIGINT_TIMEOUT,
                 sigterm_timeout: float = DEFAULT_SIGTERM_TIMEOUT,
                 sigkill_timeout: float = DEFAULT_SIGKILL_TIMEOUT,
                 env: Mapping[str, str] | None = None, poll_interval: float = 0.02) -> None:
        for name, value in (("sigint_timeout", sigint_timeout), ("sigterm_timeout", sigterm_timeout),
                            ("sigkill_timeout", sigkill_timeout), ("poll_interval", poll_interval)):
            if not value >= 0:
                raise ValueError(f"{name}: expected a number >= 0, found {value!r}")
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.sigint_timeout = float(sigint_timeout)
        self.sigterm_timeout = float(sigterm_timeout)
        self.sigkill_timeout = float(sigkill_timeout)
        self.poll_interval = float(poll_interval)
        self._env = dict(env) if env is not None else None
        self._children: dict[str, _Child] = {}
        self._shutting_down = False
        self._hurry = False

    # ------------------------------------------------------------------ starting
    def start(self, spec: ProcessSpec) -> int:
        """Start one process; returns its PID (= its process-group id).

        Raises
        ------
        LaunchError
            A process of that name was already started, or the manager is shutting down.
        ProcessStartError
            The executable cannot be run (the log file says so too).
        """
        if spec.name in self._children:
            raise LaunchError(f"a process named {spec.name!r} was already started")
        if self._shutting_down:
            raise LaunchError(f"cannot start {spec.name!r}: the manager is shutting down")
        env = dict(os.environ if self._env is None else self._env)
        env.update(spec.env)
        log_path = self.log_dir / f"{spec.name}.log"
        with open(log_path, "wb") as log:
            log.write(log_header(spec.argv, spec.env).encode())
            log.flush()
            try:
                parent = os.getpid()
                popen = subprocess.Popen(spec.argv, stdin=subprocess.DEVNULL, stdout=log,
                                         stderr=subprocess.STDOUT, env=env, cwd=spec.cwd,
                                         start_new_session=True, close_fds=True,
                                         preexec_fn=lambda: die_with_parent(parent))
            except OSError as exc:
                log.write(f"launcher: cannot start: {exc}\n".encode())
                raise ProcessStartError(spec.name, f"{spec.argv[0]}: {exc.strerror or exc}") from None
        self._children[spec.name] = _Child(spec=spec, popen=popen, log_path=log_path, started=time.monotonic())
        return popen.pid

    def restart(self, spec: ProcessSpec) -> int:
        """Start ``spec`` again under its name, once the process of that name has exited; returns the new PID.

        The ended process stays among the results as ``<name>.<n>`` (n = 1, 2, ...), its log moved to
        ``<name>.<n>.log``; the new one logs to ``<name>.log``.

        Raises
        ------
        LaunchError
            No process of that name, it still runs, or the manager is shutting down.
        """
        old = self._child(spec.name)
        if not old.reap(time.monotonic(), self._shutting_down):
            raise LaunchError(f"cannot restart {spec.name!r}: it is still running")
        if self._shutting_down:
            raise LaunchError(f"cannot restart {spec.name!r}: the manager is shutting down")
        n = 1
        while f"{spec.name}.{n}" in self._children:
            n += 1
        kept = f"{spec.name}.{n}"
        moved = self.log_dir / f"{kept}.log"
        with contextlib.suppress(OSError):
            os.replace(old.log_path, moved)
            old.log_path = moved
        old.spec = dataclasses.replace(old.spec, name=kept)
        old.reported = True
        del self._children[spec.name]
        self._children[kept] = old
        return self.start(spec)

    def start_all(self, specs: Iterable[ProcessSpec]) -> None:
        """Start several processes in order (stops nothing if one fails: call :meth:`shutdown`)."""
        for spec in specs:
            self.start(spec)

    # ------------------------------------------------------------------ watching
    @property
    def names(self) -> list[str]:
        """Names of every started process, in start order."""
        return list(self._children)

    def pid(self, name: str) -> int:
        return self._child(name).pid

    def spec(self, name: str) -> ProcessSpec:
        """What process ``name`` was started with."""
        return self._child(name).spec

    def log_path(self, name: str) -> Path:
        return self._child(name).log_path

    def running(self) -> list[str]:
        """Names of the processes whose main process has not exited yet."""
        now = time.monotonic()
        return [n for n, c in self._children.items() if not c.reap(now, self._shutting_down)]

    def poll(self) -> list[ProcessResult]:
        """Reap what exited; returns the results of the processes that ended since the last call."""
        now = time.monotonic()
        out = []
        for c in self._children.values():
            if c.reap(now, self._shutting_down) and not c.reported:
                c.reported = True
                out.append(self._result(c))
        return out

    def failures(self) -> list[ProcessResult]:
        """Results of the processes that failed so far (ended ones only; see :attr:`ProcessResult.ok`)."""
        now = time.monotonic()
        return [r for c in self._children.values() if c.reap(now, self._shutting_down)
                for r in [self._result(c)] if not r.ok]

    def results(self) -> list[ProcessResult]:
        """One result per started process, in start order (``returncode`` None: still running)."""
        now = time.monotonic()
        for c in self._children.values():
            c.reap(now, self._shutting_down)
        return [self._result(c) for c in self._children.values()]

    def result(self, name: str) -> ProcessResult:
        c = self._child(name)
        c.reap(time.monotonic(), self._shutting_down)
        return self._result(c)

    def tail(self, name: str, lines: int = 20) -> list[str]:
        """The last lines of a process' log."""
        return tail(self._child(name).log_path, lines)

    def wait_any(self, timeout: float) -> list[ProcessResult]:
        """Wait up to ``timeout`` s until some process ends; returns the newly ended (maybe none)."""
        deadline = time.monotonic() + timeout
        while True:
            ended = self.poll()
            if ended or time.monotonic() >= deadline or not self.running():
                return ended
            time.sleep(min(self.poll_interval, max(0.0, deadline - time.monotonic())))

    # ------------------------------------------------------------------ stopping
    @property
    def shutting_down(self) -> bool:
        return self._shutting_down

    def hurry(self) -> None:
        """Cut the current shutdown wait short: the next signal goes out at once.

        Safe to call from a signal handler (it only sets a flag); e.g. on a second Ctrl-C.
        """
        self._hurry = True

    def signal(self, name: str, sig: int) -> None:
        """Send ``sig`` to the process group of ``name`` (no-op once it is gone)."""
        c = self._child(name)
        c.send(sig, time.monotonic())

    def shutdown(self, names: Iterable[str] | None = None) -> list[ProcessResult]:
        """Stop processes stage by stage (ascending ``stop_stage``) with SIGINT -> SIGTERM -> SIGKILL.

        Within a stage every live process group gets SIGINT at once; those still alive after
        ``sigint_timeout`` get SIGTERM, those still alive ``sigterm_timeout`` later get SIGKILL, and
        after ``sigkill_timeout`` more the survivors are reported in :attr:`ProcessResult.leftover`.

        Parameters
        ----------
        names
            Stop only these (default: all). Further calls may stop the rest.

        Returns
        -------
        list of ProcessResult
            Every started process, in start order.
        """
        self._shutting_down = True
        chosen = list(self._children.values()) if names is None else [self._child(n) for n in names]
        for stage in sorted({c.spec.stop_stage for c in chosen}):
            self._stop_stage([c for c in chosen if c.spec.stop_stage == stage])
        return self.results()

    def _stop_stage(self, group: list[_Child]) -> None:
        steps = ((signal.SIGINT, self.sigint_timeout), (signal.SIGTERM, self.sigterm_timeout),
                 (signal.SIGKILL, self.sigkill_timeout))
        for sig, timeout in steps:
            now = time.monotonic()
            live = [c for c in group if not c.finished(now, True)]
            if not live:
                return
            if sig == signal.SIGKILL:
                self._dump_stacks(live)
            for c in live:
                c.send(sig, now)
            self._hurry = False
            deadline = now + timeout
            while True:
                now = time.monotonic()
                live = [c for c in live if not c.finished(now, True)]
                if not live or now >= deadline or self._hurry:
                    break
                time.sleep(min(self.poll_interval, max(0.0, deadline - now)))
        now = time.monotonic()
        for c in group:
            if not c.finished(now, True):
                c.leftover = tuple(group_members(c.pid)) or ((c.pid,) if c.returncode is None else ())

    def _dump_stacks(self, live: list[_Child]) -> None:
        """Before SIGKILL: have every hung process that can (``spec.dump_signal``) write its threads' stacks
        to its log, and give the dumps up to :data:`STACK_DUMP_WAIT` s to be written."""
        dumping = [c for c in live if c.spec.dump_signal is not None]
        for c in dumping:
            try:
                os.killpg(c.pid, c.spec.dump_signal)
            except (ProcessLookupError, PermissionError):
                continue
            c.stacks_dumped = True
        if dumping:
            time.sleep(STACK_DUMP_WAIT)   # faulthandler writes at once; this covers a loaded machine

    # ------------------------------------------------------------------ records
    def _child(self, name: str) -> _Child:
        try:
            return self._children[name]
        except KeyError:
            raise LaunchError(f"no process named {name!r}; started: {list(self._children)}") from None

    def _result(self, c: _Child) -> ProcessResult:
        rc = c.returncode
        ending = _ENDING[c.signal_at_exit]
        end = c.ended if c.ended is not None else time.monotonic()
        ok, reason = _judge(c, rc, ending)
        return ProcessResult(name=c.spec.name, pid=c.pid, returncode=rc, ending=ending, early=c.early,
                             ok=ok, reason=reason, log_path=c.log_path, wall_time=end - c.started,
                             leftover=c.leftover)

    def __enter__(self) -> "ProcessManager":
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()


def _judge(c: _Child, rc: int | None, ending: str) -> tuple[bool, str]:
    """(ok, one-line reason) of a child, as described in :class:`ProcessResult`."""
    if rc is None:
        if c.leftover:
            return False, (f"survived SIGKILL (pids {', '.join(map(str, c.leftover))} still alive)")
        return True, "running"
    what = _exit_phrase(rc)
    if c.early:
        if c.spec.exit_ok and rc == 0:
            ok, reason = True, "finished with status 0"
        else:
            ok, reason = False, f"{what} early" if rc < 0 else f"exited early with status {rc}"
    elif ending == Ending.EXITED:
        ok = rc == 0
        reason = "exited with status 0 while the others were being stopped" if ok else what
    elif ending == Ending.SIGINT:
        ok = rc == 0
        reason = "stopped on SIGINT" if ok else f"{what} after SIGINT"
    elif ending == Ending.SIGTERM:
        ok = False
        reason = f"ignored SIGINT for {_fmt(c, signal.SIGINT)}; {what} after SIGTERM"
    else:
        ok = False
        reason = (f"ignored SIGINT for {_fmt(c, signal.SIGINT)} and SIGTERM for {_fmt(c, signal.SIGTERM)}; "
                  f"killed with SIGKILL")
        if c.stacks_dumped:
            reason += f" (the stacks of its threads before SIGKILL are at the end of {c.log_path})"
    # the leader exited, but its group needed more than the leader did
    if _ORDER[c.strongest_signal] > _ORDER[c.signal_at_exit] and _ORDER[c.strongest_signal] > 1:
        ok = False
        reason += f"; its process group needed {signal.Signals(c.strongest_signal).name}"
    if c.leftover:
        ok = False
        reason += f"; pids {', '.join(map(str, c.leftover))} of its group survived SIGKILL"
    return ok, reason


def _exit_phrase(rc: int) -> str:
    """``"exited with status 3"`` or ``"was killed by SIGSEGV"``."""
    if rc < 0:
        return f"was killed by {describe_returncode(rc).removeprefix('signal ')}"
    return f"exited with status {rc}"


def _fmt(c: _Child, sig: int) -> str:
    """How long the child was given after ``sig`` (until the next signal), e.g. ``"10.0 s"``."""
    times = [t for s, t in c.signalled]
    for i, (s, t) in enumerate(c.signalled):
        if s == sig and i + 1 < len(times):
            return f"{times[i + 1] - t:.1f} s"
    return "?"
