"""Eq. (8) over the robot's volume (issue 10, section 1): the plans keep the links' volume out."""

import dataclasses

import numpy as np
import pytest

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.maps.cost_layers import build_cost_layers
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.planning.metrics import volume_intrusion
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.maps.scene import default_config_dir, Scene
from hacoll_ros.core.human.skeleton import get_profile
from hacoll_ros.evaluation.experiment import build_task_map, split_trials
from hacoll_ros.sim.synthetic_map import synthetic_counts

SEEDS = (0, 1, 2)


@pytest.fixture(scope='module')
def scene():
    return Scene.load()


@pytest.fixture(scope='module')
def task(scene):
    return scene.tasks['a_to_b']


@pytest.fixture(scope='module')
def planners(scene):
    base = PlannerOptions.load(default_config_dir() / 'planner.yaml')
    return {s: Planner.from_scene(scene, dataclasses.replace(base, state_cost_samples=s))
            for s in ('volume', 'centres')}


def _shifted(scene, delta):
    """The scene with the person's work centres moved by ``delta`` (m)."""
    h = scene.human
    tasks = {k: dataclasses.replace(t, work_center=tuple(np.add(t.work_center, delta)))
             for k, t in h.tasks.items()}
    return dataclasses.replace(scene, human=dataclasses.replace(h, tasks=tasks))


def _depths(planner, task, H, grid, layers, method, seeds=SEEDS):
    out = []
    for seed in seeds:
        res = planner.plan(task.start, task.goal, method=method, cost_map=layers, rng=seed)
        assert res.success, res.reason
        out.append(volume_intrusion(res.trajectory, planner.robot, H, grid).depth)
    return out


def test_state_cost_samples_option():
    assert PlannerOptions().state_cost_samples == 'volume'
    opts = PlannerOptions.load(default_config_dir() / 'planner.yaml')
    assert opts.state_cost_samples == 'volume'
    assert PlannerOptions.from_dict({'state_cost_samples': 'centres'}).state_cost_samples \
        == 'centres'
    with pytest.raises(ConfigError, match='state_cost_samples'):
        PlannerOptions(state_cost_samples='surface')
    assert opts.state_cost_margin == PlannerOptions().state_cost_margin == 0.0125
    with pytest.raises(ConfigError, match='state_cost_margin'):
        PlannerOptions(state_cost_margin=-0.01)


@pytest.mark.parametrize('delta', [(0.0, 0.0, 0.0), (0.0, 0.0, 0.1)],
                         ids=['work_centres', 'work_centres_10cm_higher'])
def test_stomp_keeps_the_volume_out_of_a_synthetic_person(delta, scene, task, planners):
    sc = _shifted(scene, delta)
    H = synthetic_counts(sc)
    layers = build_cost_layers(H, scene.grid, scene.obstacles)
    # the straight line runs through the person: avoiding it is the planner's work
    line = volume_intrusion(np.stack([task.start, task.goal]), planners['volume'].robot, H,
                            scene.grid)
    assert line.depth > 0.05
    for method in ('occ', 'occ_sdf'):
        assert _depths(planners['volume'], task, H, scene.grid, layers, method) == [0.0] * 3
    # sampling the centres only lets STOMP Occ sweep the links' surface into the person
    assert max(_depths(planners['centres'], task, H, scene.grid, layers, 'occ')) > 0.01


def test_stomp_keeps_the_volume_out_of_the_bundled_short_task_map(scene, task, planners):
    train, _ = split_trials('short', 5)
    occupancy, _ = build_task_map(train, scene, BodyModel.load(None),
                                  get_profile('azure_kinect'), 'points')
    H = np.asarray(occupancy.counts)
    layers = build_cost_layers(H, scene.grid, scene.obstacles)
    for method in ('occ', 'occ_sdf'):
        assert _depths(planners['volume'], task, H, scene.grid, layers, method) == [0.0] * 3
    # centres only: the links' surface still enters the region (2-3 mm since the routes of
    # issue 16 give starts around it; over 1 cm from the lifted detours before)
    assert min(_depths(planners['centres'], task, H, scene.grid, layers, 'occ')) > 0.001
