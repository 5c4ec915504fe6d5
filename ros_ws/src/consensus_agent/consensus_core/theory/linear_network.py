"""Exact responses of the zero-order-hold discretised linearised network (no plant simulation).

With feedback linearisation exact, every agent's xi_hat follows ``xi_hat' = A xi_hat + B v`` with v held
over each sample period h, so the network's disagreement part evolves as ``d(k+1) = Phi_m d(k)`` in the
coordinates of :func:`~consensus_core.theory.moments.disagreement_basis` (``Phi_m`` from
:func:`~consensus_core.theory.moments.mode_matrices`). Propagated there, the consensus part never
enters, so there is no round-off floor: the series can be followed for thousands of seconds to see the
asymptotic rate (:func:`consensus_core.design.predictions.sampled_disagreement_rate`).
"""

from __future__ import annotations

import numpy as np

import scipy.linalg

from ..design import NetworkDesign
from ..errors import ConfigError
from ..network import graphs
from . import moments

__all__ = ["disagreement_series", "output_series"]


def disagreement_series(design: NetworkDesign, *, h: float, num_samples: int,
                        mode: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Output disagreement ``e_k = max_i y_i(t_k) - min_i y_i(t_k)`` of the linearised network held in
    one topology mode (default mode 0: the fixed graph), from the design's ``xi_hat_i(0)``.

    Parameters
    ----------
    design
        The network design (target A, B, gain K, mu, adjacencies, initial xi_hat of every agent).
    h
        Sample period [s] (ZOH).
    num_samples
        K: the series has K + 1 samples, ``t_k = k h``.
    mode
        Topology mode whose graph is held throughout.

    Returns
    -------
    t, e : ndarray (K+1,)
        Sample times [s] and the disagreement of output channel 0 (y_i = first entry of xi_hat_i).

    Raises
    ------
    ConfigError
        ``num_samples`` not a non-negative integer, ``mode`` out of range, bad ``h``.
    """
    if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)) or num_samples < 0:
        raise ConfigError(f"expected num_samples an integer >= 0, found {num_samples!r}", key="num_samples")
    if not 0 <= mode < len(design.adjacencies):
        raise ConfigError(f"expected mode in 0..{len(design.adjacencies) - 1}, found {mode!r}", key="mode")
    Phi = moments.mode_matrices(design, h=h)[mode]
    N, r = design.N, design.r
    T2 = moments.disagreement_basis(N, r)
    U2 = moments.disagreement_basis(N, 1).T  # (N, N-1): back from disagreement to y_i - mean
    d = T2 @ np.concatenate([a.xi_hat0 for a in design.agents])
    e = np.zeros(num_samples + 1)
    for k in range(num_samples + 1):
        dev = U2 @ d.reshape(N - 1, r)[:, 0]  # y_i - ybar
        e[k] = float(dev.max() - dev.min())
        d = Phi @ d
    return np.arange(num_samples + 1, dtype=float) * h, e


def output_series(design: NetworkDesign, *, h: float, num_samples: int, channel: int = 0,
                  mode: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Outputs ``y_i^l(t_k)`` of output channel ``channel`` of the linearised network held in one topology
    mode, from the design's ``xi_hat_i(0)``: the exact zero-order-hold recursion
    ``z(k+1) = (I_N (x) Ad_l - mu L (x) Bd_l K_l) z(k)`` on the channel's stacked [xi_i^l; phi_i^l]
    (Ad_l = e^{A_l h}, Bd_l = int_0^h e^{A_l s} ds B_l), without simulating any plant. SISO: channel 0.

    After input-output decoupling each channel of a MIMO network (Section IV) is such a linear network
    of its own. Unlike :func:`disagreement_series` this propagates the consensus part too, so it is meant
    for horizons where round-off in the common mode does not matter (the outputs, not their spread).

    Returns
    -------
    t : ndarray (K+1,)
    y : ndarray (K+1, N)

    Raises
    ------
    ConfigError
        ``num_samples`` not a non-negative integer, ``channel`` or ``mode`` out of range.
    """
    if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)) or num_samples < 0:
        raise ConfigError(f"expected num_samples an integer >= 0, found {num_samples!r}", key="num_samples")
    if not 0 <= mode < len(design.adjacencies):
        raise ConfigError(f"expected mode in 0..{len(design.adjacencies) - 1}, found {mode!r}", key="mode")
    if isinstance(channel, bool) or not isinstance(channel, (int, np.integer)) or not 0 <= channel < design.p:
        raise ConfigError(f"expected channel in 0..{design.p - 1}, found {channel!r}", key="channel")
    c = design.channels[channel]
    A, B, K = c.target.A, c.target.B, np.asarray(c.gain.K, dtype=float)
    r = A.shape[0]
    M = np.zeros((r + 1, r + 1))
    M[:r, :r], M[:r, r:] = A * h, B * h
    E = scipy.linalg.expm(M)
    Ad, Bd = E[:r, :r], E[:r, r:]
    N = design.N
    Phi = np.kron(np.eye(N), Ad) - design.mu * np.kron(graphs.laplacian(design.adjacencies[mode]), Bd @ K)
    z = np.concatenate([a.xi_hat0[c.slice] for a in design.agents])
    y = np.zeros((num_samples + 1, N))
    for k in range(num_samples + 1):
        y[k] = z[0::r]
        z = Phi @ z
    return np.arange(num_samples + 1, dtype=float) * h, y
