"""Tests of consensus_core.simulation.compiled_step: the compiled fused sample of every agent class
(SISO affine, SISO general / augmented, MIMO affine) equals the numpy step of AgentStepper to
round-off, the cache is hit on the second build, and a missing compiler falls back (or, when the
compiled engine is demanded, is a named error).

The numpy step is the independent statement here: it is the readable code that the accuracy tests
(test_agent_step.py: solve_ivp, the exact linear step) pin, and the two share no code beyond the
sympy expressions of the design."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import CompilationError
from consensus_core.simulation import compiled_step
from consensus_core.simulation.agent_step import AgentStepper

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
CLASSES = {"siso-affine": "paper_fixed.yaml", "siso-general": "mixed_general.yaml", "mimo": "mimo_example.yaml"}
H, SUBSTEPS = 0.01, 4


@pytest.fixture(scope="module", params=sorted(CLASSES))
def design(request):
    return request.param, design_network(load_experiment(CONFIGS / CLASSES[request.param]))


def test_compiled_sample_equals_numpy_sample_for_every_agent(design):
    # Same formulas in the same order: only libm vs numpy ufuncs and CSE can differ, i.e. round-off.
    kind, design = design
    rng = np.random.default_rng(11)
    classes = set()
    for a in design.agents:
        fast = AgentStepper(a, h=H, substeps=SUBSTEPS, engine="compiled")
        slow = AgentStepper(a, h=H, substeps=SUBSTEPS, engine="numpy")
        assert (fast.engine, slow.engine) == ("compiled", "numpy")
        classes.add("augmented" if a.augmented else ("mimo" if a.lin.mimo else "affine"))
        for _ in range(5):
            s = fast.initial_state() + rng.uniform(-0.2, 0.2, fast.n + fast.q)
            v = rng.uniform(-1.0, 1.0, fast.p)
            for got, want in ((fast.advance(s, v), slow.advance(s, v)), (fast.xi_hat(s), slow.xi_hat(s)),
                              (fast.output(s), slow.output(s)), (fast.plant_input(s, v), slow.plant_input(s, v))):
                assert got.shape == want.shape
                np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-14)
    # each config holds the agent class it stands for
    assert {"siso-affine": "affine", "siso-general": "augmented", "mimo": "mimo"}[kind] in classes


def test_second_build_is_a_cache_hit(tmp_path):
    a = design_network(load_experiment(CONFIGS / "paper_fixed.yaml")).agents[0]
    first = compiled_step.load_compiled(a, h=H, substeps=SUBSTEPS, directory=tmp_path)
    second = compiled_step.load_compiled(a, h=H, substeps=SUBSTEPS, directory=tmp_path)
    assert first.compiled_now and not second.compiled_now
    assert second.path.samefile(first.path) and len(list(tmp_path.glob("agent_*.so"))) == 1
    # a different sample period is different code (h is a literal of the source)
    third = compiled_step.load_compiled(a, h=2 * H, substeps=SUBSTEPS, directory=tmp_path)
    assert third.compiled_now and not third.path.samefile(first.path)
    assert len(list(tmp_path.glob("agent_*.so"))) == 2


def test_missing_compiler_falls_back_to_numpy_or_is_named(tmp_path, monkeypatch):
    a = design_network(load_experiment(CONFIGS / "paper_fixed.yaml")).agents[1]
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("CONSENSUS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(compiled_step, "_WARNED", set())
    with pytest.warns(RuntimeWarning, match="no C compiler found"):
        st = AgentStepper(a, h=H, substeps=SUBSTEPS)
    assert st.engine == "numpy"
    with pytest.raises(CompilationError, match="no C compiler found"):
        AgentStepper(a, h=H, substeps=SUBSTEPS, engine="compiled")


def test_bad_engine_choice_is_named(monkeypatch):
    a = design_network(load_experiment(CONFIGS / "paper_fixed.yaml")).agents[0]
    monkeypatch.setenv("CONSENSUS_STEP", "fortran")
    with pytest.raises(CompilationError, match="expected CONSENSUS_STEP one of auto, compiled, numpy, found 'fortran'"):
        AgentStepper(a, h=H, substeps=SUBSTEPS)
    with pytest.raises(CompilationError, match="expected engine one of"):
        AgentStepper(a, h=H, substeps=SUBSTEPS, engine="jit")


def test_unusable_cache_directory_falls_back_with_its_name(tmp_path, monkeypatch):
    a = design_network(load_experiment(CONFIGS / "paper_fixed.yaml")).agents[1]
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("CONSENSUS_CACHE_DIR", str(blocker / "cache"))  # below a regular file: cannot exist
    monkeypatch.setattr(compiled_step, "_WARNED", set())
    with pytest.warns(RuntimeWarning, match="cannot create the compiled-code cache .*a-file/cache"):
        st = AgentStepper(a, h=H, substeps=SUBSTEPS)
    assert st.engine == "numpy"
