"""
Execution monitoring against the live bodies: progress, predicted separation, replan and stop.

While a trajectory executes, every skeleton frame asks: over the *remaining* motion (from the
progress matched to ``joint_states`` to the end), does any robot sample sphere come closer to a
live body than that body's protective distance (:mod:`hacoll_ros.core.layers.live_human`)?
If so the node replans from the state ``lead_time`` s ahead (the *join*) to the same goal and
splices the new plan onto the running motion (:func:`splice`), or, without a safe plan within
the budget, sends :func:`stop_trajectory`, a deceleration within the joint limits that holds.

Pieces (no ROS; the node ``stomp_planner`` wires them):

- :class:`ProgressTracker`: the trajectory time of a measured joint state (the nearest
  sample in a window that moves forward with the wall clock, so a state at rest before the
  start or at a hold is not matched to a later instant of a path that crosses it);
- :func:`predict`: least clearance and margin over the remaining motion, sampled every
  ``check_step`` s; between two samples a sphere can move, so half the largest sphere
  displacement between neighbouring samples is taken off the margin (conservative);
- :class:`LiveConstraint`: the hook :meth:`hacoll_ros.core.planner.Planner.plan` takes as
  ``constraint``: a hinge cost on the margin (beyond ``cost_margin``) in the STOMP state cost,
  the goal and start checks and the final check of the timed trajectory;
- :func:`splice` and :func:`stop_trajectory`: replacement trajectories whose first point is
  the state of the running motion when they are sent (time 0, header.stamp 0: the JTC starts
  them on arrival) and whose second point is the join state at ``lead_time``, with the same
  position, velocity and acceleration as the running motion there; the controller's quintic
  between those is the running motion's continuation, so the join is smooth (C2).
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
import math

import numpy as np

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.layers.live_human import BodyCapsules, FAR
from hacoll_ros.core.timing import quintic_sample, TimedTrajectory

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class MonitorOptions:
    """
    Options of the execution monitor.

    Parameters
    ----------
    lead_time
        s from the decision to the join with the running motion (covers the replan and the
        transport to the controller).
    check_step
        s between the samples of the remaining motion in :func:`predict`.
    replan_budget
        s a replan may take; without a safe plan by then the arm stops.
    resume_margin
        m of margin beyond the protective distance that a held arm waits for before it
        replans to the goal (hysteresis against start-stop chatter).
    cost_weight
        Weight of the hinge cost on the margin in the STOMP state cost, per m^2.
    cost_margin
        m beyond the protective distance where the cost starts.
    goal_tolerance
        rad, largest joint error at which the goal counts as reached.

    """

    lead_time: float = 0.1
    check_step: float = 0.04
    replan_budget: float = 0.5
    resume_margin: float = 0.05
    cost_weight: float = 2000.0
    cost_margin: float = 0.1
    goal_tolerance: float = 0.01

    def __post_init__(self) -> None:
        for name in ('lead_time', 'check_step', 'replan_budget', 'resume_margin',
                     'cost_weight', 'cost_margin', 'goal_tolerance'):
            value = getattr(self, name)
            try:
                v = float(value)
            except (TypeError, ValueError):
                v = math.nan
            strict = name in ('check_step', 'replan_budget', 'goal_tolerance')
            if isinstance(value, bool) or not math.isfinite(v) or v < 0 or (strict and v == 0):
                raise ConfigError(f'monitor {name} must be a finite number '
                                  f'{">" if strict else ">="} 0, got {value!r}')
            object.__setattr__(self, name, v)


@dataclass(frozen=True)
class Prediction:
    """
    Separation over the remaining motion.

    Attributes
    ----------
    margin
        Least (clearance - protective distance), m (< 0: the motion would intrude).
    clearance
        Least surface-to-surface distance robot/body, m.
    time
        Trajectory time of the least margin, s.

    """

    margin: float
    clearance: float
    time: float

    @property
    def safe(self) -> bool:
        """Return True when the margin is not negative."""
        return self.margin >= 0.0


def predict(traj: TimedTrajectory, t_from: float, robot, capsules: BodyCapsules,
            check_step: float = 0.04) -> Prediction:
    """
    Separation of the motion of ``traj`` from ``t_from`` (s) to its end against ``capsules``.

    Samples every ``check_step`` s (ends included); half the largest sphere displacement
    between neighbouring samples is taken off the margin and the clearance.
    """
    t_from = float(min(max(t_from, 0.0), traj.duration))
    if len(capsules) == 0:
        return Prediction(FAR, FAR, t_from)
    n = max(2, int(math.ceil((traj.duration - t_from) / check_step)) + 1)
    times = np.linspace(t_from, traj.duration, n)
    q = traj.sample(times)[0]
    return _configurations(q, times, robot, capsules)


def _configurations(q: np.ndarray, times: np.ndarray, robot, capsules: BodyCapsules
                    ) -> Prediction:
    pts = robot.sample_points(q)                                     # (n, P, 3)
    clearance, margin = capsules.query(pts, robot.point_radii)
    if len(q) > 1:
        step = np.linalg.norm(np.diff(pts, axis=0), axis=-1).max(axis=-1)   # (n-1,)
        pad = 0.5 * np.maximum(np.r_[step, 0.0], np.r_[0.0, step])
        clearance = clearance - pad
        margin = margin - pad
    i = int(np.argmin(margin))
    return Prediction(float(margin[i]), float(clearance.min()), float(times[i]))


class LiveConstraint:
    """
    The live bodies as a planning constraint and cost (the ``constraint`` of Planner.plan).

    Parameters
    ----------
    robot
        The arm (sample spheres).
    capsules
        The live bodies' snapshot the plan respects.
    options
        :class:`MonitorOptions` (cost weight and margin, check step).

    """

    def __init__(self, robot, capsules: BodyCapsules,
                 options: MonitorOptions | None = None) -> None:
        self.robot = robot
        self.capsules = capsules
        self.options = options or MonitorOptions()

    def margins(self, q: np.ndarray) -> np.ndarray:
        """Margin (m) of configurations (..., dof)."""
        q = np.asarray(q, dtype=float)
        return self.capsules.query(self.robot.sample_points(q), self.robot.point_radii)[1]

    def config_ok(self, q: np.ndarray) -> np.ndarray:
        """Mask (...,) of configurations (..., dof) outside every protective distance."""
        return self.margins(q) >= 0.0

    def cost(self, rollouts: np.ndarray) -> np.ndarray:
        """Return w max(0, cost_margin - margin)^2 per waypoint, (K, T), of (K, T, dof) rollouts."""
        if len(self.capsules) == 0:
            return np.zeros(np.shape(rollouts)[:-1])
        short = np.maximum(self.options.cost_margin - self.margins(rollouts), 0.0)
        return self.options.cost_weight * short * short

    def check(self, traj: TimedTrajectory, t_from: float = 0.0) -> Prediction:
        """:func:`predict` of ``traj`` from ``t_from`` against the snapshot."""
        return predict(traj, t_from, self.robot, self.capsules, self.options.check_step)

    def trajectory_ok(self, traj: TimedTrajectory) -> bool:
        """Return True when the whole timed motion keeps every protective distance."""
        return self.check(traj).safe


class ProgressTracker:
    """
    Trajectory time of measured joint states along one executing trajectory.

    Parameters
    ----------
    traj
        The trajectory sent to the controller (time 0 = its arrival).
    resolution
        s between the samples the state is matched against.

    """

    def __init__(self, traj: TimedTrajectory, resolution: float = 0.005) -> None:
        self.traj = traj
        n = max(2, int(math.ceil(traj.duration / resolution)) + 1)
        self.times = np.linspace(0.0, traj.duration, n)
        self.positions = traj.sample(self.times)[0]
        self.time = 0.0
        self.error = 0.0

    def update(self, q: np.ndarray, elapsed: float, slack: float = 0.25) -> float:
        """
        Match ``q`` (rad) to a trajectory time; returns it, s.

        The match is searched in [current time, ``elapsed`` + ``slack``] (``elapsed``: wall
        time since the trajectory was sent, s): the controller never runs ahead of the
        clock, and the progress never goes back.
        """
        hi = np.searchsorted(self.times, max(elapsed, self.time) + slack, side='right')
        lo = np.searchsorted(self.times, self.time, side='left')
        lo = min(lo, len(self.times) - 1)
        hi = max(hi, lo + 1)
        d = np.abs(self.positions[lo:hi] - np.asarray(q, dtype=float)).max(axis=1)
        k = int(np.argmin(d))
        self.time = float(self.times[lo + k])
        self.error = float(d[k])
        return self.time

    def reached(self, q: np.ndarray, tolerance: float) -> bool:
        """Return True when ``q`` is within ``tolerance`` rad of the trajectory's last point."""
        return bool(np.max(np.abs(np.asarray(q, dtype=float) - self.traj.positions[-1]))
                    <= tolerance)


def state_at(traj: TimedTrajectory, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration (dof,) of ``traj`` at time ``t`` (s, clipped)."""
    q, v, a = traj.sample(np.array([t]))
    return q[0], v[0], a[0]


def _peaks(times, pos, vel, acc, samples: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Peak |velocity| and |acceleration| per joint of the quintics through the points."""
    t = np.linspace(times[0], times[-1], samples * (len(times) - 1) + 1)
    _, v, a = quintic_sample(times, pos, vel, acc, t)
    return np.abs(v).max(axis=0), np.abs(a).max(axis=0)


def _within(times, pos, vel, acc, vmax, amax, lower, upper) -> bool:
    t = np.linspace(times[0], times[-1], 24 * (len(times) - 1) + 1)
    q, v, a = quintic_sample(times, pos, vel, acc, t)
    return bool(np.all(np.abs(v) <= vmax * (1 + 1e-6)) and np.all(np.abs(a) <= amax * (1 + 1e-6))
                and np.all(q >= lower - 1e-9) and np.all(q <= upper + 1e-9))


def _prefix(old: TimedTrajectory, t_send: float, t_join: float
            ) -> tuple[list, list, list, list]:
    """Return the points sent (time 0) and join (``t_join - t_send``) of the running motion."""
    if not t_join > t_send:
        raise ConfigError(f'the join ({t_join:.3f} s) must come after the send time '
                          f'({t_send:.3f} s)')
    q0, v0, a0 = state_at(old, t_send)
    qj, vj, aj = state_at(old, t_join)
    if t_send >= old.duration:
        v0, a0 = np.zeros_like(v0), np.zeros_like(a0)
    if t_join >= old.duration:          # the running motion ends before the join: at rest
        vj, aj = np.zeros_like(vj), np.zeros_like(aj)
    return [0.0, t_join - t_send], [q0, qj], [v0, vj], [a0, aj]


def stop_trajectory(old: TimedTrajectory, t_send: float, t_join: float, vmax: np.ndarray,
                    amax: np.ndarray, lower: np.ndarray, upper: np.ndarray
                    ) -> TimedTrajectory:
    """
    Decelerate from the running motion to rest within the joint limits, and hold.

    Times are trajectory times of ``old`` (s). The points: the running state at ``t_send``
    (time 0), the join state at ``t_join`` (time ``lead = t_join - t_send``), and rest at
    ``q_j + v_j T / 2`` (time ``lead + T``), with ``T`` the shortest in a geometric series from
    ``max |v_j| / a_max`` for which the controller's quintic stays within ``vmax``, ``amax``
    and the position limits.
    """
    times, pos, vel, acc = _prefix(old, t_send, t_join)
    lead = times[1]
    qj, vj = pos[1], vel[1]
    T = max(float(np.max(np.abs(vj) / amax)), 0.05)
    for _ in range(40):
        qe = np.clip(qj + 0.5 * vj * T, lower, upper)
        cand = (np.array(times + [lead + T]), np.array(pos + [qe]),
                np.array(vel + [np.zeros_like(qj)]), np.array(acc + [np.zeros_like(qj)]))
        if _within(*cand[:4], vmax, amax, lower, upper):
            break
        T *= 1.25
    else:
        LOG.warning('no stop within the limits found up to T = %.2f s; sending the last', T)
    return TimedTrajectory(*cand, old.joint_names)


def splice(old: TimedTrajectory, t_send: float, t_join: float, new: TimedTrajectory,
           vmax: np.ndarray, amax: np.ndarray, lower: np.ndarray, upper: np.ndarray
           ) -> TimedTrajectory | None:
    """
    Join ``new`` (planned from the join state of ``old`` at ``t_join``, at rest) onto it.

    Times are trajectory times of ``old`` (s); ``lead = t_join - t_send``. Points: the running
    state at ``t_send`` (time 0), the join state (time ``lead``), then the
    points of ``new`` from its point ``k`` on, shifted to start at ``lead + T_b``. The blend
    from the join to ``new``'s point ``k`` is the controller's quintic; (k, T_b) is the pair
    with the earliest arrival whose quintics stay within the limits. None when no pair does.
    """
    times, pos, vel, acc = _prefix(old, t_send, t_join)
    lead = times[1]
    best = None
    for k in range(1, len(new.times)):
        for T_b in (0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0, 1.3, 1.7, 2.2):
            arrive = lead + T_b + new.duration - new.times[k]
            if best is not None and arrive >= best[0]:
                break
            blend_t = np.array([lead, lead + T_b])
            if not _within(blend_t, np.array([pos[1], new.positions[k]]),
                           np.array([vel[1], new.velocities[k]]),
                           np.array([acc[1], new.accelerations[k]]), vmax, amax, lower, upper):
                continue
            best = (arrive, k, T_b)
            break
        if k > 12 and best is not None:
            break
    if best is None:
        return None
    _, k, T_b = best
    shifted = lead + T_b + new.times[k:] - new.times[k]
    return TimedTrajectory(np.r_[times, shifted],
                           np.vstack([np.array(pos), new.positions[k:]]),
                           np.vstack([np.array(vel), new.velocities[k:]]),
                           np.vstack([np.array(acc), new.accelerations[k:]]),
                           new.joint_names or old.joint_names)


def hold_trajectory(q: np.ndarray, joint_names=(), duration: float = 0.05) -> TimedTrajectory:
    """Return a trajectory that holds ``q`` (rad): two points at rest."""
    q = np.asarray(q, dtype=float)
    z = np.zeros((2, q.size))
    return TimedTrajectory(np.array([0.0, duration]), np.vstack([q, q]), z, z, joint_names)
