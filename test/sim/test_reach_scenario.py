"""The bundled ``reach`` scenario: a person reaches across the robot's A -> B path mid-trial.

The bags are read back with mcap / mcap_ros2 (not the project's reader); the robot's path is
computed here from the scene's a_to_b task with the robot model's forward kinematics.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
import numpy as np
import pytest
import yaml

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.sim.human_demos import (Camera, DEFAULT_SEED, generate_bundled_bags, Reach,
                                        simulate_trial, trial_bags, write_trial_bag)
from hacoll_ros.sim.kinematic_human import J

BAGS = Path(__file__).resolve().parents[2] / 'bags'
SCENE = Scene.load()
INDEX = yaml.safe_load((BAGS / 'index.yaml').read_text())
ENTRIES = INDEX['tasks']['reach']
HAND = ('wrist', 'hand', 'handtip', 'thumb')


def _robot_path(samples=201):
    robot = RobotModel.from_scene(SCENE)
    task = SCENE.tasks['a_to_b']
    s = np.linspace(0, 1, samples)[:, None]
    return np.array([robot.ee_pose(q)[:3, 3] for q in task.start + s * (task.goal - task.start)])


def _decode(bag: Path):
    """(t from the first stamp s, {marker id: world position}) per message."""
    camera = Camera.from_scene(SCENE)
    mcap = next(bag.glob('*.mcap'))
    frames = []
    for m in read_ros2_messages(str(mcap)):
        st = m.ros_msg.markers[0].header.stamp if m.ros_msg.markers else None
        pts = {mk.id: camera.to_world(np.array([mk.pose.position.x, mk.pose.position.y,
                                                mk.pose.position.z]))
               for mk in m.ros_msg.markers}
        frames.append((m.publish_time_ns, st, pts))
    t0 = frames[0][0]
    return [((pt - t0) * 1e-9, pts) for pt, _st, pts in frames]


def test_index_lists_a_small_reach_set_with_when_it_happens():
    assert [e['trial'] for e in ENTRIES] == [0, 1, 2, 3]
    assert [p.relative_to(BAGS).as_posix() for p in trial_bags('reach', root=BAGS)] == \
        [e['path'] for e in ENTRIES]
    for e in ENTRIES:
        r = e['reach']
        assert e['base_task'] == 'short' and r['robot_task'] == 'a_to_b'
        assert 0.3 * e['duration_s'] < r['start_s'] < r['arrive_s'] < r['leave_s'] < r['end_s'] \
            < e['duration_s'] - 1.0                             # mid-trial
        assert r['hand_to_path_m'] < 0.01
        meta = yaml.safe_load((BAGS / e['path'] / 'metadata.yaml').read_text())[
            'rosbag2_bagfile_information']
        custom = meta['custom_data']
        assert custom['hacoll.task'] == 'reach' and custom['hacoll.base_task'] == 'short'
        assert float(custom['hacoll.reach.start_s']) == r['start_s']
        assert custom['hacoll.reach.hand'] == r['hand']
        assert meta['message_count'] == e['messages']
    size = sum(f.stat().st_size for f in (BAGS / 'reach').rglob('*') if f.is_file())
    assert size < 1.5e6                                          # the repository stays small


@pytest.mark.parametrize('entry', ENTRIES, ids=lambda e: e['path'])
def test_the_hand_is_on_the_robot_path_while_reaching_and_off_it_before(entry):
    path = _robot_path()
    r = entry['reach']
    target = np.array(r['target_world'])
    # the target is on the A -> B path, away from where the short task is worked
    assert np.linalg.norm(path - target, axis=1).min() < 0.01
    work = np.array(SCENE.human.tasks['short'].work_center)
    assert np.linalg.norm(target - work) > SCENE.human.tasks['short'].work_radius + 0.1
    ids = [100 + J[f'{n}_{r["hand"]}'] for n in HAND]
    on, before = [], []
    for t, pts in _decode(BAGS / entry['path']):
        if not all(i in pts for i in ids):
            continue                          # not tracked yet
        hand = np.array([pts[i] for i in ids])
        gap = np.linalg.norm(hand[:, None] - path[None], axis=-1).min()
        if r['arrive_s'] + 0.05 <= t <= r['leave_s'] - 0.05:
            on.append(gap)
        elif t < r['start_s'] - 0.05:
            before.append(np.linalg.norm(hand - target, axis=1).min())
    assert on and before
    assert max(on) < 0.03                     # sensor noise: 6 mm at the hands, quantization
    assert min(before) > 0.08


@pytest.mark.parametrize('index', range(4))
def test_generator_reproduces_the_bundled_reach_bags(tmp_path, index):
    trial = simulate_trial('reach', index, seed=DEFAULT_SEED)
    assert trial.meta['reach'] == ENTRIES[index]['reach']
    out = write_trial_bag(tmp_path / f'trial_{index:02d}', trial, Camera.from_scene(SCENE).frame)
    bundled = BAGS / 'reach' / f'trial_{index:02d}'
    for name in (f'trial_{index:02d}_0.mcap', 'metadata.yaml'):
        assert (out / name).read_bytes() == (bundled / name).read_bytes(), name
    with open(out / f'trial_{index:02d}_0.mcap', 'rb') as fh:
        assert make_reader(fh).get_summary().statistics.message_count == \
            ENTRIES[index]['messages']


def test_the_reach_leaves_the_worker_of_a_short_trial_as_it_was():
    """The reach draws from its own stream: outside the reach the worker is a short trial's."""
    reach = simulate_trial('reach', 1, seed=DEFAULT_SEED)
    r = reach.meta['reach']
    assert r['start_s'] > 1.0
    plain = Reach(**{k: r[k] for k in ('hand', 'start_s', 'arrive_s', 'leave_s', 'end_s',
                                       'path_fraction')}, target=tuple(r['target_world']))
    w = plain.weight(reach.frame_times)
    assert w[reach.frame_times < r['start_s']].max() == 0.0
    assert w[(reach.frame_times >= r['arrive_s']) & (reach.frame_times <= r['leave_s'])].min() \
        == 1.0
    assert w[reach.frame_times > r['end_s']].max() == 0.0


def test_regenerating_only_the_reach_keeps_the_other_entries_of_the_index(tmp_path):
    shutil.copy(BAGS / 'index.yaml', tmp_path / 'index.yaml')
    paths = generate_bundled_bags(tmp_path, tasks=('reach',), scenario_trials=1)
    assert [p.relative_to(tmp_path).as_posix() for p in paths] == ['reach/trial_00']
    index = yaml.safe_load((tmp_path / 'index.yaml').read_text())
    assert index['tasks']['short'] == INDEX['tasks']['short']
    assert index['tasks']['long'] == INDEX['tasks']['long']
    assert index['tasks']['reach'] == ENTRIES[:1]


def test_bad_reach_is_a_clear_error():
    with pytest.raises(ConfigError):
        Reach('right', (0, 0, 0), 2.0, 1.0, 3.0, 4.0, 0.5)
    with pytest.raises(ConfigError):
        Reach('both', (0, 0, 0), 1.0, 2.0, 3.0, 4.0, 0.5)
    no_task = {'scene': {**SCENE.raw, 'tasks': {}}}
    with pytest.raises(ConfigError, match='a_to_b'):
        simulate_trial('reach', 0, scene=no_task)
