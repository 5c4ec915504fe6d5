"""Local dynamic compensator of agent i (eq. 8) and the static law for r_i = r.

For r_i < r the compensator state phi_i in R^{r - r_i} obeys

    phi_dot = D_i xi_i + E_i phi_i + G_i v_i,      u_i = H_i phi_i - alpha_i / beta_i,

with H_i = [1/beta_i, 0, ..., 0]. For r_i = r there is no compensator; the static law
u_i = (-alpha_i - b_2 xi_{i,2} - ... - b_r xi_{i,r} + v_i) / beta_i gives the same closed loop.
Either way xi_hat_i = [xi_i; phi_i] follows xi_hat_dot = A xi_hat + B v exactly (eq. 10).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .closed_loop import ClosedLoopTarget

__all__ = ["Compensator", "make_compensator"]


@dataclass(frozen=True)
class Compensator:
    """Matrices of eq. (8) for one agent; ``H_row`` is H_i without the 1/beta_i factor.

    When ``order == 0`` (r_i = r), D, E, G are empty and ``static_row`` (the last row of A) is used:
    u_hat = static_row @ xi + v.
    """

    r_i: int
    r: int
    D: np.ndarray
    E: np.ndarray
    G: np.ndarray
    H_row: np.ndarray
    static_row: np.ndarray

    @property
    def order(self) -> int:
        """Dimension of phi_i, r - r_i."""
        return self.r - self.r_i


def make_compensator(r_i: int, target: ClosedLoopTarget) -> Compensator:
    """D_i, E_i, G_i, H_i of eq. (8) for an agent of relative degree r_i (1 <= r_i <= r)."""
    r = target.r
    if not 1 <= r_i <= r:
        raise ValueError(f"expected 1 <= r_i <= r = {r}, found r_i = {r_i}")
    q = r - r_i
    b_full = np.concatenate([[0.0], np.asarray(target.b, dtype=float)])  # b_full[k-1] = b_k, b_1 = 0
    D = np.zeros((q, r_i))
    E = np.zeros((q, q))
    G = np.zeros((q, 1))
    H_row = np.zeros((1, q))
    if q > 0:
        D[q - 1, :] = -b_full[:r_i]                # [0, -b_2, ..., -b_{r_i}]
        E[np.arange(q - 1), np.arange(1, q)] = 1.0
        E[q - 1, :] = -b_full[r_i:r]               # [-b_{r_i+1}, ..., -b_r]
        G[q - 1, 0] = 1.0
        H_row[0, 0] = 1.0
    static_row = -b_full[:r].copy()                # last row of A
    return Compensator(r_i=r_i, r=r, D=D, E=E, G=G, H_row=H_row, static_row=static_row)
