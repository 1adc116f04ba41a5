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
