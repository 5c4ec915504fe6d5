"""pytest fixtures for tests that run rclpy nodes in this process (import them into a test module).

``domain``: a ROS_DOMAIN_ID no concurrent test or run uses (reserved with domain_coordinator for the
test). ``context``: a private rclpy Context on that domain, shut down after the test.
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
