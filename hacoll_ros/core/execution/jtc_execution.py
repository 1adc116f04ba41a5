"""
Trajectory execution as ros2_controllers' JointTrajectoryController does it, without ROS.

The pure core of ``mock_ur_controller`` (:mod:`hacoll_ros.nodes.mock_ur_controller`); the
message rules (names, sizes, increasing times, limits) are checked by
:func:`hacoll_ros.ros.trajectory_conversions.check_jtc_trajectory` before a trajectory gets here.

- :class:`Spline` is the controller's segment interpolation: per segment quintic when both
  points carry positions, velocities and accelerations, cubic with positions and velocities,
  linear with positions only (``interpolate_between_points`` of ros2_controllers).
- :class:`JointTrajectoryData` is one received trajectory as arrays (controller joint order).
- :class:`TrajectoryExecutor` runs them: the replacement semantics of the JTC (a trajectory
  with start 0 replaces the running one at once, from the current state; a start in the future
  takes over then; points already in the past are dropped; :meth:`TrajectoryExecutor.stop`
  holds; the node refuses a message without points, as the JTC does), the
  segment from the current state to the first point when that point's ``time_from_start`` is
  > 0, and the UR speed slider (``speed_scaling`` in [0, 1] scales the trajectory time axis as
  the scaled JTC does: at 0.5 a motion takes twice as long; at 0 it pauses).

Times are integer nanoseconds on the caller's clock (``now_ns``); trajectory times are seconds.
Positions rad, velocities rad/s, accelerations rad/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import logging
from typing import Sequence

import numpy as np

from hacoll_ros.core.errors import ConfigError, HacollError

LOG = logging.getLogger(__name__)

#: Goal states of :attr:`TrajectoryExecutor.goal` (``state``).
IDLE, PENDING, EXECUTING, SUCCEEDED, STOPPED, REPLACED = (
    'idle', 'pending', 'executing', 'succeeded', 'stopped', 'replaced')
#: Rejection reason of a trajectory that does not start at the current state.
START_MISMATCH = 'start_mismatch'
#: A trajectory's first point is "at the start" when its time is within this of the takeover.
_TIME_EPS = 1e-6


class TrajectoryRejected(HacollError):
    """A trajectory the executor refuses; ``reason`` is the counter key, the text the detail."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


def _rows(values, shape: tuple[int, int], name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != shape:
        raise ConfigError(f'{name} has shape {arr.shape}, expected {shape}')
    return arr


@dataclass(frozen=True)
class JointTrajectoryData:
    """
    One trajectory message as arrays, columns in the controller's joint order.

    Parameters
    ----------
    times
        ``time_from_start`` of the points, s, (M,), M >= 1, strictly increasing, >= 0.
    positions
        (M, dof) rad, finite.
    velocities, accelerations
        (M, dof) rad/s and rad/s^2; a row of NaN where a point carries none; ``None`` = none.
    start_ns
        ``header.stamp`` in ns; 0 = start on arrival.

    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None = None
    accelerations: np.ndarray | None = None
    start_ns: int = 0

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=float).reshape(-1)
        pos = np.asarray(self.positions, dtype=float)
        if times.size < 1 or pos.ndim != 2 or pos.shape[0] != times.size:
            raise ConfigError(f'trajectory needs M >= 1 times and (M, dof) positions, got '
                              f'{times.shape} and {pos.shape}')
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(pos))):
            raise ConfigError('trajectory times and positions must be finite')
        if times[0] < 0 or np.any(np.diff(times) <= 0):
            raise ConfigError('trajectory times must be >= 0 and strictly increasing')
        object.__setattr__(self, 'times', times)
        object.__setattr__(self, 'positions', pos)
        for name in ('velocities', 'accelerations'):
            value = getattr(self, name)
            if value is None:
                value = np.full(pos.shape, np.nan)
            value = _rows(value, pos.shape, name)
            partial = np.isnan(value).any(axis=1) & ~np.isnan(value).all(axis=1)
            if partial.any() or np.isinf(value).any():
                raise ConfigError(f'{name}: every point has all values finite or none')
            object.__setattr__(self, name, value)
        object.__setattr__(self, 'start_ns', int(self.start_ns))

    @property
    def dof(self) -> int:
        """Return the number of joints."""
        return int(self.positions.shape[1])


class Spline:
    """
    Piecewise polynomial through knots, as the JointTrajectoryController interpolates.

    Parameters
    ----------
    times
        (M,) s, strictly increasing.
    positions
        (M, dof) rad.
    velocities, accelerations
        (M, dof) or ``None``; a NaN row = that knot carries none. A segment is quintic when
        both its knots carry velocities and accelerations, cubic when both carry velocities,
        else linear (the velocity jumps at its knots).

    """

    def __init__(self, times: np.ndarray, positions: np.ndarray,
                 velocities: np.ndarray | None = None,
                 accelerations: np.ndarray | None = None) -> None:
        self.times = np.asarray(times, dtype=float).reshape(-1)
        self.positions = np.asarray(positions, dtype=float)
        M, dof = self.positions.shape
        if self.times.size != M or M < 1:
            raise ConfigError(f'{self.times.size} knot times for {M} knot positions')
        if np.any(np.diff(self.times) <= 0):
            raise ConfigError('knot times must be strictly increasing')
        vel = np.full((M, dof), np.nan) if velocities is None else \
            np.asarray(velocities, dtype=float).reshape(M, dof)
        acc = np.full((M, dof), np.nan) if accelerations is None else \
            np.asarray(accelerations, dtype=float).reshape(M, dof)
        self.velocities, self.accelerations = vel, acc
        has_v = ~np.isnan(vel).any(axis=1)
        has_a = has_v & ~np.isnan(acc).any(axis=1)
        quintic = has_a[:-1] & has_a[1:]
        cubic = has_v[:-1] & has_v[1:] & ~quintic
        kinds = np.where(quintic, 'quintic', np.where(cubic, 'cubic', 'linear'))
        self.kinds = tuple(kinds.tolist())
        # coefficients of p(s) = sum_k c_k s^k, s in [0, 1] over each segment, all at once
        T = np.diff(self.times)[:, None]                           # (S, 1)
        p0, p1 = self.positions[:-1], self.positions[1:]
        v0 = np.where(cubic[:, None] | quintic[:, None], vel[:-1] * T, 0.0)
        v1 = np.where(cubic[:, None] | quintic[:, None], vel[1:] * T, 0.0)
        a0 = np.where(quintic[:, None], acc[:-1] * T ** 2, 0.0)
        a1 = np.where(quintic[:, None], acc[1:] * T ** 2, 0.0)
        c = self._coeffs = np.zeros((max(M - 1, 0), 6, dof))
        c[:, 0] = p0
        lin, cub, qui = ~(cubic | quintic), cubic, quintic
        c[lin, 1] = (p1 - p0)[lin]
        c[cub, 1] = v0[cub]
        c[cub, 2] = (3 * (p1 - p0) - 2 * v0 - v1)[cub]
        c[cub, 3] = (2 * (p0 - p1) + v0 + v1)[cub]
        c[qui, 1] = v0[qui]
        c[qui, 2] = 0.5 * a0[qui]
        c[qui, 3] = (10 * (p1 - p0) - 6 * v0 - 4 * v1 - 1.5 * a0 + 0.5 * a1)[qui]
        c[qui, 4] = (-15 * (p1 - p0) + 8 * v0 + 7 * v1 + 1.5 * a0 - a1)[qui]
        c[qui, 5] = (6 * (p1 - p0) - 3 * v0 - 3 * v1 - 0.5 * a0 + 0.5 * a1)[qui]

    @property
    def start(self) -> float:
        """Return the time of the first knot, s."""
        return float(self.times[0])

    @property
    def end(self) -> float:
        """Return the time of the last knot, s."""
        return float(self.times[-1])

    def kind(self) -> str:
        """Return the interpolation of the segments: one kind, or ``'mixed'``."""
        kinds = set(self.kinds)
        return kinds.pop() if len(kinds) == 1 else ('none' if not kinds else 'mixed')

    def sample(self, t: float | Sequence[float] | np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Positions, velocities and accelerations at time(s) ``t``.

        Before the first knot the first knot's position is held, after the last the last's
        (velocity and acceleration zero there).

        Returns
        -------
        p, v, a
            (dof,) each for a scalar ``t``, (N, dof) for N times.

        """
        scalar = np.ndim(t) == 0
        ts = np.atleast_1d(np.asarray(t, dtype=float))
        dof = self.positions.shape[1]
        p = np.empty((ts.size, dof))
        v = np.zeros((ts.size, dof))
        a = np.zeros((ts.size, dof))
        before = ts < self.times[0]
        after = ts >= self.times[-1]
        p[before] = self.positions[0]
        p[after] = self.positions[-1]
        inside = ~(before | after)
        if inside.any():
            tin = ts[inside]
            seg = np.clip(np.searchsorted(self.times, tin, side='right') - 1, 0,
                          len(self.kinds) - 1)
            T = (self.times[seg + 1] - self.times[seg])[:, None]
            s = ((tin - self.times[seg])[:, None]) / T
            c = self._coeffs[seg]                                  # (n, 6, dof)
            powers = s ** np.arange(6)[None, :]                    # (n, 6): s^0 .. s^5
            k = np.arange(6, dtype=float)
            p[inside] = np.einsum('nk,nkd->nd', powers, c)
            v[inside] = np.einsum('nk,nkd->nd', k[1:] * powers[:, :5], c[:, 1:]) / T
            a[inside] = np.einsum('nk,nkd->nd', (k[2:] * (k[2:] - 1)) * powers[:, :4],
                                  c[:, 2:]) / T ** 2
        if scalar:
            return p[0], v[0], a[0]
        return p, v, a


@dataclass(frozen=True)
class ExecutionOptions:
    """
    Options of :class:`TrajectoryExecutor`.

    Parameters
    ----------
    start_tolerance
        rad, per joint: a trajectory that takes over at or after its first point (first
        ``time_from_start`` 0 with start now, or a start stamp in the past) must command a
        position within this of the current state at the takeover, else it is rejected
        (``start_mismatch``) and the current motion goes on.

    """

    start_tolerance: float = 0.05

    def __post_init__(self) -> None:
        if not (np.isfinite(self.start_tolerance) and self.start_tolerance > 0):
            raise ConfigError(f'start_tolerance must be > 0 rad, got {self.start_tolerance}')


@dataclass
class Prepared:
    """A trajectory checked against the state it takes over from, ready to run."""

    data: JointTrajectoryData
    start_ns: int                   # when it takes over (clock of ``now_ns``)
    tau0: float                     # trajectory time at the takeover, s
    spline: Spline                  # what is executed, in trajectory time
    prepended: bool                 # the current state was added as the first knot
    goal_id: int = 0

    def knots_from_takeover(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Knots executed from the takeover on: times (s, the takeover at 0), positions, etc.

        With the current state prepended it is the first knot; otherwise the knots after the
        takeover time (the commanded state at the takeover is checked by ``start_tolerance``).
        """
        sp = self.spline
        keep = sp.times > self.tau0 + _TIME_EPS
        if self.prepended:
            keep[0] = True
        t = sp.times[keep]
        return t - (t[0] if self.prepended else self.tau0), sp.positions[keep], \
            sp.velocities[keep], sp.accelerations[keep]


@dataclass
class _Motion:
    spline: Spline
    tau: float
    goal_id: int
    end_tau: float = field(init=False)

    def __post_init__(self) -> None:
        self.end_tau = self.spline.end


class TrajectoryExecutor:
    """
    Execute joint trajectories with the JointTrajectoryController's semantics.

    Parameters
    ----------
    initial_positions
        (dof,) rad, where the arm is at start (held).
    options
        :class:`ExecutionOptions`.
    now_ns
        The clock at start, ns.

    """

    def __init__(self, initial_positions: Sequence[float], options: ExecutionOptions,
                 now_ns: int = 0) -> None:
        q = np.asarray(initial_positions, dtype=float).reshape(-1)
        if q.size < 1 or not np.all(np.isfinite(q)):
            raise ConfigError(f'initial positions must be finite, got {q.tolist()}')
        self.options = options
        self.dof = q.size
        self._q = q.copy()
        self._v_tau = np.zeros(self.dof)        # d q / d tau of the running motion
        self._a_tau = np.zeros(self.dof)
        self._scaling = 1.0
        self._now = int(now_ns)
        self._motion: _Motion | None = None
        self._pending: Prepared | None = None
        self._next_id = 1
        self.counts = {'accepted': 0, 'replaced': 0, 'completed': 0, 'stops': 0,
                       'rejected': {}}
        self.goal: dict = {'id': 0, 'state': IDLE}
        self._motion_goal: dict = self.goal         # the goal of the running motion
        #: ``(reason, detail)`` of the last refused trajectory, or None.
        self.last_rejection: tuple[str, str] | None = None

    # -- state ---------------------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """Return the current positions, rad (a copy)."""
        return self._q.copy()

    @property
    def velocities(self) -> np.ndarray:
        """Return the current velocities in wall time, rad/s (trajectory rate x scaling)."""
        return self._v_tau * self._scaling

    @property
    def accelerations(self) -> np.ndarray:
        """Return the current accelerations in wall time, rad/s^2."""
        return self._a_tau * self._scaling ** 2

    @property
    def busy(self) -> bool:
        """Tell whether a motion runs or waits for its start time."""
        return self._motion is not None or self._pending is not None

    def reject(self, reason: str, detail: str) -> None:
        """Count a trajectory refused by ``reason`` (also those refused before the executor)."""
        self.counts['rejected'][reason] = self.counts['rejected'].get(reason, 0) + 1
        self.last_rejection = (reason, detail)
        LOG.debug('trajectory rejected (%s): %s', reason, detail)

    # -- time ----------------------------------------------------------------------------
    def advance(self, now_ns: int, speed_scaling: float) -> list[str]:
        """
        Move the state to ``now_ns`` at ``speed_scaling`` (in [0, 1]); return the events.

        Events: ``'started'`` (a pending trajectory took over), ``'completed'``,
        ``'rejected'`` (a pending one no longer starts at the state at its start time; the
        reason is in :attr:`last_rejection`, the running motion and its goal go on).
        """
        s = float(speed_scaling)
        if not (0.0 <= s <= 1.0):
            raise ConfigError(f'speed_scaling must be in [0, 1], got {speed_scaling}')
        events: list[str] = []
        now_ns = int(now_ns)
        if self._pending is not None and self._pending.start_ns <= now_ns:
            pending, self._pending = self._pending, None
            self._run_to(pending.start_ns, s, events)
            try:
                self._take_over(self._prepare(pending.data, pending.start_ns,
                                              goal_id=pending.goal_id), replacing=True)
                events.append('started')
            except TrajectoryRejected as exc:
                self.reject(exc.reason, str(exc))
                if self._motion is not None:     # the running motion goes on: its goal
                    self.goal = self._motion_goal
                else:
                    self.goal = {**self.goal, 'state': 'rejected', 'reason': str(exc)}
                events.append('rejected')
        self._run_to(now_ns, s, events)
        self._scaling = s
        return events

    def _run_to(self, now_ns: int, scaling: float, events: list[str]) -> None:
        dt = max(0, now_ns - self._now) * 1e-9
        self._now = max(self._now, now_ns)
        motion = self._motion
        if motion is None:
            return
        motion.tau += scaling * dt
        p, v, a = motion.spline.sample(motion.tau)
        self._q, self._v_tau, self._a_tau = p, v, a
        self._scaling = scaling
        if motion.tau >= motion.end_tau:
            self._q = motion.spline.positions[-1].copy()
            self._v_tau = np.zeros(self.dof)
            self._a_tau = np.zeros(self.dof)
            self._motion = None
            self.counts['completed'] += 1
            if self.goal.get('id') == motion.goal_id:
                self.goal = {**self.goal, 'state': SUCCEEDED, 'progress_s': motion.end_tau}
            events.append('completed')
        elif self.goal.get('id') == motion.goal_id:
            self.goal['progress_s'] = round(motion.tau, 6)

    def predicted_state(self, at_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions and trajectory-time derivatives at ``at_ns`` if nothing else arrives."""
        motion = self._motion
        if motion is None or at_ns <= self._now:
            return self._q.copy(), self._v_tau.copy(), self._a_tau.copy()
        tau = motion.tau + self._scaling * (at_ns - self._now) * 1e-9
        if tau >= motion.end_tau:
            return motion.spline.positions[-1].copy(), np.zeros(self.dof), np.zeros(self.dof)
        return motion.spline.sample(tau)

    # -- input ---------------------------------------------------------------------------
    def prepare(self, data: JointTrajectoryData, now_ns: int) -> Prepared:
        """
        Check ``data`` against the state it would take over from; TrajectoryRejected if not.

        The state is the current one (start 0 or in the past) or the one predicted at a future
        start. Nothing changes until :meth:`accept`.
        """
        if data.dof != self.dof:
            raise TrajectoryRejected('wrong_joints', f'trajectory has {data.dof} joints, the '
                                     f'controller {self.dof}')
        start = data.start_ns if data.start_ns > 0 else int(now_ns)
        return self._prepare(data, start, now_ns=int(now_ns))

    def _prepare(self, data: JointTrajectoryData, start_ns: int, goal_id: int = 0,
                 now_ns: int | None = None) -> Prepared:
        now = self._now if now_ns is None else now_ns
        takeover = max(start_ns, now)
        tau0 = max(0.0, (takeover - start_ns) * 1e-9)
        q, v, a = self.predicted_state(takeover)
        if data.times[-1] <= tau0:
            raise TrajectoryRejected('in_past', f'the trajectory ends {data.times[-1]:.3f} s '
                                     f'after its start, {tau0:.3f} s ago')
        if data.times[0] > tau0 + _TIME_EPS:
            # the controller interpolates from the current state to the first point
            times = np.concatenate([[tau0], data.times])
            pos = np.vstack([q, data.positions])
            vel = np.vstack([v, data.velocities])
            acc = np.vstack([a, data.accelerations])
            if np.isnan(data.velocities[0]).any():
                vel[0] = np.nan
            if np.isnan(data.accelerations[0]).any():
                acc[0] = np.nan
            prepended = True
        else:
            times, pos, vel, acc = (data.times, data.positions, data.velocities,
                                    data.accelerations)
            prepended = False
        spline = Spline(times, pos, vel, acc)
        if not prepended:
            commanded = spline.sample(tau0)[0]
            dev = np.abs(commanded - q)
            if float(dev.max()) > self.options.start_tolerance:
                j = int(np.argmax(dev))
                raise TrajectoryRejected(
                    START_MISMATCH, f'the trajectory starts {float(dev[j]):.4f} rad from the '
                    f'current state at joint {j} (start_tolerance '
                    f'{self.options.start_tolerance:g} rad)')
        return Prepared(data, start_ns, tau0, spline, prepended, goal_id)

    def accept(self, prepared: Prepared) -> int:
        """Run (or schedule) a prepared trajectory; return its goal id."""
        goal_id = self._next_id
        self._next_id += 1
        prepared.goal_id = goal_id
        self.counts['accepted'] += 1
        if self._pending is not None:
            self.counts['replaced'] += 1        # a scheduled one never ran
            self._pending = None
        info = {'id': goal_id, 'points': int(prepared.data.times.size),
                'interpolation': prepared.spline.kind(),
                'duration_s': round(float(prepared.data.times[-1]), 6),
                'start_ns': prepared.start_ns, 'progress_s': round(prepared.tau0, 6)}
        if prepared.start_ns > self._now:
            self._pending = prepared
            self.goal = {**info, 'state': PENDING}
            return goal_id
        self.goal = {**info, 'state': EXECUTING}
        self._take_over(prepared, replacing=True)
        return goal_id

    def _take_over(self, prepared: Prepared, replacing: bool) -> None:
        if replacing and self._motion is not None:
            self.counts['replaced'] += 1
        self._motion = _Motion(prepared.spline, prepared.tau0, prepared.goal_id)
        if self.goal.get('id') == prepared.goal_id:
            self.goal['state'] = EXECUTING
            self._motion_goal = self.goal

    def stop(self) -> None:
        """Cancel the running and the scheduled trajectory and hold the current position."""
        self.counts['stops'] += 1
        if self._motion is not None or self._pending is not None:
            self.goal = {**self.goal, 'state': STOPPED}
        self._motion = self._pending = None
        self._v_tau = np.zeros(self.dof)
        self._a_tau = np.zeros(self.dof)
