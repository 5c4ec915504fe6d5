"""read_run: a recorded bag back into a Trajectory, the topology timeline and communication statistics.

Only rosbags is needed (no rclpy, no built workspace): messages are decoded with the definitions the
bag embeds (rosbags ``AnyReader``; both MCAP and sqlite3 bags written by rosbags or ``ros2 bag``
carry them). If a bag carries none, the .msg files of ``consensus_interfaces`` are used.
"""

from __future__ import annotations

import math
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rosbags.highlevel import AnyReader

from .. import wire
from ..errors import BagError
from ..simulation.memory import MEMORY_FRACTION, rows_that_fit
from ..simulation.trajectory import Trajectory
from ..network.segment import TopologySegment
from .records import CommStats, RecordedRun, Stats, modes_at
from .recover import mcap_is_truncated, needs_recovery
from .sidecar import read_sidecar
from .typestore import consensus_typestore
from ..wire import AGENT_STATE, EXPERIMENT, TOPOLOGY

__all__ = ["read_run", "bag_namespaces"]


def _ns(namespace: str) -> str:
    ns = "/" + namespace.strip("/")
    return "" if ns == "/" else ns


def bag_namespaces(topics: dict[str, str]) -> list[str]:
    """The experiment namespaces present in a bag, from its ``{topic: msgtype}``: the parents of its
    ``experiment`` and ``topology`` topics and the grandparents of its ``<agent>/state`` topics of our
    types, sorted (``/`` for the root namespace)."""
    found = set()
    for topic, msgtype in topics.items():
        parts = topic.rsplit("/", 2)
        if msgtype in (EXPERIMENT, TOPOLOGY) and topic.endswith(("/" + wire.EXPERIMENT_TOPIC, "/" + wire.TOPOLOGY_TOPIC)):
            found.add(topic.rsplit("/", 1)[0] or "/")
        elif msgtype == AGENT_STATE and len(parts) == 3 and parts[2] == "state":
            found.add(parts[0] or "/")
    return sorted(found)


class _Progress:
    """A plain text progress bar on stderr (no dependency)."""

    def __init__(self, total: int, label: str, enabled: bool, width: int = 40) -> None:
        self.total, self.label, self.enabled, self.width = max(total, 1), label, enabled, width
        self.done = 0
        self._shown = -1
        self._drawn = -math.inf

    def step(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        pct = int(100 * self.done / self.total)
        now = time.monotonic()
        if pct != self._shown and (now - self._drawn >= 0.1 or self.done >= self.total):
            self._shown, self._drawn = pct, now
            fill = int(self.width * self.done / self.total)
            bar = "#" * fill + "-" * (self.width - fill)
            sys.stderr.write(f"\r{self.label} [{bar}] {pct:3d}% {self.done}/{self.total} msgs")
            sys.stderr.flush()

    def finish(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _parse_yaml(text: str) -> Any:
    try:
        return yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        return None


def _experiment_dict(name: str | None, config_yaml: str, design_yaml: str, source: str) -> dict[str, Any]:
    return {
        "name": name,
        "config_yaml": config_yaml,
        "design_yaml": design_yaml,
        "config": _parse_yaml(config_yaml),
        "design": _parse_yaml(design_yaml),
        "source": source,
    }


def _expected_agent_names(experiment: dict[str, Any] | None) -> list[str] | None:
    cfg = experiment.get("config") if experiment else None
    agents = cfg.get("agents") if isinstance(cfg, dict) else None
    if not isinstance(agents, list):
        return None
    names = [a.get("name") for a in agents if isinstance(a, dict)]
    return [str(n) for n in names] if names and all(n is not None for n in names) else None


def _state_sample(msg: Any) -> wire.StateSample:
    """An ``AgentState`` decoded with the bag's own definition as a :class:`~consensus_core.wire.StateSample`
    (for :func:`~consensus_core.wire.check_state`): a definition before ``run_id`` (or ``theta``) reads as 0
    (empty). The nodes' bytes are read by :func:`consensus_core.cdr.decode_state`, which needs the current
    definition."""
    return wire.StateSample(
        agent_id=int(msg.agent_id), name=str(msg.header.frame_id), sample=int(msg.sample), t=float(msg.t),
        xi_hat=np.asarray(msg.xi_hat, dtype=np.float64), y=np.asarray(msg.y, dtype=np.float64),
        v=np.asarray(msg.v, dtype=np.float64), u=np.asarray(msg.u, dtype=np.float64),
        x=np.asarray(msg.x, dtype=np.float64), phi=np.asarray(msg.phi, dtype=np.float64),
        topology_segment=int(msg.topology_segment), neighbor_ids=tuple(int(j) for j in msg.neighbor_ids),
        neighbor_age=tuple(float(a) for a in msg.neighbor_age),
        theta=np.asarray(getattr(msg, "theta", ()), dtype=np.float64), run_id=wire.run_id_of(msg))


class _Admission:
    """Which recorded messages belong to the recorded run (the rest is counted, not kept).

    With the experiment's config (topic or sidecar): the run id (``runtime.run_id`` when not 0; 0 means
    none was chosen: nodes started by hand, or a bag recorded before the field existed), the agent index
    and name of each state topic, samples 0..num_samples at t = k h (to 1e-9 relative), the vector lengths
    of the topic's first message. Without it: only that frame_id names the topic's agent, that t and xi_hat
    are finite, and the lengths.
    """

    def __init__(self, root: str, experiment: dict[str, Any] | None) -> None:
        from collections import Counter

        self._root = root
        self.rejected: Counter = Counter()
        cfg = experiment.get("config") if experiment else None
        self._run_id = self._h = self._last = None
        self._index: dict[str, int] = {}
        self._lengths: dict[str, tuple[int, ...]] = {}
        names = _expected_agent_names(experiment)
        if names is not None:
            self._index = {n: i for i, n in enumerate(names)}
        try:
            runtime = cfg.get("runtime") or {}
            sim = cfg.get("simulation") or {}
            self._run_id = int(runtime.get("run_id", 0)) or None   # 0: no id chosen (nodes started by hand)
            h, T = float(sim["h"]), float(sim["T"])
            if h > 0 and math.isfinite(T / h):
                self._h, self._last = h, int(math.floor(T / h + 1e-9))
        except (AttributeError, KeyError, TypeError, ValueError):
            pass

    def state(self, topic: str, msg: Any) -> bool:
        name = wire.state_topic_agent(self._root, topic) or ""
        if self._index and name not in self._index:
            self.rejected[(topic, "sender")] += 1          # not an agent of the recorded run
            return False
        j = self._index.get(name, int(msg.agent_id))
        lengths = tuple(len(getattr(msg, f)) for f in ("xi_hat", "y", "v", "u", "x", "phi"))
        problem = wire.check_state(_state_sample(msg), j, name, lengths[0], run_id=self._run_id, last=self._last)
        if problem is None and self._h is not None:
            kh = int(msg.sample) * self._h          # other engines' t may differ from k h in the last bits
            if not abs(float(msg.t) - kh) <= 1e-9 * max(1.0, abs(kh)):
                problem = ("stamp", "")
        if problem is None and lengths != self._lengths.setdefault(topic, lengths):
            problem = ("length", "")                       # not the lengths of the topic's first message
        if problem is not None:
            self.rejected[(topic, problem[0])] += 1
            return False
        return True

    def topology(self, topic: str, msg: Any) -> bool:
        if self._run_id is not None and wire.run_id_of(msg) != self._run_id:
            self.rejected[(topic, "foreign_run")] += 1
            return False
        return True

    def rejected_dict(self) -> dict[str, dict[str, int]]:
        out: dict[str, dict[str, int]] = {}
        for (topic, reason), n in sorted(self.rejected.items()):
            out.setdefault(topic, {})[reason] = n
        return out


class _Decoder:
    """``AnyReader.deserialize`` that tolerates trailing bytes after a complete CDR message.

    rosbags rejects a message followed by more than 3 extra bytes ("CDR message size mismatch").
    rclpy's ``serialize_message`` (Jazzy 7.1.6) returns such buffers for our AgentState (measured:
    140 bytes for a 124-byte message; the tail is uninitialised memory), whereas raw subscriptions and
    ``ros2 bag record`` deliver the exact bytes. A bag written from ``serialize_message`` output
    stays readable here: the message is decoded and the tail ignored (counted in ``lenient``).
    """

    def __init__(self, reader: AnyReader, path: Path) -> None:
        self.reader, self.path, self.lenient = reader, path, 0

    def __call__(self, raw: bytes | memoryview, msgtype: str, topic: str) -> Any:
        try:
            return self.reader.deserialize(raw, msgtype)
        except Exception as exc:  # AnyReaderError wrapping rosbags' SerdeError
            if "size mismatch" not in str(exc) or len(raw) < 4 or bytes(raw[:2]) not in (b"\x00\x00", b"\x00\x01"):
                raise BagError(f"{self.path}: {topic}: cannot decode a {msgtype} message: {exc}") from exc
            store = self.reader.typestore
            msgdef = store.get_msgdef(msgtype)
            func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
            try:
                msg, _ = func(memoryview(raw)[4:], 0, msgdef.cls, store)
            except Exception as exc2:
                raise BagError(f"{self.path}: {topic}: cannot decode a {msgtype} message: {exc2}") from exc2
            self.lenient += 1
            return msg


#: what the errors of an unclosed or truncated bag tell the user to run (docs/recording.md)
RECOVER_HINT = ("python scripts/analyse.py {bag} --recover (or consensus_core.bag.recover_bag) rewrites its "
                "complete part as a readable bag, {bag}-recovered")


def _open_reader(path: Path) -> AnyReader:
    if not path.exists():
        raise BagError(f"{path}: no such bag (path does not exist)")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        if needs_recovery(path):
            raise BagError(
                f"{path}: the bag has no metadata.yaml: the recording was interrupted before the recorder "
                "closed it; " + RECOVER_HINT.format(bag=path)
            )
        raise BagError(f"{path}: not a rosbag2 directory (no metadata.yaml)")
    # A truncated MCAP file fails in rosbags with "File end magic is invalid", which names neither the
    # cause nor the way out; the file's last 8 bytes tell (a complete MCAP file ends with the magic).
    mcaps = [path] if path.suffix == ".mcap" else sorted(path.glob("*.mcap")) if path.is_dir() else []
    cut = [f for f in mcaps if f.is_file() and mcap_is_truncated(f)]
    if cut:
        f = cut[0]
        bag = path if path.is_dir() else f.parent
        raise BagError(
            f"{f}: the MCAP file is truncated ({f.stat().st_size} bytes, no MCAP end magic): the bag was not "
            "closed (recorder killed) or the file was cut short later (an interrupted copy, a full disk); "
            + RECOVER_HINT.format(bag=bag)
            + ("" if path.is_dir() else " (the recovery takes the bag directory)")
        )
    try:
        fallback = consensus_typestore()
    except BagError:
        fallback = None
    try:
        reader = AnyReader([path], default_typestore=fallback)
        reader.open()
    except Exception as exc:  # rosbags raises several types (AnyReaderError, ReaderError, OSError, ...)
        raise BagError(f"{path}: cannot open bag: {type(exc).__name__}: {exc}") from exc
    return reader


def read_run(bag_path: str | Path, *, namespace: str | None = None, progress: bool = False) -> RecordedRun:
    """Read one recorded experiment.

    Parameters
    ----------
    bag_path
        Bag directory (or a single ``.mcap`` / ``.db3`` file).
    namespace
        Namespace of the run's topics (``<ns>/<agent>/state``, ``<ns>/topology``, ``<ns>/experiment``);
        default: the one namespace the bag holds an experiment in (:func:`bag_namespaces`; a bag with
        several experiments needs it said).
    progress
        Print a text progress bar to stderr while decoding.

    Returns
    -------
    RecordedRun

    Raises
    ------
    BagError
        Path missing or not a readable bag; an interrupted bag (see ``recover_bag``); agent state
        topics missing (all of them, or those the recorded experiment config names); a topic of ours
        with the wrong type; inconsistent message contents (e.g. output lengths differ).
    """
    path = Path(bag_path)
    reader = _open_reader(path)
    try:
        if namespace is None:
            found = bag_namespaces({c.topic: c.msgtype for c in reader.connections})
            if len(found) > 1:
                raise BagError(f"{path}: the bag holds the topics of several experiments, in namespaces {found}; "
                               "say which one (namespace=...)")
            namespace = found[0] if found else "/consensus"
        return _read(reader, path, _ns(namespace), progress)
    finally:
        reader.close()


def _read(reader: AnyReader, path: Path, ns: str, progress: bool) -> RecordedRun:
    root = ns or "/"
    topics: dict[str, list] = defaultdict(list)
    for c in reader.connections:
        topics[c.topic].append(c)
    topic_counts = {t: sum(c.msgcount for c in cs) for t, cs in topics.items()}

    def typed(topic: str, msgtype: str) -> list:
        conns = topics.get(topic, [])
        wrong = sorted({c.msgtype for c in conns if c.msgtype != msgtype})
        if wrong:
            raise BagError(f"{path}: topic {topic!r}: expected type {msgtype}, found {', '.join(wrong)}")
        return conns

    state_conns = {}
    for topic, conns in topics.items():
        if wire.state_topic_agent(root, topic) is not None:
            state_conns[topic] = typed(topic, AGENT_STATE)
    topo_conns = typed(wire.resolve(ns or "/", wire.TOPOLOGY_TOPIC), TOPOLOGY)
    exp_conns = typed(wire.resolve(ns or "/", wire.EXPERIMENT_TOPIC), EXPERIMENT)

    # Experiment first (small): it says which agent topics must be there.
    decode = _Decoder(reader, path)
    experiment = None
    # (AnyReader.messages(connections=[]) would yield every message of the bag.)
    for conn, _, raw in reader.messages(connections=exp_conns) if exp_conns else ():
        info = wire.decode_experiment(decode(raw, conn.msgtype, conn.topic))
        experiment = _experiment_dict(info.name, info.config_yaml, info.design_yaml, "topic")
    if experiment is None and path.is_dir():
        side = read_sidecar(path)
        if side is not None:
            experiment = _experiment_dict(side.name, side.config_yaml, side.design_yaml, "sidecar")

    present = {t for t in state_conns if topic_counts.get(t, 0) > 0}
    expected_names = _expected_agent_names(experiment)
    if expected_names is not None:
        missing = [t for t in (wire.resolve(ns or "/", wire.state_topic(n)) for n in expected_names) if t not in present]
    else:
        missing = [] if present else [f"{ns}/<agent>/state"]
    if missing:
        hint = ""
        cfg = experiment.get("config") if experiment else None
        cfg_ns = cfg.get("runtime", {}).get("namespace") if isinstance(cfg, dict) and isinstance(cfg.get("runtime"), dict) else None
        if cfg_ns is not None and _ns(str(cfg_ns)) != ns:
            hint = f" (the recorded config uses namespace {cfg_ns!r}; pass namespace=...)"
        raise BagError(
            f"{path}: missing agent state topics {missing}{hint}; topics in the bag: "
            f"{sorted(f'{t} ({n} msgs)' for t, n in topic_counts.items())}"
        )

    conns = [c for t in sorted(present) for c in state_conns[t]] + topo_conns
    bar = _Progress(sum(c.msgcount for c in conns), f"reading {path.name}", progress)
    states: dict[int, list[tuple[int, str, Any]]] = defaultdict(list)
    topo_msgs: dict[int, tuple[int, Any]] = {}
    first_ts, last_ts = None, None
    admit = _Admission(root, experiment)
    try:
        for conn, ts, raw in reader.messages(connections=conns):
            bar.step()
            first_ts = ts if first_ts is None else min(first_ts, ts)
            last_ts = ts if last_ts is None else max(last_ts, ts)
            msg = decode(raw, conn.msgtype, conn.topic)
            if conn.msgtype == AGENT_STATE:
                if admit.state(conn.topic, msg):
                    states[int(msg.agent_id)].append((ts, conn.topic, msg))
            elif admit.topology(conn.topic, msg):
                topo_msgs[int(msg.segment)] = (ts, msg)  # the last message of a segment wins
    finally:
        bar.finish()

    diag = _diagnostics(reader, decode, topics.get(wire.resolve(ns or "/", wire.DIAGNOSTICS_TOPIC), []),
                        {n for n in (expected_names or ())}, admit)
    fit = _bound_by_memory(states, admit)
    if not states:
        why = ""
        if fit is not None and any(reason == BEYOND_MEMORY for _, reason in admit.rejected):
            why = (f"; {BEYOND_MEMORY}: a sample number k whose samples 0..k would not fit in "
                   f"{MEMORY_FRACTION:.0%} of the available memory (here k < {fit} fits)")
        raise BagError(f"{path}: no AgentState of the recorded run is left: every one was left out "
                       f"(topic -> reason -> count: {admit.rejected_dict()}){why}")
    topology = _segments(path, topo_msgs)
    traj, comm = _trajectory(path, states, topology)
    traj.meta.update({"source": "bag", "path": str(path), "namespace": ns or "/", "lenient_decodes": decode.lenient})
    if experiment is not None:
        traj.meta["experiment"] = experiment.get("name")
    storage = _storage_of(path)
    t = traj.t
    return RecordedRun(
        path=path,
        storage=storage,
        trajectory=traj,
        topology=topology,
        experiment=experiment,
        comm=comm,
        duration_s=float(t[-1] - t[0]) if t.size else 0.0,
        wall_duration_s=(last_ts - first_ts) / 1e9 if first_ts is not None else 0.0,
        start_time_ns=int(first_ts) if first_ts is not None else 0,
        topic_counts=topic_counts,
        rejected=admit.rejected_dict(),
        diagnostics=diag,
    )


#: rejection reason of a state whose sample number is beyond what memory allows (see _bound_by_memory)
BEYOND_MEMORY = "beyond_memory"

#: bytes per agent and sample besides the arrays: the sample's entry in CommStats.missing_samples (a
#: Python int and its tuple slot) and again in report.json's list, with room to spare
_MISSING_SAMPLE_BYTES = 64


def _bound_by_memory(states: dict[int, list[tuple[int, str, Any]]], admit: _Admission) -> int | None:
    """Leave out (count as ``beyond_memory``) every state whose sample number k is so large that samples
    0..k of every agent would not fit in MEMORY_FRACTION of the available memory: the rule the launcher
    applies to a horizon (:mod:`consensus_core.simulation.memory`), with the vector lengths of each agent's
    first kept state. The kept arrays have one row per sample present, but the missing samples of each
    agent are listed from 0 to the largest sample number, so without this bound one forged or corrupt
    sample number (10^12) is an allocation of that size. Returns the bound (k < bound is kept), or None
    when the available memory is unknown (nothing left out)."""
    if not states:
        return None
    row = 8 * 2                                           # t, mode
    for msgs in states.values():
        m = msgs[0][2]
        lengths = sum(len(getattr(m, f)) for f in ("y", "xi_hat", "v", "u", "x", "phi"))
        row += 8 * (lengths + 2) + _MISSING_SAMPLE_BYTES   # + the launcher's segment and used columns
    fit = rows_that_fit(row)
    if fit is None:
        return None
    for aid in list(states):
        kept = []
        for item in states[aid]:
            if int(item[2].sample) < fit:
                kept.append(item)
            else:
                admit.rejected[(item[1], BEYOND_MEMORY)] += 1
        if kept:
            states[aid] = kept
        else:
            del states[aid]
    return fit


def _diagnostics(reader: AnyReader, decode, conns: list, names: set[str], admit) -> dict[str, dict]:
    """agent -> its newest report on ``<ns>/diagnostics`` (statuses of other names, another run or that do not
    parse are left out and counted as ``diagnostics`` rejections)."""
    from ..diagnostics import report_from_values

    conns = [c for c in conns if c.msgtype == wire.DIAGNOSTIC_ARRAY]
    out: dict[str, tuple[int, dict]] = {}
    for conn, ts, raw in reader.messages(connections=conns) if conns else ():
        try:
            msg = decode(raw, conn.msgtype, conn.topic)
            for st in msg.status:
                rep = report_from_values((kv.key, kv.value) for kv in st.values)
                name = st.hardware_id
                if names and name not in names:
                    admit.rejected[(conn.topic, "sender")] += 1
                    continue
                if admit._run_id is not None and rep.get("run_id") != admit._run_id:
                    admit.rejected[(conn.topic, "foreign_run")] += 1
                    continue
                if name not in out or ts >= out[name][0]:
                    out[name] = (ts, rep)
        except (BagError, ValueError, AttributeError, TypeError):
            admit.rejected[(conn.topic, "malformed")] += 1
    return {n: rep for n, (_, rep) in sorted(out.items())}


def _storage_of(path: Path) -> str:
    if path.is_file():
        return "mcap" if path.suffix == ".mcap" else "sqlite3"
    return "mcap" if any(p.suffix == ".mcap" for p in path.iterdir()) else "sqlite3"


def _segments(path: Path, topo_msgs: dict[int, tuple[int, Any]]) -> list[TopologySegment]:
    out: list[TopologySegment] = []
    for seg in sorted(topo_msgs):
        ts, m = topo_msgs[seg]
        rec, problem = wire.decode_topology(m)
        if problem is not None:
            raise BagError(f"{path}: topology segment {seg}: {problem}")
        out.append(rec._replace(recv_time_ns=int(ts)))
    for i in range(len(out) - 1):  # an open-ended segment ends where the next one starts
        cur, nxt = out[i], out[i + 1]
        if nxt.valid_from < cur.valid_until:
            out[i] = cur._replace(valid_until=nxt.valid_from)
    return out


def _trajectory(
    path: Path, states: dict[int, list[tuple[int, str, Any]]], topology: list[TopologySegment]
) -> tuple[Trajectory, tuple[CommStats, ...]]:
    agent_ids = sorted(states)
    kept: dict[int, dict[int, Any]] = {}
    dups: dict[int, int] = {}
    names: list[str] = []
    topic_of: dict[int, str] = {}
    gaps: dict[int, np.ndarray] = {}
    ages: dict[int, list[float]] = {}
    for aid in agent_ids:
        msgs = sorted(states[aid], key=lambda x: x[0])  # by receive time
        topics = {tp for _, tp, _ in msgs}
        if len(topics) > 1:
            raise BagError(f"{path}: agent_id {aid} is published on several topics: {sorted(topics)}")
        topic_of[aid] = topics.pop()
        frames = {m.header.frame_id for _, _, m in msgs}
        if len(frames) > 1:
            raise BagError(f"{path}: {topic_of[aid]}: agent_id {aid} carries several names {sorted(frames)}")
        names.append(frames.pop())
        by_sample: dict[int, Any] = {}
        d = 0
        for _, _, m in msgs:
            k = int(m.sample)
            if k in by_sample:
                d += 1
            else:
                by_sample[k] = m
        kept[aid], dups[aid] = by_sample, d
        stamps = np.array([ts for ts, _, _ in msgs], dtype=np.int64)
        gaps[aid] = np.diff(stamps)
        ages[aid] = [float(a) for _, _, m in msgs for a in np.asarray(m.neighbor_age, dtype=float)]
    if len(set(names)) != len(names):
        raise BagError(f"{path}: agent names are not unique across agent_ids {agent_ids}: {names}")

    samples = sorted({k for by in kept.values() for k in by})
    row = {k: i for i, k in enumerate(samples)}
    rows, n = len(samples), len(agent_ids)

    def first(field: str) -> np.ndarray:
        for aid in agent_ids:
            for m in kept[aid].values():
                return np.asarray(getattr(m, field), dtype=float)
        raise AssertionError

    p = first("y").size
    rp = first("xi_hat").size
    t = np.full(rows, np.nan)
    y = np.full((rows, n, p), np.nan)
    xi = np.full((rows, n, rp), np.nan)
    v = np.full((rows, n, p), np.nan)
    u_list, x_list, phi_list = [], [], []

    def check(arr: np.ndarray, size: int, what: str, topic: str, k: int) -> np.ndarray:
        if arr.size != size:
            raise BagError(f"{path}: {topic} sample {k}: {what}: expected {size} entries, found {arr.size}")
        return arr

    for a, aid in enumerate(agent_ids):
        topic = topic_of[aid]
        some = next(iter(kept[aid].values()))
        m_i = len(some.u)
        n_i = len(some.x)
        f_i = len(some.phi)
        u_a = np.full((rows, m_i), np.nan)
        x_a = np.full((rows, n_i), np.nan)
        phi_a = np.full((rows, f_i), np.nan)
        for k, m in kept[aid].items():
            r = row[k]
            if math.isnan(t[r]):
                t[r] = float(m.t)
            y[r, a] = check(np.asarray(m.y, dtype=float), p, "y", topic, k)
            xi[r, a] = check(np.asarray(m.xi_hat, dtype=float), rp, "xi_hat", topic, k)
            v[r, a] = check(np.asarray(m.v, dtype=float), p, "v", topic, k)
            u_a[r] = check(np.asarray(m.u, dtype=float), m_i, "u", topic, k)
            x_a[r] = check(np.asarray(m.x, dtype=float), n_i, "x", topic, k)
            phi_a[r] = check(np.asarray(m.phi, dtype=float), f_i, "phi", topic, k)
        u_list.append(u_a)
        x_list.append(x_a)
        phi_list.append(phi_a)

    k_max = samples[-1] if samples else -1
    comm = tuple(
        CommStats(
            agent_id=aid,
            agent_name=names[a],
            topic=topic_of[aid],
            message_count=len(states[aid]),
            missing_samples=tuple(k for k in range(k_max + 1) if k not in kept[aid]),
            duplicate_count=dups[aid],
            recv_gap_ns=Stats.of(gaps[aid]),
            neighbor_age_s=Stats.of(ages[aid]),
        )
        for a, aid in enumerate(agent_ids)
    )
    traj = Trajectory(
        t=t,
        agent_names=tuple(names),
        y=y,
        xi_hat=xi,
        v=v,
        u=u_list,
        x=x_list,
        phi=phi_list,
        mode=modes_at(topology, t),
        meta={"sample": np.asarray(samples, dtype=np.int64), "agent_ids": tuple(agent_ids)},
    )
    return traj, comm

