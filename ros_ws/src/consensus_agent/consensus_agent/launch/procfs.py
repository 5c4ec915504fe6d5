"""Liveness of processes and process groups, zombies counted as dead (Linux ``/proc``, POSIX fallback).

A zombie has exited; it only waits for its parent (or, once orphaned, PID 1) to reap it. In some
containers PID 1 never reaps, so ``os.kill(pid, 0)`` alone would report orphans that exited long ago
as alive forever.
"""

from __future__ import annotations

import os

__all__ = ["pid_alive", "group_members", "group_alive"]

_PROC = "/proc"


def _stat_fields(pid: int | str) -> list[str] | None:
    """Fields of ``/proc/<pid>/stat`` after the command name: [state, ppid, pgrp, ...]; None if gone."""
    try:
        with open(f"{_PROC}/{pid}/stat", "rb") as fh:
            data = fh.read()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    except OSError:
        return None
    # comm may hold spaces and parentheses: it ends at the LAST ')'
    end = data.rfind(b")")
    if end < 0:
        return None
    return data[end + 2:].decode("ascii", "replace").split()


def pid_alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, owned by someone else
    if os.path.isdir(_PROC):
        fields = _stat_fields(pid)
        if fields is None:
            return False
        return fields[0] not in ("Z", "X")
    return True


def group_members(pgid: int) -> list[int]:
    """PIDs of the live (non-zombie) processes of process group ``pgid``."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return []
    except PermissionError:
        pass
    if not os.path.isdir(_PROC):
        return [pgid]  # something is there; without /proc we cannot say what
    out = []
    for entry in os.listdir(_PROC):
        if not entry.isdigit():
            continue
        fields = _stat_fields(entry)
        if fields is None or len(fields) < 3:
            continue
        if fields[0] in ("Z", "X"):
            continue
        if int(fields[2]) == pgid:
            out.append(int(entry))
    return sorted(out)


def group_alive(pgid: int) -> bool:
    """True while any live process remains in group ``pgid``."""
    return bool(group_members(pgid))
