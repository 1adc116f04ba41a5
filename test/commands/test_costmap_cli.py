"""`hacoll build-map`, `hacoll costmap` and `hacoll plot-map` on a real rosbag2 MCAP bag."""

import subprocess
import sys

import numpy as np
import pytest
from geometry_msgs.msg import Pose, PoseArray
from rclpy.serialization import serialize_message
from visualization_msgs.msg import MarkerArray

from hacoll_ros.cli import main as hacoll
from hacoll_ros.commands.build_map import (accumulate, bag_messages, BuildMapSummary,
                                           jazzy_marker_array_hash)
from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.maps.cost_layers import CostLayerOptions, build_cost_layers
from hacoll_ros.core.human.occupancy import OccupancyMap
from hacoll_ros.core.maps.scene import default_config_dir, Scene
from hacoll_ros.core.human.skeleton import (JOINT_INDEX, SkeletonIngestor, apply_transform,
                                            get_profile, neutral_skeleton, transform_from_xyz_rpy)
from hacoll_ros.io.bags import BagMessage, BagWriter, RawBagMessage, read_messages
from hacoll_ros.io.maps import load_cost_layers, load_map
from hacoll_ros.sim.human_demos import trial_bags
from support.markers import marker_array

TOPIC = '/body_tracking_data'
N_GOOD = 30


def world_frames(scene):
    """Skeletons of the person standing across the table, in the workspace frame."""
    human = scene.raw['human']
    rng = np.random.default_rng(4)
    out = []
    for k in range(N_GOOD):
        pelvis = [human['stand_xy'][0] + 0.05 * np.sin(k / 5), human['stand_xy'][1],
                  human['floor_z'] + 0.95]
        s = neutral_skeleton(pelvis, human['facing_yaw'])
        out.append(s + rng.normal(0, 0.005, s.shape))
    return out


def camera_transform(scene):
    cam = scene.raw['camera']
    return transform_from_xyz_rpy(cam['xyz'], cam['rpy']), cam['frame']


def bad_messages(scene, cam_frame, T_inv):
    """(kind, message) pairs that build-map must reject and count."""
    s = apply_transform(T_inv, world_frames(scene)[0])
    nan = s.copy()       # inf rejects the body (a NaN joint would only drop that joint)
    nan[JOINT_INDEX['elbow_left'], 0] = np.inf
    long = s.copy()
    long[JOINT_INDEX['knee_left']] += [0, 0, 2.0]
    return [('wrong_frame', marker_array({0: s}, 'some_other_frame', 1)),
            ('non_finite', marker_array({0: nan}, cam_frame, 2)),
            ('missing_joints', marker_array({0: s[:20]}, cam_frame, 3)),
            ('bone_length', marker_array({0: long}, cam_frame, 4)),
            ('empty', MarkerArray())]


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    scene = Scene.load()
    T, cam_frame = camera_transform(scene)
    T_inv = np.linalg.inv(T)
    path = tmp_path_factory.mktemp('bags') / 'demo_bag'
    with BagWriter(path) as w:
        w.add_topic(TOPIC, 'visualization_msgs/msg/MarkerArray')
        w.add_topic('/chatter_poses', 'geometry_msgs/msg/PoseArray')
        t = 1_000_000_000
        bad = bad_messages(scene, cam_frame, T_inv)
        for k, world in enumerate(world_frames(scene)):
            t += 33_000_000
            msg = marker_array({1: apply_transform(T_inv, world)}, cam_frame, t)
            w.write(TOPIC, t, serialize_message(msg))
            if k < len(bad):
                t += 1_000_000
                w.write(TOPIC, t, serialize_message(bad[k][1]))
        pa = PoseArray()
        pa.poses = [Pose()]
        w.write('/chatter_poses', t + 1, serialize_message(pa))
    return path


def expected_counts(scene, mode='points'):
    om = OccupancyMap(scene.grid)
    om.add_skeletons(np.stack(world_frames(scene)), BodyModel.load(), mode)
    return om


def test_accumulate_logic_without_a_bag():
    scene = Scene.load()
    T, cam_frame = camera_transform(scene)
    T_inv = np.linalg.inv(T)
    msgs = [marker_array({0: apply_transform(T_inv, w), 5: w}, cam_frame, 10)
            for w in world_frames(scene)[:4]]
    # body 5 is published in the camera frame but holds world coordinates: still accepted
    msgs += [m for _, m in bad_messages(scene, cam_frame, T_inv)]
    om = OccupancyMap(scene.grid)
    ing = SkeletonIngestor.from_scene(scene, get_profile('azure_kinect'))
    summary = accumulate(msgs, om, ing, BodyModel.load())
    assert isinstance(summary, BuildMapSummary)
    assert summary.messages == 9 and summary.skeletons_used == 8
    assert summary.empty_messages == 1
    for reason in ('wrong_frame', 'non_finite', 'missing_joints', 'bone_length'):
        assert summary.rejected[reason] == 1, reason
    assert om.frames == 8 and summary.points_added == om.total
    assert any('rejected: 4' in line for line in summary.lines())


def test_build_map_cli_end_to_end(bag, tmp_path, capsys):
    scene = Scene.load()
    out = tmp_path / 'MAP.npz'
    rc = hacoll(['build-map', str(bag), '-o', str(out), '--no-progress'])
    assert rc == 0
    text = capsys.readouterr().out
    assert f'skeleton frames used: {N_GOOD}' in text
    # every MarkerArray / PoseArray topic is read by default: the stray PoseArray on
    # /chatter_poses has no camera frame and is rejected as a wrong frame too
    assert 'messages read: 36' in text
    assert 'frames rejected: 5' in text and 'wrong_frame 2' in text
    assert 'messages without bodies: 1' in text
    om = load_map(out)
    ref = expected_counts(scene)
    assert om.frames == N_GOOD
    assert np.array_equal(om.counts, ref.counts)
    assert om.dropped == ref.dropped > 0          # the legs reach below the grid
    assert f'points dropped outside the grid: {ref.dropped}' in text

    cost = tmp_path / 'COST.npz'
    assert hacoll(['costmap', str(out), '--mode', 'occ', '-o', str(cost)]) == 0
    layers = load_cost_layers(cost)
    want = build_cost_layers(ref.counts, scene.grid, scene.obstacles,
                             CostLayerOptions(mode='occ'))
    assert layers.mode == 'occ'
    np.testing.assert_allclose(layers.cost, want.cost)
    assert layers.obstacle.sum() > 0 and layers.occ.max() == 1.0

    # --layers: the preset as a list gives the same numbers as --mode; a custom list and a
    # YAML file (the bundled config/cost_layers.yaml, with a keep-out box) are combined in order
    cost2 = tmp_path / 'COST2.npz'
    assert hacoll(['costmap', str(out), '--layers', 'occupancy,obstacles', '-o', str(cost2)]) == 0
    assert np.array_equal(load_cost_layers(cost2).cost, layers.cost)
    assert load_cost_layers(cost2).mode == 'occ'
    assert hacoll(['costmap', str(out), '--layers', str(default_config_dir() / 'cost_layers.yaml'),
                   '-o', str(cost2)]) == 0
    kept = load_cost_layers(cost2)
    occ_sdf = build_cost_layers(ref.counts, scene.grid, scene.obstacles).cost
    tray = (np.abs(scene.grid.centers() - [0.55, -0.25, 0.10]) <= 0.1).all(-1)
    assert kept.mode == 'custom' and kept.layers == 'penetration,obstacles,keepout:max'
    np.testing.assert_array_equal(kept.cost[tray], np.maximum(occ_sdf[tray], 2.0))
    np.testing.assert_array_equal(kept.cost[~tray], occ_sdf[~tray])
    assert 'layers penetration,obstacles,keepout:max (mode custom)' in capsys.readouterr().out
    for argv, words in ((['--layers', 'penetration,nosuch'], "unknown cost layer 'nosuch'"),
                        (['--layers', 'occ', '--mode', 'occ'], 'not both')):
        assert hacoll(['costmap', str(out), *argv, '-o', str(cost2)]) == 1
        assert words in capsys.readouterr().err

    figs = tmp_path / 'figs'
    assert hacoll(['plot-map', str(out), '-o', str(figs), '--slices', '3']) == 0
    for stem in ('occH', 'sdfH', 'pencost'):
        png = figs / f'{stem}.png'
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_build_map_voxels_once_and_topic_filter(bag, tmp_path, capsys):
    out = tmp_path / 'MAP.npz'
    assert hacoll(['build-map', str(bag), '-o', str(out), '--no-progress', '--mode',
                   'voxels_once', '--topic', 'body_tracking_data']) == 0
    text = capsys.readouterr().out
    assert 'messages read: 35' in text and 'wrong_frame 1' in text
    om = load_map(out)
    assert om.max_count <= N_GOOD
    assert np.array_equal(om.counts, expected_counts(Scene.load(), 'voxels_once').counts)
    out2 = tmp_path / 'EMPTY.npz'
    # a --topic the bag does not hold is an error, not an empty MAP.npz (issue 8)
    assert hacoll(['build-map', str(bag), '-o', str(out2), '--no-progress', '--topic',
                   '/nothing']) == 1
    assert not out2.exists()


def test_progress_bar_goes_to_stderr_and_errors_exit_1(bag, tmp_path):
    out = tmp_path / 'MAP.npz'
    proc = subprocess.run([sys.executable, '-m', 'hacoll_ros.cli', 'build-map', str(bag),
                           '-o', str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert 'build-map' in proc.stderr and '100%' in proc.stderr
    assert 'skeleton frames used' in proc.stdout and '100%' not in proc.stdout
    bad = subprocess.run([sys.executable, '-m', 'hacoll_ros.cli', 'build-map',
                          str(tmp_path / 'no_such_bag'), '-o', str(out), '--no-progress'],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and 'error' in bad.stderr
    bad = subprocess.run([sys.executable, '-m', 'hacoll_ros.cli', 'costmap',
                          str(tmp_path / 'missing.npz'), '-o', str(tmp_path / 'c.npz')],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and 'does not exist' in bad.stderr


def test_build_map_bad_profile_is_a_user_error(bag, tmp_path, capsys):
    rc = hacoll(['build-map', str(bag), '-o', str(tmp_path / 'm.npz'), '--profile', 'nope'])
    assert rc == 1
    assert 'unknown skeleton profile' in capsys.readouterr().err


def test_build_map_bare_mcap_and_several_bags(bag, tmp_path):
    mcap = sorted(bag.glob('*.mcap'))[0]
    out = tmp_path / 'MAP.npz'
    assert hacoll(['build-map', str(mcap), str(bag), '-o', str(out), '--no-progress',
                   '--topic', TOPIC]) == 0
    om = load_map(out)
    assert om.frames == 2 * N_GOOD
    assert np.array_equal(om.counts, 2 * expected_counts(Scene.load()).counts)


def _accumulate_bag(paths, raw, topics=None):
    scene = Scene.load()
    om = OccupancyMap(scene.grid)
    ing = SkeletonIngestor.from_scene(scene, get_profile('azure_kinect'))
    items = list(bag_messages([str(p) for p in paths], topics, raw=raw))
    return om, accumulate(items, om, ing, BodyModel.load()), items


def test_build_map_raw_path_equals_deserialized_path(bag, tmp_path, capsys):
    om_raw, s_raw, items = _accumulate_bag([bag], raw=True)
    # the MarkerArray topic really went through the fast reader, the PoseArray did not
    assert {type(i) for i in items if i.topic == TOPIC} == {RawBagMessage}
    assert {type(i) for i in items if i.topic == '/chatter_poses'} == {BagMessage}
    assert s_raw.raw_messages == len(items) - 1 and s_raw.raw_fallbacks == 0
    # reference: accumulate on the messages the independent deserializing reader gives
    scene = Scene.load()
    om_ref = OccupancyMap(scene.grid)
    s_ref = accumulate(read_messages(bag), om_ref,
                       SkeletonIngestor.from_scene(scene, get_profile('azure_kinect')),
                       BodyModel.load())
    assert s_ref.raw_messages == 0
    assert np.array_equal(om_raw.counts, om_ref.counts) and om_raw.frames == om_ref.frames
    assert s_raw.lines() == s_ref.lines()
    # and the CLI both ways writes the same MAP
    out_raw, out_des = tmp_path / 'raw.npz', tmp_path / 'des.npz'
    assert hacoll(['build-map', str(bag), '-o', str(out_raw), '--no-progress']) == 0
    text_raw = capsys.readouterr().out
    assert hacoll(['build-map', str(bag), '-o', str(out_des), '--no-progress',
                   '--deserialize']) == 0
    assert capsys.readouterr().out.replace('des.npz', 'raw.npz') == text_raw
    a, b = load_map(out_raw), load_map(out_des)
    assert np.array_equal(a.counts, b.counts) and (a.frames, a.dropped) == (b.frames, b.dropped)


def test_build_map_bundled_short_bags_same_map_both_ways():
    paths = trial_bags('short', trials=range(3))
    om_raw, s_raw, _ = _accumulate_bag(paths, raw=True)
    om_des, s_des, _ = _accumulate_bag(paths, raw=False)
    assert s_raw.raw_messages == s_raw.messages > 0 and s_des.raw_messages == 0
    assert s_raw.skeletons_used > 0 and om_raw.total > 0
    assert np.array_equal(om_raw.counts, om_des.counts)
    assert s_raw.lines() == s_des.lines()
    assert (om_raw.frames, om_raw.dropped) == (om_des.frames, om_des.dropped)


def test_raw_path_fallbacks_and_other_type_hash(tmp_path):
    """Bytes the fast reader refuses are counted; another recorded definition is deserialized."""
    scene = Scene.load()
    T, cam_frame = camera_transform(scene)
    T_inv = np.linalg.inv(T)
    worlds = world_frames(scene)[:3]
    # header stamps 33 ms apart (a tracker's rate: the joint speed check sees a person)
    good = [serialize_message(marker_array({1: apply_transform(T_inv, w)}, cam_frame,
                                           (k + 1) * 33_000_000))
            for k, w in enumerate(worlds)]
    path = tmp_path / 'odd_bag'
    with BagWriter(path) as w:
        w.add_topic(TOPIC, 'visualization_msgs/msg/MarkerArray')
        w.add_topic('/other_hash', 'visualization_msgs/msg/MarkerArray',
                    type_hash='RIHS01_' + '0' * 64)
        for k, data in enumerate(good):
            w.write(TOPIC, 10 * k + 1, data)
            w.write('/other_hash', 10 * k + 2, data)
        w.write(TOPIC, 100, good[0][:len(good[0]) // 2])          # truncated
        w.write(TOPIC, 101, b'\x00\x07\x00\x00' + good[0][4:])   # unknown encapsulation
    om, summary, items = _accumulate_bag([path], raw=True)
    assert {type(i) for i in items if i.topic == TOPIC} == {RawBagMessage}
    assert {type(i) for i in items if i.topic == '/other_hash'} == {BagMessage}
    assert summary.raw_messages == 3 and summary.raw_fallbacks == 2
    assert summary.undecodable_messages == 2       # rosbags cannot read them either
    assert summary.skeletons_used == 6
    assert any('fast reader refused' in line and line.endswith(': 2')
               for line in summary.lines())
    om_des, s_des, _ = _accumulate_bag([path], raw=False)
    assert np.array_equal(om.counts, om_des.counts) and om.frames == 6
    assert s_des.undecodable_messages == 0 and s_des.skeletons_used == 6  # reader skipped them


def test_jazzy_marker_array_hash_is_the_recorded_one(bag):
    from hacoll_ros.io.bags import bag_info
    assert bag_info(bag).topic_info[TOPIC].type_hash == jazzy_marker_array_hash()
