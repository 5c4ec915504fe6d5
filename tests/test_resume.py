"""consensus_core.resume: the restarted agent's resume point (JSON) round trip and its checks."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from consensus_core.errors import ConfigError
from consensus_core.resume import ResumePoint, read_resume_point, write_resume_point
from consensus_core.wire import TopologySegment

SEG = TopologySegment(index=0, mode=0, graph_name="G", adjacency=np.array([[0.0, 0.5], [1.5, 0.0]]),
                      valid_from=0.0, valid_until=math.inf, stamp_ns=123, run_id=7)
POINT = ResumePoint(agent="agent3", run_id=7, sample=135, t=1.35, x=(0.1, -0.2, 0.3), u=(-1.9,), phi=(),
                    topology=(SEG,))


def test_round_trip_is_exact(tmp_path):
    path = write_resume_point(tmp_path / "resume" / "agent3.1.json", POINT)
    back = read_resume_point(path, agent="agent3", run_id=7)
    assert back._replace(topology=()) == POINT._replace(topology=())
    (seg,) = back.topology
    assert seg._replace(adjacency=None) == SEG._replace(adjacency=None)     # inf survives JSON (null)
    np.testing.assert_array_equal(seg.adjacency, SEG.adjacency)


@pytest.mark.parametrize("change, key, what", [
    ({"agent": "agent2"}, "agent", "expected the resume point of agent 'agent3', found 'agent2'"),
    ({"run_id": 8}, "run_id", "expected run_id 7"),
    ({"sample": -1}, "sample", "expected a sample index >= 0"),
    ({"x": [0.1, None, 0.3]}, "x", "expected a list of finite numbers"),
    ({"t": "soon"}, "t", "expected a finite number"),
    ({"topology": [{"index": 0}]}, r"topology\[0\]", "expected a topology segment"),
])
def test_a_bad_file_is_a_config_error_naming_file_and_key(tmp_path, change, key, what):
    path = write_resume_point(tmp_path / "r.json", POINT)
    data = {**json.loads(path.read_text()), **change}
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=rf"{tmp_path / 'r.json'}.*{key}.*{what}"):
        read_resume_point(path, agent="agent3", run_id=7)


def test_missing_or_garbled_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read the resume file"):
        read_resume_point(tmp_path / "none.json", agent="a", run_id=0)
    (tmp_path / "g.json").write_text("{not json")
    with pytest.raises(ConfigError, match="expected a JSON object, found invalid JSON"):
        read_resume_point(tmp_path / "g.json", agent="a", run_id=0)
    (tmp_path / "k.json").write_text('{"agent": "a"}')
    with pytest.raises(ConfigError, match=r"missing \['run_id', 'sample'"):
        read_resume_point(tmp_path / "k.json", agent="a", run_id=0)
