"""Namespaces and remapping: two pipelines side by side on one domain, and a remapped topic.

Two cells (``/cell_a`` and ``/cell_b``) each run skeleton_ingest + occupancy_mapper +
costmap_publisher, started only with ``--ros-args -r __ns:=/cell_x`` (no topic parameter).
Skeletons go to ``/cell_a`` only: cell A's map fills, cell B's stays empty, and every
endpoint of a cell's topics belongs to that cell's nodes.
"""

import json
import time

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.ros.conversions import cloud_to_occupancy, cloud_to_skeletons
from hacoll_ros.ros.qos import LATCHED_QOS, SENSOR_QOS
from support.markers import marker_array
from support.ros import ros_node_fixture, spin_until, start_node, stop_process
from support.scenes import write_scene
from support.skeletons import plausible_skeleton

CELLS = ('cell_a', 'cell_b')
PIPELINE = ('skeleton_ingest', 'occupancy_mapper', 'costmap_publisher')
TOPICS = ('body_tracking_data', 'human/skeleton', 'human/occupancy', 'human/costmap_grid',
          'human/costmap_cloud')
FAST = {'skeleton_ingest': ['-p', 'stats_period:=0.1'],
        'occupancy_mapper': ['-p', 'publish_rate:=20.0'],
        'costmap_publisher': []}

ros_node = ros_node_fixture('test_namespaces')


class Cell:
    """The test's endpoints in one cell's namespace."""

    def __init__(self, node, ns):
        self.ns = ns
        self.markers = node.create_publisher(MarkerArray, f'/{ns}/body_tracking_data',
                                             SENSOR_QOS)
        self.stats = {}
        self.occupancy = []
        self._subs = [node.create_subscription(PointCloud2, f'/{ns}/human/occupancy',
                                               self.occupancy.append, LATCHED_QOS)]
        for name in PIPELINE:
            self._subs.append(node.create_subscription(
                String, f'/{ns}/{name}/stats',
                lambda m, n=name: self.stats.__setitem__(n, json.loads(m.data)), LATCHED_QOS))

    def up(self):
        # up: every node's counters in, the first occupancy and the first cost map built (a
        # snapshot of the counts taken before that build would see it as new)
        return (len(self.stats) == len(PIPELINE) and self.occupancy
                and self.stats['costmap_publisher'].get('builds', 0) >= 1
                and self.markers.get_subscription_count() > 0)


@pytest.fixture(scope='module')
def cells(tmp_path_factory, ros_node):
    tmp = tmp_path_factory.mktemp('namespaces')
    scene = write_scene(tmp / 'scene.yaml', origin=[-1.0, -1.0, -1.0], upper=[1.0, 1.0, 1.0],
                        resolution=0.1)
    procs, logs = [], []
    for ns in CELLS:
        for name in PIPELINE:
            log = tmp / f'{ns}_{name}.log'
            procs.append(start_node(name, '-r', f'__ns:=/{ns}', '-p', f'scene_file:={scene}',
                                    *FAST[name], log_path=log))
            logs.append(log)
    probes = {ns: Cell(ros_node, ns) for ns in CELLS}

    def dump():
        return '\n'.join(f'--- {log.name}\n{log.read_text()}' for log in logs)

    assert spin_until(ros_node, lambda: all(c.up() for c in probes.values()), 60.0), dump()
    yield probes, dump, Scene.load(scene).grid
    for proc in procs:
        assert proc.poll() is None, dump()
    for proc in procs:
        assert stop_process(proc) == 0, dump()


def _endpoints(node, topic):
    return (node.get_publishers_info_by_topic(topic)
            + node.get_subscriptions_info_by_topic(topic))


def _known(node):
    """True once every endpoint of the cells' topics has its node's name (graph discovered).

    DDS can show an endpoint before the participant's node names arrive; such an endpoint is
    reported as ``_NODE_NAMESPACE_UNKNOWN_`` / ``_NODE_NAME_UNKNOWN_`` for a moment.
    """
    names = [f'/{ns}/{topic}' for ns in ('',) + CELLS for topic in TOPICS]
    return all(not i.node_name.startswith('_NODE_NAME_UNKNOWN')
               for name in names for i in _endpoints(node, name.replace('//', '/')))


def test_each_cell_has_its_own_topics_and_nothing_at_the_root(cells, ros_node):
    probes, dump, _ = cells
    assert spin_until(ros_node, lambda: _known(ros_node), 20.0)
    names = {name for name, _ in ros_node.get_topic_names_and_types()}
    for ns in CELLS:
        for topic in TOPICS:
            assert f'/{ns}/{topic}' in names, (ns, topic, sorted(names))
        for name in PIPELINE:
            assert f'/{ns}/{name}/stats' in names
    # No cell node has an endpoint on the root names (other runs may use the root namespace).
    cell_namespaces = {f'/{ns}' for ns in CELLS}
    for topic in TOPICS:
        infos = _endpoints(ros_node, f'/{topic}')
        assert not [i for i in infos if i.node_namespace in cell_namespaces], topic
    # Every endpoint of a cell's pipeline topics is a node of that cell (or this test).
    for ns in CELLS:
        for topic in TOPICS:
            infos = _endpoints(ros_node, f'/{ns}/{topic}')
            assert infos, topic
            for info in infos:
                assert info.node_namespace == f'/{ns}' or info.node_name == ros_node.get_name(), \
                    (ns, topic, info.node_namespace, info.node_name)


def test_skeletons_fed_to_one_cell_stay_in_that_cell(cells, ros_node):
    probes, dump, grid = cells
    a, b = probes['cell_a'], probes['cell_b']
    builds_b = b.stats['costmap_publisher']['builds']
    rng = np.random.default_rng(7)
    # Warm-up: cell A's ingest -> mapper link is matched once a frame got through (a frame
    # published before the mapper's reader matched the ingest's writer is gone: best effort,
    # volatile). A's counts are then judged against what the warm-up left (>=: ~/stats comes
    # once a second, the snapshot may be older than the counts); cell B's must stay zero.
    warm = plausible_skeleton(rng, [0.0, 0.0, 0.0])
    deadline, sent = time.monotonic() + 30.0, 0
    while a.stats['occupancy_mapper']['frames'] == 0:
        assert time.monotonic() < deadline, 'cell A mapped no warm-up frame in 30 s\n' + dump()
        sent += 1
        a.markers.publish(marker_array({50: warm}, 'world', sent * 100_000_000))
        spin_until(ros_node, lambda: a.stats['occupancy_mapper']['frames'] > 0, 0.2)
    base = {node: dict(a.stats[node]) for node in ('skeleton_ingest', 'occupancy_mapper')}
    n = 5
    for k in range(n):
        skel = plausible_skeleton(rng, [0.1 * k - 0.2, 0.0, 0.0])
        a.markers.publish(marker_array({k + 1: skel}, 'world', (k + 10) * 10_000_000_000))
        spin_until(ros_node, lambda: False, 0.05)
    assert spin_until(ros_node, lambda: a.stats['occupancy_mapper']['frames']
                      >= base['occupancy_mapper']['frames'] + n, 30.0), \
        json.dumps(a.stats) + dump()
    assert spin_until(ros_node, lambda: a.occupancy
                      and cloud_to_occupancy(a.occupancy[-1], grid).sum() > 0, 30.0)
    assert spin_until(ros_node, lambda: a.stats['costmap_publisher']['builds'] >= 2, 30.0)
    spin_until(ros_node, lambda: False, 1.0)        # let anything that crossed arrive

    for node, key in (('skeleton_ingest', 'messages'), ('skeleton_ingest', 'published'),
                      ('occupancy_mapper', 'messages')):
        assert a.stats[node][key] >= base[node][key] + n, (node, key, base[node], a.stats[node])
    # Cell B saw nothing: no input, no skeleton, an empty map, no rebuilt cost map.
    assert b.stats['skeleton_ingest']['messages'] == 0
    assert b.stats['skeleton_ingest']['published'] == 0
    assert b.stats['occupancy_mapper']['messages'] == 0
    assert b.stats['occupancy_mapper']['frames'] == 0
    assert all(msg.width == 0 for msg in b.occupancy), [m.width for m in b.occupancy]
    assert b.stats['costmap_publisher']['builds'] == builds_b
    assert cloud_to_occupancy(b.occupancy[-1], grid).sum() == 0


def test_remap_rule_and_deprecated_parameter_move_the_output(tmp_path, ros_node):
    """``-r human/skeleton:=/other/skel`` remaps; ``output_topic`` still works, with a warning."""
    scene = write_scene(tmp_path / 'scene.yaml', origin=[-1.0, -1.0, -1.0],
                        upper=[1.0, 1.0, 1.0], resolution=0.1)
    got = {'/other/skel': [], '/old/skel': [], '/human/skeleton': []}
    subs = [ros_node.create_subscription(PointCloud2, t, got[t].append, SENSOR_QOS)
            for t in got]
    markers = ros_node.create_publisher(MarkerArray, '/remap_in', SENSOR_QOS)
    common = ['-p', f'scene_file:={scene}', '-r', 'body_tracking_data:=/remap_in']
    logs = [tmp_path / 'remapped.log', tmp_path / 'deprecated.log']
    procs = [start_node('skeleton_ingest', '-r', '__node:=ingest_remapped',
                        '-r', 'human/skeleton:=/other/skel', *common, log_path=logs[0]),
             start_node('skeleton_ingest', '-r', '__node:=ingest_deprecated',
                        '-p', 'output_topic:=/old/skel', *common, log_path=logs[1])]
    try:
        assert spin_until(ros_node, lambda: markers.get_subscription_count() == 2
                          and subs[0].get_publisher_count() == 1
                          and subs[1].get_publisher_count() == 1, 60.0), \
            '\n'.join(log.read_text() for log in logs)
        skel = plausible_skeleton(np.random.default_rng(3), [0.0, 0.0, 0.0])
        # best effort: a frame sent before both nodes' readers matched this writer is lost
        # (once, 3 frames 0.1 s apart reached neither in a loaded CI run): send until both
        # outputs showed one, at most 20 s
        deadline = time.monotonic() + 20.0
        k = 0
        while not (got['/other/skel'] and got['/old/skel']) and time.monotonic() < deadline:
            k += 1
            markers.publish(marker_array({0: skel}, 'world', k * 1_000_000_000))
            spin_until(ros_node, lambda: bool(got['/other/skel'] and got['/old/skel']), 0.1)
        assert got['/other/skel'] and got['/old/skel'], (
            f'{k} frames sent in 20 s: /other/skel got {len(got["/other/skel"])}, /old/skel '
            f'{len(got["/old/skel"])}\n' + '\n'.join(log.read_text() for log in logs))
        spin_until(ros_node, lambda: False, 0.5)
        np.testing.assert_allclose(cloud_to_skeletons(got['/other/skel'][-1])[0], skel,
                                   atol=1e-6)
        assert got['/human/skeleton'] == []
        assert ros_node.count_publishers('/human/skeleton') == 0
        text = logs[1].read_text()
        assert 'parameter output_topic is deprecated' in text, text
        assert '-r human/skeleton:=/old/skel' in text, text
        assert 'deprecated' not in logs[0].read_text()
    finally:
        for proc in procs:
            assert stop_process(proc) == 0
        for sub in subs:
            ros_node.destroy_subscription(sub)
        ros_node.destroy_publisher(markers)


def test_bundled_parameter_files_apply_in_a_namespace(tmp_path, ros_node):
    """config/<node>.yaml is keyed ``/**/<node>``: it still configures a namespaced node."""
    import yaml
    from support.ros import get_parameter, REPO
    data = yaml.safe_load((REPO / 'config' / 'occupancy_mapper.yaml').read_text())
    assert list(data) == ['/**/occupancy_mapper']
    data['/**/occupancy_mapper']['ros__parameters']['max_batch_frames'] = 77
    params = tmp_path / 'occupancy_mapper.yaml'
    params.write_text(yaml.safe_dump(data))
    log = tmp_path / 'node.log'
    scene = write_scene(tmp_path / 'scene.yaml', origin=[-1.0, -1.0, -1.0],
                        upper=[1.0, 1.0, 1.0], resolution=0.1)
    proc = start_node('occupancy_mapper', '-r', '__ns:=/cell_c', '-p', f'scene_file:={scene}',
                      params_file=params, log_path=log)
    try:
        assert get_parameter(ros_node, 'cell_c/occupancy_mapper', 'max_batch_frames',
                             wait_timeout=60.0) == 77, log.read_text()
    finally:
        assert stop_process(proc) == 0, log.read_text()


def test_recorder_in_a_namespace_records_that_namespace_only(tmp_path, ros_node):
    """The default ``topics`` (``human/*``, ...) are relative: /cell_r/human/* only."""
    import signal
    from hacoll_ros.io.bags import read_messages
    out = tmp_path / 'sessions'
    log = tmp_path / 'recorder.log'
    inside, outside = '/cell_r/human/ns_probe', '/human/ns_probe'
    pubs = {t: ros_node.create_publisher(String, t, LATCHED_QOS) for t in (inside, outside)}
    status = []
    sub = ros_node.create_subscription(String, '/cell_r/session_recorder/status',
                                       lambda m: status.append(json.loads(m.data)), LATCHED_QOS)
    proc = start_node('session_recorder', '-r', '__ns:=/cell_r', '-p', f'output_dir:={out}',
                      '-p', 'discovery_period:=0.2', '-p', 'status_period:=0.2', log_path=log)
    try:
        assert spin_until(ros_node, lambda: pubs[inside].get_subscription_count() > 0, 60.0), \
            log.read_text()
        for k in range(3):
            for topic, pub in pubs.items():
                pub.publish(String(data=f'{topic} {k}'))
            spin_until(ros_node, lambda: False, 0.1)
        assert spin_until(ros_node, lambda: status and status[-1]['topics'].get(inside) == 3,
                          30.0), (status[-1:], log.read_text())
        assert pubs[outside].get_subscription_count() == 0
    finally:
        assert stop_process(proc, signal.SIGINT) == 0, log.read_text()
        ros_node.destroy_subscription(sub)
    (bag,) = list(out.iterdir())
    msgs = list(read_messages(bag))
    assert {m.topic for m in msgs} == {inside}, sorted({m.topic for m in msgs})
    assert [m.msg.data for m in msgs] == [f'{inside} {k}' for k in range(3)]
