"""Figures of a run: outputs, disagreement on a log scale with the fitted and predicted rates, topology.

Uses ``matplotlib.figure.Figure`` directly with the Agg canvas (no ``pyplot``, so no global figure
state and no display needed). Functions return the Figure; :func:`save_figure` writes PNG and SVG.
The figure scripts compose several panels: :func:`new_figure`, then :func:`draw_outputs` and
:func:`draw_log_decay` onto its axes, and :func:`save_png` (PNG kept below ``MAX_PNG_BYTES``).
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..network.segment import TopologySegment
from .metrics import DecayFit, disagreement
from ..simulation.trajectory import Trajectory

__all__ = ["MAX_PNG_BYTES", "new_figure", "plot_outputs", "plot_disagreement", "plot_topology_timeline",
           "save_figure", "draw_outputs", "draw_log_decay", "save_png"]

#: committed PNGs (docs/figures/) stay below this size
MAX_PNG_BYTES = 300_000


def new_figure(width: float = 7.0, height: float = 4.0) -> Figure:
    """An empty Figure [inches] on the Agg canvas, constrained layout."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_outputs(traj: Trajectory, *, channel: int | None = None, title: str | None = None) -> Figure:
    """y_i(t) of every agent; one panel per output channel (or only ``channel``)."""
    p = traj.y.shape[2]
    channels = [channel] if channel is not None else list(range(p))
    fig = new_figure(7.0, 2.6 * len(channels) + 0.6)
    axes = fig.subplots(len(channels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, c in zip(axes, channels):
        draw_outputs(ax, traj.t, traj.y, traj.agent_names, channel=c, legend=False, lw=1.2,
                     ylabel=f"y[{c}]" if p > 1 else "y", xlabel=False)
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
    fig = new_figure()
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
    fig = new_figure(7.0, 2.6)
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


# ------------------------------------------------------------------ axes-level pieces of composite figures
def draw_outputs(ax: Axes, t: np.ndarray, y: np.ndarray, names: Sequence[str], *, channel: int = 0,
                 title: str = "", legend: bool = True, lw: float = 1.1, ylabel: str = "y_i",
                 xlabel: bool = True) -> None:
    """y_i(t) of every agent (output ``channel``) onto ``ax``; ``y`` is (K+1, N) or (K+1, N, p).

    The one drawing of outputs: :func:`plot_outputs` calls it for each panel of its figure.
    """
    y = np.asarray(y, dtype=float)
    y = y[..., channel] if y.ndim == 3 else y
    for i, name in enumerate(names):
        ax.plot(t, y[:, i], lw=lw, label=name)
    if xlabel:
        ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title, fontsize="medium")
    if legend:
        ax.legend(fontsize="x-small", ncol=min(len(names), 5), loc="upper center",
                  bbox_to_anchor=(0.5, -0.2), frameon=False)


def draw_log_decay(ax: Axes, t: np.ndarray, e: np.ndarray, *, fit: DecayFit | None = None,
                   slopes: Mapping[str, float] | None = None, label: str = "disagreement",
                   ylabel: str = "max_ij |y_i - y_j|", title: str = "", stride: int = 1,
                   color: str | None = None, styles: Sequence = (":", "-.", (0, (5, 2, 1, 2)))) -> None:
    """A positive series on a log scale onto ``ax``, its fitted exponential, and reference slopes.

    Each entry of ``slopes`` (label -> rate [1/s]) is drawn as ``e_a exp(-rate (t - t_a))`` through the
    fit's value at the start of its window (or the first sample without a fit), over the fit window,
    so the slopes compare directly with the data.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    pos = np.isfinite(e) & (e > 0)
    idx = np.flatnonzero(pos)[::max(1, stride)]
    ax.semilogy(t[idx], e[idx], lw=1.3, label=label, color=color)
    if fit is not None:
        tw = np.linspace(fit.t_start, fit.t_end, 60)
        ax.semilogy(tw, fit.predict(tw), "--", lw=1.6, color="k", label=f"fit {fit.rate:.4g}/s")
        t_a, e_a, t_b = fit.t_start, float(fit.predict(fit.t_start)), fit.t_end
    elif idx.size:
        t_a, e_a, t_b = float(t[idx[0]]), float(e[idx[0]]), float(t[idx[-1]])
    for n, (name, rate) in enumerate((slopes or {}).items()):
        if rate is None or not math.isfinite(rate):
            continue
        tl = np.linspace(t_a, t_b, 60)
        ax.semilogy(tl, e_a * np.exp(-rate * (tl - t_a)), linestyle=styles[n % len(styles)], lw=1.8,
                    label=f"{name} {rate:.4g}/s")
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)
    if title:
        ax.set_title(title, fontsize="medium" if max(map(len, title.split("\n"))) <= 40 else "small")
    ax.legend(fontsize="x-small", loc="best")


def _print(text: str) -> None:
    print(text, flush=True)


def save_png(fig: Figure, out_dir: Path, name: str, *, publish_to: Path | None = None, dpi: int = 110,
             max_bytes: int = MAX_PNG_BYTES, log: Callable[[str], None] = _print) -> Path:
    """Write ``<out_dir>/<name>.png`` and ``.svg`` (:func:`save_figure`); lower the dpi until the PNG is
    smaller than ``max_bytes``. With ``publish_to`` the PNG is also copied into that directory."""
    png, _svg = save_figure(fig, Path(out_dir) / name, dpi=dpi)
    while png.stat().st_size >= max_bytes and dpi > 50:
        dpi = int(dpi * 0.8)
        fig.savefig(png, dpi=dpi)
    log(f"wrote {png} ({png.stat().st_size / 1000:.0f} kB, dpi {dpi})")
    if publish_to is not None:
        publish_to = Path(publish_to)
        publish_to.mkdir(parents=True, exist_ok=True)
        dest = publish_to / png.name
        shutil.copyfile(png, dest)
        log(f"published {dest}")
    return png
