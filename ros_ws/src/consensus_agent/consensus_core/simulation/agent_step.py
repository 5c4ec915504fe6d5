"""One agent over one sample: the code the agent node and the centralised reference both run.

The integrated state of agent i is s_i = [x_i; phi_i]. Over [t_k, t_k + h) the cooperative input v_i
is held (zero-order hold); the plant, the linearizing feedback u_i = (u_hat_i - alpha_i) / beta_i
(evaluated at every Runge-Kutta stage) and the compensator phi_i (eq. 8) are integrated with
``substeps`` classical RK4 steps of size h / substeps.

MIMO agents (Section IV): phi_i = [phi_i^1; ...; phi_i^p] (one compensator per output channel),
v_i in R^p, and the feedback is the decoupling controller u_i = Pi_i^T (Pi_i Pi_i^T)^{-1}
(u_check_i - alpha_check_i) (eq. mimo-aff-decoupled-ctlr,
:func:`~consensus_core.models.linearization.decoupling_input`), u_check_{i,l} the channel-l
compensator output; xi_hat_i = [xi_i^1; phi_i^1; ...; xi_i^p; phi_i^p].

Engines: one-state calls (:meth:`AgentStepper.advance`, ``xi_hat``, ``output``, ``plant_input``) run
the agent's compiled fused step (:mod:`.compiled_step`, C via the system compiler, cached) when it is
available, else the numpy code of this module (``AgentStepper.engine`` says which). The numpy
:meth:`~AgentStepper.derivative` / :meth:`~AgentStepper.integrate` stay the readable statement of the
dynamics, the fallback, and the vectorised batch path; the two engines agree to round-off.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import NamedTuple

import numpy as np

from ..design import AgentDesign, NetworkDesign
from ..errors import SimulationError
from ..models.linearization import decoupling_input
from .compiled_step import CompiledAgent, try_load_compiled

__all__ = ["AgentStepper", "NeighbourData", "cooperative_input", "drop_stale", "gather_neighbours",
           "gather_impaired", "impaired_input", "prepare_for_nodes",
           "BETA_WARN_FRACTION", "BETA_ERROR_FRACTION"]

#: Run-time validity of the linearizing feedback u = (u_hat - alpha)/beta along a trajectory, relative to
#: |beta_i(x0)| (checked at every sample): below BETA_WARN_FRACTION a warning (once per agent), at or below
#: BETA_ERROR_FRACTION, or with the sign of beta_i(x0) lost (a crossing between two samples), a
#: SimulationError naming the agent, beta and t.
BETA_WARN_FRACTION = 1e-2
BETA_ERROR_FRACTION = 1e-9


class NeighbourData(NamedTuple):
    """What :func:`gather_neighbours` found for one sample.

    ``xi_hat``: j -> xi_hat_j of the active in-neighbours that are available (ascending j);
    ``active``: every j with a_ij > 0 among the candidates; ``missing``: the active j not available.
    """

    xi_hat: dict[int, np.ndarray]
    active: tuple[int, ...]
    missing: tuple[int, ...]

    @property
    def complete(self) -> bool:
        """Every active in-neighbour is available."""
        return not self.missing


def gather_neighbours(a_row: np.ndarray, candidates: Iterable[int],
                      lookup: Callable[[int], np.ndarray | None]) -> NeighbourData:
    """The in-neighbours' xi_hat that enter v_i at one sample: the one call the reference and the agent
    node (both time modes) make.

    Parameters
    ----------
    a_row : row i of the adjacency in force at t_k (a_ij, length N).
    candidates : the j that can ever be in-neighbours of i (the union of the graph set).
    lookup : j -> xi_hat_j(t_k) or None when it is not available. The reference passes its array of
        xi_hat; lockstep passes the sample-k buffer (and waits while ``missing`` is not empty); real
        time passes the newest sample received (a missing neighbour is left out of the sum).
    """
    found: dict[int, np.ndarray] = {}
    active, missing = [], []
    for j in sorted(candidates):
        if a_row[j] > 0:
            active.append(j)
            xi = lookup(j)
            if xi is None:
                missing.append(j)
            else:
                found[j] = xi
    return NeighbourData(found, tuple(active), tuple(missing))


def cooperative_input(K: np.ndarray, mu: float, a_row: np.ndarray, xi_hat_i: np.ndarray,
                      neighbours: Mapping[int, np.ndarray]) -> np.ndarray:
    """v_i = -mu K sum_j a_ij (xi_hat_i - xi_hat_j) (eqs. 11, 12, 35), shape (1,) (MIMO: (p,)).

    Parameters
    ----------
    K : (1, r) gain row (MIMO: the block-diagonal p x sum_l r_l gain of the channels).
    mu : coupling strength.
    a_row : row i of the active adjacency (a_ij, length N).
    xi_hat_i : own xi_hat at t_k.
    neighbours : j -> xi_hat_j at t_k for the in-neighbours that are available. Entries with a_ij = 0
        are ignored; the sum runs over j in ascending order (so every caller gets identical bits).
    """
    acc = np.zeros_like(xi_hat_i, dtype=float)
    for j in sorted(neighbours):
        a = a_row[j]
        if a != 0.0:
            acc += a * (xi_hat_i - neighbours[j])
    return -mu * (K @ acc)


def gather_impaired(a_row: np.ndarray, candidates: Iterable[int], view, k: int,
                    lookup_at: Callable[[int, int], np.ndarray | None]) -> NeighbourData:
    """:func:`gather_neighbours` through the impairment layer: at sample k the xi_hat_j of sample
    ``view.index(j, k)`` (:class:`~consensus_core.network.impairments.DelayedView`), the one call the
    reference and the lockstep node make. ``lookup_at(j, m)``: xi_hat_j(t_m) or None if not (yet) here."""
    return gather_neighbours(a_row, candidates, lambda j: lookup_at(j, view.index(j, k)))


def impaired_input(K: np.ndarray, mu: float, a_row: np.ndarray, xi_hat_i: np.ndarray,
                   neighbours: Mapping[int, np.ndarray], *, view, k: int,
                   own_at: Callable[[int], np.ndarray]) -> np.ndarray:
    """v_i through the impairment layer (``neighbours`` from :func:`gather_impaired`).

    ``view.model == "neighbour"``: v_i = -mu K sum_j a_ij (xi_hat_i(k) - xi_hat_j(m_ij)) (own current value;
    exactly :func:`cooperative_input`); ``"difference"``: v_i = -mu K sum_j a_ij (xi_hat_i(m_ij) -
    xi_hat_j(m_ij)), the whole difference at the delayed sample m_ij = ``view.index(j, k)``, with
    ``own_at(m)`` = agent i's own xi_hat(t_m). Ascending j, as :func:`cooperative_input`.
    """
    if view.model == "neighbour":
        return cooperative_input(K, mu, a_row, xi_hat_i, neighbours)
    acc = np.zeros_like(xi_hat_i, dtype=float)
    for j in sorted(neighbours):
        a = a_row[j]
        if a != 0.0:
            acc += a * (own_at(view.index(j, k)) - neighbours[j])
    return -mu * (K @ acc)


def drop_stale(row: np.ndarray, xi_hat: dict[int, np.ndarray], stale) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """Real-time ``stale_policy: drop``: the row and neighbour data without the ``stale`` j, the remaining
    weights scaled so that their sum is the sum over every available neighbour (the agent's coupling gain
    sum_j a_ij is kept). With no fresh neighbour left, v_i = 0 (nothing to couple to)."""
    fresh = {j: x for j, x in xi_hat.items() if j not in set(stale)}
    total = sum(row[j] for j in xi_hat)
    kept = sum(row[j] for j in fresh)
    out = np.array(row, dtype=float)
    if kept > 0:
        for j in fresh:
            out[j] = row[j] * (total / kept)
    return out, fresh



class AgentStepper:
    """Plant + feedback linearization + local compensator(s) of one agent, advanced one sample at a time.

    Parameters
    ----------
    agent : AgentDesign
        From :func:`consensus_core.design.design_network`.
    h : float
        Sample period [s].
    substeps : int
        RK4 steps per sample.
    engine : {"compiled", "numpy"}, optional
        Force an engine; default ``CONSENSUS_STEP`` (auto: compiled when a C compiler works).

    Raises
    ------
    CompilationError
        ``engine="compiled"`` (or ``CONSENSUS_STEP=compiled``) and the step cannot be compiled.
    """

    def __init__(self, agent: AgentDesign, *, h: float, substeps: int, engine: str | None = None) -> None:
        self.agent = agent
        self.name = agent.name
        self.h = float(h)
        self.substeps = int(substeps)
        self.n = agent.lin.n          # integrated plant states (an augmented agent's input included)
        self.n_x = agent.n_x          # the plant's own states x_i
        self.augmented = agent.augmented
        self.q = agent.q
        self.mimo = agent.lin.mimo
        self.p = len(agent.comps)
        self._parts = agent.lin.parts
        self._xi_slices = agent.lin.channel_slices
        offs = np.concatenate([[0], np.cumsum([c.order for c in agent.comps])]).astype(int)
        self._phi_slices = tuple(slice(int(offs[l]), int(offs[l + 1])) for l in range(self.p))
        self._D = tuple(c.D for c in agent.comps)
        self._E = tuple(c.E for c in agent.comps)
        self._G = tuple(c.G[:, 0] for c in agent.comps)
        self._static_row = tuple(c.static_row for c in agent.comps)
        # MIMO: per channel (l, xi slice, phi slice) of the channels with / without a compensator
        chans = list(zip(range(self.p), self._xi_slices, self._phi_slices))
        self._dynamic = tuple(c for c in chans if c[2].stop > c[2].start)
        self._static = tuple(c for c in chans if c[2].stop == c[2].start)
        self._beta0 = self._singularity(agent.s0[: self.n])
        #: the first time |beta_i| (MIMO: the smallest singular value of Pi_i) fell below BETA_WARN_FRACTION
        #: times its value at x0 (a message naming agent, value and t), or None; the node logs and reports it
        self.beta_warning: str | None = None
        self._compiled: CompiledAgent | None = try_load_compiled(agent, h=self.h, substeps=self.substeps,
                                                                 engine=engine)
        self.engine = "compiled" if self._compiled is not None else "numpy"
        if self._compiled is None:
            # the numeric functions are lambdified on first use (models.linearization): generate the ones
            # the numpy step calls now, so that no sympy call happens inside a sample (a node's callback)
            x0 = agent.s0[: self.n]
            self._parts(x0)
            agent.lin.xi(x0)
            agent.lin.h(x0)

    # ---------------------------------------------------------------- state views
    def initial_state(self) -> np.ndarray:
        """s_i(0) = [x_i(0); phi_i(0)]."""
        return self.agent.s0.copy()

    def state_from(self, x, u, phi) -> np.ndarray:
        """s_i from what an AgentState carries (x_i, u_i, phi_i): [x; phi], or [x; u; phi] for an augmented
        agent (whose input is a state). The inverse of :meth:`plant_state`, :meth:`plant_input` (augmented)
        and :meth:`compensator_state`; a restarted agent resumes from its last published sample with it.

        Raises
        ------
        SimulationError
            Wrong lengths or non-finite values (named).
        """
        parts = [("x", x, self.n_x)] + ([("u", u, 1)] if self.augmented else []) + [("phi", phi, self.q)]
        out = []
        for what, val, size in parts:
            arr = np.asarray(val, dtype=float).reshape(-1)
            if arr.size != size or not np.all(np.isfinite(arr)):
                raise SimulationError(f"agent {self.name!r}: expected {what} of {size} finite numbers, "
                                      f"found {arr.tolist()}")
            out.append(arr)
        return np.concatenate(out)

    def xi_hat(self, s: np.ndarray) -> np.ndarray:
        """xi_hat_i = [xi_i(x_i); phi_i], length r (MIMO: [xi_i^l; phi_i^l] for l = 1..p)."""
        if self._compiled is not None and np.ndim(s) == 1:
            return self._compiled.xi_hat(s)
        xi, phi = self.agent.lin.xi(s[: self.n]), s[self.n:]
        if self.p == 1:
            return np.concatenate([xi, phi])
        return np.concatenate([part for sx, sp_ in zip(self._xi_slices, self._phi_slices)
                               for part in (xi[sx], phi[sp_])])

    def plant_state(self, s: np.ndarray) -> np.ndarray:
        """x_i (the plant's states, without an augmented agent's input state)."""
        return s[: self.n_x]

    def compensator_state(self, s: np.ndarray) -> np.ndarray:
        """phi_i."""
        return s[self.n:]

    def output(self, s: np.ndarray) -> np.ndarray:
        """y_i = h_i(x_i), shape (1,) (MIMO: (p,))."""
        if self._compiled is not None and np.ndim(s) == 1:
            return self._compiled.output(s)
        if self.mimo:
            return np.asarray(self.agent.lin.h(s[: self.n]), dtype=float).reshape(self.p)
        return np.array([self.agent.lin.h(s[: self.n])])

    def plant_input(self, s: np.ndarray, v: np.ndarray) -> np.ndarray:
        """u_i at state s with cooperative input v, shape (1,) (MIMO: (m_i,)): the linearising feedback
        (affine agent) or the input state (augmented agent, whose feedback sets u' = w instead)."""
        if self._compiled is not None and np.ndim(s) == 1:
            return self._compiled.plant_input(s, v)
        if self.augmented:
            return s[self.n_x: self.n_x + 1].copy()
        _, _, alpha, beta, xi = self._parts(s[: self.n])
        if self.mimo:
            return decoupling_input(alpha, beta, self._u_hat(xi, s[self.n:], np.asarray(v, dtype=float)))
        return np.array([(float(self._u_hat(xi, s[self.n:], float(v[0]))) - alpha) / beta])

    # ---------------------------------------------------------------- dynamics
    def _u_hat(self, xi: np.ndarray, phi: np.ndarray, v):
        """The new input of the linearised agent: u_hat (SISO) or u_check in R^p (MIMO, v of shape (p,))."""
        if not self.mimo:
            if self.q > 0:
                return phi[0]
            return self._static_row[0] @ xi + v
        out = np.empty(self.p)
        for l, _, sp_ in self._dynamic:
            out[l] = phi[sp_.start]
        for l, sx, _ in self._static:
            out[l] = self._static_row[l] @ xi[sx] + v[l]
        return out

    def derivative(self, s: np.ndarray, v) -> np.ndarray:
        """d/dt [x; phi] for a held cooperative input v.

        Works on one state (s of shape (n + q,), v a float) and on M states at once (s of shape
        (n + q, M), v of shape (M,)): the batch engine and this class share the dynamics. MIMO agents:
        one state only, v of shape (p,).
        """
        x, phi = s[: self.n], s[self.n:]
        f, g, alpha, beta, xi = self._parts(x)
        if self.mimo:
            u = decoupling_input(alpha, beta, self._u_hat(xi, phi, v))
            dx = f + g @ u
            if self.q == 0:
                return dx
            dphi = [self._D[l] @ xi[sx] + self._E[l] @ phi[sp_] + self._G[l] * v[l] for l, sx, sp_ in self._dynamic]
            return np.concatenate([dx, *dphi])
        u = (self._u_hat(xi, phi, v) - alpha) / beta
        dx = f + g * u
        if self.q == 0:
            return dx
        G = self._G[0] if np.ndim(v) == 0 else self._G[0][:, None]
        dphi = self._D[0] @ xi + self._E[0] @ phi + G * v
        return np.concatenate([dx, dphi])

    def integrate(self, s: np.ndarray, v) -> np.ndarray:
        """``substeps`` classical RK4 steps over one sample with v held (shapes as in :meth:`derivative`)."""
        dt = self.h / self.substeps
        f = self.derivative
        for _ in range(self.substeps):
            k1 = f(s, v)
            k2 = f(s + 0.5 * dt * k1, v)
            k3 = f(s + 0.5 * dt * k2, v)
            k4 = f(s + dt * k3, v)
            s = s + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return s

    def advance(self, s: np.ndarray, v: np.ndarray, *, t: float = float("nan")) -> np.ndarray:
        """State at t_k + h from s at t_k with v held over the sample (RK4, ``substeps`` steps).

        Raises
        ------
        SimulationError
            A non-finite state (e.g. beta_i(x) reached 0, or a finite escape) — names the agent and t_k.
        """
        if self._compiled is not None:
            s, finite = self._compiled.step(s, v)
        else:
            s = self.integrate(s, np.asarray(v, dtype=float).copy() if self.mimo else float(v[0]))
            finite = bool(np.all(np.isfinite(s)))
        if not finite:
            x_last = np.where(np.isfinite(s[: self.n]), s[: self.n], 0.0)
            if self.mimo:
                sv = np.linalg.svd(self.agent.lin.beta(x_last), compute_uv=False)
                what = f"smallest singular value of Pi = {sv[-1]:.3g}"
                cause = "Pi loses rank"
            else:
                what = f"beta = {self.agent.lin.beta(x_last):.3g}"
                cause = "beta -> 0"
            raise SimulationError(
                f"agent {self.name!r}: state became non-finite over [{t:.6g}, {t + self.h:.6g}) s "
                f"({what} at the last finite state; a finite escape or {cause})")
        self._check_beta(s, t)
        return s

    def _singularity(self, x: np.ndarray) -> float:
        """beta_i(x) (SISO, signed), or the smallest singular value of Pi_i(x) (MIMO, >= 0)."""
        if self.mimo:
            return float(np.linalg.svd(self.agent.lin.beta(x), compute_uv=False)[-1])
        return float(self.agent.lin.beta(x))

    def _check_beta(self, s: np.ndarray, t: float) -> None:
        """beta_i along the trajectory (at each sample): a sign change from beta_i(x0), or
        |beta_i| <= BETA_ERROR_FRACTION |beta_i(x0)|, is an error (the linearizing feedback is singular on
        the way); |beta_i| < BETA_WARN_FRACTION |beta_i(x0)| is recorded once in :attr:`beta_warning`.
        MIMO: the same thresholds on the smallest singular value of Pi_i (the decoupling matrix)."""
        beta = self._singularity(s[: self.n])
        b0 = self._beta0
        if beta * b0 <= 0 or abs(beta) <= BETA_ERROR_FRACTION * abs(b0):
            raise SimulationError(
                f"agent {self.name!r}: beta_i crossed zero over [{t:.6g}, {t + self.h:.6g}) s: beta = {beta:.3g} "
                f"at t = {t + self.h:.6g} s, beta(x0) = {b0:.3g} (u = (u_hat - alpha)/beta is singular there)")
        if self.beta_warning is None and abs(beta) < BETA_WARN_FRACTION * abs(b0):
            self.beta_warning = (f"agent {self.name!r}: beta_i = {beta:.3g} at t = {t + self.h:.6g} s, below "
                                 f"{BETA_WARN_FRACTION:g} |beta(x0)| = {BETA_WARN_FRACTION * abs(b0):.3g}: "
                                 f"approaching the singularity of the linearizing feedback")


def prepare_for_nodes(design: NetworkDesign, *, engine: str | None = None) -> None:
    """Build every agent's stepper once (``simulation.h``, ``simulation.substeps``; ``engine`` default
    ``CONSENSUS_STEP``, as the nodes will), so that the numeric functions a node calls are generated in
    this process and stored with the design by
    :func:`~consensus_core.design.design_file.write_design`: beta_i, the xi map, and the compiled step
    (into the compiled-code cache) or the numpy step's functions.

    Raises
    ------
    CompilationError
        ``engine`` (or ``CONSENSUS_STEP``) is ``compiled`` and an agent's step cannot be compiled.
    """
    sim = design.config.simulation
    for agent in design.agents:
        AgentStepper(agent, h=sim.h, substeps=sim.substeps, engine=engine)
