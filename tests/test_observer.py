"""The observer variant (the Remark after Thm 1): agents exchange theta_i = C xi_hat_i and v_i only.

Expectations come from outside the code under test:
* pole placement: the error matrix (I - L C) e^{A h} has the eigenvalues exp(p h) of the chosen
  continuous-time poles p, and the paper's continuous gain M gives eig(A - M C) = p (closed forms);
* the estimation error of every agent, fed with the simulated plants' xi_hat and v, follows
  e(k) = ((I - L C) e^{A h})^k e(0) (the error model of the remark, sampled) and decays at
  -max Re p, fitted to 1 %;
* feedback linearisation is exact, so the outputs equal the exact zero-order-hold discretisation of
  the linearised network with observers (xi_hat and estimates of every agent, e^{A h} and its input
  integral computed here with scipy, no plant simulated) to 1e-6;
* sum_i w_i nu^T xi_hat_i is conserved whatever the estimates are (sum_i w_i v_i = 0), so the
  agreement value is the full exchange's 0.625; the fitted speed is the predicted one to 1 %;
* (A, C) observability: C = nu^T sees only the conserved mode and is refused;
* the distributed lockstep run (5 agent nodes + topology manager in one process), whose agents subscribe
  to each other's AgentExchange (theta, v) and never to their AgentState, equals the centralised
  reference bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from consensus_core.analysis import metrics
from consensus_core.analysis.run_report import analyse_trajectory
from consensus_core.config import load_experiment
from consensus_core.design import design_network
from consensus_core.design.closed_loop import companion_target
from consensus_core.design.observer import make_observer
from consensus_core.errors import AssumptionError, ConfigError
from consensus_core.network import graphs
from consensus_core.simulation.estimates import EstimateBank, estimation_errors
from consensus_core.simulation.reference import simulate_reference

ROOT = Path(__file__).resolve().parents[1]
OBSERVER = ROOT / "configs" / "paper_observer.yaml"
SWITCHING = ROOT / "configs" / "paper_switching.yaml"


def _zoh(A, B, h):
    r = A.shape[0]
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, r + 1))]]) * h)
    return E[:r, :r], E[:r, r:]


@pytest.mark.parametrize("r, poles, C", [
    (1, [-4.0], [[1.0]]),
    (3, [-6.0, -9.0, -12.0], [[1.0, 0.0, 0.0]]),
    (3, [complex(-3, 2), complex(-3, -2), -5.0], [[1.0, 0.0, 0.0]]),
    (4, [-2.0, -2.0, -7.0, -7.0], [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]]),  # repeated: two rows
])
def test_observer_poles_are_placed(r, poles, C):
    target = companion_target(r, poles=tuple(-1.0 - k for k in range(r - 1)))
    h = 0.01
    obs = make_observer(target, h=h, C=C, poles=poles)
    want = np.sort_complex(np.exp(np.asarray(poles, dtype=complex) * h))
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(obs.error_matrix)), want, rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(target.A - obs.M @ obs.C)),
                               np.sort_complex(np.asarray(poles, dtype=complex)), rtol=0, atol=1e-6)
    assert obs.error_rate == pytest.approx(-max(complex(p).real for p in poles), abs=0)


def test_unobservable_and_malformed_observers_are_refused():
    target = companion_target(3, b=(2.0, 3.0))
    with pytest.raises(AssumptionError, match="not observable"):
        make_observer(target, h=0.01, C=[target.nu.tolist()])
    with pytest.raises(ConfigError, match="design.observer.C"):
        make_observer(target, h=0.01, C=[[1.0, 0.0]])
    with pytest.raises(ConfigError, match="3 observer poles"):
        make_observer(target, h=0.01, poles=[-1.0, -2.0])
    with pytest.raises(ConfigError, match="negative real part"):
        make_observer(target, h=0.01, poles=[-1.0, -2.0, 0.5])
    with pytest.raises(ConfigError, match="conjugate pairs"):
        make_observer(target, h=0.01, poles=[complex(-1, 1), -2.0, -3.0])
    with pytest.raises(ConfigError, match="repeated"):
        make_observer(target, h=0.01, poles=[-2.0, -2.0, -3.0])


@pytest.mark.parametrize("overrides, key", [
    ({"design": {"exchange": "gossip"}}, "design.exchange"),
    ({"design": {"exchange": "full"}}, "design.observer"),
    ({"design": {"observer": {"gain": 1}}}, "design.observer"),
    ({"design": {"observer": {"poles": [[-1.0, 2.0, 3.0], -2.0, -3.0]}}}, r"design.observer.poles\[0\]"),
    ({"design": {"observer": {"C": [[1, 0]]}}}, "design.observer.C"),
])
def test_config_errors_name_the_key(overrides, key):
    with pytest.raises(ConfigError, match=key) as err:
        design_network(load_experiment(OBSERVER, overrides=overrides))
    assert "paper_observer.yaml" in str(err.value)


def test_switching_topology_or_several_output_channels_with_the_observer_are_refused():
    with pytest.raises(ConfigError, match="design.exchange.*fixed graph"):
        design_network(load_experiment(SWITCHING, overrides={"design": {"exchange": "observer"}}))
    with pytest.raises(ConfigError, match="design.exchange.*one output channel.*p = 2"):
        design_network(load_experiment(ROOT / "configs" / "mimo_example.yaml",
                                       overrides={"design": {"exchange": "observer"}}))


def _linear_network_with_observers(design, num_samples):
    """Outputs y_i(t_k) of the ZOH linearised network whose cooperative input uses the estimates."""
    A, B, obs = design.target.A, design.target.B, design.observer
    Ad, Bd = _zoh(A, B, design.config.simulation.h)
    C, L, K, mu = obs.C, obs.L, np.asarray(design.K), design.mu
    a = design.adjacencies[0]
    N = design.N
    xi = np.array([ag.xi_hat0 for ag in design.agents])
    chk = xi @ C.T @ np.linalg.pinv(C).T                 # C^+ C xi_hat(0)
    v = np.zeros((N, 1))
    y = np.zeros((num_samples + 1, N))
    for k in range(num_samples + 1):
        if k > 0:
            pred = chk @ Ad.T + v @ Bd.T
            chk = pred + (xi @ C.T - pred @ C.T) @ L.T
        y[k] = xi[:, 0]
        v = np.array([-mu * (K @ sum(a[i, j] * (chk[i] - chk[j]) for j in range(N))) for i in range(N)])
        xi = xi @ Ad.T + v @ Bd.T
    return y


@pytest.fixture(scope="module")
def observer_run():
    design = design_network(load_experiment(OBSERVER))
    return design, simulate_reference(design)


def test_network_with_observers_follows_the_linearised_network_speed_and_agreement(observer_run):
    design, ref = observer_run
    K = design.config.simulation.num_samples
    assert np.max(np.abs(ref.y[:, :, 0] - _linear_network_with_observers(design, K))) < 1e-6
    # the observer poles (-6, -9, -12) are faster than the consensus modes: the speed is unchanged
    assert design.predictions["predicted_speed_sampled_observer"] == design.predictions["predicted_speed_sampled"]
    fit = metrics.fit_decay_rate(ref.t, metrics.disagreement(ref.y))
    assert fit.rate == pytest.approx(design.predictions["predicted_speed_sampled_observer"], rel=0.01)
    w = graphs.left_null_vector(design.adjacencies[0])
    conserved = ref.xi_hat @ design.target.nu @ w                  # sum_i w_i nu^T xi_hat_i(t_k)
    np.testing.assert_allclose(conserved, conserved[0], rtol=0, atol=1e-9)
    assert design.predictions["predicted_agreement"] == pytest.approx(0.625, abs=1e-12)
    assert np.max(np.abs(ref.y[-1, :, 0] - 0.625)) < 1e-6


def test_observer_error_follows_the_error_model_and_decays_at_the_pole_rate(observer_run):
    design, ref = observer_run
    obs = design.observer
    bank = EstimateBank(obs, range(design.N))
    Ad, _ = _zoh(design.target.A, design.target.B, obs.h)
    F = (np.eye(obs.r) - obs.L @ obs.C) @ Ad
    num = ref.t.size
    err = np.zeros((num, design.N, obs.r))
    for k in range(num):
        for i in range(design.N):
            err[k, i] = ref.xi_hat[k, i] - bank.update(i, k, obs.output(ref.xi_hat[k, i]), ref.v[k, i])
    # e(k) = F^k e(0): the error of each agent is decoupled from the network
    pred = np.zeros_like(err)
    pred[0] = err[0]
    for k in range(1, num):
        pred[k] = pred[k - 1] @ F.T
    scale = np.abs(err[0]).max()
    assert np.max(np.abs(err - pred)) < 1e-7 * scale
    norm = np.linalg.norm(err.reshape(num, -1), axis=1)
    fit = metrics.fit_decay_rate(ref.t, norm, t_start=1.0, t_end=3.0)
    assert fit.rate == pytest.approx(-max(p.real for p in obs.poles), rel=0.01)
    # the run report rebuilds the same estimates from the recorded xi_hat and v
    report = analyse_trajectory(ref, design=design)
    assert report.observer_error_rate == 6.0
    assert report.observer_error_fit.rate == pytest.approx(6.0, rel=0.01)
    np.testing.assert_array_equal(estimation_errors(obs, ref.xi_hat, ref.v), err)


def test_a_lost_sample_is_bridged_by_prediction_with_v_held():
    """Real time can lose samples of a neighbour: folding in sample k after k - 2 predicts twice with the
    newer v held, then corrects with theta(k)."""
    design = design_network(load_experiment(OBSERVER))
    obs = design.observer
    Ad, Bd = _zoh(design.target.A, design.target.B, obs.h)
    bank = EstimateBank(obs, [3])
    start = bank.update(3, 5, np.array([0.4]), np.zeros(1))
    np.testing.assert_array_equal(start, [0.4, 0.0, 0.0])           # C^+ theta for C = [1, 0, 0]
    v, theta = np.array([0.2]), np.array([0.1])
    got = bank.update(3, 7, theta, v)
    pred = Ad @ (Ad @ start + Bd @ v) + Bd @ v
    np.testing.assert_allclose(got, pred + obs.L @ (theta - obs.C @ pred), rtol=0, atol=1e-15)
    assert bank.sample(3) == 7
    with pytest.raises(ValueError, match="not newer"):
        bank.update(3, 7, theta, v)
    with pytest.raises(ValueError, match="not followed"):
        bank.update(2, 8, theta, v)


@pytest.mark.timeout(300)
def test_real_time_run_with_observers_completes_without_drops(context):
    from consensus_agent.inprocess import run_inprocess

    design = design_network(load_experiment(OBSERVER, overrides={"simulation": {"T": 1.0}}))
    run = run_inprocess(design, mode="realtime", context=context, timeout=200.0)
    assert run.t.size == design.config.simulation.num_samples + 1
    assert np.all(np.isfinite(run.y)) and np.all(np.isfinite(run.v))
    assert all(not dropped for dropped in run.meta["link_dropped"].values())


@pytest.mark.timeout(300)
def test_distributed_lockstep_with_only_theta_and_v_on_the_wire_equals_the_reference(context):
    """No agent subscribes to another agent's AgentState: they receive AgentExchange (theta, v) only,
    and the run equals the reference bit for bit."""
    from consensus_agent.inprocess import InProcessRun

    design = design_network(load_experiment(OBSERVER, overrides={"simulation": {"T": 1.0}}))
    with InProcessRun(design, context=context) as inproc:
        for node in inproc.agents:
            # the node's DDS subscriptions and its link's (co-hosted peers: through the process-local bus)
            topics = {sub.topic_name for sub in [*node.subscriptions, *node.link.subscriptions]}
            peers = {design.agents[j].name for j in node.agent.in_neighbours}
            # lockstep flow control: the progress of the out-neighbours whose exchange it does not read
            flow = {design.agents[o].name for o in node.agent.out_neighbours if o not in node.agent.in_neighbours}
            # ... and of the in-process monitor, an observer that must see every sample
            assert topics == ({f"/consensus/{p}/exchange" for p in peers} | {"/consensus/topology"}
                              | {f"/consensus/{o}/progress" for o in flow | {"run_monitor"}})
        run = inproc.run(timeout=200.0)
    assert all(not dropped for dropped in run.meta["link_dropped"].values())
    ref = simulate_reference(design)
    for name in ("y", "xi_hat", "v"):
        np.testing.assert_array_equal(getattr(run, name), getattr(ref, name), err_msg=name)
    for field in ("x", "u", "phi"):
        for a, b in zip(getattr(run, field), getattr(ref, field)):
            np.testing.assert_array_equal(a, b, err_msg=field)


from rosfixtures import context, domain  # noqa: E402,F401  (pytest fixtures)
