"""Tests of hacoll_ros.core.pose_math, the one rpy / quaternion module, and its wrappers."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hacoll_ros.core import pose_math
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.robot.robot_model import pose_from_xyz_quat, pose_matrix, quat_from_matrix
from hacoll_ros.core.human.skeleton import (rotation_from_quat, rotation_from_rpy,
                                            transform_from_xyz_quat, transform_from_xyz_rpy)


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _quat_matrix(q):
    """Textbook unit-quaternion rotation (x, y, z, w)."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_rpy_is_fixed_axis_urdf_convention_in_every_wrapper():
    rng = np.random.default_rng(0)
    for rpy in rng.uniform(-4, 4, (50, 3)):
        expected = _rz(rpy[2]) @ _ry(rpy[1]) @ _rx(rpy[0])
        for R in (pose_math.rpy_to_matrix(rpy), rotation_from_rpy(rpy),
                  pose_matrix([0, 0, 0], rpy)[:3, :3],
                  transform_from_xyz_rpy([1, 2, 3], rpy)[:3, :3]):
            np.testing.assert_allclose(R, expected, atol=1e-14)
        np.testing.assert_allclose(pose_math.rpy_to_matrix(rpy),
                                   Rotation.from_euler('xyz', rpy).as_matrix(), atol=1e-15)
    T = transform_from_xyz_rpy([1, 2, 3], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(T[:3, 3], [1, 2, 3])
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])


def test_quaternions_round_trip_in_every_wrapper():
    rng = np.random.default_rng(1)
    for q in rng.normal(size=(50, 4)):
        expected = _quat_matrix(q)
        for R in (pose_math.quat_to_matrix(q), rotation_from_quat(q),
                  transform_from_xyz_quat([0, 0, 0], q)[:3, :3],
                  pose_from_xyz_quat([0, 0, 0, *q])[:3, :3]):
            np.testing.assert_allclose(R, expected, atol=1e-14)
        back = quat_from_matrix(expected)
        assert back[3] >= 0
        np.testing.assert_allclose(back, np.sign(q[3]) * q / np.linalg.norm(q), atol=1e-12)
        np.testing.assert_allclose(pose_math.matrix_to_quat(expected), back)


def test_quaternion_errors_are_kept():
    with pytest.raises(ConfigError, match='zero norm'):
        rotation_from_quat([0, 0, 0, 0])
    with pytest.raises(ConfigError, match='zero norm'):
        rotation_from_quat([1e-12, 0, 0, 0])          # below the 1e-9 threshold
    with pytest.raises(ConfigError, match='4 finite numbers'):
        rotation_from_quat([0, 0, np.nan, 1])
    with pytest.raises(ConfigError, match='zero length'):
        pose_from_xyz_quat([0, 0, 0, 0, 0, 0, 0])
    with pytest.raises(ConfigError, match='xyz must be 3 finite'):
        transform_from_xyz_rpy([0, 0], [0, 0, 0])
    # huge components: normalized without overflow (the old code's |q| was inf -> garbage)
    np.testing.assert_allclose(rotation_from_quat([0, 0, 1e200, 1e200]), _rz(math.pi / 2),
                               atol=1e-12)
    assert pose_math.quat_norm([0, 0, 3e200, 4e200]) == pytest.approx(5e200)


def test_matrix_to_quat_of_a_stack_equals_the_loop():
    rng = np.random.default_rng(4)
    R = Rotation.random(50, random_state=5).as_matrix()
    R[0] = np.diag([1.0, -1.0, -1.0])                   # w = 0 exactly
    T = np.tile(np.eye(4), (50, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, rng.normal(size=(50, 3))
    for stack in (R, T):
        batch = pose_math.matrix_to_quat(stack)
        assert batch.shape == (50, 4) and np.all(batch[:, 3] >= 0)
        np.testing.assert_array_equal(batch, [pose_math.matrix_to_quat(m) for m in stack])
