"""VoxelGrid: the paper's mapping m(p) and its inverse, on grids small enough to check by hand."""

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError, GridError, HacollError
from hacoll_ros.core.grid import VoxelGrid


def grid():
    return VoxelGrid([-0.1, 0.0, 0.2], 0.1, (3, 2, 4), frame='world')


def test_index_by_hand():
    g = grid()
    pts = np.array([[-0.1, 0.0, 0.2],        # the origin corner belongs to voxel (0, 0, 0)
                    [-0.05, 0.15, 0.55],
                    [0.1999, 0.1999, 0.5999]])
    ijk, inside = g.index(pts)
    assert inside.all()
    assert ijk.tolist() == [[0, 0, 0], [0, 1, 3], [2, 1, 3]]


def test_points_outside_are_flagged_not_clipped():
    g = grid()
    pts = np.array([[0.2, 0.05, 0.25],       # the upper face is outside (half-open voxels)
                    [-0.1000001, 0.05, 0.25], [0.0, -1e-9, 0.3], [0.0, 0.05, 10.0],
                    [np.nan, 0.05, 0.25], [np.inf, 0.0, 0.3]])
    ijk, inside = g.index(pts)
    assert not inside.any()


def test_index_keeps_leading_shape():
    g = grid()
    pts = np.zeros((4, 5, 3))
    ijk, inside = g.index(pts)
    assert ijk.shape == (4, 5, 3) and inside.shape == (4, 5)
    with pytest.raises(GridError):
        g.index(np.zeros((4, 2)))


def test_flat_index_is_c_order():
    g = grid()
    ijk = np.array([[2, 1, 3], [0, 1, 0], [1, 0, 2]])
    flat, inside = g.flat_index(g.centers(ijk))
    assert inside.all()
    assert flat.tolist() == np.ravel_multi_index(ijk.T, g.shape).tolist()


def test_centers_inverse_of_index():
    g = grid()
    c = g.centers()
    assert c.shape == (3, 2, 4, 3)
    np.testing.assert_allclose(c[0, 0, 0], [-0.05, 0.05, 0.25])
    np.testing.assert_allclose(c[2, 1, 3], [0.15, 0.15, 0.55])
    ijk, inside = g.index(c)
    assert inside.all()
    assert np.array_equal(ijk, np.stack(np.meshgrid(*[np.arange(s) for s in g.shape],
                                                    indexing='ij'), axis=-1))


def test_from_bounds_and_config_round_trip():
    g = VoxelGrid.from_bounds([-0.6, -0.6, -0.2], [1.0, 1.4, 1.0], 0.025)
    assert g.shape == (64, 80, 48)
    np.testing.assert_allclose(g.upper, [1.0, 1.4, 1.0])
    assert VoxelGrid.from_bounds([0, 0, 0], [0.31, 0.3, 0.3], 0.1).shape == (4, 3, 3)
    back = VoxelGrid.from_config(g.to_config())
    assert back == g and hash(back) == hash(g) and back.same_geometry(g)
    assert g.size == 64 * 80 * 48


def test_geometry_comparison():
    g = grid()
    assert g != VoxelGrid([-0.1, 0.0, 0.2], 0.1, (3, 2, 4), frame='map')
    assert g != VoxelGrid([-0.1, 0.0, 0.2], 0.05, (3, 2, 4))
    assert g != VoxelGrid([-0.1, 0.0, 0.3], 0.1, (3, 2, 4))
    g.require_same(VoxelGrid([-0.1, 0.0, 0.2], 0.1, (3, 2, 4)))
    with pytest.raises(GridError):
        g.require_same(VoxelGrid([-0.1, 0.0, 0.2], 0.1, (3, 2, 5)))


def test_check_array():
    g = grid()
    assert g.check_array(np.zeros((3, 2, 4))).shape == (3, 2, 4)
    with pytest.raises(GridError):
        g.check_array(np.zeros((3, 2, 5)), 'H')


@pytest.mark.parametrize('kwargs', [
    dict(origin=[0, 0], resolution=0.1, shape=(1, 1, 1)),
    dict(origin=[0, 0, np.nan], resolution=0.1, shape=(1, 1, 1)),
    dict(origin=[0, 0, 0], resolution=0.0, shape=(1, 1, 1)),
    dict(origin=[0, 0, 0], resolution=-0.1, shape=(1, 1, 1)),
    dict(origin=[0, 0, 0], resolution=0.1, shape=(1, 0, 1)),
    dict(origin=[0, 0, 0], resolution=0.1, shape=(1, 1)),
    dict(origin=[0, 0, 0], resolution=0.1, shape=(1, 1, 1), frame=''),
])
def test_invalid_geometry_is_a_config_error(kwargs):
    with pytest.raises(ConfigError):
        VoxelGrid(**kwargs)


def test_config_errors():
    with pytest.raises(ConfigError, match='upper'):
        VoxelGrid.from_config({'origin': [0, 0, 0], 'resolution': 0.1})
    with pytest.raises(ConfigError):
        VoxelGrid.from_bounds([0, 0, 0], [0, 1, 1], 0.1)


def test_non_numeric_values_are_config_errors():
    with pytest.raises(HacollError):
        VoxelGrid([0, 0, 0], 'fine', (1, 1, 1))


def test_fractional_shape_is_refused():
    with pytest.raises(ConfigError):
        VoxelGrid([0, 0, 0], 0.1, (1.5, 2, 2))
