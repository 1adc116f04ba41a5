"""``hacoll costmap``: cost layers of eqs. (2)-(7) from an occupancy map (MAP.npz -> COST.npz)."""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from hacoll_ros.commands.flags import add_deprecated_config, add_scene_argument
from hacoll_ros.core.cost_layers import MODES, CostLayerOptions, build_cost_layers
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.scene import Scene

HELP = 'compute the cost layers (occ, sdf, sdfH, pencost, obstacle, cost) of a MAP.npz'

_LOG = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the arguments of ``hacoll costmap``."""
    parser.add_argument('map', metavar='MAP.npz', help='occupancy map from hacoll build-map')
    parser.add_argument('--mode', choices=MODES, default='occ_sdf',
                        help='occ: cost = occH + obstacle (eq. 6); occ_sdf: cost = pencost + '
                             'obstacle (eq. 7)')
    parser.add_argument('-o', '--output', required=True, metavar='COST.npz',
                        help='output cost layers')
    add_scene_argument(parser, 'scene file with the static obstacles; default '
                               'config/scene.yaml')
    add_deprecated_config(parser, '--scene', 'scene')
    parser.add_argument('--empty-value', type=float, default=0.9,
                        help='stand-in count of unvisited voxels in eq. (2) (default 0.9)')
    parser.add_argument('--occupied-min-count', type=int, default=1,
                        help='H >= this count is the human-occupied region of the sdf')


def run(args: argparse.Namespace) -> int:
    """Run ``hacoll costmap``."""
    from hacoll_ros.io.maps import load_map, save_cost_layers
    occupancy = load_map(args.map)
    scene = Scene.load(args.scene)
    if scene.frame != occupancy.grid.frame:
        raise ConfigError(f'map frame {occupancy.grid.frame!r} differs from the scene frame '
                          f'{scene.frame!r}: obstacles cannot be placed')
    options = CostLayerOptions(mode=args.mode, empty_value=args.empty_value,
                               occupied_min_count=args.occupied_min_count)
    t0 = time.perf_counter()
    layers = build_cost_layers(occupancy.counts, occupancy.grid, scene.obstacles, options)
    dt = time.perf_counter() - t0
    save_cost_layers(args.output, layers)
    occupied = int(np.count_nonzero(occupancy.counts >= options.occupied_min_count))
    print(f'grid {occupancy.grid.shape} at {occupancy.grid.resolution} m in '
          f'{occupancy.grid.frame}; maxH {occupancy.max_count}; {occupied} occupied voxels')
    print(f'mode {layers.mode}: cost in [{layers.cost.min():.4f}, {layers.cost.max():.4f}], '
          f'sdf in [{layers.sdf.min():.4f}, {layers.sdf.max():.4f}] m, '
          f'{int(layers.obstacle.sum())} obstacle voxels; built in {dt * 1e3:.1f} ms')
    print(f'wrote {args.output}')
    return 0
