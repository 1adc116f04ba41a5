"""``hacoll build-map`` speed: raw CDR MarkerArray path vs the deserializing path, same run.

Reads the same bags both ways through :func:`hacoll_ros.commands.build_map.bag_messages` and
:func:`~hacoll_ros.commands.build_map.accumulate` (bag reading, decoding, ingestion and the
occupancy update, i.e. what ``hacoll build-map`` does short of writing the file), checks that
both give the same map, and prints messages/s of each and their ratio. A second line times only
reading + decoding (no ingestion, no occupancy update), where the difference comes from.

Run: ``python benchmarks/bench_build_map.py [BAG ...] [--repeat N]`` (default: the bundled
short-task bags).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hacoll_ros.commands.build_map import accumulate, bag_messages
from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.human.occupancy import OccupancyMap
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.human.skeleton import get_profile, SkeletonIngestor
from hacoll_ros.io.bags import RawBagMessage
from hacoll_ros.io.marker_cdr import bodies_from_marker_array_cdr
from hacoll_ros.io.skeleton_decode import decode_message


def build(paths: list[str], raw: bool, scene: Scene, body: BodyModel):
    """One build-map pass; returns (seconds, messages, map, summary)."""
    om = OccupancyMap(scene.grid)
    ing = SkeletonIngestor.from_scene(scene, get_profile('azure_kinect'))
    t0 = time.perf_counter()
    summary = accumulate(bag_messages(paths, raw=raw), om, ing, body)
    return time.perf_counter() - t0, summary.messages, om, summary


def read_decode(paths: list[str], raw: bool) -> tuple[float, int]:
    """Read and decode only; returns (seconds, messages)."""
    profile = get_profile('azure_kinect')
    n = 0
    t0 = time.perf_counter()
    for item in bag_messages(paths, raw=raw):
        if isinstance(item, RawBagMessage):
            bodies_from_marker_array_cdr(item.data, profile)
        else:
            decode_message(item.msg, profile)
        n += 1
    return time.perf_counter() - t0, n


def main() -> int:
    """Run the benchmark and print the numbers."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('bags', nargs='*', help='bags (default: bundled short-task bags)')
    parser.add_argument('--repeat', type=int, default=3, help='passes per path (best kept)')
    args = parser.parse_args()
    if args.bags:
        paths = list(args.bags)
    else:
        from hacoll_ros.sim.human_demos import trial_bags
        paths = [str(p) for p in trial_bags('short')]
    scene = Scene.load()
    body = BodyModel.load()
    build(paths[:1], True, scene, body)      # warm up imports and caches
    build(paths[:1], False, scene, body)
    best = {}
    for raw in (True, False) * args.repeat:
        dt, n, om, summary = build(paths, raw, scene, body)
        if raw not in best or dt < best[raw][0]:
            best[raw] = (dt, n, om, summary)
    (t_raw, n, om_raw, s_raw), (t_des, n_des, om_des, _) = best[True], best[False]
    same = n == n_des and np.array_equal(om_raw.counts, om_des.counts)
    print(f'{len(paths)} bag(s), {n} messages, {s_raw.skeletons_used} frames used, '
          f'{s_raw.raw_messages} read raw, {s_raw.raw_fallbacks} fallbacks; same map: {same}')
    print(f'build-map     raw {n / t_raw:9.0f} msg/s   deserialized {n / t_des:9.0f} msg/s   '
          f'ratio {t_des / t_raw:5.2f}x')
    rd = {raw: min(read_decode(paths, raw)[0] for _ in range(args.repeat))
          for raw in (True, False)}
    print(f'read+decode   raw {n / rd[True]:9.0f} msg/s   deserialized {n / rd[False]:9.0f} msg/s'
          f'   ratio {rd[False] / rd[True]:5.2f}x')
    return 0 if same else 1


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    raise SystemExit(main())
