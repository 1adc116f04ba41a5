"""STOMP's trajcost against OMPL's optimizing planners (RRT*, BIT*) in the same cost map.

Every planner gets the same problem - the scene's ``a_to_b`` task in the occ_sdf cost map (eq. 7)
with the static obstacles as hard constraints - and every result is timed the same way
(``time_parameterize``) and scored by trajcost (eq. 9, 30 waypoints evenly spaced in time) in
that map:

* STOMP: ``Planner.plan(method='occ_sdf')`` (straight line + RRT initial guesses, batched STOMP),
  with the configured options and once more with ``--long-iterations`` (default 100).
* OMPL RRT* / BIT*: ``plan_optimizing`` with ``CostMapObjective`` (an ``ob.OptimizationObjective``
  subclass whose ``motionCost`` integrates a state cost along each motion, plus
  ``--length-weight`` times the joint-space length), run for the whole time budget, then
  resampled to 30 waypoints. Two state costs: ``integral`` - eq. (8) itself (the literal "same
  cost map"; its integral grows with length everywhere because an empty voxel costs > 0, so the
  straight line tends to win), and ``hinge`` - eq. (8) above its start/goal value, clipped at 0
  (free-space detours cost only their length: closer to trajcost, a sum over 30 instants).

Printed: per planner the mean and spread of trajcost and planning time, then the ratios of
STOMP to each OMPL planner (trajcost and time). Targets: lower trajcost than the OMPL
optimizers while using <= 1/10 of their time.

OMPL runs are seeded (``ompl.util.RNG.setSeed`` before each), but they run to their time
budget, so how far they get - and their result - depends on machine speed and load.

Run: ``python benchmarks/bench_stomp_vs_ompl.py [--map MAP.npz] [--seeds 5] [--budget 1.0]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

from hacoll_ros.core.metrics import trajcost
from hacoll_ros.core.planner import Planner
from hacoll_ros.core.rrt_baseline import RrtOptions, plan_optimizing
from hacoll_ros.core.scene import default_config_dir
from hacoll_ros.core.timing import time_parameterize

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_plan import load_task  # noqa: E402 - sibling benchmark script


def main() -> None:
    """Run the comparison and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--map', default=None, help='MAP.npz (default: synthetic counts)')
    parser.add_argument('--seeds', type=int, default=5, help='runs per planner')
    parser.add_argument('--budget', type=float, default=1.0,
                        help='OMPL planning time per run, s (default 1.0)')
    parser.add_argument('--planners', default='RRTstar,BITstar')
    parser.add_argument('--objective', default='integral,hinge',
                        help='OMPL objectives to run (comma list): integral = path integral '
                             'of eq. (8); hinge = of eq. (8) above its start/goal value')
    parser.add_argument('--length-weight', type=float, default=0.1,
                        help='OMPL objective weight on joint-space path length (per rad)')
    parser.add_argument('--long-iterations', type=int, default=100,
                        help='STOMP iteration limit of the second (longer) STOMP row')
    parser.add_argument('--config', default=str(default_config_dir() / 'planner.yaml'))
    args = parser.parse_args()

    scene, H, source, layers, options, planner = load_task(args.map, args.config)
    robot = planner.robot
    task = scene.tasks['a_to_b']
    plan_map, metric_map = planner.select_maps(layers, 'occ_sdf')
    planner.prepare(layers, 'occ_sdf')
    term = planner._map_term(plan_map)
    print(f'map: {source}; task a_to_b; OMPL budget {args.budget} s per run, objective + '
          f'{args.length_weight} x length')

    raw = lambda q: term.point_costs(q)[0].sum(axis=1)  # noqa: E731 - eq. (8) per config
    floor = min(float(raw(task.start[None])[0]), float(raw(task.goal[None])[0]))
    objectives = {
        # the path integral of eq. (8) itself: "the same cost map as the objective"
        'integral': raw,
        # eq. (8) above its value at the (free-space) start/goal, clipped at 0: free-space
        # detours cost only their length, closer to trajcost (a sum over 30 instants)
        'hinge': lambda q: np.maximum(raw(q) - floor, 0.0),
    }

    rows = {}
    res = [planner.plan(task.start, task.goal, method='occ_sdf', cost_map=layers, rng=s)
           for s in range(args.seeds)]
    rows['STOMP occ_sdf'] = (np.array([r.trajcost for r in res]),
                             np.array([r.plan_time for r in res]))
    # the same with a longer iteration budget (still far below 1/10 of the OMPL budget)
    long_opts = dataclasses.replace(options, stomp=dataclasses.replace(
        options.stomp, max_iterations=args.long_iterations, min_iterations=30,
        convergence_patience=15))
    long_planner = Planner.from_scene(scene, long_opts, robot=robot)
    long_planner.prepare(layers, 'occ_sdf')
    res = [long_planner.plan(task.start, task.goal, method='occ_sdf', cost_map=layers, rng=s)
           for s in range(args.seeds)]
    rows[f'STOMP occ_sdf {args.long_iterations}it'] = (
        np.array([r.trajcost for r in res]), np.array([r.plan_time for r in res]))
    runs = [(p, o) for o in args.objective.split(',') for p in args.planners.split(',')]
    for name_, objective in runs:
        name = f'{name_} {objective}'
        costs, times = [], []
        for s in range(args.seeds):
            t0 = time.perf_counter()
            out = plan_optimizing(robot, scene.obstacles, task.start, task.goal,
                                  objectives[objective], name_,
                                  RrtOptions(time_limit=args.budget,
                                             num_waypoints=options.num_waypoints),
                                  seed=s, length_weight=args.length_weight)
            dt = time.perf_counter() - t0
            if not out.success:
                print(f'{name} seed {s}: {out.reason}')
                continue
            traj = time_parameterize(out.waypoints, options.timing)
            costs.append(trajcost(traj, robot, metric_map))
            times.append(dt)
        rows[name] = (np.array(costs), np.array(times))
    for name, (c, t) in rows.items():
        if len(c) == 0:
            print(f'{name:22s} no result')
            continue
        print(f'{name:22s} trajcost {c.mean():8.2f} +- {c.std():6.2f} (min {c.min():.2f}) | '
              f'time {np.median(t) * 1e3:8.1f} ms median')
    for stomp_name in [n for n in rows if n.startswith('STOMP')]:
        sc, st = rows[stomp_name]
        for name, (c, t) in rows.items():
            if name.startswith('STOMP') or len(c) == 0:
                continue
            cost_ratio = sc.mean() / c.mean()
            time_ratio = np.median(st) / np.median(t)
            ok = cost_ratio < 1.0 and time_ratio <= 0.1
            print(f'{stomp_name} / {name}: trajcost x{cost_ratio:.3f}, time '
                  f'x{time_ratio:.4f} ({"meets" if ok else "misses"} lower cost at <= 1/10 '
                  'time)')


if __name__ == '__main__':
    main()
