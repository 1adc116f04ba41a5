"""Layer ``distance``: sdfH of eq. (3), the signed distance to the human mapped to [0, 1]."""

from __future__ import annotations

import numpy as np

from hacoll_ros.core.layers import Layer, register


@register
class DistanceLayer(Layer):
    """``(atan(maxSH) - atan(sdf)) / (atan(maxSH) - atan(minSH))``: 1 deepest inside, 0 far."""

    name = 'distance'
    default_rule = 'add'
    inputs = ('H',)
    array_name = 'sdfH'

    def compute(self, ctx) -> np.ndarray:
        """Return sdfH of the context's H."""
        return ctx.sdf_h()
