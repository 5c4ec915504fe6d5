"""Adjacency matrices checked: the one validator every layer uses (the loader, the graph functions of
:mod:`consensus_core.network.graphs`, the wire's topology decoder).

Convention (paper, Section II.B): ``adjacency[i, j] = a_ij > 0`` iff agent ``i`` receives information
from agent ``j``. It lives with the configuration because loading an experiment file is the first
place a matrix is checked, and the configuration imports nothing above it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..errors import GraphError

__all__ = ["validate_adjacency"]


def validate_adjacency(adjacency: ArrayLike, *, name: str = "adjacency",
                       labels: Sequence[str] | None = None) -> np.ndarray:
    """Check a weighted adjacency matrix and return it as a float64 copy.

    Parameters
    ----------
    adjacency : array_like, shape (N, N)
        ``a_ij >= 0``; ``a_ij > 0`` iff agent ``i`` receives from agent ``j``.
    name : str
        How the matrix is called in error messages (e.g. the graph's name in the config).
    labels : sequence of str, optional
        Names of the nodes (e.g. agent names), added to the messages next to their indices.

    Returns
    -------
    ndarray, shape (N, N), float64
        A new array; the input is never modified.

    Raises
    ------
    GraphError
        If the matrix is not a non-empty square 2-D array of finite, real, non-negative numbers with
        a zero diagonal (self-loops ``a_ii != 0`` are rejected: they do not enter ``L`` and are
        almost always an indexing mistake).
    """
    raw = np.asarray(adjacency)
    if np.iscomplexobj(raw):
        raise GraphError(f"{name}: expected real weights, found complex dtype {raw.dtype}")
    try:
        a = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GraphError(f"{name}: expected a numeric matrix, found dtype {raw.dtype}") from exc
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] == 0:
        raise GraphError(
            f"{name}: expected a non-empty square (N, N) matrix, found shape {a.shape}"
        )
    bad = np.argwhere(~np.isfinite(a))
    if bad.size:
        i, j = bad[0]
        raise GraphError(
            f"{name}: expected finite weights, found {a[i, j]} at [{i}, {j}]"
            f" ({len(bad)} non-finite entries)"
        )
    def who(*idx: int) -> str:
        if labels is None or len(labels) != a.shape[0]:
            return ""
        return " (" + ", ".join(repr(str(labels[k])) for k in idx) + ")"

    bad = np.argwhere(a < 0)
    if bad.size:
        i, j = bad[0]
        raise GraphError(
            f"{name}: expected non-negative weights a_ij >= 0, found a[{i}, {j}] = {a[i, j]}{who(i, j)}"
            f" ({len(bad)} negative entries)"
        )
    loops = np.flatnonzero(np.diag(a))
    if loops.size:
        raise GraphError(
            f"{name}: expected a zero diagonal (no self-loops), found a[i, i] != 0 at nodes "
            f"{loops.tolist()}{who(*loops.tolist())}"
        )
    return a
