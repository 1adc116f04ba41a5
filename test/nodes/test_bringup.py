"""bringup starts the configured nodes as processes and stops them all on SIGINT/SIGTERM."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from std_srvs.srv import Trigger
import yaml

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.nodes.bringup import BringupConfig, node_command
from support.ros import ros_node_fixture


def _children(pid: int) -> list[int]:
    out = subprocess.run(['pgrep', '-P', str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


ros_node = ros_node_fixture('test_bringup_probe', scope='function')


def _gone(pid: int) -> bool:
    """Tell whether process ``pid`` has exited (gone, or a zombie not yet reaped)."""
    return not os.path.exists(f'/proc/{pid}') or \
        open(f'/proc/{pid}/stat').read().split()[2] == 'Z'


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_bringup_starts_nodes_and_stops_them(tmp_path, ros_node, sig):
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text(yaml.safe_dump({'nodes': ['skeleton_ingest', 'occupancy_mapper']}))
    proc = subprocess.Popen([sys.executable, '-m', 'hacoll_ros.nodes.bringup', '--config',
                             str(cfg)], env=dict(os.environ), start_new_session=True)
    try:
        cli = ros_node.create_client(Trigger, '/occupancy_mapper/reset')
        deadline = time.monotonic() + 30
        while not cli.service_is_ready() and time.monotonic() < deadline:
            rclpy.spin_once(ros_node, timeout_sec=0.1)
        assert cli.service_is_ready(), 'occupancy_mapper never came up under bringup'
        names = set()
        while time.monotonic() < deadline and not {'skeleton_ingest',
                                                   'occupancy_mapper'} <= names:
            rclpy.spin_once(ros_node, timeout_sec=0.1)
            names = set(ros_node.get_node_names())
        assert {'skeleton_ingest', 'occupancy_mapper'} <= names
        kids = _children(proc.pid)
        assert len(kids) == 2
        proc.send_signal(sig)
        assert proc.wait(30) == 0
        time.sleep(0.2)
        for pid in kids:
            assert _gone(pid)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def test_bringup_reports_a_failing_node(tmp_path):
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text(yaml.safe_dump({'nodes': ['occupancy_mapper']}))
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump({'occupancy_mapper': {'ros__parameters': {
        'initial_map': str(tmp_path / 'missing.npz')}}}))
    proc = subprocess.run([sys.executable, '-m', 'hacoll_ros.nodes.bringup', '--config',
                           str(cfg), '--params-file', str(bad)], env=dict(os.environ),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert 'occupancy_mapper' in proc.stderr


def _read_status(path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def test_a_node_that_keeps_failing_is_respawned_with_backoff_then_left_down(tmp_path):
    """occupancy_mapper fails at every start; skeleton_ingest keeps running beside it."""
    status_file = tmp_path / 'status.json'
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text(yaml.safe_dump({
        'nodes': ['skeleton_ingest', 'occupancy_mapper'], 'respawn': True,
        'respawn_delay': 0.5, 'respawn_factor': 2.0, 'respawn_max_delay': 1.5,
        'max_restarts': 3, 'respawn_window': 600.0, 'status_file': str(status_file)}))
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump({'occupancy_mapper': {'ros__parameters': {
        'initial_map': str(tmp_path / 'missing.npz')}}}))
    log = tmp_path / 'bringup.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen([sys.executable, '-m', 'hacoll_ros.nodes.bringup', '--config',
                                 str(cfg), '--params-file', str(bad)], env=dict(os.environ),
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        st = None
        while time.monotonic() < deadline and proc.poll() is None:
            st = _read_status(status_file)
            if st and st['given_up']:
                break
            time.sleep(0.2)
        assert st and st['given_up'] == ['occupancy_mapper'], (st, log.read_text())
        mapper = st['nodes']['occupancy_mapper']
        assert mapper['state'] == 'given_up' and mapper['starts'] == 4, mapper
        assert mapper['delays'] == [0.5, 1.0, 1.5], mapper      # doubled, capped at 1.5 s
        assert mapper['last_exit_code'] == 1
        healthy = st['nodes']['skeleton_ingest']
        assert healthy['state'] == 'running' and healthy['starts'] == 1, healthy
        time.sleep(2.0)                                         # still down, still running
        assert proc.poll() is None, log.read_text()
        st = _read_status(status_file)
        assert st['nodes']['occupancy_mapper']['starts'] == 4
        assert st['nodes']['skeleton_ingest']['pid'] == healthy['pid']
        assert os.path.exists(f'/proc/{healthy["pid"]}')
        assert _children(proc.pid) == [healthy['pid']]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 1                               # a node was left down
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    assert 'occupancy_mapper keeps failing: 3 restarts' in text and 'left down' in text, text
    starts = [line for line in text.splitlines() if 'starting occupancy_mapper' in line]
    assert len(starts) == 4, text


def test_restart_delay_grows_and_is_capped():
    cfg = BringupConfig(nodes=('skeleton_ingest',), respawn=True, respawn_delay=0.2,
                        respawn_factor=3.0, respawn_max_delay=2.0)
    assert [cfg.restart_delay(k) for k in range(4)] == pytest.approx([0.2, 0.6, 1.8, 2.0])
    with pytest.raises(ConfigError, match='respawn_factor'):
        BringupConfig(nodes=('skeleton_ingest',), respawn_factor=0.5)
    with pytest.raises(ConfigError, match='respawn_max_delay'):
        BringupConfig(nodes=('skeleton_ingest',), respawn_delay=5.0, respawn_max_delay=1.0)
    with pytest.raises(ConfigError, match='max_restarts'):
        BringupConfig(nodes=('skeleton_ingest',), max_restarts=-1)
    with pytest.raises(ConfigError, match='lifecycle_retry'):
        BringupConfig(nodes=('skeleton_ingest',), lifecycle_retry=0.0)
    with pytest.raises(ConfigError, match='lifecycle_retry'):
        BringupConfig(nodes=('skeleton_ingest',), lifecycle_timeout=5.0, lifecycle_retry=6.0)


def test_unknown_config_key_is_an_error(tmp_path):
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text(yaml.safe_dump({'nodes': ['skeleton_ingest'], 'respwan': True}))
    with pytest.raises(ConfigError, match=r"unknown keys \['respwan'\]"):
        BringupConfig.load(cfg)
    BringupConfig.load(None)                                    # the bundled file loads


def test_config_is_validated(tmp_path):
    with pytest.raises(ConfigError, match='unknown nodes'):
        BringupConfig(nodes=('no_such_node',))
    with pytest.raises(ConfigError, match='twice'):
        BringupConfig(nodes=('skeleton_ingest', 'skeleton_ingest'))
    with pytest.raises(ConfigError, match='does not exist'):
        BringupConfig(nodes=('skeleton_ingest',), params_files=(str(tmp_path / 'x.yaml'),))
    with pytest.raises(ConfigError, match='ready_timeout must be >= 0'):
        BringupConfig(nodes=('skeleton_ingest',), ready_timeout=-1.0)
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text(yaml.safe_dump({'nodes': ['skeleton_ingest'], 'ready_timeout': '0'}))
    assert BringupConfig.load(cfg).ready_timeout == 0.0         # no check
    cmd = node_command('occupancy_mapper', BringupConfig(nodes=('occupancy_mapper',),
                                                         scene_file='/s.yaml'))
    assert cmd[:3] == [sys.executable, '-m', 'hacoll_ros.nodes.occupancy_mapper']
    assert cmd[-2:] == ['-p', 'scene_file:=/s.yaml']
    assert any(a.endswith('config/occupancy_mapper.yaml') for a in cmd)


def _wait_status(path, predicate, timeout, what, proc, log):
    """Read the status file until ``predicate(status)``; assert it within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    st = None
    while time.monotonic() < deadline and proc.poll() is None:
        st = _read_status(path)
        if st and predicate(st):
            return st
        time.sleep(0.1)
    raise AssertionError(f'not within {timeout} s: {what}; status {st}; bringup exit '
                         f'{proc.poll()}; log tail:\n{log.read_text()[-3000:]}')


def _asked_state(node, name):
    """The state node ``name`` answers itself (a fresh client, the request sent again)."""
    from lifecycle_msgs.srv import GetState
    from support.ros import call_service
    return call_service(node, GetState, f'/{name}/get_state', GetState.Request(), timeout=20.0,
                        resend_period=1.0).current_state.label


MANAGED_CHILDREN = ('costmap_publisher', 'stomp_planner', 'session_recorder')


def test_a_start_that_never_comes_up_is_killed_and_restarted(tmp_path, ros_node):
    """
    A process frozen as it starts (SIGSTOP: never in the ROS graph) is taken for hung.

    As a participant stuck in its shared-memory transport: at ``ready_timeout`` bringup kills
    it and, with respawn, starts another, which comes up (a /rosout writer of its own).
    """
    status_file = tmp_path / 'status.json'
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text(yaml.safe_dump({
        'nodes': ['skeleton_ingest'], 'respawn': True, 'respawn_delay': 0.5,
        'ready_timeout': 6.0, 'status_file': str(status_file)}))
    log = tmp_path / 'bringup.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen([sys.executable, '-m', 'hacoll_ros.nodes.bringup', '--config',
                                 str(cfg)], env=dict(os.environ), stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
    frozen = None
    try:
        st = _wait_status(status_file, lambda s: s['nodes']['skeleton_ingest']['pid'], 30,
                          'skeleton_ingest started', proc, log)
        frozen = st['nodes']['skeleton_ingest']['pid']
        os.kill(frozen, signal.SIGSTOP)     # long before its imports are done
        st = _wait_status(status_file, lambda s: s['nodes']['skeleton_ingest']['hung'] >= 1,
                          30, 'the frozen start killed at ready_timeout', proc, log)
        node = st['nodes']['skeleton_ingest']
        assert node['ready'] is False or node['pid'] != frozen, node
        st = _wait_status(status_file, lambda s: s['nodes']['skeleton_ingest']['ready'], 60,
                          'a restarted skeleton_ingest up', proc, log)
        node = st['nodes']['skeleton_ingest']
        assert node['pid'] != frozen and node['starts'] >= 2 and node['up_after_s'] > 0, node
        assert _gone(frozen)
        deadline = time.monotonic() + 20
        while 'skeleton_ingest' not in ros_node.get_node_names() \
                and time.monotonic() < deadline:
            rclpy.spin_once(ros_node, timeout_sec=0.1)
        assert 'skeleton_ingest' in ros_node.get_node_names(), 'not in the graph seen here'
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 1, log.read_text()      # a node failed (killed), restarted since
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        if frozen is not None and not _gone(frozen):
            os.kill(frozen, signal.SIGKILL)
    text = log.read_text()
    assert 'taken for hung while it starts' in text, text
    assert st['failed'] == {'skeleton_ingest': -9}, st


def test_killed_managed_nodes_are_driven_back_to_active(tmp_path, ros_node):
    """
    kill -9 of each managed child: restarted and active again within 30 s, asked of the node.

    costmap_publisher is killed, then session_recorder while the first is still being
    brought back, then stomp_planner: each new process is active within 30 s of its kill.
    """
    status_file = tmp_path / 'status.json'
    cfg = tmp_path / 'bringup.yaml'
    cfg.write_text(yaml.safe_dump({
        'nodes': list(MANAGED_CHILDREN), 'respawn': True, 'respawn_delay': 0.5,
        'status_file': str(status_file)}))
    rec = tmp_path / 'recorder.yaml'
    rec.write_text(yaml.safe_dump({'session_recorder': {'ros__parameters': {
        'output_dir': str(tmp_path / 'sessions'), 'topics': [f'/unused_{os.getpid()}']}}}))
    log = tmp_path / 'bringup.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen([sys.executable, '-m', 'hacoll_ros.nodes.bringup', '--config',
                                 str(cfg), '--params-file', str(rec)], env=dict(os.environ),
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)

    def active(name, starts):
        def check(st):
            node = st['nodes'][name]
            return node['starts'] == starts and node['lifecycle'] == 'active'
        return check

    def kill(st, name):
        pid = st['nodes'][name]['pid']
        os.kill(pid, signal.SIGKILL)
        return pid, time.monotonic(), time.time()

    try:
        st = _wait_status(status_file, lambda s: all(active(n, 1)(s) for n in MANAGED_CHILDREN),
                          180, 'the three managed nodes active after the start', proc, log)
        for name in MANAGED_CHILDREN:
            assert _asked_state(ros_node, name) == 'active', name
        kills = {'costmap_publisher': kill(st, 'costmap_publisher')}
        # the second kill lands while the first node is being brought back
        st = _wait_status(status_file, lambda s: s['nodes']['costmap_publisher']['starts'] == 2,
                          10, 'costmap_publisher restarted', proc, log)
        assert st['nodes']['costmap_publisher']['lifecycle'] != 'active', st
        kills['session_recorder'] = kill(st, 'session_recorder')
        for name in ('costmap_publisher', 'session_recorder'):
            left = 30 - (time.monotonic() - kills[name][1])
            st = _wait_status(status_file, active(name, 2), left,
                              f'{name} active again within 30 s of its kill -9', proc, log)
        kills['stomp_planner'] = kill(st, 'stomp_planner')
        st = _wait_status(status_file, active('stomp_planner', 2),
                          30 - (time.monotonic() - kills['stomp_planner'][1]),
                          'stomp_planner active again within 30 s of its kill -9', proc, log)
        for name, (old_pid, t_kill, wall_kill) in kills.items():
            node = st['nodes'][name]
            assert node['pid'] != old_pid and node['lifecycle_at'] > wall_kill, node
            assert _asked_state(ros_node, name) == 'active', name
            assert time.monotonic() - t_kill < 60
            assert node['hung'] == 0, node          # each came up: killed only by the test
        st = _wait_status(status_file, lambda s: all(s['nodes'][n]['ready']
                                                     for n in MANAGED_CHILDREN), 10,
                          'every restarted node seen in the ROS graph', proc, log)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 1, log.read_text()      # nodes crashed (restarted since)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    text = log.read_text()
    # bringup's own lines (its children's output is in the log too: a restarted child's rclpy
    # may warn 'failed to send response' to a get_state that bringup already asked again)
    mine = [line for line in text.splitlines() if line.startswith('[bringup]')]
    assert not [line for line in mine if 'did not answer' in line or 'failed to' in line], text
    st = _read_status(status_file)
    assert st['failed'] == {n: -9 for n in MANAGED_CHILDREN}, st
