"""Layer ``distance``: sdfH of eq. (3), the signed distance to the human mapped to [0, 1]."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from hacoll_ros.core.maps.layers import Layer, register
from hacoll_ros.core.maps.sdf_units import check_sdf_units


def sdf_units_option(layer: str, options: Mapping[str, Any]) -> str | float | None:
    """
    Return the ``units`` option of a layer reading sdfH: ``m``, ``voxels``, a length or None.

    None (the option not given) means the cost layers' ``sdf_units``
    (:class:`hacoll_ros.core.maps.cost_layers.CostLayerOptions`, 0.05 m by default). Raises
    ConfigError naming the layer for any other value.
    """
    if options.get('units') is None:
        return None
    return check_sdf_units(options['units'], f'layer {layer}: units')


def resolved_units(layer: Any, ctx: Any) -> str | float:
    """Return a layer's sdf units: its own ``units`` option or the context's ``sdf_units``."""
    units = getattr(layer, 'units', None)
    return units if units is not None else ctx.options.sdf_units


@register
class DistanceLayer(Layer):
    """
    ``(atan(maxSH) - atan(sdf)) / (atan(maxSH) - atan(minSH))``: 1 deepest inside, 0 far.

    Option ``units``: the length that counts as one inside the atan: ``m`` (the sdf in
    metres), ``voxels`` (sdf / resolution) or a length in metres; not given = the cost
    layers' ``sdf_units`` (0.05 m by default, docs/cost_layers.md).
    """

    name = 'distance'
    default_rule = 'add'
    inputs = ('H',)
    options = ('units',)
    array_name = 'sdfH'

    def configure(self, options: Mapping[str, Any]) -> None:
        """Read ``units`` (``m``, ``voxels``, a length in metres; None = the default)."""
        self.units = sdf_units_option(self.name, options)

    def compute(self, ctx) -> np.ndarray:
        """Return sdfH of the context's H."""
        return ctx.sdf_h(resolved_units(self, ctx))
