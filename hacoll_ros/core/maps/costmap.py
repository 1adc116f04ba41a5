"""A dense cost map on a voxel grid and its point queries (the costmap(H, p) of eqs. 6-8)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid

#: How a :class:`CostMap` prices points outside its grid: the nearest grid voxel's value
#: (``edge``, the default: unknown space costs what the grid's boundary costs there) or the
#: map's smallest value (``min``, the behaviour before issue 16: leaving the grid was free).
OUTSIDE_POLICIES = ('edge', 'min')


@dataclass(frozen=True, eq=False)
class CostMap:
    """
    Cost values on a grid, queried by the nearest voxel (the paper's m(p)).

    Parameters
    ----------
    grid
        Geometry of ``values``.
    values
        Cost per voxel, dimensionless, shape ``grid.shape``; finite.
    outside
        Cost of points outside the grid, where nothing was ever observed. ``None`` or
        ``'edge'`` (the default): the value of the nearest grid voxel, i.e. the map extended
        constantly beyond its boundary, so leaving the grid is never cheaper than staying at
        its edge; ``'min'``: the smallest value of the map (leaving the grid is as cheap as
        the best known voxel: the planner's cheapest move is out of the grid); a number: that
        constant. Stored as ``None`` for ``edge``, else as the float.
    mode
        The cost the values stand for (``occ``, ``occ_sdf`` or a free label).

    """

    grid: VoxelGrid
    values: np.ndarray
    outside: Any = None
    mode: str = 'occ_sdf'

    def __post_init__(self) -> None:
        vals = np.array(self.grid.check_array(self.values, 'cost values'), dtype=np.float64,
                        order='C', copy=True)
        if not np.all(np.isfinite(vals)):
            raise ConfigError('cost map values must be finite')
        vals.setflags(write=False)
        object.__setattr__(self, 'values', vals)
        out = self.outside
        if out is None or (isinstance(out, str) and out == 'edge'):
            out = None
        elif isinstance(out, str) and out == 'min':
            out = float(vals.min())
        elif isinstance(out, str) or isinstance(out, bool):
            raise ConfigError(f'outside cost must be a number or one of {OUTSIDE_POLICIES}, '
                              f'got {self.outside!r}')
        else:
            try:
                out = float(out)
            except (TypeError, ValueError):
                out = float('nan')
            if not np.isfinite(out):
                raise ConfigError(f'outside cost must be finite, got {self.outside!r}')
        object.__setattr__(self, 'outside', out)
        object.__setattr__(self, '_flat', vals.reshape(-1))

    @property
    def edge_extended(self) -> bool:
        """Return True when points outside the grid read the nearest grid voxel."""
        return self.outside is None

    def query(self, points: np.ndarray) -> np.ndarray:
        """Cost at points (..., 3) in the grid frame (metres); returns shape (...)."""
        if self.outside is None:
            pts = np.asarray(points, dtype=float)
            g = self.grid
            ijk = np.floor((pts - np.asarray(g.origin, dtype=float)) / g.resolution)
            # NaN coordinates land on voxel 0 of their axis (as the planner's lookup does)
            ijk = np.nan_to_num(ijk, nan=0.0, posinf=0.0, neginf=0.0)
            hi = np.asarray(g.shape) - 1
            ijk = np.clip(ijk, 0, hi).astype(np.intp)
            nx, ny, nz = g.shape
            return self._flat[(ijk[..., 0] * ny + ijk[..., 1]) * nz + ijk[..., 2]]
        flat, inside = self.grid.flat_index(points)
        return np.where(inside, self._flat[np.where(inside, flat, 0)], self.outside)
