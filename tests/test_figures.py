"""scripts/figures_common.py and the figure pipeline (scripts/fig_*.py) on short horizons.

* the exact linearized-network disagreement (figures_common.linear_disagreement) against the
  nonlinear closed loop of the centralised reference (feedback linearization is exact, so they agree
  to the integrator's error);
* JSON conversion and the --set formatting handed to scripts/launch.py;
* smoke test of the whole pipeline: fig_mu_sweep.main with one mu and T = 2 s launches one distributed
  multi-process run with --record, reads the bag back and writes the PNG and the JSON; the JSON's
  fitted rate is recomputed independently from the bag, and the lockstep run must equal the
  centralised reference bit for bit (the contract of docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import importlib
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from consensus_core.analysis import metrics
from consensus_core.bag import read_run
from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.simulation.reference import simulate_reference

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"


def _load(name: str):
    if str(SCRIPTS) not in sys.path:
        sys.path.insert(0, str(SCRIPTS))
    return importlib.import_module(name)  # scripts/ on sys.path: fig_*.py import figures_common the same way


def test_linear_disagreement_equals_reference_run():
    # xi_hat of the nonlinear closed loop follows the linear network exactly; RK4 (dt = 2.5 ms) keeps the
    # difference below 1e-6 relative over 8 s (the disagreement falls by ~4 decades there).
    fc = _load("figures_common")
    d = design_network(load_experiment(ROOT / "configs" / "paper_fixed.yaml"))
    ref = simulate_reference(d, T=8.0, h=0.01, substeps=4)
    t, e = fc.linear_disagreement(d, h=0.01, num_samples=ref.t.size - 1)
    e_ref = metrics.disagreement(ref.y)
    assert np.allclose(t, ref.t, rtol=0, atol=1e-12)
    assert e[0] == pytest.approx(2.8, rel=1e-12)  # y_i(0) spread over [-1.2, 1.6]
    assert np.max(np.abs(e - e_ref) / e_ref) < 1e-6


def test_jsonable_and_set_arguments():
    fc = _load("figures_common")
    data = {"a": np.float64(1.5), "b": np.array([1, 2]), "c": float("inf"), "d": np.nan, "e": np.bool_(True),
            "f": (np.int64(3), Path("/x"))}
    out = fc.jsonable(data)
    assert out == {"a": 1.5, "b": [1, 2], "c": None, "d": None, "e": True, "f": [3, "/x"]}
    json.dumps(out, allow_nan=False)  # strict JSON
    assert fc._set_args({"design.b": [6.0, 5.0], "design.mu": 0.1}) == [
        "--set", "design.b=[6.0, 5.0]", "--set", "design.mu=0.1"]
    assert fc.rel_error(0.99, 1.0) == pytest.approx(-0.01)
    assert fc.rel_error(1.0, None) is None


@pytest.mark.timeout(240)
def test_mu_sweep_pipeline_smoke(tmp_path):
    # One distributed run (5 agents + topology manager + recorder, one process each), T = 2 s: 14 s on
    # the 2-core machine (discovery ~5 s), up to ~30 s if a node has to be killed at shutdown; not
    # marked slow (< 30 s).
    pytest.importorskip("rclpy")
    mod = _load("fig_mu_sweep")
    assert mod.main(["--out", str(tmp_path), "--mu", "1", "--T", "2"]) == 0
    png, js = tmp_path / "mu_sweep.png", tmp_path / "mu_sweep.json"
    assert png.is_file() and 10_000 < png.stat().st_size < 300_000
    result = json.loads(js.read_text())
    (row,) = result["rows"]
    assert row["mu"] == 1.0 and row["T"] == 2.0
    # the JSON's fitted rate is the fit of the bag's disagreement (recomputed here from the bag)
    run = read_run(Path(result["runs"][0]["bag"]))
    assert run.trajectory.t.size == 201
    fit = metrics.fit_decay_rate(run.trajectory.t, metrics.disagreement(run.trajectory.y))
    assert row["fit_bag"] == pytest.approx(fit.rate, rel=1e-12)
    # on [~1, 2] s the faster modes (1.5/s, 2/s) still bias the slope well below the speed 1.0/s; the
    # exact linear network reproduces that biased number on the same window to 1e-6
    assert 0.4 < row["fit_bag"] < 1.0
    assert row["linear_rate_on_bag_window"] == pytest.approx(row["fit_bag"], rel=1e-6)
    assert row["speed_formula"] == pytest.approx(1.0, rel=1e-9)
    assert row["linear_rate_late_window"] == pytest.approx(row["speed_sampled"], rel=1e-3)
    # lockstep distributed == centralised reference, bit for bit
    assert row["bag_vs_reference_max_abs_dy"] == 0.0
    assert math.isfinite(row["agreement_error"])
