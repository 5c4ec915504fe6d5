"""Tests of consensus_core.design.design_file (the precomputed design an agent process loads). No ROS.

* Round trip: the loaded design has exactly the numbers of the computed one (gain, compensator
  matrices, initial states), and the centralised reference run from it equals, bit for bit, the
  reference run from the design computed from the same file (the MIMO example too: its decoupling
  functions are rebuilt from the stored expressions).
* The numeric functions of a loaded design agree exactly with the computed design's at a state
  that is not x0 (they are lambdified again, from the same expressions).
* A stale or damaged file is refused with a DesignFileError naming the file and what differs:
  another configuration (one byte changed), another library version, another format, a truncated
  payload, a file that is not a design file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from consensus_core.config import load_experiment
from consensus_core.design import design_file
from consensus_core.design.design_file import load_design, read_header, write_design
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError, DesignFileError
from consensus_core.simulation.agent_step import prepare_for_nodes
from consensus_core.simulation.reference import simulate_reference

ROOT = Path(__file__).resolve().parents[1]


def _effective(tmp_path: Path, name: str, T: float) -> Path:
    """The config as the launcher writes it (config.yaml, defaults filled in), with a short horizon."""
    cfg = load_experiment(ROOT / "configs" / name, overrides={"simulation": {"T": T}})
    path = tmp_path / "config.yaml"
    path.write_text(cfg.to_yaml())
    return path


def _write(design, path: Path, config_file: Path, engine: str | None = None) -> Path:
    """The design file as the launcher writes it: every agent's stepper built first, then stored."""
    prepare_for_nodes(design, engine=engine)
    return write_design(design, path, config_file=config_file)


@pytest.mark.parametrize("name", ["paper_fixed.yaml", "mimo_example.yaml"])
def test_loaded_design_gives_the_same_numbers_bit_for_bit(tmp_path, name):
    cfg_path = _effective(tmp_path, name, 0.2)
    computed = design_network(load_experiment(cfg_path))
    path = _write(computed, tmp_path / "design.bin", cfg_path)
    loaded = load_design(path, config_file=cfg_path)
    assert [a.name for a in loaded.agents] == [a.name for a in computed.agents]
    assert np.array_equal(loaded.K, computed.K) and loaded.mu == computed.mu
    for a, b in zip(loaded.agents, computed.agents):
        assert np.array_equal(a.s0, b.s0)
        for ca, cb in zip(a.comps, b.comps):
            for m in ("D", "E", "G", "static_row"):
                assert np.array_equal(getattr(ca, m), getattr(cb, m))
        # a state away from x0: the re-lambdified functions are the same functions
        x = np.asarray(b.spec.x0, dtype=float) + 0.1
        for fn in ("f", "xi", "alpha", "beta", "h"):
            assert np.array_equal(np.asarray(getattr(a.lin, fn)(x)), np.asarray(getattr(b.lin, fn)(x)))
    assert loaded.to_yaml() == computed.to_yaml()     # what the topology manager publishes (Experiment)
    ref_loaded = simulate_reference(loaded)
    ref_computed = simulate_reference(computed)
    for field in ("y", "xi_hat", "v"):
        assert np.array_equal(getattr(ref_loaded, field), getattr(ref_computed, field)), field
    for i in range(computed.N):     # per agent (MIMO agents have different n_i, m_i)
        assert np.array_equal(ref_loaded.x[i], ref_computed.x[i])
        assert np.array_equal(ref_loaded.u[i], ref_computed.u[i])


@pytest.fixture
def stored(tmp_path):
    cfg_path = _effective(tmp_path, "paper_fixed.yaml", 0.1)
    path = _write(design_network(load_experiment(cfg_path)), tmp_path / "design.bin", cfg_path)
    return path, cfg_path


def test_header_names_the_run(stored):
    path, cfg_path = stored
    header, offset = read_header(path)
    assert header["agents"] == ["agent1", "agent2", "agent3", "agent4", "agent5"]
    assert header["experiment"] == "paper_fixed" and header["config"] == str(cfg_path)
    assert 0 < offset < path.stat().st_size


def test_another_configuration_is_refused(stored):
    path, cfg_path = stored
    cfg_path.write_text(cfg_path.read_text().replace("mu: 1.0", "mu: 0.5"))
    with pytest.raises(DesignFileError, match="stale design: made from a configuration other than") as exc:
        load_design(path, config_file=cfg_path)
    assert str(path) in str(exc.value) and isinstance(exc.value, ConfigError)


def test_another_library_version_is_refused(stored, monkeypatch):
    path, cfg_path = stored
    monkeypatch.setattr(design_file, "_CODE_VERSION", "0" * 24)
    with pytest.raises(DesignFileError, match="written by another version of consensus_core"):
        load_design(path, config_file=cfg_path)


def test_damaged_or_foreign_files_are_refused(stored, tmp_path):
    path, cfg_path = stored
    data = path.read_bytes()
    truncated = tmp_path / "truncated.bin"
    truncated.write_bytes(data[: len(data) - 200])
    with pytest.raises(DesignFileError, match="damaged design payload"):
        load_design(truncated, config_file=cfg_path)
    other = tmp_path / "other.bin"
    assert data.startswith(b"CONSENSUS-DESIGN 2\n")
    for version in (b"9", b"1"):    # 1: the format that pickled sympy objects
        other.write_bytes(data.replace(b"CONSENSUS-DESIGN 2", b"CONSENSUS-DESIGN " + version, 1))
        with pytest.raises(DesignFileError, match=f"format 'CONSENSUS-DESIGN {version.decode()}', this library "
                                                  f"reads format 2"):
            load_design(other, config_file=cfg_path)
    with pytest.raises(DesignFileError, match="not a design file"):
        load_design(cfg_path, config_file=cfg_path)
    with pytest.raises(DesignFileError, match="cannot read"):
        load_design(tmp_path / "missing.bin", config_file=cfg_path)
    with pytest.raises(DesignFileError, match="cannot read the configuration file"):
        load_design(path, config_file=tmp_path / "missing.yaml")


# What an agent process does with ``-p design:=`` (consensus_agent.params.resolve_settings, then the
# agent's stepper, a few samples, the per-sample beta check), in a fresh interpreter that also imports
# both node modules; it prints the modules of sympy / scipy it holds and every number as float.hex.
_NODE_PATH = r"""
import json, sys
import consensus_agent.agent_node, topology_manager.topology_node
from consensus_agent import params
from consensus_core.simulation.agent_step import AgentStepper
cfg, design = sys.argv[1], sys.argv[2]
st = params.resolve_settings({"config": cfg, "design": design})
out = {}
for a in st.design.agents:
    stepper = AgentStepper(a, h=st.h, substeps=st.config.simulation.substeps)
    s, rows = stepper.initial_state(), []
    for k in range(4):
        s = stepper.advance(s, [0.3 - 0.2 * k] * stepper.p, t=k * st.h)
        rows.append([float(x).hex() for x in [*s, *stepper.xi_hat(s), *stepper.output(s),
                                              *stepper.plant_input(s, [0.1] * stepper.p)]])
    out[a.name] = [stepper.engine, stepper._singularity(s[: stepper.n]).hex(), rows]
out["yaml"] = st.design.to_yaml()
out["modules"] = sorted({m.split(".")[0] for m in sys.modules} & {"sympy", "scipy", "mpmath"})
print(json.dumps(out))
"""


@pytest.mark.parametrize("name, engine", [("paper_fixed.yaml", "auto"), ("mimo_example.yaml", "numpy")])
def test_a_node_loading_the_design_imports_neither_sympy_nor_scipy(tmp_path, name, engine):
    """The node's path from a design file, in its own process, imports neither sympy nor scipy, and its
    steps (compiled, or the numpy fallback rebuilt from the stored source) equal, bit for bit, those of
    the design computed from the config in this process."""
    import json
    import os
    import subprocess
    import sys

    from consensus_core.simulation.agent_step import AgentStepper

    cfg_path = _effective(tmp_path, name, 0.1)
    computed = design_network(load_experiment(cfg_path))
    path = _write(computed, tmp_path / "design.bin", cfg_path, engine=engine)
    env = dict(os.environ, CONSENSUS_STEP=engine)
    proc = subprocess.run([sys.executable, "-c", _NODE_PATH, str(cfg_path), str(path)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out.pop("modules") == []
    assert out.pop("yaml") == computed.to_yaml()
    h, substeps = computed.config.simulation.h, computed.config.simulation.substeps
    for a in computed.agents:
        stepper = AgentStepper(a, h=h, substeps=substeps, engine=engine)
        s, rows = stepper.initial_state(), []
        for k in range(4):
            s = stepper.advance(s, [0.3 - 0.2 * k] * stepper.p, t=k * h)
            rows.append([float(x).hex() for x in [*s, *stepper.xi_hat(s), *stepper.output(s),
                                                  *stepper.plant_input(s, [0.1] * stepper.p)]])
        assert out[a.name] == [stepper.engine, stepper._singularity(s[: stepper.n]).hex(), rows], a.name
        assert stepper.engine == ("numpy" if engine == "numpy" else "compiled")


@pytest.mark.parametrize("name", ["mixed_general.yaml", "mimo_example.yaml"])
def test_a_loaded_design_thaws_into_the_same_c_source(tmp_path, name):
    """On a compiled-code cache miss a node generates its step from the loaded (frozen) design: the
    expressions thawed from their text give the same C source as the computed design (general agents
    augmented, MIMO decoupling)."""
    from consensus_core.simulation.compiled_step import generate_c

    cfg_path = _effective(tmp_path, name, 0.1)
    computed = design_network(load_experiment(cfg_path))
    path = _write(computed, tmp_path / "design.bin", cfg_path, engine="numpy")
    loaded = load_design(path, config_file=cfg_path)
    h, substeps = computed.config.simulation.h, computed.config.simulation.substeps
    for a, b in zip(loaded.agents, computed.agents):
        assert generate_c(a, h=h, substeps=substeps) == generate_c(b, h=h, substeps=substeps), a.name
