"""Composable cost layers: rules, registry, presets (= the paper's modes), currency, keep-out."""

import dataclasses
import sys
import textwrap

import numpy as np
import pytest
import yaml

from hacoll_ros.core.maps.cost_layers import (build_cost_layers, CostLayerOptions,
                                              DEFAULT_SDF_UNITS, LayeredCostmap, obstacle_layer,
                                              occ_layer, pencost_layer, sdf_layer, signed_distance)
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.maps.layers import (available_layers, combine, layer_class, layers_label,
                                         parse_layers, preset_of, PRESETS)
from hacoll_ros.core.maps.layers.keepout import KeepOutBox
from hacoll_ros.core.maps.obstacles import ObstacleSet
from hacoll_ros.core.planning.planner import Planner
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.io.maps import load_cost_layers, save_cost_layers


def _blob(grid, centre, seed=0):
    rng = np.random.default_rng(seed)
    d = np.linalg.norm(grid.centers() - np.asarray(centre), axis=-1)
    H = np.where(d < 0.2, np.ceil(30 * (1 - d / 0.2)), 0).astype(np.int64)
    return H + (H > 0) * rng.integers(0, 4, grid.shape)


@pytest.fixture(scope='module')
def scene():
    return Scene.load()


# -- the one combine -------------------------------------------------------------------------
def test_combine_rules_by_hand():
    a = np.array([1.0, 2.0, 3.0]).reshape(3, 1, 1)
    b = np.array([5.0, 0.5, 2.0]).reshape(3, 1, 1)
    known = np.array([True, False, True]).reshape(3, 1, 1)
    shape = (3, 1, 1)
    assert combine([('add', 1.0, a, None), ('add', 2.0, b, None)], shape).ravel().tolist() \
        == [11.0, 3.0, 7.0]
    assert combine([('add', 1.0, a, None), ('max', 1.0, b, None)], shape).ravel().tolist() \
        == [5.0, 2.0, 3.0]
    assert combine([('add', 1.0, a, None), ('overwrite', 0.5, b, known)], shape).ravel() \
        .tolist() == [2.5, 2.0, 1.0]
    assert combine([('add', 1.0, a, None), ('max', 1.0, b, known)], shape).ravel().tolist() \
        == [5.0, 2.0, 3.0]
    assert combine([('add', 1.0, a, None), ('add', 1.0, b, known)], shape).ravel().tolist() \
        == [6.0, 2.0, 5.0]
    assert combine([], shape).ravel().tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ConfigError, match='rule'):
        combine([('min', 1.0, a, None)], shape)
    with pytest.raises(ConfigError, match='shape'):
        combine([('add', 1.0, a, None)], (4, 1, 1))


# -- presets are the paper's modes, bit for bit ---------------------------------------------
@pytest.mark.parametrize('mode', ['occ', 'occ_sdf'])
def test_presets_equal_eq6_and_eq7_exactly(scene, mode):
    grid = scene.grid
    H = _blob(grid, [0.3, 0.8, 0.3], seed=1)
    occ = occ_layer(H)
    occupied = H >= 1
    sdfH = sdf_layer(signed_distance(occupied, grid.resolution), occupied_any=True,
                     units=DEFAULT_SDF_UNITS)
    obs = obstacle_layer(scene.obstacles, grid)
    human = occ if mode == 'occ' else pencost_layer(occ, sdfH)
    by_mode = build_cost_layers(H, grid, scene.obstacles, CostLayerOptions(mode=mode))
    by_list = build_cost_layers(H, grid, scene.obstacles,
                                CostLayerOptions(layers=list(PRESETS[mode])))
    for layers in (by_mode, by_list):
        assert np.array_equal(layers.cost, np.add(human, obs))   # exactly, not approx
        assert layers.mode == mode and layers.layers == ','.join(PRESETS[mode])
    assert np.array_equal(by_mode.preset_map('occ').values, np.add(occ, obs))
    assert np.array_equal(by_mode.preset_map('occ_sdf').values,
                          np.add(pencost_layer(occ, sdfH), obs))


def test_planner_maps_from_layers_are_the_presets(scene):
    H = _blob(scene.grid, [0.3, 0.8, 0.3], seed=2)
    layers = build_cost_layers(H, scene.grid, scene.obstacles)
    planner = Planner.from_scene(scene)
    plan_map, metric = planner.select_maps(layers, 'occ')
    assert np.array_equal(plan_map.values, layers.occ + layers.obstacle)
    assert np.array_equal(metric.values, layers.pencost + layers.obstacle)
    plan_map, metric = planner.select_maps(layers, 'occ_sdf')
    assert plan_map is metric and np.array_equal(plan_map.values, layers.cost)


# -- the layers list -------------------------------------------------------------------------
def test_parse_layers_forms_and_labels():
    assert [s.name for s in parse_layers(None, 'occ')] == ['occupancy', 'obstacles']
    assert [s.name for s in parse_layers('occ_sdf')] == ['penetration', 'obstacles']
    assert [s.name for s in parse_layers(['occ'])] == ['occupancy', 'obstacles']
    specs = parse_layers(' penetration , obstacles:max , keepout:overwrite:0.5 ')
    assert [(s.name, s.rule, s.weight) for s in specs] == [
        ('penetration', None, 1.0), ('obstacles', 'max', 1.0), ('keepout', 'overwrite', 0.5)]
    assert layers_label(specs) == 'penetration,obstacles:max,keepout:overwrite:0.5'
    assert preset_of(specs) is None
    assert preset_of(parse_layers(['penetration:add', 'obstacles'])) == 'occ_sdf'
    mapped = parse_layers([{'name': 'distance', 'rule': 'max', 'weight': 2}, 'obstacles'])
    assert (mapped[0].rule, mapped[0].weight) == ('max', 2.0)
    assert {'occupancy', 'distance', 'penetration', 'obstacles', 'keepout'} \
        <= set(available_layers())


@pytest.mark.parametrize('bad, words', [
    ('penetration,nosuch', "unknown cost layer 'nosuch'; available: distance, keepout"),
    ('penetration:min', 'rule must be one of'),
    ('penetration:add:heavy', "weight 'heavy' is not a number"),
    ('penetration:add:nan', 'finite'),
    ('obstacles,obstacles', 'obstacles listed twice'),
    ('a:b:c:d', 'name[:rule[:weight]]'),
    ([{'rule': 'add'}], 'needs name'),
    ([{'name': 'keepout', 'colour': 'red'}], "unknown options ['colour']"),
    ([{'name': 'keepout', 'cost': 'high'}], 'cost must be a finite number'),
])
def test_bad_layer_lists_are_config_errors(bad, words):
    with pytest.raises(ConfigError) as info:
        LayeredCostmap(VoxelGrid([0, 0, 0], 0.1, (2, 2, 2)), CostLayerOptions(layers=bad))
    assert words in str(info.value)


def test_custom_list_overrides_mode_and_is_labelled(scene):
    H = _blob(scene.grid, [0.3, 0.8, 0.3], seed=3)
    opts = CostLayerOptions(mode='occ', layers='distance:max:0.5,obstacles')
    layers = build_cost_layers(H, scene.grid, scene.obstacles, opts)
    assert layers.mode == 'custom' and layers.layers == 'distance:max:0.5,obstacles'
    np.testing.assert_array_equal(layers.cost, np.maximum(0.0, 0.5 * layers.sdfH)
                                  + layers.obstacle)
    # options without a list follow their mode, also through dataclasses.replace
    plain = CostLayerOptions()
    assert plain.layers == () and [x.name for x in plain.specs] == list(PRESETS['occ_sdf'])
    assert [x.name for x in dataclasses.replace(plain, mode='occ').specs] == list(PRESETS['occ'])


# -- currency: a layer that is current is not recomputed -------------------------------------
def test_only_stale_layers_update(scene):
    layered = LayeredCostmap(scene.grid, CostLayerOptions(mode='occ_sdf'), scene.obstacles)
    assert not layered.is_current()
    pen, obs = layered.layers
    layered.update(H=_blob(scene.grid, [0.3, 0.8, 0.3], seed=4))
    assert layered.is_current() and layered.last_updated == ('penetration', 'obstacles')
    first = layered.cost.copy()
    H2 = _blob(scene.grid, [0.0, 0.9, 0.4], seed=5)
    layered.update(H=H2)                       # new H: only the human layer is stale
    assert layered.last_updated == ('penetration',)
    assert (pen.updates, obs.updates) == (2, 1)
    assert not np.array_equal(layered.cost, first)
    layered.update()                           # nothing changed: nothing recomputed
    assert layered.last_updated == () and pen.updates == 2
    want = build_cost_layers(H2, scene.grid, scene.obstacles).cost
    assert np.array_equal(layered.cost, want)
    layered.update(obstacles=ObstacleSet())    # the obstacles change: only they are stale
    assert layered.last_updated == ('obstacles',)
    assert np.array_equal(layered.cost, layered.context.pencost())
    assert layered.context.obstacle().sum() == 0


# -- the example layer: keep-out boxes drawn in the scene ------------------------------------
def _keepout_scene(tmp_path, keepout):
    with open(Scene.load().source) as fh:
        base = yaml.safe_load(fh)
    base['scene']['keepout'] = keepout
    path = tmp_path / 'scene.yaml'
    path.write_text(yaml.safe_dump(base))
    return path


BOX = {'name': 'tray', 'center': [0.5, -0.2, 0.1], 'size': [0.2, 0.2, 0.2]}


def test_keepout_from_scene_max_and_overwrite(tmp_path):
    scene = Scene.load(_keepout_scene(tmp_path, [BOX, dict(BOX, name='hot', cost=5.0,
                                                           center=[0.0, 0.9, 0.5])]))
    assert [kb.box.name for kb in scene.keepout] == ['tray', 'hot']
    grid, H = scene.grid, _blob(scene.grid, [0.5, -0.2, 0.1], seed=6)
    assert isinstance(scene.keepout[0], KeepOutBox) and scene.keepout[1].cost == 5.0
    inside = scene.keepout[0].box.contains(grid.centers())
    hot = scene.keepout[1].box.contains(grid.centers())
    assert inside.sum() == 8 ** 3 and hot.sum() == 8 ** 3
    base = build_cost_layers(H, grid, scene.obstacles).cost
    maxed = build_cost_layers(H, grid, scene.obstacles,
                              CostLayerOptions(layers='penetration,obstacles,keepout'),
                              keepout=scene.keepout)
    assert maxed.mode == 'custom'
    np.testing.assert_array_equal(maxed.cost[inside], np.maximum(base[inside], 2.0))
    np.testing.assert_array_equal(maxed.cost[hot], np.maximum(base[hot], 5.0))
    outside = ~(inside | hot)
    np.testing.assert_array_equal(maxed.cost[outside], base[outside])
    assert maxed.extra['keepout'][inside].tolist() == [2.0] * inside.sum()
    opts = CostLayerOptions(layers='penetration,obstacles,keepout:overwrite:0.5')
    over = build_cost_layers(H, grid, scene.obstacles, opts, keepout=scene.keepout)
    np.testing.assert_array_equal(over.cost[inside], 1.0)
    np.testing.assert_array_equal(over.cost[hot], 2.5)
    np.testing.assert_array_equal(over.cost[outside], base[outside])
    # COST.npz keeps the layer list and the extra layer
    path = save_cost_layers(tmp_path / 'COST.npz', over)
    back = load_cost_layers(path)
    assert (back.mode, back.layers) == ('custom', 'penetration,obstacles,keepout:overwrite:0.5')
    np.testing.assert_array_equal(back.extra['keepout'], over.extra['keepout'])
    np.testing.assert_array_equal(back.preset_map('occ_sdf').values, base)


def test_keepout_boxes_in_the_layer_entry(scene):
    spec = [{'name': 'keepout', 'cost': 3.0, 'boxes': [BOX]}, 'obstacles']
    layers = build_cost_layers(np.zeros(scene.grid.shape, np.int64), scene.grid,
                               scene.obstacles, CostLayerOptions(layers=spec))
    mask = (np.abs(scene.grid.centers() - BOX['center']) <= 0.1).all(-1)
    np.testing.assert_array_equal(layers.cost[mask], 3.0 + layers.obstacle[mask])
    assert layers.cost[~mask].max() <= 1.0


@pytest.mark.parametrize('keepout, words', [
    ([{'name': 'x', 'center': [0, 0, 0], 'size': [0.1, 0.1, 0.1], 'colour': 1}],
     "scene.keepout: keep-out box 0: unknown keys ['colour']"),
    ([{'name': 'x', 'center': [0, 0, 0]}], 'lacks size'),
    ([{'name': 'x', 'center': [0, 0, 0], 'size': [0.1, -1, 0.1]}], 'size must be > 0'),
    ({'name': 'x'}, 'must be a list'),
])
def test_scene_keepout_schema(tmp_path, keepout, words):
    with pytest.raises(ConfigError) as info:
        Scene.load(_keepout_scene(tmp_path, keepout))
    assert words in str(info.value)


# -- adding a layer: one module + one entry --------------------------------------------------
def test_a_layer_from_another_module_plugs_in(tmp_path, monkeypatch, scene, request):
    (tmp_path / 'my_cell_layers.py').write_text(textwrap.dedent('''
        import numpy as np
        from hacoll_ros.core.maps.layers import Layer, register

        @register
        class FloorLayer(Layer):
            """Cost 1 below z = 0.1 m."""
            name = 'floor_band'
            default_rule = 'max'
            inputs = ()
            options = ('height',)

            def configure(self, options):
                self.height = float(options.get('height', 0.1))

            def compute(self, ctx):
                return (ctx.grid.centers()[..., 2] < self.height).astype(float)
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, 'my_cell_layers', raising=False)
    # the registration lasts for this test only: later tests list the package's layers alone
    import hacoll_ros.core.maps.layers as layers_pkg
    request.addfinalizer(lambda: layers_pkg._REGISTRY.pop('floor_band', None))
    with pytest.raises(ConfigError, match="unknown cost layer 'floor_band'"):
        parse_layers('floor_band')
    spec = ['penetration', 'obstacles',
            {'name': 'floor_band', 'module': 'my_cell_layers', 'height': 0.0}]
    layered = LayeredCostmap(scene.grid, CostLayerOptions(layers=spec), scene.obstacles)
    cost = layered.update(H=np.zeros(scene.grid.shape, np.int64))
    low = scene.grid.centers()[..., 2] < 0.0
    assert np.all(cost[low] >= 1.0) and layer_class('floor_band').default_rule == 'max'
    np.testing.assert_array_equal(cost[~low], layered.context.obstacle()[~low])
