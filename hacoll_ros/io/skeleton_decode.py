"""
Decode skeleton messages into :class:`~hacoll_ros.core.human.skeleton.DecodedBody` objects.

Duck-typed: works on rclpy messages and on messages deserialized by ``rosbags`` or
``mcap_ros2`` alike, since all use the ROS field names. Imports no rclpy.

- ``visualization_msgs/MarkerArray`` in the Azure Kinect driver's layout: one marker per joint,
  ``id = body_id * 100 + joint index`` (index in profile order), several bodies per message.
  Any marker type with a pose is accepted; markers with action DELETE (2) or DELETEALL (3)
  or a negative id are ignored, markers with a joint index beyond the profile are dropped,
  and a body with a marker id given twice is dropped whole (see :func:`group_markers`).
- ``geometry_msgs/PoseArray``: one body (id 0), poses in profile order. Fewer poses than the
  profile has joints leave the rest unprovided; extra poses are dropped and counted. A pose
  with a NaN coordinate marks its joint missing (the ingestor drops that joint only).

Only positions are read: marker and pose orientations are not used, so a degenerate or
overflowing quaternion there does not affect a body.

Every drop is counted in the optional ``stats`` mapping (keys :data:`DECODE_COUNTERS`). A
message with a header stamp whose ``nanosec`` is not below 1e9 (not a valid
``builtin_interfaces/Time``) is refused whole with :class:`InvalidStampError` and counted in
``invalid_stamp``. The fast CDR reader (:mod:`hacoll_ros.io.marker_cdr`) applies the same
rules and gives the same counts.

A profile with ``confidence_source: marker_alpha`` gets each joint's confidence from its
marker's ``color.a`` (mapped by the profile's levels) in ``DecodedBody.confidence``.
"""

from __future__ import annotations

import logging
from typing import Any, MutableMapping, Sequence

import numpy as np

from hacoll_ros.core.errors import SkeletonError
from hacoll_ros.core.human.skeleton import DecodedBody, SkeletonProfile

__all__ = ['DECODE_COUNTERS', 'DecodedBody', 'InvalidStampError', 'bodies_from_marker_array',
           'bodies_from_pose_array', 'check_nanosec', 'decode_message', 'group_markers',
           'stamp_to_ns']

_LOG = logging.getLogger(__name__)

DELETE = 2
DELETEALL = 3
JOINTS_PER_BODY_ID = 100
NANOSEC_PER_SEC = 1_000_000_000

#: Keys the decoders add to their ``stats`` mapping, and what each counts.
DECODE_COUNTERS = {
    'ignored_markers': 'markers with action DELETE/DELETEALL or a negative id',
    'joint_index_out_of_range': 'markers whose id % 100 is not a joint of the profile',
    'duplicate_markers': 'markers whose id appeared before in the same MarkerArray',
    'duplicate_bodies': 'bodies dropped whole because one of their marker ids appeared twice',
    'extra_poses': 'PoseArray poses beyond the number of joints of the profile',
    'invalid_stamp': 'messages refused: a header stamp with nanosec >= 1e9',
}


class InvalidStampError(SkeletonError):
    """A header stamp is not a valid ``builtin_interfaces/Time`` (``nanosec >= 1e9``)."""


def check_nanosec(nanosec: int, what: str,
                  stats: MutableMapping[str, int] | None = None) -> None:
    """
    Refuse a stamp whose ``nanosec`` is not below 1e9 (counted in ``invalid_stamp``).

    Raises
    ------
    InvalidStampError
        ``nanosec >= 1e9`` (``what`` names the header in the message).

    """
    if nanosec >= NANOSEC_PER_SEC:
        _count(stats, 'invalid_stamp')
        raise InvalidStampError(f'invalid header stamp in {what}: nanosec {nanosec} is not '
                                'below 1e9')


def stamp_to_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds (0 for a missing stamp)."""
    if stamp is None:
        return 0
    return int(getattr(stamp, 'sec', 0)) * 1_000_000_000 + int(getattr(stamp, 'nanosec', 0))


def _count(stats: MutableMapping[str, int] | None, key: str, n: int = 1) -> None:
    if stats is not None:
        stats[key] = stats.get(key, 0) + n


def group_markers(ids: Sequence[int], actions: Sequence[int], frame_ids: Sequence[str],
                  stamps_ns: Sequence[int], positions: np.ndarray, profile: SkeletonProfile,
                  stats: MutableMapping[str, int] | None = None,
                  confidence: Sequence[float] | None = None) -> list[DecodedBody]:
    """
    Group per-marker fields of an Azure-Kinect-style MarkerArray into bodies.

    The one grouping rule for every MarkerArray reader (rclpy/rosbags/mcap messages through
    :func:`bodies_from_marker_array`, raw CDR through
    :func:`hacoll_ros.io.marker_cdr.bodies_from_marker_array_cdr`). Work is O(N log N) in the
    number of markers (one sort), whatever the number of bodies.

    Parameters
    ----------
    ids, actions
        Marker ``id`` and ``action`` per marker, message order.
    frame_ids
        ``header.frame_id`` per marker.
    stamps_ns
        ``header.stamp`` per marker, integer nanoseconds.
    positions
        ``pose.position`` per marker, metres, shape (N, 3).
    profile
        Joint profile: ``id % 100`` indexes ``profile.joints``.
    stats
        Optional counters (see :data:`DECODE_COUNTERS`): ``ignored_markers`` (DELETE or
        DELETEALL, negative id), ``joint_index_out_of_range`` (markers whose ``id % 100`` is
        not a joint of the profile; the rest of the body is kept), ``duplicate_markers``
        (markers whose id appeared before in the message) and ``duplicate_bodies`` (bodies
        dropped whole because of them: which copy is the true joint cannot be known, and
        two tracker bodies under one id - e.g. a copy 50 m away - must not be published as
        one).
    confidence
        Optional raw confidence per marker (``color.a``), mapped by
        :meth:`~hacoll_ros.core.human.skeleton.SkeletonProfile.confidence_from_raw`; joints without
        a marker get 0.

    Returns
    -------
    list of DecodedBody
        One per body id (``id // 100``) without duplicate markers, sorted by body id; stamp
        and frame of the body's first marker; a body whose markers disagree on ``frame_id``
        gets ``'<mixed>'``.

    """
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    n = ids.size
    if n == 0:
        return []
    actions = np.asarray(actions, dtype=np.int64).reshape(-1)
    positions = np.asarray(positions, dtype=float).reshape(n, 3)
    conf_all = (None if confidence is None else
                profile.confidence_from_raw(np.asarray(confidence, dtype=float).reshape(n)))
    J = profile.num_joints
    body_of, joint_of = np.divmod(ids, JOINTS_PER_BODY_ID)
    keep = (actions != DELETE) & (actions != DELETEALL) & (ids >= 0)
    if not keep.all():
        _count(stats, 'ignored_markers', n - int(np.count_nonzero(keep)))
    beyond = keep & (joint_of >= J)
    if beyond.any():
        _count(stats, 'joint_index_out_of_range', int(np.count_nonzero(beyond)))
        keep &= ~beyond
    kept = np.flatnonzero(keep)
    if kept.size == 0:
        return []
    # Body-major order, message order within a body (stable sort): one pass gives every
    # body's markers as a contiguous run.
    order = kept[np.argsort(body_of[kept], kind='stable')]
    bodies = body_of[order]
    joints = joint_of[order]
    starts = np.flatnonzero(np.concatenate(([True], bodies[1:] != bodies[:-1])))
    sizes = np.diff(np.append(starts, order.size))
    run = np.repeat(np.arange(starts.size), sizes)          # body index of each marker
    key = run * J + joints
    sorted_key = np.sort(key)
    dup = sorted_key[1:] == sorted_key[:-1]
    bad = np.zeros(starts.size, dtype=bool)
    if dup.any():
        _count(stats, 'duplicate_markers', int(np.count_nonzero(dup)))
        bad[sorted_key[1:][dup] // J] = True
        _count(stats, 'duplicate_bodies', int(np.count_nonzero(bad)))
    mixed = np.zeros(starts.size, dtype=bool)
    frames = list(frame_ids)
    if len(set(frames)) > 1:
        codes: dict[str, int] = {}
        code = np.fromiter((codes.setdefault(f, len(codes)) for f in frames), dtype=np.int64,
                           count=len(frames))[order]
        mixed = np.minimum.reduceat(code, starts) != np.maximum.reduceat(code, starts)
    pos = np.full((starts.size, J, 3), np.nan)
    prov = np.zeros((starts.size, J), dtype=bool)
    pos[run, joints] = positions[order]
    prov[run, joints] = True
    first = order[starts]                                   # first marker of each body
    out = []
    conf = None
    if conf_all is not None:
        conf = np.zeros((starts.size, J))
        conf[run, joints] = conf_all[order]
    for b in np.flatnonzero(~bad).tolist():
        i0 = int(first[b])
        frame = '<mixed>' if mixed[b] else str(frames[i0])
        out.append(DecodedBody(int(bodies[starts[b]]), frame, int(stamps_ns[i0]), pos[b],
                               prov[b], None if conf is None else conf[b]))
    return out


def bodies_from_marker_array(msg: Any, profile: SkeletonProfile,
                             stats: MutableMapping[str, int] | None = None
                             ) -> list[DecodedBody]:
    """
    Bodies of an Azure-Kinect-style MarkerArray, sorted by body id.

    Parameters
    ----------
    msg
        A ``visualization_msgs/MarkerArray`` (anything with ``markers``).
    profile
        Joint profile: the marker's ``id % 100`` indexes ``profile.joints``.
    stats
        Optional counters (:data:`DECODE_COUNTERS`).

    Returns
    -------
    list of DecodedBody
        One per body id; a body whose markers disagree on ``frame_id`` gets the frame_id
        ``'<mixed>'`` (so the ingestor rejects it as a wrong frame). See
        :func:`group_markers`.

    Raises
    ------
    InvalidStampError
        A marker's header stamp has ``nanosec >= 1e9``.

    """
    markers = getattr(msg, 'markers', None) or ()
    ids, actions, frames, stamps, positions, alphas = [], [], [], [], [], []
    want_alpha = profile.confidence_source == 'marker_alpha'
    for k, marker in enumerate(markers):
        ids.append(int(getattr(marker, 'id', -1)))
        actions.append(int(getattr(marker, 'action', 0)))
        header = getattr(marker, 'header', None)
        frames.append(str(getattr(header, 'frame_id', '')))
        stamp = getattr(header, 'stamp', None)
        check_nanosec(int(getattr(stamp, 'nanosec', 0)), f'marker {k}', stats)
        stamps.append(stamp_to_ns(stamp))
        p = marker.pose.position
        positions.append((float(p.x), float(p.y), float(p.z)))
        if want_alpha:
            alphas.append(float(getattr(getattr(marker, 'color', None), 'a', np.nan)))
    if not ids:
        return []
    return group_markers(ids, actions, frames, stamps, np.array(positions, dtype=float),
                         profile, stats, alphas if want_alpha else None)


def bodies_from_pose_array(msg: Any, profile: SkeletonProfile,
                           stats: MutableMapping[str, int] | None = None
                           ) -> list[DecodedBody]:
    """
    Decode the one body (id 0) of a PoseArray whose poses are the joints in profile order.

    An empty PoseArray gives no body. Missing trailing poses are unprovided joints; extra
    poses are dropped and counted in ``stats['extra_poses']`` (the body is kept). A header
    stamp with ``nanosec >= 1e9`` raises :class:`InvalidStampError` (``invalid_stamp``).
    """
    header_stamp = getattr(getattr(msg, 'header', None), 'stamp', None)
    check_nanosec(int(getattr(header_stamp, 'nanosec', 0)), 'the PoseArray header', stats)
    poses = list(getattr(msg, 'poses', None) or ())
    if not poses:
        return []
    J = profile.num_joints
    if len(poses) > J:
        _count(stats, 'extra_poses', len(poses) - J)
        poses = poses[:J]
    pos = np.full((J, 3), np.nan)
    prov = np.zeros(J, dtype=bool)
    for k, pose in enumerate(poses):
        p = pose.position
        pos[k] = (float(p.x), float(p.y), float(p.z))
        prov[k] = True
    header = getattr(msg, 'header', None)
    return [DecodedBody(0, str(getattr(header, 'frame_id', '')),
                        stamp_to_ns(getattr(header, 'stamp', None)), pos, prov)]


def decode_message(msg: Any, profile: SkeletonProfile,
                   stats: MutableMapping[str, int] | None = None) -> list[DecodedBody]:
    """Decode a MarkerArray (has ``markers``) or a PoseArray (has ``poses``)."""
    if hasattr(msg, 'markers'):
        return bodies_from_marker_array(msg, profile, stats)
    if hasattr(msg, 'poses'):
        return bodies_from_pose_array(msg, profile, stats)
    raise SkeletonError(f'cannot decode skeletons from {type(msg).__name__}: '
                        'expected a MarkerArray or a PoseArray')
