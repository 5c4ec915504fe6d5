"""A design without sympy objects: what a stored design (:mod:`consensus_core.design.design_file`) holds
in place of the symbolic results, so that loading it imports neither sympy nor scipy.

* :class:`FrozenExpr` stands for one sympy object (expression, symbol, matrix): its ``str`` (what the
  design's YAML, the compiled step's cache key and the error messages use) and its ``srepr``, from which
  :meth:`FrozenExpr.thaw` rebuilds the sympy object (importing sympy) when something symbolic is asked
  for after all (e.g. generating the C step when the compiled-code cache has no library for it).
* :class:`GeneratedCode` is the Python source ``sympy.lambdify`` generated for a numeric function (the
  printer's output, CSE included) and the numpy names it refers to. :func:`GeneratedCode.function`
  executes that source with those names only (numpy and the builtins): the same code over the same
  numpy functions as the lambdified function, so it gives the same numbers, bit for bit.

:func:`freeze_reducer` is the pickler hook that replaces each sympy object by its :class:`FrozenExpr`.
"""

from __future__ import annotations

import builtins
import io
import linecache
import pickle
import sys
import types
from typing import Any

import numpy as np

__all__ = ["FrozenExpr", "FrozenMatrix", "FreezingPickler", "GeneratedCode", "freeze_reducer", "thaw", "thaw_all", "is_frozen"]


class FrozenExpr:
    """A sympy object by its text: ``str()`` and ``repr()`` give sympy's ``str`` of it (as sympy's own
    objects do), :meth:`thaw` the object itself (imports sympy)."""

    __slots__ = ("srepr", "text", "_thawed")

    def __init__(self, srepr: str, text: str) -> None:
        self.srepr = srepr
        self.text = text
        self._thawed = None

    def __reduce__(self):
        return FrozenExpr, (self.srepr, self.text)

    def __str__(self) -> str:
        return self.text

    __repr__ = __str__

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FrozenExpr) and other.srepr == self.srepr

    def __hash__(self) -> int:
        return hash(self.srepr)

    def thaw(self):
        """The sympy object (sympy is imported on the first call)."""
        if self._thawed is None:
            import sympy  # noqa: PLC0415 (only when a symbolic result is needed after all)

            self._thawed = eval(self.srepr, dict(vars(sympy)))  # noqa: S307 (written by sympy.srepr; see design_file trust)
        return self._thawed


class FrozenMatrix(FrozenExpr):
    """A sympy matrix by its text, and its entries (``tolist()``, row-major iteration and ``shape`` as a
    sympy matrix has them)."""

    __slots__ = ("rows",)

    def __init__(self, srepr: str, text: str, rows: list[list[FrozenExpr]]) -> None:
        super().__init__(srepr, text)
        self.rows = [list(r) for r in rows]

    def __reduce__(self):
        return FrozenMatrix, (self.srepr, self.text, self.rows)

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.rows), len(self.rows[0]) if self.rows else 0)

    def tolist(self) -> list[list[FrozenExpr]]:
        return [list(r) for r in self.rows]

    def __iter__(self):
        return (e for r in self.rows for e in r)

    def __len__(self) -> int:
        return sum(len(r) for r in self.rows)


def is_frozen(obj: Any) -> bool:
    """``obj`` is a :class:`FrozenExpr`."""
    return isinstance(obj, FrozenExpr)


def thaw(obj: Any) -> Any:
    """``obj`` with every :class:`FrozenExpr` in it (tuples, lists) replaced by its sympy object."""
    if isinstance(obj, FrozenExpr):
        return obj.thaw()
    if isinstance(obj, tuple):
        return tuple(thaw(o) for o in obj)
    if isinstance(obj, list):
        return [thaw(o) for o in obj]
    return obj


def _thawed(srepr: str):
    return FrozenExpr(srepr, "").thaw()


def thaw_all(obj: Any) -> Any:
    """A copy of ``obj`` (a design, an agent's design) with every :class:`FrozenExpr` anywhere in it
    replaced by its sympy object (imports sympy); ``obj`` itself when it holds none."""
    buf = io.BytesIO()
    pickler = _ThawPickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
    pickler.dump(obj)
    if not pickler.found:
        return obj
    return pickle.loads(buf.getvalue())


class _ThawPickler(pickle.Pickler):
    found = False

    def reducer_override(self, obj: Any):
        if isinstance(obj, FrozenExpr):
            self.found = True
            return _thawed, (obj.srepr,)
        return NotImplemented


class FreezingPickler(pickle.Pickler):
    """A pickler that stores every sympy object as its :class:`FrozenExpr` (:func:`freeze_reducer`)."""

    def reducer_override(self, obj: Any):
        return freeze_reducer(obj)


def freeze_reducer(obj: Any):
    """``pickle.Pickler.reducer_override``: a sympy object pickles as its :class:`FrozenExpr`; anything
    else as usual (NotImplemented). Without sympy imported there is nothing to freeze."""
    sp = sys.modules.get("sympy")
    if sp is None:
        return NotImplemented
    if isinstance(obj, sp.MatrixBase):
        rows = [[FrozenExpr(sp.srepr(e), str(e)) for e in row] for row in obj.tolist()]
        return FrozenMatrix, (sp.srepr(obj), str(obj), rows)
    if isinstance(obj, sp.Basic):
        return FrozenExpr, (sp.srepr(obj), str(obj))
    return NotImplemented


def _code_names(code: types.CodeType) -> set[str]:
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _code_names(const)
    return names


_NUMPY_NAMES: dict[int, str] | None = None


def _numpy_name(obj: Any) -> str | None:
    global _NUMPY_NAMES
    if _NUMPY_NAMES is None:
        _NUMPY_NAMES = {}
        for name, val in vars(np).items():
            if not name.startswith("_"):
                _NUMPY_NAMES.setdefault(id(val), name)
    return _NUMPY_NAMES.get(id(obj))


class GeneratedCode:
    """The source of a lambdified function and the globals it uses, rebuilt without sympy.

    ``names`` maps each global the code refers to, to ``("numpy", attribute)``, ``("module", name)``
    (numpy, math or builtins) or ``("value", number)``.
    """

    __slots__ = ("source", "func_name", "names")

    def __init__(self, source: str, func_name: str, names: dict[str, tuple[str, Any]]) -> None:
        self.source, self.func_name, self.names = source, func_name, dict(names)

    def __reduce__(self):
        return GeneratedCode, (self.source, self.func_name, self.names)

    @classmethod
    def of(cls, fn: types.FunctionType) -> GeneratedCode | None:
        """The record of ``fn`` (a function made by ``sympy.lambdify``), or None when its source is not
        available or it refers to something other than numpy functions, modules and numbers."""
        code = fn.__code__
        entry = linecache.cache.get(code.co_filename)
        if not entry or not entry[2]:
            return None
        source = "".join(entry[2])
        names: dict[str, tuple[str, Any]] = {}
        glb = fn.__globals__
        for name in sorted(_code_names(code)):
            if name not in glb:
                if hasattr(builtins, name):
                    continue
                return None
            val = glb[name]
            if isinstance(val, types.ModuleType):
                if val.__name__ not in ("numpy", "math", "builtins"):
                    return None
                names[name] = ("module", val.__name__)
            elif isinstance(val, (bool, int, float, complex)) and not isinstance(val, np.generic):
                names[name] = ("value", val)
            else:
                np_name = _numpy_name(val)
                if np_name is None:
                    return None
                names[name] = ("numpy", np_name)
        return cls(source, fn.__name__, names)

    def function(self) -> types.FunctionType:
        """The function, executed from the source with numpy and the builtins only."""
        import math  # noqa: PLC0415

        modules = {"numpy": np, "math": math, "builtins": builtins}
        namespace: dict[str, Any] = {"__builtins__": builtins}
        for name, (kind, val) in self.names.items():
            if kind == "module":
                namespace[name] = modules[val]
            elif kind == "numpy":
                namespace[name] = getattr(np, val)
            else:
                namespace[name] = val
        filename = f"<stored {self.func_name}>"
        exec(compile(self.source, filename, "exec"), namespace)  # noqa: S102 (source printed by sympy, stored by the launcher)
        return namespace[self.func_name]
