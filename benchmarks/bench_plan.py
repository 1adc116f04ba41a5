"""Plan latency and quality of the bundled A -> B task, for the rrt, occ and occ_sdf methods.

For each method the planner (``hacoll_ros.core.planner.Planner``, options of
``config/planner.yaml``) plans the scene's ``a_to_b`` task once per seed (the paper ran 15
trials per method) and the script prints the median and spread of ``plan_time`` and the mean and
standard deviation of trajcost (eq. 9, occ_sdf map), trajlen (eq. 10) and execution time.

Reference measured in the same run: STOMP with the same options and seed but its state cost
computed the straightforward way - pinocchio forward kinematics and reading the joint poses back
per configuration, then ``CostMap.query`` - instead of the batched numpy FK of
``RobotModel.sample_points_xyz``; the script prints the speed-up of the batched STOMP. Target on
a 2-core machine: median occ_sdf plan <= 30 ms.

Eq. (8) over the robot's volume against its axis, in the same run: the occ and occ_sdf plans of
the same seeds, alternating ``state_cost_samples: volume`` and ``centres`` (the old sampling at
the sphere centres), with the median plan time, the time to prepare a map (the grey dilations
of the volume sampling) and the robot-volume intrusion into the voxels with H > 0
(:func:`hacoll_ros.core.metrics.volume_intrusion`).

Map: ``--map MAP.npz`` (``hacoll build-map``), else a synthetic person working at the scene's two
work centres (the same counts as test/core/test_planner.py).

Run: ``python benchmarks/bench_plan.py [--map MAP.npz] [--seeds 15]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from hacoll_ros.core.cost_layers import build_cost_layers
from hacoll_ros.core.metrics import volume_intrusion
from hacoll_ros.core.planner import Planner, PlannerOptions
from hacoll_ros.core.scene import Scene, default_config_dir
from hacoll_ros.core.stomp import (JointLimitCost, Stomp, VelocityCost, straight_line,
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
    from hacoll_ros.core.costmap import CostMap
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


def task_arguments(doc: str, seeds: int, seeds_help: str) -> argparse.Namespace:
    """Parse the flags of a planning benchmark: ``--map``, ``--seeds`` and ``--config``."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument('--map', default=None, help='MAP.npz (default: synthetic counts)')
    parser.add_argument('--seeds', type=int, default=seeds, help=seeds_help)
    parser.add_argument('--config', default=str(default_config_dir() / 'planner.yaml'))
    return parser.parse_args()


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
    args = task_arguments(__doc__, 15, 'plans per method')

    scene, H, source, layers, options, planner = load_task(args.map, args.config)
    task = scene.tasks['a_to_b']
    print(f'map: {source}; maxH {int(H.max())}; robot {planner.robot.name} with '
          f'{planner.robot.num_points} sample points; W = {options.num_waypoints}')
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
        print(f'{method:8s} plan_time median {np.median(t):6.1f} ms (IQR {q1:.1f}-{q3:.1f}, '
              f'min {t.min():.1f}, max {t.max():.1f}) | trajcost {c.mean():8.2f} +- '
              f'{c.std():6.2f} | trajlen {ln.mean():.3f} +- {ln.std():.3f} m | exec '
              f'{ex.mean():.2f} s | STOMP iterations {it.mean():.1f} | failed {len(bad)}')
        if method == 'occ_sdf':
            median_occ_sdf = float(np.median(t))

    # reference: the same STOMP run with per-configuration pinocchio FK
    plan_map, _ = planner.select_maps(layers, 'occ_sdf')
    init = straight_line(task.start, task.goal, options.num_waypoints)[None]
    batched = Stomp(planner.state_cost(plan_map), options.stomp)
    reference = Stomp(reference_state_cost(planner, plan_map), options.stomp)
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
    main()
