"""Tests of hacoll_ros.core.planning.rrt_baseline: OMPL RRTConnect paths are collision-free."""

import dataclasses

import numpy as np
import pytest

from hacoll_ros.core.maps.cost_layers import build_cost_layers
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.obstacles import Box, ObstacleSet
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.planning.rrt_baseline import (CollisionChecker, RrtOptions,
                                                   STRAIGHT_LINE_TOLERANCE, decimate_path,
                                                   plan_optimizing, plan_rrt, resample_path,
                                                   shortcut_path, straight_line_deviation)
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.stomp import straight_line
from hacoll_ros.sim.synthetic_map import synthetic_counts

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

    # seed 1: OMPL seed 2 (seed_ompl maps s -> s + 1, so that seeds 0 and 1 differ)
    res = plan_optimizing(robot, obstacles, A, B, cost, 'RRTstar',
                          RrtOptions(time_limit=2.0), seed=1)   # 0.5 s failed on a loaded machine
    assert res.success, res.reason
    assert np.isfinite(res.cost) and res.cost > 0
    assert sum(calls) > 0                  # the Python objective was called from C++
    assert CollisionChecker(robot, obstacles).path_valid(res.waypoints, resolution=0.02)
    with pytest.raises(ConfigError):
        plan_optimizing(robot, obstacles, A, B, cost, 'PRMstar')


# -- the paper's baseline (Planner method 'rrt', options.baseline) on the bundled short task --

@pytest.fixture(scope='module')
def bundled():
    scene = Scene.load()
    layers = build_cost_layers(synthetic_counts(scene), scene.grid, scene.obstacles)
    return scene, layers, Planner.from_scene(scene), scene.tasks['a_to_b']


@pytest.fixture(scope='module')
def baseline_runs(bundled):
    scene, layers, planner, task = bundled
    return [planner.plan(task.start, task.goal, method='rrt', cost_map=layers, rng=s)
            for s in range(10)]


def test_baseline_is_a_sampling_planner_with_spread_over_seeds(bundled, baseline_runs):
    scene, layers, planner, task = bundled
    # the straight line is free of the static obstacles here, so the old baseline (and OMPL's
    # full simplify) returned exactly the line for every seed: zero spread
    assert planner.checker.path_valid(straight_line(task.start, task.goal, 30), 0.01)
    assert all(r.success for r in baseline_runs), [r.reason for r in baseline_runs]
    costs = np.array([r.trajcost for r in baseline_runs])
    lengths = np.array([r.trajlen for r in baseline_runs])
    assert np.std(costs) > 0 and np.std(lengths) > 0
    assert len({tuple(np.round(r.waypoints.ravel(), 9)) for r in baseline_runs}) == 10
    line = straight_line(task.start, task.goal, 30)
    for r in baseline_runs:
        assert not r.straight_line
        assert not np.allclose(r.waypoints, line, atol=1e-3)
        assert r.guess == 'rrt' and r.waypoints.shape == (30, 6)


def test_baseline_is_collision_free_and_ends_exactly(bundled, baseline_runs):
    scene, layers, planner, task = bundled
    for r in baseline_runs:
        np.testing.assert_array_equal(r.waypoints[0], task.start)
        np.testing.assert_array_equal(r.waypoints[-1], task.goal)
        np.testing.assert_array_equal(r.trajectory.positions[0], task.start)
        np.testing.assert_array_equal(r.trajectory.positions[-1], task.goal)
        assert planner.checker.path_valid(r.waypoints, resolution=0.01)
        assert planner.trajectory_valid(r.trajectory)


def test_baseline_same_seed_same_path(bundled, baseline_runs):
    scene, layers, planner, task = bundled
    again = planner.plan(task.start, task.goal, method='rrt', cost_map=layers, rng=3)
    np.testing.assert_array_equal(again.waypoints, baseline_runs[3].waypoints)
    gen_a = planner.plan(task.start, task.goal, method='rrt', rng=np.random.default_rng(8))
    gen_b = planner.plan(task.start, task.goal, method='rrt', rng=np.random.default_rng(8))
    np.testing.assert_array_equal(gen_a.waypoints, gen_b.waypoints)


def test_straight_line_flag(bundled):
    scene, layers, planner, task = bundled
    line = straight_line(task.start, task.goal, 30)
    assert straight_line_deviation(line) == pytest.approx(0.0, abs=1e-12)
    bent = line.copy()
    bent[10, 1] += 0.01
    assert straight_line_deviation(bent) == pytest.approx(0.01, rel=1e-6)
    assert straight_line_deviation(bent, task.start, task.goal) > STRAIGHT_LINE_TOLERANCE
    # the old baseline's simplifier (direct start-goal motion first): the flag is set
    old = dataclasses.replace(PlannerOptions(), baseline=RrtOptions(simplifier='shortcut'))
    res = Planner.from_scene(scene, old).plan(task.start, task.goal, method='rrt',
                                              cost_map=layers, rng=0)
    assert res.success and res.straight_line
    # STOMP moves off the line on this task; the flag says so
    occ = planner.plan(task.start, task.goal, method='occ', cost_map=layers, rng=0)
    assert occ.success and not occ.straight_line


def test_baseline_options_from_config():
    opts = PlannerOptions.from_dict({'baseline': {'range': 0.5}})
    assert opts.baseline.range == 0.5 and opts.baseline.simplifier == 'ompl_steps'
    assert opts.rrt.simplifier == 'shortcut'          # STOMP's guesses keep their simplifier
    with pytest.raises(ConfigError, match='unknown baseline option'):
        PlannerOptions.from_dict({'baseline': {'rnage': 0.5}})
    with pytest.raises(ConfigError):
        RrtOptions(planner='PRM')


def test_ompl_steps_keeps_the_path_valid_around_an_obstacle(setup):
    robot, obstacles = setup
    checker = CollisionChecker(robot, obstacles)
    opts = RrtOptions(simplifier='ompl_steps', simplify_time=1.0, range=0.25, time_limit=5.0)
    res = plan_rrt(robot, obstacles, A, B, opts, seed=2, checker=checker)
    assert res.success, res.reason
    assert checker.path_valid(res.path, resolution=0.01)
    assert checker.path_valid(res.waypoints, resolution=0.01)
    np.testing.assert_array_equal(res.waypoints[[0, -1]], np.stack([A, B]))
    assert not res.straight_line and res.deviation > STRAIGHT_LINE_TOLERANCE


def test_decimate_keeps_a_smoothed_path_valid(setup):
    robot, obstacles = setup
    checker = CollisionChecker(robot, obstacles)
    opts = RrtOptions(simplifier='ompl_steps', simplify_time=1.0, range=0.25, time_limit=5.0,
                      num_waypoints=200)
    res = plan_rrt(robot, obstacles, A, B, opts, seed=4, checker=checker)
    assert res.success and len(res.path) > 30        # B-spline smoothing subdivides
    thin = decimate_path(checker, res.path, 30, 0.05)
    assert 2 <= len(thin) <= 30
    np.testing.assert_array_equal(thin[[0, -1]], res.path[[0, -1]])
    assert checker.path_valid(thin, resolution=0.05)
    assert checker.path_valid(resample_path(thin, 30), resolution=0.05)
