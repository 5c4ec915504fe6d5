#!/usr/bin/env python3
"""Run the paper's example (Section V) end to end: distributed ROS 2 run, bag, offline analysis, plots.

For each configuration (default: configs/paper_fixed.yaml and configs/paper_switching.yaml):

1. design the network (:func:`consensus_core.design.network_design.design_network`) and print a summary
   (r, relative degrees, nu, K, predicted speed / agreement or the Thm 4 rate);
2. run it distributed with :func:`consensus_agent.launch.run_experiment` (``record=True``; what
   ``scripts/launch.py --record`` does, in this process): one OS process per agent plus the topology
   manager (lockstep by default), recorded by the recorder node into ``<out>/<experiment>/bag``;
3. analyse the bag offline (:func:`consensus_core.analysis.bag_report.analyse_bag` with the design):
   ``analysis/report.json`` and the figures ``analysis/{outputs,disagreement,topology}.{png,svg}``, all
   read back from the bag;
4. run the centralised reference (:func:`consensus_core.simulation.reference.simulate_reference`) with the same
   configuration and seed, and compare: in lockstep mode the distributed run must equal it;
5. print predicted (theory) vs measured (bag) vs reference side by side
   (:mod:`consensus_core.analysis.comparison`) and write ``metrics.json``
   (:meth:`~consensus_core.analysis.run_report.RunReport.headline` plus the run's facts).

The numbers all come from ``consensus_core.analysis``; this script only strings the steps together.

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
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from consensus_core.analysis.comparison import comparison_rows, format_rows, trajectory_difference
from consensus_core.analysis.run_report import RunReport
from consensus_core.config import load_experiment
from consensus_core.design.network_design import NetworkDesign, design_network
from consensus_core.errors import ConsensusError
from consensus_core.jsonio import write_json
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
    if design.p > 1:
        return _design_summary_mimo(design)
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


def _design_summary_mimo(design: NetworkDesign) -> dict[str, Any]:
    """:func:`design_summary` of a network with p > 1 output channels (Section IV): one entry per channel."""
    d = design.config.design
    chans = [{"r": c.r, "b": list(c.target.b), "poles": [0.0, *c.target.poles], "nu": c.target.nu.tolist(),
              "K": c.gain.K.ravel().tolist(), **pred}
             for c, pred in zip(design.channels, design.predictions["channels"])]
    return {
        "experiment": design.config.name,
        "agents": [a.name for a in design.agents],
        "p": design.p,
        "r": [c.r for c in design.channels],
        "relative_degrees": [list(a.relative_degrees) for a in design.agents],
        "inputs": [a.lin.m for a in design.agents],
        "channels": chans,
        "gain": d.gain, "mu": design.mu, "q1": d.q1, "r_hat": d.r_hat,
        "graphs": list(design.graph_names),
        "stationary_distribution": design.stationary.tolist(),
        "simulation": {"T": design.config.simulation.T, "h": design.config.simulation.h,
                       "substeps": design.config.simulation.substeps, "seed": design.config.simulation.seed},
        **{k: v for k, v in design.predictions.items() if k != "channels"},
    }


def print_design_summary(design: NetworkDesign, file=sys.stdout) -> None:
    s = design_summary(design)
    p = design.predictions
    print(f"== {s['experiment']}: {design.config.description}", file=file)
    if design.p > 1:
        print(f"   agents {s['agents']} with m_i = {s['inputs']} inputs, p = {s['p']} outputs, relative degrees "
              f"(r_i1..r_ip) {s['relative_degrees']}, r_l = max_i r_il = {s['r']}", file=file)
        for l, c in enumerate(s["channels"]):
            print(f"   channel {l}: poles {c['poles']}, nu = {c['nu']}, K = {c['K']}; predicted speed "
                  f"{c['predicted_speed']:.6g} 1/s (sampled-data {c['predicted_speed_sampled']:.6g} 1/s), "
                  f"agreement y* = {c['predicted_agreement']:.6g}", file=file)
        print(f"   gain ({s['gain']}), mu = {s['mu']:g}, q1 = {s['q1']:g}, r_hat = {s['r_hat']:g}; graphs {s['graphs']}",
              file=file)
        return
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


# ================================================================================================
# console report
# ================================================================================================
def print_comparison(report: RunReport, facts: dict[str, Any], mean_square: dict | None = None,
                     file=sys.stdout) -> None:
    rows = comparison_rows(report, mean_square=mean_square, band_relative=BAND_RELATIVE)
    wall = facts.get("wall_time_s")
    print(f"   {facts['engine']} run: {report.t.size - 1} samples to T = {float(report.t[-1]):g} s"
          + (f" in {wall:.2f} s" if wall is not None else ""), file=file)
    for line in format_rows(rows):
        print("   " + line, file=file)


# ================================================================================================
# distributed run
# ================================================================================================
def run_distributed(config_path: Path, out_dir: Path, *, T: float | None, mode: str,
                    quiet: bool = False) -> tuple[Path, Path, float]:
    """One process per node, recorded (:func:`consensus_agent.launch.run_experiment`, ``record=True``);
    returns (bag, run_dir, wall time [s]).

    Raises
    ------
    RuntimeError
        The run ended with a non-zero status (its summary, naming the failed node, was printed above).
    PlanError
        Bad input (exit status 2 of the command line).
    """
    from consensus_agent.launch import RunPlan, run_experiment

    run_dir = out_dir / "run"
    bag = out_dir / "bag"
    for old in (run_dir, bag):
        if old.exists():
            shutil.rmtree(old)
    plan = RunPlan(config=config_path, T=T, mode=mode, out=run_dir, record=True, bag=bag, quiet=quiet)
    print(f"   distributed run ({mode}): consensus_agent.launch.run_experiment(config={config_path.name}, "
          f"record={bag})", flush=True)
    t0 = time.perf_counter()
    result = run_experiment(plan)
    wall = time.perf_counter() - t0
    if result.exit_status != 0:
        raise RuntimeError(f"the distributed run ended with status {result.exit_status}; node logs are in "
                           f"{run_dir / 'logs'}")
    return bag, run_dir, wall


# ================================================================================================
# main
# ================================================================================================
def run_config(config_path: str | Path, out_root: Path, *, T: float | None = None, plots: bool = True,
                   ms_runs: int = 0, show_progress: bool = False, engine: str = "distributed",
                   mode: str = "lockstep", quiet: bool = False) -> dict[str, Any]:
    """Design, run (distributed + reference), analyse, write files, print; returns the metrics."""
    from consensus_core.analysis.bag_report import analyse_bag, summary_lines, write_figures
    from consensus_core.analysis.run_report import analyse_trajectory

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
                               progress=show_progress, figures=plots, design=design, band_relative=BAND_RELATIVE)
        report = analysis.report
        facts: dict[str, Any] = {
            "engine": f"distributed ({mode}, {len(design.agents) + 1} processes), read from the bag",
            "bag": str(bag), "bag_messages": int(sum(analysis.run.topic_counts.values())),
            "wall_time_s": wall, "reference_wall_time_s": ref_wall,
            "max_abs_difference_to_reference": trajectory_difference(analysis.run.trajectory, ref)}
        files += [bag, analysis.report_path, *(p for pair in analysis.figures.values() for p in pair)]
        save_npz(ref, out_dir / "reference_trajectory.npz")
        files.append(out_dir / "reference_trajectory.npz")
        print("   offline analysis of the bag:")
        for line in summary_lines(analysis.report, analysis.run):
            print("   " + line)
    else:
        traj = ref
        report = analyse_trajectory(traj, design=design, band_relative=BAND_RELATIVE)
        facts = {"engine": traj.meta.get("engine"), "wall_time_s": ref_wall}
        save_npz(traj, out_dir / "trajectory.npz")
        files.append(out_dir / "trajectory.npz")
        if plots:
            from consensus_core.analysis.run_report import path_segments

            segs = (path_segments(traj.meta["switch_times"], traj.meta["path_modes"], float(traj.t[-1]), design)
                    if design.switching else ())
            figs = write_figures(traj, report, out_dir, topology=segs, name=design.config.name)
            files += [p for pair in figs.values() for p in pair]
    mean_square = None
    if ms_runs and design.switching:
        from consensus_core.analysis.mean_square import mean_square_estimate

        mean_square = mean_square_estimate(design, ms_runs)
    metrics_json = {**report.headline(), **facts, **({"mean_square": mean_square} if mean_square else {})}
    files.append(write_json(out_dir / "metrics.json", metrics_json))
    (out_dir / "design.yaml").write_text(design.to_yaml())
    files.append(out_dir / "design.yaml")
    print_comparison(report, facts, mean_square)
    diff = facts.get("max_abs_difference_to_reference")
    if diff:
        worst = max(v for k, v in diff.items() if not k.startswith("samples"))
        print(f"   distributed vs centralised reference: max |difference| over y, xi_hat, x, phi, v, u = {worst:.3g}"
              + (" (lockstep: expected 0)" if mode == "lockstep" else " (real time: differs by design)"))
    print(f"   wrote {', '.join(str(f.relative_to(out_root)) if f.is_relative_to(out_root) else str(f) for f in files)}"
          f" under {out_root}")
    return metrics_json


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
    from consensus_agent.launch import LaunchError, PlanError

    args = build_parser().parse_args(argv)
    configs = args.config or list(DEFAULT_CONFIGS)
    try:
        for cfg in configs:
            run_config(cfg, args.out, T=args.T, plots=not args.no_plots, ms_runs=args.ms_runs,
                           show_progress=args.progress, engine=args.engine, mode=args.mode, quiet=args.quiet)
    except (ConsensusError, PlanError) as exc:
        print(f"run_example: error: {exc}", file=sys.stderr)
        return 2
    except (RuntimeError, LaunchError) as exc:
        print(f"run_example: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
