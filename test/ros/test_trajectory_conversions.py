"""Trajectory, joint-state and pose conversions; the JointTrajectoryController validator."""

import copy
import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from hacoll_ros.core.planning.timing import time_parameterize, TimedTrajectory, TimingOptions
from hacoll_ros.ros.conversions import MessageError
from hacoll_ros.ros.trajectory_conversions import (
    array_to_pose, check_jtc_trajectory, checked_stamp_ns, duration_to_seconds, ee_path_msg,
    joint_state_msg, joint_state_vector, joint_trajectory_arrays, joint_trajectory_msg,
    matrix_to_pose, pose_to_array, pose_to_matrix, quaternion_from_matrix, seconds_to_duration,
    ur_joint_names)

NAMES = ur_joint_names('arm_')


def _timed(amax=5.0):
    rng = np.random.default_rng(3)
    start = np.array([-0.2, -1.2, 1.5, -1.87, -1.5708, 0.0])
    goal = np.array([1.9, -1.2, 1.5, -1.87, -1.5708, 0.0])
    s = np.linspace(0, 1, 30)[:, None]
    wp = start + s * (goal - start)
    wp[1:-1] += 0.05 * np.sin(np.pi * s[1:-1]) * rng.standard_normal(6)
    return time_parameterize(wp, TimingOptions(max_acceleration=amax), NAMES)


@pytest.fixture()
def msg():
    return joint_trajectory_msg(_timed(), NAMES)


def test_timed_trajectory_round_trip(msg):
    traj = _timed()
    assert msg.joint_names == list(NAMES)
    assert msg.header.stamp == Time()
    times, pos, vel, acc = joint_trajectory_arrays(msg, NAMES)
    np.testing.assert_allclose(times, traj.times, atol=1e-9)
    np.testing.assert_array_equal(pos, traj.positions)
    np.testing.assert_array_equal(vel, traj.velocities)
    np.testing.assert_array_equal(acc, traj.accelerations)
    assert check_jtc_trajectory(msg, NAMES) == []
    # column order follows the names asked for
    rev = list(reversed(NAMES))
    _, pos_rev, _, _ = joint_trajectory_arrays(msg, rev)
    np.testing.assert_array_equal(pos_rev, traj.positions[:, ::-1])


def test_names_in_another_order_are_valid(msg):
    shuffled = copy.deepcopy(msg)
    perm = [3, 1, 5, 0, 2, 4]
    shuffled.joint_names = [NAMES[i] for i in perm]
    for p in shuffled.points:
        for field in ('positions', 'velocities', 'accelerations'):
            vals = list(getattr(p, field))
            setattr(p, field, [vals[i] for i in perm])
    assert check_jtc_trajectory(shuffled, NAMES) == []
    np.testing.assert_array_equal(joint_trajectory_arrays(shuffled, NAMES)[1],
                                  joint_trajectory_arrays(msg, NAMES)[1])


def _broken(msg, how):
    m = copy.deepcopy(msg)
    how(m)
    return m


def _set(obj, field, value):
    setattr(obj, field, value)


CASES = {
    'no names': (lambda m: _set(m, 'joint_names', []), 'joint_names is empty'),
    'no points': (lambda m: _set(m, 'points', []), 'points is empty'),
    'five joints': (lambda m: _set(m, 'joint_names', list(NAMES[:5])), 'missing'),
    'unprefixed': (lambda m: _set(m, 'joint_names', list(ur_joint_names())), 'unknown'),
    'repeated': (lambda m: _set(m, 'joint_names', list(NAMES[:5]) + [NAMES[0]]), 'repeated'),
    'moving at the end': (lambda m: _set(m.points[-1], 'velocities', [0.0] * 5 + [0.01]),
                          'last point velocity'),
    'stamped': (lambda m: _set(m.header, 'stamp', Time(sec=5)), 'header.stamp'),
    'time not increasing': (lambda m: _set(m.points[4], 'time_from_start',
                                           m.points[3].time_from_start), 'point 4'),
    'short positions': (lambda m: _set(m.points[2], 'positions', [0.0] * 5), 'positions'),
    'long velocities': (lambda m: _set(m.points[2], 'velocities', [0.0] * 7), 'velocities'),
    'effort': (lambda m: _set(m.points[2], 'effort', [0.0] * 6), 'effort'),
    'nan': (lambda m: _set(m.points[2], 'positions', [math.nan] * 6), 'NaN'),
    'elbow beyond pi': (lambda m: _set(m.points[0], 'positions', [0, 0, 3.3, 0, 0, 0]),
                        'outside the joint limits'),
}


@pytest.mark.parametrize('case', sorted(CASES))
def test_each_rule_is_reported(msg, case):
    how, needle = CASES[case]
    problems = check_jtc_trajectory(_broken(msg, how), NAMES)
    assert problems, case
    assert any(needle in p for p in problems), problems


def test_stamp_in_the_past_when_stamps_allowed(msg):
    m = _broken(msg, lambda m: _set(m.header, 'stamp', Time(sec=100)))
    assert check_jtc_trajectory(m, NAMES, require_zero_stamp=False, now_ns=50 * 10**9) == []
    problems = check_jtc_trajectory(m, NAMES, require_zero_stamp=False, now_ns=200 * 10**9)
    assert any('in the past' in p for p in problems)


def test_limits_checked_between_points():
    # Two points at rest 0.1 s apart: fine at the points, a velocity peak of 1.875 rad/s and
    # far too much acceleration in between under the quintic interpolation.
    m = JointTrajectory(joint_names=list(NAMES), points=[
        JointTrajectoryPoint(positions=[0.0] * 6, velocities=[0.0] * 6,
                             accelerations=[0.0] * 6, time_from_start=seconds_to_duration(0)),
        JointTrajectoryPoint(positions=[0.1] + [0.0] * 5, velocities=[0.0] * 6,
                             accelerations=[0.0] * 6,
                             time_from_start=seconds_to_duration(0.1))])
    problems = check_jtc_trajectory(m, NAMES)
    assert any('interpolated acceleration' in p for p in problems), problems
    assert not any('velocity' in p for p in problems), problems
    assert check_jtc_trajectory(m, NAMES, max_acceleration=60.0) == []
    assert any('interpolated velocity' in p
               for p in check_jtc_trajectory(m, NAMES, max_velocity=1.5, max_acceleration=60))
    # positions only: linear interpolation, velocity = 0.1 / 0.1 s
    for p in m.points:
        p.velocities, p.accelerations = [], []
    assert check_jtc_trajectory(m, NAMES, max_velocity=1.01) == []
    assert check_jtc_trajectory(m, NAMES, max_velocity=0.99) != []


def test_acceleration_limit_is_the_configured_one():
    traj = _timed(amax=2.0)
    m = joint_trajectory_msg(traj, NAMES)
    assert check_jtc_trajectory(m, NAMES, max_acceleration=2.0) == []
    fast = joint_trajectory_msg(_timed(amax=5.0), NAMES)
    assert check_jtc_trajectory(fast, NAMES, max_acceleration=2.0) != []


def test_last_velocity_forced_to_zero():
    traj = _timed()
    vel = np.array(traj.velocities)
    vel[-1] = 1e-12
    t2 = TimedTrajectory(traj.times, traj.positions, vel, traj.accelerations, NAMES)
    m = joint_trajectory_msg(t2, NAMES)
    assert list(m.points[-1].velocities) == [0.0] * 6
    with pytest.raises(MessageError):
        joint_trajectory_msg(traj, NAMES[:5])


def test_joint_state_by_name_any_order_with_extras():
    q = np.array([0.1, -0.2, 0.3, -0.4, 0.5, -0.6])
    msg = JointState(name=['gripper'] + list(reversed(NAMES)),
                     position=[0.7] + q[::-1].tolist())
    np.testing.assert_array_equal(joint_state_vector(msg, NAMES), q)
    np.testing.assert_array_equal(joint_state_vector(joint_state_msg(q, NAMES), NAMES), q)


@pytest.mark.parametrize('msg, needle', [
    (JointState(name=list(NAMES[:5]), position=[0.0] * 5), 'lacks joints'),
    (JointState(name=list(ur_joint_names()), position=[0.0] * 6), 'lacks joints'),
    (JointState(name=list(NAMES), position=[0.0] * 5), 'names but'),
    (JointState(name=list(NAMES) + [NAMES[0]], position=[0.0] * 7), 'twice'),
    (JointState(name=list(NAMES), position=[0.0, math.nan, 0, 0, 0, 0]), 'non-finite'),
])
def test_joint_state_rejections(msg, needle):
    with pytest.raises(MessageError, match=needle):
        joint_state_vector(msg, NAMES)


def test_pose_conversions_match_pinocchio():
    import pinocchio as pin
    rng = np.random.default_rng(0)
    for _ in range(50):
        R = pin.exp3(rng.normal(size=3) * 2.0)
        q = quaternion_from_matrix(R)
        ref = np.asarray(pin.Quaternion(R).coeffs())
        ref = -ref if ref[3] < 0 else ref
        np.testing.assert_allclose(q, ref, atol=1e-12)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, rng.normal(size=3)
        np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(T)), T, atol=1e-12)
    arr = np.array([0.1, 0.2, 0.3, 0.0, 0.0, 0.6, 0.8])
    np.testing.assert_array_equal(pose_to_array(array_to_pose(arr)), arr)
    with pytest.raises(MessageError, match='zero length'):
        pose_to_matrix(array_to_pose([0, 0, 0, 0, 0, 0, 0]))
    bad = Pose()
    bad.position.x = math.nan
    with pytest.raises(MessageError, match='NaN'):
        pose_to_matrix(bad)


@pytest.mark.parametrize('quat, needle', [
    ([1e200, 1e200, 1e200, 1e200], 'overflows'),          # |q| = inf: was the identity
    ([1e-170, 0.0, 0.0, 1e-170], 'vanishes'),              # |q|^2 underflows to 0
    ([1e-12, 0.0, 0.0, 0.0], 'vanishes'),
])
def test_extreme_quaternions_are_refused(quat, needle):
    with pytest.raises(MessageError, match=needle):
        pose_to_matrix(array_to_pose([0.1, 0.2, 0.3, *quat]))
    big = pose_to_matrix(array_to_pose([0.0, 0.0, 0.0, 0.0, 0.0, 1e150, 1e150]))  # finite norm
    np.testing.assert_allclose(big[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_checked_stamp_refuses_denormalized_nanosec():
    assert checked_stamp_ns(Time(sec=3, nanosec=999_999_999)) == 3_999_999_999
    with pytest.raises(MessageError, match='nanosec 1000000000 >= 1e9'):
        checked_stamp_ns(Time(sec=3, nanosec=1_000_000_000), 'goal header.stamp')


def test_ee_path():
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 0, 3] = [0.0, 0.1, 0.2]
    path = ee_path_msg(T, 'world', 7)
    assert path.header.frame_id == 'world' and len(path.poses) == 3
    assert [p.pose.position.x for p in path.poses] == [0.0, 0.1, 0.2]
    assert all(p.header.frame_id == 'world' for p in path.poses)
    assert ee_path_msg(np.zeros((0, 4, 4)), 'world').poses == []


def test_ee_path_of_many_poses_equals_one_pose_at_a_time():
    # the path converts every rotation in one batch (issue 16: 10 ms of each ~/plan answer)
    from scipy.spatial.transform import Rotation
    T = np.tile(np.eye(4), (40, 1, 1))
    T[:, :3, :3] = Rotation.random(40, random_state=3).as_matrix()
    T[:, :3, 3] = np.random.default_rng(3).normal(size=(40, 3))
    path = ee_path_msg(T, 'world', 7)
    assert [p.pose for p in path.poses] == [matrix_to_pose(m) for m in T]


def test_durations():
    for t in (0.0, 0.5, 1.000000001, 12.3456789):
        assert abs(duration_to_seconds(seconds_to_duration(t)) - t) < 1e-9
    d = seconds_to_duration(1.9999999999)
    assert (d.sec, d.nanosec) == (2, 0)


def test_validator_uses_the_model_limits_of_a_seven_joint_arm():
    from hacoll_ros.core.robot.robot_model import RobotModel
    panda = RobotModel.from_name('panda')
    names = list(panda.joint_names)
    start = np.array([-0.6, 0.3, 0.0, -2.2, 0.0, 2.5, 0.785])
    goal = start + np.array([2.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    wp = start + np.linspace(0, 1, 20)[:, None] * (goal - start)
    # timed at the UR's pi rad/s: faster than the Panda's 2.175 rad/s on panda_joint1
    fast = joint_trajectory_msg(time_parameterize(wp, TimingOptions(), names), names)
    assert check_jtc_trajectory(fast, names) == []           # UR limits: accepted
    problems = check_jtc_trajectory(fast, names, limits=panda.limits)
    ratio = math.pi / 2.175
    assert any(p.startswith('interpolated velocity reaches') and
               abs(float(p.split()[3]) - ratio) < 0.02 for p in problems), problems
    # timed within the model's limits: accepted with them
    capped = TimingOptions().capped(panda.limits.velocity, panda.limits.acceleration)
    ok = joint_trajectory_msg(time_parameterize(wp, capped, names), names)
    assert check_jtc_trajectory(ok, names, limits=panda.limits) == []
    # positions outside the URDF limits (panda_joint4 must stay below -0.0698 rad)
    out = joint_trajectory_msg(time_parameterize(wp * [1, 1, 1, 0, 1, 1, 1], capped, names),
                               names)
    problems = check_jtc_trajectory(out, names, limits=panda.limits)
    assert any('outside the joint limits' in p and 'panda_joint4' in p for p in problems)
    # the fingers are not the controller's joints; a 6-joint limits object does not fit
    assert check_jtc_trajectory(ok, names[:6], limits=panda.limits)


@pytest.fixture(scope='module')
def bundled_plans():
    from hacoll_ros.core.maps.cost_layers import build_cost_layers
    from hacoll_ros.core.planning.planner import Planner
    from hacoll_ros.core.maps.scene import Scene
    from hacoll_ros.sim.synthetic_map import synthetic_counts
    scene = Scene.load()
    layers = build_cost_layers(synthetic_counts(scene), scene.grid, scene.obstacles)
    planner = Planner.from_scene(scene)
    plans = [planner.plan(task.start, task.goal, method=method, cost_map=layers, rng=seed)
             for task in scene.tasks.values() for method in ('rrt', 'occ', 'occ_sdf')
             for seed in range(3)]
    assert all(p.success for p in plans), [p.reason for p in plans if not p.success]
    return planner, plans


def test_bundled_plans_are_time_optimal_and_jtc_valid(bundled_plans):
    # every planned trajectory: accepted by the controller with the model's limits over the
    # interpolated quintic, and within 1.05x of TOPP-RA's optimum on the same waypoints
    from hacoll_ros.core.planning.timing import ToppraProblem
    planner, plans = bundled_plans
    names = list(planner.robot.joint_names)
    vmax, amax = planner.timing.limits(len(names))
    ratios = []
    for p in plans:
        msg = joint_trajectory_msg(p.trajectory, names)
        assert check_jtc_trajectory(msg, names, max_velocity=vmax, max_acceleration=amax,
                                    limits=planner.robot.limits, tolerance=1e-6,
                                    samples_per_segment=64) == []
        ref = ToppraProblem(p.waypoints, vmax, amax, planner.timing.grid_points,
                            backend='toppra').solve()[0]    # the library's optimum
        timed = time_parameterize(p.waypoints, planner.timing, names)
        assert timed.duration <= 1.05 * ref.duration, (p.method, timed.duration / ref.duration)
        # the old method: the clamped cubic stretched by its worst point; on a near-straight
        # one-joint motion (a_to_c) it is about as fast, on the detours 1.1-1.4x slower
        old = time_parameterize(p.waypoints, TimingOptions(method='spline_scaling'), names)
        ratios.append(old.duration / timed.duration)
        assert ratios[-1] > 0.97, (p.method, ratios[-1])
    assert float(np.median(ratios)) > 1.05, ratios


def test_raw_toppra_samples_break_the_limits_between_points(bundled_plans):
    # TOPP-RA's bang-bang profile sampled into points as it is: the controller's quintic
    # between them overshoots the acceleration limit; the verification + retime fixes that
    from hacoll_ros.core.planning.timing import ToppraProblem
    planner, plans = bundled_plans
    names = list(planner.robot.joint_names)
    vmax, amax = planner.timing.limits(len(names))
    overshoots = 0
    for p in plans:
        prof = ToppraProblem(p.waypoints, vmax, amax).solve()[0]
        t = np.linspace(0.0, prof.duration, 45)
        vel = prof(t, 1)
        vel[[0, -1]] = 0.0
        raw = TimedTrajectory(t, prof(t), vel, prof(t, 2))
        problems = check_jtc_trajectory(joint_trajectory_msg(raw, names), names,
                                        max_velocity=vmax, max_acceleration=amax)
        overshoots += any('interpolated acceleration' in x for x in problems)
    assert overshoots >= len(plans) // 2


def test_cdr_point_count_reads_the_serialized_message_without_decoding():
    from rclpy.serialization import serialize_message
    from hacoll_ros.ros.trajectory_conversions import cdr_trajectory_point_count
    for names, n, frame in ((NAMES, 7, ''), ([], 0, 'base'), (['j'], 1, 'odd_frame_12')):
        msg = JointTrajectory(joint_names=list(names))
        msg.header.frame_id = frame
        msg.points = [JointTrajectoryPoint(positions=[0.5] * len(names)) for _ in range(n)]
        raw = serialize_message(msg)
        assert cdr_trajectory_point_count(raw) == n
        assert cdr_trajectory_point_count(raw[:12]) is None
    assert cdr_trajectory_point_count(b'') is None
    assert cdr_trajectory_point_count(b'\x07\x01\x00\x00' + bytes(40)) is None


def test_many_bad_points_are_reported_first_three_then_counted():
    msg = JointTrajectory(joint_names=list(NAMES))
    msg.points = [JointTrajectoryPoint(positions=[0.1] * 6, effort=[1.0] * 6,
                                       time_from_start=seconds_to_duration(0.1 * (i + 1)))
                  for i in range(10)]
    msg.points[-1].velocities = [0.0] * 6
    effort = [p for p in check_jtc_trajectory(msg, NAMES) if 'effort' in p or 'more' in p]
    assert effort == [f'point {i}: effort is set (the controller takes no effort)'
                      for i in range(3)] + ['... and 7 more point(s) like the last one']
