"""Done-when test of issue 11 over DDS: a person reaches into the path of the executing arm.

Processes: occupancy_mapper (started from an earlier session's MAP.npz: a worker at a bench
behind the robot, away from the arc it sweeps; it goes on counting the live person too),
costmap_publisher (its cost map on human/costmap_grid), stomp_planner (execute, monitor, Occ)
and mock_ur_controller (the arm); the test node plays the person on human/skeleton at 30 Hz
(what the mapper and the planner both read): standing beside the arc the arm sweeps, then,
when the controller's joint_states show the arm 30 % along, reaching with the right hand to
where the planned motion will be at 70 %, holding it there, and withdrawing. The separation is
measured from what the arm did (the controller's joint_states, robot spheres by forward
kinematics) against the body the test published at that instant.

With monitoring the separation never falls below ``separation_distance`` and the goal is still
reached; with ``monitor:=false`` the same reach intrudes (so the test can fail).
"""

import json

import numpy as np
import pytest
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions, LiveHumans
from hacoll_ros.core.human.occupancy import OccupancyMap
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.planning.timing import time_parameterize
from hacoll_ros.io.maps import save_map
from hacoll_ros.ros.conversions import skeletons_to_cloud
from hacoll_ros.ros.qos import COMMAND_QOS, GOAL_QOS, LATCHED_QOS, SENSOR_QOS
from hacoll_ros.ros.trajectory_conversions import joint_state_vector
from support.people import standing_person
from support.ros import (call_service, FINAL_GOAL_STATES, final_goal_status, ros_node_fixture,
                         send_joint_goal, set_parameters, spin_until, start_node, stop_process,
                         write_params)
from support.scenes import write_table_cell

NODE = '/stomp_planner'
UR_TOPIC = '/scaled_joint_trajectory_controller/joint_trajectory'
START = np.array([-1.4, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.0, -1.2, 1.5, -1.87, -1.5708, 0.0])
SEPARATION = 0.15
MAX_VEL = 1.0


def _scene(tmp_path):
    return write_table_cell(tmp_path / 'scene.yaml')


class Person:
    """The replayed person: where they stand, where they reach, and the frame they are in."""

    def __init__(self, robot, target):
        self.target = np.asarray(target, dtype=float)
        out = self.target[:2] / np.linalg.norm(self.target[:2])
        self.feet = np.r_[self.target[:2] + 0.75 * out, -0.75]
        self.reach = 0.0
        self.visible = True

    def skeleton(self):
        return standing_person(self.feet, self.target, self.target, self.reach)


class Cell:
    """The test's side: cost map, person and goals out; joint states, status, trajectories in."""

    def __init__(self, node, scene, robot):
        self.node, self.scene, self.robot = node, scene, robot
        self.person = None
        self.status = []
        self.trajectories = []
        self.q = None
        self.mock_stats = None
        self.planner_stats = None
        self.records = []          # (q, skeleton published last) for every joint state
        self.on_state = None
        self.skel_pub = node.create_publisher(PointCloud2, '/human/skeleton', SENSOR_QOS)
        self.goal_pub = node.create_publisher(JointState, f'{NODE}/goal_joints', GOAL_QOS)
        self._subs = [
            node.create_subscription(String, f'{NODE}/status',
                                     lambda m: self.status.append(json.loads(m.data)),
                                     GOAL_QOS),
            node.create_subscription(JointState, '/joint_states', self._on_js, 10),
            node.create_subscription(JointTrajectory, UR_TOPIC, self.trajectories.append,
                                     COMMAND_QOS),
            node.create_subscription(String, '/mock_ur_controller/stats', lambda m: setattr(
                self, 'mock_stats', json.loads(m.data)), LATCHED_QOS),
            node.create_subscription(String, f'{NODE}/stats', lambda m: setattr(
                self, 'planner_stats', json.loads(m.data)), LATCHED_QOS),
        ]
        self._last_skeleton = None
        node.create_timer(1.0 / 30.0, self._publish_person)

    def _on_js(self, msg):
        self.q = joint_state_vector(msg, self.robot.joint_names)
        if self._last_skeleton is not None:
            self.records.append((self.q, self._last_skeleton,
                                 self.node.get_clock().now().nanoseconds * 1e-9,
                                 self.person.reach))
        if self.on_state is not None:
            self.on_state(self.q)

    def _publish_person(self):
        stamp = self.node.get_clock().now()
        if self.person is None or not self.person.visible:
            self._last_skeleton = None
            # a live tracker that sees nobody sends empty frames (silence would be unknown)
            self.skel_pub.publish(skeletons_to_cloud({}, 'world', stamp.to_msg()))
            return
        skel = self.person.skeleton()
        self._last_skeleton = skel
        self.skel_pub.publish(skeletons_to_cloud({7: skel}, 'world', stamp.to_msg()))

    def spin(self, seconds):
        spin_until(self.node, lambda: False, seconds)

    def send_goal(self, q):
        return send_joint_goal(self.node, self.goal_pub, self.robot.joint_names, self.status, q)

    def final(self, goal_id, timeout=120.0):
        return final_goal_status(self.node, self.status, goal_id, timeout)

    def events(self, goal_id):
        return [s for s in self.status if s['goal_id'] == goal_id]

    def min_separation(self):
        """Least clearance (m) of the executed motion to the body published at that time."""
        least = np.inf
        humans = LiveHumans(LiveHumanOptions(separation_distance=0.0, prediction_horizon=0.0))
        self.least_at = None
        for q, skel, t, reach in self.records:
            humans.update({0: skel}, 0.0, 0.0)
            c, _ = humans.query(self.robot.sample_points(q[None]), self.robot.point_radii)
            if float(c[0]) < least:
                least, self.least_at = float(c[0]), (t, reach, q.round(3).tolist())
        return least


ros_node = ros_node_fixture('test_monitoring')


@pytest.fixture(scope='module')
def cell(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('monitoring')
    scene_path = _scene(tmp)
    scene = Scene.load(scene_path)
    robot = RobotModel.from_scene(scene)
    # the historical map: counts of a worker at a bench behind the robot (x < -0.2 m)
    counts = np.zeros(scene.grid.shape, dtype=np.int64)
    i, j, k = np.indices(scene.grid.shape)
    xyz = scene.grid.origin + (np.stack([i, j, k], axis=-1) + 0.5) * scene.grid.resolution
    bench = (xyz[..., 0] < -0.25) & (np.abs(xyz[..., 1] - 0.2) < 0.3) & (xyz[..., 2] > 0.0)
    counts[bench] = 40
    history = save_map(tmp / 'MAP.npz', OccupancyMap(scene.grid, counts, frames=400))
    mapper = write_params(tmp, 'occupancy_mapper', {
        'scene_file': str(scene_path), 'initial_map': str(history), 'publish_rate': 2.0})
    costmap = write_params(tmp, 'costmap_publisher', {'scene_file': str(scene_path),
                                                      'mode': 'occ'})
    planner = write_params(tmp, 'stomp_planner', {
        'scene_file': str(scene_path), 'execute': True, 'monitor': True, 'seed': 1,
        'mode': 'occ',
        'max_velocity': MAX_VEL, 'separation_distance': SEPARATION,
        'prediction_horizon': 0.1, 'replan_budget': 1.5, 'lead_time': 0.2,
        # the stop-only monitor, whose flow these tests pin down; the speed and separation
        # monitor (the default) has its own test here and test/evaluation/test_ssm_closed_loop
        'ssm': False,
        'joint_state_max_age': 5.0, 'rrt_guesses': 0})
    mock = write_params(tmp, 'mock_ur_controller', {
        'scene_file': str(scene_path), 'initial_positions': START.tolist()})
    params = {'occupancy_mapper': mapper, 'costmap_publisher': costmap,
              'stomp_planner': planner, 'mock_ur_controller': mock}
    logs = {name: tmp / f'{name}.log' for name in params}
    procs = {name: start_node(name, params_file=path, log_path=logs[name])
             for name, path in params.items()}
    try:
        c = Cell(ros_node, scene, robot)
        ok = spin_until(ros_node, lambda: c.q is not None
                        and c.goal_pub.get_subscription_count() > 0
                        and c.skel_pub.get_subscription_count() > 1, 60.0)
        assert ok, '\n'.join(p.read_text() for p in logs.values())
        # the planner holds a cost map the chain made from the historical counts: costmap_publisher
        # built one from the mapper's occupancy (after its obstacles-only start map) and the
        # planner accepted a map (latched, depth 1: a planner that subscribed late gets the last)
        # with the history (min_history: the obstacles-only start map is not planned on)
        cm = {}
        sub = ros_node.create_subscription(String, '/costmap_publisher/stats',
                                           lambda m: cm.update(json.loads(m.data)), LATCHED_QOS)
        ok = spin_until(ros_node, lambda: cm.get('received', 0) > 0 and cm.get('published', 0) > 1
                        and cm['layer_updates'].get('occupancy', 0) > 0
                        and c.planner_stats is not None
                        and c.planner_stats['costmaps']['accepted'] > 0
                        and (c.planner_stats['costmaps'].get('history') or 0) > 0, 60.0)
        c.spin(1.0)
        ros_node.destroy_subscription(sub)
        assert ok, (f'costmap_publisher {cm}; planner '
                    f'{c.planner_stats and c.planner_stats["costmaps"]}\n'
                    + '\n'.join(p.read_text()[-2000:] for p in logs.values()))
        c.logs = logs
        yield c
        died = {name: proc.poll() for name, proc in procs.items()}
        assert not any(code is not None for code in died.values()), \
            '\n'.join(f'{n} died:\n{logs[n].read_text()}' for n, code in died.items()
                      if code is not None)
    finally:
        # a failed setup or test must not leave the nodes running (they load the machine)
        codes = {name: stop_process(proc) for name, proc in procs.items()}
    assert all(code == 0 for code in codes.values()), \
        '\n'.join(logs[n].read_text() for n, code in codes.items() if code != 0)


def _reach_target(cell, at=0.7):
    """Where the planned motion START -> GOAL is at ``at`` (the end-effector, m)."""
    timing = time_parameterize(np.linspace(START, GOAL, 30), None, cell.robot.joint_names)
    q = timing.sample(np.array([at * timing.duration]))[0][0]
    return cell.robot.ee_position(q)


def _run(cell, goal, reach_at=0.3, hold=3.0, reach_time=0.5):
    """Send ``goal``; at ``reach_at`` of the way (shoulder pan) the person reaches in (over
    ``reach_time`` s) for ``hold`` s and withdraws. Returns the final status and events."""
    person = cell.person
    start_pan = float(cell.q[0])
    state = {'t0': None}

    def watch(q):
        span = goal[0] - start_pan
        frac = (q[0] - start_pan) / span if span != 0.0 else 1.0   # already there: a hold
        if state['t0'] is None and frac >= reach_at:
            state['t0'] = cell.node.get_clock().now().nanoseconds * 1e-9

    cell.records.clear()
    cell.on_state = watch
    gid = cell.send_goal(goal)

    def animate():
        t0 = state['t0']
        if t0 is None:
            return False
        t = cell.node.get_clock().now().nanoseconds * 1e-9 - t0
        rt = reach_time
        person.reach = float(np.clip(t / rt, 0.0, 1.0)) if t < rt + hold else \
            float(np.clip(1.0 - (t - rt - hold) / rt, 0.0, 1.0))
        return t > 2 * rt + hold

    def finished():
        withdrawn = animate()
        final = any(s['goal_id'] == gid and s['state'] in FINAL_GOAL_STATES for s in cell.status)
        there = np.max(np.abs(cell.q - goal)) < 0.02
        return final and there and (withdrawn or state['t0'] is None)
    assert spin_until(cell.node, finished, 120.0), (
        f'goal {gid} did not finish: {cell.events(gid)}\n'
        + cell.logs['stomp_planner'].read_text()[-3000:])
    cell.on_state = None
    if person is not None:
        person.reach = 0.0
    assert state['t0'] is not None or reach_at > 1.0, 'the arm never got 30 % along'
    return cell.final(gid), cell.events(gid)


class WorkingPerson(Person):
    """A person whose hand works in small circles (0.2 m/s) beside the path."""

    def __init__(self, robot, target, gap, clock):
        out = np.r_[np.asarray(target[:2]) / np.linalg.norm(target[:2]), 0.0]
        super().__init__(robot, np.asarray(target, dtype=float) + gap * out)
        self.work, self.clock, self.reach = self.target.copy(), clock, 1.0

    def skeleton(self):
        t = self.clock()
        self.target = self.work + 0.05 * np.r_[np.cos(4 * t), np.sin(4 * t), 0.0]
        return super().skeleton()


def test_speed_scaling_keeps_the_arm_moving_beside_a_working_person(cell):
    """ssm (the default): the arm slows past the person's hand and never halts, over DDS."""
    clock = lambda: cell.node.get_clock().now().nanoseconds * 1e-9  # noqa: E731
    assert set_parameters(cell.node, 'stomp_planner', {'ssm': True}, timeout=15.0,
                          wait_timeout=10.0)
    try:
        cell.person = WorkingPerson(cell.robot, _reach_target(cell, 0.5), 0.3, clock)
        cell.spin(1.0)
        for goal in (GOAL, START):                  # there and back, past the person twice
            gid = cell.send_goal(goal)
            final = cell.final(gid)
            assert final['state'] == 'succeeded', (
                final, cell.logs['stomp_planner'].read_text()[-3000:])
            events = [(e['state'], e['reason']) for e in cell.events(gid)]
            assert final['halts'] == 0 and final['pauses'] == 0, (
                events, cell.logs['stomp_planner'].read_text()[-3000:])
            assert final['separation'] >= SEPARATION, final
            assert 0.0 < final['least_fraction'] <= 1.0, final
            assert spin_until(cell.node, lambda: np.max(np.abs(cell.q - goal)) < 0.02, 10.0)
        cell.person.visible = False
        cell.spin(1.0)
        _controller_took_everything(cell)
    finally:
        if cell.person is not None:
            cell.person.visible = False
        assert set_parameters(cell.node, 'stomp_planner', {'ssm': False}, timeout=15.0,
                              wait_timeout=10.0)
        if cell.q is not None and np.max(np.abs(cell.q - START)) > 0.02:
            # a failure half way leaves the arm at the goal: the next test starts at START
            cell.final(cell.send_goal(START))
            spin_until(cell.node, lambda: np.max(np.abs(cell.q - START)) < 0.02, 10.0)


def test_person_reaching_in_is_avoided_and_the_goal_still_reached(cell):
    """The stop-only monitor (ssm false) against a fast reach onto the path ahead."""
    _start_at(cell, START)
    cell.person = Person(cell.robot, _reach_target(cell))
    cell.spin(1.0)                       # the planner has seen the person standing
    final, events = _run(cell, GOAL)
    states = [e['state'] for e in events]
    assert final['state'] == 'succeeded', (final, cell.logs['stomp_planner'].read_text()[-3000:])
    assert final['executed'] is True
    # the monitor reacted: a replan or a pause (then a resume), each with its separation
    reacted = [e for e in events if e['state'] in ('replanned', 'paused')]
    assert reacted, states
    assert all(isinstance(e['separation'], float) for e in reacted)
    if 'paused' in states:
        assert 'resumed' in states[states.index('paused'):], states
    assert len(cell.trajectories) >= 2        # the first plan and a replacement or stop
    # the arm ended at the goal
    assert np.max(np.abs(cell.q - GOAL)) < 0.02, cell.q
    least = cell.min_separation()
    assert least >= SEPARATION, (f'the arm came within {least:.3f} m of the person at '
                                 f'{cell.least_at}; events {events}')
    assert final['separation'] is not None and final['separation'] >= SEPARATION - 0.02
    _controller_took_everything(cell)


def _hide_person(cell):
    """The person (if one was placed) leaves the sensor's view."""
    if cell.person is not None:
        cell.person.visible = False


def _start_at(cell, q):
    """
    Have the arm at ``q`` for a test.

    Moved there with nobody in view when it is not (the test runs alone, or in another order).
    """
    if np.max(np.abs(cell.q - q)) >= 0.02:
        _hide_person(cell)
        assert cell.final(cell.send_goal(q))['state'] == 'succeeded'
        assert spin_until(cell.node, lambda: np.max(np.abs(cell.q - q)) < 0.02, 30.0)


def _controller_took_everything(cell):
    """Every trajectory the planner sent was accepted by the controller (JTC-valid joins)."""
    sent = len(cell.trajectories)
    assert spin_until(cell.node, lambda: cell.mock_stats is not None
                      and cell.mock_stats['received'] >= sent, 10.0), cell.mock_stats
    assert cell.mock_stats['rejected_total'] == 0, cell.mock_stats['last_rejection']
    assert spin_until(cell.node, lambda: cell.planner_stats is not None
                      and cell.planner_stats['monitor']['not_followed'] == 0, 5.0)


def test_a_slow_reach_far_ahead_is_avoided_by_a_replacement_the_controller_accepts(cell):
    """A hand that creeps towards the end of the path: time to replan (or else to stop)."""
    _hide_person(cell)
    cell.spin(1.0)
    final, _ = _run(cell, START, reach_at=2.0)
    assert final['state'] == 'succeeded', final
    cell.person = Person(cell.robot, _reach_target(cell, 0.85))
    cell.spin(1.0)
    cell.trajectories.clear()
    final, events = _run(cell, GOAL, reach_at=0.05, hold=4.0, reach_time=2.0)
    assert final['state'] == 'succeeded', final
    states = [e['state'] for e in events]
    assert {'replanned', 'paused'} & set(states), states
    assert len(cell.trajectories) >= 2
    assert np.max(np.abs(cell.q - GOAL)) < 0.02
    least = cell.min_separation()
    assert least >= SEPARATION, (f'the arm came within {least:.3f} m of the person at '
                                 f'{cell.least_at}; events {events}')
    _controller_took_everything(cell)


def test_without_monitoring_the_same_reach_intrudes(cell):
    cell.person = Person(cell.robot, _reach_target(cell, 0.85))    # the slow reach's person
    cell.person.visible = False
    cell.spin(1.0)                         # stale: dropped
    final, _ = _run(cell, START, reach_at=2.0)      # back to the start, no reach
    assert final['state'] == 'succeeded', final
    cell.person.visible = True
    assert set_parameters(cell.node, 'stomp_planner', {'monitor': False}, timeout=15.0,
                          wait_timeout=10.0)
    try:
        cell.spin(1.0)
        cell.trajectories.clear()
        final, events = _run(cell, GOAL)
        assert final['state'] == 'succeeded', final
        # the goal 'succeeded' when the trajectory was sent; the arm drove on into the hand
        assert spin_until(cell.node, lambda: np.max(np.abs(cell.q - GOAL)) < 0.02, 30.0)
    finally:        # the tests after this one monitor again
        assert set_parameters(cell.node, 'stomp_planner', {'monitor': True}, timeout=15.0,
                              wait_timeout=10.0)
    assert not [e for e in events if e['state'] in ('replanned', 'paused')]
    assert len(cell.trajectories) == 1
    least = cell.min_separation()
    assert least < SEPARATION, f'expected an intrusion, the least separation was {least:.3f} m'


def test_skeleton_frames_refused_and_counted(cell):
    before = dict(cell.planner_stats['skeletons']['rejected_by'])
    person = cell.person or Person(cell.robot, _reach_target(cell))
    wrong = skeletons_to_cloud({3: person.skeleton()}, 'camera')
    cut = skeletons_to_cloud({3: person.skeleton()}, 'world')
    cut.data = bytes(cut.data)[:-5]
    cell.skel_pub.publish(wrong)
    cell.skel_pub.publish(cut)

    def counted():
        by = cell.planner_stats['skeletons']['rejected_by']
        return (by['wrong_frame'] > before['wrong_frame']
                and by['malformed'] > before['malformed'])
    assert spin_until(cell.node, counted, 20.0), cell.planner_stats['skeletons']
    assert 'refused' in cell.planner_stats['skeletons']['last_reason']


def test_goal_inside_a_live_body_fails_and_the_map_alone_still_plans(cell):
    """At plan time the live body is a hard constraint; live_constraint:=false plans anyway."""
    _start_at(cell, GOAL)
    cell.person = Person(cell.robot, cell.robot.ee_position(START))
    cell.person.reach = 1.0                       # the hand where the goal puts the tool
    cell.spin(1.0)
    n = len(cell.trajectories)
    gid = cell.send_goal(START)
    final = cell.final(gid)
    assert final['state'] == 'failed' and final['failure'] == 'goal_in_live_body', final
    assert 'protective distance' in final['reason']
    cell.spin(0.5)
    assert len(cell.trajectories) == n                  # nothing was sent
    assert set_parameters(cell.node, 'stomp_planner', {'live_constraint': False,
                                                       'execute': False}, timeout=15.0,
                          wait_timeout=10.0)
    gid = cell.send_goal(START)
    final = cell.final(gid)
    assert final['state'] == 'succeeded' and final['executed'] is False, final
    assert set_parameters(cell.node, 'stomp_planner', {'live_constraint': True,
                                                       'execute': True, 'monitor': True},
                          timeout=15.0, wait_timeout=10.0)
    stale = cell.planner_stats['skeletons']['dropped_stale']
    cell.person.visible = False
    assert spin_until(cell.node, lambda: cell.planner_stats['skeletons']['bodies'] == 0
                      and cell.planner_stats['skeletons']['dropped_stale'] > stale, 10.0)


def test_cancel_while_executing_stops_the_arm(cell):
    n = len(cell.trajectories)
    stops = cell.planner_stats['monitor']['canceled_stops']
    start_pan = float(cell.q[0])
    gid = cell.send_goal(START)
    assert spin_until(cell.node, lambda: (cell.q[0] - start_pan) / (START[0] - start_pan)
                      >= 0.3, 60.0)
    res = call_service(cell.node, Trigger, f'{NODE}/cancel', Trigger.Request(), timeout=20.0)
    assert res.success, res.message
    final = cell.final(gid)
    assert final['state'] == 'canceled' and 'canceled through ~/cancel' in final['reason']
    assert spin_until(cell.node, lambda: len(cell.trajectories) >= n + 2, 10.0)  # plan, stop
    # the arm comes to rest short of the goal
    for _ in range(100):
        before = cell.q.copy()
        cell.spin(0.3)
        if np.max(np.abs(cell.q - before)) < 1e-6:
            break
    else:
        pytest.fail('the arm did not stop')
    assert np.max(np.abs(cell.q - START)) > 0.1
    assert spin_until(cell.node, lambda: cell.planner_stats['monitor']['canceled_stops']
                      > stops, 10.0)
    _controller_took_everything(cell)


def test_a_goal_the_arm_does_not_reach_fails_instead_of_succeeding(cell):
    """The controller paused (speed_scaling 0): the plan is sent, but success waits for the arm."""
    assert set_parameters(cell.node, 'stomp_planner', {'execution_timeout': 2.0},
                          timeout=15.0, wait_timeout=10.0)
    assert set_parameters(cell.node, 'mock_ur_controller', {'speed_scaling': 0.0},
                          timeout=15.0, wait_timeout=10.0)
    try:
        timeouts = cell.planner_stats['monitor']['execution_timeouts']
        goal = GOAL if np.max(np.abs(cell.q - GOAL)) > 0.5 else START
        final = cell.final(cell.send_goal(goal), timeout=60.0)
        assert final['state'] == 'failed' and final['failure'] == 'execution_timeout', final
        assert 'did not reach the goal' in final['reason']
        assert spin_until(cell.node, lambda: cell.planner_stats['monitor']['execution_timeouts']
                          > timeouts, 10.0)
    finally:
        assert set_parameters(cell.node, 'mock_ur_controller', {'speed_scaling': 1.0},
                              timeout=15.0, wait_timeout=10.0)
        assert set_parameters(cell.node, 'stomp_planner', {'execution_timeout': 10.0},
                              timeout=15.0, wait_timeout=10.0)
    cell.spin(4.0)             # the controller finishes the trajectory it had
