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
   :data:`FOLLOW_TOLERANCE` rad off it 0.5 s after the send: failed, ``not_followed``;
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
   (:func:`~hacoll_ros.core.monitor.predict`);
7. held: at rest, with a margin of at least ``resume_margin`` (with ``retreat``: or a
   clearance of at least C + ``resume_margin``, the plan then moving away first) and at most
   one attempt per :data:`RESUME_INTERVAL` s, plan from the held state to the goal around
   the live bodies and send it (``resumed``) when it is still clear of the bodies seen after
   planning.

A cancel (:meth:`ExecutionSupervisor.cancel`) sends a stop unless the arm is at the goal.
The live bodies' protective distance projects their speed over
:func:`hacoll_ros.core.monitor.protective_horizon` (the node's and the evaluation's).
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
import time
from typing import Callable

import numpy as np

from hacoll_ros.core.errors import HacollError
from hacoll_ros.core.layers.live_human import BodyCapsules, FAR
from hacoll_ros.core.monitor import (continue_moving, hold_trajectory, LiveConstraint,
                                     MonitorOptions, predict, ProgressTracker, splice, state_at,
                                     stop_trajectory)
from hacoll_ros.core.timing import TimedTrajectory

LOG = logging.getLogger(__name__)

#: rad: a joint state this far from every point of the sent trajectory is not following it.
FOLLOW_TOLERANCE = 0.1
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
            'execution_timeouts', 'not_followed', 'canceled_stops', 'separation_violations')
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
        protected), counted ``separation_violations``. A person who comes up to the held
        arm does not count (the monitor cannot move it away).

    """

    def __init__(self, trajectory: TimedTrajectory, goal_q: np.ndarray, robot, limits,
                 options: MonitorOptions, timeout: float, *, clock: Callable[[], float],
                 stamp_ns: Callable[[], int], plan: Callable, send: Callable,
                 capsules: Callable[[], BodyCapsules], trajectory_valid: Callable,
                 event: Callable | None = None, count: Callable | None = None,
                 count_ms: Callable | None = None, log: Callable | None = None,
                 separation_distance: float | None = None) -> None:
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
                          'min_moving_separation': None}
        self.separation_distance = (None if separation_distance is None
                                    else float(separation_distance))
        self._seen = None
        self._last_try = 0.0
        self.js_time = clock()
        self.switch(trajectory, False)
        self._count('executions')

    # -- state ---------------------------------------------------------------------------
    def switch(self, traj: TimedTrajectory, held: bool, committed: float = 0.0) -> None:
        """
        Record that ``traj`` was sent now (``held``: it is a stop).

        ``committed``: s of ``traj`` that are a brake already under way (a continued stop):
        the checks look at the motion after it (a second stop would brake the same way).
        """
        self.traj, self.tracker, self.held = traj, ProgressTracker(traj), held
        self.committed = float(committed)
        self.sent = self._clock()
        self.deadline = self.sent + traj.duration + self.timeout

    def progress_now(self) -> float:
        """Return the trajectory time now: the matched progress plus the joint state's age."""
        return min(self.tracker.time + (self._clock() - self.js_time), self.traj.duration)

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
            self._count('not_followed')
            return Outcome(FAILED, f'the arm is {self.tracker.error:.3f} rad off the '
                           'trajectory sent last: the controller does not follow it (did it '
                           'refuse it? see its log); monitoring gave up', 'not_followed')
        caps = self._capsules()
        clearance, margin = FAR, FAR
        if len(caps):
            c, m = caps.query(self.robot.sample_points(q[None]), self.robot.point_radii)
            clearance, margin = float(c[0]), float(m[0])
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
                self._count('separation_violations')
                return Outcome(FAILED, f'the goal was reached, but the moving arm came within '
                               f'{moving:.3f} m of a live body (separation_distance '
                               f'{self.separation_distance:g} m): the person was not '
                               'protected', 'separation_violated')
            return Outcome(SUCCEEDED)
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
        # held: resume when the arm is at rest and the way is clear, or (retreat) when the
        # arm is clear of the separation distance: the plan must then move away first
        clear = margin >= opts.resume_margin or (
            opts.retreat and clearance >= caps.separation + opts.resume_margin)
        if (t_prog < self.traj.duration - 1e-6 or not clear
                or now - self._last_try < RESUME_INTERVAL):
            return None
        self._count('resume_attempts')
        new = self._resume(q)
        self._last_try = self._clock()
        if new is not None and not self._send(new, None):
            self.switch(new, False)
            self._count('resumes')
            self._event(RESUMED, 'the way is clear', clearance, margin, None)
        return None

    def _stop(self) -> bool:
        """Send a stop from the running motion; True when it was sent."""
        t_send, stamp = self.progress_now(), self._stamp_ns()
        try:
            new = stop_trajectory(self.traj, t_send, t_send + self.options.lead_time,
                                  *self.limits)
        except HacollError as exc:
            # never keep running into the person: hold where the arm is now (abrupt, as the
            # controller's own stop on an empty trajectory)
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

        While the arm has not reached the join (the running motion ``lead_time`` ahead, where
        the stop starts braking), it turns there onto the new plan without stopping when one
        quintic from the join's state reaches one of the plan's first points within the
        limits and the result is safe (:func:`~hacoll_ros.core.monitor.continue_moving`,
        counted ``replans_moving``). Otherwise, while the stop runs, the replacement is the
        rest of the stop followed by the new plan (:func:`~hacoll_ros.core.monitor.splice`);
        once it is over, the new plan alone. Returns why nothing was sent otherwise (the arm
        then holds: ``paused``).
        """
        opts, stop = self.options, self.traj
        q_start = stop.positions[-1]
        constraint = LiveConstraint(self.robot, caps, opts)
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
                    and not self._send(turn, stamp):
                self.switch(turn, False)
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
        problems = self._send(new, stamp)
        if problems:
            return 'the continued trajectory would be refused: ' + '; '.join(problems)
        self.switch(new, False, committed)
        self._count('replans')
        return None

    def _resume(self, q: np.ndarray) -> TimedTrajectory | None:
        """Plan from the held position ``q`` to the goal around the live bodies (or None)."""
        caps = self._capsules()
        result = self._plan(q, self.goal_q,
                            LiveConstraint(self.robot, caps, self.options) if len(caps) else None,
                            None)
        if not result.success:
            self._log('info', f'still paused ({result.reason})')
            return None
        now_caps = self._capsules()      # the bodies may have moved while it planned
        if len(now_caps) and not LiveConstraint(self.robot, now_caps, self.options
                                                ).trajectory_ok(result.trajectory):
            return None
        return result.trajectory
