"""Reusable test models: the paper's agents and small experiment configurations.

Like ``sympy.physics.mechanics.models``: factories shared by the tests, each returning plain data (the
dicts :func:`consensus_core.config.parse_experiment` takes), so a test states only what it changes.
The paper's agents are typed here from Section V of the paper, independently of ``configs/*.yaml``
(``test_config`` checks that the shipped files agree with them).

Every factory returns a fresh deep copy; a test may mutate the result freely.
"""

from __future__ import annotations

import copy
from typing import Any

from consensus_core.config import AgentSpec, parse_experiment

__all__ = [
    "PAPER_AGENTS",
    "PAPER_FIXED_EDGES",
    "PAPER_SWITCHING_GRAPHS",
    "PAPER_GENERATOR",
    "PAPER_DESIGN",
    "agent",
    "double_integrator",
    "paper_agents",
    "paper_config",
    "paper_switching_config",
    "two_agent_config",
    "ring_edges",
    "agent_spec",
    "merge",
]

# Section V: f_i, g_i, h_i of the five agents (states x_{i,1..3} are called x1, x2, x3).
# The paper gives no initial states; these are ours (same as configs/paper_*.yaml).
PAPER_AGENTS: tuple[dict[str, Any], ...] = (
    {"name": "agent1", "states": ["x1", "x2", "x3"], "f": ["-x1 - x1**5 + x2", "x3", "0"],
     "g": ["0", "0", "1"], "h": "x2", "x0": [0.5, 1.0, 0.0]},
    {"name": "agent2", "states": ["x1", "x2", "x3"], "f": ["-x1 - x1**3 + x2", "x3", "0"],
     "g": ["0", "0", "1"], "h": "x2", "x0": [-0.3, -0.8, 0.2]},
    {"name": "agent3", "states": ["x1", "x2", "x3"], "f": ["x1*x2 + x1*x3", "x2**2 + x3", "x1 + x2*x3"],
     "g": ["1", "0", "0"], "h": "x2", "x0": [0.2, 0.4, -0.1]},
    {"name": "agent4", "states": ["x1", "x2", "x3"], "f": ["-4*x1 - x1**3 + x2", "x3", "0"],
     "g": ["0", "0", "1"], "h": "x2", "x0": [0.0, 1.6, -0.5]},
    {"name": "agent5", "states": ["x1", "x2", "x3"], "f": ["-2*x1 - x1**5 + x2", "x3", "0"],
     "g": ["0", "0", "1"], "h": "x2", "x0": [0.4, -1.2, 0.3]},
)

# The fixed directed graph of configs/paper_fixed.yaml ([receiver, sender, weight]); Laplacian
# eigenvalues {0, 1.5, 2, 2.5, 3}, left null vector w = [0.75, 0.25, 0, 0, 0].
PAPER_FIXED_EDGES: tuple[list, ...] = (
    ["agent1", "agent2", 0.5],
    ["agent2", "agent1", 1.5],
    ["agent3", "agent1", 2.0],
    ["agent3", "agent2", 1.0],
    ["agent4", "agent3", 1.5],
    ["agent4", "agent5", 0.5],
    ["agent5", "agent2", 1.5],
    ["agent5", "agent4", 0.5],
)

# The two switched graphs of configs/paper_switching.yaml; their union is the directed ring 1->2->...->5->1.
PAPER_SWITCHING_GRAPHS: tuple[dict, ...] = (
    {"name": "G1", "edges": [["agent2", "agent1", 1.0], ["agent3", "agent2", 1.0]]},
    {"name": "G2", "edges": [["agent4", "agent3", 1.0], ["agent5", "agent4", 1.0], ["agent1", "agent5", 1.0]]},
)

# Section V.B: Q = [[-1, 1], [1, -1]], pi = [1/2, 1/2].
PAPER_GENERATOR: list[list[float]] = [[-1.0, 1.0], [1.0, -1.0]]

#: design of Section V: s^3 + 3 s^2 + 2 s (b_2 = 2, b_3 = 3), mu = q1 = r_hat = 1, rank-1 gain.
PAPER_DESIGN: dict[str, Any] = {"b": [2.0, 3.0], "mu": 1.0, "q1": 1.0, "r_hat": 1.0, "gain": "rank1"}


def merge(base: dict, over: dict) -> dict:
    """Deep merge: nested dicts are merged key by key, anything else in ``over`` replaces."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def agent(name: str, states: list[str], f: list, g: list, h: Any, x0: list[float], **extra: Any) -> dict:
    """One agent's configuration entry (``extra``: ``params``, ``phi0``)."""
    return {"name": name, "states": list(states), "f": list(f), "g": list(g), "h": h, "x0": list(x0), **extra}


def double_integrator(name: str, x0: tuple[float, float] = (0.0, 0.0)) -> dict:
    """x1' = x2, x2' = u, y = x1: relative degree 2, alpha = 0, beta = 1, no internal dynamics."""
    return agent(name, ["x1", "x2"], ["x2", "0"], ["0", "1"], "x1", list(x0))


def paper_agents() -> list[dict]:
    """The five agents of Section V (fresh copies)."""
    return copy.deepcopy(list(PAPER_AGENTS))


def _config(name: str, agents: list[dict], topology: dict, overrides: dict) -> dict:
    base = {
        "name": name,
        "agents": agents,
        "design": copy.deepcopy(PAPER_DESIGN),
        "topology": topology,
        "simulation": {"T": 20.0, "h": 0.01, "substeps": 4, "seed": 0},
    }
    return merge(base, overrides)


def paper_config(**overrides: Any) -> dict:
    """Section V.A on the fixed graph ``PAPER_FIXED_EDGES``; ``overrides`` are deep-merged per section,
    e.g. ``paper_config(design={"mu": 0.1})``."""
    topology = {"graphs": [{"name": "G", "edges": [list(e) for e in PAPER_FIXED_EDGES]}]}
    return _config("paper_fixed", paper_agents(), topology, overrides)


def paper_switching_config(**overrides: Any) -> dict:
    """Section V.B: the five agents switching between G1 and G2 with the paper's generator."""
    topology = {"graphs": copy.deepcopy(list(PAPER_SWITCHING_GRAPHS)), "generator": copy.deepcopy(PAPER_GENERATOR),
                "initial_mode": 0}
    return _config("paper_switching", paper_agents(), topology, overrides)


def two_agent_config(first: dict | None = None, second: dict | None = None, *, weights: tuple[float, float] = (1.0, 1.0),
                     **overrides: Any) -> dict:
    """Two agents that listen to each other (a_01 = weights[0], a_10 = weights[1]).

    Defaults: two double integrators (r = 2), b = (1,) (poles 0, -1), rank-1 gain.
    """
    a = copy.deepcopy(first) if first is not None else double_integrator("a", (1.0, 0.0))
    b = copy.deepcopy(second) if second is not None else double_integrator("b", (-1.0, 0.0))
    topology = {"graphs": [{"name": "G", "edges": [[a["name"], b["name"], weights[0]],
                                                   [b["name"], a["name"], weights[1]]]}]}
    base_over = {"design": {"b": [1.0]}}
    return _config("two_agents", [a, b], topology, merge(base_over, overrides))


def ring_edges(names: list[str], weight: float = 1.0) -> list[list]:
    """Directed ring: names[k] receives from names[k-1] (mod N)."""
    return [[names[k], names[k - 1], weight] for k in range(len(names))]


def agent_spec(entry: dict) -> AgentSpec:
    """The validated :class:`AgentSpec` of one agent entry (parsed inside a two-agent configuration;
    nothing is linearized, so entries that cannot be linearized still parse)."""
    cfg = parse_experiment(two_agent_config(entry, double_integrator("other" if entry["name"] != "other" else "peer")))
    return cfg.agents[0]
