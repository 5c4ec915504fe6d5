"""Loading and validating an experiment file: one YAML file describes agents, design, graphs,
switching, simulation and runtime.

Loading validates everything that can be checked without the symbolic design: unknown keys, types,
shapes, finiteness, expression syntax and symbols. Errors are
:class:`~consensus_core.errors.ConfigError` naming the file, the key path and the agent.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..errors import ConfigError, GraphError
from ..lazy import lazy_module
from . import yamlio
from .adjacency import validate_adjacency
from .overrides import merge_overrides
from .specs import (
    _AGENT_KEYS, _CHANNEL_KEYS, _DESIGN_KEYS, _GRAPH_KEYS, _IMPAIRMENT_KEYS, _IMPAIRMENT_LINK_KEYS, _OBSERVER_KEYS,
    _RUNTIME_KEYS, _SIM_KEYS, _TOP_KEYS, _TOPOLOGY_KEYS, DEFAULTS, EXCHANGE_KINDS, GAIN_KINDS, IMPAIRMENT_MODELS,
    NO_IMPAIRMENT, RUNTIME_MODES, STALE_POLICIES, AGENT_FAILURE_POLICIES, AgentSpec, DesignSpec, ExperimentConfig, GraphSpec, ImpairmentSpec,
    LinkImpairment, RuntimeSpec, SimulationSpec, TopologySpec,
)

sp = lazy_module("sympy")  # imported when a design is derived, not when a stored one is loaded

__all__ = ["is_absolute_namespace", "load_experiment", "parse_experiment"]


# --------------------------------------------------------------------------------------------------
# small validators
# --------------------------------------------------------------------------------------------------
class _Ctx:
    def __init__(self, source: str):
        self.source = source

    def err(self, msg: str, key: str, agent: str | None = None) -> ConfigError:
        return ConfigError(msg, source=self.source, key=key, agent=agent)

    def mapping(self, value: Any, key: str, allowed: set[str], agent: str | None = None) -> dict:
        if not isinstance(value, dict):
            raise self.err(f"expected a mapping, found {_typename(value)}", key, agent)
        unknown = sorted(str(k) for k in value if k not in allowed)
        if unknown:
            raise self.err(f"unknown key(s) {unknown}; expected some of {sorted(allowed)}", key, agent)
        return value

    def number(self, value: Any, key: str, agent: str | None = None, *, positive: bool = False,
               nonneg: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.err(f"expected a number, found {_typename(value)} {value!r}", key, agent)
        x = float(value)
        if not math.isfinite(x):
            raise self.err(f"expected a finite number, found {value!r}", key, agent)
        if positive and not x > 0:
            raise self.err(f"expected a number > 0, found {value!r}", key, agent)
        if nonneg and x < 0:
            raise self.err(f"expected a number >= 0, found {value!r}", key, agent)
        return x

    def integer(self, value: Any, key: str, *, minimum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.err(f"expected an integer, found {_typename(value)} {value!r}", key)
        if minimum is not None and value < minimum:
            raise self.err(f"expected an integer >= {minimum}, found {value}", key)
        return int(value)

    def vector(self, value: Any, key: str, agent: str | None = None, *, length: int | None = None) -> np.ndarray:
        if not isinstance(value, (list, tuple)):
            raise self.err(f"expected a list of numbers, found {_typename(value)}", key, agent)
        if length is not None and len(value) != length:
            raise self.err(f"expected {length} numbers, found {len(value)}", key, agent)
        return np.array([self.number(v, f"{key}[{k}]", agent) for k, v in enumerate(value)], dtype=float)

    def matrix(self, value: Any, key: str, *, shape: tuple[int, int] | None = None) -> np.ndarray:
        if not isinstance(value, (list, tuple)) or not all(isinstance(r, (list, tuple)) for r in value):
            raise self.err(f"expected a list of rows (a matrix), found {_typename(value)}", key)
        if len(value) == 0:
            raise self.err("expected a non-empty matrix, found []", key)
        ncols = len(value[0])
        for k, row in enumerate(value):
            if len(row) != ncols:
                raise self.err(f"expected every row to have {ncols} entries, row {k} has {len(row)}", key)
        m = np.array([[self.number(v, f"{key}[{i}][{j}]") for j, v in enumerate(row)]
                      for i, row in enumerate(value)], dtype=float)
        if shape is not None and m.shape != shape:
            raise self.err(f"expected shape {shape[0]}x{shape[1]}, found {m.shape[0]}x{m.shape[1]}", key)
        return m


def _typename(v: Any) -> str:
    return "null" if v is None else type(v).__name__


# --------------------------------------------------------------------------------------------------
# sections
# --------------------------------------------------------------------------------------------------
def _parse_agent(ctx: _Ctx, raw: Any, index: int) -> tuple[AgentSpec, dict]:
    from .expressions import make_symbols, parse_expression  # noqa: PLC0415 (sympy: only when expressions are parsed)

    key = f"agents[{index}]"
    name_default = f"agent{index + 1}"
    agent_name = raw.get("name", name_default) if isinstance(raw, dict) else name_default
    ctx.mapping(raw, key, _AGENT_KEYS, agent_name)
    if not isinstance(agent_name, str) or not agent_name.isidentifier():
        raise ctx.err(f"expected an identifier-like name (it becomes a ROS topic name), found {agent_name!r}",
                      f"{key}.name", None)
    for required in ("states", "f", "h", "x0"):
        if required not in raw:
            raise ctx.err(f"missing required key {required!r}", key, agent_name)
    affine = "g" in raw     # general agents (Thm 3) give f(x, u) and no g
    for only_general in ("input", "u0"):
        if affine and only_general in raw:
            raise ctx.err(f"{only_general!r} is for agents in the general form x' = f(x, u) (no 'g'); this agent "
                          "gives 'g' (affine, u enters as g(x) u)", f"{key}.{only_general}", agent_name)
    states = raw["states"]
    if not isinstance(states, (list, tuple)) or len(states) == 0:
        raise ctx.err(f"expected a non-empty list of state names, found {states!r}", f"{key}.states", agent_name)
    symbols = make_symbols(states, source=ctx.source, key=f"{key}.states", agent=agent_name)
    n = len(symbols)

    params_raw = raw.get("params", {}) or {}
    if not isinstance(params_raw, dict):
        raise ctx.err(f"expected a mapping name -> number, found {_typename(params_raw)}", f"{key}.params", agent_name)
    make_symbols(list(params_raw), source=ctx.source, key=f"{key}.params", agent=agent_name)
    clash = sorted(set(params_raw) & set(states))
    if clash:
        raise ctx.err(f"parameter name(s) {clash} clash with state names", f"{key}.params", agent_name)
    params = {str(k): ctx.number(v, f"{key}.params.{k}", agent_name) for k, v in params_raw.items()}

    names = {s.name: s for s in symbols}
    param_symbols = {p: sp.Symbol(p, real=True) for p in params}
    allowed = {**names, **param_symbols}
    input_name = raw.get("input", DEFAULTS["agent"]["input"])
    if not affine:
        (input_symbol,) = make_symbols([input_name], source=ctx.source, key=f"{key}.input", agent=agent_name)
        if input_name in allowed:
            raise ctx.err(f"input name {input_name!r} clashes with a state or parameter name", f"{key}.input",
                          agent_name)
    allowed_f = allowed if affine else {**allowed, input_name: input_symbol}
    subs = {param_symbols[p]: sp.Float(v) if not float(v).is_integer() else sp.Integer(int(v))
            for p, v in params.items()}

    def exprs(field_name: str, allowed: dict = allowed) -> tuple[sp.Expr, ...]:
        value = raw[field_name]
        if not isinstance(value, (list, tuple)):
            raise ctx.err(f"expected a list of {n} expressions (one per state), found {_typename(value)}",
                          f"{key}.{field_name}", agent_name)
        if len(value) != n:
            raise ctx.err(f"expected {n} expressions (one per state {list(states)}), found {len(value)}",
                          f"{key}.{field_name}", agent_name)
        return tuple(
            parse_expression(v, allowed, source=ctx.source, key=f"{key}.{field_name}[{k}]", agent=agent_name).subs(subs)
            for k, v in enumerate(value)
        )

    f = exprs("f", allowed_f)
    g = _parse_input_matrix(ctx, raw["g"], key, agent_name, states, allowed, subs) if affine else None
    h_raw = raw["h"]
    if isinstance(h_raw, (list, tuple)):
        if len(h_raw) == 0:
            raise ctx.err("expected one output expression or a list of p >= 1 of them, found []", f"{key}.h",
                          agent_name)
        if len(h_raw) == 1:
            h_raw = h_raw[0]
        elif not affine:
            raise ctx.err(f"a general-form agent x' = f(x, u) (no 'g') has one output (SISO, Thm 3), found "
                          f"{len(h_raw)} output expressions; MIMO agents (Section IV) must be affine: give 'g' "
                          "as an n x m matrix", f"{key}.h", agent_name)
    if isinstance(h_raw, (list, tuple)):
        h = tuple(parse_expression(v, allowed, source=ctx.source, key=f"{key}.h[{k}]", agent=agent_name).subs(subs)
                  for k, v in enumerate(h_raw))
    else:
        h = parse_expression(h_raw, allowed, source=ctx.source, key=f"{key}.h", agent=agent_name).subs(subs)
    m = 1 if g is None or not isinstance(g[0], tuple) else len(g[0])
    p = len(h) if isinstance(h, tuple) else 1
    if m < p:
        raise ctx.err(f"expected at least as many inputs as outputs (m_i >= p, Definition 3: rank Pi_i = p needs "
                      f"p <= m_i), found m_i = {m} inputs (columns of g) and p = {p} outputs", f"{key}.g", agent_name)
    x0 = ctx.vector(raw["x0"], f"{key}.x0", agent_name, length=n)
    u0 = ctx.number(raw.get("u0", DEFAULTS["agent"]["u0"]), f"{key}.u0", agent_name)
    phi0_raw = raw.get("phi0", None)
    phi0 = None if phi0_raw is None else ctx.vector(phi0_raw, f"{key}.phi0", agent_name)
    normalized = {"name": agent_name, "states": list(states), "params": params, "f": [str(v) for v in raw["f"]]}
    if affine:
        normalized["g"] = [[str(e) for e in v] if isinstance(v, (list, tuple)) else str(v) for v in raw["g"]]
    else:
        normalized["input"] = input_name
    h_text = [str(v) for v in h_raw] if isinstance(h_raw, (list, tuple)) else str(h_raw)
    normalized.update({"h": h_text, "x0": [float(v) for v in x0],
                       "phi0": None if phi0 is None else [float(v) for v in phi0]})
    if not affine:
        normalized["u0"] = u0
    spec = AgentSpec(name=agent_name, index=index, states=tuple(states), symbols=symbols, params=params,
                     f=f, g=g, h=h, x0=x0, phi0=phi0, text=normalized, input_name=input_name, u0=u0)
    return spec, normalized


def _parse_input_matrix(ctx: _Ctx, value: Any, key: str, agent_name: str, states: list, allowed: dict,
                        subs: dict) -> tuple:
    """``g``: n expressions (one input, m = 1) or n rows of m expressions (G(x), m inputs, Section IV)."""
    n = len(states)
    if not isinstance(value, (list, tuple)):
        raise ctx.err(f"expected a list of {n} expressions or {n} rows of m expressions (one per state), found "
                      f"{_typename(value)}", f"{key}.g", agent_name)
    if len(value) != n:
        raise ctx.err(f"expected {n} entries (one per state {list(states)}), found {len(value)}", f"{key}.g",
                      agent_name)
    rows = [isinstance(v, (list, tuple)) for v in value]
    if any(rows) and not all(rows):
        raise ctx.err("expected every entry of g to be an expression (one input) or every entry a row of m "
                      "expressions (G(x) with m inputs), found a mix", f"{key}.g", agent_name)

    def parse(v: Any, k: str) -> sp.Expr:
        from .expressions import parse_expression  # noqa: PLC0415

        return parse_expression(v, allowed, source=ctx.source, key=k, agent=agent_name).subs(subs)

    if not any(rows):
        return tuple(parse(v, f"{key}.g[{k}]") for k, v in enumerate(value))
    m = len(value[0])
    if m == 0:
        raise ctx.err("expected rows of m >= 1 expressions, found an empty row", f"{key}.g[0]", agent_name)
    for k, row in enumerate(value):
        if len(row) != m:
            raise ctx.err(f"expected every row of G to have m = {m} entries (row 0 has {m}), row {k} has {len(row)}",
                          f"{key}.g[{k}]", agent_name)
    if m == 1:  # an n x 1 matrix is the single-input g
        return tuple(parse(row[0], f"{key}.g[{k}][0]") for k, row in enumerate(value))
    return tuple(tuple(parse(e, f"{key}.g[{k}][{j}]") for j, e in enumerate(row)) for k, row in enumerate(value))


def _parse_polynomial(ctx: _Ctx, d: dict, key: str) -> tuple[tuple[float, ...] | None, tuple[float, ...] | None]:
    has_b, has_poles = d.get("b") is not None, d.get("poles") is not None
    if has_b == has_poles:
        raise ctx.err("expected exactly one of 'b' (coefficients b_2..b_r) or 'poles' (the r-1 non-zero poles), "
                      f"found {'both' if has_b else 'neither'}", key)
    b = tuple(float(v) for v in ctx.vector(d["b"], f"{key}.b")) if has_b else None
    poles = tuple(float(v) for v in ctx.vector(d["poles"], f"{key}.poles")) if has_poles else None
    return b, poles


def _parse_design(ctx: _Ctx, raw: Any) -> tuple[DesignSpec, dict]:
    ctx.mapping(raw, "design", _DESIGN_KEYS)
    d = {**DEFAULTS["design"], **raw}
    channels_raw = d["channels"]
    channels = None
    if channels_raw is not None:
        if not isinstance(channels_raw, (list, tuple)) or len(channels_raw) == 0:
            raise ctx.err(f"expected a list with one entry {{b: [...]}} or {{poles: [...]}} per output channel, "
                          f"found {channels_raw!r:.80}", "design.channels")
        channels = tuple(_parse_polynomial(ctx, ctx.mapping(c, f"design.channels[{k}]", _CHANNEL_KEYS),
                                           f"design.channels[{k}]") for k, c in enumerate(channels_raw))
    if channels is not None and d.get("b") is None and d.get("poles") is None:
        b, poles = None, None   # every channel gives its own polynomial
    else:
        b, poles = _parse_polynomial(ctx, d, "design")
    mu = ctx.number(d["mu"], "design.mu", positive=True)
    q1 = ctx.number(d["q1"], "design.q1", positive=True)
    r_hat = ctx.number(d["r_hat"], "design.r_hat", positive=True)
    gain = d["gain"]
    if gain not in GAIN_KINDS:
        raise ctx.err(f"expected one of {list(GAIN_KINDS)}, found {gain!r}", "design.gain")
    Q1 = None if d["Q1"] is None else ctx.matrix(d["Q1"], "design.Q1")
    if Q1 is not None and gain != "lqr":
        raise ctx.err("Q1 is only used with gain: lqr (rank-1 uses Q1 = nu q1 nu^T)", "design.Q1")
    if Q1 is not None and channels is not None:
        raise ctx.err("Q1 is one r x r matrix; with per-channel polynomials (design.channels) the LQR gain uses "
                      "Q1 = nu_l q1 nu_l^T in each channel: leave Q1 out", "design.Q1")
    exchange = d["exchange"]
    if exchange not in EXCHANGE_KINDS:
        raise ctx.err(f"expected one of {list(EXCHANGE_KINDS)}, found {exchange!r}", "design.exchange")
    obs_C, obs_poles, obs_n = _parse_observer(ctx, d["observer"], exchange)
    normalized = {"b": None if b is None else list(b), "poles": None if poles is None else list(poles),
                  "mu": mu, "q1": q1, "r_hat": r_hat, "gain": gain,
                  "Q1": None if Q1 is None else Q1.tolist(), "exchange": exchange, "observer": obs_n}
    if channels is not None:
        normalized["channels"] = [{"b": list(cb)} if cb is not None else {"poles": list(cp)} for cb, cp in channels]
    return DesignSpec(b=b, poles=poles, mu=mu, q1=q1, r_hat=r_hat, gain=gain, Q1=Q1, channels=channels,
                      exchange=exchange, observer_C=obs_C, observer_poles=obs_poles), normalized


def _parse_observer(ctx: _Ctx, raw: Any, exchange: str) -> tuple[np.ndarray | None, tuple[complex, ...] | None,
                                                                  dict | None]:
    """design.observer: C (one row as a list, or a list of rows) and poles (numbers, or [re, im] pairs)."""
    key = "design.observer"
    if raw is None:
        return None, None, None
    if exchange != "observer":
        raise ctx.err("the observer is only used with design.exchange: observer", key)
    ctx.mapping(raw, key, _OBSERVER_KEYS)
    o = {**DEFAULTS["design.observer"], **raw}
    C = None
    if o["C"] is not None:
        rows = o["C"]
        if isinstance(rows, (list, tuple)) and rows and not isinstance(rows[0], (list, tuple)):
            rows = [rows]
        C = ctx.matrix(rows, f"{key}.C")
    poles = None
    if o["poles"] is not None:
        if not isinstance(o["poles"], (list, tuple)) or not o["poles"]:
            raise ctx.err(f"expected a list of poles, found {_typename(o['poles'])} {o['poles']!r}", f"{key}.poles")
        ps = []
        for k, p in enumerate(o["poles"]):
            where = f"{key}.poles[{k}]"
            if isinstance(p, (list, tuple)):
                re_im = ctx.vector(p, where, length=2)
                ps.append(complex(re_im[0], re_im[1]))
            else:
                ps.append(complex(ctx.number(p, where)))
        poles = tuple(ps)
    normalized = {"C": None if C is None else C.tolist(),
                  "poles": None if poles is None else [p.real if p.imag == 0 else [p.real, p.imag] for p in poles]}
    return C, poles, normalized


def _parse_graph(ctx: _Ctx, raw: Any, k: int, agent_names: list[str]) -> tuple[GraphSpec, dict]:
    key = f"topology.graphs[{k}]"
    ctx.mapping(raw, key, _GRAPH_KEYS)
    name = raw.get("name", f"G{k + 1}")
    if not isinstance(name, str) or not name:
        raise ctx.err(f"expected a non-empty string, found {name!r}", f"{key}.name")
    n = len(agent_names)
    if ("adjacency" in raw) == ("edges" in raw):
        raise ctx.err("expected exactly one of 'adjacency' (N x N matrix) or 'edges' ([receiver, sender, weight] "
                      "triples with agent names)", key)
    if "adjacency" in raw:
        adj = ctx.matrix(raw["adjacency"], f"{key}.adjacency", shape=(n, n))
    else:
        edges = raw["edges"]
        if not isinstance(edges, (list, tuple)):
            raise ctx.err(f"expected a list of [receiver, sender, weight], found {_typename(edges)}", f"{key}.edges")
        adj = np.zeros((n, n))
        for e, edge in enumerate(edges):
            ek = f"{key}.edges[{e}]"
            if not isinstance(edge, (list, tuple)) or len(edge) not in (2, 3):
                raise ctx.err(f"expected [receiver, sender] or [receiver, sender, weight], found {edge!r}", ek)
            idx = []
            for part in edge[:2]:
                if part not in agent_names:
                    raise ctx.err(f"unknown agent {part!r}; agents are {agent_names}", ek)
                idx.append(agent_names.index(part))
            weight = ctx.number(edge[2], f"{ek}[2]", positive=True) if len(edge) == 3 else 1.0
            if adj[idx[0], idx[1]] != 0:
                raise ctx.err(f"edge {edge[0]} <- {edge[1]} appears twice", ek)
            adj[idx[0], idx[1]] = weight
    try:
        adj = validate_adjacency(adj, name=f"graph {name!r}", labels=agent_names)   # the one place they are checked
    except GraphError as exc:
        raise ctx.err(str(exc), key) from None
    return GraphSpec(name=name, adjacency=adj), {"name": name, "adjacency": adj.tolist()}


def _parse_topology(ctx: _Ctx, raw: Any, agent_names: list[str]) -> tuple[TopologySpec, dict]:
    ctx.mapping(raw, "topology", _TOPOLOGY_KEYS)
    graphs_raw = raw.get("graphs")
    if not isinstance(graphs_raw, (list, tuple)) or len(graphs_raw) == 0:
        raise ctx.err(f"expected a non-empty list of graphs, found {graphs_raw!r}", "topology.graphs")
    parsed = [_parse_graph(ctx, g, k, agent_names) for k, g in enumerate(graphs_raw)]
    graphs = tuple(p[0] for p in parsed)
    names = [g.name for g in graphs]
    if len(set(names)) != len(names):
        raise ctx.err(f"graph names must be unique, found {names}", "topology.graphs")
    ell = len(graphs)
    gen_raw = raw.get("generator", None)
    if gen_raw is None:
        if ell > 1:
            raise ctx.err(f"{ell} graphs need a Markov generator Q ({ell}x{ell}); found none", "topology.generator")
        generator = np.zeros((1, 1))
    else:
        generator = ctx.matrix(gen_raw, "topology.generator", shape=(ell, ell))
    init = raw.get("initial_mode", DEFAULTS["topology"]["initial_mode"])
    if init != "stationary":
        init = ctx.integer(init, "topology.initial_mode", minimum=0)
        if init >= ell:
            raise ctx.err(f"expected a mode index in 0..{ell - 1} or 'stationary', found {init}",
                          "topology.initial_mode")
    normalized = {"graphs": [p[1] for p in parsed], "generator": generator.tolist(), "initial_mode": init}
    return TopologySpec(graphs=graphs, generator=generator, initial_mode=init), normalized


def _parse_simulation(ctx: _Ctx, raw: Any) -> tuple[SimulationSpec, dict]:
    ctx.mapping(raw, "simulation", _SIM_KEYS)
    d = {**DEFAULTS["simulation"], **raw}
    T = ctx.number(d["T"], "simulation.T", positive=True)
    h = ctx.number(d["h"], "simulation.h", positive=True)
    if h > T:
        raise ctx.err(f"expected sample period h <= horizon T = {T}, found {h}", "simulation.h")
    substeps = ctx.integer(d["substeps"], "simulation.substeps", minimum=1)
    seed = ctx.integer(d["seed"], "simulation.seed", minimum=0)
    spec = SimulationSpec(T=T, h=h, substeps=substeps, seed=seed)
    return spec, {"T": T, "h": h, "substeps": substeps, "seed": seed}


def is_absolute_namespace(ns: Any) -> bool:
    """True for an absolute ROS namespace: ``/`` or ``/name[/name...]`` of identifiers (a trailing ``/`` allowed)."""
    return isinstance(ns, str) and ns.startswith("/") and all(p.isidentifier() for p in ns.strip("/").split("/") if p) \
        and "//" not in ns


def _parse_runtime(ctx: _Ctx, raw: Any) -> tuple[RuntimeSpec, dict]:
    ctx.mapping(raw, "runtime", _RUNTIME_KEYS)
    d = {**DEFAULTS["runtime"], **raw}
    if d["mode"] not in RUNTIME_MODES:
        raise ctx.err(f"expected one of {list(RUNTIME_MODES)}, found {d['mode']!r}", "runtime.mode")
    ns = d["namespace"]
    if not is_absolute_namespace(ns):
        raise ctx.err(f"expected an absolute ROS namespace like '/consensus', found {ns!r}", "runtime.namespace")
    time_scale = ctx.number(d["time_scale"], "runtime.time_scale", positive=True)
    depth = ctx.integer(d["qos_depth"], "runtime.qos_depth", minimum=1)
    window = ctx.integer(d["lockstep_window"], "runtime.lockstep_window", minimum=1)
    if window >= depth:
        raise ctx.err(f"expected lockstep_window < qos_depth = {depth} (so no sample is overwritten before it is "
                      f"read), found {window}", "runtime.lockstep_window")
    run_id = ctx.integer(d["run_id"], "runtime.run_id", minimum=0)
    if run_id >= 2**64:
        raise ctx.err(f"expected an integer < 2**64 (the uint64 field run_id), found {run_id}", "runtime.run_id")
    stall = ctx.number(d["stall_timeout"], "runtime.stall_timeout", nonneg=True)
    stale = ctx.number(d["stale_after"], "runtime.stale_after", positive=True)
    if d["stale_policy"] not in STALE_POLICIES:
        raise ctx.err(f"expected one of {list(STALE_POLICIES)}, found {d['stale_policy']!r}", "runtime.stale_policy")
    policy = d["on_agent_failure"]
    if policy not in AGENT_FAILURE_POLICIES:
        raise ctx.err(f"expected one of {list(AGENT_FAILURE_POLICIES)}, found {policy!r}", "runtime.on_agent_failure")
    if policy != "stop" and d["mode"] != "realtime":
        raise ctx.err(f"expected 'stop' in lockstep mode (a lockstep run cannot go on without an agent: its "
                      f"out-neighbours wait for its samples), found {policy!r}; use runtime.mode: realtime",
                      "runtime.on_agent_failure")
    restarts = ctx.integer(d["max_restarts"], "runtime.max_restarts", minimum=0)
    per_process = ctx.integer(d["agents_per_process"], "runtime.agents_per_process", minimum=0)
    local, run_filter = d["local_delivery"], d["run_filter"]
    if not isinstance(local, bool):
        raise ctx.err(f"expected true or false, found {local!r}", "runtime.local_delivery")
    if not isinstance(run_filter, bool):
        raise ctx.err(f"expected true or false, found {run_filter!r}", "runtime.run_filter")
    spec = RuntimeSpec(mode=d["mode"], namespace=ns.rstrip("/") or "/", time_scale=time_scale, qos_depth=depth,
                       lockstep_window=window, run_id=run_id, stall_timeout=stall, stale_after=stale,
                       stale_policy=d["stale_policy"], on_agent_failure=policy, max_restarts=restarts,
                       agents_per_process=per_process, local_delivery=local, run_filter=run_filter)
    return spec, {"mode": spec.mode, "namespace": spec.namespace, "time_scale": time_scale, "qos_depth": depth,
                  "lockstep_window": window, "run_id": run_id, "stall_timeout": stall, "stale_after": stale,
                  "stale_policy": spec.stale_policy, "on_agent_failure": policy, "max_restarts": restarts,
                  "agents_per_process": per_process, "local_delivery": local, "run_filter": run_filter}


def _parse_link_impairment(ctx: _Ctx, d: dict, key: str, base: LinkImpairment) -> LinkImpairment:
    """drop in [0, 1), delay and jitter integers >= 0 [samples]; a None entry takes ``base``'s value."""
    drop = base.drop if d.get("drop") is None else ctx.number(d["drop"], f"{key}.drop", nonneg=True)
    if not drop < 1.0:
        raise ctx.err(f"expected a drop probability in [0, 1) (1 would never deliver anything), found {drop!r}",
                      f"{key}.drop")
    delay = base.delay if d.get("delay") is None else ctx.integer(d["delay"], f"{key}.delay", minimum=0)
    jitter = base.jitter if d.get("jitter") is None else ctx.integer(d["jitter"], f"{key}.jitter", minimum=0)
    return LinkImpairment(drop=float(drop), delay=int(delay), jitter=int(jitter))


def _parse_impairments(ctx: _Ctx, raw: Any, agent_names: list[str], topology: TopologySpec,
                       design: DesignSpec, runtime: RuntimeSpec) -> tuple[ImpairmentSpec, dict]:
    ctx.mapping(raw, "impairments", _IMPAIRMENT_KEYS)
    d = {**DEFAULTS["impairments"], **raw}
    if d["model"] not in IMPAIRMENT_MODELS:
        raise ctx.err(f"expected one of {list(IMPAIRMENT_MODELS)}, found {d['model']!r}", "impairments.model")
    seed = ctx.integer(d["seed"], "impairments.seed", minimum=0)
    default = _parse_link_impairment(ctx, d, "impairments", LinkImpairment())
    links_raw = d["links"] if d["links"] is not None else []
    if not isinstance(links_raw, (list, tuple)):
        raise ctx.err(f"expected a list of {{from, to, drop, delay, jitter}} mappings, found {_typename(links_raw)}",
                      "impairments.links")
    edges = set()
    for g in topology.graphs:
        edges |= {(int(i), int(j)) for i, j in zip(*np.nonzero(g.adjacency))}
    links, links_n, seen = [], [], set()
    for k, lk in enumerate(links_raw):
        key = f"impairments.links[{k}]"
        ctx.mapping(lk, key, _IMPAIRMENT_LINK_KEYS)
        idx = []
        for end in ("from", "to"):
            if end not in lk:
                raise ctx.err(f"missing required key {end!r} (the link is sender 'from' -> receiver 'to')", key)
            if lk[end] not in agent_names:
                raise ctx.err(f"unknown agent {lk[end]!r}; agents are {agent_names}", f"{key}.{end}")
            idx.append(agent_names.index(lk[end]))
        j, i = idx
        if (i, j) not in edges:
            raise ctx.err(f"{lk['to']!r} never receives from {lk['from']!r} (no graph has the edge "
                          f"{lk['to']} <- {lk['from']})", key)
        if (i, j) in seen:
            raise ctx.err(f"link {lk['from']} -> {lk['to']} appears twice", key)
        seen.add((i, j))
        imp = _parse_link_impairment(ctx, lk, key, default)
        links.append((i, j, imp))
        links_n.append({"from": lk["from"], "to": lk["to"], "drop": imp.drop, "delay": imp.delay,
                        "jitter": imp.jitter})
    spec = ImpairmentSpec(model=d["model"], seed=seed, default=default, links=tuple(links))
    if spec.active and design.exchange == "observer":
        raise ctx.err("network impairments are not implemented with design.exchange: observer (the observers "
                      "would need the lost theta_j and v_j); use design.exchange: full", "impairments")
    if spec.active and spec.model == "difference" and runtime.mode == "realtime":
        raise ctx.err("impairments.model: difference is lockstep only (in real time agent i would need its own "
                      "xi_hat at each neighbour's delivered sample); use model: neighbour", "impairments.model")
    return spec, {"model": spec.model, "seed": seed, "drop": default.drop, "delay": default.delay,
                  "jitter": default.jitter, "links": links_n}


# --------------------------------------------------------------------------------------------------
# entry points
# --------------------------------------------------------------------------------------------------
def parse_experiment(data: Any, *, source: str = "<dict>") -> ExperimentConfig:
    """Validate a configuration mapping (as loaded from YAML) into an :class:`ExperimentConfig`."""
    ctx = _Ctx(source)
    ctx.mapping(data, "<top>", _TOP_KEYS)
    data = copy.deepcopy(data)
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise ctx.err(f"expected a non-empty experiment name, found {name!r}", "name")
    description = data.get("description", DEFAULTS["description"])
    if not isinstance(description, str):
        raise ctx.err(f"expected a string, found {_typename(description)}", "description")
    agents_raw = data.get("agents")
    if not isinstance(agents_raw, (list, tuple)) or len(agents_raw) < 2:
        raise ctx.err(f"expected a list of at least 2 agents, found {agents_raw!r:.80}", "agents")
    parsed = [_parse_agent(ctx, a, i) for i, a in enumerate(agents_raw)]
    agents = tuple(p[0] for p in parsed)
    agent_names = [a.name for a in agents]
    dup = sorted({n for n in agent_names if agent_names.count(n) > 1})
    if dup:
        raise ctx.err(f"agent names must be unique, found duplicates {dup}", "agents")
    p = agents[0].p
    for a in agents[1:]:
        if a.p != p:
            raise ctx.err(f"every agent must have the same number of outputs p (output consensus compares y_i "
                          f"in R^p; a SISO network is p = 1): agent {agents[0].name!r} has p = {p}, this agent "
                          f"has p = {a.p}", f"agents[{a.index}].h", a.name)
    for section in ("design", "topology"):
        if section not in data:
            raise ctx.err(f"missing required section {section!r}", section)
    design, design_n = _parse_design(ctx, data["design"])
    if design.channels is not None and len(design.channels) != p:
        raise ctx.err(f"expected one entry per output channel (p = {p}), found {len(design.channels)}",
                      "design.channels")
    topology, topo_n = _parse_topology(ctx, data["topology"], agent_names)
    simulation, sim_n = _parse_simulation(ctx, data.get("simulation", {}) or {})
    runtime, run_n = _parse_runtime(ctx, data.get("runtime", {}) or {})
    raw = {"name": name, "description": description, "agents": [p[1] for p in parsed], "design": design_n,
           "topology": topo_n, "simulation": sim_n, "runtime": run_n}
    impairments = NO_IMPAIRMENT
    if data.get("impairments") is not None:     # absent: the ideal network, and raw stays as without the section
        impairments, raw["impairments"] = _parse_impairments(ctx, data["impairments"], agent_names, topology,
                                                             design, runtime)
    return ExperimentConfig(name=name, description=description, agents=agents, design=design, topology=topology,
                            simulation=simulation, runtime=runtime, source=source, raw=raw,
                            impairments=impairments)


def load_experiment(path: str | Path, *, overrides: dict | None = None) -> ExperimentConfig:
    """Load and validate an experiment YAML file.

    Parameters
    ----------
    path
        The YAML file.
    overrides
        Optional nested mapping merged over the file's content before validation (e.g.
        ``{"design": {"mu": 0.1}}``); used by sweeps.
    """
    p = Path(path)
    source = str(p)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read file: {exc.strerror or exc}", source=source) from None
    try:
        data = yamlio.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"not valid YAML: {yamlio.error_line(exc)}", source=source) from None
    if overrides:
        data = merge_overrides(data, overrides)
    return parse_experiment(data, source=source)
