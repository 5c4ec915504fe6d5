"""The rosbags typestore of our recordings: ROS 2 Jazzy types plus ``consensus_interfaces/msg/*``.

The custom types are registered from the ``.msg`` text itself, so bags written with this typestore
embed the full definitions (``ros2msg`` concatenated format) and can be read back with nothing but
rosbags; their RIHS01 hashes are computed by rosbags from the same text.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from .. import wire
from ..errors import BagError
from ..wire import AGENT_EXCHANGE, AGENT_PROGRESS, AGENT_STATE, EXPERIMENT, PACKAGE, TOPOLOGY

__all__ = [
    "PACKAGE",
    "MESSAGE_NAMES",
    "AGENT_STATE",
    "TOPOLOGY",
    "EXPERIMENT",
    "find_msg_dir",
    "message_definitions",
    "consensus_typestore",
    "embedded_definition",
    "message_types",
]

_SEPARATOR = "=" * 80 + "\n"

MESSAGE_NAMES = ("AgentState", "Topology", "Experiment", "AgentExchange", "AgentProgress")

# ros_ws/src/consensus_agent/consensus_core/bag/typestore.py -> ros_ws/src/consensus_interfaces/msg
_SOURCE_MSG_DIR = Path(__file__).resolve().parents[3] / PACKAGE / "msg"


def _installed_msg_dir() -> Path | None:
    try:
        from ament_index_python.packages import (  # noqa: PLC0415 (optional dependency)
            PackageNotFoundError,
            get_package_share_directory,
        )
    except ImportError:
        return None
    try:
        share = Path(get_package_share_directory(PACKAGE))
    except (PackageNotFoundError, ValueError, LookupError, OSError):
        return None
    msg_dir = share / "msg"
    return msg_dir if msg_dir.is_dir() else None


def find_msg_dir() -> Path:
    """Directory holding ``AgentState.msg`` etc.

    First the installed share directory found through ``ament_index_python`` (when that is importable
    and ``consensus_interfaces`` is installed), else the source tree next to this package
    (``ros_ws/src/consensus_interfaces/msg``).

    Raises
    ------
    BagError
        Neither location has the .msg files.
    """
    candidates = [d for d in (_installed_msg_dir(), _SOURCE_MSG_DIR) if d is not None]
    for d in candidates:
        if all((d / f"{name}.msg").is_file() for name in MESSAGE_NAMES):
            return d
    raise BagError(
        f"cannot find the {PACKAGE} .msg files: expected {', '.join(n + '.msg' for n in MESSAGE_NAMES)} "
        f"in the ament share directory or in {_SOURCE_MSG_DIR}; searched {[str(d) for d in candidates]}"
    )


def message_definitions(msg_dir: str | Path | None = None) -> dict[str, str]:
    """The .msg text of our three types, keyed by full type name (``consensus_interfaces/msg/X``)."""
    d = Path(msg_dir) if msg_dir is not None else find_msg_dir()
    out: dict[str, str] = {}
    for name in MESSAGE_NAMES:
        path = d / f"{name}.msg"
        try:
            out[f"{PACKAGE}/msg/{name}"] = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise BagError(f"{path}: cannot read message definition: {exc}") from exc
    return out


def consensus_typestore(*, msg_dir: str | Path | None = None) -> Typestore:
    """A fresh ``Stores.ROS2_JAZZY`` typestore with our three message types registered.

    Parameters
    ----------
    msg_dir
        Directory with the .msg files; default :func:`find_msg_dir`.

    Returns
    -------
    rosbags.typesys.store.Typestore
        A new object on every call (a typestore is mutable; sharing one would leak between users).
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for typename, text in message_definitions(msg_dir).items():
        types.update(get_types_from_msg(text, typename))
    store.register(types)
    return store


def embedded_definition(
    store: Typestore, msgtype: str, *, texts: dict[str, str] | None = None
) -> tuple[str, str]:
    """Message definition to embed in a bag, and its RIHS01 hash.

    The rosbag2 ``ros2msg`` format: the type's own .msg text, then one ``MSG: pkg/Name`` section per
    dependency, separated by a line of 80 ``=``. For types in ``texts`` (default: none) the original
    text, comments included, replaces the generated first section, so a bag documents its fields.

    Raises
    ------
    KeyError
        ``msgtype`` is not registered in ``store``.
    """
    if msgtype not in store.fielddefs:
        raise KeyError(msgtype)
    generated, _ = store.generate_msgdef(msgtype, ros_version=2)
    rihs01 = store.hash_rihs01(msgtype)
    original = (texts or {}).get(msgtype)
    if original is None:
        return generated, rihs01
    deps = generated.split(_SEPARATOR, 1)
    own = original if original.endswith("\n") else original + "\n"
    return (own + _SEPARATOR + deps[1]) if len(deps) == 2 else own, rihs01


def message_types(store: Typestore) -> wire.MessageTypes:
    """The rosbags message classes of ``store``
    for :func:`consensus_core.wire.encode_topology` and :func:`~consensus_core.wire.encode_experiment`."""
    return wire.MessageTypes(AgentState=store.types[AGENT_STATE], Topology=store.types[TOPOLOGY],
                             Experiment=store.types[EXPERIMENT], AgentExchange=store.types[AGENT_EXCHANGE],
                             AgentProgress=store.types[AGENT_PROGRESS],
                             Header=store.types["std_msgs/msg/Header"],
                             Time=store.types["builtin_interfaces/msg/Time"],
                             uint32_array=lambda values: np.asarray(values, dtype=np.uint32).ravel())
