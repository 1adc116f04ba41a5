"""hacoll_ros.core.maps.scene: the one scene loader and its schema."""

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import CameraExtrinsic, default_scene_path, Scene
from hacoll_ros.core.human.skeleton import get_profile, SkeletonIngestor, transform_from_xyz_rpy

RPY = [-2.2, 0.0, 0.8]
XYZ = [1.2, -0.3, 0.9]


def bundled():
    return yaml.safe_load(default_scene_path().read_text())


def write(tmp_path, doc, name='scene.yaml'):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def quat_of(rpy):
    return Rotation.from_euler('xyz', rpy).as_quat().tolist()   # x y z w, fixed axes


def test_quat_and_rpy_give_the_same_extrinsic_and_ingestor(tmp_path):
    doc = bundled()
    doc['scene']['camera'] = {'frame': 'depth_camera_link', 'xyz': XYZ, 'quat': quat_of(RPY)}
    quat_scene = Scene.load(write(tmp_path, doc))
    rpy_scene = Scene.load()
    np.testing.assert_allclose(quat_scene.cameras[0].camera_to_world,
                               rpy_scene.cameras[0].camera_to_world, atol=1e-12)
    np.testing.assert_allclose(rpy_scene.cameras[0].camera_to_world,
                               transform_from_xyz_rpy(XYZ, RPY), atol=0)
    ing = SkeletonIngestor.from_scene(quat_scene, get_profile('azure_kinect'))
    np.testing.assert_allclose(ing.camera_to_world, transform_from_xyz_rpy(XYZ, RPY),
                               atol=1e-12)
    assert ing.camera_frame == 'depth_camera_link'


def test_quaternion_is_normalized_and_bad_ones_are_refused():
    q = np.array(quat_of(RPY))
    a = CameraExtrinsic.from_pose('cam', XYZ, quat=q * 1e200)     # overflowing norm
    b = CameraExtrinsic.from_pose('cam', XYZ, quat=q * 1e-200)    # vanishing norm
    for cam in (a, b):
        np.testing.assert_allclose(cam.camera_to_world, transform_from_xyz_rpy(XYZ, RPY),
                                   atol=1e-12)
        assert np.isclose(np.linalg.norm(cam.quat), 1.0)
    for bad in ([0, 0, 0, 0], [np.nan, 0, 0, 1], [np.inf, 0, 0, 1], [0, 0, 1]):
        with pytest.raises(ConfigError, match='quat'):
            CameraExtrinsic.from_pose('cam', XYZ, quat=bad)
    with pytest.raises(ConfigError, match='rpy or as quat, not both'):
        CameraExtrinsic.from_pose('cam', XYZ, rpy=RPY, quat=q)


@pytest.mark.parametrize('where, key', [
    ((), 'cameraa'),
    (('grid',), 'resolutoin'),
    (('robot',), 'base_xzy'),
    (('camera',), 'quatt'),
    (('human',), 'stand'),
    (('human', 'tasks', 'short'), 'radius'),
    (('tasks', 'a_to_b'), 'goal_pos'),
])
def test_unknown_key_names_the_file_and_the_key_path(tmp_path, where, key):
    doc = bundled()
    node = doc['scene']
    for k in where:
        node = node[k]
    node[key] = 1
    path = write(tmp_path, doc)
    with pytest.raises(ConfigError) as err:
        Scene.load(path)
    text = str(err.value)
    assert str(path) in text and "'" + '.'.join(('scene',) + where + (key,)) + "'" in text


def test_unknown_key_in_obstacles_cameras_and_top_level(tmp_path):
    doc = bundled()
    doc['scene']['obstacles'][1]['radus'] = 0.1
    with pytest.raises(ConfigError, match=r"'scene\.obstacles\.1\.radus'"):
        Scene.load(write(tmp_path, doc))
    doc = bundled()
    del doc['scene']['camera']
    doc['scene']['cameras'] = [{'frame_id': 'a', 'xyz': XYZ, 'rpy': RPY, 'fov': 1.0}]
    with pytest.raises(ConfigError, match=r"'scene\.cameras\.0\.fov'"):
        Scene.load(write(tmp_path, doc))
    doc = bundled()
    doc['robot'] = {}          # beside `scene:` at the top of the file
    with pytest.raises(ConfigError, match="unknown key 'robot'"):
        Scene.load(write(tmp_path, doc))


def test_cameras_list_keyed_by_frame_id(tmp_path):
    doc = bundled()
    del doc['scene']['camera']
    doc['scene']['cameras'] = [
        {'frame_id': 'kinect_a', 'xyz': XYZ, 'rpy': RPY},
        {'frame_id': '/kinect_b', 'xyz': [0, 2.0, 1.0], 'quat': [0, 0, 1, 0]},
    ]
    scene = Scene.load(write(tmp_path, doc))
    assert scene.camera_frames == ('kinect_a', 'kinect_b')
    np.testing.assert_allclose(scene.camera('/kinect_b').camera_to_world[:3, :3],
                               np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    with pytest.raises(ConfigError, match='no camera'):
        scene.camera('kinect_c')
    doc['scene']['cameras'][1]['frame_id'] = 'kinect_a'
    with pytest.raises(ConfigError, match='more than once'):
        Scene.load(write(tmp_path, doc))
    doc['scene']['cameras'][1] = {'xyz': XYZ}
    with pytest.raises(ConfigError, match='lacks frame_id'):
        Scene.load(write(tmp_path, doc))
    doc['scene']['cameras'] = [{'frame_id': 'a', 'xyz': XYZ}]
    doc['scene']['camera'] = {'frame': 'b'}
    with pytest.raises(ConfigError, match='camera .* or cameras .*not both'):
        Scene.load(write(tmp_path, doc))


def test_old_camera_block_and_defaults_still_work(tmp_path):
    scene = Scene.load()
    assert scene.camera_frames == ('depth_camera_link',)
    assert scene.cameras[0].rpy == tuple(RPY)
    assert scene.human is not None and set(scene.human.tasks) == {'short', 'long'}
    doc = bundled()
    del doc['scene']['camera']
    bare = Scene.load(write(tmp_path, doc))
    assert bare.camera_frames == ('depth_camera_link',)
    np.testing.assert_array_equal(bare.cameras[0].camera_to_world, np.eye(4))


def test_bad_values_name_the_key(tmp_path):
    doc = bundled()
    doc['scene']['robot']['base_xyz'] = [0, 0]
    with pytest.raises(ConfigError, match=r'scene\.robot\.base_xyz: must be 3 finite'):
        Scene.load(write(tmp_path, doc))
    doc = bundled()
    doc['scene']['camera']['xyz'] = [0, 0, float('nan')]
    with pytest.raises(ConfigError, match=r'scene\.camera\.xyz'):
        Scene.load(write(tmp_path, doc))


def test_robot_tf_prefix_is_parsed(tmp_path):
    doc = bundled()
    doc['scene']['robot']['tf_prefix'] = 'left_'
    scene = Scene.load(write(tmp_path, doc))
    assert scene.robot_tf_prefix == 'left_'
    assert RobotModel.from_scene(scene).tf_prefix == 'left_'
