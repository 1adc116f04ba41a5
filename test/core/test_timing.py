"""Tests of core.planning.timing: UR limits and the JointTrajectoryController's rules."""

import math
import subprocess
import sys

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.planning.timing import (TIMING_METHODS, TimedTrajectory, TimingOptions,
                                             ToppraProblem, check_limits, time_parameterize)

SPLINE = TimingOptions(method='spline_scaling')


def _line(a, b, n=30):
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    return a + np.linspace(0, 1, n)[:, None] * (b - a)


def _assert_jtc_valid(traj: TimedTrajectory, waypoints: np.ndarray, opts=None):
    assert traj.times[0] == 0.0
    assert np.all(np.diff(traj.times) > 0.0)                      # strictly increasing
    opts = opts or TimingOptions()
    if opts.method == 'spline_scaling':
        np.testing.assert_array_equal(traj.positions, waypoints)   # waypoints unchanged
    else:
        # every waypoint is a point, in order, unchanged; more points only between them
        M = len(traj.times)
        assert len(waypoints) <= M <= len(waypoints) + opts.num_points
        idx = [int(np.flatnonzero(np.all(traj.positions == w, axis=1))[0]) for w in waypoints]
        assert idx[0] == 0 and idx[-1] == M - 1 and np.all(np.diff(idx) >= 0)
    assert np.all(traj.velocities[0] == 0.0) and np.all(traj.velocities[-1] == 0.0)
    assert traj.velocities.shape == traj.accelerations.shape == traj.positions.shape
    assert traj.positions.shape[1] == waypoints.shape[1]
    vr, ar = check_limits(traj, opts, samples=20000)
    assert vr <= 1.0 + 1e-6 and ar <= 1.0 + 1e-6


@pytest.mark.parametrize('method', TIMING_METHODS)
def test_straight_move_is_within_limits_and_near_time_optimal(method):
    wp = _line(np.zeros(6), [2.1, 0, 0, 0, 0, 0.5])
    opts = TimingOptions(method=method)
    traj = time_parameterize(wp, opts)
    _assert_jtc_valid(traj, wp, opts)
    # rest-to-rest bang-bang optimum of 2.1 rad at 5 rad/s^2 (pi rad/s is not reached)
    t_opt = 2.0 * math.sqrt(2.1 / 5.0)
    assert t_opt <= traj.duration <= (1.25 if method == 'spline_scaling' else 1.05) * t_opt


@pytest.mark.parametrize('method', TIMING_METHODS)
def test_long_move_reaches_but_never_exceeds_the_velocity_limit(method):
    wp = _line(np.zeros(6), [6.0, -3.0, 0, 0, 0, 0], n=40)
    opts = TimingOptions(method=method)
    traj = time_parameterize(wp, opts)
    _assert_jtc_valid(traj, wp, opts)
    vr, _ = check_limits(traj)
    assert vr > 0.8
    # cruise at pi rad/s needs at least distance / v_max; accelerating to it 2 * v / a
    assert traj.duration >= 6.0 / math.pi
    if method == 'toppra':
        assert vr > 0.99
        t_opt = 6.0 / math.pi + math.pi / 5.0
        assert traj.duration <= 1.05 * t_opt


@pytest.mark.parametrize('method', TIMING_METHODS)
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_random_and_curved_paths(seed, method):
    rng = np.random.default_rng(seed)
    wp = np.cumsum(rng.normal(0.0, 0.2, (30, 6)), axis=0)
    opts = TimingOptions(method=method)
    traj = time_parameterize(wp, opts)
    _assert_jtc_valid(traj, wp, opts)


def _smooth_curve(rng, dof=6, n=30):
    """A smooth detour like a planner's: a line plus one or two sine bumps per joint."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    a, b = rng.uniform(-1.5, 1.5, (2, dof))
    bump = rng.uniform(-0.6, 0.6, (2, dof))
    return a + s * (b - a) + bump[0] * np.sin(np.pi * s) + bump[1] * np.sin(2 * np.pi * s)


def _toppra_reference(wp, opts):
    vmax, amax = opts.limits(wp.shape[1])
    # the toppra library's optimum: an independent implementation of TOPP-RA
    return ToppraProblem(wp, vmax, amax, opts.grid_points, backend='toppra').solve()[0].duration


@pytest.mark.parametrize('seed', [0, 1, 2, 3, 4])
def test_toppra_is_within_5_percent_of_time_optimal_on_smooth_paths(seed):
    # the reference: TOPP-RA's own optimum on the same path and limits, without the
    # controller's quintic between the points; the old spline scaling is slower
    wp = _smooth_curve(np.random.default_rng(seed))
    opts = TimingOptions()
    ref = _toppra_reference(wp, opts)
    traj = time_parameterize(wp, opts)
    assert ref <= traj.duration * (1 + 1e-6) and traj.duration <= 1.05 * ref
    old = time_parameterize(wp, SPLINE)
    assert old.duration > 1.05 * traj.duration


@pytest.mark.parametrize('seed', [0, 1])
def test_toppra_on_zigzag_paths_stays_valid_and_beats_spline_scaling(seed):
    # a random walk switches between bang-bang arcs many times per segment: the quintic
    # through the samples needs more slack there (documented: within ~1.1x of TOPP-RA)
    rng = np.random.default_rng(seed)
    wp = np.cumsum(rng.normal(0.0, 0.15, (30, 6)), axis=0)
    opts = TimingOptions()
    traj = time_parameterize(wp, opts)
    _assert_jtc_valid(traj, wp, opts)
    assert traj.duration <= 1.15 * _toppra_reference(wp, opts)
    assert time_parameterize(wp, SPLINE).duration > traj.duration


def test_seven_joints_with_per_joint_limits():
    # the Panda: 7 joints, every joint its own limits
    wp = _smooth_curve(np.random.default_rng(7), dof=7)
    opts = TimingOptions(max_velocity=(2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61),
                         max_acceleration=(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0))
    traj = time_parameterize(wp, opts, joint_names=tuple(f'panda_joint{i}' for i in range(7)))
    _assert_jtc_valid(traj, wp, opts)
    vr, ar = check_limits(traj, opts, samples=20000)
    assert max(vr, ar) > 0.99                                     # some limit is reached
    assert traj.duration <= 1.05 * _toppra_reference(wp, opts)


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
               dict(min_segment=0.0), dict(method='topp'), dict(num_points=1),
               dict(grid_points=2.5), dict(retime_passes=-1), dict(optimum_slack=1.0)):
        with pytest.raises(ConfigError):
            TimingOptions(**kw)


@pytest.mark.parametrize('method', TIMING_METHODS)
def test_standing_still_and_two_points(method):
    opts = TimingOptions(method=method)
    still = np.zeros((30, 6))
    traj = time_parameterize(still, opts)
    assert np.all(np.diff(traj.times) > 0)
    assert np.all(traj.velocities == 0.0)
    two = np.array([np.zeros(6), np.full(6, 0.5)])
    traj = time_parameterize(two, opts)
    _assert_jtc_valid(traj, two, opts)
    # repeated waypoints (a path that pauses) are timed too
    rep = np.concatenate([_line(np.zeros(6), np.full(6, 0.4), 10), np.full((3, 6), 0.4),
                          _line(np.full(6, 0.4), np.zeros(6), 10)])
    traj = time_parameterize(rep, opts)
    vr, ar = check_limits(traj, opts, samples=20000)
    assert vr <= 1 + 1e-6 and ar <= 1 + 1e-6
    np.testing.assert_array_equal(traj.positions[[0, -1]], rep[[0, -1]])


@pytest.mark.parametrize('method', TIMING_METHODS)
def test_sampling_reproduces_the_points(method):
    wp = np.cumsum(np.random.default_rng(4).normal(0.0, 0.1, (12, 6)), axis=0)
    traj = time_parameterize(wp, TimingOptions(method=method),
                             joint_names=tuple(f'j{i}' for i in range(6)))
    q, v, a = traj.sample(traj.times)
    np.testing.assert_allclose(q, traj.positions, atol=1e-12)
    np.testing.assert_allclose(v, traj.velocities, atol=1e-9)
    np.testing.assert_allclose(a, traj.accelerations, atol=1e-6)
    even = traj.evenly_spaced(30)
    np.testing.assert_allclose(even[[0, -1]], wp[[0, -1]], atol=1e-12)
    d = traj.to_dict()
    assert d['joint_names'][0] == 'j0' and len(d['points']) == len(traj.times)
    assert d['points'][-1]['time_from_start'] == pytest.approx(traj.duration)
    if method == 'spline_scaling':
        assert len(traj.times) == 12


def test_sample_is_the_controllers_quintic():
    # between two points the trajectory is the quintic through their pos/vel/acc (what the
    # JointTrajectoryController interpolates), checked against a direct polynomial solve
    times = np.array([0.0, 0.4, 1.0])
    pos = np.array([[0.0], [0.3], [0.5]])
    vel = np.array([[0.0], [1.0], [0.0]])
    acc = np.array([[2.0], [-1.0], [0.5]])
    traj = TimedTrajectory(times, pos, vel, acc)
    t = np.linspace(0.4, 1.0, 7)
    T = 0.6
    A = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
                  [1, T, T ** 2, T ** 3, T ** 4, T ** 5],
                  [0, 1, 2 * T, 3 * T ** 2, 4 * T ** 3, 5 * T ** 4],
                  [0, 0, 2, 6 * T, 12 * T ** 2, 20 * T ** 3]])
    c = np.linalg.solve(A, [0.3, 1.0, -1.0, 0.5, 0.0, 0.5])
    tau = t - 0.4
    q, v, a = traj.sample(t)
    np.testing.assert_allclose(q[:, 0], np.polyval(c[::-1], tau), atol=1e-12)
    np.testing.assert_allclose(v[:, 0], np.polyval(np.polyder(c[::-1]), tau), atol=1e-10)
    np.testing.assert_allclose(a[:, 0], np.polyval(np.polyder(c[::-1], 2), tau), atol=1e-9)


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


def test_toppra_is_imported_without_matplotlib_pyplot():
    # issue 16: toppra.algorithm imports matplotlib.pyplot (0.5-0.7 s) only to plot; the first
    # plan of a node or of hacoll plan paid for it
    code = ('import sys, numpy as np\n'
            'from hacoll_ros.core.planning.timing import time_parameterize\n'
            'time_parameterize(np.array([[0.0] * 6, [0.1] * 6]))\n'
            'assert "matplotlib" not in sys.modules, "matplotlib imported"\n'
            'import toppra.algorithm.algorithm as a\n'
            'assert callable(a.plt.figure)\n'          # a toppra plot imports it on use
            'assert "matplotlib.pyplot" in sys.modules\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr


@pytest.fixture(scope='module')
def rrt_paths():
    """The bundled task's RRT baseline paths (the planner's W waypoints) of several seeds."""
    from hacoll_ros.core.planning.planner import Planner, PlannerOptions
    from hacoll_ros.core.maps.scene import default_config_dir, Scene
    scene = Scene.load()
    planner = Planner.from_scene(scene, PlannerOptions.load(default_config_dir()
                                                            / 'planner.yaml'))
    paths = {}
    for name in ('a_to_b', 'a_to_c'):
        task = scene.tasks[name]
        for seed in (6, 7, 9, 11):      # the seeds that were 1.055-1.064x TOPP-RA
            res = planner.plan(task.start, task.goal, method='rrt', rng=seed)
            assert res.success, res.reason
            paths[f'{name} rrt seed {seed}'] = res.waypoints
    return planner.timing, paths


def test_toppra_within_5_percent_of_time_optimal_on_the_tasks_rrt_paths(rrt_paths):
    # issue 16 item 6: the acceleration bound is lowered only for the joints whose quintic
    # overshoots (lowering every joint's bound there cost up to 6.4 % on these paths)
    opts, paths = rrt_paths
    ratios = {}
    for label, wp in paths.items():
        traj = time_parameterize(wp, opts)
        _assert_jtc_valid(traj, wp, opts)
        vr, ar = check_limits(traj, opts, samples=20000)
        assert vr <= 1.0 + 1e-6 and ar <= 1.0 + 1e-6, (label, vr, ar)
        ratios[label] = traj.duration / _toppra_reference(wp, opts)
    assert max(ratios.values()) <= 1.05, ratios
