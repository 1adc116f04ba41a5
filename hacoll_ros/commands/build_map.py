"""
``hacoll build-map``: accumulate the occupancy map H (eq. 1) from skeleton bags.

The command parses its flags, prints the counters and writes MAP.npz; the map building itself
(bag reading, the fast MarkerArray path, accumulation, refusal) is
:mod:`hacoll_ros.io.map_builder`, whose public names this module re-exports.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from typing import Any

from hacoll_ros.commands.flags import add_deprecated_config, add_scene_argument
from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.errors import SkeletonError
from hacoll_ros.core.human.occupancy import MODES, OccupancyMap
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.human.skeleton import (get_profile, SkeletonCheckOptions, SkeletonIngestor,
                                            SkeletonProfile)
from hacoll_ros.io.map_builder import (  # noqa: F401 - re-exported: the command's public API
    accumulate, bag_messages, BuildMapSummary, FLUSH_FRAMES, jazzy_marker_array_hash,
    MARKER_ARRAY, MAX_REJECTED_SHARE, off_grid_warning, raw_topics, refusal, rejection_detail,
    SKELETON_TYPES)

HELP = 'accumulate the human occupancy map H (MAP.npz) from rosbag2 skeleton recordings'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the arguments of ``hacoll build-map``."""
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='rosbag2 bag directory or bare .mcap / .db3 file')
    parser.add_argument('-o', '--output', required=True, metavar='MAP.npz',
                        help='output occupancy map')
    add_scene_argument(parser, 'scene file (grid, camera extrinsics); default '
                               'config/scene.yaml')
    add_deprecated_config(parser, '--scene', 'scene')
    parser.add_argument('--topic', action='append', default=None, metavar='T',
                        help='skeleton topic (repeatable); default every MarkerArray and '
                             'PoseArray topic')
    parser.add_argument('--profile', default='azure_kinect',
                        help='joint profile: azure_kinect, kinect_v2, openni or a YAML file')
    parser.add_argument('--mode', choices=MODES, default='points',
                        help='points: eq. (1), every sample point counts; voxels_once: each '
                             'voxel at most once per frame')
    parser.add_argument('--body-model', default=None, metavar='YAML',
                        help='body model config; default config/body_model.yaml')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.add_argument('--deserialize', action='store_true',
                        help='deserialize every message instead of reading MarkerArray bytes '
                             'with the fast CDR reader (same result, slower)')
    parser.add_argument('--max-rejected-share', type=_share, default=MAX_REJECTED_SHARE,
                        metavar='FRACTION',
                        help='refuse to write the map when one rejection reason took at least '
                             f'this share of the bodies (default {MAX_REJECTED_SHARE})')
    parser.add_argument('--allow-rejections', action='store_true',
                        help='write the map whatever share of bodies was rejected (a map '
                             'without any accepted frame is still refused)')
    parser.add_argument('--strict', action='store_true',
                        help='refuse to write the map when most skeleton joints fall outside '
                             'the grid (otherwise a warning)')
    add_check_arguments(parser)


def _share(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float('nan')
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f'must be a fraction in (0, 1], got {text!r}')
    return value


#: Help of the skeleton-check flags (a SkeletonCheckOptions field's ``metadata['help']`` wins).
CHECK_HELP = {
    'required_joints': 'canonical joints a body must provide, comma separated',
    'min_bone_length': 'shortest plausible bone, m',
    'max_bone_length': 'longest plausible bone, m',
    'max_abs_coordinate': 'largest plausible |coordinate| of a joint, m (checked in camera '
                          'and in workspace coordinates)',
}

#: Ingestor options beside SkeletonCheckOptions that skeleton_ingest exposes as parameters.
INGESTOR_CHECKS = ('reject_outside_grid',)


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _sequence_of(cast):
    def parse(text: str) -> tuple:
        try:
            return tuple(cast(v) for v in str(text).replace(',', ' ').split())
        except ValueError:
            raise argparse.ArgumentTypeError(f'not a list of {cast.__name__}: {text!r}') \
                from None
    return parse


def check_fields() -> tuple[dataclasses.Field, ...]:
    """Return the :class:`SkeletonCheckOptions` fields that are build-map flags (all public)."""
    return tuple(f for f in dataclasses.fields(SkeletonCheckOptions)
                 if f.init and not f.name.startswith('_'))


def add_check_arguments(parser: argparse.ArgumentParser) -> None:
    """
    One flag per :class:`SkeletonCheckOptions` field, generated from the dataclass.

    ``--min-bone-length`` for ``min_bone_length`` and so on (dest ``check_<name>``, default
    ``None`` = the dataclass default); a new field becomes a flag without editing build-map.
    Also ``--reject-outside-grid`` (:data:`INGESTOR_CHECKS`).
    """
    group = parser.add_argument_group('skeleton checks (as the skeleton_ingest parameters)')
    for f in check_fields():
        default = _field_default(f)
        text = f.metadata.get('help') or CHECK_HELP.get(f.name) or f.name.replace('_', ' ')
        kwargs: dict[str, Any] = {'dest': f'check_{f.name}', 'default': None}
        if isinstance(default, bool):
            kwargs['action'] = argparse.BooleanOptionalAction
        elif isinstance(default, (int, float)):
            kwargs['type'] = type(default)
            kwargs['metavar'] = 'X'
        elif isinstance(default, (tuple, list)):
            cast = type(default[0]) if default else str
            kwargs['type'] = _sequence_of(cast)
            kwargs['metavar'] = 'A,B,..'
            default = ','.join(str(v) for v in default)
        else:
            kwargs['metavar'] = 'V'
        group.add_argument(f'--{f.name.replace("_", "-")}',
                           help=f'{text} (default {default})', **kwargs)
    group.add_argument('--reject-outside-grid', action='store_true',
                       help='reject bodies with no joint inside the grid (counted '
                            'outside_grid)')


def check_options(args: argparse.Namespace) -> SkeletonCheckOptions:
    """:class:`SkeletonCheckOptions` from the flags :func:`add_check_arguments` declared."""
    given = {f.name: getattr(args, f'check_{f.name}') for f in check_fields()
             if getattr(args, f'check_{f.name}', None) is not None}
    return SkeletonCheckOptions(**given)


def run(args: argparse.Namespace) -> int:
    """Run ``hacoll build-map`` (refuses to write a map that cannot be right, see refusal)."""
    scene = Scene.load(args.scene)
    profile: SkeletonProfile = get_profile(args.profile)
    body_model = BodyModel.load(args.body_model)
    ingestor = SkeletonIngestor.from_scene(scene, profile, check_options(args),
                                           use_grid=args.reject_outside_grid)
    occupancy = OccupancyMap(scene.grid)
    # The fast CDR reader has no marker colour: a profile that declares a confidence
    # (color.a) is read through the deserializing path, or every body would be no_confidence.
    raw = not (args.deserialize or profile.has_confidence)
    summary = accumulate(bag_messages(list(args.bags), args.topic, not args.no_progress,
                                      raw=raw),
                         occupancy, ingestor, body_model, args.mode)
    for line in summary.lines():
        print(line)
    stats = ingestor.stats
    drops = ', '.join(f'{k} {v}' for k, v in sorted(stats.joints_dropped.items()) if v)
    if drops:
        print(f'single joints dropped (their bodies kept): {drops}')
    if stats.track_resets or stats.tracks_expired:
        print(f'speed tracks reset (stamps went backwards): {stats.track_resets}; '
              f'forgotten: {stats.tracks_expired}')
    why = refusal(summary, ingestor, None if args.allow_rejections else args.max_rejected_share)
    if why is not None:
        raise SkeletonError(f'{why}; {args.output} not written')
    off_grid = off_grid_warning(occupancy)
    if off_grid is not None:
        if args.strict:
            raise SkeletonError(f'{off_grid}; --strict: {args.output} not written')
        print(f'build-map: warning: {off_grid}; the map is written anyway (--strict refuses '
              'it)', file=sys.stderr)
    from hacoll_ros.io.maps import save_map
    save_map(args.output, occupancy, bags=json.dumps([str(b) for b in args.bags]),
             profile=profile.name, mode=args.mode,
             summary=json.dumps({'skeletons_used': summary.skeletons_used,
                                 'rejected': summary.rejected,
                                 'empty_messages': summary.empty_messages,
                                 'points_dropped': summary.points_dropped,
                                 'joints': summary.joints,
                                 'frames_seen': ingestor.stats.frames_seen}))
    print(f'max count: {occupancy.max_count}; wrote {args.output}')
    return 0
