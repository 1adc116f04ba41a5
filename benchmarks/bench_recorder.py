"""session_recorder throughput with zero loss, for skeleton-sized messages.

A publisher process sends N Azure Kinect ``visualization_msgs/MarkerArray`` messages of one
body (32 markers, about 7 kB; ``--message cloud`` sends a 32-joint ``sensor_msgs/PointCloud2``
instead) as fast as it can, reliable KEEP_ALL, each with its sequence number in the first
marker's stamp, and waits until every message is acknowledged. The recorder under test is the
real node process (``python -m hacoll_ros.nodes.session_recorder``); the reference measured in
the same run is a straightforward rclpy recorder (deserializing subscription, ``rclpy.spin``,
``serialize_message`` and the ``rosbags`` MCAP writer). Each bag is read back with
``mcap_ros2``: the message count and sequence must be exactly N and 0..N-1 (zero loss, in
order). Throughput = N / (last - first receive time in the bag). Target: >= 10,000 msg/s.

Run: ``python benchmarks/bench_recorder.py [-n N] [--message marker_array|cloud]``.
"""

from __future__ import annotations

import argparse
import collections
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TOPIC = '/bench/skeleton'


def _template(kind: str) -> tuple[bytes, int, str]:
    """Serialized message, byte offset of a uint32/int32 sequence field, message type."""
    from rclpy.serialization import deserialize_message, serialize_message
    if kind == 'marker_array':
        from visualization_msgs.msg import Marker, MarkerArray
        msg = MarkerArray()
        for j in range(32):
            m = Marker()
            m.header.frame_id = 'depth_camera_link'
            m.id = 100 + j
            m.type = Marker.SPHERE
            m.pose.position.x, m.pose.position.y, m.pose.position.z = 0.01 * j, 0.2, 1.5
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = m.scale.z = 0.05
            m.lifetime.nanosec = 250_000_000
            msg.markers.append(m)
        data = serialize_message(msg)
        offset = 8      # encapsulation (4) + sequence length (4) -> markers[0].header.stamp.sec
        check = bytearray(data)
        struct.pack_into('<i', check, offset, 12345)
        assert deserialize_message(bytes(check), MarkerArray).markers[0].header.stamp.sec == 12345
        return data, offset, 'visualization_msgs/msg/MarkerArray'
    from sensor_msgs.msg import PointCloud2, PointField
    msg = PointCloud2()
    msg.header.frame_id = 'world'
    msg.height, msg.width = 1, 32
    msg.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, n in enumerate('xyz')]
    msg.point_step, msg.row_step = 12, 12 * 32
    msg.data = bytes(12 * 32)
    data = serialize_message(msg)
    offset = 4          # header.stamp.sec
    check = bytearray(data)
    struct.pack_into('<i', check, offset, 12345)
    assert deserialize_message(bytes(check), PointCloud2).header.stamp.sec == 12345
    return data, offset, 'sensor_msgs/msg/PointCloud2'


def _qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def role_publisher(n: int, kind: str, pub_id: int = 0) -> int:
    """Publish n messages as fast as possible once a subscriber matched; print the rate.

    Each message carries ``pub_id * 10**8 + i`` in its sequence field. A publish the middleware
    refuses (its KEEP_ALL history full behind a slow subscriber) is retried, never dropped.
    """
    import rclpy
    from rclpy.duration import Duration
    from hacoll_ros.io.bags import ros_message_class
    data, offset, msgtype = _template(kind)
    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    pub = node.create_publisher(ros_message_class(msgtype), TOPIC, _qos())
    deadline = time.monotonic() + 60
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)                       # let the subscriber finish matching
    buf = bytearray(data)
    retries = 0
    t0 = time.perf_counter()
    for i in range(n):
        struct.pack_into('<i', buf, offset, pub_id * 10**8 + i)
        while True:
            try:
                pub.publish(bytes(buf))
                break
            except Exception:  # noqa: BLE001 - RCLError: history full, try again
                retries += 1
                time.sleep(0.001)
    t1 = time.perf_counter()
    acked = pub.wait_for_all_acked(Duration(seconds=120))
    print(f'publisher {pub_id}: {n / (t1 - t0):.0f} msg/s, {retries} retried publishes, all '
          f'acknowledged: {acked}', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if acked else 1


def role_reference(out: str, kind: str, expected: int) -> int:
    """Record TOPIC the straightforward way until ``expected`` messages (or SIGINT)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    from hacoll_ros.io.bags import ros_message_class
    _, _, msgtype = _template(kind)
    store = get_typestore(Stores.ROS2_JAZZY)
    rclpy.init()
    node = rclpy.create_node('bench_reference_recorder')
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conn = writer.add_connection(TOPIC, msgtype, typestore=store)

    count = [0]

    def callback(msg):
        writer.write(conn, time.time_ns(), serialize_message(msg))
        count[0] += 1

    node.create_subscription(ros_message_class(msgtype), TOPIC, callback, _qos())
    try:
        while rclpy.ok() and count[0] < expected:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        writer.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _check(bag: Path, n: int, kind: str, publishers: int) -> tuple[float, int, bool]:
    """(throughput msg/s, messages in the bag, zero loss and in order), read with ``mcap``.

    Zero loss and in order: per publisher, the sequence numbers (read from the raw CDR at their
    known offset) are exactly 0..n-1. The first and last 50 messages are also decoded with
    ``mcap_ros2`` (decoding all 7 kB MarkerArrays would take ~1 ms each).
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    _, offset, _ = _template(kind)
    seq, times, head, tail = [], [], [], collections.deque(maxlen=50)
    for f in sorted(bag.glob('*.mcap')):
        with open(f, 'rb') as fh:
            for schema, _, m in make_reader(fh).iter_messages(log_time_order=False):
                seq.append(struct.unpack_from('<i', m.data, offset)[0])
                times.append(m.log_time)
                (head if len(head) < 50 else tail).append((schema, m))
    if len(times) < 2:
        return 0.0, len(seq), False
    decoder = DecoderFactory().decoder_for('cdr', head[0][0])
    for schema, m in head + list(tail):
        msg = decoder(m.data)
        got = msg.markers[0].header.stamp.sec if kind == 'marker_array' else msg.header.stamp.sec
        assert got == struct.unpack_from('<i', m.data, offset)[0]
    rate = (len(times) - 1) / ((max(times) - min(times)) / 1e9)
    exact = all([s % 10**8 for s in seq if s // 10**8 == p] == list(range(n))
                for p in range(publishers))
    return rate, len(seq), exact and len(seq) == n * publishers


def _cpu_seconds(pid: int) -> float:
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _run(label: str, recorder_cmd: list[str], bag_dir: Path, n: int, kind: str,
         publishers: int, env: dict, exits_itself: bool = False
         ) -> tuple[float, int, bool, float]:
    rec = subprocess.Popen(recorder_cmd, env=env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.STDOUT, start_new_session=True)
    cpu = 0.0
    try:
        time.sleep(1.0)
        cpu0 = _cpu_seconds(rec.pid)
        pubs = [subprocess.Popen([sys.executable, __file__, '--role', 'publisher', '-n', str(n),
                                  '--message', kind, '--id', str(k)], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                for k in range(publishers)]
        for p in pubs:
            out, _ = p.communicate(timeout=600)
            print(f'  [{label}] {out.strip().splitlines()[-1] if out.strip() else "?"}')
        cpu = _cpu_seconds(rec.pid) - cpu0
        deadline = time.monotonic() + 300
        while exits_itself and time.monotonic() < deadline:
            try:
                cpu = _cpu_seconds(rec.pid) - cpu0     # last reading before it exits
            except (OSError, IndexError, ValueError):
                break
            if rec.poll() is not None:
                break
            time.sleep(0.1)
    finally:
        rec.send_signal(signal.SIGINT)
        try:
            rec.wait(60)
        except subprocess.TimeoutExpired:
            rec.kill()
    bags = [p for p in bag_dir.rglob('metadata.yaml')]
    bag = bags[0].parent if bags else bag_dir
    return (*_check(bag, n, kind, publishers), cpu)


def main(argv: list[str] | None = None) -> int:
    """Measure the recorder and the reference; print both and the ratio."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('-n', type=int, default=20000, help='messages per publisher')
    parser.add_argument('--n-reference', type=int, default=1000,
                        help='messages per publisher for the (slow) reference')
    parser.add_argument('--message', choices=('marker_array', 'cloud'), default='marker_array')
    parser.add_argument('--role', choices=('bench', 'publisher', 'reference'), default='bench')
    parser.add_argument('--publishers', type=int, default=2,
                        help='publisher processes (one Python publisher offers ~10k msg/s)')
    parser.add_argument('--id', type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument('--out', default='')
    args = parser.parse_args(argv)
    if args.role == 'publisher':
        return role_publisher(args.n, args.message, args.id)
    if args.role == 'reference':
        return role_reference(args.out, args.message, args.n * args.publishers)

    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(101, 200))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    tmp = Path(tempfile.mkdtemp(prefix='bench_recorder_'))
    try:
        size = len(_template(args.message)[0])
        print(f'{args.n} {args.message} messages of {size} bytes, reliable KEEP_ALL')
        ours = _run('session_recorder', [
            sys.executable, '-m', 'hacoll_ros.nodes.session_recorder', '--ros-args',
            '-p', f'output_dir:={tmp / "ours"}', '-p', f'topics:=[{TOPIC}]',
            '-p', 'discovery_period:=0.2'], tmp / 'ours', args.n, args.message,
            args.publishers, env)
        ref = _run('reference', [sys.executable, __file__, '--role', 'reference',
                                 '--out', str(tmp / 'ref' / 'bag'), '--message', args.message,
                                 '-n', str(args.n_reference), '--publishers',
                                 str(args.publishers)],
                   tmp / 'ref', args.n_reference, args.message, args.publishers, env,
                   exits_itself=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    total = args.n * args.publishers
    rows = (('session_recorder', ours, args.n * args.publishers),
            ('reference (rclpy spin + rosbags)', ref, args.n_reference * args.publishers))
    for label, (rate, count, exact, cpu), want in rows:
        print(f'{label:34s} {rate:9.0f} msg/s   {count}/{want} recorded   '
              f'{"zero loss, in order" if exact else "LOSS OR DISORDER"}   '
              f'recorder CPU {cpu / max(count, 1) * 1e6:.0f} us/msg')
    ratio = ours[0] / ref[0] if ref[0] else float('inf')
    ok = ours[2] and ours[0] >= 10_000
    print(f'ratio session_recorder / reference: {ratio:.1f}x (throughput); '
          f'{total} messages; target >= 10,000 msg/s with zero loss: '
          f'{"met" if ok else "NOT met"}')
    return 0 if ok else 1


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    sys.exit(main())
