"""Time parameterization against TOPP-RA: durations and compute time on the bundled tasks.

For every task of the scene (``scene.tasks``) and every method (rrt, occ, occ_sdf) the planner
(``config/planner.yaml`` options, limits capped at the robot model's) plans ``--seeds`` times;
each plan's W waypoints are then timed three ways within the same limits
(``Planner.timing``):

* ``TOPP-RA`` - the reference: the ``toppra`` library's time-optimal profile on the same
  spline path and gridpoints (``hacoll_ros.core.planning.timing.ToppraProblem`` with
  ``backend='toppra'``), the ideal duration, without the points the controller needs;
* ``toppra`` - ``time_parameterize`` (the default method): that profile sampled into points
  whose quintic interpolation (what the JointTrajectoryController executes) holds the limits;
* ``spline_scaling`` - the earlier method (clamped cubic stretched by its worst segments).

Printed per task and method: the duration ratios to TOPP-RA (mean and max), compute times
(median, ms), point counts, and the JointTrajectoryController check
(``check_jtc_trajectory`` with the model's limits) of every result. Target: every ``toppra``
duration within 1.05x of TOPP-RA. Also printed, in the same run: the planner's own TOPP-RA
solve (:mod:`hacoll_ros.core.planning.topp_box`, numpy, the default backend) on the same
path: its median compute time, its speed-up over the library (the baseline) and its
optimum's ratio to the library's.

Run: ``python benchmarks/bench_timing.py [--map MAP.npz] [--seeds 5]``.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import numpy as np

from hacoll_ros.core.planning.timing import ToppraProblem, time_parameterize
from hacoll_ros.ros.trajectory_conversions import check_jtc_trajectory, joint_trajectory_msg

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_plan import load_task, task_arguments  # noqa: E402 - sibling benchmark script


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    """Run the benchmark and print the table."""
    args = task_arguments(__doc__, 5, 'plans per task and method')

    scene, H, source, layers, options, planner = load_task(args.map, args.config)
    robot = planner.robot
    new = dataclasses.replace(planner.timing, method='toppra')
    old = dataclasses.replace(planner.timing, method='spline_scaling')
    vmax, amax = new.limits(robot.dof)
    print(f'map: {source}; robot {robot.name}; limits v {np.round(vmax, 3).tolist()} rad/s, '
          f'a {np.round(amax, 3).tolist()} rad/s^2; toppra num_points {new.num_points}, '
          f'grid_points {new.grid_points}, retime_passes {new.retime_passes}')
    time_parameterize(np.stack([robot.limits.lower * 0, robot.limits.lower * 0 + 0.1]), new)
    worst = 0.0
    problems = 0
    for name, task in scene.tasks.items():
        for method in ('rrt', 'occ', 'occ_sdf'):
            rows = []
            for seed in range(args.seeds):
                res = planner.plan(task.start, task.goal, method=method, cost_map=layers,
                                   rng=seed)
                if not res.success:
                    print(f'  {name} {method} seed {seed}: {res.reason}')
                    continue
                wp = res.waypoints
                (ref, _), t_ref = _timed(lambda: ToppraProblem(
                    wp, vmax, amax, new.grid_points, backend='toppra').solve())
                (own, _), t_own = _timed(lambda: ToppraProblem(
                    wp, vmax, amax, new.grid_points).solve())
                tn, t_new = _timed(lambda: time_parameterize(wp, new, robot.joint_names))
                to, t_old = _timed(lambda: time_parameterize(wp, old, robot.joint_names))
                for traj in (tn, to):
                    problems += len(check_jtc_trajectory(
                        joint_trajectory_msg(traj, robot.joint_names), robot.joint_names,
                        max_velocity=vmax, max_acceleration=amax, limits=robot.limits))
                rows.append((tn.duration / ref.duration, to.duration / ref.duration,
                             t_ref, t_new, t_old, len(tn.times), len(to.times),
                             ref.duration, own.duration / ref.duration, t_own))
            if not rows:
                continue
            r = np.array(rows)
            worst = max(worst, float(r[:, 0].max()))
            print(f'{name:8s} {method:8s} TOPP-RA {r[:, 7].mean():.3f} s | toppra / TOPP-RA '
                  f'{r[:, 0].mean():.3f} (max {r[:, 0].max():.3f}) | spline_scaling / '
                  f'TOPP-RA {r[:, 1].mean():.3f} (max {r[:, 1].max():.3f}) | compute ms: '
                  f'TOPP-RA {np.median(r[:, 2]) * 1e3:.1f}, toppra '
                  f'{np.median(r[:, 3]) * 1e3:.1f}, spline_scaling '
                  f'{np.median(r[:, 4]) * 1e3:.1f} | points {int(r[:, 5].min())}-'
                  f'{int(r[:, 5].max())} (spline_scaling {int(r[:, 6].max())}) | numpy '
                  f'TOPP-RA solve {np.median(r[:, 9]) * 1e3:.2f} ms, '
                  f'{np.median(r[:, 2] / r[:, 9]):.1f}x faster than the library, its optimum / '
                  f'the library\'s '
                  f'{r[:, 8].min():.4f}-{r[:, 8].max():.4f}')
    verdict = 'meets' if worst <= 1.05 else 'misses'
    print(f'target every toppra duration <= 1.05x TOPP-RA: worst {worst:.3f} ({verdict}); '
          f'JointTrajectoryController problems: {problems}')


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    main()
