"""The planner-facing cost map on the wire: old dense x y z cost cloud against hacoll_grid=1.

For the bundled scene's grid (64 x 80 x 48) and a 100^3 grid, measures in the same run

- bytes: the CDR-serialized message (what DDS carries and rosbag2 stores), and per voxel;
- encode ms: CostMap -> message -> serialized bytes (``costmap_to_cloud`` /
  ``costmap_to_grid_cloud`` + ``rclpy.serialization.serialize_message``);
- decode ms: bytes -> message -> CostMap checked against the scene grid
  (``deserialize_message`` + ``cloud_to_costmap(expected=)`` / ``decode_costmap(expected=)``),

and prints new/old ratios. Both decode to the same float32 costs (checked).

Run: ``python benchmarks/bench_costmap_msg.py [--repeat R]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2

from hacoll_ros.core.maps.cost_layers import build_cost_layers
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.ros.conversions import cloud_to_costmap, costmap_to_cloud
from hacoll_ros.ros.costmap_msg import costmap_to_grid_cloud, decode_costmap


def _median_ms(fn, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)), out


def _human(grid: VoxelGrid, rng: np.random.Generator) -> np.ndarray:
    c = grid.centers()
    mu = grid.origin + 0.5 * (grid.upper - grid.origin)
    H = 300 * np.exp(-np.sum((c - mu) ** 2, axis=-1) / (2 * 0.15 ** 2))
    return np.floor(H * rng.uniform(0.5, 1.0, grid.shape)).astype(np.int64)


def bench(grid: VoxelGrid, obstacles, repeat: int) -> dict:
    """Return bytes and median encode/decode ms of both formats on ``grid``."""
    cm = build_cost_layers(_human(grid, np.random.default_rng(0)), grid, obstacles).cost_map()
    out = {}
    for name, encode, decode in (
            ('old dense x y z cost', lambda: serialize_message(costmap_to_cloud(cm, 1)),
             lambda b: cloud_to_costmap(deserialize_message(b, PointCloud2), expected=grid)),
            ('new hacoll_grid=1', lambda: serialize_message(
                costmap_to_grid_cloud(cm, 1, 'penetration,obstacles')),
             lambda b: decode_costmap(deserialize_message(b, PointCloud2), expected=grid))):
        enc_ms, raw = _median_ms(encode, repeat)
        dec_ms, back = _median_ms(lambda: decode(raw), repeat)
        np.testing.assert_array_equal(back.values, cm.values.astype(np.float32))
        out[name] = {'bytes': len(raw), 'per_voxel': len(raw) / grid.size,
                     'encode_ms': enc_ms, 'decode_ms': dec_ms}
    return out


def main() -> int:
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=5)
    args = parser.parse_args()
    scene = Scene.load()
    cube = VoxelGrid([-1.0, -1.0, -0.5], 0.02, (100, 100, 100), scene.frame)
    for label, grid in (('bundled scene', scene.grid), ('100^3', cube)):
        res = bench(grid, scene.obstacles, args.repeat)
        print(f'{label}: grid {grid.shape} = {grid.size} voxels')
        print(f'  {"format":22s} {"bytes":>10s} {"B/voxel":>8s} {"encode ms":>10s} '
              f'{"decode ms":>10s}')
        for name, r in res.items():
            print(f'  {name:22s} {r["bytes"]:10d} {r["per_voxel"]:8.3f} {r["encode_ms"]:10.2f} '
                  f'{r["decode_ms"]:10.2f}')
        old, new = res['old dense x y z cost'], res['new hacoll_grid=1']
        print(f'  ratio new/old: bytes {new["bytes"] / old["bytes"]:.3f}, encode '
              f'{new["encode_ms"] / old["encode_ms"]:.3f}, decode '
              f'{new["decode_ms"] / old["decode_ms"]:.3f}')
    return 0


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    raise SystemExit(main())
