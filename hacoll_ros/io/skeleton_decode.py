"""
Decode skeleton messages into :class:`~hacoll_ros.core.skeleton.DecodedBody` objects.

Duck-typed: works on rclpy messages and on messages deserialized by ``rosbags`` or
``mcap_ros2`` alike, since all use the ROS field names. Imports no rclpy.

- ``visualization_msgs/MarkerArray`` in the Azure Kinect driver's layout: one marker per joint,
  ``id = body_id * 100 + joint index`` (index in profile order), several bodies per message.
  Any marker type with a pose is accepted; markers with action DELETE (2) or DELETEALL (3),
  a negative id or a joint index beyond the profile are ignored (and counted in ``stats``).
- ``geometry_msgs/PoseArray``: one body (id 0), poses in profile order. Fewer poses than the
  profile has joints leave the rest unprovided; extra poses are ignored and counted. A pose
  with a NaN coordinate marks its joint missing (the ingestor drops that joint only).

A profile with ``confidence_source: marker_alpha`` gets each joint's confidence from its
marker's ``color.a`` (mapped by the profile's levels) in ``DecodedBody.confidence``.
"""

from __future__ import annotations

import logging
from typing import Any, MutableMapping, Sequence

import numpy as np

from hacoll_ros.core.errors import SkeletonError
from hacoll_ros.core.skeleton import DecodedBody, SkeletonProfile

__all__ = ['DecodedBody', 'bodies_from_marker_array', 'bodies_from_pose_array',
           'decode_message', 'group_markers', 'stamp_to_ns']

_LOG = logging.getLogger(__name__)

DELETE = 2
DELETEALL = 3
JOINTS_PER_BODY_ID = 100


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
    :func:`hacoll_ros.io.marker_cdr.bodies_from_marker_array_cdr`).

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
        Optional counters, incremented for ``ignored_markers`` (DELETE/DELETEALL, negative id,
        joint index beyond the profile) and ``duplicate_markers`` (a body/joint seen before:
        the first one wins).
    confidence
        Optional raw confidence per marker (``color.a``), mapped by
        :meth:`~hacoll_ros.core.skeleton.SkeletonProfile.confidence_from_raw`; joints without a
        marker get 0.

    Returns
    -------
    list of DecodedBody
        One per body id (``id // 100``), sorted by body id; stamp and frame of the body's first
        marker; a body whose markers disagree on ``frame_id`` gets ``'<mixed>'``.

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
    keep = (actions != DELETE) & (actions != DELETEALL) & (ids >= 0) & (joint_of < J)
    kept = np.flatnonzero(keep)
    if kept.size < n:
        _count(stats, 'ignored_markers', n - int(kept.size))
    if kept.size == 0:
        return []
    _, first = np.unique(ids[kept], return_index=True)
    if first.size < kept.size:
        _count(stats, 'duplicate_markers', int(kept.size - first.size))
    chosen = kept[first]                       # first marker of each (body, joint)
    kept_bodies = body_of[kept]
    uniq_bodies, body_first = np.unique(kept_bodies, return_index=True)
    one_frame = len(set(frame_ids)) == 1
    out = []
    for body_id, f in zip(uniq_bodies.tolist(), body_first.tolist()):
        i0 = int(kept[f])
        frame = str(frame_ids[i0])
        if not one_frame and any(frame_ids[i] != frame
                                 for i in kept[kept_bodies == body_id].tolist()):
            frame = '<mixed>'
        mine = chosen[body_of[chosen] == body_id]
        joints = joint_of[mine]
        pos = np.full((J, 3), np.nan)
        prov = np.zeros(J, dtype=bool)
        pos[joints] = positions[mine]
        prov[joints] = True
        conf = None
        if conf_all is not None:
            conf = np.zeros(J)
            conf[joints] = conf_all[mine]
        out.append(DecodedBody(int(body_id), frame, int(stamps_ns[i0]), pos, prov, conf))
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
        Optional counters, incremented for ``ignored_markers`` and ``duplicate_markers``.

    Returns
    -------
    list of DecodedBody
        One per body id; a body whose markers disagree on ``frame_id`` gets the frame_id
        ``'<mixed>'`` (so the ingestor rejects it as a wrong frame). See
        :func:`group_markers`.

    """
    markers = getattr(msg, 'markers', None) or ()
    ids, actions, frames, stamps, positions, alphas = [], [], [], [], [], []
    want_alpha = profile.confidence_source == 'marker_alpha'
    for marker in markers:
        ids.append(int(getattr(marker, 'id', -1)))
        actions.append(int(getattr(marker, 'action', 0)))
        header = getattr(marker, 'header', None)
        frames.append(str(getattr(header, 'frame_id', '')))
        stamps.append(stamp_to_ns(getattr(header, 'stamp', None)))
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
    poses are ignored and counted in ``stats['ignored_poses']``.
    """
    poses = list(getattr(msg, 'poses', None) or ())
    if not poses:
        return []
    J = profile.num_joints
    if len(poses) > J:
        _count(stats, 'ignored_poses', len(poses) - J)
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
