#!/usr/bin/env python3
"""Riccati-weight sweep (the paper's Fig. "q1_change"): q1 in {1, 10, 100}, mu = r_hat = 1.

Distributed multi-process lockstep runs of configs/paper_fixed.yaml, each recorded to a bag and
measured from the bag (outputs, log disagreement with fitted and predicted slopes, ``q1_sweep.json``).

Thm 2 (eq. 13): speed = min{ mu sqrt(q1 r_hat) B^T nu Re lambda_min(L), lambda_min(-A) }
= min{ 1.5 sqrt(q1), lambda_min(-A) } on our graph (Re lambda_min(L) = 1.5, B^T nu = 1).
The paper's b2 = 2, b3 = 3 give A the poles {0, -1, -2}, so lambda_min(-A) = 1 (the paper says 2) and
the speed saturates at 1.0/s for EVERY q1 >= 1; the paper states 1.5 (q1 = 1) and 2 (q1 = 10, 100).

Clearly labelled extra runs (``--extra``, on by default in the full run) show what the q1 sweep looks
like when lambda_min(-A) is NOT the bottleneck at q1 = 1:

* poles {-2, -3} (b2 = 6, b3 = 5): lambda_min(-A) = 2, speeds 1.5, 2, 2: the paper's stated numbers;
* poles {-3, -4} (b2 = 12, b3 = 7): lambda_min(-A) = 3, speeds 1.5, 3, 3 (the min structure of eq. 13).

Usage::

    python scripts/fig_q1_sweep.py [--out DIR] [--quick] [--publish] [--q1 1 10] [--T 20] [--no-extra]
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

NAME = "q1_sweep"
CONFIG = fc.CONFIGS / "paper_fixed.yaml"
Q1_VALUES = (1.0, 10.0, 100.0)
#: the paper's statement for its q1 sweep (Section V.A)
PAPER_STATED = {1.0: 1.5, 10.0: 2.0, 100.0: 2.0}
#: pole sets: label -> (b2, b3), poles (for the labels), horizon of the full run [s]
VARIANTS = {
    "paper b=(2,3): poles {-1,-2}": ((2.0, 3.0), (-1.0, -2.0), 20.0),
    "extra: poles {-2,-3}, b=(6,5)": ((6.0, 5.0), (-2.0, -3.0), 12.0),
    "extra: poles {-3,-4}, b=(12,7)": ((12.0, 7.0), (-3.0, -4.0), 12.0),
}
PAPER_VARIANT = next(iter(VARIANTS))
QUICK_T = 4.0


def speed_curve(q1: np.ndarray, lam_L: float, lam_A: float) -> np.ndarray:
    """Eq. (13) with mu = r_hat = 1 and B^T nu = 1: min(lam_L sqrt(q1), lam_A)."""
    return np.minimum(lam_L * np.sqrt(q1), lam_A)


def main(argv: list[str] | None = None) -> int:
    p = fc.common_parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--q1", type=float, nargs="+", default=list(Q1_VALUES), help="q1 values")
    p.add_argument("--T", type=float, help="horizon of every run [s] (default 20 s, extras 12 s)")
    p.add_argument("--no-extra", dest="extra", action="store_false", help="only the paper's poles")
    args = p.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    variants = list(VARIANTS) if (args.extra and not args.quick) else [PAPER_VARIANT]

    rows, runs = [], {}
    with fc.Timer() as total:
        for variant in variants:
            b, poles, T_full = VARIANTS[variant]
            T = args.T if args.T is not None else (QUICK_T if args.quick else T_full)
            for q1 in args.q1:
                label = f"q1={q1:g} poles{poles}"
                tag = f"q1_{q1:g}_b_{b[0]:g}_{b[1]:g}"
                run = run_distributed(CONFIG, out / "runs" / tag, label=label, timeout=args.timeout,
                                         inprocess=args.inprocess,
                                         overrides={"design.q1": q1, "design.b": list(b), "simulation.T": T})
                ref = reference_check(run)
                pred, rep = run.design.predictions, run.report
                fit_rate = rep.fit.rate if rep.fit is not None else None
                speed = pred["predicted_speed"]
                t_late = 60.0 / speed  # late window [30, 60] / speed: competing modes have died out
                h = run.design.config.simulation.h
                tl, el = disagreement_series(run.design, h=h, num_samples=int(round(t_late / h)))
                late = metrics.fit_decay_rate(tl, el, t_start=0.5 * t_late, t_end=t_late, floor=0.0)
                same = metrics.fit_decay_rate(tl, el, t_start=rep.fit.t_start, t_end=rep.fit.t_end) \
                    if rep.fit is not None else None
                row = {
                    "variant": variant, "poles": list(poles), "b": list(b), "q1": q1, "T": T, "h": h,
                    "paper_stated": PAPER_STATED.get(q1) if variant == PAPER_VARIANT else None,
                    "coupling_term": 1.5 * np.sqrt(q1),  # mu sqrt(q1 r_hat) B^T nu Re lambda_min(L)
                    "lambda_min_neg_A": pred["lambda_min_neg_A"],
                    **fc.speed_fields(run, ref),
                    "rel_err_paper": fc.rel_error(fit_rate, PAPER_STATED.get(q1)) if variant == PAPER_VARIANT else None,
                    "linear_rate_on_bag_window": None if same is None else same.rate,
                    "linear_rate_late_window": late.rate,
                    "agreement_predicted": pred.get("predicted_agreement"),
                    "agreement_error": rep.agreement_error,
                    "wall_time_s": run.wall_time_s,
                }
                rows.append(row)
                runs[(variant, q1)] = run
                fc.print_table([row], ["q1", "poles", "paper_stated", "speed_formula", "speed_sampled", "fit_bag",
                                       "rel_err_formula", "fit_reference", "linear_rate_late_window", "wall_time_s"],
                               title=f"[{label}] measured")

        # ---- figure 1: the paper's sweep (outputs and disagreement per q1, from the bags)
        qs = list(args.q1)
        fig = new_figure(4.0 * len(qs), 6.4)
        axes = fig.subplots(2, len(qs), squeeze=False)
        for c, q1 in enumerate(qs):
            run = runs[(PAPER_VARIANT, q1)]
            row = next(r for r in rows if r["variant"] == PAPER_VARIANT and r["q1"] == q1)
            names = run.recorded.trajectory.agent_names
            draw_outputs(axes[0, c], run.t, run.y, names, legend=False,
                            title=f"q1 = {q1:g}: outputs (bag)")
            axes[0, c].axhline(row["agreement_predicted"], color="0.4", lw=0.8, ls="--")
            slopes = {"Thm 2 (eq. 13)": row["speed_formula"]}
            if row["paper_stated"] is not None:
                slopes["paper's stated speed"] = row["paper_stated"]
            draw_log_decay(axes[1, c], run.t, run.report.disagreement, fit=run.report.fit, slopes=slopes,
                              title=f"q1 = {q1:g}: disagreement\neq. 13 = min(1.5 sqrt(q1), lambda_min(-A))"
                                    f" = min({row['coupling_term']:.3g}, {row['lambda_min_neg_A']:g})")
        fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=len(names),
                   fontsize="small", frameon=False)
        fig.suptitle("q1 sweep, paper_fixed.yaml (b2 = 2, b3 = 3: poles 0, -1, -2; mu = r_hat = 1), "
                     "distributed lockstep runs")
        pngs = [save_png(fig, out, NAME, publish_to=fc.publish_dir(args))]

        # ---- figure 2 (extra): eq. 13's min structure over pole sets
        extra = [v for v in variants if v != PAPER_VARIANT]
        fig = new_figure(4.6 * (1 + len(extra)), 4.2)
        axes = fig.subplots(1, 1 + len(extra), squeeze=False)[0]
        ax = axes[0]
        qgrid = np.logspace(-1, 3, 200)
        for n, variant in enumerate(variants):
            _, poles, _ = VARIANTS[variant]
            lam_A = -max(poles)
            ax.loglog(qgrid, speed_curve(qgrid, 1.5, lam_A), color=f"C{n}", lw=1.2,
                      label=f"eq. 13, {variant}")
            pts = [r for r in rows if r["variant"] == variant]
            ax.loglog([r["q1"] for r in pts], [r["fit_bag"] for r in pts], "o", color=f"C{n}", ms=6,
                      label="measured (bag)" if n == 0 else None)
        ax.loglog(list(PAPER_STATED), list(PAPER_STATED.values()), "x", color="k", ms=9, mew=2,
                  label="paper's stated speeds")
        ax.loglog(qgrid, 1.5 * np.sqrt(qgrid), color="0.6", ls=":", lw=1, label="1.5 sqrt(q1)")
        ax.set_ylim(0.4, 6)
        ax.set_yticks([0.5, 1, 1.5, 2, 3, 4, 5], ["0.5", "1", "1.5", "2", "3", "4", "5"])
        ax.minorticks_off()
        ax.set_xlabel("q1")
        ax.set_ylabel("consensus speed [1/s]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="x-small", loc="lower right")
        ax.set_title("speed = min(1.5 sqrt(q1), lambda_min(-A))", fontsize="medium")
        for ax, variant in zip(axes[1:], extra):
            for n, q1 in enumerate(qs):
                run = runs[(variant, q1)]
                row = next(r for r in rows if r["variant"] == variant and r["q1"] == q1)
                e, t, fit = run.report.disagreement, run.t, run.report.fit
                pos = e > 0
                ax.semilogy(t[pos], e[pos], color=f"C{n}", lw=1.2, label=f"q1 = {q1:g}")
                if fit is not None:
                    tw = np.linspace(fit.t_start, fit.t_end, 50)
                    ax.semilogy(tw, fit.predict(tw), "--", color="k", lw=1.2)
                    ax.semilogy(tw, fit.predict(fit.t_start) * np.exp(-row["speed_formula"] * (tw - fit.t_start)),
                                ":", color=f"C{n}", lw=2.2,
                                label=f"fit {fit.rate:.3g} vs eq. 13 {row['speed_formula']:.3g}")
            ax.set_xlabel("t [s]")
            ax.set_ylabel("max_ij |y_i - y_j|")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize="x-small", loc="upper right")
            ax.set_title(f"EXTRA (not in the paper): {variant.split(': ', 1)[1]}", fontsize="medium")
        if extra:
            fig.suptitle("What would make the q1 sweep differ: eq. 13 saturates at lambda_min(-A) "
                         "(dashed black: fits; dotted: eq. 13 slopes)")
            pngs.append(save_png(fig, out, f"{NAME}_poles", publish_to=fc.publish_dir(args)))

    result = {
        "figures": [str(p_) for p_ in pngs],
        "config": str(CONFIG.relative_to(fc.ROOT)),
        "quick": args.quick,
        "rows": rows,
        "runs": [r.summary() for r in runs.values()],
        "total_wall_time_s": total.seconds,
    }
    fc.write_json(out / f"{NAME}.json", result)
    fc.print_table(rows, ["poles", "q1", "paper_stated", "coupling_term", "lambda_min_neg_A", "speed_formula",
                          "speed_sampled", "fit_bag", "rel_err_formula", "rel_err_paper", "fit_reference",
                          "linear_rate_on_bag_window", "linear_rate_late_window", "wall_time_s"],
                   title=f"\n{NAME}: predicted vs measured (total {total.seconds:.0f} s)")
    print(f"wrote {out / (NAME + '.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
