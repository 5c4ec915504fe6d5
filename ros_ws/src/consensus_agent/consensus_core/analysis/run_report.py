"""analyse_run: a recorded run measured against the design's predictions.

Compared quantities (predictions come from the experiment's ``design_yaml``, written by
:func:`consensus_core.design.design_network`, unless given explicitly):

* ``predicted_speed`` (fixed topology, Thm 2): the consensus speed, i.e. the decay rate of the
  output disagreement. Compared with :func:`~consensus_core.metrics.fit_decay_rate` of
  :func:`~consensus_core.metrics.disagreement` (relative error). ``predicted_speed_formula`` and
  ``predicted_speed_sampled`` (the sampled-data rate for step h) are compared too when present.
* ``predicted_ms_rate_thm4`` (switching topology, Thm 4, eq. switching-speed): the rate the theorem
  states for the mean-square disagreement E||.||^2 (a squared quantity; not a bound at the paper's
  switching rates, see :mod:`consensus_core.theory.moments`). One run is one path: the report gives
  the fitted rate of the pairwise mean ``||y_i - y_j||^2`` of this path and its ratio to the stated
  rate (an average over many runs is what the theorem is about).
* ``observer_error_rate`` (``design.exchange: observer``, design given): the decay rate of the
  estimation error ``||xi_hat - check_xi||`` over all agents, the estimates rebuilt from the recorded
  xi_hat and v exactly as every observer copy computed them, against -max Re of the observer poles.
* ``predicted_agreement``: the common output value reached (final agreement error, max abs).
* Mode occupancy: the fraction of the run's time span spent in each mode, from the recorded topology
  timeline, against the stationary distribution ``pi`` (``stationary_distribution`` in the design,
  else computed from the config's ``topology.generator``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..bag.records import CommStats, RecordedRun
from ..network.segment import TopologySegment
from ..errors import MetricError
from ..jsonio import dumps, to_jsonable
from .metrics import DecayFit, disagreement, final_value, fit_decay_rate, squared_disagreement_mean, time_to_band

if TYPE_CHECKING:  # pragma: no cover
    from ..design.network_design import NetworkDesign
    from ..simulation.trajectory import Trajectory

__all__ = ["ChannelReport", "RunReport", "analyse_run", "analyse_trajectory", "mode_occupancy", "switch_count", "path_segments"]

_SPEED_KEYS = ("predicted_speed", "predicted_speed_formula", "predicted_speed_sampled", "predicted_speed_observer",
               "predicted_speed_sampled_observer")


def mode_occupancy(
    segments: Sequence[TopologySegment], t0: float, t1: float, *, num_modes: int | None = None
) -> dict[int, float]:
    """Fraction of ``[t0, t1]`` covered by each mode's segments.

    Each segment covers ``[valid_from, valid_until) ∩ [t0, t1]``. Modes ``0..num_modes-1`` (default:
    up to the largest recorded mode) all appear, with 0 when never visited. Fractions sum to the
    covered part of the interval (1 when the timeline has no holes).

    Raises
    ------
    MetricError
        ``t1 <= t0``.
    """
    if not t1 > t0:
        raise MetricError(f"mode_occupancy: expected t1 > t0, found [{t0}, {t1}]")
    modes = [s.mode for s in segments]
    n = num_modes if num_modes is not None else (max(modes) + 1 if modes else 0)
    out = {m: 0.0 for m in range(n)}
    for s in segments:
        overlap = min(s.valid_until, t1) - max(s.valid_from, t0)
        if overlap > 0:
            out[s.mode] = out.get(s.mode, 0.0) + overlap
    return {m: v / (t1 - t0) for m, v in sorted(out.items())}


def switch_count(segments: Sequence[TopologySegment], t0: float, t1: float) -> int:
    """Number of mode changes inside ``(t0, t1)`` along the segment timeline."""
    inside = [s for s in sorted(segments, key=lambda s: s.valid_from) if s.valid_until > t0 and s.valid_from < t1]
    return sum(1 for a, b in zip(inside, inside[1:]) if a.mode != b.mode)


@dataclass
class ChannelReport:
    """One output channel l of a MIMO run (Section IV): its disagreement ``max_i y_i^l - min_i y_i^l``,
    decay fit against the channel's own predicted speeds, and its agreement value.

    ``conserved_quantity_drift``: ``max_k |c_k - c_0|`` of ``c_k = sum_i w_i nu_l^T xi_hat_i^l(t_k)``
    (fixed graph, design given); ``exact_ms_rate_*``: the channel's exact mean-square disagreement
    rates (switching graphs, design given; :mod:`consensus_core.theory.moments`)."""

    channel: int
    disagreement: np.ndarray
    fit: DecayFit | None
    fit_error: str | None
    speed_predictions: dict[str, float]
    speed_rel_errors: dict[str, float]
    final_agreement: float
    predicted_agreement: float | None
    agreement_error: float | None
    conserved_quantity_drift: float | None = None
    exact_ms_rate_sampled: float | None = None
    exact_ms_rate_continuous: float | None = None

    def headline(self) -> dict[str, Any]:
        e = self.disagreement
        return to_jsonable({
            "channel": self.channel,
            "disagreement_initial": float(e[0]) if e.size else None,
            "disagreement_final": float(e[-1]) if e.size else None,
            "measured_speed": None if self.fit is None else self.fit.rate,
            "fit_window": None if self.fit is None else [self.fit.t_start, self.fit.t_end],
            "fit_error": self.fit_error,
            **self.speed_predictions,
            "speed_relative_error": self.speed_rel_errors.get("predicted_speed"),
            "speed_relative_errors": self.speed_rel_errors,
            "final_value": self.final_agreement,
            "predicted_agreement": self.predicted_agreement,
            "agreement_error": self.agreement_error,
            "conserved_quantity_drift": self.conserved_quantity_drift,
            "exact_ms_rate_sampled": self.exact_ms_rate_sampled,
            "exact_ms_rate_continuous": self.exact_ms_rate_continuous,
        })


def _channel_reports(traj: Trajectory, pred: Mapping[str, Any], design: NetworkDesign | None,
                     notes: list[str]) -> list[ChannelReport]:
    """Per-channel reports of a run with p > 1 outputs (empty for a SISO run)."""
    y = np.asarray(traj.y, dtype=float)
    if y.ndim != 3 or y.shape[2] < 2:
        return []
    t = np.asarray(traj.t, dtype=float)
    preds = pred.get("channels") if isinstance(pred.get("channels"), list) else []
    w = None
    if design is not None and not design.switching:
        from ..network.graphs import left_null_vector  # noqa: PLC0415

        w = left_null_vector(design.adjacencies[0])
    final_outputs = _last_finite(y)
    out = []
    for l in range(y.shape[2]):
        e = disagreement(y[:, :, l])
        fit, fit_error = None, None
        try:
            fit = fit_decay_rate(t, e)
        except MetricError as exc:
            fit_error = str(exc)
            notes.append(f"channel {l}: no decay fit of the disagreement: {exc}")
        cp = preds[l] if l < len(preds) and isinstance(preds[l], dict) else {}
        speeds = {k: v for k in _SPEED_KEYS if (v := _number(cp.get(k))) is not None}
        rel = {k: (fit.rate - v) / v for k, v in speeds.items() if fit is not None and v != 0}
        pa = _number(cp.get("predicted_agreement"))
        err = float(np.nanmax(np.abs(final_outputs[:, l] - pa))) if pa is not None else None
        drift = None
        if w is not None and l < design.p:
            c = design.channels[l]
            z = (np.asarray(traj.xi_hat, dtype=float)[:, :, c.slice] @ c.target.nu) @ w
            drift = float(np.nanmax(np.abs(z - z[0])))
        out.append(ChannelReport(channel=l, disagreement=e, fit=fit, fit_error=fit_error, speed_predictions=speeds,
                                 speed_rel_errors=rel, final_agreement=float(np.nanmean(final_outputs[:, l])),
                                 predicted_agreement=pa, agreement_error=err, conserved_quantity_drift=drift))
    return out


@dataclass
class RunReport:
    """Measured vs predicted behaviour of one run (see module docstring). ``None`` means not available.

    Attributes
    ----------
    path, experiment_name, agent_names
        Which run.
    t, disagreement : ndarray (num_samples+1,)
        Sample times [s] and output disagreement ``max_ij ||y_i - y_j||_inf``.
    final_outputs : ndarray (N, p)
        Each agent's last received output.
    final_agreement : ndarray (p,)
        Mean over agents of the outputs at the last sample.
    predicted_agreement, agreement_error
        Predicted common output and ``max |final_agreement - predicted|``.
    eps, time_to_band
        Band half-width and the first time after which the disagreement stays <= eps [s] (inf: never).
    fit, fit_error
        Decay fit of the disagreement (or why it could not be made).
    predicted_speed, speed_rel_error
        Thm 2 consensus speed [1/s] and ``(fit.rate - predicted) / predicted``.
    speed_predictions, speed_rel_errors : dict
        All speed predictions found (``predicted_speed``, ``predicted_speed_formula``,
        ``predicted_speed_sampled``) and the relative error of the fit against each.
    fit_mean_square, ms_rate_stated, ms_rate_ratio
        Fit of the pairwise mean squared disagreement, the rate stated by Thm 4 (eq. 36; not a bound
        at slow switching, see consensus_core.moments) and ``fit.rate / stated``.
    mode_occupancy, stationary_distribution, occupancy_error
        Fraction of time per mode, pi, and ``max_m |occupancy_m - pi_m|``.
    switch_count
        Mode changes within the run.
    comm
        Per-agent communication statistics.
    notes
        What was skipped and why.
    disagreement_ratio
        ``e(t_K) / e(t_0)`` (None when e(t_0) = 0).
    agreement_error_max
        ``max_i |y_i(t_K) - predicted|`` over agents and channels (the worst agent, where
        ``agreement_error`` compares their mean).
    conserved_quantity_drift
        Fixed graph, design given: ``max_k |c_k - c_0|`` of ``c_k = sum_i w_i nu^T xi_hat_i(t_k)``
        (w: left null vector of the Laplacian; conserved by the closed loop, so ~0).
    exact_ms_rate_sampled, exact_ms_rate_continuous
        Switching graph, design given: the exact mean-square disagreement rates of the jump-linear
        network (:func:`consensus_core.theory.moments.ms_rate_sampled` for step h, and
        :func:`~consensus_core.theory.moments.ms_rate_continuous`) [1/s].
    observer_error_fit, observer_error_rate
        Observer exchange, design given: the decay fit of the estimation error norm over all agents,
        and the rate the observer poles give (-max Re p) [1/s].
    channels
        MIMO runs (p > 1): one :class:`ChannelReport` per output channel (empty for SISO runs, whose
        one channel is the report itself).
    """

    path: str
    experiment_name: str | None
    agent_names: tuple[str, ...]
    t: np.ndarray
    disagreement: np.ndarray
    final_outputs: np.ndarray
    final_agreement: np.ndarray
    predicted_agreement: np.ndarray | None
    agreement_error: float | None
    eps: float
    time_to_band: float
    fit: DecayFit | None
    fit_error: str | None
    predicted_speed: float | None
    speed_rel_error: float | None
    speed_predictions: dict[str, float]
    speed_rel_errors: dict[str, float]
    fit_mean_square: DecayFit | None
    ms_rate_stated: float | None
    ms_rate_ratio: float | None
    mode_occupancy: dict[int, float]
    stationary_distribution: list[float] | None
    occupancy_error: float | None
    switch_count: int
    comm: tuple[CommStats, ...]
    notes: list[str] = field(default_factory=list)
    disagreement_ratio: float | None = None
    agreement_error_max: float | None = None
    conserved_quantity_drift: float | None = None
    exact_ms_rate_sampled: float | None = None
    exact_ms_rate_continuous: float | None = None
    observer_error_fit: DecayFit | None = None
    observer_error_rate: float | None = None
    channels: list[ChannelReport] = field(default_factory=list)

    def headline(self) -> dict[str, Any]:
        """The flat numbers a reader compares first (JSON-ready; what ``metrics.json`` carries)."""
        e = self.disagreement
        pa = self.predicted_agreement
        return to_jsonable({
            "experiment": self.experiment_name,
            "num_samples": int(self.t.size - 1),
            "T": float(self.t[-1]) if self.t.size else None,
            "disagreement_initial": float(e[0]) if e.size else None,
            "disagreement_final": float(e[-1]) if e.size else None,
            "disagreement_ratio": self.disagreement_ratio,
            "band": self.eps,
            "time_to_band": self.time_to_band,
            "final_value": self.final_agreement,
            "measured_speed": None if self.fit is None else self.fit.rate,
            "fit_window": None if self.fit is None else [self.fit.t_start, self.fit.t_end],
            "fit_r_squared": None if self.fit is None else self.fit.r_squared,
            "fit_intercept": None if self.fit is None else self.fit.intercept,
            "fit_error": self.fit_error,
            **{k: v for k, v in self.speed_predictions.items()},
            "speed_relative_error": self.speed_rel_error,
            "predicted_agreement": None if pa is None else (float(pa[0]) if pa.size == 1 else pa),
            "agreement_error": self.agreement_error_max,
            "mean_output_agreement_error": self.agreement_error,
            "conserved_quantity_drift": self.conserved_quantity_drift,
            "predicted_ms_rate_thm4": self.ms_rate_stated,
            "path_sq_disagreement_rate": None if self.fit_mean_square is None else self.fit_mean_square.rate,
            "exact_ms_rate_sampled": self.exact_ms_rate_sampled,
            "exact_ms_rate_continuous": self.exact_ms_rate_continuous,
            "observer_error_rate": self.observer_error_rate,
            "measured_observer_error_rate": None if self.observer_error_fit is None else self.observer_error_fit.rate,
            "mode_occupancy": [self.mode_occupancy[m] for m in sorted(self.mode_occupancy)],
            "stationary_distribution": self.stationary_distribution,
            "switches": self.switch_count,
            **({"channels": [c.headline() for c in self.channels]} if self.channels else {}),
        })

    def to_dict(self) -> dict[str, Any]:
        """Plain data; arrays become lists, non-finite floats become None (JSON has no inf/NaN)."""
        d = {
            "path": self.path,
            "experiment_name": self.experiment_name,
            "agent_names": list(self.agent_names),
            "t": self.t,
            "disagreement": self.disagreement,
            "final_outputs": self.final_outputs,
            "final_agreement": self.final_agreement,
            "predicted_agreement": self.predicted_agreement,
            "agreement_error": self.agreement_error,
            "eps": self.eps,
            "time_to_band": self.time_to_band,
            "fit": asdict(self.fit) if self.fit is not None else None,
            "fit_error": self.fit_error,
            "predicted_speed": self.predicted_speed,
            "speed_rel_error": self.speed_rel_error,
            "speed_predictions": self.speed_predictions,
            "speed_rel_errors": self.speed_rel_errors,
            "fit_mean_square": asdict(self.fit_mean_square) if self.fit_mean_square is not None else None,
            "ms_rate_stated": self.ms_rate_stated,
            "ms_rate_ratio": self.ms_rate_ratio,
            "mode_occupancy": {str(k): v for k, v in self.mode_occupancy.items()},
            "stationary_distribution": self.stationary_distribution,
            "occupancy_error": self.occupancy_error,
            "switch_count": self.switch_count,
            "comm": [c.to_dict() for c in self.comm],
            "notes": list(self.notes),
            "disagreement_ratio": self.disagreement_ratio,
            "agreement_error_max": self.agreement_error_max,
            "conserved_quantity_drift": self.conserved_quantity_drift,
            "exact_ms_rate_sampled": self.exact_ms_rate_sampled,
            "exact_ms_rate_continuous": self.exact_ms_rate_continuous,
            "observer_error_fit": asdict(self.observer_error_fit) if self.observer_error_fit is not None else None,
            "observer_error_rate": self.observer_error_rate,
        }
        if self.channels:
            d["channels"] = [{**c.headline(), "disagreement": c.disagreement,
                              "fit": asdict(c.fit) if c.fit is not None else None} for c in self.channels]
        return to_jsonable(d)

    def to_json(self, *, indent: int | None = 2) -> str:
        return dumps(self.to_dict(), indent=indent)


def _design(experiment: Mapping[str, Any] | None) -> dict[str, Any]:
    d = experiment.get("design") if experiment else None
    return d if isinstance(d, dict) else {}


def _config(experiment: Mapping[str, Any] | None) -> dict[str, Any]:
    c = experiment.get("config") if experiment else None
    return c if isinstance(c, dict) else {}


def _number(value: Any) -> float | None:
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _stationary(experiment: Mapping[str, Any] | None, notes: list[str]) -> list[float] | None:
    pi = _design(experiment).get("stationary_distribution")
    if isinstance(pi, (list, tuple)) and pi:
        return [float(x) for x in pi]
    topo = _config(experiment).get("topology")
    gen = topo.get("generator") if isinstance(topo, dict) else None
    if gen is None:
        return None
    try:
        from ..network.markov import stationary_distribution  # noqa: PLC0415 (only needed here)

        return [float(x) for x in stationary_distribution(np.asarray(gen, dtype=float))]
    except Exception as exc:  # noqa: BLE001 (a bad generator must not stop the analysis)
        notes.append(f"stationary distribution not computed from topology.generator: {exc}")
        return None


def _last_finite(y: np.ndarray) -> np.ndarray:
    out = np.full(y.shape[1:], np.nan)
    for i in range(y.shape[1]):
        rows = np.flatnonzero(np.all(np.isfinite(y[:, i]), axis=-1))
        if rows.size:
            out[i] = y[rows[-1], i]
    return out


def path_segments(switch_times: Sequence[float], modes: Sequence[int], t_end: float,
                  design: NetworkDesign) -> list[TopologySegment]:
    """Topology segments of a Markov path given as switch times and modes (as the reference records it
    in ``traj.meta["switch_times"]`` / ``["path_modes"]``), the last one ending at ``t_end``."""
    st = [float(x) for x in switch_times] + [float(t_end)]
    return [TopologySegment(index=k, mode=int(m), valid_from=st[k], valid_until=st[k + 1],
                            graph_name=design.graph_names[int(m)], adjacency=design.adjacencies[int(m)])
            for k, m in enumerate(modes)]


def analyse_run(
    run: RecordedRun,
    *,
    design: NetworkDesign | None = None,
    predicted_speed: float | None = None,
    predicted_agreement: float | Sequence[float] | None = None,
    eps: float = 1e-3,
    band_relative: float | None = None,
) -> RunReport:
    """Measure one recorded run and compare it with the predictions.

    Parameters
    ----------
    run
        From :func:`consensus_core.bag.read_run`.
    design
        The run's design: adds the conserved-quantity drift (fixed graph) and the exact mean-square
        rates (switching); its predictions replace the bag's ``design_yaml``.
    predicted_speed
        Thm 2 consensus speed [1/s]; default the design's ``predicted_speed`` (skipped if absent).
    predicted_agreement
        Predicted common output (scalar or one per channel); default the design's
        ``predicted_agreement`` (skipped if absent).
    eps
        Half-width of the agreement band for :func:`~consensus_core.metrics.time_to_band`.
    band_relative
        If given, the band is ``band_relative * e(t_0)`` instead of ``eps``.

    Returns
    -------
    RunReport
    """
    return analyse_trajectory(run.trajectory, design=design, experiment=run.experiment, topology=run.topology,
                              comm=run.comm, path=str(run.path), predicted_speed=predicted_speed,
                              predicted_agreement=predicted_agreement, eps=eps, band_relative=band_relative)


def analyse_trajectory(
    traj: Trajectory,
    *,
    design: NetworkDesign | None = None,
    experiment: Mapping[str, Any] | None = None,
    topology: Sequence[TopologySegment] | None = None,
    comm: Sequence[CommStats] = (),
    path: str = "",
    predicted_speed: float | None = None,
    predicted_agreement: float | Sequence[float] | None = None,
    eps: float = 1e-3,
    band_relative: float | None = None,
) -> RunReport:
    """:func:`analyse_run` for a trajectory from any engine (e.g. the centralised reference).

    ``experiment`` is a bag's experiment record (``design``/``config`` dicts, ``name``); ``topology``
    the segments (default with a design: from ``traj.meta["switch_times"]``/``["path_modes"]`` when
    present, see :func:`path_segments`).
    """
    notes: list[str] = []
    if design is not None:
        experiment = {"name": design.config.name, "config": design.config.raw,
                      "design": {**design.predictions, "stationary_distribution": design.stationary.tolist()},
                      **({k: v for k, v in experiment.items() if k not in ("name", "config", "design")}
                         if experiment else {})}
        if topology is None and "switch_times" in traj.meta and "path_modes" in traj.meta and traj.t.size:
            topology = path_segments(traj.meta["switch_times"], traj.meta["path_modes"], float(traj.t[-1]), design)
    topology = list(topology or ())
    pred = _design(experiment)
    t = np.asarray(traj.t, dtype=float)
    e = disagreement(traj.y)
    if band_relative is not None:
        eps = float(band_relative) * float(e[0])

    fit: DecayFit | None = None
    fit_error = None
    try:
        fit = fit_decay_rate(t, e)
    except MetricError as exc:
        fit_error = str(exc)
        notes.append(f"no decay fit of the disagreement: {exc}")

    speeds: dict[str, float] = {}
    if predicted_speed is not None:
        speeds["predicted_speed"] = float(predicted_speed)
    for key in _SPEED_KEYS:
        if key not in speeds and (v := _number(pred.get(key))) is not None:
            speeds[key] = v
    rel = {k: (fit.rate - v) / v for k, v in speeds.items() if fit is not None and v != 0}
    if "predicted_speed" not in speeds:
        notes.append("no predicted_speed (argument or design): speed comparison skipped")

    fit_ms = None
    ms_stated = _number(pred.get("predicted_ms_rate_thm4"))
    try:
        fit_ms = fit_decay_rate(t, squared_disagreement_mean(traj.y), floor=1e-22)
    except MetricError as exc:
        notes.append(f"no decay fit of the squared disagreement: {exc}")
    ms_ratio = fit_ms.rate / ms_stated if (fit_ms is not None and ms_stated) else None

    pa = predicted_agreement if predicted_agreement is not None else pred.get("predicted_agreement")
    pa_arr = None
    agreement_error = agreement_error_max = None
    final = final_value(traj.y)
    final_outputs = _last_finite(np.asarray(traj.y, dtype=float))
    if pa is not None:
        try:
            pa_arr = np.atleast_1d(np.asarray(pa, dtype=float))
            agreement_error = float(np.max(np.abs(final - pa_arr)))
            agreement_error_max = float(np.nanmax(np.abs(final_outputs - pa_arr)))
        except (TypeError, ValueError) as exc:
            notes.append(f"predicted_agreement {pa!r} unusable: {exc}")
            pa_arr = None
    else:
        notes.append("no predicted_agreement (argument or design): agreement comparison skipped")

    pi = _stationary(experiment, notes)
    topo_cfg = _config(experiment).get("topology")
    graphs = topo_cfg.get("graphs") if isinstance(topo_cfg, dict) else None
    num_modes = len(graphs) if isinstance(graphs, list) else (len(pi) if pi else None)
    occupancy: dict[int, float] = {}
    switches = 0
    occ_err = None
    t0, t1 = (float(t[0]), float(t[-1])) if t.size else (0.0, 0.0)
    if topology and t1 > t0:
        occupancy = mode_occupancy(topology, t0, t1, num_modes=num_modes)
        switches = switch_count(topology, t0, t1)
        if pi is not None:
            occ_err = float(max(abs(occupancy.get(m, 0.0) - p) for m, p in enumerate(pi)))
    elif not topology:
        notes.append("no topology recorded: mode occupancy skipped")

    drift = exact_sampled = exact_cont = obs_fit = obs_rate = None
    channels = _channel_reports(traj, pred, design, notes)
    if design is not None and not design.switching and design.p > 1:
        drift = max(c.conserved_quantity_drift for c in channels)
    elif design is not None and not design.switching:
        from ..network.graphs import left_null_vector  # noqa: PLC0415

        w = left_null_vector(design.adjacencies[0])
        c = (np.asarray(traj.xi_hat, dtype=float) @ design.target.nu) @ w
        drift = float(np.nanmax(np.abs(c - c[0])))
        if design.observer is not None:
            obs_fit, obs_rate = _observer_error(design, traj, notes)
    elif design is not None and design.p > 1:
        from ..theory import moments  # noqa: PLC0415

        for c in channels:
            c.exact_ms_rate_continuous = float(moments.ms_rate_continuous(design, channel=c.channel))
            c.exact_ms_rate_sampled = float(moments.ms_rate_sampled(design, design.config.simulation.h,
                                                                    channel=c.channel))
        exact_cont = min(c.exact_ms_rate_continuous for c in channels)
        exact_sampled = min(c.exact_ms_rate_sampled for c in channels)
    elif design is not None:
        from ..theory import moments  # noqa: PLC0415

        exact_cont = float(moments.ms_rate_continuous(design))
        exact_sampled = float(moments.ms_rate_sampled(design, design.config.simulation.h))

    name = experiment.get("name") if experiment else None
    return RunReport(
        path=path,
        experiment_name=name,
        agent_names=tuple(traj.agent_names),
        t=t,
        disagreement=e,
        final_outputs=final_outputs,
        final_agreement=final,
        predicted_agreement=pa_arr,
        agreement_error=agreement_error,
        eps=float(eps),
        time_to_band=time_to_band(t, e, eps),
        fit=fit,
        fit_error=fit_error,
        predicted_speed=speeds.get("predicted_speed"),
        speed_rel_error=rel.get("predicted_speed"),
        speed_predictions=speeds,
        speed_rel_errors=rel,
        fit_mean_square=fit_ms,
        ms_rate_stated=ms_stated,
        ms_rate_ratio=ms_ratio,
        mode_occupancy=occupancy,
        stationary_distribution=pi,
        occupancy_error=occ_err,
        switch_count=switches,
        comm=tuple(comm),
        notes=notes,
        disagreement_ratio=float(e[-1] / e[0]) if e.size and e[0] > 0 else None,
        agreement_error_max=agreement_error_max,
        conserved_quantity_drift=drift,
        exact_ms_rate_sampled=exact_sampled,
        exact_ms_rate_continuous=exact_cont,
        observer_error_fit=obs_fit,
        observer_error_rate=obs_rate,
        channels=channels,
    )


def _observer_error(design: NetworkDesign, traj: Trajectory, notes: list[str]) -> tuple[DecayFit | None, float]:
    """Fit of ||xi_hat - check_xi|| (all agents) and -max Re of the observer poles."""
    from ..simulation.estimates import estimation_errors  # noqa: PLC0415

    obs = design.observer
    err = estimation_errors(obs, traj.xi_hat, traj.v)
    norm = np.linalg.norm(err.reshape(err.shape[0], -1), axis=1)
    try:
        return fit_decay_rate(np.asarray(traj.t, dtype=float), norm), obs.error_rate
    except MetricError as exc:
        notes.append(f"no decay fit of the observer's estimation error: {exc}")
        return None, obs.error_rate
