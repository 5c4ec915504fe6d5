"""The design: the identical closed loop every linearised agent gets, the local compensators, the
cooperative gain, and the whole network's design with the paper's assumptions checked.

* :mod:`.closed_loop`: A, B, nu of eq. (10) from b or the poles (one pole at 0).
* :mod:`.compensator`: D_i, E_i, G_i, H_i of eq. (8).
* :mod:`.gains`: the rank-1 gain of Thm 2, the full LQR gain of Thm 1, the Riccati residual.
* :mod:`.predictions`: what the design predicts (Thm 2 speed, eigenvalues, agreement value, Thm 4's
  stated rate); :func:`~.predictions.predict` assembles ``NetworkDesign.predictions``.
* :mod:`.network_design`: :func:`design_network` (config -> :class:`NetworkDesign`), the one call
  nodes, engines and scripts make.
"""

from .network_design import AgentDesign, ChannelDesign, NetworkDesign, design_agent, design_network

__all__ = ["AgentDesign", "ChannelDesign", "NetworkDesign", "design_agent", "design_network"]
