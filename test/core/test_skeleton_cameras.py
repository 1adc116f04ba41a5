"""SkeletonIngestor: several cameras, wrong-frame accounting, coordinate limit after transform."""

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.scene import CameraExtrinsic, Scene
from hacoll_ros.core.human.skeleton import (apply_transform, DecodedBody, get_profile,
                                            IngestedSkeleton, neutral_skeleton, RejectReason,
                                            SkeletonCheckOptions, SkeletonIngestor,
                                            transform_from_xyz_rpy)

PROFILE = get_profile('azure_kinect')


def body(positions, frame, body_id=1):
    return DecodedBody(body_id, frame, 123, positions, np.ones(len(positions), bool))


def two_cameras():
    return [CameraExtrinsic('cam_a', transform_from_xyz_rpy([1.0, -0.5, 0.9], [-2.0, 0, 0.8])),
            CameraExtrinsic('cam_b', transform_from_xyz_rpy([-1.0, 0.5, 0.9], [-2.0, 0, -2.3]))]


def test_bodies_from_two_cameras_land_in_the_workspace_and_a_third_frame_is_named():
    cams = two_cameras()
    ing = SkeletonIngestor(PROFILE, world_frame='world', cameras=cams)
    world = neutral_skeleton([0.2, 0.3, 0.0])
    for cam in cams:
        local = apply_transform(np.linalg.inv(cam.camera_to_world), world)
        res = ing.ingest_body(body(local, '/' + cam.frame_id))
        assert isinstance(res, IngestedSkeleton)
        np.testing.assert_allclose(res.joints, world, atol=1e-9)
    assert ing.ingest_body(body(world, 'cam_c')) is RejectReason.WRONG_FRAME
    assert ing.ingest_body(body(world, 'cam_c')) is RejectReason.WRONG_FRAME
    assert ing.stats.accepted == 2 and ing.stats.rejected['wrong_frame'] == 2
    assert ing.stats.frames_seen == {'cam_a': 1, 'cam_b': 1, 'cam_c': 2}
    assert ing.stats.wrong_frames == {'cam_c': 2}
    assert ing.expected_frames == ('cam_a', 'cam_b', 'world')
    detail = ing.wrong_frame_detail()
    assert "'cam_c' (2)" in detail and "'cam_a', 'cam_b'" in detail and "'world'" in detail


def test_single_camera_form_and_from_scene_are_unchanged():
    T = transform_from_xyz_rpy([1.0, 0, 0], [0, 0, 0.5])
    ing = SkeletonIngestor(PROFILE, T, 'cam', 'world')
    assert ing.camera_frame == 'cam' and ing.expected_frames == ('cam', 'world')
    np.testing.assert_array_equal(ing.camera_to_world, T)
    scene = Scene.load()
    ing = SkeletonIngestor.from_scene(scene, PROFILE)
    assert tuple(ing.cameras) == scene.camera_frames
    with pytest.raises(ConfigError, match='workspace frame'):
        SkeletonIngestor(PROFILE, cameras={'world': np.eye(4)})
    with pytest.raises(ConfigError, match='finite'):
        SkeletonIngestor(PROFILE, cameras={'cam': np.full((4, 4), np.nan)})


def test_coordinate_limit_is_checked_after_the_camera_transform():
    check = SkeletonCheckOptions(max_abs_coordinate=10.0)
    far = transform_from_xyz_rpy([8.0, 0.0, 0.0], [0, 0, 0])     # camera 8 m along x
    ing = SkeletonIngestor(PROFILE, far, 'cam', 'world', check=check)
    near_cam = neutral_skeleton([1.0, 0.0, 0.0])       # |x| <= 1.5 m in the camera frame
    beyond = neutral_skeleton([3.0, 0.0, 0.0])         # valid in camera, x > 10 m in world
    assert isinstance(ing.ingest_body(body(near_cam, 'cam')), IngestedSkeleton)
    assert np.abs(beyond).max() < 10.0
    assert ing.ingest_body(body(beyond, 'cam')) is RejectReason.NON_FINITE
    assert ing.stats.rejected['non_finite'] == 1
    assert ing.stats.outside_limit_after_transform == 1
    # a body already in the workspace frame is checked once, as before
    assert ing.ingest_body(body(neutral_skeleton([11.0, 0, 0]), 'world')) is \
        RejectReason.NON_FINITE
    assert ing.stats.outside_limit_after_transform == 1


def test_joint_count_of_rejected_bodies_is_recorded():
    ing = SkeletonIngestor(PROFILE, cameras={'cam': np.eye(4)})
    s = neutral_skeleton()
    prov = np.zeros(32, bool)
    prov[:20] = True
    pos = s.copy()
    pos[~prov] = np.nan
    res = ing.ingest_body(DecodedBody(1, 'cam', 0, pos, prov))
    assert res is RejectReason.MISSING_JOINTS
    assert ing.stats.joints_seen == {'missing_joints': {20: 1}}
