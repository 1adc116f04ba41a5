"""
The monitoring decision flow of one executing goal: check, replan, stop, resume, finish.

This is ``stomp_planner``'s loop over a monitored execution (issue 11 §3) without ROS, so that
the node and the closed-loop evaluation (:mod:`hacoll_ros.evaluation.closed_loop`) run the
same decisions. The caller owns the clock, the controller and the live bodies and hands them
in as callables; :meth:`ExecutionSupervisor.step` is called on every wake-up (a joint state
or a skeleton frame) with the latest measured joint state:

1. past ``trajectory duration + timeout`` (from the last trajectory sent): failed,
   ``execution_timeout``;
2. no joint state, or one older than the last send by more than 1 s: wait;
3. the progress along the running trajectory (:class:`ProgressTracker`); a state more than
   :data:`FOLLOW_TOLERANCE` rad off it 0.5 s after the send: when the arm still follows the
   trajectory sent before it, the controller refused the last one (a stop or continuation
   that arrived too late on a loaded machine: the JTC keeps its motion), so a stop from that
   motion is sent now (``refusal_stops``, at most :data:`MAX_REFUSAL_STOPS` per execution);
   otherwise failed, ``not_followed``;
4. the current clearance against the live bodies (the goal's ``min_separation``);
5. the measured state within ``goal_tolerance`` of the goal at the end of the motion (by the
   progress or by the time since it was sent), or of a stop (held, by the progress: at
   rest): succeeded;
6. moving: once per new skeleton version (or new trajectory), :func:`predict` the remaining
   motion (after the part of it that is a brake already under way); unsafe: send at once a
   stop that joins the running motion ``lead_time`` ahead and brakes within the joint
   limits (``stops``), then plan from where it comes to rest (at most ``replan_budget`` s);
   before the arm reaches the join, turn there onto the new plan without stopping when a
   blend fits (:func:`continue_moving`, ``replans_moving``), else continue the stop with the
   new plan (:func:`splice`; once the stop is over, the new plan alone): ``replanned``;
   without a safe plan the arm holds (``paused``); no stop within the limits: hold at once
   (``emergency_holds``). With the
   opt-in ``retreat``, a stop that rests inside a protective distance but outside the
   separation distance may replan when the new motion moves away
   (:func:`~hacoll_ros.core.execution.monitor.predict`);
7. held: at rest, with a margin of at least ``resume_margin`` (with ``retreat``: or a
   clearance of at least C + ``resume_margin``, the plan then moving away first) and at most
   one attempt per :data:`RESUME_INTERVAL` s, plan from the held state to the goal around
   the live bodies and send it (``resumed``) when it is still clear of the bodies seen after
   planning.

A cancel (:meth:`ExecutionSupervisor.cancel`) sends a stop unless the arm is at the goal.
The live bodies' protective distance projects their speed over
:func:`hacoll_ros.core.execution.monitor.protective_horizon` (the node's and the evaluation's).
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
import time
from typing import Callable

import numpy as np

from hacoll_ros.core.errors import HacollError
from hacoll_ros.core.maps.layers.live_human import BodyCapsules, FAR
from hacoll_ros.core.execution.monitor import (_prefix, continue_moving, hold_trajectory,
                                               LiveConstraint, MonitorOptions, predict,
                                               ProgressTracker, splice, state_at, stop_trajectory,
                                               within_limits)
from hacoll_ros.core.execution.ssm import (join_slope, live_constraint, protective_clearance,
                                           retime, speed_caps, SpeedCaps, SsmOptions)
from hacoll_ros.core.planning.timing import TimedTrajectory

LOG = logging.getLogger(__name__)

#: rad: a joint state this far from every point of the sent trajectory is not following it.
FOLLOW_TOLERANCE = 0.1
#: Stops sent per execution because the controller refused the trajectory sent last.
MAX_REFUSAL_STOPS = 3
#: Speed fraction by which the running motion may exceed the caps before a slower one is sent (one
#: step of :data:`~hacoll_ros.core.execution.ssm.FRACTIONS`: the caps are conservative, and the
#: exact stop check guards the arm where it is).
RATE_TOLERANCE = 0.05
#: s after a send before a speed-scaled continuation replaces it (unless the stop from the
#: arm's state would no longer keep S_p).
SETTLE_TIME = 0.15
#: s between two resume attempts of a held arm.
RESUME_INTERVAL = 0.25
#: Event names (non-final ``~/status`` states of a monitored goal).
REPLANNED, PAUSED, RESUMED = 'replanned', 'paused', 'resumed'
#: Final outcomes.
SUCCEEDED, FAILED = 'succeeded', 'failed'
#: Every counter the supervisor counts (``count(key)``): a node's ``~/stats`` ``monitor``
#: block is made from these, so that a counter added here is there from the start.
COUNTERS = ('executions', 'checks', 'intrusions', 'stops', 'emergency_holds', 'replans',
            'replans_moving', 'replan_failures', 'resume_attempts', 'resumes', 'reached',
            'execution_timeouts', 'not_followed', 'canceled_stops', 'separation_violations',
            'slowdowns', 'speedups', 'halts', 'sp_violations', 'appeared_within_sp',
            'tracking_stops', 'late_scalings', 'refusal_stops')
#: Every timing the supervisor reports (``count_ms(key, ms)``): ``last_<key>_ms``,
#: ``max_<key>_ms``.
TIMINGS = ('check', 'replan')


def at_goal(q: np.ndarray, target: np.ndarray, tolerance: float) -> bool:
    """Return True when every joint of ``q`` is within ``tolerance`` rad of ``target``."""
    return bool(np.max(np.abs(np.asarray(q, dtype=float) - np.asarray(target, dtype=float)))
                <= tolerance)


@dataclass(frozen=True)
class Outcome:
    """How a monitored execution ended: ``state`` succeeded | failed, why, failure code."""

    state: str
    reason: str = ''
    failure: str = ''


class ExecutionSupervisor:
    """
    One monitored execution (see the module docstring for the decision flow).

    Parameters
    ----------
    trajectory
        The trajectory just sent to the controller (time 0 = now).
    goal_q
        (dof,) rad, the goal.
    robot
        The arm (``sample_points``, ``point_radii``).
    limits
        (vmax, amax, lower, upper) per joint: the brakes and blends stay within them.
    options
        :class:`MonitorOptions`.
    timeout
        s after the planned end of the last trajectory sent before the goal fails.
    clock
        Monotonic time now, s (the node: ``time.monotonic``; a simulation: its time).
    stamp_ns
        The controller clock now, ns: the stamp of a replacement (its first point's time).
    plan
        ``plan(q_start, goal_q, constraint, budget)`` -> a PlanResult (``success``,
        ``trajectory``, ``failure``, ``status``, ``reason``); ``budget`` s of compute for a
        replan, None for a resume (the caller's planning timeout).
    send
        ``send(trajectory, stamp_ns)`` -> problems (empty: sent); ``stamp_ns`` None = stamp 0.
    capsules
        The live bodies now (:class:`BodyCapsules`; stale ones dropped by the caller).
    trajectory_valid
        Collision check of a timed trajectory (the planner's ``trajectory_valid``).
    event
        ``event(state, reason, separation, margin, trigger)`` for replanned / paused /
        resumed.
    count, count_ms
        Counter hooks: ``count(key)`` and ``count_ms(key, milliseconds)`` (keys of the node's
        ``~/stats`` ``monitor`` block).
    log
        ``log(level, message)`` (level ``'error'`` or ``'info'``) for what went wrong on the
        way (no stop trajectory, still paused); default this module's logger.
    separation_distance
        m, or None (no check). When the measured clearance of the arm *while it moves* (not
        at rest in a hold) fell below it, the arrival is not a success: the outcome is
        ``failed`` ``separation_violated`` (the goal was reached but the person was not
        protected), counted ``separation_violations``; ``appeared_within_sp`` instead when
        a body was first seen already within the protective separation distance S_p of the
        moving arm (no monitor could have kept it; reported with the separation at first
        sight and S_p then). A person who comes up to the held arm does not count (the
        monitor cannot move it away).
    ssm
        :class:`~hacoll_ros.core.execution.ssm.SsmOptions`: with ``enabled`` the running motion is
        slowed along its path to keep S_p and stopped only when no speed keeps it (None:
        the stop-only monitor).
    tracking
        ``tracking()`` -> None, or why the live bodies are unknown now (the tracker went
        silent): a moving arm is then stopped (``tracking_stops``) and a held one waits.

    """

    def __init__(self, trajectory: TimedTrajectory, goal_q: np.ndarray, robot, limits,
                 options: MonitorOptions, timeout: float, *, clock: Callable[[], float],
                 stamp_ns: Callable[[], int], plan: Callable, send: Callable,
                 capsules: Callable[[], BodyCapsules], trajectory_valid: Callable,
                 event: Callable | None = None, count: Callable | None = None,
                 count_ms: Callable | None = None, log: Callable | None = None,
                 separation_distance: float | None = None, ssm: SsmOptions | None = None,
                 tracking: Callable[[], str | None] | None = None) -> None:
        self.robot = robot
        self.goal_q = np.asarray(goal_q, dtype=float)
        self.limits = tuple(limits)
        self.options = options
        self.timeout = float(timeout)
        self._clock, self._stamp_ns = clock, stamp_ns
        self._plan, self._send, self._capsules = plan, send, capsules
        self._valid = trajectory_valid
        self._event = event or (lambda *args: None)
        self.counts: dict[str, int] = {}
        self._count_hook = count
        self._count_ms_hook = count_ms
        self._log = log or (lambda level, message: getattr(LOG, level)(message))
        #: The goal's execution record: replans, pauses, least measured clearance (m).
        self.execution = {'replans': 0, 'pauses': 0, 'min_separation': None,
                          'min_moving_separation': None, 'speed_fraction': 1.0,
                          'least_fraction': 1.0, 'reduced_speed_s': 0.0, 'halts': 0,
                          'appeared_within_sp': None}
        self.ssm = ssm if ssm is not None else SsmOptions(enabled=False)
        self._tracking = tracking
        self._bodies_seen: set = set()
        self._last_step = None
        self._last_raise = -1e9
        self._last_moving_replan = -1e9
        self.separation_distance = (None if separation_distance is None
                                    else float(separation_distance))
        self._seen = None
        self._last_try = 0.0
        self.js_time = clock()
        self._previous: tuple | None = None
        self._refusal_stops = 0
        self.switch(trajectory, False)
        self._count('executions')

    @property
    def ssm_on(self) -> bool:
        """Return True when the speed and separation monitor scales the motion."""
        return self.ssm.enabled

    # -- state ---------------------------------------------------------------------------
    def switch(self, traj: TimedTrajectory, held: bool, committed: float = 0.0,
               base: TimedTrajectory | None = None, mapping: tuple | None = None) -> None:
        """
        Record that ``traj`` was sent now (``held``: it is a stop).

        ``committed``: s of ``traj`` that are a brake already under way (a continued stop):
        the checks look at the motion after it (a second stop would brake the same way).
        ``base`` and ``mapping`` (times of ``traj``, the path times of ``base`` and the speed
        fractions there): ``traj`` follows ``base``'s path at those rates (a speed-scaled
        continuation); default ``traj`` is its own path at the nominal rate.
        """
        if hasattr(self, 'traj'):      # what the controller runs if it refuses ``traj``
            self._previous = (self.traj, self.held, self.committed, self.sent, self.base,
                              self.mapping, self._settled_tau, self._stops_short)
        self.traj, self.tracker, self.held = traj, ProgressTracker(traj), held
        self.committed = float(committed)
        self.sent = self._clock()
        self.deadline = self.sent + traj.duration + self.timeout
        if base is None:
            self._settled_tau = 0.0
            self._stops_short = False
            self.base = traj
            self.mapping = (traj.times, traj.times, np.r_[np.ones(len(traj.times) - 1), 0.0])
        else:
            self.base, self.mapping = base, mapping

    def path_state(self, t: float) -> tuple[float, float]:
        """Path time on :attr:`base` (s) and speed fraction at time ``t`` of the sent motion."""
        times, taus, rates = self.mapping
        return float(np.interp(t, times, taus)), float(np.interp(t, times, rates))

    def progress_now(self) -> float:
        """
        Return the trajectory time now: the matched progress plus the joint state's age.

        A joint state measured before the running trajectory was sent places the arm at its
        start at best: the age counts from the send then, not from the measurement (else the
        stop of a loaded machine, whose last state predates the send, starts ahead of the arm
        and the controller refuses it).
        """
        since = max(self.js_time, self.sent)
        return min(self.tracker.time + (self._clock() - since), self.traj.duration)

    def _count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1
        if self._count_hook is not None:
            self._count_hook(key)

    def _count_ms(self, key: str, ms: float) -> None:
        if self._count_ms_hook is not None:
            self._count_ms_hook(key, ms)

    # -- the flow ------------------------------------------------------------------------
    def cancel(self, q: np.ndarray | None) -> bool:
        """Stop a canceled goal unless the arm is at the goal; True when a stop was sent."""
        if q is not None and not at_goal(q, self.goal_q, self.options.goal_tolerance):
            if self._stop():
                self._count('canceled_stops')
                return True
        return False

    def step(self, q: np.ndarray | None, js_time: float | None, version=None,
             trigger=None) -> Outcome | None:
        """
        One wake-up: decide with the latest joint state ``q`` (rad) measured at ``js_time``.

        ``version`` identifies the live bodies' state (a new skeleton frame changes it);
        ``trigger`` is passed to the events (e.g. the skeleton's stamp). Returns the final
        :class:`Outcome`, or None while the execution goes on.
        """
        opts = self.options
        now = self._clock()
        if now > self.deadline:
            self._count('execution_timeouts')
            err = float('nan') if q is None else float(np.max(np.abs(q - self.goal_q)))
            return Outcome(FAILED, f'the arm did not reach the goal within {self.timeout} s '
                           f'after the planned end (joint error {err:.4f} rad; is the '
                           'controller running?)', 'execution_timeout')
        if q is None or js_time is None or js_time < self.sent - 1.0:
            return None
        q = np.asarray(q, dtype=float)
        self.js_time = js_time
        t_prog = self.tracker.update(q, now - self.sent)
        if self.tracker.error > FOLLOW_TOLERANCE and now - self.sent > 0.5:
            if self._refused_stop(q, now):
                return None
            self._count('not_followed')
            return Outcome(FAILED, f'the arm is {self.tracker.error:.3f} rad off the '
                           'trajectory sent last: the controller does not follow it (did it '
                           'refuse it? see its log); monitoring gave up', 'not_followed')
        caps = self._capsules()
        moving_now = not (self.held and t_prog >= self.traj.duration - 1e-6)
        self._account_speed(now, t_prog, moving_now)
        clearance, margin = FAR, FAR
        if len(caps):
            plan_caps = self.ssm.planning_capsules(caps) if self.ssm_on else caps
            c, m = plan_caps.query(self.robot.sample_points(q[None]), self.robot.point_radii)
            clearance, margin = float(c[0]), float(m[0])
            self._first_sight(caps, q, t_prog, moving_now)
            least = self.execution['min_separation']
            if least is None or clearance < least:
                self.execution['min_separation'] = round(clearance, 4)
            # moving: anything but resting at the end of a stop (the brake itself moves)
            if not (self.held and t_prog >= self.traj.duration - 1e-6):
                least = self.execution['min_moving_separation']
                if least is None or clearance < least:
                    self.execution['min_moving_separation'] = round(clearance, 4)
        # arrival: the measured state at the goal at the end of a motion, or at rest at the
        # end of a stop (a stop may come to rest at the goal: nothing is left to resume)
        if at_goal(q, self.goal_q, opts.goal_tolerance) and (
                t_prog >= self.traj.duration - 1e-6
                or (not self.held and now - self.sent >= self.traj.duration)):
            self._count('reached')
            moving = self.execution['min_moving_separation']
            if self.separation_distance is not None and moving is not None \
                    and moving < self.separation_distance - 1e-3:
                seen = self.execution['appeared_within_sp']
                if seen is not None:
                    self._count('appeared_within_sp')
                    return Outcome(FAILED, f'the goal was reached; the moving arm came within '
                                   f'{moving:.3f} m of a live body (separation_distance '
                                   f'{self.separation_distance:g} m), which appeared '
                                   f'{seen["separation"]:.3f} m from it, within the protective '
                                   f'separation distance S_p {seen["protective"]:.3f} m: no '
                                   'monitor could keep S_p', 'appeared_within_sp')
                self._count('separation_violations')
                return Outcome(FAILED, f'the goal was reached, but the moving arm came within '
                               f'{moving:.3f} m of a live body (separation_distance '
                               f'{self.separation_distance:g} m): the monitor did not keep the '
                               'protective distance; the person was not protected',
                               'separation_violated')
            return Outcome(SUCCEEDED)
        unknown = self._tracking() if self._tracking is not None else None
        if unknown:
            # a stop needs a joint state on the running motion (its first point must be where
            # the controller is); wait for one
            if not self.held and js_time >= self.sent:
                self._count('tracking_stops')
                if self._stop():
                    self.execution['pauses'] += 1
                    self._event(PAUSED, f'the live bodies are unknown ({unknown}): stopped',
                                clearance, margin, trigger)
            return None
        if not self.held and self.ssm_on:
            if self._seen == (id(self.traj), version):
                return None
            self._seen = (id(self.traj), version)
            return self._scale(caps, trigger)
        if not self.held:
            if self._seen == (id(self.traj), version):
                return None
            self._seen = (id(self.traj), version)
            t0 = time.perf_counter()
            t_now = self.progress_now()
            pred = predict(self.traj, max(t_now, self.committed), self.robot, caps,
                           opts.check_step, opts.retreat)
            self._count('checks')
            self._count_ms('check', 1e3 * (time.perf_counter() - t0))
            if pred.safe:
                return None
            self._count('intrusions')
            why = (f'predicted separation {pred.clearance:.3f} m at t = {pred.time:.2f} s '
                   'is inside the protective distance')
            # the reaction is a stop, sent at once; a replan from where it comes to rest
            # then turns it into a detour (the same brake, continued)
            if not self._stop():
                return None
            self._count('stops')
            reason = self._replan(caps)
            if reason is None:
                self.execution['replans'] += 1
                self._event(REPLANNED, why, pred.clearance, pred.margin, trigger)
                return None
            self._count('replan_failures')
            self.execution['pauses'] += 1
            self._event(PAUSED, f'{why}; no safe replan ({reason}): stopped',
                        pred.clearance, pred.margin, trigger)
            return None
        # held: resume when the arm is at rest and the way is clear (outside the passable
        # distance, where the monitor can drive a plan), or (retreat, and always with speed
        # scaling, whose plans keep the retreat rule) when the arm is clear of the separation
        # distance: the plan must then move away first, never losing margin until it is out.
        # (Measured with speed scaling before: a person standing still 0.35 m beside the
        # path's start held the halted arm there until they left; the sweep of 72 creeping
        # hands gave the same 6 runs within C as before, all one known timing.)
        clear = margin >= opts.resume_margin or (
            (opts.retreat or self.ssm_on) and clearance >= caps.separation + opts.resume_margin)
        if (t_prog < self.traj.duration - 1e-6 or not clear
                or now - self._last_try < RESUME_INTERVAL):
            return None
        self._count('resume_attempts')
        new = self._resume(q)
        self._last_try = self._clock()
        if new is not None and not self._send_motion(new, None, at_rest=True):
            self._count('resumes')
            self._event(RESUMED, 'the way is clear', clearance, margin, None)
        return None

    def _refused_stop(self, q: np.ndarray, now: float) -> bool:
        """
        Stop the motion the controller still runs when it refused the trajectory sent last.

        True when ``q`` follows the trajectory sent before the last one (within
        :data:`FOLLOW_TOLERANCE`): that motion is taken back as the running one and a stop
        from it is sent (``refusal_stops``). A JTC refuses a trajectory that takes over too
        far from its state (one that arrived after its stamp by more than ``lead_time``, as
        on a starved machine) and keeps its motion: without this the arm would go on
        unmonitored.
        """
        if self._previous is None or self._refusal_stops >= MAX_REFUSAL_STOPS:
            return False
        traj, held, committed, sent, base, mapping, settled, short = self._previous
        tracker = ProgressTracker(traj)
        tracker.update(q, now - sent, slack=1.0)
        if tracker.error > FOLLOW_TOLERANCE:
            return False
        refused = self.traj
        self.traj, self.tracker, self.held, self.committed = traj, tracker, held, committed
        self.sent, self.base, self.mapping = sent, base, mapping
        self._settled_tau, self._stops_short = settled, short
        self.deadline = max(self.deadline, sent + traj.duration + self.timeout)
        self._previous = None
        self._refusal_stops += 1
        self._count('refusal_stops')
        self._log('error', f'the controller did not take the last trajectory '
                  f'({refused.duration:.2f} s; the arm still follows the one before, '
                  f'{tracker.error:.3f} rad off it): stopping that motion')
        if held and tracker.time >= traj.duration - 1e-6:
            return True                 # it is a stop and it has come to rest: nothing to do
        if not self._stop():
            return False
        self.execution['pauses'] += 1
        return True

    def _stop(self) -> bool:
        """Send a stop from the running motion; True when it was sent."""
        t_send, stamp = self.progress_now(), self._stamp_ns()
        try:
            new = stop_trajectory(self.traj, t_send, t_send + self.options.lead_time,
                                  *self.limits)
        except HacollError as exc:
            # never keep running into the person: hold where the arm is now (abrupt: a
            # two-point trajectory at the current position)
            new = hold_trajectory(state_at(self.traj, t_send)[0], self.traj.joint_names)
            self._count('emergency_holds')
            self._log('error', f'no stop trajectory within the joint limits ({exc}): holding '
                      'the arm where it is now')
        problems = self._send(new, stamp)
        if problems:
            self._log('error', 'stop trajectory refused by the JTC check: '
                      + '; '.join(problems))
            return False
        self.switch(new, True)
        return True

    def _replan(self, caps: BodyCapsules) -> str | None:
        """
        Plan from where the stop just sent comes to rest and continue with it; None when sent.

        While the arm has not reached the join (the running motion ``lead_time`` ahead, where the
        stop starts braking), it turns there onto the new plan without stopping when one quintic
        from the join's state reaches one of the plan's first points within the limits and the
        result is safe (:func:`~hacoll_ros.core.execution.monitor.continue_moving`, counted
        ``replans_moving``). Otherwise, while the stop runs, the replacement is the rest of the
        stop followed by the new plan (:func:`~hacoll_ros.core.execution.monitor.splice`); once it
        is over, the new plan alone. Returns why nothing was sent otherwise (the arm then holds:
        ``paused``).
        """
        opts, stop = self.options, self.traj
        q_start = stop.positions[-1]
        constraint = self._constraint(caps)
        t0 = time.perf_counter()
        result = self._plan(q_start, self.goal_q, constraint, opts.replan_budget)
        self._count_ms('replan', 1e3 * (time.perf_counter() - t0))
        if not result.success:
            return f'{result.failure or result.status}: {result.reason}'
        t_send, stamp = self.progress_now(), self._stamp_ns()
        t_join = min(opts.lead_time, stop.duration)
        if t_send < t_join - 1e-3 and stop.duration > t_join + 1e-6:
            try:
                turn = continue_moving(stop, t_send, t_join, result.trajectory, *self.limits)
            except HacollError:
                turn = None
            if turn is not None and constraint.check(turn).safe and self._valid(turn) \
                    and not self._send_motion(turn, stamp):
                self._count('replans')
                self._count('replans_moving')
                return None
        if t_send < stop.duration - 0.02:
            try:
                new = splice(stop, t_send, stop.duration, result.trajectory, *self.limits)
            except HacollError as exc:
                return f'no splice: {exc}'
            committed = stop.duration - t_send      # the rest of the brake, already sent
        else:                                   # the stop is over: the arm rests at q_start
            new, stamp, committed = result.trajectory, None, 0.0
        # the brake is under way whatever is sent: what must be safe is the motion after it
        if not constraint.check(new, committed).safe or not self._valid(new):
            return 'the continued trajectory is not safe'
        problems = self._send_motion(new, stamp, committed, at_rest=stamp is None)
        if problems:
            return 'the continued trajectory would be refused: ' + '; '.join(problems)
        self._count('replans')
        return None

    def _resume(self, q: np.ndarray) -> TimedTrajectory | None:
        """Plan from the held position ``q`` to the goal around the live bodies (or None)."""
        caps = self._capsules()
        result = self._plan(q, self.goal_q, self._constraint(caps) if len(caps) else None,
                            None)
        if not result.success:
            self._log('info', f'still paused ({result.reason})')
            return None
        now_caps = self._capsules()      # the bodies may have moved while it planned
        if len(now_caps) and not self._constraint(now_caps).trajectory_ok(result.trajectory):
            return None
        return result.trajectory

    # -- speed and separation monitoring ------------------------------------------------
    def _constraint(self, caps: BodyCapsules) -> LiveConstraint:
        """
        Return the live bodies as a planning constraint.

        Stop-only: every protective distance d_p (the speed over the whole reaction and
        stop). With speed scaling: the passable distance C + Z + v_h T_r
        (:meth:`~hacoll_ros.core.execution.ssm.SsmOptions.planning_capsules`), the retreat rule
        for a start inside it (the monitor slows the arm for the rest of S_p) and, with
        ``plan_selection`` ``'arrival'``, the plan that the monitor runs to the goal soonest
        (:func:`~hacoll_ros.core.execution.ssm.live_constraint`).
        """
        if not self.ssm_on:
            return LiveConstraint(self.robot, caps, self.options)
        return live_constraint(self.robot, caps, self.options, self.ssm, self.limits)

    def _account_speed(self, now: float, t_prog: float, moving: bool) -> None:
        """Time at reduced speed and the least fraction of the motion so far."""
        _, rate = self.path_state(t_prog)
        ex = self.execution
        if self._last_step is not None and moving and t_prog < self.traj.duration - 1e-6 \
                and rate < 0.99 and not self.held:
            ex['reduced_speed_s'] = round(ex['reduced_speed_s'] + (now - self._last_step), 4)
        self._last_step = now
        if not self.held and t_prog < self.traj.duration - 1e-6:
            ex['speed_fraction'] = round(rate, 3)
            ex['least_fraction'] = round(min(ex['least_fraction'], rate), 3)
        elif self.held:
            ex['speed_fraction'] = 0.0

    def _first_sight(self, caps: BodyCapsules, q: np.ndarray, t_prog: float,
                     moving: bool) -> None:
        """Record a body first seen within S_p of the moving arm (the honest verdict)."""
        new = [i for i, b in enumerate(caps.body_ids) if b not in self._bodies_seen]
        if not new:
            return
        self._bodies_seen.update(caps.body_ids)
        if not moving or self.execution['appeared_within_sp'] is not None:
            return
        sweep = self._stop_sweep(t_prog)
        if sweep is None:
            return
        stop, pts = sweep
        travel = float(np.linalg.norm(pts - pts[0], axis=-1).max())
        for i in new:
            body = caps.body(i)
            sep = float(body.query(pts[:1], self.robot.point_radii)[0][0])
            swept = float(body.query(pts, self.robot.point_radii)[0].min())
            eff = float(protective_clearance(body, pts, self.robot.point_radii,
                                             self._sp_horizon(stop, len(pts)),
                                             self._ssm_for_checks()).min())
            floor = self._sp_floor(body)
            if eff < floor:
                # S_p as a distance from the arm now: C + Z + the body's approach during the
                # reaction and the stop (what the swept stop lacked) + the arm's own travel
                s_p = floor + (swept - eff) + travel
                _, rate = self.path_state(t_prog)
                self.execution['appeared_within_sp'] = {
                    'body_id': int(caps.body_ids[i]), 'separation': round(sep, 4),
                    'protective': round(s_p, 4), 'fraction': round(rate, 3)}
                self._log('error', f'body {caps.body_ids[i]} appeared {sep:.3f} m from the '
                          f'moving arm, within its protective separation distance S_p '
                          f'{s_p:.3f} m (the stop from now sweeps to {swept:.3f} m of it)')
                return

    def _ssm_for_checks(self) -> SsmOptions:
        return self.ssm if self.ssm_on else SsmOptions(
            reaction_time=self.options.lead_time + 0.1)

    def _scale(self, caps: BodyCapsules, trigger) -> Outcome | None:
        """
        One speed and separation check of the moving arm: slow down, speed up, or halt.

        The caps (:func:`~hacoll_ros.core.execution.ssm.speed_caps`) of the path ahead against the
        bodies now. Where the arm's rate is above the cap where it is, the exact check: does
        the stop a reaction now would send keep S_p (its swept configurations against the
        bodies inflated by their speed over the reaction and that stop)? If not, zero is the
        only safe speed: halt (the stop, then a replan from its rest, as the stop-only
        monitor; ``sp_violations`` counts these). Otherwise a continuation of the path at
        the rates the caps allow (:func:`~hacoll_ros.core.execution.ssm.retime`) is sent when the
        running one goes faster than the caps after its own smoothing (at once) or when one
        may go faster by ``rescale_threshold`` (at most every ``rescale_interval`` s). A
        continuation that must come to rest before a blocked sample first tries a replan
        from the moving join (``replans_moving``).
        """
        t0 = time.perf_counter()
        vmax, amax, lower, upper = self.limits
        t_now, stamp, clock0 = self.progress_now(), self._stamp_ns(), self._clock()
        tau_now, rate_now = self.path_state(t_now)
        base = self.base
        if tau_now >= base.duration - 1e-6:
            return None
        sc = speed_caps(base, tau_now, self.robot, caps, amax, self.ssm)
        self._count('checks')
        cap_now = float(sc.caps[0])
        why = (f'separation {float(sc.clearance.min()):.3f} m ahead, v_h '
               f'{sc.human_speed:.2f} m/s')
        if rate_now > cap_now + 1e-6 and not self._stop_keeps_sp(caps, t_now):
            self._count('sp_violations')
            self._count_ms('check', 1e3 * (time.perf_counter() - t0))
            return self._halt(caps, sc, f'{why}: the stop from speed fraction {rate_now:.2f} '
                              'would not keep the protective separation distance', trigger,
                              replan=False)
        lead = self.options.lead_time
        t_join = min(t_now + lead, self.traj.duration)
        times, taus, rates = self.mapping
        after = (times >= t_join - 1e-9) & (taus >= self._settled_tau - 1e-9)
        too_fast = bool(np.any(rates[after] > sc.caps_at(taus[after]) + RATE_TOLERANCE))
        may_raise = (not too_fast and self._clock() - self._last_raise
                     >= self.ssm.rescale_interval)
        if may_raise:
            ahead = (times >= t_join - 1e-9)
            room = sc.caps_at(taus[ahead]) - rates[ahead]
            may_raise = bool(room.size) and float(room.max()) >= self.ssm.rescale_threshold
        if not too_fast and not may_raise:
            self._count_ms('check', 1e3 * (time.perf_counter() - t0))
            return None
        if self._clock() - self.sent < SETTLE_TIME and self._stop_keeps_sp(caps, t_now):
            # the last trajectory may still be on its way and the joint states that place
            # the arm on it few: wait (the stop from here keeps S_p meanwhile)
            self._count_ms('check', 1e3 * (time.perf_counter() - t0))
            return None
        tau_join, rate_join = self.path_state(t_join)
        cand = self._continuation(t_now, t_join, tau_join, rate_join, sc)
        self._count_ms('check', 1e3 * (time.perf_counter() - t0))
        if cand is None:
            if too_fast and not self._stop_keeps_sp(caps, t_now):
                return self._halt(caps, sc, f'{why}: no slowdown along the path within the '
                                  'joint limits', trigger)
            return None         # the stop still keeps S_p: the next frame tries again
        traj, mapping, retimed = cand
        if not too_fast:        # a speed-up: only when it is one
            new_rates = mapping[2][mapping[0] >= lead - 1e-9]
            if new_rates.size == 0 or float(new_rates.mean()) <= float(
                    rates[times >= t_join - 1e-9].mean()) + 0.02:
                return None
        if self._clock() - clock0 > 0.8 * lead:
            # computed for too long (a loaded machine): its first points are already behind
            # the arm. A motion that must slow down stops when the stop from where the arm is
            # now no longer keeps S_p, else the next frame tries again (measured: beside a
            # working person a fresh-clone CI run halted the arm on one late slowdown)
            self._count('late_scalings')
            if too_fast and not self._stop_keeps_sp(caps, self.progress_now()):
                return self._halt(caps, sc, f'{why}: the slower continuation came too late',
                                  trigger, replan=False)
            return None
        problems = self._send(traj, stamp)
        if problems:
            return self._halt(caps, sc, f'{why}: the scaled continuation would be refused: '
                              + '; '.join(problems), trigger)
        if too_fast:
            self._count('slowdowns')
        else:
            self._count('speedups')
            self._last_raise = self._clock()
        was_short = self._stops_short
        self.switch(traj, False, 0.0, base, mapping)
        self._settled_tau = tau_join + retimed.smoothing
        self._stops_short = retimed.stops_short
        # the slowdown is on its way first; then a way around the person, turned onto from
        # the slowed motion without stopping
        if retimed.stops_short and self._replan_moving(caps, self.progress_now()):
            self.execution['replans'] += 1
            self._event(REPLANNED, f'{why}: the path is blocked ahead',
                        float(sc.clearance.min()),
                        float(sc.clearance.min()) - sc.required_distance(0.0), trigger)
            return None
        if retimed.stops_short and not was_short:
            self.execution['pauses'] += 1
            self._event(PAUSED, f'{why}: the path is blocked ahead; slowing to rest before it',
                        float(sc.clearance.min()),
                        float(sc.clearance.min()) - sc.required_distance(0.0), trigger)
        elif was_short and not retimed.stops_short:
            self._count('resumes')
            self._event(RESUMED, f'{why}: the path ahead is passable again',
                        float(sc.clearance.min()),
                        float(sc.clearance.min()) - sc.required_distance(0.0), trigger)
        return None

    def _send_motion(self, traj: TimedTrajectory, stamp_ns: int | None,
                     committed: float = 0.0, at_rest: bool = False) -> list[str]:
        """
        Send a new motion (a replan, a resume), speed-scaled from its start when SSM is on.

        The caps of ``traj`` from its start against the bodies now; the motion leaves at
        rate 1 (it continues the running one) or, ``at_rest``, at the cap there (its first
        velocity is zero at any rate). ``traj`` stays the base the later checks follow.
        Returns the controller's problems (empty: sent and switched to).
        """
        base, mapping, sent = traj, None, traj
        if self.ssm_on:
            caps = self._capsules()
            vmax, amax, lower, upper = self.limits
            sc = speed_caps(traj, 0.0, self.robot, caps, amax, self.ssm)
            r = retime(traj, 0.0, float(sc.caps[0]) if at_rest else 1.0, sc, vmax, amax,
                       lower, upper)
            if r is None:
                return ['no speed along it keeps the protective separation distance']
            sent = r.trajectory
            mapping = (r.trajectory.times, r.taus, r.rates)
        problems = self._send(sent, stamp_ns)
        if not problems:
            self.switch(sent, False, committed, base if mapping is not None else None,
                        mapping)
            if mapping is not None:
                self._settled_tau = r.smoothing
                self._stops_short = r.stops_short
        return problems

    def _stop_sweep(self, t_now: float):
        """Return the stop a reaction at ``t_now`` would send and its sample spheres, or None."""
        try:
            stop = stop_trajectory(self.traj, t_now, t_now + self.options.lead_time,
                                   *self.limits)
        except HacollError:
            return None
        n = max(2, int(np.ceil(stop.duration / self.options.check_step)) + 1)
        q = stop.sample(np.linspace(0.0, stop.duration, n))[0]
        return stop, self.robot.sample_points(q)

    def _sp_horizon(self, stop: TimedTrajectory, n: int | None = None):
        """
        T_r + T_s, s, of a reaction that sends ``stop`` (its join lead is in T_r).

        With ``n``: per sample of the stop's sweep (``n`` evenly in its time), the time since
        the frame the arm is there (time-resolved S_p: the person's approach up to then).
        """
        ssm = self._ssm_for_checks()
        age = ssm.reaction_time - self.options.lead_time
        if n is None:
            return age + stop.duration
        return age + np.linspace(0.0, stop.duration, n)

    def _sp_floor(self, caps: BodyCapsules) -> float:
        """C + Z, m."""
        return float(caps.separation) + self._ssm_for_checks().position_uncertainty

    def _stop_keeps_sp(self, caps: BodyCapsules, t_now: float) -> bool:
        """
        Return True when the stop sent now keeps S_p: every link beyond C + Z + v_l (T_r + T_s).

        ``v_l`` the link's approach speed towards each swept configuration
        (:func:`~hacoll_ros.core.execution.ssm.approach`: directed by default). The scalar form of
        S_p (the person's approach over the whole reaction and stop against every swept
        configuration), not the caps' time-resolved one: this check decides the halt, and the
        measured speed lags a reach that has just started (measured: a reach at 1.6 m/s from 1 m
        came to 0.025 m of the braking arm with the time-resolved form, 0.069 m with this).
        """
        sweep = self._stop_sweep(t_now)
        if sweep is None:
            return False
        stop, pts = sweep
        eff = protective_clearance(caps, pts, self.robot.point_radii,
                                   self._sp_horizon(stop), self._ssm_for_checks())
        return float(eff.min()) >= self._sp_floor(caps)

    def _continuation(self, t_now: float, t_join: float, tau_join: float, rate_join: float,
                      sc: SpeedCaps):
        """(trajectory, mapping, retimed): the running motion to the join, then the caps'."""
        vmax, amax, lower, upper = self.limits
        a_join = state_at(self.traj, t_join)[2]
        slope = join_slope(self.base, tau_join, rate_join, a_join)
        r = retime(self.base, tau_join, rate_join, sc, vmax, amax, lower, upper, slope0=slope,
                   accel0=a_join)
        if r is None:
            return None
        if t_join > t_now + 1e-6:
            times, pos, vel, acc = _prefix(self.traj, t_now, t_join)
        else:
            q0, v0, a0 = state_at(self.traj, t_now)
            times, pos, vel, acc = [0.0], [q0], [v0], [a0]
        rt = r.trajectory
        off = times[-1]
        all_t = np.r_[times, off + rt.times[1:]]
        traj = TimedTrajectory(all_t, np.vstack([pos, rt.positions[1:]]),
                               np.vstack([vel, rt.velocities[1:]]),
                               np.vstack([acc, rt.accelerations[1:]]), self.traj.joint_names)
        if not within_limits(traj.times, traj.positions, traj.velocities, traj.accelerations,
                             vmax, amax, lower, upper):
            return None
        pre = [self.path_state(t_now + t) for t in times]
        mapping = (all_t, np.r_[[p[0] for p in pre], r.taus[1:]],
                   np.r_[[p[1] for p in pre], r.rates[1:]])
        return traj, mapping, r

    def _replan_moving(self, caps: BodyCapsules, t_now: float) -> bool:
        """Plan from the join and turn onto it without stopping; True when sent."""
        now = self._clock()
        if now - self._last_moving_replan < RESUME_INTERVAL:
            return False
        self._last_moving_replan = now
        opts = self.options
        t_join = min(t_now + opts.lead_time, self.traj.duration)
        if not t_join > t_now + 1e-6:
            return False
        q_join = state_at(self.traj, t_join)[0]
        constraint = self._constraint(caps)
        t0 = time.perf_counter()
        result = self._plan(q_join, self.goal_q, constraint, opts.replan_budget)
        self._count_ms('replan', 1e3 * (time.perf_counter() - t0))
        if not result.success:
            self._count('replan_failures')
            return False
        t_send, stamp = self.progress_now(), self._stamp_ns()
        if t_send >= t_join - 1e-3:
            return False
        try:
            turn = continue_moving(self.traj, t_send, t_join, result.trajectory, *self.limits)
        except HacollError:
            return False
        if not constraint.check(turn).safe or not self._valid(turn) \
                or self._send_motion(turn, stamp):
            return False
        self._count('replans')
        self._count('replans_moving')
        return True

    def _halt(self, caps: BodyCapsules, sc: SpeedCaps, why: str, trigger,
              replan: bool = True) -> Outcome | None:
        """
        Zero is the only safe speed: the protective stop, and a hold.

        With ``replan`` (not when even the stop breaks S_p: the person is too close or too
        fast for any motion now) a replan from where the stop comes to rest continues it
        (speed-scaled, so only when some speed along it keeps S_p); without one the held
        arm resumes (a plan from where
        it rests) once it is outside C by ``resume_margin``, at most every
        :data:`RESUME_INTERVAL` s.
        """
        self._count('intrusions')
        if not self._stop():
            return None
        self._count('stops')
        self._count('halts')
        self.execution['halts'] += 1
        sep = float(sc.clearance.min())
        reason = self._replan(caps) if replan else 'the stop itself is inside S_p'
        if reason is None:
            self.execution['replans'] += 1
            self._event(REPLANNED, f'{why}: halted', sep, sep - sc.required_distance(0.0),
                        trigger)
            return None
        self._count('replan_failures')
        self.execution['pauses'] += 1
        self._event(PAUSED, f'{why}: halted; no replan ({reason})', sep,
                    sep - sc.required_distance(0.0), trigger)
        return None
