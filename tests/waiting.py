"""Condition waits with deadlines for tests of processes and ROS graphs (never sleeps as assertions)."""

import time


def wait_for(predicate, timeout: float, what: str, interval: float = 0.02):
    """Poll ``predicate`` until it returns something truthy and return that; after ``timeout`` seconds
    fail with an AssertionError naming ``what``. The deadline bounds the wait; it is not an expectation."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(interval)
