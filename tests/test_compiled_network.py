"""consensus_core.simulation.compiled_network: the batch engine's whole network sample loop in C.

Independent answers: the per-agent engine (each agent's compiled sample, the coupling
v_i = -mu K sum_j a_ij (xi_hat_i - xi_hat_j) in numpy), the reference run for the same seed
(simulate_reference, which tests/test_vectorized.py compares with the batch engine) and the
independence of the runs (splitting them over threads cannot change a bit).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from consensus_core.config import load_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError, SimulationError
from consensus_core.simulation import compiled_network
from consensus_core.simulation.batch import simulate_batch

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@functools.lru_cache(maxsize=None)
def _design(name: str):
    return design_network(load_experiment(CONFIGS / f"{name}.yaml"))


def test_network_loop_equals_the_per_agent_engine():
    # The same fused agent code and the same ascending-j sums; only K acc may be summed in another order
    # by numpy's matrix product, so the two agree to a few ulps of |xi_hat| <= ~2 (1e-13 bounds that).
    d = _design("paper_switching")
    kw = dict(runs=6, seeds=[3, 1, 4, 1, 5, 9], T=2.0, h=0.02, substeps=2)
    net = simulate_batch(d, **kw)
    per_agent = simulate_batch(d, **kw, _network=False)
    assert net.meta["coupling"] == "compiled" and per_agent.meta["coupling"] == "numpy"
    assert net.meta["step_engine"] == per_agent.meta["step_engine"] == "compiled"
    assert np.array_equal(net.mode, per_agent.mode)
    assert np.max(np.abs(net.xi_hat - per_agent.xi_hat)) <= 1e-13
    assert np.max(np.abs(net.y - per_agent.y)) <= 1e-13
    assert np.array_equal(net.xi_hat[1], net.xi_hat[3])  # seed 1 twice: the same run
    # y is the first entry of xi_hat (xi_1 = h(x)) for these agents, written separately by the C loop
    assert np.array_equal(net.y[..., 0], net.xi_hat[..., 0])


def test_threads_split_the_runs_without_changing_a_bit():
    d = _design("paper_switching")
    one = simulate_batch(d, runs=7, T=1.0, h=0.05, substeps=2)
    three = simulate_batch(d, runs=7, T=1.0, h=0.05, substeps=2, threads=3)
    assert np.array_equal(one.xi_hat, three.xi_hat) and np.array_equal(one.y, three.y)
    with pytest.raises(ConfigError, match="threads"):
        simulate_batch(d, runs=2, T=1.0, threads=0)


def test_non_finite_state_names_the_first_sample_agent_and_run():
    # run 2 starts agent1 (x1' = -x1 - x1^5 + x2) at x1 = 1e70: x1^5 overflows in the first sample.
    d = _design("paper_fixed")
    x0 = np.stack([np.stack([a.x0 for a in d.agents])] * 4)
    x0[2, 0, 0] = 1e70
    with pytest.raises(SimulationError, match=r"agent 'agent1': state became non-finite in run 2 .* over \[0, 0\.05\)"):
        simulate_batch(d, runs=4, x0_batch=x0, T=1.0, h=0.05, substeps=2)
    # the per-agent engine reports the same
    with pytest.raises(SimulationError, match=r"agent 'agent1': state became non-finite in run 2 .* over \[0, 0\.05\)"):
        simulate_batch(d, runs=4, x0_batch=x0, T=1.0, h=0.05, substeps=2, _network=False)


def test_second_load_is_a_cache_hit_and_bad_arrays_are_refused(tmp_path):
    d = _design("paper_fixed")
    first = compiled_network.load_network(d.agents, h=0.05, substeps=2, r=d.r, directory=tmp_path)
    second = compiled_network.load_network(d.agents, h=0.05, substeps=2, r=d.r, directory=tmp_path)
    assert first.compiled_now and not second.compiled_now
    assert (tmp_path / second.path.name).exists() and list(tmp_path.glob("agent_*.c"))  # the source is kept
    M, K1, D = 2, 3, sum(second.dims)
    y, xh = np.zeros((M, K1, d.N, 1)), np.zeros((M, K1, d.N, d.r))
    A = np.stack(d.adjacencies)
    with pytest.raises(ValueError, match="shapes"):
        second.run(np.zeros((M, D + 1)), np.zeros((M, K1), dtype=np.int64), A, d.K, d.mu, y, xh)
    with pytest.raises(ValueError, match="mode outside"):
        second.run(np.zeros((M, D)), np.full((M, K1), len(A)), A, d.K, d.mu, y, xh)


def test_unbuildable_network_loop_falls_back_to_the_per_agent_engine(monkeypatch):
    from consensus_core.errors import CompilationError
    from consensus_core.simulation import compiled_step

    def fail(*args, **kwargs):
        raise CompilationError("cc failed (exit 1) on the generated agent source: test")

    d = _design("paper_switching")
    monkeypatch.setattr(compiled_network, "load_network", fail)
    monkeypatch.setattr(compiled_step, "_WARNED", set())
    monkeypatch.setenv("CONSENSUS_STEP", "auto")
    with pytest.warns(RuntimeWarning, match="compiled network loop unavailable.*cc failed"):
        b = simulate_batch(d, runs=2, T=0.5, h=0.05, substeps=2)
    assert b.meta["coupling"] == "numpy" and b.meta["step_engine"] == "compiled"
    assert np.array_equal(b.xi_hat, simulate_batch(d, runs=2, T=0.5, h=0.05, substeps=2, _network=False).xi_hat)
    monkeypatch.setenv("CONSENSUS_STEP", "compiled")
    with pytest.raises(CompilationError, match="cc failed"):
        simulate_batch(d, runs=2, T=0.5, h=0.05, substeps=2)


def _direct_run(net, d, S0, modes):
    M, K1 = modes.shape
    y = np.full((M, K1, d.N, 1), np.nan)
    xi_hat = np.full((M, K1, d.N, d.r), np.nan)
    A = np.stack([np.asarray(a, dtype=float) for a in d.adjacencies])
    bad = net.run(S0, modes, A, np.asarray(d.K, dtype=float).ravel(), d.config.design.mu, y, xi_hat)
    return y, xi_hat, bad


def test_lane_blocks_give_the_scalar_drivers_bits_also_for_failed_runs(tmp_path):
    # 11 runs = two blocks of 4 lanes + 3 runs of the scalar remainder; runs 1 (a block) and 9 (the
    # remainder) blow up in their first sample, run 6 (a block) only after 3 samples: every lane and
    # every run must carry exactly the scalar driver's numbers, NaN where a failed run stopped writing
    d = _design("paper_switching")
    assert all(compiled_network.lane_functions(cs_source) is not None for cs_source in _sources(d))
    dims = [a.lin.n + a.q for a in d.agents]
    assert "net_lanes(" in compiled_network.generate_network_c(_sources(d), dims, d.r, lanes=4)
    assert "net_lanes(" not in compiled_network.generate_network_c(_sources(d), dims, d.r, lanes=None)
    rng = np.random.default_rng(7)
    x0 = np.stack([np.stack([a.x0 for a in d.agents])] * 11) + rng.normal(0, 0.3, (11, d.N, 3))
    x0[1, 0, 0] = x0[9, 0, 0] = 1e70
    x0[6, 1, 0] = 17.0           # agent2 (x1' = -x1 - x1^3 + x2): explicit RK4 at dt = 0.01 diverges in its 2nd sample
    S0 = np.concatenate([np.concatenate([x0[:, i, :], np.zeros((11, a.q))], axis=1)
                         for i, a in enumerate(d.agents)], axis=1)
    modes = rng.integers(0, len(d.adjacencies), size=(11, 60))
    kw = dict(h=0.02, substeps=2, r=d.r, directory=tmp_path)
    lanes = compiled_network.load_network(d.agents, lanes=4, **kw)
    scalar = compiled_network.load_network(d.agents, lanes=None, **kw)
    assert lanes.path != scalar.path
    got, want = _direct_run(lanes, d, S0, modes), _direct_run(scalar, d, S0, modes)
    assert np.array_equal(got[2], want[2])
    assert [int(want[2][m, 0]) >= 0 for m in range(11)] == [m in (1, 6, 9) for m in range(11)]
    assert want[2][6, 0] > 0 and (want[2][6, 1], want[2][1, 1]) == (1, 0)
    for a, b in zip(got[:2], want[:2]):
        assert np.array_equal(a, b, equal_nan=True)
        assert a.view(np.uint64).tobytes() == b.view(np.uint64).tobytes()   # the bits, signed zeros and NaNs


def _sources(d):
    from consensus_core.simulation import compiled_step
    return [compiled_step.generate_c(a, h=0.02, substeps=2) for a in d.agents]


def test_code_that_is_not_plain_arithmetic_keeps_the_scalar_driver():
    src = _sources(_design("paper_fixed"))[0]
    assert compiled_network.lane_functions(src) is not None
    called = src.replace("F[1] = X[2];", "F[1] = sin(X[2]);")
    assert called != src and compiled_network.lane_functions(called) is None
    branch = src.replace("F[1] = X[2];", "F[1] = (X[2] > 0) ? X[2] : 0;")
    assert compiled_network.lane_functions(branch) is None
    c = compiled_network.generate_network_c([called] + _sources(_design("paper_fixed"))[1:], [4, 4, 3, 4, 4], 3)
    assert "net_lanes" not in c and "vector_size" not in c
