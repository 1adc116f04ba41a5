"""Static obstacles: eq. (5) as a point test, signed distances and rasterization."""

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError, HacollError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.maps.obstacles import Box, Cylinder, ObstacleSet


def test_box_contains_and_margin():
    box = Box('b', [0, 0, 0], [0.2, 0.4, 0.6])
    pts = np.array([[0, 0, 0], [0.1, 0.2, 0.3], [0.1001, 0, 0], [0, 0, -0.31]])
    assert box.contains(pts).tolist() == [True, True, False, False]
    assert box.contains(pts, margin=0.02).tolist() == [True, True, True, True]


def test_box_signed_distance_by_hand():
    box = Box('b', [1, 0, 0], [2, 2, 2])
    pts = np.array([[1, 0, 0], [1, 0, 1.5], [3, 2, 1], [1.5, 0, 0]])
    np.testing.assert_allclose(box.distance(pts), [-1.0, 0.5, np.sqrt(2), -0.5])


def test_cylinder_contains_and_distance_by_hand():
    cyl = Cylinder('c', [0, 0, 1], 0.5, 2.0)
    pts = np.array([[0, 0, 1], [0.3, 0.3, 1.9], [0.4, 0.4, 1], [0, 0, 2.5], [1.5, 0, 2.5],
                    [0.25, 0, 1]])
    assert cyl.contains(pts).tolist() == [True, True, False, False, False, True]
    np.testing.assert_allclose(cyl.distance(pts),
                               [-0.5, np.hypot(0.3, 0.3) - 0.5, np.hypot(0.4, 0.4) - 0.5, 0.5,
                                np.hypot(1, 0.5), -0.25])


def test_obstacle_set_from_config_and_queries():
    obs = ObstacleSet.from_config([
        {'type': 'box', 'name': 'table', 'center': [0, 0, -0.05], 'size': [1, 1, 0.1]},
        {'type': 'Cylinder', 'name': 'post', 'center': [2, 0, 0.5], 'radius': 0.1,
         'height': 1.0},
    ])
    assert len(obs) == 2 and obs.obstacles[1].name == 'post'
    pts = np.array([[0, 0, -0.05], [2, 0, 0.5], [1, 0, 0.5]])
    assert obs.contains(pts).tolist() == [True, True, False]
    np.testing.assert_allclose(obs.distance(pts)[:2], [-0.05, -0.1])
    assert obs.distance(pts)[2] == pytest.approx(np.hypot(0.5, 0.5))
    assert np.all(np.isinf(ObstacleSet.from_config(None).distance(pts)))


def test_rasterize_marks_voxel_centres_inside():
    grid = VoxelGrid([0, 0, 0], 0.1, (4, 1, 1))
    obs = ObstacleSet.from_config([{'type': 'box', 'center': [0.1, 0.05, 0.05],
                                    'size': [0.12, 0.1, 0.1]}])
    # centres 0.05 and 0.15 are inside [0.04, 0.16]; 0.25, 0.35 are not
    assert obs.rasterize(grid).ravel().tolist() == [1.0, 1.0, 0.0, 0.0]


@pytest.mark.parametrize('item', [
    {'type': 'sphere', 'center': [0, 0, 0]},
    {'type': 'box', 'center': [0, 0, 0]},
    {'type': 'box', 'center': [0, 0], 'size': [1, 1, 1]},
    {'type': 'box', 'center': [0, 0, 0], 'size': [1, 0, 1]},
    {'type': 'cylinder', 'center': [0, 0, 0], 'radius': -1, 'height': 1},
])
def test_bad_obstacle_config_is_a_config_error(item):
    with pytest.raises(ConfigError):
        ObstacleSet.from_config([item])


@pytest.mark.parametrize('items', [
    ['box'],
    [{'type': 'cylinder', 'center': [0, 0, 0], 'radius': 'wide', 'height': 1}],
])
def test_malformed_obstacle_config_is_a_hacoll_error(items):
    with pytest.raises(HacollError):
        ObstacleSet.from_config(items)
