"""Tests of consensus_core.network.markov against closed forms and statistically justified bounds.

Every random test uses a fixed seed, so it is deterministic; the bounds are 5 standard errors, so a
correct sampler would fail one with probability below 1e-6 for a fresh seed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from consensus_core.errors import MarkovError
from consensus_core.network.markov import (
    FastPaths,
    MarkovPath,
    modes_on_grid,
    modes_on_grid_batch,
    sample_paths_fast,
    sample_paths_from_seeds,
    sample_path,
    sample_path_from_seed,
    stationary_distribution,
    validate_generator,
)
from consensus_core.network.segment import TopologySegment

PAPER_Q = np.array([[-1.0, 1.0], [1.0, -1.0]])  # Section VI, switching example
Q3 = np.array([[-3.0, 3.0, 0.0], [1.0, -5.0, 4.0], [0.5, 1.5, -2.0]])  # q_02 = 0 on purpose


def random_generator(rng: np.random.Generator, ell: int) -> np.ndarray:
    q = rng.uniform(0.1, 3.0, (ell, ell))
    np.fill_diagonal(q, 0.0)
    np.fill_diagonal(q, -q.sum(axis=1))
    return q


# ------------------------------------------------------------------------- stationary distribution


@pytest.mark.parametrize("a, b", [(1.0, 1.0), (0.2, 5.0), (3.0, 0.7)])
def test_two_state_stationary_closed_form(a, b):
    # pi Q = 0 for Q = [[-a, a], [b, -b]]: -a pi_0 + b pi_1 = 0, so pi = [b, a] / (a + b)
    pi = stationary_distribution([[-a, a], [b, -b]])
    np.testing.assert_allclose(pi, [b / (a + b), a / (a + b)], rtol=1e-12)


def test_paper_generator_has_uniform_stationary_distribution():
    np.testing.assert_allclose(stationary_distribution(PAPER_Q), [0.5, 0.5], rtol=1e-12)


def test_stationary_residual_for_random_generators():
    rng = np.random.default_rng(0)
    for ell in (1, 2, 3, 5, 8):
        q = random_generator(rng, ell) if ell > 1 else np.zeros((1, 1))
        pi = stationary_distribution(q)
        assert pi.min() > 0.0
        assert pi.sum() == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(pi @ q, 0.0, atol=1e-12)


# ------------------------------------------------------------------------------- path structure


def test_same_seed_same_path_different_seed_different_path():
    p1 = sample_path_from_seed(Q3, horizon=50.0, initial_mode="stationary", seed=7)
    p2 = sample_path_from_seed(Q3, horizon=50.0, initial_mode="stationary", seed=7)
    p3 = sample_path_from_seed(Q3, horizon=50.0, initial_mode="stationary", seed=8)
    assert p1 == p2
    np.testing.assert_array_equal(p1.switch_times, p2.switch_times)  # bit for bit
    assert p1 != p3
    # sample_path with an explicitly built generator is the same function
    rng = np.random.default_rng(7)
    assert sample_path(Q3, horizon=50.0, initial_mode="stationary", rng=rng) == p1


def test_shorter_horizon_is_a_prefix_of_longer_one():
    # the stop test precedes the next-mode draw, so truncation does not change the random stream
    long = sample_path_from_seed(Q3, horizon=100.0, initial_mode=1, seed=3)
    short = sample_path_from_seed(Q3, horizon=37.5, initial_mode=1, seed=3)
    keep = long.switch_times < 37.5
    np.testing.assert_array_equal(short.switch_times, long.switch_times[keep])
    np.testing.assert_array_equal(short.modes, long.modes[keep])


def test_segments_tile_the_horizon_and_modes_alternate():
    path = sample_path_from_seed(Q3, horizon=20.0, initial_mode=2, seed=1)
    segs = path.segments()
    assert segs[0] == TopologySegment(index=0, mode=2, valid_from=0.0, valid_until=segs[1].valid_from)
    assert [s.index for s in segs] == list(range(len(segs)))
    assert segs[-1].valid_until == 20.0
    for s0, s1 in zip(segs, segs[1:]):
        assert s0.valid_until == s1.valid_from and s0.valid_from < s0.valid_until
        assert s0.mode != s1.mode
    assert path.segments(open_ended=True)[-1].valid_until == math.inf
    assert sum(s.valid_until - s.valid_from for s in segs) == pytest.approx(20.0, rel=1e-14)


def test_mode_at_switch_time_is_the_new_mode():
    path = MarkovPath(switch_times=np.array([0.0, 1.0, 2.5]), modes=np.array([0, 1, 0]), horizon=4)
    assert path.mode_at(0.0) == 0
    assert path.mode_at(np.nextafter(1.0, 0.0)) == 0
    assert path.mode_at(1.0) == 1  # right-continuous
    assert path.mode_at(2.5) == 0
    assert path.mode_at(4.0) == 0
    assert path.segment_at(1.0) == TopologySegment(index=1, mode=1, valid_from=1.0, valid_until=2.5)
    np.testing.assert_allclose(path.occupancy(), [2.5 / 4.0, 1.5 / 4.0])
    with pytest.raises(MarkovError, match="expected times in"):
        path.mode_at(4.0001)
    with pytest.raises(MarkovError, match="expected times in"):
        path.mode_at(-1e-9)


def test_modes_on_grid_matches_mode_at():
    path = sample_path_from_seed(PAPER_Q, horizon=30.0, initial_mode=0, seed=11)
    h = 0.01
    t_grid = np.arange(3001) * h
    expected = [path.mode_at(t) for t in t_grid]
    np.testing.assert_array_equal(modes_on_grid(path, t_grid), expected)
    # a grid point exactly on a switch time gets the new mode
    np.testing.assert_array_equal(modes_on_grid(path, path.switch_times), path.modes)


def test_one_state_chain_has_one_segment():
    path = sample_path_from_seed([[0.0]], horizon=12.0, initial_mode="stationary", seed=0)
    assert path.segments() == [TopologySegment(index=0, mode=0, valid_from=0.0, valid_until=12.0)]
    np.testing.assert_array_equal(path.occupancy(), [1.0])


def test_unvisited_mode_has_zero_occupancy():
    # horizon far below the mean holding time 1e6 s of mode 0
    path = sample_path_from_seed([[-1e-6, 1e-6], [1.0, -1.0]], horizon=1.0, initial_mode=0, seed=0)
    np.testing.assert_array_equal(path.occupancy(), [1.0, 0.0])


# --------------------------------------------------------------------------------- statistics


@pytest.mark.parametrize("a, b", [(1.0, 1.0), (1.0, 3.0)])
def test_long_run_occupancy_within_five_standard_errors(a, b):
    # Q = [[-a, a], [b, -b]] started from pi. The indicator I(t) = 1{sigma(t) = 0} has stationary
    # autocovariance C(tau) = pi_0 pi_1 exp(-(a + b) tau), so for (a + b) T >> 1
    #   Var(occupancy_0) = (2 / T) int_0^inf C = 2 pi_0 pi_1 / ((a + b) T)
    # (1 / (4 T) for the paper's a = b = 1; checked against 2000 independent runs in development).
    horizon = 20000.0
    q = np.array([[-a, a], [b, -b]])
    pi0 = b / (a + b)
    se = math.sqrt(2 * pi0 * (1 - pi0) / ((a + b) * horizon))
    path = sample_path_from_seed(q, horizon=horizon, initial_mode="stationary", seed=2024)
    occ = path.occupancy()
    assert occ.sum() == pytest.approx(1.0, abs=1e-12)
    assert abs(occ[0] - pi0) < 5 * se


def _complete_segments(path: MarkovPath) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mode, holding time, next mode) of every segment but the last (censored at the horizon)."""
    holds = np.diff(path.switch_times)
    return path.modes[:-1], holds, path.modes[1:]


def test_mean_holding_time_within_five_standard_errors():
    # holding times in mode m are i.i.d. Exponential(rate_m): mean 1/rate_m, SE = (1/rate_m)/sqrt(n)
    path = sample_path_from_seed(Q3, horizon=5000.0, initial_mode="stationary", seed=5)
    mode, hold, _ = _complete_segments(path)
    for m in range(3):
        h = hold[mode == m]
        mean = 1.0 / -Q3[m, m]
        assert h.size > 1000
        assert abs(h.mean() - mean) < 5 * mean / math.sqrt(h.size)


def test_transition_frequencies_within_five_standard_errors():
    # given n_m jumps out of m, the counts to each j are multinomial with p_j = Q[m, j] / rate_m;
    # binomial SE sqrt(p (1 - p) / n_m). A zero rate must never be taken.
    path = sample_path_from_seed(Q3, horizon=5000.0, initial_mode=0, seed=6)
    mode, _, nxt = _complete_segments(path)
    for m in range(3):
        n_m = int((mode == m).sum())
        for j in range(3):
            if j == m:
                continue
            p = Q3[m, j] / -Q3[m, m]
            freq = ((mode == m) & (nxt == j)).sum() / n_m
            if p in (0.0, 1.0):  # a deterministic choice must be exact
                assert freq == p
            else:
                assert abs(freq - p) < 5 * math.sqrt(p * (1 - p) / n_m)


def test_stationary_initial_mode_follows_pi():
    # sigma(0) over 4000 seeds is Bernoulli(pi_0) with pi_0 = 0.8 for Q = [[-1, 1], [4, -4]]
    q = [[-1.0, 1.0], [4.0, -4.0]]
    # sample_paths_from_seeds: each path is sample_path_from_seed's for its seed (that function is this one
    # with one seed; test_seeded_paths_follow_the_documented_draw_order checks the per-seed draws), the
    # generator validated once instead of 4000 times (5 s of the suite)
    first = [p.modes[0] for p in sample_paths_from_seeds(q, horizon=1e-3, initial_mode="stationary",
                                                         seeds=range(4000))]
    frac0 = np.mean(np.array(first) == 0)
    assert abs(frac0 - 0.8) < 5 * math.sqrt(0.8 * 0.2 / 4000)


# ---------------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "bad, fragment",
    [
        (np.zeros((2, 3)), "found shape (2, 3)"),
        (np.zeros((0, 0)), "found shape (0, 0)"),
        (np.array([[-1.0, np.nan], [1.0, -1.0]]), "found nan at [0, 1]"),
        (np.array([[1.0, -1.0], [1.0, -1.0]]), "found q[0, 1] = -1.0"),
        (np.array([[-1.0, 2.0], [1.0, -1.0]]), "found row 0 sums to 1"),
        (np.array([[1.0]]), "found row 0 sums to 1"),
        (
            np.array([[-1.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 2.0, -2.0]]),
            "found states [1] absorbing",
        ),
        (
            np.array([[-1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 3.0, -3.0]]),
            "found states [2] not reachable from state 0",
        ),
        (np.array([[-1, 1j], [1, -1]]), "found complex"),
    ],
)
def test_validate_generator_errors(bad, fragment):
    with pytest.raises(MarkovError) as info:
        validate_generator(bad, name="Q_cfg")
    assert fragment in str(info.value)
    assert str(info.value).startswith("Q_cfg: expected")
    assert isinstance(info.value, ValueError)


def test_validate_generator_accepts_fixed_graph_and_rounding():
    np.testing.assert_array_equal(validate_generator([[0]]), [[0.0]])
    q = np.array([[-0.3, 0.1 + 0.2], [1.0, -1.0]])  # row 0 sums to 5.6e-17
    np.testing.assert_array_equal(validate_generator(q), q)


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"horizon": 0.0, "initial_mode": 0, "seed": 1}, "horizon > 0"),
        ({"horizon": math.inf, "initial_mode": 0, "seed": 1}, "horizon > 0"),
        ({"horizon": 1.0, "initial_mode": 2, "seed": 1}, "found 2"),
        ({"horizon": 1.0, "initial_mode": "uniform", "seed": 1}, "found 'uniform'"),
        ({"horizon": 1.0, "initial_mode": True, "seed": 1}, "found bool"),
        ({"horizon": 1.0, "initial_mode": 0, "seed": -1}, "non-negative int"),
    ],
)
def test_sampler_argument_errors(kwargs, fragment):
    with pytest.raises(MarkovError, match=fragment):
        sample_path_from_seed(PAPER_Q, **kwargs)


def test_sample_path_requires_a_generator_object():
    with pytest.raises(MarkovError, match="found int"):
        sample_path(PAPER_Q, horizon=1.0, initial_mode=0, rng=42)  # type: ignore[arg-type]


def test_markov_path_validation():
    with pytest.raises(MarkovError, match="strictly increasing from 0.0"):
        MarkovPath(switch_times=np.array([0.5, 1.0]), modes=np.array([0, 1]), horizon=2.0)
    with pytest.raises(MarkovError, match="strictly increasing from 0.0"):
        MarkovPath(switch_times=np.array([0.0, 2.0]), modes=np.array([0, 1]), horizon=2.0)
    with pytest.raises(MarkovError, match="consecutive modes to differ"):
        MarkovPath(switch_times=np.array([0.0, 1.0]), modes=np.array([1, 1]), horizon=2.0)
    path = MarkovPath(switch_times=[0.0], modes=[0], horizon=1.0)
    with pytest.raises(ValueError):
        path.modes[0] = 3  # read-only


# ------------------------------------------------------------- the Monte Carlo engine's samplers


def _docstring_sampler(q: np.ndarray, horizon: float, initial_mode, seed: int) -> tuple[list, list]:
    """The module docstring's algorithm, transcribed directly (independent of the library's loop)."""
    rng = np.random.default_rng(seed)
    ell = q.shape[0]

    def inverse_cdf(w, u):
        k = int(np.searchsorted(np.cumsum(w) / np.sum(w), u, side="right"))
        return min(k, int(np.flatnonzero(w > 0)[-1]))

    mode = inverse_cdf(stationary_distribution(q), rng.random()) if initial_mode == "stationary" else initial_mode
    times, modes, t = [0.0], [mode], 0.0
    while ell > 1:
        t = t + rng.exponential(1.0 / -q[mode, mode])
        if t >= horizon:
            break
        cand = [j for j in range(ell) if j != mode]
        mode = cand[inverse_cdf(q[mode, cand], rng.random())]
        times.append(t)
        modes.append(mode)
    return times, modes


@pytest.mark.parametrize("initial_mode", [1, "stationary"])
def test_seeded_paths_follow_the_documented_draw_order(initial_mode):
    # the topology manager, the reference and the batch engine rely on this per-seed identity
    paths = sample_paths_from_seeds(Q3, horizon=20.0, initial_mode=initial_mode, seeds=range(20))
    for seed, p in enumerate(paths):
        times, modes = _docstring_sampler(Q3, 20.0, initial_mode, seed)
        assert p.switch_times.tolist() == times and p.modes.tolist() == modes


def test_modes_on_grid_batch_equals_per_path_lookup():
    # switches exactly on grid points get the new mode, as in modes_on_grid
    paths = [MarkovPath(switch_times=[0.0, 0.25, 0.5], modes=[0, 1, 2], horizon=1.0),
             MarkovPath(switch_times=[0.0], modes=[1], horizon=1.0, num_modes=3)]
    paths += sample_paths_from_seeds(Q3, horizon=1.0, initial_mode=0, seeds=range(20))
    t = np.arange(41) * 0.025
    got = modes_on_grid_batch(paths, t)
    assert got.shape == (22, 41) and got.dtype == np.int64
    assert np.array_equal(got, np.stack([modes_on_grid(p, t) for p in paths]))
    with pytest.raises(MarkovError, match="non-decreasing"):
        modes_on_grid_batch(paths, t[::-1])
    with pytest.raises(MarkovError, match="horizon"):
        modes_on_grid_batch(paths, [0.0, 2.0])


@pytest.fixture(scope="module")
def fast_q3():
    return sample_paths_fast(Q3, horizon=200.0, initial_mode="stationary", runs=150, rng=np.random.default_rng(11))


def _complete(paths):
    return (np.concatenate([p.modes[:-1] for p in paths]), np.concatenate([np.diff(p.switch_times) for p in paths]),
            np.concatenate([p.modes[1:] for p in paths]))


def test_fast_paths_holding_times_are_exponential_with_the_rates(fast_q3):
    # completed holds in mode m: i.i.d. Exponential(rate_m) (censoring at T = 200 s removes < 1 of
    # ~10^4 holds per mode). Mean 1/rate (SE (1/rate)/sqrt(n)) and P(hold > 1/rate) = e^-1 (binomial SE)
    mode, hold, _ = _complete(fast_q3)
    for m in range(3):
        h = hold[mode == m]
        mean = 1.0 / -Q3[m, m]
        assert h.size > 5000
        assert abs(h.mean() - mean) < 5 * mean / math.sqrt(h.size)
        p = math.exp(-1.0)
        assert abs(np.mean(h > mean) - p) < 5 * math.sqrt(p * (1 - p) / h.size)


def test_fast_paths_jump_chain_probabilities(fast_q3):
    mode, _, nxt = _complete(fast_q3)
    for m in range(3):
        n_m = int((mode == m).sum())
        for j in range(3):
            if j == m:
                continue
            p = Q3[m, j] / -Q3[m, m]
            freq = ((mode == m) & (nxt == j)).sum() / n_m
            if p in (0.0, 1.0):  # q_02 = 0 is never taken, 0 -> 1 always
                assert freq == p
            else:
                assert abs(freq - p) < 5 * math.sqrt(p * (1 - p) / n_m)


def test_fast_paths_stationary_start_and_occupancy():
    # Q = [[-a, a], [b, -b]] from pi: sigma(0) ~ Bernoulli(pi_0) and E[occupancy_0 over [0, T]] = pi_0 for
    # every T, with Var = 2 pi_0 pi_1 / (l T) (1 - (1 - exp(-l T)) / (l T)), l = a + b (the integral of the
    # stationary autocovariance pi_0 pi_1 exp(-l tau) over the square [0, T]^2)
    a, b, T, M = 1.0, 4.0, 2.0, 4000
    pi0, lam = b / (a + b), a + b
    paths = sample_paths_fast([[-a, a], [b, -b]], horizon=T, initial_mode="stationary", runs=M,
                              rng=np.random.default_rng(3))
    first = np.array([p.modes[0] for p in paths])
    assert abs(np.mean(first == 0) - pi0) < 5 * math.sqrt(pi0 * (1 - pi0) / M)
    occ = np.array([p.occupancy()[0] for p in paths])
    var = 2 * pi0 * (1 - pi0) / (lam * T) * (1 - (1 - math.exp(-lam * T)) / (lam * T))
    assert abs(occ.mean() - pi0) < 5 * math.sqrt(var / M)
    assert occ.var() == pytest.approx(var, rel=0.15)  # 4000 runs: relative SE of a variance ~ 3-5%


def test_fast_paths_are_reproducible_arrays_and_valid_paths():
    fp = FastPaths.sample(Q3, horizon=5.0, initial_mode=2, runs=30, rng=np.random.default_rng(8))
    again = FastPaths.sample(Q3, horizon=5.0, initial_mode=2, runs=30, rng=np.random.default_rng(8))
    assert np.array_equal(fp.times, again.times) and np.array_equal(fp.next_modes, again.next_modes)
    paths = sample_paths_fast(Q3, horizon=5.0, initial_mode=2, runs=30, rng=np.random.default_rng(8))
    assert all(p.modes[0] == 2 and p.switch_times[-1] < 5.0 for p in paths)  # MarkovPath checks the rest
    t = np.arange(501) * 0.01
    assert np.array_equal(fp.modes_on_grid(t), modes_on_grid_batch(paths, t))
    one = sample_paths_fast([[0.0]], horizon=1.0, initial_mode=0, runs=3, rng=np.random.default_rng(0))
    assert [p.modes.tolist() for p in one] == [[0]] * 3


@pytest.mark.parametrize("kwargs, fragment", [
    ({"runs": 0}, "runs an integer >= 1"),
    ({"initial_mode": 3}, "initial_mode"),
    ({"initial_mode": "uniform"}, "initial_mode"),
    ({"horizon": float("inf")}, "horizon"),
    ({"rng": 5}, "numpy.random.Generator"),
])
def test_fast_sampler_argument_errors(kwargs, fragment):
    args = {"horizon": 1.0, "initial_mode": 0, "runs": 2, "rng": np.random.default_rng(0)} | kwargs
    with pytest.raises(MarkovError, match=fragment):
        sample_paths_fast(Q3, **args)
