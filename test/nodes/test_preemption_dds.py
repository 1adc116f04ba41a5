"""A new goal while the arm moves, over DDS: stomp_planner + mock_ur_controller.

The second goal is sent when the controller's joint_states show the arm a third of the way through
the first goal's motion (the stop then still ends well before the goal on a loaded machine, where
the states reach the test late). It must be planned from where the stop of the first motion comes
to rest and sent as that stop's continuation (or, once the stop is over, alone): the controller
refuses nothing, the measured joint states never jump (position and velocity steps within what the
limits allow between two states), the first goal ends canceled (preempted) when it was monitored,
and the second reaches its goal. A second goal that cannot be planned fails with the reason, and
the arm stays stopped where the brake ends.
"""

import json

import numpy as np
import pytest
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.ros.costmap_msg import costmap_to_grid_cloud
from hacoll_ros.ros.qos import COMMAND_QOS, GOAL_QOS, LATCHED_QOS
from hacoll_ros.ros.trajectory_conversions import joint_state_vector
from support.ros import (final_goal_status, ros_node_fixture, send_joint_goal, set_parameters,
                         spin_until, start_node, stop_process, write_params)
from support.scenes import write_table_cell

NODE = '/stomp_planner'
UR_TOPIC = '/scaled_joint_trajectory_controller/joint_trajectory'
START = np.array([-1.4, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.0, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL2 = np.array([-0.3, -1.6, 1.7, -1.6, -1.5708, 0.4])
IN_TABLE = np.array([0.0, -0.3, 1.5, -1.87, -1.5708, 0.0])
MAX_VEL, MAX_ACC = 1.0, 1.5


def _costmap(scene):
    """A human-shaped bump of cost above the table, baseline 0.9 (the eq. 2 empty value)."""
    d = np.linalg.norm(scene.grid.centers() - np.array([0.25, 0.5, 0.3]), axis=-1)
    return CostMap(scene.grid, 0.9 + 3.0 * np.exp(-(d / 0.2) ** 2))


class Cell:
    """The test's side: cost map and goals out; joint states, status, stats in."""

    def __init__(self, node, robot):
        self.node, self.robot = node, robot
        self.status, self.states, self.trajs = [], [], []
        self.ctrl, self.stats = {}, {}
        self.ctrl_updates = 0
        self.on_state = None
        self.map_pub = node.create_publisher(PointCloud2, '/human/costmap_grid', LATCHED_QOS)
        self.goal_pub = node.create_publisher(JointState, f'{NODE}/goal_joints', GOAL_QOS)
        self.subs = [
            node.create_subscription(String, f'{NODE}/status',
                                     lambda m: self.status.append(json.loads(m.data)), GOAL_QOS),
            node.create_subscription(String, f'{NODE}/stats',
                                     lambda m: self.stats.update(json.loads(m.data)),
                                     LATCHED_QOS),
            node.create_subscription(String, '/mock_ur_controller/stats', self._on_ctrl,
                                     LATCHED_QOS),
            node.create_subscription(JointState, '/joint_states', self._on_js, COMMAND_QOS),
            node.create_subscription(JointTrajectory, UR_TOPIC, self.trajs.append, COMMAND_QOS),
        ]

    def _on_ctrl(self, msg):
        self.ctrl.update(json.loads(msg.data))
        self.ctrl_updates += 1

    def ctrl_current(self, timeout=10.0):
        """Spin until a controller ~/stats published after this call arrived (1 Hz)."""
        n = self.ctrl_updates
        # the first one to arrive may have been on its way before the call
        assert spin_until(self.node, lambda: self.ctrl_updates >= n + 2, timeout), \
            f'no new /mock_ur_controller/stats within {timeout} s: {self.text()}'

    def _on_js(self, msg):
        q = joint_state_vector(msg, self.robot.joint_names)
        v = np.array(msg.velocity, dtype=float)
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.states.append((t, q, v))
        if self.on_state is not None:
            self.on_state(q)

    @property
    def q(self):
        return self.states[-1][1]

    def send_goal(self, q):
        return send_joint_goal(self.node, self.goal_pub, self.robot.joint_names, self.status, q)

    def final(self, goal_id, timeout=90.0):
        return final_goal_status(self.node, self.status, goal_id, timeout)

    def settle(self, seconds=0.5, timeout=30.0):
        """Spin until the arm has been still for ``seconds`` (velocities 0)."""
        def still():
            recent = [s for s in self.states if s[0] >= self.states[-1][0] - seconds]
            return (len(recent) > 10 and recent[-1][0] - recent[0][0] >= 0.9 * seconds
                    and all(np.max(np.abs(v)) < 1e-6 for _, _, v in recent))
        return spin_until(self.node, still, timeout)

    def jumps(self, since):
        """Worst joint-state steps after ``since`` (s): (position, velocity) beyond the limits."""
        worst_q = worst_v = 0.0
        states = [s for s in self.states if s[0] >= since]
        for (t0, q0, v0), (t1, q1, v1) in zip(states, states[1:]):
            dt = t1 - t0
            assert dt > 0.0, 'joint states out of order'
            worst_q = max(worst_q, float(np.max(np.abs(q1 - q0))) - 1.05 * MAX_VEL * dt)
            worst_v = max(worst_v, float(np.max(np.abs(v1 - v0))) - 1.1 * MAX_ACC * dt)
        return worst_q, worst_v


ros_node = ros_node_fixture('test_preemption')


@pytest.fixture(scope='module')
def cell(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('preemption')
    scene_path = write_table_cell(tmp / 'scene.yaml')
    scene = Scene.load(scene_path)
    robot = RobotModel.from_scene(scene)
    planner = write_params(tmp, 'stomp_planner', {
        'scene_file': str(scene_path), 'execute': True, 'monitor': True, 'seed': 2,
        'max_velocity': MAX_VEL, 'max_acceleration': MAX_ACC, 'joint_state_max_age': 5.0,
        'rrt_guesses': 0})
    mock = write_params(tmp, 'mock_ur_controller', {
        'scene_file': str(scene_path), 'initial_positions': START.tolist()})
    logs = {n: tmp / f'{n}.log' for n in ('stomp_planner', 'mock_ur_controller')}
    procs = {'stomp_planner': start_node('stomp_planner', params_file=planner,
                                         log_path=logs['stomp_planner']),
             'mock_ur_controller': start_node('mock_ur_controller', params_file=mock,
                                              log_path=logs['mock_ur_controller'])}
    try:
        c = Cell(ros_node, robot)
        c.logs = logs
        c.map_pub.publish(costmap_to_grid_cloud(_costmap(scene)))
        ok = spin_until(ros_node, lambda: c.states and c.ctrl
                        and c.goal_pub.get_subscription_count() > 0
                        and c.stats.get('costmaps', {}).get('accepted', 0) >= 1, 60.0)
        assert ok, c.text()
        spin_until(ros_node, lambda: False, 2.0)     # the planner has the controller's state
        yield c
        died = {n: p.poll() for n, p in procs.items()}
        assert all(code is None for code in died.values()), c.text()
    finally:
        codes = {n: stop_process(p) for n, p in procs.items()}
        for sub in c.subs:
            ros_node.destroy_subscription(sub)
        for pub in (c.map_pub, c.goal_pub):
            ros_node.destroy_publisher(pub)
    assert all(code == 0 for code in codes.values()), c.text()


def _text(self):
    return '\n'.join(f'--- {n}\n{p.read_text()[-4000:]}' for n, p in self.logs.items())


Cell.text = _text


def _from_start(cell):
    """Bring the arm to START at rest (a plain goal from rest)."""
    if np.max(np.abs(cell.q - START)) > 1e-3:
        st = cell.final(cell.send_goal(START))
        assert st['state'] == 'succeeded', (st, cell.text())
        # unmonitored, the goal succeeds when sent: wait for the arm to get there
        assert spin_until(cell.node, lambda: np.max(np.abs(cell.q - START)) < 0.011, 60.0), \
            cell.text()
    assert cell.settle(), cell.text()


TRIGGER = START[0] + (GOAL[0] - START[0]) / 3.0     # shoulder pan, rad


def _preempt_early(cell, second):
    """Send GOAL; a third of the way (shoulder pan), send ``second``. Returns both ids."""
    state = {'second': None}

    def watch(q):
        if state['second'] is None and q[0] >= TRIGGER:
            state['second'] = 'due'

    cell.on_state = watch
    first = cell.send_goal(GOAL)
    assert spin_until(cell.node, lambda: state['second'] == 'due', 60.0), cell.text()
    cell.on_state = None
    moving = np.max(np.abs(cell.states[-1][2]))
    assert moving > 0.3 * MAX_VEL, f'the arm is not moving fast at the preemption ({moving})'
    return first, cell.send_goal(second)


@pytest.mark.parametrize('monitor', [True, False])
def test_a_goal_sent_while_the_arm_moves_continues_its_stop(cell, monitor):
    res = set_parameters(cell.node, 'stomp_planner', {'monitor': monitor}, timeout=15.0)
    assert res[0].successful, res[0].reason
    _from_start(cell)
    rejected = cell.ctrl['rejected_total']
    preemptions = cell.stats['monitor'].get('preemptions', 0)
    since = cell.states[-1][0]
    first, second = _preempt_early(cell, GOAL2)
    st1, st2 = cell.final(first), cell.final(second)
    cell.settle()
    cell.ctrl_current()
    assert cell.ctrl['rejected_total'] == rejected, (cell.ctrl, cell.text())
    worst_q, worst_v = cell.jumps(since)
    assert worst_q <= 1e-3 and worst_v <= 0.02, (worst_q, worst_v, cell.text())
    if monitor:      # canceled by the preemption; unmonitored it succeeded when it was sent
        assert st1['state'] == 'canceled' and f'preempted by goal {second}' in st1['reason'], st1
    else:
        assert st1['state'] == 'succeeded', st1
    assert st2['state'] == 'succeeded', (st2, cell.text())
    assert cell.settle(), cell.text()
    np.testing.assert_allclose(cell.q, GOAL2, atol=0.011)      # goal_tolerance, rad
    assert spin_until(cell.node, lambda: cell.stats['monitor'].get('preemptions')
                      == preemptions + 1, 10.0), (preemptions, cell.stats['monitor'])
    if not monitor:
        assert cell.stats['monitor']['preemption_stops'] >= 1, cell.stats['monitor']


def test_a_second_goal_that_cannot_be_planned_fails_and_the_arm_stays_stopped(cell):
    res = set_parameters(cell.node, 'stomp_planner', {'monitor': True}, timeout=15.0)
    assert res[0].successful, res[0].reason
    _from_start(cell)
    rejected = cell.ctrl['rejected_total']
    since = cell.states[-1][0]
    first, second = _preempt_early(cell, IN_TABLE)
    st1, st2 = cell.final(first), cell.final(second)
    assert st1['state'] == 'canceled', st1
    assert st2['state'] == 'failed' and 'collision' in st2['reason'] \
        and 'stays stopped' in st2['reason'], st2
    assert cell.settle(1.0), cell.text()
    rest = cell.q.copy()
    # at rest where the last trajectory the controller got (the stop) ends, short of the goal
    end = np.array(cell.trajs[-1].points[-1].positions)
    np.testing.assert_allclose(rest, end, atol=1e-6)
    assert rest[0] > TRIGGER and np.max(np.abs(rest - GOAL)) > 0.1, (rest, cell.text())
    spin_until(cell.node, lambda: False, 1.0)
    np.testing.assert_allclose(cell.q, rest, atol=1e-9)       # held where the stop ended
    assert cell.ctrl['rejected_total'] == rejected, (cell.ctrl, cell.text())
    worst_q, worst_v = cell.jumps(since)
    assert worst_q <= 1e-3 and worst_v <= 0.02, (worst_q, worst_v, cell.text())
