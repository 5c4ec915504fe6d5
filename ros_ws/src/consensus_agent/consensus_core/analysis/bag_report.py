"""analyse_bag: one recorded bag -> ``report.json`` and figures (PNG + SVG), and a short text summary.

The pieces are :func:`consensus_core.bag.read_run`, :func:`consensus_core.analysis.analyse_run` and
:mod:`consensus_core.plotting`; this module only strings them together and writes files::

    report = analyse_bag("runs/paper_fixed/bag", "runs/paper_fixed/analysis")
    print("\\n".join(summary_lines(report)))

Files written into ``out_dir`` (created):

* ``report.json``: :meth:`RunReport.to_dict` plus ``"bag"`` (storage, topic counts, durations).
* ``outputs.{png,svg}``: y_i(t) of every agent.
* ``disagreement.{png,svg}``: max_ij |y_i - y_j| on a log scale with the fitted rate and a line of the
  predicted slope (Thm 2 consensus speed) through the fit's anchor.
* ``topology.{png,svg}``: the mode sigma(t) timeline (only when the bag has topology messages).
"""

from __future__ import annotations

import math
from pathlib import Path
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

from .run_report import RunReport, analyse_run
from ..diagnostics import OK, report_level, report_message
from ..bag.records import RecordedRun
from ..network.segment import TopologySegment
from ..errors import BagError, WriteError
from ..jsonio import write_json

if TYPE_CHECKING:  # pragma: no cover
    from ..design.network_design import NetworkDesign
    from ..simulation.trajectory import Trajectory

__all__ = ["REPORT_NAME", "BagAnalysis", "analyse_bag", "write_figures", "write_report", "summary_lines"]

REPORT_NAME = "report.json"


class BagAnalysis(NamedTuple):
    """What :func:`analyse_bag` read, computed and wrote."""

    run: RecordedRun
    report: RunReport
    report_path: Path
    figures: dict[str, tuple[Path, Path]]   # name -> (png, svg)


def _bag_info(run: RecordedRun) -> dict[str, Any]:
    return {
        "path": str(run.path),
        "storage": run.storage,
        "topic_counts": dict(run.topic_counts),
        "rejected": dict(run.rejected),
        "diagnostics": dict(run.diagnostics),
        "duration_s": run.duration_s,
        "wall_duration_s": run.wall_duration_s,
        "start_time_ns": run.start_time_ns,
        "num_samples": int(run.trajectory.num_samples),
        "experiment_source": run.experiment.get("source") if run.experiment else None,
    }


def write_report(report: RunReport, path: str | Path, *, extra: dict[str, Any] | None = None) -> Path:
    """``report.to_dict()`` (plus ``extra`` keys) as JSON (no NaN/inf), written atomically."""
    path = Path(path)
    data = report.to_dict()
    if extra:
        data.update(extra)
    return write_json(path, data)


def analyse_bag(
    bag: str | Path,
    out_dir: str | Path,
    *,
    eps: float = 1e-3,
    namespace: str | None = None,
    predicted_speed: float | None = None,
    progress: bool = False,
    figures: bool = True,
    design: NetworkDesign | None = None,
    band_relative: float | None = None,
) -> BagAnalysis:
    """Read ``bag``, analyse it against the design's predictions, write the report and figures.

    Parameters
    ----------
    bag
        Bag directory (or one ``.mcap`` / ``.db3`` file).
    out_dir
        Directory for ``report.json`` and the figures (created).
    eps
        Agreement band half-width for the time-to-band metric.
    namespace
        Namespace of the run's topics; default the one the bag holds (:func:`consensus_core.bag.read_run`).
    predicted_speed
        Override of the design's Thm 2 consensus speed [1/s].
    progress
        Text progress bar on stderr while reading.
    figures
        Write the figures (False: only ``report.json``).
    design, band_relative
        Passed to :func:`analyse_run` (the design adds the conserved-quantity drift or the exact
        mean-square rates; ``band_relative`` makes the band relative to e(t_0)).

    Raises
    ------
    BagError
        From :func:`read_run` (missing, interrupted, malformed bags), or ``out_dir`` not creatable.
    WriteError
        The report or a figure could not be written (full disk, no permission).
    """
    from ..bag.reader import read_run  # noqa: PLC0415 (rosbags: write_figures on a simulated run needs none)

    run = read_run(bag, namespace=namespace, progress=progress)
    if design is None:
        design = _observer_design(run)
    report = analyse_run(run, eps=eps, predicted_speed=predicted_speed, design=design, band_relative=band_relative)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BagError(f"{out}: cannot create the analysis directory: {exc.strerror or exc}") from exc
    try:
        report_path = write_report(report, out / REPORT_NAME, extra={"bag": _bag_info(run)})
        written: dict[str, tuple[Path, Path]] = {}
        if figures:
            written = write_figures(run.trajectory, report, out, topology=run.topology,
                                    name=report.experiment_name or Path(run.path).name)
    except OSError as exc:
        where = exc.filename or out
        raise WriteError(f"{where}: cannot write the analysis: {exc.strerror or exc}; free space there or choose "
                         f"another directory (--out DIR); the bag {run.path} is unchanged") from None
    return BagAnalysis(run, report, report_path, written)


def _observer_design(run) -> NetworkDesign | None:
    """With ``design.exchange: observer`` the estimation error needs the observer (C, L): the design is
    rebuilt from the configuration the bag records. None for the full exchange (not needed)."""
    exp = run.experiment or {}
    design = exp.get("design") if isinstance(exp.get("design"), dict) else {}
    config = exp.get("config")
    if design.get("exchange") != "observer" or not isinstance(config, dict):
        return None
    from ..config import parse_experiment  # noqa: PLC0415 (sympy work only for observer runs)
    from ..design import design_network  # noqa: PLC0415

    return design_network(parse_experiment(config, source=f"{run.path}: recorded configuration"))


def write_figures(traj: Trajectory, report: RunReport, out_dir: str | Path, *,
                  topology: Sequence[TopologySegment] = (), name: str = "") -> dict[str, tuple[Path, Path]]:
    """``outputs``, ``disagreement`` (with the report's fit and predicted slope), for a MIMO run one
    ``disagreement_ch<l>`` per output channel, and, with a topology timeline, ``topology`` figures as
    PNG + SVG in ``out_dir``; returns name -> (png, svg)."""
    from .plotting import plot_disagreement, plot_outputs, plot_topology_timeline, save_figure  # noqa: PLC0415

    out = Path(out_dir)
    name = name or report.experiment_name or "run"
    written = {"outputs": save_figure(plot_outputs(traj, title=f"{name}: outputs"), out / "outputs"),
               "disagreement": save_figure(
                   plot_disagreement(traj, fit=report.fit, predicted_speed=report.predicted_speed,
                                     title=f"{name}: output disagreement"), out / "disagreement")}
    for c in report.channels:  # MIMO: each channel against its own fit and predicted speed
        written[f"disagreement_ch{c.channel}"] = save_figure(
            plot_disagreement(traj, fit=c.fit, predicted_speed=c.speed_predictions.get("predicted_speed"),
                              channel=c.channel, title=f"{name}: output channel {c.channel} disagreement"),
            out / f"disagreement_ch{c.channel}")
    if topology:
        t_end = float(traj.t[-1]) if traj.t.size else None
        written["topology"] = save_figure(
            plot_topology_timeline(list(topology), t_end=t_end, title=f"{name}: topology"), out / "topology")
    return written


def _fmt(v: float | None, spec: str = ".4g") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def summary_lines(report: RunReport, run: RecordedRun | None = None) -> list[str]:
    """A few lines: predicted vs measured speed, agreement, band time, mode occupancy, gaps."""
    lines = []
    head = report.experiment_name or report.path
    if run is not None:
        lines.append(f"{head}: {run.trajectory.num_samples} samples of {len(report.agent_names)} agents, "
                     f"t = {_fmt(float(report.t[0]) if report.t.size else None)}..{_fmt(float(report.t[-1]) if report.t.size else None)} s "
                     f"({run.storage}, {sum(run.topic_counts.values())} messages)")
        for topic, reasons in sorted(run.rejected.items()):
            lines.append(f"  left out (not of this run, or impossible): {topic}: "
                         + ", ".join(f"{n} {reason}" for reason, n in sorted(reasons.items())))
        for agent, rep in sorted(run.diagnostics.items()):     # the agents' own counters, recorded
            if report_level(rep) != OK:
                lines.append(f"  {agent} reported: {report_message(rep)}"
                             + (f" (rejected: {rep['rejected']})" if rep.get("rejected") else ""))
    else:
        lines.append(f"{head}: {len(report.agent_names)} agents")
    fit = report.fit
    if fit is not None:
        lines.append(f"  consensus speed: measured {_fmt(fit.rate)} 1/s (fit over [{fit.t_start:.3g}, "
                     f"{fit.t_end:.3g}] s, R^2 {fit.r_squared:.4f}), predicted {_fmt(report.predicted_speed)} 1/s"
                     + (f", relative error {report.speed_rel_error:+.2%}" if report.speed_rel_error is not None else ""))
        for key, rel in sorted(report.speed_rel_errors.items()):
            if key != "predicted_speed":
                lines.append(f"    vs {key} {_fmt(report.speed_predictions[key])} 1/s: {rel:+.2%}")
    else:
        lines.append(f"  consensus speed: no fit ({report.fit_error}); predicted {_fmt(report.predicted_speed)} 1/s")
    if report.observer_error_rate is not None:
        ofit = report.observer_error_fit
        lines.append(f"  observer error: decays at {_fmt(None if ofit is None else ofit.rate)} 1/s, "
                     f"predicted {_fmt(report.observer_error_rate)} 1/s (-max Re of the observer poles)")
    final = ", ".join(_fmt(float(v)) for v in report.final_agreement)
    if report.predicted_agreement is not None:
        pred = ", ".join(_fmt(float(v)) for v in report.predicted_agreement)
        lines.append(f"  agreement: final mean output [{final}], predicted [{pred}], "
                     f"max error {_fmt(report.agreement_error, '.3g')}")
    else:
        lines.append(f"  agreement: final mean output [{final}] (no prediction)")
    for c in report.channels:
        cf = c.fit
        measured = (f"measured {_fmt(cf.rate)} 1/s (fit over [{cf.t_start:.3g}, {cf.t_end:.3g}] s)" if cf is not None
                    else f"no fit ({c.fit_error})")
        rel = c.speed_rel_errors.get("predicted_speed")
        lines.append(f"  channel {c.channel}: speed {measured}, predicted {_fmt(c.speed_predictions.get('predicted_speed'))}"
                     f" 1/s" + (f" ({rel:+.2%})" if rel is not None else "")
                     + (f", sampled-data {_fmt(c.speed_predictions['predicted_speed_sampled'])} 1/s"
                        f" ({c.speed_rel_errors['predicted_speed_sampled']:+.2%})"
                        if "predicted_speed_sampled" in c.speed_rel_errors else "")
                     + f"; agreement {_fmt(c.final_agreement)} vs predicted {_fmt(c.predicted_agreement)}"
                     + f" (max error {_fmt(c.agreement_error, '.3g')}); disagreement "
                     f"{_fmt(float(c.disagreement[0]) if c.disagreement.size else None, '.3g')} -> "
                     f"{_fmt(float(c.disagreement[-1]) if c.disagreement.size else None, '.3g')}")
    band = report.time_to_band
    band_text = f"{band:.4g} s" if math.isfinite(band) else "not reached within the run"
    lines.append(f"  time to disagreement <= {report.eps:g}: {band_text}")
    if report.ms_rate_stated is not None and report.fit_mean_square is not None:
        lines.append(f"  mean-square decay: {_fmt(report.fit_mean_square.rate)} 1/s vs Thm 4's stated rate "
                     f"{_fmt(report.ms_rate_stated)} 1/s (ratio {_fmt(report.ms_rate_ratio, '.3g')})")
    if report.mode_occupancy and (report.switch_count or len(report.mode_occupancy) > 1):
        occ = ", ".join(f"{m}: {v:.3f}" for m, v in report.mode_occupancy.items())
        pi = ", ".join(f"{p:.3f}" for p in report.stationary_distribution) if report.stationary_distribution else "n/a"
        lines.append(f"  modes: occupancy {{{occ}}} vs pi [{pi}], {report.switch_count} switches")
    gaps = {c.agent_name: len(c.missing_samples) for c in report.comm if c.missing_samples}
    dups = {c.agent_name: c.duplicate_count for c in report.comm if c.duplicate_count}
    if gaps:
        lines.append(f"  missing samples per agent: {gaps}")
    if dups:
        lines.append(f"  duplicate messages per agent: {dups}")
    return lines
