"""consensus_core.analysis.plotting: figures build from data objects and save as PNG + SVG, without pyplot."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
from matplotlib.figure import Figure

from consensus_core.bag import TopologySegment
from consensus_core.analysis.metrics import disagreement, fit_decay_rate
from consensus_core.analysis.plotting import plot_disagreement, plot_outputs, plot_topology_timeline, save_figure
from consensus_core.simulation.trajectory import Trajectory


def _traj() -> Trajectory:
    t = np.arange(301) * 0.01
    y = (0.5 + np.array([1.0, -1.0, 0.2])[None, :] * np.exp(-2.0 * t)[:, None])[:, :, None]
    z = np.zeros_like(y)
    return Trajectory(t=t, agent_names=("a", "b", "c"), y=y, xi_hat=y, v=z, u=[z[:, 0]] * 3, x=[z[:, 0]] * 3,
                      phi=[np.zeros((301, 0))] * 3, mode=np.zeros(301, dtype=int))


def test_figures_and_files(tmp_path):
    traj = _traj()
    fit = fit_decay_rate(traj.t, disagreement(traj.y))
    segs = [TopologySegment(index=0, mode=0, valid_from=0.0, valid_until=1.0, graph_name="G1", adjacency=np.eye(3)),
            TopologySegment(index=1, mode=1, valid_from=1.0, valid_until=math.inf,
                            graph_name="G2", adjacency=np.eye(3))]
    figs = {
        "outputs": plot_outputs(traj),
        "disagreement": plot_disagreement(traj, fit=fit, predicted_speed=2.0),
        "disagreement_nofit": plot_disagreement(traj, predicted_speed=2.0),
        "topology": plot_topology_timeline(segs, t_end=3.0),
    }
    for name, fig in figs.items():
        assert isinstance(fig, Figure)
        png, svg = save_figure(fig, tmp_path / "figs" / name)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert b"<svg" in svg.read_bytes()[:500]
    # The predicted line goes through the fit's anchor with slope -2 (3 lines: data, fit, predicted).
    ax = figs["disagreement"].axes[0]
    pred = ax.lines[2]
    x, yv = pred.get_xdata(), pred.get_ydata()
    assert yv[0] == fit.predict(fit.t_start)
    assert abs(np.log(yv[-1] / yv[0]) / (x[-1] - x[0]) + 2.0) < 1e-12


def test_plotting_does_not_import_pyplot():
    code = "import consensus_core.analysis.plotting, sys; print('matplotlib.pyplot' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"
