"""Tests of hacoll_ros.core.rrt_baseline: OMPL RRTConnect paths are collision-free."""

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.obstacles import Box, ObstacleSet
from hacoll_ros.core.robot_model import RobotModel
from hacoll_ros.core.rrt_baseline import (CollisionChecker, RrtOptions, plan_optimizing,
                                          plan_rrt, resample_path, shortcut_path)
from hacoll_ros.core.scene import Scene
from hacoll_ros.core.stomp import straight_line

A = np.array([-0.65, -1.31, 2.28, -2.54, -1.5708, 0.0])
B = np.array([2.05, -1.31, 2.28, -2.54, -1.5708, 0.0])


@pytest.fixture(scope='module')
def setup():
    scene = Scene.load()
    robot = RobotModel.from_scene(scene)
    # a pillar on the straight path's tool arc (radius ~0.45 m): the line A -> B collides
    pillar = Box('pillar', [0.33, 0.30, 0.25], [0.12, 0.12, 0.5])
    obstacles = ObstacleSet(scene.obstacles.obstacles + (pillar,))
    return robot, obstacles


def test_checker_flags_table_and_limits(setup):
    robot, obstacles = setup
    checker = CollisionChecker(robot, obstacles)
    assert checker.valid(A[None])[0] and checker.valid(B[None])[0]
    down = np.array([0.0, 0.3, 1.0, -1.3, -1.57, 0.0])     # arm folded into the table
    assert robot.sample_points(down)[:, 2].min() < 0.0
    assert checker.colliding(down[None])[0] and not checker.valid(down[None])[0]
    out = A.copy()
    out[2] = 3.5                                           # elbow beyond +-pi
    assert not checker.valid(out[None])[0]
    nan = A.copy()
    nan[0] = np.nan
    assert not checker.valid(nan[None])[0]
    assert not checker.path_valid(straight_line(A, B, 30))
    idx, q = checker.first_invalid(straight_line(A, B, 30))
    assert checker.colliding(q[None])[0]


def test_rrt_path_is_collision_free(setup):
    robot, obstacles = setup
    checker = CollisionChecker(robot, obstacles)
    res = plan_rrt(robot, obstacles, A, B, RrtOptions(time_limit=5.0), seed=3)
    assert res.success, res.reason
    assert res.waypoints.shape == (30, 6)
    np.testing.assert_array_equal(res.waypoints[0], A)
    np.testing.assert_array_equal(res.waypoints[-1], B)
    # densely checked: every configuration between the waypoints is valid
    assert checker.path_valid(res.waypoints, resolution=0.01)
    assert checker.path_valid(res.path, resolution=0.01)
    # the shortcut simplifier keeps the vertices of the resampled path
    for v in res.path:
        assert np.min(np.linalg.norm(res.waypoints - v, axis=1)) < 1e-9


def test_rrt_is_reproducible_by_seed(setup):
    robot, obstacles = setup
    opts = RrtOptions(simplifier='none')
    a = plan_rrt(robot, obstacles, A, B, opts, seed=5)
    b = plan_rrt(robot, obstacles, A, B, opts, seed=9)
    c = plan_rrt(robot, obstacles, A, B, opts, seed=5)
    assert a.success and b.success and c.success
    np.testing.assert_array_equal(a.path, c.path)
    assert a.path.shape != b.path.shape or not np.array_equal(a.path, b.path)


def test_rrt_refuses_invalid_ends(setup):
    robot, obstacles = setup
    down = np.array([0.0, 0.3, 1.0, -1.3, -1.57, 0.0])
    res = plan_rrt(robot, obstacles, down, B, seed=1)
    assert res.status == 'failed' and 'start' in res.reason
    res = plan_rrt(robot, obstacles, A, down, seed=1)
    assert res.status == 'failed' and 'goal' in res.reason


def test_rrt_with_ompl_simplifier(setup):
    robot, obstacles = setup
    res = plan_rrt(robot, obstacles, A, B, RrtOptions(simplifier='ompl', simplify_time=0.05),
                   seed=5)
    assert res.success
    assert CollisionChecker(robot, obstacles).path_valid(res.waypoints, resolution=0.01)
    with pytest.raises(ConfigError):
        RrtOptions(simplifier='magic')


def test_resample_keeps_vertices_and_count():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 3.0]])
    out = resample_path(path, 30)
    assert out.shape == (30, 2)
    for v in path:
        assert np.min(np.linalg.norm(out - v, axis=1)) < 1e-12
    steps = np.linalg.norm(np.diff(out, axis=0), axis=1)
    assert steps.max() < 0.16 and steps.min() > 0.1
    short = resample_path(path, 2)
    np.testing.assert_allclose(short, path[[0, -1]])
    np.testing.assert_allclose(resample_path(path[:1], 5), np.zeros((5, 2)))


def test_shortcut_never_lengthens_or_invalidates(setup):
    robot, obstacles = setup
    checker = CollisionChecker(robot, obstacles)
    res = plan_rrt(robot, obstacles, A, B, RrtOptions(simplifier='none'), seed=11)
    assert res.success
    raw = res.path
    short = shortcut_path(checker, raw, np.random.default_rng(0), 0.05, attempts=30)

    def length(p):
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())

    assert length(short) <= length(raw) + 1e-9
    assert checker.path_valid(short, resolution=0.01)
    np.testing.assert_array_equal(short[[0, -1]], raw[[0, -1]])


def test_optimizing_planner_with_cost_objective(setup):
    robot, obstacles = setup
    calls = []

    def cost(q):
        calls.append(len(q))
        return np.abs(q[:, 1] + 1.31) + 0.1

    res = plan_optimizing(robot, obstacles, A, B, cost, 'RRTstar',
                          RrtOptions(time_limit=0.5), seed=2)
    assert res.success, res.reason
    assert np.isfinite(res.cost) and res.cost > 0
    assert sum(calls) > 0                  # the Python objective was called from C++
    assert CollisionChecker(robot, obstacles).path_valid(res.waypoints, resolution=0.02)
    with pytest.raises(ConfigError):
        plan_optimizing(robot, obstacles, A, B, cost, 'PRMstar')
