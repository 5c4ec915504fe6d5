#!/usr/bin/env python3
"""Throughput benchmarks of the engines and of the distributed runtime (results go to BENCHMARKS.md).

Measured, each ``--repeat`` times (median, min, max reported):

* ``reference``   centralised sampled-data reference, paper_fixed (steps/s; a step = every agent one sample)
* ``batch``       batch engine, paper_switching, M Monte Carlo runs at once (run-steps/s, agent-samples/s
                  per wall second and per CPU second of the process)
* ``batch-1000``  the same with M = 1000; ``batch-2t`` M = 1000 over 2 threads; ``batch-fast`` M = 1000
                  with paths="fast" (the vectorised Markov sampler)
* ``*-numpy``     the same with CONSENSUS_STEP=numpy (the numpy step instead of the compiled one; shorter T)
* ``law-*``       per-sample cost of one agent: cooperative input, input + step, and the compiled step
                  (AgentStepper.advance) of agent3 (static law) and agent1 (compensator) alone [us]
* ``candidate-*`` issue 11's tool choice on the five paper agents: the fused step as C (system cc +
                  ctypes, the library's), numba @njit(cache=True) or plain Python scalar code: first use
                  in a fresh process with an empty cache (cold) and again (cached), per-sample cost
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


class _engine:
    """CONSENSUS_STEP set for the duration of a case (read when the AgentSteppers are made)."""

    def __init__(self, engine: str | None):
        self.engine, self.old = engine, None

    def __enter__(self):
        self.old = os.environ.get("CONSENSUS_STEP")
        if self.engine:
            os.environ["CONSENSUS_STEP"] = self.engine
        return self

    def __exit__(self, *exc):
        if self.old is None:
            os.environ.pop("CONSENSUS_STEP", None)
        else:
            os.environ["CONSENSUS_STEP"] = self.old


def bench_reference(T: float) -> dict:
    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.reference import simulate_reference
    design = design_network(load_experiment(FIXED, overrides={"simulation": {"T": T}}))
    t0 = time.perf_counter()
    traj = simulate_reference(design)
    dt = time.perf_counter() - t0
    return {"steps_per_s": (traj.num_samples - 1) / dt}


def bench_batch(T: float, runs: int, threads: int = 1, paths=None) -> dict:
    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.batch import simulate_batch
    design = design_network(load_experiment(SWITCHING, overrides={"simulation": {"T": T}}))
    simulate_batch(design, runs=1, T=min(T, 0.1))  # build / load the compiled network loop outside the timing
    t0, c0 = time.perf_counter(), time.process_time()
    b = simulate_batch(design, runs=runs, threads=threads, paths=paths)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = b.t.shape[0] - 1
    # per CPU second (all threads of this process): what the code costs, whatever else the machine runs
    return {"steps_per_s": steps / dt, "run_steps_per_s": runs * steps / dt,
            "agent_samples_per_s": runs * steps * design.N / dt,
            "agent_samples_per_cpu_s": runs * steps * design.N / cpu}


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
    # the compiled step alone (AgentStepper.advance of agent3 and of agent1, which has a compensator)
    step = {}
    for i in (2, 0):
        sti = AgentStepper(design.agents[i], h=design.config.simulation.h, substeps=design.config.simulation.substeps)
        si = sti.initial_state()
        reps = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(samples):
                sti.advance(si, v)
            reps.append((time.perf_counter() - t0) / samples)
        step[f"advance_agent{i + 1}_us"] = 1e6 * statistics.median(reps)
    return {"law_us": 1e6 * law, "sample_us": 1e6 * whole, **step,
            "predicted_speed": float(design.predictions["predicted_speed"])}



def _py_printer():
    from sympy.printing.pycode import PythonCodePrinter

    class _Py(PythonCodePrinter):
        def _print_Pow(self, expr, rational=False):
            b, e = expr.as_base_exp()
            if e.is_Integer and 2 <= int(e) <= 8:
                base = self.parenthesize(b, 100)
                return "(" + "*".join([base] * int(e)) + ")"
            return super()._print_Pow(expr, rational=rational)

    return _Py()

def generate_python(agent, *, h, substeps, numba=False):
    """Candidate tools of issue 11 (not used by the library): the fused step of a SISO affine agent as
    plain-Python scalar code (numba=False) or the same code under numba's @njit(cache=True)."""
    from consensus_core.simulation import compiled_step as cs
    lin = agent.lin; c = agent.comps[0]
    assert not lin.mimo and not agent.augmented
    X, ex = cs._expressions(agent)
    n, q = lin.n, c.order; D = n + q
    pr = _py_printer()
    alloc = (lambda k: f"np.empty({k})") if numba else (lambda k: f"[0.0] * {k}")
    L = ["import math", "import numpy as np", "", "def parts(X, F, G, AL, PI, XI):"]
    L += cs._assign_block(pr, X, [("F", ex["f"]), ("G", ex["G"]), ("AL", ex["alpha"]), ("PI", ex["Pi"]),
                                  ("XI", ex["xi"])], "X")
    L = [l.replace("const double ", "").rstrip(";") for l in L]
    L += ["", "def deriv(s, v, ds):",
          f"    F = {alloc(n)}; G = {alloc(n)}; AL = {alloc(1)}; PI = {alloc(1)}; XI = {alloc(lin.r)}",
          "    parts(s, F, G, AL, PI, XI)"]
    if q > 0:
        L.append(f"    uc = s[{n}]")
    else:
        L.append(f"    uc = ({cs._dot(c.static_row, 'XI')}) + v")
    L.append("    u = (uc - AL[0]) / PI[0]")
    for i in range(n):
        L.append(f"    ds[{i}] = F[{i}] + G[{i}]*u")
    for a in range(q):
        L.append(f"    ds[{n + a}] = (({cs._dot(c.D[a], 'XI')}) + ({cs._dot(c.E[a], 's', n)})) + {cs._lit(c.G[a, 0])}*v")
    dt = float(h) / int(substeps)
    L += ["", "def step(s0, v):",
          f"    s = {alloc(D)}; k1 = {alloc(D)}; k2 = {alloc(D)}; k3 = {alloc(D)}; k4 = {alloc(D)}; tmp = {alloc(D)}",
          f"    dt = {cs._lit(dt)}",
          f"    for i in range({D}): s[i] = s0[i]",
          f"    for it in range({int(substeps)}):",
          "        deriv(s, v, k1)",
          f"        for i in range({D}): tmp[i] = s[i] + (0.5 * dt) * k1[i]",
          "        deriv(tmp, v, k2)",
          f"        for i in range({D}): tmp[i] = s[i] + (0.5 * dt) * k2[i]",
          "        deriv(tmp, v, k3)",
          f"        for i in range({D}): tmp[i] = s[i] + dt * k3[i]",
          "        deriv(tmp, v, k4)",
          f"        for i in range({D}): s[i] = s[i] + (dt / 6.0) * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i])",
          "    return s", ""]
    src = "\n".join(L)
    if numba:
        src = src.replace("import numpy as np", "import numpy as np\nfrom numba import njit")
        for fn in ("def parts", "def deriv", "def step"):
            src = src.replace(fn, "@njit(cache=True)\n" + fn)
    return src


def _probe(kind: str, cache: str, agents: str) -> dict:
    """In a fresh process: first-use cost (build or cache load + first call) and per-sample cost of the
    candidate ``kind`` (c, numba, python) for the paper agents ``agents`` (comma-separated indices)."""
    import importlib
    import json

    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    design = design_network(load_experiment(FIXED))
    h, sub = design.config.simulation.h, design.config.simulation.substeps
    idx = [int(i) for i in agents.split(",")]
    t0 = time.perf_counter()
    calls = []
    for i in idx:
        a = design.agents[i]
        s0 = a.s0.copy()
        if kind == "c":
            from consensus_core.simulation.compiled_step import load_compiled
            c = load_compiled(a, h=h, substeps=sub, directory=Path(cache))
            calls.append((lambda c=c, s0=s0: c.step(s0, 0.1)))
        else:
            src = generate_python(a, h=h, substeps=sub, numba=kind == "numba")
            import hashlib
            f = Path(cache) / f"cand_{kind}_{hashlib.sha256(src.encode()).hexdigest()[:16]}.py"
            if not f.exists():
                f.write_text(src)
            if cache not in sys.path:
                sys.path.insert(0, cache)
            mod = importlib.import_module(f.stem)
            calls.append((lambda m=mod, s0=s0: m.step(s0, 0.1)) if kind == "numba"
                         else (lambda m=mod, s0=s0: m.step(s0.tolist(), 0.1)))
        calls[-1]()
    first_use = time.perf_counter() - t0
    per = []
    for call in calls:
        reps = []
        n = 2000 if kind == "python" else 20000
        for _ in range(5):
            t1 = time.perf_counter()
            for _ in range(n):
                call()
            reps.append((time.perf_counter() - t1) / n)
        per.append(statistics.median(reps))
    return json.loads(json.dumps({"first_use_ms": 1e3 * first_use, "sample_us": 1e6 * statistics.median(per)}))


def bench_candidates(kind: str) -> dict:
    """Candidate ``kind`` on the five paper agents: first use cold (empty cache) and cached (a second
    fresh process), per-sample cost (median over agents of the median of 5 repeats)."""
    import json
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        out = {}
        for label in ("cold", "cached"):
            proc = subprocess.run([sys.executable, __file__, "--probe", kind, tmp, "0,1,2,3,4"], env=env,
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"probe {kind} failed: {proc.stderr.strip()[-1500:]}")
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            out[f"first_use_{label}_ms"] = r["first_use_ms"]
        out["sample_us"] = r["sample_us"]
    return out


def run_case(name: str, args) -> dict:
    if name == "reference":
        return bench_reference(args.T)
    if name == "reference-numpy":
        with _engine("numpy"):
            return bench_reference(min(args.T, 2.0))
    if name == "batch":
        return bench_batch(args.T, args.runs)
    if name == "batch-1000":
        return bench_batch(args.T, 1000)
    if name == "batch-2t":
        return bench_batch(args.T, 1000, threads=2)
    if name == "batch-fast":
        return bench_batch(args.T, 1000, paths="fast")
    if name == "batch-numpy":
        with _engine("numpy"):
            return bench_batch(min(args.T, 2.0), args.runs)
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
    if name in ("law-rank1-numpy", "law-lqr-numpy"):
        with _engine("numpy"):
            return bench_law(name.split("-")[1], samples=200)
    if name.startswith("candidate-"):
        return bench_candidates(name.split("-", 1)[1])
    if name.startswith("scale-"):
        n = int(name.split("-", 1)[1])
        from consensus_core.config import parse_experiment
        cfg = parse_experiment(scaled_config(n, T=args.T_scale), source=f"<scaled {n}>")
        return bench_inprocess(cfg, args.T_scale, "events")
    raise SystemExit(f"benchmark: unknown case {name!r}")


CASES = ("reference", "reference-numpy", "batch", "batch-1000", "batch-2t", "batch-fast", "batch-numpy", "inproc-single", "inproc-events", "procs", "realtime", "scale-20", "scale-50",
         "law-rank1", "law-lqr", "law-rank1-numpy", "law-lqr-numpy", "candidate-c", "candidate-numba", "candidate-python")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", nargs="+", choices=CASES, default=list(CASES))
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--T", type=float, default=10.0, help="horizon [s] of each run (h = 0.01: 100 samples/s)")
    p.add_argument("--T-scale", type=float, default=2.0, help="horizon of the scale-N runs")
    p.add_argument("--runs", type=int, default=200, help="Monte Carlo runs of the batch case")
    p.add_argument("--json", type=Path, default=None, help="write raw results here")
    p.add_argument("--markdown", action="store_true")
    if argv is None and len(sys.argv) == 5 and sys.argv[1] == "--probe":  # internal: bench_candidates
        import json
        print(json.dumps(_probe(*sys.argv[2:])))
        return 0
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
