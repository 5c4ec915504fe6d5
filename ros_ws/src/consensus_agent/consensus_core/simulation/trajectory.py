"""The record every simulator, runtime and bag reader returns: one experiment's sampled history."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Trajectory", "save_npz", "load_npz"]


@dataclass
class Trajectory:
    """Sampled history of a multi-agent run at the sample times t_k = k*h.

    Conventions are those of ``consensus_interfaces/msg/AgentState``: row k holds the state at t_k and
    the inputs that were applied over ``[t_{k-1}, t_k)`` (zeros at k = 0).

    Attributes
    ----------
    t : ndarray, shape (num_samples+1,)
        Sample times [s].
    agent_names : tuple of str
        Agent names, in index order.
    y : ndarray, shape (num_samples+1, N, p)
        Outputs y_i(t_k).
    xi_hat : ndarray, shape (num_samples+1, N, r*p)
        xi_hat_i(t_k) = [xi_i; phi_i].
    v : ndarray, shape (num_samples+1, N, p)
        Cooperative input held over [t_{k-1}, t_k); zeros at k = 0.
    u : list of ndarray, each (num_samples+1, m_i)
        Plant input at t_k^-; zeros at k = 0.
    x : list of ndarray, each (num_samples+1, n_i)
        Plant states.
    phi : list of ndarray, each (num_samples+1, len(phi_i))
        Local compensator states.
    mode : ndarray of int, shape (num_samples+1,)
        Markov mode sigma(t_k) (the graph in force on [t_k, t_{k+1})).
    meta : dict
        Free-form provenance (engine name, seed, config name, ...).
    """

    t: np.ndarray
    agent_names: tuple[str, ...]
    y: np.ndarray
    xi_hat: np.ndarray
    v: np.ndarray
    u: list[np.ndarray]
    x: list[np.ndarray]
    phi: list[np.ndarray]
    mode: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def num_agents(self) -> int:
        return len(self.agent_names)

    @property
    def num_samples(self) -> int:
        return int(self.t.shape[0])

    def output(self, channel: int = 0) -> np.ndarray:
        """Outputs of one channel, shape (num_samples+1, N)."""
        return self.y[:, :, channel]


def save_npz(traj: Trajectory, path) -> None:
    """Write a Trajectory as ``.npz``: t, y, xi_hat, v, mode, agent_names, x_<i>, u_<i>, phi_<i>,
    ``meta`` (JSON text of the non-array entries) and ``meta.<key>`` for every array in ``meta``.

    Written to a temporary file first and renamed, so a reader never sees a half-written file.
    """
    from pathlib import Path

    from ..jsonio import dumps

    path = Path(path)
    arrays: dict = {"t": traj.t, "y": traj.y, "xi_hat": traj.xi_hat, "v": traj.v, "mode": traj.mode,
                    "agent_names": np.array(traj.agent_names)}
    for i in range(len(traj.agent_names)):
        arrays[f"x_{i}"] = traj.x[i]
        arrays[f"u_{i}"] = traj.u[i]
        arrays[f"phi_{i}"] = traj.phi[i]
    meta = {}
    for k, v in traj.meta.items():
        if isinstance(v, np.ndarray):
            arrays[f"meta.{k}"] = v
        else:
            meta[k] = v
    arrays["meta"] = np.array(dumps(meta, indent=None))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)


def load_npz(path) -> Trajectory:
    """Read back what :func:`save_npz` wrote."""
    import json

    with np.load(path, allow_pickle=False) as z:
        names = tuple(str(n) for n in z["agent_names"])
        n = len(names)
        return Trajectory(t=z["t"], agent_names=names, y=z["y"], xi_hat=z["xi_hat"], v=z["v"],
                          u=[z[f"u_{i}"] for i in range(n)], x=[z[f"x_{i}"] for i in range(n)],
                          phi=[z[f"phi_{i}"] for i in range(n)], mode=z["mode"],
                          meta={**json.loads(str(z["meta"])),
                                **{k[5:]: z[k] for k in z.files if k.startswith("meta.")}})
