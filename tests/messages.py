"""Test shorthands for building our messages with rosbags classes.

Topology and Experiment go through the wire contract's encoders (:mod:`consensus_core.wire`: the ones
the nodes and the bag exporter use). AgentState, AgentExchange and AgentProgress have one codec,
:mod:`consensus_core.cdr` (bytes); the message objects built and read here field by field
(:func:`state_message`, :func:`state_of` and the exchange and progress pairs) are the tests'
independent reference for it: rosbags serializes and deserializes them, and the bytes must match.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from consensus_core import wire
from consensus_core.bag import message_types


def _time(types: wire.MessageTypes, ns: int) -> Any:
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return types.Time(sec=sec, nanosec=nanosec)


def _f64(values: Any) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64).ravel())


def state_message(types: wire.MessageTypes, s: wire.StateSample) -> Any:
    """The ``AgentState`` message object of ``s`` (stamp t_k rounded to ns, frame_id the agent's name)."""
    return types.AgentState(
        header=types.Header(stamp=_time(types, round(float(s.t) * 1e9)), frame_id=s.name),
        agent_id=int(s.agent_id), sample=int(s.sample), t=float(s.t),
        xi_hat=_f64(s.xi_hat), y=_f64(s.y), v=_f64(s.v), u=_f64(s.u), x=_f64(s.x), phi=_f64(s.phi),
        topology_segment=int(s.topology_segment), neighbor_ids=types.uint32_array(s.neighbor_ids),
        neighbor_age=_f64(s.neighbor_age), theta=_f64(s.theta), run_id=int(s.run_id))


def state_of(msg: Any) -> wire.StateSample:
    """An ``AgentState`` message object as a :class:`~consensus_core.wire.StateSample`."""
    return wire.StateSample(
        agent_id=int(msg.agent_id), name=str(msg.header.frame_id), sample=int(msg.sample), t=float(msg.t),
        xi_hat=np.asarray(msg.xi_hat, dtype=np.float64), y=np.asarray(msg.y, dtype=np.float64),
        v=np.asarray(msg.v, dtype=np.float64), u=np.asarray(msg.u, dtype=np.float64),
        x=np.asarray(msg.x, dtype=np.float64), phi=np.asarray(msg.phi, dtype=np.float64),
        topology_segment=int(msg.topology_segment), neighbor_ids=tuple(int(j) for j in msg.neighbor_ids),
        neighbor_age=tuple(float(a) for a in msg.neighbor_age), theta=np.asarray(msg.theta, dtype=np.float64),
        run_id=wire.run_id_of(msg))


def exchange_message(types: wire.MessageTypes, s: wire.ExchangeSample) -> Any:
    """The ``AgentExchange`` message object of ``s``."""
    return types.AgentExchange(
        header=types.Header(stamp=_time(types, round(float(s.t) * 1e9)), frame_id=s.name),
        agent_id=int(s.agent_id), sample=int(s.sample), t=float(s.t), theta=_f64(s.theta), v=_f64(s.v),
        run_id=int(s.run_id))


def exchange_of(msg: Any) -> wire.ExchangeSample:
    """An ``AgentExchange`` message object as an :class:`~consensus_core.wire.ExchangeSample`."""
    return wire.ExchangeSample(agent_id=int(msg.agent_id), name=str(msg.header.frame_id), sample=int(msg.sample),
                               t=float(msg.t), theta=np.asarray(msg.theta, dtype=np.float64),
                               v=np.asarray(msg.v, dtype=np.float64), run_id=wire.run_id_of(msg))


def progress_message(types: wire.MessageTypes, s: wire.ProgressSample) -> Any:
    """The ``AgentProgress`` message object of ``s``."""
    return types.AgentProgress(header=types.Header(stamp=_time(types, s.stamp_ns), frame_id=s.name),
                               agent_id=int(s.agent_id), sample=int(s.sample), run_id=int(s.run_id))


def progress_of(msg: Any) -> wire.ProgressSample:
    """An ``AgentProgress`` message object as a :class:`~consensus_core.wire.ProgressSample`."""
    return wire.ProgressSample(agent_id=int(msg.agent_id), name=str(msg.header.frame_id), sample=int(msg.sample),
                               stamp_ns=wire.stamp_ns(msg.header.stamp), run_id=wire.run_id_of(msg))


def agent_state_message(store, *, neighbor_ids=(), neighbor_age=None, phi=(), topology_segment=0, **fields):
    """``AgentState`` (rosbags) of ``fields`` (agent_id, name, sample, t, xi_hat, y, v, u, x); neighbor_age
    defaults to zeros (lockstep)."""
    ids = tuple(int(j) for j in np.asarray(neighbor_ids).ravel())
    ages = np.zeros(len(ids)) if neighbor_age is None else neighbor_age
    return state_message(message_types(store), wire.StateSample(
        phi=phi, topology_segment=topology_segment, neighbor_ids=ids, neighbor_age=ages, **fields))


def topology_message(store, *, segment, mode, graph_name, adjacency, valid_from, valid_until=math.inf, stamp_ns=0):
    """``Topology`` (rosbags) of one segment."""
    return wire.encode_topology(message_types(store), wire.TopologySegment(
        index=segment, mode=mode, graph_name=graph_name, adjacency=np.asarray(adjacency), valid_from=valid_from,
        valid_until=valid_until, stamp_ns=stamp_ns))


def experiment_message(store, *, name, config_yaml, design_yaml, stamp_ns=0):
    """``Experiment`` (rosbags)."""
    return wire.encode_experiment(message_types(store), wire.ExperimentInfo(name, config_yaml, design_yaml, stamp_ns))
