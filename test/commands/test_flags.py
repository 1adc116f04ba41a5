"""One flag vocabulary: --scene everywhere, --planner-config, --eval-config; --config kept."""

import subprocess
import sys

import numpy as np
import pytest
import yaml

from hacoll_ros.cli import build_parser, main as hacoll
from hacoll_ros.core.human.occupancy import OccupancyMap
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.io.maps import save_map
from hacoll_ros.sim.human_demos import trial_bags

COMMANDS = {
    'build-map': ['bag', '-o', 'm.npz'],
    'costmap': ['m.npz', '-o', 'c.npz'],
    'plot-map': ['m.npz', '-o', 'figs'],
    'plan': ['--map', 'm.npz', '-o', 't.json'],
    'evaluate': ['-o', 'out'],
    'demo': [],
}


@pytest.mark.parametrize('command', sorted(COMMANDS))
def test_scene_is_the_scene_flag_in_every_subcommand(command, capsys):
    args = build_parser().parse_args([command, *COMMANDS[command], '--scene', 's.yaml'])
    assert args.scene == 's.yaml'
    assert capsys.readouterr().err == ''


@pytest.mark.parametrize('command, dest, new', [
    ('build-map', 'scene', '--scene'),
    ('costmap', 'scene', '--scene'),
    ('plan', 'planner_config', '--planner-config'),
    ('evaluate', 'eval_config', '--eval-config'),
])
def test_old_config_flag_keeps_its_meaning_with_a_warning(command, dest, new, capsys):
    args = build_parser().parse_args([command, *COMMANDS[command], '--config', 'x.yaml'])
    assert getattr(args, dest) == 'x.yaml'
    err = capsys.readouterr().err
    assert '--config is deprecated' in err and new in err
    args = build_parser().parse_args([command, *COMMANDS[command], new, 'y.yaml'])
    assert getattr(args, dest) == 'y.yaml' and capsys.readouterr().err == ''
    with pytest.raises(SystemExit):
        build_parser().parse_args([command, *COMMANDS[command], new, 'y.yaml', '--config',
                                   'x.yaml'])


def test_plan_refuses_an_all_zero_map(tmp_path):
    scene = Scene.load()
    path = tmp_path / 'empty.npz'
    save_map(path, OccupancyMap(scene.grid))
    out = tmp_path / 'TRAJ.json'
    proc = subprocess.run([sys.executable, '-m', 'hacoll_ros.cli', 'plan', '--map', str(path),
                           '-o', str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    assert 'no occupied voxel' in proc.stderr and '--allow-empty-map' in proc.stderr
    assert not out.exists()


def test_costmap_and_plot_map_take_the_scene(tmp_path, capsys):
    scene = Scene.load()
    counts = np.zeros(scene.grid.shape, np.int64)
    counts[10:14, 10:14, 10:14] = 5
    path = tmp_path / 'm.npz'
    save_map(path, OccupancyMap(scene.grid, counts))
    doc = yaml.safe_load(open(scene.source))
    doc['scene']['frame'] = 'other'
    other = tmp_path / 'other.yaml'
    other.write_text(yaml.safe_dump(doc))
    assert hacoll(['costmap', str(path), '--scene', str(other), '-o',
                   str(tmp_path / 'c.npz')]) == 1
    assert 'differs from the scene frame' in capsys.readouterr().err
    assert hacoll(['plot-map', str(path), '--scene', str(other), '-o', str(tmp_path)]) == 1
    assert "'other'" in capsys.readouterr().err
    assert hacoll(['plot-map', str(path), '--scene', scene.source, '-o',
                   str(tmp_path / 'figs')]) == 0


def test_evaluate_refuses_a_map_build_map_would_refuse(tmp_path):
    root = tmp_path / 'bags' / 'short'
    root.mkdir(parents=True)
    for src in trial_bags('short', trials=range(3)):
        (root / src.name).symlink_to(src, target_is_directory=True)
    cfg = tmp_path / 'evaluation.yaml'
    cfg.write_text(yaml.safe_dump({'evaluation': {
        'tasks': ['short'], 'trials': 1, 'holdout': 1, 'profile': 'kinect_v2',
        'start_fractions': [0.25], 'random_starts': 1, 'bags_root': str(tmp_path / 'bags')}}))
    out = tmp_path / 'results'
    proc = subprocess.run([sys.executable, '-m', 'hacoll_ros.cli', 'evaluate', '--eval-config',
                           str(cfg), '-o', str(out), '--no-progress', '--no-figures'],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert 'profile kinect_v2 has 25 joints' in proc.stderr and '--profile' in proc.stderr
    assert not (out / 'results.json').exists()
