"""consensus_core.simulation.trajectory: the .npz round trip keeps every field bit for bit."""

import numpy as np

from consensus_core.simulation.trajectory import Trajectory, load_npz, save_npz


def _traj(rng):
    K, N = 7, 3
    return Trajectory(
        t=np.arange(K + 1) * 0.1, agent_names=("a", "b", "c"), y=rng.normal(size=(K + 1, N, 1)),
        xi_hat=rng.normal(size=(K + 1, N, 3)), v=rng.normal(size=(K + 1, N, 1)),
        u=[rng.normal(size=(K + 1, 1)) for _ in range(N)], x=[rng.normal(size=(K + 1, n)) for n in (3, 2, 4)],
        phi=[rng.normal(size=(K + 1, q)) for q in (1, 0, 2)], mode=rng.integers(0, 2, K + 1),
        meta={"engine": "test", "seed": 3, "arr": np.arange(4.0), "nested": {"x": [1, 2]}},
    )


def test_npz_round_trip_is_exact(tmp_path):
    tr = _traj(np.random.default_rng(0))
    save_npz(tr, tmp_path / "sub" / "t.npz")
    back = load_npz(tmp_path / "sub" / "t.npz")
    assert back.agent_names == tr.agent_names
    for f in ("t", "y", "xi_hat", "v", "mode"):
        np.testing.assert_array_equal(getattr(back, f), getattr(tr, f))
    for f in ("u", "x", "phi"):
        for a, b in zip(getattr(back, f), getattr(tr, f)):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(back.meta["arr"], tr.meta["arr"])
    assert back.meta["nested"] == {"x": [1, 2]} and back.meta["seed"] == 3
    assert not list((tmp_path / "sub").glob("*.tmp.npz"))   # written atomically, no leftovers


def test_meta_with_tuple_keys_is_written(tmp_path):
    # issue 10: the launcher crashed ("keys must be str") writing a trajectory whose meta held the
    # monitor's dropped counter, keyed by (sender, reason) tuples; jsonio joins them with "/".
    tr = _traj(np.random.default_rng(1))
    tr.meta["dropped"] = {("agent2", "stale"): 3, ("topology", "malformed"): 1}
    save_npz(tr, tmp_path / "t.npz")
    assert load_npz(tmp_path / "t.npz").meta["dropped"] == {"agent2/stale": 3, "topology/malformed": 1}
