"""Tests of consensus_agent.launch (process management and the run path) and scripts/launch.py.

1. The process manager against dummy children (plain ``python -c`` style scripts) that stop on
   SIGINT, ignore SIGINT, ignore SIGINT and SIGTERM, exit early with status 3, leave a stubborn
   grandchild behind, ...: escalation, naming of the failing process, no process left alive.
   Every wait is a condition with a deadline; elapsed times appear only as lower bounds that the
   escalation deadlines imply.
2. scripts/launch.py with stand-in node modules (no ROS nodes needed): the failing node is named with
   its log tail, SIGINT/SIGTERM of the launcher give 130/143 and stop every node, --namespace reaches
   every node; consensus_agent.launch.run_experiment called in process returns the same facts as
   summary.json.
3. --inprocess on the paper example, compared with the centralised reference. (The end-to-end run of
   the real nodes in one process each, 5 agents + topology manager + recorder, compared with the
   reference, and the recorder's place in the start and stop order: tests/test_recorder.py, section 6,
   on one shared run.)
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from consensus_agent.launch import (
    Ending,
    LaunchError,
    ProcessManager,
    ProcessSpec,
    ProcessStartError,
    group_members,
    pid_alive,
    tail,
)

from rosfixtures import context, domain  # noqa: E402,F401  (pytest fixtures)
from sidebyside import run_side_by_side  # noqa: E402
from waiting import wait_for  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "scripts" / "launch.py"
PAPER = ROOT / "configs" / "paper_fixed.yaml"

# Generous deadlines: CI is a loaded 2-core machine. They bound waits; they are never expectations.
STARTUP = 60.0




# ------------------------------------------------------------------------------------------------
# dummy children
# ------------------------------------------------------------------------------------------------
DUMMY = textwrap.dedent('''
    import os, signal, subprocess, sys, time
    mode = sys.argv[1]

    def stop(signum, frame):
        print("got", signal.Signals(signum).name, flush=True)
        sys.exit(0)

    if mode == "clean":
        signal.signal(signal.SIGINT, stop)
    elif mode == "ignore-int":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    elif mode == "ignore-int-term":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    elif mode == "hang":         # a node stuck in its shutdown: deaf to SIGINT and SIGTERM, dumps stacks on SIGUSR1
        import faulthandler
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    elif mode == "int-fails":
        def bad(signum, frame):
            print("cleanup failed", flush=True)
            os._exit(4)
        signal.signal(signal.SIGINT, bad)
    elif mode == "early3":
        print("about to fail: bad parameter", flush=True)
        sys.exit(3)
    elif mode == "done0":
        print("one-shot done", flush=True)
        sys.exit(0)
    elif mode == "grandchild":
        # leader stops on SIGINT; its child (same process group) ignores SIGINT and SIGTERM
        signal.signal(signal.SIGINT, stop)
        gc = subprocess.Popen([sys.executable, sys.argv[0], "ignore-int-term"])
        print("grandchild-pid", gc.pid, flush=True)
        # wait until the grandchild has installed its handlers
        log = sys.argv[2]
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and open(log).read().count("ready") < 1:
            time.sleep(0.02)
    elif mode == "stage-check":
        other = int(sys.argv[2])
        def check(signum, frame):
            try:
                os.kill(other, 0)
                state = open(f"/proc/{other}/stat").read().rsplit(")", 1)[1].split()[0]
                print("other alive" if state not in "ZX" else "other gone", flush=True)
            except (ProcessLookupError, FileNotFoundError):
                print("other gone", flush=True)
            sys.exit(0)
        signal.signal(signal.SIGINT, check)
    print("ready", flush=True)

    def stuck_in_shutdown():
        while True:
            time.sleep(1)

    stuck_in_shutdown()
''')


@pytest.fixture
def dummy(tmp_path):
    path = tmp_path / "dummy.py"
    path.write_text(DUMMY)

    def spec(name: str, mode: str, *extra: str, **kw) -> ProcessSpec:
        return ProcessSpec(name, (sys.executable, str(path), mode, *extra), **kw)

    return spec


@pytest.fixture
def manager(tmp_path):
    """A manager with short deadlines; whatever a test leaves running is killed afterwards."""
    pm = ProcessManager(tmp_path / "logs", sigint_timeout=1.0, sigterm_timeout=1.0, sigkill_timeout=10.0)
    yield pm
    for name in pm.names:
        with_group = group_members(pm.pid(name))
        for pid in with_group:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    pm.shutdown()


def wait_ready(pm: ProcessManager, name: str, count: int = 1) -> None:
    wait_for(lambda: pm.log_path(name).read_text().count("ready") >= count or
             pm.result(name).returncode is not None, STARTUP, f"{name} to be ready")
    assert pm.result(name).returncode is None, pm.tail(name)


# ------------------------------------------------------------------------------------------------
# 1. process manager
# ------------------------------------------------------------------------------------------------
def test_clean_stop_on_sigint(manager, dummy):
    pid = manager.start(dummy("clean", "clean"))
    wait_ready(manager, "clean")
    [r] = manager.shutdown()
    assert (r.name, r.returncode, r.ending, r.ok, r.early) == ("clean", 0, Ending.SIGINT, True, False)
    assert r.reason == "stopped on SIGINT"
    assert "got SIGINT" in manager.tail("clean")
    assert not pid_alive(pid)


def test_escalation_sigterm_then_sigkill(manager, dummy):
    pids = [manager.start(dummy("polite", "clean")), manager.start(dummy("deaf", "ignore-int")),
            manager.start(dummy("stubborn", "ignore-int-term"))]
    for n in ("polite", "deaf", "stubborn"):
        wait_ready(manager, n)
    t0 = time.monotonic()
    results = {r.name: r for r in manager.shutdown()}
    elapsed = time.monotonic() - t0
    assert results["polite"].ok and results["polite"].ending == Ending.SIGINT
    # ignored SIGINT: SIGTERM (default action) ended it after the 1 s SIGINT deadline
    deaf = results["deaf"]
    assert (deaf.ending, deaf.returncode, deaf.ok) == (Ending.SIGTERM, -signal.SIGTERM, False)
    assert "ignored SIGINT" in deaf.reason and "SIGTERM" in deaf.reason
    # ignored both: SIGKILL after SIGINT + SIGTERM deadlines (1 s + 1 s)
    stubborn = results["stubborn"]
    assert (stubborn.ending, stubborn.returncode, stubborn.ok) == (Ending.SIGKILL, -signal.SIGKILL, False)
    assert "killed with SIGKILL" in stubborn.reason
    # both deadlines were honoured (lower bound implied by the escalation schedule)
    assert elapsed >= 2.0
    assert all(not pid_alive(p) for p in pids)


def test_a_hung_process_leaves_its_stacks_in_its_log_before_sigkill(manager, dummy):
    # the stack-dump signal goes out before SIGKILL; the dump names the function the process hung in
    manager.start(dummy("hung", "hang", dump_signal=signal.SIGUSR1))
    manager.start(dummy("plain", "ignore-int-term"))     # no dump_signal: nothing but SIGKILL is sent
    wait_ready(manager, "hung")
    wait_ready(manager, "plain")
    results = {r.name: r for r in manager.shutdown()}
    hung = results["hung"]
    assert (hung.ending, hung.returncode) == (Ending.SIGKILL, -signal.SIGKILL)
    assert f"stacks of its threads before SIGKILL are at the end of {hung.log_path}" in hung.reason
    log = hung.log_path.read_text()
    assert "stuck_in_shutdown" in log and "Current thread" in log
    plain = results["plain"]
    assert (plain.ending, plain.returncode) == (Ending.SIGKILL, -signal.SIGKILL)
    assert "stacks" not in plain.reason and "stuck_in_shutdown" not in plain.log_path.read_text()


def test_non_zero_exit_after_sigint_is_a_failure(manager, dummy):
    manager.start(dummy("sloppy", "int-fails"))
    wait_ready(manager, "sloppy")
    [r] = manager.shutdown()
    assert (r.returncode, r.ending, r.ok) == (4, Ending.SIGINT, False)
    assert r.reason == "exited with status 4 after SIGINT"


def test_early_exit_is_named_with_its_log(manager, dummy):
    manager.start(dummy("worker", "clean"))
    manager.start(dummy("broken", "early3"))
    wait_ready(manager, "worker")
    ended = wait_for(lambda: manager.wait_any(0.5), STARTUP, "the broken process to exit")
    [r] = ended
    assert (r.name, r.returncode, r.early, r.ok, r.ending) == ("broken", 3, True, False, Ending.EXITED)
    assert r.reason == "exited early with status 3"
    assert "about to fail: bad parameter" in "\n".join(tail(r.log_path))
    assert [f.name for f in manager.failures()] == ["broken"]
    assert manager.running() == ["worker"]
    results = {x.name: x for x in manager.shutdown()}
    assert results["worker"].ok and not results["broken"].ok
    assert not pid_alive(results["worker"].pid)


def test_one_shot_exit_ok(manager, dummy):
    manager.start(dummy("job", "done0", exit_ok=True))
    [r] = wait_for(lambda: manager.wait_any(0.5), STARTUP, "the one-shot job to exit")
    assert (r.ok, r.early, r.reason) == (True, True, "finished with status 0")


def test_whole_process_group_is_stopped(manager, dummy, tmp_path):
    """The leader stops on SIGINT; its child ignores SIGINT and SIGTERM: SIGKILL to the group ends it."""
    log = tmp_path / "logs" / "family.log"
    leader = manager.start(dummy("family", "grandchild", str(log)))
    wait_ready(manager, "family", count=2)  # grandchild's and leader's "ready"
    text = manager.log_path("family").read_text()
    grandchild = int(text.split("grandchild-pid ")[1].split()[0])
    assert pid_alive(grandchild)
    assert set(group_members(leader)) == {leader, grandchild}
    [r] = manager.shutdown()
    assert r.returncode == 0 and r.ending == Ending.SIGINT
    assert not r.ok and "process group needed SIGKILL" in r.reason
    assert r.leftover == ()
    assert not pid_alive(leader) and not pid_alive(grandchild)
    assert group_members(leader) == []


def test_a_node_hung_in_teardown_after_its_work_is_a_warning_not_a_failure(manager, dummy, tmp_path):
    # Four nodes deaf to SIGINT and SIGTERM (killed at shutdown): an agent and the recorder whose reports say
    # their work is done (done / closed), an agent whose report says it is not, and a node with no report.
    from consensus_agent.launch.teardown import teardown_hangs

    reports = {"agent1": {"done": True, "sample": 10}, "agent2": {"done": False, "sample": 7},
               "recorder": {"closed": True, "complete": True}}
    for name in ("agent1", "agent2", "recorder", "topology_manager"):
        manager.start(dummy(name, "hang"))
        wait_ready(manager, name)
    results = {r.name: r for r in manager.shutdown()}
    assert {r.ending for r in results.values()} == {Ending.SIGKILL} and not any(r.ok for r in results.values())
    hung = teardown_hangs(results.values(), agents_of=lambda n: [n] if n.startswith("agent") else [],
                          report=reports.get, recorder="recorder")
    assert sorted(hung) == ["agent1", "recorder"]
    assert "node 'agent1' hung in its teardown after its work was done (ignored SIGINT" in hung["agent1"]
    # an agent group: every agent of the process must be done
    group = {"agents-a": ["agent1", "agent2"]}
    assert teardown_hangs([results["agent1"]], agents_of=lambda n: group.get(n, [n]), report=reports.get,
                          recorder="recorder") == {"agent1": hung["agent1"]}
    assert teardown_hangs([dataclasses.replace(results["agent1"], name="agents-a")], agents_of=group.get,
                          report=reports.get, recorder="recorder") == {}


def test_stop_stages_recorder_last(manager, dummy):
    node = manager.start(dummy("node", "clean"))
    manager.start(dummy("recorder", "stage-check", str(node), stop_stage=1))
    wait_ready(manager, "node")
    wait_ready(manager, "recorder")
    results = {r.name: r for r in manager.shutdown()}
    assert all(r.ok for r in results.values()), results
    # the recorder was asked to stop only once the stage-0 node was gone
    assert "other gone" in manager.tail("recorder")


def test_hurry_cuts_a_deadline_short(tmp_path, dummy):
    pm = ProcessManager(tmp_path / "logs", sigint_timeout=120.0, sigterm_timeout=120.0)
    pid = pm.start(dummy("deaf", "ignore-int"))
    wait_ready(pm, "deaf")
    timer = threading.Timer(0.5, pm.hurry)  # like a second Ctrl-C
    timer.start()
    t0 = time.monotonic()
    try:
        [r] = pm.shutdown()
    finally:
        timer.cancel()
    assert r.ending == Ending.SIGTERM
    assert time.monotonic() - t0 < 100.0  # well before the 120 s SIGINT deadline
    assert not pid_alive(pid)


def test_context_manager_stops_everything(tmp_path, dummy):
    with ProcessManager(tmp_path / "logs", sigint_timeout=1.0, sigterm_timeout=1.0) as pm:
        pids = [pm.start(dummy(f"n{i}", "clean")) for i in range(3)]
        for i in range(3):
            wait_ready(pm, f"n{i}")
    assert all(r.ok for r in pm.results())
    assert all(not pid_alive(p) for p in pids)


def test_start_errors(manager, dummy):
    with pytest.raises(ProcessStartError, match="'ghost'.*no-such-executable"):
        manager.start(ProcessSpec("ghost", ("/nonexistent/no-such-executable",)))
    manager.start(dummy("one", "clean"))
    with pytest.raises(LaunchError, match="already started"):
        manager.start(dummy("one", "clean"))
    with pytest.raises(LaunchError, match="no process named 'two'"):
        manager.result("two")


def test_spec_validation():
    with pytest.raises(ValueError, match="name"):
        ProcessSpec("a/b", ("true",))
    with pytest.raises(ValueError, match="argv"):
        ProcessSpec("a", ())
    with pytest.raises(ValueError, match="env"):
        ProcessSpec("a", ("true",), env={"X": 1})  # type: ignore[dict-item]
    with pytest.raises(ValueError, match="dump_signal"):
        ProcessSpec("a", ("true",), dump_signal=99999)
    assert ProcessSpec("a", ["true", "x"]).argv == ("true", "x")


def test_log_has_command_header(manager, dummy):
    manager.start(dummy("hdr", "clean", env={"FOO": "a b"}))
    wait_ready(manager, "hdr")
    first = manager.log_path("hdr").read_text().splitlines()[0]
    assert first.startswith("$ FOO='a b' ") and first.endswith("dummy.py clean")


def test_tail(tmp_path):
    p = tmp_path / "x.log"
    assert tail(p) == []
    p.write_text("".join(f"line {i}\n" for i in range(100)))
    assert tail(p, 3) == ["line 97", "line 98", "line 99"]
    assert tail(p, 5, max_bytes=30)[-1] == "line 99"  # cut first line dropped


def test_launch_package_is_ros_free():
    # the process-management core must not pull rclpy in (STYLE: launch core vs launch_ros)
    code = "import sys, consensus_agent.launch; print('rclpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=STARTUP, check=True)
    assert out.stdout.strip() == "False"


# ------------------------------------------------------------------------------------------------
# 2. scripts/launch.py with stand-in nodes
# ------------------------------------------------------------------------------------------------
FAKE_NODE = textwrap.dedent('''
    """Stand-in node: prints its argv, 'ready', then waits; behaviour chosen by FAKE_<agent> env vars."""
    import os, signal, sys, time
    name = next((a.split(":=", 1)[1] for a in sys.argv if a.startswith("agent:=")), "topology_manager")
    behaviour = os.environ.get("FAKE_" + name, "run")
    print("fake", name, " ".join(sys.argv[1:]), flush=True)
    if behaviour == "fail":
        print(name + ": error: parameter 'agent' is wrong", flush=True)
        sys.exit(3)
    if behaviour == "deaf":
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    print("ready", flush=True)
    try:
        while True:
            time.sleep(1)
    except KeyboardInterrupt:
        print("bye", flush=True)
''')


# scripts/launch.py's monitor is consensus_agent.monitor.RunMonitor (rclpy)


@pytest.fixture
def launcher(tmp_path):
    """Runs scripts/launch.py with stand-in node modules; cleans up every process it started."""
    (tmp_path / "fake_node.py").write_text(FAKE_NODE)
    started: list[tuple[subprocess.Popen, Path]] = []

    def run(*extra: str, env: dict | None = None) -> tuple[subprocess.Popen, Path]:
        out = tmp_path / f"run{len(started)}"
        full_env = dict(os.environ, PYTHONPATH=str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                        **(env or {}))
        proc = subprocess.Popen(
            [sys.executable, str(LAUNCH), "--config", str(PAPER), "--set", "simulation.T=0.5", "--out", str(out),
             "--agent-module", "fake_node", "--topology-module", "fake_node", *extra],
            env=full_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        started.append((proc, out))
        return proc, out

    yield run
    for proc, out in started:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for pid in _node_pids(out):
            for member in group_members(pid):
                os.kill(member, signal.SIGKILL)


def _node_pids(run_dir: Path) -> list[int]:
    try:
        return [p["pid"] for p in json.loads((run_dir / "processes.json").read_text())["processes"]]
    except (OSError, ValueError, KeyError):
        return []


def _all_ready(run_dir: Path, n: int) -> bool:
    logs = list((run_dir / "logs").glob("*.log"))
    return len(logs) == n and all("ready" in p.read_text() for p in logs)


def test_launcher_names_the_failing_node(launcher):
    proc, out = launcher(env={"FAKE_agent3": "fail"})
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 1, stdout + stderr
    assert "node 'agent3' failed: exited early with status 3" in stderr
    assert "agent3: error: parameter 'agent' is wrong" in stderr  # the tail of its log
    # the first report names the node that ended the run (others, stopped while still starting up,
    # may fail too: an interrupted Python start-up exits 1; they come after, marked as such)
    assert stderr.startswith("launch: node 'agent3' failed: exited early with status 3"), stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cause"] == "agent3"
    assert "agent3" in [n["name"] for n in summary["nodes"] if not n["ok"]]
    assert {n["name"] for n in summary["nodes"]} == {"topology_manager", "agent1", "agent2", "agent3", "agent4",
                                                     "agent5"}
    assert all(not pid_alive(p) for p in _node_pids(out))
    # the nodes got the effective config, ROS-style parameters and their node name
    log = (out / "logs" / "agent2.log").read_text()
    assert f"-p config:={out / 'config.yaml'} -p agent:=agent2 -p mode:=lockstep" in log
    assert "-r __node:=agent2" in log


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_launcher_signal_stops_every_node(launcher, sig, code):
    proc, out = launcher("--sigint-timeout", "2", "--sigterm-timeout", "2", env={"FAKE_agent4": "deaf"})
    wait_for(lambda: _all_ready(out, 6) or proc.poll() is not None, STARTUP, "all stand-in nodes ready")
    assert proc.poll() is None, proc.communicate()
    pids = _node_pids(out)
    assert len(pids) == 6
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stdout + stderr
    assert all(not pid_alive(p) for p in pids)
    nodes = {n["name"]: n for n in json.loads((out / "summary.json").read_text())["nodes"]}
    # agent4 ignored SIGINT: escalated to SIGTERM and reported; the others stopped on SIGINT
    assert nodes["agent4"]["ending"] == "sigterm" and not nodes["agent4"]["ok"]
    assert all(n["ok"] and n["ending"] == "sigint" for k, n in nodes.items() if k != "agent4")
    assert "node 'agent4' failed: ignored SIGINT" in stderr


def test_launcher_timeout(launcher):
    proc, out = launcher("--timeout", "3", "--quiet")
    stdout, stderr = proc.communicate(timeout=180)
    assert proc.returncode == 124, stdout + stderr
    assert "--timeout 3 s expired" in stdout
    assert all(not pid_alive(p) for p in _node_pids(out))


def test_sigkilled_launcher_leaves_no_orphan_nodes(launcher):
    # issue 10: SIGKILL gives the launcher no chance to stop its children; before PR_SET_PDEATHSIG
    # its 6 nodes stayed up orphaned while the domain was handed out again. Now the kernel kills them.
    proc, out = launcher()
    wait_for(lambda: _all_ready(out, 6) or proc.poll() is not None, STARTUP, "all stand-in nodes ready")
    assert proc.poll() is None, proc.communicate()
    pids = _node_pids(out)
    assert len(pids) == 6 and all(pid_alive(p) for p in pids)
    os.kill(proc.pid, signal.SIGKILL)                 # the launcher only, not its session
    proc.communicate(timeout=60)
    wait_for(lambda: not any(pid_alive(p) for p in pids), 30.0, "every node to die with the launcher")


def test_launcher_refuses_a_domain_where_other_nodes_live(tmp_path, context, domain):
    # another run's node is alive on the domain given with --domain-id: refused before anything starts
    from rclpy.node import Node

    other = Node("agent1", namespace="/consensus", context=context)
    try:
        # the launcher refuses as soon as it sees the node; the long window only bounds a loaded machine's
        # discovery (measured: 1 s was not always enough at load 9 on 2 cores)
        r = _run_cli("--config", str(PAPER), "--set", "simulation.T=0.1", "--domain-id", str(domain),
                     "--domain-check", "30", "--out", str(tmp_path / "run"))
    finally:
        other.destroy_node()
    assert r.returncode == 2, r.stdout + r.stderr
    assert (f"--domain-id {domain}: 1 node(s) of another run are alive in namespace /consensus on this domain: "
            "/consensus/agent1") in r.stderr
    assert not (tmp_path / "run" / "processes.json").exists()      # nothing was started


def _run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(LAUNCH), *args], capture_output=True, text=True, timeout=timeout)


def test_launcher_bad_input(tmp_path):
    cases = [(("--config", str(PAPER), "--set", "design.mu", "--out", str(tmp_path / "a")), "expected KEY=VALUE"),
             (("--config", str(PAPER), "--set", "design.nope=1", "--out", str(tmp_path / "b")), "nope"),
             (("--config", str(tmp_path / "missing.yaml")), "cannot read"),
             (("--config", str(PAPER), "--domain-id", "500"), "--domain-id")]
    results = run_side_by_side([[sys.executable, str(LAUNCH), *args] for args, _ in cases])
    for (args, expected), r in zip(cases, results):
        assert r.returncode == 2 and expected in r.stderr, (args, r.stderr)


# A configuration that cannot run is bad input on either path: the same exit status 2 and one line naming
# the problem, found before any node starts or the run directory gets a config.yaml. (--T 1e9: 10^11 samples
# of 5 agents need tens of TiB of trajectory, beyond any machine's memory.)
CONFIG_ERRORS = {
    "unknown key": (("--set", "design.bogus=1"), ["key 'design': unknown key(s) ['bogus']"]),
    "bad YAML": (("--config", "{bad_yaml}"), ["not valid YAML: line 3, column 1: while parsing a flow node"]),
    "bad --set YAML": (("--set", "design.mu=[1"), ["--set 'design.mu=[1': the value is not valid YAML: line 1"]),
    "non-Hurwitz poles": (("--set", "design.b=[-1.0,3.0]"),
                          ["assumption poles failed", "is positive", "b = [-1.0, 3.0]"]),
    "A1 violated": (("--set", "topology.graphs.0.edges=[[agent1,agent2,1.0]]"),
                    ["assumption A1 failed: graph 'G': expected a spanning tree"]),
    "unparsable expression": (("--set", "agents.0.f.0=x1+"), ["key 'agents[0].f[0]': cannot parse expression 'x1+'"]),
    "no relative degree": (("--set", "agents.0.g.2=0"), ["agent 'agent1': relative degree undefined"]),
    "bad runtime value": (("--set", "runtime.on_agent_failure=bogus"),
                          ["key 'runtime.on_agent_failure': expected one of", "found 'bogus'"]),
    "beyond memory": (("--T", "1e9"), ["key 'simulation.T':", "would need", "shorten simulation.T"]),
}


@pytest.mark.parametrize("case", sorted(CONFIG_ERRORS))
def test_config_errors_exit_2_with_one_line_in_process_and_multi_process(tmp_path, case):
    args, expected = CONFIG_ERRORS[case]
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("name: x\nagents: [\n")
    args = [a.format(bad_yaml=bad_yaml) for a in args]
    outs = [tmp_path / "multi", tmp_path / "inprocess"]
    results = run_side_by_side([[sys.executable, str(LAUNCH), "--config", str(PAPER), *args, "--out", str(out),
                                 "--timeout", "60", *(["--inprocess"] if out.name == "inprocess" else [])]
                                for out in outs])
    lines = []
    for out, r in zip(outs, results):
        assert r.returncode == 2, (out.name, r.stdout + r.stderr)
        assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1, (out.name, r.stderr)
        assert r.stderr.startswith("launch: error: ") and all(e in r.stderr for e in expected), (out.name, r.stderr)
        assert not (out / "config.yaml").exists() and not (out / "summary.json").exists()   # nothing ran
        lines.append(r.stderr.replace("the launcher's monitor", "MONITOR").replace("the in-process run's monitor",
                                                                                  "MONITOR"))
    if case == "beyond memory":      # the available memory moves between the two measurements
        lines = [ln.split(" more than ")[0] for ln in lines]
    assert lines[0] == lines[1]


def test_launcher_stops_before_any_node_when_the_step_cannot_be_compiled(tmp_path):
    """The launcher builds every agent's step before writing the design file: with CONSENSUS_STEP=compiled
    and no compiler that is one named error (exit 2), and no node is started."""
    env = dict(os.environ, CONSENSUS_STEP="compiled", CC=str(tmp_path / "no-such-cc"))
    r = subprocess.run([sys.executable, str(LAUNCH), "--config", str(PAPER), "--set", "simulation.T=0.1",
                        "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "no C compiler found" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "run" / "processes.json").exists() and not (tmp_path / "run" / "design.bin").exists()


def test_launcher_record_without_recorder(tmp_path):
    # a recorder module that is not installed (the hidden --recorder-module option names it)
    r = _run_cli("--config", str(PAPER), "--record", "--recorder-module", "consensus_agent.no_such_recorder",
                 "--out", str(tmp_path / "a"))
    assert r.returncode == 2
    assert "--record needs the recorder node consensus_agent.no_such_recorder" in r.stderr


def test_effective_config_reaches_the_nodes(launcher):
    proc, out = launcher("--set", "design.mu=0.25", "--mode", "realtime", "--timeout", "2", "--quiet")
    proc.communicate(timeout=180)
    from consensus_core.config import load_experiment
    cfg = load_experiment(out / "config.yaml")
    assert cfg.design.mu == 0.25 and cfg.simulation.T == 0.5 and cfg.runtime.mode == "realtime"
    assert "-p mode:=realtime" in (out / "logs" / "agent1.log").read_text()


def test_namespace_reaches_every_node(launcher):
    proc, out = launcher("--namespace", "/exp2", "--timeout", "2", "--quiet")
    proc.communicate(timeout=180)
    assert proc.returncode == 124  # stand-ins never publish: the deadline ends the run
    logs = {p.stem: p.read_text() for p in (out / "logs").glob("*.log")}
    assert set(logs) == {"topology_manager", "agent1", "agent2", "agent3", "agent4", "agent5"}
    for name, text in logs.items():
        assert "-r __ns:=/exp2" in text.splitlines()[0], name  # the command line, first line of the log
    assert "-r __node:=agent3 -r __ns:=/exp2" in logs["agent3"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["namespace"] == "/exp2"


def test_no_namespace_no_remap(launcher):
    proc, out = launcher("--timeout", "2", "--quiet")
    proc.communicate(timeout=180)
    assert all("__ns:=" not in p.read_text() for p in (out / "logs").glob("*.log"))
    assert "namespace" not in json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("ns", ["exp2", "/exp 2", "/2exp", "//exp"])
def test_launcher_bad_namespace(tmp_path, ns):
    r = _run_cli("--config", str(PAPER), "--namespace", ns, "--out", str(tmp_path / "a"))
    assert r.returncode == 2 and r.stderr.startswith("launch: error: --namespace: expected an absolute ROS namespace")
    assert "Traceback" not in r.stderr


def test_run_experiment_in_process_of_the_caller(tmp_path, monkeypatch):
    # the library entry point, called from this process with stand-in nodes: agent2 fails; the
    # returned RunResult says what summary.json says, and no node is left running
    from consensus_agent.launch import Console, RunPlan, run_experiment

    (tmp_path / "fake_node.py").write_text(FAKE_NODE)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("FAKE_agent2", "fail")
    plan = RunPlan(config=PAPER, overrides=("simulation.T=0.5",), out=tmp_path / "run", agent_module="fake_node",
                   topology_module="fake_node", namespace="/exp3", timeout=120)
    result = run_experiment(plan, console=Console(quiet=True))
    assert result.exit_status == 1 and result.cause == "agent2"
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["exit_status"] == 1 and summary["cause"] == "agent2" and summary["namespace"] == "/exp3"
    assert [n["name"] for n in summary["nodes"]] == [n.name for n in result.nodes]
    assert result.config_path == (tmp_path / "run" / "config.yaml").resolve() and result.trajectory_path is None
    assert all(not pid_alive(n.pid) for n in result.nodes)
    assert os.environ.get("ROS_LOG_DIR") != str(tmp_path / "run" / "logs" / "ros")  # environment restored


def test_complete_run_whose_monitor_missed_samples_is_not_ok(tmp_path, monkeypatch):
    # issue 10: at 500 Hz the launcher's monitor missed samples, saved no trajectory, and the run still
    # ended "exit status 0". A stand-in monitor that sees every agent done but misses samples: exit 1.
    from consensus_agent.launch import Console, RunPlan, run_experiment
    from consensus_agent.launch import ros_monitor

    class MissingMonitor:
        ready: set = set()

        def __init__(self, design, namespace=None):
            self.names = [a.name for a in design.agents]
            self.monitor = type("M", (), {"dropped": {}})()

        def spin(self, timeout):
            time.sleep(timeout)

        def newest(self):
            return {n: 50 for n in self.names}

        def agents_discovered(self):
            return len(self.names)

        def samples_per_second(self):
            return 0.0

        def all_done(self, last, excluding=()):
            return True

        def trajectory(self, meta, allow_missing=()):
            return None, "no trajectory saved: monitor did not receive every sample: {'agent2': '3 samples, first [7, 8, 9]'}"

        def close(self):
            pass

    (tmp_path / "fake_node.py").write_text(FAKE_NODE)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setattr(ros_monitor, "RosMonitor", MissingMonitor)
    plan = RunPlan(config=PAPER, overrides=("simulation.T=0.5",), out=tmp_path / "run", agent_module="fake_node",
                   topology_module="fake_node", timeout=120, sigint_timeout=5.0)
    result = run_experiment(plan, console=Console(quiet=True))
    assert result.exit_status == 1 and result.trajectory_path is None
    assert "monitor did not receive every sample" in result.note
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["exit_status"] == 1


def test_reliability_report_gathers_the_agents_reports(tmp_path):
    # the summary's reliability section, from report files as agent nodes write them (AgentNode.report)
    from consensus_agent.launch.reliability import reliability_report

    reports = tmp_path / "reports"
    reports.mkdir()
    base = {"rejected": {}, "topology_rejected": 0, "topology_foreign": 0, "stale_uses": {}, "max_age": {},
            "overruns": 0, "max_lag": 0.0, "failure": None, "beta_warning": None}
    (reports / "a1.json").write_text(json.dumps({**base, "rejected": {"a2": {"ahead": 2, "foreign_run": 5}},
                                                 "topology_foreign": 1}))
    (reports / "a2.json").write_text(json.dumps({**base, "stale_uses": {"a1": 7}, "max_age": {"a1": 8.4},
                                                 "overruns": 800, "max_lag": 8.1}))
    (reports / "a3.json").write_text(json.dumps({**base, "failure": "stalled: agent 'a3' ..."}))
    rel = reliability_report(tmp_path, ["a1", "a2", "a3", "a4"], {("a2", "foreign_run"): 3})
    assert rel["rejected"] == {"a1": {"a2": {"ahead": 2, "foreign_run": 5},
                                      "topology": {"foreign_run": 1, "malformed": 0}}}
    assert rel["monitor_rejected"] == {"a2/foreign_run": 3}
    assert rel["stale"] == {"a2": {"a1": 7}} and rel["max_age"] == {"a2": {"a1": 8.4}}
    assert rel["overruns"] == {"a2": 800} and rel["failures"] == {"a3": "stalled: agent 'a3' ..."}
    assert rel["missing_reports"] == ["a4"]                     # killed, or never started
    text = "\n".join(rel["warnings"])
    assert "a1 rejected messages (a2: 2 ahead, 5 foreign_run, topology: 1 foreign_run, 0 malformed)" in text
    assert "a2 used stale data: a1 in 7 ticks (oldest 8.400 s)" in text
    assert "a2 fell behind the real-time schedule: 800 ticks" in text and "(latest 8.100 s late)" in text
    assert "a3: stalled: agent 'a3' ..." in text


def test_the_exit_code_phase_orders_its_reasons(tmp_path):
    # ProcessRun.decide_exit_code on the state the earlier phases leave it: a signal's status first (even one
    # that came while the supervision was not looking), then a failed node (1), the deadline (124), a node that
    # failed only while stopping (1), the record's failed verdict (1), a complete run without a trajectory (1)
    import io

    from consensus_agent.launch import Console, ProcessResult, RunPlan, effective_config
    from consensus_agent.launch.process_run import ProcessRun, RunStats
    from consensus_agent.launch.record_check import RecordVerdict
    from consensus_agent.stopping import StopLatch

    plan = RunPlan(config=PAPER)
    plan.validate()
    cfg, mode = effective_config(plan)
    log = tmp_path / "agent2.log"
    log.write_text("the last words of agent2\n")
    err = io.StringIO()

    def decided(*, signum=None, code=None, cause=None, timed_out=False, failed=False, verdict=None, done=None,
                traj=None) -> int:
        run = ProcessRun(plan, cfg, mode, tmp_path, Console(stdout=io.StringIO(), stderr=err), 0.0)
        run.stats = RunStats(cause=cause, done=done, trajectory_path=traj, verdict=verdict, note="the note")
        run.stop = StopLatch()
        run.stop.received.extend([signum] if signum else [])
        run.signalled, run.code, run.timed_out = signum is not None, code, timed_out
        run.results = [ProcessResult(name="agent2", pid=1, returncode=3 if failed else 0, ending="exited",
                                     early=failed, ok=not failed, reason="exited early with status 3",
                                     log_path=log, wall_time=1.0)]
        return run.decide_exit_code()

    assert decided(code=130, cause="agent2", failed=True) == 130
    assert decided(signum=signal.SIGTERM, failed=True) == 143
    assert decided(cause="agent2", failed=True, timed_out=True) == 1
    assert "node 'agent2' failed: exited early with status 3" in err.getvalue()
    assert "the last words of agent2" in err.getvalue()
    assert decided(timed_out=True, failed=True) == 124
    assert decided(failed=True, done=1.0, traj=tmp_path / "t.npz") == 1
    failed_verdict = RecordVerdict(trajectory=None, source="bag", failed=True, note="the bag lacks samples")
    assert decided(verdict=failed_verdict, done=1.0) == 1
    assert decided(done=1.0) == 1                   # complete, but no trajectory saved
    assert decided(done=1.0, traj=tmp_path / "t.npz") == 0
    assert decided() == 0                           # nothing ended it badly (e.g. a stop request of its own)


def test_run_plan_validation_names_the_option(tmp_path):
    from consensus_agent.launch import PlanError, RunPlan, run_experiment

    for plan, option in [(RunPlan(config=PAPER, domain_id=300), "--domain-id"),
                         (RunPlan(config=PAPER, timeout=-1.0), "--timeout"),
                         (RunPlan(config=PAPER, namespace="relative"), "--namespace"),
                         (RunPlan(config=PAPER, record=True, inprocess=True), "--record"),
                         (RunPlan(config=tmp_path / "missing.yaml"), "--config")]:
        with pytest.raises(PlanError, match=f"^{option}"):
            run_experiment(plan)


# ------------------------------------------------------------------------------------------------
# 3. end to end: the real nodes, paper example
# ------------------------------------------------------------------------------------------------
# The 6-process lockstep run compared with the reference and the recorder's place in the start and stop
# order are checked on the one recorded run of tests/test_recorder.py (test_end_to_end_paper_fixed_lockstep,
# test_recorder_started_first_and_stopped_last, test_launch_record_round_trip_equals_reference).


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_inprocess_mode(tmp_path):
    out = tmp_path / "run"
    r = _run_cli("--config", str(PAPER), "--T", "0.5", "--inprocess", "--out", str(out), "--timeout", "400",
                 "--quiet", timeout=500)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["inprocess"] and summary["num_samples"] == 50
    assert summary["run_id"] > 0 and summary["reliability"]["missing_reports"] == []    # issue 10
    from consensus_core.simulation.trajectory import load_npz

    traj = load_npz(out / "trajectory.npz")
    assert traj.y.shape == (51, 5, 1) and np.isfinite(traj.y).all()
    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network
    from consensus_core.simulation.reference import simulate_reference
    ref = simulate_reference(design_network(load_experiment(out / "config.yaml")))
    np.testing.assert_allclose(traj.y, ref.y, rtol=0, atol=1e-9)
