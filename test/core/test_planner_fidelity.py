"""Planner fidelity (issue 16): path length, clearance and trajcost ordering on a small map.

The conditions of the bundled tasks, on a synthetic region (the hands at the short-string work
centre, the forearms towards the person) with the bundled planner options: STOMP Occ at most
1.2x and Occ+SDF at most 1.7x the RRT baseline's end-effector path, Occ keeping the arm's
volume out of H > 0 and Occ+SDF at least 5 cm from it, and trajcost RRT > Occ > Occ+SDF in the
Occ+SDF map. In metres (the default before issue 16) and with a free outside, Occ+SDF swung
the arm out of the grid.
"""

import numpy as np
import pytest

from hacoll_ros.core.planning import metrics
from hacoll_ros.core.maps.cost_layers import build_cost_layers, CostLayerOptions
from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.maps.scene import default_config_dir, Scene

SEEDS = (0, 1, 2)


@pytest.fixture(scope='module')
def setup():
    scene = Scene.load()
    c = scene.grid.centers()
    H = np.zeros(scene.grid.shape)
    for centre, r in (([0.22, 0.40, 0.10], 0.08), ([0.25, 0.75, 0.25], 0.12)):
        d = np.linalg.norm(c - np.asarray(centre), axis=-1)
        H += 300.0 * np.exp(-0.5 * (d / r) ** 2) * (d < 1.6 * r)
    H = np.floor(H).astype(np.int64)
    layers = build_cost_layers(H, scene.grid, scene.obstacles)
    planner = Planner.from_scene(scene, PlannerOptions.load(default_config_dir()
                                                            / 'planner.yaml'))
    task = scene.tasks['a_to_b']
    runs = {m: [planner.plan(task.start, task.goal, method=m, cost_map=layers, rng=k)
                for k in SEEDS] for m in ('rrt', 'occ', 'occ_sdf')}
    return scene, H, layers, planner, task, runs


def test_lengths_clearances_and_the_trajcost_ordering(setup):
    scene, _, layers, planner, _, runs = setup
    assert all(r.success for rs in runs.values() for r in rs)
    length = {m: np.mean([r.trajlen for r in rs]) for m, rs in runs.items()}
    clearance = {m: min(metrics.volume_clearance(r.trajectory, planner.robot, layers.sdf,
                                                 scene.grid) for r in rs)
                 for m, rs in runs.items()}
    cost = {m: np.mean([r.trajcost for r in rs]) for m, rs in runs.items()}
    assert clearance['rrt'] < 0                       # the baseline crosses the region
    assert length['occ'] <= 1.2 * length['rrt'], length
    assert length['occ_sdf'] <= 1.7 * length['rrt'], length
    assert clearance['occ'] >= 0.0 and clearance['occ_sdf'] >= 0.05, clearance
    assert cost['rrt'] > cost['occ'] > cost['occ_sdf'], cost


def test_metres_and_a_free_outside_swing_the_arm_wide(setup):
    """The cost before issue 16: the sdf in metres and the map's minimum outside the grid."""
    scene, H, _, planner, task, runs = setup
    old = build_cost_layers(H, scene.grid, scene.obstacles, CostLayerOptions(sdf_units='m'))
    free_outside = CostMap(scene.grid, old.cost, outside='min')
    res = planner.plan(task.start, task.goal, method='occ_sdf', cost_map=free_outside, rng=0)
    assert res.success
    assert res.trajlen > 1.15 * max(r.trajlen for r in runs['occ_sdf'])
