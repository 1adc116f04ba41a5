"""
Static obstacles of the work cell (tables, fixtures) as boxes and vertical cylinders.

These give eq. (5) of the paper, obstacle(p) = 1 inside an obstacle and 0 outside, both as an
exact point test (for collision checks of robot sample points) and rasterized on a voxel grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid


def _vec3(value: Any, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f'{what} must be 3 numbers, got {value!r}') from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f'{what} must be 3 finite numbers, got {value!r}')
    return arr


@dataclass(frozen=True, eq=False)
class Box:
    """Axis-aligned box: ``center`` (m, (3,)) and full edge lengths ``size`` (m, (3,))."""

    name: str
    center: np.ndarray
    size: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, 'center', _vec3(self.center, f'box {self.name} center'))
        size = _vec3(self.size, f'box {self.name} size')
        if np.any(size <= 0):
            raise ConfigError(f'box {self.name} size must be > 0, got {size}')
        object.__setattr__(self, 'size', size)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Mask (...,) of points (..., 3) inside the box grown by ``margin`` metres."""
        d = np.abs(np.asarray(points, dtype=float) - self.center) - (0.5 * self.size + margin)
        return np.all(d <= 0.0, axis=-1)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Return the signed distance in metres of points (..., 3) to the box; < 0 inside."""
        d = np.abs(np.asarray(points, dtype=float) - self.center) - 0.5 * self.size
        outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
        inside = np.minimum(np.max(d, axis=-1), 0.0)
        return outside + inside


@dataclass(frozen=True, eq=False)
class Cylinder:
    """Cylinder with a vertical (z) axis: ``center`` (m), ``radius`` (m), full ``height`` (m)."""

    name: str
    center: np.ndarray
    radius: float
    height: float

    def __post_init__(self) -> None:
        object.__setattr__(self, 'center', _vec3(self.center, f'cylinder {self.name} center'))
        try:
            ok = float(self.radius) > 0 and float(self.height) > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ConfigError(f'cylinder {self.name} radius and height must be > 0')
        object.__setattr__(self, 'radius', float(self.radius))
        object.__setattr__(self, 'height', float(self.height))

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Mask (...,) of points (..., 3) inside the cylinder grown by ``margin`` metres."""
        d = np.asarray(points, dtype=float) - self.center
        radial = np.hypot(d[..., 0], d[..., 1]) <= self.radius + margin
        return radial & (np.abs(d[..., 2]) <= 0.5 * self.height + margin)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Return the signed distance in metres of points (..., 3) to the cylinder; < 0 inside."""
        d = np.asarray(points, dtype=float) - self.center
        dr = np.hypot(d[..., 0], d[..., 1]) - self.radius
        dz = np.abs(d[..., 2]) - 0.5 * self.height
        outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
        return outside + np.minimum(np.maximum(dr, dz), 0.0)


Obstacle = Box | Cylinder


@dataclass(frozen=True, eq=False)
class ObstacleSet:
    """The static obstacles of a scene, in the workspace frame."""

    obstacles: tuple[Obstacle, ...] = ()

    @classmethod
    def from_config(cls, items: Iterable[Mapping[str, Any]] | None) -> 'ObstacleSet':
        """Build from a list of ``{type: box|cylinder, name, center, size | radius+height}``."""
        out: list[Obstacle] = []
        for n, item in enumerate(items or ()):
            if not isinstance(item, Mapping):
                raise ConfigError(f'obstacle {n} must be a mapping, got {item!r}')
            kind = str(item.get('type', '')).lower()
            name = str(item.get('name', f'obstacle_{n}'))
            try:
                if kind == 'box':
                    out.append(Box(name, item['center'], item['size']))
                elif kind == 'cylinder':
                    out.append(Cylinder(name, item['center'], item['radius'], item['height']))
                else:
                    raise ConfigError(f'obstacle {name}: type must be box or cylinder, '
                                      f'got {kind!r}')
            except KeyError as exc:
                raise ConfigError(f'obstacle {name} lacks {exc}') from None
            except (TypeError, ValueError) as exc:
                raise ConfigError(f'obstacle {name}: {exc}') from None
        return cls(tuple(out))

    def __len__(self) -> int:
        return len(self.obstacles)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Eq. (5) as a mask: points (..., 3) inside any obstacle grown by ``margin`` (m)."""
        pts = np.asarray(points, dtype=float)
        mask = np.zeros(pts.shape[:-1], dtype=bool)
        for ob in self.obstacles:
            mask |= ob.contains(pts, margin)
        return mask

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Return the signed distance in metres to the nearest obstacle; +inf if there is none."""
        pts = np.asarray(points, dtype=float)
        dist = np.full(pts.shape[:-1], np.inf)
        for ob in self.obstacles:
            dist = np.minimum(dist, ob.distance(pts))
        return dist

    def rasterize(self, grid: VoxelGrid) -> np.ndarray:
        """Eq. (5) on a grid: float array of ``grid.shape``, 1 where the voxel centre is inside."""
        return self.contains(grid.centers()).astype(float)
