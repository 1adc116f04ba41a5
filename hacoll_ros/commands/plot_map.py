"""
``hacoll plot-map``: PNG slices of occH, sdfH and pencost (the paper's Fig. 3).

The drawing is :mod:`hacoll_ros.evaluation.map_plots`; this module parses flags and builds the
layers.
"""

from __future__ import annotations

import argparse

from hacoll_ros.commands.flags import add_scene_argument
from hacoll_ros.core.maps.cost_layers import CostLayerOptions, build_cost_layers
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.evaluation.map_plots import (  # noqa: F401 - re-exported
    AXES, plot_layers, PLOTTED, slice_indices)

HELP = 'plot slices of occH, sdfH and pencost of a MAP.npz as PNG files (paper Fig. 3)'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the arguments of ``hacoll plot-map``."""
    parser.add_argument('map', metavar='MAP.npz', help='occupancy map from hacoll build-map')
    parser.add_argument('-o', '--output', required=True, metavar='DIR',
                        help='directory for occH.png, sdfH.png and pencost.png')
    add_scene_argument(parser, 'scene file whose static obstacles enter the layers (its frame '
                               'must be the map\'s); default: none, human layers only')
    parser.add_argument('--axis', choices=sorted(AXES), default='z',
                        help='slice normal (default z: horizontal layers)')
    parser.add_argument('--slices', type=int, default=6,
                        help='number of slices, spread over the occupied region (default 6)')
    parser.add_argument('--occupied-min-count', type=int, default=1,
                        help='H >= this count is the human-occupied region of the sdf')


def run(args: argparse.Namespace) -> int:
    """Run ``hacoll plot-map``."""
    from hacoll_ros.io.maps import load_map
    occupancy = load_map(args.map)
    obstacles = None
    if args.scene is not None:
        from hacoll_ros.core.maps.scene import Scene
        scene = Scene.load(args.scene)
        if scene.frame != occupancy.grid.frame:
            raise ConfigError(f'map frame {occupancy.grid.frame!r} differs from the scene '
                              f'frame {scene.frame!r} of {args.scene}')
        obstacles = scene.obstacles
    layers = build_cost_layers(occupancy.counts, occupancy.grid, obstacles,
                               CostLayerOptions(occupied_min_count=args.occupied_min_count))
    for path in plot_layers(layers, occupancy.counts, args.output, args.axis, args.slices):
        print(f'wrote {path}')
    return 0
