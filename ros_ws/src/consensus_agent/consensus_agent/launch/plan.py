"""What to run (:class:`RunPlan`) and how it went (:class:`RunResult`): the records at the boundary of
:func:`consensus_agent.launch.run_experiment`. ROS-free.

Also the steps from a plan to the files every node reads: the effective configuration (config file,
``overrides``, ``T``, ``mode``; :func:`effective_config`), written to ``<run_dir>/config.yaml``
(:func:`write_effective_config`), and the default run directory (:func:`default_run_dir`).
"""

from __future__ import annotations

import datetime as _dt
import importlib.util
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import LaunchError, PlanError

__all__ = [
    "AGENT_MODULE", "HOST_MODULE", "EXIT_FAILED", "EXIT_OK", "EXIT_SIGINT", "EXIT_SIGTERM", "EXIT_TIMEOUT", "EXIT_USAGE",
    "MODES", "MONITOR_NAME", "RECORDER_COMPLETE", "RECORDER_MODULE", "RECORDER_NAME", "STORAGES",
    "TOPOLOGY_MODULE", "TOPOLOGY_NAME", "NodeResult", "RunPlan", "RunResult", "default_run_dir",
    "effective_config", "write_effective_config",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_TIMEOUT = 124
EXIT_SIGINT = 130
EXIT_SIGTERM = 143

AGENT_MODULE = "consensus_agent.agent_node"
#: several agent nodes in one process (RunPlan.agents_per_process)
HOST_MODULE = "consensus_agent.agent_host"
TOPOLOGY_MODULE = "topology_manager.topology_node"
RECORDER_MODULE = "consensus_agent.recorder_node"
TOPOLOGY_NAME = "topology_manager"
RECORDER_NAME = "recorder"
#: node name of the launcher's monitor (an observer the topology manager waits for: expect_ready)
MONITOR_NAME = "launch_monitor"
#: the recorder prints this line once it holds the last sample of every agent (see docs/launch.md)
RECORDER_COMPLETE = "recorder: complete"
MODES = ("lockstep", "realtime")
STORAGES = ("mcap", "sqlite3")


@dataclass(frozen=True)
class RunPlan:
    """One experiment run: what :func:`~consensus_agent.launch.run_experiment` starts and records.

    Parameters
    ----------
    config
        Experiment YAML file.
    overrides
        ``KEY=VALUE`` dotted overrides (``design.mu=0.1``), applied in order before ``T`` and ``mode``.
    T
        Horizon [s] (``simulation.T``); None: the config's.
    mode
        ``"lockstep"`` or ``"realtime"``; None: the config's ``runtime.mode``.
    out
        Run directory (config.yaml, logs/, processes.json, summary.json, trajectory.npz); None:
        ``runs/<name>-<date>-<time>``.
    record
        Record every topic with the recorder node (started first, stopped last).
    bag
        Bag directory with ``record``; None: ``<out>/bag``.
    storage
        ``"mcap"`` or ``"sqlite3"``.
    record_clock
        With ``record``: the bag also gets ``/clock`` (simulation time t_k), for replays with use_sim_time.
    record_drain
        With ``record``: after the last sample, how long [s] the agents stay up until the recorder
        prints ``recorder: complete``.
    domain_id
        ROS_DOMAIN_ID of every node; None: a free one from domain_coordinator, held for the run.
    timeout
        Overall deadline [s]; None: none (in process: the runner's default).
    namespace
        Absolute ROS namespace of every node (``-r __ns:=<ns>``) and of the launcher's monitor;
        None: the nodes' default (topics stay under the config's ``runtime.namespace``).
    inprocess
        Every node in this one process (:mod:`consensus_agent.inprocess`); no recording.
    executor
        The rclpy executor of the one process (``inprocess``) or of every agent process: ``"single"``
        or ``"events"``. With ``"events"`` every agent process runs the agent host (``host_module``).
        None (default): ``"single"`` in process and in one-agent processes, ``"events"`` in processes
        hosting several agents (measured faster there: BENCHMARKS.md).
    agents_per_process
        Agent nodes per OS process (the agent host); None: the config's ``runtime.agents_per_process``,
        whose 0 means automatic (:func:`~consensus_agent.launch.nodes.agents_per_process`).
    design_file
        Write the network's design once into ``<out>/design.bin`` and have every node load it
        (``-p design:=``) instead of designing from the config; False: every node designs from the config.
    discovery_timeout, start_delay
        Passed to the topology manager [s].
    domain_check
        With ``domain_id``: how long [s] the launcher listens for nodes already in its namespace on that
        domain before it starts anything (it refuses as soon as it sees one); 0: no check (runs that share
        a domain and namespace on purpose, kept apart by their run ids).
    sigint_timeout, sigterm_timeout
        Shutdown deadlines [s]: SIGINT -> SIGTERM -> SIGKILL.
    quiet
        No banner and no progress lines (summary and errors are still printed).
    python, agent_module, host_module, topology_module, recorder_module
        Interpreter and modules of the node processes (tests substitute stand-ins).
    hosts
        Host name -> the command prefix that runs a command on that host (``("ip", "netns", "exec",
        "c1-h1")`` for an emulated host of :mod:`consensus_agent.launch.hosts`, ``("ssh", "robot1")``
        for a real one). The launcher and its monitor run where the launcher runs.
    placement
        Node name (an agent, ``topology_manager``, ``recorder``) -> host name; unplaced nodes run where
        the launcher runs.
    """

    config: str | Path
    overrides: tuple[str, ...] = ()
    T: float | None = None
    mode: str | None = None
    out: str | Path | None = None
    record: bool = False
    bag: str | Path | None = None
    storage: str = "mcap"
    record_clock: bool = False
    record_drain: float = 10.0
    domain_id: int | None = None
    timeout: float | None = None
    namespace: str | None = None
    inprocess: bool = False
    executor: str | None = None
    agents_per_process: int | None = None
    design_file: bool = True
    discovery_timeout: float = 60.0
    start_delay: float = 0.5
    domain_check: float = 2.0
    sigint_timeout: float = 10.0
    sigterm_timeout: float = 5.0
    quiet: bool = False
    python: str = sys.executable
    agent_module: str = AGENT_MODULE
    host_module: str = HOST_MODULE
    topology_module: str = TOPOLOGY_MODULE
    recorder_module: str = RECORDER_MODULE
    hosts: Mapping[str, Sequence[str]] = field(default_factory=dict)
    placement: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "overrides", tuple(self.overrides))
        object.__setattr__(self, "hosts", {str(k): tuple(v) for k, v in dict(self.hosts).items()})
        object.__setattr__(self, "placement", dict(self.placement))

    def validate(self) -> None:
        """Check the choices a config file cannot check.

        Raises
        ------
        PlanError
            One line naming the option (``--domain-id: expected 0..232, found 500``).
        """
        if self.domain_id is not None and not 0 <= self.domain_id <= 232:
            raise PlanError(f"--domain-id: expected 0..232, found {self.domain_id}")
        for name in ("T", "timeout", "discovery_timeout", "start_delay", "sigint_timeout", "sigterm_timeout",
                     "record_drain", "domain_check"):
            v = getattr(self, name)
            zero = name in ("start_delay", "domain_check")
            if v is not None and not (math.isfinite(v) and v >= 0 and (v > 0 or zero)):
                raise PlanError(f"--{name.replace('_', '-')}: expected a {'number >= 0' if zero else 'positive number'}, "
                                f"found {v}")
        if self.mode is not None and self.mode not in MODES:
            raise PlanError(f"--mode: expected one of {list(MODES)}, found {self.mode!r}")
        if self.storage not in STORAGES:
            raise PlanError(f"--storage: expected one of {list(STORAGES)}, found {self.storage!r}")
        if self.executor not in (None, "single", "events"):
            raise PlanError(f"--executor: expected 'single' or 'events', found {self.executor!r}")
        if self.agents_per_process is not None and (isinstance(self.agents_per_process, bool) or not isinstance(
                self.agents_per_process, int) or self.agents_per_process < 1):
            raise PlanError(f"--agents-per-process: expected an integer >= 1, found {self.agents_per_process!r}")
        if self.namespace is not None:
            from consensus_core.config import is_absolute_namespace

            if not is_absolute_namespace(self.namespace):
                raise PlanError(f"--namespace: expected an absolute ROS namespace like '/exp2', "
                                f"found {self.namespace!r}")
        if self.record and not self.inprocess and _find_module(self.recorder_module) is None:
            raise PlanError(f"--record needs the recorder node {self.recorder_module}, which is not installed "
                            f"(module not found); run without --record")
        if self.record and self.inprocess:
            raise PlanError("--record is not available with --inprocess")
        for name, prefix in self.hosts.items():
            if not prefix or not all(isinstance(a, str) and a for a in prefix):
                raise PlanError(f"--host {name}: expected a command prefix (e.g. 'ip netns exec ns1'), found {prefix!r}")
        for node, host in self.placement.items():
            if host not in self.hosts:
                raise PlanError(f"--place {node}={host}: no host {host!r}; hosts are {sorted(self.hosts)}")
        if self.placement and self.inprocess:
            raise PlanError("--place is not available with --inprocess (every node runs in the launcher's process)")

    @property
    def node_namespace(self) -> str | None:
        """The namespace given to the nodes (``__ns`` remap), without a trailing ``/``; None: default."""
        if self.namespace is None:
            return None
        return self.namespace.rstrip("/") or "/"


def _find_module(name: str):
    try:
        return importlib.util.find_spec(name)
    except ImportError:  # the parent package is missing
        return None


@dataclass(frozen=True)
class NodeResult:
    """How one node process ended (a :class:`~consensus_agent.launch.ProcessResult`) and how far it got."""

    name: str
    pid: int
    returncode: int | None
    ending: str
    ok: bool
    reason: str
    early: bool
    log: Path
    wall_time: float
    samples_reached: int | None = None
    #: an agent process hosting several agents (the agent host): their names, in config order
    agents: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        out = {"name": self.name, "pid": self.pid, "returncode": self.returncode, "ending": self.ending,
               "ok": self.ok, "reason": self.reason, "early": self.early, "log": str(self.log),
               "wall_time": self.wall_time, "samples_reached": self.samples_reached}
        if len(self.agents) > 1:
            out["agents"] = list(self.agents)
        return out


@dataclass(frozen=True)
class RunResult:
    """What :func:`~consensus_agent.launch.run_experiment` did; ``summary.json`` is :meth:`to_summary`.

    Attributes
    ----------
    exit_status
        0 ok, 1 a node failed, 124 timeout, 130 SIGINT, 143 SIGTERM (bad input raises PlanError).
    run_dir, config_path, bag, trajectory_path
        The run directory, the effective ``config.yaml``, the bag (``record``), ``trajectory.npz``
        (None when the run did not complete).
    experiment, mode, num_samples, domain_id, namespace, inprocess
        What ran.
    nodes
        One per node process (empty in process).
    wall_time
        Launcher wall time [s]; ``run_time``: sample 0 to the last sample [s]; ``discovery_time``: launch
        (the call of run_experiment) to sample 0 [s]; ``samples_per_second``: num_samples / run_time.
    cause
        The node whose failure ended the run, or None.
    note
        E.g. why no trajectory was saved.
    run_id
        The run id every message of this run carried (``runtime.run_id``).
    reliability
        What the nodes reported (:func:`consensus_agent.launch.reliability.reliability_report`): rejected
        messages per receiving agent, sender and reason, the monitor's rejections, real-time stale-data
        ticks and the oldest data used per neighbour, overruns, and the diagnosis of a stall.
    """

    exit_status: int
    run_dir: Path
    experiment: str
    mode: str
    num_samples: int
    domain_id: int | None
    config_path: Path | None = None
    bag: Path | None = None
    trajectory_path: Path | None = None
    namespace: str | None = None
    inprocess: bool = False
    nodes: tuple[NodeResult, ...] = ()
    wall_time: float = 0.0
    run_time: float | None = None
    discovery_time: float | None = None
    samples_per_second: float | None = None
    cause: str | None = None
    note: str = ""
    run_id: int = 0
    reliability: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.exit_status == EXIT_OK

    @property
    def samples_reached(self) -> dict[str, int | None]:
        return {n.name: n.samples_reached for n in self.nodes}

    def to_summary(self) -> dict[str, Any]:
        """The content of ``summary.json`` (docs/launch.md)."""
        ns = {"namespace": self.namespace} if self.namespace is not None else {}
        ns.update(run_id=self.run_id, reliability=self.reliability)
        if self.inprocess:
            return {"experiment": self.experiment, "mode": self.mode, "inprocess": True,
                    "domain_id": self.domain_id, "exit_status": self.exit_status, "wall_time": self.wall_time,
                    "num_samples": self.num_samples, "samples_per_second": self.samples_per_second,
                    "trajectory": str(self.trajectory_path) if self.trajectory_path else None, **ns}
        return {"experiment": self.experiment, "mode": self.mode, "domain_id": self.domain_id, **ns,
                "exit_status": self.exit_status, "cause": self.cause, "num_samples": self.num_samples,
                "wall_time": self.wall_time, "run_time": self.run_time,
                "samples_per_second": self.samples_per_second, "discovery_time": self.discovery_time,
                "trajectory": str(self.trajectory_path) if self.trajectory_path else None,
                "nodes": [n.to_dict() for n in self.nodes]}


# ================================================================================================
# the effective configuration
# ================================================================================================
def effective_config(plan: RunPlan):
    """Load the config file, apply ``overrides``, ``T``, ``mode``, validate; returns (config, mode).

    Raises
    ------
    PlanError
        Unreadable or invalid file, bad override (the message names file and key).
    """
    import yaml

    from consensus_core.config import apply_overrides, parse_experiment, yamlio
    from consensus_core.errors import ConsensusError

    path = Path(plan.config)
    try:
        data = yamlio.safe_load(path.read_text())
    except OSError as exc:
        raise PlanError(f"--config {path}: cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise PlanError(f"--config {path}: not valid YAML: {yamlio.error_line(exc)}") from None
    overrides = list(plan.overrides)
    auto = 0
    runtime = data.get("runtime") if isinstance(data, dict) else None
    if not (isinstance(runtime, dict) and "run_id" in runtime) and not any(
            o.split("=", 1)[0].strip() == "runtime.run_id" for o in overrides):
        from consensus_core.wire import new_run_id

        overrides.insert(0, f"runtime.run_id={new_run_id()}")    # this run's own id (a user's id is kept)
        auto = 1
    if plan.T is not None:
        overrides.append(f"simulation.T={plan.T!r}")
    if plan.mode is not None:
        overrides.append(f"runtime.mode={plan.mode}")
    try:
        data = apply_overrides(data, overrides)
        source = str(path) + (" (with overrides)" if len(overrides) > auto else "")
        cfg = parse_experiment(data, source=source)
    except ConsensusError as exc:  # OverrideError is a ConfigError
        raise PlanError(str(exc)) from None
    return cfg, cfg.runtime.mode


def write_effective_config(cfg, run_dir: Path) -> Path:
    """Write the validated config to ``<run_dir>/config.yaml`` and check it loads back the same."""
    from consensus_core.config import load_experiment

    out = run_dir / "config.yaml"
    out.write_text(f"# effective configuration written by consensus_agent.launch from {cfg.source}\n"
                   + cfg.to_yaml())
    back = load_experiment(out)
    if back.raw != cfg.raw:  # pragma: no cover - would be a to_yaml bug
        raise LaunchError(f"{out}: the written configuration does not load back to the same values")
    return out.resolve()


def default_run_dir(cfg) -> Path:
    """``runs/<name>-<date>-<time>`` (``-2``, ``-3``, ... when taken)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("runs") / f"{cfg.name}-{stamp}"
    d, n = base, 1
    while d.exists():
        n += 1
        d = base.with_name(f"{base.name}-{n}")
    return d
