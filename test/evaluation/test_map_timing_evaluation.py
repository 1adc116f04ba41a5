"""The evaluation with the human-aware timing from the map: comparison, closed loop, options."""

import dataclasses

import numpy as np
import pytest

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.maps.cost_layers import build_cost_layers
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.planning.map_timing import MapTimingOptions
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.evaluation.closed_loop import ClosedLoopOptions, Scenario, simulate
from hacoll_ros.evaluation.experiment import EvaluationOptions, METHODS, run_evaluation
from hacoll_ros.evaluation.human_replay import HumanTrack, HumanTrial
from hacoll_ros.evaluation.report import map_timing_lines, markdown
from hacoll_ros.sim.synthetic_map import synthetic_counts
from support.people import standing_person

TRIALS = 4
HOLDOUT = 1


def test_options_default_off_and_refuse_bad_values():
    bundled = EvaluationOptions.load()
    assert bundled.map_timing_comparison is False and 'ssm_map' in bundled.closed_loop.modes
    # the old switch is the mode now
    with pytest.raises(ConfigError, match='map_timing were replaced by modes'):
        ClosedLoopOptions.from_dict({'map_timing': True})
    with pytest.raises(ConfigError, match='map_timing_comparison must be true or false'):
        EvaluationOptions(map_timing_comparison=1)
    with pytest.raises(ConfigError, match='map_timing human_speed'):
        PlannerOptions.from_dict({'map_timing': {'human_speed': -2}})   # the planner section


def test_comparison_times_the_same_plans_both_ways(bags_root):
    opts = EvaluationOptions(tasks=('short',), trials=1, holdout=HOLDOUT,
                             start_fractions=(0.3,), random_starts=0, bags_root=str(bags_root),
                             map_timing_comparison=True)
    res = run_evaluation(opts)
    task = res.tasks['short']
    assert {r.method for r in task.runs} == set(METHODS)
    for run in task.runs:
        assert run.success and run.exec_time_map > run.exec_time, run
        assert run.to_dict()['exec_time_map'] == pytest.approx(run.exec_time_map)
    lines = map_timing_lines(res)
    assert lines[0].startswith('## Human-aware timing from the map')
    assert sum(line.startswith('| short |') for line in lines) == len(METHODS)
    assert '\n'.join(lines) in markdown(res)
    # off (the default): no comparison, the same plans and durations
    plain = run_evaluation(dataclasses.replace(opts, map_timing_comparison=False))
    assert map_timing_lines(plain) == []
    for a, b in zip(plain.tasks['short'].runs, task.runs):
        assert a.exec_time == b.exec_time and np.isnan(a.exec_time_map)


def test_the_closed_loop_runs_a_map_timed_plan():
    """Mode ssm_map: a planner with map_timing on in the closed loop (a person far away)."""
    scene = Scene.load(None)
    base = PlannerOptions()
    planner = Planner.from_scene(scene, dataclasses.replace(
        base, timing=dataclasses.replace(base.timing, max_velocity=1.0),
        map_timing=MapTimingOptions(enabled=True)))
    layers = build_cost_layers(synthetic_counts(scene), scene.grid, scene.obstacles)
    task = scene.tasks['a_to_b']
    plan = planner.plan(task.start, task.goal, method='occ', cost_map=layers, rng=3)
    assert plan.success and plan.map_timing, plan.reason
    times = np.arange(0.0, plan.exec_time + 3.0, 1.0 / 30.0)
    skel = np.stack([standing_person([3.0, 3.0], [0.0, 0.0])] * len(times))
    a, b, radius = BodyModel.default().cylinders(skel)
    trial = HumanTrial('far/away', float(times[-1]),
                       (HumanTrack(1, times, a, b, radius, hold=True, skeletons=skel),),
                       frames=len(times))
    run = simulate(Scenario('far', trial, 0.0), plan.trajectory, task.goal, planner, 'occ',
                   layers, 'ssm_map', ClosedLoopOptions())
    assert run.reached and run.success and run.replans == 0, run.outcome
    assert run.mode == 'ssm_map' and run.halts == 0 and run.sp_violations == 0
    # the path timed again with the SSM headroom and the map's bound (from the plan's points,
    # a finer grid than its waypoints: within a few % of the plan's map-timed duration)
    assert run.duration == pytest.approx(plan.exec_time, rel=0.05)
    assert run.completion_time == pytest.approx(run.duration, abs=0.05)
    # ssm_map needs a planner with map_timing
    plain = Planner.from_scene(scene, dataclasses.replace(
        base, timing=dataclasses.replace(base.timing, max_velocity=1.0)))
    with pytest.raises(ConfigError, match='ssm_map'):
        simulate(Scenario('far', trial, 0.0), plan.trajectory, task.goal, plain, 'occ',
                 layers, 'ssm_map', ClosedLoopOptions())
