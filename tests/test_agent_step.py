"""Tests of consensus_core.simulation.agent_step: one agent over one sample against a tight ODE solve, against the
exact linear closed loop of eq. (10), RK4's order, the cooperative input, and non-finite states."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from consensus_core.simulation.agent_step import AgentStepper, cooperative_input
from consensus_core.config import parse_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import SimulationError
from models import agent, paper_config, two_agent_config

H = 0.01


@pytest.fixture(scope="module")
def design():
    return design_network(parse_experiment(paper_config()))


def stepper(design, i, h=H, substeps=4):
    return AgentStepper(design.agents[i], h=h, substeps=substeps)


def paper_rhs(lin, r_i, v):
    """The closed loop written from the paper for b = (2, 3), r = 3: x' = f + g u, u = (u_hat - alpha)/beta,
    with u_hat = phi_1 and phi' = [0, -2] xi - 3 phi + v (eq. 8, r_i = 2), or the static law
    u_hat = -2 xi_2 - 3 xi_3 + v (r_i = 3)."""
    n = lin.n

    def rhs(_t, s):
        x, phi = s[:n], s[n:]
        xi = lin.xi(x)
        if r_i == 2:
            u_hat = phi[0]
        else:
            u_hat = -2.0 * xi[1] - 3.0 * xi[2] + v
        u = (u_hat - lin.alpha(x)) / lin.beta(x)
        dx = lin.f(x) + lin.g(x) * u
        if r_i == 3:
            return dx
        return np.concatenate([dx, [-2.0 * xi[1] - 3.0 * phi[0] + v]])

    return rhs


def random_state(rng, st, scale=0.5):
    return st.initial_state() + rng.uniform(-scale, scale, st.n + st.q)


def tight_solution(st, s, v, h):
    rhs = paper_rhs(st.agent.lin, st.agent.r_i, v)
    sol = solve_ivp(rhs, (0.0, h), s, method="DOP853", rtol=1e-13, atol=1e-13)
    assert sol.success
    return sol.y[:, -1]


# ---------------------------------------------------------------------------------- one sample


@pytest.mark.parametrize("i", range(5))
def test_advance_matches_a_tight_ode_solve(design, i):
    # RK4 with dt = h/4 = 2.5e-3 has a local error ~ dt^5 * |s^(5)| ~ 1e-13 here; 1e-9 leaves ample margin
    rng = np.random.default_rng(i)
    st = stepper(design, i)
    for _ in range(3):
        s = random_state(rng, st)
        v = rng.uniform(-1.0, 1.0)
        np.testing.assert_allclose(st.advance(s, np.array([v])), tight_solution(st, s, v, H), rtol=0, atol=1e-9)


def exact_linear_step(A, B, xi_hat, v, h):
    # xi_hat(t + h) = e^{A h} xi_hat + int_0^h e^{A s} ds B v, both blocks from one augmented exponential
    r = A.shape[0]
    M = np.zeros((r + 1, r + 1))
    M[:r, :r], M[:r, r:] = A, B
    E = scipy.linalg.expm(M * h)
    return E[:r, :r] @ xi_hat + E[:r, r] * v


@pytest.mark.parametrize("i", [0, 2])
def test_feedback_linearized_agent_follows_the_identical_linear_loop(design, i):
    # eq. (10): with the linearizing feedback and the compensator, xi_hat obeys xi_hat' = A xi_hat + B v
    # exactly, so one sample of the nonlinear plant is one exact step of the linear system, up to RK4 error
    rng = np.random.default_rng(10 + i)
    st = stepper(design, i)
    A, B = design.target.A, design.target.B
    for _ in range(4):
        s = random_state(rng, st)
        v = rng.uniform(-1.0, 1.0)
        got = st.xi_hat(st.advance(s, np.array([v])))
        np.testing.assert_allclose(got, exact_linear_step(A, B, st.xi_hat(s), v, H), rtol=0, atol=1e-8)


@pytest.mark.parametrize("i", [0, 2])
def test_rk4_is_fourth_order(design, i):
    # classical RK4: the global error over one sample is C dt^4 + O(dt^5), so doubling the substeps
    # divides it by ~16 (h = 0.1 keeps dt in the asymptotic range and the errors far above the reference's 1e-13)
    rng = np.random.default_rng(20 + i)
    h = 0.1
    s = random_state(rng, stepper(design, i), scale=0.3)
    v = 0.7
    ref = tight_solution(stepper(design, i), s, v, h)
    errs = [np.abs(stepper(design, i, h=h, substeps=m).advance(s, np.array([v])) - ref).max() for m in (2, 4, 8)]
    for coarse, fine in zip(errs, errs[1:]):
        assert 14.0 < coarse / fine < 18.0


def test_views_of_the_state(design):
    st = stepper(design, 2)
    s = np.array([0.2, 0.4, -0.1])
    # agent 3: y = x2, xi = [x2, x2^2 + x3, x1 + 2 x2^3 + 3 x2 x3], no phi
    assert st.output(s).tolist() == [0.4]
    np.testing.assert_allclose(st.xi_hat(s), [0.4, 0.06, 0.2 + 0.128 - 0.12], rtol=1e-14)
    # u = (u_hat - alpha) / beta with u_hat = -2 xi_2 - 3 xi_3 + v and the paper's alpha_3
    x1, x2, x3 = s
    alpha = x1 * (x2 + x3) + (6 * x2**2 + 3 * x3) * (x2**2 + x3) + 3 * x2 * (x1 + x2 * x3)
    xi = st.xi_hat(s)
    v = 0.3
    np.testing.assert_allclose(st.plant_input(s, np.array([v])), [-2 * xi[1] - 3 * xi[2] + v - alpha], rtol=1e-13)
    # agent 1: s = [x; phi], u = (phi - 0) / 1
    st1 = stepper(design, 0)
    np.testing.assert_array_equal(st1.plant_input(np.array([0.5, 1.0, 0.0, 0.25]), np.array([9.0])), [0.25])
    np.testing.assert_array_equal(st1.xi_hat(np.array([0.5, 1.0, 0.0, 0.25])), [1.0, 0.0, 0.25])


def test_state_from_inverts_the_published_views(design):
    # a restarted agent rebuilds s_i from its last AgentState (x, u, phi): exactly the state it had
    rng = np.random.default_rng(3)
    for i in (0, 2):                      # agent1 has a compensator (phi), agent3 none
        st = stepper(design, i)
        s = random_state(rng, st)
        v = np.array([0.7])
        back = st.state_from(st.plant_state(s), st.plant_input(s, v), st.compensator_state(s))
        np.testing.assert_array_equal(back, s)
    with pytest.raises(SimulationError, match=r"agent 'agent1': expected phi of 1 finite numbers, found \[\]"):
        stepper(design, 0).state_from([0.1, 0.2, 0.3], [0.0], [])
    with pytest.raises(SimulationError, match="agent 'agent3': expected x of 3 finite numbers"):
        stepper(design, 2).state_from([0.1, float("nan"), 0.3], [0.0], [])


def test_state_from_an_augmented_agent_keeps_its_input_state():
    from consensus_core.config import load_experiment
    from pathlib import Path

    d = design_network(load_experiment(Path(__file__).resolve().parents[1] / "configs" / "mixed_general.yaml"))
    st = next(AgentStepper(a, h=H, substeps=4) for a in d.agents if a.augmented)
    s = st.initial_state() + 0.1
    back = st.state_from(st.plant_state(s), st.plant_input(s, np.zeros(1)), st.compensator_state(s))
    np.testing.assert_array_equal(back, s)        # [x; u; phi]: u is the augmented agent's state


def test_initial_state_is_a_copy(design):
    st = stepper(design, 0)
    s = st.initial_state()
    np.testing.assert_array_equal(s, [0.5, 1.0, 0.0, 0.0])
    s[0] = 99.0
    assert st.initial_state()[0] == 0.5


# -------------------------------------------------------------------------- cooperative input


K = np.array([[2.0, 3.0, 1.0]])


def test_cooperative_input_by_hand():
    # v_i = -mu K sum_j a_ij (xi_hat_i - xi_hat_j) (eq. 12); a_i0 = 0, so neighbour 0's NaN must be ignored
    xi_i = np.array([1.0, -0.5, 0.25])
    xi_1 = np.array([0.5, 0.5, 0.0])
    xi_3 = np.array([-1.0, 0.0, 2.0])
    a_row = np.array([0.0, 0.5, 0.0, 2.0, 0.0])
    v = cooperative_input(K, 0.7, a_row, xi_i, {0: np.full(3, np.nan), 1: xi_1, 3: xi_3})
    # 0.5 (xi_i - xi_1) + 2 (xi_i - xi_3) = 0.5 [0.5, -1, 0.25] + 2 [2, -0.5, -1.75] = [4.25, -1.5, -3.375]
    expected = -0.7 * (2.0 * 4.25 + 3.0 * -1.5 + 1.0 * -3.375)
    assert v.shape == (1,)
    assert v[0] == pytest.approx(expected, rel=1e-15)


def test_cooperative_input_without_neighbours_is_zero():
    assert cooperative_input(K, 1.0, np.zeros(3), np.ones(3), {}).tolist() == [0.0]


def test_cooperative_input_is_independent_of_insertion_order_bitwise():
    # the sum runs over j in ascending order whatever the dict order, so every caller gets identical bits
    rng = np.random.default_rng(3)
    n = 6
    a_row = rng.uniform(0.1, 3.0, n)
    a_row[2] = 0.0
    xi_i = rng.normal(size=3)
    nbrs = {j: rng.normal(size=3) * 10 ** rng.uniform(-8, 8) for j in range(n)}
    acc = np.zeros(3)
    for j in range(n):                       # ascending order, a_ij = 0 skipped
        if a_row[j] != 0.0:
            acc += a_row[j] * (xi_i - nbrs[j])
    expected = -0.9 * (K @ acc)
    for perm in itertools.islice(itertools.permutations(range(n)), 0, None, 37):
        v = cooperative_input(K, 0.9, a_row, xi_i, {j: nbrs[j] for j in perm})
        np.testing.assert_array_equal(v, expected)


# ------------------------------------------------------------------------------ non-finite states


def escaping_design(entry):
    return design_network(parse_experiment(two_agent_config(entry)))


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning",
                            "ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("entry", [
    # x' = x^2 + u, y = x with x0 = 1e200: x^2 overflows, so the state is NaN after the first stage
    agent("esc", ["x"], ["x**2"], ["1"], "x", [1e200]),
    # internal dynamics x1' = x1^2 (not ISS, A2 fails) escapes at t = 1/x1(0) = 1e-100 s; y = x2, x2' = u
    agent("esc", ["x1", "x2"], ["x1**2", "0"], ["0", "1"], "x2", [1e100, 0.0]),
])
def test_non_finite_state_raises_simulation_error_naming_the_agent(entry):
    d = escaping_design(entry)
    st = AgentStepper(d.agents[0], h=H, substeps=4)
    with pytest.raises(SimulationError, match="agent 'esc'"):
        st.advance(st.initial_state(), np.array([0.0]), t=0.0)


def test_a_finite_start_of_the_same_plant_advances():
    # the same feedback-linearized plant from x0 = 1 is simply x' = u_hat (alpha = x^2 is cancelled)
    d = escaping_design(agent("esc", ["x"], ["x**2"], ["1"], "x", [1.0]))
    st = AgentStepper(d.agents[0], h=H, substeps=4)
    s1 = st.advance(st.initial_state(), np.array([0.0]), t=0.0)
    assert np.all(np.isfinite(s1))


def test_beta_crossing_zero_is_an_error_after_a_warning():
    # issue 10: beta crossing zero went unflagged (u jumped from 140 to -183). Here x1'' = (1 - x1) u, so
    # beta = 1 - x1 (beta(x0) = 1); a small held v drives x1 slowly (< 0.01 per sample near x1 = 1) through
    # 1. |beta| < 0.01 (x1 > 0.99) must be warned about first, and the crossing must stop the agent.
    entry = agent("sing", ["x1", "x2"], ["x2", "0"], ["0", "1 - x1"], "x1", [0.0, 0.0])
    d = design_network(parse_experiment(two_agent_config(entry)))
    st = AgentStepper(d.agents[0], h=H, substeps=4)
    s, v = st.initial_state(), np.array([0.3])      # x1 = 1 near t = sqrt(2/0.3) = 2.6 s, 0.0077 per sample
    k, before = 0, None
    with pytest.raises(SimulationError, match=r"agent 'sing': beta_i crossed zero over \[[\d.]+, [\d.]+\) s") as e:
        while k < 5000:
            before = s
            s = st.advance(s, v, t=k * H)
            k += 1
    assert 0.99 < before[0] < 1.0                        # the last state had 1 - x1 = beta in (0, 0.01)
    assert st.beta_warning is not None and "agent 'sing': beta_i = " in st.beta_warning
    assert 0 < float(st.beta_warning.split("beta_i = ")[1].split()[0]) <= 0.01       # printed to 3 digits
    assert "beta(x0) = 1" in str(e.value)
