"""
Time parameterization of joint-space waypoints within the joint velocity and acceleration limits.

:func:`time_parameterize` turns waypoints (W, dof) into a :class:`TimedTrajectory`: strictly
increasing times starting at 0 and, per point, position, velocity and acceleration, zero velocity
at both ends. ros2_controllers' JointTrajectoryController interpolates a quintic between points
given with positions, velocities and accelerations; :meth:`TimedTrajectory.sample` evaluates
exactly that quintic, and every method here holds the limits over it, not only at the points.

Methods (``TimingOptions.method``):

``'toppra'`` (default): time-optimal path parameterization by reachability analysis (TOPP-RA,
    Pham & Pham 2018; solved by :mod:`hacoll_ros.core.planning.topp_box`, the same algorithm
    as the ``toppra`` library for these box constraints in numpy, 3-4x faster, the library's
    optimum to 1e-4; the library stays available as ``ToppraProblem(..., backend='toppra')``,
    the reference of the tests and ``bench_timing``) of the cubic spline through the waypoints
    (chord-length parameter, not-a-knot ends), with the per-joint velocity and acceleration limits,
    rest to rest. The optimal profile is bang-bang: its joint accelerations jump, which no
    quintic through pos/vel/acc points reproduces (the controller's quintic overshoots up to
    ~25 % near a jump). So the profile is sampled at the W waypoints (unchanged) plus even
    subdivisions of every gap longer than duration / (``num_points`` - 1) - W to
    W + ``num_points`` - 1 points, about 45-60 for the paper's W = 30 - and the quintic through
    those samples is checked (accelerations exactly, velocities densely, against limits 0.1 %
    below the true ones); where it exceeds a limit the acceleration bound of TOPP-RA is lowered at
    the gridpoints under that stretch by the overshoot, for the joints that overshoot only
    (``retime_passes`` rounds; lowering every joint's bound there cost up to 6 % of duration on
    RRT paths, ``benchmarks/bench_timing.py``); each round's
    result, uniformly stretched by its remaining worst ratio (v ~ 1/k, a ~ 1/k^2, positions
    unchanged), is within the limits, and the fastest is kept.
    Durations are within a few per cent of the unconstrained TOPP-RA optimum
    (``benchmarks/bench_timing.py``). If TOPP-RA finds no profile (numerically degenerate
    paths) the ``'spline_scaling'`` result is returned and a warning logged.
``'spline_scaling'`` (the earlier method, kept for comparison; 1.1-1.4x slower): a clamped
    cubic spline through the W waypoints in time, segments stretched where ``|v| / v_max`` or
    ``sqrt(|a| / a_max)`` exceed 1 (in the spirit of MoveIt's iterative time parameterization),
    then uniformly by the worst remaining ratio. W points, the waypoints themselves; each piece
    is a cubic, which the controller's quintic reproduces exactly.

A ``speed_bound`` (:data:`SpeedBound`, the planner's human-aware timing from the map,
:mod:`hacoll_ros.core.planning.map_timing`) adds a path-speed bound per TOPP-RA gridpoint (an upper
bound on sdot^2 in the velocity constraint: no extra constraint row, no extra solve) and a
check of every output point's velocity against it (uniform stretch if one exceeds it; the
positions never change). Without one the result is exactly the unbounded timing.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
import importlib
import logging
import math
import sys
import types
from typing import Callable, Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.planning import topp_box

LOG = logging.getLogger(__name__)

#: Methods of :func:`time_parameterize`.
TIMING_METHODS = ('toppra', 'spline_scaling')

#: Solvers of :class:`ToppraProblem`: this package's numpy TOPP-RA for box constraints
#: (:mod:`hacoll_ros.core.planning.topp_box`, the default) or the ``toppra`` library (the
#: reference it is checked against).
TOPPRA_BACKENDS = ('numpy', 'toppra')

#: ``speed_bound(q, v)``: configurations (N, dof) and joint velocities (N, dof) -> the largest
#: factor (N,) > 0 by which each v may be multiplied (:class:`hacoll_ros.core.planning.map_timing.
#: MapSpeedBound`); it must scale as 1 / |v| (a bound on the speed, not on the direction).
SpeedBound = Callable[[np.ndarray, np.ndarray], np.ndarray]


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
    method
        ``'toppra'`` (time-optimal, default) or ``'spline_scaling'`` (the earlier method).
    num_points
        ``'toppra'``: at least this many output points (and at least W), evenly spaced in time.
    grid_points
        ``'toppra'``: at least this many TOPP-RA gridpoints along the path.
    retime_passes
        ``'toppra'``: rounds of lowering the acceleration bound where the controller's quintic
        through the samples overshoots, before the final uniform stretch (6: the a_to_c RRT
        path of seed 0 needed more than 3 rounds to come within 5 %).
    optimum_slack
        ``'toppra'``: no further round once a result is within this fraction of TOPP-RA's
        optimum (0.04: 4 %, inside the 5 % target of issue 10 §4; each further round is one
        more TOPP-RA solve, about a third of the timing cost).

    """

    max_velocity: float | tuple[float, ...] = math.pi
    max_acceleration: float | tuple[float, ...] = 5.0
    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    min_segment: float = 1e-3
    check_samples: int = 8
    max_passes: int = 30
    local_threshold: float = 1.25
    method: str = 'toppra'
    num_points: int = 45
    grid_points: int = 100
    retime_passes: int = 6
    optimum_slack: float = 0.04

    def __post_init__(self) -> None:
        if self.method not in TIMING_METHODS:
            raise ConfigError(f'timing method must be one of {TIMING_METHODS}, got '
                              f'{self.method!r}')
        for name, low in (('num_points', 2), ('grid_points', 10), ('retime_passes', 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or int(v) < low:
                raise ConfigError(f'{name} must be an integer >= {low}, got {v!r}')
            object.__setattr__(self, name, int(v))
        if not (0.0 <= float(self.optimum_slack) < 1.0):
            raise ConfigError(f'optimum_slack must be in [0, 1), got {self.optimum_slack!r}')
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

        Evaluates the quintic through each pair of neighbouring points' positions, velocities
        and accelerations: the motion the JointTrajectoryController executes (for the
        ``'spline_scaling'`` method that is the clamped cubic spline itself). Times are clipped
        to [0, duration].
        """
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        return quintic_sample(self.times, self.positions, self.velocities, self.accelerations,
                              t)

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


def quintic_coefficients(dp, v0, v1, a0, a1):
    """
    Return c3, c4, c5 of the quintic on u in [0, 1] through both ends' states.

    ``dp``: the position change; ``v0``, ``v1`` and ``a0``, ``a1``: the end velocities and
    accelerations already scaled to u (times T and T^2). The quintic is
    ``p0 + v0 u + a0 u^2 / 2 + c3 u^3 + c4 u^4 + c5 u^5`` (any broadcastable arrays).
    """
    c3 = 10 * dp - 6 * v0 - 4 * v1 - 1.5 * a0 + 0.5 * a1
    c4 = -15 * dp + 8 * v0 + 7 * v1 + 1.5 * a0 - a1
    c5 = 6 * dp - 3 * v0 - 3 * v1 - 0.5 * a0 + 0.5 * a1
    return c3, c4, c5


def quintic_states(p0, v0, a0, c3, c4, c5, u):
    """
    Return position and its first two derivatives in u of the quintic at u in [0, 1].

    The quintic of :func:`quintic_coefficients` (``v0``, ``a0`` scaled to u); divide the
    derivatives by T and T^2 for time (any broadcastable arrays).
    """
    q = p0 + u * (v0 + u * (0.5 * a0 + u * (c3 + u * (c4 + u * c5))))
    dq = v0 + u * (a0 + u * (3 * c3 + u * (4 * c4 + u * 5 * c5)))
    ddq = a0 + u * (6 * c3 + u * (12 * c4 + u * 20 * c5))
    return q, dq, ddq


def quintic_sample(times: np.ndarray, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray,
                   t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Evaluate the piecewise quintic through points with pos/vel/acc at times t (s).

    ``times`` (M,) strictly increasing; ``pos``, ``vel``, ``acc`` (M, dof). On each segment the
    quintic matching position, velocity and acceleration at both ends (ros2_controllers'
    JointTrajectoryController's interpolation). Returns positions, velocities and
    accelerations, each (len(t), dof).
    """
    times = np.asarray(times, dtype=float)
    t = np.asarray(t, dtype=float).reshape(-1)
    k = np.clip(np.searchsorted(times, t, side='right') - 1, 0, len(times) - 2)
    T = (times[k + 1] - times[k])[:, None]
    u = ((t - times[k])[:, None] / T)
    p0, p1 = pos[k], pos[k + 1]
    v0, v1 = vel[k] * T, vel[k + 1] * T
    a0, a1 = acc[k] * T ** 2, acc[k + 1] * T ** 2
    c3, c4, c5 = quintic_coefficients(p1 - p0, v0, v1, a0, a1)
    q, dq, ddq = quintic_states(p0, v0, a0, c3, c4, c5, u)
    return q, dq / T, ddq / T ** 2


def _segment_ratios(times: np.ndarray, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray,
                    vmax: np.ndarray, amax: np.ndarray, samples: int, per_joint: bool = False
                    ) -> tuple[np.ndarray, np.ndarray]:
    """
    Per segment the largest |v| / v_max and |a| / a_max of the quintic, (M-1,) each.

    ``per_joint``: the acceleration ratios per segment and joint, (M-1, dof).

    Accelerations exactly (the quintic's acceleration is a cubic: its ends and the roots of
    its derivative), velocities at ``samples`` instants per segment and the points.
    """
    T = np.diff(times)[:, None]                                       # (S, 1)
    p0, p1 = pos[:-1], pos[1:]
    v0, v1 = vel[:-1] * T, vel[1:] * T
    a0, a1 = acc[:-1] * T ** 2, acc[1:] * T ** 2
    c3, c4, c5 = quintic_coefficients(p1 - p0, v0, v1, a0, a1)
    # acceleration a(u) = a0 + 6 c3 u + 12 c4 u^2 + 20 c5 u^3; a'(u) = 0 where
    # 60 c5 u^2 + 24 c4 u + 6 c3 = 0
    qa, qb, qc = 60 * c5, 24 * c4, 6 * c3
    cand = [np.zeros_like(qa), np.ones_like(qa)]
    disc = qb ** 2 - 4 * qa * qc
    sq = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide='ignore', invalid='ignore'):
        lin = np.where(np.abs(qb) > 1e-300, -qc / qb, 0.0)
        for sign in (1.0, -1.0):
            root = np.where(np.abs(qa) > 1e-12 * (np.abs(qb) + np.abs(qc) + 1e-300),
                            (-qb + sign * sq) / (2 * qa), lin)
            cand.append(np.where(disc >= 0, np.clip(np.nan_to_num(root), 0.0, 1.0), 0.0))
    u = np.stack(cand)                                                # (4, S, dof)
    a = (a0 + u * (6 * c3 + u * (12 * c4 + u * 20 * c5))) / T ** 2
    ra = np.max(np.abs(a) / amax, axis=0)                            # (S, dof)
    uv = np.linspace(0.0, 1.0, samples)[:, None, None]
    v = (v0 + uv * (a0 + uv * (3 * c3 + uv * (4 * c4 + uv * 5 * c5)))) / T
    rv = np.max(np.abs(v) / vmax, axis=(0, 2))
    return rv, (ra if per_joint else np.max(ra, axis=1))


_TOPPRA: list = []

#: Relative margin below the limits that the ``'toppra'`` method keeps (sampling slack).
_MARGIN = 1e-3


class _OnFirstUse(types.ModuleType):
    """Stand-in for a module imported only to plot: the real one is imported on first use."""

    def __getattr__(self, name: str):
        if name.startswith('__'):
            raise AttributeError(name)
        return getattr(importlib.import_module(self.__name__), name)


def _import_toppra():
    """
    Import toppra without ``matplotlib.pyplot`` (0.5-0.7 s of its ~1 s import).

    ``toppra.algorithm`` imports ``matplotlib.pyplot`` at module level only for its plotting
    helpers. While toppra is imported, ``matplotlib`` and ``matplotlib.pyplot`` (unless
    already imported) are stand-ins that import the real modules on first attribute use
    (a toppra plot still works), and are removed again right after.
    """
    names = ('matplotlib', 'matplotlib.pyplot')
    if any(name in sys.modules for name in names):
        stand_ins = {}
    else:
        stand_ins = {name: _OnFirstUse(name) for name in names}
        stand_ins['matplotlib'].pyplot = stand_ins['matplotlib.pyplot']
        sys.modules.update(stand_ins)
    try:
        import toppra
        import toppra.algorithm
        import toppra.constraint
        import toppra.solverwrapper
    finally:
        for name, module in stand_ins.items():
            if sys.modules.get(name) is module:
                del sys.modules[name]
    return toppra


def _toppra_modules():
    """Import toppra lazily (its import is slow) and keep its INFO logging quiet."""
    if not _TOPPRA:
        toppra = _import_toppra()
        logging.getLogger('toppra').setLevel(logging.WARNING)
        # every TOPPRA() asks importlib whether qpoases and cvxpy are installed (~0.3 ms, a
        # tenth of a solve); the answer cannot change within a process, so it is asked once
        asked = toppra.solverwrapper.available_solvers
        solvers = asked(output_msg=False)

        def available_solvers(output_msg: bool = True):
            return asked(True) if output_msg else solvers      # toppra's printing kept

        toppra.solverwrapper.available_solvers = available_solvers

        class ScaledJointAcceleration(toppra.constraint.JointAccelerationConstraint):
            """Joint acceleration bounds times ``scale``: (gridpoints,) or (gridpoints, dof)."""

            def __init__(self, alim: np.ndarray, scale: np.ndarray) -> None:
                super().__init__(alim)
                self.scale = np.asarray(scale, dtype=float)

            def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
                if len(gridpoints) != len(self.scale):
                    raise ValueError('one scale per gridpoint is needed')
                # a u + b x <= f g  <=>  (a / f) u + (b / f) x <= g, per gridpoint (and joint)
                f = self.scale if self.scale.ndim == 2 else self.scale[:, None]
                ps = path(gridpoints, order=1).reshape(-1, path.dof) / f
                pss = path(gridpoints, order=2).reshape(-1, path.dof) / f
                F = np.vstack([np.eye(path.dof), -np.eye(path.dof)])
                g = np.concatenate([self.alim[:, 1], -self.alim[:, 0]])
                return toppra.constraint.linear_constraint.canlinear_colloc_to_interpolate(
                    ps, pss, np.zeros_like(ps), F, g, None, None, gridpoints, identical=True)

        class BoundedJointVelocity(toppra.constraint.JointVelocityConstraint):
            """Joint velocity bounds plus a path-speed bound sdot <= ``bound`` per gridpoint."""

            def __init__(self, vlim: np.ndarray, bound: np.ndarray) -> None:
                super().__init__(vlim)
                self.bound = np.asarray(bound, dtype=float)

            def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
                if len(gridpoints) != len(self.bound):
                    raise ValueError('one speed bound per gridpoint is needed')
                out = list(super().compute_constraint_params(path, gridpoints))
                xbound = np.array(out[-1], dtype=float)
                xbound[:, 1] = np.minimum(xbound[:, 1], self.bound ** 2)
                out[-1] = xbound
                return tuple(out)

        _TOPPRA.append((toppra, ScaledJointAcceleration, BoundedJointVelocity))
    return _TOPPRA[0]


_CONSTRAINTS: dict = {}


def _constraints(vmax: np.ndarray, amax: np.ndarray):
    """
    Return toppra's velocity and (scaled) acceleration constraints for these limits, cached.

    Building them formats the limit arrays into log messages (about 0.2 ms each); a planner
    times every plan with the same limits, so they are made once per limit pair. The velocity
    constraint is shared as is (toppra only reads it), the acceleration one is copied per
    problem (its ``scale`` changes per solve).
    """
    key = (vmax.tobytes(), amax.tobytes())
    hit = _CONSTRAINTS.get(key)
    if hit is None:
        ta, scaled_cls, _ = _toppra_modules()
        hit = (ta.constraint.JointVelocityConstraint(vmax.copy()),
               scaled_cls(amax.copy(), np.ones(1)))
        if len(_CONSTRAINTS) >= 16:
            _CONSTRAINTS.clear()
        _CONSTRAINTS[key] = hit
    return hit


class ToppraProblem:
    """
    TOPP-RA on the cubic spline through ``waypoints`` (W, dof) within the joint limits.

    The path is parameterized by cumulative joint-space chord length (consecutive duplicate
    waypoints dropped; not-a-knot ends), on ``grid_points`` + 1 gridpoints evenly spaced along
    it plus the waypoints (``knots``: the gridpoint index of each waypoint). :meth:`solve` runs
    TOPP-RA rest to rest, optionally with the acceleration bound times ``scale`` (factors
    <= 1, one per gridpoint or one per gridpoint and joint). The unscaled result is the
    reference of ``benchmarks/bench_timing.py``. With a ``speed_bound``
    (:func:`time_parameterize`) the path speed at each gridpoint is also at most
    ``speed_bound(q(s), q'(s))`` (``bound``).
    """

    def __init__(self, waypoints: np.ndarray, vmax: np.ndarray, amax: np.ndarray,
                 grid_points: int = 100, speed_bound: SpeedBound | None = None,
                 backend: str = 'numpy') -> None:
        if backend not in TOPPRA_BACKENDS:
            raise ConfigError(f'TOPP-RA backend must be one of {TOPPRA_BACKENDS}, got '
                              f'{backend!r}')
        q = np.asarray(waypoints, dtype=float)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(q, axis=0), axis=1) > 1e-12])
        q = q[keep]
        if len(q) < 2:
            raise ConfigError('TOPP-RA needs a path of non-zero length')
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])
        self.backend = backend
        bc_type = 'not-a-knot' if len(q) > 3 else 'natural'
        if backend == 'toppra':
            self._ta = _toppra_modules()[0]
            self.path = self._ta.SplineInterpolator(s, q, bc_type=bc_type)
        else:
            self.path = CubicSpline(s, q, bc_type=bc_type)   # path(s, order), as toppra's
        even = np.linspace(0.0, float(s[-1]), int(grid_points) + 1)
        near = np.min(np.abs(even[:, None] - s[None]), axis=1) < 1e-6 * float(s[-1])
        self.gridpoints = np.union1d(even[~near], s)
        #: gridpoint index of each (kept) waypoint
        self.knots = np.searchsorted(self.gridpoints, s)
        #: index of each input waypoint among the kept ones
        self.kept = np.cumsum(keep) - 1
        self._vmax = np.asarray(vmax, dtype=float)
        self._amax = np.asarray(amax, dtype=float)
        #: path-speed bound per gridpoint (None: the joint limits alone)
        self.bound = None
        if speed_bound is not None:
            g = self.gridpoints
            self.bound = np.asarray(speed_bound(self.path(g), self.path(g, 1)), dtype=float)
        if backend == 'toppra':
            _, _, bounded_cls = _toppra_modules()
            self._vel, acc = _constraints(self._vmax, self._amax)
            self._acc = copy.copy(acc)      # own ``scale``; the limits arrays are shared
            self._acc.scale = np.ones(len(self.gridpoints))
            if self.bound is not None:
                self._vel = bounded_cls(self._vmax.copy(), self.bound)

    def solve(self, scale: np.ndarray | None = None):
        """
        Return (trajectory, gridpoint_times), or (None, None) when TOPP-RA found no profile.

        ``trajectory(t, order)`` is the constant-path-acceleration profile (positions at
        order 0, velocities 1, accelerations 2; :class:`~hacoll_ros.core.planning.topp_box.
        ConstAccelProfile`, or toppra's ParametrizeConstAccel result with the ``toppra``
        backend); ``gridpoint_times`` the time at which it passes each gridpoint.
        """
        if self.backend == 'numpy':
            prof = topp_box.solve(self.path, self.gridpoints, self._vmax, self._amax,
                                  scale=scale, speed_bound=self.bound)
            if prof is None:
                LOG.debug('TOPP-RA found no profile')
                return None, None
            return prof, prof.times
        self._acc.scale = np.ones(len(self.gridpoints)) if scale is None else \
            np.asarray(scale, dtype=float)
        algo = self._ta.algorithm.TOPPRA([self._vel, self._acc], self.path,
                                         gridpoints=self.gridpoints,
                                         parametrizer='ParametrizeConstAccel')
        try:
            traj = algo.compute_trajectory(0.0, 0.0)
        except Exception as exc:  # noqa: BLE001 - toppra raises plain exceptions on failure
            LOG.debug('TOPP-RA failed: %s', exc)
            traj = None
        if traj is None:
            return None, None
        # time at each gridpoint of the constant-path-acceleration profile
        sd = np.asarray(algo.problem_data.sd_vec, dtype=float)
        dt = 2.0 * np.diff(self.gridpoints) / np.maximum(sd[:-1] + sd[1:], 1e-12)
        return traj, np.concatenate([[0.0], np.cumsum(dt)])


def _sample_times(knot_t: np.ndarray, num_points: int) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the output times and the index of each waypoint among them.

    The times are the waypoint times ``knot_t`` plus even subdivisions of every gap longer
    than duration / (num_points - 1).
    """
    dt = float(knot_t[-1]) / max(num_points - 1, 1)
    counts = np.maximum(1, np.ceil(np.diff(knot_t) / dt - 1e-9).astype(int))
    at_knot = np.concatenate([[0], np.cumsum(counts)])
    seg = np.repeat(np.arange(len(counts)), counts)          # the gap of each output point
    step = np.arange(at_knot[-1]) - at_knot[seg]            # its index within the gap
    times = np.empty(at_knot[-1] + 1)
    times[:-1] = knot_t[seg] + (knot_t[seg + 1] - knot_t[seg]) * step / counts[seg]
    times[at_knot] = knot_t
    return times, at_knot


def _bound_ratio(speed_bound: SpeedBound | None, pos: np.ndarray, vel: np.ndarray) -> float:
    """Return the largest speed / allowed speed over the points (1.0 or less: within)."""
    if speed_bound is None:
        return 0.0
    moving = np.flatnonzero(np.any(vel != 0.0, axis=1))
    if moving.size == 0:
        return 0.0
    k = np.asarray(speed_bound(pos[moving], vel[moving]), dtype=float)
    return float(np.max(1.0 / np.maximum(k, 1e-300)))


def _toppra_parameterize(q: np.ndarray, vmax: np.ndarray, amax: np.ndarray,
                         opts: TimingOptions, speed_bound: SpeedBound | None = None
                         ) -> tuple | None:
    """Return times, pos, vel, acc of the ``'toppra'`` method (module notes), or None."""
    problem = ToppraProblem(q, vmax, amax, opts.grid_points, speed_bound)
    traj, grid_t = problem.solve()
    if traj is None:
        return None
    optimum = float(traj.duration)
    # per gridpoint and joint: only the joints whose quintic overshoots are slowed down
    scale = np.ones((len(problem.gridpoints), q.shape[1]))
    checks = max(opts.check_samples, 32)
    # ratios are taken to limits 0.1 % below the true ones (sampling and rounding slack)
    v_chk, a_chk = vmax * (1.0 - _MARGIN), amax * (1.0 - _MARGIN)
    best = None
    for round_ in range(opts.retime_passes + 1):
        knot_t = grid_t[problem.knots]
        times, at_knot = _sample_times(knot_t, opts.num_points)
        pos = np.asarray(traj(times), dtype=float)
        vel = np.asarray(traj(times, 1), dtype=float)
        acc = np.asarray(traj(times, 2), dtype=float)
        pos[at_knot] = q[np.searchsorted(problem.kept, np.arange(len(problem.knots)))]
        vel[0] = vel[-1] = 0.0
        rv, ra_joint = _segment_ratios(times, pos, vel, acc, v_chk, a_chk, checks,
                                       per_joint=True)
        ra = np.max(ra_joint, axis=1)
        # this round's candidate: uniformly stretched by its worst ratio (v ~ 1/k, a ~ 1/k^2,
        # positions unchanged) if it exceeds a limit anywhere
        k = max(float(rv.max()), math.sqrt(float(ra.max())), 1.0,
                _bound_ratio(speed_bound, pos, vel)) * (1.0 + 1e-9)
        if best is None or k * times[-1] < best[0][-1]:
            best = (times * k, pos, vel / k, acc / k ** 2)
        bad = np.flatnonzero(ra > 1.0)
        if bad.size == 0 or round_ == opts.retime_passes or \
                best[0][-1] <= (1.0 + opts.optimum_slack) * optimum:
            break
        # per bad segment, the gridpoints under it and its neighbours (the quintic's overshoot
        # comes from an acceleration jump inside or next to it) get the overshooting joints'
        # bound divided by their overshoot (the largest division where windows overlap)
        n = len(times)
        lo = times[np.maximum(bad - 1, 0)]
        hi = times[np.minimum(bad + 2, n - 1)]
        under = (grid_t[None] >= lo[:, None] - 1e-12) & (grid_t[None] <= hi[:, None] + 1e-12)
        over = ra_joint[bad]                                             # (bad, dof)
        factor = np.where(over > 1.0, 1.0 / np.where(over > 1.0, over, 1.0), 1.0)
        scale = scale * np.min(np.where(under[:, :, None], factor[:, None, :], 1.0), axis=0)
        traj, grid_t = problem.solve(scale)
        if traj is None:
            break
    times, pos, vel, acc = best
    return times, pos, vel, acc


def time_parameterize(waypoints: np.ndarray, options: TimingOptions | None = None,
                      joint_names: tuple[str, ...] = (),
                      speed_bound: SpeedBound | None = None) -> TimedTrajectory:
    """
    Time the waypoints (W, dof), rad, within the limits of ``options``.

    ``speed_bound`` (optional, :data:`SpeedBound`; the planner's human-aware timing from the
    map, :mod:`hacoll_ros.core.planning.map_timing`): with ``'toppra'`` the path speed at every
    TOPP-RA gridpoint is also at most ``speed_bound(q(s), q'(s))``; with either method the
    result is stretched uniformly (positions unchanged) until every output point's velocity
    is within the bound. None (the default): exactly the timing without it.

    Returns
    -------
    TimedTrajectory
        Strictly increasing times from 0; start and goal exactly the first and last waypoint,
        zero velocity there. ``'toppra'``: the W waypoints (unchanged, W to W + num_points - 1
        points with the subdivisions of long gaps) sampled from the time-optimal profile;
        ``'spline_scaling'``: the W waypoints with the velocities and accelerations of the
        clamped cubic spline. The controller's quintic between the points
        respects the velocity and acceleration limits.

    """
    opts = options or TimingOptions()
    q = np.asarray(waypoints, dtype=float)
    if q.ndim != 2 or q.shape[0] < 2:
        raise ConfigError(f'waypoints must be (W >= 2, dof), got {q.shape}')
    if not np.all(np.isfinite(q)):
        raise ConfigError('waypoints contain NaN or inf')
    vmax, amax = opts.limits(q.shape[1])
    if opts.method == 'toppra':
        if float(np.max(np.abs(q - q[0]))) <= 1e-12:   # no motion: a rest trajectory
            zero = np.zeros((2, q.shape[1]))
            return TimedTrajectory(np.array([0.0, opts.min_segment]), q[[0, -1]], zero, zero,
                                   tuple(joint_names))
        out = _toppra_parameterize(q, vmax, amax, opts, speed_bound)
        if out is not None:
            return TimedTrajectory(*out, tuple(joint_names))
        LOG.warning('TOPP-RA found no time parameterization of a %d-waypoint path; using '
                    'spline scaling', q.shape[0])
    times, pos, vel, acc = _spline_scaling(q, vmax, amax, opts)
    k = _bound_ratio(speed_bound, pos, vel) * (1.0 + 1e-9)
    if k > 1.0:     # v ~ 1/k, a ~ 1/k^2: the limits still hold
        times, vel, acc = times * k, vel / k, acc / k ** 2
    return TimedTrajectory(times, pos, vel, acc, tuple(joint_names))


def _spline_scaling(q: np.ndarray, vmax: np.ndarray, amax: np.ndarray,
                    opts: TimingOptions) -> tuple:
    """Return times, pos, vel, acc of the ``'spline_scaling'`` method (module notes)."""
    dof = q.shape[1]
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
    return times, q.copy(), vel, acc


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
