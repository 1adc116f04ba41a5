"""
stomp_planner: human-aware STOMP (or the RRT baseline) for a serial arm, action-style.

Wraps :class:`hacoll_ros.core.planning.planner.Planner` (Zhao & Pan, Section II-C) for one request
at a time; ``docs/planner_interface.md`` has the full interface with examples.

Subscribes
    ``human/costmap_grid`` (remap it; deprecated: ``costmap_topic``): the compact, self-describing
    ``sensor_msgs/PointCloud2`` of ``costmap_publisher`` (format ``hacoll_grid=1``: FLOAT32 cost
    per voxel, grid geometry in the message, :mod:`hacoll_ros.ros.costmap_msg`), LATCHED_QOS; the
    old dense x, y, z, cost cloud (``human/costmap``, published with ``costmap_publisher``'s
    ``dense_costmap`` true) is read too when this input is remapped there. Decoded with
    :func:`hacoll_ros.ros.costmap_msg.decode_costmap` with ``expected`` = the scene grid: a cloud
    in another frame (``wrong_frame``), of another shape, origin or resolution (``wrong_grid``) or
    a malformed one (``malformed``) is rejected (throttled warning naming expected vs got, counted
    by reason) and the last good map kept. Good maps replaced by a newer one before any plan used
    them are counted (``replaced_unused``). Each accepted map is prepared at once on the node's
    prepare thread (:meth:`Planner.prepare`, ``costmaps.prepared``), not in the next goal; the
    planner is warmed at configure (:meth:`Planner.warm_up`, ``warm_up_ms``). A map whose
    ``history`` (the sum of the counts H it was built from,
    :func:`hacoll_ros.ros.costmap_msg.grid_history`) is below ``min_history`` is not planned on
    (failure ``no_history``, ``costmaps.without_history``). ``joint_states`` (remap it; deprecated:
    ``joint_states_topic``): ``sensor_msgs/JointState``, the arm model's joints by name (six for a
    UR, seven ``panda_joint1..7`` for the Panda; with ``tf_prefix``, any order, extra joints such
    as fingers ignored); messages with a missing or non-finite arm joint are rejected and counted.
    ``robot_description`` (``std_msgs/String``, transient local; relative like the UR driver's and
    robot_state_publisher's; deprecated: ``robot_description_topic``) when ``robot_model`` is
    ``topic``. ``human/skeleton`` (``sensor_msgs/PointCloud2`` of ``skeleton_ingest``, SENSOR_QOS):
    the live bodies (:mod:`hacoll_ros.core.maps.layers.live_human`); a frame in another frame than
    the workspace's (``wrong_frame``), with ``nanosec >= 1e9`` (``invalid_stamp``), malformed, or
    stamped not now by the node clock (``too_old``: before ``max_skeleton_age``, ``future_stamp``:
    after ``max_future_stamp``, ``zero_stamp``) is refused and counted (``skeletons.rejected_by``),
    the live bodies kept. No accepted frame (not even an empty one) for ``staleness_timeout`` s:
    the tracker is silent, who is there is unknown (``skeletons.tracking``;
    :meth:`StompPlannerNode._tracking_unknown`); a new monitored goal then waits ``tracking_wait``
    s for frames and fails ``tracking_lost`` without them. ``human/occupancy``
    (``occupancy_mapper``'s sparse H cloud, LATCHED_QOS): with ``map_timing`` the signed distance
    of H > 0 (the cost layers' EDT) bounds the timing's speed near the person's usual region
    (:mod:`hacoll_ros.core.planning.map_timing`); a bad cloud is refused with a throttled warning
    and the last map kept; without one the plans are timed without the bound (warning).

Live bodies and execution monitoring (README, *Live separation monitoring*)
    Protective distance d_p = ``separation_distance`` + v_h * (``prediction_horizon`` +
    ``lead_time`` + the longest brake) per body (v_h its measured speed). With ``live_constraint``
    the live bodies are a hard constraint and a cost of every plan (failures ``goal_in_live_body``,
    ``start_in_live_body``). With ``execute`` and ``monitor`` a goal stays running while the arm
    executes: every skeleton frame checks the remaining motion (progress matched from
    ``joint_states``); a predicted separation below d_p sends at once a stop that joins the running
    motion ``lead_time`` ahead and brakes within the joint limits, then replans from where it comes
    to rest and continues the stop with the new plan (event ``replanned``), or, without a safe plan
    in the budget, holds (``paused``) and resumes when the way is clear (``resumed``). Replacements
    carry ``header.stamp`` = the clock time of their first point (the running motion's state when
    made). The final status is ``succeeded`` when the arm is at the goal, ``failed``
    ``execution_timeout`` or ``not_followed``, ``failed`` ``separation_violated`` when it got there
    but came within ``separation_distance`` of a live body while moving (the person was not
    protected), or ``canceled`` (after a stop). The decisions are
    :class:`hacoll_ros.core.execution.execution_supervisor.ExecutionSupervisor`'s (the closed-loop
    evaluation runs the same); the horizon of d_p is
    :func:`hacoll_ros.core.execution.monitor.protective_horizon`. This node only converts messages.

A new goal while the arm moves (with ``execute``; :mod:`hacoll_ros.core.execution.preemption`)
    The running goal is preempted (``canceled``; a monitored one sends its stop) and the new
    goal is planned from where that stop comes to rest, not from the moving joint state; the
    motion of an unmonitored goal (already ``succeeded``) gets its stop when the new goal
    arrives (``monitor.preemption_stops``). The plan is sent as the stop's continuation (the
    rest of the brake, then the plan, stamped with the clock time of its first point) or,
    once the stop is over, alone (stamp 0); a blend that does not fit the limits, is not safe
    or that the JTC check refuses waits for the rest (``monitor.preemption_waits``). Then it
    is monitored as usual. A new goal that cannot be planned fails with the reason plus
    ``(the arm stays stopped where the preempted motion's stop comes to rest)``; one whose
    stop cannot be made fails ``not_stopped``. ``monitor.preemptions`` counts the goals
    planned from a stop. At rest nothing changes.

Publishes
    ``~/status`` (``std_msgs/String`` JSON, GOAL_QOS): ``goal_id``, ``source``, ``state``
    (accepted, succeeded, failed, canceled; while a monitored goal executes also the
    non-final events replanned, paused, resumed with ``separation`` and ``margin``, m, and
    ``trigger_stamp``; a monitored final status has ``separation``, the least measured
    clearance, ``replans`` and ``pauses``), ``reason``, ``failure`` (code), ``goal_stamp``
    ({sec, nanosec}) and ``goal_frame`` (the request's header echoed: a ``~/plan`` caller
    finds its own status by ``source`` 'plan' and its ``goal.header.stamp``), ``method``,
    ``trajcost``, ``trajlen``, ``exec_time``, ``plan_time``, ``executed``, ``iterations``
    (STOMP iterations of the winning start) and the STOMP limits the plan ran with
    (``max_iterations``, ``min_iterations``, ``convergence_tol``), ``map`` (the cost map the
    plan used: ``received``, ``stamp``, ``mode``, ``layers``, ``history``, ``occupied``; null
    for rrt). Every goal gets
    exactly one final status; on SIGINT/SIGTERM the running goal ends ``canceled`` (reason
    ``node shutting down (SIGTERM)``) and the node waits for that status to be acknowledged.
    ``~/feedback`` (``std_msgs/String`` JSON): ``goal_id``, ``iteration``, ``cost``.
    ``~/trajectory`` (``trajectory_msgs/JointTrajectory``, LATCHED_QOS) and, with ``execute``,
    the UR driver's ``scaled_joint_trajectory_controller/joint_trajectory`` (reliable, depth
    10; remap it for another controller; deprecated: ``controller_topic``).
    ``~/ee_path`` (``nav_msgs/Path``, LATCHED_QOS): the end-effector path.
    ``~/stats`` (``std_msgs/String`` JSON, LATCHED_QOS): counters (``goals.failed_by``: failed
    goals per failure code; ``skeletons``: received, accepted, rejected_by, bodies,
    dropped_stale; ``monitor``: executions, checks, last/max_check_ms, intrusions, replans,
    replan_failures, last/max_replan_ms, stops, resumes, resume_attempts, reached,
    execution_timeouts, not_followed, separation_violations, canceled_stops,
    live_constraint_plans, min_separation, preemptions, preemption_stops, preemption_waits).
    ``skeletons`` also holds tracking (ok, silent, never), since_frame_s and silences.
    ``/diagnostics``: ``diagnostic_msgs/DiagnosticArray``, every ``diagnostics_period`` s, one
    status (OK / WARN / ERROR with the reasons, these counters as key-values plus ``mode``,
    ``costmap_topic``, ``monitoring`` (execute and monitor) and ``lifecycle_state``; the OK
    message names the state when the node is not active); the level rules are
    :data:`hacoll_ros.ros.diagnostics.STOMP_PLANNER_RULES`.
    It is made at construction, so it reports in every lifecycle state.

Lifecycle (``rclpy.lifecycle``, :class:`hacoll_ros.ros.lifecycle.ManagedNode`): configure
loads the scene and the robot model and creates the topics and services (before it, no
``~/plan`` exists); activate accepts goals (and enables ``~/trajectory``, ``~/ee_path``,
``~/feedback`` and the controller topic, lifecycle publishers); deactivate cancels the running
and any queued goal (final status ``canceled``, reason ``stomp_planner deactivated
(lifecycle)``) and waits for its status; while not active a goal is accepted, then fails with
failure ``inactive``; cleanup destroys the topics and services. With ``autostart`` (default
true) the node configures and activates itself at start (a bad scene file: exit 1); with
``autostart:=false`` it waits in ``unconfigured`` for ``~/change_state`` (``bringup``).
The goal bookkeeping (ids, queue, preemption, cancel, one final status per goal) is
:class:`hacoll_ros.core.execution.goal_manager.GoalManager`; this node only translates.

STOMP limits: ``max_iterations`` 0, ``min_iterations`` -1 and ``convergence_tol`` -1 (the
defaults) take the planner config's ``stomp`` values (``planner_config``; '' = the built-in
defaults, which are ``config/planner.yaml``'s, as ``hacoll plan`` uses); any other value
overrides them (:func:`planner_options`).

Every JointTrajectory passes :func:`hacoll_ros.ros.trajectory_conversions.check_jtc_trajectory`
before it is published, with the model's limits (positions and velocities from the URDF,
accelerations from the model's config) lowered to ``max_velocity`` / ``max_acceleration``; one
that would not pass fails the goal with the problems as reason. The joint count, names and
limits all come from the robot model (``robot_model``, default the scene's; UR is the default).
"""

from __future__ import annotations

import collections
import copy
import dataclasses
from dataclasses import dataclass
import json
import math
import signal
import threading
import time
from typing import Any, Mapping

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
import numpy as np
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.executors import MultiThreadedExecutor
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from hacoll_ros.core.errors import ConfigError, HacollError
from hacoll_ros.core.execution.goal_manager import ACCEPTED, CANCELED, FAILED, Goal, GoalManager, \
    SUCCEEDED
from hacoll_ros.core.execution.execution_supervisor import (COUNTERS as SUPERVISOR_COUNTERS,
                                                            ExecutionSupervisor,
                                                            SUCCEEDED as ARRIVED,
                                                            TIMINGS as SUPERVISOR_TIMINGS)
from hacoll_ros.core.maps.layers.live_human import BodyCapsules, LiveHumanOptions, LiveHumans
from hacoll_ros.core.planning.map_timing import HumanDistance
from hacoll_ros.core.execution.monitor import LiveConstraint, MonitorOptions, protective_horizon
from hacoll_ros.core.execution.ssm import SsmOptions
from hacoll_ros.core.planning.planner import Planner, PlannerOptions, PlanResult
from hacoll_ros.core.execution.preemption import (continuation, Motion, preemption_stop,
                                                  PreemptionStop)
from hacoll_ros.core.robot.robot_model import pose_matrix, RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.timing import TimedTrajectory
from hacoll_ros.ros.conversions import (checked_skeleton_frame, cloud_to_occupancy,
                                        GridMismatchError, MessageError, SKELETON_REJECTIONS,
                                        SkeletonRejected, stamp_to_ns)
from hacoll_ros.ros.costmap_msg import (decode_costmap, grid_description, grid_history,
                                        is_grid_cloud)
from hacoll_ros.ros.diagnostics import NodeDiagnostics, STOMP_PLANNER_RULES
from hacoll_ros.ros.lifecycle import ManagedNode, SUCCESS
from hacoll_ros.ros.names import (COSTMAP_GRID, deprecated_topic_description,
                                  deprecated_topic_parameter, JOINT_STATES, OCCUPANCY,
                                  ROBOT_DESCRIPTION, SKELETON, UR_CONTROLLER)
from hacoll_ros.ros.node_main import run_node
from hacoll_ros.ros.params import (in_range, LIVE_BODY_PARAMS, non_negative, one_of,
                                   ParameterTable, ParamSpec, positive)
from hacoll_ros.ros.qos import COMMAND_QOS, GOAL_QOS, LATCHED_QOS, SENSOR_QOS
from hacoll_ros.ros.trajectory_conversions import (check_jtc_trajectory, checked_stamp_ns,
                                                   ee_path_msg, joint_state_vector,
                                                   joint_trajectory_msg, pose_to_matrix)

NODE_NAME = 'stomp_planner'
MODES = ('occ', 'occ_sdf', 'rrt')
BUILTIN_MODELS = ('ur5e', 'ur3', 'ur5', 'ur10')
UR_TOPIC = UR_CONTROLLER
#: Reason of a goal refused while the node is not active (failure ``inactive``).
INACTIVE_REASON = ('stomp_planner is not active (lifecycle): goals are accepted only after '
                   'configure and activate through ~/change_state')
#: Reason of the goals canceled by the deactivate transition.
DEACTIVATED_REASON = 'stomp_planner deactivated (lifecycle)'
#: Execution events on ~/status (not final: the goal's final status follows them).
REPLANNED, PAUSED, RESUMED = 'replanned', 'paused', 'resumed'


def _integer(lo: int):
    def check(value: Any) -> str | None:
        ok = isinstance(value, int) and not isinstance(value, bool) and value >= lo
        return None if ok else f'must be an integer >= {lo}'
    return check


def _any_integer(value: Any) -> str | None:
    return None if isinstance(value, int) and not isinstance(value, bool) \
        else 'must be an integer'


#: ``max_iterations`` default: the planner config's ``stomp.max_iterations``.
FROM_CONFIG_ITERATIONS = 0
#: ``min_iterations`` / ``convergence_tol`` default: the planner config's value.
FROM_CONFIG = -1


def _tolerance(value: Any) -> str | None:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value == FROM_CONFIG:
        return None
    return None if non_negative(value) is None else \
        'must be a finite number >= 0 (or -1: the planner config\'s)'


def _robot_model(value: Any) -> str | None:
    return None if isinstance(value, str) else 'must be a string'


STATIC_PARAMS = (
    ParamSpec('scene_file', '', "scene YAML (grid frame, obstacles, robot base pose); '' = "
              'bundled config/scene.yaml', read_only=True),
    ParamSpec('robot_model', '', "ur5e | ur3 | ur5 | ur10 | panda | path to a URDF | topic "
              "(wait for robot_description); '' = the scene's robot.model",
              check=_robot_model, read_only=True),
    ParamSpec('planner_config', '', "YAML of PlannerOptions (config/planner.yaml layout) for "
              "the options not exposed here; '' = built-in defaults", read_only=True),
    ParamSpec('robot_description_topic', '',
              deprecated_topic_description(ROBOT_DESCRIPTION), read_only=True),
    ParamSpec('costmap_topic', '', deprecated_topic_description(COSTMAP_GRID),
              read_only=True),
    ParamSpec('joint_states_topic', '', deprecated_topic_description(JOINT_STATES),
              read_only=True),
    ParamSpec('controller_topic', '', deprecated_topic_description(UR_TOPIC),
              read_only=True),
)


def _config_or(low: float, strict: bool):
    """Check a weight: -1 (from the planner config) or a finite number >= / > ``low``."""
    def check(value: Any) -> str | None:
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            return 'must be a finite number'
        if value == FROM_CONFIG or (value > low if strict else value >= low):
            return None
        return f'must be {">" if strict else ">="} {low:g} or -1 (the planner config\'s)'
    return check


DYNAMIC_PARAMS = (
    ParamSpec('mode', 'occ_sdf', 'occ | occ_sdf: STOMP in the received cost map (eq. 6 or 7, '
              'as costmap_publisher computes it); rrt: the OMPL RRTConnect baseline',
              check=one_of(*MODES), constraints=' | '.join(MODES)),
    ParamSpec('seed', 0, 'seed of the numpy Generator of every request (STOMP noise, IK '
              'restarts; OMPL is seeded once per process from it); < 0 = fresh entropy',
              check=_any_integer),
    ParamSpec('execute', False, 'also publish successful trajectories on controller_topic'),
    ParamSpec('stamp_trajectories', False, 'header.stamp = now instead of 0 (0 = start on '
              'arrival at the controller)'),
    ParamSpec('max_velocity', math.pi, 'joint velocity limit, rad/s (UR: pi); the model\'s '
              'per-joint limits are never exceeded (the lower of the two applies)',
              check=lambda v: None if in_range(1e-3, math.pi)(v) is None
              else 'must be in (0, pi] rad/s', constraints='(0, pi]'),
    ParamSpec('max_acceleration', 5.0, 'joint acceleration limit, rad/s^2 (ur_moveit_config: '
              '5.0, "chosen conservatively"); capped per joint by the model\'s', check=positive,
              constraints='> 0'),
    ParamSpec('num_waypoints', 30, 'W, waypoints of STOMP and of the resampled RRT path',
              check=_integer(3), constraints='>= 3'),
    ParamSpec('max_iterations', FROM_CONFIG_ITERATIONS, 'STOMP iteration limit; 0 = the '
              "planner config's stomp.max_iterations (planner_config; '' = the built-in "
              'defaults, those of config/planner.yaml)', check=_integer(0), constraints='>= 0'),
    ParamSpec('min_iterations', FROM_CONFIG, 'STOMP iterations before the convergence test may '
              'stop it (= max_iterations: always run max_iterations); -1 = the planner '
              "config's stomp.min_iterations", check=_integer(-1), constraints='>= -1'),
    ParamSpec('convergence_tol', float(FROM_CONFIG), 'STOMP has converged when the best cost '
              'improves by at most this fraction over its patience window; -1 = the planner '
              "config's stomp.convergence_tol", check=_tolerance, constraints='>= 0 or -1'),
    ParamSpec('rrt_guesses', 2, 'RRTConnect paths used as extra STOMP initial guesses',
              check=_integer(0), constraints='>= 0'),
    # -- a task's cost weights (scene tasks.NAME.cost, issue 16; -1 = the planner config's) --
    ParamSpec('map_weight', -1.0, 'weight of eq. (8) in the STOMP state cost (a task\'s '
              "cost.map_weight); -1 = the planner config's map_weight",
              check=_config_or(0.0, False), constraints='>= 0 or -1'),
    ParamSpec('control_weight', -1.0, 'STOMP control (smoothness) cost weight (a task\'s '
              "cost.control_weight); -1 = the planner config's stomp.control_cost_weight",
              check=_config_or(0.0, True), constraints='> 0 or -1'),
    ParamSpec('map_timing', False, 'human-aware timing from the map: near the region H > 0 of '
              'human/occupancy the arm moves no faster than lets it stop before a person '
              'leaving it reaches it (ISO/TS 15066; v_h, T_r, C and the floor from '
              "planner_config's map_timing section); false: the time-optimal timing"),
    ParamSpec('min_history', 1, 'a cost map whose message says it was built from fewer '
              'occupancy counts than this (history: the sum of H; costmap_publisher\'s '
              'obstacles-only start map has 0) is not planned on: STOMP goals fail no_history; '
              '0 = plan on any map (a map without the description is planned on)',
              check=_integer(0), constraints='>= 0'),
    ParamSpec('planning_timeout', 30.0, 'a request still planning after this many seconds fails',
              check=positive, constraints='> 0'),
    ParamSpec('joint_state_max_age', 1.0, 'the current joint state must be younger than this, '
              's (0 = any age)', check=non_negative, constraints='>= 0'),
    ParamSpec('joint_state_timeout', 5.0, 'a goal that arrives before the first joint state '
              'waits this long, s, for it before failing no_joint_state (0 = fail at once)',
              check=non_negative, constraints='>= 0'),
    ParamSpec('log_throttle', 5.0, 'at most one rejection warning per this many seconds',
              check=positive),
    # -- live human layer and execution monitoring (issue 11) --
    ParamSpec('monitor', True, 'with execute: watch the executing trajectory against the live '
              'bodies of human/skeleton, replan or stop; the goal succeeds when the arm has '
              'reached it (false: it succeeds when the trajectory is sent, as before)'),
    ParamSpec('live_constraint', True, 'at plan time the live bodies are a hard constraint and '
              'a cost (false: the historical cost map alone, the paper\'s methods)'),
    ParamSpec('separation_distance', 0.15, 'C, least robot/body surface gap, m',
              check=non_negative, constraints='>= 0'),
    ParamSpec('prediction_horizon', 0.1, 'd_p = C + v_h * (prediction_horizon + lead_time + '
              'the arm\'s stopping time), s: the tracking and decision delay beyond the '
              'robot\'s reaction (lead_time) and stop, which are added', check=non_negative,
              constraints='>= 0'),
    *LIVE_BODY_PARAMS,
    ParamSpec('lead_time', 0.1, 'a stop joins the running motion this far ahead, s (its brake '
              'starts there)', check=positive, constraints='> 0'),
    ParamSpec('replan_budget', 0.5, 'a replan from where the stop ends longer than this gives '
              'up: the arm stays stopped (paused), s', check=positive, constraints='> 0'),
    ParamSpec('resume_margin', 0.05, 'a stopped arm resumes when its margin beyond the '
              'protective distance is at least this, m', check=non_negative,
              constraints='>= 0'),
    ParamSpec('retreat', False, 'opt-in: a stop that rests inside the protective distance (but '
              'outside C) may replan or resume when the motion moves away, never losing margin '
              'until it is out (false, ISO/TS 15066: the arm stays stopped inside it)'),
    ParamSpec('goal_tolerance', 0.01, 'joint error at which the goal counts as reached, rad',
              check=positive, constraints='> 0'),
    ParamSpec('execution_timeout', 10.0, 'a monitored goal not reached this long after the '
              'planned duration fails (execution_timeout), s', check=positive,
              constraints='> 0'),
    # -- speed and separation monitoring (issue 15) --
    ParamSpec('ssm', True, 'with monitor: speed and separation monitoring (ISO/TS 15066): the '
              'arm slows along its path to keep S_p = v_h (T_r + T_s) + S_r + S_s + C + Z '
              'and stops only when no speed keeps it (false: the stop-only monitor, a stop '
              'whenever the remaining motion comes within d_p)'),
    ParamSpec('position_uncertainty', 0.0, 'Z_d + Z_r of S_p: sensing and robot position '
              'uncertainty, m', check=non_negative, constraints='>= 0'),
    ParamSpec('ssm_buffer', 0.05, 'm the speed caps keep beyond S_p (a person who moves a '
              'little closer does not at once halt the arm)', check=non_negative,
              constraints='>= 0'),
    ParamSpec('ssm_headroom', 0.8, 'share (0, 1] of max_acceleration the nominal timing of a '
              'monitored plan uses (ssm): the rest lets the monitor slow the arm along its '
              'path', check=lambda v: None if in_range(1e-3, 1.0)(v) is None
              else 'must be in (0, 1]', constraints='(0, 1]'),
    ParamSpec('goal_wait', 3.0, 'a goal within the passable distance of a live body (C + Z + '
              'v_h T_r) waits this long for the person to move before it fails '
              'goal_in_live_body, s (0 = fail at once)', check=non_negative,
              constraints='>= 0'),
    ParamSpec('tracking_wait', 2.0, 'a new monitored goal that arrives while the skeleton '
              'tracker is silent waits this long for frames, then fails (tracking_lost), s',
              check=non_negative, constraints='>= 0'),
)


def ssm_active(values: Mapping[str, Any]) -> bool:
    """Return True when executed goals are watched by the speed and separation monitor."""
    return bool(values['execute']) and bool(values['monitor']) and bool(values['ssm'])


def planner_options(base: PlannerOptions, values: Mapping[str, Any]) -> PlannerOptions:
    """
    Return ``base`` with the node's parameters applied (they take precedence; ConfigError).

    With the speed and separation monitor (:func:`ssm_active`) plans are timed with
    ``ssm_headroom`` of ``max_acceleration``. ``max_iterations`` 0, ``min_iterations`` -1 and
    ``convergence_tol`` -1 (the defaults) keep ``base.stomp``'s value (the planner config's:
    ``planner_config``, '' = the built-in defaults, which are config/planner.yaml's).
    """
    explicit = {}
    if int(values['max_iterations']) != FROM_CONFIG_ITERATIONS:
        explicit['max_iterations'] = int(values['max_iterations'])
    if int(values['min_iterations']) != FROM_CONFIG:
        explicit['min_iterations'] = int(values['min_iterations'])
    if float(values['convergence_tol']) != FROM_CONFIG:
        explicit['convergence_tol'] = float(values['convergence_tol'])
    if float(values.get('control_weight', FROM_CONFIG)) != FROM_CONFIG:
        explicit['control_cost_weight'] = float(values['control_weight'])
    stomp = dataclasses.replace(base.stomp, **explicit)
    weights = {} if float(values.get('map_weight', FROM_CONFIG)) == FROM_CONFIG else \
        {'map_weight': float(values['map_weight'])}
    accel = float(values['max_acceleration'])
    if ssm_active(values):      # the monitor slows the arm along its path within the rest
        accel *= float(values['ssm_headroom'])
    timing = dataclasses.replace(base.timing, max_velocity=float(values['max_velocity']),
                                 max_acceleration=accel)
    map_timing = dataclasses.replace(base.map_timing, enabled=values['map_timing'])
    return dataclasses.replace(base, method=values['mode'],
                               num_waypoints=int(values['num_waypoints']),
                               rrt_guesses=int(values['rrt_guesses']), stomp=stomp,
                               timing=timing, map_timing=map_timing, **weights)


@dataclass(eq=False)
class PlanGoal(Goal):
    """One planning request: the goal, its optional start, the planned path for ~/plan."""

    goal_q: np.ndarray | None = None            # (dof,) rad, the model's joints
    goal_pose: np.ndarray | None = None         # (4, 4) in the workspace frame
    start_pose: np.ndarray | None = None        # (4, 4); None = the current joint state
    path: Path | None = None
    execution: dict | None = None               # monitored execution: replans, pauses, ...
    stomp_limits: dict | None = None            # the STOMP limits the plan ran with
    map_version: dict | None = None             # the cost map the plan used (~/status map)
    sent: threading.Event = dataclasses.field(default_factory=threading.Event)  # to the arm


class StompPlannerNode(ManagedNode):
    """Plan arm trajectories in the human cost map; publish them JTC-valid."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._lock = threading.RLock()
        self._base_options = PlannerOptions()
        self._options: PlannerOptions | None = None
        self.params = ParameterTable(self, STATIC_PARAMS + DYNAMIC_PARAMS,
                                     cross_check=self._cross_check, on_change=self._on_change)
        self._scene: Scene | None = None
        self._robot: RobotModel | None = None
        self._planner: Planner | None = None
        self._joint_names: tuple[str, ...] | None = None
        self._costmap = None
        self._costmap_used = False      # has a plan used self._costmap?
        self._costmap_version: dict | None = None   # ~/status 'map' of self._costmap
        # map arrival -> Planner.prepare on its own thread (the executor is not blocked)
        self._prepare_job = None        # (planner, cost map, done event) not yet started
        self._prepare_wake = threading.Event()
        self._prepared = threading.Event()      # set: self._costmap's tables are made
        self._prepared.set()
        self._prepare_stop = False
        threading.Thread(target=self._prepare_worker, name='stomp_planner_prepare',
                         daemon=True).start()
        self._occupancy = None          # (H of human/occupancy, its HumanDistance or None)
        self._joint_state: tuple[np.ndarray, float] | None = None
        self._stats = {
            'joint_states': {'received': 0, 'rejected': 0, 'last_reason': ''},
            'costmaps': {'received': 0, 'accepted': 0, 'rejected': 0,
                         'rejected_by': {'wrong_frame': 0, 'wrong_grid': 0, 'malformed': 0},
                         'used': 0, 'replaced_unused': 0, 'last_reason': '',
                         'last_decode_ms': 0.0, 'shape': None, 'format': None,
                         'map_mode': None, 'layers': None, 'stamp': None, 'history': None,
                         'occupied': None, 'without_history': 0, 'prepared': 0,
                         'last_prepare_ms': 0.0},
            'warm_up_ms': 0.0,
            'robot_descriptions': {'received': 0, 'rejected': 0, 'last_reason': ''},
            'robot': None,
            'skeletons': {'received': 0, 'accepted': 0, 'rejected': 0,
                          'rejected_by': dict.fromkeys(SKELETON_REJECTIONS, 0),
                          'last_reason': '', 'bodies': 0, 'bodies_seen': 0,
                          'dropped_stale': 0, 'tracking': 'never', 'since_frame_s': None,
                          'silences': 0},
            # the supervisor's counters and timings, then the node's own
            'monitor': {**dict.fromkeys(SUPERVISOR_COUNTERS, 0),
                        **{f'{k}_{t}_ms': 0.0 for t in SUPERVISOR_TIMINGS
                           for k in ('last', 'max')},
                        'live_constraint_plans': 0, 'min_separation': None,
                        'preemptions': 0, 'preemption_stops': 0, 'preemption_waits': 0,
                        # speed and separation monitoring: the running goal's fraction,
                        # the least one and the time at reduced speed over every goal
                        'speed_fraction': 1.0, 'least_fraction': 1.0,
                        'reduced_speed_s': 0.0, 'reaction_time_s': 0.0,
                        'skeleton_age_p95_ms': 0.0, 'goal_waits': 0},
        }
        self._skeleton_ages: collections.deque = collections.deque(maxlen=90)
        self._humans = LiveHumans()
        self._skeleton_stamp = None      # header.stamp of the last skeleton frame taken
        self._joint_state_ns = 0         # header.stamp of the last joint state, ns
        self._motion: Motion | None = None   # the trajectory last sent to the controller
        self._joint_state_prev = None    # the joint state before the last (at rest?)
        self._wake = threading.Event()
        self._stats_dirty = True
        self._status_pub = None
        self._goals = GoalManager(self._on_goal_status, active=False,
                                  inactive_reason=INACTIVE_REASON)
        self._goals.start(self._run, name='stomp_planner_worker')
        self._resolved: dict[str, str] = {}
        # Made before start(): not released on cleanup, reports in every lifecycle state.
        self._diagnostics = NodeDiagnostics(
            self, self.params, 'planner', self.lifecycle_counters(self._diagnostic_counters),
            STOMP_PLANNER_RULES, callback_group=MutuallyExclusiveCallbackGroup(),
            ok_message=self.lifecycle_message(
                lambda c: f'ready ({c["mode"]}): {c["goals"][SUCCEEDED]} goals '
                          f'succeeded, {c["goals"][FAILED]} failed'))
        self.start()

    # -- lifecycle -----------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the scene and the robot model; create the topics and services."""
        return self.transition('configure', self._configure, undo=self._release)

    def _configure(self) -> None:
        self.mark_entities()
        self._scene = Scene.load(self.params['scene_file'] or None)
        if self.params['planner_config']:
            self._base_options = PlannerOptions.load(self.params['planner_config'])
        if 'tf_prefix' not in self.params:  # declared once (the default comes from the scene)
            self.params.declare((ParamSpec(
                'tf_prefix', self._scene.robot_tf_prefix,
                "prefix of the joint names (as the driver's tf_prefix); default from the "
                'scene', read_only=True),))
        self._options = planner_options(self._base_options, self.params.values)
        self._humans.options = self._live_options(self.params.values)
        self._tf_prefix = self.params['tf_prefix']
        self._frame = self._scene.frame
        self._base_pose = pose_matrix(self._scene.robot_base_xyz, self._scene.robot_base_rpy)

        spec = self.params['robot_model'] or self._scene.robot_model
        if spec != 'topic':
            self._set_robot(self._build_robot(spec))
        self._spec = spec

        sensors = MutuallyExclusiveCallbackGroup()
        maps = MutuallyExclusiveCallbackGroup()
        goals = MutuallyExclusiveCallbackGroup()
        blocking = ReentrantCallbackGroup()
        self._status_pub = self.create_publisher(String, '~/status', GOAL_QOS)
        self._feedback_pub = self.create_lifecycle_publisher(String, '~/feedback', COMMAND_QOS)
        self._traj_pub = self.create_lifecycle_publisher(JointTrajectory, '~/trajectory',
                                                         LATCHED_QOS)
        self._topics = {param: deprecated_topic_parameter(self, self.params, param, name)
                        for param, name in (('robot_description_topic', ROBOT_DESCRIPTION),
                                            ('costmap_topic', COSTMAP_GRID),
                                            ('joint_states_topic', JOINT_STATES),
                                            ('controller_topic', UR_TOPIC))}
        self._resolved = {p: self.resolve_topic_name(t) for p, t in self._topics.items()}
        self._controller_pub = self.create_lifecycle_publisher(
            JointTrajectory, self._topics['controller_topic'], COMMAND_QOS)
        self._path_pub = self.create_lifecycle_publisher(Path, '~/ee_path', LATCHED_QOS)
        self._stats_pub = self.create_publisher(String, '~/stats', LATCHED_QOS)
        self.create_subscription(JointState, self._topics['joint_states_topic'],
                                 self._on_joint_state, SENSOR_QOS, callback_group=sensors)
        self.create_subscription(PointCloud2, self._topics['costmap_topic'], self._on_costmap,
                                 LATCHED_QOS, callback_group=maps)
        self._resolved['skeleton_topic'] = self.resolve_topic_name(SKELETON)
        self.create_subscription(PointCloud2, OCCUPANCY, self._on_occupancy, LATCHED_QOS,
                                 callback_group=maps)
        self.create_subscription(PointCloud2, SKELETON, self._on_skeleton, SENSOR_QOS,
                                 callback_group=MutuallyExclusiveCallbackGroup())
        if spec == 'topic':
            self.create_subscription(String, self._topics['robot_description_topic'],
                                     self._on_robot_description, LATCHED_QOS,
                                     callback_group=maps)
        self.create_subscription(JointState, '~/goal_joints', self._on_goal_joints,
                                 GOAL_QOS, callback_group=goals)
        self.create_subscription(PoseStamped, '~/goal_pose', self._on_goal_pose, GOAL_QOS,
                                 callback_group=goals)
        self.create_service(Trigger, '~/cancel', self._on_cancel, callback_group=goals)
        self.create_service(GetPlan, '~/plan', self._on_plan, callback_group=blocking)
        self.create_timer(0.5, self._publish_stats, callback_group=goals)
        self._publish_stats()

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Accept goals (and enable the trajectory, path and feedback publishers)."""
        result = super().on_activate(state)
        self._goals.activate()
        self.get_logger().info(
            f'planner ready: robot {self._spec!r} (tf_prefix {self._tf_prefix!r}), mode '
            f'{self.params["mode"]}, frame {self._frame!r}, {len(self._scene.obstacles)} '
            f'obstacles, execute={self.params["execute"]} -> {self._controller_pub.topic_name}')
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Cancel the running and any queued goal (final status canceled); refuse new ones."""
        ids = self._goals.deactivate(DEACTIVATED_REASON, wait=15.0,
                                     refuse_reason=INACTIVE_REASON)
        self.get_logger().info('deactivated' + (f': canceled goal(s) {ids}' if ids else ''))
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Destroy the topics and services; drop the scene, robot model and inputs."""
        self._release()
        return SUCCESS

    def _release(self) -> None:
        self.release_entities()
        with self._lock:
            self._status_pub = None
            self._robot = self._planner = self._joint_names = None
            self._costmap, self._costmap_used, self._joint_state = None, False, None
            self._costmap_version = None
            self._claim_prepare(None)
            self._occupancy = None
            self._motion = self._joint_state_prev = None
            self._humans.clear()
            self._stats['robot'] = None     # /diagnostics: no robot model (WARN) until configured
            self._stats_dirty = True

    # -- parameters ----------------------------------------------------------------------
    def _cross_check(self, values: Mapping[str, Any]) -> str | None:
        if any(spec.name not in values for spec in DYNAMIC_PARAMS):
            return None  # the static rows are declared first
        try:
            planner_options(self._base_options, values)
            self._live_options(values)
            self._monitor_options(values)
            self._ssm_options(values)
        except (HacollError, TypeError, ValueError) as exc:
            return str(exc)
        return None

    def _on_change(self, changed: set) -> None:
        options = planner_options(self._base_options, self.params.values)
        with self._lock:
            self._humans.options = self._live_options(self.params.values)
            if options != self._options:
                self._options = options
                if self._robot is not None:
                    self._planner = Planner(self._robot, self._scene.obstacles, options)
                    self._humans.options = self._live_options(self.params.values)
                    self._schedule_prepare()     # the new planner's tables for the map
        self.get_logger().info(f'parameters changed: {sorted(changed)}')

    # -- robot ---------------------------------------------------------------------------
    def _robot_kwargs(self) -> dict:
        """tf_prefix, base pose and the scene's robot.link_radii / robot.acceleration tables."""
        kwargs = {'tf_prefix': self._tf_prefix, 'base_pose': self._base_pose}
        if self._scene.robot_link_radii is not None:
            kwargs['link_radii'] = self._scene.robot_link_radii
        if self._scene.robot_acceleration is not None:
            kwargs['acceleration'] = self._scene.robot_acceleration
        return kwargs

    def _build_robot(self, spec: str) -> RobotModel:
        return RobotModel.from_spec(spec, **self._robot_kwargs())

    def _set_robot(self, robot: RobotModel) -> None:
        planner = Planner(robot, self._scene.obstacles, self._options)
        # imports and first-use costs now, not in the first goal (Planner.warm_up), and the
        # messages of an answer (trajectory, its JTC check, the end-effector path)
        t0 = time.perf_counter()
        try:
            planner.warm_up()
            mid = 0.5 * (robot.limits.lower + robot.limits.upper)
            zero = np.zeros((2, robot.dof))
            hold = TimedTrajectory(np.array([0.0, 0.1]), np.stack([mid, mid]), zero, zero,
                                   tuple(robot.joint_names))
            check_jtc_trajectory(joint_trajectory_msg(hold, robot.joint_names),
                                 robot.joint_names, limits=robot.limits)
            ee_path_msg(robot.ee_pose(hold.positions), self._scene.frame, 0)
        except Exception as exc:  # noqa: BLE001 - never fatal: the first goal pays instead
            self.get_logger().warning(f'planner warm-up failed ({exc}): the first goal pays '
                                      'its first-use costs')
        warm_ms = round(1e3 * (time.perf_counter() - t0), 3)
        with self._lock:
            self._robot = robot
            self._planner = planner
            self._humans.options = self._live_options(self.params.values)
            self._joint_names = tuple(robot.joint_names)
            self._stats['robot'] = robot.name
            self._stats['warm_up_ms'] = warm_ms
            self._stats_dirty = True
            self._schedule_prepare()

    def _on_robot_description(self, msg: String) -> None:
        stats = self._stats['robot_descriptions']
        stats['received'] += 1
        self._stats_dirty = True
        try:
            if not msg.data.strip():
                raise ConfigError('empty robot_description')
            robot = RobotModel.from_urdf(msg.data, **self._robot_kwargs())
        except Exception as exc:  # noqa: BLE001 - any bad URDF is refused, never fatal
            stats['rejected'] += 1
            stats['last_reason'] = str(exc)
            self.get_logger().error(f'robot_description refused (model kept): {exc}')
            return
        self._set_robot(robot)
        self.get_logger().info(f'robot model {robot.name!r} from robot_description, joints '
                               f'{list(robot.joint_names)}')

    # -- inputs --------------------------------------------------------------------------
    def _throttled_warning(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=float(self.params['log_throttle']))

    def _on_joint_state(self, msg: JointState) -> None:
        stats = self._stats['joint_states']
        stats['received'] += 1
        names = self._joint_names
        if names is None:
            return  # no robot model yet: nothing to read
        try:
            q = joint_state_vector(msg, names)
        except MessageError as exc:
            stats['rejected'] += 1
            stats['last_reason'] = str(exc)
            self._stats_dirty = True
            self._throttled_warning(f'joint state rejected: {exc}')
            return
        with self._lock:
            self._joint_state_prev = self._joint_state
            self._joint_state = (q, time.monotonic())
            self._joint_state_ns = stamp_to_ns(msg.header.stamp)
        self._wake.set()

    def _first_joint_state(self, goal: PlanGoal, timeout: float
                           ) -> tuple[np.ndarray, float] | None:
        """Wait (worker thread) up to ``timeout`` s for a first joint state; None if none."""
        start = time.monotonic()
        while True:
            with self._lock:
                joint_state = self._joint_state
            if joint_state is not None or goal.cancel.is_set() \
                    or time.monotonic() - start >= timeout:
                break
            time.sleep(0.01)
        if joint_state is not None:
            self.get_logger().info(f'goal {goal.goal_id} waited {time.monotonic() - start:.2f} '
                                   's for the first joint state')
        return joint_state

    def _live_options(self, values: Mapping[str, Any]) -> LiveHumanOptions:
        """
        Options of the live bodies: the speed term covers the robot's reaction and stop.

        The horizon is :func:`hacoll_ros.core.execution.monitor.protective_horizon` (ISO/TS 15066's
        T_r + T_s): ``prediction_horizon`` (the tracking and decision delay) plus
        ``lead_time`` (the join) plus the longest brake from ``max_velocity`` at
        ``max_acceleration``, per joint capped at the robot model's limits once a robot is
        loaded (the stop brakes within those: a joint whose model acceleration is below the
        parameter brakes longer, and the horizon must cover that brake).
        """
        vmax, amax = float(values['max_velocity']), float(values['max_acceleration'])
        planner, robot = getattr(self, '_planner', None), getattr(self, '_robot', None)
        if planner is not None and robot is not None:
            cap_v, cap_a = dataclasses.replace(
                planner.timing, max_velocity=vmax, max_acceleration=amax).limits(robot.dof)
            vmax, amax = cap_v, cap_a
        horizon = protective_horizon(float(values['prediction_horizon']),
                                     float(values['lead_time']), vmax, amax)
        return LiveHumanOptions(separation_distance=float(values['separation_distance']),
                                prediction_horizon=horizon,
                                staleness_timeout=float(values['staleness_timeout']),
                                max_human_speed=float(values['max_human_speed']),
                                speed_window=float(values['speed_window']))

    def _on_skeleton(self, msg: PointCloud2) -> None:
        """Take the bodies of a ``human/skeleton`` frame into the live layer; wake the worker."""
        stats = self._stats['skeletons']
        stats['received'] += 1
        self._stats_dirty = True
        try:
            # the stamp's age by the node clock (ROS time; /clock with use_sim_time)
            bodies, stamp_ns = checked_skeleton_frame(
                msg, self._scene.frame if self._scene is not None else None,
                now_ns=self.get_clock().now().nanoseconds,
                max_age=float(self.params['max_skeleton_age']),
                max_future=float(self.params['max_future_stamp']))
        except SkeletonRejected as exc:
            code, reason = exc.code, str(exc)
        else:
            now = time.monotonic()
            age = (self.get_clock().now().nanoseconds - stamp_ns) * 1e-9
            with self._lock:
                if 0.0 <= age <= 5.0:          # a sane stamp: the tracking delay
                    self._skeleton_ages.append(age)
                self._humans.update(bodies, stamp_ns * 1e-9, now)
                stats['accepted'] += 1
                stats['bodies'] = len(self._humans)
                stats['bodies_seen'] = self._humans.counts['bodies']
                self._tracking_state(now)
                self._skeleton_stamp = {'sec': msg.header.stamp.sec,
                                        'nanosec': msg.header.stamp.nanosec}
            self._wake.set()
            return
        stats['rejected'] += 1
        stats['rejected_by'][code] += 1
        stats['last_reason'] = f'skeleton refused ({code}): {reason}'
        self._throttled_warning(stats['last_reason'])

    def _on_costmap(self, msg: PointCloud2) -> None:
        stats = self._stats['costmaps']
        stats['received'] += 1
        self._stats_dirty = True
        t0 = time.perf_counter()
        try:
            grid_format = is_grid_cloud(msg)
            history = grid_history(msg) if grid_format else None
            costmap = decode_costmap(msg, expected=self._scene.grid,
                                     mode=None if grid_format else
                                     'occ' if self.params['mode'] == 'occ' else 'occ_sdf')
        except GridMismatchError as exc:
            code, reason = exc.code, f'cost map refused ({exc.code}): {exc}'
        except Exception as exc:  # noqa: BLE001 - any malformed cloud is refused
            code, reason = 'malformed', f'cost map refused (malformed): {exc}'
        else:
            stats['last_decode_ms'] = round(1e3 * (time.perf_counter() - t0), 3)
            stats['shape'] = list(costmap.grid.shape)
            stats['format'] = 'grid' if grid_format else 'dense'
            stats['map_mode'] = costmap.mode
            stats['layers'] = grid_description(msg).get('layers') if grid_format else None
            stats['accepted'] += 1
            history, occupied = history if history is not None else (None, None)
            stamp = {'sec': msg.header.stamp.sec, 'nanosec': msg.header.stamp.nanosec}
            stats.update(stamp=stamp, history=history, occupied=occupied)
            if history is not None and history < int(self.params['min_history']):
                stats['without_history'] += 1
            with self._lock:
                if self._costmap is not None and not self._costmap_used:
                    stats['replaced_unused'] += 1
                self._costmap = costmap
                self._costmap_used = False
                self._costmap_version = {'received': stats['accepted'], 'stamp': stamp,
                                         'mode': costmap.mode, 'layers': stats['layers'],
                                         'history': history, 'occupied': occupied}
                self._schedule_prepare()
            return
        stats['rejected'] += 1
        stats['rejected_by'][code] += 1
        stats['last_reason'] = reason
        self._throttled_warning(reason + ' (the last good map is kept)')

    def _claim_prepare(self, costmap) -> None:
        """
        Drop the pending (not started) preparation, if ``costmap`` is None or its map.

        Its plan (or nobody, for a replaced map) makes the tables itself; caller holds the lock.
        """
        job = self._prepare_job
        if job is not None and (costmap is None or job[1] is costmap):
            self._prepare_job = None
            job[2].set()

    def _schedule_prepare(self) -> None:
        """Hand the current planner and cost map to the prepare thread (caller holds the lock)."""
        if self._planner is None or self._costmap is None:
            return
        self._claim_prepare(None)           # a replaced map is not prepared any more
        self._prepared = threading.Event()
        self._prepare_job = (self._planner, self._costmap, self._prepared)
        self._prepare_wake.set()

    def _prepare_worker(self) -> None:
        """
        Run :meth:`Planner.prepare` for each new map (or planner) on this thread.

        Only while no goal runs (a running goal's plans and replans make their tables as
        before, never competing with a preparation for the cores), only the latest map (a
        map replaced before its turn is skipped), and after a preparation of d s the thread
        rests d s (at most 1 s), so maps that arrive faster (the ``live_human`` layer) take
        at most half a core. A goal waits for the preparation of its map while it runs
        (:meth:`_wait_prepared`), and takes over one that has not started;
        ``costmaps.prepared`` counts the maps prepared.
        """
        while not self._prepare_stop:
            self._prepare_wake.wait(0.1)
            goals = getattr(self, '_goals', None)
            if goals is None or goals.current is not None:
                time.sleep(0.05)            # a goal plans or executes: not now
                continue
            with self._lock:
                job, self._prepare_job = self._prepare_job, None
                self._prepare_wake.clear()
            if job is None:
                continue
            planner, costmap, done = job
            t0 = time.perf_counter()
            try:
                planner.prepare(costmap, self.params['mode'])
            except Exception as exc:  # noqa: BLE001 - the plan then prepares it itself
                self.get_logger().error(f'preparing the cost map failed: {exc}')
            finally:
                done.set()
            took = time.perf_counter() - t0
            with self._lock:
                stats = self._stats['costmaps']
                stats['prepared'] += 1
                stats['last_prepare_ms'] = round(1e3 * took, 3)
                self._stats_dirty = True
            time.sleep(min(took, 1.0))

    def _wait_prepared(self, goal: PlanGoal, costmap) -> None:
        """Wait (worker thread) while the prepare thread makes ``costmap``'s tables."""
        with self._lock:
            self._claim_prepare(costmap)    # not started: this plan makes them itself
            done = self._prepared if self._costmap is costmap else None
        while done is not None and not done.wait(0.02) and not goal.cancel.is_set():
            pass

    def _on_occupancy(self, msg: PointCloud2) -> None:
        """Keep H of ``human/occupancy`` for ``map_timing`` (its distance field made on use)."""
        try:
            counts = cloud_to_occupancy(msg, self._scene.grid)
        except Exception as exc:  # noqa: BLE001 - a bad map is refused, the last one kept
            self._throttled_warning(f'occupancy map refused (the last one is kept): {exc}')
            return
        with self._lock:
            self._occupancy = (counts, None)

    def _human_distance(self) -> HumanDistance | None:
        """Return the distance field of H > 0 for ``map_timing`` (None: off or no map yet)."""
        if not self.params['map_timing']:
            return None
        with self._lock:
            if self._occupancy is None:
                return None
            counts, field = self._occupancy
            if field is None:
                field = HumanDistance.from_counts(counts, self._scene.grid)
                self._occupancy = (counts, field)
            return field

    # -- goals ---------------------------------------------------------------------------
    def _new_goal(self, source: str, header) -> PlanGoal:
        """Make a goal with a fresh id that echoes the request's header (stamp, frame)."""
        return self._goals.new_goal(source, (header.stamp.sec, header.stamp.nanosec),
                                    header.frame_id, goal_type=PlanGoal)

    def _reject(self, goal: PlanGoal, reason: str) -> None:
        """Fail an unusable goal at once; the running goal is not touched."""
        self._goals.reject(goal, reason)

    def _on_goal_joints(self, msg: JointState) -> None:
        goal = self._new_goal('goal_joints', msg.header)
        names = self._joint_names
        if names is None:
            self._reject(goal, 'no robot model yet (waiting for '
                         f'{self._resolved["robot_description_topic"]})')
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

    def _pose_goal(self, msg: PoseStamped, what: str) -> np.ndarray:
        """4x4 pose of a PoseStamped in the workspace frame (MessageError)."""
        if msg.header.frame_id != self._frame:
            raise MessageError(f'{what} frame {msg.header.frame_id!r} is not the workspace '
                               f'frame {self._frame!r} (no TF lookup here)')
        checked_stamp_ns(msg.header.stamp, f'{what} header.stamp')
        try:
            return pose_to_matrix(msg.pose)
        except MessageError as exc:
            raise MessageError(f'{what}: {exc}') from None

    def _on_goal_pose(self, msg: PoseStamped) -> None:
        goal = self._new_goal('goal_pose', msg.header)
        try:
            goal.goal_pose = self._pose_goal(msg, 'goal pose')
        except MessageError as exc:
            self._reject(goal, str(exc))
            return
        self._submit(goal)

    @staticmethod
    def _empty_start(msg: PoseStamped) -> bool:
        o = msg.pose.orientation
        return msg.header.frame_id == '' or (o.x == 0 and o.y == 0 and o.z == 0 and o.w == 0)

    def _on_plan(self, request: GetPlan.Request, response: GetPlan.Response
                 ) -> GetPlan.Response:
        goal = self._new_goal('plan', request.goal.header)
        response.plan = Path()
        response.plan.header.frame_id = self._frame
        try:
            goal.goal_pose = self._pose_goal(request.goal, 'plan goal')
            goal.start_pose = None if self._empty_start(request.start) else \
                self._pose_goal(request.start, 'plan start')
        except MessageError as exc:
            self._reject(goal, str(exc))
            return response
        self._submit(goal)
        wait = float(self.params['planning_timeout']) + 10.0
        deadline = time.monotonic() + wait
        while not goal.done.wait(0.05) and not goal.sent.is_set():
            if time.monotonic() > deadline:
                goal.request_cancel('the ~/plan call waited too long')
                goal.done.wait(10.0)
                break
        # a monitored execution answers when the trajectory is sent (the final status follows
        # on ~/status when the arm is there); a failed or canceled goal has no plan
        if goal.path is not None and (goal.state == SUCCEEDED or not goal.done.is_set()):
            response.plan = goal.path
        return response

    def _on_cancel(self, _request: Trigger.Request, response: Trigger.Response
                   ) -> Trigger.Response:
        ids = self._goals.cancel('canceled through ~/cancel')
        response.success = bool(ids)
        response.message = f'canceling goal(s) {ids}' if ids else 'no goal is running'
        return response

    def _submit(self, goal: PlanGoal) -> None:
        """Queue ``goal``, preempting the running and any pending goal."""
        self._goals.submit(goal)

    # -- worker --------------------------------------------------------------------------
    def _run(self, goal: PlanGoal) -> None:
        with self._lock:
            planner, robot, costmap = self._planner, self._robot, self._costmap
            joint_state, options = self._joint_state, self._options
            values = self.params.values
            version = self._costmap_version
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
                         f'{self._resolved["robot_description_topic"]})',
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
                         f'no joint state yet on {self._resolved["joint_states_topic"]} '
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
                         f'no cost map yet on {self._resolved["costmap_topic"]}{refused}{hint}',
                         failure='no_cost_map')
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
            self._wait_prepared(goal, costmap)  # its tables are made on the map's arrival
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
            try:
                self._feedback_pub.publish(String(data=json.dumps(
                    {'goal_id': goal.goal_id, 'iteration': int(iteration),
                     'cost': _finite_or_none(cost)})))
            except Exception as exc:  # noqa: BLE001 - shutting down: the context is gone
                self.get_logger().debug(f'feedback not published: {exc}')

        if method != 'rrt':
            with self._lock:
                if self._costmap is costmap and not self._costmap_used:
                    self._costmap_used = True
                    self._stats['costmaps']['used'] += 1
                    self._stats_dirty = True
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
        constraint = self._live_constraint(robot, values)
        empty = None if history is None else history == 0      # a map known to hold nobody
        result = planner.plan(start, goal.goal_q, goal_pose=goal.goal_pose, method=method,
                              cost_map=costmap, rng=rng, cancel=cancelled, progress=progress,
                              constraint=constraint, human_distance=self._human_distance(),
                              empty_map=empty)
        # a goal where a person stands waits (bounded) for them to move, then fails
        wait_until = time.monotonic() + float(values['goal_wait'])
        waited = False
        while (not result.success and result.failure == 'goal_in_live_body'
               and not goal.cancel.is_set() and time.monotonic() < wait_until):
            if not waited:
                waited = True
                self._count('goal_waits')
                self._event(goal, 'waiting', f'{result.reason}: waiting up to '
                            f'{float(values["goal_wait"]):g} s for the person to move',
                            math.nan, math.nan)
            goal.cancel.wait(0.2)
            constraint = self._live_constraint(robot, values)
            result = planner.plan(start, goal.goal_q, goal_pose=goal.goal_pose, method=method,
                                  cost_map=costmap, rng=rng, cancel=cancelled,
                                  progress=progress, constraint=constraint,
                                  human_distance=self._human_distance(), empty_map=empty)
        if waited and not result.success and result.failure == 'goal_in_live_body':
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

    def _publish_result(self, goal: PlanGoal, result: PlanResult, robot: RobotModel,
                        values: Mapping[str, Any], from_current: bool,
                        pre: PreemptionStop | None = None,
                        constraint: LiveConstraint | None = None) -> None:
        now = self.get_clock().now().nanoseconds
        stamped = bool(values['stamp_trajectories'])
        msg = joint_trajectory_msg(result.trajectory, robot.joint_names,
                                   stamp=now if stamped else None)
        problems = check_jtc_trajectory(
            msg, robot.joint_names, max_velocity=float(values['max_velocity']),
            max_acceleration=float(values['max_acceleration']),
            limits=robot.limits,
            require_zero_stamp=not stamped, now_ns=now)
        if problems:
            self._finish(goal, FAILED, 'the trajectory would be refused by the controller: '
                         + '; '.join(problems), result, failure='invalid_trajectory')
            return
        path = ee_path_msg(robot.ee_pose(result.trajectory.positions), self._frame, now)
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
            self._traj_pub.publish(msg)
        if values['execute'] and not executed:
            if from_current:
                self._controller_pub.publish(msg)
                executed = True
            else:
                note = 'not executed: the start is not the current joint state'
        if executed:
            with self._lock:
                self._motion = Motion(sent, time.monotonic())
        self._path_pub.publish(path)
        goal.path = path
        if executed and values['monitor']:
            goal.sent.set()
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
        timing = dataclasses.replace(self._planner.timing,
                                     max_acceleration=float(self.params['max_acceleration']))
        vmax, amax = timing.capped(robot.limits.velocity,
                                   robot.limits.acceleration).limits(robot.dof)
        return vmax, amax, robot.limits.lower, robot.limits.upper

    def _measured(self) -> tuple[np.ndarray | None, float | None]:
        """Return the latest joint state and its monotonic time, aged by its header stamp."""
        with self._lock:
            js, js_ns = self._joint_state, self._joint_state_ns
        if js is None:
            return None, None
        q, js_time = js
        age = (self.get_clock().now().nanoseconds - js_ns) * 1e-9 if js_ns else -1.0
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
            motion = self._motion
        if motion is None:
            return None
        q, js_time = self._measured()
        with self._lock:
            prev = self._joint_state_prev
        stamp_ns, now = self.get_clock().now().nanoseconds, time.monotonic()
        pre = preemption_stop(motion, q, js_time, now, self._limits(robot),
                              float(values['lead_time']),
                              q_prev=None if prev is None else prev[0])
        if pre is None:
            return None
        if pre.new:
            problems = self._send(pre.stop, robot, values, stamp_ns)
            if problems:
                raise HacollError('stop trajectory refused by the JTC check: '
                                  + '; '.join(problems))
            self._count('preemption_stops')
        with self._lock:
            self._motion = pre.motion()
        self._count('preemptions')
        self.get_logger().info('the arm is moving: the new goal is planned from where the '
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
        stamp_ns, now = self.get_clock().now().nanoseconds, time.monotonic()
        why = ''
        try:
            cont = continuation(stop, plan, q, js_time, now, limits)
        except HacollError as exc:
            cont, why = None, str(exc)
        else:
            if cont.stamped and not (
                    (constraint is None or constraint.check(cont.trajectory,
                                                            cont.committed).safe)
                    and self._planner.trajectory_valid(cont.trajectory)):
                cont, why = None, 'the blend onto the plan is not safe'
        if cont is not None and cont.stamped:
            problems = self._send(cont.trajectory, robot, values, stamp_ns)
            if not problems:
                return cont.trajectory, cont.committed, []
            cont, why = None, 'refused by the JTC check: ' + '; '.join(problems)
        if cont is None:
            self._count('preemption_waits')
            self.get_logger().info(f'goal {goal.goal_id}: no continuation of the stop ({why}): '
                                   'the plan follows when the arm is at rest')
            while time.monotonic() < pre.sent + pre.stop.duration + 0.05:
                if goal.cancel.wait(0.01):
                    return None, 0.0, []
        return plan, 0.0, self._send(plan, robot, values, None)

    # -- live bodies and execution monitoring ---------------------------------------------
    def _monitor_options(self, values: Mapping[str, Any]) -> MonitorOptions:
        return MonitorOptions(lead_time=float(values['lead_time']),
                              replan_budget=float(values['replan_budget']),
                              resume_margin=float(values['resume_margin']),
                              goal_tolerance=float(values['goal_tolerance']),
                              retreat=bool(values['retreat']))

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
                self._stats_dirty = True

    def _ssm_options(self, values: Mapping[str, Any]) -> SsmOptions:
        """
        Return the speed and separation monitor's options (``enabled`` = ``ssm``).

        T_r = ``prediction_horizon`` + ``lead_time`` + the skeleton frames' measured age at
        arrival (the 95th percentile of the last frames: tracking and transport delay).
        """
        return SsmOptions(enabled=bool(values['ssm']),
                          reaction_time=self._reaction_time(values),
                          position_uncertainty=float(values['position_uncertainty']),
                          buffer=float(values['ssm_buffer']),
                          headroom=float(values['ssm_headroom']))

    def _reaction_time(self, values: Mapping[str, Any]) -> float:
        """T_r, s: the configured delays plus the measured skeleton age (p95, <= 0.5 s)."""
        with self._lock:
            ages = list(getattr(self, '_skeleton_ages', ()))
        measured = min(float(np.percentile(ages, 95)), 0.5) if ages else 0.0
        t_r = float(values['prediction_horizon']) + float(values['lead_time']) + measured
        stats = getattr(self, '_stats', None)
        if stats is not None:
            with self._lock:
                stats['monitor']['reaction_time_s'] = round(t_r, 4)
                stats['monitor']['skeleton_age_p95_ms'] = round(1e3 * measured, 2)
        return t_r

    def _tracking_hook(self):
        """Return the supervisor's ``tracking`` hook: why the live bodies are unknown, or None."""
        return self._tracking_unknown

    def _tracking_state(self, now: float | None = None) -> str:
        """Return the tracker's state ('ok', 'silent', 'never'); refresh it in ~/stats."""
        now = time.monotonic() if now is None else now
        with self._lock:
            state, since = self._humans.tracking(now), self._humans.since_frame(now)
            stats = self._stats['skeletons']
            if state != stats['tracking']:
                self._stats_dirty = True
            stats['tracking'] = state
            stats['since_frame_s'] = None if since is None else round(since, 3)
            stats['silences'] = self._humans.counts['silences']
        return state

    def _tracking_unknown(self) -> str | None:
        """
        Why who is there is unknown: the monitor is on and the tracker is silent (else None).

        'silent': frames came, then none (not even an empty one) for ``staleness_timeout``
        s; whatever bodies were last seen, a person may be there. 'never' (no frame yet: no
        person sensor connected) gives None and a /diagnostics WARN.
        """
        values = self.params.values
        if not (values['execute'] and values['monitor']) or self._tracking_state() != 'silent':
            return None
        since = self._stats['skeletons']['since_frame_s'] or 0.0
        return (f'the skeleton tracker is silent: no human/skeleton frame for {since:.1f} s '
                f'(staleness_timeout {values["staleness_timeout"]} s), whether a person is '
                'there is unknown')

    def _wait_for_tracking(self, goal: PlanGoal, wait: float) -> str | None:
        """
        Wait up to ``wait`` s for skeleton frames while the tracker is silent.

        Returns the reason the tracking is still unknown, None once it is not (or on cancel).
        """
        deadline = time.monotonic() + wait
        reason = self._tracking_unknown()
        if reason is not None:
            self.get_logger().info(f'goal {goal.goal_id}: {reason}; waiting up to {wait} s '
                                   'for frames')
        while reason is not None and time.monotonic() < deadline:
            if goal.cancel.wait(0.02):
                return None
            reason = self._tracking_unknown()
        return reason

    def _capsules(self) -> BodyCapsules:
        """Return a snapshot of the live bodies (stale ones dropped and counted)."""
        with self._lock:
            dropped = self._humans.prune(time.monotonic())
            if dropped:
                stats = self._stats['skeletons']
                stats['dropped_stale'] += dropped
                stats['bodies'] = len(self._humans)
                self._stats_dirty = True
            return self._humans.capsules()

    def _live_constraint(self, robot: RobotModel, values: Mapping[str, Any]
                         ) -> LiveConstraint | None:
        """Return the live bodies as the plan's constraint (None: disabled or nobody there)."""
        if not values['live_constraint']:
            return None
        caps = self._capsules()
        if len(caps) == 0:
            return None
        self._count('live_constraint_plans')
        opts = self._monitor_options(values)
        if ssm_active(values):
            # the passable distance (the monitor slows for the rest of S_p); a start inside
            # it but outside C may leave when it moves away (the retreat rule)
            ssm = self._ssm_options(values)
            vmax, amax = self._limits(robot)[:2]
            margin = ssm.cost_margin(caps, opts.cost_margin, vmax, amax)
            return LiveConstraint(robot, ssm.planning_capsules(caps),
                                  dataclasses.replace(opts, retreat=True, cost_margin=margin))
        return LiveConstraint(robot, caps, opts)

    def _count_ms(self, key: str, ms: float) -> None:
        with self._lock:
            m = self._stats['monitor']
            m[f'last_{key}_ms'] = round(ms, 3)
            m[f'max_{key}_ms'] = round(max(m[f'max_{key}_ms'], ms), 3)
            self._stats_dirty = True

    def _count(self, key: str) -> None:
        with self._lock:
            self._stats['monitor'][key] += 1
            self._stats_dirty = True

    def _send(self, traj: TimedTrajectory, robot: RobotModel, values: Mapping[str, Any],
              stamp_ns: int | None = None) -> list[str]:
        """
        Publish ``traj`` to the controller unless the JTC would refuse it.

        ``stamp_ns`` None: header.stamp 0 (start on arrival; a plan from rest). A replacement
        of the running motion is stamped with the clock time of its first point (the running
        motion's state when it was made): the controller takes over a few ms later, where
        that point's motion has moved on exactly as the running one, so the transport delay
        does not shift the join.
        """
        msg = joint_trajectory_msg(traj, robot.joint_names, stamp=stamp_ns)
        problems = check_jtc_trajectory(
            msg, robot.joint_names, max_velocity=float(values['max_velocity']),
            max_acceleration=float(values['max_acceleration']), limits=robot.limits,
            require_zero_stamp=stamp_ns is None,
            now_ns=None if stamp_ns is None else self.get_clock().now().nanoseconds)
        if not problems:
            try:
                self._controller_pub.publish(msg)
                self._traj_pub.publish(msg)
            except Exception as exc:  # noqa: BLE001 - shutting down: the context is gone
                problems = [f'not published: {exc}']
        return problems

    def _event(self, goal: PlanGoal, state: str, reason: str, separation: float,
               margin: float, trigger: dict | None = None) -> None:
        """
        Publish a non-final execution event of ``goal`` on ~/status and log it.

        ``separation`` (m): the predicted least clearance that triggered a replan or pause,
        the current one for a resume; ``margin`` (m): that minus the protective distance;
        ``trigger_stamp``: header.stamp of the skeleton frame that showed it.
        """
        self.get_logger().info(f'goal {goal.goal_id} {state}: {reason} (separation '
                               f'{separation:.3f} m, margin {margin:.3f} m)')
        body = {'goal_id': goal.goal_id, 'source': goal.source, 'state': state,
                'reason': reason, 'failure': '',
                'goal_stamp': {'sec': goal.stamp[0], 'nanosec': goal.stamp[1]},
                'goal_frame': goal.frame, 'method': self.params['mode'],
                'executed': goal.execution is not None, **(goal.execution or {}),
                'separation': _finite_or_none(separation), 'margin': _finite_or_none(margin),
                'trigger_stamp': trigger}
        try:
            self._status_pub.publish(String(data=json.dumps(body)))
        except Exception as exc:  # noqa: BLE001 - shutting down: the context is gone
            self.get_logger().debug(f'event not published: {exc}')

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
        opts = self._monitor_options(values)
        limits = self._limits(robot)
        goal_q = np.asarray(result.goal, dtype=float)
        seed = int(values['seed'])

        def plan(q_start, q_goal, constraint, budget):
            # a replan gets ``budget`` s (replan_budget), a resume the planning timeout
            clock = time.perf_counter if budget is not None else time.monotonic
            deadline = clock() + (budget if budget is not None
                                  else float(values['planning_timeout']))
            with self._lock:
                costmap = self._costmap
            return self._planner.plan(
                q_start, q_goal, method=values['mode'], cost_map=costmap,
                rng=np.random.default_rng(seed if seed >= 0 else None),
                cancel=lambda: goal.cancel.is_set() or clock() > deadline,
                constraint=constraint, human_distance=self._human_distance())

        def log(level: str, message: str) -> None:
            if level == 'info':
                self.get_logger().info(f'goal {goal.goal_id}: {message}',
                                       throttle_duration_sec=2.0)
            else:
                self.get_logger().error(message)

        sup = ExecutionSupervisor(
            result.trajectory if sent is None else sent, goal_q, robot, limits, opts,
            float(values['execution_timeout']),
            clock=time.monotonic, stamp_ns=lambda: self.get_clock().now().nanoseconds,
            plan=plan, send=lambda traj, stamp_ns: self._send(traj, robot, values, stamp_ns),
            capsules=self._capsules, trajectory_valid=self._planner.trajectory_valid,
            event=lambda *args: self._event(goal, *args), count=self._count,
            count_ms=self._count_ms, log=log,
            separation_distance=float(values['separation_distance']),
            ssm=self._ssm_options(values), tracking=self._tracking_hook())
        if committed > 0.0:     # the checks look at the motion after the brake under way
            sup.switch(sup.traj, False, committed)
        goal.execution = sup.execution
        try:
            self._supervise(goal, result, sup)
        finally:                # what the controller runs now (a stop after a cancel)
            with self._lock:
                self._motion = Motion(sup.traj, sup.sent, sup.held)

    def _supervise(self, goal: PlanGoal, result: PlanResult, sup: ExecutionSupervisor
                   ) -> None:
        """Step ``sup`` on every wake-up until the goal has its final status."""
        while True:
            self._wake.wait(0.05)
            self._wake.clear()
            with self._lock:
                js, js_ns = self._joint_state, self._joint_state_ns
            if goal.cancel.is_set():
                sup.cancel(None if js is None else js[0])
                self._finish(goal, CANCELED, goal.cancel_reason, result, executed=True)
                return
            q = js_time = None
            if js is not None:
                q, js_time = js
                # the state's age from its stamp (DDS and the executor's queue delay it)
                age = (self.get_clock().now().nanoseconds - js_ns) * 1e-9 if js_ns else -1.0
                if 0.0 <= age <= 1.0:
                    js_time = time.monotonic() - age
            with self._lock:
                version, trigger = self._humans.version, self._skeleton_stamp
            outcome = sup.step(q, js_time, version, trigger)
            self._speed_stats(sup)
            least = sup.execution['min_separation']
            if least is not None:
                with self._lock:
                    m_all = self._stats['monitor']['min_separation']
                    if m_all is None or least < m_all:
                        self._stats['monitor']['min_separation'] = least
                        self._stats_dirty = True
            if outcome is not None:
                if outcome.state == ARRIVED:
                    self._finish(goal, SUCCEEDED, '', result, executed=True)
                else:
                    self._finish(goal, FAILED, outcome.reason, result,
                                 failure=outcome.failure, executed=True)
                return

    # -- output --------------------------------------------------------------------------
    def _on_goal_status(self, goal: Goal, state: str, reason: str,
                        result: PlanResult | None = None, failure: str = '',
                        executed: bool = False) -> None:
        """Log and publish a status the goal manager reports (accepted or final)."""
        self._stats_dirty = True
        if state == FAILED:
            self.get_logger().warning(f'goal {goal.goal_id} ({goal.source}) failed: {reason}')
        elif state != ACCEPTED:
            self.get_logger().info(f'goal {goal.goal_id} ({goal.source}) {state}'
                                   + (f': {reason}' if reason else ''))
        body = {'goal_id': goal.goal_id, 'source': goal.source, 'state': state,
                'reason': reason, 'failure': failure if state == FAILED else '',
                'goal_stamp': {'sec': goal.stamp[0], 'nanosec': goal.stamp[1]},
                'goal_frame': goal.frame,
                'method': result.method if result is not None else self.params['mode'],
                'executed': executed}
        for key in ('trajcost', 'trajlen', 'exec_time', 'plan_time'):
            body[key] = _finite_or_none(getattr(result, key)) if result is not None else None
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
        try:
            self._status_pub.publish(String(data=json.dumps(body)))
        except Exception as exc:  # noqa: BLE001 - shutting down: the context is gone
            self.get_logger().debug(f'status not published: {exc}')

    def _diagnostic_counters(self) -> dict:
        """
        Counters of the /diagnostics status: ``~/stats`` plus mode and cost map topic.

        Works in every lifecycle state: before configure (and after cleanup) the cost map
        topic is the one configure would subscribe to.
        """
        with self._lock:
            counters = copy.deepcopy(self._stats)
        counters['goals'] = self._goals.counts()
        counters['mode'] = self.params['mode']
        counters['monitoring'] = bool(self.params['execute'] and self.params['monitor'])
        self._tracking_state()
        with self._lock:
            counters['skeletons'].update({k: self._stats['skeletons'][k]
                                          for k in ('tracking', 'since_frame_s', 'silences')})
        counters['costmap_topic'] = (self._resolved.get('costmap_topic')
                                     or self.resolve_topic_name(self.params['costmap_topic']
                                                                or COSTMAP_GRID))
        return counters

    def _publish_stats(self) -> None:
        self._capsules()                # drops stale bodies (counted) while nobody plans
        self._tracking_state()          # a change of the tracking state is published
        if not self._stats_dirty:
            return
        self._stats_dirty = False
        with self._lock:
            text = json.dumps({**self._stats, 'goals': self._goals.counts()}, sort_keys=True)
        self._stats_pub.publish(String(data=text))

    def stop(self, reason: str = 'node shutting down') -> None:
        """Cancel any goal (final status ``canceled``) and stop the worker threads."""
        self._prepare_stop = True
        self._prepare_wake.set()
        if not self._goals.shutdown(reason, timeout=10.0):
            self.get_logger().warning('the running goal did not stop within 10 s')

    def on_signal(self, signum: int) -> None:
        """
        SIGINT/SIGTERM (from :func:`~hacoll_ros.ros.node_main.run_node`, context still up).

        The running and any pending goal end ``canceled`` with reason ``node shutting down
        (SIGTERM)``; their final status is published and the node waits up to 3 s for the
        subscribers to acknowledge it.
        """
        try:
            name = signal.Signals(signum).name
        except ValueError:
            name = f'signal {signum}'
        self.get_logger().info(f'{name}: canceling the running goal and shutting down')
        self.stop(f'node shutting down ({name})')
        status_pub = self._status_pub
        if status_pub is not None and not status_pub.wait_for_all_acked(Duration(seconds=3.0)):
            self.get_logger().warning('not every subscriber acknowledged the final status')


def _finite_or_none(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _spin(executor: MultiThreadedExecutor) -> None:
    """
    Spin until shutdown.

    On SIGINT rclpy invalidates the context while the executor's threads may still be building
    a wait set; the RCLError that follows is the shutdown, not a failure.
    """
    try:
        executor.spin()
    except Exception:  # noqa: BLE001 - re-raised unless the context was shut down
        if rclpy.ok():
            raise
    finally:
        executor.shutdown(timeout_sec=5.0)


def main(args: list[str] | None = None) -> int:
    """Run the node until interrupted; returns the exit code."""
    def spin(node: StompPlannerNode) -> None:
        executor = MultiThreadedExecutor(num_threads=6)
        executor.add_node(node)
        _spin(executor)

    return run_node(StompPlannerNode, NODE_NAME, spin=spin, cleanup=StompPlannerNode.stop,
                    on_signal=StompPlannerNode.on_signal, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
