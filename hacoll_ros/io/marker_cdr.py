"""
Fast reader of serialized ``visualization_msgs/msg/MarkerArray`` (CDR) for skeleton ingestion.

Reads only what ingestion needs per marker - ``header.stamp``, ``header.frame_id``, ``id``,
``type``, ``action``, ``pose.position`` - and skips every other field without building Python
objects, which is about an order of magnitude cheaper than a full deserialization (rclpy's or
rosbags'). Imports no rclpy.

Wire format (ROS 2 Jazzy, plain XCDR1 as written by rmw_fastrtps / rmw_cyclonedds and stored
in rosbag2 ``cdr`` bags): a 4-byte encapsulation header (``00 00`` big endian, ``00 01`` little
endian, then two option bytes), then the payload; primitives are aligned to their size (at most
8) relative to the payload start. Strings are a uint32 length counting the terminating NUL,
then the bytes; sequences a uint32 count, then the elements. The Jazzy ``Marker`` field order:

    header (stamp: int32 sec, uint32 nanosec; string frame_id), string ns, int32 id,
    int32 type, int32 action, Pose pose (7 float64), Vector3 scale (3 float64),
    ColorRGBA color (4 float32), Duration lifetime (int32, uint32), bool frame_locked,
    Point[] points, ColorRGBA[] colors, string texture_resource,
    sensor_msgs/CompressedImage texture (Header, string format, uint8[] data),
    UVCoordinate[] uv_coordinates (2 float32 each), string text, string mesh_resource,
    MeshFile mesh_file (string filename, uint8[] data), bool mesh_use_embedded_materials

A body tracker's markers share one layout (same frame_id and ns, empty strings and sequences
in the tail): once one such marker has been walked with precompiled ``struct`` objects, the run of
markers laid out alike after it is checked (every length and count) and read with one numpy
gather. Any other marker
goes through the general field-by-field walk. A buffer that is truncated, has an unknown
encapsulation or counts that cannot fit raises :class:`MarkerCdrError` (a
:class:`~hacoll_ros.core.errors.SkeletonError`), never an IndexError, a huge allocation or a
hang: every marker consumes at least :data:`MIN_MARKER_BYTES` and every count is checked
against the bytes left.
"""

from __future__ import annotations

from dataclasses import dataclass
import struct
from typing import MutableMapping, NamedTuple

import numpy as np

from hacoll_ros.core.errors import SkeletonError
from hacoll_ros.core.human.skeleton import DecodedBody, SkeletonProfile
from hacoll_ros.io.skeleton_decode import check_nanosec, group_markers, NANOSEC_PER_SEC

__all__ = ['MarkerCdrError', 'MarkerFields', 'MIN_MARKER_BYTES', 'bodies_from_marker_array_cdr',
           'parse_marker_array_cdr']

#: Encapsulation identifiers (first two bytes) -> struct byte order.
_ENCAPSULATION = {b'\x00\x00': '>', b'\x00\x01': '<'}
_HDR = 4  # encapsulation header bytes; alignment is relative to the payload after it

#: Fewest bytes a serialized Marker can take (every string/sequence empty, no padding).
MIN_MARKER_BYTES = 4 + 4 + 4 + 4 + 12 + 56 + 24 + 16 + 8 + 1 + 4 + 4 + 4 + 8 + 4 + 4 + 4 + 4 \
    + 4 + 4 + 4 + 4 + 1

# Minimal tail, from the 8-aligned start of pose to the end of the marker (185 bytes):
# position (3d) | orientation, scale, color, lifetime, frame_locked, pad | points count |
# colors count | texture_resource len, NUL, pad | texture stamp | texture frame_id len, NUL, pad
# | format len, NUL, pad | data count | uv count | text len, NUL, pad | mesh_resource len, NUL,
# pad | mesh filename len, NUL, pad | mesh data count | mesh_use_embedded_materials
_TAIL = '3d32x24x16x8x1x3xIII4x8xI4xI4xIII4xI4xI4xI1x'
_TAIL_BYTES = 185
#: points, colors, texture_resource, texture.frame_id, format, texture.data, uv, text,
#: mesh_resource, mesh_file.filename, mesh_file.data of a minimal tail (strings hold a NUL).
_MINIMAL_TAIL = (0, 0, 1, 1, 1, 0, 0, 1, 1, 1, 0)


class MarkerCdrError(SkeletonError):
    """A serialized MarkerArray is malformed (truncated, bad encapsulation, impossible count)."""


@dataclass(frozen=True, eq=False)
class MarkerFields:
    """
    Per-marker fields of one MarkerArray, message order.

    Parameters
    ----------
    ids, types, actions
        ``id``, ``type``, ``action``, int64 arrays of shape (N,).
    frame_ids
        ``header.frame_id`` per marker.
    stamps_ns
        ``header.stamp`` per marker, integer nanoseconds.
    positions
        ``pose.position``, metres, float64 (N, 3).
    bad_stamp
        ``(marker index, nanosec)`` of the first marker whose ``header.stamp.nanosec`` is not
        below 1e9 (not a valid time; its ``stamps_ns`` entry is meaningless), or None.

    """

    ids: np.ndarray
    types: np.ndarray
    actions: np.ndarray
    frame_ids: list[str]
    stamps_ns: list[int]
    positions: np.ndarray
    bad_stamp: tuple[int, int] | None = None

    def __len__(self) -> int:
        return int(self.ids.size)


class _Layout:
    """Precompiled structs of one byte order."""

    def __init__(self, order: str) -> None:
        self.u32 = struct.Struct(order + 'I')
        self.header = struct.Struct(order + 'iII')        # sec, nanosec, frame_id length
        self.ids = struct.Struct(order + '3i')
        self.ns_ids = struct.Struct(order + 'I4x3i')      # ns length 1 (''), then id/type/action
        self.point = struct.Struct(order + '3d')
        self.tail = struct.Struct(order + _TAIL)


_LAYOUTS = {order: _Layout(order) for order in ('<', '>')}


def _fail(what: str, p: int, n: int) -> MarkerCdrError:
    return MarkerCdrError(f'malformed MarkerArray CDR: {what} at byte {p} of {n}')


def _skip_string(lay: _Layout, buf: bytes, p: int, n: int, what: str) -> int:
    p += -p & 3
    if p + 4 > n:
        raise _fail(f'truncated before {what}', p, n)
    (length,) = lay.u32.unpack_from(buf, p)
    p += 4 + length
    if p > n:
        raise _fail(f'{what} of {length} bytes runs past the end', p - length, n)
    return p


def _skip_sequence(lay: _Layout, buf: bytes, p: int, n: int, item: int, align: int,
                   what: str) -> int:
    p += -p & 3
    if p + 4 > n:
        raise _fail(f'truncated before {what}', p, n)
    (count,) = lay.u32.unpack_from(buf, p)
    p += 4
    if count:
        if align == 8:
            p += (_HDR - p) & 7
        p += count * item
        if p > n:
            raise _fail(f'{what} of {count} elements runs past the end', p - count * item, n)
    return p


def _skip_tail(lay: _Layout, buf: bytes, p: int, n: int) -> int:
    """General walk from the end of ``frame_locked`` to the end of the marker."""
    p = _skip_sequence(lay, buf, p, n, 24, 8, 'points')
    p = _skip_sequence(lay, buf, p, n, 16, 4, 'colors')
    p = _skip_string(lay, buf, p, n, 'texture_resource')
    p += -p & 3
    p += 8                                                  # texture.header.stamp
    p = _skip_string(lay, buf, p, n, 'texture.header.frame_id')
    p = _skip_string(lay, buf, p, n, 'texture.format')
    p = _skip_sequence(lay, buf, p, n, 1, 1, 'texture.data')
    p = _skip_sequence(lay, buf, p, n, 8, 4, 'uv_coordinates')
    p = _skip_string(lay, buf, p, n, 'text')
    p = _skip_string(lay, buf, p, n, 'mesh_resource')
    p = _skip_string(lay, buf, p, n, 'mesh_file.filename')
    p = _skip_sequence(lay, buf, p, n, 1, 1, 'mesh_file.data')
    p += 1                                                  # mesh_use_embedded_materials
    if p > n:
        raise _fail('truncated in mesh_use_embedded_materials', p - 1, n)
    return p


def _decode_str(raw: bytes, p: int, n: int) -> str:
    if raw.endswith(b'\x00'):
        raw = raw[:-1]
    try:
        return raw.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise _fail(f'frame_id is not UTF-8 ({exc.reason})', p, n) from None


class _Row(NamedTuple):
    """One marker as walked by :func:`_read_marker` (offsets relative to ``start``)."""

    start: int          # 4-aligned first byte
    end: int            # byte after the marker
    sec: int
    nanosec: int
    frame: str
    id: int
    type: int
    action: int
    x: float
    y: float
    z: float
    frame_end: int      # end of the frame_id bytes
    ns: int             # ns length field
    ns_end: int         # end of the ns bytes
    ids: int            # id, type, action
    pose: int
    minimal: bool       # the tail after the pose is minimal (empty strings and sequences)


def _read_marker(lay: _Layout, buf: bytes, p: int, n: int, names: dict[bytes, str]) -> _Row:
    """Walk one marker from its (unaligned) start ``p``."""
    p += -p & 3
    start = p
    sec, nsec, flen = lay.header.unpack_from(buf, p)
    p += 12
    end = p + flen
    if end > n:
        raise _fail(f'frame_id of {flen} bytes runs past the end', p, n)
    raw = buf[p:end]
    frame = names.get(raw)
    if frame is None:
        frame = names[raw] = _decode_str(raw, p, n)
    ns = end + (-end & 3)
    nslen, mid, mtype, action = lay.ns_ids.unpack_from(buf, ns)
    if nslen == 1:
        ns_end = ns + 5
        p = ns + 8
    else:
        p = ns_end = _skip_string(lay, buf, ns, n, 'ns')
        p += -p & 3
        mid, mtype, action = lay.ids.unpack_from(buf, p)
    ids = p
    p += 12
    p += (_HDR - p) & 7                                      # pose: float64, 8-aligned
    pose = p
    minimal = False
    if p + _TAIL_BYTES <= n:
        t = lay.tail.unpack_from(buf, p)
        x, y, z = t[0], t[1], t[2]
        minimal = t[3:] == _MINIMAL_TAIL
    else:
        x, y, z = lay.point.unpack_from(buf, p)
    p = p + _TAIL_BYTES if minimal else _skip_tail(lay, buf, p + 105, n)
    return _Row(start, p, sec, nsec, frame, mid, mtype, action, x, y, z, end - start,
                ns - start, ns_end - start, ids - start, pose - start, minimal)


# Offsets (from the pose) of the 11 counts/lengths of a minimal tail, see _TAIL.
_TAIL_COUNT_OFFSETS = np.array([108, 112, 116, 132, 140, 148, 152, 156, 164, 172, 180])
_MINIMAL_TAIL_U32 = np.array(_MINIMAL_TAIL, dtype=np.uint32)
_MIN_UNIFORM = 4        # fewest markers worth one numpy gather
_MAX_GATHERS = 4        # per message; then the walk goes on marker by marker


def _uniform(order: str, buf: bytes, stride: int, count: int, tmpl: _Row
             ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """
    Vectorized read of up to ``count`` markers laid out like ``tmpl``, every ``stride`` bytes.

    The frame_id and ns (lengths and bytes) and the 11 tail counts of every marker are checked
    against the template (whose tail is minimal). Equal field lengths and an 8-byte multiple
    ``stride`` mean equal alignment padding, so the constant stride is exact for the leading
    run of markers that pass. Returns ``(m, id/type/action (m, 3) int64, positions (m, 3),
    stamps_ns (m,) int64, nanosec (m,) int64)`` for that run (m >= 1: the template itself).
    """
    size = tmpl.end - tmpl.start
    count = min(count, (len(buf) - tmpl.start - size) // stride + 1)
    cols = np.concatenate([
        np.arange(0, 8),                                 # stamp
        np.arange(tmpl.ids, tmpl.ids + 12),              # id, type, action
        np.arange(tmpl.pose, tmpl.pose + 24),            # position
        (tmpl.pose + _TAIL_COUNT_OFFSETS[:, None] + np.arange(4)).ravel(),
        np.arange(8, tmpl.frame_end),                    # frame_id length and bytes
        np.arange(tmpl.ns, tmpl.ns_end),                 # ns length and bytes
    ])
    starts = tmpl.start + stride * np.arange(count)
    block = np.frombuffer(buf, dtype=np.uint8)[starts[:, None] + cols[None, :]]
    counts = np.ascontiguousarray(block[:, 44:88]).view(order + 'u4')
    ok = (block[:, 88:] == block[0, 88:]).all(axis=1) & (counts == _MINIMAL_TAIL_U32).all(axis=1)
    m = count if ok.all() else int(np.argmin(ok))
    block = block[:m]
    sec = np.ascontiguousarray(block[:, 0:4]).view(order + 'i4')[:, 0].astype(np.int64)
    nsec = np.ascontiguousarray(block[:, 4:8]).view(order + 'u4')[:, 0].astype(np.int64)
    ids = np.ascontiguousarray(block[:, 8:20]).view(order + 'i4').astype(np.int64)
    pos = np.ascontiguousarray(block[:, 20:44]).view(order + 'f8').astype(float)
    return m, ids, pos, sec * 1_000_000_000 + nsec, nsec


def parse_marker_array_cdr(data: bytes | bytearray | memoryview,
                           vectorized: bool = True) -> MarkerFields:
    """
    Read the ingestion fields of every marker of a serialized MarkerArray.

    Parameters
    ----------
    data
        The serialized message including its 4-byte encapsulation header (what a raw rclpy
        subscription, ``rclpy.serialization.serialize_message`` or a rosbag2 ``cdr`` record
        gives).
    vectorized
        Read runs of markers that share one layout (same frame_id and ns, minimal tail - a
        body tracker's output) with one numpy gather; False walks every marker (same result;
        for tests and benchmarks).

    Returns
    -------
    MarkerFields
        Stamp, frame, id, type, action and position of each marker, message order.

    Raises
    ------
    MarkerCdrError
        Truncated buffer, unknown encapsulation, a count or length that cannot fit.

    """
    buf = bytes(data)
    n = len(buf)
    if n < _HDR + 4:
        raise _fail(f'message of {n} bytes is shorter than header and marker count', 0, n)
    order = _ENCAPSULATION.get(buf[:2])
    if order is None:
        raise MarkerCdrError(f'malformed MarkerArray CDR: unsupported encapsulation '
                             f'{buf[:2].hex()} (expected plain CDR 0000 or 0001)')
    lay = _LAYOUTS[order]
    (count,) = lay.u32.unpack_from(buf, _HDR)
    p = _HDR + 4
    if count * MIN_MARKER_BYTES > n - p:
        raise _fail(f'{count} markers cannot fit in {n - p} bytes', _HDR, n)
    names: dict[bytes, str] = {}
    parts: list[_Row | tuple] = []      # walked markers and vectorized runs, message order
    done = 0
    gathers = _MAX_GATHERS if vectorized else 0
    try:
        while done < count:
            row = _read_marker(lay, buf, p, n, names)
            p = row.end
            stride = (p + (-p & 3)) - row.start
            # A marker whose size is a multiple of 8 keeps the alignment phase: the markers
            # laid out alike after it follow at a constant stride; read them in one go.
            if gathers and row.minimal and count - done >= _MIN_UNIFORM and stride % 8 == 0:
                gathers -= 1                          # bounded work on mixed layouts
                run = _uniform(order, buf, stride, count - done, row)
                parts.append((row.frame,) + run)
                done += run[0]
                p = row.start + (run[0] - 1) * stride + (row.end - row.start)
            else:
                parts.append(row)
                done += 1
    except struct.error as exc:
        raise _fail(f'truncated in marker {done} ({exc})', p, n) from None
    if p > n:
        raise _fail(f'truncated in marker {count - 1}', p, n)
    return _join(parts, count)


def _join(parts: list, count: int) -> MarkerFields:
    """Build the fields from walked rows and vectorized runs (in message order)."""
    ids = np.empty((count, 3), dtype=np.int64)
    xyz = np.empty((count, 3), dtype=float)
    frames: list[str] = []
    stamps: list[int] = []
    bad: tuple[int, int] | None = None
    k = 0
    for part in parts:
        if isinstance(part, _Row):
            ids[k] = (part.id, part.type, part.action)
            xyz[k] = (part.x, part.y, part.z)
            frames.append(part.frame)
            stamps.append(part.sec * 1_000_000_000 + part.nanosec)
            if bad is None and part.nanosec >= NANOSEC_PER_SEC:
                bad = (k, int(part.nanosec))
            k += 1
        else:
            frame, m, run_ids, run_xyz, run_stamps, run_nsec = part
            ids[k:k + m] = run_ids
            xyz[k:k + m] = run_xyz
            frames += [frame] * m
            stamps += run_stamps.tolist()
            over = np.flatnonzero(run_nsec >= NANOSEC_PER_SEC)
            if bad is None and over.size:
                bad = (k + int(over[0]), int(run_nsec[over[0]]))
            k += m
    return MarkerFields(ids[:, 0].copy(), ids[:, 1].copy(), ids[:, 2].copy(), frames, stamps,
                        xyz, bad)


def bodies_from_marker_array_cdr(data: bytes | bytearray | memoryview, profile: SkeletonProfile,
                                 stats: MutableMapping[str, int] | None = None
                                 ) -> list[DecodedBody]:
    """
    Bodies of a serialized Azure-Kinect-style MarkerArray, sorted by body id.

    Same result and same ``stats`` counts as
    :func:`hacoll_ros.io.skeleton_decode.bodies_from_marker_array` on the deserialized message
    (both use :func:`~hacoll_ros.io.skeleton_decode.group_markers`).

    Raises
    ------
    MarkerCdrError
        The buffer is not a well-formed serialized MarkerArray.
    hacoll_ros.io.skeleton_decode.InvalidStampError
        A marker's header stamp has ``nanosec >= 1e9`` (well-formed bytes, invalid time: not
        a :class:`MarkerCdrError`, so a reader does not retry it with another decoder).

    """
    fields = parse_marker_array_cdr(data)
    if fields.bad_stamp is not None:
        k, nanosec = fields.bad_stamp
        check_nanosec(nanosec, f'marker {k}', stats)
    if not len(fields):
        return []
    return group_markers(fields.ids, fields.actions, fields.frame_ids, fields.stamps_ns,
                         fields.positions, profile, stats)
