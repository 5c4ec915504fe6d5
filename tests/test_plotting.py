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


def test_composite_figure_pieces(tmp_path):
    from consensus_core.analysis.plotting import draw_log_decay, draw_outputs, new_figure, save_png

    traj = _traj()
    fig = new_figure(6.0, 3.0)
    ax_y, ax_e = fig.subplots(1, 2)
    draw_outputs(ax_y, traj.t, traj.y, traj.agent_names)
    assert len(ax_y.lines) == 3          # one line per agent, channel 0
    np.testing.assert_array_equal(ax_y.lines[1].get_ydata(), traj.y[:, 1, 0])
    e = disagreement(traj.y)
    fit = fit_decay_rate(traj.t, e)
    draw_log_decay(ax_e, traj.t, e, fit=fit, slopes={"predicted": 2.0})
    # data, fit, one slope: through the fit's anchor with slope -2 (the trajectory's e = 2 exp(-2 t))
    x, yv = ax_e.lines[2].get_xdata(), ax_e.lines[2].get_ydata()
    assert yv[0] == fit.predict(fit.t_start)
    assert abs(np.log(yv[-1] / yv[0]) / (x[-1] - x[0]) + 2.0) < 1e-12
    # a size limit no PNG meets: the dpi goes 110 -> 88 -> 70 -> 56 -> 44 and stops below 50
    lines: list[str] = []
    png = save_png(fig, tmp_path / "out", "pieces", publish_to=tmp_path / "pub", max_bytes=1, log=lines.append)
    assert png == tmp_path / "out" / "pieces.png" and (tmp_path / "out" / "pieces.svg").is_file()
    assert lines[0].endswith("dpi 44)"), lines
    assert (tmp_path / "pub" / "pieces.png").read_bytes() == png.read_bytes()


def test_plot_outputs_draws_each_channel_through_draw_outputs():
    traj = _traj()
    y2 = np.concatenate([traj.y, -traj.y], axis=2)       # p = 2: one panel per channel
    fig = plot_outputs(Trajectory(t=traj.t, agent_names=traj.agent_names, y=y2, xi_hat=y2, v=y2,
                                  u=traj.u, x=traj.x, phi=traj.phi, mode=traj.mode))
    top, bottom = fig.axes
    np.testing.assert_array_equal(bottom.lines[2].get_ydata(), -traj.y[:, 2, 0])
    assert [top.get_ylabel(), bottom.get_ylabel()] == ["y[0]", "y[1]"]
    assert top.get_xlabel() == "" and bottom.get_xlabel() == "t [s]"
