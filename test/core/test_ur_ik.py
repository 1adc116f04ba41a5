"""Closed-form UR inverse kinematics: every branch, against the DH table and the models' FK."""

import dataclasses
import math

import numpy as np
import pytest

from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.robot.ik import IkOptions
from hacoll_ros.core.robot.robot_model import (dh_forward_kinematics, RobotModel, UR_DH)
from hacoll_ros.core.robot.ur_ik import dh_solutions, nearest_turns
from hacoll_ros.core.errors import ConfigError
from test_robot_model import modern_ur_urdf


def _wrapped(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize('name', sorted(UR_DH))
def test_every_branch_reaches_the_pose_and_one_is_the_configuration(name):
    dh = UR_DH[name]
    rng = np.random.default_rng(len(name))
    counts = []
    for _ in range(200):
        q = rng.uniform(-math.pi, math.pi, 6)
        T = dh_forward_kinematics(dh, q)
        sols = dh_solutions(dh, T)
        counts.append(len(sols))
        assert 1 <= len(sols) <= 8
        for s in sols:
            np.testing.assert_allclose(dh_forward_kinematics(dh, s), T, atol=1e-9)
        assert np.min(np.max(np.abs(_wrapped(sols - q)), axis=1)) < 1e-7
    assert max(counts) == 8             # the generic pose has all eight branches


def test_out_of_reach_and_wrist_singularity():
    dh = UR_DH['ur5e']
    far = np.eye(4)
    far[:3, 3] = (2.0, 0.0, 0.3)
    assert dh_solutions(dh, far).shape == (0, 6)
    # wrist 2 at 0: wrist 1 and 3 aligned, wrist 3 set to 0 and wrist 1 takes the sum
    q = np.array([0.3, -1.1, 1.2, -0.7, 0.0, 0.9])
    T = dh_forward_kinematics(dh, q)
    sols = dh_solutions(dh, T)
    assert len(sols)
    for s in sols:
        np.testing.assert_allclose(dh_forward_kinematics(dh, s), T, atol=1e-9)


@pytest.mark.parametrize('name, table', [('ur5e', 'ur5e'), ('ur3', 'ur3'), ('ur5', 'ur5'),
                                         ('ur10', 'ur10'), ('panda', None)])
def test_models_are_matched_to_their_table_by_their_own_fk(name, table):
    robot = RobotModel.from_name(name)
    solver = robot.closed_form_ik
    assert (None if solver is None else solver.name) == table


def test_other_layouts_a_tool_offset_and_a_mismatched_model():
    # the ROS 2 description layout (tf prefix) and a TCP 0.15 m past tool0, turned
    tcp = ('<link name="tcp"/><joint name="tool0-tcp" type="fixed"><parent link="tool0"/>'
           '<child link="tcp"/><origin xyz="0.01 -0.02 0.15" rpy="0.1 0.0 0.3"/></joint>'
           '</robot>')
    urdf = modern_ur_urdf('ur5e').replace('</robot>', tcp)
    robot = RobotModel.from_urdf(urdf, ee_frame='tcp')
    assert robot.closed_form_ik is not None and robot.closed_form_ik.name == 'ur5e'
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = rng.uniform(robot.limits.lower / 2, robot.limits.upper / 2)
        T = robot.ee_pose(q)
        sols = robot.ik_solutions(T, q)
        np.testing.assert_allclose(sols[0], q, atol=1e-7)         # nearest first: itself
        for s in sols:
            np.testing.assert_allclose(robot.ee_pose(s), T, atol=1e-9)
        assert np.all(robot.within_limits(sols))
    # a model 1 cm off every table: no closed form, the iterative IK still solves it
    off = modern_ur_urdf('ur5e').replace(f'xyz="{UR_DH["ur5e"][2]} 0 {UR_DH["ur5e"][3]}"',
                                         f'xyz="{UR_DH["ur5e"][2]} 0 '
                                         f'{UR_DH["ur5e"][3] + 0.01}"')
    assert off != modern_ur_urdf('ur5e')
    bent = RobotModel.from_urdf(off)
    assert bent.closed_form_ik is None and bent.ik_solutions(np.eye(4)).shape == (0, 6)
    q = np.array([0.4, -1.2, 1.3, -1.6, -1.4, 0.2])
    res = bent.ik(bent.ee_pose(q), seeds=q + 0.1, reference=q, rng=np.random.default_rng(0))
    assert res.success and res.iterations > 0


def test_the_nearest_solution_is_the_nearest_of_all_turns():
    base = np.eye(4)                        # an arm mounted away from the workspace origin
    c, s = math.cos(0.7), math.sin(0.7)
    base[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    base[:3, 3] = (0.4, -0.2, 0.8)
    robot = RobotModel.from_name('ur5e', base_pose=base)
    rng = np.random.default_rng(4)
    for _ in range(30):
        q = rng.uniform(robot.limits.lower / 2, robot.limits.upper / 2)
        ref = q + rng.normal(0.0, 1.5, 6)
        T = robot.ee_pose(q)
        sols = robot.ik_solutions(T, ref)
        res = robot.ik(T, reference=ref)
        assert res.success and res.iterations == 0
        np.testing.assert_allclose(res.q, sols[0])
        dist = np.abs(sols - ref).sum(axis=1)
        assert np.all(np.diff(dist) >= 0)
        # brute force over every branch and every turn within the limits
        raw = robot.closed_form_ik.solutions(np.linalg.inv(robot.base_pose) @ T)
        best = np.inf
        for s in raw:
            per = [min(abs(v + k * 2 * math.pi - r) for k in range(-2, 3)
                       if lo - 1e-9 <= v + k * 2 * math.pi <= hi + 1e-9)
                   for v, r, lo, hi in zip(s, ref, robot.limits.lower, robot.limits.upper)]
            best = min(best, sum(per))
        assert dist[0] == pytest.approx(best, abs=1e-9)
    # a joint with no turn within its limits drops the solution
    out = nearest_turns(np.array([[0.0, 3.0]]), np.zeros(2), np.array([-1.0, -1.0]),
                        np.array([1.0, 1.0]))
    assert np.isnan(out[0, 1]) and out[0, 0] == 0.0


def test_the_planner_takes_the_nearest_branch_that_is_collision_free():
    scene = Scene.load(None)
    task = scene.tasks['a_to_b']
    closed = Planner.from_scene(scene)
    iterative = Planner.from_scene(scene, dataclasses.replace(
        PlannerOptions(), ik=IkOptions(closed_form=False)))
    T = closed.robot.ee_pose(task.goal)
    for planner in (closed, iterative):
        q, failure, reason = planner._goal_from_pose(T, task.start, np.random.default_rng(0))
        assert failure == '', reason
        np.testing.assert_allclose(q, task.goal, atol=1e-6)
    # every branch checked: the first free one in the order of distance from the start
    sols = closed.robot.ik_solutions(T, task.start)
    free = ~closed.checker.colliding(sols)
    assert free.any()
    np.testing.assert_allclose(sols[int(np.argmax(free))], task.goal, atol=1e-6)
    with pytest.raises(ConfigError, match='closed_form'):
        IkOptions(closed_form='yes')
