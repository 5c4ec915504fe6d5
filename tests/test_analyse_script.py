"""scripts/analyse.py on bags it cannot take as they are: one clear line and the documented exit status.

ROS-free (the script needs only consensus_core): the analysis of good bags is in tests/test_recorder.py.

1. A bag with one AgentState whose sample number is 10^12 and no experiment.yaml, analysed under a 2 GiB
   address-space limit: exit 2 and one line naming beyond_memory, no MemoryError, no traceback. With a
   sample 0 beside it the analysis goes on, the 10^12 one counted in report.json.
2. A closed bag whose MCAP file was cut short (metadata.yaml still there): exit 2 with the recovery command;
   --recover then analyses the complete chunks.
3. --recover onto a full disk: exit 1 and one line naming the output, ENOSPC and --recover-to DIR, the
   partial output removed: in process (the storage writer raising ENOSPC) and, where an unprivileged user
   namespace can mount a tiny tmpfs, on a real full file system.
"""

from __future__ import annotations

import errno
import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from consensus_core.analysis import analyse_cli
from consensus_core.bag import BagRecorder, consensus_typestore, read_run
from consensus_core.wire import AGENT_STATE

from messages import agent_state_message  # noqa: E402 (tests/)

ROOT = Path(__file__).resolve().parents[1]
ANALYSE = ROOT / "scripts" / "analyse.py"
TOPIC = "/consensus/a/state"
GIB = 2**30
# Deadline of one script run on a loaded 2-core machine; never an expectation.
DEADLINE = 120


def _bag(path: Path, samples, *, flush_every: int = 100) -> Path:
    """A closed MCAP bag of agent a's AgentState at the given sample numbers (y = k), no experiment.yaml."""
    store = consensus_typestore()
    with BagRecorder(path, flush_every=flush_every, flush_interval_s=None) as rec:
        rec.add_topic(TOPIC, AGENT_STATE)
        for n, k in enumerate(samples):
            rec.write_message(TOPIC, 1000 + n, agent_state_message(
                store, agent_id=0, name="a", sample=k, t=min(k, 10**6) / 100, xi_hat=[0], y=[float(k)],
                v=[0], u=[0], x=[0]))
    return path


def _cut(bag: Path, fraction: float) -> int:
    """Cut the bag's MCAP file to ``fraction`` of its size (as an interrupted copy would); its new size."""
    (f,) = bag.glob("*.mcap")
    blob = f.read_bytes()
    f.write_bytes(blob[: int(len(blob) * fraction)])
    return int(len(blob) * fraction)


def _analyse(*args, limit_as: int | None = None) -> subprocess.CompletedProcess:
    def bound():                    # runs in the child before exec
        resource.setrlimit(resource.RLIMIT_AS, (limit_as, limit_as))
    return subprocess.run([sys.executable, str(ANALYSE), *map(str, args), "--no-progress"], capture_output=True,
                          text=True, timeout=DEADLINE, preexec_fn=bound if limit_as else None)


def _one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.startswith("analyse.py: error: ")]
    assert len(lines) == 1 and "Traceback" not in stderr and "MemoryError" not in stderr, stderr
    return lines[0]


# ------------------------------------------------------------------ 1. a sample number beyond memory


def test_sample_number_beyond_memory_is_one_line_under_an_address_space_limit(tmp_path):
    # Samples 0..10^12 of one agent would take 10^12 rows of at least 136 bytes; under a 2 GiB limit the
    # reader's memory rule (half of what the limit leaves) keeps k below about 7e6 and leaves the state out.
    lone = _bag(tmp_path / "lone", [10**12])
    r = _analyse(lone, "--out", tmp_path / "lone-analysis", limit_as=2 * GIB)
    assert r.returncode == 2, r.stderr
    line = _one_error_line(r.stderr)
    assert f"{lone}: no AgentState of the recorded run is left" in line
    assert "'beyond_memory': 1" in line and "of the available memory (here k < " in line
    fit = int(line.split("here k < ")[1].split()[0])
    assert 0 < fit < 2 * GIB // 136, fit            # the bound comes from the 2 GiB limit, not the machine
    assert not (tmp_path / "lone-analysis").exists()

    # beside a sample 0 the run is analysed: the 10^12 state counted out, one sample kept
    pair = _bag(tmp_path / "pair", [0, 10**12])
    r = _analyse(pair, "--out", tmp_path / "pair-analysis", "--no-figures", limit_as=2 * GIB)
    assert r.returncode == 0, r.stderr
    report = json.loads((tmp_path / "pair-analysis" / "report.json").read_text())
    assert report["bag"]["rejected"] == {TOPIC: {"beyond_memory": 1}}
    assert report["bag"]["num_samples"] == 1


# ------------------------------------------------------------------ 2. truncated bag with metadata.yaml


def test_truncated_bag_with_metadata_names_the_recovery_and_recover_analyses_it(tmp_path):
    bag = _bag(tmp_path / "cut", range(400), flush_every=10)
    size = _cut(bag, 0.5)
    assert (bag / "metadata.yaml").exists()
    r = _analyse(bag, "--out", tmp_path / "analysis", "--no-figures")
    assert r.returncode == 2, r.stderr
    line = _one_error_line(r.stderr)
    assert f"cut.mcap: the MCAP file is truncated ({size} bytes" in line
    assert f"python scripts/analyse.py {bag} --recover" in line

    r = _analyse(bag, "--recover", "--out", tmp_path / "analysis", "--no-figures")
    assert r.returncode == 0, r.stderr
    recovered = tmp_path / "cut-recovered"
    m = int(r.stderr.split("recovered ")[1].split()[0])
    assert f"recovered {m} messages into {recovered}" in r.stderr
    # chunks of 10 messages: half the file holds whole chunks, fewer than all 400
    assert 0 < m < 400 and m % 10 == 0, m
    np.testing.assert_array_equal(read_run(recovered).trajectory.y[:, 0, 0], np.arange(m, dtype=float))
    report = json.loads((tmp_path / "analysis" / "report.json").read_text())
    assert report["bag"]["num_samples"] == m and report["bag"]["path"] == str(recovered)


# ------------------------------------------------------------------ 3. --recover onto a full disk


def test_recover_onto_a_full_disk_exits_1_in_process(tmp_path, monkeypatch, capsys):
    from consensus_core.bag import recover as recover_mod

    bag = _bag(tmp_path / "cut", range(400), flush_every=10)
    _cut(bag, 0.5)
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    writes = []

    def full(self, conn, ts, data):            # the disk fills after 20 messages
        writes.append(ts)
        if len(writes) > 20:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(recover_mod.JazzyWriter, "write", full)
    out = tmp_path / "elsewhere"
    code = analyse_cli.main([str(bag), "--recover", "--recover-to", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 1, err
    line = _one_error_line(err)
    assert line.startswith(f"analyse.py: error: {out}: cannot write the recovered bag: No space left on device; ")
    assert "--recover-to DIR" in line and f"{bag} is unchanged" in line
    assert len(writes) == 21 and not out.exists()
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


def _tmpfs_mount_works(where: Path) -> bool:
    """Whether this user can mount a tmpfs in a new user and mount namespace (no root needed where the
    kernel allows unprivileged user namespaces)."""
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c",
                            f"mount -t tmpfs -o size=16k tmpfs '{where}'"], capture_output=True, timeout=30)
    return probe.returncode == 0


def test_recover_onto_a_real_full_file_system_exits_1(tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    if not _tmpfs_mount_works(disk):
        pytest.skip("no unprivileged user namespace with tmpfs here (unshare --user --mount)")
    bag = _bag(tmp_path / "cut", range(400), flush_every=10)
    _cut(bag, 0.5)                                # about 44 kB to recover onto a 16 kB file system
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    out = disk / "recovered"
    # the mount lives only in the namespace of this one command; outside it disk/ stays an empty directory
    script = (f"mount -t tmpfs -o size=16k tmpfs '{disk}' && '{sys.executable}' '{ANALYSE}' '{bag}' --recover "
              f"--recover-to '{out}' --no-progress --out '{tmp_path / 'analysis'}'; rc=$?; ls -A '{disk}'; exit $rc")
    r = subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c", script],
                       capture_output=True, text=True, timeout=DEADLINE)
    assert r.returncode == 1, r.stdout + r.stderr
    line = _one_error_line(r.stderr)
    assert line.startswith(f"analyse.py: error: {out}: cannot write the recovered bag: No space left on device; ")
    assert "--recover-to DIR" in line and f"{bag} is unchanged" in line
    assert r.stdout.strip() == ""                 # the partial output was removed from the full disk
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before
    assert not (tmp_path / "analysis").exists()
