"""The raw CDR MarkerArray reader against rclpy's (and rosbags') deserialization.

References: rclpy's ``serialize_message``/``deserialize_message`` (Fast CDR typesupport) and
:func:`bodies_from_marker_array` on the deserialized message; rosbags' own CDR serializer for
big-endian bytes; the bundled bag read with the ``mcap`` library.
"""

from pathlib import Path

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from mcap.reader import make_reader
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import get_typestore, Stores
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray, UVCoordinate

from hacoll_ros.core.errors import HacollError
from hacoll_ros.core.human.skeleton import get_profile
from hacoll_ros.io.marker_cdr import (bodies_from_marker_array_cdr, MarkerCdrError,
                                      parse_marker_array_cdr)
from hacoll_ros.io.skeleton_decode import bodies_from_marker_array, InvalidStampError

REPO = Path(__file__).resolve().parents[2]
AZURE = get_profile('azure_kinect')
OPENNI = get_profile('openni')
TYPE = 'visualization_msgs/msg/MarkerArray'
FRAMES = ['depth_camera_link', 'world', 'cämera/ß', '']


def random_marker(rng, body_id, joint, frame, stamp, fancy):
    """One marker; ``fancy`` fills the fields the reader skips."""
    m = Marker()
    m.header.frame_id = frame
    m.header.stamp = stamp
    m.id = int(body_id * 100 + joint)
    m.type = int(rng.choice([Marker.SPHERE, Marker.CUBE, Marker.ARROW, Marker.LINE_STRIP,
                             Marker.TEXT_VIEW_FACING, Marker.MESH_RESOURCE]))
    m.action = int(rng.choice([Marker.ADD, Marker.ADD, Marker.ADD, Marker.DELETE,
                               Marker.DELETEALL]))
    m.pose.position.x, m.pose.position.y, m.pose.position.z = rng.normal(size=3).tolist()
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 0.05
    m.color.r, m.color.a = 0.5, 1.0
    m.lifetime.nanosec = 250_000_000
    if fancy:
        k = int(rng.integers(0, 4))
        m.ns = 'ns' * int(rng.integers(0, 5))
        m.frame_locked = bool(rng.integers(0, 2))
        m.points = [Point(x=float(v)) for v in rng.normal(size=k)]
        m.colors = [ColorRGBA(r=float(v)) for v in rng.random(int(rng.integers(0, 3)))]
        m.texture_resource = 'embedded://tex' if rng.random() < 0.5 else ''
        m.texture.header.frame_id = 'tex_frame' * int(rng.integers(0, 2))
        m.texture.format = 'png' if rng.random() < 0.5 else ''
        m.texture.data = rng.integers(0, 256, size=int(rng.integers(0, 7))).tolist()
        m.uv_coordinates = [UVCoordinate(u=float(u), v=0.5)
                            for u in rng.random(int(rng.integers(0, 3)))]
        m.text = 'hello' * int(rng.integers(0, 3))
        m.mesh_resource = 'package://x/y.stl' if rng.random() < 0.3 else ''
        m.mesh_file.filename = 'y.dae' * int(rng.integers(0, 2))
        m.mesh_file.data = rng.integers(0, 256, size=int(rng.integers(0, 9))).tolist()
        m.mesh_use_embedded_materials = bool(rng.integers(0, 2))
    return m


def random_array(rng):
    """Several bodies, DELETE markers, other types, ids beyond the profile, duplicates."""
    msg = MarkerArray()
    n_bodies = int(rng.integers(0, 4))
    fancy_msg = rng.random() < 0.6
    for body_id in rng.choice(np.arange(0, 10), size=n_bodies, replace=False).tolist():
        frame = FRAMES[int(rng.integers(0, len(FRAMES)))]
        stamp = Time(sec=int(rng.integers(0, 2**31)), nanosec=int(rng.integers(0, 10**9)))
        joints = rng.permutation(40)[:int(rng.integers(1, 40))]
        for j in joints.tolist():
            if rng.random() < 0.05:
                frame = FRAMES[int(rng.integers(0, len(FRAMES)))]
            fancy = fancy_msg and rng.random() < 0.5
            msg.markers.append(random_marker(rng, body_id, j, frame, stamp, fancy))
            if rng.random() < 0.05:  # a duplicate of this joint
                msg.markers.append(random_marker(rng, body_id, j, frame, stamp, fancy))
    if rng.random() < 0.1:
        msg.markers.append(random_marker(rng, -1, 5, 'world', Time(), False))
    return msg


def assert_same_bodies(got, want):
    assert [b.body_id for b in got] == [b.body_id for b in want]
    for g, w in zip(got, want):
        assert g.frame_id == w.frame_id
        assert g.stamp_ns == w.stamp_ns
        np.testing.assert_array_equal(g.provided, w.provided)
        np.testing.assert_array_equal(g.positions, w.positions)  # bit-exact, NaN = NaN


def assert_fields_equal_message(f, msg):
    ref = msg.markers
    assert len(f) == len(ref)
    assert f.ids.tolist() == [m.id for m in ref]
    assert f.types.tolist() == [m.type for m in ref]
    assert f.actions.tolist() == [m.action for m in ref]
    assert f.frame_ids == [m.header.frame_id for m in ref]
    assert f.stamps_ns == [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in ref]
    want = [[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in ref]
    np.testing.assert_array_equal(f.positions, np.array(want).reshape(-1, 3))


@pytest.mark.parametrize('vectorized', [True, False], ids=['vectorized', 'walk'])
def test_fields_equal_rclpy_message_on_generated_arrays(vectorized):
    rng = np.random.default_rng(11)
    for _ in range(150):
        data = serialize_message(random_array(rng))
        assert_fields_equal_message(parse_marker_array_cdr(data, vectorized),
                                    deserialize_message(data, MarkerArray))


def test_uniform_runs_around_odd_markers():
    """Runs of tracker-like markers broken by markers with other frames or filled tails."""
    rng = np.random.default_rng(16)
    for _ in range(100):
        msg = MarkerArray()
        n = int(rng.integers(1, 70))
        for k in range(n):
            odd = rng.random() < 0.08
            frame = ('depth_camera_link' if rng.random() < 0.97
                     else FRAMES[int(rng.integers(0, len(FRAMES)))])
            msg.markers.append(random_marker(rng, k // 32, k % 32, frame,
                                             Time(sec=int(rng.integers(0, 9)), nanosec=k), odd))
            msg.markers[-1].action = Marker.ADD
        data = serialize_message(msg)
        assert_fields_equal_message(parse_marker_array_cdr(data), msg)
        assert_same_bodies(bodies_from_marker_array_cdr(data, AZURE),
                           bodies_from_marker_array(msg, AZURE))


@pytest.mark.parametrize('profile', [AZURE, OPENNI], ids=['azure', 'openni'])
def test_bodies_equal_rclpy_path_on_generated_arrays(profile):
    rng = np.random.default_rng(12)
    fast_stats, ref_stats = {}, {}
    for _ in range(150):
        data = serialize_message(random_array(rng))
        assert_same_bodies(bodies_from_marker_array_cdr(data, profile, fast_stats),
                           bodies_from_marker_array(deserialize_message(data, MarkerArray),
                                                    profile, ref_stats))
    assert fast_stats == ref_stats
    for key in ('ignored_markers', 'duplicate_markers', 'duplicate_bodies',
                'joint_index_out_of_range'):
        assert fast_stats[key] > 0, key


@pytest.mark.parametrize('vectorized', [True, False], ids=['vectorized', 'walk'])
def test_invalid_stamps_refused_like_the_rclpy_path(vectorized):
    """nanosec >= 1e9 in any marker (inside a uniform run or a walked one): same refusal."""
    rng = np.random.default_rng(17)
    refused = 0
    for _ in range(60):
        msg = MarkerArray()
        n = int(rng.integers(1, 40))
        for k in range(n):
            msg.markers.append(random_marker(rng, k // 8, k % 8, 'depth_camera_link',
                                             Time(sec=1, nanosec=k), rng.random() < 0.1))
        if rng.random() < 0.5:
            k = int(rng.integers(0, n))
            msg.markers[k].header.stamp.nanosec = int(rng.integers(10**9, 2**32))
        data = serialize_message(msg)
        fast, ref = {}, {}
        fields = parse_marker_array_cdr(data, vectorized)
        try:
            want = bodies_from_marker_array(msg, AZURE, ref)
        except InvalidStampError as exc:
            refused += 1
            assert fields.bad_stamp is not None and f'marker {fields.bad_stamp[0]}' in str(exc)
            with pytest.raises(InvalidStampError, match=str(exc).split(':')[0]):
                bodies_from_marker_array_cdr(data, AZURE, fast)
            assert fast == ref == {'invalid_stamp': 1}
            continue
        assert fields.bad_stamp is None
        assert_same_bodies(bodies_from_marker_array_cdr(data, AZURE, fast), want)
        assert fast == ref
    assert 10 < refused < 50


def test_many_one_joint_bodies_same_counts_both_paths():
    """30k one-joint bodies and a duplicated body in one message (the mapper-blocking case)."""
    n = 30_000
    msg = MarkerArray()
    for b in range(n):
        m = Marker(id=b * 100 + b % 32, type=Marker.SPHERE)
        m.header.frame_id = 'depth_camera_link'
        m.pose.position.x = b * 1e-3
        msg.markers.append(m)
    msg.markers.append(Marker(id=77 * 100 + 77 % 32))        # body 77 twice: dropped
    data = serialize_message(msg)
    fast, ref = {}, {}
    got = bodies_from_marker_array_cdr(data, AZURE, fast)
    assert_same_bodies(got, bodies_from_marker_array(msg, AZURE, ref))
    assert fast == ref == {'duplicate_markers': 1, 'duplicate_bodies': 1}
    assert [b.body_id for b in got] == [b for b in range(n) if b != 77]
    assert all(b.provided.sum() == 1 and b.provided[b.body_id % 32] for b in got)


def test_empty_array():
    data = serialize_message(MarkerArray())
    assert len(parse_marker_array_cdr(data)) == 0
    assert bodies_from_marker_array_cdr(data, AZURE) == []


def test_big_endian_bytes_from_rosbags_serializer():
    store = get_typestore(Stores.ROS2_JAZZY)
    rng = np.random.default_rng(13)
    for _ in range(40):
        msg = random_array(rng)
        little = serialize_message(msg)
        big = bytes(store.serialize_cdr(store.deserialize_cdr(little, TYPE), TYPE,
                                        little_endian=False))
        assert big[:2] == b'\x00\x00'
        assert_same_bodies(bodies_from_marker_array_cdr(big, AZURE),
                           bodies_from_marker_array(msg, AZURE))


def test_real_bag_messages_read_with_mcap():
    path = REPO / 'bags' / 'short' / 'trial_00' / 'trial_00_0.mcap'
    n = bodies = 0
    with open(path, 'rb') as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            assert schema.name == TYPE and channel.message_encoding == 'cdr'
            got = bodies_from_marker_array_cdr(message.data, AZURE)
            assert_same_bodies(got, bodies_from_marker_array(
                deserialize_message(message.data, MarkerArray), AZURE))
            n += 1
            bodies += len(got)
    assert n > 100 and bodies > 100


def _fancy_pair():
    rng = np.random.default_rng(14)
    msg = MarkerArray()
    for j in range(2):
        msg.markers.append(random_marker(rng, 1, j, 'depth_camera_link', Time(sec=3), True))
    msg.markers[0].points = [Point(x=1.0), Point(y=2.0)]
    msg.markers[1].text = 'some text'
    return serialize_message(msg)


def _tracker_like(n):
    msg = MarkerArray()
    for j in range(n):
        m = Marker(id=100 + j, type=Marker.SPHERE)
        m.header.frame_id = 'depth_camera_link'
        m.pose.position.x = float(j)
        msg.markers.append(m)
    return serialize_message(msg)


@pytest.mark.parametrize('vectorized', [True, False], ids=['vectorized', 'walk'])
def test_every_truncation_raises_a_clear_error(vectorized):
    for data in (_fancy_pair(), _tracker_like(6)):
        for n in range(len(data) - 1):
            with pytest.raises(MarkerCdrError, match='malformed MarkerArray CDR'):
                parse_marker_array_cdr(data[:n], vectorized)
        assert len(parse_marker_array_cdr(data, vectorized)) in (2, 6)


def _patch_u32(data, offset, value):
    return data[:offset] + int(value).to_bytes(4, 'little') + data[offset + 4:]


def test_impossible_counts_and_bad_headers_raise():
    data = _fancy_pair()
    cases = {
        'bad encapsulation': b'\x00\x03' + data[2:],
        'huge marker count': _patch_u32(data, 4, 2**32 - 1),
        'huge frame_id length': _patch_u32(data, 16, 2**31),
        'not utf-8': serialize_message(MarkerArray(markers=[Marker()]))[:16]
        + b'\x02\x00\x00\x00\xff\x00' + serialize_message(MarkerArray(markers=[Marker()]))[22:],
    }
    for what, buf in cases.items():
        with pytest.raises(MarkerCdrError):
            parse_marker_array_cdr(buf)
    assert issubclass(MarkerCdrError, HacollError)
    # A count in the skipped tail that runs past the end: Marker.points. frame_id of 17
    # characters, ns empty: points count at byte 168 (see the layout in marker_cdr).
    m = Marker(points=[Point(), Point()])
    m.header.frame_id = 'depth_camera_link'
    good = serialize_message(MarkerArray(markers=[m]))
    assert int.from_bytes(good[168:172], 'little') == 2
    assert len(parse_marker_array_cdr(good)) == 1
    with pytest.raises(MarkerCdrError, match='points'):
        parse_marker_array_cdr(_patch_u32(good, 168, 10**8))


@pytest.mark.parametrize('make', [_fancy_pair, lambda: _tracker_like(8)],
                         ids=['fancy', 'tracker'])
def test_random_corruption_never_escapes_as_another_error(make):
    rng = np.random.default_rng(15)
    data = bytearray(make())
    for _ in range(2000):
        buf = bytearray(data)
        for i in rng.integers(4, len(buf), size=int(rng.integers(1, 4))):
            buf[i] = int(rng.integers(0, 256))
        try:
            fields = parse_marker_array_cdr(buf)
        except MarkerCdrError:
            continue
        assert len(fields) <= len(buf) // 186


@pytest.mark.parametrize('raw', [True, False], ids=['raw', 'deserialized'])
def test_build_map_summary_carries_the_decode_counters(raw):
    """build-map's decode_stats (printed in its summary) get the same counters either way."""
    from hacoll_ros.commands.build_map import accumulate
    from hacoll_ros.core.human.body_model import BodyModel
    from hacoll_ros.core.human.occupancy import OccupancyMap
    from hacoll_ros.core.maps.scene import Scene
    from hacoll_ros.core.human.skeleton import neutral_skeleton, SkeletonIngestor
    from hacoll_ros.io.bags import RawBagMessage

    s = neutral_skeleton()
    msg = MarkerArray()
    for body_id in (1, 2):
        for j, p in enumerate(s):
            m = Marker(id=body_id * 100 + j)
            m.header.frame_id = 'depth_camera_link'
            m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in p)
            msg.markers.append(m)
    msg.markers.append(Marker(id=2 * 100 + 3))                 # body 2 twice: dropped
    msg.markers.append(Marker(id=1 * 100 + 50))                # no joint 50
    bad = deserialize_message(serialize_message(msg), MarkerArray)
    bad.markers[0].header.stamp.nanosec = 1_000_000_000
    items = [msg, bad]
    if raw:
        items = [RawBagMessage('/body_tracking_data', TYPE, 0, serialize_message(m))
                 for m in items]
    scene = Scene.load()
    summary = accumulate(items, OccupancyMap(scene.grid),
                         SkeletonIngestor.from_scene(scene, AZURE), BodyModel.load())
    assert summary.decode_stats == {'duplicate_markers': 1, 'duplicate_bodies': 1,
                                    'joint_index_out_of_range': 1, 'invalid_stamp': 1}
    assert summary.undecodable_messages == 1 and summary.raw_fallbacks == 0
    assert any('duplicate bodies: 1' in line for line in summary.lines())
