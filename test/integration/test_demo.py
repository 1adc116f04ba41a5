"""The main job end to end: `hacoll demo` over real DDS, its files read back independently."""

import json
import os
import subprocess
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np

from hacoll_ros.ros.trajectory_conversions import ur_joint_names

CONTROLLER = '/scaled_joint_trajectory_controller/joint_trajectory'


def test_demo_end_to_end(tmp_path):
    out = tmp_path / 'demo'
    proc = subprocess.run(
        [sys.executable, '-m', 'hacoll_ros.cli', 'demo', '--trials', '0-1', '--rate', '2',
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
    assert len(trajectories) == 1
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


def test_demo_builds_the_map_of_its_mode(tmp_path):
    """`hacoll demo --mode occ` plans in eq. (6): costmap_publisher gets the same preset."""
    import argparse

    import yaml

    from hacoll_ros.commands.demo import _demo_params
    for mode, preset in (('occ', 'occ'), ('occ_sdf', 'occ_sdf'), ('rrt', 'occ_sdf')):
        path = _demo_params(tmp_path, argparse.Namespace(mode=mode, seed=0))
        params = yaml.safe_load(path.read_text())
        assert params['stomp_planner']['ros__parameters']['mode'] == mode
        assert params['costmap_publisher']['ros__parameters']['mode'] == preset
