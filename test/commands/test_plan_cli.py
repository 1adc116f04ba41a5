"""Tests of ``hacoll plan`` on a MAP.npz: run as a real process; error cases in this process.

The error cases call the same ``hacoll_ros.cli.main`` the console script runs (a process start
is ~2 s of CPU on 2 cores): exit code and stderr are what the process would give.
"""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from hacoll_ros.core.human.occupancy import OccupancyMap
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.io.maps import save_map
from support.cli import hacoll_here

SUMMARY = re.compile(r'^trajcost=(\S+) trajlen=(\S+) exec_time=(\S+) plan_time=(\S+)$')


def _counts(scene: Scene) -> np.ndarray:
    c = scene.grid.centers()
    wc = np.asarray(scene.raw['human']['tasks']['short']['work_center'], float)
    d = np.linalg.norm(c - wc, axis=-1)
    return np.floor(150.0 * np.exp(-0.5 * (d / 0.05) ** 2) * (d < 0.12)).astype(np.int64)


@pytest.fixture(scope='module')
def map_path(tmp_path_factory):
    scene = Scene.load()
    path = tmp_path_factory.mktemp('plan') / 'map.npz'
    save_map(path, OccupancyMap(scene.grid, _counts(scene)))
    return path


def _plan(*args):
    return subprocess.run([sys.executable, '-m', 'hacoll_ros.cli', 'plan', *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def _plan_here(capsys, *args):
    return hacoll_here(capsys, 'plan', *args)


def _read(path):
    doc = json.loads(path.read_text())
    t = np.array([p['time_from_start'] for p in doc['points']])
    q = np.array([p['positions'] for p in doc['points']])
    return doc, t, q


@pytest.mark.parametrize('mode', ['rrt', 'occ', 'occ_sdf'])
def test_plans_the_configured_task(mode, map_path, tmp_path):
    out = tmp_path / f'{mode}.json'
    proc = _plan('--map', map_path, '--mode', mode, '--seed', 3, '-o', out)
    assert proc.returncode == 0, proc.stderr
    last = proc.stdout.strip().splitlines()[-1]
    m = SUMMARY.match(last)
    assert m, last
    trajcost, trajlen, exec_time, plan_time = (float(v) for v in m.groups())
    doc, t, q = _read(out)
    task = Scene.load().tasks['a_to_b']
    assert doc['method'] == mode and len(doc['joint_names']) == 6
    assert doc['joint_names'][0] == 'shoulder_pan_joint'
    np.testing.assert_allclose(q[0], task.start)
    np.testing.assert_allclose(q[-1], task.goal)
    assert np.all(np.diff(t) > 0) and t[0] == 0.0
    assert np.all(np.array(doc['points'][-1]['velocities']) == 0.0)
    assert exec_time == pytest.approx(t[-1], abs=1e-3)
    assert trajcost == pytest.approx(doc['metrics']['trajcost'], abs=1e-3)
    assert trajlen > 0 and plan_time > 0
    assert doc['straight_line'] is False        # the baseline too is a sampled path here
    if mode != 'rrt':                           # the winning start and every start's cost
        assert doc['guess'] in doc['candidates'] and len(doc['candidates']) >= 2
        assert f'from guess {doc["guess"]}' in proc.stdout


def test_joint_goal_and_goal_pose(map_path, tmp_path):
    start = '-0.65 -1.31 2.28 -2.54 -1.5708 0.0'
    goal = '1.2 -1.4 2.0 -2.2 -1.5708 0.3'
    out = tmp_path / 'joints.json'
    proc = _plan('--map', map_path, '--start', start, '--goal', goal, '-o', out)
    assert proc.returncode == 0, proc.stderr
    _, _, q = _read(out)
    np.testing.assert_allclose(q[-1], [float(v) for v in goal.split()])
    # a pose goal: the end effector ends there
    robot = RobotModel.from_name('ur5e')
    pose = Scene.load().tasks['a_to_b'].goal_pose
    out = tmp_path / 'pose.json'
    proc = _plan('--map', map_path, '--start', start, '--goal-pose',
                 ' '.join(str(v) for v in pose), '--mode', 'rrt', '-o', out)
    assert proc.returncode == 0, proc.stderr
    _, _, q = _read(out)
    np.testing.assert_allclose(robot.ee_pose(q[-1])[:3, 3], pose[:3], atol=1e-3)


def test_errors_exit_1_with_a_message(map_path, tmp_path, capsys):
    out = tmp_path / 'x.json'
    proc = _plan('--map', map_path, '--start', '0 0 0 0 0 nan', '-o', out)
    assert proc.returncode == 1 and '--start' in proc.stderr        # the real process too
    proc = _plan_here(capsys, '--map', map_path, '--goal-pose', '3 0 0 0 0 0 1', '-o', out)
    assert proc.returncode == 1 and 'ik_no_solution' in proc.stderr
    proc = _plan_here(capsys, '--map', map_path, '--goal', '0 0.3 1.0 -1.3 -1.57 0', '-o', out)
    assert proc.returncode == 1 and 'goal_in_collision' in proc.stderr
    proc = _plan_here(capsys, '--map', tmp_path / 'missing.npz', '-o', out)
    assert proc.returncode == 1
    assert not out.exists()


def test_the_panda_scene_plans_seven_joints(tmp_path):
    from hacoll_ros.core.maps.scene import default_config_dir
    from hacoll_ros.sim.synthetic_map import synthetic_counts
    scene_path = default_config_dir() / 'scenes' / 'panda.yaml'
    scene = Scene.load(scene_path)
    map_path = save_map(tmp_path / 'panda_map.npz',
                        OccupancyMap(scene.grid, synthetic_counts(scene)))
    out = tmp_path / 'panda.json'
    proc = _plan('--map', map_path, '--scene', scene_path, '--mode', 'occ_sdf', '--seed', 1,
                 '-o', out)
    assert proc.returncode == 0, proc.stderr
    assert SUMMARY.match(proc.stdout.strip().splitlines()[-1])
    doc, t, q = _read(out)
    robot = RobotModel.from_scene(scene)
    assert doc['joint_names'] == [f'panda_joint{i}' for i in range(1, 8)]
    assert q.shape[1] == 7
    np.testing.assert_allclose(q[0], scene.tasks['a_to_b'].start)
    np.testing.assert_allclose(q[-1], scene.tasks['a_to_b'].goal)
    assert np.all(robot.within_limits(q))
    v = np.array([p['velocities'] for p in doc['points']])
    assert np.all(np.abs(v) <= robot.limits.velocity * (1 + 1e-6))
    # a joint goal of the robot's length; a UR-length one names the 7 joints it needs
    goal = '0.3 0.3 0.0 -2.2 0.0 2.5 0.785'
    proc = _plan('--map', map_path, '--scene', scene_path, '--goal', goal, '--mode', 'rrt',
                 '-o', out)
    assert proc.returncode == 0, proc.stderr
    np.testing.assert_allclose(_read(out)[2][-1], [float(v) for v in goal.split()])
    proc = _plan('--map', map_path, '--scene', scene_path, '--goal', '0 0 0 0 0 0', '-o',
                 tmp_path / 'x.json')
    assert proc.returncode == 1 and '--goal must be 7 finite numbers' in proc.stderr


def test_map_timing_flag_slows_the_same_path(map_path, tmp_path):
    runs = {}
    for flag in ('--no-map-timing', '--map-timing'):
        out = tmp_path / f'{flag}.json'
        proc = _plan('--map', map_path, '--mode', 'occ', '--seed', 3, flag, '-o', out)
        assert proc.returncode == 0, proc.stderr
        runs[flag] = _read(out)
        assert ('map-aware timing' in proc.stdout) == (flag == '--map-timing')
    (off, t_off, q_off), (on, t_on, q_on) = runs['--no-map-timing'], runs['--map-timing']
    assert off['map_timing'] is False and on['map_timing'] is True
    assert t_on[-1] > t_off[-1]
    # the same STOMP result (only its timing differs)
    assert on['guess'] == off['guess'] and on['iterations'] == off['iterations']
    np.testing.assert_array_equal(q_on[[0, -1]], q_off[[0, -1]])


def test_task_cost_settings_and_flags_reach_the_planner(map_path, tmp_path, capsys):
    """A scene task's cost (issue 16) and --layers / --sdf-units / --*-weight over it."""
    import yaml
    from hacoll_ros.core.maps.scene import default_config_dir
    cfg = yaml.safe_load((default_config_dir() / 'scene.yaml').read_text())
    cfg['scene']['tasks']['a_to_b']['cost'] = {'sdf_units': 'voxels', 'control_weight': 0.04,
                                               'map_weight': 1.5}
    scene = tmp_path / 'scene.yaml'
    scene.write_text(yaml.safe_dump(cfg))
    out = tmp_path / 'task.json'
    proc = _plan('--map', map_path, '--mode', 'occ_sdf', '--scene', scene, '-o', out)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out.read_text())
    assert doc['cost'] == {'layers': 'penetration,obstacles', 'sdf_units': 'voxels',
                           'map_weight': 1.5, 'control_weight': 0.04}
    out2 = tmp_path / 'flags.json'
    proc = _plan('--map', map_path, '--mode', 'occ_sdf', '--scene', scene, '--layers',
                 'penetration,obstacles,keepout:max:2', '--sdf-units', '0.1',
                 '--control-weight', '0.07', '-o', out2)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out2.read_text())
    assert doc['cost'] == {'layers': 'penetration,obstacles,keepout:max:2', 'sdf_units': 0.1,
                           'map_weight': 1.5, 'control_weight': 0.07}
    # the default scene's task has no cost settings: the planner's and the 0.05 m unit
    proc = _plan('--map', map_path, '--mode', 'occ', '-o', out2)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(out2.read_text())
    assert doc['cost']['sdf_units'] == 0.05 and doc['cost']['control_weight'] == 0.015
    for args, words in ((('--control-weight', '0'), 'control_weight'),
                        (('--sdf-units', 'cm'), 'sdf_units'),
                        (('--layers', 'penetration,nosuch'), 'nosuch'),
                        (('--mode', 'rrt', '--layers', 'penetration'), '--layers')):
        proc = _plan_here(capsys, '--map', map_path, *args, '-o', tmp_path / 'bad.json')
        assert proc.returncode == 1 and words in proc.stderr, (args, proc.stderr)
