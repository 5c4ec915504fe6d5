"""The real-time schedule of one agent: sample k is due at wall time t0 + k h / time_scale.

t0 is the stamp of topology segment 0 (the common start). :class:`TickClock` says which tick is due
(:meth:`~TickClock.due`), takes it (:meth:`~TickClock.take`: how late, counted as an overrun when more
than one period late, the largest lag kept), the age of a neighbour's sample at a wall time
(:meth:`~TickClock.age`) and the highest sample a sender can have reached by the schedule
(:meth:`~TickClock.reachable`). Times are integers in ns (a ROS clock's ``now().nanoseconds``); the
clock never reads a clock itself, so tests give it the times.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .. import wire

__all__ = ["TickClock", "Tick", "CLOCK_SLACK"]

#: Wall seconds a sender's clock may be ahead of this agent's (one machine: none; hosts synchronised by
#: NTP: milliseconds). A sample more than this ahead of the schedule is one the sender cannot have reached.
CLOCK_SLACK = 0.5


class Tick(NamedTuple):
    """Tick k taken at a wall time ``lag_ns`` after it was due; ``overrun``: more than one period late."""

    k: int
    lag_ns: float
    overrun: bool


class TickClock:
    """Real-time ticks of one agent: k due at t0 + k P, P = h / time_scale [s, wall].

    Parameters
    ----------
    h
        The sample period [s, simulated].
    time_scale
        Simulated seconds per wall second.
    clock_slack
        :data:`CLOCK_SLACK` unless told.
    """

    def __init__(self, *, h: float, time_scale: float, clock_slack: float = CLOCK_SLACK) -> None:
        if not (h > 0 and time_scale > 0):
            raise ValueError(f"expected h > 0 and time_scale > 0, found h = {h!r}, time_scale = {time_scale!r}")
        self.h = float(h)
        self.time_scale = float(time_scale)
        self.period = self.h / self.time_scale        # P [s, wall]
        self.clock_slack = float(clock_slack)
        self.t0_ns: int | None = None
        self.next_tick = 0                            # the next tick to take
        self.overruns = 0                             # ticks taken more than one period late
        self.max_lag = 0.0                            # the latest a tick was taken [s, wall]

    @property
    def started(self) -> bool:
        return self.t0_ns is not None

    def start(self, seg: wire.TopologySegment) -> bool:
        """Set t0 from the first segment received; True when that is not segment 0 (joined late: t0 is
        estimated from its stamp and valid_from)."""
        if seg.index == 0:
            self.t0_ns = seg.stamp_ns
            return False
        self.t0_ns = seg.stamp_ns - int(round(seg.valid_from / self.time_scale * 1e9))
        return True

    def due_at_ns(self, k: int) -> int:
        """The wall time tick k is due [ns] (rounded down to the ns, as a ROS timer is set)."""
        return self.t0_ns + int(k * self.period * 1e9)

    def due(self, now_ns: int) -> bool:
        """The next tick is due at ``now_ns``."""
        return self.t0_ns + self.next_tick * (self.period * 1e9) <= now_ns

    def take(self, now_ns: int) -> Tick:
        """Take the next tick (due: check :meth:`due`), counting an overrun when more than one period late."""
        period_ns = self.period * 1e9
        k = self.next_tick
        lag = now_ns - (self.t0_ns + k * period_ns)
        overrun = lag > period_ns
        if overrun:
            self.overruns += 1
            self.max_lag = max(self.max_lag, lag / 1e9)
        self.next_tick = k + 1
        return Tick(k, lag, overrun)

    def skip_to(self, k: int) -> None:
        """The next tick is k (a restarted agent resumes there)."""
        self.next_tick = int(k)

    def due_sample(self, now_ns: int) -> int:
        """The first sample not yet due strictly before ``now_ns``: ceil((now - t0) / P)."""
        return math.ceil((now_ns - self.t0_ns) / (self.period * 1e9))

    def age(self, now_ns: int, t: float) -> float:
        """How old, at wall time ``now_ns``, the sample of simulated time t is [s, wall]."""
        return (now_ns - self.t0_ns) / 1e9 - t / self.time_scale

    def reachable(self, now_ns: int) -> int | None:
        """The highest sample a sender can have reached by the schedule at ``now_ns``, its clock up to
        ``clock_slack`` ahead (None before the start: nothing bounds it yet)."""
        if self.t0_ns is None:
            return None
        ahead = (now_ns - self.t0_ns) * 1e-9 + self.clock_slack
        return max(0, math.floor(ahead * self.time_scale / self.h))
