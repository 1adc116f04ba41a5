"""stomp_planner as a real process over DDS: goals in, controller-valid trajectories out.

A test node plays the rest of the system: the UR driver's /joint_states (with a tf_prefix) and
a small synthetic dense cost map on /human/costmap (costmap_to_cloud). Expected values come
from the core robot model (forward kinematics) and the validator check_jtc_trajectory.
"""

import json

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from hacoll_ros.core.costmap import CostMap
from hacoll_ros.core.robot_model import RobotModel
from hacoll_ros.core.scene import Scene
from hacoll_ros.ros.conversions import costmap_to_cloud
from hacoll_ros.ros.qos import COMMAND_QOS, LATCHED_QOS
from hacoll_ros.ros.trajectory_conversions import (check_jtc_trajectory, joint_state_msg,
                                                   joint_trajectory_arrays, matrix_to_pose,
                                                   pose_to_matrix)
from support.ros import (get_parameter, ros_node_fixture, set_parameters, spin_until, start_node,
                         stop_process, write_params)
from support.scenes import write_scene

UR_TOPIC = '/scaled_joint_trajectory_controller/joint_trajectory'
NODE = '/stomp_planner'
START = np.array([-0.2, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.9, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL2 = np.array([0.9, -1.6, 1.6, -1.6, -1.5708, 0.3])
IN_TABLE = np.array([0.0, -0.3, 1.5, -1.87, -1.5708, 0.0])
MAX_ACC = 4.0
FINAL = ('succeeded', 'failed', 'canceled')


def _scene(tmp_path):
    return write_scene(tmp_path / 'scene.yaml', origin=[-0.6, -0.6, -0.2], upper=[1.0, 1.4, 1.0],
                       resolution=0.1, robot={'model': 'ur5e', 'tf_prefix': 'arm_'},
                       obstacles=[{'type': 'box', 'name': 'table', 'center': [0.25, 0.25, -0.03],
                                   'size': [1.3, 1.5, 0.06]}])


def _costmap(scene):
    """A human-shaped bump of cost above the table, baseline 0.9 (the eq. 2 empty value)."""
    centres = scene.grid.centers()
    d = np.linalg.norm(centres - np.array([0.25, 0.5, 0.3]), axis=-1)
    return CostMap(scene.grid, 0.9 + 3.0 * np.exp(-(d / 0.2) ** 2))


class Probe:
    """The test's side: joint states out; status, feedback, trajectories, paths in."""

    def __init__(self, node, names):
        self.node = node
        self.names = list(names)
        self.q = None
        self.status = []
        self.feedback = []
        self.ur = []
        self.latched = []
        self.paths = []
        self.stats = None
        self.js_pub = node.create_publisher(JointState, '/joint_states', 10)
        self.map_pub = node.create_publisher(PointCloud2, '/human/costmap', LATCHED_QOS)
        self.goal_joints = node.create_publisher(JointState, f'{NODE}/goal_joints', COMMAND_QOS)
        self.goal_pose = node.create_publisher(PoseStamped, f'{NODE}/goal_pose', COMMAND_QOS)
        self.plan_cli = node.create_client(GetPlan, f'{NODE}/plan')
        self.cancel_cli = node.create_client(Trigger, f'{NODE}/cancel')
        self._subs = [
            node.create_subscription(String, f'{NODE}/status',
                                     lambda m: self.status.append(json.loads(m.data)),
                                     COMMAND_QOS),
            node.create_subscription(String, f'{NODE}/feedback',
                                     lambda m: self.feedback.append(json.loads(m.data)),
                                     COMMAND_QOS),
            node.create_subscription(String, f'{NODE}/stats', self._on_stats, LATCHED_QOS),
            node.create_subscription(JointTrajectory, UR_TOPIC, self.ur.append, COMMAND_QOS),
            node.create_subscription(JointTrajectory, f'{NODE}/trajectory', self.latched.append,
                                     LATCHED_QOS),
            node.create_subscription(Path, f'{NODE}/ee_path', self.paths.append, LATCHED_QOS),
        ]
        node.create_timer(0.05, self._publish_state)

    def _on_stats(self, msg):
        self.stats = json.loads(msg.data)

    def _publish_state(self):
        if self.q is not None:
            self.js_pub.publish(joint_state_msg(self.q, self.names))

    def spin(self, seconds):
        spin_until(self.node, lambda: False, seconds)

    def set_state(self, q):
        self.q = np.asarray(q, dtype=float)
        self.spin(0.4)  # several joint states reach the planner

    def last_id(self):
        return max((s['goal_id'] for s in self.status), default=0)

    def _new_goal_id(self, before, timeout=15.0):
        assert spin_until(self.node, lambda: self.last_id() > before, timeout), 'no status'
        return min(s['goal_id'] for s in self.status if s['goal_id'] > before)

    def final(self, goal_id, timeout=30.0):
        def done():
            return any(s['goal_id'] == goal_id and s['state'] in FINAL for s in self.status)
        assert spin_until(self.node, done, timeout), f'goal {goal_id} did not finish'
        finals = [s for s in self.status if s['goal_id'] == goal_id and s['state'] in FINAL]
        assert len(finals) == 1, finals
        return finals[0]

    def send_joints(self, q, names=None):
        before = self.last_id()
        names = self.names if names is None else names
        self.goal_joints.publish(JointState(name=list(names), position=[float(v) for v in q]))
        return self._new_goal_id(before)

    def send_pose(self, T, frame='world'):
        before = self.last_id()
        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.pose = matrix_to_pose(T) if not isinstance(T, type(msg.pose)) else T
        self.goal_pose.publish(msg)
        return self._new_goal_id(before)

    def call(self, cli, request, timeout=40.0):
        assert cli.wait_for_service(timeout_sec=10.0)
        future = cli.call_async(request)
        assert spin_until(self.node, future.done, timeout), f'{cli.srv_name} did not answer'
        return future.result()

    def set_params(self, **values):
        return set_parameters(self.node, 'stomp_planner', values, timeout=15.0, wait_timeout=10.0)

    def get_param(self, name):
        return get_parameter(self.node, 'stomp_planner', name, timeout=15.0, wait_timeout=10.0)


ros_node = ros_node_fixture('test_stomp_planner')


@pytest.fixture(scope='module')
def setup(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('planner')
    scene_path = _scene(tmp)
    scene = Scene.load(scene_path)
    robot = RobotModel.from_scene(scene)
    params = write_params(tmp, 'stomp_planner', {
        'scene_file': str(scene_path), 'execute': True, 'seed': 3,
        'max_acceleration': MAX_ACC, 'joint_state_max_age': 5.0, 'log_throttle': 0.5})
    log = tmp / 'node.log'
    proc = start_node('stomp_planner', params_file=params, log_path=log)
    probe = Probe(ros_node, robot.joint_names)
    ok = spin_until(ros_node, lambda: probe.stats is not None and probe.plan_cli.service_is_ready()
                    and probe.goal_joints.get_subscription_count() > 0
                    and probe.goal_pose.get_subscription_count() > 0, 30.0)
    assert ok, f'node did not come up:\n{log.read_text()}'
    yield {'probe': probe, 'scene': scene, 'robot': robot, 'log': log}
    assert proc.poll() is None, f'node died:\n{log.read_text()}'
    assert stop_process(proc) == 0, log.read_text()


def _valid(msg, robot):
    return check_jtc_trajectory(msg, robot.joint_names, max_acceleration=MAX_ACC,
                                position_limits=(robot.limits.lower, robot.limits.upper))


def _failed_with(probe, goal_id, *needles):
    st = probe.final(goal_id)
    assert st['state'] == 'failed', st
    assert st['reason'] and all(n in st['reason'] for n in needles), st
    return st


def test_failures_before_inputs(setup):
    probe, scene = setup['probe'], setup['scene']
    gid = probe.send_joints(GOAL)
    _failed_with(probe, gid, 'no joint state yet')
    probe.set_state(START)
    gid = probe.send_joints(GOAL)
    _failed_with(probe, gid, 'no cost map yet')
    # a cost map in another frame is refused and counted; the right one is taken
    cloud = costmap_to_cloud(_costmap(scene))
    cloud.header.frame_id = 'camera'
    probe.map_pub.publish(cloud)
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['rejected'] == 1, 10.0)
    probe.map_pub.publish(costmap_to_cloud(_costmap(scene)))
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['shape']
                      == list(scene.grid.shape), 10.0), probe.stats
    assert 'camera' in probe.stats['costmaps']['last_reason']


def test_goal_joints_gives_valid_trajectory_on_ur_topic(setup):
    probe, robot = setup['probe'], setup['robot']
    probe.set_state(START)
    n_ur, n_fb = len(probe.ur), len(probe.feedback)
    # goal joints in another order than the driver's: matched by name
    perm = [5, 2, 0, 4, 1, 3]
    gid = probe.send_joints(GOAL[perm], [robot.joint_names[i] for i in perm])
    st = probe.final(gid)
    assert st['state'] == 'succeeded', st
    assert st['executed'] is True and st['method'] == 'occ_sdf'
    for key in ('trajcost', 'trajlen', 'exec_time', 'plan_time'):
        assert st[key] is not None and st[key] > 0, st
    assert spin_until(probe.node, lambda: len(probe.ur) > n_ur, 10.0)
    msg = probe.ur[-1]
    assert _valid(msg, robot) == []
    assert msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 0
    times, pos, vel, _ = joint_trajectory_arrays(msg, robot.joint_names)
    np.testing.assert_allclose(pos[0], START, atol=1e-9)
    np.testing.assert_allclose(pos[-1], GOAL, atol=1e-9)
    assert len(msg.points) == 30 and times[0] == 0.0
    assert abs(times[-1] - st['exec_time']) < 1e-6
    assert np.max(np.abs(vel)) <= np.pi
    # the same trajectory latched on ~/trajectory, the ee path on ~/ee_path
    assert spin_until(probe.node, lambda: probe.latched and probe.paths
                      and len(probe.paths[-1].poses) == len(msg.points), 10.0)
    assert probe.latched[-1] == msg
    path = probe.paths[-1]
    assert path.header.frame_id == 'world'
    for i in (0, -1):
        np.testing.assert_allclose(pose_to_matrix(path.poses[i].pose),
                                   robot.ee_pose(pos[i]), atol=1e-9)
    fb = [f for f in probe.feedback[n_fb:] if f['goal_id'] == gid]
    assert fb and all(f['cost'] is not None for f in fb)
    assert [f['iteration'] for f in fb] == sorted(f['iteration'] for f in fb)


def test_plan_service_returns_ee_path(setup):
    probe, robot = setup['probe'], setup['robot']
    probe.set_state(START)
    target = robot.ee_pose(GOAL2)
    req = GetPlan.Request()
    req.start = PoseStamped()                       # frame_id '': the current joint state
    req.goal.header.frame_id = 'world'
    req.goal.pose = matrix_to_pose(target)
    n_ur = len(probe.ur)
    res = probe.call(probe.plan_cli, req)
    assert len(res.plan.poses) == 30 and res.plan.header.frame_id == 'world'
    np.testing.assert_allclose(pose_to_matrix(res.plan.poses[0].pose), robot.ee_pose(START),
                               atol=1e-9)
    end = pose_to_matrix(res.plan.poses[-1].pose)
    assert np.linalg.norm(end[:3, 3] - target[:3, 3]) < 1e-3
    assert np.linalg.norm(end[:3, :3] - target[:3, :3]) < 1e-2
    st = [s for s in probe.status if s['source'] == 'plan'][-1]
    assert st['state'] == 'succeeded' and st['executed'], st
    assert spin_until(probe.node, lambda: len(probe.ur) > n_ur, 10.0)
    assert _valid(probe.ur[-1], robot) == []

    # an explicit start pose (all-zero quaternion would mean "current"): planned, not executed
    req.start.header.frame_id = 'world'
    req.start.pose = matrix_to_pose(robot.ee_pose(GOAL))
    n_ur = len(probe.ur)
    res = probe.call(probe.plan_cli, req)
    assert len(res.plan.poses) == 30
    first = pose_to_matrix(res.plan.poses[0].pose)
    assert np.linalg.norm(first[:3, 3] - robot.ee_pose(GOAL)[:3, 3]) < 1e-3
    st = [s for s in probe.status if s['source'] == 'plan'][-1]
    assert st['state'] == 'succeeded' and not st['executed'] and 'not executed' in st['reason']
    probe.spin(0.5)
    assert len(probe.ur) == n_ur


def _pose_msg(T):
    return matrix_to_pose(T)


def test_failure_modes(setup):
    probe, robot = setup['probe'], setup['robot']
    probe.set_state(START)
    n_ur = len(probe.ur)
    nan_goal = GOAL.copy()
    nan_goal[2] = np.nan
    _failed_with(probe, probe.send_joints(nan_goal), 'non-finite')
    _failed_with(probe, probe.send_joints(GOAL, [n[4:] for n in robot.joint_names]),
                 'unknown joint names')
    _failed_with(probe, probe.send_joints(GOAL[:5], robot.joint_names[:5]), 'lacks joints')
    out_of_limits = GOAL.copy()
    out_of_limits[2] = 3.5                          # elbow beyond pi
    _failed_with(probe, probe.send_joints(out_of_limits), 'outside the joint limits')
    _failed_with(probe, probe.send_joints(IN_TABLE), 'goal', 'collision')
    _failed_with(probe, probe.send_pose(robot.ee_pose(GOAL2), frame='base_link'),
                 "'base_link'", 'frame')
    far = robot.ee_pose(GOAL2)
    far[:3, 3] = [2.5, 0.0, 0.5]                    # beyond the reach of a UR5e
    _failed_with(probe, probe.send_pose(far), 'IK')
    bad = _pose_msg(robot.ee_pose(GOAL2))
    bad.position.x = float('nan')
    _failed_with(probe, probe.send_pose(bad), 'NaN')
    zero_q = _pose_msg(robot.ee_pose(GOAL2))
    zero_q.orientation.x = zero_q.orientation.y = zero_q.orientation.z = 0.0
    zero_q.orientation.w = 0.0
    _failed_with(probe, probe.send_pose(zero_q), 'quaternion')
    # ~/plan with a goal in no frame: an empty path, the reason on ~/status
    before = probe.last_id()
    res = probe.call(probe.plan_cli, GetPlan.Request())
    assert res.plan.poses == []
    _failed_with(probe, probe._new_goal_id(before), 'frame')
    # start in collision
    probe.set_state(IN_TABLE)
    _failed_with(probe, probe.send_joints(GOAL), 'start', 'collision')
    # a NaN joint state is rejected and counted; the planner keeps the last good state
    rejected = probe.stats['joint_states']['rejected']
    probe.q = None
    bad_js = joint_state_msg(START, robot.joint_names)
    bad_js.position[1] = float('nan')
    probe.js_pub.publish(bad_js)
    probe.js_pub.publish(JointState(name=list(robot.joint_names[:4]), position=[0.0] * 4))
    assert spin_until(probe.node, lambda: probe.stats['joint_states']['rejected']
                      == rejected + 2, 10.0), probe.stats
    _failed_with(probe, probe.send_joints(GOAL), 'start', 'collision')  # still IN_TABLE
    probe.spin(0.3)
    assert len(probe.ur) == n_ur                    # nothing was sent to the controller


def _wait_feedback(probe, gid):
    assert spin_until(probe.node, lambda: any(f['goal_id'] == gid for f in probe.feedback),
                      20.0), 'no feedback'


def test_cancel(setup):
    probe = setup['probe']
    probe.set_state(START)
    results = probe.set_params(max_iterations=100000, min_iterations=100000)
    assert all(r.successful for r in results), results
    try:
        gid = probe.send_joints(GOAL)
        _wait_feedback(probe, gid)
        res = probe.call(probe.cancel_cli, Trigger.Request())
        assert res.success and str(gid) in res.message
        st = probe.final(gid, 15.0)
        assert st['state'] == 'canceled' and '~/cancel' in st['reason'], st
        res = probe.call(probe.cancel_cli, Trigger.Request())
        assert not res.success and 'no goal' in res.message
    finally:
        assert all(r.successful for r in probe.set_params(max_iterations=40,
                                                          min_iterations=4))


def test_new_goal_preempts_running_plan_call(setup):
    probe, robot = setup['probe'], setup['robot']
    probe.set_state(START)
    assert all(r.successful for r in probe.set_params(max_iterations=100000,
                                                      min_iterations=100000))
    req = GetPlan.Request()
    req.goal.header.frame_id = 'world'
    req.goal.pose = matrix_to_pose(robot.ee_pose(GOAL2))
    before = probe.last_id()
    future = probe.plan_cli.call_async(req)         # blocks in the node while planning
    first = probe._new_goal_id(before)
    _wait_feedback(probe, first)
    assert all(r.successful for r in probe.set_params(max_iterations=40,
                                                      min_iterations=4))
    n_ur = len(probe.ur)
    second = probe.send_joints(GOAL)
    st1 = probe.final(first, 15.0)
    assert st1['state'] == 'canceled' and f'preempted by goal {second}' in st1['reason'], st1
    assert spin_until(probe.node, future.done, 15.0)
    assert future.result().plan.poses == []
    st2 = probe.final(second)
    assert st2['state'] == 'succeeded', st2
    assert spin_until(probe.node, lambda: len(probe.ur) > n_ur, 10.0)
    _, pos, _, _ = joint_trajectory_arrays(probe.ur[-1], robot.joint_names)
    np.testing.assert_allclose(pos[-1], GOAL, atol=1e-9)


def test_rrt_mode_and_stamped_trajectories(setup):
    probe, robot = setup['probe'], setup['robot']
    probe.set_state(START)
    assert all(r.successful for r in probe.set_params(mode='rrt', stamp_trajectories=True))
    try:
        n_ur = len(probe.ur)
        st = probe.final(probe.send_joints(GOAL2))
        assert st['state'] == 'succeeded' and st['method'] == 'rrt', st
        assert spin_until(probe.node, lambda: len(probe.ur) > n_ur, 10.0)
        msg = probe.ur[-1]
        assert msg.header.stamp.sec > 0
        now = probe.node.get_clock().now().nanoseconds
        assert _valid(msg, robot) != []             # a stamp where zero was asked for
        assert check_jtc_trajectory(msg, robot.joint_names, max_acceleration=MAX_ACC,
                                    require_zero_stamp=False, now_ns=now) == []
    finally:
        assert all(r.successful for r in probe.set_params(mode='occ_sdf',
                                                          stamp_trajectories=False))


@pytest.mark.parametrize('name, value, needle', [
    ('mode', 'stomp', 'must be one of'),
    ('max_velocity', 4.0, 'pi'),
    ('max_acceleration', -1.0, '> 0'),
    ('num_waypoints', 2, '>= 3'),
    ('planning_timeout', 0.0, '> 0'),
    ('controller_topic', '/elsewhere', 'read-only'),
])
def test_bad_parameter_refused(setup, name, value, needle):
    probe = setup['probe']
    result, = probe.set_params(**{name: value})
    assert not result.successful and needle in result.reason, result.reason
    assert probe.get_param('mode') == 'occ_sdf'
    assert probe.get_param('controller_topic') == UR_TOPIC


def test_stale_joint_state_and_timeout_fail(setup):
    probe = setup['probe']
    probe.set_state(START)
    assert all(r.successful for r in probe.set_params(joint_state_max_age=0.3))
    try:
        probe.q = None                              # the driver stops publishing
        probe.spin(0.8)
        _failed_with(probe, probe.send_joints(GOAL), 'old')
    finally:
        assert all(r.successful for r in probe.set_params(joint_state_max_age=5.0))
    probe.set_state(START)
    assert all(r.successful for r in probe.set_params(planning_timeout=0.5,
                                                      max_iterations=100000,
                                                      min_iterations=100000))
    try:
        st = _failed_with(probe, probe.send_joints(GOAL), 'longer than 0.5 s')
        assert st['failure'] == 'timeout'
    finally:
        assert all(r.successful for r in probe.set_params(planning_timeout=30.0,
                                                          max_iterations=40, min_iterations=4))


def _prefixed_urdf(prefix):
    from hacoll_ros.core.robot_model import generated_ur_urdf, UR_JOINT_NAMES
    text = generated_ur_urdf('ur5e')
    for name in UR_JOINT_NAMES:
        text = text.replace(f'name="{name}"', f'name="{prefix}{name}"')
    return text


def test_robot_model_from_robot_description_topic(setup, ros_node, tmp_path):
    """A second planner (renamed) waits for /robot_description, refuses a bad one, then plans."""
    probe, robot = setup['probe'], setup['robot']
    name = 'planner_from_topic'
    scene_file = tmp_path / 'scene.yaml'
    scene_file.write_text(_scene(tmp_path).read_text())
    log = tmp_path / 'node.log'
    proc = start_node('stomp_planner', '-r', f'__node:={name}', '-p', 'robot_model:=topic',
                      '-p', f'scene_file:={scene_file}', '-p', 'robot_description_topic:=/rd',
                      log_path=log)
    status, stats = [], {}
    subs = [ros_node.create_subscription(String, f'/{name}/status',
                                         lambda m: status.append(json.loads(m.data)),
                                         COMMAND_QOS),
            ros_node.create_subscription(String, f'/{name}/stats',
                                         lambda m: stats.update(json.loads(m.data)),
                                         LATCHED_QOS)]
    goal_pub = ros_node.create_publisher(JointState, f'/{name}/goal_joints', COMMAND_QOS)
    rd_pub = ros_node.create_publisher(String, '/rd', LATCHED_QOS)
    try:
        assert spin_until(ros_node, lambda: goal_pub.get_subscription_count() > 0
                          and stats, 30.0), log.read_text()
        assert stats['robot'] is None

        def send_goal():
            n = len(status)
            goal_pub.publish(JointState(name=list(robot.joint_names),
                                        position=[float(v) for v in GOAL]))
            assert spin_until(ros_node, lambda: any(s['state'] in FINAL
                                                    for s in status[n:]), 30.0)
            return [s for s in status[n:] if s['state'] in FINAL][0]

        st = send_goal()
        assert st['state'] == 'failed' and 'no robot model yet' in st['reason'], st
        rd_pub.publish(String(data='<robot name="broken">'))
        assert spin_until(ros_node, lambda: stats['robot_descriptions']['rejected'] == 1, 10.0)
        rd_pub.publish(String(data=_prefixed_urdf('arm_')))
        assert spin_until(ros_node, lambda: stats['robot'] == 'ur5e', 10.0), stats
        probe.set_state(START)
        n_ur = len(probe.ur)
        st = send_goal()
        assert st['state'] == 'succeeded', st
        assert not st['executed']                   # execute defaults to false
        probe.spin(0.3)
        assert len(probe.ur) == n_ur
    finally:
        for sub in subs:
            ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(goal_pub)
        ros_node.destroy_publisher(rd_pub)
        assert stop_process(proc) == 0, log.read_text()
