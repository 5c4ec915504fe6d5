"""A network of N agents built from a base experiment's agent types: :func:`scaled_config`.

The benchmark's scaling cases and the process-layout tests use it: the agents of ``base`` (the paper's
five types in ``configs/paper_fixed.yaml``) repeated to N, on a ring with chords. The result is a raw
experiment mapping, validated like a file by :func:`consensus_core.config.parse_experiment`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["scaled_config"]


def scaled_config(n: int, *, T: float, base: Mapping[str, Any]) -> dict:
    """N agents: ``base``'s agent types repeated; graph = ring i <- i-1 plus (N > 4) chord i <- i-3.

    Parameters
    ----------
    n
        Number of agents (named ``agent1`` .. ``agentN``).
    T
        Horizon [s] (h = 0.01 s, 4 substeps, seed 0).
    base
        A raw experiment mapping (a loaded YAML file): its ``agents`` are the types, its ``design`` is kept.
        The initial states are drawn uniformly from [-1, 1] with seed ``n`` (rounded to 3 decimals).
    """
    types = base["agents"]
    rng = np.random.default_rng(n)
    agents = []
    for i in range(n):
        a = dict(types[i % len(types)])
        a["name"] = f"agent{i + 1}"
        a["x0"] = [float(v) for v in np.round(rng.uniform(-1.0, 1.0, 3), 3)]
        agents.append(a)
    edges = []
    for i in range(n):
        edges.append([f"agent{i + 1}", f"agent{(i - 1) % n + 1}", 1.0])
        if n > 4:
            edges.append([f"agent{i + 1}", f"agent{(i - 3) % n + 1}", 0.5])
    return {"name": f"scale_{n}", "agents": agents, "design": base["design"],
            "topology": {"graphs": [{"name": "ring_chords", "edges": edges}]},
            "simulation": {"T": T, "h": 0.01, "substeps": 4, "seed": 0}}
