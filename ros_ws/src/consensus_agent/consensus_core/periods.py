"""Real-time tick periods in bounded memory: :class:`PeriodHistogram`. ROS-free.

A real-time agent processes tick k at wall time w_k; the period is w_k - w_{k-1} (nominal h / time_scale).
The histogram keeps the periods in bins of ``resolution`` x nominal up to ``span`` x nominal (one overflow
bin), so a run of any length costs the same few hundred bytes; percentiles are read off it to within one
bin, the share of periods longer than 1.5 x nominal exactly (1.5 is a bin edge).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["PeriodHistogram"]


class PeriodHistogram:
    """Periods between successive events, relative to ``nominal`` [s], binned.

    Parameters
    ----------
    nominal
        The nominal period [s] (> 0).
    resolution
        Bin width as a fraction of ``nominal`` (default 0.05: 5 %); 1.5 must be a multiple of it.
    span
        Periods up to ``span`` x nominal are binned; longer ones go to the overflow bin (their maximum is kept).
    """

    def __init__(self, nominal: float, *, resolution: float = 0.05, span: float = 10.0) -> None:
        if not (math.isfinite(nominal) and nominal > 0):
            raise ValueError(f"expected a nominal period > 0 [s], found {nominal!r}")
        if abs(1.5 / resolution - round(1.5 / resolution)) > 1e-9:
            raise ValueError(f"expected a resolution dividing 1.5, found {resolution!r}")
        self.nominal = float(nominal)
        self.resolution = float(resolution)
        self._bins = int(round(span / resolution))
        self.counts = np.zeros(self._bins + 1, dtype=np.int64)     # the last bin: > span x nominal
        self.max = 0.0
        self._last: float | None = None

    def event(self, wall: float) -> None:
        """An event at wall time ``wall`` [s]; from the second one on, the period since the previous is binned."""
        if self._last is not None:
            self.add(wall - self._last)
        self._last = wall

    def add(self, period: float) -> None:
        rel = period / self.nominal
        self.max = max(self.max, period)
        self.counts[min(max(int(rel / self.resolution), 0), self._bins)] += 1

    @property
    def count(self) -> int:
        return int(self.counts.sum())

    def percentile(self, q: float) -> float:
        """The q-th percentile [s] (upper edge of the bin that holds it; the maximum in the overflow bin)."""
        n = self.count
        if n == 0:
            return math.nan
        i = int(np.searchsorted(np.cumsum(self.counts), math.ceil(q / 100.0 * n)))
        return self.max if i >= self._bins else (i + 1) * self.resolution * self.nominal

    def share_longer(self, factor: float = 1.5) -> float:
        """Share of the periods longer than ``factor`` x nominal (exact for a factor on a bin edge)."""
        n = self.count
        return math.nan if n == 0 else float(self.counts[int(round(factor / self.resolution)):].sum()) / n

    def summary(self) -> dict:
        """``{"nominal_s", "count", "p50_s", "p99_s", "max_s", "late_share"}`` (late: longer than 1.5 x nominal)."""
        return {"nominal_s": self.nominal, "count": self.count, "p50_s": self.percentile(50),
                "p99_s": self.percentile(99), "max_s": self.max, "late_share": self.share_longer(1.5)}
