"""consensus_core.periods: real-time tick periods in a bounded histogram, against numpy on the same periods."""

from __future__ import annotations

import math

import numpy as np
import pytest

from consensus_core.periods import PeriodHistogram


def test_percentiles_within_one_bin_and_the_late_share_exact():
    nominal = 0.002                                   # 500 Hz
    rng = np.random.default_rng(1)
    periods = nominal * np.concatenate([rng.uniform(0.9, 1.1, 9800), rng.uniform(1.6, 3.0, 150),
                                        rng.uniform(11.0, 20.0, 50)])       # 50 beyond the 10x span
    walls = np.concatenate([[100.0], 100.0 + np.cumsum(rng.permutation(periods))])
    hist = PeriodHistogram(nominal)
    for w in walls:
        hist.event(float(w))
    s = hist.summary()
    assert s["count"] == periods.size
    width = 0.05 * nominal
    for q, key in ((50, "p50_s"), (99, "p99_s")):
        exact = np.percentile(periods, q, method="inverted_cdf")
        assert exact <= s[key] + 1e-15 and s[key] - exact <= width + 1e-15, (q, exact, s[key])
    assert s["late_share"] == pytest.approx(np.mean(periods >= 1.5 * nominal), abs=1e-3 / periods.size)
    assert s["max_s"] == pytest.approx(periods.max(), rel=1e-9)    # the overflow bin keeps the maximum


def test_empty_and_bad_input():
    h = PeriodHistogram(0.01)
    h.event(5.0)                                      # one event: no period yet
    assert h.count == 0 and math.isnan(h.percentile(50)) and math.isnan(h.share_longer())
    with pytest.raises(ValueError, match="expected a nominal period > 0"):
        PeriodHistogram(0.0)
    with pytest.raises(ValueError, match="dividing 1.5"):
        PeriodHistogram(0.01, resolution=0.07)
