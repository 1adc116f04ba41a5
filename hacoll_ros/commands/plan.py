"""
``hacoll plan``: plan one motion in a recorded occupancy map (MAP.npz -> TRAJ.json).

The map's counts H go through :func:`hacoll_ros.core.maps.cost_layers.build_cost_layers` with the
scene's static obstacles; the planner (:class:`hacoll_ros.core.planning.planner.Planner`) then runs
the requested method. trajcost is always measured in the ``occ_sdf`` map (eq. 9, as the paper). The
task's cost settings (``tasks.NAME.cost`` of the scene: layers per method, sdf units, map and
control weights; :mod:`hacoll_ros.core.maps.task_cost`) apply, and ``--layers``, ``--sdf-units``,
``--map-weight``, ``--control-weight`` override them. The last line printed is ``trajcost=...
trajlen=... exec_time=... plan_time=...``; the line before it is the start-up time
(``startup_time``, s: imports, scene, map, cost layers, the planner's tables for the map and its
warm-up, :meth:`Planner.warm_up`), which ``plan_time`` does not include.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
from pathlib import Path
import time

import numpy as np

from hacoll_ros.commands.flags import add_deprecated_config, add_scene_argument
from hacoll_ros.core.errors import ConfigError, PlanningError

HELP = 'plan a motion (rrt | occ | occ_sdf) in a MAP.npz; writes TRAJ.json'

_LOG = logging.getLogger(__name__)


def _numbers(text: str, count: int, what: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in str(text).replace(',', ' ').split()])
    except ValueError:
        raise ConfigError(f'{what} must be {count} numbers, got {text!r}') from None
    if values.shape != (count,) or not np.all(np.isfinite(values)):
        raise ConfigError(f'{what} must be {count} finite numbers, got {text!r}')
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the arguments of ``hacoll plan``."""
    parser.add_argument('--map', required=True, metavar='MAP.npz',
                        help='occupancy map (hacoll build-map)')
    parser.add_argument('--mode', choices=('rrt', 'occ', 'occ_sdf'), default='occ_sdf',
                        help='rrt: OMPL RRTConnect baseline; occ / occ_sdf: STOMP in the cost '
                             'map of eq. (6) / eq. (7)')
    parser.add_argument('--start', metavar='"q1 .. qN"', default=None,
                        help='start joints, rad, one per joint of the scene\'s robot model in '
                             'its order (UR: the 6 driver joints; default: the task start)')
    goal = parser.add_mutually_exclusive_group()
    goal.add_argument('--goal', metavar='"q1 .. qN"', default=None, help='goal joints, rad')
    goal.add_argument('--goal-pose', metavar='"x y z qx qy qz qw"', default=None,
                      help='goal pose of the end effector (UR tool0) in the workspace frame '
                           '(m, quaternion)')
    parser.add_argument('--task', default='a_to_b',
                        help='scene task used for a missing start/goal (default a_to_b)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    parser.add_argument('--planner-config', metavar='YAML', default=None,
                        help='planner options (config/planner.yaml layout); default: that file')
    add_deprecated_config(parser, '--planner-config', 'planner_config')
    add_scene_argument(parser, 'scene file (robot, obstacles, tasks); default '
                               'config/scene.yaml')
    parser.add_argument('--map-timing', action=argparse.BooleanOptionalAction, default=None,
                        help='human-aware timing from the map: limit the speed near the '
                             'region H > 0 so that the arm can stop before a person leaving '
                             'it reaches it (ISO/TS 15066; planner.map_timing); '
                             '--no-map-timing turns it off; default: the planner config\'s')
    parser.add_argument('--layers', default=None, metavar='L1,L2:rule:weight',
                        help='cost layers of the STOMP map (name[:rule[:weight]], '
                             'comma-separated, e.g. penetration,obstacles,keepout:max:1.5); '
                             'default: the task\'s cost.layers for --mode, else the preset')
    parser.add_argument('--sdf-units', default=None, metavar='U',
                        help="length of one unit of the sdf in eq. (3)'s atan: a length in m, "
                             "'m' or 'voxels' (default: the task's cost.sdf_units, else 0.05)")
    parser.add_argument('--map-weight', type=float, default=None, metavar='W',
                        help='weight of eq. (8) in the STOMP state cost (default: the task\'s '
                             'cost.map_weight, else the planner config\'s)')
    parser.add_argument('--control-weight', type=float, default=None, metavar='W',
                        help='STOMP control cost weight (default: the task\'s '
                             'cost.control_weight, else the planner config\'s)')
    parser.add_argument('--allow-empty-map', action='store_true',
                        help='plan even when the map has no occupied voxel (the person is not '
                             'in it, so the plan ignores them)')
    parser.add_argument('-o', '--output', required=True, metavar='TRAJ.json',
                        help='output trajectory')


def run(args: argparse.Namespace) -> int:
    """Run ``hacoll plan``."""
    t_start = time.perf_counter()
    from hacoll_ros.core.planning.planner import Planner, PlannerOptions
    from hacoll_ros.core.maps.scene import Scene, default_config_dir
    from hacoll_ros.core.maps.task_cost import build_task_layers, TaskCost
    from hacoll_ros.io.maps import load_map

    scene = Scene.load(args.scene)
    task = scene.tasks.get(args.task)
    if args.layers is not None and args.mode == 'rrt':
        raise ConfigError('--layers: the rrt baseline plans without a cost map (use --mode '
                          'occ or occ_sdf)')
    cost = (task.cost if task is not None else TaskCost()).merged(TaskCost(
        layers={args.mode: args.layers} if args.layers is not None else {},
        sdf_units=args.sdf_units, map_weight=args.map_weight,
        control_weight=args.control_weight))
    config = args.planner_config
    if config is None and (default_config_dir() / 'planner.yaml').exists():
        config = default_config_dir() / 'planner.yaml'
    options = PlannerOptions.load(config) if config else PlannerOptions()
    options = cost.planner_options(options)
    if args.map_timing is not None:
        mt = options.map_timing
        methods = mt.methods if args.mode in mt.methods else mt.methods + (args.mode,)
        options = dataclasses.replace(options, map_timing=dataclasses.replace(
            mt, enabled=bool(args.map_timing), methods=methods))
    occupancy = load_map(args.map)
    if occupancy.grid.frame != scene.frame:
        raise ConfigError(f'map frame {occupancy.grid.frame!r} differs from the scene frame '
                          f'{scene.frame!r}')
    if not np.any(occupancy.counts > 0):
        message = (f'map {args.map} has no occupied voxel (all counts 0): the person is not in '
                   'it, so a plan would ignore them')
        if not args.allow_empty_map:
            raise PlanningError(f'{message}; rebuild it with hacoll build-map, or pass '
                                '--allow-empty-map')
        _LOG.warning('%s (--allow-empty-map)', message)
    layers = build_task_layers(occupancy.counts, occupancy.grid, scene.obstacles, cost,
                               args.mode, keepout=scene.keepout)

    planner = Planner.from_scene(scene, options)  # checks the tasks against the robot's joints
    dof = planner.robot.dof
    if (args.start is None or (args.goal is None and args.goal_pose is None)) and task is None:
        raise ConfigError(f'no task {args.task!r} in the scene for the missing start/goal')
    start = _numbers(args.start, dof, '--start') if args.start is not None else task.start
    goal = goal_pose = None
    if args.goal is not None:
        goal = _numbers(args.goal, dof, '--goal')
    elif args.goal_pose is not None:
        goal_pose = _numbers(args.goal_pose, 7, '--goal-pose')
    else:
        goal = task.goal

    planner.prepare(layers, args.mode)
    planner.warm_up()       # first-use costs (imports, first calls) not in plan_time
    startup = time.perf_counter() - t_start
    result = planner.plan(start, goal, goal_pose=goal_pose, method=args.mode, cost_map=layers,
                          rng=int(args.seed))
    if not result.success:
        raise PlanningError(f'{result.failure}: {result.reason}')
    traj = result.trajectory
    doc = {
        'method': result.method, 'seed': int(args.seed), 'map': str(args.map),
        'frame': scene.frame, 'joint_names': list(traj.joint_names),
        'points': [{'positions': traj.positions[i].tolist(),
                    'velocities': traj.velocities[i].tolist(),
                    'accelerations': traj.accelerations[i].tolist(),
                    'time_from_start': float(traj.times[i])} for i in range(len(traj.times))],
        'metrics': {k: (None if not math.isfinite(v) else v) for k, v in {
            'trajcost': result.trajcost, 'trajlen': result.trajlen,
            'exec_time': result.exec_time, 'plan_time': result.plan_time}.items()},
        'cost': {'layers': layers.layers, 'sdf_units': layers.sdf_units,
                 'map_weight': options.map_weight,
                 'control_weight': options.stomp.control_cost_weight},
        'guess': result.guess, 'iterations': result.iterations, 'fallback': result.fallback,
        'straight_line': result.straight_line, 'map_timing': result.map_timing,
        'startup_time': startup,
        'candidates': {k: (None if not math.isfinite(v) else v)
                       for k, v in result.candidates.items()},
    }
    out = Path(args.output)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')
    except OSError as exc:
        raise ConfigError(f'cannot write {out}: {exc}') from None
    print(f'{result.method}: {len(traj.times)} waypoints from guess {result.guess or "-"} '
          f'({result.iterations} STOMP iterations'
          f'{"; fallback: every STOMP result collided" if result.fallback else ""}'
          f'{"; map-aware timing" if result.map_timing else ""}); wrote {out}')
    if result.candidates:
        print('STOMP cost per initial guess: ' + ', '.join(
            f'{k} {v:.3f}' for k, v in result.candidates.items()))
    print(f'startup_time={startup:.3f} s (imports, scene, map, cost layers, prepare, warm-up; '
          'not in plan_time)')
    print(result.summary())
    return 0
