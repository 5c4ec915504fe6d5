"""Every ROS package.xml declares what its Python modules import (so that `rosdep install` on a stock
ROS 2 Jazzy machine installs it), and is a valid format-3 manifest for catkin_pkg (what colcon and
rosdep parse it with).

The imports are read from the source with ``ast`` (not from the manifest or from what happens to be
installed here); each third-party top-level module is mapped to the rosdep key or ROS package that
provides it. Modules without a rosdep key must be named in a comment of the manifest.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

SRC = Path(__file__).resolve().parents[1] / "ros_ws" / "src"

# top-level module -> rosdep key / ROS package name that provides it
KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "sympy": "python3-sympy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "setuptools": "python3-setuptools",
    "rclpy": "rclpy",
    "rcl_interfaces": "rcl_interfaces",
    "std_msgs": "std_msgs",
    "ament_index_python": "ament_index_python",
    "consensus_interfaces": "consensus_interfaces",
    "consensus_agent": "consensus_agent",
    "consensus_core": "consensus_agent",  # installed by the consensus_agent package
    "topology_manager": "topology_manager",
}
NO_ROSDEP_KEY = {"rosbags", "mcap"}  # pip only; the manifest must say so in a comment
# Python packages each ROS package installs (its own imports need no declaration).
OWN = {"consensus_agent": {"consensus_agent", "consensus_core"}, "topology_manager": {"topology_manager"}}
# consensus_agent.inprocess imports topology_manager lazily; declaring it would make a dependency
# cycle (topology_manager exec_depends on consensus_agent). The manifest must explain it.
CYCLE_EXCEPTIONS = {("consensus_agent", "topology_manager")}


def _imports(pkg_dir: Path) -> dict[str, set[str]]:
    """Third-party top-level modules imported by the package's .py files -> files importing them."""
    found: dict[str, set[str]] = {}
    for f in sorted(pkg_dir.rglob("*.py")):
        if {"test", "build", "install"} & set(f.relative_to(pkg_dir).parts):
            continue
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"), filename=str(f))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != "__future__":
                    found.setdefault(top, set()).add(str(f.relative_to(SRC)))
    return found


def _declared(pkg) -> set[str]:
    deps = pkg.buildtool_depends + pkg.build_depends + pkg.exec_depends + pkg.build_export_depends
    return {d.name for d in deps}


@pytest.mark.parametrize("name", ["consensus_agent", "topology_manager"])
def test_manifest_declares_every_import(name):
    pkg_dir = SRC / name
    manifest = pkg_dir / "package.xml"
    pkg = parse_package(str(manifest))  # raises on an invalid manifest
    text = manifest.read_text(encoding="utf-8")
    declared = _declared(pkg)
    problems = []
    for module, files in sorted(_imports(pkg_dir).items()):
        if module in OWN[name]:
            continue
        if module in NO_ROSDEP_KEY:
            if f"{module} (" not in text and f" {module} " not in text:
                problems.append(f"{module} (imported by {sorted(files)}) has no rosdep key and no comment in {manifest}")
            continue
        if (name, module) in CYCLE_EXCEPTIONS:
            if module not in text:
                problems.append(f"{module} is imported but neither declared nor explained in {manifest}")
            continue
        key = KEYS.get(module)
        if key is None:
            problems.append(f"{module} (imported by {sorted(files)}): no rosdep key known to this test; add it to KEYS")
        elif key not in declared:
            problems.append(f"{module} (imported by {sorted(files)}): expected a dependency on {key!r} in {manifest}")
    assert not problems, "\n".join(problems)


def test_import_scanner_sees_known_imports():
    # The scanner above must find imports at all, or the test would pass on anything.
    found = _imports(SRC / "consensus_agent")
    assert {"numpy", "rclpy", "rosbags", "mcap", "yaml"} <= set(found)
    assert "os" not in found and "consensus_core" in found


@pytest.mark.parametrize("name", ["consensus_agent", "topology_manager", "consensus_interfaces"])
def test_manifest_is_valid_format3_with_test_depends(name):
    pkg = parse_package(str(SRC / name / "package.xml"))
    pkg.validate()
    assert pkg.package_format == 3
    assert pkg.name == name
    if name != "consensus_interfaces":
        assert "python3-pytest" in {d.name for d in pkg.test_depends}
        assert pkg.get_build_type() == "ament_python"
    else:
        assert pkg.get_build_type() == "ament_cmake"
