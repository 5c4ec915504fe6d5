"""Exact consensus rate of the ZOH-discretised linearised network with delayed neighbour data (lockstep).

With feedback linearisation exact every agent is ``xi_hat(k+1) = Ad xi_hat(k) + Bd v(k)`` (Ad, Bd from
:func:`~consensus_core.design.closed_loop.zoh_matrices`). Through the impairment layer with a fixed delay
of d_ij samples on link j -> i (:mod:`consensus_core.network.impairments`) the cooperative input is

* model ``neighbour``:  v_i(k) = -mu K sum_j a_ij (xi_hat_i(k) - xi_hat_j(k - d_ij));
* model ``difference``: v_i(k) = -mu K sum_j a_ij (xi_hat_i(k - d_ij) - xi_hat_j(k - d_ij)).

Only y_j = K xi_hat_j enters delayed, so the network is the finite-dimensional linear system with state
``S(k) = [X(k); Y(k-1); ...; Y(k-D)]`` (X the stacked xi_hat in R^{N r}, Y = (I_N (x) K) X in R^{N p},
D = max d_ij), of dimension N r + N p D:

    X(k+1) = (I_N (x) Ad) X(k) + sum_{l=0..D} (G_l (x) Bd) Y(k-l),

with G_l = mu (A o [d = l]) - mu [l = 0] Deg (neighbour) or mu (A o [d = l]) - mu diag((A o [d = l]) 1)
(difference); A o [d = l] the adjacency restricted to links of delay l, Deg = diag(A 1).
(:func:`lifted_matrix`). Its spectrum is exact (no simulation).

Which eigenvalues are the agreement's: an eigenvector X(k) = lambda^k 1 (x) w (Ad w = lambda w) exists iff
sum_l lambda^{-l} (G_l 1) (x) Bd K w = 0. For ``difference`` G_l 1 = 0, so every eigenvalue of Ad is an
agreement eigenvalue (the common motion of the agents, invisible in their differences); for
``neighbour`` with some d_ij > 0 only lambda = 1 (the consensus value) and the eigenvalues of Ad on the
unobservable subspace of (Ad, K) (K w = 0: for the rank-1 gain of Thm 2 the poles of A other than 0)
are; with every d_ij = 0 all of Ad's, the undelayed case. The disagreement evolves on the quotient by
this invariant subspace, so its decay rate is

    rate = -ln(max |lambda| over the spectrum without that agreement multiset) / h   [1/s]

(:func:`delay_prediction`), and the network stops reaching consensus where that maximum reaches 1
(:func:`break_point`, the smallest uniform d with max |lambda| >= 1, searched up to a bound). At d = 0
this is :func:`~consensus_core.design.predictions.sampled_disagreement_rate`. The agreement's share of
the lift also has zero eigenvalues (its delay line); they are left in the spectrum, where they cannot set
the maximum unless every disagreement mode is 0 (a deadbeat network).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..config.specs import IMPAIRMENT_MODELS
from ..design import NetworkDesign
from ..design.closed_loop import zoh_matrices
from ..errors import ConfigError
from ..network import graphs

__all__ = ["DelayPrediction", "lifted_matrix", "agreement_multiset", "delay_prediction", "break_point",
           "rate_curve"]


class DelayPrediction(NamedTuple):
    """The exact prediction for one delay: ``rho`` = max |lambda| of the disagreement modes, ``rate`` =
    -ln(rho)/h [1/s] (negative: the disagreement grows), ``converges`` = rho < 1, ``size`` the lifted
    dimension."""

    delay: int
    model: str
    rho: float
    rate: float
    converges: bool
    size: int


def _delays(delay, N: int) -> np.ndarray:
    d = np.asarray(delay)
    if d.ndim == 0:
        d = np.full((N, N), int(d))
    if d.shape != (N, N) or not np.issubdtype(d.dtype, np.integer) or (d < 0).any():
        raise ConfigError(f"expected delay an integer >= 0 or an N x N (N = {N}) integer matrix >= 0 [samples], "
                          f"found {delay!r}", key="delay")
    return d.astype(int)


def _check_model(model: str) -> None:
    if model not in IMPAIRMENT_MODELS:
        raise ConfigError(f"expected model one of {list(IMPAIRMENT_MODELS)}, found {model!r}", key="model")


def lifted_matrix(Ad: np.ndarray, Bd: np.ndarray, K: np.ndarray, mu: float, adjacency: np.ndarray, delay,
                  model: str) -> np.ndarray:
    """The one-step matrix of S(k) = [X(k); Y(k-1); ...; Y(k-D)] (module docstring).

    Parameters
    ----------
    Ad, Bd : (r, r), (r, p) ZOH matrices of the identical linear agent.
    K : (p, r) gain.
    mu : coupling strength.
    adjacency : (N, N), a_ij > 0 iff i receives from j.
    delay : int or (N, N) integers [samples], d_ij of link j -> i (entries off the edges are ignored).
    model : "neighbour" or "difference".
    """
    _check_model(model)
    a = np.asarray(adjacency, dtype=float)
    N = a.shape[0]
    r, p = Ad.shape[0], K.shape[0]
    d = np.where(a > 0, _delays(delay, N), 0)
    D = int(d.max()) if N else 0
    G = []
    for l in range(D + 1):
        al = np.where(d == l, a, 0.0)
        if model == "neighbour":
            g = mu * al - (mu * np.diag(a.sum(axis=1)) if l == 0 else 0.0)
        else:
            g = mu * al - mu * np.diag(al.sum(axis=1))
        G.append(g)
    nx, ny = N * r, N * p
    n = nx + ny * D
    M = np.zeros((n, n))
    IK = np.kron(np.eye(N), K)                     # Y(k) = IK X(k)
    M[:nx, :nx] = np.kron(np.eye(N), Ad) + np.kron(G[0], Bd) @ IK
    for l in range(1, D + 1):                      # Y(k-l) sits in block l-1 of the history
        M[:nx, nx + (l - 1) * ny: nx + l * ny] = np.kron(G[l], Bd)
    if D >= 1:
        M[nx: nx + ny, :nx] = IK                   # the new Y(k)
        for l in range(1, D):                      # shift Y(k-l) -> slot of Y(k-l-1)
            M[nx + l * ny: nx + (l + 1) * ny, nx + (l - 1) * ny: nx + l * ny] = np.eye(ny)
    return M


def agreement_multiset(Ad: np.ndarray, K: np.ndarray, *, delayed: bool, model: str) -> np.ndarray:
    """The eigenvalues of the lifted network that belong to the agreement (module docstring)."""
    _check_model(model)
    ev = np.linalg.eigvals(Ad)
    if model == "difference" or not delayed:
        return ev
    # unobservable subspace of (Ad, K): null space of [K; K Ad; ...; K Ad^{r-1}]
    r = Ad.shape[0]
    O = np.vstack([K @ np.linalg.matrix_power(Ad, q) for q in range(r)])
    _, s, vt = np.linalg.svd(O)
    rank = int((s > 1e-10 * max(1.0, s.max())).sum())
    Q = vt[rank:].T
    out = [1.0 + 0j]
    if Q.shape[1]:
        for lam in np.linalg.eigvals(Q.T @ Ad @ Q):
            if abs(lam - 1.0) > 1e-9:
                out.append(lam)
    return np.asarray(out, dtype=complex)


def _remove(ev: np.ndarray, values: np.ndarray) -> np.ndarray:
    rest = list(ev)
    for v in values:
        if not rest:
            break
        rest.pop(int(np.argmin(np.abs(np.asarray(rest) - v))))
    return np.asarray(rest, dtype=complex)


def delay_prediction(design: NetworkDesign, *, h: float, delay, model: str, channel: int = 0,
                     mode: int = 0) -> DelayPrediction:
    """Exact disagreement rate of the linearised network with the given delay (lockstep, fixed graph).

    Parameters
    ----------
    design : the network design (target A, B, gain K of ``channel``, mu, adjacency of ``mode``).
    h : sample period [s].
    delay : int or (N, N) integer matrix [samples] (d_ij of link j -> i).
    model : "neighbour" or "difference".
    """
    if not (isinstance(h, (int, float)) and np.isfinite(h) and h > 0):
        raise ConfigError(f"expected h a finite number > 0 [s], found {h!r}", key="h")
    c = design.channels[channel]
    Ad, Bd = zoh_matrices(c.target.A, c.target.B, h)
    K = np.asarray(c.gain.K, dtype=float)
    adj = design.adjacencies[mode]
    N = design.N
    d = np.where(adj > 0, _delays(delay, N), 0)
    M = lifted_matrix(Ad, Bd, K, design.mu, adj, d, model)
    ev = np.linalg.eigvals(M)
    rest = _remove(ev, agreement_multiset(Ad, K, delayed=bool(d.max() > 0), model=model))
    rho = float(np.abs(rest).max())
    return DelayPrediction(delay=int(d.max()), model=model, rho=rho, rate=float(-np.log(rho) / h),
                           converges=rho < 1.0, size=M.shape[0])


def rate_curve(design: NetworkDesign, *, h: float, delays, model: str, channel: int = 0) -> list[DelayPrediction]:
    """:func:`delay_prediction` for each uniform delay in ``delays``."""
    return [delay_prediction(design, h=h, delay=int(d), model=model, channel=channel) for d in delays]


def break_point(design: NetworkDesign, *, h: float, model: str, max_delay: int,
                channel: int = 0) -> int | None:
    """The smallest uniform delay d <= ``max_delay`` [samples] at which the disagreement no longer
    decays (max |lambda| >= 1), or None ("none up to max_delay")."""
    if isinstance(max_delay, bool) or not isinstance(max_delay, (int, np.integer)) or max_delay < 0:
        raise ConfigError(f"expected max_delay an integer >= 0, found {max_delay!r}", key="max_delay")
    for d in range(int(max_delay) + 1):
        if not delay_prediction(design, h=h, delay=d, model=model, channel=channel).converges:
            return d
    return None
