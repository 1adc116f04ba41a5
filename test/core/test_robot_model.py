"""Tests of core.robot.robot_model: batched FK vs pinocchio and UR DH, IK, URDF loading."""

import math

import numpy as np
import pinocchio as pin
import pytest

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.robot.robot_model import (
    DEFAULT_LINK_RADII, PANDA_ACCELERATION_LIMITS, PANDA_JOINT_NAMES, UR_DH, UR_JOINT_NAMES,
    IkOptions, JointLimits, RobotModel, SampleOptions, dh_forward_kinematics,
    example_robot_data_dir, example_robot_data_robots, generated_ur_urdf, pose_from_xyz_quat,
    pose_matrix, quat_from_matrix)
from hacoll_ros.core.maps.scene import default_config_dir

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


@pytest.mark.parametrize('name', ('ur5e', 'panda'))
def test_one_configuration_is_the_batch_bit_for_bit(name):
    # one configuration takes its own path (Python floats): bit for bit the batched frames'
    # points of that configuration alone (a longer batch may differ in the last bit: its
    # vectorized cos / sin and matrix product)
    robot = RobotModel.from_name(name, base_pose=pose_matrix([0.1, -0.2, 0.05], [0.1, 0, 0.4]))
    rng = np.random.default_rng(3)
    q = rng.uniform(-2 * np.pi, 2 * np.pi, (200, robot.dof))
    batch = robot.sample_points(q)
    for k in range(len(q)):
        cols, pos = robot._frames(q[k:k + 1])
        alone = robot._points_xyz(cols, pos).transpose(1, 2, 0)[0]
        assert np.array_equal(robot.sample_points(q[k]), alone)
        assert np.array_equal(robot.sample_points(q[k:k + 1])[0], alone)
        np.testing.assert_allclose(alone, batch[k], rtol=0, atol=1e-14)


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


@pytest.mark.parametrize('closed_form', [True, False])
def test_ik_round_trip(ur5e, closed_form):
    rng = np.random.default_rng(5)
    opts = IkOptions(closed_form=closed_form)
    for _ in range(8):
        q = rng.uniform(ur5e.limits.lower / 2, ur5e.limits.upper / 2)
        target = ur5e.ee_pose(q)
        res = ur5e.ik(target, seeds=q + rng.normal(0, 0.2, 6), rng=rng, options=opts)
        assert (res.iterations == 0) == closed_form
        assert res.success, res
        np.testing.assert_allclose(ur5e.ee_pose(res.q), target, atol=1e-4)
        assert ur5e.within_limits(res.q)
    # pose given as x y z qx qy qz qw
    T = ur5e.ee_pose(np.array([0.3, -1.2, 1.4, -1.8, -1.57, 0.2]))
    pose7 = np.concatenate([T[:3, 3], quat_from_matrix(T[:3, :3])])
    np.testing.assert_allclose(pose_from_xyz_quat(pose7), T, atol=1e-12)
    res = ur5e.ik(pose7, seeds=np.zeros(6), rng=rng, options=opts)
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


def test_ik_restarts_that_stall_give_up_early_and_the_goal_is_still_found(ur5e):
    # an unreachable pose: every restart stands still far away; with stall_iterations 30
    # each gives up after ~30 iterations of no progress instead of running all 200
    far = pose_matrix([3.0, 0.0, 0.5])
    stuck = ur5e.ik(far, rng=np.random.default_rng(0), options=IkOptions(restarts=3))
    full = ur5e.ik(far, rng=np.random.default_rng(0),
                   options=IkOptions(restarts=3, stall_iterations=0))
    assert full.iterations == 4 * 200
    assert stuck.iterations < 4 * 80 and not stuck.success
    assert stuck.position_error > 1.0 and full.position_error > 1.0      # no solution either way
    # a reachable pose nearest a reference: the same answer as without giving up
    q_ref = np.array([0.5, -1.3, 1.6, -1.9, -1.57, 0.3])
    T = ur5e.ee_pose(q_ref)
    for seed in range(5):
        res = ur5e.ik(T, seeds=q_ref + 0.3, rng=np.random.default_rng(seed), reference=q_ref,
                      options=IkOptions(closed_form=False))
        assert res.success
        np.testing.assert_allclose(res.q, q_ref, atol=1e-3)
    for bad in (-1, 2.5, True):
        with pytest.raises(ConfigError, match='stall_iterations'):
            IkOptions(stall_iterations=bad)


@pytest.mark.parametrize('closed_form', [True, False])
def test_ik_prefers_the_solution_nearest_the_reference(ur5e, closed_form):
    q_ref = np.array([0.5, -1.3, 1.6, -1.9, -1.57, 0.3])
    T = ur5e.ee_pose(q_ref)
    res = ur5e.ik(T, seeds=q_ref + 0.05, rng=np.random.default_rng(1), reference=q_ref,
                  options=IkOptions(closed_form=closed_form))
    assert res.success
    np.testing.assert_allclose(res.q, q_ref, atol=1e-3)


# -- any serial arm (issue 9): the Panda and generic URDFs ---------------------------------------
@pytest.fixture(scope='module')
def panda():
    return RobotModel.from_name('panda', base_pose=pose_matrix([0.2, -0.1, 0.05], [0, 0, 0.7]))


def _panda_urdf_path():
    return example_robot_data_robots() / 'panda_description' / 'urdf' / 'panda.urdf'


def test_panda_has_seven_joints_and_the_urdf_limits(panda):
    urdf = pin.buildModelFromUrdf(str(_panda_urdf_path()))   # independent read of the URDF
    arm = [i for i in range(1, urdf.njoints) if urdf.names[i].startswith('panda_joint')]
    assert panda.dof == 7 and panda.joint_names == tuple(urdf.names[i] for i in arm)
    assert panda.joint_names == PANDA_JOINT_NAMES
    idx = [urdf.idx_qs[i] for i in arm]
    np.testing.assert_array_equal(panda.limits.lower, urdf.lowerPositionLimit[idx])
    np.testing.assert_array_equal(panda.limits.upper, urdf.upperPositionLimit[idx])
    np.testing.assert_array_equal(panda.limits.velocity, urdf.velocityLimit[idx])
    np.testing.assert_array_equal(panda.limits.acceleration, PANDA_ACCELERATION_LIMITS)
    assert panda.ee_frame == 'panda_hand_tcp'
    assert not panda.within_limits(np.zeros(7))  # panda_joint4 upper limit is -0.0698 rad
    # the finger joints are locked, not planned: names of a JointState with fingers are picked
    names = list(panda.joint_names) + ['panda_finger_joint1', 'panda_finger_joint2']
    np.testing.assert_array_equal(panda.joint_index(names[::-1]), np.arange(8, 1, -1))


def test_panda_batch_fk_equals_pinocchio(panda):
    q = np.random.default_rng(11).uniform(panda.limits.lower, panda.limits.upper, (30, 7))
    points, ee = panda.forward(q)
    R, p = panda.joint_frames(q)
    assert points.shape == (30, panda.num_points, 3) and R.shape == (30, 7, 3, 3)
    # reference: the full URDF model (fingers at 0) in pinocchio, configuration by configuration
    full = pin.buildModelFromUrdf(str(_panda_urdf_path()))
    data = full.createData()
    fid = full.getFrameId('panda_hand_tcp')
    for k in range(len(q)):
        qf = np.concatenate([q[k], [0.0, 0.0]])
        pin.framesForwardKinematics(full, data, qf)
        np.testing.assert_allclose(ee[k], panda.base_pose @ data.oMf[fid].homogeneous,
                                   atol=1e-12)
        frames = panda.joint_frames_pinocchio(q[k])
        for j in range(7):
            np.testing.assert_allclose(frames[j], panda.base_pose @ data.oMi[j + 1].homogeneous,
                                       atol=1e-12)
        np.testing.assert_allclose(R[k], frames[:, :3, :3], atol=1e-12)
        np.testing.assert_allclose(p[k], frames[:, :3, 3], atol=1e-12)
        expected = np.concatenate([
            (frames[j, :3, :3] @ panda.points_local[j].T).T + frames[j, :3, 3]
            for j in range(7)])
        np.testing.assert_allclose(points[k], expected, atol=1e-12)
    np.testing.assert_allclose(panda.sample_points_xyz(q).transpose(1, 2, 0), points,
                               atol=1e-14)
    with pytest.raises(ConfigError, match=r'\(\.\.\., 7\)'):
        panda.forward(np.zeros(6))


def test_panda_link_radii_come_from_the_collision_meshes(panda):
    assert panda.link_radii_source == 'collision geometry'
    assert len(panda.link_radii) == 7
    # every collision-mesh vertex of a link that lies beside one of its legs is inside the
    # capsule of that leg (the radius bounds the cross-section), recomputed here from the STL
    share = example_robot_data_robots().parent.parent
    full = pin.buildModelFromUrdf(str(_panda_urdf_path()))
    geom = pin.buildGeomFromUrdf(full, str(_panda_urdf_path()), pin.GeometryType.COLLISION,
                                 package_dirs=[str(share)])
    legs = panda.link_legs()
    for obj in geom.geometryObjects:
        j = int(obj.parentJoint)
        if not 1 <= j <= 7 or not hasattr(obj.geometry, 'vertices'):
            continue
        v = np.asarray(obj.geometry.vertices()) @ obj.placement.rotation.T \
            + obj.placement.translation
        r = panda.link_radii[j - 1]
        for a, b in legs[j - 1]:
            d = b - a
            if d @ d < 1e-12:
                continue
            t = (v - a) @ d / (d @ d)
            inside = (t >= 0) & (t <= 1)
            perp = np.linalg.norm(v - (a + t[:, None] * d), axis=1)[inside]
            assert np.all(perp <= r + 1e-12)
    assert 0.05 < min(panda.link_radii) and max(panda.link_radii) < 0.2
    # a table overrides the geometry; the UR presets keep their table
    table = RobotModel.from_name('panda', sample_options=SampleOptions(link_radii=(0.08,)))
    assert table.link_radii == (0.08,) * 7 and table.link_radii_source == 'table'
    assert RobotModel.from_name('ur5').link_radii == DEFAULT_LINK_RADII


def test_panda_ik_round_trip(panda):
    rng = np.random.default_rng(12)
    mid = 0.5 * (panda.limits.lower + panda.limits.upper)
    half = 0.4 * (panda.limits.upper - panda.limits.lower)
    for _ in range(4):
        q = rng.uniform(mid - half, mid + half)
        target = panda.ee_pose(q)
        res = panda.ik(target, seeds=q + rng.normal(0, 0.1, 7), rng=rng, reference=q)
        assert res.success, res
        np.testing.assert_allclose(panda.ee_pose(res.q), target, atol=1e-4)
        assert panda.within_limits(res.q)


def _chain_urdf(n, name='arm'):
    """A generic n-joint revolute arm without meshes (alternating z / y axes)."""
    out = [f'<robot name="{name}">', '<link name="base"/>']
    parent = 'base'
    for i in range(1, n + 1):
        out.append(f'<link name="l{i}"/>')
        axis = '0 0 1' if i % 2 else '0 1 0'
        out.append(f'<joint name="j{i}" type="revolute"><parent link="{parent}"/>'
                   f'<child link="l{i}"/><origin xyz="0 0 0.2" rpy="0 0 0"/>'
                   f'<axis xyz="{axis}"/><limit effort="1" lower="-2" upper="2" '
                   f'velocity="{1.0 + 0.1 * i}"/></joint>')
        parent = f'l{i}'
    out.append('<link name="tip"/><joint name="tip_joint" type="fixed">'
               f'<parent link="{parent}"/><child link="tip"/><origin xyz="0 0 0.1"/></joint>')
    out.append('<link name="finger"/><joint name="finger_joint" type="prismatic">'
               f'<parent link="{parent}"/><child link="finger"/><axis xyz="1 0 0"/>'
               '<limit effort="1" lower="0" upper="0.04" velocity="0.1"/></joint>')
    out.append('</robot>')
    return '\n'.join(out)


@pytest.mark.parametrize('n', [3, 7, 9])
def test_any_revolute_chain_from_a_urdf_string(n):
    robot = RobotModel.from_urdf(_chain_urdf(n), tf_prefix='x_', acceleration=3.0)
    assert robot.dof == n and robot.joint_names == tuple(f'x_j{i}' for i in range(1, n + 1))
    np.testing.assert_allclose(robot.limits.velocity, 1.0 + 0.1 * np.arange(1, n + 1))
    np.testing.assert_allclose(robot.limits.acceleration, np.full(n, 3.0))
    assert robot.ee_frame == 'tip'          # the last frame on the last joint
    # no meshes: the default table, last value repeated
    assert robot.link_radii_source == 'default table'
    assert robot.link_radii == tuple(DEFAULT_LINK_RADII[:n]) + (DEFAULT_LINK_RADII[-1],) * (
        n - len(DEFAULT_LINK_RADII))
    q = np.random.default_rng(n).uniform(-2, 2, (12, n))
    ee = robot.ee_pose(q)
    for k in range(len(q)):
        np.testing.assert_allclose(ee[k], robot.ee_pose_pinocchio(q[k]), atol=1e-12)
    # arm_joints picks a sub-chain, the rest is locked
    sub = RobotModel.from_urdf(_chain_urdf(n), arm_joints=['j1', 'j2'])
    assert sub.joint_names == ('j1', 'j2')
    with pytest.raises(ConfigError, match='not in the model'):
        RobotModel.from_urdf(_chain_urdf(n), arm_joints=['j1', 'nope'])


def test_scene_tasks_are_checked_against_the_model(tmp_path):
    from hacoll_ros.core.maps.scene import Scene
    scene = Scene.load(default_config_dir() / 'scenes' / 'panda.yaml')
    assert scene.tasks['a_to_b'].start.shape == (7,)
    robot = RobotModel.from_scene(scene)
    assert robot.dof == 7 and robot.name == 'panda'
    # the UR scene's 6-joint tasks on a Panda: refused, naming file, task and both counts
    ur = Scene.load()
    bad = Scene(frame=ur.frame, grid=ur.grid, obstacles=ur.obstacles, robot_model='panda',
                tasks=ur.tasks, source='ur_tasks.yaml')
    with pytest.raises(ConfigError, match=r'ur_tasks.yaml: tasks.a_to_b: .*6 joint values but '
                                          r'panda has 7 joints'):
        RobotModel.from_scene(bad)


def test_scene_config_tables_override_radii_and_accelerations():
    import yaml
    from hacoll_ros.core.maps.scene import Scene
    cfg = yaml.safe_load((default_config_dir() / 'scenes' / 'panda.yaml').read_text())['scene']
    cfg['robot']['link_radii'] = [0.09, 0.08]
    cfg['robot']['acceleration'] = 4.0
    robot = RobotModel.from_scene(Scene.from_dict(cfg))
    assert robot.link_radii == (0.09,) + (0.08,) * 6 and robot.link_radii_source == 'table'
    np.testing.assert_array_equal(robot.limits.acceleration, np.full(7, 4.0))
    np.testing.assert_array_equal(robot.limits.velocity, [2.175] * 4 + [2.61] * 3)  # URDF
    cfg['robot']['acceleration'] = [1.0, 2.0]
    with pytest.raises(ConfigError, match='one value or 7'):
        RobotModel.from_scene(Scene.from_dict(cfg))
    cfg['robot']['acceleration'] = [0.0]
    with pytest.raises(ConfigError, match=r'robot.acceleration: must be > 0'):
        Scene.from_dict(cfg)
