"""CPU per ``/joint_states`` message of a real ``stomp_planner`` against a bare subscriber.

A UR driver publishes joint states at 125 Hz (CB3) or 500 Hz (e-Series). This script starts,
on a private ``ROS_DOMAIN_ID``, a ``stomp_planner`` process (the bundled scene, ``execute``
false) and, as the reference measured in the same run, a bare rclpy process that only
subscribes to ``joint_states`` with the same QoS. Its node publishes ``--count`` joint states
of the UR's six joints at ``--rate`` Hz and reads each process's CPU time (``/proc``) over the
window. Printed: CPU ms per message and the share of a core for each, their ratio, and the
messages each took (the planner's ``~/stats`` ``joint_states.received``).

Measured on the 2-core machine since the planner takes joint states on its fast lane
(:mod:`hacoll_ros.ros.fast_lane`): 500 Hz, 2000 of 2000 taken, 0.69 ms per message (34 % of a
core), ratio 1.18; 125 Hz: 1.19 ms, ratio 1.27. On the node's MultiThreadedExecutor it was
~3.4 ms per message (43 % of a core at 125 Hz; messages lost at 500 Hz).

Run: ``python benchmarks/bench_joint_states.py [--rate 500] [--count 2000]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_recorder import _cpu_seconds  # noqa: E402 - sibling benchmark script

BARE = r'''
import sys, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from hacoll_ros.ros.qos import SENSOR_QOS
rclpy.init()
node = Node('bench_bare_subscriber')
n = [0]
def take(msg):
    n[0] += 1
    if n[0] % 100 == 0:
        print(n[0], flush=True)
node.create_subscription(JointState, 'joint_states', take, SENSOR_QOS)
print('ready', flush=True)
try:
    rclpy.spin(node)
except Exception:
    pass
'''


def main() -> int:
    """Run the benchmark; 0 when both processes took messages."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--rate', type=float, default=500.0, help='joint states per second')
    parser.add_argument('--count', type=int, default=2000, help='joint states to publish')
    args = parser.parse_args()

    from hacoll_ros.ros.domain import claim_domain_id
    domain = claim_domain_id()
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from hacoll_ros.core.maps.scene import Scene
    from hacoll_ros.ros.qos import LATCHED_QOS, SENSOR_QOS
    from hacoll_ros.ros.trajectory_conversions import ur_joint_names

    scene = Scene.load(None)
    names = list(ur_joint_names(scene.robot_tf_prefix))
    q = [float(v) for v in scene.tasks['a_to_b'].start]
    planner = subprocess.Popen([sys.executable, '-m', 'hacoll_ros.nodes.stomp_planner'],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    bare = subprocess.Popen([sys.executable, '-c', BARE], stdout=subprocess.PIPE, text=True)
    rclpy.init()
    node = Node('bench_joint_states')
    stats: dict = {}
    node.create_subscription(String, '/stomp_planner/stats',
                             lambda m: stats.update(json.loads(m.data)), LATCHED_QOS)
    pub = node.create_publisher(JointState, 'joint_states', SENSOR_QOS)
    try:
        end = time.monotonic() + 60.0
        while (pub.get_subscription_count() < 2 or not stats) and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        if pub.get_subscription_count() < 2:
            print(f'the subscribers did not come up within 60 s (matched '
                  f'{pub.get_subscription_count()} of 2)')
            return 1
        time.sleep(2.0)       # both settled after their start
        before = stats.get('joint_states', {}).get('received', 0)
        cpu0 = (_cpu_seconds(planner.pid), _cpu_seconds(bare.pid))
        period, t0 = 1.0 / args.rate, time.monotonic()
        for i in range(args.count):
            pub.publish(JointState(name=names, position=q))
            delay = t0 + (i + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        window = time.monotonic() - t0
        cpu1 = (_cpu_seconds(planner.pid), _cpu_seconds(bare.pid))
        end = time.monotonic() + 3.0     # ~/stats is republished at most every 0.5 s
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        took = stats.get('joint_states', {}).get('received', 0) - before
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        planner.terminate()
        bare.terminate()
        planner.wait(15)
        bare_out = bare.communicate(timeout=15)[0].split()
    bare_took = max((int(w) for w in bare_out if w.isdigit()), default=0)
    per = [1e3 * (b - a) / args.count for a, b in zip(cpu0, cpu1)]
    share = [100 * (b - a) / window for a, b in zip(cpu0, cpu1)]
    print(f'{args.count} joint states at {args.rate:g} Hz ({window:.1f} s):')
    print(f'  stomp_planner    {per[0]:6.3f} ms/message  {share[0]:5.1f} % of a core  '
          f'took {took}')
    print(f'  bare subscriber  {per[1]:6.3f} ms/message  {share[1]:5.1f} % of a core  '
          f'took >= {bare_took} (counted by hundreds)   (baseline)')
    print(f'  ratio planner/bare {per[0] / max(per[1], 1e-9):.2f}')
    return 0 if took > 0 and bare_took > 0 else 1


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    raise SystemExit(main())
