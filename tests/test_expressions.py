"""Tests of consensus_core.config.expressions: what a config expression may contain, and that nothing else runs."""

from __future__ import annotations

import pytest
import sympy as sp

from consensus_core.errors import ConfigError, ExpressionError
from consensus_core.config.expressions import ALLOWED_FUNCTIONS, make_symbols, parse_expression

X1, X2 = sp.symbols("x1 x2", real=True)
SYMS = {"x1": X1, "x2": X2}
WHERE = {"source": "exp.yaml", "key": "agents[0].f[1]", "agent": "agent1"}


def parse(text):
    return parse_expression(text, SYMS, **WHERE)


def assert_names_where(err: ExpressionError) -> None:
    # every expression error says which file, key and agent it came from
    msg = str(err)
    for part in WHERE.values():
        assert part in msg


# ------------------------------------------------------------------------------------ accepted


@pytest.mark.parametrize("name", sorted(n for n, f in ALLOWED_FUNCTIONS.items() if isinstance(f, sp.FunctionClass)
                                        and n != "atan2"))
def test_every_allowed_one_argument_function_parses_to_its_sympy_function(name):
    # 'sin(x1)' must be sympy's sin applied to the state symbol, nothing else
    expected = ALLOWED_FUNCTIONS[name](X1)
    assert parse(f"{name}(x1)") == expected


def test_atan2_sqrt_and_constants():
    # atan2 takes two arguments; sqrt is sympy's x**(1/2); pi and E are sympy's exact constants
    assert parse("atan2(x1, x2)") == sp.atan2(X1, X2)
    assert parse("sqrt(x1)") == X1 ** sp.Rational(1, 2)
    assert parse("pi*x1 + E") == sp.pi * X1 + sp.E


def test_caret_means_power_not_xor():
    # '^' is the usual math notation for powers (convert_xor): x1^2 == x1**2, and 2^3 == 8 (xor would give 1)
    assert parse("x1^2") == X1**2
    assert parse("2^3") == 8
    assert parse("x1^2 - x1**2") == 0


def test_arithmetic_is_exact_and_numbers_are_accepted():
    # the paper's agent-3 drift term, exactly as sympy builds it
    assert parse("x1*x2 + x1*x2 - 2*x1*x2") == 0
    assert parse("-x1 - x1**5 + x2") == -X1 - X1**5 + X2
    assert parse(3) == sp.Integer(3)
    assert parse(2.5) == sp.Float(2.5)


# ------------------------------------------------------------------------------------ rejected


def test_import_call_is_rejected():
    with pytest.raises(ExpressionError) as ei:
        parse('__import__("os")')
    assert_names_where(ei.value)


class _Spy(sp.Symbol):
    """A state symbol with a method that records being called (to detect code execution)."""

    calls: list = []

    def boom(self):
        _Spy.calls.append(1)
        return self


@pytest.mark.parametrize("text", ["x1.boom()", "x1.boom", "x1.__class__", "(1).__class__.__mro__",
                                  "x1.subs(x1, 2)", "[x1][0]", "(lambda: x1)()", "x1 if x1 else 1"])
def test_attribute_access_and_other_python_is_rejected_without_running(text):
    # the text must be refused before anything in it is evaluated: the spy's method is never called
    spy = _Spy("x1", real=True)
    _Spy.calls.clear()
    with pytest.raises(ExpressionError) as ei:
        parse_expression(text, {"x1": spy}, **WHERE)
    assert _Spy.calls == []
    assert_names_where(ei.value)


@pytest.mark.parametrize("text", ['open("/etc/passwd")', 'exec("1")', "eval('1')", "getattr(x1, 'func')",
                                  'Symbol("zz")', "Integer(3)"])
def test_calls_of_anything_but_the_whitelist_are_rejected(text):
    # only ALLOWED_FUNCTIONS may be called; the message lists them
    with pytest.raises(ExpressionError, match="allowed functions are"):
        parse(text)


@pytest.mark.parametrize("value", ["", "   ", True, False, "True", [1, 2], ["x1"], None, {"a": 1}])
def test_empty_strings_bools_lists_and_other_types_are_rejected(value):
    with pytest.raises(ExpressionError) as ei:
        parse(value)
    assert_names_where(ei.value)


def test_unknown_symbol_is_listed():
    with pytest.raises(ExpressionError, match=r"unknown symbol\(s\) k, zz") as ei:
        parse("k*x1 + zz")
    assert_names_where(ei.value)


@pytest.mark.parametrize("text", ["1/0", "log(0)", float("nan"), float("inf")])
def test_non_finite_expressions_are_rejected(text):
    # 1/0 is sympy's zoo, log(0) is -oo: the plant would be undefined
    with pytest.raises(ExpressionError, match="not finite"):
        parse(text)


def test_non_real_constant_is_rejected():
    # sqrt(-1) is I: f, g, h of a real plant must be real-valued
    with pytest.raises(ExpressionError, match="not real"):
        parse("sqrt(-1)*x1")


@pytest.mark.parametrize("text", ["x1 +", "x1; x2", "x1 = 2", "2 x1"])
def test_syntax_errors_are_expression_errors(text):
    with pytest.raises(ExpressionError, match="cannot parse"):
        parse(text)


@pytest.mark.parametrize("text", ["x1 < 2", "x1 == 1", "x1 and x2"])
def test_relations_and_logic_are_rejected(text):
    # a drift or output term is a number, not a truth value
    with pytest.raises(ExpressionError):
        parse(text)


def test_expression_error_is_a_config_error_and_a_value_error():
    # callers catching the broader errors still catch expression errors
    assert issubclass(ExpressionError, ConfigError)
    assert issubclass(ExpressionError, ValueError)


# ---------------------------------------------------------------------------------- make_symbols


def test_make_symbols_gives_real_symbols_in_order():
    syms = make_symbols(["a", "b_2"], source="s", key="agents[0].states", agent="ag")
    assert [s.name for s in syms] == ["a", "b_2"]
    assert all(s.is_real for s in syms)


@pytest.mark.parametrize("names, bad_index", [(["x1", "x1"], 1), (["x1", "sin"], 1), (["pi"], 0),
                                              (["x1", "2x"], 1), (["x-1"], 0), ([3], 0)])
def test_make_symbols_rejects_bad_names_naming_the_index(names, bad_index):
    with pytest.raises(ExpressionError) as ei:
        make_symbols(names, source="s.yaml", key="agents[0].states", agent="ag")
    assert f"agents[0].states[{bad_index}]" in str(ei.value)
    assert "s.yaml" in str(ei.value) and "'ag'" in str(ei.value)


# ------------------------------------------------------------------------------------ bounded (issue 10)
@pytest.mark.parametrize("text", ["9**9**9**9", "x1**(10**10)", "x1^9^9^9", "2**(3*1000)", "(x1 + 1)**-1e6"])
def test_huge_constant_exponents_are_refused_before_evaluation(text):
    # 9**9**9**9 used to hang validation (sympy computes 9**(9**9) exactly, then tries the next power);
    # ^ is power here (convert_xor), so x1^9^9^9 is the same tower. Refused from the text alone, at once.
    import time

    t0 = time.monotonic()
    with pytest.raises(ExpressionError, match=r"is too large: expected \|exponent\| <= 1000") as e:
        parse(text)
    assert time.monotonic() - t0 < 1.0     # no evaluation happened: far below any sympy attempt
    assert_names_where(e.value)


def test_sizes_are_bounded_and_moderate_powers_pass():
    assert parse("x1**1000") == SYMS["x1"] ** 1000          # |exponent| <= 1000 is fine
    assert parse("x1**x2") == SYMS["x1"] ** SYMS["x2"]        # a symbolic exponent is not a constant tower
    with pytest.raises(ExpressionError, match="expected at most 4000") as e:
        parse("+".join(["x1"] * 1500))                       # 4499 characters
    assert_names_where(e.value)
    with pytest.raises(ExpressionError, match="syntax nodes, expected at most 2000"):
        parse("+".join(["1"] * 1100))                        # 3299 nodes in 2199 characters
