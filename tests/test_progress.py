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
* forged progress: with the states travelling as messages (per writer and reader in order, held by
  consensus_core.holding), one forged report of the last sample for two agents (and for the observers)
  delivered to every reader does not deadlock the network and loses no sample; clamped
  (progress.reachable) it lets an agent run at most 2 W + 1 samples ahead of an out-neighbour and holds
  at most W + 1 samples at a receiver; unclamped, with a hold as deep as the run, every sample still
  arrives; the old rule (refuse a sample beyond the window) loses samples and deadlocks;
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
from consensus_core.holding import SampleHold
from consensus_core.progress import (ObserverProgress, ProgressBook, held_by, observer_agent_id, progress_stride,
                                     reachable, reports_progress)

from messages import progress_message, progress_of  # noqa: E402 (tests/)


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
    """Agents at samples k_i; an agent advances (the order of LockstepScheduler.next: segment, flow control,
    in-neighbours' sample k) only when allowed and reports progress by the node's rule. Reports and
    segments are delivered one at a time in random order; per (writer, reader) only the newest pending
    report is kept (reliable, keep last 1). As in the node, an out-neighbour that is also an in-neighbour
    is known by its states (here: its true sample, states are delivered at once), the others by their
    reports.

    With ``hold`` (a depth) or ``refuse_ahead`` the states travel as messages too: per (writer, reader)
    in order, one delivery per event; a reader takes each into a :class:`SampleHold` with the node's
    limit (its sample + W) and knows a 2-cycle partner by the admitted prefix. ``refuse_ahead`` is the
    old rule (a sample beyond the limit is refused): a refused or ``beyond_depth`` sample is lost."""

    def __init__(self, adj: np.ndarray, *, window: int, stride: int, last: int, starts: list[int], rng,
                 observers: int = 0, hold: int | None = None, refuse_ahead: bool = False):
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
        # states as messages (hold / refuse_ahead): queues per (reader, writer), the reader's holds
        self.queued = hold is not None or refuse_ahead
        self.refuse_ahead = refuse_ahead
        self.holds = {(i, j): SampleHold(depth=hold or 1) for i in range(n) for j in self.inn[i]}
        self.states: dict[tuple, list[int]] = {key: [] for key in self.holds}
        self.lost = 0
        self.forged_at: list[int] | None = None
        for i in range(n):
            self._publish(i)
            self._report(i, 0)

    def _publish(self, i: int) -> None:
        if self.queued:
            for o in self.out[i]:
                self.states[(o, i)].append(self.k[i])

    def _has(self, i: int, j: int) -> int:
        """The newest sample of j that i holds without a gap (admitted)."""
        return self.holds[(i, j)].newest if self.queued else self.k[j]

    def deliver_state(self, key) -> None:
        reader, writer = key
        k = self.states[key].pop(0)
        hold, limit = self.holds[key], self.k[reader] + self.W      # the node's _sample_limit
        if self.refuse_ahead:
            if k > limit:
                self.lost += 1
            else:
                hold.offer(k, k, None)
        elif hold.refusal(k, limit) is not None:
            self.lost += 1
        else:
            hold.offer(k, k, limit)

    def forge(self, victims, claim: int, *, clamp: bool) -> None:
        """One forged report of ``claim`` for each victim (an agent, or an observer ("O", m)), delivered to
        every reader of its progress at once; ``clamp``: the reader counts at most what the victim can have
        reached (progress.reachable for an agent, its own sample for an observer), as the agent node does."""
        self.forged_at = list(self.k)
        for i in range(self.n):
            for v in victims:
                if v not in self.known[i]:
                    continue                    # i does not read v's progress
                if not clamp:
                    c = claim
                elif v in self.obs:
                    c = min(claim, self.k[i])
                else:           # one graph: a_vi > 0 at every sample (the segments here only gate)
                    c = min(claim, reachable(self.k[i], lambda m: (1.0, self.last + 1), last=self.last))
                self.known[i][v] = max(self.known[i][v], c)

    def _due(self, at: int | None, victims) -> bool:
        if at is not None:
            return min(self.k) >= at
        for i in range(self.n):     # i has its data, and only victims truly W behind hold it, an agent among them
            k = self.k[i]
            if self.blocked(i) != "flow" or any(self._has(i, j) < k for j in self.inn[i]):
                continue
            known = lambda o: self.known[i][o] if o in self.known[i] else self._has(i, o)  # noqa: E731
            holders = held_by(k, [*self.out[i], *self.obs], known, self.W)
            truly = [self.tracker[o].complete if isinstance(o, tuple) else self.k[o] for o in holders]
            if (set(holders) <= set(victims) and all(t + self.W <= k for t in truly)
                    and not all(isinstance(o, tuple) for o in holders)):
                return True
        return False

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
        known = lambda o: self.known[i][o] if o in self.known[i] else self._has(i, o)  # noqa: E731
        if held_by(k, [*self.out[i], *self.obs], known, self.W):
            return "flow"
        if any(self._has(i, j) < k for j in self.inn[i]):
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
            self._publish(i)
            for j in self.inn[i]:           # the node's admit_held: its window moved
                self.holds[(i, j)].admit(self.k[i] + self.W)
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
            # per writer and reader in order, newest only; below a forged claim it changes nothing (the book)
            assert k > self.known[reader][writer] or self.forged_at is not None
            self.known[reader][writer] = max(k, self.known[reader][writer])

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

    def run(self, max_events: int = 200_000, *, forge: tuple | None = None) -> bool:
        """True when every agent reached the last sample (and every observer holds it); False on a deadlock.
        ``forge``: (at, victims, claim, clamp): :meth:`forge` once the slowest agent reaches sample ``at``
        (None: once a reader is held by a victim's progress, where a forgery bites)."""
        for _ in range(max_events):
            if forge is not None and self.forged_at is None and self._due(forge[0], forge[1]):
                self.forge(forge[1], forge[2], clamp=forge[3])
            if min(self.k) >= self.last and self.observers_done():
                return True
            movable = [i for i in range(self.n) if self.blocked(i) is None]
            msgs = list(self.pending)
            segs = list(self.seg_pending)
            takers = [o for o in self.obs if any(t < k for t, k in zip(self.taken[o], self.k))]
            states = [key for key, q in self.states.items() if q]
            if not (movable or msgs or segs or takers or states):
                return False
            weights = np.concatenate([self.speed[movable], np.full(len(msgs) + len(segs), 0.5),
                                      [self.obs_speed[o] for o in takers], np.full(len(states), 2.0)])
            c = self.rng.choice(len(weights), p=weights / weights.sum())
            if c >= len(weights) - len(states):
                self.deliver_state(states[c - (len(weights) - len(states))])
            elif c < len(movable):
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


def _drain(net: Network) -> None:
    """Deliver the states still on their way (the run ended; the readers' windows cover the last sample)."""
    for key, q in net.states.items():
        while q:
            net.deliver_state(key)


def _forgery(rng, net: Network, last: int, observers: bool) -> tuple:
    """For whom: two agents whose progress someone reads, and the observers with ``observers``; when: once
    one of their readers is held by their progress (where a forgery lets it run ahead)."""
    read = [v for v in range(net.n) if any(v in net.known[i] for i in range(net.n))]
    victims = [int(v) for v in rng.choice(read, size=min(2, len(read)), replace=False)]
    return None, victims + (net.obs if observers else []), last


@pytest.mark.parametrize("window", [1, 2, 5, 8])
def test_forged_progress_for_two_agents_neither_deadlocks_nor_loses_a_sample(window):
    # one forged report of the last sample for two agents (and the observers), delivered to every reader at
    # a random time. Clamped as the node clamps it (progress.reachable: an out-neighbour cannot be beyond
    # this agent's sample + 1; an observer not beyond this agent's sample), it lets an agent run at most
    # W + 1 further: k_i <= k_o + 2 W + 1, so a receiver holds at most W + 1 samples beyond its window. The
    # depth (here W + 1, the least the config allows: qos_depth > W) is never exceeded: nothing is lost.
    rng = np.random.default_rng(200 + window)
    held = 0
    for stride in sorted({1, max(1, window // 2), window}):
        for trial in range(5):
            n = int(rng.integers(2, 7))
            last = int(rng.integers(2 * window + 10, 2 * window + 40))
            starts = sorted(set(int(s) for s in rng.integers(1, last, size=int(rng.integers(0, 3)))))
            observers = int(rng.integers(0, 3))
            net = Network(random_graph(rng, n), window=window, stride=stride, last=last, starts=starts, rng=rng,
                          observers=observers, hold=window + 1)
            net.speed = rng.choice([1.0, 0.03], size=n)     # fast readers ahead of slow out-neighbours
            at, victims, claim = _forgery(rng, net, last, observers > 0)
            assert net.run(forge=(at, victims, claim, True)), (window, stride, trial, net.k, net.lost)
            _drain(net)
            assert net.lost == 0, (window, stride, trial)
            assert all(h.newest == last and not len(h) for h in net.holds.values())     # every sample arrived
            assert net.max_lead <= 2 * window + 1, (window, stride, trial, net.max_lead)
            assert max((h.peak for h in net.holds.values()), default=0) <= window + 1
            held += any(h.ahead for h in net.holds.values())
    assert held > 0                                 # some forgery did run a reader past the window


@pytest.mark.parametrize("window", [1, 2, 5])
def test_unclamped_forged_progress_is_held_up_to_the_depth(window):
    # without the clamp a forged claim frees its readers of the victims for the rest of the run: they run
    # as far ahead as their speed takes them, and their out-neighbours hold what comes early. With a hold as
    # deep as the run every sample still arrives and nothing deadlocks; the window was exceeded (the hold
    # was needed) in some trial.
    rng = np.random.default_rng(300 + window)
    exceeded = 0
    for trial in range(8):
        n = int(rng.integers(3, 7))
        last = int(rng.integers(2 * window + 20, 2 * window + 60))
        net = Network(random_graph(rng, n), window=window, stride=max(1, window // 2), last=last, starts=[],
                      rng=rng, hold=last + 1)
        net.speed[: n // 2] = 1.0                          # fast readers, slow out-neighbours
        net.speed[n // 2:] = 0.05
        at, victims, claim = _forgery(rng, net, last, False)
        assert net.run(forge=(at, victims, claim, False)), (window, trial, net.k)
        _drain(net)
        assert net.lost == 0 and all(h.newest == last for h in net.holds.values())
        exceeded += net.max_lead > window
    assert exceeded > 0


def test_refusing_samples_beyond_the_window_loses_them_and_deadlocks():
    # the paper's graph (agent1 <-> agent2; agent3 <- 1, 2; agent4 <- 3, 5; agent5 <- 2, 4), W = 2: one forged
    # report of the last sample for agent3 and agent4 frees agents 1..3 of their flow control. Refusing what
    # arrives beyond the window (the old rule) loses samples and the run stops; holding them, it completes.
    adj = np.zeros((5, 5))
    for i, j in [(0, 1), (1, 0), (2, 0), (2, 1), (3, 2), (3, 4), (4, 1), (4, 3)]:
        adj[i, j] = 1.0
    outcomes = []
    for refuse in (True, False):
        net = Network(adj, window=2, stride=1, last=80, starts=[], rng=np.random.default_rng(4),
                      refuse_ahead=refuse, hold=None if refuse else 100)
        net.speed[:] = [1.0, 1.0, 1.0, 0.05, 0.05]
        outcomes.append((net.run(forge=(3, [2, 3], 80, False)), net.lost))
    (stopped, lost), (completed, kept) = outcomes
    assert not stopped and lost > 0
    assert completed and kept == 0


def test_reachable_bounds_an_out_neighbour_by_the_segments_that_read_this_agent():
    # segments of 10 samples; a_oi > 0 in the first and third only: o reads this agent's sample m only there
    def weight_at(m):
        seg = m // 10
        return (1.0 if seg in (0, 2) else 0.0), 10 * (seg + 1)

    assert reachable(-1, weight_at, last=50) == 0           # nothing published: o at sample 0 at most
    assert reachable(4, weight_at, last=50) == 5
    assert reachable(9, weight_at, last=50) == 20           # samples 10..19 need nothing of this agent
    assert reachable(29, weight_at, last=50) is None        # o never reads it again: no bound
    assert reachable(4, lambda m: None if m >= 5 else (1.0, 99), last=50) is None   # segment unknown


def test_sample_hold_admits_in_order_holds_what_is_early_and_keeps_the_first_copy():
    hold = SampleHold(depth=3)
    assert hold.offer(0, "a0", limit=2) == [(0, "a0")]
    assert hold.offer(2, "a2", limit=2) == []                # after a gap: held
    assert hold.offer(4, "a4", limit=2) == [] and hold.ahead == 1 and hold.held == [2, 4]
    assert hold.refusal(2, 2)[0] == "duplicate" and hold.refusal(0, 2)[0] == "duplicate"
    assert hold.refusal(5, 2) is None and hold.refusal(6, 2)[0] == "beyond_depth"   # 2 + depth 3 = 5
    assert hold.offer(1, "a1", limit=2) == [(1, "a1"), (2, "a2")]   # the gap filled: in order, up to the limit
    assert hold.newest == 2
    assert hold.offer(3, "a3", limit=3) == [(3, "a3")]     # 4 is beyond the limit still
    assert hold.admit(4) == [(4, "a4")] and hold.newest == 4 and len(hold) == 0 and hold.peak == 2
    assert all(reason in wire.REJECT_REASONS for reason in ("duplicate", "beyond_depth"))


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
        msg = progress_message(types, s)
        assert raw == bytes(store.serialize_cdr(msg, wire.AGENT_PROGRESS)), i
        assert cdr.decode_progress(raw) == s
        assert progress_of(store.deserialize_cdr(raw, wire.AGENT_PROGRESS)) == s
        big = bytes(store.serialize_cdr(msg, wire.AGENT_PROGRESS, little_endian=False))
        assert cdr.decode_progress(big) == s
