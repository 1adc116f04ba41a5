"""
One goal of ``stomp_planner`` from its turn in the worker to its final status, without ROS.

The node's goal worker (:class:`~hacoll_ros.core.execution.goal_manager.GoalManager`) runs
:meth:`GoalRun.run` for each goal: the checks of what the plan needs (robot model, joint state
-- waited for up to ``joint_state_timeout`` s --, cost map, ``min_history``), the start (the
joint state, IK of a start pose, or where the preempted motion's stop comes to rest:
:mod:`hacoll_ros.core.execution.preemption`), ``tracking_wait`` for a silent tracker, the plan
with the live bodies as a constraint, ``goal_wait`` for a person standing at the goal or in
the way of every path, then
the answer: published, sent as the stop's continuation, and with ``monitor`` watched by
:class:`~hacoll_ros.core.execution.execution_supervisor.ExecutionSupervisor` until the arm is
there. Every goal ends in exactly one :meth:`GoalManager.finish
<hacoll_ros.core.execution.goal_manager.GoalManager.finish>`.

The node owns the messages: it hands the run a :class:`GoalRunPorts` of callables (its clock,
logger, a snapshot of its planner, robot model, cost map and parameters, the publishers, the
JTC check, the live bodies), as the supervisor takes its clock and controller topic. The run
owns what it reads and writes while goals execute: the latest joint state (with its stamp and
the one before it), the motion last sent to the controller and the wake-up event; it counts
into the ``monitor`` section of the node's stats dict (``preemptions``, ``goal_waits``, the
supervisor's counters, ``min_separation``, the speed fractions) under the node's lock.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import math
import threading
import time
from typing import Any, Callable, Mapping

import numpy as np

from hacoll_ros.core.errors import HacollError
from hacoll_ros.core.execution.execution_supervisor import (ExecutionSupervisor,
                                                            SUCCEEDED as ARRIVED)
from hacoll_ros.core.execution.goal_manager import CANCELED, FAILED, Goal, GoalManager, \
    SUCCEEDED
from hacoll_ros.core.execution.monitor import LiveConstraint, MonitorOptions
from hacoll_ros.core.execution.preemption import (continuation, Motion, preemption_stop,
                                                  PreemptionStop)
from hacoll_ros.core.execution.ssm import live_constraint, SsmOptions
from hacoll_ros.core.maps.layers.live_human import BodyCapsules
from hacoll_ros.core.planning.map_timing import HumanDistance
from hacoll_ros.core.planning.planner import Planner, PlannerOptions, PlanResult
from hacoll_ros.core.planning.timing import TimedTrajectory
from hacoll_ros.core.robot.robot_model import RobotModel


def ssm_active(values: Mapping[str, Any]) -> bool:
    """Return True when executed goals are watched by the speed and separation monitor."""
    return bool(values['execute']) and bool(values['monitor']) and bool(values['ssm'])


@dataclass(eq=False)
class PlanGoal(Goal):
    """One planning request: the goal, its optional start, the planned path for ~/plan."""

    goal_q: np.ndarray | None = None            # (dof,) rad, the model's joints
    goal_pose: np.ndarray | None = None         # (4, 4) in the workspace frame
    start_pose: np.ndarray | None = None        # (4, 4); None = the current joint state
    path: Any = None                            # the end-effector path message (~/plan)
    execution: dict | None = None               # monitored execution: replans, pauses, ...
    stomp_limits: dict | None = None            # the STOMP limits the plan ran with
    map_version: dict | None = None             # the cost map the plan used (~/status map)


@dataclass(frozen=True)
class RunInputs:
    """What a goal plans with, as the node holds it now (taken under the node's lock)."""

    planner: Planner | None
    robot: RobotModel | None
    costmap: Any                # the latest accepted cost map (CostMap) or None
    options: PlannerOptions | None
    values: Mapping[str, Any]   # the node's parameters (a copy)
    version: dict | None        # ~/status 'map' of ``costmap``


def _person_blocks(result, constraint: LiveConstraint | None) -> bool:
    """
    Return True when a person stands at the goal or in the way of every path.

    ``goal_in_live_body``, or ``no_path`` while the plan had live bodies as its constraint
    (their passable distance closes the way; measured in the closed loop: a hand on its way
    onto the path when the goal came left no path until it was back, 3.4 s later).
    """
    if result.success:
        return False
    return result.failure == 'goal_in_live_body' or (
        result.failure == 'no_path' and constraint is not None and len(constraint.capsules) > 0)


@dataclass(frozen=True)
class GoalRunPorts:
    """
    The node's side of a goal run: callables, so that the run needs no ROS.

    ``now_ns`` is the node clock (ROS time, ns; the stamps of replacements); ``logger`` has
    ``info`` / ``warning`` / ``error`` / ``debug(text, throttle_duration_sec=...)`` (the node's
    rclpy logger); ``topic(param)`` names a resolved input topic in the failure reasons.
    """

    now_ns: Callable[[], int]
    logger: Any
    inputs: Callable[[], RunInputs]
    topic: Callable[[str], str]
    #: ``(goal, iteration, cost)``: the STOMP progress of ``goal`` on ~/feedback.
    feedback: Callable[[PlanGoal, int, float], None]
    #: ``(result, robot, values) -> (message, problems, path)``: the plan as the controller's
    #: JointTrajectory, the JTC check's problems, the end-effector path (None with problems).
    answer: Callable[[PlanResult, RobotModel, Mapping[str, Any]], tuple[Any, list, Any]]
    publish_trajectory: Callable[[Any], None]       # ~/trajectory
    publish_controller: Callable[[Any], None]       # the controller topic
    publish_path: Callable[[Any], None]             # ~/ee_path
    #: ``(trajectory, robot, values, stamp_ns) -> problems``: to the controller unless the JTC
    #: check refuses it (stamp None: 0).
    send: Callable[[TimedTrajectory, RobotModel, Mapping[str, Any], Any], list]
    #: ``(goal, state, reason, separation, margin, trigger=None)``: a non-final ~/status event.
    event: Callable[..., None]
    capsules: Callable[[], BodyCapsules]            # the live bodies now (stale ones dropped)
    tracking_unknown: Callable[[], str | None]      # why who is there is unknown, or None
    live_version: Callable[[], tuple]               # (live bodies' version, frame stamp)
    wait_prepared: Callable[[PlanGoal, Any], None]  # until the cost map's tables are made
    use_costmap: Callable[[Any], None]              # a plan uses this cost map (counted once)
    human_distance: Callable[[], HumanDistance | None]
    monitor_options: Callable[[Mapping[str, Any]], MonitorOptions]
    ssm_options: Callable[[Mapping[str, Any]], SsmOptions]
    mark_dirty: Callable[[], None]                  # the stats changed: publish them
    #: subscriptions matched to the controller topic's publisher (a message before the first
    #: one matched is lost: the topic is volatile)
    controller_subscribers: Callable[[], int] = lambda: 1


class GoalRun:
    """The flow of one goal at a time (the node's goal worker), and the arm's state it reads."""

    def __init__(self, goals: GoalManager, stats: dict, lock: threading.RLock,
                 ports: GoalRunPorts) -> None:
        self._goals = goals
        self._stats = stats
        self._lock = lock
        self._ports = ports
        self.joint_state: tuple[np.ndarray, float] | None = None   # (q, monotonic time)
        self.joint_state_ns = 0         # header.stamp of the last joint state, ns
        self.joint_state_prev = None    # the joint state before the last (at rest?)
        self.motion: Motion | None = None   # the trajectory last sent to the controller
        #: Set by every joint state and skeleton frame: the supervisor steps.
        self.wake = threading.Event()

    def take_joint_state(self, q: np.ndarray, stamp_ns: int) -> None:
        """Keep a measured joint state (rad, its header stamp in ns); wake the supervisor."""
        with self._lock:
            self.joint_state_prev = self.joint_state
            self.joint_state = (q, time.monotonic())
            self.joint_state_ns = stamp_ns
        self.wake.set()

    def clear(self) -> None:
        """Forget the joint states and the motion (the node's cleanup)."""
        with self._lock:
            self.joint_state = None
            self.motion = self.joint_state_prev = None

    # -- the goal ------------------------------------------------------------------------
    def run(self, goal: PlanGoal) -> None:
        """Plan ``goal``, publish or execute it; give it exactly one final status."""
        with self._lock:
            inputs = self._ports.inputs()
            joint_state = self.joint_state
        planner, robot, costmap = inputs.planner, inputs.robot, inputs.costmap
        options, values, version = inputs.options, inputs.values, inputs.version
        if options is not None:
            goal.stomp_limits = {'max_iterations': options.stomp.max_iterations,
                                 'min_iterations': options.stomp.min_iterations,
                                 'convergence_tol': options.stomp.convergence_tol,
                                 'map_weight': options.map_weight,
                                 'control_weight': options.stomp.control_cost_weight}
        if goal.cancel.is_set():
            self._finish(goal, CANCELED, goal.cancel_reason)
            return
        if planner is None or robot is None:
            self._finish(goal, FAILED, 'no robot model yet (waiting for '
                         f'{self._ports.topic("robot_description_topic")})',
                         failure='no_robot_model')
            return
        if joint_state is None and goal.start_pose is None:
            joint_state = self._first_joint_state(goal, float(values['joint_state_timeout']))
            if goal.cancel.is_set():
                self._finish(goal, CANCELED, goal.cancel_reason)
                return
        current = None
        if joint_state is not None:
            q, stamp = joint_state
            age = time.monotonic() - stamp
            max_age = float(values['joint_state_max_age'])
            if max_age <= 0 or age <= max_age:
                current = q
            elif goal.start_pose is None:
                self._finish(goal, FAILED, f'the last joint state is {age:.1f} s old (limit '
                             f'{max_age} s)', failure='no_joint_state')
                return
        if current is None and goal.start_pose is None:
            self._finish(goal, FAILED,
                         f'no joint state yet on {self._ports.topic("joint_states_topic")} '
                         f'(waited joint_state_timeout {values["joint_state_timeout"]} s)',
                         failure='no_joint_state')
            return
        method = values['mode']
        if costmap is None and method != 'rrt':
            maps = self._stats['costmaps']
            refused = (f' ({maps["rejected"]} refused, the last: {maps["last_reason"]})'
                       if maps['rejected'] else '')
            hint = ('' if maps['received'] else ' (costmap_publisher publishes '
                    'human/costmap_grid; the old dense human/costmap only with its '
                    'dense_costmap true)')
            self._finish(goal, FAILED,
                         f'no cost map yet on {self._ports.topic("costmap_topic")}{refused}'
                         f'{hint}', failure='no_cost_map')
            return
        history = None
        if method != 'rrt':
            goal.map_version = version
            history = version['history'] if version is not None else None
            if history is not None and history < int(values['min_history']):
                self._finish(goal, FAILED, f'the cost map (stamp {version["stamp"]}, layers '
                             f'{version["layers"]}) was built from {history} occupancy counts, '
                             f'fewer than min_history {values["min_history"]}: it holds no '
                             'history of the person yet (costmap_publisher publishes the map '
                             'of human/occupancy when occupancy_mapper has one)',
                             failure='no_history')
                return
            self._ports.wait_prepared(goal, costmap)  # its tables are made on the map's arrival
        seed = int(values['seed'])
        rng = np.random.default_rng(seed if seed >= 0 else None)
        deadline = time.monotonic() + float(values['planning_timeout'])

        def cancelled() -> bool:
            return goal.cancel.is_set() or time.monotonic() > deadline

        start = current
        if goal.start_pose is not None:
            ik = robot.ik(goal.start_pose, seeds=current, rng=rng, options=options.ik,
                          reference=current)
            if not ik.success:
                self._finish(goal, FAILED, 'IK found no joint solution for the start pose '
                             f'(best error {ik.position_error:.4f} m)', failure='ik_no_solution')
                return
            start = ik.q

        def progress(iteration: int, cost: float) -> None:
            self._ports.feedback(goal, iteration, cost)

        if method != 'rrt':
            self._ports.use_costmap(costmap)
        pre = None
        if goal.start_pose is None and values['execute']:
            try:
                pre = self._preemption_stop(robot, values)
            except HacollError as exc:
                self._finish(goal, FAILED, f'the arm is moving and cannot be stopped ({exc}): '
                             'not planned', failure='not_stopped')
                return
            if pre is not None:
                start = pre.start
        held = (' (the arm stays stopped where the preempted motion\'s stop comes to rest)'
                if pre is not None else '')
        if values['execute'] and values['monitor'] and goal.start_pose is None:
            lost = self._wait_for_tracking(goal, float(values['tracking_wait']))
            if goal.cancel.is_set():
                self._finish(goal, CANCELED, goal.cancel_reason)
                return
            if lost is not None:
                self._finish(goal, FAILED, f'{lost}; waited {values["tracking_wait"]} s '
                             f'(tracking_wait) for frames: not planned{held}',
                             failure='tracking_lost')
                return
            deadline = time.monotonic() + float(values['planning_timeout'])  # after the wait
        empty = None if history is None else history == 0      # a map known to hold nobody

        def plan_now():
            constraint = self._live_constraint(robot, values)
            result = planner.plan(start, goal.goal_q, goal_pose=goal.goal_pose, method=method,
                                  cost_map=costmap, rng=rng, cancel=cancelled,
                                  progress=progress, constraint=constraint,
                                  human_distance=self._ports.human_distance(), empty_map=empty)
            if _person_blocks(result, constraint) and ssm_active(values):
                # no path (or no goal) keeps the speed-up of a hand that holds still: the one
                # that keeps the rest of the passable distance, which the monitor slows or
                # halts on while the hand is there
                relaxed = self._live_constraint(robot, values, speedup=False)
                again = planner.plan(start, goal.goal_q, goal_pose=goal.goal_pose,
                                     method=method, cost_map=costmap, rng=rng,
                                     cancel=cancelled, progress=progress, constraint=relaxed,
                                     human_distance=self._ports.human_distance(),
                                     empty_map=empty)
                if again.success:
                    self._count('plans_without_speedup')
                    return again, relaxed
            return result, constraint

        result, constraint = plan_now()
        # a goal where a person stands, or a way a person blocks (no path with live bodies in
        # the constraint), waits (bounded) for them to move, then fails
        wait_until = time.monotonic() + float(values['goal_wait'])
        waited = False
        while (_person_blocks(result, constraint)
               and not goal.cancel.is_set() and time.monotonic() < wait_until):
            if not waited:
                waited = True
                self._count('goal_waits')
                self._ports.event(goal, 'waiting', f'{result.reason}: waiting up to '
                                  f'{float(values["goal_wait"]):g} s for the person to move',
                                  math.nan, math.nan)
            goal.cancel.wait(0.2)
            result, constraint = plan_now()
        if waited and _person_blocks(result, constraint):
            result = dataclasses.replace(result, reason=f'{result.reason} (waited '
                                         f'{float(values["goal_wait"]):g} s: the person '
                                         'stayed there)')
        if result.status == CANCELED or (goal.cancel.is_set() and result.status != SUCCEEDED):
            if goal.cancel.is_set():
                self._finish(goal, CANCELED, goal.cancel_reason, result)
            else:
                self._finish(goal, FAILED, f'planning took longer than '
                             f'{values["planning_timeout"]} s{held}', result, failure='timeout')
            return
        if not result.success:
            self._finish(goal, FAILED, result.reason + held, result, failure=result.failure)
            return
        if goal.cancel.is_set():  # canceled after the plan was done: do not publish it
            self._finish(goal, CANCELED, goal.cancel_reason, result)
            return
        self._publish_result(goal, result, robot, values, from_current=goal.start_pose is None,
                             pre=pre, constraint=constraint)

    def _first_joint_state(self, goal: PlanGoal, timeout: float
                           ) -> tuple[np.ndarray, float] | None:
        """Wait (worker thread) up to ``timeout`` s for a first joint state; None if none."""
        start = time.monotonic()
        while True:
            with self._lock:
                joint_state = self.joint_state
            if joint_state is not None or goal.cancel.is_set() \
                    or time.monotonic() - start >= timeout:
                break
            time.sleep(0.01)
        if joint_state is not None:
            self._ports.logger.info(f'goal {goal.goal_id} waited '
                                    f'{time.monotonic() - start:.2f} s for the first joint state')
        return joint_state

    def _wait_for_controller(self, goal: PlanGoal, wait: float) -> float | None:
        """
        Wait up to ``wait`` s for a subscription to the controller topic; s waited, or None.

        Measured: a goal sent as the nodes came up was planned and published while the
        controller's subscription had not matched the planner's publisher yet: the message
        was lost and the goal failed 10 s later (the arm did not move).
        """
        t0 = time.monotonic()
        deadline = t0 + wait
        while self._ports.controller_subscribers() < 1:
            if time.monotonic() >= deadline or goal.cancel.is_set():
                return None
            goal.cancel.wait(0.02)
        waited = time.monotonic() - t0
        if waited > 0.0:
            self._ports.logger.info(f'goal {goal.goal_id} waited {waited:.2f} s for the '
                                    'controller to subscribe')
        return waited

    def _wait_for_tracking(self, goal: PlanGoal, wait: float) -> str | None:
        """
        Wait up to ``wait`` s for skeleton frames while the tracker is silent.

        Returns the reason the tracking is still unknown, None once it is not (or on cancel).
        """
        deadline = time.monotonic() + wait
        reason = self._ports.tracking_unknown()
        if reason is not None:
            self._ports.logger.info(f'goal {goal.goal_id}: {reason}; waiting up to {wait} s '
                                    'for frames')
        while reason is not None and time.monotonic() < deadline:
            if goal.cancel.wait(0.02):
                return None
            reason = self._ports.tracking_unknown()
        return reason

    def _publish_result(self, goal: PlanGoal, result: PlanResult, robot: RobotModel,
                        values: Mapping[str, Any], from_current: bool,
                        pre: PreemptionStop | None = None,
                        constraint: LiveConstraint | None = None) -> None:
        msg, problems, path = self._ports.answer(result, robot, values)
        if problems:
            self._finish(goal, FAILED, 'the trajectory would be refused by the controller: '
                         + '; '.join(problems), result, failure='invalid_trajectory')
            return
        executed = False
        note = ''
        sent, committed = result.trajectory, 0.0
        if values['execute'] and from_current and pre is not None:
            # a preempted motion's stop runs: continue it with the plan (from its rest point)
            sent, committed, problems = self._continue_stop(
                goal, pre, result.trajectory, robot, values, constraint)
            if sent is None:        # canceled while waiting for the stop to end
                self._finish(goal, CANCELED, goal.cancel_reason, result)
                return
            if problems:
                self._finish(goal, FAILED, 'the continuation of the preempted motion\'s stop '
                             'would be refused by the controller: ' + '; '.join(problems)
                             + ' (the arm stays stopped)', result,
                             failure='invalid_trajectory')
                return
            executed = True
        else:
            if not (values['execute'] and from_current):
                # not sent to the controller: nothing can fail from here, so ~/plan answers
                # now and the topics and the final status follow (measured: 1.5-2 ms of the
                # round trip, the trajectory's, the path's and the status's publishing)
                goal.path = path
                goal.answered.set()
                time.sleep(0)       # let the waiting ~/plan call take the GIL and answer
            self._ports.publish_trajectory(msg)
        if values['execute'] and not executed:
            if from_current:
                waited = self._wait_for_controller(goal, float(values['joint_state_timeout']))
                if waited is None:
                    self._finish(goal, FAILED, 'no controller subscribes to '
                                 f'{self._ports.topic("controller_topic")} (waited '
                                 f'joint_state_timeout {values["joint_state_timeout"]} s): not '
                                 'sent', result, failure='no_controller')
                    return
                self._ports.publish_controller(msg)
                executed = True
            else:
                note = 'not executed: the start is not the current joint state'
        if executed:
            with self._lock:
                self.motion = Motion(sent, time.monotonic())
        self._ports.publish_path(path)
        goal.path = path
        if executed and values['monitor']:
            goal.answered.set()     # ~/plan answers now; the final status follows
            self._execute(goal, result, robot, values, sent, committed)
            return
        self._finish(goal, SUCCEEDED, note, result, executed=executed)

    def _finish(self, goal: PlanGoal, state: str, reason: str,
                result: PlanResult | None = None, failure: str = '',
                executed: bool = False) -> None:
        self._goals.finish(goal, state, reason,
                           failure=failure or (result.failure if result is not None else ''),
                           result=result, executed=executed)

    # -- preemption of a moving arm ----------------------------------------------------------
    def _limits(self, robot: RobotModel) -> tuple:
        """
        (vmax, amax, lower, upper) per joint: what the stops and blends stay within.

        The full ``max_acceleration`` (capped by the model), also where the planner times
        its plans with ``ssm_headroom`` of it.
        """
        inputs = self._ports.inputs()
        timing = dataclasses.replace(inputs.planner.timing,
                                     max_acceleration=float(inputs.values['max_acceleration']))
        vmax, amax = timing.capped(robot.limits.velocity,
                                   robot.limits.acceleration).limits(robot.dof)
        return vmax, amax, robot.limits.lower, robot.limits.upper

    def _measured(self) -> tuple[np.ndarray | None, float | None]:
        """Return the latest joint state and its monotonic time, aged by its header stamp."""
        with self._lock:
            js, js_ns = self.joint_state, self.joint_state_ns
        if js is None:
            return None, None
        q, js_time = js
        age = (self._ports.now_ns() - js_ns) * 1e-9 if js_ns else -1.0
        if 0.0 <= age <= 1.0:
            js_time = time.monotonic() - age
        return q, js_time

    def _preemption_stop(self, robot: RobotModel, values: Mapping[str, Any]
                         ) -> PreemptionStop | None:
        """
        Brake the motion in flight for a new goal; None when the arm is at rest.

        The decision is :func:`hacoll_ros.core.execution.preemption.preemption_stop`'s: the stop a
        canceled monitored goal sent is reused; a still-running trajectory (of an unmonitored
        goal) gets a stop now, joined ``lead_time`` ahead and stamped with the clock time of
        its first point (counted ``monitor.preemption_stops``). HacollError when no stop
        exists or the JTC check refuses it.
        """
        with self._lock:
            motion = self.motion
        if motion is None:
            return None
        q, js_time = self._measured()
        with self._lock:
            prev = self.joint_state_prev
        stamp_ns, now = self._ports.now_ns(), time.monotonic()
        pre = preemption_stop(motion, q, js_time, now, self._limits(robot),
                              float(values['lead_time']),
                              q_prev=None if prev is None else prev[0])
        if pre is None:
            return None
        if pre.new:
            problems = self._ports.send(pre.stop, robot, values, stamp_ns)
            if problems:
                raise HacollError('stop trajectory refused by the JTC check: '
                                  + '; '.join(problems))
            self._count('preemption_stops')
        with self._lock:
            self.motion = pre.motion()
        self._count('preemptions')
        self._ports.logger.info('the arm is moving: the new goal is planned from where the '
                                f'stop comes to rest ({pre.stop.duration:.2f} s stop)')
        return pre

    def _continue_stop(self, goal: PlanGoal, pre: PreemptionStop, plan, robot: RobotModel,
                       values: Mapping[str, Any], constraint: LiveConstraint | None
                       ) -> tuple[Any, float, list[str]]:
        """
        Send ``plan`` (from the stop's rest point) as the continuation of the running stop.

        :func:`hacoll_ros.core.execution.preemption.continuation`: the rest of the stop and the
        plan, stamped like a replan, or, once the stop is over, the plan alone (stamp 0). A blend
        that does not fit the limits, is not safe (collision, live bodies after the brake) or that
        the JTC check refuses waits for the end of the stop and sends the plan alone (counted
        ``monitor.preemption_waits``). Returns (trajectory sent, s of it that are the brake,
        problems); the trajectory is None when the goal was canceled while waiting.
        """
        limits = self._limits(robot)
        stop = pre.motion()
        q, js_time = self._measured()
        stamp_ns, now = self._ports.now_ns(), time.monotonic()
        why = ''
        try:
            cont = continuation(stop, plan, q, js_time, now, limits)
        except HacollError as exc:
            cont, why = None, str(exc)
        else:
            if cont.stamped and not (
                    (constraint is None or constraint.check(cont.trajectory,
                                                            cont.committed).safe)
                    and self._ports.inputs().planner.trajectory_valid(cont.trajectory)):
                cont, why = None, 'the blend onto the plan is not safe'
        if cont is not None and cont.stamped:
            problems = self._ports.send(cont.trajectory, robot, values, stamp_ns)
            if not problems:
                return cont.trajectory, cont.committed, []
            cont, why = None, 'refused by the JTC check: ' + '; '.join(problems)
        if cont is None:
            self._count('preemption_waits')
            self._ports.logger.info(f'goal {goal.goal_id}: no continuation of the stop ({why}): '
                                    'the plan follows when the arm is at rest')
            while time.monotonic() < pre.sent + pre.stop.duration + 0.05:
                if goal.cancel.wait(0.01):
                    return None, 0.0, []
        return plan, 0.0, self._ports.send(plan, robot, values, None)

    # -- live bodies and execution monitoring ---------------------------------------------
    def _speed_stats(self, sup: ExecutionSupervisor) -> None:
        """Copy the running goal's speed fraction, least one, time at reduced speed to ~/stats."""
        ex = sup.execution
        with self._lock:
            m = self._stats['monitor']
            reduced = ex['reduced_speed_s'] - getattr(sup, '_reported_reduced', 0.0)
            if ex['speed_fraction'] != m['speed_fraction'] or reduced > 0.0:
                m['speed_fraction'] = ex['speed_fraction']
                m['least_fraction'] = min(m['least_fraction'], ex['least_fraction'])
                m['reduced_speed_s'] = round(m['reduced_speed_s'] + reduced, 3)
                sup._reported_reduced = ex['reduced_speed_s']
                self._ports.mark_dirty()

    def _live_constraint(self, robot: RobotModel, values: Mapping[str, Any],
                         speedup: bool = True) -> LiveConstraint | None:
        """
        Return the live bodies as the plan's constraint (None: disabled or nobody there).

        ``speedup`` False (speed scaling): the passable distance without the speed-up of a
        hand that holds still (:func:`~hacoll_ros.core.execution.ssm.live_constraint`).
        """
        if not values['live_constraint']:
            return None
        caps = self._ports.capsules()
        if len(caps) == 0:
            return None
        self._count('live_constraint_plans')
        opts = self._ports.monitor_options(values)
        if ssm_active(values):
            # the passable distance (the monitor slows for the rest of S_p); a start inside
            # it but outside C may leave when it moves away (the retreat rule)
            return live_constraint(robot, caps, opts, self._ports.ssm_options(values),
                                   self._limits(robot), arrival=False, speedup=speedup)
        return LiveConstraint(robot, caps, opts)

    def _count_ms(self, key: str, ms: float) -> None:
        with self._lock:
            m = self._stats['monitor']
            m[f'last_{key}_ms'] = round(ms, 3)
            m[f'max_{key}_ms'] = round(max(m[f'max_{key}_ms'], ms), 3)
            self._ports.mark_dirty()

    def _count(self, key: str) -> None:
        with self._lock:
            self._stats['monitor'][key] += 1
            self._ports.mark_dirty()

    def _execute(self, goal: PlanGoal, result: PlanResult, robot: RobotModel,
                 values: Mapping[str, Any], sent: TimedTrajectory | None = None,
                 committed: float = 0.0) -> None:
        """
        Watch the sent trajectory until the arm reaches the goal: stop, replan, resume.

        ``sent``: the trajectory sent (default the plan's; a preempting goal's continuation
        of the stop), ``committed`` s of it the brake already under way.

        Runs in the goal worker, woken by every skeleton frame and joint state; the decisions are
        :class:`~hacoll_ros.core.execution.execution_supervisor.ExecutionSupervisor`'s (this only
        hands it the clock, the joint state aged by its stamp, the live bodies, the planner and the
        controller topic). Final status: ``succeeded`` when the joint state is within
        ``goal_tolerance`` of the goal at the end of the motion (or at rest there after a stop);
        ``failed`` (``execution_timeout``) when it is not ``execution_timeout`` s after the planned
        end, or (``not_followed``) when the arm does not follow the trajectory sent; ``canceled``
        on cancel or preemption (a stop is sent first unless the arm is at the goal).
        """
        opts = self._ports.monitor_options(values)
        limits = self._limits(robot)
        goal_q = np.asarray(result.goal, dtype=float)
        seed = int(values['seed'])

        def plan(q_start, q_goal, constraint, budget):
            # a replan gets ``budget`` s (replan_budget), a resume the planning timeout
            clock = time.perf_counter if budget is not None else time.monotonic
            deadline = clock() + (budget if budget is not None
                                  else float(values['planning_timeout']))
            with self._lock:
                inputs = self._ports.inputs()
            return inputs.planner.plan(
                q_start, q_goal, method=values['mode'], cost_map=inputs.costmap,
                rng=np.random.default_rng(seed if seed >= 0 else None),
                cancel=lambda: goal.cancel.is_set() or clock() > deadline,
                constraint=constraint, human_distance=self._ports.human_distance())

        def log(level: str, message: str) -> None:
            if level == 'info':
                self._ports.logger.info(f'goal {goal.goal_id}: {message}',
                                        throttle_duration_sec=2.0)
            else:
                self._ports.logger.error(message)

        planner = self._ports.inputs().planner
        sup = ExecutionSupervisor(
            result.trajectory if sent is None else sent, goal_q, robot, limits, opts,
            float(values['execution_timeout']),
            clock=time.monotonic, stamp_ns=self._ports.now_ns,
            plan=plan, send=lambda traj, stamp_ns: self._ports.send(traj, robot, values,
                                                                    stamp_ns),
            capsules=self._ports.capsules, trajectory_valid=planner.trajectory_valid,
            event=lambda *args: self._ports.event(goal, *args), count=self._count,
            count_ms=self._count_ms, log=log,
            separation_distance=float(values['separation_distance']),
            ssm=self._ports.ssm_options(values), tracking=self._ports.tracking_unknown)
        if committed > 0.0:     # the checks look at the motion after the brake under way
            sup.switch(sup.traj, False, committed)
        goal.execution = sup.execution
        try:
            self._supervise(goal, result, sup)
        finally:                # what the controller runs now (a stop after a cancel)
            with self._lock:
                self.motion = Motion(sup.traj, sup.sent, sup.held)

    def _supervise(self, goal: PlanGoal, result: PlanResult, sup: ExecutionSupervisor
                   ) -> None:
        """Step ``sup`` on every wake-up until the goal has its final status."""
        while True:
            self.wake.wait(0.05)
            self.wake.clear()
            with self._lock:
                js, js_ns = self.joint_state, self.joint_state_ns
            if goal.cancel.is_set():
                sup.cancel(None if js is None else js[0])
                self._finish(goal, CANCELED, goal.cancel_reason, result, executed=True)
                return
            q = js_time = None
            if js is not None:
                q, js_time = js
                # the state's age from its stamp (DDS and the executor's queue delay it)
                age = (self._ports.now_ns() - js_ns) * 1e-9 if js_ns else -1.0
                if 0.0 <= age <= 1.0:
                    js_time = time.monotonic() - age
            with self._lock:
                version, trigger = self._ports.live_version()
            outcome = sup.step(q, js_time, version, trigger)
            self._speed_stats(sup)
            least = sup.execution['min_separation']
            if least is not None:
                with self._lock:
                    m_all = self._stats['monitor']['min_separation']
                    if m_all is None or least < m_all:
                        self._stats['monitor']['min_separation'] = least
                        self._ports.mark_dirty()
            if outcome is not None:
                if outcome.state == ARRIVED:
                    self._finish(goal, SUCCEEDED, '', result, executed=True)
                else:
                    self._finish(goal, FAILED, outcome.reason, result,
                                 failure=outcome.failure, executed=True)
                return
