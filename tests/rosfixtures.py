"""pytest fixtures for tests that run rclpy nodes in this process (import them into a test module).

``domain``: a ROS_DOMAIN_ID no concurrent test or run uses (reserved with domain_coordinator for the
test). ``context``: a private rclpy Context on that domain, shut down after the test. ``no_run_filter``:
the middleware as one without content filters (rmw_cyclonedds): subscriptions created in the test are not
filtered by run id (consensus_agent.run_filter's fallback), so another run's messages, and bytes Fast DDS
cannot deserialize to evaluate a filter, reach the receivers' own checks.
"""

import domain_coordinator
import pytest
import rclpy
from rclpy.context import Context


@pytest.fixture
def domain():
    with domain_coordinator.domain_id() as did:
        yield did


@pytest.fixture
def context(domain):
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def no_run_filter(monkeypatch):
    from consensus_agent import run_filter

    monkeypatch.setattr(run_filter, "set_filter",
                        lambda subscription, run_id: (run_filter.RCL_RET_UNSUPPORTED, "off in this test"))
