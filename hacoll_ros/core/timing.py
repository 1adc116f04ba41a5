"""
Time parameterization of joint-space waypoints within UR velocity and acceleration limits.

:func:`time_parameterize` turns waypoints (W, dof) into a :class:`TimedTrajectory`: strictly
increasing times starting at 0, and at every waypoint the position (unchanged), velocity and
acceleration of a C2 cubic spline with zero velocity at both ends (clamped spline).

Method (iterative segment scaling, in the spirit of MoveIt's iterative time parameterization):
initial segment durations come from the velocity limit (``max_j |dq_j| / v_j``); the clamped
spline through the timed waypoints is checked on a dense grid, and every segment where
``|v| / v_max`` or ``sqrt(|a| / a_max)`` exceeds 1 is stretched by that ratio, until all
limits hold (with a final uniform stretch as a guarantee). Each spline piece is a cubic, so the
quintic interpolation that ros2_controllers' JointTrajectoryController runs between points given
with positions, velocities and accelerations reproduces it exactly: the limits then hold between
the points as well, not only at them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np
from scipy.interpolate import CubicHermiteSpline, CubicSpline

from hacoll_ros.core.errors import ConfigError


@dataclass(frozen=True)
class TimingOptions:
    """
    Limits and tolerances of :func:`time_parameterize`.

    Parameters
    ----------
    max_velocity
        Joint velocity limit, rad/s (one value or one per joint); UR: pi.
    max_acceleration
        Joint acceleration limit, rad/s^2; 5.0 is ur_moveit_config's conservative value.
    velocity_scale
        Fraction (0, 1] of the velocity limit to plan with.
    acceleration_scale
        Fraction (0, 1] of the acceleration limit to plan with.
    min_segment
        Shortest time between waypoints, s (keeps times strictly increasing).
    check_samples
        Dense samples per segment for the limit check.
    max_passes
        Local stretching passes before the final uniform stretch.
    local_threshold
        Segments whose limit ratio exceeds this are stretched locally (> 1).

    """

    max_velocity: float | tuple[float, ...] = math.pi
    max_acceleration: float | tuple[float, ...] = 5.0
    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    min_segment: float = 1e-3
    check_samples: int = 8
    max_passes: int = 30
    local_threshold: float = 1.25

    def __post_init__(self) -> None:
        for name in ('max_velocity', 'max_acceleration'):
            arr = np.atleast_1d(np.asarray(getattr(self, name), dtype=float))
            if arr.ndim != 1 or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                raise ConfigError(f'{name} must be > 0, got {getattr(self, name)!r}')
            value = float(arr[0]) if arr.size == 1 and not isinstance(
                getattr(self, name), (list, tuple, np.ndarray)) else tuple(arr.tolist())
            object.__setattr__(self, name, value)
        for name in ('velocity_scale', 'acceleration_scale'):
            v = float(getattr(self, name))
            if not (0.0 < v <= 1.0):
                raise ConfigError(f'{name} must be in (0, 1], got {v!r}')
        if not (self.min_segment > 0 and self.check_samples >= 2 and self.max_passes >= 1):
            raise ConfigError('min_segment must be > 0, check_samples >= 2, max_passes >= 1')
        if not self.local_threshold > 1.0:
            raise ConfigError('local_threshold must be > 1')

    def capped(self, velocity: Sequence[float], acceleration: Sequence[float]
               ) -> 'TimingOptions':
        """
        Return these options with the limits lowered to a robot's (per joint, elementwise min).

        ``velocity`` (rad/s) and ``acceleration`` (rad/s^2) are the model's limits, one per
        joint: the planner never times a motion faster than the arm allows, and a configured
        limit below the model's (UR: the configured pi = the model's pi) stays as it is.

        Raises
        ------
        ConfigError
            A per-joint configured limit of another length than the robot's joints.

        """
        v_model = np.asarray(velocity, dtype=float).reshape(-1)
        a_model = np.asarray(acceleration, dtype=float).reshape(-1)
        dof = v_model.shape[0]
        try:
            v_cfg = np.broadcast_to(np.asarray(self.max_velocity, dtype=float), (dof,))
            a_cfg = np.broadcast_to(np.asarray(self.max_acceleration, dtype=float), (dof,))
        except ValueError:
            raise ConfigError(f'timing limits {self.max_velocity!r} / {self.max_acceleration!r} '
                              f'do not fit a robot with {dof} joints') from None
        return dataclasses.replace(
            self, max_velocity=tuple(np.minimum(v_cfg, v_model).tolist()),
            max_acceleration=tuple(np.minimum(a_cfg, a_model).tolist()))

    def limits(self, dof: int) -> tuple[np.ndarray, np.ndarray]:
        """Return the effective velocity and acceleration bounds (dof,) after scaling."""
        v = np.broadcast_to(np.asarray(self.max_velocity, dtype=float), (dof,))
        a = np.broadcast_to(np.asarray(self.max_acceleration, dtype=float), (dof,))
        return v * self.velocity_scale, a * self.acceleration_scale


@dataclass(frozen=True, eq=False)
class TimedTrajectory:
    """
    A time-parameterized joint trajectory.

    Attributes
    ----------
    times
        Time from start of each point, s, (M,), strictly increasing, ``times[0] == 0``.
    positions
        rad, (M, dof).
    velocities
        rad/s, (M, dof); zero at the first and last point.
    accelerations
        rad/s^2, (M, dof).
    joint_names
        Names of the dof joints (UR driver order), may be empty.

    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    joint_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ('times', 'positions', 'velocities', 'accelerations'):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        M = self.times.shape[0]
        if self.times.ndim != 1 or M < 2:
            raise ConfigError('a timed trajectory needs at least 2 points')
        for name in ('positions', 'velocities', 'accelerations'):
            if getattr(self, name).shape[0] != M or getattr(self, name).ndim != 2:
                raise ConfigError(f'{name} must be (M, dof) with M = len(times)')
        if np.any(np.diff(self.times) <= 0):
            raise ConfigError('trajectory times must be strictly increasing')
        object.__setattr__(self, 'joint_names', tuple(self.joint_names))

    @property
    def duration(self) -> float:
        """Return the execution time, s."""
        return float(self.times[-1])

    @property
    def dof(self) -> int:
        """Return the number of joints."""
        return int(self.positions.shape[1])

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Positions, velocities, accelerations at times t (s), each (len(t), dof).

        Evaluates the cubic Hermite pieces defined by the points' positions and velocities
        (identical to the clamped spline the trajectory was built from). Times are clipped to
        [0, duration].
        """
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        spline = CubicHermiteSpline(self.times, self.positions, self.velocities, axis=0)
        return spline(t), spline(t, 1), spline(t, 2)

    def evenly_spaced(self, num: int = 30) -> np.ndarray:
        """Positions (num, dof) at ``num`` instants evenly spaced in time, ends included."""
        return self.sample(np.linspace(0.0, self.duration, int(num)))[0]

    def to_dict(self) -> dict:
        """JSON-friendly mapping (lists of floats)."""
        return {'joint_names': list(self.joint_names),
                'points': [{'positions': self.positions[i].tolist(),
                            'velocities': self.velocities[i].tolist(),
                            'accelerations': self.accelerations[i].tolist(),
                            'time_from_start': float(self.times[i])}
                           for i in range(len(self.times))]}


def _clamped_spline(times: np.ndarray, q: np.ndarray) -> CubicSpline:
    zero = np.zeros(q.shape[1])
    return CubicSpline(times, q, axis=0, bc_type=((1, zero), (1, zero)))


def _profile_segments(q: np.ndarray, vmax: np.ndarray, amax: np.ndarray) -> np.ndarray:
    """
    Segment durations of a forward-backward path-speed profile (a simplified TOPP).

    The path coordinate is ``u = sum max_j |dq_j| / v_j`` (time at full speed), so the path
    speed ``w = du/dt`` is at most 1. Joint accelerations are ``q'(u) w' + q''(u) w^2``; half
    of each joint's limit goes to each part: ``w^2 <= 0.5 a_j / |q''_j|`` bounds the speed on
    curved stretches and ``|w'| <= 0.5 min_j a_j / v_j`` the path acceleration. Forward and
    backward passes from rest to rest give the speed at each waypoint.
    """
    dq = np.diff(q, axis=0)                                           # (W-1, dof)
    du = np.max(np.abs(dq) / vmax, axis=1)
    if float(du.sum()) <= 0.0:
        return np.zeros_like(du)
    du_safe = np.maximum(du, 1e-12)
    W = q.shape[0]
    speed_lim = np.ones(W)
    if W > 2:
        d1 = dq / du_safe[:, None]                                    # q'(u) per segment
        curv = np.zeros_like(q)
        curv[1:-1] = (d1[1:] - d1[:-1]) / (0.5 * (du_safe[1:] + du_safe[:-1]))[:, None]
        with np.errstate(divide='ignore'):
            lim = np.sqrt(0.5 * amax / np.maximum(np.abs(curv), 1e-12))
        speed_lim = np.minimum(1.0, np.min(lim, axis=1))
    alpha = 0.5 * float(np.min(amax / vmax))
    w = speed_lim.copy()
    w[0] = 0.0
    w[-1] = 0.0
    for i in range(W - 1):
        w[i + 1] = min(w[i + 1], math.sqrt(w[i] ** 2 + 2.0 * alpha * du[i]))
    for i in range(W - 2, -1, -1):
        w[i] = min(w[i], math.sqrt(w[i + 1] ** 2 + 2.0 * alpha * du[i]))
    if W == 2:  # one rest-to-rest cubic: peak v = 1.5 dq / T, peak a = 6 dq / T^2
        return np.array([max(1.5 * du[0], math.sqrt(6.0 * float(np.max(np.abs(dq) / amax))))])
    mean = np.maximum(0.5 * (w[:-1] + w[1:]), 1e-9)
    return du / mean


def time_parameterize(waypoints: np.ndarray, options: TimingOptions | None = None,
                      joint_names: tuple[str, ...] = ()) -> TimedTrajectory:
    """
    Time the waypoints (W, dof), rad, within the limits of ``options``.

    Returns
    -------
    TimedTrajectory
        W points: the waypoints at strictly increasing times from 0, with velocities and
        accelerations of the clamped cubic spline (zero velocity at both ends). All points and
        the spline between them respect the velocity and acceleration limits.

    """
    opts = options or TimingOptions()
    q = np.asarray(waypoints, dtype=float)
    if q.ndim != 2 or q.shape[0] < 2:
        raise ConfigError(f'waypoints must be (W >= 2, dof), got {q.shape}')
    if not np.all(np.isfinite(q)):
        raise ConfigError('waypoints contain NaN or inf')
    dof = q.shape[1]
    vmax, amax = opts.limits(dof)
    seg = _profile_segments(q, vmax, amax)
    seg = np.maximum(seg, opts.min_segment)
    n = opts.check_samples
    frac = (np.arange(n) + 0.5) / n
    for _ in range(opts.max_passes):
        times = np.concatenate([[0.0], np.cumsum(seg)])
        spline = _clamped_spline(times, q)
        ts = (times[:-1, None] + frac[None] * seg[:, None]).reshape(-1)
        v = np.abs(spline(ts, 1)).reshape(len(seg), n, dof)
        a = np.abs(spline(ts, 2)).reshape(len(seg), n, dof)
        a_knots = np.abs(spline(times, 2))
        a_knot_seg = np.maximum(a_knots[:-1], a_knots[1:])            # (W-1, dof)
        ratio_v = np.max(v / vmax, axis=(1, 2))
        ratio_a = np.sqrt(np.maximum(np.max(a / amax, axis=(1, 2)),
                                     np.max(a_knot_seg / amax, axis=1)))
        ratio = np.maximum(ratio_v, ratio_a)
        # stretch only the clear local violations (sharp corners); small overshoots of the
        # whole profile are cheaper to fix by the uniform stretch below
        bad = ratio > opts.local_threshold
        if not bad.any():
            break
        seg = np.where(bad, seg * np.sqrt(np.minimum(ratio, 4.0)), seg)
    # uniform rescaling by the worst remaining ratio (v ~ 1/k, a ~ 1/k^2 exactly): stretches
    # a profile that still violates a limit and compresses one that is slower than needed
    times = np.concatenate([[0.0], np.cumsum(seg)])
    spline = _clamped_spline(times, q)
    dense = np.linspace(0.0, times[-1], max(200, n * len(seg)))
    allt = np.concatenate([dense, times])
    worst = max(float(np.max(np.abs(spline(allt, 1)) / vmax)),
                math.sqrt(float(np.max(np.abs(spline(allt, 2)) / amax))))
    if worst > 0.0:
        seg = np.maximum(seg * worst * 1.001, opts.min_segment)
        times = np.concatenate([[0.0], np.cumsum(seg)])
        spline = _clamped_spline(times, q)
    vel = spline(times, 1)
    vel[0] = 0.0
    vel[-1] = 0.0
    acc = spline(times, 2)
    return TimedTrajectory(times, q.copy(), vel, acc, tuple(joint_names))


def check_limits(traj: TimedTrajectory, options: TimingOptions | None = None,
                 samples: int = 2000, tol: float = 1e-6) -> tuple[float, float]:
    """
    Largest velocity and acceleration ratios to the limits over a dense sampling.

    Returns (max |v| / v_max, max |a| / a_max); both <= 1 + tol for a valid trajectory.
    """
    opts = options or TimingOptions()
    vmax, amax = opts.limits(traj.dof)
    t = np.concatenate([np.linspace(0.0, traj.duration, samples), traj.times])
    _, v, a = traj.sample(t)
    return float(np.max(np.abs(v) / vmax)), float(np.max(np.abs(a) / amax))
