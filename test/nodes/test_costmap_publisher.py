"""costmap_publisher as a real process: /human/occupancy in, /human/costmap_grid (and the old
dense /human/costmap, dense_costmap true here) and /human/costmap_cloud out.

The cost maps that come back over DDS are decoded with grid_cloud_to_costmap (and the dense one
with cloud_to_costmap) and compared with what the core (build_cost_layers) computes for the same
H, grid, obstacles and keep-out boxes.
"""

import json

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from hacoll_ros.core.maps.cost_layers import build_cost_layers, CostLayerOptions
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.ros.conversions import (array_to_cloud, cloud_to_array, cloud_to_costmap,
                                        occupancy_to_cloud)
from hacoll_ros.ros.costmap_msg import grid_cloud_to_costmap, grid_description
from hacoll_ros.ros.qos import LATCHED_QOS
from support.ros import (ros_node_fixture, set_parameters, spin_until, start_node, stop_process,
                         write_params)
from support.scenes import write_scene

THRESHOLD = 0.5


KEEPOUT = {'name': 'tray', 'center': [-0.3, 0.3, 0.2], 'size': [0.2, 0.2, 0.2]}


def _scene(tmp_path):
    path = write_scene(tmp_path / 'scene.yaml', origin=[-0.5, -0.5, -0.5],
                       upper=[0.5, 0.5, 0.5], resolution=0.05, obstacles=[
                           {'type': 'box', 'name': 'table', 'center': [0.0, 0.0, -0.4],
                            'size': [0.8, 0.8, 0.1]},
                           {'type': 'cylinder', 'name': 'post', 'center': [0.3, 0.3, -0.2],
                            'radius': 0.06, 'height': 0.3},
                       ])
    cfg = yaml.safe_load(path.read_text())
    cfg['scene']['keepout'] = [KEEPOUT]
    path.write_text(yaml.safe_dump(cfg))
    return path


def _blob_H(grid, centre, seed):
    """Counts 1..20 in a ball of 0.15 m around ``centre``, more towards the middle."""
    rng = np.random.default_rng(seed)
    d = np.linalg.norm(grid.centers() - np.asarray(centre), axis=-1)
    H = np.where(d < 0.15, np.ceil(20 * (1 - d / 0.15)), 0).astype(np.int64)
    return H + (H > 0) * rng.integers(0, 3, grid.shape)


def _expected(H, scene, mode, layers=()):
    layers = build_cost_layers(H, scene.grid, scene.obstacles,
                               CostLayerOptions(mode=mode, layers=layers),
                               keepout=scene.keepout)
    return layers.cost_map().values


class Probe:
    def __init__(self, node):
        self.node = node
        self.occupancy = node.create_publisher(PointCloud2, '/human/occupancy', LATCHED_QOS)
        self.costmaps = []
        self.dense = []
        self.clouds = []
        self.stats = None
        self._subs = [
            node.create_subscription(PointCloud2, '/human/costmap_grid', self.costmaps.append,
                                     LATCHED_QOS),
            node.create_subscription(PointCloud2, '/human/costmap', self.dense.append,
                                     LATCHED_QOS),
            node.create_subscription(PointCloud2, '/human/costmap_cloud', self.clouds.append,
                                     LATCHED_QOS),
            node.create_subscription(String, '/costmap_publisher/stats', self._on_stats,
                                     LATCHED_QOS),
        ]

    def _on_stats(self, msg):
        self.stats = json.loads(msg.data)

    def send(self, msg, timeout=15.0):
        before = self.stats['received']
        self.occupancy.publish(msg)
        assert spin_until(self.node, lambda: self.stats['received'] > before, timeout)


def set_params(node, **values):
    """SetParameters on the node under test: 10 s to appear, 15 s to answer."""
    return set_parameters(node, 'costmap_publisher', values, timeout=15.0, wait_timeout=10.0)


ros_node = ros_node_fixture('test_costmap_publisher')


@pytest.fixture(scope='module')
def setup(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('costmap')
    scene_path = _scene(tmp)
    params = write_params(tmp, 'costmap_publisher', {
        'scene_file': str(scene_path), 'cloud_threshold': THRESHOLD, 'log_throttle': 0.5,
        'dense_costmap': True})
    log = tmp / 'node.log'
    proc = start_node('costmap_publisher', params_file=params, log_path=log)
    probe = Probe(ros_node)
    ok = spin_until(ros_node, lambda: probe.stats is not None and probe.costmaps
                    and probe.dense and probe.clouds
                    and probe.occupancy.get_subscription_count() > 0, 30.0)
    assert ok, f'node did not come up:\n{log.read_text()}'
    yield {'probe': probe, 'scene': Scene.load(scene_path), 'log': log}
    assert proc.poll() is None, f'node died:\n{log.read_text()}'
    assert stop_process(proc) == 0, log.read_text()


def _check_costmap(msg, scene, expected):
    """The hacoll_grid=1 map: geometry from the message itself, 4 bytes per voxel."""
    cm = grid_cloud_to_costmap(msg)
    assert cm.grid.same_geometry(scene.grid)
    nx, ny, nz = scene.grid.shape
    assert (msg.height, msg.width, msg.point_step, msg.is_dense) == (nx * ny, nz, 4, True)
    assert len(msg.data) == 4 * scene.grid.size
    np.testing.assert_array_equal(cm.values, expected.astype(np.float32))
    np.testing.assert_array_equal(grid_cloud_to_costmap(msg, expected=scene.grid).values,
                                  cm.values)


def _check_dense(msg, scene, expected):
    """The old dense x, y, z, cost cloud (dense_costmap true)."""
    cm = cloud_to_costmap(msg)
    assert cm.grid.same_geometry(scene.grid)
    assert (msg.height, msg.width, msg.is_dense) == (1, scene.grid.size, True)
    np.testing.assert_array_equal(cm.values, expected.astype(np.float32))


def _check_cloud(msg, scene, expected, threshold=THRESHOLD):
    arr = cloud_to_array(msg, ('x', 'y', 'z', 'cost'))
    assert arr.shape[0] == int(np.count_nonzero(expected > threshold))
    ijk, inside = scene.grid.index(np.stack([arr['x'], arr['y'], arr['z']], -1))
    assert inside.all()
    np.testing.assert_array_equal(arr['cost'], expected[tuple(ijk.T)].astype(np.float32))


def test_initial_map_is_obstacles_only(setup, ros_node):
    probe, scene = setup['probe'], setup['scene']
    # no live_human layer listed: human/skeleton is not subscribed (test_costmap_publisher_live)
    assert ros_node.count_subscribers('/human/skeleton') == 0
    assert probe.stats['live_layer'] is False and probe.stats['live_builds'] == 0
    expected = _expected(np.zeros(scene.grid.shape, np.int64), scene, 'occ_sdf')
    _check_costmap(probe.costmaps[0], scene, expected)
    _check_dense(probe.dense[0], scene, expected)
    _check_cloud(probe.clouds[0], scene, expected)
    assert probe.costmaps[0].header.frame_id == 'world'
    desc = grid_description(probe.costmaps[0])
    assert (desc['mode'], desc['layers']) == ('occ_sdf', 'penetration,obstacles')


def test_costmap_follows_occupancy_and_matches_core(setup, ros_node):
    probe, scene = setup['probe'], setup['scene']
    H = _blob_H(scene.grid, [0.05, -0.1, 0.1], seed=1)
    n0 = len(probe.costmaps)
    probe.send(occupancy_to_cloud(H, scene.grid, 42))
    assert spin_until(ros_node, lambda: len(probe.costmaps) > n0 and len(probe.clouds) > n0,
                      15.0)
    expected = _expected(H, scene, 'occ_sdf')
    assert np.ptp(expected) > 0.5  # a real map, not a constant
    _check_costmap(probe.costmaps[-1], scene, expected)
    _check_dense(probe.dense[-1], scene, expected)
    _check_cloud(probe.clouds[-1], scene, expected)
    assert probe.stats['published'] == probe.stats['published_dense']

    # The same H again: counted as unchanged, nothing recomputed or republished.
    builds, unchanged = probe.stats['builds'], probe.stats['unchanged']
    n1 = len(probe.costmaps)
    probe.send(occupancy_to_cloud(H, scene.grid, 43))
    assert spin_until(ros_node, lambda: probe.stats['unchanged'] == unchanged + 1, 5.0)
    spin_until(ros_node, lambda: False, 0.3)
    assert probe.stats['builds'] == builds
    assert len(probe.costmaps) == n1


def test_mode_change_at_run_time(setup, ros_node):
    probe, scene = setup['probe'], setup['scene']
    H = _blob_H(scene.grid, [-0.2, 0.1, 0.0], seed=2)
    probe.send(occupancy_to_cloud(H, scene.grid))
    for mode in ('occ', 'occ_sdf'):
        n0 = len(probe.costmaps)
        result, = set_params(ros_node, mode=mode)
        assert result.successful, result.reason
        assert spin_until(ros_node, lambda: len(probe.costmaps) > n0, 15.0)
        _check_costmap(probe.costmaps[-1], scene, _expected(H, scene, mode))
    occ, occ_sdf = _expected(H, scene, 'occ'), _expected(H, scene, 'occ_sdf')
    assert not np.allclose(occ, occ_sdf)


def test_layers_parameter_at_run_time(setup, ros_node):
    """A layers list with the scene's keep-out box; only stale layers are recomputed."""
    probe, scene = setup['probe'], setup['scene']
    H = _blob_H(scene.grid, [-0.25, 0.25, 0.2], seed=4)
    probe.send(occupancy_to_cloud(H, scene.grid))
    custom = ['penetration', 'obstacles', 'keepout:overwrite:0.75']  # 0.75 * 2.0
    n0 = len(probe.costmaps)
    result, = set_params(ros_node, layers=custom)
    assert result.successful, result.reason
    try:
        assert spin_until(ros_node, lambda: len(probe.costmaps) > n0, 15.0)
        expected = _expected(H, scene, 'occ_sdf', custom)
        inside = scene.keepout[0].box.contains(scene.grid.centers())
        assert inside.sum() == 64 and np.all(expected[inside] == 1.5)
        _check_costmap(probe.costmaps[-1], scene, expected)
        assert spin_until(ros_node, lambda: probe.stats['layers'] == ','.join(custom), 5.0)
        assert probe.stats['mode'] == 'custom'
        assert grid_description(probe.costmaps[-1])['layers'] == ','.join(custom)
        # a new H recomputes the human layer only: obstacles and keep-out are current
        updates = dict(probe.stats['layer_updates'])
        n1 = len(probe.costmaps)
        H2 = _blob_H(scene.grid, [0.1, -0.1, 0.0], seed=5)
        probe.send(occupancy_to_cloud(H2, scene.grid))
        assert spin_until(ros_node, lambda: len(probe.costmaps) > n1, 15.0)
        _check_costmap(probe.costmaps[-1], scene, _expected(H2, scene, 'occ_sdf', custom))
        assert spin_until(ros_node, lambda: probe.stats['layer_updates']['penetration']
                          == updates['penetration'] + 1, 5.0)
        now = probe.stats['layer_updates']
        assert (now['obstacles'], now['keepout']) == (updates['obstacles'], updates['keepout'])
    finally:
        result, = set_params(ros_node, layers=[''])   # [''] = unset: the preset mode
        assert result.successful, result.reason
    assert spin_until(ros_node, lambda: probe.stats['mode'] == 'occ_sdf', 10.0)


def test_threshold_change_republishes_cloud_only(setup, ros_node):
    probe, scene = setup['probe'], setup['scene']
    builds, n_maps, n_clouds = probe.stats['builds'], len(probe.costmaps), len(probe.clouds)
    expected = grid_cloud_to_costmap(probe.costmaps[-1]).values
    result, = set_params(ros_node, cloud_threshold=0.9)
    assert result.successful, result.reason
    try:
        assert spin_until(ros_node, lambda: len(probe.clouds) > n_clouds, 10.0)
        _check_cloud(probe.clouds[-1], scene, expected, threshold=0.9)
        assert probe.stats['builds'] == builds and len(probe.costmaps) == n_maps
    finally:
        result, = set_params(ros_node, cloud_threshold=THRESHOLD)
        assert result.successful


def test_bad_clouds_rejected_map_kept(setup, ros_node):
    probe, scene = setup['probe'], setup['scene']
    H = _blob_H(scene.grid, [0.0, 0.0, 0.0], seed=3)
    good = occupancy_to_cloud(H, scene.grid)
    before = dict(probe.stats['rejected'])
    n0 = len(probe.costmaps)
    wrong_frame = occupancy_to_cloud(H, scene.grid)
    wrong_frame.header.frame_id = 'camera'
    arr = cloud_to_array(good)
    arr['x'] += 0.02  # not voxel centres any more
    shifted = array_to_cloud(arr, 'world')
    malformed = array_to_cloud(cloud_to_array(good)[['x', 'y', 'z']], 'world')
    for msg in (wrong_frame, shifted, malformed):
        probe.send(msg)
    assert spin_until(ros_node, lambda: sum(probe.stats['rejected'].values())
                      == sum(before.values()) + 3, 5.0)
    delta = {k: probe.stats['rejected'][k] - before[k] for k in before}
    assert delta == {'wrong_frame': 1, 'not_on_grid': 1, 'malformed': 1}
    spin_until(ros_node, lambda: False, 0.3)
    assert len(probe.costmaps) == n0
    # ...and a good cloud still goes through.
    probe.send(good)
    assert spin_until(ros_node, lambda: len(probe.costmaps) > n0, 15.0)
    _check_costmap(probe.costmaps[-1], scene, _expected(H, scene, probe.stats['mode']))


def test_bad_parameters_refused(setup, ros_node):
    cases = {'mode': ('sdf', 'occ, occ_sdf'), 'occupied_min_count': (0, '>= 1'),
             'cloud_threshold': (float('nan'), 'finite number'),
             'empty_value': (float('inf'), 'finite number'),
             'layers': (['penetration', 'nosuch'], "unknown cost layer 'nosuch'"),
             'costmap_topic': ('/x', 'read-only'), 'grid_topic': ('/x', 'read-only')}
    probe = setup['probe']
    builds = probe.stats['builds']
    for name, (value, words) in cases.items():
        result, = set_params(ros_node, **{name: value})
        assert not result.successful, name
        assert words in result.reason, (name, result.reason)
    spin_until(ros_node, lambda: False, 0.3)
    assert probe.stats['builds'] == builds
    assert probe.stats['mode'] in ('occ', 'occ_sdf')
