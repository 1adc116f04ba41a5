"""The main job end to end: `hacoll demo` over real DDS, its files read back independently."""

import json
import os
import re
import subprocess
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest

from hacoll_ros.ros.trajectory_conversions import ur_joint_names

CONTROLLER = '/scaled_joint_trajectory_controller/joint_trajectory'


def test_demo_end_to_end(tmp_path):
    out = tmp_path / 'demo'
    proc = subprocess.run(
        [sys.executable, '-m', 'hacoll_ros.cli', 'demo', '--trials', '0', '--rate', '5',
         '-o', str(out), '--domain-id', os.environ['ROS_DOMAIN_ID'], '--timeout', '200'],
        capture_output=True, text=True, timeout=260)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert 'hacoll demo summary' in proc.stdout
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['planner_state'] == 'succeeded'
    assert summary['trajectory_valid'] and summary['problems'] == []
    assert summary['frames'] > 0
    assert np.isfinite(summary['trajcost']) and summary['trajlen'] > 0
    for fig in summary['figures']:
        assert os.path.getsize(fig) > 1000

    with np.load(summary['map']) as m:
        assert m['H'].sum() > 0

    # The session bag, read with mcap_ros2 (not our reader): the trajectory that reached the
    # UR topic, and the skeletons and maps that produced it.
    mcaps = sorted(p for p in os.listdir(summary['session']) if p.endswith('.mcap'))
    assert mcaps and os.path.exists(os.path.join(summary['session'], 'metadata.yaml'))
    counts: dict[str, int] = {}
    trajectories = []
    for name in mcaps:
        with open(os.path.join(summary['session'], name), 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _schema, channel, _message, decoded in reader.iter_decoded_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.topic == CONTROLLER:
                    trajectories.append(decoded)
    for topic in ('/body_tracking_data', '/human/skeleton', '/human/occupancy',
                  '/human/costmap_grid', '/joint_states', '/stomp_planner/status'):
        assert counts.get(topic, 0) > 0, (topic, counts)
    # A -> B, back to A, A -> B with the intrusion (a pause: a stop and a resume, or a replan)
    assert len(trajectories) >= 4
    traj = trajectories[0]
    assert list(traj.joint_names) == list(ur_joint_names(''))
    assert len(traj.points) == summary['trajectory_points']
    assert list(traj.points[-1].velocities) == [0.0] * 6
    # mock_ur_controller executed it: the arm ends at the last point, and the recorded
    # /joint_states (the controller's) went from the first point to the last
    ex = summary['execution']
    assert summary['executed'] and ex['state'] == 'succeeded' and ex['rejected'] == 0, ex
    np.testing.assert_allclose(ex['final_positions'], traj.points[-1].positions, atol=1e-6)
    assert 'executed     : mock_ur_controller succeeded, arm at the last point' in proc.stdout

    # The intrusion leg (back to A, then A -> B while the reach bag's person reaches in):
    # the planner reacted, the arm kept its distance while it moved, the goal was reached.
    # Checked again here from the recorded session, independently of the demo's own numbers.
    r = summary['intrusion']
    assert r is not None and r['monitor'] is True
    assert r['protected'] and r['problems'] == [], r['problems']
    sep = r['separation_distance']
    assert sep == 0.15
    assert r['predicted_clearance'] < sep       # the person did reach into the planned path
    states = [e['state'] for e in r['events']]
    assert {'replanned', 'paused'} & set(states), states
    reacted = [e for e in r['events'] if e['state'] in ('replanned', 'paused')]
    assert all(isinstance(e['separation'], float) for e in reacted), reacted
    if 'paused' in states:
        assert 'resumed' in states[states.index('paused'):], states
    assert states[-1] == 'succeeded' and r['goal_reached']
    assert r['min_separation'] >= sep and r['joint_states_with_body'] > 0
    for line in ('intrusion    : right hand of trial_00', 'min separation:',
                 'goal reached : yes', 'protected    : yes'):
        assert line in proc.stdout, line
    assert re.search(r'planner      : t = [0-9.]+ s (paused|replanned) +separation [0-9.]+ m',
                     proc.stdout), proc.stdout[-3000:]
    _check_session_separation(summary['session'], sep)


def _check_session_separation(session, separation):
    """From the MCAP: the arm (joint_states) never closer than ``separation`` while it moved."""
    from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions, LiveHumans
    from hacoll_ros.core.robot.robot_model import RobotModel
    from hacoll_ros.core.maps.scene import Scene
    robot = RobotModel.from_scene(Scene.load(None))
    names = list(robot.joint_names)
    events = []
    for name in sorted(p for p in os.listdir(session) if p.endswith('.mcap')):
        with open(os.path.join(session, name), 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _s, channel, message, decoded in reader.iter_decoded_messages(
                    topics=['/joint_states', '/human/skeleton']):
                events.append((message.log_time, channel.topic, decoded))
    events.sort(key=lambda e: e[0])
    humans = LiveHumans(LiveHumanOptions(separation_distance=0.0, prediction_horizon=0.0))
    body_t, prev, least, with_body = None, None, np.inf, 0
    for t, topic, msg in events:
        if topic == '/human/skeleton':
            bodies = _bodies(msg)
            if bodies:
                humans.update(bodies, t * 1e-9, t * 1e-9)
                body_t = t
            continue
        q = np.array([msg.position[list(msg.name).index(n)] for n in names])
        moving = prev is not None and np.max(np.abs(q - prev[1])) / max(
            (t - prev[0]) * 1e-9, 1e-6) > 1e-3
        prev = (t, q)
        if moving and body_t is not None and t - body_t < 0.5e9:
            c, _ = humans.query(robot.sample_points(q[None]), robot.point_radii)
            least = min(least, float(c[0]))
            with_body += 1
    assert with_body > 0
    assert least >= separation - 0.01, f'the arm came within {least:.3f} m of the person'


def _bodies(msg):
    """Bodies of a human/skeleton cloud (fields x, y, z, body, joint), read with numpy."""
    kinds = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}
    dtype = np.dtype({'names': [f.name for f in msg.fields],
                      'formats': [('>' if msg.is_bigendian else '<') + kinds[f.datatype]
                                  for f in msg.fields],
                      'offsets': [f.offset for f in msg.fields], 'itemsize': msg.point_step})
    pts = np.frombuffer(bytes(msg.data), dtype=dtype, count=msg.width * msg.height)
    out = {}
    for row in pts:
        out.setdefault(int(row['body']), np.full((32, 3), np.nan))[int(row['joint'])] = (
            row['x'], row['y'], row['z'])
    return out


@pytest.mark.slow
def test_demo_without_monitoring_says_the_person_was_not_protected(tmp_path):
    """
    The intrusion leg with monitor false: no reaction, the demo exits 1 and says why.

    Slow (a second full demo, ~50 CPU-s); in `make test` the same reach without monitoring is
    test_monitoring's test_without_monitoring_the_same_reach_intrudes, and the demo's verdict
    on a protected leg is test_demo_end_to_end.
    """
    out = tmp_path / 'demo'
    proc = subprocess.run(
        [sys.executable, '-m', 'hacoll_ros.cli', 'demo', '--trials', '0', '--rate', '5',
         '--no-monitor', '-o', str(out), '--domain-id', os.environ['ROS_DOMAIN_ID'],
         '--timeout', '200'], capture_output=True, text=True, timeout=260)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert '[demo] FAILED: the person was not protected' in proc.stdout, proc.stdout[-3000:]
    assert 'protected    : NO' in proc.stdout
    r = json.loads((out / 'summary.json').read_text())['intrusion']
    assert r['monitor'] is False and not r['protected']
    assert r['predicted_clearance'] < r['separation_distance']
    assert not [e for e in r['events'] if e['state'] in ('replanned', 'paused')]
    # the verdict rests on the planned path the person reached into; whether the arm also met
    # the hand depends on where it was when the hand came (timing on a busy machine): if it
    # did, that is reported as well
    assert any('reached into the path' in p for p in r['problems']), r['problems']
    if r['min_separation'] < r['separation_distance']:
        assert any('the arm came within' in p for p in r['problems']), r['problems']


def test_demo_builds_the_map_of_its_mode(tmp_path):
    """`hacoll demo --mode occ` plans in eq. (6): costmap_publisher gets the same preset."""
    import argparse

    import yaml

    from hacoll_ros.commands.demo import _demo_params
    for mode, preset in (('occ', 'occ'), ('occ_sdf', 'occ_sdf'), ('rrt', 'occ_sdf')):
        path = _demo_params(tmp_path, argparse.Namespace(mode=mode, seed=0))
        params = yaml.safe_load(path.read_text())
        assert params['stomp_planner']['ros__parameters']['mode'] == mode
        assert params['stomp_planner']['ros__parameters']['monitor'] is True
        assert params['costmap_publisher']['ros__parameters']['mode'] == preset
