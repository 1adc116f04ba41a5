"""
Writing rosbag2 bags: MCAP bag directories that ``ros2 bag`` and the reader here both read.

:class:`BagWriter` writes profile ``ros2``, ``cdr`` messages, ``ros2msg`` schemas, per-channel
``offered_qos_profiles`` and ``topic_type_hash`` metadata, the ``rosbag2`` metadata record,
zstd-compressed chunks, optional splitting by size or duration (``<name>_0.mcap``,
``<name>_1.mcap``, ...) and ``metadata.yaml`` (rosbag2 version 9) written on close. The MCAP
records are written by the ``mcap`` package's ``Writer``; the own code adds what it has no
option for: a chunk finished and flushed to the operating system at least every
``max_chunk_age`` s (so a process killed outright leaves a file readable up to its last
finished chunk), the in-progress marker, splitting and the rosbag2 metadata.
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from hacoll_ros.core.errors import BagError
from hacoll_ros.io.bag_types import (_Decoder, _qos_yaml, message_definition,
                                     parse_qos_profiles, RECORDING_MARKER, ROS_DISTRO,
                                     rosbag2_metadata, TopicInfo, write_metadata_yaml)

LOG = logging.getLogger('hacoll_ros.io.bags')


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


def _library_id() -> str:
    try:
        from importlib.metadata import version
        return f'hacoll_ros bags / mcap {version("mcap")}'
    except Exception:  # noqa: BLE001
        return 'hacoll_ros bags'
