"""Build the package with colcon and run a node from the install, as ``ros2 run`` would.

colcon builds into a temporary directory (build, install and log bases outside the repo). The
node executables are looked up in ``lib/hacoll_ros/`` under the prefix the ament index gives
for ``hacoll_ros``; one is started from there with the installed parameter file and must come
up with the installed config (the scene is read from ``share/hacoll_ros/config``).
"""

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest
import rclpy
from std_msgs.msg import String

from hacoll_ros.node_table import NODE_NAMES
from hacoll_ros.ros.qos import LATCHED_QOS
from support.ros import REPO, spin_until, stop_process

NODE_EXECUTABLES = NODE_NAMES + ('bringup',)  # hacoll_ros/node_table.py
SITE = f'python{sys.version_info.major}.{sys.version_info.minor}'


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('colcon')
    leftovers = {name: (REPO / name).exists() for name in ('build', 'install', 'log')}
    cmd = [sys.executable, '-m', 'colcon', '--log-base', str(tmp / 'log'), 'build',
           '--paths', str(REPO), '--build-base', str(tmp / 'build'),
           '--install-base', str(tmp / 'install'), '--event-handlers', 'console_direct-']
    proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=180,
                          env={**os.environ, 'COLCON_HOME': str(tmp / 'colcon_home')})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name, existed in leftovers.items():
        assert (REPO / name).exists() == existed, f'colcon left {name}/ in the repo'
    return tmp / 'install'


def _package_prefix(install, monkeypatch):
    from ament_index_python.packages import get_package_prefix
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(install / 'hacoll_ros'))
    return Path(get_package_prefix('hacoll_ros'))


def _installed_env(install, prefix):
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = str(prefix)
    site = prefix / 'lib' / SITE / 'site-packages'
    env['PYTHONPATH'] = os.pathsep.join([str(site)] + [p for p in
                                                       [env.get('PYTHONPATH', '')] if p])
    return env


def test_every_node_executable_where_ros2_run_looks(install, monkeypatch):
    prefix = _package_prefix(install, monkeypatch)
    assert prefix == install / 'hacoll_ros'
    lib = prefix / 'lib' / 'hacoll_ros'
    modules = sorted(p.stem for p in (REPO / 'hacoll_ros' / 'nodes').glob('*.py')
                     if p.stem != '__init__')
    for name in sorted(set(NODE_EXECUTABLES) | set(modules)):
        exe = lib / name
        assert exe.is_file(), f'{name} missing from {lib}'
        assert os.access(exe, os.X_OK), f'{exe} is not executable'
    share = prefix / 'share' / 'hacoll_ros'
    for name in ('package.xml', 'config/scene.yaml', 'config/skeleton_ingest.yaml',
                 'config/occupancy_mapper.yaml', 'config/costmap_publisher.yaml'):
        assert (share / name).is_file(), f'{name} not installed'


def test_installed_node_comes_up_with_installed_config(install, monkeypatch, tmp_path):
    prefix = _package_prefix(install, monkeypatch)
    env = _installed_env(install, prefix)
    share = prefix / 'share' / 'hacoll_ros'
    # The installed copy is the one that runs, and it finds its config in share/.
    probe = subprocess.run(
        [sys.executable, '-c', 'import hacoll_ros.core.maps.scene as s; '
         'print(s.__file__); print(s.default_scene_path())'],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr
    module_file, scene_path = probe.stdout.split()
    assert Path(module_file).is_relative_to(prefix)
    assert Path(scene_path) == share / 'config' / 'scene.yaml'

    log = tmp_path / 'node.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen(
            [str(prefix / 'lib' / 'hacoll_ros' / 'skeleton_ingest'), '--ros-args',
             '--params-file', str(share / 'config' / 'skeleton_ingest.yaml')],
            cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT,
            start_new_session=True)
    rclpy.init()
    node = rclpy.create_node('test_colcon_build')
    stats = []
    try:
        node.create_subscription(String, '/skeleton_ingest/stats',
                                 lambda m: stats.append(json.loads(m.data)), LATCHED_QOS)
        up = spin_until(node, lambda: bool(stats) or proc.poll() is not None, 60.0)
        assert up and proc.poll() is None, f'node did not come up:\n{log.read_text()}'
        assert stats[-1]['messages'] == 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        code = stop_process(proc)
    text = log.read_text()
    assert code == 0, text
    # The bundled scene's camera frame and workspace frame: the installed config was read.
    assert "from frame 'depth_camera_link' into 'world'" in text, text
