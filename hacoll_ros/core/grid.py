"""
Voxel grid geometry: the paper's mapping m(p) = (i, j, k) and its inverse.

A grid is an axis-aligned box in a named frame, split into cubic voxels of edge ``resolution``
metres. Voxel (i, j, k) covers ``origin + [i, i+1) * resolution`` on x (likewise y, z). Points
outside the box have no voxel: they are reported by a mask, never wrapped or clipped into the
border.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from hacoll_ros.core.errors import ConfigError, GridError


@dataclass(frozen=True, eq=False)
class VoxelGrid:
    """
    Geometry of a 3D voxel grid.

    Parameters
    ----------
    origin
        Corner of voxel (0, 0, 0) with the lowest x, y, z, metres, shape (3,).
    resolution
        Voxel edge length, metres (> 0).
    shape
        Number of voxels along x, y, z.
    frame
        Frame the grid is expressed in (``header.frame_id`` of its messages).

    """

    origin: np.ndarray
    resolution: float
    shape: tuple[int, int, int]
    frame: str = 'world'
    _origin_key: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            origin = np.asarray(self.origin, dtype=float).reshape(-1)
            res = float(self.resolution)
            shape_f = np.asarray(self.shape, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ConfigError(f'grid origin, resolution and shape must be numbers, got '
                              f'{self.origin!r}, {self.resolution!r}, {self.shape!r}') from None
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise ConfigError(f'grid origin must be 3 finite numbers, got {self.origin!r}')
        if not np.isfinite(res) or res <= 0.0:
            raise ConfigError(f'grid resolution must be > 0 m, got {self.resolution!r}')
        if (shape_f.shape != (3,) or not np.all(np.isfinite(shape_f)) or np.any(shape_f < 1)
                or np.any(shape_f != np.round(shape_f))):
            raise ConfigError(f'grid shape must be 3 positive integers, got {self.shape!r}')
        shape = tuple(int(s) for s in shape_f)
        if not isinstance(self.frame, str) or not self.frame:
            raise ConfigError('grid frame must be a non-empty string')
        origin.setflags(write=False)
        object.__setattr__(self, 'origin', origin)
        object.__setattr__(self, 'resolution', res)
        object.__setattr__(self, 'shape', shape)
        object.__setattr__(self, '_origin_key', tuple(np.round(origin, 9)))

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_bounds(cls, lower: np.ndarray, upper: np.ndarray, resolution: float,
                    frame: str = 'world') -> 'VoxelGrid':
        """Grid covering the box [lower, upper] (metres); the upper edge is rounded up."""
        try:
            lower = np.asarray(lower, dtype=float)
            upper = np.asarray(upper, dtype=float)
            resolution = float(resolution)
        except (TypeError, ValueError):
            raise ConfigError(f'grid bounds and resolution must be numbers, got {lower!r}, '
                              f'{upper!r}, {resolution!r}') from None
        if not np.isfinite(resolution) or resolution <= 0.0:
            raise ConfigError(f'grid resolution must be > 0 m, got {resolution!r}')
        if lower.shape != (3,) or upper.shape != (3,) or np.any(upper <= lower):
            raise ConfigError(f'grid bounds must have upper > lower, got {lower} {upper}')
        shape = np.ceil((upper - lower) / float(resolution) - 1e-9).astype(int)
        return cls(lower, resolution, tuple(shape), frame)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> 'VoxelGrid':
        """Build from a mapping with ``origin``, ``resolution`` and ``shape`` or ``upper``."""
        try:
            if 'shape' in cfg:
                return cls(cfg['origin'], cfg['resolution'], tuple(cfg['shape']),
                           cfg.get('frame', 'world'))
            return cls.from_bounds(cfg['origin'], cfg['upper'], cfg['resolution'],
                                   cfg.get('frame', 'world'))
        except KeyError as exc:
            raise ConfigError(f'grid config lacks {exc}') from None

    def to_config(self) -> dict:
        """Plain mapping that :meth:`from_config` accepts."""
        return {'origin': self.origin.tolist(), 'resolution': self.resolution,
                'shape': list(self.shape), 'frame': self.frame}

    # -- geometry -------------------------------------------------------------------------
    @property
    def size(self) -> int:
        """Return the number of voxels."""
        return int(np.prod(self.shape))

    @property
    def upper(self) -> np.ndarray:
        """Corner opposite to ``origin``, metres."""
        return self.origin + np.asarray(self.shape) * self.resolution

    def same_geometry(self, other: 'VoxelGrid') -> bool:
        """Tell whether both grids have the same frame, origin, resolution and shape."""
        return (self.frame == other.frame and self.shape == other.shape
                and abs(self.resolution - other.resolution) < 1e-12
                and self._origin_key == other._origin_key)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, VoxelGrid) and self.same_geometry(other)

    def __hash__(self) -> int:
        return hash((self.frame, self.shape, round(self.resolution, 12), self._origin_key))

    def require_same(self, other: 'VoxelGrid') -> None:
        """Raise GridError unless ``other`` has the same geometry."""
        if not self.same_geometry(other):
            raise GridError(f'grids differ: {self} vs {other}')

    def index(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Map points to voxel indices, m(p) of the paper.

        Parameters
        ----------
        points
            Points in the grid frame, metres, shape (..., 3).

        Returns
        -------
        ijk
            Integer voxel indices, shape (..., 3); meaningless where ``inside`` is False.
        inside
            Boolean mask, shape (...): finite points that fall inside the grid.

        """
        pts = np.asarray(points, dtype=float)
        if pts.shape[-1:] != (3,):
            raise GridError(f'points must have shape (..., 3), got {pts.shape}')
        with np.errstate(invalid='ignore'):
            f = np.floor((pts - self.origin) / self.resolution)
            inside = np.all((f >= 0) & (f < np.asarray(self.shape)), axis=-1)
        ijk = np.where(inside[..., None], f, 0).astype(np.intp)
        return ijk, inside

    def flat_index(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like :meth:`index` but returns C-order flat indices into an array of ``shape``."""
        ijk, inside = self.index(points)
        nx, ny, nz = self.shape
        flat = (ijk[..., 0] * ny + ijk[..., 1]) * nz + ijk[..., 2]
        return flat, inside

    def centers(self, ijk: np.ndarray | None = None) -> np.ndarray:
        """Voxel centres, metres: of the given (..., 3) indices, or of all voxels (nx,ny,nz,3)."""
        if ijk is None:
            axes = [self.origin[a] + (np.arange(self.shape[a]) + 0.5) * self.resolution
                    for a in range(3)]
            return np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1)
        return self.origin + (np.asarray(ijk, dtype=float) + 0.5) * self.resolution

    def check_array(self, values: np.ndarray, name: str = 'array') -> np.ndarray:
        """Return ``values`` as an array after checking it has this grid's shape."""
        arr = np.asarray(values)
        if arr.shape != self.shape:
            raise GridError(f'{name} has shape {arr.shape}, grid is {self.shape}')
        return arr
