"""Where a restarted agent resumes: its last published sample, as a small JSON file.

With ``runtime.on_agent_failure: restart`` (real time) the launcher writes, for an agent whose process
died, the newest AgentState its monitor received from it (:func:`write_resume_point`), and starts the
agent again with the node parameter ``resume`` pointing at that file. The node reads it
(:func:`read_resume_point`), rebuilds its integrated state s_i with
:meth:`~consensus_core.simulation.agent_step.AgentStepper.state_from` and joins the real-time schedule at
the current tick. The plant was not simulated while its process was down: its state is held over the
outage, and the samples in between are missing from the run (reported, never filled in).

The file is JSON: ``{"agent", "run_id", "sample", "t", "x", "u", "phi", "topology"}``; ``topology`` holds
the topology segments the launcher's monitor has received (index, mode, graph_name, adjacency, valid_from,
valid_until (null: open), stamp_ns), so that a restarted agent knows the schedule's start and the graph in
force even when the topology manager, whose latched history died with it, is gone too.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .errors import ConfigError
from .jsonio import write_json
from .wire import TopologySegment

__all__ = ["ResumePoint", "write_resume_point", "read_resume_point"]


class ResumePoint(NamedTuple):
    """An agent's last published sample: index k, t_k, x_i(t_k), u_i, phi_i(t_k) (AgentState's fields)."""

    agent: str
    run_id: int
    sample: int
    t: float
    x: tuple[float, ...]
    u: tuple[float, ...]
    phi: tuple[float, ...]
    topology: tuple[TopologySegment, ...] = ()


def _segment_dict(seg: TopologySegment) -> dict:
    return {"index": int(seg.index), "mode": int(seg.mode), "graph_name": seg.graph_name,
            "adjacency": np.asarray(seg.adjacency, dtype=float).tolist(), "valid_from": float(seg.valid_from),
            "valid_until": float(seg.valid_until), "stamp_ns": int(seg.stamp_ns), "run_id": int(seg.run_id)}


def _segment(d: dict, where: str, i: int) -> TopologySegment:
    try:
        until = math.inf if d["valid_until"] is None else float(d["valid_until"])
        return TopologySegment(index=int(d["index"]), mode=int(d["mode"]), graph_name=str(d["graph_name"]),
                               adjacency=np.array(d["adjacency"], dtype=float), valid_from=float(d["valid_from"]),
                               valid_until=until, stamp_ns=int(d["stamp_ns"]), run_id=int(d["run_id"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"expected a topology segment (index, mode, graph_name, adjacency, valid_from, "
                          f"valid_until, stamp_ns, run_id), found {d!r} ({exc})", source=where,
                          key=f"topology[{i}]") from None


def write_resume_point(path: str | Path, point: ResumePoint) -> Path:
    """Write ``point`` as JSON to ``path`` (directories created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, {"agent": point.agent, "run_id": int(point.run_id), "sample": int(point.sample),
                      "t": float(point.t), "x": [float(v) for v in point.x], "u": [float(v) for v in point.u],
                      "phi": [float(v) for v in point.phi],
                      "topology": [_segment_dict(seg) for seg in point.topology]})
    return path


def read_resume_point(path: str | Path, *, agent: str, run_id: int) -> ResumePoint:
    """The resume point in ``path``, checked: it is the ``agent``'s, of run ``run_id``, with finite numbers.

    Raises
    ------
    ConfigError
        The file is missing or unreadable, not the expected JSON object, of another agent or run, or holds
        non-finite or non-numeric values (the error names the file and the key).
    """
    where = str(path)
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read the resume file: {exc.strerror or exc}", source=where) from None
    except ValueError as exc:
        raise ConfigError(f"expected a JSON object, found invalid JSON ({exc})", source=where) from None
    if not isinstance(data, dict):
        raise ConfigError(f"expected a JSON object, found {type(data).__name__}", source=where)
    missing = [k for k in ResumePoint._fields if k not in data and k != "topology"]
    if missing:
        raise ConfigError(f"expected the keys {list(ResumePoint._fields)}, missing {missing}", source=where)
    if data["agent"] != agent:
        raise ConfigError(f"expected the resume point of agent {agent!r}, found {data['agent']!r}", source=where,
                          key="agent")
    if data["run_id"] != run_id:
        raise ConfigError(f"expected run_id {run_id} (this run), found {data['run_id']!r}", source=where,
                          key="run_id")
    if isinstance(data["sample"], bool) or not isinstance(data["sample"], int) or data["sample"] < 0:
        raise ConfigError(f"expected a sample index >= 0, found {data['sample']!r}", source=where, key="sample")
    vectors = {}
    for key in ("t", "x", "u", "phi"):
        val = data[key]
        items = [val] if key == "t" else val
        if not isinstance(items, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                  and math.isfinite(v) for v in items):
            raise ConfigError(f"expected {'a finite number' if key == 't' else 'a list of finite numbers'}, "
                              f"found {val!r}", source=where, key=key)
        vectors[key] = tuple(float(v) for v in items)
    segments = data.get("topology", [])
    if not isinstance(segments, list):
        raise ConfigError(f"expected a list of topology segments, found {segments!r}", source=where, key="topology")
    return ResumePoint(agent=agent, run_id=int(run_id), sample=int(data["sample"]), t=vectors["t"][0],
                       x=vectors["x"], u=vectors["u"], phi=vectors["phi"],
                       topology=tuple(_segment(d, where, i) for i, d in enumerate(segments)))
