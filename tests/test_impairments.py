"""Tests of consensus_core.network.impairments (the impairment layer) and of its use by the reference and
the distributed lockstep runtime.

* the ``impairments:`` section: defaults change nothing; bad values are ConfigErrors naming the key;
* the lockstep layer is the rule stated in its docstring, checked against a brute-force statement of
  it written here; drops and jitter follow their stated laws (binomial / uniform bounds);
* the real-time delivery queue holds each sample for its delay and never goes back to an older one;
* the nonlinear reference with a fixed delay follows the delayed linear network (a plain recursion written
  here), and the distributed lockstep run through the layer equals the reference bit for bit.
The exact rate of the delayed network against independent answers: tests/test_delay.py.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

from consensus_core.config import load_experiment, parse_experiment
from consensus_core.config.specs import ImpairmentSpec, LinkImpairment
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError
from consensus_core.network.impairments import DelayedView, RealtimeDelivery, arrival, uniform
from consensus_core.simulation.reference import simulate_reference
from models import paper_config

from rosfixtures import context, domain  # noqa: E402,F401  (pytest fixtures)

ROOT = Path(__file__).resolve().parents[1]
FIXED = ROOT / "configs" / "paper_fixed.yaml"
SRC = "exp.yaml"
RUN_TIMEOUT = 120.0   # a deadline for a loaded CI machine, never an expectation


def with_impairments(section):
    raw = paper_config()
    raw["impairments"] = copy.deepcopy(section)
    return raw


def refused(section, *, key, match=None, runtime=None, design=None):
    raw = with_impairments(section)
    if runtime is not None:
        raw["runtime"] = runtime
    if design is not None:
        raw["design"].update(design)
    with pytest.raises(ConfigError, match=match) as ei:
        parse_experiment(raw, source=SRC)
    assert ei.value.key == key and f"key {key!r}" in str(ei.value) and SRC in str(ei.value)


# ------------------------------------------------------------------------------ configuration
def test_no_section_and_ideal_section_change_nothing():
    plain = parse_experiment(paper_config())
    assert not plain.impairments.active and "impairments" not in plain.raw
    ideal = parse_experiment(with_impairments({"delay": 0, "drop": 0.0}))
    assert not ideal.impairments.active
    again = parse_experiment(with_impairments({"delay": 3, "links": [{"from": "agent1", "to": "agent3", "drop": 0.2}]}))
    # per-link entries take the global values they do not give; the section round-trips through to_yaml
    assert again.impairments.link(2, 0) == LinkImpairment(drop=0.2, delay=3, jitter=0)
    assert again.impairments.link(1, 0) == LinkImpairment(delay=3)
    import yaml
    assert parse_experiment(yaml.safe_load(again.to_yaml())).impairments == again.impairments


@pytest.mark.parametrize("section, key, match", [
    ({"delay": -1}, "impairments.delay", ">= 0"),
    ({"delay": 1.5}, "impairments.delay", "integer"),
    ({"jitter": -2}, "impairments.jitter", ">= 0"),
    ({"drop": 1.0}, "impairments.drop", r"\[0, 1\)"),
    ({"drop": -0.1}, "impairments.drop", ">= 0"),
    ({"model": "both"}, "impairments.model", "neighbour"),
    ({"seed": -1}, "impairments.seed", ">= 0"),
    ({"lag": 1}, "impairments", "unknown key"),
    ({"links": [{"from": "agent9", "to": "agent3"}]}, "impairments.links[0].from", "unknown agent"),
    ({"links": [{"from": "agent1"}]}, "impairments.links[0]", "missing required key 'to'"),
    ({"links": [{"from": "agent3", "to": "agent1", "delay": 2}]}, "impairments.links[0]", "never receives"),
    ({"links": [{"from": "agent1", "to": "agent3", "drop": 2}]}, "impairments.links[0].drop", r"\[0, 1\)"),
    ({"links": [{"from": "agent1", "to": "agent3"}, {"from": "agent1", "to": "agent3"}]},
     "impairments.links[1]", "twice"),
])
def test_bad_values_name_the_key(section, key, match):
    refused(section, key=key, match=match)


def test_unsupported_combinations_are_refused():
    refused({"delay": 2, "model": "difference"}, key="impairments.model", match="lockstep only",
            runtime={"mode": "realtime"})
    refused({"drop": 0.1}, key="impairments", match="observer", design={"exchange": "observer"})


# ------------------------------------------------------------------------------ the lockstep layer
def brute_index(link, seed, i, j, k):
    """The rule, stated directly: the newest m <= k whose arrival (not dropped) is <= k."""
    best = 0
    for m in range(k + 1):
        a = arrival(link, seed, i, j, m)
        if a is not None and a <= k:
            best = m
    return best


def test_index_is_the_newest_delivered_sample():
    spec = ImpairmentSpec(seed=7, default=LinkImpairment(drop=0.3, delay=2, jitter=4),
                          links=((2, 1, LinkImpairment(delay=5)),))
    view = DelayedView(spec, 2, (0, 1))
    ks = list(range(120))
    got = {j: [view.index(j, k) for k in reversed(ks)][::-1] for j in (0, 1)}   # asked in reverse order
    for j in (0, 1):
        assert got[j] == [brute_index(spec.link(2, j), 7, 2, j, k) for k in ks]
        assert all(a <= b for a, b in zip(got[j], got[j][1:]))          # never goes back: reordering absorbed
    assert got[1] == [max(0, k - 5) for k in ks]                           # the fixed-delay link: k - d
    assert view.floor(50) == min(got[0][50], got[1][50])
    # with jitter some later sample arrives before an earlier one (so reordering does happen)
    link = spec.default
    arr = {m: arrival(link, 7, 2, 0, m) for m in range(1, 200)}
    assert any(arr[m] is not None and arr[m + 1] is not None and arr[m + 1] < arr[m] for m in range(1, 198))


def test_drop_and_jitter_follow_their_laws():
    link = LinkImpairment(drop=0.25, delay=3, jitter=4)
    n = 4000
    arr = [arrival(link, 11, 0, 1, m) for m in range(1, n + 1)]
    dropped = sum(a is None for a in arr)
    # binomial(n, 0.25): 5 standard deviations
    assert abs(dropped - 0.25 * n) < 5 * math.sqrt(n * 0.25 * 0.75)
    extra = np.array([a - m - 3 for m, a in zip(range(1, n + 1), arr) if a is not None])
    assert set(np.unique(extra)) == {0, 1, 2, 3, 4}                       # uniform on 0..jitter
    counts = np.bincount(extra)
    assert np.all(np.abs(counts - extra.size / 5) < 5 * math.sqrt(extra.size * 0.2 * 0.8))
    assert arrival(link, 11, 0, 1, 0) == 0                                # sample 0: always there at once
    # the draws depend on (seed, i, j, m, stream) only: another seed or link gives other numbers
    assert uniform(11, 0, 1, 5, 0) == uniform(11, 0, 1, 5, 0) != uniform(12, 0, 1, 5, 0)
    assert uniform(11, 0, 1, 5, 0) != uniform(11, 1, 0, 5, 0)


def test_realtime_delivery_holds_each_sample_for_its_delay():
    h, ts = 0.01, 2.0                                    # a sample is 5 ms of wall time
    spec = ImpairmentSpec(seed=3, default=LinkImpairment(delay=2, jitter=3))
    q = RealtimeDelivery(spec, 1, 0, h=h, time_scale=ts)
    period = h / ts
    release = {}
    for m in range(1, 40):
        now = m * period                                 # sample m received on schedule
        assert q.offer(m, now, m)
        release[m] = now + (arrival(spec.default, 3, 1, 0, m) - m) * period
    seen = []
    for step in range(0, 60 * 4):
        now = step * period / 4
        got = q.newest(now)
        out = [m for m in release if release[m] <= now]
        assert got == (max(out) if out else None)        # the newest released so far, never an older one
        seen.append(got)
    # a sample dropped by the layer never shows
    qd = RealtimeDelivery(ImpairmentSpec(seed=3, default=LinkImpairment(drop=0.5)), 1, 0, h=h, time_scale=ts)
    kept = [m for m in range(1, 200) if qd.offer(m, 0.0, m)]
    assert qd.dropped == 199 - len(kept) and qd.newest(0.0) == max(kept)


# ------------------------------------------------------------------------------ the reference
def linear_delayed_outputs(design, *, delay, model, num_samples, h):
    """y_i(t_k) of the ZOH linear network with a fixed delay, by plain recursion (no library step code):
    xi(k+1) = Ad xi(k) + Bd v(k), v_i = -mu K sum_j a_ij (xi_i(k or k-d) - xi_j(k-d)), xi(m < 0) = xi(0)."""
    from consensus_core.design.closed_loop import zoh_matrices
    c = design.channels[0]
    Ad, Bd = zoh_matrices(c.target.A, c.target.B, h)
    K, a, mu = np.asarray(c.gain.K, dtype=float), design.adjacencies[0], design.mu
    deg = np.diag(a.sum(axis=1))
    X = [np.array([ag.xi_hat0 for ag in design.agents])]
    for k in range(num_samples):
        cur, old = X[-1], X[max(0, k - delay)]
        own = cur if model == "neighbour" else old
        V = -mu * (deg @ own - a @ old) @ K.T
        X.append(cur @ Ad.T + V @ Bd.T)
    return np.array(X)[:, :, 0]


@pytest.mark.parametrize("model, delay", [("neighbour", 12), ("difference", 20)])
def test_reference_with_fixed_delay_is_the_delayed_linear_network(model, delay):
    # feedback linearisation is exact, so the nonlinear reference through the layer must follow the delayed
    # linear recursion (written above independently of the library) up to the RK4 error (1e-11 measured
    # without delay, 1e-8 allowed); and it must differ from the undelayed run by far more
    cfg = load_experiment(FIXED, overrides={"simulation": {"T": 3.0}, "impairments": {"delay": delay, "model": model}})
    design = design_network(cfg)
    traj = simulate_reference(design)
    lin = linear_delayed_outputs(design, delay=delay, model=model, num_samples=cfg.simulation.num_samples,
                                 h=cfg.simulation.h)
    assert np.abs(traj.y[:, :, 0] - lin).max() < 1e-8
    undelayed = linear_delayed_outputs(design, delay=0, model=model, num_samples=cfg.simulation.num_samples,
                                       h=cfg.simulation.h)
    assert np.abs(traj.y[:, :, 0] - undelayed).max() > 1e-3
    assert traj.meta["impairments"]["delay"] == delay


# ------------------------------------------------------------------------------ distributed lockstep
@pytest.mark.parametrize("section", [
    {"model": "difference", "delay": 7},
    {"drop": 0.3, "jitter": 4, "seed": 5, "links": [{"from": "agent1", "to": "agent3", "delay": 3, "drop": 0.0}]},
], ids=["difference-delay", "neighbour-drop-jitter"])
def test_lockstep_through_the_layer_equals_the_reference(context, section):
    from consensus_agent.inprocess import run_inprocess
    design = design_network(load_experiment(FIXED, overrides={"simulation": {"T": 0.5}, "impairments": section}))
    ref = simulate_reference(design)
    ideal = simulate_reference(design_network(load_experiment(FIXED, overrides={"simulation": {"T": 0.5}})))
    run = run_inprocess(design, mode="lockstep", context=context, timeout=RUN_TIMEOUT)
    for name in ("y", "xi_hat", "v"):
        np.testing.assert_array_equal(getattr(run, name), getattr(ref, name), err_msg=name)   # bit for bit
    for a, b in zip(run.x, ref.x):
        np.testing.assert_array_equal(a, b)
    assert np.abs(ref.v - ideal.v).max() > 1e-3          # and the layer did change the run


def test_realtime_run_goes_through_the_impaired_link(context):
    # real time picks the impaired link from the config (no parameter): each agent drops exactly the samples
    # the layer's draws say (a function of seed, receiver, sender and sample only), whatever the timing
    from consensus_agent.inprocess import run_inprocess
    section = {"drop": 0.3, "delay": 3, "seed": 2}
    design = design_network(load_experiment(FIXED, overrides={"simulation": {"T": 0.4}, "impairments": section,
                                                               "runtime": {"mode": "realtime"}}))
    run = run_inprocess(design, mode="realtime", context=context, timeout=RUN_TIMEOUT, start_delay=0.3)
    assert np.all(np.isfinite(run.y))
    spec = design.config.impairments
    names = [a.name for a in design.agents]
    checked = 0
    for i, a in enumerate(design.agents):
        counts = run.meta["reports"][a.name]["impaired"]
        assert set(counts) == {names[j] for j in a.in_neighbours}
        for j in a.in_neighbours:
            c = counts[names[j]]
            assert c["offered"] == c["last"] + 1                  # every sample 0..last received, in order
            want = sum(arrival(spec.link(i, j), spec.seed, i, j, m) is None for m in range(c["last"] + 1))
            assert c["dropped"] == want and c["delivered"] <= c["offered"] - c["dropped"]
            checked += c["last"] > 20
    assert checked > 0
