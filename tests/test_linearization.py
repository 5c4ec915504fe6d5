"""Tests of consensus_core.models.linearization: exact symbolic results for the paper's agents (Section V),
numeric checks of the normal form (eq. 7) and of the lambdify boundary, and every refusal."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from consensus_core.errors import LinearizationError
from consensus_core.models.linearization import lie_derivative, linearize_agent
from models import agent, agent_spec, paper_agents

X1, X2, X3 = sp.symbols("x1 x2 x3", real=True)


@pytest.fixture(scope="module")
def paper_lins():
    return [linearize_agent(agent_spec(a)) for a in paper_agents()]


def random_states(rng, n, m=6, scale=1.0):
    return rng.uniform(-scale, scale, (m, n))


# ------------------------------------------------------------------------- exact symbolic results


def test_relative_degrees_of_the_paper_agents(paper_lins):
    # Section V: "the relative degrees of agents 1,2,4,5 are 2 and of agent 3 is 3"
    assert [lin.r for lin in paper_lins] == [2, 2, 3, 2, 2]


def test_alpha_3_equals_the_papers_expression(paper_lins):
    # Section V: alpha_3 = x1(x2 + x3) + (6 x2^2 + 3 x3)(x2^2 + x3) + 3 x2 (x1 + x2 x3)
    paper = X1 * (X2 + X3) + (6 * X2**2 + 3 * X3) * (X2**2 + X3) + 3 * X2 * (X1 + X2 * X3)
    assert sp.simplify(paper_lins[2].alpha_expr - paper) == 0


def test_beta_is_one_for_all_and_alpha_zero_for_the_chain_agents(paper_lins):
    # Section V: beta_i = 1 for every agent, alpha_i = 0 for i in {1, 2, 4, 5}
    for lin in paper_lins:
        assert sp.simplify(lin.beta_expr - 1) == 0
    for k in (0, 1, 3, 4):
        assert sp.simplify(paper_lins[k].alpha_expr) == 0


def test_xi_maps(paper_lins):
    # xi = [h, L_f h, ...]: for agents 1,2,4,5 h = x2, L_f h = x3;
    # for agent 3 h = x2, L_f h = x2^2 + x3, L_f^2 h = 2 x2 (x2^2 + x3) + (x1 + x2 x3) = x1 + 2 x2^3 + 3 x2 x3
    for k in (0, 1, 3, 4):
        assert [sp.simplify(e - t) for e, t in zip(paper_lins[k].xi_exprs, (X2, X3))] == [0, 0]
    expected3 = (X2, X2**2 + X3, X1 + 2 * X2**3 + 3 * X2 * X3)
    assert len(paper_lins[2].xi_exprs) == 3
    assert [sp.simplify(e - t) for e, t in zip(paper_lins[2].xi_exprs, expected3)] == [0, 0, 0]


def test_lie_g_vanishes_below_the_relative_degree(paper_lins):
    # Definition 1: L_g L_f^k h = 0 for k < r - 1 and = beta for k = r - 1
    for lin in paper_lins:
        assert len(lin.lie_g) == lin.r
        assert all(sp.simplify(e) == 0 for e in lin.lie_g[:-1])
        assert sp.simplify(lin.lie_g[-1] - lin.beta_expr) == 0


def test_eta_states(paper_lins):
    # n = 3: r = 2 leaves one internal state; x1 completes (x2, x3) to a coordinate change, and agent 3
    # (r = n) has no internal dynamics
    assert [lin.eta_states for lin in paper_lins] == [("x1",), ("x1",), (), ("x1",), ("x1",)]


def test_lie_derivative_closed_form():
    # L_f (x1 x2) for f = (x2, -x1) is x2^2 - x1^2
    assert sp.expand(lie_derivative(X1 * X2, sp.Matrix([X2, -X1]), (X1, X2)) - (X2**2 - X1**2)) == 0


# ------------------------------------------------------------------ the normal form, numerically


def five_point_directional_derivative(fn, x, d, step=1e-2):
    # d/ds fn(x + s d) at s = 0 by the 5-point stencil: exact for polynomials of degree <= 4 in s, and
    # every xi map here is a polynomial of degree <= 3, so only rounding (~1e-14 / step) remains
    return (-fn(x + 2 * step * d) + 8 * fn(x + step * d) - 8 * fn(x - step * d) + fn(x - 2 * step * d)) / (12 * step)


def test_normal_form_along_f_plus_g_u(paper_lins):
    # eq. (7): d/dt xi = [xi_2, ..., xi_r, alpha + beta u] along x' = f(x) + g(x) u, for any x and u
    rng = np.random.default_rng(1)
    for lin in paper_lins:
        for x in random_states(rng, lin.n):
            u = rng.uniform(-2.0, 2.0)
            xdot = lin.f(x) + lin.g(x) * u
            dxi = five_point_directional_derivative(lin.xi, x, xdot)
            xi = lin.xi(x)
            expected = np.concatenate([xi[1:], [lin.alpha(x) + lin.beta(x) * u]])
            np.testing.assert_allclose(dxi, expected, rtol=1e-9, atol=1e-9)


def test_normal_form_by_the_chain_rule(paper_lins):
    # the same identity with an exact Jacobian (sympy, lambdified here, independent of the library's functions)
    rng = np.random.default_rng(2)
    for lin in paper_lins:
        X = sp.symbols(" ".join(lin.states), real=True)
        jac = sp.lambdify([X], sp.Matrix(lin.xi_exprs).jacobian(sp.Matrix(X)), "numpy")
        for x in random_states(rng, lin.n):
            u = rng.uniform(-2.0, 2.0)
            J = np.array(jac(x), dtype=float)
            dxi = J @ (lin.f(x) + lin.g(x) * u)
            xi = lin.xi(x)
            expected = np.concatenate([xi[1:], [lin.alpha(x) + lin.beta(x) * u]])
            np.testing.assert_allclose(dxi, expected, rtol=1e-12, atol=1e-12)


def test_coordinate_change_is_nonsingular(paper_lins):
    # Phi = (xi, eta): for agents 1,2,4,5 the Jacobian rows are e2, e3, e1 and for agent 3
    # [[0,1,0],[0,2 x2,1],[1,6 x2^2+3 x3,3 x2]], so |det| = 1 everywhere (expanding along the first column)
    rng = np.random.default_rng(3)
    for lin, spec in zip(paper_lins, paper_agents()):
        def phi(x, lin=lin):
            return np.concatenate([lin.xi(x), lin.eta(x)])
        for x in [np.array(spec["x0"])] + list(random_states(rng, lin.n, m=3)):
            J = np.column_stack([five_point_directional_derivative(phi, x, e) for e in np.eye(lin.n)])
            assert abs(np.linalg.det(J)) == pytest.approx(1.0, abs=1e-9)


# ------------------------------------------------------------------------ the lambdify boundary


def sympy_value(expr, states, x):
    return float(sp.sympify(expr).subs({sp.Symbol(s, real=True): sp.Float(v, 30) for s, v in zip(states, x)}).evalf(30))


def test_lambdified_functions_agree_with_sympy(paper_lins):
    # spot checks of every numeric function against sympy's own evaluation at 30 digits
    rng = np.random.default_rng(4)
    specs = [agent_spec(a) for a in paper_agents()]
    for lin, spec in zip(paper_lins, specs):
        for x in random_states(rng, lin.n, m=4, scale=1.5):
            np.testing.assert_allclose(lin.f(x), [sympy_value(e, lin.states, x) for e in spec.f], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(lin.g(x), [sympy_value(e, lin.states, x) for e in spec.g], rtol=1e-12, atol=1e-12)
            assert lin.h(x) == pytest.approx(sympy_value(spec.h, lin.states, x), rel=1e-12, abs=1e-12)
            np.testing.assert_allclose(lin.xi(x), [sympy_value(e, lin.states, x) for e in lin.xi_exprs],
                                       rtol=1e-12, atol=1e-12)
            assert lin.alpha(x) == pytest.approx(sympy_value(lin.alpha_expr, lin.states, x), rel=1e-12, abs=1e-12)
            assert lin.beta(x) == pytest.approx(sympy_value(lin.beta_expr, lin.states, x), rel=1e-12, abs=1e-12)
            # parts() evaluates everything with shared subexpressions, so it may differ in the last bit
            f, g, alpha, beta, xi = lin.parts(x)
            np.testing.assert_allclose(np.concatenate([f, g, [alpha, beta], xi]),
                                       np.concatenate([lin.f(x), lin.g(x), [lin.alpha(x), lin.beta(x)], lin.xi(x)]),
                                       rtol=1e-14, atol=1e-14)


def test_vectorised_calls_match_columnwise_calls(paper_lins):
    # an (n, M) array is M states at once; constant components ('0', '1') must broadcast to length M
    rng = np.random.default_rng(5)
    M = 7
    for lin in paper_lins:
        Xs = rng.uniform(-1.0, 1.0, (lin.n, M))
        cols = [Xs[:, m] for m in range(M)]
        for name, width in (("f", lin.n), ("g", lin.n), ("xi", lin.r), ("eta", lin.n - lin.r)):
            fn = getattr(lin, name)
            out = fn(Xs)
            assert out.shape == (width, M)
            np.testing.assert_allclose(out, np.column_stack([fn(c) for c in cols]).reshape(width, M), rtol=1e-15)
        for name in ("h", "alpha", "beta"):
            fn = getattr(lin, name)
            out = fn(Xs)
            assert out.shape == (M,)
            np.testing.assert_allclose(out, [fn(c) for c in cols], rtol=1e-15)


def test_single_state_calls_return_plain_shapes(paper_lins):
    lin = paper_lins[2]
    x = np.array([0.2, 0.4, -0.1])
    assert lin.f(x).shape == (3,) and lin.xi(x).shape == (3,) and lin.eta(x).shape == (0,)
    assert isinstance(lin.h(x), float) and isinstance(lin.alpha(x), float) and isinstance(lin.beta(x), float)


def test_params_are_substituted_before_linearization():
    # f written with a parameter k = 4 is the same agent as agent 4 written with the literal 4
    with_param = agent("agent4", ["x1", "x2", "x3"], ["-k*x1 - x1**3 + x2", "x3", "0"], ["0", "0", "1"], "x2",
                       [0.0, 1.6, -0.5], params={"k": 4})
    lit = linearize_agent(agent_spec(paper_agents()[3]))
    par = linearize_agent(agent_spec(with_param))
    assert par.r == lit.r == 2
    assert sp.simplify(par.alpha_expr - lit.alpha_expr) == 0
    x = np.array([0.3, -0.2, 0.7])
    np.testing.assert_array_equal(par.f(x), lit.f(x))


# ---------------------------------------------------------------------------------- refusals


def test_relative_degree_undefined():
    # x1' = -x1, x2' = u, y = x1: the input never reaches x1, so L_g L_f^k h = 0 for every k
    bad = agent("cut", ["x1", "x2"], ["-x1", "0"], ["0", "1"], "x1", [1.0, 0.0])
    with pytest.raises(LinearizationError, match="relative degree undefined") as ei:
        linearize_agent(agent_spec(bad))
    assert ei.value.agent == "cut" and "'cut'" in str(ei.value)


def test_beta_identically_zero_but_not_syntactically():
    # g_2 = sin^2 + cos^2 - 1 is 0 for every x: a check that only compares with the literal 0 would take
    # r = 1 with beta == 0; the relative degree is in fact undefined
    bad = agent("hidden", ["x1", "x2"], ["-x1", "-x2"], ["0", "sin(x1)**2 + cos(x1)**2 - 1"], "x2", [1.0, 1.0])
    with pytest.raises(LinearizationError, match="relative degree undefined") as ei:
        linearize_agent(agent_spec(bad))
    assert "'hidden'" in str(ei.value)


def test_beta_zero_at_the_initial_state():
    # x2' = x1 u, y = x2: r = 1 with beta = x1, which is 0 at x0 = (0, 1); at x0 = (2, 1) it is fine
    bad = agent("stuck", ["x1", "x2"], ["0", "0"], ["0", "x1"], "x2", [0.0, 1.0])
    with pytest.raises(LinearizationError, match="initial state") as ei:
        linearize_agent(agent_spec(bad))
    assert "'stuck'" in str(ei.value)
    good = linearize_agent(agent_spec(agent("stuck", ["x1", "x2"], ["0", "0"], ["0", "x1"], "x2", [2.0, 1.0])))
    assert good.r == 1 and sp.simplify(good.beta_expr - X1) == 0
