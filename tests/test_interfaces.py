"""consensus_interfaces: the generated message classes and their agreement with rosbags.

The recorder writes the raw CDR bytes it receives from rclpy straight into a bag whose
message definitions rosbags builds from the .msg text in this repository. That only works if

* the generated classes (what rclpy publishes) and the .msg text (what rosbags parses) describe
  the same fields with the same types, in the same order;
* rclpy's serialized bytes and rosbags' serialize_cdr bytes are identical (up to alignment
  padding, which Fast CDR leaves uninitialised), and each side deserializes the other's bytes
  to the same field values;
* the type hash rclpy advertises equals rosbags' RIHS01 hash of the .msg text (rosbag2 stores it).

These tests check exactly that, so they fail when the definitions diverge (e.g. a stale build).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import rclpy
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

from consensus_interfaces.msg import AgentExchange, AgentProgress, AgentState, Experiment, Topology

REPO = Path(__file__).resolve().parents[1]
MSG_DIR = REPO / "ros_ws" / "src" / "consensus_interfaces" / "msg"
PKG = "consensus_interfaces"
NAMES = ("AgentState", "Topology", "Experiment", "AgentExchange", "AgentProgress")
CLASSES = {"AgentState": AgentState, "Topology": Topology, "Experiment": Experiment, "AgentExchange": AgentExchange,
           "AgentProgress": AgentProgress}


def ros2_name(name: str) -> str:
    return f"{PKG}/msg/{name}"


@pytest.fixture(scope="module")
def typestore():
    """Jazzy typestore with our three types registered from the repository's .msg text."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name in NAMES:
        types.update(get_types_from_msg((MSG_DIR / f"{name}.msg").read_text(), ros2_name(name)))
    store.register(types)
    return store


# ----------------------------------------------------------------------------- samples
def sample_agent_state() -> AgentState:
    m = AgentState()
    m.header.stamp.sec = 12
    m.header.stamp.nanosec = 345_678_901
    m.header.frame_id = "agent_2"
    m.agent_id = 2
    m.sample = 2**40 + 7
    m.t = 12.345678901234567
    m.xi_hat = np.array([1.0 / 3.0, -2.5e-9, 7.25, math.pi])
    m.y = np.array([1.0 / 3.0])
    m.v = np.array([-0.125])
    m.u = np.linspace(-1.0, 1.0, 3)
    m.x = np.array([0.1, 0.2, 0.30000000000000004])
    m.phi = np.array([], dtype=np.float64)
    m.theta = np.array([], dtype=np.float64)
    m.topology_segment = 4_000_000_000
    m.neighbor_ids = [0, 3, 4_294_967_295]
    m.neighbor_age = np.array([0.0, 1e-3, 2.5e-4])
    return m


def sample_topology() -> Topology:
    adjacency = np.array([[0.0, 1.0, 0.0], [0.5, 0.0, 0.0], [0.0, 2.0, 0.0]])
    m = Topology()
    m.header.stamp.sec = 1_700_000_000
    m.header.stamp.nanosec = 1
    m.segment = 3
    m.mode = 1
    m.graph_name = "ring_ä"
    m.num_agents = 3
    m.adjacency = adjacency.ravel()
    m.valid_from = 4.5
    m.valid_until = math.inf
    return m


def sample_experiment() -> Experiment:
    m = Experiment()
    m.header.stamp.sec = 5
    m.name = "paper_fixed"
    m.config_yaml = "name: paper_fixed\nagents:\n  - name: a0\n    f: '-x + u'\n"
    m.design_yaml = "r: 2\nnu: [1.0, 1.4142135623730951]\n"
    return m


def sample_agent_exchange() -> AgentExchange:
    m = AgentExchange()
    m.header.stamp.sec = 3
    m.header.frame_id = "agent_4"
    m.agent_id = 4
    m.sample = 2**33 + 1
    m.t = 85899345.93
    m.theta = np.array([0.625, -1.0 / 3.0])
    m.v = np.array([2.5e-300])
    return m


def sample_agent_progress() -> AgentProgress:
    m = AgentProgress()
    m.header.stamp.sec = 7
    m.header.stamp.nanosec = 990_000_000
    m.header.frame_id = "agent_5"
    m.agent_id = 4
    m.sample = 2**63 + 5
    m.run_id = 2**64 - 1
    return m


SAMPLES = {"AgentState": sample_agent_state, "Topology": sample_topology, "Experiment": sample_experiment,
           "AgentExchange": sample_agent_exchange, "AgentProgress": sample_agent_progress}


# ----------------------------------------------------------------------------- helpers
_ROSBAGS_TO_RCLPY_BASE = {
    "bool": "boolean", "byte": "octet", "char": "uint8", "float32": "float", "float64": "double",
    "int8": "int8", "uint8": "uint8", "int16": "int16", "uint16": "uint16", "int32": "int32",
    "uint32": "uint32", "int64": "int64", "uint64": "uint64", "string": "string",
}


def rosbags_type_to_rclpy(desc) -> str:
    """Translate a rosbags field descriptor into rclpy's get_fields_and_field_types() spelling."""
    kind, rest = desc
    if kind == Nodetype.BASE:
        base, bound = rest
        text = _ROSBAGS_TO_RCLPY_BASE[base]
        return f"{text}<{bound}>" if bound else text
    if kind == Nodetype.NAME:
        pkg, _, msg = rest.split("/")
        return f"{pkg}/{msg}"
    if kind == Nodetype.SEQUENCE:
        inner, bound = rest
        inner_text = rosbags_type_to_rclpy(inner)
        return f"sequence<{inner_text}, {bound}>" if bound else f"sequence<{inner_text}>"
    if kind == Nodetype.ARRAY:
        inner, length = rest
        return f"{rosbags_type_to_rclpy(inner)}[{length}]"
    raise AssertionError(f"unexpected rosbags node type {desc!r}")


def assert_same_values(ros_msg, bag_msg, path: str = "") -> None:
    """Field-by-field comparison of an rclpy message and a rosbags dataclass (recursive)."""
    fields = ros_msg.get_fields_and_field_types()
    bag_fields = [n for n in bag_msg.__dataclass_fields__ if n != "__msgtype__"]
    assert list(fields) == bag_fields, f"{path or type(ros_msg).__name__}: field lists differ"
    for name in fields:
        a = getattr(ros_msg, name)
        b = getattr(bag_msg, name)
        where = f"{path}.{name}" if path else name
        if hasattr(a, "get_fields_and_field_types"):
            assert_same_values(a, b, where)
        elif isinstance(b, np.ndarray):
            a_arr = np.asarray(a)
            if a_arr.size:  # array.array of the right typecode -> same dtype as rosbags chose
                assert a_arr.dtype == b.dtype, f"{where}: dtype {a_arr.dtype} != {b.dtype}"
            assert a_arr.shape == b.shape, f"{where}: shape {a_arr.shape} != {b.shape}"
            assert np.array_equal(a_arr, b), f"{where}: {a_arr!r} != {b!r}"
        else:
            assert type(a) is type(b) or (isinstance(a, int) and isinstance(b, int)), (
                f"{where}: {type(a).__name__} vs {type(b).__name__}")
            assert a == b, f"{where}: {a!r} != {b!r}"


# ----------------------------------------------------------------------------- tests
def test_generated_classes_import_and_construct():
    for name, cls in CLASSES.items():
        msg = cls()
        assert type(msg).__name__ == name
        assert type(msg).__module__.startswith(f"{PKG}.msg")


@pytest.mark.parametrize("name", NAMES)
def test_rclpy_round_trip(name):
    msg = SAMPLES[name]()
    data = serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 4
    back = deserialize_message(data, CLASSES[name])
    assert back == msg
    assert serialize_message(back) == data


def test_float64_fields_accept_numpy_arrays_exactly():
    m = sample_agent_state()
    arr = np.array([1.0 / 3.0, -2.5e-9, 7.25, math.pi])
    back = deserialize_message(serialize_message(m), AgentState)
    assert np.asarray(back.xi_hat).dtype == np.float64
    assert np.array_equal(np.asarray(back.xi_hat), arr)  # bit-exact float64 transport
    assert math.isinf(deserialize_message(serialize_message(sample_topology()), Topology).valid_until)


@pytest.mark.parametrize("name", NAMES)
def test_msg_text_fields_match_generated_class(name, typestore):
    _consts, fields = typestore.fielddefs[ros2_name(name)]
    from_text = {fname: rosbags_type_to_rclpy(desc) for fname, desc in fields}
    generated = CLASSES[name].get_fields_and_field_types()
    assert list(from_text) == list(generated), "field names/order differ between .msg and build"
    assert from_text == generated


def _decode_cdr(typestore, data: bytes, name: str):
    """rosbags' decoder on CDR bytes: (message, bytes consumed after the 4-byte encapsulation)."""
    msgdef = typestore.get_msgdef(ros2_name(name))
    return msgdef.deserialize_cdr_le(memoryview(data)[4:], 0, msgdef.cls, typestore)


def _serialize_slack(msg) -> int:
    """How much longer than the message rclpy's ``serialize_message`` buffer may be (Jazzy 7.1.6).

    It returns the typesupport's *estimated* size, which aligns to 8 before the elements of every
    float64 sequence even when it is empty (Fast CDR does not): up to 4 bytes per empty float64[],
    plus up to 3 of final padding. The middleware (and so raw subscriptions, our recorder, ``ros2 bag
    record``) sends the exact bytes; the bag reader tolerates such a tail (``bag.reader._Decoder``).
    """
    empty = sum(1 for f, t in type(msg).get_fields_and_field_types().items()
                if t == "sequence<double>" and len(getattr(msg, f)) == 0)
    return 3 + 4 * empty


@pytest.mark.parametrize("name", NAMES)
def test_rosbags_reads_rclpy_bytes(name, typestore):
    msg = SAMPLES[name]()
    data = serialize_message(msg)
    decoded, consumed = _decode_cdr(typestore, data, name)
    assert_same_values(msg, decoded)
    assert 0 <= len(data) - 4 - consumed <= _serialize_slack(msg)


@pytest.mark.parametrize("name", NAMES)
def test_rosbags_bytes_match_rclpy_bytes(name, typestore):
    """rosbags' serialization equals rclpy's byte for byte, alignment padding aside.

    Fast CDR (under rclpy) does not initialise alignment padding, so those bytes can hold
    anything; rosbags writes zeros there. Every other byte must be identical, and rclpy must
    read rosbags' bytes back to the original message.
    """
    msg = SAMPLES[name]()
    data = serialize_message(msg)
    decoded, _ = _decode_cdr(typestore, data, name)
    again = bytes(typestore.serialize_cdr(decoded, ros2_name(name)))
    assert len(again) <= len(data) <= len(again) + _serialize_slack(msg)
    data = data[:len(again)]               # the estimated-size tail (see _serialize_slack) aside
    differing = [i for i in range(len(data)) if again[i] != data[i]]
    assert all(again[i] == 0 for i in differing), f"non-padding bytes differ at {differing}"
    assert deserialize_message(again, CLASSES[name]) == msg


def test_installed_definitions_match_repository():
    """The built package (found through the ament index) is not stale w.r.t. the .msg sources."""
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory(PKG))
    for name in NAMES:
        installed = share / "msg" / f"{name}.msg"
        assert installed.read_text() == (MSG_DIR / f"{name}.msg").read_text(), (
            f"{installed} differs from the repository: rebuild consensus_interfaces")


@pytest.mark.parametrize("name", NAMES)
def test_type_hash_matches_rosbags(name, typestore):
    """rosbags' RIHS01 hash of the .msg text equals the generated one (and what rclpy advertises)."""
    from ament_index_python.packages import get_package_share_directory

    expected = typestore.hash_rihs01(ros2_name(name))
    desc = json.loads(
        (Path(get_package_share_directory(PKG)) / "msg" / f"{name}.json").read_text())
    generated = {h["type_name"]: h["hash_string"] for h in desc["type_hashes"]}
    assert generated[ros2_name(name)] == expected

    # The hash carried in discovery by a live publisher: private context, no network traffic.
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node(f"type_hash_probe_{name.lower()}", context=ctx)
        try:
            topic = f"/consensus_interfaces_test/{name.lower()}"
            node.create_publisher(CLASSES[name], topic, 1)
            infos = node.get_publishers_info_by_topic(topic)
            assert len(infos) == 1
            assert str(infos[0].topic_type_hash) == expected
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_the_venvs_rosidl_exports_name_this_interpreter_and_are_its_own_files():
    # scripts/setup.sh rewrites the build-container include paths of the rosidl_generator_py wheels;
    # each rewritten file must name this interpreter's numpy headers (not another venv's) and be a file of
    # this venv alone (an in-place edit of a file hard-linked from an installer's cache would change it
    # for every venv installed from that cache)
    import glob
    import os
    import re
    import sys

    exports = glob.glob(os.path.join(sys.prefix, "share", "*", "cmake", "*__rosidl_generator_pyExport.cmake"))
    if not exports:
        pytest.skip(f"no rosidl_generator_py exports under {sys.prefix} (not the set-up's venv)")
    here = np.get_include()
    for path in exports:
        text = Path(path).read_text()
        for inc in set(re.findall(r"[^;\"\s]*numpy[^;\"\s]*/include", text)):
            assert inc == here, f"{path} names numpy headers {inc}, this interpreter's are {here}"
        assert os.stat(path).st_nlink == 1, f"{path} has {os.stat(path).st_nlink} links"
