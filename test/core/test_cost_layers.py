"""Cost layers, eqs. (2)-(7), against values computed by hand on tiny grids."""

import math

import numpy as np
import pytest

from hacoll_ros.core.maps import cost_layers as cl
from hacoll_ros.core.maps.cost_layers import (CostLayerOptions, build_cost_layers, combined_cost,
                                              obstacle_layer, occ_layer, pencost_layer, sdf_layer,
                                              signed_distance)
from hacoll_ros.core.errors import ConfigError, GridError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.maps.obstacles import ObstacleSet
from hacoll_ros.core.maps.scene import Scene


def line(values):
    """Values along x of an (n, 1, 1) grid."""
    return np.asarray(values).reshape(-1, 1, 1)


# -- eq. (2) --------------------------------------------------------------------------------
def test_occ_layer_hand_values_3x1x1():
    occ = occ_layer(line([0, 1, 3]))
    expected = [math.log(1.9) / math.log(4), math.log(2) / math.log(4), 1.0]
    np.testing.assert_allclose(occ.ravel(), expected, rtol=1e-12)


def test_occ_layer_unvisited_below_visited_once():
    occ = occ_layer(line([0, 1, 7])).ravel()
    assert occ[0] < occ[1] < occ[2] == 1.0
    np.testing.assert_allclose(occ[0], math.log(1.9) / math.log(8))


def test_occ_layer_float_counts_match_integer_lookup():
    H = np.array([0, 2, 5, 11, 0, 1]).reshape(2, 3, 1)
    np.testing.assert_allclose(occ_layer(H), occ_layer(H.astype(float)), rtol=1e-12)


def test_occ_layer_empty_value_option():
    occ = occ_layer(line([0, 3]), empty_value=0.5).ravel()
    np.testing.assert_allclose(occ, [math.log(1.5) / math.log(4), 1.0])


def test_occ_layer_empty_map_is_zero_without_division():
    with np.errstate(all='raise'):
        occ = occ_layer(np.zeros((2, 2, 2), dtype=np.int64))
    assert np.array_equal(occ, np.zeros((2, 2, 2)))


def test_occ_layer_rejects_negative_and_non_3d():
    with pytest.raises(GridError):
        occ_layer(line([0, -1]))
    with pytest.raises(GridError):
        occ_layer(np.zeros((3, 3)))


# -- eq. (3): signed distance and sdfH -----------------------------------------------------
def test_signed_distance_1d_half_voxel_convention():
    occ = line([0, 0, 1, 1, 0]).astype(bool)
    for backend in ('edt', 'scipy'):
        sdf = signed_distance(occ, 0.1, backend=backend).ravel()
        np.testing.assert_allclose(sdf, [0.15, 0.05, -0.05, -0.05, 0.05], atol=1e-6)


def test_signed_distance_3d_single_voxel():
    occ = np.zeros((3, 3, 3), dtype=bool)
    occ[1, 1, 1] = True
    sdf = signed_distance(occ, 1.0)
    assert sdf[1, 1, 1] == pytest.approx(-0.5)
    assert sdf[0, 1, 1] == pytest.approx(0.5)
    assert sdf[0, 0, 1] == pytest.approx(math.sqrt(2) - 0.5, rel=1e-6)
    assert sdf[0, 0, 0] == pytest.approx(math.sqrt(3) - 0.5, rel=1e-6)


def test_signed_distance_interior_depth():
    occ = np.ones((5, 1, 1), dtype=bool)
    occ[0] = False
    sdf = signed_distance(occ, 0.2).ravel()
    np.testing.assert_allclose(sdf, [0.1, -0.1, -0.3, -0.5, -0.7], atol=1e-6)


def test_signed_distance_zero_on_boundary_by_interpolation():
    """The linear interpolation between the centres across the boundary is 0 on the face."""
    occ = line([0, 0, 1, 1, 1, 0, 0]).astype(bool)
    sdf = signed_distance(occ, 0.05).ravel()
    for k in (1, 4):
        assert sdf[k] == pytest.approx(-sdf[k + 1], abs=1e-7)


def test_signed_distance_edt_matches_scipy_on_random_grid():
    rng = np.random.default_rng(3)
    occ = rng.random((17, 11, 13)) < 0.2
    a = signed_distance(occ, 0.025, backend='edt')
    b = signed_distance(occ, 0.025, backend='scipy')
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert np.all(a[occ] < 0) and np.all(a[~occ] > 0)


def test_signed_distance_degenerate_maps():
    shape = (2, 3, 4)
    diag = math.sqrt(4 + 9 + 16) * 0.1
    np.testing.assert_allclose(signed_distance(np.zeros(shape, bool), 0.1), diag)
    np.testing.assert_allclose(signed_distance(np.ones(shape, bool), 0.1), -diag)


def test_sdf_layer_hand_values():
    sdf = line([0.15, 0.05, -0.05, -0.05, 0.05])
    out = sdf_layer(sdf).ravel()
    top, bottom = math.atan(0.15), math.atan(-0.05)
    expected = [(top - math.atan(s)) / (top - bottom) for s in sdf.ravel()]
    np.testing.assert_allclose(out, expected, rtol=1e-12)
    assert out[0] == 0.0 and out[2] == 1.0


def test_sdf_layer_degenerate_constant_fields():
    assert np.all(sdf_layer(np.full((2, 2, 2), 0.7)) == 0.0)
    assert np.all(sdf_layer(np.full((2, 2, 2), -0.7)) == 1.0)
    assert np.all(sdf_layer(np.full((2, 2, 2), 0.7), occupied_any=True) == 1.0)


# -- eqs. (4)-(7) ---------------------------------------------------------------------------
def test_pencost_and_combined_costs():
    occ = line([0.2, 0.5, 1.0])
    sdfH = line([0.0, 0.5, 1.0])
    obstacle = line([1.0, 0.0, 0.0])
    pen = pencost_layer(occ, sdfH)
    np.testing.assert_allclose(pen.ravel(), [0.0, 0.25, 1.0])
    np.testing.assert_allclose(combined_cost(occ, pen, obstacle, 'occ').ravel(),
                               [1.2, 0.5, 1.0])
    np.testing.assert_allclose(combined_cost(occ, pen, obstacle, 'occ_sdf').ravel(),
                               [1.0, 0.25, 1.0])
    with pytest.raises(ConfigError):
        combined_cost(occ, pen, obstacle, 'sdf')
    assert cl.pencost is pencost_layer and cl.combined is combined_cost


def test_obstacle_layer_hand_values():
    grid = VoxelGrid([0, 0, 0], 0.1, (4, 2, 2))
    obs = ObstacleSet.from_config([
        {'type': 'box', 'name': 'b', 'center': [0.1, 0.05, 0.05], 'size': [0.2, 0.1, 0.1]},
        {'type': 'cylinder', 'name': 'c', 'center': [0.35, 0.15, 0.1], 'radius': 0.01,
         'height': 0.2},
    ])
    layer = obstacle_layer(obs, grid)
    expected = np.zeros((4, 2, 2))
    expected[0:2, 0, 0] = 1.0      # box centres (0.05|0.15, 0.05, 0.05)
    expected[3, 1, :] = 1.0        # the cylinder axis passes through centre (0.35, 0.15)
    assert np.array_equal(layer, expected)


def test_obstacle_layer_equals_obstacle_set_rasterize_on_scene():
    scene = Scene.load()
    assert np.array_equal(obstacle_layer(scene.obstacles, scene.grid),
                          scene.obstacles.rasterize(scene.grid))
    assert np.array_equal(obstacle_layer(None, scene.grid), np.zeros(scene.grid.shape))


def test_build_cost_layers_3x1x1_by_hand():
    grid = VoxelGrid([0, 0, 0], 0.1, (3, 1, 1))
    H = line([0, 1, 3])
    obs = ObstacleSet.from_config([{'type': 'box', 'center': [0.05, 0.05, 0.05],
                                    'size': [0.1, 0.1, 0.1]}])
    layers = build_cost_layers(H, grid, obs, CostLayerOptions(mode='occ_sdf', sdf_units='m'))
    occ = np.array([math.log(1.9) / math.log(4), math.log(2) / math.log(4), 1.0])
    sdf = np.array([0.05, -0.05, -0.15])   # the grid border is no boundary
    sdfH = (math.atan(0.05) - np.arctan(sdf)) / (math.atan(0.05) - math.atan(-0.15))
    np.testing.assert_allclose(layers.occ.ravel(), occ, rtol=1e-12)
    np.testing.assert_allclose(layers.sdf.ravel(), sdf, atol=1e-7)
    np.testing.assert_allclose(layers.sdfH.ravel(), sdfH, atol=1e-6)
    np.testing.assert_allclose(layers.pencost.ravel(), occ * sdfH, atol=1e-6)
    np.testing.assert_allclose(layers.obstacle.ravel(), [1, 0, 0])
    np.testing.assert_allclose(layers.cost.ravel(), occ * sdfH + [1, 0, 0], atol=1e-6)
    occ_mode = build_cost_layers(H, grid, obs, CostLayerOptions(mode='occ'))
    np.testing.assert_allclose(occ_mode.cost.ravel(), occ + [1, 0, 0], rtol=1e-12)
    # queries: nearest voxel, outside = the nearest voxel (edge extension, issue 16)
    cm = layers.cost_map()
    q = cm.query(np.array([[0.15, 0.05, 0.05], [0.25, 0.01, 0.09], [5.0, 0.0, 0.0]]))
    np.testing.assert_allclose(q, [layers.cost.ravel()[1], layers.cost.ravel()[2],
                                   layers.cost.ravel()[2]])
    # the default unit of eq. (3): atan(sdf / 0.05 m)
    default = build_cost_layers(H, grid, obs, CostLayerOptions(mode='occ_sdf'))
    assert default.sdf_units == 0.05 and layers.sdf_units == 'm'
    want = (math.atan(1.0) - np.arctan(sdf / 0.05)) / (math.atan(1.0) - math.atan(-3.0))
    np.testing.assert_allclose(default.sdfH.ravel(), want, atol=1e-5)


def test_occupied_min_count_selects_the_sdf_region():
    grid = VoxelGrid([0, 0, 0], 0.1, (4, 1, 1))
    H = line([0, 1, 5, 0])
    one = build_cost_layers(H, grid, None, CostLayerOptions(occupied_min_count=1))
    two = build_cost_layers(H, grid, None, CostLayerOptions(occupied_min_count=2))
    np.testing.assert_allclose(one.sdf.ravel(), [0.05, -0.05, -0.05, 0.05], atol=1e-7)
    np.testing.assert_allclose(two.sdf.ravel(), [0.15, 0.05, -0.05, 0.05], atol=1e-7)
    np.testing.assert_allclose(one.occ, two.occ)


def test_build_cost_layers_empty_map_is_all_zero_human_cost():
    grid = VoxelGrid([0, 0, 0], 0.1, (3, 2, 2))
    layers = build_cost_layers(np.zeros(grid.shape, dtype=np.int64), grid)
    for name in ('occ', 'sdfH', 'pencost', 'cost'):
        assert np.all(layers.layer(name) == 0.0), name
    assert np.all(np.isfinite(layers.sdf)) and np.all(layers.sdf > 0)


def test_build_cost_layers_full_map():
    grid = VoxelGrid([0, 0, 0], 0.1, (2, 2, 2))
    layers = build_cost_layers(np.full(grid.shape, 4), grid)
    assert np.all(layers.sdfH == 1.0)
    np.testing.assert_allclose(layers.cost, 1.0)


def test_build_cost_layers_rejects_wrong_shape_and_bad_options():
    grid = VoxelGrid([0, 0, 0], 0.1, (3, 1, 1))
    with pytest.raises(GridError):
        build_cost_layers(np.zeros((2, 1, 1)), grid)
    with pytest.raises(ConfigError):
        CostLayerOptions(mode='sdf')
    with pytest.raises(ConfigError):
        CostLayerOptions(empty_value=1.0)
    with pytest.raises(ConfigError):
        CostLayerOptions(occupied_min_count=0)


def test_scipy_fallback_when_edt_is_missing(monkeypatch):
    occ = line([0, 1, 1, 0, 0]).astype(bool)
    ref = signed_distance(occ, 0.1, backend='edt')
    monkeypatch.setattr(cl, '_edt', None)
    np.testing.assert_allclose(signed_distance(occ, 0.1), ref, atol=1e-6)
    with pytest.raises(ConfigError):
        signed_distance(occ, 0.1, backend='edt')
