"""Log throttling for per-sample code paths: at most one line per key and period."""

from __future__ import annotations

import time
from collections.abc import Hashable

__all__ = ["LogThrottle"]


class LogThrottle:
    """At most one log line per key and period, decided before the logger is called.

    rclpy's own ``throttle_duration_sec`` inspects the caller's frame on every call (milliseconds
    each), which is too slow for per-sample code paths; this check costs a dict lookup.
    """

    def __init__(self, period: float = 5.0) -> None:
        self.period = float(period)
        self._last: dict[Hashable, float] = {}

    def __call__(self, key: Hashable) -> bool:
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.period:
            return False
        self._last[key] = now
        return True
