"""Continuous-time Markov switching signal sigma(t) (paper Section V): generator, pi, sampled paths.

The generator ``Q`` (``ell x ell``, rates in 1/s) has ``q_ij >= 0`` for ``i != j`` (rate of jumping
from mode ``i`` to mode ``j``) and rows summing to zero. Theorem 4 assumes the chain is ergodic, so
:func:`validate_generator` requires irreducibility. Modes are 0-based indices into the experiment's
graph set.

Path convention
---------------
A :class:`MarkovPath` is right-continuous: ``sigma(t) = modes[k]`` for
``switch_times[k] <= t < switch_times[k + 1]``, so at a switch time the mode is the NEW mode. The
graph in force for sample ``k`` is ``sigma(t_k)`` (see ``docs/ARCHITECTURE.md``).

Sampling algorithm (the topology manager and the centralised reference rely on it being identical)
------------------------------------------------------------------------------------------------
:func:`sample_path` is a pure function of ``(Q, horizon, initial_mode, state of rng)``. With
``rate_m = -Q[m, m]`` it draws, in this order:

1. if ``initial_mode == "stationary"``: ``u = rng.random()`` and ``sigma(0) = _inverse_cdf(pi, u)``;
2. repeat: ``hold = rng.exponential(1 / rate_m)``; ``t_next = t + hold``; stop if
   ``t_next >= horizon``; else ``u = rng.random()`` and the next mode is ``_inverse_cdf(w, u)`` over
   the candidates ``j != m`` in ascending order with weights ``w_j = Q[m, j]`` (probabilities
   ``Q[m, j] / rate_m``); the switch time is ``t_next``.

``_inverse_cdf(w, u)`` returns the first index whose normalised cumulative weight exceeds ``u``
(``searchsorted(cumsum(w) / sum(w), u, side="right")``). A one-state chain makes no draws. Because
the stop test comes before the next-mode draw, the path for a horizon ``T`` is exactly the
restriction to ``[0, T]`` of the path for any longer horizon with the same seed.

The Monte Carlo engine samples many seeds with :func:`sample_paths_from_seeds` (the same paths, the
per-mode tables computed once). :class:`FastPaths` / :func:`sample_paths_fast` draw M paths of the same
law vectorised over the runs, in another draw order: they are not the per-seed paths.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from ..errors import MarkovError
from .graphs import _transitive_closure, left_null_vector
from .segment import TopologySegment

__all__ = [
    "validate_generator",
    "stationary_distribution",
    "MarkovPath",
    "sample_path",
    "sample_path_from_seed",
    "sample_paths_from_seeds",
    "sample_paths_fast",
    "FastPaths",
    "modes_on_grid",
    "modes_on_grid_batch",
]



def _horizon(horizon) -> float:
    """``horizon`` as a float, checked finite and > 0 [s]."""
    try:
        value = float(horizon)
    except (TypeError, ValueError) as exc:
        raise MarkovError(f"expected a finite horizon > 0 s, found {horizon!r}") from exc
    if not (math.isfinite(value) and value > 0):
        raise MarkovError(f"expected a finite horizon > 0 s, found {horizon!r}")
    return value

def validate_generator(generator: ArrayLike, *, name: str = "generator") -> np.ndarray:
    """Check the rate matrix of an ergodic continuous-time Markov chain; return a float64 copy.

    Parameters
    ----------
    generator : array_like, shape (ell, ell)
        ``Q``, rates in 1/s. ``[[0.0]]`` (one mode) is the fixed-graph case and is valid.
    name : str
        How the matrix is called in error messages.

    Raises
    ------
    MarkovError
        Unless ``Q`` is a non-empty square matrix of finite reals with ``q_ij >= 0`` off the
        diagonal, ``|sum_j q_ij| <= 1e-9 * max_ij |q_ij|`` for every row, a positive exit rate
        ``-q_ii > 0`` in every row when ``ell > 1`` (no absorbing state), and irreducible (every
        mode reachable from every other through positive rates).
    """
    raw = np.asarray(generator)
    if np.iscomplexobj(raw):
        raise MarkovError(f"{name}: expected real rates, found complex dtype {raw.dtype}")
    try:
        q = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MarkovError(f"{name}: expected a numeric matrix, found dtype {raw.dtype}") from exc
    if q.ndim != 2 or q.shape[0] != q.shape[1] or q.shape[0] == 0:
        raise MarkovError(
            f"{name}: expected a non-empty square (ell, ell) matrix, found shape {q.shape}"
        )
    if not np.isfinite(q).all():
        i, j = np.argwhere(~np.isfinite(q))[0]
        raise MarkovError(f"{name}: expected finite rates, found {q[i, j]} at [{i}, {j}]")
    ell = q.shape[0]
    off = q - np.diag(np.diag(q))
    if (off < 0).any():
        i, j = np.argwhere(off < 0)[0]
        raise MarkovError(
            f"{name}: expected off-diagonal rates q_ij >= 0, found q[{i}, {j}] = {q[i, j]}"
        )
    scale = float(np.abs(q).max())
    row_sums = q.sum(axis=1)
    bad = np.flatnonzero(np.abs(row_sums) > 1e-9 * scale)
    if bad.size:
        i = bad[0]
        raise MarkovError(
            f"{name}: expected every row to sum to 0, found row {i} sums to {row_sums[i]:.6g} "
            f"(rows {bad.tolist()} fail)"
        )
    if ell > 1:
        absorbing = np.flatnonzero(~(np.diag(q) < 0))
        if absorbing.size:
            i = absorbing[0]
            raise MarkovError(
                f"{name}: expected a positive exit rate -q_ii > 0 in every state, found states "
                f"{absorbing.tolist()} absorbing (-q[{i}, {i}] = {-q[i, i]:g})"
            )
        reach = _transitive_closure(off > 0)
        for i in range(ell):
            missing = np.flatnonzero(~reach[i])
            if missing.size:
                raise MarkovError(
                    f"{name}: expected an irreducible chain (every state reachable from every "
                    f"other, Theorem 4 needs ergodicity), found states {missing.tolist()} not "
                    f"reachable from state {i}"
                )
    return q


def stationary_distribution(generator: ArrayLike) -> np.ndarray:
    """Return the stationary distribution ``pi`` (``pi Q = 0``, ``pi > 0``, ``sum(pi) = 1``).

    ``-Q`` is the Laplacian (paper convention) of the graph with adjacency ``offdiag(Q)``, so ``pi``
    is that graph's left null vector (:func:`consensus_core.graphs.left_null_vector`, SVD based).
    """
    q = validate_generator(generator)
    off = q - np.diag(np.diag(q))
    return left_null_vector(off)


def _check_times(t: np.ndarray, horizon: float) -> None:
    if not np.isfinite(t).all() or (t < 0).any() or (t > horizon).any():
        bad = t[~(np.isfinite(t) & (t >= 0) & (t <= horizon))][0]
        raise MarkovError(f"expected times in [0, horizon = {horizon:g}] s, found t = {bad!r}")


@dataclass(frozen=True, eq=False)
class MarkovPath:
    """A sampled switching signal sigma(t) on ``[0, horizon]``, right-continuous.

    Attributes
    ----------
    switch_times : ndarray of float, shape (S,)
        Segment start times [s]; ``switch_times[0] == 0.0``, strictly increasing, all ``< horizon``.
    modes : ndarray of int, shape (S,)
        Mode of each segment; consecutive modes differ (segments are maximal).
    horizon : float
        ``T`` [s], the end of the sampled interval.
    num_modes : int, optional
        ``ell``; defaults to ``max(modes) + 1``. :func:`sample_path` sets it from ``Q``.

    Arrays are copied and made read-only. Two paths compare equal iff all fields are identical.
    """

    switch_times: np.ndarray
    modes: np.ndarray
    horizon: float
    num_modes: int | None = None

    def __post_init__(self) -> None:
        t = np.array(self.switch_times, dtype=np.float64)
        m = np.array(self.modes)
        horizon = float(self.horizon)
        if not (np.isfinite(horizon) and horizon > 0):
            raise MarkovError(f"expected a finite horizon > 0 s, found {self.horizon!r}")
        if t.ndim != 1 or m.ndim != 1 or t.size == 0 or t.size != m.size:
            raise MarkovError(
                f"expected switch_times and modes 1-D of equal non-zero length, found shapes "
                f"{t.shape} and {m.shape}"
            )
        if t[0] != 0.0 or not (np.diff(t) > 0).all() or t[-1] >= horizon:
            raise MarkovError(
                f"expected switch_times strictly increasing from 0.0 and below the horizon "
                f"{horizon:g}, found {t.tolist()[:5]}..."
            )
        if not np.issubdtype(m.dtype, np.integer) or (m < 0).any():
            raise MarkovError(f"expected non-negative integer modes, found {m.tolist()[:5]}...")
        if (m[1:] == m[:-1]).any():
            raise MarkovError(
                "expected consecutive modes to differ (maximal segments), found a repeat"
            )
        num_modes = int(m.max()) + 1 if self.num_modes is None else int(self.num_modes)
        if num_modes <= m.max():
            raise MarkovError(f"expected num_modes > max(modes) = {m.max()}, found {num_modes}")
        m = m.astype(np.int64)
        t.setflags(write=False)
        m.setflags(write=False)
        object.__setattr__(self, "switch_times", t)
        object.__setattr__(self, "modes", m)
        object.__setattr__(self, "horizon", horizon)
        object.__setattr__(self, "num_modes", num_modes)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MarkovPath):
            return NotImplemented
        return (
            self.horizon == other.horizon
            and self.num_modes == other.num_modes
            and np.array_equal(self.switch_times, other.switch_times)
            and np.array_equal(self.modes, other.modes)
        )

    __hash__ = None  # type: ignore[assignment]  # mutable-looking array fields

    def _segment_index(self, t: float) -> int:
        _check_times(np.atleast_1d(np.float64(t)), self.horizon)
        return int(np.searchsorted(self.switch_times, t, side="right")) - 1

    def mode_at(self, t: float) -> int:
        """Return sigma(t) for ``0 <= t <= horizon``; at a switch time this is the new mode."""
        return int(self.modes[self._segment_index(t)])

    def segment_at(self, t: float, *, open_ended: bool = False) -> TopologySegment:
        """Return the segment containing ``t`` (the later one at a switch time)."""
        return self.segments(open_ended=open_ended)[self._segment_index(t)]

    def segments(self, *, open_ended: bool = False) -> list[TopologySegment]:
        """Return the segments (index, mode and time span; no graph yet), which tile ``[0, horizon]``.

        Parameters
        ----------
        open_ended : bool
            If False (default) the last segment ends at ``horizon``; if True it ends at ``math.inf``
            (a mode whose end is not known yet, as in a live ``Topology`` message).
        """
        ends = [float(x) for x in self.switch_times[1:]]
        ends.append(math.inf if open_ended else self.horizon)
        return [
            TopologySegment(index=k, mode=int(m), valid_from=float(t0), valid_until=t1)
            for k, (m, t0, t1) in enumerate(zip(self.modes, self.switch_times, ends))
        ]

    def occupancy(self) -> np.ndarray:
        """Return the fraction of ``[0, horizon]`` spent in each mode, shape ``(num_modes,)``."""
        durations = np.diff(np.append(self.switch_times, self.horizon))
        occ = np.bincount(self.modes, weights=durations, minlength=self.num_modes)
        return occ / self.horizon


def _inverse_cdf(weights: np.ndarray, u: float) -> int:
    """First index whose normalised cumulative weight exceeds ``u`` in [0, 1); never a zero one."""
    cdf = np.cumsum(weights) / np.sum(weights)
    k = int(np.searchsorted(cdf, u, side="right"))
    return min(k, int(np.flatnonzero(weights > 0)[-1]))


def sample_path(
    generator: ArrayLike,
    *,
    horizon: float,
    initial_mode: int | Literal["stationary"],
    rng: np.random.Generator,
) -> MarkovPath:
    """Sample sigma(t) on ``[0, horizon]`` by the algorithm in the module docstring.

    Parameters
    ----------
    generator : array_like, shape (ell, ell)
        ``Q`` [1/s], checked by :func:`validate_generator`.
    horizon : float
        ``T`` [s], finite and > 0.
    initial_mode : int or "stationary"
        ``sigma(0)``, or ``"stationary"`` to draw it from ``pi`` with ``rng`` (the paper's
        assumption that the chain starts from ``pi``).
    rng : numpy.random.Generator
        Consumed in the documented order; the result is a pure function of its state.

    Returns
    -------
    MarkovPath
    """
    return _sample_path_checked_q(validate_generator(generator), horizon=horizon, initial_mode=initial_mode,
                                  rng=rng)


def _sample_path_checked_q(q: np.ndarray, *, horizon, initial_mode, rng, tables=None) -> MarkovPath:
    """:func:`sample_path` for a generator already returned by :func:`validate_generator` (the batch
    engine samples many paths of one generator; checking it once is enough). ``tables``:
    :func:`_jump_tables` of ``q`` when the caller has them already."""
    ell = q.shape[0]
    if not isinstance(rng, np.random.Generator):
        raise MarkovError(
            f"expected rng to be a numpy.random.Generator, found {type(rng).__name__} "
            "(use sample_path_from_seed for an integer seed)"
        )
    horizon = _horizon(horizon)
    if isinstance(initial_mode, str):
        if initial_mode != "stationary":
            raise MarkovError(
                f"expected initial_mode an int in [0, {ell}) or 'stationary', "
                f"found {initial_mode!r}"
            )
        mode = _inverse_cdf(stationary_distribution(q), rng.random())
    elif isinstance(initial_mode, (int, np.integer)) and not isinstance(initial_mode, bool):
        if not 0 <= initial_mode < ell:
            raise MarkovError(
                f"expected initial_mode in [0, {ell}) or 'stationary', found {initial_mode}"
            )
        mode = int(initial_mode)
    else:
        raise MarkovError(
            f"expected initial_mode an int or 'stationary', found {type(initial_mode).__name__}"
        )

    times, modes = _jump_chain(q, _jump_tables(q) if tables is None else tables, mode, horizon, rng)
    return MarkovPath(
        switch_times=np.array(times), modes=np.array(modes, dtype=np.int64), horizon=horizon,
        num_modes=ell,
    )


def _jump_tables(q: np.ndarray) -> list[tuple[float, list[int], list[float], int]]:
    """Per mode m: (1 / rate_m, candidates j != m ascending, their normalised cumulative weights as
    :func:`_inverse_cdf` computes them, the position of the last candidate with a positive weight).
    Precomputed once per generator so that the jump loop makes no numpy calls besides the two draws."""
    ell = q.shape[0]
    out = []
    for m in range(ell if ell > 1 else 0):  # a one-state chain never jumps
        candidates = np.delete(np.arange(ell), m)
        w = q[m, candidates]
        cdf = np.cumsum(w) / np.sum(w)
        out.append((1.0 / -q[m, m], [int(c) for c in candidates], [float(c) for c in cdf],
                    int(np.flatnonzero(w > 0)[-1])))
    return out


def _jump_chain(q: np.ndarray, tables, mode: int, horizon: float, rng) -> tuple[list[float], list[int]]:
    """The jump loop of the module docstring (step 2): switch times and modes from sigma(0) = mode.

    Same draws, same arithmetic as drawing ``rng.exponential(1 / rate)`` and ``_inverse_cdf`` per jump
    (``bisect_right`` on the same cumulative weights is ``searchsorted(..., side="right")``)."""
    times, modes = [0.0], [mode]
    if q.shape[0] == 1:
        return times, modes
    t = 0.0
    exponential, uniform = rng.exponential, rng.random
    while True:
        scale, candidates, cdf, last = tables[mode]
        t = t + exponential(scale)
        if t >= horizon:
            break
        mode = candidates[min(bisect.bisect_right(cdf, uniform()), last)]
        times.append(t)
        modes.append(mode)
    return times, modes


def sample_path_from_seed(
    generator: ArrayLike,
    *,
    horizon: float,
    initial_mode: int | Literal["stationary"],
    seed: int,
) -> MarkovPath:
    """Sample sigma(t) with ``rng = numpy.random.default_rng(seed)``; see :func:`sample_path`.

    Every process that needs the switching signal (topology manager, centralised reference) calls
    this with the experiment's seed and gets the identical path.
    """
    return sample_paths_from_seeds(generator, horizon=horizon, initial_mode=initial_mode, seeds=[seed])[0]


def sample_paths_from_seeds(
    generator: ArrayLike,
    *,
    horizon: float,
    initial_mode: int | Literal["stationary"],
    seeds,
) -> list[MarkovPath]:
    """``[sample_path_from_seed(generator, ..., seed=s) for s in seeds]`` with the generator checked
    once (the Monte Carlo engine's paths; each is the path every other caller gets for its seed)."""
    q = validate_generator(generator)
    tables = _jump_tables(q)
    out = []
    for seed in seeds:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise MarkovError(f"expected seed a non-negative int, found {seed!r}")
        out.append(_sample_path_checked_q(q, horizon=horizon, initial_mode=initial_mode,
                                          rng=np.random.default_rng(int(seed)), tables=tables))
    return out


def sample_paths_fast(
    generator: ArrayLike,
    *,
    horizon: float,
    initial_mode: int | Literal["stationary"],
    runs: int,
    rng: np.random.Generator,
) -> list[MarkovPath]:
    """``runs`` independent paths of the chain, drawn vectorised over the runs (the Monte Carlo engine's
    ``paths="fast"``).

    The law is that of :func:`sample_path` (holding time in mode m ~ Exponential(rate_m), next mode j
    with probability Q[m, j] / rate_m, sigma(0) from ``pi`` for "stationary"), but the draws come in
    another order: per round, one standard exponential and one uniform for every run
    (``rng.standard_exponential(M)``, ``rng.random(M)``), so path m is NOT the path
    :func:`sample_path_from_seed` gives for any seed; the M paths together are a pure function of the
    state of ``rng``. Use it where only the distribution matters.
    """
    fp = FastPaths.sample(generator, horizon=horizon, initial_mode=initial_mode, runs=runs, rng=rng)
    return [MarkovPath(switch_times=fp.switch_times(m), modes=fp.modes(m), horizon=fp.horizon,
                       num_modes=fp.num_modes) for m in range(fp.runs)]


@dataclass(frozen=True, eq=False)
class FastPaths:
    """M paths of :func:`sample_paths_fast` as arrays (no MarkovPath per run; the batch engine's form).

    ``first`` (M,) sigma(0); ``times`` and ``next_modes`` (M, R): switch r of run m for r < count[m]
    (``times`` is +inf beyond); ``count`` (M,) the number of switches of each run.
    """

    first: np.ndarray
    times: np.ndarray
    next_modes: np.ndarray
    count: np.ndarray
    horizon: float
    num_modes: int

    @property
    def runs(self) -> int:
        return int(self.first.size)

    def switch_times(self, m: int) -> np.ndarray:
        return np.concatenate([[0.0], self.times[m, :int(self.count[m])]])

    def modes(self, m: int) -> np.ndarray:
        return np.concatenate([self.first[m:m + 1], self.next_modes[m, :int(self.count[m])]])

    @classmethod
    def sample(cls, generator, *, horizon, initial_mode, runs, rng) -> "FastPaths":
        """See :func:`sample_paths_fast`."""
        q = validate_generator(generator)
        ell = q.shape[0]
        if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
            raise MarkovError(f"expected runs an integer >= 1, found {runs!r}")
        if not isinstance(rng, np.random.Generator):
            raise MarkovError(f"expected rng to be a numpy.random.Generator, found {type(rng).__name__}")
        horizon = _horizon(horizon)
        M = int(runs)
        if isinstance(initial_mode, str):
            if initial_mode != "stationary":
                raise MarkovError(f"expected initial_mode an int in [0, {ell}) or 'stationary', "
                                  f"found {initial_mode!r}")
            pi = stationary_distribution(q)
            cdf0 = np.cumsum(pi) / np.sum(pi)
            mode = np.minimum(np.searchsorted(cdf0, rng.random(M), side="right"), int(np.flatnonzero(pi > 0)[-1]))
        elif (isinstance(initial_mode, (int, np.integer)) and not isinstance(initial_mode, bool)
              and 0 <= initial_mode < ell):
            mode = np.full(M, int(initial_mode))
        else:
            raise MarkovError(f"expected initial_mode an int in [0, {ell}) or 'stationary', found {initial_mode!r}")
        mode = mode.astype(np.int64)
        first = mode.copy()
        rounds_t, rounds_m = [], []
        if ell > 1:
            tables = _jump_tables(q)
            rate = -np.diag(q)
            cand = np.array([c for _, c, _, _ in tables], dtype=np.int64)          # (ell, ell - 1)
            cdf = np.array([w for _, _, w, _ in tables])                           # (ell, ell - 1)
            last = np.array([k for _, _, _, k in tables], dtype=np.int64)          # (ell,)
            t = np.zeros(M)
            active = np.ones(M, dtype=bool)
            while active.any():
                t_new = t + rng.standard_exponential(M) / rate[mode]
                u = rng.random(M)
                ok = active & (t_new < horizon)
                k = np.minimum((cdf[mode] <= u[:, None]).sum(axis=1), last[mode])   # searchsorted(side="right")
                nxt = cand[mode, k]
                mode = np.where(ok, nxt, mode)
                t = np.where(ok, t_new, t)
                rounds_t.append(np.where(ok, t_new, np.inf))
                rounds_m.append(nxt)
                active = ok
        if rounds_t:
            times, next_modes = np.stack(rounds_t, 1), np.stack(rounds_m, 1)
        else:
            times, next_modes = np.full((M, 0), np.inf), np.zeros((M, 0), dtype=np.int64)
        count = np.isfinite(times).sum(axis=1)
        return cls(first=first, times=times, next_modes=next_modes, count=count, horizon=horizon, num_modes=ell)

    def modes_on_grid(self, t_grid: ArrayLike) -> np.ndarray:
        """sigma(t_k) of every run, shape (M, len(t_grid)), as :func:`modes_on_grid_batch`."""
        t = _sorted_grid(t_grid, self.horizon)
        valid = np.isfinite(self.times)
        run_of, r_of = np.nonzero(valid)
        segment = _segments_on_grid(t, run_of, self.times[valid], self.runs)
        table = np.concatenate([self.first[:, None], self.next_modes], axis=1)
        return np.take_along_axis(table, segment, axis=1)


def _sorted_grid(t_grid, horizon: float) -> np.ndarray:
    t = np.asarray(t_grid, dtype=np.float64)
    if t.ndim != 1:
        raise MarkovError(f"expected a 1-D time grid, found shape {t.shape}")
    if t.size > 1 and not (np.diff(t) >= 0).all():
        raise MarkovError("expected a non-decreasing time grid")
    _check_times(t, horizon)
    return t


def _segments_on_grid(t: np.ndarray, run_of: np.ndarray, later: np.ndarray, M: int) -> np.ndarray:
    """Per run and sample the number of switches s (after t = 0) with s <= t_k: one searchsorted of all
    switch times into the grid (the first sample with t_k >= s), a count per run and sample, a cumsum."""
    first_k = np.searchsorted(t, later, side="left")
    steps = np.zeros((M, t.size + 1), dtype=np.int64)
    np.add.at(steps, (run_of, first_k), 1)
    return np.cumsum(steps[:, :-1], axis=1)


def modes_on_grid(path: MarkovPath, t_grid: ArrayLike) -> np.ndarray:
    """Return ``sigma(t)`` at each time of ``t_grid`` (e.g. ``t_k = k h``), vectorised ``mode_at``.

    Uses ``searchsorted(switch_times, t, side="right") - 1``, so a sample exactly at a switch time
    gets the new mode. Times must lie in ``[0, path.horizon]``.
    """
    t = np.asarray(t_grid, dtype=np.float64)
    _check_times(t.ravel(), path.horizon)
    idx = np.searchsorted(path.switch_times, t, side="right") - 1
    return path.modes[idx]


def modes_on_grid_batch(paths, t_grid: ArrayLike) -> np.ndarray:
    """``np.stack([modes_on_grid(p, t_grid) for p in paths])`` without a Python loop over the grid.

    One ``searchsorted`` of all switch times into the (sorted) grid gives, per switch ``s``, the
    first sample with ``t_k >= s``; a cumulative count per run of those indices is the segment index
    ``searchsorted(switch_times, t_k, side="right") - 1`` of every sample (the same comparisons,
    so the same modes). Returns int64, shape ``(len(paths), len(t_grid))``.
    """
    paths = list(paths)
    if not paths:
        raise MarkovError("expected at least one path")
    t = _sorted_grid(t_grid, min(p.horizon for p in paths))
    counts = np.array([p.switch_times.size for p in paths])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    later = np.concatenate([p.switch_times[1:] for p in paths])      # every switch after t = 0
    run_of = np.repeat(np.arange(len(paths)), counts - 1)
    segment = _segments_on_grid(t, run_of, later, len(paths))
    flat_modes = np.concatenate([p.modes for p in paths])
    return flat_modes[starts[:, None] + segment]
