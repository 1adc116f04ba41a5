"""Execution monitoring in the core: prediction, the planner's live constraint, stop and splice."""

import dataclasses

import numpy as np
import pytest

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.layers.live_human import (LiveHumanOptions, LiveHumans,
                                                    segment_distances)
from hacoll_ros.core.execution.monitor import (brake, brake_end, continue_moving, FIELD_RESOLUTION,
                                               hold_trajectory, LiveConstraint, MonitorOptions,
                                               predict, ProgressTracker, RETREAT_OUT,
                                               RETREAT_TOLERANCE, splice, state_at,
                                               stop_trajectory)
from hacoll_ros.core.planning.rrt_baseline import resample_path
from hacoll_ros.core.planning.timing import quintic_sample
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.timing import time_parameterize
from hacoll_ros.ros.trajectory_conversions import check_jtc_trajectory, joint_trajectory_msg
from support.people import standing_person
from support.scenes import write_scene

START = np.array([-1.4, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.0, -1.2, 1.5, -1.87, -1.5708, 0.0])


@pytest.fixture(scope='module')
def setup(tmp_path_factory):
    path = write_scene(tmp_path_factory.mktemp('monitor') / 'scene.yaml',
                       origin=[-0.6, -0.6, -0.2], upper=[1.0, 1.4, 1.0], resolution=0.1,
                       robot={'model': 'ur5e'},
                       obstacles=[{'type': 'box', 'name': 'table', 'center': [0.25, 0.25, -0.03],
                                   'size': [1.3, 1.5, 0.06]}])
    scene = Scene.load(path)
    robot = RobotModel.from_scene(scene)
    planner = Planner(robot, scene.obstacles, PlannerOptions(rrt_guesses=0))
    cost = CostMap(scene.grid, np.full(scene.grid.shape, 0.9))
    traj = time_parameterize(np.linspace(START, GOAL, 30), planner.timing, robot.joint_names)
    target = robot.ee_position(traj.sample(np.array([0.6 * traj.duration]))[0][0])
    out = target[:2] / np.linalg.norm(target[:2])
    feet = np.r_[target[:2] + 0.7 * out, -0.75]
    humans = LiveHumans(LiveHumanOptions(separation_distance=0.15, prediction_horizon=0.0))
    humans.update({1: standing_person(feet, target, target, reach=1.0)}, 0.0, 0.0)
    standing = LiveHumans(LiveHumanOptions(separation_distance=0.15, prediction_horizon=0.0))
    standing.update({1: standing_person(feet, target)}, 0.0, 0.0)
    vmax, amax = planner.timing.limits(robot.dof)
    return {'robot': robot, 'planner': planner, 'cost': cost, 'traj': traj,
            'reach': humans.capsules(), 'standing': standing.capsules(),
            'limits': (vmax, amax, robot.limits.lower, robot.limits.upper)}


def _dense_min_clearance(traj, robot, caps, t0=0.0, t1=None):
    t = np.linspace(t0, traj.duration if t1 is None else t1, 2000)
    return caps.query(robot.sample_points(traj.sample(t)[0]), robot.point_radii)[0].min()


def test_options_are_validated():
    with pytest.raises(ConfigError, match='lead_time'):
        MonitorOptions(lead_time=-1.0)
    with pytest.raises(ConfigError, match='replan_budget'):
        MonitorOptions(replan_budget=0.0)
    assert MonitorOptions().lead_time == 0.1


def test_prediction_covers_only_the_remaining_motion_and_is_conservative(setup):
    robot, traj, reach = setup['robot'], setup['traj'], setup['reach']
    ahead = predict(traj, 0.3 * traj.duration, robot, reach)
    assert not ahead.safe and ahead.time > 0.3 * traj.duration
    dense = _dense_min_clearance(traj, robot, reach, 0.3 * traj.duration)
    assert ahead.clearance <= dense + 1e-9               # samples + padding: never optimistic
    assert ahead.clearance > dense - 0.1                 # and not uselessly pessimistic
    assert ahead.margin == pytest.approx(ahead.clearance - 0.15, abs=1e-6)
    passed = predict(traj, 0.9 * traj.duration, robot, reach)
    assert passed.safe and passed.clearance > 0.15
    assert predict(traj, 0.0, robot, setup['standing']).safe


def test_planner_constraint_hook(setup):
    robot, planner, cost, reach = setup['robot'], setup['planner'], setup['cost'], setup['reach']
    plain = planner.plan(START, GOAL, cost_map=cost, rng=0)
    again = planner.plan(START, GOAL, cost_map=cost, rng=0, constraint=None)
    assert plain.success and np.array_equal(plain.waypoints, again.waypoints)
    con = LiveConstraint(robot, reach)
    assert not con.trajectory_ok(plain.trajectory)          # the historical plan hits the hand
    res = planner.plan(START, GOAL, cost_map=cost, rng=0, constraint=con)
    assert res.success, res.reason
    assert con.trajectory_ok(res.trajectory)
    assert _dense_min_clearance(res.trajectory, robot, reach) >= 0.15 - 0.01
    # a goal (or start) inside the protective distance fails loudly
    q_hand = setup['traj'].sample(np.array([0.6 * setup['traj'].duration]))[0][0]
    bad = planner.plan(START, q_hand, cost_map=cost, rng=0, constraint=con)
    assert bad.failure == 'goal_in_live_body' and 'protective distance' in bad.reason
    bad = planner.plan(q_hand, GOAL, cost_map=cost, rng=0, constraint=con)
    assert bad.failure == 'start_in_live_body'
    # the planner's state cost reads the kinematics once for the map and the bodies: the same
    # cost as the map's state cost plus the constraint's own (rounding aside)
    from hacoll_ros.core.planning.stomp import sum_costs
    rollouts = setup['traj'].sample(np.linspace(0, setup['traj'].duration, 90))[0]
    rollouts = rollouts.reshape(3, 30, -1)
    shared = planner.state_cost(cost, [con.points_cost])(rollouts)
    separate = sum_costs([planner.state_cost(cost), con.cost])(rollouts)
    assert shared.shape == (3, 30) and np.any(con.cost(rollouts) > 0)
    np.testing.assert_allclose(shared, separate, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('bodies, cost_margin', [('reach', 0.1), ('standing', 0.1),
                                                 ('reach', 0.45)])
def test_the_local_field_is_exact_where_the_cost_can_read_it(setup, bodies, cost_margin):
    """
    Each link is measured only in its own box (``_link_boxes_field``): against every link at
    every corner, the field is the same below its ceiling and at least the ceiling above,
    and the cost from it equals the cost from the full field on rollouts near and far.
    """
    robot, traj = setup['robot'], setup['traj']
    con = LiveConstraint(robot, setup[bodies], MonitorOptions(cost_margin=cost_margin))
    lo, n, values, cell_min = con._margin_field()
    caps = con.capsules
    axes = [lo[i] + FIELD_RESOLUTION * np.arange(n[i]) for i in range(3)]
    corners = np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)
    full = (segment_distances(corners, caps.a, caps.b) - caps.radius[None]
            - caps.protective[None]).min(axis=1).astype(np.float32).reshape(tuple(n))
    ceiling = cost_margin + float(np.max(robot.point_radii)) + FIELD_RESOLUTION * 3 ** 0.5
    exact = full < ceiling
    assert exact.any() and not exact.all()
    np.testing.assert_allclose(values[exact], full[exact], rtol=0, atol=1e-6)
    assert np.all(values[~exact] >= np.float32(ceiling) - 1e-6)
    assert np.all(values[~exact] <= full[~exact] + 1e-6)
    ref = LiveConstraint(robot, setup[bodies], MonitorOptions(cost_margin=cost_margin))
    v = full
    ref_min = np.minimum.reduce([v[a:a + n[0] - 1, b:b + n[1] - 1, c:c + n[2] - 1]
                                 for a in (0, 1) for b in (0, 1) for c in (0, 1)])
    ref._field = (lo, n, full, ref_min.reshape(-1))
    q = traj.sample(np.linspace(0, traj.duration, 80))[0]
    rng = np.random.default_rng(5)
    qs = np.repeat(q, 10, axis=0) + rng.normal(0.0, 0.3, (800, q.shape[1]))
    pts = robot.sample_points_xyz(qs)
    cost = con.points_cost(pts)
    assert np.any(cost > 0) or bodies == 'standing'     # the hand on the path costs
    np.testing.assert_allclose(cost, ref.points_cost(pts), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(con.cost(qs[None])[0], ref.cost(qs[None])[0], rtol=1e-9,
                               atol=1e-12)


def test_field_margins_approximate_the_exact_margins(setup):
    robot, traj = setup['robot'], setup['traj']
    con = LiveConstraint(robot, setup['reach'])
    q = traj.sample(np.linspace(0, traj.duration, 80))[0]
    exact, approx = con.margins(q), con.field_margins(q)
    near = exact < MonitorOptions().cost_margin + 0.05
    assert near.any()
    assert np.max(np.abs(exact[near] - approx[near])) < 0.05
    assert np.all(approx[~near] > MonitorOptions().cost_margin - 0.05)
    rollouts = q.reshape(8, 10, -1)
    c = con.cost(rollouts)
    assert c.shape == (8, 10) and np.all(c >= 0) and c.max() > 0
    # the planner's form: from the sample points it shares with the map's cost
    pts = robot.sample_points_xyz(q)
    assert np.array_equal(con.points_cost(pts), c.reshape(-1))
    assert np.array_equal(con.field_margins_xyz(pts), approx)
    # it skips the field where no sphere can be within cost_margin: the same cost on rollouts
    # all around the path, near the hand and far from it
    rng = np.random.default_rng(3)
    qs = np.repeat(q, 20, axis=0) + rng.normal(0.0, 0.3, (len(q) * 20, q.shape[1]))
    full = con.cost(qs[None])[0]
    assert np.any(full > 0) and np.any(full == 0)
    np.testing.assert_allclose(con.points_cost(robot.sample_points_xyz(qs)), full,
                               rtol=0, atol=1e-12)


def test_progress_tracker_matches_states_forward_only(setup):
    traj = setup['traj']
    tracker = ProgressTracker(traj)
    for t in (0.0, 0.2, 0.5, 0.51, traj.duration):
        q = state_at(traj, t)[0]
        assert tracker.update(q, elapsed=t) == pytest.approx(t, abs=0.006)
    # an earlier state does not move the progress back
    assert tracker.update(state_at(traj, 0.2)[0], elapsed=traj.duration + 1) == \
        pytest.approx(traj.duration)
    assert tracker.reached(GOAL, 1e-6)


def test_progress_tracker_on_a_hold_follows_the_clock_not_time_zero(setup):
    """A trajectory that holds still (a stop's rest, a hold): at rest on it is progress."""
    robot = setup['robot']
    hold = hold_trajectory(GOAL, robot.joint_names)
    tracker = ProgressTracker(hold)
    assert tracker.update(GOAL, elapsed=0.0) == pytest.approx(0.0)
    assert tracker.update(GOAL, elapsed=0.5 * hold.duration) == \
        pytest.approx(0.5 * hold.duration, abs=0.003)
    assert tracker.update(GOAL, elapsed=hold.duration + 1.0) == pytest.approx(hold.duration)
    assert tracker.error == pytest.approx(0.0)


def _jtc_ok(traj, robot, replacement):
    msg = joint_trajectory_msg(traj, robot.joint_names)
    if replacement:
        msg.points = msg.points[1:]
    return check_jtc_trajectory(msg, robot.joint_names, limits=robot.limits,
                                max_acceleration=5.0)


def test_stop_joins_smoothly_decelerates_within_limits_and_holds(setup):
    robot, traj, limits = setup['robot'], setup['traj'], setup['limits']
    for frac in (0.1, 0.3, 0.5, 0.8):
        t_send = frac * traj.duration
        t_join = t_send + 0.1
        stop = stop_trajectory(traj, t_send, t_join, *limits)
        # the points up to the join are the running motion's states: same p, v, a
        join = int(np.flatnonzero(np.isclose(stop.times, 0.1))[0])
        assert join >= 1
        for k in range(join + 1):
            for got, want in zip((stop.positions, stop.velocities, stop.accelerations),
                                 state_at(traj, t_send + stop.times[k])):
                assert np.allclose(got[k], want, atol=1e-9)
        assert np.all(stop.velocities[-1] == 0) and np.all(stop.accelerations[-1] == 0)
        assert _jtc_ok(stop, robot, replacement=True) == []
        assert _jtc_ok(stop, robot, replacement=False) == []
        v = stop.sample(np.linspace(0.1, stop.duration, 400))[1]
        # it brakes: after the join the speed grows at most while the acceleration the arm
        # had ramps down (0.1 s, jerk-limited), then falls to 0
        _, vj, aj = state_at(traj, t_join)
        speed = np.abs(v)
        assert np.all(speed[-1] < 1e-12)
        assert np.all(speed.max(axis=0) <= np.abs(vj) + np.abs(aj) * 0.05 + 0.02)
        assert np.allclose(brake_end(traj, t_join, *limits), stop.positions[-1])


def test_splice_brakes_and_continues_with_the_new_plan(setup):
    robot, planner, traj, limits = setup['robot'], setup['planner'], setup['traj'], \
        setup['limits']
    con = LiveConstraint(robot, setup['reach'])
    t_send = 0.1 * traj.duration
    t_join = t_send + 0.1
    q_start = brake_end(traj, t_join, *limits)
    new = planner.plan(q_start, GOAL, cost_map=setup['cost'], rng=0, constraint=con)
    assert new.success, new.reason
    out = splice(traj, t_send, t_join, new.trajectory, *limits)
    join = int(np.flatnonzero(np.isclose(out.times, 0.1))[0])
    assert np.allclose(out.positions[join], state_at(traj, t_join)[0])
    assert np.allclose(out.velocities[join], state_at(traj, t_join)[1])
    assert np.allclose(out.positions[-1], GOAL) and np.all(out.velocities[-1] == 0)
    assert _jtc_ok(out, robot, replacement=True) == []
    assert planner.trajectory_valid(out)
    assert con.check(out).safe
    with pytest.raises(ConfigError, match='does not start'):
        splice(traj, t_send, t_join, traj, *limits)
    with pytest.raises(ConfigError, match='after the send'):
        stop_trajectory(traj, 0.5, 0.5, *limits)


def test_continue_moving_turns_onto_the_new_plan_at_the_join_without_stopping(setup):
    # an arm at a collaborative 1 rad/s (at pi rad/s no blend onto a plan from rest fits
    # within its first points: the supervisor then brakes and plans from the rest)
    robot = setup['robot']
    base = setup['planner'].options
    planner = Planner(robot, setup['planner'].obstacles, dataclasses.replace(
        base, timing=dataclasses.replace(base.timing, max_velocity=1.0)))
    traj = time_parameterize(np.linspace(START, GOAL, 30), planner.timing, robot.joint_names)
    vmax, amax = planner.timing.limits(robot.dof)
    limits = (vmax, amax, robot.limits.lower, robot.limits.upper)
    con = LiveConstraint(robot, setup['reach'])
    t_send = 0.1 * traj.duration
    t_join = t_send + 0.1
    q_join, v_join, _ = state_at(traj, t_join)
    assert np.abs(v_join).max() > 0.1                      # the arm is moving there
    new = planner.plan(q_join, GOAL, cost_map=setup['cost'], rng=0, constraint=con)
    assert new.success, new.reason
    out = continue_moving(traj, t_send, t_join, new.trajectory, *limits)
    join = int(np.flatnonzero(np.isclose(out.times, 0.1))[0])
    for k in range(join + 1):                              # the running motion up to the join
        for got, want in zip((out.positions, out.velocities, out.accelerations),
                             state_at(traj, t_send + out.times[k])):
            assert np.allclose(got[k], want, atol=1e-9)
    # it never stops on the way: the joint speed after the join stays up until near the end
    speed = np.abs(out.sample(np.linspace(0.1, 0.6 * out.duration, 300))[1]).max(axis=1)
    assert speed.min() > 0.05
    assert np.allclose(out.positions[-1], GOAL) and np.all(out.velocities[-1] == 0)
    assert _jtc_ok(out, robot, replacement=True) == []
    assert planner.trajectory_valid(out) and con.check(out).safe
    # a plan from where the brake comes to rest (the supervisor's): turned onto at the join,
    # its start passed by, sooner than braking to rest there
    q_rest = brake_end(traj, t_join, *limits)
    rest = planner.plan(q_rest, GOAL, cost_map=setup['cost'], rng=0, constraint=con)
    turned = continue_moving(traj, t_send, t_join, rest.trajectory, *limits)
    assert turned.duration < splice(traj, t_send, t_join, rest.trajectory, *limits).duration
    assert np.abs(turned.sample(np.linspace(0.1, 0.6 * turned.duration, 300))[1]).max(
        axis=1).min() > 0.05
    assert _jtc_ok(turned, robot, replacement=True) == []
    with pytest.raises(ConfigError, match='starts neither at the join nor where a brake'):
        continue_moving(traj, t_send, t_join, setup['traj'], *limits)


def test_a_joint_at_full_speed_still_accelerating_brakes_within_the_limits():
    # 0.943 rad/s and 3.4 rad/s^2 with a 1 rad/s limit (met in a closed-loop run): a 0.1 s
    # acceleration ramp would overshoot the velocity limit whatever the braking time
    q = np.array([0.276, -1.441, 2.174, -2.499, -1.605, -0.139])
    v = np.array([0.943, -0.647, 0.205, 0.269, -0.373, 0.095])
    a = np.array([3.433, -2.572, -1.197, 0.491, -1.135, -1.567])
    vmax, amax = np.ones(6), np.full(6, 5.0)
    lo, hi = np.full(6, -2 * np.pi), np.full(6, 2 * np.pi)
    t, p, vel, acc = brake(q, v, a, vmax, amax, lo, hi)
    _, vs, acs = quintic_sample(t, p, vel, acc, np.linspace(0.0, t[-1], 2000))
    assert np.abs(vs).max() <= 1.0 + 1e-6 and np.abs(acs).max() <= 5.0 + 1e-6
    assert np.allclose(vel[0], v) and np.allclose(acc[0], a) and np.all(vel[-1] == 0)
    # a joint that cannot stop before its position limit: a clear error
    with pytest.raises(ConfigError, match='no stop within the joint limits'):
        brake(q, v, a, vmax, amax, lo, np.r_[q[0] + 0.01, hi[1:]])


def test_the_blend_is_the_soonest_arrival_within_limits_of_every_candidate():
    # _blend's batched check against within_limits of each (point k, factor) pair on its own:
    # the pair it picks arrives soonest of all pairs within the limits (the lowest k on a tie)
    from hacoll_ros.core.execution.monitor import _blend, within_limits
    rng = np.random.default_rng(4)
    vmax, amax = np.full(6, np.pi), np.full(6, 5.0)
    lo, hi = np.full(6, -2 * np.pi), np.full(6, 2 * np.pi)
    factors = (0.5, 0.7, 0.85, 1.0, 1.1, 1.25, 1.4, 1.6, 1.8, 2.0, 2.5, 3.0)
    found = 0
    for case in range(40):
        wp = rng.uniform(-1, 1, 6) + np.cumsum(rng.normal(0, 0.1, (30, 6)), axis=0)
        new = time_parameterize(wp)
        q = wp[0] + rng.normal(0, 0.02, 6)
        v, a = rng.normal(0, 0.5, 6), rng.normal(0, 1.5, 6)
        best = None
        for k in range(1, 10):
            for f in factors:
                T_b = f * new.times[k]
                if within_limits(np.array([0.0, T_b]), np.array([q, new.positions[k]]),
                                 np.array([v, new.velocities[k]]),
                                 np.array([a, new.accelerations[k]]), vmax, amax, lo, hi):
                    arrive = T_b + new.duration - new.times[k]
                    if best is None or arrive < best[0] - 1e-12:
                        best = (arrive, k, T_b)
                    break
        got = _blend(q, v, a, new, vmax, amax, lo, hi)
        if best is None:
            assert got is None
            continue
        found += 1
        assert got[0] == best[1] and got[1] == pytest.approx(best[2], abs=1e-12)
    assert found >= 20


def test_a_retreat_leaves_the_protective_distance_without_losing_margin(setup):
    """
    ``retreat_path``: from inside a protective distance (outside C) out by RETREAT_OUT.

    Every step keeps the retreat rule (a timed motion along the way is one the constraint
    accepts); no way out where the rule forbids one (inside C, ``retreat`` off) or where
    none is needed (outside).
    """
    robot, traj = setup['robot'], setup['traj']
    caps = setup['reach'].with_horizon(0.2, 0.1)       # d_p = C + 0.1 m: room between them
    con = LiveConstraint(robot, caps, MonitorOptions(retreat=True))
    q = traj.sample(np.linspace(0.0, traj.duration, 400))[0]
    clearance, margin = caps.query(robot.sample_points(q), robot.point_radii)
    c_sep = float(caps.separation)
    inside = np.flatnonzero((margin < -0.02) & (clearance >= c_sep + 0.01))
    assert inside.size, (clearance.min(), margin.min())
    lower, upper = robot.limits.lower, robot.limits.upper
    for i in inside[[0, len(inside) // 2, -1]]:
        way = con.retreat_path(q[i], lower, upper)
        assert way is not None, (clearance[i], margin[i])
        np.testing.assert_array_equal(way[0], q[i])
        assert np.all(way >= lower) and np.all(way <= upper)
        dense = resample_path(way, 40 * len(way))
        c, m = caps.query(robot.sample_points(dense), robot.point_radii)
        assert m[-1] >= RETREAT_OUT and c.min() >= c_sep, (m[-1], c.min())
        assert np.all(np.diff(m) > -RETREAT_TOLERANCE), np.diff(m).min()
        timed = time_parameterize(resample_path(way, 30), setup['planner'].timing,
                                  robot.joint_names)
        assert con.trajectory_ok(timed), con.check(timed)
    assert LiveConstraint(robot, caps, MonitorOptions()).retreat_path(
        q[inside[0]], lower, upper) is None                             # retreat off
    outside = int(np.flatnonzero(margin >= 0.0)[0])
    assert con.retreat_path(q[outside], lower, upper) is None          # nothing to leave
    within_c = np.flatnonzero(clearance < c_sep)
    if within_c.size:
        assert con.retreat_path(q[within_c[0]], lower, upper) is None  # the rule forbids it
