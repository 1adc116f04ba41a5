"""hacoll_ros.io.bags: written bags read back by independent readers; robust reading."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rosbags.typesys import Stores, get_typestore

from hacoll_ros.core.errors import BagError, ConfigError
from hacoll_ros.io.bags import (BagReadReport, BagWriter, BagWriterOptions, bag_info,
                                message_definition, parse_qos_profiles, qos_profile_dict,
                                read_messages, read_raw_messages)

TS = get_typestore(Stores.ROS2_JAZZY)
STRING = 'std_msgs/msg/String'
INT32 = 'std_msgs/msg/Int32'


def cdr(msgtype: str, **fields) -> bytes:
    return bytes(TS.serialize_cdr(TS.types[msgtype](**fields), msgtype))


def write_numbered(path: Path, n: int, options: BagWriterOptions | None = None,
                   close: bool = True) -> BagWriter:
    """/a: String 'msg i' at t = 1000 + 10 i ns; /b: Int32 i for even i at t + 5."""
    w = BagWriter(path, options or BagWriterOptions(chunk_size=4096))
    w.add_topic('/a', STRING, [qos_profile_dict(reliability='best_effort', depth=5)])
    w.add_topic('/b', INT32)
    for i in range(n):
        w.write('/a', 1000 + 10 * i, cdr(STRING, data=f'msg {i}'))
        if i % 2 == 0:
            w.write('/b', 1005 + 10 * i, TS.types[INT32](data=i))   # a message object
    if close:
        w.close()
    return w


def mcap_files(bag: Path) -> list[Path]:
    return sorted(bag.glob('*.mcap'), key=lambda f: int(f.stem.rsplit('_', 1)[1]))


def test_written_bag_reads_back_with_mcap_ros2_and_rosbags(tmp_path):
    bag = tmp_path / 'bag'
    write_numbered(bag, 500)
    # independent reader 1: mcap_ros2 decoder
    got = [(m.channel.topic, m.log_time_ns, m.ros_msg.data)
           for f in mcap_files(bag) for m in read_ros2_messages(str(f))]
    assert len(got) == 750
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
    assert [d for topic, _, d in got if topic == '/a'] == [f'msg {i}' for i in range(500)]
    assert [d for topic, _, d in got if topic == '/b'] == list(range(0, 500, 2))
    # independent reader 2: rosbags' rosbag2 reader (metadata.yaml, QoS)
    from rosbags.rosbag2 import Reader
    with Reader(bag) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        assert counts == {'/a': 500, '/b': 250}
        qos = {c.topic: c.ext.offered_qos_profiles for c in r.connections}
        assert qos['/a'][0].reliability.name == 'BEST_EFFORT' and qos['/a'][0].depth == 5
        assert sum(1 for _ in r.messages()) == 750
    # rosbag2 layout: profile, encodings, channel metadata, the rosbag2 metadata record
    with open(mcap_files(bag)[0], 'rb') as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        meta = list(reader.iter_metadata())
    assert header.profile == 'ros2'
    assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
    assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
    for ch in summary.channels.values():
        assert ch.metadata['topic_type_hash'].startswith('RIHS01_')
        assert 'offered_qos_profiles' in ch.metadata
    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
    assert [m.name for m in meta] == ['rosbag2']
    inner = yaml.safe_load(meta[0].metadata['serialized_metadata'])
    assert inner['storage_identifier'] == 'mcap' and inner['message_count'] == 750
    top = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert top['version'] == 9 and top['relative_file_paths'] == ['bag_0.mcap']


def test_read_messages_deserializes_in_log_time_order(tmp_path):
    bag = tmp_path / 'bag'
    w = BagWriter(bag, BagWriterOptions(chunk_size=2048))
    w.add_topic('/x', INT32)
    rng = np.random.default_rng(0)
    times = rng.permutation(300) * 1000 + 7      # written out of order, across chunks
    for t in times:
        w.write('/x', int(t), cdr(INT32, data=int(t)))
    w.close()
    report = BagReadReport()
    msgs = list(read_messages(bag, report=report))
    assert [m.log_time_ns for m in msgs] == sorted(times.tolist())
    assert [m.msg.data for m in msgs] == sorted(times.tolist())
    assert msgs[0].topic == '/x' and msgs[0].msgtype == INT32
    assert report.ok and report.messages == 300


def test_topic_filter_and_raw_messages(tmp_path):
    bag = tmp_path / 'bag'
    write_numbered(bag, 100)
    only_b = list(read_messages(bag, topics=['/b']))
    assert [m.msg.data for m in only_b] == list(range(0, 100, 2))
    raw = list(read_raw_messages(bag, topics={'/a'}))
    assert len(raw) == 100 and raw[3].data == cdr(STRING, data='msg 3')


@pytest.mark.parametrize('split', [{'split_size': 8192}, {'split_duration_ns': 200}])
def test_split_bags_hold_every_message_once(tmp_path, split):
    bag = tmp_path / 'bag'
    write_numbered(bag, 600, BagWriterOptions(chunk_size=2048, **split))
    files = mcap_files(bag)
    assert len(files) > 2
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['relative_file_paths'] == [f.name for f in files]
    assert sum(f['message_count'] for f in meta['files']) == 900
    independent = sum(1 for f in files for _ in read_ros2_messages(str(f)))
    assert independent == 900
    for f, entry in zip(files, meta['files']):       # each file's own rosbag2 record
        with open(f, 'rb') as fh:
            reader = make_reader(fh)
            n_file = reader.get_summary().statistics.message_count
            (record,) = list(reader.iter_metadata())
        inner = yaml.safe_load(record.metadata['serialized_metadata'])
        assert inner['message_count'] == n_file == entry['message_count']
        assert sum(t['message_count'] for t in inner['topics_with_message_count']) == n_file
    msgs = list(read_messages(bag))
    assert [m.log_time_ns for m in msgs] == sorted(m.log_time_ns for m in msgs)
    assert [m.msg.data for m in msgs if m.topic == '/a'] == [f'msg {i}' for i in range(600)]
    info = bag_info(bag)
    assert info.topics == {'/a': (STRING, 600), '/b': (INT32, 300)}
    assert info.start_ns == 1000 and info.end_ns == 1000 + 10 * 599


def test_bare_mcap_and_bag_info(tmp_path):
    bag = tmp_path / 'bag'
    write_numbered(bag, 50)
    bare = tmp_path / 'bare.mcap'
    shutil.copy(mcap_files(bag)[0], bare)
    assert [m.msg.data for m in read_messages(bare, topics=['/a'])][:2] == ['msg 0', 'msg 1']
    info = bag_info(bare)
    assert info.storage == 'mcap' and info.complete
    assert info.topics == {'/a': (STRING, 50), '/b': (INT32, 25)}
    assert info.topic_info['/a'].offered_qos_profiles[0]['reliability'] == 'best_effort'
    assert info.duration_ns == 490


def _write_db3(path: Path, n: int) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    with Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        ca = w.add_connection('/a', STRING, typestore=TS)
        cb = w.add_connection('/b', INT32, typestore=TS)
        for i in range(n):
            w.write(ca, 2000 + 10 * i, cdr(STRING, data=f'db {i}'))
            w.write(cb, 2003 + 10 * i, cdr(INT32, data=-i))


def test_db3_bag_directory_and_bare_db3(tmp_path):
    bag = tmp_path / 'dbbag'
    _write_db3(bag, 40)
    msgs = list(read_messages(bag))
    assert len(msgs) == 80
    assert [m.msg.data for m in msgs if m.topic == '/a'] == [f'db {i}' for i in range(40)]
    assert [m.log_time_ns for m in msgs] == sorted(m.log_time_ns for m in msgs)
    bare = tmp_path / 'alone.db3'
    shutil.copy(next(bag.glob('*.db3')), bare)
    assert [m.msg.data for m in read_messages(bare, topics=['/b'])] == [-i for i in range(40)]
    info = bag_info(bare)
    assert info.storage == 'sqlite3' and info.topics == {'/a': (STRING, 40), '/b': (INT32, 40)}
    assert info.start_ns == 2000 and info.end_ns == 2003 + 390


def test_truncated_db3_yields_what_is_readable(tmp_path):
    bag = tmp_path / 'dbbag'
    _write_db3(bag, 3000)
    data = next(bag.glob('*.db3')).read_bytes()
    cut = tmp_path / 'cut.db3'
    cut.write_bytes(data[:int(len(data) * 0.8)])
    report = BagReadReport()
    msgs = list(read_messages(cut, report=report))        # must not raise or hang
    assert report.truncated_files == 1 and not report.ok
    # most rows survive, each one intact, in time order; the cut-off tail is gone
    assert 3000 < len(msgs) < 6000
    assert [m.log_time_ns for m in msgs] == sorted(m.log_time_ns for m in msgs)
    for m in msgs:
        i = (m.log_time_ns - 2000) // 10
        assert m.msg.data == (f'db {i}' if m.topic == '/a' else -i)
    assert bag_info(cut).message_count == len(msgs)


def test_type_outside_common_interfaces_round_trips(tmp_path):
    bag = tmp_path / 'bag'
    msgdef = ('std_msgs/Header header\nfloat64[] values\nstring label\n'
              + '=' * 80 + '\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\n'
              'string frame_id\n' + '=' * 80 + '\nMSG: builtin_interfaces/Time\n'
              'int32 sec\nuint32 nanosec\n')
    from rosbags.typesys import get_types_from_msg
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg('std_msgs/Header header\nfloat64[] values\n'
                                      'string label\n', 'acme_msgs/msg/Reading'))
    Reading = store.types['acme_msgs/msg/Reading']
    Header, Time = store.types['std_msgs/msg/Header'], store.types['builtin_interfaces/msg/Time']
    with BagWriter(bag) as w:
        w.add_topic('/acme', 'acme_msgs/msg/Reading', msgdef=msgdef)
        for i in range(5):
            msg = Reading(header=Header(stamp=Time(sec=i, nanosec=0), frame_id='f'),
                          values=np.arange(i, dtype=np.float64), label=f'r{i}')
            w.write('/acme', 10 + i, bytes(store.serialize_cdr(msg, 'acme_msgs/msg/Reading')))
    msgs = list(read_messages(bag))
    assert [m.msg.label for m in msgs] == [f'r{i}' for i in range(5)]
    assert msgs[4].msg.values.tolist() == [0.0, 1.0, 2.0, 3.0]
    # the independent decoder agrees, from the schema stored in the file
    got = [m.ros_msg.label for m in read_ros2_messages(str(mcap_files(bag)[0]))]
    assert got == [f'r{i}' for i in range(5)]


def test_undecodable_service_event_topic_skipped_with_one_warning(tmp_path, caplog):
    from mcap.writer import Writer
    path = tmp_path / 'events.mcap'
    with open(path, 'wb') as fh:
        w = Writer(fh)
        w.start(profile='ros2', library='test')
        good_def, _, _ = message_definition(INT32)
        s1 = w.register_schema(INT32, 'ros2msg', good_def.encode())
        s2 = w.register_schema('example_interfaces/srv/AddTwoInts_Event', 'ros2msg',
                               b'int64 a\nint64 b\n---\nint64 sum\n')
        c1 = w.register_channel('/n', 'cdr', s1)
        c2 = w.register_channel('/add_two_ints/_service_event', 'cdr', s2)
        for i in range(20):
            w.add_message(c1, 100 + i, cdr(INT32, data=i), 100 + i)
            w.add_message(c2, 100 + i, b'\x00\x01\x00\x00' + bytes(16), 100 + i)
        w.finish()
    report = BagReadReport()
    with caplog.at_level(logging.WARNING, logger='hacoll_ros.io.bags'):
        msgs = list(read_messages(path, report=report))
    assert [m.msg.data for m in msgs] == list(range(20))
    assert report.undecodable == 20
    assert list(report.undecodable_topics) == ['/add_two_ints/_service_event']
    warnings = [r for r in caplog.records if '_service_event' in r.getMessage()]
    assert len(warnings) == 1
    assert not report.ok


def test_truncated_mcap_yields_every_complete_chunk(tmp_path):
    bag = tmp_path / 'bag'
    write_numbered(bag, 2000, BagWriterOptions(chunk_size=4096))
    src = mcap_files(bag)[0]
    with open(src, 'rb') as fh:
        summary = make_reader(fh).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) > 10
    # cut in the middle of chunk 7: chunks 0-6 are complete
    cut_at = chunks[7].chunk_start_offset + chunks[7].chunk_length // 2
    data = src.read_bytes()
    # count messages of the complete chunks with the independent reader on the intact file
    with open(src, 'rb') as fh:
        reader = make_reader(fh)
        limit = chunks[6].message_end_time
        expected = sum(1 for _ in reader.iter_messages(end_time=limit + 1))
    cut = tmp_path / 'cut' / 'cut_0.mcap'
    cut.parent.mkdir()
    cut.write_bytes(data[:cut_at])
    report = BagReadReport()
    msgs = list(read_messages(cut.parent, report=report))     # a dir without metadata.yaml
    assert len(msgs) == expected
    assert report.truncated_files == 1 and report.problems
    info = bag_info(cut)
    assert not info.complete and info.message_count == expected


def test_corrupt_chunk_is_skipped_and_counted(tmp_path):
    bag = tmp_path / 'bag'
    write_numbered(bag, 1000, BagWriterOptions(chunk_size=4096))
    src = mcap_files(bag)[0]
    with open(src, 'rb') as fh:
        summary = make_reader(fh).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    victim = chunks[3]
    with open(src, 'rb') as fh:
        lost = sum(1 for _ in make_reader(fh).iter_messages(
            start_time=victim.message_start_time, end_time=victim.message_end_time + 1))
    data = bytearray(src.read_bytes())
    mid = victim.chunk_start_offset + victim.chunk_length - 40   # inside the compressed data
    data[mid:mid + 8] = bytes(8)
    src.write_bytes(bytes(data))
    report = BagReadReport()
    msgs = list(read_messages(bag, report=report))
    assert report.corrupt_chunks == 1
    assert len(msgs) == 1500 - lost and lost > 0
    assert [m.log_time_ns for m in msgs] == sorted(m.log_time_ns for m in msgs)


def test_unfinished_writer_is_readable_up_to_last_flushed_chunk(tmp_path):
    bag = tmp_path / 'bag'
    w = write_numbered(bag, 300, BagWriterOptions(chunk_size=1 << 20), close=False)
    w.flush_chunk()                         # what the recorder's timer does
    w.write('/a', 10 ** 9, cdr(STRING, data='never flushed'))
    # the process "dies" here: no close, no metadata.yaml, no footer
    assert not (bag / 'metadata.yaml').exists()
    report = BagReadReport()
    msgs = list(read_messages(bag, report=report))
    assert len(msgs) == 450 and report.truncated_files == 1


@pytest.mark.parametrize('content', [
    b'', b'\x89MCAP0\r\n', b'\x89MCAP0\r\n' + bytes(range(256)) * 4,
    b'\x89MCAP0\r\n\x06' + b'\xff' * 8 + b'junk'])
def test_garbage_after_magic_never_raises(tmp_path, content):
    path = tmp_path / 'junk.mcap'
    path.write_bytes(content)
    if not content:
        with pytest.raises(BagError):
            list(read_messages(path))
        return
    report = BagReadReport()
    assert list(read_messages(path, report=report)) == []
    assert not report.ok
    assert bag_info(path).message_count == 0


def test_not_a_bag(tmp_path):
    (tmp_path / 'empty').mkdir()
    (tmp_path / 'text.mcap').write_text('hello')
    for p in (tmp_path / 'missing', tmp_path / 'empty', tmp_path / 'text.mcap'):
        with pytest.raises(BagError):
            bag_info(p)
        with pytest.raises(BagError):
            read_messages(p)


def test_writer_refuses_bad_use(tmp_path):
    bag = tmp_path / 'bag'
    with BagWriter(bag) as w:
        w.add_topic('/a', STRING)
        with pytest.raises(BagError):
            w.write('/nope', 1, b'')
        with pytest.raises(BagError):
            w.add_topic('/a', INT32)
    with pytest.raises(BagError):
        BagWriter(bag)                                   # exists
    with pytest.raises(ConfigError):
        BagWriterOptions(compression='lz5')
    with pytest.raises(ConfigError):
        BagWriterOptions(chunk_size=4096, split_size=100)


def test_qos_profiles_normalize_v8_ints_and_yaml():
    v8 = ('- history: 1\n  depth: 7\n  reliability: 2\n  durability: 1\n'
          '  deadline: {sec: 0, nsec: 0}\n  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n'
          '  liveliness_lease_duration: {sec: 0, nsec: 0}\n'
          '  avoid_ros_namespace_conventions: false\n')
    (p,) = parse_qos_profiles(v8)
    assert (p['history'], p['depth'], p['reliability'], p['durability']) == \
        ('keep_last', 7, 'best_effort', 'transient_local')
    assert parse_qos_profiles('') == () and parse_qos_profiles(': bad: [') == ()


def test_message_definition_of_common_and_unknown_types():
    text, enc, h = message_definition('visualization_msgs/msg/MarkerArray')
    assert enc == 'ros2msg' and 'MSG: visualization_msgs/Marker' in text
    assert h.startswith('RIHS01_')
    assert message_definition('nobody_msgs/msg/Nothing') == ('', 'ros2msg', '')


def test_topic_filter_accepts_relative_and_absolute_names():
    from hacoll_ros.sim.human_demos import trial_bags
    bag = trial_bags('short', trials=[0])[0]
    absolute = sum(1 for _ in read_raw_messages(bag, ['/body_tracking_data']))
    relative = sum(1 for _ in read_raw_messages(bag, ['body_tracking_data']))
    assert absolute == relative == bag_info(bag).topics['/body_tracking_data'][1] > 0
    assert sum(1 for _ in read_raw_messages(bag, ['/other'])) == 0


def test_fieldless_types_with_empty_schema_decode(tmp_path, caplog):
    from mcap.writer import Writer as McapWriter
    empty_cdr = cdr('std_msgs/msg/Empty')
    f = tmp_path / 'fieldless.mcap'
    with open(f, 'wb') as fh:
        w = McapWriter(fh)
        w.start(profile='ros2', library='test')
        # fieldless types of a package this machine does not have, schema text '' / comments
        ping = w.register_channel('ping', 'cdr',
                                  w.register_schema('acme_msgs/msg/Ping', 'ros2msg', b''))
        tick = w.register_channel('/tick', 'cdr', w.register_schema(
            'acme_msgs/msg/Tick', 'ros2msg', b'\n# nothing here\n'))
        for i in range(5):
            w.add_message(ping, 100 + i, empty_cdr, 100 + i)
        w.add_message(tick, 200, empty_cdr, 200)
        # bytes that are not a fieldless message under an empty schema: refused, not guessed
        w.add_message(tick, 201, b'\x00\x01\x00\x00\x07\x00\x00\x00\x01', 201)
        w.finish()
    report = BagReadReport()
    with caplog.at_level(logging.WARNING):
        got = [(m.topic, m.msgtype) for m in read_messages(f, report=report)]
    assert got == [('ping', 'acme_msgs/msg/Ping')] * 5 + [('/tick', 'acme_msgs/msg/Tick')]
    assert report.decode_errors == 1 and report.undecodable == 0
    assert 'not that of a fieldless type' in caplog.text
    # std_msgs/msg/Empty written as a message object (its definition is empty), read back
    bag = tmp_path / 'bag'
    with BagWriter(bag) as w:
        w.add_topic('/e', 'std_msgs/msg/Empty')
        w.write('/e', 5, TS.types['std_msgs/msg/Empty']())
    assert 'no message definition found' not in caplog.text
    (m,) = list(read_messages(bag))
    assert m.msgtype == 'std_msgs/msg/Empty'
    (r,) = list(read_ros2_messages(str(mcap_files(bag)[0])))
    assert r.channel.topic == '/e' and r.schema.data == b''
