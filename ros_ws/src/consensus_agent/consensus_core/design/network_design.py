"""The whole design for an experiment: linearize every agent, build the identical closed loop, the
local compensators and the cooperative gain, check the paper's assumptions, and predict.

``design_network(config)`` is the one call nodes, the centralised reference and scripts make.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import yaml

from ..network import graphs, markov
from ..theory import predictions as theory
from .closed_loop import ClosedLoopTarget, companion_target
from .compensator import Compensator, make_compensator
from ..config import AgentSpec, ExperimentConfig
from ..errors import AssumptionError, ConfigError
from .gains import GainDesign, lqr_gain, rank1_gain
from .observer import ObserverDesign, make_observer
from ..models.augmentation import augment
from ..models.linearization import LinearizedAgent, linearize_agent

__all__ = ["AgentDesign", "NetworkDesign", "design_network", "design_agent"]


@dataclass(frozen=True)
class AgentDesign:
    """Everything agent i needs to run: its normal form, compensator, initial state, neighbours."""

    index: int
    name: str
    spec: AgentSpec                     # as configured (expressions, x0)
    lin: LinearizedAgent                # of the augmented agent [x; u] when spec is general (Thm 3)
    comp: Compensator
    x0: np.ndarray                      # initial integrated plant state: x(0), or [x(0); u(0)] (augmented)
    phi0: np.ndarray
    in_neighbours: tuple[int, ...]      # j with a_ij > 0 in ANY graph of the set (subscriptions)
    out_neighbours: tuple[int, ...]     # j with a_ji > 0 in ANY graph of the set

    @property
    def r_i(self) -> int:
        """Relative degree of the linearised agent (r_i + 1 of Definition 2 for an augmented one)."""
        return self.lin.r

    @property
    def augmented(self) -> bool:
        """The agent is in the general form x' = f(x, u); its input u is a state (Thm 3)."""
        return not self.spec.affine

    @property
    def n_x(self) -> int:
        """Plant order n_i (the published x; the augmented input is not part of it)."""
        return self.spec.n

    @property
    def s0(self) -> np.ndarray:
        """Initial integrated state [x0; phi0]."""
        return np.concatenate([self.x0, self.phi0])

    @property
    def xi_hat0(self) -> np.ndarray:
        return np.concatenate([self.lin.xi(self.x0), self.phi0])


@dataclass(frozen=True)
class NetworkDesign:
    """The design of a whole experiment (all agents, shared A, B, nu, K, and the predictions)."""

    config: ExperimentConfig
    agents: tuple[AgentDesign, ...]
    target: ClosedLoopTarget
    gain: GainDesign
    mu: float
    adjacencies: tuple[np.ndarray, ...]
    graph_names: tuple[str, ...]
    generator: np.ndarray
    stationary: np.ndarray
    predictions: dict = field(default_factory=dict)
    observer: ObserverDesign | None = None   # design.exchange: observer (the Remark after Thm 1)

    @property
    def exchange(self) -> str:
        """What neighbours send for v: ``full`` (xi_hat) or ``observer`` (theta = C xi_hat and v)."""
        return "full" if self.observer is None else "observer"

    @property
    def r(self) -> int:
        return self.target.r

    @property
    def N(self) -> int:
        return len(self.agents)

    @property
    def switching(self) -> bool:
        return len(self.adjacencies) > 1

    @property
    def K(self) -> np.ndarray:
        """Cooperative gain row K (1 x r): v_i = -mu K sum_j a_ij (xi_hat_i - xi_hat_j)."""
        return self.gain.K

    def to_dict(self) -> dict:
        """Plain data for YAML/JSON (recorded with every run)."""
        t = self.target
        return {
            "experiment": self.config.name,
            "r": t.r,
            "relative_degrees": [a.r_i for a in self.agents],
            "augmented": [a.name for a in self.agents if a.augmented],
            "b": list(t.b),
            "poles": list(t.poles),
            "nu": t.nu.tolist(),
            "gain_kind": self.gain.kind,
            "K": self.gain.K.ravel().tolist(),
            "mu": self.mu,
            "riccati_residual": self.gain.residual,
            "alpha": {a.name: str(a.lin.alpha_expr) for a in self.agents},
            "beta": {a.name: str(a.lin.beta_expr) for a in self.agents},
            "eta_states": {a.name: list(a.lin.eta_states) for a in self.agents},
            "stationary_distribution": self.stationary.tolist(),
            "exchange": self.exchange,
            **({"observer": self.observer.to_dict()} if self.observer is not None else {}),
            **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.predictions.items()},
        }

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


def design_agent(spec: AgentSpec, target: ClosedLoopTarget, *, source: str | None = None,
                 lin: LinearizedAgent | None = None) -> tuple[LinearizedAgent, Compensator, np.ndarray]:
    """Linearization, compensator and phi0 of one agent for a given target closed loop."""
    lin = lin if lin is not None else linearize_agent(spec if spec.affine else augment(spec))
    comp = make_compensator(lin.r, target)
    if spec.phi0 is None:
        phi0 = np.zeros(comp.order)
    else:
        phi0 = np.asarray(spec.phi0, dtype=float)
        if phi0.shape != (comp.order,):
            raise ConfigError(f"expected phi0 of length r - r_i = {target.r} - {lin.r} = {comp.order}, "
                              f"found {phi0.shape[0]}", source=source, key=f"agents[{spec.index}].phi0",
                              agent=spec.name)
    return lin, comp, phi0


def design_network(config: ExperimentConfig) -> NetworkDesign:
    """Compute and check the design of an experiment.

    Raises
    ------
    LinearizationError, ConfigError, AssumptionError, RiccatiError, GraphError, MarkovError
        With the agent, key or assumption that failed.
    """
    lins = [linearize_agent(a if a.affine else augment(a)) for a in config.agents]
    r = max(l.r for l in lins)
    d = config.design
    target = companion_target(r, b=d.b, poles=d.poles, source=config.source)

    if d.gain == "rank1":
        gain = rank1_gain(target.A, target.B, target.nu, d.q1, d.r_hat)
    else:
        Q1 = d.Q1 if d.Q1 is not None else d.q1 * np.outer(target.nu, target.nu)
        if Q1.shape != (r, r):
            raise ConfigError(f"expected Q1 of shape {r}x{r} (r = max r_i = {r}), found {Q1.shape[0]}x{Q1.shape[1]}",
                              source=config.source, key="design.Q1")
        gain = lqr_gain(target.A, target.B, Q1, d.r_hat)

    topo = config.topology
    names = tuple(g.name for g in topo.graphs)
    adjs = tuple(graphs.validate_adjacency(g.adjacency, name=f"{config.source}: graph {g.name!r}") for g in topo.graphs)
    generator = markov.validate_generator(topo.generator, name=f"{config.source}: topology.generator")
    pi = markov.stationary_distribution(generator)
    if len(adjs) == 1:
        graphs.check_spanning_tree(adjs[0], assumption="A1", name=f"graph {names[0]!r}")
    else:
        graphs.check_union_assumption_a4(adjs, names)
    a_union = graphs.union(adjs)

    agents = []
    for spec, lin in zip(config.agents, lins):
        lin, comp, phi0 = design_agent(spec, target, source=config.source, lin=lin)
        i = spec.index
        agents.append(AgentDesign(
            index=i, name=spec.name, spec=spec, lin=lin, comp=comp,
            x0=spec.x0.copy() if spec.affine else np.append(spec.x0, spec.u0), phi0=phi0,
            in_neighbours=tuple(int(j) for j in np.flatnonzero(a_union[i] > 0)),
            out_neighbours=tuple(int(j) for j in np.flatnonzero(a_union[:, i] > 0)),
        ))

    if len(adjs) == 1:
        ev = theory.disagreement_eigenvalues(target.A, target.B, gain.K, d.mu, adjs[0])
        if np.max(ev.real) >= 0:
            raise AssumptionError("Thm1", f"A - mu lambda_k B K is not Hurwitz for every non-zero Laplacian eigenvalue "
                                          f"(max Re = {np.max(ev.real):.3g}); the full LQR gain does not tolerate every complex "
                                          f"mu*lambda_k on a directed graph: change mu, Q1 or r_hat, or use gain: rank1")
    predictions = theory.predict(target, gain, mu=d.mu, q1=d.q1, r_hat=d.r_hat, adjacencies=adjs, stationary=pi,
                                 xi_hat0=np.array([ag.xi_hat0 for ag in agents]), h=config.simulation.h)

    observer = None
    if d.exchange == "observer":
        if len(adjs) != 1:
            raise ConfigError("design.exchange: observer needs a fixed graph (the Remark after Thm 1): with a "
                              "switching topology a receiver would miss theta_j and v_j while the edge is off",
                              source=config.source, key="design.exchange")
        observer = make_observer(target, h=config.simulation.h, C=d.observer_C, poles=d.observer_poles,
                                 speed=predictions["predicted_speed"], source=config.source)
        predictions.update(theory.observer_predictions(predictions, observer))

    return NetworkDesign(config=config, agents=tuple(agents), target=target, gain=gain, mu=d.mu, adjacencies=adjs,
                         graph_names=names, generator=generator, stationary=pi, predictions=predictions,
                         observer=observer)
