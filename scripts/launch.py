#!/usr/bin/env python3
"""Launch one experiment: every agent and the topology manager as its own OS process.

    python scripts/launch.py --config configs/paper_fixed.yaml [--mode lockstep|realtime] [--T 20]
                             [--set design.mu=0.1 ...] [--out DIR] [--domain-id N] [--timeout S]
                             [--record [BAG]] [--namespace NS] [--inprocess] [--quiet]

The effective configuration (file + ``--set``/``--T``/``--mode``) is validated, written to
``<out>/config.yaml`` and handed to every node as ``-p config:=<that file>``. The nodes run on an
isolated ROS_DOMAIN_ID (a free one from domain_coordinator unless ``--domain-id``). The topology
manager holds sample 0 back until the ROS graph is connected and the observers (this script's
monitor, the recorder with ``--record``) have announced on ``<ns>/ready`` that their own
subscriptions have matched (``expect_ready``); this script shows discovery and
progress through a thin rclpy monitor in its own process, stops everything once every agent has
published its last sample (t <= T), and prints a per-node summary. The collected trajectory is
saved as ``<out>/trajectory.npz``.

A thin command line: argparse, then one call of :func:`consensus_agent.launch.run_experiment` (the
library's run-and-record path; its monitor in ``consensus_agent.launch.ros_monitor`` is the only
rclpy part). ``--namespace /exp2`` puts every node (``-r __ns:=/exp2``) and the monitor in that
namespace.

Exit status: 0 success; 1 a node failed (named, with its log tail); 2 bad input; 124 ``--timeout``
expired; 130 interrupted (SIGINT, Ctrl-C); 143 terminated (SIGTERM).
"""

from __future__ import annotations

import argparse
import shlex
import sys

from consensus_agent.launch import (
    AGENT_MODULE,
    EXIT_FAILED,
    EXIT_SIGINT,
    EXIT_USAGE,
    MODES,
    RECORDER_COMPLETE,
    RECORDER_MODULE,
    TOPOLOGY_MODULE,
    Console,
    LaunchError,
    PlanError,
    RunPlan,
    run_experiment,
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="launch.py", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit status: 0 ok, 1 a node failed, 2 bad input, 124 timeout, 130 SIGINT, 143 SIGTERM")
    p.add_argument("--config", required=True, help="experiment YAML file")
    p.add_argument("--mode", choices=MODES, help="runtime mode (default: the config's runtime.mode)")
    p.add_argument("--T", type=float, dest="T", metavar="SECONDS", help="horizon T [s] (simulation.T)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a config value: dotted key, YAML value (e.g. design.mu=0.1, "
                        "agents.agent3.x0=[0,1,0]); repeatable, applied in order before --T/--mode")
    p.add_argument("--out", metavar="DIR",
                   help="run directory: config.yaml, logs/, trajectory.npz, summary.json "
                        "(default: runs/<name>-<date>-<time>)")
    p.add_argument("--domain-id", type=int, metavar="N",
                   help="ROS_DOMAIN_ID for every node (default: a free one from domain_coordinator)")
    p.add_argument("--timeout", type=float, metavar="SECONDS", help="overall deadline of the run")
    p.add_argument("--record", nargs="?", const="", default=None, metavar="BAG",
                   help="record every topic with consensus_agent.recorder_node into BAG "
                        "(default: <out>/bag); started first, stopped last")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="bag storage (--record)")
    p.add_argument("--record-clock", action="store_true",
                   help="--record: also write /clock (simulation time t_k) into the bag, for replays with use_sim_time")
    p.add_argument("--record-drain", type=float, default=10.0, metavar="SECONDS",
                   help=f"--record: after the last sample, how long the agents stay up until the recorder "
                        f"prints {RECORDER_COMPLETE!r} (default 10)")
    p.add_argument("--namespace", metavar="NS",
                   help="absolute ROS namespace of every node (-r __ns:=NS) and of the launcher's monitor "
                        "(default: none, the nodes' default)")
    p.add_argument("--inprocess", action="store_true",
                   help="run all nodes in this one process (consensus_agent.inprocess.run_inprocess)")
    p.add_argument("--quiet", action="store_true", help="no banner and no progress lines")
    g = p.add_argument_group("process management")
    g.add_argument("--domain-check", type=float, default=2.0, metavar="SECONDS",
                   help="with --domain-id: how long to listen for nodes already in the run's namespace on that "
                        "domain before starting (refused as soon as one is seen; default 2; 0: no check, for "
                        "runs that share a domain and namespace on purpose: their run ids keep them apart)")
    g.add_argument("--discovery-timeout", type=float, default=60.0, metavar="SECONDS",
                   help="how long the topology manager waits for the graph before giving up (default 60)")
    g.add_argument("--start-delay", type=float, default=0.5, metavar="SECONDS",
                   help="topology manager start_delay: real-time mode, wall s from segment 0 to the common "
                        "start (default 0.5)")
    g.add_argument("--sigint-timeout", type=float, default=10.0, metavar="SECONDS",
                   help="seconds between SIGINT and SIGTERM at shutdown (default 10)")
    g.add_argument("--sigterm-timeout", type=float, default=5.0, metavar="SECONDS",
                   help="seconds between SIGTERM and SIGKILL at shutdown (default 5)")
    g.add_argument("--executor", choices=("single", "events"), default=None,
                   help="rclpy executor of the one process (--inprocess) or of every agent process "
                        "(events: every agent process runs consensus_agent.agent_host); default: single, "
                        "except events in processes that host several agents")
    g.add_argument("--agents-per-process", type=int, metavar="N",
                   help="agent nodes per OS process (consensus_agent.agent_host); default: the config's "
                        "runtime.agents_per_process, whose 0 means 1 for up to 8 agents, else ceil(N / (2 cores))")
    g.add_argument("--no-design-file", action="store_true",
                   help="every node designs the network from config.yaml instead of loading <out>/design.bin")
    g.add_argument("--python", default=sys.executable, metavar="EXE",
                   help="interpreter for the nodes (default: this one)")
    g.add_argument("--agent-module", default=AGENT_MODULE, help=argparse.SUPPRESS)
    g.add_argument("--topology-module", default=TOPOLOGY_MODULE, help=argparse.SUPPRESS)
    g.add_argument("--recorder-module", default=RECORDER_MODULE, help=argparse.SUPPRESS)
    h = p.add_argument_group("placement on several hosts (docs/deployment.md)")
    h.add_argument("--host", action="append", default=[], metavar="NAME=PREFIX",
                   help="a host and the command prefix that runs a command there, e.g. "
                        "\"robot1=ssh robot1\" or \"h1=ip netns exec c1-h1\" (split like a shell command line)")
    h.add_argument("--place", action="append", default=[], metavar="NODE=HOST",
                   help="run a node (an agent, topology_manager, recorder) on a --host; unplaced nodes run here")
    return p


def _pairs(texts: list[str], option: str) -> dict[str, str]:
    out = {}
    for text in texts:
        key, sep, value = text.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise PlanError(f"{option} {text!r}: expected NAME=VALUE")
        out[key.strip()] = value.strip()
    return out


def plan_from_args(args: argparse.Namespace) -> RunPlan:
    """The :class:`RunPlan` these options describe."""
    return RunPlan(
        config=args.config, overrides=tuple(args.overrides), T=args.T, mode=args.mode, out=args.out,
        record=args.record is not None, bag=args.record or None, storage=args.storage, record_clock=args.record_clock,
        record_drain=args.record_drain, domain_id=args.domain_id, timeout=args.timeout, namespace=args.namespace,
        inprocess=args.inprocess, executor=args.executor, agents_per_process=args.agents_per_process,
        design_file=not args.no_design_file, discovery_timeout=args.discovery_timeout,
        domain_check=args.domain_check,
        start_delay=args.start_delay, sigint_timeout=args.sigint_timeout, sigterm_timeout=args.sigterm_timeout,
        quiet=args.quiet, python=args.python, agent_module=args.agent_module,
        topology_module=args.topology_module, recorder_module=args.recorder_module,
        hosts={name: tuple(shlex.split(prefix)) for name, prefix in _pairs(args.host, "--host").items()},
        placement=_pairs(args.place, "--place"))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out = Console(args.quiet)
    try:
        return run_experiment(plan_from_args(args), console=out).exit_status
    except PlanError as exc:
        out.error(f"launch: error: {exc}")
        return EXIT_USAGE
    except LaunchError as exc:
        out.error(f"launch: error: {exc}")
        return EXIT_FAILED
    except KeyboardInterrupt:  # Ctrl-C before any node was started
        out.error("launch: interrupted")
        return EXIT_SIGINT


if __name__ == "__main__":
    sys.exit(main())
