"""
Cost layers from the occupancy map H: eqs. (2)-(7) of the paper.

- occH (eq. 2): ``log(H + 1) / log(maxH + 1)`` where H > 0 and ``log(0.9 + 1) / log(maxH + 1)``
  where H = 0 (the paper prints ``log(H[m(p) + 1])``, a typo). An empty map (maxH = 0) has
  no human information: occH = 0 everywhere.
- sdf (the sdf(H, p) of eq. 3): signed distance in metres to the boundary of the
  human-occupied region O = {H >= occupied_min_count}, negative inside, positive outside.
  Boundary convention: the boundary is the set of voxel faces between an occupied and a free
  voxel, so a voxel's value is the Euclidean distance between its centre and the nearest centre
  of the other class minus half a voxel: ``sdf = d_free - res/2`` for a free voxel,
  ``sdf = -(d_occupied - res/2)`` for an occupied one. Neighbours across the boundary get
  +-res/2 and the trilinear interpolation of the field is 0 exactly on the boundary faces.
  The grid border is no boundary: what lies outside the grid is unknown, not free.
  (The ``edt`` backend computes in float32: values agree with scipy to ~1e-7 m.)
  Degenerate maps: with no occupied voxel sdf = +D everywhere, with no free voxel sdf = -D,
  D being the grid's diagonal length (larger than any distance inside the grid).
- sdfH (eq. 3): ``(atan(maxSH) - atan(sdf)) / (atan(maxSH) - atan(minSH))`` with maxSH and
  minSH the largest and smallest sdf of the map; when maxSH = minSH (a degenerate map) sdfH is
  0 without occupied voxels and 1 when every voxel is occupied. The sdf enters the atan in
  metres (default) or, with the ``units: voxels`` option of the ``distance`` and
  ``penetration`` layers, in voxel edges (sdf / resolution): the paper does not state its unit.
- pencost (eq. 4) = occH * sdfH; obstacle (eq. 5) = 1 where a voxel centre is inside a static
  obstacle; cost = occH + obstacle (eq. 6, mode ``occ``) or pencost + obstacle (eq. 7, mode
  ``occ_sdf``).

The combined cost is composed of layers (:mod:`hacoll_ros.core.maps.layers`): ``occupancy`` (occH),
``distance`` (sdfH), ``penetration`` (pencost), ``obstacles`` and any registered layer, each
with a rule and a weight; the modes ``occ`` and ``occ_sdf`` are the presets ``occupancy +
obstacles`` and ``penetration + obstacles``. :class:`LayerContext` holds the inputs (H,
obstacles, keep-out boxes) and computes the products of H once for all layers;
:class:`LayeredCostmap` keeps the layers, updates the ones that are not current and combines
them with :func:`hacoll_ros.core.maps.layers.combine`, the one place the cost is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import logging
import math
from typing import Any, Mapping, Sequence

import numpy as np

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError, GridError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.maps.layers import (combine, layers_label, LayerSpec, make_layers,
                                         parse_layers, PRESETS, preset_of)
from hacoll_ros.core.maps.obstacles import Box, Cylinder, ObstacleSet
from hacoll_ros.core.maps.sdf_units import check_sdf_units, SDF_UNITS  # noqa: F401 - re-exported

_LOG = logging.getLogger(__name__)

try:  # the edt package is 2-4x faster than scipy on 100^3 grids
    import edt as _edt
except ImportError:  # pragma: no cover - exercised only without the package
    _edt = None
    _LOG.debug('edt package not available: signed distance falls back to scipy')

MODES = tuple(PRESETS)

#: Default length (m) of one unit of the sdf inside eq. (3)'s atan (issue 16): in metres the
#: bundled grid's distances (-0.13 .. 1.41 m) stay on atan's linear part, so sdfH falls all
#: the way to the grid's edge and STOMP Occ+SDF paths were 3.2-3.3x the baseline's; in 5 cm
#: units sdfH falls off within ~0.2 m of the region (results/cost_sweep.md).
DEFAULT_SDF_UNITS = 0.05

#: Label of a cost built from a layer list that is no preset.
CUSTOM = 'custom'


@dataclass(frozen=True)
class CostLayerOptions:
    """
    Options of :func:`build_cost_layers`.

    Parameters
    ----------
    mode
        ``occ`` (eq. 6) or ``occ_sdf`` (eq. 7): the preset used when ``layers`` is empty. With
        ``layers`` it becomes the preset the list equals, or ``custom``.
    layers
        Layer list (see :func:`hacoll_ros.core.maps.layers.parse_layers`: names,
        ``name:rule:weight`` strings, mappings, a preset name); empty = the preset ``mode``. Stored
        parsed, as a tuple of :class:`~hacoll_ros.core.maps.layers.LayerSpec` (``()`` when not
        given; ``specs`` is the list in effect either way).
    empty_value
        The stand-in count of an unvisited voxel in eq. (2) (paper: 0.9); in [0, 1).
    occupied_min_count
        Voxels with H >= this count form the human-occupied region of the sdf (>= 1).
    threads
        Threads of the ``edt`` distance transform.
    sdf_units
        The length that counts as one inside eq. (3)'s atan, for the ``distance`` and
        ``penetration`` layers that do not set their own ``units``: a length in metres (default
        :data:`DEFAULT_SDF_UNITS`, 0.05 m), ``'m'`` (the sdf in metres, the default before
        issue 16) or ``'voxels'`` (the grid's resolution).

    """

    mode: str = 'occ_sdf'
    empty_value: float = 0.9
    occupied_min_count: int = 1
    threads: int = 2
    layers: Any = ()
    sdf_units: Any = None

    def __post_init__(self) -> None:
        given = self.layers if not isinstance(self.layers, str) else self.layers.strip()
        if given:
            specs = parse_layers(given)
            object.__setattr__(self, 'layers', specs)
            object.__setattr__(self, 'mode', preset_of(specs) or CUSTOM)
        else:
            if self.mode not in MODES:
                raise ConfigError(f'cost mode must be one of {MODES}, got {self.mode!r}')
            object.__setattr__(self, 'layers', ())
        ev = float(self.empty_value)
        if not (np.isfinite(ev) and 0.0 <= ev < 1.0):
            raise ConfigError(f'empty_value must be in [0, 1), got {self.empty_value!r}')
        object.__setattr__(self, 'empty_value', ev)
        omc = int(self.occupied_min_count)
        if omc < 1 or omc != self.occupied_min_count:
            raise ConfigError('occupied_min_count must be an integer >= 1, got '
                              f'{self.occupied_min_count!r}')
        object.__setattr__(self, 'occupied_min_count', omc)
        th = int(self.threads)
        if th < 1 or th > 64:
            raise ConfigError(f'threads must be in 1..64, got {self.threads!r}')
        object.__setattr__(self, 'threads', th)
        units = DEFAULT_SDF_UNITS if self.sdf_units is None else self.sdf_units
        object.__setattr__(self, 'sdf_units', check_sdf_units(units, 'sdf_units'))

    @property
    def specs(self) -> tuple[LayerSpec, ...]:
        """Return the layer list in effect: ``layers``, or the preset ``mode`` when empty."""
        return self.layers or parse_layers(None, self.mode)


def _counts(H: np.ndarray) -> np.ndarray:
    arr = np.asarray(H)
    if arr.ndim != 3:
        raise GridError(f'H must be a 3-D array, got shape {arr.shape}')
    if arr.dtype.kind == 'f' and not np.all(np.isfinite(arr)):
        raise GridError('H must be finite')
    if arr.size and arr.min() < 0:
        raise GridError('H must be >= 0')
    return arr


def occ_layer(H: np.ndarray, empty_value: float = 0.9) -> np.ndarray:
    """
    Eq. (2): occH of every voxel, dimensionless in [0, 1].

    Parameters
    ----------
    H
        Occupancy counts, shape (nx, ny, nz), >= 0.
    empty_value
        Stand-in count of unvisited voxels (0.9).

    Returns
    -------
    numpy.ndarray
        float64 array of H's shape; all zeros when maxH = 0.

    """
    arr = _counts(H)
    max_h = float(arr.max()) if arr.size else 0.0
    if max_h <= 0.0:
        return np.zeros(arr.shape)
    denom = math.log(max_h + 1.0)
    if arr.dtype.kind in 'iub' and max_h <= 1 << 20:
        # H takes few distinct values: a lookup table is much faster than log over the grid
        table = np.log1p(np.arange(int(max_h) + 1, dtype=float)) / denom
        table[0] = math.log1p(empty_value) / denom
        return table[arr]
    out = np.log1p(arr.astype(float))
    out[arr == 0] = math.log1p(empty_value)
    out /= denom
    return out


def _edt_pair_scipy(occupied: np.ndarray, resolution: float) -> np.ndarray:
    from scipy import ndimage
    d_out = ndimage.distance_transform_edt(~occupied, sampling=resolution)
    d_in = ndimage.distance_transform_edt(occupied, sampling=resolution)
    return np.where(occupied, d_in, d_out)


def signed_distance(occupied: np.ndarray, resolution: float, threads: int = 2,
                    backend: str = 'auto') -> np.ndarray:
    """
    Signed distance (metres) to the boundary of the occupied region (see module doc).

    Parameters
    ----------
    occupied
        Boolean grid, True in the human-occupied region.
    resolution
        Voxel edge length, metres.
    threads
        Threads of the ``edt`` backend.
    backend
        ``auto`` (``edt`` when importable, else scipy), ``edt`` or ``scipy``.

    Returns
    -------
    numpy.ndarray
        float64 array of the same shape: negative inside, positive outside.

    """
    occ = np.ascontiguousarray(np.asarray(occupied, dtype=bool))
    res = float(resolution)
    if not (np.isfinite(res) and res > 0):
        raise ConfigError(f'resolution must be > 0 m, got {resolution!r}')
    diag = float(np.linalg.norm(np.asarray(occ.shape, dtype=float))) * res
    n_occ = int(occ.sum())
    if n_occ == 0:
        return np.full(occ.shape, diag)
    if n_occ == occ.size:
        return np.full(occ.shape, -diag)
    if backend not in ('auto', 'edt', 'scipy'):
        raise ConfigError(f'unknown distance backend {backend!r}')
    if backend == 'edt' and _edt is None:
        raise ConfigError('the edt package is not installed')
    if backend == 'scipy' or _edt is None:
        dist = _edt_pair_scipy(occ, res)
    else:
        # one multi-label pass: the distance of every voxel to the nearest voxel centre of
        # the other label, i.e. d_in on occupied voxels and d_out on free ones
        labels = occ.view(np.uint8) + np.uint8(1)
        dist = _edt.edt(labels, anisotropy=(res, res, res), black_border=False,
                        parallel=int(threads)).astype(np.float64, copy=False)
    half = 0.5 * res
    dist -= half
    np.negative(dist, out=dist, where=occ)
    return dist


def sdf_scale(units: Any, resolution: float | None = None) -> float:
    """Return the length (m) of one unit of ``units`` (``voxels``: the resolution)."""
    u = check_sdf_units(units)
    if u == 'm':
        return 1.0
    if u == 'voxels':
        res = float(resolution) if resolution is not None else math.nan
        if not (math.isfinite(res) and res > 0):
            raise ConfigError(f'sdf in voxels needs a resolution > 0 m, got {resolution!r}')
        return res
    return float(u)


def sdf_layer(sdf: np.ndarray, occupied_any: bool | None = None, units: str = 'm',
              resolution: float | None = None) -> np.ndarray:
    """
    Eq. (3): sdfH from the signed distance field, dimensionless in [0, 1].

    Eq. (3) takes atan of the distance, so its shape depends on the unit: in metres (the
    default) the bundled grid's distances (up to ~1.5 m) stay on the near-linear part of atan;
    in voxels (``sdf / resolution``) they saturate a few voxels from the region. The
    normalisation by atan(maxSH) - atan(minSH) keeps sdfH in [0, 1] in both.

    Parameters
    ----------
    sdf
        Signed distance, metres (from :func:`signed_distance`).
    occupied_any
        For a constant field (maxSH = minSH): whether the map has occupied voxels (then 1
        everywhere) or not (0). ``None`` infers it from the sign of the field.
    units
        ``m`` (metres), ``voxels`` (the distance divided by ``resolution``) or a length in
        metres (the distance divided by it: atan(sdf / units)).
    resolution
        Voxel edge length, metres; required for ``units='voxels'``.

    Returns
    -------
    numpy.ndarray
        float64 array of the same shape: 1 at the deepest inside point, 0 farthest outside.

    """
    s = np.asarray(sdf, dtype=float)
    scale = sdf_scale(units, resolution)
    if scale != 1.0:
        s = s / scale
    if s.size == 0:
        return np.zeros(s.shape)
    if not np.all(np.isfinite(s)):
        raise GridError('sdf must be finite')
    max_sh, min_sh = float(s.max()), float(s.min())
    if max_sh == min_sh:
        full = (min_sh < 0) if occupied_any is None else bool(occupied_any)
        return np.full(s.shape, 1.0 if full else 0.0)
    top = math.atan(max_sh)
    out = np.arctan(s)
    np.subtract(top, out, out=out)
    out /= top - math.atan(min_sh)
    return out


def pencost_layer(occ: np.ndarray, sdfH: np.ndarray) -> np.ndarray:
    """Eq. (4): pencost = occH * sdfH."""
    return np.multiply(occ, sdfH)


def obstacle_layer(obstacles: ObstacleSet | None, grid: VoxelGrid) -> np.ndarray:
    """
    Eq. (5) on the grid: 1.0 where the voxel centre is inside an obstacle, else 0.0.

    Boxes and vertical cylinders are rasterized separably along the axes, which gives the same
    voxels as ``ObstacleSet.rasterize`` in a fraction of the time.
    """
    out = np.zeros(grid.shape, dtype=bool)
    if obstacles is None or len(obstacles) == 0:
        return out.astype(float)
    axes = [grid.origin[a] + (np.arange(grid.shape[a]) + 0.5) * grid.resolution
            for a in range(3)]
    others = []
    for ob in obstacles.obstacles:
        if isinstance(ob, Box):
            half = 0.5 * ob.size
            m = [np.abs(axes[a] - ob.center[a]) - half[a] <= 0.0 for a in range(3)]
            out |= m[0][:, None, None] & m[1][None, :, None] & m[2][None, None, :]
        elif isinstance(ob, Cylinder):
            radial = np.hypot(axes[0][:, None] - ob.center[0],
                              axes[1][None, :] - ob.center[1]) <= ob.radius
            mz = np.abs(axes[2] - ob.center[2]) <= 0.5 * ob.height
            out |= radial[:, :, None] & mz[None, None, :]
        else:
            others.append(ob)
    if others:
        out |= ObstacleSet(tuple(others)).contains(grid.centers())
    return out.astype(float)


def combined_cost(occ: np.ndarray, pencost: np.ndarray, obstacle: np.ndarray,
                  mode: str = 'occ_sdf') -> np.ndarray:
    """Eq. (6) (``occ``: occH + obstacle) or eq. (7) (``occ_sdf``: pencost + obstacle)."""
    if mode not in MODES:
        raise ConfigError(f'cost mode must be one of {MODES}, got {mode!r}')
    arrays = {'occupancy': occ, 'penetration': pencost, 'obstacles': obstacle}
    return combine((('add', 1.0, arrays[n], None) for n in PRESETS[mode]), np.shape(occ))


#: Names of the API note (hacoll_ros notes/costmap_api.md).
pencost = pencost_layer
combined = combined_cost


#: The arrays of :class:`CostLayers` (and COST.npz), by built-in layer name.
LAYER_ARRAYS = {'occupancy': 'occ', 'distance': 'sdfH', 'penetration': 'pencost',
                'obstacles': 'obstacle'}

_ARRAY_NAMES = ('occ', 'sdf', 'sdfH', 'pencost', 'obstacle', 'cost')

#: The layers whose values depend on the sdf units of eq. (3) (their ``units`` option).
_SDF_LAYERS = ('distance', 'penetration')


@dataclass(frozen=True, eq=False)
class CostLayers:
    """
    Every layer of the cost map on one grid (float64 arrays of ``grid.shape``).

    Attributes
    ----------
    occ, sdf, sdfH, pencost, obstacle, cost
        occH (eq. 2), signed distance (m), sdfH (eq. 3), pencost (eq. 4), obstacle (eq. 5)
        and the combined cost (eq. 6 or 7 by ``mode``, or of the ``layers`` list).
    grid
        Their geometry.
    mode
        ``occ``, ``occ_sdf`` or ``custom`` (a layer list that is no preset).
    layers
        The layer list ``cost`` was combined from (``name[:rule[:weight]]``, comma-separated);
        '' = the preset ``mode``.
    extra
        Values of the layers beyond the built-in arrays (e.g. ``keepout``), by layer name.
    sdf_units
        The units of the sdf inside eq. (3) of ``sdfH`` and ``pencost`` (see
        :class:`CostLayerOptions`).

    """

    occ: np.ndarray
    sdf: np.ndarray
    sdfH: np.ndarray
    pencost: np.ndarray
    obstacle: np.ndarray
    cost: np.ndarray
    grid: VoxelGrid
    mode: str = 'occ_sdf'
    layers: str = ''
    extra: Mapping[str, np.ndarray] = field(default_factory=dict)
    sdf_units: Any = DEFAULT_SDF_UNITS

    def __post_init__(self) -> None:
        if self.mode not in MODES + (CUSTOM,):
            raise ConfigError(f'cost mode must be one of {MODES + (CUSTOM,)}, got '
                              f'{self.mode!r}')
        if not self.layers:
            if self.mode == CUSTOM:
                raise ConfigError('custom cost layers need their layers list')
            object.__setattr__(self, 'layers', ','.join(PRESETS[self.mode]))
        for name in _ARRAY_NAMES:
            arr = np.asarray(self.grid.check_array(getattr(self, name), name), dtype=float)
            object.__setattr__(self, name, arr)
        extra = {str(k): np.asarray(self.grid.check_array(v, f'layer {k}'), dtype=float)
                 for k, v in dict(self.extra).items()}
        object.__setattr__(self, 'extra', extra)

    def cost_map(self, outside: Any = None) -> CostMap:
        """Return the combined cost as a :class:`CostMap` (outside: the nearest voxel's)."""
        return CostMap(self.grid, self.cost, outside=outside, mode=self.mode)

    def preset_map(self, preset: str, outside: Any = None) -> CostMap:
        """
        Return the cost of a preset (``occ`` or ``occ_sdf``) from these layers as a CostMap.

        The planner uses it to plan by method and to measure trajcost in ``occ_sdf``; it
        combines the stored built-in arrays with :func:`~hacoll_ros.core.maps.layers.combine`.
        """
        if preset not in MODES:
            raise ConfigError(f'cost preset must be one of {MODES}, got {preset!r}')
        if preset == self.mode:
            return self.cost_map(outside)
        values = combine((('add', 1.0, getattr(self, LAYER_ARRAYS[n]), None)
                          for n in PRESETS[preset]), self.grid.shape)
        return CostMap(self.grid, values, outside=outside, mode=preset)

    def layer(self, name: str) -> np.ndarray:
        """Return a layer by name (occ, sdf, sdfH, pencost, obstacle, cost or an extra one)."""
        if name in _ARRAY_NAMES:
            return getattr(self, name)
        if name in self.extra:
            return self.extra[name]
        raise ConfigError(f'unknown cost layer {name!r}; have '
                          f'{", ".join(_ARRAY_NAMES + tuple(self.extra))}')


class LayerContext:
    """
    The inputs of the layers on one grid, versioned, with the products of H computed once.

    Inputs: ``H`` (occupancy counts), ``obstacles`` (:class:`ObstacleSet`), ``keepout``
    (keep-out boxes, :class:`hacoll_ros.core.maps.layers.keepout.KeepOutBox`). :meth:`set` bumps
    an input's version (a layer depending on it is then not current) and drops what was
    derived from it. Derived, on first use: :meth:`occ_h` (eq. 2), :meth:`sdf`, :meth:`sdf_h`
    (eq. 3), :meth:`pencost` (eq. 4), :meth:`obstacle` (eq. 5).
    """

    _DERIVED = {'H': ('occ', 'occupied', 'sdf', 'sdfH', 'pencost'),
                'obstacles': ('obstacle',), 'keepout': ()}

    def __init__(self, grid: VoxelGrid, options: CostLayerOptions | None = None) -> None:
        self.grid = grid
        self.options = options or CostLayerOptions()
        self._inputs: dict[str, Any] = {'H': np.zeros(grid.shape, dtype=np.int64),
                                        'obstacles': ObstacleSet(), 'keepout': ()}
        self._versions: dict[str, int] = {}
        self._cache: dict[str, np.ndarray] = {}

    def version(self, key: str) -> int:
        """Version of input ``key`` (0 until first set)."""
        return self._versions.get(key, 0)

    def get(self, key: str) -> Any:
        """Return the current value of input ``key``."""
        if key not in self._inputs:
            raise ConfigError(f'unknown layer input {key!r}; have {sorted(self._inputs)}')
        return self._inputs[key]

    def set(self, key: str, value: Any) -> None:
        """Set input ``key`` (``H`` is checked against the grid) and bump its version."""
        if key == 'H':
            value = _counts(self.grid.check_array(value, 'H'))
        elif key == 'obstacles':
            value = value if value is not None else ObstacleSet()
        elif key == 'keepout':
            value = tuple(value or ())
        self._inputs[key] = value
        self._versions[key] = self.version(key) + 1
        for name in self._DERIVED.get(key, ()):
            self._cache.pop(name, None)
        if key == 'H':   # sdfH / pencost in other units
            for name in [n for n in self._cache if '@' in n]:
                self._cache.pop(name, None)

    def set_obstacle_layer(self, obstacle: np.ndarray) -> None:
        """Use a precomputed eq. (5) array for the current obstacles (not rasterized again)."""
        self._cache['obstacle'] = np.asarray(self.grid.check_array(obstacle, 'obstacle layer'),
                                             dtype=float)

    @property
    def H(self) -> np.ndarray:
        """Return the occupancy counts."""
        return self._inputs['H']

    def _derived(self, name: str, make) -> np.ndarray:
        if name not in self._cache:
            self._cache[name] = make()
        return self._cache[name]

    def occ_h(self) -> np.ndarray:
        """Eq. (2) occH."""
        return self._derived('occ', lambda: occ_layer(self.H, self.options.empty_value))

    def occupied(self) -> np.ndarray:
        """Voxels of the human-occupied region (H >= occupied_min_count)."""
        return self._derived('occupied', lambda: self.H >= self.options.occupied_min_count)

    def sdf(self) -> np.ndarray:
        """Signed distance (m) to the human-occupied region."""
        return self._derived('sdf', lambda: signed_distance(
            self.occupied(), self.grid.resolution, threads=self.options.threads))

    def sdf_h(self, units: Any = None) -> np.ndarray:
        """Eq. (3) sdfH, the sdf in ``units`` inside the atan (None = ``options.sdf_units``)."""
        units = check_sdf_units(self.options.sdf_units if units is None else units)
        key = 'sdfH' if units == 'm' else f'sdfH@{units}'
        return self._derived(key, lambda: sdf_layer(
            self.sdf(), occupied_any=bool(self.occupied().any()), units=units,
            resolution=self.grid.resolution))

    def pencost(self, units: Any = None) -> np.ndarray:
        """Eq. (4) pencost = occH * sdfH (sdfH with the sdf in ``units``, None = the options')."""
        units = check_sdf_units(self.options.sdf_units if units is None else units)
        key = 'pencost' if units == 'm' else f'pencost@{units}'
        return self._derived(key, lambda: pencost_layer(self.occ_h(), self.sdf_h(units)))

    def obstacle(self) -> np.ndarray:
        """Eq. (5) on the grid."""
        return self._derived('obstacle', lambda: obstacle_layer(self._inputs['obstacles'],
                                                                self.grid))


class LayeredCostmap:
    """
    The layers of a ``layers`` list on one grid and their combined cost.

    :meth:`update` sets the inputs given, recomputes only the layers that are not current and
    combines all of them; ``last_updated`` names the layers recomputed by the last call.

    Parameters
    ----------
    grid
        Geometry of every layer.
    options
        Layer list (or mode preset) and the eq. (2)/(3) parameters.
    obstacles, keepout
        Initial static inputs (obstacles of eq. 5, keep-out boxes).

    """

    def __init__(self, grid: VoxelGrid, options: CostLayerOptions | None = None,
                 obstacles: ObstacleSet | None = None,
                 keepout: Sequence[Any] = ()) -> None:
        self.grid = grid
        self.options = options or CostLayerOptions()
        self.specs: tuple[LayerSpec, ...] = self.options.specs
        self.layers = make_layers(self.specs)
        default = self.options.sdf_units
        units = sorted({str(u) for u in (getattr(la, 'units', None) for la in self.layers
                                         if la.name in _SDF_LAYERS)
                        if u is not None} | ({str(default)} if any(
                            getattr(la, 'units', None) is None for la in self.layers
                            if la.name in _SDF_LAYERS) else set()))
        if len(units) > 1:
            raise ConfigError('layers distance and penetration must use the same sdf units, '
                              f'got {units}')
        own = [la.units for la in self.layers if la.name in _SDF_LAYERS
               and getattr(la, 'units', None) is not None]
        #: Units of the sdf in eq. (3) for sdfH and pencost (a layer's own, else the options').
        self.sdf_units: str | float = own[0] if own else default
        self.context = LayerContext(grid, self.options)
        self.context.set('obstacles', obstacles)
        self.context.set('keepout', keepout)
        self.cost: np.ndarray | None = None
        self.last_updated: tuple[str, ...] = ()

    @property
    def mode(self) -> str:
        """Return the preset the layer list equals, or ``custom``."""
        return self.options.mode

    @property
    def label(self) -> str:
        """Return the layer list as ``name[:rule[:weight]]`` strings, comma-separated."""
        return layers_label(self.specs)

    def is_current(self) -> bool:
        """Return True when every layer (and so the combined cost) is current."""
        return self.cost is not None and all(la.is_current(self.context)
                                             for la in self.layers)

    def update(self, **inputs: Any) -> np.ndarray:
        """
        Set ``inputs`` (``H=``, ``obstacles=``, ``keepout=``), update the stale layers, combine.

        Returns the combined cost (float64, ``grid.shape``); unchanged inputs cost nothing.
        """
        for key, value in inputs.items():
            self.context.set(key, value)
        updated = tuple(la.name for la in self.layers if la.update(self.context))
        self.last_updated = updated
        if updated or self.cost is None:
            self.cost = combine((la.contribution() for la in self.layers), self.grid.shape)
        return self.cost

    def cost_map(self, outside: Any = None) -> CostMap:
        """Return the combined cost as a CostMap labelled with the mode (updating if needed)."""
        cost = self.cost if self.is_current() else self.update()
        return CostMap(self.grid, cost, outside=outside, mode=self.mode)

    def cost_layers(self) -> CostLayers:
        """Return every built-in array, the extra layers and the cost as :class:`CostLayers`."""
        cost = self.cost if self.is_current() else self.update()
        ctx = self.context
        extra = {la.name: la.values for la in self.layers if la.array_name is None}
        u = self.sdf_units
        return CostLayers(ctx.occ_h(), ctx.sdf(), ctx.sdf_h(u), ctx.pencost(u), ctx.obstacle(),
                          cost, self.grid, self.mode, self.label, extra, u)


def build_cost_layers(H: np.ndarray, grid: VoxelGrid, obstacles: ObstacleSet | None = None,
                      options: CostLayerOptions | None = None,
                      obstacle: np.ndarray | None = None,
                      keepout: Sequence[Any] = ()) -> CostLayers:
    """
    All layers of eqs. (2)-(7) from the counts H, the cost combined from ``options.layers``.

    Parameters
    ----------
    H
        Occupancy counts on ``grid`` (or an OccupancyMap's ``counts``).
    grid
        Geometry of H.
    obstacles
        Static obstacles for eq. (5); ``None`` = none.
    options
        Layer list or mode, and eq. (2)/(3) parameters.
    obstacle
        A precomputed obstacle layer (from :func:`obstacle_layer`) to reuse instead of
        rasterizing ``obstacles`` again.
    keepout
        Keep-out boxes for the ``keepout`` layer (a scene's ``keepout``).

    Returns
    -------
    CostLayers

    """
    layered = LayeredCostmap(grid, options, obstacles, keepout)
    if obstacle is not None:
        layered.context.set_obstacle_layer(obstacle)
    layered.update(H=H)
    return layered.cost_layers()
