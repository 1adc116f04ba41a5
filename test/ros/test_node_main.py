"""``run_node``: exit codes of a node interrupted while it is built or spins (no DDS traffic)."""

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

from hacoll_ros.ros.node_main import run_node


def test_a_signal_during_construction_is_an_interrupted_start_not_a_crash():
    # rclpy's signal handler shuts the context down; the constructor's next publisher fails
    def make_node():
        node = rclpy.create_node('interrupted_start')
        try:
            rclpy.shutdown()
            node.create_publisher(String, 'out', 10)
        finally:
            node.destroy_node()
        return node

    assert run_node(make_node, 'interrupted_start', args=[]) == 0


def test_an_error_while_the_context_is_up_still_raises():
    def make_node():
        raise RuntimeError('a bug in the constructor')

    with pytest.raises(RuntimeError, match='a bug'):
        run_node(make_node, 'broken_start', args=[])
    assert not rclpy.ok()


def test_a_signal_under_the_executor_is_an_interrupted_run_not_a_crash():
    # the signal handler shuts the context down between the executor's check of it and its
    # next wait set: spinning raises RCLError ('the given context is not valid')
    def spin(node):
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        rclpy.shutdown()
        executor.spin_once(timeout_sec=0.01)

    assert run_node(lambda: rclpy.create_node('interrupted_spin'), 'interrupted_spin',
                    spin=spin, args=[]) == 0
    assert not rclpy.ok()


def test_an_error_while_spinning_with_the_context_up_still_raises():
    def spin(node):
        raise RuntimeError('a bug in a callback')

    with pytest.raises(RuntimeError, match='a bug in a callback'):
        run_node(lambda: rclpy.create_node('broken_spin'), 'broken_spin', spin=spin, args=[])
    assert not rclpy.ok()
