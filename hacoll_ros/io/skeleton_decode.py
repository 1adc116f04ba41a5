"""Decode skeleton messages into :class:`~hacoll_ros.core.skeleton.DecodedBody` objects.

Duck-typed: works on rclpy messages and on messages deserialized by ``rosbags`` or
``mcap_ros2`` alike, since all use the ROS field names. Imports no rclpy.

- ``visualization_msgs/MarkerArray`` in the Azure Kinect driver's layout: one marker per joint,
  ``id = body_id * 100 + joint index`` (index in profile order), several bodies per message.
  Any marker type with a pose is accepted; markers with action DELETE (2) or DELETEALL (3),
  a negative id or a joint index beyond the profile are ignored (and counted in ``stats``).
- ``geometry_msgs/PoseArray``: one body (id 0), poses in profile order. Fewer poses than the
  profile has joints leave the rest unprovided; extra poses are ignored and counted.
"""

from __future__ import annotations

import logging
from typing import Any, MutableMapping

import numpy as np

from hacoll_ros.core.errors import SkeletonError
from hacoll_ros.core.skeleton import DecodedBody, SkeletonProfile

__all__ = ['DecodedBody', 'bodies_from_marker_array', 'bodies_from_pose_array',
           'decode_message', 'stamp_to_ns']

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


def bodies_from_marker_array(msg: Any, profile: SkeletonProfile,
                             stats: MutableMapping[str, int] | None = None
                             ) -> list[DecodedBody]:
    """Bodies of an Azure-Kinect-style MarkerArray, sorted by body id.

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
        ``'<mixed>'`` (so the ingestor rejects it as a wrong frame).

    """
    J = profile.num_joints
    bodies: dict[int, dict[str, Any]] = {}
    for marker in getattr(msg, 'markers', None) or ():
        action = int(getattr(marker, 'action', 0))
        mid = int(getattr(marker, 'id', -1))
        if action in (DELETE, DELETEALL) or mid < 0:
            _count(stats, 'ignored_markers')
            continue
        body_id, joint = divmod(mid, JOINTS_PER_BODY_ID)
        if joint >= J:
            _count(stats, 'ignored_markers')
            continue
        header = getattr(marker, 'header', None)
        frame = str(getattr(header, 'frame_id', ''))
        body = bodies.get(body_id)
        if body is None:
            body = {'frame': frame, 'stamp': stamp_to_ns(getattr(header, 'stamp', None)),
                    'pos': np.full((J, 3), np.nan), 'prov': np.zeros(J, dtype=bool)}
            bodies[body_id] = body
        elif body['frame'] != frame:
            body['frame'] = '<mixed>'
        if body['prov'][joint]:
            _count(stats, 'duplicate_markers')
            continue
        p = marker.pose.position
        body['pos'][joint] = (float(p.x), float(p.y), float(p.z))
        body['prov'][joint] = True
    return [DecodedBody(bid, b['frame'], b['stamp'], b['pos'], b['prov'])
            for bid, b in sorted(bodies.items())]


def bodies_from_pose_array(msg: Any, profile: SkeletonProfile,
                           stats: MutableMapping[str, int] | None = None
                           ) -> list[DecodedBody]:
    """Decode the one body (id 0) of a PoseArray whose poses are the joints in profile order.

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
