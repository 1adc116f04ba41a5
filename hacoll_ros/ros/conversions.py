"""
Messages <-> core types for the human topics (standard ``sensor_msgs/PointCloud2`` only).

Layouts (little endian, packed, ``height`` 1, ``is_dense`` true unless said otherwise):

``/human/skeleton`` (:func:`skeletons_to_cloud`, :func:`cloud_to_skeletons`)
    One message per input frame with every accepted body. ``header.frame_id`` = workspace frame,
    ``header.stamp`` = source stamp. Fields ``x, y, z`` (FLOAT32, metres), ``body`` (UINT32, source
    body id), ``joint`` (UINT16, index into
    :data:`hacoll_ros.core.human.skeleton.CANONICAL_JOINTS`, the 32 K4ABT joints). Only the joints
    the source provides are present.
``/human/occupancy`` (:func:`occupancy_to_cloud`, :func:`cloud_to_occupancy`)
    Sparse: one point per voxel with H > 0 at the voxel centre; fields ``x, y, z`` (FLOAT32,
    metres) and ``count`` (UINT32). ``header.frame_id`` = grid frame. The grid geometry is not
    in the message: both ends read it from the scene file.
``/human/costmap`` (:func:`costmap_to_cloud`, :func:`cloud_to_costmap`)
    Dense: every voxel of the grid in C order (i slowest, k fastest), width nx*ny*nz; fields
    ``x, y, z`` (FLOAT32 voxel centres, metres) and ``cost`` (FLOAT32). The grid (origin,
    resolution, shape) is reconstructed from the centres; a consumer that knows the scene
    compares it with the scene's grid (:func:`check_grid_matches`, ``expected=`` of
    :func:`cloud_to_costmap`) and refuses a map of another grid.
``/human/costmap_cloud`` (:func:`costmap_threshold_cloud`)
    Fields ``x, y, z, cost`` (FLOAT32) of the voxels whose cost is above a threshold.

Readers accept any field order, padding (``point_step``, ``row_step``), extra fields,
``height`` > 1 and big-endian data; they raise :class:`MessageError` (a
:class:`~hacoll_ros.core.errors.HacollError`) on malformed messages and
:class:`~hacoll_ros.core.errors.GridError` when a cloud does not fit a grid.
"""

from __future__ import annotations

from typing import Iterable, Mapping, Sequence

from builtin_interfaces.msg import Time
import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import GridError, HacollError
from hacoll_ros.core.grid import VoxelGrid

N_CANONICAL = 32  # len(hacoll_ros.core.human.skeleton.CANONICAL_JOINTS), the K4ABT joints

_NUMPY_OF = {
    PointField.INT8: 'i1', PointField.UINT8: 'u1', PointField.INT16: 'i2',
    PointField.UINT16: 'u2', PointField.INT32: 'i4', PointField.UINT32: 'u4',
    PointField.FLOAT32: 'f4', PointField.FLOAT64: 'f8',
}
_DATATYPE_OF = {np.dtype(v).newbyteorder('<'): k for k, v in _NUMPY_OF.items()}


class MessageError(HacollError, ValueError):
    """A message is malformed (missing fields, wrong data length, non-finite values)."""


class GridMismatchError(GridError):
    """
    A well-formed grid message that is not on the expected grid.

    Attributes
    ----------
    code : str
        ``wrong_frame`` (another ``frame_id``) or ``wrong_grid`` (another shape, origin or
        resolution).

    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


# -- stamps ----------------------------------------------------------------------------------
def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds -> ``builtin_interfaces/Time``."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _stamp(stamp: Time | int | None) -> Time:
    if stamp is None:
        return Time()
    if isinstance(stamp, Time):
        return stamp
    if hasattr(stamp, 'sec') and hasattr(stamp, 'nanosec'):
        return Time(sec=int(stamp.sec), nanosec=int(stamp.nanosec))
    return ns_to_stamp(int(stamp))


# -- generic PointCloud2 <-> structured array -----------------------------------------------
def array_to_cloud(points: np.ndarray, frame_id: str, stamp: Time | int | None = None
                   ) -> PointCloud2:
    """
    Pack a 1-D numpy structured array (one field per column) into a PointCloud2.

    Parameters
    ----------
    points
        Structured array, shape (N,); every field a scalar of a PointField type.
    frame_id
        ``header.frame_id``.
    stamp
        ``builtin_interfaces/Time`` or integer nanoseconds (``None``: zero).

    """
    points = np.ascontiguousarray(points).reshape(-1)
    dtype = points.dtype
    fields = []
    packed = []
    offset = 0
    for name in dtype.names:
        base = dtype.fields[name][0].newbyteorder('<')
        if base not in _DATATYPE_OF:
            raise MessageError(f'field {name}: type {base} has no PointField datatype')
        fields.append(PointField(name=name, offset=offset, datatype=_DATATYPE_OF[base],
                                 count=1))
        packed.append((name, base))
        offset += base.itemsize
    packed_dtype = np.dtype(packed)
    data = np.empty(points.shape[0], dtype=packed_dtype)
    for name in dtype.names:
        data[name] = points[name]
    msg = PointCloud2()
    msg.header = Header(frame_id=frame_id, stamp=_stamp(stamp))
    msg.height = 1
    msg.width = int(points.shape[0])
    msg.fields = fields
    msg.is_bigendian = False
    msg.point_step = int(packed_dtype.itemsize)
    msg.row_step = int(packed_dtype.itemsize * points.shape[0])
    msg.is_dense = True
    msg.data = data.tobytes()
    return msg


def cloud_to_array(msg: PointCloud2, required: Sequence[str] = ()) -> np.ndarray:
    """
    Unpack a PointCloud2 into a 1-D structured array (native byte order).

    Parameters
    ----------
    msg
        The cloud (any field order, padding, height, endianness).
    required
        Field names that must be present.

    Raises
    ------
    MessageError
        Missing fields, unknown datatypes, overlapping fields or a wrong data length.

    """
    names = [f.name for f in msg.fields]
    missing = [n for n in required if n not in names]
    if missing:
        raise MessageError(f'cloud lacks fields {missing} (has {names})')
    order = '>' if msg.is_bigendian else '<'
    spec = {'names': [], 'formats': [], 'offsets': [], 'itemsize': int(msg.point_step)}
    for f in msg.fields:
        if f.datatype not in _NUMPY_OF:
            raise MessageError(f'field {f.name}: unknown datatype {f.datatype}')
        if f.count != 1:
            if f.name in required:
                raise MessageError(f'field {f.name}: count {f.count}, expected 1')
            continue
        fmt = np.dtype(_NUMPY_OF[f.datatype]).newbyteorder(order)
        if f.offset + fmt.itemsize > msg.point_step:
            raise MessageError(f'field {f.name} at offset {f.offset} exceeds point_step '
                               f'{msg.point_step}')
        spec['names'].append(f.name)
        spec['formats'].append(fmt)
        spec['offsets'].append(int(f.offset))
    n_rows, n_cols = int(msg.height), int(msg.width)
    data = bytes(msg.data) if not isinstance(msg.data, (bytes, bytearray)) else msg.data
    if n_rows * n_cols == 0:
        return np.zeros(0, dtype=[(n, f.newbyteorder('=')) for n, f in
                                  zip(spec['names'], spec['formats'])])
    if msg.point_step <= 0 or msg.row_step < n_cols * msg.point_step:
        raise MessageError(f'cloud has point_step {msg.point_step}, row_step {msg.row_step} '
                           f'for width {n_cols}')
    if len(data) < (n_rows - 1) * msg.row_step + n_cols * msg.point_step:
        raise MessageError(f'cloud data has {len(data)} bytes, expected {n_rows} rows of '
                           f'{msg.row_step}')
    try:
        dtype = np.dtype(spec)
    except (TypeError, ValueError) as exc:
        raise MessageError(f'cloud fields cannot be decoded: {exc}') from None
    raw = np.frombuffer(data, dtype=np.uint8)
    rows = []
    for r in range(n_rows):
        start = r * int(msg.row_step)
        chunk = raw[start:start + n_cols * int(msg.point_step)]
        rows.append(np.frombuffer(chunk.tobytes(), dtype=dtype, count=n_cols))
    arr = rows[0] if n_rows == 1 else np.concatenate(rows)
    native = [(n, f.newbyteorder('=')) for n, f in zip(spec['names'], spec['formats'])]
    out = np.empty(arr.shape[0], dtype=native)
    for name in spec['names']:
        out[name] = arr[name]
    return out


def _xyz(arr: np.ndarray) -> np.ndarray:
    return np.stack([arr['x'], arr['y'], arr['z']], axis=-1).astype(np.float64)


# -- /human/skeleton -------------------------------------------------------------------------
SKELETON_DTYPE = np.dtype([('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('body', '<u4'),
                           ('joint', '<u2')])


def skeletons_to_cloud(bodies: Mapping[int, np.ndarray] | Iterable[tuple[int, np.ndarray]],
                       frame_id: str, stamp: Time | int | None = None) -> PointCloud2:
    """
    Convert canonical skeletons to the ``/human/skeleton`` cloud.

    Parameters
    ----------
    bodies
        ``{body_id: positions}`` or ``(body_id, positions)`` pairs; positions (32, 3) metres in
        ``frame_id``, NaN rows for joints the source does not provide (left out).
    frame_id
        Workspace frame.
    stamp
        Source stamp (``Time`` or integer nanoseconds).

    """
    items = list(bodies.items()) if isinstance(bodies, Mapping) else list(bodies)
    chunks = []
    for body_id, positions in items:
        pos = np.asarray(positions, dtype=np.float64)
        if pos.shape != (N_CANONICAL, 3):
            raise MessageError(f'body {body_id}: positions have shape {pos.shape}, '
                               f'expected ({N_CANONICAL}, 3)')
        if int(body_id) < 0:
            raise MessageError(f'body id must be >= 0, got {body_id}')
        keep = np.flatnonzero(np.all(np.isfinite(pos), axis=1))
        chunk = np.empty(keep.size, dtype=SKELETON_DTYPE)
        chunk['x'], chunk['y'], chunk['z'] = pos[keep, 0], pos[keep, 1], pos[keep, 2]
        chunk['body'] = int(body_id)
        chunk['joint'] = keep
        chunks.append(chunk)
    pts = np.concatenate(chunks) if chunks else np.zeros(0, dtype=SKELETON_DTYPE)
    return array_to_cloud(pts, frame_id, stamp)


def cloud_to_skeletons(msg: PointCloud2) -> dict[int, np.ndarray]:
    """
    Convert the ``/human/skeleton`` cloud to ``{body_id: (32, 3) positions}``.

    Joints a body does not provide are NaN rows. Bodies keep the order of their first point.

    Raises
    ------
    MessageError
        Missing fields, a joint index >= 32, a joint given twice for a body, non-finite points.

    """
    arr = cloud_to_array(msg, ('x', 'y', 'z', 'body', 'joint'))
    xyz = _xyz(arr)
    if not np.all(np.isfinite(xyz)):
        raise MessageError('skeleton cloud holds non-finite points')
    joints = arr['joint'].astype(np.int64)
    if joints.size and (joints.min() < 0 or joints.max() >= N_CANONICAL):
        raise MessageError(f'skeleton cloud joint index out of 0..{N_CANONICAL - 1}')
    body_ids = arr['body'].astype(np.int64)
    if body_ids.size and body_ids.min() == body_ids.max():     # one body: np.unique's answer
        uniq, first, inverse = body_ids[:1], np.zeros(1, np.intp), np.zeros(body_ids.size,
                                                                            np.intp)
    else:
        uniq, first, inverse = np.unique(body_ids, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
    key = np.sort(inverse * N_CANONICAL + joints)   # one sort, linear in the bodies
    twice = np.flatnonzero(key[1:] == key[:-1])
    if twice.size:
        raise MessageError('skeleton cloud gives a joint twice for body '
                           f'{int(uniq[key[twice[0]] // N_CANONICAL])}')
    pos = np.full((uniq.size, N_CANONICAL, 3), np.nan)
    pos[inverse, joints] = xyz
    return {int(uniq[b]): pos[b] for b in np.argsort(first, kind='stable').tolist()}


#: Why a ``human/skeleton`` frame is refused: the keys of the ``skeletons.rejected_by``
#: counters of ``stomp_planner`` and ``costmap_publisher`` (:func:`checked_skeleton_frame`).
#: ``invalid_stamp``: a malformed stamp (``nanosec >= 1e9``); ``zero_stamp``, ``too_old``,
#: ``future_stamp``: a well-formed stamp that is not now (judged only with ``now_ns``).
SKELETON_REJECTIONS = ('wrong_frame', 'malformed', 'invalid_stamp', 'zero_stamp', 'too_old',
                       'future_stamp')


class SkeletonRejected(MessageError):
    """
    A ``human/skeleton`` frame that is refused.

    Attributes
    ----------
    code : str
        One of :data:`SKELETON_REJECTIONS`.

    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


def checked_skeleton_frame(msg: PointCloud2, frame: str | None, now_ns: int | None = None,
                           max_age: float = 0.5, max_future: float = 0.1
                           ) -> tuple[dict[int, np.ndarray], int]:
    """
    Check and decode one ``human/skeleton`` frame for the live bodies.

    Parameters
    ----------
    msg
        The cloud of ``skeleton_ingest`` (fields x, y, z, body, joint).
    frame
        The workspace frame the bodies must be in; ``None`` = not checked.
    now_ns
        The reader's clock (the node clock: ROS time, ``/clock`` with ``use_sim_time``),
        integer nanoseconds; ``None`` = the stamp's age is not judged (a reader of recorded
        history, e.g. the occupancy accumulation).
    max_age
        With ``now_ns``: a frame stamped more than this before now is refused, s (> 0).
    max_future
        With ``now_ns``: a frame stamped more than this after now is refused (clock skew
        between the tracker's host and the reader's), s (>= 0).

    Returns
    -------
    bodies
        ``{body_id: (32, 3) joints, m}`` (:func:`cloud_to_skeletons`).
    stamp_ns
        The header stamp, integer nanoseconds.

    Raises
    ------
    SkeletonRejected
        ``invalid_stamp`` (``nanosec >= 1e9``), ``wrong_frame`` (another ``frame_id``),
        ``malformed`` (missing fields, truncated data, bad joint indices, non-finite points),
        then, with ``now_ns``, ``zero_stamp`` (stamp 0: the publisher did not stamp it),
        ``too_old`` (older than ``max_age``) or ``future_stamp`` (later than now +
        ``max_future``), checked in that order.

    """
    stamp = msg.header.stamp
    if int(stamp.nanosec) >= 1_000_000_000:
        raise SkeletonRejected('invalid_stamp', f'header stamp nanosec {int(stamp.nanosec)} '
                               'is not below 1e9')
    if frame is not None and msg.header.frame_id != frame:
        raise SkeletonRejected('wrong_frame', f'frame {msg.header.frame_id!r}, the workspace '
                               f'frame is {frame!r}')
    try:
        bodies = cloud_to_skeletons(msg)
    except (HacollError, ValueError, TypeError) as exc:     # any undecodable cloud
        raise SkeletonRejected('malformed', str(exc)) from None
    stamp_ns = stamp_to_ns(stamp)
    if now_ns is not None:
        check_frame_age(stamp_ns, int(now_ns), max_age, max_future)
    return bodies, stamp_ns


def check_frame_age(stamp_ns: int, now_ns: int, max_age: float, max_future: float) -> None:
    """
    Refuse a live frame whose stamp is not now (SkeletonRejected, see above).

    ``stamp_ns`` and ``now_ns`` in integer nanoseconds, ``max_age`` and ``max_future`` in s.
    """
    if stamp_ns == 0:
        raise SkeletonRejected('zero_stamp', 'header stamp is 0 (not stamped): its age is '
                               'unknown')
    age = (now_ns - stamp_ns) * 1e-9
    clock = (' (the node clock reads 0: use_sim_time without /clock?)' if now_ns == 0
             else '')
    if age > max_age:
        raise SkeletonRejected('too_old', f'stamped {age:.3f} s ago, more than max_skeleton_age '
                               f'{max_age:g} s: a person of the past is not there now{clock}')
    if -age > max_future:
        raise SkeletonRejected('future_stamp', f'stamped {-age:.3f} s in the future, more than '
                               f'max_future_stamp {max_future:g} s (clock skew?){clock}')


# -- /human/occupancy ------------------------------------------------------------------------
OCCUPANCY_DTYPE = np.dtype([('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('count', '<u4')])


def occupancy_to_cloud(counts: np.ndarray, grid: VoxelGrid, stamp: Time | int | None = None
                       ) -> PointCloud2:
    """Convert H counts (``grid.shape``, integers >= 0) to the ``/human/occupancy`` cloud."""
    counts = grid.check_array(counts, 'occupancy counts')
    if counts.size and counts.min() < 0:
        raise GridError('occupancy counts must be >= 0')
    if counts.size and counts.max() > np.iinfo(np.uint32).max:
        raise GridError('occupancy counts exceed the UINT32 range of the count field')
    ijk = np.argwhere(counts > 0)
    centres = grid.centers(ijk) if ijk.size else np.zeros((0, 3))
    pts = np.empty(ijk.shape[0], dtype=OCCUPANCY_DTYPE)
    pts['x'], pts['y'], pts['z'] = centres[:, 0], centres[:, 1], centres[:, 2]
    pts['count'] = counts[tuple(ijk.T)] if ijk.size else 0
    return array_to_cloud(pts, grid.frame, stamp)


def cloud_to_occupancy(msg: PointCloud2, grid: VoxelGrid, tolerance: float = 0.05
                       ) -> np.ndarray:
    """
    Convert the sparse ``/human/occupancy`` cloud to H counts (int64, ``grid.shape``).

    Parameters
    ----------
    msg
        The cloud.
    grid
        The expected grid (from the scene file).
    tolerance
        Largest distance of a point from its voxel centre, in voxels.

    Raises
    ------
    GridError
        Frame differs from the grid's, a point is outside the grid or not at a voxel centre,
        a voxel is given twice.
    MessageError
        Missing fields or malformed data.

    """
    if msg.header.frame_id != grid.frame:
        raise GridError(f'occupancy cloud frame {msg.header.frame_id!r} is not the grid frame '
                        f'{grid.frame!r}')
    arr = cloud_to_array(msg, ('x', 'y', 'z', 'count'))
    xyz = _xyz(arr)
    counts = np.zeros(grid.shape, dtype=np.int64)
    if xyz.shape[0] == 0:
        return counts
    if not np.all(np.isfinite(xyz)):
        raise GridError('occupancy cloud holds non-finite points')
    ijk, inside = grid.index(xyz)
    if not np.all(inside):
        raise GridError(f'{int(np.count_nonzero(~inside))} occupancy points are outside the '
                        'grid')
    off = np.abs((xyz - grid.origin) / grid.resolution - (ijk + 0.5))
    if np.max(off) > tolerance:
        raise GridError(f'occupancy points are not voxel centres of the grid (off by up to '
                        f'{float(np.max(off)):.3f} voxels)')
    flat = np.ravel_multi_index(tuple(ijk.T), grid.shape)
    if np.unique(flat).size != flat.size:
        raise GridError('occupancy cloud gives a voxel twice')
    values = np.asarray(arr['count'])
    if values.dtype.kind == 'f':
        if not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
            raise GridError('occupancy counts must be whole numbers')
    if np.any(values < 0):
        raise GridError('occupancy counts must be >= 0')
    counts.reshape(-1)[flat] = values.astype(np.int64)
    return counts


# -- /human/costmap --------------------------------------------------------------------------
COST_DTYPE = np.dtype([('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('cost', '<f4')])


def costmap_to_cloud(costmap: CostMap, stamp: Time | int | None = None) -> PointCloud2:
    """Convert a cost map to the dense ``/human/costmap`` cloud (every voxel, C order)."""
    centres = costmap.grid.centers().reshape(-1, 3)
    pts = np.empty(centres.shape[0], dtype=COST_DTYPE)
    pts['x'], pts['y'], pts['z'] = centres[:, 0], centres[:, 1], centres[:, 2]
    pts['cost'] = costmap.values.reshape(-1)
    return array_to_cloud(pts, costmap.grid.frame, stamp)


def costmap_threshold_cloud(costmap: CostMap, threshold: float,
                            stamp: Time | int | None = None) -> PointCloud2:
    """Voxels of ``costmap`` with cost > ``threshold`` as an x, y, z, cost cloud (for RViz)."""
    mask = costmap.values > float(threshold)
    ijk = np.argwhere(mask)
    centres = costmap.grid.centers(ijk) if ijk.size else np.zeros((0, 3))
    pts = np.empty(ijk.shape[0], dtype=COST_DTYPE)
    pts['x'], pts['y'], pts['z'] = centres[:, 0], centres[:, 1], centres[:, 2]
    pts['cost'] = costmap.values[mask]
    return array_to_cloud(pts, costmap.grid.frame, stamp)


def _axis_lattice(values: np.ndarray, what: str) -> tuple[float, float, np.ndarray]:
    """Distinct levels of one coordinate: (min, max, sorted distinct levels)."""
    lo, hi = float(values.min()), float(values.max())
    s = np.sort(values)
    tol = max(1e-6, 1e-6 * max(abs(lo), abs(hi)))
    starts = np.concatenate([[True], np.diff(s) > tol])
    if not np.isfinite(lo) or not np.isfinite(hi):
        raise MessageError(f'cost map cloud: non-finite {what}')
    return lo, hi, s[starts]


def check_grid_matches(got: VoxelGrid, expected: VoxelGrid, tolerance: float = 0.05,
                       what: str = 'cost map') -> None:
    """
    Refuse a decoded grid that is not ``expected`` (the scene's grid).

    Parameters
    ----------
    got
        Grid decoded from a message.
    expected
        The grid the consumer works on (from its scene file).
    tolerance
        Largest allowed misplacement, in voxels of ``expected``: of the origin along each axis,
        and of the far corner caused by a resolution difference
        (``|res_got - res_expected| * max(shape) <= tolerance * res_expected``). The float32
        centres of the cloud are far more precise than the default 0.05 voxels.
    what
        Name of the message in the error text.

    Raises
    ------
    GridMismatchError
        ``code`` ``wrong_frame`` or ``wrong_grid``; the message names expected and got.

    """
    if got.frame != expected.frame:
        raise GridMismatchError('wrong_frame', f'{what} frame {got.frame!r} is not the scene '
                                f'grid frame {expected.frame!r}')
    res = float(expected.resolution)
    problems = []
    if tuple(got.shape) != tuple(expected.shape):
        problems.append(f'shape {tuple(got.shape)} (expected {tuple(expected.shape)})')
    if abs(float(got.resolution) - res) * max(expected.shape) > tolerance * res:
        problems.append(f'resolution {got.resolution:.6g} m (expected {res:.6g} m)')
    off = np.abs(np.asarray(got.origin, dtype=float) - np.asarray(expected.origin, dtype=float))
    if not np.all(off <= tolerance * res):
        problems.append(f'origin {np.round(got.origin, 6).tolist()} m (expected '
                        f'{np.round(expected.origin, 6).tolist()} m)')
    if problems:
        raise GridMismatchError('wrong_grid', f'{what} is not on the scene grid: '
                                + ', '.join(problems))


def cloud_to_costmap(msg: PointCloud2, mode: str = 'occ_sdf',
                     resolution: float | None = None,
                     expected: VoxelGrid | None = None, tolerance: float = 0.05) -> CostMap:
    """
    Convert the dense ``/human/costmap`` cloud to a :class:`~hacoll_ros.core.maps.costmap.CostMap`.

    The grid is reconstructed from the voxel centres: per axis the smallest and largest
    coordinate and the spacing of the distinct levels give the resolution (the same on all
    axes) and the shape; the number of points must equal ``prod(shape)``, and every point is
    put into its voxel by index (any point order is accepted). Origin and resolution are
    snapped to whole micrometres (below the float32 precision of the centres).

    Parameters
    ----------
    msg
        The cloud (fields x, y, z, cost).
    mode
        Label stored in the cost map (``occ`` or ``occ_sdf``).
    resolution
        Voxel edge (m) to use when the cloud cannot tell (one voxel along every axis); when
        given for a larger cloud it must agree with the spacing of the centres.
    expected
        The grid the map must be on (the scene's): the frame is checked before decoding, the
        decoded grid with :func:`check_grid_matches`, and the returned map is on ``expected``
        itself. ``None``: any grid is accepted.
    tolerance
        Of :func:`check_grid_matches`, in voxels.

    Raises
    ------
    MessageError
        Missing fields, an empty cloud, non-finite coordinates or costs.
    GridMismatchError
        With ``expected``: the cloud is in another frame or on another grid.
    GridError
        Points not on a regular cubic lattice, missing or repeated voxels.

    """
    if not msg.header.frame_id:
        raise MessageError('cost map cloud has an empty frame_id')
    if expected is not None:
        if msg.header.frame_id != expected.frame:
            raise GridMismatchError('wrong_frame', f'cost map frame {msg.header.frame_id!r} is '
                                    f'not the scene grid frame {expected.frame!r}')
    arr = cloud_to_array(msg, ('x', 'y', 'z', 'cost'))
    if arr.shape[0] == 0:
        raise MessageError('cost map cloud is empty')
    xyz = _xyz(arr)
    cost = np.asarray(arr['cost'], dtype=np.float64)
    if not np.all(np.isfinite(xyz)):
        raise MessageError('cost map cloud holds non-finite coordinates')
    if not np.all(np.isfinite(cost)):
        raise MessageError('cost map cloud holds non-finite costs')
    axes = [_axis_lattice(xyz[:, a], 'xyz'[a]) for a in range(3)]
    steps = [np.min(np.diff(levels)) for _, _, levels in axes if levels.size > 1]
    if not steps and resolution is None and expected is not None:
        resolution = expected.resolution        # one voxel: only the scene can tell
    if not steps:
        if resolution is None:
            raise GridError('cost map cloud has one voxel: its resolution is unknown '
                            '(pass resolution=)')
        res = float(resolution)
    else:
        step = float(min(steps))
        counts = [int(round((hi - lo) / step)) for lo, hi, _ in axes]
        res = sum(hi - lo for lo, hi, _ in axes) / sum(counts)
        for (lo, hi, levels), n in zip(axes, counts):
            if n and abs((hi - lo) / n - res) > 1e-3 * res:
                raise GridError('cost map cloud: voxel spacing differs between axes '
                                f'({(hi - lo) / n:.6g} vs {res:.6g} m)')
        if resolution is not None and abs(float(resolution) - res) > 1e-3 * res:
            raise GridError(f'cost map cloud spacing {res:.6g} m differs from the given '
                            f'resolution {resolution} m')
    res = round(res, 6) if res >= 1e-5 else res
    if not res > 0:
        raise GridError('cost map cloud: resolution must be > 0')
    lows = np.array([lo for lo, _, _ in axes])
    rel = (xyz - lows) / res
    ijk = np.round(rel).astype(np.int64)
    if np.max(np.abs(rel - ijk)) > 0.05:
        raise GridError('cost map cloud points are not on a regular lattice')
    shape = tuple(int(ijk[:, a].max()) + 1 for a in range(3))
    size = int(np.prod(shape))
    if size != xyz.shape[0]:
        raise GridError(f'cost map cloud has {xyz.shape[0]} points, its lattice {shape} has '
                        f'{size} voxels')
    flat = np.ravel_multi_index(tuple(ijk.T), shape)
    if np.unique(flat).size != size:
        raise GridError('cost map cloud repeats voxels (and lacks others)')
    origin = np.round(lows - 0.5 * res, 6)
    grid = VoxelGrid(origin, res, shape, msg.header.frame_id)
    if expected is not None:
        check_grid_matches(grid, expected, tolerance)
        grid = expected
    values = np.empty(size, dtype=np.float64)
    values[flat] = cost
    return CostMap(grid, values.reshape(shape), mode=mode)
