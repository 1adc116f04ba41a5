"""Full cost-map rebuild (occ, sdf, sdfH, pencost, obstacle, cost) on a 100^3 grid.

Prints the time of ``build_cost_layers`` (eqs. 2-7; the ``edt`` signed distance, a lookup-table
occH, separable obstacle rasterization) beside a straightforward numpy/scipy reference measured
in the same run (two scipy EDTs, ``np.log`` over the grid, ``ObstacleSet.rasterize`` over all
voxel centres), and the largest difference between the two. Target on a 2-core machine:
<= 50 ms.

Run: ``python benchmarks/bench_costmap.py [--size N] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy import ndimage

from hacoll_ros.core.maps.cost_layers import CostLayerOptions, build_cost_layers, obstacle_layer
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.maps.scene import Scene


def synthetic_counts(grid: VoxelGrid, rng: np.random.Generator) -> np.ndarray:
    """Make counts like an accumulated person: a few overlapping Gaussian blobs of visits."""
    c = grid.centers()
    H = np.zeros(grid.shape)
    for _ in range(6):
        mu = grid.origin + rng.uniform(0.3, 0.7, 3) * (grid.upper - grid.origin)
        sigma = rng.uniform(0.08, 0.2)
        H += 400 * np.exp(-np.sum((c - mu) ** 2, axis=-1) / (2 * sigma ** 2))
    H = np.floor(H * rng.uniform(0.5, 1.0, grid.shape))
    return H.astype(np.int64)


def reference(H: np.ndarray, grid: VoxelGrid, obstacles, mode: str = 'occ_sdf') -> dict:
    """Compute the cost layers the straightforward way."""
    max_h = H.max()
    occ = np.where(H > 0, np.log(H + 1.0), np.log(0.9 + 1.0)) / np.log(max_h + 1.0)
    occupied = H >= 1
    res = grid.resolution
    d_out = ndimage.distance_transform_edt(~occupied, sampling=res)
    d_in = ndimage.distance_transform_edt(occupied, sampling=res)
    sdf = np.where(occupied, -(d_in - res / 2), d_out - res / 2)
    sdfH = (np.arctan(sdf.max()) - np.arctan(sdf)) / (np.arctan(sdf.max())
                                                      - np.arctan(sdf.min()))
    pencost = occ * sdfH
    obstacle = obstacles.rasterize(grid)
    cost = (pencost if mode == 'occ_sdf' else occ) + obstacle
    return {'occ': occ, 'sdf': sdf, 'sdfH': sdfH, 'pencost': pencost, 'obstacle': obstacle,
            'cost': cost}


def timed(fn, repeat: int) -> tuple[float, object]:
    """Median wall time of ``repeat`` calls (seconds) and the last result."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def main() -> None:
    """Run the benchmark and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--size', type=int, default=100)
    parser.add_argument('--repeat', type=int, default=7)
    args = parser.parse_args()
    scene = Scene.load()
    n = args.size
    res = 1.6 / n
    grid = VoxelGrid(scene.grid.origin, res, (n, n, n), scene.frame)
    H = synthetic_counts(grid, np.random.default_rng(0))
    opts = CostLayerOptions(mode='occ_sdf')
    occupied = int(np.count_nonzero(H))
    print(f'grid {grid.shape} at {res:.4f} m, {occupied} occupied voxels '
          f'({100 * occupied / grid.size:.1f} %), maxH {int(H.max())}, '
          f'{len(scene.obstacles)} obstacles')
    build_cost_layers(H, grid, scene.obstacles, opts)                     # warm up
    t_full, layers = timed(lambda: build_cost_layers(H, grid, scene.obstacles, opts),
                           args.repeat)
    obstacle = obstacle_layer(scene.obstacles, grid)
    t_cached, _ = timed(lambda: build_cost_layers(H, grid, None, opts, obstacle=obstacle),
                        args.repeat)
    t_ref, ref = timed(lambda: reference(H, grid, scene.obstacles), max(1, args.repeat // 2))
    diff = max(float(np.max(np.abs(getattr(layers, k) - v))) for k, v in ref.items())
    print(f'build_cost_layers, full rebuild:      {t_full * 1e3:7.1f} ms  (target <= 50 ms)')
    print(f'build_cost_layers, obstacles cached:  {t_cached * 1e3:7.1f} ms')
    print(f'straightforward scipy reference:      {t_ref * 1e3:7.1f} ms')
    print(f'speed-up: {t_ref / t_full:.2f}x (full), {t_ref / t_cached:.2f}x (cached); '
          f'largest difference to the reference: {diff:.2e}')
    if not math.isfinite(diff):
        print('warning: non-finite difference')


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    main()
