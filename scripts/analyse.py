#!/usr/bin/env python3
"""Analyse a recorded run: report.json and figures, predicted vs measured.

    python scripts/analyse.py runs/paper_fixed-.../bag                 # -> <bag>/../analysis
    python scripts/analyse.py BAG --out DIR --eps 1e-4 --no-figures
    python scripts/analyse.py BAG --recover [--recover-to DIR]         # a bag whose recorder was killed

The options, the outputs and the exit status (0 ok, 1 an output could not be written, 2 bad input) are
those of :mod:`consensus_core.analysis.analyse_cli`, the command line this script runs. Needs only the
ROS-free library (rosbags, numpy, matplotlib): works on a machine without ROS.
"""

from __future__ import annotations

import sys

from consensus_core.analysis.analyse_cli import main

if __name__ == "__main__":
    sys.exit(main())
