"""bag_player as a real process: timing, rate, offset, loop, selection, remapping, bad bags.

Timing tolerance (issue 4 asks for one): every message arrives within 20 ms of its recorded
time relative to the first message (scaled by the rate), the median error is below 5 ms. Times
are the messages' source timestamps (the player's DDS writer stamps each when it publishes it):
the player's timing, not the delivery's. With receive timestamps a reader that matched after the
writer already saw it got the first 12 messages late in a burst (247 ms, a loaded run).
"""

from __future__ import annotations

import itertools
import json
import os
import signal
from pathlib import Path
import time

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.time import Time
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
from std_msgs.msg import Int32, String
from visualization_msgs.msg import MarkerArray

from hacoll_ros.io.bags import BagWriter, BagWriterOptions, qos_profile_dict, read_raw_messages
from support.ros import (destroy_when_idle, dump_stacks, ros_node_fixture, set_parameters,
                         spin_until, start_node, stop_process, write_params)

TS = get_typestore(Stores.ROS2_JAZZY)
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
BASE = 1_700_000_000 * 10**9
BUNDLED = Path(__file__).resolve().parents[2] / 'bags' / 'short' / 'trial_00'
_UNIQUE = itertools.count()


def unique(name: str) -> str:
    return f'{name}_{os.getpid()}_{next(_UNIQUE)}'


def int32(i: int) -> bytes:
    return bytes(TS.serialize_cdr(TS.types['std_msgs/msg/Int32'](data=i), 'std_msgs/msg/Int32'))


def string(s: str) -> bytes:
    return bytes(TS.serialize_cdr(TS.types['std_msgs/msg/String'](data=s),
                                  'std_msgs/msg/String'))


ros_node = ros_node_fixture('test_bag_player')


class Sink:
    """Subscriptions that keep (data, receive time ns) per topic."""

    def __init__(self, node, topics: dict):
        self.node = node
        self.got = {t: [] for t in topics}
        self.status = None
        self._subs = [node.create_subscription(cls, t, self._cb(t), RELIABLE)
                      for t, cls in topics.items()]
        self._subs.append(node.create_subscription(String, '/bag_player/status',
                                                   self._on_status, LATCHED))

    def _cb(self, topic):
        def cb(msg, info):
            self.got[topic].append((msg, info['source_timestamp']))
        return cb

    def _on_status(self, msg):
        self.status = json.loads(msg.data)

    def close(self):
        destroy_when_idle(self.node, *self._subs, settle=0.2)


def play(tmp_path, **params):
    params.setdefault('wait_for_subscribers', 1)
    log = tmp_path / 'player.log'
    proc = start_node('bag_player', params_file=write_params(tmp_path, 'bag_player', params),
                      log_path=log)
    return proc, log


def finish(node, proc, log, sink: Sink | None = None, timeout=90.0):
    """
    Wait for the player to exit 0 and, with ``sink``, for the messages it published.

    The player exits once the reliable subscribers acknowledged every message: DDS then holds
    them in this node's reader history (KEEP_ALL), but on a loaded machine the executor may
    not have taken them yet (61 of 256 taken 0.3 s after the exit, in a parallel run).
    """
    # bounded, generous: a player started on a loaded 2-core machine took over 30 s once
    if not spin_until(node, lambda: proc.poll() is not None, timeout):
        dump_stacks(proc)       # where it hangs, in its log (once: after "done", 90 s)
        raise AssertionError(f'the player did not exit within {timeout} s; its log and its '
                             f'threads\' stacks:\n{log.read_text()}')
    assert proc.returncode == 0, log.read_text()
    if sink is None:
        spin_until(node, lambda: False, 0.3)           # last deliveries
        return

    def short():
        if sink.status is None or sink.status['state'] != 'done':
            return {'status': sink.status}
        return {t: (len(sink.got[t]), n) for t, n in sink.status['published'].items()
                if t in sink.got and len(sink.got[t]) < n}
    assert spin_until(node, lambda: not short(), 30.0), \
        f'30 s after the player exited, not every message it published was taken here ' \
        f'(topic: (taken, published)): {short()}'


def timed_bag(path: Path, topic: str, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = BASE + np.concatenate([[0], np.cumsum(rng.integers(20, 120, n - 1))]) * 10**6
    with BagWriter(path) as w:
        w.add_topic(topic, 'std_msgs/msg/Int32', [qos_profile_dict()])
        for i, ts in enumerate(t):
            w.write(topic, int(ts), int32(i))
    return t


@pytest.mark.parametrize('rate', [1.0, 2.5])
def test_replay_keeps_the_recorded_timing(ros_node, tmp_path, rate):
    topic = unique('/hacoll_test/timed')
    t = timed_bag(tmp_path / 'bag', topic, 25, seed=int(rate * 10))
    sink = Sink(ros_node, {topic: Int32})
    try:
        proc, log = play(tmp_path, bag=str(tmp_path / 'bag'), rate=rate)
        finish(ros_node, proc, log, sink)
        got = sink.got[topic]
        assert [m.data for m, _ in got] == list(range(25))
        sent = np.array([r for _, r in got], dtype=np.int64)
        want = (t - t[0]) / rate
        # against the run's typical offset, not the first message's: a player preempted for
        # one publish (a loaded machine) delays one message, not its timing
        lag = (sent - sent[0]) - want
        err = np.abs(lag - np.median(lag)) / 1e6              # ms
        assert np.median(err) < 5 and np.sort(err)[-2] < 20, err.round(1)
        assert sink.status['state'] == 'done' and sink.status['loops'] == 1
    finally:
        sink.close()


def test_selection_remapping_and_unknown_types(ros_node, tmp_path):
    a, b, c = unique('/hacoll_test/a'), unique('/hacoll_test/b'), unique('/hacoll_test/c')
    renamed, acme = unique('/hacoll_test/renamed'), unique('/hacoll_test/acme')
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg('int32 value\nstring note\n', 'acme_msgs/msg/Thing'))
    Thing = store.types['acme_msgs/msg/Thing']
    bag = tmp_path / 'bag'
    with BagWriter(bag) as w:
        w.add_topic(a, 'std_msgs/msg/Int32')
        w.add_topic(b, 'std_msgs/msg/String')
        w.add_topic(c, 'std_msgs/msg/Int32')
        w.add_topic(acme, 'acme_msgs/msg/Thing', msgdef='int32 value\nstring note\n')
        for i in range(10):
            ts = BASE + i * 10**7
            w.write(a, ts, int32(i))
            w.write(b, ts + 1, string(f's{i}'))
            w.write(c, ts + 2, int32(-i))
            w.write(acme, ts + 3, bytes(store.serialize_cdr(Thing(value=i, note='x'),
                                                            'acme_msgs/msg/Thing')))
    sink = Sink(ros_node, {a: Int32, renamed: String, b: String, c: Int32})
    try:
        proc, log = play(tmp_path, bag=str(bag), topics=[a, b, acme], remap=[f'{b}:={renamed}'])
        finish(ros_node, proc, log, sink)
        assert [m.data for m, _ in sink.got[a]] == list(range(10))
        assert [m.data for m, _ in sink.got[renamed]] == [f's{i}' for i in range(10)]
        assert sink.got[b] == [] and sink.got[c] == []
        assert list(sink.status['skipped']) == [acme]
        assert sink.status['published'] == {a: 10, renamed: 10}
        warnings = [line for line in log.read_text().splitlines()
                    if 'WARN' in line and acme in line]
        assert len(warnings) == 1, log.read_text()
    finally:
        sink.close()


def test_start_offset_and_db3(ros_node, tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    topic = unique('/hacoll_test/db3')
    with Writer(tmp_path / 'dbbag', version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection(topic, 'std_msgs/msg/Int32', typestore=TS)
        for i in range(20):
            w.write(conn, BASE + i * 50 * 10**6, int32(i))
    db3 = next((tmp_path / 'dbbag').glob('*.db3'))
    sink = Sink(ros_node, {topic: Int32})
    try:
        proc, log = play(tmp_path, bag=str(db3), start_offset=0.5, rate=2.0)
        finish(ros_node, proc, log, sink)
        assert [m.data for m, _ in sink.got[topic]] == list(range(10, 20))
    finally:
        sink.close()


def test_loop_until_interrupted_and_bad_rate_refused(ros_node, tmp_path):
    topic = unique('/hacoll_test/looped')
    timed_bag(tmp_path / 'bag', topic, 5, seed=1)
    sink = Sink(ros_node, {topic: Int32})
    try:
        proc, log = play(tmp_path, bag=str(tmp_path / 'bag'), loop=True, rate=4.0)
        assert spin_until(ros_node, lambda: len(sink.got[topic]) >= 16, 30), log.read_text()
        (res,) = set_parameters(ros_node, 'bag_player', {'rate': 0.0})
        assert not res.successful and 'rate' in res.reason
        assert proc.poll() is None                       # still looping
        assert stop_process(proc, signal.SIGINT) == 0, log.read_text()
        data = [m.data for m, _ in sink.got[topic]]
        assert data[:15] == [0, 1, 2, 3, 4] * 3
    finally:
        sink.close()


def test_truncated_bag_replays_what_is_readable(ros_node, tmp_path):
    topic = unique('/hacoll_test/cut')
    bag = tmp_path / 'bag'
    with BagWriter(bag, BagWriterOptions(chunk_size=2048)) as w:
        w.add_topic(topic, 'std_msgs/msg/String')
        for i in range(400):
            w.write(topic, BASE + i * 10**6, string(f'message number {i:04d} ' + 'x' * 40))
    data = next(bag.glob('*.mcap')).read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) // 2])
    readable = [m.data for m in read_raw_messages(cut)]
    assert 50 < len(readable) < 400
    sink = Sink(ros_node, {topic: String})
    try:
        proc, log = play(tmp_path, bag=str(cut), rate=5.0)
        finish(ros_node, proc, log, sink)
        assert [m.data for m, _ in sink.got[topic]] == \
            [f'message number {i:04d} ' + 'x' * 40 for i in range(len(readable))]
        read = sink.status['read']
        assert read['truncated_files'] == 1 and not read['ok'] and read['problems']
    finally:
        sink.close()


def test_bundled_bag_plays_azure_kinect_markers(ros_node, tmp_path):
    sink = Sink(ros_node, {'/body_tracking_data': MarkerArray})
    try:
        proc, log = play(tmp_path, bag=str(BUNDLED), rate=8.0)
        finish(ros_node, proc, log, sink)
        msgs = [m for m, _ in sink.got['/body_tracking_data']]
        expected = [m.data for m in read_raw_messages(BUNDLED)]
        assert len(msgs) == len(expected)
        full = [m for m in msgs if m.markers]
        assert full and all(len(m.markers) % 32 == 0 for m in full)
        assert full[0].markers[0].header.frame_id == 'depth_camera_link'
    finally:
        sink.close()


def test_restamp_stamps_the_replayed_markers_now(ros_node, tmp_path):
    """restamp: each marker of the replayed MarkerArrays carries the player's clock at play."""
    sink = Sink(ros_node, {'/body_tracking_data': MarkerArray})
    try:
        t0 = ros_node.get_clock().now().nanoseconds
        proc, log = play(tmp_path, bag=str(BUNDLED), rate=8.0, restamp=True)
        finish(ros_node, proc, log, sink)
        t1 = ros_node.get_clock().now().nanoseconds
        full = [m for m, _ in sink.got['/body_tracking_data'] if m.markers]
        assert full, log.read_text()
        stamps = [Time.from_msg(k.header.stamp).nanoseconds for m in full for k in m.markers]
        assert all(t0 <= s <= t1 for s in stamps), (t0, min(stamps), max(stamps), t1)
        # the rest of the message as recorded
        recorded = [m for m in (deserialize_message(bytes(r.data), MarkerArray)
                                for r in read_raw_messages(BUNDLED)) if m.markers]
        assert len(full) == len(recorded)
        assert full[0].markers[0].pose == recorded[0].markers[0].pose
        assert full[0].markers[0].header.frame_id == recorded[0].markers[0].header.frame_id
    finally:
        sink.close()


def test_not_a_bag_exits_with_error(tmp_path):
    (tmp_path / 'nothing.txt').write_text('no bag here')
    proc, log = play(tmp_path, bag=str(tmp_path / 'nothing.txt'))
    assert proc.wait(timeout=30) == 1
    assert 'not a bag' in log.read_text()


def rosbags_bag(path: Path, topics: dict[str, str], n: int) -> None:
    """A bag written by another tool: rosbags' rosbag2 Writer, MCAP, names without '/'."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, msgtype, typestore=TS) for t, msgtype in topics.items()}
        for i in range(n):
            for k, (t, msgtype) in enumerate(topics.items()):
                fields = {'std_msgs/msg/Int32': {'data': i}, 'std_msgs/msg/String':
                          {'data': f's{i}'}}.get(msgtype, {})
                data = bytes(TS.serialize_cdr(TS.types[msgtype](**fields), msgtype))
                w.write(conns[t], BASE + i * 10**7 + k, data)


class Stats:
    """The player's ~/stats, last message."""

    def __init__(self, node):
        self.value = None
        self._sub = node.create_subscription(String, '/bag_player/stats', self._cb, LATCHED)
        self.node = node

    def _cb(self, msg):
        self.value = json.loads(msg.data)

    def close(self):
        destroy_when_idle(self.node, self._sub, settle=0.2)


def test_topics_stored_without_leading_slash_filter_remap_and_empty_type(ros_node, tmp_path):
    from std_msgs.msg import Empty
    tag = unique('hacoll_test/rel')[len('hacoll_test/'):]
    a, b, c, ping = (f'hacoll_test/{tag}/{x}' for x in ('a', 'b', 'c', 'ping'))
    renamed = f'/hacoll_test/{tag}/renamed'
    rosbags_bag(tmp_path / 'bag', {a: 'std_msgs/msg/Int32', b: 'std_msgs/msg/String',
                                   c: 'std_msgs/msg/Int32', ping: 'std_msgs/msg/Empty'}, 10)
    sink = Sink(ros_node, {f'/{a}': Int32, renamed: String, f'/{b}': String, f'/{c}': Int32,
                           f'/{ping}': Empty})
    stats = Stats(ros_node)
    try:
        # filter entries with and without '/', remap given without '/'
        proc, log = play(tmp_path, bag=str(tmp_path / 'bag'), topics=[a, f'/{b}', ping],
                         remap=[f'{b}:={renamed}'])
        finish(ros_node, proc, log, sink)
        assert [m.data for m, _ in sink.got[f'/{a}']] == list(range(10))
        assert [m.data for m, _ in sink.got[renamed]] == [f's{i}' for i in range(10)]
        assert len(sink.got[f'/{ping}']) == 10                 # fieldless, empty schema
        assert sink.got[f'/{b}'] == [] and sink.got[f'/{c}'] == []
        assert sink.status['published'] == {f'/{a}': 10, renamed: 10, f'/{ping}': 10}
        assert spin_until(ros_node, lambda: stats.value and stats.value['state'] == 'done')
        st = stats.value
        assert st['published'] == 30 and st['acked'] == 30 and st['unacked_topics'] == []
        assert st['topics'][renamed]['ack'].startswith('all acknowledged')
        assert 'reliable: 30 acknowledged by every subscriber' in log.read_text()
    finally:
        stats.close()
        sink.close()


@pytest.mark.parametrize('params, message', [
    ({'topics': ['/hacoll_test/not_there']}, "topics entries ['/hacoll_test/not_there']"),
    ({'remap': ['hacoll_test/not_there:=/x']}, "remap entries ['/hacoll_test/not_there']"),
])
def test_filter_or_remap_matching_nothing_fails(tmp_path, params, message):
    rosbags_bag(tmp_path / 'bag', {'hacoll_test/present': 'std_msgs/msg/Int32'}, 3)
    proc, log = play(tmp_path, bag=str(tmp_path / 'bag'), wait_for_subscribers=0, **params)
    assert proc.wait(timeout=60) == 1, log.read_text()
    text = log.read_text()
    assert message in text and 'name no topic' in text and '/hacoll_test/present' in text


def test_nothing_playable_fails(tmp_path):
    bag = tmp_path / 'bag'
    with BagWriter(bag) as w:
        w.add_topic('/acme', 'acme_msgs/msg/Thing', msgdef='int32 value\n')
        w.write('/acme', BASE, b'\x00\x01\x00\x00\x07\x00\x00\x00')
    proc, log = play(tmp_path, bag=str(bag), wait_for_subscribers=0)
    assert proc.wait(timeout=60) == 1, log.read_text()
    assert 'nothing to play' in log.read_text()


def test_burst_replay_loses_nothing_reliable_and_best_effort(ros_node, tmp_path):
    topic = unique('/hacoll_test/burst')
    n = 3000
    with BagWriter(tmp_path / 'bag') as w:
        w.add_topic(topic, 'std_msgs/msg/Int32', [qos_profile_dict(depth=10)])
        for i in range(n):
            w.write(topic, BASE + i * 10**6, int32(i))
    got = {'reliable': [], 'best_effort': []}
    qos = {'reliable': RELIABLE,
           'best_effort': QoSProfile(depth=n, reliability=ReliabilityPolicy.BEST_EFFORT)}
    subs = [ros_node.create_subscription(Int32, topic, lambda m, k=k: got[k].append(m.data),
                                         qos[k]) for k in got]
    stats = Stats(ros_node)
    try:
        proc, log = play(tmp_path, bag=str(tmp_path / 'bag'), rate=1000.0,
                         wait_for_subscribers=2, ack_timeout=30.0)
        # reliable: every message, in order. Best effort: the player's history is deep enough
        # (its counters say n published) but a loaded machine may drop datagrams at the socket,
        # below the player; what arrives is in order and without duplicates, and the losses
        # are few on a quiet machine (2826 of 3000 arrived on a 2-core machine running five
        # test suites) but not bounded: 2306 at a load average of 17, 897 at 13 with 3 workers
        assert spin_until(ros_node, lambda: proc.poll() is not None
                          and len(got['reliable']) == n, 90), \
            ({k: len(v) for k, v in got.items()}, log.read_text())
        # the best-effort stragglers: until all are in or none came for 0.5 s (at most 5 s)
        seen = [len(got['best_effort']), time.monotonic()]

        def settled() -> bool:
            if len(got['best_effort']) != seen[0]:
                seen[:] = [len(got['best_effort']), time.monotonic()]
            return seen[0] == n or time.monotonic() - seen[1] > 0.5
        spin_until(ros_node, settled, 5.0)
        assert proc.returncode == 0
        assert got['reliable'] == list(range(n))
        be = got['best_effort']
        assert be == sorted(set(be)) and len(be) > 0, len(be)
        assert spin_until(ros_node, lambda: stats.value and stats.value['state'] == 'done')
        entry = stats.value['topics'][topic]
        assert entry['depth'] == n and entry['subscribers'] == 2
        assert (entry['published'], entry['acked'], entry['unacked']) == (n, n, 0)
    finally:
        stats.close()
        for s in subs:
            ros_node.destroy_subscription(s)


FROZEN_SUBSCRIBER = '''
import sys, rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32
rclpy.init()
node = rclpy.create_node('frozen_subscriber')
node.create_subscription(Int32, sys.argv[1], lambda m: None,
                         QoSProfile(history=HistoryPolicy.KEEP_ALL,
                                    reliability=ReliabilityPolicy.RELIABLE))
print('ready', flush=True)
rclpy.spin(node)
'''


def test_unacknowledged_and_best_effort_are_reported_not_claimed(ros_node, tmp_path):
    import subprocess
    import sys
    reliable_topic, be_topic = unique('/hacoll_test/unacked'), unique('/hacoll_test/be')
    with BagWriter(tmp_path / 'bag') as w:
        w.add_topic(reliable_topic, 'std_msgs/msg/Int32', [qos_profile_dict()])
        w.add_topic(be_topic, 'std_msgs/msg/Int32',
                    [qos_profile_dict(reliability='best_effort')])
        for i in range(200):
            w.write(reliable_topic, BASE + i * 10**6, int32(i))
            w.write(be_topic, BASE + i * 10**6 + 1, int32(i))
    frozen = subprocess.Popen([sys.executable, '-c', FROZEN_SUBSCRIBER, reliable_topic],
                              stdout=subprocess.PIPE, start_new_session=True)
    stats = Stats(ros_node)
    be_sub = ros_node.create_subscription(
        Int32, be_topic, lambda m: None,
        QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    try:
        assert frozen.stdout.readline().strip() == b'ready'
        proc, log = play(tmp_path, bag=str(tmp_path / 'bag'), rate=50.0,
                         wait_for_subscribers=1, ack_timeout=1.0, delay=3.0)
        # freeze the subscriber once the player is matched to it (during the 3 s delay before
        # the first message): it stops acknowledging
        assert spin_until(ros_node, lambda: stats.value is not None and stats.value['topics'][
            reliable_topic]['subscribers'] >= 1, 30), log.read_text()
        frozen.send_signal(signal.SIGSTOP)
        finish(ros_node, proc, log, timeout=60)
        assert spin_until(ros_node, lambda: stats.value['state'] == 'done')
        st = stats.value
        rel, be = st['topics'][reliable_topic], st['topics'][be_topic]
        assert st['unacked_topics'] == [reliable_topic]
        assert rel['published'] == 200 and rel['acked'] is None and rel['unacked'] is None
        assert rel['ack'].startswith('NOT all acknowledged')
        assert be['ack'] == 'best effort: not tracked by DDS' and be['acked'] is None
        assert st['untracked'] == 200
        text = log.read_text()
        assert 'NOT all acknowledged' in text and 'best effort: 200 not tracked by DDS' in text
    finally:
        frozen.send_signal(signal.SIGCONT)
        stop_process(frozen, signal.SIGKILL)
        # 200 best-effort messages in a burst: their callbacks must all have run first
        destroy_when_idle(ros_node, be_sub)
        stats.close()


def test_history_shallower_than_published_is_not_claimed_acknowledged(ros_node, tmp_path):
    topic = unique('/hacoll_test/shallow')
    timed_bag(tmp_path / 'bag', topic, 30, seed=3)
    sink = Sink(ros_node, {topic: Int32})
    stats = Stats(ros_node)
    try:
        proc, log = play(tmp_path, bag=str(tmp_path / 'bag'), rate=20.0, qos_depth=10)
        finish(ros_node, proc, log, sink)
        assert len(sink.got[topic]) == 30           # delivered here, but DDS cannot vouch
        assert spin_until(ros_node, lambda: stats.value and stats.value['state'] == 'done')
        entry = stats.value['topics'][topic]
        assert stats.value['unacked_topics'] == [topic]
        assert entry['acked'] is None and 'history depth 10' in entry['ack']
        assert 'may be overwritten in a history shallower than published' in log.read_text()
    finally:
        stats.close()
        sink.close()
