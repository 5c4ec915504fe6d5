"""The ROS packages' dependencies point one way and are declared.

* consensus_agent (its modules and consensus_core) never imports topology_manager: not in any
  import statement of its source (static: lazy imports inside functions count), and not as a
  side effect of importing its modules (dynamic, in a fresh interpreter);
* each package.xml declares every package its modules import (third-party imports mapped to their
  rosdep keys; the few pip-only packages without a key are listed here by name and must be named in a
  comment of the manifest), and is a valid format-3 manifest for catkin_pkg (what colcon and rosdep
  parse it with).
"""

from __future__ import annotations

import ast
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "ros_ws" / "src"
# ROS package -> the python packages it installs
PYTHON_PACKAGES = {"consensus_agent": ["consensus_agent", "consensus_core"], "topology_manager": ["topology_manager"]}
# top-level import name -> package.xml key (ROS packages are imported by their own name)
ROSDEP_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "sympy": "python3-sympy",
               "yaml": "python3-yaml", "matplotlib": "python3-matplotlib", "setuptools": "python3-setuptools",
               "consensus_core": "consensus_agent"}     # the ROS package consensus_agent installs consensus_core
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "std_msgs", "diagnostic_msgs", "builtin_interfaces",
                "consensus_interfaces", "ament_index_python", "domain_coordinator", "consensus_agent", "topology_manager"}
# pip only (no rosdep key): named in a comment of consensus_agent/package.xml, installed by requirements.txt
PIP_ONLY = {"rosbags", "mcap", "backports", "compression"}


def imported_modules(package_dirs: list[Path]) -> dict[str, set[str]]:
    """Top-level module -> the files that import it (every import statement, lazy ones included)."""
    out: dict[str, set[str]] = {}
    for d in package_dirs:
        for path in d.rglob("*.py"):
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    out.setdefault(name.split(".")[0], set()).add(str(path.relative_to(ROOT)))
    return out


def declared(package: str) -> set[str]:
    root = ET.parse(SRC / package / "package.xml").getroot()
    return {e.text.strip() for tag in ("depend", "exec_depend", "buildtool_depend") for e in root.iter(tag)}


def _dirs(package: str) -> list[Path]:
    return [SRC / package / p for p in PYTHON_PACKAGES[package]]


def test_consensus_agent_source_never_imports_topology_manager():
    found = imported_modules(_dirs("consensus_agent")).get("topology_manager", set())
    assert not found, f"consensus_agent must not import topology_manager (it depends on us): {sorted(found)}"


def test_importing_consensus_agent_modules_loads_no_topology_manager_module():
    code = ("import sys, consensus_agent.inprocess, consensus_agent.agent_node, consensus_agent.recorder_node, "
            "consensus_agent.monitor, consensus_agent.registry; "
            "print([m for m in sys.modules if m.startswith('topology_manager')])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize("package", sorted(PYTHON_PACKAGES))
def test_package_xml_declares_every_imported_package(package):
    own = set(PYTHON_PACKAGES[package])
    stdlib = set(sys.stdlib_module_names)
    needed: dict[str, set[str]] = {}
    unknown: dict[str, set[str]] = {}
    for name, files in imported_modules(_dirs(package)).items():
        if name in own or name in stdlib or name == "__future__" or name in PIP_ONLY:
            continue
        key = ROSDEP_KEYS.get(name, name if name in ROS_PACKAGES else None)
        (needed if key else unknown).setdefault(key or name, set()).update(files)
    assert not unknown, f"imports with no known package.xml key (add them to this test's tables): {unknown}"
    missing = {k: sorted(v) for k, v in needed.items() if k not in declared(package)}
    assert not missing, f"{package}/package.xml does not declare {missing}"


def test_topology_manager_depends_on_consensus_agent_not_the_reverse():
    assert "consensus_agent" in declared("topology_manager")
    assert "topology_manager" not in declared("consensus_agent")


def test_import_scanner_sees_known_imports():
    # the scanner must find imports at all, or the declaration test would pass on anything
    found = imported_modules(_dirs("consensus_agent"))
    assert {"numpy", "rclpy", "rosbags", "mcap", "yaml"} <= set(found)
    assert "consensus_core" in found


def test_pip_only_packages_are_named_in_the_manifest():
    text = (SRC / "consensus_agent" / "package.xml").read_text()
    for name in ("rosbags", "mcap"):
        assert name in text, f"consensus_agent/package.xml must say how to install {name} (no rosdep key)"


@pytest.mark.parametrize("name", ["consensus_agent", "topology_manager", "consensus_interfaces"])
def test_manifest_is_valid_format3_with_test_depends(name):
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(SRC / name / "package.xml"))
    pkg.validate()
    assert pkg.package_format == 3 and pkg.name == name
    if name != "consensus_interfaces":
        assert "python3-pytest" in {d.name for d in pkg.test_depends}
        assert pkg.get_build_type() == "ament_python"
    else:
        assert pkg.get_build_type() == "ament_cmake"
