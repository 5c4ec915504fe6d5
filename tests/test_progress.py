"""consensus_core.progress: lockstep flow control from sparse progress reports (no ROS).

* the stride S = max(1, W // 2) and the reporting rule (multiples of S, the last sample, a wait for a
  topology segment);
* simulated networks (random directed graphs with 2-cycles, random agent speeds, random delivery order
  of the reports, Markov segments released by the manager's rule from the reports) driven by the
  decision functions the agent node uses never deadlock and never let an agent run more than W samples
  ahead of an out-neighbour, for S in {1, W // 2, W}; S = W + 1 deadlocks (the bound of the proof is
  tight), so the simulation can see a deadlock; with observers (recorder, monitor: they take every
  agent's samples one at a time at their own speed, report by ObserverProgress and hold every agent)
  the same holds, and no agent is ever more than W samples ahead of what an observer holds (the
  history bound: a slow observer loses nothing);
* ObserverProgress: the newest complete sample over agents, reported whenever floor(k / S) grows and at
  the last sample, from samples in any order and repeated;
* ProgressBook refuses malformed, foreign, forged, stamped-wrong, impossible, repeated and out-of-order
  reports by name and counts them per sender; the CDR bytes are rosbags' bytes.
"""

from __future__ import annotations

import numpy as np
import pytest

from consensus_core import cdr, wire
from consensus_core.bag import consensus_typestore, message_types
from consensus_core.progress import (ObserverProgress, ProgressBook, held_by, observer_agent_id, progress_stride,
                                     reports_progress)


def test_stride_is_half_the_window_and_at_least_one():
    assert [progress_stride(w) for w in (1, 2, 3, 4, 5, 100, 101)] == [1, 1, 1, 2, 2, 50, 50]
    for bad in (0, -3, 2.0, True, None):
        with pytest.raises(ValueError, match="lockstep window"):
            progress_stride(bad)


def test_reporting_rule():
    got = [k for k in range(0, 24) if reports_progress(k, stride=5, last=23)]
    assert got == [0, 5, 10, 15, 20, 23]
    assert reports_progress(7, stride=5, last=23, waiting=True)
    assert held_by(9, [3, 4, 5], {3: 7, 4: 8, 5: -1}.get, window=2) == [3, 5]    # needs >= 9 + 1 - 2 = 8


# ------------------------------------------------------------------------------------------------
# a simulated lockstep network running the node's decision functions
# ------------------------------------------------------------------------------------------------
class Network:
    """Agents at samples k_i; an agent advances (the order of AgentNode._advance: segment, flow control,
    in-neighbours' sample k) only when allowed and reports progress by the node's rule. Reports and
    segments are delivered one at a time in random order; per (writer, reader) only the newest pending
    report is kept (reliable, keep last 1). As in the node, an out-neighbour that is also an in-neighbour
    is known by its states (here: its true sample, states are delivered at once), the others by their
    reports."""

    def __init__(self, adj: np.ndarray, *, window: int, stride: int, last: int, starts: list[int], rng,
                 observers: int = 0):
        n = adj.shape[0]
        self.n, self.W, self.S, self.last, self.rng = n, window, stride, last, rng
        self.inn = [list(np.flatnonzero(adj[i])) for i in range(n)]          # i receives from j
        self.out = [list(np.flatnonzero(adj[:, i])) for i in range(n)]       # j receives from i
        self.starts = [0, *starts]                  # first sample of each segment
        self.k = [0] * n
        self.reported = [-1] * n
        self.known = [{o: -1 for o in self.out[i] if o not in self.inn[i]} for i in range(n)]
        self.manager = [-1] * n
        self.released = 1
        self.held = [1] * n                         # segments each agent holds
        self.pending: dict[tuple, int] = {}         # (reader, writer) -> newest report; reader "M": the manager
        self.seg_pending: dict[int, int] = {}
        self.speed = rng.uniform(0.05, 1.0, size=n)
        self.max_lead = 0
        self.flow_holds = 0
        # observers: ("O", m) is an out-neighbour of every agent, known by its reports; it takes each agent's
        # samples in order (one per event, at its own speed) into an ObserverProgress
        self.obs = [("O", m) for m in range(observers)]
        self.taken = {o: [-1] * n for o in self.obs}
        self.tracker = {o: ObserverProgress(n, stride=stride, last=last) for o in self.obs}
        self.obs_speed = {o: float(rng.uniform(0.02, 1.0)) for o in self.obs}
        self.max_observer_lead = 0
        for i in range(n):
            self.known[i].update({o: -1 for o in self.obs})
        for i in range(n):
            self._report(i, 0)

    def _segment(self, k: int) -> int:
        return int(np.searchsorted(self.starts, k, side="right")) - 1

    def _report(self, i: int, k: int, waiting: bool = False) -> None:
        if k <= self.reported[i] or not reports_progress(k, stride=self.S, last=self.last, waiting=waiting):
            return
        self.reported[i] = k
        for j in self.inn[i]:
            if j not in self.out[i]:                # j reads i's state anyway
                self.pending[(j, i)] = k
        self.pending[("M", i)] = k

    def blocked(self, i: int) -> str | None:
        k = self.k[i]
        if k >= self.last:
            return "done"
        if self._segment(k) >= self.held[i]:
            return "segment"
        known = lambda o: self.known[i][o] if o in self.known[i] else self.k[o]  # noqa: E731
        if held_by(k, [*self.out[i], *self.obs], known, self.W):
            return "flow"
        if any(self.k[j] < k for j in self.inn[i]):
            return "data"
        return None

    def advance(self, i: int, budget: int) -> None:
        for _ in range(budget):
            why = self.blocked(i)
            if why == "segment":
                self._report(i, self.k[i], waiting=True)
            if why is not None:
                self.flow_holds += why == "flow"
                return
            self.k[i] += 1
            for o in self.out[i]:
                self.max_lead = max(self.max_lead, self.k[i] - self.k[o])
            for o in self.obs:              # samples of i published and not yet held by the observer
                self.max_observer_lead = max(self.max_observer_lead, self.k[i] - self.taken[o][i])
            self._report(i, self.k[i])
        why = self.blocked(i)                       # the node's loop checks the next sample at once
        if why == "segment":
            self._report(i, self.k[i], waiting=True)

    def deliver(self, key) -> None:
        reader, writer = key
        k = self.pending.pop(key)
        if reader == "M":
            self.manager[writer] = k
            tau = min(self.manager)                 # the manager's rule: slowest known progress
            while self.released < len(self.starts) and tau >= 0 and self.starts[self.released] <= tau:
                self.released += 1
                for a in range(self.n):
                    self.seg_pending[a] = self.released
        else:
            assert k > self.known[reader][writer]   # per writer and reader in order, newest only
            self.known[reader][writer] = k

    def take(self, o) -> None:
        """Observer o takes the next sample of one agent whose samples it does not hold yet."""
        behind = [i for i in range(self.n) if self.taken[o][i] < self.k[i]]
        i = behind[int(self.rng.integers(len(behind)))]
        self.taken[o][i] += 1
        k = self.tracker[o].receive(i, self.taken[o][i])
        if k is not None:
            for a in range(self.n):
                self.pending[(a, o)] = k

    def observers_done(self) -> bool:
        return all(min(t) >= self.last for t in self.taken.values())

    def run(self, max_events: int = 200_000) -> bool:
        """True when every agent reached the last sample (and every observer holds it); False on a deadlock."""
        for _ in range(max_events):
            if min(self.k) >= self.last and self.observers_done():
                return True
            movable = [i for i in range(self.n) if self.blocked(i) is None]
            msgs = list(self.pending)
            segs = list(self.seg_pending)
            takers = [o for o in self.obs if any(t < k for t, k in zip(self.taken[o], self.k))]
            if not (movable or msgs or segs or takers):
                return False
            weights = np.concatenate([self.speed[movable], np.full(len(msgs) + len(segs), 0.5),
                                      [self.obs_speed[o] for o in takers]])
            c = self.rng.choice(len(weights), p=weights / weights.sum())
            if c < len(movable):
                self.advance(movable[c], int(self.rng.integers(1, 4)))
            elif c < len(movable) + len(msgs):
                self.deliver(msgs[c - len(movable)])
            elif c < len(movable) + len(msgs) + len(segs):
                a = segs[c - len(movable) - len(msgs)]
                self.held[a] = self.seg_pending.pop(a)
                self.advance(a, 1)
            else:
                self.take(takers[c - len(movable) - len(msgs) - len(segs)])
        raise AssertionError("no end within the event budget")


def random_graph(rng, n: int) -> np.ndarray:
    """Random directed graphs: with 2-cycles and rings (every agent reads and is read), or chains with
    forward chords (a leader whose followers lag: there only flow control bounds the lead)."""
    adj = (rng.random((n, n)) < 0.35).astype(float)
    if rng.random() < 0.4:
        for i in range(n):
            adj[(i + 1) % n, i] = 1.0               # a ring
    else:
        adj = np.tril(adj, -1)                      # i receives from j < i only: a DAG ...
        for i in range(1, n):
            adj[i, i - 1] = 1.0                     # ... along the chain 0 -> 1 -> ... -> n-1
    np.fill_diagonal(adj, 0.0)
    return adj


@pytest.mark.parametrize("window", [1, 2, 3, 5, 8])
def test_no_deadlock_and_the_window_holds_for_every_stride_up_to_w(window):
    rng = np.random.default_rng(window)
    for stride in sorted({1, max(1, window // 2), window}):
        holds = 0
        for trial in range(6):
            n = int(rng.integers(2, 7))
            last = int(rng.integers(2 * window + 10, 2 * window + 40))
            starts = sorted(set(int(s) for s in rng.integers(1, last, size=int(rng.integers(0, 4)))))
            net = Network(random_graph(rng, n), window=window, stride=stride, last=last, starts=starts, rng=rng)
            assert net.run(), (window, stride, trial, net.k, net.reported)
            assert net.max_lead <= window, (window, stride, trial)
            assert net.released == len(net.starts)
            holds += net.flow_holds
        assert holds > 0, (window, stride)          # the window did bind: the property was exercised


@pytest.mark.parametrize("window", [1, 2, 5, 8])
def test_observers_in_the_window_lose_nothing_and_do_not_deadlock(window):
    rng = np.random.default_rng(100 + window)
    for stride in sorted({1, max(1, window // 2), window}):
        for trial in range(5):
            n = int(rng.integers(2, 6))
            last = int(rng.integers(2 * window + 10, 2 * window + 40))
            starts = sorted(set(int(s) for s in rng.integers(1, last, size=int(rng.integers(0, 3)))))
            net = Network(random_graph(rng, n), window=window, stride=stride, last=last, starts=starts, rng=rng,
                          observers=int(rng.integers(1, 3)))
            assert net.run(), (window, stride, trial, net.k, net.taken)
            assert net.max_lead <= window, (window, stride, trial)
            # never more than W samples of an agent on their way to an observer: the state history (depth >
            # W) holds them all, whatever the observer's speed
            assert 0 < net.max_observer_lead <= window, (window, stride, trial, net.max_observer_lead)
            assert all(t.complete == last and t.reported == last for t in net.tracker.values())


def test_a_stalled_observer_holds_every_agent_at_the_window():
    # an observer that takes nothing (known progress -1): sample k + 1 needs -1 >= k + 1 - W, so every agent
    # publishes samples 0..W - 1 (W samples, which the history holds) and waits there, held by the observer
    adj = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    net = Network(adj, window=4, stride=2, last=50, starts=[], rng=np.random.default_rng(1), observers=1)
    net.obs_speed[net.obs[0]] = 0.0
    net.take = lambda o: None                       # stalled: never takes a sample
    for _ in range(2000):
        movable = [i for i in range(3) if net.blocked(i) is None]
        if not movable and not net.pending:
            break
        if movable:
            net.advance(movable[0], 3)
        else:
            net.deliver(next(iter(net.pending)))
    assert net.k == [3, 3, 3] and [net.blocked(i) for i in range(3)] == ["flow"] * 3


def test_observer_progress_reports_the_complete_prefix():
    t = ObserverProgress(3, stride=5, last=23)
    got = []
    order = [(i, k) for k in range(24) for i in range(3)]
    rng = np.random.default_rng(7)
    rng.shuffle(order)                              # any order, with repeats
    seen: set[tuple[int, int]] = set()
    for i, k in [*order, *order[:10]]:
        r = t.receive(i, k)
        seen.add((i, k))
        if r is not None:
            got.append(r)
        prefix = [next(kk for kk in range(25) if (a, kk) not in seen) - 1 for a in range(3)]   # 0..prefix held
        assert t.complete == min(prefix)
    assert got == sorted(set(got)) and got[-1] == 23
    # every report is a new multiple-of-S band or the last sample, and no band is skipped unreported
    assert all(b // 5 > a // 5 or b == 23 for a, b in zip(got, got[1:]))
    assert [g // 5 for g in got if g < 23] == sorted(set(g // 5 for g in got if g < 23))
    t2 = ObserverProgress(2, stride=5, last=23)
    assert [t2.receive(0, 0), t2.receive(1, 0)] == [None, 0]          # sample 0 of every agent: report 0
    assert [t2.receive(1, k) for k in range(1, 12)] == [None] * 11    # one agent alone completes nothing
    # agent 0 catches up: complete 1..11, reported in bands of S = 5
    assert [t2.receive(0, k) for k in range(1, 12)] == [None] * 4 + [5] + [None] * 4 + [10, None]
    assert (t2.complete, t2.reported) == (11, 10)
    assert t2.receive(0, 99) is None and t2.holds(0) == 11             # beyond the run: ignored
    assert observer_agent_id(5) == 5


def test_a_stride_beyond_the_window_deadlocks():
    # a ring of three (each reads the one before it; its out-neighbour is known by reports only), W = 2,
    # S = 3: every agent reaches k = 2 knowing only its out-neighbour's report 0, and sample 3 needs
    # >= 3 - 2 = 1; the next report would be 3
    adj = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    rng = np.random.default_rng(0)
    net = Network(adj, window=2, stride=3, last=20, starts=[], rng=rng)
    assert not net.run()
    assert net.k == [2, 2, 2] and net.reported == [0, 0, 0]
    assert [net.blocked(i) for i in range(3)] == ["flow", "flow", "flow"]
    ok = Network(adj, window=2, stride=2, last=20, starts=[], rng=rng)
    assert ok.run()


def test_switching_waits_report_the_segment_start():
    # with a stride longer than the run, only the waits (and sample 0, the last) tell the manager where
    # the agents are: each segment is released exactly when every agent waits at its first sample
    adj = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    net = Network(adj, window=50, stride=50, last=30, starts=[7, 19], rng=np.random.default_rng(3))
    assert net.run() and net.released == 3
    assert net.reported == [30, 30, 30]


# ------------------------------------------------------------------------------------------------
# the book: what a receiver refuses
# ------------------------------------------------------------------------------------------------
H = 0.01
NAMES = ["agent1", "agent2", "agent3"]


def report(j: int = 1, k: int = 4, **kw) -> bytes:
    fields = dict(agent_id=j, name=NAMES[j], sample=k, stamp_ns=wire.progress_stamp_ns(k, H), run_id=7)
    fields.update(kw)
    return cdr.encode_progress(wire.ProgressSample(**fields))


def test_book_refuses_by_name_and_counts_per_sender():
    book = ProgressBook(NAMES, [1, 2], run_id=7, h=H, last=50)
    assert book.newest(1) == -1 and book.slowest() == -1
    good = report(1, 4)
    cases = [
        (good[:-9], "malformed"),                                   # truncated
        (good + bytes(8), "malformed"),                             # oversized
        (b"\x00\x01\x00\x00" + b"\xff" * 40, "malformed"),         # garbled
        (b"", "malformed"),
        (report(1, 4, run_id=8), "foreign_run"),
        (report(1, 4, agent_id=2), "sender"),
        (report(1, 4, name="agent3"), "sender"),
        (report(1, 4, stamp_ns=wire.progress_stamp_ns(5, H)), "stamp"),
        (report(1, 51), "ahead"),
        (report(1, 2**64 - 1, stamp_ns=0), "ahead"),
    ]
    for raw, reason in cases:
        problem = book.receive(1, raw)
        assert problem is not None and problem[0] == reason, (raw, problem)
        assert problem[0] in wire.PROGRESS_REJECT_REASONS
    assert book.newest(1) == -1                                     # nothing counted as progress
    assert book.receive(1, good) is None and book.newest(1) == 4
    assert book.receive(1, good)[0] == "duplicate"
    assert book.receive(1, report(1, 3))[0] == "stale"
    assert book.receive(2, report(2, 6)) is None
    assert book.slowest() == 4
    assert book.rejected(prefix="progress_") == {"agent2": {
        "progress_ahead": 2, "progress_duplicate": 1, "progress_foreign_run": 1, "progress_malformed": 4,
        "progress_sender": 2, "progress_stale": 1, "progress_stamp": 1}}


def test_progress_bytes_are_rosbags_bytes_and_decode_back():
    store = consensus_typestore()
    types = message_types(store)
    rng = np.random.default_rng(5)
    for i in range(40):
        name = "".join(rng.choice(list("ab_01"), size=i % 9)) + ("é" if i % 5 == 2 else "")
        s = wire.ProgressSample(agent_id=int(rng.integers(0, 2**32)), name=name, sample=int(rng.integers(0, 2**63)),
                                stamp_ns=int(rng.integers(0, 2**40)), run_id=int(rng.integers(0, 2**63)))
        raw = cdr.encode_progress(s)
        msg = wire.encode_progress(types, s)
        assert raw == bytes(store.serialize_cdr(msg, wire.AGENT_PROGRESS)), i
        assert cdr.decode_progress(raw) == s
        assert wire.decode_progress(store.deserialize_cdr(raw, wire.AGENT_PROGRESS)) == s
        big = bytes(store.serialize_cdr(msg, wire.AGENT_PROGRESS, little_endian=False))
        assert cdr.decode_progress(big) == s
