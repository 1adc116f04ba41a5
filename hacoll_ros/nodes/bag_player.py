"""
bag_player: replay a rosbag2 bag (bag directory, bare ``.mcap`` or ``.db3``) with its timing.

Plays
    Every topic of ``bag`` (or those in ``topics``), renamed by ``remap`` (``from:=to``), with the
    recorded inter-message timing (log times) scaled by ``rate``, from ``start_offset`` seconds
    after the bag's start; ``loop`` restarts at the end, otherwise the process exits (status 0)
    once the last message is out and acknowledged by reliable subscribers (at most
    ``ack_timeout`` s). Messages are published as the recorded CDR bytes (no deserialization).
    Publishers use the recorded QoS (reliable unless every recorded publisher was best effort,
    transient local when every one was; depth ``qos_depth``).

    Types are those with an importable Python message package (common_interfaces and whatever
    else is installed); a topic of another type is skipped with one warning. A truncated or
    corrupt file is replayed as far as it is readable; what was not is logged and reported in
    ``~/status``.

Publishes
    ``~/status``: std_msgs/String JSON, latched: ``state`` (waiting, playing, done), ``loops``,
    ``published`` per output topic, ``skipped`` topics with the reason, ``read`` (the bag
    reader's report: truncated files, corrupt chunks, problems).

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
from std_msgs.msg import String

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.io.bags import BagReadReport, open_bag, ros_message_class
from hacoll_ros.ros.node_main import run_node
from hacoll_ros.ros.params import non_empty, non_negative, ParameterTable, ParamSpec, positive
from hacoll_ros.ros.qos import LATCHED_QOS

NODE_NAME = 'bag_player'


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
    ParamSpec('topics', [], 'topics to play (exact names); empty = all', check=_check_topics,
              array_type='string_array', read_only=True),
    ParamSpec('remap', [], "output topic names: 'from:=to' entries", check=_check_remaps,
              array_type='string_array', read_only=True),
    ParamSpec('qos_depth', 100, 'history depth of the publishers',
              check=lambda v: None if v >= 1 else 'must be >= 1', read_only=True),
    ParamSpec('wait_for_subscribers', 0, 'before playing, wait until every played topic has '
              'this many subscriptions', check=lambda v: None if v >= 0 else 'must be >= 0',
              read_only=True),
    ParamSpec('wait_timeout', 10.0, 'longest wait for subscribers, s', check=non_negative,
              read_only=True),
    ParamSpec('delay', 0.0, 'pause before the first message, s', check=non_negative,
              read_only=True),
    ParamSpec('ack_timeout', 2.0, 'at the end, wait this long at most for reliable '
              'subscribers to acknowledge, s', check=non_negative),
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
        include = {_absolute(t) for t in p['topics']}
        missing = include - set(info.topic_info)
        if missing:
            self.get_logger().warning(f'not in the bag: {sorted(missing)}')
        self.publishers_: dict[str, Any] = {}
        self.output: dict[str, str] = {}
        self.skipped: dict[str, str] = {}
        for name, ti in info.topic_info.items():
            if include and name not in include:
                continue
            cls = ros_message_class(ti.msgtype)
            if cls is None:
                self.skipped[name] = f'type {ti.msgtype} is not known here'
                self.get_logger().warning(f'skipping {name}: {self.skipped[name]}')
                continue
            out = remaps.get(name, name)
            qos = qos_from_recorded(ti.offered_qos_profiles, int(p['qos_depth']))
            self.publishers_[name] = self.create_publisher(cls, out, qos)
            self.output[name] = out
        self.published: dict[str, int] = {self.output[n]: 0 for n in self.publishers_}
        self.report = BagReadReport()
        self.state = 'waiting'
        self.loops = 0
        self._rate_changed = False
        self._status_pub = self.create_publisher(String, '~/status', LATCHED_QOS)
        self.create_timer(1.0, self.publish_status)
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

    def publish_status(self) -> None:
        """Publish ``~/status``."""
        self._status_pub.publish(String(data=json.dumps(self.status())))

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
            pubs[m.topic].publish(m.data)
            counts[out_names[m.topic]] += 1
        self.loops += 1
        if not report.ok:
            self.get_logger().warning(f'{self.bag.path}: {report.summary()}')

    def run(self, executor) -> None:
        """Wait for subscribers, play (looping if asked), then wait for acknowledgements."""
        self.wait_for_subscribers(executor)
        while rclpy.ok():
            self.play_once(executor)
            if not self.params['loop']:
                break
        self.state = 'done'
        timeout = Duration(seconds=float(self.params['ack_timeout']))
        for pub in self.publishers_.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                pub.wait_for_all_acked(timeout)
        self.publish_status()
        self.get_logger().info(f'done: {sum(self.published.values())} messages published')


def main(args: list[str] | None = None) -> int:
    """Play the bag; exit when done (unless looping) or interrupted; returns the exit code."""
    def spin(node: BagPlayerNode) -> None:
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        node.run(executor)

    return run_node(BagPlayerNode, NODE_NAME, spin=spin, args=args, failure='cannot play')


if __name__ == '__main__':
    raise SystemExit(main())
