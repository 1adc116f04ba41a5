"""Managed (lifecycle) nodes over DDS: autostart false, ChangeState, deactivate, bringup."""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
import numpy as np
import pytest
from nav_msgs.srv import GetPlan
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import get_typestore, Stores
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
import yaml

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.nodes.bringup import _namespace, BringupConfig, node_command
from hacoll_ros.ros.conversions import occupancy_to_cloud
from hacoll_ros.ros.costmap_msg import costmap_to_grid_cloud
from hacoll_ros.ros.qos import COMMAND_QOS, DIAGNOSTICS_QOS, GOAL_QOS, LATCHED_QOS
from hacoll_ros.ros.trajectory_conversions import joint_state_msg
from support.ros import (final_goal_status, new_goal_id, ros_node_fixture, set_parameters,
                         spin_until, start_node, stop_process, write_params)
from support.scenes import write_scene, write_table_cell

START = np.array([-0.2, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.9, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL2 = np.array([0.9, -1.6, 1.6, -1.6, -1.5708, 0.3])
TS = get_typestore(Stores.ROS2_JAZZY)

ros_node = ros_node_fixture('test_lifecycle_probe')


def _scene(tmp_path):
    return write_table_cell(tmp_path / 'scene.yaml')


_CLIENTS: dict = {}


def _call(node, srv_type, service: str, request, timeout: float = 60.0):
    """
    Call ``service`` through one client per service, kept for the module.

    ``wait_for_service`` only says that the request path matched; a response sent before the
    client's response reader matched is lost (seen under load), so a new client waits 0.5 s
    more before its first call.
    """
    cli = _CLIENTS.get((id(node), service))
    if cli is None:
        cli = node.create_client(srv_type, service)
        assert cli.wait_for_service(timeout_sec=40.0), f'{service} not available'
        spin_until(node, lambda: False, 0.5)
        _CLIENTS[(id(node), service)] = cli
    future = cli.call_async(request)
    assert spin_until(node, future.done, timeout), f'{service} did not answer'
    return future.result()


def get_state(node, name: str) -> str:
    return _call(node, GetState, f'/{name}/get_state', GetState.Request()).current_state.label


def change_state(node, name: str, transition: int) -> bool:
    req = ChangeState.Request()
    req.transition.id = transition
    return _call(node, ChangeState, f'/{name}/change_state', req).success


def _wait_gone(node, client, timeout=15.0) -> bool:
    return spin_until(node, lambda: not client.service_is_ready(), timeout)


class Statuses:
    """Collects /<name>/status JSON."""

    def __init__(self, node, name):
        self.items = []
        self.sub = node.create_subscription(String, f'/{name}/status',
                                            lambda m: self.items.append(json.loads(m.data)),
                                            GOAL_QOS)

    def final(self, node, goal_id, timeout=60.0):
        return final_goal_status(node, self.items, goal_id, timeout)

    def next_id(self, node, before, timeout=20.0):
        return new_goal_id(node, self.items, before, timeout)

    def last_id(self):
        return max((s['goal_id'] for s in self.items), default=0)


def test_managed_planner_waits_unconfigured_then_works_and_deactivate_cancels(
        ros_node, tmp_path):
    name = 'lc_planner'
    scene_path = _scene(tmp_path)
    scene = Scene.load(scene_path)
    log = tmp_path / 'planner.log'
    proc = start_node('stomp_planner', '-r', f'__node:={name}', '-p', 'autostart:=false',
                      '-p', f'scene_file:={scene_path}',
                      '-p', 'joint_states_topic:=/lc/joint_states',
                      '-p', 'costmap_topic:=/lc/costmap_grid',
                      '-p', 'max_iterations:=1000000', '-p', 'min_iterations:=1000000',
                      '-p', 'planning_timeout:=600.0', '-p', 'joint_state_max_age:=5.0',
                      log_path=log)
    statuses = Statuses(ros_node, name)
    feedback = []
    fb_sub = ros_node.create_subscription(String, f'/{name}/feedback',
                                          lambda m: feedback.append(json.loads(m.data)),
                                          COMMAND_QOS)
    goal_pub = ros_node.create_publisher(JointState, f'/{name}/goal_joints', GOAL_QOS)
    js_pub = ros_node.create_publisher(JointState, '/lc/joint_states', 10)
    map_pub = ros_node.create_publisher(PointCloud2, '/lc/costmap_grid', LATCHED_QOS)
    names = [f'arm_{j}' for j in ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint',
                                  'wrist_1_joint', 'wrist_2_joint', 'wrist_3_joint')]
    timer = ros_node.create_timer(0.05, lambda: js_pub.publish(joint_state_msg(START, names)))
    plan_cli = ros_node.create_client(GetPlan, f'/{name}/plan')
    stats = []
    stats_sub = ros_node.create_subscription(String, f'/{name}/stats',
                                             lambda m: stats.append(json.loads(m.data)),
                                             LATCHED_QOS)

    def send(q):
        before = statuses.last_id()
        goal_pub.publish(JointState(name=names, position=[float(v) for v in q]))
        return statuses.next_id(ros_node, before)

    try:
        # unconfigured: the lifecycle services answer, the planner's do not exist
        assert get_state(ros_node, name) == 'unconfigured', log.read_text()
        assert not plan_cli.wait_for_service(timeout_sec=2.0)
        assert goal_pub.get_subscription_count() == 0

        assert change_state(ros_node, name, Transition.TRANSITION_CONFIGURE), log.read_text()
        assert get_state(ros_node, name) == 'inactive'
        assert spin_until(ros_node, lambda: goal_pub.get_subscription_count() > 0
                          and ros_node.count_publishers(f'/{name}/status') > 0, 30.0)
        # inactive: a goal is accepted, then fails 'inactive' with a reason
        gid = send(GOAL2)
        st = statuses.final(ros_node, gid)
        assert st['state'] == 'failed' and st['failure'] == 'inactive', st
        assert 'not active' in st['reason'] and 'change_state' in st['reason'], st
        states = [s['state'] for s in statuses.items if s['goal_id'] == gid]
        assert states == ['accepted', 'failed'], states
        res = _call(ros_node, GetPlan, f'/{name}/plan', GetPlan.Request())
        assert res.plan.poses == []

        assert change_state(ros_node, name, Transition.TRANSITION_ACTIVATE), log.read_text()
        assert get_state(ros_node, name) == 'active'
        # active: it plans (rrt: no cost map needed)
        assert all(r.successful for r in set_parameters(ros_node, name, {'mode': 'rrt'}))
        st = statuses.final(ros_node, send(GOAL2))
        assert st['state'] == 'succeeded' and st['method'] == 'rrt', (st, log.read_text())
        # a long STOMP goal, then deactivate: it ends canceled with the reason
        assert all(r.successful for r in set_parameters(ros_node, name, {'mode': 'occ_sdf'}))
        map_pub.publish(costmap_to_grid_cloud(CostMap(scene.grid, np.full(scene.grid.shape,
                                                                          0.9))))
        assert spin_until(ros_node, lambda: stats and stats[-1]['costmaps']['accepted'] >= 1,
                          30.0), (stats[-1:], log.read_text())
        gid = send(GOAL)
        assert spin_until(ros_node, lambda: any(f['goal_id'] == gid for f in feedback), 60.0), \
            (statuses.items, log.read_text())
        assert change_state(ros_node, name, Transition.TRANSITION_DEACTIVATE)
        st = statuses.final(ros_node, gid, timeout=5.0)    # published before the answer
        assert st['state'] == 'canceled' and 'deactivated' in st['reason'], st
        assert get_state(ros_node, name) == 'inactive'
        st = statuses.final(ros_node, send(GOAL2))
        assert st['state'] == 'failed' and st['failure'] == 'inactive', st

        # cleanup: the planner's services go away again
        assert change_state(ros_node, name, Transition.TRANSITION_CLEANUP)
        assert get_state(ros_node, name) == 'unconfigured'
        assert _wait_gone(ros_node, plan_cli), 'the ~/plan service is still there after cleanup'
        # and a second configure + activate works again
        assert change_state(ros_node, name, Transition.TRANSITION_CONFIGURE), log.read_text()
        assert change_state(ros_node, name, Transition.TRANSITION_ACTIVATE)
        assert plan_cli.wait_for_service(timeout_sec=20.0)
        assert proc.poll() is None, log.read_text()
        assert stop_process(proc) == 0, log.read_text()
        assert 'Traceback' not in log.read_text(), log.read_text()
    finally:
        ros_node.destroy_timer(timer)
        for sub in (statuses.sub, fb_sub, stats_sub):
            ros_node.destroy_subscription(sub)
        for pub in (goal_pub, js_pub, map_pub):
            ros_node.destroy_publisher(pub)
        ros_node.destroy_client(plan_cli)
        if proc.poll() is None:
            stop_process(proc, signal.SIGKILL)


def test_managed_costmap_publisher_publishes_only_when_active(ros_node, tmp_path):
    name = 'lc_costmap'
    scene_path = write_scene(tmp_path / 'scene.yaml', origin=[-0.5, -0.5, -0.5],
                             upper=[0.5, 0.5, 0.5], resolution=0.1)
    scene = Scene.load(scene_path)
    log = tmp_path / 'costmap.log'
    proc = start_node('costmap_publisher', '-r', f'__node:={name}', '-p', 'autostart:=false',
                      '-p', f'scene_file:={scene_path}', '-p', 'grid_topic:=/lc/grid',
                      '-p', 'input_topic:=/lc/occupancy', '-p', 'cloud_topic:=/lc/cloud',
                      log_path=log)
    maps = []
    sub = ros_node.create_subscription(PointCloud2, '/lc/grid', maps.append, LATCHED_QOS)
    occ_pub = ros_node.create_publisher(PointCloud2, '/lc/occupancy', LATCHED_QOS)
    try:
        assert get_state(ros_node, name) == 'unconfigured', log.read_text()
        # a transition the state does not allow is refused; the node keeps running
        assert not change_state(ros_node, name, Transition.TRANSITION_DEACTIVATE)
        assert get_state(ros_node, name) == 'unconfigured' and proc.poll() is None
        assert not spin_until(ros_node, lambda: maps, 2.0)
        assert ros_node.count_publishers('/lc/grid') == 0
        assert change_state(ros_node, name, Transition.TRANSITION_CONFIGURE), log.read_text()
        assert not spin_until(ros_node, lambda: maps, 2.0), 'published while inactive'
        assert change_state(ros_node, name, Transition.TRANSITION_ACTIVATE)
        assert spin_until(ros_node, lambda: len(maps) == 1, 20.0), log.read_text()
        assert change_state(ros_node, name, Transition.TRANSITION_DEACTIVATE)
        H = np.zeros(scene.grid.shape, dtype=np.int64)
        H[2:4, 2:4, 2:4] = 5
        assert spin_until(ros_node, lambda: occ_pub.get_subscription_count() > 0, 20.0)
        occ_pub.publish(occupancy_to_cloud(H, scene.grid))
        assert not spin_until(ros_node, lambda: len(maps) > 1, 3.0), 'published while inactive'
        assert change_state(ros_node, name, Transition.TRANSITION_ACTIVATE)
        # the H received while inactive is used on activation
        assert spin_until(ros_node, lambda: len(maps) > 1, 20.0), log.read_text()
        assert maps[-1].data != maps[0].data
        assert stop_process(proc) == 0, log.read_text()
        assert 'refused in state' in log.read_text()
    finally:
        ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(occ_pub)
        if proc.poll() is None:
            stop_process(proc, signal.SIGKILL)


def _read_bag(bag):
    with RosbagsReader(Path(bag)) as reader:
        return [(conn.topic, TS.deserialize_cdr(raw, conn.msgtype).data)
                for conn, _, raw in reader.messages()]


def test_recorder_deactivate_finalizes_the_session_and_stop_maps_onto_deactivate(
        ros_node, tmp_path):
    name = 'lc_recorder'
    out = tmp_path / 'sessions'
    topic = f'/lc/rec_{os.getpid()}'
    params = write_params(tmp_path, name, {
        'output_dir': str(out), 'discovery_period': 0.2, 'status_period': 0.2,
        'topics': [topic], 'exit_on_stop': False, 'autostart': False})
    log = tmp_path / 'recorder.log'
    proc = start_node('session_recorder', '-r', f'__node:={name}', params_file=params,
                      log_path=log)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    pub = ros_node.create_publisher(String, topic, qos)
    status = {}
    sub = ros_node.create_subscription(String, f'/{name}/status',
                                       lambda m: status.update(json.loads(m.data)), LATCHED_QOS)

    def record(values):
        assert spin_until(ros_node, lambda: status.get('state') == 'recording'
                          and topic in status.get('topics', {}), 30.0), \
            (status, log.read_text())
        for v in values:
            pub.publish(String(data=v))
        assert spin_until(ros_node, lambda: status['topics'][topic] == len(values), 30.0), \
            status

    try:
        assert get_state(ros_node, name) == 'unconfigured', log.read_text()
        assert not out.exists() or not list(out.iterdir())      # nothing recorded yet
        assert change_state(ros_node, name, Transition.TRANSITION_CONFIGURE), log.read_text()
        assert change_state(ros_node, name, Transition.TRANSITION_ACTIVATE), log.read_text()
        record(['a', 'b', 'c'])
        first = status['bag']
        assert change_state(ros_node, name, Transition.TRANSITION_DEACTIVATE), log.read_text()
        assert get_state(ros_node, name) == 'inactive'
        assert (Path(first) / 'metadata.yaml').is_file()
        assert _read_bag(first) == [(topic, 'a'), (topic, 'b'), (topic, 'c')]
        # activate again: a new session; ~/stop finalizes it through the deactivate transition
        assert change_state(ros_node, name, Transition.TRANSITION_ACTIVATE)
        status.clear()
        record(['d'])
        second = status['bag']
        assert second != first
        res = _call(ros_node, Trigger, f'/{name}/stop', Trigger.Request())
        assert res.success, res.message
        assert json.loads(res.message)['state'] == 'stopped'
        assert get_state(ros_node, name) == 'inactive'
        assert _read_bag(second) == [(topic, 'd')]
        assert proc.poll() is None                      # exit_on_stop false: still up
        assert stop_process(proc) == 0, log.read_text()
    finally:
        ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(pub)
        if proc.poll() is None:
            stop_process(proc, signal.SIGKILL)


@pytest.mark.parametrize('module', ['stomp_planner', 'costmap_publisher'])
def test_bad_scene_file_autostart_exits_1_managed_configure_fails(ros_node, tmp_path, module):
    missing = tmp_path / 'missing_scene.yaml'
    proc = subprocess.run([sys.executable, '-m', f'hacoll_ros.nodes.{module}', '--ros-args',
                           '-p', f'scene_file:={missing}'], env=dict(os.environ),
                          capture_output=True, text=True, timeout=90)
    assert proc.returncode == 1, proc.stderr
    errors = [line for line in (proc.stdout + proc.stderr).splitlines() if 'ERROR' in line]
    assert len(errors) == 1 and 'cannot start' in errors[0] and str(missing) in errors[0], \
        proc.stderr

    name = f'lc_bad_{module}'
    log = tmp_path / 'bad.log'
    node = start_node(module, '-r', f'__node:={name}', '-p', 'autostart:=false',
                      '-p', f'scene_file:={missing}', log_path=log)
    try:
        assert not change_state(ros_node, name, Transition.TRANSITION_CONFIGURE)
        assert get_state(ros_node, name) == 'unconfigured'
        assert node.poll() is None, log.read_text()
        assert stop_process(node) == 0
        text = log.read_text()
        assert 'configure failed' in text and str(missing) in text, text
    finally:
        if node.poll() is None:
            stop_process(node, signal.SIGKILL)


def _read_json(path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def test_bringup_drives_the_transitions_and_reports_a_node_that_fails_to_configure(
        ros_node, tmp_path):
    status_file = tmp_path / 'status.json'
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text(yaml.safe_dump({'nodes': ['costmap_publisher', 'stomp_planner'],
                                   'status_file': str(status_file)}))
    missing = tmp_path / 'missing_scene.yaml'
    bad = write_params(tmp_path, 'stomp_planner', {'scene_file': str(missing)})
    log = tmp_path / 'bringup.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen([sys.executable, '-m', 'hacoll_ros.nodes.bringup', '--config',
                                 str(cfg), '--params-file', str(bad)], env=dict(os.environ),
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    maps = []
    sub = ros_node.create_subscription(PointCloud2, '/human/costmap_grid', maps.append,
                                       LATCHED_QOS)
    try:
        deadline = time.monotonic() + 120
        st = None
        while time.monotonic() < deadline and proc.poll() is None:
            st = _read_json(status_file)
            if st and st['configure_failed'] and \
                    st['nodes']['costmap_publisher']['lifecycle'] == 'active':
                break
            time.sleep(0.2)
        assert st and st['configure_failed'] == ['stomp_planner'], (st, log.read_text())
        planner = st['nodes']['stomp_planner']
        assert planner['state'] == 'configure_failed' and planner['pid'] is None, planner
        assert str(missing) in planner['reason'], planner
        good = st['nodes']['costmap_publisher']
        assert good['state'] == 'running' and good['lifecycle'] == 'active', good
        assert get_state(ros_node, 'costmap_publisher') == 'active'
        assert spin_until(ros_node, lambda: maps, 20.0), 'the configured node does not publish'
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 1, log.read_text()              # a node failed to configure
    finally:
        ros_node.destroy_subscription(sub)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    assert 'stomp_planner failed to configure' in text, text
    assert 'deactivating costmap_publisher' in text, text
    st = _read_json(status_file)
    assert st['nodes']['costmap_publisher']['state'] == 'exited', st


def test_bringup_deactivates_the_recorder_on_shutdown_and_the_bag_is_finalized(
        ros_node, tmp_path):
    out = tmp_path / 'sessions'
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text(yaml.safe_dump({'nodes': ['session_recorder']}))
    topic = f'/lc/bringup_rec_{os.getpid()}'
    params = write_params(tmp_path, 'session_recorder', {
        'output_dir': str(out), 'discovery_period': 0.2, 'status_period': 0.2,
        'topics': [topic]})
    log = tmp_path / 'bringup.log'
    with open(log, 'wb') as fh:
        proc = subprocess.Popen([sys.executable, '-m', 'hacoll_ros.nodes.bringup', '--config',
                                 str(cfg), '--params-file', str(params)], env=dict(os.environ),
                                stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    pub = ros_node.create_publisher(String, topic, QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE))
    status = {}
    sub = ros_node.create_subscription(String, '/session_recorder/status',
                                       lambda m: status.update(json.loads(m.data)), LATCHED_QOS)
    try:
        assert spin_until(ros_node, lambda: status.get('state') == 'recording'
                          and status.get('lifecycle') == 'active'
                          and topic in status.get('topics', {}), 90.0), \
            (status, log.read_text())
        for v in ('x', 'y'):
            pub.publish(String(data=v))
        assert spin_until(ros_node, lambda: status['topics'][topic] == 2, 30.0), status
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0, log.read_text()
    finally:
        ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(pub)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    (bag,) = list(out.iterdir())
    assert (bag / 'metadata.yaml').is_file()
    assert _read_bag(bag) == [(topic, 'x'), (topic, 'y')]
    assert 'deactivating session_recorder' in log.read_text()


def test_bringup_starts_only_the_managed_nodes_with_autostart_false(tmp_path):
    cfg = BringupConfig(nodes=('occupancy_mapper', 'stomp_planner', 'session_recorder'))
    assert 'autostart:=false' not in node_command('occupancy_mapper', cfg)
    for name in ('stomp_planner', 'session_recorder'):
        cmd = node_command(name, cfg, ('-r', '__ns:=/cell_a'))
        assert cmd[cmd.index('autostart:=false') - 1] == '-p'
        assert cmd.index('autostart:=false') < cmd.index('__ns:=/cell_a')    # user args last
    unmanaged = BringupConfig(nodes=('stomp_planner',), manage_lifecycle=False)
    assert 'autostart:=false' not in node_command('stomp_planner', unmanaged)
    assert _namespace(['-r', '__ns:=cell_a']) == '/cell_a' and _namespace([]) == ''
    with pytest.raises(ConfigError, match='lifecycle_timeout'):
        BringupConfig(nodes=('stomp_planner',), lifecycle_timeout=0.0)
    path = tmp_path / 'bringup.yaml'
    path.write_text(yaml.safe_dump({'nodes': ['stomp_planner'], 'manage_lifecycle': False,
                                    'lifecycle_timeout': 5}))
    loaded = BringupConfig.load(path)
    assert loaded.manage_lifecycle is False and loaded.lifecycle_timeout == 5.0
    assert BringupConfig.load(None).manage_lifecycle is True    # the bundled config


class _Diagnostics:
    """Every DiagnosticStatus seen on /diagnostics: (name, level, message, values)."""

    def __init__(self, node):
        self.seen = []
        self.sub = node.create_subscription(DiagnosticArray, '/diagnostics', self._on,
                                            DIAGNOSTICS_QOS)

    def _on(self, msg):
        for s in msg.status:
            level = s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)
            self.seen.append((s.name, level, s.message, {kv.key: kv.value for kv in s.values}))

    def wait(self, node, name, state, after=0, timeout=60.0):
        def found():
            return any(s[0] == name and s[3].get('lifecycle_state') == state
                       for s in self.seen[after:])
        assert spin_until(node, found, timeout), (name, state, [s for s in self.seen
                                                                if s[0] == name][-3:])
        return next(s for s in self.seen[after:]
                    if s[0] == name and s[3].get('lifecycle_state') == state)


def test_managed_nodes_report_on_diagnostics_in_every_lifecycle_state(ros_node, tmp_path):
    """/diagnostics is made at construction: it reports unconfigured, active, after cleanup."""
    scene = _scene(tmp_path)
    nodes = {
        'lcd_costmap': ('costmap_publisher', 'cost map',
                        ['-p', f'scene_file:={scene}', '-r', 'human/occupancy:=/lcd/occupancy',
                         '-r', 'human/costmap_grid:=/lcd/costmap_grid',
                         '-r', 'human/costmap_cloud:=/lcd/costmap_cloud']),
        'lcd_planner': ('stomp_planner', 'planner',
                        ['-p', f'scene_file:={scene}', '-p', 'mode:=rrt',
                         '-r', 'human/costmap_grid:=/lcd/costmap_grid',
                         '-r', 'joint_states:=/lcd/joint_states']),
        'lcd_recorder': ('session_recorder', 'recorder',
                         ['-p', f'output_dir:={tmp_path / "sessions"}',
                          '-p', 'topics:=[/lcd/nothing]']),
    }
    diag = _Diagnostics(ros_node)
    procs = [start_node(module, '-r', f'__node:={name}', '-p', 'autostart:=false',
                        '-p', 'diagnostics_period:=0.3', *args,
                        log_path=tmp_path / f'{name}.log')
             for name, (module, _what, args) in nodes.items()]
    try:
        for name, (_module, what, _args) in nodes.items():
            status = f'/{name}: {what}'
            # unconfigured: the status is there, says so, and its counters are readable
            _n, level, message, values = diag.wait(ros_node, status, 'unconfigured')
            assert 'health rule failed' not in message, message
            if name == 'lcd_planner':      # H's rule: no robot model is WARN, whatever the state
                assert level == 1 and 'no robot model yet' in message, message
                assert values['robot'] == '' and values['goals.received'] == '0'
            else:
                assert level == 0 and message.startswith('unconfigured (lifecycle): '), message
            if name == 'lcd_costmap':
                assert values['builds'] == '0', values
            if name == 'lcd_recorder':
                assert values['state'] == 'idle' and values['bag'] == '', values
            mark = len(diag.seen)
            assert change_state(ros_node, name, Transition.TRANSITION_CONFIGURE)
            assert change_state(ros_node, name, Transition.TRANSITION_ACTIVATE)
            _n, level, message, values = diag.wait(ros_node, status, 'active', after=mark)
            assert level == 0, message
            assert not message.startswith('active'), message     # the node's own OK message
            if name == 'lcd_costmap':
                assert int(values['builds']) >= 1 and values['mode'] == 'occ_sdf', values
            if name == 'lcd_planner':
                assert message.startswith('ready (rrt)') and values['robot'] == 'ur5e', values
                assert values['costmap_topic'] == '/lcd/costmap_grid', values
            if name == 'lcd_recorder':
                assert values['state'] == 'recording' and values['bag'], values
            mark = len(diag.seen)
            assert change_state(ros_node, name, Transition.TRANSITION_DEACTIVATE)
            assert change_state(ros_node, name, Transition.TRANSITION_CLEANUP)
            # after cleanup the entities made in configure are gone, /diagnostics is not
            _n, level, message, values = diag.wait(ros_node, status, 'unconfigured',
                                                   after=mark)
            assert 'health rule failed' not in message, message
            if name == 'lcd_costmap':
                assert level == 0 and message.startswith('unconfigured (lifecycle): ')
                assert int(values['builds']) >= 1, values     # counters kept over cleanup
            if name == 'lcd_planner':
                assert level == 1 and 'no robot model yet' in message, message
            if name == 'lcd_recorder':
                assert values['state'] == 'stopped', values
    finally:
        for proc in procs:
            stop_process(proc)
        ros_node.destroy_subscription(diag.sub)
