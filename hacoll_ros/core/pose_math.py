"""
Rigid-transform math in one place: fixed-axis rpy, quaternions, 4x4 transforms.

Quaternions through :class:`scipy.spatial.transform.Rotation`, imported when first needed (it
adds ~0.3 s to the start of every node process). Conventions (those of URDF and ROS):

* ``rpy`` is fixed-axis roll, pitch, yaw in radians, ``R = Rz(yaw) Ry(pitch) Rx(roll)``
  (scipy's extrinsic ``'xyz'``);
* quaternions are ``(x, y, z, w)`` (the order of ``geometry_msgs/Quaternion`` and scipy);
* transforms are (4, 4) homogeneous matrices, translations in metres.

Every other module (robot models, skeleton ingest, scene cameras, message conversions) calls
these; their own validation and error types stay in their wrappers.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from hacoll_ros.core.errors import ConfigError


def rpy_to_matrix(rpy: Sequence[float]) -> np.ndarray:
    """
    Rotation matrix (3, 3) of fixed-axis roll, pitch, yaw (rad): ``Rz(y) Ry(p) Rx(r)``.

    The closed form of the product (equal to scipy's ``Rotation.from_euler('xyz', rpy)`` to
    1e-15, tested): kept bit-identical to the code it replaced so that recorded results
    (``hacoll evaluate``) do not move in the last digit.
    """
    r, p, y = (float(v) for v in np.asarray(rpy, dtype=float).reshape(3))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def quat_norm(quat: Sequence[float]) -> float:
    """Euclidean norm of a finite 4-vector computed without overflow or underflow."""
    q = np.asarray(quat, dtype=float).reshape(-1)
    scale = float(np.max(np.abs(q))) if q.size else 0.0
    if not (scale > 0.0) or not np.isfinite(scale):
        return 0.0 if scale == 0.0 else float('inf')
    return scale * float(np.linalg.norm(q / scale))


def quat_to_matrix(quat: Sequence[float], min_norm: float = 1e-9, error: type = ConfigError
                   ) -> np.ndarray:
    """
    Rotation matrix (3, 3) of a quaternion ``(x, y, z, w)``, normalized here.

    Parameters
    ----------
    quat
        Four finite numbers; any scale (normalized without overflow).
    min_norm
        A quaternion whose norm is below this is refused ('quaternion has zero norm').
    error
        Exception type raised on bad input (a :class:`HacollError` subclass).

    """
    q = np.asarray(quat, dtype=float).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise error(f'quaternion must be 4 finite numbers (x, y, z, w), got {quat!r}')
    if quat_norm(q) < min_norm:
        raise error('quaternion has zero norm')
    from scipy.spatial.transform import Rotation   # lazy: ~0.3 s to import, per process
    return Rotation.from_quat(q / float(np.max(np.abs(q)))).as_matrix()


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """
    Return the unit quaternion ``(x, y, z, w)``, ``w >= 0``, of a rotation (3, 3) or (4, 4).

    A stack (N, 3, 3) or (N, 4, 4) gives (N, 4) in one call.
    """
    from scipy.spatial.transform import Rotation
    q = Rotation.from_matrix(np.asarray(R, dtype=float)[..., :3, :3]).as_quat()
    q = np.asarray(q, dtype=float)
    return np.where(q[..., 3:] < 0, -q, q)


def row_norms(x: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(x, axis=-1)`` of a real array: its arithmetic without its call cost."""
    return np.sqrt(np.add.reduce(x * x, axis=-1))


def vec3(value: Any, what: str, error: type = ConfigError) -> np.ndarray:
    """``value`` as 3 finite floats (``error`` naming ``what`` otherwise)."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise error(f'{what} must be 3 finite numbers, got {value!r}')
    return arr


def make_transform(xyz: Sequence[float], R: np.ndarray | None = None) -> np.ndarray:
    """Build the homogeneous transform (4, 4) of a translation (m) and a rotation (3, 3)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = np.asarray(xyz, dtype=float).reshape(3)
    return T


def xyz_rpy_to_matrix(xyz: Sequence[float], rpy: Sequence[float] = (0.0, 0.0, 0.0)
                      ) -> np.ndarray:
    """Homogeneous transform (4, 4) from a translation (m) and fixed-axis rpy (rad)."""
    return make_transform(xyz, rpy_to_matrix(rpy))


def xyz_quat_to_matrix(xyz: Sequence[float], quat: Sequence[float]) -> np.ndarray:
    """Homogeneous transform (4, 4) from a translation (m) and a quaternion (x, y, z, w)."""
    return make_transform(xyz, quat_to_matrix(quat))


def matrix_to_xyz_quat(T: np.ndarray) -> np.ndarray:
    """(7,) ``x y z qx qy qz qw`` of a (4, 4) transform (``w >= 0``)."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[:3, 3], matrix_to_quat(T[:3, :3])])
