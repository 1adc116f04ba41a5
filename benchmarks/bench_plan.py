"""Plan latency and quality of the bundled A -> B task, for the rrt, occ and occ_sdf methods.

For each method the planner (``hacoll_ros.core.planning.planner.Planner``, options of
``config/planner.yaml``) plans the scene's ``a_to_b`` task once per seed (the paper ran 15
trials per method) and the script prints the median and spread of ``plan_time`` and the mean and
standard deviation of trajcost (eq. 9, occ_sdf map), trajlen (eq. 10) and execution time.

OMPL in the same run: the ``rrt`` method's plan time (OMPL RRTConnect and its path simplifier,
the paper's baseline) and ``--ompl-seeds`` runs of OMPL BIT* with the hinged eq. (8) objective
of ``bench_stomp_vs_ompl.py`` (``--ompl-budget`` s each; it runs to its budget); the script
prints the median occ_sdf plan time, its ratio to both and the trajcost ratio to BIT*, and
which initial guess won the occ/occ_sdf plans (the multi-start of issue 10 §2).

Reference measured in the same run: STOMP with the same options and seed (eq. (8) at the
sphere centres in both) but its state cost computed the straightforward way - pinocchio
forward kinematics and reading the joint poses back per configuration, then ``CostMap.query``
- instead of the batched numpy FK of ``RobotModel.sample_points_xyz``; the script prints the
speed-up of the batched STOMP. Target on a 2-core machine: median occ_sdf plan <= 30 ms.

Eq. (8) over the robot's volume against its axis, in the same run: the occ and occ_sdf plans of
the same seeds, alternating ``state_cost_samples: volume`` and ``centres`` (the old sampling at
the sphere centres), with the median plan time, the time to prepare a map (the grey dilations
of the volume sampling) and the robot-volume intrusion into the voxels with H > 0
(:func:`hacoll_ros.core.planning.metrics.volume_intrusion`).

Map: ``--map MAP.npz`` (``hacoll build-map``), else a synthetic person working at the scene's two
work centres (the same counts as test/core/test_planner.py).

Run: ``python benchmarks/bench_plan.py [--map MAP.npz] [--seeds 15] [--ompl-budget 1.0]
[--ompl-seeds 3]``.
"""

from __future__ import annotations

import argparse
from collections import Counter
import dataclasses
import time

import numpy as np

from hacoll_ros.core.maps.cost_layers import build_cost_layers
from hacoll_ros.core.planning.metrics import volume_intrusion
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.maps.scene import Scene, default_config_dir
from hacoll_ros.core.planning.stomp import (JointLimitCost, Stomp, VelocityCost, straight_line,
                                            sum_costs)
from hacoll_ros.sim.synthetic_map import synthetic_counts


def load_counts(scene: Scene, path: str | None) -> tuple[np.ndarray, str]:
    """Return the counts H (on the scene grid) and a label of where they came from."""
    if path is None:
        return synthetic_counts(scene), 'synthetic person at the scene work centres'
    from hacoll_ros.io.maps import load_map
    occ = load_map(path)
    occ.grid.require_same(scene.grid)
    return np.asarray(occ.counts), path


def reference_state_cost(planner: Planner, cost_map):
    """Eq. (8) + the planner's penalties with per-configuration pinocchio FK (the reference)."""
    robot = planner.robot
    o = planner.options
    term = planner._map_term(cost_map)
    dist_map = term.cost_map  # same map; obstacle distance field from the planner
    obstacle = planner.obstacle_distance(cost_map.grid)
    from hacoll_ros.core.maps.costmap import CostMap
    dist = CostMap(cost_map.grid, obstacle, outside=float(obstacle.max()))
    clear = np.asarray(robot.point_radii) + o.clearance_margin

    def cost(rollouts: np.ndarray) -> np.ndarray:
        flat = rollouts.reshape(-1, 6)
        out = np.empty(len(flat))
        for k, q in enumerate(flat):
            frames = robot.joint_frames_pinocchio(q)
            pts = np.concatenate([(frames[j, :3, :3] @ robot.points_local[j].T).T
                                  + frames[j, :3, 3] for j in range(6)])
            pen = np.maximum(clear - dist.query(pts), 0.0) / o.clearance_margin
            out[k] = o.map_weight * dist_map.query(pts).sum() \
                + o.obstacle_weight * float(pen @ pen)
        return out.reshape(rollouts.shape[:-1])

    return sum_costs([cost, JointLimitCost(robot.limits.lower, robot.limits.upper,
                                           o.joint_limit_weight, o.joint_limit_margin),
                      VelocityCost(o.max_joint_step, o.velocity_weight)])


def task_arguments(doc: str, seeds: int, seeds_help: str,
                   ompl: bool = False) -> argparse.Namespace:
    """
    Parse the flags of a planning benchmark: ``--map``, ``--seeds`` and ``--config``.

    With ``ompl`` also ``--ompl-budget`` and ``--ompl-seeds`` (the OMPL reference).
    """
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument('--map', default=None, help='MAP.npz (default: synthetic counts)')
    parser.add_argument('--seeds', type=int, default=seeds, help=seeds_help)
    parser.add_argument('--config', default=str(default_config_dir() / 'planner.yaml'))
    if ompl:
        parser.add_argument('--ompl-budget', type=float, default=1.0,
                            help='OMPL BIT* planning time per run, s')
        parser.add_argument('--ompl-seeds', type=int, default=3,
                            help='OMPL BIT* runs (0: skip BIT*)')
    return parser.parse_args()


def ompl_reference(scene, planner: Planner, layers, budget: float,
                   seeds: int) -> tuple[np.ndarray, np.ndarray]:
    """Trajcost and planning time (s) of OMPL BIT* with the hinged eq. (8) objective."""
    from hacoll_ros.core.planning.metrics import trajcost
    from hacoll_ros.core.planning.rrt_baseline import plan_optimizing, RrtOptions
    from hacoll_ros.core.planning.timing import time_parameterize
    task = scene.tasks['a_to_b']
    plan_map, metric_map = planner.select_maps(layers, 'occ_sdf')
    term = planner._map_term(plan_map)
    raw = lambda q: term.point_costs(q)[0].sum(axis=1)  # noqa: E731 - eq. (8) per config
    floor = min(float(raw(task.start[None])[0]), float(raw(task.goal[None])[0]))
    costs, times = [], []
    for s in range(seeds):
        t0 = time.perf_counter()
        out = plan_optimizing(planner.robot, scene.obstacles, task.start, task.goal,
                              lambda q: np.maximum(raw(q) - floor, 0.0), 'BITstar',
                              RrtOptions(time_limit=budget,
                                         num_waypoints=planner.options.num_waypoints),
                              seed=s, length_weight=0.1)
        dt = time.perf_counter() - t0
        if out.success:
            costs.append(trajcost(time_parameterize(out.waypoints, planner.timing),
                                  planner.robot, metric_map))
            times.append(dt)
    return np.array(costs), np.array(times)


def load_task(map_path: str | None, config: str):
    """Return the scene, counts H and their source label, cost layers, options and planner."""
    scene = Scene.load()
    H, source = load_counts(scene, map_path)
    layers = build_cost_layers(H, scene.grid, scene.obstacles)
    options = PlannerOptions.load(config)
    return scene, H, source, layers, options, Planner.from_scene(scene, options)


def compare_samples(scene, H, layers, options, seeds: int) -> None:
    """Print plan time, map preparation time and volume intrusion: volume against centres."""
    task = scene.tasks['a_to_b']
    planners = {s: Planner.from_scene(scene, dataclasses.replace(options, state_cost_samples=s))
                for s in ('volume', 'centres')}
    for method in ('occ', 'occ_sdf'):
        rows = {s: [] for s in planners}
        prep = {}
        for s, p in planners.items():
            t0 = time.perf_counter()
            p.prepare(layers, method)
            prep[s] = time.perf_counter() - t0
            p.plan(task.start, task.goal, method=method, cost_map=layers, rng=999)  # warm
        for seed in range(seeds):
            for s, p in planners.items():        # alternate: the same load for both
                r = p.plan(task.start, task.goal, method=method, cost_map=layers, rng=seed)
                vi = volume_intrusion(r.trajectory, p.robot, H, scene.grid)
                rows[s].append((r.plan_time * 1e3, vi.depth, vi.fraction, r.trajcost,
                                r.trajlen))
        for s, vals in rows.items():
            a = np.array(vals)
            print(f'{method:8s} state_cost_samples={s:8s} plan_time median '
                  f'{np.median(a[:, 0]):6.1f}'
                  f' ms | prepare {prep[s] * 1e3:6.1f} ms | volume intrusion max '
                  f'{100 * a[:, 1].max():5.2f} cm, mean {100 * a[:, 1].mean():5.2f} cm, '
                  f'{int(np.sum(a[:, 1] > 0))}/{len(a)} runs, {100 * a[:, 2].mean():5.2f} % of '
                  f'time | trajcost {a[:, 3].mean():7.2f} | trajlen {a[:, 4].mean():.3f} m')


def main() -> None:
    """Run the benchmark and print the table."""
    args = task_arguments(__doc__, 15, 'plans per method', ompl=True)

    scene, H, source, layers, options, planner = load_task(args.map, args.config)
    task = scene.tasks['a_to_b']
    print(f'map: {source}; maxH {int(H.max())}; robot {planner.robot.name} with '
          f'{planner.robot.num_points} sample points; W = {options.num_waypoints}')
    medians: dict[str, float] = {}
    costs: dict[str, np.ndarray] = {}
    for method in ('rrt', 'occ', 'occ_sdf'):
        planner.prepare(layers, method)
        planner.plan(task.start, task.goal, method=method, cost_map=layers, rng=999)  # warm
        res = [planner.plan(task.start, task.goal, method=method, cost_map=layers, rng=s)
               for s in range(args.seeds)]
        bad = [r.reason for r in res if not r.success]
        ok = [r for r in res if r.success]
        t = np.array([r.plan_time for r in ok]) * 1e3
        c = np.array([r.trajcost for r in ok])
        ln = np.array([r.trajlen for r in ok])
        ex = np.array([r.exec_time for r in ok])
        it = np.array([r.iterations for r in ok])
        q1, q3 = np.percentile(t, [25, 75])
        wins = Counter(r.guess for r in ok)
        print(f'{method:8s} plan_time median {np.median(t):6.1f} ms (IQR {q1:.1f}-{q3:.1f}, '
              f'min {t.min():.1f}, max {t.max():.1f}) | trajcost {c.mean():8.2f} +- '
              f'{c.std():6.2f} | trajlen {ln.mean():.3f} +- {ln.std():.3f} m | exec '
              f'{ex.mean():.2f} s | STOMP iterations {it.mean():.1f} | failed {len(bad)}'
              + ('' if method == 'rrt' else ' | winning start: ' + ', '.join(
                  f'{k} {v}' for k, v in sorted(wins.items()))))
        medians[method] = float(np.median(t))
        costs[method] = c
    median_occ_sdf = medians['occ_sdf']
    print(f'median occ_sdf plan / median OMPL RRTConnect baseline plan (method rrt, same run): '
          f'x{median_occ_sdf / medians["rrt"]:.3f}')
    if args.ompl_seeds > 0:
        bc, bt = ompl_reference(scene, planner, layers, args.ompl_budget, args.ompl_seeds)
        if len(bc):
            print(f'OMPL BIT* (hinged eq. 8, {args.ompl_budget} s budget): trajcost '
                  f'{bc.mean():.2f} +- {bc.std():.2f}, time {np.median(bt) * 1e3:.1f} ms median;'
                  f' occ_sdf / BIT*: time x{median_occ_sdf / (np.median(bt) * 1e3):.4f}, '
                  f'trajcost x{costs["occ_sdf"].mean() / bc.mean():.3f}')
        else:
            print('OMPL BIT*: no result')

    # reference: the same STOMP run with per-configuration pinocchio FK (both reading eq. (8)
    # at the sphere centres, the reference's straightforward CostMap.query)
    centres = Planner.from_scene(scene, dataclasses.replace(options,
                                                            state_cost_samples='centres'))
    plan_map, _ = centres.select_maps(layers, 'occ_sdf')
    init = straight_line(task.start, task.goal, options.num_waypoints)[None]
    batched = Stomp(centres.state_cost(plan_map), options.stomp)
    reference = Stomp(reference_state_cost(centres, plan_map), options.stomp)
    t0 = time.perf_counter()
    rb = batched.optimize_batch(init, np.random.default_rng(0))[0]
    tb = time.perf_counter() - t0
    t0 = time.perf_counter()
    rr = reference.optimize_batch(init, np.random.default_rng(0))[0]
    tr = time.perf_counter() - t0
    print(f'STOMP state cost, batched numpy FK: {tb * 1e3:.1f} ms ({rb.iterations} it, cost '
          f'{rb.cost:.3f}); per-configuration pinocchio reference: {tr * 1e3:.1f} ms '
          f'({rr.iterations} it, cost {rr.cost:.3f}); speed-up x{tr / tb:.1f}')
    verdict = 'meets' if median_occ_sdf <= 30.0 else 'misses'
    print(f'target median occ_sdf plan <= 30 ms: {median_occ_sdf:.1f} ms ({verdict})')
    compare_samples(scene, H, layers, options, args.seeds)


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    main()
