"""occupancy_mapper as a real process: /human/skeleton in, /human/occupancy out, services.

Reference counts come from the core (OccupancyMap + the bundled body model) fed with the same
skeletons as the node received (the float32 positions of the messages).
"""

import json

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.human.occupancy import OccupancyMap
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.io.maps import load_map, save_map
from hacoll_ros.ros.conversions import (array_to_cloud, cloud_to_array, cloud_to_occupancy,
                                        cloud_to_skeletons, skeletons_to_cloud)
from hacoll_ros.ros.qos import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS
from support.burst import publish_after_early, publish_burst
from support.ros import (call_service, ros_node_fixture, set_parameters, spin_until, start_node,
                         stop_process, write_params)
from support.scenes import write_scene
from support.skeletons import plausible_skeleton


def _scene(tmp_path, resolution=0.05):
    return write_scene(tmp_path / f'scene_{resolution}.yaml', origin=[-1.0, -1.0, -1.0],
                       upper=[1.0, 1.0, 1.0], resolution=resolution)


class Probe:
    def __init__(self, node, occupancy_topic='/human/occupancy', stats_topic=None):
        self.node = node
        self.skeleton = node.create_publisher(PointCloud2, '/human/skeleton', SENSOR_QOS)
        self.maps = []
        self.stats = None
        self._subs = [node.create_subscription(PointCloud2, occupancy_topic, self.maps.append,
                                               LATCHED_QOS)]
        if stats_topic:
            self._subs.append(node.create_subscription(String, stats_topic, self._on_stats,
                                                       LATCHED_QOS))

    def _on_stats(self, msg):
        self.stats = json.loads(msg.data)

    def send(self, msg, timeout=10.0):
        before = self.stats['messages']
        self.skeleton.publish(msg)
        assert spin_until(self.node, lambda: self.stats['messages'] > before, timeout)

    def wait_map(self, predicate, timeout=10.0):
        assert spin_until(self.node, lambda: self.maps and predicate(self.maps[-1]), timeout)
        return self.maps[-1]


ros_node = ros_node_fixture('test_occupancy_mapper')


@pytest.fixture(scope='module')
def setup(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('mapper')
    scene = _scene(tmp)
    params = write_params(tmp, 'occupancy_mapper', {
        'scene_file': str(scene), 'publish_rate': 20.0, 'save_path': str(tmp / 'saved.npz'),
        'log_throttle': 0.5})
    log = tmp / 'node.log'
    proc = start_node('occupancy_mapper', params_file=params, log_path=log)
    probe = Probe(ros_node, stats_topic='/occupancy_mapper/stats')
    ok = spin_until(ros_node, lambda: probe.stats is not None and probe.maps
                    and probe.skeleton.get_subscription_count() > 0, 30.0)
    assert ok, f'node did not come up:\n{log.read_text()}'
    yield {'probe': probe, 'tmp': tmp, 'scene': scene, 'log': log,
           'grid': Scene.load(scene).grid}
    assert proc.poll() is None, f'node died:\n{log.read_text()}'
    assert stop_process(proc) == 0, log.read_text()


def _reset(ros_node, probe):
    res = call_service(ros_node, Trigger, '/occupancy_mapper/reset', Trigger.Request())
    assert res.success
    probe.wait_map(lambda m: m.width == 0)


def _feed(setup, ros_node, mode, seed):
    """Send skeleton messages and return the core's counts for them."""
    probe, grid = setup['probe'], setup['grid']
    rng = np.random.default_rng(seed)
    body = BodyModel.load()
    reference = OccupancyMap(grid)
    frames0 = probe.stats['frames']
    n_frames = 0
    for k in range(6):
        bodies = {b: plausible_skeleton(rng, rng.uniform(-0.4, 0.4, 3)) for b in range(k % 2 + 1)}
        if k == 5:  # partly outside the grid: those points are dropped, not clipped
            bodies[0][:, 0] += 0.85
        msg = skeletons_to_cloud(bodies, 'world', k)
        probe.send(msg)
        received = cloud_to_skeletons(msg)  # what the node got: float32 positions
        reference.add_skeletons(np.stack(list(received.values())), body, mode)
        n_frames += len(bodies)
    assert spin_until(ros_node, lambda: probe.stats['frames'] == frames0 + n_frames, 5.0)
    return reference


def test_counts_match_core(setup, ros_node):
    probe = setup['probe']
    _reset(ros_node, probe)
    dropped0 = probe.stats['points_dropped']
    reference = _feed(setup, ros_node, 'points', seed=11)
    assert reference.dropped > 0
    msg = probe.wait_map(lambda m: m.width == int(np.count_nonzero(reference.counts)))
    assert msg.header.frame_id == 'world'
    H = cloud_to_occupancy(msg, setup['grid'])
    np.testing.assert_array_equal(H, reference.counts)
    assert spin_until(ros_node, lambda: probe.stats['total'] == reference.total, 5.0)
    assert probe.stats['points_dropped'] - dropped0 == reference.dropped


def test_voxels_once_mode_at_run_time(setup, ros_node):
    probe = setup['probe']
    result, = set_parameters(ros_node, 'occupancy_mapper', {'mode': 'voxels_once'})
    assert result.successful, result.reason
    try:
        _reset(ros_node, probe)
        reference = _feed(setup, ros_node, 'voxels_once', seed=12)
        assert reference.max_count <= 6 + 3  # at most once per frame
        msg = probe.wait_map(lambda m: m.width == int(np.count_nonzero(reference.counts)))
        np.testing.assert_array_equal(cloud_to_occupancy(msg, setup['grid']), reference.counts)
    finally:
        result, = set_parameters(ros_node, 'occupancy_mapper', {'mode': 'points'})
        assert result.successful


def test_bad_messages_rejected_counted_map_unchanged(setup, ros_node):
    probe = setup['probe']
    _reset(ros_node, probe)
    rng = np.random.default_rng(13)
    good = skeletons_to_cloud({0: plausible_skeleton(rng, [0.0, 0.0, 0.0])}, 'world', 1)
    probe.send(good)
    first = probe.wait_map(lambda m: m.width > 0)
    before = dict(probe.stats['rejected'])
    wrong_frame = skeletons_to_cloud({0: plausible_skeleton(rng, [0.1, 0, 0])}, 'cam', 2)
    no_joint = array_to_cloud(cloud_to_array(good)[['x', 'y', 'z', 'body']], 'world', 3)
    empty = skeletons_to_cloud({}, 'world', 4)
    bad_stamp = skeletons_to_cloud({0: plausible_skeleton(rng, [0.1, 0, 0])}, 'world', 5)
    bad_stamp.header.stamp.nanosec = 1_000_000_000
    empty0 = probe.stats['empty_frames']
    for msg in (wrong_frame, no_joint, empty, bad_stamp):
        probe.send(msg)
    assert spin_until(ros_node, lambda: sum(probe.stats['rejected'].values())
                      == sum(before.values()) + 3 and probe.stats['empty_frames'] > empty0, 5.0)
    delta = {k: probe.stats['rejected'][k] - before.get(k, 0) for k in probe.stats['rejected']}
    assert delta == {'wrong_frame': 1, 'malformed': 1, 'invalid_stamp': 1}
    # an empty frame is a live tracker seeing nobody: not a rejection, nothing added
    assert probe.stats['empty_frames'] == empty0 + 1
    spin_until(ros_node, lambda: False, 0.3)
    np.testing.assert_array_equal(cloud_to_occupancy(probe.maps[-1], setup['grid']),
                                  cloud_to_occupancy(first, setup['grid']))


def test_save_and_initial_map(setup, ros_node):
    probe, tmp = setup['probe'], setup['tmp']
    _reset(ros_node, probe)
    reference = _feed(setup, ros_node, 'points', seed=14)
    probe.wait_map(lambda m: m.width == int(np.count_nonzero(reference.counts)))
    res = call_service(ros_node, Trigger, '/occupancy_mapper/save', Trigger.Request())
    assert res.success, res.message
    assert res.message == str((tmp / 'saved.npz').resolve())
    saved = load_map(res.message)
    assert saved.grid.same_geometry(setup['grid'])
    np.testing.assert_array_equal(saved.counts, reference.counts)

    # A second mapper (renamed, own output topic) starts from the saved map.
    params = write_params(tmp, 'mapper_b', {
        'scene_file': str(setup['scene']), 'initial_map': res.message,
        'output_topic': '/test/occupancy_b', 'input_topic': '/test/unused'})
    log = tmp / 'b.log'
    proc = start_node('occupancy_mapper', '-r', '__node:=mapper_b', params_file=params,
                      log_path=log)
    try:
        other = Probe(ros_node, occupancy_topic='/test/occupancy_b')
        assert spin_until(ros_node, lambda: bool(other.maps), 30.0), log.read_text()
        np.testing.assert_array_equal(cloud_to_occupancy(other.maps[-1], setup['grid']),
                                      reference.counts)
    finally:
        assert stop_process(proc) == 0, log.read_text()


def test_initial_map_on_another_grid_refused(setup, tmp_path):
    wrong = OccupancyMap(VoxelGrid([-1.0, -1.0, -1.0], 0.1, (20, 20, 20), 'world'))
    path = save_map(tmp_path / 'wrong.npz', wrong)
    params = write_params(tmp_path, 'mapper_c', {
        'scene_file': str(setup['scene']), 'initial_map': str(path),
        'output_topic': '/test/occupancy_c', 'input_topic': '/test/unused'})
    log = tmp_path / 'c.log'
    proc = start_node('occupancy_mapper', '-r', '__node:=mapper_c', params_file=params,
                      log_path=log)
    try:
        assert proc.wait(30) == 1
    finally:
        stop_process(proc)
    text = log.read_text()
    assert 'refusing to start' in text and 'wrong.npz' in text


def test_reset_service_clears(setup, ros_node):
    probe = setup['probe']
    _feed(setup, ros_node, 'points', seed=15)
    probe.wait_map(lambda m: m.width > 0)
    _reset(ros_node, probe)
    assert spin_until(ros_node, lambda: probe.stats['total'] == 0, 5.0)


def test_bad_parameters_refused(setup, ros_node):
    cases = {'mode': ('every_point', 'points, voxels_once'), 'publish_rate': (0.0, '> 0'),
             'save_path': ('', 'empty'), 'initial_map': ('x.npz', 'read-only'),
             'queue_depth': (5, 'read-only'), 'max_batch_frames': (0, '>= 1')}
    for name, (value, words) in cases.items():
        result, = set_parameters(ros_node, 'occupancy_mapper', {name: value})
        assert not result.successful, name
        assert words in result.reason, (name, result.reason)
    result, = set_parameters(ros_node, 'occupancy_mapper', {'publish_rate': 25.0})
    assert result.successful


def test_queue_depth_zero_at_start_is_refused(tmp_path):
    params = write_params(tmp_path, 'occupancy_mapper', {'scene_file': str(_scene(tmp_path)),
                                                         'queue_depth': 0})
    log = tmp_path / 'bad.log'
    proc = start_node('occupancy_mapper', params_file=params, log_path=log)
    try:
        assert proc.wait(30) == 1
    finally:
        stop_process(proc)
    assert 'queue_depth' in log.read_text()


@pytest.mark.parametrize('depth, rate', [(100, 300.0), (1, None)],
                         ids=['depth100-300Hz', 'depth1-flood'])
def test_burst_frames_plus_lost_equals_published(tmp_path, ros_node, depth, rate):
    """N clouds at a high rate from a reliable publisher: frames + lost == N, H exact.

    Every message holds the same body, so H must be (frames received) x the single-frame
    counts of the core whichever messages were lost, which checks the batched updates too.
    """
    name = 'burst_mapper'
    scene = _scene(tmp_path)
    params = write_params(tmp_path, name, {
        'scene_file': str(scene), 'input_topic': '/burst/skeleton',
        'output_topic': '/burst/occupancy', 'queue_depth': depth, 'publish_rate': 20.0,
        'max_batch_frames': 64})
    log = tmp_path / 'burst.log'
    proc = start_node('occupancy_mapper', '-r', f'__node:={name}', params_file=params,
                      log_path=log)
    pub = ros_node.create_publisher(PointCloud2, '/burst/skeleton', COMMAND_QOS)
    stats = {}
    sub = ros_node.create_subscription(String, f'/{name}/stats',
                                       lambda m: stats.update(json.loads(m.data)), LATCHED_QOS)
    maps = []
    map_sub = ros_node.create_subscription(PointCloud2, '/burst/occupancy', maps.append,
                                           LATCHED_QOS)
    msg = skeletons_to_cloud({7: plausible_skeleton(np.random.default_rng(21), [0.1, 0, 0])},
                             'world', 5)
    data = serialize_message(msg)
    single = OccupancyMap(Scene.load(scene).grid)
    single.add_skeletons(np.stack(list(cloud_to_skeletons(msg).values())), BodyModel.load())
    try:
        assert spin_until(ros_node, lambda: bool(stats) and pub.get_subscription_count() > 0,
                          30.0), log.read_text()
        burst = publish_burst(ros_node, pub, [data], stats, 600, rate,
                              settled=lambda: stats['frames'] == stats['messages'])
        base = burst.base
        received = stats['messages'] - base['messages']
        lost = stats['lost'] - base['lost']
        assert received + lost == burst.sent, (stats, base, burst.sent)
        assert stats['frames'] - base['frames'] == received   # one body per message
        assert stats['loss_untracked'] == base['loss_untracked']
        assert sum(stats['rejected'].values()) == 0
        assert spin_until(ros_node, lambda: bool(maps) and stats['total']
                          == stats['frames'] * single.total, 5.0), (stats, single.total)
        assert spin_until(ros_node, lambda: np.array_equal(
            cloud_to_occupancy(maps[-1], single.grid), stats['frames'] * single.counts), 5.0)
        if rate is None:
            assert lost > 0  # a depth-1 queue cannot hold a flood: the loss is visible
            assert spin_until(ros_node, lambda: 'message(s) lost before publication'
                              in log.read_text(), 5.0), log.read_text()
        assert proc.poll() is None, log.read_text()
    finally:
        for s in (sub, map_sub):
            ros_node.destroy_subscription(s)
        ros_node.destroy_publisher(pub)
        assert stop_process(proc) == 0, log.read_text()


def _start_renamed(tmp_path, name, scene, **params):
    path = write_params(tmp_path, name, {'scene_file': str(scene), **params})
    log = tmp_path / f'{name}.log'
    return start_node('occupancy_mapper', '-r', f'__node:={name}', params_file=path,
                      log_path=log), log


def test_counts_beyond_uint32_saturate_on_the_wire_and_the_mapper_survives(setup, ros_node,
                                                                           tmp_path):
    """An initial map near 2^32 - 1 plus more skeletons: published clipped, saved exact."""
    grid = setup['grid']
    body = BodyModel.load()
    msg = skeletons_to_cloud({0: plausible_skeleton(np.random.default_rng(31), [0, 0, 0])},
                             'world', 1)
    single = OccupancyMap(grid)
    single.add_skeletons(np.stack(list(cloud_to_skeletons(msg).values())), body)
    near = np.where(single.counts > 0, 2**32 - 2, 0).astype(np.int64)
    start = save_map(tmp_path / 'near.npz', OccupancyMap(grid, near))
    saved = tmp_path / 'sat_saved.npz'
    proc, log = _start_renamed(tmp_path, 'mapper_sat', setup['scene'], initial_map=str(start),
                               input_topic='/sat/skeleton', output_topic='/sat/occupancy',
                               save_path=str(saved), publish_rate=20.0)
    maps, stats = [], {}
    subs = [ros_node.create_subscription(PointCloud2, '/sat/occupancy', maps.append,
                                         LATCHED_QOS),
            ros_node.create_subscription(String, '/mapper_sat/stats',
                                         lambda m: stats.update(json.loads(m.data)),
                                         LATCHED_QOS)]
    pub = ros_node.create_publisher(PointCloud2, '/sat/skeleton', COMMAND_QOS)
    try:
        assert spin_until(ros_node, lambda: bool(stats) and bool(maps)
                          and pub.get_subscription_count() > 0, 30.0), log.read_text()
        assert stats['saturated_voxels'] == 0
        for _ in range(3):
            pub.publish(msg)
        assert spin_until(ros_node, lambda: stats.get('frames') == 3
                          and stats['saturated_voxels'] > 0, 10.0), (stats, log.read_text())
        expected = near + 3 * single.counts
        assert stats['saturated_voxels'] == int(np.count_nonzero(expected > 2**32 - 1))
        assert stats['max_count'] == int(expected.max()) > 2**32 - 1
        assert stats['total'] == int(expected.sum())
        assert stats['saturated_increments'] == 0
        on_wire = cloud_to_array(maps[-1])['count']
        assert on_wire.max() == 2**32 - 1 and on_wire.size == np.count_nonzero(expected)
        assert 'exceed the UINT32 count field' in log.read_text()
        res = call_service(ros_node, Trigger, '/mapper_sat/save', Trigger.Request())
        assert res.success, res.message
        np.testing.assert_array_equal(load_map(saved).counts, expected)   # exact in MAP.npz
        with np.load(saved) as data:                                       # plain numpy reads
            assert data['H'].dtype == np.int64
        assert proc.poll() is None, log.read_text()
    finally:
        for sub in subs:
            ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(pub)
        assert stop_process(proc) == 0, log.read_text()


@pytest.mark.parametrize('corrupt', ['truncated', 'not_zip', 'no_H', 'text_H', 'flat_origin'])
def test_corrupt_initial_map_exits_1_with_one_line_naming_the_file(setup, tmp_path, corrupt):
    path = tmp_path / f'{corrupt}.npz'
    good = save_map(tmp_path / 'good.npz', OccupancyMap(setup['grid']))
    entries = {'H': np.zeros(setup['grid'].shape, np.int64), 'origin': setup['grid'].origin,
               'resolution': np.array(setup['grid'].resolution), 'frame': np.array('world')}
    if corrupt == 'truncated':
        path.write_bytes(good.read_bytes()[:-30])
    elif corrupt == 'not_zip':
        path.write_text('this is not a map\n')
    elif corrupt == 'no_H':
        np.savez(path, **{k: v for k, v in entries.items() if k != 'H'})
    elif corrupt == 'text_H':
        np.savez(path, **{**entries, 'H': np.full(setup['grid'].shape, 'x')})
    else:
        np.savez(path, **{**entries, 'origin': np.zeros((3, 1))})
    proc, log = _start_renamed(tmp_path, 'mapper_corrupt', setup['scene'],
                               initial_map=str(path), input_topic='/test/unused',
                               output_topic='/test/occupancy_corrupt')
    try:
        assert proc.wait(30) == 1
    finally:
        stop_process(proc)
    text = log.read_text()
    assert 'Traceback' not in text, text
    errors = [line for line in text.splitlines() if 'initial_map' in line and str(path) in line]
    assert len(errors) == 1 and 'cannot start' in errors[0], text


def test_messages_before_the_first_received_counted(setup, ros_node, tmp_path):
    """A publisher that sent 7 clouds before the mapper existed: lost_before_first >= 7."""
    msg = skeletons_to_cloud({0: plausible_skeleton(np.random.default_rng(32), [0, 0, 0])},
                             'world', 1)
    pub = ros_node.create_publisher(PointCloud2, '/early/skeleton', COMMAND_QOS)
    for _ in range(7):
        pub.publish(msg)                              # nobody listens yet
    sent = 7
    proc, log = _start_renamed(tmp_path, 'mapper_early', setup['scene'],
                               input_topic='/early/skeleton', output_topic='/early/occupancy')
    stats = {}
    sub = ros_node.create_subscription(String, '/mapper_early/stats',
                                       lambda m: stats.update(json.loads(m.data)), LATCHED_QOS)
    try:
        sent = publish_after_early(ros_node, pub, msg, stats, sent, log)
        assert stats['lost_before_first'] >= 7
        assert spin_until(ros_node, lambda: 'first message received on /early/skeleton is '
                          'publication #' in log.read_text(), 5.0), log.read_text()
    finally:
        ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(pub)
        assert stop_process(proc) == 0, log.read_text()


def test_many_one_joint_bodies_do_not_block_the_mapper(setup, ros_node, tmp_path):
    """One cloud of 8k bodies is mapped and the mapper stays responsive.

    8k bodies keep the cloud (144 kB) within what a best-effort reader on a loaded machine
    receives in one piece; 60k (1 MB) was lost at the transport whenever the suite ran before
    it. Linear decoding of many more bodies is tested without DDS
    (test_conversions.test_skeleton_cloud_of_many_bodies_decodes_linearly). Its own mapper and
    topics: the module's mapper shares its input with other publishers of the tests.
    """
    n = 8_000
    pts = np.zeros(n, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('body', '<u4'),
                             ('joint', '<u2')])
    pts['x'] = np.linspace(-0.9, 0.9, n)
    pts['body'] = np.arange(n)
    pts['joint'] = np.arange(n) % 32
    proc, log = _start_renamed(tmp_path, 'mapper_many', setup['scene'],
                               input_topic='/many/skeleton', output_topic='/many/occupancy')
    stats = {}
    sub = ros_node.create_subscription(String, '/mapper_many/stats',
                                       lambda m: stats.update(json.loads(m.data)), LATCHED_QOS)
    # reliable: a 1 MB sample is fragmented, best effort may lose a fragment
    pub = ros_node.create_publisher(PointCloud2, '/many/skeleton', COMMAND_QOS)
    small = skeletons_to_cloud({0: plausible_skeleton(np.random.default_rng(33), [0, 0, 0])},
                               'world', 2)
    try:
        assert spin_until(ros_node, lambda: bool(stats) and pub.get_subscription_count() > 0,
                          30.0), log.read_text()
        cloud = array_to_cloud(pts, 'world', 1)
        for _ in range(10):  # the best-effort reader may not have matched us yet: resend
            pub.publish(cloud)
            if spin_until(ros_node, lambda: stats['messages'] > 0, 10.0):
                break
        assert stats['messages'] > 0, (stats, log.read_text())
        assert spin_until(ros_node, lambda: stats['frames'] == n * stats['messages'],
                          90.0), stats
        # still responsive: a normal skeleton right after is mapped
        before = stats['messages']
        for _ in range(10):
            pub.publish(small)
            if spin_until(ros_node, lambda: stats['messages'] > before, 3.0):
                break
        assert spin_until(ros_node, lambda: stats['frames'] == n * before + 1
                          * (stats['messages'] - before), 10.0), stats
        assert stats['messages'] > before and proc.poll() is None, log.read_text()
    finally:
        ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(pub)
        assert stop_process(proc) == 0, log.read_text()


def test_skeletons_off_the_grid_are_counted_and_warned(setup, ros_node):
    """Bodies 5 m above the grid: joints counted outside, a warning, /diagnostics WARN."""
    from diagnostic_msgs.msg import DiagnosticArray
    from hacoll_ros.ros.qos import DIAGNOSTICS_QOS
    probe = setup['probe']
    _reset(ros_node, probe)
    diags = []
    sub = ros_node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: diags.extend(s for s in m.status if s.name.startswith('/occupancy_mapper:')),
        DIAGNOSTICS_QOS)
    rng = np.random.default_rng(21)
    try:
        frames0 = probe.stats['frames']
        for k in range(4):
            probe.send(skeletons_to_cloud({0: plausible_skeleton(rng, [0.0, 0.0, 5.0])},
                                          'world', k))
        assert spin_until(ros_node, lambda: probe.stats['frames'] == frames0 + 4, 5.0)
        joints = probe.stats['joints']
        assert joints['outside'] == 128 and joints['inside'] == 0, joints
        assert joints['outside_share'] == 1.0 and 'z [-1.00, 1.00]' in joints['grid'], joints
        # the WARN of the four frames (a status published while they were being taken, on a
        # loaded machine, already warns with the joints of the first ones)

        def warns():
            return [s for s in diags if s.level == b'\x01'
                    and 'most skeleton joints are outside the grid' in s.message
                    and {kv.key: kv.value for kv in s.values}.get('joints.outside') == '128']
        assert spin_until(ros_node, lambda: bool(warns()), 10.0), \
            ('no WARN with the 128 joints outside on /diagnostics within 10 s',
             [(s.message, {kv.key: kv.value for kv in s.values}.get('joints.outside'))
              for s in diags])
        warn = warns()[0]
        assert 'joints span x [' in warn.message and 'the grid x [-1.00, 1.00]' in warn.message
        assert 'skeleton joints of the last' in setup['log'].read_text()
    finally:
        ros_node.destroy_subscription(sub)
        _reset(ros_node, probe)
