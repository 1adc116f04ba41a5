"""
The work cell: grid, static obstacles, robot base pose, the human's work area, tasks A -> B.

Loaded from ``config/scene.yaml`` (or any YAML of the same layout, see that file).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from hacoll_ros.core.config import load_yaml_mapping
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.obstacles import ObstacleSet

PACKAGE_ROOT = Path(__file__).resolve().parents[2]


def default_config_dir() -> Path:
    """``config/`` of the source tree, or ``share/hacoll_ros/config`` of an install."""
    src = PACKAGE_ROOT / 'config'
    if (src / 'scene.yaml').exists():
        return src
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('hacoll_ros')) / 'config'
    except Exception:  # noqa: BLE001 - no ament index: fall back to the source layout
        return src


def default_scene_path() -> Path:
    """Path of the bundled scene description."""
    return default_config_dir() / 'scene.yaml'


@dataclass(frozen=True, eq=False)
class Task:
    """A robot motion task of the paper: move from joint configuration ``start`` to ``goal``."""

    name: str
    start: np.ndarray
    goal: np.ndarray
    goal_pose: np.ndarray | None = None  # (7,) x y z qx qy qz qw in the workspace frame


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything static about the cell, in the workspace frame (metres, radians)."""

    frame: str
    grid: VoxelGrid
    obstacles: ObstacleSet
    robot_model: str = 'ur5e'
    robot_base_xyz: np.ndarray = field(default_factory=lambda: np.zeros(3))
    robot_base_rpy: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tasks: Mapping[str, Task] = field(default_factory=dict)
    raw: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any]) -> 'Scene':
        """Build from the parsed YAML mapping (see ``config/scene.yaml``)."""
        try:
            frame = str(cfg.get('frame', 'world'))
            grid_cfg = dict(cfg['grid'])
            grid_cfg.setdefault('frame', frame)
            grid = VoxelGrid.from_config(grid_cfg)
            robot = cfg.get('robot', {})
            tasks = {}
            for name, t in (cfg.get('tasks') or {}).items():
                start = np.asarray(t['start'], dtype=float)
                goal = np.asarray(t['goal'], dtype=float)
                if start.shape != (6,) or goal.shape != (6,):
                    raise ConfigError(f'task {name}: start and goal need 6 joint values')
                pose = t.get('goal_pose')
                tasks[name] = Task(name, start, goal,
                                   None if pose is None else np.asarray(pose, dtype=float))
        except KeyError as exc:
            raise ConfigError(f'scene config lacks {exc}') from None
        return cls(frame=frame, grid=grid,
                   obstacles=ObstacleSet.from_config(cfg.get('obstacles')),
                   robot_model=str(robot.get('model', 'ur5e')),
                   robot_base_xyz=np.asarray(robot.get('base_xyz', [0, 0, 0]), dtype=float),
                   robot_base_rpy=np.asarray(robot.get('base_rpy', [0, 0, 0]), dtype=float),
                   tasks=tasks, raw=dict(cfg))

    @classmethod
    def load(cls, path: str | Path | None = None) -> 'Scene':
        """Load a scene YAML; ``None`` loads the bundled ``config/scene.yaml``."""
        path = Path(path) if path else default_scene_path()
        cfg = load_yaml_mapping(path, 'scene')
        if 'scene' in cfg:
            cfg = cfg['scene']
        return cls.from_dict(cfg)
