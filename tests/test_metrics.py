"""consensus_core.analysis.metrics against synthetic signals whose answers are known in closed form."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from consensus_core.errors import ConsensusError, MetricError
from consensus_core.analysis.metrics import (
    MIN_FIT_POINTS,
    DecayFit,
    disagreement,
    envelope,
    final_value,
    fit_decay_rate,
    squared_disagreement_mean,
    time_to_band,
)


# ---------------------------------------------------------------- disagreement


def _brute_disagreement(y: np.ndarray) -> np.ndarray:
    y3 = y if y.ndim == 3 else y[:, :, None]
    n = y3.shape[1]
    return np.array(
        [
            max(np.max(np.abs(yk[i] - yk[j])) for i in range(n) for j in range(n))
            for yk in y3
        ]
    )


def test_disagreement_scalar_outputs_equals_max_minus_min():
    y = np.array([[0.0, 1.0, -2.0], [1.0, 1.0, 1.0], [3.0, -1.0, 0.5]])
    # rows: max - min = 3, 0, 4
    np.testing.assert_array_equal(disagreement(y), [3.0, 0.0, 4.0])


def test_disagreement_multichannel_is_pairwise_inf_norm():
    rng = np.random.default_rng(1)
    y = rng.normal(size=(7, 4, 3))
    np.testing.assert_allclose(disagreement(y), _brute_disagreement(y), rtol=0, atol=1e-15)


def test_disagreement_rejects_wrong_rank():
    with pytest.raises(MetricError, match=r"expected shape \(num_samples\+1, N\)"):
        disagreement(np.zeros(5))


# ---------------------------------------------------------------- fit_decay_rate


def test_fit_single_exponential_exact():
    # e = 3 exp(-1.7 t): log e is exactly linear, the least-squares slope is -1.7 up to round-off.
    t = np.linspace(0.0, 10.0, 1001)
    e = 3.0 * np.exp(-1.7 * t)
    fit = fit_decay_rate(t, e)
    assert isinstance(fit, DecayFit)
    assert fit.rate == pytest.approx(1.7, rel=1e-9)
    assert math.exp(fit.intercept) == pytest.approx(3.0, rel=1e-9)
    assert fit.r_squared == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(fit.predict(t), e, rtol=1e-8)


def test_fit_explicit_window_exact():
    t = np.linspace(0.0, 10.0, 1001)
    e = 3.0 * np.exp(-1.7 * t)
    fit = fit_decay_rate(t, e, t_start=1.0, t_end=4.0)
    assert fit.rate == pytest.approx(1.7, rel=1e-9)
    assert fit.t_start == pytest.approx(1.0) and fit.t_end == pytest.approx(4.0)
    assert fit.n_points == 301  # samples 100..400 inclusive on the 0.01 s grid


def test_auto_window_finds_slow_mode_of_two_exponentials():
    # A fast mode (rate 8) dominates early, the slow mode (rate 1.3) is the consensus speed.
    # A fit over everything would be biased towards 8; the automatic window must give 1.3 within 1%.
    t = np.linspace(0.0, 20.0, 2001)
    e = 2.0 * np.exp(-8.0 * t) + 0.5 * np.exp(-1.3 * t)
    naive = fit_decay_rate(t, e, t_start=0.0, t_end=3.0)
    assert abs(naive.rate - 1.3) / 1.3 > 0.05  # the window matters
    fit = fit_decay_rate(t, e)
    assert fit.rate == pytest.approx(1.3, rel=1e-2)
    # The window starts after a 1e-2 drop from e(0) = 2.5 (around t = 2.3 s, slow term 0.025).
    assert 2.0 < fit.t_start < 2.6
    # ... and ends at the first sample with e <= 10 * floor = 1e-10 (slow term: t = ln(5e9)/1.3).
    assert fit.t_end == pytest.approx(math.log(0.5 / 1e-10) / 1.3, abs=0.011)


def test_auto_window_slow_mode_with_oscillation():
    # An oscillating slow mode (complex pair) under a decaying envelope: the envelope rate survives.
    t = np.linspace(0.0, 30.0, 3001)
    e = 1.0 * np.exp(-5.0 * t) + np.exp(-0.6 * t) * (1.2 + 0.3 * np.cos(2.0 * t))
    fit = fit_decay_rate(t, e)
    assert fit.rate == pytest.approx(0.6, rel=1e-2)


def test_noise_floor_is_excluded():
    # Signal decays to a round-off floor (~1e-15 with noise); points at/below the floor must not
    # flatten the fit: the rate is still 1.7 to 1e-9 because only exact samples enter.
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 30.0, 3001)
    clean = 3.0 * np.exp(-1.7 * t)
    noise = 1e-15 * np.abs(rng.normal(size=t.size))
    e = np.where(clean > 1e-12, clean, noise)
    fit = fit_decay_rate(t, e)
    assert fit.rate == pytest.approx(1.7, rel=1e-9)
    assert fit.t_end <= math.log(3.0 / 1e-10) / 1.7 + 0.01
    # An explicit window reaching into the floor drops the floor samples instead of fitting them.
    fit_all = fit_decay_rate(t, e, t_start=0.0, t_end=30.0)
    assert fit_all.rate == pytest.approx(1.7, rel=1e-9)
    assert fit_all.n_points == int(np.sum(clean > 1e-11))


def test_short_signal_uses_later_half_of_its_decay():
    # Only 1.5 decades of decay: the window starts after half of them (d = min(2, 0.75)).
    t = np.linspace(0.0, 1.0, 101)
    e = np.exp(-3.45 * t)
    fit = fit_decay_rate(t, e)
    assert fit.rate == pytest.approx(3.45, rel=1e-9)
    assert fit.t_start == pytest.approx(math.log(10**0.75) / 3.45, abs=0.011)


def test_nan_samples_are_skipped():
    t = np.linspace(0.0, 10.0, 1001)
    e = 3.0 * np.exp(-1.7 * t)
    e[[300, 301, 555]] = np.nan
    fit = fit_decay_rate(t, e)
    assert fit.rate == pytest.approx(1.7, rel=1e-9)


def test_too_few_points_raises_named_error():
    t = np.linspace(0.0, 1.0, MIN_FIT_POINTS - 1)
    with pytest.raises(MetricError, match=r"at least 10 usable points"):
        fit_decay_rate(t, np.exp(-t))
    # Enough samples, but all but a few below the floor.
    t = np.linspace(0.0, 1.0, 100)
    e = np.full(100, 1e-14)
    e[:5] = 1.0
    with pytest.raises(MetricError) as info:
        fit_decay_rate(t, e, t_start=0.0, t_end=1.0)
    assert isinstance(info.value, ConsensusError) and isinstance(info.value, ValueError)
    assert "found 5" in str(info.value)
    with pytest.raises(MetricError, match=r"found 0"):
        fit_decay_rate(t, np.zeros(100))


def test_fit_rejects_mismatched_shapes():
    with pytest.raises(MetricError, match="equal shape"):
        fit_decay_rate(np.arange(20.0), np.ones(19))


# ---------------------------------------------------------------- time_to_band


def test_time_to_band_known_crossing():
    # e = exp(-t) on a 0.01 s grid; exp(-t) <= 1e-3 from t = ln(1000) = 6.9078, first grid point 6.91.
    t = np.round(np.arange(0, 1001) * 0.01, 12)
    e = np.exp(-t)
    assert time_to_band(t, e, 1e-3) == pytest.approx(6.91, abs=1e-12)


def test_time_to_band_requires_staying_in_band():
    t = np.arange(10.0)
    e = np.array([5, 0.5, 0.1, 2, 0.1, 0.05, 0.01, 0.2, 0.01, 0.001])
    # In the band <= 0.1 at t=2, leaves at 3, back at 4, leaves at 7, stays from 8 on.
    assert time_to_band(t, e, 0.1) == 8.0
    assert time_to_band(t, e, 10.0) == 0.0
    assert time_to_band(t, e, 1e-4) == math.inf


def test_time_to_band_ignores_missing_samples():
    t = np.arange(5.0)
    e = np.array([1.0, 0.5, 0.01, np.nan, 0.01])
    assert time_to_band(t, e, 0.1) == 2.0


def test_time_to_band_rejects_bad_eps():
    with pytest.raises(MetricError, match="eps > 0"):
        time_to_band(np.arange(3.0), np.ones(3), 0.0)


# ---------------------------------------------------------------- final_value


def test_final_value_means_over_agents_and_window():
    y = np.zeros((4, 3, 2))
    y[-1] = [[1.0, 10.0], [2.0, 20.0], [3.0, 30.0]]
    y[-2] = [[3.0, 30.0], [4.0, 40.0], [5.0, 50.0]]
    np.testing.assert_allclose(final_value(y), [2.0, 20.0])
    np.testing.assert_allclose(final_value(y, window=2), [3.0, 30.0])
    np.testing.assert_allclose(final_value(y[:, :, 0]), [2.0])


def test_final_value_rejects_bad_window():
    with pytest.raises(MetricError, match="window"):
        final_value(np.zeros((3, 2)), window=0)
    with pytest.raises(MetricError, match="window"):
        final_value(np.zeros((3, 2)), window=4)


# ---------------------------------------------------------------- squared_disagreement_mean


def _brute_sq(y3: np.ndarray) -> np.ndarray:
    n = y3.shape[1]
    pairs = list(itertools.combinations(range(n), 2))
    return np.array([np.mean([np.sum((yk[i] - yk[j]) ** 2) for i, j in pairs]) for yk in y3])


def test_squared_disagreement_mean_matches_pairwise_definition():
    rng = np.random.default_rng(3)
    y = rng.normal(size=(6, 5, 2))
    np.testing.assert_allclose(squared_disagreement_mean(y), _brute_sq(y), rtol=1e-13)
    y2 = rng.normal(size=(6, 4))
    np.testing.assert_allclose(squared_disagreement_mean(y2), _brute_sq(y2[:, :, None]), rtol=1e-13)


def test_squared_disagreement_mean_runs_axis():
    rng = np.random.default_rng(4)
    y = rng.normal(size=(3, 6, 4, 2))  # M=3 runs
    out = squared_disagreement_mean(y)
    assert out.shape == (3, 6)
    for m in range(3):
        np.testing.assert_allclose(out[m], _brute_sq(y[m]), rtol=1e-13)
    ys = rng.normal(size=(3, 6, 4))  # M runs of scalar outputs: needs runs=True
    out = squared_disagreement_mean(ys, runs=True)
    assert out.shape == (3, 6)
    np.testing.assert_allclose(out[1], _brute_sq(ys[1][:, :, None]), rtol=1e-13)


def test_squared_disagreement_two_agents_closed_form():
    # N = 2: exactly ||y_1 - y_2||^2.
    y = np.array([[[0.0, 0.0], [3.0, 4.0]]])
    np.testing.assert_allclose(squared_disagreement_mean(y), [25.0])
    np.testing.assert_array_equal(squared_disagreement_mean(np.ones((4, 1))), np.zeros(4))


def test_envelope_measures_the_decay_of_an_oscillating_signal():
    # e = exp(-a t) |cos(w t)|: the log oscillates, so a direct fit is biased; the envelope over a window of
    # half a period (pi / w) lies between exp(-a (t + W)) |...|max and exp(-a t): its fitted rate is a to
    # within the ripple of the window edges (1e-2 relative here, where the plain fit is off by more)
    h, a, w = 0.01, 0.8, 3.0
    t = np.arange(0, 30, h)
    e = np.exp(-a * t) * np.abs(np.cos(w * t))
    n = int(np.ceil(np.pi / w / h))
    env = envelope(e, n)
    assert env.shape == (t.size - n + 1,)
    fit = fit_decay_rate(t[: env.size], env)
    assert abs(fit.rate - a) < 1e-2 * a
    np.testing.assert_array_equal(envelope(np.exp(-a * t), 5), np.exp(-a * t)[: t.size - 4])   # monotone: itself
    with pytest.raises(MetricError, match="window"):
        envelope(e, 0)
