#!/usr/bin/env python3
"""The lockstep floor (issue 11, item 5): what the runtime would cost with trivial maths.

Agents on a ring (agent i receives from agent i-1), or on any directed graph given by ``--in``, one
small message (std_msgs/Float64MultiArray [k, x], 16 bytes of payload) per agent per step, the agents' state QoS (reliable, transient local,
keep last ``runtime.qos_depth``: :func:`consensus_agent.qos.state_qos`), the same executors and the
same process layouts as the real runtime: step k+1 of agent i is x_i <- mean(x_i, x_j for its
in-neighbours j) once sample k of every in-neighbour is in (ring: x_i <- (x_i + x_{i-1}) / 2). No topology manager, no monitor, no design: what is left is rclpy,
the middleware and the lockstep wait. ``scripts/benchmark.py --only floor-...`` starts one process
per group and prints the floor beside the real runtime's rate.

One process hosting agents 0 and 1 of a 5-agent ring, 1000 steps::

    python scripts/lockstep_floor.py --n 5 --agents 0,1 --steps 1000 --executor events

The same on another graph: ``--in "1;0;0,1;2,4;1,3"`` lists each agent's in-neighbours (agent 0 receives
from 1, agent 2 from 0 and 1, ...), so the floor carries the runtime's deliveries per step for that graph
(``scripts/benchmark.py --only floorcfg-5-1-single``: the graph of the procs-5 case's config).

Prints ``floor: agent <i> first <t0> last <t1>`` (wall clock, time.time()) per hosted agent when
done, then exits 0; exit 2 on bad options.
"""

from __future__ import annotations

import argparse
import sys
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, required=True, help="agents on the ring")
    p.add_argument("--agents", required=True, help="comma-separated indices hosted by this process")
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--executor", choices=("single", "events"), default="single")
    p.add_argument("--namespace", default="/floor")
    p.add_argument("--timeout", type=float, default=120.0)
    p.add_argument("--in", dest="in_lists", default=None,
                   help="each agent's in-neighbours: ';' between agents, ',' within (default: the ring i <- i-1)")
    args = p.parse_args(argv)
    hosted = [int(a) for a in args.agents.split(",")]
    try:
        ins = ([[(i - 1) % args.n] for i in range(args.n)] if args.in_lists is None else
               [[int(j) for j in part.split(",") if j.strip()] for part in args.in_lists.split(";")])
    except ValueError:
        p.error(f"--in: expected integers, e.g. '1;0;0,1', found {args.in_lists!r}")
    if len(ins) != args.n or any(not row or any(not 0 <= j < args.n or j == i for j in row)
                                  for i, row in enumerate(ins)):
        p.error(f"--in: expected {args.n} non-empty lists of other agents' indices 0..{args.n - 1}, "
                f"found {args.in_lists!r}")

    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray

    from consensus_agent.qos import state_qos
    from consensus_agent.spinning import make_executor
    from consensus_core.config import DEFAULTS

    depth = DEFAULTS["runtime"]["qos_depth"]
    rclpy.init()

    class FloorAgent(Node):
        def __init__(self, i: int) -> None:
            super().__init__(f"floor{i}", namespace=args.namespace)
            self.i, self.k, self.x = i, 0, float(i)
            self.ins = ins[i]
            self.inbox: dict[int, list[float]] = {}     # sample k -> the in-neighbours' x at k received so far
            self.first = self.last = None
            self.pub = self.create_publisher(Float64MultiArray, f"a{i}/state", state_qos(depth))
            self.subs = [self.create_subscription(Float64MultiArray, f"a{j}/state", self.on_msg, state_qos(depth))
                         for j in self.ins]
            self.readers = sum(i in row for row in ins)
            self.started = False

        def try_start(self) -> None:
            if (not self.started and all(s.get_publisher_count() > 0 for s in self.subs)
                    and self.pub.get_subscription_count() >= self.readers):
                self.started = True
                self.first = time.time()
                self.publish()
                self.advance()

        def publish(self) -> None:
            self.pub.publish(Float64MultiArray(data=[float(self.k), self.x]))

        def on_msg(self, msg: Float64MultiArray) -> None:
            self.inbox.setdefault(int(msg.data[0]), []).append(msg.data[1])
            if self.started:
                self.advance()

        def advance(self) -> None:
            while self.k < args.steps and len(self.inbox.get(self.k, ())) == len(self.ins):
                got = self.inbox.pop(self.k)
                self.x = (self.x + sum(got)) / (1 + len(got))
                self.k += 1
                self.publish()
            if self.k >= args.steps and self.last is None:
                self.last = time.time()

    nodes = [FloorAgent(i) for i in hosted]
    ex = make_executor(args.executor, rclpy.get_default_context())
    for n in nodes:
        ex.add_node(n)
    deadline = time.monotonic() + args.timeout
    linger = None
    try:
        while time.monotonic() < deadline:
            for n in nodes:
                n.try_start()
            ex.spin_once(timeout_sec=0.01)
            if all(n.last is not None for n in nodes):
                # stay a little so the successor (maybe in another process) gets the last samples
                linger = linger or time.monotonic() + 1.0
                if time.monotonic() >= linger:
                    break
    finally:
        for n in nodes:
            if n.last is not None:
                print(f"floor: agent {n.i} first {n.first:.6f} last {n.last:.6f}", flush=True)
        ex.shutdown()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
    return 0 if all(n.last is not None for n in nodes) else 1


if __name__ == "__main__":
    sys.exit(main())
