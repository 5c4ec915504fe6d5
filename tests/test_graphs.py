"""Tests of consensus_core.network.graphs against closed forms, Lemma 1 and independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from consensus_core.errors import AssumptionError, ConsensusError, GraphError
from consensus_core.network.graphs import (
    check_spanning_tree,
    check_union_assumption_a4,
    has_spanning_tree,
    in_degrees,
    is_balanced,
    lambda_min_nonzero,
    laplacian,
    laplacian_eigenvalues,
    left_null_vector,
    out_degrees,
    spanning_tree_roots,
    union,
    validate_adjacency,
)


def directed_cycle(n: int, weight: float = 1.0) -> np.ndarray:
    """Agent i receives from agent i-1 (mod n)."""
    a = np.zeros((n, n))
    a[np.arange(n), (np.arange(n) - 1) % n] = weight
    return a


def random_digraph(rng: np.random.Generator, n: int, density: float) -> np.ndarray:
    a = (rng.random((n, n)) < density) * rng.uniform(0.5, 2.0, (n, n))
    np.fill_diagonal(a, 0.0)
    return a


def match_spectra(computed: np.ndarray, expected: np.ndarray, tol: float) -> None:
    """Every expected eigenvalue has a distinct computed eigenvalue within tol."""
    assert computed.shape == expected.shape
    dist = np.abs(computed[:, None] - expected[None, :])
    nearest = dist.argmin(axis=0)
    assert dist[nearest, np.arange(expected.size)].max() < tol
    assert np.unique(nearest).size == expected.size


# ----------------------------------------------------------------------------------- Laplacian


def test_laplacian_rows_sum_to_zero_and_annihilate_ones():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = random_digraph(rng, 6, 0.4)
        lap = laplacian(a)
        # L = D - A with D the in-degrees: L 1 = 0 exactly up to rounding (Lemma 1)
        np.testing.assert_allclose(lap @ np.ones(6), 0.0, atol=1e-12)
        np.testing.assert_allclose(np.diag(lap), a.sum(axis=1))
        np.testing.assert_array_equal(lap - np.diag(np.diag(lap)), -a)


def test_degrees_follow_paper_convention():
    # agent 1 receives from 0 (weight 2), agent 2 receives from 0 (weight 3) and 1 (weight 5)
    a = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 5.0, 0.0]])
    np.testing.assert_array_equal(in_degrees(a), [0.0, 2.0, 8.0])
    np.testing.assert_array_equal(out_degrees(a), [5.0, 5.0, 0.0])
    assert not is_balanced(a)
    assert is_balanced(directed_cycle(5, 0.7))


def test_union_laplacian_is_sum_of_laplacians():
    # the identity sum_k L_k = L_union used in the proof of Theorem 4
    rng = np.random.default_rng(1)
    mats = [random_digraph(rng, 5, 0.3) for _ in range(3)]
    np.testing.assert_allclose(laplacian(union(mats)), sum(laplacian(m) for m in mats), atol=1e-14)


# --------------------------------------------------------------------------------- eigenvalues


@pytest.mark.parametrize("n, weight", [(3, 1.0), (5, 2.5), (8, 0.3)])
def test_directed_cycle_eigenvalues_closed_form(n, weight):
    # L = a (I - P), P the cyclic shift: eigenvalues a (1 - exp(2 pi i k / n)), k = 0..n-1
    expected = weight * (1.0 - np.exp(2j * np.pi * np.arange(n) / n))
    ev = laplacian_eigenvalues(directed_cycle(n, weight))
    match_spectra(ev, expected, 1e-10)
    assert np.all(np.diff(ev.real) >= -1e-12)  # sorted by real part
    # smallest non-zero real part: k = 1 and k = n-1, a (1 - cos(2 pi / n)) +- i a sin(2 pi / n)
    lam = lambda_min_nonzero(directed_cycle(n, weight))
    theta = 2 * np.pi / n
    assert lam == pytest.approx(weight * (1 - np.cos(theta)) + 1j * weight * np.sin(theta))


def test_dag_eigenvalues_are_in_degrees():
    # i receives only from j < i: L is lower triangular, so its eigenvalues are its diagonal
    rng = np.random.default_rng(2)
    a = np.tril(rng.uniform(0.5, 2.0, (6, 6)), k=-1) * (rng.random((6, 6)) < 0.6)
    ev = laplacian_eigenvalues(a)
    np.testing.assert_allclose(np.sort(ev.real), np.sort(a.sum(axis=1)), atol=1e-12)
    np.testing.assert_allclose(ev.imag, 0.0, atol=1e-12)


def test_lambda_min_nonzero_undirected_path():
    # undirected path on n nodes, unit weights: eigenvalues 2 - 2 cos(pi k / n), k = 0..n-1
    n = 6
    a = np.zeros((n, n))
    idx = np.arange(n - 1)
    a[idx, idx + 1] = a[idx + 1, idx] = 1.0
    assert lambda_min_nonzero(a) == pytest.approx(2 - 2 * np.cos(np.pi / n), abs=1e-12)


def test_lambda_min_nonzero_without_edges_is_an_error():
    with pytest.raises(GraphError, match="non-zero Laplacian eigenvalue"):
        lambda_min_nonzero(np.zeros((3, 3)))


# ------------------------------------------------------------------------------- spanning tree


def test_has_spanning_tree_agrees_with_lemma1_rank():
    # Lemma 1: L has a single zero eigenvalue iff the graph has a spanning tree; the zero eigenvalue
    # of a Laplacian is semisimple, so this is rank(L) == N - 1. The graph search never uses L.
    rng = np.random.default_rng(3)
    outcomes = []
    for trial in range(200):
        n = int(rng.integers(2, 9))
        a = random_digraph(rng, n, float(rng.uniform(0.05, 0.5)))
        expected = np.linalg.matrix_rank(laplacian(a)) == n - 1
        assert has_spanning_tree(a) == expected, (trial, a)
        outcomes.append(expected)
    assert 40 < sum(outcomes) < 160  # both cases are exercised


def test_roots_are_the_support_of_the_left_null_vector():
    # independent characterisation: w_i > 0 exactly on the root component
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(200):
        a = random_digraph(rng, 7, 0.2)
        if not has_spanning_tree(a):
            continue
        w = left_null_vector(a)
        assert spanning_tree_roots(a) == np.flatnonzero(w > 1e-9).tolist()
        checked += 1
    assert checked > 20


def test_spanning_tree_roots_small_cases():
    chain = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # 0 -> 1 -> 2
    assert spanning_tree_roots(chain) == [0]
    assert check_spanning_tree(chain) == [0]
    assert spanning_tree_roots(directed_cycle(4)) == [0, 1, 2, 3]
    assert spanning_tree_roots(np.zeros((1, 1))) == [0]


def test_forest_with_two_roots_names_both_components():
    # two trees: 0 -> 1 and {2 <-> 3} -> 4
    a = np.zeros((5, 5))
    a[1, 0] = 1.0
    a[2, 3] = a[3, 2] = 1.0
    a[4, 3] = 1.0
    assert not has_spanning_tree(a)
    assert spanning_tree_roots(a) == []
    with pytest.raises(AssumptionError, match="assumption A1 failed") as info:
        check_spanning_tree(a, name="G_fixed")
    msg = str(info.value)
    assert info.value.assumption == "A1"
    assert "G_fixed" in msg
    assert "[0], [2, 3]" in msg
    assert "from [0] nodes [2, 3, 4] are unreachable" in msg
    assert "from [2, 3] nodes [0, 1] are unreachable" in msg
    with pytest.raises(GraphError, match="spanning tree"):
        left_null_vector(a)


# ---------------------------------------------------------------------------- left null vector


def test_left_null_vector_two_nodes_closed_form():
    # L = [[a, -a], [-b, b]] (a = a_01, b = a_10): w^T L = 0 gives w = [b, a] / (a + b)
    a01, a10 = 2.0, 3.0
    w = left_null_vector(np.array([[0.0, a01], [a10, 0.0]]))
    np.testing.assert_allclose(w, [a10 / (a01 + a10), a01 / (a01 + a10)], rtol=1e-12)
    # leader 0 that nobody informs: all the weight is on it
    leader = np.array([[0.0, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(left_null_vector(leader), [1.0, 0.0], atol=1e-15)


def test_left_null_vector_residual_and_agreement_value():
    rng = np.random.default_rng(5)
    for _ in range(10):
        a = random_digraph(rng, 6, 0.5)
        if not has_spanning_tree(a):
            continue
        lap = laplacian(a)
        w = left_null_vector(a)
        assert w.min() >= 0.0
        assert w.sum() == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(w @ lap, 0.0, atol=1e-12)
        # z' = -L z converges to (w^T z0) 1 (independent: matrix exponential at a long time)
        lam2 = lambda_min_nonzero(a).real
        z0 = rng.normal(size=6)
        z_end = expm(-lap * 40.0 / lam2) @ z0  # exp(-40) of the slowest mode remains
        np.testing.assert_allclose(z_end, w @ z0, atol=1e-9)


def test_left_null_vector_of_balanced_strongly_connected_graph_is_uniform():
    # balanced: 1^T L = out - in = 0, so w = 1/N; sum of a cycle and a reversed weighted cycle
    a = directed_cycle(5, 1.5) + directed_cycle(5, 0.4).T
    assert is_balanced(a)
    np.testing.assert_allclose(left_null_vector(a), np.full(5, 0.2), atol=1e-14)


# -------------------------------------------------------------------------------- assumption A4


def test_a4_passes_for_unbalanced_parts_with_balanced_union():
    # as in the paper's Section VI example: neither part is balanced nor has a spanning tree
    g1 = np.zeros((4, 4))
    g1[1, 0] = g1[3, 2] = 1.0  # 0 -> 1, 2 -> 3
    g2 = np.zeros((4, 4))
    g2[2, 1] = g2[0, 3] = 1.0  # 1 -> 2, 3 -> 0
    for g in (g1, g2):
        assert not is_balanced(g) and not has_spanning_tree(g)
    # union: the directed cycle 0 -> 1 -> 2 -> 3 -> 0, balanced and strongly connected
    a_union = check_union_assumption_a4([g1, g2], ["G1", "G2"])
    np.testing.assert_array_equal(a_union, directed_cycle(4))


def test_a4_unbalanced_union_names_graphs_and_nodes():
    g1 = np.zeros((3, 3))
    g1[1, 0] = 1.0  # 0 -> 1
    g2 = np.zeros((3, 3))
    g2[2, 1] = 2.0  # 1 -> 2 : spanning tree rooted at 0, but not balanced
    with pytest.raises(AssumptionError, match="assumption A4 failed") as info:
        check_union_assumption_a4([g1, g2], ["ring_a", "ring_b"])
    msg = str(info.value)
    assert "'ring_a', 'ring_b'" in msg
    assert "balanced" in msg and "spanning tree" not in msg
    assert "node 0: in 0, out 1" in msg
    assert "node 1: in 1, out 2" in msg
    assert "node 2: in 2, out 0" in msg


def test_a4_reports_both_failures():
    g1 = np.zeros((3, 3))
    g1[1, 0] = 1.0  # node 2 isolated
    with pytest.raises(AssumptionError) as info:
        check_union_assumption_a4([g1], ["only"])
    assert "spanning tree" in str(info.value) and "balanced" in str(info.value)


def test_a4_names_must_match():
    with pytest.raises(GraphError, match="one name per graph"):
        check_union_assumption_a4([np.zeros((2, 2))], ["a", "b"])


# ------------------------------------------------------------------------------------ validation


@pytest.mark.parametrize(
    "bad, fragment",
    [
        (np.zeros((2, 3)), "found shape (2, 3)"),
        (np.zeros((2, 2, 2)), "found shape (2, 2, 2)"),
        (np.zeros((0, 0)), "found shape (0, 0)"),
        (np.array([[0.0, -1.0], [1.0, 0.0]]), "found a[0, 1] = -1.0"),
        (np.array([[0.0, np.nan], [1.0, 0.0]]), "found nan at [0, 1]"),
        (np.array([[0.0, np.inf], [1.0, 0.0]]), "found inf at [0, 1]"),
        (np.array([[0.0, 1.0], [1.0, 2.0]]), "no self-loops), found a[i, i] != 0 at nodes [1]"),
        (np.array([[0, 1j], [1, 0]]), "found complex"),
        (np.array([["a", "b"], ["c", "d"]]), "expected a numeric matrix"),
    ],
)
def test_validate_adjacency_errors(bad, fragment):
    with pytest.raises(GraphError) as info:
        validate_adjacency(bad, name="G_bad")
    assert fragment in str(info.value)
    assert str(info.value).startswith("G_bad: expected")
    assert isinstance(info.value, (ValueError, ConsensusError))


def test_validate_adjacency_returns_float_copy():
    raw = [[0, 1], [2, 0]]
    a = validate_adjacency(raw)
    assert a.dtype == np.float64
    a[0, 1] = 5.0
    assert raw[0][1] == 1


def test_union_shape_mismatch():
    with pytest.raises(GraphError, match=r"found \(3, 3\) for adjacencies\[1\]"):
        union([np.zeros((2, 2)), np.zeros((3, 3))])
    with pytest.raises(GraphError, match="found none"):
        union([])
