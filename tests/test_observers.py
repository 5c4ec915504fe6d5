"""Observers and the lockstep window (consensus_core.progress, "Observers in the window"): scripts/launch.py
on the paper example, with the recorder or the launcher's own monitor stopped or slowed by signals.

What each case guarantees (docs/topics.md, flow control; docs/recording.md):

* lockstep: the recorder and the launcher's collecting monitor report progress and every agent counts
  them in its window. An observer stopped or slowed for any time loses nothing: the agents wait for it
  (at most runtime.lockstep_window samples ahead), and the bag and the trajectory equal the centralised
  reference bit for bit.
* lockstep: an observer stopped for longer than runtime.stall_timeout ends the run; the agents' watchdog
  names it.
* real time: observers never slow the agents; what an observer lost is counted and named, and the run
  fails on it (the bag lacks samples).

The history depth is made small (runtime.qos_depth = 30, lockstep_window = 20) so that the transient-local
history cannot hide a loss: a stop of the recorder of a few seconds is hundreds of samples. Signals are
sent on conditions (the recorder has flushed MID_RUN messages); the stop lengths are the stimulus, never
an expectation.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from consensus_core.bag import read_run  # noqa: E402
from consensus_core.config import load_experiment  # noqa: E402
from consensus_core.design.network_design import design_network  # noqa: E402
from consensus_core.simulation.reference import simulate_reference  # noqa: E402
from consensus_core.simulation.trajectory import load_npz  # noqa: E402

from test_recording_interruptions import Launch, flushed, mid_run  # noqa: E402 (tests/)
from waiting import wait_for  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper_fixed.yaml"
LAUNCH = ROOT / "scripts" / "launch.py"
DEADLINE = 300.0      # bounds waits on a loaded 2-core machine; never an expectation
SMALL_HISTORY = ["--set", "runtime.qos_depth=30", "--set", "runtime.lockstep_window=20"]

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


class Run(Launch):
    """scripts/launch.py (the paper example, a small history) in its own session; the processes it stopped are
    continued, and every process it started is killed, at the end (Launch.cleanup)."""

    def __init__(self, tmp_path: Path, *args: str, record: bool = True) -> None:
        self.out = tmp_path / "run"
        self.bag = self.out / "bag"
        self.log = self.out / "logs" / "recorder.log"
        self.stopped: list[int] = []
        self.proc = subprocess.Popen(
            [sys.executable, str(LAUNCH), "--config", str(PAPER), "--out", str(self.out), "--timeout", "600",
             "--discovery-timeout", "240", "--quiet", *SMALL_HISTORY, *args, *(["--record"] if record else [])],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)

    def stop(self, pid: int) -> None:
        self.stopped.append(pid)
        os.kill(pid, signal.SIGSTOP)

    def cont(self, pid: int) -> None:
        os.kill(pid, signal.SIGCONT)

    def cleanup(self) -> None:
        for pid in self.stopped:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        super().cleanup()


@pytest.fixture
def launch(tmp_path):
    runs: list[Run] = []

    def start(*args: str, **kw) -> Run:
        runs.append(Run(tmp_path, *args, **kw))
        return runs[-1]

    yield start
    for r in runs:
        r.cleanup()


def _reference(out: Path):
    return simulate_reference(design_network(load_experiment(out / "config.yaml")))


def _assert_equals_reference(traj, ref) -> None:
    """Bit for bit: the lockstep runtime computes exactly what the centralised reference computes."""
    assert traj.y.shape == ref.y.shape
    for q in ("t", "y", "xi_hat", "v"):
        np.testing.assert_array_equal(getattr(traj, q), getattr(ref, q), err_msg=q)
    for q in ("x", "u", "phi"):
        for a, b in zip(getattr(traj, q), getattr(ref, q)):
            np.testing.assert_array_equal(a, b, err_msg=q)


def _all_ready(run_dir: Path, n: int) -> bool:
    logs = list((run_dir / "logs").glob("*.log"))
    return len(logs) >= n and all("ready" in p.read_text(errors="replace") for p in logs)


def _wait_mid_run(r: Run) -> None:
    wait_for(lambda: mid_run(r.log) or r.proc.poll() is not None, DEADLINE,
             "the recorder to flush 1000 messages, some of every agent")
    assert r.proc.poll() is None, r.finish()[1]


def test_a_recorder_stopped_for_5_s_loses_nothing_in_lockstep(launch):
    r = launch("--T", "10", "--mode", "lockstep")
    _wait_mid_run(r)
    pid = r.pid("recorder")
    r.stop(pid)
    before = flushed(r.log)[0]
    time.sleep(5.0)                # the stimulus: 5 s is more than the whole run (1000 samples) at the agents' free pace; W = 20
    r.cont(pid)
    rc, text = r.finish()
    assert rc == 0, text
    assert flushed(r.log)[0] >= before
    report = json.loads((r.out / "reports" / "recorder.json").read_text())
    K = load_experiment(r.out / "config.yaml").simulation.num_samples
    assert report["complete"] and report["missing"] == {}
    assert set(report["samples"].values()) == {K + 1}
    run = read_run(r.bag)
    assert all(c.message_count == K + 1 and not c.missing_samples and c.duplicate_count == 0 for c in run.comm)
    ref = _reference(r.out)
    _assert_equals_reference(run.trajectory, ref)
    _assert_equals_reference(load_npz(r.out / "trajectory.npz"), ref)
    record = r.summary()["reliability"]["record"]
    assert record["failed"] is False and record["bag_missing"] == {} and record["monitor_missing"] == {}


def test_a_slowed_launcher_monitor_loses_nothing(launch):
    # The launcher (whose monitor collects the trajectory) runs 20 ms of every 120 ms for 6 s: slower than
    # the agents would run, and with a history of 30 samples. No bag: the monitor's trajectory is the record.
    r = launch("--T", "10", "--mode", "lockstep", record=False)
    wait_for(lambda: _all_ready(r.out, 6) or r.proc.poll() is not None, DEADLINE,
             "the agents and the topology manager to be ready")
    assert r.proc.poll() is None, r.finish()[1]
    r.stopped.append(r.proc.pid)
    end = time.monotonic() + 6.0
    while time.monotonic() < end and r.proc.poll() is None:
        os.kill(r.proc.pid, signal.SIGSTOP)
        time.sleep(0.1)
        os.kill(r.proc.pid, signal.SIGCONT)
        time.sleep(0.02)
    rc, text = r.finish()
    assert rc == 0, text
    _assert_equals_reference(load_npz(r.out / "trajectory.npz"), _reference(r.out))


def test_a_recorder_stopped_past_the_stall_timeout_is_named(launch):
    r = launch("--T", "10", "--mode", "lockstep", "--set", "runtime.stall_timeout=4")
    _wait_mid_run(r)
    r.stop(r.pid("recorder"))       # until the run ends
    rc, text = r.finish()
    assert rc == 1, text
    assert "stalled: agent" in text and "observer(s) 'recorder'" in text, text


def test_in_real_time_a_stopped_recorder_does_not_slow_the_agents_and_its_loss_fails_the_run(launch):
    r = launch("--T", "10", "--mode", "realtime")
    _wait_mid_run(r)
    pid = r.pid("recorder")
    r.stop(pid)
    time.sleep(3.0)                # the stimulus: 3 s of real time is 300 samples, the history holds 30
    r.cont(pid)
    rc, text = r.finish()
    assert rc == 1, text
    K = load_experiment(r.out / "config.yaml").simulation.num_samples
    summary = r.summary()
    agents = [n for n in summary["nodes"] if n["name"].startswith("agent")]
    assert all(n["ok"] and n["samples_reached"] == K for n in agents), agents     # nobody waited
    record = summary["reliability"]["record"]
    assert record["failed"] is True and record["trajectory_source"] == "monitor"
    assert sorted(record["bag_missing"]) == [n["name"] for n in agents]
    assert all(n > 200 for n in record["bag_missing"].values()), record        # 3 s of 100 samples/s, less 30
    assert "the bag lacks" in text and "of 'agent1'" in text, text
    assert any("the bag lacks" in w for w in summary["reliability"]["warnings"])
    report = json.loads((r.out / "reports" / "recorder.json").read_text())
    assert not report["complete"] and sorted(report["missing"]) == sorted(record["bag_missing"])
