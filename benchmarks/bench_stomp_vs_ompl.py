"""STOMP's trajcost against OMPL's optimizing planners (RRT*, BIT*) in the same cost map.

Every planner gets the same problem - a start/goal pair in an occ_sdf cost map (eq. 7) with the
static obstacles as hard constraints - and every result is timed the same way
(``time_parameterize`` within the planner's limits) and scored by trajcost (eq. 9, 30 waypoints
evenly spaced in time) in that map:

* STOMP: ``Planner.plan(method='occ_sdf')`` (multi-start: the straight line, smooth detours of
  it and - where the line is blocked - RRT paths, batched STOMP with early abandoning; the
  winning start is counted per row), with the configured options and once more with
  ``--long-iterations`` (default 100; 0 skips that row).
* OMPL RRT* / BIT*: ``plan_optimizing`` with ``CostMapObjective`` (an ``ob.OptimizationObjective``
  subclass whose ``motionCost`` integrates a state cost along each motion, plus
  ``--length-weight`` times the joint-space length), run for the whole time budget, then
  resampled to 30 waypoints. Two state costs: ``hinge`` (default) - eq. (8) above its
  start/goal value, clipped at 0 (free-space detours cost only their length: closer to trajcost,
  a sum over 30 instants) - and ``integral`` - eq. (8) itself (the literal "same cost map"; its
  integral grows with length everywhere because an empty voxel costs > 0, so the straight line
  tends to win).

Problems: the scene's ``a_to_b`` task in ``--map`` (a MAP.npz from ``hacoll build-map``; default
the synthetic person of ``hacoll_ros.sim.synthetic_map``), then ``--unseen`` problems the
planner was not tuned on: seeded start/goal pairs (the task's arm posture perturbed, the pan
angles anywhere, so the region lies elsewhere around the robot) with a synthetic person's
region (a Gaussian blob of counts) placed on a random point of that pair's straight line
(``--unseen-seed``).

Printed per problem: per planner the mean and spread of trajcost, trajlen, execution time and
the median planning time, then the ratios of STOMP to each OMPL planner in the same run -
trajcost (mean over mean) and time (median over median) - against the target of issue 10 §2:
lower trajcost than the OMPL optimizers at <= 1/10 of their time.

OMPL runs are seeded (``ompl.util.RNG.setSeed`` before each), but they run to their time
budget, so how far they get - and their result - depends on machine speed and load.

Run: ``python benchmarks/bench_stomp_vs_ompl.py [--map MAP.npz] [--seeds 5] [--budget 1.0]
[--unseen 2]``.
"""

from __future__ import annotations

import argparse
from collections import Counter
import dataclasses
from dataclasses import dataclass
import os
import sys
import time

import numpy as np

from hacoll_ros.core.maps.cost_layers import build_cost_layers
from hacoll_ros.core.planning.metrics import trajcost, trajlen
from hacoll_ros.core.planning.planner import Planner
from hacoll_ros.core.planning.rrt_baseline import RrtOptions, plan_optimizing
from hacoll_ros.core.maps.scene import default_config_dir
from hacoll_ros.core.planning.stomp import straight_line
from hacoll_ros.core.planning.timing import time_parameterize

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_plan import load_task  # noqa: E402 - sibling benchmark script


@dataclass
class Problem:
    """One comparison problem: a start/goal pair in a cost map."""

    name: str
    start: np.ndarray
    goal: np.ndarray
    layers: object       # CostLayers


def blob_counts(grid, centre: np.ndarray, radius: float, peak: float = 200.0) -> np.ndarray:
    """Counts H of a synthetic person's region: a Gaussian blob of ``radius`` m at ``centre``."""
    d = np.linalg.norm(grid.centers() - np.asarray(centre, dtype=float), axis=-1)
    return np.floor(peak * np.exp(-0.5 * (d / (0.6 * radius)) ** 2)
                    * (d < 1.5 * radius)).astype(np.int64)


def unseen_problems(scene, planner: Planner, count: int, seed: int) -> list[Problem]:
    """Seeded start/goal pairs near the task's with a person's region on their line."""
    rng = np.random.default_rng(seed)
    task = scene.tasks['a_to_b']
    out: list[Problem] = []
    scale = np.array([0.6, 0.3, 0.3, 0.3, 0.3, 0.0])
    for _ in range(200 * max(count, 1)):
        if len(out) == count:
            break
        start = task.start + rng.uniform(-1.0, 1.0, 6) * scale
        goal = task.goal + rng.uniform(-1.0, 1.0, 6) * scale
        # the pan angles anywhere: the person's region moves around the robot
        start[0] = rng.uniform(-2.5, 2.5)
        goal[0] = start[0] + rng.choice([-1.0, 1.0]) * rng.uniform(1.5, 2.7)
        if not np.all(planner.checker.valid(np.stack([start, goal]))):
            continue
        line = straight_line(start, goal, 30)
        ee = planner.robot.ee_pose(line)[:, :3, 3]
        centre = ee[int(rng.integers(9, 21))] + rng.normal(0.0, 0.03, 3)
        radius = float(rng.uniform(0.06, 0.12))
        H = blob_counts(scene.grid, centre, radius)
        if H.max() == 0:
            continue
        layers = build_cost_layers(H, scene.grid, scene.obstacles)
        out.append(Problem(f'unseen {len(out) + 1} (person at {np.round(centre, 2).tolist()}, '
                           f'r {radius:.2f} m)', start, goal, layers))
    return out


def compare(problem: Problem, scene, planner: Planner, long_planner: Planner | None,
            args) -> list[bool]:
    """Run every planner on one problem; print its table and ratios; return the verdicts."""
    robot = planner.robot
    layers = problem.layers
    plan_map, metric_map = planner.select_maps(layers, 'occ_sdf')
    planner.prepare(layers, 'occ_sdf')
    term = planner._map_term(plan_map)
    print(f'\n== {problem.name}; OMPL budget {args.budget} s per run, objective + '
          f'{args.length_weight} x length')

    raw = lambda q: term.point_costs(q)[0].sum(axis=1)  # noqa: E731 - eq. (8) per config
    floor = min(float(raw(problem.start[None])[0]), float(raw(problem.goal[None])[0]))
    objectives = {
        'integral': raw,
        'hinge': lambda q: np.maximum(raw(q) - floor, 0.0),
    }
    rows = {}
    stomps = [('STOMP occ_sdf', planner)]
    if long_planner is not None:
        stomps.append((f'STOMP occ_sdf {args.long_iterations}it', long_planner))
    for name, p in stomps:
        p.prepare(layers, 'occ_sdf')
        p.plan(problem.start, problem.goal, method='occ_sdf', cost_map=layers, rng=999)  # warm
        res = [p.plan(problem.start, problem.goal, method='occ_sdf', cost_map=layers, rng=s)
               for s in range(args.seeds)]
        ok = [r for r in res if r.success]
        if len(ok) < len(res):
            print(f'{name}: {len(res) - len(ok)} failed: '
                  f'{[r.reason for r in res if not r.success]}')
        wins = Counter(r.guess for r in ok)
        rows[name] = (np.array([r.trajcost for r in ok]), np.array([r.plan_time for r in ok]),
                      np.array([r.trajlen for r in ok]), np.array([r.exec_time for r in ok]),
                      ', '.join(f'{k} {v}' for k, v in sorted(wins.items())))
    runs = [(p, o) for o in args.objective.split(',') for p in args.planners.split(',')]
    for name_, objective in runs:
        name = f'{name_} {objective}'
        costs, times, lens, execs = [], [], [], []
        for s in range(args.seeds):
            t0 = time.perf_counter()
            out = plan_optimizing(robot, scene.obstacles, problem.start, problem.goal,
                                  objectives[objective], name_,
                                  RrtOptions(time_limit=args.budget,
                                             num_waypoints=planner.options.num_waypoints),
                                  seed=s, length_weight=args.length_weight)
            dt = time.perf_counter() - t0
            if not out.success:
                print(f'{name} seed {s}: {out.reason}')
                continue
            traj = time_parameterize(out.waypoints, planner.timing)
            costs.append(trajcost(traj, robot, metric_map))
            times.append(dt)
            lens.append(trajlen(traj, robot))
            execs.append(traj.duration)
        rows[name] = (np.array(costs), np.array(times), np.array(lens), np.array(execs), '')
    for name, (c, t, ln, ex, wins) in rows.items():
        if len(c) == 0:
            print(f'{name:22s} no result')
            continue
        won = f' | winning start: {wins}' if wins else ''
        print(f'{name:22s} trajcost {c.mean():8.2f} +- {c.std():6.2f} (min {c.min():.2f}) | '
              f'trajlen {ln.mean():.2f} m | exec {ex.mean():.2f} s | time '
              f'{np.median(t) * 1e3:8.1f} ms median{won}')
    verdicts = []
    for stomp_name in [n for n in rows if n.startswith('STOMP')]:
        sc, st = rows[stomp_name][:2]
        for name, (c, t, *_rest) in rows.items():
            if name.startswith('STOMP') or len(c) == 0 or len(sc) == 0:
                continue
            cost_ratio = sc.mean() / c.mean()
            time_ratio = np.median(st) / np.median(t)
            ok = bool(cost_ratio < 1.0 and time_ratio <= 0.1)
            if stomp_name == 'STOMP occ_sdf':
                verdicts.append(ok)
            print(f'{stomp_name} / {name}: trajcost x{cost_ratio:.3f}, time '
                  f'x{time_ratio:.4f} ({"meets" if ok else "misses"} lower cost at <= 1/10 '
                  'time)')
    return verdicts


def main() -> None:
    """Run the comparison on the task and the unseen problems and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--map', default=None, help='MAP.npz (default: synthetic counts)')
    parser.add_argument('--seeds', type=int, default=5, help='runs per planner')
    parser.add_argument('--budget', type=float, default=1.0,
                        help='OMPL planning time per run, s (default 1.0)')
    parser.add_argument('--planners', default='RRTstar,BITstar')
    parser.add_argument('--objective', default='hinge',
                        help='OMPL objectives to run (comma list): hinge = path integral of '
                             'eq. (8) above its start/goal value; integral = of eq. (8)')
    parser.add_argument('--length-weight', type=float, default=0.1,
                        help='OMPL objective weight on joint-space path length (per rad)')
    parser.add_argument('--long-iterations', type=int, default=100,
                        help='STOMP iteration limit of the second (longer) STOMP row (0: none)')
    parser.add_argument('--unseen', type=int, default=2,
                        help='unseen problems after the task (default 2)')
    parser.add_argument('--unseen-seed', type=int, default=20261216)
    parser.add_argument('--config', default=str(default_config_dir() / 'planner.yaml'))
    args = parser.parse_args()

    scene, H, source, layers, options, planner = load_task(args.map, args.config)
    long_planner = None
    if args.long_iterations > 0:
        long_opts = dataclasses.replace(options, stomp=dataclasses.replace(
            options.stomp, max_iterations=args.long_iterations,
            min_iterations=min(30, args.long_iterations), convergence_patience=15))
        long_planner = Planner.from_scene(scene, long_opts, robot=planner.robot)
    task = scene.tasks['a_to_b']
    problems = [Problem(f'task a_to_b in {source}', task.start, task.goal, layers)]
    problems += unseen_problems(scene, planner, args.unseen, args.unseen_seed)
    verdicts = {}
    for problem in problems:
        verdicts[problem.name] = compare(problem, scene, planner, long_planner, args)
    print()
    for name, v in verdicts.items():
        print(f'{name}: STOMP occ_sdf meets the target against {sum(v)} of {len(v)} OMPL rows')


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    main()
