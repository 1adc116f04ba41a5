"""
bag_player: replay a rosbag2 bag (bag directory, bare ``.mcap`` or ``.db3``) with its timing.

Plays
    Every topic of ``bag`` (or those in ``topics``), renamed by ``remap`` (``from:=to``), with the
    recorded inter-message timing (log times) scaled by ``rate``, from ``start_offset`` seconds
    after the bag's start; ``loop`` restarts at the end, otherwise the process exits (status 0)
    once the last message is out and acknowledged by reliable subscribers (at most
    ``ack_timeout`` s). Messages are published as the recorded CDR bytes (no deserialization).

Stamps
    By default every message keeps its recorded stamps: a replay is history (``occupancy_mapper``
    accumulates H from any stamp), and the live readers of ``human/skeleton``
    (``stomp_planner``'s monitor, ``costmap_publisher``'s ``live_human`` layer) refuse its
    people as ``too_old``: a person of the past is not there now. ``restamp: true`` stamps
    every message that has a ``std_msgs/Header`` (the message's ``header`` and those of the
    messages in its sequence fields, e.g. each marker of a MarkerArray) with the player's
    clock at publication: the replayed person is then a person there now (a replayed test of
    the live monitor). Those topics are deserialized and serialized again (``restamped`` in
    ``~/stats`` counts the messages stamped); a message without a header is played as recorded.

    Topic names: a bag may store names without the leading ``/`` (other tools write them that
    way); such a name is played as the absolute name (``a/b`` on ``/a/b``), and ``topics`` and
    ``remap`` entries match it with or without the ``/``. An entry of ``topics`` or ``remap``
    that names no topic of the bag is an error (exit 1, naming the entry and the bag's topics),
    and so is a selection that leaves nothing to play (every selected topic of an unknown type,
    or an empty bag).

    Types are those with an importable Python message package (common_interfaces and whatever
    else is installed); a topic of another type is skipped with one warning. A truncated or
    corrupt file is replayed as far as it is readable; what was not is logged and reported in
    ``~/status``. A fieldless type recorded with an empty schema (``std_msgs/msg/Empty``) plays.

QoS
    Publishers use the recorded QoS: reliable unless every recorded publisher was best effort,
    transient local when every one was; history ``KEEP_LAST`` with depth ``qos_depth``. The
    default ``qos_depth: 0`` (auto) makes the depth of each topic the number of its messages in
    the bag (at least 10, at most 100000): a burst replay (a high ``rate``) then never overwrites
    a message in the publisher's history before a slow reliable subscriber acknowledged it.
    Transient-local topics keep the recorded depth (1 when not recorded), since a late-joining
    subscriber receives that many old messages.
    Best effort cannot be repaired by DDS: where messages fall due faster than
    ``max_publish_rate`` (default 20000 messages/s over all topics, 0 = no cap) the player
    paces them (blocks of 64) at that rate, which a subscriber on the same host with a queue as
    deep as the burst keeps up with (measured here: 3000 messages back to back, about 100000/s,
    lost ~5% at a best-effort subscriber in another process; at 40000/s none). A best-effort
    subscription shallower than the burst still loses messages, and DDS does not tell the
    player (see Acknowledgements).

Acknowledgements
    At the end of playback the player asks DDS, topic by topic, whether every subscriber
    matched to a reliable publisher acknowledged every message (``wait_for_all_acked``,
    sharing one ``ack_timeout``; Fast DDS asks readers for acknowledgements every 3 s by
    default, so a timeout much below that reports delivered messages as unacknowledged).
    DDS answers yes or no, not how many: a topic is reported ``acked: <published>`` when all
    were acknowledged by the matched subscribers, ``acked: null, unacked: null`` (unknown
    count, at least one) when not; a reliable topic with no subscriber at the end has nothing
    acknowledged (``unacked: <published>``); best-effort topics are ``not tracked by DDS``. A
    topic that published more messages than its history depth (``loop``, or a ``qos_depth``
    below its count) is never reported fully acknowledged: DDS drops a message overwritten in a
    KEEP_LAST history without telling. Subscribers that left before the end are not accounted.

Publishes
    ``~/status``: std_msgs/String JSON, latched: ``state`` (waiting, playing, done), ``loops``,
    ``published`` per output topic, ``skipped`` topics with the reason, ``read`` (the bag
    reader's report: truncated files, corrupt chunks, problems).

    ``~/stats``: std_msgs/String JSON counters, latched, every second and at the end:
    ``published`` (total), ``topics`` (per output topic: ``published``, ``reliability``,
    ``depth``, ``subscribers``, ``acked``, ``unacked``, ``ack``: the verdict in words),
    ``acked``, ``unacked_topics``, ``untracked`` (best-effort messages), ``read_problems``,
    ``restamped`` (messages stamped now, ``restamp``).
    The final log line says the same.

    ``/diagnostics``: ``diagnostic_msgs/DiagnosticArray``, every ``diagnostics_period`` s, one
    status (OK / WARN / ERROR with the reasons, these counters as key-values, the last one when
    playback ended); the level rules are :data:`hacoll_ros.ros.diagnostics.BAG_PLAYER_RULES`.

Before the first message the player waits until every played topic has
``wait_for_subscribers`` subscriptions (at most ``wait_timeout`` s), then ``delay`` s.
"""

from __future__ import annotations

import json
import time
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import Header, String

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.io.bags import BagReadReport, open_bag, ros_message_class
from hacoll_ros.ros.diagnostics import BAG_PLAYER_RULES, NodeDiagnostics
from hacoll_ros.ros.node_main import run_node
from hacoll_ros.ros.params import non_empty, non_negative, ParameterTable, ParamSpec, positive
from hacoll_ros.ros.qos import LATCHED_QOS

NODE_NAME = 'bag_player'


#: Publisher history depth of a topic with ``qos_depth: 0`` (auto): its message count, clamped.
AUTO_DEPTH_MIN = 10
AUTO_DEPTH_MAX = 100_000


def parse_remaps(entries: list[str]) -> dict[str, str]:
    """``['/a:=/b', 'c:=d']`` -> ``{'/a': '/b', '/c': '/d'}``; ConfigError on a bad entry."""
    out = {}
    for entry in entries:
        sep = ':=' if ':=' in entry else (':' if entry.count(':') == 1 else None)
        if sep is None:
            raise ConfigError(f'remap entry {entry!r} is not from:=to')
        src, dst = (x.strip() for x in entry.split(sep, 1))
        if not src or not dst:
            raise ConfigError(f'remap entry {entry!r} is not from:=to')
        out[_absolute(src)] = _absolute(dst)
    return out


def _absolute(name: str) -> str:
    return name if name.startswith('/') else '/' + name


def _check_remaps(value: Any) -> str | None:
    try:
        parse_remaps(list(value))
    except ConfigError as exc:
        return str(exc)
    return None


def _check_topics(value: Any) -> str | None:
    return None if all(isinstance(v, str) and v.strip() for v in value) else \
        'every entry must be a non-empty topic name'


PARAMS = (
    ParamSpec('bag', '', 'bag directory, bare .mcap or .db3 file to play', check=non_empty,
              read_only=True),
    ParamSpec('rate', 1.0, 'playback speed factor (2.0 = twice as fast)', check=positive,
              constraints='> 0'),
    ParamSpec('loop', False, 'restart at the end instead of exiting'),
    ParamSpec('start_offset', 0.0, 'start this many seconds after the bag start, s',
              check=non_negative, read_only=True, constraints='>= 0'),
    ParamSpec('topics', [], 'topics to play (with or without the leading /); empty = all',
              check=_check_topics,
              array_type='string_array', read_only=True),
    ParamSpec('remap', [], "output topic names: 'from:=to' entries", check=_check_remaps,
              array_type='string_array', read_only=True),
    ParamSpec('qos_depth', 0, 'history depth of the publishers; 0 = auto: per topic its '
              f'message count in the bag ({AUTO_DEPTH_MIN}..{AUTO_DEPTH_MAX})',
              check=lambda v: None if v >= 0 else 'must be >= 0 (0 = auto)', read_only=True),
    ParamSpec('max_publish_rate', 20000.0, 'cap on messages per second over all topics in a '
              'burst (a high rate); 0 = none', check=non_negative, constraints='>= 0'),
    ParamSpec('wait_for_subscribers', 0, 'before playing, wait until every played topic has '
              'this many subscriptions', check=lambda v: None if v >= 0 else 'must be >= 0',
              read_only=True),
    ParamSpec('wait_timeout', 10.0, 'longest wait for subscribers, s', check=non_negative,
              read_only=True),
    ParamSpec('delay', 0.0, 'pause before the first message, s', check=non_negative,
              read_only=True),
    ParamSpec('restamp', False, 'stamp every played message that has a std_msgs/Header (and '
              'the headers of the messages in its sequences, e.g. MarkerArray markers) with the '
              "player's clock at publication instead of the recorded stamp (a replayed person "
              'is then there now for the live readers); false = the recorded stamps (history)',
              read_only=True),
    ParamSpec('ack_timeout', 5.0, 'at the end, wait this long at most for reliable '
              'subscribers to acknowledge (all topics together), s; Fast DDS asks for '
              'acknowledgements every 3 s by default', check=non_negative),
)


def qos_from_recorded(profiles, depth: int) -> QoSProfile:
    """Choose the publisher QoS of a topic from its recorded ``offered_qos_profiles``."""
    reliable = not profiles or any(p.get('reliability') != 'best_effort' for p in profiles)
    latched = bool(profiles) and all(p.get('durability') == 'transient_local'
                                     for p in profiles)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


def set_stamps(msg: Any, stamp: Any) -> int:
    """
    Set ``stamp`` on the ``std_msgs/Header`` of ``msg`` and of the messages in its sequences.

    Returns how many headers were stamped (0: the message has none, played as recorded).
    """
    stamped = 0
    header = getattr(msg, 'header', None)
    if isinstance(header, Header):
        header.stamp = stamp
        stamped += 1
    for field in msg.get_fields_and_field_types():
        value = getattr(msg, field)
        if isinstance(value, (list, tuple)):
            for item in value:
                inner = getattr(item, 'header', None)
                if isinstance(inner, Header):
                    inner.stamp = stamp
                    stamped += 1
    return stamped


def auto_depth(profiles, count: int) -> int:
    """
    Return the publisher depth for ``qos_depth: 0``: the message count, clamped.

    A transient-local topic keeps the recorded depth (1 when unknown): a late-joining
    subscriber gets that many old messages, as from the recorded publisher.
    """
    if profiles and all(p.get('durability') == 'transient_local' for p in profiles):
        recorded = [int(p.get('depth') or 0) for p in profiles]
        return max(1, max(recorded))
    return min(AUTO_DEPTH_MAX, max(AUTO_DEPTH_MIN, int(count)))


#: Messages per pacing block of ``max_publish_rate``.
_BURST_BLOCK = 64

_UNTRACKED = {'acked': None, 'unacked': None, 'ack': 'best effort: not tracked by DDS'}


class BagPlayerNode(Node):
    """Publish the messages of one bag with their recorded timing."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.params = ParameterTable(self, PARAMS, on_change=self._on_change)
        p = self.params
        self.bag = open_bag(p['bag'])                 # BagError: not a bag -> exit 1
        info = self.bag.info()
        self.start_ns = info.start_ns
        self.end_ns = info.end_ns
        remaps = parse_remaps(p['remap'])
        # bag topic -> its absolute name ('a/b' and '/a/b' are the same topic to ROS)
        absolute = {name: _absolute(name) for name in info.topic_info}
        known = set(absolute.values())
        include = {_absolute(t) for t in p['topics']}
        for what, names in (('topics', include), ('remap', set(remaps))):
            missing = sorted(names - known)
            if missing:
                raise ConfigError(f'{what} entries {missing} name no topic of {self.bag.path} '
                                  f'(its topics: {sorted(known) or "none"})')
        self.publishers_: dict[str, Any] = {}
        self._classes: dict[str, Any] = {}         # restamp: the topics that may have a header
        self.restamped = 0
        self.output: dict[str, str] = {}
        self.skipped: dict[str, str] = {}
        self.depth: dict[str, int] = {}
        out_types: dict[str, str] = {}
        for name, ti in info.topic_info.items():
            if include and absolute[name] not in include:
                continue
            cls = ros_message_class(ti.msgtype)
            if cls is None:
                self.skipped[name] = f'type {ti.msgtype} is not known here'
                self.get_logger().warning(f'skipping {name}: {self.skipped[name]}')
                continue
            out = remaps.get(absolute[name], absolute[name])
            if out_types.setdefault(out, ti.msgtype) != ti.msgtype:
                raise ConfigError(f'{name} ({ti.msgtype}) would be played on {out}, which '
                                  f'already carries {out_types[out]}; remap one of them')
            depth = int(p['qos_depth']) or auto_depth(ti.offered_qos_profiles, ti.count)
            qos = qos_from_recorded(ti.offered_qos_profiles, depth)
            self.publishers_[name] = self.create_publisher(cls, out, qos)
            if p['restamp']:
                self._classes[name] = cls
            self.output[name] = out
            self.depth[out] = max(depth, self.depth.get(out, 0))
        if not self.publishers_:
            why = '; '.join(f'{n}: {r}' for n, r in self.skipped.items()) or (
                'the bag has no topics' if not info.topic_info else 'no topic selected')
            raise ConfigError(f'nothing to play in {self.bag.path} ({why})')
        self.published: dict[str, int] = {self.output[n]: 0 for n in self.publishers_}
        self.acks: dict[str, dict[str, Any]] = {}
        self.report = BagReadReport()
        self.state = 'waiting'
        self.loops = 0
        self._rate_changed = False
        self._status_pub = self.create_publisher(String, '~/status', LATCHED_QOS)
        self._stats_pub = self.create_publisher(String, '~/stats', LATCHED_QOS)
        self.create_timer(1.0, self.publish_status)
        self._diagnostics = NodeDiagnostics(
            self, self.params, 'player', self._diagnostic_counters, BAG_PLAYER_RULES,
            ok_message=lambda c: f'{c["state"]}: {c["published"]} messages published from '
                                 f'{c["bag"]}')
        self.get_logger().info(
            f'{self.bag.path}: playing {len(self.publishers_)} topic(s), '
            f'{(self.end_ns - self.start_ns) / 1e9:.2f} s at rate {p["rate"]}')
        self.publish_status()

    def _on_change(self, names: set) -> None:
        if 'rate' in names:
            self._rate_changed = True

    def status(self) -> dict[str, Any]:
        """Return the current state as a plain mapping (what ``~/status`` publishes)."""
        r = self.report
        return {'state': self.state, 'bag': str(self.bag.path), 'loops': self.loops,
                'published': dict(self.published), 'skipped': dict(self.skipped),
                'read': {'ok': r.ok, 'messages': r.messages,
                         'truncated_files': r.truncated_files,
                         'corrupt_chunks': r.corrupt_chunks, 'problems': list(r.problems)}}

    def stats(self) -> dict[str, Any]:
        """Counters as published on ``~/stats`` (acknowledgements once playback ended)."""
        topics = {}
        for name, pub in self.publishers_.items():
            out = self.output[name]
            if out in topics:
                continue
            reliable = pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
            entry = {'published': self.published[out],
                     'reliability': 'reliable' if reliable else 'best_effort',
                     'depth': self.depth[out], 'subscribers': pub.get_subscription_count()}
            entry.update(self.acks.get(out) or (
                {'acked': None, 'unacked': None, 'ack': 'pending (asked at the end)'}
                if reliable else _UNTRACKED))
            topics[out] = entry
        unacked = sorted(t for t, e in topics.items()
                         if e['reliability'] == 'reliable' and e['acked'] != e['published'])
        return {'state': self.state, 'published': sum(self.published.values()),
                'acked': sum(e['acked'] or 0 for e in topics.values()),
                'unacked_topics': unacked if self.acks else [],
                'untracked': sum(e['published'] for e in topics.values()
                                 if e['reliability'] != 'reliable'),
                'read_problems': len(self.report.problems), 'restamped': self.restamped,
                'topics': topics}

    def _diagnostic_counters(self) -> dict[str, Any]:
        """Counters of the /diagnostics status: ``~/stats`` plus bag, loops, skipped topics."""
        return {**self.stats(), 'bag': str(self.bag.path), 'loops': self.loops,
                'skipped': dict(self.skipped)}

    def publish_status(self) -> None:
        """Publish ``~/status`` and ``~/stats``."""
        self._status_pub.publish(String(data=json.dumps(self.status())))
        self._stats_pub.publish(String(data=json.dumps(self.stats(), sort_keys=True)))

    def collect_acks(self) -> None:
        """
        Ask DDS whether each reliable topic's subscribers acknowledged everything.

        One ``ack_timeout`` is shared by all topics. DDS says yes or no per publisher, not how
        many messages are missing: a no gives ``acked``/``unacked`` ``None`` (unknown).
        """
        timeout = float(self.params['ack_timeout'])
        deadline = time.monotonic() + timeout
        per_out: dict[str, list] = {}
        for name, pub in self.publishers_.items():
            per_out.setdefault(self.output[name], []).append(pub)
        for out, pubs in per_out.items():
            if pubs[0].qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                self.acks[out] = dict(_UNTRACKED)
                continue
            n = self.published[out]
            subs = min(p.get_subscription_count() for p in pubs)
            if not subs:
                self.acks[out] = {'acked': 0, 'unacked': n,
                                  'ack': 'no subscriber matched at the end: nothing '
                                         'acknowledged'}
                continue
            ok = all(pub.wait_for_all_acked(
                Duration(seconds=max(0.0, deadline - time.monotonic()))) for pub in pubs)
            if ok and n > self.depth[out]:
                # KEEP_LAST: a message overwritten in the history before it was acknowledged
                # is gone without DDS saying so; 'all acked' covers only what was still held
                self.acks[out] = {'acked': None, 'unacked': None,
                                  'ack': f'DDS reports all it still held acknowledged, but '
                                         f'{n} published > history depth {self.depth[out]}: '
                                         'older messages may have been overwritten before '
                                         'acknowledgement (raise qos_depth)'}
            elif ok:
                self.acks[out] = {'acked': n, 'unacked': 0,
                                  'ack': f'all acknowledged by the {subs} matched '
                                         'subscriber(s)'}
            else:
                self.acks[out] = {'acked': None, 'unacked': None,
                                  'ack': f'NOT all acknowledged within {timeout:g} s by the '
                                         f'{subs} matched subscriber(s); DDS does not say how '
                                         'many are missing'}

    def final_line(self) -> str:
        """Return the last log line: published, acknowledged, unacknowledged, untracked."""
        st = self.stats()
        rel = {t: e for t, e in st['topics'].items() if e['reliability'] == 'reliable'}
        ok = [t for t, e in rel.items() if e['acked'] == e['published'] and e['subscribers']]
        none = [t for t, e in rel.items() if not e['subscribers']]
        bad = [t for t in rel if t not in ok and t not in none]
        text = (f'done: {st["published"]} messages published on {len(st["topics"])} topic(s); '
                f'reliable: {sum(rel[t]["published"] for t in ok)} acknowledged by every '
                f'subscriber ({len(ok)} topic(s))')
        if bad:
            why = {t: ('may be overwritten in a history shallower than published'
                       if 'history depth' in rel[t]['ack'] else 'timeout') for t in bad}
            text += (f', {sum(rel[t]["published"] for t in bad)} NOT all acknowledged as far '
                     'as DDS tells (it gives no count): '
                     + ', '.join(f'{t} ({why[t]})' for t in sorted(bad)))
        if none:
            text += f', no subscriber at the end: {", ".join(sorted(none))}'
        if st['untracked']:
            text += f'; best effort: {st["untracked"]} not tracked by DDS'
        return text

    # -- playback ----------------------------------------------------------------------------
    def _wait_until(self, target: float, executor) -> None:
        while rclpy.ok():
            remaining = target - time.monotonic()
            if remaining > 0.003:
                executor.spin_once(timeout_sec=min(remaining - 0.002, 0.05))
            elif remaining > 0:
                time.sleep(remaining)
            else:
                return

    def wait_for_subscribers(self, executor) -> None:
        """Wait for ``wait_for_subscribers`` subscriptions per topic, then ``delay``."""
        need = int(self.params['wait_for_subscribers'])
        deadline = time.monotonic() + float(self.params['wait_timeout'])
        while need and rclpy.ok() and time.monotonic() < deadline:
            if all(pub.get_subscription_count() >= need for pub in self.publishers_.values()):
                break
            executor.spin_once(timeout_sec=0.05)
        self._wait_until(time.monotonic() + float(self.params['delay']), executor)

    def play_once(self, executor) -> None:
        """Publish the bag once from ``start_offset``, keeping the recorded timing."""
        self.state = 'playing'
        self.publish_status()
        t0_bag = self.start_ns + int(float(self.params['start_offset']) * 1e9)
        rate = float(self.params['rate'])
        t0_wall = time.monotonic()
        report = self.report = BagReadReport()
        pubs = self.publishers_
        out_names = self.output
        counts = self.published
        max_rate = float(self.params['max_publish_rate'])
        block_n, block_t0 = 0, time.monotonic()
        for m in self.bag.raw_messages(topics=list(pubs), report=report):
            if m.log_time_ns < t0_bag:
                continue
            if self._rate_changed:
                # keep the current bag time where it is, continue at the new rate
                self._rate_changed = False
                now = time.monotonic()
                bag_now = (now - t0_wall) * rate
                rate = float(self.params['rate'])
                t0_wall = now - bag_now / rate
            target = t0_wall + (m.log_time_ns - t0_bag) / 1e9 / rate
            if target - time.monotonic() > 0:
                self._wait_until(target, executor)
            if not rclpy.ok():
                return
            pubs[m.topic].publish(self._restamped(m) if m.topic in self._classes else m.data)
            counts[out_names[m.topic]] += 1
            block_n += 1
            if block_n == _BURST_BLOCK:
                # a burst (messages due faster than max_publish_rate): pause so that the
                # average stays at the cap; best-effort subscribers would lose the excess
                pause = block_n / max_rate - (time.monotonic() - block_t0) if max_rate else 0
                if pause > 0:
                    self._wait_until(time.monotonic() + pause, executor)
                block_n, block_t0 = 0, time.monotonic()
        self.loops += 1
        if not report.ok:
            self.get_logger().warning(f'{self.bag.path}: {report.summary()}')

    def _restamped(self, m) -> Any:
        """Return message ``m`` stamped now (``restamp``); one without a header: its bytes."""
        msg = deserialize_message(bytes(m.data), self._classes[m.topic])
        if not set_stamps(msg, self.get_clock().now().to_msg()):
            return m.data           # no header (or an empty sequence): played as recorded
        self.restamped += 1
        return msg

    def run(self, executor) -> None:
        """Wait for subscribers, play (looping if asked), then wait for acknowledgements."""
        self.wait_for_subscribers(executor)
        while rclpy.ok():
            self.play_once(executor)
            if not self.params['loop']:
                break
        self.collect_acks()
        self.state = 'done'
        self.publish_status()
        self._diagnostics.publish()     # the final state, before the process exits
        # the final state reaches its readers
        for pub in (self._status_pub, self._stats_pub, self._diagnostics.publisher):
            if pub.get_subscription_count():
                pub.wait_for_all_acked(Duration(seconds=1.0))
        line = self.final_line()
        st = self.stats()
        if st['unacked_topics']:
            self.get_logger().warning(line)
        else:
            self.get_logger().info(line)


def main(args: list[str] | None = None) -> int:
    """Play the bag; exit when done (unless looping) or interrupted; returns the exit code."""
    def spin(node: BagPlayerNode) -> None:
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            node.run(executor)
        finally:
            # release what its last spin_once still holds before the node is destroyed
            executor.shutdown(timeout_sec=1.0)

    return run_node(BagPlayerNode, NODE_NAME, spin=spin, args=args, failure='cannot play')


if __name__ == '__main__':
    raise SystemExit(main())
