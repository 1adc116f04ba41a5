"""Tests of hacoll_ros.core.planning.planner: the pipeline, its failure modes and its results."""

import dataclasses
import threading

import numpy as np
import pytest

from hacoll_ros.core.maps.cost_layers import build_cost_layers
from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.planning.initial_guesses import GuessOptions
from hacoll_ros.core.planning.metrics import trajcost
from hacoll_ros.core.maps.obstacles import Box, ObstacleSet
from hacoll_ros.core.planning.planner import FAILURE_CODES, Planner, PlannerOptions
from hacoll_ros.core.robot.robot_model import pose_matrix, quat_from_matrix
from hacoll_ros.core.planning.rrt_baseline import RrtOptions
from hacoll_ros.core.maps.scene import Scene, default_config_dir
from hacoll_ros.core.planning.stomp import StompOptions, straight_line
from hacoll_ros.core.planning.timing import check_limits
from hacoll_ros.sim.synthetic_map import synthetic_counts


@pytest.fixture(scope='module')
def scene():
    return Scene.load()


@pytest.fixture(scope='module')
def layers(scene):
    return build_cost_layers(synthetic_counts(scene), scene.grid, scene.obstacles)


@pytest.fixture(scope='module')
def planner(scene):
    return Planner.from_scene(scene)


@pytest.fixture(scope='module')
def task(scene):
    return scene.tasks['a_to_b']


def _assert_valid_result(res, planner, start, goal):
    assert res.success, res.reason
    assert res.failure == '' and res.reason == ''
    traj = res.trajectory
    np.testing.assert_array_equal(traj.positions[0], start)
    np.testing.assert_allclose(traj.positions[-1], goal, atol=1e-12)
    assert np.all(np.diff(traj.times) > 0) and traj.times[0] == 0.0
    assert np.all(traj.velocities[-1] == 0.0) and np.all(traj.velocities[0] == 0.0)
    vr, ar = check_limits(traj, planner.options.timing)
    assert vr <= 1.0 + 1e-6 and ar <= 1.0 + 1e-6
    assert traj.joint_names == planner.robot.joint_names
    assert planner.checker.path_valid(traj.positions, resolution=0.01)
    assert planner.trajectory_valid(traj)          # the executed splines, densely sampled
    assert np.all(planner.robot.within_limits(traj.positions))
    assert res.exec_time == traj.duration and res.plan_time > 0 and res.trajlen > 0


def test_scene_task_straight_line_crosses_the_human_region(scene, layers, planner, task):
    # the bundled A -> B passes the short-string work centre and is collision-free
    line = np.linspace(task.start, task.goal, 60)
    pts = planner.robot.sample_points(line)
    wc = np.asarray(scene.raw['human']['tasks']['short']['work_center'])
    assert np.min(np.linalg.norm(pts - wc, axis=-1)) < 0.07
    assert planner.checker.path_valid(line, resolution=0.01)
    assert np.all(planner.robot.ee_pose(line)[:, 2, 3] > 0.05)        # above the table


@pytest.mark.parametrize('method', ['rrt', 'occ', 'occ_sdf'])
def test_each_method_plans_a_valid_trajectory(method, layers, planner, task):
    res = planner.plan(task.start, task.goal, method=method, cost_map=layers, rng=0)
    _assert_valid_result(res, planner, task.start, task.goal)
    assert res.method == method and res.waypoints.shape == (30, 6)
    assert np.isfinite(res.trajcost)


def test_stomp_lowers_the_cost_of_the_rrt_baseline(layers, planner, task):
    rrt = planner.plan(task.start, task.goal, method='rrt', cost_map=layers, rng=0)
    for method in ('occ', 'occ_sdf'):
        costs = [planner.plan(task.start, task.goal, method=method, cost_map=layers,
                              rng=s).trajcost for s in range(3)]
        assert max(costs) < rrt.trajcost, (method, costs, rrt.trajcost)
    # trajcost is measured in the occ_sdf map whatever the method
    occ_sdf = CostMap(layers.grid, layers.pencost + layers.obstacle)
    res = planner.plan(task.start, task.goal, method='occ', cost_map=layers, rng=0)
    assert res.trajcost == pytest.approx(trajcost(res.trajectory, planner.robot, occ_sdf))


def test_same_seed_same_plan(layers, planner, task):
    a = planner.plan(task.start, task.goal, cost_map=layers, rng=4)
    b = planner.plan(task.start, task.goal, cost_map=layers, rng=np.random.default_rng(4))
    c = planner.plan(task.start, task.goal, cost_map=layers, rng=4)
    np.testing.assert_array_equal(a.waypoints, c.waypoints)
    assert b.success


def test_goal_pose_through_ik(layers, planner, task):
    res = planner.plan(task.start, goal_pose=task.goal_pose, cost_map=layers, rng=0)
    assert res.success, res.reason
    T = planner.robot.ee_pose(res.goal)
    np.testing.assert_allclose(T[:3, 3], task.goal_pose[:3], atol=2e-4)
    q = quat_from_matrix(T[:3, :3])
    assert abs(abs(float(q @ (task.goal_pose[3:] / np.linalg.norm(task.goal_pose[3:])))) - 1) \
        < 1e-6
    _assert_valid_result(res, planner, task.start, res.goal)
    T4 = planner.robot.ee_pose(task.goal)
    res4 = planner.plan(task.start, goal_pose=T4, method='rrt', rng=0)
    assert res4.success


def test_rrt_method_needs_no_cost_map(planner, task):
    res = planner.plan(task.start, task.goal, method='rrt', rng=0)
    assert res.success and np.isnan(res.trajcost)


def test_planning_around_an_obstacle_on_the_straight_line(scene, layers, task):
    pillar = Box('pillar', [0.33, 0.30, 0.25], [0.12, 0.12, 0.5])
    obstacles = ObstacleSet(scene.obstacles.obstacles + (pillar,))
    blocked = Planner(Planner.from_scene(scene).robot, obstacles)
    assert not blocked.checker.path_valid(np.linspace(task.start, task.goal, 60))
    lay = build_cost_layers(synthetic_counts(scene), scene.grid, obstacles)
    res = blocked.plan(task.start, task.goal, cost_map=lay, rng=1)
    _assert_valid_result(res, blocked, task.start, task.goal)
    assert res.guess in res.candidates and len(res.candidates) >= 2
    again = blocked.plan(task.start, task.goal, cost_map=lay, rng=1)   # RRT guesses included
    np.testing.assert_array_equal(again.waypoints, res.waypoints)
    for seed in range(3):
        rrt = blocked.plan(task.start, task.goal, method='rrt', rng=seed)
        _assert_valid_result(rrt, blocked, task.start, task.goal)


def test_multi_start_guesses_are_distinct_when_the_line_is_free(layers, planner, task):
    line = straight_line(task.start, task.goal, 30)
    assert planner.checker.path_valid(line, resolution=0.01)   # RRT would shortcut to it
    guesses = planner.initial_guesses(task.start, task.goal, layers, rng=3)
    sep = planner.options.guesses.min_separation
    names = list(guesses)
    assert names[0] == 'straight_line' and len(names) >= 3
    np.testing.assert_array_equal(guesses['straight_line'], line)
    for i, a in enumerate(names):
        np.testing.assert_array_equal(guesses[a][[0, -1]], line[[0, -1]])
        assert np.all(planner.robot.within_limits(guesses[a]))
        for b in names[:i]:
            assert np.max(np.abs(guesses[a] - guesses[b])) >= sep, (a, b)
    res = planner.plan(task.start, task.goal, cost_map=layers, rng=3)
    assert list(res.candidates) == names        # every guess was optimized


def test_the_cheapest_collision_free_result_wins_and_is_recorded(layers, planner, task):
    winners = []
    for seed in range(3):
        res = planner.plan(task.start, task.goal, cost_map=layers, rng=seed)
        _assert_valid_result(res, planner, task.start, task.goal)
        assert not res.fallback and res.guess in res.candidates
        assert res.stomp_cost == res.candidates[res.guess] == min(res.candidates.values())
        winners.append(res.guess)
    assert any(w != 'straight_line' for w in winners), winners   # the detours matter


def test_multi_start_is_never_worse_than_the_single_start(scene, layers, planner, task):
    # without early abandoning the straight line's run is the same in both (own noise stream),
    # so the multi-start's best can only be lower
    no_abandon = PlannerOptions(stomp=StompOptions(abandon_iteration=0))
    multi = Planner(planner.robot, scene.obstacles, no_abandon)
    single = Planner(planner.robot, scene.obstacles, dataclasses.replace(
        no_abandon, guesses=GuessOptions(count=0, routes=())))
    better = 0
    for seed in range(4):
        m = multi.plan(task.start, task.goal, cost_map=layers, rng=seed)
        s = single.plan(task.start, task.goal, cost_map=layers, rng=seed)
        assert list(s.candidates) == ['straight_line'] and len(m.candidates) >= 3
        assert m.candidates['straight_line'] == s.candidates['straight_line']
        assert m.stomp_cost <= s.stomp_cost
        better += m.stomp_cost < s.stomp_cost
    assert better >= 1


def test_falls_back_to_the_free_straight_line_when_every_stomp_result_collides(scene, task):
    # a cost map that pulls every link into a box beside the (free) straight line, with no
    # obstacle penalty in STOMP: every optimized trajectory ends in the box
    base = Planner.from_scene(scene)
    line = straight_line(task.start, task.goal, 30)
    mid = base.robot.ee_pose(line)[15, :3, 3]
    centre = mid * np.array([1.35, 1.35, 1.0])
    bait = Box('bait', centre.tolist(), [0.1, 0.1, 0.3])
    obstacles = ObstacleSet(scene.obstacles.obstacles + (bait,))
    pull = CostMap(scene.grid, 5.0 * np.linalg.norm(scene.grid.centers() - centre, axis=-1))
    for count in (0, 2):
        p = Planner(base.robot, obstacles, PlannerOptions(obstacle_weight=0.0,
                                                          guesses=GuessOptions(count=count,
                                                                               routes=())))
        assert p.checker.path_valid(line, resolution=0.01)
        res = p.plan(task.start, task.goal, cost_map=pull, rng=0)
        _assert_valid_result(res, p, task.start, task.goal)
        assert res.fallback and res.guess == 'straight_line'
        np.testing.assert_array_equal(res.waypoints, line)
        assert len(res.candidates) == count + 1
    # with every guess colliding too (a pillar on the line, a flat map, no penalty pushing
    # STOMP out of it): a clear failure, not a colliding trajectory
    pillar = Box('pillar', [0.33, 0.30, 0.25], [0.12, 0.12, 0.5])
    blocked = Planner(base.robot, ObstacleSet(scene.obstacles.obstacles + (pillar,)),
                      PlannerOptions(obstacle_weight=0.0, rrt_guesses=0,
                                     guesses=GuessOptions(count=0, routes=())))
    res = blocked.plan(task.start, task.goal, cost_map=CostMap(scene.grid, np.zeros(
        scene.grid.shape)), rng=0)
    assert not res.success and res.failure == 'no_path' and res.trajectory is None
    assert 'straight_line' in res.reason


def test_no_initial_guess_is_a_clear_failure(scene, task):
    # no straight line, no detours and an RRT that cannot finish: a failure, not a crash
    pillar = Box('pillar', [0.33, 0.30, 0.25], [0.12, 0.12, 0.5])
    base = Planner.from_scene(scene)
    p = Planner(base.robot, ObstacleSet(scene.obstacles.obstacles + (pillar,)), PlannerOptions(
        straight_line_guess=False, rrt_guesses=1, guesses=GuessOptions(count=0, routes=()),
        rrt=RrtOptions(time_limit=1e-6)))
    lay = build_cost_layers(synthetic_counts(scene), scene.grid, p.obstacles)
    res = p.plan(task.start, task.goal, cost_map=lay, rng=0)
    assert res.status == 'failed' and res.failure == 'no_path'
    assert 'no initial guess' in res.reason


def test_same_seed_same_guesses_and_plan(layers, planner, task):
    a = planner.plan(task.start, task.goal, cost_map=layers, rng=11)
    b = planner.plan(task.start, task.goal, cost_map=layers, rng=11)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    assert a.candidates == b.candidates and a.guess == b.guess
    ga = planner.initial_guesses(task.start, task.goal, layers, rng=11)
    gb = planner.initial_guesses(task.start, task.goal, layers, rng=11)
    gc = planner.initial_guesses(task.start, task.goal, layers, rng=12)
    assert list(ga) == list(gb)
    for name in ga:
        np.testing.assert_array_equal(ga[name], gb[name])
    assert not np.array_equal(ga['detour_1'], gc['detour_1'])
    with pytest.raises(ConfigError, match='cost map'):
        planner.initial_guesses(task.start, task.goal, None)


@pytest.mark.parametrize('start, code', [
    ([0.0, -1.3, np.nan, -1.9, -1.57, 0.0], 'invalid_input'),
    ([0.0, -1.3, 1.6], 'invalid_input'),
    ('abc', 'invalid_input'),
    ([0.0, -1.3, 3.5, -1.9, -1.57, 0.0], 'start_out_of_limits'),
    ([0.0, 0.3, 1.0, -1.3, -1.57, 0.0], 'start_in_collision'),
])
def test_bad_start(start, code, layers, planner, task):
    res = planner.plan(start, task.goal, cost_map=layers, rng=0)
    assert res.status == 'failed' and res.failure == code and res.reason
    assert res.trajectory is None and code in FAILURE_CODES


@pytest.mark.parametrize('goal, code', [
    ([np.inf, -1.3, 1.6, -1.9, -1.57, 0.0], 'invalid_input'),
    ([0.0, -1.3, 1.6, 7.0, -1.57, 0.0], 'goal_out_of_limits'),
    ([0.0, 0.3, 1.0, -1.3, -1.57, 0.0], 'goal_in_collision'),
])
def test_bad_goal(goal, code, layers, planner, task):
    res = planner.plan(task.start, goal, cost_map=layers, rng=0)
    assert res.status == 'failed' and res.failure == code and res.reason


def test_goal_pose_failures(layers, planner, task):
    far = planner.plan(task.start, goal_pose=pose_matrix([2.5, 0.0, 0.3]), cost_map=layers,
                       rng=0)
    assert far.status == 'failed' and far.failure == 'ik_no_solution'
    # reachable, but inside the table: every IK solution collides
    low = planner.robot.ee_pose(task.goal).copy()
    low[2, 3] = -0.02
    res = planner.plan(task.start, goal_pose=low, cost_map=layers, rng=0)
    assert res.status == 'failed' and res.failure == 'goal_in_collision'
    bad = planner.plan(task.start, goal_pose=[0, 0, 0, 0, 0, 0, 0], cost_map=layers, rng=0)
    assert bad.failure == 'invalid_input'
    both = planner.plan(task.start, task.goal, goal_pose=task.goal_pose, rng=0)
    assert both.failure == 'invalid_input'
    neither = planner.plan(task.start, rng=0)
    assert neither.failure == 'invalid_input'


def test_no_cost_map_and_cancel(layers, planner, task):
    res = planner.plan(task.start, task.goal, method='occ_sdf', rng=0)
    assert res.status == 'failed' and res.failure == 'no_cost_map'
    ev = threading.Event()
    ev.set()
    res = planner.plan(task.start, task.goal, cost_map=layers, rng=0, cancel=ev)
    assert res.status == 'canceled' and res.failure == 'canceled'
    seen = []

    def progress(it, cost):
        seen.append(it)

    res = planner.plan(task.start, task.goal, cost_map=layers, rng=0,
                       cancel=lambda: len(seen) >= 2, progress=progress)
    assert res.status == 'canceled' and seen[:2] == [1, 2]
    res = planner.plan(task.start, task.goal, method='magic', cost_map=layers)
    assert res.failure == 'invalid_input'


def test_plain_cost_map_is_used_as_given(layers, planner, task):
    cmap = layers.cost_map()
    res = planner.plan(task.start, task.goal, cost_map=cmap, rng=0)
    assert res.success
    assert res.trajcost == pytest.approx(trajcost(res.trajectory, planner.robot, cmap))


def test_options_from_config_file_and_validation():
    opts = PlannerOptions.load(default_config_dir() / 'planner.yaml')
    assert opts.method == 'occ_sdf' and opts.stomp.num_waypoints == opts.num_waypoints
    with pytest.raises(ConfigError):
        PlannerOptions.from_dict({'planner': {'metod': 'occ'}})
    with pytest.raises(ConfigError):
        PlannerOptions.from_dict({'stomp': {'rollouts': 3}})
    with pytest.raises(ConfigError):
        PlannerOptions(method='prm')
    with pytest.raises(ConfigError):
        PlannerOptions(straight_line_guess=False, rrt_guesses=0,
                       guesses=GuessOptions(count=0, routes=()))
    o = PlannerOptions.from_dict({'num_waypoints': 40, 'stomp': {'max_iterations': 5}})
    assert o.stomp.num_waypoints == 40 and o.rrt.num_waypoints == 40
    assert o.stomp.max_iterations == 5


# -- a 7-DOF arm through the same pipeline (issue 9) ------------------------------------------
@pytest.fixture(scope='module')
def panda_scene():
    return Scene.load(default_config_dir() / 'scenes' / 'panda.yaml')


@pytest.fixture(scope='module')
def panda_planner(panda_scene):
    return Planner.from_scene(panda_scene, PlannerOptions.load(default_config_dir()
                                                               / 'planner.yaml'))


@pytest.mark.parametrize('method', ['rrt', 'occ', 'occ_sdf'])
def test_the_panda_plans_in_the_synthetic_human_map(method, panda_scene, panda_planner):
    robot = panda_planner.robot
    assert robot.dof == 7 and robot.name == 'panda'
    layers = build_cost_layers(synthetic_counts(panda_scene), panda_scene.grid,
                               panda_scene.obstacles)
    task = panda_scene.tasks['a_to_b']
    res = panda_planner.plan(task.start, task.goal, method=method, cost_map=layers, rng=3)
    _assert_valid_result(res, panda_planner, task.start, task.goal)
    assert res.waypoints.shape == (30, 7) and res.trajectory.positions.shape[1] == 7
    assert res.trajectory.joint_names == tuple(f'panda_joint{i}' for i in range(1, 8))
    # timed within the Panda's own limits, not the UR's pi rad/s
    vr, ar = check_limits(res.trajectory, panda_planner.timing)
    assert vr <= 1.0 + 1e-6 and ar <= 1.0 + 1e-6
    assert np.all(np.abs(res.trajectory.velocities) <= robot.limits.velocity * (1 + 1e-6))
    assert np.isfinite(res.trajcost)


def test_the_panda_timing_is_capped_at_its_model_limits(panda_planner, planner):
    np.testing.assert_allclose(panda_planner.timing.limits(7)[0],
                               [2.175] * 4 + [2.61] * 3)
    # the configured 5 rad/s^2 stays below the Panda's 7.5..20 rad/s^2
    np.testing.assert_allclose(panda_planner.timing.limits(7)[1], np.full(7, 5.0))
    # UR: the configured limits, unchanged (the model's are the same pi and 5)
    np.testing.assert_array_equal(planner.timing.limits(6)[0],
                                  planner.options.timing.limits(6)[0])
    np.testing.assert_array_equal(planner.timing.limits(6)[1],
                                  planner.options.timing.limits(6)[1])


def test_the_panda_refuses_six_joint_requests(panda_planner, task):
    res = panda_planner.plan(task.start, task.goal, method='rrt')
    assert res.failure == 'invalid_input'
    assert 'start needs 7 joint values (one per joint of panda), got 6' in res.reason


@pytest.mark.parametrize('method', ['rrt', 'occ', 'occ_sdf'])
def test_a_goal_at_the_start_is_a_hold_not_a_loop(method, layers, planner, task):
    # issue 16: goal == start (within hold_tolerance) used to plan a 2.15 m, 2.36 s loop
    for goal in (task.start, task.start + 0.5 * planner.options.hold_tolerance):
        res = planner.plan(task.start, goal, method=method, cost_map=layers, rng=0)
        assert res.success and res.guess == 'already_there', res.reason
        traj = res.trajectory
        np.testing.assert_array_equal(traj.positions, np.stack([task.start, task.start]))
        assert np.all(traj.velocities == 0.0) and np.all(traj.accelerations == 0.0)
        assert traj.times.tolist() == [0.0, planner.timing.min_segment]
        assert res.trajlen == 0.0 and res.exec_time == planner.timing.min_segment
        np.testing.assert_array_equal(res.goal, goal)
        assert res.straight_line and np.isfinite(res.trajcost)


def test_a_goal_beyond_the_hold_tolerance_is_planned(layers, planner, task):
    goal = task.start.copy()
    goal[0] += 0.2
    res = planner.plan(task.start, goal, method='occ_sdf', cost_map=layers, rng=0)
    assert res.success and res.guess != 'already_there' and res.trajlen > 0
    np.testing.assert_allclose(res.trajectory.positions[-1], goal, atol=1e-12)
    with pytest.raises(ConfigError, match='hold_tolerance'):
        PlannerOptions(hold_tolerance=-1e-3)


def test_an_empty_map_gives_the_straight_line(scene, planner, task):
    # issue 16: with H all zero there is nobody to avoid; it used to detour (1.44 m vs 1.22 m)
    empty = build_cost_layers(np.zeros(scene.grid.shape), scene.grid, scene.obstacles)
    line = straight_line(task.start, task.goal, planner.options.num_waypoints)
    for method in ('occ', 'occ_sdf'):
        for seed in (0, 1, 3):
            res = planner.plan(task.start, task.goal, method=method, cost_map=empty, rng=seed)
            _assert_valid_result(res, planner, task.start, task.goal)
            assert res.guess == 'straight_line' and res.straight_line and res.iterations == 0
            np.testing.assert_allclose(res.waypoints, line)
    # a plain CostMap: only when the caller says the map holds nobody (the node, history 0)
    plain = empty.preset_map('occ_sdf')
    said = planner.plan(task.start, task.goal, cost_map=plain, rng=0, empty_map=True)
    assert said.guess == 'straight_line'
    assert planner.plan(task.start, task.goal, cost_map=plain, rng=0).guess != 'straight_line'


def test_an_empty_map_with_the_line_in_collision_is_planned_around(scene, task):
    # a pillar on the straight line: the empty map's line collides, STOMP plans around it
    pillar = Box('pillar', [0.33, 0.30, 0.25], [0.12, 0.12, 0.5])
    obstacles = ObstacleSet(scene.obstacles.obstacles + (pillar,))
    blocked = Planner(Planner.from_scene(scene).robot, obstacles)
    empty = build_cost_layers(np.zeros(scene.grid.shape), scene.grid, obstacles)
    res = blocked.plan(task.start, task.goal, method='occ_sdf', cost_map=empty, rng=0)
    _assert_valid_result(res, blocked, task.start, task.goal)
    assert res.guess != 'straight_line' and not res.straight_line


def test_warm_up_keeps_the_planner_caches_and_plans_alike(scene, layers, task):
    cold = Planner.from_scene(scene)
    warm = Planner.from_scene(scene)
    warm.prepare(layers, 'occ_sdf')
    caches = (dict(warm._dist_cache), dict(warm._map_cache), dict(warm._layer_maps))
    assert warm.warm_up() > 0
    assert (warm._dist_cache, warm._map_cache, warm._layer_maps) == caches
    a = cold.plan(task.start, task.goal, cost_map=layers, rng=5)
    b = warm.plan(task.start, task.goal, cost_map=layers, rng=5)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    np.testing.assert_array_equal(a.trajectory.times, b.trajectory.times)
