"""consensus_agent.spinning: a stop is clean however rclpy reports it; a real failure is not hidden."""

import pytest
import rclpy
from rclpy.context import Context

from consensus_agent.spinning import spin_until_stopped


@pytest.fixture
def node():
    ctx = Context()
    rclpy.init(context=ctx, domain_id=0)
    n = rclpy.create_node("spin_test", context=ctx, enable_rosout=False)
    yield n
    n.destroy_node()
    rclpy.try_shutdown(context=ctx)


def test_error_raised_while_the_context_shuts_down_is_a_clean_stop(node):
    def tick():
        # what the signal handler does on SIGINT, then the take on the invalidated handle fails
        node.context.shutdown()
        raise RuntimeError("Failed to take message: handle invalid")
    node.create_timer(0.001, tick)
    spin_until_stopped(node)          # returns: the stop was asked for


def test_error_while_running_is_reraised(node):
    def tick():
        raise RuntimeError("a real bug")
    node.create_timer(0.001, tick)
    with pytest.raises(RuntimeError, match="a real bug"):
        spin_until_stopped(node)
