"""The lockstep scheduler: when an agent computes sample k + 1, which inputs it uses, what it waits for.

A lockstep agent i that has published samples 0..k computes sample k + 1 only when (the rules of
:mod:`consensus_core.progress`, in this order)

(a) it holds the topology segment covering t_k (else it reports progress k, ``waiting``, once);
(b) flow control: every out-neighbour and every observer o is known to have reached at least
    k + 1 - W (:func:`consensus_core.progress.held_by`); o's known progress is its newest state
    admitted when o is an in-neighbour too, else its newest progress report;
(c) it holds sample k of every active in-neighbour (a_ij(t_k) > 0), or with lockstep impairments
    the sample ``view.index(j, k)`` the impairment layer says agent i uses at k.

:meth:`LockstepScheduler.next` answers with :class:`Compute` (the segment, the row a_i.(t_k) and the
in-neighbours' data to put into v_i) or :class:`Wait` (why not, and the progress to report now);
:meth:`LockstepScheduler.completed` takes the new sample, frees what no later sample can use and
says whether to report it. The scheduler does no arithmetic on states: the caller runs the library's
step (:mod:`consensus_core.simulation.agent_step`) with what it is given, so a lockstep run stays the
reference bit for bit.

The scheduler reads neighbour samples through :class:`NeighbourSamples` (three methods the agent
node's link has) and progress reports through a :class:`~consensus_core.progress.ProgressBook` the
caller feeds; it holds no transport, clock or logger, so ``tests/test_scheduler.py`` drives it with
plain objects.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple, Protocol

import numpy as np

from .. import progress, wire
from ..simulation.agent_step import NeighbourData, gather_impaired, gather_neighbours
from .topology_book import TopologyBook

__all__ = ["NeighbourSamples", "Compute", "Wait", "LockstepScheduler", "WAIT_REASONS"]

#: Why :meth:`LockstepScheduler.next` waits: no segment covers t_k, an out-neighbour or observer holds
#: the agent back, an in-neighbour's sample is missing, the last sample is published.
WAIT_REASONS = ("topology", "flow", "neighbours", "done")


class NeighbourSamples(Protocol):
    """What the scheduler reads of the in-neighbours' samples (the agent node's link has these)."""

    def newest(self, j: int) -> int:
        """The end of j's admitted prefix 0..newest (-1: nothing)."""

    def payload_at(self, j: int, k: int) -> Any:
        """What j sent for sample k (xi_hat, or (theta, v)), None when not (yet) here."""

    def release_before(self, k: int) -> None:
        """Samples < k are not needed any more."""


class Compute(NamedTuple):
    """Compute sample k + 1 now, from ``neighbours`` (complete) and row i of ``segment``'s adjacency."""

    k: int
    segment: wire.TopologySegment
    row: np.ndarray
    neighbours: NeighbourData


class Wait(NamedTuple):
    """Sample k + 1 cannot be computed yet (``reason``: one of :data:`WAIT_REASONS`); ``report``: the
    progress to publish now (None: nothing); ``holders``: the out-neighbours / observers holding it back
    (``flow``); ``missing``: the in-neighbours whose sample is not here (``neighbours``)."""

    k: int
    reason: str
    report: int | None = None
    holders: tuple[int, ...] = ()
    missing: tuple[int, ...] = ()


class LockstepScheduler:
    """Lockstep scheduling of one agent: the gates (a)-(c), the window, progress reports, buffer release.

    Parameters
    ----------
    index
        The agent's index i.
    names
        Every agent's name, by index (N = ``len(names)``).
    in_neighbours, out_neighbours
        The j that can send to i and the o that can read i, in any graph of the set.
    observers
        Observer node names that must see every sample (the recorder, a collecting monitor); they hold
        the agent back like out-neighbours, as indices N, N + 1, ...
    window
        W (``runtime.lockstep_window``).
    num_samples
        The last sample K.
    h
        The sample period [s].
    topology
        The segments received (the caller adds them).
    samples
        The in-neighbours' samples (:class:`NeighbourSamples`).
    reports
        The out-neighbours' (those not also in-neighbours) and observers' progress reports.
    view
        Lockstep impairments (:class:`~consensus_core.network.impairments.DelayedView`) or None.
    """

    def __init__(self, *, index: int, names: Sequence[str], in_neighbours: Sequence[int],
                 out_neighbours: Sequence[int], observers: Sequence[str] = (), window: int, num_samples: int,
                 h: float, topology: TopologyBook, samples: NeighbourSamples, reports: progress.ProgressBook,
                 view=None) -> None:
        self.index = int(index)
        self._names = list(names)
        self._observer_names = list(observers)
        self._in = tuple(in_neighbours)
        self._in_set = frozenset(self._in)
        self._out = tuple(out_neighbours)
        N = len(self._names)
        self.observers = tuple(range(N, N + len(self._observer_names)))
        #: who holds sample k + 1 back by flow control: out-neighbours, then observers
        self.holders = (*self._out, *self.observers)
        self.window = int(window)
        self.stride = progress.progress_stride(self.window)
        self.num_samples = int(num_samples)
        self.h = float(h)
        self._topology = topology
        self._samples = samples
        self._reports = reports
        self.view = view
        self._own: dict[int, np.ndarray] = {}     # impairments: own xi_hat by sample (model difference)
        self.k = -1                               # the newest sample published (-1: not started)
        self.reported = -1                        # the newest progress reported

    @property
    def started(self) -> bool:
        return self.k >= 0

    @property
    def finished(self) -> bool:
        """The last sample is published."""
        return self.k >= self.num_samples

    # ------------------------------------------------------------------ the run
    def start(self) -> int | None:
        """Sample 0 (the initial state) is published now; the progress to report (None: nothing)."""
        self.k = 0
        return self._report(0)

    def next(self) -> Compute | Wait:
        """What to do for sample k + 1: compute it (with these inputs) or wait (for what)."""
        k = self.k
        if self.finished:
            return Wait(k, "done")
        seg = self._topology.covering(k * self.h)
        if seg is None:
            # the manager releases it once the slowest agent reports that it waits for it
            return Wait(k, "topology", report=self._report(k, waiting=True))
        held = progress.held_by(k, self.holders, self.known, self.window)
        if held:
            return Wait(k, "flow", holders=tuple(held))
        row = seg.adjacency[self.index]
        nb = self.gather(row, k)
        if not nb.complete:
            return Wait(k, "neighbours", missing=nb.missing)
        return Compute(k, seg, row, nb)

    def keep_own(self, k: int, xi_hat: np.ndarray) -> None:
        """Impairments: the agent's own xi_hat at sample k (``own_at`` for
        :func:`~consensus_core.simulation.agent_step.impaired_input`, model ``difference``)."""
        self._own[k] = xi_hat

    def own_at(self, m: int) -> np.ndarray:
        return self._own[m]

    def completed(self, k: int) -> int | None:
        """Sample k (= the previous one + 1) is computed: it becomes the newest sample, what no later
        sample can use is released; returns the progress to report once its state is out (None: nothing)."""
        if k != self.k + 1:
            raise ValueError(f"expected sample {self.k + 1} to be completed, found {k}")
        self.k = k
        report = self._report(k)
        self._release(k)
        return report

    # ------------------------------------------------------------------ the window
    def known(self, o: int) -> int:
        """What the agent knows of out-neighbour (or observer, o >= N) o's progress (-1: nothing): its
        newest state admitted when o is an in-neighbour too, else its newest progress report."""
        return self._samples.newest(o) if o in self._in_set else self._reports.newest(o)

    def limit(self, j: int) -> tuple[int, str] | None:
        """The highest sample in-neighbour j can have published by now, and why (None: no bound here):
        j computes sample m + 1 only once this agent's sample m + 1 - W is out, so m + 1 <= k + W."""
        if j in self._in_set:
            return self.k + self.window, f"lockstep window W = {self.window} over this agent's sample {self.k}"
        return None

    def ceiling(self, o: int) -> int | None:
        """The highest sample out-neighbour (or observer, o >= N) o can have reached by what this agent has
        published (:func:`consensus_core.progress.reachable`), or None when nothing bounds it here."""
        if o >= len(self._names):
            return self.k                # an observer holds at most the samples this agent published
        if self.view is not None:
            return None                  # impairments: o may use older samples of this agent (no bound here)

        def weight_at(m: int) -> tuple[float, int] | None:
            seg = self._topology.covering(m * self.h)
            if seg is None:
                return None
            nxt = (self.num_samples + 1 if not math.isfinite(seg.valid_until)
                   else math.floor(seg.valid_until / self.h))     # not beyond the next segment's first sample
            return float(seg.adjacency[o][self.index]), nxt

        return progress.reachable(self.k, weight_at, last=self.num_samples)

    def name_of(self, o: int) -> str:
        """The agent's or (o >= N) the observer's name."""
        N = len(self._names)
        return self._names[o] if o < N else self._observer_names[o - N]

    # ------------------------------------------------------------------ inputs and buffers
    def gather(self, row: np.ndarray, k: int) -> NeighbourData:
        """The in-neighbours' payloads for sample k (through the impairment layer, if any)."""
        if self.view is None:
            return gather_neighbours(row, self._in, lambda j: self._samples.payload_at(j, k))
        return gather_impaired(row, self._in, self.view, k, self._samples.payload_at)

    def _release(self, k: int) -> None:
        """Free what sample k and later cannot use (with impairments: below the layer's floor)."""
        if self.view is None:
            self._samples.release_before(k)
            return
        floor = min(self.view.floor(k), k)
        self._samples.release_before(floor)
        for old in [m for m in self._own if m < floor]:
            del self._own[old]
        self.view.forget_before(k)

    def _report(self, k: int, *, waiting: bool = False) -> int | None:
        """Progress k to publish, by the rule of :func:`consensus_core.progress.reports_progress`, each k once."""
        if k <= self.reported or not progress.reports_progress(k, stride=self.stride, last=self.num_samples,
                                                                 waiting=waiting):
            return None
        self.reported = k
        return k

    # ------------------------------------------------------------------ diagnosis
    def waiting_for(self, *, held: Mapping[str, Mapping[str, int]] | None = None,
                    refused: Mapping[str, Mapping[str, int]] | None = None,
                    manager_gone_at: float | None = None) -> str:
        """What sample k + 1 waits for, in words (the stall watchdog's diagnosis): the topology segment,
        else every in-neighbour whose sample is missing and every out-neighbour or observer whose known
        progress is short.

        ``held``: the link's held samples per sender name (``{"now", "first", ...}``); ``refused``: its
        rejections per sender name and reason; ``manager_gone_at``: t [s] at which the topology manager
        was seen gone, if it was.
        """
        k = self.k
        t_k = k * self.h
        seg = self._topology.covering(t_k)
        if seg is None:
            gone = (f"; the topology manager is gone since t = {manager_gone_at:.4f} s"
                    if manager_gone_at is not None else "")
            return f"waits for the topology segment covering t = {t_k:.4f} s (from the topology manager{gone})"
        held = held or {}
        refused = refused or {}
        what = []
        nb = self.gather(seg.adjacency[self.index], k)
        for j in nb.missing:
            name = self._names[j]
            early = held.get(name, {})
            extra = (f"; {early['now']} later sample(s) held from sample {early['first']}, beyond this agent's window "
                     f"or after the gap" if early.get("now") else "")
            extra += "".join(f"; {n} refused as {why}" for why, n in refused.get(name, {}).items()
                             if why == "beyond_depth")
            what.append(f"sample {k if self.view is None else self.view.index(j, k)} of {name!r} "
                        f"(newest received: {_sample_text(self._samples.newest(j))}{extra})")
        short = progress.held_by(k, self.holders, self.known, self.window)
        behind = [f"{self.name_of(o)!r} (newest {'received' if o in self._in_set else 'progress reported'}: "
                  f"{_sample_text(self.known(o))}, needs >= {k + 1 - self.window})" for o in short]
        N = len(self._names)
        agents = [b for o, b in zip(short, behind) if o < N]
        observers = [b for o, b in zip(short, behind) if o >= N]
        if agents:
            what.append(f"out-neighbour(s) {', '.join(agents)}")
        if observers:
            what.append(f"observer(s) {', '.join(observers)} (they must record every sample: stalled or too slow?)")
        if behind:
            what[-1] += f" (flow control, W = {self.window}; progress is reported every {self.stride} samples)"
        return f"waits for {' and '.join(what)}" if what else "nothing missing (a bug)"


def _sample_text(k: int) -> str:
    return "none" if k < 0 else f"sample {k}"
