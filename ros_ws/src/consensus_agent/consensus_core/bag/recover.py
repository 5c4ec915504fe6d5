"""Salvage a bag whose recording process died (SIGKILL, OOM, power): rewrite it as a complete bag.

Such a bag directory has no ``metadata.yaml`` and an unfinished storage file (see the facts in
:mod:`consensus_core.bag.writer`):

* MCAP: header, then complete chunk/message-index records, possibly a truncated last record, no
  summary and no footer. :func:`recover_bag` parses the records itself (the MCAP record layout of
  the MCAP specification), keeps every message of every complete chunk (and complete top-level
  message records) and stops at the first truncated or malformed record.
* sqlite3: the database plus its ``-wal`` (or ``-journal``) file. The files are copied to a temporary
  directory and opened read-write there, which lets SQLite replay committed WAL frames or roll a hot
  journal back; every committed message is then read out. The source files are not modified.

The salvaged messages, connections and embedded definitions are written with rosbags' ``Writer`` to
a new bag (same storage), and ``experiment.yaml`` is copied along.
"""

from __future__ import annotations

import shutil
import sqlite3
import struct
import sys
import tempfile
from pathlib import Path
from typing import NamedTuple

from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

if sys.version_info >= (3, 14):  # pragma: no cover
    from compression import zstd
else:
    from backports import zstd

from ..errors import BagError
from .jazzy import JazzyWriter
from .sidecar import SIDECAR_NAME

__all__ = ["RecoveryReport", "needs_recovery", "recover_bag"]

_MCAP_MAGIC = b"\x89MCAP0\r\n"


class RecoveryReport(NamedTuple):
    """What :func:`recover_bag` salvaged."""

    source: Path
    output: Path
    storage: str
    message_count: int
    topic_counts: dict[str, int]
    discarded_bytes: int  # MCAP: bytes after the last complete record; sqlite3: 0


class _Conn(NamedTuple):
    topic: str
    msgtype: str
    msgdef: str
    encoding: str  # "ros2msg" / "ros2idl"
    serialization_format: str
    qos: list[Qos]
    rihs01: str


def _storage_file(bag: Path) -> tuple[str, Path]:
    files = sorted(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3"))
    if len(files) != 1:
        raise BagError(
            f"{bag}: expected exactly one .mcap or .db3 storage file, found {[p.name for p in files]}"
        )
    return ("mcap" if files[0].suffix == ".mcap" else "sqlite3"), files[0]


def needs_recovery(bag: str | Path) -> bool:
    """True for a bag directory with a storage file but no ``metadata.yaml``."""
    bag = Path(bag)
    if not bag.is_dir() or (bag / "metadata.yaml").exists():
        return False
    return any(p.suffix in (".mcap", ".db3") for p in bag.iterdir())


def _parse_qos(text: str) -> list[Qos]:
    try:
        from rosbags.rosbag2.metadata import parse_qos  # noqa: PLC0415 (internal module of rosbags)
    except ImportError:  # pragma: no cover
        return []
    try:
        return parse_qos(text)
    except Exception:  # noqa: BLE001 (QoS is informative; a salvaged bag is more useful without it)
        return []


def _hash(msgtype: str, msgdef: str, encoding: str) -> str:
    if encoding == "ros2idl":
        sep = "=" * 80 + "\n"
        types: dict = {}
        for part in msgdef.split(sep)[1:] if msgdef.startswith(sep) else [msgdef]:
            idl = part.split("\n", 1)[1] if part.startswith("IDL: ") else part
            types.update(get_types_from_idl(idl))
    else:
        types = get_types_from_msg(msgdef, msgtype)
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store.hash_rihs01(msgtype)


# ---------------------------------------------------------------------- MCAP


class _Truncated(Exception):
    pass


def _take(buf: memoryview, pos: int, n: int) -> tuple[memoryview, int]:
    if pos + n > len(buf):
        raise _Truncated
    return buf[pos : pos + n], pos + n


def _u(buf: memoryview, pos: int, fmt: str) -> tuple[int, int]:
    size = struct.calcsize(fmt)
    raw, pos = _take(buf, pos, size)
    return struct.unpack(fmt, raw)[0], pos


def _s(buf: memoryview, pos: int) -> tuple[str, int]:
    n, pos = _u(buf, pos, "<I")
    raw, pos = _take(buf, pos, n)
    return bytes(raw).decode(), pos


def _mcap_records(buf: memoryview):
    """Yield (op, content, start) of complete records, then ("end", None, offset of the first incomplete)."""
    pos = 0
    while pos < len(buf):
        start = pos
        try:
            op, pos = _u(buf, pos, "<B")
            n, pos = _u(buf, pos, "<Q")
            content, pos = _take(buf, pos, n)
        except _Truncated:
            yield "end", None, start
            return
        yield op, content, start
    yield "end", None, pos


def _recover_mcap(path: Path) -> tuple[dict[int, _Conn], list[tuple[int, int, bytes]], int]:
    data = memoryview(path.read_bytes())
    if len(data) < len(_MCAP_MAGIC) or bytes(data[:8]) != _MCAP_MAGIC:
        raise BagError(
            f"{path}: no MCAP header ({len(data)} bytes): nothing was flushed before the recorder died"
        )
    body = data[8:]
    schemas: dict[int, tuple[str, str, str]] = {}
    channels: dict[int, tuple[int, str, str, bytes]] = {}
    messages: list[tuple[int, int, bytes]] = []
    good_end = 0

    def handle(op: int, c: memoryview) -> None:
        if op == 0x03:
            sid, p = _u(c, 0, "<H")
            name, p = _s(c, p)
            enc, p = _s(c, p)
            sdata, p = _s(c, p)
            schemas[sid] = (name, enc, sdata)
        elif op == 0x04:
            cid, p = _u(c, 0, "<H")
            sid, p = _u(c, p, "<H")
            topic, p = _s(c, p)
            menc, p = _s(c, p)
            mlen, p = _u(c, p, "<I")
            meta, p = _take(c, p, mlen)
            channels[cid] = (sid, topic, menc, bytes(meta))
        elif op == 0x05:
            cid, p = _u(c, 0, "<H")
            _, p = _u(c, p, "<I")
            log_time, p = _u(c, p, "<Q")
            _, p = _u(c, p, "<Q")
            messages.append((cid, log_time, bytes(c[p:])))

    for op, content, start in _mcap_records(body):
        if op == "end":
            good_end = start
            break
        try:
            if op == 0x06:
                _, p = _u(content, 0, "<Q")
                _, p = _u(content, p, "<Q")
                usize, p = _u(content, p, "<Q")
                _, p = _u(content, p, "<I")
                comp, p = _s(content, p)
                clen, p = _u(content, p, "<Q")
                raw, p = _take(content, p, clen)
                if comp == "":
                    inner = memoryview(bytes(raw))
                elif comp == "zstd":
                    inner = memoryview(zstd.decompress(bytes(raw)))
                else:
                    raise BagError(f"{path}: unsupported MCAP chunk compression {comp!r}")
                if len(inner) != usize:
                    raise _Truncated
                # Parse the whole chunk before keeping any of it.
                saved = (dict(schemas), dict(channels), len(messages))
                try:
                    for iop, icontent, istart in _mcap_records(inner):
                        if iop == "end":
                            if istart != len(inner):
                                raise _Truncated
                            break
                        handle(iop, icontent)
                except _Truncated:
                    schemas.clear()
                    schemas.update(saved[0])
                    channels.clear()
                    channels.update(saved[1])
                    del messages[saved[2] :]
                    raise
            elif op in (0x03, 0x04, 0x05):
                handle(op, content)
            elif op == 0x02:  # footer: the storage file was complete, only metadata.yaml is missing
                good_end = len(body)
                break
        except (_Truncated, zstd.ZstdError, UnicodeDecodeError):
            # Complete in length but malformed inside: stop here and keep what came before.
            good_end = start
            break
    else:  # pragma: no cover (the generator always ends with "end")
        good_end = len(body)
    discarded = len(body) - good_end
    conns: dict[int, _Conn] = {}
    for cid, (sid, topic, menc, meta) in channels.items():
        name, enc, sdata = schemas.get(sid, ("", "", ""))
        if not name:
            raise BagError(f"{path}: channel {topic!r} refers to schema {sid}, which was not recorded")
        qos_text = _mcap_metadata(meta).get("offered_qos_profiles", "")
        conns[cid] = _Conn(topic, name, sdata, enc or "ros2msg", menc, _parse_qos(qos_text), _hash(name, sdata, enc))
    messages = [m for m in messages if m[0] in conns]
    return conns, messages, discarded


def _mcap_metadata(meta: bytes) -> dict[str, str]:
    buf = memoryview(meta)
    out: dict[str, str] = {}
    pos = 0
    try:
        while pos < len(buf):
            k, pos = _s(buf, pos)
            v, pos = _s(buf, pos)
            out[k] = v
    except _Truncated:
        pass
    return out


# ---------------------------------------------------------------------- sqlite3


def _recover_sqlite3(path: Path) -> tuple[dict[int, _Conn], list[tuple[int, int, bytes]], int]:
    with tempfile.TemporaryDirectory(prefix="bag-recover-") as tmp:
        copy = Path(tmp) / path.name
        for suffix in ("", "-wal", "-journal"):
            src = path.with_name(path.name + suffix)
            if src.exists():
                shutil.copyfile(src, copy.with_name(copy.name + suffix))
        try:
            db = sqlite3.connect(copy)
            try:
                # Opening read-write replays committed WAL frames / rolls a hot journal back.
                db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
                tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
                if not {"topics", "messages"} <= tables:
                    raise BagError(f"{path}: database has no topics/messages tables; not a rosbag2 sqlite3 bag")
                defs = {}
                if "message_definitions" in tables:
                    for ttype, enc, text, digest in db.execute(
                        "SELECT topic_type, encoding, encoded_message_definition, type_description_hash "
                        "FROM message_definitions ORDER BY id"
                    ):
                        defs.setdefault(ttype, (enc, text, digest))
                conns: dict[int, _Conn] = {}
                for cid, name, ttype, fmt, qos, digest in db.execute(
                    "SELECT id, name, type, serialization_format, offered_qos_profiles, type_description_hash "
                    "FROM topics ORDER BY id"
                ):
                    enc, text, _ = defs.get(ttype, ("ros2msg", "", ""))
                    rihs = digest or (_hash(ttype, text, enc) if text else "")
                    conns[cid] = _Conn(name, ttype, text, enc, fmt, _parse_qos(qos), rihs)
                messages = [
                    (cid, ts, bytes(data))
                    for cid, ts, data in db.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
                    if cid in conns
                ]
            finally:
                db.close()
        except sqlite3.DatabaseError as exc:
            raise BagError(f"{path}: cannot read the sqlite3 database: {exc}") from exc
    return conns, messages, 0


# ---------------------------------------------------------------------- entry point


def recover_bag(bag: str | Path, *, output: str | Path | None = None) -> RecoveryReport:
    """Rewrite the flushed part of an interrupted recording as a complete, readable bag.

    Parameters
    ----------
    bag
        Bag directory without ``metadata.yaml`` (the recorder died).
    output
        Directory of the new bag (must not exist); default ``<bag>-recovered`` beside the source.

    Returns
    -------
    RecoveryReport

    Raises
    ------
    BagError
        The bag is complete already, has no storage file, or nothing could be salvaged.
    """
    bag = Path(bag)
    if not bag.is_dir():
        raise BagError(f"{bag}: expected a bag directory, found {'a file' if bag.exists() else 'nothing'}")
    if (bag / "metadata.yaml").exists():
        raise BagError(f"{bag}: the bag has a metadata.yaml, i.e. it was closed properly; nothing to recover")
    storage, file = _storage_file(bag)
    out = Path(output) if output is not None else bag.with_name(bag.name + "-recovered")
    if out.exists():
        raise BagError(f"{out}: recovery output exists already; not overwriting")
    conns, messages, discarded = _recover_mcap(file) if storage == "mcap" else _recover_sqlite3(file)
    if not conns:
        raise BagError(f"{bag}: no topic was flushed to disk before the recorder died; nothing to recover")
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    counts: dict[str, int] = {c.topic: 0 for c in conns.values()}
    with JazzyWriter(out, version=9, storage_plugin=plugin) as writer:
        wconns = {
            cid: writer.add_connection(
                c.topic,
                c.msgtype,
                msgdef=c.msgdef,
                rihs01=c.rihs01 or "RIHS01_" + "0" * 64,
                serialization_format=c.serialization_format,
                offered_qos_profiles=c.qos,
            )
            for cid, c in conns.items()
        }
        for cid, ts, data in messages:
            writer.write(wconns[cid], ts, data)
            counts[conns[cid].topic] += 1
    if (bag / SIDECAR_NAME).is_file():
        shutil.copyfile(bag / SIDECAR_NAME, out / SIDECAR_NAME)
    return RecoveryReport(bag, out, storage, len(messages), counts, discarded)

