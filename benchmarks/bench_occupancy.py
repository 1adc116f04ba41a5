"""Occupancy accumulation speed (eq. 1) for 32-joint skeletons: batched core vs a plain loop.

Prints frames/s of ``OccupancyMap.add_skeletons`` (modes ``points`` and ``voxels_once``) on the
bundled scene grid, beside a straightforward per-point Python loop measured in the same run, and
checks that both give the same counts. Target on a 2-core machine: >= 10,000 frames/s.

Run: ``python benchmarks/bench_occupancy.py [--frames N] [--reference-frames M]``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.human.occupancy import OccupancyMap
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.human.skeleton import neutral_skeleton


def make_frames(scene: Scene, count: int, rng: np.random.Generator) -> np.ndarray:
    """Skeletons of a person swaying at the scene's work position (32 joints each)."""
    human = scene.human
    base = np.array([human.stand_xy[0], human.stand_xy[1], human.floor_z + 0.95])
    out = np.empty((count, 32, 3))
    for k in range(count):
        s = neutral_skeleton(base + rng.normal(0, 0.05, 3),
                             human.facing_yaw + rng.normal(0, 0.2))
        out[k] = s + rng.normal(0, 0.01, s.shape)
    return out


def reference_loop(grid, body_model: BodyModel, frames: np.ndarray) -> np.ndarray:
    """Eq. (1) the straightforward way: every sample point computed and counted in Python."""
    H = np.zeros(grid.shape, dtype=np.int64)
    nx, ny, nz = grid.shape
    ox, oy, oz = (float(v) for v in grid.origin)
    res = grid.resolution
    for skel in frames:
        a, d, u, v = body_model.axis_frames(skel)
        for n, coef in enumerate(body_model.link_coefficients):
            ax, ay, az = a[0, n]
            if math.isnan(ax) or math.isnan(d[0, n, 0]):
                continue
            dx, dy, dz = d[0, n]
            ux, uy, uz = u[0, n]
            vx, vy, vz = v[0, n]
            for t, c, s in coef:
                px = ax + t * dx + c * ux + s * vx
                py = ay + t * dy + c * uy + s * vy
                pz = az + t * dz + c * uz + s * vz
                i = math.floor((px - ox) / res)
                j = math.floor((py - oy) / res)
                k = math.floor((pz - oz) / res)
                if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
                    H[i, j, k] += 1
    return H


def timed(fn, repeat: int = 3) -> float:
    """Best wall time of ``repeat`` calls, seconds."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    """Run the benchmark and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=int, default=20000)
    parser.add_argument('--reference-frames', type=int, default=20)
    args = parser.parse_args()
    scene = Scene.load()
    body_model = BodyModel.load()
    rng = np.random.default_rng(0)
    frames = make_frames(scene, args.frames, rng)
    ref_frames = frames[:args.reference_frames]
    print(f'grid {scene.grid.shape} at {scene.grid.resolution} m; body model: '
          f'{body_model.num_links} links, {body_model.num_points} sample points per frame')

    def batched(mode, data):
        om = OccupancyMap(scene.grid)
        om.add_skeletons(data, body_model, mode)
        return om

    t_pts = timed(lambda: batched('points', frames))
    n_once = min(len(frames), 2000)
    t_once = timed(lambda: batched('voxels_once', frames[:n_once]), repeat=2)
    t_ref = timed(lambda: reference_loop(scene.grid, body_model, ref_frames), repeat=1)
    same = np.array_equal(batched('points', ref_frames).counts,
                          reference_loop(scene.grid, body_model, ref_frames))
    fps_pts = len(frames) / t_pts
    fps_ref = len(ref_frames) / t_ref
    print(f'points mode (eq. 1), batched: {fps_pts:10.0f} frames/s  '
          f'({len(frames)} frames in {t_pts * 1e3:.0f} ms; target >= 10000)')
    print(f'voxels_once mode, batched:    {n_once / t_once:10.0f} frames/s  '
          f'({n_once} frames in {t_once * 1e3:.0f} ms)')
    print(f'per-point Python loop:        {fps_ref:10.1f} frames/s  '
          f'({len(ref_frames)} frames in {t_ref * 1e3:.0f} ms)')
    print(f'speed-up points/loop: {fps_pts / fps_ref:.0f}x; identical counts: {same}')


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    main()
