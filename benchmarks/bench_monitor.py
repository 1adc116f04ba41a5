"""Execution monitoring: check per skeleton frame, replan, and intrusion -> controller over DDS.

A UR5e sweeps an arc over a table (shoulder pan -1.4 -> 1.0 rad); a person beside the arc
reaches with the right hand to where the motion will be at 70 %. Measured in the same run:

- **check** (target <= 2 ms): one skeleton frame through the monitor: decode the
  ``human/skeleton`` cloud, update the live bodies (speed, capsules) and predict the
  separation over the remaining motion from 30 %. Baseline: the planner's dense static
  collision check of the same remaining motion (``Planner.trajectory_valid``).
- **replan** (target p95 <= 60 ms): the supervisor's replan around the reaching person (the
  live constraint: its margin field, STOMP, the exact final check): a plan from where the
  stop comes to rest (a brake from the join), turned onto at the join without a stop when a
  blend fits (:func:`continue_moving`), else spliced onto the stop; for intrusions at
  5..20 % and several seeds. Baseline: the same plans without the person (the historical map
  alone).
- **end to end over DDS** (target p95 <= 100 ms): stomp_planner (monitor) and
  mock_ur_controller as processes; the arm moves, the person reaches in; from publishing the
  skeleton message that the planner's event names (``trigger_stamp``) to the stop trajectory
  (sent at once; a replan then continues it) arriving on the controller topic. Baseline:
  from publishing a goal to its trajectory arriving (a full plan over the same DDS path).

Run: ``python benchmarks/bench_monitor.py [--repeat R] [--runs N] [--no-dds]``.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import random
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
import yaml

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions, LiveHumans
from hacoll_ros.core.errors import HacollError
from hacoll_ros.core.execution.monitor import (continue_moving, LiveConstraint, predict, splice,
                                               stop_trajectory)
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.timing import time_parameterize
from hacoll_ros.ros.conversions import cloud_to_skeletons, skeletons_to_cloud

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))
from support.people import standing_person  # noqa: E402

START = np.array([-1.4, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.0, -1.2, 1.5, -1.87, -1.5708, 0.0])


def _scene(tmp: Path) -> Path:
    path = tmp / 'scene.yaml'
    path.write_text(yaml.safe_dump({'scene': {
        'frame': 'world', 'grid': {'origin': [-0.6, -0.6, -0.2], 'upper': [1.0, 1.4, 1.0],
                                   'resolution': 0.1},
        'robot': {'model': 'ur5e', 'tf_prefix': ''},
        'obstacles': [{'type': 'box', 'name': 'table', 'center': [0.25, 0.25, -0.03],
                       'size': [1.3, 1.5, 0.06]}]}}))
    return path


def _stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f'median {np.median(a):7.2f} ms  p95 {np.percentile(a, 95):7.2f} ms  (n={a.size})'


def _person(robot, traj, at: float = 0.7):
    target = robot.ee_position(traj.sample(np.array([at * traj.duration]))[0][0])
    out = target[:2] / np.linalg.norm(target[:2])
    return np.r_[target[:2] + 0.75 * out, -0.75], target


def bench_core(scene: Scene, repeat: int) -> None:
    """Check per frame and replan, with their baselines."""
    robot = RobotModel.from_scene(scene)
    planner = Planner(robot, scene.obstacles, PlannerOptions(rrt_guesses=0))
    cost = CostMap(scene.grid, np.full(scene.grid.shape, 0.9))
    traj = planner.plan(START, GOAL, cost_map=cost, rng=0).trajectory
    feet, target = _person(robot, traj)
    humans = LiveHumans(LiveHumanOptions())
    frames = [skeletons_to_cloud({1: standing_person(feet, target, target, r)}, 'world',
                                 int(1e9 * (1 + k / 30)))
              for k, r in enumerate(np.linspace(0.0, 1.0, repeat))]
    t_from = 0.3 * traj.duration
    check, base = [], []
    for k, msg in enumerate(frames):
        t0 = time.perf_counter()
        humans.update(cloud_to_skeletons(msg), 1 + k / 30, time.perf_counter())
        predict(traj, t_from, robot, humans.capsules())
        check.append(1e3 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        planner.trajectory_valid(traj)
        base.append(1e3 * (time.perf_counter() - t0))
    print('monitor check per skeleton frame (decode + live bodies + remaining motion):')
    print(f'  live check       {_stats(check)}')
    print(f'  static check     {_stats(base)}   (baseline: dense obstacle check)')
    print(f'  ratio live/static (median) {np.median(check) / np.median(base):.2f}; target '
          f'<= 2 ms: {"met" if np.median(check) <= 2.0 else "NOT met"} (median)')
    still = LiveHumans(LiveHumanOptions())          # the hand held in the path (speed 0)
    feet, target = _person(robot, traj, 0.6)
    still.update({1: standing_person(feet, target, target, 1.0)}, 0.0, 0.0)
    caps = still.capsules()
    vmax, amax = planner.timing.limits(robot.dof)
    limits = (vmax, amax, robot.limits.lower, robot.limits.upper)
    replan, plain, moving = [], [], 0
    for frac in (0.05, 0.1, 0.15, 0.2):
        t_send = frac * traj.duration
        stop = stop_trajectory(traj, t_send, t_send + 0.1, *limits)
        q_rest = stop.positions[-1]
        for seed in range(max(2, repeat // 10)):
            con = LiveConstraint(robot, caps)
            if not con.config_ok(q_rest[None])[0]:
                continue
            # the supervisor's replan: one plan from where the stop comes to rest, turned
            # onto at the join without a stop when a blend fits, else spliced onto the stop
            t0 = time.perf_counter()
            res = planner.plan(q_rest, GOAL, cost_map=cost, rng=seed, constraint=con)
            new = None
            if res.success:
                try:
                    new = continue_moving(traj, t_send, t_send + 0.1, res.trajectory, *limits)
                except HacollError:
                    new = None
                if new is not None and con.check(new).safe and planner.trajectory_valid(new):
                    moving += 1
                else:
                    new = splice(traj, t_send, t_send + 0.1, res.trajectory, *limits)
                    con.check(new, stop.duration)
            replan.append(1e3 * (time.perf_counter() - t0))
            if new is None:
                print(f'  (replan from {frac:.0%} seed {seed} failed: {res.reason})')
            t0 = time.perf_counter()
            planner.plan(q_rest, GOAL, cost_map=cost, rng=seed)
            plain.append(1e3 * (time.perf_counter() - t0))
    print('replan around the reaching person (intrusions at 5..20 %, from where the brake '
          'ends):')
    print(f'  live constraint  {_stats(replan)}   ({moving} of {len(replan)} turned without '
          'a stop)')
    print(f'  map alone        {_stats(plain)}   (baseline: the same plans without the person)')
    p95 = np.percentile(replan, 95)
    print(f'  ratio live/map (p95) {p95 / np.percentile(plain, 95):.2f}; target p95 <= 60 ms: '
          f'{"met" if p95 <= 60.0 else "NOT met"}')


class DdsCell:
    """stomp_planner and mock_ur_controller as processes, and this side's topics."""

    def __init__(self, scene_path: Path, planner_params: dict, name: str) -> None:
        env = dict(os.environ)
        env['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(101, 200))
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID',
                                               'ROS_AUTOMATIC_DISCOVERY_RANGE')})
        import rclpy
        from sensor_msgs.msg import JointState, PointCloud2
        from std_msgs.msg import String
        from trajectory_msgs.msg import JointTrajectory

        from hacoll_ros.ros.qos import COMMAND_QOS, GOAL_QOS, LATCHED_QOS, SENSOR_QOS
        from hacoll_ros.ros.trajectory_conversions import joint_state_vector

        self.rclpy, self.JointState = rclpy, JointState
        params = scene_path.parent / 'params.yaml'
        params.write_text(yaml.safe_dump({
            'stomp_planner': {'ros__parameters': {
                'scene_file': str(scene_path), 'execute': True, 'monitor': True,
                'rrt_guesses': 0, 'joint_state_max_age': 5.0, **planner_params}},
            'mock_ur_controller': {'ros__parameters': {
                'scene_file': str(scene_path), 'initial_positions': START.tolist()}}}))
        self.procs = [subprocess.Popen(
            [sys.executable, '-m', f'hacoll_ros.nodes.{n}', '--ros-args', '--params-file',
             str(params)], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL, start_new_session=True)
            for n in ('stomp_planner', 'mock_ur_controller')]
        rclpy.init()
        self.node = node = rclpy.create_node(name)
        self.scene = Scene.load(scene_path)
        self.robot = robot = RobotModel.from_scene(self.scene)
        self.got = got = {'q': None, 'traj': [], 'status': []}
        node.create_subscription(JointState, '/joint_states', lambda m: got.__setitem__(
            'q', joint_state_vector(m, robot.joint_names)), 10)
        node.create_subscription(JointTrajectory,
                                 '/scaled_joint_trajectory_controller/joint_trajectory',
                                 lambda m: got['traj'].append(time.perf_counter()), COMMAND_QOS)
        node.create_subscription(String, '/stomp_planner/status',
                                 lambda m: got['status'].append(json.loads(m.data)), GOAL_QOS)
        self.map_pub = node.create_publisher(PointCloud2, '/human/costmap_grid', LATCHED_QOS)
        self.skel_pub = node.create_publisher(PointCloud2, '/human/skeleton', SENSOR_QOS)
        self.goal_pub = node.create_publisher(JointState, '/stomp_planner/goal_joints',
                                              GOAL_QOS)

    def spin(self, cond, timeout: float) -> bool:
        """Spin until ``cond()`` or ``timeout`` s; return ``cond()``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and not cond():
            self.rclpy.spin_once(self.node, timeout_sec=0.005)
        return cond()

    def ready(self) -> bool:
        """Wait (60 s) for the nodes and publish a flat cost map."""
        from hacoll_ros.ros.costmap_msg import costmap_to_grid_cloud
        ok = self.spin(lambda: self.got['q'] is not None
                       and self.goal_pub.get_subscription_count() > 0
                       and self.skel_pub.get_subscription_count() > 0, 60.0)
        self.map_pub.publish(costmap_to_grid_cloud(CostMap(
            self.scene.grid, np.full(self.scene.grid.shape, 0.9))))
        return ok

    def send_goal(self, goal) -> None:
        """Publish a joint goal."""
        self.goal_pub.publish(self.JointState(name=list(self.robot.joint_names),
                                              position=[float(v) for v in goal]))

    def close(self) -> None:
        """Stop this side and the processes."""
        self.node.destroy_node()
        self.rclpy.try_shutdown()
        for p in self.procs:
            p.send_signal(signal.SIGINT)
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def bench_dds(scene_path: Path, runs: int) -> None:
    """Intrusion skeleton -> replacement/stop on the controller topic, over DDS."""
    cell = DdsCell(scene_path, {'max_velocity': 1.0, 'ssm': False}, 'bench_monitor')
    robot, got, spin = cell.robot, cell.got, cell.spin
    skel_pub = cell.skel_pub
    timing = time_parameterize(np.linspace(START, GOAL, 30), None, robot.joint_names)
    feet, target = _person(robot, timing)
    sent = {}
    e2e, plan = [], []
    try:
        assert cell.ready(), 'nodes did not start'
        spin(lambda: False, 1.0)
        goals = [GOAL, START]
        for run in range(runs):
            goal = goals[run % 2]
            t_pers = feet if run % 2 == 0 else np.r_[-feet[0], feet[1], feet[2]]
            start_pan = float(got['q'][0])
            n_traj = len(got['traj'])
            n_status = len(got['status'])
            if abs(goal[0] - start_pan) < 0.5:
                print(f'  run {run}: the arm is already at the goal')
                continue
            for _ in range(3):          # a goal sent right after discovery can be lost
                t_goal = time.perf_counter()
                cell.send_goal(goal)
                if spin(lambda: len(got['status']) > n_status, 5.0):
                    break
            if not spin(lambda: len(got['traj']) > n_traj, 30.0):
                print(f'  run {run}: no trajectory: {got["status"][n_status:]}')
                continue
            plan.append(1e3 * (got['traj'][n_traj] - t_goal))
            tgt = target if run % 2 == 0 else np.r_[-target[0], target[1], target[2]]
            reach, k = 0.0, 0
            while True:
                frac = (got['q'][0] - start_pan) / (goal[0] - start_pan)
                if frac >= 0.3:
                    reach = min(1.0, reach + 1.0 / 15)      # 0.5 s to reach in
                stamp = int(1e9 * time.time())
                msg = skeletons_to_cloud({1: standing_person(t_pers, tgt, tgt, reach)},
                                         'world', stamp)
                sent[(stamp // 10 ** 9, stamp % 10 ** 9)] = time.perf_counter()
                skel_pub.publish(msg)
                k += 1
                spin(lambda: False, 1 / 30)
                done = [s for s in got['status'][n_status:]
                        if s['state'] in ('succeeded', 'failed', 'canceled')]
                if done or k > 30 * 60:
                    break
            events = [s for s in got['status'][n_status:]
                      if s['state'] in ('replanned', 'paused') and s.get('trigger_stamp')]
            if events:
                ts = events[0]['trigger_stamp']
                t_pub = sent.get((ts['sec'], ts['nanosec']))
                later = [t for t in got['traj'][n_traj + 1:] if t_pub is not None and t > t_pub]
                if later:
                    e2e.append(1e3 * (later[0] - t_pub))
                print(f'  run {run}: {events[0]["state"]}, '
                      f'{e2e[-1] if later else float("nan"):.1f} ms')
            else:
                print(f'  run {run}: no intrusion event')
            # the person withdraws and leaves
            spin(lambda: False, 1.0)
    finally:
        cell.close()
    if e2e:
        report_dds('end to end over DDS (intrusion skeleton -> replacement/stop trajectory):',
                   'intrusion', e2e, plan, 100.0)


def report_dds(title: str, label: str, e2e: list, plan: list, target_ms: float) -> None:
    """Print a DDS reaction's times (ms) against the goal -> plan baseline and its p95 target."""
    print(title)
    print(f'  {label:<16} {_stats(e2e)}')
    print(f'  goal -> plan     {_stats(plan)}   (baseline: a full plan over DDS)')
    p95 = float(np.percentile(e2e, 95))
    print(f'  ratio {label}/plan (p95) {p95 / np.percentile(plan, 95):.2f}; target p95 '
          f'<= {target_ms:g} ms: {"met" if p95 <= target_ms else "NOT met"}')


def run_benchmark(doc: str, core, dds, runs: int) -> int:
    """The command line of a monitoring benchmark: ``core(scene, repeat)``, ``dds(path, runs)``."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=60, help='frames / replans')
    parser.add_argument('--runs', type=int, default=runs, help='DDS runs')
    parser.add_argument('--no-dds', action='store_true', help='skip the DDS part')
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        scene_path = _scene(Path(tmp))
        core(Scene.load(scene_path), args.repeat)
        if not args.no_dds:
            dds(scene_path, args.runs)
    return 0


def main() -> int:
    """Run the benchmark and print the tables."""
    return run_benchmark(__doc__, bench_core, bench_dds, runs=6)


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    raise SystemExit(main())
