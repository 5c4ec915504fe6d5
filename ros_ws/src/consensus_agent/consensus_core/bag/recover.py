"""Salvage a bag whose recording process died (SIGKILL, OOM, power): rewrite it as a complete bag.

Such a bag directory has no ``metadata.yaml`` and an unfinished storage file (see the facts in
:mod:`consensus_core.bag.writer`). A bag whose ``metadata.yaml`` is there but whose MCAP file was cut
short afterwards (a copy or download that stopped, a full disk) is salvaged the same way: the file
lacks its end (summary, footer, closing magic) just as an unclosed one does.

* MCAP: header, then complete chunk/message-index records, possibly a truncated last record, no
  summary and no footer. :func:`recover_bag` reads the records with the ``mcap`` library's
  ``StreamReader``, keeps every message of every complete chunk (and complete top-level message
  records) and stops at the first truncated or malformed record.

  Why the library and not a parser of our own (which this module had until the measurement below):
  on the same truncated files it recovers exactly as much. Measured with a 95-message AgentState bag
  written by :class:`~consensus_core.bag.writer.BagRecorder` (flush every 10 messages: 10 chunks,
  24384 bytes), cut at every byte offset 0..24384 (24385 files): both recovered the same messages at
  every cut (1171640 in total, each one byte-identical to the original, none wrong), e.g.
  0 / 0 cut inside the magic, the header or right after it; 20 / 20 cut anywhere inside the third
  chunk (its length field, its fixed fields, mid-message, its last byte missing); 30 / 30 once the
  third chunk is complete (with or without its message index); 95 / 95 with all chunks but no
  summary, and with the complete file minus its last byte. The library needs no code of ours for
  the record layout or decompression; its ``EndOfFile`` on a record cut short (the missing padding
  read) is what makes a partial last chunk count as absent, as in our parser. (That parser is in
  this file's history, commit 4e72c5e, for re-running the comparison.)
* sqlite3: the database plus its ``-wal`` (or ``-journal``) file. The files are copied to a temporary
  directory and opened read-write there, which lets SQLite replay committed WAL frames or roll a hot
  journal back; every committed message is then read out. The source files are not modified.

The salvaged messages, connections and embedded definitions are written with rosbags' ``Writer``
(:class:`~consensus_core.bag.jazzy.JazzyWriter`) to a new bag (same storage), and ``experiment.yaml`` is copied along.
"""

from __future__ import annotations

import errno
import io
import shutil
import sqlite3
import struct
import tempfile
from pathlib import Path
from typing import NamedTuple

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from ..errors import BagError, WriteError
from .jazzy import TOPIC_TYPE_HASH_KEY, JazzyWriter
from .sidecar import SIDECAR_NAME

__all__ = ["RecoveryReport", "mcap_is_truncated", "needs_recovery", "recover_bag"]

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


def mcap_is_truncated(path: str | Path) -> bool:
    """True for an MCAP file that does not end with the MCAP magic: its summary and footer were never
    written (the recorder died) or were cut off (a copy or download stopped short, a full disk).
    A complete MCAP file starts and ends with the 8-byte magic."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            if size < 2 * len(_MCAP_MAGIC):
                return True
            f.seek(size - len(_MCAP_MAGIC))
            return f.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC
    except OSError:
        return False      # unreadable: not a question of truncation (the reader names the error)


def needs_recovery(bag: str | Path) -> bool:
    """True for a bag directory with a storage file but no ``metadata.yaml``, or with a truncated MCAP
    storage file (:func:`mcap_is_truncated`) beside its ``metadata.yaml``."""
    bag = Path(bag)
    if not bag.is_dir():
        return False
    files = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    if not (bag / "metadata.yaml").exists():
        return bool(files)
    return any(p.suffix == ".mcap" and mcap_is_truncated(p) for p in files)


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

# What a truncated or garbled MCAP file can raise from the mcap StreamReader: its own errors
# (EndOfFile, InvalidMagic, RecordLengthLimitExceeded, ...), struct/unicode errors in a garbled
# record, CRC errors (ValueError). A record cut short never reaches decompression: the reader's
# read of the record's missing tail raises EndOfFile first.
_STREAM_ERRORS: tuple[type[BaseException], ...] = (McapError, struct.error, UnicodeDecodeError, ValueError)


def _recover_mcap(path: Path) -> tuple[dict[int, _Conn], list[tuple[int, int, bytes]], int]:
    data = path.read_bytes()
    if len(data) < len(_MCAP_MAGIC) or data[:8] != _MCAP_MAGIC:
        # Beside a metadata.yaml the recorder closed the bag: the file was cut short afterwards.
        why = ("the file was cut before its first record" if (path.parent / "metadata.yaml").exists()
               else "nothing was flushed before the recorder died")
        raise BagError(f"{path}: no MCAP header ({len(data)} bytes): {why}; nothing to recover")
    stream = io.BytesIO(data)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[tuple[int, int, bytes]] = []
    good_end = len(_MCAP_MAGIC)
    try:
        # A chunk's records are yielded only after the whole chunk was read and split, and a record
        # cut short ends the stream (EndOfFile on the missing padding), so every message kept comes
        # from a complete record.
        for record in StreamReader(stream).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                messages.append((record.channel_id, record.log_time, bytes(record.data)))
            good_end = stream.tell()
    except _STREAM_ERRORS:
        pass  # the first truncated or malformed record: keep everything before it
    discarded = len(data) - good_end
    conns: dict[int, _Conn] = {}
    for cid, ch in channels.items():
        schema = schemas.get(ch.schema_id)
        if schema is None:
            raise BagError(f"{path}: channel {ch.topic!r} refers to schema {ch.schema_id}, which was not recorded")
        text = bytes(schema.data).decode()
        enc = schema.encoding or "ros2msg"
        rihs01 = ch.metadata.get(TOPIC_TYPE_HASH_KEY) or _hash(schema.name, text, enc)
        qos = _parse_qos(ch.metadata.get("offered_qos_profiles", ""))
        conns[cid] = _Conn(ch.topic, schema.name, text, enc, ch.message_encoding, qos, rihs01)
    messages = [m for m in messages if m[0] in conns]
    return conns, messages, discarded


# ---------------------------------------------------------------------- sqlite3


def _recover_sqlite3(path: Path) -> tuple[dict[int, _Conn], list[tuple[int, int, bytes]], int]:
    with tempfile.TemporaryDirectory(prefix="bag-recover-") as tmp:
        copy = Path(tmp) / path.name
        for suffix in ("", "-wal", "-journal"):
            src = path.with_name(path.name + suffix)
            if src.exists():
                try:
                    shutil.copyfile(src, copy.with_name(copy.name + suffix))
                except OSError as exc:
                    raise WriteError(
                        f"{tmp}: cannot copy {src.name} there to replay its journal: {exc.strerror or exc}; free "
                        f"space in the temporary directory or point TMPDIR at another one; {path} is unchanged"
                    ) from None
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
        Bag directory without ``metadata.yaml`` (the recorder died), or whose MCAP file is truncated
        (:func:`mcap_is_truncated`; its ``metadata.yaml`` then describes messages that are not all there).
    output
        Directory of the new bag (must not exist); default ``<bag>-recovered`` beside the source.

    Returns
    -------
    RecoveryReport

    Raises
    ------
    BagError
        The bag is complete already, has no storage file, nothing could be salvaged, or the new bag
        cannot be written (full disk, no permission: the partial output is removed, the source is
        never modified).
    """
    bag = Path(bag)
    if not bag.is_dir():
        raise BagError(f"{bag}: expected a bag directory, found {'a file' if bag.exists() else 'nothing'}")
    if (bag / "metadata.yaml").exists() and not needs_recovery(bag):
        raise BagError(f"{bag}: the bag has a metadata.yaml, i.e. it was closed properly; nothing to recover")
    storage, file = _storage_file(bag)
    out = Path(output) if output is not None else bag.with_name(bag.name + "-recovered")
    if out.exists():
        raise BagError(f"{out}: recovery output exists already; not overwriting")
    conns, messages, discarded = _recover_mcap(file) if storage == "mcap" else _recover_sqlite3(file)
    if not conns:
        raise BagError(f"{bag}: no topic is complete in the storage file (nothing was flushed before the recording ended, or the file was cut before its first complete chunk); nothing to recover")
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    counts: dict[str, int] = {c.topic: 0 for c in conns.values()}
    try:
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
    except (OSError, sqlite3.Error) as exc:
        # A half-written bag beside the source would look like a recovered one: it goes. The source was
        # only read.
        shutil.rmtree(out, ignore_errors=True)
        raise WriteError(_write_failure(out, exc, file.stat().st_size, bag)) from None
    return RecoveryReport(bag, out, storage, len(messages), counts, discarded)


def _write_failure(out: Path, exc: BaseException, need: int, bag: Path) -> str:
    """One line: where the recovered bag could not be written, why, and what to do."""
    reason = getattr(exc, "strerror", None) or str(exc)
    full = getattr(exc, "errno", None) == errno.ENOSPC or "full" in str(exc).lower()
    todo = (f"free about {need / 1e6:.2f} MB there (the size of the source) or write the recovered bag to another "
            if full else "write the recovered bag to a writable ")
    return (f"{out}: cannot write the recovered bag: {reason}; {todo}file system: scripts/analyse.py {bag} --recover "
            f"--recover-to DIR (recover_bag(bag, output=DIR)); the partial output was removed, {bag} is unchanged")

