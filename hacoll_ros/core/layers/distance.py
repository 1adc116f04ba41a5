"""Layer ``distance``: sdfH of eq. (3), the signed distance to the human mapped to [0, 1]."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from hacoll_ros.core.layers import Layer, register


def sdf_units_option(layer: str, options: Mapping[str, Any]) -> str:
    """
    Return the ``units`` option of a layer reading sdfH: ``m`` (default) or ``voxels``.

    Raises ConfigError naming the layer for any other value.
    """
    from hacoll_ros.core.cost_layers import check_sdf_units
    return check_sdf_units(options.get('units', 'm'), f'layer {layer}: units')


@register
class DistanceLayer(Layer):
    """
    ``(atan(maxSH) - atan(sdf)) / (atan(maxSH) - atan(minSH))``: 1 deepest inside, 0 far.

    Option ``units``: ``m`` (default, the sdf in metres inside the atan) or ``voxels`` (the
    sdf in voxel edges, sdf / resolution), the ablation of eq. (3)'s unit.
    """

    name = 'distance'
    default_rule = 'add'
    inputs = ('H',)
    options = ('units',)
    array_name = 'sdfH'

    def configure(self, options: Mapping[str, Any]) -> None:
        """Read ``units`` (``m`` or ``voxels``)."""
        self.units = sdf_units_option(self.name, options)

    def compute(self, ctx) -> np.ndarray:
        """Return sdfH of the context's H."""
        return ctx.sdf_h(self.units)
