"""Input-output feedback linearization of an affine agent, derived once with sympy.

SISO (Section III.A): for x_dot = f(x) + g(x) u, y = h(x) this computes the Lie derivatives L_f^k h,
the relative degree r_i (Definition 1), alpha_i = L_f^{r_i} h, beta_i = L_g L_f^{r_i - 1} h, the map
x -> xi_i = [h, L_f h, ..., L_f^{r_i - 1} h] and, when n_i > r_i, internal-dynamics coordinates eta_i
chosen among the original states so that x -> (xi_i, eta_i) is a local diffeomorphism at the initial state.

MIMO (Section IV): for x_dot = f(x) + G(x) u, y = h(x) in R^p, u in R^{m_i} (m_i >= p), the same per
output channel l: the extended vector relative degree {r_i1, ..., r_ip} (Definition 3: condition (i)
L_{g_j} L_f^k h_l = 0 for every input j and k < r_il - 1, checked symbolically; condition (ii)
rank Pi_i = p, checked at the initial state), alpha_check_i = [L_f^{r_il} h_l]_l (p,), the decoupling
matrix Pi_i = [L_{g_j} L_f^{r_il - 1} h_l]_{l,j} (p x m_i, eq. collected-eq) and xi_i =
[xi_i^1; ...; xi_i^p], xi_i^l = [h_l, ..., L_f^{r_il - 1} h_l]. The decoupling controller
u = Pi^T (Pi Pi^T)^{-1} (u_check - alpha_check) (eq. mimo-aff-decoupled-ctlr) is
:func:`decoupling_input`. A SISO agent is the case p = m_i = 1 (Pi = beta).

The symbolic results are turned into numpy functions here (the lambdify boundary; each is generated
on its first call, so what a run never calls costs nothing); nothing downstream calls sympy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..config.specs import AgentSpec
from ..errors import LinearizationError
from ..lazy import lazy_module
from .frozen import GeneratedCode, thaw

sp = lazy_module("sympy")  # imported by the first derivation; a loaded design does not need it

__all__ = ["lie_derivative", "LinearizedAgent", "linearize_agent", "decoupling_input"]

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
        Relative degree r_i (SISO); MIMO: kappa_i = sum_l r_il, the length of xi_i.
    xi_exprs, alpha_expr, beta_expr, eta_states
        Symbolic results: xi_{i,k} = L_f^{k-1} h, alpha_i, beta_i, names of the states used as eta_i.
        MIMO: xi_exprs concatenates the channels, alpha_expr is the tuple alpha_check_i (p), beta_expr
        the p x m_i sympy Matrix Pi_i.
    lie_g : tuple
        L_g L_f^k h for k = 0..r_i-1 (all but the last identically zero); MIMO: one tuple per channel
        of the rows [L_{g_j} L_f^k h_l]_j.
    f, g, h, xi, eta, alpha, beta : callables
        Numeric functions of the state vector x (1-D array of length n, or an (n, M) array for M
        samples at once): f(x) -> (n,), g(x) -> (n,), h(x) -> scalar, xi(x) -> (r,), eta(x) -> (n-r,),
        alpha(x), beta(x) -> scalar. MIMO (one state): g(x) -> (n, m), h(x) -> (p,), alpha(x) -> (p,),
        beta(x) -> Pi(x), (p, m).
    parts : callable
        parts(x) -> (f(x), g(x), alpha(x), beta(x), xi(x)) in one call (used by the integrator).
    p, m, rs
        Outputs, inputs, and the (extended vector) relative degree (r_i1, ..., r_ip).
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
    p: int = 1
    m: int = 1
    rs: tuple[int, ...] = ()

    @property
    def mimo(self) -> bool:
        """More than one output or input (the decoupling matrix Pi_i is not a scalar)."""
        return self.p > 1 or self.m > 1

    @property
    def channel_slices(self) -> tuple[slice, ...]:
        """Where channel l's xi_i^l sits in xi_i (length r_il each)."""
        rs = self.rs or (self.r,)
        offs = np.concatenate([[0], np.cumsum(rs)]).astype(int)
        return tuple(slice(int(offs[l]), int(offs[l + 1])) for l in range(len(rs)))


class _Lambdified:
    """x -> [e(x) for e in exprs] as a float array: ``sympy.lambdify`` (numpy, CSE) run on the first call.

    Lazy, so a design whose agents run the compiled step (:mod:`consensus_core.simulation.compiled_step`)
    lambdifies only what it calls (beta_i, checked at every sample; ``AgentStepper`` calls what its engine
    needs when it is built, so no sympy call happens inside a sample), and picklable: the expressions are
    kept and, once the function has been generated, the source sympy generated for it
    (:class:`~consensus_core.models.frozen.GeneratedCode`). After loading, a function with its source is
    rebuilt from that source with numpy alone (no sympy: the same code, so the same numbers); one without
    is lambdified again from the expressions (thawed first when the design was stored without sympy
    objects, :mod:`consensus_core.models.frozen`).
    """

    __slots__ = ("symbols", "exprs", "code", "_fn")

    def __init__(self, symbols: tuple[sp.Symbol, ...], exprs: list[sp.Expr]) -> None:
        self.symbols = tuple(symbols)
        self.exprs = list(exprs)
        self.code: GeneratedCode | None = None
        self._fn = None

    def __getstate__(self):
        return self.symbols, self.exprs, self.code

    def __setstate__(self, state) -> None:
        if len(state) == 2:
            (self.symbols, self.exprs), self.code = state, None
        else:
            self.symbols, self.exprs, self.code = state
        self._fn = None

    @property
    def generated(self) -> bool:
        """The numeric function exists in this process (generated or rebuilt from its source)."""
        return self._fn is not None

    def function(self):
        """The numeric function: rebuilt from the stored source, else generated by ``sympy.lambdify``."""
        fn = self._fn
        if fn is None:
            if self.code is not None:
                fn = self.code.function()
            else:
                fn = sp.lambdify([thaw(self.symbols)], thaw(self.exprs), modules="numpy", cse=True)
                self.code = GeneratedCode.of(fn)
            self._fn = fn
        return fn

    def __call__(self, x: np.ndarray) -> np.ndarray:
        fn = self._fn
        if fn is None:
            fn = self.function()
        x = np.asarray(x, dtype=float)
        out = fn(x)
        if x.ndim == 1:
            return np.array(out, dtype=float).reshape(len(self.exprs))
        shape = (x.shape[1],) if x.ndim == 2 else ()
        return np.array([np.broadcast_to(np.asarray(o, dtype=float), shape) for o in out])


class _Scalar:
    """The one entry of a one-expression :class:`_Lambdified` (a float for one state)."""

    __slots__ = ("vec",)

    def __init__(self, vec: _Lambdified) -> None:
        self.vec = vec

    def __getstate__(self):
        return self.vec

    def __setstate__(self, state) -> None:
        self.vec = state

    def __call__(self, x: np.ndarray):
        out = self.vec(x)
        return float(out[0]) if np.asarray(x).ndim == 1 else out[0]


class _Reshaped:
    """A :class:`_Lambdified` matrix, row-major, reshaped to ``shape`` (+ the M states of a batch)."""

    __slots__ = ("vec", "shape")

    def __init__(self, vec: _Lambdified, shape: tuple[int, ...]) -> None:
        self.vec, self.shape = vec, tuple(shape)

    def __getstate__(self):
        return self.vec, self.shape

    def __setstate__(self, state) -> None:
        self.vec, self.shape = state

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.vec(x).reshape(self.shape + np.shape(x)[1:])


class _Parts:
    """parts(x) -> (f, g, alpha, beta, xi) from one :class:`_Lambdified` of all of them."""

    __slots__ = ("vec", "n", "m", "p")

    def __init__(self, vec: _Lambdified, n: int, m: int, p: int) -> None:
        self.vec, self.n, self.m, self.p = vec, n, m, p

    def __getstate__(self):
        return self.vec, self.n, self.m, self.p

    def __setstate__(self, state) -> None:
        self.vec, self.n, self.m, self.p = state

    def __call__(self, x: np.ndarray):
        n, m, p = self.n, self.m, self.p
        out = self.vec(x)
        if p == 1 and m == 1:
            return out[:n], out[n:2 * n], out[2 * n], out[2 * n + 1], out[2 * n + 2:]
        rest = out.shape[1:]
        a = n + n * m
        return (out[:n], out[n:a].reshape((n, m) + rest), out[a:a + p],
                out[a + p:a + p + p * m].reshape((p, m) + rest), out[a + p + p * m:])


class _Eta:
    """eta_i(x): the states chosen as internal coordinates."""

    __slots__ = ("idx",)

    def __init__(self, idx: list[int]) -> None:
        self.idx = list(idx)

    def __getstate__(self):
        return self.idx

    def __setstate__(self, state) -> None:
        self.idx = state

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return x[self.idx] if x.ndim == 1 else x[self.idx, :]


def _lambdify_vector(symbols: tuple[sp.Symbol, ...], exprs: list[sp.Expr]) -> Callable[[np.ndarray], np.ndarray]:
    return _Lambdified(symbols, exprs)


def _lambdify_scalar(symbols: tuple[sp.Symbol, ...], expr: sp.Expr) -> Callable[[np.ndarray], float | np.ndarray]:
    return _Scalar(_Lambdified(symbols, [expr]))


def decoupling_input(alpha, Pi, u_check):
    """u = Pi^dagger (u_check - alpha_check) (eq. mimo-aff-decoupled-ctlr), Pi^dagger = Pi^T (Pi Pi^T)^{-1}.

    Pi^dagger is the Moore-Penrose right inverse: of all u with Pi u = u_check - alpha_check it is the
    one of minimum Euclidean norm (for m_i = p it is Pi^{-1}). One state: alpha (p,), Pi (p, m),
    u_check (p,) -> u (m,). SISO (p = m = 1, scalars): (u_check - alpha) / beta.
    """
    if np.ndim(Pi) == 0:
        return (u_check - alpha) / Pi
    e = np.asarray(u_check, dtype=float) - alpha
    M = Pi @ Pi.T
    if M.shape == (2, 2):  # Cramer's rule: the same solution, without np.linalg.solve's call overhead
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        w = np.array([M[1, 1] * e[0] - M[0, 1] * e[1], M[0, 0] * e[1] - M[1, 0] * e[0]]) / det
    else:
        w = np.linalg.solve(M, e)
    return Pi.T @ w


def _channel_relative_degree(spec: AgentSpec, l: int, f: sp.Matrix, G: sp.Matrix) -> tuple[int, list, list]:
    """r_il of Definition 3 (i) (Definition 1 when p = m = 1): the first k with a row
    [L_{g_j} L_f^k h_l]_j not identically zero; returns (r_il, [L_f^k h_l]_{k <= r_il - 1}, rows)."""
    X = spec.symbols
    n, m, p = spec.n, G.shape[1], spec.p
    h = spec.outputs[l]
    lf = [sp.expand(h)]  # lf[k] = L_f^k h_l
    rows = []
    for k in range(n):
        row = tuple(lie_derivative(lf[k], G[:, j], X) for j in range(m))
        rows.append(row)
        if not all(_is_zero(e) for e in row):
            return k + 1, lf, rows
        lf.append(lie_derivative(lf[k], f, X))
    if p == 1 and m == 1:
        raise LinearizationError(
            spec.name,
            f"relative degree undefined: L_g L_f^k h is identically zero for every k = 0..{n - 1} "
            f"(n = {n}); the input never reaches the output h = {h}",
        )
    raise LinearizationError(
        spec.name,
        f"output channel {l} (h_{l + 1} = {h}): relative degree undefined (Definition 3): L_(g_j) L_f^k h_{l + 1} "
        f"is identically zero for every input j = 1..{m} and k = 0..{n - 1} (n = {n}); no input reaches this output")


def linearize_agent(spec: AgentSpec) -> LinearizedAgent:
    """Derive the normal form of one affine agent (SISO eq. 7; MIMO eq. mimo-linearized).

    Raises
    ------
    LinearizationError
        When L_g L_f^k h vanishes identically for every k < n (relative degree undefined; MIMO: for
        some output channel, naming it), when beta_i(x0) = 0 (SISO: relative degree not defined at the
        initial state), when rank Pi_i(x0) < p (MIMO: Definition 3 (ii) fails at x0; the rank found is
        named), or when no choice of eta makes the coordinate change non-singular at x0.
    """
    if not spec.affine:
        raise LinearizationError(spec.name, "the agent is in the general form x' = f(x, u): linearise its augmented "
                                            "agent (consensus_core.models.augmentation.augment)")
    X = spec.symbols
    n, p, m = spec.n, spec.p, spec.m
    siso = p == 1 and m == 1
    f = sp.Matrix(spec.f)
    G = spec.input_matrix
    rs, xi_list, alpha_list, Pi_rows, lie_g = [], [], [], [], []
    for l in range(p):
        r_l, lf, rows = _channel_relative_degree(spec, l, f, G)
        rs.append(r_l)
        xi_list.extend(lf[:r_l])
        alpha_list.append(lie_derivative(lf[r_l - 1], f, X))
        Pi_rows.append([sp.simplify(e) for e in rows[-1]])
        lie_g.append(tuple(row[0] for row in rows) if siso else tuple(rows))
    r = sum(rs)
    xi_exprs = tuple(xi_list)
    Pi = sp.Matrix(Pi_rows)

    if siso:
        beta, alpha = Pi[0, 0], alpha_list[0]
        beta_fn = _lambdify_scalar(X, beta)
        beta0 = beta_fn(spec.x0)
        if not np.isfinite(beta0) or abs(beta0) < BETA_ZERO_TOL:
            raise LinearizationError(
                spec.name,
                f"beta = L_g L_f^{r - 1} h = {beta} is {beta0!r} at the initial state x0 = {spec.x0.tolist()}: the "
                f"relative degree {r} is not defined there and u = (u_hat - alpha)/beta does not exist",
            )
    else:
        beta, alpha = Pi, tuple(alpha_list)
        beta_fn = _Reshaped(_lambdify_vector(X, list(Pi)), (p, m))   # Pi_i(x), (p, m) (or (p, m, M))

        Pi0 = beta_fn(spec.x0)
        if not np.all(np.isfinite(Pi0)):
            raise LinearizationError(spec.name, f"the decoupling matrix Pi_i = {Pi.tolist()} is not finite at the "
                                                f"initial state x0 = {spec.x0.tolist()}: {Pi0.tolist()}")
        sv = np.linalg.svd(Pi0, compute_uv=False)
        rank = int(np.sum(sv > BETA_ZERO_TOL * max(1.0, float(sv[0]))))
        if rank < p:
            raise LinearizationError(
                spec.name,
                f"rank Pi_i(x0) = {rank} < p = {p} at the initial state x0 = {spec.x0.tolist()} (Definition 3 (ii)): "
                f"the extended vector relative degree {tuple(rs)} is not defined there and the decoupling controller "
                f"u = Pi^T (Pi Pi^T)^-1 (u_check - alpha_check) does not exist; Pi_i = {Pi.tolist()}, Pi_i(x0) = "
                f"{np.round(Pi0, 12).tolist()}, singular values {sv.tolist()}")

    # eta: pick original states, greedily, that keep the Jacobian of (xi, eta) full rank at x0.
    if r > n:
        raise LinearizationError(spec.name, f"sum of the relative degrees kappa_i = {r} exceeds n = {n}: xi cannot "
                                            "be part of a coordinate change")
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
    xi_fn = _lambdify_vector(X, list(xi_exprs))
    G_flat = list(G)  # row-major n x m (the single-input g when m = 1)
    if siso:
        g_fn = _lambdify_vector(X, list(spec.g))
        alpha_fn = _lambdify_scalar(X, alpha)
        h_fn = _lambdify_scalar(X, spec.h)
    else:
        g_fn = _Reshaped(_lambdify_vector(X, G_flat), (n, m))      # G_i(x), (n, m) (or (n, m, M))

        alpha_fn = _lambdify_vector(X, list(alpha))
        h_fn = _lambdify_vector(X, list(spec.outputs))
    parts = _Parts(_lambdify_vector(X, list(spec.f) + G_flat + list(alpha_list) + list(Pi) + list(xi_exprs)),
                   n, m, p)
    eta_fn = _Eta(eta_idx)

    return LinearizedAgent(
        name=spec.name, n=n, r=r, states=spec.states, xi_exprs=xi_exprs, alpha_expr=alpha, beta_expr=beta,
        lie_g=lie_g[0] if siso else tuple(lie_g), eta_states=eta_states, f=f_fn, g=g_fn, h=h_fn, xi=xi_fn,
        eta=eta_fn, alpha=alpha_fn, beta=beta_fn, parts=parts, p=p, m=m, rs=tuple(rs),
    )
