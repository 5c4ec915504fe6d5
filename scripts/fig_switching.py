#!/usr/bin/env python3
"""Markov-switching topology (the paper's Fig. "switching"): configs/paper_switching.yaml, distributed.

Two directed graphs, G1 = {2<-1, 3<-2} and G2 = {4<-3, 5<-4, 1<-5} (unit weights): neither is balanced
nor has a spanning tree; their union is the directed 5-ring (balanced, spanning tree: assumption A4).
Q = [[-1, 1], [1, -1]], pi = (1/2, 1/2), initial mode G1, seed 1. One multi-process lockstep run
(agents + topology manager + recorder) is recorded to a bag; from the bag:

* outputs y_i(t);
* the path's squared disagreement (mean over pairs of |y_i - y_j|^2) on a log scale with its fitted
  rate, Thm 4's rate (eq. 36: 0.691/s) and the exact mean-square rate of the jump-linear network
  (consensus_core.theory.moments: 0.519/s) (one path is one sample; fig_mean_square.py does the average);
* the topology timeline (consensus_core.analysis.plotting.plot_topology_timeline) -> ``switching_topology.png``;
* the empirical mode occupancy against pi, with the occupancy spread of 500 paths of the same sampler
  and the CLT standard deviation sqrt(2 pi_0 pi_1 / ((q_01 + q_10) T)).

Cross-checks in ``switching.json``: the bag equals the centralised reference run with the same seed,
and the recorded topology equals ``markov.sample_path_from_seed`` for that seed.

Usage::

    python scripts/fig_switching.py [--out DIR] [--quick] [--publish] [--T 30] [--seed 1]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import figures_common as fc  # scripts/, beside this script
from consensus_agent.launch.recorded import run_distributed
from consensus_core.analysis.distributed import reference_check
from consensus_core.analysis.plotting import draw_log_decay, draw_outputs, new_figure, plot_topology_timeline, save_png
from consensus_core.theory import moments
from consensus_core.analysis import metrics
from consensus_core.network import graphs, markov
from consensus_core.analysis.run_report import mode_occupancy, switch_count

NAME = "switching"
CONFIG = fc.CONFIGS / "paper_switching.yaml"
T_FULL, T_QUICK = 30.0, 4.0
OCCUPANCY_PATHS = 500


def graph_facts(design) -> dict:
    """Balance, spanning tree and spectra of G1, G2 and their union (assumption A4, Thm 4's terms)."""
    out = {}
    for name, a in zip(design.graph_names, design.adjacencies):
        out[name] = {"balanced": graphs.is_balanced(a), "spanning_tree": graphs.has_spanning_tree(a),
                     "edges": [[design.agents[i].name, design.agents[j].name, float(a[i, j])]
                               for i, j in zip(*np.nonzero(a))]}
    a_u = graphs.union(design.adjacencies)
    L_u = graphs.laplacian(a_u)
    ev = np.linalg.eigvalsh(L_u + L_u.T)
    out["union"] = {"balanced": graphs.is_balanced(a_u), "spanning_tree": graphs.has_spanning_tree(a_u),
                    "lambda_min_Lu_plus_LuT": float(min(e for e in ev if e > 1e-9)),
                    "closed_form_2_minus_2cos(2pi/5)": 2.0 - 2.0 * np.cos(2 * np.pi / 5)}
    return out


def main(argv: list[str] | None = None) -> int:
    p = fc.common_parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--T", type=float, help=f"horizon [s] (default {T_FULL:g}; --quick {T_QUICK:g})")
    p.add_argument("--seed", type=int, default=1, help="Markov seed of the run (config: 1)")
    args = p.parse_args(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    T = args.T if args.T is not None else (T_QUICK if args.quick else T_FULL)

    with fc.Timer() as total:
        run = run_distributed(CONFIG, out / "runs" / f"seed_{args.seed}", label=f"switching seed {args.seed}",
                                 timeout=args.timeout, inprocess=args.inprocess,
                                 overrides={"simulation.T": T, "simulation.seed": args.seed})
        d, rep, rec = run.design, run.report, run.recorded
        t, y = run.t, run.y
        ref = reference_check(run)

        # recorded topology vs the seeded path every process samples
        path = markov.sample_path_from_seed(d.generator, horizon=T, initial_mode=d.config.topology.initial_mode,
                                            seed=args.seed)
        modes_expected = markov.modes_on_grid(path, t)
        modes_recorded = np.asarray(rec.trajectory.mode)
        topology_matches = bool(np.array_equal(modes_expected, modes_recorded))

        # mode occupancy: the bag's, the sampler's spread over many paths, and the CLT sd
        occ = mode_occupancy(rec.topology, float(t[0]), float(t[-1]), num_modes=len(d.adjacencies))
        occ_paths = []
        for s in range(1, OCCUPANCY_PATHS + 1):
            pth = markov.sample_path_from_seed(d.generator, horizon=T, initial_mode=d.config.topology.initial_mode,
                                               seed=s)
            ends = np.append(pth.switch_times[1:], T)
            occ_paths.append([float(np.sum((ends - pth.switch_times)[pth.modes == m])) / T
                              for m in range(len(d.adjacencies))])
        occ_paths = np.asarray(occ_paths)
        pi = d.stationary
        lam = -d.generator[0, 0] - d.generator[1, 1]  # q_01 + q_10 for two modes
        clt_sd = float(np.sqrt(2.0 * pi[0] * pi[1] / (lam * T))) if len(pi) == 2 else None
        switches = switch_count(rec.topology, float(t[0]), float(t[-1]))
        expected_switches = float(T * np.sum(pi * -np.diag(d.generator)))

        # path's squared disagreement and the mean-square rates it is compared with
        sq = metrics.squared_disagreement_mean(y)
        fit_sq = rep.fit_mean_square
        thm4 = d.predictions["predicted_ms_rate_thm4"]
        h = d.config.simulation.h
        exact_sampled = moments.ms_rate_sampled(d, h)
        exact_cont = moments.ms_rate_continuous(d)

        row = {
            "T": T, "h": h, "seed": args.seed,
            "thm4_rate": thm4, "exact_ms_rate_sampled": exact_sampled, "exact_ms_rate_continuous": exact_cont,
            "path_fit_sq_rate": None if fit_sq is None else fit_sq.rate,
            "path_fit_sq_window": None if fit_sq is None else [fit_sq.t_start, fit_sq.t_end],
            "path_fit_disagreement_rate": None if rep.fit is None else rep.fit.rate,
            "final_disagreement": float(rep.disagreement[-1]),
            "final_agreement": float(rep.final_agreement[0]),
            "occupancy_bag": [occ[m] for m in range(len(pi))], "pi": pi.tolist(),
            "occupancy_error": rep.occupancy_error, "occupancy_clt_sd": clt_sd,
            "occupancy_paths_mean": occ_paths.mean(axis=0).tolist(),
            "occupancy_paths_sd": occ_paths.std(axis=0, ddof=1).tolist(),
            "switches_bag": switches, "switches_expected": expected_switches,
            "topology_matches_seeded_path": topology_matches,
            "bag_vs_reference_max_abs_dy": ref["max_abs_output_difference_vs_bag"],
            "wall_time_s": run.wall_time_s, "run_time_s": run.run_time_s,
        }

        # ---- figure: outputs, squared disagreement, occupancy
        fig = new_figure(14.0, 4.3)
        axes = fig.subplots(1, 3, width_ratios=[1.2, 1.2, 0.8])
        names = rec.trajectory.agent_names
        draw_outputs(axes[0], t, y, names, title=f"outputs (bag, seed {args.seed})", legend=False)
        axes[0].legend(fontsize="x-small", ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.15), frameon=False)
        draw_log_decay(axes[1], t, sq, fit=fit_sq, label="this path: mean_ij |y_i - y_j|^2",
                          ylabel="mean_ij |y_i - y_j|^2",
                          slopes={"Thm 4 (eq. 36)": thm4, "exact E[.] rate": exact_sampled},
                          title="squared disagreement of ONE path\n(the theorem is about E[.]: fig_mean_square.py)")
        ax = axes[2]
        modes = np.arange(len(pi))
        lo, med, hi = np.percentile(occ_paths, [5, 50, 95], axis=0)
        ax.bar(modes, hi - lo, bottom=lo, width=0.5, color="C0", alpha=0.25,
               label=f"5-95% of {OCCUPANCY_PATHS} sampled paths")
        ax.plot(modes, med, "_", color="C0", ms=28, mew=1.5, label="median of sampled paths")
        ax.hlines(pi, modes - 0.3, modes + 0.3, color="k", lw=2, label="pi")
        ax.errorbar(modes + 0.1, [occ[m] for m in modes], yerr=clt_sd, fmt="o", color="C3", capsize=4,
                    label=f"bag, +- CLT sd {clt_sd:.3f}")
        ax.set_xticks(modes, [f"{m}: {n}" for m, n in zip(modes, d.graph_names)])
        ax.set_xlim(-0.6, len(pi) - 0.4)
        ax.set_ylim(0, 1)
        ax.set_ylabel("fraction of [0, T] in the mode")
        ax.set_title(f"mode occupancy vs pi\n({switches} switches in the bag, T = {T:g} s)", fontsize="medium")
        ax.legend(fontsize="x-small", loc="upper right")
        ax.grid(True, axis="y", alpha=0.3)
        fig.suptitle("Markov switching, paper_switching.yaml (Q = [[-1, 1], [1, -1]]), distributed lockstep run")
        pngs = [save_png(fig, out, NAME, publish_to=fc.publish_dir(args))]
        tfig = plot_topology_timeline(rec.topology, t_end=float(t[-1]),
                                      title=f"topology timeline from the bag (seed {args.seed})\n"
                                            f"G1 = {{2<-1, 3<-2}}, G2 = {{4<-3, 5<-4, 1<-5}}")
        pngs.append(save_png(tfig, out, f"{NAME}_topology", publish_to=fc.publish_dir(args)))

    result = {"figures": [str(p_) for p_ in pngs], "config": str(CONFIG.relative_to(fc.ROOT)), "quick": args.quick,
              "graphs": graph_facts(d), "row": row, "run": run.summary(), "total_wall_time_s": total.seconds}
    fc.write_json(out / f"{NAME}.json", result)
    fc.print_table([row], ["T", "seed", "thm4_rate", "exact_ms_rate_sampled", "path_fit_sq_rate",
                           "final_disagreement", "occupancy_bag", "occupancy_clt_sd", "switches_bag",
                           "topology_matches_seeded_path", "bag_vs_reference_max_abs_dy", "wall_time_s"],
                   title=f"\n{NAME}: measured (total {total.seconds:.0f} s)")
    print(f"wrote {out / (NAME + '.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
