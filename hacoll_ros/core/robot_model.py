"""
Kinematic model of a UR arm: joints, limits, link sample points, batched FK and IK.

The planner's state cost, eq. (8) of Zhao & Pan, sums the cost map over points p_mr^nr fixed on
each robot link and moved by the link transforms Tr_0^nr(s). This module provides that model:

* :class:`RobotModel` wraps a pinocchio ``Model`` of a serial 6-joint revolute arm plus

  - the UR driver joint names (``shoulder_pan_joint`` ... ``wrist_3_joint``, with ``tf_prefix``),
  - the pose of the robot's ``base_link`` in the workspace frame (``base_pose``, 4x4),
  - joint limits (:class:`JointLimits`): positions from the URDF (UR: +-2 pi, elbow +-pi),
    velocity pi rad/s, acceleration 5 rad/s^2 (the value ur_moveit_config calls conservative),
  - sample points: spheres placed along each link's axis (see *Sample points* below).

* :meth:`RobotModel.forward` evaluates many configurations at once, shape (..., 6), returning all
  sample points (..., P, 3) and the end-effector (``tool0``) pose (..., 4, 4) in the workspace
  frame. It is vectorized numpy over the pinocchio joint placements (reading poses back from
  pinocchio per configuration costs ~10-20 us each; the batch costs well under 1 us per
  configuration). Tests check it against pinocchio per configuration and against UR's DH table.
* :meth:`RobotModel.ik` is damped least squares on pinocchio's frame Jacobian with seeded random
  restarts inside the joint limits; it returns an :class:`IkResult` with a status.

Models: :meth:`RobotModel.from_name` builds ``ur5e`` (the default) programmatically from UR's
published DH parameters (a URDF string in the CB3 link layout of example-robot-data, real link
offsets along the joint axes: shoulder 0.138 m, elbow -0.131 m); ``ur3``, ``ur5`` and ``ur10``
load the example-robot-data URDFs. :meth:`RobotModel.from_urdf` takes a URDF file path or the XML
string that the UR driver publishes on ``/robot_description``.

Sample points
-------------
For each moving joint i the link it carries is modelled as a chain of capsules in joint i's
frame: from the joint origin to the next joint origin (or to the end-effector frame for the last
joint), split into an "arm" leg perpendicular to the next joint's axis followed by an "offset"
leg along that axis (so UR links follow the real tube layout instead of a diagonal). Sphere
centres are placed along each leg with spacing <= ``SampleOptions.spacing`` (m) and carry the
leg's radius; ``surface_points`` > 0 adds that many points per centre on the capsule surface.
The static base (below the shoulder joint) carries no points: it never moves and sits on the
table. Each point keeps its radius (``point_radii``) so collision checks can grow obstacles.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from hacoll_ros.core.errors import ConfigError

try:  # pinocchio is a hard dependency of the planner, imported once here
    import pinocchio as pin
except ImportError as exc:  # pragma: no cover - the venv always has it
    raise ImportError('hacoll_ros.core.robot_model needs pinocchio (pip install pin)') from exc

LOG = logging.getLogger(__name__)

#: UR driver joint names, in driver order (prefixed by ``tf_prefix``).
UR_JOINT_NAMES = ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint',
                  'wrist_1_joint', 'wrist_2_joint', 'wrist_3_joint')

#: UR DH parameters (d1, a2, a3, d4, d5, d6), metres; alpha = (pi/2, 0, 0, pi/2, -pi/2, 0).
UR_DH = {
    'ur3': (0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819),
    'ur5': (0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823),
    'ur10': (0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922),
    'ur3e': (0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921),
    'ur5e': (0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996),
    'ur10e': (0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655),
    'ur16e': (0.1807, -0.4784, -0.36, 0.17415, 0.11985, 0.11655),
}
UR_DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)

#: Link offsets along the joint axes for generated models (shoulder, elbow), metres.
_UR_OFFSETS = {'ur5e': (0.138, 0.131)}

#: example-robot-data URDF of each bundled CB3 model.
_ERD_URDF = {'ur3': 'ur3_robot.urdf', 'ur5': 'ur5_robot.urdf', 'ur10': 'ur10_robot.urdf'}

#: Default capsule radii (m) of the links carried by joints 1..6 (UR5e-sized).
DEFAULT_LINK_RADII = (0.075, 0.065, 0.055, 0.047, 0.047, 0.045)

UR_VELOCITY_LIMIT = math.pi  # rad/s, every joint (Universal_Robots_ROS2_Description)
UR_ACCELERATION_LIMIT = 5.0  # rad/s^2, ur_moveit_config's conservative choice


def example_robot_data_dir() -> Path:
    """Directory of the UR URDFs shipped by example-robot-data (cmeel prefix)."""
    base = Path(pin.__file__).resolve()
    while base.name != 'cmeel.prefix' and base.parent != base:
        base = base.parent
    if base.name != 'cmeel.prefix':  # not a cmeel install: look beside the interpreter
        import sys
        base = Path(sys.prefix) / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}' \
            / 'site-packages' / 'cmeel.prefix'
    return base / 'share' / 'example-robot-data' / 'robots' / 'ur_description' / 'urdf'


def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """Rotation matrix of fixed-axis roll, pitch, yaw (URDF convention), shape (3, 3)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
        math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def pose_matrix(xyz: Sequence[float], rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Homogeneous transform (4, 4) from a translation (m) and fixed-axis rpy (rad)."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = np.asarray(xyz, dtype=float).reshape(3)
    return T


def pose_from_xyz_quat(pose: Sequence[float]) -> np.ndarray:
    """Homogeneous transform (4, 4) from ``x y z qx qy qz qw`` (m; quaternion normalized here)."""
    arr = np.asarray(pose, dtype=float).reshape(-1)
    if arr.shape != (7,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f'a pose needs 7 finite numbers x y z qx qy qz qw, got {pose!r}')
    q = arr[3:]
    n = float(np.linalg.norm(q))
    if n < 1e-9:
        raise ConfigError('pose quaternion has zero length')
    x, y, z, w = q / n
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = arr[:3]
    return T


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Return the unit quaternion ``qx qy qz qw`` (w >= 0) of a rotation matrix (3, 3)."""
    q = pin.Quaternion(np.asarray(R, dtype=float)[:3, :3]).coeffs()  # x y z w
    q = np.asarray(q, dtype=float)
    return -q if q[3] < 0 else q


def dh_forward_kinematics(dh: Sequence[float], q: np.ndarray,
                          alpha: Sequence[float] = UR_DH_ALPHA) -> np.ndarray:
    """
    UR forward kinematics from the standard DH table: ``tool0`` in the DH ``base`` frame.

    Parameters
    ----------
    dh
        (d1, a2, a3, d4, d5, d6) in metres, as in :data:`UR_DH`.
    q
        Joint angles, rad, shape (6,).
    alpha
        Link twists alpha1..alpha6, rad; default :data:`UR_DH_ALPHA` (the UR family's).

    Returns
    -------
    numpy.ndarray
        Transform (4, 4). UR's ``base`` frame is ``base_link`` rotated by pi about z.

    """
    d1, a2, a3, d4, d5, d6 = dh
    d = (d1, 0.0, 0.0, d4, d5, d6)
    a = (0.0, a2, a3, 0.0, 0.0, 0.0)
    T = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(alpha[i]), math.sin(alpha[i])
        T = T @ np.array([[ct, -st * ca, st * sa, a[i] * ct],
                          [st, ct * ca, -ct * sa, a[i] * st],
                          [0.0, sa, ca, d[i]],
                          [0.0, 0.0, 0.0, 1.0]])
    return T


def generated_ur_urdf(name: str = 'ur5e') -> str:
    """
    URDF string of a UR arm built from :data:`UR_DH` (CB3 link layout, real offsets).

    The joint frames follow example-robot-data's ur5_robot.urdf: the shoulder-lift and elbow
    origins carry the link offsets along the joint axes, and the wrist-2 origin the remainder
    of d4, so ``tool0`` equals the DH kinematics (with UR's ``base`` = ``base_link`` rotated by
    pi about z). Only kinematics: no meshes, no inertias beyond what the parser needs.
    """
    if name not in _UR_OFFSETS:
        raise ConfigError(f'no generated model for {name!r}; known: {sorted(_UR_OFFSETS)}')
    d1, a2, a3, d4, d5, d6 = UR_DH[name]
    shoulder, elbow = _UR_OFFSETS[name]
    hp = math.pi / 2
    tau = 2 * math.pi
    joints = [
        ('shoulder_pan_joint', 'base_link', 'shoulder_link', (0, 0, d1), (0, 0, 0), '0 0 1', tau),
        ('shoulder_lift_joint', 'shoulder_link', 'upper_arm_link', (0, shoulder, 0), (0, hp, 0),
         '0 1 0', tau),
        ('elbow_joint', 'upper_arm_link', 'forearm_link', (0, -elbow, -a2), (0, 0, 0), '0 1 0',
         math.pi),
        ('wrist_1_joint', 'forearm_link', 'wrist_1_link', (0, 0, -a3), (0, hp, 0), '0 1 0', tau),
        ('wrist_2_joint', 'wrist_1_link', 'wrist_2_link', (0, d4 - shoulder + elbow, 0),
         (0, 0, 0), '0 0 1', tau),
        ('wrist_3_joint', 'wrist_2_link', 'wrist_3_link', (0, 0, d5), (0, 0, 0), '0 1 0', tau),
    ]
    link_names = ['base_link'] + [j[2] for j in joints] + ['tool0']
    parts = [f'<robot name="{name}">']
    for ln in link_names:
        parts.append(f'<link name="{ln}"><inertial><mass value="1.0"/><origin xyz="0 0 0"/>'
                     '<inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>'
                     '</inertial></link>')
    for jn, parent, child, xyz, rpy, axis, lim in joints:
        parts.append(
            f'<joint name="{jn}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz[0]!r} {xyz[1]!r} {xyz[2]!r}" '
            f'rpy="{rpy[0]!r} {rpy[1]!r} {rpy[2]!r}"/><axis xyz="{axis}"/>'
            f'<limit effort="150" lower="{-lim!r}" upper="{lim!r}" '
            f'velocity="{UR_VELOCITY_LIMIT!r}"/></joint>')
    parts.append(f'<joint name="wrist_3_link-tool0_fixed_joint" type="fixed">'
                 f'<parent link="wrist_3_link"/><child link="tool0"/>'
                 f'<origin xyz="0 {d6!r} 0" rpy="{-hp!r} 0 0"/></joint>')
    parts.append('</robot>')
    return '\n'.join(parts)


@dataclass(frozen=True)
class SampleOptions:
    """
    How the points p_mr^nr of eq. (8) are placed on the links.

    Parameters
    ----------
    spacing
        Largest distance between neighbouring sphere centres along a link axis, metres.
    link_radii
        Capsule radius of the link carried by each joint, metres (one per joint).
    surface_points
        Extra points per centre on the capsule surface (0 = centres only).
    tool_length
        Extra capsule beyond the end-effector frame along its z axis (a gripper), metres.
    tool_radius
        Radius of that tool capsule, metres.

    """

    spacing: float = 0.06
    link_radii: tuple[float, ...] = DEFAULT_LINK_RADII
    surface_points: int = 0
    tool_length: float = 0.0
    tool_radius: float = 0.04

    def __post_init__(self) -> None:
        if not (np.isfinite(self.spacing) and self.spacing > 0.0):
            raise ConfigError(f'sample spacing must be > 0 m, got {self.spacing!r}')
        radii = tuple(float(r) for r in self.link_radii)
        if not radii or any(not (np.isfinite(r) and r >= 0.0) for r in radii):
            raise ConfigError(f'link radii must be >= 0 m, got {self.link_radii!r}')
        object.__setattr__(self, 'link_radii', radii)
        if int(self.surface_points) < 0:
            raise ConfigError('surface_points must be >= 0')
        object.__setattr__(self, 'surface_points', int(self.surface_points))
        if not (np.isfinite(self.tool_length) and self.tool_length >= 0.0):
            raise ConfigError('tool_length must be >= 0 m')
        if not (np.isfinite(self.tool_radius) and self.tool_radius >= 0.0):
            raise ConfigError('tool_radius must be >= 0 m')


@dataclass(frozen=True)
class JointLimits:
    """Joint limits: positions (rad, (dof,)), velocity (rad/s, (dof,)), acceleration (rad/s^2)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    def __post_init__(self) -> None:
        arrays = {}
        for name in ('lower', 'upper', 'velocity', 'acceleration'):
            arr = np.asarray(getattr(self, name), dtype=float).reshape(-1).copy()
            if not np.all(np.isfinite(arr)):
                raise ConfigError(f'joint limit {name} must be finite, got {arr}')
            arr.setflags(write=False)
            arrays[name] = arr
        n = arrays['lower'].shape[0]
        if any(a.shape != (n,) for a in arrays.values()):
            raise ConfigError('joint limit arrays must all have one value per joint')
        if np.any(arrays['upper'] <= arrays['lower']):
            raise ConfigError('joint upper limits must exceed lower limits')
        if np.any(arrays['velocity'] <= 0) or np.any(arrays['acceleration'] <= 0):
            raise ConfigError('velocity and acceleration limits must be > 0')
        for name, arr in arrays.items():
            object.__setattr__(self, name, arr)

    def within(self, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Mask (...,) of configurations (..., dof) inside the position limits."""
        q = np.asarray(q, dtype=float)
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)


@dataclass(frozen=True)
class IkOptions:
    """
    Damped least-squares IK settings.

    Parameters
    ----------
    max_iterations
        Iterations per restart.
    restarts
        Random restarts after the seeds (uniform inside the joint limits).
    solutions
        With a ``reference``, stop after this many solutions and return the nearest one.
    damping
        DLS damping lambda (dimensionless; on m and rad errors).
    step
        Gain on each Newton step (0, 1].
    position_tolerance
        Success threshold on the position error, metres.
    orientation_tolerance
        Success threshold on the rotation error (angle), rad.

    """

    max_iterations: int = 200
    restarts: int = 12
    solutions: int = 4
    damping: float = 1e-3
    step: float = 1.0
    position_tolerance: float = 1e-5
    orientation_tolerance: float = 1e-4

    def __post_init__(self) -> None:
        if self.max_iterations < 1 or self.restarts < 0 or self.solutions < 1:
            raise ConfigError('IK needs max_iterations >= 1, restarts >= 0, solutions >= 1')
        if not (self.damping >= 0 and 0 < self.step <= 1):
            raise ConfigError('IK damping must be >= 0 and step in (0, 1]')
        if not (self.position_tolerance > 0 and self.orientation_tolerance > 0):
            raise ConfigError('IK tolerances must be > 0')


@dataclass(frozen=True)
class IkResult:
    """
    Outcome of :meth:`RobotModel.ik`.

    ``status`` is ``'solved'`` or ``'no_solution'``; ``q`` the best configuration found (rad,
    inside the limits) even when not solved; errors in metres and radians.
    """

    status: str
    q: np.ndarray
    position_error: float
    orientation_error: float
    iterations: int
    attempts: int

    @property
    def success(self) -> bool:
        """Return True when the pose was reached within the tolerances."""
        return self.status == 'solved'


_AXIS_BY_TYPE = {'JointModelRX': (1.0, 0.0, 0.0), 'JointModelRY': (0.0, 1.0, 0.0),
                 'JointModelRZ': (0.0, 0.0, 1.0)}


def _joint_axis(joint) -> np.ndarray:
    short = joint.shortname()
    if short in _AXIS_BY_TYPE:
        return np.array(_AXIS_BY_TYPE[short])
    if short == 'JointModelRevoluteUnaligned':
        axis = np.asarray(joint.axis, dtype=float)
        return axis / np.linalg.norm(axis)
    raise ConfigError(f'only revolute joints with one DOF are supported, got {short}')


def _frame_to_z(axis: np.ndarray) -> np.ndarray:
    """Rotation C with C @ z = axis (so a rotation about ``axis`` is C Rz C^T)."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


@dataclass(frozen=True, eq=False)
class _ChainGeometry:
    """
    Constant arrays of the vectorized FK, derived from the pinocchio model.

    Every joint frame is re-expressed as ``F'_i = F_i C_i`` with its axis along z, so that the
    chain is ``F'_i = F'_{i-1} N_i Rz(q_i)`` with constant ``N_i = C_{i-1}^T M_i C_i``.
    """

    C: np.ndarray            # (6, 3, 3) axis alignment of each joint frame
    n_rot: np.ndarray        # (6, 3, 3) rotation of N_i
    n_trans: np.ndarray      # (6, 3) translation of N_i
    ee_rot: np.ndarray       # (3, 3) ee frame in the aligned frame of its joint
    ee_trans: np.ndarray     # (3,)
    ee_joint: int            # 0-based index of the joint carrying the ee frame
    ee_rot_orig: np.ndarray  # (3, 3) ee frame in its (original) joint frame
    ee_trans_orig: np.ndarray


class RobotModel:
    """
    A serial 6-joint revolute arm with workspace base pose, limits and sample points.

    Parameters
    ----------
    model
        pinocchio model; its universe frame is the robot's ``base_link``.
    name
        Label (``ur5e``, ``ur5``, a URDF robot name).
    tf_prefix
        Prefix of the UR driver joint and frame names.
    base_pose
        Pose of the model's universe (``base_link``) in the workspace frame, (4, 4).
    ee_frame
        Name of the end-effector frame in the model (default ``tool0``; prefixed names work).
    limits
        Joint limits; ``None`` takes positions from the model and UR velocity/acceleration.
    sample_options
        Placement of the eq. (8) sample points.

    """

    def __init__(self, model: 'pin.Model', *, name: str = 'robot', tf_prefix: str = '',
                 base_pose: np.ndarray | None = None, ee_frame: str = 'tool0',
                 limits: JointLimits | None = None,
                 sample_options: SampleOptions | None = None) -> None:
        if model.nq != 6 or model.nv != 6 or model.njoints != 7:
            raise ConfigError(f'expected a 6-joint arm, model has nq={model.nq} '
                              f'njoints={model.njoints - 1}')
        for i in range(1, model.njoints):
            if model.parents[i] != i - 1:
                raise ConfigError('the model must be a serial chain')
        self.model = model
        self.data = model.createData()
        self.name = str(name)
        self.tf_prefix = str(tf_prefix)
        base = np.eye(4) if base_pose is None else np.asarray(base_pose, dtype=float)
        if base.shape != (4, 4) or not np.all(np.isfinite(base)):
            raise ConfigError('base_pose must be a finite 4x4 transform')
        self.base_pose = base.copy()
        self.base_pose.setflags(write=False)
        self._base_inv = np.linalg.inv(base)
        model_names = list(model.names)[1:]
        # UR driver names: take the model's, adding tf_prefix where it is not there yet.
        self.joint_names = tuple(n if n.startswith(self.tf_prefix) else self.tf_prefix + n
                                 for n in model_names)
        self.ee_frame = self._find_frame(ee_frame)
        self.ee_frame_id = model.getFrameId(self.ee_frame)
        lower = np.asarray(model.lowerPositionLimit, dtype=float)
        upper = np.asarray(model.upperPositionLimit, dtype=float)
        if limits is None:
            tau = 2 * math.pi
            lower = np.where(np.isfinite(lower) & (lower > -1e10), lower, -tau)
            upper = np.where(np.isfinite(upper) & (upper < 1e10), upper, tau)
            limits = JointLimits(lower, upper, np.full(6, UR_VELOCITY_LIMIT),
                                 np.full(6, UR_ACCELERATION_LIMIT))
        if limits.lower.shape != (6,):
            raise ConfigError('joint limits must have 6 entries')
        self.limits = limits
        self.sample_options = sample_options or SampleOptions()
        self._geom = self._chain_geometry()
        self._terms = tuple(self._sparse_terms(self._geom.n_rot[i], self._geom.n_trans[i])
                            for i in range(6))
        self.point_link, self.point_radii = self._sample_points()

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_name(cls, name: str = 'ur5e', **kwargs) -> 'RobotModel':
        """Built-in model: ``ur5e`` (generated from DH) or ``ur3``/``ur5``/``ur10`` (URDFs)."""
        key = str(name).lower()
        if key in _UR_OFFSETS:
            model = pin.buildModelFromXML(generated_ur_urdf(key))
        elif key in _ERD_URDF:
            path = example_robot_data_dir() / _ERD_URDF[key]
            if not path.exists():
                raise ConfigError(f'URDF of {key} not found at {path}')
            model = pin.buildModelFromUrdf(str(path))
        else:
            raise ConfigError(f'unknown robot model {name!r}: use ur5e, ur3, ur5, ur10 or a '
                              'URDF path')
        return cls(model, name=key, **kwargs)

    @classmethod
    def from_urdf(cls, urdf: str | Path, **kwargs) -> 'RobotModel':
        """Model from a URDF file path or an XML string (as ``/robot_description`` carries)."""
        text = str(urdf)
        try:
            if text.lstrip().startswith('<'):
                model = pin.buildModelFromXML(text)
            else:
                if not Path(text).is_file():
                    raise ConfigError(f'URDF file {text} does not exist')
                model = pin.buildModelFromUrdf(text)
        except ConfigError:
            raise
        except Exception as exc:  # noqa: BLE001 - pinocchio raises plain errors on bad XML
            raise ConfigError(f'cannot parse URDF: {exc}') from None
        kwargs.setdefault('name', model.name or 'urdf')
        return cls(cls._strip_to_arm(model, kwargs.get('tf_prefix', '')), **kwargs)

    @classmethod
    def from_spec(cls, spec: str, **kwargs) -> 'RobotModel':
        """``from_name`` for a known model name, else ``from_urdf`` (path or XML)."""
        if str(spec).lower() in _UR_OFFSETS or str(spec).lower() in _ERD_URDF:
            return cls.from_name(spec, **kwargs)
        return cls.from_urdf(spec, **kwargs)

    @classmethod
    def from_scene(cls, scene, **kwargs) -> 'RobotModel':
        """Model of a :class:`hacoll_ros.core.scene.Scene` (model, tf_prefix, base pose)."""
        kwargs.setdefault('tf_prefix', scene.robot_tf_prefix)
        kwargs.setdefault('base_pose', pose_matrix(scene.robot_base_xyz, scene.robot_base_rpy))
        return cls.from_spec(scene.robot_model, **kwargs)

    @staticmethod
    def _strip_to_arm(model: 'pin.Model', tf_prefix: str) -> 'pin.Model':
        """Lock every joint that is not one of the six UR joints (e.g. a gripper)."""
        if model.nq == 6:
            return model
        wanted = {tf_prefix + n for n in UR_JOINT_NAMES} | set(UR_JOINT_NAMES)
        lock = [i for i in range(1, model.njoints) if model.names[i] not in wanted]
        if not lock:
            return model
        return pin.buildReducedModel(model, lock, pin.neutral(model))

    def _find_frame(self, ee_frame: str) -> str:
        for cand in (self.tf_prefix + ee_frame, ee_frame):
            if self.model.existFrame(cand):
                return cand
        # fall back to the last frame attached to the last joint
        last = [f.name for f in self.model.frames if f.parentJoint == self.model.njoints - 1]
        if not last:
            raise ConfigError(f'end-effector frame {ee_frame!r} not in the model')
        LOG.warning('frame %r not found, using %r as end effector', ee_frame, last[-1])
        return last[-1]

    def _chain_geometry(self) -> _ChainGeometry:
        m = self.model
        C = np.stack([_frame_to_z(_joint_axis(m.joints[i])) for i in range(1, 7)])
        n_rot = np.empty((6, 3, 3))
        n_trans = np.empty((6, 3))
        for i in range(6):
            prev_t = np.eye(3) if i == 0 else C[i - 1].T
            M = m.jointPlacements[i + 1]
            n_rot[i] = prev_t @ M.rotation @ C[i]
            n_trans[i] = prev_t @ M.translation
        frame = m.frames[self.ee_frame_id]
        ee_joint = int(frame.parentJoint) - 1
        if ee_joint < 0:
            raise ConfigError('end-effector frame is not on a moving joint')
        rot = np.array(frame.placement.rotation)
        trans = np.array(frame.placement.translation)
        return _ChainGeometry(C=C, n_rot=n_rot, n_trans=n_trans,
                              ee_rot=C[ee_joint].T @ rot, ee_trans=C[ee_joint].T @ trans,
                              ee_joint=ee_joint, ee_rot_orig=rot, ee_trans_orig=trans)

    def _sample_points(self) -> tuple[np.ndarray, np.ndarray]:
        opts = self.sample_options
        g = self._geom
        radii = list(opts.link_radii) + [opts.link_radii[-1]] * (6 - len(opts.link_radii))
        per_joint: list[list[np.ndarray]] = [[] for _ in range(6)]
        per_radius: list[list[float]] = [[] for _ in range(6)]

        def add_leg(joint: int, a: np.ndarray, b: np.ndarray, r: float) -> None:
            length = float(np.linalg.norm(b - a))
            count = max(1, int(math.ceil(length / opts.spacing - 1e-9))) + 1 if length > 1e-9 \
                else 1
            for s in np.linspace(0.0, 1.0, count):
                per_joint[joint].append(a + s * (b - a))
                per_radius[joint].append(r)

        m = self.model
        for j in range(6):
            if j < 5:
                t = np.asarray(m.jointPlacements[j + 2].translation, dtype=float)
                # next joint's axis in frame j
                axis = np.asarray(m.jointPlacements[j + 2].rotation) @ self._axis(j + 2)
                along = float(t @ axis) * axis
                corner = t - along
                add_leg(j, np.zeros(3), corner, radii[j])
                if np.linalg.norm(along) > 1e-9:
                    add_leg(j, corner, t, radii[j])
            else:
                add_leg(j, np.zeros(3), g.ee_trans_orig if g.ee_joint == 5 else np.zeros(3),
                        radii[j])
        if opts.tool_length > 0:
            z = g.ee_rot_orig[:, 2]
            add_leg(g.ee_joint, g.ee_trans_orig, g.ee_trans_orig + opts.tool_length * z,
                    opts.tool_radius)
        # de-duplicate coincident centres within a joint, add surface points
        locals_: list[np.ndarray] = []
        link_idx, point_r = [], []
        for j in range(6):
            pts = np.asarray(per_joint[j], dtype=float).reshape(-1, 3)
            rs = np.asarray(per_radius[j], dtype=float)
            keep = np.ones(len(pts), dtype=bool)
            for a in range(len(pts)):
                if keep[a]:
                    close = np.linalg.norm(pts[a + 1:] - pts[a], axis=1) < 1e-6
                    keep[a + 1:] &= ~close
            pts, rs = pts[keep], rs[keep]
            if opts.surface_points and len(pts):
                pts, rs = self._add_surface(pts, rs, opts.surface_points)
            locals_.append(pts)
            link_idx.extend([j] * len(pts))
            point_r.extend(rs.tolist())
        self._points_local = tuple(locals_)
        # One GEMM moves every point: world[n, a, p] = sum_{j, b} F[n, a, j, b] S[j, b, p] with
        # F[n, a, j] = [R'_j[a, :], p_j[a]] (aligned frames) and S the local points (aligned).
        total = sum(len(x) for x in locals_)
        S = np.zeros((6, 4, total))
        col = 0
        for j, loc in enumerate(locals_):
            k = len(loc)
            S[j, :3, col:col + k] = (g.C[j].T @ loc.T)
            S[j, 3, col:col + k] = 1.0
            col += k
        self._select = S.reshape(24, total)
        link = np.asarray(link_idx, dtype=int)
        radii_arr = np.asarray(point_r, dtype=float)
        link.setflags(write=False)
        radii_arr.setflags(write=False)
        return link, radii_arr

    def _axis(self, joint_index: int) -> np.ndarray:
        return _joint_axis(self.model.joints[joint_index])

    @staticmethod
    def _add_surface(pts: np.ndarray, rs: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        if len(pts) > 1:
            d = pts[-1] - pts[0]
        else:
            d = np.array([0.0, 0.0, 1.0])
        d = d / (np.linalg.norm(d) or 1.0)
        u = np.cross(d, [1.0, 0.0, 0.0])
        if np.linalg.norm(u) < 1e-6:
            u = np.cross(d, [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(d, u)
        ang = 2 * np.pi * np.arange(n) / n
        ring = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v  # (n, 3)
        surf = pts[:, None, :] + rs[:, None, None] * ring[None]
        all_pts = np.concatenate([pts, surf.reshape(-1, 3)])
        all_r = np.concatenate([rs, np.zeros(len(pts) * n)])
        return all_pts, all_r

    # -- properties -------------------------------------------------------------------------
    @property
    def dof(self) -> int:
        """Return the number of joints (6)."""
        return 6

    @property
    def num_points(self) -> int:
        """Return the number P of sample points."""
        return int(self.point_link.shape[0])

    @property
    def points_local(self) -> tuple[np.ndarray, ...]:
        """Sample points of each joint's link in that joint's frame, metres, ((n_i, 3), ...)."""
        return self._points_local

    # -- kinematics -------------------------------------------------------------------------
    def _check_q(self, q: np.ndarray) -> np.ndarray:
        arr = np.asarray(q, dtype=float)
        if arr.shape[-1:] != (6,):
            raise ConfigError(f'configurations must have shape (..., 6), got {arr.shape}')
        return arr

    def _frames(self, qf: np.ndarray) -> tuple[list, list]:
        """
        Aligned joint frames of configurations (n, 6), coordinate-major.

        Returns ``cols[i] = (c0, c1, c2)`` (the rotation columns of joint i, each (3, n)) and
        ``pos[i]`` (3, n). The constant placements of UR-like models are signed permutations, so
        ``A = R_prev N_i`` is built from the few nonzero entries of N_i (``_terms``): a few
        multiply-adds of (3, n) rows per joint and no BLAS call (OpenBLAS threading is slower
        than the work for these sizes on a shared 2-core machine).
        """
        cs = np.ascontiguousarray(np.cos(qf).T)    # (6, n)
        sn = np.ascontiguousarray(np.sin(qf).T)
        Rb = self.base_pose[:3, :3]
        pb = self.base_pose[:3, 3]
        prev = [Rb[:, 0:1], Rb[:, 1:2], Rb[:, 2:3]]   # constant (3, 1) columns
        p_prev = pb[:, None]
        cols: list = []
        pos: list = []
        for i in range(6):
            rot_terms, trans_terms = self._terms[i]
            c = cs[i]
            s_ = sn[i]
            # A_k = sum_j prev_j N[j, k];  R'_i = A Rz(q): (c A0 + s A1, c A1 - s A0, A2)
            r0 = None
            r1 = None
            for j, coef in rot_terms[0]:
                t0 = (coef * c) * prev[j]
                t1 = (coef * s_) * prev[j]
                r0 = t0 if r0 is None else r0 + t0
                r1 = -t1 if r1 is None else r1 - t1
            for j, coef in rot_terms[1]:
                t0 = (coef * s_) * prev[j]
                t1 = (coef * c) * prev[j]
                r0 = t0 if r0 is None else r0 + t0
                r1 = t1 if r1 is None else r1 + t1
            r2 = None
            for j, coef in rot_terms[2]:
                t2 = prev[j] * coef
                r2 = t2 if r2 is None else r2 + t2
            p_i = p_prev
            for j, coef in trans_terms:
                p_i = p_i + prev[j] * coef
            prev = [r0, r1, r2]
            p_prev = p_i
            cols.append((r0, r1, r2))
            pos.append(p_i)
        return cols, pos

    @staticmethod
    def _sparse_terms(N: np.ndarray, t: np.ndarray) -> tuple:
        rot = tuple(tuple((j, float(N[j, k])) for j in range(3) if abs(N[j, k]) > 1e-12)
                    for k in range(3))
        trans = tuple((j, float(t[j])) for j in range(3) if abs(t[j]) > 1e-15)
        return rot, trans

    def joint_frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Joint frames (pinocchio's ``oMi``) in the workspace for configurations (..., 6).

        Returns
        -------
        R, p
            Rotations (..., 6, 3, 3) and origins (..., 6, 3), metres.

        """
        q = self._check_q(q)
        lead = q.shape[:-1]
        qf = q.reshape(-1, 6)
        cols, pos = self._frames(qf)
        n = qf.shape[0]
        cols = [[np.broadcast_to(v, (3, n)) for v in c] for c in cols]
        pos = [np.broadcast_to(v, (3, n)) for v in pos]
        R_al = np.stack([np.stack(c, axis=-1) for c in cols], axis=0)   # (6, 3, n, 3)
        R_al = R_al.transpose(2, 0, 1, 3)                                 # (n, 6, 3, 3)
        R = R_al @ self._geom.C.transpose(0, 2, 1)
        p = np.stack(pos, axis=0).transpose(2, 0, 1)                      # (n, 6, 3)
        return R.reshape(lead + (6, 3, 3)), np.ascontiguousarray(p).reshape(lead + (6, 3))

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Batched FK: sample points and end-effector pose in the workspace frame.

        Parameters
        ----------
        q
            Joint configurations, rad, shape (..., 6).

        Returns
        -------
        points
            All sample points, metres, shape (..., P, 3), grouped by link (``point_link``).
        ee
            End-effector (``ee_frame``) poses, shape (..., 4, 4).

        """
        q = self._check_q(q)
        lead = q.shape[:-1]
        cols, pos = self._frames(q.reshape(-1, 6))
        points = self._points_xyz(cols, pos).transpose(1, 2, 0)
        return (points.reshape(lead + (self.num_points, 3)),
                self._ee_from_frames(cols, pos).reshape(lead + (4, 4)))

    def sample_points(self, q: np.ndarray) -> np.ndarray:
        """Sample points (..., P, 3), metres, of configurations (..., 6)."""
        q = self._check_q(q)
        cols, pos = self._frames(q.reshape(-1, 6))
        pts = self._points_xyz(cols, pos).transpose(1, 2, 0)
        return pts.reshape(q.shape[:-1] + (self.num_points, 3))

    def sample_points_xyz(self, q: np.ndarray) -> np.ndarray:
        """
        Sample points in coordinate-major layout (3, n, P) for configurations (n, 6).

        The fastest form for cost lookups (no transpose): ``[a]`` is coordinate ``a`` of every
        point, (n, P).
        """
        cols, pos = self._frames(self._check_q(q).reshape(-1, 6))
        return self._points_xyz(cols, pos)

    def ee_pose(self, q: np.ndarray) -> np.ndarray:
        """End-effector poses (..., 4, 4) of configurations (..., 6) in the workspace frame."""
        q = self._check_q(q)
        cols, pos = self._frames(q.reshape(-1, 6))
        return self._ee_from_frames(cols, pos).reshape(q.shape[:-1] + (4, 4))

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """End-effector positions (..., 3), metres, of configurations (..., 6)."""
        return self.ee_pose(q)[..., :3, 3]

    _CHUNK = 1024  # GEMM rows per call: below OpenBLAS's threading threshold

    def _points_xyz(self, cols: list, pos: list) -> np.ndarray:
        n = cols[-1][0].shape[1]
        # G[a, n, j, b] = [c0 c1 c2 p] of joint j; world[a, n, :] = G[a, n] (24) @ S (24, P)
        G = np.empty((3, n, 6, 4))
        for j in range(6):
            for k in range(3):
                G[:, :, j, k] = cols[j][k]
            G[:, :, j, 3] = pos[j]
        flat = G.reshape(3 * n, 24)
        P = self._select.shape[1]
        out = np.empty((3 * n, P))
        for r in range(0, 3 * n, self._CHUNK):
            np.matmul(flat[r:r + self._CHUNK], self._select, out=out[r:r + self._CHUNK])
        return out.reshape(3, n, P)

    def _ee_from_frames(self, cols: list, pos: list) -> np.ndarray:
        g = self._geom
        j = g.ee_joint
        c = cols[j]
        n = cols[-1][0].shape[1]
        T = np.zeros((n, 4, 4))
        for k in range(3):
            col = c[0] * g.ee_rot[0, k] + c[1] * g.ee_rot[1, k] + c[2] * g.ee_rot[2, k]
            T[:, :3, k] = col.T
        T[:, :3, 3] = (pos[j] + c[0] * g.ee_trans[0] + c[1] * g.ee_trans[1]
                       + c[2] * g.ee_trans[2]).T
        T[:, 3, 3] = 1.0
        return T

    def ee_pose_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """End-effector pose (4, 4) of one configuration through pinocchio (reference FK)."""
        q = self._check_q(q).reshape(6)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.base_pose @ self.data.oMf[self.ee_frame_id].homogeneous

    def joint_frames_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """Joint frames (6, 4, 4) of one configuration through pinocchio (reference FK)."""
        q = self._check_q(q).reshape(6)
        pin.forwardKinematics(self.model, self.data, q)
        return np.stack([self.base_pose @ self.data.oMi[i].homogeneous for i in range(1, 7)])

    # -- inverse kinematics -----------------------------------------------------------------
    def ik(self, target: np.ndarray, seeds: np.ndarray | Sequence[np.ndarray] | None = None,
           rng: np.random.Generator | None = None, options: IkOptions | None = None,
           reference: np.ndarray | None = None) -> IkResult:
        """
        Joint configuration placing the end effector at ``target``.

        Parameters
        ----------
        target
            Desired end-effector pose in the workspace frame: (4, 4) or ``x y z qx qy qz qw``.
        seeds
            Initial guesses (rad), (6,) or (S, 6), tried first in order.
        rng
            Generator of the random restarts (inside the joint limits). ``None`` allows only
            the seeds (deterministic).
        options
            Iteration limits and tolerances.
        reference
            Among the solutions found (up to ``options.solutions``), return the one closest
            to this configuration (rad, L1); without it the first solution is returned.

        Returns
        -------
        IkResult
            ``status`` ``'solved'`` or ``'no_solution'``.

        """
        opts = options or IkOptions()
        T = np.asarray(target, dtype=float)
        if T.shape == (7,):
            T = pose_from_xyz_quat(T)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError('IK target must be a finite 4x4 pose or x y z qx qy qz qw')
        target_model = pin.SE3(self._base_inv @ T)
        seed_list: list[np.ndarray] = []
        if seeds is not None:
            s = np.asarray(seeds, dtype=float).reshape(-1, 6)
            seed_list.extend(np.clip(s, self.limits.lower, self.limits.upper))
        if not seed_list:
            seed_list.append(np.zeros(6))
        n_random = opts.restarts if rng is not None else 0
        best: tuple[float, np.ndarray, float, float] | None = None
        solutions: list[np.ndarray] = []
        total_iters = 0
        attempts = 0
        for k in range(len(seed_list) + n_random):
            q0 = seed_list[k] if k < len(seed_list) else \
                rng.uniform(self.limits.lower, self.limits.upper)
            attempts += 1
            q, perr, rerr, iters = self._dls(q0, target_model, opts)
            total_iters += iters
            score = perr + 0.1 * rerr
            if best is None or score < best[0]:
                best = (score, q, perr, rerr)
            if perr <= opts.position_tolerance and rerr <= opts.orientation_tolerance:
                solutions.append(q)
                if reference is None or len(solutions) >= opts.solutions:
                    break
        if solutions:
            if reference is not None:
                ref = np.asarray(reference, dtype=float).reshape(6)
                q = min(solutions, key=lambda s: float(np.abs(s - ref).sum()))
            else:
                q = solutions[0]
            perr, rerr = self._pose_error(q, target_model)
            return IkResult('solved', q, perr, rerr, total_iters, attempts)
        assert best is not None
        return IkResult('no_solution', best[1], best[2], best[3], total_iters, attempts)

    def _pose_error(self, q: np.ndarray, target: 'pin.SE3') -> tuple[float, float]:
        pin.framesForwardKinematics(self.model, self.data, q)
        err = pin.log6(self.data.oMf[self.ee_frame_id].actInv(target)).vector
        return float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))

    def _dls(self, q0: np.ndarray, target: 'pin.SE3',
             opts: IkOptions) -> tuple[np.ndarray, float, float, int]:
        m, d, fid = self.model, self.data, self.ee_frame_id
        lo, hi = self.limits.lower, self.limits.upper
        q = q0.copy()
        lam = opts.damping
        eye = np.eye(6)
        perr = rerr = np.inf
        it = 0
        for it in range(1, opts.max_iterations + 1):
            pin.framesForwardKinematics(m, d, q)
            cur = d.oMf[fid]
            err_se3 = cur.actInv(target)
            err = pin.log6(err_se3).vector  # in the LOCAL frame of the end effector
            perr = float(np.linalg.norm(err[:3]))
            rerr = float(np.linalg.norm(err[3:]))
            if perr <= opts.position_tolerance and rerr <= opts.orientation_tolerance:
                break
            J = pin.computeFrameJacobian(m, d, q, fid, pin.ReferenceFrame.LOCAL)
            J = pin.Jlog6(err_se3) @ J
            # damping shrinks with the error: robust far away, Newton-fast near the solution
            # (also close to a wrist singularity, where fixed damping stalls)
            damp = lam * min(1.0, float(err @ err)) + 1e-12
            dq = J.T @ np.linalg.solve(J @ J.T + damp * eye, err)
            q = np.clip(q + opts.step * dq, lo, hi)
        else:
            perr, rerr = self._pose_error(q, target)
        return q, perr, rerr, it

    # -- helpers ----------------------------------------------------------------------------
    def within_limits(self, q: np.ndarray) -> np.ndarray:
        """Mask (...,) of configurations inside the position limits."""
        return self.limits.within(self._check_q(q))

    def joint_index(self, names: Sequence[str]) -> np.ndarray:
        """
        Index of each of this model's joints in ``names`` (e.g. a JointState's name list).

        Raises ConfigError when one is missing. Accepts names with or without ``tf_prefix``.
        """
        lookup = {n: i for i, n in enumerate(names)}
        out = []
        for jn in self.joint_names:
            bare = jn[len(self.tf_prefix):] if self.tf_prefix and jn.startswith(self.tf_prefix) \
                else jn
            if jn in lookup:
                out.append(lookup[jn])
            elif bare in lookup:
                out.append(lookup[bare])
            else:
                raise ConfigError(f'joint {jn} missing from {list(names)}')
        return np.asarray(out, dtype=int)
