"""Skeleton ingestion throughput: raw CDR reader vs rclpy deserialization.

Part 1 (always, in process): the MarkerArray messages of a bundled bag (raw CDR read with the
``mcap`` library, 32 markers per body) go through

- fast: :func:`hacoll_ros.io.marker_cdr.bodies_from_marker_array_cdr` + ``SkeletonIngestor``,
- reference: ``rclpy.serialization.deserialize_message`` +
  :func:`hacoll_ros.io.skeleton_decode.bodies_from_marker_array` + the same ingestor,
- (second reference) rosbags' ``deserialize_cdr`` + the same decode + ingest,

same messages, same run, interleaved repetitions (best of ``--repeat``); prints messages/s of
each and the ratio fast / rclpy. Results of both paths are checked equal first.

Part 1b (always, in process): scaling in the number of bodies. One MarkerArray of N one-joint
bodies (a tracker gone wild, or a crafted message) and one of 4N, through the fast CDR
reader, the rclpy-message decode and the ``/human/skeleton`` cloud decode of
``occupancy_mapper``; prints the time ratio 4N / N of each (about 4 when linear, 16 when
quadratic; ``--scale-bodies`` sets N, default 7500, so 4N is the 30k of issue 8).

Part 2 (``--node``): the real ``skeleton_ingest`` process, once with ``raw_markers: true`` and
once with ``false``, fed from a reliable publisher of pre-serialized bag messages at each rate
of ``--rates`` (msg/s, 0 = as fast as possible) for ``--seconds``; prints received and lost
(from the node's ``~/stats``, sequence-number gaps) per rate. Sustained = highest rate without
loss.

Run: ``python benchmarks/bench_ingest.py [--bag bags/short/trial_00] [--node]``.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import random
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _bag_messages(bag: Path) -> list[bytes]:
    from mcap.reader import make_reader
    out = []
    for path in sorted(bag.glob('*.mcap')):
        with open(path, 'rb') as fh:
            for schema, _, message in make_reader(fh).iter_messages():
                if schema.name == 'visualization_msgs/msg/MarkerArray':
                    out.append(bytes(message.data))
    return out


def _ingestor():
    from hacoll_ros.core.maps.scene import Scene
    from hacoll_ros.core.human.skeleton import get_profile, SkeletonIngestor
    return SkeletonIngestor.from_scene(Scene.load(), get_profile('azure_kinect'))


def bench_decoders(datas: list[bytes], repeat: int) -> None:
    """Part 1: in-process messages/s of the fast path and the references."""
    from rclpy.serialization import deserialize_message
    from rosbags.typesys import get_typestore, Stores
    from visualization_msgs.msg import MarkerArray

    from hacoll_ros.io.marker_cdr import bodies_from_marker_array_cdr
    from hacoll_ros.io.skeleton_decode import bodies_from_marker_array

    store = get_typestore(Stores.ROS2_JAZZY)
    typename = 'visualization_msgs/msg/MarkerArray'
    ing = _ingestor()
    profile = ing.profile

    def fast():
        for d in datas:
            ing.ingest(bodies_from_marker_array_cdr(d, profile))

    def via_rclpy():
        for d in datas:
            ing.ingest(bodies_from_marker_array(deserialize_message(d, MarkerArray), profile))

    def via_rosbags():
        for d in datas:
            ing.ingest(bodies_from_marker_array(store.deserialize_cdr(d, typename), profile))

    for d in datas:  # same result before timing
        a = bodies_from_marker_array_cdr(d, profile)
        b = bodies_from_marker_array(deserialize_message(d, MarkerArray), profile)
        assert [x.body_id for x in a] == [x.body_id for x in b]
        for x, y in zip(a, b):
            assert x.frame_id == y.frame_id and x.stamp_ns == y.stamp_ns
            np.testing.assert_array_equal(x.positions, y.positions)

    def decode_only():
        for d in datas:
            bodies_from_marker_array_cdr(d, profile)

    runs = {'fast (marker_cdr + ingest)': fast, 'rclpy deserialize + decode + ingest': via_rclpy,
            'rosbags deserialize + decode + ingest': via_rosbags,
            'fast decode only (no ingest)': decode_only}
    best = {k: float('inf') for k in runs}
    for _ in range(repeat):
        for k, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    n = len(datas)
    markers = sum(int.from_bytes(d[4:8], 'little') for d in datas)
    print(f'{n} messages, {markers / n:.1f} markers/message on average, best of {repeat}')
    for k, t in best.items():
        print(f'  {k:40s} {n / t:9.0f} msg/s   {1e6 * t / n:7.1f} us/msg')
    fast_t = best['fast (marker_cdr + ingest)']
    print(f'ratio fast / rclpy:   {best["rclpy deserialize + decode + ingest"] / fast_t:.1f}x')
    print(f'ratio fast / rosbags: {best["rosbags deserialize + decode + ingest"] / fast_t:.1f}x')


def bench_scaling(n: int, repeat: int) -> None:
    """Part 1b: time of N vs 4N one-joint bodies in one message for each decoder."""
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    from hacoll_ros.core.human.skeleton import get_profile
    from hacoll_ros.io.marker_cdr import bodies_from_marker_array_cdr
    from hacoll_ros.io.skeleton_decode import bodies_from_marker_array
    from hacoll_ros.ros.conversions import array_to_cloud, cloud_to_skeletons

    profile = get_profile('azure_kinect')

    def message(count: int) -> bytes:
        msg = MarkerArray()
        for b in range(count):
            m = Marker(id=b * 100 + b % 32, type=Marker.SPHERE)
            m.header.frame_id = 'depth_camera_link'
            m.pose.position.x = b * 1e-4
            msg.markers.append(m)
        return serialize_message(msg)

    def cloud(count: int):
        pts = np.zeros(count, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'),
                                     ('body', '<u4'), ('joint', '<u2')])
        pts['body'] = np.arange(count)
        pts['joint'] = np.arange(count) % 32
        return array_to_cloud(pts, 'world', 0)

    inputs = {}
    for count in (n, 4 * n):
        data = message(count)
        inputs[count] = (data, deserialize_message(data, MarkerArray), cloud(count))
    runs = {
        'fast CDR reader (marker_cdr)': lambda x: bodies_from_marker_array_cdr(x[0], profile),
        'rclpy message decode (skeleton_decode)':
            lambda x: bodies_from_marker_array(x[1], profile),
        'skeleton cloud decode (occupancy_mapper)': lambda x: cloud_to_skeletons(x[2]),
    }
    print(f'one message of N = {n} vs 4N = {4 * n} one-joint bodies, best of {repeat}')
    for name, fn in runs.items():
        best = {}
        for count, x in inputs.items():
            assert len(fn(x)) == count
            times = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                fn(x)
                times.append(time.perf_counter() - t0)
            best[count] = min(times)
        print(f'  {name:42s} N {1e3 * best[n]:8.1f} ms   4N {1e3 * best[4 * n]:8.1f} ms   '
              f'ratio 4N / N {best[4 * n] / best[n]:5.1f} (linear ~4, quadratic ~16)')


def _run_node_rates(datas: list[bytes], raw: bool, rates: list[float], seconds: float,
                    depth: int) -> list[tuple[float, int, int, float]]:
    import rclpy
    from std_msgs.msg import String
    from visualization_msgs.msg import MarkerArray

    from hacoll_ros.ros.qos import COMMAND_QOS, LATCHED_QOS

    name = 'bench_ingest_node'
    tmp = Path(tempfile.mkdtemp(prefix='bench_ingest_'))
    params = tmp / 'params.yaml'
    params.write_text(json.dumps({name: {'ros__parameters': {
        'marker_topic': '/bench/markers', 'pose_topic': '', 'output_topic': '/bench/skeleton',
        'raw_markers': raw, 'queue_depth': depth, 'stats_period': 0.05}}}))
    proc = subprocess.Popen([sys.executable, '-m', 'hacoll_ros.nodes.skeleton_ingest',
                             '--ros-args', '-r', f'__node:={name}', '--params-file',
                             str(params)], cwd=REPO, env=dict(os.environ),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    node = rclpy.create_node('bench_ingest_publisher')
    pub = node.create_publisher(MarkerArray, '/bench/markers', COMMAND_QOS)
    stats: dict = {}
    node.create_subscription(String, f'/{name}/stats',
                             lambda m: stats.update(json.loads(m.data)), LATCHED_QOS)
    sent = 0

    def spin(pred, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.02)
            if pred():
                return True
        return pred()

    def publish():
        nonlocal sent
        pub.publish(datas[sent % len(datas)])
        sent += 1

    results = []
    try:
        if not spin(lambda: bool(stats) and pub.get_subscription_count() > 0, 30.0):
            raise RuntimeError('skeleton_ingest did not come up')
        for _ in range(100):
            publish()
            if spin(lambda: stats['messages'] > stats['loss_untracked'], 0.2):
                break
        for rate in rates:
            spin(lambda: stats['messages'] + stats['lost'] == sent, 5.0)
            base, n0 = dict(stats), sent
            n = int(seconds * (rate or 3000.0))
            t0 = time.perf_counter()
            for k in range(n):
                publish()
                if rate:
                    delay = t0 + (k + 1) / rate - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
            t_pub = time.perf_counter() - t0
            for _ in range(100):  # slow sentinels expose trailing losses
                if spin(lambda: stats['messages'] + stats['lost'] - base['messages']
                        - base['lost'] == sent - n0, 0.3):
                    break
                publish()
            results.append((n / t_pub, stats['messages'] - base['messages'],
                            stats['lost'] - base['lost'], sent - n0))
    finally:
        node.destroy_node()
        proc.send_signal(2)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    return results


def bench_node(datas: list[bytes], rates: list[float], seconds: float, depth: int) -> None:
    """Part 2: the node process at several publish rates, raw and rclpy paths."""
    import rclpy
    os.environ['ROS_DOMAIN_ID'] = str(random.SystemRandom().randint(201, 232))  # private
    rclpy.init()
    try:
        for raw in (True, False):
            label = 'raw_markers: true (marker_cdr)' if raw else 'raw_markers: false (rclpy)'
            print(f'skeleton_ingest, {label}, queue_depth {depth}')
            sustained = 0.0
            for rate, received, lost, sent in _run_node_rates(datas, raw, rates, seconds,
                                                              depth):
                ok = received + lost == sent
                print(f'  offered {rate:7.0f} msg/s: received {received:6d}  lost {lost:6d}  '
                      f'of {sent:6d} sent{"" if ok else "  (UNACCOUNTED)"}')
                if lost == 0 and ok:
                    sustained = max(sustained, rate)
            print(f'  sustained without loss: >= {sustained:.0f} msg/s')
    finally:
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print messages/s and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--bag', type=Path, default=REPO / 'bags' / 'short' / 'trial_00')
    parser.add_argument('--repeat', type=int, default=5)
    parser.add_argument('--node', action='store_true', help='also measure the node process')
    parser.add_argument('--rates', type=float, nargs='+', default=[300, 1000, 2000, 0])
    parser.add_argument('--seconds', type=float, default=2.0)
    parser.add_argument('--queue-depth', type=int, default=100)
    parser.add_argument('--scale-bodies', type=int, default=7500,
                        help='N of the N vs 4N bodies scaling run (0 = skip it)')
    args = parser.parse_args(argv)
    datas = [d for d in _bag_messages(args.bag) if int.from_bytes(d[4:8], 'little') > 0]
    if not datas:
        print(f'no non-empty MarkerArray messages in {args.bag}', file=sys.stderr)
        return 1
    bench_decoders(datas, args.repeat)
    if args.scale_bodies > 0:
        bench_scaling(args.scale_bodies, min(args.repeat, 3))
    if args.node:
        bench_node(datas, args.rates, args.seconds, args.queue_depth)
    return 0


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    raise SystemExit(main())
