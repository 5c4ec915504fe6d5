"""Consensus metrics on sampled outputs: disagreement, decay-rate fit, time to an epsilon band.

The quantities compared with the paper's predictions:

* :func:`disagreement` is the worst pairwise output difference; under a fixed topology it decays
  like ``exp(-s t)`` with ``s`` the consensus speed of Thm 2, eq. (consensus-speed-aff)
  (the smallest non-zero ``|Re|`` of the closed-loop eigenvalues).
* :func:`squared_disagreement_mean` is the pairwise mean of ``||y_i - y_j||^2``; averaged over Monte
  Carlo runs it estimates ``E[||y_i - y_j||^2]`` of Definition (consensus-ms), whose decay rate Thm 4
  states as ``pi* mu sqrt(q1 r_hat) B^T nu lambda_min(L_cup + L_cup^T)`` (eq. switching-speed; a rate
  of a *squared* quantity; not a bound at slow switching: :mod:`consensus_core.theory.moments`).
* :func:`fit_decay_rate` turns either series into a measured exponential rate.

Array conventions follow :class:`~consensus_core.trajectory.Trajectory`: samples first, then
agents, then output channels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import MetricError

__all__ = [
    "DecayFit",
    "disagreement",
    "fit_decay_rate",
    "envelope",
    "time_to_band",
    "final_value",
    "squared_disagreement_mean",
    "MIN_FIT_POINTS",
    "AUTO_START_DECADES",
]

#: Fewest usable points :func:`fit_decay_rate` accepts.
MIN_FIT_POINTS = 10

#: The automatic fit window starts once the signal has dropped (for good) by this many decades
#: below its initial value, or by half of the decades it drops in total, whichever is smaller.
AUTO_START_DECADES = 2.0


def _as_samples_agents_channels(y: np.ndarray, name: str = "y") -> np.ndarray:
    arr = np.asarray(y, dtype=float)
    if arr.ndim == 2:
        return arr[:, :, None]
    if arr.ndim == 3:
        return arr
    raise MetricError(
        f"{name}: expected shape (num_samples+1, N) or (num_samples+1, N, p), found shape {arr.shape}"
    )


def disagreement(y: np.ndarray) -> np.ndarray:
    """Worst pairwise output difference per sample.

    ``e(t_k) = max_{i,j} ||y_i(t_k) - y_j(t_k)||_inf``, computed as ``max_i y - min_i y`` per
    channel, then the maximum over channels.

    Parameters
    ----------
    y : array_like, shape (num_samples+1, N) or (num_samples+1, N, p)
        Outputs per sample and agent (and channel).

    Returns
    -------
    ndarray, shape (num_samples+1,)
        Disagreement, same units as y. NaN entries propagate (a sample with a missing agent is NaN).
    """
    arr = _as_samples_agents_channels(y)
    if arr.shape[1] == 0:
        raise MetricError(f"y: expected at least one agent, found shape {arr.shape}")
    spread = arr.max(axis=1) - arr.min(axis=1)  # (num_samples+1, p)
    return spread.max(axis=1)


@dataclass(frozen=True)
class DecayFit:
    """Least-squares fit ``log e(t) = intercept - rate * t`` over ``[t_start, t_end]``.

    Attributes
    ----------
    rate : float
        Decay rate [1/s]; positive means decaying.
    intercept : float
        ``c`` in ``log e = c - rate t`` (natural log of e's units).
    t_start, t_end : float
        Time window actually used [s] (first and last point that entered the fit).
    n_points : int
        Number of points that entered the fit.
    r_squared : float
        Coefficient of determination of the fit in log space (1 for an exact exponential).
    """

    rate: float
    intercept: float
    t_start: float
    t_end: float
    n_points: int
    r_squared: float

    def predict(self, t: np.ndarray | float) -> np.ndarray:
        """The fitted exponential ``exp(intercept - rate t)``."""
        return np.exp(self.intercept - self.rate * np.asarray(t, dtype=float))


def _stays_below_index(e: np.ndarray, level: float) -> int | None:
    """First index after which every finite entry is <= level (None when the last entry is above)."""
    above = np.flatnonzero(e > level)
    if above.size == 0:
        return 0
    last = int(above[-1])
    return None if last == e.size - 1 else last + 1


def _auto_window(t: np.ndarray, e: np.ndarray, floor: float) -> tuple[float, float]:
    usable = np.flatnonzero(np.isfinite(e) & (e > floor))
    if usable.size == 0:
        raise MetricError(
            f"fit_decay_rate: expected at least {MIN_FIT_POINTS} points with e > floor={floor:g}, found 0"
        )
    e0 = float(e[usable[0]])
    # End: the first sample at or below 10*floor (the numerical floor is near), else the last sample.
    near_floor = np.flatnonzero(np.isfinite(e) & (e <= 10.0 * floor))
    near_floor = near_floor[near_floor > usable[0]]
    i_end = int(near_floor[0]) if near_floor.size else int(usable[-1])
    seg = e[usable[0] : i_end + 1]
    finite = seg[np.isfinite(seg) & (seg > floor)]
    total_decades = float(np.log10(e0 / finite.min())) if finite.size else 0.0
    decades = min(AUTO_START_DECADES, 0.5 * total_decades)
    level = e0 * 10.0 ** (-decades)
    # Start: the first sample after which the signal stays below `level` (robust to oscillation).
    masked = np.where(np.isfinite(e), e, -np.inf)[: i_end + 1]
    j = _stays_below_index(masked, level)
    i_start = usable[0] if j is None else max(int(usable[0]), j)
    return float(t[i_start]), float(t[i_end])


def fit_decay_rate(
    t: np.ndarray,
    e: np.ndarray,
    *,
    t_start: float | None = None,
    t_end: float | None = None,
    floor: float = 1e-11,
) -> DecayFit:
    """Fit an exponential decay rate to a positive signal (a disagreement series).

    Least squares of ``log e(t_k) = c - rate t_k`` over the samples with
    ``t_start <= t_k <= t_end``, dropping samples with ``e <= floor`` (at the numerical floor the
    logarithm measures round-off, not dynamics) and non-finite samples.

    Automatic window (when ``t_start`` / ``t_end`` are not given):

    * ``t_end`` is the first sample (after the first usable one) at which ``e <= 10*floor``, or the
      last sample when the signal never gets that close to the floor;
    * ``t_start`` is the first sample after which ``e`` stays below ``e0 * 10**(-d)``, where ``e0`` is
      the first usable value and ``d = min(AUTO_START_DECADES, D/2)`` with ``D`` the decades the
      signal drops between ``e0`` and its smallest usable value up to ``t_end``. So a long run is
      fitted on its tail after a 1e-2 drop (fast modes have died out and the slowest mode, the
      consensus speed, dominates); a short run on the later half (in log scale) of its decay.

    Parameters
    ----------
    t : array_like, shape (num_samples+1,)
        Sample times [s], increasing.
    e : array_like, shape (num_samples+1,)
        Signal, e.g. :func:`disagreement` of the outputs.
    t_start, t_end : float, optional
        Explicit window [s]; either may be given alone (the other is then chosen automatically).
    floor : float
        Samples with ``e <= floor`` are dropped.

    Returns
    -------
    DecayFit

    Raises
    ------
    MetricError
        Shapes differ, or fewer than :data:`MIN_FIT_POINTS` usable samples in the window.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    if t.ndim != 1 or e.shape != t.shape:
        raise MetricError(
            f"fit_decay_rate: expected t and e of equal shape (num_samples+1,), found {t.shape} and {e.shape}"
        )
    if not floor >= 0.0:
        raise MetricError(f"fit_decay_rate: expected floor >= 0, found {floor!r}")
    if t_start is None or t_end is None:
        auto_start, auto_end = _auto_window(t, e, floor)
        t_start = auto_start if t_start is None else float(t_start)
        t_end = auto_end if t_end is None else float(t_end)
    if t_end < t_start:
        raise MetricError(f"fit_decay_rate: expected t_start <= t_end, found [{t_start}, {t_end}]")
    mask = (t >= t_start) & (t <= t_end) & np.isfinite(e) & (e > floor) & np.isfinite(t)
    n = int(mask.sum())
    if n < MIN_FIT_POINTS:
        raise MetricError(
            f"fit_decay_rate: expected at least {MIN_FIT_POINTS} usable points (e > floor={floor:g}, "
            f"finite) in [{t_start:g}, {t_end:g}] s, found {n}"
        )
    tw = t[mask]
    lw = np.log(e[mask])
    # Centre t for a well-conditioned solve, then shift the intercept back.
    tm = float(tw.mean())
    tc = tw - tm
    stt = float(tc @ tc)
    if stt == 0.0:
        raise MetricError("fit_decay_rate: all usable points have the same time; cannot fit a rate")
    slope = float(tc @ (lw - lw.mean())) / stt
    intercept_c = float(lw.mean())
    resid = lw - (intercept_c + slope * tc)
    ss_tot = float(((lw - lw.mean()) ** 2).sum())
    ss_res = float((resid**2).sum())
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0.0 else 1.0
    return DecayFit(
        rate=-slope,
        intercept=intercept_c - slope * tm,
        t_start=float(tw[0]),
        t_end=float(tw[-1]),
        n_points=n,
        r_squared=r2,
    )


def envelope(e: np.ndarray, window: int) -> np.ndarray:
    """Upper envelope of an oscillating decay: ``env_k = max(e_k, ..., e_{k+window-1})``, for the samples
    with a full window (shape (len(e) - window + 1,)). For a pure exponential it is ``e`` itself; for
    ``e = exp(-a t) |cos(w t + c)|`` with ``window`` h >= pi / w it follows ``exp(-a t)`` to within the factor
    ``exp(a window h)``, so :func:`fit_decay_rate` on it measures ``a`` where the log of ``e`` oscillates.
    NaN entries are ignored (an all-NaN window gives NaN).

    Raises
    ------
    MetricError
        ``window`` not an integer in 1..len(e).
    """
    e = np.asarray(e, dtype=float)
    if e.ndim != 1:
        raise MetricError(f"envelope: expected e of shape (num_samples+1,), found {e.shape}")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or not 1 <= window <= e.size:
        raise MetricError(f"envelope: expected window an integer in 1..{e.size}, found {window!r}")
    view = np.lib.stride_tricks.sliding_window_view(np.where(np.isfinite(e), e, -np.inf), int(window))
    out = view.max(axis=1)
    return np.where(np.isfinite(out), out, np.nan)


def time_to_band(t: np.ndarray, e: np.ndarray, eps: float) -> float:
    """First sample time after which ``e`` stays within ``[0, eps]``.

    Returns the sample time ``t_k`` (no interpolation between samples) such that ``e(t_j) <= eps``
    for every ``j >= k``; ``t[0]`` if the signal starts in the band; ``inf`` if the last sample is
    outside the band. Non-finite samples (e.g. a sample where an agent's message is missing) are
    ignored.

    Raises
    ------
    MetricError
        Shapes differ or ``eps`` is not positive.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    if t.ndim != 1 or e.shape != t.shape:
        raise MetricError(
            f"time_to_band: expected t and e of equal shape (num_samples+1,), found {t.shape} and {e.shape}"
        )
    if not eps > 0.0:
        raise MetricError(f"time_to_band: expected eps > 0, found {eps!r}")
    finite = np.isfinite(e)
    tf, ef = t[finite], e[finite]
    if tf.size == 0:
        return float("inf")
    j = _stays_below_index(ef, eps)
    return float("inf") if j is None else float(tf[j])


def final_value(y: np.ndarray, *, window: int = 1) -> np.ndarray:
    """Mean over agents (and over the last ``window`` samples) of the outputs.

    Parameters
    ----------
    y : array_like, shape (num_samples+1, N) or (num_samples+1, N, p)
    window : int
        Number of trailing samples averaged (>= 1).

    Returns
    -------
    ndarray, shape (p,)
        The agreement value reached (p = 1 for a 2-D input). NaNs (missing samples) are ignored.
    """
    arr = _as_samples_agents_channels(y)
    if not isinstance(window, (int, np.integer)) or window < 1 or window > arr.shape[0]:
        raise MetricError(f"final_value: expected 1 <= window <= {arr.shape[0]}, found {window!r}")
    tail = arr[-int(window) :]
    if not np.isfinite(tail).any():
        raise MetricError("final_value: the last samples contain no finite output")
    return np.nanmean(tail, axis=(0, 1))


def squared_disagreement_mean(y: np.ndarray, *, runs: bool = False) -> np.ndarray:
    """Mean over agent pairs ``i < j`` of ``||y_i - y_j||^2`` per sample.

    Computed via the exact identity ``sum_{i<j} ||y_i - y_j||^2 = N sum_i ||y_i - ybar||^2``,
    i.e. the result is ``2/(N-1) sum_i ||y_i - ybar||^2``. Averaged over Monte Carlo runs it
    estimates the mean-square disagreement of Thm 4.

    Parameters
    ----------
    y : array_like
        ``(num_samples+1, N)``, ``(num_samples+1, N, p)`` for one run; ``(M, num_samples+1, N, p)`` for M runs. A 3-D input is read
        as ``(num_samples+1, N, p)`` unless ``runs=True``, in which case it is ``(M, num_samples+1, N)``.
    runs : bool
        The leading axis indexes runs (needed only to disambiguate a 3-D input).

    Returns
    -------
    ndarray, shape (num_samples+1,) or (M, num_samples+1)
        In units of y squared. Zero for a single agent.
    """
    arr = np.asarray(y, dtype=float)
    if arr.ndim == 4 or (runs and arr.ndim == 3):
        batch = arr if arr.ndim == 4 else arr[..., None]
    elif arr.ndim in (2, 3) and not runs:
        batch = _as_samples_agents_channels(arr)[None]
    else:
        raise MetricError(
            "squared_disagreement_mean: expected shape (num_samples+1, N), (num_samples+1, N, p), (M, num_samples+1, N, p) "
            f"or (M, num_samples+1, N) with runs=True, found {arr.shape} (runs={runs})"
        )
    n = batch.shape[2]
    if n < 2:
        out = np.zeros(batch.shape[:2])
    else:
        dev = batch - batch.mean(axis=2, keepdims=True)
        out = 2.0 / (n - 1) * (dev**2).sum(axis=(2, 3))
    return out if (arr.ndim == 4 or runs) else out[0]
