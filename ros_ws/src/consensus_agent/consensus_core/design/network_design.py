"""The whole design for an experiment: linearize every agent, build the identical closed loop, the
local compensators and the cooperative gain, check the paper's assumptions, and predict.

``design_network(config)`` is the one call nodes, the centralised reference and scripts make.

MIMO networks (Section IV, p outputs): after input-output decoupling every output channel l is a SISO
consensus problem of its own (eq. mimo-decoupled), so the design is made per channel
(:class:`ChannelDesign`: network relative degree r_l = max_i r_il, target closed loop, rank-1 or LQR
gain), and every agent gets one compensator per channel. xi_hat_i is the concatenation of the
channels' [xi_i^l; phi_i^l] (length sum_l r_l), and the network gain K is block-diagonal (p x sum r_l),
so v_i = -mu K sum_j a_ij (xi_hat_i - xi_hat_j) is the p channels' inputs at once. A SISO network is
p = 1: one channel, K the 1 x r row.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import yaml

from ..network import graphs, markov

from .closed_loop import ClosedLoopTarget, companion_target
from .compensator import Compensator, make_compensator
from ..config import AgentSpec, ExperimentConfig
from ..errors import AssumptionError, ConfigError
from .gains import GainDesign, lqr_gain, rank1_gain
from .observer import ObserverDesign, make_observer
from .predictions import combine_channels, disagreement_eigenvalues, observer_predictions, predict
from ..models.augmentation import augment
from ..models.linearization import LinearizedAgent, linearize_agent

__all__ = ["AgentDesign", "ChannelDesign", "NetworkDesign", "design_network", "design_agent"]


@dataclass(frozen=True)
class ChannelDesign:
    """The consensus design of output channel l: target closed loop (order r_l = max_i r_il), gain,
    and where the channel's [xi_i^l; phi_i^l] (length r_l) sits in every xi_hat_i."""

    index: int
    target: ClosedLoopTarget
    gain: GainDesign
    offset: int

    @property
    def r(self) -> int:
        return self.target.r

    @property
    def slice(self) -> slice:
        """xi_hat_i[slice] = [xi_i^l; phi_i^l]; its first entry is y_i^l."""
        return slice(self.offset, self.offset + self.target.r)


@dataclass(frozen=True)
class AgentDesign:
    """Everything agent i needs to run: its normal form, compensator, initial state, neighbours."""

    index: int
    name: str
    spec: AgentSpec                     # as configured (expressions, x0)
    lin: LinearizedAgent                # of the augmented agent [x; u] when spec is general (Thm 3)
    comps: tuple[Compensator, ...]      # one per output channel (SISO: one)
    x0: np.ndarray                      # initial integrated plant state: x(0), or [x(0); u(0)] (augmented)
    phi0: np.ndarray                    # [phi_i^1; ...; phi_i^p] (length sum_l (r_l - r_il))
    in_neighbours: tuple[int, ...]      # j with a_ij > 0 in ANY graph of the set (subscriptions)
    out_neighbours: tuple[int, ...]     # j with a_ji > 0 in ANY graph of the set

    @property
    def comp(self) -> Compensator:
        """The compensator of a single-output agent (MIMO: see ``comps``)."""
        if len(self.comps) != 1:
            raise ValueError(f"agent {self.name!r} has {len(self.comps)} output channels: use comps[l]")
        return self.comps[0]

    @property
    def q(self) -> int:
        """Length of phi_i (all channels)."""
        return sum(c.order for c in self.comps)

    @property
    def r_i(self) -> int:
        """Relative degree of the linearised agent (r_i + 1 of Definition 2 for an augmented one);
        MIMO: kappa_i = sum_l r_il (per channel: ``lin.rs``)."""
        return self.lin.r

    @property
    def relative_degrees(self) -> tuple[int, ...]:
        """(r_i1, ..., r_ip)."""
        return self.lin.rs or (self.lin.r,)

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
        """[xi_i^1(x0); phi_i^1(0); ...; xi_i^p(x0); phi_i^p(0)] (SISO: [xi_i(x0); phi_i(0)])."""
        xi = self.lin.xi(self.x0)
        parts, q0 = [], 0
        for sl, c in zip(self.lin.channel_slices, self.comps):
            parts += [xi[sl], self.phi0[q0:q0 + c.order]]
            q0 += c.order
        return np.concatenate(parts)


@dataclass(frozen=True)
class NetworkDesign:
    """The design of a whole experiment (all agents, shared A, B, nu, K, and the predictions)."""

    config: ExperimentConfig
    agents: tuple[AgentDesign, ...]
    channels: tuple[ChannelDesign, ...]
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
    def p(self) -> int:
        """Number of output channels."""
        return len(self.channels)

    @property
    def target(self) -> ClosedLoopTarget:
        """The target closed loop of a single-output network (MIMO: ``channels[l].target``)."""
        return self._single().target

    @property
    def gain(self) -> GainDesign:
        """The gain of a single-output network (MIMO: ``channels[l].gain``)."""
        return self._single().gain

    def _single(self) -> ChannelDesign:
        if len(self.channels) != 1:
            raise ValueError(f"experiment {self.config.name!r} has p = {len(self.channels)} output channels: use "
                             "design.channels[l]")
        return self.channels[0]

    @property
    def r(self) -> int:
        """Network relative degree r = max_i r_i (SISO); MIMO: the largest r_l over the channels."""
        return max(c.r for c in self.channels)

    @property
    def xi_len(self) -> int:
        """Length of every xi_hat_i: r (SISO), sum_l r_l (MIMO)."""
        return sum(c.r for c in self.channels)

    @property
    def N(self) -> int:
        return len(self.agents)

    @property
    def switching(self) -> bool:
        return len(self.adjacencies) > 1

    @functools.cached_property
    def K(self) -> np.ndarray:
        """Cooperative gain K (1 x r; MIMO: block-diagonal p x sum_l r_l of the channels' K_l):
        v_i = -mu K sum_j a_ij (xi_hat_i - xi_hat_j)."""
        if len(self.channels) == 1:
            return self.channels[0].gain.K
        import scipy.linalg  # noqa: PLC0415 (lazy: a node loading a stored design needs no scipy)

        return scipy.linalg.block_diag(*[c.gain.K for c in self.channels])

    def to_dict(self) -> dict:
        """Plain data for YAML/JSON (recorded with every run)."""
        if len(self.channels) > 1:
            return self._to_dict_mimo()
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

    def _to_dict_mimo(self) -> dict:
        chans = []
        for c, pred in zip(self.channels, self.predictions.get("channels", [{}] * self.p)):
            t = c.target
            chans.append({"r": t.r, "b": list(t.b), "poles": list(t.poles), "nu": t.nu.tolist(),
                          "K": c.gain.K.ravel().tolist(), "riccati_residual": c.gain.residual, "offset": c.offset,
                          **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in pred.items()}})
        return {
            "experiment": self.config.name,
            "p": self.p,
            "r": [c.r for c in self.channels],
            "xi_hat_length": self.xi_len,
            "relative_degrees": [list(a.relative_degrees) for a in self.agents],
            "inputs": {a.name: a.lin.m for a in self.agents},
            "augmented": [],
            "gain_kind": self.channels[0].gain.kind,
            "mu": self.mu,
            "channels": chans,
            "alpha": {a.name: [str(e) for e in a.lin.alpha_expr] for a in self.agents},
            "Pi": {a.name: [[str(e) for e in row] for row in a.lin.beta_expr.tolist()] for a in self.agents},
            "eta_states": {a.name: list(a.lin.eta_states) for a in self.agents},
            "stationary_distribution": self.stationary.tolist(),
            **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.predictions.items()
               if k != "channels"},
        }

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


def design_agent(spec: AgentSpec, target: ClosedLoopTarget | tuple[ClosedLoopTarget, ...], *,
                 source: str | None = None, lin: LinearizedAgent | None = None
                 ) -> tuple[LinearizedAgent, tuple[Compensator, ...], np.ndarray]:
    """Linearization, compensators (one per output channel) and phi0 of one agent for the given target
    closed loop(s) (one ClosedLoopTarget, or one per channel)."""
    lin = lin if lin is not None else linearize_agent(spec if spec.affine else augment(spec))
    targets = (target,) if isinstance(target, ClosedLoopTarget) else tuple(target)
    rs = lin.rs or (lin.r,)
    comps = tuple(make_compensator(r_il, t) for r_il, t in zip(rs, targets))
    order = sum(c.order for c in comps)
    if spec.phi0 is None:
        phi0 = np.zeros(order)
    else:
        phi0 = np.asarray(spec.phi0, dtype=float)
        if phi0.shape != (order,):
            if len(comps) == 1:
                what = f"r - r_i = {targets[0].r} - {lin.r} = {order}"
            else:
                what = "sum_l (r_l - r_il) = " + " + ".join(f"({t.r} - {ri})" for t, ri in zip(targets, rs)) \
                       + f" = {order}"
            raise ConfigError(f"expected phi0 of length {what}, found {phi0.shape[0]}", source=source,
                              key=f"agents[{spec.index}].phi0", agent=spec.name)
    return lin, comps, phi0


def design_network(config: ExperimentConfig) -> NetworkDesign:
    """Compute and check the design of an experiment.

    Raises
    ------
    LinearizationError, ConfigError, AssumptionError, RiccatiError, GraphError, MarkovError
        With the agent, key or assumption that failed.
    """
    lins = [linearize_agent(a if a.affine else augment(a)) for a in config.agents]
    d = config.design
    p = config.p
    channels, offset = [], 0
    for l in range(p):
        r = max((lin.rs or (lin.r,))[l] for lin in lins)
        b, poles, key = d.polynomial(l)
        if b is None and poles is None:  # pragma: no cover - the loader requires one
            raise ConfigError(f"no closed-loop polynomial for output channel {l}", source=config.source, key="design")
        try:
            target = companion_target(r, b=b, poles=poles, source=config.source)
        except ConfigError:
            if p == 1:
                raise
            raise ConfigError(f"output channel {l}: network relative degree r_{l + 1} = max_i r_i{l + 1} = {r}, so "
                              f"expected {r - 1} {'coefficients b_2..b_r' if b is not None else 'non-zero poles'}, "
                              f"found {len(b if b is not None else poles)} (give each channel its own polynomial "
                              "in design.channels)", source=config.source, key=key) from None

        if d.gain == "rank1":
            gain = rank1_gain(target.A, target.B, target.nu, d.q1, d.r_hat)
        else:
            Q1 = d.Q1 if d.Q1 is not None else d.q1 * np.outer(target.nu, target.nu)
            if Q1.shape != (r, r):
                raise ConfigError(f"expected Q1 of shape {r}x{r} (r = max r_i = {r}), found "
                                  f"{Q1.shape[0]}x{Q1.shape[1]}", source=config.source, key="design.Q1")
            gain = lqr_gain(target.A, target.B, Q1, d.r_hat)
        channels.append(ChannelDesign(index=l, target=target, gain=gain, offset=offset))
        offset += r
    targets = tuple(c.target for c in channels)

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
        lin, comps, phi0 = design_agent(spec, targets, source=config.source, lin=lin)
        i = spec.index
        agents.append(AgentDesign(
            index=i, name=spec.name, spec=spec, lin=lin, comps=comps,
            x0=spec.x0.copy() if spec.affine else np.append(spec.x0, spec.u0), phi0=phi0,
            in_neighbours=tuple(int(j) for j in np.flatnonzero(a_union[i] > 0)),
            out_neighbours=tuple(int(j) for j in np.flatnonzero(a_union[:, i] > 0)),
        ))

    if len(adjs) == 1:
        for c in channels:
            ev = disagreement_eigenvalues(c.target.A, c.target.B, c.gain.K, d.mu, adjs[0])
            if np.max(ev.real) >= 0:
                raise AssumptionError("Thm1", f"A - mu lambda_k B K is not Hurwitz for every non-zero Laplacian "
                                              f"eigenvalue (max Re = {np.max(ev.real):.3g}"
                                              f"{'' if p == 1 else f', output channel {c.index}'}); the full LQR gain "
                                              "does not tolerate every complex mu*lambda_k on a directed graph: change "
                                              "mu, Q1 or r_hat, or use gain: rank1")
    xi_hat0 = np.array([ag.xi_hat0 for ag in agents])
    per_channel = [predict(c.target, c.gain, mu=d.mu, q1=d.q1, r_hat=d.r_hat, adjacencies=adjs,
                                  stationary=pi, xi_hat0=xi_hat0[:, c.slice], h=config.simulation.h)
                   for c in channels]
    predictions = per_channel[0] if p == 1 else combine_channels(per_channel)

    observer = None
    if d.exchange == "observer":
        if len(adjs) != 1:
            raise ConfigError("design.exchange: observer needs a fixed graph (the Remark after Thm 1): with a "
                              "switching topology a receiver would miss theta_j and v_j while the edge is off",
                              source=config.source, key="design.exchange")
        if p != 1:
            raise ConfigError(f"design.exchange: observer is built for one output channel (the Remark after Thm 1); "
                              f"this network has p = {p}", source=config.source, key="design.exchange")
        observer = make_observer(channels[0].target, h=config.simulation.h, C=d.observer_C, poles=d.observer_poles,
                                 speed=predictions["predicted_speed"], source=config.source)
        predictions.update(observer_predictions(predictions, observer))

    return NetworkDesign(config=config, agents=tuple(agents), channels=tuple(channels), mu=d.mu, adjacencies=adjs,
                         graph_names=names, generator=generator, stationary=pi, predictions=predictions,
                         observer=observer)
