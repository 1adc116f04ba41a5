"""The unit of the sdf in eq. (3): the ``units`` option of the distance and penetration layers.

The voxel and length forms are checked against eq. (3) written out here with the sdf divided by
the voxel edge or the length; the default unit is 0.05 m (issue 16), metres on request.
"""

import math

import numpy as np
import pytest

from hacoll_ros.core.maps.cost_layers import (build_cost_layers, CostLayerOptions, LayeredCostmap,
                                              sdf_layer, signed_distance)
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid

RES = 0.025


@pytest.fixture(scope='module')
def grid():
    return VoxelGrid.from_bounds(np.zeros(3), np.full(3, 0.6), RES)


@pytest.fixture(scope='module')
def counts(grid):
    H = np.zeros(grid.shape, dtype=np.int64)
    H[6:10, 5:9, 4:12] = 4
    H[7:9, 6:8, 6:9] = 11
    return H


def _eq3(sdf):
    """Eq. (3) as printed, on whatever unit ``sdf`` is in."""
    top, bottom = math.atan(sdf.max()), math.atan(sdf.min())
    return (top - np.arctan(sdf)) / (top - bottom)


def test_voxel_units_divide_the_sdf_by_the_voxel_edge(grid, counts):
    sdf_m = signed_distance(counts >= 1, RES)
    vox = sdf_layer(sdf_m, units='voxels', resolution=RES)
    np.testing.assert_allclose(vox, _eq3(sdf_m / RES), rtol=0, atol=1e-12)
    np.testing.assert_allclose(sdf_layer(sdf_m), _eq3(sdf_m), rtol=0, atol=1e-12)
    # the unit matters: atan saturates on voxel distances, so sdfH falls off faster outside
    outside = (sdf_m > 2 * RES) & (sdf_m < sdf_m.max())
    assert np.all(vox[outside] < sdf_layer(sdf_m)[outside])
    # a map on another resolution scales by its own voxel edge
    np.testing.assert_allclose(sdf_layer(sdf_m, units='voxels', resolution=0.05),
                               _eq3(sdf_m / 0.05), atol=1e-12)


def test_layer_option_reaches_sdfh_pencost_and_the_cost(grid, counts):
    metres = build_cost_layers(counts, grid, options=CostLayerOptions(sdf_units='m'))
    vox = build_cost_layers(counts, grid, options=CostLayerOptions(
        layers=[{'name': 'penetration', 'units': 'voxels'}, 'obstacles']))
    assert metres.mode == 'occ_sdf' and vox.mode == 'custom'
    expect = _eq3(metres.sdf / RES)
    np.testing.assert_allclose(vox.sdfH, expect, atol=1e-12)
    np.testing.assert_allclose(vox.pencost, metres.occ * expect, atol=1e-12)
    np.testing.assert_array_equal(vox.cost, vox.pencost + vox.obstacle)
    np.testing.assert_array_equal(vox.preset_map('occ_sdf').values, vox.cost)
    np.testing.assert_array_equal(vox.sdf, metres.sdf)         # the sdf itself stays metres
    assert not np.allclose(vox.cost, metres.cost)
    explicit_m = build_cost_layers(counts, grid, options=CostLayerOptions(
        layers=[{'name': 'penetration', 'units': 'm'}, 'obstacles']))
    np.testing.assert_array_equal(explicit_m.cost, metres.cost)
    dist = build_cost_layers(counts, grid, options=CostLayerOptions(
        layers=[{'name': 'distance', 'units': 'voxels'}]))
    np.testing.assert_allclose(dist.cost, expect, atol=1e-12)


def test_new_h_drops_the_voxel_layers_too(grid, counts):
    cm = LayeredCostmap(grid, CostLayerOptions(
        layers=[{'name': 'penetration', 'units': 'voxels'}, 'obstacles']))
    first = cm.update(H=counts).copy()
    moved = np.roll(counts, 5, axis=0)
    second = cm.update(H=moved)
    ref = build_cost_layers(moved, grid, options=CostLayerOptions(
        layers=[{'name': 'penetration', 'units': 'voxels'}, 'obstacles']))
    np.testing.assert_array_equal(second, ref.cost)
    assert not np.array_equal(first, second)


@pytest.mark.parametrize('entry, words', [
    ({'name': 'penetration', 'units': 'cm'}, 'layer penetration: units'),
    ({'name': 'distance', 'units': 0}, 'layer distance: units'),
    ({'name': 'distance', 'units': True}, 'layer distance: units'),
    ({'name': 'occupancy', 'units': 'voxels'}, 'unknown options'),
])
def test_bad_units_are_config_errors(grid, entry, words):
    with pytest.raises(ConfigError, match=words):
        LayeredCostmap(grid, CostLayerOptions(layers=[entry, 'obstacles']))


def test_mixed_units_are_refused(grid):
    with pytest.raises(ConfigError, match='same sdf units'):
        LayeredCostmap(grid, CostLayerOptions(layers=[
            {'name': 'penetration', 'units': 'voxels'}, {'name': 'distance', 'units': 'm'}]))
    with pytest.raises(ConfigError, match='resolution'):
        sdf_layer(np.linspace(-1, 1, 5), units='voxels')


def test_a_length_unit_and_the_default(grid, counts):
    """sdf_units 0.05 (the default) divides the sdf by 5 cm in every sdf layer."""
    metres = build_cost_layers(counts, grid, options=CostLayerOptions(sdf_units='m'))
    default = build_cost_layers(counts, grid)
    assert default.sdf_units == 0.05 and default.mode == 'occ_sdf'
    np.testing.assert_allclose(default.sdfH, _eq3(metres.sdf / 0.05), atol=1e-12)
    tenth = build_cost_layers(counts, grid, options=CostLayerOptions(
        layers=[{'name': 'penetration', 'units': 0.1}, 'obstacles']))
    np.testing.assert_allclose(tenth.pencost, metres.occ * _eq3(metres.sdf / 0.1), atol=1e-12)
    for bad in ('cm', -0.1, 0, float('inf')):
        with pytest.raises(ConfigError, match='sdf_units'):
            CostLayerOptions(sdf_units=bad)
