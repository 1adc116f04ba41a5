"""The hacoll_grid=1 cost map message: round trip through CDR, layout, geometry, refusals."""

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.ros.conversions import (array_to_cloud, costmap_to_cloud, GridMismatchError,
                                        MessageError)
from hacoll_ros.ros.costmap_msg import (costmap_to_grid_cloud, decode_costmap,
                                        grid_cloud_geometry, grid_cloud_to_costmap,
                                        grid_description, grid_history, is_grid_cloud)

GRID = VoxelGrid([-0.615, 0.1, -0.2], 0.025, (7, 5, 3), 'world')


def _map(grid=GRID, seed=0):
    return CostMap(grid, np.random.default_rng(seed).uniform(0, 2, grid.shape), mode='occ_sdf')


def _wire(msg):
    return deserialize_message(serialize_message(msg), PointCloud2)


def test_round_trip_through_cdr_carries_the_geometry():
    cm = _map()
    msg = _wire(costmap_to_grid_cloud(cm, 123, 'penetration,obstacles'))
    assert is_grid_cloud(msg) and (msg.height, msg.width, msg.point_step) == (35, 3, 4)
    back = grid_cloud_to_costmap(msg)              # no expected grid: from the message alone
    assert back.grid.same_geometry(GRID) and back.grid.frame == 'world'
    np.testing.assert_array_equal(back.grid.origin, GRID.origin)   # exact, not rounded
    assert back.grid.resolution == GRID.resolution
    np.testing.assert_array_equal(back.values, cm.values.astype(np.float32))
    assert back.mode == 'occ_sdf'
    assert grid_description(msg)['layers'] == 'penetration,obstacles'
    # C order: row i*ny + j, column k
    raw = np.frombuffer(bytes(msg.data), '<f4').reshape(35, 3)
    assert raw[2 * 5 + 4, 1] == np.float32(cm.values[2, 4, 1])
    assert len(serialize_message(msg)) <= 4.5 * GRID.size + 400


def test_a_large_grid_stays_below_4_5_bytes_per_voxel():
    grid = VoxelGrid([0, 0, 0], 0.02, (64, 80, 48), 'world')
    raw = serialize_message(costmap_to_grid_cloud(CostMap(grid, np.zeros(grid.shape))))
    assert len(raw) / grid.size < 4.01


def test_padded_and_big_endian_layouts_decode():
    cm = _map(seed=1)
    msg = costmap_to_grid_cloud(cm)
    vals = cm.values.astype(np.float32).reshape(35, 3)
    padded = np.zeros((35, 3), dtype=[('pad', '<f4'), ('cost', '<f4')])
    padded['cost'] = vals
    msg.point_step, msg.row_step = 8, 8 * 3 + 8          # padding per point and per row
    rows = np.zeros((35, 32), np.uint8)
    rows[:, :24] = padded.view(np.uint8).reshape(35, 24)
    msg.data = rows.tobytes()
    msg.fields[0].offset = 4
    np.testing.assert_array_equal(grid_cloud_to_costmap(msg).values, cm.values.astype(np.float32))
    big = costmap_to_grid_cloud(cm)
    big.is_bigendian = True
    big.data = cm.values.astype('>f4').tobytes()
    np.testing.assert_array_equal(grid_cloud_to_costmap(big).values, cm.values.astype(np.float32))


def test_the_consumers_grid_is_checked():
    msg = costmap_to_grid_cloud(_map())
    assert grid_cloud_to_costmap(msg, expected=GRID).grid is GRID
    other = costmap_to_grid_cloud(_map())
    other.header.frame_id = 'camera'
    with pytest.raises(GridMismatchError) as info:
        grid_cloud_to_costmap(other, expected=GRID)
    assert info.value.code == 'wrong_frame'
    for grid in (VoxelGrid(GRID.origin + [0.0, 0.0, 0.025], 0.025, (7, 5, 3), 'world'),
                 VoxelGrid(GRID.origin, 0.05, (7, 5, 3), 'world'),
                 VoxelGrid(GRID.origin, 0.025, (7, 5, 4), 'world')):
        with pytest.raises(GridMismatchError) as info:
            grid_cloud_to_costmap(costmap_to_grid_cloud(_map(grid)), expected=GRID)
        assert info.value.code == 'wrong_grid' and 'expected' in str(info.value)


def _damaged(kind):
    msg = costmap_to_grid_cloud(_map())
    if kind == 'truncated':
        msg.data = bytes(msg.data)[:-1]
    elif kind == 'rows':
        msg.height, msg.width = 5, 21
    elif kind == 'nan':
        data = np.frombuffer(bytes(msg.data), '<f4').copy()
        data[3] = np.nan
        msg.data = data.tobytes()
    elif kind == 'no_cost':
        msg.fields = msg.fields[1:]
    elif kind == 'cost_type':
        msg.fields[0].datatype = PointField.FLOAT64
    elif kind == 'order':
        msg.fields[5].name = 'order=z,y,x'
    elif kind == 'shape':
        msg.fields[2].name = 'shape=7,5'
    elif kind == 'origin':
        msg.fields[3].name = 'origin=0,0,nan'
    elif kind == 'resolution':
        msg.fields[4].name = 'resolution=-0.1'
    elif kind == 'version':
        msg.fields[1].name = 'hacoll_grid=2'
    elif kind == 'repeated':
        msg.fields = list(msg.fields) + [msg.fields[2]]
    elif kind == 'frame':
        msg.header.frame_id = ''
    return msg


@pytest.mark.parametrize('kind, words', [
    ('truncated', 'bytes'), ('rows', 'needs 35 x 3'), ('nan', 'non-finite'),
    ('no_cost', 'one cost field'), ('cost_type', 'FLOAT32'), ('order', 'order'),
    ('shape', 'shape must be 3 integers'), ('origin', 'origin must be 3 finite'),
    ('resolution', 'resolution must be > 0'), ('version', 'hacoll_grid=2'),
    ('repeated', 'repeats'), ('frame', 'empty frame_id'),
])
def test_damaged_messages_are_malformed(kind, words):
    with pytest.raises(MessageError) as info:
        decode_costmap(_damaged(kind))
    assert words in str(info.value)


def test_decode_costmap_reads_the_old_dense_cloud_and_names_the_formats():
    cm = _map(seed=2)
    old = _wire(costmap_to_cloud(cm))
    assert not is_grid_cloud(old)
    back = decode_costmap(old, expected=GRID)
    np.testing.assert_array_equal(back.values, cm.values.astype(np.float32))
    xyz = np.zeros(3, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4')])
    with pytest.raises(MessageError) as info:
        decode_costmap(array_to_cloud(xyz, 'world'))
    assert 'hacoll_grid=1' in str(info.value) and 'human/costmap_grid' in str(info.value)


def test_geometry_only():
    grid = grid_cloud_geometry(costmap_to_grid_cloud(_map()))
    assert grid.same_geometry(GRID)


def test_the_history_of_the_map_travels_with_it():
    # issue 16: a planner must tell the obstacles-only start map (history 0) from a map of H
    cm = _map()
    msg = _wire(costmap_to_grid_cloud(cm, 5, 'penetration,obstacles', history=(230627, 4179)))
    assert grid_history(msg) == (230627, 4179)
    assert grid_history(_wire(costmap_to_grid_cloud(cm, history=(0, 0)))) == (0, 0)
    assert grid_history(_wire(costmap_to_grid_cloud(cm))) is None       # not described
    np.testing.assert_array_equal(grid_cloud_to_costmap(msg).values,
                                  cm.values.astype(np.float32))         # the data unchanged
    bad = costmap_to_grid_cloud(cm, history=(3, 1))
    bad.fields[-2].name = 'history=-3'
    with pytest.raises(MessageError, match='history and occupied'):
        grid_history(bad)
