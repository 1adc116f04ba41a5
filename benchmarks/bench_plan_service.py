"""The ``stomp_planner`` ``~/plan`` round trip over DDS against the in-process plan.

For each mode (``--modes``, default occ_sdf and occ) a real ``stomp_planner`` process (the
bundled scene, ``seed`` 0, ``execute`` false) is started on a private ``ROS_DOMAIN_ID``; this
script's node publishes the task's start on ``joint_states`` and the bundled task's cost map
on ``human/costmap_grid`` (a synthetic person at the scene's work centres, the map
``costmap_publisher`` would send: eq. (7) / (6) with the obstacles, ``history`` described),
then calls ``~/plan`` (nav_msgs/GetPlan) with the ``a_to_b`` goal as a ``tool0`` pose. Printed:

* start-up: process start -> ``~/plan`` ready (configure: scene, robot model, warm-up), and the
  node's ``warm_up_ms``;
* first call after configure (the map prepared on arrival: ``~/stats`` ``costmaps.prepared``);
* warm calls: the median of ``--calls`` further calls with ``seed`` 0 (the same plan each
  time: one draw of the planner's time), then of ``--calls`` calls with the seeds 1..calls
  (``seed`` set between the calls, untimed: the median over plans, what a caller meets);
* a new map (the person moved 10 cm): the time from publishing it until the node reports it
  prepared, then the first call on it;
* the reference measured in the same run: the in-process plan
  (:meth:`hacoll_ros.core.planning.planner.Planner.plan`, the same options, map, pose goal and
  seed, warmed and prepared), one after each warm call (the same load for both), its median and
  each figure's ratio to it; the node's own ``plan_time`` (``~/status``) beside the round trip
  shows the DDS and executor overhead, and the median of round trip - ``plan_time`` per call
  the node's and the transport's share alone.

Targets on the 2-core machine (issue 16, item 3): first call after configure <= 150 ms, warm
median <= 40 ms (judged on both warm medians, each printed), first call after a new map
<= 60 ms. Wall-clock figures, never test asserts.

Run: ``python benchmarks/bench_plan_service.py [--calls 9] [--modes occ_sdf,occ]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np


_GOAL_POSE: list = []


def _args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--calls', type=int, default=9, help='warm calls per mode')
    parser.add_argument('--modes', default='occ_sdf,occ', help='comma-separated: occ, occ_sdf')
    return parser.parse_args()


def _map_cloud(scene, counts, mode: str, stamp_ns: int):
    """Return the grid cloud costmap_publisher would publish for ``counts`` in ``mode``."""
    from hacoll_ros.core.maps.cost_layers import build_cost_layers
    from hacoll_ros.core.maps.layers import PRESETS
    from hacoll_ros.ros.costmap_msg import costmap_to_grid_cloud
    layers = build_cost_layers(counts, scene.grid, scene.obstacles)
    return costmap_to_grid_cloud(layers.preset_map(mode), stamp_ns, ','.join(PRESETS[mode]),
                                 history=(int(counts.sum()), int(np.count_nonzero(counts))))


def _in_process(scene, mode: str, msg):
    """Return plan(start, goal_pose) -> plan time, s: the in-process planner, warm, prepared."""
    from hacoll_ros.core.planning.planner import Planner, PlannerOptions
    from hacoll_ros.ros.costmap_msg import decode_costmap
    import dataclasses
    cost_map = decode_costmap(msg, expected=scene.grid)
    planner = Planner.from_scene(scene, dataclasses.replace(PlannerOptions(), method=mode))
    planner.warm_up()
    planner.prepare(cost_map, mode)

    def plan(start, goal_pose, seed: int = 0) -> float:
        res = planner.plan(start, goal_pose=goal_pose, method=mode, cost_map=cost_map,
                           rng=np.random.default_rng(seed))
        if not res.success:
            raise RuntimeError(f'in-process plan failed: {res.reason}')
        return res.plan_time
    plan(scene.tasks['a_to_b'].start, _GOAL_POSE[0])             # one untimed plan
    return plan


class Client:
    """The benchmark's node: joint states, the map, ~/plan, ~/status and ~/stats."""

    def __init__(self, robot, start):
        import rclpy
        from nav_msgs.srv import GetPlan
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String

        from hacoll_ros.ros.qos import GOAL_QOS, LATCHED_QOS
        from hacoll_ros.ros.trajectory_conversions import joint_state_msg
        from sensor_msgs.msg import JointState
        self.node = rclpy.create_node('bench_plan_service')
        self.stats: dict = {}
        self.status: list = []
        self.map_pub = self.node.create_publisher(PointCloud2, 'human/costmap_grid',
                                                  LATCHED_QOS)
        js_pub = self.node.create_publisher(JointState, 'joint_states', 10)
        self.node.create_timer(0.05, lambda: js_pub.publish(
            joint_state_msg(start, robot.joint_names)))
        self.node.create_subscription(String, 'stomp_planner/stats',
                                      lambda m: self.stats.update(json.loads(m.data)),
                                      LATCHED_QOS)
        self.node.create_subscription(String, 'stomp_planner/status',
                                      lambda m: self.status.append(json.loads(m.data)),
                                      GOAL_QOS)
        self.plan = self.node.create_client(GetPlan, 'stomp_planner/plan')
        from rcl_interfaces.srv import SetParameters
        self._SetParameters = SetParameters
        self.params = self.node.create_client(SetParameters, 'stomp_planner/set_parameters')
        self._GetPlan = GetPlan
        self._rclpy = rclpy

    def spin_until(self, predicate, timeout: float, what: str) -> float:
        """Spin until ``predicate()``; return the seconds waited (RuntimeError on timeout)."""
        t0 = time.perf_counter()
        while not predicate():
            if time.perf_counter() - t0 > timeout:
                raise RuntimeError(f'waited {timeout} s for {what}')
            self._rclpy.spin_once(self.node, timeout_sec=0.005)
        return time.perf_counter() - t0

    def set_seed(self, seed: int) -> None:
        """Set the node's ``seed`` parameter (RuntimeError when it is refused)."""
        from rclpy.parameter import Parameter
        req = self._SetParameters.Request(
            parameters=[Parameter('seed', value=int(seed)).to_parameter_msg()])
        future = self.params.call_async(req)
        self.spin_until(future.done, 10.0, 'the seed parameter set')
        if not all(r.successful for r in future.result().results):
            raise RuntimeError(f'seed {seed} refused: {future.result().results}')

    def prepared(self, msg) -> int:
        """Return the node's ``costmaps.prepared`` once it holds ``msg`` (the map), else 0."""
        maps = self.stats.get('costmaps', {})
        stamp = {'sec': msg.header.stamp.sec, 'nanosec': msg.header.stamp.nanosec}
        return int(maps.get('prepared', 0)) if maps.get('stamp') == stamp else 0

    def call(self, goal_pose, stamp: int) -> tuple[float, dict]:
        """One ~/plan round trip, s, and its final ~/status."""
        from hacoll_ros.ros.trajectory_conversions import matrix_to_pose
        req = self._GetPlan.Request()
        req.goal.header.frame_id = 'world'
        req.goal.header.stamp.sec = stamp
        req.goal.pose = matrix_to_pose(goal_pose)
        t0 = time.perf_counter()
        future = self.plan.call_async(req)
        self.spin_until(future.done, 60.0, 'the ~/plan response')
        dt = time.perf_counter() - t0
        if not future.result().plan.poses:
            raise RuntimeError(f'~/plan returned no path: {self.status[-1:]}')

        def final():
            return [s for s in self.status if s['goal_stamp']['sec'] == stamp
                    and s['state'] in ('succeeded', 'failed', 'canceled')]
        self.spin_until(lambda: bool(final()), 10.0, 'the final ~/status')
        return dt, final()[0]


def _run_mode(client: Client, scene, robot, mode: str, calls: int, task) -> dict:
    from hacoll_ros.sim.synthetic_map import synthetic_counts
    counts = synthetic_counts(scene)
    moved = np.roll(counts, 4, axis=0)      # the person 4 voxels (10 cm) further along x
    goal_pose = robot.ee_pose(task.goal[None])[0]
    _GOAL_POSE[:] = [goal_pose]
    msg = _map_cloud(scene, counts, mode, time.time_ns())
    reference = _in_process(scene, mode, msg)
    env = dict(os.environ)
    cmd = [sys.executable, '-m', 'hacoll_ros.nodes.stomp_planner', '--ros-args',
           '-p', f'mode:={mode}', '-p', 'seed:=0', '-p', 'execute:=false']
    out: dict = {}
    client.stats.clear()                    # not the previous node's latched counters
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.STDOUT, start_new_session=True)
    try:
        client.spin_until(lambda: client.plan.service_is_ready(), 120.0, '~/plan')
        out['startup'] = time.perf_counter() - t0
        client.map_pub.publish(msg)
        client.spin_until(lambda: client.prepared(msg) >= 1, 60.0, 'the first map prepared')
        out['warm_up_ms'] = client.stats.get('warm_up_ms')
        client.status.clear()
        out['first'], st = client.call(goal_pose, 1)
        out['first_plan_time'] = st['plan_time']
        warm, node_times, ref = [], [], []
        for i in range(calls):          # alternating: both under the same load
            dt, st = client.call(goal_pose, 2 + i)
            warm.append(dt)
            node_times.append(st['plan_time'])
            ref.append(reference(task.start, goal_pose))
        out['warm'], out['warm_plan_time'], out['reference'] = warm, node_times, ref
        seeded, seeded_node, seeded_ref = [], [], []
        for seed in range(1, calls + 1):    # a different plan each call, the same in process
            client.set_seed(seed)
            dt, st = client.call(goal_pose, 1000 + seed)
            seeded.append(dt)
            seeded_node.append(st['plan_time'])
            seeded_ref.append(reference(task.start, goal_pose, seed))
        client.set_seed(0)
        out['seeded'], out['seeded_plan_time'], out['seeded_ref'] = (seeded, seeded_node,
                                                                     seeded_ref)
        before = client.prepared(msg)
        new = _map_cloud(scene, moved, mode, time.time_ns())
        client.map_pub.publish(new)
        out['prepare_wait'] = client.spin_until(lambda: client.prepared(new) > before, 60.0,
                                                'the new map prepared')
        out['prepare_ms'] = client.stats['costmaps']['last_prepare_ms']
        out['new_map'], st = client.call(goal_pose, 100)
        out['new_map_plan_time'] = st['plan_time']
        out['map'] = st['map']
    finally:
        proc.send_signal(2)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
    return out


def main() -> None:
    """Run the benchmark and print the figures."""
    args = _args()
    from hacoll_ros.ros.domain import claim_domain_id
    os.environ['ROS_DOMAIN_ID'] = str(claim_domain_id())
    import rclpy

    from hacoll_ros.core.robot.robot_model import RobotModel
    from hacoll_ros.core.maps.scene import Scene
    scene = Scene.load()
    robot = RobotModel.from_scene(scene)
    task = scene.tasks['a_to_b']
    rclpy.init()
    client = Client(robot, task.start)
    print(f'ROS_DOMAIN_ID {os.environ["ROS_DOMAIN_ID"]}; {os.cpu_count()} cores; task a_to_b, '
          f'goal as a tool0 pose, seed 0, {args.calls} warm calls')
    try:
        for mode in args.modes.split(','):
            r = _run_mode(client, scene, robot, mode.strip(), args.calls, task)
            ref = statistics.median(r['reference'])
            warm = statistics.median(r['warm'])
            seeded = statistics.median(r['seeded'])
            seeded_ref = statistics.median(r['seeded_ref'])
            share = statistics.median([a - b for a, b in zip(r['warm'] + r['seeded'],
                                                             r['warm_plan_time']
                                                             + r['seeded_plan_time'])])
            ms = 1e3
            print(f'{mode:8s} start-up {r["startup"]:.2f} s (warm-up {r["warm_up_ms"]:.0f} ms) '
                  f'| first call {r["first"] * ms:.0f} ms (node plan_time '
                  f'{r["first_plan_time"] * ms:.0f}) | warm median {warm * ms:.0f} ms (node '
                  f'{statistics.median(r["warm_plan_time"]) * ms:.0f}, range '
                  f'{min(r["warm"]) * ms:.0f}-{max(r["warm"]) * ms:.0f}) | new map: prepared '
                  f'{r["prepare_wait"] * ms:.0f} ms after publishing (prepare '
                  f'{r["prepare_ms"]:.0f} ms), first call {r["new_map"] * ms:.0f} ms (node '
                  f'{r["new_map_plan_time"] * ms:.0f})')
            print(f'{"":8s} in-process plan median {ref * ms:.0f} ms (range '
                  f'{min(r["reference"]) * ms:.0f}-{max(r["reference"]) * ms:.0f}) | ratios to '
                  f'it: first {r["first"] / ref:.2f}, warm {warm / ref:.2f}, new map '
                  f'{r["new_map"] / ref:.2f} | targets first <= 150 ms '
                  f'({"meets" if r["first"] <= 0.15 else "misses"}), warm <= 40 ms '
                  f'({"meets" if warm <= 0.04 else "misses"}), new map <= 60 ms '
                  f'({"meets" if r["new_map"] <= 0.06 else "misses"}) | map used {r["map"]}')
            print(f'{"":8s} warm over seeds 1-{len(r["seeded"])}: median {seeded * ms:.0f} ms '
                  f'(node {statistics.median(r["seeded_plan_time"]) * ms:.0f}, range '
                  f'{min(r["seeded"]) * ms:.0f}-{max(r["seeded"]) * ms:.0f}; in-process '
                  f'{seeded_ref * ms:.0f}, ratio {seeded / seeded_ref:.2f}; target <= 40 ms '
                  f'{"meets" if seeded <= 0.04 else "misses"}) | round trip - node plan_time, '
                  f'median over every warm call: {share * ms:.1f} ms')
    finally:
        client.node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    main()
