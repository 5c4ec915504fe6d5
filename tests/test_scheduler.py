"""consensus_core.runtime: the agent's scheduling decisions, driven directly (no ROS).

* LockstepScheduler on a hand-made 4-agent network (agent a2 reads a0 and a1; a1 and a3 read a2, so a1
  is a 2-cycle partner known by its samples and a3 is known by its progress reports; observer
  'recorder'): it answers "compute sample k + 1 with these inputs" only once the segment covering t_k,
  the window W over out-neighbours and observers and every active in-neighbour's sample k allow it,
  whatever the order the samples come in (reordered, repeated, with gaps), with a segment that comes
  late, and reports progress by the rule (multiples of S = W // 2, the last sample, a wait for a
  segment, each once); the stall diagnosis names what is missing in the watchdog's words;
* TickClock: due ticks, overruns past one period, the largest lag, ages and the schedule's bound;
* StalePolicy: hold keeps stale data, drop removes it and renormalises the remaining weights so that
  their sum is kept; the counters of the agent's report.
* a network of schedulers (the paper's configs, W = 1, 2, 5) fed states, reports and segments in a random
  order, each agent running the node's loop with the library's step: every agent finishes, none is ever
  more than W samples ahead of a reader, and the result equals the centralised reference bit for bit.

The hand-made expectations are worked out from the rules in consensus_core.progress, in the comments.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from consensus_core import cdr, wire
from consensus_core.bag import consensus_typestore, message_types
from consensus_core.progress import ProgressBook, observer_agent_id
from consensus_core.runtime import Compute, LockstepScheduler, StalePolicy, TickClock, TopologyBook, Wait
from consensus_core.simulation.agent_step import cooperative_input

RUN = 41
H = 0.25                 # exact in binary: t_k = k H has no rounding
LAST = 6
NAMES = ["a0", "a1", "a2", "a3"]
I = 2                    # the scheduled agent
# a_ij: i receives from j. Graph 0: a2 <- a0 (1), a1 (2); a1 <- a2; a3 <- a2. Graph 1: a2 <- a0 only, a3 reads nobody.
A0 = np.array([[0, 0, 0, 0], [0, 0, 1, 0], [1, 2, 0, 0], [0, 0, 1, 0]], dtype=float)
A1 = np.array([[0, 0, 0, 0], [0, 0, 1, 0], [1, 0, 0, 0], [0, 0, 0, 0]], dtype=float)


class Samples:
    """The link's contract: newest(j) is the end of the admitted prefix, payload_at(j, k) what is buffered."""

    def __init__(self):
        self._got: dict[int, dict[int, object]] = {0: {}, 1: {}}
        self._newest = {0: -1, 1: -1}
        self.floor = 0

    def put(self, j, k, payload):
        if k >= self.floor:
            self._got[j].setdefault(k, payload)        # a repeat keeps the first copy
        while self._newest[j] + 1 in self._got[j]:
            self._newest[j] += 1

    def newest(self, j):
        return self._newest[j]

    def payload_at(self, j, k):
        return self._got[j].get(k)

    def release_before(self, k):
        self.floor = max(self.floor, k)
        for buf in self._got.values():
            for old in [m for m in buf if m < k]:
                del buf[old]


@pytest.fixture(scope="module")
def types():
    return message_types(consensus_typestore())


def topology(types, index, adjacency, valid_from, valid_until=math.inf):
    return wire.encode_topology(types, wire.TopologySegment(index=index, mode=index % 2, graph_name=f"G{index % 2}",
                                                            adjacency=adjacency, valid_from=valid_from,
                                                            valid_until=valid_until, run_id=RUN))


def report(o, k, name=None):
    return cdr.encode_progress(wire.ProgressSample(agent_id=min(o, observer_agent_id(4)), name=name or NAMES[o],
                                                   sample=k, stamp_ns=wire.progress_stamp_ns(k, H), run_id=RUN))


def xi(j, k):
    return np.array([j + 0.1 * k, -1.0 * j])


def make(window=4, observers=("recorder",)):
    design = SimpleNamespace(config=SimpleNamespace(runtime=SimpleNamespace(run_id=RUN)), N=4, adjacencies=[A0, A1])
    book = TopologyBook(design)
    samples = Samples()
    reports = ProgressBook(NAMES, (3,), run_id=RUN, h=H, last=LAST, observers=observers)
    sched = LockstepScheduler(index=I, names=NAMES, in_neighbours=(0, 1), out_neighbours=(1, 3), observers=observers,
                              window=window, num_samples=LAST, h=H, topology=book, samples=samples, reports=reports)
    return sched, book, samples, reports


def test_nothing_before_the_segment_then_sample_1_from_both_in_neighbours(types):
    sched, book, samples, _ = make()
    assert sched.k == -1 and not sched.started
    assert sched.stride == 2                                   # S = W // 2
    assert sched.start() == 0                                  # sample 0 is out: report 0 (a multiple of S)
    # no segment covers t_0: wait; progress 0 is reported already (each k once)
    assert sched.next() == Wait(0, "topology", report=None)
    samples.put(0, 0, xi(0, 0))
    book.add(topology(types, 0, A0, 0.0, 0.75))                # samples 0, 1, 2 (t < 0.75)
    assert sched.next() == Wait(0, "neighbours", missing=(1,))  # a1's sample 0 is not here
    samples.put(1, 0, xi(1, 0))
    step = sched.next()
    assert isinstance(step, Compute) and step.k == 0 and step.segment.index == 0
    np.testing.assert_array_equal(step.row, A0[I])
    assert step.neighbours.active == (0, 1) and list(step.neighbours.xi_hat) == [0, 1]
    assert step.neighbours.xi_hat[1] is samples.payload_at(1, 0)  # the payload as received, not a copy
    assert sched.completed(1) is None                          # 1: not a multiple of 2, not the last
    assert sched.k == 1 and samples.floor == 1                 # sample 0 freed: no later sample uses it
    with pytest.raises(ValueError, match="expected sample 2"):
        sched.completed(3)


def test_reordered_repeated_and_gapped_samples(types):
    sched, book, samples, _ = make()
    sched.start()
    book.add(topology(types, 0, A0, 0.0, 0.75))
    samples.put(0, 1, xi(0, 1))                                # a0: sample 1 before 0 (a gap: prefix still -1)
    samples.put(1, 0, xi(1, 0))
    samples.put(1, 0, xi(1, 99))                               # a repeat: the first copy counts
    assert samples.newest(0) == -1
    assert sched.next() == Wait(0, "neighbours", missing=(0,))
    samples.put(0, 0, xi(0, 0))
    step = sched.next()
    np.testing.assert_array_equal(step.neighbours.xi_hat[1], xi(1, 0))
    sched.completed(1)
    assert sched.next() == Wait(1, "neighbours", missing=(1,))  # a0's sample 1 is here, a1's is not
    # the diagnosis the stall watchdog prints, with what the link holds beyond the gap and refused
    assert sched.waiting_for() == "waits for sample 1 of 'a1' (newest received: sample 0)"
    assert sched.waiting_for(held={"a1": {"ahead": 2, "now": 2, "peak": 2, "first": 3}},
                             refused={"a1": {"beyond_depth": 1, "duplicate": 4}}) == (
        "waits for sample 1 of 'a1' (newest received: sample 0; 2 later sample(s) held from sample 3, "
        "beyond this agent's window or after the gap; 1 refused as beyond_depth)")


def test_the_window_over_out_neighbours_and_observers(types):
    # W = 4: sample k + 1 needs every holder's known progress >= k + 1 - 4. a3 and the recorder report
    # nothing (-1), so the agent computes samples 1, 2, 3 (k <= 2) and is held at k = 3 (needs >= 0).
    sched, book, samples, reports = make()
    sched.start()
    book.add(topology(types, 0, A0, 0.0, 0.75))
    book.add(topology(types, 1, A0, 0.75))                     # the same graph on: only the window holds
    for k in range(LAST + 1):
        samples.put(0, k, xi(0, k))
        samples.put(1, k, xi(1, k))
    assert sched.holders == (1, 3, 4)                          # out-neighbours, then the observer (index N)
    done = []
    while isinstance(step := sched.next(), Compute):
        done.append(sched.completed(step.k + 1))
    assert sched.k == 3 and done == [None, 2, None]            # reports at multiples of S = 2
    assert step == Wait(3, "flow", holders=(3, 4))             # a1 is known by its samples (newest 6)
    assert sched.known(1) == 6 and sched.known(3) == -1 and sched.known(4) == -1
    assert sched.waiting_for() == (
        "waits for out-neighbour(s) 'a3' (newest progress reported: none, needs >= 0) and observer(s) "
        "'recorder' (newest progress reported: none, needs >= 0) (they must record every sample: stalled or "
        "too slow?) (flow control, W = 4; progress is reported every 2 samples)")
    assert reports.receive(3, report(3, 0)) is None
    assert sched.next() == Wait(3, "flow", holders=(4,))       # the recorder still holds it
    assert reports.receive(4, report(4, 1, "recorder"), ceiling=sched.ceiling(4)) is None
    step = sched.next()
    assert isinstance(step, Compute) and step.k == 3
    assert sched.completed(4) == 4
    assert sched.next() == Wait(4, "flow", holders=(3,))       # sample 5 needs a3 >= 1; the recorder is at 1


def test_a_2_cycle_partner_is_known_by_its_samples(types):
    # a1 reads a2 and sends to it: its newest admitted sample is its progress; it stops at sample 1, so
    # the agent computes up to sample 5 (k = 4 needs >= 1) and is held at k = 5 (needs >= 2) by a1 alone
    sched, book, samples, reports = make(observers=())
    sched.start()
    book.add(topology(types, 0, A1, 0.0))                      # a2 reads only a0: a1's samples are not inputs
    reports.receive(3, report(3, 4))
    for k in range(LAST + 1):
        samples.put(0, k, xi(0, k))
    samples.put(1, 0, xi(1, 0))
    samples.put(1, 1, xi(1, 1))
    while isinstance(step := sched.next(), Compute):
        assert step.neighbours.active == (0,)
        sched.completed(step.k + 1)
    assert step == Wait(5, "flow", holders=(1,))
    assert sched.waiting_for() == ("waits for out-neighbour(s) 'a1' (newest received: sample 1, needs >= 2) "
                                   "(flow control, W = 4; progress is reported every 2 samples)")


def test_a_late_segment_is_waited_for_reported_once_and_switches_the_inputs(types):
    sched, book, samples, reports = make(observers=())
    sched.start()
    reports.receive(3, report(3, 4))                           # a3 far enough: only segments and samples gate
    book.add(topology(types, 0, A0, 0.0, 0.75))
    for k in range(3):
        samples.put(0, k, xi(0, k))
        samples.put(1, k, xi(1, k))
    while isinstance(step := sched.next(), Compute):
        sched.completed(step.k + 1)
    # at k = 3 (t = 0.75) no segment: wait and report 3 (not a multiple of S: the waiting rule), once
    assert step == Wait(3, "topology", report=3)
    assert sched.next() == Wait(3, "topology", report=None)
    assert sched.waiting_for(manager_gone_at=0.5) == (
        "waits for the topology segment covering t = 0.7500 s (from the topology manager; the topology "
        "manager is gone since t = 0.5000 s)")
    book.add(topology(types, 1, A1, 0.75))                     # graph 1: a2 reads a0 only
    samples.put(0, 3, xi(0, 3))
    step = sched.next()
    assert step.segment.index == 1 and step.neighbours.active == (0,) and list(step.neighbours.xi_hat) == [0]
    assert sched.completed(4) == 4
    for k in (4, 5):
        samples.put(0, k, xi(0, k))
    sched.completed(sched.next().k + 1)
    assert sched.completed(sched.next().k + 1) == LAST          # the last sample is always reported
    assert sched.finished and sched.next() == Wait(LAST, "done")


def test_limit_and_ceiling(types):
    sched, book, samples, _ = make()
    sched.start()
    assert sched.limit(0) == (4, "lockstep window W = 4 over this agent's sample 0")
    assert sched.limit(3) is None                              # not an in-neighbour: nothing bounds it here
    assert sched.ceiling(4) == 0                               # an observer holds at most what was published
    assert sched.ceiling(3) is None                            # no segment known: no bound
    book.add(topology(types, 0, A0, 0.0, 0.75))
    assert sched.ceiling(3) == 1                               # a3 needs a2's sample 1 for its sample 2: at most 1
    book.add(topology(types, 1, A1, 0.75))
    samples.put(0, 0, xi(0, 0))
    samples.put(1, 0, xi(1, 0))
    sched.completed(sched.next().k + 1)
    samples.put(0, 1, xi(0, 1))
    samples.put(1, 1, xi(1, 1))
    sched.completed(sched.next().k + 1)
    # k = 2: a3 needs a2's sample m for its m + 1 wherever a_32(t_m) > 0; graph 1 from m = 3 has a_32 = 0 up
    # to the last sample, so nothing bounds a3
    assert sched.ceiling(3) is None


class DelayByOne:
    """An impairment view: every neighbour's sample k - 1 reaches the agent at k."""

    model = "difference"

    def __init__(self):
        self.forgotten = []

    def index(self, j, k):
        return max(0, k - 1)

    def floor(self, k):
        return max(0, k - 1)

    def forget_before(self, k):
        self.forgotten.append(k)


def test_impairments_gather_the_delayed_samples_and_release_below_the_floor(types):
    design = SimpleNamespace(config=SimpleNamespace(runtime=SimpleNamespace(run_id=RUN)), N=4, adjacencies=[A0, A1])
    book, samples = TopologyBook(design), Samples()
    view = DelayByOne()
    sched = LockstepScheduler(index=I, names=NAMES, in_neighbours=(0, 1), out_neighbours=(), window=4,
                              num_samples=LAST, h=H, topology=book, samples=samples,
                              reports=ProgressBook(NAMES, (), run_id=RUN, h=H, last=LAST), view=view)
    sched.start()
    book.add(topology(types, 0, A0, 0.0))
    for j in (0, 1):
        samples.put(j, 0, xi(j, 0))
    for k in range(3):
        step = sched.next()
        assert isinstance(step, Compute) and step.k == k
        used = max(0, k - 1)                                   # the view's index
        np.testing.assert_array_equal(step.neighbours.xi_hat[0], xi(0, used))
        sched.keep_own(k, xi(I, k))
        sched.completed(k + 1)
        for j in (0, 1):
            samples.put(j, k + 1, xi(j, k + 1))
    # after sample 3: the floor is min(view.floor(3), 3) = 2; own values below it are gone
    assert samples.floor == 2
    np.testing.assert_array_equal(sched.own_at(2), xi(I, 2))
    with pytest.raises(KeyError):
        sched.own_at(1)
    assert view.forgotten == [1, 2, 3]
    samples._got[1].pop(2)                                     # a1's sample 2 lost: k = 3 uses it
    assert sched.next() == Wait(3, "neighbours", missing=(1,))
    assert sched.waiting_for() == "waits for sample 2 of 'a1' (newest received: sample 3)"


# ------------------------------------------------------------------------------------------------
# real time
# ------------------------------------------------------------------------------------------------
def segment(index, valid_from, stamp_ns):
    return wire.TopologySegment(index=index, mode=0, graph_name="G0", adjacency=A0, valid_from=valid_from,
                                valid_until=math.inf, stamp_ns=stamp_ns)


def test_tick_clock_schedule_overruns_and_lag():
    clock = TickClock(h=0.25, time_scale=0.5)                  # P = h / time_scale = 0.5 s wall
    t0 = 10_000_000_000
    assert clock.period == 0.5 and not clock.started and clock.reachable(t0) is None
    assert clock.start(segment(0, 0.0, t0)) is False and clock.t0_ns == t0
    assert not clock.due(t0 - 1) and clock.due(t0)
    assert clock.take(t0) == (0, 0.0, False)
    assert not clock.due(t0 + 499_999_999) and clock.due(t0 + 500_000_000)
    assert clock.take(t0 + 900_000_000) == (1, 400_000_000.0, False)   # late, within one period
    assert clock.overruns == 0 and clock.max_lag == 0.0
    tick = clock.take(t0 + 1_700_000_000)                      # tick 2 due at 1.0 s: 0.7 s > P late
    assert tick.k == 2 and tick.overrun and clock.overruns == 1 and clock.max_lag == pytest.approx(0.7)
    clock.take(t0 + 1_800_000_000)                             # tick 3 due at 1.5 s: 0.3 s late
    assert clock.overruns == 1 and clock.max_lag == pytest.approx(0.7) and clock.next_tick == 4
    # age of the sample of t = 0.25 s (due at 0.5 s wall) seen at 1.2 s: 0.7 s
    assert clock.age(t0 + 1_200_000_000, 0.25) == pytest.approx(0.7)
    # 1 s after t0 plus 0.5 s of slack = 0.75 s simulated = sample 3; before t0 nothing beyond 0
    assert clock.reachable(t0 + 1_000_000_000) == 3 and clock.reachable(t0 - 2_000_000_000) == 0
    assert clock.due_sample(t0 + 1_200_000_000) == 3 and clock.due_sample(t0 + 1_000_000_000) == 2
    assert clock.due_at_ns(3) == t0 + 1_500_000_000
    clock.skip_to(7)
    assert clock.take(t0 + 3_500_000_000).k == 7


def test_tick_clock_joined_late_estimates_t0_and_refuses_bad_periods():
    clock = TickClock(h=0.25, time_scale=0.5)
    # segment 2 starts at t = 1 s simulated = 2 s wall after t0
    assert clock.start(segment(2, 1.0, 50_000_000_000)) is True and clock.t0_ns == 48_000_000_000
    for h, ts in ((0.0, 1.0), (0.1, 0.0), (-0.1, 1.0)):
        with pytest.raises(ValueError, match="expected h > 0 and time_scale > 0"):
            TickClock(h=h, time_scale=ts)


ROW = np.array([0.0, 1.0, 2.0, 0.0])          # agent 0 reads a1 (weight 1) and a2 (weight 2): sum 3
OWN, X1, X2 = np.array([1.0, 0.0]), np.array([0.0, 0.0]), np.array([5.0, 5.0])
K, MU = np.array([[1.0, 0.5]]), 2.0


def test_stale_hold_keeps_the_data_and_counts_it():
    policy = StalePolicy(NAMES, stale_after=0.1, policy="hold")
    got = policy.apply(ROW, {1: X1, 2: X2}, [0.01, 0.2])
    assert got.row is ROW and got.ids == [1, 2] and got.ages == [0.01, 0.2] and got.stale == {2: 0.2}
    assert policy.stale_uses == {"a2": 1} and policy.max_age == {"a1": 0.01, "a2": 0.2}
    # v = -mu K sum_j a_0j (own - x_j) = -2 [1, 0.5] (1 (1, 0) + 2 (-4, -5)) = -2 (-7 - 5) = 24
    np.testing.assert_allclose(cooperative_input(K, MU, got.row, OWN, got.used), [24.0])
    policy.apply(ROW, {1: X1, 2: X2}, [0.15, 0.3])
    assert policy.stale_uses == {"a1": 1, "a2": 2} and policy.max_age == {"a1": 0.15, "a2": 0.3}


def test_stale_drop_renormalises_and_keeps_the_weight_sum():
    policy = StalePolicy(NAMES, stale_after=0.1, policy="drop")
    got = policy.apply(ROW, {1: X1, 2: X2}, [0.01, 0.2])
    assert list(got.used) == [1] and got.ids == [1] and got.ages == [0.01] and got.stale == {2: 0.2}
    assert sum(got.row[j] for j in got.used) == 3.0            # the coupling gain sum_j a_0j is kept
    # v = -2 [1, 0.5] (3 (1, 0)) = -6
    np.testing.assert_allclose(cooperative_input(K, MU, got.row, OWN, got.used), [-6.0])
    assert policy.stale_uses == {"a2": 1} and policy.max_age == {"a1": 0.01}   # stale data never entered v
    both = policy.apply(ROW, {1: X1, 2: X2}, [0.5, 0.5])
    assert both.used == {} and both.ids == [] and both.ages == []
    np.testing.assert_array_equal(cooperative_input(K, MU, both.row, OWN, both.used), [0.0])
    fresh = policy.apply(ROW, {1: X1, 2: X2}, [0.05, 0.1])     # at stale_after exactly: fresh
    assert fresh.row is ROW and fresh.stale == {}


def test_stale_policy_checks_its_input():
    with pytest.raises(ValueError, match="expected a stale policy in"):
        StalePolicy(NAMES, stale_after=0.1, policy="ignore")
    with pytest.raises(ValueError, match="expected one age per neighbour"):
        StalePolicy(NAMES, stale_after=0.1, policy="hold").apply(ROW, {1: X1}, [])


# ------------------------------------------------------------------------------------------------
# a network of schedulers, messages in random order == the centralised reference
# ------------------------------------------------------------------------------------------------
class Inbox(Samples):
    """:class:`Samples` for any set of in-neighbours."""

    def __init__(self, senders):
        self._got = {j: {} for j in senders}
        self._newest = {j: -1 for j in senders}
        self.floor = 0


@pytest.mark.parametrize("config, window", [("paper_fixed.yaml", 1), ("paper_switching.yaml", 2),
                                            ("paper_switching.yaml", 5)])
def test_schedulers_fed_in_random_order_reproduce_the_reference_bit_for_bit(types, config, window):
    # Every agent runs the node's loop (next -> the library's cooperative_input and step -> completed)
    # on its own scheduler; states, progress reports and segments are delivered one at a time in a random
    # order. The order must not change a bit: the centralised reference computes the same numbers.
    from pathlib import Path

    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.agent_step import AgentStepper
    from consensus_core.simulation.reference import simulate_reference

    path = Path(__file__).resolve().parents[1] / "configs" / config
    design = design_network(load_experiment(path, overrides={"simulation": {"T": 0.3},
                                                            "runtime": {"lockstep_window": window}}))
    ref = simulate_reference(design)
    h, last, run_id = design.config.simulation.h, ref.t.size - 1, design.config.runtime.run_id
    names = [a.name for a in design.agents]
    modes = ref.meta["path_modes"]
    bounds = [*map(float, ref.meta["switch_times"][:len(modes)]), math.inf]   # segment n: [bounds[n], bounds[n + 1])
    segs = [wire.encode_topology(types, wire.TopologySegment(
        index=n, mode=int(m), graph_name=design.graph_names[int(m)], adjacency=design.adjacencies[int(m)],
        valid_from=bounds[n], valid_until=bounds[n + 1], run_id=run_id)) for n, m in enumerate(modes)]
    flow = {a.index: tuple(o for o in a.out_neighbours if o not in a.in_neighbours) for a in design.agents}
    agents = []
    for a in design.agents:
        book, inbox = TopologyBook(design), Inbox(a.in_neighbours)
        reports = ProgressBook(names, flow[a.index], run_id=run_id, h=h, last=last)
        sched = LockstepScheduler(index=a.index, names=names, in_neighbours=a.in_neighbours,
                                  out_neighbours=a.out_neighbours, window=window, num_samples=last, h=h,
                                  topology=book, samples=inbox, reports=reports)
        stepper = AgentStepper(a, h=h, substeps=design.config.simulation.substeps)
        s = stepper.initial_state()
        agents.append(SimpleNamespace(sched=sched, book=book, inbox=inbox, reports=reports, stepper=stepper, s=s,
                                      xi=[stepper.xi_hat(s)], v=[np.zeros(design.p)]))
    rng = np.random.default_rng(11)
    pending = [("segment", i, seg) for i in range(design.N) for seg in segs]
    lead = 0

    def publish(i, k, report):
        """Agent i's state of sample k (None: none) to its out-neighbours, its progress report to its readers."""
        if k is not None:
            pending.extend(("state", o, (i, k, agents[i].xi[k])) for o in design.agents[i].out_neighbours)
        if report is not None:
            raw = cdr.encode_progress(wire.ProgressSample(agent_id=i, name=names[i], sample=report,
                                                          stamp_ns=wire.progress_stamp_ns(report, h), run_id=run_id))
            pending.extend(("progress", j, (i, raw)) for j in range(design.N) if i in flow[j])

    while pending:
        kind, i, what = pending.pop(int(rng.integers(len(pending))))
        ag = agents[i]
        if kind == "segment":
            if ag.book.add(what) == (None, None):
                continue
            if not ag.sched.started:
                publish(i, 0, ag.sched.start())
        elif kind == "state":
            ag.inbox.put(*what)
        else:
            problem = ag.reports.receive(what[0], what[1], ceiling=ag.sched.ceiling(what[0]))
            assert problem is None or problem[0] == "stale", problem      # out of order, never clamped
        if not ag.sched.started:
            continue
        while isinstance(step := ag.sched.next(), Compute):
            v = cooperative_input(design.K, design.mu, step.row, ag.xi[-1], step.neighbours.xi_hat)
            ag.s = ag.stepper.advance(ag.s, v, t=step.k * h)
            ag.xi.append(ag.stepper.xi_hat(ag.s))
            ag.v.append(v)
            publish(i, step.k + 1, ag.sched.completed(step.k + 1))
            lead = max([lead] + [ag.sched.k - agents[o].sched.k for o in design.agents[i].out_neighbours])
        publish(i, None, step.report)
    assert all(ag.sched.finished for ag in agents), [ag.sched.k for ag in agents]
    assert lead <= window                                      # the window: never more than W ahead of a reader
    for i, ag in enumerate(agents):
        np.testing.assert_array_equal(np.array(ag.xi), ref.xi_hat[:, i], err_msg=names[i])
        np.testing.assert_array_equal(np.array(ag.v)[1:], ref.v[1:, i], err_msg=names[i])
