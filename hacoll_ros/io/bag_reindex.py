"""
Repair an unfinished rosbag2 bag so that standard tools open it (like ``ros2 bag reindex``).

A recorder killed outright (SIGKILL, power loss) leaves MCAP files without summary and footer
and no ``metadata.yaml``: the ``rosbags`` Reader needs ``metadata.yaml`` (and a valid footer),
and the ``mcap`` library's default reader (mcap 1.6: ``make_reader(f)`` is a ``SeekingReader``)
reads the footer from the last bytes of the file, finds chunk data there and raises (e.g.
``RecordLengthLimitExceeded``) before yielding a single message - it falls back to a linear
scan only when a valid footer says there is no summary. :func:`reindex_bag`

- rewrites every MCAP file that lacks a valid summary/footer: the readable records (every
  complete chunk that passes its CRC, every top-level message, schema, channel and metadata
  record) are copied into a new file with summary, indexes and footer, chunk by chunk in the
  original order. The new file is written beside the old one, fsynced, checked by reading it
  back with the ``mcap`` library, and only then renamed over it. When anything of the old file
  was unreadable (a cut tail, corrupt chunks), the old bytes are kept as ``<file>.orig``
  (``backup=False`` drops them); a file that already has a valid summary is left untouched;
- writes ``metadata.yaml`` (rosbag2 version 9) from the messages themselves: counts per topic
  and per file, start and duration, topic types, serialization format, offered QoS profiles and
  type hashes from the channels (or the old ``metadata.yaml``), ``custom_data`` from the old
  ``metadata.yaml`` or from the writer's :data:`~hacoll_ros.io.bags.RECORDING_MARKER`;
- removes the marker last, so an interrupted reindex is simply run again.

``.db3`` (sqlite3) bags get ``metadata.yaml`` only; their files are not rewritten.
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from hacoll_ros.core.errors import BagError
from hacoll_ros.io import bag_reader as _bags
from hacoll_ros.io.bags import (BagReadReport, open_bag, parse_qos_profiles, RECORDING_MARKER,
                                rosbag2_metadata, TopicInfo, write_metadata_yaml)

LOG = logging.getLogger(__name__)

__all__ = ['FileRepair', 'ReindexResult', 'reindex_bag', 'is_unfinished', 'writer_alive',
           'find_unfinished']


@dataclass
class FileRepair:
    """
    What :func:`reindex_bag` did to one storage file.

    Attributes
    ----------
    path : Path
        The storage file.
    messages : int
        Messages it holds now (after the rewrite).
    rewritten : bool
        True when the file lacked a valid summary/footer and was rewritten.
    dropped_bytes : int
        Bytes at the end of the old file that were not a complete record (a cut tail).
    corrupt_chunks : int
        Chunks of the old file that failed decompression or their CRC (their messages lost).
    orphan_messages : int
        Messages of the old file whose channel was never declared (not copied).
    backup : Path or None
        Where the old bytes were kept (``<file>.orig``), when something was unreadable.

    """

    path: Path
    messages: int = 0
    rewritten: bool = False
    dropped_bytes: int = 0
    corrupt_chunks: int = 0
    orphan_messages: int = 0
    backup: Path | None = None


@dataclass
class ReindexResult:
    """
    Outcome of :func:`reindex_bag`.

    Attributes
    ----------
    path : Path
        The bag directory (or bare file).
    files : list of FileRepair
        One entry per storage file.
    topics : dict
        Topic -> message count written to ``metadata.yaml``.
    start_ns, end_ns : int
        First and last log time over all messages (0 for an empty bag).
    metadata : Path or None
        The ``metadata.yaml`` written (None for a bare file).
    was_unfinished : bool
        The bag had the writer's marker or no ``metadata.yaml``.

    """

    path: Path
    files: list[FileRepair] = field(default_factory=list)
    topics: dict[str, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    metadata: Path | None = None
    was_unfinished: bool = False

    @property
    def message_count(self) -> int:
        """Messages in the bag after the repair."""
        return sum(f.messages for f in self.files)

    @property
    def lost(self) -> bool:
        """Tell whether part of an old file was unreadable (kept in the backups, if any)."""
        return any(f.dropped_bytes or f.corrupt_chunks or f.orphan_messages for f in self.files)

    def summary(self) -> str:
        """One line: what was rewritten, counted and dropped."""
        rewritten = [f.path.name for f in self.files if f.rewritten]
        text = (f'{self.path}: {self.message_count} messages on {len(self.topics)} topic(s) in '
                f'{len(self.files)} file(s), {(self.end_ns - self.start_ns) / 1e9:.3f} s; '
                f'rewritten: {", ".join(rewritten) or "none"}')
        for f in self.files:
            lost = []
            if f.dropped_bytes:
                lost.append(f'{f.dropped_bytes} bytes of an incomplete record at the end')
            if f.corrupt_chunks:
                lost.append(f'{f.corrupt_chunks} corrupt chunk(s)')
            if f.orphan_messages:
                lost.append(f'{f.orphan_messages} message(s) without channel')
            if lost:
                kept = f'; old bytes kept in {f.backup.name}' if f.backup else ''
                text += f'; {f.path.name}: unreadable: {", ".join(lost)}{kept}'
        if self.metadata is not None:
            text += f'; wrote {self.metadata.name}'
        return text


def _read_marker(directory: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load((directory / RECORDING_MARKER).read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError):
        return {}
    return data if isinstance(data, dict) else {}


def is_unfinished(directory: str | os.PathLike) -> bool:
    """Tell whether a bag directory was left unfinished (writer's marker, or no metadata)."""
    d = Path(directory)
    if not d.is_dir():
        return False
    if (d / RECORDING_MARKER).exists():
        return True
    return not (d / 'metadata.yaml').exists() and any(
        p.suffix == '.mcap' for p in d.iterdir() if p.is_file())


def writer_alive(directory: str | os.PathLike) -> int | None:
    """
    Return the pid of the process still writing this bag, or None.

    Read from the marker: the same host and a live process whose command line names a
    Python or a hacoll recorder (a pid reused by an unrelated program does not count).
    """
    marker = _read_marker(Path(directory))
    pid = marker.get('pid')
    if not isinstance(pid, int) or marker.get('host') != socket.gethostname():
        return None
    if pid == os.getpid():
        return pid
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        return pid
    try:
        cmdline = Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ')
    except OSError:
        return pid
    return pid if (b'python' in cmdline or b'session_recorder' in cmdline) else None


def find_unfinished(output_dir: str | os.PathLike) -> list[Path]:
    """
    List the bag directories directly under ``output_dir`` that a dead writer left unfinished.

    Only directories with the :data:`~hacoll_ros.io.bags.RECORDING_MARKER` of a writer that
    no longer runs: a directory without ``metadata.yaml`` but without the marker may be
    another tool's recording in progress (``ros2 bag record`` writes ``metadata.yaml`` only at
    the end), and rewriting a file another process appends to would lose its data.
    """
    base = Path(output_dir)
    if not base.is_dir():
        return []
    return sorted(d for d in base.iterdir()
                  if d.is_dir() and (d / RECORDING_MARKER).exists() and writer_alive(d) is None)


# ------------------------------------------------------------------------------------------------
# MCAP

class _Scan:
    """Walk the top-level records of an MCAP file; remembers where the readable part ends."""

    def __init__(self, path: Path):
        self.path = path
        self.size = path.stat().st_size
        self.good_end = 0
        self.footer = False
        self.error = ''

    def records(self):
        from mcap.stream_reader import StreamReader
        with open(self.path, 'rb') as fh:
            reader = StreamReader(fh, emit_chunks=True, validate_crcs=False,
                                  record_size_limit=max(self.size, 1 << 20))
            try:
                for rec in reader.records:
                    self.good_end = fh.tell()
                    if type(rec).__name__ == 'Footer':
                        self.footer = True
                    yield rec
            except Exception as exc:  # noqa: BLE001 - a cut or garbage: the readable part ends
                self.error = f'{type(exc).__name__}: {exc}'


def _compression_of(path: Path):
    """Return the first chunk's compression (the rewrite keeps it); none without chunks."""
    from mcap.writer import CompressionType
    names = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}
    for rec in _Scan(path).records():
        if type(rec).__name__ == 'Chunk':
            comp = names.get(rec.compression, CompressionType.NONE)
            if comp == CompressionType.LZ4:
                try:
                    import lz4  # noqa: F401
                except ImportError:
                    comp = CompressionType.ZSTD
            return comp
    return CompressionType.NONE


def _mcap_complete(path: Path) -> bool:
    return _bags._mcap_summary(path) is not None


class _FileStats:
    def __init__(self):
        self.count = 0
        self.start: int | None = None
        self.end: int | None = None
        self.topics: dict[str, int] = {}

    def add(self, topic: str, t: int) -> None:
        self.count += 1
        self.topics[topic] = self.topics.get(topic, 0) + 1
        self.start = t if self.start is None else min(self.start, t)
        self.end = t if self.end is None else max(self.end, t)


def _repair_mcap(path: Path, channels_out: dict[str, tuple[Any, Any]], backup: bool
                 ) -> tuple[FileRepair, _FileStats]:
    """Count (and, without a valid summary, rewrite) one MCAP file."""
    repair = FileRepair(path)
    stats = _FileStats()
    complete = _mcap_complete(path)
    scan = _Scan(path)
    report = BagReadReport(log=False)
    tmp = path.with_name(path.name + '.reindex.tmp')
    writer = fh = None
    if not complete:
        from mcap.writer import Writer
        if tmp.exists():
            tmp.unlink()                     # left by an interrupted reindex: ours to remove
        fh = open(tmp, 'xb')
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    new_schema: dict[int, int] = {}
    new_channel: dict[int, int] = {}

    def on_schema(rec):
        schemas[rec.id] = rec
        if writer is not None and rec.id not in new_schema:
            new_schema[rec.id] = writer.register_schema(rec.name, rec.encoding, bytes(rec.data))

    def on_channel(rec):
        channels[rec.id] = rec
        sch = schemas.get(rec.schema_id)
        channels_out.setdefault(rec.topic, (rec, sch))
        if writer is not None and rec.id not in new_channel:
            if rec.schema_id and rec.schema_id not in new_schema:
                return                     # schema unknown: its messages become orphans
            new_channel[rec.id] = writer.register_channel(
                rec.topic, rec.message_encoding, new_schema.get(rec.schema_id, 0),
                dict(rec.metadata))

    def on_message(rec):
        ch = channels.get(rec.channel_id)
        if ch is None or (writer is not None and rec.channel_id not in new_channel):
            repair.orphan_messages += 1
            return
        stats.add(ch.topic, int(rec.log_time))
        if writer is not None:
            writer.add_message(new_channel[rec.channel_id], int(rec.log_time), bytes(rec.data),
                               int(rec.publish_time), sequence=int(rec.sequence))

    def dispatch(rec):
        kind = type(rec).__name__
        if kind == 'Schema':
            on_schema(rec)
        elif kind == 'Channel':
            on_channel(rec)
        elif kind == 'Message':
            on_message(rec)

    try:
        for rec in scan.records():
            kind = type(rec).__name__
            if kind == 'Header' and fh is not None and writer is None:
                # chunks are finished where the source's end, never by mcap's size rule
                writer = Writer(fh, chunk_size=1 << 62, compression=_compression_of(path))
                writer.start(profile=rec.profile, library=f'{rec.library} (reindexed by hacoll)')
            elif kind == 'Chunk':
                for inner in _bags._chunk_records(rec, path, report):
                    dispatch(inner)
                if writer is not None:
                    writer.flush()           # one output chunk per input chunk
            elif kind == 'Metadata':
                if writer is not None:
                    writer.add_metadata(rec.name, dict(rec.metadata))
            elif kind == 'Attachment':
                if writer is not None:
                    writer.add_attachment(int(rec.log_time), int(rec.create_time), rec.name,
                                          rec.media_type, bytes(rec.data))
            elif kind in ('DataEnd', 'Footer'):
                break
            else:
                dispatch(rec)
        repair.corrupt_chunks = report.corrupt_chunks
        if complete:
            return repair, stats
        if writer is None:
            raise BagError(f'{path}: no readable MCAP header; nothing to rebuild')
        writer.finish()
        fh.flush()
        os.fsync(fh.fileno())
        fh.close()
        fh = None
        _check_rewrite(tmp, stats.count)
        repair.rewritten = True
        repair.dropped_bytes = 0 if scan.footer else max(0, scan.size - scan.good_end)
        if backup and (repair.dropped_bytes or repair.corrupt_chunks or repair.orphan_messages):
            repair.backup = _keep_backup(path)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
        return repair, stats
    finally:
        if fh is not None:
            fh.close()
        if tmp.exists():
            tmp.unlink()
        repair.messages = stats.count


def _check_rewrite(tmp: Path, expected: int) -> None:
    """Read the rewritten file back with the mcap library's default reader."""
    from mcap.reader import make_reader
    try:
        with open(tmp, 'rb') as f:
            reader = make_reader(f)
            if reader.get_summary() is None:
                raise BagError('no summary')
            n = sum(1 for _ in reader.iter_messages())
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise BagError(f'{tmp}: the rewritten file does not read back ({exc}); the original '
                       'is untouched') from None
    if n != expected:
        raise BagError(f'{tmp}: the rewritten file holds {n} messages, not {expected}; the '
                       'original is untouched')


def _keep_backup(path: Path) -> Path:
    backup = path.with_name(path.name + '.orig')
    k = 1
    while backup.exists():
        backup = path.with_name(f'{path.name}.orig{k}')
        k += 1
    try:
        os.link(path, backup)
    except OSError:
        shutil.copy2(path, backup)
    return backup


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# ------------------------------------------------------------------------------------------------
# The whole bag

def reindex_bag(path: str | os.PathLike, *, backup: bool = True,
                force: bool = False) -> ReindexResult:
    """
    Make a bag readable by standard tools: valid MCAP summaries and a true ``metadata.yaml``.

    Parameters
    ----------
    path : str or PathLike
        A bag directory (``metadata.yaml`` is rebuilt) or a bare ``.mcap`` file (only the file
        is repaired).
    backup : bool
        Keep the old bytes of a rewritten file as ``<file>.orig`` when part of it was
        unreadable (default True).
    force : bool
        Reindex even though the marker names a live writer process.

    Raises
    ------
    BagError
        Not a bag, a writer still running, or a rewrite that did not read back (the original
        is then left as it was).

    """
    path = Path(path)
    directory = path if path.is_dir() else None
    if directory is not None and not force:
        pid = writer_alive(directory)
        if pid is not None:
            raise BagError(f'{directory} is still being written by process {pid} '
                           f'({RECORDING_MARKER}); stop it first, or pass --force')
    result = ReindexResult(path, was_unfinished=directory is not None
                           and is_unfinished(directory))
    bag = open_bag(path)
    storages = {f.storage for f in bag.files}
    if len(storages) > 1:
        raise BagError(f'{path}: mixes MCAP and sqlite3 files; cannot write one metadata.yaml')
    old = dict(bag.metadata)
    channels: dict[str, tuple[Any, Any]] = {}
    per_file: list[dict[str, Any]] = []
    counts: dict[str, int] = {}
    db3_topics: dict[str, TopicInfo] = {}
    for f in bag.files:
        if f.storage == 'mcap':
            repair, stats = _repair_mcap(f.path, channels, backup)
            result.files.append(repair)
            topics_here = stats.topics
            entry = {'count': stats.count, 'start': stats.start, 'end': stats.end}
        else:
            info = _bags._db3_info(f.path)
            result.files.append(FileRepair(f.path, messages=info['count']))
            topics_here = {n: t.count for n, t in info['topics'].items()}
            for n, t in info['topics'].items():
                db3_topics.setdefault(n, t)
            entry = {'count': info['count'], 'start': info['start'], 'end': info['end']}
        entry['path'] = (os.path.relpath(f.path, directory) if directory is not None
                         else f.path.name)
        per_file.append(entry)
        for name, n in topics_here.items():
            counts[name] = counts.get(name, 0) + n
    starts = [e['start'] for e in per_file if e['start'] is not None]
    ends = [e['end'] for e in per_file if e['end'] is not None]
    result.start_ns = min(starts) if starts else 0
    result.end_ns = max(ends) if ends else 0
    result.topics = dict(sorted(counts.items()))
    if directory is None:
        LOG.info('%s', result.summary())
        return result
    topics = _topic_infos(channels, db3_topics, counts, old)
    custom = old.get('custom_data') if isinstance(old.get('custom_data'), dict) else None
    if not custom:
        custom = _read_marker(directory).get('custom_data') or {}
    info = rosbag2_metadata(topics, per_file, storages.pop(),
                            {str(k): str(v) for k, v in dict(custom).items()})
    result.metadata = write_metadata_yaml(directory, info)
    try:
        (directory / RECORDING_MARKER).unlink()
    except FileNotFoundError:
        pass
    LOG.info('%s', result.summary())
    return result


def _topic_infos(channels: dict[str, tuple[Any, Any]], db3_topics: dict[str, TopicInfo],
                 counts: dict[str, int], old: dict[str, Any]) -> list[TopicInfo]:
    old_topics: dict[str, dict[str, Any]] = {}
    for entry in old.get('topics_with_message_count') or []:
        meta = entry.get('topic_metadata', {}) if isinstance(entry, dict) else {}
        if isinstance(meta, dict) and meta.get('name'):
            old_topics[str(meta['name'])] = meta
    out = []
    names = list(channels) + [n for n in db3_topics if n not in channels]
    for name in names:
        before = old_topics.get(name, {})
        if name in channels:
            ch, sch = channels[name]
            msgtype = sch.name if sch is not None else str(before.get('type', ''))
            fmt = ch.message_encoding
            qos = parse_qos_profiles(ch.metadata.get('offered_qos_profiles'))
            type_hash = ch.metadata.get('topic_type_hash', '')
        else:
            t = db3_topics[name]
            msgtype, fmt, qos, type_hash = (t.msgtype, t.serialization_format,
                                            t.offered_qos_profiles, t.type_hash)
        if not qos:
            qos = parse_qos_profiles(before.get('offered_qos_profiles'))
        type_hash = type_hash or str(before.get('type_description_hash') or '')
        out.append(TopicInfo(name, msgtype, counts.get(name, 0), fmt or 'cdr', qos, type_hash))
    return out
