#!/usr/bin/env python3
"""Full-rank gain (Thm 1) against the rank-1 gain (Thm 2) on the same network: distributed runs of
configs/paper_fixed.yaml, speeds side by side.

Two multi-process lockstep runs, each recorded to a bag and measured FROM THE BAG:

* ``rank1``: K = sqrt(q1 r_hat) nu^T (eq. 12), which is the LQR gain r_hat B^T P_1 for Q_1 = nu q1 nu^T;
* ``lqr``: the full LQR gain r_hat B^T P_1 of eq. (11) for Q_1 = I (P_1 from the Riccati equation).

``gain_compare.json``: per gain K, the predicted consensus speed (smallest |Re| of the disagreement
eigenvalues, and the exact sampled-data rate for h), the fitted rate of the bag, the relative error,
the agreement value, and the centralised reference cross-check. The per-sample cost of the two laws is
measured by ``scripts/benchmark.py --only law-rank1 law-lqr`` (BENCHMARKS.md).

Usage::

    python scripts/fig_gain_compare.py [--out DIR] [--quick] [--publish] [--T 20]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import figures_common as fc  # scripts/, beside this script
from consensus_agent.launch.recorded import run_distributed
from consensus_core.analysis.distributed import reference_check
from consensus_core.analysis.plotting import draw_log_decay, new_figure, save_png

NAME = "gain_compare"
CONFIG = fc.CONFIGS / "paper_fixed.yaml"
GAINS = {
    "rank1": {"design.gain": "rank1"},
    "lqr": {"design.gain": "lqr", "design.Q1": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]},
}
LABELS = {"rank1": "rank-1 gain (Thm 2)", "lqr": "full LQR gain, Q1 = I (Thm 1)"}


def main(argv: list[str] | None = None) -> int:
    p = fc.common_parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--T", type=float, default=None, help="horizon [s] (default 20, --quick 5)")
    args = p.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    T = args.T if args.T is not None else (5.0 if args.quick else 20.0)

    rows, runs = [], []
    with fc.Timer() as total:
        for gain, over in GAINS.items():
            run = run_distributed(CONFIG, out / "runs" / gain, label=gain, timeout=args.timeout,
                                     inprocess=args.inprocess, overrides={**over, "simulation.T": T})
            ref = reference_check(run)
            rep = run.report
            row = {"gain": gain, "K": np.asarray(run.design.K).ravel().tolist(), "T": T,
                   **fc.speed_fields(run, ref),
                   "rel_err_eigen": fc.rel_error(rep.fit.rate if rep.fit else None,
                                                 run.design.predictions["predicted_speed"]),
                   "agreement_predicted": run.design.predictions.get("predicted_agreement"),
                   "agreement_error": rep.agreement_error, "wall_time_s": run.wall_time_s}
            rows.append(row)
            runs.append(run)
            fc.print_table([row], ["gain", "speed_eigen", "speed_sampled", "fit_bag", "rel_err_sampled",
                                   "fit_reference", "bag_vs_reference_max_abs_dy", "agreement_error"],
                           title=f"[{gain}] measured")

        fig = new_figure(9.0, 3.8)
        axes = fig.subplots(1, 2, squeeze=False)[0]
        for ax, run, row in zip(axes, runs, rows):
            stride = max(1, run.t.size // 4000)
            draw_log_decay(ax, run.t, run.report.disagreement, fit=run.report.fit,
                              slopes={"predicted": row["speed_eigen"]}, stride=stride,
                              title=f"{LABELS[row['gain']]}\nK = {np.round(row['K'], 3).tolist()}")
        fig.suptitle("Same network (paper_fixed.yaml), two gains: distributed lockstep runs, read from the bags")
        png = save_png(fig, out, NAME, publish_to=fc.publish_dir(args))

    fc.write_json(out / f"{NAME}.json", {"figure": str(png), "config": str(CONFIG.relative_to(fc.ROOT)),
                                          "quick": args.quick, "rows": rows, "runs": [r.summary() for r in runs],
                                          "total_wall_time_s": total.seconds})
    fc.print_table(rows, ["gain", "K", "speed_eigen", "speed_sampled", "fit_bag", "rel_err_sampled", "fit_reference",
                          "bag_vs_reference_max_abs_dy", "agreement_error", "wall_time_s"],
                   title=f"\n{NAME}: predicted vs measured (total {total.seconds:.0f} s)")
    print(f"wrote {out / (NAME + '.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
