"""Analyse a recorded run: report.json and figures, predicted vs measured.

The command line of ``scripts/analyse.py`` (:func:`main`: ``argv`` in, exit status out)::

    python scripts/analyse.py runs/paper_fixed-.../bag                 # -> <bag>/../analysis
    python scripts/analyse.py BAG --out DIR --eps 1e-4 --no-figures

Reads the bag with ``consensus_core.bag.read_run`` (progress bar on stderr), measures it with
``consensus_core.analysis.run_report.analyse_run`` against the design stored in the bag (Experiment message or
``experiment.yaml`` sidecar) and writes ``DIR/report.json`` plus ``outputs``, ``disagreement`` (log
scale, with the fitted rate and the predicted slope) and ``topology`` as PNG and SVG
(``consensus_core.analysis.bag_report.analyse_bag``). Needs only the ROS-free library (rosbags, numpy,
matplotlib): works on a machine without ROS.

A bag whose recorder was killed (no ``metadata.yaml``) or whose MCAP file is truncated is refused with a
hint; ``--recover`` first rewrites its complete part with ``consensus_core.bag.recover_bag`` (into
``<bag>-recovered``, or ``--recover-to DIR``: e.g. when the bag's disk is full). The bag itself is only read.

Exit status: 0 ok; 1 an output could not be written (the recovered bag, report or figures: full disk,
no permission; the line names the path, and a partial recovered bag is removed); 2 bad input (missing,
unreadable or truncated bag, bad options).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="analyse.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="bag directory (or one .mcap / .db3 file)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: <bag's parent>/analysis)")
    p.add_argument("--eps", type=float, default=1e-3, help="agreement band half-width (default 1e-3)")
    p.add_argument("--namespace", default=None,
                   help="namespace of the run's topics (default: the one namespace the bag holds an experiment in)")
    p.add_argument("--predicted-speed", type=float, metavar="RATE",
                   help="override the design's predicted consensus speed [1/s]")
    p.add_argument("--no-figures", action="store_true", help="only write report.json")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--recover", action="store_true",
                   help="the bag has no metadata.yaml (recorder killed) or a truncated MCAP file: recover its "
                        "complete part first")
    p.add_argument("--recover-to", metavar="DIR",
                   help="--recover: write the recovered bag to DIR (must not exist; default <bag>-recovered)")
    return p


def main(argv: list[str] | None = None) -> int:
    """The command line on ``argv`` (default ``sys.argv[1:]``); returns the exit status (module docstring)."""
    args = build_parser().parse_args(argv)
    from consensus_core.bag import needs_recovery, recover_bag
    from consensus_core.errors import ConsensusError, WriteError
    from consensus_core.analysis.bag_report import analyse_bag, summary_lines

    if not (math.isfinite(args.eps) and args.eps > 0):
        print(f"analyse.py: error: --eps: expected a positive number, found {args.eps}", file=sys.stderr)
        return 2
    if args.recover_to is not None and not args.recover:
        print("analyse.py: error: --recover-to: only with --recover", file=sys.stderr)
        return 2
    bag = Path(args.bag)
    try:
        if args.recover and needs_recovery(bag):
            rec = recover_bag(bag, output=args.recover_to)
            print(f"analyse.py: recovered {rec.message_count} messages into {rec.output} "
                  f"({rec.discarded_bytes} trailing bytes discarded)", file=sys.stderr)
            bag = rec.output
        out = Path(args.out) if args.out else bag.parent / "analysis"
        result = analyse_bag(bag, out, eps=args.eps, namespace=args.namespace,
                             predicted_speed=args.predicted_speed, progress=not args.no_progress,
                             figures=not args.no_figures)
    except WriteError as exc:   # the input was fine; the machine could not take the output
        print("analyse.py: error: " + " ".join(str(exc).split()), file=sys.stderr)
        return 1
    except ConsensusError as exc:
        print("analyse.py: error: " + " ".join(str(exc).split()), file=sys.stderr)
        return 2
    print("\n".join(summary_lines(result.report, result.run)))
    print(f"  report: {result.report_path}")
    for name, (png, svg) in result.figures.items():
        print(f"  figure {name}: {png} (+ .svg)")
    return 0
