"""A run measured against the design's predictions, and its figures.

* :mod:`.metrics`: disagreement, decay-rate fit, time to an epsilon band, final value.
* :mod:`.run_report`: :class:`RunReport` / :func:`analyse_run` (a recorded run vs the predictions).
* :mod:`.bag_report`: :func:`analyse_bag` (bag -> report.json + figures) and :func:`summary_lines`.
* :mod:`.plotting`: matplotlib Figures (no pyplot state), the axes-level pieces of composite figures,
  :func:`save_figure` and :func:`save_png`.
* :mod:`.distributed`: :class:`DistributedRun` (a recorded multi-process run read back and measured),
  :func:`bag_completeness`, :func:`reference_check`.
* :mod:`.analyse_cli`: the command line of ``scripts/analyse.py``.
"""

from .run_report import RunReport, analyse_run, analyse_trajectory, mode_occupancy, path_segments, switch_count

__all__ = ["RunReport", "analyse_run", "analyse_trajectory", "mode_occupancy", "path_segments", "switch_count"]
