"""
High-rate subscriptions and timers served by their own small executor thread.

rclpy's executors rebuild their wait set in Python on every wake, at a cost that grows with
the entities of the node (every publisher, subscription, service, timer, QoS event handler of
it). The planner node has some fifty; with its ``MultiThreadedExecutor`` one ``/joint_states``
message cost about 3 ms of CPU (measured here: 43 % of a core at the 125 Hz of a CB3 driver,
and messages dropped at the 500 Hz of an e-Series driver). :class:`FastLane` puts the
high-rate entities on a hidden helper node (name ``_<node>_fast``, same namespace, no
parameter services, no rosout) spun by a ``SingleThreadedExecutor`` in a thread of its own:
about 0.7 ms per message in the planner, 1.2x a bare rclpy subscriber
(``benchmarks/bench_joint_states.py``), and a slow goal or map callback of the main node no
longer delays a joint state or a skeleton frame (the planner), or a ``/joint_states`` tick
(the mock controller).

The helper subscribes to the names the owner node resolves (``Node.resolve_topic_name``: its
namespace and every remap rule, node-targeted ones too), and it ignores the process's global
arguments so a remap is not applied twice; it has the owner's ``use_sim_time``, so its timers
keep the owner's clock. Callbacks run on the lane's thread: they must be thread safe (they
were already, under the multi-threaded executor).
"""

from __future__ import annotations

import threading
from typing import Any, Callable

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

#: how often the lane's thread looks at its stop flag, s (bounds :meth:`FastLane.close`)
POLL_S = 0.1


class FastLane:
    """A hidden helper node and its executor thread for the high-rate entities of ``owner``."""

    def __init__(self, owner: Node, name: str | None = None) -> None:
        """Create the helper node next to ``owner`` (``name``: default ``_<owner>_fast``)."""
        self._owner = owner
        sim_time = owner.get_parameter('use_sim_time').value
        self._node = Node(name or f'_{owner.get_name()}_fast',
                          namespace=owner.get_namespace(), context=owner.context,
                          use_global_arguments=False, enable_rosout=False,
                          start_parameter_services=False,
                          parameter_overrides=[Parameter('use_sim_time', value=bool(sim_time))])
        self._executor = SingleThreadedExecutor(context=owner.context)
        self._executor.add_node(self._node)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def node_name(self) -> str:
        """Return the helper node's name (it shows in the ROS graph beside the owner)."""
        return self._node.get_name()

    def subscribe(self, msg_type: Any, topic: str, callback: Callable[[Any], None],
                  qos: Any) -> str:
        """Subscribe ``callback`` to ``topic`` as the owner resolves it; returns that name."""
        resolved = self._owner.resolve_topic_name(topic)
        self._node.create_subscription(msg_type, resolved, callback, qos)
        return resolved

    def timer(self, period_s: float, callback: Callable[[], None]) -> Any:
        """Call ``callback`` every ``period_s`` s of the owner's clock, on the lane's thread."""
        return self._node.create_timer(period_s, callback)

    def start(self) -> None:
        """Start serving the subscriptions (idempotent)."""
        if self._thread is not None:
            return
        # not a daemon: the interpreter waits for it at exit (it ends within POLL_S of the
        # context's shutdown); a daemon thread still inside rcl's wait at exit aborts the
        # process (seen on a SIGINT that came while the node was being built)
        self._thread = threading.Thread(target=self._spin, daemon=False,
                                        name=f'{self._node.get_name()}_executor')
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self._node.context.ok():
            try:
                self._executor.spin_once(timeout_sec=POLL_S)
            except (ExternalShutdownException, KeyboardInterrupt):
                return
            except Exception:  # noqa: BLE001 - the context went away under the wait
                if self._stop.is_set() or not self._node.context.ok():
                    return
                raise

    def close(self, timeout: float = 5.0) -> bool:
        """
        Stop the thread (within ``timeout`` s) and destroy the helper node; True when done.

        A thread still inside its wait after ``timeout`` keeps the node (destroying the wait
        set under it aborts the process); the helper goes with the context.
        """
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
            if thread.is_alive():
                self._owner.get_logger().warning(
                    f'{self._node.get_name()}: its thread did not stop within {timeout:g} s')
                return False
        self._executor.shutdown(timeout_sec=timeout)
        self._node.destroy_node()
        return True
