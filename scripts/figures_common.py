"""Shared pieces of the figure scripts (scripts/fig_*.py) that belong to them alone: paths, the common
command line, tables, JSON, the speed columns.

A figure script

1. runs each experiment distributed and recorded into a bag, reads the bag back and measures it
   (:func:`consensus_agent.launch.recorded.run_distributed`, a
   :class:`consensus_core.analysis.distributed.DistributedRun`); the figures are drawn from the bag's trajectory;
2. cross-checks against the centralised reference engine on the same effective configuration
   (:func:`consensus_core.analysis.distributed.reference_check`) and the exact linearized network
   (:func:`consensus_core.theory.linear_network.disagreement_series`);
3. draws with :mod:`consensus_core.analysis.plotting` (``new_figure``, ``draw_outputs``, ``draw_log_decay``)
   and writes ``<out>/<name>.json`` (numbers) and ``<out>/<name>.png`` (+ ``.svg``, ``save_png``); with
   ``--publish`` the PNGs are copied to ``docs/figures/`` (:func:`publish_dir`).

Nothing here imports rclpy (the launcher's monitor does, inside ``run_experiment``); JSON goes through
:mod:`consensus_core.jsonio`.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from consensus_core import jsonio

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
DOCS_FIGURES = ROOT / "docs" / "figures"

__all__ = [
    "ROOT", "CONFIGS", "DOCS_FIGURES", "common_parser", "publish_dir",
    "write_json", "jsonable", "print_table", "rel_error", "Timer", "speed_fields",
]


def common_parser(name: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"{name}.py", description=description,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=ROOT / "out" / "figures" / name,
                   help=f"output directory (default out/figures/{name})")
    p.add_argument("--quick", action="store_true", help="short horizons (smoke test)")
    p.add_argument("--publish", action="store_true", help=f"copy the PNGs to {DOCS_FIGURES.relative_to(ROOT)}/")
    p.add_argument("--inprocess", action="store_true",
                   help="all nodes in one process (RunPlan.inprocess) instead of one process per node")
    p.add_argument("--timeout", type=float, default=900.0, help="deadline per distributed run [s]")
    return p


def jsonable(obj: Any) -> Any:
    """Plain JSON data (:func:`consensus_core.jsonio.to_jsonable`: non-finite floats to None)."""
    return jsonio.to_jsonable(obj)


def write_json(path: Path, data: Mapping[str, Any]) -> Path:
    """Strict JSON, written atomically (:func:`consensus_core.jsonio.write_json`)."""
    return jsonio.write_json(path, data)


def rel_error(measured: float | None, predicted: float | None) -> float | None:
    if measured is None or predicted is None or predicted == 0 or not math.isfinite(predicted):
        return None
    return (measured - predicted) / predicted


def _cell(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.4g}"
    return str(v)


def print_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], *, title: str = "") -> str:
    """Fixed-width text table of ``rows`` (dicts) restricted to ``columns``; printed and returned."""
    cells = [[_cell(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) if cells else len(c) for i, c in enumerate(columns)]
    lines = [title] if title else []
    lines.append("  ".join(c.ljust(w) for c, w in zip(columns, widths)))
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths)) for row in cells]
    text = "\n".join(lines)
    print(text, flush=True)
    return text


class Timer:
    """Wall-clock stopwatch: ``with Timer() as tm: ...; tm.seconds``."""

    def __enter__(self) -> Timer:
        self._t0 = time.monotonic()
        self.seconds = 0.0
        return self

    def __exit__(self, *exc: object) -> None:
        self.seconds = time.monotonic() - self._t0


def publish_dir(args: argparse.Namespace) -> Path | None:
    """Where ``save_png`` copies the PNGs: ``docs/figures/`` with ``--publish``, else nowhere."""
    return DOCS_FIGURES if args.publish else None


def speed_fields(run, ref: dict) -> dict[str, Any]:
    """The columns every speed table shares: predictions, the bag's fit and the reference cross-check."""
    pred = run.design.predictions
    rep = run.report
    fit_rate = rep.fit.rate if rep.fit is not None else None
    return {
        "speed_formula": pred.get("predicted_speed_formula"),
        "speed_eigen": pred["predicted_speed"],
        "speed_sampled": pred["predicted_speed_sampled"],
        "fit_bag": fit_rate,
        "fit_window": None if rep.fit is None else [rep.fit.t_start, rep.fit.t_end],
        "fit_r2": None if rep.fit is None else rep.fit.r_squared,
        "rel_err_formula": rel_error(fit_rate, pred.get("predicted_speed_formula")),
        "rel_err_sampled": rel_error(fit_rate, pred["predicted_speed_sampled"]),
        "fit_reference": ref["fit_rate"],
        "bag_vs_reference_max_abs_dy": ref["max_abs_output_difference_vs_bag"],
    }
