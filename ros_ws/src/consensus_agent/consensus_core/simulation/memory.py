"""Memory a run's trajectory needs, checked before anything is allocated.

A trajectory holds one row per sample (``num_samples + 1 = floor(T / h) + 1`` rows) of every agent's
t, y, xi_hat, v, u, x, phi and two integer columns (segment, neighbours used): :func:`trajectory_bytes`.
:func:`check_trajectory_memory` compares that with the memory available now (``MemAvailable`` of
``/proc/meminfo``) and raises a :class:`~consensus_core.errors.ConfigError` naming ``simulation.T``
and ``simulation.h`` when more than :data:`MEMORY_FRACTION` of it would be needed, so ``--T 1e6`` is
one clear line instead of a process killed by the out-of-memory killer. The bag reader bounds what it
keeps of a recording by the same rule (:func:`rows_that_fit`): a sample number whose trajectory would not
fit is left out, not allocated for.

"Available" is the smaller of ``MemAvailable`` and, for a process under an address-space limit
(``ulimit -v``, ``prlimit --as``), what that limit still leaves: such a process fails with MemoryError
long before the machine runs out.
"""

from __future__ import annotations

import resource

from ..errors import ConfigError

__all__ = ["MEMORY_FRACTION", "trajectory_bytes", "available_bytes", "check_trajectory_memory", "rows_that_fit"]

#: The share of the available memory one trajectory may take.
MEMORY_FRACTION = 0.5


def trajectory_bytes(design) -> int:
    """Bytes of a full trajectory of ``design`` (float64 and int64 arrays, one row per sample)."""
    cfg = design.config
    rows = cfg.simulation.num_samples + 1
    p = design.p
    per_row = 1 + design.N * (p + design.xi_len + p + 2)                   # t; y, xi_hat, v, segment + used
    per_row += sum(a.n_x + a.q + a.lin.m for a in design.agents)            # x, phi, u
    return 8 * rows * per_row


def _proc_kib(path: str, key: str) -> int | None:
    """The ``key:`` line of a /proc file in bytes (the value is in kB), or None."""
    try:
        with open(path) as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def available_bytes() -> int | None:
    """Bytes this process can still allocate: ``MemAvailable`` of ``/proc/meminfo``, or less under an
    address-space limit (RLIMIT_AS minus the process's ``VmSize``); None where neither can be read."""
    avail = _proc_kib("/proc/meminfo", "MemAvailable")
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        used = _proc_kib("/proc/self/status", "VmSize")
        room = max(0, soft - (used or 0))
        avail = room if avail is None else min(avail, room)
    return avail


def rows_that_fit(row_bytes: int, *, available: int | None = None) -> int | None:
    """How many rows of ``row_bytes`` bytes each fit in MEMORY_FRACTION of the available memory
    (``available`` bytes; default :func:`available_bytes`); None when the available memory is unknown."""
    avail = available_bytes() if available is None else available
    if avail is None:
        return None
    return int(MEMORY_FRACTION * avail) // max(1, int(row_bytes))


def check_trajectory_memory(design, *, what: str = "the trajectory", available: int | None = None) -> int:
    """Raise ConfigError if ``what`` (a full trajectory of ``design``) would need more than
    MEMORY_FRACTION of the available memory (``available`` bytes; default :func:`available_bytes`).
    Returns the bytes needed."""
    need = trajectory_bytes(design)
    avail = available_bytes() if available is None else available
    if avail is not None and need > MEMORY_FRACTION * avail:
        sim = design.config.simulation
        raise ConfigError(
            f"{what} would need {need / 2**30:.2f} GiB for {sim.num_samples + 1} samples (T / h = {sim.T:g} / "
            f"{sim.h:g}) of {design.N} agents, more than {MEMORY_FRACTION:.0%} of the {avail / 2**30:.2f} GiB "
            f"available; shorten simulation.T or lengthen simulation.h",
            source=design.config.source, key="simulation.T")
    return need
