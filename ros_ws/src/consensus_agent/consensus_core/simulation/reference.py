"""Centralised sampled-data reference: the whole network advanced sample by sample in one process.

At every sample t_k = k h (k = 0..K, K = ``SimulationSpec.num_samples``) the reference does exactly
what the distributed agent nodes do, with the same library calls in the same order:

1. every agent computes xi_hat_i(t_k) = [xi_i(x_i(t_k)); phi_i(t_k)] (:meth:`AgentStepper.xi_hat`);
2. the mode sigma(t_k) of the Markov path selects the adjacency (one graph: mode 0);
3. the active in-neighbours' xi_hat_j (:func:`~consensus_core.simulation.agent_step.gather_neighbours`) and
   v_i = :func:`~consensus_core.simulation.agent_step.cooperative_input` (K, mu, a[sigma(t_k)][i], xi_hat_i,
   those xi_hat_j) (eqs. 12, 35), in ascending j;
4. s_i <- :meth:`AgentStepper.advance` (s_i, v_i, t=t_k): v_i held over [t_k, t_{k+1}) (zero-order hold),
   plant + linearizing feedback + compensator integrated with ``substeps`` RK4 steps.

With ``design.exchange: observer`` (the Remark after Thm 1) step 3 uses the estimates check_xi_i(t_k)
in place of xi_hat_i: between steps 2 and 3 every agent's estimate is updated from theta_i(t_k) =
C xi_hat_i(t_k) and v_{k-1} (:class:`~consensus_core.simulation.estimates.EstimateBank`), the data
sample k of agent i carries.

With network impairments (``impairments:`` section, :mod:`consensus_core.network.impairments`) step 3
uses, for each link j -> i, the xi_hat_j of the sample the layer delivers at k (``view.index(j, k)``,
:func:`~consensus_core.simulation.agent_step.gather_impaired`, then
:func:`~consensus_core.simulation.agent_step.impaired_input`), from the history of every xi_hat.

Because steps 1-4 are the node's calls with identical arguments, a distributed run reproduces this
trajectory to round-off (the contract in ``docs/ARCHITECTURE.md``).

Recording follows :class:`~consensus_core.trajectory.Trajectory` (the ``AgentState`` message
convention): row k holds y, xi_hat, x, phi at t_k; ``v[k+1] = v_k`` (held over [t_k, t_{k+1}));
``u[k+1] = plant_input(s(t_{k+1}^-), v_k)``, the plant input at the end of the interval with the held
v_k; row 0 of v and u is zero.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ..network import markov
from .agent_step import AgentStepper, cooperative_input, gather_impaired, gather_neighbours, impaired_input
from .estimates import EstimateBank
from ..config import SimulationSpec
from ..design import NetworkDesign
from ..errors import ConfigError, MarkovError
from ..network.impairments import DelayedView
from ..network.markov import MarkovPath
from .trajectory import Trajectory

__all__ = [
    "simulate_reference",
    "reference_step",
    "resolve_simulation",
    "resolve_path",
    "sample_times",
    "make_steppers",
    "make_views",
]


def resolve_simulation(design: NetworkDesign, *, T: float | None = None, h: float | None = None,
                       substeps: int | None = None, seed: int | None = None) -> SimulationSpec:
    """The simulation settings of ``design.config.simulation`` with the given ones substituted.

    Raises
    ------
    ConfigError
        A non-positive or non-finite T or h, h > T, substeps < 1, or a negative seed.
    """
    sim = design.config.simulation
    T = sim.T if T is None else T
    h = sim.h if h is None else h
    substeps = sim.substeps if substeps is None else substeps
    seed = sim.seed if seed is None else seed
    for name, val in (("T", T), ("h", h)):
        if isinstance(val, bool) or not isinstance(val, (int, float, np.floating, np.integer)) \
                or not np.isfinite(val) or not val > 0:
            raise ConfigError(f"expected {name} a finite number > 0 [s], found {val!r}", key=f"simulation.{name}")
    if h > T:
        raise ConfigError(f"expected sample period h <= horizon T = {T}, found {h}", key="simulation.h")
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ConfigError(f"expected substeps an integer >= 1, found {substeps!r}", key="simulation.substeps")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"expected seed an integer >= 0, found {seed!r}", key="simulation.seed")
    return SimulationSpec(T=float(T), h=float(h), substeps=int(substeps), seed=int(seed))


def require_ideal_full_exchange(design: NetworkDesign) -> None:
    """For the engines that implement only the ideal network with the full exchange (continuous, batch).

    Raises
    ------
    ConfigError
        An active ``impairments:`` section, or ``design.exchange: observer`` (both run by this reference
        and the distributed runtime).
    """
    if design.config.impairments.active:
        raise ConfigError("network impairments are run by the reference (simulate_reference) and the "
                          "distributed runtime; this engine implements the ideal network only", key="impairments")
    if design.observer is not None:
        raise ConfigError("design.exchange: observer is run by the reference (simulate_reference) and the "
                          "distributed runtime; this engine implements the full exchange only", key="design.exchange")


def sample_times(sim: SimulationSpec) -> np.ndarray:
    """t_k = k h for k = 0..K (each computed as k*h, never by accumulation), shape (num_samples+1,)."""
    return np.arange(sim.num_samples + 1, dtype=float) * sim.h


def resolve_path(design: NetworkDesign, *, horizon: float, seed: int, path: MarkovPath | None = None) -> MarkovPath:
    """The switching signal of a run: ``path`` if given (checked), else sampled from ``seed``.

    The sampled path is ``markov.sample_path_from_seed(design.generator, horizon=horizon,
    initial_mode=config.topology.initial_mode, seed=seed)``, the call the topology manager makes; for
    one graph it is the constant mode 0.

    Raises
    ------
    MarkovError
        ``path`` ends before ``horizon`` or uses a mode without a graph.
    """
    if path is None:
        return markov.sample_path_from_seed(design.generator, horizon=horizon,
                                            initial_mode=design.config.topology.initial_mode, seed=seed)
    if not isinstance(path, MarkovPath):
        raise MarkovError(f"expected path a MarkovPath, found {type(path).__name__}")
    if path.horizon < horizon:
        raise MarkovError(f"expected a path covering [0, {horizon:g}] s, found horizon {path.horizon:g} s")
    if int(path.modes.max()) >= len(design.adjacencies):
        raise MarkovError(f"expected modes in 0..{len(design.adjacencies) - 1} (one per graph "
                          f"{list(design.graph_names)}), found mode {int(path.modes.max())}")
    return path


def make_steppers(design: NetworkDesign, sim: SimulationSpec) -> list[AgentStepper]:
    """One :class:`AgentStepper` per agent, in index order."""
    return [AgentStepper(a, h=sim.h, substeps=sim.substeps) for a in design.agents]


def make_views(design: NetworkDesign) -> list[DelayedView] | None:
    """One :class:`~consensus_core.network.impairments.DelayedView` per agent (receiver), or None when the
    network is ideal (no ``impairments:`` section, or every link ideal)."""
    spec = design.config.impairments
    if not spec.active:
        return None
    return [DelayedView(spec, i, a.in_neighbours) for i, a in enumerate(design.agents)]


def reference_step(design: NetworkDesign, steppers: Sequence[AgentStepper], states: Sequence[np.ndarray],
                   mode: int, t: float, *, k: int = 0, bank: EstimateBank | None = None,
                   v_prev: Sequence[np.ndarray] | None = None, views: Sequence[DelayedView] | None = None,
                   history: list | None = None
                   ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """One sample of the whole network: (xi_hat(t_k), v_k, s(t_{k+1})) for every agent.

    With ``design.exchange: observer`` the cooperative input uses the estimates: ``bank`` (following
    every agent) folds in each agent's theta_i(t_k) = C xi_hat_i(t_k) and ``v_prev[i]`` = v_{k-1} (what
    sample k of agent i carries), in agent order, before any v_k is computed.

    Parameters
    ----------
    design : NetworkDesign
    steppers : sequence of AgentStepper
        From :func:`make_steppers`.
    states : sequence of ndarray
        s_i(t_k) = [x_i; phi_i], in agent order.
    mode : int
        sigma(t_k), index into ``design.adjacencies``.
    t : float
        t_k [s] (used in error messages).
    views, history : optional
        Network impairments: per agent its :class:`DelayedView` (:func:`make_views`) and the list of
        every earlier sample's xi_hat (``history[m][j]``), to which this sample's is appended.

    Returns
    -------
    xi_hat : list of (r,) arrays at t_k (MIMO: (sum_l r_l,))
    v : list of (1,) arrays, the inputs held over [t_k, t_{k+1}) (MIMO: (p,))
    new_states : list of arrays, s_i(t_{k+1})
    """
    adjacency = design.adjacencies[mode]
    K, mu = design.K, design.mu
    xi_hat = [st.xi_hat(s) for st, s in zip(steppers, states)]
    used = xi_hat
    if design.observer is not None:
        obs = design.observer
        used = [bank.update(i, k, obs.output(xi_hat[i]), v_prev[i]) for i in range(len(xi_hat))]
    v = []
    if views is not None:
        history.append(xi_hat)
        for i, agent in enumerate(design.agents):
            nb = gather_impaired(adjacency[i], agent.in_neighbours, views[i], k, lambda j, m: history[m][j])
            v.append(impaired_input(K, mu, adjacency[i], xi_hat[i], nb.xi_hat, view=views[i], k=k,
                                    own_at=lambda m, i=i: history[m][i]))
    else:
        for i, agent in enumerate(design.agents):
            nb = gather_neighbours(adjacency[i], agent.in_neighbours, used.__getitem__)
            v.append(cooperative_input(K, mu, adjacency[i], used[i], nb.xi_hat))
    new_states = [st.advance(s, vi, t=t) for st, s, vi in zip(steppers, states, v)]
    return xi_hat, v, new_states


def simulate_reference(design: NetworkDesign, *, T: float | None = None, h: float | None = None,
                       substeps: int | None = None, seed: int | None = None, path: MarkovPath | None = None,
                       progress: Callable[[int, int], None] | None = None) -> Trajectory:
    """Run the centralised sampled-data closed loop (see the module docstring).

    Parameters
    ----------
    design : NetworkDesign
        From :func:`consensus_core.design.design_network`.
    T, h, substeps, seed : optional
        Horizon [s], sample period [s], RK4 steps per sample, Markov seed; default
        ``design.config.simulation``.
    path : MarkovPath, optional
        The switching signal to use instead of sampling one from ``seed`` (e.g. to share a path with
        :func:`consensus_core.continuous.simulate_continuous`).
    progress : callable (k, K) -> None, optional
        Called after each sample k = 1..K has been computed.

    Returns
    -------
    Trajectory
        ``meta``: engine='reference', experiment, seed (None when ``path`` was given), T, h, substeps,
        num_samples, switch_times and path_modes (the path's segments), graph_names.

    Raises
    ------
    SimulationError
        A state became non-finite (names the agent and the sample interval).
    ConfigError, MarkovError
        Invalid T, h, substeps, seed or path.
    """
    sim = resolve_simulation(design, T=T, h=h, substeps=substeps, seed=seed)
    t = sample_times(sim)
    last = sim.num_samples
    given_path = path
    path = resolve_path(design, horizon=sim.T, seed=sim.seed, path=path)
    modes = markov.modes_on_grid(path, t).astype(np.int64)

    steppers = make_steppers(design, sim)
    N, r, p = design.N, design.xi_len, design.p
    y = np.zeros((last + 1, N, p))
    xi_hat = np.zeros((last + 1, N, r))
    v = np.zeros((last + 1, N, p))
    u = [np.zeros((last + 1, a.lin.m)) for a in design.agents]
    x = [np.zeros((last + 1, st.n_x)) for st in steppers]
    phi = [np.zeros((last + 1, st.q)) for st in steppers]

    states = [st.initial_state() for st in steppers]
    bank = EstimateBank(design.observer, range(N)) if design.observer is not None else None
    v_prev = [np.zeros(1) for _ in range(N)]
    views = make_views(design)
    history: list = []
    for k in range(last + 1):
        for i, (st, s) in enumerate(zip(steppers, states)):
            y[k, i] = st.output(s)
            x[i][k] = st.plant_state(s)
            phi[i][k] = st.compensator_state(s)
        if k == last:
            xi_hat[k] = [st.xi_hat(s) for st, s in zip(steppers, states)]
            break
        xi_k, v_k, states = reference_step(design, steppers, states, int(modes[k]), float(t[k]), k=k, bank=bank,
                                           v_prev=v_prev, views=views, history=history)
        v_prev = v_k
        xi_hat[k] = xi_k
        if views is not None:
            for view in views:
                view.forget_before(k)       # the cached answers for earlier samples are not asked again
        for i, (st, s, vi) in enumerate(zip(steppers, states, v_k)):
            v[k + 1, i] = vi
            u[i][k + 1] = st.plant_input(s, vi)
        if progress is not None:
            progress(k + 1, last)

    meta = {
        "engine": "reference",
        "step_engine": steppers[0].engine if steppers else "numpy",
        "experiment": design.config.name,
        "seed": sim.seed if given_path is None else None,  # None: the caller supplied the path
        "T": sim.T,
        "h": sim.h,
        "substeps": sim.substeps,
        "num_samples": last,
        "switch_times": path.switch_times.tolist(),
        "path_modes": path.modes.tolist(),
        "graph_names": list(design.graph_names),
    }
    if views is not None:
        meta["impairments"] = design.config.raw["impairments"]
    return Trajectory(t=t, agent_names=tuple(a.name for a in design.agents), y=y, xi_hat=xi_hat, v=v, u=u, x=x,
                      phi=phi, mode=modes, meta=meta)
