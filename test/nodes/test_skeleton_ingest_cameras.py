"""skeleton_ingest with the one scene loader: several cameras, wrong frames named, bad scenes.

The expected workspace positions come from scipy's fixed-axis rotation and quaternions, not
from the core's transforms.
"""

import json

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from hacoll_ros.ros.conversions import cloud_to_skeletons
from hacoll_ros.ros.qos import LATCHED_QOS, SENSOR_QOS
from support.markers import marker_array
from support.ros import (get_parameter, ros_node_fixture, spin_until, start_node, stop_process,
                         write_params)
from support.skeletons import plausible_skeleton

CAM_A = {'frame_id': 'cam_a', 'xyz': [1.1, -0.4, 0.8], 'rpy': [-2.0, 0.15, 0.7]}
QUAT_B = Rotation.from_euler('xyz', [-1.9, 0.0, -2.4]).as_quat().tolist()
CAM_B = {'frame_id': 'cam_b', 'xyz': [-0.9, 0.7, 1.0], 'quat': QUAT_B}


def _rot(cam):
    if 'rpy' in cam:
        return Rotation.from_euler('xyz', cam['rpy'])
    return Rotation.from_quat(cam['quat'])


def to_cam(p, cam):
    return _rot(cam).inv().apply(np.asarray(p) - np.asarray(cam['xyz']))


def write_scene(path, **scene):
    doc = {'frame': 'world',
           'grid': {'origin': [-1.0, -1.0, -1.0], 'upper': [1.0, 1.0, 1.0], 'resolution': 0.1},
           **scene}
    path.write_text(yaml.safe_dump({'scene': doc}))
    return path


ros_node = ros_node_fixture('test_skeleton_ingest_cameras')


@pytest.fixture(scope='module')
def ingest(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('ingest_cams')
    scene = write_scene(tmp / 'scene.yaml', cameras=[CAM_A, CAM_B])
    params = write_params(tmp, 'skeleton_ingest', {
        'scene_file': str(scene), 'marker_topic': 'cams_in', 'stats_period': 0.1,
        'log_throttle': 0.1})
    log = tmp / 'node.log'
    proc = start_node('skeleton_ingest', params_file=params, log_path=log)
    out, stats = [], {}
    pub = ros_node.create_publisher(MarkerArray, 'cams_in', SENSOR_QOS)
    subs = [ros_node.create_subscription(PointCloud2, '/human/skeleton', out.append,
                                         SENSOR_QOS),
            ros_node.create_subscription(String, '/skeleton_ingest/stats',
                                         lambda m: stats.update(json.loads(m.data)),
                                         LATCHED_QOS)]
    ok = spin_until(ros_node, lambda: bool(stats) and pub.get_subscription_count() > 0
                    and subs[0].get_publisher_count() > 0, 30.0)
    assert ok, f'node did not come up:\n{log.read_text()}'
    yield pub, out, stats, proc, log
    assert proc.poll() is None, f'node died:\n{log.read_text()}'
    assert stop_process(proc) == 0, log.read_text()


def test_bodies_from_two_cameras_are_accepted_and_a_third_frame_is_named(ingest, ros_node):
    pub, out, stats, _, log = ingest
    rng = np.random.default_rng(5)
    world = {1: plausible_skeleton(rng, [0.2, 0.1, 0.0]), 2: plausible_skeleton(rng, [0, 0, 0])}
    for k, (cam, body) in enumerate(((CAM_A, 1), (CAM_B, 2))):
        n0 = len(out)
        pub.publish(marker_array({body: to_cam(world[body], cam)}, cam['frame_id'], 10 + k))
        assert spin_until(ros_node, lambda: len(out) > n0, 10.0), log.read_text()
        bodies = cloud_to_skeletons(out[-1])
        assert out[-1].header.frame_id == 'world' and sorted(bodies) == [body]
        np.testing.assert_allclose(bodies[body], world[body], atol=1e-5)
    pub.publish(marker_array({3: to_cam(world[1], CAM_A)}, 'cam_c', 20))
    assert spin_until(ros_node, lambda: stats.get('wrong_frames') == {'cam_c': 1}, 10.0), stats
    assert stats['accepted'] == 2 and stats['rejected']['wrong_frame'] == 1
    assert stats['frames_seen'] == {'cam_a': 1, 'cam_b': 1, 'cam_c': 1}
    assert stats['expected_frames'] == ['cam_a', 'cam_b', 'world']
    assert spin_until(ros_node, lambda: "'cam_c' (1)" in log.read_text(), 10.0)
    text = log.read_text()
    assert 'wrong_frame' in text and "'cam_a', 'cam_b'" in text


def test_camera_parameters_describe_the_scene_cameras(ingest, ros_node):
    assert get_parameter(ros_node, 'skeleton_ingest', 'camera_frame') == 'cam_a'
    assert get_parameter(ros_node, 'skeleton_ingest', 'camera_rpy') == CAM_A['rpy']
    extra, = get_parameter(ros_node, 'skeleton_ingest', 'extra_cameras')
    parts = extra.split()
    assert parts[0] == 'cam_b'
    np.testing.assert_allclose([float(v) for v in parts[1:4]], CAM_B['xyz'])
    q = np.array([float(v) for v in parts[4:]])
    assert abs(abs(q @ np.asarray(QUAT_B)) - 1.0) < 1e-9      # same rotation (up to sign)


def test_single_camera_params_override_the_first_camera(tmp_path, ros_node):
    scene = write_scene(tmp_path / 'scene.yaml', camera={'frame': 'old', 'xyz': [0, 0, 0]})
    cam = {'frame_id': 'cam_q', 'xyz': [0.5, 0.2, 1.0], 'quat': QUAT_B}
    params = write_params(tmp_path, 'skeleton_ingest', {
        'scene_file': str(scene), 'marker_topic': 'q_in', 'camera_frame': 'cam_q',
        'camera_xyz': cam['xyz'], 'camera_quat': QUAT_B, 'stats_period': 0.1,
        'output_topic': '/q/skeleton'})
    log = tmp_path / 'q.log'
    proc = start_node('skeleton_ingest', params_file=params, log_path=log)
    out = []
    pub = ros_node.create_publisher(MarkerArray, 'q_in', SENSOR_QOS)
    sub = ros_node.create_subscription(PointCloud2, '/q/skeleton', out.append, SENSOR_QOS)
    try:
        assert spin_until(ros_node, lambda: pub.get_subscription_count() > 0
                          and sub.get_publisher_count() > 0, 30.0), log.read_text()
        world = plausible_skeleton(np.random.default_rng(2), [0.0, 0.3, 0.1])
        msg = marker_array({4: to_cam(world, cam)}, 'cam_q', 5)
        assert spin_until(ros_node, lambda: (pub.publish(msg), bool(out))[1], 15.0), \
            log.read_text()
        np.testing.assert_allclose(cloud_to_skeletons(out[-1])[4], world, atol=1e-5)
    finally:
        ros_node.destroy_publisher(pub)
        ros_node.destroy_subscription(sub)
        assert stop_process(proc) == 0, log.read_text()


@pytest.mark.parametrize('scene, key', [
    ({'camera': {'frame': 'cam', 'xyz': [0, 0, 0], 'quatt': [0, 0, 0, 1]}}, 'scene.camera.quatt'),
    ({'gird': {}}, 'scene.gird'),
    ({'cameras': [{'frame_id': 'a', 'rpy': [0, 0, 0], 'quat': [0, 0, 0, 1]}]}, 'rpy or as quat'),
])
def test_a_bad_scene_stops_the_node_with_file_and_key(tmp_path, scene, key):
    path = write_scene(tmp_path / 'bad_scene.yaml', **scene)
    params = write_params(tmp_path, 'skeleton_ingest', {'scene_file': str(path)})
    log = tmp_path / 'bad.log'
    proc = start_node('skeleton_ingest', params_file=params, log_path=log)
    try:
        assert proc.wait(30) == 1
    finally:
        stop_process(proc)
    text = log.read_text()
    assert str(path) in text and key in text
