"""stomp_planner's live bodies judged by their stamps, and a tracker gone silent, over DDS.

Processes: stomp_planner (``execute``, ``monitor``, mode ``rrt``: no cost map needed) and
mock_ur_controller (the arm and its ``joint_states``). The test node is the person sensor on
``human/skeleton``: while ``tracker.live`` it sends a frame every 1/30 s, empty (nobody there)
unless a person is set. A frame stamped in the past, in the future or 0 is refused; a tracker
that went silent is unknown, not empty: a new monitored goal waits ``tracking_wait`` s for
frames, then fails ``tracking_lost`` (or goes ahead when frames come again).
"""

import json
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String

from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.ros.conversions import skeletons_to_cloud
from hacoll_ros.ros.qos import DIAGNOSTICS_QOS, GOAL_QOS, LATCHED_QOS, SENSOR_QOS
from hacoll_ros.ros.trajectory_conversions import joint_state_vector
from support.people import standing_person
from support.ros import (final_goal_status, ros_node_fixture, send_joint_goal, spin_until,
                         start_node, stop_process, write_params)
from support.scenes import write_table_cell

NODE = '/stomp_planner'
START = np.array([-1.4, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([-0.6, -1.2, 1.5, -1.87, -1.5708, 0.0])
STALENESS = 0.5
TRACKING_WAIT = 1.5


class Tracker:
    """The test's side: skeleton frames and goals out; status, stats, diagnostics in."""

    def __init__(self, node, robot):
        self.node, self.robot = node, robot
        self.live = False
        self.person = None
        self.status, self.diagnostics = [], []
        self.stats = None
        self.q = None
        self.skel_pub = node.create_publisher(PointCloud2, '/human/skeleton', SENSOR_QOS)
        self.goal_pub = node.create_publisher(JointState, f'{NODE}/goal_joints', GOAL_QOS)
        self._subs = [
            node.create_subscription(String, f'{NODE}/status',
                                     lambda m: self.status.append(json.loads(m.data)),
                                     GOAL_QOS),
            node.create_subscription(String, f'{NODE}/stats', lambda m: setattr(
                self, 'stats', json.loads(m.data)), LATCHED_QOS),
            node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                     DIAGNOSTICS_QOS),
            node.create_subscription(JointState, '/joint_states', self._on_js, 10),
        ]
        node.create_timer(1.0 / 30.0, self._tick)

    def _on_js(self, msg):
        self.q = joint_state_vector(msg, self.robot.joint_names)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.startswith(f'{NODE}:'):
                self.diagnostics.append((status.level, status.message,
                                         {kv.key: kv.value for kv in status.values}))

    def frame(self, stamp_ns=None):
        bodies = {} if self.person is None else {5: self.person}
        if stamp_ns is None:
            stamp_ns = self.node.get_clock().now().nanoseconds
        return skeletons_to_cloud(bodies, 'world', stamp_ns)

    def _tick(self):
        if self.live:
            self.skel_pub.publish(self.frame())

    def skeletons(self):
        return self.stats['skeletons']

    def warned(self, since, words, key=None, value=None):
        """Wait (bounded) for a planner WARN on /diagnostics after ``since`` naming ``words``."""
        def found():
            return any(level == DiagnosticStatus.WARN and words in text
                       and (key is None or values.get(key) == value)
                       for level, text, values in self.diagnostics[since:])
        return spin_until(self.node, found, 10.0)

    def send_goal(self, q):
        return send_joint_goal(self.node, self.goal_pub, self.robot.joint_names, self.status, q)


ros_node = ros_node_fixture('test_skeleton_tracking')


@pytest.fixture(scope='module')
def cell(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('tracking')
    scene_path = write_table_cell(tmp / 'scene.yaml')
    robot = RobotModel.from_scene(Scene.load(scene_path))
    planner = write_params(tmp, 'stomp_planner', {
        'scene_file': str(scene_path), 'execute': True, 'monitor': True, 'mode': 'rrt',
        'seed': 1, 'max_velocity': 1.5, 'staleness_timeout': STALENESS,
        'tracking_wait': TRACKING_WAIT, 'joint_state_max_age': 5.0,
        'diagnostics_period': 0.3, 'log_throttle': 0.5})
    mock = write_params(tmp, 'mock_ur_controller', {
        'scene_file': str(scene_path), 'initial_positions': START.tolist()})
    logs = {name: tmp / f'{name}.log' for name in ('stomp_planner', 'mock_ur_controller')}
    procs = {'stomp_planner': start_node('stomp_planner', params_file=planner,
                                         log_path=logs['stomp_planner']),
             'mock_ur_controller': start_node('mock_ur_controller', params_file=mock,
                                              log_path=logs['mock_ur_controller'])}
    try:
        t = Tracker(ros_node, robot)
        ok = spin_until(ros_node, lambda: t.q is not None and t.stats is not None
                        and t.goal_pub.get_subscription_count() > 0
                        and t.skel_pub.get_subscription_count() > 0, 60.0)
        assert ok, '\n'.join(p.read_text() for p in logs.values())
        t.logs = logs
        yield t
        died = {n: p.poll() for n, p in procs.items() if p.poll() is not None}
        assert not died, '\n'.join(f'{n} died:\n{logs[n].read_text()}' for n in died)
    finally:
        codes = {name: stop_process(proc) for name, proc in procs.items()}
    assert all(code == 0 for code in codes.values()), \
        '\n'.join(logs[n].read_text() for n, code in codes.items() if code != 0)


def _final(cell, gid, timeout=60.0):
    return final_goal_status(cell.node, cell.status, gid, timeout)


def _at(cell, q):
    return spin_until(cell.node, lambda: np.max(np.abs(cell.q - q)) < 0.02, 30.0)


def test_no_frame_yet_warns_and_a_monitored_goal_goes_ahead(cell):
    """'never' (no person sensor connected): a WARN on /diagnostics, not a failed goal."""
    if cell.skeletons()['received']:
        pytest.skip('needs the fresh node of this module (no frame yet): it runs first in its '
                    'file or alone')
    assert cell.skeletons()['tracking'] == 'never'
    assert cell.warned(0, 'monitor on, no skeleton frame received yet',
                       'skeletons.tracking', 'never'), cell.diagnostics[-1:]
    final = _final(cell, cell.send_goal(GOAL))
    assert final['state'] == 'succeeded', (final, cell.logs['stomp_planner'].read_text()[-3000:])
    assert _at(cell, GOAL)


def test_frames_of_the_past_of_the_future_or_unstamped_are_refused_and_counted(cell):
    cell.live = True
    assert spin_until(cell.node, lambda: cell.skeletons()['tracking'] == 'ok', 10.0)
    # a person stands far from the arm; only the good frames may bring them in
    cell.person = standing_person([2.5, 2.5, -0.75], [0.0, 0.0])
    assert spin_until(cell.node, lambda: cell.skeletons()['bodies'] == 1, 10.0)
    cell.live = False
    cell.person = None
    diag0 = len(cell.diagnostics)
    before = dict(cell.skeletons()['rejected_by'])
    now = cell.node.get_clock().now().nanoseconds
    for stamp_ns, code in ((now - 100 * 10**9, 'too_old'), (now + 100 * 10**9, 'future_stamp'),
                           (0, 'zero_stamp')):
        msg = cell.frame(stamp_ns)

        def counted(msg=msg, code=code):    # best effort: send again if it was lost
            cell.skel_pub.publish(msg)
            return spin_until(cell.node, lambda: cell.skeletons()['rejected_by'][code]
                              > before[code], 1.0)
        assert spin_until(cell.node, counted, 15.0), (code, cell.skeletons())
        assert f'({code})' in cell.skeletons()['last_reason']
    assert cell.warned(diag0, 'skeleton frame(s) refused'), cell.diagnostics[-1:]
    assert any('too_old' in text for _level, text, _v in cell.diagnostics[diag0:])
    # a refused frame is not heard: the tracker went silent, the last body was dropped
    assert spin_until(cell.node, lambda: cell.skeletons()['tracking'] == 'silent'
                      and cell.skeletons()['bodies'] == 0, 10.0), cell.skeletons()
    # a good frame (stamped now) is taken again
    accepted = cell.skeletons()['accepted']
    cell.live = True
    assert spin_until(cell.node, lambda: cell.skeletons()['accepted'] > accepted
                      and cell.skeletons()['tracking'] == 'ok', 10.0)


def test_a_silent_tracker_is_reported_and_a_new_goal_fails_tracking_lost(cell):
    cell.live = True
    assert spin_until(cell.node, lambda: cell.skeletons()['tracking'] == 'ok', 10.0)
    diag0 = len(cell.diagnostics)
    cell.live = False
    assert spin_until(cell.node, lambda: cell.skeletons()['tracking'] == 'silent', 10.0)
    assert cell.warned(diag0, 'the skeleton tracker is silent', 'skeletons.tracking',
                       'silent'), cell.diagnostics[-1:]
    q0 = cell.q.copy()
    lost = cell.stats['goals']['failed_by'].get('tracking_lost', 0)
    t0 = time.monotonic()
    gid = cell.send_goal(START)
    final = _final(cell, gid, 30.0)
    waited = time.monotonic() - t0
    assert final['state'] == 'failed' and final['failure'] == 'tracking_lost', final
    assert 'tracker is silent' in final['reason'] and 'tracking_wait' in final['reason']
    assert waited >= TRACKING_WAIT - 0.1, waited
    assert final['executed'] is False and np.max(np.abs(cell.q - q0)) < 1e-6
    assert spin_until(cell.node, lambda: cell.stats['goals']['failed_by'].get(
        'tracking_lost', 0) == lost + 1, 10.0)
    assert cell.warned(diag0, 'tracking_lost'), cell.diagnostics[-1:]


def test_a_goal_that_waits_for_the_tracker_goes_ahead_when_frames_come_again(cell):
    # heard, then silent (also when this test runs alone: 'never' is not silent)
    cell.live = True
    assert spin_until(cell.node, lambda: cell.skeletons()['tracking'] == 'ok', 10.0)
    cell.live = False
    assert spin_until(cell.node, lambda: cell.skeletons()['tracking'] == 'silent', 10.0)
    silences = cell.skeletons()['silences']
    # a real motion (a goal at the arm's own position would be a hold)
    target = START if np.max(np.abs(cell.q - START)) > 0.1 else GOAL
    gid = cell.send_goal(target)            # accepted: the goal waits for frames
    cell.live = True
    final = _final(cell, gid)
    assert final['state'] == 'succeeded', (final, cell.logs['stomp_planner'].read_text()[-3000:])
    assert _at(cell, target)
    assert spin_until(cell.node, lambda: cell.skeletons()['silences'] > silences, 10.0)
