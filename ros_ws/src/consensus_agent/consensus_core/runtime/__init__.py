"""The agent's runtime decisions, without ROS: when it computes sample k and from what, what it refuses to use.

* :mod:`.topology_book`: the topology segments received, which one holds at t;
* :mod:`.lockstep`: :class:`LockstepScheduler`, the lockstep gates (segment, flow control over the
  out-neighbours' and observers' window, the in-neighbours' samples), progress reports, buffer release
  and the stall diagnosis;
* :mod:`.tick_clock`: :class:`TickClock`, the real-time schedule (due ticks, overruns, lag, ages);
* :mod:`.stale`: :class:`StalePolicy`, the real-time stale-data rule (hold or drop, renormalised).

The agent node (:mod:`consensus_agent.agent_node`) maps its timers, subscriptions and publishers onto
these; ``tests/test_scheduler.py`` feeds them events directly.
"""

from .lockstep import Compute, LockstepScheduler, NeighbourSamples, Wait
from .stale import StaleChoice, StalePolicy
from .tick_clock import CLOCK_SLACK, Tick, TickClock
from .topology_book import TopologyBook

__all__ = ["Compute", "LockstepScheduler", "NeighbourSamples", "Wait", "StaleChoice", "StalePolicy",
           "CLOCK_SLACK", "Tick", "TickClock", "TopologyBook"]
