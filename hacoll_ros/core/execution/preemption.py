"""
A new goal while the arm moves: plan from where the stop comes to rest, continue the stop.

What ``stomp_planner`` does when a goal arrives while the previous goal's trajectory still
executes (issue 11 follow-up). Planning from the measured, still-moving joint state gives a
plan whose first point the arm has already left by the time it arrives: the controller
refuses it (``start_mismatch``) or jumps. Instead, as the monitor does for a replan
(:meth:`hacoll_ros.core.execution.execution_supervisor.ExecutionSupervisor`):

1. :func:`preemption_stop`: the motion in flight (:class:`Motion`, the trajectory last sent
   to the controller) is braked: when it already is a stop (a monitored goal's cancel sent
   one) that stop; otherwise a new :func:`~hacoll_ros.core.execution.monitor.stop_trajectory` that
   joins it ``lead_time`` ahead, which the caller sends at once (stamped with the clock time
   of its first point). At rest (the motion is over, or two successive measured states are
   equal), or when the arm is not following it, there is nothing to brake: None, and the
   new goal plans from the measured state as before.
2. The new goal is planned from the stop's last point (where it comes to rest).
3. :func:`continuation`: while the stop still runs, the rest of it followed by the new plan
   (:func:`~hacoll_ros.core.execution.monitor.splice`, stamped like a replan), else the plan alone
   (stamp 0, from rest).

No ROS here; the caller owns the clock and the controller topic.
"""

from __future__ import annotations

from dataclasses import dataclass
import logging

import numpy as np

from hacoll_ros.core.errors import HacollError
# a measured state this far from every point of the motion in flight is not following it
from hacoll_ros.core.execution.execution_supervisor import FOLLOW_TOLERANCE
from hacoll_ros.core.execution.monitor import ProgressTracker, splice, stop_trajectory
from hacoll_ros.core.planning.timing import TimedTrajectory

LOG = logging.getLogger(__name__)

#: s of a stop that must be left for a splice onto it (the supervisor's replan uses the same).
MIN_REST = 0.02
#: rad: two successive measured states this close are an arm at rest (whatever was sent).
REST_TOLERANCE = 1e-5


class Motion:
    """
    The trajectory the controller runs: what was sent last, when, and whether it is a stop.

    Parameters
    ----------
    traj
        The trajectory sent (time 0 = its first point).
    sent
        Clock time (s, the caller's monotonic clock) of its first point.
    held
        It is a stop (it ends at rest where it brakes to; nothing after it).

    """

    def __init__(self, traj: TimedTrajectory, sent: float, held: bool = False) -> None:
        self.traj = traj
        self.sent = float(sent)
        self.held = bool(held)
        self.tracker = ProgressTracker(traj)

    def progress(self, q: np.ndarray | None, js_time: float | None, now: float
                 ) -> float | None:
        """
        Trajectory time (s) of the motion now, or None when the arm does not follow it.

        With a measured state ``q`` (rad) taken at clock time ``js_time`` (s): its matched
        time plus its age; without one: the time since it was sent. Clipped to the duration.
        """
        if q is None or js_time is None or js_time < self.sent:
            return min(max(now - self.sent, 0.0), self.traj.duration)
        t = self.tracker.update(np.asarray(q, dtype=float), now - self.sent)
        if self.tracker.error > FOLLOW_TOLERANCE:
            return None
        return min(t + max(now - js_time, 0.0), self.traj.duration)


@dataclass(frozen=True)
class PreemptionStop:
    """
    The stop a preempting goal plans from.

    Attributes
    ----------
    stop
        The stop trajectory (time 0 = its first point).
    sent
        Clock time (s) of its first point: when it was (or is to be) sent.
    new
        True when it was made here: the caller must send it now (stamped with the clock
        time of its first point); False: it is the stop already running.
    t_send
        Trajectory time (s) of the preempted motion at the stop's first point (0 for a stop
        already running).

    """

    stop: TimedTrajectory
    sent: float
    new: bool
    t_send: float = 0.0

    @property
    def start(self) -> np.ndarray:
        """Where (rad) the stop comes to rest: the new plan's start."""
        return self.stop.positions[-1].copy()

    def motion(self) -> Motion:
        """Return the stop as the motion in flight."""
        return Motion(self.stop, self.sent, held=True)


def preemption_stop(motion: Motion | None, q: np.ndarray | None, js_time: float | None,
                    now: float, limits, lead_time: float, q_prev: np.ndarray | None = None
                    ) -> PreemptionStop | None:
    """
    Return the stop that ends the motion in flight (None: at rest, or not following it).

    ``motion``: the trajectory last sent (None: nothing sent); ``q``, ``js_time``: the
    latest measured state and its clock time; ``limits``: (vmax, amax, lower, upper) per
    joint; ``lead_time``: s from now to the join of a new stop (its transport to the
    controller); ``q_prev``: the measured state before ``q`` (within
    :data:`REST_TOLERANCE` of it: the arm is at rest, e.g. a controller that never started
    the motion, and nothing is stopped). A running stop is reused (its brake is already
    under way); a running motion gets a new stop (``new``). ``HacollError`` (ConfigError)
    when no stop within the limits exists.
    """
    if motion is None:
        return None
    if q is not None and q_prev is not None and np.max(
            np.abs(np.asarray(q, dtype=float) - np.asarray(q_prev, dtype=float))) \
            <= REST_TOLERANCE:
        return None
    t = motion.progress(q, js_time, now)
    if t is None or t >= motion.traj.duration - 1e-6:
        return None
    if motion.held:
        return PreemptionStop(motion.traj, motion.sent, False)
    stop = stop_trajectory(motion.traj, t, t + float(lead_time), *limits)
    return PreemptionStop(stop, now, True, t)


@dataclass(frozen=True)
class Continuation:
    """
    What to send for the new plan: ``trajectory``, stamped or not, and its committed brake.

    Attributes
    ----------
    trajectory
        The rest of the stop followed by the plan (``stamped``), or the plan alone.
    stamped
        True: send it with header.stamp = the clock time of its first point (a replacement
        of the running stop); False: stamp 0 (from rest).
    committed
        s of ``trajectory`` that are the stop's brake already under way (the monitor checks
        the motion after it).

    """

    trajectory: TimedTrajectory
    stamped: bool
    committed: float


def continuation(stop: Motion, plan: TimedTrajectory, q: np.ndarray | None,
                 js_time: float | None, now: float, limits) -> Continuation:
    """
    Continue the running ``stop`` with ``plan`` (planned from the stop's rest point).

    While at least :data:`MIN_REST` s of the stop are left: the rest of it (from its state now)
    followed by ``plan`` (:func:`~hacoll_ros.core.execution.monitor.splice`); else ``plan`` alone.
    ``HacollError`` when the plan does not start at the stop's rest point or no blend fits the
    limits (the caller may wait for the end of the stop and send the plan alone).
    """
    rest = stop.traj.positions[-1]
    if np.max(np.abs(np.asarray(plan.positions[0]) - rest)) > 1e-6:
        raise HacollError('the new plan does not start where the stop comes to rest')
    t = stop.progress(q, js_time, now)
    if t is None:
        raise HacollError(f'the arm is {stop.tracker.error:.3f} rad off the stop sent: the '
                          'controller does not follow it')
    if t < stop.traj.duration - MIN_REST:
        new = splice(stop.traj, t, stop.traj.duration, plan, *limits)
        return Continuation(new, True, stop.traj.duration - t)
    return Continuation(plan, False, 0.0)
