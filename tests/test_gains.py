"""Tests of consensus_core.design.gains against closed forms and Riccati residuals (Thm 1, Thm 2 and its proof)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from consensus_core.design.closed_loop import companion_target
from consensus_core.errors import RiccatiError
from consensus_core.design.gains import lqr_gain, rank1_gain, riccati_residual

# (q1, r_hat, non-zero poles): the paper's design first
CASES = [(1.0, 1.0, (-1.0, -2.0)), (10.0, 1.0, (-1.0, -2.0)), (100.0, 0.5, (-1.0, -2.0)), (0.3, 4.0, (-0.5,)),
         (2.0, 0.1, (-0.7, -1.3, -4.0)), (1e-3, 1e3, (-1.0, -2.5, -3.0, -6.0))]


def residual(A, B, Q, r_hat, P):
    # eq. (11) written out here: P A + A^T P + Q - r_hat P B B^T P
    return P @ A + A.T @ P + Q - r_hat * P @ B @ B.T @ P


def closed_form_P1(nu, B, q1, r_hat):
    # proof of Thm 2: P_1 = nu sqrt(q1) / (sqrt(r_hat) B^T nu) nu^T
    nu = nu.reshape(-1, 1)
    return nu @ nu.T * np.sqrt(q1) / (np.sqrt(r_hat) * (B.T @ nu).item())


@pytest.mark.parametrize("q1, r_hat, poles", CASES)
def test_rank1_gain_is_the_lqr_gain_for_q1_nu_nu_t(q1, r_hat, poles):
    # Thm 2: with Q1 = nu q1 nu^T the LQR gain r_hat B^T P_1 is sqrt(q1 r_hat) nu^T; scipy's stabilising
    # CARE solution (R = 1/r_hat) is the independent answer
    t = companion_target(len(poles) + 1, poles=poles)
    Q1 = q1 * np.outer(t.nu, t.nu)
    P = scipy.linalg.solve_continuous_are(t.A, t.B, Q1, np.array([[1.0 / r_hat]]))
    scale = max(1.0, np.linalg.norm(Q1))
    assert np.linalg.norm(residual(t.A, t.B, Q1, r_hat, P)) <= 1e-12 * scale   # scipy's answer is a solution
    g = rank1_gain(t.A, t.B, t.nu, q1, r_hat)
    np.testing.assert_allclose(g.K, r_hat * t.B.T @ P, rtol=1e-9, atol=1e-9 * np.abs(g.K).max())
    np.testing.assert_allclose(g.K, np.sqrt(q1 * r_hat) * t.nu.reshape(1, -1), rtol=1e-15)
    np.testing.assert_allclose(P, closed_form_P1(t.nu, t.B, q1, r_hat), rtol=1e-8, atol=1e-9 * np.abs(P).max())


@pytest.mark.parametrize("q1, r_hat, poles", CASES)
def test_rank1_design_record(q1, r_hat, poles):
    # P1 is the closed form, rank 1 and PSD; its residual is ~0 (nu^T A = 0 makes eq. (11) reduce to
    # q1 - r_hat (B^T nu)^2 p1^2 = 0); Q1 = nu q1 nu^T
    t = companion_target(len(poles) + 1, poles=poles)
    g = rank1_gain(t.A, t.B, t.nu, q1, r_hat)
    assert g.kind == "rank1" and g.r_hat == r_hat
    np.testing.assert_allclose(g.P1, closed_form_P1(t.nu, t.B, q1, r_hat), rtol=1e-14)
    np.testing.assert_allclose(g.Q1, q1 * np.outer(t.nu, t.nu), rtol=1e-15)
    assert np.linalg.matrix_rank(g.P1) == 1
    assert np.linalg.eigvalsh(g.P1).min() >= -1e-12 * np.abs(g.P1).max()
    scale = max(1.0, np.linalg.norm(g.Q1))
    assert g.residual <= 1e-12 * scale
    assert np.linalg.norm(residual(t.A, t.B, g.Q1, r_hat, g.P1)) <= 1e-12 * scale


def test_paper_rank1_gain():
    # Section V: q1 = r_hat = 1, nu = [2, 3, 1] -> K = [2, 3, 1]; P_1 = nu nu^T (B^T nu = 1)
    t = companion_target(3, b=(2.0, 3.0))
    g = rank1_gain(t.A, t.B, t.nu, 1.0, 1.0)
    np.testing.assert_array_equal(g.K, [[2.0, 3.0, 1.0]])
    np.testing.assert_array_equal(g.P1, np.outer([2, 3, 1], [2, 3, 1]))


@pytest.mark.parametrize("seed", range(6))
def test_lqr_gain_residual_and_stability_for_random_q1(seed):
    # Thm 1 with a random full-rank Q1 = M M^T: residual of eq. (11) ~ 0, P1 > 0, A - B K Hurwitz
    rng = np.random.default_rng(seed)
    r = int(rng.integers(2, 6))
    t = companion_target(r, poles=tuple(-np.cumsum(rng.uniform(0.3, 1.5, r - 1))))
    M = rng.normal(size=(r, r))
    Q1 = M @ M.T
    r_hat = float(10 ** rng.uniform(-1, 1))
    g = lqr_gain(t.A, t.B, Q1, r_hat)
    res = residual(t.A, t.B, Q1, r_hat, g.P1)
    assert np.linalg.norm(res) <= 1e-10 * max(1.0, np.linalg.norm(Q1), r_hat * np.linalg.norm(g.P1) ** 2)
    np.testing.assert_allclose(riccati_residual(t.A, t.B, Q1, r_hat, g.P1), res, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g.K, r_hat * t.B.T @ g.P1, rtol=1e-14)
    np.testing.assert_array_equal(g.P1, g.P1.T)
    assert np.linalg.eigvalsh(g.P1).min() > 0
    assert np.linalg.eigvals(t.A - t.B @ g.K).real.max() < 0


@pytest.mark.parametrize("q, r_hat, b2", [(1.0, 1.0, 1.0), (100.0, 100.0, 1.0), (3.0, 0.2, 2.5)])
def test_lqr_gain_closed_form_for_r_2(q, r_hat, b2):
    # r = 2, A = [[0, 1], [0, -b2]], Q1 = diag(q, 0): eq. (11) entrywise gives p12 = sqrt(q / r_hat) and
    # r_hat p22^2 + 2 b2 p22 - 2 p12 = 0, so K = r_hat [p12, p22] = [sqrt(q r_hat), -b2 + sqrt(b2^2 + 2 sqrt(q r_hat))]
    t = companion_target(2, b=(b2,))
    g = lqr_gain(t.A, t.B, np.diag([q, 0.0]), r_hat)
    k1 = np.sqrt(q * r_hat)
    np.testing.assert_allclose(g.K, [[k1, -b2 + np.sqrt(b2**2 + 2 * k1)]], rtol=1e-9)


@pytest.mark.parametrize("q1, r_hat, poles", CASES)
def test_lqr_gain_with_nu_q1_nu_t_equals_rank1_gain(q1, r_hat, poles):
    t = companion_target(len(poles) + 1, poles=poles)
    g = lqr_gain(t.A, t.B, q1 * np.outer(t.nu, t.nu), r_hat)
    k = rank1_gain(t.A, t.B, t.nu, q1, r_hat)
    np.testing.assert_allclose(g.K, k.K, rtol=1e-9, atol=1e-9 * np.abs(k.K).max())
    np.testing.assert_allclose(g.P1, k.P1, rtol=1e-8, atol=1e-9 * np.abs(k.P1).max())


# ---------------------------------------------------------------------------------- refusals


def paper_AB():
    t = companion_target(3, b=(2.0, 3.0))
    return t.A, t.B


@pytest.mark.parametrize("Q1, what", [
    (np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "symmetric"),
    (np.diag([1.0, -1.0, 1.0]), "positive semi-definite"),
    (np.eye(2), "shape"),
    (np.ones(3), "shape"),
    (np.eye(3)[None], "shape"),
])
def test_bad_q1_raises_riccati_error(Q1, what):
    A, B = paper_AB()
    with pytest.raises(RiccatiError, match=what):
        lqr_gain(A, B, Q1, 1.0)


@pytest.mark.parametrize("Q1", [np.zeros((3, 3)), np.diag([0.0, 1.0, 1.0])])
def test_undetectable_zero_mode_has_no_stabilising_solution(Q1):
    # the eigenvalue 0 of A (right eigenvector e_1) is unobserved by these Q1 (Q1 e_1 = 0), so no P makes
    # A - B K Hurwitz; the result must be an error, never an unstabilising gain
    A, B = paper_AB()
    with pytest.raises(RiccatiError):
        lqr_gain(A, B, Q1, 1.0)


def test_riccati_error_is_a_runtime_error():
    assert issubclass(RiccatiError, RuntimeError)
