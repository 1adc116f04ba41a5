"""A task's cost settings (core/maps/task_cost.py): scene parsing, checks, reaching the planner."""

import textwrap

import numpy as np
import pytest

from hacoll_ros.core.maps.cost_layers import build_cost_layers, CostLayerOptions
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.maps.task_cost import build_task_layers, TaskCost
from hacoll_ros.sim.synthetic_map import synthetic_counts

START = [-0.65, -1.31, 2.28, -2.54, -1.5708, 0.0]
GOAL = [2.05, -1.31, 2.28, -2.54, -1.5708, 0.0]


def _scene_file(tmp_path, cost: str) -> str:
    path = tmp_path / 'scene.yaml'
    path.write_text(textwrap.dedent(f'''\
        scene:
          grid: {{origin: [-0.6, -0.6, -0.2], upper: [1.0, 1.4, 1.0], resolution: 0.025}}
          keepout:
            - {{name: tray, center: [0.0, 0.45, 0.3], size: [0.3, 0.3, 0.3]}}
          tasks:
            plain: {{start: {START}, goal: {GOAL}}}
            tuned:
              start: {START}
              goal: {GOAL}
              cost: {cost}
        '''))
    return str(path)


def test_scene_task_cost_is_parsed_and_reaches_the_planner_options(tmp_path):
    text = ("{sdf_units: voxels, map_weight: 2.0, control_weight: 0.05, layers: {occ_sdf: "
            "[penetration, obstacles, 'keepout:max:3']}}")
    scene = Scene.load(_scene_file(tmp_path, text))
    assert scene.tasks['plain'].cost.empty
    cost = scene.tasks['tuned'].cost
    assert (cost.sdf_units, cost.map_weight, cost.control_weight) == ('voxels', 2.0, 0.05)
    opts = cost.planner_options(PlannerOptions())
    assert opts.map_weight == 2.0 and opts.stomp.control_cost_weight == 0.05
    assert scene.tasks['plain'].cost.planner_options(PlannerOptions()) == PlannerOptions()
    layers = build_task_layers(synthetic_counts(Scene.load()), scene.grid, scene.obstacles,
                               cost, 'occ_sdf', keepout=scene.keepout)
    assert layers.mode == 'custom' and layers.sdf_units == 'voxels'
    assert 'keepout' in layers.extra and layers.layers == 'penetration,obstacles,keepout:max:3'
    # occ has no layer list in the task: the preset, with the task's sdf units for its arrays
    occ = build_task_layers(synthetic_counts(Scene.load()), scene.grid, scene.obstacles, cost,
                            'occ')
    assert occ.mode == 'occ' and occ.sdf_units == 'voxels'


@pytest.mark.parametrize('cost, words', [
    ('{control_weight: 0}', 'control_weight must be a finite number > 0'),
    ('{map_weight: -1}', 'map_weight must be a finite number >= 0'),
    ('{sdf_units: cm}', 'sdf_units'),
    ('{layers: [penetration]}', 'must map a STOMP method'),
    ('{layers: {rrt: [penetration]}}', 'no STOMP method'),
    ('{layers: {occ_sdf: [nosuch]}}', 'unknown cost layer'),
    ('{weight: 1}', "unknown key 'scene.tasks.tuned.cost.weight'"),
])
def test_bad_task_cost_is_a_config_error_naming_file_and_key(tmp_path, cost, words):
    with pytest.raises(ConfigError, match=words) as info:
        Scene.load(_scene_file(tmp_path, cost))
    assert 'scene.yaml' in str(info.value) and 'tasks.tuned.cost' in str(info.value)


def test_merged_overrides_only_what_is_set():
    a = TaskCost(sdf_units=0.1, map_weight=2.0)
    b = a.merged(TaskCost(control_weight=0.03, layers={'occ': ['occupancy', 'obstacles']}))
    assert (b.sdf_units, b.map_weight, b.control_weight) == (0.1, 2.0, 0.03)
    assert list(b.layers) == ['occ'] and a.merged(None) is a
    assert b.to_dict()['layers'] == {'occ': 'occupancy,obstacles'}


def test_custom_cost_layers_plan_in_their_own_cost_not_the_preset():
    """Planner.select_maps used to replace a custom list by the preset arrays (issue 16)."""
    scene = Scene.load()
    H = synthetic_counts(scene)
    custom = build_cost_layers(H, scene.grid, scene.obstacles, CostLayerOptions(
        layers='penetration:add:3,obstacles'))
    planner = Planner.from_scene(scene)
    for method in ('occ', 'occ_sdf'):
        plan_map, metric = planner.select_maps(custom, method)
        np.testing.assert_array_equal(plan_map.values, custom.cost)
        np.testing.assert_array_equal(metric.values, custom.pencost + custom.obstacle)
    preset = build_cost_layers(H, scene.grid, scene.obstacles)
    plan_map, _ = planner.select_maps(preset, 'occ')
    np.testing.assert_array_equal(plan_map.values, preset.occ + preset.obstacle)
    # and the plan's STOMP cost is that of the custom map: three times the human part
    res = planner.plan(START, GOAL, method='occ_sdf', cost_map=custom, rng=0)
    assert res.success and res.trajcost < res.stomp_cost
