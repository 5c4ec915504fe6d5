"""Which node processes an experiment needs, with which arguments and environment. ROS-free.

:func:`node_specs` turns a :class:`~consensus_agent.launch.plan.RunPlan` and its effective
configuration into :class:`~consensus_agent.launch.ProcessSpec` records (recorder, topology manager,
agents, in start order); :func:`ros_args` writes ``--ros-args -p ... -r ...``;
:func:`child_environment` and :func:`reserved_domain` give the ROS domain and the variables every
node (and the launcher's monitor) runs with.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..stopping import STACK_DUMP_SIGNAL
from .plan import MONITOR_NAME, RECORDER_NAME, TOPOLOGY_NAME, RunPlan
from .spec import ProcessSpec

__all__ = ["AUTO_SINGLE_MAX", "agent_groups", "agents_per_process", "child_environment", "group_name", "node_specs", "recorder_ros_args", "report_path", "reserved_domain", "ros_args",
           "scoped_environ"]


def ros_args(params: Mapping[str, Any], remaps: Mapping[str, str] | None = None) -> list[str]:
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


def recorder_ros_args(*, output: str | Path, storage: str = "mcap", config: str | Path | None = None,
                      topics: Sequence[str] = (), namespace: str | None = None, flush_every: int | None = None,
                      flush_interval: float | None = None, discovery_timeout: float | None = None,
                      clock: bool = False, report: str | Path | None = None,
                      remaps: Mapping[str, str] | None = None) -> list[str]:
    """``--ros-args`` of :mod:`consensus_agent.recorder_node` (parameters left out keep its defaults)."""
    params: dict[str, Any] = {"config": str(config)} if config is not None else {}
    params.update(output=str(output), storage=storage)
    if topics:
        params["topics"] = "[" + ", ".join(f"'{t}'" for t in topics) + "]"   # quoted: a YAML string array
    if namespace:       # the recorder node's namespace: its relative topics resolve under it
        remaps = {**(remaps or {}), "__ns": namespace}
    if flush_every is not None:
        params["flush_every"] = int(flush_every)
    if flush_interval is not None:
        params["flush_interval"] = float(flush_interval)
    if discovery_timeout is not None:
        params["discovery_timeout"] = float(discovery_timeout)
    if clock:
        params["clock"] = True
    if report is not None:
        params["report"] = str(report)
    return ros_args(params, remaps)


#: automatic layout: up to this many agents, one process per agent (the paper's example: 5 processes)
AUTO_SINGLE_MAX = 8


def _cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def agents_per_process(plan: RunPlan, cfg) -> int:
    """Agent nodes per OS process: ``plan.agents_per_process``, else ``runtime.agents_per_process``, else
    (0, automatic) 1 for up to :data:`AUTO_SINGLE_MAX` agents and, above, as many as make the agent
    processes no more than twice the cores this process may run on (ceil(N / (2 cores)); measured in
    BENCHMARKS.md: the per-process cost of an interpreter and a DDS participant dominates for large N)."""
    n = plan.agents_per_process or cfg.runtime.agents_per_process
    if n:
        return int(n)
    N = cfg.num_agents
    if N <= AUTO_SINGLE_MAX:
        return 1
    return math.ceil(N / (2 * _cores()))


def agent_groups(plan: RunPlan, cfg) -> list[tuple[str, ...]]:
    """The agents of each agent process, in config order: consecutive agents, at most
    :func:`agents_per_process` per process, never two hosts (``plan.placement``) in one process."""
    per = agents_per_process(plan, cfg)
    place = dict(plan.placement)
    groups: list[tuple[str, ...]] = []
    cur: list[str] = []
    for a in cfg.agents:
        if cur and (len(cur) == per or place.get(a.name) != place.get(cur[0])):
            groups.append(tuple(cur))
            cur = []
        cur.append(a.name)
    if cur:
        groups.append(tuple(cur))
    return groups


def group_name(agents: Sequence[str]) -> str:
    """The process name of an agent group: the agent's name alone, or ``first..last``."""
    return agents[0] if len(agents) == 1 else f"{agents[0]}..{agents[-1]}"


def node_specs(plan: RunPlan, cfg, mode: str, config_path: Path, bag: Path | None, *,
               observers: Sequence[str] = (MONITOR_NAME,), design_path: Path | None = None) -> list[ProcessSpec]:
    """Recorder (if any, stopped last), topology manager, agent processes: in start order.

    ``observers``: node names the topology manager waits for before sample 0 (their subscription on
    every topic and their readiness on ``<ns>/ready``: ``expect_ready``); with a bag, also the
    recorder (``expect_recorder``). Each of them, and the recorder, must see every sample: the agents
    get them as ``observers`` and (lockstep) stay within the window of their progress reports. With ``plan.namespace`` every node gets ``-r __ns:=<namespace>``.
    ``design_path``: the precomputed design every agent and the topology manager load (``-p design:=``).
    The topology manager gets the agent groups of more than one agent as ``layout`` (its start gate
    then does not wait for the DDS subscriptions co-hosted agents replace by the process-local bus).
    An agent group of one agent with the single-threaded executor is ``plan.agent_module`` (named after
    the agent); any other group is ``plan.host_module`` (named :func:`group_name`), by default
    (``plan.executor`` None) with the events executor.
    """
    py = plan.python
    node_ns = {"__ns": plan.node_namespace} if plan.node_namespace is not None else {}
    design = {"design": str(design_path)} if design_path is not None else {}
    specs = []
    if bag is not None:
        specs.append(ProcessSpec(RECORDER_NAME, (py, "-m", plan.recorder_module, *recorder_ros_args(
            config=config_path, output=bag, storage=plan.storage, clock=plan.record_clock,
            report=report_path(config_path.parent, RECORDER_NAME), remaps=node_ns)),
            stop_stage=1))
    groups = agent_groups(plan, cfg)
    # the observers that must see every sample hold the agents within the lockstep window (their progress)
    watched = [*([RECORDER_NAME] if bag is not None else []), *observers]
    flow = {"observers": list(dict.fromkeys(watched))} if watched else {}
    # the process layout: co-hosted agents exchange their state through the process-local bus, not DDS
    layout = {"layout": [" ".join(g) for g in groups if len(g) > 1]} if any(len(g) > 1 for g in groups) else {}
    specs.append(ProcessSpec(TOPOLOGY_NAME, (py, "-m", plan.topology_module, *ros_args(
        {"config": str(config_path), "mode": mode, "expect_recorder": bag is not None, **layout,
         **({"expect_ready": list(observers)} if observers else {}),
         "discovery_timeout": float(plan.discovery_timeout), "start_delay": float(plan.start_delay), **design},
        node_ns))))
    for group in groups:
        if len(group) == 1 and plan.executor in (None, "single"):
            a = group[0]
            specs.append(ProcessSpec(a, (py, "-m", plan.agent_module, *ros_args(
                {"config": str(config_path), "agent": a, "mode": mode,
                 "report": str(report_path(config_path.parent, a)), **flow, **design},
                {"__node": a, **node_ns}))))
        else:
            specs.append(ProcessSpec(group_name(group), (
                py, "-m", plan.host_module, "--agents", ",".join(group),
                "--report-dir", str(report_path(config_path.parent, group[0]).parent), "--executor", plan.executor or ("single" if len(group) == 1 else "events"),
                *ros_args({"config": str(config_path), "mode": mode, **flow, **design}, node_ns))))
    # every node runs spinning.run_node_main, which dumps its threads' stacks on STACK_DUMP_SIGNAL
    return [placed(dataclasses.replace(spec, dump_signal=STACK_DUMP_SIGNAL), plan) for spec in specs]


def report_path(run_dir: Path, agent: str) -> Path:
    """``<run_dir>/reports/<agent>.json``: where an agent writes its counters when it ends (parameter ``report``)."""
    return Path(run_dir) / "reports" / f"{agent}.json"


def placed(spec: ProcessSpec, plan: RunPlan) -> ProcessSpec:
    """``spec`` run on the host ``plan.placement`` puts it on: its command line behind that host's command
    prefix (``plan.hosts``: e.g. ``ip netns exec <ns>`` for an emulated host, ``ssh <host>`` for a real
    one); unchanged when the node is not placed (it runs where the launcher runs)."""
    host = dict(plan.placement).get(spec.name.split("..", 1)[0])   # an agent group: where its agents are
    if host is None:
        return spec
    return dataclasses.replace(spec, argv=(*dict(plan.hosts)[host], *spec.argv))


def child_environment(domain_id: int, run_dir: Path) -> dict[str, str]:
    """What every node (and the launcher's monitor) gets on top of the launcher's environment."""
    env = {"ROS_DOMAIN_ID": str(domain_id), "PYTHONUNBUFFERED": "1"}
    # no Fast DDS shared-memory segments left behind by a SIGKILL (see README); keep a user's choice
    env["FASTDDS_BUILTIN_TRANSPORTS"] = os.environ.get("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
    env["ROS_LOG_DIR"] = os.environ.get("ROS_LOG_DIR", str((run_dir / "logs" / "ros").resolve()))
    env["RCUTILS_COLORIZED_OUTPUT"] = os.environ.get("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


@contextlib.contextmanager
def scoped_environ(env: Mapping[str, str]) -> Iterator[None]:
    """``os.environ.update(env)`` for the block, then the previous values back.

    The launcher's own participants (the monitor, in-process nodes) read these variables; a program
    that runs several experiments in turn must not carry one run's ROS_LOG_DIR into the next.
    """
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def reserved_domain(requested: int | None) -> Iterator[int]:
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
