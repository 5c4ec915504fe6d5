#!/usr/bin/env python3
"""Coupling-strength sweep (the paper's Fig. "mu_change"): distributed runs of configs/paper_fixed.yaml.

For each mu (default 1, 0.1, 0.01; q1 = r_hat = 1) one multi-process lockstep run (scripts/launch.py,
one OS process per agent + topology manager + recorder) is recorded to a bag; everything below is
measured FROM THE BAG:

* outputs y_i(t) of all agents, one panel per mu;
* the disagreement max_ij |y_i - y_j| on a log scale with the fitted rate and the predicted slope;
* ``mu_sweep.json``: per mu the predicted consensus speed (Thm 2, eq. 13, and the exact sampled-data
  rate for the run's h), the fitted rate, relative errors, predicted vs measured agreement value, the
  centralised reference's fitted rate on the same configuration, and the exact linearized network's
  rate on the fit window and on a late window (which separates finite-window bias from model error).

Horizons: the disagreement needs ~3 decades to give a clean slope; at 0.015/s that is ~500 s. The long
runs use h = 0.05 s with 2 RK4 substeps instead of h = 0.01 s / 4: the ZOH moves the exact sampled-data
rate by +0.38% (mu = 0.1) and +0.04% (mu = 0.01) against continuous time (computed here, column
``speed_sampled``), far below the ~1.5% finite-window bias of the fit; and the disagreement with RK4 at dt = 0.025 s
differs from that with 4x as many substeps by < 1e-7 relative (column ``rk4_rel_diff_vs_4x_substeps``,
over the first 120 s).

Usage::

    python scripts/fig_mu_sweep.py [--out DIR] [--quick] [--publish] [--mu 1 0.1] [--T 20]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import figures_common as fc  # scripts/, beside this script
from consensus_agent.launch.recorded import run_distributed
from consensus_core.analysis.distributed import reference_check
from consensus_core.analysis.plotting import draw_log_decay, draw_outputs, new_figure, save_png
from consensus_core.theory.linear_network import disagreement_series
from consensus_core.analysis import metrics
from consensus_core.simulation.reference import simulate_reference

NAME = "mu_sweep"
CONFIG = fc.CONFIGS / "paper_fixed.yaml"
#: (T [s], h [s], substeps) per mu of the full run
SETTINGS = {1.0: (20.0, 0.01, 4), 0.1: (120.0, 0.05, 2), 0.01: (500.0, 0.05, 2)}
QUICK_T = 5.0
#: The paper gives no number for this sweep; its text (speed = min(1.5 mu sqrt(q1 r_hat), lambda_min(-A))
#: with its claim lambda_min(-A) = 2) implies min(1.5 mu, 2).
PAPER_LAMBDA_MIN_NEG_A = 2.0


def settings_for(mu: float, *, quick: bool, T: float | None) -> tuple[float, float, int]:
    T0, h, sub = SETTINGS.get(mu, (max(20.0, 5.0 / mu), 0.05, 2))
    if quick:
        T0, h, sub = QUICK_T, 0.05, 2
    return (T if T is not None else T0), h, sub


def late_window_rate(design, speed: float, h: float, fit) -> dict:
    """Rate of the exact linearized network on the bag's fit window and on a late window.

    The late window [30/speed, 60/speed] is long after the competing modes have died out, so a fitted
    rate there is the asymptotic one; the window of the bag reproduces the bag's fit if the only
    difference to the prediction is the finite-window bias.
    """
    t_late = 60.0 / speed
    t, e = disagreement_series(design, h=h, num_samples=int(round(t_late / h)))
    same = metrics.fit_decay_rate(t, e, t_start=fit.t_start, t_end=fit.t_end) if fit is not None else None
    late = metrics.fit_decay_rate(t, e, t_start=0.5 * t_late, t_end=t_late, floor=0.0)
    return {"linear_rate_on_bag_window": None if same is None else same.rate,
            "linear_rate_late_window": late.rate, "late_window": [late.t_start, late.t_end]}


def rk4_check(design, T: float, h: float, substeps: int) -> float:
    """Max relative difference of the disagreement between ``substeps`` and 4x as many RK4 substeps.

    Over [0, min(T, 120)] s with the same h (the ZOH is part of the scheme and of the prediction
    ``speed_sampled``; this isolates the integrator's error).
    """
    Tc = min(T, 120.0)
    a = simulate_reference(design, T=Tc, h=h, substeps=substeps)
    b = simulate_reference(design, T=Tc, h=h, substeps=4 * substeps)
    ea, eb = metrics.disagreement(a.y), metrics.disagreement(b.y)
    return float(np.max(np.abs(ea - eb) / eb))


def main(argv: list[str] | None = None) -> int:
    p = fc.common_parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--mu", type=float, nargs="+", default=sorted(SETTINGS, reverse=True), help="coupling strengths")
    p.add_argument("--T", type=float, help="horizon for every run [s] (default per mu: 20, 120, 500)")
    args = p.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)

    rows, runs, refs = [], [], []
    with fc.Timer() as total:
        for mu in args.mu:
            T, h, sub = settings_for(mu, quick=args.quick, T=args.T)
            label = f"mu={mu:g}"
            run = run_distributed(CONFIG, out / "runs" / f"mu_{mu:g}", label=label, timeout=args.timeout,
                                     inprocess=args.inprocess,
                                     overrides={"design.mu": mu, "simulation.T": T, "simulation.h": h,
                                                "simulation.substeps": sub})
            with fc.Timer() as tref:
                ref = reference_check(run)
            pred = run.design.predictions
            rep = run.report
            lin = late_window_rate(run.design, pred["predicted_speed"], h, rep.fit)
            paper = min(1.5 * mu, PAPER_LAMBDA_MIN_NEG_A)
            row = {
                "mu": mu, "T": T, "h": h, "substeps": sub,
                "paper_implied": paper,
                **fc.speed_fields(run, ref),
                **lin,
                "rk4_rel_diff_vs_4x_substeps": rk4_check(run.design, T, h, sub) if h > 0.01 else None,
                "agreement_predicted": pred.get("predicted_agreement"),
                "agreement_measured": float(rep.final_agreement[0]),
                "agreement_error": rep.agreement_error,
                "final_disagreement": float(rep.disagreement[-1]),
                "wall_time_s": run.wall_time_s, "run_time_s": run.run_time_s, "reference_time_s": tref.seconds,
            }
            rows.append(row)
            runs.append(run)
            refs.append(ref)
            fc.print_table([row], ["mu", "speed_formula", "speed_sampled", "fit_bag", "rel_err_formula",
                                   "fit_reference", "linear_rate_late_window", "agreement_error", "wall_time_s"],
                           title=f"[{label}] measured")

        fig = new_figure(4.0 * len(runs), 6.4)
        axes = fig.subplots(2, len(runs), squeeze=False)
        for c, (run, row) in enumerate(zip(runs, rows)):
            stride = max(1, run.t.size // 4000)
            names = run.recorded.trajectory.agent_names
            draw_outputs(axes[0, c], run.t[::stride], run.y[::stride], names, legend=False,
                            title=f"mu = {row['mu']:g}: outputs (bag, {len(names)} processes)")
            axes[0, c].axhline(row["agreement_predicted"], color="0.4", lw=0.8, ls="--")
            slopes = {"Thm 2 (eq. 13)": row["speed_formula"]}
            if abs(row["paper_implied"] - row["speed_formula"]) > 1e-9:
                slopes["paper's lambda_min(-A)=2 claim"] = row["paper_implied"]
            draw_log_decay(axes[1, c], run.t, run.report.disagreement, fit=run.report.fit, slopes=slopes,
                              stride=stride, title=f"mu = {row['mu']:g}: disagreement")
        fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=len(names),
                   fontsize="small", frameon=False)
        fig.suptitle("Coupling-strength sweep, paper_fixed.yaml (q1 = r_hat = 1), distributed lockstep runs")
        png = save_png(fig, out, NAME, publish_to=fc.publish_dir(args))

    result = {
        "figure": str(png),
        "config": str(CONFIG.relative_to(fc.ROOT)),
        "quick": args.quick,
        "lambda_min_L": runs[0].design.predictions.get("lambda_min_L"),
        "lambda_min_neg_A": runs[0].design.predictions.get("lambda_min_neg_A"),
        "rows": rows,
        "runs": [r.summary() for r in runs],
        "total_wall_time_s": total.seconds,
    }
    fc.write_json(out / f"{NAME}.json", result)
    fc.print_table(rows, ["mu", "T", "h", "paper_implied", "speed_formula", "speed_sampled", "fit_bag",
                          "rel_err_formula", "fit_reference", "linear_rate_on_bag_window",
                          "linear_rate_late_window", "rk4_rel_diff_vs_4x_substeps", "agreement_predicted", "agreement_measured",
                          "wall_time_s"],
                   title=f"\n{NAME}: predicted vs measured (total {total.seconds:.0f} s)")
    print(f"wrote {out / (NAME + '.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
