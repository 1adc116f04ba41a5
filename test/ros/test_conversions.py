"""Message <-> core conversions of the human topics (PointCloud2 layouts), without DDS."""

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import GridError, HacollError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.human.skeleton import CANONICAL_JOINTS
from hacoll_ros.ros import conversions as conv


@pytest.fixture
def grid():
    return VoxelGrid([-0.6, -0.55, -0.2], 0.05, (7, 5, 4), 'world')


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def _field_names(msg):
    return [(f.name, f.datatype, f.offset) for f in msg.fields]


def _reorder_cloud(msg, perm):
    arr = conv.cloud_to_array(msg)
    return conv.array_to_cloud(arr[perm], msg.header.frame_id, msg.header.stamp)


def test_canonical_size_matches_core():
    assert conv.N_CANONICAL == len(CANONICAL_JOINTS) == 32


def test_stamps_round_trip():
    for ns in (0, 1, 999_999_999, 1_700_000_000_123_456_789):
        assert conv.stamp_to_ns(conv.ns_to_stamp(ns)) == ns


def test_costmap_layout_is_dense_c_order(grid, rng):
    values = rng.random(grid.shape)
    msg = conv.costmap_to_cloud(CostMap(grid, values), 5)
    assert msg.header.frame_id == 'world'
    assert (msg.height, msg.width, msg.is_dense, msg.is_bigendian) == (1, grid.size, True, False)
    assert _field_names(msg) == [('x', PointField.FLOAT32, 0), ('y', PointField.FLOAT32, 4),
                                 ('z', PointField.FLOAT32, 8), ('cost', PointField.FLOAT32, 12)]
    raw = np.frombuffer(bytes(msg.data), dtype='<f4').reshape(-1, 4)
    # C order: point (i, j, k) is row (i * ny + j) * nz + k, at the voxel centre.
    i, j, k = 3, 2, 1
    row = (i * grid.shape[1] + j) * grid.shape[2] + k
    np.testing.assert_allclose(raw[row, :3], grid.origin + (np.array([i, j, k]) + 0.5) * 0.05,
                               atol=1e-6)
    assert raw[row, 3] == np.float32(values[i, j, k])


def test_costmap_round_trip_reconstructs_grid(grid, rng):
    values = rng.random(grid.shape) * 3.0
    back = conv.cloud_to_costmap(conv.costmap_to_cloud(CostMap(grid, values), 0), mode='occ')
    assert back.grid.same_geometry(grid)
    assert back.mode == 'occ'
    np.testing.assert_allclose(back.values, values.astype(np.float32), rtol=0, atol=0)


def test_costmap_from_shuffled_points(grid, rng):
    values = rng.random(grid.shape)
    msg = conv.costmap_to_cloud(CostMap(grid, values))
    back = conv.cloud_to_costmap(_reorder_cloud(msg, rng.permutation(grid.size)))
    assert back.grid.same_geometry(grid)
    np.testing.assert_array_equal(back.values, values.astype(np.float32))


def test_costmap_bundled_scene_grid(rng):
    from hacoll_ros.core.maps.scene import Scene
    g = Scene.load().grid
    values = rng.random(g.shape)
    back = conv.cloud_to_costmap(conv.costmap_to_cloud(CostMap(g, values)))
    assert back.grid.same_geometry(g)
    np.testing.assert_array_equal(back.values, values.astype(np.float32))


def test_costmap_padded_big_endian_cloud(grid, rng):
    """A foreign layout: big endian, padding, extra field, fields out of order, 2 rows."""
    values = rng.random(grid.shape)
    centres = grid.centers().reshape(-1, 3)
    n = centres.shape[0]
    dtype = np.dtype({'names': ['cost', 'z', 'y', 'x', 'rgb'],
                      'formats': ['>f4', '>f4', '>f4', '>f4', '>u4'],
                      'offsets': [0, 8, 12, 16, 20], 'itemsize': 28})
    arr = np.zeros(n, dtype=dtype)
    arr['x'], arr['y'], arr['z'] = centres[:, 0], centres[:, 1], centres[:, 2]
    arr['cost'] = values.reshape(-1)
    msg = PointCloud2()
    msg.header.frame_id = 'world'
    msg.height, msg.width = 2, n // 2
    assert n % 2 == 0
    msg.is_bigendian = True
    msg.point_step = 28
    msg.row_step = 28 * (n // 2) + 4  # 4 bytes of row padding
    rows = arr.reshape(2, n // 2)
    msg.data = b''.join(r.tobytes() + b'\0' * 4 for r in rows)
    types = {'cost': 0, 'z': 8, 'y': 12, 'x': 16}
    msg.fields = [PointField(name=k, offset=v, datatype=PointField.FLOAT32, count=1)
                  for k, v in types.items()]
    msg.fields.append(PointField(name='rgb', offset=20, datatype=PointField.UINT32, count=1))
    back = conv.cloud_to_costmap(msg)
    assert back.grid.same_geometry(grid)
    np.testing.assert_array_equal(back.values, values.astype(np.float32))


def test_costmap_single_voxel_needs_resolution():
    g = VoxelGrid([0.0, 0.0, 0.0], 0.1, (1, 1, 1), 'world')
    msg = conv.costmap_to_cloud(CostMap(g, np.full((1, 1, 1), 0.4)))
    with pytest.raises(GridError, match='resolution'):
        conv.cloud_to_costmap(msg)
    back = conv.cloud_to_costmap(msg, resolution=0.1)
    assert back.grid.same_geometry(g)


def test_costmap_flat_axis_uses_other_axes():
    g = VoxelGrid([0.0, 1.0, 2.0], 0.04, (3, 1, 2), 'map')
    back = conv.cloud_to_costmap(conv.costmap_to_cloud(CostMap(g, np.arange(6.0).reshape(
        3, 1, 2))))
    assert back.grid.same_geometry(g)
    np.testing.assert_array_equal(back.values.reshape(-1), np.arange(6.0))


def test_costmap_on_the_scene_grid_is_accepted_and_put_on_it(grid, rng):
    values = rng.random(grid.shape)
    back = conv.cloud_to_costmap(conv.costmap_to_cloud(CostMap(grid, values)), expected=grid)
    assert back.grid is grid
    np.testing.assert_array_equal(back.values, values.astype(np.float32))
    one = VoxelGrid([0.0, 0.0, 0.0], 0.1, (1, 1, 1), 'world')   # one voxel: resolution known
    back = conv.cloud_to_costmap(conv.costmap_to_cloud(CostMap(one, np.ones((1, 1, 1)))),
                                 expected=one)
    assert back.grid is one


@pytest.mark.parametrize('other, code, needles', [
    (VoxelGrid([-0.6, -0.55, -0.2], 0.05, (7, 5, 4), 'camera'), 'wrong_frame',
     ("'camera'", "'world'")),
    (VoxelGrid([1.4, 1.45, 1.8], 0.05, (4, 4, 4), 'world'), 'wrong_grid',
     ('shape (4, 4, 4)', 'expected (7, 5, 4)', 'origin')),
    (VoxelGrid([-0.6, -0.55, -0.2], 0.05, (7, 5, 5), 'world'), 'wrong_grid', ('shape',)),
    (VoxelGrid([-0.6, -0.55, -0.18], 0.05, (7, 5, 4), 'world'), 'wrong_grid',
     ('origin [-0.6, -0.55, -0.18]',)),
    (VoxelGrid([-0.6, -0.55, -0.2], 0.051, (7, 5, 4), 'world'), 'wrong_grid',
     ('resolution 0.051',)),
])
def test_costmap_on_another_grid_is_refused(grid, rng, other, code, needles):
    msg = conv.costmap_to_cloud(CostMap(other, rng.random(other.shape)))
    assert conv.cloud_to_costmap(msg).grid.same_geometry(other)    # decodes without a scene
    with pytest.raises(conv.GridMismatchError) as info:
        conv.cloud_to_costmap(msg, expected=grid)
    assert info.value.code == code
    assert all(n in str(info.value) for n in needles), str(info.value)


def test_grid_match_tolerance_is_in_voxels(grid):
    shifted = VoxelGrid(grid.origin + 0.04 * grid.resolution, grid.resolution, grid.shape)
    conv.check_grid_matches(shifted, grid)                          # float32-level noise
    with pytest.raises(conv.GridMismatchError, match='origin'):
        conv.check_grid_matches(shifted, grid, tolerance=0.01)
    far = VoxelGrid(grid.origin, grid.resolution * 1.01, grid.shape)  # corner off by 0.07 voxel
    with pytest.raises(conv.GridMismatchError, match='resolution'):
        conv.check_grid_matches(far, grid)


@pytest.mark.parametrize('damage', ['drop_point', 'duplicate_point', 'nan_cost', 'nan_xyz',
                                    'off_lattice', 'no_cost_field', 'truncated', 'empty',
                                    'no_frame', 'anisotropic'])
def test_costmap_malformed_clouds_raise(grid, rng, damage):
    values = rng.random(grid.shape)
    msg = conv.costmap_to_cloud(CostMap(grid, values))
    arr = conv.cloud_to_array(msg)
    frame = 'world'
    if damage == 'drop_point':
        arr = arr[1:]
    elif damage == 'duplicate_point':
        arr = arr.copy()
        arr[5] = arr[6]
    elif damage == 'nan_cost':
        arr['cost'][3] = np.nan
    elif damage == 'nan_xyz':
        arr['y'][3] = np.inf
    elif damage == 'off_lattice':
        arr['x'][10] += 0.013
    elif damage == 'empty':
        arr = arr[:0]
    elif damage == 'no_frame':
        frame = ''
    elif damage == 'anisotropic':
        arr['z'] = arr['z'] * 2.0
    if damage == 'no_cost_field':
        arr = arr[['x', 'y', 'z']]
    bad = conv.array_to_cloud(arr, frame)
    if damage == 'truncated':
        bad.data = bytes(bad.data)[:-7]
    with pytest.raises(HacollError):
        conv.cloud_to_costmap(bad)


def test_threshold_cloud_holds_voxels_above(grid, rng):
    values = rng.random(grid.shape)
    cm = CostMap(grid, values)
    arr = conv.cloud_to_array(conv.costmap_threshold_cloud(cm, 0.7), ('x', 'y', 'z', 'cost'))
    assert arr.shape[0] == int(np.count_nonzero(values > 0.7))
    xyz = np.stack([arr['x'], arr['y'], arr['z']], -1)
    np.testing.assert_array_equal(arr['cost'], cm.query(xyz).astype(np.float32))
    assert np.all(arr['cost'] > 0.7)
    assert conv.costmap_threshold_cloud(cm, 2.0).width == 0


def test_occupancy_round_trip_sparse(grid, rng):
    H = rng.integers(0, 4, grid.shape) * (rng.random(grid.shape) < 0.3)
    msg = conv.occupancy_to_cloud(H, grid, 12)
    assert msg.width == int(np.count_nonzero(H))
    assert _field_names(msg)[-1] == ('count', PointField.UINT32, 12)
    np.testing.assert_array_equal(conv.cloud_to_occupancy(msg, grid), H)
    shuffled = _reorder_cloud(msg, rng.permutation(msg.width))
    np.testing.assert_array_equal(conv.cloud_to_occupancy(shuffled, grid), H)
    empty = conv.occupancy_to_cloud(np.zeros(grid.shape, int), grid)
    assert empty.width == 0
    assert not conv.cloud_to_occupancy(empty, grid).any()


@pytest.mark.parametrize('damage', ['frame', 'off_centre', 'outside', 'duplicate', 'other_grid'])
def test_occupancy_mismatch_raises_grid_error(grid, damage):
    H = np.zeros(grid.shape, int)
    H[1, 2, 3] = 5
    H[4, 0, 1] = 2
    msg = conv.occupancy_to_cloud(H, grid)
    arr = conv.cloud_to_array(msg)
    target = grid
    frame = 'world'
    if damage == 'frame':
        frame = 'camera'
    elif damage == 'off_centre':
        arr['x'][0] += 0.02
    elif damage == 'outside':
        arr['z'][0] += 1.0
    elif damage == 'duplicate':
        arr[1] = arr[0]
    elif damage == 'other_grid':
        target = VoxelGrid(grid.origin + 0.025, grid.resolution, grid.shape, 'world')
    with pytest.raises(GridError):
        conv.cloud_to_occupancy(conv.array_to_cloud(arr, frame), target)


def test_skeleton_round_trip_keeps_provided_joints(rng):
    a = np.full((32, 3), np.nan)
    a[[0, 3, 26]] = rng.normal(size=(3, 3))
    b = rng.normal(size=(32, 3))
    msg = conv.skeletons_to_cloud([(7, a), (2, b)], 'world', 1_500_000_000)
    assert (msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec) == \
        ('world', 1, 500_000_000)
    assert msg.width == 3 + 32
    assert _field_names(msg) == [('x', 7, 0), ('y', 7, 4), ('z', 7, 8), ('body', 6, 12),
                                 ('joint', 4, 16)]
    back = conv.cloud_to_skeletons(msg)
    assert list(back) == [7, 2]
    np.testing.assert_array_equal(np.isnan(back[7]), np.isnan(a))
    np.testing.assert_allclose(back[7][[0, 3, 26]], a[[0, 3, 26]], atol=1e-6)
    np.testing.assert_allclose(back[2], b, atol=1e-6)
    assert conv.cloud_to_skeletons(conv.skeletons_to_cloud({}, 'world')) == {}


def test_skeleton_malformed_raise(rng):
    msg = conv.skeletons_to_cloud({1: rng.normal(size=(32, 3))}, 'world')
    arr = conv.cloud_to_array(msg)
    dup = arr.copy()
    dup['joint'][1] = dup['joint'][0]
    big = arr.copy()
    big['joint'][0] = 32
    nan = arr.copy()
    nan['x'][4] = np.nan
    for bad in (dup, big, nan, arr[['x', 'y', 'z', 'body']]):
        with pytest.raises(conv.MessageError):
            conv.cloud_to_skeletons(conv.array_to_cloud(bad, 'world'))
    with pytest.raises(conv.MessageError):
        conv.skeletons_to_cloud({1: np.zeros((25, 3))}, 'world')


def test_checked_skeleton_frame_refuses_by_reason(rng):
    """The live bodies' frame check: stamp first, then frame, then the cloud; one code each."""
    skel = rng.normal(size=(32, 3))
    good = conv.skeletons_to_cloud({4: skel}, 'world', 2_000_000_001)
    bodies, stamp_ns = conv.checked_skeleton_frame(good, 'world')
    assert stamp_ns == 2_000_000_001 and list(bodies) == [4]
    np.testing.assert_allclose(bodies[4], skel, atol=1e-6)
    assert list(conv.checked_skeleton_frame(good, None)[0]) == [4]    # frame not checked
    stamp = conv.skeletons_to_cloud({4: skel}, 'camera', 0)
    stamp.header.stamp.nanosec = 1_000_000_000                         # and the wrong frame
    truncated = conv.skeletons_to_cloud({4: skel}, 'world')
    truncated.data = bytes(truncated.data)[:-5]
    no_joint = conv.array_to_cloud(conv.cloud_to_array(good)[['x', 'y', 'z', 'body']], 'world')
    cases = ((stamp, 'invalid_stamp', 'nanosec'),
             (conv.skeletons_to_cloud({4: skel}, 'camera'), 'wrong_frame', "'camera'"),
             (truncated, 'malformed', 'bytes'), (no_joint, 'malformed', 'joint'))
    for msg, code, words in cases:
        with pytest.raises(conv.SkeletonRejected, match=words) as info:
            conv.checked_skeleton_frame(msg, 'world')
        assert info.value.code == code and code in conv.SKELETON_REJECTIONS
        assert isinstance(info.value, conv.MessageError)


def test_checked_skeleton_frame_judges_the_stamp_against_now(rng):
    """A live reader refuses a frame of the past, of the future beyond the skew, or stamp 0."""
    skel = rng.normal(size=(32, 3))
    now = 1_700_000_000 * 10**9

    def frame(stamp_ns):
        return conv.skeletons_to_cloud({4: skel}, 'world', stamp_ns)

    def check(msg):
        return conv.checked_skeleton_frame(msg, 'world', now_ns=now, max_age=0.5,
                                           max_future=0.1)
    for ok in (now, now - 499_000_000, now + 99_000_000):
        bodies, stamp_ns = check(frame(ok))
        assert stamp_ns == ok and list(bodies) == [4]
    cases = ((now - 100 * 10**9, 'too_old', '100.000 s ago'),
             (now - 501_000_000, 'too_old', 'max_skeleton_age'),
             (now + 100 * 10**9, 'future_stamp', '100.000 s in the future'),
             (now + 101_000_000, 'future_stamp', 'max_future_stamp'))
    for stamp_ns, code, words in cases:
        with pytest.raises(conv.SkeletonRejected, match=words) as info:
            check(frame(stamp_ns))
        assert info.value.code == code and code in conv.SKELETON_REJECTIONS
    with pytest.raises(conv.SkeletonRejected, match='not stamped') as info:
        check(conv.skeletons_to_cloud({4: skel}, 'world'))
    assert info.value.code == 'zero_stamp'
    # a frame of recorded history (no now given) keeps any stamp, 0 included
    assert conv.checked_skeleton_frame(frame(5), 'world')[1] == 5
    assert conv.checked_skeleton_frame(conv.skeletons_to_cloud({}, 'world'), 'world')[1] == 0
    # the structure is judged before the age: a stamp-0 frame in the wrong frame is wrong_frame
    with pytest.raises(conv.SkeletonRejected) as info:
        conv.checked_skeleton_frame(conv.skeletons_to_cloud({4: skel}, 'camera'), 'world',
                                    now_ns=now)
    assert info.value.code == 'wrong_frame'
    # a sim-time clock not yet running (0) says so
    with pytest.raises(conv.SkeletonRejected, match='use_sim_time') as info:
        conv.checked_skeleton_frame(frame(now), 'world', now_ns=0)
    assert info.value.code == 'future_stamp'


@pytest.mark.timeout(120)
def test_skeleton_cloud_of_many_bodies_decodes_linearly():
    """300k one-joint bodies: the old per-body rescan (80 s for 30k) would take hours."""
    n = 300_000
    pts = np.zeros(n, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('body', '<u4'),
                             ('joint', '<u2')])
    pts['x'] = np.linspace(-0.9, 0.9, n)
    pts['body'] = np.arange(n)[::-1]
    pts['joint'] = np.arange(n) % 32
    bodies = conv.cloud_to_skeletons(conv.array_to_cloud(pts, 'world', 3))
    assert list(bodies) == pts['body'].tolist()                # order of first point kept
    k = 12345
    joints = bodies[int(pts['body'][k])]
    assert np.isclose(joints[pts['joint'][k], 0], pts['x'][k])
    assert np.count_nonzero(~np.isnan(joints).any(axis=1)) == 1
