#!/usr/bin/env python3
"""Throughput benchmarks of the engines and of the distributed runtime (results go to BENCHMARKS.md).

Measured, each ``--repeat`` times (median, min, max reported):

* ``reference``   centralised sampled-data reference, paper_fixed (steps/s; a step = every agent one sample)
* ``batch``       batch engine, paper_switching, M Monte Carlo runs at once (run-steps/s, agent-samples/s
                  per wall second and per CPU second of the process)
* ``batch-1000``  the same with M = 1000; ``batch-2t`` M = 1000 over 2 threads; ``batch-fast`` M = 1000
                  with paths="fast" (the vectorised Markov sampler)
* ``netloop-W``   the compiled Monte Carlo network loop alone (compiled_network, paper_switching, 1000 runs x
                  T/h samples, fixed random modes), W runs per vector block (``netloop-1``: the scalar driver),
                  one thread: agent-samples per wall and per CPU second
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
* ``rt-N-R[-events]`` N agents (paper_fixed for 5, else scale-N's network) through the launcher in real time at R
                  samples/s for ``--rt-wall`` s (60): the agents' tick periods p50 / p99 (worst agent) and the
                  share longer than 1.5 x nominal, from their reports; whether the monitor got every sample
* ``procs-N-P-E`` N agents (paper_fixed for 5, else scale-N's network) through the launcher, P agents per
                  OS process (``auto``: the launcher's default layout), executor E (single / events),
                  lockstep, T = --T-scale: steps/s, launch to sample 0, peak resident memory per process;
                  ``-nodesign``: every node designs from the config instead of loading the design file
* ``floor-N-P-E`` the lockstep floor (scripts/lockstep_floor.py): the same layout with trivial maths, on a
                  ring (one delivery per agent per step)
* ``floorcfg-N-P-E`` the same on the graph of the procs-N case's config (paper_fixed for 5: 8 deliveries
                  per step, the data the runtime exchanges; no flow control, no monitor)
* ``startup-N``   one agent process alone, exec to its ready line, with / without (``-nodesign``) the
                  precomputed design file

Usage::

    python scripts/benchmark.py                       # everything, 3 repeats
    python scripts/benchmark.py --only procs inproc-events --repeat 5
    python scripts/benchmark.py --markdown            # also print a table for BENCHMARKS.md
    python scripts/benchmark.py --only rt-5-500 --rt-wall 20 --profile /tmp/prof   # cProfile every node

Speed is never asserted in tests; this script is where it is measured.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import resource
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
    """N agents: the paper's five agent types repeated; graph = ring i <- i-1 plus chord i <- i-3
    (:func:`consensus_core.config.scaled.scaled_config` on ``configs/paper_fixed.yaml``)."""
    from consensus_core.config.scaled import scaled_config as scaled

    return scaled(n, T=T, base=yaml.safe_load(FIXED.read_text()))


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


def bench_netloop(T: float, lanes: int, runs: int = 1000) -> dict:
    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation import compiled_network
    d = design_network(load_experiment(SWITCHING, overrides={"simulation": {"T": T}}))
    sim = d.config.simulation
    net = compiled_network.load_network(d.agents, h=sim.h, substeps=sim.substeps, r=d.r,
                                        lanes=None if lanes == 1 else lanes)
    K1 = sim.num_samples + 1
    S0 = np.tile(np.concatenate([np.concatenate([a.x0, a.phi0]) for a in d.agents]), (runs, 1))
    modes = np.random.default_rng(1).integers(0, len(d.adjacencies), size=(runs, K1))
    A = np.stack([np.asarray(a, dtype=float) for a in d.adjacencies])
    y, xi_hat = np.empty((runs, K1, d.N, 1)), np.empty((runs, K1, d.N, d.r))
    t0, c0 = time.perf_counter(), time.process_time()
    bad = net.run(S0, modes, A, np.asarray(d.K, dtype=float).ravel(), d.config.design.mu, y, xi_hat)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    if (bad[:, 0] >= 0).any():
        raise SystemExit("benchmark: netloop: a run diverged")
    n = runs * (K1 - 1) * d.N
    return {"agent_samples_per_s": n / dt, "agent_samples_per_cpu_s": n / cpu}


def bench_inprocess(config, T: float, executor: str, local: bool = True) -> dict:
    from consensus_agent.inprocess import run_inprocess
    over = {"simulation": {"T": T}, "runtime": {"local_delivery": bool(local)}}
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


# ------------------------------------------------------------------------------------------------
# issue 11 items 2, 3, 5: start-up, process layouts, the lockstep floor, resident memory
# ------------------------------------------------------------------------------------------------
FLOOR = ROOT / "scripts" / "lockstep_floor.py"


def _descendants(root: int) -> list[int]:
    """Every live process below ``root`` (from /proc's parent links)."""
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class _RssSampler:
    """Peak resident memory [MB] of every Python process below this one, sampled every 0.25 s in a thread."""

    def __init__(self) -> None:
        import threading
        self.peak: dict[int, float] = {}
        self.cpu: dict[int, float] = {}       # CPU seconds used (start-up included), as last seen: a lower bound
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            for pid in _descendants(os.getpid()):
                try:
                    if "python" not in Path(f"/proc/{pid}/comm").read_text():
                        continue
                except OSError:
                    continue
                mb = _rss_mb(pid)
                if mb is not None:
                    self.peak[pid] = max(self.peak.get(pid, 0.0), mb)
                try:
                    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                    self.cpu[pid] = (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime [s]
                except (OSError, IndexError, ValueError):
                    pass

    def __enter__(self) -> "_RssSampler":
        self._t.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join()

    def summary(self) -> dict:
        vals = sorted(self.peak.values())
        if not vals:
            return {}
        return {"rss_mb_median": statistics.median(vals), "rss_mb_max": vals[-1], "rss_mb_total": sum(vals),
                "processes": float(len(vals)), "cpu_s_total": sum(self.cpu.values())}


def _config_file(n: int, T: float, directory: Path) -> Path:
    """paper_fixed (n = 5) or scaled_config(n), as a YAML file (the launcher takes a path)."""
    if n == 5:
        return FIXED
    path = directory / f"scale_{n}.yaml"
    path.write_text(yaml.safe_dump(scaled_config(n, T=T), sort_keys=False))
    return path


def bench_layout(n: int, per: str, executor: str, T: float, design_file: bool = True, local: bool = True) -> dict:
    """N agents through the launcher (consensus_agent.launch.run_experiment), ``per`` agents per process
    (an integer, or "auto": the launcher's default), lockstep: steps/s after sample 0, launch to sample 0,
    peak resident memory per process (agents, topology manager; the launcher itself is not counted)."""
    import io

    from consensus_agent.launch import Console, RunPlan, run_experiment

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cfg = _config_file(n, T, Path(tmp))
        console = Console(quiet=True, stdout=io.StringIO())
        plan = RunPlan(config=cfg, mode="lockstep", T=T, out=out, quiet=True, executor=executor,
                       agents_per_process=None if per == "auto" else int(per), design_file=design_file,
                       discovery_timeout=240.0, timeout=900.0,
                       overrides=(f"runtime.local_delivery={'true' if local else 'false'}",))
        with _RssSampler() as rss:
            result = run_experiment(plan, console=console)
        if result.exit_status != 0:
            raise RuntimeError(f"launch failed ({result.exit_status}): cause {result.cause}; {result.note}")
        res = {"steps_per_s": float(result.samples_per_second), "launch_to_sample0_s": float(result.discovery_time),
               "agent_processes": float(sum(1 for nd in result.nodes if nd.name.startswith("agent")))}
        res.update(rss.summary())
        return res


def bench_rt(n: int, rate: float, wall: float, executor: str | None = None) -> dict:
    """N agents in real time at ``rate`` samples/s (h = 0.01 s, time_scale = rate h) for ``wall`` s: the agents'
    tick periods (their reports' histogram, consensus_core.periods): the worst agent's p50 and p99 [ms], the
    share of periods longer than 1.5 x nominal (over all agents), and whether the monitor got every sample."""
    import io
    import json

    from consensus_agent.launch import Console, RunPlan, run_experiment

    with tempfile.TemporaryDirectory() as tmp:
        cfg = _config_file(n, wall, Path(tmp))
        out = Path(tmp) / "run"
        scale = rate * 0.01
        plan = RunPlan(config=cfg, mode="realtime", T=wall * scale, out=out, quiet=True, executor=executor,
                       overrides=(f"runtime.time_scale={scale!r}",))
        own0, wall0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        with _RssSampler() as rss:
            result = run_experiment(plan, console=Console(quiet=True, stdout=io.StringIO()))
        own1, elapsed = resource.getrusage(resource.RUSAGE_SELF), time.monotonic() - wall0
        periods = [json.loads(p.read_text()).get("tick_period") for p in sorted((out / "reports").glob("*.json"))]
        periods = [p for p in periods if p and p["count"]]
        if not periods:
            raise RuntimeError(f"rt-{n}-{rate:g}: no agent reported tick periods (exit status {result.exit_status}, "
                               f"cause {result.cause}; {result.note})")
        count = sum(p["count"] for p in periods)
        late = sum(p["late_share"] * p["count"] for p in periods) / count if count else float("nan")
        return {"nominal_ms": 1e3 / rate, "p50_ms": 1e3 * max(p["p50_s"] for p in periods),
                "p99_ms": 1e3 * max(p["p99_s"] for p in periods), "late_share_pct": 100.0 * late,
                "all_samples_recorded": float(result.trajectory_path is not None),
                "exit_status": float(result.exit_status), **_cpu_budget(rss, own0, own1, elapsed, n, rate, wall)}


def _cpu_budget(rss: "_RssSampler", own0, own1, elapsed: float, n: int, rate: float, wall: float) -> dict:
    """Where a real-time run's CPU went: the node processes' CPU seconds (start-up included; the sampler's last
    reading, so a lower bound) and the launcher's (its monitor decodes every sample), the machine's share
    they used over the launch, and the CPU per agent-sample against the budget the cores allow at this rate
    (cores / (N x rate)): a run whose cost exceeds its budget cannot keep its schedule on this machine."""
    nodes = sum(rss.cpu.values())
    launcher = (own1.ru_utime + own1.ru_stime) - (own0.ru_utime + own0.ru_stime)
    cores = os.cpu_count() or 1
    samples = n * rate * wall
    return {"cpu_nodes_s": nodes, "cpu_launcher_s": launcher,
            "machine_busy_pct": 100.0 * (nodes + launcher) / (elapsed * cores),
            "cpu_per_agent_sample_us": 1e6 * (nodes + launcher) / samples,
            "budget_per_agent_sample_us": 1e6 * cores / (n * rate)}


def _in_lists(n: int) -> str:
    """The in-neighbours of every agent of the procs-N case's config (the union of its graphs), in the
    ``--in`` form of scripts/lockstep_floor.py."""
    from consensus_core.config import load_experiment

    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_experiment(_config_file(n, 1.0, Path(tmp)))
    A = sum(g.adjacency for g in cfg.topology.graphs)
    return ";".join(",".join(str(j) for j in np.flatnonzero(A[i] > 0)) for i in range(n))


def bench_floor(n: int, per: int, executor: str, steps: int, same_graph: bool = False) -> dict:
    """The lockstep floor (scripts/lockstep_floor.py): n agents, ``per`` per process, trivial maths, on a ring
    or (``same_graph``) on the graph of the procs-N case's config (the same data deliveries per step)."""
    import subprocess

    from consensus_agent.launch.nodes import reserved_domain

    groups = [list(range(i, min(i + per, n))) for i in range(0, n, per)]
    graph = ["--in", _in_lists(n)] if same_graph else []
    with reserved_domain(None) as domain, _RssSampler() as rss:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
        procs = [subprocess.Popen([sys.executable, str(FLOOR), "--n", str(n), "--agents", ",".join(map(str, g)),
                                   "--steps", str(steps), "--executor", executor, *graph], env=env, text=True,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE) for g in groups]
        outs = [p.communicate(timeout=600) for p in procs]
    if any(p.returncode != 0 for p in procs):
        raise RuntimeError("floor failed: " + " | ".join(e[-300:] for _, e in outs))
    first, last = [], []
    for o, _ in outs:
        for line in o.splitlines():
            if line.startswith("floor: agent"):
                parts = line.split()
                first.append(float(parts[4]))
                last.append(float(parts[6]))
    res = {"steps_per_s": steps / (max(last) - max(first))}
    res.update(rss.summary())
    return res


def bench_startup(n: int, design_file: bool) -> dict:
    """One agent process (agent1 of paper_fixed / scaled_config(n)) alone: exec to its ``ready`` line [s,
    wall] and the CPU time it used until then (user + system, less sensitive to the machine's load), with
    the launcher's precomputed design file or designing from the config."""
    import dataclasses
    import subprocess

    from consensus_core.config import load_experiment
    from consensus_core.design.design_file import write_design
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.agent_step import prepare_for_nodes
    from consensus_agent.launch.nodes import reserved_domain

    with tempfile.TemporaryDirectory() as tmp:
        src = _config_file(n, 1.0, Path(tmp))
        cfg = load_experiment(src)
        path = Path(tmp) / "config.yaml"
        path.write_text(cfg.to_yaml())
        cfg = load_experiment(path)
        args = ["-p", f"config:={path}", "-p", "agent:=agent1"]
        if design_file:
            d = dataclasses.replace(design_network(cfg), config=cfg)
            prepare_for_nodes(d)
            write_design(d, Path(tmp) / "design.bin", config_file=path)
            args += ["-p", f"design:={Path(tmp) / 'design.bin'}"]
        with reserved_domain(None) as domain:
            env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")
            t0 = time.perf_counter()
            p = subprocess.Popen([sys.executable, "-m", "consensus_agent.agent_node", "--ros-args", *args,
                                  "-r", "__node:=agent1"], env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True)
            ready = cpu = None
            for line in p.stdout:
                if "ready:" in line:
                    ready = time.perf_counter() - t0
                    fields = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
                    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime
                    break
            p.send_signal(2)
            p.communicate(timeout=60)
    if ready is None:
        raise RuntimeError("the agent process never printed its ready line")
    return {"exec_to_ready_s": ready, "cpu_to_ready_s": cpu}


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
    import importlib.util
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
            # the generated module is loaded from its file, under its own name (the cache is no package)
            spec = importlib.util.spec_from_file_location(f.stem, f)
            mod = importlib.util.module_from_spec(spec)
            sys.modules[f.stem] = mod
            spec.loader.exec_module(mod)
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
    m = re.fullmatch(r"netloop-(\d+)", name)
    if m:
        return bench_netloop(args.T, int(m[1]))
    if name == "batch-numpy":
        with _engine("numpy"):
            return bench_batch(min(args.T, 2.0), args.runs)
    if name == "inproc-single":
        return bench_inprocess(FIXED, args.T, "single", args.local_delivery)
    if name == "inproc-events":
        return bench_inprocess(FIXED, args.T, "events", args.local_delivery)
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
    m = re.fullmatch(r"procs-(\d+)-(auto|\d+)-(single|events)(-nodesign)?", name)
    if m:
        return bench_layout(int(m[1]), m[2], m[3], args.T_scale, design_file=m[4] is None, local=args.local_delivery)
    m = re.fullmatch(r"floor(cfg)?-(\d+)-(\d+)-(single|events)", name)
    if m:
        return bench_floor(int(m[2]), int(m[3]), m[4], args.floor_steps, same_graph=m[1] is not None)
    m = re.fullmatch(r"rt-(\d+)-(\d+)(-events)?", name)
    if m:
        return bench_rt(int(m[1]), float(m[2]), args.rt_wall, "events" if m[3] else None)
    m = re.fullmatch(r"startup-(\d+)(-nodesign)?", name)
    if m:
        return bench_startup(int(m[1]), design_file=m[2] is None)
    if name.startswith("scale-"):
        n = int(name.split("-", 1)[1])
        from consensus_core.config import parse_experiment
        cfg = parse_experiment(scaled_config(n, T=args.T_scale), source=f"<scaled {n}>")
        return bench_inprocess(cfg, args.T_scale, "events", args.local_delivery)
    raise SystemExit(f"benchmark: unknown case {name!r}")


CASES = ("reference", "reference-numpy", "batch", "batch-1000", "batch-2t", "batch-fast", "netloop-1", "netloop-4", "batch-numpy", "inproc-single", "inproc-events", "procs", "realtime", "scale-20", "scale-50",
         "law-rank1", "law-lqr", "law-rank1-numpy", "law-lqr-numpy", "candidate-c", "candidate-numba", "candidate-python",
         "startup-5", "startup-5-nodesign", "startup-50", "startup-50-nodesign",
         "floor-5-1-single", "procs-5-1-single", "floor-5-1-events", "procs-5-1-events",
         "floor-5-5-events", "procs-5-5-events", "floorcfg-5-1-single", "floorcfg-5-1-events",
         *(f"procs-{n}-auto-{e}" for n in (5, 10, 20, 50, 100) for e in ("single", "events")),
         "procs-50-1-single")
#: parametrised cases (any N, P): procs-N-P|auto-single|events[-nodesign], floor-N-P-single|events, startup-N[-nodesign]
CASE_PATTERN = re.compile(r"(procs-\d+-(auto|\d+)-(single|events)(-nodesign)?|floor(cfg)?-\d+-\d+-(single|events)|rt-\d+-\d+(-events)?"
                          r"|startup-\d+(-nodesign)?|netloop-\d+)")


def _case(name: str) -> str:
    if name in CASES or CASE_PATTERN.fullmatch(name):
        return name
    raise argparse.ArgumentTypeError(f"unknown case {name!r}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", nargs="+", type=_case, default=list(CASES),
                   help=f"cases (default all): {', '.join(CASES)}; and any procs-N-P-EXECUTOR, floor[cfg]-N-P-EXECUTOR, "
                        f"startup-N")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--T", type=float, default=10.0, help="horizon [s] of each run (h = 0.01: 100 samples/s)")
    p.add_argument("--T-scale", type=float, default=2.0, help="horizon of the scale-N runs")
    p.add_argument("--floor-steps", type=int, default=2000, help="steps of the floor-* runs")
    p.add_argument("--runs", type=int, default=200, help="Monte Carlo runs of the batch case")
    p.add_argument("--rt-wall", type=float, default=60.0, help="wall seconds of each rt-N-R case")
    p.add_argument("--local-delivery", choices=("true", "false"), default="true",
                   help="runtime.local_delivery of the in-process and launcher cases (false: co-hosted nodes "
                        "over DDS too, the comparison)")
    p.add_argument("--json", type=Path, default=None, help="write raw results here")
    p.add_argument("--markdown", action="store_true")
    p.add_argument("--profile", type=Path, default=None, metavar="DIR",
                   help="run every node process under cProfile (CONSENSUS_PROFILE): DIR/<prog>-<pid>.prof each; "
                        "the numbers measured with it on are the profiler's, not the runtime's")
    if argv is None and len(sys.argv) == 5 and sys.argv[1] == "--probe":  # internal: bench_candidates
        import json
        print(json.dumps(_probe(*sys.argv[2:])))
        return 0
    args = p.parse_args(argv)
    args.local_delivery = args.local_delivery == "true"
    if args.profile is not None:
        os.environ["CONSENSUS_PROFILE"] = str(args.profile.resolve())

    machine = {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
               "processor": platform.processor() or platform.machine(),
               "load_avg_start": os.getloadavg(), "local_delivery": args.local_delivery}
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
