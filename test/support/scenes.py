"""Small scene YAML files (the config/scene.yaml shape) for the tests."""

from __future__ import annotations

from pathlib import Path

import yaml


def write_scene(path: Path, *, origin, upper, resolution: float, obstacles=(),
                camera: dict | None = None, robot: dict | None = None,
                frame: str = 'world') -> Path:
    """Write ``{'scene': {frame, grid, obstacles[, camera][, robot]}}`` to ``path``.

    ``origin``/``upper`` are the grid corners (m), ``resolution`` the voxel edge (m),
    ``obstacles`` a list of obstacle mappings. Returns ``path``.
    """
    scene = {
        'frame': frame,
        'grid': {'origin': list(origin), 'upper': list(upper), 'resolution': resolution},
        'obstacles': list(obstacles),
    }
    if camera is not None:
        scene['camera'] = camera
    if robot is not None:
        scene['robot'] = robot
    path.write_text(yaml.safe_dump({'scene': scene}))
    return path


def write_table_cell(path: Path) -> Path:
    """Write the planner tests' cell to ``path``: a ur5e (``tf_prefix`` 'arm_') over a table.

    Grid [-0.6, -0.6, -0.2] .. [1.0, 1.4, 1.0] m at 0.1 m, one box 'table' (1.3 x 1.5 x
    0.06 m) just below the robot base. Returns ``path``.
    """
    return write_scene(path, origin=[-0.6, -0.6, -0.2], upper=[1.0, 1.4, 1.0],
                       resolution=0.1, robot={'model': 'ur5e', 'tf_prefix': 'arm_'},
                       obstacles=[{'type': 'box', 'name': 'table', 'center': [0.25, 0.25, -0.03],
                                   'size': [1.3, 1.5, 0.06]}])
