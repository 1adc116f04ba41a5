"""``hacoll costmap``: cost layers of eqs. (2)-(7) from an occupancy map (MAP.npz -> COST.npz)."""

from __future__ import annotations

import argparse
import logging
import time
from typing import Any

import numpy as np

from hacoll_ros.commands.flags import add_deprecated_config, add_scene_argument
from hacoll_ros.core.maps.cost_layers import MODES, CostLayerOptions, build_cost_layers
from hacoll_ros.core.config import load_yaml_mapping
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.layers import available_layers
from hacoll_ros.core.maps.scene import Scene

HELP = 'compute the cost layers (occ, sdf, sdfH, pencost, obstacle, cost) of a MAP.npz'

_LOG = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the arguments of ``hacoll costmap``."""
    parser.add_argument('map', metavar='MAP.npz', help='occupancy map from hacoll build-map')
    parser.add_argument('--mode', choices=MODES, default=None,
                        help='occ: cost = occH + obstacle (eq. 6); occ_sdf: cost = pencost + '
                             'obstacle (eq. 7) (default; the presets of --layers)')
    parser.add_argument('--layers', default=None, metavar='LIST|FILE.yaml',
                        help='cost layers, combined in order: comma-separated name[:rule'
                             '[:weight]] (rule add|max|overwrite), e.g. '
                             '"penetration,obstacles,keepout:max:2", a preset (occ, occ_sdf) or '
                             'a YAML file with a layers: list (config/cost_layers.yaml); '
                             f'available: {", ".join(available_layers())}')
    parser.add_argument('-o', '--output', required=True, metavar='COST.npz',
                        help='output cost layers')
    add_scene_argument(parser, 'scene file with the static obstacles; default '
                               'config/scene.yaml')
    add_deprecated_config(parser, '--scene', 'scene')
    parser.add_argument('--empty-value', type=float, default=0.9,
                        help='stand-in count of unvisited voxels in eq. (2) (default 0.9)')
    parser.add_argument('--occupied-min-count', type=int, default=1,
                        help='H >= this count is the human-occupied region of the sdf')


def read_layers_arg(value: str | None) -> Any:
    """
    Return the ``--layers`` value: ``()``, the list string, or a YAML file's ``layers`` list.

    The file holds ``layers: [...]`` at the top or under ``cost_layers:`` (entries: strings
    or ``{name, rule, weight, module, ...options}`` mappings).
    """
    if value is None:
        return ()
    if not value.strip().lower().endswith(('.yaml', '.yml')):
        return value
    cfg = load_yaml_mapping(value, 'layers file')
    cfg = cfg.get('cost_layers', cfg)
    if not isinstance(cfg, dict) or 'layers' not in cfg:
        raise ConfigError(f'layers file {value} has no layers: list')
    unknown = sorted(set(cfg) - {'layers'})
    if unknown:
        raise ConfigError(f'layers file {value}: unknown keys {unknown}')
    if not isinstance(cfg['layers'], list) or not cfg['layers']:
        raise ConfigError(f'layers file {value}: layers must be a non-empty list')
    return cfg['layers']


def run(args: argparse.Namespace) -> int:
    """Run ``hacoll costmap``."""
    from hacoll_ros.io.maps import load_map, save_cost_layers
    occupancy = load_map(args.map)
    scene = Scene.load(args.scene)
    if scene.frame != occupancy.grid.frame:
        raise ConfigError(f'map frame {occupancy.grid.frame!r} differs from the scene frame '
                          f'{scene.frame!r}: obstacles cannot be placed')
    if args.mode is not None and args.layers is not None:
        raise ConfigError('give --mode (a preset) or --layers, not both')
    options = CostLayerOptions(mode=args.mode or 'occ_sdf',
                               layers=read_layers_arg(args.layers),
                               empty_value=args.empty_value,
                               occupied_min_count=args.occupied_min_count)
    t0 = time.perf_counter()
    layers = build_cost_layers(occupancy.counts, occupancy.grid, scene.obstacles, options,
                               keepout=scene.keepout)
    dt = time.perf_counter() - t0
    save_cost_layers(args.output, layers)
    occupied = int(np.count_nonzero(occupancy.counts >= options.occupied_min_count))
    print(f'grid {occupancy.grid.shape} at {occupancy.grid.resolution} m in '
          f'{occupancy.grid.frame}; maxH {occupancy.max_count}; {occupied} occupied voxels')
    print(f'layers {layers.layers} (mode {layers.mode}): cost in [{layers.cost.min():.4f}, '
          f'{layers.cost.max():.4f}], '
          f'sdf in [{layers.sdf.min():.4f}, {layers.sdf.max():.4f}] m, '
          f'{int(layers.obstacle.sum())} obstacle voxels; built in {dt * 1e3:.1f} ms')
    print(f'wrote {args.output}')
    return 0
