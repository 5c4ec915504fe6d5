#!/usr/bin/env python3
"""Run an experiment across emulated hosts: network namespaces joined by a bridge, DDS between them.

    sudo python scripts/multihost.py --config configs/paper_fixed.yaml [--hosts 4] [--discovery multicast]
                                     [--mode lockstep|realtime] [--T 5] [--record] [--out DIR]

Creates ``--hosts`` network namespaces (``consensus_agent.launch.hosts.HostNetwork``: own addresses on a
private /24, a bridge in a namespace of its own; the machine's network is not touched), then runs the
launcher (``consensus_agent.launch.run_experiment``) on host h0 with every other node placed on another
host: the topology manager on h1, the recorder (``--record``) on the last host, the agents spread over
h1..h(n-1) (``--place NODE=HOST`` overrides). The launcher's own monitor runs on h0. Discovery is DDS's
own: ``multicast`` (Fast DDS simple discovery on the subnet) or ``static_peers`` (the links carry no
multicast; every host's address is a unicast initial peer: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST +
ROS_STATIC_PEERS). Link delay cannot be emulated here (no netem qdisc on this kernel).

Needs root. Exit status: that of the launcher (0 ok, 1 a node failed, 2 bad input, ...), 2 when
namespaces cannot be created (the reason is printed).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

from consensus_agent.launch import RunPlan, run_experiment
from consensus_agent.launch.hosts import DISCOVERY_MODES, HostNetwork, unavailable
from consensus_core.config import load_experiment
from consensus_core.errors import ConsensusError

TOPOLOGY = "topology_manager"
RECORDER = "recorder"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="multihost.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", required=True, help="experiment YAML file")
    p.add_argument("--hosts", type=int, default=4, help="number of emulated hosts, >= 2 (default 4)")
    p.add_argument("--discovery", choices=DISCOVERY_MODES, default="multicast",
                   help="how DDS finds the other hosts (default multicast)")
    p.add_argument("--place", action="append", default=[], metavar="NODE=HOST",
                   help="put a node (agent name, topology_manager, recorder) on a host h1..h(n-1)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), help="runtime mode (default: the config's)")
    p.add_argument("--T", type=float, dest="T", help="horizon [s]")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE",
                   help="config override (as for launch.py)")
    p.add_argument("--record", action="store_true", help="record a bag (the recorder on the last host)")
    p.add_argument("--out", help="run directory (default runs/<name>-<date>-<time>)")
    p.add_argument("--timeout", type=float, default=600.0, help="overall deadline [s] (default 600)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--network-tag", help=argparse.SUPPRESS)   # set when re-run inside host h0
    return p


def placement(node_names: list[str], hosts: list[str], record: bool, overrides: list[str]) -> dict[str, str]:
    """Node -> host: topology manager on hosts[1], recorder on the last host, agents round-robin over
    hosts[1:]; ``overrides`` (``NODE=HOST``) win. hosts[0] runs the launcher."""
    others = hosts[1:]
    place = {TOPOLOGY: others[0]}
    if record:
        place[RECORDER] = others[-1]
    for k, name in enumerate(node_names):
        place[name] = others[k % len(others)]
    valid = set(place) | set(node_names)
    for text in overrides:
        node, sep, host = text.partition("=")
        if not sep or node not in valid or host not in others:
            raise ValueError(f"--place {text!r}: expected NODE=HOST with NODE one of {sorted(valid)} and HOST "
                             f"one of {others}")
        place[node] = host
    return place


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.hosts < 2:
        print(f"multihost.py: error: --hosts: expected at least 2, found {args.hosts}", file=sys.stderr)
        return 2
    names = [f"h{k}" for k in range(args.hosts)]
    try:                                               # bad input is refused before any namespace exists
        cfg = load_experiment(args.config)
        place = placement([a.name for a in cfg.agents], names, args.record, args.place)
    except (ConsensusError, ValueError) as exc:
        print(f"multihost.py: error: {exc}", file=sys.stderr)
        return 2
    if args.network_tag is None:                       # outside: make the network, re-run ourselves on h0
        why = unavailable()
        if why is not None:
            print(f"multihost.py: error: cannot create network namespaces: {why}", file=sys.stderr)
            return 2
        with HostNetwork(names, multicast=args.discovery == "multicast") as net:
            env = dict(os.environ, **net.discovery_env(args.discovery))
            own = list(sys.argv[1:] if argv is None else argv)
            cmd = net.wrap("h0", [sys.executable, os.path.abspath(__file__), *own, "--network-tag", net.tag])
            if not args.quiet:
                print(f"multihost: {len(names)} hosts on {net.subnet}.0/24 ({args.discovery} discovery): "
                      + ", ".join(f"{h.name} {h.address}" for h in net.hosts.values()), flush=True)
            return subprocess.call(cmd, env=env)
    net = HostNetwork(names, tag=args.network_tag)     # inside h0: the same names, not created again
    if not args.quiet:
        print("multihost: placement " + ", ".join(f"{n}@{h}" for n, h in place.items()) + "; launcher@h0",
              flush=True)
    plan = RunPlan(config=args.config, overrides=tuple(args.overrides), T=args.T, mode=args.mode, out=args.out,
                   record=args.record, timeout=args.timeout, quiet=args.quiet,
                   hosts={h: tuple(net.wrap(h, [])) for h in names[1:]}, placement=place)
    return run_experiment(plan).exit_status


if __name__ == "__main__":
    sys.exit(main())
