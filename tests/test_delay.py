"""consensus_core.theory.delay (the exact rate of the delayed linearised network) against answers it does
not produce:

* no delay: the undelayed sampled-data rate of design/predictions.py;
* model ``difference`` with the rank-1 gain: z_i = nu^T xi_hat_i obeys z(k+1) = z(k) - h mu c L z(k-d)
  (nu^T Ad = nu^T, nu^T Bd = h), one scalar delay equation per Laplacian eigenvalue gamma, whose roots
  (np.roots of z^{d+1} - z^d + h mu c gamma) and the poles of A set the rate; its break point is the
  Levin-May bound: z(k+1) = z(k) - a z(k-d) decays iff 0 < a < 2 sin(pi / (2 (2d + 1)));
* model ``neighbour``: z_i(k+1) = (1 - h mu c deg_i) z_i(k) + h mu c sum_j a_ij z_j(k-d) is a convex
  combination of past values when h mu c deg_i <= 1, so no delay stops consensus (no break point); and a
  plain recursion of the delayed network (written here) decays at the predicted rate.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from consensus_core.analysis.metrics import disagreement, envelope, fit_decay_rate
from consensus_core.config import load_experiment
from consensus_core.design.closed_loop import zoh_matrices
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError
from consensus_core.network import graphs
from consensus_core.theory.delay import break_point, delay_prediction
from consensus_core.design.predictions import sampled_disagreement_rate

FIXED = Path(__file__).resolve().parents[1] / "configs" / "paper_fixed.yaml"
FAST = {"design": {"b": [6.0, 5.0]}}     # poles {0, -2, -3}: the Laplacian modes set the undelayed rate


@pytest.fixture(scope="module")
def designs():
    return {"paper": design_network(load_experiment(FIXED)), "fast": design_network(load_experiment(FIXED, overrides=FAST))}


def _parts(design):
    c = design.channels[0]
    return c.target.A, c.target.B, np.asarray(c.gain.K, dtype=float)


@pytest.mark.parametrize("which", ["paper", "fast"])
@pytest.mark.parametrize("model", ["neighbour", "difference"])
def test_no_delay_is_the_undelayed_sampled_rate(designs, which, model):
    d = designs[which]
    A, B, K = _parts(d)
    want = sampled_disagreement_rate(A, B, K, d.mu, d.adjacencies[0], 0.01)
    got = delay_prediction(d, h=0.01, delay=0, model=model)
    assert got.rate == pytest.approx(want, rel=1e-9) and got.converges


def _difference_rate_closed_form(design, h, d):
    A, B, K = _parts(design)
    c = (K @ B).item()                                   # sqrt(q1 r_hat) B^T nu
    rates = [-p.real for p in np.linalg.eigvals(A) if abs(p) > 1e-9]     # the poles of A other than 0
    for gamma in graphs.laplacian_eigenvalues(design.adjacencies[0]):
        if abs(gamma) > 1e-9:
            poly = np.zeros(d + 2, dtype=complex)
            poly[0], poly[1], poly[-1] = 1.0, -1.0, h * design.mu * c * gamma
            rates.append(-np.log(np.abs(np.roots(poly)).max()) / h)
    return min(rates)


@pytest.mark.parametrize("which", ["paper", "fast"])
@pytest.mark.parametrize("d", [1, 4, 12, 30])
def test_difference_model_rate_is_the_scalar_delay_equations(designs, which, d):
    design = designs[which]
    got = delay_prediction(design, h=0.01, delay=d, model="difference")
    assert got.rate == pytest.approx(_difference_rate_closed_form(design, 0.01, d), rel=1e-7, abs=1e-9)


def test_break_points(designs):
    design = designs["paper"]
    h = 0.05
    A, B, K = _parts(design)
    a_max = h * design.mu * (K @ B).item() * max(g.real for g in graphs.laplacian_eigenvalues(design.adjacencies[0]))
    levin_may = next(d for d in range(100) if a_max >= 2 * np.sin(np.pi / (2 * (2 * d + 1))))
    assert levin_may == 10                             # a_max = 0.15
    assert break_point(design, h=h, model="difference", max_delay=15) == levin_may
    assert not delay_prediction(design, h=h, delay=levin_may, model="difference").converges
    assert delay_prediction(design, h=h, delay=levin_may - 1, model="difference").converges
    assert break_point(design, h=h, model="neighbour", max_delay=15) is None   # convex combinations: none
    with pytest.raises(ConfigError, match="max_delay"):
        break_point(design, h=h, model="neighbour", max_delay=-1)
    with pytest.raises(ConfigError, match="model"):
        delay_prediction(design, h=h, delay=1, model="both")


def test_neighbour_model_plain_recursion_decays_at_the_predicted_rate(designs):
    design = designs["fast"]
    h, d, T = 0.01, 12, 20.0
    A, B, K = _parts(design)
    Ad, Bd = zoh_matrices(A, B, h)
    a, mu = design.adjacencies[0], design.mu
    deg = np.diag(a.sum(axis=1))
    X = [np.array([ag.xi_hat0 for ag in design.agents])]
    for k in range(int(round(T / h))):
        cur, old = X[-1], X[max(0, k - d)]
        X.append(cur @ Ad.T - mu * (deg @ cur - a @ old) @ K.T @ Bd.T)
    e = disagreement(np.array(X)[:, :, 0])
    t = np.arange(e.size) * h
    env = envelope(e, 50)
    fit = fit_decay_rate(t[: env.size], env, t_start=10.0, t_end=19.0)
    pred = delay_prediction(design, h=h, delay=d, model="neighbour")
    # the next mode decays at 2.0/s, 0.6/s faster: from t = 10 s its share is below e^-6, which bounds the
    # slope's bias far below the 0.5 % allowed; the delay moved the rate from 1.51/s by more than 4 %
    assert fit.rate == pytest.approx(pred.rate, rel=5e-3)
    assert abs(pred.rate - delay_prediction(design, h=h, delay=0, model="neighbour").rate) > 0.04 * pred.rate
