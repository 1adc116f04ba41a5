"""Speed and separation monitoring: speed fraction per frame, replan while moving, DDS reaction.

The cell of ``bench_monitor`` (a UR5e sweeping an arc over a table at pi rad/s, a person
beside it). Measured in the same run, each against a baseline:

- **speed fraction per skeleton frame** (target median <= 2 ms): decode the
  ``human/skeleton`` cloud, update the live bodies and compute the speed caps of the remaining
  motion from 30 % (:func:`hacoll_ros.core.execution.ssm.speed_caps`). Baseline: the stop-only
  monitor's check of the same frame (:func:`hacoll_ros.core.execution.monitor.predict`).
- **replan from a moving state** (target p95 <= 60 ms): the supervisor's replan of a blocked
  path: one plan from the join ``lead_time`` ahead of the moving arm around the person (the
  passable distance, the live cost to the rest of S_p), turned onto at the join
  (:func:`~hacoll_ros.core.execution.monitor.continue_moving`) and speed-scaled (caps + retime),
  from 5..25 % of the motion and several seeds, a hand held half way along the path. Baseline:
  the same plans without the person.
- **skeleton frame -> first scaled or stop trajectory over DDS** (target p95 <= 60 ms):
  stomp_planner (``ssm`` true) and mock_ur_controller as processes; empty skeleton frames at
  30 Hz while the arm moves, then, at 30 % of the motion, a person beside the path (the same
  body every frame from then on); from publishing the first frame with the person to the
  first trajectory arriving on the controller topic after it. Baseline: goal -> its plan on
  the controller topic over the same DDS path.

Run: ``python benchmarks/bench_ssm.py [--repeat R] [--runs N] [--no-dds]``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
import sys
import time

import numpy as np

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import HacollError
from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions, LiveHumans
from hacoll_ros.core.execution.monitor import (continue_moving, LiveConstraint, MonitorOptions,
                                               predict, state_at)
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.execution.ssm import retime, speed_caps, SsmOptions
from hacoll_ros.ros.conversions import cloud_to_skeletons, skeletons_to_cloud

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))
sys.path.insert(0, str(REPO / 'benchmarks'))
from bench_monitor import (_person, _stats, DdsCell, GOAL, report_dds,  # noqa: E402
                           run_benchmark, START)
from support.people import standing_person  # noqa: E402


def bench_core(scene: Scene, repeat: int) -> None:
    """Speed fraction per frame and replan from a moving state, with their baselines."""
    robot = RobotModel.from_scene(scene)
    planner = Planner(robot, scene.obstacles, PlannerOptions(rrt_guesses=0))
    vmax, amax = planner.timing.limits(robot.dof)
    limits = (vmax, amax, robot.limits.lower, robot.limits.upper)
    ssm = SsmOptions()
    planner = planner.with_timing(dataclasses.replace(
        planner.timing, max_acceleration=tuple((ssm.headroom * amax).tolist())))
    cost = CostMap(scene.grid, np.full(scene.grid.shape, 0.9))
    traj = planner.plan(START, GOAL, cost_map=cost, rng=0).trajectory
    feet, target = _person(robot, traj)
    humans = LiveHumans(LiveHumanOptions(prediction_horizon=1.1))
    frames = [skeletons_to_cloud({1: standing_person(feet, target, target, r)}, 'world',
                                 int(1e9 * (1 + k / 30)))
              for k, r in enumerate(np.linspace(0.0, 0.8, repeat))]
    t_from = 0.3 * traj.duration
    caps_ms, base_ms = [], []
    for k, msg in enumerate(frames):
        t0 = time.perf_counter()
        humans.update(cloud_to_skeletons(msg), 1 + k / 30, time.perf_counter())
        speed_caps(traj, t_from, robot, humans.capsules(), amax, ssm)
        caps_ms.append(1e3 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        humans.update(cloud_to_skeletons(msg), 1 + k / 30 + 1e-3, time.perf_counter())
        predict(traj, t_from, robot, humans.capsules())
        base_ms.append(1e3 * (time.perf_counter() - t0))
    med = float(np.median(caps_ms))
    print('speed fraction per skeleton frame (decode + live bodies + speed caps ahead):')
    print(f'  speed caps       {_stats(caps_ms)}')
    print(f'  stop-only check  {_stats(base_ms)}   (baseline: predict over the same motion)')
    print(f'  ratio caps/check (median) {med / np.median(base_ms):.2f}; target median <= 2 ms: '
          f'{"met" if med <= 2.0 else "NOT met"}')
    # the hand held beside the path; the replan from the moving join
    still = LiveHumans(LiveHumanOptions(prediction_horizon=1.1))
    # half way (at 0.6 the passable distance with the speed-up of a still hand covers the goal)
    feet, target = _person(robot, traj, 0.5)
    still.update({1: standing_person(feet, target, target, 1.0)}, 0.0, 0.0)
    caps = still.capsules()
    monitor = MonitorOptions()
    con = LiveConstraint(robot, ssm.planning_capsules(caps), dataclasses.replace(
        monitor, retreat=True, cost_margin=ssm.cost_margin(caps, monitor.cost_margin, vmax,
                                                           amax)))
    replan, plain, turned, planned = [], [], 0, 0
    for frac in (0.05, 0.15, 0.25):
        t_send = frac * traj.duration
        t_join = t_send + monitor.lead_time
        q_join = state_at(traj, t_join)[0]
        for seed in range(max(2, repeat // 15)):
            t0 = time.perf_counter()
            res = planner.plan(q_join, GOAL, cost_map=cost, rng=seed, constraint=con)
            ok = False
            planned += res.success
            if res.success:
                try:
                    turn = continue_moving(traj, t_send, t_join, res.trajectory, *limits)
                except HacollError:
                    turn = None
                if turn is not None and con.check(turn).safe:
                    sc = speed_caps(turn, 0.0, robot, caps, amax, ssm)
                    ok = retime(turn, 0.0, 1.0, sc, *limits) is not None
            replan.append(1e3 * (time.perf_counter() - t0))
            turned += ok
            t0 = time.perf_counter()
            planner.plan(q_join, GOAL, cost_map=cost, rng=seed)
            plain.append(1e3 * (time.perf_counter() - t0))
    p95 = float(np.percentile(replan, 95))
    print('replan from a moving state (plan from the join, turn onto it, speed-scale it):')
    print(f'  live replan      {_stats(replan)}   ({planned} of {len(replan)} planned, {turned} '
          'turned and scaled)')
    print(f'  map alone        {_stats(plain)}   (baseline: the same plans without the person)')
    verdict = ('met' if p95 <= 60.0 else 'NOT met') if planned == len(replan) else \
        'not measured: a replan failed'
    print(f'  ratio live/map (p95) {p95 / np.percentile(plain, 95):.2f}; target p95 <= 60 ms: '
          f'{verdict}')


def bench_dds(scene_path: Path, runs: int) -> None:
    """Measure a person appearing beside the moving arm -> the first reaction, over DDS."""
    cell = DdsCell(scene_path, {'ssm': True}, 'bench_ssm')
    robot, got, spin, skel_pub = cell.robot, cell.got, cell.spin, cell.skel_pub

    def frame(bodies):
        skel_pub.publish(skeletons_to_cloud(bodies, 'world', int(1e9 * time.time())))

    def spin_empty(cond, timeout):
        """Spin with empty frames at 30 Hz (a tracker that sees nobody; silence: unknown)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and not cond():
            frame({})
            spin(cond, 1 / 30)
        return cond()

    from hacoll_ros.core.planning.timing import time_parameterize
    arc = time_parameterize(np.linspace(START, GOAL, 30), None, robot.joint_names)
    feet, target = _person(robot, arc, 0.6)
    e2e, plan = [], []
    try:
        assert cell.ready(), 'nodes did not start'
        for _ in range(60):
            frame({})
            spin(lambda: False, 1 / 30)
        goals = [GOAL, START]
        for run in range(runs):
            goal = goals[run % 2]
            # beside the arc on both legs (mirrored in x it stood behind the robot: the return
            # legs never reacted); appearing this close, a goal fails appeared_within_sp
            person = standing_person(feet, target, target, 0.75)
            start_pan = float(got['q'][0])
            n_traj, n_status = len(got['traj']), len(got['status'])
            t_goal = time.perf_counter()
            cell.send_goal(goal)
            if not spin_empty(lambda: len(got['traj']) > n_traj, 30.0):
                print(f'  run {run}: no trajectory: {got["status"][n_status:]}')
                continue
            plan.append(1e3 * (got['traj'][n_traj] - t_goal))
            t_first = None
            while True:
                frac = (got['q'][0] - start_pan) / (goal[0] - start_pan)
                if frac >= 0.3 and t_first is None:
                    t_first, n_before = time.perf_counter(), len(got['traj'])
                frame({1: person} if t_first is not None else {})
                spin(lambda: False, 1 / 30)
                done = [s for s in got['status'][n_status:]
                        if s['state'] in ('succeeded', 'failed', 'canceled')]
                if done:
                    break
            final = done[0]
            later = [t for t in got['traj'][n_before:]] if t_first is not None else []
            if later:
                e2e.append(1e3 * (later[0] - t_first))
                print(f'  run {run}: {final["state"]} {final.get("failure") or ""}, first '
                      f'reaction {e2e[-1]:.1f} ms, least fraction {final.get("least_fraction")}, '
                      f'halts {final.get("halts")}')
            else:
                print(f'  run {run}: {final["state"]}, no reaction to the person')
            for _ in range(30):
                frame({})
                spin(lambda: False, 1 / 30)
    finally:
        cell.close()
    if e2e:
        report_dds('skeleton frame -> first scaled or stop trajectory over DDS:', 'reaction',
                   e2e, plan, 60.0)


def main() -> int:
    """Run the benchmark and print the tables."""
    return run_benchmark(__doc__, bench_core, bench_dds, runs=8)


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    raise SystemExit(main())
