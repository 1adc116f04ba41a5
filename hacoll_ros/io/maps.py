"""
MAP.npz (occupancy counts H) and COST.npz (cost layers) files.

MAP.npz: ``H`` (int64, (nx, ny, nz)), ``origin`` (3,), ``resolution`` (m), ``frame`` (str),
``shape`` (3,), ``frames`` (skeleton frames accumulated), ``dropped`` (points outside the grid),
``format`` ('hacoll_map/1') and any extra ``meta_<key>`` entries given to :func:`save_map`.

COST.npz: ``occ``, ``sdf`` (signed, metres), ``sdfH``, ``pencost``, ``obstacle``, ``cost`` (float64
on H's grid), ``origin``, ``resolution``, ``frame``, ``shape``, ``mode`` (``occ``, ``occ_sdf``
or ``custom``), ``layers`` (the layer list ``cost`` was combined from, e.g.
``penetration,obstacles``; older files lack it and get the list of their mode), one
``layer_<name>`` array per extra layer (e.g. ``layer_keepout``), ``format`` ('hacoll_cost/1').
"""

from __future__ import annotations

import os
from pathlib import Path
import tempfile
from typing import Any
import zipfile

import numpy as np

from hacoll_ros.core.cost_layers import CostLayers
from hacoll_ros.core.errors import ConfigError, GridError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.occupancy import OccupancyMap

MAP_FORMAT = 'hacoll_map/1'
COST_FORMAT = 'hacoll_cost/1'
LAYER_NAMES = ('occ', 'sdf', 'sdfH', 'pencost', 'obstacle', 'cost')


def _write_npz(path: str | Path, arrays: dict[str, Any]) -> Path:
    """Write atomically (temp file + rename) so a crash never leaves a truncated file."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + '.', suffix='.tmp', dir=path.parent or '.')
    try:
        with os.fdopen(fd, 'wb') as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _read_npz(path: str | Path, what: str) -> dict[str, np.ndarray]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ConfigError(f'{what} {path} does not exist') from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ConfigError(f'{what} {path} is not a readable .npz file: {exc}') from None


def _grid_from(data: dict[str, np.ndarray], ref_shape: tuple[int, ...], what: str
               ) -> VoxelGrid:
    for key in ('origin', 'resolution', 'frame'):
        if key not in data:
            raise ConfigError(f'{what} lacks {key!r}')
    try:
        grid = VoxelGrid(np.asarray(data['origin'], dtype=float),
                         float(data['resolution']), tuple(int(s) for s in ref_shape),
                         str(data['frame']))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f'{what} has an invalid grid: {exc}') from None
    if 'shape' in data and tuple(int(s) for s in data['shape']) != grid.shape:
        raise ConfigError(f'{what}: shape {tuple(data["shape"])} does not match its arrays '
                          f'{grid.shape}')
    return grid


def save_map(path: str | Path, occupancy: OccupancyMap, **meta: Any) -> Path:
    """Write an occupancy map to MAP.npz; ``meta`` values are stored as ``meta_<key>``."""
    g = occupancy.grid
    arrays: dict[str, Any] = {
        'format': np.array(MAP_FORMAT), 'H': np.asarray(occupancy.counts, dtype=np.int64),
        'origin': g.origin, 'resolution': np.array(g.resolution), 'frame': np.array(g.frame),
        'shape': np.array(g.shape, dtype=np.int64), 'frames': np.array(occupancy.frames),
        'dropped': np.array(occupancy.dropped),
    }
    for key, value in meta.items():
        arrays[f'meta_{key}'] = np.asarray(value)
    return _write_npz(path, arrays)


def load_map(path: str | Path) -> OccupancyMap:
    """Read a MAP.npz written by :func:`save_map` (or any npz with H/origin/resolution/frame)."""
    data = _read_npz(path, 'map')
    if 'H' not in data:
        raise ConfigError(f'map {path} lacks the counts array H')
    H = data['H']
    if H.ndim != 3:
        raise ConfigError(f'map {path}: H must be 3-D, got shape {H.shape}')
    grid = _grid_from(data, H.shape, f'map {path}')
    try:
        return OccupancyMap(grid, H, frames=int(data.get('frames', 0)),
                            dropped=int(data.get('dropped', 0)))
    except GridError as exc:
        raise ConfigError(f'map {path}: {exc}') from None


def load_map_meta(path: str | Path) -> dict[str, Any]:
    """Read the ``meta_<key>`` entries of a MAP.npz as plain Python values."""
    data = _read_npz(path, 'map')
    return {k[5:]: data[k].tolist() for k in data if k.startswith('meta_')}


def save_cost_layers(path: str | Path, layers: CostLayers) -> Path:
    """Write every cost layer and the grid to COST.npz."""
    g = layers.grid
    arrays: dict[str, Any] = {name: getattr(layers, name) for name in LAYER_NAMES}
    arrays.update({'format': np.array(COST_FORMAT), 'origin': g.origin,
                   'resolution': np.array(g.resolution), 'frame': np.array(g.frame),
                   'shape': np.array(g.shape, dtype=np.int64), 'mode': np.array(layers.mode),
                   'layers': np.array(layers.layers)})
    arrays.update({f'layer_{name}': values for name, values in layers.extra.items()})
    return _write_npz(path, arrays)


def load_cost_layers(path: str | Path) -> CostLayers:
    """Read a COST.npz written by :func:`save_cost_layers`."""
    data = _read_npz(path, 'cost file')
    missing = [n for n in LAYER_NAMES if n not in data]
    if missing:
        raise ConfigError(f'cost file {path} lacks layers {missing}')
    shape = data['cost'].shape
    if len(shape) != 3:
        raise ConfigError(f'cost file {path}: layers must be 3-D, got {shape}')
    grid = _grid_from(data, shape, f'cost file {path}')
    try:
        return CostLayers(*(data[n] for n in LAYER_NAMES), grid=grid,
                          mode=str(data.get('mode', 'occ_sdf')),
                          layers=str(data.get('layers', '')),
                          extra={k[6:]: data[k] for k in data if k.startswith('layer_')})
    except GridError as exc:
        raise ConfigError(f'cost file {path}: {exc}') from None
