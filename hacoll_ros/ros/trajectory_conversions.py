"""
Messages <-> core types for the planner: joint trajectories, joint states, poses, ee paths.

- :func:`joint_trajectory_msg` turns a core
  :class:`~hacoll_ros.core.planning.timing.TimedTrajectory` into a
  ``trajectory_msgs/JointTrajectory`` for the UR driver's ``scaled_joint_trajectory_controller``
  (positions, velocities and accelerations per point, so the controller interpolates quintic;
  ``header.stamp`` zero = start on arrival); :func:`joint_trajectory_arrays` reads one back by
  joint name.
- :func:`joint_state_vector` picks the arm joints (any number: six for a UR, seven for the
  Panda) out of a ``sensor_msgs/JointState`` by name (any order, extra joints ignored,
  names as the driver publishes them, i.e. with ``tf_prefix``); :func:`joint_state_msg`
  builds one.
- :func:`pose_to_array` / :func:`array_to_pose` convert ``geometry_msgs/Pose`` <-> ``(7,)``
  ``x y z qx qy qz qw``; :func:`matrix_to_pose` / :func:`pose_to_matrix` go through 4x4
  transforms; :func:`ee_path_msg` makes the ``nav_msgs/Path`` of end-effector poses.
- :func:`check_jtc_trajectory` is a pure validator of a JointTrajectory against the rules of
  ros2_controllers' JointTrajectoryController (and the arm's limits: UR by default, a
  model's with ``limits=``): it returns the list of problems, empty when the controller
  would accept the message and execute it within limits.

Errors on malformed input are :class:`~hacoll_ros.ros.conversions.MessageError`.
"""

from __future__ import annotations

import math
import struct
from typing import Sequence

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from nav_msgs.msg import Path
import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from hacoll_ros.core import pose_math
from hacoll_ros.ros.conversions import MessageError, ns_to_stamp, stamp_to_ns

#: UR driver joint names in driver order (without ``tf_prefix``).
UR_JOINT_NAMES = ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint',
                  'wrist_1_joint', 'wrist_2_joint', 'wrist_3_joint')
UR_VELOCITY_LIMIT = math.pi      # rad/s, every joint (Universal_Robots_ROS2_Description)
UR_ACCELERATION_LIMIT = 5.0      # rad/s^2, ur_moveit_config's conservative value
#: Float epsilon the controller uses for "zero velocity at the last point".
_FLOAT_EPS = float(np.finfo(np.float32).eps)


def ur_joint_names(tf_prefix: str = '') -> tuple[str, ...]:
    """Return the six UR joint names with ``tf_prefix`` prepended."""
    return tuple(f'{tf_prefix}{name}' for name in UR_JOINT_NAMES)


def ur_position_limits(joint_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """UR position limits (rad) by name: +-pi for the elbow, +-2 pi for the others."""
    upper = np.array([math.pi if name.endswith('elbow_joint') else 2 * math.pi
                      for name in joint_names])
    return -upper, upper


# -- durations -------------------------------------------------------------------------------
def seconds_to_duration(t: float) -> Duration:
    """Seconds (>= 0) -> ``builtin_interfaces/Duration`` rounded to the nanosecond."""
    ns = int(round(float(t) * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def duration_to_seconds(d: Duration) -> float:
    """``builtin_interfaces/Duration`` -> seconds."""
    return int(d.sec) + int(d.nanosec) * 1e-9


# -- JointTrajectory -------------------------------------------------------------------------
def joint_trajectory_msg(traj, joint_names: Sequence[str],
                         stamp: Time | int | None = None) -> JointTrajectory:
    """
    Convert a :class:`~hacoll_ros.core.planning.timing.TimedTrajectory` to a JointTrajectory.

    Parameters
    ----------
    traj
        The timed trajectory: ``times`` (M,) s from 0, ``positions``/``velocities``/
        ``accelerations`` (M, dof) in rad, rad/s, rad/s^2, columns in ``joint_names`` order.
    joint_names
        Controller joint names (with ``tf_prefix``), one per column.
    stamp
        ``header.stamp``: ``None`` or 0 = start when received (the default the controller
        expects); a ``Time`` or integer nanoseconds to schedule the start.

    Returns
    -------
    trajectory_msgs.msg.JointTrajectory
        One point per trajectory sample; the last point's velocity is exactly zero.

    """
    names = [str(n) for n in joint_names]
    pos = np.asarray(traj.positions, dtype=float)
    vel = np.array(traj.velocities, dtype=float)
    acc = np.asarray(traj.accelerations, dtype=float)
    times = np.asarray(traj.times, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != len(names):
        raise MessageError(f'trajectory has {pos.shape[-1]} joints, {len(names)} names given')
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(acc))
            and np.all(np.isfinite(times))):
        raise MessageError('trajectory holds NaN or inf')
    vel[-1] = 0.0
    msg = JointTrajectory()
    if stamp is None or (isinstance(stamp, int) and stamp == 0):
        msg.header = Header(stamp=Time(), frame_id='')
    else:
        msg.header = Header(stamp=stamp if isinstance(stamp, Time) else ns_to_stamp(stamp))
    msg.joint_names = names
    # attributes set on default points: 1.4x faster than the keyword constructor (each keyword
    # is checked twice), the rows converted to lists in one call each
    ns = np.round(times * 1e9).astype(np.int64).tolist()
    points = []
    for p, v, a, t in zip(pos.tolist(), vel.tolist(), acc.tolist(), ns):
        pt = JointTrajectoryPoint()
        pt.positions = p
        pt.velocities = v
        pt.accelerations = a
        d = pt.time_from_start
        d.sec, d.nanosec = divmod(t, 1_000_000_000)
        points.append(pt)
    msg.points = points
    return msg


def joint_trajectory_arrays(msg: JointTrajectory, joint_names: Sequence[str] | None = None
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Read a JointTrajectory back as arrays, columns in ``joint_names`` order.

    Returns
    -------
    times, positions, velocities, accelerations
        (M,) s and (M, dof) arrays; velocities/accelerations are NaN where a point lacks them.

    Raises
    ------
    MessageError
        Unknown or missing joint names, points of the wrong size.

    """
    names = list(msg.joint_names)
    order = list(range(len(names))) if joint_names is None else \
        _column_order(names, joint_names, 'trajectory')
    points = msg.points
    M, n = len(points), len(order)
    times = np.array([duration_to_seconds(p.time_from_start) for p in points], dtype=float)
    out = []
    for field in ('positions', 'velocities', 'accelerations'):
        values = _field_rows(points, field, len(names))
        if isinstance(values, int):
            raise MessageError(f'point {values}: {len(getattr(points[values], field))} '
                               f'{field} for {len(names)} joints')
        out.append(values[:, order] if values.shape[1] else np.full((M, n), np.nan))
    return times, out[0], out[1], out[2]


def _field_rows(points, field: str, n: int, lengths: np.ndarray | None = None
                ) -> np.ndarray | int:
    """
    Rows of one per-point field, (M, n), NaN rows where a point leaves it empty, in one pass.

    Returns the index of the first point whose field has neither 0 nor ``n`` values instead.
    A field empty at every point gives an (M, 0) array. ``lengths``: the field's lengths per
    point, if known.
    """
    rows = [getattr(p, field) for p in points]
    if lengths is None:
        lengths = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    wrong = np.flatnonzero((lengths != 0) & (lengths != n))
    if wrong.size:
        return int(wrong[0])
    if not lengths.any():
        return np.zeros((len(rows), 0))
    full = np.flatnonzero(lengths)
    out = np.full((len(rows), n), np.nan)
    out[full] = _stack([rows[i] for i in full] if full.size < len(rows) else rows, n)
    return out


def _stack(rows: list, n: int) -> np.ndarray:
    """Stack equal-length float sequences (rclpy's ``array('d')``) into (len(rows), n)."""
    try:
        flat = np.frombuffer(b''.join(rows), dtype=np.float64)   # one copy, no loop
        if flat.size == len(rows) * n and all(getattr(r, 'typecode', 'd') == 'd'
                                              for r in rows[:1]):
            return flat.reshape(len(rows), n)
    except TypeError:                       # plain lists (a message built in Python)
        pass
    return np.array(rows, dtype=float).reshape(len(rows), n)


def _point_problems(points, n_joints: int, report: int = 3) -> list[str]:
    """
    Check the per-point rules of :func:`check_jtc_trajectory` over arrays (no loop per point).

    Reports the first ``report`` offending points of each rule (the number of others after).
    """
    problems: list[str] = []

    def each(mask: np.ndarray, text) -> None:
        bad = np.flatnonzero(mask)
        problems.extend(text(int(i)) for i in bad[:report])
        if bad.size > report:
            problems.append(f'... and {bad.size - report} more point(s) like the last one')

    sec = np.fromiter((p.time_from_start.sec for p in points), dtype=np.int64, count=len(points))
    nsec = np.fromiter((p.time_from_start.nanosec for p in points), dtype=np.int64,
                       count=len(points))
    t = sec * 1_000_000_000 + nsec
    each((nsec >= 1_000_000_000) | (sec < 0),
         lambda i: f'point {i}: time_from_start is not a normalized duration')
    not_after = np.zeros(len(points), dtype=bool)
    not_after[1:] = t[1:] <= t[:-1]
    each(not_after, lambda i: f'point {i}: time_from_start {t[i] * 1e-9:.9f} s is not after '
                              f'point {i - 1} ({t[i - 1] * 1e-9:.9f} s)')
    lengths = {field: np.fromiter((len(getattr(p, field)) for p in points), dtype=np.int64,
                                  count=len(points))
               for field in ('positions', 'velocities', 'accelerations', 'effort')}
    each(lengths['positions'] != n_joints,
         lambda i: f'point {i}: {lengths["positions"][i]} positions for {n_joints} joints')
    for field in ('velocities', 'accelerations'):
        k = lengths[field]
        each((k != 0) & (k != n_joints),
             lambda i, k=k, field=field: f'point {i}: {k[i]} {field} for {n_joints} joints')
    each(lengths['effort'] > 0,
         lambda i: f'point {i}: effort is set (the controller takes no effort)')
    for field in ('positions', 'velocities', 'accelerations'):
        k = lengths[field]
        if not k.any():
            continue
        if np.all((k == 0) | (k == n_joints)):
            values = _field_rows(points, field, n_joints, k)
            bad = ~np.isfinite(values).all(axis=1) & (k > 0)
        else:                                           # sizes already reported
            bad = np.array([not np.all(np.isfinite(np.asarray(getattr(p, field), dtype=float)))
                            for p in points])
        each(bad, lambda i, field=field: f'point {i}: {field} hold NaN or inf')
    return problems


def cdr_trajectory_point_count(data: bytes) -> int | None:
    """
    Return the points of a serialized ``trajectory_msgs/JointTrajectory``, not decoding it.

    Reads the CDR encapsulation, ``header`` (stamp, ``frame_id``) and ``joint_names`` up to the
    length of ``points``: a few microseconds whatever the message size, so a controller can
    refuse a huge trajectory before paying for its deserialization. None when ``data`` is not
    such a message (too short, an unknown encapsulation, lengths past its end).
    """
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        return None
    order = '<' if data[1] == 1 else '>'
    base, pos = 4, 4 + 8                    # CDR alignment is relative to the encapsulation

    def u32(at: int) -> tuple[int, int]:
        at += (-(at - base)) % 4
        if at + 4 > len(data):
            raise IndexError
        return struct.unpack_from(order + 'I', data, at)[0], at + 4

    try:
        n, pos = u32(pos)                   # header.frame_id
        pos += n
        count, pos = u32(pos)               # joint_names
        for _ in range(count):
            n, pos = u32(pos)
            pos += n
        points, pos = u32(pos)
    except (IndexError, struct.error):
        return None
    return int(points) if pos <= len(data) else None


def _column_order(names: Sequence[str], wanted: Sequence[str], what: str) -> list[int]:
    lookup: dict[str, int] = {}
    for i, name in enumerate(names):
        if name in lookup:
            raise MessageError(f'{what} names joint {name!r} twice')
        lookup[name] = i
    missing = [w for w in wanted if w not in lookup]
    if missing:
        raise MessageError(f'{what} lacks joints {missing} (has {list(names)})')
    return [lookup[w] for w in wanted]


# -- JointState ------------------------------------------------------------------------------
def joint_state_vector(msg: JointState, joint_names: Sequence[str]) -> np.ndarray:
    """
    Positions (rad) of ``joint_names`` from a JointState, in ``joint_names`` order.

    Parameters
    ----------
    msg
        Joint state; names in any order, extra joints (a gripper) ignored.
    joint_names
        Wanted names exactly as published (i.e. with the driver's ``tf_prefix``).

    Raises
    ------
    MessageError
        Names and positions of different lengths, a name given twice, a wanted joint missing,
        a non-finite position of a wanted joint.

    """
    names = list(msg.name)
    positions = list(msg.position)
    if len(names) != len(positions):
        raise MessageError(f'joint state has {len(names)} names but {len(positions)} '
                           'positions')
    order = _column_order(names, joint_names, 'joint state')
    q = np.asarray(positions, dtype=float)[order] if order else np.zeros(0)
    bad = [joint_names[i] for i in np.flatnonzero(~np.isfinite(q))]
    if bad:
        raise MessageError(f'joint state has non-finite positions for {bad}')
    return q


def joint_state_msg(q: Sequence[float], joint_names: Sequence[str],
                    stamp: Time | int | None = None) -> JointState:
    """Build a JointState with positions ``q`` (rad) for ``joint_names``."""
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape[0] != len(joint_names):
        raise MessageError(f'{q.shape[0]} positions for {len(joint_names)} joint names')
    st = stamp if isinstance(stamp, Time) else ns_to_stamp(stamp or 0)
    return JointState(header=Header(stamp=st), name=[str(n) for n in joint_names],
                      position=q.tolist())


# -- poses -----------------------------------------------------------------------------------
def pose_to_array(pose: Pose) -> np.ndarray:
    """``geometry_msgs/Pose`` -> (7,) ``x y z qx qy qz qw`` (m; quaternion as given)."""
    p, o = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z, o.x, o.y, o.z, o.w], dtype=float)


def array_to_pose(arr: Sequence[float]) -> Pose:
    """(7,) ``x y z qx qy qz qw`` -> ``geometry_msgs/Pose``."""
    a = np.asarray(arr, dtype=float).reshape(-1)
    if a.shape != (7,):
        raise MessageError(f'a pose needs 7 numbers x y z qx qy qz qw, got {a.shape[0]}')
    return Pose(position=Point(x=a[0], y=a[1], z=a[2]),
                orientation=Quaternion(x=a[3], y=a[4], z=a[5], w=a[6]))


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """Return the unit quaternion ``qx qy qz qw`` (qw >= 0) of a rotation matrix (3, 3)."""
    return pose_math.matrix_to_quat(R)


def matrix_to_pose(T: np.ndarray) -> Pose:
    """4x4 transform -> ``geometry_msgs/Pose``."""
    T = np.asarray(T, dtype=float)
    return array_to_pose(np.concatenate([T[:3, 3], quaternion_from_matrix(T[:3, :3])]))


def pose_to_matrix(pose: Pose) -> np.ndarray:
    """
    ``geometry_msgs/Pose`` -> 4x4 transform (quaternion normalized).

    Raises
    ------
    MessageError
        Non-finite values, or a quaternion whose norm vanishes (< 1e-9) or overflows to inf.

    """
    a = pose_to_array(pose)
    if not np.all(np.isfinite(a)):
        raise MessageError('pose holds NaN or inf')
    with np.errstate(over='ignore', under='ignore'):
        n = float(np.linalg.norm(a[3:]))
    if not np.isfinite(n):
        raise MessageError(f'pose quaternion norm overflows (components {a[3:].tolist()})')
    if n < 1e-9:
        raise MessageError(f'pose quaternion norm vanishes (|q| = {n:.3g}, zero length)')
    return pose_math.xyz_quat_to_matrix(a[:3], a[3:] / n)


def checked_stamp_ns(stamp: Time, what: str = 'stamp') -> int:
    """
    ``builtin_interfaces/Time`` -> integer nanoseconds, refusing a denormalized stamp.

    Raises
    ------
    MessageError
        ``nanosec >= 1e9`` (not a valid ``Time``; its meaning is ambiguous).

    """
    if int(stamp.nanosec) >= 1_000_000_000:
        raise MessageError(f'{what} has nanosec {int(stamp.nanosec)} >= 1e9 (sec '
                           f'{int(stamp.sec)}): not a valid builtin_interfaces/Time')
    return stamp_to_ns(stamp)


def ee_path_msg(poses: np.ndarray, frame_id: str, stamp: Time | int | None = None) -> Path:
    """``nav_msgs/Path`` of end-effector poses (N, 4, 4) in ``frame_id`` (N may be 0)."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
    st = stamp if isinstance(stamp, Time) else ns_to_stamp(stamp or 0)
    header = Header(stamp=st, frame_id=frame_id)
    if len(poses) == 0:
        return Path(header=header, poses=[])
    # one batched rotation conversion (a Rotation per pose was 10 ms of a 60-point path)
    quat = pose_math.matrix_to_quat(poses)
    rows = np.concatenate([poses[:, :3, 3], quat], axis=1).tolist()
    # fields set on default messages: 1.75x faster than nested keyword constructors
    out = []
    for r in rows:
        ps = PoseStamped()
        ps.header = header
        p, o = ps.pose.position, ps.pose.orientation
        p.x, p.y, p.z = r[0], r[1], r[2]
        o.x, o.y, o.z, o.w = r[3], r[4], r[5], r[6]
        out.append(ps)
    return Path(header=header, poses=out)


# -- validation ------------------------------------------------------------------------------
def check_jtc_trajectory(msg: JointTrajectory, joint_names: Sequence[str], *,
                         max_velocity: float | Sequence[float] = UR_VELOCITY_LIMIT,
                         max_acceleration: float | Sequence[float] = UR_ACCELERATION_LIMIT,
                         position_limits: tuple[Sequence[float], Sequence[float]] | None = None,
                         limits=None, require_zero_stamp: bool = True, now_ns: int | None = None,
                         tolerance: float = 1e-3, samples_per_segment: int = 16) -> list[str]:
    """
    Problems a JointTrajectoryController (UR driver) would have with ``msg``.

    Checks, in the order of ros2_controllers' ``validate_trajectory_msg``: joint names not
    empty, none unknown or repeated, exactly the controller's joints (no partial goals);
    points not empty; ``header.stamp`` zero (with ``require_zero_stamp``) or, when not zero
    and ``now_ns`` is given, stamp + last ``time_from_start`` not in the past; zero velocity at
    the last point (within float epsilon); ``time_from_start`` strictly increasing;
    positions one per joint; velocities and accelerations empty or one per joint; no effort.
    Then what the controller does not check but the arm needs: every value finite, positions
    within ``position_limits`` and, over the motion the controller interpolates between the
    points (quintic with accelerations, cubic with velocities, linear with positions only),
    velocities and accelerations within the limits. The per-point rules run over arrays (no
    Python loop per rule; a 10000-point message is checked in about 0.05 s) and name the first
    three offending points of each rule, then how many more.

    Parameters
    ----------
    msg
        The trajectory message.
    joint_names
        The controller's joints (with ``tf_prefix``), any order.
    max_velocity, max_acceleration
        Limits, rad/s and rad/s^2: one value or one per entry of ``joint_names``.
    position_limits
        (lower, upper) per entry of ``joint_names``, rad; ``None``: those of ``limits``, else
        the UR limits.
    limits
        The arm model's limits (a :class:`~hacoll_ros.core.robot.kinematics.JointLimits`, or any
        object with ``lower``, ``upper``, ``velocity`` and ``acceleration`` arrays, one entry
        per ``joint_names``): positions from it unless ``position_limits`` is given, and the
        velocity / acceleration bounds lowered to it per joint (``min(max_velocity,
        limits.velocity)``). Use it for any arm that is not a UR.
    require_zero_stamp
        Report a non-zero ``header.stamp`` (the planner's default is to start on arrival).
    now_ns
        Current time, ns, for the stamp-in-the-past rule.
    tolerance
        Relative slack on the limits (time stamps are rounded to nanoseconds).
    samples_per_segment
        Samples of the interpolated motion per segment for the limit check.

    Returns
    -------
    list of str
        Problems; empty when the message is valid.

    """
    problems: list[str] = []
    wanted = [str(n) for n in joint_names]
    names = list(msg.joint_names)
    if not names:
        problems.append('joint_names is empty')
    if not msg.points:
        problems.append('points is empty')
    if problems:
        return problems
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        problems.append(f'joint names repeated: {repeated}')
    unknown = [n for n in names if n not in wanted]
    if unknown:
        problems.append(f'joint names unknown to the controller: {unknown}')
    missing = [n for n in wanted if n not in names]
    if missing:
        problems.append(f'joints missing (partial goals are refused): {missing}')
    n_joints = len(names)
    stamp_ns = stamp_to_ns(msg.header.stamp)
    last_t = duration_to_seconds(msg.points[-1].time_from_start)
    if stamp_ns != 0:
        if require_zero_stamp:
            problems.append(f'header.stamp is {stamp_ns} ns, not 0 (start on arrival)')
        if now_ns is not None and stamp_ns + int(round(last_t * 1e9)) < int(now_ns):
            problems.append('header.stamp + last time_from_start is in the past')
    last_vel = list(msg.points[-1].velocities)
    if any(not (abs(v) <= _FLOAT_EPS) for v in last_vel):
        problems.append(f'last point velocity is not zero: {last_vel}')
    problems.extend(_point_problems(msg.points, n_joints))
    if problems or missing or unknown:
        return problems
    if limits is not None:
        dof = len(wanted)
        model = [np.asarray(getattr(limits, k), dtype=float).reshape(-1)
                 for k in ('lower', 'upper', 'velocity', 'acceleration')]
        if any(a.shape != (dof,) for a in model):
            problems.append(f'model limits have {model[0].shape[0]} joints, the controller '
                            f'{dof}')
            return problems
        max_velocity = np.minimum(np.broadcast_to(np.asarray(max_velocity, float), (dof,)),
                                  model[2])
        max_acceleration = np.minimum(
            np.broadcast_to(np.asarray(max_acceleration, float), (dof,)), model[3])
        if position_limits is None:
            position_limits = (model[0], model[1])
    problems.extend(_limit_problems(msg, wanted, max_velocity, max_acceleration,
                                    position_limits, tolerance, samples_per_segment))
    return problems


def _limit_problems(msg: JointTrajectory, wanted: list[str], max_velocity, max_acceleration,
                    position_limits, tolerance: float, samples: int) -> list[str]:
    """Position, velocity and acceleration limits over the interpolated motion."""
    dof = len(wanted)
    times, pos, vel, acc = joint_trajectory_arrays(msg, wanted)
    vmax = np.broadcast_to(np.asarray(max_velocity, dtype=float), (dof,))
    amax = np.broadcast_to(np.asarray(max_acceleration, dtype=float), (dof,))
    lower, upper = ur_position_limits(wanted) if position_limits is None else \
        (np.asarray(position_limits[0], dtype=float), np.asarray(position_limits[1], dtype=float))
    problems = []
    slack = 1.0 + tolerance
    outside = np.any(pos < lower - 1e-9, axis=0) | np.any(pos > upper + 1e-9, axis=0)
    if outside.any():
        problems.append('positions outside the joint limits for '
                        f'{[wanted[j] for j in np.flatnonzero(outside)]}')
    has_vel = not np.isnan(vel).any()
    has_acc = has_vel and not np.isnan(acc).any()
    if has_vel and np.any(np.abs(vel) > vmax * slack):
        problems.append(f'point velocity {float(np.max(np.abs(vel) / vmax)):.4f} x the limit')
    if has_acc and np.any(np.abs(acc) > amax * slack):
        problems.append(f'point acceleration {float(np.max(np.abs(acc) / amax)):.4f} x the '
                        'limit')
    if len(times) < 2:
        return problems
    v_s, a_s = _interpolated_derivatives(times, pos, vel if has_vel else None,
                                         acc if has_acc else None, samples)
    rv = float(np.max(np.abs(v_s) / vmax))
    if rv > slack:
        problems.append(f'interpolated velocity reaches {rv:.4f} x the limit')
    if a_s is not None:
        ra = float(np.max(np.abs(a_s) / amax))
        if ra > slack:
            problems.append(f'interpolated acceleration reaches {ra:.4f} x the limit')
    return problems


def _interpolated_derivatives(times: np.ndarray, pos: np.ndarray, vel: np.ndarray | None,
                              acc: np.ndarray | None, samples: int
                              ) -> tuple[np.ndarray, np.ndarray | None]:
    """
    Velocity and acceleration of the controller's segment interpolation, sampled.

    Quintic Hermite segments when points carry velocities and accelerations, cubic Hermite with
    velocities only, linear with positions only (acceleration then undefined: ``None``).
    """
    T = np.diff(times)[:, None, None]                      # (S, 1, 1)
    s = np.linspace(0.0, 1.0, samples)[None, :, None]      # (1, n, 1)
    p0, p1 = pos[:-1, None], pos[1:, None]                 # (S, 1, dof)
    if vel is None:
        return np.broadcast_to((p1 - p0) / T, (T.shape[0], samples, pos.shape[1])), None
    v0, v1 = vel[:-1, None] * T, vel[1:, None] * T         # in segment time units
    if acc is None:
        # cubic Hermite: p(s) = h00 p0 + h10 v0 + h01 p1 + h11 v1
        dp = (6 * s ** 2 - 6 * s) * p0 + (3 * s ** 2 - 4 * s + 1) * v0 \
            + (-6 * s ** 2 + 6 * s) * p1 + (3 * s ** 2 - 2 * s) * v1
        ddp = (12 * s - 6) * p0 + (6 * s - 4) * v0 + (-12 * s + 6) * p1 + (6 * s - 2) * v1
    else:
        a0, a1 = acc[:-1, None] * T ** 2, acc[1:, None] * T ** 2
        # quintic with p, v, a at both ends: coefficients of p(s) = sum c_k s^k
        c1, c2 = v0, 0.5 * a0
        c3 = 10 * (p1 - p0) - 6 * v0 - 4 * v1 - 1.5 * a0 + 0.5 * a1
        c4 = -15 * (p1 - p0) + 8 * v0 + 7 * v1 + 1.5 * a0 - a1
        c5 = 6 * (p1 - p0) - 3 * v0 - 3 * v1 - 0.5 * a0 + 0.5 * a1
        dp = c1 + 2 * c2 * s + 3 * c3 * s ** 2 + 4 * c4 * s ** 3 + 5 * c5 * s ** 4
        ddp = 2 * c2 + 6 * c3 * s + 12 * c4 * s ** 2 + 20 * c5 * s ** 3
    return dp / T, ddp / T ** 2
