"""Exact second moments of the disagreement under Markov switching (no sampling of paths).

The feedback linearization makes xi_hat_i' = A xi_hat_i + B v_i exactly, so the linearized network is a
Markov jump linear system; its mean-square disagreement is a deterministic quantity:

* Disagreement coordinates ``d = T2 xi_hat`` with ``T2 = U2^T (x) I_r``, ``U2`` an orthonormal basis of
  ``1_N^perp``: ``|U2^T y|^2 = sum_i |y_i - ybar|^2``, and the consensus part is removed. In these
  coordinates mode m acts by ``F_m = T2 (I_N (x) A - mu L_m (x) B K) T2^T`` (continuous time; the
  disagreement subspace is invariant because ``L_m 1 = 0``) or, under the sampled-data scheme with a
  zero-order hold of period h, by ``Phi_m = T2 (I_N (x) Ad - mu L_m (x) Bd K) T2^T`` with
  ``Ad = e^{A h}``, ``Bd = int_0^h e^{A s} ds B``.
* Sampled data: sigma_k = sigma(t_k) is a discrete Markov chain with transition matrix ``P = e^{Q h}``
  and ``X_j(k) = E[d_k d_k^T 1{sigma_k = j}]`` obeys ``X_j(k+1) = sum_i P_ij Phi_i X_i(k) Phi_i^T``.
  The asymptotic mean-square rate is ``-ln(rho) / h``, rho the spectral radius of that linear map.
* Continuous time: ``X_k' = F_k X_k + X_k F_k^T + sum_j q_jk X_j``; the rate is minus the largest
  real part of the eigenvalues of that generator.

Thm 4 (eq. switching-speed) states ``pi* mu sqrt(q1 r_hat) B^T nu lambda_min(L_u + L_u^T)``
(:func:`consensus_core.design.predictions.ms_rate_stated_thm4`) for ``E[delta^T (I (x) P_1) delta]``. The exact rate
here is what a Monte Carlo average of ``|y_i - y_j|^2`` converges to; compare them, do not assume the
theorem's number is a bound (for ``configs/paper_switching.yaml`` it is not: 0.519/s < 0.691/s).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..network import graphs
from ..design import NetworkDesign
from ..design.closed_loop import zoh_matrices
from ..errors import ConfigError, MarkovError

__all__ = [
    "SecondMomentCurve",
    "disagreement_basis",
    "mode_matrices",
    "jump_ms_rate_continuous",
    "jump_ms_rate_sampled",
    "ms_rate_continuous",
    "ms_rate_sampled",
    "second_moment_curve",
]


@dataclass(frozen=True)
class SecondMomentCurve:
    """Exact ``E[squared_disagreement_mean(y)](t_k)`` of the linearized sampled-data network.

    Attributes
    ----------
    t : ndarray, shape (num_samples+1,)
        Sample times ``k h`` [s].
    mean_square : ndarray, shape (num_samples+1,)
        ``E[ mean over pairs i < j of |y_i - y_j|^2 ]`` at t_k (the expectation of
        :func:`consensus_core.metrics.squared_disagreement_mean`), units of y squared.
    rate : float
        Asymptotic decay rate of the second moments [1/s] (:func:`ms_rate_sampled`).
    h : float
        Sample period [s].
    """

    t: np.ndarray
    mean_square: np.ndarray
    rate: float
    h: float


def disagreement_basis(N: int, r: int) -> np.ndarray:
    """``T2 = U2^T (x) I_r``, shape ((N-1) r, N r): ``d = T2 xi_hat`` drops the consensus part.

    ``U2`` (N x (N-1)) has orthonormal columns spanning ``1_N^perp``, so ``T2 T2^T = I`` and
    ``|T2 xi_hat|^2 = sum_i |xi_hat_i - mean_j xi_hat_j|^2``.
    """
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 2:
        raise ConfigError(f"expected N an integer >= 2, found {N!r}", key="N")
    if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or r < 1:
        raise ConfigError(f"expected r an integer >= 1, found {r!r}", key="r")
    U, _ = np.linalg.qr(np.column_stack([np.ones(N), np.eye(N)[:, : N - 1]]))
    return np.kron(U[:, 1:].T, np.eye(r))


def mode_matrices(design: NetworkDesign, *, h: float | None = None, channel: int = 0) -> list[np.ndarray]:
    """Per mode the disagreement-coordinate matrix: ``F_m`` (``h=None``, continuous) or ``Phi_m`` (ZOH, h).

    Built from the target (A, B) and gain K of output channel ``channel`` (SISO: the only one),
    ``design.mu`` and ``design.adjacencies`` only. After input-output decoupling each channel of a MIMO
    network (Section IV) is a jump-linear network of its own.
    """
    c = design.channels[channel]
    A, B, Kg, mu, N, r = c.target.A, c.target.B, np.asarray(c.gain.K, dtype=float), design.mu, design.N, c.r
    T2 = disagreement_basis(N, r)
    if h is None:
        Ad, BdK = A, B @ Kg
    else:
        Ad, Bd = zoh_matrices(A, B, h)
        BdK = Bd @ Kg
    return [T2 @ (np.kron(np.eye(N), Ad) - mu * np.kron(graphs.laplacian(a), BdK)) @ T2.T
            for a in design.adjacencies]


def _check_modes(F: Sequence[np.ndarray], chain: np.ndarray, what: str) -> tuple[list[np.ndarray], np.ndarray]:
    F = [np.asarray(f, dtype=float) for f in F]
    chain = np.asarray(chain, dtype=float)
    ell = len(F)
    if ell == 0:
        raise MarkovError("expected at least one mode matrix, found none")
    n = F[0].shape[0]
    for m, f in enumerate(F):
        if f.shape != (n, n):
            raise MarkovError(f"expected mode matrix {m} of shape ({n}, {n}), found {f.shape}")
    if chain.shape != (ell, ell):
        raise MarkovError(f"expected a {what} of shape ({ell}, {ell}) for {ell} modes, found {chain.shape}")
    return F, chain


def jump_ms_rate_continuous(F: Sequence[np.ndarray], Q: np.ndarray) -> float:
    """Asymptotic mean-square decay rate [1/s] of ``d' = F_sigma(t) d``, sigma a CTMC with generator Q.

    Minus the largest real part of the eigenvalues of the second-moment generator
    ``X_k -> F_k X_k + X_k F_k^T + sum_j Q_jk X_j`` (acting on ``vec X_k``, blocks k = 0..ell-1).
    """
    F, Q = _check_modes(F, Q, "generator Q")
    ell, n = len(F), F[0].shape[0]
    n2 = n * n
    I = np.eye(n)
    op = np.zeros((ell * n2, ell * n2))
    for k in range(ell):
        for j in range(ell):
            blk = Q[j, k] * np.eye(n2)
            if j == k:
                blk = blk + np.kron(F[k], I) + np.kron(I, F[k])
            op[k * n2:(k + 1) * n2, j * n2:(j + 1) * n2] = blk
    return float(-np.max(np.linalg.eigvals(op).real))


def _sampled_operator(Phi: list[np.ndarray], P: np.ndarray) -> np.ndarray:
    ell, n2 = len(Phi), Phi[0].shape[0] ** 2
    op = np.zeros((ell * n2, ell * n2))
    for i in range(ell):
        kk = np.kron(Phi[i], Phi[i])
        for j in range(ell):
            op[j * n2:(j + 1) * n2, i * n2:(i + 1) * n2] = P[i, j] * kk
    return op


def jump_ms_rate_sampled(Phi: Sequence[np.ndarray], P: np.ndarray, h: float) -> float:
    """Asymptotic mean-square decay rate [1/s] of ``d_{k+1} = Phi_{sigma_k} d_k``, sigma_k a DTMC (P).

    ``-ln(rho) / h`` with rho the spectral radius of ``X_j -> sum_i P_ij Phi_i X_i Phi_i^T``.
    """
    Phi, P = _check_modes(Phi, P, "transition matrix P")
    if not (np.isfinite(h) and h > 0):
        raise ConfigError(f"expected h a finite number > 0 [s], found {h!r}", key="h")
    rho = float(np.max(np.abs(np.linalg.eigvals(_sampled_operator(Phi, P)))))
    return float(-np.log(rho) / h)


def ms_rate_continuous(design: NetworkDesign, *, channel: int = 0) -> float:
    """Exact asymptotic mean-square disagreement rate [1/s] of the continuous-time linearized network
    (of output channel ``channel`` for a MIMO network)."""
    return jump_ms_rate_continuous(mode_matrices(design, channel=channel), design.generator)


def ms_rate_sampled(design: NetworkDesign, h: float, *, channel: int = 0) -> float:
    """Exact asymptotic mean-square disagreement rate [1/s] under the sampled-data scheme with period h
    (of output channel ``channel`` for a MIMO network)."""
    return jump_ms_rate_sampled(mode_matrices(design, h=h, channel=channel), scipy.linalg.expm(design.generator * h),
                                h)


def _initial_mode_weights(design: NetworkDesign) -> np.ndarray:
    ell = len(design.adjacencies)
    init = design.config.topology.initial_mode
    if init == "stationary":
        return np.asarray(design.stationary, dtype=float)
    w = np.zeros(ell)
    w[int(init)] = 1.0
    return w


def second_moment_curve(design: NetworkDesign, *, h: float, num_samples: int,
                        xi_hat0: np.ndarray | None = None) -> SecondMomentCurve:
    """Exact expected squared disagreement of the outputs at t_k = k h, k = 0..num_samples.

    The initial mode is ``config.topology.initial_mode`` (``"stationary"``: distributed as pi). This is
    the linearized network, which the closed loop follows exactly (feedback linearization); a
    simulator's Monte Carlo mean must converge to it (up to the integrator's error).

    Parameters
    ----------
    design : NetworkDesign
    h : float
        Sample period [s] (the zero-order hold of v).
    num_samples : int
        The index of the last sample; the curve has num_samples+1 points.
    xi_hat0 : ndarray (N, r), optional
        Initial xi_hat_i(0); default the design's (from x_i(0), phi_i(0)).

    Returns
    -------
    SecondMomentCurve
    """
    if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)) or num_samples < 0:
        raise ConfigError(f"expected num_samples an integer >= 0, found {num_samples!r}", key="num_samples")
    N, r = design.N, design.r
    xi0 = np.array([a.xi_hat0 for a in design.agents]) if xi_hat0 is None else np.asarray(xi_hat0, dtype=float)
    if xi0.shape != (N, r):
        raise ConfigError(f"expected xi_hat0 of shape ({N}, {r}), found {xi0.shape}", key="xi_hat0")
    Phi = mode_matrices(design, h=h)
    P = scipy.linalg.expm(design.generator * h)
    rate = jump_ms_rate_sampled(Phi, P, h)
    T2 = disagreement_basis(N, r)
    d0 = T2 @ xi0.reshape(-1)
    w0 = _initial_mode_weights(design)
    X = [w0[m] * np.outer(d0, d0) for m in range(len(Phi))]
    # the y entries of d: y_i is the first entry of xi_hat_i, so (U2^T (x) e_1^T) picks U2^T y
    Cy = np.kron(np.eye(N - 1), np.eye(r)[:1])
    curve = np.zeros(int(num_samples) + 1)
    ell = len(Phi)
    for k in range(int(num_samples) + 1):
        S = sum(X)
        # mean over pairs of |y_i - y_j|^2 = 2/(N-1) sum_i (y_i - ybar)^2 = 2/(N-1) |U2^T y|^2
        curve[k] = 2.0 / (N - 1) * float(np.trace(Cy @ S @ Cy.T))
        if k == num_samples:
            break
        Y = [Phi[i] @ X[i] @ Phi[i].T for i in range(ell)]
        X = [sum(P[i, j] * Y[i] for i in range(ell)) for j in range(ell)]
    t = np.arange(int(num_samples) + 1, dtype=float) * h
    return SecondMomentCurve(t=t, mean_square=curve, rate=rate, h=float(h))
