"""consensus_core.bag: write -> read round trips, interruption and SIGKILL survivability, reader errors.

SIGKILL tests run the recorder in a child process (multiprocessing 'spawn'); the parent waits, with a
deadline, for the child's pipe message "N messages written" and kills it then. Nothing depends on
sleep-based timing: the child keeps writing after its message, so the assertions are lower bounds
(everything up to the last flush before N survives) plus exact prefix checks.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from consensus_core.bag import (
    SIDECAR_NAME,
    STORAGES,
    BagRecorder,
    Sidecar,
    TopologySegment,
    consensus_typestore,
    message_definitions,
    needs_recovery,
    read_run,
    read_sidecar,
    recover_bag,
    write_sidecar,
    write_trajectory_bag,
)
from consensus_core.bag.writer import _sigint_deferred
from consensus_core.errors import BagError, ConsensusError
from consensus_core.simulation.trajectory import Trajectory
from consensus_core.wire import AGENT_EXCHANGE, AGENT_PROGRESS, AGENT_STATE, EXPERIMENT, TOPOLOGY

from messages import agent_state_message, experiment_message, topology_message  # noqa: E402 (tests/)

NS = "/consensus"
NAMES = ("alpha", "bravo", "charlie")
N_AGENTS, N_SAMPLES = 3, 50
START_NS = 1_700_000_000_000_000_000
CONFIG_YAML = "name: synthetic\nagents:\n- name: alpha\n- name: bravo\n- name: charlie\n"
DESIGN_YAML = "r: 2\npredicted_speed: 1.5\npredicted_agreement: 0.25\n"
RING = np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], dtype=float)
STAR = np.array([[0, 0.5, 2.0], [1.0, 0, 0], [1.0, 0, 0]], dtype=float)


def _t(k: int) -> float:
    return k / 100  # correctly rounded: t(20) == 0.2 exactly


# (segment, mode, graph, adjacency, valid_from, valid_until as published)
SEGMENTS = [
    (0, 0, "ring", RING, 0.0, math.inf),
    (1, 1, "star", STAR, 0.2, math.inf),
    (2, 0, "ring", RING, 0.35, math.inf),
]


def _expected_mode(k: np.ndarray) -> np.ndarray:
    t = k / 100
    return np.where(t < 0.2, 0, np.where(t < 0.35, 1, 0))


def _segment_index(t: float) -> int:
    return 0 if t < 0.2 else (1 if t < 0.35 else 2)


def _synthetic(store, *, rng_seed: int = 0):
    """Messages of 3 agents x 50 samples (+ topology, experiment) and the arrays they carry."""
    rng = np.random.default_rng(rng_seed)
    n_x = (2, 3, 1)
    n_u = (1, 1, 2)
    n_phi = (1, 0, 2)
    data = {
        "y": rng.normal(size=(N_SAMPLES, N_AGENTS, 1)),
        "xi_hat": rng.normal(size=(N_SAMPLES, N_AGENTS, 3)),
        "v": rng.normal(size=(N_SAMPLES, N_AGENTS, 1)),
        "u": [rng.normal(size=(N_SAMPLES, n_u[i])) for i in range(N_AGENTS)],
        "x": [rng.normal(size=(N_SAMPLES, n_x[i])) for i in range(N_AGENTS)],
        "phi": [rng.normal(size=(N_SAMPLES, n_phi[i])) for i in range(N_AGENTS)],
        "age": rng.uniform(0.0, 0.01, size=(N_SAMPLES, N_AGENTS, 2)),
    }
    stream = [
        (f"{NS}/experiment", EXPERIMENT, START_NS,
         experiment_message(store, name="synthetic", config_yaml=CONFIG_YAML, design_yaml=DESIGN_YAML, stamp_ns=START_NS))
    ]
    seg_at = {round(s[4] * 100): s for s in SEGMENTS}
    for k in range(N_SAMPLES):
        t = _t(k)
        if k in seg_at:
            seg, mode, gname, adj, t0, t1 = seg_at[k]
            stream.append((f"{NS}/topology", TOPOLOGY, START_NS + k * 10_000_000,
                           topology_message(store, segment=seg, mode=mode, graph_name=gname, adjacency=adj,
                                            valid_from=t0, valid_until=t1, stamp_ns=START_NS + k * 10_000_000)))
        for i, name in enumerate(NAMES):
            msg = agent_state_message(
                store, agent_id=i, name=name, sample=k, t=t,
                xi_hat=data["xi_hat"][k, i], y=data["y"][k, i], v=data["v"][k, i], u=data["u"][i][k],
                x=data["x"][i][k], phi=data["phi"][i][k], topology_segment=_segment_index(_t(max(k - 1, 0))),
                neighbor_ids=[(i + 1) % 3, (i + 2) % 3], neighbor_age=data["age"][k, i],
            )
            # Receive stamps: 10 ms apart per agent, agents 1 us apart; agent 2 gets a 5 ms extra delay at k=10.
            ts = START_NS + k * 10_000_000 + i * 1000 + (5_000_000 if (i == 2 and k == 10) else 0)
            stream.append((f"{NS}/{name}/state", AGENT_STATE, ts, msg))
    return stream, data


def _record(path: Path, storage: str, stream, **kw) -> None:
    with BagRecorder(path, storage=storage, **kw) as rec:
        for topic in dict.fromkeys(s[0] for s in stream):
            rec.add_topic(topic, next(s[1] for s in stream if s[0] == topic))
        for topic, _, ts, msg in stream:
            rec.write_message(topic, ts, msg)
        rec.write_sidecar(CONFIG_YAML, DESIGN_YAML, name="synthetic")


# ------------------------------------------------------------------ round trip


@pytest.mark.parametrize("storage", STORAGES)
def test_round_trip_every_field(tmp_path, storage):
    store = consensus_typestore()
    stream, data = _synthetic(store)
    bag = tmp_path / "run"
    _record(bag, storage, stream)
    assert (bag / "metadata.yaml").is_file()

    run = read_run(bag)
    tr = run.trajectory
    assert run.storage == storage and run.path == bag
    assert tr.agent_names == NAMES
    k = np.arange(N_SAMPLES)
    np.testing.assert_array_equal(tr.meta["sample"], k)
    np.testing.assert_array_equal(tr.t, k / 100)
    for key in ("y", "xi_hat", "v"):
        np.testing.assert_array_equal(getattr(tr, key), data[key])  # exact: CDR float64 round trip
    for key in ("u", "x", "phi"):
        assert len(getattr(tr, key)) == N_AGENTS
        for i in range(N_AGENTS):
            np.testing.assert_array_equal(getattr(tr, key)[i], data[key][i])
    np.testing.assert_array_equal(tr.mode, _expected_mode(k))

    # Topology: published open-ended; each segment ends where the next starts.
    assert [s.index for s in run.topology] == [0, 1, 2]
    assert [s.mode for s in run.topology] == [0, 1, 0]
    assert [s.graph_name for s in run.topology] == ["ring", "star", "ring"]
    assert [s.valid_from for s in run.topology] == [0.0, 0.2, 0.35]
    assert [s.valid_until for s in run.topology] == [0.2, 0.35, math.inf]
    np.testing.assert_array_equal(run.topology[1].adjacency, STAR)
    assert [s.recv_time_ns for s in run.topology] == [START_NS, START_NS + 200_000_000, START_NS + 350_000_000]

    exp = run.experiment
    assert exp["name"] == "synthetic" and exp["source"] == "topic"
    assert exp["config_yaml"] == CONFIG_YAML and exp["design_yaml"] == DESIGN_YAML
    assert exp["design"] == {"r": 2, "predicted_speed": 1.5, "predicted_agreement": 0.25}

    for i, c in enumerate(run.comm):
        assert (c.agent_id, c.agent_name, c.topic) == (i, NAMES[i], f"{NS}/{NAMES[i]}/state")
        assert c.message_count == N_SAMPLES and c.missing_samples == () and c.duplicate_count == 0
        assert c.recv_gap_ns.count == N_SAMPLES - 1
        assert c.neighbor_age_s.count == 2 * N_SAMPLES
        assert c.neighbor_age_s.max == data["age"][:, i].max()
        assert c.neighbor_age_s.mean == pytest.approx(data["age"][:, i].mean(), rel=1e-12)
    assert run.comm[0].recv_gap_ns.max == 10_000_000 and run.comm[0].recv_gap_ns.min == 10_000_000
    assert run.comm[2].recv_gap_ns.max == 15_000_000 and run.comm[2].recv_gap_ns.min == 5_000_000
    assert run.duration_s == pytest.approx(0.49, abs=1e-15)
    last_ts = START_NS + 49 * 10_000_000 + 2 * 1000
    assert run.wall_duration_s == (last_ts - START_NS) / 1e9
    assert run.topic_counts[f"{NS}/topology"] == 3


@pytest.mark.parametrize("storage", STORAGES)
def test_raw_messages_round_trip_with_embedded_definitions_only(tmp_path, storage):
    # rosbags alone (no typestore given) decodes every field of every message identically.
    store = consensus_typestore()
    stream, _ = _synthetic(store)
    bag = tmp_path / "run"
    _record(bag, storage, stream)
    with AnyReader([bag]) as reader:
        for conn in reader.connections:
            assert conn.msgdef.data  # definitions are embedded
            if conn.msgtype == AGENT_STATE:
                assert "# k" in conn.msgdef.data  # the original .msg text, comments included
                assert conn.digest == store.hash_rihs01(AGENT_STATE)
        got = [(c.topic, ts, reader.deserialize(raw, c.msgtype)) for c, ts, raw in reader.messages()]
    want = sorted([(s[0], s[2], s[3]) for s in stream], key=lambda x: x[1])
    assert len(got) == len(want)
    for (gt, gts, gm), (wt, wts, wm) in zip(got, want):
        assert (gt, gts) == (wt, wts)
        _assert_msg_equal(gm, wm)


def _assert_msg_equal(a, b, path="msg"):
    fields = [f for f in b.__dataclass_fields__ if f != "__msgtype__"]
    for f in fields:
        va, vb = getattr(a, f), getattr(b, f)
        if hasattr(vb, "__dataclass_fields__"):
            _assert_msg_equal(va, vb, f"{path}.{f}")
        elif isinstance(vb, np.ndarray):
            assert va.dtype == vb.dtype, f"{path}.{f}"
            np.testing.assert_array_equal(va, vb, err_msg=f"{path}.{f}")
        else:
            assert va == vb, f"{path}.{f}: {va!r} != {vb!r}"


def test_hashes_match_rosidl_when_the_interfaces_are_built():
    # rosidl writes share/consensus_interfaces/msg/<Name>.json with the RIHS01 hash; ours must agree,
    # or ros2 bag would see a different type than the one we recorded.
    import json

    from consensus_core.bag.typestore import find_msg_dir

    msg_dir = find_msg_dir()
    jsons = [msg_dir / f"{n}.json" for n in ("AgentState", "Topology", "Experiment")]
    if not all(p.is_file() for p in jsons):
        pytest.skip("consensus_interfaces is not built here (no rosidl type descriptions)")
    store = consensus_typestore()
    for p in jsons:
        doc = json.loads(p.read_text())
        want = doc["type_hashes"][0]["hash_string"]
        assert store.hash_rihs01(f"consensus_interfaces/msg/{p.stem}") == want


def _rclpy_agent_state(msgs):
    m = msgs.AgentState()
    m.header.frame_id = "alpha"
    m.header.stamp.sec, m.header.stamp.nanosec = 1, 500
    m.agent_id, m.sample, m.t = 0, 7, 0.07
    m.xi_hat = [1.0, -2.5e-300, 3.0]
    m.y, m.v, m.u, m.x, m.phi = [0.1], [0.2], [0.3], [0.4, 0.5], [0.6]
    m.topology_segment = 2
    m.neighbor_ids = [1, 2]
    m.neighbor_age = [0.001, 0.002]
    return m


def _our_agent_state(store):
    ours = agent_state_message(
        store, agent_id=0, name="alpha", sample=7, t=0.07, xi_hat=[1.0, -2.5e-300, 3.0], y=[0.1], v=[0.2],
        u=[0.3], x=[0.4, 0.5], phi=[0.6], topology_segment=2, neighbor_ids=[1, 2], neighbor_age=[0.001, 0.002],
    )
    ours.header.stamp.sec, ours.header.stamp.nanosec = 1, 500
    return ours


def test_rclpy_raw_subscription_bytes_equal_rosbags_bytes(tmp_path, monkeypatch):
    # The recorder node writes rclpy raw-subscription bytes with write_raw: they must be exactly the
    # bytes rosbags produces for the same message, and read back through read_run.
    rclpy = pytest.importorskip("rclpy")
    msgs = pytest.importorskip("consensus_interfaces.msg")
    import time

    from rclpy.context import Context

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("test_bag_raw", context=ctx)
        got = []
        node.create_subscription(msgs.AgentState, "/consensus/alpha/state", got.append, 10, raw=True)
        pub = node.create_publisher(msgs.AgentState, "/consensus/alpha/state", 10)
        executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        deadline = time.monotonic() + 30.0
        while not got and time.monotonic() < deadline:
            pub.publish(_rclpy_agent_state(msgs))
            executor.spin_once(timeout_sec=0.05)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert got, "no message received within 30 s"
    raw = got[0]
    store = consensus_typestore()
    assert raw == bytes(store.serialize_cdr(_our_agent_state(store), AGENT_STATE))
    bag = tmp_path / "raw"
    with BagRecorder(bag) as rec:
        rec.add_topic(f"{NS}/alpha/state", AGENT_STATE)
        rec.write_raw(f"{NS}/alpha/state", 123, raw)
    run = read_run(bag)
    np.testing.assert_array_equal(run.trajectory.xi_hat[0, 0], [1.0, -2.5e-300, 3.0])
    assert run.comm[0].neighbor_age_s.max == 0.002
    assert run.trajectory.meta["lenient_decodes"] == 0


def test_serialize_message_buffers_with_a_tail_are_still_read(tmp_path):
    # Measured quirk (Jazzy rclpy 7.1.6): serialize_message returns a longer buffer than the CDR
    # message (uninitialised tail, garbage padding); rosbags alone rejects it, read_run decodes it.
    serialization = pytest.importorskip("rclpy.serialization")
    msgs = pytest.importorskip("consensus_interfaces.msg")
    raw = bytes(serialization.serialize_message(_rclpy_agent_state(msgs)))
    store = consensus_typestore()
    exact = bytes(store.serialize_cdr(_our_agent_state(store), AGENT_STATE))
    assert len(raw) >= len(exact)
    bag = tmp_path / "tail"
    with BagRecorder(bag) as rec:
        rec.add_topic(f"{NS}/alpha/state", AGENT_STATE)
        rec.write_raw(f"{NS}/alpha/state", 123, raw)
    run = read_run(bag)
    np.testing.assert_array_equal(run.trajectory.xi_hat[0, 0], [1.0, -2.5e-300, 3.0])
    assert run.trajectory.meta["lenient_decodes"] == (1 if len(raw) > len(exact) + 3 else 0)


def test_trajectory_export_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    k1 = 21
    traj = Trajectory(
        t=np.arange(k1) / 10, agent_names=("a", "b"), y=rng.normal(size=(k1, 2, 2)),
        xi_hat=rng.normal(size=(k1, 2, 4)), v=rng.normal(size=(k1, 2, 2)),
        u=[rng.normal(size=(k1, 2)) for _ in range(2)], x=[rng.normal(size=(k1, 3)) for _ in range(2)],
        phi=[np.zeros((k1, 0)), rng.normal(size=(k1, 2))], mode=np.zeros(k1, dtype=int),
    )
    segs = [TopologySegment(index=0, mode=0, valid_from=0.0, valid_until=math.inf,
                            graph_name="pair", adjacency=np.array([[0, 1.0], [1.0, 0]]))]
    for storage in STORAGES:
        bag = write_trajectory_bag(tmp_path / storage, traj, segments=segs, storage=storage,
                                   experiment=Sidecar("e", "agents:\n- name: a\n- name: b\n", "{}\n"))
        tr = read_run(bag).trajectory
        for key in ("t", "y", "xi_hat", "v", "mode"):
            np.testing.assert_array_equal(getattr(tr, key), getattr(traj, key))
        for key in ("u", "x", "phi"):
            for a, b in zip(getattr(tr, key), getattr(traj, key)):
                np.testing.assert_array_equal(a, b)
        assert read_sidecar(bag) == Sidecar("e", "agents:\n- name: a\n- name: b\n", "{}\n")


def test_duplicates_and_gaps_are_counted(tmp_path):
    store = consensus_typestore()
    bag = tmp_path / "dups"
    topic = f"{NS}/a/state"
    with BagRecorder(bag) as rec:
        rec.add_topic(topic, AGENT_STATE)
        for n, k in enumerate([0, 1, 1, 2, 5, 5, 5, 6]):
            # A duplicate carries different content: the first received copy must be kept.
            rec.write_message(topic, 1000 + n, agent_state_message(
                store, agent_id=0, name="a", sample=k, t=k / 10, xi_hat=[n], y=[n], v=[0], u=[0], x=[0]))
    run = read_run(bag)
    c = run.comm[0]
    assert c.message_count == 8 and c.duplicate_count == 3
    assert c.missing_samples == (3, 4)
    np.testing.assert_array_equal(run.trajectory.meta["sample"], [0, 1, 2, 5, 6])
    np.testing.assert_array_equal(run.trajectory.y[:, 0, 0], [0, 1, 3, 4, 7])
    assert np.all(run.trajectory.mode == -1)  # no topology recorded
    assert run.experiment is None


def test_stray_messages_are_left_out_and_reported(tmp_path):
    # issue 10: one message with another frame name made the reader reject a complete bag, one huge
    # sample number made it allocate until the OOM killer came. Both (and another run's message, a
    # stamp from the future, a wrong length) are now left out, counted per topic and reason.
    store = consensus_typestore()
    cfg = "name: s\nagents:\n- name: a\n- name: b\nsimulation: {T: 0.05, h: 0.01}\nruntime: {run_id: 9}\n"
    bag = tmp_path / "stray"
    ta, tb = f"{NS}/a/state", f"{NS}/b/state"
    with BagRecorder(bag) as rec:
        rec.add_topic(f"{NS}/experiment", EXPERIMENT)
        rec.add_topic(ta, AGENT_STATE)
        rec.add_topic(tb, AGENT_STATE)
        rec.write_message(f"{NS}/experiment", 1, experiment_message(store, name="s", config_yaml=cfg, design_yaml="r: 2\n"))

        def state(i, k, **kw):
            fields = dict(agent_id=i, name="ab"[i], sample=k, t=k * 0.01, xi_hat=[k, i], y=[k + i], v=[0], u=[0],
                          x=[0], run_id=9)
            return agent_state_message(store, **{**fields, **kw})
        ts = 10
        for k in range(6):
            for i, topic in enumerate((ta, tb)):
                ts += 1
                rec.write_message(topic, ts, state(i, k))
            if k == 2:
                for stray in (state(0, 3, name="zulu"), state(0, 10**9, t=10**9 * 0.01), state(0, 3, run_id=8),
                              state(0, 3, t=1.0), state(0, 3, xi_hat=[1.0, 2.0, 3.0])):
                    ts += 1
                    rec.write_message(ta, ts, stray)
    run = read_run(bag)
    assert run.rejected == {ta: {"ahead": 1, "foreign_run": 1, "length": 1, "sender": 1, "stamp": 1}}
    np.testing.assert_array_equal(run.trajectory.meta["sample"], np.arange(6))
    np.testing.assert_array_equal(run.trajectory.y[:, :, 0], np.arange(6)[:, None] + [0, 1])
    assert all(c.missing_samples == () and c.duplicate_count == 0 for c in run.comm)


def test_sample_numbers_are_bounded_by_the_memory_rule(tmp_path, monkeypatch):
    # Documented in docs/recording.md: a state whose sample number k would make samples 0..k of every agent
    # need more than half the available memory is left out (beyond_memory) instead of allocated for; the
    # row counts 8 bytes per t, mode, vector entry and the launcher's 2 integer columns per agent, plus
    # 64 bytes per agent for its missing-sample entry. Here 1 agent: y, xi_hat, v, u, x of length 1 each.
    from consensus_core.simulation import memory

    row = 8 * 2 + 8 * (5 + 2) + 64                                # 136 bytes per sample
    monkeypatch.setattr(memory, "available_bytes", lambda: 2 * row * 100)   # half of it: 100 rows, k <= 99
    store = consensus_typestore()
    topic = f"{NS}/a/state"
    bag = tmp_path / "bounded"
    with BagRecorder(bag) as rec:
        rec.add_topic(topic, AGENT_STATE)
        for n, k in enumerate([0, 1, 2, 99, 100, 10**12]):
            rec.write_message(topic, 1000 + n, agent_state_message(
                store, agent_id=0, name="a", sample=k, t=1.0, xi_hat=[k], y=[k], v=[0], u=[0], x=[0]))
    run = read_run(bag)
    assert run.rejected == {topic: {"beyond_memory": 2}}          # 100 and 10^12
    np.testing.assert_array_equal(run.trajectory.meta["sample"], [0, 1, 2, 99])
    assert run.comm[0].missing_samples == tuple(range(3, 99))
    # nothing left: one named error that says why (no traceback, no allocation)
    lone = tmp_path / "lone"
    with BagRecorder(lone) as rec:
        rec.add_topic(topic, AGENT_STATE)
        rec.write_message(topic, 1, agent_state_message(store, agent_id=0, name="a", sample=10**12, t=1.0,
                                                         xi_hat=[0], y=[0], v=[0], u=[0], x=[0]))
    with pytest.raises(BagError, match=r"no AgentState of the recorded run is left.*'beyond_memory': 1.*k < 100 fits"):
        read_run(lone)


# ------------------------------------------------------------------ interruption inside the process


class _Boom(RuntimeError):
    pass


@pytest.mark.parametrize("storage", STORAGES)
@pytest.mark.parametrize("exc_type", [_Boom, KeyboardInterrupt])
def test_bag_survives_exception_inside_recorder(tmp_path, storage, exc_type):
    store = consensus_typestore()
    stream, data = _synthetic(store)
    bag = tmp_path / "interrupted"
    cut = 40 * 3 + 3  # the experiment, topology and agent messages up to about sample 38
    with pytest.raises(exc_type):
        with BagRecorder(bag, storage=storage) as rec:
            for topic in dict.fromkeys(s[0] for s in stream):
                rec.add_topic(topic, next(s[1] for s in stream if s[0] == topic))
            for topic, _, ts, msg in stream[:cut]:
                rec.write_message(topic, ts, msg)
            raise exc_type()
    assert (bag / "metadata.yaml").is_file()
    assert not needs_recovery(bag)
    run = read_run(bag)
    assert sum(run.topic_counts.values()) == cut
    n_rows = run.trajectory.num_samples
    np.testing.assert_array_equal(run.trajectory.y[: n_rows - 1], data["y"][: n_rows - 1])


def test_sigint_during_close_is_deferred_until_close_is_done():
    # Python-level SIGINT handler: a Ctrl-C inside the block is held back, then raised after it.
    reached_end = False
    with pytest.raises(KeyboardInterrupt):
        with _sigint_deferred():
            signal.raise_signal(signal.SIGINT)
            reached_end = True
    assert reached_end
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_sqlite3_bag_is_left_in_rollback_journal_mode(tmp_path):
    import sqlite3

    bag = tmp_path / "db"
    with BagRecorder(bag, storage="sqlite3", flush_every=2) as rec:
        rec.add_topic(f"{NS}/a/state", AGENT_STATE)
        for k in range(5):
            rec.write_message(f"{NS}/a/state", k + 1, agent_state_message(
                consensus_typestore(), agent_id=0, name="a", sample=k, t=k, xi_hat=[0], y=[k], v=[0], u=[0], x=[0]))
    files = sorted(p.name for p in bag.iterdir())
    assert files == ["db.db3", "metadata.yaml"]  # no -wal / -shm left behind
    conn = sqlite3.connect(bag / "db.db3")
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "delete"
    conn.close()
    assert read_run(bag).trajectory.num_samples == 5


# ------------------------------------------------------------------ SIGKILL


def _kill_child(path: str, storage: str, flush_every, n_signal: int, conn) -> None:
    """Record AgentState messages forever; tell the parent after n_signal of them."""
    with BagRecorder(path, storage=storage, flush_every=flush_every, flush_interval_s=None) as rec:
        topic = "/consensus/a/state"
        rec.add_topic(topic, AGENT_STATE)
        k = 0
        while True:
            msg = agent_state_message(rec.typestore, agent_id=0, name="a", sample=k, t=k / 100,
                                      xi_hat=[k, -k], y=[float(k)], v=[0.0], u=[0.0], x=[k, 2.0 * k])
            rec.write_message(topic, START_NS + k, msg)
            k += 1
            if k == n_signal:
                conn.send(k)


def _record_and_kill(bag: Path, storage: str, flush_every, n_signal: int) -> None:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_kill_child, args=(str(bag), storage, flush_every, n_signal, child), daemon=True)
    proc.start()
    try:
        assert parent.poll(120), "child did not report in time"
        assert parent.recv() == n_signal
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.join(60)
    assert proc.exitcode == -signal.SIGKILL


@pytest.mark.parametrize("storage", STORAGES)
def test_sigkill_with_periodic_flush_is_recoverable(tmp_path, storage):
    bag = tmp_path / "killed"
    _record_and_kill(bag, storage, flush_every=100, n_signal=550)
    # Documented: no metadata.yaml after SIGKILL; read_run says so and points to recover_bag.
    assert not (bag / "metadata.yaml").exists() and needs_recovery(bag)
    with pytest.raises(BagError, match="recover_bag"):
        read_run(bag)
    report = recover_bag(bag)
    assert report.output == tmp_path / "killed-recovered"
    # Every message up to the last flush before the 550th survives: at least 500.
    assert report.message_count >= 500
    assert report.message_count % 100 == 0  # only whole flush batches reach the disk
    run = read_run(report.output)
    m = report.message_count
    np.testing.assert_array_equal(run.trajectory.meta["sample"], np.arange(m))
    np.testing.assert_array_equal(run.trajectory.y[:, 0, 0], np.arange(m, dtype=float))
    np.testing.assert_array_equal(run.trajectory.x[0][:, 1], 2.0 * np.arange(m))


@pytest.mark.parametrize("storage", STORAGES)
def test_sigkill_without_flush_loses_everything(tmp_path, storage):
    # Plain rosbags behaviour (documented in consensus_core.bag.writer): MCAP keeps < 1 MiB chunks in
    # memory, sqlite3 keeps one uncommitted transaction; 550 small messages leave nothing readable.
    bag = tmp_path / "killed"
    _record_and_kill(bag, storage, flush_every=None, n_signal=550)
    assert not (bag / "metadata.yaml").exists()
    if storage == "mcap":
        assert (bag / "killed.mcap").stat().st_size == 0
    with pytest.raises(BagError, match="nothing"):
        recover_bag(bag)


def test_mcap_truncated_anywhere_recovers_whole_chunks(tmp_path):
    # A file cut at any byte (a kill in the middle of a write) yields exactly the messages of the
    # complete chunks before the cut, as a prefix of the recording.
    store = consensus_typestore()
    full = tmp_path / "full"
    with BagRecorder(full, flush_every=10, flush_interval_s=None) as rec:
        rec.add_topic(f"{NS}/a/state", AGENT_STATE)
        for k in range(95):
            rec.write_message(f"{NS}/a/state", START_NS + k, agent_state_message(
                store, agent_id=0, name="a", sample=k, t=k / 100, xi_hat=[k], y=[float(k)], v=[0], u=[0], x=[k]))
    blob = (full / "full.mcap").read_bytes()
    counts = []
    for cut in np.linspace(100, len(blob) - 1, 23).astype(int):
        d = tmp_path / f"cut{cut}"
        d.mkdir()
        (d / f"cut{cut}.mcap").write_bytes(blob[:cut])
        try:
            report = recover_bag(d)
        except BagError:
            counts.append(0)
            continue
        run = read_run(report.output)
        m = report.message_count
        assert m % 10 == 0 or m == 95
        np.testing.assert_array_equal(run.trajectory.y[:, 0, 0], np.arange(m, dtype=float))
        counts.append(m)
    assert counts == sorted(counts) and counts[-1] >= 90  # monotone in the cut; the end keeps all chunks


def test_recover_refuses_complete_bag_and_existing_output(tmp_path):
    store = consensus_typestore()
    stream, _ = _synthetic(store)
    _record(tmp_path / "ok", "mcap", stream)
    with pytest.raises(BagError, match="nothing to recover"):
        recover_bag(tmp_path / "ok")


def _closed_mcap_bag(tmp_path: Path, name: str, n: int = 95) -> Path:
    """A closed MCAP bag (metadata.yaml, sidecar) of agent a's samples 0..n-1 in chunks of 10 messages."""
    store = consensus_typestore()
    bag = tmp_path / name
    with BagRecorder(bag, flush_every=10, flush_interval_s=None) as rec:
        rec.add_topic(f"{NS}/a/state", AGENT_STATE)
        for k in range(n):
            rec.write_message(f"{NS}/a/state", START_NS + k, agent_state_message(
                store, agent_id=0, name="a", sample=k, t=k / 100, xi_hat=[k], y=[float(k)], v=[0], u=[0], x=[k]))
    write_sidecar(bag, "name: cut\nagents:\n- name: a\n", "{}\n", name="cut")
    return bag


def test_truncated_mcap_with_metadata_is_named_and_recoverable(tmp_path):
    # A closed bag whose MCAP file was cut short afterwards (interrupted copy, full disk) keeps its
    # metadata.yaml; rosbags then only says "File end magic is invalid". The reader says truncated and
    # names the recovery command; recover_bag salvages the complete chunks (a prefix), the source untouched.
    full = _closed_mcap_bag(tmp_path, "full")
    blob = (full / "full.mcap").read_bytes()
    assert not needs_recovery(full)
    with pytest.raises(BagError, match="nothing to recover"):
        recover_bag(full)
    recovered = {}
    for cut in (0, 7, 8, 100, len(blob) // 3, len(blob) // 2, len(blob) - 8, len(blob) - 1):
        bag = tmp_path / f"cut{cut}"
        shutil.copytree(full, bag)
        (bag / "full.mcap").write_bytes(blob[:cut])
        with pytest.raises(BagError) as info:
            read_run(bag)
        text = str(info.value)
        assert "File end magic" not in text and f"{bag / 'full.mcap'}: the MCAP file is truncated ({cut} bytes" in text
        assert f"python scripts/analyse.py {bag} --recover" in text, text
        assert needs_recovery(bag)
        before = {p.name: p.read_bytes() for p in bag.iterdir()}
        try:
            report = recover_bag(bag)
        except BagError as exc:                 # cut before the first complete chunk: nothing there
            assert "nothing to recover" in str(exc) and cut < len(blob) // 3, (cut, exc)
            recovered[cut] = 0
        else:
            run = read_run(report.output)
            m = report.message_count
            np.testing.assert_array_equal(run.trajectory.y[:, 0, 0], np.arange(m, dtype=float))
            assert run.experiment["source"] == "sidecar"             # experiment.yaml copied along
            recovered[cut] = m
        assert {p.name: p.read_bytes() for p in bag.iterdir()} == before
    # only the cuts inside the summary keep all 95; a third of the file holds whole chunks of 10
    assert recovered[len(blob) - 1] == recovered[len(blob) - 8] == 95
    assert recovered[0] == recovered[7] == recovered[8] == recovered[100] == 0
    assert 0 < recovered[len(blob) // 3] <= recovered[len(blob) // 2] < 95
    assert all(m % 10 == 0 or m == 95 for m in recovered.values())
    # the file given directly: the same diagnosis, and the recovery takes its directory
    with pytest.raises(BagError, match=r"truncated .* --recover .*takes the bag directory"):
        read_run(tmp_path / "cut100" / "full.mcap")


@pytest.mark.parametrize("storage", STORAGES)
def test_recover_on_a_full_disk_is_a_named_error_and_leaves_the_source(tmp_path, monkeypatch, storage):
    # The write of the recovered bag fails as on a full disk (ENOSPC from the storage writer): one
    # WriteError naming the output, the reason and the way out; no partial output; the source unchanged.
    import errno

    from consensus_core.bag import recover as recover_mod
    from consensus_core.errors import WriteError

    bag = tmp_path / "killed"
    _record_and_kill(bag, storage, flush_every=100, n_signal=250)
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    calls = []

    def full(self, conn, ts, data):
        calls.append(ts)
        if len(calls) > 50:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(recover_mod.JazzyWriter, "write", full)
    with pytest.raises(WriteError) as info:
        recover_bag(bag)
    text = str(info.value)
    out = tmp_path / "killed-recovered"
    assert text.startswith(f"{out}: cannot write the recovered bag: No space left on device; free about ")
    assert f"--recover-to DIR" in text and f"{bag} is unchanged" in text
    assert isinstance(info.value, OSError) and isinstance(info.value, ConsensusError)
    assert len(calls) == 51 and not out.exists()
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before
    monkeypatch.undo()
    assert recover_bag(bag).message_count >= 200          # the same bag, once there is room


# ------------------------------------------------------------------ reader errors


def test_missing_agent_topics_are_named(tmp_path):
    store = consensus_typestore()
    stream, _ = _synthetic(store)
    # Bag 1: no agent topic at all (topology + experiment only).
    bag = tmp_path / "no_agents"
    _record(bag, "mcap", [s for s in stream if s[1] != AGENT_STATE])
    with pytest.raises(BagError) as info:
        read_run(bag)
    text = str(info.value)
    assert str(bag) in text
    for name in NAMES:
        assert f"{NS}/{name}/state" in text
    # Bag 2: charlie's topic is missing; the recorded config lists three agents.
    bag2 = tmp_path / "no_charlie"
    _record(bag2, "sqlite3", [s for s in stream if "charlie" not in s[0]])
    with pytest.raises(BagError) as info:
        read_run(bag2)
    assert str(bag2) in str(info.value) and f"{NS}/charlie/state" in str(info.value)
    assert f"{NS}/alpha/state" not in str(info.value).split("topics in the bag")[0]
    # Wrong namespace: nothing under it.
    with pytest.raises(BagError, match=r"/other/charlie/state"):
        read_run(tmp_path / "no_charlie", namespace="/other")


def test_missing_agent_topics_without_experiment(tmp_path):
    store = consensus_typestore()
    stream, _ = _synthetic(store)
    bag = tmp_path / "bare"
    with BagRecorder(bag) as rec:
        rec.add_topic(f"{NS}/topology", TOPOLOGY)
        rec.write_message(f"{NS}/topology", 1, next(s[3] for s in stream if s[1] == TOPOLOGY))
    with pytest.raises(BagError, match=r"missing agent state topics \['/consensus/<agent>/state'\]"):
        read_run(bag)


def test_nonexistent_and_corrupt_paths(tmp_path):
    with pytest.raises(BagError, match="does not exist"):
        read_run(tmp_path / "nope")
    # Directory without metadata.yaml and without storage file.
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="no metadata.yaml"):
        read_run(tmp_path / "empty")
    # Garbage metadata.yaml.
    (tmp_path / "garbage").mkdir()
    (tmp_path / "garbage" / "metadata.yaml").write_text("::: not yaml [")
    with pytest.raises(BagError, match="cannot open bag"):
        read_run(tmp_path / "garbage")
    # A proper metadata.yaml whose storage file is overwritten with junk.
    store = consensus_typestore()
    stream, _ = _synthetic(store)
    for storage, suffix in (("mcap", ".mcap"), ("sqlite3", ".db3")):
        bag = tmp_path / f"junk_{storage}"
        _record(bag, storage, stream)
        (bag / f"junk_{storage}{suffix}").write_bytes(os.urandom(4096))
        with pytest.raises(BagError) as info:
            read_run(bag)
        assert str(bag) in str(info.value)
    # A single junk file given directly.
    junk = tmp_path / "x.mcap"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(BagError):
        read_run(junk)
    err = BagError("x")
    assert isinstance(err, ConsensusError) and isinstance(err, ValueError)


def test_wrong_type_on_our_topic(tmp_path):
    store = consensus_typestore()
    stream, _ = _synthetic(store)
    bag = tmp_path / "wrongtype"
    with BagRecorder(bag) as rec:
        rec.add_topic(f"{NS}/topology", "std_msgs/msg/String")
        rec.write_message(f"{NS}/topology", 1, store.types["std_msgs/msg/String"](data="hi"))
        rec.add_topic(f"{NS}/alpha/state", AGENT_STATE)
        rec.write_message(f"{NS}/alpha/state", 2, next(s[3] for s in stream if s[1] == AGENT_STATE))
    with pytest.raises(BagError, match="expected type consensus_interfaces/msg/Topology, found std_msgs/msg/String"):
        read_run(bag)


# ------------------------------------------------------------------ recorder API and sidecar


def test_recorder_api_errors(tmp_path):
    bag = tmp_path / "api"
    rec = BagRecorder(bag)
    with pytest.raises(BagError, match="not opened"):
        rec.write_raw("/x", 0, b"")
    with rec:
        with pytest.raises(BagError, match="was not added"):
            rec.write_raw("/x", 0, b"")
        with pytest.raises(BagError, match="not in the typestore"):
            rec.add_topic("/y", "nope_msgs/msg/Nope")
        rec.add_topic("/z", AGENT_STATE)
        with pytest.raises(BagError, match="already added"):
            rec.add_topic("/z", AGENT_STATE)
    with pytest.raises(BagError, match="closed"):
        rec.write_raw("/z", 0, b"")
    rec.close()  # idempotent
    with pytest.raises(BagError, match="exists already"):
        BagRecorder(bag).open()
    with pytest.raises(BagError, match="storage"):
        BagRecorder(tmp_path / "s", storage="rosbag1")
    with pytest.raises(BagError, match="flush_every"):
        BagRecorder(tmp_path / "s", flush_every=0)


def test_sidecar_round_trip_verbatim(tmp_path):
    cfg = "name: x  \nagents:\n  - name: ä\n\n# comment\n"
    design = "single line"
    write_sidecar(tmp_path, cfg, design, name="x")
    assert read_sidecar(tmp_path) == Sidecar("x", cfg, design)
    assert read_sidecar(tmp_path / "missing") is None
    (tmp_path / SIDECAR_NAME).write_text("format: other/9\n")
    with pytest.raises(BagError, match="expected format"):
        read_sidecar(tmp_path)
    with pytest.raises(BagError, match="existing bag directory"):
        write_sidecar(tmp_path / "nodir", cfg, design)


def test_sidecar_is_used_when_experiment_topic_absent(tmp_path):
    store = consensus_typestore()
    stream, _ = _synthetic(store)
    bag = tmp_path / "side"
    _record(bag, "mcap", [s for s in stream if s[1] != EXPERIMENT])
    run = read_run(bag)
    assert run.experiment["source"] == "sidecar" and run.experiment["config_yaml"] == CONFIG_YAML


def test_message_definitions_are_the_source_files():
    texts = message_definitions()
    assert set(texts) == {AGENT_STATE, TOPOLOGY, EXPERIMENT, AGENT_EXCHANGE, AGENT_PROGRESS}
    assert "float64[] neighbor_age" in texts[AGENT_STATE]


def test_progress_bar_goes_to_stderr(tmp_path, capsys):
    store = consensus_typestore()
    stream, _ = _synthetic(store)
    _record(tmp_path / "p", "mcap", stream)
    read_run(tmp_path / "p", progress=True)
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "100%" in captured.err and f"{len(stream) - 1}/{len(stream) - 1} msgs" in captured.err


def _unused():  # keep linters quiet about shutil in environments without SIGKILL tests
    return shutil
