"""The ``main()`` of every node: rclpy.init, spin, clean shutdown, exit code."""

from __future__ import annotations

import signal
import threading
from typing import Any, Callable, TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from hacoll_ros.core.allocator import keep_freed_memory
from hacoll_ros.core.blas import single_threaded_blas
from hacoll_ros.core.errors import HacollError

N = TypeVar('N', bound=Node)


def run_node(make_node: Callable[[], N], name: str,
             spin: Callable[[N], None] = rclpy.spin,
             cleanup: Callable[[N], None] | None = None,
             args: list[str] | None = None, failure: str = 'cannot start',
             on_signal: Callable[[N, int], None] | None = None,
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
    on_signal
        Called as ``on_signal(node, signum)`` on the first SIGINT or SIGTERM while the ROS
        context is still up, so the node can still publish (end its work, send final
        messages and wait for their acknowledgement); rclpy is shut down after it returns.
        rclpy's own signal handlers (which shut the context down at once) are then not
        installed, and ``spin`` runs in a thread. A second signal while it runs is ignored.
        Ignored when ``run_node`` is not called from the main thread.
    init_kwargs
        Passed to ``rclpy.init`` (e.g. ``signal_handler_options``).

    Returns
    -------
    int
        0 after a normal or interrupted (SIGINT, SIGTERM, external shutdown; also during the
        node's construction, and an error of ``spin`` once the context was shut down) run,
        1 on failure.

    """
    keep_freed_memory()                 # numpy's temporaries reuse the heap (core.allocator)
    single_threaded_blas()              # no spinning BLAS threads beside the other nodes
    if threading.current_thread() is not threading.main_thread():
        on_signal = None                # Python signal handlers need the main thread
    if on_signal is not None:
        init_kwargs.setdefault('signal_handler_options', SignalHandlerOptions.NO)
    rclpy.init(args=args, **init_kwargs)
    node = None
    code = 0
    try:
        node = make_node()
        if on_signal is None:
            spin(node)
        elif not _spin_until_signal(node, spin, on_signal):
            code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except HacollError as exc:
        rclpy.logging.get_logger(name).error(f'{failure}: {exc}')
        code = 1
    except Exception as exc:
        if rclpy.ok():
            raise
        # SIGINT / SIGTERM: rclpy's handler shut the context down under the constructor
        # (creating the next publisher fails) or under the executor between its check of the
        # context and its next wait set (RCLError 'the given context is not valid'; measured:
        # 2 of 24 SIGINT/SIGTERM stops of a bringup child exited 1 with it): an interrupted run
        rclpy.logging.get_logger(name).info(
            f'interrupted while {"starting" if node is None else "spinning"} '
            f'({type(exc).__name__}: {exc})')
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


def _spin_until_signal(node: N, spin: Callable[[N], None],
                       on_signal: Callable[[N, int], None]) -> bool:
    """
    Spin ``node`` in a thread until SIGINT/SIGTERM or the end of ``spin``.

    Re-raises what ``spin`` raised; returns False when ``on_signal`` failed (logged).
    """
    ok = True
    signals: list[int] = []
    wake = threading.Event()
    errors: list[BaseException] = []

    def handler(signum: int, _frame: Any) -> None:
        signals.append(signum)
        wake.set()

    def run() -> None:
        try:
            spin(node)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            errors.append(exc)
        finally:
            wake.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    thread = threading.Thread(target=run, name=f'{node.get_name()}_spin', daemon=True)
    thread.start()
    try:
        while not wake.wait(0.2):
            pass
        if signals and not errors:
            try:
                on_signal(node, signals[0])
            except Exception as exc:  # noqa: BLE001 - report, still shut down
                node.get_logger().error(f'shutting down on signal {signals[0]} failed: {exc}')
                ok = False
    finally:
        rclpy.try_shutdown()
        thread.join(10.0)
        for s, h in previous.items():
            signal.signal(s, h)
    if errors and not isinstance(errors[0], (KeyboardInterrupt, ExternalShutdownException)):
        raise errors[0]
    return ok
