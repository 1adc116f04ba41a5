"""Layer ``obstacles``: eq. (5), 1 where a voxel centre is inside a static obstacle."""

from __future__ import annotations

import numpy as np

from hacoll_ros.core.maps.layers import Layer, register


@register
class ObstaclesLayer(Layer):
    """The scene's boxes and cylinders rasterized on the grid (0 or 1); current while they are."""

    name = 'obstacles'
    default_rule = 'add'
    inputs = ('obstacles',)
    array_name = 'obstacle'

    def compute(self, ctx) -> np.ndarray:
        """Return the obstacle mask as 0.0 / 1.0."""
        return ctx.obstacle()
