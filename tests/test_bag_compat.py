"""Bags from consensus_core.bag as stock ROS 2 Jazzy tools see them.

* ``metadata.yaml`` is checked against the decoding rules of Jazzy's rosbag2 (``rosbag2_storage``
  ``yaml.hpp`` for metadata version 9 and ``qos.cpp`` for the QoS list), written out below as
  :func:`check_rosbag2_metadata`; that checker is itself tested to reject what rosbag2 rejects.
* MCAP channels carry ``offered_qos_profiles`` and ``topic_type_hash`` as rosbag2's MCAP storage plugin
  writes them (``rosbag2_storage_mcap/src/mcap_storage.cpp``, ``create_topic``).
* The bag is read in a child Python with only the ``mcap`` + ``mcap-ros2-support`` packages (every
  other bag library and our own packages blocked from import), and again with only ``rosbags``; both
  must decode our messages to the values written.
* recover_bag of a truncated MCAP file keeps exactly the messages of the chunks that are complete
  before the cut, the chunk extents taken from the intact file's own chunk index.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from consensus_core.bag import STORAGES, BagRecorder, consensus_typestore, recover_bag
from consensus_core.bag.jazzy import set_ros_distro
from consensus_core.errors import BagError
from consensus_core.wire import AGENT_STATE, EXPERIMENT, TOPOLOGY

from messages import agent_state_message, experiment_message, topology_message  # noqa: E402 (tests/)
from sidebyside import run_side_by_side  # noqa: E402 (tests/)

mcap_reader = pytest.importorskip("mcap.reader")  # requirements.txt: a missing mcap fails the other tests

NS = "/consensus"
AGENTS = ("alpha", "bravo")
N_SAMPLES = 30
START_NS = 1_700_000_000_000_000_000
CONFIG_YAML = "name: compat\nagents:\n- name: alpha\n- name: bravo\n"
DESIGN_YAML = "r: 2\n"


def _expected_state(i: int, k: int) -> dict:
    """The AgentState fields written for agent i at sample k (tiny and huge magnitudes on purpose)."""
    return {
        "agent_id": i,
        "sample": k,
        "t": k / 100,
        "frame_id": AGENTS[i],
        "xi_hat": [float(k), -0.5 * k, 1e-300 * (i + 1)],
        "y": [0.25 * k + i],
        "neighbor_ids": [1 - i],
    }


def _bag_qos():
    """The QoS lists the recorder node stores (its own conversion of the nodes' profiles)."""
    qos = pytest.importorskip("consensus_agent.qos")
    recorder = pytest.importorskip("consensus_agent.recorder_node")
    return {
        "state": [recorder.to_bag_qos(qos.state_qos(10))],
        "topology": [recorder.to_bag_qos(qos.topology_qos())],
        "experiment": [recorder.to_bag_qos(qos.experiment_qos())],
    }


def _write_bag(path: Path, storage: str = "mcap", *, flush_every: int | None = 1000) -> dict[str, str]:
    """A small recording like the recorder node's: 2 agents x 30 samples, 1 topology, 1 experiment.

    Returns the topic -> type map.
    """
    store = consensus_typestore()
    qos = _bag_qos()
    topics = {f"{NS}/{a}/state": AGENT_STATE for a in AGENTS}
    topics[f"{NS}/topology"] = TOPOLOGY
    topics[f"{NS}/experiment"] = EXPERIMENT
    with BagRecorder(path, storage=storage, flush_every=flush_every, flush_interval_s=None) as rec:
        for topic, msgtype in topics.items():
            kind = {AGENT_STATE: "state", TOPOLOGY: "topology", EXPERIMENT: "experiment"}[msgtype]
            rec.add_topic(topic, msgtype, offered_qos=qos[kind])
        rec.write_message(f"{NS}/experiment", START_NS, experiment_message(
            store, name="compat", config_yaml=CONFIG_YAML, design_yaml=DESIGN_YAML, stamp_ns=START_NS))
        rec.write_message(f"{NS}/topology", START_NS, topology_message(
            store, segment=0, mode=0, graph_name="pair", adjacency=[[0.0, 1.0], [1.0, 0.0]], valid_from=0.0))
        for k in range(N_SAMPLES):
            for i, a in enumerate(AGENTS):
                e = _expected_state(i, k)
                rec.write_message(f"{NS}/{a}/state", START_NS + 1 + 2 * k + i, agent_state_message(
                    store, agent_id=i, name=a, sample=k, t=e["t"], xi_hat=e["xi_hat"], y=e["y"], v=[0.0],
                    u=[0.0], x=[float(k)], neighbor_ids=e["neighbor_ids"]))
    return topics


# ---------------------------------------------------------------------- rosbag2's metadata rules


class MetadataRuleError(ValueError):
    """metadata.yaml breaks a rule of rosbag2's reader (Jazzy)."""


# rmw's *_from_str names (rmw/qos_string_conversions.h) that rosbag2 accepts in version 9.
_POLICY_NAMES = {
    "history": {"system_default", "keep_last", "keep_all", "unknown"},
    "reliability": {"system_default", "reliable", "best_effort", "unknown", "best_available"},
    "durability": {"system_default", "transient_local", "volatile", "unknown", "best_available"},
    "liveliness": {"system_default", "automatic", "manual_by_topic", "unknown", "best_available"},
}


def _need(node: dict, key: str, kind, where: str):
    if not isinstance(node, dict) or key not in node:
        raise MetadataRuleError(f"{where}: expected key {key!r}, found {sorted(node) if isinstance(node, dict) else node!r}")
    value = node[key]
    if kind == "uint":
        ok = isinstance(value, int) and not isinstance(value, bool) and value >= 0
    elif kind is str:
        ok = isinstance(value, str)
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise MetadataRuleError(f"{where}.{key}: expected {getattr(kind, '__name__', kind)}, found {value!r}")
    return value


def _check_rmw_time(node, where: str) -> None:
    _need(node, "sec", "uint", where)
    _need(node, "nsec", "uint", where)


def _check_qos_v9(q, where: str) -> None:
    # qos.cpp convert<Rosbag2QoS>::decode, version 9: history int or name, the other policies names,
    # depth only read for keep_last, three {sec, nsec} durations, one bool.
    if not isinstance(q, dict):
        raise MetadataRuleError(f"{where}: expected a QoS mapping, found {q!r}")
    history = q.get("history")
    if not (isinstance(history, int) or history in _POLICY_NAMES["history"]):
        raise MetadataRuleError(f"{where}.history: expected an int or one of {sorted(_POLICY_NAMES['history'])}, found {history!r}")
    if history in ("keep_last", 1):
        _need(q, "depth", "uint", where)
    for policy in ("reliability", "durability", "liveliness"):
        if q.get(policy) not in _POLICY_NAMES[policy]:
            raise MetadataRuleError(f"{where}.{policy}: expected one of {sorted(_POLICY_NAMES[policy])}, found {q.get(policy)!r}")
    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
        _check_rmw_time(_need(q, key, dict, where), f"{where}.{key}")
    _need(q, "avoid_ros_namespace_conventions", bool, where)


def check_rosbag2_metadata(doc) -> dict:
    """Apply the rules of rosbag2's ``convert<BagMetadata>::decode`` (Jazzy, up to version 9).

    Returns the ``rosbag2_bagfile_information`` mapping; raises MetadataRuleError naming the field.
    """
    info = _need(doc, "rosbag2_bagfile_information", dict, "metadata.yaml")
    w = "rosbag2_bagfile_information"
    version = _need(info, "version", "uint", w)
    if not 1 <= version <= 9:
        raise MetadataRuleError(f"{w}.version: Jazzy's rosbag2 reads versions up to 9, found {version}")
    _need(info, "storage_identifier", str, w)
    _need(_need(info, "duration", dict, w), "nanoseconds", "uint", f"{w}.duration")
    _need(_need(info, "starting_time", dict, w), "nanoseconds_since_epoch", "uint", f"{w}.starting_time")
    _need(info, "message_count", "uint", w)
    topics = _need(info, "topics_with_message_count", list, w)
    for n, t in enumerate(topics):
        tw = f"{w}.topics_with_message_count[{n}]"
        _need(t, "message_count", "uint", tw)
        tm = _need(t, "topic_metadata", dict, tw)
        for key in ("name", "type", "serialization_format"):
            _need(tm, key, str, f"{tw}.topic_metadata")
        if version >= 9:
            for m, q in enumerate(_need(tm, "offered_qos_profiles", list, f"{tw}.topic_metadata")):
                _check_qos_v9(q, f"{tw}.topic_metadata.offered_qos_profiles[{m}]")
        elif version >= 4:
            _need(tm, "offered_qos_profiles", str, f"{tw}.topic_metadata")
        if version >= 7:
            _need(tm, "type_description_hash", str, f"{tw}.topic_metadata")
    paths = _need(info, "relative_file_paths", list, w)
    if not all(isinstance(p, str) for p in paths):
        raise MetadataRuleError(f"{w}.relative_file_paths: expected strings, found {paths!r}")
    if version >= 3:
        _need(info, "compression_format", str, w)
        _need(info, "compression_mode", str, w)
    if version >= 5:
        for n, f in enumerate(_need(info, "files", list, w)):
            fw = f"{w}.files[{n}]"
            _need(f, "path", str, fw)
            _need(_need(f, "starting_time", dict, fw), "nanoseconds_since_epoch", "uint", f"{fw}.starting_time")
            _need(_need(f, "duration", dict, fw), "nanoseconds", "uint", f"{fw}.duration")
            _need(f, "message_count", "uint", fw)
    if version >= 6:
        if "custom_data" not in info:
            raise MetadataRuleError(f"{w}: expected key 'custom_data'")
        cd = info["custom_data"]  # yaml-cpp decodes a null node as an empty map
        if cd is not None and not (isinstance(cd, dict) and all(isinstance(v, str) for v in cd.values())):
            raise MetadataRuleError(f"{w}.custom_data: expected a string->string map or null, found {cd!r}")
    if version >= 8:
        _need(info, "ros_distro", str, w)
    return info


def _metadata(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())


@pytest.mark.parametrize("storage", STORAGES)
def test_metadata_yaml_follows_rosbag2_jazzy_rules(tmp_path, storage):
    topics = _write_bag(tmp_path / "b", storage)
    info = check_rosbag2_metadata(_metadata(tmp_path / "b"))
    assert info["version"] == 9  # Jazzy's metadata version
    assert info["ros_distro"] == "jazzy"
    assert info["storage_identifier"] == storage
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {**{f"{NS}/{a}/state": N_SAMPLES for a in AGENTS}, f"{NS}/topology": 1, f"{NS}/experiment": 1}
    assert info["message_count"] == 2 * N_SAMPLES + 2
    for t in info["topics_with_message_count"]:
        tm = t["topic_metadata"]
        assert tm["type"] == topics[tm["name"]]
        assert tm["type_description_hash"].startswith("RIHS01_") and len(tm["type_description_hash"]) == 71
        # Our topics are reliable + transient local (consensus_agent.qos), keep last N.
        (q,) = tm["offered_qos_profiles"]
        assert (q["history"], q["reliability"], q["durability"]) == ("keep_last", "reliable", "transient_local")
    assert not (tmp_path / "b" / "metadata.yaml.tmp").exists()


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda i: i.pop("ros_distro"), "ros_distro"),
        (lambda i: i["topics_with_message_count"][0]["topic_metadata"].pop("type_description_hash"), "type_description_hash"),
        (lambda i: i["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"][0].update(reliability=1), "reliability"),
        (lambda i: i["topics_with_message_count"][0]["topic_metadata"].update(offered_qos_profiles="- history: 1"), "offered_qos_profiles"),
        (lambda i: i["duration"].pop("nanoseconds"), "nanoseconds"),
        (lambda i: i.update(version=10), "version"),
        (lambda i: i["files"][0].update(message_count=-1), "message_count"),
    ],
)
def test_metadata_checker_rejects_what_rosbag2_rejects(tmp_path, edit, field):
    # The checker above is only worth something if it fails on metadata rosbag2 cannot decode
    # (an integer reliability in version 9, a QoS string instead of the v9 list, a missing key, ...).
    _write_bag(tmp_path / "b")
    doc = _metadata(tmp_path / "b")
    edit(doc["rosbag2_bagfile_information"])
    with pytest.raises(MetadataRuleError, match=field):
        check_rosbag2_metadata(doc)


@pytest.mark.parametrize("storage", STORAGES)
def test_storage_copy_of_the_metadata_says_jazzy_too(tmp_path, storage):
    # rosbags also stores the metadata inside the bag (MCAP: 'rosbag2' metadata record; sqlite3:
    # the metadata table); it must not contradict metadata.yaml.
    bag = tmp_path / "b"
    _write_bag(bag, storage)
    if storage == "mcap":
        with open(bag / "b.mcap", "rb") as f:
            records = [m for m in mcap_reader.make_reader(f).iter_metadata() if m.name == "rosbag2"]
        texts = [m.metadata["serialized_metadata"] for m in records]
    else:
        import sqlite3

        conn = sqlite3.connect(bag / "b.db3")
        texts = [row[0] for row in conn.execute("SELECT metadata FROM metadata")]
        conn.close()
    assert len(texts) == 1
    stored = yaml.safe_load(texts[0])
    assert stored["ros_distro"] == "jazzy"
    assert stored == _metadata(bag)["rosbag2_bagfile_information"]


def test_mcap_channels_carry_topic_type_hash(tmp_path):
    bag = tmp_path / "b"
    _write_bag(bag)
    hashes = {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
              for t in _metadata(bag)["rosbag2_bagfile_information"]["topics_with_message_count"]}
    with open(bag / "b.mcap", "rb") as f:
        reader = mcap_reader.make_reader(f)
        assert reader.get_header().profile == "ros2"
        channels = reader.get_summary().channels.values()
    assert {c.topic for c in channels} == set(hashes)
    for c in channels:
        # The two keys rosbag2's MCAP plugin writes, no others.
        assert set(c.metadata) == {"offered_qos_profiles", "topic_type_hash"}, c.topic
        assert c.metadata["topic_type_hash"] == hashes[c.topic]
        (q,) = yaml.safe_load(c.metadata["offered_qos_profiles"])
        _check_qos_v9(q, c.topic)


def test_topic_type_hash_is_rosidls_hash_when_the_interfaces_are_built(tmp_path):
    # An answer from outside rosbags: rosidl writes share/consensus_interfaces/msg/<Name>.json with
    # the type's RIHS01 hash when it builds the package (scripts/setup.sh does, into the venv).
    from consensus_core.bag.typestore import find_msg_dir

    msg_dir = find_msg_dir()
    want = {}
    for name, msgtype in (("AgentState", AGENT_STATE), ("Topology", TOPOLOGY), ("Experiment", EXPERIMENT)):
        p = msg_dir / f"{name}.json"
        if not p.is_file():
            pytest.skip(f"consensus_interfaces is not built here (no {p})")
        want[msgtype] = json.loads(p.read_text())["type_hashes"][0]["hash_string"]
    bag = tmp_path / "b"
    topics = _write_bag(bag)
    with open(bag / "b.mcap", "rb") as f:
        channels = mcap_reader.make_reader(f).get_summary().channels.values()
    for c in channels:
        assert c.metadata["topic_type_hash"] == want[topics[c.topic]], c.topic


# ---------------------------------------------------------------------- other readers, alone

_BLOCKER = """
import importlib.abc, sys
BLOCKED = set(sys.argv[2].split(","))
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked in this test")
        return None
sys.meta_path.insert(0, _Block())
"""

_READ_WITH_MCAP = """
import json
from pathlib import Path
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
out = {}
(path,) = Path(sys.argv[1]).glob("*.mcap")
with open(path, "rb") as f:
    for schema, channel, message, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
        if schema.name == "consensus_interfaces/msg/AgentState":
            rec = dict(agent_id=m.agent_id, sample=m.sample, t=m.t, frame_id=m.header.frame_id,
                       xi_hat=list(m.xi_hat), y=list(m.y), neighbor_ids=list(m.neighbor_ids))
        elif schema.name == "consensus_interfaces/msg/Topology":
            rec = dict(graph_name=m.graph_name, num_agents=m.num_agents, adjacency=list(m.adjacency),
                       valid_until=repr(m.valid_until))
        elif schema.name == "diagnostic_msgs/msg/DiagnosticArray":
            rec = dict(agents=[st.hardware_id for st in m.status], keys=[kv.key for st in m.status for kv in st.values])
        else:
            rec = dict(name=m.name, config_yaml=m.config_yaml)
        out.setdefault(channel.topic, []).append(rec)
print(json.dumps(out))
"""

_READ_WITH_ROSBAGS = """
import json
from pathlib import Path
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
out = {}
# The Jazzy store knows std_msgs etc.; our types come only from the definitions embedded in the bag.
with AnyReader([Path(sys.argv[1])], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
    assert "consensus_interfaces/msg/AgentState" not in get_typestore(Stores.ROS2_JAZZY).types
    for conn, ts, raw in reader.messages():
        m = reader.deserialize(raw, conn.msgtype)
        if conn.msgtype == "consensus_interfaces/msg/AgentState":
            rec = dict(agent_id=m.agent_id, sample=m.sample, t=m.t, frame_id=m.header.frame_id,
                       xi_hat=m.xi_hat.tolist(), y=m.y.tolist(), neighbor_ids=m.neighbor_ids.tolist())
        elif conn.msgtype == "consensus_interfaces/msg/Topology":
            rec = dict(graph_name=m.graph_name, num_agents=m.num_agents, adjacency=m.adjacency.tolist(),
                       valid_until=repr(m.valid_until))
        elif conn.msgtype == "diagnostic_msgs/msg/DiagnosticArray":
            rec = dict(agents=[st.hardware_id for st in m.status], keys=[kv.key for st in m.status for kv in st.values])
        else:
            rec = dict(name=m.name, config_yaml=m.config_yaml)
        out.setdefault(conn.topic, []).append(rec)
print(json.dumps(out))
"""

# Everything that could decode a bag for the child besides the one library under test.
_OURS = ["consensus_core", "consensus_agent", "topology_manager", "consensus_interfaces", "rclpy"]


def _read_alone(script: str, bag: Path, blocked: list[str]) -> dict:
    (out,) = _read_alone_side_by_side([(script, bag, blocked)])
    return out


def _read_alone_side_by_side(jobs: list[tuple[str, Path, list[str]]]) -> list[dict]:
    """_read_alone for each (script, bag, blocked), the reader processes running side by side."""
    procs = run_side_by_side([[sys.executable, "-c", _BLOCKER + script, str(bag), ",".join(blocked)]
                              for script, bag, blocked in jobs])
    for (script, _, blocked), proc in zip(jobs, procs):
        assert proc.returncode == 0, (blocked, proc.stderr[-3000:])
    return [json.loads(proc.stdout.strip().splitlines()[-1]) for proc in procs]


def _assert_decoded(out: dict) -> None:
    for i, a in enumerate(AGENTS):
        assert out[f"{NS}/{a}/state"] == [_expected_state(i, k) for k in range(N_SAMPLES)]
    (topo,) = out[f"{NS}/topology"]
    assert topo == {"graph_name": "pair", "num_agents": 2, "adjacency": [0.0, 1.0, 1.0, 0.0], "valid_until": "inf"}
    (exp,) = out[f"{NS}/experiment"]
    assert exp == {"name": "compat", "config_yaml": CONFIG_YAML}


def test_mcap_ros2_support_alone_decodes_our_messages(tmp_path):
    pytest.importorskip("mcap_ros2.decoder")
    _write_bag(tmp_path / "b")
    _assert_decoded(_read_alone(_READ_WITH_MCAP, tmp_path / "b", ["rosbags", *_OURS]))


def test_the_blocker_really_blocks(tmp_path):
    # Guard for the two tests above and below: a blocked library must make the child fail.
    _write_bag(tmp_path / "b")
    proc = subprocess.run(
        [sys.executable, "-c", _BLOCKER + _READ_WITH_MCAP, str(tmp_path / "b"), "mcap"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode != 0 and "mcap is blocked" in proc.stderr


@pytest.mark.parametrize("storage", STORAGES)
def test_rosbags_alone_decodes_our_messages(tmp_path, storage):
    _write_bag(tmp_path / "b", storage)
    _assert_decoded(_read_alone(_READ_WITH_ROSBAGS, tmp_path / "b", ["mcap", "mcap_ros2", *_OURS]))


# ---------------------------------------------------------------------- recovery


def _chunk_extents(mcap_file: Path) -> list[tuple[int, int, int]]:
    """(start offset, end offset, message count) of every chunk, from the intact file's chunk index.

    Counts: the messages whose log time lies in the chunk's [message_start_time, message_end_time]
    (our log times increase from chunk to chunk, so the ranges do not overlap).
    """
    with open(mcap_file, "rb") as f:
        reader = mcap_reader.make_reader(f)
        indexes = sorted(reader.get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
    return [
        (ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length,
         sum(ci.message_start_time <= t <= ci.message_end_time for t in times))
        for ci in indexes
    ]


def test_recovery_keeps_exactly_the_complete_chunks_before_the_cut(tmp_path):
    bag = tmp_path / "full"
    _write_bag(bag, flush_every=7)  # 62 messages -> 9 chunks
    blob = (bag / "full.mcap").read_bytes()
    chunks = _chunk_extents(bag / "full.mcap")
    assert len(chunks) == math.ceil((2 * N_SAMPLES + 2) / 7)
    assert sum(c[2] for c in chunks) == 2 * N_SAMPLES + 2
    data_end = max(c[1] for c in chunks)  # message indexes follow; then the summary
    cuts = {9, 40}  # inside the magic/header, right after it
    for start, end, _ in chunks[:4]:
        cuts |= {start + 5, start + 40, (start + end) // 2, end - 1, end, end + 3}
    cuts |= {data_end, len(blob) - 1, len(blob)}
    for cut in sorted(cuts):
        d = tmp_path / f"cut{cut}"
        d.mkdir()
        (d / f"cut{cut}.mcap").write_bytes(blob[:cut])
        expected = sum(n for _, end, n in chunks if end <= cut)
        try:
            report = recover_bag(d)
        except BagError:
            assert expected == 0, f"cut at {cut}: recover_bag gave up, {expected} messages were complete"
            continue
        assert report.message_count == expected, f"cut at {cut}"
        info = check_rosbag2_metadata(_metadata(report.output))
        assert info["ros_distro"] == "jazzy"
        with open(report.output / f"{report.output.name}.mcap", "rb") as f:
            channels = mcap_reader.make_reader(f).get_summary().channels.values()
        # The recovered bag keeps the hashes of the original channels (taken from topic_type_hash).
        want = {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
                for t in _metadata(bag)["rosbag2_bagfile_information"]["topics_with_message_count"]}
        assert all(c.metadata["topic_type_hash"] == want[c.topic] for c in channels)


def test_set_ros_distro_names_the_file_on_bad_input(tmp_path):
    p = tmp_path / "metadata.yaml"
    p.write_text("just: a map\n")
    with pytest.raises(BagError, match=r"metadata\.yaml: expected a rosbag2 metadata\.yaml"):
        set_ros_distro(p)
    assert p.read_text() == "just: a map\n"  # untouched
