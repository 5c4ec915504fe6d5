"""The launcher's terminal output: banner and progress lines (``quiet`` hides them), the summary,
errors on stderr, and the report of a failed node with its log tail. ROS-free."""

from __future__ import annotations

import sys
import time
from typing import TextIO

from .logs import tail
from .spec import ProcessResult

__all__ = ["Console", "failure_report"]


class Console:
    """Where a run writes its lines.

    Parameters
    ----------
    quiet
        No banner and no progress lines (summary and errors are still written).
    prefix
        Put before every line (e.g. ``"[mu=0.1]   "`` when a program runs several experiments).
    stdout, stderr
        Streams (default: ``sys.stdout`` / ``sys.stderr`` at the time of writing).
    """

    def __init__(self, quiet: bool = False, *, prefix: str = "", stdout: TextIO | None = None,
                 stderr: TextIO | None = None) -> None:
        self.quiet = quiet
        self.prefix = prefix
        self._stdout = stdout
        self._stderr = stderr
        self.tty = bool(getattr(self.stdout, "isatty", lambda: False)()) and not prefix
        self._last_line = 0.0
        self._open = False

    @property
    def stdout(self) -> TextIO:
        return self._stdout if self._stdout is not None else sys.stdout

    @property
    def stderr(self) -> TextIO:
        return self._stderr if self._stderr is not None else sys.stderr

    def _lines(self, text: str) -> str:
        if not self.prefix:
            return text
        return "\n".join(self.prefix + ln for ln in text.split("\n"))

    def info(self, text: str) -> None:
        if not self.quiet:
            self._end_progress()
            print(self._lines(text), file=self.stdout, flush=True)

    def always(self, text: str) -> None:
        self._end_progress()
        print(self._lines(text), file=self.stdout, flush=True)

    def error(self, text: str) -> None:
        self._end_progress()
        print(self._lines(text), file=self.stderr, flush=True)

    def progress(self, text: str, *, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if self.tty:
            if force or now - self._last_line >= 0.2:
                print("\r\033[K" + text, end="", file=self.stdout, flush=True)
                self._open = True
                self._last_line = now
        elif force or now - self._last_line >= 5.0:
            print(self._lines(text), file=self.stdout, flush=True)
            self._last_line = now

    def _end_progress(self) -> None:
        if self._open:
            print(file=self.stdout, flush=True)
            self._open = False


def failure_report(r: ProcessResult, lines: int = 20, prefix: str = "") -> str:
    """``launch: node 'agent3' failed: exited early with status 3 (log: ...)`` and the log's tail."""
    body = "\n".join("    | " + ln for ln in tail(r.log_path, lines)) or "    | (empty log)"
    return f"launch: {prefix}node {r.name!r} failed: {r.reason} (log: {r.log_path}); last lines:\n{body}"
