"""
Reading and writing rosbag2 bags: bag directories, bare MCAP files and sqlite3 ``.db3`` files.

Reading
-------
:func:`read_messages` yields :class:`BagMessage` objects (deserialized with ``rosbags``; the field
names are those of rclpy messages) in log-time order; :func:`read_raw_messages` yields the CDR
bytes without deserializing them. Both accept

- a rosbag2 bag directory (``metadata.yaml`` beside one or more ``.mcap`` / ``.db3`` files, split
  bags included; a directory without ``metadata.yaml``, as a killed recorder leaves it, is read
  from the storage files it holds),
- a bare ``.mcap`` file (any ros2-profile MCAP, with or without the rosbag2 metadata record),
- a bare rosbag2 sqlite3 ``.db3`` file.

Nothing a bag holds makes the reader crash or hang. Topics whose type cannot be decoded (e.g. the
``.srv`` service-event schemas of real rosbag2 files, or an unknown type without a definition) are
skipped with one warning per topic; a truncated or corrupt file yields every message that is
readable (MCAP: every complete chunk that passes its CRC) and the :class:`BagReadReport` says what
was not.

Writing
-------
:class:`BagWriter` writes rosbag2-compatible MCAP bag directories: profile ``ros2``, ``cdr``
messages, ``ros2msg`` schemas, per-channel ``offered_qos_profiles`` and ``topic_type_hash``
metadata, the ``rosbag2`` metadata record, zstd-compressed chunks, optional splitting by size or
duration (``<name>_0.mcap``, ``<name>_1.mcap``, ...) and ``metadata.yaml`` (rosbag2 version 9)
written on close. Every finished chunk is flushed to the operating system at once, so a process
killed outright leaves a file readable up to its last finished chunk.
"""

from __future__ import annotations

import hashlib
import heapq
import logging
import os
import shutil
import sqlite3
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import yaml

from hacoll_ros.core.errors import BagError

LOG = logging.getLogger(__name__)

MCAP_MAGIC = b'\x89MCAP0\r\n'
SQLITE_MAGIC = b'SQLite format 3\x00'
ROSBAG2_VERSION = 9
ROS_DISTRO = 'jazzy'

#: Default QoS profile of a recorded topic when the publisher's is unknown (rosbag2 v9 form).
DEFAULT_QOS: dict[str, Any] = {
    'history': 'keep_last', 'depth': 10, 'reliability': 'reliable', 'durability': 'volatile',
    'deadline': {'sec': 0, 'nsec': 0}, 'lifespan': {'sec': 0, 'nsec': 0},
    'liveliness': 'automatic', 'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
    'avoid_ros_namespace_conventions': False,
}


# ------------------------------------------------------------------------------------------------
# Public data types

@dataclass(frozen=True)
class BagMessage:
    """
    One deserialized message of a bag.

    Attributes
    ----------
    topic : str
        Topic name as recorded.
    msgtype : str
        ROS 2 type name, e.g. ``'visualization_msgs/msg/MarkerArray'``.
    log_time_ns : int
        Receive (log) time, nanoseconds since the epoch of the recording clock.
    msg : object
        The deserialized message (a ``rosbags`` dataclass with rclpy's field names).

    """

    topic: str
    msgtype: str
    log_time_ns: int
    msg: object


@dataclass(frozen=True)
class RawBagMessage:
    """One serialized (CDR) message of a bag; times in nanoseconds."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    publish_time_ns: int = 0


@dataclass
class BagReadReport:
    """
    What a read found that it could not deliver. Pass one in to collect the counts.

    Attributes
    ----------
    messages : int
        Messages delivered to the caller.
    undecodable : int
        Messages skipped because their topic's type cannot be decoded.
    decode_errors : int
        Messages whose bytes failed to deserialize (corrupt data).
    corrupt_chunks : int
        MCAP chunks that failed decompression or their CRC (their messages are lost).
    truncated_files : int
        Storage files that end before their summary/footer, or that sqlite could not finish.
    undecodable_topics : dict
        Topic -> reason, one entry per skipped topic.
    problems : list of str
        Human-readable descriptions, one per problem found.
    files : list of str
        Storage files read.
    log : bool
        Log each problem as a warning when found (default True).

    """

    messages: int = 0
    undecodable: int = 0
    decode_errors: int = 0
    corrupt_chunks: int = 0
    truncated_files: int = 0
    undecodable_topics: dict[str, str] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    files: list[str] = field(default_factory=list)
    log: bool = field(default=True, repr=False)

    @property
    def ok(self) -> bool:
        """Return True when everything in the bag was read and decoded."""
        return not (self.undecodable or self.decode_errors or self.corrupt_chunks
                    or self.truncated_files or self.problems)

    def summary(self) -> str:
        """One line: counts of what was delivered and what was not."""
        text = (f'{self.messages} messages read from {len(self.files)} file(s); '
                f'{self.undecodable} undecodable, {self.decode_errors} decode errors, '
                f'{self.corrupt_chunks} corrupt chunks, {self.truncated_files} truncated files')
        if self.undecodable_topics:
            text += '; skipped topics: ' + ', '.join(sorted(self.undecodable_topics))
        return text

    def _problem(self, text: str) -> None:
        self.problems.append(text)
        if self.log:
            LOG.warning('%s', text)


@dataclass(frozen=True)
class TopicInfo:
    """
    One topic of a bag.

    ``offered_qos_profiles`` is the rosbag2 v9 form: a list of mappings (history, depth,
    reliability, durability, deadline, lifespan, liveliness, ...); empty when not recorded.
    """

    name: str
    msgtype: str
    count: int
    serialization_format: str = 'cdr'
    offered_qos_profiles: tuple[Mapping[str, Any], ...] = ()
    type_hash: str = ''


@dataclass(frozen=True)
class BagInfo:
    """
    Summary of a bag.

    Attributes
    ----------
    path : Path
        The path given.
    storage : str
        ``'mcap'`` or ``'sqlite3'``.
    files : tuple of Path
        The storage files.
    topics : dict
        Topic -> (msgtype, message count).
    start_ns, end_ns : int
        First and last log time, nanoseconds (0 for an empty bag).
    message_count : int
        Messages in the bag (as far as readable).
    topic_info : dict
        Topic -> :class:`TopicInfo` with QoS and type hash.
    custom_data : dict
        ``custom_data`` of ``metadata.yaml`` (empty if none).
    complete : bool
        False when a file lacks its summary (counted by scanning) or has unreadable parts.
    notes : tuple of str
        Where a file's statistics (MCAP Statistics record, ``metadata.yaml``) disagree with
        the messages; the values shown are then taken from the messages.

    """

    path: Path
    storage: str
    files: tuple[Path, ...]
    topics: dict[str, tuple[str, int]]
    start_ns: int
    end_ns: int
    message_count: int
    topic_info: dict[str, TopicInfo] = field(default_factory=dict)
    custom_data: dict[str, str] = field(default_factory=dict)
    complete: bool = True
    notes: tuple[str, ...] = ()

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns``, nanoseconds."""
        return max(0, self.end_ns - self.start_ns)


# ------------------------------------------------------------------------------------------------
# QoS helpers (plain mappings; no rclpy)

def qos_profile_dict(*, reliability: str = 'reliable', durability: str = 'volatile',
                     history: str = 'keep_last', depth: int = 10,
                     deadline_ns: int = 0, lifespan_ns: int = 0,
                     liveliness: str = 'automatic',
                     liveliness_lease_duration_ns: int = 0,
                     avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """
    One QoS profile in rosbag2's v9 ``offered_qos_profiles`` form.

    Parameters
    ----------
    reliability, durability, history, liveliness : str
        Lower-case policy names as rosbag2 writes them ('reliable', 'best_effort',
        'transient_local', 'volatile', 'keep_last', 'keep_all', 'automatic', ...).
    depth : int
        History depth.
    deadline_ns, lifespan_ns, liveliness_lease_duration_ns : int
        Durations in nanoseconds (0 = unset).
    avoid_ros_namespace_conventions : bool
        As in rmw.

    """
    def _t(ns: int) -> dict[str, int]:
        ns = int(ns)
        # rmw 'infinite' durations exceed int64 seconds; rosbag2 stores them as huge values
        return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}
    return {
        'history': str(history).lower(), 'depth': int(depth),
        'reliability': str(reliability).lower(), 'durability': str(durability).lower(),
        'deadline': _t(deadline_ns), 'lifespan': _t(lifespan_ns),
        'liveliness': str(liveliness).lower(),
        'liveliness_lease_duration': _t(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


_QOS_ENUMS = {
    'history': {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'},
    'reliability': {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                    4: 'best_available'},
    'durability': {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
                   4: 'best_available'},
    'liveliness': {0: 'system_default', 1: 'automatic', 2: 'manual_by_node',
                   3: 'manual_by_topic', 4: 'unknown', 5: 'best_available'},
}


def parse_qos_profiles(value: str | Sequence[Mapping[str, Any]] | None
                       ) -> tuple[dict[str, Any], ...]:
    """
    Normalize recorded ``offered_qos_profiles`` (YAML text, v8 ints or v9 names) to v9 dicts.

    Returns an empty tuple for missing or unparsable input (logged).
    """
    if not value:
        return ()
    items: Any = value
    if isinstance(value, str):
        try:
            items = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            LOG.warning('unparsable offered_qos_profiles: %s', exc)
            return ()
    if not isinstance(items, list):
        return ()
    out = []
    for item in items:
        if not isinstance(item, Mapping):
            continue
        prof = dict(DEFAULT_QOS)
        prof.update(item)
        for key, names in _QOS_ENUMS.items():
            val = prof.get(key)
            if isinstance(val, int):
                prof[key] = names.get(val, 'unknown')
            elif isinstance(val, str):
                prof[key] = val.lower()
        out.append(prof)
    return tuple(out)


def _qos_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    if not profiles:
        return ''
    return yaml.safe_dump([dict(p) for p in profiles], default_flow_style=False,
                          sort_keys=False).strip()


# ------------------------------------------------------------------------------------------------
# Python message classes (rosidl-generated packages; no rclpy)

def ros_message_class(msgtype: str):
    """
    Import the rosidl-generated Python class of ``pkg/msg/Name`` (``pkg/srv/X_Event`` ...).

    Returns None when the package or the class is not installed. Used by the nodes that
    publish or subscribe to a type known only by name (recorder, player).
    """
    import importlib
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(p.isidentifier() for p in parts):
        return None
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
    except ImportError:
        return None
    cls = getattr(module, parts[2], None)
    return cls if isinstance(cls, type) else None


# ------------------------------------------------------------------------------------------------
# Type definitions and (de)serialization through rosbags

_JAZZY = None


def _jazzy_store():
    global _JAZZY
    if _JAZZY is None:
        from rosbags.typesys import Stores, get_typestore
        _JAZZY = get_typestore(Stores.ROS2_JAZZY)
    return _JAZZY


def _type_names(node: Any, out: set[str]) -> None:
    """Collect the message type names referenced in a rosbags field definition."""
    if isinstance(node, str):
        if '/' in node:
            out.add(node)
    elif isinstance(node, (tuple, list)):
        for item in node:
            _type_names(item, out)


def _definition_search_dirs() -> list[Path]:
    dirs = [Path(sys.prefix) / 'share']
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / 'share')
    return dirs


def _find_msg_file(msgtype: str) -> Path | None:
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3:
        return None
    pkg, kind, name = parts
    for d in _definition_search_dirs():
        path = d / pkg / kind / f'{name}.msg'
        if path.is_file():
            return path
    return None


_DEFINITION_CACHE: dict[str, tuple[str, str, str]] = {}


def message_definition(msgtype: str) -> tuple[str, str, str]:
    """
    Look up the ``ros2msg`` definition of a type (with dependencies) and its RIHS01 hash.

    Looks in the ``rosbags`` Jazzy type store (common_interfaces), then in ``.msg`` files under
    ``share/`` of this Python prefix and of ``AMENT_PREFIX_PATH``.

    Returns
    -------
    tuple of str
        ``(text, encoding, rihs01)``; ``('', 'ros2msg', '')`` when the type is not found
        (rosbag2 records such topics with an empty definition as well).

    """
    if msgtype in _DEFINITION_CACHE:
        return _DEFINITION_CACHE[msgtype]
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg
    from rosbags.typesys.base import TypesysError
    jazzy = _jazzy_store()
    result = ('', 'ros2msg', '')
    found = False
    if msgtype in jazzy.fielddefs:
        found = True
        text, _ = jazzy.generate_msgdef(msgtype, ros_version=2)
        result = (text, 'ros2msg', jazzy.hash_rihs01(msgtype))
    else:
        store = get_typestore(Stores.EMPTY)
        pending, seen = [msgtype], set()
        ok = True
        while pending:
            name = pending.pop()
            if name in seen or name in store.fielddefs:
                continue
            seen.add(name)
            if name in jazzy.fielddefs:
                types = {name: jazzy.fielddefs[name]}
            else:
                path = _find_msg_file(name)
                if path is None:
                    ok = False
                    break
                try:
                    types = get_types_from_msg(path.read_text(encoding='utf-8'), name)
                except (TypesysError, OSError) as exc:
                    LOG.warning('cannot parse %s: %s', path, exc)
                    ok = False
                    break
            store.register(types)
            refs: set[str] = set()
            _type_names(types[name], refs)
            pending.extend(refs - seen)
        if ok:
            try:
                text, _ = store.generate_msgdef(msgtype, ros_version=2)
                result = (text, 'ros2msg', store.hash_rihs01(msgtype))
                found = True
            except (TypesysError, KeyError) as exc:
                LOG.warning('cannot build the definition of %s: %s', msgtype, exc)
    # a fieldless type (std_msgs/msg/Empty) has an empty definition: found, nothing to warn
    if not found:
        LOG.warning('no message definition found for %s; recording it with an empty schema',
                    msgtype)
    _DEFINITION_CACHE[msgtype] = result
    return result


def _fieldless_cdr(data: bytes) -> bool:
    """
    Tell whether ``data`` is the CDR of a message without fields.

    rosidl gives a fieldless type one ``uint8 structure_needs_at_least_one_member`` (0): a
    4-byte encapsulation header, that byte and at most 3 bytes of zero padding.
    """
    return 5 <= len(data) <= 8 and data[0] == 0 and data[1] in (0, 1) and not any(data[4:])


class _Decoder:
    """
    Deserializes the CDR bytes of one type given the schema recorded with it.

    An empty schema (no text, or only blanks and comments) is how rosbag2 records a fieldless
    type such as ``std_msgs/msg/Empty`` - and also, with encoding ``ros2msg`` or ``unknown``,
    a type whose definition it did not find. A known type is decoded with its common_interfaces
    definition; an unknown one as a fieldless message, each message checked to be the CDR of a
    fieldless message (anything longer is a decode error, never a silently wrong message).
    """

    def __init__(self, msgtype: str, encoding: str, text: str):
        from rosbags.typesys import Stores, get_typestore, get_types_from_idl, get_types_from_msg
        self.msgtype = msgtype
        self.fieldless_only = False
        jazzy = _jazzy_store()
        if not _definition_lines(text) and encoding in ('ros2msg', '', 'unknown'):
            if msgtype in jazzy.fielddefs:
                self.store = jazzy
                return
            if not _is_type_name(msgtype):
                raise BagError(f'no definition recorded for {msgtype!r} and it is not a '
                               'type name')
            text, encoding = '', 'ros2msg'
            self.fieldless_only = True
        try:
            if encoding == 'ros2idl':
                types = get_types_from_idl(text)
            elif encoding in ('ros2msg', ''):
                types = get_types_from_msg(text, msgtype)
            else:
                raise BagError(f'unsupported schema encoding {encoding!r}')
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds on bad text
            raise BagError(f'cannot parse the {encoding} schema of {msgtype}: '
                           f'{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}'
                           ) from None
        if msgtype not in types:
            raise BagError(f'the schema of {msgtype} does not define it')
        refs: set[str] = set()
        _type_names(list(types.values()), refs)
        missing = refs - set(types)
        for name in sorted(missing):
            if name not in jazzy.fielddefs:
                raise BagError(f'the schema of {msgtype} refers to unknown type {name}')
        # complete the dependencies the schema leaves out from common_interfaces
        pending = list(missing)
        while pending:
            name = pending.pop()
            if name in types:
                continue
            types[name] = jazzy.fielddefs[name]
            more: set[str] = set()
            _type_names(types[name], more)
            pending.extend(more - set(types))
        store = get_typestore(Stores.EMPTY)
        try:
            store.register(types)
        except Exception as exc:  # noqa: BLE001
            raise BagError(f'cannot register the schema of {msgtype}: {exc}') from None
        self.store = store

    def __call__(self, data: bytes) -> object:
        if self.fieldless_only and not _fieldless_cdr(data):
            raise BagError(f'no definition recorded for {self.msgtype} and the message is not '
                           f'that of a fieldless type ({len(data)} bytes)')
        return self.store.deserialize_cdr(data, self.msgtype)


def _definition_lines(text: str) -> list[str]:
    """Lines of a ``ros2msg`` text that define something (no blanks, no comments)."""
    return [line for line in (text or '').splitlines()
            if line.strip() and not line.lstrip().startswith('#')]


def _is_type_name(msgtype: str) -> bool:
    parts = msgtype.split('/')
    return len(parts) in (2, 3) and all(p.isidentifier() for p in parts)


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


# ------------------------------------------------------------------------------------------------
# Writing

@dataclass(frozen=True)
class BagWriterOptions:
    """
    Options of :class:`BagWriter`.

    Attributes
    ----------
    compression : str
        ``'zstd'`` (default) or ``''`` for uncompressed chunks.
    chunk_size : int
        Uncompressed chunk size in bytes at which a chunk is finished and flushed.
    split_size : int
        Start a new file when the current one reaches this many bytes (0 = never).
    split_duration_ns : int
        Start a new file when the current one spans this much log time (0 = never).

    """

    compression: str = 'zstd'
    chunk_size: int = 1 << 20
    split_size: int = 0
    split_duration_ns: int = 0

    def __post_init__(self):
        from hacoll_ros.core.errors import ConfigError
        if self.compression not in ('zstd', ''):
            raise ConfigError(f"compression must be 'zstd' or '', got {self.compression!r}")
        if self.chunk_size < 1024:
            raise ConfigError(f'chunk_size must be >= 1024 bytes, got {self.chunk_size}')
        if self.split_size < 0 or self.split_duration_ns < 0:
            raise ConfigError('split_size and split_duration_ns must be >= 0')
        if 0 < self.split_size < self.chunk_size:
            raise ConfigError('split_size must be 0 or >= chunk_size')


@dataclass
class _Topic:
    name: str
    msgtype: str
    msgdef: str
    encoding: str
    type_hash: str
    qos: tuple[dict[str, Any], ...]
    serialization_format: str
    count: int = 0
    channel_id: int = 0


class _TellingFile:
    """A raw file that counts the bytes written (mcap needs ``tell``)."""

    def __init__(self, path: Path):
        self._fh = open(path, 'xb', buffering=0)
        self.count = 0

    def write(self, data) -> int:
        view = memoryview(data)
        n = 0
        while n < len(view):
            n += self._fh.write(view[n:])
        self.count += n
        return n

    def tell(self) -> int:
        return self.count

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._fh.close()


class BagWriter:
    """
    Write a rosbag2-compatible MCAP bag directory.

    Parameters
    ----------
    path : str or PathLike
        The bag directory to create (must not exist). Files are ``<name>_<i>.mcap``.
    options : BagWriterOptions, optional
        Compression, chunk size and splitting.
    custom_data : mapping of str to str, optional
        Written to ``metadata.yaml`` ``custom_data`` (rosbag2 v9).

    Examples
    --------
    >>> with BagWriter(tmp / 'bag') as w:                        # doctest: +SKIP
    ...     w.add_topic('/chatter', 'std_msgs/msg/String')
    ...     w.write('/chatter', 1_000_000_000, cdr_bytes)

    """

    def __init__(self, path: str | os.PathLike, options: BagWriterOptions | None = None,
                 custom_data: Mapping[str, str] | None = None):
        self.path = Path(path)
        self.options = options if options is not None else BagWriterOptions()
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        if self.path.exists():
            raise BagError(f'{self.path} exists already; not overwriting')
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            raise BagError(f'cannot create {self.path}: {exc}') from None
        self._topics: dict[str, _Topic] = {}
        self._files: list[dict[str, Any]] = []
        self._writer = None
        self._raw: _TellingFile | None = None
        self._chunk_bytes = 0
        self._file_start: int | None = None
        self._closed = False
        self._serializers: dict[str, Any] = {}
        self._write_marker()
        self._open_file()

    # -- topics --------------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str,
                  qos: str | Sequence[Mapping[str, Any]] | None = None, *,
                  msgdef: str | None = None, type_hash: str | None = None,
                  serialization_format: str = 'cdr', qos_yaml: str | None = None) -> None:
        """
        Declare a topic before writing to it.

        Parameters
        ----------
        topic, msgtype : str
            Topic name and ROS 2 type (``pkg/msg/Name``).
        qos : str or sequence of mapping, optional
            The publishers' offered QoS profiles: rosbag2 YAML text or v9 mappings (see
            :func:`qos_profile_dict`). ``qos_yaml`` is an alias for the YAML text form.
        msgdef : str, optional
            ``ros2msg`` definition text with dependencies; looked up when omitted
            (:func:`message_definition`).
        type_hash : str, optional
            RIHS01 type hash; computed with the definition when omitted.
        serialization_format : str
            ``'cdr'``.
        qos_yaml : str, optional
            rosbag2 YAML text of the offered QoS profiles; used only when ``qos`` is
            ``None``.

        """
        if self._closed:
            raise BagError('bag writer is closed')
        if topic in self._topics:
            if self._topics[topic].msgtype != msgtype:
                raise BagError(f'topic {topic} already added with type '
                               f'{self._topics[topic].msgtype}, not {msgtype}')
            return
        if msgtype.count('/') == 1:
            pkg, name = msgtype.split('/')
            msgtype = f'{pkg}/msg/{name}'
        encoding = 'ros2msg'
        if msgdef is None:
            msgdef, encoding, found_hash = message_definition(msgtype)
            type_hash = type_hash or found_hash
        elif msgdef.startswith('=' * 80 + '\nIDL: '):
            encoding = 'ros2idl'
        profiles = parse_qos_profiles(qos_yaml if qos is None else qos)
        t = _Topic(topic, msgtype, msgdef, encoding, type_hash or '', profiles,
                   serialization_format)
        self._topics[topic] = t
        self._register(t)

    def _register(self, t: _Topic) -> None:
        w = self._writer
        schema_id = w.register_schema(t.msgtype, t.encoding, t.msgdef.encode('utf-8'))
        meta = {'offered_qos_profiles': _qos_yaml(t.qos)}
        if t.type_hash:
            meta['topic_type_hash'] = t.type_hash
        t.channel_id = w.register_channel(t.name, t.serialization_format, schema_id, meta)

    @property
    def topics(self) -> dict[str, str]:
        """Return the declared topics: name -> type."""
        return {n: t.msgtype for n, t in self._topics.items()}

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(t.count for t in self._topics.values())

    # -- writing -------------------------------------------------------------------------------
    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview | object,
              publish_time_ns: int | None = None) -> None:
        """
        Write one message.

        Parameters
        ----------
        topic : str
            A topic declared with :meth:`add_topic`.
        timestamp_ns : int
            Log (receive) time, nanoseconds.
        data : bytes or message
            CDR bytes, or a ``rosbags`` message dataclass (serialized here).
        publish_time_ns : int, optional
            Publish time; defaults to ``timestamp_ns``.

        """
        t = self._topics.get(topic)
        if t is None:
            raise BagError(f'topic {topic} was not added')
        if self._closed:
            raise BagError('bag writer is closed')
        if not isinstance(data, (bytes, bytearray, memoryview)):
            data = self._serialize(t, data)
        ts = int(timestamp_ns)
        if self._should_split(ts):
            self._close_file()
            self._open_file()
            for other in self._topics.values():
                self._register(other)
        if self._file_start is None:
            self._file_start = ts
        f = self._files[-1]
        f['count'] += 1
        f['topics'][topic] = f['topics'].get(topic, 0) + 1
        f['start'] = ts if f['start'] is None else min(f['start'], ts)
        f['end'] = ts if f['end'] is None else max(f['end'], ts)
        self._writer.add_message(t.channel_id, ts, bytes(data),
                                 ts if publish_time_ns is None else int(publish_time_ns))
        t.count += 1
        self._chunk_bytes += len(data) + 31
        if self._chunk_bytes >= self.options.chunk_size:
            self.flush_chunk()

    def _serialize(self, t: _Topic, msg: object) -> bytes:
        store = self._serializers.get(t.msgtype)
        if store is None:
            try:
                store = _Decoder(t.msgtype, t.encoding, t.msgdef).store
            except BagError as exc:
                raise BagError(f'cannot serialize {t.msgtype}: {exc}; pass CDR bytes') from None
            self._serializers[t.msgtype] = store
        try:
            return bytes(store.serialize_cdr(msg, t.msgtype))
        except Exception as exc:  # noqa: BLE001
            raise BagError(f'cannot serialize a {type(msg).__name__} as {t.msgtype}: {exc}'
                           ) from None

    def _should_split(self, ts: int) -> bool:
        o = self.options
        f = self._files[-1]
        if not f['count']:
            return False
        if o.split_size and self._raw.count + self._chunk_bytes >= o.split_size:
            return True
        return bool(o.split_duration_ns and self._file_start is not None
                    and ts - self._file_start >= o.split_duration_ns)

    def flush_chunk(self) -> None:
        """
        Finish the current chunk and hand it to the operating system.

        After this returns the messages written so far survive the process being killed.
        """
        if self._writer is not None and self._chunk_bytes:
            self._writer.flush()
            self._chunk_bytes = 0

    # -- files ---------------------------------------------------------------------------------
    def _open_file(self) -> None:
        from mcap.writer import CompressionType, Writer
        name = f'{self.path.name}_{len(self._files)}.mcap'
        self._raw = _TellingFile(self.path / name)
        comp = CompressionType.ZSTD if self.options.compression == 'zstd' \
            else CompressionType.NONE
        # chunks are finished by flush_chunk, never by mcap's own size rule
        self._writer = Writer(self._raw, chunk_size=1 << 62, compression=comp)
        self._writer.start(profile='ros2', library=_library_id())
        self._files.append({'path': name, 'count': 0, 'start': None, 'end': None,
                            'topics': {}})
        self._file_start = None
        self._chunk_bytes = 0

    def _close_file(self) -> None:
        if self._writer is None:
            return
        self._writer.flush()
        info = self._metadata(files=[self._files[-1]], file_counts=True)
        self._writer.add_metadata('rosbag2', {
            'serialized_metadata': yaml.safe_dump(info, default_flow_style=False,
                                                  sort_keys=False),
            'ros_distro': ROS_DISTRO,
        })
        self._writer.finish()
        self._raw.close()
        self._writer = None
        self._chunk_bytes = 0

    def _metadata(self, files: list[dict[str, Any]] | None = None,
                  file_counts: bool = False) -> dict[str, Any]:
        files = self._files if files is None else files
        if file_counts and len(files) == 1:
            counts = files[0]['topics']
        else:
            counts = {n: t.count for n, t in self._topics.items()}
        topics = [TopicInfo(t.name, t.msgtype, counts.get(t.name, 0), t.serialization_format,
                            t.qos, t.type_hash) for t in self._topics.values()]
        return rosbag2_metadata(topics, files, 'mcap', self.custom_data)

    def close(self) -> None:
        """Finish the last file and write ``metadata.yaml``. Idempotent."""
        if self._closed:
            return
        self._close_file()
        self._closed = True
        write_metadata_yaml(self.path, self._metadata())
        try:
            (self.path / RECORDING_MARKER).unlink()
        except FileNotFoundError:
            pass

    def _write_marker(self) -> None:
        """``recording_in_progress.yaml``: who writes this bag; removed by :meth:`close`."""
        import datetime
        import socket
        marker = {
            'note': 'this bag is being written, or its writer died before finishing it; '
                    'if no process writes it any more, run: hacoll bag-reindex <this directory>',
            'pid': os.getpid(), 'host': socket.gethostname(),
            'started_utc': datetime.datetime.now(datetime.timezone.utc).isoformat(),
            'custom_data': dict(self.custom_data),
        }
        tmp = self.path / (RECORDING_MARKER + '.tmp')
        tmp.write_text(yaml.safe_dump(marker, sort_keys=False), encoding='utf-8')
        tmp.replace(self.path / RECORDING_MARKER)

    @property
    def files(self) -> list[Path]:
        """Storage files written so far."""
        return [self.path / f['path'] for f in self._files]

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


#: Written into a bag directory by :class:`BagWriter` when it starts, removed when it closes:
#: a bag directory that holds it was not finished (see ``hacoll bag-reindex``).
RECORDING_MARKER = 'recording_in_progress.yaml'


def rosbag2_metadata(topics: Sequence[TopicInfo], files: Sequence[Mapping[str, Any]],
                     storage: str = 'mcap',
                     custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
    """
    Build the ``rosbag2_bagfile_information`` mapping (rosbag2 version 9) of a bag.

    Parameters
    ----------
    topics : sequence of TopicInfo
        Every topic with its message count.
    files : sequence of mapping
        Per storage file: ``path`` (relative to the bag directory), ``count`` (messages),
        ``start`` and ``end`` (first and last log time, ns; None when the file is empty).
    storage : str
        ``'mcap'`` or ``'sqlite3'``.
    custom_data : mapping, optional
        ``custom_data`` entries.

    """
    starts = [f['start'] for f in files if f['start'] is not None]
    ends = [f['end'] for f in files if f['end'] is not None]
    start = min(starts) if starts else 0
    end = max(ends) if ends else 0
    return {
        'version': ROSBAG2_VERSION,
        'storage_identifier': storage,
        'duration': {'nanoseconds': max(0, end - start)},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(int(f['count']) for f in files),
        'topics_with_message_count': [
            {'topic_metadata': {
                'name': t.name, 'type': t.msgtype,
                'serialization_format': t.serialization_format,
                'offered_qos_profiles': [dict(q) for q in t.offered_qos_profiles],
                'type_description_hash': t.type_hash},
             'message_count': int(t.count)}
            for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f['path'] for f in files],
        'files': [{'path': f['path'],
                   'starting_time': {'nanoseconds_since_epoch': f['start'] or 0},
                   'duration': {'nanoseconds': max(0, (f['end'] or 0) - (f['start'] or 0))},
                   'message_count': int(f['count'])} for f in files],
        'custom_data': dict(custom_data or {}) or None,
        'ros_distro': ROS_DISTRO,
    }


def write_metadata_yaml(directory: Path, info: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, fsync, rename); returns its path."""
    text = yaml.safe_dump({'rosbag2_bagfile_information': dict(info)},
                          default_flow_style=False, sort_keys=False)
    target = Path(directory) / 'metadata.yaml'
    tmp = target.with_name('metadata.yaml.tmp')
    with open(tmp, 'w', encoding='utf-8') as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(target)
    return target


def _library_id() -> str:
    try:
        from importlib.metadata import version
        return f'hacoll_ros bags / mcap {version("mcap")}'
    except Exception:  # noqa: BLE001
        return 'hacoll_ros bags'


__all__ = ['BagMessage', 'RawBagMessage', 'BagReadReport', 'TopicInfo', 'BagInfo', 'Bag',
           'BagWriter', 'BagWriterOptions', 'open_bag', 'bag_info', 'read_messages',
           'read_raw_messages', 'message_definition', 'qos_profile_dict', 'parse_qos_profiles',
           'ros_message_class', 'DEFAULT_QOS', 'RECORDING_MARKER', 'rosbag2_metadata',
           'write_metadata_yaml']
