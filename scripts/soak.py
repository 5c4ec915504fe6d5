#!/usr/bin/env python3
"""Soak benchmark (issue 10 item 7): a long real-time run; resident memory stays flat, no sample is missed.

Runs ``scripts/launch.py`` (one OS process per node) in real-time mode for ``--minutes`` (default 10) of the
paper's 5-agent example and samples the resident set size (VmRSS, /proc) of every node process and of the
launcher every ``--every`` seconds. At the end it reports, per process: RSS at the first sample after the
warm-up (``--warmup``, 60 s), at the end, the growth between them and the least-squares slope [MiB/min]
over that window; and from the run's summary: the exit status, whether the launcher's monitor holds every
sample of every agent (``trajectory.npz`` written), samples missing, late ticks and stale-data ticks per
agent. Written to ``--json``; ``--markdown`` prints the table for BENCHMARKS.md.

Usage::

    source scripts/env.sh
    python scripts/soak.py --minutes 10 --json /tmp/soak.json --markdown
    python scripts/soak.py --minutes 10 --time-scale 0.5 ...        # 50 samples/s (h = 0.01 s)

Not a test: it takes minutes and measures this machine (BENCHMARKS.md says which).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper_fixed.yaml"
MIB = 1024.0 * 1024.0


def rss_bytes(pid: int) -> int | None:
    """VmRSS of ``pid`` [bytes], None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def processes(run_dir: Path) -> dict[str, int]:
    try:
        return {p["name"]: p["pid"] for p in json.loads((run_dir / "processes.json").read_text())["processes"]}
    except (OSError, ValueError, KeyError):
        return {}


def trend(times: list[float], values: list[int], warmup: float) -> dict:
    t = np.asarray(times, dtype=float)
    v = np.asarray(values, dtype=float) / MIB
    keep = t >= warmup
    if keep.sum() < 2:
        return {"samples": int(t.size)}
    t, v = t[keep], v[keep]
    slope = float(np.polyfit(t / 60.0, v, 1)[0])
    return {"samples": int(t.size), "rss_start_mib": float(v[0]), "rss_end_mib": float(v[-1]),
            "rss_max_mib": float(v.max()), "growth_mib": float(v[-1] - v[0]), "slope_mib_per_min": slope}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, default=PAPER)
    p.add_argument("--minutes", type=float, default=10.0, help="wall minutes of the run")
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="runtime.time_scale: simulated s per wall s (T = minutes x 60 x time_scale)")
    p.add_argument("--every", type=float, default=5.0, help="seconds between RSS samples")
    p.add_argument("--warmup", type=float, default=60.0, help="seconds after sample 0 left out of the trend")
    p.add_argument("--out", type=Path, default=None, help="run directory (default: a temporary one)")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--markdown", action="store_true")
    args = p.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="soak-")) / "run"
    T = args.minutes * 60.0 * args.time_scale
    cmd = [sys.executable, str(ROOT / "scripts" / "launch.py"), "--config", str(args.config), "--mode", "realtime",
           "--T", repr(T), "--set", f"runtime.time_scale={args.time_scale!r}", "--out", str(out), "--quiet",
           "--timeout", repr(args.minutes * 60.0 + 600.0)]
    print("soak:", " ".join(cmd), flush=True)
    load0 = os.getloadavg()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    series: dict[str, tuple[list[float], list[int]]] = {}
    t_start = None
    while proc.poll() is None:
        pids = processes(out)
        if pids:
            pids["launcher"] = proc.pid
            if t_start is None:
                t_start = time.monotonic()
            now = time.monotonic() - t_start
            for name, pid in pids.items():
                rss = rss_bytes(pid)
                if rss is not None:
                    ts, vs = series.setdefault(name, ([], []))
                    ts.append(now)
                    vs.append(rss)
        try:
            proc.wait(timeout=args.every)
        except subprocess.TimeoutExpired:
            pass
    log = proc.stdout.read() if proc.stdout else ""
    load1 = os.getloadavg()
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
    rel = summary.get("reliability", {})
    result = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
                    "load_start": load0, "load_end": load1},
        "command": cmd, "minutes": args.minutes, "time_scale": args.time_scale, "exit_status": proc.returncode,
        "trajectory_complete": bool(summary.get("trajectory")),
        "samples_per_second": summary.get("samples_per_second"),
        "overruns": rel.get("overruns", {}), "max_lag": rel.get("max_lag", {}), "stale": rel.get("stale", {}),
        "warnings": rel.get("warnings", []),
        "memory": {name: trend(ts, vs, args.warmup) for name, (ts, vs) in sorted(series.items())},
        "run_dir": str(out),
    }
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    print(log[-2000:])
    print(f"soak: exit status {proc.returncode}; every sample of every agent recorded: {result['trajectory_complete']}")
    if args.markdown:
        print("| process | RSS after warm-up [MiB] | RSS at the end [MiB] | growth [MiB] | slope [MiB/min] |")
        print("|---|---|---|---|---|")
        for name, m in result["memory"].items():
            if "slope_mib_per_min" in m:
                print(f"| {name} | {m['rss_start_mib']:.1f} | {m['rss_end_mib']:.1f} | {m['growth_mib']:+.2f} | "
                      f"{m['slope_mib_per_min']:+.3f} |")
    return 0 if proc.returncode == 0 and result["trajectory_complete"] else 1


if __name__ == "__main__":
    sys.exit(main())
