"""Tests of hacoll_ros.core.timing: UR limits and the JointTrajectoryController's rules."""

import math

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.timing import (TimedTrajectory, TimingOptions, check_limits,
                                    time_parameterize)


def _line(a, b, n=30):
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    return a + np.linspace(0, 1, n)[:, None] * (b - a)


def _assert_jtc_valid(traj: TimedTrajectory, waypoints: np.ndarray, opts=None):
    assert traj.times[0] == 0.0
    assert np.all(np.diff(traj.times) > 0.0)                      # strictly increasing
    np.testing.assert_array_equal(traj.positions, waypoints)       # waypoints unchanged
    assert np.all(traj.velocities[0] == 0.0) and np.all(traj.velocities[-1] == 0.0)
    assert traj.velocities.shape == traj.accelerations.shape == waypoints.shape
    vr, ar = check_limits(traj, opts)
    assert vr <= 1.0 + 1e-6 and ar <= 1.0 + 1e-6


def test_straight_move_is_within_limits_and_near_time_optimal():
    wp = _line(np.zeros(6), [2.1, 0, 0, 0, 0, 0.5])
    traj = time_parameterize(wp)
    _assert_jtc_valid(traj, wp)
    # rest-to-rest bang-bang optimum of 2.1 rad at 5 rad/s^2 (pi rad/s is not reached)
    t_opt = 2.0 * math.sqrt(2.1 / 5.0)
    assert t_opt <= traj.duration <= 1.25 * t_opt


def test_long_move_reaches_but_never_exceeds_the_velocity_limit():
    wp = _line(np.zeros(6), [6.0, -3.0, 0, 0, 0, 0], n=40)
    traj = time_parameterize(wp)
    _assert_jtc_valid(traj, wp)
    vr, _ = check_limits(traj)
    assert vr > 0.8
    # cruise at pi rad/s needs at least distance / v_max
    assert traj.duration >= 6.0 / math.pi


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_random_and_curved_paths(seed):
    rng = np.random.default_rng(seed)
    wp = np.cumsum(rng.normal(0.0, 0.2, (30, 6)), axis=0)
    traj = time_parameterize(wp)
    _assert_jtc_valid(traj, wp)


def test_configurable_limits():
    wp = _line(np.zeros(6), np.full(6, 1.0))
    fast = time_parameterize(wp)
    opts = TimingOptions(max_velocity=1.0, max_acceleration=(1.0, 2, 2, 2, 2, 2))
    slow = time_parameterize(wp, opts)
    _assert_jtc_valid(slow, wp, opts)
    assert slow.duration > fast.duration
    scaled = TimingOptions(velocity_scale=0.5, acceleration_scale=0.25)
    traj = time_parameterize(wp, scaled)
    _assert_jtc_valid(traj, wp, scaled)
    for kw in (dict(max_velocity=0.0), dict(max_acceleration=-1.0), dict(velocity_scale=1.5),
               dict(min_segment=0.0)):
        with pytest.raises(ConfigError):
            TimingOptions(**kw)


def test_standing_still_and_two_points():
    still = np.zeros((30, 6))
    traj = time_parameterize(still)
    assert np.all(np.diff(traj.times) > 0)
    assert np.all(traj.velocities == 0.0)
    two = np.array([np.zeros(6), np.full(6, 0.5)])
    traj = time_parameterize(two)
    _assert_jtc_valid(traj, two)


def test_sampling_reproduces_the_points():
    wp = np.cumsum(np.random.default_rng(4).normal(0.0, 0.1, (12, 6)), axis=0)
    traj = time_parameterize(wp, joint_names=tuple(f'j{i}' for i in range(6)))
    q, v, a = traj.sample(traj.times)
    np.testing.assert_allclose(q, wp, atol=1e-12)
    np.testing.assert_allclose(v, traj.velocities, atol=1e-9)
    np.testing.assert_allclose(a, traj.accelerations, atol=1e-6)
    even = traj.evenly_spaced(30)
    np.testing.assert_allclose(even[[0, -1]], wp[[0, -1]], atol=1e-12)
    d = traj.to_dict()
    assert d['joint_names'][0] == 'j0' and len(d['points']) == 12
    assert d['points'][-1]['time_from_start'] == pytest.approx(traj.duration)


def test_bad_input():
    with pytest.raises(ConfigError):
        time_parameterize(np.zeros((1, 6)))
    bad = np.zeros((5, 6))
    bad[2, 1] = np.nan
    with pytest.raises(ConfigError):
        time_parameterize(bad)
    with pytest.raises(ConfigError):
        TimedTrajectory(np.array([0.0, 0.0]), np.zeros((2, 6)), np.zeros((2, 6)),
                        np.zeros((2, 6)))


def test_capped_lowers_the_limits_to_a_robot_per_joint():
    opts = TimingOptions(max_velocity=math.pi, max_acceleration=5.0, velocity_scale=0.5)
    capped = opts.capped([2.175, 2.175, 4.0], [15.0, 3.0, 20.0])
    np.testing.assert_allclose(capped.limits(3)[0], 0.5 * np.array([2.175, 2.175, math.pi]))
    np.testing.assert_allclose(capped.limits(3)[1], [5.0, 3.0, 5.0])
    # the same limits as configured: the options' numbers, unchanged
    same = TimingOptions().capped(np.full(6, math.pi), np.full(6, 5.0))
    np.testing.assert_array_equal(same.limits(6)[0], TimingOptions().limits(6)[0])
    with pytest.raises(ConfigError, match='do not fit a robot with 7 joints'):
        TimingOptions(max_velocity=(1.0,) * 6).capped(np.ones(7), np.ones(7))
