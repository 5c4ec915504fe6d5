#!/usr/bin/env python3
"""Record a running experiment into a rosbag2 bag (MCAP or sqlite3) until Ctrl-C.

    python scripts/record.py --output BAG --config configs/paper_fixed.yaml      # the experiment's topics
    python scripts/record.py --output BAG --topics /consensus/agent1/state /consensus/topology
    python scripts/record.py --output BAG --config CFG --storage sqlite3 --domain-id 7

For runs started some other way than ``scripts/launch.py --record`` (e.g. ``ros2 run`` on a stock
ROS install, or nodes on other machines). A thin wrapper: it runs
``consensus_agent.recorder_node.main`` in this process with the ``--ros-args`` that
``consensus_agent.launch.recorder_ros_args`` builds (the launcher's recorder gets its arguments from
the same function); see that module for
what is recorded, the QoS used and what survives Ctrl-C, SIGTERM and SIGKILL. Start it before the
run (or at any time: agent state, topology and experiment are transient local, so a late recorder
still receives their history) and stop it with Ctrl-C (SIGINT) or SIGTERM once the run is over;
with ``--config`` it logs ``recorder: complete`` when samples 0..K of every agent are in the bag.

Exit status: 0 clean stop, 1 recording failed (e.g. a topic never appeared), 2 bad input.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="record.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="exit status: 0 ok, 1 recording failed, 2 bad input")
    p.add_argument("--output", "-o", required=True, metavar="BAG", help="bag directory to create (must not exist)")
    p.add_argument("--config", metavar="FILE",
                   help="experiment YAML: record every agent's state, the topology and the experiment topic, "
                        "and store the config and design in the bag")
    p.add_argument("--topics", nargs="+", default=[], metavar="TOPIC",
                   help="(further) topics to record; types and QoS are taken from the running publishers; "
                        "relative names are under --namespace")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="bag storage (default mcap)")
    p.add_argument("--namespace", metavar="NS",
                   help="the recorder node's namespace, under which relative topics resolve (default: the config's runtime.namespace, else /consensus)")
    p.add_argument("--clock", action="store_true",
                   help="with --config: also write /clock (simulation time t_k = k h) into the bag, so a replay "
                        "with use_sim_time lines up with the AgentState stamps")
    p.add_argument("--flush-every", type=int, default=1000, metavar="N",
                   help="flush the bag every N messages; 0: never by count (default 1000)")
    p.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                   help="flush the bag every S seconds; 0: never by time (default 1)")
    p.add_argument("--discovery-timeout", type=float, default=30.0, metavar="S",
                   help="how long to wait for each --topics topic to get a publisher (default 30)")
    p.add_argument("--domain-id", type=int, metavar="N", help="ROS_DOMAIN_ID (default: the environment's)")
    return p


def ros_arguments(args: argparse.Namespace) -> list[str]:
    """The ``--ros-args`` of the recorder node for these options (paths made absolute)."""
    from consensus_agent.launch import recorder_ros_args

    return recorder_ros_args(output=Path(args.output).expanduser().absolute(), storage=args.storage,
                             config=Path(args.config).expanduser().absolute() if args.config else None,
                             topics=args.topics, namespace=args.namespace, flush_every=args.flush_every,
                             flush_interval=args.flush_interval, discovery_timeout=args.discovery_timeout,
                             clock=args.clock)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.config and not args.topics:
        print("record.py: error: give --config FILE and/or --topics TOPIC ...", file=sys.stderr)
        return 2
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            print(f"record.py: error: --domain-id: expected 0..232, found {args.domain_id}", file=sys.stderr)
            return 2
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)  # read by rclpy.init in this process
    if args.namespace is not None:
        from consensus_core.config import is_absolute_namespace

        if not is_absolute_namespace(args.namespace):
            print(f"record.py: error: --namespace: expected an absolute ROS namespace like '/consensus', "
                  f"found {args.namespace!r}", file=sys.stderr)
            return 2
    try:
        from consensus_agent.recorder_node import main as recorder_main
    except ImportError as exc:
        print(f"record.py: error: cannot import the recorder node ({exc}); run with the project venv "
              f"(source scripts/env.sh)", file=sys.stderr)
        return 2
    return recorder_main(["record.py", *ros_arguments(args)])


if __name__ == "__main__":
    sys.exit(main())
