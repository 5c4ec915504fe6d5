"""Shared pieces of the figure scripts (scripts/fig_*.py): distributed runs, analysis, plotting, tables.

A figure script

1. runs each experiment DISTRIBUTED with :func:`consensus_agent.launch.run_experiment` (one OS
   process per agent, the topology manager, the recorder), lockstep, recorded into a bag
   (:func:`run_distributed`);
2. reads the bag back (:func:`consensus_core.bag.read_run`) and measures it
   (:func:`consensus_core.analysis.run_report.analyse_run`); the figures are drawn from the bag's trajectory;
3. cross-checks against the centralised reference engine on the same effective configuration
   (:func:`reference_check`) and the exact linearized network
   (:func:`consensus_core.theory.linear_network.disagreement_series`);
4. writes ``<out>/<name>.json`` (numbers) and ``<out>/<name>.png`` (+ ``.svg``); with ``--publish`` the
   PNGs are copied to ``docs/figures/``.

Nothing here imports rclpy (the launcher's monitor does, inside ``run_experiment``); the numbers come
from ``consensus_core``, JSON goes through :mod:`consensus_core.jsonio`.
"""

from __future__ import annotations

import argparse
import math
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from consensus_core import jsonio
from consensus_core.analysis import metrics
from consensus_core.analysis.run_report import RunReport, analyse_run
from consensus_core.bag import RecordedRun, read_run
from consensus_core.config import format_overrides, load_experiment
from consensus_core.design.network_design import NetworkDesign, design_network
from consensus_core.analysis.metrics import DecayFit
from consensus_core.analysis.plotting import save_figure
from consensus_core.simulation.reference import simulate_reference

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
DOCS_FIGURES = ROOT / "docs" / "figures"
#: committed PNGs stay below this size (docs/figures/)
MAX_PNG_BYTES = 300_000

__all__ = [
    "ROOT", "CONFIGS", "DOCS_FIGURES", "FigureError", "DistributedRun", "run_distributed", "reference_check",
    "common_parser", "new_figure", "draw_outputs", "draw_log_decay", "save_png",
    "write_json", "jsonable", "print_table", "rel_error", "Timer",
]


class FigureError(RuntimeError):
    """A distributed run failed (after retries) or produced an incomplete bag."""


Log = Callable[[str], None]


def _log(text: str) -> None:
    print(text, flush=True)


# ================================================================================================
# distributed runs
# ================================================================================================
@dataclass
class DistributedRun:
    """One recorded multi-process run and what was measured on it.

    Attributes
    ----------
    label : str
        Short name of the case (e.g. ``mu=0.1``).
    run_dir, bag : Path
        Launcher run directory and the bag inside it.
    design : NetworkDesign
        Design of the effective configuration (``<run_dir>/config.yaml``, the file every node loaded).
    recorded : RecordedRun
        The bag as read back.
    report : RunReport
        :func:`analyse_run` of the bag.
    exit_status : int
        Launcher exit status of the accepted attempt (0, or 1 when only the shutdown failed).
    wall_time_s : float
        Wall time of the run [s] (discovery, run, drain, shutdown).
    run_time_s : float or None
        Sample 0 to the last sample [s], from the launcher's summary.
    attempts : int
    warnings : list of str
        E.g. a node that had to be killed after it had published its last sample.
    """

    label: str
    run_dir: Path
    bag: Path
    design: NetworkDesign
    recorded: RecordedRun
    report: RunReport
    exit_status: int
    wall_time_s: float
    run_time_s: float | None
    attempts: int
    warnings: list[str] = field(default_factory=list)

    @property
    def t(self) -> np.ndarray:
        return np.asarray(self.recorded.trajectory.t, dtype=float)

    @property
    def y(self) -> np.ndarray:
        """(K+1, N, p) outputs from the bag."""
        return np.asarray(self.recorded.trajectory.y, dtype=float)

    def summary(self) -> dict[str, Any]:
        rep = self.report
        return {
            "label": self.label,
            "run_dir": str(self.run_dir),
            "bag": str(self.bag),
            "samples": int(self.t.size),
            "T": float(self.t[-1]) if self.t.size else None,
            "h": self.design.config.simulation.h,
            "substeps": self.design.config.simulation.substeps,
            "exit_status": self.exit_status,
            "attempts": self.attempts,
            "wall_time_s": self.wall_time_s,
            "run_time_s": self.run_time_s,
            "warnings": list(self.warnings),
            "fit": None if rep.fit is None else {
                "rate": rep.fit.rate, "t_start": rep.fit.t_start, "t_end": rep.fit.t_end,
                "n_points": rep.fit.n_points, "r_squared": rep.fit.r_squared},
            "speed_predictions": rep.speed_predictions,
            "speed_rel_errors": rep.speed_rel_errors,
            "predicted_agreement": rep.predicted_agreement,
            "final_agreement": rep.final_agreement,
            "agreement_error": rep.agreement_error,
            "time_to_band_1e-3": rep.time_to_band,
            "missing_samples": {c.agent_name: len(c.missing_samples) for c in rep.comm},
            "notes": list(rep.notes),
        }


def _complete(recorded: RecordedRun, num_samples: int) -> str | None:
    """None when every agent has every sample 0..K in the bag, else what is missing."""
    problems = [f"{c.agent_name}: {len(c.missing_samples)} missing" for c in recorded.comm if c.missing_samples]
    k = recorded.trajectory.meta.get("sample") if recorded.trajectory.meta else None
    last = int(np.max(k)) if k is not None and len(k) else int(recorded.trajectory.t.size) - 1
    if last != num_samples:
        problems.append(f"last sample {last}, expected {num_samples}")
    if not np.all(np.isfinite(recorded.trajectory.y)):
        problems.append("non-finite outputs")
    return "; ".join(problems) or None


def run_distributed(config: str | Path, run_dir: str | Path, *, label: str,
                    overrides: Mapping[str, Any] | None = None, timeout: float | None = None,
                    inprocess: bool = False, retries: int = 1, log: Log = _log) -> DistributedRun:
    """Run CONFIG distributed and recorded (lockstep; :func:`consensus_agent.launch.run_experiment`)
    and read back its bag.

    ``overrides`` are dotted config keys (``{"design.mu": 0.1, "simulation.T": 120}``). A run is
    accepted when every agent's samples 0..K are in the bag; an exit status 1 that only reflects the
    shutdown (every agent reached K, e.g. a node ignored SIGINT after its last sample and was killed)
    is accepted with a warning. Otherwise the run is repeated (``retries`` more times) in a fresh
    directory; a run stopped by SIGINT/SIGTERM is not repeated.

    Raises
    ------
    FigureError
        No attempt produced a complete bag, bad input, or the run was interrupted.
    """
    from consensus_agent.launch import EXIT_SIGINT, EXIT_SIGTERM, Console, LaunchError, RunPlan, run_experiment

    run_dir = Path(run_dir)
    overrides = dict(overrides or {})
    plan = RunPlan(config=config, overrides=tuple(format_overrides(overrides)), mode="lockstep", out=run_dir,
                   record=True, bag=run_dir / "bag", inprocess=inprocess, timeout=timeout)
    failures = []
    for attempt in range(1, retries + 2):
        if run_dir.exists():
            shutil.rmtree(run_dir)  # our own output directory of a previous attempt / invocation
        log(f"[{label}] run (attempt {attempt}): {config} {' '.join(plan.overrides)} -> {run_dir}")
        t0 = time.monotonic()
        try:
            result = run_experiment(plan, console=Console(prefix=f"[{label}]   "))
        except LaunchError as exc:  # bad input (PlanError) or a node that could not start
            raise FigureError(f"[{label}] {exc}") from None
        rc = result.exit_status
        wall = time.monotonic() - t0
        if rc in (EXIT_SIGINT, EXIT_SIGTERM):
            raise FigureError(f"[{label}] interrupted (exit status {rc})")
        bag = run_dir / "bag"
        if not bag.exists():
            failures.append(f"attempt {attempt}: exit {rc}, no bag")
            continue
        try:
            recorded = read_run(bag)
        except Exception as exc:  # noqa: BLE001 (report and retry)
            failures.append(f"attempt {attempt}: exit {rc}, bag unreadable: {exc}")
            continue
        design = design_network(load_experiment(run_dir / "config.yaml"))
        K = design.config.simulation.num_samples
        missing = _complete(recorded, K)
        warnings = []
        if rc != 0:
            agents_done = all(n.samples_reached == K for n in result.nodes if n.samples_reached is not None)
            bad = [f"{n.name}: {n.reason}" for n in result.nodes if not n.ok]
            if missing is None and agents_done and rc == 1:
                warnings.append(f"launcher exit status 1 after every agent published sample {K} and the bag was "
                                f"complete (shutdown only): {'; '.join(bad) or result.cause}")
            else:
                failures.append(f"attempt {attempt}: exit {rc} ({'; '.join(bad) or result.cause}); "
                                f"bag: {missing or 'complete'}")
                continue
        elif missing is not None:
            failures.append(f"attempt {attempt}: exit 0 but bag incomplete: {missing}")
            continue
        for w in warnings:
            log(f"[{label}] WARNING: {w}")
        report = analyse_run(recorded)
        return DistributedRun(label=label, run_dir=run_dir, bag=bag, design=design, recorded=recorded,
                              report=report, exit_status=rc, wall_time_s=wall,
                              run_time_s=result.run_time, attempts=attempt, warnings=warnings)
    raise FigureError(f"[{label}] distributed run failed: " + " | ".join(failures))


# ================================================================================================
# cross-checks
# ================================================================================================
def reference_check(run: DistributedRun) -> dict[str, Any]:
    """The centralised reference engine on the run's effective configuration (same seed, h, substeps).

    Returns the reference's fitted disagreement rate (same automatic window rule as the bag's) and the
    largest output difference between the bag and the reference (lockstep runs reproduce the
    reference to round-off).
    """
    ref = simulate_reference(run.design)
    fit = metrics.fit_decay_rate(ref.t, metrics.disagreement(ref.y))
    n = min(ref.t.size, run.t.size)
    diff = float(np.nanmax(np.abs(ref.y[:n] - run.y[:n])))
    return {"fit_rate": fit.rate, "fit_window": [fit.t_start, fit.t_end], "r_squared": fit.r_squared,
            "max_abs_output_difference_vs_bag": diff, "trajectory": ref, "fit": fit}


# ================================================================================================
# command line, tables, JSON
# ================================================================================================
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


# ================================================================================================
# plotting (axes-level; consensus_core.analysis.plotting draws whole single-panel figures)
# ================================================================================================
def new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def draw_outputs(ax: Axes, t: np.ndarray, y: np.ndarray, names: Sequence[str], *, title: str = "",
                 legend: bool = True) -> None:
    """y_i(t) of every agent (channel 0)."""
    y = np.asarray(y, dtype=float)
    y = y[..., 0] if y.ndim == 3 else y
    for i, name in enumerate(names):
        ax.plot(t, y[:, i], lw=1.1, label=name)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("y_i")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title, fontsize="medium")
    if legend:
        ax.legend(fontsize="x-small", ncol=min(len(names), 5), loc="upper center",
                  bbox_to_anchor=(0.5, -0.2), frameon=False)


def draw_log_decay(ax: Axes, t: np.ndarray, e: np.ndarray, *, fit: DecayFit | None = None,
                   slopes: Mapping[str, float] | None = None, label: str = "disagreement",
                   ylabel: str = "max_ij |y_i - y_j|", title: str = "", stride: int = 1,
                   color: str | None = None, styles: Sequence[str] = (":", "-.", (0, (5, 2, 1, 2)))) -> None:
    """A positive series on a log scale, its fitted exponential, and reference slopes.

    Each entry of ``slopes`` (label -> rate [1/s]) is drawn as ``e_a exp(-rate (t - t_a))`` through the
    fit's value at the start of its window (or the first sample without a fit), over the fit window,
    so the slopes compare directly with the data.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    pos = np.isfinite(e) & (e > 0)
    idx = np.flatnonzero(pos)[::max(1, stride)]
    ax.semilogy(t[idx], e[idx], lw=1.3, label=label, color=color)
    if fit is not None:
        tw = np.linspace(fit.t_start, fit.t_end, 60)
        ax.semilogy(tw, fit.predict(tw), "--", lw=1.6, color="k", label=f"fit {fit.rate:.4g}/s")
        t_a, e_a, t_b = fit.t_start, float(fit.predict(fit.t_start)), fit.t_end
    elif idx.size:
        t_a, e_a, t_b = float(t[idx[0]]), float(e[idx[0]]), float(t[idx[-1]])
    for n, (name, rate) in enumerate((slopes or {}).items()):
        if rate is None or not math.isfinite(rate):
            continue
        tl = np.linspace(t_a, t_b, 60)
        ax.semilogy(tl, e_a * np.exp(-rate * (tl - t_a)), linestyle=styles[n % len(styles)], lw=1.8,
                    label=f"{name} {rate:.4g}/s")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)
    if title:
        ax.set_title(title, fontsize="medium" if max(map(len, title.split("\n"))) <= 40 else "small")
    ax.legend(fontsize="x-small", loc="best")


def save_png(fig: Figure, out_dir: Path, name: str, *, publish: bool = False, dpi: int = 110,
             log: Log = _log) -> Path:
    """Write ``<out_dir>/<name>.png`` and ``.svg``; lower the dpi until the PNG is < MAX_PNG_BYTES.

    With ``publish`` the PNG is copied to ``docs/figures/<name>.png`` (SVGs are not committed).
    """
    png, _svg = save_figure(fig, out_dir / name, dpi=dpi)
    while png.stat().st_size >= MAX_PNG_BYTES and dpi > 50:
        dpi = int(dpi * 0.8)
        fig.savefig(png, dpi=dpi)
    log(f"wrote {png} ({png.stat().st_size / 1000:.0f} kB, dpi {dpi})")
    if publish:
        DOCS_FIGURES.mkdir(parents=True, exist_ok=True)
        dest = DOCS_FIGURES / png.name
        shutil.copyfile(png, dest)
        log(f"published {dest}")
    return png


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
