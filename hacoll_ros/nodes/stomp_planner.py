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
    ``joint_states`` and ``human/skeleton`` are taken by a hidden helper node
    ``_stomp_planner_fast`` on a thread of its own (:mod:`hacoll_ros.ros.fast_lane`; the names
    this node resolves, remaps included): 500 Hz joint states cost ~0.7 ms each
    (``benchmarks/bench_joint_states.py``).
    ``robot_description`` (``std_msgs/String``, transient local; relative like the UR driver's and
    robot_state_publisher's; deprecated: ``robot_description_topic``) when ``robot_model`` is
    ``topic``. ``human/skeleton`` (``sensor_msgs/PointCloud2`` of ``skeleton_ingest``, SENSOR_QOS):
    the live bodies (:mod:`hacoll_ros.core.maps.layers.live_human`); a frame in another frame than
    the workspace's (``wrong_frame``), with ``nanosec >= 1e9`` (``invalid_stamp``), malformed, or
    stamped not now by the node clock (``too_old``: before ``max_skeleton_age``, ``future_stamp``:
    after ``max_future_stamp``, ``zero_stamp``) is refused and counted (``skeletons.rejected_by``),
    the live bodies kept. No accepted frame (not even an empty one) for ``staleness_timeout`` s:
    the tracker is silent, who is there is unknown (``skeletons.tracking``;
    :meth:`hacoll_ros.ros.live_bodies.LiveBodies.tracking_unknown`); a new monitored goal
    then waits ``tracking_wait`` s for frames and fails ``tracking_lost`` without them.
    ``human/occupancy``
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
    live_constraint_plans, plans_without_speedup, goal_waits, min_separation, preemptions,
    preemption_stops, preemption_waits).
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

Where the logic lives (this module declares the parameters, topics and services, builds the
options from the parameters and converts messages):

- :mod:`hacoll_ros.ros.planner_goals`: goal intake (``~/goal_joints``, ``~/goal_pose`` and
  ``~/plan`` -> checked goals, refused ones failed at once) and the ``~/status`` /
  ``~/feedback`` JSON bodies;
- :mod:`hacoll_ros.ros.planner_maps`: the cost map and H intake (decoded against the scene
  grid, refusals counted, the map's version) and the prepare thread;
- :mod:`hacoll_ros.ros.live_bodies`: the live bodies (``human/skeleton`` frames judged by
  the node clock, the tracker's state, stale bodies dropped, the measured tracking delay);
- :mod:`hacoll_ros.core.execution.goal_run`: a goal's run in the worker (the checks, the
  waits for the first joint state, the tracker and a person at the goal, the preemption stop
  and its continuation, the answer, the supervised execution), no ROS: the node hands it
  callables (clock, publishers, the JTC check, its inputs).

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

import copy
import dataclasses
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
from hacoll_ros.core.execution.execution_supervisor import (COUNTERS as SUPERVISOR_COUNTERS,
                                                            TIMINGS as SUPERVISOR_TIMINGS)
from hacoll_ros.core.execution.goal_manager import FAILED, Goal, GoalManager, SUCCEEDED
from hacoll_ros.core.execution.goal_run import (GoalRun, GoalRunPorts, PlanGoal, RunInputs,
                                                ssm_active)
from hacoll_ros.core.execution.monitor import MonitorOptions, protective_horizon
from hacoll_ros.core.execution.ssm import HUMAN_SPEEDS, PLAN_SELECTIONS, SsmOptions
from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.planner import Planner, PlannerOptions, PlanResult
from hacoll_ros.core.planning.timing import TimedTrajectory
from hacoll_ros.core.robot.robot_model import pose_matrix, RobotModel
from hacoll_ros.ros.conversions import MessageError, SKELETON_REJECTIONS, stamp_to_ns
from hacoll_ros.ros.diagnostics import NodeDiagnostics, STOMP_PLANNER_RULES
from hacoll_ros.ros.fast_lane import FastLane
from hacoll_ros.ros.lifecycle import ManagedNode, SUCCESS
from hacoll_ros.ros.live_bodies import LiveBodies
from hacoll_ros.ros.names import (COSTMAP_GRID, deprecated_topic_description,
                                  deprecated_topic_parameter, JOINT_STATES, OCCUPANCY,
                                  ROBOT_DESCRIPTION, SKELETON, UR_CONTROLLER)
from hacoll_ros.ros.node_main import run_node
from hacoll_ros.ros.params import (in_range, LIVE_BODY_PARAMS, non_negative, one_of,
                                   ParameterTable, ParamSpec, positive)
from hacoll_ros.ros.planner_goals import event_body, feedback_body, GoalIntake, status_body
from hacoll_ros.ros.planner_maps import PlannerMaps
from hacoll_ros.ros.qos import COMMAND_QOS, GOAL_QOS, LATCHED_QOS, SENSOR_QOS
from hacoll_ros.ros.trajectory_conversions import (check_jtc_trajectory, ee_path_msg,
                                                   joint_state_vector, joint_trajectory_msg)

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
    ParamSpec('ssm_human_speed', 'directed', 'v_h of S_p: directed (each body part\'s measured '
              'speed towards the arm\'s nearest point, at least ssm_approach_floor; the full '
              'measured speed where the direction is unknown), measured (the undirected '
              'speed of the fastest joint) or standard (ISO/TS 15066\'s 1.6 m/s, or the '
              'directed speed where higher)', check=one_of(*HUMAN_SPEEDS),
              constraints=' | '.join(HUMAN_SPEEDS)),
    ParamSpec('ssm_approach_floor', 0.1, 'm/s, the least directed approach speed (a hand that '
              'holds still or withdraws counts this fast)', check=non_negative,
              constraints='>= 0'),
    ParamSpec('ssm_approach_acceleration', 0.75, 'm/s^2, how fast a body part\'s approach may '
              'speed up during the reaction and the stop (a hand that holds still may start '
              'towards the arm before its measured speed shows it; 0: the speed of the frame '
              'holds throughout)', check=non_negative, constraints='>= 0'),
    ParamSpec('ssm_plan_selection', 'arrival', 'how a replan or resume beside the live bodies '
              'is chosen (ssm): arrival (among the STOMP results and initial guesses that pass '
              'every check, the one the monitor runs to the goal soonest) or cost (the cheapest '
              'STOMP result)', check=one_of(*PLAN_SELECTIONS),
              constraints=' | '.join(PLAN_SELECTIONS)),
    ParamSpec('ssm_headroom', 0.8, 'share (0, 1] of max_acceleration the nominal timing of a '
              'monitored plan uses (ssm): the rest lets the monitor slow the arm along its '
              'path', check=lambda v: None if in_range(1e-3, 1.0)(v) is None
              else 'must be in (0, 1]', constraints='(0, 1]'),
    ParamSpec('goal_wait', 3.0, 'a goal within the passable distance of a live body (C + Z + '
              'v_h T_r), or one whose every path a live body closes, waits this long for the '
              'person to move before it fails goal_in_live_body (no_path), s (0 = fail at '
              'once)', check=non_negative, constraints='>= 0'),
    ParamSpec('tracking_wait', 2.0, 'a new monitored goal that arrives while the skeleton '
              'tracker is silent waits this long for frames, then fails (tracking_lost), s',
              check=non_negative, constraints='>= 0'),
)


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


class StompPlannerNode(ManagedNode):
    """Plan arm trajectories in the human cost map; publish them JTC-valid."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._lock = threading.RLock()
        self._stats_dirty = True
        # before the parameter table: its checks ask the live bodies for T_r
        self._bodies = LiveBodies(self._lock, self._mark_dirty)
        self._sensors: FastLane | None = None   # made by configure, closed by cleanup
        self._base_options = PlannerOptions()
        self._options: PlannerOptions | None = None
        self.params = ParameterTable(self, STATIC_PARAMS + DYNAMIC_PARAMS,
                                     cross_check=self._cross_check, on_change=self._on_change)
        self._scene: Scene | None = None
        self._robot: RobotModel | None = None
        self._planner: Planner | None = None
        self._joint_names: tuple[str, ...] | None = None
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
                        'skeleton_age_p95_ms': 0.0, 'goal_waits': 0,
                        'plans_without_speedup': 0},
        }
        self._bodies.attach(self._stats)
        self._maps = PlannerMaps(
            self._lock, self._stats, self._mark_dirty, planner=lambda: self._planner,
            busy=lambda: getattr(self, '_goals', None) is None or self._goals.current is not None,
            param=self.params.__getitem__, grid=lambda: self._scene.grid,
            warn=self._throttled_warning, logger=self.get_logger())
        self._status_pub = None
        self._resolved: dict[str, str] = {}
        self._goals = GoalManager(self._on_goal_status, active=False,
                                  inactive_reason=INACTIVE_REASON, after=self._log_goal_status)
        self._intake = GoalIntake(self._goals, joint_names=lambda: self._joint_names,
                                  frame=lambda: self._frame, topic=self._resolved.__getitem__,
                                  planning_timeout=lambda: self.params['planning_timeout'])
        self._runner = GoalRun(self._goals, self._stats, self._lock, GoalRunPorts(
            now_ns=lambda: self.get_clock().now().nanoseconds, logger=self.get_logger(),
            inputs=self._inputs, topic=self._resolved.__getitem__,
            feedback=self._publish_feedback, answer=self._answer,
            publish_trajectory=lambda msg: self._traj_pub.publish(msg),
            publish_controller=lambda msg: self._controller_pub.publish(msg),
            publish_path=lambda msg: self._path_pub.publish(msg), send=self._send,
            event=self._event, capsules=self._bodies.capsules,
            tracking_unknown=self._tracking_unknown, live_version=self._bodies.version,
            wait_prepared=self._maps.wait_prepared, use_costmap=self._maps.use_costmap,
            human_distance=self._maps.human_distance, monitor_options=self._monitor_options,
            ssm_options=self._ssm_options, mark_dirty=self._mark_dirty,
            controller_subscribers=self._controller_subscribers))
        self._goals.start(self._runner.run, name='stomp_planner_worker')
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
        self._bodies.humans.options = self._live_options(self.params.values)
        self._tf_prefix = self.params['tf_prefix']
        self._frame = self._scene.frame
        self._base_pose = pose_matrix(self._scene.robot_base_xyz, self._scene.robot_base_rpy)

        spec = self.params['robot_model'] or self._scene.robot_model
        if spec != 'topic':
            self._set_robot(self._build_robot(spec))
        self._spec = spec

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
        self._resolved.clear()      # the goal intake and run read this dict
        self._resolved.update({p: self.resolve_topic_name(t) for p, t in self._topics.items()})
        self._controller_pub = self.create_lifecycle_publisher(
            JointTrajectory, self._topics['controller_topic'], COMMAND_QOS)
        self._path_pub = self.create_lifecycle_publisher(Path, '~/ee_path', LATCHED_QOS)
        self._stats_pub = self.create_publisher(String, '~/stats', LATCHED_QOS)
        # the high-rate inputs (joint states at up to 500 Hz, skeleton frames) on their own
        # executor thread: this node's executor costs ~3 ms per wake (ros/fast_lane)
        self._sensors = FastLane(self)
        self._sensors.subscribe(JointState, self._topics['joint_states_topic'],
                                self._on_joint_state, SENSOR_QOS)
        self.create_subscription(PointCloud2, self._topics['costmap_topic'],
                                 self._maps.on_costmap, LATCHED_QOS, callback_group=maps)
        self._resolved['skeleton_topic'] = self.resolve_topic_name(SKELETON)
        self.create_subscription(PointCloud2, OCCUPANCY, self._maps.on_occupancy, LATCHED_QOS,
                                 callback_group=maps)
        self._sensors.subscribe(PointCloud2, SKELETON, self._on_skeleton, SENSOR_QOS)
        self._sensors.start()
        if spec == 'topic':
            self.create_subscription(String, self._topics['robot_description_topic'],
                                     self._on_robot_description, LATCHED_QOS,
                                     callback_group=maps)
        self.create_subscription(JointState, '~/goal_joints', self._intake.on_goal_joints,
                                 GOAL_QOS, callback_group=goals)
        self.create_subscription(PoseStamped, '~/goal_pose', self._intake.on_goal_pose,
                                 GOAL_QOS, callback_group=goals)
        self.create_service(Trigger, '~/cancel', self._on_cancel, callback_group=goals)
        self.create_service(GetPlan, '~/plan', self._intake.on_plan, callback_group=blocking)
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
        self._close_sensors()
        self.release_entities()
        with self._lock:
            self._status_pub = None
            self._robot = self._planner = self._joint_names = None
            self._maps.clear()
            self._runner.clear()
            self._bodies.clear()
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
            self._bodies.humans.options = self._live_options(self.params.values)
            if options != self._options:
                self._options = options
                if self._robot is not None:
                    self._planner = Planner(self._robot, self._scene.obstacles, options)
                    self._bodies.humans.options = self._live_options(self.params.values)
                    self._maps.schedule_prepare()    # the new planner's tables for the map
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
            self._bodies.humans.options = self._live_options(self.params.values)
            self._joint_names = tuple(robot.joint_names)
            self._stats['robot'] = robot.name
            self._stats['warm_up_ms'] = warm_ms
            self._stats_dirty = True
            self._maps.schedule_prepare()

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
        self._stats_dirty = True        # ~/stats shows the count (at most once per period)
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
        self._runner.take_joint_state(q, stamp_to_ns(msg.header.stamp))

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
        refused = self._bodies.take(
            msg, self._scene.frame if self._scene is not None else None,
            now_ns=lambda: self.get_clock().now().nanoseconds,
            max_age=float(self.params['max_skeleton_age']),
            max_future=float(self.params['max_future_stamp']))
        if refused is None:
            self._runner.wake.set()
        else:
            self._throttled_warning(refused)

    # -- goals ---------------------------------------------------------------------------
    def _on_cancel(self, _request: Trigger.Request, response: Trigger.Response
                   ) -> Trigger.Response:
        ids = self._goals.cancel('canceled through ~/cancel')
        response.success = bool(ids)
        response.message = f'canceling goal(s) {ids}' if ids else 'no goal is running'
        return response

    # -- the goal run's ports (core/execution/goal_run) -----------------------------------
    def _inputs(self) -> RunInputs:
        """Return what a goal plans with now: planner, robot model, cost map, parameters."""
        with self._lock:
            return RunInputs(self._planner, self._robot, self._maps.costmap, self._options,
                             self.params.values, self._maps.version)

    def _mark_dirty(self) -> None:
        self._stats_dirty = True

    def _tracking_unknown(self) -> str | None:
        """Why who is there is unknown (:meth:`LiveBodies.tracking_unknown`), or None."""
        return self._bodies.tracking_unknown(self.params.values)

    def _publish_feedback(self, goal: PlanGoal, iteration: int, cost: float) -> None:
        try:
            self._feedback_pub.publish(String(data=json.dumps(
                feedback_body(goal, iteration, cost))))
        except Exception as exc:  # noqa: BLE001 - shutting down: the context is gone
            self.get_logger().debug(f'feedback not published: {exc}')

    def _answer(self, result: PlanResult, robot: RobotModel, values: Mapping[str, Any]
                ) -> tuple[JointTrajectory, list[str], Path | None]:
        """Return the plan as the controller's message, its JTC problems and the ee path."""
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
            return msg, problems, None
        return msg, [], ee_path_msg(robot.ee_pose(result.trajectory.positions), self._frame, now)

    def _monitor_options(self, values: Mapping[str, Any]) -> MonitorOptions:
        return MonitorOptions(lead_time=float(values['lead_time']),
                              replan_budget=float(values['replan_budget']),
                              resume_margin=float(values['resume_margin']),
                              goal_tolerance=float(values['goal_tolerance']),
                              retreat=bool(values['retreat']))

    def _ssm_options(self, values: Mapping[str, Any]) -> SsmOptions:
        """
        Return the speed and separation monitor's options (``enabled`` = ``ssm``).

        T_r = ``prediction_horizon`` + ``lead_time`` + the skeleton frames' measured age at
        arrival (the 95th percentile of the last frames: tracking and transport delay).
        """
        return SsmOptions(enabled=bool(values['ssm']),
                          reaction_time=self._bodies.reaction_time(values),
                          position_uncertainty=float(values['position_uncertainty']),
                          buffer=float(values['ssm_buffer']),
                          headroom=float(values['ssm_headroom']),
                          human_speed=str(values['ssm_human_speed']),
                          approach_floor=float(values['ssm_approach_floor']),
                          approach_acceleration=float(values['ssm_approach_acceleration']),
                          plan_selection=str(values['ssm_plan_selection']))

    def _controller_subscribers(self) -> int:
        """Subscriptions matched to the controller topic (0 before configure)."""
        pub = getattr(self, '_controller_pub', None)
        try:
            return 0 if pub is None else int(pub.get_subscription_count())
        except Exception:  # noqa: BLE001 - released or shutting down: nobody to send to
            return 0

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
        body = event_body(goal, state, reason, self.params['mode'], separation, margin, trigger)
        try:
            self._status_pub.publish(String(data=json.dumps(body)))
        except Exception as exc:  # noqa: BLE001 - shutting down: the context is gone
            self.get_logger().debug(f'event not published: {exc}')

    # -- output --------------------------------------------------------------------------
    def _on_goal_status(self, goal: Goal, state: str, reason: str,
                        result: PlanResult | None = None, failure: str = '',
                        executed: bool = False) -> None:
        """Publish a status the goal manager reports (accepted or final)."""
        self._stats_dirty = True
        body = status_body(goal, state, reason, self.params['mode'], result, failure, executed)
        try:
            self._status_pub.publish(String(data=json.dumps(body)))
        except Exception as exc:  # noqa: BLE001 - shutting down: the context is gone
            self.get_logger().debug(f'status not published: {exc}')

    def _log_goal_status(self, goal: Goal, state: str, reason: str) -> None:
        """Log a final status, after ``~/status`` and once the waiting service may answer."""
        if state == FAILED:
            self.get_logger().warning(f'goal {goal.goal_id} ({goal.source}) failed: {reason}')
        else:
            self.get_logger().info(f'goal {goal.goal_id} ({goal.source}) {state}'
                                   + (f': {reason}' if reason else ''))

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
        self._bodies.tracking_state()
        with self._lock:
            counters['skeletons'].update({k: self._stats['skeletons'][k]
                                          for k in ('tracking', 'since_frame_s', 'silences')})
        counters['costmap_topic'] = (self._resolved.get('costmap_topic')
                                     or self.resolve_topic_name(self.params['costmap_topic']
                                                                or COSTMAP_GRID))
        return counters

    def _publish_stats(self) -> None:
        self._bodies.capsules()         # drops stale bodies (counted) while nobody plans
        self._bodies.tracking_state()          # a change of the tracking state is published
        if not self._stats_dirty:
            return
        self._stats_dirty = False
        with self._lock:
            text = json.dumps({**self._stats, 'goals': self._goals.counts()}, sort_keys=True)
        self._stats_pub.publish(String(data=text))

    def stop(self, reason: str = 'node shutting down') -> None:
        """Cancel any goal (final status ``canceled``) and stop the worker threads."""
        self._maps.stop()
        if not self._goals.shutdown(reason, timeout=10.0):
            self.get_logger().warning('the running goal did not stop within 10 s')
        self._close_sensors()

    def _close_sensors(self) -> None:
        sensors, self._sensors = self._sensors, None
        if sensors is not None:
            sensors.close()

    def destroy_node(self) -> None:
        """Close the fast lane (its helper node) with the node."""
        self._close_sensors()
        super().destroy_node()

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
