"""The observer variant (the Remark after Thm 1): agents exchange theta_i = C xi_hat_i, not xi_hat_i.

Every linearised agent follows xi_hat' = A xi_hat + B v (eq. 10). With only theta_j = C xi_hat_j and the
cooperative input v_j of a neighbour on the wire, agent i rebuilds xi_hat_j with a Luenberger observer
(eq. obs-1 of the paper, ``check_xi' = A check_xi + B v + M (theta - C check_xi)``) and the cooperative
input uses the estimates (eq. output-ctlr). Here the observer runs at the sample instants, the way the
runtime exchanges data: with v held over each period (zero-order hold) the exact discretisation
``Ad = e^{A h}``, ``Bd`` gives the current-estimator form

    predicted  = Ad check_xi(k-1) + Bd v(k-1)
    check_xi(k) = predicted + L (theta(k) - C predicted),

whose error ``e = xi_hat - check_xi`` obeys ``e(k) = (I - L C) Ad e(k-1)`` exactly. ``L`` is placed so
that the eigenvalues of ``(I - L C) Ad`` are ``exp(p h)`` for the chosen continuous-time observer
poles p: the error decays at the samples exactly as the continuous observer with those poles would.
The continuous-time gain M of the paper (eig(A - M C) = poles) is reported too.

The estimate starts from the minimum-norm state consistent with the first measurement,
``check_xi(0) = C^+ theta(0)``. Every copy of agent j's observer (agent j's own, and one in each
out-neighbour) sees the same theta_j, v_j and starts the same, so all copies are bit-for-bit equal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import AssumptionError, ConfigError
from .closed_loop import ClosedLoopTarget, zoh_matrices

__all__ = ["ObserverDesign", "default_observer_poles", "make_observer", "observability_rank"]

#: Default observer poles are this many times faster than the fastest target pole or consensus speed.
DEFAULT_SPEED_FACTOR = 3.0


@dataclass(frozen=True)
class ObserverDesign:
    """The observer every agent runs for itself and for each in-neighbour.

    ``C`` (c x r): what is exchanged, theta = C xi_hat. ``poles``: continuous-time observer poles [1/s].
    ``h``: sample period [s]; ``Ad``, ``Bd``: ZOH of (A, B); ``L`` (r x c): current-estimator gain;
    ``M`` (r x c): the paper's continuous-time gain, eig(A - M C) = poles.
    """

    C: np.ndarray
    poles: tuple[complex, ...]
    h: float
    Ad: np.ndarray
    Bd: np.ndarray
    L: np.ndarray
    M: np.ndarray
    C_pinv: np.ndarray

    @property
    def c(self) -> int:
        """Entries of theta (rows of C)."""
        return self.C.shape[0]

    @property
    def r(self) -> int:
        return self.C.shape[1]

    @property
    def error_matrix(self) -> np.ndarray:
        """(I - L C) Ad: e(k) = error_matrix @ e(k-1)."""
        return (np.eye(self.r) - self.L @ self.C) @ self.Ad

    @property
    def error_rate(self) -> float:
        """Decay rate of the estimation error [1/s]: -max Re(poles)."""
        return float(-max(p.real for p in self.poles))

    # ------------------------------------------------------------------ the per-sample step
    def output(self, xi_hat: np.ndarray) -> np.ndarray:
        """theta = C xi_hat, shape (c,)."""
        return self.C @ xi_hat

    def initial(self, theta: np.ndarray) -> np.ndarray:
        """check_xi(0) = C^+ theta(0)."""
        return self.C_pinv @ theta

    def update(self, check_xi: np.ndarray, v: np.ndarray, theta: np.ndarray, *, steps: int = 1) -> np.ndarray:
        """check_xi(k) from check_xi(k - steps), the input v held since then, and theta(k).

        ``steps > 1`` (real time, samples of a neighbour lost on the way) predicts over the gap with the
        same v held; in lockstep and in the reference ``steps`` is always 1.
        """
        pred = check_xi
        for _ in range(steps):
            pred = self.Ad @ pred + self.Bd @ v
        return pred + self.L @ (theta - self.C @ pred)

    def to_dict(self) -> dict:
        return {
            "C": self.C.tolist(),
            "poles": [_plain(p) for p in self.poles],
            "L": self.L.tolist(),
            "M": self.M.tolist(),
            "error_rate": self.error_rate,
        }


def _plain(p: complex):
    return float(p.real) if p.imag == 0 else [float(p.real), float(p.imag)]


def observability_rank(A: np.ndarray, C: np.ndarray) -> int:
    """Rank of [C; C A; ...; C A^{r-1}]."""
    r = A.shape[0]
    blocks, row = [], C
    for _ in range(r):
        blocks.append(row)
        row = row @ A
    return int(np.linalg.matrix_rank(np.vstack(blocks)))


def default_observer_poles(target: ClosedLoopTarget, speed: float | None = None) -> tuple[float, ...]:
    """r distinct real poles -w, -1.5 w, -2 w, ... with w = 3 max(1, |target poles|, consensus speed)."""
    scale = max([1.0] + [abs(p) for p in target.poles] + ([speed] if speed is not None and np.isfinite(speed) else []))
    w = DEFAULT_SPEED_FACTOR * scale
    return tuple(-w * (1.0 + 0.5 * l) for l in range(target.r))


def _as_C(C, r: int, source: str | None) -> np.ndarray:
    key = "design.observer.C"
    if C is None:
        M = np.zeros((1, r))
        M[0, 0] = 1.0                   # theta = xi_hat_1 = y
        return M
    M = np.atleast_2d(np.asarray(C, dtype=float))
    if M.ndim != 2 or M.shape[1] != r:
        raise ConfigError(f"expected C with r = {r} columns (theta = C xi_hat, r = max r_i), found shape "
                          f"{'x'.join(str(n) for n in np.shape(C))}", source=source, key=key)
    if not np.all(np.isfinite(M)):
        raise ConfigError("expected finite entries in C", source=source, key=key)
    return M


def _as_poles(poles, r: int, c: int, source: str | None) -> tuple[complex, ...]:
    key = "design.observer.poles"
    ps = tuple(complex(p) for p in poles)
    if len(ps) != r:
        raise ConfigError(f"expected {r} observer poles (one per entry of xi_hat, r = max r_i = {r}), found "
                          f"{len(ps)}", source=source, key=key)
    for p in ps:
        if not (np.isfinite(p.real) and np.isfinite(p.imag)) or p.real >= 0:
            raise ConfigError(f"expected observer poles with negative real part, found {p:.6g}", source=source,
                              key=key)
    for p in ps:
        if p.imag != 0 and sum(1 for q in ps if q == p.conjugate()) != sum(1 for q in ps if q == p):
            raise ConfigError(f"expected complex observer poles in conjugate pairs, found {p:.6g} without "
                              f"{p.conjugate():.6g}", source=source, key=key)
        if sum(1 for q in ps if q == p) > c:
            raise ConfigError(f"observer pole {p:.6g} repeated more often than C has rows ({c}); with that many "
                              f"measured entries, pole placement needs each pole at most {c} times",
                              source=source, key=key)
    return ps


def _place(Amat: np.ndarray, C: np.ndarray, poles, source: str | None = None) -> np.ndarray:
    """Gain G with eig(Amat - G C) = poles (dual pole placement)."""
    import scipy.signal  # noqa: PLC0415 (1.4 s of imports: paid by observer designs only, not every node)

    try:
        res = scipy.signal.place_poles(Amat.T, C.T, np.asarray(poles))
    except ValueError as exc:          # e.g. poles scipy cannot place with this C
        raise ConfigError(f"cannot place the observer poles {[complex(p) for p in poles]}: {exc}",
                          source=source, key="design.observer.poles") from exc
    return np.asarray(res.gain_matrix, dtype=float).T


def make_observer(target: ClosedLoopTarget, *, h: float, C=None, poles=None, speed: float | None = None,
                  source: str | None = None) -> ObserverDesign:
    """The observer of the target closed loop (A, B) for sample period h.

    Parameters
    ----------
    target
        The identical closed loop (A, B).
    h
        Sample period [s].
    C
        theta = C xi_hat (c x r, a list of r numbers for one row); default [1, 0, ..., 0] (theta = y).
    poles
        r continuous-time observer poles [1/s]; default :func:`default_observer_poles`.
    speed
        The predicted consensus speed [1/s], used by the default poles only.

    Raises
    ------
    ConfigError
        C of the wrong shape, poles of the wrong number, not in the left half-plane, not in conjugate
        pairs, or repeated more often than C has rows.
    AssumptionError
        (A, C) not observable (the remark needs A - M C stable for some M).
    """
    r = target.r
    Cm = _as_C(C, r, source)
    rank = observability_rank(target.A, Cm)
    if rank < r:
        raise AssumptionError("observer", f"(A, C) is not observable (rank of the observability matrix {rank} < "
                                          f"r = {r}, C = {Cm.tolist()}); theta = C xi_hat must reveal all of "
                                          f"xi_hat (e.g. C = nu^T only sees the conserved mode)")
    ps = _as_poles(default_observer_poles(target, speed) if poles is None else poles, r, Cm.shape[0], source)
    Ad, Bd = zoh_matrices(target.A, target.B, h)
    Md = _place(Ad, Cm, [np.exp(p * h) for p in ps], source)
    L = np.linalg.solve(Ad, Md)            # (I - L C) Ad is similar to Ad - Ad L C = Ad - Md C
    M = _place(target.A, Cm, ps, source)
    import scipy.linalg  # noqa: PLC0415 (lazy: a node loading a stored design needs no scipy)

    return ObserverDesign(C=Cm, poles=ps, h=float(h), Ad=Ad, Bd=Bd, L=L, M=M,
                          C_pinv=scipy.linalg.pinv(Cm))
