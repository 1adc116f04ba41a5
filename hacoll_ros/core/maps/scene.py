"""
The work cell: grid, static obstacles, robot base pose, cameras, the human's work area, tasks.

Loaded from ``config/scene.yaml`` (or any YAML of the same layout, see that file) by
:meth:`Scene.load`, the one loader every consumer uses (``hacoll build-map``, ``costmap``,
``plan``, ``plot-map``, ``evaluate``, ``demo``, every node with a ``scene_file`` parameter and
the simulator). The loader parses and validates the whole file; a key it does not know, at any
level, is a :class:`~hacoll_ros.core.errors.ConfigError` naming the file and the key path
(``scene.camera.quatt``), so a typo never silently falls back to a default.

Schema (metres, radians; everything under an optional top-level ``scene:``)::

    frame: world                       # the workspace frame
    grid: {origin, upper | shape, resolution[, frame]}
    robot: {model, tf_prefix, base_xyz, base_rpy[, link_radii][, acceleration]}
                                       # model: ur5e | ur3 | ur5 | ur10 | panda | URDF path;
                                       # link_radii (m) / acceleration (rad/s^2): one value or
                                       # one per joint, override the model's table / config
    cameras:                           # one entry per sensor / mount, keyed by frame_id
      - frame_id: depth_camera_link
        xyz: [x, y, z]                 # camera origin in the workspace frame
        rpy: [r, p, y]                 # fixed-axis roll, pitch, yaw ...
        # quat: [x, y, z, w]           # ... or a quaternion (not both)
    camera: {frame, xyz, rpy | quat}   # old single-camera form; same as a one-entry `cameras`
    obstacles: [{type: box, name, center, size} | {type: cylinder, name, center, radius,
                height}]
    keepout: [{name, center, size[, cost]}]   # soft keep-out boxes of the `keepout` cost layer
    human: {stand_xy, facing_yaw, floor_z, height, tasks: {NAME: {work_center, work_radius,
            trial_duration}}}
    tasks: {NAME: {start, goal[, goal_pose][, cost]}}   # one value per joint of the robot
                                                # model, checked when the model is loaded;
                                                # cost: the task's cost settings
                                                # {layers: {occ | occ_sdf: [...]}, sdf_units,
                                                # map_weight, control_weight}
                                                # (hacoll_ros.core.maps.task_cost.TaskCost)

A scene with neither ``camera`` nor ``cameras`` has one camera ``depth_camera_link`` at the
workspace origin (identity extrinsic), as before.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
# default_config_dir and PACKAGE_ROOT are re-exported: callers import them from here too
from hacoll_ros.core.config import (default_config_dir, load_yaml_mapping,  # noqa: F401
                                    PACKAGE_ROOT)
from hacoll_ros.core.errors import ConfigError, GridError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.maps.layers.keepout import KeepOutBox, parse_keepout
from hacoll_ros.core.maps.obstacles import ObstacleSet
from hacoll_ros.core.human.skeleton import rotation_from_quat, rotation_from_rpy
from hacoll_ros.core.maps.task_cost import TASK_COST_KEYS, TaskCost

#: Frame of the camera a scene without ``camera``/``cameras`` has (identity extrinsic).
DEFAULT_CAMERA_FRAME = 'depth_camera_link'

_TOP_KEYS = ('frame', 'grid', 'robot', 'camera', 'cameras', 'obstacles', 'keepout', 'human',
             'tasks')
_GRID_KEYS = ('origin', 'upper', 'shape', 'resolution', 'frame')
_ROBOT_KEYS = ('model', 'tf_prefix', 'base_xyz', 'base_rpy', 'link_radii', 'acceleration')
_CAMERA_KEYS = ('frame_id', 'frame', 'xyz', 'rpy', 'quat')
_OBSTACLE_KEYS = ('type', 'name', 'center', 'size', 'radius', 'height')
_HUMAN_KEYS = ('stand_xy', 'facing_yaw', 'floor_z', 'height', 'tasks')
_HUMAN_TASK_KEYS = ('work_center', 'work_radius', 'trial_duration')
_TASK_KEYS = ('start', 'goal', 'goal_pose', 'cost')


def default_scene_path() -> Path:
    """Path of the bundled scene description."""
    return default_config_dir() / 'scene.yaml'


class _Where:
    """The file and the key path being parsed, for error messages."""

    def __init__(self, source: str, path: str) -> None:
        self.source = source
        self.path = path

    def __truediv__(self, key: Any) -> '_Where':
        return _Where(self.source, f'{self.path}.{key}' if self.path else str(key))

    def error(self, message: str) -> ConfigError:
        return ConfigError(f'{self.source}: {self.path}: {message}')

    def mapping(self, value: Any, known: Iterable[str] | None = None) -> Mapping[str, Any]:
        """``value`` as a mapping whose keys are all in ``known`` (ConfigError otherwise)."""
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            raise self.error(f'must be a mapping, not {type(value).__name__}')
        if known is not None:
            known = tuple(known)
            for key in value:
                if key not in known:
                    raise ConfigError(f'{self.source}: unknown key {(self / key).path!r} '
                                      f'(known keys there: {", ".join(known)})')
        return value

    def vector(self, value: Any, n: int) -> np.ndarray:
        """``value`` as ``n`` finite floats (ConfigError otherwise)."""
        try:
            arr = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != (n,) or not np.all(np.isfinite(arr)):
            raise self.error(f'must be {n} finite numbers, got {value!r}')
        return arr

    def joint_vector(self, value: Any) -> np.ndarray:
        """``value`` as one or more finite floats (a joint configuration, rad)."""
        try:
            arr = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.size < 1 or not np.all(np.isfinite(arr)):
            raise self.error(f'must be a list of finite joint values (rad), got {value!r}')
        return arr

    def number(self, value: Any, positive: bool = False) -> float:
        """``value`` as a finite float (> 0 with ``positive``)."""
        try:
            x = float(value)
        except (TypeError, ValueError):
            x = float('nan')
        if not np.isfinite(x) or (positive and x <= 0):
            raise self.error(f'must be a finite{" positive" if positive else ""} number, '
                             f'got {value!r}')
        return x


def _rotation_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) of a finite quaternion (x, y, z, w), normalized without overflow."""
    scale = float(np.max(np.abs(q)))
    if not scale > 0 or not np.isfinite(scale):
        raise ConfigError('quaternion has zero norm')
    return rotation_from_quat(q / scale)


@dataclass(frozen=True, eq=False)
class CameraExtrinsic:
    """
    One skeleton sensor: the ``frame_id`` of its messages and its pose in the workspace.

    Parameters
    ----------
    frame_id
        ``header.frame_id`` of the sensor's messages (a leading ``/`` is ignored).
    camera_to_world
        (4, 4) rigid transform of camera coordinates (m) into the workspace frame.

    """

    frame_id: str
    camera_to_world: np.ndarray
    rpy: tuple[float, float, float] | None = None        # as given, rad (None: given as quat)
    quat: tuple[float, float, float, float] | None = None  # as given (x, y, z, w), normalized

    def __post_init__(self) -> None:
        frame = str(self.frame_id).strip().lstrip('/')
        if not frame:
            raise ConfigError('camera frame_id must not be empty')
        T = np.asarray(self.camera_to_world, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError(f'camera {frame}: camera_to_world must be a finite (4, 4) '
                              'transform')
        R = T[:3, :3]
        if (not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0
                or not np.allclose(T[3], [0, 0, 0, 1])):
            raise ConfigError(f'camera {frame}: camera_to_world is not a rigid transform')
        T = T.copy()
        T.setflags(write=False)
        object.__setattr__(self, 'frame_id', frame)
        object.__setattr__(self, 'camera_to_world', T)

    @classmethod
    def from_pose(cls, frame_id: str, xyz: Any, rpy: Any = None,
                  quat: Any = None) -> 'CameraExtrinsic':
        """
        Extrinsic from a translation (m) and an orientation as ``rpy`` or ``quat``.

        Parameters
        ----------
        frame_id
            Frame of the sensor's messages.
        xyz
            Camera origin in the workspace frame, metres.
        rpy
            Fixed-axis roll, pitch, yaw of the camera in the workspace frame, radians.
        quat
            The same orientation as quaternion (x, y, z, w); normalized. Giving both ``rpy``
            and ``quat`` is an error; neither means identity.

        """
        return cls._parse({'frame_id': frame_id, 'xyz': xyz,
                           **({} if rpy is None else {'rpy': rpy}),
                           **({} if quat is None else {'quat': quat})},
                          _Where('camera', str(frame_id)))

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], source: str = '<camera mapping>'
                    ) -> 'CameraExtrinsic':
        """Parse one ``camera:`` or ``cameras:`` entry (frame_id, xyz, rpy | quat)."""
        return cls._parse(cfg, _Where(source, 'camera'))

    @classmethod
    def _parse(cls, cfg: Mapping[str, Any], where: _Where) -> 'CameraExtrinsic':
        cfg = where.mapping(cfg, _CAMERA_KEYS)
        if 'frame' in cfg and 'frame_id' in cfg:
            raise where.error('give frame_id or frame, not both')
        frame = cfg.get('frame_id', cfg.get('frame', DEFAULT_CAMERA_FRAME))
        if not isinstance(frame, str) or not frame.strip().lstrip('/'):
            raise (where / 'frame_id').error(f'must be a non-empty string, got {frame!r}')
        if 'rpy' in cfg and 'quat' in cfg:
            raise where.error('give the orientation as rpy or as quat, not both')
        T = np.eye(4)
        T[:3, 3] = (where / 'xyz').vector(cfg.get('xyz', [0, 0, 0]), 3)
        rpy = quat = None
        if 'quat' in cfg:
            q = (where / 'quat').vector(cfg['quat'], 4)
            try:
                T[:3, :3] = _rotation_from_quat(q)
            except ConfigError as exc:
                raise (where / 'quat').error(str(exc)) from None
            q = q / np.max(np.abs(q))
            quat = tuple((q / np.sqrt(q @ q)).tolist())
        else:
            rpy = (where / 'rpy').vector(cfg.get('rpy', [0, 0, 0]), 3)
            T[:3, :3] = rotation_from_rpy(rpy)
            rpy = tuple(rpy.tolist())
        try:
            return cls(frame, T, rpy, quat)
        except ConfigError as exc:
            raise where.error(str(exc)) from None

    @property
    def xyz(self) -> np.ndarray:
        """Camera origin in the workspace frame, metres."""
        return self.camera_to_world[:3, 3].copy()


@dataclass(frozen=True)
class HumanTaskArea:
    """Where the simulated person works on one task (``human.tasks.NAME``)."""

    name: str
    work_center: tuple[float, float, float]   # m, workspace frame
    work_radius: float                        # m
    trial_duration: tuple[float, float]       # s, (min, max)


@dataclass(frozen=True)
class HumanArea:
    """Where the simulated person stands and works (the scene's ``human:`` section)."""

    stand_xy: tuple[float, float]             # pelvis on the floor plane, m
    facing_yaw: float                         # heading about +z, rad
    floor_z: float                            # m
    height: float | None = None               # m; None = the simulator's reference height
    tasks: Mapping[str, HumanTaskArea] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Task:
    """A robot motion task of the paper: move from joint configuration ``start`` to ``goal``."""

    name: str
    start: np.ndarray
    goal: np.ndarray
    goal_pose: np.ndarray | None = None  # (7,) x y z qx qy qz qw in the workspace frame
    #: The task's cost settings (:class:`hacoll_ros.core.maps.task_cost.TaskCost`; empty = the
    #: planner's): layers per STOMP method, eq. (3)'s sdf units, map and control weights.
    cost: TaskCost = field(default_factory=TaskCost)


def _default_cameras() -> tuple[CameraExtrinsic, ...]:
    return (CameraExtrinsic(DEFAULT_CAMERA_FRAME, np.eye(4), rpy=(0.0, 0.0, 0.0)),)


@dataclass(frozen=True, eq=False)
class Scene:
    """
    Everything static about the cell, in the workspace frame (metres, radians).

    ``cameras`` holds one :class:`CameraExtrinsic` per sensor, frame ids unique; ``raw`` is
    the validated YAML mapping, kept for display only (every field is parsed above).
    """

    frame: str
    grid: VoxelGrid
    obstacles: ObstacleSet
    robot_model: str = 'ur5e'
    robot_base_xyz: np.ndarray = field(default_factory=lambda: np.zeros(3))
    robot_base_rpy: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tasks: Mapping[str, Task] = field(default_factory=dict)
    raw: Mapping[str, Any] = field(default_factory=dict)
    cameras: tuple[CameraExtrinsic, ...] = field(default_factory=_default_cameras)
    robot_tf_prefix: str = ''
    human: HumanArea | None = None
    robot_link_radii: tuple[float, ...] | None = None       # m, overrides the model's radii
    robot_acceleration: tuple[float, ...] | None = None     # rad/s^2, overrides the model's
    source: str = '<scene>'
    keepout: tuple[KeepOutBox, ...] = ()

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if not cams:
            raise ConfigError(f'{self.source}: a scene needs at least one camera')
        frames = [c.frame_id for c in cams]
        dup = sorted({f for f in frames if frames.count(f) > 1})
        if dup:
            raise ConfigError(f'{self.source}: cameras: frame_id {", ".join(dup)} declared '
                              'more than once')
        if str(self.frame).lstrip('/') in frames:
            raise ConfigError(f'{self.source}: camera frame_id {self.frame!r} is the workspace '
                              'frame')
        object.__setattr__(self, 'cameras', cams)

    def check_dof(self, dof: int, robot: str = 'the robot') -> None:
        """
        Check that every task's start and goal has one value per joint of the robot.

        Called when the robot model is known (:meth:`RobotModel.from_scene`); the length of a
        task's configurations cannot be checked while parsing, since it depends on the model.

        Raises
        ------
        ConfigError
            Naming the scene file, the task and both lengths.

        """
        for name, task in self.tasks.items():
            if task.start.size != int(dof):
                raise ConfigError(f'{self.source}: tasks.{name}: start and goal have '
                                  f'{task.start.size} joint values but {robot} has {int(dof)} '
                                  'joints')

    @property
    def camera_frames(self) -> tuple[str, ...]:
        """Frame ids of the scene's cameras, in declaration order."""
        return tuple(c.frame_id for c in self.cameras)

    def camera(self, frame_id: str) -> CameraExtrinsic:
        """Return the camera whose messages carry ``frame_id`` (ConfigError if none)."""
        key = str(frame_id).lstrip('/')
        for cam in self.cameras:
            if cam.frame_id == key:
                return cam
        raise ConfigError(f'{self.source}: no camera with frame_id {frame_id!r} (cameras: '
                          f'{", ".join(self.camera_frames)})')

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any], source: str = '<scene mapping>',
                  prefix: str = '') -> 'Scene':
        """
        Build from the parsed YAML mapping (see ``config/scene.yaml``).

        Parameters
        ----------
        cfg
            The mapping (the content of ``scene:``).
        source
            What it was read from (the file), for error messages.
        prefix
            Key path of ``cfg`` in the file (``'scene'``), for error messages.

        Raises
        ------
        ConfigError
            A key is unknown, missing or holds an invalid value; the message names
            ``source`` and the key path.

        """
        top = _Where(source, prefix)
        cfg = top.mapping(cfg, _TOP_KEYS)
        frame = cfg.get('frame', 'world')
        if not isinstance(frame, str) or not frame.strip():
            raise (top / 'frame').error(f'must be a non-empty string, got {frame!r}')
        if 'grid' not in cfg:
            raise top.error('lacks grid')
        gw = top / 'grid'
        grid_cfg = dict(gw.mapping(cfg['grid'], _GRID_KEYS))
        grid_cfg.setdefault('frame', frame)
        try:
            grid = VoxelGrid.from_config(grid_cfg)
        except (ConfigError, GridError, TypeError, ValueError) as exc:
            raise gw.error(str(exc)) from None
        rw = top / 'robot'
        robot = rw.mapping(cfg.get('robot'), _ROBOT_KEYS)
        tf_prefix = robot.get('tf_prefix', '') or ''
        if not isinstance(tf_prefix, str):
            raise (rw / 'tf_prefix').error(f'must be a string, got {tf_prefix!r}')
        obstacles = _parse_obstacles(cfg.get('obstacles'), top / 'obstacles')
        overrides = {}
        for key, field_name in (('link_radii', 'robot_link_radii'),
                                ('acceleration', 'robot_acceleration')):
            if robot.get(key) is not None:
                arr = (rw / key).joint_vector(robot[key])
                if np.any(arr < 0) or (key == 'acceleration' and np.any(arr <= 0)):
                    raise (rw / key).error(f'must be {"> 0" if key == "acceleration" else ">= 0"}'
                                           f', got {robot[key]!r}')
                overrides[field_name] = tuple(arr.tolist())
        try:
            keepout = parse_keepout(cfg.get('keepout'))
        except ConfigError as exc:
            raise (top / 'keepout').error(str(exc)) from None
        return cls(**overrides, frame=frame, grid=grid, obstacles=obstacles,
                   robot_model=str(robot.get('model', 'ur5e')),
                   robot_base_xyz=(rw / 'base_xyz').vector(robot.get('base_xyz', [0, 0, 0]), 3),
                   robot_base_rpy=(rw / 'base_rpy').vector(robot.get('base_rpy', [0, 0, 0]), 3),
                   tasks=_parse_tasks(cfg.get('tasks'), top / 'tasks'), raw=dict(cfg),
                   cameras=_parse_cameras(cfg, top), robot_tf_prefix=tf_prefix,
                   human=_parse_human(cfg.get('human'), top / 'human'), source=source,
                   keepout=keepout)

    @classmethod
    def load(cls, path: str | Path | None = None) -> 'Scene':
        """Load a scene YAML; ``None`` loads the bundled ``config/scene.yaml``."""
        path = Path(path) if path else default_scene_path()
        cfg = load_yaml_mapping(path, 'scene')
        prefix = ''
        if 'scene' in cfg:
            _Where(str(path), '').mapping(cfg, ('scene',))
            cfg, prefix = cfg['scene'], 'scene'
        return cls.from_dict(cfg, source=str(path), prefix=prefix)


def _parse_cameras(cfg: Mapping[str, Any], top: _Where) -> tuple[CameraExtrinsic, ...]:
    if 'camera' in cfg and 'cameras' in cfg:
        raise top.error('give camera (one sensor) or cameras (a list), not both')
    if 'camera' in cfg:
        return (CameraExtrinsic._parse(cfg['camera'], top / 'camera'),)
    if 'cameras' not in cfg:
        return _default_cameras()
    items = cfg['cameras']
    cw = top / 'cameras'
    if not isinstance(items, (list, tuple)) or not items:
        raise cw.error('must be a non-empty list of {frame_id, xyz, rpy | quat}')
    out = []
    for i, item in enumerate(items):
        iw = cw / i
        if isinstance(item, Mapping) and 'frame_id' not in item and 'frame' not in item:
            raise iw.error('lacks frame_id')
        out.append(CameraExtrinsic._parse(item, iw))
    return tuple(out)


def _parse_obstacles(items: Any, where: _Where) -> ObstacleSet:
    if items is None:
        return ObstacleSet()
    if not isinstance(items, (list, tuple)):
        raise where.error('must be a list')
    for i, item in enumerate(items):
        (where / i).mapping(item, _OBSTACLE_KEYS)
    try:
        return ObstacleSet.from_config(items)
    except (ConfigError, TypeError, ValueError) as exc:
        raise where.error(str(exc)) from None


def _parse_tasks(items: Any, where: _Where) -> dict[str, Task]:
    tasks = {}
    for name, t in where.mapping(items).items():
        tw = where / name
        t = tw.mapping(t, _TASK_KEYS)
        for key in ('start', 'goal'):
            if key not in t:
                raise tw.error(f'lacks {key}')
        pose = t.get('goal_pose')
        start = (tw / 'start').joint_vector(t['start'])
        goal = (tw / 'goal').joint_vector(t['goal'])
        if start.shape != goal.shape:
            raise tw.error(f'start has {start.size} joint values but goal has {goal.size}')
        try:
            cost = TaskCost.from_dict((tw / 'cost').mapping(t.get('cost'), TASK_COST_KEYS))
        except ConfigError as exc:
            if str(exc).startswith(where.source):
                raise
            raise (tw / 'cost').error(str(exc)) from None
        tasks[str(name)] = Task(str(name), start, goal,
                                None if pose is None else (tw / 'goal_pose').vector(pose, 7),
                                cost)
    return tasks


def _parse_human(cfg: Any, where: _Where) -> HumanArea | None:
    if cfg is None:
        return None
    cfg = where.mapping(cfg, _HUMAN_KEYS)
    for key in ('stand_xy', 'facing_yaw', 'floor_z'):
        if key not in cfg:
            raise where.error(f'lacks {key}')
    tasks = {}
    for name, t in where.mapping(cfg.get('tasks'), None).items():
        tw = where / 'tasks' / name
        t = tw.mapping(t, _HUMAN_TASK_KEYS)
        for key in _HUMAN_TASK_KEYS:
            if key not in t:
                raise tw.error(f'lacks {key}')
        tasks[str(name)] = HumanTaskArea(
            str(name), tuple((tw / 'work_center').vector(t['work_center'], 3).tolist()),
            (tw / 'work_radius').number(t['work_radius'], positive=True),
            tuple((tw / 'trial_duration').vector(t['trial_duration'], 2).tolist()))
    height = cfg.get('height')
    return HumanArea(tuple((where / 'stand_xy').vector(cfg['stand_xy'], 2).tolist()),
                     (where / 'facing_yaw').number(cfg['facing_yaw']),
                     (where / 'floor_z').number(cfg['floor_z']),
                     None if height is None else (where / 'height').number(height, True),
                     tasks)
