"""consensus_core.cdr: AgentState / AgentExchange as CDR bytes, against two independent serializers.

rosbags' ``serialize_cdr`` / ``deserialize_cdr`` (our typestore, the .msg text) and rclpy's
``serialize_message`` / ``deserialize_message`` (the generated Fast DDS typesupport): the encoder's bytes
are theirs byte for byte for random samples (every frame_id padding, empty and non-empty arrays, NaN
payload bits, the extremes of the integer fields); the decoder reads theirs back (both byte orders) and
refuses every truncated, oversized or garbled buffer with a MessageError.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from consensus_core import cdr, wire
from consensus_core.bag import consensus_typestore, message_types
from consensus_core.errors import MessageError

from messages import exchange_message, exchange_of, progress_message, state_message, state_of  # noqa: E402 (tests/)

STATE_ARRAYS = ("xi_hat", "y", "v", "u", "x", "phi", "theta", "neighbor_age")


@pytest.fixture(scope="module")
def store():
    return consensus_typestore()


def _floats(rng, n: int) -> np.ndarray:
    """n doubles: mostly ordinary, some of arbitrary bit patterns (NaN payloads, inf, subnormals, -0)."""
    a = rng.normal(size=n) * 10.0 ** rng.integers(-5, 6, size=n)
    raw = rng.integers(0, 2**64, size=n, dtype=np.uint64, endpoint=False).view(np.float64)
    pick = rng.random(n) < 0.3
    a[pick] = raw[pick]
    return a


def random_state(rng, i: int) -> wire.StateSample:
    lengths = rng.integers(0, 6, size=8)
    lengths[rng.random(8) < 0.25] = 0                              # empty arrays often
    name = "".join(rng.choice(list("abcxyz_0123"), size=i % 11))    # every frame_id length mod 4 and 8
    if i % 7 == 3:
        name = "agént" + name                                       # multi-byte UTF-8
    big = [0, 1, 2**32 - 1, 2**63, 2**64 - 1]
    k = int(rng.integers(0, 2**62)) if i % 3 else big[i % 5]
    f = {n: _floats(rng, int(m)) for n, m in zip(STATE_ARRAYS, lengths)}
    ids = rng.integers(0, 2**32, size=f["neighbor_age"].size, dtype=np.uint64)
    return wire.StateSample(
        agent_id=int(rng.integers(0, 2**32)) if i % 4 else (2**32 - 1 if i % 8 else 0), name=name, sample=k,
        t=float(rng.uniform(0, 2e9)) if i % 5 else float(i), xi_hat=f["xi_hat"], y=f["y"], v=f["v"], u=f["u"],
        x=f["x"], phi=f["phi"], topology_segment=int(rng.integers(0, 2**32)), neighbor_ids=ids.tolist(),
        neighbor_age=f["neighbor_age"], theta=f["theta"], run_id=big[(i + 2) % 5] if i % 2 else int(rng.integers(0, 2**63)))


def random_exchange(rng, i: int) -> wire.ExchangeSample:
    s = random_state(rng, i)
    return wire.ExchangeSample(s.agent_id, s.name, s.sample, s.t, s.theta, s.xi_hat, s.run_id)


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind == "f" or b.dtype.kind == "f":
        a, b = np.asarray(a, dtype=np.float64).view(np.uint64), np.asarray(b, dtype=np.float64).view(np.uint64)
    return a.shape == b.shape and bool(np.all(a == b))


def assert_same_state(a, b) -> None:
    for f in wire.StateSample._fields:
        x, y = getattr(a, f), getattr(b, f)
        if f in STATE_ARRAYS or f == "neighbor_ids":
            assert same_bits(np.asarray(x, dtype=np.float64 if f != "neighbor_ids" else np.uint64),
                             np.asarray(y, dtype=np.float64 if f != "neighbor_ids" else np.uint64)), f
        elif f == "t":
            assert same_bits(np.float64(x), np.float64(y)), f
        else:
            assert x == y and type(x) is type(y), (f, x, y)


def assert_same_exchange(a, b) -> None:
    for f in wire.ExchangeSample._fields:
        x, y = getattr(a, f), getattr(b, f)
        if f in ("theta", "v", "t"):
            assert same_bits(np.float64(x) if f == "t" else x, np.float64(y) if f == "t" else y), f
        else:
            assert x == y and type(x) is type(y), (f, x, y)


N_RANDOM = 300


def test_state_bytes_are_rosbags_bytes_and_decode_back(store):
    types, rng = message_types(store), np.random.default_rng(11)
    for i in range(N_RANDOM):
        s = random_state(rng, i)
        raw = cdr.encode_state(s)
        msg = state_message(types, s)
        assert raw == bytes(store.serialize_cdr(msg, wire.AGENT_STATE)), i
        back = cdr.decode_state(raw)
        assert_same_state(back, s._replace(neighbor_ids=np.asarray(s.neighbor_ids, dtype=np.uint64)))
        # rosbags reads our bytes as the same message; we read its big-endian bytes as the same sample
        assert_same_state(state_of(store.deserialize_cdr(raw, wire.AGENT_STATE)), back)
        big = bytes(store.serialize_cdr(msg, wire.AGENT_STATE, little_endian=False))
        assert big[:2] == b"\x00\x00"
        assert_same_state(cdr.decode_state(big), back)


def test_exchange_bytes_are_rosbags_bytes_and_decode_back(store):
    types, rng = message_types(store), np.random.default_rng(12)
    for i in range(N_RANDOM):
        s = random_exchange(rng, i)
        raw = cdr.encode_exchange(s)
        msg = exchange_message(types, s)
        assert raw == bytes(store.serialize_cdr(msg, wire.AGENT_EXCHANGE)), i
        back = cdr.decode_exchange(raw)
        assert_same_exchange(back, s)
        assert_same_exchange(exchange_of(store.deserialize_cdr(raw, wire.AGENT_EXCHANGE)), back)
        big = bytes(store.serialize_cdr(msg, wire.AGENT_EXCHANGE, little_endian=False))
        assert_same_exchange(cdr.decode_exchange(big), back)


def test_bytes_are_what_rclpy_serializes(store):
    # the generated typesupport (what a normal rclpy publisher puts on the wire). serialize_message can
    # return a longer buffer (consensus_core.bag.reader), so the message is its first len(ours) bytes; Fast
    # CDR skips alignment padding without writing it (whatever was in the buffer), we write zeros: any
    # byte that differs is 0 in ours and carries no field (both decoders read the same message from it)
    from rclpy.serialization import deserialize_message, serialize_message

    from consensus_agent import qos
    from consensus_interfaces.msg import AgentExchange, AgentState

    types, rng = qos.message_types(), np.random.default_rng(13)
    for i in range(60):
        s, e = random_state(rng, i), random_exchange(rng, i + 1)
        for raw, msg, cls in ((cdr.encode_state(s), state_message(types, s), AgentState),
                              (cdr.encode_exchange(e), exchange_message(types, e), AgentExchange)):
            theirs = serialize_message(msg)[:len(raw)]
            assert len(theirs) == len(raw), i
            assert all(a == 0 for a, b in zip(raw, theirs) if a != b), i
            name = wire.AGENT_STATE if cls is AgentState else wire.AGENT_EXCHANGE
            assert store.serialize_cdr(store.deserialize_cdr(theirs, name), name) == raw, i
            back = deserialize_message(raw, cls)
            if cls is AgentState:
                assert_same_state(state_of(back), cdr.decode_state(raw))
            else:
                assert_same_exchange(exchange_of(back), cdr.decode_exchange(raw))


def test_layout_of_a_known_message():
    # by hand: XCDR1 LE, offsets after the 4-byte encapsulation header
    s = wire.StateSample(agent_id=3, name="ab", sample=7, t=0.5, xi_hat=[1.0], y=[], v=[], u=[], x=[],
                         phi=[], topology_segment=9, neighbor_ids=[2], neighbor_age=[0.25], run_id=5)
    raw = cdr.encode_state(s)
    body = raw[4:]
    assert raw[:4] == b"\x00\x01\x00\x00"
    assert body[0:8] == (0).to_bytes(4, "little") + (500_000_000).to_bytes(4, "little")   # stamp 0.5 s
    assert body[8:15] == b"\x03\x00\x00\x00ab\x00"                                          # frame_id "ab\0"
    assert body[16:20] == b"\x03\x00\x00\x00"                                               # agent_id, pad to 4
    assert body[24:32] == (7).to_bytes(8, "little")                                         # sample, pad to 8
    assert np.frombuffer(body[32:40]) == 0.5 and body[40:44] == b"\x01\x00\x00\x00"        # t, len(xi_hat)
    assert np.frombuffer(body[48:56]) == 1.0                                                # xi_hat, pad to 8
    # y, v, u, x, phi, theta empty: six counts, no element alignment; then segment, ids, ages, run_id
    assert body[56:80] == b"\x00" * 24 and body[80:84] == b"\x09\x00\x00\x00"
    assert body[84:92] == b"\x01\x00\x00\x00\x02\x00\x00\x00"
    assert body[92:96] == b"\x01\x00\x00\x00" and np.frombuffer(body[96:104]) == 0.25
    assert body[104:112] == (5).to_bytes(8, "little") and len(body) == 112


def _valid(store):
    rng = np.random.default_rng(5)
    s = random_state(rng, 1)._replace(xi_hat=np.ones(3), y=np.ones(1), neighbor_ids=[1, 2],
                                      neighbor_age=[0.0, 0.0])
    e = random_exchange(rng, 2)._replace(theta=np.ones(2), v=np.ones(1))
    return (cdr.encode_state(s), cdr.decode_state), (cdr.encode_exchange(e), cdr.decode_exchange)


def _valid_estimates(store) -> tuple[int, int]:
    """What rclpy's serialize_message returns for :func:`_valid`'s two messages: their estimated lengths."""
    raws = [raw for raw, _ in _valid(store)]
    s, e = cdr.decode_state(raws[0]), cdr.decode_exchange(raws[1])
    return (cdr.estimated_length("AgentState", len(s.name.encode()) + 1, tuple(len(getattr(s, a)) for a in (
                "xi_hat", "y", "v", "u", "x", "phi", "theta", "neighbor_ids", "neighbor_age"))),
            cdr.estimated_length("AgentExchange", len(e.name.encode()) + 1, (len(e.theta), len(e.v))))


def test_every_truncation_and_oversize_is_a_named_error(store):
    for (raw, decode), estimate in zip(_valid(store), _valid_estimates(store)):
        for n in range(len(raw)):
            with pytest.raises(MessageError, match="truncated|garbled|not XCDR1"):
                decode(raw[:n])
        # padding up to 3 bytes, or up to the typesupport's estimate (what serialize_message returns): accepted
        allowed = max(3, estimate - len(raw))
        for extra in range(1, allowed + 1):
            decode(raw + b"\x00" * extra)
        for extra in (allowed + 1, allowed + 8, 100):
            with pytest.raises(MessageError, match="oversized"):
                decode(raw + b"\x00" * extra)


def test_the_estimated_length_of_a_known_message():
    # by hand, offsets after the 4-byte encapsulation header (the layout of test_layout_of_a_known_message):
    # stamp 0..8, frame_id "ab\0" 8..15, agent_id 16..20, sample 24..32, t 32..40, xi_hat count 40..44 +
    # one double 48..56; y, v, u, x, phi, theta each a count and, though empty, element alignment to 8:
    # 56..60 pad 64, 64..68 pad 72, ..., the sixth count 96..100 pad 104; topology_segment 104..108,
    # neighbor_ids count 108..112 + one uint32 112..116, neighbor_age count 116..120 + one double 120..128,
    # run_id 128..136: 136 + 4 bytes (the exact message: 112 + 4)
    assert cdr.estimated_length("AgentState", 3, (1, 0, 0, 0, 0, 0, 0, 1, 1)) == 140
    # AgentProgress has no sequence: the estimate is the message (header 8 + "ab\0" 7, agent_id at 16,
    # sample at 24, run_id at 32..40)
    assert cdr.estimated_length("AgentProgress", 3) == 44
    with pytest.raises(ValueError, match="expected one of"):
        cdr.estimated_length("Topology", 3)


def test_what_serialize_message_returns_decodes(store):
    # rclpy's serialize_message returns the typesupport's estimated length, longer than the message when a
    # float64 sequence is empty; a publisher that sends those bytes raw puts them on the wire. Every such
    # buffer decodes, to what rclpy's own deserializer reads from it, and one byte more is refused.
    from rclpy.serialization import deserialize_message, serialize_message

    from consensus_agent import qos
    from consensus_interfaces.msg import AgentExchange, AgentProgress, AgentState

    types, rng = qos.message_types(), np.random.default_rng(14)
    longer = 0
    for i in range(200):
        s, e = random_state(rng, i), random_exchange(rng, i + 1)
        p = wire.ProgressSample(agent_id=s.agent_id, name=s.name, sample=s.sample, stamp_ns=i * 10_000_000,
                                run_id=s.run_id)
        for msg, cls, decode, mine in ((state_message(types, s), AgentState, cdr.decode_state, cdr.encode_state(s)),
                                       (exchange_message(types, e), AgentExchange, cdr.decode_exchange,
                                        cdr.encode_exchange(e)),
                                       (progress_message(types, p), AgentProgress, cdr.decode_progress,
                                        cdr.encode_progress(p))):
            raw = serialize_message(msg)
            longer += len(raw) > len(mine) + 3
            back = decode(mine)
            counts = () if cls is AgentProgress else tuple(
                len(a) for a in ((back.xi_hat, back.y, back.v, back.u, back.x, back.phi, back.theta,
                                  back.neighbor_ids, back.neighbor_age) if cls is AgentState else (back.theta, back.v)))
            assert cdr.estimated_length(cls.__name__, len(back.name.encode()) + 1, counts) == len(raw)
            back = decode(raw)
            theirs = deserialize_message(raw, cls)
            if cls is AgentState:
                assert_same_state(back, state_of(theirs))
            elif cls is AgentExchange:
                assert_same_exchange(back, exchange_of(theirs))
            else:
                assert back == cdr.decode_progress(mine) == p
            with pytest.raises(MessageError, match="oversized"):
                decode(raw + b"\x00" * max(1, len(mine) + 4 - len(raw)))
    assert longer > 100          # the case this is about (an empty float64 sequence) is common here


def test_garbled_bytes_are_refused_or_decoded_never_a_traceback(store):
    rng = np.random.default_rng(6)
    for raw, decode in _valid(store):
        for _ in range(1500):
            b = bytearray(raw)
            for pos in rng.integers(0, len(b), size=rng.integers(1, 4)):
                b[pos] = int(rng.integers(0, 256))
            try:
                decode(bytes(b))
            except MessageError:
                pass
        for junk in (b"", b"\x00", bytes(range(256)), rng.bytes(300), b"\x00\x01\x00\x00" + rng.bytes(40)):
            try:
                decode(junk)
            except MessageError:
                pass


@pytest.mark.parametrize("patch, match", [
    (lambda b: b"\x00\x07" + b[2:], "not XCDR1"),                                   # another encapsulation
    (lambda b: b[:12] + (2**32 - 1).to_bytes(4, "little") + b[16:], "frame_id of"),  # frame_id length
    (lambda b: b[:12] + b"\x00\x00\x00\x00" + b[16:], "frame_id of 0"),             # no NUL at all
    (lambda b: b[:18] + b"\x01" + b[19:], "NUL-terminated"),                        # "ab" + 0x01
    (lambda b: b[:16] + b"\xff" + b[17:], "UTF-8"),                                 # 0xff b \0
    (lambda b: b[:44] + (2**32 - 1).to_bytes(4, "little") + b[48:], "xi_hat of 4294967295"),
])
def test_specific_garbling_names_what_is_wrong(patch, match):
    s = wire.StateSample(agent_id=3, name="ab", sample=7, t=0.5, xi_hat=[1.0], y=[], v=[], u=[], x=[], phi=[])
    with pytest.raises(MessageError, match=match):
        cdr.decode_state(patch(cdr.encode_state(s)))
    sample, problem = cdr.STATE.or_reason(patch(cdr.encode_state(s)))
    assert sample is None and problem[0] == "malformed" and "malformed" in wire.REJECT_REASONS


@pytest.mark.parametrize("change, match", [
    ({"agent_id": -1}, "out of the range"),
    ({"agent_id": 2**32}, "out of the range"),
    ({"run_id": 2**64}, "out of the range"),
    ({"sample": -1}, "out of the range"),
    ({"neighbor_ids": [2**32], "neighbor_age": [0.0]}, "out of the range"),
    ({"neighbor_ids": [1, 2], "neighbor_age": [0.0]}, "neighbor_age has 1 entries"),
    ({"t": -1.0}, "header stamp"),
    ({"t": math.nan}, "header stamp"),
    ({"name": "a\x00b"}, "NUL"),
])
def test_unencodable_samples_are_named_errors(change, match):
    s = wire.StateSample(agent_id=3, name="ab", sample=7, t=0.5, xi_hat=[1.0], y=[], v=[], u=[], x=[], phi=[])
    with pytest.raises(MessageError, match=match):
        cdr.encode_state(s._replace(**change))


def test_decoded_arrays_are_read_only_views():
    s = wire.StateSample(agent_id=3, name="ab", sample=7, t=0.5, xi_hat=[1.0, 2.0], y=[3.0], v=[], u=[], x=[],
                         phi=[])
    back = cdr.decode_state(cdr.encode_state(s))
    assert not back.xi_hat.flags.writeable and not back.v.flags.writeable
    with pytest.raises(ValueError):
        back.xi_hat[0] = 5.0


def test_a_layout_read_before_is_reused_only_for_the_same_counts():
    # two messages of the same total length and frame_id length whose counts differ (xi_hat 2 + y 1 vs
    # xi_hat 1 + y 2): after the first, the second must not be read with the first's layout
    base = dict(agent_id=3, name="ab", sample=7, t=0.5, v=[], u=[], x=[], phi=[])
    one = cdr.encode_state(wire.StateSample(xi_hat=[1.0, 2.0], y=[3.0], **base))
    two = cdr.encode_state(wire.StateSample(xi_hat=[4.0], y=[5.0, 6.0], **base))
    assert len(one) == len(two)
    for raw, xi, y in ((one, [1.0, 2.0], [3.0]), (two, [4.0], [5.0, 6.0]), (one, [1.0, 2.0], [3.0]),
                       (two, [4.0], [5.0, 6.0])):
        s = cdr.decode_state(raw)
        assert s.xi_hat.tolist() == xi and s.y.tolist() == y and s.name == "ab" and s.sample == 7
        assert_same_state(s, cdr.decode_state(memoryview(raw)))      # memoryviews: never the cached layout
    # a frame_id garbled after its layout was learnt is still refused by name
    bad = one[:17] + b"\xff" + one[18:]
    with pytest.raises(MessageError, match="UTF-8"):
        cdr.decode_state(bad)


def test_one_bytes_object_handed_to_several_receivers_decodes_as_every_copy_of_it(store):
    # the process-local bus hands the same bytes object to each co-hosted receiver in a row; whatever
    # the decoder keeps between calls, every result must be the message rosbags reads from those bytes,
    # in any order of objects (repeats, alternation, copies, memoryviews, layouts of equal length)
    rng = np.random.default_rng(11)
    base = [random_state(rng, i) for i in range(3)]
    # pairs of one layout (same length, same counts), different contents
    samples = [s for b in base for s in (b, b._replace(sample=b.sample ^ 1, xi_hat=_floats(rng, len(b.xi_hat)),
                                                         y=_floats(rng, len(b.y))))]
    states = [cdr.encode_state(s) for s in samples]
    exchanges = [cdr.encode_exchange(wire.ExchangeSample(s.agent_id, s.name, s.sample, s.t, s.theta, s.xi_hat,
                                                         s.run_id)) for s in samples]
    assert len(states[0]) == len(states[1]) and states[0] != states[1]
    for k in [0, 0, 0, 1, 0, 1, 1, 2, 3, 2, 4, 5, 5, 0]:
        want_s = state_of(store.deserialize_cdr(states[k], wire.AGENT_STATE))
        want_x = exchange_of(store.deserialize_cdr(exchanges[k], wire.AGENT_EXCHANGE))
        for raw in (states[k], bytes(bytearray(states[k])), memoryview(states[k]), states[k]):
            assert_same_state(cdr.decode_state(raw), want_s)
        for raw in (exchanges[k], bytes(bytearray(exchanges[k])), memoryview(exchanges[k]), exchanges[k]):
            assert_same_exchange(cdr.decode_exchange(raw), want_x)
