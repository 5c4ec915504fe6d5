"""Predictions of the theory a design carries: closed-loop eigenvalues, consensus speed, agreement value.

:func:`~consensus_core.design.network_design.design_network` checks Thm 1's Hurwitz condition with
:func:`disagreement_eigenvalues` and stores :func:`predict`'s numbers in ``NetworkDesign.predictions``
(the observer's poles are placed from the predicted speed), so they are part of the design; the heavier
analyses of a design (exact second moments, delayed data, exact linear responses) are :mod:`consensus_core.theory`.

* Thm 2 / proof: the eigenvalues of I_N (x) A - mu L (x) (B K) for K = sqrt(q1 r_hat) nu^T are
  {-mu gamma sqrt(q1 r_hat) B^T nu : gamma in lambda(L), gamma != 0} together with lambda(A) (each
  of lambda(A) \\ {0} once per agent).  Consensus speed (eq. 13):
  min{ mu sqrt(q1 r_hat) B^T nu Re(lambda_min(L)), lambda_min(-A) }.
* Thm 4 (eq. 36): the stated mean-square rate pi* mu sqrt(q1 r_hat) B^T nu lambda_min(L_u + L_u^T) (not a
  bound at the paper's switching rates: see :mod:`consensus_core.theory.moments`).
* Agreement value on a fixed graph: z_i = nu^T xi_hat_i obeys z_i' = v_i (because nu^T A = 0 and
  B^T nu = 1), and with w^T L = 0, sum_i w_i v_i = 0, so sum_i w_i nu^T xi_hat_i is conserved, both in
  continuous time and under the sampled-data (zero-order-hold) scheme, for any gain K. At consensus
  every xi_hat_i -> y* e_1 (the equilibrium of A), hence y* = sum_i w_i nu^T xi_hat_i(0) / nu_1.
"""

from __future__ import annotations

import numpy as np

from .closed_loop import zoh_matrices
from ..network import graphs

__all__ = [
    "network_matrix",
    "network_eigenvalues",
    "disagreement_eigenvalues",
    "consensus_speed_formula",
    "consensus_speed_numeric",
    "sampled_disagreement_rate",
    "ms_rate_stated_thm4",
    "agreement_value",
    "thm2_eigenvalues",
    "predict",
    "observer_predictions",
    "combine_channels",
]


def network_matrix(A: np.ndarray, B: np.ndarray, K: np.ndarray, mu: float, adjacency: np.ndarray) -> np.ndarray:
    """I_N (x) A - mu L (x) (B K): the linearized network's closed-loop matrix."""
    L = graphs.laplacian(adjacency)
    N = L.shape[0]
    return np.kron(np.eye(N), A) - mu * np.kron(L, B @ K)


def network_eigenvalues(A, B, K, mu, adjacency) -> np.ndarray:
    """Eigenvalues of :func:`network_matrix`, sorted by real part."""
    ev = np.linalg.eigvals(network_matrix(A, B, K, mu, adjacency))
    return ev[np.lexsort((ev.imag, ev.real))]


def thm2_eigenvalues(A, B, nu, q1, r_hat, mu, adjacency) -> np.ndarray:
    """The eigenvalue set stated in the proof of Thm 2 (with multiplicities), sorted by real part."""
    gammas = graphs.laplacian_eigenvalues(adjacency)
    L = graphs.laplacian(adjacency)
    tol = 1e-9 * max(1.0, float(np.abs(L).sum(axis=1).max()))
    btnu = float((B.T @ np.asarray(nu).reshape(-1, 1))[0, 0])
    c = mu * np.sqrt(q1 * r_hat) * btnu
    evA = np.linalg.eigvals(A)
    nonzero_A = evA[np.abs(evA) > 1e-12]
    out = []
    for g in gammas:
        out.extend(nonzero_A)
        out.append(0.0 if abs(g) <= tol else -c * g)
    out = np.asarray(out, dtype=complex)
    return out[np.lexsort((out.imag, out.real))]


def disagreement_eigenvalues(A, B, K, mu, adjacency) -> np.ndarray:
    """Union over the non-zero Laplacian eigenvalues gamma_k of lambda(A - mu gamma_k B K).

    These are the modes of xi_hat_i - xi_hat_j; the gamma = 0 block (the common mode) is excluded.
    """
    L = graphs.laplacian(adjacency)
    tol = 1e-9 * max(1.0, float(np.abs(L).sum(axis=1).max()))
    out = []
    for g in graphs.laplacian_eigenvalues(adjacency):
        if abs(g) > tol:
            out.extend(np.linalg.eigvals(A - mu * g * (B @ K)))
    return np.asarray(out, dtype=complex)


def consensus_speed_numeric(A, B, K, mu, adjacency) -> float:
    """Smallest |Re| among :func:`disagreement_eigenvalues` (1/s): the decay rate of disagreement."""
    ev = disagreement_eigenvalues(A, B, K, mu, adjacency)
    return float(np.min(-ev.real))


def consensus_speed_formula(target, mu: float, q1: float, r_hat: float, adjacency) -> float:
    """Eq. (13): min{ mu sqrt(q1 r_hat) B^T nu Re lambda_min(L), lambda_min(-A) } (1/s)."""
    btnu = float((target.B.T @ target.nu.reshape(-1, 1))[0, 0])
    lam = graphs.lambda_min_nonzero(adjacency)
    return float(min(mu * np.sqrt(q1 * r_hat) * btnu * lam.real, target.lambda_min_neg_A))


def sampled_disagreement_rate(A, B, K, mu, adjacency, h: float) -> float:
    """Decay rate (1/s) of disagreement under the sampled-data scheme (v held over each period h).

    Exact discretisation of the linearized network: xi_hat(k+1) = (I (x) Ad - mu L (x) Bd K) xi_hat(k),
    Ad = e^{Ah}, Bd = int_0^h e^{As} ds B; rate = -ln(max |eig| over disagreement modes) / h.
    """
    Ad, Bd = zoh_matrices(A, B, h)
    L = graphs.laplacian(adjacency)
    tol = 1e-9 * max(1.0, float(np.abs(L).sum(axis=1).max()))
    mags = []
    for g in graphs.laplacian_eigenvalues(adjacency):
        if abs(g) > tol:
            mags.extend(np.abs(np.linalg.eigvals(Ad - mu * g * (Bd @ K))))
    return float(-np.log(max(mags)) / h)


def ms_rate_stated_thm4(target, mu: float, q1: float, r_hat: float, adjacencies, pi) -> float:
    """Eq. (36): pi* mu sqrt(q1 r_hat) B^T nu lambda_min(L_u + L_u^T) (1/s), the rate stated for V(t)."""
    a_u = graphs.union(adjacencies)
    L_u = graphs.laplacian(a_u)
    S = L_u + L_u.T
    ev = np.linalg.eigvalsh(S)
    tol = 1e-9 * max(1.0, float(np.abs(S).max()))
    lam = float(min(e for e in ev if abs(e) > tol))
    btnu = float((target.B.T @ target.nu.reshape(-1, 1))[0, 0])
    return float(np.min(pi) * mu * np.sqrt(q1 * r_hat) * btnu * lam)


def agreement_value(nu: np.ndarray, adjacency: np.ndarray, xi_hat0: np.ndarray) -> float:
    """Predicted common output y* on a fixed graph from the initial xi_hat_i(0) (rows of ``xi_hat0``)."""
    w = graphs.left_null_vector(adjacency)
    nu = np.asarray(nu, dtype=float)
    z0 = np.asarray(xi_hat0, dtype=float) @ nu
    return float(w @ z0 / nu[0])


def predict(target, gain, *, mu: float, q1: float, r_hat: float, adjacencies, stationary, xi_hat0: np.ndarray,
            h: float) -> dict:
    """The predictions a design carries (``NetworkDesign.predictions``), assembled in one place.

    Fixed graph (one adjacency): ``predicted_speed`` (smallest |Re| of the disagreement eigenvalues),
    ``predicted_speed_formula`` (eq. 13, rank-1 gain only), ``predicted_speed_sampled`` (the exact
    zero-order-hold rate for period ``h``), ``lambda_min_L`` ([Re, Im]), ``predicted_agreement`` (from
    the conserved sum w^T nu^T xi_hat(0)). Switching: ``predicted_ms_rate_thm4`` (Thm 4's stated rate,
    rank-1 gain only). Both: ``lambda_min_neg_A``.
    """
    K = gain.K
    out: dict = {}
    if len(adjacencies) == 1:
        a = adjacencies[0]
        out["predicted_speed"] = consensus_speed_numeric(target.A, target.B, K, mu, a)
        if gain.kind == "rank1":
            out["predicted_speed_formula"] = consensus_speed_formula(target, mu, q1, r_hat, a)
        out["predicted_speed_sampled"] = sampled_disagreement_rate(target.A, target.B, K, mu, a, h)
        lam = graphs.lambda_min_nonzero(a)
        out["lambda_min_L"] = [lam.real, lam.imag]
        out["lambda_min_neg_A"] = target.lambda_min_neg_A
        out["predicted_agreement"] = agreement_value(target.nu, a, xi_hat0)
    else:
        if gain.kind == "rank1":
            out["predicted_ms_rate_thm4"] = ms_rate_stated_thm4(target, mu, q1, r_hat, adjacencies, stationary)
        out["lambda_min_neg_A"] = target.lambda_min_neg_A
    return out


def observer_predictions(predictions: dict, observer) -> dict:
    """With the observer variant on a fixed graph: the estimation error e_i = xi_hat_i - check_xi_i obeys
    e(k) = (I - L C) Ad e(k-1) whatever the network does, and the disagreement of the estimates is driven
    by the full-exchange dynamics, so the joint system is block triangular and the slower of the two sets
    of modes sets the speed.

    ``observer_error_rate`` (-max Re of the observer poles, the same at the samples since the error
    matrix has the eigenvalues exp(p h)), ``predicted_speed_observer`` and ``predicted_speed_sampled_observer``
    (min of the consensus speed and the error rate). The agreement value does not change: sum_i w_i nu^T
    xi_hat_i is still conserved, since sum_i w_i v_i = 0 for any estimates.
    """
    rate = observer.error_rate
    return {
        "observer_error_rate": rate,
        "predicted_speed_observer": min(predictions["predicted_speed"], rate),
        "predicted_speed_sampled_observer": min(predictions["predicted_speed_sampled"], rate),
    }
def combine_channels(per_channel: list[dict]) -> dict:
    """The predictions of a MIMO network (Section IV) from those of its decoupled output channels.

    After input-output decoupling each channel l is a SISO consensus network of its own, so channel l's
    predictions are :func:`predict` for its target and gain with xi_hat0 restricted to the channel.
    ``channels`` keeps them (list, channel order); ``predicted_speed*`` are the minima over the channels
    (the rate of the whole output vector's disagreement), ``predicted_agreement`` the list of the
    channels' agreement values (the common output y* in R^p), ``lambda_min_neg_A`` the minimum.
    """
    out: dict = {"channels": [dict(c) for c in per_channel]}
    for key in ("predicted_speed", "predicted_speed_formula", "predicted_speed_sampled", "lambda_min_neg_A",
                "predicted_ms_rate_thm4"):
        if all(key in c for c in per_channel):
            out[key] = float(min(c[key] for c in per_channel))
    if all("lambda_min_L" in c for c in per_channel):
        out["lambda_min_L"] = per_channel[0]["lambda_min_L"]
    if all("predicted_agreement" in c for c in per_channel):
        out["predicted_agreement"] = [float(c["predicted_agreement"]) for c in per_channel]
    return out
