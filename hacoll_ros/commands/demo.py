"""
``hacoll demo``: the end-to-end main job on the bundled human bags, over real DDS.

Starts the node suite as separate processes (mock_ur_controller, skeleton_ingest,
occupancy_mapper, costmap_publisher, stomp_planner, session_recorder), replays bundled human
demonstrations with bag_player, lets the map build live, asks the planner for the A -> B motion
through its ``~/plan`` service (nav_msgs/srv/GetPlan), receives the JointTrajectory on the UR
driver topic, checks it against the JointTrajectoryController rules, waits until
``mock_ur_controller`` (the UR cell without a robot: it starts the arm at A, publishes
``/joint_states`` and executes the trajectory like the scaled JTC) has moved the arm to B,
then runs the intrusion leg: the arm goes back to A and plans A -> B again (monitoring on: the
planner's ``monitor`` parameter) while a person from a bundled reach bag (``bags/reach``)
reaches into the executing motion, and prints what the planner did (its ``replanned`` /
``paused`` / ``resumed`` / ``succeeded`` events with their separations), the least separation
between the robot's volume and the live body over the execution, and whether the goal was
reached. The demo exits 1 when the goal is not reached, when the person reached into the path
and the planner neither replanned nor stopped, or when the arm came closer than
``separation_distance`` to the body (``--no-monitor`` shows that: the person is not protected).
It records the whole session to MCAP and prints a summary. Everything runs on a private
ROS_DOMAIN_ID unless ``--domain-id``: one no other demo or test run on this machine holds
(:func:`hacoll_ros.ros.domain.claim_domain_id`, locked while the demo runs).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from hacoll_ros.commands.flags import add_scene_argument
from hacoll_ros.core.errors import HacollError
from hacoll_ros.core.maps.scene import PACKAGE_ROOT, Scene
from hacoll_ros.node_table import MOCK_CONTROLLER, node, PIPELINE as PIPELINE_NODES
from hacoll_ros.ros.domain import claim_domain_id
from hacoll_ros.ros.shm_leftovers import remove_leftovers

HELP = ('end-to-end demo: replay bundled bags, build the map live, plan A -> B, a person '
        'reaching into the path on the way back, record MCAP')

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
    parser.add_argument('--domain-id', type=int,
                        help='ROS_DOMAIN_ID (default: one no other run on this machine holds, '
                             'locked while the demo runs)')
    parser.add_argument('--timeout', type=float, default=240.0,
                        help='give up after this many seconds (default 240)')
    parser.add_argument('--reach-trial', type=int, default=0,
                        help='bundled reach trial (bags/reach/trial_NN) whose person reaches into '
                             'the second A -> B motion (default 0)')
    parser.add_argument('--no-intrusion', action='store_true',
                        help='skip the intrusion leg (only map, plan A -> B, execute)')
    parser.add_argument('--no-monitor', action='store_true',
                        help="run the intrusion leg with the planner's monitor parameter false: "
                             'the arm does not react, the demo says the person was not '
                             'protected and exits 1')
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
        # monitoring on: the intrusion leg shows it (--no-monitor switches it off there)
        'stomp_planner': {'ros__parameters': {'execute': True, 'monitor': True,
                                              'mode': args.mode, 'seed': args.seed}},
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
    reach_bag = None
    if not args.no_intrusion:
        reach_bag = trial_bags('reach', trials=[args.reach_trial])[0]
    domain = args.domain_id if args.domain_id is not None else claim_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    log_dir = out / 'logs'
    log_dir.mkdir(exist_ok=True)
    print(f'[demo] output in {out} (ROS_DOMAIN_ID={domain})', flush=True)
    removed = remove_leftovers()
    if removed:
        print(f'[demo] removed {len(removed)} Fast DDS shared-memory files no live process '
              'uses (left by killed nodes; they can keep new nodes from starting)', flush=True)

    config = BringupConfig(nodes=PIPELINE, params_files=(str(_demo_params(out, args)),),
                           scene_file=scene_file, grace_s=15.0, mock_controller=True)
    sup = Supervisor(config, env=env, log_dir=log_dir)
    client = None
    t0 = time.monotonic()
    try:
        sup.start()
        import rclpy
        from hacoll_ros.commands.demo_client import DemoClient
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
        params = client.planner_parameters(('execute', 'monitor', 'separation_distance'))
        print(f"[demo] stomp_planner: execute {params['execute']}, monitor "
              f"{params['monitor']}, separation_distance {params['separation_distance']} m",
              flush=True)
        if not (params['execute'] and params['monitor']):
            raise DemoError(f'stomp_planner does not execute with monitoring ({params}); '
                            'the demo sets both true in demo_params.yaml')
        result = client.plan_a_to_b()
        print(f'[demo] A -> B done after {time.monotonic() - t0:.1f} s', flush=True)
        intrusion = None
        if reach_bag is not None and result['execution'].get('at_goal'):
            intrusion = _intrusion(client, scene, reach_bag, args, params)
            print(f'[demo] intrusion leg done after {time.monotonic() - t0:.1f} s', flush=True)
        client.stop_recorder()
        figures = _figures(Path(map_path), out / 'figures', scene)
        summary = client.summary(result, out, map_path)
        summary['figures'] = [str(p) for p in figures]
        summary['intrusion'] = intrusion
        summary['runtime_s'] = round(time.monotonic() - t0, 1)
        (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=_json),
                                          encoding='utf-8')
        _print_summary(summary)
        ok = summary['trajectory_valid'] and summary['executed']
        if reach_bag is not None:
            if intrusion is None:
                print('[demo] FAILED: the intrusion leg did not run (A -> B was not executed)')
                ok = False
            elif not intrusion['protected']:
                for problem in intrusion['problems']:
                    print(f'[demo] FAILED: {problem}')
                ok = False
        return 0 if ok else 1
    finally:
        if client is not None:
            client.destroy_node()
        try:
            import rclpy
            rclpy.try_shutdown()
        except Exception:  # noqa: BLE001 - shutting down anyway
            pass
        sup.stop()


def _intrusion(client, scene: Scene, bag: Path, args: argparse.Namespace, params: dict
               ) -> dict:
    """Back to A, then A -> B while the reach bag's person reaches in; the leg's report."""
    from hacoll_ros.commands.demo_client import load_reach_person
    person = load_reach_person(bag, scene)
    if args.no_monitor:
        client.set_planner_parameters({'monitor': False})
        print('[demo] intrusion leg with monitor false (--no-monitor)', flush=True)
    # the reach bags' person reaches across the A -> B motion: back to A first, no person
    task = scene.tasks['a_to_b']
    back = client.intrusion_leg(np.asarray(task.start, dtype=float), None,
                                float(params['separation_distance']))
    if not back['goal_reached']:
        raise DemoError('the arm did not get back to A for the intrusion leg: '
                        + '; '.join(back['problems']))
    print(f'[demo] back at A; A -> B again while the person of {bag.parent.name}/{bag.name} '
          'reaches into the motion', flush=True)
    try:
        report = client.intrusion_leg(np.asarray(task.goal, dtype=float), person,
                                      float(params['separation_distance']))
    finally:
        if args.no_monitor:
            client.set_planner_parameters({'monitor': True})
    report['monitor'] = not args.no_monitor
    return report


def _json(value):
    """JSON for numpy values and inf (summary.json)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f'not JSON serializable: {type(value).__name__}')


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
    from hacoll_ros.core.maps.cost_layers import build_cost_layers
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
    _print_intrusion(s.get('intrusion'))
    print('  look at them : hacoll bag-info ' + str(s['session']))
    print('                 (open the .mcap in Foxglove Studio: /human/costmap_cloud, '
          '/stomp_planner/ee_path)')


def _m(v) -> str:
    if v is None or not np.isfinite(v):
        return 'n/a'
    return 'no body in view' if v >= 100.0 else f'{v:.3f} m'


def _print_intrusion(r: dict | None) -> None:
    if r is None:
        return
    sep = r['separation_distance']
    reach = r['reach']
    if reach is not None:
        print(f"  intrusion    : {reach['hand']} hand of {Path(reach['bag']).name} (reach bag) "
              f"into the A -> B motion ({r['planned_duration']:.2f} s, monitor "
              f"{'on' if r['monitor'] else 'OFF'}): at the tool's point of t = "
              f"{reach['t_target']:.2f} s (the recorded reach moved {reach['moved_m']:.2f} m), "
              f"{r['frames_published']} frames on /human/skeleton")
        print(f"                 the hand leaves its work at t = {reach['starts_t']:.2f} s, is in "
              f"the path {reach['arrives_t']:.2f}-{reach['leaves_t']:.2f} s, back at "
              f"{reach['ends_t']:.2f} s (t: s since the trajectory was sent)")
        print(f"                 the planned motion came within {_m(r['predicted_clearance'])} "
              f'of the person (separation_distance {sep} m)')
    for e in r['events']:
        extra = ''
        if e['state'] in ('succeeded', 'failed', 'canceled'):
            extra = f" ({e.get('replans') or 0} replans, {e.get('pauses') or 0} pauses)"
        reason = f": {e['reason']}" if e.get('reason') else ''
        when = '' if e.get('t') is None else f"t = {e['t']:.2f} s "
        print(f"  planner      : {when}{e['state']:<9} separation {_m(e.get('separation'))}"
              f"{extra}{reason}")
    if not r['events']:
        print('  planner      : no status events')
    t = r['min_separation_t']
    print(f"  min separation: {_m(r['min_separation'])} robot spheres / body capsules while "
          f"the arm moved ({r['joint_states_with_body']} joint states with the person"
          + (f', least at t = {t:.2f} s' if t is not None else '')
          + f"): {'>=' if r['min_separation'] >= sep else 'BELOW'} {sep} m")
    if r['joint_states_held']:
        print(f"                 {_m(r['min_separation_held'])} while it was held still "
              f"({r['joint_states_held']} joint states)")
    speed = r.get('speed') or {}
    if speed.get('least_fraction') is not None:
        print(f"  speed        : least fraction {speed['least_fraction']:.2f} of the planned "
              f"speed, {speed.get('reduced_speed_s') or 0.0:.2f} s at reduced speed, "
              f"{speed.get('halts') or 0} halts (speed and separation monitoring)")
    seen = speed.get('appeared_within_sp')
    if seen:
        print(f"  first sight  : body {seen['body_id']} appeared {seen['separation']:.3f} m "
              f"from the moving arm, within S_p {seen['protective']:.3f} m")
    print(f"  verdict      : {r.get('verdict', 'n/a')}")
    print(f"  goal reached : {'yes' if r['goal_reached'] else 'NO'} ({r['trajectories']} "
          f"trajectories on the controller topic, arm {r['final_error_rad']:.2g} rad from the "
          f"last point)")
    print(f"  protected    : {'yes' if r['protected'] else 'NO: ' + '; '.join(r['problems'])}")
