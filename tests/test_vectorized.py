"""consensus_core.simulation.batch: the batch engine against the reference, and the mean-square behaviour
of the switching example against an exact second-moment computation and against Thm 4.

Independent answer for the mean square: xi_hat follows a linear Markov jump system exactly (the
feedback linearization makes xi_hat_i' = A xi_hat_i + B v_i). Under the sampled-data scheme,
xi_hat(t_{k+1}) = Phi_{sigma_k} xi_hat(t_k) with Phi_m = I (x) Ad - mu L_m (x) Bd K (exact ZOH
discretisation) and sigma_k a discrete Markov chain with transition matrix expm(Q h). The second
moments X_j(k) = E[d d^T 1{sigma_k = j}] of the disagreement coordinates d obey
X_j(k+1) = sum_i P_ij F_i X_i(k) F_i^T, a deterministic recursion (no sampling of paths), and the
asymptotic mean-square rate is -ln(spectral radius of that linear map) / h. In continuous time the
generator of the second moments is X_k' = F_k X_k + X_k F_k^T + sum_j q_jk X_j. Both live in
consensus_core.theory.moments (tested on closed forms in tests/test_moments.py).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest

from consensus_core.theory import moments
from consensus_core.analysis import metrics
from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError, MarkovError
from consensus_core.network.markov import MarkovPath, sample_path_from_seed
from consensus_core.simulation.reference import simulate_reference
from consensus_core.simulation.batch import BatchTrajectory, simulate_batch

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

#: Monte Carlo settings of the mean-square tests (h = 0.02 with 2 RK4 substeps: the ZOH moves the exact
#: mean-square rate by < 0.1% against continuous time, see test_exact_ms_rates_and_thm4_bound).
MS_RUNS, MS_T, MS_H, MS_SUBSTEPS = 200, 30.0, 0.02, 2
#: Window of the rate fit: after the fast modes (A's poles, mean-square rates >= 2/s) have died out and
#: before the 200-run average is dominated by a handful of slow runs (the product of random matrices
#: makes |d|^2 heavy-tailed; beyond ~20 s the sample mean falls measurably below the exact mean).
MS_WINDOW = (5.0, 20.0)


@functools.lru_cache(maxsize=None)
def _design(name: str):
    return design_network(load_experiment(CONFIGS / f"{name}.yaml"))


# ---------------------------------------------------------------- agreement with the reference


def test_batch_agrees_with_reference_run_by_run():
    # Same seeds -> same Markov paths -> the same trajectories as simulate_reference, to 1e-10 (not
    # bitwise: array and scalar floating-point paths in numpy may round differently).
    d = _design("paper_switching")
    seeds = [1, 2, 3, 4]
    batch = simulate_batch(d, runs=4, seeds=seeds, T=10.0, h=0.02, substeps=2)
    assert isinstance(batch, BatchTrajectory)
    assert batch.y.shape == (4, 501, 5, 1) and batch.xi_hat.shape == (4, 501, 5, 3) and batch.mode.shape == (4, 501)
    for m, seed in enumerate(seeds):
        ref = simulate_reference(d, T=10.0, h=0.02, substeps=2, seed=seed)
        assert np.array_equal(batch.mode[m], ref.mode)
        assert np.max(np.abs(batch.xi_hat[m] - ref.xi_hat)) < 1e-10
        assert np.max(np.abs(batch.y[m] - ref.y)) < 1e-10
    assert np.array_equal(batch.t, ref.t)
    assert len({tuple(m) for m in batch.mode.tolist()}) == 4  # four different realisations


def test_batch_initial_states_agree_with_reference():
    # Run m with x0_batch[m] is the reference run of the design whose agents start at x0_batch[m].
    d = _design("paper_fixed")
    rng = np.random.default_rng(0)
    x0 = np.stack([np.stack([a.x0 for a in d.agents])] * 3) + 0.2 * rng.standard_normal((3, 5, 3))
    batch = simulate_batch(d, runs=3, x0_batch=x0, T=2.0, h=0.05, substeps=2)
    for m in range(3):
        agents = tuple(dataclasses.replace(a, x0=x0[m, i]) for i, a in enumerate(d.agents))
        ref = simulate_reference(dataclasses.replace(d, agents=agents), T=2.0, h=0.05, substeps=2)
        assert np.max(np.abs(batch.xi_hat[m] - ref.xi_hat)) < 1e-10
    # the per-agent list form is the same input
    again = simulate_batch(d, runs=3, x0_batch=[x0[:, i, :] for i in range(5)], T=2.0, h=0.05, substeps=2)
    assert np.array_equal(again.xi_hat, batch.xi_hat)


def test_explicit_paths_equal_seeded_paths_and_default_seeds():
    d = _design("paper_switching")
    paths = [sample_path_from_seed(d.generator, horizon=2.0, initial_mode=0, seed=s) for s in (1, 2)]
    a = simulate_batch(d, runs=2, paths=paths, T=2.0, h=0.05, substeps=2)
    b = simulate_batch(d, runs=2, T=2.0, h=0.05, substeps=2)  # default seeds: config seed (1) + m
    assert b.seeds.tolist() == [1, 2] and a.seeds.tolist() == [-1, -1]
    assert np.array_equal(a.xi_hat, b.xi_hat) and np.array_equal(a.mode, b.mode)
    assert a.meta["engine"] == "vectorized"


def test_fast_paths_run_as_explicit_paths_of_the_same_switch_times():
    # paths="fast": other paths than the per-seed ones (same law, tests/test_markov.py), but each run is
    # the closed loop of the switching signal reported in meta["switch_times"]
    d = _design("paper_switching")
    fast = simulate_batch(d, runs=3, T=2.0, h=0.05, substeps=2, paths="fast")
    assert fast.meta["paths"] == "fast" and fast.seeds.tolist() == [-1, -1, -1]
    # two modes alternate, so the modes follow from sigma(0) and the switch count
    paths = [MarkovPath(switch_times=st, modes=[(int(fast.mode[m, 0]) + k) % 2 for k in range(len(st))],
                        horizon=2.0, num_modes=2) for m, st in enumerate(fast.meta["switch_times"])]
    explicit = simulate_batch(d, runs=3, T=2.0, h=0.05, substeps=2, paths=paths)
    assert np.array_equal(explicit.mode, fast.mode) and np.array_equal(explicit.xi_hat, fast.xi_hat)
    again = simulate_batch(d, runs=3, T=2.0, h=0.05, substeps=2, paths="fast")
    assert np.array_equal(again.xi_hat, fast.xi_hat)
    with pytest.raises(ConfigError, match="paths"):
        simulate_batch(d, runs=2, T=1.0, paths="quick")


def test_bad_arguments_raise_named_errors():
    d = _design("paper_switching")
    with pytest.raises(ConfigError, match="runs"):
        simulate_batch(d, runs=0, T=1.0)
    with pytest.raises(ConfigError, match="seeds"):
        simulate_batch(d, runs=3, seeds=[1, 2], T=1.0)
    with pytest.raises(ConfigError, match="x0_batch"):
        simulate_batch(d, runs=2, x0_batch=np.zeros((3, 5, 3)), T=1.0)
    with pytest.raises(MarkovError, match="paths"):
        simulate_batch(d, runs=2, paths=[sample_path_from_seed(d.generator, horizon=1.0, initial_mode=0, seed=1)],
                       T=1.0)


# ---------------------------------------------------------------- exact second moments


def _fit_rate(t: np.ndarray, series: np.ndarray) -> float:
    return metrics.fit_decay_rate(t, series, t_start=MS_WINDOW[0], t_end=MS_WINDOW[1]).rate


@pytest.fixture(scope="module")
def ms_batch():
    d = _design("paper_switching")
    batch = simulate_batch(d, runs=MS_RUNS, seeds=list(range(1, MS_RUNS + 1)), T=MS_T, h=MS_H, substeps=MS_SUBSTEPS)
    sq = metrics.squared_disagreement_mean(batch.y)  # (M, K+1): per run, mean over pairs of |y_i - y_j|^2
    curve = moments.second_moment_curve(d, h=MS_H, num_samples=batch.t.size - 1)
    exact, sampled_rate = curve.mean_square, curve.rate
    # bootstrap over runs for the statistical uncertainty of the fitted rate
    rng = np.random.default_rng(12345)
    boot = np.array([_fit_rate(batch.t, sq[rng.integers(0, MS_RUNS, MS_RUNS)].mean(axis=0)) for _ in range(400)])
    return {"design": d, "batch": batch, "sq": sq, "exact": exact, "sampled_rate": sampled_rate,
            "measured_rate": _fit_rate(batch.t, sq.mean(axis=0)), "boot": boot}


def test_ms_disagreement_decays(ms_batch):
    # Mean-square consensus (Thm 4's conclusion): E[|y_i - y_j|^2] falls by > 5 decades over 30 s and
    # every 1-second average is below the previous one.
    t, mean = ms_batch["batch"].t, ms_batch["sq"].mean(axis=0)
    assert mean[-1] < 1e-5 * mean[0]
    per_second = mean[: (mean.size - 1) // 50 * 50].reshape(-1, 50).mean(axis=1)
    assert np.all(np.diff(per_second) < 0)


def test_ms_monte_carlo_matches_exact_second_moment(ms_batch):
    # The sample mean over 200 runs estimates the exact E[.] of the jump-linear recursion: within
    # 4 standard errors at t = 1, 2.5, 5, 10, 15 s (independent of the simulator: the exact curve
    # uses only A, B, K, mu, the Laplacians, Q, h and xi_hat(0)).
    t, sq, exact = ms_batch["batch"].t, ms_batch["sq"], ms_batch["exact"]
    assert exact[0] == pytest.approx(sq[0, 0], rel=1e-12)  # the same initial condition, deterministic
    for tk in (1.0, 2.5, 5.0, 10.0, 15.0):
        k = int(round(tk / MS_H))
        mc, se = sq[:, k].mean(), sq[:, k].std(ddof=1) / np.sqrt(MS_RUNS)
        assert abs(mc - exact[k]) < 4.0 * se, (tk, mc, exact[k], se)


def test_ms_measured_rate_matches_exact_rate(ms_batch):
    # The fitted rate of the Monte Carlo mean agrees with the fitted rate of the exact mean on the same
    # window, within 3 bootstrap standard deviations.
    t = ms_batch["batch"].t
    exact_fit = _fit_rate(t, ms_batch["exact"])
    measured, boot_sd = ms_batch["measured_rate"], float(ms_batch["boot"].std(ddof=1))
    print(f"\nmean-square rate on [{MS_WINDOW[0]:g}, {MS_WINDOW[1]:g}] s: measured {measured:.4f} "
          f"+- {boot_sd:.4f} (bootstrap sd, {MS_RUNS} runs), exact {exact_fit:.4f}; asymptotic exact "
          f"{ms_batch['sampled_rate']:.4f} (sampled), Thm 4 bound {ms_batch['design'].predictions['predicted_ms_rate_thm4']:.4f}")
    assert abs(measured - exact_fit) < 3.0 * boot_sd


def test_exact_ms_rates_and_thm4_bound(ms_batch):
    # Pinned numbers (deterministic linear algebra, no Monte Carlo):
    # * the asymptotic mean-square decay rate of the disagreement is 0.5189/s in continuous time and
    #   0.5184/s with h = 0.02 (the ZOH changes it by < 0.1%);
    # * Thm 4 (eq. 36) states pi* mu sqrt(q1 r_hat) B^T nu lambda_min(L_u + L_u^T) = 0.5 * 1.382 = 0.691/s.
    # The exact rate is BELOW the stated bound: for this example Thm 4's rate is not a guaranteed bound.
    # (Its proof replaces E[delta^T (L_sigma(t) + L_sigma(t)^T) delta] by
    # E[delta^T sum_k pi_k (L_k + L_k^T) delta], which needs delta(t) independent of sigma(t); 0.691 is
    # the fast-switching limit, 2 x the rate 0.3455 of the averaged graph (L1 + L2) / 2.)
    d = ms_batch["design"]
    cont = moments.ms_rate_continuous(d)
    bound = d.predictions["predicted_ms_rate_thm4"]
    assert cont == pytest.approx(0.5189, abs=5e-4)
    assert ms_batch["sampled_rate"] == pytest.approx(cont, rel=1e-3)
    assert bound == pytest.approx(0.5 * (2 - 2 * np.cos(2 * np.pi / 5)), rel=1e-9)  # 0.6910
    assert cont < bound


@pytest.mark.xfail(strict=True, reason="Thm 4's rate 0.691/s exceeds the true mean-square rate of this example "
                                       "(exact 0.519/s, measured ~0.55/s); see test_exact_ms_rates_and_thm4_bound")
def test_ms_rate_at_least_thm4_bound(ms_batch):
    # The check the paper's claim implies: measured rate >= bound - 2 bootstrap sd.
    bound = ms_batch["design"].predictions["predicted_ms_rate_thm4"]
    assert ms_batch["measured_rate"] >= bound - 2.0 * float(ms_batch["boot"].std(ddof=1))
