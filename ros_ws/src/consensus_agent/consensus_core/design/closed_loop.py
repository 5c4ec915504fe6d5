"""The identical linear closed loop every linearized agent is given (eqs. 9-10).

xi_hat_dot = A xi_hat + B v with A in companion form, last row [0, -b_2, ..., -b_r], so that
det(sI - A) = s^r + b_r s^{r-1} + ... + b_2 s: one pole at the origin (non-zero consensus) and the
others, chosen by the user, real and negative.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AssumptionError, ConfigError

__all__ = ["ClosedLoopTarget", "companion_target", "coefficients_from_poles", "poles_from_coefficients",
           "zoh_matrices"]

#: Tolerance for "the root is zero" decisions on characteristic roots.
ROOT_TOL = 1e-9

#: Relative coefficient distance within which s^{r-1} + b_r s^{r-2} + ... + b_2 counts as real-rooted.
REAL_ROOTS_RTOL = 1e-8


@dataclass(frozen=True)
class ClosedLoopTarget:
    """A, B of eq. (10), the coefficients b = (b_2, ..., b_r), the poles, and nu.

    ``nu`` is the left eigenvector of A for the eigenvalue 0, normalised so that B^T nu = 1
    (then nu = [b_2, b_3, ..., b_r, 1]; the paper's example has nu = [2, 3, 1]).
    """

    r: int
    b: tuple[float, ...]
    poles: tuple[float, ...]
    A: np.ndarray
    B: np.ndarray
    nu: np.ndarray

    @property
    def lambda_min_neg_A(self) -> float:
        """lambda_min(-A): the smallest non-zero real part among the eigenvalues of -A (inf when r = 1)."""
        return float(min(-p for p in self.poles)) if self.poles else float("inf")


def coefficients_from_poles(poles: tuple[float, ...]) -> tuple[float, ...]:
    """b_2..b_r of s * prod(s - p_k) = s^r + b_r s^{r-1} + ... + b_2 s."""
    c = np.poly(np.asarray(poles, dtype=float)) if poles else np.array([1.0])  # s^{r-1} + c_1 s^{r-2} + ... + c_{r-1}
    # s * (...) has coefficients [1, c_1, ..., c_{r-1}, 0]; b_k multiplies s^{k-1}.
    r = len(poles) + 1
    return tuple(float(c[r - k + 1]) for k in range(2, r + 1))


def poles_from_coefficients(b: tuple[float, ...]) -> np.ndarray:
    """Roots of s^{r-1} + b_r s^{r-2} + ... + b_2 (the non-zero poles), as complex numbers."""
    if not b:
        return np.zeros(0, dtype=complex)
    coeffs = [1.0] + [b[k] for k in range(len(b) - 1, -1, -1)]
    return np.roots(coeffs).astype(complex)


def _cluster_means(roots: np.ndarray) -> np.ndarray:
    """Each root replaced by the mean real part of its cluster (roots closer than twice their |Im|)."""
    n = len(roots)
    label = list(range(n))

    def find(i: int) -> int:
        while label[i] != i:
            i = label[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            if abs(roots[i] - roots[j]) <= 2.0 * max(abs(roots[i].imag), abs(roots[j].imag)):
                label[find(i)] = find(j)
    groups = [find(i) for i in range(n)]
    return np.array([roots[[k for k in range(n) if groups[k] == groups[i]]].real.mean() for i in range(n)])


def _real_roots_nearby(b: tuple[float, ...], roots: np.ndarray) -> np.ndarray | None:
    """Real roots of a polynomial within REAL_ROOTS_RTOL of s^{r-1} + b_r s^{r-2} + ... + b_2, or None.

    np.roots returns an m-fold real root as m roots spread by ~eps^(1/m) into the complex plane, so the
    imaginary parts alone cannot tell a repeated real root from a complex pair. Two real candidates are
    tried, the real parts and the cluster means (the mean of a cluster is well conditioned); the one whose
    polynomial reproduces the coefficients better is accepted if that backward error is small enough.
    """
    coeffs = np.array([1.0] + [b[k] for k in range(len(b) - 1, -1, -1)], dtype=float)
    scale = float(np.abs(coeffs).max())
    candidates = [roots.real, _cluster_means(roots)]
    errors = [float(np.abs(np.poly(c) - coeffs).max()) for c in candidates]
    best = int(np.argmin(errors))
    return np.sort(candidates[best]) if errors[best] <= REAL_ROOTS_RTOL * scale else None


def companion_target(r: int, *, b: tuple[float, ...] | None = None, poles: tuple[float, ...] | None = None,
                     source: str | None = None) -> ClosedLoopTarget:
    """Build the target closed loop of order r from b_2..b_r or from the r-1 non-zero poles.

    Raises
    ------
    ConfigError
        Wrong number of coefficients/poles for this r.
    AssumptionError
        A root that is not real, not negative, or a second root at the origin (b_2 = 0).
    """
    if (b is None) == (poles is None):
        raise ConfigError("expected exactly one of b or poles", source=source, key="design")
    given = b if b is not None else poles
    key = "design.b" if b is not None else "design.poles"
    if len(given) != r - 1:
        raise ConfigError(
            f"the network relative degree is r = max r_i = {r}, so expected {r - 1} "
            f"{'coefficients b_2..b_r' if b is not None else 'non-zero poles'}, found {len(given)}",
            source=source, key=key,
        )
    if poles is not None:
        roots = np.asarray(poles, dtype=float)
        b = coefficients_from_poles(tuple(float(p) for p in poles))
    else:
        computed = poles_from_coefficients(tuple(b))
        real = _real_roots_nearby(tuple(b), computed)
        if real is None:
            p = computed[int(np.argmax(np.abs(computed.imag)))]
            raise AssumptionError("poles", f"characteristic root {p:.6g} is not real; the design needs the non-zero "
                                           f"roots of s^r + b_r s^(r-1) + ... + b_2 s in R_- (eq. 9), b = {list(b)}")
        roots = real
    for p in roots:
        if abs(p) <= ROOT_TOL:
            raise AssumptionError("poles", f"a second characteristic root at 0 (b_2 = {b[0] if b else 0}); the "
                                           "closed loop must have exactly one pole at the origin")
        if p > 0:
            raise AssumptionError("poles", f"characteristic root {p:.6g} is positive; the non-zero roots must "
                                           f"be negative (eq. 9), b = {list(b)}")
    A = np.zeros((r, r))
    A[np.arange(r - 1), np.arange(1, r)] = 1.0
    A[r - 1, 1:] = -np.asarray(b, dtype=float)
    B = np.zeros((r, 1))
    B[r - 1, 0] = 1.0
    nu = np.array(list(b) + [1.0], dtype=float)
    poles_sorted = tuple(sorted(float(p) for p in roots))
    return ClosedLoopTarget(r=r, b=tuple(float(x) for x in b), poles=poles_sorted, A=A, B=B, nu=nu)


def zoh_matrices(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: ``Ad = e^{A h}``, ``Bd = int_0^h e^{A s} ds B``."""
    if not (np.isfinite(h) and h > 0):
        raise ConfigError(f"expected h a finite number > 0 [s], found {h!r}", key="h")
    r, m = A.shape[0], B.shape[1]
    M = np.zeros((r + m, r + m))
    M[:r, :r], M[:r, r:] = A * h, B * h
    import scipy.linalg  # noqa: PLC0415 (lazy: a node loading a stored design needs no scipy)

    E = scipy.linalg.expm(M)
    return E[:r, :r], E[:r, r:]
