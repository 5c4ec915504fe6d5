"""consensus_core.theory.linear_network: the exact ZOH linearised network's disagreement series.

Checked against answers it does not produce: the nonlinear closed loop of the centralised reference
(feedback linearisation is exact, so they agree to the integrator's error), and the sampled-data
decay rate from the eigenvalues of the discretised network (design.predictions).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from consensus_core.analysis import metrics
from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError
from consensus_core.simulation.reference import simulate_reference
from consensus_core.design import predictions
from consensus_core.theory.linear_network import disagreement_series

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@functools.lru_cache(maxsize=None)
def _design(name: str, **overrides):
    return design_network(load_experiment(CONFIGS / f"{name}.yaml",
                                          overrides={"design": dict(overrides)} if overrides else None))


def test_equals_the_nonlinear_reference_run():
    # xi_hat of the nonlinear closed loop follows the linear network exactly; RK4 (dt = 2.5 ms) keeps the
    # difference below 1e-6 relative over 8 s (the disagreement falls by ~4 decades there).
    d = _design("paper_fixed")
    ref = simulate_reference(d, T=8.0, h=0.01, substeps=4)
    t, e = disagreement_series(d, h=0.01, num_samples=ref.t.size - 1)
    e_ref = metrics.disagreement(ref.y)
    assert np.allclose(t, ref.t, rtol=0, atol=1e-12)
    assert e[0] == pytest.approx(2.8, rel=1e-12)  # y_i(0) spread over [-1.2, 1.6] in configs/paper_fixed.yaml
    assert np.max(np.abs(e - e_ref) / e_ref) < 1e-6


@pytest.mark.parametrize("mu, h", [(1.0, 0.01), (0.1, 0.05)])
def test_late_decay_rate_is_the_sampled_data_rate(mu, h):
    # long after the faster modes have died out, the series decays at -ln(max |eig Phi|)/h, the rate
    # design.predictions computes from the discretised network's eigenvalues
    d = _design("paper_fixed", mu=mu)
    rate = predictions.sampled_disagreement_rate(d.target.A, d.target.B, np.asarray(d.K, dtype=float), d.mu,
                                                 d.adjacencies[0], h)
    t_late = 60.0 / rate
    t, e = disagreement_series(d, h=h, num_samples=int(round(t_late / h)))
    fit = metrics.fit_decay_rate(t, e, t_start=0.5 * t_late, t_end=t_late, floor=0.0)
    assert fit.rate == pytest.approx(rate, rel=1e-3)
    assert e[-1] < 1e-20 * e[0]  # followed far below any round-off floor of the state itself


def test_invalid_arguments_raise_named_errors():
    d = _design("paper_fixed")
    with pytest.raises(ConfigError, match="num_samples"):
        disagreement_series(d, h=0.01, num_samples=-1)
    with pytest.raises(ConfigError, match="mode"):
        disagreement_series(d, h=0.01, num_samples=3, mode=1)
    with pytest.raises(ConfigError, match="h"):
        disagreement_series(d, h=0.0, num_samples=3)
