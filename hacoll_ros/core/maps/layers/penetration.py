"""Layer ``penetration``: pencost = occH * sdfH, eq. (4) (the human part of eq. 7)."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from hacoll_ros.core.maps.layers import Layer, register
from hacoll_ros.core.maps.layers.distance import resolved_units, sdf_units_option


@register
class PenetrationLayer(Layer):
    """
    Occupancy weighted by the depth inside the human region, dimensionless in [0, 1].

    Option ``units``: the unit of the sdf inside sdfH's atan, ``m``, ``voxels`` or a length
    in metres; not given = the cost layers' ``sdf_units`` (see the ``distance`` layer).
    """

    name = 'penetration'
    default_rule = 'add'
    inputs = ('H',)
    options = ('units',)
    array_name = 'pencost'

    def configure(self, options: Mapping[str, Any]) -> None:
        """Read ``units`` (``m``, ``voxels``, a length in metres; None = the default)."""
        self.units = sdf_units_option(self.name, options)

    def compute(self, ctx) -> np.ndarray:
        """Return pencost of the context's H."""
        return ctx.pencost(resolved_units(self, ctx))
