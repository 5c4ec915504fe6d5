"""Lockstep flow control from sparse progress reports, for agents and for the observers that must see
every sample (the recorder, a monitor that collects the trajectory).

A lockstep agent i computes sample k_i + 1 only when

(a) it holds the topology segment covering t_{k_i} (released by the topology manager),
(b) it holds sample k_i of every active in-neighbour (their AgentState / AgentExchange), and
(c) flow control: every out-neighbour o (an agent that reads i's state, in any graph of the set) is
    known to have reached at least sample k_i + 1 - W (W = ``runtime.lockstep_window``),
    :func:`held_by`.

What i knows of o's progress is the newest ``AgentProgress`` o published (``<o>/progress``), not o's
state stream: i does not subscribe to an out-neighbour's state for flow control. (An out-neighbour that
is also an in-neighbour, a 2-cycle, is known by its newest state received, which i reads for v anyway:
that knowledge is exact, so every bound below holds for it too.) An agent reports its progress
k (:func:`reports_progress`) when k is a multiple of the stride S (:func:`progress_stride`), at the
run's last sample, and when it starts waiting at k for a topology segment it does not hold (once per
k). A report of k is sent after the state of sample k, so known progress <= true progress; and since
multiples of S are never skipped, the newest report of o is >= floor(k_o / S) S >= k_o - S + 1.

Why this cannot deadlock (S <= W), and keeps the window
-------------------------------------------------------
*Window* (real reports; forged ones: below). i advances to k_i + 1 only when P_i(o) >= k_i + 1 - W, and
P_i(o) <= k_o, so k_i <= k_o + W for every out-neighbour o at all times (k_o never decreases): the bound
of the state history (``runtime.qos_depth`` > W) is the one it was when i read o's states.

*No deadlock.* Suppose the run is not finished and every report sent has been delivered (reliable
QoS; keep last 1 still delivers the newest), and let m be an agent with the smallest sample k_m (<
the last). (c): for each out-neighbour o of m, P_m(o) >= k_o - S + 1 >= k_m - S + 1 >= k_m + 1 - W
because S <= W: m is not held by flow control. (b): each in-neighbour j has k_j >= k_m, so its
sample k_m is published (and, j being at most W ahead of m, still in its history). (a): if m lacks
its segment, let s be the first segment not released and k* the first sample with t_{k*} >=
valid_from(s); every sample < k* has its segment, so k_m >= k*, and no agent can be past k* (it
would have held s), so every agent is at k* and waits there for s; each has then reported k* (the
waiting rule), so the manager's slowest known agent is at t_{k*} >= valid_from(s) and it releases s.
So in every such state the slowest agent can move: the run cannot stall. With S = W + 1 it can: two
agents reading each other stop at k = W, each knowing only the other's report 0 < W + 1 - W.

S = max(1, W // 2) is the choice (:func:`progress_stride`): an agent can always run W - S + 1
samples ahead of what it knows (half the window) while sending one report per S samples instead of
one state to each out-neighbour per sample.

Observers in the window
-----------------------
An observer that must see every sample (the recorder, a monitor that collects the trajectory) is an
out-neighbour of every agent with no out-neighbours of its own and no segment to wait for: its
sample k_o is the newest k such that it holds samples 0..k of every agent (:class:`ObserverProgress`),
and it reports k_o on ``<observer>/progress`` whenever floor(k_o / S) grows and at the last sample.
k_o may jump over several multiples of S at once (the slowest agent's samples arrive), so the report
sent is k_o itself; the newest report is still >= floor(k_o / S) S >= k_o - S + 1. Every agent counts
the observers named by the launcher in (c), exactly as an out-neighbour known by its reports.

*Window.* P_i(o) <= k_o <= c_i(o), the samples of i the observer holds, so k_i <= c_i(o) + W: at most W
samples of agent i are on their way to the observer at any time, which the state history
(``runtime.qos_depth`` > W) holds, whatever the observer's speed. A slow observer slows the run; it
cannot lose a sample.

*No deadlock.* Take the smallest of all samples, agents' and observers'. If it is an observer's, k_o <
k_i for every agent i, so sample k_o + 1 of every agent is published and within the history: the
observer can move. If it is an agent m's, (c) holds for each observer as for an out-neighbour
(P_m(o) >= k_o - S + 1 >= k_m - S + 1 >= k_m + 1 - W), and (a), (b) hold as above. Either way the
slowest can move. A stalled or dead observer is what holds the run then: the agents' stall watchdog
names it, with its newest report.

Forged progress
---------------
A report with the right run id, sender, stamp and a sample within the run passes every check
(:class:`ProgressBook`); the transport does not authenticate it. What such a report, forged or mistaken,
can and cannot do:

*It cannot hold anything back or deadlock the run.* P_i(o) only grows (a lower report is ``stale``), so a
report can only loosen (c); the no-deadlock argument above needs P_i(o) >= k_o - S + 1, which a higher
P_i(o) keeps. What it can loosen is the window, and with it the promise that every sample of i reaches o.

*It is clamped to what o can have reached.* o's sample r needs i's sample m for every m < r with
a_oi(t_m) > 0 ((b)), so a real report of o that arrives while i has published 0..k_i is at most
:func:`reachable` (k_i + 1 on a fixed graph); an observer's is at most k_i (it holds no more of i than
i published). i counts a claim beyond that as the bound (``clamped``). A real report is never lowered,
so everything above holds unchanged; a forged one arriving at k_i^F raises P_i(o) to at most
k_i^F + 1, and since k_i^F <= k_o + W, i then runs to k_i <= k_i^F + 1 + W <= k_o + 2 W + 1: one forged
report adds at most W + 1 to i's lead over o, and o's later real reports (newer than the clamp) count
again. With lockstep impairments (o may use older samples of i) agents' reports are not clamped.

*What comes early is held, not refused* (:mod:`consensus_core.holding`). What i publishes beyond
k_o + W is real; o holds it and admits it, in order, once k_o + W reaches it. Only a sample more than
``runtime.qos_depth`` beyond k_o + W is refused (``beyond_depth``). After one forged report per pair
(i, o) o holds at most W + 1 <= ``qos_depth`` samples of i (the config keeps W < ``qos_depth``): nothing
is refused, every sample arrives, and the run completes with the reference's values; the forgery costs
o memory, no sample. o knows a 2-cycle partner by the admitted prefix (a held sample does not count), so
that knowledge stays a lower bound. The topology manager's slowest known agent can be raised too: a
segment may be released early, which changes no value (the segments are the chain's path).

*What it cannot prevent.* A stream of forged reports adds up to W + 1 per report to a lead; once a
receiver would hold more than ``qos_depth`` samples beyond its window it refuses (``beyond_depth``) and
the run stalls there, the watchdog naming the sample. A forged *state* with the right identity is the
sender's to a receiver (the real one is then a ``duplicate``: the first copy is kept), so its values
enter v. Both need authenticated transport (SROS2 / DDS Security).

This module is ROS-free: the agent node and the topology manager feed :class:`ProgressBook` with the
raw bytes of their ``<agent>/progress`` subscriptions; ``tests/test_progress.py`` runs the same
decision functions on simulated networks.
"""

from __future__ import annotations

import numbers
from collections import Counter
from collections.abc import Callable, Iterable, Sequence

from . import cdr, wire
from .receiver import Receiver, newer

__all__ = ["progress_stride", "reports_progress", "held_by", "reachable", "ProgressBook", "ObserverProgress",
           "observer_agent_id"]


def progress_stride(window: int) -> int:
    """The progress stride S for the lockstep window W: max(1, W // 2) (deadlock-free for any S <= W)."""
    if isinstance(window, bool) or not isinstance(window, numbers.Integral) or window < 1:
        raise ValueError(f"expected a lockstep window W >= 1, found {window!r}")
    return max(1, int(window) // 2)


def reports_progress(k: int, *, stride: int, last: int, waiting: bool = False) -> bool:
    """Whether an agent that has published sample ``k`` reports it: k a multiple of ``stride``, k the last
    sample, or (``waiting``) it waits at k for a topology segment it does not hold. The caller sends each
    k once."""
    return k % stride == 0 or k >= last or waiting


def held_by(k: int, out: Iterable[int], known: Callable[[int], int], window: int) -> list[int]:
    """The out-neighbours that hold sample k + 1 back: those whose known progress ``known(o)`` (-1: none)
    is below k + 1 - W."""
    need = k + 1 - window
    return [o for o in out if known(o) < need]


def reachable(k: int, weight_at: Callable[[int], tuple[float, int] | None], *, last: int) -> int | None:
    """The highest sample an out-neighbour o can have published while this agent i has published only
    samples 0..k (-1: none), or None when nothing bounds it.

    o computes its sample m + 1 from i's sample m wherever a_oi(t_m) > 0 (lockstep (b)), so o is at most
    at the first such m > k. ``weight_at(m)`` gives a_oi(t_m) and the first sample of the next segment
    (any sample after m and not beyond it), or None when the segment covering t_m is not known: then
    nothing bounds o from there (None), as when a_oi = 0 up to the last sample.
    """
    m = int(k) + 1
    while m <= last:
        seg = weight_at(m)
        if seg is None:
            return None
        weight, nxt = seg
        if weight > 0:
            return m
        m = max(m + 1, int(nxt))
    return None


class ProgressBook:
    """The newest progress reported by each of some agents, from the raw bytes of their progress topics.

    Every message goes through a :class:`~consensus_core.receiver.Receiver`: decoded
    (:data:`consensus_core.cdr.PROGRESS`), checked (:func:`consensus_core.wire.check_progress`: run id,
    sender, stamp, a sample within the run) and ordered (not newer than the newest: ``duplicate`` /
    ``stale``). A report beyond the ``ceiling`` the reader gives (the highest sample the sender can have reached, :func:`reachable`) is
    ``clamped``: it counts as the ceiling, so an impossible claim neither runs the reader away nor hides
    the sender's later real reports (they are newer than the ceiling). Rejections and clamps are counted
    per (sender, reason) in :attr:`dropped` (reasons: :data:`consensus_core.wire.PROGRESS_REJECT_REASONS`).

    Parameters
    ----------
    names
        Every agent's name, by index.
    agents
        The indices whose progress is tracked.
    run_id, h, last
        The run's id, sample period [s] and last sample.
    observers
        Observer node names whose progress is tracked too, as indices N, N + 1, ... (N = ``len(names)``);
        their reports carry ``agent_id`` N (:func:`observer_agent_id`) and their node name.
    """

    def __init__(self, names: Sequence[str], agents: Iterable[int], *, run_id: int, h: float, last: int,
                 observers: Sequence[str] = ()) -> None:
        self._agents = len(names)
        self._names = [*names, *observers]
        self._run_id, self._h, self._last = int(run_id), float(h), int(last)
        self._newest = {int(j): -1 for j in agents}
        self._newest.update({self._agents + m: -1 for m in range(len(observers))})
        self._receiver = Receiver(cdr.PROGRESS, self._names, self._check)

    @property
    def agents(self) -> tuple[int, ...]:
        return tuple(sorted(self._newest))

    def newest(self, j: int) -> int:
        """The newest sample agent j reported; -1 before its first report."""
        return self._newest[j]

    def slowest(self) -> int:
        """The smallest newest report over the tracked agents (-1 while one has reported nothing)."""
        return min(self._newest.values(), default=-1)

    @property
    def dropped(self) -> Counter:
        """Rejections and clamps per (sender, reason)."""
        return self._receiver.dropped

    def _check(self, msg: wire.ProgressSample, j: int) -> tuple[str, str] | None:
        return wire.check_progress(msg, min(j, self._agents), self._names[j], run_id=self._run_id, h=self._h,
                                   last=self._last)

    def receive(self, j: int, raw, *, ceiling: int | None = None) -> tuple[str, str] | None:
        """Take the bytes received on agent j's progress topic; None if accepted (the newest is updated),
        else ``(reason, detail)`` (counted in :attr:`dropped`). ``ceiling``: the highest sample j can have
        reached (None: no bound); a report beyond it is ``clamped`` (the newest becomes the ceiling, if that
        is newer) and returned as such."""
        def order(msg: wire.ProgressSample) -> tuple[str, str] | None:
            if ceiling is not None and msg.sample > ceiling:
                return None                     # clamped: counted below, never refused
            return newer(int(msg.sample), self._newest[j], what="progress", seen="reported")

        msg, problem = self._receiver.take(j, raw, order)
        if problem is not None:
            return problem
        sample, newest = int(msg.sample), self._newest[j]
        if ceiling is not None and sample > ceiling:
            sample = int(ceiling)
            problem = "clamped", (f"progress {msg.sample}, but {self._names[j]!r} cannot be beyond sample "
                                  f"{ceiling} yet; counted as {max(sample, newest)}")
            self._receiver.count(j, "clamped")
        if sample > newest:
            self._newest[j] = sample
        return problem

    def rejected(self, prefix: str = "") -> dict[str, dict[str, int]]:
        """Rejected reports: sender -> ``prefix + reason`` -> count."""
        return self._receiver.rejected(prefix)


def observer_agent_id(num_agents: int) -> int:
    """The ``agent_id`` of an observer's progress report: N, the first index that is no agent's (the
    sender is named by ``header.frame_id``, the observer's node name)."""
    return int(num_agents)


class ObserverProgress:
    """What an observer that must see every sample reports: the newest k such that it holds samples
    0..k of every agent, and when to report it (see "Observers in the window" above).

    Feed :meth:`receive` each sample taken (agent index, sample); it returns the sample to report now,
    or None. Samples may come in any order and more than once; memory is bounded by what is held beyond
    each agent's contiguous prefix.

    Parameters
    ----------
    num_agents
        N.
    stride
        The progress stride S (:func:`progress_stride` of the lockstep window).
    last
        The run's last sample.
    """

    def __init__(self, num_agents: int, *, stride: int, last: int) -> None:
        if num_agents < 1:
            raise ValueError(f"expected at least one agent, found {num_agents!r}")
        self._next = [0] * int(num_agents)          # per agent: the first sample not held (contiguous prefix)
        self._ahead: list[set[int]] = [set() for _ in range(int(num_agents))]
        self._stride, self._last = int(stride), int(last)
        self._complete = -1
        self.reported = -1

    @property
    def complete(self) -> int:
        """The newest k with samples 0..k of every agent held (-1: not sample 0 of all yet)."""
        return self._complete

    def holds(self, i: int) -> int:
        """Agent i's samples held without a gap: 0..holds(i) (-1: none)."""
        return self._next[i] - 1

    def receive(self, i: int, k: int) -> int | None:
        """Sample k of agent i is held; the sample to report now, or None."""
        k = int(k)
        nxt = self._next[i]
        if k < nxt or k > self._last:
            return None
        if k > nxt:
            self._ahead[i].add(k)
            return None
        ahead = self._ahead[i]
        nxt += 1
        while nxt in ahead:
            ahead.discard(nxt)
            nxt += 1
        self._next[i] = nxt
        complete = min(self._next) - 1
        if complete <= self._complete:
            return None
        self._complete = complete
        if complete // self._stride > self.reported // self._stride or complete >= self._last:
            self.reported = complete
            return complete
        return None
