"""scripts/run_example.py, the README's main command: its numbers come from the run, not the script.

The expectations are the design's predictions (Thm 2 speed, agreement value), computed independently of
the simulation, and, for the distributed engine, the centralised reference (lockstep must equal it).
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "run_example.py"


def _run(args, tmp_path, timeout):
    r = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path), "--quiet", *args],
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


def test_reference_engine_reports_prediction_and_measurement(tmp_path):
    _run(["--engine", "reference", "--config", str(ROOT / "configs" / "paper_fixed.yaml"), "--T", "12"],
         tmp_path, 120)
    m = json.loads((tmp_path / "paper_fixed" / "metrics.json").read_text())
    # Thm 2 with lambda_min(-A) = 1 < 1.5 mu sqrt(q1 r_hat): speed 1/s; fit within 2 %
    assert m["predicted_speed"] == pytest.approx(1.0, rel=1e-9)
    assert abs(m["speed_relative_error"]) < 0.02
    # agreement y* = sum_i w_i nu^T xi_hat_i(0) / nu_1 = 0.625 for configs/paper_fixed.yaml
    assert m["predicted_agreement"] == pytest.approx(0.625, rel=1e-12)
    assert m["agreement_error"] < 1e-4        # e(12 s) ~ 3e-6 x e(0): the outputs are that close
    for f in ("outputs.png", "disagreement.png", "trajectory.npz", "design.yaml"):
        assert (tmp_path / "paper_fixed" / f).is_file()
    # the script adds no numerics of its own: metrics.json and trajectory.npz hold a direct reference run's
    import numpy as np

    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.reference import simulate_reference

    ref = simulate_reference(design_network(load_experiment(ROOT / "configs" / "paper_fixed.yaml",
                                                            overrides={"simulation": {"T": 12.0}})))
    y = ref.y[:, :, 0]
    assert m["disagreement_final"] == pytest.approx(float(y[-1].max() - y[-1].min()), rel=1e-12)
    assert m["conserved_quantity_drift"] < 1e-12   # sum_i w_i nu^T xi_hat_i is invariant
    assert m["time_to_band"] is not None and m["band"] == pytest.approx(2.8e-3)  # 1e-3 e(0), reached
    with np.load(tmp_path / "paper_fixed" / "trajectory.npz") as z:
        assert np.array_equal(z["xi_hat"], ref.xi_hat) and np.array_equal(z["t"], ref.t)


def test_bad_input_is_one_line_exit_2(tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path), "--config", str(tmp_path / "nope.yaml")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.startswith("run_example: error:") and "Traceback" not in r.stderr


@pytest.mark.slow
def test_distributed_engine_records_a_bag_equal_to_the_reference(tmp_path):
    _run(["--config", str(ROOT / "configs" / "paper_switching.yaml"), "--T", "2"], tmp_path, 240)
    d = tmp_path / "paper_switching"
    m = json.loads((d / "metrics.json").read_text())
    assert (d / "bag" / "metadata.yaml").is_file()
    assert (d / "analysis" / "report.json").is_file() and (d / "analysis" / "topology.png").is_file()
    diff = m["max_abs_difference_to_reference"]
    # lockstep runs the same per-agent step with the same neighbour order: equal to 1e-9 (in fact 0)
    assert max(diff[k] for k in ("y", "xi_hat", "x", "phi", "v", "u")) <= 1e-9, diff
    assert m["bag_messages"] >= 5 * 201       # every agent's 201 samples are in the bag
    # the main command's bag is one stock tools treat as their own: rosbag2 Jazzy's metadata rules, and
    # decoding with mcap + mcap-ros2-support alone and with rosbags alone (tests/test_bag_compat.py)
    import yaml

    from test_bag_compat import _OURS, _READ_WITH_MCAP, _READ_WITH_ROSBAGS, _read_alone_side_by_side, check_rosbag2_metadata

    check_rosbag2_metadata(yaml.safe_load((d / "bag" / "metadata.yaml").read_text()))
    for out in _read_alone_side_by_side([(_READ_WITH_MCAP, d / "bag", ["rosbags", *_OURS]),
                                         (_READ_WITH_ROSBAGS, d / "bag", ["mcap", "mcap_ros2", *_OURS])]):
        states = {t: v for t, v in out.items() if t.endswith("/state")}
        assert len(states) == 5 and all(len(v) == 201 for v in states.values()), {t: len(v) for t, v in out.items()}
        # the agents' diagnostics decode with stock tools too, every agent's counters among them
        diag = out["/consensus/diagnostics"]
        assert {a for rec in diag for a in rec["agents"]} == {f"agent{i}" for i in range(1, 6)}
        assert all("rejected" in rec["keys"] or any(k.startswith("rejected/") for k in rec["keys"]) for rec in diag)
