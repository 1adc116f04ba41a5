"""MAP.npz and COST.npz round trips, read back with plain numpy too."""

import numpy as np
import pytest

from hacoll_ros.core.maps.cost_layers import CostLayerOptions, build_cost_layers
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.maps.obstacles import ObstacleSet
from hacoll_ros.core.human.occupancy import OccupancyMap
from hacoll_ros.io.maps import (load_cost_layers, load_map, load_map_meta, save_cost_layers,
                                save_map)


def filled_map():
    grid = VoxelGrid([-0.1, 0.2, 0.0], 0.05, (4, 3, 2), frame='world')
    om = OccupancyMap(grid)
    om.add_points(np.array([[-0.08, 0.21, 0.01], [-0.08, 0.21, 0.02], [0.05, 0.3, 0.06],
                            [9.0, 9.0, 9.0]]))
    return om


def test_map_round_trip_and_plain_numpy_layout(tmp_path):
    om = filled_map()
    path = save_map(tmp_path / 'sub' / 'MAP.npz', om, profile='azure_kinect', bags='["a"]')
    with np.load(path) as data:               # the documented layout, read independently
        assert data['H'].dtype.kind == 'i' and data['H'].shape == (4, 3, 2)
        assert np.array_equal(data['H'], om.counts)
        np.testing.assert_allclose(data['origin'], [-0.1, 0.2, 0.0])
        assert float(data['resolution']) == 0.05 and str(data['frame']) == 'world'
    back = load_map(path)
    assert back.grid == om.grid and np.array_equal(back.counts, om.counts)
    assert back.dropped == 1 and back.frames == 0
    assert load_map_meta(path) == {'profile': 'azure_kinect', 'bags': '["a"]'}


def test_cost_layers_round_trip(tmp_path):
    om = filled_map()
    obs = ObstacleSet.from_config([{'type': 'box', 'center': [0.0, 0.25, 0.0],
                                    'size': [0.1, 0.1, 0.1]}])
    layers = build_cost_layers(om.counts, om.grid, obs, CostLayerOptions(mode='occ'))
    path = save_cost_layers(tmp_path / 'COST.npz', layers)
    with np.load(path) as data:
        for name in ('occ', 'sdf', 'sdfH', 'pencost', 'obstacle', 'cost'):
            assert data[name].shape == om.grid.shape
        assert str(data['mode']) == 'occ'
    back = load_cost_layers(path)
    assert back.mode == 'occ' and back.grid == om.grid
    for name in ('occ', 'sdf', 'sdfH', 'pencost', 'obstacle', 'cost'):
        assert np.array_equal(back.layer(name), layers.layer(name))
    # the sdf units of eq. (3) travel with the file (0.05 m default; an old file: metres)
    assert str(np.load(path)['sdf_units']) == '0.05' and back.sdf_units == 0.05
    voxels = build_cost_layers(om.counts, om.grid, obs, CostLayerOptions(sdf_units='voxels'))
    assert load_cost_layers(save_cost_layers(tmp_path / 'V.npz', voxels)).sdf_units == 'voxels'
    with np.load(path) as data:
        old = {k: data[k] for k in data.files if k != 'sdf_units'}
    np.savez(tmp_path / 'old.npz', **old)
    assert load_cost_layers(tmp_path / 'old.npz').sdf_units == 'm'


def test_bad_files_give_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match='does not exist'):
        load_map(tmp_path / 'none.npz')
    trunc = tmp_path / 'trunc.npz'
    save_map(trunc, filled_map())
    trunc.write_bytes(trunc.read_bytes()[:50])
    with pytest.raises(ConfigError, match='not a readable'):
        load_map(trunc)
    np.savez(tmp_path / 'noh.npz', origin=np.zeros(3))
    with pytest.raises(ConfigError, match='lacks the counts'):
        load_map(tmp_path / 'noh.npz')
    np.savez(tmp_path / 'neg.npz', H=-np.ones((2, 2, 2), int), origin=np.zeros(3),
             resolution=0.1, frame='world')
    with pytest.raises(ConfigError, match='>= 0'):
        load_map(tmp_path / 'neg.npz')
    np.savez(tmp_path / 'nogrid.npz', H=np.ones((2, 2, 2), int))
    with pytest.raises(ConfigError, match='lacks'):
        load_map(tmp_path / 'nogrid.npz')
    with pytest.raises(ConfigError, match='lacks layers'):
        load_cost_layers(tmp_path / 'nogrid.npz')


def test_save_is_atomic_and_leaves_no_temp_files(tmp_path):
    save_map(tmp_path / 'MAP.npz', filled_map())
    save_map(tmp_path / 'MAP.npz', filled_map())       # overwrite
    assert sorted(p.name for p in tmp_path.iterdir()) == ['MAP.npz']


def _npz(path, **entries):
    np.savez(path, **entries)
    return path


GOOD = dict(H=np.ones((2, 2, 2), np.int64), origin=np.zeros(3), resolution=np.array(0.1),
            frame=np.array('world'), shape=np.array([2, 2, 2]), frames=np.array(3),
            dropped=np.array(0))


@pytest.mark.parametrize('name, change, words', [
    ('text_H', {'H': np.full((2, 2, 2), 'a')}, "'H' must be numeric"),
    ('flat_H', {'H': np.ones(8, np.int64)}, "'H' must be 3-D"),
    ('float_H', {'H': np.full((2, 2, 2), 0.5)}, 'integers'),
    ('nan_H', {'H': np.full((2, 2, 2), np.nan)}, 'integers'),
    ('huge_H', {'H': np.full((2, 2, 2), 2**64 - 1, np.uint64)}, 'int64 range'),
    ('origin2', {'origin': np.zeros(2)}, "'origin' must hold 3 numbers"),
    ('origin_text', {'origin': np.array(['a', 'b', 'c'])}, "'origin' must be numeric"),
    ('res_vector', {'resolution': np.ones(3)}, "'resolution' must be a single number"),
    ('res_zero', {'resolution': np.array(0.0)}, 'resolution must be > 0'),
    ('res_nan', {'resolution': np.array(np.nan)}, "'resolution' must be finite"),
    ('frame_number', {'frame': np.array(3)}, "'frame' must be a single string"),
    ('frame_empty', {'frame': np.array('')}, 'frame must be a non-empty'),
    ('shape_wrong', {'shape': np.array([2, 2, 3])}, 'does not match'),
    ('shape_text', {'shape': np.array('2x2x2')}, "'shape' must be numeric"),
    ('frames_text', {'frames': np.array('many')}, "'frames' must be a single number"),
    ('frames_neg', {'frames': np.array(-1)}, "'frames' must be >= 0"),
    ('dropped_vec', {'dropped': np.zeros(2, int)}, "'dropped' must be a single number"),
])
def test_wrong_entries_give_one_clear_error(tmp_path, name, change, words):
    path = _npz(tmp_path / f'{name}.npz', **{**GOOD, **change})
    with pytest.raises(ConfigError, match='^map .*' + name + r'\.npz') as info:
        load_map(path)
    assert words in str(info.value) and '\n' not in str(info.value)


def test_every_truncation_and_corruption_gives_a_clear_error(tmp_path):
    good = save_map(tmp_path / 'good.npz', filled_map())
    data = good.read_bytes()
    load_map(good)
    bad = tmp_path / 'bad.npz'
    rng = np.random.default_rng(3)
    cases = [data[:n] for n in range(0, len(data), max(1, len(data) // 97))]
    for _ in range(150):                     # flipped bytes inside the compressed members
        buf = bytearray(data)
        for i in rng.integers(0, len(buf), size=int(rng.integers(1, 6))):
            buf[i] = int(rng.integers(0, 256))
        cases.append(bytes(buf))
    cases += [b'', b'not a zip file at all', b'PK\x03\x04' + bytes(100)]
    errors = 0
    for case in cases:
        bad.write_bytes(case)
        try:
            load_map(bad)
        except ConfigError as exc:
            errors += 1
            assert 'bad.npz' in str(exc) and '\n' not in str(exc)
    assert errors > len(cases) // 2
    with pytest.raises(ConfigError, match='not a readable'):
        load_map(tmp_path)                       # a directory


def test_corrupt_cost_file_entries(tmp_path):
    entries = {n: np.zeros((2, 2, 2)) for n in ('occ', 'sdf', 'sdfH', 'pencost', 'obstacle',
                                                'cost')}
    entries.update(origin=np.zeros(3), resolution=np.array(0.1), frame=np.array('world'))
    load_cost_layers(_npz(tmp_path / 'ok.npz', **entries))
    entries['sdf'] = np.full((2, 2, 2), 'x')
    with pytest.raises(ConfigError, match="'sdf' must be numeric"):
        load_cost_layers(_npz(tmp_path / 'text.npz', **entries))


@pytest.mark.parametrize('command', [['costmap', '-o', '{out}/COST.npz', '{map}'],
                                     ['plot-map', '-o', '{out}', '{map}'],
                                     ['plan', '--map', '{map}', '--mode', 'occ', '-o',
                                      '{out}/TRAJ.json']],
                         ids=['costmap', 'plot-map', 'plan'])
@pytest.mark.parametrize('corrupt', ['truncated', 'text_H', 'not_zip'])
def test_cli_on_a_corrupt_map_exits_1_with_one_line(tmp_path, capsys, command, corrupt):
    from hacoll_ros.cli import main
    path = tmp_path / 'MAP.npz'
    if corrupt == 'truncated':
        save_map(path, filled_map())
        path.write_bytes(path.read_bytes()[:-40])
    elif corrupt == 'text_H':
        _npz(path, **{**GOOD, 'H': np.full((2, 2, 2), 'a')})
    else:
        path.write_text('H: [1, 2, 3]\n')
    args = [a.format(out=tmp_path / 'out', map=path) for a in command]
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and 'Traceback' not in err[0], err
    assert err[0].startswith(f'hacoll {command[0]}: error: map ')
