"""A recorded multi-process run, read back and measured: :class:`DistributedRun`, :func:`bag_completeness`,
:func:`reference_check`.

The figure scripts run each case distributed and recorded
(:func:`consensus_agent.launch.recorded.run_distributed`), read the bag back
(:func:`consensus_core.bag.read_run`), measure it (:func:`.run_report.analyse_run`) and cross-check it
against the centralised reference engine on the same effective configuration. This module is that
reading and measuring; it needs no ROS.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..bag.records import RecordedRun
from ..design.network_design import NetworkDesign
from ..simulation.reference import simulate_reference
from . import metrics
from .run_report import RunReport

__all__ = ["DistributedRun", "bag_completeness", "reference_check"]


@dataclass
class DistributedRun:
    """One recorded multi-process run and what was measured on it.

    Attributes
    ----------
    label : str
        Short name of the case (e.g. ``mu=0.1``).
    run_dir, bag : Path
        Launcher run directory and the bag inside it.
    design : NetworkDesign
        Design of the effective configuration (``<run_dir>/config.yaml``, the file every node loaded).
    recorded : RecordedRun
        The bag as read back.
    report : RunReport
        :func:`analyse_run` of the bag.
    exit_status : int
        Launcher exit status of the accepted attempt (0, or 1 when only the shutdown failed).
    wall_time_s : float
        Wall time of the run [s] (discovery, run, drain, shutdown).
    run_time_s : float or None
        Sample 0 to the last sample [s], from the launcher's summary.
    attempts : int
    warnings : list of str
        E.g. a node that had to be killed after it had published its last sample.
    """

    label: str
    run_dir: Path
    bag: Path
    design: NetworkDesign
    recorded: RecordedRun
    report: RunReport
    exit_status: int
    wall_time_s: float
    run_time_s: float | None
    attempts: int
    warnings: list[str] = field(default_factory=list)

    @property
    def t(self) -> np.ndarray:
        return np.asarray(self.recorded.trajectory.t, dtype=float)

    @property
    def y(self) -> np.ndarray:
        """(K+1, N, p) outputs from the bag."""
        return np.asarray(self.recorded.trajectory.y, dtype=float)

    def summary(self) -> dict[str, Any]:
        rep = self.report
        return {
            "label": self.label,
            "run_dir": str(self.run_dir),
            "bag": str(self.bag),
            "samples": int(self.t.size),
            "T": float(self.t[-1]) if self.t.size else None,
            "h": self.design.config.simulation.h,
            "substeps": self.design.config.simulation.substeps,
            "exit_status": self.exit_status,
            "attempts": self.attempts,
            "wall_time_s": self.wall_time_s,
            "run_time_s": self.run_time_s,
            "warnings": list(self.warnings),
            "fit": None if rep.fit is None else {
                "rate": rep.fit.rate, "t_start": rep.fit.t_start, "t_end": rep.fit.t_end,
                "n_points": rep.fit.n_points, "r_squared": rep.fit.r_squared},
            "speed_predictions": rep.speed_predictions,
            "speed_rel_errors": rep.speed_rel_errors,
            "predicted_agreement": rep.predicted_agreement,
            "final_agreement": rep.final_agreement,
            "agreement_error": rep.agreement_error,
            "time_to_band_1e-3": rep.time_to_band,
            "missing_samples": {c.agent_name: len(c.missing_samples) for c in rep.comm},
            "notes": list(rep.notes),
        }


def bag_completeness(recorded: RecordedRun, num_samples: int) -> str | None:
    """None when every agent has every sample 0..``num_samples`` in the bag (finite outputs), else what is
    missing (one clause per finding)."""
    problems = [f"{c.agent_name}: {len(c.missing_samples)} missing" for c in recorded.comm if c.missing_samples]
    k = recorded.trajectory.meta.get("sample") if recorded.trajectory.meta else None
    last = int(np.max(k)) if k is not None and len(k) else int(recorded.trajectory.t.size) - 1
    if last != num_samples:
        problems.append(f"last sample {last}, expected {num_samples}")
    if not np.all(np.isfinite(recorded.trajectory.y)):
        problems.append("non-finite outputs")
    return "; ".join(problems) or None


def reference_check(run: DistributedRun) -> dict[str, Any]:
    """The centralised reference engine on the run's effective configuration (same seed, h, substeps).

    Returns the reference's fitted disagreement rate (same automatic window rule as the bag's) and the
    largest output difference between the bag and the reference (lockstep runs reproduce the
    reference to round-off).
    """
    ref = simulate_reference(run.design)
    fit = metrics.fit_decay_rate(ref.t, metrics.disagreement(ref.y))
    n = min(ref.t.size, run.t.size)
    diff = float(np.nanmax(np.abs(ref.y[:n] - run.y[:n])))
    return {"fit_rate": fit.rate, "fit_window": [fit.t_start, fit.t_end], "r_squared": fit.r_squared,
            "max_abs_output_difference_vs_bag": diff, "trajectory": ref, "fit": fit}
