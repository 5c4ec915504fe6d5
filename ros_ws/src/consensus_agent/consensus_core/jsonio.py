"""The one JSON serialiser for reports, summaries and metadata (strict JSON: no NaN, no Infinity).

:func:`to_jsonable` turns library data into plain JSON values:

* numpy arrays -> (nested) lists, numpy scalars -> Python ``int``/``float``/``bool``;
* non-finite floats (``inf``, ``-inf``, ``nan``) -> ``None`` (JSON ``null``: "no number");
* :class:`pathlib.Path` -> ``str``; dataclass instances -> dicts of their fields;
* mapping keys -> ``str``; a tuple key is joined with ``/`` (``("agent2", "stale")`` -> ``"agent2/stale"``);
* lists, tuples and sets -> lists; anything else -> ``str(obj)``.

:func:`dumps` writes that with ``allow_nan=False`` and :func:`write_json` writes it to a file atomically
(a temporary file in the same directory, then a rename), so a reader never sees half a file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path, PurePath
from typing import Any

import numpy as np

__all__ = ["to_jsonable", "dumps", "write_json"]


def _key(k: Any) -> str:
    if isinstance(k, tuple):
        return "/".join(_key(p) for p in k)
    if isinstance(k, np.generic):
        k = k.item()
    return k if isinstance(k, str) else str(k)


def to_jsonable(obj: Any) -> Any:
    """Plain JSON data for ``obj`` (see the module docstring for the rules)."""
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, Mapping):
        return {_key(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, PurePath):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, complex):
        return str(obj)
    return str(obj)


def dumps(obj: Any, *, indent: int | None = 2) -> str:
    """``json.dumps(to_jsonable(obj), allow_nan=False)``."""
    return json.dumps(to_jsonable(obj), indent=indent, allow_nan=False)


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 2) -> Path:
    """Write ``dumps(obj)`` plus a newline to ``path`` atomically (temporary file, then rename).

    The parent directory is created. Returns the path.
    """
    path = Path(path)
    text = dumps(obj, indent=indent) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
