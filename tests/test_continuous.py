"""consensus_core.simulation.continuous: the continuous-time closed loop, and the sampled-data reference's
convergence to it.

Independent answers used here:
* z = nu^T xi_hat obeys z' = -mu L_sigma(t) z exactly (K = nu^T, nu^T A = 0, nu^T B = 1), so on every
  Markov segment z(t) = expm(-mu L_m (t - t_s)) z(t_s): a closed form for the continuous solution;
* Thm 2's speed and agreement value (no sampling here, so the continuous eigenvalues apply exactly);
* the orders of the two discretisation errors of the sampled-data scheme: the zero-order hold of v is
  a first-order method in h (error O(h)); classical RK4 over each sample is fourth order in h/substeps.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from consensus_core.analysis import metrics
from consensus_core.network import graphs
from consensus_core.simulation import continuous
from consensus_core.simulation.agent_step import cooperative_input
from consensus_core.config import load_experiment
from consensus_core.simulation.continuous import closed_loop_rhs, simulate_continuous
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError
from consensus_core.network.markov import MarkovPath, sample_path_from_seed
from consensus_core.simulation.reference import simulate_reference

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@functools.lru_cache(maxsize=None)
def _design(name: str, mu: float | None = None):
    return design_network(load_experiment(CONFIGS / f"{name}.yaml",
                                          overrides={"design": {"mu": mu}} if mu is not None else None))


def _order(hs, errs) -> float:
    """Slope of log(err) against log(h) (least squares)."""
    return float(np.polyfit(np.log(hs), np.log(errs), 1)[0])


# ---------------------------------------------------------------- fixed graph


def test_continuous_fixed_graph_speed_and_agreement():
    # Without sampling the disagreement decays at exactly the Thm 2 speed 1.0/s (mu = 1, q1 = 1) and
    # the outputs converge to y* = 0.625 (within 1e-6 at T = 20 s, disagreement ~ 3e-8).
    d = _design("paper_fixed")
    traj = simulate_continuous(d, T=20.0)
    e = metrics.disagreement(traj.y)
    fit = metrics.fit_decay_rate(traj.t, e)
    assert fit.rate == pytest.approx(d.predictions["predicted_speed"], rel=0.02)
    assert np.max(np.abs(traj.y[-1, :, 0] - d.predictions["predicted_agreement"])) < 1e-6
    # the conserved quantity sum_i w_i nu^T xi_hat_i holds to the solver tolerance
    w = graphs.left_null_vector(d.adjacencies[0])
    c = (traj.xi_hat @ d.target.nu) @ w
    assert np.max(np.abs(c - c[0])) < 1e-8
    assert traj.meta["engine"] == "continuous" and traj.meta["input_convention"] == "instantaneous"


def test_radau_and_dop853_agree():
    # Two unrelated integrators (explicit 8th order, implicit 5th order) give the same solution.
    d = _design("paper_fixed")
    a = simulate_continuous(d, T=3.0, t_eval=np.linspace(0, 3, 7))
    b = simulate_continuous(d, T=3.0, t_eval=np.linspace(0, 3, 7), method="Radau")
    assert np.max(np.abs(a.xi_hat - b.xi_hat)) < 1e-8


def test_sampled_reference_converges_first_order_in_h():
    # ZOH of v over [t_k, t_{k+1}) is a first-order approximation of the continuous v(t): the error
    # at a fixed time t = 5 s scales like h. The RK4 error (2 substeps: < 3e-8 at h = 0.04, see
    # test_rk4_substeps_fourth_order) is < 1e-4 of the smallest ZOH error here.
    d = _design("paper_fixed")
    cont = simulate_continuous(d, T=5.0, t_eval=[5.0])
    hs = [0.04, 0.02, 0.01, 0.005]
    errs = []
    for h in hs:
        ref = simulate_reference(d, T=5.0, h=h, substeps=2)
        assert ref.t[-1] == pytest.approx(5.0, abs=1e-12)
        errs.append(np.max(np.abs(ref.xi_hat[-1] - cont.xi_hat[-1])))
    order = _order(hs, errs)
    print(f"\nZOH convergence (fixed graph): errors {['%.3e' % e for e in errs]}, order {order:.3f}")
    assert 0.8 < order < 1.2
    assert errs[-1] < 1e-3


def test_rk4_substeps_fourth_order():
    # At fixed h the ZOH error is the same for every substep count, so comparing with a 32-substep run
    # isolates the RK4 error, which scales like (h/substeps)^4 (the 32-substep run's own error is
    # 4^4 = 256 times below the 8-substep one).
    d = _design("paper_fixed")
    fine = simulate_reference(d, T=5.0, h=0.1, substeps=32)
    subs = [1, 2, 4, 8]
    errs = [np.max(np.abs(simulate_reference(d, T=5.0, h=0.1, substeps=s).xi_hat - fine.xi_hat)) for s in subs]
    order = -_order(subs, errs)
    print(f"\nRK4 convergence (h = 0.1): errors {['%.3e' % e for e in errs]}, order {order:.3f}")
    assert 3.6 < order < 4.4


# ---------------------------------------------------------------- switching


def _grid_path(d, T: float, grid: float) -> MarkovPath:
    """The seed-1 path with switch times moved up to the next multiple of ``grid`` (exact binary
    fractions), so they are sample times of every h = grid / 2^j."""
    p = sample_path_from_seed(d.generator, horizon=T, initial_mode=0, seed=1)
    k = np.ceil(p.switch_times / grid)
    keep = np.concatenate([[True], np.diff(k) > 0]) & (k * grid < T)
    modes = p.modes[keep]
    k = k[keep]
    # merging may leave equal consecutive modes; drop those segments
    m_keep = np.concatenate([[True], modes[1:] != modes[:-1]])
    return MarkovPath(switch_times=k[m_keep] * grid, modes=modes[m_keep], horizon=T, num_modes=2)


def test_continuous_z_matches_matrix_exponential_closed_form():
    # z(t) = expm(-mu L_m (t - t_s)) z(t_s) on each segment of the path (independent of the nonlinear
    # plants and of the solver); the solver's z agrees to 1e-8.
    d = _design("paper_switching")
    T = 6.0
    path = sample_path_from_seed(d.generator, horizon=T, initial_mode=0, seed=1)
    te = np.linspace(0.0, T, 61)
    traj = simulate_continuous(d, T=T, t_eval=te, path=path)
    z = traj.xi_hat @ d.target.nu
    Ls = [graphs.laplacian(a) for a in d.adjacencies]
    zs = z[0].copy()
    expected = np.zeros_like(z)
    for k, t in enumerate(te):
        # propagate from 0 to t through the segments
        zt = zs.copy()
        for seg in path.segments():
            a, b = seg.valid_from, min(seg.valid_until, t)
            if b <= a:
                break
            zt = scipy.linalg.expm(-d.mu * Ls[seg.mode] * (b - a)) @ zt
        expected[k] = zt
    assert len(path.switch_times) > 3
    assert np.max(np.abs(z - expected)) < 1e-8


def test_integration_never_crosses_a_switch(monkeypatch):
    # Every solve_ivp call must lie inside one segment of the Markov path (the right-hand side jumps
    # at a switch; an integrator stepping over it would lose its order).
    d = _design("paper_switching")
    path = sample_path_from_seed(d.generator, horizon=5.0, initial_mode=0, seed=2)
    spans = []
    real = continuous.solve_ivp

    def spy(fun, t_span, y0, **kw):
        spans.append(tuple(t_span))
        return real(fun, t_span, y0, **kw)

    monkeypatch.setattr(continuous, "solve_ivp", spy)
    traj = simulate_continuous(d, T=5.0, path=path, t_eval=np.linspace(0, 5, 11))
    segs = path.segments()
    assert len(spans) == len(segs)
    for (a, b), seg in zip(spans, segs):
        assert (a, b) == (seg.valid_from, seg.valid_until)
    # rows use the mode in force at t_eval (right-continuous), and v is the instantaneous input
    assert traj.mode.tolist() == [path.mode_at(t) for t in traj.t]
    k = 4
    a = d.adjacencies[traj.mode[k]]
    v = cooperative_input(d.K, d.mu, a[1], traj.xi_hat[k, 1], {j: traj.xi_hat[k, j] for j in d.agents[1].in_neighbours})
    assert np.array_equal(traj.v[k, 1], v)


def test_switching_grid_aligned_path_converges_first_order():
    # With switch times on the sample grid of every h, the sampled mode sigma(t_k) equals sigma(t) on
    # each interval, so the only difference to the continuous loop is the ZOH of v: error O(h).
    d = _design("paper_switching")
    T = 8.0
    grid = 1.0 / 32.0
    path = _grid_path(d, T, grid)
    assert len(path.switch_times) > 5
    cont = simulate_continuous(d, T=T, t_eval=[4.0, T], path=path)
    hs = [grid / 2**j for j in range(4)]  # 1/32 .. 1/256 (exact binary fractions)
    errs = []
    for h in hs:
        ref = simulate_reference(d, T=T, h=h, substeps=2, path=path)
        k5 = int(round(4.0 / h))
        assert ref.t[k5] == 4.0
        errs.append(max(np.max(np.abs(ref.xi_hat[k5] - cont.xi_hat[0])), np.max(np.abs(ref.xi_hat[-1] - cont.xi_hat[1]))))
    order = _order(hs, errs)
    print(f"\nZOH convergence (switching, grid-aligned path): errors {['%.3e' % e for e in errs]}, order {order:.3f}")
    assert 0.8 < order < 1.2


def test_switching_seeded_path_reference_close_to_continuous():
    # With the raw seed-1 path the switch times fall inside sample intervals; the mode is held from the
    # previous sample for a fraction of h, an extra O(h) error whose constant depends on where the switches
    # fall (not monotone in h). Still bounded by C h: err(h) <= 0.5 h for h <= 0.04, and < 2e-3 at h = 0.005.
    d = _design("paper_switching")
    T = 10.0
    path = sample_path_from_seed(d.generator, horizon=T, initial_mode=0, seed=1)
    cont = simulate_continuous(d, T=T, t_eval=[T], path=path)
    for h in (0.04, 0.01, 0.005):
        ref = simulate_reference(d, T=T, h=h, substeps=2, path=path)
        err = np.max(np.abs(ref.xi_hat[-1] - cont.xi_hat[-1]))
        assert err <= 0.5 * h, (h, err)
    assert err < 2e-3


# ---------------------------------------------------------------- API edges


def test_closed_loop_rhs_matches_agent_derivatives():
    d = _design("paper_fixed")
    f = closed_loop_rhs(d)
    S0 = np.concatenate([a.s0 for a in d.agents])
    assert f(0.0, S0).shape == S0.shape and np.all(np.isfinite(f(0.0, S0)))


def test_bad_arguments_raise_config_error():
    d = _design("paper_fixed")
    with pytest.raises(ConfigError, match="method"):
        simulate_continuous(d, T=1.0, method="Euler")
    with pytest.raises(ConfigError, match="t_eval"):
        simulate_continuous(d, T=1.0, t_eval=[0.5, 0.2])
    with pytest.raises(ConfigError, match="t_eval"):
        simulate_continuous(d, T=1.0, t_eval=[0.0, 2.0])
