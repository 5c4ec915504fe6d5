"""Observer readiness: "MY subscriptions have matched the publishers I need", announced on ``<ns>/ready``.

Why: DDS discovery is not symmetric. The topology manager's start gate sees, through the graph
API (``count_subscribers``), that an observer's subscription exists -- the publisher side has
discovered it -- but the observer's own reader may match that publisher seconds later (measured: a
recorder had not matched two agents and the topology publisher 5 s after the start, while those
publishers already counted it). The transient-local history hides such a delay only while it is
shorter than the history depth (``runtime.qos_depth`` samples, 3-7 s at 150-300 samples/s). So
each observer (recorder, monitor; they are outside the lockstep flow control) checks its side
itself, with :meth:`rclpy.subscription.Subscription.get_publisher_count` (the publishers matched by
THIS reader), and says so on a latched topic; the topology manager (parameter ``expect_ready``)
releases segment 0 only once every expected observer is ready.

Wire format: ``std_msgs/msg/String`` on ``ready`` (relative to the node namespace; :mod:`consensus_core.wire`,
reliable, transient local, keep last 50). ``data`` is one of

``"<node name>"``
    ready: every required subscription has at least one matched publisher. Sent once.
``"<node name> waiting for <topic> <topic> ..."``
    not ready yet; the topics listed have no matched publisher. Sent at the start and when that
    set changes (at most once per ``status_interval``), so the manager can say who is missing what.

Node names and topic names cannot contain spaces, so :func:`parse_ready` splits unambiguously.
Each observer's writer keeps its own history (keep last 50 >> the lines it writes), so a manager
that matches it late still receives its newest line.

Usage::

    announcer = announce_ready_when_matched(node, [sub_a, sub_b])
    ...spin...                     # a timer on ``node`` checks every ``poll`` s until ready
    announcer.ready                # True once announced
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from rclpy.node import Node
from std_msgs.msg import String

from consensus_core import wire

from . import qos

__all__ = [
    "ReadinessAnnouncer",
    "announce_ready_when_matched",
    "unmatched_subscriptions",
    "ready_text",
    "waiting_text",
    "parse_ready",
    "WAITING",
]

#: separator between the node name and the topics of a "not ready" status line
WAITING = " waiting for "
DEFAULT_POLL = 0.05          # s between reader-side match checks
DEFAULT_STATUS_INTERVAL = 1.0
LOG_INTERVAL = 5.0           # s between "still waiting" log lines of the observer itself


def ready_text(name: str) -> str:
    """The ``data`` of a ready announcement."""
    return name


def waiting_text(name: str, topics: Iterable[str]) -> str:
    """The ``data`` of a not-ready status line."""
    return name + WAITING + " ".join(topics)


def parse_ready(data: str) -> tuple[str, list[str] | None]:
    """``(node name, None)`` for a ready line, ``(node name, [topics without a publisher])`` for a
    status line. A name alone (no space) is ready; anything after the first space that is not the
    waiting marker is treated as not ready with unknown topics (``[]``)."""
    text = data.strip()
    name, sep, rest = text.partition(" ")
    if not sep:
        return name, None
    marker = WAITING.strip() + " "
    rest = rest.strip()
    if rest.startswith(marker):
        return name, rest[len(marker):].split()
    return name, []


def unmatched_subscriptions(subscriptions: Iterable) -> list[str]:
    """Topic names of the subscriptions that have no matched publisher (reader side)."""
    return [s.topic_name for s in subscriptions if s.get_publisher_count() < 1]


class ReadinessAnnouncer:
    """Publishes ``node``'s name on ``<ns>/ready`` once ``unmatched()`` returns nothing.

    A timer on ``node`` (period ``poll``) calls :meth:`check` until then, so the node must be
    spun; :meth:`check` may also be called directly. Status lines (``"<name> waiting for ..."``)
    are published at the first check and whenever the unmatched set changes, at most once per
    ``status_interval`` s. After the announcement the timer is cancelled; the publisher stays
    (its transient-local history is what a late-matching manager reads) until :meth:`close` or the
    node is destroyed.

    Parameters
    ----------
    node
        The observer's node; its name is the name announced.
    unmatched
        Returns the topics whose subscription has no matched publisher yet (empty: ready).
    label
        Prefix of this object's log lines (e.g. ``"recorder: "``).
    on_ready
        Called once, right after the announcement.
    """

    def __init__(self, node: Node, unmatched: Callable[[], list[str]], *,
                 poll: float = DEFAULT_POLL, status_interval: float = DEFAULT_STATUS_INTERVAL,
                 label: str = "", on_ready: Callable[[], None] | None = None) -> None:
        self.node = node
        self.name = node.get_name()
        self.topic = node.resolve_topic_name(wire.READY_TOPIC)
        self._unmatched = unmatched
        self._label = label
        self._on_ready = on_ready
        self._status_interval = float(status_interval)
        self.ready = False
        self.started_at = time.monotonic()
        self.ready_after: float | None = None       # s from construction to the announcement
        self.last_unmatched: list[str] | None = None
        self.checks = 0                              # reader-side checks made so far
        self._sent_status: list[str] | None = None
        self._status_time = -float("inf")
        self._log_time = self.started_at
        self._pub = node.create_publisher(String, wire.READY_TOPIC, qos.ready_qos())
        self._timer = node.create_timer(float(poll), self.check)

    def check(self) -> bool:
        """Check the reader side now; announce if every subscription has matched. Returns ``ready``."""
        if self.ready:
            return True
        missing = list(self._unmatched())
        self.checks += 1
        self.last_unmatched = missing
        now = time.monotonic()
        if not missing:
            self._announce(now)
            return True
        if missing != self._sent_status and now - self._status_time >= self._status_interval:
            self._publish(waiting_text(self.name, missing))
            self._sent_status, self._status_time = missing, now
        if now - self._log_time >= LOG_INTERVAL:
            self._log_time = now
            self.node.get_logger().info(f"{self._label}not ready yet ({now - self.started_at:.1f} s): no publisher "
                                        f"matched on {missing}")
        return False

    def _announce(self, now: float) -> None:
        self.ready = True
        self.ready_after = now - self.started_at
        self._cancel_timer()
        self._publish(ready_text(self.name))
        self.node.get_logger().info(f"{self._label}ready: every subscription has a matched publisher "
                                    f"({self.ready_after:.2f} s); announced on {self.topic}")
        if self._on_ready is not None:
            self._on_ready()

    def _publish(self, data: str) -> None:
        self._pub.publish(String(data=data))

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()     # (destroyed in close(): check() may be running in its callback)

    def close(self) -> None:
        """Stop checking and destroy the timer and the publisher (the announcement is gone with it)."""
        if self._timer is not None:
            self.node.destroy_timer(self._timer)
            self._timer = None
        if self._pub is not None:
            self.node.destroy_publisher(self._pub)
            self._pub = None


def announce_ready_when_matched(node: Node, subscriptions: Iterable, **kwargs) -> ReadinessAnnouncer:
    """Announce ``node``'s readiness on ``<ns>/ready`` once every one of ``subscriptions`` has a
    matched publisher (reader side). ``kwargs`` go to :class:`ReadinessAnnouncer`."""
    subs = list(subscriptions)
    return ReadinessAnnouncer(node, lambda: unmatched_subscriptions(subs), **kwargs)
