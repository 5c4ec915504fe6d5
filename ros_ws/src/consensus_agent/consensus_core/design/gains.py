"""Cooperative gains: the rank-1 gain of Thm 2 and the full LQR gain of Thm 1.

The cooperative input of agent i is v_i = -mu * K * sum_j a_ij (xi_hat_i - xi_hat_j) with

* Thm 2 (rank 1):  K = sqrt(q1 * r_hat) * nu^T  (eq. 12), which is r_hat B^T P_1 for Q_1 = nu q1 nu^T;
* Thm 1 (full):    K = r_hat B^T P_1, P_1 the stabilising solution of
  P_1 A + A^T P_1 + Q_1 - r_hat P_1 B B^T P_1 = 0 (eq. 11).

Note: with Q_1 = nu q1 nu^T the pair (Q_1^{1/2}, A) is never observable for r > 1 (nu^T A = 0), only
detectable; P_1 = nu p_1 nu^T is then positive SEMI-definite of rank 1, the unique stabilising solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import RiccatiError

__all__ = ["GainDesign", "rank1_gain", "lqr_gain", "riccati_residual", "RICCATI_RTOL"]

#: Relative residual above which a Riccati solution is rejected.
RICCATI_RTOL = 1e-8


@dataclass(frozen=True)
class GainDesign:
    """K (1 x r), the kind, and where applicable P_1 and the Riccati residual (Frobenius norm)."""

    kind: str
    K: np.ndarray
    P1: np.ndarray
    Q1: np.ndarray
    r_hat: float
    residual: float


def riccati_residual(A: np.ndarray, B: np.ndarray, Q1: np.ndarray, r_hat: float, P1: np.ndarray) -> np.ndarray:
    """Left-hand side of eq. (11): P A + A^T P + Q - r_hat P B B^T P."""
    return P1 @ A + A.T @ P1 + Q1 - r_hat * P1 @ B @ B.T @ P1


def rank1_gain(A: np.ndarray, B: np.ndarray, nu: np.ndarray, q1: float, r_hat: float) -> GainDesign:
    """Thm 2: K = sqrt(q1 r_hat) nu^T, with P_1 = nu sqrt(q1) / (sqrt(r_hat) B^T nu) nu^T (closed form)."""
    nu = np.asarray(nu, dtype=float).reshape(-1, 1)
    btnu = float((B.T @ nu)[0, 0])
    p1 = np.sqrt(q1) / (np.sqrt(r_hat) * btnu)
    P1 = p1 * (nu @ nu.T)
    Q1 = q1 * (nu @ nu.T)
    K = np.sqrt(q1 * r_hat) * nu.T
    res = float(np.linalg.norm(riccati_residual(A, B, Q1, r_hat, P1)))
    return GainDesign(kind="rank1", K=K, P1=P1, Q1=Q1, r_hat=r_hat, residual=res)


def lqr_gain(A: np.ndarray, B: np.ndarray, Q1: np.ndarray, r_hat: float) -> GainDesign:
    """Thm 1: K = r_hat B^T P_1 from the stabilising solution of eq. (11).

    Raises
    ------
    RiccatiError
        Q1 not symmetric PSD or of the wrong shape, the solver fails, or the residual is too large.
    """
    r = A.shape[0]
    Q1 = np.asarray(Q1, dtype=float)
    if Q1.shape != (r, r):
        raise RiccatiError(f"expected Q1 of shape {r}x{r} (r = {r}), found shape {Q1.shape}")
    if not np.allclose(Q1, Q1.T, atol=1e-12 * max(1.0, np.abs(Q1).max())):
        raise RiccatiError("expected a symmetric Q1, found Q1 != Q1^T")
    if np.linalg.eigvalsh(Q1).min() < -1e-12 * max(1.0, np.abs(Q1).max()):
        raise RiccatiError(f"expected Q1 positive semi-definite, found eigenvalue {np.linalg.eigvalsh(Q1).min():.3g}")
    try:
        import scipy.linalg  # noqa: PLC0415 (lazy: a node loading a stored design needs no scipy)

        P1 = scipy.linalg.solve_continuous_are(A, B, Q1, np.array([[1.0 / r_hat]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise RiccatiError(f"no stabilising solution of P A + A^T P + Q1 - r_hat P B B^T P = 0: {exc} "
                           "(is (Q1^{1/2}, A) detectable?)") from None
    P1 = 0.5 * (P1 + P1.T)
    res = float(np.linalg.norm(riccati_residual(A, B, Q1, r_hat, P1)))
    scale = max(1.0, float(np.linalg.norm(Q1)), float(np.linalg.norm(P1)) ** 2 * r_hat)
    if not np.isfinite(res) or res > RICCATI_RTOL * scale:
        raise RiccatiError(f"Riccati residual {res:.3g} exceeds {RICCATI_RTOL:g} x {scale:.3g}")
    K = r_hat * B.T @ P1
    if np.max(np.linalg.eigvals(A - B @ K).real) >= 0:
        raise RiccatiError("the Riccati solution is not stabilising: A - B K has an eigenvalue with Re >= 0")
    return GainDesign(kind="lqr", K=K, P1=P1, Q1=Q1, r_hat=r_hat, residual=res)
