"""Builders of our three message types as rosbags message objects (no rclpy).

They fill the fields exactly as ``consensus_interfaces/msg/*.msg`` documents them, so bags written
from simulations (see :mod:`consensus_core.bag.export`) look like bags recorded from the nodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from rosbags.typesys.store import Typestore

from ..errors import BagError
from .typestore import AGENT_STATE, EXPERIMENT, TOPOLOGY

__all__ = ["time_msg", "header_msg", "agent_state_message", "topology_message", "experiment_message"]


def time_msg(store: Typestore, ns: int) -> Any:
    """``builtin_interfaces/msg/Time`` for ``ns`` nanoseconds (>= 0)."""
    ns = int(ns)
    if ns < 0:
        raise BagError(f"time stamp: expected >= 0 ns, found {ns}")
    return store.types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header_msg(store: Typestore, stamp_ns: int, frame_id: str) -> Any:
    return store.types["std_msgs/msg/Header"](stamp=time_msg(store, stamp_ns), frame_id=frame_id)


def _f64(values: Any) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64).ravel())


def agent_state_message(
    store: Typestore,
    *,
    agent_id: int,
    name: str,
    sample: int,
    t: float,
    xi_hat: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    v: Sequence[float] | np.ndarray,
    u: Sequence[float] | np.ndarray,
    x: Sequence[float] | np.ndarray,
    phi: Sequence[float] | np.ndarray = (),
    topology_segment: int = 0,
    neighbor_ids: Sequence[int] | np.ndarray = (),
    neighbor_age: Sequence[float] | np.ndarray | None = None,
) -> Any:
    """``AgentState`` of agent ``agent_id`` at sample k; ``header.stamp`` = t_k rounded to ns.

    ``neighbor_age`` defaults to zeros (lockstep), one per neighbour.
    """
    ids = np.asarray(neighbor_ids, dtype=np.uint32).ravel()
    ages = np.zeros(ids.size) if neighbor_age is None else _f64(neighbor_age)
    if ages.size != ids.size:
        raise BagError(f"agent {name!r} sample {sample}: neighbor_age has {ages.size} entries, neighbor_ids {ids.size}")
    return store.types[AGENT_STATE](
        header=header_msg(store, round(float(t) * 1e9), name),
        agent_id=int(agent_id),
        sample=int(sample),
        t=float(t),
        xi_hat=_f64(xi_hat),
        y=_f64(y),
        v=_f64(v),
        u=_f64(u),
        x=_f64(x),
        phi=_f64(phi),
        topology_segment=int(topology_segment),
        neighbor_ids=ids,
        neighbor_age=ages,
    )


def topology_message(
    store: Typestore,
    *,
    segment: int,
    mode: int,
    graph_name: str,
    adjacency: np.ndarray,
    valid_from: float,
    valid_until: float = float("inf"),
    stamp_ns: int = 0,
) -> Any:
    """``Topology`` for one segment; ``adjacency`` is (N, N), sent row-major."""
    adj = np.asarray(adjacency, dtype=np.float64)
    if adj.ndim != 2 or adj.shape[0] != adj.shape[1]:
        raise BagError(f"topology segment {segment}: expected a square adjacency matrix, found shape {adj.shape}")
    return store.types[TOPOLOGY](
        header=header_msg(store, stamp_ns, ""),
        segment=int(segment),
        mode=int(mode),
        graph_name=str(graph_name),
        num_agents=int(adj.shape[0]),
        adjacency=np.ascontiguousarray(adj.ravel()),
        valid_from=float(valid_from),
        valid_until=float(valid_until),
    )


def experiment_message(store: Typestore, *, name: str, config_yaml: str, design_yaml: str, stamp_ns: int = 0) -> Any:
    """``Experiment`` description."""
    return store.types[EXPERIMENT](
        header=header_msg(store, stamp_ns, ""), name=str(name), config_yaml=config_yaml, design_yaml=design_yaml
    )
