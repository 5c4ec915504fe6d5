#!/usr/bin/env python3
"""The lockstep floor (issue 11, item 5): what the runtime would cost with trivial maths.

Agents on a ring (agent i receives from agent i-1), one small message (std_msgs/Float64MultiArray
[k, x], 16 bytes of payload) per agent per step, the agents' state QoS (reliable, transient local,
keep last ``runtime.qos_depth``: :func:`consensus_agent.qos.state_qos`), the same executors and the
same process layouts as the real runtime: step k+1 of agent i is x_i <- (x_i + x_{i-1}) / 2 once
sample k of agent i-1 is in. No topology manager, no monitor, no design: what is left is rclpy,
the middleware and the lockstep wait. ``scripts/benchmark.py --only floor-...`` starts one process
per group and prints the floor beside the real runtime's rate.

One process hosting agents 0 and 1 of a 5-agent ring, 1000 steps::

    python scripts/lockstep_floor.py --n 5 --agents 0,1 --steps 1000 --executor events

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
    args = p.parse_args(argv)
    hosted = [int(a) for a in args.agents.split(",")]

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
            self.inbox: dict[int, float] = {}
            self.first = self.last = None
            self.pub = self.create_publisher(Float64MultiArray, f"a{i}/state", state_qos(depth))
            self.sub = self.create_subscription(Float64MultiArray, f"a{(i - 1) % args.n}/state", self.on_msg,
                                                state_qos(depth))
            self.started = False

        def try_start(self) -> None:
            if not self.started and self.sub.get_publisher_count() > 0 and self.pub.get_subscription_count() > 0:
                self.started = True
                self.first = time.time()
                self.publish()
                self.advance()

        def publish(self) -> None:
            self.pub.publish(Float64MultiArray(data=[float(self.k), self.x]))

        def on_msg(self, msg: Float64MultiArray) -> None:
            self.inbox[int(msg.data[0])] = msg.data[1]
            if self.started:
                self.advance()

        def advance(self) -> None:
            while self.k < args.steps and self.k in self.inbox:
                self.x = 0.5 * (self.x + self.inbox.pop(self.k))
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
