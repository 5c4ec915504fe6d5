#!/usr/bin/env python3
"""Throughput benchmarks of the engines and of the distributed runtime (results go to BENCHMARKS.md).

Measured, each ``--repeat`` times (median, min, max reported):

* ``reference``   centralised sampled-data reference, paper_fixed (steps/s; a step = every agent one sample)
* ``batch``       vectorised engine, paper_switching, M Monte Carlo runs at once (run-steps/s)
* ``inproc-*``    all nodes in one process, lockstep, single-threaded / events executor (steps/s)
* ``procs``       one OS process per node (consensus_agent.launch.run_experiment), lockstep (steps/s after discovery)
* ``realtime``    one OS process per node, real-time mode at time_scale 1: neighbour data age p50/p99
* ``scale-N``     N agents (the paper's five agent types repeated, ring + chords graph), in one process,
                  events executor (steps/s)

Usage::

    python scripts/benchmark.py                       # everything, 3 repeats
    python scripts/benchmark.py --only procs inproc-events --repeat 5
    python scripts/benchmark.py --markdown            # also print a table for BENCHMARKS.md

Speed is never asserted in tests; this script is where it is measured.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
FIXED = ROOT / "configs" / "paper_fixed.yaml"
SWITCHING = ROOT / "configs" / "paper_switching.yaml"


def scaled_config(n: int, *, T: float) -> dict:
    """N agents: the paper's five agent types repeated; graph = ring i <- i-1 plus chord i <- i-3."""
    base = yaml.safe_load(FIXED.read_text())
    types = base["agents"]
    rng = np.random.default_rng(n)
    agents = []
    for i in range(n):
        a = dict(types[i % len(types)])
        a["name"] = f"agent{i + 1}"
        a["x0"] = [float(v) for v in np.round(rng.uniform(-1.0, 1.0, 3), 3)]
        agents.append(a)
    edges = []
    for i in range(n):
        edges.append([f"agent{i + 1}", f"agent{(i - 1) % n + 1}", 1.0])
        if n > 4:
            edges.append([f"agent{i + 1}", f"agent{(i - 3) % n + 1}", 0.5])
    return {"name": f"scale_{n}", "agents": agents, "design": base["design"],
            "topology": {"graphs": [{"name": "ring_chords", "edges": edges}]},
            "simulation": {"T": T, "h": 0.01, "substeps": 4, "seed": 0}}


def bench_reference(T: float) -> dict:
    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.reference import simulate_reference
    design = design_network(load_experiment(FIXED, overrides={"simulation": {"T": T}}))
    t0 = time.perf_counter()
    traj = simulate_reference(design)
    dt = time.perf_counter() - t0
    return {"steps_per_s": (traj.num_samples - 1) / dt}


def bench_batch(T: float, runs: int) -> dict:
    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.batch import simulate_batch
    design = design_network(load_experiment(SWITCHING, overrides={"simulation": {"T": T}}))
    t0 = time.perf_counter()
    b = simulate_batch(design, runs=runs)
    dt = time.perf_counter() - t0
    steps = b.t.shape[0] - 1
    return {"steps_per_s": steps / dt, "run_steps_per_s": runs * steps / dt}


def bench_inprocess(config, T: float, executor: str) -> dict:
    from consensus_agent.inprocess import run_inprocess
    over = {"simulation": {"T": T}}
    traj = run_inprocess(config, overrides=over, executor=executor, timeout=600.0)
    return {"steps_per_s": float(traj.meta["steps_per_s"]),
            "agent_samples_per_s": float(traj.meta["agent_samples_per_s"])}


def _launch(mode: str, T: float) -> dict:
    """One multi-process run (consensus_agent.launch.run_experiment, quiet) in a temporary directory."""
    import io

    from consensus_agent.launch import Console, RunPlan, run_experiment
    from consensus_core.simulation.trajectory import load_npz

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        # the summary goes to a buffer (errors still to stderr), as when the launcher was a quiet subprocess
        console = Console(quiet=True, stdout=io.StringIO())
        result = run_experiment(RunPlan(config=FIXED, mode=mode, T=T, out=out, quiet=True), console=console)
        if result.exit_status != 0:
            raise RuntimeError(f"launch failed ({result.exit_status}): cause {result.cause}; {result.note}")
        meta = load_npz(result.trajectory_path).meta if result.trajectory_path else {}
        return {"result": result, "meta": meta}


def bench_procs(T: float) -> dict:
    r = _launch("lockstep", T)["result"]
    return {"steps_per_s": float(r.samples_per_second), "discovery_s": float(r.discovery_time),
            "wall_s": float(r.wall_time)}


def bench_realtime(T: float) -> dict:
    res = _launch("realtime", T)
    out = {"steps_per_s": float(res["result"].samples_per_second)}
    ages = res["meta"].get("neighbor_age")
    if isinstance(ages, dict):
        out.update({f"age_{k}_ms": 1e3 * float(v) for k, v in ages.items() if k in ("p50", "p95", "p99", "max")})
    return out


#: Thm 1's full LQR gain with Q1 = I (the rank-1 gain of Thm 2 is the LQR gain for Q1 = nu q1 nu^T)
LQR_IDENTITY = {"design": {"gain": "lqr", "Q1": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}}


def bench_law(gain: str, samples: int = 2000) -> dict:
    """Per-sample cost [us] of one agent (agent3, 2 in-neighbours) under the rank-1 (Thm 2) or the full
    LQR (Thm 1) law: the cooperative input v_i alone, and v_i plus the sample's plant/compensator step."""
    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.agent_step import AgentStepper, cooperative_input, gather_neighbours
    design = design_network(load_experiment(FIXED, overrides=LQR_IDENTITY if gain == "lqr" else {}))
    a = design.agents[2]
    st = AgentStepper(a, h=design.config.simulation.h, substeps=design.config.simulation.substeps)
    xi = [b.xi_hat0 for b in design.agents]
    row = design.adjacencies[0][a.index]
    s = st.initial_state()
    t0 = time.perf_counter()
    for _ in range(samples):
        nb = gather_neighbours(row, a.in_neighbours, xi.__getitem__)
        cooperative_input(design.K, design.mu, row, xi[a.index], nb.xi_hat)
    law = (time.perf_counter() - t0) / samples
    t0 = time.perf_counter()
    for _ in range(samples):
        nb = gather_neighbours(row, a.in_neighbours, xi.__getitem__)
        v = cooperative_input(design.K, design.mu, row, xi[a.index], nb.xi_hat)
        st.advance(s, v)
    whole = (time.perf_counter() - t0) / samples
    return {"law_us": 1e6 * law, "sample_us": 1e6 * whole, "predicted_speed": float(design.predictions["predicted_speed"])}


def run_case(name: str, args) -> dict:
    if name == "reference":
        return bench_reference(args.T)
    if name == "batch":
        return bench_batch(args.T, args.runs)
    if name == "inproc-single":
        return bench_inprocess(FIXED, args.T, "single")
    if name == "inproc-events":
        return bench_inprocess(FIXED, args.T, "events")
    if name == "procs":
        return bench_procs(args.T)
    if name == "realtime":
        return bench_realtime(min(args.T, 10.0))
    if name in ("law-rank1", "law-lqr"):
        return bench_law(name.split("-", 1)[1])
    if name.startswith("scale-"):
        n = int(name.split("-", 1)[1])
        from consensus_core.config import parse_experiment
        cfg = parse_experiment(scaled_config(n, T=args.T_scale), source=f"<scaled {n}>")
        return bench_inprocess(cfg, args.T_scale, "events")
    raise SystemExit(f"benchmark: unknown case {name!r}")


CASES = ("reference", "batch", "inproc-single", "inproc-events", "procs", "realtime", "scale-20", "scale-50",
         "law-rank1", "law-lqr")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", nargs="+", choices=CASES, default=list(CASES))
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--T", type=float, default=10.0, help="horizon [s] of each run (h = 0.01: 100 samples/s)")
    p.add_argument("--T-scale", type=float, default=2.0, help="horizon of the scale-N runs")
    p.add_argument("--runs", type=int, default=200, help="Monte Carlo runs of the batch case")
    p.add_argument("--json", type=Path, default=None, help="write raw results here")
    p.add_argument("--markdown", action="store_true")
    args = p.parse_args(argv)

    machine = {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
               "processor": platform.processor() or platform.machine(),
               "load_avg_start": os.getloadavg()}
    results: dict[str, list[dict]] = {}
    for name in args.only:
        results[name] = []
        for rep in range(args.repeat):
            r = run_case(name, args)
            results[name].append(r)
            print(f"benchmark: {name:14s} run {rep + 1}/{args.repeat}: "
                  + ", ".join(f"{k} {v:.4g}" for k, v in r.items()), flush=True)
    machine["load_avg_end"] = os.getloadavg()
    if args.json:
        from consensus_core.jsonio import write_json

        write_json(args.json, {"machine": machine, "results": results})
    if args.markdown:
        print()
        print(f"Machine: {machine['cpus']} cores, {machine['processor']}, Python {machine['python']}, "
              f"{machine['platform']}; load average {machine['load_avg_start'][0]:.2f} at start, "
              f"{machine['load_avg_end'][0]:.2f} at end.")
        print()
        print("| case | metric | median | min | max | runs |")
        print("|---|---|---|---|---|---|")
        for name, rs in results.items():
            for key in rs[0]:
                vals = [r[key] for r in rs]
                print(f"| {name} | {key} | {statistics.median(vals):.4g} | {min(vals):.4g} | {max(vals):.4g} | {len(vals)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
