"""A dense cost map on a voxel grid and its point queries (the costmap(H, p) of eqs. 6-8)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid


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
        Cost of points outside the grid, where no human was ever observed. ``None`` takes the
        smallest value of the map (the cost of an unvisited voxel in eqs. 2 and 4).
    mode
        The cost the values stand for (``occ``, ``occ_sdf`` or a free label).

    """

    grid: VoxelGrid
    values: np.ndarray
    outside: float | None = None
    mode: str = 'occ_sdf'

    def __post_init__(self) -> None:
        vals = np.array(self.grid.check_array(self.values, 'cost values'), dtype=np.float64,
                        order='C', copy=True)
        if not np.all(np.isfinite(vals)):
            raise ConfigError('cost map values must be finite')
        vals.setflags(write=False)
        object.__setattr__(self, 'values', vals)
        out = float(vals.min()) if self.outside is None else float(self.outside)
        if not np.isfinite(out):
            raise ConfigError('outside cost must be finite')
        object.__setattr__(self, 'outside', out)
        object.__setattr__(self, '_flat', vals.reshape(-1))

    def query(self, points: np.ndarray) -> np.ndarray:
        """Cost at points (..., 3) in the grid frame (metres); returns shape (...)."""
        flat, inside = self.grid.flat_index(points)
        return np.where(inside, self._flat[np.where(inside, flat, 0)], self.outside)
