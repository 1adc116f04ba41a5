"""
The goals of ``stomp_planner``: requests in, ``~/status`` and ``~/feedback`` bodies out.

A goal comes as a ``sensor_msgs/JointState`` (``~/goal_joints``: the model's joints by name),
a ``geometry_msgs/PoseStamped`` (``~/goal_pose``, in the workspace frame: no TF lookup) or a
``nav_msgs/srv/GetPlan`` call (``~/plan``: goal pose, optional start pose; the answer waits
until the trajectory is sent or the goal is final, at most ``planning_timeout`` + 10 s).
:class:`GoalIntake` makes the :class:`~hacoll_ros.core.execution.goal_run.PlanGoal` (a fresh
id, the request's header echoed), refuses an unusable one at once (the reason on ``~/status``,
the running goal untouched) and submits the others to the
:class:`~hacoll_ros.core.execution.goal_manager.GoalManager` (preempting the running goal).
:func:`status_body` and :func:`event_body` are the JSON of the final / accepted statuses and of
the non-final execution events; :func:`feedback_body` the STOMP progress.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
import numpy as np
from sensor_msgs.msg import JointState

from hacoll_ros.core.execution.goal_manager import FAILED, Goal, GoalManager, SUCCEEDED
from hacoll_ros.core.execution.goal_run import PlanGoal
from hacoll_ros.core.planning.planner import PlanResult
from hacoll_ros.ros.conversions import MessageError
from hacoll_ros.ros.trajectory_conversions import (checked_stamp_ns, joint_state_vector,
                                                   pose_to_matrix)


def finite_or_none(value: Any) -> float | None:
    """Return ``value`` as a float for JSON, None when it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


class GoalIntake:
    """Requests -> checked :class:`PlanGoal` s, submitted to the goal manager."""

    def __init__(self, goals: GoalManager, *, joint_names: Callable[[], tuple | None],
                 frame: Callable[[], str], topic: Callable[[str], str],
                 planning_timeout: Callable[[], float]) -> None:
        self._goals = goals
        self._joint_names = joint_names     # the robot model's, None before one is loaded
        self._frame = frame                 # the workspace frame
        self._topic = topic                 # resolved input topic of a parameter
        self._planning_timeout = planning_timeout

    def new_goal(self, source: str, header) -> PlanGoal:
        """Make a goal with a fresh id that echoes the request's header (stamp, frame)."""
        return self._goals.new_goal(source, (header.stamp.sec, header.stamp.nanosec),
                                    header.frame_id, goal_type=PlanGoal)

    def _reject(self, goal: PlanGoal, reason: str) -> None:
        """Fail an unusable goal at once; the running goal is not touched."""
        self._goals.reject(goal, reason)

    def _submit(self, goal: PlanGoal) -> None:
        """Queue ``goal``, preempting the running and any pending goal."""
        self._goals.submit(goal)

    def on_goal_joints(self, msg: JointState) -> None:
        """Take a ``~/goal_joints`` goal."""
        goal = self.new_goal('goal_joints', msg.header)
        names = self._joint_names()
        if names is None:
            self._reject(goal, 'no robot model yet (waiting for '
                         f'{self._topic("robot_description_topic")})')
            return
        unknown = [n for n in msg.name if n not in names]
        if unknown:
            self._reject(goal, f'unknown joint names {unknown}; the arm has {list(names)}')
            return
        try:
            checked_stamp_ns(msg.header.stamp, 'goal joints header.stamp')
            goal.goal_q = joint_state_vector(msg, names)
        except MessageError as exc:
            self._reject(goal, f'goal joints: {exc}')
            return
        self._submit(goal)

    def pose_goal(self, msg: PoseStamped, what: str) -> np.ndarray:
        """4x4 pose of a PoseStamped in the workspace frame (MessageError)."""
        frame = self._frame()
        if msg.header.frame_id != frame:
            raise MessageError(f'{what} frame {msg.header.frame_id!r} is not the workspace '
                               f'frame {frame!r} (no TF lookup here)')
        checked_stamp_ns(msg.header.stamp, f'{what} header.stamp')
        try:
            return pose_to_matrix(msg.pose)
        except MessageError as exc:
            raise MessageError(f'{what}: {exc}') from None

    def on_goal_pose(self, msg: PoseStamped) -> None:
        """Take a ``~/goal_pose`` goal."""
        goal = self.new_goal('goal_pose', msg.header)
        try:
            goal.goal_pose = self.pose_goal(msg, 'goal pose')
        except MessageError as exc:
            self._reject(goal, str(exc))
            return
        self._submit(goal)

    @staticmethod
    def empty_start(msg: PoseStamped) -> bool:
        """Return True for a ``~/plan`` start that asks for the current joint state."""
        o = msg.pose.orientation
        return msg.header.frame_id == '' or (o.x == 0 and o.y == 0 and o.z == 0 and o.w == 0)

    def on_plan(self, request: GetPlan.Request, response: GetPlan.Response
                ) -> GetPlan.Response:
        """
        Answer ``~/plan``: the end-effector path, else (failed, canceled) an empty one.

        It answers when the trajectory is sent (executed: a monitored goal's final status
        follows when the arm is there), when a plan that is not executed is made (its topics
        and final status follow within milliseconds), or when the goal is final.
        """
        goal = self.new_goal('plan', request.goal.header)
        response.plan = Path()
        response.plan.header.frame_id = self._frame()
        try:
            goal.goal_pose = self.pose_goal(request.goal, 'plan goal')
            goal.start_pose = None if self.empty_start(request.start) else \
                self.pose_goal(request.start, 'plan start')
        except MessageError as exc:
            self._reject(goal, str(exc))
            return response
        self._submit(goal)
        wait = float(self._planning_timeout()) + 10.0
        deadline = time.monotonic() + wait
        # woken when the trajectory is sent or the goal is final (waiting on done alone saw
        # a sent trajectory only at the next 50 ms tick)
        while not goal.answered.wait(0.05):
            if time.monotonic() > deadline:
                goal.request_cancel('the ~/plan call waited too long')
                goal.done.wait(10.0)
                break
        # a monitored execution answers when the trajectory is sent (the final status follows
        # on ~/status when the arm is there), a plan not executed when it is made (its final
        # status a moment later); a failed or canceled goal has no plan
        if goal.path is not None and (goal.state == SUCCEEDED or not goal.done.is_set()):
            response.plan = goal.path
        return response


def status_body(goal: Goal, state: str, reason: str, mode: str,
                result: PlanResult | None = None, failure: str = '',
                executed: bool = False) -> dict:
    """Return the ``~/status`` JSON of an accepted or final status (``mode``: the node's)."""
    body = {'goal_id': goal.goal_id, 'source': goal.source, 'state': state,
            'reason': reason, 'failure': failure if state == FAILED else '',
            'goal_stamp': {'sec': goal.stamp[0], 'nanosec': goal.stamp[1]},
            'goal_frame': goal.frame,
            'method': result.method if result is not None else mode,
            'executed': executed}
    for key in ('trajcost', 'trajlen', 'exec_time', 'plan_time'):
        body[key] = finite_or_none(getattr(result, key)) if result is not None else None
    # STOMP iterations of the winning start, and the limits the plan ran with
    body['iterations'] = int(result.iterations) if result is not None else None
    body.update(getattr(goal, 'stomp_limits', None)
                or {'max_iterations': None, 'min_iterations': None,
                    'convergence_tol': None})
    body['map'] = getattr(goal, 'map_version', None)     # the cost map the plan used
    execution = getattr(goal, 'execution', None)
    if execution:           # monitored execution: replans, pauses, least separation
        body.update(execution)
        body['separation'] = execution['min_separation']
    return body


def event_body(goal: PlanGoal, state: str, reason: str, mode: str, separation: float,
               margin: float, trigger: dict | None = None) -> dict:
    """
    Return the ``~/status`` JSON of a non-final execution event of ``goal``.

    ``separation`` (m): the predicted least clearance that triggered a replan or pause,
    the current one for a resume; ``margin`` (m): that minus the protective distance;
    ``trigger_stamp``: header.stamp of the skeleton frame that showed it.
    """
    return {'goal_id': goal.goal_id, 'source': goal.source, 'state': state,
            'reason': reason, 'failure': '',
            'goal_stamp': {'sec': goal.stamp[0], 'nanosec': goal.stamp[1]},
            'goal_frame': goal.frame, 'method': mode,
            'executed': goal.execution is not None, **(goal.execution or {}),
            'separation': finite_or_none(separation), 'margin': finite_or_none(margin),
            'trigger_stamp': trigger}


def feedback_body(goal: Goal, iteration: int, cost: float) -> dict:
    """Return the ``~/feedback`` JSON of one STOMP iteration of ``goal``."""
    return {'goal_id': goal.goal_id, 'iteration': int(iteration),
            'cost': finite_or_none(cost)}
