"""Layer ``occupancy``: occH of eq. (2) from the occupancy counts H (rule add)."""

from __future__ import annotations

import numpy as np

from hacoll_ros.core.maps.layers import Layer, register


@register
class OccupancyLayer(Layer):
    """``log(H + 1) / log(maxH + 1)`` (0.9 for H = 0), dimensionless in [0, 1]."""

    name = 'occupancy'
    default_rule = 'add'
    inputs = ('H',)
    array_name = 'occ'

    def compute(self, ctx) -> np.ndarray:
        """Return occH of the context's H."""
        return ctx.occ_h()
