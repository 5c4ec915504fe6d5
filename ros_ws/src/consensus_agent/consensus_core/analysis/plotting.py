"""Figures of a run: outputs, disagreement on a log scale with the fitted and predicted rates, topology.

Uses ``matplotlib.figure.Figure`` directly with the Agg canvas (no ``pyplot``, so no global figure
state and no display needed). Functions return the Figure; :func:`save_figure` writes PNG and SVG.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..network.segment import TopologySegment
from .metrics import DecayFit, disagreement
from ..simulation.trajectory import Trajectory

__all__ = ["plot_outputs", "plot_disagreement", "plot_topology_timeline", "save_figure"]


def _figure(width: float = 7.0, height: float = 4.0) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_outputs(traj: Trajectory, *, channel: int | None = None, title: str | None = None) -> Figure:
    """y_i(t) of every agent; one panel per output channel (or only ``channel``)."""
    p = traj.y.shape[2]
    channels = [channel] if channel is not None else list(range(p))
    fig = _figure(7.0, 2.6 * len(channels) + 0.6)
    axes = fig.subplots(len(channels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, c in zip(axes, channels):
        for i, name in enumerate(traj.agent_names):
            ax.plot(traj.t, traj.y[:, i, c], label=name, lw=1.2)
        ax.set_ylabel(f"y[{c}]" if p > 1 else "y")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize="small", ncol=min(len(traj.agent_names), 5))
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title or "Outputs")
    return fig


def plot_disagreement(
    traj: Trajectory,
    *,
    fit: DecayFit | None = None,
    predicted_speed: float | None = None,
    title: str | None = None,
    channel: int | None = None,
) -> Figure:
    """Disagreement ``max_ij ||y_i - y_j||_inf`` on a log scale (``channel``: of that output only).

    With ``fit``, the fitted exponential over its window; with ``predicted_speed``, a line of slope
    ``-predicted_speed`` drawn through the fit's anchor (the fitted value at the window's start, or
    the first positive sample without a fit), so the two slopes compare directly.
    """
    e = disagreement(traj.y if channel is None else np.asarray(traj.y)[:, :, channel])
    t = np.asarray(traj.t, dtype=float)
    fig = _figure()
    ax = fig.add_subplot()
    pos = np.isfinite(e) & (e > 0)
    ax.semilogy(t[pos], e[pos], lw=1.4, label="disagreement")
    if fit is not None:
        tw = np.linspace(fit.t_start, fit.t_end, 50)
        ax.semilogy(tw, fit.predict(tw), "--", lw=1.6, label=f"fit: rate {fit.rate:.4g} 1/s")
        t_anchor, e_anchor = fit.t_start, float(fit.predict(fit.t_start))
        t_line = np.linspace(fit.t_start, fit.t_end, 50)
    elif pos.any():
        i0 = int(np.flatnonzero(pos)[0])
        t_anchor, e_anchor = float(t[i0]), float(e[i0])
        t_line = t[i0:]
    if predicted_speed is not None and (fit is not None or pos.any()):
        ax.semilogy(t_line, e_anchor * np.exp(-predicted_speed * (t_line - t_anchor)), ":", lw=1.8,
                    label=f"predicted: {predicted_speed:.4g} 1/s")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("max |y_i - y_j|" if channel is None else f"max |y_i[{channel}] - y_j[{channel}]|")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title or "Output disagreement")
    return fig


def plot_topology_timeline(
    segments: Sequence[TopologySegment], *, t_end: float | None = None, title: str | None = None
) -> Figure:
    """Mode sigma(t) as a step plot, with graph names; open-ended segments stop at ``t_end``."""
    fig = _figure(7.0, 2.6)
    ax = fig.add_subplot()
    segs = sorted(segments, key=lambda s: s.valid_from)
    if segs:
        finite_ends = [s.valid_until for s in segs if np.isfinite(s.valid_until)]
        stop = t_end if t_end is not None else (max(finite_ends + [segs[-1].valid_from]) if finite_ends else segs[-1].valid_from + 1.0)
        names: dict[int, str] = {}
        for s in segs:
            end = min(s.valid_until, stop)
            if end > s.valid_from:
                ax.plot([s.valid_from, end], [s.mode, s.mode], lw=6, solid_capstyle="butt", color=f"C{s.mode % 10}")
            names.setdefault(s.mode, s.graph_name)
        for a, b in zip(segs, segs[1:]):
            if b.valid_from <= stop:
                ax.plot([b.valid_from, b.valid_from], [a.mode, b.mode], color="0.6", lw=0.8)
        ax.set_yticks(sorted(names), [f"{m}: {names[m]}" for m in sorted(names)])
        ax.set_xlim(segs[0].valid_from, stop)
        ax.margins(y=0.3)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("mode")
    ax.grid(True, axis="x", alpha=0.3)
    ax.set_title(title or "Topology timeline")
    return fig


def save_figure(fig: Figure, path_stem: str | Path, *, dpi: int = 150) -> tuple[Path, Path]:
    """Write ``<stem>.png`` and ``<stem>.svg`` (directories created); returns both paths."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    png, svg = stem.with_name(stem.name + ".png"), stem.with_name(stem.name + ".svg")
    fig.savefig(png, dpi=dpi)
    fig.savefig(svg)
    return png, svg
