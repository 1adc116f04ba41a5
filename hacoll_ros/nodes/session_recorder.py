"""
session_recorder: record the suite's topics into a rosbag2-compatible MCAP bag per session.

Records
    The topics matching ``topics`` (names or shell-style patterns such as ``human/*``, expanded
    like topic names: relative to the node's namespace, so ``-r __ns:=/cell_a`` records
    ``/cell_a/human/*``; the default list is the skeleton input, ``human/*``, the planner's goals,
    feedback, status and trajectory, the UR driver topic and ``joint_states``), or every topic with
    ``all_topics``, minus ``exclude`` (default ``/rosout``, ``/parameter_events`` and the
    recorder's own ``~/*``). Topics are discovered every ``discovery_period`` s, so publishers may
    appear after the recorder starts. Subscriptions are raw (serialized CDR bytes, no
    deserialization) and adapt to the publishers: reliable when every publisher is reliable (then
    ``KEEP_ALL``, so a slow recorder slows the publisher instead of losing messages; the publisher
    needs a deep enough history as well), transient local when every publisher is. The publishers'
    QoS profiles are recorded per topic (``offered_qos_profiles``).

Output
    ``<output_dir>/<session_prefix>_<UTC YYYYmmdd_HHMMSS>/`` (one directory per session, a
    suffix ``_1``, ``_2`` ... if taken): ``<dir>_0.mcap`` (``_1``, ... when split by
    ``split_size`` bytes or ``split_duration`` s) and ``metadata.yaml`` (rosbag2 version 9),
    written by :class:`hacoll_ros.io.bags.BagWriter`: profile ros2, cdr, ros2msg schemas, the
    rosbag2 metadata record, zstd chunks. Log time = the receive time, publish time = the
    source timestamp, both from the middleware.

Lifecycle (``rclpy.lifecycle``, :class:`hacoll_ros.ros.lifecycle.ManagedNode`)
    configure repairs unfinished sessions and creates ``~/status``, ``~/stop`` and the timers;
    activate opens a new session bag and records; deactivate finalizes the session (as
    ``~/stop``); cleanup destroys the services and timers. Each activation is one session.
    With ``autostart`` (default true) the node configures and activates itself at start; with
    ``autostart:=false`` it waits in ``unconfigured`` for ``~/change_state`` (``bringup``).

Stopping
    SIGINT, SIGTERM or the ``~/stop`` service (std_srvs/Trigger; it triggers the deactivate
    transition; the response holds the bag path and counts) drain every subscription's queue
    into the file and finalize it, then the process exits (after ``~/stop`` only with
    ``exit_on_stop``). Chunks are finished and handed to the operating system at least every
    ``max_chunk_age`` s, so a process killed outright (SIGKILL) leaves a file readable up to
    the last finished chunk (``hacoll bag-info``/``read_messages`` read it without its summary).

Crash recovery
    While a session is recorded its directory holds ``recording_in_progress.yaml`` (the
    recorder's pid and host, the session's custom data); it is removed after ``metadata.yaml``
    is written at stop. A session left by a killed recorder (marker, or MCAP files without
    ``metadata.yaml``, and no live writer) opens in standard tools (``rosbags`` Reader,
    ``mcap`` ``make_reader``, ``ros2 bag``) after ``hacoll bag-reindex <session dir>``; with
    ``reindex_unfinished`` (default) the recorder does that itself when it starts in the same
    ``output_dir``, logging each repaired session (and a failed repair as an error), and lists
    them in ``~/status`` (``reindexed``, ``reindex_failed``). Only directories with the marker
    of a recorder that no longer runs are touched at start; another tool's directory without
    ``metadata.yaml`` may be a recording in progress and is left to ``hacoll bag-reindex``.

Publishes
    ``~/status``: std_msgs/String JSON (state, bag path, messages per topic, skipped topics,
    sessions repaired at start: ``reindexed``, ``reindex_failed``; ``write_errors`` and
    ``last_write_error``: messages or chunks that could not be written, each logged), latched,
    on every change of the topic set and every ``status_period`` s.

    ``/diagnostics``: ``diagnostic_msgs/DiagnosticArray``, every ``diagnostics_period`` s, one
    status (OK / WARN / ERROR with the reasons, these counters as key-values of ``~/status``
    plus ``lifecycle_state``; the OK message names the state when the node is not active); the
    level rules are :data:`hacoll_ros.ros.diagnostics.SESSION_RECORDER_RULES`. It is made at
    construction, so it reports in every lifecycle state. ``write_errors`` count over the
    process (every session since start).

Signals are handled by this module, not by rclpy (``SignalHandlerOptions.NO``): the default
handler would shut the context down before the queues are drained.
"""

from __future__ import annotations

import datetime
import fnmatch
import json
import signal
import time
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hacoll_ros.core.errors import BagError, HacollError
from hacoll_ros.io.bag_reindex import find_unfinished, reindex_bag
from hacoll_ros.io.bags import BagWriter, BagWriterOptions, qos_profile_dict, ros_message_class
from hacoll_ros.ros.diagnostics import NodeDiagnostics, SESSION_RECORDER_RULES
from hacoll_ros.ros.lifecycle import ManagedNode, SUCCESS
from hacoll_ros.ros.node_main import run_node
from hacoll_ros.ros.params import non_empty, non_negative, one_of, ParameterTable, ParamSpec, \
    positive
from hacoll_ros.ros.qos import LATCHED_QOS

NODE_NAME = 'session_recorder'

DEFAULT_TOPICS = (
    'body_tracking_data',
    'human/*',
    'stomp_planner/goal_joints', 'stomp_planner/goal_pose',
    'stomp_planner/feedback', 'stomp_planner/status', 'stomp_planner/trajectory',
    'scaled_joint_trajectory_controller/joint_trajectory',
    'joint_states',
)
DEFAULT_EXCLUDE = ('/rosout', '/parameter_events', '~/*')


def _check_patterns(value: Any) -> str | None:
    if not all(isinstance(v, str) and v.strip() for v in value):
        return 'every entry must be a non-empty topic name or pattern'
    return None


PARAMS = (
    ParamSpec('output_dir', 'sessions', 'directory that receives one bag directory per session',
              check=non_empty, read_only=True),
    ParamSpec('session_prefix', 'session', 'name of the session directory before its UTC '
              'timestamp', check=non_empty, read_only=True),
    ParamSpec('topics', list(DEFAULT_TOPICS), 'topics to record: names or shell-style patterns '
              "(human/*); relative names are taken from the node's namespace, ~/ from its "
              'name, /... are absolute', check=_check_patterns, array_type='string_array'),
    ParamSpec('all_topics', False, 'record every topic (except exclude), ignoring topics'),
    ParamSpec('exclude', list(DEFAULT_EXCLUDE), 'topics or patterns never recorded',
              check=_check_patterns, array_type='string_array'),
    ParamSpec('discovery_period', 0.5, 'how often new matching topics are looked up, s',
              check=positive, constraints='> 0'),
    ParamSpec('compression', 'zstd', "chunk compression: 'zstd' or 'none'",
              check=one_of('zstd', 'none'), read_only=True, constraints='zstd | none'),
    ParamSpec('chunk_size', 1 << 20, 'uncompressed chunk size at which a chunk is finished, '
              'bytes', check=lambda v: None if v >= 1024 else 'must be >= 1024',
              read_only=True, constraints='>= 1024'),
    ParamSpec('max_chunk_age', 1.0, 'a chunk is finished and flushed at least this often, s '
              '(bounds what a SIGKILL loses)', check=positive, constraints='> 0'),
    ParamSpec('split_size', 0, 'start a new file at this many bytes; 0 = never',
              check=non_negative, read_only=True, constraints='>= 0'),
    ParamSpec('split_duration', 0.0, 'start a new file after this much time, s; 0 = never',
              check=non_negative, read_only=True, constraints='>= 0'),
    ParamSpec('queue_depth', 1000, 'subscription depth for best-effort or KEEP_LAST topics',
              check=lambda v: None if v >= 1 else 'must be >= 1', read_only=True,
              constraints='>= 1'),
    ParamSpec('reliable_keep_all', True, 'subscribe KEEP_ALL to reliable topics (no loss: the '
              'middleware slows the publisher when the recorder lags)', read_only=True),
    ParamSpec('drain_timeout', 2.0, 'at stop, how long queued messages are drained at most, s',
              check=non_negative),
    ParamSpec('status_period', 1.0, 'period of ~/status, s', check=positive),
    ParamSpec('exit_on_stop', True, 'exit the process after ~/stop finalized the bag'),
    ParamSpec('reindex_unfinished', True, 'at start, repair the sessions in output_dir that a '
              'killed recorder left unfinished (as hacoll bag-reindex does)', read_only=True),
)


def qos_to_dict(qos: QoSProfile) -> dict[str, Any]:
    """Convert an rclpy QoS profile to rosbag2's ``offered_qos_profiles`` form."""
    def ns(d) -> int:
        return int(getattr(d, 'nanoseconds', 0))
    return qos_profile_dict(
        reliability=qos.reliability.name.lower(), durability=qos.durability.name.lower(),
        history=qos.history.name.lower(), depth=int(qos.depth),
        deadline_ns=ns(qos.deadline), lifespan_ns=ns(qos.lifespan),
        liveliness=qos.liveliness.name.lower(),
        liveliness_lease_duration_ns=ns(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))


def expand_pattern(pattern: str, namespace: str, node_name: str) -> str:
    """
    Expand a topic pattern as ROS expands a topic name: relative to ``namespace``.

    ``/a/*`` stays absolute, ``human/*`` becomes ``<namespace>/human/*`` and ``~/*``
    ``<namespace>/<node_name>/*`` (in the root namespace: ``/human/*``, ``/<node_name>/*``).
    """
    pattern = pattern.strip()
    if pattern.startswith('/'):
        return pattern
    base = namespace.rstrip('/')
    if pattern == '~' or pattern.startswith('~/'):
        return f'{base}/{node_name}{pattern[1:]}'
    return f'{base}/{pattern}'


class SessionRecorderNode(ManagedNode):
    """Subscribe raw to the selected topics and write every message into one session bag."""

    def __init__(self, node_name: str = NODE_NAME) -> None:
        super().__init__(node_name)
        self.params = ParameterTable(self, PARAMS)
        self.reindexed: dict[str, str] = {}
        self.reindex_failed: dict[str, str] = {}
        self.session_dir: Path | None = None
        self.writer: BagWriter | None = None
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, str] = {}
        self.write_errors = 0               # over the process, not reset per session
        self.last_write_error = ''
        self.state = 'idle'                 # idle | recording | stopping | stopped
        self.stop_requested = False
        self._subs: dict[str, Any] = {}
        self._last_flush = time.monotonic()
        self._status_pub = None
        # Made before start(): not released on cleanup, reports in every lifecycle state.
        self._diagnostics = NodeDiagnostics(
            self, self.params, 'recorder', self.lifecycle_counters(self.status),
            SESSION_RECORDER_RULES, ok_message=self.lifecycle_message(
                lambda c: f'{c["state"]}: {c["messages"]} messages on '
                          f'{len(c["topics"])} topics into {c["bag"] or "(no session)"}'))
        self.start()

    # -- lifecycle ---------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Repair unfinished sessions; create ~/status, ~/stop and the timers."""
        return self.transition('configure', self._configure, undo=self.release_entities)

    def _configure(self) -> None:
        self.mark_entities()
        p = self.params
        if p['reindex_unfinished']:
            self._reindex_unfinished(Path(p['output_dir']))
        self._status_pub = self.create_publisher(String, '~/status', LATCHED_QOS)
        self.create_service(Trigger, '~/stop', self._on_stop)
        self._discovery = self.create_timer(float(p['discovery_period']), self._discover)
        self.create_timer(min(0.25, float(p['max_chunk_age'])), self._maybe_flush)
        self.create_timer(float(p['status_period']), self._publish_status)
        self._publish_status()

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Open a new session bag and start recording."""
        result = self.transition('activate', self._open_session)
        return super().on_activate(state) if result == SUCCESS else result

    def _open_session(self) -> None:
        p = self.params
        session_dir = self._session_dir(Path(p['output_dir']), p['session_prefix'])
        options = BagWriterOptions(
            compression='' if p['compression'] == 'none' else 'zstd',
            chunk_size=int(p['chunk_size']), split_size=int(p['split_size']),
            split_duration_ns=int(float(p['split_duration']) * 1e9))
        self.writer = BagWriter(session_dir, options, custom_data={
            'hacoll.recorder': NODE_NAME,
            'hacoll.started_utc': datetime.datetime.now(datetime.timezone.utc).isoformat()})
        self.session_dir = session_dir
        self.counts, self.skipped = {}, {}
        self.state = 'recording'
        self._last_flush = time.monotonic()
        self.get_logger().info(f'recording into {self.session_dir}')
        self._discover()
        self._publish_status()

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Finalize the session (drain the queues, metadata.yaml), as ``~/stop`` does."""
        result = self.transition('deactivate', self.finalize)
        return super().on_deactivate(state) if result == SUCCESS else result

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Destroy ~/status, ~/stop and the timers."""
        self.release_entities()
        self._status_pub = None
        return SUCCESS

    # -- session directory -------------------------------------------------------------------
    def _reindex_unfinished(self, base: Path) -> None:
        """Repair the sessions under ``base`` left unfinished by a dead recorder."""
        for d in find_unfinished(base):
            try:
                result = reindex_bag(d)
            except HacollError as exc:
                self.reindex_failed[str(d)] = str(exc)
                self.get_logger().error(f'unfinished session {d} could not be repaired: {exc}; '
                                        'run hacoll bag-reindex on it')
                continue
            self.reindexed[str(d)] = result.summary()
            self.get_logger().warning(f'unfinished session (recorder killed?) repaired: '
                                      f'{result.summary()}')

    @staticmethod
    def _session_dir(base: Path, prefix: str) -> Path:
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%d_%H%M%S')
        path = base / f'{prefix}_{stamp}'
        k = 1
        while path.exists():
            path = base / f'{prefix}_{stamp}_{k}'
            k += 1
        return path

    # -- topic selection -----------------------------------------------------------------------
    def wanted(self, topic: str) -> bool:
        """Tell whether ``topic`` is selected by ``topics``/``all_topics`` and not excluded."""
        p = self.params
        ns, name = self.get_namespace(), self.get_name()
        if any(fnmatch.fnmatchcase(topic, expand_pattern(x, ns, name)) for x in p['exclude']):
            return False
        if p['all_topics']:
            return True
        return any(fnmatch.fnmatchcase(topic, expand_pattern(x, ns, name)) for x in p['topics'])

    def _discover(self) -> None:
        if self.state != 'recording':
            return
        changed = False
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self.skipped or not self.wanted(topic):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue            # subscribers only: nothing to record (yet)
            changed |= self._subscribe(topic, types, infos)
        if changed:
            self._publish_status()

    def _subscribe(self, topic: str, types: list[str], infos: list) -> bool:
        msgtype = types[0]
        if len(types) > 1:
            self.get_logger().warning(f'{topic} has several types {types}; recording {msgtype}')
        cls = ros_message_class(msgtype)
        if cls is None:
            self.skipped[topic] = f'type {msgtype} not importable in Python'
            self.get_logger().warning(f'not recording {topic}: {self.skipped[topic]}')
            return True
        infos = [i for i in infos if i.topic_type == msgtype] or infos
        offered = [qos_to_dict(i.qos_profile) for i in infos]
        reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
        latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                      for i in infos)
        depth = int(self.params['queue_depth'])
        if reliable and self.params['reliable_keep_all']:
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=depth,
                             reliability=ReliabilityPolicy.RELIABLE)
        else:
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                             reliability=(ReliabilityPolicy.RELIABLE if reliable
                                          else ReliabilityPolicy.BEST_EFFORT))
        qos.durability = (DurabilityPolicy.TRANSIENT_LOCAL if latched
                          else DurabilityPolicy.VOLATILE)
        type_hash = ''
        for i in infos:
            h = str(getattr(i, 'topic_type_hash', '') or '')
            if h.startswith('RIHS01_'):
                type_hash = h
                break
        try:
            self.writer.add_topic(topic, msgtype, offered, type_hash=type_hash or None)
        except BagError as exc:
            self.skipped[topic] = str(exc)
            self.get_logger().warning(f'not recording {topic}: {exc}')
            return True
        write = self.writer.write
        counts = self.counts
        counts[topic] = 0

        def callback(data: bytes, info: dict) -> None:
            try:
                write(topic, info['received_timestamp'], data, info['source_timestamp'])
            except Exception as exc:  # noqa: BLE001 - counted, logged, ERROR on /diagnostics
                self._write_failed(topic, exc)
                return
            counts[topic] += 1

        self._subs[topic] = self.create_subscription(cls, topic, callback, qos, raw=True)
        self.get_logger().info(
            f'recording {topic} [{msgtype}] ({"reliable" if reliable else "best effort"}'
            f'{", transient local" if latched else ""})')
        return True

    # -- chunks, status, stop --------------------------------------------------------------
    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if self.state == 'recording' and now - self._last_flush >= self.params['max_chunk_age']:
            self._last_flush = now
            try:
                self.writer.flush_chunk()
            except Exception as exc:  # noqa: BLE001 - counted, logged, ERROR on /diagnostics
                self._write_failed('(chunk flush)', exc)

    def _write_failed(self, topic: str, exc: Exception) -> None:
        """Count a message (or chunk) that could not be written; log it (throttled)."""
        self.write_errors += 1
        self.last_write_error = f'{topic}: {exc}'
        self.get_logger().error(f'cannot write to {self.session_dir}: {self.last_write_error} '
                                f'({self.write_errors} write errors)',
                                throttle_duration_sec=5.0)

    def status(self) -> dict[str, Any]:
        """Return the current state as a plain mapping (what ``~/status`` publishes)."""
        return {'state': self.state, 'lifecycle': self.lifecycle_state,
                'bag': str(self.session_dir) if self.session_dir else '',
                'messages': sum(self.counts.values()), 'topics': dict(self.counts),
                'skipped': dict(self.skipped), 'reindexed': sorted(self.reindexed),
                'reindex_failed': dict(self.reindex_failed),
                'write_errors': self.write_errors, 'last_write_error': self.last_write_error}

    def _publish_status(self) -> None:
        if self._status_pub is None:
            return
        try:
            self._status_pub.publish(String(data=json.dumps(self.status())))
        except Exception:  # noqa: BLE001 - publishing status must never stop recording
            pass

    def take_pending(self, limit: int = 5000) -> int:
        """
        Take up to ``limit`` queued messages per subscription and write them.

        Called by the main loop between executor turns: taking directly from the subscription
        handles avoids the executor's per-message dispatch (wait-set rebuild), which is what
        limits a Python recorder's throughput.
        """
        taken = 0
        for sub in list(self._subs.values()):
            callback = sub.callback
            for _ in range(limit):
                try:
                    with sub.handle:
                        item = sub.handle.take_message(sub.msg_type, True)
                except Exception:  # noqa: BLE001 - a destroyed handle: nothing to take
                    item = None
                if item is None:
                    break
                callback(*item)
                taken += 1
        return taken

    def drain(self) -> int:
        """
        Take every message still queued in the subscriptions and write it.

        Repeats until no subscription held anything for 0.1 s (messages still in flight
        arrive), bounded by ``drain_timeout``. Returns the number of messages taken.
        """
        taken = 0
        deadline = time.monotonic() + float(self.params['drain_timeout'])
        quiet_since = time.monotonic()
        while True:
            got = self.take_pending()
            taken += got
            now = time.monotonic()
            if got:
                quiet_since = now
            if now - quiet_since >= 0.1 or now >= deadline:
                return taken
            time.sleep(0.01)

    def finalize(self) -> None:
        """Drain the queues, close the bag (metadata.yaml); idempotent."""
        if self.state != 'recording':
            return
        self.state = 'stopping'
        drained = self.drain()
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        self.writer.close()
        self.state = 'stopped'
        self.get_logger().info(
            f'session finalized: {self.session_dir} ({sum(self.counts.values())} messages, '
            f'{drained} drained at stop)')
        self._publish_status()

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response
                 ) -> Trigger.Response:
        """Deactivate (finalize the session); the response holds the bag path and counts."""
        if self.lifecycle_state == 'active':
            ok = self.trigger_deactivate() == SUCCESS
        else:
            ok = self.state in ('idle', 'stopped')      # nothing is being recorded
        response.success = ok
        response.message = (json.dumps(self.status()) if ok else
                            f'finalizing failed: {self.last_transition_error}')
        if self.params['exit_on_stop']:
            # leave the loop once the response is out
            self.create_timer(0.2, self._request_exit)
        return response

    def _request_exit(self) -> None:
        self.stop_requested = True


def run_loop(node: SessionRecorderNode, executor, should_stop) -> None:
    """
    Take messages straight from the queues; run timers and services in between.

    While messages stream in, the queues are polled (0.5 ms pauses when empty) and the executor
    gets a non-blocking turn every 20 ms: an executor turn per message (a wait-set rebuild over
    every timer and service) would cost more than recording the message. After 50 ms without
    messages the loop blocks in the executor (woken by the next message) instead of polling.
    """
    last_turn = 0.0
    idle_polls = 0
    while rclpy.ok() and not should_stop():
        taken = node.take_pending()
        idle_polls = 0 if taken else idle_polls + 1
        if idle_polls > 100:
            executor.spin_once(timeout_sec=0.05)
            last_turn = time.monotonic()
            continue
        now = time.monotonic()
        if now - last_turn >= 0.02:
            executor.spin_once(timeout_sec=0.0)
            last_turn = now
        if not taken:
            time.sleep(0.0005)


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM/~/stop; finalize the bag; return the exit code."""
    stop = {'signal': None}

    def on_signal(signum, frame):
        stop['signal'] = signum

    def spin(node: SessionRecorderNode) -> None:
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            run_loop(node, executor, lambda: stop['signal'] is not None or node.stop_requested)
        finally:
            # release what its last spin_once still holds before the node is destroyed
            executor.shutdown(timeout_sec=1.0)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return run_node(SessionRecorderNode, NODE_NAME, spin=spin,
                    cleanup=SessionRecorderNode.finalize, args=args,
                    signal_handler_options=SignalHandlerOptions.NO)


if __name__ == '__main__':
    raise SystemExit(main())
