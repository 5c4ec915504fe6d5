"""``AgentState`` and ``AgentExchange`` as their CDR bytes: the hot path of the distributed runtime
(and the small ``AgentProgress``, read from raw subscriptions too, so that no garbage is parsed by rclpy).

The agent node publishes these bytes raw and its neighbour links (and the monitor, and the topology
manager when it tracks progress) subscribe with ``raw=True`` and decode them here, so no rclpy
message object is built or parsed per sample. The bytes are the ones rclpy / Fast DDS would put on the
wire for the same message (XCDR1, plain CDR): a 4-byte encapsulation header (``00 01`` little endian,
``00 00`` big endian, two option bytes), then the fields in the order of the ``.msg`` file, each
aligned to its size (8 at most) relative to the end of that header. A ``string`` is a uint32 length
including the terminating NUL, then the bytes and the NUL; a ``T[]`` a uint32 count, then (when the
count is not 0) the elements, aligned to their size. Every other ROS tool sees a normal message
(``docs/topics.md``); the tests compare these bytes with rosbags' ``serialize_cdr`` and rclpy's
``serialize_message``.

:func:`encode_state` / :func:`encode_exchange` write little-endian CDR from a
:class:`~consensus_core.wire.StateSample` / :class:`~consensus_core.wire.ExchangeSample` with one
precompiled :class:`struct.Struct` per layout (the agent's name and the array lengths: constant over a
run). :func:`decode_state` / :func:`decode_exchange` read either byte order back into a sample (arrays
are read-only numpy views of the bytes, scalars Python ints and floats) and check every length against
the bytes: a truncated, oversized or garbled message raises :class:`~consensus_core.errors.MessageError`
(never an ``IndexError`` or ``struct.error``); :class:`Codec` (one per message type, :data:`STATE`, :data:`EXCHANGE`, :data:`PROGRESS`) pairs them and turns
that into the receiver's rejection reason ``malformed`` (:data:`consensus_core.wire.REJECT_REASONS`).

Trailing bytes after the last field are accepted and ignored up to the larger of 3 (final alignment
padding, what rosbags' ``deserialize_cdr`` accepts) and the length the Fast DDS typesupport estimates
for the message (:func:`estimated_length`): rclpy's ``serialize_message`` returns a buffer of exactly
that length, which aligns the elements of every sequence even when it is empty (Fast CDR does not), so
up to 4 bytes per empty float64 sequence and the alignment they shift; a publisher that sends those
bytes raw sends them on the wire too. More than that makes the message ``oversized`` (malformed): no
serializer we know writes it. rclpy's own deserializer ignores any number of trailing bytes; the bound
is what keeps a garbled count that shortens the message from passing as a well-formed one.

This module never imports rclpy.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from .errors import MessageError
from .wire import AGENT_EXCHANGE, AGENT_PROGRESS, AGENT_STATE, ExchangeSample, ProgressSample, StateSample

__all__ = [
    "ENCAPSULATION_LE",
    "MAX_TRAILING",
    "estimated_length",
    "encode_state",
    "decode_state",
    "encode_exchange",
    "decode_exchange",
    "encode_progress",
    "decode_progress",
    "Codec",
    "STATE",
    "EXCHANGE",
    "PROGRESS",
    "CODECS",
]

#: XCDR1 (plain CDR) little endian, options 0
ENCAPSULATION_LE = b"\x00\x01\x00\x00"
#: bytes always accepted (and ignored) after the last field: final alignment padding (more only up to
#: :func:`estimated_length`)
MAX_TRAILING = 3

# field kinds, in .msg order after the header (name, kind); kind: struct code of a scalar, or "[" + code
_STATE_FIELDS = (("agent_id", "I"), ("sample", "Q"), ("t", "d"), ("xi_hat", "[d"), ("y", "[d"), ("v", "[d"),
                 ("u", "[d"), ("x", "[d"), ("phi", "[d"), ("theta", "[d"), ("topology_segment", "I"),
                 ("neighbor_ids", "[I"), ("neighbor_age", "[d"), ("run_id", "Q"))
_EXCHANGE_FIELDS = (("agent_id", "I"), ("sample", "Q"), ("t", "d"), ("theta", "[d"), ("v", "[d"),
                    ("run_id", "Q"))
_SIZE = {"I": 4, "Q": 8, "d": 8}
_PROGRESS_FIELDS = (("agent_id", "I"), ("sample", "Q"), ("run_id", "Q"))
_FIELDS_OF = {"AgentState": _STATE_FIELDS, "AgentExchange": _EXCHANGE_FIELDS, "AgentProgress": _PROGRESS_FIELDS}
_STATE_ARRAYS = tuple(n for n, k in _STATE_FIELDS if k[0] == "[")    # xi_hat .. theta, neighbor_ids, neighbor_age
_EXCHANGE_ARRAYS = tuple(n for n, k in _EXCHANGE_FIELDS if k[0] == "[")


# ------------------------------------------------------------------------------------------------
# encoding
# ------------------------------------------------------------------------------------------------
def _layout(fields: tuple, name_len: int, lengths: tuple[int, ...]) -> struct.Struct:
    """The little-endian struct of one message layout: encapsulation, stamp, frame_id of ``name_len``
    bytes (NUL included), then ``fields`` with the sequence counts ``lengths``; padding bytes are 0."""
    fmt = ["<4siII", f"{name_len}s"]
    pos = 12 + name_len                     # relative to the end of the encapsulation header
    counts = iter(lengths)

    def put(code: str, count: int = 1) -> None:
        nonlocal pos
        pad = -pos % _SIZE[code]
        fmt.append(f"{pad}x{count}{code}" if pad else f"{count}{code}")
        pos += pad + count * _SIZE[code]

    for _, kind in fields:
        if kind[0] == "[":
            put("I")
            n = next(counts)
            if n:
                put(kind[1], n)
        else:
            put(kind)
    return struct.Struct("".join(fmt))


def _estimated_end(fields: tuple, name_len: int, counts: tuple[int, ...]) -> int:
    """Where the typesupport's size estimate ends (relative to the end of the encapsulation header): the
    layout of :func:`_layout`, except that a sequence's elements are aligned even when it has none."""
    pos = 12 + name_len
    it = iter(counts)
    for _, kind in fields:
        if kind[0] == "[":
            pos += -pos % 4 + 4
            size = _SIZE[kind[1]]
            pos += -pos % size + next(it) * size
        else:
            size = _SIZE[kind]
            pos += -pos % size + size
    return pos


def estimated_length(kind: str, name_len: int, counts: tuple[int, ...] = ()) -> int:
    """The byte length rclpy's ``serialize_message`` returns for a message (encapsulation included): the
    Fast DDS typesupport's estimate (``get_serialized_size``), which the tests compare with rclpy.

    ``kind``: ``"AgentState"``, ``"AgentExchange"`` or ``"AgentProgress"``; ``name_len``: the frame_id's
    bytes, NUL included; ``counts``: the sequence lengths in field order (none for AgentProgress).
    """
    fields = _FIELDS_OF.get(kind)
    if fields is None:
        raise ValueError(f"expected one of {sorted(_FIELDS_OF)}, found {kind!r}")
    return 4 + _estimated_end(fields, name_len, tuple(counts))


_LAYOUTS: dict[tuple, struct.Struct] = {}


def _struct(fields: tuple, name: bytes, lengths: tuple[int, ...]) -> struct.Struct:
    key = (fields is _EXCHANGE_FIELDS, len(name), lengths)
    s = _LAYOUTS.get(key)
    if s is None:
        if len(_LAYOUTS) > 4096:            # a run has a handful; never grow without bound
            _LAYOUTS.clear()
        s = _LAYOUTS[key] = _layout(fields, len(name), lengths)
    return s


def _stamp(s, kind: str, t: float) -> tuple[int, int]:
    if 0.0 <= t < 2.0**31:                      # not NaN
        ns = round(t * 1e9)
        if ns < 2**31 * 1_000_000_000:
            return divmod(ns, 1_000_000_000)
    raise MessageError(f"agent {s.name!r} sample {s.sample}: {kind}: t = {t!r} s cannot be a header stamp "
                       "(expected 0 <= t < 2^31 s)")


def _name(s) -> bytes:
    name = s.name.encode("utf-8")
    if b"\x00" in name:
        raise MessageError(f"agent {s.name!r}: a name with a NUL byte cannot be a frame_id")
    return name + b"\x00"


def _pack(layout: struct.Struct, s, kind: str, args: list) -> bytes:
    try:
        return layout.pack(*args)
    except (struct.error, OverflowError, TypeError) as exc:
        raise MessageError(f"agent {s.name!r} sample {s.sample}: {kind}: a field out of the range of its "
                           f"type: {exc}") from None


def _floats(values: Any) -> list:
    """``values`` as a list of Python floats (a 1-D float ndarray, the agent's own, directly)."""
    if type(values) is np.ndarray and values.ndim == 1 and values.dtype == _F64:
        return values.tolist()
    return np.asarray(values, dtype=np.float64).ravel().tolist()


_F64 = np.dtype(np.float64)


def encode_state(s: StateSample) -> bytes:
    """The CDR bytes (XCDR1, little endian) of ``AgentState`` ``s``: header.stamp = t_k rounded to ns,
    header.frame_id = the agent's name."""
    t = float(s.t)
    sec, nsec = _stamp(s, "AgentState", t)
    xi_hat, y, v, u, x, phi, theta = (_floats(s.xi_hat), _floats(s.y), _floats(s.v), _floats(s.u), _floats(s.x),
                                      _floats(s.phi), _floats(s.theta))
    ids = s.neighbor_ids
    ids = ids.tolist() if type(ids) is np.ndarray else list(ids)
    ages = _floats(s.neighbor_age)
    if len(ages) != len(ids):
        raise MessageError(f"agent {s.name!r} sample {s.sample}: AgentState: neighbor_age has {len(ages)} "
                           f"entries, neighbor_ids {len(ids)}")
    name = _name(s)
    layout = _struct(_STATE_FIELDS, name, (len(xi_hat), len(y), len(v), len(u), len(x), len(phi), len(theta),
                                           len(ids), len(ages)))
    args = [ENCAPSULATION_LE, sec, nsec, len(name), name, s.agent_id, s.sample, t,
            len(xi_hat), *xi_hat, len(y), *y, len(v), *v, len(u), *u, len(x), *x, len(phi), *phi,
            len(theta), *theta, s.topology_segment, len(ids), *ids, len(ages), *ages, s.run_id]
    return _pack(layout, s, "AgentState", args)


def encode_exchange(s: ExchangeSample) -> bytes:
    """The CDR bytes (XCDR1, little endian) of ``AgentExchange`` ``s`` (stamp t_k, frame_id the name)."""
    t = float(s.t)
    sec, nsec = _stamp(s, "AgentExchange", t)
    theta, v = _floats(s.theta), _floats(s.v)
    name = _name(s)
    layout = _struct(_EXCHANGE_FIELDS, name, (len(theta), len(v)))
    args = [ENCAPSULATION_LE, sec, nsec, len(name), name, s.agent_id, s.sample, t, len(theta), *theta,
            len(v), *v, s.run_id]
    return _pack(layout, s, "AgentExchange", args)


def encode_progress(s: ProgressSample) -> bytes:
    """The CDR bytes (XCDR1, little endian) of ``AgentProgress`` ``s`` (stamp ``s.stamp_ns``, frame_id the
    name): header, then agent_id (uint32), sample and run_id (uint64, aligned to 8)."""
    ns = int(s.stamp_ns)
    if not 0 <= ns < 2**31 * 1_000_000_000:
        raise MessageError(f"agent {s.name!r} sample {s.sample}: AgentProgress: stamp {ns} ns cannot be a header "
                           "stamp (expected 0 <= t < 2^31 s)")
    sec, nsec = divmod(ns, 1_000_000_000)
    name = _name(s)
    pos = 12 + len(name)                     # relative to the end of the encapsulation header
    pad_id = -pos % 4
    pos += pad_id + 4
    pad_sample = -pos % 8
    layout = struct.Struct(f"<4siII{len(name)}s{pad_id}xI{pad_sample}xQQ")
    return _pack(layout, s, "AgentProgress", [ENCAPSULATION_LE, sec, nsec, len(name), name, s.agent_id, s.sample,
                                              s.run_id])


# ------------------------------------------------------------------------------------------------
# decoding
# ------------------------------------------------------------------------------------------------
class _Order:
    """The precompiled readers of one byte order."""

    def __init__(self, e: str) -> None:
        self.head = struct.Struct(e + "iII")                    # stamp.sec, stamp.nanosec, frame_id length
        self.u32 = struct.Struct(e + "I")
        self.u64 = struct.Struct(e + "Q")
        self.id_sample_t = (struct.Struct(e + "I4xQd"), struct.Struct(e + "IQd"))   # agent_id at 8k, 8k + 4
        self.f64 = np.dtype(e + "f8")
        self.u32_array = np.dtype(e + "u4")
        self.state_1 = (self.f64,) * 7                        # xi_hat .. theta
        self.state_2 = (self.u32_array, self.f64)              # neighbor_ids, neighbor_age
        self.exchange = (self.f64,) * 2                       # theta, v


_ORDERS = {1: _Order("<"), 0: _Order(">")}
_EMPTY_F64 = np.zeros(0)
_EMPTY_F64.flags.writeable = False
_EMPTY_U32 = np.zeros(0, dtype=np.uint32)
_EMPTY_U32.flags.writeable = False


class _Reader:
    """A cursor over one message's bytes; every read is bounds-checked (:class:`MessageError`)."""

    __slots__ = ("buf", "n", "pos", "o", "what", "name_len")

    def __init__(self, data: Any, what: str) -> None:
        try:
            buf = memoryview(data)
        except TypeError:
            raise MessageError(f"{what}: expected CDR bytes, found {type(data).__name__}") from None
        if buf.ndim != 1 or buf.itemsize != 1:
            buf = buf.cast("B")
        n = len(buf)
        if n < 16:
            raise MessageError(f"{what}: truncated: {n} bytes, less than an encapsulation header and a stamp")
        if buf[0] != 0 or buf[1] not in _ORDERS:
            raise MessageError(f"{what}: not XCDR1 (plain CDR): encapsulation {bytes(buf[:4]).hex(' ')}")
        self.buf, self.n, self.o, self.what = buf[4:], n - 4, _ORDERS[buf[1]], what

    def fail(self, detail: str):
        raise MessageError(f"{self.what}: {detail}")

    def header(self) -> tuple[int, int, str]:
        """stamp (sec, nanosec) and frame_id; leaves the cursor after the string."""
        sec, nsec, size = self.o.head.unpack_from(self.buf, 0)
        end = 12 + size
        if size == 0 or end > self.n:
            self.fail(f"truncated or garbled: frame_id of {size} bytes at offset 12 of {self.n}")
        if self.buf[end - 1] != 0:
            self.fail("garbled: frame_id not NUL-terminated")
        try:
            name = str(self.buf[12:end - 1], "utf-8")
        except UnicodeDecodeError as exc:
            self.fail(f"garbled: frame_id is not UTF-8 ({exc.reason})")
        self.pos, self.name_len = end, size
        return sec, nsec, name

    def id_sample_t(self) -> tuple[int, int, float]:
        p = (self.pos + 3) & ~3
        s = self.o.id_sample_t[(p >> 2) & 1]
        if p + s.size > self.n:
            self.fail(f"truncated: {self.n} bytes, agent_id/sample/t end at {p + s.size}")
        self.pos = p + s.size
        return s.unpack_from(self.buf, p)

    def scalar(self, st: struct.Struct, field: str):
        size = st.size
        p = (self.pos + size - 1) & -size
        if p + size > self.n:
            self.fail(f"truncated: {self.n} bytes, {field} ends at {p + size}")
        self.pos = p + size
        return st.unpack_from(self.buf, p)[0]

    def finish(self, fields: tuple, counts: tuple[int, ...] = ()) -> None:
        """The bytes after the last field are padding: at most 3, or up to the typesupport's estimate."""
        extra = self.n - self.pos
        if extra > MAX_TRAILING:
            allowed = _estimated_end(fields, self.name_len, counts) - self.pos
            if extra > allowed:
                self.fail(f"oversized: {extra} bytes after the last field (at most {max(allowed, MAX_TRAILING)} "
                          "of padding for this layout)")


def _arrays(r: _Reader, pos: int, dtypes: tuple, names: tuple) -> tuple[list, int]:
    """The sequences ``names`` (element types ``dtypes``) from ``pos`` on: one loop, every length checked."""
    buf, n, u32 = r.buf, r.n, r.o.u32.unpack_from
    out = []
    for dtype, field in zip(dtypes, names):
        pos = (pos + 3) & ~3
        if pos + 4 > n:
            r.fail(f"truncated: {n} bytes, the length of {field} ends at {pos + 4}")
        (count,) = u32(buf, pos)
        pos += 4
        if not count:
            out.append(_EMPTY_U32 if dtype.kind == "u" else _EMPTY_F64)
            continue
        size = dtype.itemsize
        pos = (pos + size - 1) & -size
        end = pos + count * size
        if end > n:
            r.fail(f"truncated or garbled: {field} of {count} entries ends at {end}, beyond {n} bytes")
        out.append(np.frombuffer(buf, dtype, count, pos))
        pos = end
    return out, pos


class _Plan(NamedTuple):
    """The layout of one message as read before (byte order, frame_id length, sequence counts, total
    length): one struct reads every scalar, the frame_id and every count; ``check`` picks the counts, which
    must be ``counts`` for the layout to hold; ``arrays``: (dtype, count, offset, empty) per sequence."""

    st: struct.Struct
    check: Callable[[tuple], tuple]
    counts: tuple
    arrays: tuple
    scalars: Callable[[tuple], tuple]


def _plan(fields: tuple, o: _Order, e: str, name_len: int, counts: tuple[int, ...]) -> _Plan:
    fmt = [e, "4xiII", f"{name_len}s"]
    pos, index = 12 + name_len, 4             # body offset; values: sec, nsec, length, name
    count_at, scalar_at, arrays = [], [], []
    it = iter(counts)

    def put(code: str, size: int, count: int, read: bool) -> None:
        nonlocal pos
        pad = -pos % size
        fmt.append(f"{pad}x" if pad else "")
        fmt.append(f"{count}{code}" if read else f"{count * size}x")
        pos += pad + count * size

    for _, kind in fields:
        if kind[0] == "[":
            put("I", 4, 1, True)
            count_at.append(index)
            index += 1
            c = next(it)
            dtype = o.u32_array if kind[1] == "I" else o.f64
            empty = _EMPTY_U32 if kind[1] == "I" else _EMPTY_F64
            if c:
                put("", dtype.itemsize, c, False)
                arrays.append((dtype, c, 4 + pos - c * dtype.itemsize, empty))
            else:
                arrays.append((dtype, 0, 0, empty))
        else:
            put(kind, _SIZE[kind], 1, True)
            scalar_at.append(index)
            index += 1
    return _Plan(struct.Struct("".join(fmt)), operator.itemgetter(*count_at), tuple(counts), tuple(arrays),
                 operator.itemgetter(3, *scalar_at))


_PLANS: dict[tuple, _Plan] = {}


def _fast(kind: int, data: Any) -> tuple | None:
    """``(name, scalars, arrays)`` of ``data`` when it has the layout of a message read before, else None."""
    if type(data) is not bytes or len(data) < 16:
        return None
    plan = _PLANS.get((kind, len(data), data[:2], data[12:16]))
    if plan is None:
        return None
    values = plan.st.unpack_from(data)
    if plan.check(values) != plan.counts:
        return None
    scalars = plan.scalars(values)
    name = scalars[0]
    if name[-1] != 0:
        return None                             # the full decoder says what is wrong
    try:
        name = str(name[:-1], "utf-8")
    except UnicodeDecodeError:
        return None
    return name, scalars, [np.frombuffer(data, dtype, c, off) if c else empty for dtype, c, off, empty in plan.arrays]


def _learn(kind: int, fields: tuple, data: Any, r: _Reader, counts: tuple) -> None:
    if type(data) is not bytes:
        return
    if len(_PLANS) > 4096:                      # a run has a handful; never grow without bound
        _PLANS.clear()
    e = "<" if data[1] else ">"
    (size,) = r.o.u32.unpack_from(data, 12)
    _PLANS[(kind, len(data), data[:2], data[12:16])] = _plan(fields, r.o, e, size, counts)


#: the newest bytes decoded per kind and their sample: the process-local bus
#: (consensus_agent.local_bus) hands one ``bytes`` object to every co-hosted subscriber in a row,
#: so each is decoded once per process, not once per receiver (bytes are immutable and the
#: sample's arrays are read-only views of them, so sharing the result is safe)
_LAST: list[tuple[Any, Any]] = [(None, None), (None, None)]


def _remember(kind: int, data: Any, sample: Any) -> Any:
    """``sample``, kept as kind ``kind``'s newest decode when ``data`` is ``bytes`` (immutable)."""
    if type(data) is bytes:
        _LAST[kind] = (data, sample)
    return sample


def decode_state(data: Any) -> StateSample:
    """The :class:`~consensus_core.wire.StateSample` of the CDR bytes of an ``AgentState`` (XCDR1, either
    byte order; no content checks: see :func:`consensus_core.wire.check_state`).

    Arrays are read-only views of ``data`` (``neighbor_ids`` a uint32 array). Raises
    :class:`~consensus_core.errors.MessageError` for bytes that are not such a message (truncated, a
    length beyond the bytes, more trailing bytes than :func:`estimated_length` allows (at least
    :data:`MAX_TRAILING`), a frame_id that is not a
    NUL-terminated UTF-8 string, another encapsulation).

    ``bytes`` of a layout (byte order, frame_id length, array lengths, total length) read before are read
    with that layout's one precompiled struct, after checking that their counts are the layout's.
    """
    if data is _LAST[0][0]:
        return _LAST[0][1]
    fast = _fast(0, data)
    if fast is not None:
        name, (_, agent_id, sample, t, segment, run_id), (xi_hat, y, v, u, x, phi, theta, ids, ages) = fast
        return _remember(0, data, StateSample(agent_id, name, sample, t, xi_hat, y, v, u, x, phi, segment, ids,
                                              ages, theta, run_id))
    r = _Reader(data, "AgentState")
    _, _, name = r.header()
    agent_id, sample, t = r.id_sample_t()
    o = r.o
    first, r.pos = _arrays(r, r.pos, o.state_1, _STATE_ARRAYS[:7])
    segment = r.scalar(o.u32, "topology_segment")
    (ids, ages), r.pos = _arrays(r, r.pos, o.state_2, _STATE_ARRAYS[7:])
    run_id = r.scalar(o.u64, "run_id")
    counts = tuple(len(a) for a in (*first, ids, ages))
    r.finish(_STATE_FIELDS, counts)
    _learn(0, _STATE_FIELDS, data, r, counts)
    xi_hat, y, v, u, x, phi, theta = first
    return StateSample(agent_id, name, sample, t, xi_hat, y, v, u, x, phi, segment, ids, ages, theta, run_id)


def decode_exchange(data: Any) -> ExchangeSample:
    """The :class:`~consensus_core.wire.ExchangeSample` of the CDR bytes of an ``AgentExchange`` (see
    :func:`decode_state`; checks: :func:`consensus_core.wire.check_exchange`)."""
    if data is _LAST[1][0]:
        return _LAST[1][1]
    fast = _fast(1, data)
    if fast is not None:
        name, (_, agent_id, sample, t, run_id), (theta, v) = fast
        return _remember(1, data, ExchangeSample(agent_id, name, sample, t, theta, v, run_id))
    r = _Reader(data, "AgentExchange")
    _, _, name = r.header()
    agent_id, sample, t = r.id_sample_t()
    (theta, v), r.pos = _arrays(r, r.pos, r.o.exchange, _EXCHANGE_ARRAYS)
    run_id = r.scalar(r.o.u64, "run_id")
    r.finish(_EXCHANGE_FIELDS, (len(theta), len(v)))
    _learn(1, _EXCHANGE_FIELDS, data, r, (len(theta), len(v)))
    return ExchangeSample(agent_id, name, sample, t, theta, v, run_id)


def decode_progress(data: Any) -> ProgressSample:
    """The :class:`~consensus_core.wire.ProgressSample` of the CDR bytes of an ``AgentProgress`` (either byte
    order; :class:`~consensus_core.errors.MessageError` as :func:`decode_state`; checks:
    :func:`consensus_core.wire.check_progress`)."""
    r = _Reader(data, "AgentProgress")
    sec, nsec, name = r.header()
    agent_id = r.scalar(r.o.u32, "agent_id")
    sample = r.scalar(r.o.u64, "sample")
    run_id = r.scalar(r.o.u64, "run_id")
    r.finish(_PROGRESS_FIELDS)
    return ProgressSample(agent_id, name, sample, sec * 1_000_000_000 + nsec, run_id)


class Codec(NamedTuple):
    """The one codec of a message type: its sample record and CDR bytes, both ways (:data:`STATE`,
    :data:`EXCHANGE`, :data:`PROGRESS`; the receivers, :class:`consensus_core.receiver.Receiver`, decode
    with it)."""

    msgtype: str
    encode: Callable[[Any], bytes]
    decode: Callable[[Any], Any]

    def or_reason(self, data: Any) -> tuple[Any, tuple[str, str] | None]:
        """``(sample, None)``, or ``(None, ("malformed", detail))`` for bytes :attr:`decode` refuses."""
        try:
            return self.decode(data), None
        except MessageError as exc:
            return None, ("malformed", str(exc))


STATE = Codec(AGENT_STATE, encode_state, decode_state)
EXCHANGE = Codec(AGENT_EXCHANGE, encode_exchange, decode_exchange)
PROGRESS = Codec(AGENT_PROGRESS, encode_progress, decode_progress)
#: the codec of each message type read and written as bytes
CODECS = {c.msgtype: c for c in (STATE, EXCHANGE, PROGRESS)}
