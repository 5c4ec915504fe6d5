"""The one run-and-record path: :func:`run_experiment` (a :class:`RunPlan` in, a :class:`RunResult` out).

Multi-process (default): every agent, the topology manager and (``record``) the recorder as its own OS
process, run phase by phase by :class:`.process_run.ProcessRun` (prepare, start, supervise, drain the
recorder, shut down, decide the exit code); the run stops once every agent has published its last
sample, and the collected trajectory is saved.
In process (``inprocess``): every node in this process (:class:`consensus_agent.inprocess.InProcessRun`).

Both write into the run directory: ``config.yaml`` (the effective configuration every node loads),
``logs/``, ``processes.json`` (multi-process), ``summary.json`` and ``trajectory.npz``; see
docs/launch.md. SIGINT/SIGTERM are latched (:class:`consensus_agent.stopping.StopLatch`): the first
stops the run in order (exit status 130/143), a second one hurries the shutdown.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

from consensus_agent.stopping import StopLatch

from .console import Console
from .errors import PlanError
from .nodes import child_environment, reserved_domain, scoped_environ
from .plan import EXIT_FAILED, EXIT_OK, EXIT_TIMEOUT, RunPlan, RunResult, default_run_dir, effective_config, \
    write_effective_config
from .process_run import ProcessRun, RunStats, print_summary
from .reliability import reliability_report

__all__ = ["run_experiment", "ProcessRun", "RunStats", "print_summary", "reliability_report", "DOMAIN_CHECK_S"]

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
    return ProcessRun(plan, cfg, mode, run_dir, out, t_start).execute()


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
