"""CostMap: point queries of a dense cost grid (the costmap(H, p) of eqs. 6-8)."""

import numpy as np
import pytest

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError, GridError
from hacoll_ros.core.grid import VoxelGrid


def cost_map(outside=None):
    grid = VoxelGrid([0, 0, 0], 0.5, (2, 2, 2))
    values = np.arange(8, dtype=float).reshape(2, 2, 2) + 1.0
    return CostMap(grid, values, outside=outside)


def test_query_nearest_voxel_by_hand():
    cm = cost_map()
    pts = np.array([[0.1, 0.1, 0.1], [0.9, 0.1, 0.6], [0.6, 0.9, 0.9], [0.25, 0.75, 0.25]])
    # value of (i, j, k) is 4 i + 2 j + k + 1
    np.testing.assert_allclose(cm.query(pts), [1, 6, 8, 3])


def test_outside_points_cost_the_nearest_voxel_the_minimum_or_the_given_value():
    pts = np.array([[-0.1, 0.1, 0.1], [1.0, 0.5, 0.5], [np.nan, 0, 0], [3.0, 3.0, -2.0]])
    # default (edge): the nearest grid voxel's value, 4 i + 2 j + k + 1 of the clamped index
    np.testing.assert_allclose(cost_map().query(pts), [1, 8, 1, 7])
    np.testing.assert_allclose(cost_map('edge').query(pts), [1, 8, 1, 7])
    assert cost_map().edge_extended and cost_map().outside is None
    np.testing.assert_allclose(cost_map('min').query(pts), [1, 1, 1, 1])
    np.testing.assert_allclose(cost_map(outside=7.5).query(pts), [7.5, 7.5, 7.5, 7.5])
    for bad in ('max', np.inf, True):
        with pytest.raises(ConfigError, match='outside cost'):
            cost_map(bad)


def test_leaving_the_grid_is_never_cheaper_than_its_edge():
    """Issue 16: a cost falling towards the grid's edge does not fall further outside."""
    grid = VoxelGrid([0, 0, 0], 0.1, (10, 1, 1))
    values = np.linspace(1.0, 0.1, 10).reshape(10, 1, 1)
    cm = CostMap(grid, values)
    xs = np.linspace(-0.5, 1.5, 41)
    got = cm.query(np.stack([xs, np.full_like(xs, 0.05), np.full_like(xs, 0.05)], axis=1))
    assert got.min() == pytest.approx(0.1)
    assert np.all(got[xs >= 1.0] == pytest.approx(0.1))      # beyond the edge: the edge's
    assert np.all(got[xs < 0.0] == pytest.approx(1.0))


def test_query_shapes():
    cm = cost_map()
    assert cm.query(np.zeros((5, 7, 3))).shape == (5, 7)
    assert np.ndim(cm.query(np.zeros(3))) == 0


def test_values_are_read_only_and_validated():
    cm = cost_map()
    with pytest.raises(ValueError):
        cm.values[0, 0, 0] = 3.0
    grid = VoxelGrid([0, 0, 0], 0.5, (2, 2, 2))
    with pytest.raises(GridError):
        CostMap(grid, np.zeros((2, 2, 3)))
    bad = np.zeros((2, 2, 2))
    bad[1, 1, 1] = np.nan
    with pytest.raises(ConfigError):
        CostMap(grid, bad)
    with pytest.raises(ConfigError):
        CostMap(grid, np.zeros((2, 2, 2)), outside=np.inf)


def test_query_does_not_alias_caller_array():
    grid = VoxelGrid([0, 0, 0], 0.5, (2, 2, 2))
    values = np.ones((2, 2, 2))
    cm = CostMap(grid, values)
    values[...] = 5.0
    assert cm.query(np.array([0.1, 0.1, 0.1])) == 1.0
