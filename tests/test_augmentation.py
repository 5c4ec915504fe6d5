"""Agents in the general form x' = f(x, u) (Thm 3): input augmentation, in a network mixed with affine agents.

Expectations come from outside the code under test:
* Definition 2's relative degree and the augmented alpha, beta derived by hand for the shipped agents
  (configs/mixed_general.yaml: u + u^3/3 and u + sin(u)/2 enter non-affinely);
* feedback linearisation is exact, so the closed loop's outputs equal the exact zero-order-hold
  discretisation of the linearised network xi_hat(k+1) = (I (x) Ad - mu L (x) Bd K) xi_hat(k), computed
  from the design's A, B, K, mu and L alone (no plant is simulated), to 1e-6;
* the fitted consensus speed is the predicted one to 1 %, and the agreement value the conserved
  sum w_i nu^T xi_hat_i(0) / nu_1 (0.625, set by the root agents 1 and 2) to 1e-6;
* the distributed lockstep run (5 agent nodes + topology manager in one process) equals the
  centralised reference bit for bit (asserted to 1e-9).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import sympy as sp

from consensus_core.analysis import metrics
from consensus_core.config import load_experiment, parse_experiment
from consensus_core.design import design_network
from consensus_core.errors import ConfigError, LinearizationError
from consensus_core.models.augmentation import augment, relative_degree_general
from consensus_core.network import graphs
from consensus_core.simulation.reference import simulate_reference

ROOT = Path(__file__).resolve().parents[1]
MIXED = ROOT / "configs" / "mixed_general.yaml"


def _agent(cfg, name):
    return next(a for a in cfg.agents if a.name == name)


def test_definition2_relative_degree_and_the_augmented_normal_form():
    cfg = load_experiment(MIXED)
    a4, a5 = _agent(cfg, "agent4"), _agent(cfg, "agent5")
    assert not a4.affine and not a5.affine and _agent(cfg, "agent1").affine
    # by hand: d/du h = 0, d/du L_f h = 0, d/du L_f^2 h = 1 + u^2 (agent4); d/du L_f h = 1 + cos(u)/2 (agent5)
    assert relative_degree_general(a4) == 2
    assert relative_degree_general(a5) == 1
    d = design_network(cfg)
    by = {a.name: a for a in d.agents}
    assert [a.r_i for a in d.agents] == [2, 2, 3, 3, 2]     # affine r_i; augmented r_i + 1
    assert d.r == 3 and d.to_dict()["augmented"] == ["agent4", "agent5"]
    x1, x2, u = sp.symbols("x1 x2 u", real=True)
    assert sp.simplify(by["agent4"].lin.beta_expr - (1 + u**2)) == 0
    assert sp.simplify(by["agent4"].lin.alpha_expr - (x1 - u - u**3 / 3)) == 0
    assert sp.simplify(by["agent5"].lin.beta_expr - (1 + sp.cos(u) / 2)) == 0
    assert sp.simplify(by["agent5"].lin.alpha_expr - (x1 - u - sp.sin(u) / 2)) == 0
    # the augmented state is [x; u] with u(0) from the config; x as published stays the plant's
    assert by["agent5"].x0.tolist() == [-1.2, 0.2] and by["agent5"].n_x == 1


def test_an_input_that_never_reaches_the_output_is_named():
    raw = load_experiment(MIXED).raw
    raw["agents"][4]["f"] = ["-x1"]                   # u does not appear at all
    with pytest.raises(LinearizationError, match=r"agent5.*Definition 2.*never reaches the output"):
        design_network(parse_experiment(raw, source="x.yaml"))
    raw = load_experiment(MIXED).raw
    raw["agents"][3]["f"] = ["x2", "-x1"]             # 2 states, no u: d/du L_f^k h = 0 for k = 0..2
    with pytest.raises(LinearizationError, match="agent4"):
        augment(parse_experiment(raw, source="x.yaml").agents[3])


@pytest.mark.parametrize("change, key, match", [
    (lambda a: a.update(u0=1.0), "agents[0].u0", "general form"),                 # u0 on an affine agent
    (lambda a: a.update(input="x1", f=["x2", "x1"], g=None) or a.pop("g"), "agents[0].input", "clashes"),
    (lambda a: a.update(h="x2 + u") or a.pop("g"), "agents[0].h", "unknown symbol"),  # h depends on x only
])
def test_config_errors_name_the_key(change, key, match):
    raw = load_experiment(MIXED).raw
    change(raw["agents"][0])
    with pytest.raises(ConfigError, match=match) as err:
        parse_experiment(raw, source="x.yaml")
    assert err.value.key == key and err.value.agent == "agent1"


def _linear_network_outputs(design, num_samples: int) -> np.ndarray:
    """y_i(t_k) of the exact ZOH-discretised linearised network, from the design only."""
    A, B, K, mu, h = design.target.A, design.target.B, design.K, design.mu, design.config.simulation.h
    r, N = design.r, design.N
    E = scipy.linalg.expm(np.block([[A * h, B * h], [np.zeros((1, r + 1))]]))
    Ad, Bd = E[:r, :r], E[:r, r:]
    Phi = np.kron(np.eye(N), Ad) - mu * np.kron(graphs.laplacian(design.adjacencies[0]), Bd @ K)
    z = np.concatenate([a.xi_hat0 for a in design.agents])
    out = np.zeros((num_samples + 1, N))
    for k in range(num_samples + 1):
        out[k] = z.reshape(N, r)[:, 0]
        z = Phi @ z
    return out


def test_mixed_network_follows_the_linearised_network_reaches_the_predicted_speed_and_agreement():
    design = design_network(load_experiment(MIXED))
    ref = simulate_reference(design)
    lin = _linear_network_outputs(design, design.config.simulation.num_samples)
    assert np.max(np.abs(ref.y[:, :, 0] - lin)) < 1e-6
    fit = metrics.fit_decay_rate(ref.t, metrics.disagreement(ref.y))
    assert fit.rate == pytest.approx(design.predictions["predicted_speed_sampled"], rel=0.01)
    assert design.predictions["predicted_agreement"] == pytest.approx(0.625, abs=1e-12)
    assert np.max(np.abs(ref.y[-1, :, 0] - design.predictions["predicted_agreement"])) < 1e-6
    # the published plant input of an augmented agent is its input state; its first move is w h
    assert ref.u[4][0, 0] == 0.0 and ref.u[4][1, 0] != pytest.approx(0.2, abs=1e-12)


@pytest.mark.timeout(300)
def test_distributed_lockstep_equals_the_reference(context):
    from consensus_agent.inprocess import run_inprocess

    design = design_network(load_experiment(MIXED, overrides={"simulation": {"T": 1.0}}))
    run = run_inprocess(design, mode="lockstep", context=context, timeout=200.0)
    ref = simulate_reference(design)
    for name in ("y", "xi_hat", "v"):
        np.testing.assert_allclose(getattr(run, name), getattr(ref, name), rtol=0, atol=1e-9, err_msg=name)
    for field in ("x", "u", "phi"):
        for a, b in zip(getattr(run, field), getattr(ref, field)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, err_msg=field)


from rosfixtures import context, domain  # noqa: E402,F401  (pytest fixtures)
