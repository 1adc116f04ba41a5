"""Tests of core.planning.map_timing and the planner's human-aware timing from the map."""

import dataclasses

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from hacoll_ros.core.maps.cost_layers import build_cost_layers
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.planning.map_timing import (HumanDistance, MapSpeedBound, MapTimingOptions,
                                                 speed_limit)
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.maps.scene import default_config_dir, Scene
from hacoll_ros.core.planning.timing import check_limits, time_parameterize
from hacoll_ros.sim.synthetic_map import synthetic_counts

ON = MapTimingOptions(enabled=True)


@pytest.fixture(scope='module')
def scene():
    return Scene.load()


@pytest.fixture(scope='module')
def layers(scene):
    return build_cost_layers(synthetic_counts(scene), scene.grid, scene.obstacles)


@pytest.fixture(scope='module')
def far_layers(scene):
    """A small region about a metre from the arm's a_to_b motion: the bound binds only fast."""
    c = scene.grid.centers()
    H = (np.linalg.norm(c - np.array([0.9, 1.2, 0.6]), axis=-1) < 0.08).astype(np.int64)
    return build_cost_layers(H, scene.grid, scene.obstacles)


@pytest.fixture(scope='module')
def planners(scene):
    return (Planner.from_scene(scene),
            Planner.from_scene(scene, dataclasses.replace(PlannerOptions(), map_timing=ON)))


@pytest.fixture(scope='module')
def plans(layers, planners, scene):
    task = scene.tasks['a_to_b']
    return {m: planners[0].plan(task.start, task.goal, method=m, cost_map=layers, rng=0)
            for m in ('rrt', 'occ', 'occ_sdf')}


def _independent_check(traj, robot, layers, opts, vmax, amax):
    """
    Recompute d and S_p at every point of ``traj`` from the map; assert S_p <= d or the floor.

    Not through map_timing: the distance is scipy's RegularGridInterpolator over the sdf at
    the voxel centres, the sphere speeds finite differences of the executed quintic in time.
    Returns the share of moving points at the floor.
    """
    g = layers.grid
    axes = [g.origin[a] + (np.arange(g.shape[a]) + 0.5) * g.resolution for a in range(3)]
    interp = RegularGridInterpolator(axes, layers.sdf)
    lo = np.array([a[0] for a in axes])
    hi = np.array([a[-1] for a in axes])
    h = 1e-5
    floor_points = moving = 0
    for i, t in enumerate(traj.times):
        qd = traj.velocities[i]
        if not np.any(qd != 0.0):
            continue
        moving += 1
        pts = robot.sample_points(traj.positions[i])
        clamped = np.clip(pts, lo, hi)
        d = float(np.min(interp(clamped) - np.linalg.norm(pts - clamped, axis=1)
                         - robot.point_radii))
        q_minus, q_plus = traj.sample(np.array([t - h, t + h]))[0] if 0 < t < traj.duration \
            else (traj.positions[i] - h * qd, traj.positions[i] + h * qd)
        v_r = float(np.max(np.linalg.norm(robot.sample_points(q_plus)
                                          - robot.sample_points(q_minus), axis=1)) / (2 * h))
        t2 = float(np.max(np.abs(qd) / (0.9 * amax)))
        t_s = t2 + 0.2
        s_p = (opts.human_speed * (opts.reaction_time + t_s) + v_r * opts.reaction_time
               + v_r * t_s / 2 + opts.separation_distance + opts.uncertainty)
        fraction = float(np.max(np.abs(qd) / vmax))
        at_floor = fraction <= opts.min_speed_fraction * (1 + 1e-6)
        assert s_p <= d * (1 + 1e-3) + 1e-4 or at_floor, (i, s_p, d, fraction)
        floor_points += at_floor and s_p > d
    return floor_points / max(moving, 1)


def _assert_same_path_and_limits(timed, reference, waypoints, planner):
    """Every waypoint a point, unchanged, in order; limits over the quintic; not faster."""
    idx = [int(np.flatnonzero(np.all(timed.positions == w, axis=1))[0]) for w in waypoints]
    assert idx[0] == 0 and idx[-1] == len(timed.times) - 1 and np.all(np.diff(idx) >= 0)
    vr, ar = check_limits(timed, planner.timing, samples=20000)
    assert vr <= 1.0 + 1e-6 and ar <= 1.0 + 1e-6
    assert timed.duration >= reference.duration * (1 - 1e-9)
    assert planner.trajectory_valid(timed)


@pytest.mark.parametrize('method', ['rrt', 'occ', 'occ_sdf'])
def test_bound_holds_at_every_point_and_the_path_and_limits_are_kept(method, plans, planners,
                                                                     layers):
    off, on = planners
    wp = plans[method].waypoints
    reference = off.time_path(wp, method, layers)
    timed = on.time_path(wp, method, layers)
    np.testing.assert_array_equal(reference.positions, plans[method].trajectory.positions)
    _assert_same_path_and_limits(timed, reference, wp, on)
    vmax, amax = on.timing.limits(on.robot.dof)
    _independent_check(timed, on.robot, layers, ON, vmax, amax)
    assert timed.duration > reference.duration * 1.5     # the person's region is near A -> B


def test_a_far_region_binds_by_the_stop_not_the_floor(far_layers, planners, scene):
    off, on = planners
    task = scene.tasks['a_to_b']
    res = on.plan(task.start, task.goal, method='occ_sdf', cost_map=far_layers, rng=0)
    assert res.success and res.map_timing
    reference = off.time_path(res.waypoints, 'occ_sdf', far_layers)
    _assert_same_path_and_limits(res.trajectory, reference, res.waypoints, on)
    vmax, amax = on.timing.limits(on.robot.dof)
    assert _independent_check(res.trajectory, on.robot, far_layers, ON, vmax, amax) == 0.0
    bound = on.speed_bound('occ_sdf', far_layers)
    k = bound(res.trajectory.positions[1:-1], res.trajectory.velocities[1:-1])
    assert np.min(k) == pytest.approx(1.0, abs=0.05)     # it binds somewhere ...
    assert reference.duration * 1.01 < res.trajectory.duration < 3.0 * reference.duration


def test_off_is_todays_timing_exactly(plans, planners, layers, scene):
    off, on = planners
    plain = Planner.from_scene(scene, dataclasses.replace(
        PlannerOptions(), map_timing=MapTimingOptions(enabled=False, human_speed=3.0)))
    task = scene.tasks['a_to_b']
    for method, res in plans.items():
        again = plain.plan(task.start, task.goal, method=method, cost_map=layers, rng=0)
        for name in ('times', 'positions', 'velocities', 'accelerations'):
            np.testing.assert_array_equal(getattr(again.trajectory, name),
                                          getattr(res.trajectory, name))
        assert not res.map_timing and not again.map_timing
        direct = time_parameterize(res.waypoints, off.timing, off.robot.joint_names)
        bounded_none = time_parameterize(res.waypoints, off.timing, off.robot.joint_names,
                                         speed_bound=None)
        np.testing.assert_array_equal(direct.times, bounded_none.times)
        np.testing.assert_array_equal(direct.velocities, bounded_none.velocities)


def test_plan_with_the_option_on_reports_it_and_only_for_its_methods(layers, scene):
    task = scene.tasks['a_to_b']
    only = Planner.from_scene(scene, dataclasses.replace(
        PlannerOptions(), map_timing=MapTimingOptions(enabled=True, methods=['occ_sdf'])))
    plain = Planner.from_scene(scene)
    a = only.plan(task.start, task.goal, method='occ', cost_map=layers, rng=1)
    b = plain.plan(task.start, task.goal, method='occ', cost_map=layers, rng=1)
    assert not a.map_timing
    np.testing.assert_array_equal(a.trajectory.times, b.trajectory.times)
    c = only.plan(task.start, task.goal, method='occ_sdf', cost_map=layers, rng=1)
    assert c.success and c.map_timing and c.exec_time > c.trajectory.duration * 0.99


def test_a_plain_cost_map_has_no_distance_field(layers, planners, scene, caplog):
    _, on = planners
    task = scene.tasks['a_to_b']
    res = on.plan(task.start, task.goal, method='occ', cost_map=layers.preset_map('occ'),
                  rng=0)
    assert res.success and not res.map_timing
    assert 'no distance field' in caplog.text
    hd = HumanDistance.from_counts(synthetic_counts(scene), scene.grid)
    np.testing.assert_array_equal(hd.sdf, layers.sdf)   # the same EDT as the cost layers
    res = on.plan(task.start, task.goal, method='occ', cost_map=layers.preset_map('occ'),
                  rng=0, human_distance=hd)
    assert res.success and res.map_timing


def test_an_empty_map_does_not_bound(planners, scene):
    _, on = planners
    empty = build_cost_layers(np.zeros(scene.grid.shape, np.int64), scene.grid)
    assert on.speed_bound('occ', empty) is None


def test_speed_limit_is_the_root_of_the_protective_distance():
    o = MapTimingOptions(enabled=True)
    d = np.array([2.0, 1.2, 0.5, -0.1])
    cv, ct, frac = np.full(4, 1.3), np.full(4, 0.4), np.full(4, 0.5)
    k = speed_limit(d, cv, ct, frac, o)
    v, t2 = k[:2] * cv[:2], k[:2] * ct[:2]
    s_p = o.human_speed * (o.reaction_time + t2 + 0.2) + v * o.reaction_time \
        + v * (t2 + 0.2) / 2 + o.separation_distance
    np.testing.assert_allclose(s_p, d[:2], rtol=1e-12)
    np.testing.assert_allclose(k[2:], o.min_speed_fraction / 0.5)   # floor: too near
    assert o.rest_distance == pytest.approx(1.6 * 0.4 + 0.15)
    # homogeneous: twice the velocity, half the factor
    np.testing.assert_allclose(speed_limit(d, 2 * cv, 2 * ct, 2 * frac, o), k / 2)


def test_distance_outside_the_grid_is_a_lower_bound(layers, scene):
    hd = HumanDistance.from_layers(layers)
    inside = scene.grid.centers()[0, 0, 0]
    out = inside - np.array([0.3, 0.0, 0.0])
    assert hd.query(out) == pytest.approx(hd.query(inside) - 0.3)


def test_options_from_a_config_file_per_preset(tmp_path):
    path = tmp_path / 'planner.yaml'
    path.write_text('planner:\n  map_timing:\n    enabled: true\n    methods: [occ_sdf]\n'
                    '    human_speed: 2.0\n    min_speed_fraction: 0.2\n')
    opts = PlannerOptions.load(path)
    assert opts.map_timing.applies_to('occ_sdf') and not opts.map_timing.applies_to('occ')
    assert not opts.map_timing.applies_to('rrt')
    assert opts.map_timing.human_speed == 2.0 and opts.map_timing.min_speed_fraction == 0.2
    assert not PlannerOptions.load(
        default_config_dir() / 'planner.yaml').map_timing.enabled   # bundled: off
    path.write_text('planner:\n  map_timing:\n    enable: true\n')
    with pytest.raises(ConfigError, match='unknown map_timing option'):
        PlannerOptions.load(path)


@pytest.mark.parametrize('kwargs, words', [
    ({'enabled': 'yes'}, 'map_timing enabled must be true or false'),
    ({'human_speed': -1.0}, 'map_timing human_speed must be a finite number >= 0'),
    ({'reaction_time': float('nan')}, 'map_timing reaction_time must be a finite number'),
    ({'separation_distance': 'x'}, 'map_timing separation_distance must be'),
    ({'min_speed_fraction': 0.0}, 'map_timing min_speed_fraction must be a finite number > 0'),
    ({'min_speed_fraction': 1.5}, r'min_speed_fraction must be in \(0, 1\]'),
    ({'methods': ['occ', 'stomp']}, 'map_timing methods must be distinct names of'),
])
def test_bad_values_refused_with_the_message(kwargs, words):
    with pytest.raises(ConfigError, match=words):
        MapTimingOptions(**kwargs)


def test_bound_object_matches_its_terms(layers, planners, plans):
    _, on = planners
    bound = on.speed_bound('occ', layers)
    assert isinstance(bound, MapSpeedBound)
    traj = plans['occ'].trajectory
    d = bound.clearance(traj.positions)
    d2, cv, ct, frac = bound.terms(traj.positions, traj.velocities)
    np.testing.assert_allclose(d, d2)
    assert np.all(cv[1:-1] > 0) and cv[0] == 0.0


def test_spline_scaling_is_stretched_into_the_bound(plans, planners, layers):
    _, on = planners
    wp = plans['occ'].waypoints
    opts = dataclasses.replace(on.timing, method='spline_scaling')
    bound = on.speed_bound('occ', layers)
    plain = time_parameterize(wp, opts, on.robot.joint_names)
    timed = time_parameterize(wp, opts, on.robot.joint_names, bound)
    np.testing.assert_array_equal(timed.positions, wp)
    assert timed.duration > plain.duration
    vr, ar = check_limits(timed, opts)
    assert vr <= 1.0 + 1e-6 and ar <= 1.0 + 1e-6
    vmax, amax = opts.limits(on.robot.dof)
    _independent_check(timed, on.robot, layers, ON, vmax, amax)
