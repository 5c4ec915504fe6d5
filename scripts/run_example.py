#!/usr/bin/env python3
"""Run the paper's example (Section V) end to end: distributed ROS 2 run, bag, offline analysis, plots.

For each configuration (default: configs/paper_fixed.yaml and configs/paper_switching.yaml):

1. design the network (:func:`consensus_core.design.network_design.design_network`) and print a summary
   (r, relative degrees, nu, K, predicted speed / agreement or the Thm 4 rate);
2. run it distributed with ``scripts/launch.py --record``: one OS process per agent plus the topology
   manager (lockstep by default), recorded by the recorder node into ``<out>/<experiment>/bag``;
3. analyse the bag offline (:func:`consensus_core.analysis.bag_report.analyse_bag`): ``analysis/report.json`` and
   the figures ``analysis/{outputs,disagreement,topology}.{png,svg}``, all read back from the bag;
4. run the centralised reference (:func:`consensus_core.simulation.reference.simulate_reference`) with the same
   configuration and seed, and compare: in lockstep mode the distributed run must equal it;
5. print predicted (theory) vs measured (bag) vs reference side by side and write ``metrics.json``.

``--engine reference`` skips the ROS part (steps 2-4 then use the reference run; figures are written
from the reference trajectory). ``--ms-runs M`` also estimates the mean-square disagreement rate of a
switching configuration over M Markov realisations (batch engine) against Thm 4.

Usage::

    python scripts/run_example.py                         # both paper configs, into out/
    python scripts/run_example.py --config configs/paper_fixed.yaml --T 30 --out /tmp/out
    python scripts/run_example.py --mode realtime         # wall-clock runtime instead of lockstep
    python scripts/run_example.py --engine reference --config configs/paper_switching.yaml --ms-runs 200
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from consensus_core.analysis import metrics
from consensus_core.network import graphs
from consensus_core.config import load_experiment
from consensus_core.design.network_design import NetworkDesign, design_network
from consensus_core.errors import ConsensusError, MetricError
from consensus_core.simulation.reference import simulate_reference
from consensus_core.simulation.trajectory import Trajectory, save_npz

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIGS = (ROOT / "configs" / "paper_fixed.yaml", ROOT / "configs" / "paper_switching.yaml")
#: Consensus band for the "time to consensus" metric, relative to the initial disagreement.
BAND_RELATIVE = 1e-3


# ================================================================================================
# design
# ================================================================================================
def load_design(config_path: str | Path, *, T: float | None = None) -> NetworkDesign:
    """Load, validate and design one experiment; ``T`` overrides ``simulation.T``."""
    overrides = {"simulation": {"T": float(T)}} if T is not None else None
    return design_network(load_experiment(config_path, overrides=overrides))


def design_summary(design: NetworkDesign) -> dict[str, Any]:
    """The numbers a reader checks first, as plain data."""
    d = design.config.design
    out: dict[str, Any] = {
        "experiment": design.config.name,
        "agents": [a.name for a in design.agents],
        "r": design.r,
        "relative_degrees": [a.r_i for a in design.agents],
        "b": list(design.target.b),
        "poles": [0.0, *design.target.poles],
        "nu": design.target.nu.tolist(),
        "K": np.asarray(design.K).ravel().tolist(),
        "gain": d.gain,
        "mu": design.mu,
        "q1": d.q1,
        "r_hat": d.r_hat,
        "graphs": list(design.graph_names),
        "stationary_distribution": design.stationary.tolist(),
        "simulation": {"T": design.config.simulation.T, "h": design.config.simulation.h,
                       "substeps": design.config.simulation.substeps, "seed": design.config.simulation.seed},
    }
    out.update({k: v for k, v in design.predictions.items()})
    return out


def print_design_summary(design: NetworkDesign, file=sys.stdout) -> None:
    s = design_summary(design)
    p = design.predictions
    print(f"== {s['experiment']}: {design.config.description}", file=file)
    print(f"   agents {s['agents']}, relative degrees {s['relative_degrees']}, r = max r_i = {s['r']}", file=file)
    print(f"   closed loop s^r + ... : b = {s['b']}, poles {s['poles']}, nu = {s['nu']}", file=file)
    print(f"   gain ({s['gain']}): K = {s['K']}, mu = {s['mu']:g}, q1 = {s['q1']:g}, r_hat = {s['r_hat']:g}", file=file)
    print(f"   graphs {s['graphs']}, pi = {[round(x, 6) for x in s['stationary_distribution']]}", file=file)
    if "predicted_speed" in p:
        print(f"   Thm 2: predicted speed {p['predicted_speed']:.6g} 1/s (sampled-data h = {s['simulation']['h']:g}: "
              f"{p.get('predicted_speed_sampled', float('nan')):.6g} 1/s), predicted agreement "
              f"y* = {p['predicted_agreement']:.6g}", file=file)
    if "predicted_ms_rate_thm4" in p:
        print(f"   Thm 4: stated mean-square rate {p['predicted_ms_rate_thm4']:.6g} 1/s", file=file)


# ================================================================================================
# engines
# ================================================================================================
def run_reference(design: NetworkDesign, *, show_progress: bool = False) -> tuple[Trajectory, float]:
    """The centralised sampled-data run; returns the trajectory and the wall time [s]."""
    progress = None
    if show_progress:
        def progress(k: int, K: int) -> None:
            if k == K or k % max(1, K // 20) == 0:
                print(f"\r   reference: {k}/{K} samples", end="" if k < K else "\n", flush=True)
    t0 = time.perf_counter()
    traj = simulate_reference(design, progress=progress)
    return traj, time.perf_counter() - t0


def run_mean_square(design: NetworkDesign, runs: int, *, boot: int = 400) -> dict[str, Any]:
    """Monte Carlo mean-square disagreement over ``runs`` Markov realisations (batch engine), its fitted
    decay rate (bootstrap sd over runs) and the Thm 4 rate for comparison."""
    from consensus_core.simulation.batch import simulate_batch

    sim = design.config.simulation
    t0 = time.perf_counter()
    batch = simulate_batch(design, runs=runs, seeds=[sim.seed + m for m in range(runs)])
    wall = time.perf_counter() - t0
    sq = metrics.squared_disagreement_mean(batch.y)  # (M, K+1)
    mean = sq.mean(axis=0)
    fit = metrics.fit_decay_rate(batch.t, mean)
    rng = np.random.default_rng(0)
    rates = []
    for _ in range(boot):
        sample = sq[rng.integers(0, runs, runs)].mean(axis=0)
        rates.append(metrics.fit_decay_rate(batch.t, sample, t_start=fit.t_start, t_end=fit.t_end).rate)
    return {
        "runs": runs, "wall_time_s": wall, "measured_ms_rate": fit.rate, "measured_ms_rate_bootstrap_sd": float(np.std(rates, ddof=1)),
        "fit_window": [fit.t_start, fit.t_end], "fit_r_squared": fit.r_squared,
        "predicted_ms_rate_thm4": design.predictions.get("predicted_ms_rate_thm4"),
        "ms_disagreement_initial": float(mean[0]), "ms_disagreement_final": float(mean[-1]),
    }


# ================================================================================================
# metrics
# ================================================================================================
def compute_metrics(design: NetworkDesign, traj: Trajectory, *, switch_times=None, path_modes=None) -> dict[str, Any]:
    """Measured quantities of one run next to the design's predictions (plain data for JSON).

    ``switch_times`` / ``path_modes`` give the Markov path (default: ``traj.meta``, as the reference records it;
    a bag gives it as topology segments)."""
    p = design.predictions
    e = metrics.disagreement(traj.y)
    out: dict[str, Any] = {
        "experiment": design.config.name,
        "engine": traj.meta.get("engine"),
        "num_samples": int(traj.t.size - 1),
        "T": float(traj.t[-1]),
        "disagreement_initial": float(e[0]),
        "disagreement_final": float(e[-1]),
        "disagreement_ratio": float(e[-1] / e[0]) if e[0] > 0 else None,
        "time_to_band": metrics.time_to_band(traj.t, e, BAND_RELATIVE * float(e[0])),
        "band": BAND_RELATIVE * float(e[0]),
        "final_value": metrics.final_value(traj.y).tolist(),
    }
    try:
        fit = metrics.fit_decay_rate(traj.t, e)
        out.update(measured_speed=fit.rate, fit_window=[fit.t_start, fit.t_end], fit_r_squared=fit.r_squared,
                   fit_intercept=fit.intercept)
    except MetricError as exc:
        out.update(measured_speed=None, fit_error=str(exc))
    if "predicted_speed" in p:
        out["predicted_speed"] = p["predicted_speed"]
        out["predicted_speed_sampled"] = p.get("predicted_speed_sampled")
        if out["measured_speed"] is not None:
            out["speed_relative_error"] = out["measured_speed"] / p["predicted_speed"] - 1.0
    if "predicted_agreement" in p:
        y_star = p["predicted_agreement"]
        out["predicted_agreement"] = y_star
        out["agreement_error"] = float(np.max(np.abs(traj.y[-1, :, 0] - y_star)))
        w = graphs.left_null_vector(design.adjacencies[0])
        c = (traj.xi_hat @ design.target.nu) @ w
        out["conserved_quantity_drift"] = float(np.max(np.abs(c - c[0])))
    if design.switching:
        sq = metrics.squared_disagreement_mean(traj.y)
        try:
            fit_sq = metrics.fit_decay_rate(traj.t, sq)
            out["path_sq_disagreement_rate"] = fit_sq.rate
        except MetricError as exc:
            out["path_sq_disagreement_rate"] = None
            out["path_sq_fit_error"] = str(exc)
        out["predicted_ms_rate_thm4"] = p.get("predicted_ms_rate_thm4")
        from consensus_core.theory import moments
        out["exact_ms_rate_continuous"] = moments.ms_rate_continuous(design)
        out["exact_ms_rate_sampled"] = moments.ms_rate_sampled(design, design.config.simulation.h)
        switch_times = np.asarray(traj.meta.get("switch_times", [0.0]) if switch_times is None else switch_times)
        modes = np.asarray(traj.meta.get("path_modes", [0]) if path_modes is None else path_modes, dtype=int)
        durations = np.diff(np.append(switch_times, traj.t[-1]))
        occ = np.bincount(modes, weights=durations, minlength=len(design.adjacencies)) / traj.t[-1]
        out["switches"] = int(switch_times.size - 1)
        out["mode_occupancy"] = occ.tolist()
        out["stationary_distribution"] = design.stationary.tolist()
    return out


# ================================================================================================
# output files
# ================================================================================================
def save_trajectory_npz(traj: Trajectory, path: Path) -> Path:
    """``.npz`` via :func:`consensus_core.simulation.trajectory.save_npz` (the launcher writes the same layout)."""
    save_npz(traj, path)
    return path


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def _json_ready(obj: Any) -> Any:
    """Replace non-finite floats (JSON has no inf/nan) by strings, recursively."""
    if isinstance(obj, dict):
        return {k: _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_ready(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else str(float(obj))
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_plots(design: NetworkDesign, traj: Trajectory, report: dict[str, Any], out_dir: Path) -> list[Path]:
    """outputs.{png,svg}, disagreement.{png,svg} (+ topology.{png,svg} when switching)."""
    from consensus_core.analysis import plotting

    files: list[Path] = []
    name = design.config.name
    files += plotting.save_figure(plotting.plot_outputs(traj, title=f"{name}: outputs y_i(t)"), out_dir / "outputs")
    fit = None
    if report.get("measured_speed") is not None:
        fit = metrics.fit_decay_rate(traj.t, metrics.disagreement(traj.y), t_start=report["fit_window"][0],
                                     t_end=report["fit_window"][1])
    fig = plotting.plot_disagreement(traj, fit=fit, predicted_speed=design.predictions.get("predicted_speed"),
                                     title=f"{name}: output disagreement")
    files += plotting.save_figure(fig, out_dir / "disagreement")
    if design.switching:
        from consensus_core.bag.records import TopologySegmentRecord

        st = list(traj.meta["switch_times"]) + [float(traj.t[-1])]
        segs = [TopologySegmentRecord(segment=k, mode=int(m), graph_name=design.graph_names[int(m)], valid_from=st[k],
                                      valid_until=st[k + 1], adjacency=design.adjacencies[int(m)], recv_time_ns=0)
                for k, m in enumerate(traj.meta["path_modes"])]
        fig = plotting.plot_topology_timeline(segs, t_end=float(traj.t[-1]), title=f"{name}: sigma(t), seed "
                                                                                    f"{traj.meta['seed']}")
        files += plotting.save_figure(fig, out_dir / "topology")
    return files


def write_outputs(design: NetworkDesign, traj: Trajectory, report: dict[str, Any], out_dir: Path, *,
                  plots: bool = True) -> list[Path]:
    """Write trajectory.npz, metrics.json, design.yaml and the figures into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files = [save_trajectory_npz(traj, out_dir / "trajectory.npz")]
    (out_dir / "metrics.json").write_text(json.dumps(_json_ready(report), indent=2) + "\n")
    (out_dir / "design.yaml").write_text(design.to_yaml())
    files += [out_dir / "metrics.json", out_dir / "design.yaml"]
    if plots:
        files += write_plots(design, traj, report, out_dir)
    return files


# ================================================================================================
# console report
# ================================================================================================
def _fmt(x: Any, spec: str = ".6g") -> str:
    if x is None:
        return "-"
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_fmt(v, spec) for v in x) + "]"
    return format(x, spec)


def comparison_rows(report: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    """(quantity, predicted, measured, note) rows."""
    rows = []
    if "predicted_speed" in report:
        rel = report.get("speed_relative_error")
        rows.append(("consensus speed [1/s] (Thm 2)", _fmt(report["predicted_speed"]), _fmt(report.get("measured_speed")),
                     f"rel. error {rel:+.2%}" if rel is not None else ""))
        rows.append(("  sampled-data speed [1/s]", _fmt(report.get("predicted_speed_sampled")), "", "exact ZOH discretisation"))
    if "predicted_agreement" in report:
        rows.append(("agreement value y*", _fmt(report["predicted_agreement"]), _fmt(report["final_value"]),
                     f"max |y_i(T) - y*| = {report['agreement_error']:.3g}"))
        rows.append(("conserved sum w_i nu^T xi_hat_i", "constant", f"drift {report['conserved_quantity_drift']:.3g}", ""))
    if "predicted_ms_rate_thm4" in report:
        rows.append(("mean-square rate [1/s] (Thm 4)", _fmt(report["predicted_ms_rate_thm4"]),
                     _fmt(report.get("path_sq_disagreement_rate")), "one path (Thm 4 is about E over paths)"))
        rows.append(("  exact mean-square rate [1/s]", _fmt(report.get("exact_ms_rate_sampled")), "",
                     "second moments of the Markov jump system (continuous time "
                     f"{_fmt(report.get('exact_ms_rate_continuous'), '.4g')}); Thm 4's number is not a bound here"))
        rows.append(("disagreement decay [1/s]", "", _fmt(report.get("measured_speed")), "one path"))
        rows.append(("mode occupancy", _fmt(report["stationary_distribution"], ".3f"), _fmt(report["mode_occupancy"], ".3f"),
                     f"{report['switches']} switches"))
    if "mean_square" in report:
        ms = report["mean_square"]
        rows.append((f"mean-square rate, {ms['runs']} runs", _fmt(ms["predicted_ms_rate_thm4"]),
                     f"{ms['measured_ms_rate']:.4g} +- {ms['measured_ms_rate_bootstrap_sd']:.2g}",
                     f"fit on [{ms['fit_window'][0]:.3g}, {ms['fit_window'][1]:.3g}] s (bootstrap sd; heavy tails "
                     "make it optimistic late in the run)"))
    rows.append(("disagreement e(T)/e(0)", "-> 0", _fmt(report["disagreement_ratio"], ".3g"),
                 f"time to {BAND_RELATIVE:g} e(0): {report['time_to_band']:.4g} s"))
    return rows


def print_comparison(report: dict[str, Any], wall_time: float | None = None, file=sys.stdout) -> None:
    rows = comparison_rows(report)
    head = ("quantity", "predicted", "measured", "")
    widths = [max(len(r[c]) for r in [head, *rows]) for c in range(4)]
    print(f"   {report['engine']} run: {report['num_samples']} samples to T = {report['T']:g} s"
          + (f" in {wall_time:.2f} s" if wall_time is not None else ""), file=file)
    for r in [head, *rows]:
        print("   " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip(), file=file)


# ================================================================================================
# distributed run
# ================================================================================================
def run_distributed(config_path: Path, out_dir: Path, *, T: float | None, mode: str,
                    quiet: bool = False) -> tuple[Path, Path, float]:
    """``scripts/launch.py --record``: one process per node; returns (bag, run_dir, wall time [s]).

    Raises
    ------
    RuntimeError
        The launcher exited non-zero (its summary, naming the failed node, was printed above).
    """
    run_dir = out_dir / "run"
    bag = out_dir / "bag"
    for old in (run_dir, bag):
        if old.exists():
            shutil.rmtree(old)
    cmd = [sys.executable, str(ROOT / "scripts" / "launch.py"), "--config", str(config_path), "--mode", mode,
           "--out", str(run_dir), "--record", str(bag)]
    if T is not None:
        cmd += ["--T", repr(float(T))]
    if quiet:
        cmd.append("--quiet")
    print(f"   distributed run ({mode}): {' '.join(Path(c).name if c.endswith('.py') else c for c in cmd[1:])}",
          flush=True)
    t0 = time.perf_counter()
    rc = subprocess.run(cmd).returncode
    wall = time.perf_counter() - t0
    if rc != 0:
        raise RuntimeError(f"scripts/launch.py exited with status {rc}; node logs are in {run_dir / 'logs'}")
    return bag, run_dir, wall


def compare_with_reference(dist: Trajectory, ref: Trajectory) -> dict[str, float]:
    """max |distributed - reference| per recorded field (both on the same sample grid)."""
    if dist.t.shape != ref.t.shape:
        return {"samples_distributed": int(dist.t.size), "samples_reference": int(ref.t.size)}
    out = {"t": float(np.max(np.abs(dist.t - ref.t))),
           "y": float(np.max(np.abs(dist.y - ref.y))),
           "xi_hat": float(np.max(np.abs(dist.xi_hat - ref.xi_hat))),
           "v": float(np.max(np.abs(dist.v - ref.v)))}
    out["x"] = float(max(np.max(np.abs(a - b)) for a, b in zip(dist.x, ref.x)))
    out["u"] = float(max(np.max(np.abs(a - b)) for a, b in zip(dist.u, ref.u)))
    phis = [np.max(np.abs(a - b)) for a, b in zip(dist.phi, ref.phi) if a.size]
    out["phi"] = float(max(phis)) if phis else 0.0
    return out


# ================================================================================================
# main
# ================================================================================================
def run_experiment(config_path: str | Path, out_root: Path, *, T: float | None = None, plots: bool = True,
                   ms_runs: int = 0, show_progress: bool = False, engine: str = "distributed",
                   mode: str = "lockstep", quiet: bool = False) -> dict[str, Any]:
    """Design, run (distributed + reference), analyse, write files, print; returns the metrics."""
    from consensus_core.analysis.bag_report import analyse_bag, summary_lines

    config_path = Path(config_path).resolve()
    design = load_design(config_path, T=T)
    print_design_summary(design)
    out_dir = out_root / design.config.name
    out_dir.mkdir(parents=True, exist_ok=True)
    ref, ref_wall = run_reference(design, show_progress=show_progress)
    files: list[Path] = []
    if engine == "distributed":
        bag, run_dir, wall = run_distributed(config_path, out_dir, T=T, mode=mode, quiet=quiet)
        analysis = analyse_bag(bag, out_dir / "analysis", namespace=design.config.runtime.namespace,
                               progress=show_progress, figures=plots)
        traj = analysis.run.trajectory
        segs = [sg for sg in analysis.run.topology if sg.valid_from < float(traj.t[-1])]
        report = compute_metrics(design, traj, switch_times=[sg.valid_from for sg in segs],
                                 path_modes=[sg.mode for sg in segs])
        report["engine"] = f"distributed ({mode}, {len(design.agents) + 1} processes), read from the bag"
        report["bag"] = str(bag)
        report["bag_messages"] = int(sum(analysis.run.topic_counts.values()))
        report["wall_time_s"] = wall
        report["reference_wall_time_s"] = ref_wall
        report["max_abs_difference_to_reference"] = compare_with_reference(traj, ref)
        files += [bag, analysis.report_path, *(p for pair in analysis.figures.values() for p in pair)]
        files.append(save_trajectory_npz(ref, out_dir / "reference_trajectory.npz"))
        (out_dir / "metrics.json").write_text(json.dumps(_json_ready(report), indent=2) + "\n")
        (out_dir / "design.yaml").write_text(design.to_yaml())
        files += [out_dir / "metrics.json", out_dir / "design.yaml"]
        print("   offline analysis of the bag:")
        for line in summary_lines(analysis.report, analysis.run):
            print("   " + line)
    else:
        traj, wall = ref, ref_wall
        report = compute_metrics(design, traj)
        report["wall_time_s"] = wall
    if ms_runs and design.switching:
        report["mean_square"] = run_mean_square(design, ms_runs)
    if engine != "distributed":
        files += write_outputs(design, traj, report, out_dir, plots=plots)
    print_comparison(report, report["wall_time_s"])
    diff = report.get("max_abs_difference_to_reference")
    if diff:
        worst = max(v for k, v in diff.items() if not k.startswith("samples"))
        print(f"   distributed vs centralised reference: max |difference| over y, xi_hat, x, phi, v, u = {worst:.3g}"
              + (" (lockstep: expected 0)" if mode == "lockstep" else " (real time: differs by design)"))
    print(f"   wrote {', '.join(str(f.relative_to(out_root)) if f.is_relative_to(out_root) else str(f) for f in files)}"
          f" under {out_root}")
    return report


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", action="append", type=Path,
                    help="experiment YAML (repeatable); default: configs/paper_fixed.yaml and configs/paper_switching.yaml")
    ap.add_argument("--out", type=Path, default=ROOT / "out", help="output root; files go to <out>/<experiment>/ (default: out/)")
    ap.add_argument("--T", type=float, default=None, help="override simulation.T [s]")
    ap.add_argument("--ms-runs", type=int, default=0,
                    help="for switching configs: also estimate the mean-square rate over this many runs (batch engine)")
    ap.add_argument("--engine", choices=("distributed", "reference"), default="distributed",
                    help="distributed ROS 2 run recorded to a bag (default), or the centralised reference only")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="distributed time mode")
    ap.add_argument("--quiet", action="store_true", help="less launcher output")
    ap.add_argument("--no-plots", action="store_true", help="skip the figures")
    ap.add_argument("--progress", action="store_true", help="show sample progress")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configs = args.config or list(DEFAULT_CONFIGS)
    try:
        for cfg in configs:
            run_experiment(cfg, args.out, T=args.T, plots=not args.no_plots, ms_runs=args.ms_runs,
                           show_progress=args.progress, engine=args.engine, mode=args.mode, quiet=args.quiet)
    except ConsensusError as exc:
        print(f"run_example: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        print(f"run_example: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
