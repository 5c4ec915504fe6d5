"""The one run-and-record path: :func:`run_experiment` (a :class:`RunPlan` in, a :class:`RunResult` out).

Multi-process (default): every agent, the topology manager and (``record``) the recorder as its own OS
process (:class:`~consensus_agent.launch.ProcessManager`); the launcher's monitor
(:mod:`.ros_monitor`, the only rclpy part, imported when a run starts) shows discovery and progress,
the run stops once every agent has published its last sample, and the collected trajectory is saved.
In process (``inprocess``): every node in this process (:class:`consensus_agent.inprocess.InProcessRun`).

Both write into the run directory: ``config.yaml`` (the effective configuration every node loads),
``logs/``, ``processes.json`` (multi-process), ``summary.json`` and ``trajectory.npz``; see
docs/launch.md. SIGINT/SIGTERM are latched (:class:`consensus_agent.stopping.StopLatch`): the first
stops the run in order (exit status 130/143), a second one hurries the shutdown.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from consensus_agent.stopping import StopLatch

from . import record_check, teardown
from .console import Console, failure_report
from .errors import PlanError
from .failures import RESTART, STOP, FailurePolicy
from .manager import ProcessManager
from .nodes import (agent_groups, child_environment, group_name, node_specs, report_path, reserved_domain,
                    scoped_environ)
from .plan import (
    EXIT_FAILED,
    EXIT_OK,
    EXIT_TIMEOUT,
    MONITOR_NAME,
    RECORDER_COMPLETE,
    RECORDER_NAME,
    NodeResult,
    RunPlan,
    RunResult,
    default_run_dir,
    effective_config,
    write_effective_config,
)
from .spec import ProcessResult

__all__ = ["run_experiment", "RunStats", "reliability_report", "DOMAIN_CHECK_S"]

#: With an explicit ``--domain-id``: default seconds the launcher listens for nodes already in its namespace
#: on that domain before it starts anything (``RunPlan.domain_check``; a reserved domain needs no check: no other
#: launcher holds it, and the children of a killed launcher die with it).
DOMAIN_CHECK_S = 2.0


def run_experiment(plan: RunPlan, *, console: Console | None = None) -> RunResult:
    """Run one experiment as ``plan`` says, write the run directory, print the summary.

    Parameters
    ----------
    plan
        What to run (validated here).
    console
        Where the lines go (default: ``Console(plan.quiet)`` on stdout/stderr).

    Returns
    -------
    RunResult
        ``exit_status`` 0 ok, 1 a node failed (named, with its log tail), 124 ``timeout``, 130 SIGINT,
        143 SIGTERM.

    Raises
    ------
    PlanError
        Bad input (option, configuration, existing bag, run directory not creatable): exit status 2.
    LaunchError
        The launch itself failed (e.g. a node could not be started): exit status 1.
    """
    t_start = time.monotonic()          # "launch to sample 0" counts from here (RunResult.discovery_time)
    out = console if console is not None else Console(plan.quiet)
    plan.validate()
    cfg, mode = effective_config(plan)
    run_dir = Path(plan.out) if plan.out is not None else default_run_dir(cfg)
    try:
        (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PlanError(f"--out {run_dir}: cannot create: {exc.strerror or exc}") from None
    run_dir = run_dir.resolve()
    if plan.inprocess:
        return _run_inprocess(plan, cfg, mode, run_dir, out)
    return _run_processes(plan, cfg, mode, run_dir, out, t_start)


# ================================================================================================
# multi-process run
# ================================================================================================
@dataclass
class RunStats:
    """What the monitor loop learns while a multi-process run goes on."""

    wall_start: float = field(default_factory=time.monotonic)
    launch_start: float | None = None   # when run_experiment was called (discovery_time counts from here)
    first_sample: float | None = None   # monotonic time sample 0 was first seen
    done: float | None = None           # monotonic time every agent reached its last sample
    newest: dict[str, int] = field(default_factory=dict)
    trajectory_path: Path | None = None
    note: str = ""
    cause: str | None = None            # the node whose failure ended the run
    monitor_rejected: dict = field(default_factory=dict)   # (sender, reason) -> count, the monitor's
    groups: dict = field(default_factory=dict)   # agent process name -> its agents (an agent group: several)
    verdict: "record_check.RecordVerdict | None" = None   # recorded runs: what the record decided
    teardown_hangs: dict = field(default_factory=dict)   # node -> warning: killed after its work was done


def _run_processes(plan: RunPlan, cfg, mode: str, run_dir: Path, out: Console, t_start: float) -> RunResult:
    from consensus_core.design.network_design import design_network
    from consensus_core.errors import ConsensusError
    from consensus_core.jsonio import write_json
    from consensus_core.simulation.memory import check_trajectory_memory
    from consensus_core.resume import ResumePoint, write_resume_point
    from consensus_core.simulation.trajectory import save_npz

    last = cfg.simulation.num_samples
    h = cfg.simulation.h
    bag = None
    if plan.record:
        bag = Path(plan.bag).resolve() if plan.bag else (run_dir / "bag").resolve()
        if bag.exists():
            raise PlanError(f"--record {bag}: already exists")
    try:
        design = design_network(cfg)  # fail here, once, rather than in every node
        check_trajectory_memory(design, what="the launcher's monitor (the run's trajectory)")
    except ConsensusError as exc:
        raise PlanError(str(exc)) from None
    config_path = write_effective_config(cfg, run_dir)
    design_path = None
    if plan.design_file:
        # the design the nodes would compute from config.yaml (same raw config, so the same floats): theirs
        # to load instead of designing the whole network in every process
        from consensus_core.design.design_file import DESIGN_FILE_NAME, write_design
        from consensus_core.simulation.agent_step import prepare_for_nodes

        as_loaded = dataclasses.replace(design, config=dataclasses.replace(cfg, source=str(config_path)))
        try:
            # every agent's stepper built first (the compiled steps into the cache), so the file holds what the
            # nodes call; a CONSENSUS_STEP=compiled that cannot compile fails here, named, before any process
            prepare_for_nodes(as_loaded)
            design_path = write_design(as_loaded, run_dir / DESIGN_FILE_NAME, config_file=config_path)
        except ConsensusError as exc:
            raise PlanError(str(exc)) from None
    stats = RunStats(launch_start=t_start)
    pm = ProcessManager(run_dir / "logs", sigint_timeout=plan.sigint_timeout, sigterm_timeout=plan.sigterm_timeout)
    with StopLatch(on_repeat=pm.hurry) as stop, reserved_domain(plan.domain_id) as domain_id, \
            scoped_environ(child_environment(domain_id, run_dir)):
        # the monitor below is a participant of the same domain (hence the scoped environment)
        out.info(f"launch: {cfg.name}: {cfg.num_agents} agents, mode {mode}, T = {cfg.simulation.T:g} s "
                 f"(samples 0..{last} of h = {h:g} s), ROS_DOMAIN_ID={domain_id}"
                 + (f", namespace {plan.node_namespace}" if plan.node_namespace else ""))
        out.info(f"launch: run directory {run_dir}  (logs in {run_dir / 'logs'})")
        # The topology manager holds sample 0 back until the monitor's subscriptions have matched and it has
        # announced its readiness (expect_ready), and for the recorder's (expect_recorder) with --record;
        # so the monitor may come up while the nodes start (its rclpy import and init overlap theirs). With
        # --domain-id it comes first: it checks that no other run is alive on that domain.
        from .ros_monitor import RosMonitor

        monitor = None
        if plan.domain_id is not None:
            monitor = RosMonitor(design, namespace=plan.node_namespace)
            others = monitor.other_nodes(plan.domain_check) if plan.domain_check > 0 else []
            if others:
                ns = monitor.node.get_namespace()
                monitor.close()
                raise PlanError(f"--domain-id {domain_id}: {len(others)} node(s) of another run are alive in "
                                f"namespace {ns} on this domain: {', '.join(others)}; stop "
                                f"them, choose another --namespace or domain (or leave --domain-id out: the "
                                f"launcher then reserves a free one)")
        specs = node_specs(plan, cfg, mode, config_path, bag, observers=[MONITOR_NAME], design_path=design_path)
        stats.groups = {group_name(g): g for g in agent_groups(plan, cfg)}
        if cfg.runtime.on_agent_failure != "stop" and any(len(g) > 1 for g in stats.groups.values()):
            out.error(f"launch: warning: runtime.on_agent_failure: {cfg.runtime.on_agent_failure} applies to "
                      f"processes of one agent; a process hosting several agents that fails stops the run "
                      f"(--agents-per-process 1 to have one agent per process)")
        deadline = stats.wall_start + plan.timeout if plan.timeout else math.inf
        code: int | None = None
        timed_out = False
        results: list[ProcessResult] = []
        policy = FailurePolicy(frozenset(a.name for a in cfg.agents), cfg.runtime.on_agent_failure,
                               cfg.runtime.max_restarts)

        def restart(name: str) -> None:
            """Start a dead agent again from the last sample the monitor has of it (runtime.on_agent_failure)."""
            spec = next(s for s in specs if s.name == name)
            last_sample = monitor.last_sample_of(name)
            argv = spec.argv
            if last_sample is not None:
                path = write_resume_point(run_dir / "resume" / f"{name}.{policy.restarts[name]}.json",
                                          ResumePoint(agent=name, run_id=cfg.runtime.run_id, **last_sample))
                argv = (*argv, "-p", f"resume:={path}")
            pm.restart(dataclasses.replace(spec, argv=argv))
            record_pids()

        def stop_reason() -> str | None:
            """Why the run must end now (signal, failed node, deadline), or None."""
            nonlocal code, timed_out
            if stop.requested:
                name = signal.Signals(stop.signum).name if stop.signum is not None else "stop request"
                out.always(f"launch: {name} received; stopping the nodes (again to hurry)")
                code = stop.exit_code or code
                return "signal"
            for r in (r for r in pm.poll() if not r.ok):
                started = stats.first_sample is not None
                if started and r.name in policy.agents:
                    monitor.drain()          # its last samples may still be on their way
                action = policy.decide(r, newest=monitor.newest().get(r.name, -1), started=started)
                if action == STOP:
                    stats.cause = r.name
                    return "failure"
                out.error(f"launch: warning: {policy.tolerated[-1]}")
                if action == RESTART:
                    restart(r.name)
            if time.monotonic() >= deadline:
                timed_out = True
                out.always(f"launch: --timeout {plan.timeout:g} s expired; stopping the nodes")
                return "timeout"
            return None

        def record_pids() -> None:
            write_json(run_dir / "processes.json", {
                "domain_id": domain_id, "launcher_pid": os.getpid(),
                **({"namespace": plan.node_namespace} if plan.node_namespace else {}),
                "processes": [{"name": n, "pid": pm.pid(n), "log": str(pm.log_path(n)),
                               "argv": list(pm.spec(n).argv)} for n in pm.names]})

        try:
            try:
                # Recorder first, but without waiting for it: the topology manager holds sample 0 back
                # until the recorder's subscriptions are in the graph AND the recorder has announced
                # that its own readers have matched every publisher (expect_recorder/expect_ready).
                for spec in specs:
                    pm.start(spec)
            finally:
                record_pids()
            if monitor is None:
                monitor = RosMonitor(design, namespace=plan.node_namespace)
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
                spread = monitor.output_spread() if cfg.p > 1 else None
                per_channel = ("  disagreement per channel [" + ", ".join(f"{e:.3g}" for e in spread) + "]"
                               if spread is not None else "")
                out.progress(f"launch: t = {k_min * h:.2f} / {cfg.simulation.T:g} s  sample {k_min}/{last}  "
                             f"{monitor.samples_per_second():.0f} samples/s  wall {now - stats.wall_start:.1f} s"
                             + per_channel)
                if monitor.all_done(last, excluding=policy.lost):
                    stats.done = now
                    out.progress(f"launch: sample {last} (t = {last * h:.2f} s) reached by every agent, "
                                 f"{now - stats.first_sample:.2f} s after sample 0", force=True)
                    break
            if bag is not None and stats.done is not None:
                # Agents stay alive until the recorder has everything: a recorder that matched an agent
                # late still gets its history (transient local) only while that agent lives.
                drain_deadline = time.monotonic() + plan.record_drain
                log = pm.log_path(RECORDER_NAME)
                while not _log_has(log, RECORDER_COMPLETE):
                    if stop_reason() is not None:
                        break
                    if time.monotonic() >= drain_deadline:
                        stats.note = (f"the recorder did not print {RECORDER_COMPLETE!r} within --record-drain "
                                      f"{plan.record_drain:g} s; the bag may lack the last samples")
                        out.error(f"launch: warning: {stats.note}")
                        break
                    out.progress("launch: waiting for the recorder to confirm it has every sample")
                    monitor.spin(0.05)
        finally:
            if monitor is not None:
                stats.newest = dict(monitor.newest())
                stats.monitor_rejected = dict(monitor.monitor.dropped)
            out.progress(f"launch: stopping {len(pm.running())} nodes (SIGINT)", force=True)
            # From here on every signal is a repeat: it hurries the shutdown (StopLatch.on_repeat)
            signalled = stop.signum is not None
            stop.request()
            results = pm.shutdown()
            if stats.done is not None and monitor is not None:
                run_time = stats.done - (stats.first_sample or stats.done)
                meta = {"engine": "ros2-multiprocess", "mode": mode, "config": cfg.name,
                        "seed": cfg.simulation.seed, "domain_id": domain_id, "wall_time_s": run_time,
                        "steps_per_s": last / run_time if run_time > 0 else None}
                lost = {*policy.lost, *policy.restarts}
                if bag is None:
                    traj, stats.note = monitor.trajectory(meta=meta, allow_missing=lost)
                else:       # the record decides (record_check): the monitor's gaps are the bag's to fill
                    traj = monitor.trajectory(meta=meta, allow_missing=[a.name for a in cfg.agents])[0]
                    stats.verdict = record_check.decide(
                        bag, traj, monitor.monitor.missing(), recorder_report=_read_report(
                            report_path(run_dir, RECORDER_NAME)), num_samples=last, lost=lost,
                        namespace=plan.node_namespace or cfg.runtime.namespace)
                    traj, stats.note = stats.verdict.trajectory, stats.verdict.note
                if traj is not None:
                    stats.trajectory_path = run_dir / "trajectory.npz"
                    save_npz(traj, stats.trajectory_path)
            if monitor is not None:
                monitor.close()
        agent_names = {a.name for a in cfg.agents}
        hung = teardown.teardown_hangs(
            results, agents_of=lambda n: stats.groups.get(n) or ([n] if n in agent_names else []),
            report=lambda n: _read_report(report_path(run_dir, n)), recorder=RECORDER_NAME)
        stats.teardown_hangs = hung
        tolerated = {*policy.tolerated_names(), *hung}
        failures = sorted((r for r in results if not r.ok and r.name not in tolerated),
                          key=lambda r: r.name != stats.cause)
        for r in failures:
            if stats.cause is not None and r.name != stats.cause:
                out.error(failure_report(r, lines=8, prefix="while stopping the others, "))
            else:
                out.error(failure_report(r))
        if code is None and signalled:  # a signal that came while the loop was not looking
            code = stop.exit_code
        if code is None:
            if stats.cause is not None or policy.exit_failed:
                code = EXIT_FAILED
            elif timed_out:
                # the deadline ended the run; a node that then did not stop cleanly (e.g. one interrupted while
                # still starting up) is reported above, but the run's status is the deadline's
                code = EXIT_TIMEOUT
            elif failures:
                code = EXIT_FAILED
            elif stats.verdict is not None and stats.verdict.failed:
                code = EXIT_FAILED      # the bag lacks samples, or disagrees with the monitor (named)
                out.error(f"launch: {stats.note}")
            elif stats.done is not None and stats.trajectory_path is None:
                code = EXIT_FAILED      # complete, but the monitor missed samples: the run is not recorded whole
                out.error(f"launch: {stats.note}")
            else:
                code = EXIT_OK
        reliability = reliability_report(run_dir, [a.name for a in cfg.agents], stats.monitor_rejected)
        if hung:
            reliability["teardown_hangs"] = sorted(hung)
            reliability["warnings"] = [*reliability["warnings"], *hung.values()]
        if stats.verdict is not None:
            reliability["record"] = {"trajectory_source": stats.verdict.source, "failed": stats.verdict.failed,
                                     "bag_missing": stats.verdict.bag_missing,
                                     "monitor_missing": stats.verdict.monitor_missing}
            reliability["warnings"] = [*reliability["warnings"], *stats.verdict.warnings]
        if policy.tolerated:
            reliability["node_failures"] = list(policy.tolerated)
            reliability["lost_agents"] = dict(policy.lost)
            reliability["restarts"] = dict(policy.restarts)
            reliability["warnings"] = [*policy.tolerated, *reliability["warnings"]]
        result = _result(plan, cfg, mode, results, stats, code, run_dir, domain_id, config_path, bag, reliability)
        print_summary(out, result)
        write_json(run_dir / "summary.json", result.to_summary())
        return result


def _read_report(path: Path) -> dict | None:
    """A node's JSON report, or None when it wrote none (killed) or it is unreadable."""
    import json

    try:
        rep = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rep if isinstance(rep, dict) else None


def _log_has(path: Path, marker: str) -> bool:
    try:
        return marker in path.read_text(errors="replace")
    except OSError:
        return False


def reliability_report(run_dir: Path | None, agents: list[str], monitor_rejected: dict | None = None, *,
                       reports: dict[str, dict] | None = None) -> dict:
    """What the agents wrote into ``<run_dir>/reports/<agent>.json`` when they ended, gathered.

    ``rejected``: receiving agent -> sender -> reason -> count (only non-empty); ``monitor_rejected``:
    ``"sender/reason"`` -> count; ``stale``: agent -> neighbour -> real-time ticks that used data older
    than ``runtime.stale_after``; ``max_age``: agent -> neighbour -> oldest data used [s, wall];
    ``overruns``: agent -> ticks processed more than one period late; ``failures``: agent -> diagnosis
    (a stall); ``unfiltered``: agent -> its subscriptions the middleware could not filter by run id
    (consensus_agent.run_filter); ``missing_reports``: agents that wrote none (killed, or not started); ``warnings``: one
    line per finding, printed in the summary. ``reports`` (agent -> report dict; in process) replaces
    the files.
    """
    import json

    out: dict = {"rejected": {}, "monitor_rejected": {}, "stale": {}, "max_age": {}, "overruns": {}, "max_lag": {},
                 "failures": {}, "unfiltered": {}, "missing_reports": [], "warnings": []}
    for (who, reason), n in sorted((monitor_rejected or {}).items()):
        out["monitor_rejected"][f"{who}/{reason}"] = int(n)
    for name in agents:
        try:
            rep = reports[name] if reports is not None else json.loads(report_path(run_dir, name).read_text())
        except (OSError, ValueError, KeyError):
            out["missing_reports"].append(name)
            continue
        if rep.get("rejected"):
            out["rejected"][name] = rep["rejected"]
        if rep.get("stale_uses"):
            out["stale"][name] = rep["stale_uses"]
        if rep.get("max_age"):
            out["max_age"][name] = rep["max_age"]
        if rep.get("overruns"):
            out["overruns"][name] = rep["overruns"]
            out["max_lag"][name] = rep.get("max_lag", 0.0)
        if rep.get("failure"):
            out["failures"][name] = rep["failure"]
        if rep.get("beta_warning"):
            out["warnings"].append(rep["beta_warning"])
        unfiltered = (rep.get("run_filter") or {}).get("unfiltered")
        if unfiltered:
            out["unfiltered"][name] = list(unfiltered)
            out["warnings"].append(f"{name}: no content filter by run id on {len(unfiltered)} subscription(s) "
                                   f"({rep['run_filter'].get('reason')}): another run's traffic can push this "
                                   f"run's samples out of them")
        if rep.get("topology_foreign") or rep.get("topology_rejected"):
            out["rejected"].setdefault(name, {})["topology"] = {
                "foreign_run": rep.get("topology_foreign", 0), "malformed": rep.get("topology_rejected", 0)}
    for name, by_sender in out["rejected"].items():
        counts = ", ".join(f"{sender}: " + ", ".join(f"{n} {reason}" for reason, n in reasons.items())
                           for sender, reasons in by_sender.items())
        out["warnings"].append(f"{name} rejected messages ({counts})")
    if out["monitor_rejected"]:
        out["warnings"].append(f"the launcher's monitor rejected messages ({out['monitor_rejected']})")
    for name, by in out["stale"].items():
        worst = out["max_age"].get(name, {})
        out["warnings"].append(f"{name} used stale data: " + ", ".join(
            f"{nb} in {n} ticks (oldest {worst.get(nb, float('nan')):.3f} s)" for nb, n in by.items()))
    for name, n in out["overruns"].items():
        out["warnings"].append(f"{name} fell behind the real-time schedule: {n} ticks processed more than one "
                               f"period late, caught up in a burst (latest {out['max_lag'].get(name, 0.0):.3f} s late)")
    for name, why in out["failures"].items():
        out["warnings"].append(f"{name}: {why}")
    return out


def _result(plan: RunPlan, cfg, mode: str, results: list[ProcessResult], stats: RunStats, code: int,
            run_dir: Path, domain_id: int, config_path: Path, bag: Path | None,
            reliability: dict | None = None) -> RunResult:
    last = cfg.simulation.num_samples
    wall = time.monotonic() - stats.wall_start
    run_time = (stats.done - stats.first_sample) if stats.done and stats.first_sample else None
    hung = stats.teardown_hangs
    nodes = tuple(NodeResult(name=r.name, pid=r.pid, returncode=r.returncode, ending=r.ending,
                             ok=r.ok or r.name in hung,
                             reason=r.reason + ("; its work was done (teardown hang: a warning)" if r.name in hung else ""),
                             early=r.early, log=r.log_path, wall_time=r.wall_time,
                             samples_reached=_reached(stats, r.name), agents=stats.groups.get(r.name, ()))
                  for r in results)
    return RunResult(
        exit_status=code, run_dir=run_dir, experiment=cfg.name, mode=mode, num_samples=last, domain_id=domain_id,
        config_path=config_path, bag=bag, trajectory_path=stats.trajectory_path, namespace=plan.node_namespace,
        nodes=nodes, wall_time=wall, run_time=run_time,
        discovery_time=(stats.first_sample - (stats.launch_start or stats.wall_start)) if stats.first_sample else None,
        samples_per_second=last / run_time if run_time else None, cause=stats.cause, note=stats.note,
        run_id=cfg.runtime.run_id, reliability=reliability or {})


def _reached(stats: RunStats, name: str) -> int | None:
    """The newest sample the monitor saw from the node ``name``; an agent group: the least of its agents'."""
    agents = stats.groups.get(name)
    if agents and len(agents) > 1:
        seen = [stats.newest.get(a) for a in agents]
        return None if any(k is None for k in seen) else min(seen)
    return stats.newest.get(name)


def print_summary(out: Console, result: RunResult) -> None:
    """The per-node summary block printed at the end of a multi-process run."""
    last = result.num_samples
    lines = [f"launch: summary ({result.experiment}, {result.mode}, ROS_DOMAIN_ID={result.domain_id}):"]
    width = max([len(n.name) for n in result.nodes] + [4])
    for n in result.nodes:
        k = n.samples_reached
        reached = "" if k is None else f"  sample {k if k >= 0 else '-'}/{last}"
        rc = "-" if n.returncode is None else str(n.returncode)
        lines.append(f"  {n.name:<{width}}  exit {rc:>4}  {'ok  ' if n.ok else 'FAIL'}  {n.reason}{reached}")
    rate = result.samples_per_second
    lines.append(f"  wall time {result.wall_time:.2f} s" + (
        f"; samples 0..{last} in {result.run_time:.2f} s after discovery ({rate:.0f} samples/s)" if rate else
        "; the run did not reach the last sample"))
    if result.trajectory_path is not None:
        lines.append(f"  trajectory: {result.trajectory_path}")
    if result.note:
        lines.append(f"  note: {result.note}")
    for w in result.reliability.get("warnings", ()):
        lines.append(f"  warning: {w}")
    lines.append(f"  exit status {result.exit_status}")
    out.always("\n".join(lines))


# ================================================================================================
# in-process run
# ================================================================================================
def _inprocess_timeout(cfg, start_delay: float) -> float:
    """The in-process runner's default deadline (consensus_agent.inprocess.run_inprocess)."""
    return 60.0 + (cfg.simulation.T / cfg.runtime.time_scale + start_delay if cfg.runtime.mode == "realtime" else 0.0)


@contextlib.contextmanager
def _namespaced_context(namespace: str | None, domain_id: int):
    """None (InProcessRun makes its own context), or a private context whose nodes are all in
    ``namespace`` (a global ``-r __ns:=`` remap), shut down at the end."""
    if namespace is None:
        yield None
        return
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    rclpy.init(args=["--ros-args", "-r", f"__ns:={namespace}"], context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


def _run_inprocess(plan: RunPlan, cfg, mode: str, run_dir: Path, out: Console) -> RunResult:
    """Every node in this process (consensus_agent.inprocess.InProcessRun); same summary and files."""
    try:
        from consensus_agent.inprocess import InProcessRun, RunTimeout
    except ImportError as exc:
        raise PlanError(f"--inprocess needs consensus_agent.inprocess: {exc}") from None
    from consensus_core.design.network_design import design_network
    from consensus_core.errors import ConsensusError
    from consensus_core.jsonio import write_json
    from consensus_core.simulation.memory import check_trajectory_memory
    from consensus_core.simulation.trajectory import save_npz

    try:
        # as in the multi-process run: a configuration the design refuses is bad input (exit status 2, one
        # line), found before anything is written or started
        design = design_network(cfg)
        check_trajectory_memory(design, what="the in-process run's monitor (the run's trajectory)")
    except ConsensusError as exc:
        raise PlanError(str(exc)) from None
    config_path = write_effective_config(cfg, run_dir)
    last = cfg.simulation.num_samples
    t0 = time.monotonic()
    code = EXIT_OK
    traj = None
    domain_id = plan.domain_id
    timeout = plan.timeout if plan.timeout is not None else _inprocess_timeout(cfg, plan.start_delay)
    collected: dict = {}
    run_id = cfg.runtime.run_id
    with StopLatch() as stop, contextlib.ExitStack() as stack:
        try:
            with reserved_domain(plan.domain_id) as domain_id, scoped_environ(child_environment(domain_id, run_dir)):
                out.info(f"launch: {cfg.name}: {cfg.num_agents} agents in one process ({plan.executor or 'single'} executor), "
                         f"mode {mode}, T = {cfg.simulation.T:g} s (samples 0..{last}), ROS_DOMAIN_ID={domain_id}")
                out.info(f"launch: run directory {run_dir}")
                with _namespaced_context(plan.node_namespace, domain_id) as context, \
                        InProcessRun(design, context=context, domain_id=domain_id, executor=plan.executor or "single",
                                     discovery_timeout=plan.discovery_timeout, start_delay=plan.start_delay) as run:
                    run_id = run.design.config.runtime.run_id
                    stack.callback(lambda: collected.update(reports=run.reports(),
                                                            monitor=dict(run.monitor.dropped)))
                    t_run = time.monotonic()
                    # spin in short slices until done, stopped or out of time; then run() returns at once
                    run.spin_until(lambda: stop.requested or run.monitor.all_done(last), timeout)
                    if stop.requested:
                        code = stop.exit_code or EXIT_FAILED
                    else:
                        traj = run.run(timeout=max(0.0, timeout - (time.monotonic() - t_run)))
                        traj.meta["wall_time_s"] = time.monotonic() - t_run
        except RunTimeout as exc:
            out.error(f"launch: {exc}")
            code = EXIT_TIMEOUT
        except ConsensusError as exc:
            out.error(f"launch: in-process run failed: {type(exc).__name__}: {exc}")
            code = EXIT_FAILED
    wall = time.monotonic() - t0
    reliability = reliability_report(None, [a.name for a in cfg.agents], collected.get("monitor"),
                                     reports=collected.get("reports", {}))
    lines = [f"launch: summary ({cfg.name}, in-process, {mode}, ROS_DOMAIN_ID={domain_id}):"]
    path = None
    rate = None
    if traj is not None:
        path = run_dir / "trajectory.npz"
        save_npz(traj, path)
        rate = traj.meta.get("steps_per_s")
        lines.append(f"  samples 0..{last}" + (f" at {rate:.0f} samples/s" if rate else ""))
        lines.append(f"  trajectory: {path}")
    lines.append(f"  wall time {wall:.2f} s")
    lines.extend(f"  warning: {w}" for w in reliability["warnings"])
    lines.append(f"  exit status {code}")
    out.always("\n".join(lines))
    result = RunResult(exit_status=code, run_dir=run_dir, experiment=cfg.name, mode=mode, num_samples=last,
                       domain_id=domain_id, config_path=config_path, trajectory_path=path,
                       namespace=plan.node_namespace, inprocess=True, wall_time=wall,
                       samples_per_second=float(rate) if rate else None, run_id=run_id, reliability=reliability)
    write_json(run_dir / "summary.json", result.to_summary())
    return result
