"""MAP.npz and COST.npz round trips, read back with plain numpy too."""

import numpy as np
import pytest

from hacoll_ros.core.cost_layers import CostLayerOptions, build_cost_layers
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.obstacles import ObstacleSet
from hacoll_ros.core.occupancy import OccupancyMap
from hacoll_ros.io.maps import (load_cost_layers, load_map, load_map_meta, save_cost_layers,
                                save_map)


def filled_map():
    grid = VoxelGrid([-0.1, 0.2, 0.0], 0.05, (4, 3, 2), frame='world')
    om = OccupancyMap(grid)
    om.add_points(np.array([[-0.08, 0.21, 0.01], [-0.08, 0.21, 0.02], [0.05, 0.3, 0.06],
                            [9.0, 9.0, 9.0]]))
    return om


def test_map_round_trip_and_plain_numpy_layout(tmp_path):
    om = filled_map()
    path = save_map(tmp_path / 'sub' / 'MAP.npz', om, profile='azure_kinect', bags='["a"]')
    with np.load(path) as data:               # the documented layout, read independently
        assert data['H'].dtype.kind == 'i' and data['H'].shape == (4, 3, 2)
        assert np.array_equal(data['H'], om.counts)
        np.testing.assert_allclose(data['origin'], [-0.1, 0.2, 0.0])
        assert float(data['resolution']) == 0.05 and str(data['frame']) == 'world'
    back = load_map(path)
    assert back.grid == om.grid and np.array_equal(back.counts, om.counts)
    assert back.dropped == 1 and back.frames == 0
    assert load_map_meta(path) == {'profile': 'azure_kinect', 'bags': '["a"]'}


def test_cost_layers_round_trip(tmp_path):
    om = filled_map()
    obs = ObstacleSet.from_config([{'type': 'box', 'center': [0.0, 0.25, 0.0],
                                    'size': [0.1, 0.1, 0.1]}])
    layers = build_cost_layers(om.counts, om.grid, obs, CostLayerOptions(mode='occ'))
    path = save_cost_layers(tmp_path / 'COST.npz', layers)
    with np.load(path) as data:
        for name in ('occ', 'sdf', 'sdfH', 'pencost', 'obstacle', 'cost'):
            assert data[name].shape == om.grid.shape
        assert str(data['mode']) == 'occ'
    back = load_cost_layers(path)
    assert back.mode == 'occ' and back.grid == om.grid
    for name in ('occ', 'sdf', 'sdfH', 'pencost', 'obstacle', 'cost'):
        assert np.array_equal(back.layer(name), layers.layer(name))


def test_bad_files_give_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match='does not exist'):
        load_map(tmp_path / 'none.npz')
    trunc = tmp_path / 'trunc.npz'
    save_map(trunc, filled_map())
    trunc.write_bytes(trunc.read_bytes()[:50])
    with pytest.raises(ConfigError, match='not a readable'):
        load_map(trunc)
    np.savez(tmp_path / 'noh.npz', origin=np.zeros(3))
    with pytest.raises(ConfigError, match='lacks the counts'):
        load_map(tmp_path / 'noh.npz')
    np.savez(tmp_path / 'neg.npz', H=-np.ones((2, 2, 2), int), origin=np.zeros(3),
             resolution=0.1, frame='world')
    with pytest.raises(ConfigError, match='>= 0'):
        load_map(tmp_path / 'neg.npz')
    np.savez(tmp_path / 'nogrid.npz', H=np.ones((2, 2, 2), int))
    with pytest.raises(ConfigError, match='lacks'):
        load_map(tmp_path / 'nogrid.npz')
    with pytest.raises(ConfigError, match='lacks layers'):
        load_cost_layers(tmp_path / 'nogrid.npz')


def test_save_is_atomic_and_leaves_no_temp_files(tmp_path):
    save_map(tmp_path / 'MAP.npz', filled_map())
    save_map(tmp_path / 'MAP.npz', filled_map())       # overwrite
    assert sorted(p.name for p in tmp_path.iterdir()) == ['MAP.npz']
