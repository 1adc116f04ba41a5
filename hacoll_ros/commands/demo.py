"""
``hacoll demo``: the end-to-end main job on the bundled human bags, over real DDS.

Starts the node suite as separate processes (mock_ur_controller, skeleton_ingest,
occupancy_mapper, costmap_publisher, stomp_planner, session_recorder), replays bundled human
demonstrations with bag_player, lets the map build live, asks the planner for the A -> B motion
through its ``~/plan`` service (nav_msgs/srv/GetPlan), receives the JointTrajectory on the UR
driver topic, checks it against the JointTrajectoryController rules, waits until
``mock_ur_controller`` (the UR cell without a robot: it starts the arm at A, publishes
``/joint_states`` and executes the trajectory like the scaled JTC) has moved the arm to B,
records the whole session to MCAP and prints a summary. Everything runs on a private
ROS_DOMAIN_ID unless ``--domain-id``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import yaml

from hacoll_ros.commands.flags import add_scene_argument
from hacoll_ros.core.errors import HacollError
from hacoll_ros.core.scene import PACKAGE_ROOT, Scene
from hacoll_ros.node_table import MOCK_CONTROLLER, node, PIPELINE as PIPELINE_NODES

HELP = 'end-to-end demo: replay bundled bags, build the map live, plan A -> B, record MCAP'

#: The nodes the demo starts: the pipeline of hacoll_ros/node_table.py and the recorder (and,
#: through bringup's ``mock_controller``, mock_ur_controller first).
PIPELINE = PIPELINE_NODES + ('session_recorder',)


class DemoError(HacollError):
    """The demo could not complete a step (a node died, a message did not arrive in time)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the demo's options."""
    parser.add_argument('--task', default='short', choices=('short', 'long'),
                        help='bundled human task to replay (default short)')
    parser.add_argument('--trials', default='0-9',
                        help='trials to replay, e.g. 0-9 or 0,3,5 (default 0-9)')
    parser.add_argument('--rate', type=float, default=5.0,
                        help='replay rate factor (default 5x real time)')
    parser.add_argument('--mode', default='occ_sdf', choices=('occ', 'occ_sdf', 'rrt'),
                        help='planner cost (default occ_sdf)')
    parser.add_argument('--seed', type=int, default=0, help='planner seed')
    parser.add_argument('-o', '--out', help='output directory (default out/demo-<time>)')
    parser.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a random one)')
    parser.add_argument('--timeout', type=float, default=240.0,
                        help='give up after this many seconds (default 240)')
    add_scene_argument(parser, 'scene file for every node and the client (its camera must '
                               'match the bundled bags); default config/scene.yaml')


def _parse_trials(spec: str) -> list[int]:
    out: list[int] = []
    for part in spec.split(','):
        part = part.strip()
        if not part:
            continue
        if '-' in part:
            lo, hi = part.split('-', 1)
            out.extend(range(int(lo), int(hi) + 1))
        else:
            out.append(int(part))
    if not out:
        raise DemoError(f'no trials in {spec!r}')
    return out


def _demo_params(out: Path, args: argparse.Namespace) -> Path:
    params = {
        'occupancy_mapper': {'ros__parameters': {'save_path': str(out / 'MAP.npz')}},
        'stomp_planner': {'ros__parameters': {'execute': True, 'mode': args.mode,
                                              'seed': args.seed}},
        # the map must be the mode's preset (eq. 6 or 7); rrt ignores the map
        'costmap_publisher': {'ros__parameters': {
            'mode': args.mode if args.mode in ('occ', 'occ_sdf') else 'occ_sdf'}},
        'session_recorder': {'ros__parameters': {'output_dir': str(out / 'sessions')}},
        # the arm starts at A (the task the client plans)
        MOCK_CONTROLLER: {'ros__parameters': {'initial_task': 'a_to_b'}},
    }
    path = out / 'demo_params.yaml'
    path.write_text(yaml.safe_dump(params), encoding='utf-8')
    return path


def run(args: argparse.Namespace) -> int:
    """Run the demo; 0 when a valid trajectory reached the UR driver topic and was executed."""
    from hacoll_ros.nodes.bringup import BringupConfig, Supervisor
    from hacoll_ros.sim.human_demos import trial_bags

    scene = Scene.load(args.scene)   # a bad scene fails here, before any node starts
    scene_file = str(Path(args.scene).resolve()) if args.scene else ''
    stamp = time.strftime('%Y%m%d-%H%M%S')
    out = Path(args.out) if args.out else PACKAGE_ROOT / 'out' / f'demo-{stamp}'
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()
    bags = trial_bags(args.task, trials=_parse_trials(args.trials))
    domain = args.domain_id if args.domain_id is not None else random.randint(1, 100)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    log_dir = out / 'logs'
    log_dir.mkdir(exist_ok=True)
    print(f'[demo] output in {out} (ROS_DOMAIN_ID={domain})', flush=True)

    config = BringupConfig(nodes=PIPELINE, params_files=(str(_demo_params(out, args)),),
                           scene_file=scene_file, grace_s=15.0, mock_controller=True)
    sup = Supervisor(config, env=env, log_dir=log_dir)
    client = None
    t0 = time.monotonic()
    try:
        sup.start()
        import rclpy
        from hacoll_ros.ros.demo_client import DemoClient
        rclpy.init()
        client = DemoClient(scene, deadline=t0 + args.timeout, supervisor=sup,
                            controller=MOCK_CONTROLLER)
        client.wait_for_nodes()
        print(f'[demo] nodes up after {time.monotonic() - t0:.1f} s; replaying {len(bags)} '
              f'{args.task} trials at {args.rate:g}x', flush=True)
        for bag in bags:
            _play(bag, args.rate, env, log_dir, client)
        print(f'[demo] replay done after {time.monotonic() - t0:.1f} s; waiting for the map',
              flush=True)
        client.wait_for_final_costmap()
        map_path = client.save_map()
        print(f'[demo] cost map ready ({client.summary_map()}); saved {map_path}', flush=True)
        result = client.plan_a_to_b()
        client.stop_recorder()
        figures = _figures(Path(map_path), out / 'figures', scene)
        summary = client.summary(result, out, map_path)
        summary['figures'] = [str(p) for p in figures]
        (out / 'summary.json').write_text(json.dumps(summary, indent=2), encoding='utf-8')
        _print_summary(summary)
        return 0 if summary['trajectory_valid'] and summary['executed'] else 1
    finally:
        if client is not None:
            client.destroy_node()
        try:
            import rclpy
            rclpy.try_shutdown()
        except Exception:  # noqa: BLE001 - shutting down anyway
            pass
        sup.stop()


def _play(bag: Path, rate: float, env: dict, log_dir: Path, client) -> None:
    # wait_for_subscribers 2: skeleton_ingest and session_recorder are both matched before the
    # first message, so neither misses the start of a trial.
    cmd = [sys.executable, '-m', node('bag_player').module, '--ros-args',
           '-p', f'bag:={bag}', '-p', f'rate:={rate}', '-p', 'wait_for_subscribers:=2',
           '-p', 'delay:=0.5']
    with open(log_dir / 'bag_player.log', 'ab') as log:
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        while proc.poll() is None:
            client.spin_for(0.1)
            if client.expired():
                proc.kill()
                raise DemoError(f'replay of {bag} did not finish in time')
    if proc.returncode != 0:
        raise DemoError(f'bag_player failed on {bag} (exit {proc.returncode}); see '
                        f'{log_dir / "bag_player.log"}')


def _figures(map_path: Path, out_dir: Path, scene: Scene) -> list[Path]:
    """PNG slices of occH, sdfH and pencost of the live-built map (the paper's Fig. 3)."""
    from hacoll_ros.evaluation.map_plots import plot_layers
    from hacoll_ros.core.cost_layers import build_cost_layers
    from hacoll_ros.io.maps import load_map
    occupancy = load_map(map_path)
    layers = build_cost_layers(occupancy.counts, occupancy.grid, scene.obstacles)
    return plot_layers(layers, occupancy.counts, out_dir)


def _print_summary(s: dict) -> None:
    print('')
    print('hacoll demo summary')
    print(f"  trajectory   : {s['trajectory_points']} points, valid for the UR driver: "
          f"{s['trajectory_valid']}{'' if s['trajectory_valid'] else ' ' + str(s['problems'])}")
    print(f"  trajcost     : {s['trajcost']:.2f}   (eq. 9, occ_sdf map, 30 waypoints)")
    print(f"  trajlen      : {s['trajlen']:.3f} m (eq. 10, end effector)")
    print(f"  duration     : {s['exec_time']:.2f} s   plan time {s['plan_time']:.3f} s")
    ex = s['execution']
    if ex.get('state') == 'not sent':
        print('  executed     : no (no trajectory was sent)')
    else:
        print(f"  executed     : mock_ur_controller {ex['state']}, arm "
              f"{'at' if ex.get('at_goal') else 'NOT at'} the last point "
              f"(max error {ex['final_error_rad']:.2g} rad), {ex['rejected']} rejected"
              + (f" ({ex['last_rejection']})" if ex['rejected'] else ''))
    print(f"  human frames : {s['frames']} bodies accepted by skeleton_ingest "
          f"({s['rejected']} rejected, {s['lost_ingest']} lost before it); "
          f"{s['map_frames']} in the map ({s['lost_mapper']} lost before occupancy_mapper)")
    print(f"  map          : {s['map']}")
    print(f"  session bag  : {s['session']}")
    print(f"  trajectory   : {s['trajectory_json']}")
    print(f"  figures      : {', '.join(s['figures'])}")
    print('  look at them : hacoll bag-info ' + str(s['session']))
    print('                 (open the .mcap in Foxglove Studio: /human/costmap_cloud, '
          '/stomp_planner/ee_path)')
