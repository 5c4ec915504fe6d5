"""Tests of consensus_core.design.compensator: the local dynamic controller (eq. 8) makes every agent's
[xi; phi] follow the identical closed loop of eq. (10)."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_core.design.closed_loop import coefficients_from_poles, companion_target
from consensus_core.design.compensator import make_compensator


def paper_A(b):
    """A of eq. (10) written out from the paper: shift matrix with last row [0, -b_2, ..., -b_r]."""
    r = len(b) + 1
    A = np.diag(np.ones(r - 1), 1)
    A[-1, :] = [0.0, *(-np.asarray(b))]
    return A


def assembled_closed_loop(comp, r_i, r):
    """[xi; phi]' = M [xi; phi] + N v from the chain of integrators (eq. 7 with u = H phi - alpha/beta, so
    xi_{r_i}' = u_hat) and phi' = D xi + E phi + G v (eq. 8); u_hat = phi_1 (r_i < r) or the static law."""
    q = r - r_i
    M = np.zeros((r, r))
    N = np.zeros((r, 1))
    M[: r_i - 1, 1:r_i] = np.eye(r_i - 1)              # xi_k' = xi_{k+1}, k < r_i
    if q > 0:
        M[r_i - 1, r_i:] = comp.H_row[0]                # xi_{r_i}' = u_hat = H_row phi = phi_1
        M[r_i:, :r_i] = comp.D
        M[r_i:, r_i:] = comp.E
        N[r_i:, :] = comp.G
    else:
        M[r_i - 1, :] = comp.static_row                 # u_hat = static_row xi + v
        N[r_i - 1, 0] = 1.0
    return M, N


CASES = [(r, r_i) for r in range(1, 6) for r_i in range(1, r + 1)]


@pytest.mark.parametrize("r, r_i", CASES)
def test_compensated_agent_has_the_identical_closed_loop(r, r_i):
    # whatever r_i, the compensated chain must be exactly (A, B) of eq. (10)
    rng = np.random.default_rng(100 * r + r_i)
    poles = tuple(-np.cumsum(rng.uniform(0.3, 1.5, r - 1)))
    target = companion_target(r, poles=poles)
    comp = make_compensator(r_i, target)
    M, N = assembled_closed_loop(comp, r_i, r)
    np.testing.assert_array_equal(M, paper_A(target.b))
    B = np.zeros((r, 1))
    B[-1, 0] = 1.0
    np.testing.assert_array_equal(N, B)
    np.testing.assert_array_equal(M, target.A)


@pytest.mark.parametrize("r, r_i", [c for c in CASES if c[1] < c[0]])
def test_matrices_have_the_papers_shapes_and_entries(r, r_i):
    # eq. (8): D = [0; ...; 0, -b_2, ..., -b_{r_i}] (q x r_i), E = shift + last row [-b_{r_i+1} ... -b_r],
    # G = e_q, H = [1/beta, 0, ..., 0] (H_row drops the 1/beta)
    b = coefficients_from_poles(tuple(-float(k) for k in range(1, r)))   # poles -1..-(r-1): distinct b_k > 0
    comp = make_compensator(r_i, companion_target(r, b=b))
    bk = {k: b[k - 2] for k in range(2, r + 1)}                          # b_k, k = 2..r
    q = r - r_i
    assert comp.order == q
    D = np.zeros((q, r_i))
    D[-1, 1:] = [-bk[k] for k in range(2, r_i + 1)]
    E = np.diag(np.ones(q - 1), 1)
    E[-1, :] = [-bk[k] for k in range(r_i + 1, r + 1)]
    G = np.zeros((q, 1))
    G[-1, 0] = 1.0
    H = np.zeros((1, q))
    H[0, 0] = 1.0
    np.testing.assert_array_equal(comp.D, D)
    np.testing.assert_array_equal(comp.E, E)
    np.testing.assert_array_equal(comp.G, G)
    np.testing.assert_array_equal(comp.H_row, H)


def test_paper_example_matrices():
    # Section V, agents 1,2,4,5 (r_i = 2, r = 3): D_i = [0, -b_2], E_i = -b_3, G_i = 1, H_i = 1/beta_i
    comp = make_compensator(2, companion_target(3, b=(2.0, 3.0)))
    np.testing.assert_array_equal(comp.D, [[0.0, -2.0]])
    np.testing.assert_array_equal(comp.E, [[-3.0]])
    np.testing.assert_array_equal(comp.G, [[1.0]])
    np.testing.assert_array_equal(comp.H_row, [[1.0]])


def test_paper_agent_3_gets_the_static_law():
    # r_i = r = 3: no compensator state; u_hat = -b_2 xi_2 - b_3 xi_3 + v
    comp = make_compensator(3, companion_target(3, b=(2.0, 3.0)))
    assert comp.order == 0
    assert comp.D.shape == (0, 3) and comp.E.shape == (0, 0) and comp.G.shape == (0, 1)
    np.testing.assert_array_equal(comp.static_row, [0.0, -2.0, -3.0])


@pytest.mark.parametrize("r_i", [0, 4, -1])
def test_relative_degree_outside_1_to_r_is_rejected(r_i):
    with pytest.raises(ValueError, match="1 <= r_i <= r = 3"):
        make_compensator(r_i, companion_target(3, b=(2.0, 3.0)))
