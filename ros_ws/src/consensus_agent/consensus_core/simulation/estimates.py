"""The estimates check_xi_j one agent (or the centralised reference) keeps with ``design.exchange: observer``.

Agent i follows itself and each in-neighbour j with a copy of the same observer
(:class:`~consensus_core.design.observer.ObserverDesign`), fed with what j publishes at sample k:
theta_j(k) = C xi_hat_j(k) and v_j(k-1), the cooperative input j held over [t_{k-1}, t_k) (the
``AgentState`` convention). The cooperative input then uses the estimates (eq. output-ctlr of the
paper): ``v_i = cooperative_input(K, mu, a_i, check_xi_i, {j: check_xi_j})``.

The reference and the agent node make the same :meth:`EstimateBank.update` calls with the same
arguments, so a lockstep run still equals the reference bit for bit.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ..design.observer import ObserverDesign

__all__ = ["EstimateBank", "estimation_errors"]


class EstimateBank:
    """check_xi_j (with the sample it belongs to) of the agents ``followed``.

    Parameters
    ----------
    observer
        The network's observer design.
    followed
        Agent indices whose estimates are kept (an agent node: itself and its in-neighbours; the
        reference: everyone).
    """

    def __init__(self, observer: ObserverDesign, followed: Iterable[int]) -> None:
        self.observer = observer
        self.followed = frozenset(int(j) for j in followed)
        self._check: dict[int, np.ndarray] = {}
        self._sample: dict[int, int] = {}

    def update(self, j: int, k: int, theta: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Fold in agent j's sample k (theta_j(k), v_j(k-1)); returns check_xi_j(k).

        The first sample of j starts the estimate (``C^+ theta``, whatever k is: a late joiner in real
        time); later ones advance it by ``k - last`` samples (more than one only when real-time
        samples were lost, predicted with v held).

        Raises
        ------
        ValueError
            j is not followed, or k is not newer than the sample already folded in.
        """
        if j not in self.followed:
            raise ValueError(f"agent {j} is not followed by this estimate bank ({sorted(self.followed)})")
        last = self._sample.get(j)
        if last is None:
            check = self.observer.initial(theta)
        elif k > last:
            check = self.observer.update(self._check[j], v, theta, steps=k - last)
        else:
            raise ValueError(f"agent {j}: sample {k} is not newer than the estimate's sample {last}")
        self._check[j] = check
        self._sample[j] = k
        return check

    def estimate(self, j: int) -> np.ndarray | None:
        """check_xi_j at its newest sample, or None before the first."""
        return self._check.get(j)

    def sample(self, j: int) -> int:
        """The sample check_xi_j belongs to (-1 before the first)."""
        return self._sample.get(j, -1)


def estimation_errors(observer: ObserverDesign, xi_hat: np.ndarray, v: np.ndarray) -> np.ndarray:
    """e_i(t_k) = xi_hat_i(t_k) - check_xi_i(t_k) of every agent, shape (K+1, N, r), from a recorded run.

    ``xi_hat`` (K+1, N, r) and ``v`` (K+1, N, 1) follow the ``AgentState`` convention (row k of v is
    v_{k-1}), so the estimates are the ones every copy of the observer computed during the run.
    """
    xi_hat = np.asarray(xi_hat, dtype=float)
    v = np.asarray(v, dtype=float)
    num, N = xi_hat.shape[:2]
    bank = EstimateBank(observer, range(N))
    err = np.empty_like(xi_hat)
    for k in range(num):
        for i in range(N):
            err[k, i] = xi_hat[k, i] - bank.update(i, k, observer.output(xi_hat[k, i]), v[k, i])
    return err
