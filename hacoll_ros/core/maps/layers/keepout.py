"""
Layer ``keepout``: boxes the user draws in the scene that the arm should stay out of.

The example of ``docs/cost_layers.md`` (one module plus one ``layers`` entry). The boxes come
from the scene's ``keepout`` list (``{name, center, size[, cost]}``, metres, workspace frame,
see :mod:`hacoll_ros.core.maps.scene`) and from the layer entry's own ``boxes`` option (same form,
YAML ``layers:`` entries only). A voxel whose centre is inside a box gets the box's ``cost``
(default: the layer option ``cost``, 2.0, the largest cost of eq. 7); other voxels are not
known to the layer, so ``overwrite`` changes only the boxes. Default rule ``max``: inside a box
the cost is at least ``weight * cost``, the human layers still add above it.
Unlike a static obstacle the box is soft: STOMP avoids it, the hard collision check ignores it.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Iterable, Mapping

import numpy as np

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.layers import Layer, register
from hacoll_ros.core.maps.obstacles import Box

DEFAULT_COST = 2.0
_BOX_KEYS = ('name', 'center', 'size', 'cost')


@dataclass(frozen=True, eq=False)
class KeepOutBox:
    """Axis-aligned keep-out box: ``box`` (centre, full size, m) and its ``cost`` (or None)."""

    box: Box
    cost: float | None = None

    def __post_init__(self) -> None:
        if self.cost is not None:
            c = float(self.cost)
            if isinstance(self.cost, bool) or not math.isfinite(c):
                raise ConfigError(f'keep-out box {self.box.name}: cost must be a finite '
                                  f'number, got {self.cost!r}')
            object.__setattr__(self, 'cost', c)

    @classmethod
    def from_config(cls, item: Any, index: int = 0) -> 'KeepOutBox':
        """Parse ``{name, center, size[, cost]}`` (ConfigError on unknown keys or values)."""
        if not isinstance(item, Mapping):
            raise ConfigError(f'keep-out box {index} must be a mapping {{name, center, size'
                              f'[, cost]}}, got {item!r}')
        unknown = sorted(set(item) - set(_BOX_KEYS))
        if unknown:
            raise ConfigError(f'keep-out box {index}: unknown keys {unknown} (known: '
                              f'{list(_BOX_KEYS)})')
        for key in ('center', 'size'):
            if key not in item:
                raise ConfigError(f'keep-out box {index} lacks {key}')
        try:
            box = Box(str(item.get('name', f'keepout_{index}')), item['center'], item['size'])
        except (TypeError, ValueError) as exc:
            raise ConfigError(f'keep-out box {index}: {exc}') from None
        return cls(box, item.get('cost'))


def parse_keepout(items: Any) -> tuple[KeepOutBox, ...]:
    """Parse a list of keep-out boxes (``None`` = none)."""
    if items is None:
        return ()
    if not isinstance(items, (list, tuple)):
        raise ConfigError(f'keep-out boxes must be a list, got {items!r}')
    return tuple(it if isinstance(it, KeepOutBox) else KeepOutBox.from_config(it, i)
                 for i, it in enumerate(items))


def rasterize(boxes: Iterable[KeepOutBox], grid, default_cost: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """Return (values, known) on ``grid``: the largest box cost where a centre is in a box."""
    values = np.zeros(grid.shape)
    known = np.zeros(grid.shape, dtype=bool)
    axes = [grid.origin[a] + (np.arange(grid.shape[a]) + 0.5) * grid.resolution
            for a in range(3)]
    for kb in boxes:
        half = 0.5 * kb.box.size
        m = [np.abs(axes[a] - kb.box.center[a]) - half[a] <= 0.0 for a in range(3)]
        inside = m[0][:, None, None] & m[1][None, :, None] & m[2][None, None, :]
        cost = default_cost if kb.cost is None else kb.cost
        values[inside] = np.where(known[inside], np.maximum(values[inside], cost), cost)
        known |= inside
    return values, known


@register
class KeepOutLayer(Layer):
    """Cost ``cost`` inside the keep-out boxes of the scene and of the entry's ``boxes``."""

    name = 'keepout'
    default_rule = 'max'
    inputs = ('keepout',)
    options = ('cost', 'boxes')

    def configure(self, options: Mapping[str, Any]) -> None:
        """Read ``cost`` (default 2.0) and ``boxes`` (extra boxes, same form as the scene's)."""
        cost = options.get('cost', DEFAULT_COST)
        try:
            c = float(cost)
        except (TypeError, ValueError):
            c = math.nan
        if isinstance(cost, bool) or not math.isfinite(c):
            raise ConfigError(f'layer keepout: cost must be a finite number, got {cost!r}')
        self.default_cost = c
        self.own_boxes = parse_keepout(options.get('boxes'))

    def compute(self, ctx) -> tuple[np.ndarray, np.ndarray]:
        """Return the box costs and the mask of the voxels inside a box."""
        return rasterize(tuple(ctx.get('keepout')) + self.own_boxes, ctx.grid,
                         self.default_cost)
