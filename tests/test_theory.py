"""Tests of consensus_core.design.predictions: Thm 2's eigenvalue set and speed (eq. 13), Thm 4's rate (eq. 36),
the agreement value, and the sampled-data rate, against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import linear_sum_assignment

from consensus_core.design.closed_loop import companion_target
from consensus_core.config import parse_experiment
from consensus_core.design.gains import lqr_gain, rank1_gain
from consensus_core.design.predictions import (
    agreement_value,
    consensus_speed_formula,
    consensus_speed_numeric,
    disagreement_eigenvalues,
    ms_rate_stated_thm4,
    network_eigenvalues,
    network_matrix,
    sampled_disagreement_rate,
    thm2_eigenvalues,
)
from models import paper_config, paper_switching_config

PAPER_T = companion_target(3, b=(2.0, 3.0))


def paper_adjacency():
    return parse_experiment(paper_config()).topology.graphs[0].adjacency


def laplacian(a):
    return np.diag(a.sum(axis=1)) - a


def random_spanning_tree_digraph(rng, n, extra=0.3):
    # node k > 0 receives from a random earlier node (a tree rooted at 0), plus random extra edges
    a = np.zeros((n, n))
    for k in range(1, n):
        a[k, rng.integers(0, k)] = rng.uniform(0.5, 2.0)
    more = (rng.random((n, n)) < extra) * rng.uniform(0.2, 2.0, (n, n))
    np.fill_diagonal(more, 0.0)
    a = np.where(a > 0, a, more)
    perm = rng.permutation(n)
    return a[np.ix_(perm, perm)]


def assert_same_multiset(got, expected, tol):
    got, expected = np.asarray(got, complex), np.asarray(expected, complex)
    assert got.shape == expected.shape
    cost = np.abs(got[:, None] - expected[None, :])
    rows, cols = linear_sum_assignment(cost)
    assert cost[rows, cols].max() <= tol


def left_null(a):
    # w^T L = 0, sum w = 1, computed here from scipy's null space (independent of graphs.left_null_vector)
    w = scipy.linalg.null_space(laplacian(a).T)[:, 0]
    return w / w.sum()


# ----------------------------------------------------------------------------- Thm 2 eigenvalues


def test_network_matrix_is_the_kronecker_form():
    # I_N (x) A - mu L (x) B K, written out block by block
    a = paper_adjacency()
    K = np.array([[2.0, 3.0, 1.0]])
    M = network_matrix(PAPER_T.A, PAPER_T.B, K, 0.7, a)
    L = laplacian(a)
    for i in range(5):
        for j in range(5):
            block = (PAPER_T.A if i == j else 0.0) - 0.7 * L[i, j] * PAPER_T.B @ K
            np.testing.assert_allclose(M[3 * i:3 * i + 3, 3 * j:3 * j + 3], block, rtol=1e-15, atol=0)


@pytest.mark.parametrize("mu, q1, r_hat", [(1.0, 1.0, 1.0), (0.1, 1.0, 1.0), (1.0, 10.0, 1.0), (0.37, 2.0, 0.5)])
def test_thm2_eigenvalues_for_the_paper_graph(mu, q1, r_hat):
    # proof of Thm 2: lambda = {-mu gamma sqrt(q1 r_hat) B^T nu, gamma in lambda(L) \ 0} u lambda(A) \ 0 per agent,
    # plus the 0 of the common mode
    a = paper_adjacency()
    K = rank1_gain(PAPER_T.A, PAPER_T.B, PAPER_T.nu, q1, r_hat).K
    got = network_eigenvalues(PAPER_T.A, PAPER_T.B, K, mu, a)
    c = mu * np.sqrt(q1 * r_hat)
    expected = [0.0] + [-c * g for g in (1.5, 2.0, 2.5, 3.0)] + [-1.0, -2.0] * 5  # lambda(L) = {0, 1.5, 2, 2.5, 3}
    assert_same_multiset(got, expected, 1e-6)  # -2 can be a double eigenvalue of one block (c gamma = 2)
    assert_same_multiset(thm2_eigenvalues(PAPER_T.A, PAPER_T.B, PAPER_T.nu, q1, r_hat, mu, a), expected, 1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_thm2_eigenvalues_for_random_digraphs(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 8))
    r = int(rng.integers(2, 5))
    t = companion_target(r, poles=tuple(-np.cumsum(rng.uniform(0.3, 1.5, r - 1))))
    a = random_spanning_tree_digraph(rng, n)
    q1, r_hat, mu = rng.uniform(0.2, 5.0), rng.uniform(0.2, 5.0), rng.uniform(0.05, 2.0)
    K = rank1_gain(t.A, t.B, t.nu, q1, r_hat).K
    got = np.linalg.eigvals(np.kron(np.eye(n), t.A) - mu * np.kron(laplacian(a), t.B @ K))
    assert_same_multiset(got, thm2_eigenvalues(t.A, t.B, t.nu, q1, r_hat, mu, a), 1e-8)
    assert_same_multiset(network_eigenvalues(t.A, t.B, K, mu, a), got, 1e-8)


# ---------------------------------------------------------------------------------- consensus speed


def test_paper_consensus_speed_is_one_not_one_and_a_half():
    # eq. (13) for Section V (b = (2, 3), mu = q1 = r_hat = 1): mu sqrt(q1 r_hat) B^T nu Re lambda_min(L) = 1.5
    # (as the paper says), but lambda(A) = {0, -1, -2}, so lambda_min(-A) = 1 (the paper claims 2),
    # and the speed is min{1.5, 1} = 1 (the paper claims 1.5)
    a = paper_adjacency()
    assert PAPER_T.lambda_min_neg_A == pytest.approx(1.0, abs=1e-12)
    assert consensus_speed_formula(PAPER_T, 1.0, 1.0, 1.0, a) == pytest.approx(1.0, abs=1e-12)
    # the network term alone is the paper's 1.5: with poles far to the left it is the minimum
    fast = companion_target(3, poles=(-10.0, -20.0))
    assert consensus_speed_formula(fast, 1.0, 1.0, 1.0, a) == pytest.approx(1.5, rel=1e-9)


@pytest.mark.parametrize("q1", [1.0, 10.0, 100.0])
def test_paper_speed_does_not_grow_with_q1(q1):
    # 1.5 sqrt(q1) >= 1.5 > lambda_min(-A) = 1, so the speed is 1 for every q1 >= 1 (the paper: 1.5, 2, 2)
    a = paper_adjacency()
    assert consensus_speed_formula(PAPER_T, 1.0, q1, 1.0, a) == pytest.approx(1.0, abs=1e-12)
    K = rank1_gain(PAPER_T.A, PAPER_T.B, PAPER_T.nu, q1, 1.0).K
    assert consensus_speed_numeric(PAPER_T.A, PAPER_T.B, K, 1.0, a) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("mu, speed", [(0.1, 0.15), (0.01, 0.015), (0.5, 0.75)])
def test_paper_speed_for_small_mu(mu, speed):
    # for mu < 2/3 the network term mu * 1.5 is the smaller one
    a = paper_adjacency()
    assert consensus_speed_formula(PAPER_T, mu, 1.0, 1.0, a) == pytest.approx(speed, rel=1e-12)
    K = rank1_gain(PAPER_T.A, PAPER_T.B, PAPER_T.nu, 1.0, 1.0).K
    assert consensus_speed_numeric(PAPER_T.A, PAPER_T.B, K, mu, a) == pytest.approx(speed, rel=1e-9)


@pytest.mark.parametrize("seed", range(8))
def test_speed_formula_equals_numeric_speed(seed):
    # eq. (13) against the slowest eigenvalue of A - mu gamma B K over gamma != 0, computed by eig
    rng = np.random.default_rng(50 + seed)
    n = int(rng.integers(3, 8))
    r = int(rng.integers(2, 5))
    t = companion_target(r, poles=tuple(-np.cumsum(rng.uniform(0.3, 1.5, r - 1))))
    a = random_spanning_tree_digraph(rng, n)
    q1, r_hat, mu = rng.uniform(0.2, 5.0), rng.uniform(0.2, 5.0), float(10 ** rng.uniform(-2, 0.5))
    K = rank1_gain(t.A, t.B, t.nu, q1, r_hat).K
    numeric = consensus_speed_numeric(t.A, t.B, K, mu, a)
    assert consensus_speed_formula(t, mu, q1, r_hat, a) == pytest.approx(numeric, rel=1e-8)
    # and directly from the network matrix: the smallest |Re| of the eigenvalues other than the single 0
    ev = np.linalg.eigvals(np.kron(np.eye(n), t.A) - mu * np.kron(laplacian(a), t.B @ K))
    ev = ev[np.argsort(np.abs(ev))][1:]
    assert np.min(-ev.real) == pytest.approx(numeric, rel=1e-7)


def test_disagreement_eigenvalues_exclude_the_common_mode():
    # N - 1 non-zero Laplacian eigenvalues, r eigenvalues each, all in the open left half plane
    a = paper_adjacency()
    ev = disagreement_eigenvalues(PAPER_T.A, PAPER_T.B, PAPER_T.nu.reshape(1, -1), 1.0, a)
    assert ev.shape == (4 * 3,)
    assert ev.real.max() < 0


# ------------------------------------------------------------------------------------ Thm 4 rate


def test_thm4_rate_for_the_paper_switching_config():
    # eq. (36): pi* = 1/2; G1 u G2 is the unit directed 5-ring, L_u + L_u^T is the undirected 5-cycle
    # Laplacian with eigenvalues 2 - 2 cos(2 pi k / 5), so lambda_min = 2 - 2 cos(2 pi / 5)
    cfg = parse_experiment(paper_switching_config())
    adjs = [g.adjacency for g in cfg.topology.graphs]
    rate = ms_rate_stated_thm4(PAPER_T, 1.0, 1.0, 1.0, adjs, np.array([0.5, 0.5]))
    assert rate == pytest.approx(0.5 * (2.0 - 2.0 * np.cos(2.0 * np.pi / 5.0)), rel=1e-12)
    # linear in mu sqrt(q1 r_hat) and in pi*
    assert ms_rate_stated_thm4(PAPER_T, 0.2, 4.0, 1.0, adjs, np.array([0.25, 0.75])) == pytest.approx(
        0.25 * 0.2 * 2.0 * (2.0 - 2.0 * np.cos(2.0 * np.pi / 5.0)), rel=1e-12)


# --------------------------------------------------------------------------------- agreement value


def gains_for(t, rng):
    M = rng.normal(size=(t.r, t.r))
    return [rank1_gain(t.A, t.B, t.nu, 1.0, 1.0).K, lqr_gain(t.A, t.B, M @ M.T, 1.0).K]


@pytest.mark.parametrize("seed", range(4))
def test_weighted_nu_sum_is_conserved_by_the_linear_flow(seed):
    # z_i = nu^T xi_hat_i has z_i' = v_i (nu^T A = 0, B^T nu = 1) and sum_i w_i v_i = 0 (w^T L = 0), so
    # sum_i w_i nu^T xi_hat_i(t) is constant along exp(t M), for any gain K
    rng = np.random.default_rng(seed)
    a = paper_adjacency() if seed == 0 else random_spanning_tree_digraph(rng, int(rng.integers(3, 7)))
    n = a.shape[0]
    t = PAPER_T if seed == 0 else companion_target(3, poles=(-0.8, -2.1))
    w = left_null(a)
    np.testing.assert_allclose(w @ laplacian(a), 0.0, atol=1e-12)
    for K in gains_for(t, rng):
        M = network_matrix(t.A, t.B, K, 0.8, a)
        x0 = rng.normal(size=n * t.r)
        c0 = w @ (x0.reshape(n, t.r) @ t.nu)
        for time in (0.3, 2.0, 7.5):
            xt = scipy.linalg.expm(time * M) @ x0
            assert w @ (xt.reshape(n, t.r) @ t.nu) == pytest.approx(c0, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_linear_flow_converges_to_the_agreement_value(seed):
    # at consensus every xi_hat_i -> y* e_1 (the equilibrium of A), and conservation gives
    # nu_1 y* = sum_i w_i nu^T xi_hat_i(0)
    rng = np.random.default_rng(20 + seed)
    a = paper_adjacency() if seed == 0 else random_spanning_tree_digraph(rng, int(rng.integers(3, 7)))
    n = a.shape[0]
    t = PAPER_T
    K = rank1_gain(t.A, t.B, t.nu, 1.0, 1.0).K
    mu = 1.0
    speed = consensus_speed_numeric(t.A, t.B, K, mu, a)
    x0 = rng.normal(size=(n, t.r))
    y_star = agreement_value(t.nu, a, x0)
    assert y_star == pytest.approx(left_null(a) @ (x0 @ t.nu) / t.nu[0], rel=1e-10, abs=1e-12)
    xt = scipy.linalg.expm((40.0 / speed) * network_matrix(t.A, t.B, K, mu, a)) @ x0.ravel()
    expected = np.tile([y_star, 0.0, 0.0], n)
    np.testing.assert_allclose(xt, expected, atol=1e-9)


def test_paper_agreement_value_by_hand():
    # w = [0.75, 0.25, 0, 0, 0]; xi_hat_1(0) = [1, 0, 0], xi_hat_2(0) = [-0.8, 0.2, 0] (phi = 0):
    # nu^T xi_hat = 2 and -1, so y* = (0.75 * 2 + 0.25 * (-1)) / nu_1 = 1.25 / 2 = 0.625
    x0 = np.array([[1.0, 0.0, 0.0], [-0.8, 0.2, 0.0], [0.4, 0.06, -0.1], [1.6, -0.5, 0.0], [-1.2, 0.3, 0.0]])
    assert agreement_value(PAPER_T.nu, paper_adjacency(), x0) == pytest.approx(0.625, rel=1e-12)


# ---------------------------------------------------------------------------- sampled-data rate


def test_sampled_rate_closed_form_for_rank1():
    # with K = sqrt(q1 r_hat) nu^T: a right eigenvector v of A for a pole p has nu^T v = 0, so e^{p h} stays an
    # eigenvalue of Ad - mu gamma Bd K; and nu^T Ad = nu^T, nu^T Bd = h B^T nu = h, so nu^T is a left
    # eigenvector for 1 - h mu sqrt(q1 r_hat) gamma. Rate = min(min -p, min_gamma -ln|1 - h c gamma| / h).
    a = paper_adjacency()
    K = PAPER_T.nu.reshape(1, -1)
    for mu, h in [(1.0, 0.01), (0.1, 0.01), (0.1, 0.2), (0.3, 0.05)]:
        gammas = (1.5, 2.0, 2.5, 3.0)
        expected = min(1.0, *(-np.log(abs(1.0 - h * mu * g)) / h for g in gammas))
        assert sampled_disagreement_rate(PAPER_T.A, PAPER_T.B, K, mu, a, h) == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_sampled_rate_tends_to_the_continuous_rate(seed):
    # eig(Ad - mu gamma Bd K) = 1 + h lambda + O(h^2), so the rate is the continuous one + O(h)
    rng = np.random.default_rng(70 + seed)
    a = random_spanning_tree_digraph(rng, 5)
    t = companion_target(3, poles=(-0.7, -1.9))
    M = rng.normal(size=(3, 3))
    K = lqr_gain(t.A, t.B, M @ M.T, 1.0).K
    mu = 0.2
    cont = consensus_speed_numeric(t.A, t.B, K, mu, a)
    errs = [abs(sampled_disagreement_rate(t.A, t.B, K, mu, a, h) - cont) for h in (1e-2, 1e-3, 1e-4)]
    assert errs[2] < 1e-3 * max(1.0, cont)
    assert errs[0] > errs[1] > errs[2]
