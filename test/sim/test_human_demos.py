"""hacoll_ros.sim.human_demos and kinematic_human: the seeded demonstration generator."""

from __future__ import annotations

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.sim.human_demos import (HAND_JOINTS, TABLE_CLEARANCE, Camera, DemoOptions,
                                        simulate_trial, task_regions, write_trial_bag)
from hacoll_ros.sim.kinematic_human import J, K4ABT_JOINTS, StandingHuman

SCENE = Scene.load()
RAW = SCENE.raw
REGIONS = task_regions(RAW)
HUMAN = StandingHuman.from_config(RAW['human'])
BONES = [('pelvis', 'spine_navel'), ('spine_chest', 'neck'), ('shoulder_left', 'elbow_left'),
         ('elbow_left', 'wrist_left'), ('wrist_left', 'hand_left'),
         ('shoulder_right', 'elbow_right'), ('elbow_right', 'wrist_right'),
         ('hip_left', 'knee_left'), ('knee_left', 'ankle_left'), ('hip_right', 'knee_right'),
         ('knee_right', 'ankle_right'), ('neck', 'head')]


@pytest.fixture(scope='module')
def trials():
    return {task: [simulate_trial(task, i) for i in range(3)] for task in ('short', 'long')}


def test_joint_order_is_k4abt():
    assert len(K4ABT_JOINTS) == 32
    assert (K4ABT_JOINTS[0], K4ABT_JOINTS[8], K4ABT_JOINTS[15], K4ABT_JOINTS[26],
            K4ABT_JOINTS[31]) == ('pelvis', 'hand_left', 'hand_right', 'head', 'ear_right')
    from hacoll_ros.core.human.skeleton import CANONICAL_JOINTS
    assert K4ABT_JOINTS == CANONICAL_JOINTS


def test_same_seed_same_trial_other_seed_other_trial():
    a = simulate_trial('short', 4, seed=7)
    b = simulate_trial('short', 4, seed=7)
    c = simulate_trial('short', 4, seed=8)
    assert np.array_equal(a.world, b.world) and np.array_equal(a.log_times_ns, b.log_times_ns)
    assert all(set(x) == set(y) and all(np.array_equal(x[k], y[k]) for k in x)
               for x, y in zip(a.bodies, b.bodies))
    assert a.world.shape != c.world.shape or not np.allclose(a.world, c.world)


def test_trial_lengths_follow_the_task_config(trials):
    for task, ts in trials.items():
        lo, hi = REGIONS[task].trial_duration
        for t in ts:
            assert lo - 1e-6 <= t.duration <= hi
            assert len(t.frame_times) == pytest.approx(t.duration * 30, abs=1.5)


def test_hands_work_around_the_task_work_centre(trials):
    base_dist = {}
    for task, ts in trials.items():
        c = np.asarray(REGIONS[task].work_center)
        r = REGIONS[task].work_radius
        hands = np.concatenate([t.world[:, [J['hand_left'], J['hand_right']]] for t in ts])
        d = np.linalg.norm(hands - c, axis=-1)          # (F, 2)
        near = (d < 1.5 * r).any(axis=1)
        assert near.mean() > 0.4, task                  # most of a trial is spent threading
        assert (d < 0.5 * r).any(axis=1).mean() > 0.2, task
        base_dist[task] = np.percentile(np.linalg.norm(hands[..., :2], axis=-1), 5)
    # the short string is worked closer to the robot base (the origin of `world`)
    assert base_dist['short'] < base_dist['long'] < 0.8
    assert base_dist['short'] < 0.45


def test_body_is_kinematically_consistent(trials):
    for ts in trials.values():
        for t in ts:
            w = t.world
            assert np.all(np.isfinite(w))
            for a, b in BONES:
                length = np.linalg.norm(w[:, J[a]] - w[:, J[b]], axis=-1)
                assert np.ptp(length) < 1e-6, (a, b)
                assert 0.05 < length[0] < 0.6
            # feet stay on the floor where the person stands; hands never go into the table
            feet = w[:, [J['ankle_left'], J['ankle_right']]]
            assert np.ptp(feet, axis=0).max() < 1e-6
            assert w[:, list(HAND_JOINTS), 2].min() >= TABLE_CLEARANCE - 1e-9
            pelvis = w[:, J['pelvis'], :2]
            assert np.linalg.norm(pelvis - RAW['human']['stand_xy'], axis=1).max() < 0.12


def test_skeleton_batch_equals_loop():
    rng = np.random.default_rng(3)
    c = np.asarray(REGIONS['long'].work_center)
    hl = c + rng.normal(0, 0.1, (12, 3))
    hr = c + rng.normal(0, 0.1, (12, 3))
    tilt, twist = rng.normal(0, 0.02, 12), rng.normal(0, 0.1, 12)
    shift = rng.normal(0, 0.01, (12, 2))
    batch = HUMAN.skeleton(hl, hr, tilt=tilt, twist=twist, shift=shift)
    loop = np.stack([HUMAN.skeleton(hl[i:i + 1], hr[i:i + 1], tilt=tilt[i:i + 1],
                                    twist=twist[i:i + 1], shift=shift[i:i + 1])[0]
                     for i in range(12)])
    np.testing.assert_allclose(batch, loop, atol=1e-12)


def test_reachable_targets_are_reached_exactly():
    c = np.asarray(REGIONS['short'].work_center)
    hl = np.array([c + [0.03, 0, 0]])
    hr = np.array([c - [0.03, 0, 0]])
    sk = HUMAN.skeleton(hl, hr)
    np.testing.assert_allclose(sk[0, J['hand_left']], hl[0], atol=1e-9)
    np.testing.assert_allclose(sk[0, J['hand_right']], hr[0], atol=1e-9)
    # elbows out and below the shoulders, the person faces the table (-y here)
    assert sk[0, J['elbow_left'], 2] < sk[0, J['shoulder_left'], 2]
    assert sk[0, J['nose'], 1] < sk[0, J['head'], 1]


def test_sensor_effects(trials):
    t = trials['long'][0]
    n_all = len(t.frame_times)
    assert len(t.bodies) == t.published.sum() < n_all
    assert not t.bodies[0] and 1 in t.bodies[-1]        # untracked at start, tracked later
    stamps = np.diff(t.stamps_ns)
    period = round(1e9 / 30)
    assert np.all(stamps % period == 0) and np.all(stamps >= period)
    lat = t.log_times_ns - t.stamps_ns
    assert 10e6 < lat.min() and lat.max() < 40e6
    assert np.all(np.diff(t.log_times_ns) > 0)
    # published positions are quantized and within a few noise sigmas of the truth
    cam = Camera.from_config(RAW['camera'])
    idx = np.flatnonzero(t.published)
    errs = []
    for k, frame in zip(idx, t.bodies):
        if 1 in frame:
            q = frame[1] * 4096
            assert np.allclose(q, np.round(q))
            errs.append(cam.to_world(frame[1]) - t.world[k])
    errs = np.concatenate(errs)
    assert 0.002 < errs.std() < 0.006 and np.abs(errs).max() < 0.04


def test_camera_extrinsic_matches_scipy_fixed_axis_rpy():
    from scipy.spatial.transform import Rotation
    cam = Camera.from_config(RAW['camera'])
    R = Rotation.from_euler('xyz', RAW['camera']['rpy']).as_matrix()
    np.testing.assert_allclose(cam.T_world_camera[:3, :3], R, atol=1e-12)
    p = np.array([[0.2, 0.4, 0.1], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(cam.to_world(cam.to_camera(p)), p, atol=1e-12)
    np.testing.assert_allclose(cam.to_camera(np.asarray(RAW['camera']['xyz'])), 0, atol=1e-12)
    # the work areas are in front of the camera (positive depth)
    for region in REGIONS.values():
        assert cam.to_camera(np.asarray(region.work_center))[2] > 0.5


def test_trial_bag_reads_back_exactly(tmp_path, trials):
    t = trials['short'][1]
    bag = write_trial_bag(tmp_path / 'trial', t, RAW['camera']['frame'])
    msgs = [m for f in sorted(bag.glob('*.mcap')) for m in read_ros2_messages(str(f))]
    assert len(msgs) == len(t.bodies)
    for m, stamp, log_t, frame in zip(msgs, t.stamps_ns, t.log_times_ns, t.bodies):
        assert m.channel.topic == '/body_tracking_data' and m.log_time_ns == log_t
        ma = m.ros_msg
        assert len(ma.markers) == 32 * len(frame)
        for body_id, pos in frame.items():
            mk = [x for x in ma.markers if x.id // 100 == body_id]
            assert [x.id % 100 for x in mk] == list(range(32))
            got = np.array([[x.pose.position.x, x.pose.position.y, x.pose.position.z]
                            for x in mk])
            assert np.array_equal(got, pos)
            x = mk[0]
            assert x.header.stamp.sec * 10**9 + x.header.stamp.nanosec == stamp
            assert x.header.frame_id == RAW['camera']['frame'] and x.type == 2
            assert (x.lifetime.sec, x.lifetime.nanosec) == (0, 250_000_000)


def test_options_are_validated():
    with pytest.raises(ConfigError):
        DemoOptions(rate_hz=0)
    with pytest.raises(ConfigError):
        DemoOptions(drop_probability=1.5)
    with pytest.raises(ConfigError):
        simulate_trial('medium', 0)
    with pytest.raises(ConfigError):
        StandingHuman(stand_xy=(0.0, 0.0), facing_yaw=0.0, floor_z=-0.7, height=3.0)


def test_command_line_regenerates_bundled_trials(tmp_path):
    from pathlib import Path
    from hacoll_ros.sim.human_demos import main
    assert main(['--out', str(tmp_path), '--tasks', 'short', '--trials', '2']) == 0
    bundled = Path(__file__).resolve().parents[2] / 'bags' / 'short'
    for i in range(2):
        name = f'trial_{i:02d}/trial_{i:02d}_0.mcap'
        assert (tmp_path / 'short' / name).read_bytes() == (bundled / name).read_bytes()
    assert main(['--out', str(tmp_path), '--tasks', 'short', '--trials', '1']) == 1  # exists
