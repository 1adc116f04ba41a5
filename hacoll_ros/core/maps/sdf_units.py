"""The units of the signed distance inside eq. (3)'s atan (``sdf_units``): checked in one place."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hacoll_ros.core.errors import ConfigError

#: Named units of the signed distance inside eq. (3)'s atan: metres or voxel edges. A number
#: is accepted too: the length (m) that counts as one unit (``0.1``: atan(sdf / 0.1 m)).
SDF_UNITS = ('m', 'voxels')


def check_sdf_units(units: Any, where: str = 'sdf units') -> str | float:
    """
    Return ``units`` checked: ``m``, ``voxels`` or a length in metres (> 0, finite).

    A number (or a numeric string) is returned as a float; ``1`` is the same as ``m``. Raise
    ConfigError naming ``where`` for anything else.
    """
    if isinstance(units, str):
        text = units.strip()
        if text in SDF_UNITS:
            return text
        try:
            units = float(text)
        except ValueError:
            raise ConfigError(f'{where} must be one of {SDF_UNITS} or a length in metres '
                              f'(> 0), got {units!r}') from None
    if isinstance(units, bool) or not isinstance(units, (int, float, np.floating, np.integer)):
        raise ConfigError(f'{where} must be one of {SDF_UNITS} or a length in metres (> 0), '
                          f'got {units!r}')
    value = float(units)
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f'{where}: a length unit must be > 0 m and finite, got {units!r}')
    return 'm' if value == 1.0 else value
