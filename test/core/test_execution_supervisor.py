"""ExecutionSupervisor (the node's monitoring decision flow) on its own: outcomes and counters."""

import logging

import numpy as np
import pytest

import hacoll_ros.core.execution.execution_supervisor as supervisor_module
from hacoll_ros.core.execution.execution_supervisor import (COUNTERS, ExecutionSupervisor, FAILED,
                                                            PAUSED, REPLANNED, RESUMED, SUCCEEDED,
                                                            TIMINGS)
from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions, LiveHumans
from hacoll_ros.core.execution.monitor import brake, MonitorOptions, protective_horizon
from hacoll_ros.core.planning.planner import PlanResult, STATUS_FAILED, STATUS_SUCCEEDED
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.timing import time_parameterize, TimedTrajectory
from support.people import standing_person

START = np.array([-1.4, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.0, -1.2, 1.5, -1.87, -1.5708, 0.0])


class _Cell:
    """The supervisor with a recording controller, a scripted planner and a live layer."""

    def __init__(self, person_at=None, plan_ok=True, plan_tail=False):
        self.robot = RobotModel.from_scene(Scene.load(None))
        self.traj = time_parameterize(np.linspace(START, GOAL, 20), None,
                                      self.robot.joint_names)
        n = self.robot.dof
        self.limits = (np.full(n, np.pi), np.full(n, 5.0), self.robot.limits.lower,
                       self.robot.limits.upper)
        self.humans = LiveHumans(LiveHumanOptions(separation_distance=0.15,
                                                  prediction_horizon=0.0))
        if person_at is not None:      # a hand on the path, person_at of the way along it
            q = self.traj.sample(np.array([person_at * self.traj.duration]))[0][0]
            target = self.robot.ee_position(q)
            out = target[:2] / np.linalg.norm(target[:2])
            feet = np.r_[target[:2] + 0.7 * out, target[2] - 1.2]
            self.humans.update({1: standing_person(feet, target, target, reach=1.0)}, 0.0, 0.0)
        self.clock = [0.0]
        self.sent, self.plans, self.events = [], [], []
        self.plan_ok = plan_ok
        self.plan_tail = plan_tail
        self.sup = ExecutionSupervisor(
            self.traj, GOAL, self.robot, self.limits, MonitorOptions(), 2.0,
            clock=lambda: self.clock[0], stamp_ns=lambda: int(self.clock[0] * 1e9),
            plan=self._plan, send=self._send, capsules=self.humans.capsules,
            trajectory_valid=lambda t: True,
            event=lambda *args: self.events.append(args))

    def _send(self, traj, stamp):
        self.sent.append((traj, stamp))
        return []

    def _plan(self, q_start, q_goal, constraint, budget):
        self.plans.append((np.array(q_start), budget, len(self.sent)))
        if not self.plan_ok:
            return PlanResult(STATUS_FAILED, 'the goal is within the protective distance',
                              'goal_in_live_body')
        if self.plan_tail:       # a plan that starts as the arm moves there (a brake from it)
            t = np.linspace(0.0, self.traj.duration, 4001)
            k = int(np.argmin(np.abs(self.traj.sample(t)[0] - q_start).max(axis=1)))
            _, v, a = self.traj.sample(t[k:k + 1])
            tt, q, v, a = brake(np.array(q_start), v[0], a[0], *self.limits)
            return PlanResult(STATUS_SUCCEEDED, trajectory=TimedTrajectory(
                tt, q, v, a, self.robot.joint_names))
        # a short motion away from the hand (the planner's choice is not under test here)
        back = np.array(q_start) - np.r_[0.3, np.zeros(len(q_start) - 1)]
        return PlanResult(STATUS_SUCCEEDED, trajectory=time_parameterize(
            np.linspace(q_start, back, 10), None, self.robot.joint_names))

    def step(self, t, q=None):
        """Advance the clock to ``t`` and step with ``q`` (default: the planned state at t)."""
        self.clock[0] = t
        if q is None:
            q = self.traj.sample(np.array([min(t, self.traj.duration)]))[0][0]
        return self.sup.step(q, t, version=len(self.humans), trigger={'sec': 1})


def test_following_the_trajectory_succeeds_at_its_end_without_any_check_failing():
    cell = _Cell()
    sup, traj = cell.sup, cell.traj
    out = None
    for t in np.arange(0.0, traj.duration + 0.1, 0.008):
        out = cell.step(t)
        if out is not None:
            break
    assert out is not None and out.state == SUCCEEDED
    assert sup.counts['reached'] == 1 and sup.counts['executions'] == 1
    assert sup.counts.get('checks', 0) == 1      # one version of the (empty) live layer
    assert not cell.sent and sup.execution['min_separation'] is None


def test_an_arm_that_does_not_follow_and_one_that_never_arrives_fail():
    cell = _Cell()
    out = cell.step(0.6, START + 0.5)
    assert out.state == FAILED and out.failure == 'not_followed'
    cell = _Cell()
    out = cell.step(cell.traj.duration + 2.5, START)
    assert out.state == FAILED and out.failure == 'execution_timeout'
    assert cell.sup.counts['execution_timeouts'] == 1


def test_an_intrusion_sends_a_stop_at_once_and_the_replan_from_its_rest_continues_it():
    cell = _Cell(person_at=0.95)
    t = 0.1 * cell.traj.duration
    assert cell.step(t) is None
    sup = cell.sup
    assert sup.counts['intrusions'] == 1 and sup.counts['stops'] == 1
    stop, stamp = cell.sent[0]
    assert stamp == int(t * 1e9)                       # a replacement of the running motion
    assert np.allclose(stop.velocities[-1], 0.0)       # it brakes to rest
    # the stop went out before the planner was asked, from where the stop comes to rest,
    # with the replan budget; a plan that backs up cannot be turned onto while moving
    # forward: the stop is continued
    (q_start, budget, sent_before), = cell.plans
    assert sent_before == 1 and budget == MonitorOptions().replan_budget
    assert np.allclose(q_start, stop.positions[-1])
    assert 'replans_moving' not in sup.counts
    # the replacement: the rest of the stop, then the new plan
    spliced, stamp2 = cell.sent[1]
    assert stamp2 is not None and not sup.held and sup.traj is spliced
    assert np.allclose(spliced.positions[-1], q_start - np.r_[0.3, np.zeros(5)])
    k = int(np.searchsorted(spliced.times, stop.duration - 1e-9))
    assert np.allclose(spliced.positions[k], stop.positions[-1], atol=1e-6)
    assert sup.counts['replans'] == 1
    assert {k: sup.execution[k] for k in ('replans', 'pauses', 'halts')} == {
        'replans': 1, 'pauses': 0, 'halts': 0}
    state, reason, separation, margin, trigger = cell.events[0]
    assert state == REPLANNED and margin < 0 and trigger == {'sec': 1}
    assert 'inside the protective distance' in reason


def test_a_replan_that_arrives_before_the_join_turns_the_running_motion_without_a_stop():
    cell = _Cell(person_at=0.95, plan_tail=True)
    t = 0.1 * cell.traj.duration
    assert cell.step(t) is None
    sup = cell.sup
    (stop, _), (moving, stamp) = cell.sent
    (q_start, _, _), = cell.plans                      # one plan: from the stop's rest
    lead = MonitorOptions().lead_time
    assert np.allclose(q_start, stop.positions[-1])
    assert sup.counts['replans'] == sup.counts['replans_moving'] == 1
    assert stamp == int(t * 1e9) and sup.traj is moving and not sup.held
    # up to the join the replacement is the running motion, then the new plan, moving on
    k = int(np.flatnonzero(np.isclose(moving.times, lead))[0])
    assert np.allclose(moving.times[:k + 1], stop.times[:k + 1])
    for got, want in zip((moving.positions, moving.velocities, moving.accelerations),
                         (stop.positions, stop.velocities, stop.accelerations)):
        assert np.allclose(got[:k + 1], want[:k + 1], atol=1e-9)
    assert np.abs(moving.velocities[k + 1]).max() > 0.05
    assert np.all(moving.velocities[-1] == 0)
    assert cell.events[0][0] == REPLANNED


def test_a_stop_that_cannot_brake_within_the_limits_holds_the_arm_at_once(caplog):
    cell = _Cell(person_at=0.95, plan_ok=False)
    q_now = cell.traj.sample(np.array([0.1 * cell.traj.duration]))[0][0]
    lower, upper = cell.limits[2].copy(), cell.limits[3].copy()
    upper[0] = q_now[0] + 0.02                  # joint 0 cannot stop before its limit
    cell.sup.limits = (cell.limits[0], cell.limits[1], lower, upper)
    with caplog.at_level(logging.ERROR, 'hacoll_ros.core.execution.execution_supervisor'):
        assert cell.step(0.1 * cell.traj.duration) is None
    hold, stamp = cell.sent[0]
    assert cell.sup.counts['emergency_holds'] == 1 and cell.sup.held
    assert np.allclose(hold.positions, q_now, atol=0.005) and np.all(hold.velocities == 0)
    assert stamp == int(0.1 * cell.traj.duration * 1e9)
    assert 'no stop trajectory within the joint limits' in caplog.text


def test_without_a_safe_replan_the_stop_holds_and_resumes_when_the_way_is_clear(caplog):
    cell = _Cell(person_at=0.95, plan_ok=False)
    assert cell.step(0.1 * cell.traj.duration) is None
    sup = cell.sup
    assert len(cell.sent) == 1 and sup.held
    assert sup.counts['stops'] == 1 and sup.counts['replan_failures'] == 1
    assert sup.execution['pauses'] == 1
    state, reason = cell.events[0][:2]
    assert state == PAUSED and reason.endswith('no safe replan (goal_in_live_body: the goal is '
                                               'within the protective distance): stopped')
    rest = sup.traj.positions[-1]
    t_rest = 0.1 * cell.traj.duration + sup.traj.duration + 0.05
    with caplog.at_level(logging.INFO, 'hacoll_ros.core.execution.execution_supervisor'):
        assert cell.step(t_rest, rest) is None         # at rest: a resume, still no plan
    assert sup.counts['resume_attempts'] == 1 and 'resumes' not in sup.counts and sup.held
    assert 'still paused (the goal is within the protective distance)' in caplog.text
    assert cell.step(t_rest + 0.1, rest) is None       # at most one attempt per 0.25 s
    assert sup.counts['resume_attempts'] == 1
    cell.plan_ok = True                                 # the way is clear
    assert cell.step(t_rest + 0.3, rest) is None
    assert sup.counts['resume_attempts'] == 2 and sup.counts['resumes'] == 1
    assert cell.plans[-1][1] is None                    # a resume: the caller's timeout
    assert cell.sent[-1][1] is None and not sup.held    # from rest: stamp 0
    assert cell.events[-1][0] == RESUMED


def test_a_stop_that_comes_to_rest_at_the_goal_succeeds():
    """The intrusion late in the motion: the stop is the motion to its end, at the goal."""
    cell = _Cell(person_at=0.95, plan_ok=False)
    t = 0.95 * cell.traj.duration
    assert cell.step(t) is None
    sup = cell.sup
    assert sup.held and sup.counts['stops'] == 1
    assert np.allclose(sup.traj.positions[-1], GOAL)
    out = None
    for t in np.arange(t + 0.008, cell.traj.duration + 3.0, 0.008):
        out = cell.step(t, GOAL)
        if out is not None:
            break
    assert out is not None and out.state == SUCCEEDED, out
    assert sup.counts['reached'] == 1 and 'execution_timeouts' not in sup.counts
    assert t < cell.traj.duration + 0.2               # at rest there, not after the timeout


def test_cancel_sends_a_stop_unless_the_arm_is_at_the_goal():
    cell = _Cell()
    cell.clock[0] = 0.5
    assert cell.sup.cancel(cell.traj.sample(np.array([0.5]))[0][0])
    assert len(cell.sent) == 1 and cell.sup.counts['canceled_stops'] == 1
    cell = _Cell()
    assert not cell.sup.cancel(GOAL) and not cell.sent
    assert not cell.sup.cancel(None) and not cell.sent


def test_the_protective_horizon_adds_the_reaction_and_the_longest_brake():
    assert protective_horizon(0.1, 0.1, np.pi, 5.0) == pytest.approx(
        0.1 + 0.1 + np.pi / 4.5 + 0.2)
    # per joint: the slowest brake counts
    assert protective_horizon(0.0, 0.2, [1.0, 2.0], [5.0, 1.0]) == pytest.approx(
        0.2 + 2.0 / 0.9 + 0.2)


def test_an_arm_that_moved_within_the_separation_distance_does_not_succeed():
    # the stop cannot be sent (the JTC check refuses it) and the arm drives through the hand:
    # the goal is reached, but the person was not protected: a failure that says so
    cell = _Cell(person_at=0.5)
    sup = ExecutionSupervisor(
        cell.traj, GOAL, cell.robot, cell.limits, MonitorOptions(), 2.0,
        clock=lambda: cell.clock[0], stamp_ns=lambda: int(cell.clock[0] * 1e9),
        plan=cell._plan, send=lambda traj, stamp: ['refused by the test'],
        capsules=cell.humans.capsules,
        trajectory_valid=lambda t: True, separation_distance=0.15)
    out = None
    for t in np.arange(0.0, cell.traj.duration + 1.0, 0.008):
        cell.clock[0] = t
        q = cell.traj.sample(np.array([min(t, cell.traj.duration)]))[0][0]   # not the stop
        out = sup.step(q, t, version=len(cell.humans), trigger={'sec': 1})
        if out is not None:
            break
    assert out is not None and out.state == FAILED, out
    assert out.failure == 'separation_violated' and 'not protected' in out.reason
    assert sup.execution['min_moving_separation'] < 0.15
    assert sup.counts.get('separation_violations') == 1
    # without the check (separation_distance None) the same run reports the arrival
    assert cell.sup.separation_distance is None


def test_every_counter_and_timing_the_supervisor_reports_is_declared():
    """A node's ~/stats is made from COUNTERS / TIMINGS: an undeclared key failed the goal."""
    import inspect
    import re
    source = inspect.getsource(supervisor_module)
    counted = set(re.findall(r"_count\('([a-z_]+)'\)", source))
    timed = set(re.findall(r"_count_ms\('([a-z_]+)'", source))
    assert counted and counted == set(COUNTERS), counted ^ set(COUNTERS)
    assert timed and timed == set(TIMINGS), timed ^ set(TIMINGS)
