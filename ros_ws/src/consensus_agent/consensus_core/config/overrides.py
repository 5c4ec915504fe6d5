"""Overrides of an experiment configuration (a plain YAML mapping): nested mappings merged over a
configuration (:func:`merge_overrides`) and ``--set key=value`` dotted overrides (:func:`apply_overrides`).

Dotted overrides:

Keys are dotted paths. A part that names a list element is its 0-based index or, for lists of
mappings with a ``name`` (agents, graphs), that name: ``design.mu=0.1``, ``simulation.T=2``,
``agents.agent3.x0=[0, 1, 0]``, ``agents.0.params.k=2``. Values are YAML (``0.1`` is a float,
``[1, 2]`` a list, ``lqr`` a string, ``"'1'"`` the string ``1``). Mapping keys that do not exist yet
are created (the configuration's own validation rejects unknown ones); list elements must exist.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any, Iterable

import yaml

from ..errors import OverrideError
from . import yamlio

__all__ = ["merge_overrides", "parse_override", "apply_overrides", "format_overrides"]


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``"a.b.c=value"`` into (``["a", "b", "c"]``, YAML-parsed value)."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise OverrideError(f"--set {text!r}: expected KEY=VALUE, e.g. design.mu=0.1")
    parts = key.split(".")
    if any(not p for p in parts):
        raise OverrideError(f"--set {text!r}: empty part in the dotted key {key!r}")
    try:
        parsed = yamlio.safe_load(value) if value.strip() else None
    except yaml.YAMLError as exc:
        raise OverrideError(f"--set {text!r}: the value is not valid YAML: {yamlio.error_line(exc)}") from None
    if value.strip() == "":
        raise OverrideError(f"--set {text!r}: expected a value after '='")
    return parts, parsed


def format_overrides(overrides: Mapping[str, Any]) -> list[str]:
    """``{"design.mu": 0.1, "design.b": [6, 5]}`` -> ``["design.mu=0.1", "design.b=[6, 5]"]``, the
    ``KEY=VALUE`` texts :func:`parse_override` reads back (values written as JSON, which is YAML)."""
    from ..jsonio import dumps

    return [f"{key}={dumps(value, indent=None)}" for key, value in overrides.items()]


def apply_overrides(data: Any, overrides: Iterable[str]) -> dict:
    """A deep copy of the configuration mapping ``data`` with every ``KEY=VALUE`` applied in order."""
    if not isinstance(data, dict):
        raise OverrideError(f"expected the configuration to be a mapping, found {type(data).__name__}")
    out = copy.deepcopy(data)
    for text in overrides:
        parts, value = parse_override(text)
        _set(out, parts, value, text)
    return out


def _set(root: dict, parts: list[str], value: Any, text: str) -> None:
    node: Any = root
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = ".".join(parts[:depth]) or "<top>"
        if isinstance(node, dict):
            if last:
                node[part] = copy.deepcopy(value)
                return
            if part not in node or node[part] is None:
                node[part] = {}
            node = node[part]
        elif isinstance(node, list):
            idx = _list_index(node, part, text, where)
            if last:
                node[idx] = copy.deepcopy(value)
                return
            node = node[idx]
        else:
            raise OverrideError(f"--set {text!r}: {where!r} is a {type(node).__name__} ({node!r:.40}), "
                                f"it has no key {part!r}")


def _list_index(node: list, part: str, text: str, where: str) -> int:
    try:
        idx = int(part)
    except ValueError:
        names = [e.get("name") for e in node if isinstance(e, dict)]
        if part in names:
            return names.index(part)
        raise OverrideError(f"--set {text!r}: {where!r} is a list; expected an index 0..{len(node) - 1}"
                            + (f" or one of the names {names}" if any(names) else "")
                            + f", found {part!r}") from None
    if not -len(node) <= idx < len(node):
        raise OverrideError(f"--set {text!r}: {where!r} has {len(node)} elements, index {idx} is out of range")
    return idx


def merge_overrides(base: Any, over: dict) -> Any:
    """``over`` merged into a deep copy of ``base`` (nested mappings merged key by key, other values replaced)."""
    if not isinstance(base, dict):
        return copy.deepcopy(over)
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = merge_overrides(out.get(k), v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out
