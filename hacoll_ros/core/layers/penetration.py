"""Layer ``penetration``: pencost = occH * sdfH, eq. (4) (the human part of eq. 7)."""

from __future__ import annotations

import numpy as np

from hacoll_ros.core.layers import Layer, register


@register
class PenetrationLayer(Layer):
    """Occupancy weighted by the depth inside the human region, dimensionless in [0, 1]."""

    name = 'penetration'
    default_rule = 'add'
    inputs = ('H',)
    array_name = 'pencost'

    def compute(self, ctx) -> np.ndarray:
        """Return pencost of the context's H."""
        return ctx.pencost()
