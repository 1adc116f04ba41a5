"""hacoll_ros.io.bag_reindex / ``hacoll bag-reindex``: cut, corrupt and foreign bags repaired.

Results are read back with independent readers only: the ``rosbags`` Reader (needs
``metadata.yaml``) and the ``mcap`` library's default reader (needs a summary and footer).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

from hacoll_ros.cli import main as hacoll
from hacoll_ros.core.errors import BagError
from hacoll_ros.io.bag_reindex import find_unfinished, reindex_bag
from hacoll_ros.io.bags import BagWriter, BagWriterOptions, qos_profile_dict, RECORDING_MARKER

TS = get_typestore(Stores.ROS2_JAZZY)
BASE = 1_700_000_000 * 10**9


def int32(i: int) -> bytes:
    return bytes(TS.serialize_cdr(TS.types['std_msgs/msg/Int32'](data=i), 'std_msgs/msg/Int32'))


def unfinished_bag(path: Path, n: int, *, cut: int = 0) -> BagWriter:
    """A BagWriter bag whose process 'died': chunks flushed, never closed, ``cut`` bytes off."""
    w = BagWriter(path, BagWriterOptions(chunk_size=2048), custom_data={'who': 'test'})
    w.add_topic('/x', 'std_msgs/msg/Int32', [qos_profile_dict(reliability='best_effort')])
    for i in range(n):
        w.write('/x', BASE + i * 10**6, int32(i))
    w.flush_chunk()
    f = w.files[0]
    if cut:
        f.write_bytes(f.read_bytes()[:-cut])
    # the writer's own process counts as alive: pretend it died
    marker = path / RECORDING_MARKER
    data = yaml.safe_load(marker.read_text())
    data['pid'] = 2 ** 22 + 12345
    marker.write_text(yaml.safe_dump(data))
    return w


def standard_read(bag: Path) -> tuple[list[int], list[int], dict]:
    """(data via rosbags Reader, data via mcap make_reader, metadata)."""
    with Reader(bag) as r:
        a = [TS.deserialize_cdr(raw, c.msgtype).data for c, _, raw in r.messages()]
    b = []
    for f in sorted(bag.glob('*.mcap')):
        with open(f, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            assert reader.get_summary() is not None
            b += [m.data for _, _, _, m in reader.iter_decoded_messages()]
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return a, b, meta


def test_cut_bag_rewritten_with_summary_and_metadata(tmp_path, capsys):
    bag = tmp_path / 'bag'
    unfinished_bag(bag, 1000, cut=1500)
    assert find_unfinished(tmp_path) == [bag]
    original = next(bag.glob('*.mcap')).read_bytes()
    with pytest.raises(Exception):               # mcap's default reader fails at the cut
        with open(next(bag.glob('*.mcap')), 'rb') as fh:
            list(make_reader(fh).iter_messages())
    assert hacoll(['bag-reindex', str(bag), '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    (f,) = out['files']
    assert f['rewritten'] and f['dropped_bytes'] > 0 and f['backup']
    a, b, meta = standard_read(bag)
    n = len(a)
    assert 800 < n < 1000 and a == b == list(range(n)) and out['messages'] == n
    assert meta['message_count'] == n == meta['files'][0]['message_count']
    assert meta['starting_time']['nanoseconds_since_epoch'] == BASE
    assert meta['duration']['nanoseconds'] == (n - 1) * 10**6
    (t,) = meta['topics_with_message_count']
    assert t['topic_metadata']['offered_qos_profiles'][0]['reliability'] == 'best_effort'
    assert meta['custom_data'] == {'who': 'test'}
    assert not (bag / RECORDING_MARKER).exists() and find_unfinished(tmp_path) == []
    # nothing destroyed: the old bytes are kept; a second run changes no data
    assert Path(f['backup']).read_bytes() == original
    again = reindex_bag(bag)
    assert not any(r.rewritten for r in again.files) and again.message_count == n


def test_corrupt_chunk_skipped_and_counted(tmp_path):
    bag = tmp_path / 'bag'
    unfinished_bag(bag, 600)
    f = next(bag.glob('*.mcap'))
    spans = chunk_spans(f)
    assert len(spans) > 4
    start, end = spans[len(spans) // 2]
    data = bytearray(f.read_bytes())
    data[(start + end) // 2] ^= 0xFF             # inside one chunk's compressed data
    f.write_bytes(bytes(data))
    result = reindex_bag(bag)
    (r,) = result.files
    assert r.corrupt_chunks == 1 and r.backup is not None and result.lost
    a, b, meta = standard_read(bag)
    assert a == b and len(a) == meta['message_count'] == result.message_count
    assert 300 < len(a) < 600 and a == sorted(a)


def chunk_spans(path: Path) -> list[tuple[int, int]]:
    from mcap.stream_reader import StreamReader
    spans = []
    with open(path, 'rb') as fh:
        before = fh.tell()
        try:
            for rec in StreamReader(fh, emit_chunks=True).records:
                if type(rec).__name__ == 'Chunk':
                    spans.append((before, fh.tell()))
                before = fh.tell()
        except EndOfFile:                        # no footer: the writer never finished
            pass
    return spans


def test_live_writer_refused(tmp_path):
    w = BagWriter(tmp_path / 'live')
    w.add_topic('/x', 'std_msgs/msg/Int32')
    w.write('/x', BASE, int32(1))
    with pytest.raises(BagError, match='still being written'):
        reindex_bag(tmp_path / 'live')
    assert find_unfinished(tmp_path) == []
    assert hacoll(['bag-reindex', str(tmp_path / 'live')]) == 1
    w.close()
    assert not (tmp_path / 'live' / RECORDING_MARKER).exists()


def test_foreign_bags_without_leading_slash_and_without_metadata(tmp_path):
    # rosbags Writer (topics without '/'), metadata.yaml removed, file cut before its summary
    bag = tmp_path / 'rb'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('relative/topic', 'std_msgs/msg/Int32', typestore=TS)
        empty = w.add_connection('ping', 'std_msgs/msg/Empty', typestore=TS)
        for i in range(50):
            w.write(conn, BASE + i * 10**6, int32(i))
            w.write(empty, BASE + i * 10**6 + 1,
                    bytes(TS.serialize_cdr(TS.types['std_msgs/msg/Empty'](),
                                           'std_msgs/msg/Empty')))
    (bag / 'metadata.yaml').unlink()
    f = next(bag.glob('*.mcap'))
    with open(f, 'rb') as fh:
        summary_start = make_reader(fh).get_summary() and _summary_start(f)
    f.write_bytes(f.read_bytes()[:summary_start])
    assert find_unfinished(tmp_path) == []       # no marker: maybe another tool still writes
    result = reindex_bag(bag)
    assert result.topics == {'ping': 50, 'relative/topic': 50}
    with Reader(bag) as r:
        assert {c.topic: c.msgcount for c in r.connections} == result.topics
        assert sum(1 for _ in r.messages()) == 100
    # a bare mcap_ros2 file: repaired in place, no metadata.yaml
    from mcap_ros2.writer import Writer as Ros2Writer
    bare = tmp_path / 'bare' / 'x.mcap'
    bare.parent.mkdir()
    with open(bare, 'wb') as fh:
        w = Ros2Writer(fh)
        schema = w.register_msgdef('std_msgs/msg/Int32', 'int32 data\n')
        for i in range(20):
            w.write_message('/y', schema, {'data': i}, log_time=BASE + i, publish_time=BASE + i)
        w.finish()
    bare.write_bytes(bare.read_bytes()[:-200])
    result = reindex_bag(bare)
    assert result.metadata is None and result.files[0].rewritten
    with open(bare, 'rb') as fh:
        got = [m.data for _, _, _, m in make_reader(
            fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert got == list(range(20))


def _summary_start(path: Path) -> int:
    import struct
    data = path.read_bytes()
    return struct.unpack('<Q', data[-37 + 9:-37 + 17])[0]


def test_not_a_bag_is_an_error(tmp_path, capsys):
    (tmp_path / 'empty').mkdir()
    assert hacoll(['bag-reindex', str(tmp_path / 'empty')]) == 1
    assert 'not a bag' in capsys.readouterr().err
    shutil.rmtree(tmp_path / 'empty')


def test_db3_bag_gets_metadata(tmp_path):
    bag = tmp_path / 'db'
    with Writer(bag, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection('/m', 'std_msgs/msg/Int32', typestore=TS)
        for i in range(7):
            w.write(conn, BASE + i * 10**8, int32(i))
    (bag / 'metadata.yaml').unlink()
    result = reindex_bag(bag)
    assert result.topics == {'/m': 7} and not result.files[0].rewritten
    with Reader(bag) as r:
        assert [TS.deserialize_cdr(raw, c.msgtype).data for c, _, raw in r.messages()] == \
            list(range(7))
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == 'sqlite3' and meta['message_count'] == 7
