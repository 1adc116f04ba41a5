"""Human-aware timing from the map: its compute cost against the unconstrained timing.

For every task of the scene (``scene.tasks``) and every method (rrt, occ, occ_sdf) the planner
(``config/planner.yaml`` options) plans ``--seeds`` times; each plan's W waypoints are then
timed twice within the same limits (``Planner.timing``), in the same run:

* ``plain`` - ``time_parameterize`` as the planner times today (map_timing off);
* ``map`` - the same with the map's speed bound (``Planner.speed_bound`` with
  ``map_timing`` enabled: FK of the sample spheres at every TOPP-RA gridpoint, the distance
  field of H > 0, the ISO/TS 15066 bound, and the check of the result's points).

Printed per task and method: compute time (median, ms) of both and their ratio, the durations
and their ratio, the share of points at the floor. No wall-clock assertion.

Run: ``python benchmarks/bench_map_timing.py [--map MAP.npz] [--seeds 5]``.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import numpy as np

from hacoll_ros.core.planning.planner import Planner
from hacoll_ros.core.planning.timing import time_parameterize

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_plan import load_task, task_arguments  # noqa: E402 - sibling benchmark script


def _timed(fn, repeat: int = 3):
    best, out = float('inf'), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def main() -> None:
    """Run the benchmark and print the table."""
    args = task_arguments(__doc__, 5, 'plans per task and method')
    scene, H, source, layers, options, planner = load_task(args.map, args.config)
    robot = planner.robot
    mt = dataclasses.replace(options.map_timing, enabled=True)
    bounded = Planner(robot, scene.obstacles, dataclasses.replace(options, map_timing=mt))
    print(f'map: {source}; robot {robot.name}; map_timing v_h {mt.human_speed} m/s, T_r '
          f'{mt.reaction_time} s, C {mt.separation_distance} m, floor '
          f'{mt.min_speed_fraction} (rest distance {mt.rest_distance:.3f} m)')
    time_parameterize(np.stack([robot.limits.lower * 0, robot.limits.lower * 0 + 0.1]),
                      planner.timing)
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
                plain, t_plain = _timed(lambda: time_parameterize(
                    wp, planner.timing, robot.joint_names))
                bound = bounded.speed_bound(method, layers)
                timed, t_map = _timed(lambda: time_parameterize(
                    wp, bounded.timing, robot.joint_names, bound))
                if bound is None:
                    floor = 0.0
                else:
                    d, *_ = bound.terms(timed.positions, timed.velocities)
                    floor = float(np.mean(d[1:-1] <= mt.rest_distance))
                rows.append((t_plain, t_map, plain.duration, timed.duration, floor))
            if not rows:
                continue
            r = np.array(rows)
            print(f'{name:8s} {method:8s} compute ms: plain {np.median(r[:, 0]) * 1e3:.1f}, '
                  f'map {np.median(r[:, 1]) * 1e3:.1f} (x{np.median(r[:, 1] / r[:, 0]):.2f}) | '
                  f'duration s: plain {r[:, 2].mean():.3f}, map {r[:, 3].mean():.3f} '
                  f'(x{np.mean(r[:, 3] / r[:, 2]):.2f}) | points nearer than the rest '
                  f'distance {100 * r[:, 4].mean():.0f} %')


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    main()
