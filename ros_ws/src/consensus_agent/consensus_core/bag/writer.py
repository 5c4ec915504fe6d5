"""BagRecorder: a rosbags ``Writer`` that keeps the bag when the recording is interrupted.

Facts this module is built on (rosbags 0.11.9 source, ``rosbags/rosbag2/writer.py`` and the two
storage writers, plus the kill experiments in ``tests/test_bag.py``):

Exceptions
    ``Writer.__exit__`` *aborts* on any exception, KeyboardInterrupt included: the storage is closed
    without its index (MCAP: no summary/footer; sqlite3: the open transaction is rolled back) and no
    ``metadata.yaml`` is written, so neither rosbags nor ``ros2 bag`` will open the bag.
    :class:`BagRecorder` therefore never lets an exception reach ``Writer.__exit__``: on any
    ``BaseException`` inside its ``with`` block it calls ``Writer.close()`` (index, footer,
    metadata.yaml) and then re-raises. A second Ctrl-C during that close is deferred until the close
    has finished (only when SIGINT has a Python-level handler that can be restored, e.g. Python's
    default; a handler installed from C, such as rclpy's, is left alone).

SIGKILL (or power loss, OOM kill): nothing of rosbags' own runs, so there is never a ``metadata.yaml``.
    * MCAP, plain rosbags: messages are collected in an in-memory chunk of ~1 MiB and only complete
      chunks reach the file (through Python's 8 KiB file buffer). Measured: killed after 550 small
      AgentState messages the file was 0 bytes (even the MCAP header was still buffered); after 20000
      it held the complete chunks (3.4 MB) but no summary and no footer; rosbags refuses it
      ("File end magic is invalid") and reading it needs a re-index.
    * sqlite3, plain rosbags: the whole recording is ONE transaction, committed only in ``close()``.
      Killed after 550 or 20000 messages, the next open rolls the hot journal back: 0 messages and
      0 topics survive.
    * With this recorder's periodic flush (``flush_every`` messages / ``flush_interval_s`` seconds):
      MCAP: the pending chunk is closed (chunk + message-index records written) and the file buffer
      flushed, so every flushed message is in complete records on disk; sqlite3: the database runs in
      WAL mode (``synchronous=NORMAL``) and the transaction is committed, so every flushed message is
      in the ``-wal`` file. Measured: killed after 550 messages with a flush every 100, 500 or more
      survive in both storages. rosbags still cannot open such a bag directly (no metadata.yaml,
      and its sqlite3 reader opens databases ``immutable=1``, which ignores the ``-wal`` file), so
      :func:`consensus_core.bag.recover.recover_bag` rewrites the flushed part into a complete bag.
    * The flush writes to the OS page cache (no fsync): it survives the death of the process, not
      necessarily a power cut.
    * SIGTERM: Python's default action is the same immediate death as SIGKILL (nothing closes the bag).
      Under rclpy (which turns SIGTERM into ExternalShutdownException) the exception leaves the
      ``with`` block and the bag is closed like on KeyboardInterrupt.

rosbags has no re-index or recovery tool (``ros2 bag reindex`` exists for sqlite3 bags on a stock ROS
install, not here); hence ``recover_bag``.

The periodic flush uses two rosbags internals (``McapWriter.close_chunk``/``bio``, ``Sqlite3Writer.conn``),
checked when the bag is opened; requirements pin rosbags to 0.11.x.

Bags are written with :class:`consensus_core.bag.jazzy.JazzyWriter`: ``ros_distro: jazzy`` and the
MCAP channel metadata ``topic_type_hash`` as ROS 2 Jazzy's rosbag2 writes them.
"""

from __future__ import annotations

import signal
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.typesys.store import Typestore

from ..errors import BagError
from .jazzy import JazzyWriter, check_rosbags_internals
from .sidecar import write_sidecar
from .typestore import consensus_typestore, embedded_definition, message_definitions

__all__ = ["BagRecorder", "Storage", "STORAGES"]

Storage = Literal["mcap", "sqlite3"]
STORAGES: tuple[str, ...] = ("mcap", "sqlite3")
_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold back SIGINT while the block runs; re-raise KeyboardInterrupt afterwards if one came."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    if previous is None:  # installed from C (e.g. rclpy): we could not restore it
        yield
        return
    caught: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if not caught:
        return
    if callable(previous):
        previous(signal.SIGINT, None)  # Python's default handler raises KeyboardInterrupt here
    elif previous == signal.SIG_DFL:
        signal.raise_signal(signal.SIGINT)


class BagRecorder:
    """Record messages into a rosbag2 bag (MCAP by default) that survives interruption.

    Use as a context manager::

        with BagRecorder(path, storage="mcap") as rec:
            rec.add_topic("/consensus/agent1/state", AGENT_STATE)
            rec.write_raw("/consensus/agent1/state", stamp_ns, raw_bytes)

    Parameters
    ----------
    path : str or Path
        Bag directory to create (must not exist).
    storage : {"mcap", "sqlite3"}
        Storage plugin; MCAP is the ROS 2 Jazzy default.
    typestore : Typestore, optional
        Types used for definitions and :meth:`write_message`; default :func:`consensus_typestore`.
    flush_every : int or None
        Flush (see module docstring) after this many messages; None disables the count trigger.
    flush_interval_s : float or None
        Flush when this much wall time [s] has passed since the last flush, checked on each write;
        None disables the time trigger. With both None the bag is only made durable by ``close()``.
    version : {8, 9}
        rosbag2 metadata version (9 is Jazzy's).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        storage: Storage = "mcap",
        typestore: Typestore | None = None,
        flush_every: int | None = 1000,
        flush_interval_s: float | None = 1.0,
        version: Literal[8, 9] = 9,
    ) -> None:
        if storage not in _PLUGINS:
            raise BagError(f"{path}: expected storage 'mcap' or 'sqlite3', found {storage!r}")
        if flush_every is not None and (not isinstance(flush_every, int) or flush_every < 1):
            raise BagError(f"{path}: expected flush_every a positive int or None, found {flush_every!r}")
        if flush_interval_s is not None and not flush_interval_s > 0:
            raise BagError(f"{path}: expected flush_interval_s > 0 or None, found {flush_interval_s!r}")
        self.path = Path(path)
        self.storage: str = storage
        self.typestore = typestore if typestore is not None else consensus_typestore()
        try:
            self._texts: dict[str, str] = message_definitions()
        except BagError:  # no .msg files at hand: embed the definitions rosbags generates
            self._texts = {}
        self.flush_every = flush_every
        self.flush_interval_s = flush_interval_s
        self.version = version
        self._writer: Writer | None = None
        self._connections: dict[str, Connection] = {}
        self._counts: dict[str, int] = {}
        self._since_flush = 0
        self._last_flush = 0.0
        self._lock = threading.RLock()
        self._closed = False

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> BagRecorder:
        """Create the bag directory and storage file."""
        if self._writer is not None or self._closed:
            raise BagError(f"{self.path}: recorder already opened")
        try:
            check_rosbags_internals()
            writer = JazzyWriter(self.path, version=self.version, storage_plugin=_PLUGINS[self.storage])
            writer.open()
        except WriterError as exc:
            raise BagError(f"{self.path}: cannot create bag: {exc}") from exc
        try:
            self._prepare_storage(writer)
        except BaseException:
            with suppress(Exception):
                writer.abort()
            raise
        self._writer = writer
        self._last_flush = time.monotonic()
        return self

    def _prepare_storage(self, writer: Writer) -> None:
        periodic = self.flush_every is not None or self.flush_interval_s is not None
        st = writer.storage
        if self.storage == "sqlite3":
            conn = getattr(st, "conn", None)
            if not isinstance(conn, sqlite3.Connection):
                if periodic:
                    raise BagError(
                        f"{self.path}: this rosbags version's sqlite3 writer has no 'conn'; periodic "
                        "flush is unsupported: pass flush_every=None, flush_interval_s=None"
                    )
                return
            conn.commit()  # the schema script already committed; make sure no transaction is open
            mode = conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if mode.lower() != "wal":
                raise BagError(f"{self.path}: cannot switch the sqlite3 bag to WAL mode (got {mode!r})")
            conn.execute("PRAGMA synchronous=NORMAL")
        elif periodic and not (hasattr(st, "close_chunk") and hasattr(st, "bio")):
            raise BagError(
                f"{self.path}: this rosbags version's MCAP writer has no close_chunk/bio; periodic "
                "flush is unsupported: pass flush_every=None, flush_interval_s=None"
            )

    def close(self) -> None:
        """Write the index and ``metadata.yaml``; idempotent."""
        with self._lock:
            writer, self._writer = self._writer, None
            if writer is None:
                return
            self._closed = True
            with _sigint_deferred():
                try:
                    writer.close()
                except BaseException:
                    with suppress(Exception):
                        writer.abort()
                    raise
                if self.storage == "sqlite3":
                    self._sqlite_back_to_rollback_journal()

    def _sqlite_back_to_rollback_journal(self) -> None:
        # The database was put into WAL mode (persistent in the file header). Leave it in the
        # default rollback-journal mode, as rosbag2's default writer does, so readers that open it
        # read-only/immutable see one self-contained file.
        db = self.path / f"{self.path.name}.db3"
        conn = sqlite3.connect(db)
        try:
            conn.execute("PRAGMA journal_mode=DELETE").fetchone()
        finally:
            conn.close()

    def __enter__(self) -> BagRecorder:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc_val: BaseException | None,
        exc_tb: TracebackType | None,
    ) -> Literal[False]:
        # Close (not abort) whatever happened, KeyboardInterrupt included; the exception re-raises.
        self.close()
        return False

    # ------------------------------------------------------------------ topics and messages

    def add_topic(
        self,
        topic: str,
        msgtype: str,
        *,
        offered_qos: Sequence[Qos] = (),
        msgdef: str | None = None,
        rihs01: str | None = None,
    ) -> None:
        """Register a topic; the message definition is embedded in the bag.

        For our own types the original .msg text (with comments) is embedded; other types use the
        definition rosbags generates from the typestore. ``msgdef`` and ``rihs01`` override both.
        """
        writer = self._require_open()
        with self._lock:
            if topic in self._connections:
                raise BagError(f"{self.path}: topic {topic!r} already added")
            if msgdef is None or rihs01 is None:
                try:
                    gen_def, gen_hash = embedded_definition(self.typestore, msgtype, texts=self._texts)
                except KeyError as exc:
                    raise BagError(
                        f"{self.path}: topic {topic!r}: message type {msgtype!r} is not in the typestore"
                    ) from exc
                msgdef = gen_def if msgdef is None else msgdef
                rihs01 = gen_hash if rihs01 is None else rihs01
            self._connections[topic] = writer.add_connection(
                topic, msgtype, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=list(offered_qos)
            )
            self._counts[topic] = 0

    def write_raw(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one message given as CDR bytes (e.g. from an rclpy ``raw=True`` subscription).

        ``timestamp_ns`` is the bag timestamp (receive time, ns since the epoch).
        """
        writer = self._require_open()
        with self._lock:
            conn = self._connections.get(topic)
            if conn is None:
                raise BagError(
                    f"{self.path}: topic {topic!r} was not added; added: {sorted(self._connections)}"
                )
            writer.write(conn, int(timestamp_ns), data)
            self._counts[topic] += 1
            self._since_flush += 1
            if self._flush_due():
                self._flush_locked()

    def write_message(self, topic: str, timestamp_ns: int, msg: Any) -> None:
        """Serialize a rosbags message object with the topic's type and write it."""
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f"{self.path}: topic {topic!r} was not added; added: {sorted(self._connections)}")
        data = self.typestore.serialize_cdr(msg, conn.msgtype)
        self.write_raw(topic, timestamp_ns, data)

    def flush(self) -> None:
        """Make everything written so far recoverable after the process dies (see module docstring)."""
        self._require_open()
        with self._lock:
            self._flush_locked()

    def write_sidecar(self, config_yaml: str, design_yaml: str, *, name: str | None = None) -> Path:
        """Write ``experiment.yaml`` into the bag directory (see :func:`write_sidecar`)."""
        if self._writer is None and not self._closed:
            raise BagError(f"{self.path}: open the recorder before writing the sidecar")
        return write_sidecar(self.path, config_yaml, design_yaml, name=name)

    # ------------------------------------------------------------------ state

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return dict(self._counts)

    @property
    def message_count(self) -> int:
        return sum(self._counts.values())

    # ------------------------------------------------------------------ internals

    def _require_open(self) -> Writer:
        if self._writer is None:
            state = "closed" if self._closed else "not opened"
            raise BagError(f"{self.path}: recorder is {state}")
        return self._writer

    def _flush_due(self) -> bool:
        if self.flush_every is not None and self._since_flush >= self.flush_every:
            return True
        return (
            self.flush_interval_s is not None
            and time.monotonic() - self._last_flush >= self.flush_interval_s
        )

    def _flush_locked(self) -> None:
        writer = self._writer
        assert writer is not None and writer.storage is not None
        st: Any = writer.storage
        if self.storage == "sqlite3":
            conn = getattr(st, "conn", None)
            if conn is not None:
                conn.commit()
        elif hasattr(st, "close_chunk"):
            if st.chunk.bio.tell():
                st.close_chunk()
            st.bio.flush()
        self._since_flush = 0
        self._last_flush = time.monotonic()
