"""What a recording survives: scripts/launch.py --record (real nodes, paper example) interrupted.

What each case guarantees (docs/recording.md, facts in consensus_core.bag.writer):

* (normal end: tests/test_recorder.py, test_launch_record_round_trip_equals_reference: every sample of
  every agent, equal to the centralised reference.)
* Ctrl-C (SIGINT) or SIGTERM of the launch script: the launcher SIGINTs the agents and the
  topology manager first and the recorder last; the recorder drains what is queued and closes the bag
  (metadata.yaml). The bag is complete: read_run reads it, no message is torn, each agent's samples are
  a gap-free prefix 0..k_i, k_i at least the newest sample the launcher's monitor had seen when it
  began stopping (nothing published before the signal is lost), and nothing flushed before is lost.
* SIGKILL of the launch script: the kernel kills every node with it (PR_SET_PDEATHSIG, docs/launch.md),
  the recorder included, so the bag is as after a SIGKILL of the recorder (below), and no node is left.
* SIGKILL of the recorder: no metadata.yaml, the storage file is unfinished. What survives is exactly
  what the recorder had flushed: recover_bag yields a readable bag with at least the N messages of the
  last 'recorder: N messages flushed to disk' line logged before the kill, again gap-free prefixes and
  no torn message. Messages after the last flush may be lost.

Runs use T = 20 s (2000 samples, several seconds of run time) so that a signal sent once the recorder
has flushed 1000 messages (~ sample 200) lands mid-run; that is a condition, not a timing: the
assertions hold wherever the run is when the signal arrives. Each launcher picks its own free
ROS_DOMAIN_ID (domain_coordinator).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from consensus_agent.launch import pid_alive  # noqa: E402
from consensus_agent.recorder_node import FLUSH_MARKER  # noqa: E402
from consensus_core.bag import needs_recovery, read_run, recover_bag  # noqa: E402
from consensus_core.config import load_experiment  # noqa: E402
from consensus_core.errors import BagError  # noqa: E402

from waiting import wait_for  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper_fixed.yaml"
LAUNCH = ROOT / "scripts" / "launch.py"
DEADLINE = 240.0      # bounds waits on a loaded 2-core machine; never an expectation
MID_RUN = 1000        # messages flushed before the signal (5 agents: ~ sample 200 of 2000)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]




FLUSH_LINE = re.compile(rf"recorder: (\d+) {FLUSH_MARKER} .*samples recorded per agent: min (\d+)/")


def flushed(log: Path) -> tuple[int, int]:
    """(N, m) of the last 'recorder: N messages flushed to disk ... min m/K+1' line: N messages were on
    disk, including at least m samples of every agent."""
    try:
        found = FLUSH_LINE.findall(log.read_text(errors="replace"))
    except OSError:
        return 0, 0
    return (int(found[-1][0]), int(found[-1][1])) if found else (0, 0)


def mid_run(log: Path) -> bool:
    """MID_RUN messages flushed, some of every agent among them.

    (Every agent: Fast DDS discovery is not symmetric, so the recorder can match a publisher seconds
    after that publisher's side saw the recorder -- the topology manager's start gate checks the
    latter. Seen once under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: two agents unmatched 5 s in. The
    history (transient local, depth 1000) arrives at the match; a signal before it finds nothing.)
    """
    n, m = flushed(log)
    return n >= MID_RUN and m >= 1


class Launch:
    """scripts/launch.py --record in its own session; kills whatever is left at the end."""

    def __init__(self, tmp_path: Path, *, T: float, storage: str) -> None:
        self.out = tmp_path / "run"
        self.bag = self.out / "bag"
        self.log = self.out / "logs" / "recorder.log"
        self.proc = subprocess.Popen(
            [sys.executable, str(LAUNCH), "--config", str(PAPER), "--set", f"simulation.T={T}", "--out",
             str(self.out), "--record", "--storage", storage, "--timeout", "400", "--discovery-timeout", "200",
             "--quiet"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)

    def pid(self, name: str) -> int | None:
        try:
            procs = json.loads((self.out / "processes.json").read_text())["processes"]
        except (OSError, ValueError, KeyError):
            return None
        return next((p["pid"] for p in procs if p["name"] == name), None)

    def finish(self, timeout: float = DEADLINE) -> tuple[int, str]:
        stdout, stderr = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, stdout + stderr

    def cleanup(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        try:
            procs = json.loads((self.out / "processes.json").read_text())["processes"]
        except (OSError, ValueError, KeyError):
            procs = []
        for p in procs:
            try:
                os.killpg(p["pid"], signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass

    def summary(self) -> dict:
        return json.loads((self.out / "summary.json").read_text())


@pytest.fixture
def launch(tmp_path):
    runs: list[Launch] = []

    def start(**kw) -> Launch:
        runs.append(Launch(tmp_path, **kw))
        return runs[-1]

    yield start
    for r in runs:
        r.cleanup()


def check_prefixes(run, K: int) -> dict[str, int]:
    """Each agent: samples exactly 0..k_i (no gap, no duplicate), every message decoded cleanly."""
    newest = {}
    for c in run.comm:
        assert c.message_count > 0, c
        assert c.duplicate_count == 0, c
    samples = run.trajectory.meta["sample"]
    np.testing.assert_array_equal(samples, np.arange(samples.size))
    y = run.trajectory.y
    for a, name in enumerate(run.trajectory.agent_names):
        have = np.flatnonzero(np.isfinite(y[:, a, 0]))
        assert have.size > 0
        np.testing.assert_array_equal(have, np.arange(have.size))   # a prefix, no gap
        newest[name] = int(samples[have[-1]])
        assert newest[name] <= K
    assert run.trajectory.meta["lenient_decodes"] == 0     # no message with stray bytes
    return newest


@pytest.mark.parametrize("sig, code, storage", [(signal.SIGINT, 130, "mcap"), (signal.SIGTERM, 143, "sqlite3")])
def test_signal_to_the_launch_script_mid_run(launch, sig, code, storage):
    r = launch(T=20.0, storage=storage)
    wait_for(lambda: mid_run(r.log) or r.proc.poll() is not None, DEADLINE,
             f"the recorder to flush {MID_RUN} messages, some of every agent")
    assert r.proc.poll() is None, r.finish()[1]
    before = flushed(r.log)[0]
    r.proc.send_signal(sig)
    rc, text = r.finish()
    assert rc == code, text
    rec = next(n for n in r.summary()["nodes"] if n["name"] == "recorder")
    assert rec["ok"] and rec["ending"] == "sigint" and rec["returncode"] == 0, rec   # closed on its own
    assert (r.bag / "metadata.yaml").is_file()
    run = read_run(r.bag)
    K = load_experiment(r.out / "config.yaml").simulation.num_samples
    newest = check_prefixes(run, K)
    assert sum(run.topic_counts.values()) >= before    # nothing flushed before the signal is lost
    # nothing the agents had published when the launcher began stopping is lost: the launcher's
    # monitor saw sample k of an agent => the bag holds 0..k of it
    for node in r.summary()["nodes"]:
        if node["name"].startswith("agent"):
            assert newest[node["name"]] >= node["samples_reached"], (node, newest)
    assert "bag closed" in r.log.read_text()
    if storage == "sqlite3":   # back in rollback-journal mode: one self-contained file, as rosbag2 writes it
        assert (r.bag / "bag.db3").is_file() and not (r.bag / "bag.db3-wal").exists()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_sigkill_of_the_recorder_keeps_what_was_flushed(launch, storage):
    r = launch(T=20.0, storage=storage)
    wait_for(lambda: mid_run(r.log) or r.proc.poll() is not None, DEADLINE,
             f"the recorder to flush {MID_RUN} messages, some of every agent")
    assert r.proc.poll() is None, r.finish()[1]
    pid = r.pid("recorder")
    assert pid is not None
    on_disk = flushed(r.log)[0]         # read BEFORE the kill: at least this much was flushed
    os.kill(pid, signal.SIGKILL)
    rc, text = r.finish()
    assert rc == 1 and "node 'recorder' failed" in text, text   # the launcher names the dead recorder

    assert not (r.bag / "metadata.yaml").exists() and needs_recovery(r.bag)
    with pytest.raises(BagError, match="recover_bag"):
        read_run(r.bag)
    rep = recover_bag(r.bag)
    assert rep.message_count >= on_disk, (rep, on_disk)
    assert (rep.output / "metadata.yaml").is_file() and (rep.output / "experiment.yaml").is_file()
    run = read_run(rep.output)
    K = load_experiment(r.out / "config.yaml").simulation.num_samples
    check_prefixes(run, K)
    assert run.experiment is not None and run.experiment["config"]["name"] == "paper_fixed"


def test_sigkill_of_the_launch_script_takes_every_node_and_the_recorder_with_it(launch):
    r = launch(T=20.0, storage="mcap")
    wait_for(lambda: mid_run(r.log) or r.proc.poll() is not None, DEADLINE,
             f"the recorder to flush {MID_RUN} messages, some of every agent")
    assert r.proc.poll() is None, r.finish()[1]
    pids = {p["name"]: p["pid"] for p in json.loads((r.out / "processes.json").read_text())["processes"]}
    assert sorted(pids) == ["agent1", "agent2", "agent3", "agent4", "agent5", "recorder", "topology_manager"]
    os.kill(r.proc.pid, signal.SIGKILL)          # the launcher only, not its session: it can clean up nothing
    rc, _ = r.finish()
    assert rc == -signal.SIGKILL
    wait_for(lambda: not any(pid_alive(p) for p in pids.values()), 30.0, "every node to die with the launcher")
    assert not (r.out / "summary.json").exists()

    # the recorder died as if SIGKILLed itself: what it had flushed is there, recoverable
    on_disk = flushed(r.log)[0]                  # its last line: at least this much was on disk
    assert on_disk >= MID_RUN
    assert not (r.bag / "metadata.yaml").exists() and needs_recovery(r.bag)
    with pytest.raises(BagError, match="recover_bag"):
        read_run(r.bag)
    rep = recover_bag(r.bag)
    assert rep.message_count >= on_disk, (rep, on_disk)
    run = read_run(rep.output)
    check_prefixes(run, load_experiment(r.out / "config.yaml").simulation.num_samples)
