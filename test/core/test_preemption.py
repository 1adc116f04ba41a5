"""A goal while the arm moves (core.execution.preemption): which stop, its rest, what follows."""

import numpy as np
import pytest

from hacoll_ros.core.errors import HacollError
from hacoll_ros.core.execution.monitor import brake_end, state_at, stop_trajectory
from hacoll_ros.core.execution.preemption import continuation, Motion, preemption_stop
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.timing import quintic_sample, time_parameterize

START = np.array([-1.4, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.0, -1.2, 1.5, -1.87, -1.5708, 0.0])
LEAD = 0.1


@pytest.fixture(scope='module')
def arm():
    robot = RobotModel.from_scene(Scene.load(None))
    n = robot.dof
    limits = (np.full(n, np.pi), np.full(n, 5.0), robot.limits.lower, robot.limits.upper)
    traj = time_parameterize(np.linspace(START, GOAL, 20), None, robot.joint_names)
    return robot, limits, traj


def _at(traj, t):
    return traj.sample(np.array([t]))[0][0]


def _within(traj, limits, tol=1e-6):
    vmax, amax, lower, upper = limits
    t = np.linspace(0.0, traj.duration, 40 * len(traj.times))
    q, v, a = quintic_sample(traj.times, traj.positions, traj.velocities, traj.accelerations, t)
    return (np.all(np.abs(v) <= vmax * (1 + tol)) and np.all(np.abs(a) <= amax * (1 + tol))
            and np.all(q >= lower - 1e-9) and np.all(q <= upper + 1e-9))


def test_nothing_sent_or_at_rest_or_not_followed_means_no_stop(arm):
    robot, limits, traj = arm
    assert preemption_stop(None, START, 0.0, 0.0, limits, LEAD) is None
    motion = Motion(traj, sent=10.0)
    end = traj.duration + 10.0
    assert preemption_stop(motion, GOAL, end + 0.5, end + 0.5, limits, LEAD) is None
    # a state far from the motion: the arm does not follow it (refused, moved by hand)
    far = START + np.r_[0.0, 0.5, 0.0, 0.0, 0.0, 0.0]
    assert preemption_stop(Motion(traj, 10.0), far, 11.0, 11.0, limits, LEAD) is None


def test_a_running_motion_gets_a_stop_that_joins_it_and_rests_at_brake_end(arm):
    robot, limits, traj = arm
    t = 0.5 * traj.duration
    motion = Motion(traj, sent=100.0)
    pre = preemption_stop(motion, _at(traj, t), 100.0 + t, 100.0 + t, limits, LEAD)
    assert pre is not None and pre.new and pre.sent == 100.0 + t
    q0, v0, a0 = state_at(traj, pre.t_send)
    assert abs(pre.t_send - t) < 0.01
    np.testing.assert_allclose(pre.stop.positions[0], q0, atol=1e-12)
    np.testing.assert_allclose(pre.stop.velocities[0], v0, atol=1e-12)
    assert np.max(np.abs(v0)) > 0.5                     # it was moving
    np.testing.assert_allclose(pre.stop.velocities[-1], 0.0, atol=1e-12)
    np.testing.assert_allclose(pre.start, brake_end(traj, pre.t_send + LEAD, *limits),
                               atol=1e-9)
    assert _within(pre.stop, limits)
    held = pre.motion()
    assert held.held and held.traj is pre.stop


def test_a_running_stop_is_reused_not_braked_again(arm):
    robot, limits, traj = arm
    t = 0.4 * traj.duration
    stop = stop_trajectory(traj, t, t + LEAD, *limits)
    motion = Motion(stop, sent=5.0, held=True)
    pre = preemption_stop(motion, _at(stop, 0.05), 5.05, 5.06, limits, LEAD)
    assert pre is not None and not pre.new and pre.stop is stop and pre.sent == 5.0
    np.testing.assert_allclose(pre.start, stop.positions[-1])
    # once it is over the arm is at rest: nothing to stop
    end = 5.0 + stop.duration + 0.1
    assert preemption_stop(motion, stop.positions[-1], end, end, limits, LEAD) is None


def test_the_continuation_is_the_rest_of_the_stop_then_the_plan_and_alone_after_it(arm):
    robot, limits, traj = arm
    t = 0.5 * traj.duration
    stop = stop_trajectory(traj, t, t + LEAD, *limits)
    plan = time_parameterize(np.linspace(stop.positions[-1], START, 15), None,
                             robot.joint_names)
    running = Motion(stop, sent=0.0, held=True)
    tau = 0.3 * stop.duration
    cont = continuation(running, plan, _at(stop, tau), tau, tau, limits)
    assert cont.stamped
    assert abs(cont.committed - (stop.duration - tau)) < 0.01
    q0, v0, a0 = state_at(stop, stop.duration - cont.committed)
    np.testing.assert_allclose(cont.trajectory.positions[0], q0, atol=1e-12)
    np.testing.assert_allclose(cont.trajectory.velocities[0], v0, atol=1e-12)
    np.testing.assert_allclose(cont.trajectory.positions[-1], START, atol=1e-9)
    assert _within(cont.trajectory, limits, tol=0.02)
    # the brake's rest point is on the way: the blend leaves from it at rest
    i = int(np.argmin(np.abs(cont.trajectory.times - cont.committed)))
    np.testing.assert_allclose(cont.trajectory.positions[i], stop.positions[-1], atol=1e-9)
    np.testing.assert_allclose(cont.trajectory.velocities[i], 0.0, atol=1e-12)
    # after the stop: the plan alone, from rest (stamp 0)
    late = stop.duration + 0.2
    alone = continuation(Motion(stop, 0.0, True), plan, stop.positions[-1], late, late, limits)
    assert not alone.stamped and alone.trajectory is plan and alone.committed == 0.0


def test_a_plan_from_elsewhere_or_an_arm_off_the_stop_is_refused(arm):
    robot, limits, traj = arm
    t = 0.5 * traj.duration
    stop = stop_trajectory(traj, t, t + LEAD, *limits)
    wrong = time_parameterize(np.linspace(_at(traj, t), START, 10), None, robot.joint_names)
    with pytest.raises(HacollError, match='does not start where the stop comes to rest'):
        continuation(Motion(stop, 0.0, True), wrong, stop.positions[0], 0.01, 0.01, limits)
    plan = time_parameterize(np.linspace(stop.positions[-1], START, 10), None,
                             robot.joint_names)
    far = stop.positions[0] + 0.5
    with pytest.raises(HacollError, match='does not follow'):
        continuation(Motion(stop, 0.0, True), plan, far, 0.01, 0.01, limits)


def test_an_arm_at_rest_is_not_stopped_whatever_was_sent(arm):
    """Two equal successive states: at rest (a controller that never ran it), no stop."""
    robot, limits, traj = arm
    motion = Motion(traj, sent=0.0)
    assert preemption_stop(motion, START, 1.0, 1.0, limits, LEAD, q_prev=START.copy()) is None
    # the same state without the previous one is matched to the start: a stop from there
    assert preemption_stop(motion, START, 1.0, 1.0, limits, LEAD) is not None
    t = 0.5 * traj.duration
    q0, q1 = _at(traj, t - 0.008), _at(traj, t)
    assert preemption_stop(Motion(traj, 0.0), q1, t, t, limits, LEAD, q_prev=q0).new
