#!/usr/bin/env python3
"""Network impairments against theory: the paper's example under increasing delay and loss.

For the paper's design (configs/paper_fixed.yaml, poles {0, -1, -2}) and the same network with poles
{0, -2, -3} (``design.b = [6, 5]``, where the Laplacian modes, not lambda_min(-A), set the undelayed
rate), this script

1. predicts the exact disagreement rate of the delayed linearised network for every delay d = 0..D
   samples and both delay models (``neighbour``: only the neighbours' xi_hat_j delayed; ``difference``:
   the whole difference), and the break point (consensus_core.theory.delay);
2. runs the lockstep closed loop with a fixed delay d (the centralised reference engine, which the
   distributed lockstep run equals bit for bit: tests/test_impairments.py, and checked here once more
   with the in-process distributed runtime) and with a drop probability p, and measures the rate;
3. runs a few points in REAL TIME (all nodes in one process, ``consensus_agent.inprocess``; the delay is
   d h / time_scale wall seconds, the neighbour model);
4. writes ``<out>/impairment_sweep.json`` and ``.png`` (``--publish``: docs/figures/).

Measured rate: the disagreement e = max_i y_i - min_i y_i, its upper envelope over 1 s
(consensus_core.analysis.metrics.envelope: an oscillating decay has an oscillating log), fitted
(metrics.fit_decay_rate) over [t_end / 2, t_end], t_end the first time e reaches 1e-9 (round-off is
near below that) or T: so the slowest mode dominates the window.

Usage: ``python scripts/sweep_impairments.py [--quick] [--publish] [--no-realtime]``
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # small dense eigenproblems: threads only contend

import sys
import time
from pathlib import Path

import numpy as np

from figures_common import CONFIGS, common_parser, print_table, publish_dir, write_json  # scripts/, beside this script

from consensus_core.analysis.plotting import new_figure, save_png
from consensus_core.analysis import metrics
from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConsensusError
from consensus_core.simulation.reference import simulate_reference
from consensus_core.theory import delay as theory

NAME = "impairment_sweep"
FIXED = CONFIGS / "paper_fixed.yaml"
VARIANTS = {"paper (poles 0, -1, -2)": {}, "poles 0, -2, -3": {"design": {"b": [6.0, 5.0]}}}
END_LEVEL = 1e-9
ENVELOPE_S = 1.0


def measured_rate(t: np.ndarray, y: np.ndarray, h: float) -> dict:
    """The rate rule of the module docstring; also the final disagreement."""
    e = metrics.disagreement(y)
    out = {"final_error": float(e[-1])}
    if not np.all(np.isfinite(e)):
        return {**out, "rate": None, "note": "non-finite"}
    n = max(1, int(round(ENVELOPE_S / h)))
    env = metrics.envelope(e, n)
    te = t[: env.size]
    below = np.flatnonzero(env <= END_LEVEL)
    t_end = float(te[below[0]]) if below.size else float(te[-1])
    try:
        fit = metrics.fit_decay_rate(te, env, t_start=t_end / 2, t_end=t_end, floor=0.0)
    except ConsensusError as exc:
        return {**out, "rate": None, "note": str(exc)}
    return {**out, "rate": fit.rate, "window": [fit.t_start, fit.t_end], "r_squared": fit.r_squared}


def lockstep_point(overrides: dict, impairments: dict, T: float) -> dict:
    cfg = load_experiment(FIXED, overrides={**overrides, "simulation": {"T": T}, "impairments": impairments})
    design = design_network(cfg)
    try:
        traj = simulate_reference(design)
    except ConsensusError as exc:          # a diverging run can leave the feedback's domain
        return {"rate": None, "final_error": None, "note": f"{type(exc).__name__}: {exc}"}
    return measured_rate(traj.t, traj.y, cfg.simulation.h)


def realtime_point(overrides: dict, impairments: dict, T: float, time_scale: float, timeout: float) -> dict:
    """One real-time run (all nodes in this process); ``age_samples``: the median and 95th percentile age
    of the neighbour data the agents used, in samples of simulated time (wall age x time_scale / h)."""
    from consensus_agent.inprocess import run_inprocess
    cfg = load_experiment(FIXED, overrides={**overrides, "simulation": {"T": T}, "impairments": impairments,
                                            "runtime": {"mode": "realtime", "time_scale": time_scale}})
    t0 = time.monotonic()
    traj = run_inprocess(design_network(cfg), mode="realtime", timeout=timeout)
    out = measured_rate(traj.t, traj.y, cfg.simulation.h)
    out["wall_s"] = time.monotonic() - t0
    ages = traj.meta.get("neighbor_age") or {}
    scale = time_scale / cfg.simulation.h
    out["age_samples"] = {q: (ages[q] * scale if ages.get(q) is not None else None) for q in ("p50", "p95", "max")}
    return out


def lockstep_equality(overrides: dict, impairments: dict, T: float, timeout: float) -> dict:
    """The distributed lockstep run (in process) against the reference: max |difference| of y, xi_hat, v."""
    from consensus_agent.inprocess import run_inprocess
    design = design_network(load_experiment(FIXED, overrides={**overrides, "simulation": {"T": T},
                                                               "impairments": impairments}))
    ref = simulate_reference(design)
    run = run_inprocess(design, mode="lockstep", timeout=timeout)
    return {"T": T, "impairments": impairments,
            "max_abs_difference": max(float(np.abs(getattr(run, f) - getattr(ref, f)).max())
                                      for f in ("y", "xi_hat", "v"))}


def main(argv: list[str] | None = None) -> int:
    p = common_parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--no-realtime", action="store_true", help="skip the real-time and distributed runs")
    p.add_argument("--replot", type=Path, default=None, metavar="JSON",
                   help="only draw the figure from an earlier impairment_sweep.json")
    p.add_argument("--reuse-lockstep", type=Path, default=None, metavar="JSON",
                   help="take the predictions and lockstep results from an earlier impairment_sweep.json "
                        "(they are deterministic) and run only the real-time and distributed part")
    p.add_argument("--T", type=float, default=30.0, help="horizon of the lockstep runs [s] (default 30)")
    p.add_argument("--T-realtime", type=float, default=8.0, help="horizon of the real-time runs [s]")
    p.add_argument("--time-scale", type=float, default=0.25,
                   help="real-time runs: simulated s per wall s (default 0.25: 125 ticks/s for the 5 agents "
                        "in one process, which a loaded 2-core machine keeps up with)")
    args = p.parse_args(argv)
    if args.replot is not None:
        import json
        save_png(_figure(json.loads(args.replot.read_text())), args.out, NAME, publish_to=publish_dir(args))
        return 0
    T = 6.0 if args.quick else args.T
    h = load_experiment(FIXED).simulation.h
    D = {"neighbour": 100, "difference": 60}
    meas_d = {"neighbour": [0, 10, 20, 40, 60, 80, 100], "difference": [0, 10, 20, 30, 40, 45, 50, 55]}
    drops = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    if args.quick:
        D = {"neighbour": 20, "difference": 20}
        meas_d = {"neighbour": [0, 20], "difference": [0, 20]}
        drops = [0.0, 0.3]
    result: dict = {"config": str(FIXED.relative_to(FIXED.parents[1])), "h": h, "T": T, "variants": {}}
    if args.reuse_lockstep is not None:
        import json
        result = json.loads(args.reuse_lockstep.read_text())
        result.pop("realtime", None)
        result.pop("distributed_lockstep", None)
    for label, ov in VARIANTS.items():
        if args.reuse_lockstep is not None:
            break
        design = design_network(load_experiment(FIXED, overrides=ov))
        var = {"overrides": ov, "models": {}}
        for model in ("neighbour", "difference"):
            tic = time.monotonic()
            curve = theory.rate_curve(design, h=h, delays=range(D[model] + 1), model=model)
            bp = next((c.delay for c in curve if not c.converges), None)
            print(f"[{label}] {model}: predicted curve d = 0..{D[model]} in {time.monotonic() - tic:.1f} s, "
                  f"break point {bp if bp is not None else f'none up to {D[model]}'}", flush=True)
            rows = []
            for d in meas_d[model]:
                m = lockstep_point(ov, {"delay": d, "model": model}, T)
                rows.append({"delay": d, "predicted": curve[d].rate, **m})
            var["models"][model] = {"delays": list(range(D[model] + 1)), "predicted": [c.rate for c in curve],
                                    "break_point": bp, "searched_up_to": D[model], "lockstep": rows}
            print_table(rows, ["delay", "predicted", "rate", "final_error"], title=f"{label}, {model}, lockstep")
        var["drop"] = [{"drop": q, **lockstep_point(ov, {"drop": q, "seed": 1}, T)} for q in drops]
        print_table(var["drop"], ["drop", "rate", "final_error"], title=f"{label}, drop, lockstep (no prediction)")
        result["variants"][label] = var
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / f"{NAME}.json", result)          # the lockstep part, in case a real-time run fails
    if not args.no_realtime:
        ov = VARIANTS["poles 0, -2, -3"]
        Tr = 3.0 if args.quick else args.T_realtime
        rt_delays = [0, 20] if args.quick else [0, 20, 40, 80]
        rt = []
        for d in rt_delays:
            m = realtime_point(ov, {"delay": d}, Tr, args.time_scale, args.timeout)
            rt.append({"delay": d, "delay_wall_s": d * h / args.time_scale,
                       "predicted_lockstep": result["variants"]["poles 0, -2, -3"]["models"]["neighbour"]
                       ["predicted"][d],
                       # the same horizon and fit window in lockstep: what the real-time run is compared with
                       "lockstep_same_T": lockstep_point(ov, {"delay": d}, Tr)["rate"], **m})
        rt_drop = [{"drop": q, "lockstep_same_T": lockstep_point(ov, {"drop": q, "seed": 1}, Tr)["rate"],
                    **realtime_point(ov, {"drop": q, "seed": 1}, Tr, args.time_scale, args.timeout)}
                   for q in ([0.3] if args.quick else [0.2, 0.5])]
        result["realtime"] = {"variant": "poles 0, -2, -3", "model": "neighbour", "T": Tr,
                              "time_scale": args.time_scale, "delay": rt, "drop": rt_drop}
        for r in rt + rt_drop:
            r["age_p50"], r["age_p95"] = r["age_samples"]["p50"], r["age_samples"]["p95"]
        print_table(rt, ["delay", "delay_wall_s", "predicted_lockstep", "lockstep_same_T", "rate", "final_error",
                         "age_p50", "age_p95"], title="real time, neighbour model (ages of the data used, in samples)")
        print_table(rt_drop, ["drop", "lockstep_same_T", "rate", "final_error", "age_p50", "age_p95"],
                    title="real time, drop")
        result["distributed_lockstep"] = lockstep_equality(ov, {"delay": 20, "model": "difference", "drop": 0.2,
                                                                "seed": 3}, 1.0 if args.quick else 5.0,
                                                           args.timeout)
        print(f"distributed lockstep vs reference: {result['distributed_lockstep']}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / f"{NAME}.json", result)
    save_png(_figure(result), args.out, NAME, publish_to=publish_dir(args))
    return 0


def _figure(result: dict):
    fig = new_figure(11.0, 7.6)
    axes = fig.subplots(2, 2)
    colours = {"neighbour": "tab:blue", "difference": "tab:red"}
    h = result["h"]
    for ax, (label, var) in zip(axes[0], result["variants"].items()):
        for model, mv in var["models"].items():
            c = colours[model]
            ax.plot(mv["delays"], mv["predicted"], color=c, lw=1.4, label=f"{model}: predicted (exact)")
            pts = [(r["delay"], r["rate"]) for r in mv["lockstep"] if r["rate"] is not None]
            if pts:
                ax.plot(*zip(*pts), "o", color=c, ms=5, mfc="none", label=f"{model}: measured, lockstep")
            if mv["break_point"] is not None:
                ax.axvline(mv["break_point"], color=c, ls=":", lw=1.2,
                           label=f"{model}: break point d = {mv['break_point']}")
        rt = result.get("realtime")
        if rt is not None and rt["variant"] == label:
            ok = [r for r in rt["delay"] if r["rate"] is not None and r["age_samples"]["p50"] is not None]
            if ok:     # at the median age of the data the agents used (bar: up to its 95th percentile)
                x = np.array([r["age_samples"]["p50"] for r in ok])
                x95 = np.array([r["age_samples"]["p95"] for r in ok])
                ax.errorbar(x, [r["rate"] for r in ok], xerr=[np.zeros_like(x), x95 - x], fmt="s",
                            color="tab:green", ms=6, capsize=2,
                            label=f"neighbour: real time (T = {rt['T']:g} s), at the median age used")
                ax.plot([r["delay"] for r in ok], [r["lockstep_same_T"] for r in ok], "x", color="tab:green",
                        ms=7, label=f"neighbour: lockstep, same T = {rt['T']:g} s fit window")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlim(-3, max(max(mv["delays"]) for mv in var["models"].values()) + 3)   # age bars may go beyond
        ax.set_xlabel(f"delay d [samples of h = {h:g} s]")
        ax.set_ylabel("disagreement decay rate [1/s]")
        ax.set_title(label)
        ax.legend(fontsize=7)
    ax = axes[1][0]
    for (label, var), mk in zip(result["variants"].items(), ("o", "^")):
        r0 = var["drop"][0]["rate"]
        pts = [(r["drop"], r["rate"] / r0) for r in var["drop"] if r["rate"] is not None]
        if pts:
            ax.plot(*zip(*pts), mk + "-", ms=5, label=f"{label}: lockstep (T = {result['T']:g} s)")
    rt = result.get("realtime")
    if rt is not None:
        d0 = next((r for r in rt["delay"] if r["delay"] == 0 and r["rate"] is not None), None)
        if d0 is not None:
            pts = [(0.0, 1.0)] + [(r["drop"], r["rate"] / d0["rate"]) for r in rt["drop"] if r["rate"] is not None]
            ax.plot(*zip(*pts), "s", color="tab:green", ms=6,
                    label=f"{rt['variant']}: real time (T = {rt['T']:g} s)")
    ax.axhline(1.0, ls=":", lw=1, color="gray")
    ax.set_xlabel("drop probability p (no exact prediction)")
    ax.set_ylabel("rate / rate at p = 0 (same mode)")
    ax.set_title("loss (the newest delivered sample is held)")
    ax.legend(fontsize=7)
    ax = axes[1][1]
    for (label, var), ls in zip(result["variants"].items(), ("-", "--")):
        for model, mv in var["models"].items():
            pts = [(r["delay"], r["final_error"]) for r in mv["lockstep"] if r["final_error"]]
            if pts:
                ax.semilogy(*zip(*pts), "o" + ls, color=colours[model], ms=4, label=f"{label}, {model}")
    ax.set_xlabel("delay d [samples]")
    ax.set_ylabel(f"consensus error max y - min y at T = {result['T']:g} s")
    ax.set_title("final consensus error, lockstep")
    ax.legend(fontsize=7)
    return fig


if __name__ == "__main__":
    sys.exit(main())
