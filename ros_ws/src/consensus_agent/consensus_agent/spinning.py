"""Spinning a node until it is stopped, the Jazzy way, for every node main() of this project.

``rclpy.spin`` ends by KeyboardInterrupt (Ctrl-C) or ExternalShutdownException (SIGTERM): both are a
clean stop. A third way was seen on a loaded machine: the signal handler shuts the context down while
the executor is taking a message, and rclpy raises RuntimeError from ``take`` on the invalidated
handle. Once the context is no longer ok that, too, is the stop the user asked for, not a failure.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

__all__ = ["spin_until_stopped", "run_node_main"]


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


def run_node_main(prog: str, make_node: Callable[[], Node], argv: list[str], *,
                  failures: tuple[type[BaseException], ...] = ()) -> int:
    """The Jazzy ``main()`` of every node here; returns the process exit code.

    0: stopped by Ctrl-C / SIGTERM. 1: one of ``failures`` (run-time failures such as a diverged
    simulation or a discovery timeout), or a ConsensusError after the node was built. 2: bad input
    (rcl rejecting the command line, or a ConsensusError while building the node: config, parameters,
    design). Errors are printed as one line naming ``prog`` and the config file, never a traceback.
    """
    from . import params  # noqa: PLC0415  (params imports rclpy parameter types)
    from consensus_core.errors import ConsensusError  # noqa: PLC0415

    try:
        rclpy.init(args=argv)
    except Exception as exc:  # noqa: BLE001 - rcl rejects malformed --ros-args with a bare RCLError
        print(params.describe_error(prog, exc), file=sys.stderr)
        return 2
    node = None
    rc = 0
    try:
        node = make_node()
        spin_until_stopped(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except failures as exc:
        print(params.describe_error(prog, exc), file=sys.stderr)
        rc = 1
    except ConsensusError as exc:
        print(params.describe_error(prog, exc, None if node else params.config_arg(argv)), file=sys.stderr)
        rc = 2 if node is None else 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc
