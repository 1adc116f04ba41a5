"""/diagnostics over DDS: every node's DiagnosticStatus, WARN/ERROR with the reason, recovery.

Real node processes publish ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics``; the test
node subscribes like ``diagnostic_aggregator`` does and drives nodes into WARN and ERROR
conditions through their inputs (a silent publisher, messages sent before the node existed, a
planner without a cost map receiving goals), then removes the cause.
"""

import json
import os

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.serialization import serialize_message
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from hacoll_ros.core.maps.scene import PACKAGE_ROOT
from hacoll_ros.ros.conversions import skeletons_to_cloud
from hacoll_ros.ros.qos import COMMAND_QOS, DIAGNOSTICS_QOS, GOAL_QOS, LATCHED_QOS, SENSOR_QOS
from hacoll_ros.ros.trajectory_conversions import joint_state_msg
from support.burst import publish_burst
from support.markers import marker_array
from support.ros import ros_node_fixture, spin_until, start_node, stop_process, write_params
from support.scenes import write_scene
from support.skeletons import plausible_skeleton

OK, WARN, ERROR = (int.from_bytes(v, 'little') for v in
                   (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR))
UR_JOINTS = [f'arm_{j}' for j in ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint',
                                  'wrist_1_joint', 'wrist_2_joint', 'wrist_3_joint')]
START = [-0.2, -1.2, 1.5, -1.87, -1.5708, 0.0]
GOAL = [1.9, -1.2, 1.5, -1.87, -1.5708, 0.0]

RELIABLE = ReliabilityPolicy.RELIABLE

ros_node = ros_node_fixture('test_diagnostics')


def _level(status) -> int:
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


class Diagnostics:
    """Every DiagnosticStatus seen on /diagnostics, in arrival order."""

    def __init__(self, node):
        self.node = node
        self.seen = []      # (name, level, message, hardware_id, values)
        self._sub = node.create_subscription(DiagnosticArray, '/diagnostics', self._on,
                                             DIAGNOSTICS_QOS)

    def _on(self, msg):
        for s in msg.status:
            self.seen.append((s.name, _level(s), s.message, s.hardware_id,
                              {kv.key: kv.value for kv in s.values}))

    def of(self, name):
        return [s for s in self.seen if s[0] == name]

    def wait(self, name, predicate, timeout=30.0, after=0):
        """Spin until a status of ``name`` (arrived after index ``after``) matches."""
        def found():
            return any(s[0] == name and predicate(s) for s in self.seen[after:])
        assert spin_until(self.node, found, timeout), (name, self.of(name)[-5:])
        return next(s for s in self.seen[after:] if s[0] == name and predicate(s))


def _scene(tmp_path):
    return write_scene(tmp_path / 'scene.yaml', origin=[-0.6, -0.6, -0.2], upper=[1.0, 1.4, 1.0],
                       resolution=0.1, robot={'model': 'ur5e', 'tf_prefix': 'arm_'},
                       camera={'frame': 'cam', 'xyz': [0.0, 0.0, 0.0], 'rpy': [0.0, 0.0, 0.0]})


def _stop_all(procs):
    for proc in procs:
        stop_process(proc)


def test_every_node_publishes_its_status_with_counters(tmp_path, ros_node):
    diag = Diagnostics(ros_node)
    scene = str(_scene(tmp_path))
    bag = PACKAGE_ROOT / 'bags' / 'short' / 'trial_00'
    per_node = {
        'skeleton_ingest': {'scene_file': scene},
        'occupancy_mapper': {'scene_file': scene},
        'costmap_publisher': {'scene_file': scene},
        'stomp_planner': {'scene_file': scene},
        'session_recorder': {'output_dir': str(tmp_path / 'sessions')},
        # replayed beside the pipeline (its camera is not this scene's), looping so it stays up
        'bag_player': {'bag': str(bag), 'loop': True, 'wait_for_subscribers': 0,
                       'remap': ['/body_tracking_data:=/diag_replay']},
    }
    procs = []
    try:
        for name, params in per_node.items():
            params = {**params, 'diagnostics_period': 0.3}
            procs.append(start_node(name, params_file=write_params(tmp_path, name, params),
                                    log_path=tmp_path / f'{name}.log'))
        expect = {'skeleton_ingest': ('skeleton ingest', 'messages'),
                  'occupancy_mapper': ('occupancy map', 'frames'),
                  'costmap_publisher': ('cost map', 'builds'),
                  'stomp_planner': ('planner', 'costmaps.accepted'),
                  'session_recorder': ('recorder', 'messages'),
                  'bag_player': ('player', 'published')}
        for node, (what, key) in expect.items():
            name = f'/{node}: {what}'
            status = diag.wait(name, lambda s: s[1] == OK, 90.0)
            _name, _level_, message, hardware_id, values = status
            assert hardware_id == ''
            assert key in values, (node, sorted(values))
            assert float(values[key]) >= 0
            assert message and message != 'ok'
        # the planner names what it received; the mapper counts stay consistent with ~/stats
        planner = diag.of('/stomp_planner: planner')[-1]
        assert int(planner[4]['costmaps.accepted']) >= 1
        assert planner[4]['mode'] == 'occ_sdf'
        assert int(diag.of('/bag_player: player')[-1][4]['published']) > 0
    finally:
        _stop_all(procs)


def test_planner_without_cost_map_warns_then_errors_on_goals_then_recovers(tmp_path, ros_node):
    diag = Diagnostics(ros_node)
    scene = str(_scene(tmp_path))
    name = '/stomp_planner: planner'
    js = ros_node.create_publisher(JointState, '/joint_states', 10)
    goals = ros_node.create_publisher(JointState, '/stomp_planner/goal_joints', GOAL_QOS)
    timer = ros_node.create_timer(0.05, lambda: js.publish(joint_state_msg(np.array(START),
                                                                           UR_JOINTS)))
    planner = start_node('stomp_planner', params_file=write_params(
        tmp_path, 'stomp_planner', {'scene_file': scene, 'diagnostics_period': 0.3}),
        log_path=tmp_path / 'planner.log')
    costmap = None
    try:
        warn = diag.wait(name, lambda s: s[1] == WARN, 90.0)
        assert 'no cost map yet on /human/costmap' in warn[2], warn
        assert int(warn[4]['costmaps.accepted']) == 0
        assert spin_until(ros_node, lambda: goals.get_subscription_count() > 0, 30.0)
        mark = len(diag.seen)
        goals.publish(joint_state_msg(np.array(GOAL), UR_JOINTS))
        error = diag.wait(name, lambda s: s[1] == ERROR, 30.0, after=mark)
        assert 'goals fail: no cost map yet' in error[2], error
        assert int(error[4]['goals.failed_by.no_cost_map']) == 1
        # no new failing goal: back to WARN (still no map), not stuck at ERROR
        diag.wait(name, lambda s: s[1] == WARN, 30.0, after=len(diag.seen))
        costmap = start_node('costmap_publisher', params_file=write_params(
            tmp_path, 'costmap_publisher', {'scene_file': scene}),
            log_path=tmp_path / 'costmap.log')
        ok = diag.wait(name, lambda s: s[1] == OK, 90.0, after=len(diag.seen))
        assert int(ok[4]['costmaps.accepted']) >= 1
    finally:
        _stop_all([p for p in (planner, costmap) if p is not None])
        ros_node.destroy_timer(timer)
        ros_node.destroy_publisher(js)
        ros_node.destroy_publisher(goals)


def test_ingest_warns_on_messages_lost_before_the_first_then_ok(tmp_path, ros_node):
    diag = Diagnostics(ros_node)
    scene = _scene(tmp_path)
    name = '/diag_ingest: skeleton ingest'
    topic = 'diag_markers'
    world = plausible_skeleton(np.random.default_rng(3), [0.2, 0.4, 0.4])
    msg = marker_array({1: world}, 'cam', 5)      # camera at the origin: cam == world
    pub = ros_node.create_publisher(MarkerArray, topic, COMMAND_QOS)
    for _ in range(6):
        pub.publish(msg)                          # before the node exists: never delivered
    params = write_params(tmp_path, 'diag_ingest', {
        'scene_file': str(scene), 'marker_topic': topic, 'output_topic': '/diag/skeleton',
        'diagnostics_period': 0.3})
    proc = start_node('skeleton_ingest', '-r', '__node:=diag_ingest', params_file=params,
                      log_path=tmp_path / 'ingest.log')
    try:
        first = diag.wait(name, lambda s: True, 60.0)
        assert first[1] == OK, first
        assert spin_until(ros_node, lambda: pub.get_subscription_count() > 0, 30.0)
        mark = len(diag.seen)
        for _ in range(60):
            pub.publish(msg)
            if spin_until(ros_node, lambda: any(s[0] == name and s[4].get('messages') != '0'
                                                for s in diag.seen[mark:]), 0.3):
                break
        warn = diag.wait(name, lambda s: s[1] == WARN, 30.0, after=mark)
        assert 'published before the first one received' in warn[2], warn
        assert int(warn[4]['lost_before_first']) >= 6
        ok = diag.wait(name, lambda s: s[1] == OK, 30.0, after=diag.seen.index(warn) + 1)
        assert int(ok[4]['lost_before_first']) == int(warn[4]['lost_before_first'])
        assert int(ok[4]['accepted']) >= 1
    finally:
        stop_process(proc)
        ros_node.destroy_publisher(pub)


def test_mapper_warns_when_a_matched_input_goes_silent_then_recovers(tmp_path, ros_node):
    diag = Diagnostics(ros_node)
    scene = _scene(tmp_path)
    name = '/diag_mapper: occupancy map'
    params = write_params(tmp_path, 'diag_mapper', {
        'scene_file': str(scene), 'input_topic': '/diag/skeleton_in',
        'output_topic': '/diag/occupancy', 'diagnostics_period': 0.3,
        'diagnostics_stale_after': 1.5})
    proc = start_node('occupancy_mapper', '-r', '__node:=diag_mapper', params_file=params,
                      log_path=tmp_path / 'mapper.log')
    pub = timer = None
    try:
        first = diag.wait(name, lambda s: True, 60.0)
        assert first[1] == OK, first              # nobody publishes: nothing is expected
        pub = ros_node.create_publisher(PointCloud2, '/diag/skeleton_in', SENSOR_QOS)
        warn = diag.wait(name, lambda s: s[1] == WARN, 30.0)
        assert 'no skeleton message for' in warn[2] and '1 publisher(s)' in warn[2], warn
        assert 'the output is stale' in warn[2]
        world = plausible_skeleton(np.random.default_rng(5), [0.2, 0.4, 0.4])
        cloud = skeletons_to_cloud([(1, world)], 'world', 1_000_000_000)
        timer = ros_node.create_timer(0.1, lambda: pub.publish(cloud))
        ok = diag.wait(name, lambda s: s[1] == OK and int(s[4]['frames']) >= 1, 30.0,
                       after=diag.seen.index(warn) + 1)
        assert int(ok[4]['input_publishers']) == 1 and float(ok[4]['input_idle_s']) < 1.5
        after_warn = diag.of(name)[diag.of(name).index(warn):]
        assert all('rejected' not in s[2] for s in after_warn), after_warn
    finally:
        stop_process(proc)
        if timer is not None:
            ros_node.destroy_timer(timer)
        if pub is not None:
            ros_node.destroy_publisher(pub)


def test_player_reports_its_final_state_before_exiting(tmp_path, ros_node):
    diag = Diagnostics(ros_node)
    bag = PACKAGE_ROOT / 'bags' / 'short' / 'trial_00'
    params = write_params(tmp_path, 'diag_player', {
        'bag': str(bag), 'rate': 20.0, 'wait_for_subscribers': 1, 'wait_timeout': 30.0,
        'delay': 0.5, 'remap': ['/body_tracking_data:=/diag_final_replay'],
        'diagnostics_period': 0.3})
    received = []
    sub = ros_node.create_subscription(MarkerArray, '/diag_final_replay', received.append,
                                       QoSProfile(depth=1000, reliability=RELIABLE))
    proc = start_node('bag_player', '-r', '__node:=diag_player', params_file=params,
                      log_path=tmp_path / 'player.log')
    try:
        name = '/diag_player: player'
        done = diag.wait(name, lambda s: s[4].get('state') == 'done', 60.0)
        assert proc.wait(30) == 0
        assert int(done[4]['published']) == 256          # bags/index.yaml: trial_00
        assert done[1] == OK, done
        assert done[2].startswith('done: 256 messages published from')
        # acknowledged = in the test's reader cache; the callbacks run as the node spins
        assert int(done[4]['acked']) == 256
        assert spin_until(ros_node, lambda: len(received) == 256, 20.0), len(received)
    finally:
        stop_process(proc)
        ros_node.destroy_subscription(sub)


def test_recorder_write_errors_are_error_then_warn(tmp_path, ros_node, monkeypatch):
    """A recorder whose bag can no longer be written: counted, logged, ERROR, then WARN.

    The recorder runs in this process so that its real BagWriter can be closed under it (the
    write of the next message then fails as on a lost disk); messages come over DDS.
    """
    from hacoll_ros.nodes.session_recorder import SessionRecorderNode
    monkeypatch.chdir(tmp_path)                       # output_dir 'sessions' -> tmp_path
    diag = Diagnostics(ros_node)
    # a name of its own: rclpy keeps a destroyed lifecycle node's services advertised, and a
    # default-named one answered later tests' (and bringup's) /session_recorder/change_state
    recorder = SessionRecorderNode(f'test_diagnostics_recorder_{os.getpid()}')
    js = ros_node.create_publisher(JointState, '/joint_states', 10)
    name = f'{recorder.get_fully_qualified_name()}: recorder'

    def spin_both(predicate, timeout):
        import time
        import rclpy
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not predicate():
            rclpy.spin_once(recorder, timeout_sec=0.02)
            rclpy.spin_once(ros_node, timeout_sec=0.02)
        return predicate()

    def publish_until(predicate, timeout=30.0):
        import time
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not predicate():
            js.publish(joint_state_msg(np.array(START), UR_JOINTS))
            spin_both(lambda: False, 0.1)
        return predicate()

    try:
        assert publish_until(lambda: recorder.counts.get('/joint_states', 0) > 0), \
            recorder.status()
        assert spin_both(lambda: any(s[0] == name and s[1] == OK for s in diag.seen), 30.0), \
            diag.of(name)
        recorder.writer.close()                       # the bag cannot take another message
        mark = len(diag.seen)
        assert publish_until(lambda: recorder.write_errors > 0)
        assert spin_both(lambda: any(s[0] == name and s[1] == ERROR for s in diag.seen[mark:]),
                         30.0), diag.of(name)[-3:]
        error = next(s for s in diag.seen[mark:] if s[0] == name and s[1] == ERROR)
        assert 'could not be written to the bag' in error[2], error
        assert int(error[4]['write_errors']) >= 1
        assert 'bag writer is closed' in error[4]['last_write_error']
        assert recorder.status()['write_errors'] == recorder.write_errors
        # no more messages: the loss stays visible as WARN, not OK
        stopped = recorder.write_errors
        after = len(diag.seen)
        assert spin_both(lambda: any(s[0] == name and s[1] == WARN
                                     and 'could not be written earlier' in s[2]
                                     for s in diag.seen[after:]), 30.0), diag.of(name)[-3:]
        assert recorder.write_errors >= stopped
    finally:
        ros_node.destroy_publisher(js)
        recorder.state = 'stopped'                    # its writer is already closed
        recorder.destroy_node()


def test_ingest_warns_while_a_flood_overruns_its_queue_then_ok(tmp_path, ros_node):
    """A depth-1 input queue flooded by a reliable publisher: sequence gaps, WARN, then OK."""
    diag = Diagnostics(ros_node)
    name = '/diag_flood: skeleton ingest'
    params = write_params(tmp_path, 'diag_flood', {
        'scene_file': str(_scene(tmp_path)), 'marker_topic': 'diag_flood_in',
        'output_topic': '/diag/flood_skeleton', 'queue_depth': 1, 'stats_period': 0.05,
        'max_joint_speed': 0.0, 'diagnostics_period': 0.3})
    proc = start_node('skeleton_ingest', '-r', '__node:=diag_flood', params_file=params,
                      log_path=tmp_path / 'flood.log')
    pub = ros_node.create_publisher(MarkerArray, 'diag_flood_in', COMMAND_QOS)
    stats = {}
    sub = ros_node.create_subscription(String, '/diag_flood/stats',
                                       lambda m: stats.update(json.loads(m.data)), LATCHED_QOS)
    rng = np.random.default_rng(8)
    frames = [serialize_message(marker_array(
        {1: plausible_skeleton(rng, [0.2, 0.4, 0.4])}, 'cam', 1000 + k)) for k in range(20)]
    try:
        assert spin_until(ros_node, lambda: bool(stats) and pub.get_subscription_count() > 0,
                          30.0)
        mark = len(diag.seen)
        burst = publish_burst(ros_node, pub, frames, stats, 600, None)
        lost = stats['lost'] - burst.base['lost']
        assert lost > 0, stats                  # a depth-1 queue cannot hold a flood
        warn = diag.wait(name, lambda s: s[1] == WARN
                         and 'lost on the input (publication sequence gaps)' in s[2],
                         30.0, after=mark)
        assert int(warn[4]['lost']) > 0
        ok = diag.wait(name, lambda s: s[1] == OK, 30.0, after=diag.seen.index(warn) + 1)
        assert int(ok[4]['lost']) == stats['lost']
    finally:
        stop_process(proc)
        ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(pub)
