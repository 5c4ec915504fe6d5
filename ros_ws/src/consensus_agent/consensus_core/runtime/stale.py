"""Real time: what an agent does with a neighbour's data older than ``runtime.stale_after``.

At each tick a real-time agent uses the newest xi_hat it holds from each active in-neighbour (zero-order
hold). Data older than ``stale_after`` wall seconds is *stale*; ``runtime.stale_policy`` says what then:

* ``hold``: it stays in v_i (the hold goes on; the tick is counted as a stale use);
* ``drop``: it leaves v_i and the remaining weights are scaled so that their sum is kept
  (:func:`consensus_core.simulation.agent_step.drop_stale`); with no fresh neighbour left, v_i = 0.

:class:`StalePolicy` applies the rule and keeps the counters of the agent's report: stale ticks per
neighbour (``stale_uses``) and the oldest data that entered v per neighbour (``max_age``; with ``drop``,
stale data never enters it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from ..config.specs import STALE_POLICIES
from ..simulation.agent_step import drop_stale

__all__ = ["StalePolicy", "StaleChoice"]


class StaleChoice(NamedTuple):
    """What enters v_i at one tick: the (renormalised) row, the data used, their senders and ages [s,
    wall] in that order, and the stale senders with their ages (used or not, by the policy)."""

    row: np.ndarray
    used: dict[int, np.ndarray]
    ids: list[int]
    ages: list[float]
    stale: dict[int, float]


class StalePolicy:
    """The stale-data rule of one real-time agent, with its counters.

    Parameters
    ----------
    names
        Every agent's name, by index (the counters are by name).
    stale_after
        ``runtime.stale_after`` [s, wall].
    policy
        ``runtime.stale_policy``: ``hold`` or ``drop``.
    """

    def __init__(self, names: Sequence[str], *, stale_after: float, policy: str) -> None:
        if policy not in STALE_POLICIES:
            raise ValueError(f"expected a stale policy in {STALE_POLICIES}, found {policy!r}")
        self._names = list(names)
        self.stale_after = float(stale_after)
        self.policy = policy
        self.stale_uses: dict[str, int] = {}     # ticks that found a neighbour's data older than stale_after
        self.max_age: dict[str, float] = {}      # the oldest data that entered v, per neighbour [s, wall]

    def apply(self, row: np.ndarray, xi_hat: dict[int, np.ndarray], ages: Sequence[float]) -> StaleChoice:
        """Row i of the adjacency in force, the data gathered (j -> xi_hat_j, ascending j) and its ages in
        that order: what enters v_i."""
        ids = list(xi_hat)
        ages = list(ages)
        if len(ages) != len(ids):
            raise ValueError(f"expected one age per neighbour ({len(ids)}), found {len(ages)}")
        drop = self.policy == "drop"
        stale: dict[int, float] = {}
        for j, age in zip(ids, ages):
            name = self._names[j]
            if age > self.stale_after:
                stale[j] = age
                self.stale_uses[name] = self.stale_uses.get(name, 0) + 1
            if (not drop or age <= self.stale_after) and age > self.max_age.get(name, -math.inf):
                self.max_age[name] = age
        if not (drop and stale):
            return StaleChoice(row, xi_hat, ids, ages, stale)
        row, used = drop_stale(row, xi_hat, list(stale))
        ages = [a for j, a in zip(ids, ages) if j in used]
        return StaleChoice(row, used, list(used), ages, stale)
