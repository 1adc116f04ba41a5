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

Both loaders validate every entry they use (present, numeric or string as documented, the
documented shape) and fail with one :class:`~hacoll_ros.core.errors.ConfigError` naming the
file and the entry for anything else - a truncated or non-zip file, a corrupt member, wrong
keys, dtypes or shapes - never with another exception. Every reader (``hacoll costmap``,
``plot-map``, ``plan --map``, ``demo``, ``occupancy_mapper``'s ``initial_map``) goes through them.
"""

from __future__ import annotations

import os
from pathlib import Path
import struct
import tempfile
from typing import Any
import zipfile
import zlib

import numpy as np

from hacoll_ros.core.maps.cost_layers import check_sdf_units, CostLayers
from hacoll_ros.core.errors import ConfigError, GridError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.human.occupancy import OccupancyMap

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
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error, struct.error,
            KeyError, NotImplementedError, RuntimeError, TypeError) as exc:
        # truncated/corrupt zip members raise any of these from inside numpy/zipfile
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f'{what} {path} is not a readable .npz file: {reason}') from None


def _scalar(data: dict[str, np.ndarray], key: str, kinds: str, what: str) -> Any:
    """Return the single value of entry ``key`` (dtype kind one of ``kinds``)."""
    arr = data[key]
    if arr.dtype.kind not in kinds or arr.size != 1:
        raise ConfigError(f'{what}: {key!r} must be a single '
                          f'{"string" if kinds == "US" else "number"}, got dtype {arr.dtype} '
                          f'shape {arr.shape}')
    value = arr.reshape(-1)[0].item()
    if kinds != 'US' and not np.isfinite(value):
        raise ConfigError(f'{what}: {key!r} must be finite, got {value}')
    return value


def _counter(data: dict[str, np.ndarray], key: str, what: str) -> int:
    """Return the optional non-negative integer entry ``key`` (0 when absent)."""
    if key not in data:
        return 0
    value = _scalar(data, key, 'iub', what)
    if value < 0:
        raise ConfigError(f'{what}: {key!r} must be >= 0, got {value}')
    return int(value)


def _check_array(arr: np.ndarray, key: str, what: str, kinds: str, ndim: int) -> None:
    if arr.dtype.kind not in kinds:
        raise ConfigError(f'{what}: {key!r} must be numeric, got dtype {arr.dtype}')
    if arr.ndim != ndim:
        raise ConfigError(f'{what}: {key!r} must be {ndim}-D, got shape {arr.shape}')


def _grid_from(data: dict[str, np.ndarray], ref_shape: tuple[int, ...], what: str
               ) -> VoxelGrid:
    for key in ('origin', 'resolution', 'frame'):
        if key not in data:
            raise ConfigError(f'{what} lacks {key!r}')
    origin = data['origin']
    _check_array(origin, 'origin', what, 'iuf', 1)
    if origin.shape != (3,):
        raise ConfigError(f'{what}: \'origin\' must hold 3 numbers, got shape {origin.shape}')
    resolution = _scalar(data, 'resolution', 'iuf', what)
    frame = _scalar(data, 'frame', 'US', what)
    if isinstance(frame, bytes):
        frame = frame.decode('utf-8', 'replace')
    try:
        grid = VoxelGrid(origin.astype(float), float(resolution),
                         tuple(int(s) for s in ref_shape), str(frame))
    except (TypeError, ValueError, ConfigError) as exc:
        raise ConfigError(f'{what} has an invalid grid: {exc}') from None
    if 'shape' in data:
        shape = data['shape']
        _check_array(shape, 'shape', what, 'iu', 1)
        if tuple(int(s) for s in shape) != grid.shape:
            raise ConfigError(f'{what}: shape {tuple(int(s) for s in shape)} does not match '
                              f'its arrays {grid.shape}')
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
    what = f'map {path}'
    if 'H' not in data:
        raise ConfigError(f'{what} lacks the counts array H (keys: {sorted(data)})')
    H = data['H']
    _check_array(H, 'H', what, 'iubf', 3)
    if H.dtype.kind == 'u' and H.size and int(H.max()) > np.iinfo(np.int64).max:
        raise ConfigError(f'{what}: counts above the int64 range')
    grid = _grid_from(data, H.shape, what)
    try:
        return OccupancyMap(grid, H, frames=_counter(data, 'frames', what),
                            dropped=_counter(data, 'dropped', what))
    except GridError as exc:
        raise ConfigError(f'{what}: {exc}') from None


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
                   'layers': np.array(layers.layers),
                   'sdf_units': np.array(str(layers.sdf_units))})
    arrays.update({f'layer_{name}': values for name, values in layers.extra.items()})
    return _write_npz(path, arrays)


def load_cost_layers(path: str | Path) -> CostLayers:
    """Read a COST.npz written by :func:`save_cost_layers`."""
    data = _read_npz(path, 'cost file')
    missing = [n for n in LAYER_NAMES if n not in data]
    if missing:
        raise ConfigError(f'cost file {path} lacks layers {missing}')
    for name in LAYER_NAMES:
        _check_array(data[name], name, f'cost file {path}', 'iubf', 3)
    shape = data['cost'].shape
    grid = _grid_from(data, shape, f'cost file {path}')
    try:
        return CostLayers(*(data[n] for n in LAYER_NAMES), grid=grid,
                          mode=str(data.get('mode', 'occ_sdf')),
                          layers=str(data.get('layers', '')),
                          extra={k[6:]: data[k] for k in data if k.startswith('layer_')},
                          # files before issue 16 have no sdf_units: their sdf was in metres
                          sdf_units=check_sdf_units(str(data.get('sdf_units', 'm')),
                                                    'sdf_units'))
    except (GridError, ConfigError) as exc:
        raise ConfigError(f'cost file {path}: {exc}') from None
