"""hacoll_ros.io.bag_reader against the mcap library's reader: same messages, more tolerance.

The reader's docstring says the library readers are used where they do the job and its own
message loop exists only for files they cannot read. These tests hold both halves of that: on an
intact file the two agree message for message; on a corrupt or truncated file the library's
reader fails where this one keeps every readable chunk.
"""

from __future__ import annotations

from mcap.reader import make_reader
import pytest

from hacoll_ros.io import bag_reader, bag_types, bag_writer, bags
from hacoll_ros.io.bags import BagReadReport, BagWriterOptions, read_raw_messages
from test_bags import mcap_files, write_numbered


def _library_messages(path, **kwargs):
    with open(path, 'rb') as fh:
        return [(ch.topic, sch.name, msg.log_time, msg.publish_time, bytes(msg.data))
                for sch, ch, msg in make_reader(fh).iter_messages(log_time_order=True, **kwargs)]


def _ours(path, report=None):
    return [(m.topic, m.msgtype, m.log_time_ns, m.publish_time_ns, m.data)
            for m in read_raw_messages(path, report=report)]


def test_intact_file_reads_as_the_mcap_library_reads_it(tmp_path):
    write_numbered(tmp_path / 'bag', 1500, BagWriterOptions(chunk_size=4096))
    src = mcap_files(tmp_path / 'bag')[0]
    ours = _ours(src)
    assert len(ours) == 2250
    assert ours == _library_messages(src)


def test_corrupt_chunk_stops_the_library_reader_but_not_this_one(tmp_path):
    write_numbered(tmp_path / 'bag', 1000, BagWriterOptions(chunk_size=4096))
    src = mcap_files(tmp_path / 'bag')[0]
    with open(src, 'rb') as fh:
        summary = make_reader(fh).get_summary()
    victim = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[3]
    intact = _library_messages(src)
    data = bytearray(src.read_bytes())
    mid = victim.chunk_start_offset + victim.chunk_length - 40
    data[mid:mid + 8] = bytes(8)
    src.write_bytes(bytes(data))
    with pytest.raises(Exception):                 # the library gives up on the whole file
        _library_messages(src)
    report = BagReadReport(log=False)
    ours = _ours(src, report)
    lost = [m for m in intact if victim.message_start_time <= m[2] <= victim.message_end_time]
    assert report.corrupt_chunks == 1 and lost
    assert ours == [m for m in intact if m not in lost]


def test_file_without_footer_stops_the_library_reader_but_not_this_one(tmp_path):
    write_numbered(tmp_path / 'bag', 1000, BagWriterOptions(chunk_size=4096))
    src = mcap_files(tmp_path / 'bag')[0]
    intact = _library_messages(src)
    with open(src, 'rb') as fh:
        summary = make_reader(fh).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    cut = src.with_name('cut.mcap')
    cut.write_bytes(src.read_bytes()[:chunks[5].chunk_start_offset + 10])
    with pytest.raises(Exception):
        _library_messages(cut)
    report = BagReadReport(log=False)
    ours = _ours(cut, report)
    kept = [m for m in intact if m[2] <= chunks[4].message_end_time]
    assert report.truncated_files == 1 and ours == kept and kept


def test_facade_names_are_the_split_modules_objects():
    assert bags.read_messages is bag_reader.read_messages
    assert bags.open_bag is bag_reader.open_bag
    assert bags.BagWriter is bag_writer.BagWriter
    assert bags.BagMessage is bag_types.BagMessage
    assert bags.message_definition is bag_types.message_definition
    for name in bags.__all__:
        assert getattr(bags, name) is not None
