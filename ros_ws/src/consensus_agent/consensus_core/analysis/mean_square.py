"""Monte Carlo estimate of the mean-square disagreement rate of a switching network (batch engine),
with a bootstrap spread over the realisations, next to Thm 4's stated rate."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .metrics import fit_decay_rate, squared_disagreement_mean

if TYPE_CHECKING:  # pragma: no cover
    from ..design.network_design import NetworkDesign

__all__ = ["mean_square_estimate"]


def mean_square_estimate(design: NetworkDesign, runs: int, *, boot: int = 400, boot_seed: int = 0) -> dict[str, Any]:
    """Mean over ``runs`` Markov realisations (seeds ``simulation.seed + m``) of the pairwise mean
    squared disagreement, its fitted decay rate [1/s] and the bootstrap sd of that rate (``boot``
    resamples of the realisations, same fit window).

    Returns plain data: ``runs``, ``wall_time_s``, ``measured_ms_rate``,
    ``measured_ms_rate_bootstrap_sd``, ``fit_window``, ``fit_r_squared``, ``predicted_ms_rate_thm4``,
    ``ms_disagreement_initial``, ``ms_disagreement_final``.
    """
    from ..simulation.batch import simulate_batch  # noqa: PLC0415 (numba start-up only when used)

    sim = design.config.simulation
    t0 = time.perf_counter()
    batch = simulate_batch(design, runs=runs, seeds=[sim.seed + m for m in range(runs)])
    wall = time.perf_counter() - t0
    sq = squared_disagreement_mean(batch.y)  # (M, K+1)
    mean = sq.mean(axis=0)
    fit = fit_decay_rate(batch.t, mean)
    rng = np.random.default_rng(boot_seed)
    rates = []
    for _ in range(boot):
        sample = sq[rng.integers(0, runs, runs)].mean(axis=0)
        rates.append(fit_decay_rate(batch.t, sample, t_start=fit.t_start, t_end=fit.t_end).rate)
    return {
        "runs": runs, "wall_time_s": wall, "measured_ms_rate": fit.rate,
        "measured_ms_rate_bootstrap_sd": float(np.std(rates, ddof=1)) if len(rates) > 1 else None,
        "fit_window": [fit.t_start, fit.t_end], "fit_r_squared": fit.r_squared,
        "predicted_ms_rate_thm4": design.predictions.get("predicted_ms_rate_thm4"),
        "ms_disagreement_initial": float(mean[0]), "ms_disagreement_final": float(mean[-1]),
    }
