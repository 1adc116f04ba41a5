"""Skeleton profiles, checks, rigid transforms and the shared ingestion step."""

from pathlib import Path

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError, SkeletonError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.human.skeleton import (BONES, CANONICAL_JOINTS, JOINT_INDEX, DecodedBody,
                                            IngestedSkeleton, RejectReason, SkeletonCheckOptions,
                                            SkeletonIngestor, apply_transform, check_skeleton,
                                            get_profile, neutral_skeleton, transform_from_xyz_quat,
                                            transform_from_xyz_rpy)

REPO = Path(__file__).resolve().parents[2]


def test_canonical_joints_are_k4abt_driver_order():
    assert len(CANONICAL_JOINTS) == 32
    expected = {0: 'pelvis', 1: 'spine_navel', 3: 'neck', 4: 'clavicle_left', 9: 'handtip_left',
                10: 'thumb_left', 11: 'clavicle_right', 17: 'thumb_right', 18: 'hip_left',
                21: 'foot_left', 22: 'hip_right', 25: 'foot_right', 26: 'head', 27: 'nose',
                28: 'eye_left', 29: 'ear_left', 30: 'eye_right', 31: 'ear_right'}
    for i, name in expected.items():
        assert CANONICAL_JOINTS[i] == name
    assert len(BONES) == 31      # a tree over 32 joints


def test_azure_profile_is_identity():
    p = get_profile('azure_kinect')
    pos = np.arange(96, dtype=float).reshape(32, 3)
    assert np.array_equal(p.to_canonical(pos), pos)


def test_kinect_v2_profile_maps_to_k4abt_counterparts():
    p = get_profile('kinect_v2')
    assert p.num_joints == 25 and p.joints[0] == 'SpineBase' and p.joints[24] == 'ThumbRight'
    pos = np.arange(75, dtype=float).reshape(25, 3)
    canon = p.to_canonical(pos)
    assert np.array_equal(canon[JOINT_INDEX['pelvis']], pos[0])
    assert np.array_equal(canon[JOINT_INDEX['spine_chest']], pos[20])     # SpineShoulder
    assert np.array_equal(canon[JOINT_INDEX['handtip_left']], pos[21])
    assert np.array_equal(canon[JOINT_INDEX['foot_right']], pos[19])
    missing = ~p.canonical_mask
    assert {CANONICAL_JOINTS[i] for i in np.nonzero(missing)[0]} == {
        'clavicle_left', 'clavicle_right', 'nose', 'eye_left', 'ear_left', 'eye_right',
        'ear_right'}
    assert np.all(np.isnan(canon[missing]))


def test_openni_profile():
    p = get_profile('openni')
    assert p.num_joints == 15 and p.joints[:3] == ('head', 'neck', 'torso')
    canon = p.to_canonical(np.ones((15, 3)))
    assert int(np.sum(~np.isnan(canon[:, 0]))) == 15
    assert not np.isnan(canon[JOINT_INDEX['spine_navel'], 0])


def test_yaml_profile_example():
    p = get_profile(str(REPO / 'config' / 'skeleton_profiles' / 'example_profile.yaml'))
    assert p.name == 'upper_body_tracker' and p.num_joints == 12
    assert p.canonical_index[p.joints.index('chest')] == JOINT_INDEX['spine_chest']
    assert p.canonical_index[-1] == -1           # marker_on_table has no counterpart
    pos = np.arange(36, dtype=float).reshape(12, 3)
    canon = p.to_canonical(pos)
    assert np.array_equal(canon[JOINT_INDEX['head']], pos[0])
    assert int(np.sum(~np.isnan(canon[:, 0]))) == 11


def test_yaml_profile_errors(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('name: x\njoints: [a, b]\ncanonical: {a: no_such_joint}\n')
    with pytest.raises(ConfigError, match='unknown canonical'):
        get_profile(str(bad))
    bad.write_text('name: x\njoints: [a, b]\ncanonical: {a: head, b: head}\n')
    with pytest.raises(ConfigError, match='two joints'):
        get_profile(str(bad))
    bad.write_text('joints: [a, b\n')
    with pytest.raises(ConfigError):
        get_profile(str(bad))
    with pytest.raises(ConfigError, match='unknown skeleton profile'):
        get_profile('kinect_v3')
    with pytest.raises(ConfigError):
        get_profile(str(tmp_path / 'missing.yaml'))


def test_to_canonical_rejects_wrong_joint_count():
    with pytest.raises(SkeletonError):
        get_profile('openni').to_canonical(np.zeros((14, 3)))


def test_check_skeleton_reasons():
    opts = SkeletonCheckOptions()
    good = neutral_skeleton()
    assert check_skeleton(good, np.ones(32, bool), opts) is None
    assert check_skeleton(good, np.zeros(32, bool), opts) is RejectReason.EMPTY
    nan = good.copy()
    nan[5, 1] = np.nan                   # a NaN joint is dropped, not the body
    assert check_skeleton(nan, np.ones(32, bool), opts) is None
    inf = good.copy()
    inf[2, 0] = np.inf
    assert check_skeleton(inf, None, opts) is RejectReason.NON_FINITE
    huge = good.copy()
    huge[2, 0] = 1e6
    assert check_skeleton(huge) is RejectReason.NON_FINITE
    prov = np.ones(32, bool)
    prov[JOINT_INDEX['head']] = False
    assert check_skeleton(good, prov, opts) is RejectReason.MISSING_JOINTS
    long = good.copy()
    long[JOINT_INDEX['elbow_left']] += [0.0, 0.0, -1.0]
    assert check_skeleton(long) is RejectReason.BONE_LENGTH
    short = good.copy()                  # a too short bone drops its distal joint only
    short[JOINT_INDEX['hand_left']] = short[JOINT_INDEX['wrist_left']]
    assert check_skeleton(short) is None
    # a missing (NaN, not provided) thumb is fine
    thumbless = good.copy()
    thumbless[JOINT_INDEX['thumb_left']] = np.nan
    assert check_skeleton(thumbless) is None
    with pytest.raises(SkeletonError):
        check_skeleton(np.zeros((25, 3)))


def test_check_options_validated():
    with pytest.raises(ConfigError):
        SkeletonCheckOptions(required_joints=('knee',))
    with pytest.raises(ConfigError):
        SkeletonCheckOptions(min_bone_length=0.5, max_bone_length=0.4)


def test_reject_reason_values_are_counter_keys():
    assert {r.value for r in RejectReason} == {'empty', 'non_finite', 'missing_joints',
                                               'bone_length', 'wrong_frame', 'outside_grid',
                                               'no_links', 'no_confidence'}


def test_transforms():
    T = transform_from_xyz_rpy([1, 2, 3], [0, 0, np.pi / 2])
    np.testing.assert_allclose(apply_transform(T, np.array([1.0, 0, 0])), [1, 3, 3],
                               atol=1e-12)
    rpy = np.array([0.3, -0.4, 1.1])
    R = transform_from_xyz_rpy([0, 0, 0], rpy)[:3, :3]
    Rx = np.array([[1, 0, 0], [0, np.cos(.3), -np.sin(.3)], [0, np.sin(.3), np.cos(.3)]])
    Ry = np.array([[np.cos(-.4), 0, np.sin(-.4)], [0, 1, 0], [-np.sin(-.4), 0, np.cos(-.4)]])
    Rz = np.array([[np.cos(1.1), -np.sin(1.1), 0], [np.sin(1.1), np.cos(1.1), 0], [0, 0, 1]])
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-12)
    # quaternion of a rotation of pi/2 about z (x, y, z, w)
    Tq = transform_from_xyz_quat([0, 0, 0], [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(Tq[:3, :3], transform_from_xyz_rpy([0, 0, 0],
                                                                  [0, 0, np.pi / 2])[:3, :3],
                               atol=1e-12)
    with pytest.raises(ConfigError):
        transform_from_xyz_quat([0, 0, 0], [0, 0, 0, 0])
    pts = np.array([[1.0, 2, 3], [np.nan, 0, 0]])
    out = apply_transform(T, pts)
    assert np.all(np.isnan(out[1]))


def body(positions, frame='depth_camera_link', provided=None, body_id=1):
    prov = np.ones(len(positions), bool) if provided is None else provided
    return DecodedBody(body_id, frame, 123, positions, prov)


def test_ingestor_transforms_checks_and_counts():
    T = transform_from_xyz_rpy([1.0, -0.5, 0.2], [0.1, 0.2, 0.3])
    ing = SkeletonIngestor(get_profile('azure_kinect'), T, 'cam', 'world')
    world = neutral_skeleton([0.3, 0.2, 0.1])
    cam = apply_transform(np.linalg.inv(T), world)
    out = ing.ingest([body(cam, frame='cam'), body(world, frame='world', body_id=2),
                      body(cam, frame='elsewhere')])
    assert [s.body_id for s in out] == [1, 2]
    assert isinstance(out[0], IngestedSkeleton)
    np.testing.assert_allclose(out[0].joints, world, atol=1e-12)
    np.testing.assert_allclose(out[1].joints, world, atol=1e-12)
    assert out[0].provided.all() and out[0].stamp_ns == 123
    assert ing.stats.accepted == 2
    assert ing.stats.rejected['wrong_frame'] == 1
    bad = cam.copy()
    bad[3] = np.inf
    assert ing.ingest_body(body(bad, frame='/cam')) is RejectReason.NON_FINITE
    assert ing.ingest([]) == [] and ing.stats.empty_messages == 1
    assert ing.stats.total_rejected == 2


def test_ingestor_maps_profiles_and_missing_joints():
    ing = SkeletonIngestor(get_profile('kinect_v2'), None, 'kinect2', 'world')
    canon = neutral_skeleton()
    k2 = get_profile('kinect_v2')
    src = np.array([canon[i] for i in k2.canonical_index])
    res = ing.ingest_body(body(src, frame='kinect2'))
    assert isinstance(res, IngestedSkeleton)
    assert res.provided.sum() == 25 and np.all(np.isnan(res.joints[~res.provided]))
    prov = np.ones(25, bool)
    prov[3] = False                      # Head not tracked
    assert ing.ingest_body(body(src, frame='kinect2', provided=prov)) is \
        RejectReason.MISSING_JOINTS


def test_ingestor_outside_grid_and_from_scene():
    scene = Scene.load()
    ing = SkeletonIngestor.from_scene(scene, get_profile('azure_kinect'), use_grid=True)
    cam = scene.raw['camera']
    assert ing.camera_frame == cam['frame'] and ing.world_frame == scene.frame
    np.testing.assert_allclose(ing.camera_to_world,
                               transform_from_xyz_rpy(cam['xyz'], cam['rpy']))
    far = neutral_skeleton([50.0, 50.0, 50.0])
    assert ing.ingest_body(body(far, frame=scene.frame)) is RejectReason.OUTSIDE_GRID
    inside = neutral_skeleton(scene.grid.origin + 0.5 * (scene.grid.upper - scene.grid.origin))
    assert isinstance(ing.ingest_body(body(inside, frame=scene.frame)), IngestedSkeleton)


def test_ingestor_rejects_bad_transform():
    with pytest.raises(ConfigError):
        SkeletonIngestor(get_profile('openni'), np.full((4, 4), np.nan))
    grid = VoxelGrid([0, 0, 0], 0.1, (2, 2, 2))
    assert SkeletonIngestor(get_profile('openni'), grid=grid).grid is grid
