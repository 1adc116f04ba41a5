"""
Kinematics of a serial revolute arm: joints, limits, link sample spheres, batched FK.

The planner's state cost, eq. (8) of Zhao & Pan, sums the cost map over points p_mr^nr fixed on
each robot link and moved by the link transforms Tr_0^nr(s). This module provides that model:

* :class:`RobotModel` wraps a pinocchio ``Model`` of a serial chain of ``dof`` revolute joints
  (any number: 6 for a UR, 7 for the Panda) plus

  - the joint names as the driver publishes them (the model's, with ``tf_prefix``),
  - the pose of the robot's root link (``base_link``) in the workspace frame (``base_pose``),
  - joint limits (:class:`JointLimits`): positions and velocities from the URDF (UR presets:
    velocity pi rad/s), accelerations from the model's config (UR: 5 rad/s^2, the value
    ur_moveit_config calls conservative; see :mod:`hacoll_ros.core.robot.robot_models`),
  - sample points: spheres placed along each link's axis (see *Sample points* below).

* :meth:`RobotModel.forward` evaluates many configurations at once, shape (..., dof),
  returning all sample points (..., P, 3) and the end-effector pose (..., 4, 4) in the
  workspace frame. It is vectorized numpy over the pinocchio joint placements (reading poses
  back from pinocchio per configuration costs ~10-20 us each; the batch costs well under 1 us
  per configuration). Tests check it against pinocchio per configuration and against UR's DH
  table.
* :meth:`RobotModel.ik` is :func:`hacoll_ros.core.robot.ik.solve_ik` (damped least squares).

Models come from :mod:`hacoll_ros.core.robot.robot_models`: :meth:`RobotModel.from_name` (presets
``ur5e`` (default), ``ur3``, ``ur5``, ``ur10``, ``panda``), :meth:`RobotModel.from_urdf` (a URDF
file path or the XML string that a driver publishes on ``/robot_description``).

Sample points
-------------
For each moving joint i the link it carries is modelled as a chain of capsules in joint i's
frame: from the joint origin to the next joint origin (or to the end-effector frame for the last
joint), split into an "arm" leg perpendicular to the next joint's axis followed by an "offset"
leg along that axis (so UR links follow the real tube layout instead of a diagonal). Sphere
centres are placed along each leg with spacing <= ``SampleOptions.spacing`` (m) and carry the
leg's radius; ``surface_points`` > 0 adds that many points per centre on the capsule surface.
The static base (below the first joint) carries no points: it never moves and sits on the
table. Each point keeps its radius (``point_radii``) so collision checks can grow obstacles.

Link radii, in this order: ``SampleOptions.link_radii`` when given; the model's table (UR
presets: :data:`~hacoll_ros.core.robot.robot_models.DEFAULT_LINK_RADII`); else the collision
geometry (:func:`link_radii_from_geometry`: the radius of the cylinder around each leg that
holds the link's collision points beside it); else the default table (last value repeated).
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.robot.ik import IkOptions, IkResult, pose_error, solve_ik
from hacoll_ros.core.robot.ur_ik import nearest_turns, UrAnalyticIk
from hacoll_ros.core.robot.robot_models import (DEFAULT_ACCELERATION_LIMIT, DEFAULT_LINK_RADII,
                                                LoadedArm, load_preset, load_urdf,
                                                pose_from_xyz_quat, pose_matrix, PRESETS,
                                                UR_VELOCITY_LIMIT)

try:  # pinocchio is a hard dependency of the planner
    import pinocchio as pin
except ImportError as exc:  # pragma: no cover - the venv always has it
    raise ImportError(f'{__name__} needs pinocchio (pip install pin)') from exc

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class SampleOptions:
    """
    How the points p_mr^nr of eq. (8) are placed on the links.

    Parameters
    ----------
    spacing
        Largest distance between neighbouring sphere centres along a link axis, metres.
    link_radii
        Capsule radius of the link carried by each joint, metres (one per joint; a shorter
        table repeats its last value); ``None`` = from the model (its table or its collision
        geometry).
    surface_points
        Extra points per centre on the capsule surface (0 = centres only).
    tool_length
        Extra capsule beyond the end-effector frame along its z axis (a gripper), metres.
    tool_radius
        Radius of that tool capsule, metres.

    """

    spacing: float = 0.06
    link_radii: tuple[float, ...] | None = None
    surface_points: int = 0
    tool_length: float = 0.0
    tool_radius: float = 0.04

    def __post_init__(self) -> None:
        if not (np.isfinite(self.spacing) and self.spacing > 0.0):
            raise ConfigError(f'sample spacing must be > 0 m, got {self.spacing!r}')
        if self.link_radii is not None:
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


def link_radii_from_geometry(legs: Sequence[Sequence[tuple[np.ndarray, np.ndarray]]],
                             vertices: Sequence[np.ndarray],
                             axes: Sequence[np.ndarray]) -> tuple[float, ...]:
    """
    Capsule radius of each link from its collision geometry, metres.

    Parameters
    ----------
    legs
        Per joint, the capsule legs ``(a, b)`` in the joint's frame (:meth:`RobotModel.link_legs`).
    vertices
        Per joint, the collision points of its link in the joint's frame, (n_i, 3).
    axes
        Per joint, its rotation axis in its own frame.

    Returns
    -------
    tuple of float
        Per joint: the largest distance from a leg of the collision points that lie beside it
        (their projection falls inside the leg), i.e. the radius of the tightest cylinder
        around the legs holding the link's cross-section. A link whose legs are empty (the
        next joint sits at its origin) gets the radius of the cylinder about its own joint
        axis. A link without geometry gets the default table's value.

    """
    out = []
    for j, (leg_list, pts) in enumerate(zip(legs, vertices)):
        pts = np.asarray(pts, dtype=float).reshape(-1, 3)
        if not len(pts):
            out.append(DEFAULT_LINK_RADII[min(j, len(DEFAULT_LINK_RADII) - 1)])
            continue
        beside = []
        for a, b in leg_list:
            d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
            n2 = float(d @ d)
            if n2 < 1e-18:
                continue
            t = (pts - a) @ d / n2
            inside = (t >= 0.0) & (t <= 1.0)
            perp = np.linalg.norm(pts - (a + t[:, None] * d), axis=1)
            beside.append(perp[inside])
        beside_all = np.concatenate(beside) if beside else np.zeros(0)
        if beside_all.size:
            out.append(float(beside_all.max()))
        else:
            axis = np.asarray(axes[j], dtype=float)
            axis = axis / np.linalg.norm(axis)
            radial = pts - np.outer(pts @ axis, axis)
            out.append(float(np.linalg.norm(radial, axis=1).max()))
    return tuple(out)


@dataclass(frozen=True, eq=False)
class _ChainGeometry:
    """
    Constant arrays of the vectorized FK, derived from the pinocchio model.

    Every joint frame is re-expressed as ``F'_i = F_i C_i`` with its axis along z, so that the
    chain is ``F'_i = F'_{i-1} N_i Rz(q_i)`` with constant ``N_i = C_{i-1}^T M_i C_i``.
    """

    C: np.ndarray            # (dof, 3, 3) axis alignment of each joint frame
    n_rot: np.ndarray        # (dof, 3, 3) rotation of N_i
    n_trans: np.ndarray      # (dof, 3) translation of N_i
    ee_rot: np.ndarray       # (3, 3) ee frame in the aligned frame of its joint
    ee_trans: np.ndarray     # (3,)
    ee_joint: int            # 0-based index of the joint carrying the ee frame
    ee_rot_orig: np.ndarray  # (3, 3) ee frame in its (original) joint frame
    ee_trans_orig: np.ndarray


class RobotModel:
    """
    A serial revolute arm of ``dof`` joints with workspace base pose, limits and sample points.

    Parameters
    ----------
    model
        pinocchio model of the planning joints only (a serial chain of 1-DOF revolute joints;
        :func:`hacoll_ros.core.robot.robot_models.reduce_to_arm` locks the others); its universe
        frame is the robot's root link (``base_link``).
    name
        Label (``ur5e``, ``panda``, a URDF robot name).
    tf_prefix
        Prefix of the driver's joint and frame names.
    base_pose
        Pose of the model's universe (``base_link``) in the workspace frame, (4, 4).
    ee_frame
        Name of the end-effector frame in the model (default ``tool0``; prefixed names work;
        '' or a missing frame: the last frame on the last joint).
    limits
        Joint limits; ``None`` takes positions from the model (infinite ones: +-2 pi),
        velocities from ``velocity`` (else the model's URDF velocities) and accelerations from
        ``acceleration`` (else 5 rad/s^2).
    sample_options
        Placement of the eq. (8) sample points.
    velocity, acceleration
        Velocity (rad/s) and acceleration (rad/s^2) limits, one value or one per joint, used
        when ``limits`` is ``None``.
    link_radii
        The model's table of link radii (m), used when ``sample_options.link_radii`` is None.
    collision_vertices
        Collision points of each joint's link in its frame ((n_i, 3) per joint), to derive the
        link radii when neither table is given.

    """

    def __init__(self, model: 'pin.Model', *, name: str = 'robot', tf_prefix: str = '',
                 base_pose: np.ndarray | None = None, ee_frame: str = 'tool0',
                 limits: JointLimits | None = None,
                 sample_options: SampleOptions | None = None,
                 velocity: float | Sequence[float] | None = None,
                 acceleration: float | Sequence[float] | None = None,
                 link_radii: Sequence[float] | None = None,
                 collision_vertices: Sequence[np.ndarray] | None = None) -> None:
        dof = int(model.nq)
        if dof < 1 or model.nv != dof or model.njoints != dof + 1:
            raise ConfigError(f'expected a serial arm of 1-DOF joints, model has nq={model.nq} '
                              f'nv={model.nv} njoints={model.njoints - 1}')
        for i in range(1, model.njoints):
            if model.parents[i] != i - 1:
                raise ConfigError('the model must be a serial chain')
            _joint_axis(model.joints[i])  # only revolute 1-DOF joints
        self.model = model
        self.data = model.createData()
        self._dof = dof
        self.name = str(name)
        self.tf_prefix = str(tf_prefix)
        base = np.eye(4) if base_pose is None else np.asarray(base_pose, dtype=float)
        if base.shape != (4, 4) or not np.all(np.isfinite(base)):
            raise ConfigError('base_pose must be a finite 4x4 transform')
        self.base_pose = base.copy()
        self.base_pose.setflags(write=False)
        self._base_inv = np.linalg.inv(base)
        model_names = list(model.names)[1:]
        # driver names: take the model's, adding tf_prefix where it is not there yet.
        self.joint_names = tuple(n if n.startswith(self.tf_prefix) else self.tf_prefix + n
                                 for n in model_names)
        self.ee_frame = self._find_frame(ee_frame)
        self.ee_frame_id = model.getFrameId(self.ee_frame)
        if limits is None:
            limits = self._model_limits(velocity, acceleration)
        if limits.lower.shape != (dof,):
            raise ConfigError(f'joint limits must have {dof} entries (one per joint), got '
                              f'{limits.lower.shape[0]}')
        self.limits = limits
        self.sample_options = sample_options or SampleOptions()
        self._model_radii = None if link_radii is None else tuple(float(r) for r in link_radii)
        self._collision_vertices = None if collision_vertices is None else tuple(
            np.asarray(v, dtype=float).reshape(-1, 3) for v in collision_vertices)
        if self._collision_vertices is not None and len(self._collision_vertices) != dof:
            raise ConfigError(f'collision_vertices needs one array per joint ({dof})')
        self._geom = self._chain_geometry()
        self._terms = tuple(self._sparse_terms(self._geom.n_rot[i], self._geom.n_trans[i])
                            for i in range(dof))
        self.point_link, self.point_radii = self._sample_points()

    def _model_limits(self, velocity, acceleration) -> 'JointLimits':
        m, dof = self.model, self._dof
        tau = 2 * math.pi
        lower = np.asarray(m.lowerPositionLimit, dtype=float)
        upper = np.asarray(m.upperPositionLimit, dtype=float)
        lower = np.where(np.isfinite(lower) & (lower > -1e10), lower, -tau)
        upper = np.where(np.isfinite(upper) & (upper < 1e10), upper, tau)
        if velocity is None:
            velocity = np.asarray(m.velocityLimit, dtype=float)
            velocity = np.where(np.isfinite(velocity) & (velocity > 0), velocity,
                                UR_VELOCITY_LIMIT)
        if acceleration is None:
            acceleration = DEFAULT_ACCELERATION_LIMIT

        def per_joint(value, what):
            arr = np.atleast_1d(np.asarray(value, dtype=float)).reshape(-1)
            if arr.size == 1:
                arr = np.full(dof, float(arr[0]))
            if arr.shape != (dof,):
                raise ConfigError(f'{what} needs one value or {dof} (one per joint)')
            return arr
        return JointLimits(lower, upper, per_joint(velocity, 'velocity limit'),
                           per_joint(acceleration, 'acceleration limit'))

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_loaded(cls, arm: LoadedArm, **kwargs) -> 'RobotModel':
        """Model of a :class:`~hacoll_ros.core.robot.robot_models.LoadedArm` (preset or URDF)."""
        kwargs.setdefault('name', arm.name)
        if arm.ee_frame or 'ee_frame' not in kwargs:
            kwargs.setdefault('ee_frame', arm.ee_frame)
        kwargs.setdefault('velocity', arm.velocity)
        kwargs.setdefault('acceleration', arm.acceleration)
        kwargs.setdefault('link_radii', arm.link_radii)
        kwargs.setdefault('collision_vertices', arm.collision_vertices)
        return cls(arm.model, **kwargs)

    @classmethod
    def from_name(cls, name: str = 'ur5e', **kwargs) -> 'RobotModel':
        """Built-in model of :data:`~hacoll_ros.core.robot.robot_models.PRESETS` (``ur5e``...)."""
        return cls.from_loaded(load_preset(name), **kwargs)

    @classmethod
    def from_urdf(cls, urdf: str | Path, *, arm_joints: Sequence[str] | None = None,
                  **kwargs) -> 'RobotModel':
        """
        Model from a URDF file path or an XML string (as ``/robot_description`` carries).

        ``arm_joints`` picks the planning joints (default: the UR joints if all present, else
        every revolute joint; the others are locked); see
        :func:`hacoll_ros.core.robot.robot_models.load_urdf` for limits and radii.
        """
        load = {k: kwargs.pop(k) for k in ('velocity', 'acceleration', 'link_radii')
                if k in kwargs}
        if 'ee_frame' in kwargs:
            load['ee_frame'] = kwargs['ee_frame']
        opts = kwargs.get('sample_options')
        arm = load_urdf(urdf, tf_prefix=kwargs.get('tf_prefix', ''), arm_joints=arm_joints,
                        collision=opts is None or opts.link_radii is None, **load)
        return cls.from_loaded(arm, **kwargs)

    @classmethod
    def from_spec(cls, spec: str, **kwargs) -> 'RobotModel':
        """``from_name`` for a known model name, else ``from_urdf`` (path or XML)."""
        if str(spec).lower() in PRESETS:
            return cls.from_name(spec, **kwargs)
        return cls.from_urdf(spec, **kwargs)

    @classmethod
    def from_scene(cls, scene, **kwargs) -> 'RobotModel':
        """
        Model of a :class:`hacoll_ros.core.maps.scene.Scene` (model, tf_prefix, base pose).

        The scene's ``robot.link_radii`` and ``robot.acceleration`` (config tables, one value or
        one per joint) override the model's radii and acceleration limits.

        The scene's tasks are checked against the model's joint count (ConfigError naming the
        scene file and task).
        """
        kwargs.setdefault('tf_prefix', scene.robot_tf_prefix)
        kwargs.setdefault('base_pose', pose_matrix(scene.robot_base_xyz, scene.robot_base_rpy))
        for field_name, key in (('robot_link_radii', 'link_radii'),
                                ('robot_acceleration', 'acceleration')):
            value = getattr(scene, field_name, None)
            if value is not None:   # the scene's robot.link_radii / robot.acceleration
                kwargs.setdefault(key, value)
        robot = cls.from_spec(scene.robot_model, **kwargs)
        check = getattr(scene, 'check_dof', None)
        if check is not None:
            check(robot.dof, robot.name)
        return robot

    def _find_frame(self, ee_frame: str) -> str:
        for cand in ((self.tf_prefix + ee_frame, ee_frame) if ee_frame else ()):
            if self.model.existFrame(cand):
                return cand
        # fall back to the last frame attached to the last joint
        last = [f.name for f in self.model.frames if f.parentJoint == self.model.njoints - 1]
        if not last:
            raise ConfigError(f'end-effector frame {ee_frame!r} not in the model')
        if ee_frame:
            LOG.warning('frame %r not found, using %r as end effector', ee_frame, last[-1])
        return last[-1]

    def _chain_geometry(self) -> _ChainGeometry:
        m = self.model
        dof = self._dof
        C = np.stack([_frame_to_z(_joint_axis(m.joints[i])) for i in range(1, dof + 1)])
        n_rot = np.empty((dof, 3, 3))
        n_trans = np.empty((dof, 3))
        for i in range(dof):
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
        dof = self._dof
        legs = self.link_legs()
        radii = self._link_radii(legs)
        per_joint: list[list[np.ndarray]] = [[] for _ in range(dof)]
        per_radius: list[list[float]] = [[] for _ in range(dof)]

        def add_leg(joint: int, a: np.ndarray, b: np.ndarray, r: float) -> None:
            length = float(np.linalg.norm(b - a))
            count = max(1, int(math.ceil(length / opts.spacing - 1e-9))) + 1 if length > 1e-9 \
                else 1
            for s in np.linspace(0.0, 1.0, count):
                per_joint[joint].append(a + s * (b - a))
                per_radius[joint].append(r)

        for j in range(dof):
            for a, b in legs[j]:
                add_leg(j, a, b, radii[j])
        if opts.tool_length > 0:
            z = g.ee_rot_orig[:, 2]
            add_leg(g.ee_joint, g.ee_trans_orig, g.ee_trans_orig + opts.tool_length * z,
                    opts.tool_radius)
        # de-duplicate coincident centres within a joint, add surface points
        locals_: list[np.ndarray] = []
        link_idx, point_r = [], []
        for j in range(dof):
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
        S = np.zeros((dof, 4, total))
        col = 0
        for j, loc in enumerate(locals_):
            k = len(loc)
            S[j, :3, col:col + k] = (g.C[j].T @ loc.T)
            S[j, 3, col:col + k] = 1.0
            col += k
        self._select = S.reshape(4 * dof, total)
        link = np.asarray(link_idx, dtype=int)
        radii_arr = np.asarray(point_r, dtype=float)
        link.setflags(write=False)
        radii_arr.setflags(write=False)
        return link, radii_arr

    def _axis(self, joint_index: int) -> np.ndarray:
        return _joint_axis(self.model.joints[joint_index])

    def link_legs(self) -> tuple[tuple[tuple[np.ndarray, np.ndarray], ...], ...]:
        """
        Capsule legs ``(a, b)`` (m, in joint i's frame) of the link carried by each joint.

        Joint i's link runs to joint i+1's origin: an "arm" leg perpendicular to joint i+1's
        axis, then an "offset" leg along it (omitted when empty); the last joint's link runs
        to the end-effector frame (when the end effector is on it).
        """
        m, g, dof = self.model, self._geom, self._dof
        out = []
        for j in range(dof):
            if j < dof - 1:
                t = np.asarray(m.jointPlacements[j + 2].translation, dtype=float)
                # next joint's axis in frame j
                axis = np.asarray(m.jointPlacements[j + 2].rotation) @ self._axis(j + 2)
                along = float(t @ axis) * axis
                corner = t - along
                legs = [(np.zeros(3), corner)]
                if np.linalg.norm(along) > 1e-9:
                    legs.append((corner, t))
            else:
                end = g.ee_trans_orig if g.ee_joint == dof - 1 else np.zeros(3)
                legs = [(np.zeros(3), np.asarray(end, dtype=float))]
            out.append(tuple(legs))
        return tuple(out)

    def _link_radii(self, legs) -> list[float]:
        """Radius per joint's link, m (see the module docstring for the order of sources)."""
        dof = self._dof
        table = self.sample_options.link_radii or self._model_radii
        source = 'table'
        if table is None and self._collision_vertices is not None:
            axes = [self._axis(j + 1) for j in range(dof)]
            table = link_radii_from_geometry(legs, self._collision_vertices, axes)
            source = 'collision geometry'
        if table is None:
            table = DEFAULT_LINK_RADII
            source = 'default table'
        radii = list(table)[:dof] + [table[-1]] * max(0, dof - len(table))
        self.link_radii = tuple(float(r) for r in radii)
        self.link_radii_source = source
        return radii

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
        """Return the number of joints (6 for a UR, 7 for the Panda)."""
        return self._dof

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
        if arr.shape[-1:] != (self._dof,):
            raise ConfigError(f'configurations must have shape (..., {self._dof}) (one value per '
                              f'joint of {self.name}), got {arr.shape}')
        return arr

    def _frames(self, qf: np.ndarray) -> tuple[list, list]:
        """
        Aligned joint frames of configurations (n, dof), coordinate-major.

        Returns ``cols[i] = (c0, c1, c2)`` (the rotation columns of joint i, each (3, n)) and
        ``pos[i]`` (3, n). The constant placements of UR-like models are signed permutations, so
        ``A = R_prev N_i`` is built from the few nonzero entries of N_i (``_terms``): a few
        multiply-adds of (3, n) rows per joint and no BLAS call (OpenBLAS threading is slower
        than the work for these sizes on a shared 2-core machine).
        """
        cs = np.ascontiguousarray(np.cos(qf).T)    # (dof, n)
        sn = np.ascontiguousarray(np.sin(qf).T)
        Rb = self.base_pose[:3, :3]
        pb = self.base_pose[:3, 3]
        prev = [Rb[:, 0:1], Rb[:, 1:2], Rb[:, 2:3]]   # constant (3, 1) columns
        p_prev = pb[:, None]
        cols: list = []
        pos: list = []
        for i in range(self._dof):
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
        Joint frames (pinocchio's ``oMi``) in the workspace for configurations (..., dof).

        Returns
        -------
        R, p
            Rotations (..., dof, 3, 3) and origins (..., dof, 3), metres.

        """
        q = self._check_q(q)
        lead = q.shape[:-1]
        dof = self._dof
        qf = q.reshape(-1, dof)
        cols, pos = self._frames(qf)
        n = qf.shape[0]
        cols = [[np.broadcast_to(v, (3, n)) for v in c] for c in cols]
        pos = [np.broadcast_to(v, (3, n)) for v in pos]
        R_al = np.stack([np.stack(c, axis=-1) for c in cols], axis=0)   # (dof, 3, n, 3)
        R_al = R_al.transpose(2, 0, 1, 3)                                 # (n, dof, 3, 3)
        R = R_al @ self._geom.C.transpose(0, 2, 1)
        p = np.stack(pos, axis=0).transpose(2, 0, 1)                      # (n, dof, 3)
        return R.reshape(lead + (dof, 3, 3)), np.ascontiguousarray(p).reshape(lead + (dof, 3))

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Batched FK: sample points and end-effector pose in the workspace frame.

        Parameters
        ----------
        q
            Joint configurations, rad, shape (..., dof).

        Returns
        -------
        points
            All sample points, metres, shape (..., P, 3), grouped by link (``point_link``).
        ee
            End-effector (``ee_frame``) poses, shape (..., 4, 4).

        """
        q = self._check_q(q)
        lead = q.shape[:-1]
        cols, pos = self._frames(q.reshape(-1, self._dof))
        points = self._points_xyz(cols, pos).transpose(1, 2, 0)
        return (points.reshape(lead + (self.num_points, 3)),
                self._ee_from_frames(cols, pos).reshape(lead + (4, 4)))

    def sample_points(self, q: np.ndarray) -> np.ndarray:
        """Sample points (..., P, 3), metres, of configurations (..., dof)."""
        q = self._check_q(q)
        if q.size == self._dof:     # one configuration (the monitor's path head): 2.5x faster
            pts = self._points_one(q.reshape(self._dof)).T
        else:
            cols, pos = self._frames(q.reshape(-1, self._dof))
            pts = self._points_xyz(cols, pos).transpose(1, 2, 0)
        return pts.reshape(q.shape[:-1] + (self.num_points, 3))

    def _points_one(self, q: np.ndarray) -> np.ndarray:
        """
        Sample points (3, P) of one configuration (dof,): :meth:`_frames` in Python floats.

        The same products and sums in the same order as the batched frames (bit for bit the
        same points, ``test_one_configuration_is_the_batch_bit_for_bit``) and the same matrix
        product: for one configuration numpy's per-call cost is most of the batched frames'.
        """
        cs = np.cos(q).tolist()
        sn = np.sin(q).tolist()
        prev = self.base_pose[:3, :3].T.tolist()     # the base's rotation columns
        p_prev = self.base_pose[:3, 3].tolist()
        rows = []                                     # per joint: c0, c1, c2, p (3 each)
        for i in range(self._dof):
            rot_terms, trans_terms = self._terms[i]
            c, s_ = cs[i], sn[i]
            r0 = r1 = r2 = None
            for j, coef in rot_terms[0]:
                t0 = [(coef * c) * x for x in prev[j]]
                t1 = [(coef * s_) * x for x in prev[j]]
                r0 = t0 if r0 is None else [u + v for u, v in zip(r0, t0)]
                r1 = [-v for v in t1] if r1 is None else [u - v for u, v in zip(r1, t1)]
            for j, coef in rot_terms[1]:
                t0 = [(coef * s_) * x for x in prev[j]]
                t1 = [(coef * c) * x for x in prev[j]]
                r0 = t0 if r0 is None else [u + v for u, v in zip(r0, t0)]
                r1 = t1 if r1 is None else [u + v for u, v in zip(r1, t1)]
            for j, coef in rot_terms[2]:
                t2 = [x * coef for x in prev[j]]
                r2 = t2 if r2 is None else [u + v for u, v in zip(r2, t2)]
            for j, coef in trans_terms:
                p_prev = [u + x * coef for u, x in zip(p_prev, prev[j])]
            prev = [r0, r1, r2]
            rows.append((r0, r1, r2, p_prev))
        # G[a, j, b] = [c0 c1 c2 p] of joint j, as in _points_xyz
        G = np.array([[[r[0][a], r[1][a], r[2][a], r[3][a]] for r in rows] for a in range(3)])
        return np.matmul(G.reshape(3, 4 * self._dof), self._select)

    def sample_points_xyz(self, q: np.ndarray) -> np.ndarray:
        """
        Sample points in coordinate-major layout (3, n, P) for configurations (n, dof).

        The fastest form for cost lookups (no transpose): ``[a]`` is coordinate ``a`` of every
        point, (n, P).
        """
        cols, pos = self._frames(self._check_q(q).reshape(-1, self._dof))
        return self._points_xyz(cols, pos)

    def ee_pose(self, q: np.ndarray) -> np.ndarray:
        """End-effector poses (..., 4, 4) of configurations (..., dof) in the workspace frame."""
        q = self._check_q(q)
        cols, pos = self._frames(q.reshape(-1, self._dof))
        return self._ee_from_frames(cols, pos).reshape(q.shape[:-1] + (4, 4))

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """End-effector positions (..., 3), metres, of configurations (..., dof)."""
        return self.ee_pose(q)[..., :3, 3]

    _CHUNK = 1024  # GEMM rows per call: below OpenBLAS's threading threshold

    def _points_xyz(self, cols: list, pos: list) -> np.ndarray:
        n = cols[-1][0].shape[1]
        # G[a, n, j, b] = [c0 c1 c2 p] of joint j; world[a, n, :] = G[a, n] (4 dof) @ S (4 dof, P)
        dof = self._dof
        G = np.empty((3, n, dof, 4))
        for j in range(dof):
            for k in range(3):
                G[:, :, j, k] = cols[j][k]
            G[:, :, j, 3] = pos[j]
        flat = G.reshape(3 * n, 4 * dof)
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
        q = self._check_q(q).reshape(self._dof)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.base_pose @ self.data.oMf[self.ee_frame_id].homogeneous

    def joint_frames_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """Joint frames (dof, 4, 4) of one configuration through pinocchio (reference FK)."""
        q = self._check_q(q).reshape(self._dof)
        pin.forwardKinematics(self.model, self.data, q)
        return np.stack([self.base_pose @ self.data.oMi[i].homogeneous
                         for i in range(1, self._dof + 1)])

    # -- inverse kinematics -----------------------------------------------------------------
    def ik(self, target: np.ndarray, seeds: np.ndarray | Sequence[np.ndarray] | None = None,
           rng: np.random.Generator | None = None, options: IkOptions | None = None,
           reference: np.ndarray | None = None) -> IkResult:
        """
        Joint configuration placing the end effector at ``target``.

        A UR arm with a closed form (:attr:`closed_form_ik`, ``options.closed_form``) gets the
        branch nearest ``reference`` (else the first seed): seeds and ``rng`` are then not
        used, and the damped least squares below run only when no branch reaches the pose.

        Parameters
        ----------
        target
            Desired end-effector pose in the workspace frame: (4, 4) or ``x y z qx qy qz qw``.
        seeds
            Initial guesses (rad), (dof,) or (S, dof), tried first in order.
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
        T = self._ik_target(target)
        opts = options or IkOptions()
        if opts.closed_form and self.closed_form_ik is not None:
            near = reference
            if near is None and seeds is not None:
                near = np.asarray(seeds, dtype=float).reshape(-1, self._dof)[0]
            sols = self.ik_solutions(T, near, opts)
            if len(sols):
                q = sols[0]
                pos, rot = self._pose_errors(q[None], T)
                return IkResult('solved', q, float(pos[0]), float(rot[0]), 0, 1)
        return solve_ik(self.model, self.data, self.ee_frame_id, pin.SE3(self._base_inv @ T),
                        self.limits.lower, self.limits.upper, seeds=seeds, rng=rng,
                        options=options, reference=reference)

    @property
    def closed_form_ik(self) -> UrAnalyticIk | None:
        """Return the closed-form IK of a UR arm whose FK matches a UR DH table, or None."""
        if not hasattr(self, '_closed_form'):
            self._closed_form = UrAnalyticIk.detect(
                lambda q: self._base_inv @ self.ee_pose(q), self._dof)
        return self._closed_form

    def ik_solutions(self, target: np.ndarray, reference: np.ndarray | None = None,
                     options: IkOptions | None = None) -> np.ndarray:
        """
        Every closed-form IK solution within the joint limits, nearest ``reference`` first.

        (k, dof), rad; k = 0 when the arm has no closed form (:attr:`closed_form_ik`) or no
        branch reaches ``target`` ((4, 4) or ``x y z qx qy qz qw``, workspace frame) within
        ``options``' tolerances. Each joint takes the turn (+- 2 pi) within its limits
        nearest ``reference`` (rad, (dof,); default the middle of the limits); the order is by
        L1 distance to it.
        """
        solver = self.closed_form_ik
        if solver is None:
            return np.zeros((0, self._dof))
        T = self._ik_target(target)
        opts = options or IkOptions()
        lo, hi = self.limits.lower, self.limits.upper
        ref = 0.5 * (lo + hi) if reference is None else np.asarray(reference, dtype=float)
        q = nearest_turns(solver.solutions(self._base_inv @ T), ref, lo, hi)
        q = q[np.all(np.isfinite(q), axis=1)]
        if not len(q):
            return q
        pos, rot = self._pose_errors(q, T)
        q = q[(pos <= opts.position_tolerance) & (rot <= opts.orientation_tolerance)]
        q = q[np.argsort(np.abs(q - ref).sum(axis=1), kind='stable')]
        # two branches can meet (a singular wrist): keep one of each configuration
        same = np.max(np.abs(q[:, None] - q[None]), axis=-1) < 1e-9      # (k, k)
        return q[~np.any(np.tril(same, -1), axis=1)]

    def _ik_target(self, target) -> np.ndarray:
        T = np.asarray(target, dtype=float)
        if T.shape == (7,):
            T = pose_from_xyz_quat(T)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError('IK target must be a finite 4x4 pose or x y z qx qy qz qw')
        return T

    def _pose_errors(self, q: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Position (m) and rotation (rad) errors (k,) of configurations (k, dof) to ``T``.

        :func:`~hacoll_ros.core.robot.ik.pose_error`'s, the measure the iterative IK's
        tolerances are defined on.
        """
        target = pin.SE3(self._base_inv @ T)
        errs = [pose_error(self.model, self.data, self.ee_frame_id, qi, target) for qi in q]
        err = np.array(errs).reshape(-1, 2)
        return err[:, 0], err[:, 1]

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
