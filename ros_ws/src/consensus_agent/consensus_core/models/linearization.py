"""Input-output feedback linearization of a SISO affine agent (Section III.A), derived once with sympy.

For x_dot = f(x) + g(x) u, y = h(x) this computes the Lie derivatives L_f^k h, the relative degree r_i
(Definition 1), alpha_i = L_f^{r_i} h, beta_i = L_g L_f^{r_i - 1} h, the map x -> xi_i =
[h, L_f h, ..., L_f^{r_i - 1} h] and, when n_i > r_i, internal-dynamics coordinates eta_i chosen among
the original states so that x -> (xi_i, eta_i) is a local diffeomorphism at the initial state.

The symbolic results are turned into numpy functions here, once (the lambdify boundary); nothing
downstream calls sympy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..config import AgentSpec
from ..errors import LinearizationError

__all__ = ["lie_derivative", "LinearizedAgent", "linearize_agent"]

#: |beta(x0)| below this is treated as zero (the relative degree is then not defined at x0).
BETA_ZERO_TOL = 1e-12


def lie_derivative(phi: sp.Expr, field: sp.Matrix, states: tuple[sp.Symbol, ...]) -> sp.Expr:
    """L_field phi = (d phi / d x) field."""
    return sp.expand(sum(sp.diff(phi, s) * fk for s, fk in zip(states, field)))


def _is_zero(expr: sp.Expr) -> bool:
    if expr == 0:
        return True
    return sp.simplify(expr) == 0


@dataclass(frozen=True)
class LinearizedAgent:
    """Normal form of one agent (eq. 7) and its numeric functions.

    Attributes
    ----------
    name : str
        Agent name.
    n : int
        Plant order n_i.
    r : int
        Relative degree r_i.
    xi_exprs, alpha_expr, beta_expr, eta_states
        Symbolic results: xi_{i,k} = L_f^{k-1} h, alpha_i, beta_i, names of the states used as eta_i.
    lie_g : tuple
        L_g L_f^k h for k = 0..r_i-1 (all but the last identically zero).
    f, g, h, xi, eta, alpha, beta : callables
        Numeric functions of the state vector x (1-D array of length n, or an (n, M) array for M
        samples at once): f(x) -> (n,), g(x) -> (n,), h(x) -> scalar, xi(x) -> (r,), eta(x) -> (n-r,),
        alpha(x), beta(x) -> scalar.
    parts : callable
        parts(x) -> (f(x), g(x), alpha(x), beta(x), xi(x)) in one call (used by the integrator).
    """

    name: str
    n: int
    r: int
    states: tuple[str, ...]
    xi_exprs: tuple[sp.Expr, ...]
    alpha_expr: sp.Expr
    beta_expr: sp.Expr
    lie_g: tuple[sp.Expr, ...]
    eta_states: tuple[str, ...]
    f: Callable
    g: Callable
    h: Callable
    xi: Callable
    eta: Callable
    alpha: Callable
    beta: Callable
    parts: Callable


def _lambdify_vector(symbols: tuple[sp.Symbol, ...], exprs: list[sp.Expr]) -> Callable[[np.ndarray], np.ndarray]:
    fn = sp.lambdify([symbols], exprs, modules="numpy", cse=True)

    def call(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        out = fn(x)
        if x.ndim == 1:
            return np.array(out, dtype=float).reshape(len(exprs))
        shape = (x.shape[1],) if x.ndim == 2 else ()
        return np.array([np.broadcast_to(np.asarray(o, dtype=float), shape) for o in out])

    return call


def _lambdify_scalar(symbols: tuple[sp.Symbol, ...], expr: sp.Expr) -> Callable[[np.ndarray], float | np.ndarray]:
    vec = _lambdify_vector(symbols, [expr])

    def call(x: np.ndarray):
        out = vec(x)
        return float(out[0]) if np.asarray(x).ndim == 1 else out[0]

    return call


def linearize_agent(spec: AgentSpec) -> LinearizedAgent:
    """Derive the normal form of one SISO affine agent.

    Raises
    ------
    LinearizationError
        When L_g L_f^k h vanishes identically for every k < n (relative degree undefined), when
        beta_i(x0) = 0 (relative degree not defined at the initial state), or when no choice of eta
        makes the coordinate change non-singular at x0.
    """
    if not spec.affine:
        raise LinearizationError(spec.name, "the agent is in the general form x' = f(x, u): linearise its augmented "
                                            "agent (consensus_core.models.augmentation.augment)")
    X = spec.symbols
    n = spec.n
    f = sp.Matrix(spec.f)
    g = sp.Matrix(spec.g)
    lf = [sp.expand(spec.h)]  # lf[k] = L_f^k h
    lie_g = []
    r = None
    for k in range(n):
        lg = lie_derivative(lf[k], g, X)
        lie_g.append(lg)
        if not _is_zero(lg):
            r = k + 1
            break
        lf.append(lie_derivative(lf[k], f, X))
    if r is None:
        raise LinearizationError(
            spec.name,
            f"relative degree undefined: L_g L_f^k h is identically zero for every k = 0..{n - 1} "
            f"(n = {n}); the input never reaches the output h = {spec.h}",
        )
    beta = sp.simplify(lie_g[-1])
    alpha = lie_derivative(lf[r - 1], f, X)
    xi_exprs = tuple(lf[:r])

    beta_fn = _lambdify_scalar(X, beta)
    beta0 = beta_fn(spec.x0)
    if not np.isfinite(beta0) or abs(beta0) < BETA_ZERO_TOL:
        raise LinearizationError(
            spec.name,
            f"beta = L_g L_f^{r - 1} h = {beta} is {beta0!r} at the initial state x0 = {spec.x0.tolist()}: the "
            f"relative degree {r} is not defined there and u = (u_hat - alpha)/beta does not exist",
        )

    # eta: pick original states, greedily, that keep the Jacobian of (xi, eta) full rank at x0.
    jac_xi = sp.Matrix(xi_exprs).jacobian(sp.Matrix(X))
    jac0 = np.array(sp.lambdify([X], jac_xi, modules="numpy")(spec.x0), dtype=float).reshape(r, n)
    if np.linalg.matrix_rank(jac0) < r:
        raise LinearizationError(spec.name, f"d xi / dx has rank < r = {r} at x0; xi cannot be part of a "
                                            "coordinate change there")
    rows = [jac0]
    eta_idx: list[int] = []
    for j in range(n):
        if len(eta_idx) == n - r:
            break
        e = np.zeros((1, n))
        e[0, j] = 1.0
        trial = np.vstack(rows + [e])
        if np.linalg.matrix_rank(trial) == trial.shape[0]:
            rows.append(e)
            eta_idx.append(j)
    if len(eta_idx) != n - r:  # pragma: no cover - cannot happen when rank(jac0) = r
        raise LinearizationError(spec.name, "no internal coordinates complete xi to a diffeomorphism at x0")
    eta_states = tuple(spec.states[j] for j in eta_idx)

    f_fn = _lambdify_vector(X, list(spec.f))
    g_fn = _lambdify_vector(X, list(spec.g))
    xi_fn = _lambdify_vector(X, list(xi_exprs))
    alpha_fn = _lambdify_scalar(X, alpha)
    h_fn = _lambdify_scalar(X, spec.h)
    parts_vec = _lambdify_vector(X, list(spec.f) + list(spec.g) + [alpha, beta] + list(xi_exprs))

    def parts(x: np.ndarray):
        out = parts_vec(x)
        return out[:n], out[n:2 * n], out[2 * n], out[2 * n + 1], out[2 * n + 2:]

    def eta_fn(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return x[eta_idx] if x.ndim == 1 else x[eta_idx, :]

    return LinearizedAgent(
        name=spec.name, n=n, r=r, states=spec.states, xi_exprs=xi_exprs, alpha_expr=alpha, beta_expr=beta,
        lie_g=tuple(lie_g), eta_states=eta_states, f=f_fn, g=g_fn, h=h_fn, xi=xi_fn, eta=eta_fn,
        alpha=alpha_fn, beta=beta_fn, parts=parts,
    )
