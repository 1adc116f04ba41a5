"""
Bag records and message definitions: what the reader yields and the writer records.

- the record types :class:`BagMessage`, :class:`RawBagMessage`, :class:`BagReadReport`,
  :class:`TopicInfo`, :class:`BagInfo`;
- QoS profiles in rosbag2's form (:func:`qos_profile_dict`, :func:`parse_qos_profiles`);
- message definitions: :func:`message_definition` (the ``ros2msg`` text and RIHS01 hash a
  writer records, from the ``rosbags`` Jazzy type store or ``.msg`` files under ``share/``),
  :func:`ros_message_class` (the rosidl Python class, for the nodes), and the decoder of a
  recorded schema (``rosbags`` type stores and CDR deserialization; own code only completes a
  schema's missing dependencies from common_interfaces and refuses, instead of guessing, a
  message recorded without a definition that is not fieldless);
- the rosbag2 ``metadata.yaml`` (:func:`rosbag2_metadata`, :func:`write_metadata_yaml`).

No rclpy: the rosidl classes are imported only by :func:`ros_message_class`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import logging
import os
from pathlib import Path
import sys
from typing import Any, Mapping, Sequence

import yaml

from hacoll_ros.core.errors import BagError

LOG = logging.getLogger('hacoll_ros.io.bags')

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
# rosbag2 metadata.yaml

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
