"""consensus_core.wire.check_state / decode_topology: what a receiver refuses, and why.

Synthetic messages (rosbags classes, their CDR bytes read by consensus_core.cdr as the nodes read them; no ROS): each reason of
``wire.REJECT_REASONS`` that check_state decides is produced by exactly the message that should cause it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from consensus_core import cdr, wire
from consensus_core.bag import consensus_typestore

from messages import agent_state_message, topology_message  # noqa: E402 (tests/)

H = 0.01


@pytest.fixture(scope="module")
def store():
    return consensus_typestore()


def state(store, **kw):
    fields = dict(agent_id=1, name="b", sample=5, t=5 * H, xi_hat=np.zeros(3), y=[0.0], v=[0.0], u=[0.0],
                  x=np.zeros(3), run_id=42)
    fields.update(kw)
    return agent_state_message(store, **fields)


def decoded(store, msg) -> wire.StateSample:
    """What a receiver checks: the message's CDR bytes (rosbags) decoded by consensus_core.cdr."""
    return cdr.decode_state(bytes(store.serialize_cdr(msg, wire.AGENT_STATE)))


def check(store, msg, **kw):
    return wire.check_state(decoded(store, msg), 1, "b", 3, run_id=42, h=H, last=100, **kw)


@pytest.mark.parametrize("fields, reason", [
    ({}, None),
    ({"run_id": 43}, "foreign_run"),
    ({"agent_id": 2}, "sender"),
    ({"name": "c"}, "sender"),
    ({"xi_hat": np.zeros(2)}, "length"),
    ({"xi_hat": [0.0, math.inf, 0.0]}, "non_finite"),
    ({"sample": 10**9, "t": 10**9 * H}, "ahead"),
    ({"t": 5 * H + 1.0}, "stamp"),
    ({"sample": 6}, "stamp"),
])
def test_check_state_reasons(store, fields, reason):
    problem = check(store, state(store, **fields))
    assert (problem[0] if problem else None) == reason
    if reason is not None:
        assert reason in wire.REJECT_REASONS


def test_foreign_run_is_decided_first(store):
    # another run's message is "foreign", whatever else is wrong with it (its agents may differ)
    assert check(store, state(store, run_id=7, agent_id=9, xi_hat=np.zeros(1)))[0] == "foreign_run"
    # without a run id to compare with (a bag of unknown origin) the run is not checked
    assert wire.check_state(decoded(store, state(store, run_id=7)), 1, "b", 3) is None


def test_run_id_round_trips_and_defaults_to_zero(store):
    assert decoded(store, state(store, run_id=2**64 - 1)).run_id == 2**64 - 1

    class Old:                      # a message of the definition before run_id existed
        pass
    assert wire.run_id_of(Old()) == 0
    assert 1 <= wire.new_run_id() < 2**63


def test_topology_of_another_run_is_refused(store):
    adj = np.array([[0.0, 1.0], [1.0, 0.0]])
    msg = topology_message(store, segment=0, mode=0, graph_name="G", adjacency=adj, valid_from=0.0)
    msg.run_id = 5
    seg, problem = wire.decode_topology(msg, run_id=5)
    assert problem is None and seg.run_id == 5
    seg, problem = wire.decode_topology(msg, run_id=6)
    assert seg is None and problem.startswith("foreign run: run_id 5, this run is 6")
