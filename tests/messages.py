"""Test shorthands for building our three messages with rosbags classes, through the wire contract
(:mod:`consensus_core.wire`): the same encoders the nodes and the bag exporter use."""

from __future__ import annotations

import math

import numpy as np

from consensus_core import wire
from consensus_core.bag import message_types


def agent_state_message(store, *, neighbor_ids=(), neighbor_age=None, phi=(), topology_segment=0, **fields):
    """``AgentState`` (rosbags) of ``fields`` (agent_id, name, sample, t, xi_hat, y, v, u, x); neighbor_age
    defaults to zeros (lockstep)."""
    ids = tuple(int(j) for j in np.asarray(neighbor_ids).ravel())
    ages = np.zeros(len(ids)) if neighbor_age is None else neighbor_age
    return wire.encode_state(message_types(store), wire.StateSample(
        phi=phi, topology_segment=topology_segment, neighbor_ids=ids, neighbor_age=ages, **fields))


def topology_message(store, *, segment, mode, graph_name, adjacency, valid_from, valid_until=math.inf, stamp_ns=0):
    """``Topology`` (rosbags) of one segment."""
    return wire.encode_topology(message_types(store), wire.TopologySegment(
        index=segment, mode=mode, graph_name=graph_name, adjacency=np.asarray(adjacency), valid_from=valid_from,
        valid_until=valid_until, stamp_ns=stamp_ns))


def experiment_message(store, *, name, config_yaml, design_yaml, stamp_ns=0):
    """``Experiment`` (rosbags)."""
    return wire.encode_experiment(message_types(store), wire.ExperimentInfo(name, config_yaml, design_yaml, stamp_ns))
