"""Speed and separation monitoring in the core: speed caps, the retimed path, the verdicts."""

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.execution.execution_supervisor import ExecutionSupervisor, FAILED, PAUSED
from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions, LiveHumans
from hacoll_ros.core.execution.monitor import MonitorOptions, within_limits
from hacoll_ros.core.planning.planner import PlanResult, STATUS_FAILED
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.execution.ssm import (approach, closing, FRACTIONS, join_slope,
                                           live_constraint, monitored_duration, path_samples,
                                           protective_clearance, rate_profile, retime, speed_caps,
                                           SsmOptions, STANDARD_SPEED)
from hacoll_ros.core.planning.timing import time_parameterize, TimingOptions
from support.people import standing_person

START = np.array([-1.4, -1.2, 1.5, -1.87, -1.5708, 0.0])
GOAL = np.array([1.0, -1.2, 1.5, -1.87, -1.5708, 0.0])
VMAX, AMAX = np.pi, 5.0


@pytest.fixture(scope='module')
def arm():
    robot = RobotModel.from_scene(Scene.load(None))
    timing = TimingOptions(max_velocity=VMAX, max_acceleration=0.8 * AMAX)
    traj = time_parameterize(np.linspace(START, GOAL, 30), timing, robot.joint_names)
    n = robot.dof
    limits = (np.full(n, VMAX), np.full(n, AMAX), robot.limits.lower, robot.limits.upper)
    return robot, traj, limits


def _person(robot, traj, at, gap, speed):
    """Capsules of a person whose hand is ``gap`` m beyond the tool ``at`` along the path."""
    ee = robot.ee_position(traj.sample(np.array([at * traj.duration]))[0][0])
    out = ee[:2] / np.linalg.norm(ee[:2])
    hand = np.r_[ee[:2] + gap * out, ee[2]]
    feet = np.r_[hand[:2] + 0.45 * out, ee[2] - 1.2]
    humans = LiveHumans(LiveHumanOptions(separation_distance=0.15, prediction_horizon=1.0))
    humans.update({1: standing_person(feet, hand, hand, 1.0)}, 0.0, 0.0)
    humans._bodies[1].speed = speed          # the measured speed under test
    return humans.capsules()


def test_options_are_validated():
    with pytest.raises(ConfigError, match='reaction_time'):
        SsmOptions(reaction_time=0.0)
    with pytest.raises(ConfigError, match='headroom'):
        SsmOptions(headroom=1.5)
    with pytest.raises(ConfigError, match='enabled'):
        SsmOptions(enabled='yes')
    assert SsmOptions().buffer == 0.05
    with pytest.raises(ConfigError, match='human_speed'):
        SsmOptions(human_speed='fast')
    with pytest.raises(ConfigError, match='approach_floor'):
        SsmOptions(approach_floor=-0.1)
    with pytest.raises(ConfigError, match='approach_acceleration'):
        SsmOptions(approach_acceleration=-1.0)
    assert SsmOptions().human_speed == 'directed'
    with pytest.raises(ConfigError, match='plan_selection'):
        SsmOptions(plan_selection='fastest')
    assert SsmOptions().plan_selection == 'arrival'


def _moving_person(robot, traj, at, gap, velocity, dt=0.2):
    """Capsules of ``_person``'s body that moved at ``velocity`` (m/s, (3,)) for ``dt`` s."""
    ee = robot.ee_position(traj.sample(np.array([at * traj.duration]))[0][0])
    out = ee[:2] / np.linalg.norm(ee[:2])
    hand = np.r_[ee[:2] + gap * out, ee[2]]
    feet = np.r_[hand[:2] + 0.45 * out, ee[2] - 1.2]
    body = standing_person(feet, hand, hand, 1.0)
    humans = LiveHumans(LiveHumanOptions(separation_distance=0.15, prediction_horizon=1.0))
    shift = np.asarray(velocity, dtype=float) * dt
    humans.update({1: body - shift}, 0.0, 0.0)
    humans.update({1: body}, dt, dt)
    return humans.capsules(), np.r_[out, 0.0]


@pytest.mark.parametrize('toward, expect', [(1.0, 0.8), (-1.0, 0.1), (0.0, 0.1)])
def test_the_directed_speed_is_the_approach_towards_the_arm(arm, toward, expect):
    """A body at 0.8 m/s towards the arm counts 0.8; away or sideways, the floor."""
    robot, traj, limits = arm
    out = _moving_person(robot, traj, 0.5, 0.35, np.zeros(3))[1]
    side = np.cross(out, [0.0, 0.0, 1.0])
    velocity = -0.8 * toward * out if toward else 0.8 * side
    caps, out = _moving_person(robot, traj, 0.5, 0.35, velocity)
    assert caps.max_speed == pytest.approx(0.8, abs=1e-6)         # measured, undirected
    q = traj.sample(np.array([0.5 * traj.duration]))[0]
    gap, speed = approach(caps, robot.sample_points(q), robot.point_radii, SsmOptions())
    near = int(np.argmin(gap[0]))                                  # the hand's link
    assert speed[0, near] == pytest.approx(expect, abs=0.05)
    assert np.all(speed <= 0.8 + 1e-9) and np.all(speed >= 0.1 - 1e-9)
    measured = approach(caps, robot.sample_points(q), robot.point_radii,
                        SsmOptions(human_speed='measured'))[1]
    assert np.allclose(measured, 0.8)
    standard = approach(caps, robot.sample_points(q), robot.point_radii,
                        SsmOptions(human_speed='standard'))[1]
    assert np.all(standard >= STANDARD_SPEED) and np.all(standard >= speed)


def test_a_withdrawing_hand_lets_the_arm_go_faster_than_an_approaching_one(arm):
    robot, traj, limits = arm
    out = _moving_person(robot, traj, 0.5, 0.4, np.zeros(3))[1]
    towards = _moving_person(robot, traj, 0.5, 0.4, -0.8 * out)[0]
    away = _moving_person(robot, traj, 0.5, 0.4, 0.8 * out)[0]
    fast = speed_caps(traj, 0.0, robot, towards, limits[1], SsmOptions())
    slow = speed_caps(traj, 0.0, robot, away, limits[1], SsmOptions())
    undirected = speed_caps(traj, 0.0, robot, away, limits[1],
                            SsmOptions(human_speed='measured'))
    assert np.all(slow.caps >= fast.caps) and slow.caps.mean() > fast.caps.mean()
    assert np.all(undirected.caps <= fast.caps)     # without direction: at least as slow
    q = traj.sample(np.linspace(0.0, traj.duration, 20))[0]
    pts = robot.sample_points(q)
    eff_away = protective_clearance(away, pts, robot.point_radii, 1.0, SsmOptions())
    eff_in = protective_clearance(towards, pts, robot.point_radii, 1.0, SsmOptions())
    assert np.all(eff_away >= eff_in - 1e-9)


def test_a_direction_that_is_not_known_counts_the_full_measured_speed(arm):
    """A body's first frame (or a link end missing before) has no direction: its speed."""
    robot, traj, limits = arm
    caps = _person(robot, traj, 0.5, 0.35, 0.6)        # one frame: velocities unknown
    q = traj.sample(np.array([0.5 * traj.duration]))[0]
    speed = approach(caps, robot.sample_points(q), robot.point_radii, SsmOptions())[1]
    assert np.allclose(speed, 0.6)


def test_path_samples_keep_every_knot_and_the_step(arm):
    _, traj, _ = arm
    taus = path_samples(traj, 0.3)
    assert taus[0] == 0.3 and taus[-1] == traj.duration
    assert np.all(np.diff(taus) <= 0.04 + 1e-9)
    knots = traj.times[traj.times > 0.3 + 0.01]
    assert np.all(np.min(np.abs(knots[:, None] - taus[None]), axis=1) < 1e-12)


def test_the_caps_keep_s_p_with_the_arms_own_travel(arm):
    """
    Recompute each cap's condition independently: the window of path it sweeps.

    Time-resolved S_p: the arm at rate s for T_r, then braking (on average at s / 2) over
    T_s = s T_1 + 0.2 s; where it is t s after the frame it keeps C + buffer + v_h t.
    """
    robot, traj, limits = arm
    caps = _person(robot, traj, 0.5, 0.35, 0.3)
    opts = SsmOptions()
    sc = speed_caps(traj, 0.0, robot, caps, limits[1], opts)
    assert set(np.unique(sc.caps)) <= set(FRACTIONS) | {0.0}
    assert sc.caps.min() < 1.0                      # the person slows the arm somewhere
    dense = np.linspace(0.0, traj.duration, 1500)
    clear = caps.query(robot.sample_points(traj.sample(dense)[0]), robot.point_radii)[0]
    t_r = opts.reaction_time
    for k in range(0, len(sc.taus), 7):
        s = float(sc.caps[k])
        if s <= 0.0:
            continue
        t_s = s * float(sc.stop_time[k]) + 0.2
        d = dense - sc.taus[k]
        window = (d >= 0.0) & (d <= s * (t_r + 0.5 * t_s))
        t = np.minimum(np.where(d <= s * t_r, d / s, t_r + 2.0 * (d - s * t_r) / s), t_r + t_s)
        need = 0.15 + opts.buffer + 0.3 * t[window]
        # the caps are computed on samples with half a step of padding: never optimistic by
        # more than the dense sampling's own resolution
        short = float((clear[window] - need).min())
        assert short >= -0.01, (k, s, short)
        # and the scalar form's full T_r + T_s holds where the arm is at the window's start
        assert clear[window][0] >= 0.15 + opts.buffer - 0.01


def test_a_faster_person_lowers_the_caps_and_a_far_one_leaves_full_speed(arm):
    robot, traj, limits = arm
    slow = speed_caps(traj, 0.0, robot, _person(robot, traj, 0.5, 0.4, 0.1), limits[1],
                      SsmOptions())
    fast = speed_caps(traj, 0.0, robot, _person(robot, traj, 0.5, 0.4, 0.8), limits[1],
                      SsmOptions())
    far = speed_caps(traj, 0.0, robot, _person(robot, traj, 0.5, 2.5, 0.8), limits[1],
                     SsmOptions())
    assert np.all(fast.caps <= slow.caps) and fast.caps.mean() < slow.caps.mean()
    assert np.all(far.caps == 1.0)


def test_the_rate_profile_never_exceeds_a_cap_after_its_blend(arm):
    robot, traj, limits = arm
    sc = speed_caps(traj, 0.0, robot, _person(robot, traj, 0.5, 0.35, 0.3), limits[1],
                    SsmOptions())
    taus = path_samples(traj, 0.0)
    rate = rate_profile(taus, sc, 0.0, 0.6)
    assert np.all(rate <= sc.caps_at(taus) + 1e-9)
    # it falls before the lowest cap, not at it
    k = int(np.argmin(sc.caps_at(taus)))
    assert rate[max(k - 5, 0)] < 1.0


def test_the_retimed_path_is_the_same_path_within_the_limits(arm):
    robot, traj, limits = arm
    sc = speed_caps(traj, 0.2, robot, _person(robot, traj, 0.5, 0.35, 0.3), limits[1],
                    SsmOptions())
    q, v, a = traj.sample(np.array([0.2]))
    slope = join_slope(traj, 0.2, 1.0, a[0])
    r = retime(traj, 0.2, 1.0, sc, *limits, slope0=slope, accel0=a[0])
    assert r is not None
    rt = r.trajectory
    assert within_limits(rt.times, rt.positions, rt.velocities, rt.accelerations, *limits)
    assert np.allclose(rt.positions, traj.sample(r.taus)[0])     # the same path
    assert np.allclose(rt.velocities[0], v[0])                   # continues the motion
    assert rt.duration > traj.duration - 0.2                    # slower, never faster
    assert r.rates.min() < 1.0 and np.allclose(rt.velocities[-1], 0.0)


def test_a_blocked_path_comes_to_rest_before_the_person(arm):
    robot, traj, limits = arm
    caps = _person(robot, traj, 0.6, 0.05, 0.2)        # the hand on the path
    sc = speed_caps(traj, 0.0, robot, caps, limits[1], SsmOptions())
    assert sc.blocked() is not None
    r = retime(traj, 0.0, 1.0, sc, *limits)
    assert r is not None and r.stops_short
    rest = r.trajectory.positions[-1]
    clear = caps.query(robot.sample_points(rest[None]), robot.point_radii)[0][0]
    assert clear >= 0.15 and r.taus[-1] < sc.blocked()


class _Cell:
    """The supervisor with a recording controller (the arm follows what was sent)."""

    def __init__(self, arm, humans, ssm=True, tracking=None, capsules=None):
        self.robot, self.traj, self.limits = arm
        self.humans = humans
        self.clock = [0.0]
        self.sent, self.events = [], []
        self.sup = ExecutionSupervisor(
            self.traj, GOAL, self.robot, self.limits, MonitorOptions(), 2.0,
            clock=lambda: self.clock[0], stamp_ns=lambda: int(self.clock[0] * 1e9),
            plan=lambda *a: PlanResult(STATUS_FAILED, 'no plan in this test', 'no_path'),
            send=self._send, capsules=capsules or humans.capsules,
            trajectory_valid=lambda t: True,
            event=lambda *args: self.events.append(args), separation_distance=0.15,
            ssm=SsmOptions(enabled=ssm), tracking=tracking)
        self.t0 = 0.0

    def _send(self, traj, stamp):
        self.sent.append(traj)
        self.t0 = self.clock[0]
        return []

    def run(self, until, frames=None):
        out = None
        for t in np.arange(0.0, until, 0.008):
            self.clock[0] = t
            if frames is not None:
                frames(t)
            cur = self.sup.traj
            q = cur.sample(np.array([min(t - self.sup.sent, cur.duration)]))[0][0]
            out = self.sup.step(q, t, version=(self.humans.version, int(t * 30)))
            if out is not None:
                return out, t
        return out, until


def test_the_supervisor_slows_beside_a_person_and_reaches_the_goal(arm):
    robot, traj, _ = arm
    caps = _person(robot, traj, 0.5, 0.45, 0.2)        # standing there, measured 0.2 m/s
    cell = _Cell(arm, LiveHumans(), capsules=lambda: caps)
    out, t = cell.run(traj.duration * 3 + 2.0)
    assert out is not None and out.state == 'succeeded', out
    assert cell.sup.counts.get('slowdowns', 0) >= 1 and cell.sup.counts.get('halts', 0) == 0
    assert 0.0 < cell.sup.execution['least_fraction'] < 1.0
    assert cell.sup.execution['reduced_speed_s'] > 0.0
    for sent in cell.sent:
        assert within_limits(sent.times, sent.positions, sent.velocities, sent.accelerations,
                             *cell.limits)


def test_a_slowdown_computed_too_late_is_tried_again_while_the_stop_keeps_s_p(arm):
    """A loaded machine: the first slower continuation takes 0.09 s (> 0.8 lead_time)."""
    robot, traj, _ = arm
    caps = _person(robot, traj, 0.5, 0.45, 0.2)
    cell = _Cell(arm, LiveHumans(), capsules=lambda: caps)
    original, calls = cell.sup._continuation, []

    def slow(*args, **kw):
        calls.append(cell.clock[0])
        if len(calls) == 1:
            cell.clock[0] += 0.09
        return original(*args, **kw)
    cell.sup._continuation = slow
    out, _ = cell.run(traj.duration * 3 + 2.0)
    assert out is not None and out.state == 'succeeded', out
    assert cell.sup.counts['late_scalings'] == 1 and len(calls) >= 2
    assert cell.sup.counts.get('halts', 0) == 0 and cell.sup.counts['slowdowns'] >= 1


def test_a_silent_tracker_stops_the_moving_arm(arm):
    humans = LiveHumans()
    silent = {'reason': None}
    cell = _Cell(arm, humans, tracking=lambda: silent['reason'])

    def frames(t):
        if t >= 0.3:
            silent['reason'] = 'the skeleton tracker is silent'
    out, _ = cell.run(0.6, frames)
    assert out is None and cell.sup.held
    assert cell.sup.counts['tracking_stops'] == 1
    assert cell.events[0][0] == PAUSED and 'unknown' in cell.events[0][1]


def test_a_body_that_appears_within_s_p_is_reported_as_such(arm):
    """The honest verdict: a person first seen inside S_p is not the monitor's failure."""
    robot, traj, limits = arm
    humans = LiveHumans(LiveHumanOptions(separation_distance=0.15, prediction_horizon=1.0))
    q = traj.sample(np.array([0.55 * traj.duration]))[0][0]
    ee = robot.ee_position(q)
    out_dir = ee[:2] / np.linalg.norm(ee[:2])
    feet = np.r_[ee[:2] + 0.5 * out_dir, ee[2] - 1.2]
    cell = _Cell(arm, humans)

    def frames(t):
        if abs(t - 0.5 * traj.duration) < 0.004:        # appears right beside the tool
            humans.update({7: standing_person(feet, ee, ee, 1.0)}, t, t)
    # the controller refuses every replacement: the arm drives on as planned
    cell.sup._send = lambda traj_, stamp: ['refused by the test']
    out, _ = cell.run(traj.duration + 1.0, frames)
    assert out is not None and out.state == FAILED
    assert out.failure == 'appeared_within_sp', out
    seen = cell.sup.execution['appeared_within_sp']
    assert seen['body_id'] == 7 and seen['separation'] < seen['protective']


def test_the_monitored_duration_is_the_time_the_monitor_runs_a_plan(arm):
    """Issue 15: the arrival a replan beside the bodies is chosen by (live_constraint)."""
    robot, traj, limits = arm
    nobody = LiveHumans(LiveHumanOptions()).capsules()
    assert monitored_duration(traj, robot, nobody, SsmOptions(), limits) == traj.duration
    far = monitored_duration(traj, robot, _person(robot, traj, 0.5, 2.5, 0.1), SsmOptions(),
                             limits)
    assert far == pytest.approx(traj.duration, rel=0.02)
    near = monitored_duration(traj, robot, _person(robot, traj, 0.5, 0.5, 0.3), SsmOptions(),
                              limits)
    assert np.isfinite(near) and near > far                # slowed beside the person
    blocked = monitored_duration(traj, robot, _person(robot, traj, 0.6, 0.05, 0.2),
                                 SsmOptions(), limits)
    assert blocked == float('inf')                         # the hand on the path


def test_the_live_constraint_ranks_by_arrival_unless_told_the_cost(arm):
    robot, traj, limits = arm
    caps = _person(robot, traj, 0.5, 0.35, 0.3)
    monitor = MonitorOptions()
    ranked = live_constraint(robot, caps, monitor, SsmOptions(), limits)
    assert ranked.options.retreat and ranked.execution_time(traj) == pytest.approx(
        monitored_duration(traj, robot, caps, SsmOptions(), limits))
    assert len(ranked.capsules) == len(caps)
    assert float(ranked.capsules.protective.min()) > float(caps.separation)   # passable d.
    plain = live_constraint(robot, caps, monitor, SsmOptions(plan_selection='cost'), limits)
    assert plain.execution_time is None


def test_a_link_may_speed_up_its_approach_up_to_the_standard_speed():
    """closing(): v t + a t^2 / 2 until ISO/TS 15066's 1.6 m/s (or the link's own), then linear."""
    assert closing(0.2, 0.5, 0.0) == pytest.approx(0.1)
    assert closing(0.2, 0.5, 1.0) == pytest.approx(0.1 + 0.125)
    # from 0.2 m/s at 4 m/s^2 the standard speed is reached after 0.35 s
    assert closing(0.2, 1.0, 4.0) == pytest.approx(0.2 * 0.35 + 2.0 * 0.35 ** 2 + 1.6 * 0.65)
    assert closing(2.0, 0.5, 1.0) == pytest.approx(1.0)          # faster than the standard
    table = closing(np.array([[0.0], [0.5]]), np.array([0.0, 0.2, 0.4]), 1.0)
    assert table.shape == (2, 3) and np.all(np.diff(table, axis=1) > 0)


def test_a_hand_that_holds_still_beside_the_path_slows_the_arm_more_with_the_speed_up(arm):
    """
    The bound on how fast a still hand may start: without it the caps let the arm pass a hand
    that holds still at full speed, and one that then comes on is met (the closed loop's
    creeping hand, test_ssm_closed_loop).
    """
    robot, traj, limits = arm
    caps = _person(robot, traj, 0.5, 0.5, 0.0)
    amax = limits[1]
    fixed = speed_caps(traj, 0.0, robot, caps, amax, SsmOptions(approach_acceleration=0.0))
    bound = speed_caps(traj, 0.0, robot, caps, amax, SsmOptions())
    assert np.all(bound.caps <= fixed.caps)
    assert bound.caps.min() < fixed.caps.min()
    eff0 = protective_clearance(caps, robot.sample_points(traj.positions[:1]), robot.point_radii,
                                0.6, SsmOptions(approach_acceleration=0.0))
    eff1 = protective_clearance(caps, robot.sample_points(traj.positions[:1]), robot.point_radii,
                                0.6, SsmOptions())
    a_h = SsmOptions().approach_acceleration
    assert eff1[0] == pytest.approx(eff0[0] - 0.5 * a_h * 0.6 ** 2, abs=1e-6)
