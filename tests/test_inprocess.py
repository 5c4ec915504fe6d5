"""consensus_agent.inprocess: the whole distributed runtime (5 agent nodes + topology manager + a
monitor) in one process, on the paper's example.

* lockstep equals the centralised reference (consensus_core.simulation.reference.simulate_reference, same seed)
  to 1e-9 on every recorded field -- in fact bit for bit, since nodes and reference make the same
  library calls with the same arguments -- for the fixed graph and for Markov switching, with both
  executors, and for the MIMO example (Section IV: p = 2 output channels, v, y in R^2, u in R^{m_i});
* real-time mode reaches consensus (decreasing disagreement), publishes the age of the neighbour data
  it used, and a longer horizon at a faster time scale gets much closer to agreement;
* lockstep flow control reads the out-neighbours' sparse progress reports: no agent subscribes to an
  out-neighbour's state, and on a chain with W = 2 (the leader has no in-neighbour: only the window
  holds it) the window binds, is never exceeded by the agents' true samples, and the run still equals
  the reference bit for bit;
* a run that cannot complete raises a named error that lists every agent's progress;
* a SIGINT while the runner waits (main thread) ends the wait cleanly: RunInterrupted (a
  KeyboardInterrupt naming the progress), raised at a safe point, then every node closes; a SIGTERM
  goes to the caller's own Python handler at that point (what scripts/launch.py relies on).

Every wait is a condition with a deadline (the runner's ``timeout``); nothing sleeps.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from consensus_agent.inprocess import InProcessRun, RunTimeout, run_inprocess
from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.simulation.reference import simulate_reference

from rosfixtures import context, domain  # noqa: E402,F401  (pytest fixtures)

ROOT = Path(__file__).resolve().parents[1]
FIXED = ROOT / "configs" / "paper_fixed.yaml"
SWITCHING = ROOT / "configs" / "paper_switching.yaml"
MIMO = ROOT / "configs" / "mimo_example.yaml"   # Section IV: p = 2 channels, m_i = 2 and 3
SHORT = {"simulation": {"T": 3.0}}
# Deadlines bound waits on a loaded 2-core CI machine; they are never expectations.
RUN_TIMEOUT = 120.0


def disagreement(traj) -> np.ndarray:
    """max_i y_i - min_i y_i at every sample."""
    y = traj.y[:, :, 0]
    return y.max(axis=1) - y.min(axis=1)


def _fields(traj):
    yield "y", traj.y
    yield "xi_hat", traj.xi_hat
    yield "v", traj.v
    for name in ("x", "phi", "u"):
        for i, a in enumerate(getattr(traj, name)):
            yield f"{name}[{i}]", a


# ------------------------------------------------------------------------------------------------
# lockstep == centralised reference
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("path, executor", [(FIXED, "single"), (FIXED, "events"),
                                            (SWITCHING, "single"), (SWITCHING, "events"), (MIMO, "single")],
                         ids=["fixed-single", "fixed-events", "switching-single", "switching-events", "mimo-single"])
def test_lockstep_equals_reference(context, path, executor):
    design = design_network(load_experiment(path, overrides=SHORT))
    ref = simulate_reference(design)
    if path == MIMO:  # also read the launcher's live per-channel view from the run's monitor
        assert design.config.runtime.mode == "lockstep"
        with InProcessRun(design, context=context, executor=executor) as live:
            run = live.run(timeout=RUN_TIMEOUT)
            spread = live.monitor.output_spread()
    else:
        run = run_inprocess(design, mode="lockstep", context=context, executor=executor, timeout=RUN_TIMEOUT)

    assert run.agent_names == ref.agent_names
    np.testing.assert_array_equal(run.t, ref.t)            # t_k = k*h, computed the same way
    np.testing.assert_array_equal(run.mode, ref.mode)      # the manager's path is the reference's
    worst = {}
    for (name, a), (_, b) in zip(_fields(run), _fields(ref)):
        assert a.shape == b.shape, name
        worst[name] = float(np.max(np.abs(a - b))) if a.size else 0.0
    # the contract is 1e-9; identical library calls on identical bits give identical bits
    assert max(worst.values()) <= 1e-9, worst
    assert max(worst.values()) == 0.0, worst
    assert run.meta["dropped"] == {} and all(d == {} for d in run.meta["link_dropped"].values())
    # no real progress report is beyond what its sender can have reached (progress.reachable: none clamped,
    # also across switches), and no sample came before its receiver's window (nothing held)
    assert {a: (r["rejected"], r["held"]) for a, r in run.meta["reports"].items()} == {
        a.name: ({}, {}) for a in design.agents}

    if path == MIMO:  # consensus per channel is tested against the exact linear network in test_mimo.py
        assert run.y.shape == (run.t.size, 4, 2) and [u.shape[1] for u in run.u] == [2, 3, 2, 3]
        # the progress view: per channel, the spread of the agents' newest (= last) outputs
        assert spread == list(ref.y[-1].max(axis=0) - ref.y[-1].min(axis=0))
        return
    # the paper's example reaches consensus: over 3 s (speed >= 1 s^-1, Thm 2) the output spread
    # (2.8 at t = 0) shrinks to a fraction and keeps decreasing over the last second
    e = disagreement(run)
    assert e[0] == pytest.approx(2.8)
    assert e[-1] < 0.5 * e[0]
    assert np.all(np.diff(e[-100:]) < 0)


def test_lockstep_flow_control_from_progress_reports_on_a_chain(context, monkeypatch):
    from consensus_core import progress

    chain = [[f"agent{i + 1}", f"agent{i}", 1.0] for i in range(1, 5)]     # agent_{i+1} <- agent_i
    design = design_network(load_experiment(FIXED, overrides={
        "simulation": {"T": 0.5}, "topology": {"graphs": [{"name": "chain", "edges": chain}]},
        "runtime": {"lockstep_window": 2, "qos_depth": 10}}))
    W = design.config.runtime.lockstep_window
    assert progress.progress_stride(W) == 1
    with InProcessRun(design, context=context) as inproc:
        agents = {a.index: a for a in inproc.agents}
        held, leads, observer_leads = [], [], []
        real = progress.held_by
        N = design.N

        def watched(k, out, known, window):
            out = tuple(out)
            who = real(k, out, known, window)
            peers = tuple(o for o in out if o < N)
            assert out[len(peers):] == (N,)         # then the one observer, the monitor (index N)
            me = next(a for a in agents.values() if a.k == k and tuple(a.agent.out_neighbours) == peers)
            if who:
                held.append(me.agent.name)
            else:       # the agent computes k + 1: by the TRUE samples of its out-neighbours, within W
                leads.append(max((k + 1 - agents[o].k for o in peers), default=0))
                # ... and of what the monitor holds of it
                observer_leads.append(k + 1 - inproc.monitor.observer.holds(me.index))
            return who

        monkeypatch.setattr(progress, "held_by", watched)
        run = inproc.run(timeout=RUN_TIMEOUT)
        ns = inproc.namespace
        probe = inproc.monitor_node
        for a in design.agents:
            # the agents reading its state, over DDS or (one process) the process-local bus: the readers of
            # xi_hat (the out-neighbours), never an in-neighbour
            readers = [n.agent.name for n in agents.values()
                       if any(sub.topic_name == f"{ns}/{a.name}/state" for sub in n.link.subscriptions)]
            assert sorted(readers) == sorted(design.agents[o].name for o in a.out_neighbours), a.name
            flow = [i.node_name for i in probe.get_subscriptions_info_by_topic(f"{ns}/{a.name}/progress")]
            assert sorted(flow) == [design.agents[j].name for j in a.in_neighbours], a.name   # a chain: no 2-cycle
        # every agent reads the monitor's progress (an observer that must see every sample)
        readers = [i.node_name for i in probe.get_subscriptions_info_by_topic(f"{ns}/{probe.get_name()}/progress")]
        assert sorted(readers) == sorted(a.name for a in design.agents)
    assert "agent1" in held                    # the leader waited for agent2's reports: the window binds
    assert leads and max(leads) <= W
    assert observer_leads and max(observer_leads) <= W
    ref = simulate_reference(design)
    for (name, a), (_, b) in zip(_fields(run), _fields(ref)):
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert run.meta["dropped"] == {} and all(d == {} for d in run.meta["link_dropped"].values())
    assert {a: (r["rejected"], r["held"]) for a, r in run.meta["reports"].items()} == {
        a.name: ({}, {}) for a in design.agents}                      # the window binds: nothing early


def test_lockstep_switching_uses_the_published_segments(context):
    """Each sample k+1 names the segment used over [t_k, t_{k+1}); it is the one covering t_k."""
    design = design_network(load_experiment(SWITCHING, overrides=SHORT))
    ref = simulate_reference(design)
    switch_times = np.asarray(ref.meta["switch_times"], dtype=float)
    assert len(switch_times) >= 2, "the seed must give at least one switch within T for this test"
    run = run_inprocess(design, mode="lockstep", context=context, timeout=RUN_TIMEOUT)
    seg_used = run.meta["topology_segment"][1:]                           # (K, N)
    expected = np.searchsorted(switch_times, run.t[:-1], side="right") - 1  # segment covering t_k
    assert np.all(seg_used == expected[:, None])
    # with graphs that leave agents without in-neighbours, those agents used none in that segment
    used = run.meta["neighbours_used"][1:]
    for k in (0, len(used) - 1):
        a = design.adjacencies[run.mode[k]]
        assert list(used[k]) == [int(np.count_nonzero(a[i])) for i in range(design.N)]


# ------------------------------------------------------------------------------------------------
# the process-local bus (consensus_agent.local_bus; runtime.local_delivery)
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("local", [True, False], ids=["local-bus", "dds-only"])
def test_lockstep_with_and_without_local_delivery_equals_reference(context, local):
    """Both transports give the reference bit for bit; with the bus no co-hosted node has a DDS
    subscription on an agent's state topic, without it every in-/out-neighbour and the monitor has one."""
    over = {"simulation": {"T": 1.0}, "runtime": {"local_delivery": local}}
    design = design_network(load_experiment(FIXED, overrides=over))
    ref = simulate_reference(design)
    with InProcessRun(design, context=context) as live:
        run = live.run(timeout=RUN_TIMEOUT)
        node = live.monitor_node
        dds = {a.name: len(node.get_subscriptions_info_by_topic(node.resolve_topic_name(f"{a.name}/state")))
               for a in design.agents}
        local_peers = {a.agent.name: len(a.link.local_peers) for a in live.agents}
        # who reads whose state: agent j's link covers the peers it needs (lockstep: in- and out-neighbours)
        readers = {a.name: sum(i in b.link.peers for b in live.agents) for i, a in enumerate(design.agents)}
    for (name, a), (_, b) in zip(_fields(run), _fields(ref)):
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert all(n > 0 for n in readers.values())
    if local:
        # nothing between co-hosted nodes goes through a DDS subscription: not the agents' links, not the
        # monitor (a fixed topology needs no progress tracking in the manager)
        assert dds == {a.name: 0 for a in design.agents}
        assert sum(local_peers.values()) == sum(readers.values())
    else:
        assert dds == {name: n + 1 for name, n in readers.items()}      # + the monitor
        assert local_peers == {a.name: 0 for a in design.agents}


# ------------------------------------------------------------------------------------------------
# real time
# ------------------------------------------------------------------------------------------------
def _check_realtime(run, design):
    assert run.meta["mode"] == "realtime"
    assert np.all(np.isfinite(run.y)) and run.y.shape[0] == design.config.simulation.num_samples + 1
    ages = run.meta["neighbor_age"]
    # every v_k used the newest xi_hat of each active in-neighbour, and said how old it was
    n_uses = int(run.meta["neighbours_used"][1:].sum())
    assert ages["count"] == n_uses > 0
    # an age is wall time since the sample's due time: not negative (timers never fire early; 1 ms
    # of slack for clock rounding), and bounded by the run's wall time
    assert ages["min"] >= -1e-3
    assert ages["max"] <= run.meta["wall_time_s"]
    # one process: every in-neighbour's state came through the process-local bus (runtime.local_delivery)
    assert {name: r["local_peers"] for name, r in run.meta["reports"].items()} == {
        a.name: sorted(design.agents[j].name for j in a.in_neighbours) for a in design.agents}


def test_realtime_reaches_consensus(context):
    design = design_network(load_experiment(FIXED, overrides=SHORT))
    run = run_inprocess(design, mode="realtime", context=context, executor="events", timeout=RUN_TIMEOUT,
                        start_delay=0.3)
    _check_realtime(run, design)
    e = disagreement(run)
    # decreasing disagreement (zero-order hold on data at least one period old: close to, not equal
    # to, the lockstep run; the reference gives e(3 s) = 0.45)
    assert e[0] == pytest.approx(2.8)
    assert e[150] < 0.8 * e[0]
    assert e[-1] < 0.6 * e[150]


def test_realtime_longer_horizon_reaches_agreement(context):
    # 8 s of simulated time in real time (100 samples/s per agent, all five in this one process). At twice
    # real time (200 samples/s each) this 2-core machine, when its CPU is throttled, falls a second
    # behind and the agreement drifts with the stale data: speed is what scripts/benchmark.py measures
    over = {"simulation": {"T": 8.0}, "runtime": {"time_scale": 1.0}}
    design = design_network(load_experiment(FIXED, overrides=over))
    run = run_inprocess(design, mode="realtime", context=context, executor="events", timeout=RUN_TIMEOUT,
                        start_delay=0.3)
    _check_realtime(run, design)
    e = disagreement(run)
    # the reference gives e(8 s) = 0.004 (0.15% of e(0)); allow for stale data on a loaded machine
    assert e[-1] < 0.05 * e[0]
    # ... and the outputs agree near the predicted agreement value (0.625, Thm 2's w^T xi_hat(0))
    assert np.allclose(run.y[-1, :, 0], design.predictions["predicted_agreement"], atol=0.1)
    # the manager (in this process) published its one segment at the start and lived for 8 s more, well
    # past its 2 s liveliness lease: no agent may report it gone (Fast DDS lets the lease lapse for readers
    # of the writer's own participant; agent_node._manager_in_this_process)
    assert {a: r["topology_lost"] for a, r in run.meta["reports"].items()} == {a.name: None for a in design.agents}


# ------------------------------------------------------------------------------------------------
# failure is named
# ------------------------------------------------------------------------------------------------
def test_timeout_lists_each_agents_progress(context):
    design = design_network(load_experiment(FIXED, overrides={"simulation": {"T": 20.0}}))
    with InProcessRun(design, context=context) as run:
        with pytest.raises(RunTimeout) as info:
            run.run(timeout=0.5)
    msg = str(info.value)
    assert "not complete after 0.5 s" in msg and "last sample 2000" in msg
    for name in ("agent1", "agent2", "agent3", "agent4", "agent5"):
        assert f"'{name}':" in msg



# ------------------------------------------------------------------------------------------------
# signals while the runner waits
# ------------------------------------------------------------------------------------------------
_INTERRUPTED = textwrap.dedent("""
    import os, signal, sys
    from consensus_agent.inprocess import InProcessRun, RunInterrupted
    from consensus_core.config import load_experiment
    from consensus_core.design.network_design import design_network

    class Terminated(Exception):
        pass

    def on_term(signum, frame):      # a caller's own SIGTERM handler (like scripts/launch.py's)
        raise Terminated

    sig = getattr(signal, sys.argv[2])
    signal.signal(signal.SIGTERM, on_term)
    design = design_network(load_experiment(sys.argv[1], overrides={"simulation": {"T": 100.0}}))
    with InProcessRun(design) as run:
        sent = []

        def kick():                  # once the run is under way: a signal from outside, mid-spin
            if run.manager.started and not sent:
                sent.append(1)
                os.kill(os.getpid(), sig)
        run.monitor_node.create_timer(0.01, kick)
        try:
            run.run(timeout=600.0)
            print("completed")
        except RunInterrupted as exc:
            print(f"interrupted: {exc} (exit code {exc.exit_code})", flush=True)
        except Terminated:
            print("terminated by the caller's handler", flush=True)
        nodes = len(run.nodes)
    print(f"closed: {len(run.nodes)} nodes left of {nodes}", flush=True)
""")


@pytest.mark.timeout(300)
@pytest.mark.parametrize("sig, expected", [
    ("SIGINT", "interrupted: run 'paper_fixed' interrupted by SIGINT; newest sample published per agent"),
    ("SIGTERM", "terminated by the caller's handler"),
])
def test_signal_while_waiting_stops_the_run_cleanly(domain, sig, expected):
    import os
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    r = subprocess.run([sys.executable, "-c", _INTERRUPTED, str(FIXED), sig], capture_output=True, text=True,
                       timeout=RUN_TIMEOUT * 2, env=env)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "Traceback" not in out and "completed" not in r.stdout, out   # T = 100 s: 10000 samples, not done
    lines = r.stdout.strip().splitlines()
    assert lines[-2].startswith(expected), out
    assert lines[-1] == "closed: 0 nodes left of 7", out                 # 5 agents, manager, monitor
