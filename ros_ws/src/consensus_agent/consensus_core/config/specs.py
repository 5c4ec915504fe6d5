"""Experiment configuration records: what one validated YAML file says, and the defaults of every key.

The schema (every key, unit and default) is documented in ``docs/config_reference.md`` and mirrored by
:data:`DEFAULTS` (the one place defaults live). :mod:`consensus_core.config.loader` fills these records.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import yaml

from ..errors import ConfigError
from ..lazy import lazy_module

sp = lazy_module("sympy")  # imported when a design is derived, not when a stored one is loaded

__all__ = [
    "DEFAULTS",
    "GAIN_KINDS",
    "EXCHANGE_KINDS",
    "RUNTIME_MODES",
    "AgentSpec",
    "DesignSpec",
    "GraphSpec",
    "TopologySpec",
    "SimulationSpec",
    "RuntimeSpec",
    "LinkImpairment",
    "ImpairmentSpec",
    "IMPAIRMENT_MODELS",
    "NO_IMPAIRMENT",
    "ExperimentConfig",
]

#: Defaults of every optional key, in one place (docs/config_reference.md lists the same).
DEFAULTS: dict[str, Any] = {
    "description": "",
    "agent": {"params": {}, "phi0": None, "input": "u", "u0": 0.0},
    "design": {"mu": 1.0, "q1": 1.0, "r_hat": 1.0, "gain": "rank1", "Q1": None, "channels": None,
               "exchange": "full", "observer": None},
    "design.observer": {"C": None, "poles": None},
    "topology": {"generator": None, "initial_mode": 0},
    "simulation": {"T": 20.0, "h": 0.01, "substeps": 4, "seed": 0},
    "runtime": {"mode": "lockstep", "namespace": "/consensus", "time_scale": 1.0, "qos_depth": 1000,
                "lockstep_window": 100, "run_id": 0, "stall_timeout": 10.0, "stale_after": 0.5,
                "stale_policy": "hold", "on_agent_failure": "stop", "max_restarts": 3, "agents_per_process": 0,
                "local_delivery": True, "run_filter": True},
    "impairments": {"model": "neighbour", "seed": 0, "drop": 0.0, "delay": 0, "jitter": 0, "links": []},
    "impairments.links[]": {"drop": None, "delay": None, "jitter": None},   # None: the global value
}

_TOP_KEYS = {"name", "description", "agents", "design", "topology", "simulation", "runtime", "impairments"}
_AGENT_KEYS = {"name", "states", "params", "f", "g", "h", "x0", "phi0", "input", "u0"}
_DESIGN_KEYS = {"b", "poles", "mu", "q1", "r_hat", "gain", "Q1", "channels", "exchange", "observer"}
_CHANNEL_KEYS = {"b", "poles"}
_OBSERVER_KEYS = set(DEFAULTS["design.observer"])
_TOPOLOGY_KEYS = {"graphs", "generator", "initial_mode"}
_GRAPH_KEYS = {"name", "adjacency", "edges"}
_SIM_KEYS = {"T", "h", "substeps", "seed"}
_RUNTIME_KEYS = set(DEFAULTS["runtime"])
_IMPAIRMENT_KEYS = set(DEFAULTS["impairments"])
_IMPAIRMENT_LINK_KEYS = {"from", "to"} | set(DEFAULTS["impairments.links[]"])
IMPAIRMENT_MODELS = ("neighbour", "difference")
GAIN_KINDS = ("rank1", "lqr")
EXCHANGE_KINDS = ("full", "observer")
STALE_POLICIES = ("hold", "drop")
#: runtime.on_agent_failure: what the launcher does when an agent's process dies (continue/restart: real time only)
AGENT_FAILURE_POLICIES = ("stop", "continue", "restart")
RUNTIME_MODES = ("lockstep", "realtime")


@dataclass(frozen=True)
class AgentSpec:
    """One agent: affine x_dot = f(x) + g(x) u (Section III.A), or general x_dot = f(x, u)
    (Section III.B, Thm 3: ``g`` is None and ``f`` may use the input symbol ``input_name``); y = h(x);
    or MIMO affine x_dot = f(x) + G(x) u, y = h(x) in R^p, u in R^m (Section IV, eq. mimo-nonlin-agent-aff).

    ``f`` is a tuple of sympy expressions over ``states`` (and, general form, the input; parameters
    already substituted). ``g``: a tuple of n expressions when m = 1, else a tuple of n rows of m
    expressions (G(x), row k = state k). ``h``: a sympy expression when p = 1, else a tuple of p
    expressions. ``text`` keeps the user's strings.
    ``u0`` is the initial input u_i(0) of a general agent (its input becomes a state of the augmented
    agent, :mod:`consensus_core.models.augmentation`).
    """

    name: str
    index: int
    states: tuple[str, ...]
    symbols: tuple[sp.Symbol, ...]
    params: dict[str, float]
    f: tuple[sp.Expr, ...]
    g: tuple[sp.Expr, ...] | None
    h: sp.Expr
    x0: np.ndarray
    phi0: np.ndarray | None
    text: dict[str, Any]
    input_name: str = "u"
    u0: float = 0.0

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def p(self) -> int:
        """Number of outputs p (the same for every agent of a network)."""
        return len(self.h) if isinstance(self.h, tuple) else 1

    @property
    def m(self) -> int:
        """Number of inputs m_i (1 for a general-form agent)."""
        if self.g is None or len(self.g) == 0 or not isinstance(self.g[0], tuple):
            return 1
        return len(self.g[0])

    @property
    def outputs(self) -> tuple[sp.Expr, ...]:
        """(h_1, ..., h_p)."""
        return self.h if isinstance(self.h, tuple) else (self.h,)

    @property
    def input_matrix(self) -> sp.Matrix:
        """G(x) as an n x m sympy Matrix (affine agents only)."""
        if self.g is None:
            raise ValueError(f"agent {self.name!r} is in the general form x' = f(x, u): it has no G(x)")
        rows = [row if isinstance(row, tuple) else (row,) for row in self.g]
        return sp.Matrix(rows)

    @property
    def affine(self) -> bool:
        """x_dot = f(x) + g(x) u (g given); False: general x_dot = f(x, u) (Thm 3)."""
        return self.g is not None

    @property
    def input_symbol(self) -> sp.Symbol:
        """The symbol of u in a general agent's f."""
        return sp.Symbol(self.input_name, real=True)


@dataclass(frozen=True)
class DesignSpec:
    """Design parameters: closed-loop polynomial s^r + b_r s^{r-1} + ... + b_2 s (eq. 9), mu, q1, r_hat.

    ``exchange``: ``full`` (neighbours send xi_hat) or ``observer`` (they send theta = C xi_hat and v;
    the Remark after Thm 1); ``observer_C`` (rows of C) and ``observer_poles`` (continuous-time, complex)
    are None for the defaults of :func:`consensus_core.design.observer.make_observer`.
    ``channels`` (MIMO, optional): one (b, poles) pair per output channel l, exactly one of them not
    None, overriding ``b``/``poles`` for that channel; None: every channel uses ``b``/``poles``.
    """

    b: tuple[float, ...] | None
    poles: tuple[float, ...] | None
    mu: float
    q1: float
    r_hat: float
    gain: str
    Q1: np.ndarray | None
    channels: tuple[tuple[tuple[float, ...] | None, tuple[float, ...] | None], ...] | None = None

    def polynomial(self, channel: int) -> tuple[tuple[float, ...] | None, tuple[float, ...] | None, str]:
        """(b, poles, key) of output channel ``channel``: its own entry of ``channels`` or the default."""
        if self.channels is not None:
            b, poles = self.channels[channel]
            return b, poles, f"design.channels[{channel}]"
        return self.b, self.poles, "design"
    exchange: str = "full"
    observer_C: np.ndarray | None = None
    observer_poles: tuple[complex, ...] | None = None


@dataclass(frozen=True)
class GraphSpec:
    """One directed graph; ``adjacency[i, j] = a_ij > 0`` iff agent i receives from agent j."""

    name: str
    adjacency: np.ndarray


@dataclass(frozen=True)
class TopologySpec:
    """The graph set and the continuous-time Markov chain over it (one graph: fixed topology)."""

    graphs: tuple[GraphSpec, ...]
    generator: np.ndarray
    initial_mode: int | str

    @property
    def switching(self) -> bool:
        return len(self.graphs) > 1


@dataclass(frozen=True)
class SimulationSpec:
    """Horizon ``T`` [s], sample period ``h`` [s], RK4 ``substeps`` per sample, random ``seed``."""

    T: float
    h: float
    substeps: int
    seed: int

    @property
    def num_samples(self) -> int:
        """The index of the last sample: t_last = num_samples * h <= T (samples 0..num_samples)."""
        return int(math.floor(self.T / self.h + 1e-9))


@dataclass(frozen=True)
class RuntimeSpec:
    """How the distributed runtime runs the experiment (ignored by the centralised reference)."""

    mode: str
    namespace: str
    time_scale: float
    qos_depth: int
    lockstep_window: int
    run_id: int = 0                 # the run's id in every AgentState/Topology (0: not chosen; the launcher picks one)
    stall_timeout: float = 10.0     # lockstep: wall s without progress before the run is ended as stalled (0: off)
    stale_after: float = 0.5        # real time: wall s of age above which a neighbour's data counts as stale
    stale_policy: str = "hold"      # real time: "hold" the stale value, or "drop" it (weights renormalised)
    on_agent_failure: str = "stop"  # launcher: an agent died -> "stop" the run, "continue" without it, "restart" it
    max_restarts: int = 3           # on_agent_failure: restart -> at most this many restarts per agent, then continue
    agents_per_process: int = 0     # launcher: agent nodes hosted per OS process (0: automatic, docs/launch.md)
    local_delivery: bool = True     # co-hosted nodes exchange the bytes through the process-local bus (not DDS)
    run_filter: bool = True         # subscriptions of run-id types filter by run_id in the middleware (docs/topics.md)


@dataclass(frozen=True)
class LinkImpairment:
    """What the impairment layer does to one link j -> i (the data agent i uses from agent j).

    ``drop``: probability in [0, 1) that a sample never reaches the control law; ``delay``: fixed delay
    [samples]; ``jitter``: an extra delay drawn uniformly from 0..jitter [samples] per sample (so
    samples can overtake each other: reordering). Real time: a delay of d samples is d h / time_scale
    wall seconds.
    """

    drop: float = 0.0
    delay: int = 0
    jitter: int = 0

    @property
    def ideal(self) -> bool:
        """No drop, no delay: the link is the ideal transport."""
        return self.drop == 0.0 and self.delay == 0 and self.jitter == 0

    @property
    def max_delay(self) -> int:
        """The largest delay a delivered sample can have [samples]."""
        return self.delay + self.jitter


@dataclass(frozen=True)
class ImpairmentSpec:
    """The impairment layer between every agent and its in-neighbours' data (``impairments:`` section).

    ``model``: ``neighbour`` (v_i uses its own current xi_hat_i and the delayed xi_hat_j) or
    ``difference`` (the whole difference xi_hat_i - xi_hat_j at the delayed sample);
    ``seed``: the random draws (drop, jitter) are a function of (seed, i, j, sample) only;
    ``default``: every link's impairment unless ``links`` overrides it; ``links``: (i, j, impairment)
    for receiver i, sender j. The default (no section) is the ideal network: nothing changes.
    """

    model: str = "neighbour"
    seed: int = 0
    default: LinkImpairment = LinkImpairment()
    links: tuple[tuple[int, int, LinkImpairment], ...] = ()

    def link(self, i: int, j: int) -> LinkImpairment:
        """The impairment of link j -> i (receiver i, sender j)."""
        for a, b, imp in self.links:
            if a == i and b == j:
                return imp
        return self.default

    @property
    def active(self) -> bool:
        """Some link is impaired (otherwise every engine runs exactly as without the section)."""
        return not self.default.ideal or any(not imp.ideal for _, _, imp in self.links)

    @property
    def max_delay(self) -> int:
        """The largest delay of any link [samples]."""
        return max([self.default.max_delay, *(imp.max_delay for _, _, imp in self.links)])


#: The ideal network (no ``impairments:`` section).
NO_IMPAIRMENT = ImpairmentSpec()


@dataclass(frozen=True)
class ExperimentConfig:
    """A validated experiment. ``raw`` is the configuration as loaded with defaults filled in."""

    name: str
    description: str
    agents: tuple[AgentSpec, ...]
    design: DesignSpec
    topology: TopologySpec
    simulation: SimulationSpec
    runtime: RuntimeSpec
    source: str
    raw: dict = field(repr=False)
    impairments: ImpairmentSpec = NO_IMPAIRMENT

    @property
    def num_agents(self) -> int:
        return len(self.agents)

    @property
    def p(self) -> int:
        """Number of output channels (every agent has the same p; checked at load)."""
        return self.agents[0].p

    def agent_index(self, name: str) -> int:
        for a in self.agents:
            if a.name == name:
                return a.index
        raise ConfigError(f"no agent named {name!r}; agents are {[a.name for a in self.agents]}", source=self.source)

    def to_yaml(self) -> str:
        """The configuration as loaded, defaults filled in (round-trips through :func:`parse_experiment`)."""
        return yaml.safe_dump(self.raw, sort_keys=False)
