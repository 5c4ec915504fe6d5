"""One multi-process run, phase by phase: :class:`ProcessRun`.

Every agent (or agent group), the topology manager and (``record``) the recorder run as their own OS
processes (:class:`~consensus_agent.launch.ProcessManager`); the launcher's monitor (:mod:`.ros_monitor`,
the only rclpy part, imported when the run enters its domain) shows discovery and progress. The phases,
in the order :meth:`ProcessRun.execute` calls them:

1. :meth:`~ProcessRun.prepare`: the design (bad input fails here, once, as a :class:`PlanError`),
   ``config.yaml`` and the design file;
2. :meth:`~ProcessRun.enter_domain`: the opening lines, the domain check (``--domain-id``) and the node specs;
3. :meth:`~ProcessRun.start`: every node process, ``processes.json``, the monitor;
4. :meth:`~ProcessRun.supervise`: progress until every agent has its last sample, or a signal, a failed
   node (:class:`FailurePolicy`: stop, tolerate or restart) or the deadline ends the run;
5. :meth:`~ProcessRun.drain_recorder`: recorded runs wait for the recorder's "complete" line;
6. :meth:`~ProcessRun.shut_down`: every node stopped (SIGINT -> SIGTERM -> SIGKILL), then
   :meth:`~ProcessRun.keep_trajectory` (a recorded run: the record decides, :mod:`.record_check`);
7. :meth:`~ProcessRun.decide_exit_code`: the failures reported, the exit status chosen;
8. :meth:`~ProcessRun.summarise`: the reliability report, the summary block and ``summary.json``.
"""

from __future__ import annotations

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
    write_effective_config,
)
from .reliability import reliability_report
from .spec import ProcessResult, ProcessSpec

__all__ = ["ProcessRun", "RunStats", "print_summary"]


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


class ProcessRun:
    """A multi-process run of ``plan`` (validated, with its effective ``cfg`` and ``mode``) into ``run_dir``.

    Parameters
    ----------
    plan, cfg, mode
        What to run: the plan, its effective configuration and mode (:func:`.plan.effective_config`).
    run_dir
        The run directory (exists, with ``logs/``).
    out
        Where the lines go.
    t_start
        Monotonic time the launch began (``RunResult.discovery_time`` counts from it).
    """

    def __init__(self, plan: RunPlan, cfg, mode: str, run_dir: Path, out: Console, t_start: float) -> None:
        self.plan = plan
        self.cfg = cfg
        self.mode = mode
        self.run_dir = run_dir
        self.out = out
        self.t_start = t_start
        self.last: int = cfg.simulation.num_samples
        self.bag: Path | None = None
        self.design = None
        self.config_path: Path | None = None
        self.design_path: Path | None = None
        # set by execute() and the phases
        self.stats: RunStats | None = None
        self.pm: ProcessManager | None = None
        self.stop: StopLatch | None = None
        self.domain_id: int | None = None
        self.monitor = None
        self.specs: list[ProcessSpec] = []
        self.policy = FailurePolicy(frozenset(a.name for a in cfg.agents), cfg.runtime.on_agent_failure,
                                    cfg.runtime.max_restarts)
        self.deadline = math.inf
        self.code: int | None = None        # set early by a signal the supervision saw
        self.timed_out = False
        self.signalled = False              # a signal had come when the shutdown began
        self.results: list[ProcessResult] = []

    # ------------------------------------------------------------------ the whole run
    def execute(self) -> RunResult:
        """Every phase in order; the run directory written and the summary printed."""
        self.prepare()
        self.stats = RunStats(launch_start=self.t_start)
        plan = self.plan
        self.pm = ProcessManager(self.run_dir / "logs", sigint_timeout=plan.sigint_timeout,
                                 sigterm_timeout=plan.sigterm_timeout)
        with StopLatch(on_repeat=self.pm.hurry) as self.stop, reserved_domain(plan.domain_id) as self.domain_id, \
                scoped_environ(child_environment(self.domain_id, self.run_dir)):
            # the monitor is a participant of the same domain (hence the scoped environment)
            self.enter_domain()
            try:
                self.start()
                self.supervise()
                self.drain_recorder()
            finally:
                self.shut_down()
                self.keep_trajectory()
                if self.monitor is not None:
                    self.monitor.close()
            code = self.decide_exit_code()
            return self.summarise(code)

    # ------------------------------------------------------------------ phases
    def prepare(self) -> None:
        """The bag path, the design (a configuration it refuses is bad input), ``config.yaml``, the design file."""
        from consensus_core.design.network_design import design_network
        from consensus_core.errors import ConsensusError
        from consensus_core.simulation.memory import check_trajectory_memory

        plan, cfg = self.plan, self.cfg
        if plan.record:
            self.bag = Path(plan.bag).resolve() if plan.bag else (self.run_dir / "bag").resolve()
            if self.bag.exists():
                raise PlanError(f"--record {self.bag}: already exists")
        try:
            self.design = design_network(cfg)  # fail here, once, rather than in every node
            check_trajectory_memory(self.design, what="the launcher's monitor (the run's trajectory)")
        except ConsensusError as exc:
            raise PlanError(str(exc)) from None
        self.config_path = write_effective_config(cfg, self.run_dir)
        if plan.design_file:
            # the design the nodes would compute from config.yaml (same raw config, so the same floats): theirs
            # to load instead of designing the whole network in every process
            from consensus_core.design.design_file import DESIGN_FILE_NAME, write_design
            from consensus_core.simulation.agent_step import prepare_for_nodes

            as_loaded = dataclasses.replace(self.design, config=dataclasses.replace(cfg, source=str(self.config_path)))
            try:
                # every agent's stepper built first (the compiled steps into the cache), so the file holds what the
                # nodes call; a CONSENSUS_STEP=compiled that cannot compile fails here, named, before any process
                prepare_for_nodes(as_loaded)
                self.design_path = write_design(as_loaded, self.run_dir / DESIGN_FILE_NAME,
                                                config_file=self.config_path)
            except ConsensusError as exc:
                raise PlanError(str(exc)) from None

    def enter_domain(self) -> None:
        """The opening lines; with ``--domain-id`` the monitor first, to check that no other run is alive on
        that domain (:class:`PlanError` if one is, before anything starts); the node specs."""
        plan, cfg, out, stats = self.plan, self.cfg, self.out, self.stats
        h = cfg.simulation.h
        out.info(f"launch: {cfg.name}: {cfg.num_agents} agents, mode {self.mode}, T = {cfg.simulation.T:g} s "
                 f"(samples 0..{self.last} of h = {h:g} s), ROS_DOMAIN_ID={self.domain_id}"
                 + (f", namespace {plan.node_namespace}" if plan.node_namespace else ""))
        out.info(f"launch: run directory {self.run_dir}  (logs in {self.run_dir / 'logs'})")
        # The topology manager holds sample 0 back until the monitor's subscriptions have matched and it has
        # announced its readiness (expect_ready), and for the recorder's (expect_recorder) with --record;
        # so the monitor may come up while the nodes start (its rclpy import and init overlap theirs). With
        # --domain-id it comes first: it checks that no other run is alive on that domain.
        from .ros_monitor import RosMonitor

        if plan.domain_id is not None:
            self.monitor = RosMonitor(self.design, namespace=plan.node_namespace)
            others = self.monitor.other_nodes(plan.domain_check) if plan.domain_check > 0 else []
            if others:
                ns = self.monitor.node.get_namespace()
                self.monitor.close()
                raise PlanError(f"--domain-id {self.domain_id}: {len(others)} node(s) of another run are alive in "
                                f"namespace {ns} on this domain: {', '.join(others)}; stop "
                                f"them, choose another --namespace or domain (or leave --domain-id out: the "
                                f"launcher then reserves a free one)")
        self.specs = node_specs(plan, cfg, self.mode, self.config_path, self.bag, observers=[MONITOR_NAME],
                                design_path=self.design_path)
        stats.groups = {group_name(g): g for g in agent_groups(plan, cfg)}
        if cfg.runtime.on_agent_failure != "stop" and any(len(g) > 1 for g in stats.groups.values()):
            out.error(f"launch: warning: runtime.on_agent_failure: {cfg.runtime.on_agent_failure} applies to "
                      f"processes of one agent; a process hosting several agents that fails stops the run "
                      f"(--agents-per-process 1 to have one agent per process)")
        self.deadline = stats.wall_start + plan.timeout if plan.timeout else math.inf

    def start(self) -> None:
        """Every node process (``processes.json`` written even when one fails to start), then the monitor."""
        try:
            # Recorder first, but without waiting for it: the topology manager holds sample 0 back
            # until the recorder's subscriptions are in the graph AND the recorder has announced
            # that its own readers have matched every publisher (expect_recorder/expect_ready).
            for spec in self.specs:
                self.pm.start(spec)
        finally:
            self._record_pids()
        if self.monitor is None:
            from .ros_monitor import RosMonitor

            self.monitor = RosMonitor(self.design, namespace=self.plan.node_namespace)

    def supervise(self) -> None:
        """Discovery and progress lines until every agent (but those given up) has its last sample, or
        :meth:`_stop_reason` ends the run."""
        cfg, out, stats, monitor = self.cfg, self.out, self.stats, self.monitor
        last, h = self.last, cfg.simulation.h
        while self._stop_reason() is None:
            monitor.spin(0.05)
            now = time.monotonic()
            newest = monitor.newest()
            if stats.first_sample is None and any(k >= 0 for k in newest.values()):
                stats.first_sample = now
                out.progress(f"launch: graph connected after {now - stats.wall_start:.1f} s; running", force=True)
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
            if monitor.all_done(last, excluding=self.policy.lost):
                stats.done = now
                out.progress(f"launch: sample {last} (t = {last * h:.2f} s) reached by every agent, "
                             f"{now - stats.first_sample:.2f} s after sample 0", force=True)
                return

    def drain_recorder(self) -> None:
        """A recorded run that reached its end: wait (``--record-drain``) for the recorder's "complete" line."""
        plan, stats = self.plan, self.stats
        if self.bag is None or stats.done is None:
            return
        # Agents stay alive until the recorder has everything: a recorder that matched an agent
        # late still gets its history (transient local) only while that agent lives.
        drain_deadline = time.monotonic() + plan.record_drain
        log = self.pm.log_path(RECORDER_NAME)
        while not _log_has(log, RECORDER_COMPLETE):
            if self._stop_reason() is not None:
                return
            if time.monotonic() >= drain_deadline:
                stats.note = (f"the recorder did not print {RECORDER_COMPLETE!r} within --record-drain "
                              f"{plan.record_drain:g} s; the bag may lack the last samples")
                self.out.error(f"launch: warning: {stats.note}")
                return
            self.out.progress("launch: waiting for the recorder to confirm it has every sample")
            self.monitor.spin(0.05)

    def shut_down(self) -> None:
        """What the monitor saw kept, then every node stopped; from here on every signal hurries the shutdown."""
        stats, stop = self.stats, self.stop
        if self.monitor is not None:
            stats.newest = dict(self.monitor.newest())
            stats.monitor_rejected = dict(self.monitor.monitor.dropped)
        self.out.progress(f"launch: stopping {len(self.pm.running())} nodes (SIGINT)", force=True)
        # From here on every signal is a repeat: it hurries the shutdown (StopLatch.on_repeat)
        self.signalled = stop.signum is not None
        stop.request()
        self.results = self.pm.shutdown()

    def keep_trajectory(self) -> None:
        """A run that reached its end: the trajectory saved (``trajectory.npz``); a recorded run's is the record's
        verdict (:func:`.record_check.decide`), an unrecorded run's the monitor's if it holds every sample."""
        from consensus_core.simulation.trajectory import save_npz

        stats, monitor, cfg, policy = self.stats, self.monitor, self.cfg, self.policy
        if stats.done is None or monitor is None:
            return
        run_time = stats.done - (stats.first_sample or stats.done)
        meta = {"engine": "ros2-multiprocess", "mode": self.mode, "config": cfg.name,
                "seed": cfg.simulation.seed, "domain_id": self.domain_id, "wall_time_s": run_time,
                "steps_per_s": self.last / run_time if run_time > 0 else None}
        lost = {*policy.lost, *policy.restarts}
        if self.bag is None:
            traj, stats.note = monitor.trajectory(meta=meta, allow_missing=lost)
        else:       # the record decides (record_check): the monitor's gaps are the bag's to fill
            traj = monitor.trajectory(meta=meta, allow_missing=[a.name for a in cfg.agents])[0]
            stats.verdict = record_check.decide(
                self.bag, traj, monitor.monitor.missing(), recorder_report=_read_report(
                    report_path(self.run_dir, RECORDER_NAME)), num_samples=self.last, lost=lost,
                namespace=self.plan.node_namespace or cfg.runtime.namespace)
            traj, stats.note = stats.verdict.trajectory, stats.verdict.note
        if traj is not None:
            stats.trajectory_path = self.run_dir / "trajectory.npz"
            save_npz(traj, stats.trajectory_path)

    def decide_exit_code(self) -> int:
        """The failed nodes reported (the one that ended the run first, with its log tail), and the exit status:
        a signal's, 1 for a failure (a node's, or the record's verdict, or samples the monitor missed), 124
        for the deadline, else 0."""
        out, stats, policy = self.out, self.stats, self.policy
        agent_names = {a.name for a in self.cfg.agents}
        stats.teardown_hangs = teardown.teardown_hangs(
            self.results, agents_of=lambda n: stats.groups.get(n) or ([n] if n in agent_names else []),
            report=lambda n: _read_report(report_path(self.run_dir, n)), recorder=RECORDER_NAME)
        tolerated = {*policy.tolerated_names(), *stats.teardown_hangs}
        failures = sorted((r for r in self.results if not r.ok and r.name not in tolerated),
                          key=lambda r: r.name != stats.cause)
        for r in failures:
            if stats.cause is not None and r.name != stats.cause:
                out.error(failure_report(r, lines=8, prefix="while stopping the others, "))
            else:
                out.error(failure_report(r))
        code = self.code
        if code is None and self.signalled:  # a signal that came while the loop was not looking
            code = self.stop.exit_code
        if code is not None:
            return code
        if stats.cause is not None or policy.exit_failed:
            return EXIT_FAILED
        if self.timed_out:
            # the deadline ended the run; a node that then did not stop cleanly (e.g. one interrupted while
            # still starting up) is reported above, but the run's status is the deadline's
            return EXIT_TIMEOUT
        if failures:
            return EXIT_FAILED
        if stats.verdict is not None and stats.verdict.failed:
            out.error(f"launch: {stats.note}")  # the bag lacks samples, or disagrees with the monitor (named)
            return EXIT_FAILED
        if stats.done is not None and stats.trajectory_path is None:
            out.error(f"launch: {stats.note}")  # complete, but the monitor missed samples: not recorded whole
            return EXIT_FAILED
        return EXIT_OK

    def summarise(self, code: int) -> RunResult:
        """The reliability report (with the record's verdict and the tolerated failures), the summary block
        and ``summary.json``."""
        from consensus_core.jsonio import write_json

        stats, policy = self.stats, self.policy
        reliability = reliability_report(self.run_dir, [a.name for a in self.cfg.agents], stats.monitor_rejected)
        if stats.teardown_hangs:
            reliability["teardown_hangs"] = sorted(stats.teardown_hangs)
            reliability["warnings"] = [*reliability["warnings"], *stats.teardown_hangs.values()]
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
        result = self._result(code, reliability)
        print_summary(self.out, result)
        write_json(self.run_dir / "summary.json", result.to_summary())
        return result

    # ------------------------------------------------------------------ supervision's helpers
    def _stop_reason(self) -> str | None:
        """Why the run must end now (``"signal"``, ``"failure"``, ``"timeout"``), or None; a tolerated
        failure is reported, a restartable agent restarted."""
        stop, stats, policy, monitor = self.stop, self.stats, self.policy, self.monitor
        if stop.requested:
            name = signal.Signals(stop.signum).name if stop.signum is not None else "stop request"
            self.out.always(f"launch: {name} received; stopping the nodes (again to hurry)")
            self.code = stop.exit_code or self.code
            return "signal"
        for r in (r for r in self.pm.poll() if not r.ok):
            started = stats.first_sample is not None
            if started and r.name in policy.agents:
                monitor.drain()          # its last samples may still be on their way
            action = policy.decide(r, newest=monitor.newest().get(r.name, -1), started=started)
            if action == STOP:
                stats.cause = r.name
                return "failure"
            self.out.error(f"launch: warning: {policy.tolerated[-1]}")
            if action == RESTART:
                self._restart(r.name)
        if time.monotonic() >= self.deadline:
            self.timed_out = True
            self.out.always(f"launch: --timeout {self.plan.timeout:g} s expired; stopping the nodes")
            return "timeout"
        return None

    def _restart(self, name: str) -> None:
        """Start a dead agent again from the last sample the monitor has of it (runtime.on_agent_failure)."""
        from consensus_core.resume import ResumePoint, write_resume_point

        spec = next(s for s in self.specs if s.name == name)
        last_sample = self.monitor.last_sample_of(name)
        argv = spec.argv
        if last_sample is not None:
            path = write_resume_point(self.run_dir / "resume" / f"{name}.{self.policy.restarts[name]}.json",
                                      ResumePoint(agent=name, run_id=self.cfg.runtime.run_id, **last_sample))
            argv = (*argv, "-p", f"resume:={path}")
        self.pm.restart(dataclasses.replace(spec, argv=argv))
        self._record_pids()

    def _record_pids(self) -> None:
        """``processes.json``: the domain, the launcher's pid, every node's pid, log and command line."""
        from consensus_core.jsonio import write_json

        pm, plan = self.pm, self.plan
        write_json(self.run_dir / "processes.json", {
            "domain_id": self.domain_id, "launcher_pid": os.getpid(),
            **({"namespace": plan.node_namespace} if plan.node_namespace else {}),
            "processes": [{"name": n, "pid": pm.pid(n), "log": str(pm.log_path(n)),
                           "argv": list(pm.spec(n).argv)} for n in pm.names]})

    def _result(self, code: int, reliability: dict) -> RunResult:
        stats, cfg, last = self.stats, self.cfg, self.last
        wall = time.monotonic() - stats.wall_start
        run_time = (stats.done - stats.first_sample) if stats.done and stats.first_sample else None
        hung = stats.teardown_hangs
        nodes = tuple(NodeResult(name=r.name, pid=r.pid, returncode=r.returncode, ending=r.ending,
                                 ok=r.ok or r.name in hung,
                                 reason=r.reason + ("; its work was done (teardown hang: a warning)"
                                                    if r.name in hung else ""),
                                 early=r.early, log=r.log_path, wall_time=r.wall_time,
                                 samples_reached=_reached(stats, r.name), agents=stats.groups.get(r.name, ()))
                      for r in self.results)
        return RunResult(
            exit_status=code, run_dir=self.run_dir, experiment=cfg.name, mode=self.mode, num_samples=last,
            domain_id=self.domain_id, config_path=self.config_path, bag=self.bag,
            trajectory_path=stats.trajectory_path, namespace=self.plan.node_namespace,
            nodes=nodes, wall_time=wall, run_time=run_time,
            discovery_time=(stats.first_sample - (stats.launch_start or stats.wall_start)) if stats.first_sample else None,
            samples_per_second=last / run_time if run_time else None, cause=stats.cause, note=stats.note,
            run_id=cfg.runtime.run_id, reliability=reliability or {})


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
