"""bringup starts the configured nodes as processes and stops them all on SIGINT/SIGTERM."""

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
            assert not os.path.exists(f'/proc/{pid}') or \
                open(f'/proc/{pid}/stat').read().split()[2] == 'Z'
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


def test_config_is_validated(tmp_path):
    with pytest.raises(ConfigError, match='unknown nodes'):
        BringupConfig(nodes=('no_such_node',))
    with pytest.raises(ConfigError, match='twice'):
        BringupConfig(nodes=('skeleton_ingest', 'skeleton_ingest'))
    with pytest.raises(ConfigError, match='does not exist'):
        BringupConfig(nodes=('skeleton_ingest',), params_files=(str(tmp_path / 'x.yaml'),))
    cmd = node_command('occupancy_mapper', BringupConfig(nodes=('occupancy_mapper',),
                                                         scene_file='/s.yaml'))
    assert cmd[:3] == [sys.executable, '-m', 'hacoll_ros.nodes.occupancy_mapper']
    assert cmd[-2:] == ['-p', 'scene_file:=/s.yaml']
    assert any(a.endswith('config/occupancy_mapper.yaml') for a in cmd)
