"""`hacoll build-map`: one scene contract, several cameras, refusals, flags."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import yaml
from rclpy.serialization import serialize_message
from scipy.spatial.transform import Rotation
from std_msgs.msg import String

from hacoll_ros.cli import build_parser, main as hacoll
from hacoll_ros.commands.build_map import INGESTOR_CHECKS
from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.human.occupancy import OccupancyMap
from hacoll_ros.core.maps.scene import default_scene_path, Scene
from hacoll_ros.core.human.skeleton import (apply_transform, neutral_skeleton,
                                            SkeletonCheckOptions, transform_from_xyz_rpy)
from hacoll_ros.io.bags import BagWriter
from hacoll_ros.io.maps import load_map, load_map_meta
from hacoll_ros.nodes.skeleton_ingest import STATIC_PARAMS
from hacoll_ros.sim.human_demos import trial_bags
from support.markers import marker_array

TOPIC = '/body_tracking_data'
MARKERS = 'visualization_msgs/msg/MarkerArray'
CAM_A = ('kinect_a', [1.2, -0.3, 0.9], [-2.2, 0.0, 0.8])
CAM_B = ('kinect_b', [-0.6, 1.6, 1.1], [-2.0, 0.0, -1.2])


def scene_doc(**changes):
    doc = yaml.safe_load(default_scene_path().read_text())
    doc['scene'].update(changes)
    return doc


def write_yaml(path: Path, doc) -> Path:
    path.write_text(yaml.safe_dump(doc))
    return path


def two_camera_scene(tmp_path):
    doc = scene_doc()
    del doc['scene']['camera']
    doc['scene']['cameras'] = [{'frame_id': f, 'xyz': xyz, 'rpy': rpy}
                               for f, xyz, rpy in (CAM_A, CAM_B)]
    return write_yaml(tmp_path / 'two_cameras.yaml', doc)


def people(n, scene):
    h = scene.human
    rng = np.random.default_rng(3)
    return [neutral_skeleton([h.stand_xy[0] + 0.1 * np.sin(k / 3), h.stand_xy[1],
                              h.floor_z + 0.95], h.facing_yaw) + rng.normal(0, 0.004, (32, 3))
            for k in range(n)]


def write_bag(path, frames):
    """``frames``: list of (frame_id, (32, 3) positions in that frame)."""
    with BagWriter(path) as w:
        w.add_topic(TOPIC, MARKERS)
        for k, (frame, pos) in enumerate(frames):
            t = 1_000_000_000 + k * 33_000_000
            w.write(TOPIC, t, serialize_message(marker_array({1: pos}, frame, t)))
    return path


def in_camera(world, cam):
    return apply_transform(np.linalg.inv(transform_from_xyz_rpy(cam[1], cam[2])), world)


def expected(scene, worlds):
    om = OccupancyMap(scene.grid)
    om.add_skeletons(np.stack(worlds), BodyModel.load(), 'points')
    return om.counts


def build(capsys, *args):
    rc = hacoll(['build-map', *map(str, args), '--no-progress'])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_quat_scene_gives_the_same_map_as_the_rpy_scene(tmp_path, capsys):
    doc = scene_doc()
    cam = doc['scene']['camera']
    cam['quat'] = Rotation.from_euler('xyz', cam.pop('rpy')).as_quat().tolist()
    quat_scene = write_yaml(tmp_path / 'quat.yaml', doc)
    bag = trial_bags('short', trials=[1])[0]
    rc, out, _ = build(capsys, bag, '-o', tmp_path / 'rpy.npz')
    assert rc == 0
    rc, out_q, _ = build(capsys, bag, '--scene', quat_scene, '-o', tmp_path / 'quat.npz')
    assert rc == 0, out_q
    rpy_map, quat_map = load_map(tmp_path / 'rpy.npz'), load_map(tmp_path / 'quat.npz')
    assert rpy_map.counts.sum() > 0 and rpy_map.frames > 100
    assert quat_map.frames == rpy_map.frames
    assert np.array_equal(quat_map.counts, rpy_map.counts)


def test_unknown_scene_key_is_an_error_naming_file_and_key(tmp_path, capsys):
    doc = scene_doc()
    doc['scene']['camera']['quaternion'] = [0, 0, 0, 1]
    path = write_yaml(tmp_path / 'typo.yaml', doc)
    out = tmp_path / 'MAP.npz'
    rc, _, err = build(capsys, trial_bags('short', trials=[0])[0], '--scene', path, '-o', out)
    assert rc == 1
    assert str(path) in err and "'scene.camera.quaternion'" in err
    assert not out.exists()


def test_two_cameras_go_into_one_map_and_a_third_frame_is_named(tmp_path, capsys):
    scene_path = two_camera_scene(tmp_path)
    scene = Scene.load(scene_path)
    worlds = people(40, scene)
    frames = [(CAM_A[0] if k % 2 else CAM_B[0], in_camera(w, CAM_A if k % 2 else CAM_B))
              for k, w in enumerate(worlds)]
    frames += [('kinect_c', in_camera(w, CAM_A)) for w in worlds[:3]]
    bag = write_bag(tmp_path / 'two_cams', frames)
    out = tmp_path / 'MAP.npz'
    rc, text, err = build(capsys, bag, '--scene', scene_path, '-o', out)
    assert rc == 0, err
    assert 'skeleton frames used: 40' in text and 'wrong_frame 3' in text
    assert "'kinect_c' 3" in text and "'kinect_a', 'kinect_b', 'world'" in text
    m = load_map(out)
    assert np.array_equal(m.counts, expected(scene, worlds))
    seen = json.loads(load_map_meta(out)['summary'])['frames_seen']
    assert seen == {'kinect_a': 20, 'kinect_b': 20, 'kinect_c': 3}


def test_refuses_when_no_body_is_in_a_declared_camera_frame(tmp_path, capsys):
    scene = Scene.load()
    worlds = people(20, scene)
    bag = write_bag(tmp_path / 'other_cam',
                    [('azure_kinect_2', in_camera(w, CAM_A)) for w in worlds])
    out = tmp_path / 'MAP.npz'
    rc, _, err = build(capsys, bag, '-o', out)
    assert rc == 1 and not out.exists()
    assert 'no skeleton frame was accepted' in err and 'wrong_frame 20' in err
    assert "'azure_kinect_2' (20)" in err and "'depth_camera_link'" in err
    assert 'not written' in err


def test_refuses_when_one_reason_takes_nearly_all_bodies_unless_allowed(tmp_path, capsys):
    scene = Scene.load()
    worlds = people(40, scene)
    frames = [('depth_camera_link', in_camera(worlds[0], CAM_A))]
    frames += [('wrong_cam', in_camera(w, CAM_A)) for w in worlds[1:]]
    bag = write_bag(tmp_path / 'mostly_wrong', frames)
    out = tmp_path / 'MAP.npz'
    rc, _, err = build(capsys, bag, '-o', out)
    assert rc == 1 and not out.exists()
    assert '39 of 40 bodies (97.5%, threshold 95%) were rejected wrong_frame' in err
    assert "'wrong_cam' (39)" in err
    rc, _, err = build(capsys, bag, '-o', out, '--max-rejected-share', '0.99')
    assert rc == 0 and out.exists()
    out.unlink()
    rc, _, err = build(capsys, bag, '-o', out, '--allow-rejections')
    assert rc == 0 and load_map(out).frames == 1


def test_refuses_a_wrong_profile_and_says_what_was_seen(tmp_path, capsys):
    out = tmp_path / 'MAP.npz'
    rc, _, err = build(capsys, trial_bags('short', trials=[0])[0], '--profile', 'kinect_v2',
                       '-o', out)
    assert rc == 1 and not out.exists()
    assert 'bone_length' in err and 'profile kinect_v2 has 25 joints' in err
    assert 'joint index beyond the profile' in err and '--profile' in err
    assert 'azure_kinect 32' in err
    # a Kinect v2 recording read as azure_kinect: 25 joints seen, the profile has 32
    scene = Scene.load()
    from hacoll_ros.core.human.skeleton import get_profile
    v2 = get_profile('kinect_v2')
    worlds = people(10, scene)
    frames = []
    for w in worlds:
        src = np.array([in_camera(w, CAM_A)[i] for i in v2.canonical_index])
        frames.append(('depth_camera_link', src))
    bag = write_bag(tmp_path / 'kinect_v2', frames)
    rc, _, err = build(capsys, bag, '-o', out)
    assert rc == 1 and not out.exists()
    assert 'missing_joints 10' in err and 'bodies provided 25 joints (10 bodies)' in err
    assert 'profile azure_kinect has 32 joints' in err
    rc, _, err = build(capsys, bag, '--profile', 'kinect_v2', '-o', out)
    assert rc == 0, err


def test_refuses_a_profile_smaller_than_the_source(tmp_path, capsys):
    """Azure Kinect (32 joints) read as openni (15): bodies pass, the extra markers tell."""
    out = tmp_path / 'MAP.npz'
    bag = trial_bags('short', trials=[0])[0]
    rc, _, err = build(capsys, bag, '--profile', 'openni', '-o', out)
    assert rc == 1 and not out.exists(), err
    assert 'joint index beyond the profile openni (15 joints)' in err
    assert 'azure_kinect 32' in err and '--profile' in err
    rc, _, err = build(capsys, bag, '--profile', 'openni', '--allow-rejections', '-o', out)
    assert rc == 0 and out.exists(), err


def test_a_bag_without_skeleton_topic_is_an_error(tmp_path, capsys):
    path = tmp_path / 'chatter'
    with BagWriter(path) as w:
        w.add_topic('/chatter', 'std_msgs/msg/String')
        w.write('/chatter', 1, serialize_message(String(data='hi')))
    out = tmp_path / 'MAP.npz'
    rc, _, err = build(capsys, path, '-o', out)
    assert rc == 1 and not out.exists()
    assert 'no skeleton topic' in err and '/chatter (std_msgs/msg/String)' in err
    rc, _, err = build(capsys, trial_bags('short', trials=[0])[0], '--topic', '/skeletons',
                       '-o', out)
    assert rc == 1 and not out.exists()
    assert 'no topic /skeletons' in err and '/body_tracking_data' in err


def test_old_config_flag_still_means_the_scene_with_a_warning(tmp_path, capsys):
    out = tmp_path / 'MAP.npz'
    rc, text, err = build(capsys, trial_bags('short', trials=[0])[0], '--config',
                          default_scene_path(), '-o', out)
    assert rc == 0 and out.exists()
    assert '--config is deprecated' in err and '--scene' in err
    args = build_parser().parse_args(['build-map', 'b', '-o', 'm', '--config', 'x.yaml'])
    assert args.scene == 'x.yaml'


def test_every_skeleton_check_is_a_build_map_option(tmp_path, capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == 'command').choices['build-map']
    flags = {s for a in sub._actions for s in a.option_strings}
    fields = {f.name for f in dataclasses.fields(SkeletonCheckOptions) if f.init}
    node_checks = {p.name for p in STATIC_PARAMS} & (fields | set(INGESTOR_CHECKS))
    assert {'required_joints', 'min_bone_length', 'max_bone_length', 'max_abs_coordinate',
            'reject_outside_grid'} <= node_checks
    for name in node_checks | fields:
        assert '--' + name.replace('_', '-') in flags, name
    # and they take effect: a 5 cm bone limit rejects every body
    out = tmp_path / 'MAP.npz'
    bag = trial_bags('short', trials=[0])[0]
    rc, _, err = build(capsys, bag, '--max-bone-length', '0.05', '-o', out)
    assert rc == 1 and 'bone_length' in err and not out.exists()
    rc, _, err = build(capsys, bag, '--required-joints', 'head,nose', '--min-bone-length',
                       '0.001', '-o', out)
    assert rc == 0, err
    rc, _, err = build(capsys, bag, '--required-joints', 'head,tail', '-o', tmp_path / 'M2.npz')
    assert rc == 1 and 'tail' in err and not (tmp_path / 'M2.npz').exists()


def test_a_capture_off_the_grid_warns_and_strict_refuses(tmp_path, capsys):
    """Joints mostly outside the grid (an extrinsic that puts them elsewhere): said, counted."""
    scene = Scene.load()
    cam = scene_doc()['scene']['camera']
    cam = (cam['frame'], cam['xyz'], cam['rpy'])
    worlds = people(30, scene)
    on_grid = write_bag(tmp_path / 'on_grid', [(cam[0], in_camera(w, cam)) for w in worlds])
    rc, out, err = build(capsys, on_grid, '-o', tmp_path / 'on.npz')
    # the bundled grid starts 0.2 m below the table: the feet (180 of 960 joints) are below it
    assert rc == 0 and 'skeleton joints outside the grid: 180 of 960 (18.8%)' in out, out
    assert 'are outside the grid' not in err, err
    away = [w + np.array([0.0, 0.0, 6.0]) for w in worlds]      # 6 m up: above the grid
    off = write_bag(tmp_path / 'off_grid', [(cam[0], in_camera(w, cam)) for w in away])
    rc, out, err = build(capsys, off, '-o', tmp_path / 'off.npz')
    assert rc == 0 and (tmp_path / 'off.npz').exists(), err
    assert 'skeleton joints outside the grid: 960 of 960 (100.0%)' in out, out
    assert '100.0% of the skeleton joints (960 of 960) are outside the grid' in err, err
    lo, hi = scene.grid.origin, scene.grid.upper
    assert f'the grid x [{lo[0]:.2f}, {hi[0]:.2f}]' in err and 'the joints span x [' in err
    assert 'check the camera extrinsic' in err and '--strict refuses it' in err
    meta = json.loads(load_map_meta(tmp_path / 'off.npz')['summary'])
    assert meta['joints']['outside'] == 960
    rc, _, err = build(capsys, off, '-o', tmp_path / 'strict.npz', '--strict')
    assert rc == 1 and not (tmp_path / 'strict.npz').exists()
    assert 'outside the grid' in err and '--strict' in err and 'not written' in err
