"""skeleton_ingest as a real process: tracker messages in over DDS, /human/skeleton out.

The expected workspace positions are computed here independently of the core (scipy's
fixed-axis rotation), the camera-frame input is made from them with the inverse extrinsic.
"""

import json
import math

from geometry_msgs.msg import Pose, PoseArray
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from hacoll_ros.core.human.skeleton import get_profile, JOINT_INDEX
from hacoll_ros.ros.conversions import cloud_to_skeletons, ns_to_stamp, stamp_to_ns
from hacoll_ros.ros.qos import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS
from support.burst import publish_after_early, publish_burst
from support.markers import marker_array
from support.ros import (get_parameter, ros_node_fixture, set_parameters, spin_until, start_node,
                         stop_process, write_params)
from support.scenes import write_scene
from support.skeletons import plausible_skeleton

CAM_XYZ = [1.1, -0.4, 0.8]
CAM_RPY = [-2.0, 0.15, 0.7]


def _cam_to_world(p, xyz=CAM_XYZ, rpy=CAM_RPY):
    return Rotation.from_euler('xyz', rpy).apply(p) + np.asarray(xyz)


def _world_to_cam(p, xyz=CAM_XYZ, rpy=CAM_RPY):
    return Rotation.from_euler('xyz', rpy).inv().apply(np.asarray(p) - np.asarray(xyz))


def _scene(tmp_path):
    return write_scene(tmp_path / 'scene.yaml', origin=[-1.0, -1.0, -1.0], upper=[1.0, 1.0, 1.0],
                       resolution=0.1, camera={'frame': 'cam', 'xyz': CAM_XYZ, 'rpy': CAM_RPY})


class Probe:
    """Test-side DDS endpoints: tracker publishers, skeleton and stats subscribers."""

    def __init__(self, node):
        self.node = node
        self.markers = node.create_publisher(MarkerArray, 'markers_in', SENSOR_QOS)
        self.poses = node.create_publisher(PoseArray, 'poses_in', SENSOR_QOS)
        self.out = []
        self.stats = None
        self._subs = [
            node.create_subscription(PointCloud2, '/human/skeleton', self.out.append,
                                     SENSOR_QOS),
            node.create_subscription(String, '/skeleton_ingest/stats', self._on_stats,
                                     LATCHED_QOS),
        ]

    def _on_stats(self, msg):
        self.stats = json.loads(msg.data)

    def send(self, pub, msg, timeout=10.0):
        """Publish and wait until the node has counted the message."""
        before = self.stats['messages']
        pub.publish(msg)
        assert spin_until(self.node, lambda: self.stats['messages'] > before, timeout), \
            'node did not count the message'

    def settle(self, n_out, timeout=5.0):
        spin_until(self.node, lambda: len(self.out) >= n_out, timeout)
        spin_until(self.node, lambda: False, 0.3)  # let stragglers arrive
        return len(self.out)


ros_node = ros_node_fixture('test_skeleton_ingest')


@pytest.fixture(scope='module')
def ingest(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('ingest')
    params = write_params(tmp, 'skeleton_ingest', {
        'scene_file': str(_scene(tmp)), 'marker_topic': 'markers_in',
        'pose_topic': 'poses_in', 'pose_profile': 'openni', 'stats_period': 0.1,
        'log_throttle': 0.5})
    log = tmp / 'node.log'
    proc = start_node('skeleton_ingest', params_file=params, log_path=log)
    probe = Probe(ros_node)
    ok = spin_until(ros_node, lambda: probe.stats is not None
                    and probe.markers.get_subscription_count() > 0
                    and probe.poses.get_subscription_count() > 0
                    and probe._subs[0].get_publisher_count() > 0, 30.0)
    assert ok, f'node did not come up:\n{log.read_text()}'
    yield probe, proc, log
    assert proc.poll() is None, f'node died:\n{log.read_text()}'
    assert stop_process(proc) == 0, log.read_text()


def test_good_frames_come_out_transformed(ingest):
    probe, _, _ = ingest
    rng = np.random.default_rng(1)
    world = {3: plausible_skeleton(rng, [0.2, 0.5, 0.1]), 5: plausible_skeleton(rng, [0, 0, 0])}
    n0 = len(probe.out)
    stamp = 1_234_567_890_123
    probe.send(probe.markers, marker_array({k: _world_to_cam(v) for k, v in world.items()},
                                           'cam', stamp))
    assert probe.settle(n0 + 1) == n0 + 1
    msg = probe.out[-1]
    assert msg.header.frame_id == 'world'
    assert stamp_to_ns(msg.header.stamp) == stamp
    bodies = cloud_to_skeletons(msg)
    assert sorted(bodies) == [3, 5]
    for body_id, expected in world.items():
        np.testing.assert_allclose(bodies[body_id], expected, atol=1e-5)


def test_workspace_frame_passes_untransformed(ingest):
    probe, _, _ = ingest
    world = plausible_skeleton(np.random.default_rng(2), [0.1, -0.2, 0.3])
    n0 = len(probe.out)
    probe.send(probe.markers, marker_array({0: world}, 'world', 99))
    assert probe.settle(n0 + 1) == n0 + 1
    np.testing.assert_allclose(cloud_to_skeletons(probe.out[-1])[0], world, atol=1e-6)


def test_pose_array_with_profile(ingest):
    probe, _, _ = ingest
    profile = get_profile('openni')
    world = plausible_skeleton(np.random.default_rng(3), [0.0, 0.4, 0.0])
    canon = np.asarray(profile.canonical_index)
    cam = _world_to_cam(world[canon])
    n0 = len(probe.out)
    probe.send(probe.poses, _pose_array(cam))
    assert probe.settle(n0 + 1) == n0 + 1
    out = cloud_to_skeletons(probe.out[-1])[0]
    provided = ~np.isnan(out).any(axis=1)
    assert set(np.flatnonzero(provided)) == set(canon.tolist())
    np.testing.assert_allclose(out[canon], world[canon], atol=1e-5)


def test_bad_frames_rejected_and_counted_while_good_ones_flow(ingest):
    probe, _, _ = ingest
    rng = np.random.default_rng(4)
    good = plausible_skeleton(rng, [0.3, 0.3, 0.0])
    cam = _world_to_cam(good)
    nan = cam.copy()
    nan[JOINT_INDEX['elbow_left']] = np.nan
    inf = cam.copy()
    inf[JOINT_INDEX['pelvis'], 2] = math.inf
    long_bone = cam.copy()
    long_bone[JOINT_INDEX['hand_right']] += [1.5, 0.0, 0.0]
    before = dict(probe.stats['rejected'])
    dropped0 = probe.stats['joints_dropped']['non_finite']
    accepted0, empty0 = probe.stats['accepted'], probe.stats['empty_messages']
    n0 = len(probe.out)
    sequence = [
        (marker_array({1: nan}, 'cam', 10), 10),    # a NaN joint drops only that joint
        (marker_array({1: cam}, 'cam', 11), 11),
        (marker_array({1: cam}, 'some_other_frame', 12), None),
        (marker_array({1: cam}, 'cam', 13, skip={(1, JOINT_INDEX['head'])}), None),
        (marker_array({1: long_bone}, 'cam', 14), None),
        (MarkerArray(), 'now'),     # nobody in view: an empty frame, stamped now (no header)
        (marker_array({1: inf}, 'cam', 15), None),
        (marker_array({1: cam, 2: nan}, 'cam', 16), 16),
    ]
    t0 = probe.node.get_clock().now().nanoseconds
    for msg, _ in sequence:
        probe.send(probe.markers, msg)
    expected_stamps = [s for _, s in sequence if s is not None]
    assert probe.settle(n0 + len(expected_stamps)) == n0 + len(expected_stamps)
    out = probe.out[n0:]
    empty = [m for m in out if not cloud_to_skeletons(m)]
    assert len(empty) == 1 and t0 <= stamp_to_ns(empty[0].header.stamp) \
        <= probe.node.get_clock().now().nanoseconds
    out = [m for m in out if m is not empty[0]]
    assert [stamp_to_ns(m.header.stamp) for m in out] == [s for s in expected_stamps
                                                          if s != 'now']
    elbow = JOINT_INDEX['elbow_left']
    for m, bodies_in in zip(out, ([1], [1], [1, 2])):
        bodies = cloud_to_skeletons(m)
        assert sorted(bodies) == bodies_in
        for body_id, joints in bodies.items():
            kept = np.ones(len(good), bool)
            if (stamp_to_ns(m.header.stamp), body_id) in ((10, 1), (16, 2)):
                kept[elbow] = False
            assert np.all(np.isnan(joints[~kept]))
            np.testing.assert_allclose(joints[kept], good[kept], atol=1e-5)
    spin_until(probe.node, lambda: probe.stats['accepted'] == accepted0 + 4, 3.0)
    stats = probe.stats
    delta = {k: stats['rejected'][k] - before[k] for k in before}
    assert delta == {'non_finite': 1, 'wrong_frame': 1, 'missing_joints': 1, 'bone_length': 1,
                     'empty': 0, 'outside_grid': 0, 'no_links': 0, 'no_confidence': 0}
    assert stats['joints_dropped']['non_finite'] - dropped0 == 2
    assert stats['empty_messages'] - empty0 == 1
    assert stats['accepted'] - accepted0 == 4


def test_bad_parameters_refused_with_reason(ingest, ros_node):
    probe, _, _ = ingest
    cases = {
        'max_bone_length': (-1.0, 'max_bone_length'),
        'max_joint_speed': (-1.0, 'max_joint_speed'),
        'min_confidence': (1.5, 'min_confidence'),
        'track_timeout': (0.0, 'track_timeout'),
        'min_bone_length': (0.9, 'bone lengths'),
        'camera_quat': ([0.0, 0.0, 0.0, 0.0], 'non-zero'),
        'camera_xyz': ([1.0, 2.0], '3 finite'),
        'camera_frame': ('', 'empty'),
        'required_joints': (['head', 'tail'], 'tail'),
        'marker_topic': ('elsewhere', 'read-only'),
    }
    for name, (value, words) in cases.items():
        result, = set_parameters(ros_node, 'skeleton_ingest', {name: value})
        assert not result.successful, name
        assert words in result.reason, (name, result.reason)
    assert get_parameter(ros_node, 'skeleton_ingest', 'max_bone_length') == 0.8
    # The node still works with its old values, and a good change takes effect.
    world = plausible_skeleton(np.random.default_rng(5), [0.0, 0.0, 0.2])
    new_xyz = [0.0, 0.0, 1.0]
    result, = set_parameters(ros_node, 'skeleton_ingest', {'camera_xyz': new_xyz})
    assert result.successful, result.reason
    n0 = len(probe.out)
    probe.send(probe.markers, marker_array({4: world}, 'cam', 77))
    assert probe.settle(n0 + 1) == n0 + 1
    np.testing.assert_allclose(cloud_to_skeletons(probe.out[-1])[4],
                               _cam_to_world(world, xyz=new_xyz), atol=1e-5)
    result, = set_parameters(ros_node, 'skeleton_ingest', {'camera_xyz': CAM_XYZ})
    assert result.successful


@pytest.mark.parametrize('name, value', [('max_bone_length', -2.0), ('queue_depth', 0)])
def test_bad_start_parameter_exits_with_reason(tmp_path, name, value):
    params = write_params(tmp_path, 'skeleton_ingest', {'scene_file': str(_scene(tmp_path)),
                                                        name: value})
    log = tmp_path / 'bad.log'
    proc = start_node('skeleton_ingest', params_file=params, log_path=log)
    try:
        assert proc.wait(30) == 1
    finally:
        stop_process(proc)
    assert name in log.read_text()


def _pose_array(cam_positions, frame='cam', stamp_ns=5_000):
    msg = PoseArray()
    msg.header.frame_id = frame
    msg.header.stamp = ns_to_stamp(stamp_ns)
    for p in cam_positions:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
        pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


@pytest.mark.parametrize('raw, depth, rate, poses', [
    (True, 100, 300.0, False), (False, 100, 300.0, False), (True, 1, None, False),
    (True, 100, 300.0, True), (True, 1, None, True)],
    ids=['raw-300Hz', 'rclpy-300Hz', 'raw-depth1-flood', 'poses-300Hz', 'poses-depth1-flood'])
def test_burst_is_received_or_counted_lost(tmp_path, ros_node, raw, depth, rate, poses):
    """N MarkerArrays (or PoseArrays) at a high rate from a reliable publisher.

    received + lost == published: the PoseArray input honours queue_depth and counts its
    losses like the MarkerArray input.
    """
    name = 'burst_ingest'
    params = write_params(tmp_path, name, {
        'scene_file': str(_scene(tmp_path)), 'marker_topic': '' if poses else 'burst_in',
        'pose_topic': 'burst_in' if poses else '', 'pose_profile': 'openni',
        'output_topic': '/burst/skeleton', 'queue_depth': depth, 'raw_markers': raw,
        'stats_period': 0.05,
        'max_joint_speed': 0.0})  # the frames are unrelated random people 1 ns apart
    log = tmp_path / 'burst.log'
    proc = start_node('skeleton_ingest', '-r', f'__node:={name}', params_file=params,
                      log_path=log)
    pub = ros_node.create_publisher(PoseArray if poses else MarkerArray, 'burst_in',
                                    COMMAND_QOS)
    stats = {}
    sub = ros_node.create_subscription(String, f'/{name}/stats',
                                       lambda m: stats.update(json.loads(m.data)), LATCHED_QOS)
    rng = np.random.default_rng(6)
    canon = np.asarray(get_profile('openni').canonical_index)
    if poses:
        frames = [serialize_message(_pose_array(
            _world_to_cam(plausible_skeleton(rng, [0.1, 0.2, 0.0])[canon]), 'cam', 1000 + k))
            for k in range(20)]
    else:
        frames = [serialize_message(marker_array(
            {1: _world_to_cam(plausible_skeleton(rng, [0.1, 0.2, 0.0]))}, 'cam', 1000 + k))
            for k in range(20)]
    try:
        assert spin_until(ros_node, lambda: bool(stats) and pub.get_subscription_count() > 0,
                          30.0), log.read_text()
        burst = publish_burst(ros_node, pub, frames, stats, 600, rate)
        base = burst.base
        received = stats['messages'] - base['messages']
        lost = stats['lost'] - base['lost']
        assert received + lost == burst.sent, (stats, base, burst.sent)
        assert stats['loss_untracked'] == base['loss_untracked']
        which = 'poses' if poses else 'markers'
        assert stats['loss_by_input'][which]['lost'] == stats['lost']
        assert stats['malformed'] == 0
        assert stats['accepted'] - base['accepted'] == received  # one good body per message
        if rate is None:
            assert lost > 0  # a depth-1 queue cannot hold a flood: the loss is visible
            assert spin_until(ros_node, lambda: 'message(s) lost before publication'
                              in log.read_text(), 5.0), log.read_text()
        assert proc.poll() is None, log.read_text()
    finally:
        ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(pub)
        assert stop_process(proc) == 0, log.read_text()


def test_malformed_bytes_are_counted_and_good_frames_still_flow(ingest):
    """Raw bytes that are no MarkerArray (truncated, bad count) reach the fast reader."""
    probe, proc, log = ingest
    good = marker_array({2: plausible_skeleton(np.random.default_rng(7), [0, 0, 0])},
                        'world', 4242)
    data = serialize_message(good)
    malformed0 = probe.stats['malformed']
    for bad in (data[:len(data) // 2], b'\x00\x01\x00\x00\xff\xff\xff\xff',
                b'\x00\x09\x00\x00' + data[4:]):
        probe.send(probe.markers, bad)
    spin_until(probe.node, lambda: probe.stats['malformed'] == malformed0 + 3, 3.0)
    assert probe.stats['malformed'] == malformed0 + 3
    n0 = len(probe.out)
    probe.send(probe.markers, data)
    assert probe.settle(n0 + 1) == n0 + 1
    assert stamp_to_ns(probe.out[-1].header.stamp) == 4242
    assert proc.poll() is None, log.read_text()


def test_pose_array_nan_joint_is_published_missing_and_counted(ingest):
    probe, _, _ = ingest
    profile = get_profile('openni')
    world = plausible_skeleton(np.random.default_rng(6), [0.1, 0.3, 0.0])
    canon = np.asarray(profile.canonical_index)
    cam = _world_to_cam(world[canon])
    cam[profile.joints.index('left_elbow')] = np.nan          # the tracker lost this joint
    dropped0, accepted0 = probe.stats['joints_dropped']['non_finite'], probe.stats['accepted']
    n0 = len(probe.out)
    probe.send(probe.poses, _pose_array(cam, 'cam', 50_000_000_000))
    assert probe.settle(n0 + 1) == n0 + 1
    out = cloud_to_skeletons(probe.out[-1])[0]
    provided = set(np.flatnonzero(~np.isnan(out).any(axis=1)).tolist())
    assert provided == set(canon.tolist()) - {JOINT_INDEX['elbow_left']}
    kept = [i for i in canon if i != JOINT_INDEX['elbow_left']]
    np.testing.assert_allclose(out[kept], world[kept], atol=1e-5)
    assert spin_until(probe.node, lambda: probe.stats['accepted'] == accepted0 + 1, 3.0)
    assert probe.stats['joints_dropped']['non_finite'] - dropped0 == 1


def test_max_joint_speed_parameter_takes_effect(ingest, ros_node):
    probe, _, _ = ingest
    world = plausible_skeleton(np.random.default_rng(7), [0.0, 0.2, 0.1])
    moved = world.copy()
    hand = JOINT_INDEX['hand_left']
    moved[hand] += [0.0, 0.0, 0.2]                  # 0.2 m in 0.1 s: 2 m/s
    t0 = 200_000_000_000

    def send_pair(t, expect_hand):
        speed0 = probe.stats['joints_dropped']['speed']
        n0 = len(probe.out)
        probe.send(probe.markers, marker_array({9: _world_to_cam(world)}, 'cam', t))
        probe.send(probe.markers, marker_array({9: _world_to_cam(moved)}, 'cam', t + 10 ** 8))
        assert probe.settle(n0 + 2) == n0 + 2
        out = cloud_to_skeletons(probe.out[-1])[9]
        assert np.isnan(out[hand]).any() != expect_hand
        assert spin_until(probe.node, lambda: probe.stats['joints_dropped']['speed']
                          == speed0 + (0 if expect_hand else 1), 3.0)

    assert get_parameter(ros_node, 'skeleton_ingest', 'max_joint_speed') == 5.0
    send_pair(t0, expect_hand=True)                 # 2 m/s is plausible at 5 m/s
    result, = set_parameters(ros_node, 'skeleton_ingest', {'max_joint_speed': 0.5})
    assert result.successful, result.reason
    send_pair(t0 + 5 * 10 ** 9, expect_hand=False)  # at 0.5 m/s the hand is dropped
    result, = set_parameters(ros_node, 'skeleton_ingest', {'max_joint_speed': 5.0})
    assert result.successful, result.reason


def test_duplicate_ids_and_joint_indices_beyond_the_profile_counted(ingest):
    """A copy of body 4 50 m away under the same ids: dropped whole and counted, body 2 flows."""
    probe, _, _ = ingest
    rng = np.random.default_rng(8)
    good = plausible_skeleton(rng, [0.2, 0.1, 0.0])
    other = plausible_skeleton(rng, [-0.3, 0.1, 0.0])
    msg = marker_array({2: _world_to_cam(good), 4: _world_to_cam(other)}, 'cam', 808)
    copy = marker_array({4: _world_to_cam(other + [50.0, 0.0, 0.0])}, 'cam', 808)
    msg.markers.extend(copy.markers)                       # all 32 ids of body 4 twice
    beyond = marker_array({2: _world_to_cam(good[:1])}, 'cam', 808).markers[0]
    beyond.id = 2 * 100 + 45                               # no joint 45 in azure_kinect
    msg.markers.append(beyond)
    decode0 = dict(probe.stats['decode'])
    n0 = len(probe.out)
    probe.send(probe.markers, msg)
    assert probe.settle(n0 + 1) == n0 + 1
    bodies = cloud_to_skeletons(probe.out[-1])
    assert list(bodies) == [2]
    np.testing.assert_allclose(bodies[2], good, atol=1e-5)
    # body 4 alone flows; body 4 given twice (nothing else) is not counted as "empty"
    empty0 = probe.stats['empty_messages']
    alone = marker_array({4: _world_to_cam(other)}, 'cam', 809)
    probe.send(probe.markers, alone)
    twice = marker_array({4: _world_to_cam(other)}, 'cam', 810)
    twice.markers.extend(alone.markers)
    probe.send(probe.markers, twice)
    assert spin_until(probe.node, lambda: probe.stats['decode'].get('duplicate_bodies', 0)
                      == decode0.get('duplicate_bodies', 0) + 2, 5.0), probe.stats
    delta = {k: v - decode0.get(k, 0) for k, v in probe.stats['decode'].items()
             if v != decode0.get(k, 0)}           # a counter an earlier test left is not new
    assert delta == {'duplicate_markers': 64, 'duplicate_bodies': 2,
                     'joint_index_out_of_range': 1}, probe.stats['decode']
    assert probe.stats['empty_messages'] == empty0
    assert probe.settle(n0 + 2) == n0 + 2                  # only the lone body 4 flowed
    assert list(cloud_to_skeletons(probe.out[-1])) == [4]


def test_extra_poses_counted_body_kept(ingest):
    probe, _, _ = ingest
    profile = get_profile('openni')
    canon = np.asarray(profile.canonical_index)
    world = plausible_skeleton(np.random.default_rng(9), [0.0, -0.3, 0.0])
    cam = _world_to_cam(world[canon])
    msg = _pose_array(np.concatenate([cam, cam[:5] + 3.0]))    # 20 poses, profile has 15
    extra0 = probe.stats['decode'].get('extra_poses', 0)
    n0 = len(probe.out)
    probe.send(probe.poses, msg)
    assert probe.settle(n0 + 1) == n0 + 1
    np.testing.assert_allclose(cloud_to_skeletons(probe.out[-1])[0][canon], world[canon],
                               atol=1e-5)
    assert spin_until(probe.node, lambda: probe.stats['decode'].get('extra_poses', 0)
                      == extra0 + 5, 3.0), probe.stats


def test_stamp_nanosec_out_of_range_refused_on_both_inputs(ingest):
    probe, proc, log = ingest
    world = plausible_skeleton(np.random.default_rng(10), [0.0, 0.0, 0.0])
    markers = marker_array({1: _world_to_cam(world)}, 'cam', 1_000)
    markers.markers[3].header.stamp.nanosec = 1_000_000_000
    canon = np.asarray(get_profile('openni').canonical_index)
    poses = _pose_array(_world_to_cam(world[canon]))
    poses.header.stamp.nanosec = 2**32 - 1
    malformed0 = probe.stats['malformed']
    invalid0 = probe.stats['decode'].get('invalid_stamp', 0)
    n0 = len(probe.out)
    probe.send(probe.markers, serialize_message(markers))   # raw path
    probe.send(probe.poses, poses)
    assert spin_until(probe.node, lambda: probe.stats['malformed'] == malformed0 + 2, 3.0)
    assert probe.stats['decode']['invalid_stamp'] == invalid0 + 2
    assert probe.settle(n0) == n0                            # nothing published
    assert 'nanosec 1000000000 is not below 1e9' in log.read_text()


@pytest.mark.parametrize('poses', [False, True], ids=['markers', 'poses'])
def test_messages_before_the_first_received_counted(tmp_path, ros_node, poses):
    """A publisher that sent 6 messages before the node existed: lost_before_first >= 6."""
    name = 'early_ingest'
    topic = 'early_in'
    rng = np.random.default_rng(11)
    world = plausible_skeleton(rng, [0.1, 0.0, 0.0])
    canon = np.asarray(get_profile('openni').canonical_index)
    msg = (_pose_array(_world_to_cam(world[canon])) if poses
           else marker_array({1: _world_to_cam(world)}, 'cam', 5))
    pub = ros_node.create_publisher(PoseArray if poses else MarkerArray, topic, COMMAND_QOS)
    for _ in range(6):
        pub.publish(msg)                                      # nobody listens yet
    sent = 6
    params = write_params(tmp_path, name, {
        'scene_file': str(_scene(tmp_path)), 'marker_topic': '' if poses else topic,
        'pose_topic': topic if poses else '', 'pose_profile': 'openni',
        'output_topic': '/early/skeleton', 'stats_period': 0.05})
    log = tmp_path / 'early.log'
    proc = start_node('skeleton_ingest', '-r', f'__node:={name}', params_file=params,
                      log_path=log)
    stats = {}
    sub = ros_node.create_subscription(String, f'/{name}/stats',
                                       lambda m: stats.update(json.loads(m.data)), LATCHED_QOS)
    try:
        sent = publish_after_early(ros_node, pub, msg, stats, sent, log)
        assert stats['lost_before_first'] >= 6
        which = 'poses' if poses else 'markers'
        assert stats['loss_by_input'][which]['lost_before_first'] == stats['lost_before_first']
        assert spin_until(ros_node, lambda: f'first message received on /{topic} is '
                          'publication #' in log.read_text(), 5.0), log.read_text()
    finally:
        ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(pub)
        assert stop_process(proc) == 0, log.read_text()
