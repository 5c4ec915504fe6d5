"""Tests of consensus_agent.recorder_node, scripts/record.py, scripts/analyse.py and consensus_core.analysis.bag_report.

1. Wire helpers against rosbags (an independent CDR implementation): the (agent_id, sample) prefix
   parser, the QoS conversion for metadata.yaml.
2. The node in process, config mode: the reference trajectory of a short run is published as
   AgentState BEFORE the recorder exists (transient local: a late recorder must still get the whole
   history); the bag read back equals the reference exactly, every stored message is byte-identical
   to rosbags' serialization of its decoded value (no padding garbage), the bag carries the
   experiment (message + sidecar), the completion flag is set, metadata.yaml has rosbag2 Jazzy's
   version-9 fields and the MCAP schemas are 'ros2msg' (what Foxglove reads).
3. The node in process, topics mode: types from the graph, QoS adapted to the publishers, a topic
   that never appears makes it fail after discovery_timeout.
4. Subprocesses: bad input gives one line and exit 2; scripts/record.py stopped by SIGINT or SIGTERM
   closes a complete bag and exits 0.
5. scripts/analyse.py on a bag exported from the reference: report.json equals analyse_run, figures.
6. The round trip of the brief: scripts/launch.py --record on the paper example (T = 2 s, one run shared
   by three tests): the bag equals the centralised reference to 1e-9 and its metrics equal those of the
   reference; the launcher's summary and trajectory.npz equal the reference too; the recorder is
   started first and stopped last, with every sample.

Every wait is a condition with a deadline (generous: a loaded 2-core machine); no timing is asserted.
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from consensus_core import wire
from consensus_agent import qos  # noqa: E402
from consensus_agent.recorder_node import (  # noqa: E402
    COMPLETE_MARKER,
    FLUSH_MARKER,
    RecorderNode,
    open_bag,
    to_bag_qos,
)
from consensus_core.analysis.run_report import analyse_run  # noqa: E402
from consensus_core.bag import (  # noqa: E402
    Sidecar,
    TopologySegment,
    consensus_typestore,
    read_run,
    read_sidecar,
    write_trajectory_bag,
)
from consensus_core.config import load_experiment  # noqa: E402
from consensus_core.errors import ConfigError  # noqa: E402
from consensus_core.wire import AGENT_STATE  # noqa: E402

from messages import agent_state_message  # noqa: E402 (tests/)
from sidebyside import run_side_by_side  # noqa: E402 (tests/)
from consensus_core.design.network_design import design_network  # noqa: E402
from consensus_core.simulation.reference import simulate_reference  # noqa: E402


ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper_fixed.yaml"
LAUNCH = ROOT / "scripts" / "launch.py"
RECORD = ROOT / "scripts" / "record.py"
ANALYSE = ROOT / "scripts" / "analyse.py"
# Deadlines bound waits on a loaded 2-core machine; they are never expectations.
DEADLINE = 60.0




def spin_until(executor, predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        executor.spin_once(timeout_sec=0.05)


@pytest.fixture
def domain():
    """A ROS_DOMAIN_ID no concurrent test uses (held for the test)."""
    domain_coordinator = pytest.importorskip("domain_coordinator")
    with domain_coordinator.domain_id() as did:
        yield did


@pytest.fixture
def ctx(domain):
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    yield context
    rclpy.try_shutdown(context=context)


def _small_config(tmp_path: Path, T: float, namespace: str = "/consensus") -> Path:
    cfg = load_experiment(PAPER, overrides={"simulation": {"T": T}, "runtime": {"namespace": namespace}})
    path = tmp_path / "config.yaml"
    path.write_text(cfg.to_yaml())
    return path


# ------------------------------------------------------------------------------------------------
# 1. wire helpers
# ------------------------------------------------------------------------------------------------
def test_bag_qos_of_our_profiles():
    q = to_bag_qos(qos.state_qos(1000))
    assert (q.history.name, q.depth, q.reliability.name, q.durability.name) == (
        "KEEP_LAST", 1000, "RELIABLE", "TRANSIENT_LOCAL")
    q = to_bag_qos(QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE))
    assert (q.depth, q.reliability.name, q.durability.name) == (5, "BEST_EFFORT", "VOLATILE")


# ------------------------------------------------------------------------------------------------
# 2. in process, config mode
# ------------------------------------------------------------------------------------------------
def _state_msg(cls, traj, r: int, i: int, adjacency: np.ndarray):
    m = cls()
    t = float(traj.t[r])
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(round(t * 1e9), 1_000_000_000)
    m.header.frame_id = traj.agent_names[i]
    m.agent_id = i
    m.sample = r
    m.t = t
    m.xi_hat = traj.xi_hat[r, i].tolist()
    m.y = traj.y[r, i].tolist()
    m.v = traj.v[r, i].tolist()
    m.u = traj.u[i][r].tolist()
    m.x = traj.x[i][r].tolist()
    m.phi = traj.phi[i][r].tolist()
    nbrs = np.flatnonzero(adjacency[i] > 0)
    m.neighbor_ids = [int(j) for j in nbrs]
    m.neighbor_age = [0.0] * len(nbrs)
    return m


def _metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def _mcap_schemas(path: Path) -> dict[str, str]:
    """Schema name -> encoding, from the MCAP records (the layout of the MCAP spec; op 0x03 = Schema)."""
    import struct
    data = path.read_bytes()
    assert data[:8] == b"\x89MCAP0\r\n" and data[-8:] == b"\x89MCAP0\r\n"  # header and footer magic
    out, pos = {}, 8
    while pos + 9 <= len(data) - 8:
        op, n = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        body = data[pos + 9: pos + 9 + n]
        if op == 0x03:
            ln = struct.unpack_from("<I", body, 2)[0]
            name = body[6: 6 + ln].decode()
            le = struct.unpack_from("<I", body, 6 + ln)[0]
            out[name] = body[10 + ln: 10 + ln + le].decode()
        pos += 9 + n
    return out


@pytest.mark.timeout(180)
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_inprocess_config_mode_round_trip(tmp_path, ctx, storage):
    from consensus_interfaces.msg import AgentState, Experiment, Topology

    config = _small_config(tmp_path, T=0.05, namespace="/rec_test")   # K = 5
    cfg = load_experiment(config)
    design = design_network(cfg)
    ref = simulate_reference(design)
    K = cfg.simulation.num_samples
    assert K == 5
    ns = "/rec_test"
    adjacency = design.adjacencies[0]

    # The run happens first: every message is published before the recorder exists.
    pub_node = rclpy.create_node("fake_run", context=ctx)
    pubs = [pub_node.create_publisher(AgentState, wire.resolve(ns, wire.state_topic(a.name)), qos.state_qos(cfg.runtime.qos_depth))
            for a in cfg.agents]
    topo_pub = pub_node.create_publisher(Topology, wire.resolve(ns, wire.TOPOLOGY_TOPIC), qos.topology_qos())
    exp_pub = pub_node.create_publisher(Experiment, wire.resolve(ns, wire.EXPERIMENT_TOPIC), qos.experiment_qos())
    topo = Topology(segment=0, mode=0, graph_name=design.graph_names[0], num_agents=design.N,
                    adjacency=adjacency.ravel().tolist(), valid_from=0.0, valid_until=math.inf)
    topo_pub.publish(topo)
    exp_pub.publish(Experiment(name=cfg.name, config_yaml=cfg.to_yaml(), design_yaml=design.to_yaml()))
    for r in range(K + 1):
        for i, p in enumerate(pubs):
            p.publish(_state_msg(AgentState, ref, r, i, adjacency))

    bag_path = tmp_path / "bag"
    node = RecorderNode(context=ctx, parameter_overrides=[
        Parameter("output", value=str(bag_path)), Parameter("config", value=str(config)),
        Parameter("storage", value=storage), Parameter("flush_every", value=7)])
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(pub_node)
    executor.add_node(node)
    try:
        with open_bag(node.settings) as bag:
            node.start(bag)
            # transient local: the history published before the recorder joined arrives; every
            # recorded topic has a publisher, so the recorder also announces its readiness
            spin_until(executor, lambda: node.complete and node.message_counts.get(f"{ns}/experiment", 0) >= 2
                       and node.ready, DEADLINE, "the recorder to receive the whole run and be ready")
            node.drain(executor, timeout=1.0)
            node.stop()
        assert not bag.is_open
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        pub_node.destroy_node()

    assert node.samples_recorded() == {a.name: K + 1 for a in cfg.agents}
    assert node.missing_samples() == {} and node.left_out == {}

    run = read_run(bag_path, namespace=ns)
    tr = run.trajectory
    # published floats travel as IEEE doubles: the bag holds exactly the reference
    np.testing.assert_array_equal(tr.t, ref.t)
    for field in ("y", "xi_hat", "v"):
        np.testing.assert_array_equal(getattr(tr, field), getattr(ref, field))
    for i in range(design.N):
        for field in ("x", "u", "phi"):
            np.testing.assert_array_equal(getattr(tr, field)[i], getattr(ref, field)[i])
    assert tr.meta["lenient_decodes"] == 0
    assert run.topology[0].graph_name == design.graph_names[0]
    assert run.experiment["source"] == "topic" and run.experiment["design"]["r"] == design.r
    # the recorder's own Experiment (written at start) + the published one
    assert run.topic_counts[f"{ns}/experiment"] == 2
    side = read_sidecar(bag_path)
    assert side is not None and side.name == cfg.name and side.design_yaml == design.to_yaml()

    # every stored message is byte-identical to rosbags' serialization of its decoded value
    from rosbags.highlevel import AnyReader
    with AnyReader([bag_path]) as reader:
        n = 0
        for conn, _, raw in reader.messages():
            again = reader.typestore.serialize_cdr(reader.deserialize(raw, conn.msgtype), conn.msgtype)
            assert bytes(again) == bytes(raw), conn.topic
            n += 1
    assert n == design.N * (K + 1) + 1 + 2

    md = _metadata(bag_path)
    # the keys rosbag2 Jazzy's metadata decoder reads for version 9 (rosbag2_storage/yaml.hpp)
    assert md["version"] == 9
    assert {"storage_identifier", "duration", "starting_time", "message_count", "topics_with_message_count",
            "compression_format", "compression_mode", "relative_file_paths", "files", "custom_data",
            "ros_distro"} <= set(md)
    assert md["storage_identifier"] == storage and md["message_count"] == n
    for t in md["topics_with_message_count"]:
        tm = t["topic_metadata"]
        assert {"name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash"} <= set(tm)
        assert tm["serialization_format"] == "cdr" and tm["type_description_hash"].startswith("RIHS01_")
        assert isinstance(tm["offered_qos_profiles"], list) and tm["offered_qos_profiles"][0]["reliability"] == "reliable"
        assert tm["offered_qos_profiles"][0]["durability"] == "transient_local"
    if storage == "mcap":
        schemas = _mcap_schemas(bag_path / "bag.mcap")
        # the diagnostics topic is declared up front too (here nobody publishes on it)
        assert schemas == {"consensus_interfaces/msg/AgentState": "ros2msg",
                           "consensus_interfaces/msg/Topology": "ros2msg",
                           "consensus_interfaces/msg/Experiment": "ros2msg",
                           "diagnostic_msgs/msg/DiagnosticArray": "ros2msg"}


@pytest.mark.timeout(180)
def test_clock_topic_is_simulation_time_at_each_new_sample(tmp_path, ctx):
    # -p clock:=true: /clock (rosgraph_msgs/Clock) = t_k = k h, once per new sample, at the bag time of that
    # sample's first state, so a replay with use_sim_time has clock == the AgentState header stamps
    from consensus_interfaces.msg import AgentState

    config = _small_config(tmp_path, T=0.05, namespace="/rec_clock")   # samples 0..5
    cfg = load_experiment(config)
    design = design_network(cfg)
    ref = simulate_reference(design)
    last = cfg.simulation.num_samples
    ns = "/rec_clock"
    pub_node = rclpy.create_node("fake_run", context=ctx)
    pubs = [pub_node.create_publisher(AgentState, wire.resolve(ns, wire.state_topic(a.name)),
                                      qos.state_qos(cfg.runtime.qos_depth)) for a in cfg.agents]
    for r in range(last + 1):
        for i, pub in enumerate(pubs):
            pub.publish(_state_msg(AgentState, ref, r, i, design.adjacencies[0]))
    bag_path = tmp_path / "bag"
    node = RecorderNode(context=ctx, parameter_overrides=[
        Parameter("output", value=str(bag_path)), Parameter("config", value=str(config)), Parameter("clock", value=True)])
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(pub_node)
    executor.add_node(node)
    try:
        with open_bag(node.settings) as bag:
            node.start(bag)
            spin_until(executor, lambda: node.complete, DEADLINE, "the whole run")
            node.stop()
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        pub_node.destroy_node()
    from rosbags.highlevel import AnyReader
    clock, first_state = [], {}
    with AnyReader([bag_path]) as reader:
        for conn, ts, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/clock":
                clock.append((ts, msg.clock.sec * 1_000_000_000 + msg.clock.nanosec))
            else:
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                first_state.setdefault(stamp, ts)
    assert [c for _, c in clock] == [round(k * cfg.simulation.h * 1e9) for k in range(last + 1)]
    # each clock tick carries the bag time of the first state stamped with it
    assert [ts for ts, _ in clock] == [first_state[c] for _, c in clock]
    # without config there is no sample period: a one-line error names the parameter
    with pytest.raises(ConfigError, match="clock"):
        RecorderNode(context=ctx, parameter_overrides=[Parameter("output", value=str(tmp_path / "b2")),
                                                       Parameter("topics", value=["/x"]), Parameter("clock", value=True)])


# ------------------------------------------------------------------------------------------------
# 3. in process, topics mode
# ------------------------------------------------------------------------------------------------
@pytest.mark.timeout(180)
def test_inprocess_topics_mode_discovers_types_and_qos(tmp_path, ctx):
    from std_msgs.msg import String

    from consensus_interfaces.msg import Topology

    pub_node = rclpy.create_node("talker", context=ctx)
    chatter = pub_node.create_publisher(String, "/rec_topics/chatter",
                                        QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    topo_pub = pub_node.create_publisher(Topology, "/rec_topics/topology", qos.topology_qos())
    topo_pub.publish(Topology(segment=0, num_agents=1, adjacency=[0.0], valid_until=math.inf))

    bag_path = tmp_path / "bag"
    # 'topology' is relative: resolved under the node's namespace
    node = RecorderNode(namespace="/rec_topics", context=ctx, parameter_overrides=[
        Parameter("output", value=str(bag_path)), Parameter("topics", value=["/rec_topics/chatter", "topology"])])
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(pub_node)
    executor.add_node(node)
    try:
        with open_bag(node.settings) as bag:
            node.start(bag)
            spin_until(executor, lambda: not node._pending, DEADLINE, "both topics to be discovered")
            # volatile best-effort: only what is published after the match can arrive
            spin_until(executor, lambda: chatter.get_subscription_count() >= 1, DEADLINE, "the match")
            sent = 0

            def more():
                nonlocal sent
                chatter.publish(String(data=f"hello {sent}"))
                sent += 1
                return node.message_counts.get("/rec_topics/chatter", 0) >= 5

            spin_until(executor, more, DEADLINE, "5 chatter messages recorded")
            spin_until(executor, lambda: node.message_counts.get("/rec_topics/topology", 0) >= 1, DEADLINE,
                       "the latched topology message")
            node.stop()
        assert node.failure is None
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        pub_node.destroy_node()

    md = {t["topic_metadata"]["name"]: t for t in _metadata(bag_path)["topics_with_message_count"]}
    assert md["/rec_topics/chatter"]["topic_metadata"]["type"] == "std_msgs/msg/String"
    assert md["/rec_topics/chatter"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert md["/rec_topics/topology"]["topic_metadata"]["type"] == "consensus_interfaces/msg/Topology"
    assert md["/rec_topics/topology"]["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    from rosbags.highlevel import AnyReader
    with AnyReader([bag_path]) as reader:
        texts = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()
                 if c.topic == "/rec_topics/chatter"]
    assert len(texts) >= 5 and all(t.startswith("hello ") for t in texts)


@pytest.mark.timeout(120)
def test_topic_that_never_appears_fails_after_the_deadline(tmp_path, ctx):
    bag_path = tmp_path / "bag"
    node = RecorderNode(context=ctx, parameter_overrides=[
        Parameter("output", value=str(bag_path)), Parameter("topics", value=["/rec_never/there"]),
        Parameter("discovery_timeout", value=0.5)])
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        with open_bag(node.settings) as bag:
            node.start(bag)
            spin_until(executor, lambda: node.failure is not None, DEADLINE, "the discovery deadline")
            node.stop()
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
    assert "/rec_never/there" in node.failure and "discovery_timeout 0.5 s" in node.failure
    assert (bag_path / "metadata.yaml").is_file()  # still a complete (empty) bag


# ------------------------------------------------------------------------------------------------
# 4. subprocesses
# ------------------------------------------------------------------------------------------------
def _recorder_argv(*params: str) -> list[str]:
    args = [sys.executable, "-m", "consensus_agent.recorder_node", "--ros-args"]
    for p in params:
        args += ["-p", p]
    return args


@pytest.mark.timeout(240)
def test_bad_input_is_one_line_and_exit_2(tmp_path):
    bad_cfg = tmp_path / "bad.yaml"
    bad_cfg.write_text(PAPER.read_text().replace("mu: 1.0", "mu: -1.0"))
    (tmp_path / "exists").mkdir()
    cases = [
        ((f"output:={tmp_path / 'exists'}", f"config:={PAPER}"), "exists already"),
        ((f"output:={tmp_path / 'b1'}", "storage:=zip", f"config:={PAPER}"), "expected one of ['mcap', 'sqlite3']"),
        ((f"output:={tmp_path / 'b2'}", f"config:={tmp_path / 'missing.yaml'}"), "missing.yaml"),
        ((f"output:={tmp_path / 'b3'}", f"config:={bad_cfg}"), "mu"),
        ((f"output:={tmp_path / 'b4'}",), "nothing to record"),
        ((f"config:={PAPER}",), "parameter 'output' is required"),
        ((f"output:={tmp_path / 'b5'}", "topics:=/a", "flush_every:=-1"), "flush_every"),
    ]
    record_py = [sys.executable, str(RECORD), "--output", str(tmp_path / "b6")]
    *results, r_record = run_side_by_side([*(_recorder_argv(*params) for params, _ in cases), record_py])
    for (params, expected), r in zip(cases, results):
        assert r.returncode == 2, (params, r.stdout, r.stderr)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("recorder: error: "), (params, r.stderr)
        assert expected in lines[0], (params, lines[0])
        assert "Traceback" not in r.stdout + r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml", "exists"]  # no bag was created

    assert r_record.returncode == 2 and "--config FILE and/or --topics" in r_record.stderr


@pytest.mark.timeout(240)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_record_script_stops_cleanly_on_signal(tmp_path, ctx, domain, sig):
    """scripts/record.py (topics mode) against a publisher here: the signal closes a complete bag."""
    from consensus_interfaces.msg import AgentState

    pub_node = rclpy.create_node("rec_script_pub", context=ctx)
    pub = pub_node.create_publisher(AgentState, "/rec_script/agent1/state", qos.state_qos(1000))
    n = 50
    for k in range(n):   # before the recorder exists: it gets them as transient-local history
        pub.publish(AgentState(agent_id=0, sample=k, t=0.01 * k, xi_hat=[float(k)], y=[float(k)], v=[0.0],
                               header=_hdr("agent1")))
    bag_path = tmp_path / "bag"
    log = tmp_path / "record.log"
    with open(log, "w") as fh:
        proc = subprocess.Popen([sys.executable, str(RECORD), "--output", str(bag_path), "--topics",
                                 "/rec_script/agent1/state", "--domain-id", str(domain), "--flush-every", "10"],
                                stdout=fh, stderr=subprocess.STDOUT, text=True)
    try:
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(pub_node)
        spin_until(executor, lambda: _flushed(log) >= n or proc.poll() is not None, DEADLINE,
                   f"the recorder to log {n} messages flushed")
        assert proc.poll() is None, log.read_text()
        proc.send_signal(sig)
        assert proc.wait(timeout=DEADLINE) == 0, log.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        pub_node.destroy_node()
    text = log.read_text()
    assert "bag closed" in text and "/rec_script/agent1/state: 50" in text, text
    run = read_run(bag_path, namespace="/rec_script")
    np.testing.assert_array_equal(run.trajectory.meta["sample"], np.arange(n))
    np.testing.assert_array_equal(run.trajectory.y[:, 0, 0], np.arange(n, dtype=float))


def _hdr(frame: str):
    from std_msgs.msg import Header
    return Header(frame_id=frame)


def _flushed(log: Path) -> int:
    """The largest N of 'recorder: N messages flushed to disk' lines in a log."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return 0
    return max((int(m) for m in re.findall(rf"recorder: (\d+) {FLUSH_MARKER}", text)), default=0)


# ------------------------------------------------------------------------------------------------
# 5. analysis
# ------------------------------------------------------------------------------------------------
def _reference_bag(tmp_path: Path, cfg, name: str = "ref_bag") -> Path:
    design = design_network(cfg)
    ref = simulate_reference(design)
    seg = TopologySegment(index=0, mode=0, valid_from=0.0, valid_until=math.inf,
                          graph_name=design.graph_names[0], adjacency=design.adjacencies[0])
    return write_trajectory_bag(tmp_path / name, ref, segments=[seg],
                                experiment=Sidecar(cfg.name, cfg.to_yaml(), design.to_yaml()))


@pytest.mark.timeout(240)
def test_analyse_script_writes_report_and_figures(tmp_path):
    # the missing-bag case (its own process) runs while the bag is made and analysed
    missing = subprocess.Popen([sys.executable, str(ANALYSE), str(tmp_path / "missing")], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        cfg = load_experiment(PAPER, overrides={"simulation": {"T": 8.0}})
        bag = _reference_bag(tmp_path, cfg)
        out = tmp_path / "analysis"
        r = subprocess.run([sys.executable, str(ANALYSE), str(bag), "--out", str(out), "--eps", "0.05"],
                           capture_output=True, text=True, timeout=200)
        _, missing_err = missing.communicate(timeout=200)
    finally:
        if missing.poll() is None:
            missing.kill()
            missing.wait()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "consensus speed: measured" in r.stdout and "predicted" in r.stdout
    assert "reading ref_bag" in r.stderr and "100%" in r.stderr   # the progress bar
    for stem in ("outputs", "disagreement", "topology"):
        assert (out / f"{stem}.png").stat().st_size > 0 and (out / f"{stem}.svg").stat().st_size > 0
    report = json.loads((out / "report.json").read_text())
    expected = analyse_run(read_run(bag), eps=0.05)
    assert report["fit"]["rate"] == pytest.approx(expected.fit.rate, rel=1e-12)
    assert report["predicted_speed"] == pytest.approx(expected.predicted_speed, rel=1e-12)
    assert report["time_to_band"] == pytest.approx(expected.time_to_band, rel=1e-12)
    assert report["bag"]["storage"] == "mcap" and report["bag"]["num_samples"] == cfg.simulation.num_samples + 1

    assert missing.returncode == 2 and "no such bag" in missing_err and "Traceback" not in missing_err


# ------------------------------------------------------------------------------------------------
# 6. the round trip through the launcher
# ------------------------------------------------------------------------------------------------
# ONE run of scripts/launch.py --record on the paper example (T = 2 s, lockstep, recorder + topology
# manager + 5 agents, one process each), shared by the three tests below (each names what it checks):
# the bag against the reference, the launcher's own record of the run (summary.json, trajectory.npz)
# against the reference, and the recorder's place in the start and stop order. (They were three
# identical-but-for-the-recorder runs of 10-14 s each.)
@pytest.fixture(scope="module")
def recorded_launch(tmp_path_factory):
    """(run directory, the launcher's CompletedProcess) of the one shared launch.py --record run."""
    out = tmp_path_factory.mktemp("recorded_launch") / "run"
    r = subprocess.run([sys.executable, str(LAUNCH), "--config", str(PAPER), "--set", "simulation.T=2",
                        "--mode", "lockstep", "--out", str(out), "--record", "--timeout", "600",
                        "--discovery-timeout", "240", "--quiet"],
                       capture_output=True, text=True, timeout=800)
    return out, r


@pytest.fixture(scope="module")
def recorded_reference(recorded_launch):
    """The centralised reference of the shared run's effective config (config.yaml in its run directory)."""
    out, _ = recorded_launch
    cfg = load_experiment(out / "config.yaml")
    return cfg, simulate_reference(design_network(cfg))


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_launch_record_round_trip_equals_reference(recorded_launch, recorded_reference, tmp_path):
    """launch.py --record, paper example, T = 2 s: bag == reference to 1e-9, metrics equal."""
    out, r = recorded_launch
    assert r.returncode == 0, r.stdout + r.stderr
    rec_log = (out / "logs" / "recorder.log").read_text()
    assert COMPLETE_MARKER in rec_log, rec_log
    bag = out / "bag"
    cfg, ref = recorded_reference
    run = read_run(bag)
    tr = run.trajectory
    K = cfg.simulation.num_samples
    assert K == 200 and tr.num_samples == K + 1
    assert all(c.message_count == K + 1 and not c.missing_samples and c.duplicate_count == 0 for c in run.comm)
    np.testing.assert_allclose(tr.t, ref.t, rtol=0, atol=1e-12)
    for field in ("y", "xi_hat", "v"):
        np.testing.assert_allclose(getattr(tr, field), getattr(ref, field), rtol=0, atol=1e-9)
    for i in range(cfg.num_agents):
        for field in ("x", "u", "phi"):
            np.testing.assert_allclose(getattr(tr, field)[i], getattr(ref, field)[i], rtol=0, atol=1e-9)
    assert tr.meta["lenient_decodes"] == 0   # raw subscription bytes: no padding garbage

    # metrics: the recorded run and the reference (exported as a bag with the same experiment)
    mine = analyse_run(run)
    theirs = analyse_run(read_run(_reference_bag(tmp_path, cfg)))
    assert mine.fit is not None and theirs.fit is not None
    assert mine.fit.rate == pytest.approx(theirs.fit.rate, rel=1e-9)
    assert (mine.fit.t_start, mine.fit.t_end, mine.fit.n_points) == (theirs.fit.t_start, theirs.fit.t_end,
                                                                      theirs.fit.n_points)
    assert mine.predicted_speed == theirs.predicted_speed is not None
    np.testing.assert_allclose(mine.disagreement, theirs.disagreement, rtol=0, atol=1e-9)
    np.testing.assert_allclose(mine.final_agreement, theirs.final_agreement, rtol=0, atol=1e-9)
    assert mine.agreement_error == pytest.approx(theirs.agreement_error, abs=1e-9)
    assert mine.time_to_band == theirs.time_to_band
    assert run.experiment["source"] == "topic" and run.experiment["config"]["simulation"]["T"] == 2.0
    assert (bag / "experiment.yaml").is_file()
    # issue 10: the agents' own counters are in the bag (diagnostics), the final ones included: every agent
    # at its last sample, done, nothing rejected, of this run
    assert sorted(run.diagnostics) == [a.name for a in cfg.agents]
    for name, rep in run.diagnostics.items():
        assert (rep["sample"], rep["done"], rep["rejected"], rep["run_id"]) == (K, True, {}, cfg.runtime.run_id), name


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_end_to_end_paper_fixed_lockstep(recorded_launch, recorded_reference):
    """The launcher's own record of the shared run (summary.json, trajectory.npz) = the reference."""
    out, r = recorded_launch
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    # 5 agents + topology manager + recorder
    assert len(summary["nodes"]) == 7 and all(n["ok"] for n in summary["nodes"]), summary["nodes"]
    assert all(n["samples_reached"] == 200 for n in summary["nodes"] if n["name"].startswith("agent"))
    # issue 10: the run's own id (in the effective config) and every agent's report, with nothing rejected
    run_id = yaml.safe_load((out / "config.yaml").read_text())["runtime"]["run_id"]
    assert summary["run_id"] == run_id and run_id > 0
    rel = summary["reliability"]
    assert rel["missing_reports"] == [] and rel["rejected"] == {} and rel["monitor_rejected"] == {}
    assert rel["failures"] == {} and rel["stale"] == {}
    from consensus_core.analysis.metrics import disagreement
    from consensus_core.simulation.trajectory import load_npz

    traj = load_npz(out / "trajectory.npz")
    assert traj.t.shape == (201,) and traj.y.shape == (201, 5, 1)
    np.testing.assert_allclose(traj.t, 0.01 * np.arange(201), rtol=0, atol=1e-12)
    e = disagreement(traj.y)
    # the outputs start spread over [-1.2, 1.6] and contract (speed 1.5 s^-1, Thm 2): after 2 s the
    # disagreement is well below its initial value and decreasing over the last second
    assert e[0] == pytest.approx(2.8)
    assert e[-1] < 0.5 * e[0]
    assert np.all(np.diff(e[100:]) < 0)
    _, ref = recorded_reference
    # the nodes and the reference run the same AgentStepper in the same order: equal to rounding
    np.testing.assert_allclose(traj.y, ref.y, rtol=0, atol=1e-9)
    np.testing.assert_allclose(traj.xi_hat, ref.xi_hat, rtol=0, atol=1e-9)
    np.testing.assert_allclose(traj.v, ref.v, rtol=0, atol=1e-9)
    for i in range(5):
        np.testing.assert_allclose(traj.x[i], ref.x[i], rtol=0, atol=1e-9)
        np.testing.assert_allclose(traj.phi[i], ref.phi[i], rtol=0, atol=1e-9)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_recorder_started_first_and_stopped_last(recorded_launch):
    """--record: the recorder starts first; the agents stay up until it has every sample; it stops last."""
    out, r = recorded_launch
    assert r.returncode == 0, r.stdout + r.stderr
    nodes = json.loads((out / "summary.json").read_text())["nodes"]
    assert nodes[0]["name"] == "recorder"  # started first
    log = (out / "logs" / "topology_manager.log").read_text()
    assert "-p expect_recorder:=true" in log and "expect_ready:=[launch_monitor]" in log
    assert "observers ready: ['launch_monitor', 'recorder']; started" in log
    # the agents stayed up until the recorder had every sample of every agent (its completion line), and
    # it was stopped (SIGINT, after the agents: stop stage 1) with the bag complete
    rec = nodes[0]
    assert rec["ok"] and rec["ending"] == "sigint", rec
    assert COMPLETE_MARKER in (out / "logs" / "recorder.log").read_text()
    run = read_run(out / "bag")
    assert {c.agent_name: c.message_count for c in run.comm} == {f"agent{i}": 201 for i in range(1, 6)}
