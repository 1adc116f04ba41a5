"""Decoding MarkerArray / PoseArray skeletons from rclpy and rosbags messages alike."""

import numpy as np
import pytest
from geometry_msgs.msg import Pose, PoseArray
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore
from visualization_msgs.msg import Marker, MarkerArray

from hacoll_ros.core.errors import SkeletonError
from hacoll_ros.core.human.skeleton import get_profile, neutral_skeleton, SkeletonProfile
from hacoll_ros.io.skeleton_decode import (bodies_from_marker_array, bodies_from_pose_array,
                                           decode_message, group_markers, InvalidStampError,
                                           stamp_to_ns)

AZURE = get_profile('azure_kinect')


def marker_array(bodies, frame='depth_camera_link', sec=12, nanosec=345, action=Marker.ADD,
                 marker_type=Marker.SPHERE):
    msg = MarkerArray()
    for body_id, joints in bodies.items():
        for j, xyz in enumerate(joints):
            m = Marker()
            m.header.frame_id = frame
            m.header.stamp.sec = sec
            m.header.stamp.nanosec = nanosec
            m.id = body_id * 100 + j
            m.type = marker_type
            m.action = action
            m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in xyz)
            m.pose.orientation.w = 1.0
            msg.markers.append(m)
    return msg


def to_rosbags(msg, msgtype):
    store = get_typestore(Stores.ROS2_JAZZY)
    return store.deserialize_cdr(bytes(serialize_message(msg)), msgtype)


@pytest.mark.parametrize('via_rosbags', [False, True])
def test_marker_array_several_bodies(via_rosbags):
    s1, s2 = neutral_skeleton(), neutral_skeleton([1.0, 0.0, 0.0])
    msg = marker_array({3: s1, 7: s2})
    if via_rosbags:
        msg = to_rosbags(msg, 'visualization_msgs/msg/MarkerArray')
    bodies = bodies_from_marker_array(msg, AZURE)
    assert [b.body_id for b in bodies] == [3, 7]
    np.testing.assert_allclose(bodies[0].positions, s1)
    np.testing.assert_allclose(bodies[1].positions, s2)
    assert bodies[0].frame_id == 'depth_camera_link'
    assert bodies[0].stamp_ns == 12_000_000_345
    assert bodies[0].provided.all()


def test_marker_array_partial_body_and_ignored_markers():
    s = neutral_skeleton()
    msg = marker_array({0: s[:10]})
    extra = marker_array({0: s[:1]}, action=Marker.DELETEALL)
    msg.markers.extend(extra.markers)
    bad = Marker()
    bad.id = 45                      # joint 45 does not exist in a 32-joint profile
    msg.markers.append(bad)
    cube = marker_array({0: [s[10]]}, marker_type=Marker.CUBE).markers[0]
    cube.id = 10
    msg.markers.append(cube)         # any marker type with a pose is accepted
    stats = {}
    (body,) = bodies_from_marker_array(msg, AZURE, stats)
    assert body.provided.sum() == 11 and body.provided[:11].all()
    assert np.all(np.isnan(body.positions[11:]))
    assert stats == {'ignored_markers': 1, 'joint_index_out_of_range': 1}


def test_marker_array_mixed_frames():
    s = neutral_skeleton()
    msg = marker_array({0: s[:2], 1: s[:2]})
    other = marker_array({0: s[2:3]}, frame='other').markers[0]
    other.id = 2
    msg.markers.append(other)
    stats = {}
    bodies = bodies_from_marker_array(msg, AZURE, stats)
    assert [(b.body_id, b.frame_id) for b in bodies] == [
        (0, '<mixed>'), (1, 'depth_camera_link')]
    assert stats == {}


@pytest.mark.parametrize('via_rosbags', [False, True])
def test_duplicate_marker_ids_drop_the_body_and_are_counted(via_rosbags):
    """A second copy of body 4 50 m away: body 4 is dropped whole, body 2 still flows."""
    s = neutral_skeleton()
    msg = marker_array({2: s, 4: s})
    copy = marker_array({4: s + [50.0, 0.0, 0.0]})
    msg.markers.extend(copy.markers[:5])       # ids 400..404 a second time
    if via_rosbags:
        msg = to_rosbags(msg, 'visualization_msgs/msg/MarkerArray')
    stats = {}
    bodies = bodies_from_marker_array(msg, AZURE, stats)
    assert [b.body_id for b in bodies] == [2]
    np.testing.assert_allclose(bodies[0].positions, s)
    assert stats == {'duplicate_markers': 5, 'duplicate_bodies': 1}


def test_joint_index_beyond_profile_counted_rest_of_body_kept():
    openni = get_profile('openni')              # 15 joints: ids 15..31 of an Azure body
    s = neutral_skeleton()
    stats = {}
    (body,) = bodies_from_marker_array(marker_array({1: s}), openni, stats)
    assert body.provided.all()
    np.testing.assert_allclose(body.positions, s[:15])
    assert stats == {'joint_index_out_of_range': 32 - 15}


@pytest.mark.parametrize('via_rosbags', [False, True])
def test_marker_stamp_with_nanosec_out_of_range_refused(via_rosbags):
    msg = marker_array({0: neutral_skeleton()}, nanosec=999_999_999)
    stats = {}
    assert len(bodies_from_marker_array(msg, AZURE, stats)) == 1 and stats == {}
    msg.markers[7].header.stamp.nanosec = 1_000_000_000
    if via_rosbags:
        msg = to_rosbags(msg, 'visualization_msgs/msg/MarkerArray')
    with pytest.raises(InvalidStampError, match='marker 7: nanosec 1000000000'):
        bodies_from_marker_array(msg, AZURE, stats)
    assert stats == {'invalid_stamp': 1}
    assert issubclass(InvalidStampError, SkeletonError)


def test_pose_array_stamp_with_nanosec_out_of_range_refused():
    msg = PoseArray()
    msg.poses = [Pose() for _ in range(32)]
    msg.header.stamp.nanosec = 4_000_000_000
    stats = {}
    with pytest.raises(InvalidStampError, match='PoseArray header'):
        decode_message(msg, AZURE, stats)
    assert stats == {'invalid_stamp': 1}


def test_empty_and_delete_only_messages_give_no_body():
    assert bodies_from_marker_array(MarkerArray(), AZURE) == []
    msg = marker_array({0: neutral_skeleton()}, action=Marker.DELETE)
    assert bodies_from_marker_array(msg, AZURE) == []
    assert bodies_from_pose_array(PoseArray(), AZURE) == []


@pytest.mark.parametrize('via_rosbags', [False, True])
def test_pose_array(via_rosbags):
    profile = get_profile('openni')
    pos = np.arange(45, dtype=float).reshape(15, 3) / 10
    msg = PoseArray()
    msg.header.frame_id = 'openni_depth_frame'
    msg.header.stamp.sec = 2
    for xyz in pos[:14]:
        p = Pose()
        p.position.x, p.position.y, p.position.z = (float(v) for v in xyz)
        msg.poses.append(p)
    if via_rosbags:
        msg = to_rosbags(msg, 'geometry_msgs/msg/PoseArray')
    (body,) = decode_message(msg, profile)
    assert body.body_id == 0 and body.frame_id == 'openni_depth_frame'
    assert body.stamp_ns == 2_000_000_000
    np.testing.assert_allclose(body.positions[:14], pos[:14])
    assert body.provided[:14].all() and not body.provided[14]


def test_pose_array_extra_poses_counted():
    msg = PoseArray()
    msg.poses = [Pose() for _ in range(40)]
    stats = {}
    (body,) = bodies_from_pose_array(msg, AZURE, stats)
    assert body.provided.all() and stats == {'extra_poses': 8}


def test_decode_message_rejects_other_types():
    with pytest.raises(SkeletonError):
        decode_message(object(), AZURE)
    assert stamp_to_ns(None) == 0


@pytest.mark.timeout(60)
def test_grouping_is_not_quadratic_in_the_number_of_bodies():
    """300k one-joint bodies in one array: one sort, not a rescan of all markers per body.

    The old per-body rescan needed about 1.3 s for 30k bodies, so 100x that for 300k (far
    beyond the timeout); the grouping by sorting takes about a second.
    """
    n = 300_000
    one = SkeletonProfile('one_joint', ('pelvis', 'head'), (0, 26))
    ids = np.arange(n, dtype=np.int64) * 100 + np.arange(n) % 2
    ids[-1] = ids[5]                                   # body 5 twice: dropped whole
    positions = np.stack([np.arange(n) * 1e-3, np.zeros(n), np.ones(n)], axis=1)
    frames = ['cam'] * n
    frames[10] = 'other'
    stats = {}
    bodies = group_markers(ids, np.zeros(n, dtype=np.int64), frames, np.arange(n), positions,
                           one, stats)
    assert stats == {'duplicate_markers': 1, 'duplicate_bodies': 1}
    assert len(bodies) == n - 2                        # body 5 dropped, body n-1 is body 5
    assert bodies[5].body_id == 6 and bodies[9].frame_id == 'other'
    b = bodies[123_456]
    k = b.body_id
    assert (b.stamp_ns, b.frame_id) == (k, 'cam')
    assert b.provided.tolist() == [k % 2 == 0, k % 2 == 1]
    np.testing.assert_array_equal(b.positions[k % 2], [k * 1e-3, 0.0, 1.0])
