"""Predicted vs measured, side by side: the rows ``scripts/run_example.py`` prints from a
:class:`~consensus_core.analysis.run_report.RunReport`, and the field-by-field difference of two runs
on the same sample grid (a distributed run against the centralised reference)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .run_report import RunReport

__all__ = ["comparison_rows", "format_rows", "trajectory_difference"]


def _fmt(x: Any, spec: str = ".6g") -> str:
    if x is None:
        return "-"
    if isinstance(x, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_fmt(v, spec) for v in x) + "]"
    return format(x, spec)


def comparison_rows(report: RunReport, *, mean_square: Mapping[str, Any] | None = None,
                    band_relative: float | None = None) -> list[tuple[str, str, str, str]]:
    """(quantity, predicted, measured, note) rows: Thm 2 speed and agreement (fixed graph), Thm 4
    and the exact mean-square rate and the mode occupancy (switching), the Monte Carlo estimate
    (``mean_square``, :func:`~consensus_core.analysis.mean_square.mean_square_estimate`), and the
    disagreement ratio with the band time (``band_relative``: the band is that times e(t_0))."""
    rows = []
    measured = None if report.fit is None else report.fit.rate
    if report.predicted_speed is not None:
        rel = report.speed_rel_error
        rows.append(("consensus speed [1/s] (Thm 2)", _fmt(report.predicted_speed), _fmt(measured),
                     f"rel. error {rel:+.2%}" if rel is not None else ""))
        rows.append(("  sampled-data speed [1/s]", _fmt(report.speed_predictions.get("predicted_speed_sampled")), "",
                     "exact ZOH discretisation"))
    if report.predicted_agreement is not None:
        pa = report.predicted_agreement
        rows.append(("agreement value y*", _fmt(pa[0] if pa.size == 1 else pa), _fmt(report.final_agreement),
                     f"max |y_i(T) - y*| = {_fmt(report.agreement_error_max, '.3g')}"))
    for c in report.channels:  # MIMO: each output channel against its own predictions
        cm = None if c.fit is None else c.fit.rate
        rel = c.speed_rel_errors.get("predicted_speed")
        rows.append((f"channel {c.channel}: speed [1/s]", _fmt(c.speed_predictions.get("predicted_speed")), _fmt(cm),
                     f"rel. error {rel:+.2%}" if rel is not None else ""))
        rows.append((f"  channel {c.channel}: sampled-data speed", _fmt(c.speed_predictions.get("predicted_speed_sampled")),
                     "", ""))
        rows.append((f"  channel {c.channel}: agreement y*_{c.channel}", _fmt(c.predicted_agreement),
                     _fmt(c.final_agreement), f"max |y_i(T) - y*| = {_fmt(c.agreement_error, '.3g')}"))
    if report.conserved_quantity_drift is not None:
        rows.append(("conserved sum w_i nu^T xi_hat_i", "constant",
                     f"drift {report.conserved_quantity_drift:.3g}", ""))
    if report.observer_error_rate is not None:
        ofit = report.observer_error_fit
        rows.append(("observer error decay [1/s]", _fmt(report.observer_error_rate),
                     _fmt(None if ofit is None else ofit.rate),
                     "-max Re(observer poles); estimates rebuilt from the recorded theta, v"))
    if report.ms_rate_stated is not None:
        rows.append(("mean-square rate [1/s] (Thm 4)", _fmt(report.ms_rate_stated),
                     _fmt(None if report.fit_mean_square is None else report.fit_mean_square.rate),
                     "one path (Thm 4 is about E over paths)"))
        rows.append(("  exact mean-square rate [1/s]", _fmt(report.exact_ms_rate_sampled), "",
                     "second moments of the Markov jump system (continuous time "
                     f"{_fmt(report.exact_ms_rate_continuous, '.4g')}); Thm 4's number is not a bound here"))
        rows.append(("disagreement decay [1/s]", "", _fmt(measured), "one path"))
        if report.stationary_distribution is not None:
            occ = [report.mode_occupancy[m] for m in sorted(report.mode_occupancy)]
            rows.append(("mode occupancy", _fmt(report.stationary_distribution, ".3f"), _fmt(occ, ".3f"),
                         f"{report.switch_count} switches"))
    if mean_square:
        ms = mean_square
        sd = ms.get("measured_ms_rate_bootstrap_sd")
        rows.append((f"mean-square rate, {ms['runs']} runs", _fmt(ms.get("predicted_ms_rate_thm4")),
                     f"{ms['measured_ms_rate']:.4g}" + (f" +- {sd:.2g}" if sd is not None else ""),
                     f"fit on [{ms['fit_window'][0]:.3g}, {ms['fit_window'][1]:.3g}] s (bootstrap sd; heavy tails "
                     "make it optimistic late in the run)"))
    band = (f"{band_relative:g} e(0)" if band_relative is not None else f"{report.eps:g}")
    rows.append(("disagreement e(T)/e(0)", "-> 0", _fmt(report.disagreement_ratio, ".3g"),
                 f"time to {band}: {report.time_to_band:.4g} s"))
    return rows


def format_rows(rows: Sequence[tuple[str, ...]], head: tuple[str, ...] = ("quantity", "predicted", "measured", "")
                ) -> list[str]:
    """Fixed-width lines of ``rows`` under ``head``."""
    widths = [max(len(r[c]) for r in [head, *rows]) for c in range(len(head))]
    return ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in [head, *rows]]


def trajectory_difference(a, b) -> dict[str, float | int]:
    """``max |a - b|`` per recorded field (t, y, xi_hat, v, x, u, phi) of two Trajectories on the same
    sample grid; when the grids differ, only the two sample counts."""
    if a.t.shape != b.t.shape:
        return {"samples_a": int(a.t.size), "samples_b": int(b.t.size)}
    out: dict[str, float | int] = {
        "t": float(np.max(np.abs(a.t - b.t))),
        "y": float(np.max(np.abs(a.y - b.y))),
        "xi_hat": float(np.max(np.abs(a.xi_hat - b.xi_hat))),
        "v": float(np.max(np.abs(a.v - b.v)))}
    out["x"] = float(max(np.max(np.abs(p - q)) for p, q in zip(a.x, b.x)))
    out["u"] = float(max(np.max(np.abs(p - q)) for p, q in zip(a.u, b.u)))
    phis = [np.max(np.abs(p - q)) for p, q in zip(a.phi, b.phi) if p.size]
    out["phi"] = float(max(phis)) if phis else 0.0
    return out
