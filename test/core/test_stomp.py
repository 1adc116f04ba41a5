"""Tests of core.planning.stomp: convergence on a toy cost with a known optimum, API rules."""

import threading

import numpy as np
import pytest

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.planning.stomp import (
    JointLimitCost, RobotMapCost, Stomp, StompOptions, VelocityCost, VoxelLookup,
    acceleration_matrix, ball_offsets, control_cost, dilate_max, straight_line, sum_costs)

W = 30


def _toy(control_weight: float = 0.0005):
    """Quadratic tracking of a smooth target: the optimum solves a linear system."""
    s = np.linspace(0.0, 1.0, W)[:, None]
    start, goal = np.zeros(2), np.array([1.0, -0.5])
    target = start + s * (goal - start) + np.array([0.6, 0.4]) * np.sin(np.pi * s)

    def cost(rollouts):
        return np.sum((rollouts - target) ** 2, axis=-1)

    # exact minimizer of sum_t |q_t - target_t|^2 + control_cost(q) with fixed ends
    dt = 1.0 / (W - 1)
    a = 0.5 * control_weight / dt ** 3
    D2 = np.zeros((W - 2, W))
    for r in range(W - 2):
        D2[r, r:r + 3] = [1.0, -2.0, 1.0]
    H = a * D2.T @ D2
    H[1:-1, 1:-1] += np.eye(W - 2)
    exact = target.copy()
    for d in range(2):
        rhs = target[1:-1, d] - H[1:-1][:, [0, -1]] @ target[[0, -1], d]
        exact[1:-1, d] = np.linalg.solve(H[1:-1, 1:-1], rhs)
    return start, goal, cost, exact


def test_converges_to_the_known_optimum_of_a_toy_cost():
    start, goal, cost, exact = _toy()
    opts = StompOptions(num_waypoints=W, max_iterations=200, control_cost_weight=0.0005)
    stomp = Stomp(cost, opts)
    init = straight_line(start, goal, W)
    res = stomp.optimize(init, np.random.default_rng(0))
    optimum = float(sum(stomp.total_cost(exact[None]))[0])
    assert res.cost < res.initial_cost
    # closes > 99 % of the gap between the initial and the optimal cost
    assert (res.cost - optimum) / (res.initial_cost - optimum) < 0.01
    assert np.max(np.abs(res.trajectory - exact)) < 0.06
    # the start and goal never move
    np.testing.assert_array_equal(res.trajectory[0], start)
    np.testing.assert_array_equal(res.trajectory[-1], goal)
    # best cost is monotone
    assert np.all(np.diff(res.cost_history) <= 0)
    assert res.status in ('converged', 'max_iterations')


def test_zero_state_cost_keeps_the_straight_line():
    stomp = Stomp(lambda r: np.zeros(r.shape[:-1]), StompOptions(max_iterations=10))
    line = straight_line(np.zeros(6), np.ones(6), W)
    res = stomp.optimize(line, np.random.default_rng(0))
    # the straight line has zero control cost: no update can improve it
    np.testing.assert_allclose(res.trajectory, line)
    assert res.cost < 1e-20


def test_same_seed_same_result_other_seed_differs():
    start, goal, cost, _ = _toy()
    stomp = Stomp(cost, StompOptions(max_iterations=15))
    init = straight_line(start, goal, W)
    a = stomp.optimize(init, np.random.default_rng(7))
    b = stomp.optimize(init, np.random.default_rng(7))
    c = stomp.optimize(init, np.random.default_rng(8))
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert not np.array_equal(a.trajectory, c.trajectory)
    with pytest.raises(ConfigError):
        stomp.optimize(init, 7)


def test_batch_optimizes_each_guess():
    start, goal, cost, _ = _toy()
    stomp = Stomp(cost, StompOptions(max_iterations=20))
    line = straight_line(start, goal, W)
    bent = line.copy()
    bent[1:-1, 0] -= 0.3 * np.sin(np.linspace(0, np.pi, W))[1:-1]
    results = stomp.optimize_batch(np.stack([line, bent]), np.random.default_rng(0))
    assert len(results) == 2
    for init, res in zip((line, bent), results):
        assert res.cost < res.initial_cost
        np.testing.assert_allclose(res.initial_cost, sum(stomp.total_cost(init[None]))[0])
        np.testing.assert_array_equal(res.trajectory[[0, -1]], init[[0, -1]])


def test_one_generator_per_guess_makes_the_batch_equal_the_loop():
    start, goal, cost, _ = _toy()
    stomp = Stomp(cost, StompOptions(max_iterations=15))
    line = straight_line(start, goal, W)
    bent = line.copy()
    bent[1:-1, 1] += 0.5 * np.sin(np.linspace(0, np.pi, W))[1:-1]
    inits = np.stack([line, bent, line + 0.0])
    batch = stomp.optimize_batch(inits, [np.random.default_rng([7, i]) for i in range(3)])
    for i, res in enumerate(batch):
        alone = stomp.optimize(inits[i], np.random.default_rng([7, i]))
        np.testing.assert_array_equal(res.trajectory, alone.trajectory)
        assert res.cost == alone.cost and res.iterations == alone.iterations
    # the two copies of the line drew different noise: different results
    assert not np.array_equal(batch[0].trajectory, batch[2].trajectory)
    with pytest.raises(ConfigError, match='one per initial trajectory'):
        stomp.optimize_batch(inits, [np.random.default_rng(0)] * 2)


def test_abandoning_stops_all_but_the_cheapest_starts():
    start, goal, cost, _ = _toy()
    line = straight_line(start, goal, W)
    bump = np.sin(np.linspace(0, np.pi, W))[1:-1]
    far, farther = line.copy(), line.copy()
    far[1:-1, 0] -= 1.0 * bump
    farther[1:-1, 1] -= 1.5 * bump
    inits = np.stack([far, line, farther])
    opts = StompOptions(max_iterations=20, min_iterations=20, abandon_iteration=3,
                        abandon_keep=1)
    res = Stomp(cost, opts).optimize_batch(inits, np.random.default_rng(1))
    assert [r.status for r in res][::2] == ['abandoned', 'abandoned']
    assert res[1].status in ('max_iterations', 'converged')   # ran to the end (20)
    assert [r.iterations for r in res] == [3, 20, 3]
    at_three = [r.cost_history[3] for r in res]
    assert int(np.argmin(at_three)) == 1           # the kept start was the cheapest then
    assert res[0].cost == res[0].cost_history[-1] == at_three[0]
    keep_two = Stomp(cost, StompOptions(max_iterations=20, min_iterations=20,
                                        abandon_iteration=3, abandon_keep=2))
    assert sum(r.status == 'abandoned'
               for r in keep_two.optimize_batch(inits, np.random.default_rng(1))) == 1
    for bad in (dict(abandon_iteration=-1), dict(abandon_keep=0)):
        with pytest.raises(ConfigError, match='abandon'):
            StompOptions(**bad)


def test_cancel_event_and_callable_and_progress():
    start, goal, cost, _ = _toy()
    stomp = Stomp(cost, StompOptions(max_iterations=50, min_iterations=50))
    init = straight_line(start, goal, W)
    ev = threading.Event()
    ev.set()
    res = stomp.optimize(init, np.random.default_rng(0), cancel=ev)
    assert res.status == 'canceled' and res.iterations == 0
    np.testing.assert_array_equal(res.trajectory, init)

    seen = []
    stop = threading.Event()

    def progress(it, c):
        seen.append((it, c))
        if it == 3:
            stop.set()

    res = stomp.optimize(init, np.random.default_rng(0), cancel=stop, progress=progress)
    assert res.status == 'canceled' and res.iterations == 3
    assert [it for it, _ in seen] == [1, 2, 3]
    assert all(b[1] <= a[1] for a, b in zip(seen, seen[1:]))
    calls = []
    res = stomp.optimize(init, np.random.default_rng(0), cancel=lambda: len(calls) > 0,
                         progress=lambda it, c: calls.append(it))
    assert res.status == 'canceled' and res.iterations == 1


def test_bad_inputs_and_options():
    stomp = Stomp(lambda r: np.zeros(r.shape[:-1]))
    with pytest.raises(ConfigError):
        stomp.optimize(np.zeros((W - 1, 6)), np.random.default_rng(0))
    bad = np.zeros((W, 6))
    bad[3, 2] = np.nan
    with pytest.raises(ConfigError):
        stomp.optimize(bad, np.random.default_rng(0))
    for kw in (dict(num_waypoints=2), dict(num_rollouts=1), dict(noise_stddev=-0.1),
               dict(noise_decay=0.0), dict(sensitivity=0.0), dict(step_size=0.0),
               dict(max_iterations=0)):
        with pytest.raises(ConfigError):
            StompOptions(**kw)
    assert StompOptions(noise_stddev=[0.1, 0.2]).noise_stddev == (0.1, 0.2)


def test_control_cost_and_acceleration_matrix():
    line = straight_line(np.zeros(3), np.ones(3), 10)
    assert np.all(control_cost(line) < 1e-20)
    parabola = (np.linspace(0, 1, 10) ** 2)[:, None]
    # second difference of s^2 on dt = 1/9 is 2 dt^2 -> acceleration 2 everywhere inside
    cc = control_cost(parabola, weight=2.0)
    np.testing.assert_allclose(cc[1:-1], 0.5 * 2.0 * 4.0 / 9.0)
    assert cc[0] == 0.0 and cc[-1] == 0.0
    A = acceleration_matrix(10)
    assert A.shape == (10, 8)
    # rows away from the (zero-assumed) ends are second differences of the free waypoints
    np.testing.assert_allclose((A @ parabola[1:-1, 0])[2:-2], 2.0)


def test_penalty_terms():
    lim = JointLimitCost(-np.ones(2), np.ones(2), weight=10.0)
    r = np.array([[[0.0, 0.0], [1.5, 0.0], [0.0, -3.0]]])
    np.testing.assert_allclose(lim(r), [[0.0, 2.5, 40.0]])
    vel = VelocityCost(0.5, weight=2.0)
    np.testing.assert_allclose(vel(r), [[0.0, 2.0 * 1.0, 2.0 * (1.0 + 2.5 ** 2)]])
    both = sum_costs([lim, vel])
    np.testing.assert_allclose(both(r), lim(r) + vel(r))


def test_voxel_lookup_agrees_with_costmap_query():
    grid = VoxelGrid([-0.5, -0.5, 0.0], 0.05, (20, 24, 10))
    values = np.random.default_rng(0).uniform(0.1, 2.0, grid.shape)
    cmap = CostMap(grid, values, outside=0.37)
    pts = np.random.default_rng(1).uniform([-0.8, -0.8, -0.3], [0.8, 1.0, 0.8], (5000, 3))
    pts[:5] = np.nan
    lookup = VoxelLookup(grid)
    flat = lookup.pad(cmap.values, cmap.outside)
    np.testing.assert_array_equal(flat[lookup.index(pts)], cmap.query(pts))
    xyz = pts.T.reshape(3, 50, 100)
    np.testing.assert_array_equal(flat[lookup.index_xyz(xyz)], cmap.query(pts).reshape(50, 100))


def test_robot_map_cost_is_eq8():
    robot = RobotModel.from_name('ur5e')
    grid = VoxelGrid([-1.0, -1.0, -0.2], 0.05, (40, 40, 30))
    values = np.random.default_rng(2).uniform(0.0, 1.0, grid.shape)
    cmap = CostMap(grid, values)
    term = RobotMapCost(robot, cmap, samples='centres')
    q = np.random.default_rng(3).uniform(-2, 2, (4, 7, 6))
    expected = cmap.query(robot.sample_points(q)).sum(axis=-1)
    np.testing.assert_allclose(term(q), expected)
    # with an obstacle distance field: penalty only where a sphere is within the margin
    far = RobotMapCost(robot, cmap, obstacle_distance=np.full(grid.shape, 5.0),
                       samples='centres')
    np.testing.assert_allclose(far(q), expected)
    near = RobotMapCost(robot, cmap, obstacle_distance=np.full(grid.shape, -0.1),
                        samples='centres')
    assert np.all(near(q) > expected + 1.0)
    with pytest.raises(ConfigError, match='state cost samples'):
        RobotMapCost(robot, cmap, samples='surface')


@pytest.mark.parametrize('samples', ['volume', 'centres'])
def test_robot_map_cost_call_equals_its_point_costs(samples):
    # __call__ reads one fused table per sphere radius; point_costs reads map and distance
    robot = RobotModel.from_name('ur5e')
    grid = VoxelGrid([-1.0, -1.0, -0.2], 0.05, (40, 40, 30))
    rng = np.random.default_rng(5)
    cmap = CostMap(grid, rng.uniform(0.0, 1.0, grid.shape), outside=0.3)
    dist = rng.uniform(-0.05, 0.2, grid.shape)
    term = RobotMapCost(robot, cmap, weight=1.7, obstacle_distance=dist, obstacle_weight=50.0,
                        margin=0.02, samples=samples, volume_margin=0.01)
    q = rng.uniform(-2, 2, (5, 9, 6))
    q[0, 0] = np.nan
    cost, pen = term.point_costs(q.reshape(-1, 6))
    expected = (1.7 * cost.sum(axis=1) + 50.0 * pen.sum(axis=1)).reshape(5, 9)
    assert np.all(pen.sum(axis=1)[1:] > 0)         # the penalty is exercised
    np.testing.assert_allclose(term(q), expected, rtol=1e-12)


def test_ball_offsets_hold_every_voxel_a_sphere_in_the_centre_voxel_can_reach():
    res = 0.1
    # r = 0.05: only the 27 neighbours (cube gap 0 along each axis) can be reached
    assert len(ball_offsets(0.05, res)) == 27
    # r = 0.15: two voxels along an axis (gap 0.1 < 0.15), (2, 1, 0) too (gap 0.1), (2, 2, 0)
    # (gap 0.141 < 0.15) and (2, 2, 1); not (2, 2, 2) (gap 0.173) nor (3, 0, 0) (gap 0.2)
    off = {tuple(o) for o in ball_offsets(0.15, res).tolist()}
    assert {(2, 0, 0), (2, 1, 1), (2, 2, 0), (2, 2, 1), (0, 0, 0)} <= off
    assert (2, 2, 2) not in off and (3, 0, 0) not in off
    # brute force: centres sampled in voxel 0's cube, spheres of r = 0.15 m
    rng = np.random.default_rng(5)
    c = rng.uniform(0.0, res, (4000, 3))
    reached = set()
    for o in np.argwhere(np.ones((7, 7, 7))) - 3:
        lo = o * res
        gap = np.maximum(np.maximum(lo - c, c - (lo + res)), 0.0)
        if np.any(np.linalg.norm(gap, axis=1) < 0.15):
            reached.add(tuple(o.tolist()))
    assert reached <= off


def test_dilate_max_is_the_largest_value_in_each_ball():
    rng = np.random.default_rng(6)
    values = rng.uniform(0.0, 1.0, (9, 8, 7))
    out = dilate_max(values, [0.12, 0.05], 0.05, outside=0.5)
    for r, got in zip((0.12, 0.05), out):
        off = ball_offsets(r, 0.05)
        for ijk in [(0, 0, 0), (4, 4, 3), (8, 7, 6), (2, 5, 1)]:
            nb = np.asarray(ijk) + off
            ok = np.all((nb >= 0) & (nb < values.shape), axis=1)
            vals = list(values[tuple(nb[ok].T)]) + ([0.5] if not ok.all() else [])
            assert got[ijk] == pytest.approx(max(vals))


@pytest.mark.parametrize('resolution', [0.025, 0.033, 0.05])
def test_dilate_max_equals_a_maximum_filter_over_the_ball(resolution):
    from scipy import ndimage
    values = np.random.default_rng(7).uniform(0.0, 1.0, (30, 26, 22))
    radii = [0.0, 0.01, 0.0575, 0.0875, 0.05, 0.1]
    for r, got in zip(radii, dilate_max(values, radii, resolution, outside=0.3)):
        off = ball_offsets(r, resolution)
        w = int(np.abs(off).max())
        footprint = np.zeros((2 * w + 1,) * 3, dtype=bool)
        footprint[tuple((off + w).T)] = True
        want = ndimage.maximum_filter(values, footprint=footprint, mode='constant', cval=0.3)
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize('resolution', [0.025, 0.05])
def test_dilate_max_of_an_edge_extended_map_equals_the_nearest_mode_filter(resolution):
    """outside=None (CostMap 'edge'): beyond the grid the nearest voxel's value (issue 16)."""
    from scipy import ndimage
    values = np.random.default_rng(8).uniform(0.0, 1.0, (20, 18, 16))
    radii = [0.0, 0.0575, 0.1]
    for r, got in zip(radii, dilate_max(values, radii, resolution, outside=None)):
        off = ball_offsets(r, resolution)
        w = int(np.abs(off).max())
        footprint = np.zeros((2 * w + 1,) * 3, dtype=bool)
        footprint[tuple((off + w).T)] = True
        want = ndimage.maximum_filter(values, footprint=footprint, mode='nearest')
        np.testing.assert_array_equal(got, want)


def test_robot_map_cost_of_an_edge_extended_map_matches_its_queries():
    """Sample spheres outside the grid read the nearest voxel's cost, as CostMap.query."""
    robot = RobotModel.from_name('ur5e')
    grid = VoxelGrid([-0.31, -0.29, -0.21], 0.05, (12, 12, 10))   # the arm reaches out of it
    values = np.random.default_rng(9).uniform(0.0, 1.0, grid.shape)
    cmap = CostMap(grid, values)
    term = RobotMapCost(robot, cmap, samples='centres')
    q = np.random.default_rng(10).uniform(-2, 2, (3, 5, 6))
    pts = robot.sample_points(q)
    assert not grid.index(pts)[1].all()
    np.testing.assert_allclose(term(q), cmap.query(pts).sum(axis=-1))


def test_volume_samples_charge_a_sphere_whose_surface_reaches_a_costly_voxel():
    robot = RobotModel.from_name('ur5e')
    grid = VoxelGrid([-1.0, -1.0, -0.2], 0.025, (80, 80, 60))
    q = np.array([[0.3, -1.31, 2.28, -2.54, -1.5708, 0.0]])
    pts = robot.sample_points(q)[0]
    tip, r = pts[-1], robot.point_radii[-1]
    # one costly voxel just beside the last sphere, outside its centre's voxel
    ijk, _ = grid.index(tip + np.array([r - 0.005, 0.0, 0.0]))
    centre_ijk, _ = grid.index(tip)
    assert tuple(ijk) != tuple(centre_ijk)
    values = np.zeros(grid.shape)
    values[tuple(ijk)] = 1.0
    cmap = CostMap(grid, values, outside=0.0)
    assert RobotMapCost(robot, cmap, samples='centres')(q[None])[0, 0] == 0.0
    assert RobotMapCost(robot, cmap, samples='volume')(q[None])[0, 0] >= 1.0
    # a voxel 3 cm beyond the sphere's surface along x: reached only with a margin beyond
    # the radius (and a voxel diagonal of the conservative ball)
    values = np.zeros(grid.shape)
    far_ijk, _ = grid.index(tip + np.array([r + 0.03 + 0.0433, 0.0, 0.0]))
    values[tuple(far_ijk)] = 1.0
    cmap = CostMap(grid, values, outside=0.0)
    assert RobotMapCost(robot, cmap)(q[None])[0, 0] == 0.0
    assert RobotMapCost(robot, cmap, volume_margin=0.1)(q[None])[0, 0] >= 1.0
    with pytest.raises(ConfigError, match='volume margin'):
        RobotMapCost(robot, cmap, volume_margin=-0.1)
    # a voxel far from every sphere costs nothing in either mode
    values = np.zeros(grid.shape)
    values[0, 0, 0] = 1.0
    cmap = CostMap(grid, values, outside=0.0)
    assert RobotMapCost(robot, cmap)(q[None])[0, 0] == 0.0
