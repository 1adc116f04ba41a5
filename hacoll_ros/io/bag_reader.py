"""
Reading rosbag2 bags: bag directories, bare MCAP files and sqlite3 ``.db3`` files.

:func:`read_messages` yields :class:`~hacoll_ros.io.bag_types.BagMessage` objects (deserialized
with ``rosbags``; the field names are those of rclpy messages) in log-time order;
:func:`read_raw_messages` yields the CDR bytes without deserializing them; :func:`bag_info`
gives topics, counts and time range. All accept

- a rosbag2 bag directory (``metadata.yaml`` beside one or more ``.mcap`` / ``.db3`` files,
  split bags included; a directory without ``metadata.yaml``, as a killed recorder leaves it,
  is read from the storage files it holds),
- a bare ``.mcap`` file (any ros2-profile MCAP, with or without the rosbag2 metadata record),
- a bare rosbag2 sqlite3 ``.db3`` file.

Nothing a bag holds makes the reader crash or hang. Topics whose type cannot be decoded (e.g.
the ``.srv`` service-event schemas of real rosbag2 files, or an unknown type without a
definition) are skipped with one warning per topic; a truncated or corrupt file yields every
message that is readable (MCAP: every complete chunk that passes its CRC) and the
:class:`~hacoll_ros.io.bag_types.BagReadReport` says what was not.

What the libraries do and why some code is our own
    - MCAP records, chunk decompression and CRCs are the ``mcap`` package's
      (``StreamReader``, ``breakup_chunk``); the summary, statistics and chunk indexes come
      from its ``SeekingReader``; deserialization is ``rosbags``' CDR reader.
    - The message loop over those records is our own because the libraries' readers cannot
      do the job on the files this package must read: ``mcap``'s ``make_reader(...).
      iter_messages`` needs an intact summary for log-time order and raises at the first
      truncated record or corrupt chunk (losing the chunks after it, and on a file without
      a footer - a killed recorder - every message), and ``rosbags.rosbag2.Reader`` needs
      ``metadata.yaml`` and a complete file. Here a corrupt chunk is skipped and counted,
      a truncated file yields every complete chunk, and chunks are merged in log-time order
      with a one-chunk look-ahead (or sorted in memory when the chunk index says they are out
      of order).
    - sqlite3 files are read with ``sqlite3`` itself for the same reason (rows of a
      truncated ``.db3``, a missing ``metadata.yaml``, rosbag2's per-message zstd).
"""

from __future__ import annotations

from dataclasses import dataclass
import hashlib
import heapq
import logging
import os
from pathlib import Path
import shutil
import sqlite3
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import yaml

from hacoll_ros.core.errors import BagError
from hacoll_ros.io.bag_types import (_Decoder, BagInfo, BagMessage, BagReadReport, MCAP_MAGIC,
                                     parse_qos_profiles, RawBagMessage, SQLITE_MAGIC, TopicInfo)

LOG = logging.getLogger('hacoll_ros.io.bags')


# ------------------------------------------------------------------------------------------------
# Bag resolution

@dataclass(frozen=True)
class _StorageFile:
    path: Path
    storage: str                 # 'mcap' | 'sqlite3'
    message_compression: str = ''  # 'zstd' when rosbag2 compressed each message


def _sniff(path: Path) -> str | None:
    try:
        with open(path, 'rb') as fh:
            head = fh.read(16)
    except OSError:
        return None
    if head.startswith(MCAP_MAGIC):
        return 'mcap'
    if head.startswith(SQLITE_MAGIC):
        return 'sqlite3'
    return None


class Bag:
    """
    A resolved bag: its storage files, ``metadata.yaml`` (if any) and per-file readers.

    Use :func:`open_bag` to make one.
    """

    def __init__(self, path: Path, files: Sequence[_StorageFile],
                 metadata: Mapping[str, Any] | None):
        self.path = path
        self.files = tuple(files)
        self.metadata = dict(metadata or {})

    @property
    def storage(self) -> str:
        """``'mcap'`` or ``'sqlite3'`` (of the first file)."""
        return self.files[0].storage

    @property
    def custom_data(self) -> dict[str, str]:
        """``custom_data`` of ``metadata.yaml`` (empty mapping if none)."""
        data = self.metadata.get('custom_data') or {}
        return {str(k): str(v) for k, v in data.items()} if isinstance(data, Mapping) else {}

    def raw_messages(self, topics: Iterable[str] | None = None,
                     report: BagReadReport | None = None) -> Iterator[RawBagMessage]:
        """Yield serialized messages of all files in log-time order (:func:`read_raw_messages`)."""
        report = report if report is not None else BagReadReport()
        for raw, _ in self._raw_with_schema(topics, report):
            report.messages += 1
            yield raw

    def messages(self, topics: Iterable[str] | None = None,
                 report: BagReadReport | None = None) -> Iterator[BagMessage]:
        """Deserialized messages in log-time order (see :func:`read_messages`)."""
        report = report if report is not None else BagReadReport()
        for raw, decoded in _decode(self._raw_with_schema(topics, report), report):
            report.messages += 1
            yield BagMessage(raw.topic, raw.msgtype, raw.log_time_ns, decoded)

    def _raw_with_schema(self, topics, report):
        schemas: dict[str, tuple[str, str]] = {}
        # 'x' and '/x' name the same topic: rosbag2 stores fully qualified names, users and some
        # tools write relative ones.
        wanted = None if topics is None else {f'{p}{t.lstrip("/")}' for t in topics
                                              for p in ('', '/')}
        streams = [_iter_file(f, wanted, report, schemas) for f in self.files]
        merged = (streams[0] if len(streams) == 1
                  else heapq.merge(*streams, key=lambda m: m.log_time_ns))
        for raw in merged:
            yield raw, schemas.get(raw.topic, ('ros2msg', ''))

    def info(self) -> BagInfo:
        """Topics, types, counts and time range (fast path through MCAP summaries / SQL)."""
        topics: dict[str, TopicInfo] = {}
        start, end, total = None, None, 0
        complete = True
        notes: list[str] = []
        for f in self.files:
            part = _file_info(f)
            complete &= part['complete']
            notes += part.get('notes', [])
            total += part['count']
            if part['start'] is not None:
                start = part['start'] if start is None else min(start, part['start'])
                end = part['end'] if end is None else max(end, part['end'])
            for name, ti in part['topics'].items():
                if name in topics:
                    old = topics[name]
                    topics[name] = TopicInfo(name, old.msgtype, old.count + ti.count,
                                             old.serialization_format,
                                             old.offered_qos_profiles or ti.offered_qos_profiles,
                                             old.type_hash or ti.type_hash)
                else:
                    topics[name] = ti
        # QoS from metadata.yaml where the storage lacks it
        for entry in self.metadata.get('topics_with_message_count') or []:
            meta = entry.get('topic_metadata', {}) if isinstance(entry, Mapping) else {}
            name = meta.get('name')
            if name in topics and not topics[name].offered_qos_profiles:
                ti = topics[name]
                topics[name] = TopicInfo(ti.name, ti.msgtype, ti.count, ti.serialization_format,
                                         parse_qos_profiles(meta.get('offered_qos_profiles')),
                                         ti.type_hash or str(meta.get('type_description_hash')
                                                             or ''))
        notes += self._metadata_disagreements(start or 0, end or 0, total)
        return BagInfo(path=self.path, storage=self.storage,
                       files=tuple(f.path for f in self.files),
                       topics={n: (t.msgtype, t.count) for n, t in sorted(topics.items())},
                       start_ns=start or 0, end_ns=end or 0, message_count=total,
                       topic_info=dict(sorted(topics.items())), custom_data=self.custom_data,
                       complete=complete, notes=tuple(notes))

    def _metadata_disagreements(self, start: int, end: int, total: int) -> list[str]:
        """List where ``metadata.yaml`` disagrees with the files (whose values are used)."""
        meta = self.metadata
        if not meta:
            return []

        def ns(key: str, sub: str) -> int | None:
            v = meta.get(key)
            v = v.get(sub) if isinstance(v, Mapping) else None
            return int(v) if isinstance(v, (int, float)) else None
        said = {'start': ns('starting_time', 'nanoseconds_since_epoch'),
                'duration': ns('duration', 'nanoseconds'),
                'messages': meta.get('message_count')}
        seen = {'start': start, 'duration': max(0, end - start), 'messages': total}
        diff = [f'{k} {said[k]} (files: {seen[k]})' for k in ('start', 'duration', 'messages')
                if isinstance(said[k], int) and said[k] != seen[k] and (total or said[k])]
        if not diff:
            return []
        return ['metadata.yaml disagrees with the messages: ' + ', '.join(diff)
                + '; the values from the messages are shown (hacoll bag-reindex rewrites it)']


def open_bag(path: str | os.PathLike) -> Bag:
    """
    Resolve a bag directory, a bare ``.mcap`` or a ``.db3`` file.

    Raises
    ------
    BagError
        The path does not exist or is not a bag (no storage file with MCAP or sqlite magic).

    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such file or directory')
    if path.is_file():
        kind = _sniff(path)
        if kind is None:
            raise BagError(f'{path}: not a bag (neither MCAP nor sqlite3)')
        meta = _load_metadata(path.parent / 'metadata.yaml')
        comp = ''
        if meta and meta.get('compression_mode') == 'message':
            comp = str(meta.get('compression_format') or '')
        return Bag(path, [_StorageFile(path, kind, comp)], meta)
    meta = _load_metadata(path / 'metadata.yaml')
    files: list[_StorageFile] = []
    if meta:
        if meta.get('compression_mode') == 'file':
            raise BagError(f'{path}: file-compressed rosbag2 bags are not supported; '
                           'decompress the files first')
        comp = str(meta.get('compression_format') or '') \
            if meta.get('compression_mode') == 'message' else ''
        listed = [path / p for p in meta.get('relative_file_paths') or []]
        for p in listed:
            kind = _sniff(p) if p.exists() else None
            if kind is None:
                LOG.warning('%s: listed file %s missing or not a storage file', path, p.name)
                continue
            files.append(_StorageFile(p, kind, comp))
        # files left by a split that metadata.yaml does not list yet
        extra = sorted(set(_storage_files(path)) - set(listed))
        files += [_StorageFile(p, _sniff(p)) for p in extra if _sniff(p)]
    else:
        files = [_StorageFile(p, k) for p in _storage_files(path) if (k := _sniff(p))]
    if not files:
        raise BagError(f'{path}: not a bag (no .mcap or .db3 file)')
    return Bag(path, files, meta)


def _storage_files(directory: Path) -> list[Path]:
    found = [p for p in directory.iterdir()
             if p.is_file() and p.suffix in ('.mcap', '.db3')]

    def key(p: Path):
        stem = p.stem
        tail = stem.rsplit('_', 1)[-1]
        return (stem.rsplit('_', 1)[0], int(tail) if tail.isdigit() else -1, p.name)
    return sorted(found, key=key)


def _load_metadata(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as exc:
        LOG.warning('%s: unreadable (%s); reading the storage files directly', path, exc)
        return None
    if not isinstance(data, Mapping):
        return None
    info = data.get('rosbag2_bagfile_information')
    return dict(info) if isinstance(info, Mapping) else None


# ------------------------------------------------------------------------------------------------
# MCAP reading (streaming, chunk by chunk, robust to truncation and corruption)

def _mcap_records(path: Path, report: BagReadReport, *, emit_chunks: bool = True):
    """Yield top-level MCAP records until the footer or the first unreadable byte."""
    from mcap.stream_reader import StreamReader
    size = path.stat().st_size
    try:
        fh = open(path, 'rb')
    except OSError as exc:
        report._problem(f'{path}: cannot open: {exc}')
        return
    with fh:
        reader = StreamReader(fh, emit_chunks=emit_chunks, validate_crcs=False,
                              record_size_limit=size)
        footer = False
        try:
            for rec in reader.records:
                if type(rec).__name__ == 'Footer':
                    footer = True
                yield rec
        except Exception as exc:  # noqa: BLE001 - any decode error means "stop here"
            report.truncated_files += 1
            if type(exc).__name__ == 'EndOfFile':
                why = 'the file ends inside a record (truncated)'
            else:
                why = f'{type(exc).__name__}: {exc}'
            report._problem(f'{path}: unreadable after byte {fh.tell()} of {size} ({why}); '
                            'kept what came before')
            return
        if not footer:
            report.truncated_files += 1
            report._problem(f'{path}: ends without an MCAP footer')


def _chunk_records(chunk, path: Path, report: BagReadReport) -> list:
    from mcap.stream_reader import breakup_chunk
    try:
        return breakup_chunk(chunk, validate_crc=True)
    except Exception as exc:  # noqa: BLE001 - decompression, CRC or framing errors
        report.corrupt_chunks += 1
        report._problem(f'{path}: corrupt chunk [{chunk.message_start_time}, '
                        f'{chunk.message_end_time}] skipped ({type(exc).__name__}: {exc})')
        return []


def _iter_mcap(f: _StorageFile, wanted: set[str] | None, report: BagReadReport,
               schemas_out: dict[str, tuple[str, str]] | None = None
               ) -> Iterator[RawBagMessage]:
    """
    Messages of one MCAP file in log-time order.

    Chunks are read in file order; messages are sorted within a chunk and merged with a
    one-chunk look-ahead, which gives exact log-time order whenever chunk start times do not
    decrease along the file (true for rosbag2 and for :class:`BagWriter`). A file whose chunks
    are out of order (known from its chunk index) is sorted in memory instead.
    """
    path = f.path
    report.files.append(str(path))
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    heap: list[tuple[int, int, RawBagMessage]] = []
    seq = 0
    buffered: list[tuple[int, int, RawBagMessage]] | None = None  # full-sort mode
    if _chunks_out_of_order(path):
        LOG.info('%s: chunks out of time order; sorting in memory', path)
        buffered = []

    def handle(rec) -> list[RawBagMessage]:
        kind = type(rec).__name__
        if kind == 'Schema':
            schemas[rec.id] = rec
        elif kind == 'Channel':
            channels[rec.id] = rec
            if schemas_out is not None and rec.topic not in schemas_out:
                sch = schemas.get(rec.schema_id)
                if sch is not None:
                    schemas_out[rec.topic] = (sch.encoding, sch.data.decode('utf-8', 'replace'))
        elif kind == 'Message':
            ch = channels.get(rec.channel_id)
            if ch is None:
                report.decode_errors += 1
                return []
            if wanted is not None and ch.topic not in wanted:
                return []
            sch = schemas.get(ch.schema_id)
            msgtype = sch.name if sch is not None else ''
            return [RawBagMessage(ch.topic, msgtype, int(rec.log_time), bytes(rec.data),
                                  int(rec.publish_time))]
        return []

    for rec in _mcap_records(path, report):
        kind = type(rec).__name__
        if kind == 'Chunk':
            out: list[RawBagMessage] = []
            for inner in _chunk_records(rec, path, report):
                out += handle(inner)
            if buffered is not None:
                for m in out:
                    buffered.append((m.log_time_ns, seq, m))
                    seq += 1
                continue
            start = int(rec.message_start_time)
            while heap and heap[0][0] < start:
                yield heapq.heappop(heap)[2]
            for m in out:
                heapq.heappush(heap, (m.log_time_ns, seq, m))
                seq += 1
        elif kind == 'Message':
            # unchunked files: messages appear in write order
            for m in handle(rec):
                if buffered is not None:
                    buffered.append((m.log_time_ns, seq, m))
                else:
                    heapq.heappush(heap, (m.log_time_ns, seq, m))
                seq += 1
        elif kind in ('DataEnd', 'Footer'):
            break
        else:
            handle(rec)
    if buffered is not None:
        buffered.sort(key=lambda t: (t[0], t[1]))
        for _, _, m in buffered:
            yield m
    while heap:
        yield heapq.heappop(heap)[2]


def _mcap_summary(path: Path):
    """Return the summary of an MCAP file, or None without a readable footer/summary."""
    from mcap.reader import SeekingReader
    try:
        with open(path, 'rb') as fh:
            return SeekingReader(fh).get_summary()
    except Exception:  # noqa: BLE001 - truncated/corrupt: no summary
        return None


def _chunks_out_of_order(path: Path) -> bool:
    summary = _mcap_summary(path)
    if summary is None or not summary.chunk_indexes:
        return False
    idx = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    starts = [c.message_start_time for c in idx]
    return any(b < a for a, b in zip(starts, starts[1:]))


def _stats_disagree(summary) -> str:
    """
    Why the Statistics record of an MCAP summary cannot be trusted for the time range, or ''.

    The chunk indexes carry each chunk's first and last log time: their range must be the
    Statistics range (some writers left ``message_start_time`` at 0, or never updated it). A
    file with messages but no chunk index cannot be checked and is scanned.
    """
    st = summary.statistics
    n = int(st.message_count)
    if not n:
        return ''
    if not summary.chunk_indexes:
        return 'no chunk index to check the Statistics record against'
    start = min(int(c.message_start_time) for c in summary.chunk_indexes)
    end = max(int(c.message_end_time) for c in summary.chunk_indexes)
    if (start, end) != (int(st.message_start_time), int(st.message_end_time)):
        return (f'Statistics record says {int(st.message_start_time)}..'
                f'{int(st.message_end_time)} ns, the chunks hold {start}..{end} ns')
    return ''


def _mcap_info(path: Path) -> dict[str, Any]:
    summary = _mcap_summary(path)
    topics: dict[str, TopicInfo] = {}
    why = _stats_disagree(summary) if summary is not None and summary.statistics is not None \
        else ''
    if why:
        scanned = _mcap_scan_info(path)
        if (scanned['start'], scanned['end']) != (int(summary.statistics.message_start_time),
                                                  int(summary.statistics.message_end_time)):
            scanned['notes'] = [f'{path.name}: {why}; start and duration taken from the '
                                f'messages ({scanned["start"]}..{scanned["end"]} ns)']
        scanned['complete'] = True
        return scanned
    if summary is not None and summary.statistics is not None:
        st = summary.statistics
        for cid, ch in summary.channels.items():
            sch = summary.schemas.get(ch.schema_id)
            count = int(st.channel_message_counts.get(cid, 0))
            prev = topics.get(ch.topic)
            topics[ch.topic] = TopicInfo(
                ch.topic, sch.name if sch else '', count + (prev.count if prev else 0),
                ch.message_encoding,
                parse_qos_profiles(ch.metadata.get('offered_qos_profiles')),
                ch.metadata.get('topic_type_hash', ''))
        n = int(st.message_count)
        return {'topics': topics, 'count': n,
                'start': int(st.message_start_time) if n else None,
                'end': int(st.message_end_time) if n else None, 'complete': True}
    # no summary: scan (decompressing, not deserializing); problems are the reader's to report
    LOG.info('%s has no summary; counting by scanning', path)
    return _mcap_scan_info(path)


def _mcap_scan_info(path: Path) -> dict[str, Any]:
    """Topics, counts and time range of an MCAP file from its messages (a full scan)."""
    topics: dict[str, TopicInfo] = {}
    report = BagReadReport(log=False)
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    start = end = None
    chans: dict[int, Any] = {}
    for m in _iter_mcap(_StorageFile(path, 'mcap'), None, report):
        counts[m.topic] = counts.get(m.topic, 0) + 1
        types[m.topic] = m.msgtype
        start = m.log_time_ns if start is None else min(start, m.log_time_ns)
        end = m.log_time_ns if end is None else max(end, m.log_time_ns)
    for rec in _mcap_records(path, BagReadReport(log=False)):
        if type(rec).__name__ == 'Chunk':
            for inner in _chunk_records(rec, path, BagReadReport(log=False)):
                if type(inner).__name__ == 'Channel':
                    chans[inner.id] = inner
        elif type(rec).__name__ == 'Channel':
            chans[rec.id] = rec
    qos = {ch.topic: ch.metadata for ch in chans.values()}
    for name, n in counts.items():
        meta = qos.get(name, {})
        topics[name] = TopicInfo(name, types[name], n, 'cdr',
                                 parse_qos_profiles(meta.get('offered_qos_profiles')),
                                 meta.get('topic_type_hash', ''))
    return {'topics': topics, 'count': sum(counts.values()), 'start': start, 'end': end,
            'complete': not report.truncated_files and not report.corrupt_chunks}


# ------------------------------------------------------------------------------------------------
# sqlite3 (.db3) reading

def _connect_ro(path: Path) -> sqlite3.Connection:
    return sqlite3.connect(f'file:{path}?mode=ro&immutable=1', uri=True)


def _db3_topics(con: sqlite3.Connection) -> dict[int, tuple[str, str, str, str]]:
    cols = [r[1] for r in con.execute('PRAGMA table_info(topics)')]
    want = ['id', 'name', 'type', 'serialization_format']
    extra = 'offered_qos_profiles' if 'offered_qos_profiles' in cols else "''"
    rows = con.execute(f'SELECT {", ".join(want)}, {extra} FROM topics').fetchall()
    return {int(r[0]): (str(r[1]), str(r[2]), str(r[3]), str(r[4] or '')) for r in rows}


def _db3_definitions(con: sqlite3.Connection) -> dict[str, tuple[str, str]]:
    try:
        rows = con.execute('SELECT topic_type, encoding, encoded_message_definition '
                           'FROM message_definitions').fetchall()
    except sqlite3.DatabaseError:
        return {}
    return {str(t): (str(e), str(d or '')) for t, e, d in rows}


def _patched_copy(path: Path) -> Path | None:
    """
    Copy a truncated sqlite file, its header claiming only the pages present.

    sqlite refuses a file shorter than its header's page count ("malformed") before reading
    a single row; with the count corrected, every page that is present stays readable.
    """
    import struct
    import tempfile
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if len(data) < 100 or not data.startswith(SQLITE_MAGIC):
        return None
    page = struct.unpack('>H', data[16:18])[0]
    page = 65536 if page == 1 else page
    if page < 512:
        return None
    pages = len(data) // page
    if pages < 1:
        return None
    fixed = bytearray(data[:pages * page])
    fixed[28:32] = struct.pack('>I', pages)
    tmp = Path(tempfile.mkdtemp(prefix='hacoll_db3_')) / path.name
    tmp.write_bytes(bytes(fixed))
    return tmp


def _open_db3(path: Path, report: BagReadReport):
    """Open a .db3 read-only: (connection, temporary copy or None); repairs a cut header."""
    try:
        con = _connect_ro(path)
        con.execute('SELECT count(*) FROM sqlite_master').fetchall()
        return con, None
    except sqlite3.DatabaseError as exc:
        first = exc
    tmp = _patched_copy(path)
    if tmp is not None:
        try:
            con = _connect_ro(tmp)
            con.execute('SELECT count(*) FROM sqlite_master').fetchall()
            report.truncated_files += 1
            report._problem(f'{path}: sqlite3 file truncated or damaged ({first}); '
                            'reading the pages that are present')
            return con, tmp
        except sqlite3.DatabaseError:
            _remove_tmp(tmp)
    report.truncated_files += 1
    report._problem(f'{path}: unreadable sqlite3 bag ({first})')
    return None, None


def _remove_tmp(tmp: Path | None) -> None:
    if tmp is not None:
        shutil.rmtree(tmp.parent, ignore_errors=True)


def _scan_rows(con: sqlite3.Connection, where: str, after_ts: int | None) -> list[tuple]:
    """Rows readable in rowid order, resyncing past damaged pages (a bounded number of tries)."""
    rows: list[tuple] = []
    last, skip, failures = -1, 1, 0
    while failures < 24:
        try:
            cur = con.execute(f'SELECT id, topic_id, timestamp, data FROM messages {where} '
                              f'{"AND" if where else "WHERE"} id > ? ORDER BY id', (last,))
            for row in cur:
                last = int(row[0])
                skip = 1
                if after_ts is None or row[2] > after_ts:
                    rows.append(row)
            break
        except sqlite3.DatabaseError:
            failures += 1
            last += skip
            skip *= 4
    rows.sort(key=lambda r: (r[2], r[0]))
    return rows


def _iter_db3(f: _StorageFile, wanted: set[str] | None, report: BagReadReport,
              schemas_out: dict[str, tuple[str, str]] | None = None
              ) -> Iterator[RawBagMessage]:
    path = f.path
    report.files.append(str(path))
    decompress: Callable[[bytes], bytes] | None = None
    if f.message_compression == 'zstd':
        import zstandard
        decompress = zstandard.ZstdDecompressor().decompress
    elif f.message_compression:
        report._problem(f'{path}: unsupported message compression {f.message_compression!r}')
        return
    con, tmp = _open_db3(path, report)
    if con is None:
        return
    try:
        try:
            topics = _db3_topics(con)
            defs = _db3_definitions(con)
        except sqlite3.DatabaseError as exc:
            if tmp is None:
                report.truncated_files += 1
            report._problem(f'{path}: topics table unreadable ({exc})')
            return
        if schemas_out is not None:
            for name, msgtype, _, _ in topics.values():
                schemas_out.setdefault(name, defs.get(msgtype, ('ros2msg', '')))
        ids = [tid for tid, t in topics.items() if wanted is None or t[0] in wanted]
        if not ids:
            return
        where = f'WHERE topic_id IN ({",".join(str(i) for i in ids)})'

        def message(tid, ts, data):
            data = bytes(data)
            if decompress is not None:
                try:
                    data = decompress(data)
                except Exception:  # noqa: BLE001 - a corrupt compressed message
                    report.decode_errors += 1
                    return None
            name, msgtype, _, _ = topics[tid]
            return RawBagMessage(name, msgtype, int(ts), data)

        last_ts = None
        try:
            cur = con.execute(f'SELECT topic_id, timestamp, data FROM messages {where} '
                              'ORDER BY timestamp, id')
            for tid, ts, data in cur:
                m = message(tid, ts, data)
                last_ts = int(ts)
                if m is not None:
                    yield m
            return
        except sqlite3.DatabaseError as exc:
            if tmp is None:
                report.truncated_files += 1
            report._problem(f'{path}: sqlite3 stopped in time order ({exc}); '
                            'scanning the remaining rows')
        # the timestamp index or some table pages are damaged: scan what rows remain
        for _, tid, ts, data in _scan_rows(con, where, last_ts):
            m = message(tid, ts, data)
            if m is not None:
                yield m
    finally:
        con.close()
        _remove_tmp(tmp)


def _db3_info(path: Path) -> dict[str, Any]:
    try:
        con = _connect_ro(path)
        topics = _db3_topics(con)
        rows = con.execute('SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) '
                           'FROM messages GROUP BY topic_id').fetchall()
        hashes: dict[str, str] = {}
        cols = [r[1] for r in con.execute('PRAGMA table_info(topics)')]
        if 'type_description_hash' in cols:
            for name, h in con.execute('SELECT name, type_description_hash FROM topics'):
                hashes[str(name)] = str(h or '')
        con.close()
    except sqlite3.DatabaseError as exc:
        LOG.info('%s: %s; counting by scanning', path, exc)
        report = BagReadReport(log=False)
        counts: dict[str, tuple[str, int]] = {}
        start = end = None
        for m in _iter_db3(_StorageFile(path, 'sqlite3'), None, report):
            counts[m.topic] = (m.msgtype, counts.get(m.topic, ('', 0))[1] + 1)
            start = m.log_time_ns if start is None else min(start, m.log_time_ns)
            end = m.log_time_ns if end is None else max(end, m.log_time_ns)
        return {'topics': {n: TopicInfo(n, t, c) for n, (t, c) in counts.items()},
                'count': sum(c for _, c in counts.values()), 'start': start, 'end': end,
                'complete': False}
    stats = {int(t): (int(c), int(a), int(b)) for t, c, a, b in rows}
    out: dict[str, TopicInfo] = {}
    for tid, (name, msgtype, fmt, qos) in topics.items():
        c = stats.get(tid, (0, 0, 0))[0]
        out[name] = TopicInfo(name, msgtype, c, fmt, parse_qos_profiles(qos),
                              hashes.get(name, ''))
    starts = [a for c, a, _ in stats.values() if c]
    ends = [b for c, _, b in stats.values() if c]
    return {'topics': out, 'count': sum(c for c, _, _ in stats.values()),
            'start': min(starts) if starts else None, 'end': max(ends) if ends else None,
            'complete': True}


def _iter_file(f: _StorageFile, wanted, report, schemas_out=None) -> Iterator[RawBagMessage]:
    if f.storage == 'mcap':
        return _iter_mcap(f, wanted, report, schemas_out)
    return _iter_db3(f, wanted, report, schemas_out)


def _file_info(f: _StorageFile) -> dict[str, Any]:
    return _mcap_info(f.path) if f.storage == 'mcap' else _db3_info(f.path)


#: (msgtype, encoding, schema digest) -> (decoder or None, reason): building a decoder
#: registers and compiles the types, which costs more than reading a small bag.
_DECODERS: dict[tuple[str, str, str], tuple[_Decoder | None, str]] = {}


def _decoder_for(key: tuple[str, str, str], encoding: str, text: str
                 ) -> tuple[_Decoder | None, str]:
    hit = _DECODERS.get(key)
    if hit is None:
        try:
            hit = (_Decoder(key[0], encoding, text), '')
        except BagError as exc:
            hit = (None, str(exc))
        if len(_DECODERS) > 512:
            _DECODERS.clear()
        _DECODERS[key] = hit
    return hit


def _decode(items: Iterator[tuple[RawBagMessage, tuple[str, str]]], report: BagReadReport
            ) -> Iterator[tuple[RawBagMessage, object]]:
    decoders: dict[tuple[str, str, str], _Decoder | None] = {}
    bad_topics: set[str] = set()
    for raw, (encoding, text) in items:
        if raw.topic in report.undecodable_topics:
            report.undecodable += 1
            continue
        key = (raw.msgtype, encoding, hashlib.sha1(text.encode()).hexdigest() if text else '')
        dec = decoders.get(key, False)
        if dec is False:
            dec, reason = _decoder_for(key, encoding, text)
            decoders[key] = dec
            if dec is None:
                report.undecodable_topics[raw.topic] = reason
                LOG.warning('skipping topic %s (%s): %s', raw.topic, raw.msgtype, reason)
        if dec is None:
            report.undecodable_topics.setdefault(raw.topic, 'type cannot be decoded')
            report.undecodable += 1
            continue
        try:
            msg = dec(raw.data)
        except Exception as exc:  # noqa: BLE001 - corrupt bytes
            report.decode_errors += 1
            if raw.topic not in bad_topics:
                bad_topics.add(raw.topic)
                LOG.warning('topic %s: a message failed to deserialize (%s: %s); counting '
                            'further failures silently', raw.topic, type(exc).__name__, exc)
            continue
        yield raw, msg


# ------------------------------------------------------------------------------------------------
# Public reading functions

def read_messages(path: str | os.PathLike, topics: Iterable[str] | None = None,
                  report: BagReadReport | None = None) -> Iterator[BagMessage]:
    """
    Deserialized messages of a bag in log-time order.

    Parameters
    ----------
    path : str or PathLike
        Bag directory, bare ``.mcap`` or ``.db3`` file.
    topics : iterable of str, optional
        Only these topics (default: all).
    report : BagReadReport, optional
        Filled with counts of what was read and what was skipped.

    Raises
    ------
    BagError
        The path is not a bag. Problems inside the bag are reported, never raised.

    """
    return open_bag(path).messages(topics, report)


def read_raw_messages(path: str | os.PathLike, topics: Iterable[str] | None = None,
                      report: BagReadReport | None = None) -> Iterator[RawBagMessage]:
    """Yield the serialized (CDR) messages of a bag in log-time order (:func:`read_messages`)."""
    return open_bag(path).raw_messages(topics, report)


def bag_info(path: str | os.PathLike) -> BagInfo:
    """
    Topics, types, message counts and time range of a bag.

    Raises
    ------
    BagError
        The path is not a bag.

    """
    return open_bag(path).info()
