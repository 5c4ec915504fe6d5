"""Forged progress against a real lockstep run: scripts/launch.py (5 agent processes, the topology manager,
the launcher's monitor) on the paper's example, and a node of this test on the run's ROS domain that
knows what anyone on the network can read (the run id, in the ``experiment`` message).

Once the run is under way the test publishes one AgentProgress per victim, with the run's id and the
last sample: for agent3 and agent4 (whose reports agent1, agent2 and agent3 read for their flow
control), and in the second case also for the launcher's monitor (an observer every agent counts in its
window: without it, nothing holds agents 1..3 back). W = 1, so a reader freed of its flow control is soon
more than W samples ahead of an out-neighbour: a receiver that refused such samples as ``ahead`` lost
them and stalled (the second case did, in one of two runs, before receivers held them).

Expected (consensus_core.progress, "Forged progress"): the run completes; its trajectory equals the
centralised reference bit for bit; no receiver refused a sample of any agent (only progress reports
appear among the rejections); a reader that took a forged report counted it once as ``progress_clamped``
(a claim beyond what the sender can have reached); whatever a receiver held it released by the end.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from consensus_agent import qos
from consensus_agent.launch import group_members
from consensus_core import cdr, wire
from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.simulation.reference import simulate_reference
from consensus_core.simulation.trajectory import load_npz
from consensus_interfaces.msg import AgentProgress, Experiment

from rosfixtures import domain  # noqa: E402,F401  (pytest fixture)
from waiting import wait_for  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "scripts" / "launch.py"
PAPER = ROOT / "configs" / "paper_fixed.yaml"
NAMESPACE = "/consensus"              # runtime.namespace of the config (the launcher is given none)
MONITOR = "launch_monitor"            # the launcher's monitor node (an observer in the window)
# Deadlines bound waits on a loaded 2-core machine; they are never expectations.
STARTUP, RUN = 120.0, 300.0


def _fields(traj):
    yield "y", traj.y
    yield "xi_hat", traj.xi_hat
    yield "v", traj.v
    for name in ("x", "phi", "u"):
        for i, a in enumerate(getattr(traj, name)):
            yield f"{name}[{i}]", a


def _node_pids(run_dir: Path) -> list[int]:
    try:
        return [p["pid"] for p in json.loads((run_dir / "processes.json").read_text())["processes"]]
    except (OSError, ValueError, KeyError):
        return []


class Forger:
    """A node on the run's domain: reads the run id from the ``experiment`` message and the agents' progress,
    and publishes forged AgentProgress reports."""

    def __init__(self, domain_id: int, victims: list[str]) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("forger", namespace=NAMESPACE, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.config: dict | None = None
        self.seen: dict[str, int] = {}
        self.node.create_subscription(Experiment, wire.EXPERIMENT_TOPIC, self._on_experiment, qos.experiment_qos())
        self.pubs = {v: self.node.create_publisher(AgentProgress, wire.progress_topic(v), qos.progress_qos())
                     for v in victims}

    def _on_experiment(self, msg) -> None:
        self.config = yaml.safe_load(msg.config_yaml)
        for a in self.config["agents"]:
            self.node.create_subscription(AgentProgress, wire.progress_topic(a["name"]),
                                          lambda raw, n=a["name"]: self._on_progress(n, raw), qos.progress_qos(),
                                          raw=True)

    def _on_progress(self, name: str, raw: bytes) -> None:
        self.seen[name] = cdr.decode_progress(raw).sample

    def spin_until(self, predicate, timeout: float, what: str, proc: subprocess.Popen) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if proc.poll() is not None:
                raise AssertionError(f"the launcher ended (status {proc.returncode}) while waiting for {what}")
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def matched(self, victim: str, readers: list[str]) -> bool:
        """The forged report's writer has matched every subscription on the victim's progress topic, the
        readers' among them."""
        pub = self.pubs[victim]
        subs = self.node.get_subscriptions_info_by_topic(pub.topic_name)
        return set(readers) <= {s.node_name for s in subs} and pub.get_subscription_count() >= len(subs)

    def spin_while_running(self, proc: subprocess.Popen, timeout: float) -> None:
        """Keep the forger alive (its reports latched) until the launcher ends."""
        deadline = time.monotonic() + timeout
        while proc.poll() is None:
            if time.monotonic() > deadline:
                raise AssertionError(f"the run did not end within {timeout:g} s")
            self.executor.spin_once(timeout_sec=0.05)

    def forge(self) -> None:
        """One report per victim: the run's id, the last sample, its stamp (every check but authenticity)."""
        cfg = self.config
        names = [a["name"] for a in cfg["agents"]]
        h = float(cfg["simulation"]["h"])
        last = int(round(float(cfg["simulation"]["T"]) / h))
        for v, pub in self.pubs.items():
            sender = names.index(v) if v in names else len(names)      # an observer reports as agent N
            pub.publish(cdr.encode_progress(wire.ProgressSample(
                agent_id=sender, name=v, sample=last, stamp_ns=wire.progress_stamp_ns(last, h),
                run_id=int(cfg["runtime"]["run_id"]))))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


# which agents read whose progress on the paper's graph (receiver <- sender: agent1 <-> agent2, agent3 <- 1, 2,
# agent4 <- 3, 5, agent5 <- 2, 4): a report of o is read by the in-neighbours of o that are not also its
# out-neighbours (those know o by its states), and the monitor's by every agent
READERS = {"agent3": ["agent1", "agent2"], "agent4": ["agent3"],
           MONITOR: ["agent1", "agent2", "agent3", "agent4", "agent5"]}


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize("victims", [["agent3", "agent4"], ["agent3", "agent4", MONITOR]],
                         ids=["two-agents", "two-agents-and-the-monitor"])
def test_a_forged_progress_report_does_not_stop_a_lockstep_run(tmp_path, domain, victims):  # noqa: F811
    out, launch_log = tmp_path / "run", tmp_path / "launch.log"
    with launch_log.open("w") as sink:       # a file, not a pipe: nothing can block the launcher's output
        proc = subprocess.Popen(
            [sys.executable, str(LAUNCH), "--config", str(PAPER), "--T", "10", "--mode", "lockstep",
             "--set", "runtime.lockstep_window=1", "--domain-id", str(domain), "--out", str(out), "--quiet"],
            stdout=sink, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    forger = None
    try:
        # the launcher first checks that nobody else is on the domain: appear once its nodes have started
        wait_for(lambda: (out / "logs" / "topology_manager.log").exists() or proc.poll() is not None, STARTUP,
                 "the launcher to start its nodes")
        forger = Forger(domain, victims)
        forger.spin_until(lambda: forger.config is not None and len(forger.seen) == 5
                          and min(forger.seen.values()) >= 40, STARTUP, "the run under way (every agent past 40)",
                          proc)
        # every reader of each victim's progress matched (keep last 1, transient local: a late match still
        # gets the report, but it is meant to arrive mid-run)
        forger.spin_until(lambda: all(forger.matched(v, READERS[v]) for v in victims), STARTUP,
                          "the readers matched", proc)
        forger.forge()
        forger.spin_while_running(proc, RUN)
    finally:
        if forger is not None:
            forger.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        log = launch_log.read_text()
        for pid in _node_pids(out):
            for member in group_members(pid):
                os.kill(member, signal.SIGKILL)
    assert proc.returncode == 0, log
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_status"] == 0, log

    # bit for bit the centralised reference of the run's own config (its run id, W = 1, T = 10)
    ref = simulate_reference(design_network(load_experiment(out / "config.yaml")))
    traj = load_npz(out / "trajectory.npz")
    assert traj.y.shape == (1001, 5, 1)
    for (name, a), (_, b) in zip(_fields(traj), _fields(ref)):
        np.testing.assert_array_equal(a, b, err_msg=name)

    agents = [f"agent{i}" for i in range(1, 6)]
    reports = {a: json.loads((out / "reports" / f"{a}.json").read_text()) for a in agents}
    for a, rep in reports.items():
        assert rep["done"] and rep["failure"] is None, (a, rep)
        # no sample of any agent refused: the only rejections are of progress reports
        state = {who: by for who, by in rep["rejected"].items()
                 if any(not reason.startswith("progress_") for reason in by)}
        assert state == {}, (a, rep["rejected"])
        # whatever came before this agent's window reached it was released (admitted) by the end
        assert all(h["now"] == 0 for h in rep["held"].values()), (a, rep["held"])
    # a forged report that a reader took was counted once, as a claim beyond what its sender can have reached
    # (not past the reader's sample + 1; the monitor not past the reader's sample). A reader keeps the last
    # report only (keep last 1, across writers), so where the real sender's next report (every sample, W = 1)
    # came first the forged one was overwritten unread and did nothing there; some reader took one.
    clamped = {(reader, v): reports[reader]["rejected"].get(v, {}).get("progress_clamped", 0)
               for v in victims for reader in READERS[v]}
    assert set(clamped.values()) <= {0, 1} and sum(clamped.values()) >= 1, clamped
    assert summary["reliability"]["monitor_rejected"] == {}
