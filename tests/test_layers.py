"""The layers of consensus_core: its sub-packages import in one order, never ROS, and the offline
analysis of a simulated run needs no bag library.

The scan is static (every ``import`` and ``from ... import`` of every module, absolute or relative,
inside functions too: a lazy import is still a dependency), so a cycle is found whatever the import
order at run time. Modules of one layer may import each other; an import may only go to a lower layer.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "ros_ws" / "src" / "consensus_agent" / "consensus_core"

#: lowest first; each entry names the top-level modules and sub-packages of consensus_core in one layer
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "jsonio", "lazy"),                                       # utilities, import nothing of ours
    ("config",),                                                        # experiment files, adjacency check
    ("network",),                                                       # graphs, Markov chain, impairments
    ("models",),                                                        # agent models, linearisation
    ("design",),                                                        # the design and its predictions
    ("theory",),                                                        # moments, delay, linear responses
    ("simulation",),                                                    # the engines, Trajectory
    ("wire", "cdr", "receiver", "progress", "holding", "diagnostics", "periods", "resume"),   # the protocol
    ("runtime",),                                                       # scheduler, tick clock, stale policy
    ("bag",),                                                           # rosbag2 I/O (rosbags, mcap)
    ("analysis",),                                                      # reports, figures
)
#: the package root re-exports the engines: above every layer, and imported by none of them
FACADE = "consensus_core"
FORBIDDEN_PREFIXES = ("rclpy", "rosidl", "rcl", "launch", "consensus_agent")

RANK = {name: k for k, names in enumerate(LAYERS) for name in names}
RANK[FACADE] = len(LAYERS)


class Edge(NamedTuple):
    """One import in ``path`` (relative to CORE) at ``line``: from layer ``src`` to ``dst``."""

    path: str
    line: int
    src: str
    dst: str
    target: str     # the module imported, dotted
    text: str       # the import statement

    def __str__(self) -> str:
        return f"consensus_core/{self.path}:{self.line}: {self.src} -> {self.dst} ({self.text})"


def _module_name(path: Path) -> list[str]:
    parts = ["consensus_core", *path.relative_to(CORE).with_suffix("").parts]
    return parts[:-1] if parts[-1] == "__init__" else parts


def _is_module(parts: list[str]) -> bool:
    p = CORE.joinpath(*parts[1:])
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _layer(parts: list[str]) -> str:
    return parts[1] if len(parts) > 1 else FACADE


def _targets(node: ast.AST, package: list[str]) -> list[tuple[list[str], str]]:
    """The consensus_core modules an AST node imports (dotted parts) and the statement's text."""
    if isinstance(node, ast.Import):
        return [(a.name.split("."), ast.unparse(node)) for a in node.names
                if a.name.split(".")[0] == "consensus_core"]
    if isinstance(node, ast.ImportFrom):
        if node.level:
            base = package[:len(package) - (node.level - 1)]
        elif node.module and node.module.split(".")[0] == "consensus_core":
            base = []
        else:
            return []
        base = base + (node.module.split(".") if node.module else [])
        out = []
        for a in node.names:     # ``from . import wire`` imports the module wire; ``from .x import f`` module x
            sub = base + [a.name]
            out.append((sub if _is_module(sub) else base, ast.unparse(node)))
        return out
    if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
        fn = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
        arg = node.args[0].value
        if fn in ("import_module", "lazy_module", "__import__") and isinstance(arg, str) \
                and arg.split(".")[0] == "consensus_core":
            return [(arg.split("."), ast.unparse(node))]
    return []


def _scan() -> tuple[list[Path], list[Edge], list[tuple[str, int, str]]]:
    files = sorted(CORE.rglob("*.py"))
    edges, external = [], []
    for path in files:
        rel = path.relative_to(CORE).as_posix()
        name = _module_name(path)
        package = name if path.name == "__init__.py" else name[:-1]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            for target, text in _targets(node, package):
                edges.append(Edge(rel, node.lineno, _layer(name), _layer(target), ".".join(target), text))
            if isinstance(node, ast.Import):
                external += [(rel, node.lineno, a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                external.append((rel, node.lineno, node.module))
    return files, edges, external


FILES, EDGES, EXTERNAL = _scan()


def test_the_scan_sees_the_whole_library():
    # a scan that found no files or no imports would pass the layer test vacuously
    assert len(FILES) >= 50, [f.name for f in FILES]
    found = {(e.path, e.dst) for e in EDGES}
    known = {
        ("config/loader.py", "errors"),                 # relative, one level up
        ("config/loader.py", "config"),                 # ``from .adjacency import``: same layer
        ("network/graphs.py", "config"),
        ("models/linearization.py", "config"),
        ("design/network_design.py", "models"),
        ("theory/moments.py", "design"),
        ("simulation/agent_step.py", "design"),
        ("bag/export.py", "wire"),                      # ``from .. import wire``
        ("progress.py", "cdr"),                         # ``from . import cdr, wire`` at the root
        ("runtime/lockstep.py", "progress"),            # ``from .. import progress, wire``
        ("runtime/lockstep.py", "simulation"),
        ("analysis/run_report.py", "theory"),           # only inside functions
        ("analysis/bag_report.py", "bag"),
        ("__init__.py", "simulation"),                  # the facade
    }
    assert known <= found, sorted(known - found)
    assert len(EDGES) >= 150, len(EDGES)


def test_every_module_and_sub_package_has_a_layer():
    tops = {p.relative_to(CORE).parts[0].removesuffix(".py") for p in FILES} - {"__init__"}
    assert tops - set(RANK) == set(), f"place these in LAYERS (tests/test_layers.py): {sorted(tops - set(RANK))}"
    assert set(RANK) - {FACADE} <= tops, f"in LAYERS but not in consensus_core: {sorted(set(RANK) - {FACADE} - tops)}"


def test_imports_go_down_the_layers():
    order = " < ".join("/".join(names) for names in LAYERS)
    upward = [e for e in EDGES if RANK[e.dst] > RANK[e.src]]
    assert not upward, (f"imports against the layer order ({order}):\n"
                        + "\n".join(str(e) for e in upward))


def test_the_library_imports_no_ros():
    bad = [(path, line, mod) for path, line, mod in EXTERNAL
           if mod.split(".")[0].startswith(FORBIDDEN_PREFIXES)]
    assert not bad, "consensus_core imports ROS or the node package:\n" + "\n".join(
        f"consensus_core/{path}:{line}: import {mod}" for path, line, mod in bad)


def test_the_bag_facade_is_complete():
    # consensus_core.bag imports its modules on first use (so records stay light); every name resolves
    import consensus_core.bag as bag

    assert set(bag.__all__) == set(bag._HOME)
    for name in bag.__all__:
        value = getattr(bag, name)
        assert value is getattr(__import__(f"consensus_core.bag.{bag._HOME[name]}", fromlist=[name]), name)


_ANALYSE_SIMULATED = r"""
import json, sys
from pathlib import Path
from consensus_core.analysis import analyse_trajectory, path_segments
from consensus_core.analysis.bag_report import write_figures
from consensus_core.config import load_experiment
from consensus_core.design import design_network
from consensus_core.simulation.reference import simulate_reference

config, out = sys.argv[1], Path(sys.argv[2])
design = design_network(load_experiment(config, overrides={"simulation": {"T": 1.0}}))
traj = simulate_reference(design)
report = analyse_trajectory(traj, design=design, band_relative=1e-2)
segs = path_segments(traj.meta["switch_times"], traj.meta["path_modes"], float(traj.t[-1]), design)
figs = write_figures(traj, report, out, topology=segs, name=design.config.name)
print(json.dumps({"loaded": sorted({m.split(".")[0] for m in sys.modules} & {"rosbags", "mcap"}),
                  "samples": int(report.t.size), "figures": sorted(figs)}))
"""


@pytest.mark.timeout(120)
def test_analysing_a_simulated_run_loads_no_bag_library(tmp_path):
    """What ``scripts/run_example.py --engine reference`` does after the run (analyse_trajectory, the
    topology segments of the Markov path, write_figures), in a fresh interpreter: neither rosbags nor
    mcap is imported (they are needed only to read or write a bag)."""
    proc = subprocess.run([sys.executable, "-c", _ANALYSE_SIMULATED, str(ROOT / "configs" / "paper_switching.yaml"),
                           str(tmp_path)], capture_output=True, text=True, timeout=110,
                          env={**__import__("os").environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["samples"] > 1 and "topology" in out["figures"], out      # the analysis did run
    assert out["loaded"] == [], out
