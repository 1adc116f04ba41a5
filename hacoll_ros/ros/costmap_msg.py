"""
The planner-facing cost map on the wire: a compact, self-describing ``sensor_msgs/PointCloud2``.

Topic ``/human/costmap_grid`` (``costmap_publisher`` -> ``stomp_planner``). Layout (format
``hacoll_grid=1``), 4 bytes per voxel plus ~250 bytes of description:

- ``header.frame_id``: the grid frame; ``header.stamp``: when the map was built.
- organized: ``height`` = nx * ny, ``width`` = nz; row r = (i, j) with ``r = i * ny + j``,
  column k: the voxels in C order of the grid (x slowest, z fastest); ``is_dense`` true.
- ``fields[0]``: ``cost``, FLOAT32, offset 0, count 1; ``point_step`` 4, ``row_step`` 4 * nz.
- further fields with ``count`` 0 (they occupy no bytes, every PointCloud2 reader skips or
  ignores them) carry the description as ``key=value`` names:
  ``hacoll_grid=1`` (format and version), ``shape=nx,ny,nz``, ``origin=x,y,z`` (metres, the
  grid's lower corner, Python ``repr`` of float64: exact round trip), ``resolution=r``
  (metres), ``order=x,y,z`` (the axis order above), ``mode=occ_sdf`` and
  ``layers=penetration,obstacles`` (which cost it is); from ``costmap_publisher`` also
  ``history=N`` (the sum of the occupancy counts H the map was built from; 0: no person
  history yet, the obstacles-only map it publishes before the first ``human/occupancy``) and
  ``occupied=M`` (voxels with H > 0); :func:`grid_history` reads them (None when absent).

Why PointCloud2 and not ``std_msgs/Float32MultiArray``: the map needs a ``header`` (the
frame decides where the map is, the stamp how old it is) and a multi-array has none, so frame
and time would have to hide in ``layout.dim[].label`` strings; a PointCloud2's frame and stamp
are where every ROS tool (tf, rosbag2, Foxglove, ``ros2 topic``) expects them, its bytes are one
``uint8[]`` blob (copied, not converted element by element), and the old dense x y z cost cloud
is also a PointCloud2, so one subscription reads both (:func:`decode_costmap` tells them apart by
their fields). The geometry travels in the message itself, so a map decodes only onto the grid
it was built on; :func:`decode_costmap` with ``expected`` additionally refuses a grid that is not
the consumer's (``check_grid_matches``).
"""

from __future__ import annotations

import math

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import GridError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.ros.conversions import (_stamp, check_grid_matches, cloud_to_costmap,
                                        GridMismatchError, MessageError)

#: The field name that marks (and versions) the format.
FORMAT_FIELD = 'hacoll_grid=1'
_FORMAT_KEY = 'hacoll_grid'
_ORDER = 'x,y,z'


def _describe(name: str) -> PointField:
    return PointField(name=name, offset=4, datatype=PointField.FLOAT32, count=0)


def costmap_to_grid_cloud(costmap: CostMap, stamp=None, layers: str = '',
                          history: tuple[int, int] | None = None) -> PointCloud2:
    """
    Encode a cost map as the ``hacoll_grid=1`` cloud of the module doc.

    Parameters
    ----------
    costmap
        The map (its grid gives frame, origin, resolution and shape).
    stamp
        ``builtin_interfaces/Time`` or integer nanoseconds (``None``: zero).
    layers
        The layer list of the cost (``penetration,obstacles``), for the description.
    history
        (sum of the counts H, voxels with H > 0) of the occupancy the map was built from, for
        the ``history`` and ``occupied`` descriptions; None: not described.

    """
    g = costmap.grid
    nx, ny, nz = (int(n) for n in g.shape)
    origin = ','.join(repr(float(v)) for v in g.origin)
    msg = PointCloud2()
    msg.header = Header(frame_id=g.frame, stamp=_stamp(stamp))
    msg.height = nx * ny
    msg.width = nz
    msg.fields = [PointField(name='cost', offset=0, datatype=PointField.FLOAT32, count=1),
                  _describe(FORMAT_FIELD), _describe(f'shape={nx},{ny},{nz}'),
                  _describe(f'origin={origin}'),
                  _describe(f'resolution={float(g.resolution)!r}'),
                  _describe(f'order={_ORDER}'), _describe(f'mode={costmap.mode}'),
                  _describe(f'layers={layers}')]
    if history is not None:
        msg.fields += [_describe(f'history={int(history[0])}'),
                       _describe(f'occupied={int(history[1])}')]
    msg.is_bigendian = False
    msg.point_step = 4
    msg.row_step = 4 * nz
    msg.is_dense = True
    msg.data = np.ascontiguousarray(costmap.values, dtype='<f4').tobytes()
    return msg


def is_grid_cloud(msg: PointCloud2) -> bool:
    """Return True when the cloud declares the ``hacoll_grid`` format (any version)."""
    return any(f.name.split('=', 1)[0] == _FORMAT_KEY for f in msg.fields)


def grid_description(msg: PointCloud2) -> dict[str, str]:
    """Return the ``key=value`` descriptions of the zero-count fields (MessageError on repeats)."""
    out: dict[str, str] = {}
    for f in msg.fields:
        if f.count == 0 and '=' in f.name:
            key, value = f.name.split('=', 1)
            if key in out:
                raise MessageError(f'cost map grid cloud repeats the description {key!r}')
            out[key] = value
    return out


def grid_history(msg: PointCloud2) -> tuple[int, int] | None:
    """
    Return (history, occupied) of a grid cloud: the counts H it was built from, or None.

    None when the cloud does not describe them (an old publisher, the dense cloud); a
    description that is not two integers >= 0 is a :class:`MessageError`.
    """
    desc = grid_description(msg)
    if 'history' not in desc and 'occupied' not in desc:
        return None
    try:
        out = (int(desc['history']), int(desc['occupied']))
    except (KeyError, ValueError):
        out = (-1, -1)
    if min(out) < 0:
        raise MessageError('cost map grid cloud: history and occupied must both be integers '
                           f'>= 0, got {desc.get("history")!r}, {desc.get("occupied")!r}')
    return out


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(',')]
    except ValueError:
        vals = []
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise MessageError(f'cost map grid cloud: {what} must be {n} finite numbers, got '
                           f'{text!r}')
    return vals


def grid_cloud_geometry(msg: PointCloud2) -> VoxelGrid:
    """
    Return the grid a ``hacoll_grid=1`` cloud describes.

    Raises
    ------
    MessageError
        Another format version, missing or malformed description, empty frame.

    """
    desc = grid_description(msg)
    version = desc.get(_FORMAT_KEY)
    if version != FORMAT_FIELD.split('=', 1)[1]:
        raise MessageError(f'cost map grid cloud has format {_FORMAT_KEY}={version}; this '
                           f'reader knows {FORMAT_FIELD}')
    missing = [k for k in ('shape', 'origin', 'resolution', 'order') if k not in desc]
    if missing:
        raise MessageError(f'cost map grid cloud lacks the descriptions {missing}')
    if desc['order'] != _ORDER:
        raise MessageError(f'cost map grid cloud: order {desc["order"]!r}, expected {_ORDER}')
    try:
        shape = tuple(int(v) for v in desc['shape'].split(','))
    except ValueError:
        shape = ()
    if len(shape) != 3 or min(shape) < 1:
        raise MessageError(f'cost map grid cloud: shape must be 3 integers >= 1, got '
                           f'{desc["shape"]!r}')
    origin = _floats(desc['origin'], 3, 'origin')
    (res,) = _floats(desc['resolution'], 1, 'resolution')
    if not res > 0:
        raise MessageError(f'cost map grid cloud: resolution must be > 0, got {res}')
    if not msg.header.frame_id:
        raise MessageError('cost map grid cloud has an empty frame_id')
    try:
        return VoxelGrid(np.asarray(origin), res, shape, msg.header.frame_id)
    except (GridError, ValueError) as exc:
        raise MessageError(f'cost map grid cloud: bad grid: {exc}') from None


def grid_cloud_to_costmap(msg: PointCloud2, expected: VoxelGrid | None = None,
                          tolerance: float = 0.05, mode: str | None = None) -> CostMap:
    """
    Decode a ``hacoll_grid=1`` cloud to a :class:`CostMap` on the grid it describes.

    Parameters
    ----------
    msg
        The cloud.
    expected
        The consumer's grid (the scene's): another frame is ``wrong_frame``, another shape,
        origin or resolution ``wrong_grid``; the returned map is on ``expected`` itself.
    tolerance
        Of ``check_grid_matches``, in voxels.
    mode
        Label of the returned map; ``None`` = the message's ``mode``.

    Raises
    ------
    MessageError
        Malformed description, layout, data length or non-finite costs.
    GridMismatchError
        With ``expected``: another frame or grid.

    """
    if expected is not None and msg.header.frame_id != expected.frame:
        raise GridMismatchError('wrong_frame', f'cost map frame {msg.header.frame_id!r} is '
                                f'not the scene grid frame {expected.frame!r}')
    grid = grid_cloud_geometry(msg)
    if expected is not None:
        check_grid_matches(grid, expected, tolerance)
    nx, ny, nz = grid.shape
    if (int(msg.height), int(msg.width)) != (nx * ny, nz):
        raise MessageError(f'cost map grid cloud is {msg.height} x {msg.width}, its shape '
                           f'{grid.shape} needs {nx * ny} x {nz}')
    cost = [f for f in msg.fields if f.name == 'cost']
    if len(cost) != 1 or cost[0].datatype != PointField.FLOAT32 or cost[0].count != 1:
        raise MessageError('cost map grid cloud needs one cost field, FLOAT32, count 1')
    offset, step, row = int(cost[0].offset), int(msg.point_step), int(msg.row_step)
    if step < 4 or offset < 0 or offset + 4 > step or row < nz * step:
        raise MessageError(f'cost map grid cloud: cost at offset {offset}, point_step {step}, '
                           f'row_step {row} do not fit width {nz}')
    data = msg.data
    need = (nx * ny - 1) * row + nz * step
    if len(data) < need:
        raise MessageError(f'cost map grid cloud has {len(data)} bytes, its layout needs '
                           f'{need}')
    dtype = np.dtype('>f4' if msg.is_bigendian else '<f4')
    buf = np.frombuffer(data, dtype=np.uint8)
    if step == 4 and row == 4 * nz and offset == 0:
        values = buf[:4 * nx * ny * nz].view(dtype)
    else:
        values = np.ndarray((nx * ny, nz), dtype=dtype, buffer=buf, offset=offset,
                            strides=(row, step))
    values = np.asarray(values, dtype=np.float64).reshape(grid.shape)
    if not np.all(np.isfinite(values)):
        raise MessageError('cost map grid cloud holds non-finite costs')
    label = mode if mode is not None else grid_description(msg).get('mode', '') or 'grid'
    return CostMap(expected if expected is not None else grid, values, mode=label)


def decode_costmap(msg: PointCloud2, expected: VoxelGrid | None = None,
                   mode: str | None = None, tolerance: float = 0.05) -> CostMap:
    """
    Decode either cost map cloud: ``hacoll_grid=1`` or the old dense x, y, z, cost cloud.

    The old cloud (``/human/costmap`` of ``costmap_publisher`` with ``dense_costmap`` true)
    goes through :func:`hacoll_ros.ros.conversions.cloud_to_costmap` with the same grid
    check. Anything else is a :class:`MessageError` naming both formats.
    """
    if is_grid_cloud(msg):
        return grid_cloud_to_costmap(msg, expected, tolerance, mode)
    names = {f.name for f in msg.fields}
    if {'x', 'y', 'z', 'cost'} <= names:
        return cloud_to_costmap(msg, mode or 'occ_sdf', expected=expected, tolerance=tolerance)
    raise MessageError(f'not a cost map cloud (fields {sorted(names)}): expected the '
                       f'{FORMAT_FIELD} grid cloud of human/costmap_grid or the dense '
                       'x, y, z, cost cloud')
