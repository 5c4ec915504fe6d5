"""consensus_core.receiver: the receive path the links, the monitor and the progress book share (no ROS).

Bytes that the codec refuses are ``malformed``, the check's reason comes next, then the reader's order
(``duplicate`` / ``stale`` by :func:`newer`); each refusal is counted once per (sender, reason) and an
accepted message is returned decoded, unchanged.
"""

from __future__ import annotations

import numpy as np

from consensus_core import cdr, wire
from consensus_core.receiver import Receiver, newer

H = 0.01
NAMES = ("a", "b")


def state(j: int = 1, k: int = 3, **kw) -> bytes:
    fields = dict(agent_id=j, name=NAMES[j], sample=k, t=k * H, xi_hat=[1.0, 2.0], y=[0.5], v=[0.0], u=[], x=[],
                  phi=[], run_id=7)
    fields.update(kw)
    return cdr.encode_state(wire.StateSample(**fields))


def check(msg: wire.StateSample, j: int):
    return wire.check_state(msg, j, NAMES[j], 2, run_id=7, h=H, last=10)


def test_newer_names_duplicate_and_stale():
    assert newer(5, 4) is None and newer(0, -1) is None
    assert newer(4, 4) == ("duplicate", "sample 4 received twice")
    assert newer(3, 4) == ("stale", "sample 3 older than the newest received, 4 (out of order)")
    assert newer(4, 4, what="progress", seen="reported") == ("duplicate", "progress 4 reported twice")


def test_each_step_refuses_by_its_reason_and_counts_per_sender():
    rx = Receiver(cdr.STATE, NAMES, check)
    newest = {0: -1, 1: -1}

    def order(msg):
        return newer(int(msg.sample), newest[msg.agent_id])

    good = state()
    cases = [(good[:-9], "malformed"), (b"", "malformed"), (state(run_id=8), "foreign_run"),
             (state(agent_id=0), "sender"), (state(xi_hat=[1.0]), "length"), (state(xi_hat=[np.nan, 0.0]), "non_finite"),
             (state(t=0.5), "stamp"), (state(k=11, t=11 * H), "ahead")]
    for raw, reason in cases:
        msg, problem = rx.take(1, raw, order)
        assert msg is None and problem[0] == reason and reason in wire.REJECT_REASONS, (reason, problem)
    msg, problem = rx.take(1, good, order)
    assert problem is None and msg.sample == 3 and np.array_equal(msg.xi_hat, [1.0, 2.0])
    newest[1] = msg.sample
    assert rx.take(1, good, order)[1][0] == "duplicate"
    assert rx.take(1, state(k=2), order)[1][0] == "stale"
    rx.count(0, "clamped")                     # a refusal the reader decides itself
    assert rx.total(1) == len(cases) + 2 and rx.total(0) == 1
    assert rx.rejected() == {"a": {"clamped": 1}, "b": {
        "ahead": 1, "duplicate": 1, "foreign_run": 1, "length": 1, "malformed": 2, "non_finite": 1, "sender": 1,
        "stale": 1, "stamp": 1}}
    assert rx.rejected(prefix="x_")["a"] == {"x_clamped": 1}


def test_check_alone_counts_nothing():
    rx = Receiver(cdr.STATE, NAMES, check)
    msg = cdr.decode_state(state(run_id=8))
    assert rx.check(1, msg)[0] == "foreign_run"
    assert rx.check(1, cdr.decode_state(state()), lambda m: ("duplicate", "")) == ("duplicate", "")
    assert rx.dropped == {} and rx.rejected() == {}
