"""Spinning a node until it is stopped, the Jazzy way, for every node main() of this project.

``rclpy.spin`` ends by KeyboardInterrupt (Ctrl-C) or ExternalShutdownException (SIGTERM): both are a
clean stop. A third way was seen on a loaded machine: the signal handler shuts the context down while
the executor is taking a message, and rclpy raises RuntimeError from ``take`` on the invalidated
handle. Once the context is no longer ok that, too, is the stop the user asked for, not a failure.
"""

from __future__ import annotations

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

__all__ = ["spin_until_stopped"]


def spin_until_stopped(node: Node, executor: Executor | None = None) -> None:
    """Spin ``node`` (on ``executor``, default a SingleThreadedExecutor of the node's context) until
    Ctrl-C / SIGTERM / context shutdown; re-raise anything else."""
    own = executor is None
    executor = SingleThreadedExecutor(context=node.context) if own else executor
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        return
    except Exception:
        if not rclpy.ok(context=node.context):  # shutting down: a take raced the signal handler
            return
        raise
    finally:
        executor.remove_node(node)
        if own:
            executor.shutdown(timeout_sec=0)
