"""A module imported on first use: ``sp = lazy_module("sympy")`` binds a name whose first attribute
access imports the module (about 1 s for sympy). The modules that derive the design (``config/``,
``models/``, the C printer) use it, so that a process which only loads a stored design (an agent or
topology manager process given ``-p design:=``) never imports sympy.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["lazy_module"]


class _LazyModule:
    __slots__ = ("_name", "_module")

    def __init__(self, name: str) -> None:
        self._name = name
        self._module: ModuleType | None = None

    def __getattr__(self, attr: str):
        module = self._module
        if module is None:
            module = self._module = importlib.import_module(self._name)
        return getattr(module, attr)

    def __repr__(self) -> str:
        state = "imported" if self._module is not None else "not imported yet"
        return f"<lazy module {self._name!r} ({state})>"


def lazy_module(name: str) -> ModuleType:
    """A stand-in for module ``name`` that imports it at the first attribute access."""
    return _LazyModule(name)  # type: ignore[return-value]
