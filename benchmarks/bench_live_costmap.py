"""One live update of costmap_publisher's cost map on the bundled scene grid.

The node with ``layers: [penetration, obstacles, live_human]`` redraws the live bodies of
``human/skeleton`` (at most ``live_rate`` times a second). Measured in the same run, on the
bundled ``config/scene.yaml`` grid (64 x 80 x 48 voxels) with an accumulated H and two people:

- **live update**: what the node does for a change of the live bodies alone: decode the
  skeleton cloud, update the bodies, ``LayeredCostmap.update(live_humans=...)`` (only
  ``live_human`` is recomputed, then the combination), and encode the two published clouds
  (``human/costmap_grid`` and ``human/costmap_cloud``).
- **baseline: full rebuild**: the same frame with every layer recomputed (the signed distance
  of H, eqs. 2-5 and the obstacles) - what a node that did not cache the historical layers
  would pay per frame.
- **rasterize**: the live layer alone (each link measured in its own box) against measuring
  every voxel centre of the grid (the layer's first form); their voxels are compared.

Prints medians and ratios; no target is asserted. Run:
``python benchmarks/bench_live_costmap.py [--repeat R]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time

import numpy as np

from hacoll_ros.core.maps.cost_layers import CostLayerOptions, LayeredCostmap
from hacoll_ros.core.maps.layers.live_human import LiveHumans, rasterize, segment_distances
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.ros.conversions import (checked_skeleton_frame, costmap_threshold_cloud,
                                        skeletons_to_cloud)
from hacoll_ros.ros.costmap_msg import costmap_to_grid_cloud

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_costmap import synthetic_counts  # noqa: E402 - sibling benchmark: the same H
from support.people import standing_person  # noqa: E402  (the tests' person)

LAYERS = ('penetration', 'obstacles', 'live_human')


def rasterize_every_voxel(humans: LiveHumans, grid) -> np.ndarray:
    """Return the live voxels measured the straightforward way: every centre, every link."""
    caps = humans.capsules()
    centres = grid.centers().reshape(-1, 3)
    inside = np.zeros(centres.shape[0], dtype=bool)
    reach = (caps.radius + caps.protective)[None]
    for lo in range(0, centres.shape[0], 65536):
        d = segment_distances(centres[lo:lo + 65536], caps.a, caps.b)
        inside[lo:lo + 65536] = np.any(d <= reach, axis=1)
    return inside.reshape(grid.shape)


def timed(fn, repeat: int) -> float:
    """Median wall time of ``repeat`` calls, s."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    """Run the benchmark and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=15)
    args = parser.parse_args()
    scene = Scene.load()
    grid = scene.grid
    H = synthetic_counts(grid, np.random.default_rng(0))
    layered = LayeredCostmap(grid, CostLayerOptions(layers=LAYERS), scene.obstacles,
                             scene.keepout)
    humans = LiveHumans()
    layered.context.set('live_humans', humans)
    layered.update(H=H)
    people = {1: standing_person([0.9, 0.9, -0.2], [0.2, 0.2], [0.3, 0.4, 0.3], reach=0.6),
              2: standing_person([-0.4, 1.2, -0.2], [0.2, 0.2])}
    frame = [0]

    def skeleton_frame():
        frame[0] += 1
        shift = np.array([0.002 * (frame[0] % 50), 0.0, 0.0])
        msg = skeletons_to_cloud({k: v + shift for k, v in people.items()}, grid.frame,
                                 frame[0] * 33_000_000)
        bodies, stamp_ns = checked_skeleton_frame(msg, grid.frame)
        humans.update(bodies, stamp_ns * 1e-9, frame[0] / 30.0)

    def publish(costmap):
        costmap_to_grid_cloud(costmap, 0, layered.label)
        costmap_threshold_cloud(costmap, 0.5, 0)

    def live_update():
        skeleton_frame()
        layered.update(live_humans=humans)
        assert layered.last_updated == ('live_human',)
        publish(layered.cost_map())

    def full_rebuild():
        skeleton_frame()
        layered.update(H=H, obstacles=scene.obstacles, live_humans=humans)
        assert set(layered.last_updated) == set(LAYERS)
        publish(layered.cost_map())

    live_update()
    full_rebuild()                                                  # warm up
    t_live = timed(live_update, args.repeat)
    t_full = timed(full_rebuild, args.repeat)
    t_raster = timed(lambda: rasterize(humans, grid, 2.0), args.repeat)
    t_every = timed(lambda: rasterize_every_voxel(humans, grid), max(3, args.repeat // 3))
    t_publish = timed(lambda: publish(layered.cost_map()), args.repeat)
    known = rasterize(humans, grid, 2.0)[1]
    same = np.array_equal(known, rasterize_every_voxel(humans, grid))
    print(f'grid {grid.shape} at {grid.resolution} m ({grid.size} voxels), '
          f'{int(np.count_nonzero(H))} voxels with H > 0, {len(humans)} people, '
          f'{int(known.sum())} live voxels')
    print(f'live update (decode, live_human, combine, encode): {t_live * 1e3:7.1f} ms')
    print(f'baseline, every layer recomputed per frame:        {t_full * 1e3:7.1f} ms  '
          f'-> live update {t_full / t_live:.2f}x faster')
    print(f'  of which encoding the two published clouds:      {t_publish * 1e3:7.1f} ms')
    print(f'rasterize, each link in its box:                   {t_raster * 1e3:7.1f} ms')
    print(f'rasterize, every voxel centre (reference):         {t_every * 1e3:7.1f} ms  '
          f'-> {t_every / t_raster:.2f}x; same voxels: {same}')
    if not same:
        print('warning: the windowed rasterization differs from the reference')


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    main()
