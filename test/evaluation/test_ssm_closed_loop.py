"""Speed and separation monitoring in the closed loop (issue 15): beside a working person.

Synthetic people (the test support's standing person, 30 frames/s with 5 mm tracking jitter; none
of them a bundled trial) beside the bundled scene's ``a_to_b`` motion of a UR5e at its full pi
rad/s. The arm executes in the mock controller's core and the node's decision flow
(:class:`~hacoll_ros.core.execution.execution_supervisor.ExecutionSupervisor`) watches it,
speed-scaled (mode ``ssm``) or stop-only (mode ``stop``). As in ``stomp_planner``, the plan sees
the person who is there when it is made (the live constraint). Ground-truth separations are the
replayed bodies' capsules against the executed joint states.
"""

import dataclasses

import numpy as np
import pytest

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.maps.layers.live_human import LiveHumans
from hacoll_ros.core.execution.monitor import LiveConstraint
from hacoll_ros.core.execution.ssm import live_constraint
from hacoll_ros.core.planning.planner import Planner
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.evaluation.closed_loop import (ClosedLoopOptions, Scenario, simulate,
                                               skeleton_frames)
from hacoll_ros.evaluation.human_replay import HumanTrack, HumanTrial
from support.people import standing_person

START = 1.0          # s into the trial when the arm starts
FPS = 30.0
JITTER = 0.005       # m, per joint coordinate and frame


@pytest.fixture(scope='module')
def cell():
    scene = Scene.load(None)
    planner = Planner.from_scene(scene)
    task = scene.tasks['a_to_b']
    cost_map = CostMap(scene.grid, np.full(scene.grid.shape, 0.5))
    straight = planner.plan(task.start, task.goal, method='occ', cost_map=cost_map,
                            rng=np.random.default_rng(3))
    assert straight.success, straight.reason
    return planner, task, cost_map, straight.trajectory


def _track(skeletons: np.ndarray, name: str) -> HumanTrial:
    times = np.arange(len(skeletons)) / FPS
    a, b, r = BodyModel.default().cylinders(skeletons)
    track = HumanTrack(1, times, a, b, r, hold=True, skeletons=skeletons)
    return HumanTrial(name, float(times[-1]), (track,), frames=len(times))


def _place(planner, traj, at: float, gap: float):
    """(work point, feet): ``gap`` m beyond the tool's point ``at`` of the way along."""
    ee = planner.robot.ee_position(traj.sample(np.array([at * traj.duration]))[0][0])
    out = ee[:2] / np.linalg.norm(ee[:2])
    work = np.r_[ee[:2] + gap * out, ee[2] - 0.1]
    return ee, work, np.r_[work[:2] + 0.45 * out, ee[2] - 1.2]


def working_person(planner, traj, gap: float, duration: float = 14.0, speed: float = 0.25,
                   seed: int = 0) -> HumanTrial:
    """A person whose right hand works in 6 cm circles at ``speed`` m/s beside the path."""
    _, work, feet = _place(planner, traj, 0.5, gap)
    rng = np.random.default_rng(seed)
    w = speed / 0.06
    frames = []
    for t in np.arange(0.0, duration, 1.0 / FPS):
        off = np.r_[0.06 * np.cos(w * t), 0.06 * np.sin(w * t), 0.03 * np.sin(0.7 * w * t)]
        frames.append(standing_person(feet, work, work + off, 1.0)
                      + rng.normal(0.0, JITTER, (32, 3)))
    return _track(np.stack(frames), f'synthetic/work_{gap:g}')


def still_person(planner, traj, at: float, gap: float, duration: float = 14.0) -> HumanTrial:
    """A person whose right hand holds still ``gap`` m beyond the tool's point ``at`` along."""
    _, work, feet = _place(planner, traj, at, gap)
    rng = np.random.default_rng(0)
    frames = np.stack([standing_person(feet, work, work, 1.0) + rng.normal(0.0, JITTER, (32, 3))
                       for _ in np.arange(0.0, duration, 1.0 / FPS)])
    return _track(frames, f'synthetic/still_{at:g}_{gap:g}')


def reaching_person(planner, traj, stand: float, reach_at: float, hand_speed: float,
                    hold: float, duration: float = 14.0, at: float = 0.6, seed: int = 1):
    """A person ``stand`` m from the path who reaches onto it at ``hand_speed`` m/s and holds."""
    ee, work, feet = _place(planner, traj, at, stand)
    rest = standing_person(feet, ee)
    distance = float(np.linalg.norm(rest[9] - ee))          # hand tip to the path
    reach_time = distance / hand_speed
    rng = np.random.default_rng(seed)
    frames = []
    for t in np.arange(0.0, duration, 1.0 / FPS):
        rel = t - reach_at
        k = (np.clip(rel / reach_time, 0.0, 1.0) if rel < reach_time + hold
             else np.clip(1.0 - (rel - reach_time - hold) / reach_time, 0.0, 1.0))
        frames.append(standing_person(feet, ee, ee, float(k))
                      + rng.normal(0.0, JITTER, (32, 3)))
    return _track(np.stack(frames), f'synthetic/reach_{stand:g}'), reach_time


def _plan_seeing(cell, trial, options, must=True, mode='ssm', start=START):
    """The plan ``stomp_planner`` makes in ``mode`` seeing the person's frames up to ``start``."""
    planner, task, cost_map, _ = cell
    vmax, amax = planner.timing.limits(planner.robot.dof)
    humans = LiveHumans(options.live_options(vmax, amax))
    for t, bodies in skeleton_frames(trial):
        if t <= start:
            humans.update(bodies, t, t)
    ssm = options.ssm_options(mode == 'ssm')
    caps = humans.capsules()
    monitor = options.monitor_options()
    if ssm.enabled:      # as stomp_planner with ssm: headroom, the passable distance
        planner = planner.with_timing(dataclasses.replace(
            planner.timing, max_acceleration=tuple((ssm.headroom * amax).tolist())))
        constraint = live_constraint(planner.robot, caps, monitor, ssm,
                                     (vmax, amax, planner.robot.limits.lower,
                                      planner.robot.limits.upper), arrival=False)
    else:                # the stop-only monitor's: every protective distance d_p
        constraint = LiveConstraint(planner.robot, caps, monitor)
    result = planner.plan(task.start, task.goal, method='occ', cost_map=cost_map,
                          rng=np.random.default_rng(3), constraint=constraint)
    if must:
        assert result.success, result.reason
    return result


def _plan_waiting(cell, trial, options, wait: float):
    """
    (plan, start): as ``stomp_planner``'s ``goal_wait`` for a way a person blocks, the plan made
    again every 0.2 s from START while it fails ``no_path``, for up to ``wait`` s.
    """
    for start in START + np.arange(0.0, wait + 1e-9, 0.2):
        result = _plan_seeing(cell, trial, options, must=False, start=float(start))
        if result.success or result.failure != 'no_path':
            break
    assert result.success, (start, result.reason)
    return result, float(start)


def _run(cell, trial, traj, mode, start=START, **changes):
    planner, task, cost_map, _ = cell
    options = ClosedLoopOptions(**changes)
    return simulate(Scenario('heldout', trial, start), traj, task.goal, planner, 'occ',
                    cost_map, mode, options)


@pytest.mark.parametrize('gap', [0.3, 0.4, 0.5])
def test_a_person_working_beside_the_path_never_stops_the_arm(cell, gap):
    """Issue 15: hands 0.3-0.5 m from the path; the goal on the first try within 1.5x."""
    trial = working_person(cell[0], cell[3], gap)
    traj = _plan_seeing(cell, trial, ClosedLoopOptions()).trajectory
    run = _run(cell, trial, traj, 'ssm')
    assert run.reached and run.outcome == 'succeeded', (run.outcome, run.events)
    assert run.pauses == 0, run.events                      # never halted
    assert run.min_separation_moving >= 0.15, run.min_separation_moving
    assert run.completion_time <= 1.5 * traj.duration, (run.completion_time, traj.duration)
    assert run.rejected == 0


def test_a_person_standing_beside_the_start_does_not_keep_the_arm_there(cell):
    """
    A person who stands still 0.35 m beside the path where it starts (the plan sees them).

    The arm sets off at full speed and the exact stop check halts it at once; the held arm,
    inside the passable distance but outside C, resumes on a plan that moves away first (the
    retreat rule of every SSM plan). Measured before, when a held arm resumed only outside
    the passable distance: held until the person left (here: never, execution_timeout);
    now 3.0 s for the 2.3 s plan.
    """
    trial = still_person(cell[0], cell[3], 0.05, 0.35)
    _reached_safely(cell, trial, _plan_seeing(cell, trial, ClosedLoopOptions()).trajectory, 2.0)


def test_a_person_standing_closer_beside_the_start_is_left_on_a_way_out_first(cell):
    """
    A person who stands still 0.3 m beside the path where it starts, 0.24 m from the arm.

    Inside the passable distance at the start, every guess heading for the goal loses margin
    at once (the retreat rule refuses it): the plans of the goal and of the held arm's resume
    begin with the way out of ``LiveConstraint.retreat_path``. Measured before: the goal's
    plan a 4.2 s detour, halted at once and held until the end (execution_timeout); now the
    2.4 s plan, halted at once, resumed 0.4 s later and at the goal in 8.8 s, the arm slowed
    beside the person who stays all along.
    """
    trial = still_person(cell[0], cell[3], 0.0, 0.3)
    plan = _plan_seeing(cell, trial, ClosedLoopOptions())
    assert {'retreat_line', 'retreat_over'} <= set(plan.candidates), plan.candidates
    _reached_safely(cell, trial, plan.trajectory, 5.0)


def _reached_safely(cell, trial, traj, within: float) -> None:
    """Run ``traj`` under SSM: succeeded, 0.15 m kept moving, within ``within`` x its duration."""
    run = _run(cell, trial, traj, 'ssm')
    assert run.reached and run.outcome == 'succeeded', (run.outcome, run.events)
    assert run.min_separation_moving >= 0.15, (run.min_separation_moving, run.events)
    assert run.completion_time <= within * traj.duration, (run.completion_time, traj.duration,
                                                           run.events)
    assert run.rejected == 0


@pytest.mark.parametrize('gap', [0.25, 0.3])
def test_speed_scaling_beats_the_stop_only_monitor_beside_a_working_person(cell, gap):
    """
    Each mode plans as its node would: close by, the stop-only one cannot start (or stops).

    (Further out, 0.4 m, both pass undisturbed; the speed-scaled plan is then slower, 2.73 s
    vs 2.33 s: it keeps acceleration headroom and a wider berth.)
    """
    trial = working_person(cell[0], cell[3], gap)
    scaled_plan = _plan_seeing(cell, trial, ClosedLoopOptions()).trajectory
    scaled = _run(cell, trial, scaled_plan, 'ssm')
    assert scaled.reached and scaled.pauses == 0, scaled.events
    stop_plan = _plan_seeing(cell, trial, ClosedLoopOptions(), must=False, mode='stop')
    if not stop_plan.success:        # the measured failure: no way out of d_p
        assert stop_plan.failure in ('start_in_live_body', 'no_path'), stop_plan.reason
        return
    stop_only = _run(cell, trial, stop_plan.trajectory, 'stop')
    assert scaled.completion_time < stop_only.completion_time, (
        scaled.completion_time, stop_only.completion_time, stop_only.events)


@pytest.mark.parametrize('reach_at, at', [
    (-0.3, 0.4), pytest.param(-1.0, 0.4, marks=pytest.mark.slow)])
def test_a_reach_into_the_path_is_waited_out_safely(cell, reach_at, at):
    """
    Issue 15: from half a metre, a reach at ~0.8 m/s held 2.5 s: protected, then reached.

    Never within 0.15 m of the moving arm and never ``separation_violated``; the goal is
    reached once the hand is back (bounded: the reach, the hold, the way back and three times
    the motion). A reach already under way when the goal comes (-1.0 s) leaves no path until
    the hand is back: the goal waits for one as the node's ``goal_wait`` does. The issue's 2x
    is not met: S_p of a hand at 0.8 m/s is over a metre with the
    arm's stop, so the reach halts the arm and it waits out the hold (README, *Speed and
    separation monitoring*, what is measured).
    """
    planner, _, _, straight = cell
    trial, reach_time = reaching_person(planner, straight, 0.5, START + reach_at, 0.8, 2.5,
                                        at=at)
    result, start = _plan_waiting(cell, trial, ClosedLoopOptions(), 2 * reach_time + 2.5)
    traj = result.trajectory
    run = _run(cell, trial, traj, 'ssm', start=start)
    assert run.reached, (run.outcome, run.events)
    assert 'separation_violated' not in run.outcome
    assert run.min_separation_moving >= 0.15, (run.min_separation_moving, run.events)
    bound = max(reach_at, 0.0) + 2 * reach_time + 2.5 + 3 * traj.duration
    waited = start - START
    assert waited + run.completion_time <= bound, (waited, run.completion_time, traj.duration,
                                                   run.events)
    assert run.rejected == 0


@pytest.mark.parametrize('reach_at, at', [(0.3, 0.4), (0.6, 0.5)])
def test_a_reach_that_starts_while_the_arm_passes_is_waited_out_safely(cell, reach_at, at):
    """
    Issue 15: the reach from half a metre at 0.8 m/s starts 0.3-0.6 s into the motion.

    Never within 0.15 m of the moving arm, no ``separation_violated``, one halt, and the arm
    moves on while the hand goes back (before the reach, the hold and the way back are over,
    then the whole motion: measured 3.5x and 3.3x of the motion). The issue's 2x is not met:
    that needs the held arm to go on beside the hand while it holds still, and a hand that
    holds still may start again (measured before the bound on that, ``approach_acceleration``:
    1.74x and 1.64x, and the creeping hand below met the arm).
    """
    planner, _, _, straight = cell
    trial, reach_time = reaching_person(planner, straight, 0.5, START + reach_at, 0.8, 2.5,
                                        at=at)
    traj = _plan_seeing(cell, trial, ClosedLoopOptions()).trajectory
    run = _run(cell, trial, traj, 'ssm')
    assert run.reached and run.outcome == 'succeeded', (run.outcome, run.events)
    assert run.failure != 'separation_violated'
    assert run.min_separation_moving >= 0.15, (run.min_separation_moving, run.events)
    assert run.halts <= 1, run.events
    bound = reach_at + 2 * reach_time + 2.5 + traj.duration
    assert run.completion_time <= bound, (run.completion_time, bound, run.events)
    assert run.rejected == 0


def creeping_person(planner, traj, reach_at: float, back: float, at: float,
                    creep: float = 0.3, stand: float = 0.5, duration: float = 20.0,
                    seed: int = 1) -> HumanTrial:
    """
    A person ``stand`` m from the path who reaches 0.8 of the way onto it (0.6 s), holds 0.8 s,
    draws the hand ``back`` (of that way) and holds 0.5 s, then creeps on at ``creep`` m/s past
    the path and stays there until 9 s, when the hand goes back (1 s).
    """
    ee, _, feet = _place(planner, traj, at, stand)
    distance = float(np.linalg.norm(standing_person(feet, ee)[9] - ee))
    t0 = START + reach_at
    t1 = t0 + 0.6 + 0.8 + 0.3 + 0.5
    knots = [(0.0, 0.0), (t0, 0.0), (t0 + 0.6, 0.8), (t0 + 1.4, 0.8), (t0 + 1.7, 0.8 - back),
             (t1, 0.8 - back), (t1 + (0.4 + back) * distance / creep, 1.2), (9.0, 1.2),
             (10.0, 0.0), (duration, 0.0)]
    ts, ks = zip(*knots)
    rng = np.random.default_rng(seed)
    frames = [standing_person(feet, ee, ee, float(np.interp(t, ts, ks)))
              + rng.normal(0.0, JITTER, (32, 3)) for t in np.arange(0.0, duration, 1.0 / FPS)]
    return _track(np.stack(frames), f'synthetic/creep_{back:g}_{at:g}')


@pytest.mark.parametrize('back, at', [(0.05, 0.5), (0.0, 0.6)])
def test_a_hand_that_holds_still_beside_the_arm_and_comes_on_again_is_kept_off(cell, back, at):
    """
    A reach halts the arm, the hand holds still close by, then creeps on at 0.3 m/s.

    The held arm does not go on beside a hand inside the passable distance, and the caps count
    a still hand's approach as one that may speed up (``approach_acceleration``). Measured
    before (0.05, 0.5): resumed 0.03 m beyond C, inside the passable distance, and the moving
    arm came within 0.147 m of the hand: ``separation_violated`` (other creeps of that sweep:
    down to 0.02 m).
    """
    planner, _, _, straight = cell
    trial = creeping_person(planner, straight, 0.3, back, at)
    traj = _plan_seeing(cell, trial, ClosedLoopOptions()).trajectory
    run = _run(cell, trial, traj, 'ssm')
    assert run.reached and run.outcome == 'succeeded', (run.outcome, run.events)
    assert run.min_separation_moving >= 0.15, (run.min_separation_moving, run.events)
    assert run.rejected == 0


@pytest.mark.parametrize('speed', [0.8, 1.2])
def test_a_person_a_metre_away_who_reaches_in_is_still_protected(cell, speed):
    """As the stop-only monitor: a reach from 1.3 m onto the path ahead keeps 0.15 m."""
    planner, _, _, straight = cell
    trial, _ = reaching_person(planner, straight, 1.3, START + 0.1, speed, 1.5, at=0.7)
    for mode in ('ssm', 'stop'):
        run = _run(cell, trial, straight, mode)
        assert run.reached, (mode, run.outcome)
        assert run.min_separation_moving >= 0.15, (mode, run.min_separation_moving, run.events)
