"""Directed communication graphs: Laplacian, spanning tree, balance, union, left null vector.

Convention (paper, Section II.B): ``adjacency[i, j] = a_ij > 0`` iff agent ``i`` receives
information from agent ``j``, so information flows along the edge ``j -> i``. The in-degree of ``i``
is the row sum ``sum_j a_ij``, the out-degree is the column sum ``sum_j a_ji``, and the Laplacian
is ``L = D - A`` with ``D = diag(in-degrees)``. Agents are 0-based indices.

Graph properties that are combinatorial (spanning tree, roots) are computed by graph search, never
from eigenvalues, so that Lemma 1 (``rank L = N - 1`` iff a spanning tree exists) stays an
independent check. Every function checks its matrix with
:func:`~consensus_core.config.adjacency.validate_adjacency` (re-exported here).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..config.adjacency import validate_adjacency
from ..errors import AssumptionError, GraphError

__all__ = [
    "validate_adjacency",
    "laplacian",
    "in_degrees",
    "out_degrees",
    "is_balanced",
    "has_spanning_tree",
    "spanning_tree_roots",
    "union",
    "laplacian_eigenvalues",
    "lambda_min_nonzero",
    "left_null_vector",
    "check_spanning_tree",
    "check_union_assumption_a4",
]


def laplacian(adjacency: ArrayLike) -> np.ndarray:
    """Return the Laplacian ``L = D - A``, ``D = diag(in-degrees)`` (row sums of ``L`` are zero)."""
    a = validate_adjacency(adjacency)
    return np.diag(a.sum(axis=1)) - a


def in_degrees(adjacency: ArrayLike) -> np.ndarray:
    """Return ``deg_in_i = sum_j a_ij`` (row sums: the weight agent ``i`` receives)."""
    return validate_adjacency(adjacency).sum(axis=1)


def out_degrees(adjacency: ArrayLike) -> np.ndarray:
    """Return ``deg_out_i = sum_j a_ji`` (column sums: the weight agent ``i`` sends)."""
    return validate_adjacency(adjacency).sum(axis=0)


def _balance_tolerance(a: np.ndarray, atol: float) -> float:
    return atol * max(1.0, float(a.max(initial=0.0)))


def is_balanced(adjacency: ArrayLike, *, atol: float = 1e-12) -> bool:
    """Return whether ``deg_in_i == deg_out_i`` for every node.

    The comparison is ``|deg_in_i - deg_out_i| <= atol * max(1, max_ij a_ij)`` (the scale factor
    keeps the test meaningful for large weights).
    """
    a = validate_adjacency(adjacency)
    mismatch = np.abs(a.sum(axis=1) - a.sum(axis=0))
    return bool(np.all(mismatch <= _balance_tolerance(a, atol)))


def _transitive_closure(edges: np.ndarray) -> np.ndarray:
    """Reflexive-transitive closure of a boolean edge matrix: ``R[u, v]`` iff a path ``u -> v``.

    ``edges[u, v]`` means an edge ``u -> v``. Warshall's algorithm, O(n^3) but vectorised over rows.
    """
    r = np.array(edges, dtype=bool) | np.eye(edges.shape[0], dtype=bool)
    for k in range(r.shape[0]):
        r |= r[:, k : k + 1] & r[k : k + 1, :]
    return r


def _flow_reachability(a: np.ndarray) -> np.ndarray:
    """``R[u, v]`` iff information from ``u`` reaches ``v`` (edge ``j -> i`` if ``a_ij > 0``)."""
    return _transitive_closure(a.T > 0)


def _source_components(reach: np.ndarray) -> list[list[int]]:
    """Strongly connected components with no incoming edge from outside, sorted, in index order.

    A component is a source iff nothing outside it reaches it. Every finite digraph has one or more;
    the graph has a spanning tree iff it has exactly one (its nodes are then the roots).
    """
    n = reach.shape[0]
    mutual = reach & reach.T
    seen = np.zeros(n, dtype=bool)
    sources = []
    for v in range(n):
        if seen[v]:
            continue
        comp = np.flatnonzero(mutual[v])
        seen[comp] = True
        reaching = np.flatnonzero(reach[:, comp].any(axis=1))
        if np.isin(reaching, comp).all():
            sources.append(comp.tolist())
    return sources


def spanning_tree_roots(adjacency: ArrayLike) -> list[int]:
    """Return the nodes from which information reaches every node along directed paths.

    Found by graph search (transitive closure), not from eigenvalues. Empty iff the graph has no
    spanning tree; otherwise the roots form the unique source strongly connected component.
    """
    a = validate_adjacency(adjacency)
    reach = _flow_reachability(a)
    return np.flatnonzero(reach.all(axis=1)).tolist()


def has_spanning_tree(adjacency: ArrayLike) -> bool:
    """Return whether some root reaches every node along directed paths (by graph search)."""
    return len(spanning_tree_roots(adjacency)) > 0


def _spanning_tree_failure(a: np.ndarray, name: str) -> str | None:
    """Diagnostic text when ``a`` has no spanning tree, else ``None``."""
    reach = _flow_reachability(a)
    if reach.all(axis=1).any():
        return None
    sources = _source_components(reach)
    parts = []
    for comp in sources:
        unreachable = np.flatnonzero(~reach[comp[0]]).tolist()
        parts.append(f"from {comp} nodes {unreachable} are unreachable")
    return (
        f"{name}: expected a spanning tree (one group of root nodes that reaches every node), "
        f"found {len(sources)} strongly connected components with no incoming edges: "
        f"{', '.join(str(c) for c in sources)}; " + "; ".join(parts)
    )


def check_spanning_tree(
    adjacency: ArrayLike, *, assumption: str = "A1", name: str = "graph"
) -> list[int]:
    """Raise unless the graph has a spanning tree; return its roots.

    Parameters
    ----------
    adjacency : array_like, shape (N, N)
    assumption : str
        Label of the assumption being checked (``"A1"``: the fixed graph has a spanning tree).
    name : str
        Name of the graph in messages.

    Raises
    ------
    AssumptionError
        Listing the strongly connected components without incoming edges (there are 2 or more when
        the check fails) and, for each, which nodes it cannot reach.
    GraphError
        If the adjacency matrix itself is malformed.
    """
    a = validate_adjacency(adjacency, name=name)
    failure = _spanning_tree_failure(a, name)
    if failure is not None:
        raise AssumptionError(assumption, failure)
    return spanning_tree_roots(a)


def union(adjacencies: Sequence[ArrayLike]) -> np.ndarray:
    """Return the weighted union ``A_union = sum_k A_k`` of graphs on the same node set.

    With this weighting ``laplacian(union(As)) == sum_k laplacian(A_k)``, the identity used in the
    proof of Theorem 4 (``sum_k L_k = L_union``).
    """
    if len(adjacencies) == 0:
        raise GraphError("union: expected at least one adjacency matrix, found none")
    mats = [validate_adjacency(a, name=f"adjacencies[{k}]") for k, a in enumerate(adjacencies)]
    for k, m in enumerate(mats[1:], start=1):
        if m.shape != mats[0].shape:
            raise GraphError(
                f"union: expected every adjacency of shape {mats[0].shape}, found {m.shape} "
                f"for adjacencies[{k}]"
            )
    return np.sum(mats, axis=0)


def laplacian_eigenvalues(adjacency: ArrayLike) -> np.ndarray:
    """Return the eigenvalues of ``L`` as complex128, sorted by real part, then imaginary part.

    By Lemma 1 one eigenvalue is 0 and the others have positive real parts (up to rounding).
    """
    ev = np.linalg.eigvals(laplacian(adjacency)).astype(np.complex128)
    return ev[np.lexsort((ev.imag, ev.real))]


def _zero_tolerance(lap: np.ndarray) -> float:
    # The zero eigenvalue of a Laplacian is semisimple, so its computed value is off by about
    # eps * ||L||; 1e-9 * max(1, ||L||_inf) is far above that and far below any genuine eigenvalue
    # of a graph with weights of order one.
    return 1e-9 * max(1.0, float(np.abs(lap).sum(axis=1).max()))


def lambda_min_nonzero(adjacency: ArrayLike, *, tol: float | None = None) -> complex:
    """Return the Laplacian eigenvalue with the smallest real part among the non-zero ones.

    Parameters
    ----------
    adjacency : array_like, shape (N, N)
    tol : float, optional
        An eigenvalue counts as zero if ``|lambda| <= tol``. Default ``1e-9 * max(1, ||L||_inf)``.

    Returns
    -------
    complex
        Of a complex-conjugate pair, the member with non-negative imaginary part.

    Raises
    ------
    GraphError
        If every eigenvalue is zero (a graph without edges, or ``N = 1``).
    """
    lap = laplacian(adjacency)
    if tol is None:
        tol = _zero_tolerance(lap)
    ev = np.linalg.eigvals(lap).astype(np.complex128)
    nonzero = ev[np.abs(ev) > tol]
    if nonzero.size == 0:
        raise GraphError(
            f"expected at least one non-zero Laplacian eigenvalue (|lambda| > {tol:g}), found all "
            f"{ev.size} eigenvalues zero (the graph has no edges)"
        )
    re_min = nonzero.real.min()
    candidates = nonzero[nonzero.real <= re_min + tol]
    return complex(candidates[np.argmax(candidates.imag)])


def left_null_vector(adjacency: ArrayLike) -> np.ndarray:
    """Return ``w >= 0`` with ``w^T L = 0`` and ``sum(w) = 1`` for a graph with a spanning tree.

    ``w`` weights the agreement value: on a fixed graph the single-integrator network
    ``z' = -L z`` converges to ``(w^T z(0)) 1``. ``w_i > 0`` exactly on the root nodes. For a
    strongly connected balanced graph ``w = 1/N``.

    Computed as the left singular vector of ``L`` for its smallest singular value (the null space
    of ``L^T`` is one-dimensional by Lemma 1), normalised to sum 1; entries above ``-1e-9`` that are
    negative by rounding are clipped to zero.

    Raises
    ------
    GraphError
        If the graph has no spanning tree (the null space is then not one-dimensional), or if the
        computed vector fails the sign or residual check.
    """
    a = validate_adjacency(adjacency)
    failure = _spanning_tree_failure(a, "adjacency")
    if failure is not None:
        raise GraphError(failure)
    lap = np.diag(a.sum(axis=1)) - a
    u, _, _ = np.linalg.svd(lap)
    w = u[:, -1]
    w = w / w.sum()
    if w.min() < -1e-9:
        raise GraphError(
            f"left_null_vector: expected w >= 0, found min(w) = {w.min():.3e} (numerical failure)"
        )
    w = np.clip(w, 0.0, None)
    w /= w.sum()
    residual = float(np.abs(w @ lap).max())
    if residual > _zero_tolerance(lap):
        raise GraphError(
            f"left_null_vector: expected |w^T L| <= {_zero_tolerance(lap):.1e}, "
            f"found {residual:.3e}"
        )
    return w


def check_union_assumption_a4(
    adjacencies: Sequence[ArrayLike], names: Sequence[str] | None = None
) -> np.ndarray:
    """Check assumption A4 (the union graph has a spanning tree and is balanced); return the union.

    Parameters
    ----------
    adjacencies : sequence of array_like, each (N, N)
        The switched graphs ``G_1 .. G_ell``.
    names : sequence of str, optional
        Their names for messages; default ``G0, G1, ...``.

    Raises
    ------
    AssumptionError
        ``assumption == "A4"``; the message names the graphs, says which part failed (spanning tree,
        balance, or both) and, for balance, the in/out-degree mismatch of each offending node.
    GraphError
        If an adjacency is malformed or the shapes or number of names disagree.
    """
    if names is None:
        names = [f"G{k}" for k in range(len(adjacencies))]
    if len(names) != len(adjacencies):
        raise GraphError(
            f"check_union_assumption_a4: expected one name per graph ({len(adjacencies)}), "
            f"found {len(names)} names"
        )
    for a, nm in zip(adjacencies, names):
        validate_adjacency(a, name=nm)
    a_u = union(adjacencies)
    label = "union of " + ", ".join(repr(str(nm)) for nm in names)
    problems = []
    failure = _spanning_tree_failure(a_u, label)
    if failure is not None:
        problems.append(failure)
    d_in, d_out = a_u.sum(axis=1), a_u.sum(axis=0)
    bad = np.flatnonzero(np.abs(d_in - d_out) > _balance_tolerance(a_u, 1e-12))
    if bad.size:
        detail = "; ".join(f"node {i}: in {d_in[i]:g}, out {d_out[i]:g}" for i in bad)
        problems.append(f"{label}: expected balanced (in-degree == out-degree), found {detail}")
    if problems:
        raise AssumptionError("A4", " | ".join(problems))
    return a_u
