"""Independent command lines run side by side (tests of bad input: each case is its own interpreter start-up,
about 1-1.5 s of CPU, mostly imports; one after the other they left one of the two cores idle)."""

from __future__ import annotations

import subprocess
from collections.abc import Sequence


def run_side_by_side(commands: Sequence[Sequence[str]], timeout: float = 120, **popen) -> list[subprocess.CompletedProcess]:
    """``subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)`` for every command, all started
    before the first is waited for; the results in the order of ``commands``. Whatever is still running when
    this returns or raises (a timeout) is killed."""
    started: list[tuple[list[str], subprocess.Popen]] = []
    try:
        for cmd in commands:
            started.append((list(cmd), subprocess.Popen(list(cmd), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                                         text=True, **popen)))
        results = []
        for cmd, proc in started:
            stdout, stderr = proc.communicate(timeout=timeout)
            results.append(subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr))
        return results
    finally:
        for _, proc in started:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
