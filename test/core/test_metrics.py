"""Tests of core.planning.metrics: eqs. (9) and (10), execution time, penetration share."""

import math

import numpy as np
import pytest

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.planning.metrics import (evaluate, metric_configurations, penetration_share,
                                              sphere_depths, state_costs, trajcost, trajlen,
                                              volume_intrusion)
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.planning.timing import time_parameterize

GRID = VoxelGrid([-1.2, -1.2, -0.4], 0.05, (48, 48, 36))


@pytest.fixture(scope='module')
def robot():
    return RobotModel.from_name('ur5e')


def _pan(a, b, n=30):
    q0 = np.array([0.0, -1.31, 2.28, -2.54, -1.5708, 0.0])
    wp = np.repeat(q0[None], n, axis=0)
    wp[:, 0] = np.linspace(a, b, n)
    return wp


def test_trajcost_of_a_constant_map(robot):
    traj = time_parameterize(_pan(-0.5, 1.5))
    cmap = CostMap(GRID, np.full(GRID.shape, 0.25), outside=0.25)
    assert trajcost(traj, robot, cmap) == pytest.approx(30 * robot.num_points * 0.25)
    assert trajcost(traj, robot, cmap, num=10) == pytest.approx(10 * robot.num_points * 0.25)


def test_trajcost_sums_eq8_over_evenly_timed_configurations(robot):
    traj = time_parameterize(_pan(-0.5, 1.5))
    values = np.random.default_rng(0).uniform(0, 1, GRID.shape)
    cmap = CostMap(GRID, values)
    q = traj.sample(np.linspace(0, traj.duration, 30))[0]
    expected = sum(cmap.query(robot.sample_points(qi)).sum() for qi in q)
    assert trajcost(traj, robot, cmap) == pytest.approx(expected)
    np.testing.assert_allclose(state_costs(robot, cmap, q).sum(), expected)


def test_trajlen_of_a_pan_rotation(robot):
    wp = _pan(0.0, math.pi / 2)
    ee = robot.ee_pose(wp[0])[:3, 3]
    radius = math.hypot(ee[0], ee[1])
    # evenly spaced pan angles: 29 chords of a circle of that radius
    expected = 29 * 2 * radius * math.sin((math.pi / 2) / 29 / 2)
    assert trajlen(wp, robot) == pytest.approx(expected, rel=1e-9)
    timed = time_parameterize(wp)
    # the timed trajectory runs the same arc (slower at the ends): a little shorter in chords
    assert trajlen(timed, robot) == pytest.approx(expected, rel=0.02)
    assert trajlen(timed, robot) <= radius * math.pi / 2 + 1e-9


def test_penetration_share_and_evaluate(robot):
    traj = time_parameterize(_pan(-0.5, 1.5))
    assert penetration_share(traj, robot, np.zeros(GRID.shape, int), GRID) == 0.0
    assert penetration_share(traj, robot, np.ones(GRID.shape, int), GRID) == 1.0
    H = np.zeros(GRID.shape, int)
    H[:, :, :GRID.shape[2] // 2] = 3   # the lower half of the grid: z < 0.5 m
    share = penetration_share(traj, robot, H, GRID)
    pts = robot.sample_points(traj.evenly_spaced(30))
    assert share == pytest.approx(float(np.mean(pts[..., 2] < 0.5)))
    m = evaluate(traj, robot, CostMap(GRID, np.ones(GRID.shape)), counts=H)
    assert m.exec_time == traj.duration and m.penetration == share
    assert m.trajcost == pytest.approx(30 * robot.num_points)
    assert 'trajcost=' in m.line()
    assert math.isnan(evaluate(traj, robot).trajcost)


def test_metric_configurations_inputs():
    wp = _pan(0.0, 1.0, n=7)
    q = metric_configurations(wp, 13)
    assert q.shape == (13, 6)
    np.testing.assert_allclose(q[[0, -1]], wp[[0, -1]])
    with pytest.raises(ConfigError):
        metric_configurations(wp, 1)
    with pytest.raises(ConfigError):
        metric_configurations(np.zeros(6), 30)


# -- robot-volume intrusion ------------------------------------------------------------------
BOX_GRID = VoxelGrid([0.0, 0.0, 0.0], 0.1, (10, 10, 10))


def _box_occupied():
    occ = np.zeros(BOX_GRID.shape, bool)
    occ[5:8, 3:7, 3:7] = True        # the box x in [0.5, 0.8], y and z in [0.3, 0.7] m
    return occ


@pytest.mark.parametrize('centre, radius, depth', [
    ((0.42, 0.5, 0.5), 0.10, 0.02),                          # 8 cm before the x = 0.5 face
    ((0.45, 0.25, 0.5), 0.10, 0.1 - math.hypot(0.05, 0.05)),  # beside the edge x=0.5, y=0.3
    ((0.45, 0.25, 0.25), 0.10, 0.1 - math.sqrt(3) * 0.05),   # beside the corner
    ((0.55, 0.5, 0.5), 0.10, 0.15),     # centre 5 cm inside: the radius plus 5 cm
    ((0.65, 0.5, 0.5), 0.02, 0.17),     # centre 15 cm deep (farther than the reach of r)
    ((0.40, 0.5, 0.5), 0.10, 0.0),      # touching the face: no intrusion
    ((0.30, 0.5, 0.5), 0.10, 0.0),      # 20 cm away
    ((-0.5, 0.5, 0.5), 0.30, 0.0),      # outside the grid
])
def test_sphere_depth_into_an_occupied_box_by_hand(centre, radius, depth):
    got = sphere_depths(np.array([centre]), np.array([radius]), _box_occupied(), BOX_GRID)
    if centre[0] == 0.65:
        # the nearest free voxel is 15 cm away, beyond ceil(0.02 / 0.1) = 1 voxel of reach:
        # the documented lower bound r + reach (0.02 + 0.1)
        assert got[0] == pytest.approx(0.12)
    else:
        assert got[0] == pytest.approx(depth, abs=1e-12)


def test_sphere_depth_at_the_grid_border_counts_outside_as_free():
    occ = np.zeros(BOX_GRID.shape, bool)
    occ[9, :, :] = True                  # the last slab, x in [0.9, 1.0]
    got = sphere_depths(np.array([[0.97, 0.5, 0.5], [0.85, 0.5, 0.5]]),
                        np.array([0.01, 0.1]), occ, BOX_GRID)
    np.testing.assert_allclose(got, [0.01 + 0.03, 0.05], atol=1e-12)
    with pytest.raises(ConfigError):
        sphere_depths(np.array([[0.5, 0.5, np.nan]]), np.array([0.1]), occ, BOX_GRID)


def _box_distance(p, lo, hi):
    out = np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=-1)
    inside = np.all((p >= lo) & (p <= hi), axis=-1)
    depth_in = np.min(np.minimum(p - lo, hi - p), axis=-1)
    return np.where(inside, -depth_in, out)


def test_volume_intrusion_of_a_timed_motion_against_brute_force(robot):
    traj = time_parameterize(_pan(-0.5, 1.5))
    grid = VoxelGrid([-1.2, -1.2, -0.425], 0.05, (48, 48, 36))
    H = np.zeros(grid.shape, int)
    # a box under the tool's path (tool0 sweeps a circle at z = 0.15 m): x and y in
    # [0.2, 0.45], z in [-0.025, 0.125]; the last sphere (r = 4.5 cm) enters it by 2 cm
    lo, hi = np.array([0.2, 0.2, -0.025]), np.array([0.45, 0.45, 0.125])
    i0 = np.round((lo - grid.origin) / grid.resolution).astype(int)
    i1 = np.round((hi - grid.origin) / grid.resolution).astype(int)
    H[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]] = 1
    H[0, 0, 0] = 7                        # far away
    vi = volume_intrusion(traj, robot, H, grid)
    t = np.linspace(0.0, traj.duration, 4001)
    pts = robot.sample_points(traj.sample(t)[0])
    depth = np.maximum(robot.point_radii - _box_distance(pts, lo, hi), 0.0)
    assert depth.max() > 0.015                # the case is not trivial
    assert vi.depth == pytest.approx(depth.max(), abs=2e-3)
    assert vi.fraction == pytest.approx(np.mean(depth.max(axis=1) > 1e-9), abs=0.02)
    assert vi.samples >= traj.duration / 0.01
    assert 0.0 <= vi.time_of_max <= traj.duration and 0 <= vi.point_of_max < robot.num_points
    # the centres alone (radius 0) intrude less: the volume is what the metric measures
    centre_depth = np.maximum(-_box_distance(pts, lo, hi), 0.0).max()
    assert centre_depth < vi.depth
    # a count threshold above the box's counts: nothing intrudes
    none = volume_intrusion(traj, robot, H, grid, min_count=2)
    assert none.depth == 0.0 and none.fraction == 0.0 and none.point_of_max == -1
    # plain waypoints are interpolated linearly
    assert volume_intrusion(_pan(-0.5, 1.5), robot, H, grid).depth == pytest.approx(
        depth.max(), abs=5e-3)
    for bad in ({'min_count': 0}, {'min_count': 1.5}, {'time_step': 0.0}):
        with pytest.raises(ConfigError):
            volume_intrusion(traj, robot, H, grid, **bad)
