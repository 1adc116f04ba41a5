"""stomp_planner as a real process over DDS: goals in, controller-valid trajectories out.

A test node plays the rest of the system: the UR driver's /joint_states (with a tf_prefix) and
a small synthetic cost map on /human/costmap_grid (costmap_to_grid_cloud, the compact
hacoll_grid=1 cloud; the old dense cloud of costmap_to_cloud is still read). Expected values come
from the core robot model (forward kinematics) and the validator check_jtc_trajectory.
"""

import json
import signal

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.planning.planner import PlannerOptions
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import default_config_dir, Scene
from hacoll_ros.core.planning.timing import TimingOptions
from hacoll_ros.ros.conversions import costmap_to_cloud
from hacoll_ros.ros.costmap_msg import costmap_to_grid_cloud
from hacoll_ros.ros.qos import COMMAND_QOS, GOAL_QOS, LATCHED_QOS
from hacoll_ros.ros.trajectory_conversions import (check_jtc_trajectory, joint_state_msg,
                                                   joint_trajectory_arrays, matrix_to_pose,
                                                   pose_to_matrix)
from support.ros import (FINAL_GOAL_STATES, final_goal_status, get_parameter, new_goal_id,
                         ros_node_fixture, set_parameters, spin_until, start_node, stop_process,
                         write_params)
from support.scenes import write_scene, write_table_cell

UR_TOPIC = '/scaled_joint_trajectory_controller/joint_trajectory'
NODE = '/stomp_planner'
START = np.array([-0.2, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.9, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL2 = np.array([0.9, -1.6, 1.6, -1.6, -1.5708, 0.3])
IN_TABLE = np.array([0.0, -0.3, 1.5, -1.87, -1.5708, 0.0])
MAX_ACC = 4.0


def _scene(tmp_path):
    return write_table_cell(tmp_path / 'scene.yaml')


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
        self.map_pub = node.create_publisher(PointCloud2, '/human/costmap_grid', LATCHED_QOS)
        self.goal_joints = node.create_publisher(JointState, f'{NODE}/goal_joints', GOAL_QOS)
        self.goal_pose = node.create_publisher(PoseStamped, f'{NODE}/goal_pose', GOAL_QOS)
        self.plan_cli = node.create_client(GetPlan, f'{NODE}/plan')
        self.cancel_cli = node.create_client(Trigger, f'{NODE}/cancel')
        self._subs = [
            node.create_subscription(String, f'{NODE}/status',
                                     lambda m: self.status.append(json.loads(m.data)),
                                     GOAL_QOS),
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

    def ensure_map(self, scene):
        """Give the planner the test cost map when it holds none yet (a test run alone)."""
        if self.stats is not None and self.stats['costmaps']['accepted'] > 0:
            return
        self.map_pub.publish(costmap_to_grid_cloud(_costmap(scene)))
        assert spin_until(self.node, lambda: self.stats is not None
                          and self.stats['costmaps']['accepted'] > 0, 10.0), self.stats

    def last_id(self):
        return max((s['goal_id'] for s in self.status), default=0)

    def _new_goal_id(self, before, timeout=15.0):
        return new_goal_id(self.node, self.status, before, timeout)

    def final(self, goal_id, timeout=30.0):
        return final_goal_status(self.node, self.status, goal_id, timeout)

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
        'monitor': False,   # joint states are hand-fed here: nothing executes (test_monitoring)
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
    if probe.q is not None or probe.stats['costmaps']['received']:
        pytest.skip('needs the fresh node of this module (no joint state, no map yet): it runs '
                    'first in its file or alone')
    gid = probe.send_joints(GOAL)
    _failed_with(probe, gid, 'no joint state yet')
    probe.set_state(START)
    gid = probe.send_joints(GOAL)
    _failed_with(probe, gid, 'no cost map yet', 'human/costmap_grid', 'dense_costmap')
    # a cost map in another frame is refused and counted
    cloud = costmap_to_grid_cloud(_costmap(scene))
    cloud.header.frame_id = 'camera'
    probe.map_pub.publish(cloud)
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['rejected'] == 1, 10.0)
    assert probe.stats['costmaps']['rejected_by']['wrong_frame'] == 1
    assert 'camera' in probe.stats['costmaps']['last_reason']
    # a well-formed 4x4x4 map in the right frame 2 m away is not the scene's: refused too,
    # and with only wrong maps a goal fails with 'no cost map' (it used to be planned on)
    probe.map_pub.publish(costmap_to_grid_cloud(_away_costmap()))
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['rejected'] == 2, 10.0)
    maps = probe.stats['costmaps']
    assert maps['rejected_by']['wrong_grid'] == 1 and maps['accepted'] == 0, maps
    assert 'shape (4, 4, 4)' in maps['last_reason'] and 'origin' in maps['last_reason']
    st = _failed_with(probe, probe.send_joints(GOAL), 'no cost map', 'wrong_grid')
    assert st['failure'] == 'no_cost_map'
    # the scene's map is taken
    probe.map_pub.publish(costmap_to_grid_cloud(_costmap(scene)))
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['shape']
                      == list(scene.grid.shape), 10.0), probe.stats
    assert probe.stats['costmaps']['accepted'] == 1
    assert probe.stats['costmaps']['format'] == 'grid'


def test_grid_message_malformed_refused_and_old_dense_cloud_still_read(setup):
    """A damaged hacoll_grid cloud is 'malformed'; the old dense x y z cost cloud is accepted."""
    probe, scene = setup['probe'], setup['scene']
    good = costmap_to_grid_cloud(_costmap(scene), layers='penetration,obstacles')
    truncated = costmap_to_grid_cloud(_costmap(scene))
    truncated.data = bytes(truncated.data)[:-4]
    no_shape = costmap_to_grid_cloud(_costmap(scene))
    no_shape.fields = [f for f in no_shape.fields if not f.name.startswith('shape=')]
    future = costmap_to_grid_cloud(_costmap(scene))
    future.fields[1].name = 'hacoll_grid=2'
    for bad, words in ((truncated, 'bytes'), (no_shape, 'shape'), (future, 'hacoll_grid=2')):
        n = probe.stats['costmaps']['rejected_by']['malformed']
        probe.map_pub.publish(bad)
        assert spin_until(probe.node, lambda: probe.stats['costmaps']['rejected_by'][
            'malformed'] == n + 1, 10.0), probe.stats
        assert words in probe.stats['costmaps']['last_reason'], probe.stats['costmaps']
    n = probe.stats['costmaps']['accepted']
    probe.map_pub.publish(costmap_to_cloud(_costmap(scene)))     # the old dense layout
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['accepted'] == n + 1, 10.0)
    assert probe.stats['costmaps']['format'] == 'dense'
    probe.map_pub.publish(good)
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['accepted'] == n + 2, 10.0)
    maps = probe.stats['costmaps']
    assert (maps['format'], maps['layers']) == ('grid', 'penetration,obstacles'), maps


def _away_costmap():
    """A 4x4x4 map in the scene frame 2 m away from the scene grid, all free (cost 0)."""
    return CostMap(VoxelGrid([2.0, 2.0, 2.0], 0.1, (4, 4, 4), 'world'), np.zeros((4, 4, 4)))


def test_wrong_grid_map_is_refused_and_the_good_one_kept(setup):
    """The plan after a refused map is the plan on the good map (same seed, same cost)."""
    probe, scene = setup['probe'], setup['scene']
    probe.set_state(START)
    assert all(r.successful for r in probe.set_params(rrt_guesses=0))  # STOMP only: seeded
    try:
        probe.map_pub.publish(costmap_to_grid_cloud(_costmap(scene)))
        before = probe.stats['costmaps']
        assert spin_until(probe.node, lambda: probe.stats['costmaps']['accepted']
                          > before['accepted'], 10.0)
        good = probe.final(probe.send_joints(GOAL2))
        assert good['state'] == 'succeeded' and good['trajcost'] > 0, good
        for damage in ('away', 'shifted', 'coarse'):
            if damage == 'away':
                cm = _away_costmap()
            else:
                g = scene.grid
                g = VoxelGrid(g.origin + [0.0, 0.0, 0.05], g.resolution, g.shape, g.frame) \
                    if damage == 'shifted' else VoxelGrid(g.origin, 0.2, (8, 10, 6), g.frame)
                cm = CostMap(g, np.zeros(g.shape))
            n = probe.stats['costmaps']['rejected_by']['wrong_grid']
            probe.map_pub.publish(costmap_to_grid_cloud(cm))
            assert spin_until(probe.node, lambda: probe.stats['costmaps']['rejected_by'][
                'wrong_grid'] == n + 1, 10.0), (damage, probe.stats)
            again = probe.final(probe.send_joints(GOAL2))
            assert again['state'] == 'succeeded', again
            assert again['trajcost'] == pytest.approx(good['trajcost'], rel=1e-9), damage
        assert 'expected' in probe.stats['costmaps']['last_reason']
        log = setup['log'].read_text()
        assert 'cost map refused (wrong_grid)' in log and 'last good map is kept' in log
    finally:
        assert all(r.successful for r in probe.set_params(rrt_guesses=2))


def test_costmaps_replaced_before_use_are_counted(setup):
    probe, scene = setup['probe'], setup['scene']
    probe.set_state(START)
    assert probe.final(probe.send_joints(GOAL))['state'] == 'succeeded'  # current map: used
    probe.spin(1.0)
    start = dict(probe.stats['costmaps'])
    for _ in range(3):                  # three good maps, no plan in between
        n = probe.stats['costmaps']['accepted']
        probe.map_pub.publish(costmap_to_grid_cloud(_costmap(scene)))
        assert spin_until(probe.node, lambda: probe.stats['costmaps']['accepted'] == n + 1,
                          10.0)
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['replaced_unused']
                      == start['replaced_unused'] + 2, 10.0), probe.stats
    assert probe.stats['costmaps']['used'] == start['used']
    for q in (GOAL2, GOAL):             # two plans on the last map: it is used once
        assert probe.final(probe.send_joints(q))['state'] == 'succeeded'
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['used'] == start['used'] + 1,
                      10.0), probe.stats
    probe.spin(1.0)
    maps = probe.stats['costmaps']
    assert maps['used'] == start['used'] + 1, maps
    assert maps['replaced_unused'] == start['replaced_unused'] + 2, maps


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
    assert _point_count_ok(len(msg.points)) and times[0] == 0.0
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


def _point_count_ok(n: int) -> bool:
    """The W = 30 waypoints (x3 when densified) plus the time-optimal timing's subdivisions."""
    return 30 <= n <= 3 * 29 + 1 + TimingOptions().num_points - 1


def _final_plan_status(probe, before: int) -> dict:
    """
    The final ``~/status`` of the ``~/plan`` call made after ``before`` statuses were seen.

    A topic message: it may arrive after the service's answer (once the last one seen was
    ``accepted``, a loaded CI run).
    """
    def final():
        done = [s for s in probe.status[before:]
                if s['source'] == 'plan' and s['state'] in ('succeeded', 'failed', 'canceled')]
        return done[-1] if done else None
    assert spin_until(probe.node, lambda: final() is not None, 10.0), probe.status[before:]
    return final()


def test_plan_service_returns_ee_path(setup):
    probe, robot = setup['probe'], setup['robot']
    probe.set_state(START)
    target = robot.ee_pose(GOAL2)
    req = GetPlan.Request()
    req.start = PoseStamped()                       # frame_id '': the current joint state
    req.goal.header.frame_id = 'world'
    req.goal.pose = matrix_to_pose(target)
    n_ur = len(probe.ur)
    before = len(probe.status)
    res = probe.call(probe.plan_cli, req)
    assert _point_count_ok(len(res.plan.poses)) and res.plan.header.frame_id == 'world'
    np.testing.assert_allclose(pose_to_matrix(res.plan.poses[0].pose), robot.ee_pose(START),
                               atol=1e-9)
    end = pose_to_matrix(res.plan.poses[-1].pose)
    assert np.linalg.norm(end[:3, 3] - target[:3, 3]) < 1e-3
    assert np.linalg.norm(end[:3, :3] - target[:3, :3]) < 1e-2
    st = _final_plan_status(probe, before)
    assert st['state'] == 'succeeded' and st['executed'], st
    assert spin_until(probe.node, lambda: len(probe.ur) > n_ur, 10.0)
    assert _valid(probe.ur[-1], robot) == []

    # an explicit start pose (all-zero quaternion would mean "current"): planned, not executed
    req.start.header.frame_id = 'world'
    req.start.pose = matrix_to_pose(robot.ee_pose(GOAL))
    n_ur = len(probe.ur)
    before = len(probe.status)
    res = probe.call(probe.plan_cli, req)
    assert _point_count_ok(len(res.plan.poses))
    first = pose_to_matrix(res.plan.poses[0].pose)
    assert np.linalg.norm(first[:3, 3] - robot.ee_pose(GOAL)[:3, 3]) < 1e-3
    st = _final_plan_status(probe, before)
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
        assert all(r.successful for r in probe.set_params(max_iterations=0,
                                                          min_iterations=-1))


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
    assert all(r.successful for r in probe.set_params(max_iterations=0,
                                                      min_iterations=-1))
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


def _goal_statuses(probe, ids, timeout):
    """Spin until every goal in ``ids`` has a final status; return {id: [status, ...]}."""
    def all_final():
        done = {s['goal_id'] for s in probe.status if s['state'] in FINAL_GOAL_STATES}
        return set(ids) <= done
    assert spin_until(probe.node, all_final, timeout), \
        f'no final status for {sorted(set(ids) - {s["goal_id"] for s in probe.status})}'
    probe.spin(1.0)                                 # nothing more arrives for them
    return {i: [s for s in probe.status if s['goal_id'] == i] for i in ids}


@pytest.mark.parametrize('topic', ['goal_joints', 'goal_pose'])
def test_burst_of_goals_each_gets_a_final_status(setup, topic):
    """50 goals back to back: 50 ids, each accepted once and ended once (the last succeeds)."""
    probe, robot = setup['probe'], setup['robot']
    probe.set_state(START)
    before = probe.last_id()
    n_status = len(probe.status)
    targets = [GOAL, GOAL2]
    for i in range(50):
        q = targets[i % 2]
        if topic == 'goal_joints':
            probe.goal_joints.publish(JointState(name=list(probe.names),
                                                 position=[float(v) for v in q]))
        else:
            msg = PoseStamped()
            msg.header.frame_id = 'world'
            msg.header.stamp.sec = i
            msg.pose = matrix_to_pose(robot.ee_pose(q))
            probe.goal_pose.publish(msg)
    ids = list(range(before + 1, before + 51))
    got = _goal_statuses(probe, ids, 120.0)
    new_ids = {s['goal_id'] for s in probe.status[n_status:]}
    assert new_ids == set(ids), sorted(new_ids ^ set(ids))
    for gid, sts in got.items():
        states = [s['state'] for s in sts]
        assert states.count('accepted') == 1 and len(sts) == 2, sts
        assert states[-1] in FINAL_GOAL_STATES, sts
        assert all(s['source'] == topic for s in sts)
        if gid != ids[-1] and states[-1] == 'canceled':    # one may finish before the next
            assert 'preempted by goal' in sts[-1]['reason'], sts
        else:
            assert states[-1] == 'succeeded', sts
    assert got[ids[-1]][-1]['state'] == 'succeeded', got[ids[-1]]
    if topic == 'goal_pose':                        # statuses echo each goal's header.stamp
        assert [got[i][-1]['goal_stamp']['sec'] for i in ids] == list(range(50))


def _plan_request(robot, q, sec, nanosec, frame='world'):
    req = GetPlan.Request()
    req.goal.header.frame_id = frame
    req.goal.header.stamp.sec, req.goal.header.stamp.nanosec = sec, nanosec
    req.goal.pose = matrix_to_pose(robot.ee_pose(q))
    return req


def test_plan_caller_finds_its_status_by_stamp(setup):
    """Two concurrent ~/plan calls: each finds its statuses by its goal.header.stamp."""
    probe, robot = setup['probe'], setup['robot']
    probe.set_state(START)
    assert all(r.successful for r in probe.set_params(max_iterations=100000,
                                                      min_iterations=100000))
    try:
        first = probe.plan_cli.call_async(_plan_request(robot, GOAL2, 1111, 22))
        assert spin_until(probe.node, lambda: any(
            s['goal_stamp'] == {'sec': 1111, 'nanosec': 22} for s in probe.status), 20.0)
        assert all(r.successful for r in probe.set_params(max_iterations=0,
                                                          min_iterations=-1))
        second = probe.plan_cli.call_async(_plan_request(robot, GOAL, 3333, 44))
        assert spin_until(probe.node, lambda: first.done() and second.done(), 60.0)
    finally:
        assert all(r.successful for r in probe.set_params(max_iterations=0,
                                                          min_iterations=-1))

    def mine(sec, nanosec, frame='world'):
        sts = [s for s in probe.status if s['source'] == 'plan'
               and s['goal_stamp'] == {'sec': sec, 'nanosec': nanosec}]
        assert len({s['goal_id'] for s in sts}) == 1, sts
        assert all(s['goal_frame'] == frame for s in sts)
        return sts

    def finals_seen():          # topic messages: they may arrive after the answers
        return all(any(s['goal_stamp'] == {'sec': sec, 'nanosec': ns}
                       and s['state'] in ('succeeded', 'failed', 'canceled')
                       for s in probe.status) for sec, ns in ((1111, 22), (3333, 44)))
    assert spin_until(probe.node, finals_seen, 10.0), probe.status[-4:]
    one, two = mine(1111, 22), mine(3333, 44)
    assert [s['state'] for s in one] == ['accepted', 'canceled'], one
    assert f'preempted by goal {two[0]["goal_id"]}' in one[-1]['reason']
    assert [s['state'] for s in two] == ['accepted', 'succeeded'], two
    assert first.result().plan.poses == [] and _point_count_ok(len(second.result().plan.poses))
    # a refused request echoes its stamp too
    res = probe.call(probe.plan_cli, _plan_request(robot, GOAL, 5555, 66, frame='tool0'))
    assert res.plan.poses == []
    bad, = mine(5555, 66, 'tool0')
    assert bad['state'] == 'failed' and bad['failure'] == 'invalid_input' and \
        "'tool0'" in bad['reason'], bad


def test_extreme_goal_quaternions_and_stamps_are_invalid_input(setup):
    probe, robot = setup['probe'], setup['robot']
    probe.set_state(START)
    pose = matrix_to_pose(robot.ee_pose(GOAL2))
    for value, needle in ((1e200, 'overflows'), (1e-170, 'vanishes')):
        q = _pose_msg(robot.ee_pose(GOAL2))
        q.orientation.x = q.orientation.y = q.orientation.z = q.orientation.w = value
        st = _failed_with(probe, probe.send_pose(q), 'quaternion', needle)
        assert st['failure'] == 'invalid_input', st
        req = GetPlan.Request()
        req.goal.header.frame_id = 'world'
        req.goal.pose = q
        before = probe.last_id()
        assert probe.call(probe.plan_cli, req).plan.poses == []
        st = _failed_with(probe, probe._new_goal_id(before), 'plan goal', needle)
        assert st['failure'] == 'invalid_input', st
    # header.stamp.nanosec >= 1e9 on every goal source
    before = probe.last_id()
    msg = PoseStamped()
    msg.header.frame_id = 'world'
    msg.header.stamp.nanosec = 1_000_000_000
    msg.pose = pose
    probe.goal_pose.publish(msg)
    st = _failed_with(probe, probe._new_goal_id(before), 'nanosec 1000000000')
    assert st['failure'] == 'invalid_input' and st['goal_stamp']['nanosec'] == 10 ** 9, st
    before = probe.last_id()
    js = JointState(name=list(probe.names), position=[float(v) for v in GOAL])
    js.header.stamp.nanosec = 4_000_000_000
    probe.goal_joints.publish(js)
    st = _failed_with(probe, probe._new_goal_id(before), 'nanosec 4000000000')
    assert st['failure'] == 'invalid_input', st
    before = probe.last_id()
    req = _plan_request(robot, GOAL2, 7, 1_500_000_000)
    assert probe.call(probe.plan_cli, req).plan.poses == []
    st = _failed_with(probe, probe._new_goal_id(before), 'nanosec 1500000000')
    assert st['failure'] == 'invalid_input', st


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_during_planning_cancels_the_goal(setup, ros_node, tmp_path, sig):
    """A renamed planner gets a long goal, then SIGINT/SIGTERM: 'canceled' arrives, exit 0."""
    probe, robot = setup['probe'], setup['robot']
    name = f'planner_{sig.name.lower()}'
    log = tmp_path / 'node.log'
    scene_file = tmp_path / 'scene.yaml'
    scene_file.write_text(_scene(tmp_path).read_text())
    proc = start_node('stomp_planner', '-r', f'__node:={name}', '-p', f'scene_file:={scene_file}',
                      '-p', 'max_iterations:=1000000', '-p', 'min_iterations:=1000000',
                      '-p', 'planning_timeout:=600.0', '-p', 'joint_state_max_age:=5.0',
                      log_path=log)
    status, feedback, stats = [], [], {}
    subs = [ros_node.create_subscription(String, f'/{name}/status',
                                         lambda m: status.append(json.loads(m.data)), GOAL_QOS),
            ros_node.create_subscription(String, f'/{name}/feedback',
                                         lambda m: feedback.append(json.loads(m.data)),
                                         COMMAND_QOS),
            ros_node.create_subscription(String, f'/{name}/stats',
                                         lambda m: stats.update(json.loads(m.data)),
                                         LATCHED_QOS)]
    goal_pub = ros_node.create_publisher(JointState, f'/{name}/goal_joints', GOAL_QOS)
    try:
        assert spin_until(ros_node, lambda: goal_pub.get_subscription_count() > 0
                          and ros_node.count_publishers(f'/{name}/status') > 0, 40.0), \
            log.read_text()
        probe.set_state(START)                      # the probe's timer keeps publishing
        # the test's own map (latched): it must not depend on what earlier tests published
        probe.map_pub.publish(costmap_to_grid_cloud(_costmap(setup['scene'])))
        assert spin_until(ros_node, lambda: stats.get('costmaps', {}).get('accepted', 0) > 0,
                          30.0), (stats, log.read_text())
        goal_pub.publish(JointState(name=list(robot.joint_names),
                                    position=[float(v) for v in GOAL]))
        assert spin_until(ros_node, lambda: len(feedback) >= 3, 60.0), \
            (status, log.read_text())
        gid = feedback[-1]['goal_id']
        proc.send_signal(sig)
        assert spin_until(ros_node, lambda: any(s['state'] in FINAL_GOAL_STATES for s in status),
                          30.0), log.read_text()
        assert proc.wait(30) == 0, log.read_text()
        finals = [s for s in status if s['state'] in FINAL_GOAL_STATES]
        assert len(finals) == 1 and finals[0]['goal_id'] == gid, status
        assert finals[0]['state'] == 'canceled', finals
        assert f'node shutting down ({sig.name})' in finals[0]['reason'], finals
        text = log.read_text()
        assert 'internal' not in text and 'Traceback' not in text, text
    finally:
        for sub in subs:
            ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(goal_pub)
        if proc.poll() is None:
            stop_process(proc, signal.SIGKILL)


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
    ('joint_state_timeout', -1.0, '>= 0'),
    ('controller_topic', '/elsewhere', 'read-only'),
])
def test_bad_parameter_refused(setup, name, value, needle):
    probe = setup['probe']
    controller_topic = probe.get_param('controller_topic')
    result, = probe.set_params(**{name: value})
    assert not result.successful and needle in result.reason, result.reason
    assert probe.get_param('mode') == 'occ_sdf'
    assert probe.get_param('controller_topic') == controller_topic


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
                                                          max_iterations=0, min_iterations=-1))


def _prefixed_urdf(prefix):
    from hacoll_ros.core.robot.robot_model import generated_ur_urdf, UR_JOINT_NAMES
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
            assert spin_until(ros_node, lambda: any(s['state'] in FINAL_GOAL_STATES
                                                    for s in status[n:]), 30.0)
            return [s for s in status[n:] if s['state'] in FINAL_GOAL_STATES][0]

        st = send_goal()
        assert st['state'] == 'failed' and 'no robot model yet' in st['reason'], st
        rd_pub.publish(String(data='<robot name="broken">'))
        assert spin_until(ros_node, lambda: stats['robot_descriptions']['rejected'] == 1, 10.0)
        rd_pub.publish(String(data=_prefixed_urdf('arm_')))
        assert spin_until(ros_node, lambda: stats['robot'] == 'ur5e', 10.0), stats
        # its own map (the latched one of an earlier test may not be there when this test
        # runs alone)
        probe.map_pub.publish(costmap_to_grid_cloud(_costmap(setup['scene'])))
        assert spin_until(ros_node, lambda: stats['costmaps']['accepted'] >= 1, 10.0), stats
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


PANDA_START = np.array([-0.6, 0.3, 0.0, -2.2, 0.0, 2.5, 0.785])
PANDA_GOAL = np.array([2.0, 0.3, 0.0, -2.2, 0.0, 2.5, 0.785])


def test_a_panda_plans_over_dds(setup, ros_node, tmp_path):
    """A 7-DOF Franka Panda scene: 7-joint JointTrajectories within the URDF's limits."""
    probe, ur_scene = setup['probe'], setup['scene']
    scene_file = write_scene(tmp_path / 'panda.yaml', origin=[-0.6, -0.6, -0.2],
                             upper=[1.0, 1.4, 1.0], resolution=0.1,
                             robot={'model': 'panda', 'acceleration': 3.0},  # a config table
                             obstacles=[{'type': 'box', 'name': 'table',
                                         'center': [0.25, 0.25, -0.03],
                                         'size': [1.3, 1.5, 0.06]}])
    scene = Scene.load(scene_file)
    assert scene.grid == ur_scene.grid          # the same cost map fits both planners
    panda = RobotModel.from_scene(scene)
    np.testing.assert_array_equal(panda.limits.acceleration, np.full(7, 3.0))
    names = list(panda.joint_names)
    name = 'panda_planner'
    log = tmp_path / 'panda.log'
    proc = start_node('stomp_planner', '-r', f'__node:={name}',
                      '-r', '/joint_states:=/panda/joint_states',
                      '-p', f'scene_file:={scene_file}', '-p', 'seed:=2', log_path=log)
    status, stats, trajs, paths = [], {}, [], []
    subs = [ros_node.create_subscription(String, f'/{name}/status',
                                         lambda m: status.append(json.loads(m.data)), GOAL_QOS),
            ros_node.create_subscription(String, f'/{name}/stats',
                                         lambda m: stats.update(json.loads(m.data)),
                                         LATCHED_QOS),
            ros_node.create_subscription(JointTrajectory, f'/{name}/trajectory', trajs.append,
                                         LATCHED_QOS),
            ros_node.create_subscription(Path, f'/{name}/ee_path', paths.append, LATCHED_QOS)]
    goal_pub = ros_node.create_publisher(JointState, f'/{name}/goal_joints', GOAL_QOS)
    js_pub = ros_node.create_publisher(JointState, '/panda/joint_states', 10)
    plan_cli = ros_node.create_client(GetPlan, f'/{name}/plan')
    # the arm joints and the two (locked) finger joints, as franka's driver publishes them
    state = JointState(name=names[::-1] + ['panda_finger_joint1', 'panda_finger_joint2'],
                       position=[float(v) for v in PANDA_START[::-1]] + [0.04, 0.04])
    timer = ros_node.create_timer(0.05, lambda: js_pub.publish(state))

    def finished(n):
        assert spin_until(ros_node, lambda: any(s['state'] in FINAL_GOAL_STATES
                                                for s in status[n:]),
                          60.0), log.read_text()
        return [s for s in status[n:] if s['state'] in FINAL_GOAL_STATES][0]

    def check(msg):
        assert list(msg.joint_names) == names
        assert all(len(p.positions) == 7 for p in msg.points)
        assert check_jtc_trajectory(msg, names, limits=panda.limits) == []
        _, pos, vel, acc = joint_trajectory_arrays(msg, names)
        assert np.all(np.abs(vel) <= panda.limits.velocity * (1 + 1e-6))
        assert np.all(np.abs(acc) <= 3.0 * (1 + 1e-6))   # the scene's table, not 5 rad/s^2
        assert np.all(panda.within_limits(pos))
        return pos

    try:
        assert spin_until(ros_node, lambda: goal_pub.get_subscription_count() > 0 and stats
                          and plan_cli.service_is_ready(), 30.0), log.read_text()
        assert stats['robot'] == 'panda'
        probe.map_pub.publish(costmap_to_cloud(_costmap(ur_scene)))
        assert spin_until(ros_node, lambda: stats.get('costmaps', {}).get('accepted', 0) >= 1
                          and stats['joint_states']['received'] > 0, 20.0), stats
        assert stats['joint_states']['rejected'] == 0, stats
        # a joint goal by name (any order): 7 joints, limits of the URDF
        n = len(status)
        goal_pub.publish(JointState(name=names[::-1],
                                    position=[float(v) for v in PANDA_GOAL[::-1]]))
        st = finished(n)
        assert st['state'] == 'succeeded', st
        assert spin_until(ros_node, lambda: trajs, 10.0)
        pos = check(trajs[-1])
        np.testing.assert_allclose(pos[0], PANDA_START, atol=1e-9)
        np.testing.assert_allclose(pos[-1], PANDA_GOAL, atol=1e-9)
        # a UR goal (6 UR names) is refused, naming what is missing
        n = len(status)
        goal_pub.publish(JointState(name=list(setup['robot'].joint_names),
                                    position=[float(v) for v in GOAL]))
        st = finished(n)
        assert st['state'] == 'failed' and 'panda_joint1' in st['reason'], st
        # ~/plan to an end-effector pose (IK on the 7-DOF arm, nearest the current state)
        target = panda.ee_pose(np.array([1.0, 0.1, 0.0, -2.0, 0.0, 2.3, 0.785]))
        req = GetPlan.Request()
        req.start = PoseStamped()
        req.goal.header.frame_id = 'world'
        req.goal.pose = matrix_to_pose(target)
        n_traj = len(trajs)
        future = plan_cli.call_async(req)
        assert spin_until(ros_node, future.done, 60.0), log.read_text()
        res = future.result()
        assert len(res.plan.poses) >= 2, [s for s in status if s['source'] == 'plan']
        end = pose_to_matrix(res.plan.poses[-1].pose)
        assert np.linalg.norm(end[:3, 3] - target[:3, 3]) < 1e-3
        assert spin_until(ros_node, lambda: len(trajs) > n_traj, 10.0)
        pos = check(trajs[-1])
        np.testing.assert_allclose(panda.ee_pose(pos[-1]), target, atol=1e-3)
    finally:
        ros_node.destroy_timer(timer)
        for sub in subs:
            ros_node.destroy_subscription(sub)
        for pub in (goal_pub, js_pub):
            ros_node.destroy_publisher(pub)
        ros_node.destroy_client(plan_cli)
        assert stop_process(proc) == 0, log.read_text()


def test_plans_from_the_mock_controller_state_and_the_arm_reaches_each_goal(
        setup, ros_node, tmp_path):
    """The cell without a robot: planner + mock_ur_controller in a namespace, no hand-fed state.

    The planner's start is the controller's joint_states; the controller executes the
    trajectory; the next goal is planned from where the arm stopped.
    """
    scene_path, robot, ns = _scene(tmp_path), setup['robot'], '/cell_m'
    logs = {n: tmp_path / f'{n}.log' for n in ('stomp_planner', 'mock_ur_controller')}
    procs = [start_node('stomp_planner', '-r', f'__ns:={ns}', '-p', f'scene_file:={scene_path}',
                        '-p', 'execute:=true', '-p', 'seed:=3',
                        '-p', f'max_acceleration:={MAX_ACC}', log_path=logs['stomp_planner']),
             start_node('mock_ur_controller', '-r', f'__ns:={ns}',
                        '-p', f'scene_file:={scene_path}',
                        '-p', f'initial_positions:={START.tolist()}',
                        log_path=logs['mock_ur_controller'])]
    status, stats, ctrl, states, trajs = [], {}, {}, [], []
    subs = [ros_node.create_subscription(String, f'{ns}/stomp_planner/status',
                                         lambda m: status.append(json.loads(m.data)), GOAL_QOS),
            ros_node.create_subscription(String, f'{ns}/stomp_planner/stats',
                                         lambda m: stats.update(json.loads(m.data)),
                                         LATCHED_QOS),
            ros_node.create_subscription(String, f'{ns}/mock_ur_controller/stats',
                                         lambda m: ctrl.update(json.loads(m.data)), LATCHED_QOS),
            ros_node.create_subscription(JointState, f'{ns}/joint_states', states.append,
                                         COMMAND_QOS),
            ros_node.create_subscription(JointTrajectory, f'{ns}{UR_TOPIC}', trajs.append,
                                         COMMAND_QOS)]
    map_pub = ros_node.create_publisher(PointCloud2, f'{ns}/human/costmap_grid', LATCHED_QOS)
    goal_pub = ros_node.create_publisher(JointState, f'{ns}/stomp_planner/goal_joints', GOAL_QOS)

    def text():
        return '\n'.join(f'--- {n}\n{p.read_text()}' for n, p in logs.items())

    def arm():
        return np.array(states[-1].position)

    try:
        map_pub.publish(costmap_to_grid_cloud(_costmap(setup['scene'])))
        assert spin_until(ros_node, lambda: stats.get('costmaps', {}).get('accepted', 0) >= 1
                          and goal_pub.get_subscription_count() > 0 and ctrl and states
                          and stats['joint_states']['received'] > 0, 60.0), text()
        assert list(states[-1].name) == list(robot.joint_names)     # arm_ prefixed
        for k, goal in enumerate((GOAL, START, GOAL)):
            if k == 2:      # stamped now at the planner: started a little late, accepted
                res = set_parameters(ros_node, 'cell_m/stomp_planner',
                                     {'stamp_trajectories': True}, timeout=15.0)
                assert res[0].successful, res[0].reason
            here = arm()
            n = len(status)
            goal_pub.publish(JointState(name=list(robot.joint_names),
                                        position=[float(v) for v in goal]))
            assert spin_until(ros_node, lambda: any(s['state'] in FINAL_GOAL_STATES
                                                    for s in status[n:]),
                              60.0), text()
            st = [s for s in status[n:] if s['state'] in FINAL_GOAL_STATES][0]
            assert st['state'] == 'succeeded' and st['executed'], st
            assert spin_until(ros_node, lambda: ctrl.get('completed', 0) == k + 1,
                              st['exec_time'] + 30.0), (ctrl, text())
            _, pos, _, _ = joint_trajectory_arrays(trajs[-1], robot.joint_names)
            np.testing.assert_allclose(pos[0], here, atol=1e-9)    # planned from the arm
            assert (trajs[-1].header.stamp.sec > 0) == (k == 2)
            spin_until(ros_node, lambda: False, 0.3)
            np.testing.assert_allclose(arm(), goal, atol=1e-6)    # executed to the goal
        assert ctrl['accepted'] == 3 and ctrl['rejected_total'] == 0, ctrl
        assert stats['joint_states']['rejected'] == 0, stats
    finally:
        for sub in subs:
            ros_node.destroy_subscription(sub)
        for pub in (map_pub, goal_pub):
            ros_node.destroy_publisher(pub)
        for proc in procs:
            assert stop_process(proc) == 0, text()


def test_stomp_iteration_limits_come_from_the_planner_config_unless_set(setup):
    """max_iterations 0, min_iterations / convergence_tol -1: the planner config's (its
    built-in defaults are config/planner.yaml's); an explicit value takes precedence."""
    probe = setup['probe']
    tuned = PlannerOptions.load(default_config_dir() / 'planner.yaml').stomp
    assert probe.get_param('max_iterations') == 0
    assert probe.get_param('min_iterations') == -1
    assert probe.get_param('convergence_tol') == -1.0
    accepted = probe.stats['costmaps']['accepted']
    probe.map_pub.publish(costmap_to_grid_cloud(_costmap(setup['scene'])))
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['accepted'] > accepted, 10.0)
    probe.set_state(START)
    st = probe.final(probe.send_joints(GOAL))
    assert st['state'] == 'succeeded', st
    assert (st['max_iterations'], st['min_iterations'], st['convergence_tol']) == \
        (tuned.max_iterations, tuned.min_iterations, tuned.convergence_tol), st
    assert min(tuned.min_iterations, 3) <= st['iterations'] <= tuned.max_iterations, st
    # explicit values: STOMP runs exactly that many iterations (min = max: no early stop)
    n = tuned.max_iterations + 5
    assert all(r.successful for r in probe.set_params(max_iterations=n, min_iterations=n,
                                                      convergence_tol=0.0))
    try:
        probe.set_state(START)
        st = probe.final(probe.send_joints(GOAL))
        assert st['state'] == 'succeeded', st
        assert (st['max_iterations'], st['min_iterations'], st['convergence_tol'],
                st['iterations']) == (n, n, 0.0, n), st
    finally:
        assert all(r.successful for r in probe.set_params(max_iterations=0, min_iterations=-1,
                                                          convergence_tol=-1.0))
    probe.set_state(START)
    st = probe.final(probe.send_joints(GOAL))
    assert st['max_iterations'] == tuned.max_iterations and st['iterations'] <= n - 5, st
    for name, value in (('max_iterations', -1), ('min_iterations', -2),
                        ('convergence_tol', -0.5)):
        result, = probe.set_params(**{name: value})
        assert not result.successful, (name, value)


def test_a_planner_config_file_sets_the_stomp_iterations(setup, ros_node, tmp_path):
    """planner_config's stomp.max_iterations / min_iterations reach the node's plans."""
    scene_path, robot, ns = _scene(tmp_path), setup['robot'], '/cell_it'
    config = yaml.safe_load((default_config_dir() / 'planner.yaml').read_text())
    config['planner']['stomp'].update(max_iterations=9, min_iterations=9)
    (tmp_path / 'planner.yaml').write_text(yaml.safe_dump(config))
    log = tmp_path / 'node.log'
    proc = start_node('stomp_planner', '-r', f'__ns:={ns}', '-p', f'scene_file:={scene_path}',
                      '-p', f'planner_config:={tmp_path / "planner.yaml"}', '-p', 'seed:=3',
                      log_path=log)
    status, stats = [], {}
    subs = [ros_node.create_subscription(String, f'{ns}/stomp_planner/status',
                                         lambda m: status.append(json.loads(m.data)), GOAL_QOS),
            ros_node.create_subscription(String, f'{ns}/stomp_planner/stats',
                                         lambda m: stats.update(json.loads(m.data)),
                                         LATCHED_QOS)]
    map_pub = ros_node.create_publisher(PointCloud2, f'{ns}/human/costmap_grid', LATCHED_QOS)
    goal_pub = ros_node.create_publisher(JointState, f'{ns}/stomp_planner/goal_joints', GOAL_QOS)
    js_pub = ros_node.create_publisher(JointState, f'{ns}/joint_states', 10)
    timer = ros_node.create_timer(0.05, lambda: js_pub.publish(
        joint_state_msg(START, robot.joint_names)))
    try:
        map_pub.publish(costmap_to_grid_cloud(_costmap(setup['scene'])))
        assert spin_until(ros_node, lambda: stats.get('costmaps', {}).get('accepted', 0) >= 1
                          and goal_pub.get_subscription_count() > 0, 60.0), log.read_text()
        spin_until(ros_node, lambda: False, 0.5)
        goal_pub.publish(JointState(name=list(robot.joint_names),
                                    position=[float(v) for v in GOAL]))
        assert spin_until(ros_node, lambda: any(s['state'] in FINAL_GOAL_STATES
                                                for s in status), 60.0), \
            log.read_text()
        st = [s for s in status if s['state'] in FINAL_GOAL_STATES][0]
        assert st['state'] == 'succeeded', st
        assert (st['max_iterations'], st['min_iterations'], st['iterations']) == (9, 9, 9), st
    finally:
        ros_node.destroy_timer(timer)
        for sub in subs:
            ros_node.destroy_subscription(sub)
        for pub in (map_pub, goal_pub, js_pub):
            ros_node.destroy_publisher(pub)
        assert stop_process(proc) == 0, log.read_text()


def test_planner_options_keep_the_config_stomp_values_unless_set():
    """planner_options (no ROS): the defaults keep the base's STOMP values, others win."""
    import dataclasses
    from hacoll_ros.nodes.stomp_planner import DYNAMIC_PARAMS, planner_options
    base = PlannerOptions.load(default_config_dir() / 'planner.yaml')
    base = dataclasses.replace(base, stomp=dataclasses.replace(
        base.stomp, max_iterations=11, min_iterations=3, convergence_tol=0.004))
    values = {spec.name: spec.default for spec in DYNAMIC_PARAMS}
    stomp = planner_options(base, values).stomp
    assert (stomp.max_iterations, stomp.min_iterations, stomp.convergence_tol) == (11, 3, 0.004)
    values.update(max_iterations=40, min_iterations=0, convergence_tol=0.0)
    stomp = planner_options(base, values).stomp
    assert (stomp.max_iterations, stomp.min_iterations, stomp.convergence_tol) == (40, 0, 0.0)
    assert stomp.num_rollouts == base.stomp.num_rollouts       # the rest is the config's


def test_map_timing_parameter_reaches_the_planner(setup):
    """map_timing true: the same plan, timed slower near H > 0 of human/occupancy."""
    from hacoll_ros.ros.conversions import occupancy_to_cloud
    probe, scene = setup['probe'], setup['scene']
    d = np.linalg.norm(scene.grid.centers() - np.array([0.25, 0.5, 0.3]), axis=-1)
    pub = probe.node.create_publisher(PointCloud2, '/human/occupancy', LATCHED_QOS)
    try:
        probe.map_pub.publish(costmap_to_grid_cloud(_costmap(scene)))
        pub.publish(occupancy_to_cloud((d < 0.2).astype(np.int64), scene.grid))
        probe.set_state(START)
        assert probe.get_param('map_timing') is False
        off = probe.final(probe.send_joints(GOAL))
        result, = probe.set_params(map_timing='yes')
        assert not result.successful and 'type' in result.reason.lower(), result.reason
        assert all(r.successful for r in probe.set_params(map_timing=True))
        on = probe.final(probe.send_joints(GOAL))
        assert off['state'] == on['state'] == 'succeeded', (off, on)
        # the same path (trajlen is measured at instants evenly spaced in time)
        assert on['trajlen'] == pytest.approx(off['trajlen'], rel=1e-3)
        assert on['exec_time'] > 1.2 * off['exec_time']
    finally:
        assert all(r.successful for r in probe.set_params(map_timing=False))
        probe.node.destroy_publisher(pub)


def test_planner_options_take_the_map_timing_parameter():
    """planner_options (no ROS): map_timing switches the config's map_timing section on."""
    import dataclasses
    from hacoll_ros.core.planning.map_timing import MapTimingOptions
    from hacoll_ros.nodes.stomp_planner import DYNAMIC_PARAMS, planner_options
    base = dataclasses.replace(PlannerOptions(), map_timing=MapTimingOptions(
        human_speed=2.0, methods=('occ',)))
    values = {spec.name: spec.default for spec in DYNAMIC_PARAMS}
    assert planner_options(base, values).map_timing == base.map_timing     # default: off
    values['map_timing'] = True
    got = planner_options(base, values).map_timing
    assert got.enabled and got.human_speed == 2.0 and got.methods == ('occ',)


def test_a_goal_sent_as_the_nodes_come_up_waits_for_the_first_joint_state(
        setup, ros_node, tmp_path):
    """
    Start-up race: planner and controller started together, the goal sent at once.

    From 0.1 s after both processes started the goal is published the moment the planner's
    goal topic is matched (mostly before the controller's first joint state reached the
    planner); it waits for that joint state (``joint_state_timeout``) and succeeds. RRT mode:
    no cost map to race for. Measured on the loaded 2-core machine over 10 runs: 8 needed no
    wait, one waited 1.9 s, one more than 2 s: DDS discovery between two processes started
    together; the default ``joint_state_timeout`` is therefore 5 s, which the test uses.
    """
    import time
    scene_path, robot, ns = _scene(tmp_path), setup['robot'], '/cell_r'
    logs = {n: tmp_path / f'{n}.log' for n in ('stomp_planner', 'mock_ur_controller')}
    status = []
    sub = ros_node.create_subscription(String, f'{ns}/stomp_planner/status',
                                       lambda m: status.append(json.loads(m.data)), GOAL_QOS)
    goal_pub = ros_node.create_publisher(JointState, f'{ns}/stomp_planner/goal_joints', GOAL_QOS)
    t0 = time.monotonic()
    procs = [start_node('stomp_planner', '-r', f'__ns:={ns}', '-p', f'scene_file:={scene_path}',
                        '-p', 'mode:=rrt', '-p', 'execute:=true', '-p', 'seed:=3',
                        log_path=logs['stomp_planner']),
             start_node('mock_ur_controller', '-r', f'__ns:={ns}',
                        '-p', f'scene_file:={scene_path}',
                        '-p', f'initial_positions:={START.tolist()}',
                        log_path=logs['mock_ur_controller'])]

    def text():
        return '\n'.join(f'--- {n}\n{p.read_text()}' for n, p in logs.items())
    try:
        spin_until(ros_node, lambda: time.monotonic() - t0 >= 0.1, 1.0)
        assert spin_until(ros_node, lambda: goal_pub.get_subscription_count() > 0, 60.0), \
            f'the planner never subscribed its goal topic\n{text()}'
        goal_pub.publish(JointState(name=list(robot.joint_names),
                                    position=[float(v) for v in GOAL2]))
        sent = time.monotonic() - t0
        assert spin_until(ros_node, lambda: any(s['state'] in FINAL_GOAL_STATES
                                                for s in status), 60.0), \
            f'no final status for the goal sent {sent:.1f} s after the start\n{text()}'
        st = [s for s in status if s['state'] in FINAL_GOAL_STATES][0]
        assert st['state'] == 'succeeded', (st, text())
        waited = [line for line in logs['stomp_planner'].read_text().splitlines()
                  if 'for the first joint state' in line]
        print(f'goal sent {sent:.2f} s after the start; {waited or "no wait needed"}')
    finally:
        ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(goal_pub)
        for proc in procs:
            assert stop_process(proc) == 0, text()


def test_cost_weights_are_dynamic_parameters_reaching_the_planner(setup):
    """map_weight / control_weight (a task's cost weights) change at run time; bad refused."""
    probe = setup['probe']
    tuned = PlannerOptions.load(default_config_dir() / 'planner.yaml')
    assert probe.get_param('map_weight') == -1.0 and probe.get_param('control_weight') == -1.0
    accepted = probe.stats['costmaps']['accepted']
    probe.map_pub.publish(costmap_to_grid_cloud(_costmap(setup['scene'])))
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['accepted'] > accepted, 10.0)
    probe.set_state(START)
    st = probe.final(probe.send_joints(GOAL))
    assert st['state'] == 'succeeded', st
    assert (st['map_weight'], st['control_weight']) == \
        (tuned.map_weight, tuned.stomp.control_cost_weight), st
    assert all(r.successful for r in probe.set_params(map_weight=2.5, control_weight=0.07))
    try:
        probe.set_state(START)
        st = probe.final(probe.send_joints(GOAL))
        assert st['state'] == 'succeeded', st
        assert (st['map_weight'], st['control_weight']) == (2.5, 0.07), st
    finally:
        assert all(r.successful for r in probe.set_params(map_weight=-1.0,
                                                          control_weight=-1.0))
    for name, value in (('map_weight', -0.5), ('control_weight', 0.0),
                        ('control_weight', float('nan'))):
        result, = probe.set_params(**{name: value})
        assert not result.successful, (name, value)
        assert 'or -1' in result.reason or 'finite' in result.reason, result.reason


def test_map_arrival_prepares_the_planner_and_status_names_the_map(setup):
    # issue 16: the planner's tables are made when a map arrives, not on the next goal, and
    # each final status says which map the plan used (stamp, layers, history)
    probe, scene = setup['probe'], setup['scene']
    probe.set_state(START)
    assert spin_until(probe.node, lambda: probe.stats['warm_up_ms'] > 0, 10.0), probe.stats
    before = probe.stats['costmaps']['prepared']
    counts = np.zeros(scene.grid.shape, dtype=np.int64)
    counts[10:14, 10:14, 5:9] = 3
    probe.map_pub.publish(costmap_to_grid_cloud(_costmap(scene), 1_700_000_000_000_000_007,
                                                'penetration,obstacles',
                                                history=(int(counts.sum()), 64)))
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['prepared'] > before
                      and probe.stats['costmaps']['history'] == 192, 10.0), \
        f'waited 10 s for costmaps.prepared to pass {before}: {probe.stats["costmaps"]}'
    maps = probe.stats['costmaps']
    assert maps['occupied'] == 64 and maps['last_prepare_ms'] > 0, maps
    assert maps['stamp'] == {'sec': 1_700_000_000, 'nanosec': 7}, maps
    st = probe.final(probe.send_joints(GOAL))
    assert st['state'] == 'succeeded', st
    assert st['map'] == {'received': maps['accepted'], 'stamp': maps['stamp'],
                         'mode': 'occ_sdf', 'layers': 'penetration,obstacles',
                         'history': 192, 'occupied': 64}, st
    # a map without the description (an old publisher): planned on, history unknown
    n = probe.stats['costmaps']['accepted']
    probe.map_pub.publish(costmap_to_grid_cloud(_costmap(scene)))
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['accepted'] == n + 1, 10.0)
    st = probe.final(probe.send_joints(GOAL2))
    assert st['state'] == 'succeeded' and st['map']['history'] is None, st


def test_a_map_without_the_person_history_is_not_planned_on(setup):
    # costmap_publisher's obstacles-only start map (history 0): with min_history 1 (the
    # default) a goal fails no_history instead of a plan that ignores the person
    probe, scene = setup['probe'], setup['scene']
    probe.set_state(START)
    n, refused = probe.stats['costmaps']['accepted'], probe.stats['costmaps']['without_history']
    probe.map_pub.publish(costmap_to_grid_cloud(_costmap(scene), layers='penetration,obstacles',
                                                history=(0, 0)))
    assert spin_until(probe.node, lambda: probe.stats['costmaps']['accepted'] == n + 1, 10.0), \
        f'waited 10 s for the history-0 map to be accepted: {probe.stats["costmaps"]}'
    assert probe.stats['costmaps']['without_history'] == refused + 1
    st = _failed_with(probe, probe.send_joints(GOAL), 'min_history', 'no history')
    assert st['failure'] == 'no_history' and st['map']['history'] == 0, st
    # min_history 0: the same map is planned on (the straight line: nobody to avoid)
    assert probe.set_params(min_history=0)[0].successful
    try:
        st = probe.final(probe.send_joints(GOAL))
        assert st['state'] == 'succeeded' and st['map']['history'] == 0, st
        assert probe.set_params(min_history=-1)[0].successful is False
    finally:
        assert probe.set_params(min_history=1)[0].successful
        n = probe.stats['costmaps']['accepted']
        probe.map_pub.publish(costmap_to_grid_cloud(_costmap(scene)))   # for the next tests
        assert spin_until(probe.node, lambda: probe.stats['costmaps']['accepted'] == n + 1,
                          10.0)


def test_a_goal_at_the_start_is_answered_with_a_hold(setup):
    probe, robot = setup['probe'], setup['robot']
    probe.ensure_map(setup['scene'])
    probe.set_state(START)
    n_ur = len(probe.ur)
    st = probe.final(probe.send_joints(START + 2e-4))
    assert st['state'] == 'succeeded' and st['trajlen'] == 0.0, st
    assert st['exec_time'] < 0.01, st
    assert spin_until(probe.node, lambda: len(probe.ur) > n_ur, 10.0)
    msg = probe.ur[-1]
    assert _valid(msg, robot) == []
    _, pos, vel, _ = joint_trajectory_arrays(msg, robot.joint_names)
    np.testing.assert_allclose(pos, np.stack([START, START]), atol=1e-9)
    assert np.all(vel == 0.0)
