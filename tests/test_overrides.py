"""consensus_core.config.overrides: nested merges and ``--set key=value`` dotted overrides."""

import pytest

from consensus_core.config import apply_overrides, merge_overrides, parse_override
from consensus_core.errors import ConfigError, OverrideError


def test_overrides():
    data = {"design": {"mu": 1.0}, "agents": [{"name": "agent1", "x0": [0, 0]}, {"name": "agent2", "x0": [1, 1]}],
            "simulation": {"T": 20.0}}
    out = apply_overrides(data, ["design.mu=0.1", "simulation.T=2", "agents.agent2.x0=[3, 4]",
                                 "agents.0.x0=[5, 6]", "runtime.mode=realtime", "design.gain='lqr'"])
    assert out["design"] == {"mu": 0.1, "gain": "lqr"}
    assert out["simulation"]["T"] == 2 and out["runtime"] == {"mode": "realtime"}
    assert out["agents"][1]["x0"] == [3, 4] and out["agents"][0]["x0"] == [5, 6]
    assert data["design"]["mu"] == 1.0  # input untouched
    assert parse_override("a.b=x=y") == (["a", "b"], "x=y")
    for bad, msg in [("design.mu", "KEY=VALUE"), ("design..mu=1", "empty part"), ("design.mu=", "value"),
                     ("agents.agent9.x0=[1]", "agent1"), ("agents.5.x0=[1]", "out of range"),
                     ("design.mu.x=1", "has no key"), ("design.mu=[1", "not valid YAML")]:
        with pytest.raises(OverrideError, match=msg):
            apply_overrides(data, [bad])


def test_override_error_is_a_config_error():
    # callers that catch bad configuration (ConfigError) also catch a bad --set
    with pytest.raises(ConfigError):
        apply_overrides({"design": {"mu": 1.0}}, ["design.mu"])


def test_merge_overrides_merges_nested_mappings_and_replaces_the_rest():
    base = {"design": {"mu": 1.0, "q1": 2.0}, "agents": [{"name": "a"}], "simulation": {"T": 20.0}}
    out = merge_overrides(base, {"design": {"mu": 0.1}, "agents": [{"name": "b"}], "runtime": {"mode": "realtime"}})
    assert out == {"design": {"mu": 0.1, "q1": 2.0}, "agents": [{"name": "b"}], "simulation": {"T": 20.0},
                   "runtime": {"mode": "realtime"}}
    assert base["design"]["mu"] == 1.0  # deep copy: the input is untouched


def test_format_overrides_round_trips_through_parse_override():
    # what the figure scripts hand to RunPlan.overrides must read back as the same keys and values
    import numpy as np

    from consensus_core.config import format_overrides

    over = {"design.b": [6.0, 5.0], "design.mu": 0.1, "simulation.seed": np.int64(3), "design.gain": "lqr",
            "agents.agent3.x0": np.array([0.0, 1.0, 0.0])}
    texts = format_overrides(over)
    assert texts[:2] == ["design.b=[6.0, 5.0]", "design.mu=0.1"]
    back = {".".join(k): v for k, v in (parse_override(t) for t in texts)}
    assert back == {"design.b": [6.0, 5.0], "design.mu": 0.1, "simulation.seed": 3, "design.gain": "lqr",
                    "agents.agent3.x0": [0.0, 1.0, 0.0]}


# issue 10: YAML 1.1 (PyYAML) reads 1e6 as a string; --set simulation.T=1e6 was "found str"
@pytest.mark.parametrize("text, value", [("simulation.T=1e6", 1e6), ("simulation.h=2E-3", 2e-3),
                                         ("design.mu=-1e+2", -100.0), ("agents.0.x0=[1e-3, 0, 2]", [1e-3, 0, 2]),
                                         ("name='1e6'", "1e6")])
def test_scientific_notation_is_a_number(text, value):
    parts, parsed = parse_override(text)
    assert parsed == value and type(parsed) is type(value)
