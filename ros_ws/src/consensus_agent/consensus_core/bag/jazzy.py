"""A rosbags ``Writer`` whose bags carry what ROS 2 Jazzy's rosbag2 writes itself.

rosbags 0.11.9 (``rosbags/rosbag2/writer.py``, ``storage_mcap.py``) differs from Jazzy's rosbag2 in
two places that stock tools look at:

``ros_distro``
    rosbags writes ``ros_distro: rosbags`` into ``metadata.yaml`` and into the copy of the metadata it
    stores inside the bag (the MCAP ``rosbag2`` metadata record, key ``serialized_metadata``; the
    sqlite3 ``metadata`` table). It has no option for it. :class:`JazzyWriter` rewrites the storage
    copy before rosbags stores it, and ``metadata.yaml`` after rosbags has written it: the whole file
    is re-dumped (PyYAML, block style, sorted keys: the layout rosbags' own dump has) to
    ``metadata.yaml.tmp`` and renamed over
    the original (``os.replace``: readers see the old or the new file, never a partial one).
``topic_type_hash``
    rosbag2's MCAP storage plugin (``rosbag2_storage_mcap/src/mcap_storage.cpp``, ``create_topic``)
    puts two entries in every channel's metadata map: ``offered_qos_profiles`` (the QoS list as a YAML
    string) and ``topic_type_hash`` (the topic's ``type_description_hash``, ``RIHS01_<64 hex>``), and
    reads the latter back into ``TopicMetadata.type_description_hash`` (``get_metadata``). rosbags
    writes only the first. :class:`JazzyMcapWriter` writes both; the hash is the one rosbags also
    writes into ``metadata.yaml`` (``type_description_hash``), so the two always match.

Not matched: rosbag2 (since Iron) also writes a ``rosbag2`` MCAP metadata record with the key
``ROS_DISTRO`` when it opens a file; it matters only to a tool that reads the ``.mcap`` file without
its ``metadata.yaml`` (with ``metadata.yaml`` present, ``ros2 bag`` reads the distro from there).

The storage subclasses reuse rosbags internals (``Channel``, ``write_string``, ``write_channel``),
which is why requirements pin rosbags to 0.11.x; :func:`check_rosbags_internals` fails loudly if they
moved.
"""

from __future__ import annotations

import os
from io import BytesIO
from pathlib import Path
from typing import Any, cast

from rosbags.interfaces import Connection, ConnectionExtRosbag2
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2 import storage_mcap, storage_sqlite3
import yaml

from ..errors import BagError

__all__ = [
    "ROS_DISTRO",
    "TOPIC_TYPE_HASH_KEY",
    "JazzyMcapWriter",
    "JazzySqlite3Writer",
    "JazzyWriter",
    "check_rosbags_internals",
]

ROS_DISTRO = "jazzy"
TOPIC_TYPE_HASH_KEY = "topic_type_hash"
_QOS_KEY = "offered_qos_profiles"


def _load(text: str) -> Any:
    return yaml.safe_load(text)


def _dump(data: Any) -> str:
    # Block style and sorted keys, as rosbags' own dump (ruamel.yaml, safe) of the same data.
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=True)


def _with_distro(text: str) -> str:
    """The serialized bag metadata (rosbags' storage copy) with ``ros_distro`` set to Jazzy."""
    data = _load(text)
    if not isinstance(data, dict) or "ros_distro" not in data:
        raise BagError(f"rosbags' serialized bag metadata has no ros_distro field: {text[:80]!r}")
    data["ros_distro"] = ROS_DISTRO
    return _dump(data).strip()


def check_rosbags_internals() -> None:
    """Raise BagError when the rosbags internals the Jazzy storage writers use are missing."""
    missing = [
        f"{mod.__name__}.{name}"
        for mod, names in (
            (storage_mcap, ("McapWriter", "Channel", "write_string", "write_channel")),
            (storage_sqlite3, ("Sqlite3Writer",)),
        )
        for name in names
        if not hasattr(mod, name)
    ]
    if missing:
        raise BagError(
            f"this rosbags version lacks {', '.join(missing)}; expected rosbags 0.11.x (see requirements.txt)"
        )


class JazzyMcapWriter(storage_mcap.McapWriter):
    """rosbags' MCAP storage writer with rosbag2's channel metadata and ``ros_distro: jazzy``."""

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        meta = BytesIO()
        # MCAP map entries; rosbag2 writes these two keys (mcap_storage.cpp, create_topic).
        for key, value in ((_QOS_KEY, offered_qos_profiles), (TOPIC_TYPE_HASH_KEY, connection.digest)):
            storage_mcap.write_string(meta, key)
            storage_mcap.write_string(meta, value)
        self.channels.append(
            storage_mcap.Channel(
                connection.id,
                connection.msgtype,
                connection.topic,
                cast(ConnectionExtRosbag2, connection.ext).serialization_format,
                meta.getvalue(),
            )
        )
        self.channel_stats[connection.id] = 0
        storage_mcap.write_channel(self.chunk.bio, self.channels[-1], self.schemas)

    def close(self, version: int, metadata: str) -> None:
        super().close(version, _with_distro(metadata))


class JazzySqlite3Writer(storage_sqlite3.Sqlite3Writer):
    """rosbags' sqlite3 storage writer with ``ros_distro: jazzy`` in the stored metadata."""

    def close(self, version: int, metadata: str) -> None:
        super().close(version, _with_distro(metadata))


class JazzyWriter(Writer):
    """``rosbags.rosbag2.Writer`` that writes bags as ROS 2 Jazzy's rosbag2 does (see module doc)."""

    STORAGE_PLUGINS = {  # type: ignore[assignment]  (same keys, subclassed values)
        StoragePlugin.SQLITE3: JazzySqlite3Writer,
        StoragePlugin.MCAP: JazzyMcapWriter,
    }

    def close(self) -> None:
        super().close()
        set_ros_distro(self.metapath)


def set_ros_distro(metapath: str | Path, distro: str = ROS_DISTRO) -> None:
    """Set ``ros_distro`` in a rosbag2 ``metadata.yaml``, atomically (temp file + ``os.replace``)."""
    metapath = Path(metapath)
    try:
        data: Any = _load(metapath.read_text(encoding="utf-8"))
        info = data["rosbag2_bagfile_information"]
        info["ros_distro"] = distro
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{metapath}: expected a rosbag2 metadata.yaml, cannot read it: {exc!r}") from exc
    tmp = metapath.with_name(metapath.name + ".tmp")
    tmp.write_text(_dump(data), encoding="utf-8")
    os.replace(tmp, metapath)
