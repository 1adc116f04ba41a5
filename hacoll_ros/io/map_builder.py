"""
Skeleton bags -> the occupancy map H (eq. 1): read, decode, ingest and accumulate.

The offline map building behind ``hacoll build-map`` and ``hacoll evaluate`` (no rclpy, no
argparse): :func:`bag_messages` yields the skeleton messages of rosbag2 bags in log-time order,
:func:`accumulate` decodes, checks and adds them to an
:class:`~hacoll_ros.core.human.occupancy.OccupancyMap` and counts what it drops in a
:class:`BuildMapSummary`, :func:`refusal` says why a map built from those counters cannot be
right, :func:`off_grid_warning` says when most skeleton joints fell outside the grid (a
camera extrinsic that puts the person elsewhere: the map is then nearly empty).

MarkerArray topics recorded with the Jazzy definition (the bag's type hash is the one of
``visualization_msgs/msg/MarkerArray`` in ROS 2 Jazzy) are read as serialized bytes and decoded
with the fast CDR reader :func:`hacoll_ros.io.marker_cdr.bodies_from_marker_array_cdr` (same
bodies as the deserialized path, several times faster); a message the fast reader refuses is
deserialized (rosbags, Jazzy types) and decoded the ordinary way, and counted
(``raw_fallbacks``). PoseArray topics, MarkerArray topics recorded with another definition (or
without a type hash) and ``raw=False`` go through the deserializing bag reader.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import heapq
import logging
import sys
from typing import Any, Iterable

import numpy as np

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.human.occupancy import OccupancyMap, OFF_GRID_WARN_SHARE
from hacoll_ros.core.human.skeleton import (BUILTIN_PROFILES, RejectReason, SkeletonIngestor,
                                            SkeletonProfile)
from hacoll_ros.io.marker_cdr import bodies_from_marker_array_cdr, MarkerCdrError
from hacoll_ros.io.skeleton_decode import decode_message

_LOG = logging.getLogger(__name__)

#: Message types build-map decodes (any topic of these types, unless --topic is given).
SKELETON_TYPES = ('visualization_msgs/msg/MarkerArray', 'geometry_msgs/msg/PoseArray')
MARKER_ARRAY = SKELETON_TYPES[0]

#: Skeletons buffered before a vectorized occupancy update.
FLUSH_FRAMES = 512

#: build-map refuses to write when one rejection reason took at least this share of bodies.
MAX_REJECTED_SHARE = 0.95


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
    #: :meth:`~hacoll_ros.core.human.occupancy.JointCoverage.stats` of the accepted frames' joints.
    joints: dict[str, Any] = field(default_factory=dict)

    def lines(self) -> list[str]:
        """Human-readable summary lines."""
        rej = ', '.join(f'{k} {v}' for k, v in sorted(self.rejected.items()) if v) or 'none'
        out = [f'messages read: {self.messages}',
               f'skeleton frames used: {self.skeletons_used}',
               f'frames rejected: {sum(self.rejected.values())} ({rej})',
               f'messages without bodies: {self.empty_messages}',
               f'occupancy increments: {self.points_added}',
               f'points dropped outside the grid: {self.points_dropped}']
        if self.joints:
            j = self.joints
            out.append(f'skeleton joints outside the grid: {j["outside"]} of '
                       f'{j["inside"] + j["outside"]} ({j["outside_share"]:.1%}); joints span '
                       f'{j["extent"]} m, the grid {j["grid"]} m')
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
    summary.joints = occupancy.joints.stats()
    return summary


def off_grid_warning(occupancy: OccupancyMap) -> str | None:
    """
    Say that most skeleton joints fell outside the grid, or ``None``.

    More than :data:`~hacoll_ros.core.human.occupancy.OFF_GRID_WARN_SHARE` of the finite joints of
    the accumulated frames: the text names the share and the joints' extent against the grid's.
    """
    joints = occupancy.joints
    if not joints.off_grid:
        return None
    return (f'{joints.message()} (more than {OFF_GRID_WARN_SHARE:.0%} outside: the map is '
            'nearly empty)')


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
