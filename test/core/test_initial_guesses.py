"""Tests of core.planning.initial_guesses: smooth detours, diverse and chosen by cost."""

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.planning.initial_guesses import bump, detour, detour_guesses, GuessOptions
from hacoll_ros.core.planning.stomp import straight_line

START = np.array([-0.65, -1.31, 2.28, -2.54, -1.5708, 0.0])
GOAL = np.array([2.05, -1.31, 2.28, -2.54, -1.5708, 0.0])
LOWER = np.full(6, -2 * np.pi)
UPPER = np.full(6, 2 * np.pi)


def _line():
    return straight_line(START, GOAL, 30)


def test_detour_keeps_the_ends_and_passes_the_via_point_smoothly():
    line = _line()
    d = np.array([[0.0, -0.8, 0.5, 0.0, 0.0, 0.0], [0.3, 0.0, 0.0, 0.0, 0.0, 7.0]])
    out = detour(line, d, LOWER, UPPER)
    assert out.shape == (2, 30, 6)
    np.testing.assert_array_equal(out[:, 0], np.broadcast_to(START, (2, 6)))
    np.testing.assert_array_equal(out[:, -1], np.broadcast_to(GOAL, (2, 6)))
    b = bump(31)
    assert b[0] == b[-1] == 0.0 and b[15] == pytest.approx(1.0)
    odd = detour(straight_line(START, GOAL, 31), d[:1])[0]
    np.testing.assert_allclose(odd[15], 0.5 * (START + GOAL) + d[0])
    # zero deviation velocity at both ends: the first step is the line's step
    np.testing.assert_allclose(out[0, 1] - out[0, 0], line[1] - line[0], atol=0.02)
    assert np.all(out[1, :, 5] <= UPPER[5])          # clipped into the joint limits


def test_guesses_are_distinct_cheap_and_sorted():
    line = _line()
    target = line + bump(30)[:, None] * np.array([0.0, -1.0, 0.8, 0.0, 0.0, 0.0])

    def score(trajs):
        return np.sum((trajs - target) ** 2, axis=(1, 2))

    opts = GuessOptions(count=3, candidates=40, rounds=2, min_separation=0.25)
    guesses, costs = detour_guesses(line, score, np.random.default_rng(0), opts, LOWER, UPPER)
    assert guesses.shape == (3, 30, 6) and costs.shape == (3,)
    assert np.all(np.diff(costs) >= 0)
    np.testing.assert_allclose(costs, score(guesses))
    for i, g in enumerate(guesses):
        assert np.max(np.abs(g - line)) >= 0.25                    # not the line
        for h in guesses[:i]:
            assert np.max(np.abs(g - h)) >= 0.25                   # nor each other
    # chosen by the score: the best is far cheaper than the line and than a random draw
    assert costs[0] < 0.3 * score(line[None])[0]
    rnd = detour(line, np.random.default_rng(1).normal(0, 1.0, (200, 6)), LOWER, UPPER)
    assert costs[0] < np.percentile(score(rnd), 5)


def test_same_seed_same_guesses_other_seed_other_guesses():
    line = _line()

    def score(trajs):
        return np.sum(np.sin(trajs) ** 2, axis=(1, 2))

    a, ca = detour_guesses(line, score, np.random.default_rng(3))
    b, cb = detour_guesses(line, score, np.random.default_rng(3))
    c, _ = detour_guesses(line, score, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ca, cb)
    assert not np.array_equal(a, c)


def test_no_guesses_and_bad_options():
    g, c = detour_guesses(_line(), lambda t: np.zeros(len(t)), np.random.default_rng(0),
                          GuessOptions(count=0))
    assert g.shape == (0, 30, 6) and c.shape == (0,)
    # an objective that is infinite everywhere leaves nothing to choose
    g, _ = detour_guesses(_line(), lambda t: np.full(len(t), np.inf),
                          np.random.default_rng(0))
    assert len(g) == 0
    with pytest.raises(ConfigError, match='Generator'):
        detour_guesses(_line(), lambda t: np.zeros(len(t)), 0)
    for bad in (dict(count=-1), dict(candidates=0), dict(rounds=0), dict(spread=0.0),
                dict(joint_probability=0.0), dict(min_separation=-1.0), dict(count=1.5)):
        with pytest.raises(ConfigError, match='guesses'):
            GuessOptions(**bad)


@pytest.mark.parametrize('scene_file', [None, 'config/scenes/panda.yaml'])
def test_routes_go_over_left_and_right_of_the_region_on_ur_and_panda(scene_file):
    """Issue 16 §5: the starts span distinct routes, measured by their pairwise distance."""
    from hacoll_ros.core.maps.cost_layers import build_cost_layers
    from hacoll_ros.core.planning.planner import Planner
    from hacoll_ros.core.maps.scene import PACKAGE_ROOT, Scene
    from hacoll_ros.sim.synthetic_map import synthetic_counts

    scene = Scene.load(None if scene_file is None else PACKAGE_ROOT / scene_file)
    layers = build_cost_layers(synthetic_counts(Scene.load()), scene.grid, scene.obstacles)
    planner = Planner.from_scene(scene)
    task = scene.tasks['a_to_b']
    guesses = planner.initial_guesses(task.start, task.goal, layers, 'occ_sdf', rng=3)
    routes = {n: g for n, g in guesses.items() if n.startswith('route_')}
    assert list(routes) == ['route_over', 'route_left', 'route_right']
    robot = planner.robot
    ee = {n: robot.ee_position(g) for n, g in guesses.items()}
    line = ee['straight_line']
    mid = len(line) // 2
    # over lifts the end effector, left and right move it to opposite sides of the line
    assert np.max(ee['route_over'][:, 2] - line[:, 2]) > 0.08
    side = np.cross([0.0, 0.0, 1.0], line[mid + 1] - line[mid - 1])
    side /= np.linalg.norm(side)
    left = (ee['route_left'] - line) @ side
    right = (ee['route_right'] - line) @ side
    assert left.max() > 0.05 and right.min() < -0.05
    # every pair of starts differs by a route: >= 0.1 m apart somewhere along the path
    names = list(routes) + ['straight_line']
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert np.max(np.linalg.norm(ee[a] - ee[b], axis=1)) > 0.1, (a, b)
    for g in routes.values():
        np.testing.assert_array_equal(g[[0, -1]], guesses['straight_line'][[0, -1]])
        assert robot.within_limits(g).all()
    # deterministic: no sampling in the routes
    again = planner.initial_guesses(task.start, task.goal, layers, 'occ_sdf', rng=4)
    for n in routes:
        np.testing.assert_array_equal(again[n], routes[n])


def test_route_options_are_checked():
    with pytest.raises(ConfigError, match='routes'):
        GuessOptions(routes=('over', 'under'))
    with pytest.raises(ConfigError, match='route_distances'):
        GuessOptions(route_distances=(0.2, -0.1))
    assert GuessOptions(routes=()).routes == () and GuessOptions(routes='over').routes == ('over',)
