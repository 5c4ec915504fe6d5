"""The one YAML reader for configurations and overrides: :func:`safe_load` is ``yaml.safe_load`` that
also reads scientific notation without a decimal point (``1e6``, ``2E-3``, ``-1e+2``) as a float.

PyYAML implements YAML 1.1, whose float pattern needs a dot (``1.0e6``); ``1e6`` would be the *string*
``'1e6'``, and ``--set simulation.T=1e6`` would then be rejected as "found str". YAML 1.2 (and JSON)
read it as a number, and so does this loader. Quoted scalars (``'1e6'``) stay strings.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

__all__ = ["ConfigLoader", "error_line", "safe_load"]

_FLOAT = re.compile(r"""^(?:
    [-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
   |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
   |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
   |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
   |[-+]?\.(?:inf|Inf|INF)
   |\.(?:nan|NaN|NAN))$""", re.X)


class ConfigLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` with the float resolver widened to ``1e6`` (see the module docstring)."""


# Replace the float resolver of the copied table (SafeLoader's own stays as it is).
ConfigLoader.yaml_implicit_resolvers = {
    ch: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:float"]
    for ch, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
ConfigLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT, list("-+0123456789."))


def safe_load(stream: Any) -> Any:
    """``yaml.load(stream, ConfigLoader)``: safe YAML with ``1e6`` read as a float."""
    return yaml.load(stream, Loader=ConfigLoader)  # noqa: S506 - ConfigLoader is a SafeLoader


def error_line(exc: yaml.YAMLError) -> str:
    """``exc`` as one line, e.g. ``line 3, column 1: while parsing a flow node: expected the node content,
    but found '<stream end>'`` (PyYAML's own text spans several lines and repeats the file name)."""
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    parts = [getattr(exc, "context", None), getattr(exc, "problem", None)]
    text = ": ".join(p for p in parts if p) or str(exc)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return where + " ".join(text.split())
