"""Continuous-time closed loop (no sampling), solved with tight tolerances: the reference the
sampled-data scheme converges to as h -> 0.

Here v_i(t) = -mu K sum_j a_ij(t) (xi_hat_i(t) - xi_hat_j(t)) (eqs. 12, 35) is evaluated
continuously from the current xi_hat(t), with a(t) the adjacency of sigma(t). The right-hand side is
assembled from the same pieces the sampled-data engines use: :meth:`AgentStepper.xi_hat`,
:func:`~consensus_core.agent_step.cooperative_input` and :meth:`AgentStepper.derivative`; there is no
second copy of the dynamics. The Markov path is piecewise constant, so the ODE is integrated segment by
segment between switch times (never across a switch, where the right-hand side jumps) with
:func:`scipy.integrate.solve_ivp`.

Recording: row k of the returned :class:`~consensus_core.trajectory.Trajectory` holds the state at
``t_eval[k]``; because v is not held, ``v[k]`` and ``u[k]`` are the *instantaneous* values at
``t_eval[k]`` (with the mode sigma(t_eval[k])), including row 0 (``meta['input_convention'] =
'instantaneous'``), unlike the sample-and-hold convention of the sampled engines.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp

from ..network import markov
from .agent_step import AgentStepper, cooperative_input, gather_neighbours
from ..design import NetworkDesign
from ..errors import ConfigError, SimulationError
from ..network.markov import MarkovPath
from .reference import require_ideal_full_exchange, resolve_path, resolve_simulation, sample_times
from .trajectory import Trajectory

__all__ = ["simulate_continuous", "closed_loop_rhs"]

METHODS = ("DOP853", "Radau", "RK45", "LSODA", "BDF")


class _Network:
    """Stacked state S = [s_0; s_1; ...; s_{N-1}] and the pieces to evaluate the closed loop on it."""

    def __init__(self, design: NetworkDesign, steppers: list[AgentStepper]):
        require_ideal_full_exchange(design)
        self.design = design
        self.steppers = steppers
        sizes = [st.n + st.q for st in steppers]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)

    def split(self, S: np.ndarray) -> list[np.ndarray]:
        o = self.offsets
        return [S[o[i]:o[i + 1]] for i in range(len(self.steppers))]

    def inputs(self, S: np.ndarray, mode: int) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
        """(states, xi_hat, v) at the stacked state S under graph ``mode``."""
        d = self.design
        states = self.split(S)
        xi_hat = [st.xi_hat(s) for st, s in zip(self.steppers, states)]
        adjacency = d.adjacencies[mode]
        v = [cooperative_input(d.K, d.mu, adjacency[i], xi_hat[i],
                               gather_neighbours(adjacency[i], a.in_neighbours, xi_hat.__getitem__).xi_hat)
             for i, a in enumerate(d.agents)]
        return states, xi_hat, v

    def rhs(self, S: np.ndarray, mode: int) -> np.ndarray:
        states, _, v = self.inputs(S, mode)
        return np.concatenate([st.derivative(s, vi if st.mimo else float(vi[0]))
                               for st, s, vi in zip(self.steppers, states, v)])


def closed_loop_rhs(design: NetworkDesign, mode: int = 0):
    """``f(t, S)`` of the continuous closed loop under graph ``mode`` on the stacked state
    S = [x_0; phi_0; x_1; phi_1; ...] (for use with other integrators or for checks)."""
    sim = design.config.simulation
    net = _Network(design, [AgentStepper(a, h=sim.h, substeps=sim.substeps) for a in design.agents])
    return lambda t, S: net.rhs(np.asarray(S, dtype=float), mode)


def simulate_continuous(design: NetworkDesign, *, T: float | None = None, t_eval: ArrayLike | None = None,
                        rtol: float = 1e-10, atol: float = 1e-12, path: MarkovPath | None = None,
                        seed: int | None = None, method: str = "DOP853") -> Trajectory:
    """Solve the continuous-time closed loop on [0, T] and sample it at ``t_eval``.

    Parameters
    ----------
    design : NetworkDesign
    T : float, optional
        Horizon [s]; default ``design.config.simulation.T`` (or ``max(t_eval)`` when only t_eval is given).
    t_eval : array_like, optional
        Increasing output times in [0, T]; default the sample grid t_k = k h of the configuration.
    rtol, atol : float
        solve_ivp tolerances (the dense output at t_eval is of the method's order, DOP853: 7).
    path : MarkovPath, optional
        Switching signal (e.g. the one a sampled-data run used: the same path gives comparable runs);
        default sampled from ``seed`` exactly as :func:`consensus_core.reference.simulate_reference` does.
    seed : int, optional
        Markov seed; default ``design.config.simulation.seed``.
    method : str
        ``"DOP853"`` (default, explicit, the example is not stiff) or an implicit method such as
        ``"Radau"`` for stiff agents.

    Returns
    -------
    Trajectory
        ``meta``: engine='continuous', method, rtol, atol, seed, switch_times, path_modes, nfev,
        input_convention='instantaneous'.

    Raises
    ------
    SimulationError
        solve_ivp failed on a segment, or the solution is not finite.
    ConfigError
        Bad T, t_eval or method.
    """
    if method not in METHODS:
        raise ConfigError(f"expected method one of {list(METHODS)}, found {method!r}")
    if T is None and t_eval is not None:
        T = float(np.max(np.asarray(t_eval, dtype=float)))
    sim = resolve_simulation(design, T=T, seed=seed) if T is None or T >= design.config.simulation.h else \
        resolve_simulation(design, T=T, h=T, seed=seed)  # a horizon shorter than h: the grid is {0, T}
    T = sim.T
    te = sample_times(sim) if t_eval is None else np.asarray(t_eval, dtype=float).ravel()
    if te.size == 0 or not np.all(np.isfinite(te)) or te[0] < 0 or te[-1] > T or np.any(np.diff(te) <= 0):
        raise ConfigError(f"expected t_eval strictly increasing within [0, T = {T:g}] s, found "
                          f"{te[:3].tolist()}...{te[-2:].tolist()} ({te.size} times)", key="t_eval")
    given_path = path
    path = resolve_path(design, horizon=T, seed=sim.seed, path=path)
    modes_eval = markov.modes_on_grid(path, te).astype(np.int64)

    steppers = [AgentStepper(a, h=sim.h, substeps=sim.substeps) for a in design.agents]
    net = _Network(design, steppers)
    S = np.concatenate([st.initial_state() for st in steppers])
    out = np.full((te.size, S.size), np.nan)
    nfev = 0
    segments = path.segments()
    for seg in segments:
        t0, t1 = seg.valid_from, min(seg.valid_until, T)
        if t1 <= t0:
            continue
        last = seg is segments[-1] or t1 >= T
        sel = (te >= t0) & ((te <= t1) if last else (te < t1))
        mode = seg.mode
        want = te[sel]
        # Ask for t1 too: its value is the initial state of the next segment.
        times = want if (want.size and want[-1] == t1) else np.append(want, t1)
        sol = solve_ivp(lambda t, z, m=mode: net.rhs(z, m), (t0, t1), S, method=method, rtol=rtol, atol=atol,
                        t_eval=times)
        nfev += int(sol.nfev)
        if not sol.success:
            raise SimulationError(f"solve_ivp ({method}) failed on [{t0:.6g}, {t1:.6g}] s, mode {mode}: {sol.message}")
        out[sel] = sol.y[:, : want.size].T
        S = sol.y[:, -1].copy()
        if last:
            break
    if not np.all(np.isfinite(out)):
        k = int(np.argwhere(~np.isfinite(out))[0, 0])
        raise SimulationError(f"continuous solution not finite at t = {te[k]:.6g} s (a finite escape or beta -> 0)")

    N, r, p = design.N, design.xi_len, design.p
    y = np.zeros((te.size, N, p))
    xi_hat = np.zeros((te.size, N, r))
    v = np.zeros((te.size, N, p))
    u = [np.zeros((te.size, a.lin.m)) for a in design.agents]
    x = [np.zeros((te.size, st.n_x)) for st in steppers]
    phi = [np.zeros((te.size, st.q)) for st in steppers]
    for k in range(te.size):
        states, xi_k, v_k = net.inputs(out[k], int(modes_eval[k]))
        xi_hat[k] = xi_k
        for i, (st, s, vi) in enumerate(zip(steppers, states, v_k)):
            y[k, i] = st.output(s)
            v[k, i] = vi
            u[i][k] = st.plant_input(s, vi)
            x[i][k] = st.plant_state(s)
            phi[i][k] = st.compensator_state(s)
    meta = {
        "engine": "continuous",
        "experiment": design.config.name,
        "method": method,
        "rtol": rtol,
        "atol": atol,
        "seed": sim.seed if given_path is None else None,  # None: the caller supplied the path
        "T": T,
        "switch_times": path.switch_times.tolist(),
        "path_modes": path.modes.tolist(),
        "graph_names": list(design.graph_names),
        "nfev": nfev,
        "input_convention": "instantaneous",
    }
    return Trajectory(t=te.copy(), agent_names=tuple(a.name for a in design.agents), y=y, xi_hat=xi_hat, v=v, u=u,
                      x=x, phi=phi, mode=modes_eval, meta=meta)

