#!/usr/bin/env python3
"""The scaling plot of BENCHMARKS.md from one ``scripts/benchmark.py --json`` file.

Left: lockstep steps/s against the number of agents N (``procs-N-auto-E`` cases, the launcher's default
layout, median over repeats), with the lockstep floor of the same run (``floor-5-...``) and issue 11's
targets (0.8 x the floor for 5 agents, 100 steps/s for 50). Right: launch to sample 0 against N, with the
targets (3 s for 5 agents, 15 s for 50).

Usage::

    python scripts/benchmark.py --only ... --json results.json
    python scripts/plot_benchmarks.py results.json --out docs/figures/benchmark_scaling.png
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from pathlib import Path


def _median(runs: list[dict], key: str) -> float | None:
    values = [r[key] for r in runs if isinstance(r.get(key), (int, float))]
    return statistics.median(values) if values else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results", type=Path, help="the --json file of scripts/benchmark.py")
    p.add_argument("--out", type=Path, default=Path("benchmark_scaling.png"))
    args = p.parse_args(argv)
    try:
        results = json.loads(args.results.read_text())["results"]
        if not isinstance(results, dict):
            raise TypeError(f"expected 'results' to map case names to runs, found {type(results).__name__}")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"plot_benchmarks: cannot read {args.results}: {exc}", file=sys.stderr)
        return 2
    series: dict[str, list[tuple[int, float, float | None]]] = {}
    for name, runs in results.items():
        m = re.fullmatch(r"procs-(\d+)-auto-(single|events)", name)
        if m and isinstance(runs, list) and all(isinstance(r, dict) for r in runs):
            rate = _median(runs, "steps_per_s")
            if rate is not None:
                series.setdefault(m[2], []).append((int(m[1]), rate, _median(runs, "launch_to_sample0_s")))
    if not series:
        print(f"plot_benchmarks: no procs-N-auto-* case in {args.results}", file=sys.stderr)
        return 2
    floors = {name: _median(runs, "steps_per_s") for name, runs in results.items()
              if re.fullmatch(r"floor-5-1-(single|events)", name) and isinstance(runs, list)
              and all(isinstance(r, dict) for r in runs)}

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4))
    for executor, pts in sorted(series.items()):
        pts.sort()
        ns = [n for n, _, _ in pts]
        ax.plot(ns, [r for _, r, _ in pts], "o-", label=f"runtime, {executor} executor")
        launch = [(n, s) for n, _, s in pts if s is not None]
        if launch:
            bx.plot([n for n, _ in launch], [s for _, s in launch], "o-", label=f"{executor} executor")
    for name, rate in sorted(floors.items()):
        if rate is not None:
            ax.plot([5], [rate], "s", label=f"{name} (trivial maths)")
            ax.plot([5], [0.8 * rate], "v", color="grey", label=f"target: 0.8 x {name}")
    ax.plot([50], [100.0], "v", color="black", label="target: 100 steps/s at N = 50")
    ax.set(xscale="log", yscale="log", xlabel="agents N", ylabel="lockstep steps/s",
           title="lockstep rate (launcher's default layout)")
    ax.legend(fontsize=7)
    bx.plot([5, 50], [3.0, 15.0], "v", color="black", label="targets (3 s, 15 s)")
    bx.set(xscale="log", xlabel="agents N", ylabel="launch to sample 0 [s]", title="start-up")
    bx.legend(fontsize=7)
    ticks = sorted({n for pts in series.values() for n, _, _ in pts} | {5, 50})
    for a in (ax, bx):
        a.set_xticks(ticks, [str(n) for n in ticks])
        a.minorticks_off()
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"plot_benchmarks: wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
