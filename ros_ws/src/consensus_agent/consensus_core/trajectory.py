"""The record every simulator, runtime and bag reader returns: one experiment's sampled history."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Trajectory"]


@dataclass
class Trajectory:
    """Sampled history of a multi-agent run at the sample times t_k = k*h.

    Conventions are those of ``consensus_interfaces/msg/AgentState``: row k holds the state at t_k and
    the inputs that were applied over ``[t_{k-1}, t_k)`` (zeros at k = 0).

    Attributes
    ----------
    t : ndarray, shape (K+1,)
        Sample times [s].
    agent_names : tuple of str
        Agent names, in index order.
    y : ndarray, shape (K+1, N, p)
        Outputs y_i(t_k).
    xi_hat : ndarray, shape (K+1, N, r*p)
        xi_hat_i(t_k) = [xi_i; phi_i].
    v : ndarray, shape (K+1, N, p)
        Cooperative input held over [t_{k-1}, t_k); zeros at k = 0.
    u : list of ndarray, each (K+1, m_i)
        Plant input at t_k^-; zeros at k = 0.
    x : list of ndarray, each (K+1, n_i)
        Plant states.
    phi : list of ndarray, each (K+1, len(phi_i))
        Local compensator states.
    mode : ndarray of int, shape (K+1,)
        Markov mode sigma(t_k) (the graph in force on [t_k, t_{k+1})).
    meta : dict
        Free-form provenance (engine name, seed, config name, ...).
    """

    t: np.ndarray
    agent_names: tuple[str, ...]
    y: np.ndarray
    xi_hat: np.ndarray
    v: np.ndarray
    u: list[np.ndarray]
    x: list[np.ndarray]
    phi: list[np.ndarray]
    mode: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def num_agents(self) -> int:
        return len(self.agent_names)

    @property
    def num_samples(self) -> int:
        return int(self.t.shape[0])

    def output(self, channel: int = 0) -> np.ndarray:
        """Outputs of one channel, shape (K+1, N)."""
        return self.y[:, :, channel]
