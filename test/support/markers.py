"""Tracker-style ``visualization_msgs/MarkerArray`` messages for the tests."""

from __future__ import annotations

from visualization_msgs.msg import Marker, MarkerArray


def marker_array(bodies: dict, frame: str, stamp_ns: int, skip=()) -> MarkerArray:
    """Return one SPHERE marker per joint: ``id = body_id * 100 + joint index``.

    ``bodies`` maps body id -> (N, 3) joint positions (m) in ``frame``; ``stamp_ns`` is the
    header stamp (ns), set here without the package's conversions; ``(body_id, joint)`` pairs
    in ``skip`` are left out.
    """
    msg = MarkerArray()
    for body_id, pos in bodies.items():
        for j, p in enumerate(pos):
            if (body_id, j) in skip:
                continue
            m = Marker()
            m.header.frame_id = frame
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
            m.id = body_id * 100 + j
            m.type = Marker.SPHERE
            m.action = Marker.ADD
            m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in p)
            m.pose.orientation.w = 1.0
            msg.markers.append(m)
    return msg
