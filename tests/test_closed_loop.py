"""Tests of consensus_core.design.closed_loop: the identical target A, B, nu of eqs. (9)-(10)."""

from __future__ import annotations

import numpy as np
import pytest

from consensus_core.design.closed_loop import coefficients_from_poles, companion_target, poles_from_coefficients
from consensus_core.errors import AssumptionError, ConfigError


def random_poles(rng, k):
    # well separated negative poles (spacing >= 0.3), so the roots are well conditioned
    return tuple(-np.cumsum(rng.uniform(0.3, 1.5, k)))


def test_paper_target():
    # Section V: b_2 = 2, b_3 = 3 -> s^3 + 3 s^2 + 2 s = s (s + 1)(s + 2), left null vector nu = [2, 3, 1]
    t = companion_target(3, b=(2.0, 3.0))
    np.testing.assert_array_equal(t.A, [[0, 1, 0], [0, 0, 1], [0, -2, -3]])
    np.testing.assert_array_equal(t.B, [[0], [0], [1]])
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(t.A).real), [-2.0, -1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(t.poles, (-2.0, -1.0), atol=1e-12)
    np.testing.assert_array_equal(t.nu, [2.0, 3.0, 1.0])
    np.testing.assert_array_equal(t.nu @ t.A, 0.0)
    assert (t.B.T @ t.nu).item() == 1.0
    # lambda_min(-A): the smallest non-zero |Re| of lambda(A) = {0, -1, -2} is 1
    assert t.lambda_min_neg_A == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("r", [2, 3, 4, 5, 6])
def test_random_targets_have_the_stated_structure(r):
    # det(sI - A) = s^r + b_r s^(r-1) + ... + b_2 s; nu^T A = 0; B^T nu = 1 (the normalisation the docs state)
    rng = np.random.default_rng(r)
    poles = random_poles(rng, r - 1)
    t = companion_target(r, poles=poles)
    np.testing.assert_allclose(np.poly(t.A), [1.0, *t.b[::-1], 0.0], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(t.nu @ t.A, 0.0, atol=1e-12)
    assert (t.B.T @ t.nu).item() == 1.0
    ev = np.linalg.eigvals(t.A)
    np.testing.assert_allclose(np.sort(ev.real), np.sort([0.0, *poles]), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(ev.imag, 0.0, atol=1e-8)
    assert t.lambda_min_neg_A == pytest.approx(-max(poles), rel=1e-12)


def test_coefficients_closed_form():
    # s (s + 1)(s + 2) = s^3 + 3 s^2 + 2 s -> (b_2, b_3) = (2, 3); s (s + 1)(s + 2)(s + 3) -> (6, 11, 6)
    np.testing.assert_allclose(coefficients_from_poles((-1.0, -2.0)), (2.0, 3.0), rtol=1e-15)
    np.testing.assert_allclose(coefficients_from_poles((-1.0, -2.0, -3.0)), (6.0, 11.0, 6.0), rtol=1e-15)
    assert coefficients_from_poles(()) == ()


@pytest.mark.parametrize("seed", range(5))
def test_poles_coefficients_round_trip(seed):
    rng = np.random.default_rng(seed)
    poles = random_poles(rng, int(rng.integers(1, 6)))
    b = coefficients_from_poles(poles)
    back = poles_from_coefficients(b)
    np.testing.assert_allclose(np.sort(back.real), np.sort(poles), rtol=1e-9)
    np.testing.assert_allclose(back.imag, 0.0, atol=1e-9)
    np.testing.assert_allclose(coefficients_from_poles(tuple(back.real)), b, rtol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_target_from_poles_equals_target_from_b(seed):
    rng = np.random.default_rng(10 + seed)
    poles = random_poles(rng, int(rng.integers(1, 5)))
    r = len(poles) + 1
    tp = companion_target(r, poles=poles)
    tb = companion_target(r, b=coefficients_from_poles(poles))
    np.testing.assert_array_equal(tp.A, tb.A)
    np.testing.assert_array_equal(tp.nu, tb.nu)
    np.testing.assert_allclose(tp.poles, tb.poles, rtol=1e-9)


@pytest.mark.parametrize("poles", [(-1.0, -1.0), (-1.0, -1.0, -1.0), (-2.0,) * 4, (-3.0,) * 5, (-0.5, -0.5, -3.0)])
def test_repeated_real_roots_given_by_b_are_accepted(poles):
    # b = coefficients of s prod(s - p) with a repeated real root: the roots ARE real, so the same design
    # as from 'poles' (np.roots alone returns an m-fold root spread by eps^(1/m) into the complex plane)
    r = len(poles) + 1
    t = companion_target(r, b=coefficients_from_poles(poles))
    np.testing.assert_allclose(t.poles, sorted(poles), rtol=1e-9)
    np.testing.assert_array_equal(t.A, companion_target(r, poles=poles).A)


def test_r_equal_one_is_a_single_integrator():
    # r = 1: no coefficients, A = [0], B = [1], nu = [1], lambda_min(-A) undefined (inf)
    t = companion_target(1, b=())
    np.testing.assert_array_equal(t.A, [[0.0]])
    np.testing.assert_array_equal(t.B, [[1.0]])
    np.testing.assert_array_equal(t.nu, [1.0])
    assert t.lambda_min_neg_A == float("inf")


# ---------------------------------------------------------------------------------- refusals


@pytest.mark.parametrize("b, what", [
    ((2.0, 1.0), "not real"),           # s^2 + s + 2: discriminant 1 - 8 < 0, roots -1/2 +- i sqrt(7)/2
    ((1.0001, 2.0), "not real"),        # s^2 + 2 s + 1.0001: roots -1 +- 0.01 i (close to, but not, a double root)
    ((-2.0, 1.0), "positive"),          # s^2 + s - 2 = (s + 2)(s - 1)
    ((2.0, -3.0), "positive"),          # s^2 - 3 s + 2 = (s - 1)(s - 2)
    ((0.0, 3.0), "second characteristic root at 0"),  # b_2 = 0: s^3 + 3 s^2 = s^2 (s + 3), a double zero
])
def test_bad_coefficients_raise_assumption_error(b, what):
    with pytest.raises(AssumptionError, match=what) as ei:
        companion_target(3, b=b)
    assert ei.value.assumption == "poles"


@pytest.mark.parametrize("poles, what", [((-1.0, 0.5), "positive"), ((0.0, -1.0), "second characteristic root at 0")])
def test_bad_poles_raise_assumption_error(poles, what):
    with pytest.raises(AssumptionError, match=what):
        companion_target(3, poles=poles)


@pytest.mark.parametrize("kw, key", [({"b": (2.0,)}, "design.b"), ({"b": (2.0, 3.0, 4.0)}, "design.b"),
                                     ({"poles": (-1.0,)}, "design.poles")])
def test_wrong_count_names_the_key(kw, key):
    # r = 3 needs r - 1 = 2 coefficients / poles
    with pytest.raises(ConfigError, match="expected 2") as ei:
        companion_target(3, source="cfg.yaml", **kw)
    assert ei.value.key == key
    assert key in str(ei.value) and "cfg.yaml" in str(ei.value)


@pytest.mark.parametrize("kw", [{}, {"b": (2.0, 3.0), "poles": (-1.0, -2.0)}])
def test_exactly_one_of_b_and_poles(kw):
    with pytest.raises(ConfigError, match="exactly one"):
        companion_target(3, **kw)
