"""The colcon install tree is laid out as a stock ROS 2 Jazzy workspace must be.

What is checked, for each package: the console scripts of setup.py (read from its source with ``ast``)
are executable files in ``install/<pkg>/lib/<pkg>/``, found there the way ``ros2 run`` finds them
(``ament_index_python.get_package_prefix(pkg)`` + ``lib/<pkg>``, with only the install's own
``local_setup.sh`` sourced); ``share/<pkg>/package.xml`` is the source manifest; the ament index
marks the package; and ``import consensus_core, consensus_agent, topology_manager`` in that
environment loads the modules from the install, not from the venv's editable installs.

Two sources of an install tree:
* ``CONSENSUS_COLCON_INSTALL`` (set by scripts/test.sh after scripts/colcon_check.sh built the whole
  workspace): all three packages are checked, consensus_interfaces included; no build here.
* otherwise a colcon build of the two ament_python packages into a temporary prefix (about 7 s;
  consensus_interfaces comes from the venv underlay).
One test, either source: the whole suite (scripts/test.sh, CI) checks the first, a partial run the second.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "ros_ws" / "src"
PY_PACKAGES = ("consensus_agent", "topology_manager")


def console_scripts(pkg: str) -> list[str]:
    """Executable names of the ``console_scripts`` entry points in ``<pkg>/setup.py``."""
    tree = ast.parse((SRC / pkg / "setup.py").read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    return [ast.literal_eval(e).split("=")[0].strip() for e in value.elts]
    raise AssertionError(f"{SRC / pkg / 'setup.py'}: no console_scripts entry points found")


def _in_install_env(install: Path, code: str) -> subprocess.CompletedProcess:
    """Run python code as a ROS user would: underlay (the venv prefix) first, then the install's
    local_setup.sh on top of it; nothing else of this environment's ROS paths."""
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "PYTHONPATH", "CMAKE_PREFIX_PATH")}
    env["AMENT_PREFIX_PATH"] = sys.prefix
    script = f'. "{install}/local_setup.sh" && exec "{sys.executable}" -c "$0"'
    return subprocess.run(["sh", "-c", script, code], env=env, capture_output=True, text=True, timeout=120)


def check_layout(install: Path, packages: tuple[str, ...]) -> None:
    for pkg in packages:
        prefix = install / pkg
        share = prefix / "share"
        assert (share / "ament_index" / "resource_index" / "packages" / pkg).is_file(), f"{pkg}: no ament index marker"
        assert (share / pkg / "package.xml").read_bytes() == (SRC / pkg / "package.xml").read_bytes()
        if pkg in PY_PACKAGES:
            for exe in console_scripts(pkg):
                path = prefix / "lib" / pkg / exe
                assert path.is_file() and os.access(path, os.X_OK), f"{path}: missing or not executable"
                assert path.read_text(encoding="utf-8").startswith("#!") and "python" in path.read_text().splitlines()[0]
        else:  # consensus_interfaces: rosidl registers its messages in the ament index
            listed = (share / "ament_index" / "resource_index" / "rosidl_interfaces" / pkg).read_text().split()
            assert {"msg/AgentState.msg", "msg/Topology.msg", "msg/Experiment.msg"} <= set(listed)

    # ros2run.api.get_executable_path: get_package_prefix(pkg) / "lib" / pkg / executable.
    wanted = {pkg: console_scripts(pkg) for pkg in packages if pkg in PY_PACKAGES}
    code = f"""
import os, json
from ament_index_python.packages import get_package_prefix
import consensus_core, consensus_agent, topology_manager
found = {{p: [os.path.isfile(os.path.join(get_package_prefix(p), "lib", p, e)) for e in exes]
         for p, exes in {wanted!r}.items()}}
mods = {{m.__name__: m.__file__ for m in (consensus_core, consensus_agent, topology_manager)}}
if {"consensus_interfaces" in packages!r}:
    import consensus_interfaces.msg
    mods["consensus_interfaces"] = consensus_interfaces.msg.__file__
print(json.dumps({{"found": found, "mods": mods, "prefixes": {{p: get_package_prefix(p) for p in {list(packages)!r}}}}}))
"""
    proc = _in_install_env(install, code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    import json

    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for pkg in packages:
        assert Path(out["prefixes"][pkg]) == install / pkg
    for pkg, flags in out["found"].items():
        assert all(flags), f"ros2 run would not find {dict(zip(wanted[pkg], flags))} of {pkg}"
    for mod, file in out["mods"].items():
        assert Path(file).resolve().is_relative_to(install.resolve()), f"{mod} imported from {file}, not from {install}"


@pytest.mark.timeout(180)
def test_colcon_install_layout(tmp_path):
    """The install tree scripts/colcon_check.sh built (CONSENSUS_COLCON_INSTALL, all three packages), or,
    without one, a fresh colcon build of the two ament_python packages. (With one, building the same
    sources again with the same colcon into a temporary prefix, as this test once did besides checking the
    CI install, ran the identical build a second time: 6-7 s of the suite.)"""
    install = os.environ.get("CONSENSUS_COLCON_INSTALL")
    if install:
        check_layout(Path(install), ("consensus_interfaces", *PY_PACKAGES))
        return
    colcon = shutil.which("colcon") or str(Path(sys.executable).with_name("colcon"))
    if not Path(colcon).is_file():
        pytest.fail("colcon is not installed in the venv (requirements.txt: colcon-common-extensions)")
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run(
        [colcon, "--log-base", str(tmp_path / "log"), "build", "--base-paths", str(SRC),
         "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install"),
         "--packages-ignore", "consensus_interfaces"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=170,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    check_layout(tmp_path / "install", PY_PACKAGES)
