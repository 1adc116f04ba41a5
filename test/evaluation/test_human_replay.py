"""Held-out human trials in time and robot-human distances (hacoll_ros.evaluation.human_replay)."""

import numpy as np
import pytest

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.errors import ConfigError, SkeletonError
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.human.skeleton import SkeletonIngestor, get_profile, neutral_skeleton
from hacoll_ros.evaluation.human_replay import (HumanTrack, HumanTrial, ReplayOptions,
                                                load_trial, replay, robot_motion_samples,
                                                sphere_capsule_distance, trial_from_messages)
from hacoll_ros.sim.human_demos import simulate_trial, trial_bags


@pytest.fixture(scope='module')
def scene():
    return Scene.load()


@pytest.fixture(scope='module')
def body_model():
    return BodyModel.load()


def _ingestor(scene):
    return SkeletonIngestor.from_scene(scene, get_profile('azure_kinect'))


@pytest.fixture(scope='module')
def trial_03(scene, body_model):
    bag = trial_bags('short', trials=[3])[0]
    return load_trial(bag, _ingestor(scene), body_model)


def _brute_distance(c, r, a, b, R, samples=2001):
    """Sphere-capsule surface distance by dense sampling of the capsule axis."""
    s = np.linspace(0.0, 1.0, samples)[:, None]
    axis = a[None] + s * (b - a)[None]
    return np.min(np.linalg.norm(axis - c, axis=1)) - r - R


def test_sphere_capsule_distance_equals_a_dense_reference():
    rng = np.random.default_rng(1)
    N, P, L = 4, 5, 3
    c = rng.uniform(-1, 1, (N, P, 3))
    r = rng.uniform(0.01, 0.1, P)
    a = rng.uniform(-1, 1, (N, L, 3))
    b = rng.uniform(-1, 1, (N, L, 3))
    R = rng.uniform(0.01, 0.1, L)
    got = sphere_capsule_distance(c, r, a, b, R)
    ref = np.array([min(_brute_distance(c[n, p], r[p], a[n, k], b[n, k], R[k])
                        for p in range(P) for k in range(L)) for n in range(N)])
    np.testing.assert_allclose(got, ref, atol=2e-3)


def test_sphere_capsule_distance_exact_cases_and_absent_capsules():
    a = np.array([[[0.0, 0.0, 0.0], [np.nan, np.nan, np.nan]]])
    b = np.array([[[1.0, 0.0, 0.0], [np.nan, np.nan, np.nan]]])
    R = np.array([0.1, 0.5])
    # beside the middle of the axis, beyond the far end, and a zero-length capsule
    c = np.array([[[0.5, 0.4, 0.0]]])
    assert sphere_capsule_distance(c, np.array([0.05]), a, b, R)[0] == pytest.approx(0.25)
    c = np.array([[[1.3, 0.4, 0.0]]])
    assert sphere_capsule_distance(c, np.array([0.05]), a, b, R)[0] == pytest.approx(0.35)
    deg = sphere_capsule_distance(np.array([[[0.0, 0.0, 2.0]]]), np.array([0.0]),
                                  a[:, :1] * 0, a[:, :1] * 0, R[:1])
    assert deg[0] == pytest.approx(1.9)
    # nobody present: infinite distance
    none = sphere_capsule_distance(c, np.array([0.05]), a[:, 1:], b[:, 1:], R[1:])
    assert none[0] == np.inf


def _track(hold):
    t = np.array([1.0, 2.0, 4.0])
    a = np.array([[[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [[1.0, 2.0, 0.0]]])
    return HumanTrack(7, t, a, a + [0.0, 0.0, 1.0], np.array([0.1]), hold=hold)


def test_track_interpolates_linearly_and_holds_only_the_worker():
    worker = _track(True)
    a, b = worker.capsules_at(np.array([0.0, 1.5, 3.0, 4.0, 9.0]))
    np.testing.assert_allclose(a[:, 0], [[0, 0, 0], [0.5, 0, 0], [1, 1, 0], [1, 2, 0],
                                         [1, 2, 0]])
    np.testing.assert_allclose(b - a, np.broadcast_to([0.0, 0.0, 1.0], a.shape))
    other = _track(False)
    a, _ = other.capsules_at(np.array([0.5, 1.0, 4.0, 4.5]))
    assert np.isnan(a[0]).all() and np.isnan(a[3]).all()
    np.testing.assert_allclose(a[1:3, 0], [[0, 0, 0], [1, 2, 0]])


def test_track_rejects_bad_times_and_shapes():
    a = np.zeros((2, 1, 3))
    with pytest.raises(ConfigError):
        HumanTrack(1, np.array([1.0, 1.0]), a, a, np.array([0.1]))
    with pytest.raises(ConfigError):
        HumanTrack(1, np.array([1.0, 2.0]), a, a, np.array([0.1, 0.2]))
    with pytest.raises(ConfigError):
        HumanTrack(1, np.array([]), a[:0], a[:0], np.array([0.1]))


def test_replay_options_are_validated():
    for bad in ({'clearance': -0.01}, {'clearance': float('nan')}, {'time_step': 0.0},
                {'time_step': 2.0}, {'chunk': 0}, {'chunk': 1.5}):
        with pytest.raises(ConfigError):
            ReplayOptions(**bad)


def test_loaded_trial_matches_the_simulated_ground_truth(trial_03, body_model):
    """Time base, camera extrinsic and body model: replayed capsules = the simulator's."""
    truth = simulate_trial('short', 3)
    assert trial_03.worker.body_id == 1
    assert len(trial_03.tracks) == (2 if truth.passerby else 1)
    assert trial_03.duration == pytest.approx(truth.duration, abs=0.05)
    t = truth.frame_times[5:-5:7]
    a, b = trial_03.worker.capsules_at(t)
    ta, tb, _ = body_model.cylinders(truth.world[5:-5:7])
    err = np.linalg.norm(np.concatenate([a - ta, b - tb], axis=1), axis=-1)
    assert np.nanmedian(err) < 0.01
    assert np.nanmax(err) < 0.06
    # every published tracked frame is there, none invented
    tracked = sum(1 in f for f in truth.bodies)
    assert trial_03.worker.times.size == tracked


def test_replay_blocks_when_the_robot_sits_in_the_hand_and_not_when_far(trial_03):
    worker = trial_03.worker
    t_hit = 0.5 * (worker.start + worker.end)
    a, b = worker.capsules_at(np.array([t_hit]))
    hand = a[0][np.isfinite(a[0]).all(axis=1)][-1]      # some link end of the worker
    tau = np.linspace(0.0, 0.4, 21)
    pts = np.broadcast_to(hand, (tau.size, 1, 3)).copy()
    out = replay(trial_03, tau, pts, np.array([0.05]), t_hit - 0.2)
    assert out.blocked and out.min_distance < 0
    assert 0.0 <= out.time_of_min <= 0.4
    far = replay(trial_03, tau, pts + [0.0, -5.0, 0.0], np.array([0.05]), t_hit - 0.2)
    assert not far.blocked and far.min_distance > 3.0
    with pytest.raises(ConfigError):
        replay(trial_03, tau, pts, np.array([0.05]), -1.0)
    with pytest.raises(ConfigError):
        replay(trial_03, tau[:-1], pts, np.array([0.05]), 0.0)


def test_replay_chunking_does_not_change_the_result(trial_03, scene):
    from hacoll_ros.core.robot.robot_model import RobotModel
    from hacoll_ros.core.planning.stomp import straight_line
    from hacoll_ros.core.planning.timing import time_parameterize
    robot = RobotModel.from_scene(scene)
    task = scene.tasks['a_to_b']
    traj = time_parameterize(straight_line(task.start, task.goal, 30))
    tau, pts = robot_motion_samples(traj, robot, 0.02)
    assert tau[0] == 0.0 and tau[-1] == pytest.approx(traj.duration)
    outs = [replay(trial_03, tau, pts, robot.point_radii, 3.0, ReplayOptions(chunk=c))
            for c in (1, 7, 1000)]
    assert len({(o.min_distance, o.time_of_min) for o in outs}) == 1


def _skeleton_msg(skel, frame, stamp_ns, body=1):
    """A real visualization_msgs/MarkerArray in the Azure Kinect driver's layout."""
    from visualization_msgs.msg import Marker, MarkerArray
    out = MarkerArray()
    for j in range(32):
        m = Marker()
        m.header.frame_id = frame
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 10**9)
        m.id = body * 100 + j
        m.type = Marker.SPHERE
        m.pose.position.x, m.pose.position.y, m.pose.position.z = map(float, skel[j])
        out.markers.append(m)
    return out


def _empty_msg():
    from visualization_msgs.msg import MarkerArray
    return MarkerArray()


def test_trial_from_messages_counts_rejections_and_refuses_an_empty_trial(scene, body_model):
    skel = neutral_skeleton(np.array([0.25, 1.15, 0.2]), -np.pi / 2)
    from hacoll_ros.io.bags import BagMessage
    topic, mt = 'body_tracking_data', 'visualization_msgs/msg/MarkerArray'
    msgs = [BagMessage(topic, mt, 10**9 + 30, _skeleton_msg(skel, 'world', 10**9)),
            BagMessage(topic, mt, 2 * 10**9 + 30,
                       _skeleton_msg(skel + [0.1, 0, 0], 'world', 2 * 10**9)),
            BagMessage(topic, mt, 3 * 10**9 + 30,
                       _skeleton_msg(skel, 'somewhere_else', 3 * 10**9)),
            BagMessage(topic, mt, 4 * 10**9 + 30, _empty_msg())]
    trial = trial_from_messages(msgs, _ingestor(scene), body_model, 'synthetic')
    assert isinstance(trial, HumanTrial)
    assert trial.frames == 2 and trial.messages == 4
    assert trial.rejected == {'wrong_frame': 1}
    np.testing.assert_allclose(trial.worker.times, [0.0, 1.0], atol=1e-9)
    assert trial.duration == pytest.approx(3.0, abs=1e-6)
    a, _ = trial.worker.capsules_at(np.array([0.5]))
    a0, _, _ = body_model.cylinders(skel)
    np.testing.assert_allclose(a[0], a0[0] + [0.05, 0, 0], atol=1e-9)
    with pytest.raises(SkeletonError):
        trial_from_messages(msgs[2:], _ingestor(scene), body_model, 'nothing usable')
    with pytest.raises(SkeletonError):
        trial_from_messages([], _ingestor(scene), body_model, 'empty')
