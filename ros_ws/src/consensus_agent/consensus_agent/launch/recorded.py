"""A run distributed and recorded, read back and accepted or repeated: :func:`run_distributed`.

The figure scripts' run: :func:`consensus_agent.launch.run_experiment` (lockstep, one OS process per
agent, the topology manager, the recorder), then the bag read back and measured
(:class:`consensus_core.analysis.distributed.DistributedRun`). Not imported by ``consensus_agent.launch``
(the bag reader and the analysis load only when a script asks for this).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from consensus_core.analysis.distributed import DistributedRun, bag_completeness
from consensus_core.analysis.run_report import analyse_run
from consensus_core.bag import read_run
from consensus_core.config import format_overrides, load_experiment
from consensus_core.design.network_design import design_network

from .console import Console
from .errors import LaunchError, RecordedRunError
from .plan import EXIT_SIGINT, EXIT_SIGTERM, RunPlan
from .run import run_experiment

__all__ = ["run_distributed"]

Log = Callable[[str], None]


def _log(text: str) -> None:
    print(text, flush=True)


def run_distributed(config: str | Path, run_dir: str | Path, *, label: str,
                    overrides: Mapping[str, Any] | None = None, timeout: float | None = None,
                    inprocess: bool = False, retries: int = 1, log: Log = _log) -> DistributedRun:
    """Run CONFIG distributed and recorded (lockstep; :func:`consensus_agent.launch.run_experiment`)
    and read back its bag.

    ``overrides`` are dotted config keys (``{"design.mu": 0.1, "simulation.T": 120}``). A run is
    accepted when every agent's samples 0..K are in the bag; an exit status 1 that only reflects the
    shutdown (every agent reached K, e.g. a node ignored SIGINT after its last sample and was killed)
    is accepted with a warning. Otherwise the run is repeated (``retries`` more times) in a fresh
    directory; a run stopped by SIGINT/SIGTERM is not repeated.

    Raises
    ------
    RecordedRunError
        No attempt produced a complete bag, bad input, or the run was interrupted.
    """
    run_dir = Path(run_dir)
    overrides = dict(overrides or {})
    plan = RunPlan(config=config, overrides=tuple(format_overrides(overrides)), mode="lockstep", out=run_dir,
                   record=True, bag=run_dir / "bag", inprocess=inprocess, timeout=timeout)
    failures = []
    for attempt in range(1, retries + 2):
        if run_dir.exists():
            shutil.rmtree(run_dir)  # our own output directory of a previous attempt / invocation
        log(f"[{label}] run (attempt {attempt}): {config} {' '.join(plan.overrides)} -> {run_dir}")
        t0 = time.monotonic()
        try:
            result = run_experiment(plan, console=Console(prefix=f"[{label}]   "))
        except LaunchError as exc:  # bad input (PlanError) or a node that could not start
            raise RecordedRunError(f"[{label}] {exc}") from None
        rc = result.exit_status
        wall = time.monotonic() - t0
        if rc in (EXIT_SIGINT, EXIT_SIGTERM):
            raise RecordedRunError(f"[{label}] interrupted (exit status {rc})")
        bag = run_dir / "bag"
        if not bag.exists():
            failures.append(f"attempt {attempt}: exit {rc}, no bag")
            continue
        try:
            recorded = read_run(bag)
        except Exception as exc:  # noqa: BLE001 (report and retry)
            failures.append(f"attempt {attempt}: exit {rc}, bag unreadable: {exc}")
            continue
        design = design_network(load_experiment(run_dir / "config.yaml"))
        K = design.config.simulation.num_samples
        missing = bag_completeness(recorded, K)
        warnings = []
        if rc != 0:
            agents_done = all(n.samples_reached == K for n in result.nodes if n.samples_reached is not None)
            bad = [f"{n.name}: {n.reason}" for n in result.nodes if not n.ok]
            if missing is None and agents_done and rc == 1:
                warnings.append(f"launcher exit status 1 after every agent published sample {K} and the bag was "
                                f"complete (shutdown only): {'; '.join(bad) or result.cause}")
            else:
                failures.append(f"attempt {attempt}: exit {rc} ({'; '.join(bad) or result.cause}); "
                                f"bag: {missing or 'complete'}")
                continue
        elif missing is not None:
            failures.append(f"attempt {attempt}: exit 0 but bag incomplete: {missing}")
            continue
        for w in warnings:
            log(f"[{label}] WARNING: {w}")
        report = analyse_run(recorded)
        return DistributedRun(label=label, run_dir=run_dir, bag=bag, design=design, recorded=recorded,
                              report=report, exit_status=rc, wall_time_s=wall,
                              run_time_s=result.run_time, attempts=attempt, warnings=warnings)
    raise RecordedRunError(f"[{label}] distributed run failed: " + " | ".join(failures))
