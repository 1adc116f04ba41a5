"""Tests of hacoll_ros.core.metrics: eqs. (9) and (10), execution time, penetration share."""

import math

import numpy as np
import pytest

from hacoll_ros.core.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.metrics import (evaluate, metric_configurations, penetration_share,
                                     state_costs, trajcost, trajlen)
from hacoll_ros.core.robot_model import RobotModel
from hacoll_ros.core.timing import time_parameterize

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
