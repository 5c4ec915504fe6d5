"""Safe parsing of the user's expression strings (f, g, h) into sympy.

Only arithmetic, a whitelist of elementary functions, the agent's state names and its named
parameters are allowed. Anything else is an :class:`~consensus_core.errors.ExpressionError` that names
the file, key and agent.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping, Sequence

import sympy as sp
from sympy.parsing.sympy_parser import (
    convert_xor,
    parse_expr,
    standard_transformations,
)

from ..errors import ExpressionError

__all__ = ["ALLOWED_FUNCTIONS", "MAX_EXPRESSION_CHARS", "MAX_EXPRESSION_NODES", "MAX_EXPONENT",
           "parse_expression", "make_symbols"]

#: Bounds checked on the text before sympy evaluates anything, so that validation ends quickly:
#: the length of one expression [characters], its syntax-tree size [nodes], and the largest
#: |exponent| of a power whose exponent is a number or arithmetic on numbers (``9**9**9**9`` would
#: make sympy compute a number with ~10^8 digits, then one with more digits than atoms in the universe).
MAX_EXPRESSION_CHARS = 4000
MAX_EXPRESSION_NODES = 2000
MAX_EXPONENT = 1000

#: Functions and constants an expression may use.
ALLOWED_FUNCTIONS: dict[str, object] = {
    "sin": sp.sin,
    "cos": sp.cos,
    "tan": sp.tan,
    "asin": sp.asin,
    "acos": sp.acos,
    "atan": sp.atan,
    "atan2": sp.atan2,
    "sinh": sp.sinh,
    "cosh": sp.cosh,
    "tanh": sp.tanh,
    "exp": sp.exp,
    "log": sp.log,
    "sqrt": sp.sqrt,
    "Abs": sp.Abs,
    "abs": sp.Abs,
    "sign": sp.sign,
    "pi": sp.pi,
    "E": sp.E,
}

_TRANSFORMATIONS = standard_transformations + (convert_xor,)

#: Python syntax an expression may contain (checked on the text before sympy evaluates anything):
#: arithmetic on numbers and names, and calls of ALLOWED_FUNCTIONS by name.
_ALLOWED_SYNTAX = (
    ast.Expression, ast.BinOp, ast.UnaryOp, ast.Name, ast.Load, ast.Call,
    ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.BitXor, ast.Mod, ast.FloorDiv, ast.USub, ast.UAdd,
)


def _disallowed_syntax(text: str) -> str | None:
    """Why ``text`` is not plain arithmetic (None when it is, or when Python cannot parse it).

    ``parse_expr`` evaluates the text with ``eval``, so attribute access (``x.__class__...``),
    subscripts, lambdas etc. would run before any check on the result; they are refused here.
    """
    try:
        # sympy reads ``^`` as ``**`` (convert_xor): check what it will evaluate, not Python's xor
        tree = ast.parse(text.strip().replace("^", "**"), mode="eval")
    except SyntaxError:
        return None  # sympy reports the syntax error
    if len(text) > MAX_EXPRESSION_CHARS:
        return f"expression of {len(text)} characters, expected at most {MAX_EXPRESSION_CHARS}"
    nodes = list(ast.walk(tree))
    if len(nodes) > MAX_EXPRESSION_NODES:
        return f"expression of {len(nodes)} syntax nodes, expected at most {MAX_EXPRESSION_NODES}"
    for node in nodes:
        if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Pow, ast.BitXor)):
            e = _constant_value(node.right)
            if e is not None and not abs(e) <= MAX_EXPONENT:
                return (f"exponent {ast.unparse(node.right)} (= {e:.3g}) is too large: expected "
                        f"|exponent| <= {MAX_EXPONENT}")
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                return f"constant {node.value!r} is not a number"
        elif not isinstance(node, _ALLOWED_SYNTAX):
            return f"{type(node).__name__} syntax is not allowed (only arithmetic, numbers, names, functions)"
        elif isinstance(node, ast.Name) and node.id.startswith("__"):
            return f"name {node.id!r} is not allowed"
        elif isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in ALLOWED_FUNCTIONS or node.keywords:
                what = node.func.id if isinstance(node.func, ast.Name) else type(node.func).__name__
                return f"call of {what!r} is not allowed; allowed functions are {sorted(ALLOWED_FUNCTIONS)}"
    return None


def _constant_value(node: ast.AST) -> float | None:
    """The value of a subtree made of numbers and arithmetic only, in float arithmetic (``inf`` on
    overflow), or None when it contains a name or a call. Bounded: float operations only."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        try:
            return float(node.value)
        except OverflowError:
            return math.inf
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _constant_value(node.operand)
        return None if v is None else (-v if isinstance(node.op, ast.USub) else v)
    if isinstance(node, ast.BinOp):
        a, b = _constant_value(node.left), _constant_value(node.right)
        if a is None or b is None:
            return None
        try:
            if isinstance(node.op, ast.Add):
                return a + b
            if isinstance(node.op, ast.Sub):
                return a - b
            if isinstance(node.op, ast.Mult):
                return a * b
            if isinstance(node.op, (ast.Pow, ast.BitXor)):
                r = abs(a) ** b
                return r if isinstance(r, float) else math.inf
            return abs(a) / b if b else math.inf           # Div, FloorDiv, Mod: a magnitude bound
        except OverflowError:
            return math.inf
        except ZeroDivisionError:
            return math.inf
    return None


_PARSER_GLOBALS = {
    "__builtins__": {},
    "Integer": sp.Integer,
    "Float": sp.Float,
    "Rational": sp.Rational,
    "Symbol": sp.Symbol,
    **ALLOWED_FUNCTIONS,
}


def make_symbols(names: Sequence[str], *, source: str | None, key: str, agent: str | None) -> tuple[sp.Symbol, ...]:
    """Real sympy symbols for state/parameter names, checking that each is a usable identifier."""
    symbols = []
    seen: set[str] = set()
    for k, name in enumerate(names):
        if not isinstance(name, str) or not name.isidentifier():
            raise ExpressionError(
                f"expected an identifier (letters, digits, '_'), found {name!r}",
                source=source, key=f"{key}[{k}]", agent=agent,
            )
        if name in ALLOWED_FUNCTIONS or name in _PARSER_GLOBALS:
            raise ExpressionError(
                f"{name!r} is a reserved function/constant name; choose another name",
                source=source, key=f"{key}[{k}]", agent=agent,
            )
        if name in seen:
            raise ExpressionError(f"name {name!r} appears twice", source=source, key=f"{key}[{k}]", agent=agent)
        seen.add(name)
        symbols.append(sp.Symbol(name, real=True))
    return tuple(symbols)


def parse_expression(
    text: object,
    symbols: Mapping[str, sp.Basic],
    *,
    source: str | None,
    key: str,
    agent: str | None,
) -> sp.Expr:
    """Parse one expression string over the given named symbols.

    Parameters
    ----------
    text
        The expression, e.g. ``"-x1 - x1**5 + x2"``. Numbers (int/float) are accepted too. ``^`` means power.
    symbols
        Allowed names: the agent's states (and parameters already substituted as numbers, or symbols).
    source, key, agent
        Where the expression came from, for error messages.

    Raises
    ------
    ExpressionError
        Unparsable text, unknown names, a non-finite result (``zoo``, ``nan``, ``oo``), a non-real
        constant (``sqrt(-1)``), or an expression beyond the bounds (:data:`MAX_EXPRESSION_CHARS`,
        :data:`MAX_EXPRESSION_NODES`, :data:`MAX_EXPONENT`), refused before anything is evaluated.
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ExpressionError(
            f"expected an expression string or a number, found {type(text).__name__} {text!r}",
            source=source, key=key, agent=agent,
        )
    if isinstance(text, (int, float)):
        expr = sp.Float(text) if isinstance(text, float) else sp.Integer(text)
    else:
        if not text.strip():
            raise ExpressionError("expected an expression, found an empty string", source=source, key=key, agent=agent)
        why = _disallowed_syntax(text)
        if why is not None:
            raise ExpressionError(f"cannot parse expression {text!r}: {why}", source=source, key=key, agent=agent)
        local = dict(symbols)
        try:
            expr = parse_expr(text, local_dict=local, global_dict=dict(_PARSER_GLOBALS),
                              transformations=_TRANSFORMATIONS, evaluate=True)
        except Exception as exc:  # sympy raises many kinds (SyntaxError, TokenError, TypeError, ...)
            raise ExpressionError(
                f"cannot parse expression {text!r}: {type(exc).__name__}: {exc}",
                source=source, key=key, agent=agent,
            ) from None
    if not isinstance(expr, sp.Expr):
        raise ExpressionError(
            f"expected a scalar expression, found {type(expr).__name__} from {text!r}",
            source=source, key=key, agent=agent,
        )
    allowed = set(symbols.values())
    unknown = sorted(str(s) for s in expr.free_symbols if s not in allowed)
    if unknown:
        raise ExpressionError(
            f"unknown symbol(s) {', '.join(unknown)} in {text!r}; expected only {sorted(symbols)}",
            source=source, key=key, agent=agent,
        )
    if expr.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
        raise ExpressionError(f"expression {text!r} is not finite ({expr})", source=source, key=key, agent=agent)
    if expr.has(sp.I):
        raise ExpressionError(f"expression {text!r} is not real ({expr}); f, g, h must be real-valued",
                              source=source, key=key, agent=agent)
    return expr
