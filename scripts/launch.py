#!/usr/bin/env python3
"""Launch one experiment: every agent and the topology manager as its own OS process.

    python scripts/launch.py --config configs/paper_fixed.yaml [--mode lockstep|realtime] [--T 20]
                             [--set design.mu=0.1 ...] [--out DIR] [--domain-id N] [--timeout S]
                             [--record [BAG]] [--inprocess] [--quiet]

The effective configuration (file + ``--set``/``--T``/``--mode``) is validated, written to
``<out>/config.yaml`` and handed to every node as ``-p config:=<that file>``. The nodes run on an
isolated ROS_DOMAIN_ID (a free one from domain_coordinator unless ``--domain-id``). The topology
manager holds sample 0 back until the ROS graph is connected and the observers (this script's
monitor, the recorder with ``--record``) have announced on ``<ns>/ready`` that their own
subscriptions have matched (``expect_ready``); this script shows discovery and
progress through a thin rclpy monitor in its own process, stops everything once every agent has
published its last sample K (t_K <= T), and prints a per-node summary. The collected trajectory is
saved as ``<out>/trajectory.npz``.

Process management (start, logs, SIGINT -> SIGTERM -> SIGKILL) is the ROS-free package
``consensus_agent.launch``; only the monitor at the end of this file imports rclpy.

Exit status: 0 success; 1 a node failed (named, with its log tail); 2 bad input; 124 ``--timeout``
expired; 130 interrupted (SIGINT, Ctrl-C); 143 terminated (SIGTERM).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import importlib.util
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from consensus_core import wire
from consensus_agent.launch import LaunchError, ProcessManager, ProcessResult, ProcessSpec
from consensus_core.config import apply_overrides
from consensus_core.errors import OverrideError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_TIMEOUT = 124
EXIT_SIGINT = 130
EXIT_SIGTERM = 143

AGENT_MODULE = "consensus_agent.agent_node"
TOPOLOGY_MODULE = "topology_manager.topology_node"
RECORDER_MODULE = "consensus_agent.recorder_node"
TOPOLOGY_NAME = "topology_manager"
RECORDER_NAME = "recorder"
#: node name of this script's monitor (an observer the topology manager waits for: expect_ready)
MONITOR_NAME = "launch_monitor"
#: the recorder prints this line once it holds sample K of every agent (see docs/launch.md)
RECORDER_COMPLETE = "recorder: complete"
MODES = ("lockstep", "realtime")


class UsageError(Exception):
    """Bad command line or configuration: exit 2 with this one-line message."""


# ================================================================================================
# command line
# ================================================================================================
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="launch.py", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit status: 0 ok, 1 a node failed, 2 bad input, 124 timeout, 130 SIGINT, 143 SIGTERM")
    p.add_argument("--config", required=True, help="experiment YAML file")
    p.add_argument("--mode", choices=MODES, help="runtime mode (default: the config's runtime.mode)")
    p.add_argument("--T", type=float, dest="T", metavar="SECONDS", help="horizon T [s] (simulation.T)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a config value: dotted key, YAML value (e.g. design.mu=0.1, "
                        "agents.agent3.x0=[0,1,0]); repeatable, applied in order before --T/--mode")
    p.add_argument("--out", metavar="DIR",
                   help="run directory: config.yaml, logs/, trajectory.npz, summary.json "
                        "(default: runs/<name>-<date>-<time>)")
    p.add_argument("--domain-id", type=int, metavar="N",
                   help="ROS_DOMAIN_ID for every node (default: a free one from domain_coordinator)")
    p.add_argument("--timeout", type=float, metavar="SECONDS", help="overall deadline of the run")
    p.add_argument("--record", nargs="?", const="", default=None, metavar="BAG",
                   help="record every topic with consensus_agent.recorder_node into BAG "
                        "(default: <out>/bag); started first, stopped last")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="bag storage (--record)")
    p.add_argument("--record-drain", type=float, default=10.0, metavar="SECONDS",
                   help=f"--record: after the last sample, how long the agents stay up until the recorder "
                        f"prints {RECORDER_COMPLETE!r} (default 10)")
    p.add_argument("--inprocess", action="store_true",
                   help="run all nodes in this one process (consensus_agent.inprocess.run_inprocess)")
    p.add_argument("--quiet", action="store_true", help="no banner and no progress lines")
    g = p.add_argument_group("process management")
    g.add_argument("--discovery-timeout", type=float, default=60.0, metavar="SECONDS",
                   help="how long the topology manager waits for the graph before giving up (default 60)")
    g.add_argument("--start-delay", type=float, default=0.5, metavar="SECONDS",
                   help="topology manager start_delay: real-time mode, wall s from segment 0 to the common "
                        "start (default 0.5)")
    g.add_argument("--sigint-timeout", type=float, default=10.0, metavar="SECONDS",
                   help="seconds between SIGINT and SIGTERM at shutdown (default 10)")
    g.add_argument("--sigterm-timeout", type=float, default=5.0, metavar="SECONDS",
                   help="seconds between SIGTERM and SIGKILL at shutdown (default 5)")
    g.add_argument("--executor", choices=("single", "events"), default="single",
                   help="--inprocess: rclpy executor of the one process (default single)")
    g.add_argument("--python", default=sys.executable, metavar="EXE",
                   help="interpreter for the nodes (default: this one)")
    g.add_argument("--agent-module", default=AGENT_MODULE, help=argparse.SUPPRESS)
    g.add_argument("--topology-module", default=TOPOLOGY_MODULE, help=argparse.SUPPRESS)
    g.add_argument("--recorder-module", default=RECORDER_MODULE, help=argparse.SUPPRESS)
    return p


def check_args(args: argparse.Namespace) -> None:
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise UsageError(f"--domain-id: expected 0..232, found {args.domain_id}")
    for name in ("T", "timeout", "discovery_timeout", "start_delay", "sigint_timeout", "sigterm_timeout",
                 "record_drain"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v >= 0 and (v > 0 or name == "start_delay")):
            raise UsageError(f"--{name.replace('_', '-')}: expected a positive number, found {v}")
    if args.record is not None and not args.inprocess and _find_module(args.recorder_module) is None:
        raise UsageError(f"--record needs the recorder node {args.recorder_module}, which is not installed "
                         f"(module not found); run without --record")
    if args.record is not None and args.inprocess:
        raise UsageError("--record is not available with --inprocess")


def _find_module(name: str):
    try:
        return importlib.util.find_spec(name)
    except ImportError:  # the parent package is missing
        return None


# ================================================================================================
# configuration
# ================================================================================================
def effective_config(args: argparse.Namespace):
    """Load the config file, apply ``--set``, ``--T``, ``--mode``, validate; returns (config, mode)."""
    from consensus_core.config import parse_experiment
    from consensus_core.errors import ConsensusError

    path = Path(args.config)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise UsageError(f"--config {path}: cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise UsageError(f"--config {path}: not valid YAML: {exc}") from None
    overrides = list(args.overrides)
    if args.T is not None:
        overrides.append(f"simulation.T={args.T!r}")
    if args.mode is not None:
        overrides.append(f"runtime.mode={args.mode}")
    try:
        data = apply_overrides(data, overrides)
        source = str(path) + (" (with overrides)" if overrides else "")
        cfg = parse_experiment(data, source=source)
    except (OverrideError, ConsensusError) as exc:
        raise UsageError(str(exc)) from None
    return cfg, cfg.runtime.mode


def write_effective_config(cfg, run_dir: Path) -> Path:
    """Write the validated config to ``<run_dir>/config.yaml`` and check it loads back the same."""
    from consensus_core.config import load_experiment

    out = run_dir / "config.yaml"
    out.write_text(f"# effective configuration written by scripts/launch.py from {cfg.source}\n"
                   + cfg.to_yaml())
    back = load_experiment(out)
    if back.raw != cfg.raw:  # pragma: no cover - would be a to_yaml bug
        raise LaunchError(f"{out}: the written configuration does not load back to the same values")
    return out.resolve()


def default_run_dir(cfg) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{cfg.name}-{stamp}"
    d, n = base, 1
    while d.exists():
        n += 1
        d = base.with_name(f"{base.name}-{n}")
    return d


# ================================================================================================
# process specs
# ================================================================================================
def ros_args(params: dict[str, Any], remaps: dict[str, str] | None = None) -> list[str]:
    """``--ros-args -p k:=v ... -r a:=b``; floats keep a decimal point (parameters are typed)."""
    out = ["--ros-args"]
    for k, v in params.items():
        if isinstance(v, bool):
            text = "true" if v else "false"
        elif isinstance(v, (list, tuple)):
            text = "[" + ", ".join(str(x) for x in v) + "]"   # a string array (rcl parses YAML)
        elif isinstance(v, float):
            text = repr(float(v))
        else:
            text = str(v)
        out += ["-p", f"{k}:={text}"]
    for k, v in (remaps or {}).items():
        out += ["-r", f"{k}:={v}"]
    return out


def node_specs(args: argparse.Namespace, cfg, mode: str, config_path: Path, bag: Path | None, *,
               observers: list[str] = (MONITOR_NAME,)) -> list[ProcessSpec]:
    """Recorder (if any, stopped last), topology manager, agents: in start order.

    ``observers``: node names the topology manager waits for before sample 0 (their subscription on
    every topic and their readiness on ``<ns>/ready``: ``expect_ready``); with a bag, also the
    recorder (``expect_recorder``).
    """
    py = args.python
    specs = []
    if bag is not None:
        specs.append(ProcessSpec(RECORDER_NAME, (py, "-m", args.recorder_module, *ros_args(
            {"config": str(config_path), "output": str(bag), "storage": args.storage})), stop_stage=1))
    specs.append(ProcessSpec(TOPOLOGY_NAME, (py, "-m", args.topology_module, *ros_args(
        {"config": str(config_path), "mode": mode, "expect_recorder": bag is not None,
         **({"expect_ready": list(observers)} if observers else {}),
         "discovery_timeout": float(args.discovery_timeout), "start_delay": float(args.start_delay)}))))
    for a in cfg.agents:
        specs.append(ProcessSpec(a.name, (py, "-m", args.agent_module, *ros_args(
            {"config": str(config_path), "agent": a.name, "mode": mode},
            {"__node": a.name}))))
    return specs


def child_environment(domain_id: int, run_dir: Path) -> dict[str, str]:
    """What every node (and this script's monitor) gets on top of the launcher's environment."""
    env = {"ROS_DOMAIN_ID": str(domain_id), "PYTHONUNBUFFERED": "1"}
    # no Fast DDS shared-memory segments left behind by a SIGKILL (see README); keep a user's choice
    env["FASTDDS_BUILTIN_TRANSPORTS"] = os.environ.get("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
    env["ROS_LOG_DIR"] = os.environ.get("ROS_LOG_DIR", str((run_dir / "logs" / "ros").resolve()))
    env["RCUTILS_COLORIZED_OUTPUT"] = os.environ.get("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


@contextlib.contextmanager
def reserved_domain(requested: int | None):
    """The ROS domain for the run: ``requested``, or a free one held reserved until the run ends."""
    if requested is not None:
        yield requested
        return
    import domain_coordinator

    # domain_coordinator.domain_id() keeps a port bound while its context is open. Enter and leave
    # it by hand: an OSError thrown into its generator would make it retry and fail confusingly.
    cm = domain_coordinator.domain_id()
    did = cm.__enter__()
    try:
        yield did
    finally:
        cm.__exit__(None, None, None)


# ================================================================================================
# signals
# ================================================================================================
class SignalLatch:
    """Records SIGINT/SIGTERM instead of raising; a second one hurries a running shutdown."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.manager: ProcessManager | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> "SignalLatch":
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)

    def _handle(self, signum: int, frame: Any) -> None:
        if self.manager is not None and (self.signum is not None or self.manager.shutting_down):
            self.manager.hurry()  # already stopping: send the next signal now
        if self.signum is None:
            self.signum = signum

    @property
    def exit_code(self) -> int:
        return EXIT_SIGTERM if self.signum == signal.SIGTERM else EXIT_SIGINT


# ================================================================================================
# output
# ================================================================================================
class Console:
    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.tty = sys.stdout.isatty()
        self._last_line = 0.0
        self._open = False

    def info(self, text: str) -> None:
        if not self.quiet:
            self._end_progress()
            print(text, flush=True)

    def always(self, text: str) -> None:
        self._end_progress()
        print(text, flush=True)

    def error(self, text: str) -> None:
        self._end_progress()
        print(text, file=sys.stderr, flush=True)

    def progress(self, text: str, *, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if self.tty:
            if force or now - self._last_line >= 0.2:
                print("\r\033[K" + text, end="", flush=True)
                self._open = True
                self._last_line = now
        elif force or now - self._last_line >= 5.0:
            print(text, flush=True)
            self._last_line = now

    def _end_progress(self) -> None:
        if self._open:
            print(flush=True)
            self._open = False


def failure_report(r: ProcessResult, lines: int = 20, prefix: str = "") -> str:
    """``launch: node 'agent3' failed: exited early with status 3 (log: ...)`` and the log's tail."""
    from consensus_agent.launch import tail

    body = "\n".join("    | " + ln for ln in tail(r.log_path, lines)) or "    | (empty log)"
    return f"launch: {prefix}node {r.name!r} failed: {r.reason} (log: {r.log_path}); last lines:\n{body}"


# ================================================================================================
# multi-process run
# ================================================================================================
@dataclass
class RunStats:
    wall_start: float = field(default_factory=time.monotonic)
    first_sample: float | None = None   # monotonic time sample 0 was first seen
    done: float | None = None           # monotonic time every agent reached K
    newest: dict[str, int] = field(default_factory=dict)
    trajectory_path: Path | None = None
    note: str = ""
    cause: str | None = None            # the node whose failure ended the run


def run_processes(args: argparse.Namespace, cfg, mode: str, run_dir: Path, out: Console) -> int:
    from consensus_core.design.network_design import design_network
    from consensus_core.errors import ConsensusError

    K = cfg.simulation.num_samples
    h = cfg.simulation.h
    bag = None
    if args.record is not None:
        bag = Path(args.record).resolve() if args.record else (run_dir / "bag").resolve()
        if bag.exists():
            raise UsageError(f"--record {bag}: already exists")
    try:
        design = design_network(cfg)  # fail here, once, rather than in every node
    except ConsensusError as exc:
        raise UsageError(str(exc)) from None
    config_path = write_effective_config(cfg, run_dir)
    stats = RunStats()
    with SignalLatch() as latch, reserved_domain(args.domain_id) as domain_id:
        env = child_environment(domain_id, run_dir)
        os.environ.update(env)  # the monitor below is a participant of the same domain
        out.info(f"launch: {cfg.name}: {cfg.num_agents} agents, mode {mode}, T = {cfg.simulation.T:g} s "
                 f"(K = {K} samples of h = {h:g} s), ROS_DOMAIN_ID={domain_id}")
        out.info(f"launch: run directory {run_dir}  (logs in {run_dir / 'logs'})")
        # the monitor comes first; the topology manager waits for its subscriptions and its readiness
        # (expect_ready), and for the recorder's (expect_recorder) with --record
        monitor = RosMonitor(design)
        specs = node_specs(args, cfg, mode, config_path, bag, observers=[MONITOR_NAME])
        pm = ProcessManager(run_dir / "logs", sigint_timeout=args.sigint_timeout,
                            sigterm_timeout=args.sigterm_timeout)
        latch.manager = pm
        deadline = stats.wall_start + args.timeout if args.timeout else math.inf
        code: int | None = None
        timed_out = False

        def stop_reason() -> str | None:
            """Why the run must end now (signal, failed node, deadline), or None."""
            nonlocal code, timed_out
            if latch.signum is not None:
                out.always(f"launch: {signal.Signals(latch.signum).name} received; stopping the nodes "
                           f"(again to hurry)")
                code = latch.exit_code
                return "signal"
            failed = [r for r in pm.poll() if not r.ok]
            if failed:
                stats.cause = failed[0].name
                return "failure"
            if time.monotonic() >= deadline:
                timed_out = True
                out.always(f"launch: --timeout {args.timeout:g} s expired; stopping the nodes")
                return "timeout"
            return None

        def record_pids() -> None:
            _write_json(run_dir / "processes.json", {
                "domain_id": domain_id, "launcher_pid": os.getpid(),
                "processes": [{"name": n, "pid": pm.pid(n), "log": str(pm.log_path(n)),
                               "argv": list(next(s.argv for s in specs if s.name == n))} for n in pm.names]})

        try:
            try:
                # Recorder first, but without waiting for it: the topology manager holds sample 0 back
                # until the recorder's subscriptions are in the graph AND the recorder has announced
                # that its own readers have matched every publisher (expect_recorder/expect_ready).
                for spec in specs:
                    pm.start(spec)
            finally:
                record_pids()
            while stop_reason() is None:
                monitor.spin(0.05)
                now = time.monotonic()
                newest = monitor.newest()
                if stats.first_sample is None and any(k >= 0 for k in newest.values()):
                    stats.first_sample = now
                    out.progress(f"launch: graph connected after {now - stats.wall_start:.1f} s; running",
                                 force=True)
                if stats.first_sample is None:
                    ready = f", ready: {', '.join(sorted(monitor.ready))}" if monitor.ready else ""
                    out.progress(f"launch: waiting for discovery ({monitor.agents_discovered()}/{cfg.num_agents} "
                                 f"agents seen{ready}, {now - stats.wall_start:.1f} s)")
                    continue
                k_min = max(min(newest.values()), 0)
                out.progress(f"launch: t = {k_min * h:.2f} / {cfg.simulation.T:g} s  sample {k_min}/{K}  "
                             f"{monitor.samples_per_second():.0f} samples/s  wall {now - stats.wall_start:.1f} s")
                if monitor.all_done(K):
                    stats.done = now
                    out.progress(f"launch: sample {K} (t = {K * h:.2f} s) reached by every agent, "
                                 f"{now - stats.first_sample:.2f} s after sample 0", force=True)
                    break
            if bag is not None and stats.done is not None:
                # Agents stay alive until the recorder has everything: a recorder that matched an agent
                # late still gets its history (transient local) only while that agent lives.
                drain_deadline = time.monotonic() + args.record_drain
                log = pm.log_path(RECORDER_NAME)
                while not _log_has(log, RECORDER_COMPLETE):
                    if stop_reason() is not None:
                        break
                    if time.monotonic() >= drain_deadline:
                        stats.note = (f"the recorder did not print {RECORDER_COMPLETE!r} within --record-drain "
                                      f"{args.record_drain:g} s; the bag may lack the last samples")
                        out.error(f"launch: warning: {stats.note}")
                        break
                    out.progress("launch: waiting for the recorder to confirm it has every sample")
                    monitor.spin(0.05)
        except _StopRun:
            pass
        finally:
            stats.newest = dict(monitor.newest())
            out.progress(f"launch: stopping {len(pm.running())} nodes (SIGINT)", force=True)
            results = pm.shutdown()
            if stats.done is not None:
                run_time = stats.done - (stats.first_sample or stats.done)
                traj, stats.note = monitor.trajectory(meta={
                    "engine": "ros2-multiprocess", "mode": mode, "config": cfg.name,
                    "seed": cfg.simulation.seed, "domain_id": domain_id, "wall_time_s": run_time,
                    "steps_per_s": K / run_time if run_time > 0 else None})
                if traj is not None:
                    stats.trajectory_path = run_dir / "trajectory.npz"
                    save_trajectory_npz(traj, stats.trajectory_path)
            monitor.close()
        failures = sorted((r for r in results if not r.ok), key=lambda r: r.name != stats.cause)
        for r in failures:
            if stats.cause is not None and r.name != stats.cause:
                out.error(failure_report(r, lines=8, prefix="while stopping the others, "))
            else:
                out.error(failure_report(r))
        if code is None:
            if failures or stats.cause is not None:
                code = EXIT_FAILED
            elif timed_out:
                code = EXIT_TIMEOUT
            else:
                code = EXIT_OK
        print_summary(out, cfg, mode, results, stats, code, run_dir, domain_id)
        return code


def _log_has(path: Path, marker: str) -> bool:
    try:
        return marker in path.read_text(errors="replace")
    except OSError:
        return False


class _StopRun(Exception):
    """Leave the start-up phase early (signal, failure, deadline): go straight to the shutdown."""


def print_summary(out: Console, cfg, mode: str, results: list[ProcessResult], stats: RunStats, code: int,
                  run_dir: Path, domain_id: int) -> None:
    K = cfg.simulation.num_samples
    wall = time.monotonic() - stats.wall_start
    run_time = (stats.done - stats.first_sample) if stats.done and stats.first_sample else None
    rate = K / run_time if run_time else None
    lines = [f"launch: summary ({cfg.name}, {mode}, ROS_DOMAIN_ID={domain_id}):"]
    width = max([len(r.name) for r in results] + [4])
    for r in results:
        k = stats.newest.get(r.name)
        reached = "" if k is None else f"  sample {k if k >= 0 else '-'}/{K}"
        rc = "-" if r.returncode is None else str(r.returncode)
        lines.append(f"  {r.name:<{width}}  exit {rc:>4}  {'ok  ' if r.ok else 'FAIL'}  {r.reason}{reached}")
    lines.append(f"  wall time {wall:.2f} s" + (
        f"; samples 0..{K} in {run_time:.2f} s after discovery ({rate:.0f} samples/s)" if rate else
        "; the run did not reach the last sample"))
    if stats.trajectory_path is not None:
        lines.append(f"  trajectory: {stats.trajectory_path}")
    if stats.note:
        lines.append(f"  note: {stats.note}")
    lines.append(f"  exit status {code}")
    out.always("\n".join(lines))
    _write_json(run_dir / "summary.json", {
        "experiment": cfg.name, "mode": mode, "domain_id": domain_id, "exit_status": code, "cause": stats.cause,
        "num_samples": K, "wall_time": wall, "run_time": run_time, "samples_per_second": rate,
        "discovery_time": (stats.first_sample - stats.wall_start) if stats.first_sample else None,
        "trajectory": str(stats.trajectory_path) if stats.trajectory_path else None,
        "nodes": [{"name": r.name, "pid": r.pid, "returncode": r.returncode, "ending": r.ending, "ok": r.ok,
                   "reason": r.reason, "early": r.early, "log": str(r.log_path), "wall_time": r.wall_time,
                   "samples_reached": stats.newest.get(r.name)} for r in results]})


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


# ================================================================================================
# in-process run
# ================================================================================================
def run_inprocess_mode(args: argparse.Namespace, cfg, mode: str, run_dir: Path, out: Console) -> int:
    """Every node in this process (consensus_agent.inprocess.run_inprocess); same summary and files."""
    try:
        from consensus_agent.inprocess import RunTimeout, run_inprocess
    except ImportError as exc:
        raise UsageError(f"--inprocess needs consensus_agent.inprocess.run_inprocess: {exc}") from None
    from consensus_core.errors import ConsensusError

    write_effective_config(cfg, run_dir)
    K = cfg.simulation.num_samples
    t0 = time.monotonic()

    class _Terminated(BaseException):
        pass

    def on_term(signum: int, frame: Any) -> None:
        raise _Terminated

    old_term = signal.signal(signal.SIGTERM, on_term)
    code = EXIT_OK
    traj = None
    domain_id = args.domain_id
    try:
        with reserved_domain(args.domain_id) as domain_id:
            os.environ.update(child_environment(domain_id, run_dir))
            out.info(f"launch: {cfg.name}: {cfg.num_agents} agents in one process ({args.executor} executor), "
                     f"mode {mode}, T = {cfg.simulation.T:g} s (K = {K}), ROS_DOMAIN_ID={domain_id}")
            out.info(f"launch: run directory {run_dir}")
            traj = run_inprocess(cfg, mode=mode, domain_id=domain_id, timeout=args.timeout, executor=args.executor,
                                 discovery_timeout=args.discovery_timeout, start_delay=args.start_delay)
    except KeyboardInterrupt:
        code = EXIT_SIGINT
    except _Terminated:
        code = EXIT_SIGTERM
    except RunTimeout as exc:
        out.error(f"launch: {exc}")
        code = EXIT_TIMEOUT
    except ConsensusError as exc:
        out.error(f"launch: in-process run failed: {type(exc).__name__}: {exc}")
        code = EXIT_FAILED
    except Exception as exc:  # noqa: BLE001 - rclpy's ExternalShutdownException and the like
        if type(exc).__name__ == "ExternalShutdownException":
            code = EXIT_SIGTERM
        else:
            raise
    finally:
        signal.signal(signal.SIGTERM, old_term)
    wall = time.monotonic() - t0
    lines = [f"launch: summary ({cfg.name}, in-process, {mode}, ROS_DOMAIN_ID={domain_id}):"]
    path = None
    rate = None
    if traj is not None:
        path = run_dir / "trajectory.npz"
        save_trajectory_npz(traj, path)
        rate = traj.meta.get("steps_per_s")
        lines.append(f"  samples 0..{K}" + (f" at {rate:.0f} samples/s" if rate else ""))
        lines.append(f"  trajectory: {path}")
    lines.append(f"  wall time {wall:.2f} s")
    lines.append(f"  exit status {code}")
    out.always("\n".join(lines))
    _write_json(run_dir / "summary.json", {"experiment": cfg.name, "mode": mode, "inprocess": True,
                                           "domain_id": domain_id, "exit_status": code, "wall_time": wall,
                                           "num_samples": K, "samples_per_second": rate,
                                           "trajectory": str(path) if path else None})
    return code


# ================================================================================================
# trajectory file
# ================================================================================================
def save_trajectory_npz(traj, path: Path) -> None:
    """Write a Trajectory as ``.npz`` (:func:`consensus_core.simulation.trajectory.save_npz`)."""
    from consensus_core.simulation.trajectory import save_npz

    save_npz(traj, path)


def load_trajectory_npz(path: str | os.PathLike):
    """Read back what :func:`save_trajectory_npz` wrote (:func:`consensus_core.simulation.trajectory.load_npz`)."""
    from consensus_core.simulation.trajectory import load_npz

    return load_npz(path)


# ================================================================================================
# the thin rclpy part: a monitor node in this process
# ================================================================================================
class RosMonitor:
    """consensus_agent.monitor.RunMonitor on one node in a private Context of this process.

    No rclpy signal handlers: the launcher owns SIGINT and SIGTERM. The node subscribes to every
    state topic (transient local, so it also gets what was published before it matched), announces
    its readiness on ``<ns>/ready`` once those subscriptions (and the topology one) have matched
    (the topology manager waits for it: ``expect_ready``), and listens there to show who is ready.
    """

    def __init__(self, design) -> None:
        try:
            import rclpy
            from rclpy.context import Context
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.signals import SignalHandlerOptions

            from std_msgs.msg import String

            from consensus_agent import qos
            from consensus_agent.monitor import RunMonitor
            from consensus_agent.readiness import parse_ready
        except ImportError as exc:
            raise UsageError(f"the progress monitor needs rclpy and consensus_agent.monitor ({exc}); "
                             f"run with the project venv (source scripts/env.sh)") from None

        self._rclpy = rclpy
        cfg = design.config
        self.context = Context()
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            self.node = rclpy.create_node(MONITOR_NAME, namespace=cfg.runtime.namespace, context=self.context)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
            self.monitor = RunMonitor(self.node, design)
            self.monitor.announce_ready_when_matched()
            self.ready: set[str] = set()

            def on_ready(msg) -> None:
                name, waiting = parse_ready(msg.data)
                if waiting is None:
                    self.ready.add(name)

            self._ready_sub = self.node.create_subscription(String, wire.READY_TOPIC,
                                                            on_ready, qos.ready_qos())
        except BaseException:
            rclpy.try_shutdown(context=self.context)
            raise
        ns = cfg.runtime.namespace
        self.state_topics = [wire.resolve(ns, wire.state_topic(a.name)) for a in cfg.agents]
        self.topology_topic = wire.resolve(ns, wire.TOPOLOGY_TOPIC)

    def spin(self, timeout: float) -> None:
        """Handle what arrives within ``timeout`` s, then whatever is already queued."""
        self.executor.spin_once(timeout_sec=timeout)
        for _ in range(1000):
            before = sum(self.monitor.received)
            self.executor.spin_once(timeout_sec=0)
            if sum(self.monitor.received) == before:
                break

    def newest(self) -> dict[str, int]:
        return self.monitor.progress()

    def agents_discovered(self) -> int:
        """Agents whose state publisher this node has discovered."""
        return sum(1 for t in self.state_topics if self.node.count_publishers(t) > 0)

    def samples_per_second(self) -> float:
        return self.monitor.samples_per_second()

    def all_done(self, K: int) -> bool:
        return self.monitor.all_done(K)

    def trajectory(self, meta: dict):
        """(Trajectory, "") or (None, why not)."""
        from consensus_agent.monitor import IncompleteRun

        try:
            return self.monitor.trajectory(meta=meta), ""
        except IncompleteRun as exc:
            return None, f"no trajectory saved: {exc}"

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.executor.shutdown(timeout_sec=1.0)
        with contextlib.suppress(Exception):
            self.node.destroy_node()
        with contextlib.suppress(Exception):
            self._rclpy.try_shutdown(context=self.context)


# ================================================================================================
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = Console(args.quiet)
    try:
        check_args(args)
        cfg, mode = effective_config(args)
        run_dir = Path(args.out) if args.out else default_run_dir(cfg)
        try:
            (run_dir / "logs").mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"--out {run_dir}: cannot create: {exc.strerror or exc}") from None
        run_dir = run_dir.resolve()
        if args.inprocess:
            return run_inprocess_mode(args, cfg, mode, run_dir, out)
        return run_processes(args, cfg, mode, run_dir, out)
    except UsageError as exc:
        out.error(f"launch: error: {exc}")
        return EXIT_USAGE
    except LaunchError as exc:
        out.error(f"launch: error: {exc}")
        return EXIT_FAILED
    except KeyboardInterrupt:  # Ctrl-C before any node was started
        out.error("launch: interrupted")
        return EXIT_SIGINT


if __name__ == "__main__":
    sys.exit(main())
