#!/usr/bin/env python3
"""Mean-square consensus under Markov switching (Thm 4): E[|y_i - y_j|^2](t) over many realisations.

configs/paper_switching.yaml with h = 0.02 s, 2 RK4 substeps (the ZOH moves the exact mean-square rate
by < 0.1% against continuous time: 0.5184 vs 0.5189/s).

1. Monte Carlo: ``simulate_batch`` (the vectorised centralised reference) over M >= 500 Markov
   realisations (seeds 1..M), squared disagreement s(t) = mean over pairs of |y_i - y_j|^2 per run;
   spread across realisations (median, 10-90% band), the mean with a bootstrap 95% CI;
2. exact: the second moments of the jump-linear network (consensus_core.theory.moments), the curve E[s](t_k)
   and the asymptotic rate (0.519/s), plus the fast-switching limit (Q x 1e3: Thm 4's 0.691/s);
3. distributed cross-check: a few multi-process lockstep runs (scripts/launch.py --record) with seeds
   outside 1..M; each must lie within the Monte Carlo spread, and equal the batch engine's run of the
   same seed to round-off;
4. fitted rates on the window [5, 20] s (after A's fast modes, before the sample mean is dominated by
   the few slowest paths), compared with Thm 4 (eq. 36, 0.691/s) and the exact rate.

Writes ``mean_square.png`` and ``mean_square.json``.

Usage::

    python scripts/fig_mean_square.py [--out DIR] [--quick] [--publish] [--runs 500] [--T 30]
                                      [--distributed-seeds 1001 1002 1003 1004]
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

import figures_common as fc  # scripts/, beside this script
from consensus_agent.launch.recorded import run_distributed
from consensus_core.analysis.plotting import new_figure, save_png
from consensus_core.theory import moments
from consensus_core.analysis import metrics
from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.simulation.batch import simulate_batch

NAME = "mean_square"
CONFIG = fc.CONFIGS / "paper_switching.yaml"
H, SUBSTEPS = 0.02, 2
FULL = {"runs": 500, "T": 30.0, "window": (5.0, 20.0), "seeds": [1001, 1002, 1003, 1004]}
QUICK = {"runs": 40, "T": 6.0, "window": (2.0, 6.0), "seeds": [1001]}
BOOTSTRAP = 400


def fit_window(t: np.ndarray, s: np.ndarray, window: tuple[float, float]) -> float:
    return metrics.fit_decay_rate(t, s, t_start=window[0], t_end=window[1], floor=0.0).rate


def main(argv: list[str] | None = None) -> int:
    p = fc.common_parser(NAME, __doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, help="Monte Carlo realisations (default 500; --quick 40)")
    p.add_argument("--T", type=float, help="horizon [s] (default 30; --quick 6)")
    p.add_argument("--window", type=float, nargs=2, metavar=("T0", "T1"), help="rate-fit window [s]")
    p.add_argument("--distributed-seeds", type=int, nargs="*", help="seeds of the distributed runs")
    p.add_argument("--bootstrap", type=int, default=BOOTSTRAP, help="bootstrap resamples")
    args = p.parse_args(argv)
    base = QUICK if args.quick else FULL
    M = args.runs or base["runs"]
    T = args.T or base["T"]
    window = tuple(args.window) if args.window else base["window"]
    if window[1] > T:
        window = (min(window[0], 0.5 * T), T)
    seeds_d = base["seeds"] if args.distributed_seeds is None else list(args.distributed_seeds)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(20240611)

    with fc.Timer() as total:
        d = design_network(load_experiment(CONFIG, overrides={"simulation": {"T": T, "h": H, "substeps": SUBSTEPS}}))
        last = d.config.simulation.num_samples

        # ---- 1. Monte Carlo with the vectorised centralised reference
        print(f"[mc] simulate_batch: {M} realisations, T = {T:g} s, h = {H} s, substeps {SUBSTEPS}", flush=True)
        with fc.Timer() as t_batch:
            batch = simulate_batch(d, runs=M, seeds=list(range(1, M + 1)))
        print(f"[mc] done in {t_batch.seconds:.1f} s", flush=True)
        t = batch.t
        s = metrics.squared_disagreement_mean(batch.y)  # (M, num_samples+1)
        mean = s.mean(axis=0)
        p10, med, p90 = np.percentile(s, [10, 50, 90], axis=0)
        s_min, s_max = s.min(axis=0), s.max(axis=0)
        # bootstrap over realisations: multinomial weights, one matrix product for all resamples
        W = rng.multinomial(M, np.full(M, 1.0 / M), size=args.bootstrap) / M  # (B, M)
        boot_means = W @ s  # (B, num_samples+1)
        ci_lo, ci_hi = np.percentile(boot_means, [2.5, 97.5], axis=0)
        rate_mc = fit_window(t, mean, window)
        boot_rates = np.array([fit_window(t, bm, window) for bm in boot_means])
        rate_median = fit_window(t, med, window)
        per_path = np.array([fit_window(t, s[m], window) for m in range(M)])

        # ---- 2. exact second moments and the rates they are compared with
        curve = moments.second_moment_curve(d, h=H, num_samples=last)
        rate_exact_window = fit_window(t, curve.mean_square, window)
        rate_exact_sampled = curve.rate
        rate_exact_cont = moments.ms_rate_continuous(d)
        fast = dataclasses.replace(d, generator=d.generator * 1e3)
        rate_fast_limit = moments.ms_rate_continuous(fast)
        thm4 = d.predictions["predicted_ms_rate_thm4"]
        checkpoints = [tk for tk in (1.0, 2.5, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0) if tk <= T]
        mc_vs_exact = []
        for tk in checkpoints:
            k = int(round(tk / H))
            se = float(s[:, k].std(ddof=1) / np.sqrt(M))
            mc_vs_exact.append({"t": tk, "mc_mean": float(mean[k]), "exact": float(curve.mean_square[k]),
                                "standard_error": se, "z": (float(mean[k]) - float(curve.mean_square[k])) / se})

        # ---- 3. distributed cross-check
        dist = []
        for seed in seeds_d:
            run = run_distributed(CONFIG, out / "runs" / f"seed_{seed}", label=f"ms seed {seed}",
                                     timeout=args.timeout, inprocess=args.inprocess,
                                     overrides={"simulation.T": T, "simulation.h": H, "simulation.substeps": SUBSTEPS,
                                                "simulation.seed": seed})
            sd = metrics.squared_disagreement_mean(run.y)
            n = min(sd.size, t.size)
            inside_band = (sd[:n] >= p10[:n]) & (sd[:n] <= p90[:n])
            inside_env = (sd[:n] >= s_min[:n]) & (sd[:n] <= s_max[:n])
            rank = (s[:, :n] < sd[None, :n]).mean(axis=0)  # percentile rank among the M realisations
            dist.append({"seed": seed, "run": run, "s": sd, "summary": {
                "seed": seed,
                "fraction_in_10_90_band": float(inside_band.mean()),
                "fraction_in_min_max_envelope": float(inside_env.mean()),
                "within_spread": bool(inside_env.all()),
                "percentile_rank_median": float(np.median(rank)),
                "percentile_rank_range": [float(rank.min()), float(rank.max())],
                "fit_rate_window": fit_window(run.t, sd, window),
                "switches": len(run.recorded.topology) - 1,
                "wall_time_s": run.wall_time_s, "warnings": run.warnings}})
        if seeds_d:
            same = simulate_batch(d, runs=len(seeds_d), seeds=seeds_d)
            for m, entry in enumerate(dist):
                n = min(entry["run"].t.size, same.t.size)
                entry["summary"]["max_abs_dy_vs_batch_same_seed"] = float(
                    np.nanmax(np.abs(entry["run"].y[:n] - same.y[m, :n])))
        dist_rows = [e["summary"] for e in dist]

        # ---- figure
        fig = new_figure(14.0, 4.8)
        ax, ax_loc, ax_h = fig.subplots(1, 3, width_ratios=[1.5, 1.0, 0.9])
        ax.fill_between(t, p10, p90, color="C0", alpha=0.2, lw=0, label=f"10-90% of {M} realisations")
        ax.semilogy(t, med, color="C0", lw=1.2, label="median")
        ax.fill_between(t, ci_lo, ci_hi, color="C1", alpha=0.35, lw=0)
        ax.semilogy(t, mean, color="C1", lw=1.6, label="mean (bootstrap 95% CI)")
        ax.semilogy(t, curve.mean_square, "k--", lw=1.0, label="exact E[.] (second moments)")
        for n, e in enumerate(dist):
            ax.semilogy(e["run"].t, e["s"], color="C3", lw=0.7, alpha=0.8,
                        label=f"distributed runs (seeds {', '.join(map(str, seeds_d))})" if n == 0 else None)
        k0 = int(round(window[0] / H))
        tl = np.linspace(window[0], window[1], 50)
        for rate, style, lab in ((thm4, ":", "Thm 4 (eq. 36)"), (rate_exact_sampled, "-.", "exact rate")):
            ax.semilogy(tl, mean[k0] * np.exp(-rate * (tl - window[0])) * 3.0, style, color="k", lw=1.8,
                        label=f"{lab} {rate:.3f}/s (x3 offset)")
        ax.axvspan(*window, color="0.5", alpha=0.07)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("mean_ij |y_i - y_j|^2")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="x-small", loc="lower left")
        ax.set_title(f"squared disagreement over {M} Markov realisations", fontsize="medium")
        # local rate -d/dt ln E[s]: MC mean, exact curve
        step = max(1, int(round(1.0 / H)))
        tm = t[step:-step]

        def local_rate(series: np.ndarray) -> np.ndarray:
            ls = np.log(series)
            return -(ls[2 * step:] - ls[:-2 * step]) / (2 * step * H)

        ax_loc.plot(tm, local_rate(mean), color="C1", lw=1.3, label="MC mean")
        ax_loc.plot(tm, local_rate(curve.mean_square), "k--", lw=1.2, label="exact E[.]")
        ax_loc.plot(tm, local_rate(med), color="C0", lw=1.0, label="median")
        ax_loc.axhline(thm4, color="k", ls=":", lw=1.8, label=f"Thm 4 {thm4:.3f}")
        ax_loc.axhline(rate_exact_sampled, color="k", ls="-.", lw=1.5, label=f"exact asymptotic {rate_exact_sampled:.3f}")
        ax_loc.axvspan(*window, color="0.5", alpha=0.07)
        ax_loc.set_ylim(0, 2.0)
        ax_loc.set_xlabel("t [s]")
        ax_loc.set_ylabel("-d/dt ln(.) [1/s] (2 s central difference)")
        ax_loc.grid(True, alpha=0.3)
        ax_loc.legend(fontsize="x-small", loc="upper right")
        ax_loc.set_title("local decay rate", fontsize="medium")
        ax_h.hist(per_path, bins=40, color="C0", alpha=0.6)
        for rate, style, lab in ((thm4, ":", "Thm 4"), (rate_exact_sampled, "-.", "exact E[.] rate"),
                                 (rate_mc, "-", "fit of MC mean")):
            ax_h.axvline(rate, color="k", ls=style, lw=1.6, label=f"{lab} {rate:.3f}")
        for e in dist:
            ax_h.axvline(e["summary"]["fit_rate_window"], color="C3", lw=1.0, alpha=0.8)
        ax_h.set_xlabel(f"fitted rate of one path's s(t) on [{window[0]:g}, {window[1]:g}] s")
        ax_h.set_ylabel("realisations")
        ax_h.legend(fontsize="x-small", loc="upper right")
        ax_h.set_title("per-path rates (red: distributed)", fontsize="medium")
        fig.suptitle("Mean-square consensus, paper_switching.yaml: Monte Carlo (simulate_batch), exact second "
                     "moments, distributed runs")
        png = save_png(fig, out, NAME, publish_to=fc.publish_dir(args))

    rates = {
        "window": list(window),
        "thm4_eq36": thm4,
        "exact_asymptotic_sampled_h": rate_exact_sampled,
        "exact_asymptotic_continuous": rate_exact_cont,
        "exact_curve_fit_on_window": rate_exact_window,
        "fast_switching_limit_Qx1e3": rate_fast_limit,
        "mc_mean_fit": rate_mc,
        "mc_mean_fit_bootstrap_sd": float(boot_rates.std(ddof=1)),
        "mc_mean_fit_bootstrap_95ci": np.percentile(boot_rates, [2.5, 97.5]).tolist(),
        "mc_median_fit": rate_median,
        "per_path_fit_median": float(np.median(per_path)),
        "per_path_fit_10_90": np.percentile(per_path, [10, 90]).tolist(),
        "fraction_of_paths_slower_than_thm4": float((per_path < thm4).mean()),
        "mc_mean_vs_thm4_rel": fc.rel_error(rate_mc, thm4),
        "exact_vs_thm4_rel": fc.rel_error(rate_exact_sampled, thm4),
    }
    result = {"figure": str(png), "config": str(CONFIG.relative_to(fc.ROOT)), "quick": args.quick,
              "runs": M, "T": T, "h": H, "substeps": SUBSTEPS, "batch_time_s": t_batch.seconds,
              "rates": rates, "mc_vs_exact": mc_vs_exact, "distributed": dist_rows,
              "distributed_runs": [e["run"].summary() for e in dist], "total_wall_time_s": total.seconds}
    fc.write_json(out / f"{NAME}.json", result)
    fc.print_table([rates], ["window", "thm4_eq36", "exact_asymptotic_sampled_h", "exact_asymptotic_continuous",
                             "exact_curve_fit_on_window", "mc_mean_fit", "mc_mean_fit_bootstrap_sd", "mc_median_fit",
                             "per_path_fit_median", "fast_switching_limit_Qx1e3"],
                   title=f"\n{NAME}: rates [1/s] ({M} realisations, T = {T:g} s)")
    fc.print_table(mc_vs_exact, ["t", "mc_mean", "exact", "standard_error", "z"], title="\nMC mean vs exact E[.]")
    if dist_rows:
        fc.print_table(dist_rows, ["seed", "fraction_in_10_90_band", "fraction_in_min_max_envelope", "within_spread",
                                   "percentile_rank_median", "fit_rate_window", "max_abs_dy_vs_batch_same_seed",
                                   "wall_time_s"], title="\ndistributed runs vs the Monte Carlo spread")
    print(f"total {total.seconds:.0f} s; wrote {out / (NAME + '.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
