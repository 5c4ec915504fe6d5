"""consensus_core.theory.moments: exact mean-square disagreement of the Markov jump linearized network.

Checked against answers the module does not produce itself:

* one mode (fixed graph): the second moment of a deterministic linear system decays at twice its
  slowest rate: 2 x predictions.consensus_speed_numeric (continuous) and 2 x predictions.sampled_disagreement_rate
  (ZOH), and the exact curve equals the squared disagreement of the centralised reference run (the
  feedback linearization is exact, so the nonlinear plant follows the linear network up to RK4 error);
* a scalar two-mode jump system d' = f_sigma d with f = (-a, 0), Q = [[-q, q], [q, -q]]: the
  second-moment generator is [[-2a - q, q], [q, -q]], rate a + q - sqrt(a^2 + q^2) in closed form;
* two identical modes: the rate does not depend on Q;
* fast switching (Q scaled by 1e3): the rate tends to 2 x the consensus speed of the averaged graph
  (L1 + L2) / 2, which for the paper's switching example is Thm 4's number 0.691/s;
* the rank-1 reduction: z_i = nu^T xi_hat_i obeys z' = -mu sqrt(q1 r_hat) L_sigma z (nu^T A = 0,
  B^T nu = 1), and A's other poles (second-moment rates 2, 4 /s) are faster, so the full rate equals
  that of the N-1 dimensional z system (a much smaller, separately built operator).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from consensus_core.theory import moments
from consensus_core.analysis import metrics
from consensus_core.network import graphs
from consensus_core.design import predictions
from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError, MarkovError
from consensus_core.simulation.reference import simulate_reference

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@functools.lru_cache(maxsize=None)
def _design(name: str):
    return design_network(load_experiment(CONFIGS / f"{name}.yaml"))


def test_disagreement_basis_is_orthonormal_and_kills_consensus():
    T2 = moments.disagreement_basis(5, 3)
    assert T2.shape == (12, 15)
    assert np.allclose(T2 @ T2.T, np.eye(12), atol=1e-14)
    consensus = np.kron(np.ones(5), np.array([0.3, -1.0, 2.0]))
    assert np.allclose(T2 @ consensus, 0.0, atol=1e-14)
    x = np.random.default_rng(0).standard_normal((5, 3))
    assert np.linalg.norm(T2 @ x.ravel()) ** 2 == pytest.approx(((x - x.mean(axis=0)) ** 2).sum(), rel=1e-12)


def test_fixed_graph_rates_are_twice_the_consensus_speed():
    # One mode: E|d|^2 = |d|^2 decays at 2 x the slowest disagreement rate (1.0/s for paper_fixed).
    d = _design("paper_fixed")
    a = d.adjacencies[0]
    A, B, K = d.target.A, d.target.B, d.K
    assert moments.ms_rate_continuous(d) == pytest.approx(2.0 * predictions.consensus_speed_numeric(A, B, K, d.mu, a),
                                                          rel=1e-9)
    assert moments.ms_rate_continuous(d) == pytest.approx(2.0, rel=1e-9)
    for h in (0.01, 0.05):
        assert moments.ms_rate_sampled(d, h) == pytest.approx(
            2.0 * predictions.sampled_disagreement_rate(A, B, K, d.mu, a, h), rel=1e-9)


def test_fixed_graph_curve_equals_reference_run():
    # The exact curve of the linear network against the nonlinear closed loop (reference engine, RK4):
    # they agree to 1e-6 relative over 5 s (RK4 with dt = 2.5 ms is accurate to ~1e-10 here).
    d = _design("paper_fixed")
    ref = simulate_reference(d, T=5.0, h=0.01, substeps=4)
    curve = moments.second_moment_curve(d, h=0.01, num_samples=ref.t.size - 1)
    sq = metrics.squared_disagreement_mean(ref.y)
    assert np.array_equal(curve.t, ref.t)
    assert curve.mean_square[0] == pytest.approx(sq[0], rel=1e-12)  # same initial condition
    assert np.max(np.abs(curve.mean_square - sq) / sq) < 1e-6
    assert curve.rate == pytest.approx(2.0 * d.predictions["predicted_speed_sampled"], rel=1e-9)


@pytest.mark.parametrize("a, q", [(1.0, 1.0), (2.0, 0.5), (0.3, 4.0)])
def test_scalar_two_mode_closed_form(a, q):
    # d' = f_sigma d, f = (-a, 0): generator [[-2a - q, q], [q, -q]], largest eigenvalue
    # -(a + q) + sqrt(a^2 + q^2), so the rate is a + q - sqrt(a^2 + q^2).
    F = [np.array([[-a]]), np.array([[0.0]])]
    Q = np.array([[-q, q], [q, -q]])
    assert moments.jump_ms_rate_continuous(F, Q) == pytest.approx(a + q - np.sqrt(a * a + q * q), rel=1e-12)
    # the sampled-data rate converges to it as h -> 0 (Phi_m = e^{f_m h}, P = e^{Q h})
    h = 1e-4
    Phi = [np.array([[np.exp(-a * h)]]), np.array([[1.0]])]
    assert moments.jump_ms_rate_sampled(Phi, scipy.linalg.expm(Q * h), h) == pytest.approx(
        a + q - np.sqrt(a * a + q * q), rel=1e-3)


def test_identical_modes_rate_does_not_depend_on_q():
    d = _design("paper_fixed")
    F = moments.mode_matrices(d)[0]
    for q in (0.1, 1.0, 10.0):
        Q = np.array([[-q, q], [q, -q]])
        assert moments.jump_ms_rate_continuous([F, F], Q) == pytest.approx(2.0, rel=1e-9)


def test_paper_switching_rates_and_fast_switching_limit():
    # Exact rates of the paper's switching example: 0.5189/s (continuous), within 0.1% with h = 0.02.
    # Fast switching (Q x 1e3) drives the rate to 2 x (speed of the averaged graph (L1 + L2)/2 =
    # half the directed 5-ring): 2 x 0.5 x (1 - cos(2 pi / 5)) = 0.691/s, Thm 4's number.
    d = _design("paper_switching")
    cont = moments.ms_rate_continuous(d)
    assert cont == pytest.approx(0.5189, abs=5e-4)
    assert moments.ms_rate_sampled(d, 0.02) == pytest.approx(cont, rel=1e-3)
    fast = dataclasses.replace(d, generator=d.generator * 1e3)
    limit = 2.0 * 0.5 * (1.0 - np.cos(2.0 * np.pi / 5.0))
    assert moments.ms_rate_continuous(fast) == pytest.approx(limit, rel=1e-2)
    assert d.predictions["predicted_ms_rate_thm4"] == pytest.approx(limit, rel=1e-9)


def test_rank1_reduction_to_z_system():
    # z = nu^T xi_hat: z' = -mu c L_sigma z with c = sqrt(q1 r_hat) B^T nu = 1 here. Its mean-square rate
    # (an (N-1)-dimensional jump system built only from the Laplacians) equals the full rate.
    d = _design("paper_switching")
    N = d.N
    U2 = moments.disagreement_basis(N, 1)
    c = float(np.sqrt(d.config.design.q1 * d.config.design.r_hat) * (d.target.B.T @ d.target.nu)[0])
    Fz = [-d.mu * c * U2 @ graphs.laplacian(a) @ U2.T for a in d.adjacencies]
    assert moments.jump_ms_rate_continuous(Fz, d.generator) == pytest.approx(moments.ms_rate_continuous(d), rel=1e-6)


def test_curve_initial_value_and_stationary_initial_mode():
    d = _design("paper_switching")
    curve = moments.second_moment_curve(d, h=0.02, num_samples=10)
    y0 = np.array([a.xi_hat0[0] for a in d.agents])
    assert curve.mean_square[0] == pytest.approx(float(metrics.squared_disagreement_mean(y0[None, :])[0]), rel=1e-12)
    assert curve.t[-1] == pytest.approx(0.2)
    # initial mode drawn from pi: the expectation is the pi-mixture of the two deterministic starts
    topo = dataclasses.replace(d.config.topology, initial_mode="stationary")
    ds = dataclasses.replace(d, config=dataclasses.replace(d.config, topology=topo))
    mix = moments.second_moment_curve(ds, h=0.02, num_samples=10).mean_square
    per_mode = []
    for m in range(2):
        tm = dataclasses.replace(d.config.topology, initial_mode=m)
        dm = dataclasses.replace(d, config=dataclasses.replace(d.config, topology=tm))
        per_mode.append(moments.second_moment_curve(dm, h=0.02, num_samples=10).mean_square)
    assert np.allclose(mix, 0.5 * per_mode[0] + 0.5 * per_mode[1], rtol=1e-12)


def test_bad_arguments_raise_named_errors():
    d = _design("paper_switching")
    with pytest.raises(ConfigError, match="N"):
        moments.disagreement_basis(1, 3)
    with pytest.raises(ConfigError, match="h"):
        moments.ms_rate_sampled(d, 0.0)
    with pytest.raises(ConfigError, match="num_samples"):
        moments.second_moment_curve(d, h=0.02, num_samples=-1)
    with pytest.raises(ConfigError, match="xi_hat0"):
        moments.second_moment_curve(d, h=0.02, num_samples=3, xi_hat0=np.zeros((4, 3)))
    with pytest.raises(MarkovError, match="generator"):
        moments.jump_ms_rate_continuous([np.eye(2), np.eye(2)], np.zeros((3, 3)))
    with pytest.raises(MarkovError, match="shape"):
        moments.jump_ms_rate_continuous([np.eye(2), np.eye(3)], np.zeros((2, 2)))
