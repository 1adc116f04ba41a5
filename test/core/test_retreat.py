"""The opt-in retreat rule: a motion that starts inside a protective distance may move away.

A body stands 0.17 m from the arm's start, its protective distance 0.45 m (a moving person),
its separation distance C 0.15 m. The straight motion from START to GOAL moves the arm away
from it (the margin grows from -0.28 m to +0.16 m); the reversed one approaches it.
"""

import numpy as np
import pytest

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.layers.live_human import BodyCapsules
from hacoll_ros.core.execution.monitor import LiveConstraint, MonitorOptions, predict
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.timing import time_parameterize
from support.scenes import write_scene

START = np.array([-1.4, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.0, -1.2, 1.5, -1.87, -1.5708, 0.0])
SEPARATION = 0.15
PROTECTIVE = 0.45
RETREAT = MonitorOptions(retreat=True)


@pytest.fixture(scope='module')
def cell(tmp_path_factory):
    path = write_scene(tmp_path_factory.mktemp('retreat') / 'scene.yaml',
                       origin=[-0.6, -0.6, -0.2], upper=[1.0, 1.4, 1.0], resolution=0.1,
                       robot={'model': 'ur5e'}, obstacles=[])
    scene = Scene.load(path)
    robot = RobotModel.from_scene(scene)
    planner = Planner(robot, scene.obstacles, PlannerOptions(rrt_guesses=0))
    away = time_parameterize(np.linspace(START, GOAL, 30), planner.timing, robot.joint_names)
    back = time_parameterize(np.linspace(GOAL, START, 30), planner.timing, robot.joint_names)
    there_and_back = time_parameterize(np.r_[np.linspace(START, GOAL, 30)[:-1],
                                             np.linspace(GOAL, START, 30)],
                                       planner.timing, robot.joint_names)
    return {'robot': robot, 'planner': planner, 'away': away, 'back': back,
            'there_and_back': there_and_back,
            'cost': CostMap(scene.grid, np.full(scene.grid.shape, 0.5))}


def _body(robot, distance: float) -> BodyCapsules:
    """A vertical capsule (radius 0.05 m) beside the tool at START, ``distance`` m sideways."""
    ee = robot.ee_position(START[None])[0]
    out = ee[:2] / np.linalg.norm(ee[:2])
    p = np.r_[ee[:2] + distance * np.r_[out[1], -out[0]], ee[2]]
    return BodyCapsules(np.array([p - [0, 0, 0.3]]), np.array([p + [0, 0, 0.3]]),
                        np.array([0.05]), np.array([PROTECTIVE]), (1,), SEPARATION)


def test_a_motion_away_from_a_body_it_starts_near_is_safe_only_with_the_retreat_rule(cell):
    robot, away = cell['robot'], cell['away']
    body = _body(robot, 0.35)
    plain = predict(away, 0.0, robot, body)
    assert not plain.safe and plain.margin < -0.2          # it starts inside d_p
    retreat = predict(away, 0.0, robot, body, retreat=True)
    assert retreat.safe and retreat.retreating
    assert retreat.margin == plain.margin and retreat.clearance >= SEPARATION - 0.02
    # the option is the monitor's (opt-in): LiveConstraint applies it, or not
    assert LiveConstraint(robot, body, RETREAT).trajectory_ok(away)
    assert not LiveConstraint(robot, body).trajectory_ok(away)
    assert not MonitorOptions().retreat


def test_approaching_coming_back_or_starting_within_C_is_never_safe(cell):
    robot = cell['robot']
    body = _body(robot, 0.35)
    # the reverse motion starts outside and ends inside d_p: the plain rule
    back = predict(cell['back'], 0.0, robot, body, retreat=True)
    assert not back.safe and not back.retreating
    # out of d_p, then back in: once out it must stay out
    again = predict(cell['there_and_back'], 0.0, robot, body, retreat=True)
    assert not again.safe and again.retreating
    assert again.time > 0.5 * cell['there_and_back'].duration
    # a start within the separation distance: no retreat from there
    close = _body(robot, 0.3)
    c0 = close.query(robot.sample_points(START[None]), robot.point_radii)[0][0]
    assert c0 < SEPARATION
    near = predict(cell['away'], 0.0, robot, close, retreat=True)
    assert not near.safe and not near.retreating


def test_endpoint_checks_name_what_blocks_the_motion(cell):
    robot = cell['robot']
    con = LiveConstraint(robot, _body(robot, 0.35), RETREAT)
    assert con.endpoint_problem(START, GOAL) is None            # retreat from START
    code, reason = con.endpoint_problem(GOAL, START)
    assert code == 'goal_in_live_body'
    mid = START + 0.2 * (GOAL - START)              # a goal inside d_p but farther away
    assert con.margins(START[None])[0] < con.margins(mid[None])[0] < 0
    assert con.endpoint_problem(START, mid) is None
    code, reason = con.endpoint_problem(mid, START)
    assert code == 'goal_in_live_body' and 'closer to it than the start' in reason
    strict = LiveConstraint(robot, _body(robot, 0.35))
    code, reason = strict.endpoint_problem(START, GOAL)
    assert code == 'start_in_live_body' and 'separation distance' not in reason
    within = LiveConstraint(robot, _body(robot, 0.3), RETREAT)
    code, reason = within.endpoint_problem(START, GOAL)
    assert code == 'start_in_live_body' and 'no retreat from there' in reason


def test_the_planner_retreats_from_a_start_inside_a_protective_distance(cell):
    robot, planner, cost = cell['robot'], cell['planner'], cell['cost']
    body = _body(robot, 0.35)
    res = planner.plan(START, GOAL, cost_map=cost, rng=0,
                       constraint=LiveConstraint(robot, body, RETREAT))
    assert res.success, res.reason
    t = np.linspace(0.0, res.trajectory.duration, 400)
    clearance, margin = body.query(robot.sample_points(res.trajectory.sample(t)[0]),
                                   robot.point_radii)
    assert clearance.min() >= SEPARATION - 0.01
    # the margin never drops by more than the sampling tolerance while inside d_p
    inside = np.maximum.accumulate(margin) < 0
    drop = np.maximum.accumulate(margin) - margin
    assert drop[inside].max(initial=0.0) < 0.01
    strict = planner.plan(START, GOAL, cost_map=cost, rng=0,
                          constraint=LiveConstraint(robot, body))
    assert not strict.success and strict.failure == 'start_in_live_body'


def test_the_option_is_validated():
    with pytest.raises(ConfigError, match='retreat must be true or false'):
        MonitorOptions(retreat='yes')
