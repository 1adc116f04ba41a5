"""
The arm model, as one import: a facade over the three modules that implement it.

* :mod:`hacoll_ros.core.robot.robot_models` - presets (UR DH tables and generated URDF,
  example-robot-data UR and Panda), URDF loading, planning-joint selection, collision geometry;
* :mod:`hacoll_ros.core.robot.kinematics` - :class:`RobotModel` (joints, limits, link sample
spheres,
  batched numpy FK);
* :mod:`hacoll_ros.core.robot.ik` - damped least-squares IK.

Pose helpers (``pose_matrix``, ``pose_from_xyz_quat``, ``quat_from_matrix``, ``rpy_matrix``)
wrap :mod:`hacoll_ros.core.pose_math`. Every name importable from here before the split still
is.
"""

from hacoll_ros.core.robot.ik import IkOptions, IkResult, solve_ik
from hacoll_ros.core.robot.kinematics import (JointLimits, link_radii_from_geometry, RobotModel,
                                              SampleOptions)
from hacoll_ros.core.robot.robot_models import (
    ArmPreset, DEFAULT_ACCELERATION_LIMIT, DEFAULT_LINK_RADII, dh_forward_kinematics,
    example_robot_data_dir, example_robot_data_robots, generated_ur_urdf, load_preset,
    load_urdf, LoadedArm, PANDA_ACCELERATION_LIMITS, PANDA_JOINT_NAMES, pose_from_xyz_quat,
    pose_matrix, PRESETS, quat_from_matrix, reduce_to_arm, rpy_matrix, UR_ACCELERATION_LIMIT,
    UR_DH, UR_DH_ALPHA, UR_JOINT_NAMES, UR_VELOCITY_LIMIT)

__all__ = [
    'ArmPreset', 'DEFAULT_ACCELERATION_LIMIT', 'DEFAULT_LINK_RADII', 'dh_forward_kinematics',
    'example_robot_data_dir', 'example_robot_data_robots', 'generated_ur_urdf', 'IkOptions',
    'IkResult', 'JointLimits', 'link_radii_from_geometry', 'load_preset', 'load_urdf',
    'LoadedArm', 'PANDA_ACCELERATION_LIMITS', 'PANDA_JOINT_NAMES', 'pose_from_xyz_quat',
    'pose_matrix', 'PRESETS', 'quat_from_matrix', 'reduce_to_arm', 'RobotModel', 'rpy_matrix',
    'SampleOptions', 'solve_ik', 'UR_ACCELERATION_LIMIT', 'UR_DH', 'UR_DH_ALPHA',
    'UR_JOINT_NAMES', 'UR_VELOCITY_LIMIT',
]
