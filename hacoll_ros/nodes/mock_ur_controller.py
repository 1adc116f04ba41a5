"""
mock_ur_controller: the UR cell without a robot (ur_robot_driver's mock hardware + scaled JTC).

It stands in for ``ur_robot_driver`` with ``use_mock_hardware:=true``: the
``scaled_joint_trajectory_controller`` executes the trajectories it receives and the
joint_state_broadcaster publishes where the arm is. Any serial arm of the scene (``robot.model``
and ``robot.tf_prefix`` of ``scene_file``: a UR by default, the Panda, a URDF) gives the joint
names and limits. The execution is
:class:`hacoll_ros.core.execution.jtc_execution.TrajectoryExecutor`.

Subscribes
    ``scaled_joint_trajectory_controller/joint_trajectory`` (``trajectory_msgs/JointTrajectory``,
    reliable, keep last ``queue_depth`` (1000: a burst waits instead of being overwritten);
    relative, as ``stomp_planner`` publishes it). Messages published but never taken show as
    DDS sequence gaps (:mod:`hacoll_ros.ros.loss`: ``lost``, ``lost_before_first``,
    ``loss_untracked``, a throttled warning, WARN on ``/diagnostics``). A message of more than
    ``max_points`` points is refused (``too_long``) from its serialized length, before it is
    decoded. The subscription is raw and has a callback group of its own on a two-thread
    executor, and the ``joint_states`` tick runs on a thread of its own
    (:mod:`hacoll_ros.ros.fast_lane`): a message is decoded and checked (vectorized over its
    points) while ``joint_states`` go on; only the takeover holds the executor's lock. Each
    message is checked by
    :func:`hacoll_ros.ros.trajectory_conversions.check_jtc_trajectory` (the JTC's rules: the
    arm's joints with ``tf_prefix`` in any order, no partial goals, strictly increasing
    ``time_from_start``, one value per joint, no effort, zero velocity at the last point, a
    stamp + last time not in the past; then finite values and the limits over the interpolated
    motion, ``max_velocity`` / ``max_acceleration`` capped by the model's), then against the
    state it takes over from: when the first point's ``time_from_start`` is > 0 the controller
    interpolates from the current state to it (that segment must keep the limits too), else
    the position it commands at the takeover must be within ``start_tolerance`` of the current
    state. A refused message is logged (throttled) with its reason and counted; the running
    motion (or hold) goes on.

    Replacement, as the JTC: ``header.stamp`` 0 = start now, replacing the running motion
    from the current state; a stamp in the future takes over at that time (the running motion
    goes on until then; a later message replaces a scheduled one); points already in the past
    (a past stamp) are dropped. A message without points is refused (``empty``), as the JTC
    refuses it: the running motion goes on (a stop is a stop trajectory).
    Interpolation per segment: quintic with positions, velocities and accelerations, cubic
    with positions and velocities, linear with positions only.

Publishes
    ``joint_states`` (``sensor_msgs/JointState``, reliable, depth 10, as the
    joint_state_broadcaster): the arm's joint names with ``tf_prefix``, positions (rad) and
    velocities (rad/s), every 1 / ``publish_rate`` s, stamped with the node's clock.
    ``speed_scaling_factor`` (``std_msgs/Float64``, LATCHED_QOS): ``speed_scaling``, at start
    and on every change (the driver publishes the pendant's slider the same way).
    ``~/stats`` (``std_msgs/String`` JSON, LATCHED_QOS), on every trajectory event and at 1 Hz:
    ``received``, ``accepted``, ``rejected`` (by reason: ``wrong_joints``, ``empty``,
    ``too_long``, ``not_increasing``,
    ``wrong_size``, ``non_finite``, ``limits``, ``nonzero_final_velocity``, ``effort_set``,
    ``in_past``, ``start_mismatch``, ``malformed``), ``rejected_total``, ``replaced``
    (running or scheduled trajectories replaced by a newer one), ``completed``, ``lost``,
    ``lost_before_first``, ``loss_untracked``, ``input_publishers``, ``processing_ms``
    (``last_ms``, ``max_ms`` of the trajectory callback), ``last_rejection`` (the reason
    text), ``goal`` (the latest
    accepted trajectory: ``id``, ``state`` idle | pending | executing | succeeded | stopped |
    rejected (a scheduled one that no longer fits the state at its start time, with
    ``reason``; while a motion runs the goal shown stays that motion's), ``points``,
    ``interpolation``, ``duration_s``, ``start_ns``, ``progress_s``),
    ``joint_states_published``, ``speed_scaling``, ``joint_names``.
    ``/diagnostics``: one status every ``diagnostics_period`` s, WARN when trajectories were
    rejected or lost since the last report (:data:`MOCK_UR_CONTROLLER_RULES`).

Parameters: see :data:`PARAMS` (``config/mock_ur_controller.yaml``); ``tf_prefix`` defaults
to the scene's ``robot.tf_prefix``; ``initial_positions`` ``[]`` = the start of the scene's
task ``initial_task`` (default the first task, ``a_to_b`` in the bundled scene), zeros clipped
into the limits when the scene has no task.
"""

from __future__ import annotations

import copy
import json
import math
import re
import threading
import time
from typing import Any, Mapping

import numpy as np
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Header, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.execution.jtc_execution import (ExecutionOptions, JointTrajectoryData,
                                                     TrajectoryExecutor, TrajectoryRejected)
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.ros.conversions import ns_to_stamp
from hacoll_ros.ros.diagnostics import increased, LOSS_RULES, NodeDiagnostics, WARN
from hacoll_ros.ros.fast_lane import FastLane
from hacoll_ros.ros.loss import before_first_warning, loss_warning, SequenceGapCounter
from hacoll_ros.ros.names import JOINT_STATES, UR_CONTROLLER
from hacoll_ros.ros.node_main import run_node
from hacoll_ros.ros.params import in_range, ParameterTable, ParamSpec, positive
from hacoll_ros.ros.qos import COMMAND_QOS, LATCHED_QOS
from hacoll_ros.ros.trajectory_conversions import (cdr_trajectory_point_count,
                                                   check_jtc_trajectory, checked_stamp_ns,
                                                   joint_trajectory_arrays,
                                                   seconds_to_duration)

NODE_NAME = 'mock_ur_controller'
SPEED_SCALING_TOPIC = 'speed_scaling_factor'
#: Rejection reasons (keys of ~/stats ``rejected``).
REASONS = ('wrong_joints', 'empty', 'too_long', 'not_increasing', 'wrong_size', 'non_finite',
           'limits', 'nonzero_final_velocity', 'effort_set', 'in_past', 'start_mismatch',
           'malformed')

MOCK_UR_CONTROLLER_RULES = (
    increased('rejected', WARN, 'trajectory(ies) rejected, the arm kept its motion'),
) + LOSS_RULES


def _finite_list(value: Any) -> str | None:
    ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
             for v in value)
    return None if ok else 'must be finite numbers (rad), one per joint, or [] for the default'


def _at_least_one(value: Any) -> str | None:
    return None if value >= 1 else 'must be an integer >= 1'


PARAMS = (
    ParamSpec('scene_file', '', "scene YAML: robot model, tf_prefix and tasks; '' = bundled "
              'config/scene.yaml', read_only=True),
    ParamSpec('publish_rate', 125.0, 'joint_states rate, Hz (the UR driver: 125 on CB3, up to '
              '500 on e-Series)', check=positive, constraints='> 0', read_only=True),
    ParamSpec('initial_positions', [], 'where the arm starts, rad, one per joint in the '
              "model's order; [] = the start of initial_task", array_type='double_array',
              check=_finite_list, read_only=True),
    ParamSpec('initial_task', '', "scene task whose start is the default initial_positions; "
              "'' = the first task (zeros clipped into the limits when there is none)",
              read_only=True),
    ParamSpec('speed_scaling', 1.0, 'factor on the time axis of the execution, as the teach '
              "pendant's speed slider (0.5 = half speed, 0 = paused)", check=in_range(0.0, 1.0),
              constraints='[0, 1]'),
    ParamSpec('start_tolerance', 0.05, 'rad: a trajectory that takes over at its first point '
              'must command a position this close to the current state (start_mismatch)',
              check=positive, constraints='> 0'),
    ParamSpec('max_velocity', math.pi, "joint velocity limit, rad/s, capped by the model's",
              check=positive, constraints='> 0'),
    ParamSpec('max_acceleration', 5.0, "joint acceleration limit, rad/s^2, capped by the "
              "model's", check=positive, constraints='> 0'),
    ParamSpec('log_throttle', 5.0, 'at most one rejection warning per this many seconds',
              check=positive),
    ParamSpec('queue_depth', 1000, 'trajectory subscription queue depth (reliable, keep '
              'last): a burst of this many waits to be processed; what still overflows is '
              'counted lost (sequence gaps)', check=_at_least_one, constraints='>= 1',
              read_only=True),
    ParamSpec('max_points', 10000, 'trajectories with more points are refused (too_long) '
              'before they are decoded, so that joint_states never stall on one',
              check=_at_least_one, constraints='>= 1'),
)


_SIZE = re.compile(r'\d+ (positions|velocities|accelerations) for \d+ joints')


def reason_code(problem: str) -> str:
    """Map a problem text of :func:`check_jtc_trajectory` to a ``rejected`` counter key."""
    text = problem.lower()
    if 'joint names' in text or 'joint_names' in text or 'joints missing' in text:
        return 'wrong_joints'
    if 'points is empty' in text:
        return 'empty'
    if 'in the past' in text:
        return 'in_past'
    if 'last point velocity' in text:
        return 'nonzero_final_velocity'
    if 'time_from_start' in text:
        return 'not_increasing' if 'not after' in text else 'malformed'
    if 'effort' in text:
        return 'effort_set'
    if 'nan or inf' in text:
        return 'non_finite'
    if _SIZE.search(text):
        return 'wrong_size'
    if 'limit' in text:
        return 'limits'
    return 'malformed'


class MockUrControllerNode(Node):
    """Execute JointTrajectory messages like the UR's scaled JTC; publish joint_states."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.params = ParameterTable(self, PARAMS, on_change=self._on_change)
        scene = Scene.load(self.params['scene_file'] or None)
        self.params.declare((ParamSpec(
            'tf_prefix', scene.robot_tf_prefix, "prefix of the joint names (the driver's "
            'tf_prefix); default from the scene', read_only=True),))
        self._robot = RobotModel.from_scene(scene, tf_prefix=self.params['tf_prefix'])
        self._joint_names = tuple(self._robot.joint_names)
        q0 = self._initial_positions(scene)
        self._options = ExecutionOptions(start_tolerance=float(self.params['start_tolerance']))
        self._executor = TrajectoryExecutor(q0, self._options, now_ns=self._now())
        self._counts = {'received': 0, 'joint_states_published': 0}
        self._last_rejection = ''
        self._gaps = SequenceGapCounter()
        self._timing = {'last_ms': 0.0, 'max_ms': 0.0}     # trajectory callback, wall ms
        # trajectories are decoded and checked in their own callback group (a thread of the
        # MultiThreadedExecutor) while joint_states go on; the executor state is shared
        self._lock = threading.RLock()
        self._input_group = MutuallyExclusiveCallbackGroup()
        self._output_group = MutuallyExclusiveCallbackGroup()

        self._js_pub = self.create_publisher(JointState, JOINT_STATES, COMMAND_QOS)
        self._scaling_pub = self.create_publisher(Float64, SPEED_SCALING_TOPIC, LATCHED_QOS)
        self._stats_pub = self.create_publisher(String, '~/stats', LATCHED_QOS)
        qos = copy.copy(COMMAND_QOS)
        qos.depth = int(self.params['queue_depth'])
        # raw: the point count is read before the message is decoded (max_points)
        self._sub = self.create_subscription(JointTrajectory, UR_CONTROLLER,
                                             self._on_trajectory, qos, raw=True,
                                             callback_group=self._input_group)
        self._diagnostics = NodeDiagnostics(
            self, self.params, 'mock controller', self.stats, MOCK_UR_CONTROLLER_RULES,
            ok_message=lambda c: f"{c['goal']['state']}: {c['accepted']} trajectories "
                                 f"accepted, {c['completed']} completed")
        # the joint_states tick on its own executor thread (ros/fast_lane): this node's
        # executor would rebuild its wait set in Python on every tick
        self._lane = FastLane(self)
        self._lane.timer(1.0 / float(self.params['publish_rate']), self._tick)
        self._lane.start()
        self.create_timer(1.0, self._publish_stats, callback_group=self._output_group)
        self._publish_scaling()
        self._publish_stats()
        self.get_logger().info(
            f'mock controller for {self._robot.name!r}, joints {list(self._joint_names)}, at '
            f'{np.round(q0, 4).tolist()} rad; joint_states at '
            f'{float(self.params["publish_rate"]):g} Hz, speed_scaling '
            f'{float(self.params["speed_scaling"]):g}; listening on '
            f'{self.resolve_topic_name(UR_CONTROLLER)}')

    # -- set up --------------------------------------------------------------------------
    def _now(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _initial_positions(self, scene: Scene) -> np.ndarray:
        dof = len(self._joint_names)
        given = list(self.params['initial_positions'] or ())
        lim = self._robot.limits
        if given:
            q = np.asarray(given, dtype=float)
            if q.shape != (dof,):
                raise ConfigError(f'initial_positions has {q.size} values, the arm {dof} '
                                  f'joints {list(self._joint_names)}')
            what = 'initial_positions'
        else:
            name = self.params['initial_task'] or next(iter(scene.tasks), '')
            if self.params['initial_task'] and name not in scene.tasks:
                raise ConfigError(f'initial_task {name!r}: the scene has tasks '
                                  f'{sorted(scene.tasks)}')
            q = np.asarray(scene.tasks[name].start, dtype=float) if name else \
                np.clip(np.zeros(dof), lim.lower, lim.upper)
            what = f'the start of task {name!r}' if name else 'zeros clipped into the limits'
        if not bool(lim.within(q)):
            raise ConfigError(f'{what} {q.tolist()} is outside the joint limits')
        return q

    def _on_change(self, changed: set) -> None:
        if 'start_tolerance' in changed:
            self._options = ExecutionOptions(
                start_tolerance=float(self.params['start_tolerance']))
            with self._lock:
                self._executor.options = self._options
        if 'speed_scaling' in changed:
            self._publish_scaling()
        self.get_logger().info(f'parameters changed: {sorted(changed)}')

    # -- trajectories --------------------------------------------------------------------
    def _reject(self, reason: str, detail: str) -> None:
        with self._lock:
            self._executor.reject(reason, detail)
        self._last_rejection = f'{reason}: {detail}'
        self.get_logger().warning(
            f'trajectory rejected ({reason}): {detail}; the arm keeps its current motion',
            throttle_duration_sec=float(self.params['log_throttle']))
        self._publish_stats()

    def _count_losses(self, info: Mapping[str, Any] | None) -> None:
        gap, seq = self._gaps.update_from_info(info, self._sub.get_publisher_count())
        throttle = float(self.params['log_throttle'])
        if gap:
            self.get_logger().warning(
                loss_warning(gap, seq, self._sub.topic_name, self._gaps.lost),
                throttle_duration_sec=throttle)
        if self._gaps.last_before_first:
            self.get_logger().warning(
                before_first_warning(self._gaps.last_before_first, seq, self._sub.topic_name,
                                     self._gaps.lost_before_first),
                throttle_duration_sec=throttle)

    def _on_trajectory(self, data: bytes, info: Mapping[str, Any] | None) -> None:
        t0 = time.perf_counter()
        try:
            self._take(data, info)
        finally:
            ms = 1e3 * (time.perf_counter() - t0)
            self._timing['last_ms'] = round(ms, 3)
            self._timing['max_ms'] = round(max(self._timing['max_ms'], ms), 3)

    def _take(self, data: bytes, info: Mapping[str, Any] | None) -> None:
        self._counts['received'] += 1
        self._count_losses(info)
        now = self._now()
        try:
            points = cdr_trajectory_point_count(data)
            limit = int(self.params['max_points'])
            if points is not None and points > limit:
                raise TrajectoryRejected('too_long', f'{points} points, more than max_points '
                                         f'{limit}; not decoded')
            msg = deserialize_message(data, JointTrajectory)
            self._handle(msg, now)
        except TrajectoryRejected as exc:
            self._reject(exc.reason, str(exc))
        except Exception as exc:  # noqa: BLE001 - a bad message never stops the arm
            self._reject('malformed', f'{type(exc).__name__}: {exc}')
        self._publish_stats()

    def _handle(self, msg: JointTrajectory, now: int) -> None:
        stamp_ns = checked_stamp_ns(msg.header.stamp, 'header.stamp')
        limits = dict(max_velocity=float(self.params['max_velocity']),
                      max_acceleration=float(self.params['max_acceleration']),
                      limits=self._robot.limits)
        problems = check_jtc_trajectory(msg, self._joint_names, require_zero_stamp=False,
                                        now_ns=now, **limits)
        if problems:
            raise TrajectoryRejected(reason_code(problems[0]), '; '.join(problems))
        times, pos, vel, acc = joint_trajectory_arrays(msg, self._joint_names)
        data = JointTrajectoryData(times, pos, vel, acc, start_ns=stamp_ns)
        # decoded and checked without the lock (joint_states go on meanwhile); the takeover
        # is from the state when it is handed over, as the JTC takes it in its update
        with self._lock:
            now = self._now()
            self._executor.advance(now, float(self.params['speed_scaling']))
            self._accept(data, now, limits, len(msg.points))

    def _accept(self, data: JointTrajectoryData, now: int, limits: dict, points: int) -> None:
        prepared = self._executor.prepare(data, now)
        if prepared.prepended:
            # the segment from the current state to the first point: the same rules
            t, p, v, a = prepared.knots_from_takeover()
            problems = check_jtc_trajectory(_knots_msg(self._joint_names, t, p, v, a),
                                            self._joint_names, **limits)
            if problems:
                raise TrajectoryRejected(
                    reason_code(problems[0]), 'from the current state to the first point: '
                    + '; '.join(problems))
        goal = self._executor.accept(prepared)
        self.get_logger().info(
            f'trajectory {goal} accepted: {points} points, '
            f'{prepared.spline.kind()}, {float(data.times[-1]):.3f} s'
            + (f', starts in {(prepared.start_ns - now) * 1e-9:.3f} s'
               if prepared.start_ns > now else ''))

    # -- output --------------------------------------------------------------------------
    def _tick(self) -> None:
        with self._lock:
            now = self._now()
            events = self._executor.advance(now, float(self.params['speed_scaling']))
            position = self._executor.positions.tolist()
            velocity = self._executor.velocities.tolist()
        msg = JointState(header=Header(stamp=ns_to_stamp(now)), name=list(self._joint_names),
                         position=position, velocity=velocity)
        self._js_pub.publish(msg)
        self._counts['joint_states_published'] += 1
        if events:
            if 'rejected' in events and self._executor.last_rejection:
                reason, detail = self._executor.last_rejection
                self._last_rejection = f'{reason}: {detail}'
                self.get_logger().warning(
                    f'scheduled trajectory rejected at its start time ({reason}): {detail}; '
                    'the arm keeps its current motion')
            if 'completed' in events:
                self.get_logger().info(f'trajectory {self._executor.goal.get("id")} '
                                       'completed')
            self._publish_stats()

    def destroy_node(self) -> None:
        """Stop the joint_states tick (the fast lane's helper node) with the node."""
        lane, self._lane = getattr(self, '_lane', None), None
        if lane is not None:
            lane.close()
        super().destroy_node()

    def _publish_scaling(self) -> None:
        self._scaling_pub.publish(Float64(data=float(self.params['speed_scaling'])))

    def stats(self) -> dict:
        """Counters as published on ``~/stats``."""
        with self._lock:
            return self._stats()

    def _stats(self) -> dict:
        c = self._executor.counts
        rejected = {r: c['rejected'].get(r, 0) for r in REASONS}
        rejected.update(c['rejected'])
        return {**self._counts, 'accepted': c['accepted'], 'rejected': rejected,
                'rejected_total': sum(rejected.values()), 'replaced': c['replaced'],
                'completed': c['completed'], **self._gaps.stats(),
                'input_publishers': self._sub.get_publisher_count(),
                'processing_ms': dict(self._timing),
                'last_rejection': self._last_rejection, 'goal': dict(self._executor.goal),
                'speed_scaling': float(self.params['speed_scaling']),
                'joint_names': list(self._joint_names)}

    def _publish_stats(self) -> None:
        try:
            self._stats_pub.publish(String(data=json.dumps(self.stats(), sort_keys=True)))
        except Exception as exc:  # noqa: BLE001 - never let reporting stop the arm
            self.get_logger().debug(f'~/stats not published: {exc}')


def _knots_msg(joint_names, times, positions, velocities, accelerations) -> JointTrajectory:
    """Build a JointTrajectory of knots (NaN rows = field left empty) for the validator."""
    msg = JointTrajectory(joint_names=list(joint_names))
    for i, t in enumerate(times):
        point = JointTrajectoryPoint(positions=positions[i].tolist(),
                                     time_from_start=seconds_to_duration(float(t)))
        if not np.isnan(velocities[i]).any():
            point.velocities = velocities[i].tolist()
        if not np.isnan(accelerations[i]).any():
            point.accelerations = accelerations[i].tolist()
        msg.points.append(point)
    return msg


def _spin(node: MockUrControllerNode) -> None:
    """Spin on two threads: a trajectory is decoded while ~/stats goes on (the tick: fast lane)."""
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(node)
    try:
        executor.spin()
    except Exception:  # noqa: BLE001 - re-raised unless the context was shut down (SIGINT)
        if rclpy.ok():
            raise
    finally:
        executor.shutdown(timeout_sec=5.0)


def main(args: list[str] | None = None) -> int:
    """Run the node until interrupted; returns the exit code."""
    return run_node(MockUrControllerNode, NODE_NAME, spin=_spin, args=args)


if __name__ == '__main__':
    raise SystemExit(main())
