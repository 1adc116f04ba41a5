"""The ``main()`` of every node: rclpy.init, spin, clean shutdown, exit code."""

from __future__ import annotations

from typing import Any, Callable, TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from hacoll_ros.core.errors import HacollError

N = TypeVar('N', bound=Node)


def run_node(make_node: Callable[[], N], name: str,
             spin: Callable[[N], None] = rclpy.spin,
             cleanup: Callable[[N], None] | None = None,
             args: list[str] | None = None, failure: str = 'cannot start',
             **init_kwargs: Any) -> int:
    """
    Run one node the way ros2/examples do and return the process exit code.

    Parameters
    ----------
    make_node
        Builds the node (after ``rclpy.init``); a :class:`HacollError` it raises (a bad
        parameter at start, a missing file) is logged as ``failure: reason`` and gives 1.
    name
        Logger name for that message (the node name).
    spin
        Runs the node until shutdown (default ``rclpy.spin``).
    cleanup
        Called before ``destroy_node`` (flush files, stop workers); an exception it raises is
        logged and gives exit code 1, and shutdown still completes.
    args
        Command-line arguments for ``rclpy.init`` (default ``sys.argv``).
    failure
        Prefix of the start-up error message.
    init_kwargs
        Passed to ``rclpy.init`` (e.g. ``signal_handler_options``).

    Returns
    -------
    int
        0 after a normal or interrupted (SIGINT, external shutdown) run, 1 on failure.

    """
    rclpy.init(args=args, **init_kwargs)
    node = None
    code = 0
    try:
        node = make_node()
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except HacollError as exc:
        rclpy.logging.get_logger(name).error(f'{failure}: {exc}')
        code = 1
    finally:
        if node is not None:
            if cleanup is not None:
                try:
                    cleanup(node)
                except Exception as exc:  # noqa: BLE001 - report, still shut down
                    node.get_logger().error(f'shutting down failed: {exc}')
                    code = 1
            node.destroy_node()
        rclpy.try_shutdown()
    return code
