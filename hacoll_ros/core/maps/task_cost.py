"""
A task's cost settings: the layers, eq. (3)'s sdf units and the STOMP weights of one task.

Zhao & Pan conclude that "the cost functions need to be adjusted in a task specific manner";
a scene task (``config/scene.yaml`` ``tasks.NAME.cost``) may carry them::

    cost:
      sdf_units: 0.05          # m per unit inside eq. (3)'s atan | m | voxels
      map_weight: 1.0          # weight of eq. (8) in STOMP's state cost (PlannerOptions)
      control_weight: 0.015    # STOMP's control (smoothness) cost weight (StompOptions)
      layers:                  # per STOMP method: the layer list of its map (default: preset)
        occ_sdf: [penetration, obstacles, 'keepout:max:1.5']

Every key is optional; a key not given keeps the planner's (or the cost layers') value.
:meth:`TaskCost.planner_options` applies the weights to :class:`PlannerOptions`,
:meth:`TaskCost.layer_options` gives the :class:`CostLayerOptions` of a method's map. The
``hacoll plan`` flags (``--layers``, ``--sdf-units``, ``--map-weight``, ``--control-weight``)
and the ``stomp_planner`` parameters of the same names override them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math
from typing import Any, Mapping

from hacoll_ros.core.errors import ConfigError

#: Keys of a task's ``cost`` mapping.
TASK_COST_KEYS = ('layers', 'sdf_units', 'map_weight', 'control_weight')

#: The STOMP methods a ``layers`` entry may name.
STOMP_METHODS = ('occ', 'occ_sdf')


def _weight(value: Any, name: str, positive: bool) -> float | None:
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(value, bool) or not math.isfinite(v) or v < 0 or (positive and v == 0):
        bound = '> 0' if positive else '>= 0'
        raise ConfigError(f'{name} must be a finite number {bound}, got {value!r}')
    return v


@dataclass(frozen=True)
class TaskCost:
    """
    Cost settings of one task; ``None`` / empty = keep the planner's value.

    Parameters
    ----------
    layers
        Method (``occ``, ``occ_sdf``) -> layer list (anything
        :func:`hacoll_ros.core.maps.layers.parse_layers` takes); stored parsed.
    sdf_units
        The length of one unit inside eq. (3)'s atan (m), or ``'m'`` / ``'voxels'``.
    map_weight
        Weight of eq. (8) in the STOMP state cost (>= 0).
    control_weight
        STOMP's control cost weight (> 0).

    """

    layers: Mapping[str, Any] = field(default_factory=dict)
    sdf_units: Any = None
    map_weight: float | None = None
    control_weight: float | None = None

    def __post_init__(self) -> None:
        from hacoll_ros.core.maps.cost_layers import check_sdf_units
        from hacoll_ros.core.maps.layers import parse_layers
        if not isinstance(self.layers, Mapping):
            raise ConfigError('cost.layers must map a STOMP method (occ, occ_sdf) to its layer '
                              f'list, got {self.layers!r}')
        parsed = {}
        for method, specs in self.layers.items():
            if method not in STOMP_METHODS:
                raise ConfigError(f'cost.layers: {method!r} is no STOMP method (one of '
                                  f'{STOMP_METHODS})')
            if not specs:
                raise ConfigError(f'cost.layers.{method}: empty layer list')
            try:
                parsed[str(method)] = parse_layers(specs)
            except ConfigError as exc:
                raise ConfigError(f'cost.layers.{method}: {exc}') from None
        object.__setattr__(self, 'layers', parsed)
        if self.sdf_units is not None:
            object.__setattr__(self, 'sdf_units',
                               check_sdf_units(self.sdf_units, 'cost.sdf_units'))
        object.__setattr__(self, 'map_weight',
                           _weight(self.map_weight, 'cost.map_weight', False))
        object.__setattr__(self, 'control_weight',
                           _weight(self.control_weight, 'cost.control_weight', True))

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any] | None) -> 'TaskCost':
        """Build from a task's ``cost`` mapping; an unknown key raises ConfigError."""
        cfg = dict(cfg or {})
        bad = sorted(set(cfg) - set(TASK_COST_KEYS))
        if bad:
            raise ConfigError(f'unknown cost key(s) {bad} (known: {", ".join(TASK_COST_KEYS)})')
        return cls(**cfg)

    @property
    def empty(self) -> bool:
        """Return True when nothing is set (the planner's defaults apply)."""
        return not self.layers and self.sdf_units is None and self.map_weight is None \
            and self.control_weight is None

    def merged(self, other: 'TaskCost | None') -> 'TaskCost':
        """Return these settings with every value ``other`` sets taking its place."""
        if other is None:
            return self
        return TaskCost({**self.layers, **other.layers},
                        other.sdf_units if other.sdf_units is not None else self.sdf_units,
                        other.map_weight if other.map_weight is not None else self.map_weight,
                        other.control_weight if other.control_weight is not None
                        else self.control_weight)

    def planner_options(self, options):
        """Return ``options`` (:class:`PlannerOptions`) with this task's weights."""
        changes: dict[str, Any] = {}
        if self.map_weight is not None:
            changes['map_weight'] = self.map_weight
        if self.control_weight is not None:
            changes['stomp'] = dataclasses.replace(options.stomp,
                                                   control_cost_weight=self.control_weight)
        return dataclasses.replace(options, **changes) if changes else options

    def layer_options(self, method: str, base=None):
        """
        Return the :class:`CostLayerOptions` of the map a plan of ``method`` uses.

        ``base`` gives the other options (occupied_min_count, threads, ...). The layer list is
        this task's for ``method`` (mode ``custom`` unless it equals a preset) or the preset
        ``method`` (``rrt`` plans get the ``occ_sdf`` preset, their trajcost map).
        """
        from hacoll_ros.core.maps.cost_layers import CostLayerOptions
        base = base or CostLayerOptions()
        units = self.sdf_units if self.sdf_units is not None else base.sdf_units
        specs = self.layers.get(method, ())
        mode = method if method in STOMP_METHODS else 'occ_sdf'
        return dataclasses.replace(base, mode=mode, layers=specs, sdf_units=units)

    def to_dict(self) -> dict:
        """Return the settings as plain data (the layer lists as label strings)."""
        from hacoll_ros.core.maps.layers import layers_label
        return {'layers': {m: layers_label(s) for m, s in self.layers.items()},
                'sdf_units': self.sdf_units, 'map_weight': self.map_weight,
                'control_weight': self.control_weight}


def build_task_layers(H, grid, obstacles, cost: TaskCost | None, method: str, base=None,
                      obstacle=None, keepout=()):
    """
    Return the :class:`CostLayers` a plan of ``method`` under ``cost`` uses on the counts H.

    The layers of :meth:`TaskCost.layer_options` (``cost`` None = the planner's defaults); the
    other arguments as :func:`hacoll_ros.core.maps.cost_layers.build_cost_layers`.
    """
    from hacoll_ros.core.maps.cost_layers import build_cost_layers
    options = (cost or TaskCost()).layer_options(method, base)
    return build_cost_layers(H, grid, obstacles, options, obstacle=obstacle, keepout=keepout)
