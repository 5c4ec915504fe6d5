"""What a failed node means for a multi-process run: :class:`FailurePolicy`. ROS-free.

The launcher asks :meth:`FailurePolicy.decide` for every node process that failed while the run goes on
(before the run has started, every failure stops it):

* the **recorder**: ``stop`` (what it has written is kept: the bag is interruption-safe);
* the **topology manager**: ``tolerate``. Every agent holds the segments it received (the Topology topic
  is latched), so the last graph stays in force; a real-time run goes on with it, a lockstep agent that
  needs a later segment stalls and the stall watchdog ends the run naming the segment. Reported, and the
  run's exit status is 1 (a node failed) even when it reaches the end;
* an **agent**, by ``runtime.on_agent_failure``: ``stop`` (default; lockstep only allows this: the
  agent's out-neighbours wait for its samples), ``continue`` (real time: the run goes on without it, its
  neighbours hold or drop its last data by ``runtime.stale_policy``), or ``restart`` (real time: the
  launcher starts it again from the last sample it published, at most ``runtime.max_restarts`` times, then
  ``continue``). A run that reaches its end after tolerated agent failures exits 0, with a warning per
  failure in the summary.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .plan import RECORDER_NAME, TOPOLOGY_NAME
from .spec import ProcessResult

__all__ = ["FailurePolicy", "STOP", "TOLERATE", "RESTART"]

STOP = "stop"
TOLERATE = "tolerate"
RESTART = "restart"


@dataclass
class FailurePolicy:
    """Decides, and remembers, what each failed node meant.

    Parameters
    ----------
    agents
        The agents' process names.
    on_agent_failure, max_restarts
        The config's ``runtime.on_agent_failure`` and ``runtime.max_restarts``.
    """

    agents: frozenset[str]
    on_agent_failure: str = "stop"
    max_restarts: int = 3
    restarts: dict[str, int] = field(default_factory=dict)   # agent -> restarts so far
    lost: dict[str, int] = field(default_factory=dict)       # agent -> its newest sample when it was given up
    tolerated: list[str] = field(default_factory=list)       # one line per tolerated failure (the summary's warnings)
    manager_lost: bool = False                              # the topology manager failed (exit status 1 at the end)

    def decide(self, result: ProcessResult, *, newest: int, started: bool) -> str:
        """``STOP``, ``TOLERATE`` or ``RESTART`` for the failed process ``result``; ``newest``: the newest sample
        the monitor received from it (agents; -1: none); ``started``: the run has started (a sample 0 was
        seen). Before the start every failure stops the run: the start gate waits for every node."""
        name = result.name
        if not started:
            return STOP
        if name == TOPOLOGY_NAME:
            self.manager_lost = True
            self.tolerated.append(f"the topology manager failed ({result.reason}); the agents kept the last graph "
                                  f"they received, the run went on with it")
            return TOLERATE
        if name == RECORDER_NAME or name not in self.agents or self.on_agent_failure == "stop":
            return STOP
        done = self.restarts.get(name, 0)
        if self.on_agent_failure == "restart" and done < self.max_restarts:
            self.restarts[name] = done + 1
            self.tolerated.append(f"{name} failed ({result.reason}) after sample {_k(newest)}; restarted from it "
                                  f"(restart {done + 1} of at most {self.max_restarts})")
            return RESTART
        self.lost[name] = newest
        why = (f"no restart left (runtime.max_restarts = {self.max_restarts})" if self.on_agent_failure == "restart"
               else "runtime.on_agent_failure: continue")
        self.tolerated.append(f"{name} failed ({result.reason}) after sample {_k(newest)}; the others went on "
                              f"without it ({why})")
        return TOLERATE

    def tolerated_names(self) -> set[str]:
        """The process results (:meth:`ProcessManager.results` names) of the tolerated failures: the topology
        manager's, a given-up agent's, and each restarted agent's earlier runs (``<name>.<n>``)."""
        names = {*self.lost, *(f"{a}.{i}" for a, n in self.restarts.items() for i in range(1, n + 1))}
        return names | ({TOPOLOGY_NAME} if self.manager_lost else set())

    @property
    def exit_failed(self) -> bool:
        """A tolerated failure that still makes the run's exit status 1 (the topology manager's)."""
        return self.manager_lost


def _k(k: int) -> str:
    return "-" if k < 0 else str(k)
