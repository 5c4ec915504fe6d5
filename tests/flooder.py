"""A flooder for the isolation tests: another run's AgentState on one agent's state topic, as fast as asked.

    python tests/flooder.py --topic /consensus/agent1/state --run-id 12345 --rate 2000 --out flood.json
                            [--agent-id 0 --name agent1 --r 3 --h 0.01 --samples 1001] [--infinite-lease]

The messages are those of a real agent of another run of the same experiment (right agent_id and
frame_id, samples 0.. cycling, t = k h, plausible vectors) with ``--run-id`` as their run id, made by
rclpy's ``serialize_message`` (so they carry its trailing bytes, as a normal publisher's bytes sent raw
do) and published raw with the QoS of the agents' state writers (``consensus_agent.qos.state_writer_qos``:
reliable, transient local, keep last ``--depth``, a finite liveliness lease): Fast DDS then leaves the
content filtering to the readers, so every sample reaches every reader, which must drop it itself.
``--infinite-lease``: the default liveliness of a plain ROS publisher instead, for which Fast DDS filters on
the writer's side (and, in 2.14, can crash the writer when filtered readers come and go: docs/topics.md).

The node lives in ``--namespace`` (default ``/flood``, not the run's: the launcher's domain check counts
nodes of its own namespace only); the topic is absolute. ``--out`` gets ``{"samples": [[monotonic s, published
so far, matched subscriptions], ...]}`` rewritten every 0.25 s and at the end (SIGINT / SIGTERM), so the
test reads the rate over any interval of the run, and who was there to receive it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--topic", required=True)
    ap.add_argument("--run-id", type=int, required=True)
    ap.add_argument("--rate", type=float, default=2000.0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--agent-id", type=int, default=0)
    ap.add_argument("--name", default="agent1")
    ap.add_argument("--r", type=int, default=3)
    ap.add_argument("--h", type=float, default=0.01)
    ap.add_argument("--samples", type=int, default=1001)
    ap.add_argument("--depth", type=int, default=1000)
    ap.add_argument("--infinite-lease", action="store_true")
    ap.add_argument("--namespace", default="/flood")
    a = ap.parse_args(argv)

    import rclpy
    from rclpy.serialization import serialize_message

    from consensus_agent import qos
    from consensus_interfaces.msg import AgentState

    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    rclpy.init(args=[], signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("flooder", namespace=a.namespace)
    profile = qos.state_qos(a.depth) if a.infinite_lease else qos.state_writer_qos(a.depth)
    pub = node.create_publisher(AgentState, a.topic, profile)

    frames = []
    for k in range(a.samples):
        m = AgentState()
        m.header.frame_id = a.name
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(round(k * a.h * 1e9), 1_000_000_000)
        m.agent_id, m.sample, m.t, m.run_id = a.agent_id, k, k * a.h, a.run_id
        m.xi_hat = [0.5 + 0.001 * k] * a.r
        m.y, m.v, m.u, m.x = [0.5], [0.0], [0.0], [0.5] * a.r
        frames.append(serialize_message(m))

    samples: list[list[float]] = []

    def dump() -> None:
        tmp = a.out + ".tmp"
        with open(tmp, "w") as f:
            json.dump({"samples": samples, "rate": a.rate, "topic": a.topic, "infinite_lease": a.infinite_lease}, f)
        os.replace(tmp, a.out)

    t0 = time.monotonic()
    sent, next_dump = 0, t0
    samples.append([t0, 0, pub.get_subscription_count()])
    while not stop:
        now = time.monotonic()
        due = int((now - t0) * a.rate)
        while sent < due and not stop:
            pub.publish(frames[sent % len(frames)])
            sent += 1
        if now >= next_dump:
            samples.append([now, sent, pub.get_subscription_count()])
            dump()
            next_dump = now + 0.25
        time.sleep(0.001)
    samples.append([time.monotonic(), sent, pub.get_subscription_count()])
    dump()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
