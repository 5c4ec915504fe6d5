"""consensus_core.jsonio: the one JSON serialiser (strict JSON, non-finite floats -> null)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from consensus_core import jsonio


def test_non_finite_floats_become_null():
    # JSON has no inf/nan; "no number" is null, the same in every report (the old serialisers
    # disagreed: None in one, the string "inf" in another)
    data = {"a": float("inf"), "b": -np.inf, "c": np.float32("nan"), "d": [1.0, float("nan")], "e": 2.5}
    assert jsonio.to_jsonable(data) == {"a": None, "b": None, "c": None, "d": [1.0, None], "e": 2.5}
    text = jsonio.dumps(data)
    assert "Infinity" not in text and "NaN" not in text
    assert json.loads(text) == {"a": None, "b": None, "c": None, "d": [1.0, None], "e": 2.5}


def test_numpy_types_paths_and_dataclasses():
    @dataclass
    class Fit:
        rate: float
        window: tuple

    data = {"i": np.int64(3), "f": np.float64(1.5), "b": np.bool_(True), "arr": np.arange(4).reshape(2, 2),
            "p": Path("/x/y"), "fit": Fit(np.float64(0.5), (0.0, np.inf)), "s": {"z"}}
    out = jsonio.to_jsonable(data)
    assert out == {"i": 3, "f": 1.5, "b": True, "arr": [[0, 1], [2, 3]], "p": "/x/y",
                   "fit": {"rate": 0.5, "window": [0.0, None]}, "s": ["z"]}
    assert type(out["i"]) is int and type(out["f"]) is float and type(out["b"]) is bool
    assert type(out["arr"][0][0]) is int


def test_keys_become_strings_tuple_keys_joined():
    out = jsonio.to_jsonable({("agent2", "stale"): 4, 3: "x", np.int64(1): "y", ("a", 1): 0})
    assert out == {"agent2/stale": 4, "3": "x", "1": "y", "a/1": 0}


def test_round_trip_through_json_loads_and_atomic_file(tmp_path):
    data = {"rate": np.float64(0.9968), "y": np.array([[0.625], [0.625]]), "none": None,
            "nested": {"k": [np.int32(1), math.inf]}}
    path = jsonio.write_json(tmp_path / "sub" / "r.json", data)
    assert path == tmp_path / "sub" / "r.json"
    back = json.loads(path.read_text())
    assert back == {"rate": 0.9968, "y": [[0.625], [0.625]], "none": None, "nested": {"k": [1, None]}}
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]  # no temporary file left behind


def test_write_json_failure_leaves_the_old_file(tmp_path):
    path = jsonio.write_json(tmp_path / "r.json", {"v": 1})

    class Bad:
        def __str__(self):
            raise RuntimeError("cannot format")

    with pytest.raises(RuntimeError):
        jsonio.write_json(path, {"v": Bad()})
    assert json.loads(path.read_text()) == {"v": 1}
