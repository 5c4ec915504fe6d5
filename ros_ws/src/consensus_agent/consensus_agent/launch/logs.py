"""Per-process log files: the header line and the tail shown when a process fails."""

from __future__ import annotations

import os
import shlex
from pathlib import Path
from typing import Mapping, Sequence

__all__ = ["log_header", "tail"]


def log_header(argv: Sequence[str], env_overrides: Mapping[str, str]) -> str:
    """The first line of a log: the command as a shell would run it (environment overrides first)."""
    env = " ".join(f"{k}={shlex.quote(v)}" for k, v in sorted(env_overrides.items()))
    cmd = shlex.join(argv)
    return f"$ {env + ' ' if env else ''}{cmd}\n"


def tail(path: str | os.PathLike, lines: int = 20, *, max_bytes: int = 64 * 1024) -> list[str]:
    """The last ``lines`` lines of a text file (reads at most ``max_bytes`` from its end).

    Returns an empty list when the file does not exist or is empty. Undecodable bytes are replaced.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - max_bytes))
            data = fh.read()
    except OSError:
        return []
    text = data.decode("utf-8", "replace")
    out = text.splitlines()
    if size > max_bytes and out:
        out = out[1:]  # the first line read is probably cut
    return out[-lines:] if lines > 0 else []
