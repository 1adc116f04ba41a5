"""
Arm models: the UR presets (DH tables, generated URDF), example-robot-data arms, URDF loading.

This module turns a model name or a URDF into a pinocchio ``Model`` of a serial chain of
revolute joints plus everything the planner needs that a URDF does not say in the same form
(:class:`LoadedArm`): the end-effector frame, per-joint velocity and acceleration limits and
either a table of link radii or the collision geometry to derive them from. The kinematics
built on it (batched FK, sample spheres) is :mod:`hacoll_ros.core.robot.kinematics`, IK is
:mod:`hacoll_ros.core.robot.ik`; :mod:`hacoll_ros.core.robot.robot_model` re-exports all three.

Presets (:data:`PRESETS`, ``RobotModel.from_name``):

* ``ur5e`` (the default) is generated from UR's published DH parameters (a URDF string in the
  CB3 link layout of example-robot-data, real link offsets along the joint axes: shoulder
  0.138 m, elbow -0.131 m); ``ur3``, ``ur5`` and ``ur10`` load the example-robot-data URDFs.
  UR presets use the UR driver joint names, velocity pi rad/s and acceleration 5 rad/s^2 on
  every joint (``ur_moveit_config``'s conservative value) and the capsule radii
  :data:`DEFAULT_LINK_RADII` (m).
* ``panda`` is the Franka Emika Panda of example-robot-data (``panda_description``): the seven
  arm joints ``panda_joint1..7`` plan; the two finger joints (prismatic) are locked at their
  neutral position (closed) and their geometry rides on joint 7. Position and velocity limits
  come from the URDF; accelerations are Franka's per-joint limits
  (:data:`PANDA_ACCELERATION_LIMITS`, the ``max_acceleration`` of franka_description's
  ``joint_limits.yaml``); link radii are derived from the collision meshes; the end effector
  is ``panda_hand_tcp`` (between the fingertips).

Any other URDF (``RobotModel.from_urdf``, a file path or the XML of ``/robot_description``):
the planning joints are the six UR joints when the URDF has them all (a UR with a gripper:
UR limits and radii as for the presets), else ``arm_joints`` when given, else every 1-DOF
revolute joint; all other joints are locked at their neutral value. Position and velocity
limits come from the URDF (``<limit lower upper velocity>``), the acceleration from the
caller (default 5 rad/s^2, URDF has none); link radii from the collision geometry when its
meshes or primitives load, else :data:`DEFAULT_LINK_RADII` (last value repeated).
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
import math
from pathlib import Path
import sys
from typing import Sequence

import numpy as np

from hacoll_ros.core import pose_math
from hacoll_ros.core.errors import ConfigError

try:  # pinocchio is a hard dependency of the planner
    import pinocchio as pin
except ImportError as exc:  # pragma: no cover - the venv always has it
    raise ImportError(f'{__name__} needs pinocchio (pip install pin)') from exc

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

#: Acceleration limit of an arm whose config gives none (URDF has no acceleration), rad/s^2.
DEFAULT_ACCELERATION_LIMIT = UR_ACCELERATION_LIMIT

#: Franka Panda joint acceleration limits, rad/s^2 (franka_description joint_limits.yaml).
PANDA_ACCELERATION_LIMITS = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
PANDA_JOINT_NAMES = tuple(f'panda_joint{i}' for i in range(1, 8))


@dataclass(frozen=True)
class ArmPreset:
    """
    A named built-in arm (:data:`PRESETS`).

    ``source`` is ``'generated'`` (UR DH URDF string) or a path below example-robot-data's
    ``robots/`` directory; ``velocity`` / ``acceleration`` (rad/s, rad/s^2, one value or one
    per joint; ``None`` = the URDF's velocity) override the URDF; ``link_radii`` (m) is a
    table, ``None`` = derived from the collision geometry.
    """

    name: str
    source: str
    joints: tuple[str, ...]
    ee_frame: str
    velocity: float | tuple[float, ...] | None
    acceleration: float | tuple[float, ...]
    link_radii: tuple[float, ...] | None


PRESETS = {
    'ur5e': ArmPreset('ur5e', 'generated', UR_JOINT_NAMES, 'tool0', UR_VELOCITY_LIMIT,
                      UR_ACCELERATION_LIMIT, DEFAULT_LINK_RADII),
    **{k: ArmPreset(k, f'ur_description/urdf/{v}', UR_JOINT_NAMES, 'tool0', UR_VELOCITY_LIMIT,
                    UR_ACCELERATION_LIMIT, DEFAULT_LINK_RADII) for k, v in _ERD_URDF.items()},
    'panda': ArmPreset('panda', 'panda_description/urdf/panda.urdf', PANDA_JOINT_NAMES,
                       'panda_hand_tcp', None, PANDA_ACCELERATION_LIMITS, None),
}


def example_robot_data_share() -> Path:
    """``share/`` of the cmeel prefix holding ``example-robot-data`` (and pinocchio)."""
    base = Path(pin.__file__).resolve()
    while base.name != 'cmeel.prefix' and base.parent != base:
        base = base.parent
    if base.name != 'cmeel.prefix':  # not a cmeel install: look beside the interpreter
        base = Path(sys.prefix) / 'lib' / f'python{sys.version_info[0]}.{sys.version_info[1]}' \
            / 'site-packages' / 'cmeel.prefix'
    return base / 'share'


def example_robot_data_robots() -> Path:
    """``robots/`` directory of example-robot-data (one ``*_description`` per robot)."""
    return example_robot_data_share() / 'example-robot-data' / 'robots'


def example_robot_data_dir() -> Path:
    """Directory of the UR URDFs shipped by example-robot-data (cmeel prefix)."""
    return example_robot_data_robots() / 'ur_description' / 'urdf'


# -- pose helpers (wrappers of hacoll_ros.core.pose_math, kept for their importers) ----------
def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """Rotation matrix of fixed-axis roll, pitch, yaw (URDF convention), shape (3, 3)."""
    return pose_math.rpy_to_matrix(rpy)


def pose_matrix(xyz: Sequence[float], rpy: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Homogeneous transform (4, 4) from a translation (m) and fixed-axis rpy (rad)."""
    return pose_math.xyz_rpy_to_matrix(xyz, rpy)


def pose_from_xyz_quat(pose: Sequence[float]) -> np.ndarray:
    """Homogeneous transform (4, 4) from ``x y z qx qy qz qw`` (m; quaternion normalized here)."""
    arr = np.asarray(pose, dtype=float).reshape(-1)
    if arr.shape != (7,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f'a pose needs 7 finite numbers x y z qx qy qz qw, got {pose!r}')
    if pose_math.quat_norm(arr[3:]) < 1e-9:
        raise ConfigError('pose quaternion has zero length')
    return pose_math.xyz_quat_to_matrix(arr[:3], arr[3:])


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Return the unit quaternion ``qx qy qz qw`` (w >= 0) of a rotation matrix (3, 3)."""
    return pose_math.matrix_to_quat(R)


# -- UR DH ------------------------------------------------------------------------------------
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
    for i in range(len(d)):
        T = T @ dh_link(q[i], d[i], a[i], alpha[i])
    return T


def dh_link(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Return the standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha), (4, 4) (m, rad)."""
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])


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


# -- loading ----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class LoadedArm:
    """
    A pinocchio model reduced to its planning joints, and what the URDF does not give.

    ``velocity`` / ``acceleration`` are (dof,) rad/s and rad/s^2; ``link_radii`` (m) a table
    or ``None``; ``collision_vertices[i]`` the collision geometry of the link carried by joint
    i as points (n_i, 3) in that joint's frame (``None`` when the URDF's geometry did not load).
    ``is_ur`` marks the UR driver's joint set (UR defaults apply).
    """

    model: 'pin.Model'
    name: str
    ee_frame: str
    velocity: np.ndarray
    acceleration: np.ndarray
    link_radii: tuple[float, ...] | None
    collision_vertices: tuple[np.ndarray, ...] | None
    is_ur: bool = False


def _per_joint(value, dof: int, what: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(value, dtype=float)).reshape(-1)
    if arr.size == 1:
        arr = np.full(dof, float(arr[0]))
    if arr.shape != (dof,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(f'{what} must be > 0, one value or one per joint ({dof}), got '
                          f'{value!r}')
    return arr


_REVOLUTE = ('JointModelRX', 'JointModelRY', 'JointModelRZ', 'JointModelRevoluteUnaligned')


def _has_ur_joints(model: 'pin.Model', tf_prefix: str) -> bool:
    names = set(model.names)
    return all(n in names or tf_prefix + n in names for n in UR_JOINT_NAMES)


def reduce_to_arm(model: 'pin.Model', tf_prefix: str = '',
                  arm_joints: Sequence[str] | None = None) -> 'pin.Model':
    """
    Lock every joint that is not a planning joint (a gripper) at its neutral value.

    The planning joints are ``arm_joints`` (with or without ``tf_prefix``) when given, the six
    UR joints when the model has them all, else every 1-DOF revolute joint.
    """
    names = list(model.names)
    if arm_joints is not None:
        wanted = {tf_prefix + n for n in arm_joints} | set(arm_joints)
        missing = [n for n in arm_joints if n not in names and tf_prefix + n not in names]
        if missing:
            raise ConfigError(f'arm joints {missing} not in the model (joints: {names[1:]})')
    elif _has_ur_joints(model, tf_prefix):
        wanted = {tf_prefix + n for n in UR_JOINT_NAMES} | set(UR_JOINT_NAMES)
    else:
        wanted = {names[i] for i in range(1, model.njoints)
                  if model.joints[i].shortname() in _REVOLUTE}
    lock = [i for i in range(1, model.njoints) if names[i] not in wanted]
    if not lock:
        return model
    return pin.buildReducedModel(model, lock, pin.neutral(model))


def _geometry_points(geom) -> np.ndarray | None:
    """Points (n, 3) in the geometry's own frame bounding a coal shape (None: unknown)."""
    kind = type(geom).__name__
    if hasattr(geom, 'vertices'):
        try:
            return np.asarray(geom.vertices(), dtype=float).reshape(-1, 3)
        except Exception:  # noqa: BLE001 - a shape without vertex access
            return None
    if kind == 'Box':
        h = np.asarray(geom.halfSide, dtype=float)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        return corners * h
    if kind == 'Sphere':
        r = float(geom.radius)
        return np.vstack([np.eye(3) * r, -np.eye(3) * r])
    if kind in ('Cylinder', 'Capsule'):
        r, h = float(geom.radius), float(geom.halfLength)
        if kind == 'Capsule':
            h += r
        ang = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
        ring = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
        return np.vstack([np.column_stack([ring, np.full(12, z)]) for z in (-h, h)])
    return None


def collision_vertices(full: 'pin.Model', geometry: 'pin.GeometryModel',
                       reduced: 'pin.Model') -> tuple[np.ndarray, ...]:
    """
    Collision geometry of each planning joint's link as points in that joint's frame.

    Geometry on a locked joint (a finger) belongs to the nearest planning joint above it; it
    is placed at the full model's neutral configuration (where the locked joints stay). The
    static base (universe) is skipped.
    """
    data = full.createData()
    pin.forwardKinematics(full, data, pin.neutral(full))
    index = {reduced.names[i]: i for i in range(1, reduced.njoints)}
    per_joint: list[list[np.ndarray]] = [[] for _ in range(reduced.njoints - 1)]
    for obj in geometry.geometryObjects:
        j = int(obj.parentJoint)
        while j > 0 and full.names[j] not in index:
            j = int(full.parents[j])
        if j == 0:
            continue
        pts = _geometry_points(obj.geometry)
        if pts is None or not len(pts):
            LOG.warning('collision geometry %s (%s) has no usable shape; ignored', obj.name,
                        type(obj.geometry).__name__)
            continue
        owner = data.oMi[j].inverse() * data.oMi[int(obj.parentJoint)] * obj.placement
        T = owner.homogeneous
        per_joint[index[full.names[j]] - 1].append(pts @ T[:3, :3].T + T[:3, 3])
    return tuple(np.concatenate(p) if p else np.zeros((0, 3)) for p in per_joint)


def _build_urdf_model(urdf: str | Path) -> tuple['pin.Model', str | None]:
    """Parse a URDF path or XML string; returns the model and the file path (or None)."""
    text = str(urdf)
    try:
        if text.lstrip().startswith('<'):
            return pin.buildModelFromXML(text), None
        if not Path(text).is_file():
            raise ConfigError(f'URDF file {text} does not exist')
        return pin.buildModelFromUrdf(text), text
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - pinocchio raises plain errors on bad XML
        raise ConfigError(f'cannot parse URDF: {exc}') from None


def _load_collision(full: 'pin.Model', urdf: str, path: str | None,
                    reduced: 'pin.Model') -> tuple[np.ndarray, ...] | None:
    """Collision points per planning joint, or None when the geometry does not load."""
    dirs = [str(example_robot_data_share())]
    if path is not None:
        dirs.append(str(Path(path).resolve().parent))
    try:
        if path is not None:
            geom = pin.buildGeomFromUrdf(full, path, pin.GeometryType.COLLISION,
                                         package_dirs=dirs)
        else:
            geom = pin.buildGeomFromUrdfString(full, urdf, pin.GeometryType.COLLISION,
                                               package_dirs=dirs)
    except Exception as exc:  # noqa: BLE001 - a mesh that does not resolve or parse
        LOG.info('collision geometry not loaded (%s); link radii from the table', exc)
        return None
    if geom.ngeoms == 0:
        return None
    return collision_vertices(full, geom, reduced)


def load_urdf(urdf: str | Path, *, tf_prefix: str = '', arm_joints: Sequence[str] | None = None,
              ee_frame: str | None = None, velocity=None, acceleration=None,
              link_radii: Sequence[float] | None = None, name: str | None = None,
              collision: bool = True) -> LoadedArm:
    """
    Load a URDF (file path or XML string) as a :class:`LoadedArm` (see the module docstring).

    Parameters
    ----------
    urdf
        File path or XML text (``/robot_description``).
    tf_prefix
        Prefix of the joint names (UR driver).
    arm_joints
        Planning joints; ``None``: the UR joints if present, else every revolute joint.
    ee_frame
        End-effector frame; ``None``: ``tool0`` for a UR, else the last frame on the last
        planning joint.
    velocity, acceleration
        rad/s, rad/s^2, one value or one per joint; ``None``: UR limits for a UR, else the
        URDF's velocities and :data:`DEFAULT_ACCELERATION_LIMIT`.
    link_radii
        Capsule radius per planning joint's link, m; ``None``: UR table for a UR, else the
        collision geometry (or :data:`DEFAULT_LINK_RADII` if it does not load).
    name
        Label; default the URDF's robot name.
    collision
        Load the collision geometry (for the radii) when ``link_radii`` is ``None``.

    """
    text = str(urdf)
    full, path = _build_urdf_model(text)
    is_ur = arm_joints is None and _has_ur_joints(full, tf_prefix)
    model = reduce_to_arm(full, tf_prefix, arm_joints)
    dof = model.nq
    if dof < 1 or model.njoints < 2:
        raise ConfigError('the URDF has no revolute joint to plan with')
    if velocity is None:
        if is_ur:
            velocity = UR_VELOCITY_LIMIT
        else:
            velocity = np.asarray(model.velocityLimit, dtype=float)
            bad = ~(np.isfinite(velocity) & (velocity > 0))
            if np.any(bad):
                raise ConfigError(f'the URDF gives no velocity limit for joints '
                                  f'{[model.names[i + 1] for i in np.flatnonzero(bad)]}')
    if acceleration is None:
        acceleration = UR_ACCELERATION_LIMIT if is_ur else DEFAULT_ACCELERATION_LIMIT
    if link_radii is None and is_ur:
        link_radii = DEFAULT_LINK_RADII
    vertices = None
    if link_radii is None and collision and model.nq == model.nv:
        vertices = _load_collision(full, text, path, model)
    if ee_frame is None:
        ee_frame = 'tool0' if is_ur else ''
    return LoadedArm(model=model, name=name or full.name or 'urdf', ee_frame=ee_frame,
                     velocity=_per_joint(velocity, dof, 'velocity limit'),
                     acceleration=_per_joint(acceleration, dof, 'acceleration limit'),
                     link_radii=None if link_radii is None else tuple(link_radii),
                     collision_vertices=vertices, is_ur=is_ur)


def load_preset(name: str) -> LoadedArm:
    """Load a built-in arm of :data:`PRESETS` (ConfigError naming the known ones)."""
    key = str(name).lower()
    preset = PRESETS.get(key)
    if preset is None:
        raise ConfigError(f'unknown robot model {name!r}: use {", ".join(PRESETS)} or a URDF '
                          'path')
    if preset.source == 'generated':
        source = generated_ur_urdf(key)
    else:
        path = example_robot_data_robots() / preset.source
        if not path.exists():
            raise ConfigError(f'URDF of {key} not found at {path}')
        source = str(path)
    arm = load_urdf(source, arm_joints=None if preset.joints == UR_JOINT_NAMES
                    else preset.joints, ee_frame=preset.ee_frame, velocity=preset.velocity,
                    acceleration=preset.acceleration, link_radii=preset.link_radii, name=key)
    return arm
