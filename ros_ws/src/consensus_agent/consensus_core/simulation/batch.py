"""Batch engine: the sampled-data scheme of :mod:`consensus_core.reference`, vectorised over M Monte
Carlo runs (different Markov realisations and, optionally, different initial states).

The loops over samples and agents stay in Python; every operation inside acts on arrays whose last
axis indexes runs. Per agent, the integrated state is an (n_i + q_i, M) array; the lambdified
normal-form functions of :class:`~consensus_core.linearization.LinearizedAgent` accept (n_i, M)
arguments (``parts(x)`` returns f, g as (n_i, M), alpha, beta as (M,), xi as (r_i, M)). The adjacency of
run m at sample k is ``stack[mode[m, k]]`` from the (ell, N, N) stack of the design's graphs (fancy
indexing). Per run the arithmetic is that of :class:`~consensus_core.agent_step.AgentStepper`
(RK4 with ``substeps`` steps, u = (u_hat - alpha) / beta at each stage, compensator eq. 8) and of
:func:`~consensus_core.agent_step.cooperative_input` (ascending j), so a run agrees with
:func:`~consensus_core.reference.simulate_reference` for the same seed to round-off (not bit for bit:
numpy may order or fuse floating-point operations differently on arrays than on scalars).

When the agents' compiled fused steps are available (:mod:`.compiled_step`, the ones
:class:`~consensus_core.agent_step.AgentStepper` runs), the whole sample loop (xi_hat, y, the coupling,
every agent's fused sample) runs in C, one call for all runs (:mod:`.compiled_network`, optionally over
``threads``). ``meta['step_engine']`` says which step ran ("compiled" or "numpy") and
``meta['coupling']`` where the coupling ran ("compiled": the network loop; "numpy": the per-agent loop
below). The modes of all runs on the grid come from :func:`~consensus_core.network.markov.modes_on_grid_batch`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..network import markov
from .agent_step import AgentStepper
from ..design import AgentDesign, NetworkDesign
from ..errors import CompilationError, ConfigError, MarkovError, SimulationError
from ..network.markov import MarkovPath
from .reference import require_ideal_full_exchange, resolve_path, resolve_simulation, sample_times

__all__ = ["BatchTrajectory", "simulate_batch"]


@dataclass
class BatchTrajectory:
    """Sampled histories of M runs on a common grid t_k = k h.

    Attributes
    ----------
    t : ndarray, shape (num_samples+1,)
        Sample times [s].
    y : ndarray, shape (M, num_samples+1, N, p)
        Outputs y_i(t_k) per run.
    xi_hat : ndarray, shape (M, num_samples+1, N, r)
        xi_hat_i(t_k) per run.
    mode : ndarray of int, shape (M, num_samples+1)
        sigma(t_k) per run.
    seeds : ndarray of int, shape (M,)
        Markov seed of each run (-1 where the run's path was given explicitly).
    agent_names : tuple of str
    meta : dict
        engine='vectorized', step_engine, coupling ('compiled' or 'numpy'), paths ('seeded', 'explicit'
        or 'fast'), T, h, substeps, experiment, switch_times (list per run).
    """

    t: np.ndarray
    y: np.ndarray
    xi_hat: np.ndarray
    mode: np.ndarray
    seeds: np.ndarray
    agent_names: tuple[str, ...] = ()
    meta: dict = field(default_factory=dict)

    @property
    def runs(self) -> int:
        return int(self.y.shape[0])

    def output(self, channel: int = 0) -> np.ndarray:
        """Outputs of one channel, shape (M, num_samples+1, N)."""
        return self.y[..., channel]


class _BatchAgent:
    """One agent on (n + q, M) state arrays: AgentStepper's dynamics, applied to M runs at once."""

    def __init__(self, agent: AgentDesign, h: float, substeps: int):
        self.agent = agent
        self.name = agent.name
        self.n = agent.lin.n
        self.stepper = AgentStepper(agent, h=h, substeps=substeps)

    def xi_hat(self, S: np.ndarray) -> np.ndarray:
        """(r, M): [xi(x); phi]."""
        return self.stepper.xi_hat(S)

    def output(self, S: np.ndarray) -> np.ndarray:
        """(M,)."""
        return np.asarray(self.agent.lin.h(S[: self.n]), dtype=float)

    def advance(self, S: np.ndarray, v: np.ndarray) -> np.ndarray:
        """RK4 over one sample (AgentStepper.integrate), v of shape (M,)."""
        return self.stepper.integrate(S, v)


def _initial_states(design: NetworkDesign, M: int, x0_batch) -> list[np.ndarray]:
    """Per agent the (n_i + q_i, M) initial state."""
    N = design.N
    if x0_batch is None:
        return [np.repeat(a.s0[:, None], M, axis=1) for a in design.agents]
    if isinstance(x0_batch, np.ndarray) and x0_batch.ndim == 3:
        per_agent = [x0_batch[:, i, :] for i in range(x0_batch.shape[1])] if x0_batch.shape[1] == N else None
        if per_agent is None or x0_batch.shape[0] != M:
            raise ConfigError(f"expected x0_batch of shape (M, N, n) = ({M}, {N}, n), found {x0_batch.shape}",
                              key="x0_batch")
    else:
        per_agent = list(x0_batch)
        if len(per_agent) != N:
            raise ConfigError(f"expected x0_batch as N = {N} arrays of shape (M, n_i), found {len(per_agent)}",
                              key="x0_batch")
    out = []
    for a, x0 in zip(design.agents, per_agent):
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (M, a.n_x):
            raise ConfigError(f"expected initial states of shape (M, n_i) = ({M}, {a.n_x}), found {x0.shape}",
                              key="x0_batch", agent=a.name)
        if not np.all(np.isfinite(x0)):
            raise ConfigError("expected finite initial states, found non-finite values", key="x0_batch", agent=a.name)
        if a.augmented:            # the input state u(0) of a general agent stays the configured one
            x0 = np.concatenate([x0, np.full((M, 1), a.spec.u0)], axis=1)
        beta = a.lin.beta(x0.T)
        if np.any(np.abs(beta) < 1e-12):
            m = int(np.flatnonzero(np.abs(beta) < 1e-12)[0])
            raise ConfigError(f"beta_i(x0) = 0 in run {m}: the linearizing feedback does not exist there",
                              key="x0_batch", agent=a.name)
        phi0 = np.repeat(a.phi0[:, None], M, axis=1)
        out.append(np.concatenate([x0.T.copy(), phi0], axis=0))
    return out


def _run_compiled(compiled, names, states, stack, modes, Kg, mu, nbrs, y, xi_hat, t, h, seeds_arr) -> None:
    """The sample loop on (M, n_i + q_i) states with the agents' compiled steps; fills y, xi_hat."""
    last = y.shape[1] - 1
    KT = np.ascontiguousarray(Kg.T)  # (r, 1)
    for k in range(last + 1):
        xis = [c.xi_hat_batch(S) for c, S in zip(compiled, states)]  # each (M, r)
        for i, (c, S) in enumerate(zip(compiled, states)):
            y[:, k, i, :] = c.output_batch(S)
            xi_hat[:, k, i, :] = xis[i]
        if k == last:
            break
        a_k = stack[modes[:, k]]  # (M, N, N)
        new_states = []
        for i, c in enumerate(compiled):
            acc = np.zeros_like(xis[i])
            for j in nbrs[i]:
                acc += a_k[:, i, j, None] * (xis[i] - xis[j])  # a_ij = 0 adds exact zeros
            v = -mu * (acc @ KT)  # (M, 1)
            S_new, bad = c.step_batch(states[i], v)
            if bad >= 0:
                raise SimulationError(f"agent {names[i]!r}: state became non-finite in run {bad} (seed "
                                      f"{int(seeds_arr[bad])}) over [{t[k]:.6g}, {t[k] + h:.6g}) s "
                                      "(a finite escape or beta -> 0)")
            new_states.append(S_new)
        states = new_states


def _load_network(design: NetworkDesign, sim):
    """The compiled network loop (:mod:`.compiled_network`), or None (warned once) when it cannot be built
    although the agents' steps could; CONSENSUS_STEP=compiled makes that a CompilationError."""
    from . import compiled_network
    from .compiled_step import step_engine, warn_once
    try:
        return compiled_network.load_network(design.agents, h=sim.h, substeps=sim.substeps, r=design.r)
    except CompilationError as exc:
        if step_engine() == "compiled":
            raise
        warn_once(f"compiled network loop unavailable, the batch engine couples in numpy (slower): {exc}",
                  stacklevel=4)
        return None


def simulate_batch(design: NetworkDesign, *, runs: int, seeds: Sequence[int] | None = None,
                   x0_batch: np.ndarray | Sequence[np.ndarray] | None = None, T: float | None = None,
                   h: float | None = None, substeps: int | None = None,
                   paths: Sequence[MarkovPath] | str | None = None, threads: int = 1,
                   _network: bool = True) -> BatchTrajectory:
    """Run M = ``runs`` sampled-data closed loops at once.

    Parameters
    ----------
    design : NetworkDesign
    runs : int
        M >= 1.
    seeds : sequence of int, optional
        Markov seed per run (length M); default ``config.simulation.seed + m`` for m = 0..M-1. Each
        run's path is ``markov.sample_path_from_seed(Q, horizon=T, initial_mode=..., seed=seeds[m])``,
        the path :func:`~consensus_core.reference.simulate_reference` uses for that seed.
    x0_batch : ndarray (M, N, n) or sequence of N arrays (M, n_i), optional
        Plant initial states per run (phi_i(0) stays the configured one); default the configured x0.
    T, h, substeps : optional
        As in :func:`~consensus_core.reference.simulate_reference`.
    paths : sequence of MarkovPath or "fast", optional
        Explicit switching signals (length M); overrides ``seeds`` (reported as -1). ``"fast"``: the M
        paths are drawn vectorised over the runs (:class:`~consensus_core.network.markov.FastPaths`,
        the same law) from ``numpy.random.default_rng(seeds)``; run m's path is then NOT the reference's
        path for seed m (seeds reported as -1; ``meta["paths"]`` says which kind ran).
    threads : int
        With the compiled network loop, split the runs over this many threads (runs are independent:
        the result does not depend on it). Default 1.
    _network : bool
        Internal (tests): False runs the per-agent compiled steps with the coupling in numpy.

    Returns
    -------
    BatchTrajectory

    Raises
    ------
    SimulationError
        Non-finite state (names the agent, the first affected run and the sample interval).
    ConfigError, MarkovError
        Bad arguments.
    """
    require_ideal_full_exchange(design)
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise ConfigError(f"expected runs an integer >= 1, found {runs!r}", key="runs")
    if design.p > 1 or any(a.lin.mimo for a in design.agents):
        raise ConfigError(f"the batch engine runs single-input single-output agents only; experiment "
                          f"{design.config.name!r} has MIMO agents (p = {design.p}): run it with simulate_reference",
                          key="agents")
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ConfigError(f"expected threads an integer >= 1, found {threads!r}", key="threads")
    M = int(runs)
    sim = resolve_simulation(design, T=T, h=h, substeps=substeps)
    t = sample_times(sim)
    last = sim.num_samples

    fast = isinstance(paths, str)
    if fast and paths != "fast":
        raise ConfigError(f"expected paths a sequence of MarkovPath or 'fast', found {paths!r}", key="paths")
    if paths is not None and not fast:
        paths = list(paths)
        if len(paths) != M:
            raise MarkovError(f"expected {M} paths (one per run), found {len(paths)}")
        paths = [resolve_path(design, horizon=sim.T, seed=0, path=p) for p in paths]
        seeds_arr = np.full(M, -1, dtype=np.int64)
    else:
        seeds_arr = (np.arange(M, dtype=np.int64) + sim.seed) if seeds is None else np.asarray(seeds, dtype=np.int64)
        if seeds_arr.shape != (M,):
            raise ConfigError(f"expected {M} seeds (one per run), found shape {seeds_arr.shape}", key="seeds")
    if fast:
        # all M paths from one generator seeded with the whole seed list (not the per-seed paths)
        entropy = [int(s) for s in seeds_arr]
        if min(entropy) < 0:
            raise MarkovError(f"expected seed a non-negative int, found {min(entropy)}")
        fp = markov.FastPaths.sample(design.generator, horizon=sim.T, initial_mode=design.config.topology.initial_mode,
                                     runs=M, rng=np.random.default_rng(entropy))
        modes = fp.modes_on_grid(t)
        switch_times = [fp.switch_times(m).tolist() for m in range(M)]
        seeds_arr = np.full(M, -1, dtype=np.int64)
    else:
        if paths is None:
            # = [resolve_path(design, horizon=sim.T, seed=s) for s in seeds_arr], the generator checked once
            paths = markov.sample_paths_from_seeds(design.generator, horizon=sim.T,
                                                   initial_mode=design.config.topology.initial_mode,
                                                   seeds=[int(s) for s in seeds_arr])
        modes = markov.modes_on_grid_batch(paths, t)  # (M, num_samples+1), int64
        switch_times = [p.switch_times.tolist() for p in paths]

    agents = [_BatchAgent(a, sim.h, sim.substeps) for a in design.agents]
    compiled = [ag.stepper._compiled for ag in agents]
    engine = "compiled" if all(c is not None for c in compiled) else "numpy"
    N, r = design.N, design.r
    stack = np.stack(design.adjacencies)  # (ell, N, N)
    Kg = np.asarray(design.K, dtype=float)  # (1, r)
    mu = design.mu
    nbrs = [tuple(sorted(a.in_neighbours)) for a in design.agents]

    y = np.zeros((M, last + 1, N, 1))
    xi_hat = np.zeros((M, last + 1, N, r))
    states = _initial_states(design, M, x0_batch)
    network = None
    if engine == "compiled" and _network:
        network = _load_network(design, sim)
    if network is not None:
        S0 = np.concatenate([S.T for S in states], axis=1)  # (M, sum_i (n_i + q_i))
        bad = network.run(S0, modes, stack, Kg, mu, y, xi_hat, threads=threads)
        failed = np.flatnonzero(bad[:, 0] >= 0)
        if failed.size:  # the first sample, then the first agent, then the first run (as the loop below)
            m = int(failed[np.lexsort((failed, bad[failed, 1], bad[failed, 0]))[0]])
            k, i = int(bad[m, 0]), int(bad[m, 1])
            raise SimulationError(f"agent {agents[i].name!r}: state became non-finite in run {m} (seed "
                                  f"{int(seeds_arr[m])}) over [{t[k]:.6g}, {t[k] + sim.h:.6g}) s "
                                  "(a finite escape or beta -> 0)")
    elif engine == "compiled":
        _run_compiled(compiled, [a.name for a in agents], [np.ascontiguousarray(S.T) for S in states], stack,
                      modes, Kg, mu, nbrs, y, xi_hat, t, sim.h, seeds_arr)
    for k in range(last + 1 if engine == "numpy" else 0):  # the numpy path (no compiled steps)
        xis = [ag.xi_hat(S) for ag, S in zip(agents, states)]  # each (r, M)
        for i, (ag, S) in enumerate(zip(agents, states)):
            y[:, k, i, 0] = ag.output(S)
            xi_hat[:, k, i, :] = xis[i].T
        if k == last:
            break
        a_k = stack[modes[:, k]]  # (M, N, N)
        new_states = []
        for i, ag in enumerate(agents):
            acc = np.zeros((r, M))
            for j in nbrs[i]:
                acc += a_k[:, i, j] * (xis[i] - xis[j])  # a_ij = 0 adds exact zeros
            v = -mu * (Kg @ acc)[0]  # (M,)
            S_new = ag.advance(states[i], v)
            if not np.all(np.isfinite(S_new)):
                bad = int(np.flatnonzero(~np.all(np.isfinite(S_new), axis=0))[0])
                raise SimulationError(f"agent {ag.name!r}: state became non-finite in run {bad} (seed "
                                      f"{int(seeds_arr[bad])}) over [{t[k]:.6g}, {t[k] + sim.h:.6g}) s "
                                      "(a finite escape or beta -> 0)")
            new_states.append(S_new)
        states = new_states

    meta = {
        "engine": "vectorized",
        "step_engine": engine,
        "coupling": "compiled" if network is not None else "numpy",
        "experiment": design.config.name,
        "T": sim.T,
        "h": sim.h,
        "substeps": sim.substeps,
        "num_samples": last,
        "switch_times": switch_times,
        "paths": "fast" if fast else ("seeded" if seeds_arr.size and seeds_arr[0] >= 0 else "explicit"),
        "graph_names": list(design.graph_names),
    }
    return BatchTrajectory(t=t, y=y, xi_hat=xi_hat, mode=modes, seeds=seeds_arr,
                           agent_names=tuple(a.name for a in design.agents), meta=meta)
