"""Occupancy map H: eq. (1) point counting and the voxels-once rasterization."""

import numpy as np
import pytest

from hacoll_ros.core.human.body_model import BodyModel, BodyModelOptions
from hacoll_ros.core.errors import ConfigError, GridError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.human.occupancy import OccupancyMap, rasterize_capsules
from hacoll_ros.core.human.skeleton import JOINT_INDEX, neutral_skeleton


def small_grid():
    return VoxelGrid([0.0, 0.0, 0.0], 0.1, (3, 2, 2))


def test_add_points_counts_by_hand():
    om = OccupancyMap(small_grid())
    pts = np.array([[0.05, 0.05, 0.05], [0.06, 0.01, 0.09], [0.25, 0.15, 0.15],
                    [0.21, 0.19, 0.11]])
    assert om.add_points(pts) == (4, 0)
    expected = np.zeros((3, 2, 2), dtype=np.int64)
    expected[0, 0, 0] = 2
    expected[2, 1, 1] = 2
    assert np.array_equal(om.counts, expected)
    assert om.max_count == 2 and om.total == 4


def test_points_outside_are_counted_and_dropped_not_clipped():
    om = OccupancyMap(small_grid())
    pts = np.array([[0.30001, 0.05, 0.05],   # just beyond the x upper face
                    [-1e-6, 0.05, 0.05],     # just below the x lower face
                    [0.05, 0.05, 5.0],
                    [0.25, 0.05, 0.05]])     # inside, in the border voxel
    added, dropped = om.add_points(pts)
    assert (added, dropped) == (1, 3)
    assert om.dropped == 3
    assert om.counts[2, 0, 0] == 1 and om.counts[0, 0, 0] == 0 and om.total == 1


def test_non_finite_points_are_skipped_not_dropped():
    om = OccupancyMap(small_grid())
    added, dropped = om.add_points(np.array([[np.nan, 0.1, 0.1], [np.inf, 0, 0],
                                             [0.05, 0.05, 0.05]]))
    assert (added, dropped) == (1, 0)
    assert om.skipped_nonfinite == 2


def test_counts_view_is_read_only_and_reset_and_merge():
    grid = small_grid()
    a, b = OccupancyMap(grid), OccupancyMap(grid)
    a.add_points(np.array([[0.05, 0.05, 0.05]]))
    b.add_points(np.array([[0.05, 0.05, 0.05], [0.15, 0.15, 0.15], [9, 9, 9]]))
    with pytest.raises(ValueError):
        a.counts[0, 0, 0] = 5
    rev = a.revision
    a.merge(b)
    assert a.revision > rev
    assert a.counts[0, 0, 0] == 2 and a.counts[1, 1, 1] == 1 and a.dropped == 1
    other = OccupancyMap(VoxelGrid([0, 0, 0], 0.2, (3, 2, 2)))
    with pytest.raises(GridError):
        a.merge(other)
    a.reset()
    assert a.total == 0 and a.dropped == 0 and a.frames == 0


def test_initial_counts_validated():
    grid = small_grid()
    with pytest.raises(GridError):
        OccupancyMap(grid, np.full(grid.shape, -1))
    with pytest.raises(GridError):
        OccupancyMap(grid, np.full(grid.shape, 0.5))
    with pytest.raises(GridError):
        OccupancyMap(grid, np.zeros((2, 2, 2)))
    assert OccupancyMap(grid, np.full(grid.shape, 3.0)).max_count == 3


def work_grid():
    return VoxelGrid([-0.6, -0.6, -1.0], 0.05, (30, 24, 40))


def skeleton_frames(n, seed=0):
    """Neutral skeletons with random heading, position and joint noise."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        s = neutral_skeleton(rng.normal(0, 0.1, 3), rng.uniform(-np.pi, np.pi))
        frames.append(s + rng.normal(0, 0.01, s.shape))
    return np.stack(frames)


def reference_point_loop(grid, points):
    """Eq. (1) one point at a time."""
    H = np.zeros(grid.shape, dtype=np.int64)
    dropped = 0
    for p in points.reshape(-1, 3):
        if np.isnan(p).any():
            continue
        ijk = np.floor((p - grid.origin) / grid.resolution).astype(int)
        if np.all(ijk >= 0) and np.all(ijk < grid.shape):
            H[tuple(ijk)] += 1
        else:
            dropped += 1
    return H, dropped


def test_add_skeletons_points_equals_per_point_reference():
    grid = work_grid()
    bm = BodyModel(BodyModelOptions(points_per_metre=15))
    frames = skeleton_frames(6)
    frames[:, :, 0] += 0.5          # push part of the body outside the grid
    om = OccupancyMap(grid)
    added, dropped = om.add_skeletons(frames, bm, 'points')
    H, ref_dropped = reference_point_loop(grid, bm.sample_points(frames))
    assert np.array_equal(om.counts, H)
    assert dropped == ref_dropped > 0
    assert added == H.sum()
    assert om.frames == 6


def test_add_skeletons_batch_equals_loop():
    grid = work_grid()
    bm = BodyModel()
    frames = skeleton_frames(40, seed=1)
    batch = OccupancyMap(grid)
    batch.add_skeletons(frames, bm)
    loop = OccupancyMap(grid)
    for f in frames:
        loop.add_skeletons(f, bm)
    assert np.array_equal(batch.counts, loop.counts)
    assert batch.dropped == loop.dropped and batch.frames == loop.frames == 40
    for mode in ('voxels_once',):
        b2, l2 = OccupancyMap(grid), OccupancyMap(grid)
        b2.add_skeletons(frames[:8], bm, mode)
        for f in frames[:8]:
            l2.add_skeletons(f, bm, mode)
        assert np.array_equal(b2.counts, l2.counts)


def test_missing_links_are_not_counted():
    grid = work_grid()
    bm = BodyModel()
    full = neutral_skeleton()
    part = full.copy()
    for side in ('left', 'right'):
        for j in ('hip', 'knee', 'ankle', 'foot'):
            part[JOINT_INDEX[f'{j}_{side}']] = np.nan
    a, b = OccupancyMap(grid), OccupancyMap(grid)
    na, da = a.add_skeletons(full, bm)
    nb, db = b.add_skeletons(part, bm)
    assert db == da == 0
    legs = sum(len(c) for ln, c in zip(bm.links, bm.link_coefficients)
               if ln.name.startswith(('hip_', 'thigh_', 'shank_', 'foot_')))
    assert na - nb == legs
    assert np.all(b.counts <= a.counts)


def brute_force_capsules(grid, a, b, radius):
    """Covered voxel centres of one frame, by testing every centre against every link."""
    c = grid.centers().reshape(-1, 3)
    covered = np.zeros(len(c), dtype=bool)
    for n in range(a.shape[0]):
        if np.isnan(a[n]).any() or np.isnan(b[n]).any():
            continue
        d = b[n] - a[n]
        dd = d @ d
        t = np.clip(((c - a[n]) @ d) / dd if dd > 0 else np.zeros(len(c)), 0, 1)
        dist = np.linalg.norm(c - a[n] - t[:, None] * d, axis=1)
        covered |= dist <= radius[n]
    return covered.reshape(grid.shape)


def test_voxels_once_is_exact_rasterization_and_at_most_once_per_frame():
    grid = work_grid()
    bm = BodyModel()
    frames = skeleton_frames(3, seed=2)
    om = OccupancyMap(grid)
    om.add_skeletons(frames, bm, 'voxels_once')
    assert om.max_count <= 3
    expected = np.zeros(grid.shape, dtype=np.int64)
    a, b, r = bm.cylinders(frames)
    for f in range(3):
        expected += brute_force_capsules(grid, a[f], b[f], r)
    assert np.array_equal(om.counts, expected)
    one = OccupancyMap(grid)
    one.add_skeletons(frames[0], bm, 'voxels_once')
    assert one.max_count == 1


def test_voxels_once_hand_computed_single_link():
    """One segment along x through voxel centres, radius 0.05 m on a 0.1 m grid."""
    grid = VoxelGrid([0, 0, 0], 0.1, (5, 3, 3))
    a = np.array([[[0.15, 0.15, 0.15]]])
    b = np.array([[[0.35, 0.15, 0.15]]])
    keys, outside = rasterize_capsules(grid, a, b, np.array([0.05]))
    ijk = np.stack(np.unravel_index(keys, grid.shape), axis=1)
    assert ijk.tolist() == [[1, 1, 1], [2, 1, 1], [3, 1, 1]] and outside == 0
    # radius 0.105: the 4 face neighbours of each axis voxel and the two end-cap voxels join
    keys, _ = rasterize_capsules(grid, a, b, np.array([0.105]))
    assert len(keys) == 3 * 5 + 2


def test_voxels_once_counts_outside_voxels_as_dropped():
    grid = VoxelGrid([0, 0, 0], 0.1, (3, 3, 3))
    a = np.array([[[0.15, 0.15, 0.15]]])
    b = np.array([[[0.55, 0.15, 0.15]]])      # centres at x = 0.15 .. 0.55: 2 inside, 3 out
    keys, outside = rasterize_capsules(grid, a, b, np.array([0.05]))
    assert len(keys) == 2 and outside == 3


def test_voxels_once_two_frames_same_voxel_count_twice():
    grid = VoxelGrid([0, 0, 0], 0.1, (3, 3, 3))
    a = np.array([[[0.15, 0.15, 0.15], [0.15, 0.15, 0.15]]] * 2)
    b = np.array([[[0.15, 0.15, 0.16], [0.16, 0.15, 0.15]]] * 2)   # two links, same voxel
    keys, _ = rasterize_capsules(grid, a, b, np.array([0.01, 0.01]))
    assert len(keys) == 2           # once per frame although two links cover it


def test_add_skeletons_rejects_bad_input():
    om = OccupancyMap(work_grid())
    with pytest.raises(ConfigError):
        om.add_skeletons(neutral_skeleton(), BodyModel(), mode='capsules')
    with pytest.raises(GridError):
        om.add_skeletons(np.zeros((2, 25, 3)), BodyModel())


def test_sparse_and_dense_update_paths_agree():
    """Few points on a big grid are counted by sorting, many by bincount: same result."""
    grid = VoxelGrid([0, 0, 0], 0.01, (50, 40, 30))
    rng = np.random.default_rng(5)
    for n in (7, 100, 100_000):
        pts = rng.uniform(-0.05, 0.55, (n, 3))
        pts[: n // 3] = pts[0]                     # repeated voxels
        om = OccupancyMap(grid)
        om.add_points(pts)
        H, dropped = reference_point_loop(grid, pts) if n < 1000 else (None, None)
        flat, inside = grid.flat_index(pts)
        ref = np.bincount(flat[inside], minlength=grid.size).reshape(grid.shape)
        assert np.array_equal(om.counts, ref)
        if H is not None:
            assert np.array_equal(H, ref) and dropped == om.dropped


def test_counts_saturate_at_the_int64_limit_instead_of_wrapping():
    from hacoll_ros.core.human.occupancy import COUNT_MAX
    H = np.zeros((3, 2, 2), dtype=np.int64)
    H[0, 0, 0] = COUNT_MAX - 1
    om = OccupancyMap(small_grid(), H)
    pts = np.array([[0.05, 0.05, 0.05]] * 3 + [[0.25, 0.15, 0.15]])
    assert om.add_points(pts) == (4, 0)
    assert om.counts[0, 0, 0] == COUNT_MAX and om.counts[2, 1, 1] == 1
    assert om.saturated_increments == 2
    other = om.copy()
    om.merge(other)                                  # COUNT_MAX + COUNT_MAX: clipped too
    assert om.counts[0, 0, 0] == COUNT_MAX and om.counts[2, 1, 1] == 2
    assert om.saturated_increments == 2 + 2 + COUNT_MAX
    assert om.counts.min() >= 0
    om.reset()
    assert om.saturated_increments == 0
    assert om.add_points(pts) == (4, 0) and om.counts[0, 0, 0] == 3


def test_counts_beyond_int64_refused():
    H = np.zeros((3, 2, 2), dtype=np.uint64)
    H[1, 1, 1] = np.iinfo(np.uint64).max
    with pytest.raises(GridError, match='2\\^63'):
        OccupancyMap(small_grid(), H)
    with pytest.raises(GridError, match='2\\^63'):
        OccupancyMap(small_grid(), H.astype(float))


def test_joint_coverage_counts_inside_outside_and_the_extent():
    from hacoll_ros.core.human.occupancy import JointCoverage
    grid = VoxelGrid(origin=np.zeros(3), shape=(10, 10, 10), resolution=0.1)
    cov = JointCoverage(grid)
    assert cov.total == 0 and cov.share_outside == 0.0 and not cov.off_grid
    assert cov.extent() == 'none'
    joints = np.array([[0.5, 0.5, 0.5], [0.2, 0.3, 0.4], [2.0, 0.5, 0.5], [np.nan, 0, 0]])
    cov.add(joints)
    assert (cov.inside, cov.outside) == (2, 1) and not cov.off_grid
    other = JointCoverage(grid)
    other.add(np.array([[0.5, 0.5, -3.0], [0.5, 5.0, 0.5]]))
    both = cov.copy()
    both.merge(other)
    assert (both.inside, both.outside) == (2, 3) and both.off_grid
    assert both.share_outside == pytest.approx(0.6)
    assert both.extent() == 'x [0.20, 2.00], y [0.30, 5.00], z [-3.00, 0.50]'
    assert '60.0% of the skeleton joints (3 of 5)' in both.message()
    assert 'the grid x [0.00, 1.00], y [0.00, 1.00], z [0.00, 1.00] m' in both.message()
    assert (cov.inside, cov.outside) == (2, 1)          # the copy is independent
    om = OccupancyMap(grid)
    om.add_skeletons(np.full((2, 32, 3), 0.55), BodyModel.default())
    assert om.joints.stats()['inside'] == 64 and om.copy().joints.inside == 64
    om.reset()
    assert om.joints.total == 0
