"""
``hacoll build-map``: accumulate the occupancy map H (eq. 1) from skeleton bags.

MarkerArray topics recorded with the Jazzy definition (the bag's type hash is the one of
``visualization_msgs/msg/MarkerArray`` in ROS 2 Jazzy) are read as serialized bytes and decoded
with the fast CDR reader :func:`hacoll_ros.io.marker_cdr.bodies_from_marker_array_cdr` (same
bodies as the deserialized path, several times faster); a message the fast reader refuses is
deserialized (rosbags, Jazzy types) and decoded the ordinary way, and counted
(``raw_fallbacks``). PoseArray topics, MarkerArray topics recorded with another definition (or
without a type hash) and ``--deserialize`` go through the deserializing bag reader.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field
import heapq
import json
import logging
import sys
from typing import Any, Iterable

import numpy as np

from hacoll_ros.core.body_model import BodyModel
from hacoll_ros.commands.flags import add_deprecated_config, add_scene_argument
from hacoll_ros.core.errors import ConfigError, SkeletonError
from hacoll_ros.core.occupancy import MODES, OccupancyMap
from hacoll_ros.core.scene import Scene
from hacoll_ros.core.skeleton import (BUILTIN_PROFILES, RejectReason, SkeletonCheckOptions,
                                      SkeletonIngestor, SkeletonProfile, get_profile)
from hacoll_ros.io.marker_cdr import bodies_from_marker_array_cdr, MarkerCdrError
from hacoll_ros.io.skeleton_decode import decode_message

HELP = 'accumulate the human occupancy map H (MAP.npz) from rosbag2 skeleton recordings'

_LOG = logging.getLogger(__name__)

#: Message types build-map decodes (any topic of these types, unless --topic is given).
SKELETON_TYPES = ('visualization_msgs/msg/MarkerArray', 'geometry_msgs/msg/PoseArray')
MARKER_ARRAY = SKELETON_TYPES[0]

#: Skeletons buffered before a vectorized occupancy update.
FLUSH_FRAMES = 512

#: build-map refuses to write when one rejection reason took at least this share of bodies.
MAX_REJECTED_SHARE = 0.95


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


@dataclass
class BuildMapSummary:
    """Counters of one build-map run."""

    messages: int = 0
    skeletons_used: int = 0
    empty_messages: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    points_added: int = 0
    points_dropped: int = 0
    decode_stats: dict[str, int] = field(default_factory=dict)
    undecodable_messages: int = 0
    raw_messages: int = 0
    raw_fallbacks: int = 0
    frames_seen: dict[str, int] = field(default_factory=dict)
    wrong_frames: dict[str, int] = field(default_factory=dict)
    expected_frames: tuple[str, ...] = ()

    def lines(self) -> list[str]:
        """Human-readable summary lines."""
        rej = ', '.join(f'{k} {v}' for k, v in sorted(self.rejected.items()) if v) or 'none'
        out = [f'messages read: {self.messages}',
               f'skeleton frames used: {self.skeletons_used}',
               f'frames rejected: {sum(self.rejected.values())} ({rej})',
               f'messages without bodies: {self.empty_messages}',
               f'occupancy increments: {self.points_added}',
               f'points dropped outside the grid: {self.points_dropped}']
        if self.wrong_frames:
            seen = ', '.join(f'{f!r} {n}' for f, n in sorted(self.wrong_frames.items()))
            out.append(f'bodies in frames no camera declares: {seen} (expected '
                       f'{", ".join(map(repr, self.expected_frames))})')
        if self.undecodable_messages:
            out.append(f'messages that are not skeletons: {self.undecodable_messages}')
        if self.raw_fallbacks:
            out.append(f'MarkerArrays the fast reader refused (deserialized instead): '
                       f'{self.raw_fallbacks}')
        for k, v in sorted(self.decode_stats.items()):
            out.append(f'{k.replace("_", " ")}: {v}')
        return out


def accumulate(messages: Iterable[Any], occupancy: OccupancyMap, ingestor: SkeletonIngestor,
               body_model: BodyModel, mode: str = 'points',
               summary: BuildMapSummary | None = None) -> BuildMapSummary:
    """
    Decode, ingest and accumulate skeleton messages into ``occupancy``.

    Parameters
    ----------
    messages
        Deserialized MarkerArray / PoseArray messages (or objects with a ``msg`` attribute,
        like :class:`hacoll_ros.io.bags.BagMessage`) and serialized MarkerArrays
        (:class:`hacoll_ros.io.bags.RawBagMessage` of type ``MarkerArray``, read with the
        fast CDR reader; one it refuses is deserialized and counted in ``raw_fallbacks``).
    occupancy
        The map to update (in the ingestor's workspace frame).
    ingestor
        Frame check, canonical mapping, camera extrinsic and validity checks.
    body_model
        Body model whose sample points are counted.
    mode
        ``points`` or ``voxels_once``.
    summary
        Counters to continue; a new one by default.

    Returns
    -------
    BuildMapSummary

    """
    summary = summary if summary is not None else BuildMapSummary()
    buffer: list[np.ndarray] = []

    def flush() -> None:
        if buffer:
            added, dropped = occupancy.add_skeletons(np.stack(buffer), body_model, mode)
            summary.points_added += added
            summary.points_dropped += dropped
            buffer.clear()

    from hacoll_ros.io.bags import RawBagMessage

    for item in messages:
        summary.messages += 1
        try:
            if isinstance(item, RawBagMessage):
                bodies = _decode_raw(item, ingestor.profile, summary)
            else:
                msg = getattr(item, 'msg', item)
                bodies = decode_message(msg, ingestor.profile, summary.decode_stats)
        except ConfigError:
            raise
        except Exception as exc:  # noqa: BLE001 - a malformed message is counted, not fatal
            summary.undecodable_messages += 1
            _LOG.debug('cannot decode a %s: %s', getattr(item, 'msgtype', type(item).__name__),
                       exc)
            continue
        for skel in ingestor.ingest(bodies):
            buffer.append(skel.joints)
        if len(buffer) >= FLUSH_FRAMES:
            flush()
    flush()
    stats = ingestor.stats
    summary.skeletons_used = stats.accepted
    summary.empty_messages = stats.empty_messages
    summary.rejected = dict(stats.rejected)
    summary.frames_seen = dict(stats.frames_seen)
    summary.wrong_frames = dict(stats.wrong_frames)
    summary.expected_frames = ingestor.expected_frames
    return summary


def _decode_raw(item: Any, profile: SkeletonProfile, summary: BuildMapSummary) -> list:
    """Bodies of a serialized MarkerArray: fast reader, else rosbags deserialization."""
    if item.msgtype != MARKER_ARRAY:
        raise ConfigError(f'only {MARKER_ARRAY} is read raw, not {item.msgtype}')
    try:
        bodies = bodies_from_marker_array_cdr(item.data, profile, summary.decode_stats)
    except MarkerCdrError as exc:
        summary.raw_fallbacks += 1
        _LOG.debug('fast reader refused a MarkerArray (%s); deserializing it', exc)
        msg = _jazzy_store().deserialize_cdr(item.data, item.msgtype)
        return decode_message(msg, profile, summary.decode_stats)
    summary.raw_messages += 1
    return bodies


_STORE: list[Any] = []


def _jazzy_store():
    """Return the rosbags type store of ROS 2 Jazzy (built once)."""
    if not _STORE:
        from rosbags.typesys import get_typestore, Stores
        _STORE.append(get_typestore(Stores.ROS2_JAZZY))
    return _STORE[0]


def jazzy_marker_array_hash() -> str:
    """RIHS01 type hash of the Jazzy ``visualization_msgs/msg/MarkerArray``."""
    return _jazzy_store().hash_rihs01(MARKER_ARRAY)


def raw_topics(info: Any, topics: Iterable[str]) -> list[str]:
    """
    Those of ``topics`` of a :class:`~hacoll_ros.io.bags.BagInfo` build-map reads raw.

    A MarkerArray topic whose recorded type hash is Jazzy's: the layout the fast CDR reader
    knows. A missing hash (older recorders) or another one goes through deserialization.
    """
    want = jazzy_marker_array_hash()
    out = []
    for t in topics:
        ti = info.topic_info.get(t)
        if info.topics[t][0] == MARKER_ARRAY and ti is not None and ti.type_hash == want:
            out.append(t)
    return out


def bag_messages(paths: list[str], topics: list[str] | None = None, progress: bool = False,
                 raw: bool = True):
    """
    Yield skeleton messages of the bags in log-time order, with a tqdm bar on stderr.

    With ``raw``, the topics :func:`raw_topics` picks come as
    :class:`~hacoll_ros.io.bags.RawBagMessage`, the others as deserialized
    :class:`~hacoll_ros.io.bags.BagMessage`.
    """
    from hacoll_ros.io import bags

    selected: list[tuple[str, list[str], list[str]]] = []
    total = 0
    for path in paths:
        info = bags.bag_info(path)
        if topics:
            wanted = [t for t in info.topics if t in topics or t.lstrip('/') in
                      {x.lstrip('/') for x in topics}]
        else:
            wanted = [t for t, (mt, _) in info.topics.items() if mt in SKELETON_TYPES]
        if not wanted:
            listing = ', '.join(f'{t} ({mt})' for t, (mt, _) in info.topics.items()) or 'none'
            if topics:
                raise ConfigError(f'{path} has no topic {", ".join(topics)} (its topics: '
                                  f'{listing})')
            raise ConfigError(f'{path} has no skeleton topic ({" or ".join(SKELETON_TYPES)}; '
                              f'its topics: {listing}); pick one with --topic')
        total += sum(info.topics[t][1] for t in wanted)
        fast = raw_topics(info, wanted) if raw else []
        slow = [t for t in wanted if t not in fast]
        for t in slow:
            if raw and info.topics[t][0] == MARKER_ARRAY:
                _LOG.info('%s: %s is not recorded with the Jazzy MarkerArray type hash; '
                          'deserializing it', path, t)
        selected.append((path, fast, slow))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total, unit='msg', file=sys.stderr, desc='build-map')
    try:
        for path, fast, slow in selected:
            reports = []
            streams = []
            if fast:
                reports.append(bags.BagReadReport())
                streams.append(bags.read_raw_messages(path, fast, reports[-1]))
            if slow:
                reports.append(bags.BagReadReport())
                streams.append(bags.read_messages(path, slow, reports[-1]))
            merged = (heapq.merge(*streams, key=lambda m: m.log_time_ns) if len(streams) > 1
                      else streams[0] if streams else ())
            for bm in merged:
                if bar is not None:
                    bar.update(1)
                yield bm
            for report in reports:
                if not report.ok:
                    _LOG.warning('%s: %s', path, report.summary())
    finally:
        if bar is not None:
            bar.close()


def refusal(summary: BuildMapSummary, ingestor: SkeletonIngestor,
            max_rejected_share: float | None = MAX_REJECTED_SHARE) -> str | None:
    """
    Why a map built from these counters cannot be right, or ``None`` when it may be written.

    Refused: no message at all; no body accepted; or (unless ``max_rejected_share`` is
    ``None``) one rejection reason took at least ``max_rejected_share`` of the bodies. The
    reason says what was seen against what was expected (:func:`rejection_detail`).
    """
    if summary.messages == 0:
        return 'the bags hold no skeleton message'
    rejected = {k: v for k, v in summary.rejected.items() if v}
    bodies = summary.skeletons_used + sum(rejected.values())
    if bodies == 0:
        return (f'no body in {summary.messages} messages ({summary.empty_messages} without '
                f'bodies, {summary.undecodable_messages} not decodable as skeletons)')
    top = max(rejected, key=rejected.get) if rejected else None
    share = rejected[top] / bodies if top else 0.0
    beyond = summary.decode_stats.get('joint_index_out_of_range', 0)
    if summary.skeletons_used == 0:
        head = f'no skeleton frame was accepted: all {bodies} bodies were rejected ' \
               f'({", ".join(f"{k} {v}" for k, v in sorted(rejected.items()))})'
    elif max_rejected_share is not None and share >= max_rejected_share:
        head = (f'{rejected[top]} of {bodies} bodies ({share:.1%}, threshold '
                f'{max_rejected_share:.0%}) were rejected {top}; --allow-rejections writes the '
                'map anyway')
    elif max_rejected_share is not None and beyond >= summary.skeletons_used:
        # A source with more joints than the profile (e.g. Azure Kinect read as openni) can
        # give bodies that pass every check: on average a marker per accepted body whose
        # joint index the profile does not have means the profile is not the source's.
        return (f'{beyond} markers had a joint index beyond the profile '
                f'{ingestor.profile.name} ({ingestor.profile.num_joints} joints) against '
                f'{summary.skeletons_used} accepted bodies: the profile does not match the '
                f'source; is --profile right? ({_profile_counts()}); --allow-rejections '
                'writes the map anyway')
    else:
        return None
    return f'{head}. {rejection_detail(top, summary, ingestor)}'


def _profile_counts() -> str:
    return ', '.join(f'{n} {p.num_joints}' for n, p in BUILTIN_PROFILES.items())


def rejection_detail(reason: str | None, summary: BuildMapSummary,
                     ingestor: SkeletonIngestor) -> str:
    """Say what was seen against what was expected, for the rejection ``reason``."""
    stats = ingestor.stats
    if reason == RejectReason.WRONG_FRAME.value:
        return (f'{ingestor.wrong_frame_detail()}; declare the sensor in the scene\'s '
                '`cameras:` (or give --scene)')
    if reason in (RejectReason.MISSING_JOINTS.value, RejectReason.BONE_LENGTH.value):
        hist = stats.joints_seen.get(reason, {})
        seen = ', '.join(f'{n} joints ({c} bodies)' for n, c in
                         sorted(hist.items(), key=lambda kv: -kv[1])[:3]) or 'unknown'
        beyond = summary.decode_stats.get('joint_index_out_of_range', 0)
        extra = f'; {beyond} markers had a joint index beyond the profile' if beyond else ''
        return (f'bodies provided {seen}{extra}; the profile {ingestor.profile.name} has '
                f'{ingestor.profile.num_joints} joints; is --profile right? '
                f'({_profile_counts()}); '
                f'required joints: {", ".join(ingestor.check.required_joints)}')
    if reason == RejectReason.NON_FINITE.value:
        after = stats.outside_limit_after_transform
        return (f'NaN/inf or |coordinate| > {ingestor.check.max_abs_coordinate} m '
                f'({after} only after the camera transform: check the scene\'s camera '
                'extrinsic and --max-abs-coordinate)')
    if reason == RejectReason.OUTSIDE_GRID.value:
        return 'no joint inside the scene grid: check the camera extrinsic and the grid'
    return f'frames seen: {dict(stats.frames_seen)}' if reason else ''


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
    from hacoll_ros.io.maps import save_map
    save_map(args.output, occupancy, bags=json.dumps([str(b) for b in args.bags]),
             profile=profile.name, mode=args.mode,
             summary=json.dumps({'skeletons_used': summary.skeletons_used,
                                 'rejected': summary.rejected,
                                 'empty_messages': summary.empty_messages,
                                 'points_dropped': summary.points_dropped,
                                 'frames_seen': ingestor.stats.frames_seen}))
    print(f'max count: {occupancy.max_count}; wrote {args.output}')
    return 0
