"""Noisy trackers: per-joint drops (NaN, short bone, speed, confidence) instead of whole bodies.

The occupancy expectations are built from the body model's own per-link sample points of the
complete skeleton, so "the map differs exactly by the links touching the dropped joint" is
checked voxel by voxel.
"""

from pathlib import Path

import numpy as np
import pytest

from hacoll_ros.core.human.body_model import BodyModel, LINK_NAMES
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.human.occupancy import OccupancyMap
from hacoll_ros.core.human.skeleton import (assess_skeleton, DecodedBody, formed_links,
                                            get_profile, IngestedSkeleton, JOINT_INDEX, LINK_ENDS,
                                            neutral_skeleton, profile_from_mapping, RejectReason,
                                            SkeletonCheckOptions, SkeletonIngestor,
                                            transform_from_xyz_rpy)
from hacoll_ros.io.skeleton_decode import bodies_from_marker_array
from support.markers import marker_array

REPO = Path(__file__).resolve().parents[2]
K2_STATES = REPO / 'config' / 'skeleton_profiles' / 'kinect_v2_tracking_state.yaml'
GRID = VoxelGrid.from_bounds([-1.5, -1.5, -1.5], [1.5, 1.5, 1.5], 0.05)


def body(pos, stamp_ns=1_000_000_000, body_id=1, frame='world', provided=None,
         confidence=None):
    prov = np.ones(len(pos), bool) if provided is None else provided
    return DecodedBody(body_id, frame, stamp_ns, np.asarray(pos, float), prov, confidence)


def occupancy(skeletons, bm):
    occ = OccupancyMap(GRID)
    occ.add_skeletons(np.asarray(skeletons), bm)
    return occ.counts.astype(np.int64)


def link_voxels(skel, bm, names):
    """Sample points of the named links (the body model's own) and their voxels +- 1."""
    pts = np.concatenate([bm.sample_points(skel)[0][bm.link_slices[LINK_NAMES.index(n)]]
                          for n in names])
    ijk, inside = GRID.index(pts)
    assert inside.all()
    near = np.zeros(GRID.shape, dtype=bool)
    for off in np.ndindex(3, 3, 3):
        q = np.clip(ijk + np.array(off) - 1, 0, np.array(GRID.shape) - 1)
        near[q[:, 0], q[:, 1], q[:, 2]] = True
    return len(pts), near


def test_nan_joint_drops_only_its_links_and_the_map_differs_by_exactly_them():
    bm = BodyModel.default()
    ing = SkeletonIngestor(get_profile('azure_kinect'))
    full = neutral_skeleton([0.1, -0.2, 0.0])
    res_full = ing.ingest_body(body(full))
    noisy = full.copy()
    noisy[JOINT_INDEX['knee_left']] = np.nan          # delivered, but NaN: "missing"
    res = ing.ingest_body(body(noisy, stamp_ns=1_033_000_000))
    assert isinstance(res, IngestedSkeleton)
    assert not res.provided[JOINT_INDEX['knee_left']] and res.provided.sum() == 31
    assert ing.stats.joints_dropped['non_finite'] == 1
    assert ing.stats.total_rejected == 0
    a, _, _ = bm.cylinders(res.joints)
    skipped = {LINK_NAMES[n] for n in np.flatnonzero(np.isnan(a[0, :, 0]))}
    assert skipped == {'thigh_left', 'shank_left'}     # the two links touching the knee
    diff = occupancy(res_full.joints, bm) - occupancy(res.joints, bm)
    n_points, near = link_voxels(full, bm, ['thigh_left', 'shank_left'])
    assert diff.min() == 0 and diff.sum() == n_points > 0
    assert not diff[~near].any()                       # nothing else of the map changed


def test_dropped_joint_behaves_like_a_joint_the_profile_lacks():
    # OpenNI lacks pelvis and wrists; dropping them from an Azure body gives the same links
    bm = BodyModel.default()
    full = neutral_skeleton()
    lacking = full.copy()
    lacking[~get_profile('openni').canonical_mask] = np.nan
    ing = SkeletonIngestor(get_profile('azure_kinect'), check=SkeletonCheckOptions(
        required_joints=()))
    res = ing.ingest_body(body(lacking))
    assert isinstance(res, IngestedSkeleton)
    a_drop, _, _ = bm.cylinders(res.joints)
    a_openni, _, _ = bm.cylinders(get_profile('openni').to_canonical(
        full[list(get_profile('openni').canonical_index)]))
    np.testing.assert_array_equal(np.isnan(a_drop[0, :, 0]), np.isnan(a_openni[0, :, 0]))
    np.testing.assert_allclose(np.nan_to_num(a_drop), np.nan_to_num(a_openni))


def test_short_finger_bone_drops_the_tip_not_the_body():
    ing = SkeletonIngestor(get_profile('azure_kinect'))
    skel = neutral_skeleton()
    skel[JOINT_INDEX['handtip_left']] = skel[JOINT_INDEX['hand_left']] + [0.002, 0.0, 0.0]
    skel[JOINT_INDEX['thumb_right']] = skel[JOINT_INDEX['wrist_right']] + [0.0, 0.0, 0.002]
    res = ing.ingest_body(body(skel))
    assert isinstance(res, IngestedSkeleton)
    dropped = {'handtip_left', 'thumb_right'}
    for name, i in JOINT_INDEX.items():
        assert res.provided[i] == (name not in dropped), name
    assert ing.stats.joints_dropped['short_bone'] == 2
    # a too long bone still rejects the whole body (a wrong profile or garbage)
    skel[JOINT_INDEX['elbow_left']] += [0.0, 0.0, -1.0]
    assert ing.ingest_body(body(skel)) is RejectReason.BONE_LENGTH


def test_body_whose_joints_form_no_link_is_rejected():
    opts = SkeletonCheckOptions(required_joints=('head',))
    skel = neutral_skeleton()
    lone = np.full_like(skel, np.nan)
    lone[JOINT_INDEX['head']] = skel[JOINT_INDEX['head']]
    lone[JOINT_INDEX['knee_left']] = skel[JOINT_INDEX['knee_left']]   # no link joins them
    prov = np.ones(32, bool)
    res = assess_skeleton(lone, prov, opts)
    assert res.reason is RejectReason.NO_LINKS
    assert res.drop_counts()['non_finite'] == 30
    lone[JOINT_INDEX['neck']] = skel[JOINT_INDEX['neck']]             # neck-head is a link
    assert assess_skeleton(lone, prov, opts).reason is None
    assert formed_links(~np.isnan(lone[:, 0])).sum() == 1
    assert len(LINK_ENDS) == 24


def test_required_joint_delivered_nan_is_dropped_but_undelivered_rejects():
    ing = SkeletonIngestor(get_profile('azure_kinect'))
    skel = neutral_skeleton()
    skel[JOINT_INDEX['hand_left']] = np.nan            # required, delivered as NaN
    res = ing.ingest_body(body(skel))
    assert isinstance(res, IngestedSkeleton) and not res.provided[JOINT_INDEX['hand_left']]
    prov = np.ones(32, bool)
    prov[JOINT_INDEX['hand_left']] = False            # not in the message: layout mismatch
    assert ing.ingest_body(body(neutral_skeleton(), provided=prov)) is \
        RejectReason.MISSING_JOINTS


def test_joint_speed_limit_first_frame_recovery_backwards_and_stale_tracks():
    T = transform_from_xyz_rpy([0.5, 0.2, 1.0], [2.0, 0.1, -0.4])    # checked in world frame
    cam = get_profile('azure_kinect')
    ing = SkeletonIngestor(cam, T, 'cam', 'world', SkeletonCheckOptions(
        max_joint_speed=5.0, track_timeout=1.0))
    Tinv = np.linalg.inv(T)

    def to_cam(s):
        return s @ Tinv[:3, :3].T + Tinv[:3, 3]

    t0 = 10_000_000_000
    base = neutral_skeleton([0.2, 0.0, 0.0])
    # first frame of a track: nothing to compare with, accepted whatever it holds
    assert isinstance(ing.ingest_body(body(to_cam(base), t0, frame='cam')), IngestedSkeleton)
    jump = base.copy()
    jump[JOINT_INDEX['hand_left']] += [0.0, 0.0, 0.5]               # 0.5 m in 33 ms
    jump[JOINT_INDEX['head']] += [0.05, 0.0, 0.0]                   # 1.5 m/s: plausible
    res = ing.ingest_body(body(to_cam(jump), t0 + 33_000_000, frame='cam'))
    assert isinstance(res, IngestedSkeleton)
    assert not res.provided[JOINT_INDEX['hand_left']] and res.provided.sum() == 31
    np.testing.assert_allclose(res.joints[JOINT_INDEX['head']], jump[JOINT_INDEX['head']],
                               atol=1e-9)
    assert ing.stats.joints_dropped['speed'] == 1
    # another body id has its own track: its first frame is accepted
    assert isinstance(ing.ingest_body(body(to_cam(jump), t0 + 40_000_000, body_id=7,
                                           frame='cam')), IngestedSkeleton)
    # the hand stays at the new place: accepted once 5 m/s * dt covers the 0.5 m
    res = ing.ingest_body(body(to_cam(jump), t0 + 66_000_000, frame='cam'))
    assert not res.provided[JOINT_INDEX['hand_left']]
    res = ing.ingest_body(body(to_cam(jump), t0 + 120_000_000, frame='cam'))
    assert res.provided[JOINT_INDEX['hand_left']]
    assert ing.stats.joints_dropped['speed'] == 2
    # a stamp going backwards resets the track (counted); that frame starts a new track
    far = neutral_skeleton([-0.5, 0.5, 0.0])
    res = ing.ingest_body(body(to_cam(far), t0, frame='cam'))
    assert res.provided.all() and ing.stats.track_resets == 1
    # the body is gone longer than track_timeout: its next frame starts a new track
    res = ing.ingest_body(body(to_cam(base), t0 + 1_500_000_000, frame='cam'))
    assert res.provided.all()
    assert ing.stats.tracks_expired >= 1 and ing.stats.joints_dropped['speed'] == 2
    # body 7 was pruned as stale too: the ingestor forgets vanished ids
    assert len(ing._joint_tracks()) == 1


def test_speed_check_off_and_options_validated():
    ing = SkeletonIngestor(get_profile('azure_kinect'),
                           check=SkeletonCheckOptions(max_joint_speed=0.0))
    base = neutral_skeleton()
    ing.ingest_body(body(base, 1_000_000_000))
    moved = base + [0.5, 0.0, 0.0]
    assert ing.ingest_body(body(moved, 1_010_000_000)).provided.all()
    with pytest.raises(ConfigError, match='max_joint_speed'):
        SkeletonCheckOptions(max_joint_speed=-1.0)
    with pytest.raises(ConfigError, match='min_confidence'):
        SkeletonCheckOptions(min_confidence=1.5)
    with pytest.raises(ConfigError, match='track_timeout'):
        SkeletonCheckOptions(track_timeout=0.0)


def _k2_source(canon):
    k2 = get_profile('kinect_v2')
    return np.array([canon[i] for i in k2.canonical_index])


def test_confidence_below_threshold_dropped():
    prof = profile_from_mapping({'name': 'scored', 'joints': list(get_profile(
        'azure_kinect').joints), 'confidence': {'source': 'marker_alpha'}})
    assert prof.has_confidence and not get_profile('azure_kinect').has_confidence
    ing = SkeletonIngestor(prof, check=SkeletonCheckOptions(min_confidence=0.6))
    conf = np.ones(32)
    conf[JOINT_INDEX['elbow_right']] = 0.3
    conf[JOINT_INDEX['foot_left']] = 0.6                  # at the threshold: kept
    res = ing.ingest_body(body(neutral_skeleton(), confidence=conf))
    assert isinstance(res, IngestedSkeleton)
    assert not res.provided[JOINT_INDEX['elbow_right']] and res.provided.sum() == 31
    assert ing.stats.joints_dropped['low_confidence'] == 1
    # a decoder that could not read the declared confidence: refused, never "confident"
    assert ing.ingest_body(body(neutral_skeleton())) is RejectReason.NO_CONFIDENCE
    assert ing.stats.rejected['no_confidence'] == 1


def test_kinect_v2_tracking_states_from_marker_alpha():
    prof = get_profile(str(K2_STATES))
    assert prof.confidence_source == 'marker_alpha'
    src = _k2_source(neutral_skeleton())
    msg = marker_array({3: src}, 'kinect2', 2_000_000_000)
    states = np.full(25, 2.0)                           # Tracked
    states[prof.joints.index('ElbowLeft')] = 1.0        # Inferred
    states[prof.joints.index('KneeRight')] = 0.0        # NotTracked
    for m, s in zip(msg.markers, states):
        m.color.a = float(s)
    (decoded,) = bodies_from_marker_array(msg, prof)
    np.testing.assert_array_equal(decoded.confidence, states / 2.0)
    keep = SkeletonIngestor(prof, camera_frame='kinect2')            # default: keep inferred
    res = keep.ingest_body(decoded)
    assert res.provided[JOINT_INDEX['elbow_left']] and not res.provided[JOINT_INDEX['knee_right']]
    assert keep.stats.joints_dropped['low_confidence'] == 1
    strict = SkeletonIngestor(prof, camera_frame='kinect2',
                              check=SkeletonCheckOptions(min_confidence=1.0))
    res = strict.ingest_body(decoded)
    assert not res.provided[JOINT_INDEX['elbow_left']]
    assert strict.stats.joints_dropped['low_confidence'] == 2
    # the built-in kinect_v2 profile declares no confidence: alpha is ignored
    (plain,) = bodies_from_marker_array(msg, get_profile('kinect_v2'))
    assert plain.confidence is None


def test_profile_confidence_declaration_errors(tmp_path):
    joints = ['head', 'neck']
    with pytest.raises(ConfigError, match='confidence source'):
        profile_from_mapping({'joints': joints, 'confidence': {'source': 'colour'}})
    with pytest.raises(ConfigError, match='unknown confidence keys'):
        profile_from_mapping({'joints': joints, 'confidence': {'src': 'marker_alpha'}})
    with pytest.raises(ConfigError, match=r'\[0, 1\]'):
        profile_from_mapping({'joints': joints, 'confidence': {
            'source': 'marker_alpha', 'levels': {2: 3.0}}})
    with pytest.raises(ConfigError, match='base'):
        profile_from_mapping({'base': 'kinect_v2', 'joints': joints})
    with pytest.raises(ConfigError, match='unknown skeleton profile keys'):
        profile_from_mapping({'joints': joints, 'confidance': {}})


def test_documented_extrinsics():
    """The rpy / quat formulas of config/skeleton_profiles/README.md, per source's axes."""
    from scipy.spatial.transform import Rotation
    from hacoll_ros.core.human.skeleton import rotation_from_quat, rotation_from_rpy
    text = (REPO / 'config' / 'skeleton_profiles' / 'README.md').read_text()
    # camera axes (x, y, z) in the body convention (x forward, y left, z up) of each source
    axes = {'azure': np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], float).T,   # right down fwd
            'kinect_v2': np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], float).T}  # left up fwd
    for psi, theta in ((0.0, 0.0), (0.7, 0.3), (2.5, 0.1), (-1.0, 0.5)):
        look = Rotation.from_euler('ZY', [psi, theta]).as_matrix()  # heading psi, theta down
        np.testing.assert_allclose(rotation_from_rpy([-(np.pi / 2 + theta), 0, psi - np.pi / 2]),
                                   look @ axes['azure'], atol=1e-12)
        np.testing.assert_allclose(rotation_from_rpy([np.pi / 2 + theta, 0, psi + np.pi / 2]),
                                   look @ axes['kinect_v2'], atol=1e-12)
        np.testing.assert_allclose(rotation_from_rpy([0, theta, psi]), look, atol=1e-12)
    assert 'rpy: [-(pi/2 + theta), 0, psi - pi/2]' in text
    assert 'rpy: [pi/2 + theta, 0, psi + pi/2]' in text
    assert 'rpy: [0, theta, psi]' in text
    np.testing.assert_allclose(rotation_from_quat([0.5, -0.5, 0.5, -0.5]), axes['azure'],
                               atol=1e-12)
    np.testing.assert_allclose(rotation_from_quat([0.5, 0.5, 0.5, 0.5]), axes['kinect_v2'],
                               atol=1e-12)
    np.testing.assert_allclose(rotation_from_rpy([-1.9199, 0, -1.5708]),
                               Rotation.from_euler('ZY', [0, np.deg2rad(20)]).as_matrix()
                               @ axes['azure'], atol=1e-4)
    # openni_tracker: setEulerZYX(pi/2, 0, pi/2) applied to (-X, Y, Z) gives (Z, -X, Y)
    X, Y, Z = 0.3, 1.2, 2.5
    np.testing.assert_allclose(Rotation.from_euler('ZYX', [np.pi / 2, 0, np.pi / 2]).apply(
        [-X, Y, Z]), [Z, -X, Y], atol=1e-12)


def test_track_count_is_bounded():
    ing = SkeletonIngestor(get_profile('azure_kinect'))
    tracks = ing._joint_tracks()
    tracks.max_tracks = 8
    skel = neutral_skeleton()
    for body_id in range(20):                       # 20 ids within one track_timeout
        assert isinstance(ing.ingest_body(body(skel, 1_000_000_000, body_id=body_id)),
                          IngestedSkeleton)
    assert len(tracks) == 8 and ing.stats.tracks_expired == 12
