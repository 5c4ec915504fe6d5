"""ROS parameters of every node (agent, topology manager, recorder): declaration, type checks, and
resolution into a run's settings. Part of the node kit (with :mod:`consensus_agent.spinning`).

Each node's parameters are one :class:`ParamSpec` table (:data:`AGENT_PARAMETERS`,
:data:`MANAGER_PARAMETERS`, :data:`RECORDER_PARAMETERS`), declared and type-checked by
:func:`declare_and_read`; a wrong type is a one-line :class:`~consensus_core.errors.ConfigError`
whose source is ``ROS parameters of node '<name>'`` (:func:`parameters_of`) and whose key is the
parameter.

Parameters override the experiment config's ``runtime`` section (the config is the default), and
``overrides`` (a YAML mapping, passed as a string) is merged over the whole file before validation.
rcl parses ``-p`` values as YAML, so the mapping must be quoted inside the argument:
``-p "overrides:='{simulation: {T: 3.0}}'"``. All values are then validated by
:mod:`consensus_core.config`, so a parameter is held to exactly the rules of the YAML key it
replaces.

Parameters are declared with dynamic typing and checked here, so ``-p time_scale:=2`` (an integer
on the command line) is accepted for a float, and a wrong type is a one-line
:class:`~consensus_core.errors.ConfigError` naming the parameter, never a traceback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

from consensus_core.config import DEFAULTS, ExperimentConfig, load_experiment, merge_overrides, parse_experiment
from consensus_core.design.network_design import AgentDesign, NetworkDesign, design_network
from consensus_core.config import yamlio
from consensus_core.errors import ConfigError

__all__ = [
    "ParamSpec",
    "COMMON_PARAMETERS",
    "AGENT_PARAMETERS",
    "MANAGER_PARAMETERS",
    "RECORDER_PARAMETERS",
    "parameters_of",
    "RunSettings",
    "declare_and_read",
    "resolve_settings",
    "select_agent",
    "override_value",
    "describe_error",
    "config_arg",
    "config_namespace",
    "namespace_of_config",
    "node_namespace",
    "observer_names",
]


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its Python type (str, float, int, bool, list: a string array), default (None: not
    set), meaning, and (string arrays) an example value for error messages."""

    kind: type
    default: Any
    description: str
    example: str | None = None


#: Parameters of every runtime node (None: take the value from the config's runtime section).
COMMON_PARAMETERS: dict[str, ParamSpec] = {
    "config": ParamSpec(str, None, "experiment YAML file (absolute path)"),
    "design": ParamSpec(str, None, "precomputed design file written by the launcher (<run_dir>/design.bin), "
                                   "checked against 'config'; not set: the node designs from 'config'"),
    "mode": ParamSpec(str, None, "lockstep | realtime (default: runtime.mode)"),
    "time_scale": ParamSpec(float, None, "real-time mode: simulated s per wall s (default: runtime.time_scale)"),
    "qos_depth": ParamSpec(int, None, "agent state QoS depth (default: runtime.qos_depth)"),
    "lockstep_window": ParamSpec(int, None, "lockstep flow-control window W (default: runtime.lockstep_window)"),
    "overrides": ParamSpec(str, None, "YAML mapping merged over the config file, e.g. '{simulation: {T: 3.0}}'"),
}
AGENT_PARAMETERS: dict[str, ParamSpec] = {
    **COMMON_PARAMETERS,
    "agent": ParamSpec(str, None, "name of this node's agent in the config"),
    "report": ParamSpec(str, None, "JSON file the node writes its counters to when it ends (rejected messages, "
                                   "staleness, overruns, the stall diagnosis)"),
    "resume": ParamSpec(str, None, "real time: JSON file with this agent's last published sample (written by the "
                                   "launcher when it restarts a dead agent); the agent resumes from it at the "
                                   "current tick"),
    "observers": ParamSpec(list, None, "lockstep: node names of the observers that must see every sample (the "
                                       "recorder, a monitor that collects the trajectory); their progress reports "
                                       "<observer>/progress hold this agent within the window W, as an "
                                       "out-neighbour's do", example="['recorder', 'launch_monitor']"),
}
MANAGER_PARAMETERS: dict[str, ParamSpec] = {
    **COMMON_PARAMETERS,
    "expect_recorder": ParamSpec(bool, False, "also wait for the node 'recorder': its subscription on every topic "
                                              "and its readiness (same as 'recorder' in expect_ready)"),
    "expect_ready": ParamSpec(list, None, "observer node names (e.g. ['recorder', 'launch_monitor']) whose "
                                          "subscription on every topic and readiness on <ns>/ready to wait for",
                              example="['recorder', 'launch_monitor']"),
    "discovery_timeout": ParamSpec(float, 30.0, "s to wait for every endpoint to be discovered before giving up"),
    "start_delay": ParamSpec(float, 0.5, "real-time mode: wall s between segment 0 and the common start time"),
    "layout": ParamSpec(list, None, "the node names that share one process, one space-separated group per process "
                                    "(the launcher's agent groups): a subscriber co-hosted with a topic's "
                                    "publisher gets it through the process-local bus, not DDS "
                                    "(runtime.local_delivery); not set: nothing is co-hosted",
                        example="['agent1 agent2', 'agent3 agent4']"),
}
#: The recorder's parameters (None: not set); checked further by recorder_node.resolve_settings.
RECORDER_PARAMETERS: dict[str, ParamSpec] = {
    "output": ParamSpec(str, None, "bag directory to create (must not exist)"),
    "storage": ParamSpec(str, "mcap", "bag storage: mcap (default) or sqlite3"),
    "config": ParamSpec(str, None, "experiment YAML: record its agents' state, topology and experiment topics"),
    "topics": ParamSpec(list, None, "topics to record (type and QoS discovered from the ROS graph); relative "
                                    "names resolve under the node's namespace", example="['/ns/agent1/state']"),
    "flush_every": ParamSpec(int, 1000, "flush the bag every N messages (0: never by count)"),
    "flush_interval": ParamSpec(float, 1.0, "flush the bag every S seconds when new messages came (0: never by time)"),
    "discovery_timeout": ParamSpec(float, 30.0, "s to wait for the type of each topic of 'topics' to appear"),
    "drain_timeout": ParamSpec(float, 2.0, "at shutdown, s to keep taking already queued messages"),
    "clock": ParamSpec(bool, False, "also write /clock (rosgraph_msgs/Clock, simulation time t_k = k h) into the "
                                    "bag, so a replay with use_sim_time lines up with the AgentState stamps"),
    "report": ParamSpec(str, None, "JSON file the recorder writes when it ends: per agent the samples of this run "
                                   "in the bag and the missing ones, messages per topic, the failure (if any)"),
}
_RUNTIME_KEYS = ("mode", "time_scale", "qos_depth", "lockstep_window")


@dataclass(frozen=True)
class RunSettings:
    """What a runtime node needs: the validated config and design, and the resolved runtime section."""

    config: ExperimentConfig
    design: NetworkDesign
    source: str

    @property
    def mode(self) -> str:
        return self.config.runtime.mode

    @property
    def time_scale(self) -> float:
        return self.config.runtime.time_scale

    @property
    def qos_depth(self) -> int:
        return self.config.runtime.qos_depth

    @property
    def lockstep_window(self) -> int:
        return self.config.runtime.lockstep_window

    @property
    def h(self) -> float:
        return self.config.simulation.h

    @property
    def num_samples(self) -> int:
        """The index of the last sample: t_last = num_samples * h <= T."""
        return self.config.simulation.num_samples


def _type_name(v: Any) -> str:
    return "bool" if isinstance(v, bool) else type(v).__name__


def _check(name: str, spec: ParamSpec, value: Any, where: str) -> Any:
    if value is None:
        return None
    if spec.kind is list:   # a string array; "a" or "a,b" on a command line is a plain string
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",")]
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            like = f" like \"{spec.example}\"" if spec.example else ""
            raise ConfigError(f"expected a string array{like} ({spec.description}), "
                              f"found {_type_name(value)} {value!r}", source=where, key=name)
        return [v for v in value if v] or None        # an empty array means "not set"
    ok = {
        str: isinstance(value, str),
        bool: isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, (int, float)) and not isinstance(value, bool),
    }[spec.kind]
    if not ok:
        article = "an" if spec.kind is int else "a"
        raise ConfigError(f"expected {article} {spec.kind.__name__} ({spec.description}), found "
                          f"{_type_name(value)} {value!r}", source=where, key=name)
    if spec.kind is float:
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"expected a finite number, found {value!r}", source=where, key=name)
    return value


def parameters_of(node: Node) -> str:
    """The ``source`` of every error about ``node``'s parameters: ``ROS parameters of node 'name'``."""
    return f"ROS parameters of node {node.get_name()!r}"


def declare_and_read(node: Node, specs: dict[str, ParamSpec]) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` (dynamic typing) and return their checked values (None: not set;
    an empty string or string array counts as not set).

    Raises
    ------
    ConfigError
        A parameter of the wrong type; ``source`` is :func:`parameters_of` ``node``, ``key`` the parameter.
    """
    where = parameters_of(node)
    values = {}
    for name, spec in specs.items():
        descriptor = ParameterDescriptor(description=spec.description, dynamic_typing=True)
        param = node.declare_parameter(name, spec.default, descriptor)
        value = param.value
        if param.type_ == Parameter.Type.NOT_SET:
            value = None
        if spec.kind is str and value == "":
            value = None                                   # an empty string means "not set"
        values[name] = _check(name, spec, value, where)
    return values


def _overrides(values: dict[str, Any], where: str) -> dict:
    over: dict = {}
    text = values.get("overrides")
    if text is not None:
        try:
            parsed = yamlio.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError(f"expected a YAML mapping, found invalid YAML: {exc}".replace("\n", " "),
                              source=where, key="overrides") from None
        if parsed is not None and not isinstance(parsed, dict):
            raise ConfigError(f"expected a YAML mapping like '{{simulation: {{T: 3.0}}}}', found {parsed!r}",
                              source=where, key="overrides")
        over = parsed or {}
    runtime = {k: values[k] for k in _RUNTIME_KEYS if values.get(k) is not None}
    if runtime:
        over = merge_overrides(over, {"runtime": runtime})
    return over


def _blame_parameter(exc: ConfigError, values: dict[str, Any], where: str) -> ConfigError:
    """A config error about ``runtime.X`` where X came from a parameter: name the parameter instead."""
    key = exc.key or ""
    name = key.split(".", 1)[1] if key.startswith("runtime.") else None
    if name in _RUNTIME_KEYS and values.get(name) is not None:
        return ConfigError(exc.detail, source=where, key=name)
    if values.get("overrides") is not None and exc.source and "overrides" not in str(exc):
        return ConfigError(f"{exc.detail} (the file with parameter 'overrides' merged over it)",
                           source=exc.source, key=exc.key, agent=exc.agent)
    return exc


def resolve_settings(values: dict[str, Any], *, design: NetworkDesign | None = None,
                     where: str = "ROS parameters") -> RunSettings:
    """Load the config (parameter ``config``) or take ``design``, apply the parameter overrides, design.

    Parameters
    ----------
    values
        From :func:`declare_and_read`.
    design
        A ready design (in-process runs share one); then ``config`` is not read, and the design is
        recomputed only if parameters override something.

    Raises
    ------
    ConfigError, LinearizationError, AssumptionError, GraphError, MarkovError, RiccatiError
        Bad input, with the file (or parameter) it came from.
    """
    over = _overrides(values, where)
    if design is None:
        path = values.get("config")
        if path is None:
            raise ConfigError("parameter 'config' is required (the experiment YAML file, e.g. "
                              "-p config:=/abs/path/paper_fixed.yaml)", source=where, key="config")
        p = Path(path).expanduser()
        if not p.is_absolute():
            p = Path.cwd() / p
        if values.get("design") is not None:
            from consensus_core.design.design_file import load_design  # noqa: PLC0415

            design = load_design(Path(values["design"]).expanduser(), config_file=p)
            return _with_overrides(design, over, values, where)
        try:
            config = load_experiment(p, overrides=over or None)
        except ConfigError as exc:
            raise _blame_parameter(exc, values, where) from None
        return RunSettings(config=config, design=design_network(config), source=str(p))
    return _with_overrides(design, over, values, where)


def _with_overrides(design: NetworkDesign, over: dict, values: dict[str, Any], where: str) -> RunSettings:
    """``design`` as it is when the overrides change nothing (e.g. ``mode`` equal to the config's);
    else the overridden config, validated and designed anew."""
    if not over or merge_overrides(design.config.raw, over) == design.config.raw:
        return RunSettings(config=design.config, design=design, source=design.config.source)
    source = f"{design.config.source} (with parameter overrides {sorted(over)})"
    try:
        config = parse_experiment(merge_overrides(design.config.raw, over), source=source)
    except ConfigError as exc:
        raise _blame_parameter(exc, values, where) from None
    return RunSettings(config=config, design=design_network(config), source=source)


def select_agent(settings: RunSettings, name: str | None, *, where: str = "ROS parameters") -> AgentDesign:
    """The design of agent ``name``.

    Raises
    ------
    ConfigError
        ``name`` missing, or not an agent of the config (the message lists the agents).
    """
    names = [a.name for a in settings.design.agents]
    if name is None:
        raise ConfigError(f"parameter 'agent' is required (one of {names})", source=where, key="agent")
    for a in settings.design.agents:
        if a.name == name:
            return a
    raise ConfigError(f"agent {name!r} not found; agents are {names}", source=settings.source)


def override_value(parameter_overrides: list[Parameter] | None, name: str) -> Any:
    """The value of parameter ``name`` in a ``parameter_overrides`` list, or None."""
    for p in parameter_overrides or ():
        if p.name == name:
            return p.value
    return None


def describe_error(prog: str, exc: BaseException, source: str | None = None) -> str:
    """One line for a bad-input error: ``prog: [source: ]message`` (no traceback, no newlines).

    ``source`` (e.g. the config file) is prepended only to an error that names no origin of its own
    (a ConfigError about a parameter already says ``ROS parameters of node '...'``).
    """
    text = " ".join(str(exc).split())
    if source and source not in text and getattr(exc, "source", None) is None:
        text = f"{source}: {text}"
    return f"{prog}: {text}"


def config_arg(argv: list[str]) -> str | None:
    """The ``config`` parameter given on a command line (``-p config:=X``), for error messages."""
    for a, b in zip(argv, argv[1:]):
        if a in ("-p", "--param") and b.startswith("config:="):
            return b.split(":=", 1)[1]
    return None


def config_namespace(argv: list[str]) -> str | None:
    """The default namespace of a node started with ``argv``: :func:`namespace_of_config` of the file
    given as ``-p config:=X`` (with ``-p overrides:=...``). A ``-r __ns:=...`` remap wins over it anyway:
    ROS applies it when the node is created."""
    overrides = None
    for a, b in zip(argv, argv[1:]):
        if a in ("-p", "--param") and b.startswith("overrides:="):
            overrides = b.split(":=", 1)[1]
    return namespace_of_config(config_arg(argv), overrides)


def namespace_of_config(path: str | None, overrides: str | None = None) -> str | None:
    """``runtime.namespace`` of the experiment file ``path`` (``overrides``: the YAML text of the
    ``overrides`` parameter, merged over it); the default namespace when ``path`` is None; None when
    the file cannot be read (the node then starts in ``/`` and reports the bad config itself)."""
    default = DEFAULTS["runtime"]["namespace"]
    if path is None:
        return default
    try:
        data = yamlio.safe_load(Path(path).expanduser().read_text())
        if overrides is not None:
            over = yamlio.safe_load(overrides)
            over = yamlio.safe_load(over) if isinstance(over, str) else over
            if isinstance(over, dict):
                data = merge_overrides(data, over)
        ns = (data.get("runtime") or {}).get("namespace", default)
    except (OSError, yaml.YAMLError, AttributeError, TypeError):
        return None
    return ns if isinstance(ns, str) and ns.startswith("/") else None


def node_namespace(namespace: str | None, design: NetworkDesign | None) -> str:
    """The namespace a node is created in: ``namespace`` if given, else the design's
    ``runtime.namespace`` (in-process runs), else ``/`` (a ``-r __ns:=`` remap wins over all three)."""
    if namespace is not None:
        return namespace
    return design.config.runtime.namespace if design is not None else "/"


def observer_names(value: list | None, design: NetworkDesign, *, where: str) -> tuple[str, ...]:
    """The ``observers`` parameter checked: distinct ROS node names, none an agent's (an observer's progress
    topic ``<name>/progress`` must not be an agent's)."""
    names = tuple(str(v) for v in (value or ()))
    agents = {a.name for a in design.agents}
    for name in names:
        if not name.isidentifier():
            raise ConfigError(f"expected node names, found {name!r}", source=where, key="observers")
        if name in agents:
            raise ConfigError(f"{name!r} is an agent of the experiment, not an observer", source=where,
                              key="observers")
    if len(set(names)) != len(names):
        raise ConfigError(f"expected distinct names, found {list(names)}", source=where, key="observers")
    return names
