"""mock_ur_controller as a real process over DDS: trajectories in, executed joint_states out.

The test node plays the planner: it sends JointTrajectory messages (timed by the planner's own
core.planning.timing, converted by joint_trajectory_msg as stomp_planner does) to the relative UR
driver topic and reads the controller's joint_states, speed_scaling_factor, ~/stats and
/diagnostics. The scene has a tf_prefix, so every name carries it.
"""

import json
import time

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.timing import time_parameterize, TimingOptions
from hacoll_ros.ros.qos import COMMAND_QOS, DIAGNOSTICS_QOS, LATCHED_QOS
from hacoll_ros.ros.trajectory_conversions import joint_trajectory_msg
from support.ros import ros_node_fixture, set_parameters, spin_until, start_node, \
    stop_process, write_params
from support.scenes import write_scene

UR_TOPIC = '/scaled_joint_trajectory_controller/joint_trajectory'
NODE = 'mock_ur_controller'
START = np.array([-0.2, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.0, -1.3, 1.6, -1.8, -1.5708, 0.2])
RATE = 125.0


class Probe:
    """The test's side: trajectories out; joint states, stats, scaling, diagnostics in."""

    def __init__(self, node):
        self.node = node
        self.states = []            # (stamp s, positions, velocities)
        self.stats = None
        self.scaling = []
        self.diagnostics = []
        self.pub = node.create_publisher(JointTrajectory, UR_TOPIC, COMMAND_QOS)
        # deep: the test process may be busy (serializing a long trajectory) for a second,
        # and the gaps between joint states are measured from what arrives here
        node.create_subscription(JointState, '/joint_states', self._on_state, QoSProfile(
            depth=5000, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(String, f'/{NODE}/stats', self._on_stats, LATCHED_QOS)
        node.create_subscription(Float64, '/speed_scaling_factor',
                                 lambda m: self.scaling.append(m.data), LATCHED_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                 DIAGNOSTICS_QOS)

    def _on_state(self, msg):
        self.names = list(msg.name)
        self.states.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec,
                            np.array(msg.position), np.array(msg.velocity)))

    def _on_stats(self, msg):
        self.stats = json.loads(msg.data)

    def _on_diag(self, msg):
        self.diagnostics += [s for s in msg.status if NODE in s.name]

    @property
    def q(self):
        return self.states[-1][1]

    def spin(self, seconds):
        spin_until(self.node, lambda: False, seconds)

    def wait_stats(self, predicate, timeout=20.0):
        ok = spin_until(self.node, lambda: self.stats is not None and predicate(self.stats),
                        timeout)
        assert ok, self.stats
        return self.stats

    def send(self, msg):
        self.pub.publish(msg)

    def wait_at(self, target, atol=1e-6, timeout=10.0):
        """Spin until the latest joint state is ``target`` (the probe lags on a busy machine)."""
        spin_until(self.node, lambda: bool(self.states) and np.allclose(self.q, target, atol=atol,
                                                                        rtol=0.0), timeout)
        np.testing.assert_allclose(self.q, target, atol=atol, err_msg=f'within {timeout} s')

    def settle(self):
        """Wait until the arm holds (no goal executing) and return where it is."""
        self.wait_stats(lambda s: s['goal']['state'] not in ('executing', 'pending'), 30.0)
        self.spin(0.2)
        return self.q.copy()


ros_node = ros_node_fixture('test_mock_ur_controller')


@pytest.fixture(scope='module')
def setup(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('mock')
    scene_path = write_scene(tmp / 'scene.yaml', origin=[-0.6, -0.6, -0.2],
                             upper=[1.0, 1.4, 1.0], resolution=0.1,
                             robot={'model': 'ur5e', 'tf_prefix': 'arm_'})
    robot = RobotModel.from_scene(Scene.load(scene_path))
    params = write_params(tmp, NODE, {'scene_file': str(scene_path),
                                      'initial_positions': START.tolist(),
                                      'publish_rate': RATE, 'log_throttle': 0.1,
                                      'diagnostics_period': 0.5})
    log = tmp / 'node.log'
    proc = start_node(NODE, params_file=params, log_path=log)
    probe = Probe(ros_node)
    # up: its stats, joint states, the latched speed scaling, and a reader of the commands
    ok = spin_until(ros_node, lambda: probe.stats is not None and len(probe.states) > 5
                    and probe.scaling and probe.pub.get_subscription_count() > 0, 30.0)
    assert ok, f'node did not come up within 30 s (stats, joint states, speed scaling, a ' \
        f'command reader):\n{log.read_text()}'
    yield {'probe': probe, 'robot': robot, 'log': log, 'proc': proc}
    assert proc.poll() is None, f'node died:\n{log.read_text()}'
    assert stop_process(proc) == 0, log.read_text()


def _planned(robot, q0, q1, stamp=None):
    """A trajectory as stomp_planner makes it: waypoints timed by core.planning.timing, quintic."""
    waypoints = np.linspace(q0, q1, 12)
    traj = time_parameterize(waypoints, TimingOptions(max_velocity=1.0, max_acceleration=2.0))
    return joint_trajectory_msg(traj, robot.joint_names, stamp=stamp), traj


def _point(q, t, v=None):
    return JointTrajectoryPoint(positions=[float(x) for x in q],
                                velocities=[] if v is None else [float(x) for x in v],
                                time_from_start=Duration(sec=int(t), nanosec=int(t % 1 * 1e9)))


def _max_speed(states):
    """Largest |dq/dt| between consecutive joint states (by their stamps)."""
    t = np.array([s[0] for s in states])
    q = np.array([s[1] for s in states])
    dt = np.diff(t)
    keep = dt > 1e-6
    return float(np.max(np.abs(np.diff(q, axis=0)[keep]) / dt[keep][:, None]))


def _far_end(q):
    """GOAL, or START when the arm is already near GOAL (an earlier test took it there)."""
    return GOAL if np.abs(q - GOAL).max() > 0.5 else START


def test_joint_states_at_the_publish_rate_with_the_prefixed_names(setup):
    probe, robot = setup['probe'], setup['robot']
    assert probe.names == list(robot.joint_names)
    assert all(n.startswith('arm_') for n in probe.names)
    if probe.stats['accepted'] == 0:            # nothing sent yet: still where it started
        np.testing.assert_allclose(probe.q, START)
    assert probe.scaling and probe.scaling[-1] == 1.0
    probe.states.clear()
    t0 = time.monotonic()
    probe.spin(4.0)
    elapsed = time.monotonic() - t0
    rate = len(probe.states) / elapsed
    assert 0.4 * RATE < rate < 1.6 * RATE, rate          # generous: the machine is loaded
    stamps = np.array([s[0] for s in probe.states])
    assert np.all(np.diff(stamps) > 0)
    assert np.median(np.diff(stamps)) == pytest.approx(1 / RATE, rel=0.5)
    assert probe.stats['joint_names'] == list(robot.joint_names)


def test_executes_a_planner_made_trajectory_to_its_last_point(setup):
    probe, robot = setup['probe'], setup['robot']
    q0 = probe.settle()
    before = probe.stats
    goal = _far_end(q0)
    msg, traj = _planned(robot, q0, goal)
    probe.states.clear()
    probe.send(msg)
    st = probe.wait_stats(lambda s: s['completed'] == before['completed'] + 1,
                          traj.duration + 20.0)
    assert st['accepted'] == before['accepted'] + 1
    assert st['rejected_total'] == before['rejected_total']
    assert st['goal']['state'] == 'succeeded' and st['goal']['interpolation'] == 'quintic'
    assert st['goal']['points'] == len(msg.points)
    probe.wait_at(goal)
    np.testing.assert_allclose(probe.states[-1][2], 0.0, atol=1e-9)
    # it moved through the planned motion: at most the planned speed, reached the middle
    assert _max_speed(probe.states) < 1.0 * 1.05
    mid = traj.positions[len(traj.positions) // 2]
    dist = [np.abs(s[1] - mid).max() for s in probe.states]
    assert min(dist) < 0.05
    # the motion took about the planned time (node clock stamps)
    moving = [s[0] for s in probe.states if np.abs(s[1] - q0).max() > 1e-6
              and np.abs(s[1] - goal).max() > 1e-6]
    assert moving[-1] - moving[0] == pytest.approx(traj.duration, abs=0.2)


def _wrong_names(robot, q):
    msg = JointTrajectory(joint_names=[n.replace('arm_', '') for n in robot.joint_names])
    msg.points = [_point(q, 1.0, np.zeros(6))]
    return msg


def _not_increasing(robot, q):
    msg = JointTrajectory(joint_names=list(robot.joint_names))
    msg.points = [_point(q, 1.0), _point(q + 0.1, 1.0), _point(q + 0.2, 2.0, np.zeros(6))]
    return msg


def _nan(robot, q):
    msg = JointTrajectory(joint_names=list(robot.joint_names))
    bad = q.copy()
    bad[2] = np.nan
    msg.points = [_point(q + 0.05, 1.0), _point(bad, 2.0)]
    return msg


def _far_start(robot, q):
    """Starts at time 0 half a radian from where the arm is."""
    msg = JointTrajectory(joint_names=list(robot.joint_names))
    msg.points = [_point(q + 0.5, 0.0, np.zeros(6)), _point(q + 0.6, 2.0, np.zeros(6))]
    return msg


def _too_fast_from_here(robot, q):
    """First point at 0.1 s but 1 rad away: the segment from the state breaks the limits."""
    msg = JointTrajectory(joint_names=list(robot.joint_names))
    msg.points = [_point(q + np.array([1.0, 0, 0, 0, 0, 0]), 0.1, np.zeros(6))]
    return msg


def _partial(robot, q):
    msg = JointTrajectory(joint_names=list(robot.joint_names)[:5])
    msg.points = [_point(q[:5], 1.0, np.zeros(5))]
    return msg


def _short_positions(robot, q):
    msg = JointTrajectory(joint_names=list(robot.joint_names))
    msg.points = [_point(q[:4], 1.0)]
    return msg


def _moving_at_the_end(robot, q):
    msg = JointTrajectory(joint_names=list(robot.joint_names))
    msg.points = [_point(q + 0.1, 1.0, np.full(6, 0.1))]
    return msg


def _in_the_past(robot, q):
    msg = JointTrajectory(joint_names=list(robot.joint_names))
    msg.header.stamp.sec = 1000             # 1970: long past
    msg.points = [_point(q + 0.1, 1.0, np.zeros(6))]
    return msg


@pytest.mark.parametrize('make, reason', [
    (_wrong_names, 'wrong_joints'), (_partial, 'wrong_joints'),
    (_not_increasing, 'not_increasing'), (_nan, 'non_finite'),
    (_far_start, 'start_mismatch'), (_too_fast_from_here, 'limits'),
    (_short_positions, 'wrong_size'), (_moving_at_the_end, 'nonzero_final_velocity'),
    (_in_the_past, 'in_past')])
def test_invalid_trajectories_are_rejected_counted_and_the_arm_holds(setup, make, reason):
    probe, robot = setup['probe'], setup['robot']
    q = probe.settle()
    before = probe.stats
    probe.send(make(robot, q))
    st = probe.wait_stats(lambda s: s['rejected'][reason] == before['rejected'][reason] + 1)
    assert st['rejected_total'] == before['rejected_total'] + 1
    assert st['accepted'] == before['accepted']
    assert st['last_rejection'].startswith(reason)
    probe.spin(0.5)
    np.testing.assert_allclose(probe.q, q, atol=1e-12)        # holding
    assert setup['proc'].poll() is None
    assert f'trajectory rejected ({reason})' in setup['log'].read_text()


def test_a_rejection_mid_motion_keeps_the_motion_and_diagnostics_warn(setup):
    probe, robot = setup['probe'], setup['robot']
    q0 = probe.settle()
    msg, traj = _planned(robot, q0, START)
    before = probe.stats
    probe.send(msg)
    probe.wait_stats(lambda s: s['accepted'] == before['accepted'] + 1)
    probe.spin(0.5)
    probe.send(_far_start(robot, probe.q))
    probe.diagnostics.clear()
    st = probe.wait_stats(lambda s: s['completed'] == before['completed'] + 1,
                          traj.duration + 20.0)
    assert st['rejected']['start_mismatch'] == before['rejected']['start_mismatch'] + 1
    probe.wait_at(START)
    assert spin_until(probe.node, lambda: any(d.level == b'\x01' for d in probe.diagnostics),
                      10.0), [d.message for d in probe.diagnostics]
    warn = [d for d in probe.diagnostics if d.level == b'\x01'][0]
    assert 'rejected' in warn.message and 'start_mismatch' in warn.message


def test_replacement_mid_motion_is_continuous(setup):
    probe, robot = setup['probe'], setup['robot']
    q0 = probe.settle()
    goal = _far_end(q0)
    up = np.sign(goal[0] - q0[0])                # the pan joint's direction to the goal
    msg, traj = _planned(robot, q0, goal)
    before = probe.stats
    probe.states.clear()
    probe.send(msg)
    probe.wait_stats(lambda s: s['accepted'] == before['accepted'] + 1)
    spin_until(probe.node, lambda: np.abs(probe.q - q0).max() > 0.3, 20.0)
    # stamp 0, first point 0.4 s ahead: from the current state (whatever it is on arrival)
    target = q0 + np.array([-0.3 * up, 0.1, -0.1, 0.0, 0.0, 0.0])
    new = JointTrajectory(joint_names=list(robot.joint_names))
    new.points = [_point(target, 1.6, np.zeros(6))]
    probe.send(new)
    st = probe.wait_stats(lambda s: s['replaced'] == before['replaced'] + 1)
    assert st['completed'] == before['completed']          # the first one did not complete
    st = probe.wait_stats(lambda s: s['completed'] == before['completed'] + 1, 20.0)
    assert st['goal']['interpolation'] == 'cubic'
    probe.wait_at(target)
    # no jump: between any two joint states the arm moved at most at the limit speed
    assert _max_speed(probe.states) < np.pi * 1.05
    # and it really turned back: the pan joint went towards the goal, then back to the target
    pan = np.array([s[1][0] for s in probe.states])
    assert (up * (pan - q0[0])).max() > 0.3 and pan[-1] == pytest.approx(target[0], abs=1e-6)


def test_an_empty_trajectory_is_refused_and_the_motion_goes_on(setup):
    """The JTC refuses a trajectory without points; it is no stop (the planner sends one)."""
    probe, robot = setup['probe'], setup['robot']
    q0 = probe.settle()
    target = START if np.abs(q0 - START).max() > 0.5 else GOAL
    msg, traj = _planned(robot, q0, target)
    before = probe.stats
    probe.send(msg)
    probe.wait_stats(lambda s: s['accepted'] == before['accepted'] + 1)
    spin_until(probe.node, lambda: np.abs(probe.q - q0).max() > 0.2, 20.0)
    probe.send(JointTrajectory(joint_names=list(robot.joint_names)))
    st = probe.wait_stats(lambda s: s['rejected']['empty'] == before['rejected']['empty'] + 1)
    assert st['last_rejection'].startswith('empty') and st['goal']['state'] == 'executing'
    st = probe.wait_stats(lambda s: s['completed'] == before['completed'] + 1,
                          traj.duration + 20.0)
    assert st['goal']['state'] == 'succeeded'
    probe.wait_at(target)
    assert 'trajectory rejected (empty)' in setup['log'].read_text()


def _hold_here(robot, q, t=0.5):
    msg = JointTrajectory(joint_names=list(robot.joint_names))
    msg.points = [_point(q, t, np.zeros(6))]
    return msg


def test_a_burst_of_100_trajectories_is_processed_or_counted_lost(setup):
    """100 trajectories published at once: each is taken or shows as a sequence gap."""
    probe, robot = setup['probe'], setup['robot']
    q = probe.settle()
    before = probe.stats
    probe.diagnostics.clear()
    for _ in range(100):
        probe.send(_hold_here(robot, q))

    def accounted(s):
        return s['received'] - before['received'] + s['lost'] - before['lost'] == 100
    st = probe.wait_stats(accounted, 30.0)
    received = st['received'] - before['received']
    lost = st['lost'] - before['lost']
    assert st['lost_before_first'] == before['lost_before_first']
    assert st['loss_untracked'] == before['loss_untracked'], st
    handled = (st['accepted'] - before['accepted']) + (st['rejected_total']
                                                       - before['rejected_total'])
    assert handled == received, (received, handled)
    print(f'burst of 100: {received} received, {lost} counted lost')
    if lost:
        assert spin_until(probe.node, lambda: any(
            d.level == b'\x01' and 'lost' in d.message for d in probe.diagnostics), 10.0), \
            [d.message for d in probe.diagnostics]
    probe.settle()


def test_a_burst_into_a_shallow_queue_is_counted_lost_with_a_warn(tmp_path, setup, ros_node):
    """A burst that overruns queue_depth 1 and a depth-1 writer: the loss is counted, a WARN."""
    robot = setup['robot']
    scene = tmp_path / 'scene.yaml'
    write_scene(scene, origin=[-0.6, -0.6, -0.2], upper=[1.0, 1.4, 1.0], resolution=0.1,
                robot={'model': 'ur5e', 'tf_prefix': 'arm_'})
    params = write_params(tmp_path, NODE, {'scene_file': str(scene),
                                           'initial_positions': START.tolist(),
                                           'queue_depth': 1, 'diagnostics_period': 0.5})
    log = tmp_path / 'shallow.log'
    proc = start_node(NODE, '-r', '__ns:=/cell_q', params_file=params, log_path=log)
    stats, diags = {}, []
    subs = [ros_node.create_subscription(String, f'/cell_q/{NODE}/stats',
                                         lambda m: stats.update(json.loads(m.data)),
                                         LATCHED_QOS),
            ros_node.create_subscription(
                DiagnosticArray, '/diagnostics',
                lambda m: diags.extend(d for d in m.status if d.name.startswith('/cell_q/')),
                DIAGNOSTICS_QOS)]
    # a writer that keeps only its last message: what the reader has not taken is replaced
    pub = ros_node.create_publisher(JointTrajectory, f'/cell_q{UR_TOPIC}', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE))
    msg = _long(robot, START, 5000)         # slow enough to take that the burst overruns it
    try:
        assert spin_until(ros_node, lambda: stats and pub.get_subscription_count(), 30.0), \
            log.read_text()
        raw = serialize_message(msg)    # converted once (100 conversions took ~30 s)
        for _ in range(100):
            pub.publish(raw)
        # the writer keeps one message: under load even the first may be replaced before it is
        # delivered, a loss the reader sees only as its first sequence number (counted apart)
        assert spin_until(ros_node, lambda: stats['received'] + stats['lost']
                          + stats['lost_before_first'] == 100, 60.0), \
            f'the burst is not accounted for: {stats}'
        assert stats['loss_untracked'] == 0, stats
        print(f"burst of 100 into queue_depth 1: {stats['received']} received, "
              f"{stats['lost']} counted lost")
        if stats['lost'] == 0:
            # a machine that took every one of them in time lost nothing: nothing to warn
            return
        assert spin_until(ros_node, lambda: any(
            d.level == b'\x01' and 'lost' in d.message for d in diags), 10.0), \
            [d.message for d in diags]
        assert 'message(s) lost before publication' in log.read_text()
    finally:
        for sub in subs:
            ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(pub)
        assert stop_process(proc) == 0, log.read_text()


def _long(robot, q, n):
    """A slow 0.1 rad move of n quintic points (n up to 10^6: built as arrays)."""
    from types import SimpleNamespace
    times = np.linspace(0.0, 4.0, n)
    s = times / 4.0
    blend = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    dblend = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / 4.0
    ddblend = (60 * s - 180 * s ** 2 + 120 * s ** 3) / 16.0
    step = np.array([0.1, 0, 0, 0, 0, 0])
    traj = SimpleNamespace(times=times, positions=q + blend[:, None] * step,
                           velocities=dblend[:, None] * step,
                           accelerations=ddblend[:, None] * step)
    return joint_trajectory_msg(traj, robot.joint_names)


def _largest_gap(states, t_from):
    stamps = np.array([s[0] for s in states if s[0] >= t_from])
    return float(np.max(np.diff(stamps))) if stamps.size > 1 else float('inf')


@pytest.mark.parametrize('points, accepted', [(200_000, False), (10_000, True)])
def test_a_long_trajectory_does_not_stall_joint_states(setup, points, accepted):
    """Above max_points (10000): refused before decoding; at it: taken; joint_states go on."""
    probe, robot = setup['probe'], setup['robot']
    q = probe.settle()
    msg = _long(robot, q, points)
    before = probe.stats
    probe.spin(0.2)
    t_sent = probe.states[-1][0]
    probe.send(msg)
    if accepted:
        st = probe.wait_stats(lambda s: s['completed'] == before['completed'] + 1, 30.0)
        assert st['accepted'] == before['accepted'] + 1 and st['goal']['points'] == points
        probe.spin(0.2)
        np.testing.assert_allclose(probe.q, q + np.array([0.1, 0, 0, 0, 0, 0]), atol=1e-6)
    else:
        st = probe.wait_stats(
            lambda s: s['rejected']['too_long'] == before['rejected']['too_long'] + 1, 30.0)
        assert f'{points} points, more than max_points 10000' in st['last_rejection']
        probe.spin(0.5)
        np.testing.assert_allclose(probe.q, q, atol=1e-12)
    gap = _largest_gap(probe.states, t_sent)
    print(f'{points} points: largest joint_states gap {gap * 1e3:.0f} ms, callback '
          f"{probe.stats['processing_ms']['last_ms']:.0f} ms")
    # measured on a loaded 2-core machine: 0.2 s refused (taking 37 MB), 0.2-0.3 s taken;
    # before: 14.9 s for 200k points, 1.1 s for 20k
    assert gap < 0.6, f'joint_states stopped for {gap:.3f} s'


def test_speed_scaling_one_half_takes_about_twice_as_long(setup):
    probe, robot = setup['probe'], setup['robot']
    durations = {}
    for scaling in (1.0, 0.5):
        res = set_parameters(probe.node, NODE, {'speed_scaling': scaling}, timeout=15.0)
        assert res[0].successful, res[0].reason
        assert spin_until(probe.node, lambda: probe.scaling and probe.scaling[-1] == scaling,
                          10.0)
        q0 = probe.settle()
        target = START if np.abs(q0 - START).max() > 0.5 else GOAL
        msg, traj = _planned(robot, q0, target)
        before = probe.stats
        probe.states.clear()
        probe.send(msg)
        probe.wait_stats(lambda s: s['completed'] == before['completed'] + 1,
                         traj.duration / scaling + 20.0)
        probe.spin(0.2)
        moving = [s for s in probe.states if np.abs(s[1] - q0).max() > 1e-6
                  and np.abs(s[1] - target).max() > 1e-6]
        durations[scaling] = (moving[-1][0] - moving[0][0]) / traj.duration
        if scaling == 0.5:
            assert _max_speed(probe.states) < 0.5 * 1.0 * 1.1    # half the planned speed
    set_parameters(probe.node, NODE, {'speed_scaling': 1.0}, timeout=15.0)
    assert durations[1.0] == pytest.approx(1.0, abs=0.15)
    assert durations[0.5] / durations[1.0] == pytest.approx(2.0, abs=0.25)
    res = set_parameters(probe.node, NODE, {'speed_scaling': 1.5}, timeout=15.0)
    assert not res[0].successful and '[0.0, 1.0]' in res[0].reason


def test_bringup_starts_the_mock_controller_only_when_switched_on(tmp_path):
    from hacoll_ros.nodes.bringup import BringupConfig, node_command
    from hacoll_ros.node_table import PIPELINE
    assert BringupConfig.load(None).mock_controller is False
    assert NODE not in BringupConfig.load(None).nodes         # real cells: off by default
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text('nodes: [stomp_planner]\nmock_controller: true\n')
    config = BringupConfig.load(cfg)
    assert config.nodes == (NODE, 'stomp_planner')
    assert BringupConfig(nodes=PIPELINE, mock_controller=True).nodes == (NODE,) + PIPELINE
    assert BringupConfig(nodes=(NODE,), mock_controller=True).nodes == (NODE,)
    import yaml
    from support.ros import REPO
    data = yaml.safe_load((REPO / 'config' / f'{NODE}.yaml').read_text())
    assert list(data) == [f'/**/{NODE}']          # applies in any namespace
    cmd = node_command(NODE, config)
    assert cmd[cmd.index('--params-file') + 1].endswith('config/mock_ur_controller.yaml')
    assert 'autostart:=false' not in cmd


def test_every_validator_problem_maps_to_its_reason():
    """reason_code reads the first problem of check_jtc_trajectory (no DDS)."""
    from hacoll_ros.nodes.mock_ur_controller import reason_code
    from hacoll_ros.ros.trajectory_conversions import check_jtc_trajectory, ur_joint_names
    names = list(ur_joint_names('arm_'))
    q = START.copy()

    def first_problem(msg):
        problems = check_jtc_trajectory(msg, names, require_zero_stamp=False, now_ns=10 ** 18)
        assert problems
        return reason_code(problems[0])

    class R:
        joint_names = names
    effort = JointTrajectory(joint_names=names, points=[_point(q, 1.0, np.zeros(6))])
    effort.points[0].effort = [0.0] * 6
    denormal = JointTrajectory(joint_names=names, points=[_point(q, 1.0, np.zeros(6))])
    denormal.points[0].time_from_start.nanosec = 2_000_000_000
    too_fast = JointTrajectory(joint_names=names, points=[
        _point(q, 0.0, np.zeros(6)), _point(q + 2.0, 0.1, np.zeros(6))])
    outside = JointTrajectory(joint_names=names, points=[_point(q + [0, 0, 3.0, 0, 0, 0], 5.0,
                                                                np.zeros(6))])
    short_velocities = JointTrajectory(joint_names=names, points=[_point(q, 1.0, np.zeros(3))])
    cases = [(_wrong_names(R, q), 'wrong_joints'), (_partial(R, q), 'wrong_joints'),
             (JointTrajectory(joint_names=[], points=[_point(q, 1.0)]), 'wrong_joints'),
             (_not_increasing(R, q), 'not_increasing'), (_nan(R, q), 'non_finite'),
             (_short_positions(R, q), 'wrong_size'), (short_velocities, 'wrong_size'),
             (_moving_at_the_end(R, q), 'nonzero_final_velocity'), (effort, 'effort_set'),
             (_in_the_past(R, q), 'in_past'), (too_fast, 'limits'), (outside, 'limits'),
             (denormal, 'malformed')]
    assert [first_problem(m) for m, _ in cases] == [r for _, r in cases]


def test_any_serial_arm_a_panda_without_tasks(tmp_path, ros_node):
    """A 7-joint Panda scene without tasks: its names and limits, zeros clipped into them."""
    scene_path = write_scene(tmp_path / 'panda.yaml', origin=[-0.6, -0.6, -0.2],
                             upper=[1.0, 1.4, 1.0], resolution=0.1, robot={'model': 'panda'})
    panda = RobotModel.from_scene(Scene.load(scene_path))
    names = list(panda.joint_names)
    assert len(names) == 7
    log = tmp_path / 'panda.log'
    proc = start_node(NODE, '-r', '__ns:=/cell_p', '-p', f'scene_file:={scene_path}',
                      log_path=log)
    states, stats = [], {}
    subs = [ros_node.create_subscription(JointState, '/cell_p/joint_states', states.append,
                                         COMMAND_QOS),
            ros_node.create_subscription(String, f'/cell_p/{NODE}/stats',
                                         lambda m: stats.update(json.loads(m.data)),
                                         LATCHED_QOS)]
    pub = ros_node.create_publisher(JointTrajectory, f'/cell_p{UR_TOPIC}', COMMAND_QOS)
    try:
        assert spin_until(ros_node, lambda: states and stats and pub.get_subscription_count(),
                          30.0), log.read_text()
        assert list(states[-1].name) == names
        q0 = np.array(states[-1].position)
        np.testing.assert_allclose(q0, np.clip(np.zeros(7), panda.limits.lower,
                                               panda.limits.upper))
        goal = q0 + np.array([0.3, -0.2, 0.1, -0.3, 0.2, 0.4, -0.1])
        traj = time_parameterize(np.linspace(q0, goal, 8), TimingOptions(max_velocity=1.0,
                                                                         max_acceleration=2.0))
        pub.publish(joint_trajectory_msg(traj, names))
        assert spin_until(ros_node, lambda: stats.get('completed') == 1, traj.duration + 20.0), \
            (stats, log.read_text())
        spin_until(ros_node, lambda: False, 0.3)
        np.testing.assert_allclose(states[-1].position, goal, atol=1e-6)
        # a UR trajectory is not for this arm
        pub.publish(_partial(type('R', (), {'joint_names': names[:6]}), goal))
        assert spin_until(ros_node, lambda: stats['rejected']['wrong_joints'] == 1, 10.0), stats
    finally:
        for sub in subs:
            ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(pub)
        assert stop_process(proc) == 0, log.read_text()


def test_initial_positions_default_to_the_scene_task_and_bad_ones_fail_at_start(
        tmp_path, ros_node):
    scene = Scene.load()                                    # the bundled cell: task a_to_b
    log = tmp_path / 'default.log'
    proc = start_node(NODE, '-r', '__ns:=/cell_d', log_path=log)
    states = []
    sub = ros_node.create_subscription(JointState, '/cell_d/joint_states', states.append,
                                       COMMAND_QOS)
    try:
        assert spin_until(ros_node, lambda: states, 30.0), log.read_text()
        np.testing.assert_allclose(states[-1].position, scene.tasks['a_to_b'].start)
    finally:
        ros_node.destroy_subscription(sub)
        assert stop_process(proc) == 0, log.read_text()
    for args, needle in ((['-p', 'initial_positions:=[0.1, 0.2, 0.3]'], 'has 3 values'),
                         (['-p', 'initial_task:=nowhere'], "initial_task 'nowhere'"),
                         (['-p', 'initial_positions:=[0.0, 0.0, 4.0, 0.0, 0.0, 0.0]'],
                          'outside the joint limits'),
                         (['-p', 'speed_scaling:=1.5'], 'speed_scaling')):
        bad_log = tmp_path / 'bad.log'
        bad = start_node(NODE, '-r', '__ns:=/cell_bad', *args, log_path=bad_log)
        assert bad.wait(60) == 1, bad_log.read_text()
        assert needle in bad_log.read_text(), bad_log.read_text()
