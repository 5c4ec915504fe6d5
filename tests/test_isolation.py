"""Runs that share a domain stay apart: decoding, the content filter by run id, bags, namespaces.

* A normal publisher's bytes (rclpy ``serialize_message``, sent raw: they carry the typesupport's
  trailing bytes) of another run are refused as ``foreign_run`` by the agents' links and the monitor,
  not as ``malformed`` (with the middleware's filter off, so that they reach the receivers).
* consensus_agent.run_filter: the middleware drops another run's messages before the keep-last reader
  history, so they cannot push this run's samples out of it (with the filter off they do: the control
  case); the filter compares the full uint64; a type without run_id is refused before anything is made.
* A lockstep launch (paper example, T = 10 s) under a flood of another run's AgentState on agent1's
  topic (>= 1500 msgs/s over the whole launch, the QoS of the agents' state writers, for which Fast DDS
  filters on the readers' side) equals the centralised reference bit for bit. (Measured with the filter
  off: the run stalls at sample 3, agent1's samples pushed out of its neighbours' histories.)
* A writer with the agents' writer QoS keeps publishing while filtered readers come and go (Fast DDS
  2.14's writer-side filtering, which that QoS avoids, crashes the writer then: docs/topics.md).
* Two launches of one experiment, one domain, one namespace, each with --record: each bag holds its own
  run only (every run_id, the Experiment's runtime.run_id, every diagnostics status).
* Two launches in two namespaces on one explicit --domain-id both run (the domain check counts the
  run's own namespace only).

Expectations come from outside the code under test: the centralised reference, the run ids the
launcher wrote into each run's config.yaml, the flooder's own count of what it published.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import domain_coordinator
import numpy as np
import pytest
import yaml

pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from consensus_agent import qos, run_filter  # noqa: E402
from consensus_agent.links import NeighbourLink  # noqa: E402
from consensus_agent.monitor import RunMonitor  # noqa: E402
from consensus_core import wire  # noqa: E402
from consensus_core.config import load_experiment  # noqa: E402
from consensus_core.design import design_network  # noqa: E402
from consensus_core.simulation.reference import simulate_reference  # noqa: E402
from consensus_core.simulation.trajectory import load_npz  # noqa: E402
from consensus_interfaces.msg import AgentState  # noqa: E402

from rosfixtures import context, domain, no_run_filter  # noqa: E402,F401  (pytest fixtures)
from waiting import wait_for  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper_fixed.yaml"
LAUNCH = ROOT / "scripts" / "launch.py"
FLOODER = ROOT / "tests" / "flooder.py"
# Deadlines bound waits on a loaded 2-core machine; they are never expectations.
WAIT = 30.0
DEADLINE = 400.0


def small_design(run_id: int, depth: int = 10, **runtime):
    over = {"simulation": {"T": 0.2}, "runtime": {"lockstep_window": 2, "qos_depth": depth, "run_id": run_id,
                                                  **runtime}}
    return design_network(load_experiment(PAPER, overrides=over))


def state_bytes(design, k: int, run_id: int) -> bytes:
    """agent1's AgentState of sample k as a normal rclpy publisher serializes it (with run id ``run_id``)."""
    a = design.agents[0]
    m = AgentState()
    m.header.frame_id, m.agent_id, m.sample, m.t, m.run_id = a.name, 0, k, k * design.config.simulation.h, run_id
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(round(m.t * 1e9), 1_000_000_000)
    m.xi_hat = np.asarray(a.xi_hat0, dtype=float) + 0.01 * k
    m.y, m.v, m.u, m.x, m.phi = [float(m.xi_hat[0])], [0.0], [0.0], a.x0, a.phi0
    return serialize_message(m)


class Receivers:
    """agent3's link to agent1 (lockstep history) and a run monitor, and a driver publishing on agent1's topic."""

    def __init__(self, context, design) -> None:
        self.node = Node("agent3", namespace=design.config.runtime.namespace, context=context)
        self.link = NeighbourLink(self.node, design=design, peers=[0], buffered=[0],
                                  depth=design.config.runtime.qos_depth, keep_history=True)
        self.mon_node = Node("monitor", namespace=design.config.runtime.namespace, context=context)
        self.monitor = RunMonitor(self.mon_node, design, collect=False)
        self.driver = Node("driver", context=context)
        profile = qos.state_writer_qos(design.config.runtime.qos_depth)      # an agent's state writer's
        self.pub = self.driver.create_publisher(AgentState, wire.resolve(design.config.runtime.namespace,
                                                                         wire.state_topic("agent1")), profile)
        self.executor = SingleThreadedExecutor(context=context)
        for n in (self.node, self.mon_node, self.driver):
            self.executor.add_node(n)
        self.spin_until(lambda: self.pub.get_subscription_count() >= 2
                        and all(s.get_publisher_count() >= 1 for s in self.link.subscriptions), "the match")

    def spin_until(self, predicate, what: str) -> None:
        deadline = time.monotonic() + WAIT
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {WAIT:g} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def spin_quiet(self, seconds: float = 0.5) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown()
        for n in (self.node, self.mon_node, self.driver):
            n.destroy_node()


# ------------------------------------------------------------------------------------------------
# the receivers' reasons
# ------------------------------------------------------------------------------------------------
def test_another_runs_serialize_message_bytes_count_as_foreign_run(context, no_run_filter, capfd):
    d = small_design(run_id=7)
    r = Receivers(context, d)
    try:
        foreign, own = state_bytes(d, 0, run_id=8), state_bytes(d, 0, run_id=7)
        assert len(own) > len(_exact(d, 0, 7))       # the bytes carry the typesupport's trailing bytes
        r.pub.publish(foreign)
        r.spin_until(lambda: sum(r.link.dropped.values()) == 1 and sum(r.monitor.dropped.values()) == 1,
                     "the foreign message at both receivers")
        r.pub.publish(own)
        r.spin_until(lambda: r.link.newest(0) == 0 and r.monitor.received[0] == 1, "this run's sample 0")
        assert dict(r.link.dropped) == {("agent1", "foreign_run"): 1}
        assert dict(r.monitor.dropped) == {("agent1", "foreign_run"): 1}
        np.testing.assert_array_equal(r.link.payload_at(0, 0), np.asarray(d.agents[0].xi_hat0, dtype=float))
        # the fallback is counted and said once per node (two nodes here: agent3, monitor)
        assert run_filter.status(r.node) == {"filtered": 0, "unfiltered": ["/consensus/agent1/state"],
                                             "reason": "off in this test"}
        assert run_filter.status(r.mon_node)["filtered"] == 0
        assert len(run_filter.status(r.mon_node)["unfiltered"]) == d.N + 1     # every state, the topology
    finally:
        r.close()
    assert capfd.readouterr().err.count("no content filter by run id") == 2


def _exact(design, k: int, run_id: int) -> bytes:
    """The same message as :func:`state_bytes`, its exact bytes (consensus_core.cdr, no trailing bytes)."""
    from consensus_core import cdr

    return bytes(cdr.encode_state(cdr.decode_state(state_bytes(design, k, run_id))))


# ------------------------------------------------------------------------------------------------
# the content filter
# ------------------------------------------------------------------------------------------------
FLOOD = 2000      # another run's messages after this run's samples 0..9, into a history of depth 10


@pytest.mark.parametrize("filtered", [True, False], ids=["filter", "no-filter"])
def test_another_runs_flood_cannot_push_this_runs_samples_out_of_the_history(context, monkeypatch, filtered):
    # Writer and readers in one process: Fast DDS delivers intra-process and filters on the reader side
    # only, as for a writer that does not filter for its readers. Nothing is taken while the driver
    # publishes, so every message is in the readers' keep-last 10 histories before the first take.
    own = 2**63 + 5                    # beyond int64: the filter must compare the full uint64
    if not filtered:
        monkeypatch.setattr(run_filter, "set_filter", lambda sub, run_id: (run_filter.RCL_RET_UNSUPPORTED, "off"))
    d = small_design(run_id=own)
    r = Receivers(context, d)
    try:
        assert run_filter.status(r.node)["filtered"] == (1 if filtered else 0)
        for k in range(10):
            r.pub.publish(state_bytes(d, k, own))
        for n in range(FLOOD):         # the neighbouring ids too: a filter on floats would let them through
            r.pub.publish(state_bytes(d, n % 6, own + (1 if n % 2 else -1)))
        if filtered:
            r.spin_until(lambda: r.link.newest(0) == 9 and r.monitor.received[0] == 10, "samples 0..9")
            r.spin_quiet()
            # every sample of this run, nothing of the other: the middleware dropped it before the history
            assert [k for k in range(10) if r.link.payload_at(0, k) is not None] == list(range(10))
            assert dict(r.link.dropped) == {} and dict(r.monitor.dropped) == {}
        else:
            # the control: the history holds the flood's newest 10, this run's samples are gone
            r.spin_until(lambda: r.link.dropped[("agent1", "foreign_run")] == 10, "the flood's last 10")
            r.spin_quiet()
            assert r.link.newest(0) == -1 and dict(r.link.dropped) == {("agent1", "foreign_run"): 10}
    finally:
        r.close()


def test_a_run_filter_needs_a_type_with_run_id(context):
    from std_msgs.msg import String

    node = Node("probe", context=context)
    try:
        with pytest.raises(ValueError, match="uint64 run_id, found 'String'"):
            run_filter.create_subscription(node, String, "chatter", lambda m: None, qos.ready_qos(), run_id=5)
        with pytest.raises(ValueError, match="run id"):
            run_filter.create_subscription(node, AgentState, "s", lambda m: None, qos.state_qos(10), run_id=2**64)
        assert list(node.subscriptions) == []                   # nothing was created
        assert run_filter.status(node) == {"filtered": 0, "unfiltered": [], "reason": None}
    finally:
        node.destroy_node()
    assert wire.run_filter_parameters(2**64 - 1) == ("18446744073709551615",)
    # runtime.run_filter: false asks for no filter at all (nothing set, nothing reported as unfiltered)
    assert run_filter.filter_id(small_design(7).config.runtime) == 7
    assert run_filter.filter_id(small_design(7, run_filter=False).config.runtime) is None


def test_the_launchers_summary_names_unfiltered_subscriptions():
    from consensus_agent.launch.reliability import reliability_report

    base = {"rejected": {}, "run_filter": {"filtered": 3, "unfiltered": [], "reason": None}}
    bad = {"rejected": {}, "run_filter": {"filtered": 0, "unfiltered": ["/consensus/agent1/state", "/consensus/topology"],
                                          "reason": "rcl_subscription_set_content_filter returned 3"}}
    rel = reliability_report(None, ["a1", "a2"], reports={"a1": base, "a2": bad})
    assert rel["unfiltered"] == {"a2": ["/consensus/agent1/state", "/consensus/topology"]}
    assert rel["warnings"] == ["a2: no content filter by run id on 2 subscription(s) (rcl_subscription_set_content_filter "
                               "returned 3): another run's traffic can push this run's samples out of them"]


# ------------------------------------------------------------------------------------------------
# a launch under a flood
# ------------------------------------------------------------------------------------------------
class Flooder:
    """tests/flooder.py in its own process on ``domain``: another run's AgentState on agent1's topic."""

    def __init__(self, tmp_path: Path, domain: int, *, run_id: int, rate: float = 2000.0) -> None:
        self.out = tmp_path / "flood.json"
        env = {**_env(), "ROS_DOMAIN_ID": str(domain)}
        self.proc = subprocess.Popen([sys.executable, str(FLOODER), "--topic", "/consensus/agent1/state",
                                      "--run-id", str(run_id), "--rate", str(rate), "--out", str(self.out)],
                                     env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def samples(self) -> list[list[float]]:
        try:
            return json.loads(self.out.read_text())["samples"]
        except (OSError, ValueError, KeyError):
            return []

    def stop(self) -> list[list[float]]:
        """Stop it; its counts (and, in ``self.log``, what it printed: nothing when all went well)."""
        alive = self.proc.poll() is None
        if alive:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.log = self.proc.communicate(timeout=60)[0]
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.log = self.proc.communicate()[0]
        self.log = ("" if alive else f"[it had ended by itself: exit {self.proc.returncode}]\n") + self.log
        return self.samples()


def _env() -> dict[str, str]:
    import os

    return dict(os.environ)


def _published_between(samples: list[list[float]], t0: float, t1: float) -> float:
    """Messages the flooder had published by t1 minus those by t0 (its own counts; linear in between)."""
    t = np.array([s[0] for s in samples])
    n = np.array([s[1] for s in samples], dtype=float)
    assert t[0] <= t0 and t1 <= t[-1], "the flood did not cover the whole launch"
    return float(np.interp(t1, t, n) - np.interp(t0, t, n))


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_lockstep_launch_under_a_flood_equals_the_reference(tmp_path):
    out = tmp_path / "run"
    with domain_coordinator.domain_id() as did:
        flood = Flooder(tmp_path, did, run_id=4242)
        try:
            wait_for(lambda: len(flood.samples()) >= 3 or flood.proc.poll() is not None, WAIT, "the flood to start")
            assert flood.proc.poll() is None, flood.proc.communicate()[0]
            t0 = time.monotonic()
            r = subprocess.run([sys.executable, str(LAUNCH), "--config", str(PAPER), "--T", "10", "--domain-id",
                                str(did), "--out", str(out), "--timeout", "600", "--discovery-timeout", "240",
                                "--quiet"], capture_output=True, text=True, timeout=DEADLINE)
            t1 = time.monotonic()
        finally:
            samples = flood.stop()
    assert r.returncode == 0, r.stdout + r.stderr
    # the flood went on during the whole launch, at >= 1500 msgs/s (the flooder's own count)
    assert samples and samples[-1][0] >= t1, flood.log
    rate = _published_between(samples, t0, t1) / (t1 - t0)
    assert rate >= 1500, rate
    # and it reached this run: agent1's state subscribers (agent2, agent3, the launcher's monitor) matched it
    assert max(s[2] for s in samples if t0 <= s[0] <= t1) >= 3, samples
    # bit for bit the reference: no sample was lost or replaced
    cfg = load_experiment(out / "config.yaml")
    assert cfg.runtime.run_id != 4242
    ref = simulate_reference(design_network(cfg))
    traj = load_npz(out / "trajectory.npz")
    for name in ("t", "y", "xi_hat", "v"):
        np.testing.assert_array_equal(getattr(traj, name), getattr(ref, name), err_msg=name)
    for i in range(cfg.num_agents):
        for name in ("x", "u", "phi"):
            np.testing.assert_array_equal(getattr(traj, name)[i], getattr(ref, name)[i], err_msg=f"{name}[{i}]")
    # every subscription of every agent carried the filter, so no foreign message reached a receiver
    for a in cfg.agents:
        report = json.loads((out / "reports" / f"{a.name}.json").read_text())
        assert report["run_filter"]["unfiltered"] == [] and report["run_filter"]["filtered"] >= 1, report
        assert report["rejected"] == {}, report
    assert json.loads((out / "summary.json").read_text())["reliability"]["monitor_rejected"] == {}


#: rounds of reader churn: with --infinite-lease the flooder crashed (SIGSEGV in publish) in 3 of 3 runs, each within 6 s
ROUNDS = 60


def _published(path: Path) -> int:
    try:
        return int(json.loads(path.read_text())["samples"][-1][1])
    except (OSError, ValueError, KeyError, IndexError):
        return 0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_writer_with_the_agents_qos_survives_filtered_readers_coming_and_going(context, domain):
    # ROUNDS rounds of 3 filtered readers created, matched by the flooder's writer (2000 msgs/s), published to,
    # destroyed. With a plain publisher's infinite liveliness (tests/flooder.py --infinite-lease) Fast DDS 2.14
    # filters on the writer and the writer crashes in such churn (measured: see ROUNDS); the agents' writer QoS
    # leaves the filtering to the readers.
    import os

    out = Path(os.environ.get("TMPDIR", "/tmp")) / f"churn-{os.getpid()}-{domain}.json"
    flood = subprocess.Popen([sys.executable, str(FLOODER), "--topic", "/consensus/agent1/state", "--run-id", "99",
                              "--rate", "2000", "--out", str(out)], env={**_env(), "ROS_DOMAIN_ID": str(domain)},
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node = Node("churn", namespace="/consensus", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        for n in range(ROUNDS):
            subs = [run_filter.create_subscription(node, AgentState, "agent1/state", lambda raw: None,
                                                   qos.state_qos(10), run_id=7, raw=True) for _ in range(3)]
            deadline = time.monotonic() + WAIT
            while not all(s.get_publisher_count() >= 1 for s in subs) and flood.poll() is None:
                assert time.monotonic() < deadline, f"round {n}: the flooder's writer never matched"
                executor.spin_once(timeout_sec=0.02)
            # the writer goes on publishing (>= 500 messages) while these readers are matched
            start = _published(out)
            while _published(out) < start + 500 and flood.poll() is None:
                assert time.monotonic() < deadline, f"round {n}: the flooder stopped publishing"
                executor.spin_once(timeout_sec=0.02)
            assert flood.poll() is None, flood.communicate()[0]
            for s in subs:
                node.destroy_subscription(s)
        assert run_filter.status(node)["filtered"] == 3 * ROUNDS
    finally:
        executor.shutdown()
        node.destroy_node()
        alive = flood.poll() is None
        if alive:
            flood.send_signal(signal.SIGINT)
        text = flood.communicate(timeout=60)[0]
        out.unlink(missing_ok=True)
    assert alive and flood.returncode == 0, text


# ------------------------------------------------------------------------------------------------
# two runs, one domain
# ------------------------------------------------------------------------------------------------
def _launch(out: Path, did: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(LAUNCH), "--config", str(PAPER), "--domain-id", str(did),
                             "--out", str(out), "--timeout", "600", "--discovery-timeout", "240", "--quiet", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _finish(procs: dict[str, subprocess.Popen]) -> dict[str, tuple[int, str]]:
    done = {}
    try:
        for name, p in procs.items():
            done[name] = (p.wait(timeout=DEADLINE), p.stdout.read())
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    return done


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_two_runs_in_one_namespace_each_record_only_their_own(tmp_path):
    from rosbags.highlevel import AnyReader

    from consensus_core.bag import read_run
    from consensus_core.diagnostics import report_from_values

    runs = {n: tmp_path / n for n in ("a", "b")}
    with domain_coordinator.domain_id() as did:
        # --domain-check 0: the two share the domain and the namespace on purpose
        done = _finish({n: _launch(out, did, "--T", "3", "--record", "--domain-check", "0")
                        for n, out in runs.items()})
    for n, (rc, text) in done.items():
        assert rc == 0, f"{n}: {text[-3000:]}"
    run_ids = {n: yaml.safe_load((out / "config.yaml").read_text())["runtime"]["run_id"] for n, out in runs.items()}
    assert run_ids["a"] != run_ids["b"]
    spans, left_out = {}, {}
    for n, out in runs.items():
        own, counts = run_ids[n], {}
        with AnyReader([out / "bag"]) as reader:
            for conn, _, raw in reader.messages():
                msg = reader.deserialize(raw, conn.msgtype)
                counts[conn.msgtype] = counts.get(conn.msgtype, 0) + 1
                if conn.msgtype == wire.EXPERIMENT:
                    found = yaml.safe_load(msg.config_yaml)["runtime"]["run_id"]
                elif conn.msgtype == wire.DIAGNOSTIC_ARRAY:
                    found = {report_from_values((kv.key, kv.value) for kv in st.values)["run_id"] for st in msg.status}
                    found = found.pop() if found == {own} else found
                else:
                    found = msg.run_id
                assert found == own, (n, conn.topic, found, own)
        # every sample of every agent; the recorder's own Experiment and its manager's (not the other run's)
        assert counts[wire.AGENT_STATE] == 5 * 301 and counts[wire.EXPERIMENT] == 2, counts
        assert counts[wire.DIAGNOSTIC_ARRAY] >= 5, counts
        rec = read_run(out / "bag")
        spans[n] = (rec.start_time_ns, rec.start_time_ns + rec.wall_duration_s * 1e9)
        ref = simulate_reference(design_network(load_experiment(out / "config.yaml")))
        for name in ("y", "xi_hat", "v"):
            np.testing.assert_array_equal(getattr(rec.trajectory, name), getattr(ref, name), err_msg=f"{n} {name}")
        report = json.loads((out / "reports" / "recorder.json").read_text())
        # whatever the recorder left out, it left out as the other run's
        assert all(set(by) <= {"foreign_run"} for by in report["left_out"].values()), report["left_out"]
        assert report["run_filter"]["unfiltered"] == [], report["run_filter"]
        left_out[n] = sum(sum(by.values()) for by in report["left_out"].values())
    # the two recordings overlapped in time (else this test would show nothing), and the other run's
    # messages without run_id field (Experiment, diagnostics: no filter in the middleware) did reach them
    assert max(s[0] for s in spans.values()) < min(s[1] for s in spans.values()), spans
    assert all(n > 0 for n in left_out.values()), left_out


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_runs_in_two_namespaces_share_an_explicit_domain(tmp_path):
    with domain_coordinator.domain_id() as did:
        # run a (3000 lockstep samples) is up before b starts and listens on the domain for 5 s
        a = _launch(tmp_path / "a", did, "--namespace", "/iso_a", "--T", "30")
        b = None
        try:
            wait_for(lambda: a.poll() is not None or all(
                "ready" in _read(tmp_path / "a" / "logs" / f"agent{i}.log") for i in range(1, 6)), 120.0,
                "run a's agents")
            assert a.poll() is None, a.communicate()[0]
            b = _launch(tmp_path / "b", did, "--namespace", "/iso_b", "--T", "1", "--domain-check", "5")
            # b starts its nodes (processes.json) only after its domain check: a was alive all through it
            wait_for(lambda: b.poll() is not None or (tmp_path / "b" / "processes.json").exists(), 120.0,
                     "run b past its domain check")
            assert a.poll() is None
        finally:
            done = _finish({"a": a, **({"b": b} if b is not None else {})})
    for n, (rc, text) in done.items():
        assert rc == 0, f"{n}: {text[-3000:]}"
    assert "alive in namespace" not in done["b"][1]


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""
