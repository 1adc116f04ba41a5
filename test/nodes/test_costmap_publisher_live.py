"""costmap_publisher with the live_human layer, as a real process: human/skeleton in.

The node runs ``layers: [penetration, obstacles, live_human]``; the test publishes a person on
``/human/skeleton`` (as skeleton_ingest does: PointCloud2, SENSOR_QOS) and decodes the cost
maps that come back on ``/human/costmap_grid``. The expected map is computed in the test: the
static layers by ``build_cost_layers`` for the same H and scene, the live voxels by
``hacoll_ros.core.maps.layers.live_human.rasterize`` of a ``LiveHumans`` fed the same skeleton.
Before the node fed the layer, the published map never held the person (these tests fail).
A person leaves the map when the tracker's frames go on without them (empty frames); while
the tracker is silent (no frame at all) the last bodies stay drawn: who is there is unknown.
"""

import json
import time

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from hacoll_ros.core.maps.cost_layers import build_cost_layers, CostLayerOptions
from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions, LiveHumans, rasterize
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.ros.conversions import (array_to_cloud, cloud_to_array, occupancy_to_cloud,
                                        skeletons_to_cloud)
from hacoll_ros.ros.costmap_msg import grid_cloud_to_costmap, grid_description
from hacoll_ros.ros.qos import DIAGNOSTICS_QOS, LATCHED_QOS, SENSOR_QOS
from support.people import standing_person
from support.ros import (call_service, ros_node_fixture, set_parameters, spin_until, start_node,
                         stop_process, write_params)
from support.scenes import write_scene

LAYERS = ['penetration', 'obstacles', 'live_human']
STATIC = ['penetration', 'obstacles']
SEPARATION = 0.1
STALENESS = 1.0
LIVE_RATE = 2.0
LIVE_COST = 2.0                 # the layer's default cost, rule max


def _scene(tmp_path):
    return write_scene(tmp_path / 'scene.yaml', origin=[-1.0, -1.0, -1.0], upper=[1.0, 1.0, 1.0],
                       resolution=0.05, obstacles=[
                           {'type': 'box', 'name': 'table', 'center': [0.0, 0.0, -0.4],
                            'size': [0.8, 0.8, 0.1]}])


def _blob_H(grid, centre):
    d = np.linalg.norm(grid.centers() - np.asarray(centre), axis=-1)
    return np.where(d < 0.3, np.ceil(20 * (1 - d / 0.3)), 0).astype(np.int64)


def _person(x=0.45, y=0.3):
    return standing_person([x, y, -1.0], [0.0, 0.0], [0.0, 0.0, 0.0], reach=0.5)


class Probe:
    def __init__(self, node):
        self.node = node
        self.skeleton = node.create_publisher(PointCloud2, '/human/skeleton', SENSOR_QOS)
        self.occupancy = node.create_publisher(PointCloud2, '/human/occupancy', LATCHED_QOS)
        self.costmaps = []
        self.stats = None
        self.diagnostics = []
        self._subs = [
            node.create_subscription(PointCloud2, '/human/costmap_grid', self.costmaps.append,
                                     LATCHED_QOS),
            node.create_subscription(String, '/costmap_publisher/stats', self._on_stats,
                                     LATCHED_QOS),
            node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                     DIAGNOSTICS_QOS),
        ]

    def _on_stats(self, msg):
        self.stats = json.loads(msg.data)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if 'costmap_publisher' in status.name:
                self.diagnostics.append((status.level, status.message,
                                         {kv.key: kv.value for kv in status.values}))

    def publish(self, skel, frame='world'):
        stamp = self.node.get_clock().now().to_msg()
        self.skeleton.publish(skeletons_to_cloud({3: skel}, frame, stamp))

    def publish_empty(self):
        """One frame of a live tracker that sees nobody."""
        stamp = self.node.get_clock().now().to_msg()
        self.skeleton.publish(skeletons_to_cloud({}, 'world', stamp))

    def latest(self):
        return grid_cloud_to_costmap(self.costmaps[-1]).values

    def skeletons(self):
        return self.stats['skeletons']


def set_params(node, **values):
    return set_parameters(node, 'costmap_publisher', values, timeout=15.0, wait_timeout=10.0)


ros_node = ros_node_fixture('test_costmap_publisher_live')


@pytest.fixture(scope='module')
def setup(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('costmap_live')
    scene_path = _scene(tmp)
    params = write_params(tmp, 'costmap_publisher', {
        'scene_file': str(scene_path), 'layers': LAYERS, 'log_throttle': 0.5,
        'separation_distance': SEPARATION, 'staleness_timeout': STALENESS,
        'live_rate': LIVE_RATE, 'diagnostics_period': 0.5})
    log = tmp / 'node.log'
    proc = start_node('costmap_publisher', params_file=params, log_path=log)
    probe = Probe(ros_node)
    ok = spin_until(ros_node, lambda: probe.stats is not None and probe.costmaps
                    and probe.occupancy.get_subscription_count() > 0
                    and probe.skeleton.get_subscription_count() > 0, 30.0)
    assert ok, f'node did not come up:\n{log.read_text()}'
    scene = Scene.load(scene_path)
    H = _blob_H(scene.grid, [0.3, 0.2, -0.1])
    n0 = len(probe.costmaps)
    probe.occupancy.publish(occupancy_to_cloud(H, scene.grid))
    assert spin_until(ros_node, lambda: len(probe.costmaps) > n0, 15.0), log.read_text()
    # the stats after that build (published after the map): the test's baseline counters
    assert spin_until(ros_node, lambda: probe.stats['received'] == 1, 10.0)
    static = build_cost_layers(H, scene.grid, scene.obstacles,
                               CostLayerOptions(layers=STATIC)).cost_map().values
    assert np.array_equal(probe.latest(), static.astype(np.float32))
    yield {'probe': probe, 'scene': scene, 'log': log, 'static': static}
    assert proc.poll() is None, f'node died:\n{log.read_text()}'
    assert stop_process(proc) == 0, log.read_text()


def _expected(scene, static, skel, separation=SEPARATION):
    """The static map, and LIVE_COST (rule max) within radius + C of the person's links."""
    humans = LiveHumans(LiveHumanOptions(separation_distance=separation))
    humans.update({3: skel}, 0.0, 0.0)                     # at rest: d_p = C
    _, known = rasterize(humans, scene.grid, LIVE_COST)
    assert known.sum() > 500 and not known.all()
    return np.where(known, np.maximum(static, LIVE_COST), static), known


def _shows(probe, expected):
    return bool(probe.costmaps) and np.array_equal(probe.latest(), expected.astype(np.float32))


def test_person_appears_at_the_right_voxels_and_goes_stale(setup, ros_node):
    probe, scene, static = setup['probe'], setup['scene'], setup['static']
    assert probe.stats['live_layer'] is True
    # nobody from an earlier test is still live (their going stale would be counted here)
    assert spin_until(ros_node, lambda: probe.skeletons()['bodies'] == 0, 10.0), \
        probe.skeletons()
    before = dict(probe.stats['layer_updates'])
    builds0 = probe.stats['live_builds']
    stale0 = probe.skeletons()['dropped_stale']
    # a person walks in (2 cm per frame, ~30 Hz), then stands still
    t0 = time.monotonic()
    for i in range(45):
        probe.publish(_person(x=0.9 - 0.01 * i))
        spin_until(ros_node, lambda: False, 1.0 / 30.0)
    final = _person(x=0.9 - 0.01 * 44)
    expected, known = _expected(scene, static, final)

    def still():
        probe.publish(final)
        spin_until(ros_node, lambda: False, 1.0 / 30.0)
        return _shows(probe, expected)
    assert spin_until(ros_node, still, 30.0), setup['log'].read_text()
    elapsed = time.monotonic() - t0
    cm = probe.latest()
    assert np.all(cm[known] == np.float32(LIVE_COST)) and not np.array_equal(expected, static)
    # the voxels just outside radius + C keep the static cost
    np.testing.assert_array_equal(cm[~known], static[~known].astype(np.float32))
    assert grid_description(probe.costmaps[-1])['layers'] == ','.join(LAYERS)

    assert spin_until(ros_node, lambda: probe.stats['live_builds'] > builds0
                      and probe.stats['skeletons']['bodies'] == 1, 10.0)
    builds = probe.stats['live_builds'] - builds0
    # rate limit: one live rebuild per 1 / live_rate s at most (the walk changed every frame)
    assert builds <= elapsed * LIVE_RATE + 2, (builds, elapsed)
    assert probe.skeletons()['accepted'] > builds
    # only the live layer was recomputed: the layers of H and of the scene are cached
    now = probe.stats['layer_updates']
    assert (now['penetration'], now['obstacles']) == (before['penetration'],
                                                      before['obstacles'])
    assert now['live_human'] - before['live_human'] >= builds

    # seen for longer than staleness_timeout: kept (the timeout runs from the last frame)
    n_maps = len(probe.costmaps)
    t_seen = time.monotonic()
    while time.monotonic() - t_seen < 1.5 * STALENESS:
        still()
    assert probe.skeletons()['dropped_stale'] == stale0 and _shows(probe, expected)
    assert len(probe.costmaps) == n_maps           # standing still: the map is not rebuilt
    assert probe.skeletons()['tracking'] == 'ok'
    # the tracker goes silent (no frame at all): unknown, not empty; the person stays drawn
    diag0 = len(probe.diagnostics)
    assert spin_until(ros_node, lambda: probe.skeletons()['tracking'] == 'silent', 10.0)
    assert spin_until(ros_node, lambda: any(
        level == DiagnosticStatus.WARN and 'tracker is silent' in text
        and values.get('skeletons.tracking') == 'silent'
        for level, text, values in probe.diagnostics[diag0:]), 10.0), probe.diagnostics[-1:]
    assert probe.skeletons()['since_frame_s'] > STALENESS
    assert _shows(probe, expected) and probe.skeletons()['dropped_stale'] == stale0
    assert probe.skeletons()['bodies'] == 1
    # frames again, without the person: dropped (they were unseen for longer than
    # staleness_timeout), the map republished without them
    silences0 = probe.skeletons()['silences']

    def empty_shows_static():
        probe.publish_empty()
        spin_until(ros_node, lambda: False, 1.0 / 30.0)
        return _shows(probe, static)
    assert spin_until(ros_node, empty_shows_static, 30.0), setup['log'].read_text()
    assert spin_until(ros_node, lambda: probe.skeletons()['dropped_stale'] == stale0 + 1
                      and probe.skeletons()['bodies'] == 0
                      and probe.skeletons()['tracking'] == 'ok'
                      and probe.skeletons()['silences'] == silences0 + 1, 10.0)


def test_separation_distance_at_run_time_redraws_the_bodies(setup, ros_node):
    probe, scene, static = setup['probe'], setup['scene'], setup['static']
    person = _person(x=0.1, y=-0.6)
    narrow, _ = _expected(scene, static, person)
    wide, known = _expected(scene, static, person, separation=0.2)
    assert known.sum() > np.count_nonzero(narrow != static)

    def shows(expected):
        def check():
            probe.publish(person)
            spin_until(ros_node, lambda: False, 0.05)
            return _shows(probe, expected)
        return check
    assert spin_until(ros_node, shows(narrow), 30.0), setup['log'].read_text()
    updates = dict(probe.stats['layer_updates'])
    result, = set_params(ros_node, separation_distance=0.2)
    assert result.successful, result.reason
    try:
        assert spin_until(ros_node, shows(wide), 30.0), setup['log'].read_text()
        assert probe.stats['layer_updates']['penetration'] == updates['penetration']
    finally:
        result, = set_params(ros_node, separation_distance=SEPARATION)
        assert result.successful, result.reason
    assert spin_until(ros_node, shows(narrow), 30.0)
    # the tracker sees nobody: gone stale
    assert spin_until(ros_node, lambda: probe.publish_empty() or _shows(probe, static), 30.0)


def _bad_frames(skel):
    good = skeletons_to_cloud({3: skel}, 'world')
    wrong_frame = skeletons_to_cloud({3: skel}, 'camera_link')
    truncated = skeletons_to_cloud({3: skel}, 'world')
    truncated.data = bytes(truncated.data)[:-7]
    no_joint = array_to_cloud(cloud_to_array(good)[['x', 'y', 'z', 'body']], 'world')
    arr = cloud_to_array(good)
    arr['x'][2] = np.inf
    non_finite = array_to_cloud(arr, 'world')
    bad_stamp = skeletons_to_cloud({3: skel}, 'world')
    bad_stamp.header.stamp.sec, bad_stamp.header.stamp.nanosec = 5, 1_000_000_000
    # well formed, but not now: a person of the past, of the future, or unstamped
    now = time.time_ns()
    old = skeletons_to_cloud({3: skel}, 'world', now - 100 * 10**9)
    future = skeletons_to_cloud({3: skel}, 'world', now + 100 * 10**9)
    zero = skeletons_to_cloud({3: skel}, 'world')
    return [(wrong_frame, 'wrong_frame'), (truncated, 'malformed'), (no_joint, 'malformed'),
            (non_finite, 'malformed'), (bad_stamp, 'invalid_stamp'), (old, 'too_old'),
            (future, 'future_stamp'), (zero, 'zero_stamp')]


def test_bad_frames_counted_and_ignored_bodies_kept(setup, ros_node):
    probe, scene, static = setup['probe'], setup['scene'], setup['static']
    result, = set_params(ros_node, staleness_timeout=120.0)
    assert result.successful, result.reason
    try:
        good = _person(x=0.3, y=-0.5)
        expected, _ = _expected(scene, static, good)

        def shown():
            probe.publish(good)
            spin_until(ros_node, lambda: False, 0.1)
            return _shows(probe, expected)
        assert spin_until(ros_node, shown, 30.0), setup['log'].read_text()
        assert spin_until(ros_node, lambda: probe.skeletons()['bodies'] == 1, 10.0)
        n_maps, builds = len(probe.costmaps), probe.stats['live_builds']
        before = dict(probe.skeletons()['rejected_by'])
        diag0 = len(probe.diagnostics)
        # the wrong-frame body stands elsewhere: drawn, it would change the map
        moved = _person(x=-0.5, y=0.5)
        want, sent = dict(before), dict(before)
        for msg, code in _bad_frames(moved):
            want[code] += 1

            def counted(msg=msg, code=code):    # best effort: send again if it was lost
                probe.skeleton.publish(msg)
                sent[code] += 1
                return spin_until(ros_node, lambda: probe.skeletons()['rejected_by'][code]
                                  >= want[code], 3.0)
            assert spin_until(ros_node, counted, 20.0), (code, setup['log'].read_text())
        spin_until(ros_node, lambda: False, 1.5 / LIVE_RATE)
        got = probe.skeletons()['rejected_by']
        assert all(want[k] <= got[k] <= sent[k] for k in want), (got, want, sent)
        assert sum(got.values()) == probe.skeletons()['rejected']
        assert 'skeleton refused' in probe.skeletons()['last_reason']
        assert len(probe.costmaps) == n_maps and probe.stats['live_builds'] == builds
        assert _shows(probe, expected)                  # the last good body is kept
        assert probe.skeletons()['bodies'] == 1

        def diagnosed():
            return any(level == DiagnosticStatus.WARN and 'skeleton frame(s) refused' in text
                       and int(values.get('skeletons.rejected_by.wrong_frame', -1))
                       >= want['wrong_frame']
                       and int(values.get('skeletons.rejected_by.too_old', -1))
                       >= want['too_old']
                       for level, text, values in probe.diagnostics[diag0:])
        assert spin_until(ros_node, diagnosed, 10.0), probe.diagnostics[diag0:]
    finally:
        result, = set_params(ros_node, staleness_timeout=STALENESS)
        assert result.successful, result.reason
    # the body was last seen long before the restored timeout: dropped with the next frame,
    # the map without it
    assert spin_until(ros_node, lambda: probe.publish_empty() or _shows(probe, static), 15.0)


def test_layers_without_live_human_do_not_subscribe(setup, ros_node):
    probe, static = setup['probe'], setup['static']
    result, = set_params(ros_node, layers=STATIC)
    assert result.successful, result.reason
    try:
        assert spin_until(ros_node, lambda: probe.skeleton.get_subscription_count() == 0
                          and probe.stats['live_layer'] is False, 15.0)
        received = probe.skeletons()['received']
        for _ in range(10):
            probe.publish(_person())
            spin_until(ros_node, lambda: False, 0.05)
        spin_until(ros_node, lambda: False, 0.5)
        assert probe.skeletons()['received'] == received
        assert _shows(probe, static)
    finally:
        result, = set_params(ros_node, layers=LAYERS)
        assert result.successful, result.reason
    assert spin_until(ros_node, lambda: probe.skeleton.get_subscription_count() > 0
                      and probe.stats['live_layer'] is True, 15.0)


def _transition(node, transition_id):
    req = ChangeState.Request()
    req.transition.id = transition_id
    return call_service(node, ChangeState, '/costmap_publisher/change_state', req, 30.0).success


def test_bodies_taken_while_inactive_and_released_on_cleanup(setup, ros_node):
    probe, scene, static = setup['probe'], setup['scene'], setup['static']
    person = _person(x=-0.3, y=0.4)
    expected, _ = _expected(scene, static, person)
    assert _transition(ros_node, Transition.TRANSITION_DEACTIVATE)
    n_maps = len(probe.costmaps)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:                  # seen while inactive: not published
        probe.publish(person)
        spin_until(ros_node, lambda: False, 0.05)
    assert len(probe.costmaps) == n_maps
    assert spin_until(ros_node, lambda: probe.skeletons()['bodies'] == 1, 10.0)
    probe.publish(person)
    assert _transition(ros_node, Transition.TRANSITION_ACTIVATE)
    # the map of the bodies taken while inactive, at activation
    assert spin_until(ros_node, lambda: _shows(probe, expected), 15.0), setup['log'].read_text()
    assert _transition(ros_node, Transition.TRANSITION_DEACTIVATE)
    assert _transition(ros_node, Transition.TRANSITION_CLEANUP)
    assert spin_until(ros_node, lambda: probe.skeleton.get_subscription_count() == 0, 15.0)
    assert _transition(ros_node, Transition.TRANSITION_CONFIGURE)
    assert _transition(ros_node, Transition.TRANSITION_ACTIVATE)
    assert spin_until(ros_node, lambda: probe.skeleton.get_subscription_count() > 0, 15.0)
    # cleanup forgot the bodies: the map of H (latched, taken again) without the person
    assert spin_until(ros_node, lambda: _shows(probe, static), 15.0), setup['log'].read_text()
    assert spin_until(ros_node, lambda: probe.skeletons()['bodies'] == 0, 10.0)
    # ... and a person published now is drawn again
    assert spin_until(ros_node, lambda: probe.publish(person) or _shows(probe, expected), 15.0)


def test_bad_live_parameters_refused(setup, ros_node):
    cases = {'live_rate': (0.0, '> 0'), 'separation_distance': (-0.1, '>= 0'),
             'prediction_horizon': (float('nan'), 'prediction_horizon'),
             'staleness_timeout': (0.0, '> 0'), 'max_human_speed': (-1.0, '> 0')}
    for name, (value, words) in cases.items():
        result, = set_params(ros_node, **{name: value})
        assert not result.successful, name
        assert words in result.reason or name in result.reason, (name, result.reason)


def test_stamps_are_judged_by_the_node_clock_with_use_sim_time(tmp_path, ros_node):
    """use_sim_time, a /clock from 1000 s on: a frame stamped then is now; wall time is not."""
    params = tmp_path / 'simtime.yaml'
    params.write_text(yaml.safe_dump({'/**/costmap_publisher': {'ros__parameters': {
        'scene_file': str(_scene(tmp_path)), 'layers': LAYERS, 'use_sim_time': True}}}))
    log = tmp_path / 'simtime.log'
    proc = start_node('costmap_publisher', '-r', '__ns:=/simtime', params_file=params,
                      log_path=log)
    wall0 = time.monotonic()

    def sim_ns():               # a replayed clock: 1000 s at the start, advancing (timers run)
        return 1000 * 10**9 + int((time.monotonic() - wall0) * 1e9)
    clock = ros_node.create_publisher(Clock, '/clock', 10)
    skeleton = ros_node.create_publisher(PointCloud2, '/simtime/human/skeleton', SENSOR_QOS)
    stats = {}
    sub = ros_node.create_subscription(String, '/simtime/costmap_publisher/stats',
                                       lambda m: stats.update(json.loads(m.data)), LATCHED_QOS)

    def tick():                 # one reading: sec and nanosec of the same instant
        now = sim_ns()
        clock.publish(Clock(clock=Time(sec=now // 10**9, nanosec=now % 10**9)))
    timer = ros_node.create_timer(0.02, tick)
    try:
        assert spin_until(ros_node, lambda: bool(stats) and skeleton.get_subscription_count()
                          > 0, 30.0), log.read_text()
        person = {3: _person()}
        cases = ((lambda: sim_ns() - 10**8, 'accepted'), (time.time_ns, 'future_stamp'),
                 (lambda: sim_ns() - 100 * 10**9, 'too_old'))
        for stamp, what in cases:
            before = (stats['skeletons']['accepted'] if what == 'accepted'
                      else stats['skeletons']['rejected_by'][what])

            def counted(stamp=stamp, what=what, before=before):
                skeleton.publish(skeletons_to_cloud(person, 'world', stamp()))
                spin_until(ros_node, lambda: False, 0.1)
                sk = stats['skeletons']
                return (sk['accepted'] if what == 'accepted' else sk['rejected_by'][what]) \
                    > before
            assert spin_until(ros_node, counted, 20.0), (what, stats.get('skeletons'),
                                                         log.read_text()[-2000:])
    finally:
        ros_node.destroy_timer(timer)
        ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(clock)
        ros_node.destroy_publisher(skeleton)
        assert stop_process(proc) == 0, log.read_text()
