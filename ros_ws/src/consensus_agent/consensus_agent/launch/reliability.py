"""What the agents reported when they ended, gathered: :func:`reliability_report`. ROS-free."""

from __future__ import annotations

from pathlib import Path

from .nodes import report_path

__all__ = ["reliability_report"]


def reliability_report(run_dir: Path | None, agents: list[str], monitor_rejected: dict | None = None, *,
                       reports: dict[str, dict] | None = None) -> dict:
    """What the agents wrote into ``<run_dir>/reports/<agent>.json`` when they ended, gathered.

    ``rejected``: receiving agent -> sender -> reason -> count (only non-empty); ``monitor_rejected``:
    ``"sender/reason"`` -> count; ``stale``: agent -> neighbour -> real-time ticks that used data older
    than ``runtime.stale_after``; ``max_age``: agent -> neighbour -> oldest data used [s, wall];
    ``overruns``: agent -> ticks processed more than one period late; ``failures``: agent -> diagnosis
    (a stall); ``unfiltered``: agent -> its subscriptions the middleware could not filter by run id
    (consensus_agent.run_filter); ``missing_reports``: agents that wrote none (killed, or not started); ``warnings``: one
    line per finding, printed in the summary. ``reports`` (agent -> report dict; in process) replaces
    the files.
    """
    import json

    out: dict = {"rejected": {}, "monitor_rejected": {}, "stale": {}, "max_age": {}, "overruns": {}, "max_lag": {},
                 "failures": {}, "unfiltered": {}, "missing_reports": [], "warnings": []}
    for (who, reason), n in sorted((monitor_rejected or {}).items()):
        out["monitor_rejected"][f"{who}/{reason}"] = int(n)
    for name in agents:
        try:
            rep = reports[name] if reports is not None else json.loads(report_path(run_dir, name).read_text())
        except (OSError, ValueError, KeyError):
            out["missing_reports"].append(name)
            continue
        if rep.get("rejected"):
            out["rejected"][name] = rep["rejected"]
        if rep.get("stale_uses"):
            out["stale"][name] = rep["stale_uses"]
        if rep.get("max_age"):
            out["max_age"][name] = rep["max_age"]
        if rep.get("overruns"):
            out["overruns"][name] = rep["overruns"]
            out["max_lag"][name] = rep.get("max_lag", 0.0)
        if rep.get("failure"):
            out["failures"][name] = rep["failure"]
        if rep.get("beta_warning"):
            out["warnings"].append(rep["beta_warning"])
        unfiltered = (rep.get("run_filter") or {}).get("unfiltered")
        if unfiltered:
            out["unfiltered"][name] = list(unfiltered)
            out["warnings"].append(f"{name}: no content filter by run id on {len(unfiltered)} subscription(s) "
                                   f"({rep['run_filter'].get('reason')}): another run's traffic can push this "
                                   f"run's samples out of them")
        if rep.get("topology_foreign") or rep.get("topology_rejected"):
            out["rejected"].setdefault(name, {})["topology"] = {
                "foreign_run": rep.get("topology_foreign", 0), "malformed": rep.get("topology_rejected", 0)}
    for name, by_sender in out["rejected"].items():
        counts = ", ".join(f"{sender}: " + ", ".join(f"{n} {reason}" for reason, n in reasons.items())
                           for sender, reasons in by_sender.items())
        out["warnings"].append(f"{name} rejected messages ({counts})")
    if out["monitor_rejected"]:
        out["warnings"].append(f"the launcher's monitor rejected messages ({out['monitor_rejected']})")
    for name, by in out["stale"].items():
        worst = out["max_age"].get(name, {})
        out["warnings"].append(f"{name} used stale data: " + ", ".join(
            f"{nb} in {n} ticks (oldest {worst.get(nb, float('nan')):.3f} s)" for nb, n in by.items()))
    for name, n in out["overruns"].items():
        out["warnings"].append(f"{name} fell behind the real-time schedule: {n} ticks processed more than one "
                               f"period late, caught up in a burst (latest {out['max_lag'].get(name, 0.0):.3f} s late)")
    for name, why in out["failures"].items():
        out["warnings"].append(f"{name}: {why}")
    return out
