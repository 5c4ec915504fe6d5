"""The figure pipeline (scripts/fig_*.py) on a short horizon, as a command line.

Smoke test of the whole pipeline: ``scripts/fig_mu_sweep.py`` with one mu and T = 2 s runs one
distributed multi-process run with a bag (consensus_agent.launch.run_experiment, in the script's
process), reads the bag back and writes the PNG and the JSON; the JSON's fitted rate is recomputed
independently from the bag, and the lockstep run must equal the centralised reference bit for bit
(the contract of docs/ARCHITECTURE.md). The pieces it is built from are tested where they live:
theory.linear_network (test_linear_network.py), jsonio (test_jsonio.py), config.format_overrides
(test_overrides.py).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from consensus_core.analysis import metrics
from consensus_core.bag import read_run

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"


@pytest.mark.timeout(240)
def test_mu_sweep_pipeline_smoke(tmp_path):
    # One distributed run (5 agents + topology manager + recorder, one process each), T = 2 s: 14 s on
    # the 2-core machine (discovery ~5 s), up to ~30 s if a node has to be killed at shutdown; not
    # marked slow (< 30 s).
    pytest.importorskip("rclpy")
    r = subprocess.run([sys.executable, str(SCRIPTS / "fig_mu_sweep.py"), "--out", str(tmp_path), "--mu", "1",
                        "--T", "2"], capture_output=True, text=True, timeout=220)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "[mu=1] " in r.stdout  # the run's own lines, labelled (consensus_agent.launch.Console prefix)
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
