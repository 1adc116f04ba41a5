"""Tests of hacoll_ros.core.robot_model: batched FK vs pinocchio and UR DH, IK, URDF loading."""

import math

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.robot_model import (
    UR_DH, UR_JOINT_NAMES, IkOptions, JointLimits, RobotModel, SampleOptions,
    dh_forward_kinematics, example_robot_data_dir, generated_ur_urdf, pose_from_xyz_quat,
    pose_matrix, quat_from_matrix)

# UR's DH ``base`` frame is base_link rotated by pi about z
RZ_PI = np.diag([-1.0, -1.0, 1.0, 1.0])
MODELS = ('ur5e', 'ur3', 'ur5', 'ur10')


@pytest.fixture(scope='module')
def ur5e():
    return RobotModel.from_name('ur5e', base_pose=pose_matrix([0.1, -0.2, 0.05], [0, 0, 0.4]))


@pytest.mark.parametrize('name', MODELS)
def test_batch_fk_equals_pinocchio_per_configuration(name):
    base = pose_matrix([0.3, 0.1, -0.2], [0.1, -0.2, 0.3])
    robot = RobotModel.from_name(name, base_pose=base)
    q = np.random.default_rng(1).uniform(robot.limits.lower, robot.limits.upper, (40, 6))
    points, ee = robot.forward(q)
    R, p = robot.joint_frames(q)
    assert points.shape == (40, robot.num_points, 3) and ee.shape == (40, 4, 4)
    for k in range(len(q)):
        frames = robot.joint_frames_pinocchio(q[k])
        np.testing.assert_allclose(R[k], frames[:, :3, :3], atol=1e-12)
        np.testing.assert_allclose(p[k], frames[:, :3, 3], atol=1e-12)
        np.testing.assert_allclose(ee[k], robot.ee_pose_pinocchio(q[k]), atol=1e-12)
        expected = np.concatenate([
            (frames[j, :3, :3] @ robot.points_local[j].T).T + frames[j, :3, 3]
            for j in range(6)])
        np.testing.assert_allclose(points[k], expected, atol=1e-12)
    # the other entry points agree with forward()
    np.testing.assert_allclose(robot.sample_points(q), points, atol=1e-14)
    np.testing.assert_allclose(robot.ee_pose(q), ee, atol=1e-14)
    np.testing.assert_allclose(robot.sample_points_xyz(q).transpose(1, 2, 0), points,
                               atol=1e-14)


@pytest.mark.parametrize('name', MODELS)
def test_fk_matches_ur_dh_table(name):
    robot = RobotModel.from_name(name)
    q = np.random.default_rng(2).uniform(-math.pi, math.pi, (25, 6))
    ee = robot.ee_pose(q)
    for k in range(len(q)):
        dh = RZ_PI @ dh_forward_kinematics(UR_DH[name], q[k])
        np.testing.assert_allclose(ee[k], dh, atol=1e-9)


def test_zero_configuration_reach_of_ur5e():
    robot = RobotModel.from_name('ur5e')
    d1, a2, a3, d4, d5, d6 = UR_DH['ur5e']
    # at q = 0 the arm is stretched along +x of base_link: x = -(a2 + a3), y = d4 + d6
    pos = robot.ee_pose(np.zeros(6))[:3, 3]
    np.testing.assert_allclose(pos, [-(a2 + a3), d4 + d6, d1 - d5], atol=1e-12)


def test_batch_shapes_broadcast(ur5e):
    q = np.zeros((2, 3, 6))
    pts, ee = ur5e.forward(q)
    assert pts.shape == (2, 3, ur5e.num_points, 3) and ee.shape == (2, 3, 4, 4)
    single = ur5e.sample_points(np.zeros(6))
    assert single.shape == (ur5e.num_points, 3)
    with pytest.raises(ConfigError):
        ur5e.forward(np.zeros(5))


def test_joint_names_limits_and_prefix():
    robot = RobotModel.from_name('ur5e', tf_prefix='left_')
    assert robot.joint_names == tuple('left_' + n for n in UR_JOINT_NAMES)
    np.testing.assert_allclose(robot.limits.upper, [2 * math.pi] * 2 + [math.pi]
                               + [2 * math.pi] * 3)
    np.testing.assert_allclose(robot.limits.lower, -robot.limits.upper)
    np.testing.assert_allclose(robot.limits.velocity, math.pi)
    np.testing.assert_allclose(robot.limits.acceleration, 5.0)
    names = ['left_wrist_3_joint', 'left_elbow_joint', 'left_shoulder_pan_joint',
             'left_shoulder_lift_joint', 'left_wrist_1_joint', 'left_wrist_2_joint', 'extra']
    idx = robot.joint_index(names)
    assert [names[i] for i in idx] == list(robot.joint_names)
    # unprefixed names are accepted too
    assert list(robot.joint_index(list(UR_JOINT_NAMES))) == list(range(6))
    with pytest.raises(ConfigError):
        robot.joint_index(names[:3])


def test_urdf_string_and_file_give_the_same_kinematics():
    q = np.random.default_rng(3).uniform(-2, 2, (10, 6))
    built = RobotModel.from_name('ur5e')
    from_xml = RobotModel.from_urdf(generated_ur_urdf('ur5e'))
    np.testing.assert_allclose(from_xml.ee_pose(q), built.ee_pose(q), atol=1e-12)
    path = example_robot_data_dir() / 'ur5_robot.urdf'
    from_file = RobotModel.from_urdf(str(path))
    np.testing.assert_allclose(from_file.ee_pose(q), RobotModel.from_name('ur5').ee_pose(q),
                               atol=1e-12)
    # a /robot_description with tf_prefix'ed names (as the UR driver publishes it)
    xml = generated_ur_urdf('ur5e')
    for n in list(UR_JOINT_NAMES) + ['tool0']:
        xml = xml.replace(f'"{n}"', f'"arm_{n}"')
    prefixed = RobotModel.from_urdf(xml, tf_prefix='arm_')
    assert prefixed.joint_names == tuple('arm_' + n for n in UR_JOINT_NAMES)
    assert prefixed.ee_frame == 'arm_tool0'
    np.testing.assert_allclose(prefixed.ee_pose(q), built.ee_pose(q), atol=1e-12)


def modern_ur_urdf(name='ur5e', prefix=''):
    """URDF in the layout of Universal_Robots_ROS2_Description (DH joints, all axes z)."""
    d1, a2, a3, d4, d5, d6 = UR_DH[name]
    pi = math.pi
    joints = [('shoulder_pan_joint', 'base_link_inertia', 'shoulder_link', (0, 0, d1),
               (0, 0, 0)),
              ('shoulder_lift_joint', 'shoulder_link', 'upper_arm_link', (0, 0, 0),
               (pi / 2, 0, 0)),
              ('elbow_joint', 'upper_arm_link', 'forearm_link', (a2, 0, 0), (0, 0, 0)),
              ('wrist_1_joint', 'forearm_link', 'wrist_1_link', (a3, 0, d4), (0, 0, 0)),
              ('wrist_2_joint', 'wrist_1_link', 'wrist_2_link', (0, -d5, 0), (pi / 2, 0, 0)),
              ('wrist_3_joint', 'wrist_2_link', 'wrist_3_link', (0, d6, 0), (pi / 2, pi, pi))]
    links = ['world', 'base_link', 'base_link_inertia', 'shoulder_link', 'upper_arm_link',
             'forearm_link', 'wrist_1_link', 'wrist_2_link', 'wrist_3_link', 'flange', 'tool0',
             'base']
    out = ['<robot name="ur">']
    for link in links:
        out.append(f'<link name="{prefix}{link}"/>')

    def fixed(n, p, c, xyz, rpy):
        out.append(f'<joint name="{prefix}{n}" type="fixed"><parent link="{prefix}{p}"/>'
                   f'<child link="{prefix}{c}"/><origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}" '
                   f'rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/></joint>')
    fixed('world_joint', 'world', 'base_link', (0, 0, 0), (0, 0, 0))
    fixed('base_link-base_link_inertia', 'base_link', 'base_link_inertia', (0, 0, 0), (0, 0, pi))
    fixed('base_link-base_fixed_joint', 'base_link', 'base', (0, 0, 0), (0, 0, pi))
    for n, p, c, xyz, rpy in joints:
        lim = pi if n == 'elbow_joint' else 2 * pi
        out.append(f'<joint name="{prefix}{n}" type="revolute"><parent link="{prefix}{p}"/>'
                   f'<child link="{prefix}{c}"/><origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}" '
                   f'rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/><axis xyz="0 0 1"/>'
                   f'<limit effort="150" lower="{-lim}" upper="{lim}" velocity="3.14159"/>'
                   '</joint>')
    fixed('wrist_3-flange', 'wrist_3_link', 'flange', (0, 0, 0), (0, -pi / 2, -pi / 2))
    fixed('flange-tool0', 'flange', 'tool0', (0, 0, 0), (pi / 2, 0, pi / 2))
    out.append('</robot>')
    return '\n'.join(out)


def test_ros2_description_layout_and_gripper_urdf():
    q = np.random.default_rng(6).uniform(-3, 3, (20, 6))
    robot = RobotModel.from_urdf(modern_ur_urdf('ur5e', 'left_'), tf_prefix='left_')
    assert robot.joint_names == tuple('left_' + n for n in UR_JOINT_NAMES)
    assert robot.ee_frame == 'left_tool0'
    np.testing.assert_allclose(robot.ee_pose(q), RobotModel.from_name('ur5e').ee_pose(q),
                               atol=1e-12)
    for k in range(5):
        np.testing.assert_allclose(robot.ee_pose(q[k]), robot.ee_pose_pinocchio(q[k]),
                                   atol=1e-12)
    # extra (gripper) joints are locked: the arm stays 6-DOF with the same kinematics
    gripper = RobotModel.from_urdf(str(example_robot_data_dir() / 'ur5_gripper.urdf'))
    assert gripper.joint_names == UR_JOINT_NAMES
    np.testing.assert_allclose(gripper.ee_pose(q), RobotModel.from_name('ur5').ee_pose(q),
                               atol=1e-6)


def test_bad_models_are_refused():
    with pytest.raises(ConfigError):
        RobotModel.from_name('ur99')
    with pytest.raises(ConfigError):
        RobotModel.from_urdf('<robot name="x"><link name="a"/></robot>')
    with pytest.raises(ConfigError):
        RobotModel.from_urdf('/nonexistent/robot.urdf')
    with pytest.raises(ConfigError):
        RobotModel.from_urdf('<robot name="broken"><link')
    with pytest.raises(ConfigError):
        SampleOptions(spacing=0.0)
    with pytest.raises(ConfigError):
        JointLimits(np.zeros(6), np.zeros(6), np.ones(6), np.ones(6))


def test_sample_points_lie_on_the_link_chain(ur5e):
    q = np.random.default_rng(4).uniform(-3, 3, (20, 6))
    pts = ur5e.sample_points(q)
    R, p = ur5e.joint_frames(q)
    # every centre is within the link's reach of its own joint origin, spacing bounded
    for j in range(6):
        sel = ur5e.point_link == j
        d = np.linalg.norm(pts[:, sel] - p[:, j, None, :], axis=-1)
        assert d.max() < 0.7
    local = ur5e.points_local[2]          # forearm: a straight leg along its axis
    gaps = np.linalg.norm(np.diff(local, axis=0), axis=1)
    assert gaps.max() <= ur5e.sample_options.spacing + 1e-9
    assert ur5e.point_radii.shape == (ur5e.num_points,)
    dense = RobotModel.from_name('ur5e', sample_options=SampleOptions(spacing=0.03,
                                                                      surface_points=4))
    assert dense.num_points > 4 * ur5e.num_points


def test_ik_round_trip(ur5e):
    rng = np.random.default_rng(5)
    for _ in range(8):
        q = rng.uniform(ur5e.limits.lower / 2, ur5e.limits.upper / 2)
        target = ur5e.ee_pose(q)
        res = ur5e.ik(target, seeds=q + rng.normal(0, 0.2, 6), rng=rng)
        assert res.success, res
        np.testing.assert_allclose(ur5e.ee_pose(res.q), target, atol=1e-4)
        assert ur5e.within_limits(res.q)
    # pose given as x y z qx qy qz qw
    T = ur5e.ee_pose(np.array([0.3, -1.2, 1.4, -1.8, -1.57, 0.2]))
    pose7 = np.concatenate([T[:3, 3], quat_from_matrix(T[:3, :3])])
    np.testing.assert_allclose(pose_from_xyz_quat(pose7), T, atol=1e-12)
    res = ur5e.ik(pose7, seeds=np.zeros(6), rng=rng)
    assert res.success
    np.testing.assert_allclose(ur5e.ee_pose(res.q), T, atol=1e-4)


def test_ik_reports_no_solution_for_unreachable_pose(ur5e):
    far = pose_matrix([3.0, 0.0, 0.5])
    res = ur5e.ik(far, rng=np.random.default_rng(0), options=IkOptions(restarts=3))
    assert res.status == 'no_solution' and not res.success
    assert res.position_error > 1.0
    assert res.attempts == 4
    assert ur5e.within_limits(res.q)
    with pytest.raises(ConfigError):
        ur5e.ik(np.full(7, np.nan))


def test_ik_prefers_the_solution_nearest_the_reference(ur5e):
    q_ref = np.array([0.5, -1.3, 1.6, -1.9, -1.57, 0.3])
    T = ur5e.ee_pose(q_ref)
    res = ur5e.ik(T, seeds=q_ref + 0.05, rng=np.random.default_rng(1), reference=q_ref)
    assert res.success
    np.testing.assert_allclose(res.q, q_ref, atol=1e-3)
