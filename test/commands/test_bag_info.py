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
