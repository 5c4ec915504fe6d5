"""Exact responses of the zero-order-hold discretised linearised network (no plant simulation).

With feedback linearisation exact, every agent's xi_hat follows ``xi_hat' = A xi_hat + B v`` with v held
over each sample period h, so the network's disagreement part evolves as ``d(k+1) = Phi_m d(k)`` in the
coordinates of :func:`~consensus_core.theory.moments.disagreement_basis` (``Phi_m`` from
:func:`~consensus_core.theory.moments.mode_matrices`). Propagated there, the consensus part never
enters, so there is no round-off floor: the series can be followed for thousands of seconds to see the
asymptotic rate (:func:`consensus_core.theory.predictions.sampled_disagreement_rate`).
"""

from __future__ import annotations

import numpy as np

from ..design import NetworkDesign
from ..errors import ConfigError
from . import moments

__all__ = ["disagreement_series"]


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
