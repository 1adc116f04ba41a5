"""The closed-loop experiment (issue 11 §4): a person reaching into the path, monitoring on/off.

A synthetic trial (the test support's standing person, 30 frames/s) stands 0.75 m beyond a
point 70 % along the planned motion of the bundled scene's ``a_to_b`` and reaches there with
the right hand when the arm is 30 % along, holds, and withdraws. The arm executes in the mock
controller's core; with monitoring the node's decision flow
(:class:`~hacoll_ros.core.execution.execution_supervisor.ExecutionSupervisor`) replans or stops.
"""

import dataclasses
import math

import numpy as np
import pytest

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.layers.live_human import segment_distances
from hacoll_ros.core.planning.planner import Planner, PlannerOptions
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.evaluation.closed_loop import (ClosedLoopOptions, ClosedLoopRun, Scenario,
                                               simulate, skeleton_frames)
from hacoll_ros.evaluation.human_replay import HumanTrack, HumanTrial
from support.people import standing_person

START = 1.0          # s into the trial when the arm starts
FPS = 30.0


def make_cell():
    """(scene, planner, task, cost map, trajectory): the bundled scene's a_to_b at 1 rad/s."""
    scene = Scene.load(None)
    # an arm that can stop for a hand: 1 rad/s (at pi rad/s its brake is longer than the
    # protective distance; test_monitoring over DDS uses the same limit)
    base = PlannerOptions()
    planner = Planner.from_scene(scene, dataclasses.replace(
        base, timing=dataclasses.replace(base.timing, max_velocity=1.0)))
    task = scene.tasks['a_to_b']
    cost_map = CostMap(scene.grid, np.full(scene.grid.shape, 0.5))
    plan = planner.plan(task.start, task.goal, method='occ', cost_map=cost_map,
                        rng=np.random.default_rng(3))
    assert plan.success, plan.reason
    return scene, planner, task, cost_map, plan.trajectory


@pytest.fixture(scope='module')
def cell():
    return make_cell()


def _trial(robot, traj, reach_at=0.3, target_at=0.7, reach_time=0.5, hold=1.5,
           duration=12.0, name='synthetic/reach'):
    """The reaching person; times s from the trial start, the arm starting at START."""
    q = traj.sample(np.array([target_at * traj.duration]))[0][0]
    target = robot.ee_position(q)
    out = target[:2] / np.linalg.norm(target[:2])
    feet = np.r_[target[:2] + 0.75 * out, target[2] - 1.2]
    t0 = START + reach_at * traj.duration
    times = np.arange(0.0, duration, 1.0 / FPS)
    rel = times - t0
    reach = np.where(rel < reach_time + hold, np.clip(rel / reach_time, 0.0, 1.0),
                     np.clip(1.0 - (rel - reach_time - hold) / reach_time, 0.0, 1.0))
    skel = np.stack([standing_person(feet, target, target, float(r)) for r in reach])
    model = BodyModel.default()
    a, b, radius = model.cylinders(skel)
    track = HumanTrack(1, times, a, b, radius, hold=True, skeletons=skel)
    trial = HumanTrial(name, float(times[-1]), (track,), frames=len(times))
    return trial, t0 + reach_time + hold + reach_time


def _run(cell, monitor, trial, **changes) -> ClosedLoopRun:
    scene, planner, task, cost_map, traj = cell
    opts = ClosedLoopOptions(**changes)
    return simulate(Scenario('reach', trial, START), traj, task.goal, planner, 'occ', cost_map,
                    monitor, opts)


@pytest.fixture(scope='module')
def runs(cell):
    trial, withdrawn = _trial(cell[1].robot, cell[4])
    return trial, withdrawn, _run(cell, True, trial), _run(cell, False, trial)


def test_monitoring_keeps_the_separation_and_reaches_the_goal_after_the_withdrawal(cell, runs):
    trial, withdrawn, on, _ = runs
    assert on.reached, on.outcome
    assert on.replans + on.pauses >= 1, on.events
    assert on.min_separation >= on.separation_distance, (on.min_separation, on.events)
    assert on.success
    # the arm got to the goal only after the hand was back
    assert START + on.completion_time > withdrawn, (on.completion_time, on.events)
    assert np.max(np.abs(on.states[-1] - cell[2].goal)) <= 0.01
    assert on.rejected == 0          # every replacement was taken by the controller core


def test_without_monitoring_the_same_reach_intrudes(runs):
    _, _, _, off = runs
    assert off.reached and off.replans == 0 and off.pauses == 0
    assert off.min_separation < off.separation_distance, off.min_separation
    assert not off.success


def test_reported_minimum_equals_a_brute_force_recomputation(cell, runs):
    trial, _, on, off = runs
    robot = cell[1].robot
    model = BodyModel.default()
    track = trial.tracks[0]
    for run in (on, off):
        assert len(run.times) == len(run.states) > 100
        best = math.inf
        for t, q in zip(run.times[::3], run.states[::3]):
            ts = t + START
            i = min(int(np.searchsorted(track.times, ts, side='right')) - 1, len(track.times) - 2)
            w = min(max((ts - track.times[i]) / (track.times[i + 1] - track.times[i]), 0.0), 1.0)
            a, b, r = model.cylinders(track.skeletons[i:i + 2])
            a_t = a[0] * (1 - w) + a[1] * w
            b_t = b[0] * (1 - w) + b[1] * w
            pts = robot.sample_points(q[None])[0]
            d = segment_distances(pts, a_t, b_t) - robot.point_radii[:, None] - r[None, :]
            best = min(best, float(d.min()))
        # every third state: the reported minimum is at most the subsampled one, and close
        assert run.min_separation <= best + 1e-9
        assert best - run.min_separation < 0.02, (best, run.min_separation)
        # and at the reported instant it is exact
        k = int(np.argmin(run.separation))
        assert run.separation[k] == pytest.approx(run.min_separation)
        assert run.time_of_min == pytest.approx(run.times[k])


def test_completion_is_later_with_an_intervention_than_without_an_intruder(cell, runs):
    _, _, on, off = runs
    far, _ = _trial(cell[1].robot, cell[4], reach_at=50.0, name='synthetic/away')
    clear = _run(cell, True, far)
    assert clear.reached and clear.replans == 0 and clear.pauses == 0, clear.events
    assert clear.completion_time == pytest.approx(cell[4].duration, abs=0.05)
    assert off.completion_time == pytest.approx(clear.completion_time, abs=0.02)
    assert on.completion_time > clear.completion_time + 0.5


def _jittery_person(robot, traj, stand_off, jitter=0.015, duration=8.0):
    """A person standing still ``stand_off`` m beyond the path's middle, tracked with jitter."""
    q = traj.sample(np.array([0.5 * traj.duration]))[0][0]
    target = robot.ee_position(q)
    out = target[:2] / np.linalg.norm(target[:2])
    feet = np.r_[target[:2] + stand_off * out, target[2] - 1.2]
    times = np.arange(0.0, duration, 1.0 / FPS)
    still = standing_person(feet, target)
    skel = still[None] + np.random.default_rng(7).normal(0.0, jitter,
                                                         (len(times),) + still.shape)
    a, b, radius = BodyModel.default().cylinders(skel)
    track = HumanTrack(1, times, a, b, radius, hold=True, skeletons=skel)
    return HumanTrial('synthetic/jitter', float(times[-1]), (track,), frames=len(times))


def test_tracking_jitter_is_not_read_as_speed_and_the_arm_replans_around_a_still_person(cell):
    """
    A person standing still beside the path, tracked with 1.5 cm of jitter per coordinate.

    Between two frames at 30 Hz the jitter reads as the 2 m/s cap and inflates the protective
    distance by more than a metre: the arm stops and waits until the person leaves. Measured
    over ``speed_window`` (0.2 s, the default) it is ~0.3 m/s: 0.7 m away the arm passes
    without a stop; 0.5 m away it replans around the person without a pause.
    """
    robot, traj = cell[1].robot, cell[4]
    far = _jittery_person(robot, traj, 0.7)
    jumpy = _run(cell, True, far, speed_window=0.0)
    assert jumpy.pauses >= 1 and jumpy.completion_time > far.duration - START, jumpy.events
    calm = _run(cell, True, far)
    assert ClosedLoopOptions().speed_window == 0.2
    assert calm.success and calm.replans == 0 and calm.pauses == 0, calm.events
    assert calm.completion_time == pytest.approx(traj.duration, abs=0.05)
    near = _run(cell, True, _jittery_person(robot, traj, 0.5))
    assert near.success and near.replans >= 1 and near.pauses == 0, near.events
    assert near.events[0]['state'] == 'replanned'
    assert near.min_separation_moving >= near.separation_distance
    assert near.completion_time < jumpy.completion_time - 3.0
    assert near.rejected == 0
    with pytest.raises(ConfigError, match='speed_window'):
        ClosedLoopOptions(speed_window=-0.1)


def test_opt_in_retreat_moves_the_arm_away_from_a_person_who_reaches_for_it(cell):
    """
    A hand reaching (1.5 s) for the point 40 % along the path, the arm 10 % along.

    Default (ISO/TS 15066's protective stop): the arm holds inside the protective distance
    and the hand reaches it (overlap). ``retreat: true``: the stop replans away from inside
    the protective distance, which keeps a larger gap here; the arm then moves while the
    person is inside it (in other reaches of this kind it came within C while moving: the
    README's measurement).
    """
    trial, _ = _trial(cell[1].robot, cell[4], reach_at=0.1, target_at=0.4, reach_time=1.5,
                      hold=6.0, duration=14.0, name='synthetic/grab')
    held = _run(cell, True, trial)
    assert held.min_separation_moving >= held.separation_distance
    assert not held.success and held.min_separation < 0.02, held.min_separation
    away = _run(cell, True, trial, retreat=True)
    assert away.min_separation > held.min_separation + 0.02
    retreats = [e for e in away.events if e['state'] == 'replanned' and e['margin'] < 0]
    assert len(retreats) > len([e for e in held.events if e['state'] == 'replanned'])
    assert away.rejected == 0
    with pytest.raises(ConfigError, match='retreat'):
        ClosedLoopOptions(retreat=1)


def test_measured_replan_time_cancels_a_plan_past_the_node_budget(cell, runs):
    """
    replan_time measured: a 1 ms replan_budget cancels every replan: the arm stays stopped.

    With a small speed term (max_human_speed 0.05 m/s) the stop comes to rest outside the
    protective distance, so the replan gets past its start check and runs into the budget.
    """
    run = _run(cell, True, runs[0], replan_time='measured', replan_budget=0.001,
               max_human_speed=0.05)
    assert run.replans == 0 and run.pauses >= 1, run.events
    assert 'canceled at the budget 1 ms' in run.events[0]['reason'], run.events[0]
    assert run.plan_times_ms and run.plan_times_ms[0] > 1.0


def test_frames_and_options(cell, runs):
    trial = runs[0]
    frames = skeleton_frames(trial)
    assert len(frames) == len(trial.tracks[0].times)
    assert all(t1 > t0 for (t0, _), (t1, _) in zip(frames, frames[1:]))
    with pytest.raises(ConfigError, match='replan_time'):
        ClosedLoopOptions(replan_time='fast')
    with pytest.raises(ConfigError, match='unknown option'):
        ClosedLoopOptions.from_dict({'trails': 2})
    with pytest.raises(ConfigError, match='separation_distance'):
        ClosedLoopOptions(separation_distance=-1.0)
