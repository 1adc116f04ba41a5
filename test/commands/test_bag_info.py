"""``hacoll bag-info`` on real bags: bundled MCAP, split bag, .db3, truncated file, not a bag."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rosbags.typesys import get_typestore, Stores

from hacoll_ros.cli import main as hacoll
from hacoll_ros.io.bags import BagWriter, BagWriterOptions, qos_profile_dict

BUNDLED = Path(__file__).resolve().parents[2] / 'bags' / 'long' / 'trial_02'
TS = get_typestore(Stores.ROS2_JAZZY)


def int32(i: int) -> bytes:
    return bytes(TS.serialize_cdr(TS.types['std_msgs/msg/Int32'](data=i), 'std_msgs/msg/Int32'))


def test_bundled_bag_summary(capsys):
    assert hacoll(['bag-info', str(BUNDLED), '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    (topic,) = d['topics']
    assert (topic['name'], topic['type']) == ('/body_tracking_data',
                                              'visualization_msgs/msg/MarkerArray')
    # counts and duration agree with an independent reader
    from mcap_ros2.reader import read_ros2_messages
    msgs = list(read_ros2_messages(str(next(BUNDLED.glob('*.mcap')))))
    assert topic['count'] == d['messages'] == len(msgs)
    assert d['duration_s'] * 1e9 == msgs[-1].log_time_ns - msgs[0].log_time_ns
    assert d['storage'] == 'mcap' and d['complete']
    assert topic['qos'][0]['reliability'] == 'reliable'
    assert d['custom_data']['hacoll.task'] == 'long'


def test_text_output_split_and_db3(tmp_path, capsys):
    bag = tmp_path / 'split'
    with BagWriter(bag, BagWriterOptions(chunk_size=1024, split_size=4096)) as w:
        w.add_topic('/n', 'std_msgs/msg/Int32', [qos_profile_dict(reliability='best_effort')])
        for i in range(1000):
            w.write('/n', 10**9 + i * 10**7, int32(i))
    from rosbags.rosbag2 import StoragePlugin, Writer
    with Writer(tmp_path / 'db', version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection('/m', 'std_msgs/msg/Int32', typestore=TS)
        for i in range(7):
            w.write(conn, 5 * 10**9 + i * 10**8, int32(i))
    assert hacoll(['bag-info', str(bag), str(tmp_path / 'db'), '--verify']) == 0
    out = capsys.readouterr().out
    assert 'Messages:     1000' in out and 'Duration:     9.990 s' in out
    assert 'best_effort/volatile' in out
    assert 'Storage:      sqlite3' in out and 'Messages:     7' in out
    assert 'Duration:     0.600 s' in out
    assert out.count('Verify:       ok: ') == 2
    assert len(list(bag.glob('*.mcap'))) > 1


def test_truncated_bag_verify_fails_and_reports(tmp_path, capsys):
    bag = tmp_path / 'bag'
    with BagWriter(bag, BagWriterOptions(chunk_size=1024)) as w:
        w.add_topic('/n', 'std_msgs/msg/Int32')
        for i in range(2000):
            w.write('/n', i, int32(i))
    f = next(bag.glob('*.mcap'))
    f.write_bytes(f.read_bytes()[:f.stat().st_size // 2])
    (bag / 'metadata.yaml').unlink()
    assert hacoll(['bag-info', str(bag), '--verify']) == 1
    out = capsys.readouterr().out
    assert 'no summary: counted by scanning' in out
    assert 'Verify:       PROBLEMS' in out and '1 truncated files' in out


def test_not_a_bag_is_a_clean_error(tmp_path):
    (tmp_path / 'x.mcap').write_text('not mcap')
    proc = subprocess.run([sys.executable, '-m', 'hacoll_ros.cli', 'bag-info',
                           str(tmp_path / 'x.mcap')], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 1
    assert 'not a bag' in proc.stderr and 'Traceback' not in proc.stderr


def _patch_statistics_start(path: Path, start_ns: int) -> None:
    """Overwrite message_start_time of the Statistics record (as old mcap writers left it)."""
    import struct
    data = bytearray(path.read_bytes())
    summary_start = struct.unpack_from('<Q', data, len(data) - 37 + 9)[0]
    pos = summary_start
    while data[pos] != 0x0B:                             # Statistics opcode
        pos += 9 + struct.unpack_from('<Q', data, pos + 1)[0]
    struct.pack_into('<Q', data, pos + 9 + 8 + 2 + 4 * 4, start_ns)
    struct.pack_into('<I', data, len(data) - 37 + 25, 0)  # summary CRC: 0 = not given
    path.write_bytes(bytes(data))


def test_start_and_duration_from_the_messages_when_statistics_disagree(tmp_path, capsys):
    from mcap.reader import make_reader
    from mcap_ros2.writer import Writer as Ros2Writer
    f = tmp_path / 'other_tool.mcap'
    base = 1_700_000_000 * 10**9
    with open(f, 'wb') as fh:
        w = Ros2Writer(fh)
        schema = w.register_msgdef('std_msgs/msg/Int32', 'int32 data\n')
        for i in range(50):
            w.write_message('counter', schema, {'data': i}, log_time=base + i * 10**8,
                            publish_time=base + i * 10**8)
        w.finish()
    _patch_statistics_start(f, 0)
    with open(f, 'rb') as fh:                             # what the file claims
        assert make_reader(fh).get_summary().statistics.message_start_time == 0
    assert hacoll(['bag-info', str(f), '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    assert d['start_ns'] == base and d['end_ns'] == base + 49 * 10**8
    assert abs(d['duration_s'] - 4.9) < 1e-9 and d['messages'] == 50
    (note,) = d['notes']
    assert 'Statistics record says 0..' in note and 'taken from the messages' in note
    assert hacoll(['bag-info', str(f)]) == 0
    out = capsys.readouterr().out
    assert 'Duration:     4.900 s' in out and 'Note:         other_tool.mcap: Statistics' in out


def test_metadata_yaml_disagreeing_is_said(tmp_path, capsys):
    import yaml
    bag = tmp_path / 'bag'
    with BagWriter(bag) as w:
        w.add_topic('/n', 'std_msgs/msg/Int32')
        for i in range(10):
            w.write('/n', 10**9 + i * 10**8, int32(i))
    meta_file = bag / 'metadata.yaml'
    meta = yaml.safe_load(meta_file.read_text())
    meta['rosbag2_bagfile_information']['duration']['nanoseconds'] = 5
    meta['rosbag2_bagfile_information']['message_count'] = 3
    meta_file.write_text(yaml.safe_dump(meta))
    assert hacoll(['bag-info', str(bag), '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    assert d['duration_s'] == 0.9 and d['messages'] == 10
    (note,) = d['notes']
    assert 'duration 5 (files: 900000000)' in note and 'messages 3 (files: 10)' in note
