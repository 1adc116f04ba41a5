"""session_recorder as a real process: what a test publisher sends is in the bag, exactly.

The bags are read back with independent readers: ``mcap_ros2`` for finalized files and the
``mcap`` stream reader for files a killed recorder left without summary.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.reader import read_ros2_messages
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2.errors import ReaderError as RosbagsReaderError
from rosbags.typesys import get_typestore, Stores
from std_msgs.msg import Int32, String
from std_srvs.srv import Trigger

from hacoll_ros.io.bags import BagReadReport, read_messages, RECORDING_MARKER
from support.ros import (call_service, ros_node_fixture, set_parameters, spin_until, start_node,
                         stop_process, write_params)

RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
TS = get_typestore(Stores.ROS2_JAZZY)


ros_node = ros_node_fixture('test_session_recorder')


class Recorder:
    """A recorder process and a probe on its ~/status."""

    def __init__(self, node, tmp: Path, **params):
        self.node = node
        self.out = tmp / 'sessions'
        defaults = {'output_dir': str(self.out), 'discovery_period': 0.2,
                    'status_period': 0.2}
        defaults.update(params)
        self.log = tmp / 'recorder.log'
        self.proc = start_node('session_recorder',
                               params_file=write_params(tmp, 'session_recorder', defaults),
                               log_path=self.log)
        self.status = None
        self._sub = node.create_subscription(String, '/session_recorder/status',
                                             self._on_status, LATCHED)

    def _on_status(self, msg):
        self.status = json.loads(msg.data)

    def wait(self, predicate, timeout=30.0):
        ok = spin_until(self.node, lambda: self.status is not None and predicate(self.status),
                        timeout)
        assert ok, f'recorder status {self.status}\n{self.log.read_text()}'

    def bag(self) -> Path:
        (bag,) = list(self.out.iterdir())
        return bag

    def close(self):
        if self._sub is not None:
            self.node.destroy_subscription(self._sub)
            self._sub = None
        stop_process(self.proc, signal.SIGKILL)


_UNIQUE = itertools.count()


def unique(name: str) -> str:
    """A topic name no earlier test (or killed recorder still in discovery) has used."""
    return f'{name}_{os.getpid()}_{next(_UNIQUE)}'


def wait_matched(node, pub, timeout=30.0):
    assert spin_until(node, lambda: pub.get_subscription_count() > 0, timeout)


def independent_messages(bag: Path) -> list:
    files = sorted(bag.glob('*.mcap'), key=lambda f: int(f.stem.rsplit('_', 1)[1]))
    return [m for f in files for m in read_ros2_messages(str(f))]


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_every_message_sent_at_full_rate_is_recorded_in_order(ros_node, tmp_path, sig):
    topic = unique(f'/hacoll_test/count_{sig.name.lower()}')
    split = {'chunk_size': 8192, 'split_size': 40000} if sig == signal.SIGTERM else {}
    rec = Recorder(ros_node, tmp_path, topics=[topic], **split)
    pub = ros_node.create_publisher(Int32, topic, RELIABLE_ALL)
    try:
        wait_matched(ros_node, pub)
        n = 5000
        for i in range(n):
            pub.publish(Int32(data=i))
        # acknowledged = in the recorder's middleware queue, maybe not yet taken by the node;
        # stop right away: what is queued must be drained into the file
        assert pub.wait_for_all_acked(Duration(seconds=30))
        assert stop_process(rec.proc, sig, timeout=20) == 0, rec.log.read_text()
        bag = rec.bag()
        assert (bag / 'metadata.yaml').exists()
        msgs = independent_messages(bag)
        assert [m.ros_msg.data for m in msgs] == list(range(n))
        assert len(list(bag.glob('*.mcap'))) > (3 if split else 0)
        times = [m.log_time_ns for m in msgs]
        assert times == sorted(times)
        assert {m.channel.topic for m in msgs} == {topic}
        meta = yaml.safe_load((bag / 'metadata.yaml').read_text())[
            'rosbag2_bagfile_information']
        (entry,) = meta['topics_with_message_count']
        assert entry['message_count'] == n
        assert entry['topic_metadata']['type'] == 'std_msgs/msg/Int32'
        (qos,) = entry['topic_metadata']['offered_qos_profiles']
        # discovery carries reliability and durability, not history (rosbag2 records the same)
        assert (qos['reliability'], qos['durability']) == ('reliable', 'volatile')
        assert entry['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    finally:
        ros_node.destroy_publisher(pub)
        rec.close()


def test_stop_service_patterns_and_qos(ros_node, tmp_path):
    latched_topic, sensor_topic = unique('/human/latched'), unique('/hacoll_test/sensor')
    latched = ros_node.create_publisher(String, latched_topic, LATCHED)
    latched.publish(String(data='published before the recorder started'))
    rec = Recorder(ros_node, tmp_path, topics=['/human/*', sensor_topic[1:]],
                   exclude=['/human/ignored', '/rosout', '/parameter_events'])
    sensor = ros_node.create_publisher(Int32, sensor_topic, BEST_EFFORT)
    ignored = ros_node.create_publisher(Int32, '/human/ignored', RELIABLE_ALL)
    other = ros_node.create_publisher(Int32, '/hacoll_test/not_selected', RELIABLE_ALL)
    try:
        rec.wait(lambda s: {latched_topic, sensor_topic} <= set(s['topics']))
        wait_matched(ros_node, sensor)
        rec.wait(lambda s: s['topics'][latched_topic] == 1)
        for i in range(20):
            sensor.publish(Int32(data=i))
            ignored.publish(Int32(data=i))
            other.publish(Int32(data=i))
            time.sleep(0.01)
        rec.wait(lambda s: s['topics'][sensor_topic] >= 10)
        res = call_service(ros_node, Trigger, '/session_recorder/stop', Trigger.Request(),
                           timeout=20, wait_timeout=10)
        assert res.success, res.message
        state = json.loads(res.message)
        assert state['state'] == 'stopped'
        assert rec.proc.wait(timeout=20) == 0          # exits after ~/stop
        bag = rec.bag()
        assert state['bag'] == str(bag)
        msgs = independent_messages(bag)
        by_topic = {}
        for m in msgs:
            by_topic.setdefault(m.channel.topic, []).append(m)
        assert set(by_topic) == {latched_topic, sensor_topic}
        assert by_topic[latched_topic][0].ros_msg.data.startswith('published before')
        sensor_data = [m.ros_msg.data for m in by_topic[sensor_topic]]
        assert sensor_data == sorted(sensor_data) and len(sensor_data) == \
            state['topics'][sensor_topic]
        channels = {m.channel.topic: m.channel for m in msgs}
        qos_sensor = yaml.safe_load(channels[sensor_topic].metadata[
            'offered_qos_profiles'])
        qos_latched = yaml.safe_load(channels[latched_topic].metadata['offered_qos_profiles'])
        assert qos_sensor[0]['reliability'] == 'best_effort'
        assert qos_latched[0]['durability'] == 'transient_local'
    finally:
        for p in (latched, sensor, ignored, other):
            ros_node.destroy_publisher(p)
        rec.close()


def _stream_count(mcap_file: Path) -> tuple[list[int], bool]:
    """Message data of a file without summary, with the plain mcap stream reader."""
    decoder = None
    out, complete = [], True
    schemas, channels = {}, {}
    try:
        for rec in StreamReader(str(mcap_file)).records:
            kind = type(rec).__name__
            if kind == 'Schema':
                schemas[rec.id] = rec
            elif kind == 'Channel':
                channels[rec.id] = rec
            elif kind == 'Message':
                ch = channels[rec.channel_id]
                if decoder is None:
                    decoder = DecoderFactory().decoder_for('cdr', schemas[ch.schema_id])
                out.append(decoder(rec.data).data)
    except Exception:  # the file ends without footer
        complete = False
    return out, complete


def test_sigkill_leaves_a_file_readable_up_to_the_last_chunk(ros_node, tmp_path):
    topic = unique('/hacoll_test/killed')
    rec = Recorder(ros_node, tmp_path, topics=[topic], max_chunk_age=0.3)
    pub = ros_node.create_publisher(Int32, topic, RELIABLE_ALL)
    try:
        wait_matched(ros_node, pub)
        for i in range(300):
            pub.publish(Int32(data=i))
        rec.wait(lambda s: s['topics'].get(topic) == 300)
        spin_until(ros_node, lambda: False, 1.0)       # > max_chunk_age: the chunk is out
        stop_process(rec.proc, signal.SIGKILL)
        bag = rec.bag()
        assert not (bag / 'metadata.yaml').exists()
        (f,) = list(bag.glob('*.mcap'))
        data, complete = _stream_count(f)
        assert not complete and data == list(range(300))
        report = BagReadReport()
        assert [m.msg.data for m in read_messages(bag, report=report)] == list(range(300))
        assert report.truncated_files == 1
        # standard tools do not open it as it is
        with pytest.raises((RosbagsReaderError, FileNotFoundError)):
            RosbagsReader(bag).open()
        with pytest.raises(Exception):
            with open(f, 'rb') as fh:
                list(make_reader(fh).iter_messages())
        # one documented command repairs it
        cli = subprocess.run([sys.executable, '-m', 'hacoll_ros.cli', 'bag-reindex', str(bag)],
                             capture_output=True, text=True, timeout=120)
        assert cli.returncode == 0, cli.stderr
        assert '300 messages' in cli.stdout
        assert_opens_in_standard_tools(bag, topic, list(range(300)))
    finally:
        ros_node.destroy_publisher(pub)
        rec.close()


def assert_opens_in_standard_tools(bag: Path, topic: str, data: list[int]) -> None:
    """The rosbags Reader and mcap's default reader both read exactly ``data`` on ``topic``."""
    assert not (bag / RECORDING_MARKER).exists()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == len(data)
    (entry,) = meta['topics_with_message_count']
    assert (entry['topic_metadata']['name'], entry['message_count']) == (topic, len(data))
    assert entry['topic_metadata']['offered_qos_profiles'][0]['reliability'] == 'reliable'
    assert meta['custom_data']['hacoll.recorder'] == 'session_recorder'
    with RosbagsReader(bag) as reader:
        assert reader.message_count == len(data)
        got = [(conn.topic, TS.deserialize_cdr(raw, conn.msgtype).data, t)
               for conn, t, raw in reader.messages()]
    assert [d for _, d, _ in got] == data and {t for t, _, _ in got} == {topic}
    times = [t for _, _, t in got]
    assert meta['starting_time']['nanoseconds_since_epoch'] == times[0]
    assert meta['duration']['nanoseconds'] == times[-1] - times[0]
    decoded = []
    for f in sorted(bag.glob('*.mcap')):
        with open(f, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            assert reader.get_summary() is not None
            decoded += [m.data for _, _, _, m in reader.iter_decoded_messages()]
    assert decoded == data


def test_restarted_recorder_repairs_the_killed_session(ros_node, tmp_path):
    topic = unique('/hacoll_test/killed_restart')
    rec = Recorder(ros_node, tmp_path, topics=[topic], max_chunk_age=0.3)
    pub = ros_node.create_publisher(Int32, topic, RELIABLE_ALL)
    rec2 = None
    try:
        wait_matched(ros_node, pub)
        for i in range(300):
            pub.publish(Int32(data=i))
        rec.wait(lambda s: s['topics'].get(topic) == 300)
        spin_until(ros_node, lambda: False, 1.0)       # > max_chunk_age: the chunk is out
        for i in range(300, 350):                      # maybe in the file, maybe not yet
            pub.publish(Int32(data=i))
        stop_process(rec.proc, signal.SIGKILL)
        killed = rec.bag()
        assert (killed / RECORDING_MARKER).exists()
        in_file = [m.msg.data for m in read_messages(killed)]
        assert 300 <= len(in_file) <= 350 and in_file == list(range(len(in_file)))
        rec.close()
        rec2 = Recorder(ros_node, tmp_path, topics=[unique('/hacoll_test/other')])
        rec2.wait(lambda s: s['state'] == 'recording' and s['reindexed'])
        assert rec2.status['reindexed'] == [str(killed)] and not rec2.status['reindex_failed']
        assert 'unfinished session' in rec2.log.read_text()
        assert_opens_in_standard_tools(killed, topic, in_file)
    finally:
        ros_node.destroy_publisher(pub)
        if rec2 is not None:
            stop_process(rec2.proc)
            rec2.close()
        rec.close()


def test_bad_parameter_refused_with_reason(ros_node, tmp_path):
    rec = Recorder(ros_node, tmp_path, topics=['/hacoll_test/none'])
    try:
        rec.wait(lambda s: s['state'] == 'recording')
        (result,) = set_parameters(ros_node, 'session_recorder', {'max_chunk_age': -1.0})
        assert not result.successful and 'max_chunk_age' in result.reason
        (result,) = set_parameters(ros_node, 'session_recorder', {'topics': ['/ok', '']})
        assert not result.successful
        assert rec.proc.poll() is None
    finally:
        assert stop_process(rec.proc) == 0
        rec.close()
