"""ros.fast_lane: subscriptions and timers of a node served by a helper node on its own thread."""

import os
import threading
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from hacoll_ros.ros.fast_lane import FastLane
from hacoll_ros.ros.qos import SENSOR_QOS


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _wait(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, f'waited {timeout} s for {what}'
        time.sleep(0.01)


def test_subscriptions_follow_the_owners_namespace_and_node_remaps(context):
    tag = os.getpid()
    owner = Node(f'owner_{tag}', namespace='/cell_a', context=context,
                 cli_args=['--ros-args', '-r', f'owner_{tag}:joint_states:=arm/joint_states'])
    lane = FastLane(owner)
    got, threads = [], set()

    def take(msg):
        got.append(msg.position[0])
        threads.add(threading.current_thread().name)
    topic = lane.subscribe(JointState, 'joint_states', take, SENSOR_QOS)
    assert topic == '/cell_a/arm/joint_states'
    assert lane.node_name == f'_owner_{tag}_fast'     # hidden: a leading underscore
    lane.start()
    lane.start()        # idempotent
    pub_node = Node(f'pub_{tag}', context=context)
    pub = pub_node.create_publisher(JointState, '/cell_a/arm/joint_states', SENSOR_QOS)
    try:
        _wait(lambda: pub.get_subscription_count() > 0, 10.0, 'the lane to match the publisher')
        # the owner is never spun: only the lane's own thread serves the subscription
        for i in range(200):
            pub.publish(JointState(name=['j'], position=[float(i)]))
            time.sleep(0.001)
        _wait(lambda: len(got) >= 150, 10.0, f'the messages (got {len(got)} of 200)')
        assert got == sorted(got)
        assert threads == {f'_owner_{tag}_fast_executor'}
        names = owner.get_node_names_and_namespaces()
        assert (f'_owner_{tag}_fast', '/cell_a') in names
    finally:
        lane.close()
        pub_node.destroy_node()
    assert not [t for t in threading.enumerate() if t.name == f'_owner_{tag}_fast_executor']
    _wait(lambda: (f'_owner_{tag}_fast', '/cell_a') not in owner.get_node_names_and_namespaces(),
          10.0, 'the helper node to leave the graph')
    owner.destroy_node()


def test_timer_runs_on_the_lane_and_close_stops_it(context):
    owner = Node(f'owner_timer_{os.getpid()}', context=context)
    lane = FastLane(owner)
    ticks = []
    lane.timer(0.01, lambda: ticks.append(time.monotonic()))
    lane.start()
    _wait(lambda: len(ticks) >= 20, 10.0, '20 ticks of a 100 Hz timer')
    lane.close(timeout=2.0)
    assert not [t for t in threading.enumerate() if t.name == f'_{owner.get_name()}_fast_executor']
    # the owner still works with its own executor after the lane is gone
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(owner)
    fired = []
    owner.create_timer(0.01, lambda: fired.append(1))
    end = time.monotonic() + 5.0
    while not fired and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    assert fired
    executor.shutdown()
    owner.destroy_node()
