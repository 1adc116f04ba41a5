"""
Speed and separation monitoring (ISO/TS 15066): how fast the running motion may go on.

ISO/TS 15066 lets the arm move as long as the measured separation stays at least the
protective separation distance::

    S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z             [m]

(``v_h`` the person's speed, ``T_r`` the reaction time, ``T_s`` / ``S_s`` the arm's stopping
time and distance, ``v_r`` its speed, ``C`` the intrusion (separation) distance, ``Z`` the
sensing and position uncertainty). A speed and separation monitor limits the arm's speed so
that this holds, slowing as the person comes closer and stopping only when it must.

Here the arm follows a planned path (a :class:`~hacoll_ros.core.planning.timing.TimedTrajectory`,
its *base*: nominal timing, path time ``tau``) at a *speed fraction* ``s`` in [0, 1] of its nominal
rate. The robot terms are measured along that path rather than bounded by a scalar: at a path point
``tau_i`` and fraction ``s``, the arm keeps moving along the path at rate ``s`` for the reaction
and then brakes (on average at half that rate), so it sweeps the path from ``tau_i`` to ``tau_i + s
(T_r + T_s(s) / 2)``; every configuration of that window must keep::

    clearance_l >= C + Z + v_l t + a_h t^2 / 2                 [m]

(the link's approach ``v_l`` may speed up at ``a_h`` = ``approach_acceleration`` until
:data:`STANDARD_SPEED`, :func:`closing`: a hand that holds still may start towards the arm,
and its measured speed shows that only later) with ``t`` the time since the frame at which
the arm is at that configuration (at most
``T_r + T_s(s)``: the time-resolved, integral form of S_p: the person can have closed no more
than their approach up to then; the scalar form, the closing over ``T_r + T_s(s)``, for every
configuration is the supervisor's exact stop check, which decides a halt), against every
link ``l`` of the current bodies (their capsules; ``clearance_l`` the link's
clearance to that configuration, ``v_l`` its *approach speed*: :func:`approach`).

The approach speed is ISO/TS 15066's v_h, the person's speed *towards* the robot: the
component of the link's velocity (measured over the live layer's ``speed_window``, the
velocity of its point nearest the configuration, interpolated between the velocities of its
axis ends) along the direction to the configuration's nearest sphere, floored at
``approach_floor`` (a hand that holds still or withdraws still counts that fast), never above
the body's measured speed. Where the direction is unknown (a link end not in the reference
frame, a body's first frames) it is the body's full measured speed. ``human_speed`` chooses
``'directed'`` (default, the above), ``'measured'`` (the undirected speed of the fastest
joint, the monitor before directed speeds) or ``'standard'`` (ISO/TS 15066's default
:data:`STANDARD_SPEED`, 1.6 m/s, or the directed speed where that is higher).
``T_s(s) = s T_1 + ramp`` is the stopping time of the monitor's brake
(:func:`hacoll_ros.core.execution.monitor.brake`: ``max |q'| / (0.9 a_max)`` plus its acceleration
ramps) from fraction ``s`` of the fastest nominal joint speed in the window. The largest
fraction of :data:`FRACTIONS` that keeps it at a point is that point's *cap*
(:func:`speed_caps`; 0 where none does: the path is *blocked* there while the person stays).
A point whose window never comes closer to the bodies moves away from them: it needs S_p
without the buffer, at up to :data:`RETREAT_FRACTION` (the robot's speed *towards* the
person is what S_p counts; a held arm may leave a person who works beside it).

:func:`retime` turns the caps into the motion sent to the controller: the same path, its
rate limited by the caps ahead (it slows before it reaches a close person, not when it is
there) and by the joint accelerations (a time-optimal forward / backward pass over the path's
samples, TOPP-style, within ``a_max``), starting from the rate the running motion has at the
join. Where a cap is 0 ahead, the retimed motion comes to rest on the path before it. Pure
numpy.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import functools

import numpy as np

from hacoll_ros.core.config import checked_flag, checked_number
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.layers.live_human import BodyCapsules, FAR, segment_distances
from hacoll_ros.core.execution.monitor import LiveConstraint, MonitorOptions, within_limits
from hacoll_ros.core.planning.timing import TimedTrajectory
from hacoll_ros.core.pose_math import row_norms

#: The speed fractions the monitor chooses from, fastest first.
FRACTIONS = np.array([1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.35, 0.3, 0.25, 0.2, 0.15, 0.1,
                      0.05])
#: s of path time between the samples of the path the caps and the retiming use (at most).
PATH_STEP = 0.04
#: s, the brake's two acceleration ramps (:func:`hacoll_ros.core.execution.monitor.brake`).
STOP_RAMPS = 0.2
#: Largest speed fraction of a motion that moves away from a body closer than S_p.
RETREAT_FRACTION = 0.3
#: m a motion that moves away may lose between samples (their sampling, not an approach).
RETREAT_TOLERANCE = 0.005
#: m/s, ISO/TS 15066's default human approach speed (``human_speed: standard``).
STANDARD_SPEED = 1.6
#: Times on which the links' approach is tabulated for the time-resolved S_p of the caps.
_TIME_STEPS = 24
#: Indices in FRACTIONS of the fractions a motion that moves away may keep (RETREAT_FRACTION).
_AWAY = np.flatnonzero(FRACTIONS <= RETREAT_FRACTION)
#: How the monitor takes the human speed v_h (:func:`approach`).
HUMAN_SPEEDS = ('directed', 'measured', 'standard')
#: How a plan beside the live bodies is chosen (:attr:`SsmOptions.plan_selection`).
PLAN_SELECTIONS = ('arrival', 'cost')


@dataclass(frozen=True)
class SsmOptions:
    """
    Options of the speed and separation monitor.

    Parameters
    ----------
    enabled
        True: the running motion is slowed (and stopped only when zero is the only safe
        speed) to keep S_p; False: the stop-only monitor (a stop whenever the remaining
        motion comes within the speed-inflated protective distance of a body).
    reaction_time
        T_r, s (> 0): from a skeleton frame to the controller following the reaction
        (tracking and decision delay plus the join lead time).
    position_uncertainty
        Z_d + Z_r, m (>= 0), added to the separation distance C.
    rescale_threshold
        Change of the speed fraction (0..1) ahead that is worth a new trajectory when it
        may go faster (a slower one is always sent).
    rescale_interval
        s, least time between two faster continuations (slower ones are never delayed).
    headroom
        Share (0, 1] of the joint acceleration limit the nominal timing of a monitored plan
        uses: the rest lets the monitor slow the arm along its path where the nominal timing
        is at the limit (a time-optimal timing is there most of the time).
    horizon
        s of nominal path time ahead the caps are computed over.
    buffer
        m the caps keep beyond S_p (>= 0), so that a person who moves a little closer does
        not at once leave the arm's speed above what S_p allows (only that halts it).
    human_speed
        v_h of S_p (:func:`approach`): ``'directed'`` each link's measured speed towards the
        arm's nearest point, ``'measured'`` the body's undirected measured speed,
        ``'standard'`` ISO/TS 15066's 1.6 m/s or the directed speed where higher.
    approach_floor
        m/s (>= 0), the least directed approach speed (a link that holds still or moves
        away counts this fast).
    approach_acceleration
        m/s^2 (>= 0), how fast a link's approach may speed up after the frame
        (:func:`closing`): during the reaction and the stop a link that holds still may start
        towards the arm, and its measured speed shows that only a ``speed_window`` later.
        0: the approach speed of the frame holds throughout (the monitor before this bound).
    plan_selection
        How a plan made beside the live bodies is chosen among the planner's candidates that
        pass every check (:func:`live_constraint`): ``'arrival'`` (default) the one the
        monitor runs to the goal soonest from its start against the bodies now
        (:func:`monitored_duration`; ties and plans no speed can drive: the STOMP cost), or
        ``'cost'`` the cheapest STOMP result (the planner's order without a monitor).

    """

    enabled: bool = True
    reaction_time: float = 0.2
    position_uncertainty: float = 0.0
    rescale_threshold: float = 0.1
    rescale_interval: float = 0.2
    headroom: float = 0.8
    horizon: float = 2.5
    buffer: float = 0.05
    human_speed: str = 'directed'
    approach_floor: float = 0.1
    approach_acceleration: float = 0.75
    plan_selection: str = 'arrival'

    def __post_init__(self) -> None:
        object.__setattr__(self, 'enabled', checked_flag('ssm', 'enabled', self.enabled))
        for name, strict in (('reaction_time', True), ('position_uncertainty', False),
                             ('rescale_threshold', True), ('rescale_interval', False),
                             ('headroom', True), ('horizon', True), ('buffer', False),
                             ('approach_floor', False), ('approach_acceleration', False)):
            object.__setattr__(self, name, checked_number('ssm', name, getattr(self, name),
                                                          strict))
        if self.headroom > 1.0:
            raise ConfigError(f'ssm headroom must be in (0, 1], got {self.headroom!r}')
        if self.human_speed not in HUMAN_SPEEDS:
            raise ConfigError(f'ssm human_speed must be one of {", ".join(HUMAN_SPEEDS)}, '
                              f'got {self.human_speed!r}')
        if self.plan_selection not in PLAN_SELECTIONS:
            raise ConfigError(f'ssm plan_selection must be one of {", ".join(PLAN_SELECTIONS)}'
                              f', got {self.plan_selection!r}')

    def planning_capsules(self, capsules: BodyCapsules, speedup: bool = True) -> BodyCapsules:
        """
        Return the bodies as the planner's live constraint sees them under this monitor.

        The passable distance C + Z + ``buffer`` + v_h T_r + v_0 ramps, v_h the body's
        measured (undirected) speed and v_0 ``approach_floor`` (the plan's own direction is
        not known yet): at a body that holds still, what the caps need at the slowest
        fraction (C + Z + ``buffer`` + v_0 (T_r + ramps) + the speed-up over that time,
        ``approach_acceleration`` (T_r + ramps)^2 / 2), so that a path that keeps it can be
        driven at some speed; the monitor scales the speed for the rest of S_p. With
        ``human_speed`` ``'measured'`` v_h stands for v_0 too; with ``'standard'`` v_h is at
        least :data:`STANDARD_SPEED` over T_r + ramps. ``speedup`` False: without the speed-up
        (a plan that may pass where the monitor halts while a hand holds still close by).
        """
        # a body that holds still may start towards the arm within T_r + ramps
        speedup = (0.5 * self.approach_acceleration * (self.reaction_time + STOP_RAMPS) ** 2
                   if speedup else 0.0)
        if self.human_speed == 'directed':
            return capsules.with_horizon(self.reaction_time, self.position_uncertainty
                                         + self.buffer + self.approach_floor * STOP_RAMPS
                                         + speedup)
        if self.human_speed == 'standard':
            speed = np.zeros(len(capsules)) if capsules.speed is None else capsules.speed
            capsules = dataclasses.replace(capsules, speed=np.maximum(speed, STANDARD_SPEED))
        return capsules.with_horizon(self.reaction_time + STOP_RAMPS,
                                     self.position_uncertainty + self.buffer + speedup)

    def cost_margin(self, capsules: BodyCapsules, base: float, max_velocity,
                    max_acceleration) -> float:
        """
        Return m beyond the passable distance where the planner's live cost starts.

        The rest of S_p at full speed: v_h (T_1 + ramps) + ``buffer`` with T_1 the brake
        from ``max_velocity`` at ``max_acceleration`` (rad/s, rad/s^2, per joint), at least
        ``base`` (the monitor's ``cost_margin``): a plan that keeps it can be driven at full
        speed past the person as they are now; closer, the monitor slows it.
        """
        t1 = float(np.max(np.asarray(max_velocity, dtype=float)
                          / (0.9 * np.asarray(max_acceleration, dtype=float))))
        v_h = capsules.max_speed
        if self.human_speed == 'standard':
            v_h = max(v_h, STANDARD_SPEED)
        return max(float(base), v_h * t1)


def closing(speed, t, acceleration: float):
    """
    Distance (m) a link approaching at ``speed`` (m/s) can close in ``t`` s.

    Its approach may speed up at ``acceleration`` (m/s^2) up to :data:`STANDARD_SPEED` (or its
    own speed where higher): ``v t + a t^2 / 2`` until then, that speed after. Broadcasts
    ``speed`` against ``t``.
    """
    return _closing(np.asarray(speed, dtype=float), np.asarray(t, dtype=float), acceleration)


def _closing(speed: np.ndarray, t: np.ndarray, acceleration: float) -> np.ndarray:
    """:func:`closing`'s arithmetic, in place on its full-size (broadcast) result."""
    if acceleration <= 0.0:
        return speed * t
    top = np.maximum(speed, STANDARD_SPEED)
    ramp = np.asarray(np.minimum(t, (top - speed) / acceleration))   # 0-d for scalars
    out = speed * ramp
    sq = np.square(ramp)
    sq *= 0.5 * acceleration
    out += sq
    np.subtract(t, ramp, out=ramp)
    ramp *= top
    out += ramp
    return out


def approach(capsules: BodyCapsules, points: np.ndarray, point_radii: np.ndarray,
             options: SsmOptions) -> tuple[np.ndarray, np.ndarray]:
    """
    Clearance and approach speed of every link to every configuration.

    Parameters
    ----------
    capsules
        The live bodies (N links).
    points
        Robot sphere centres, m, (M, P, 3).
    point_radii
        Sphere radii, m, (P,).
    options
        ``human_speed`` and ``approach_floor`` (module docstring).

    Returns
    -------
    gap
        Least surface-to-surface distance of each link to each configuration, m, (M, N).
    speed
        v_h of each link towards each configuration, m/s, (M, N): the velocity of the link's
        point nearest the configuration's nearest sphere along the direction to that
        sphere, at least ``approach_floor`` and at most the body's measured speed (its
        measured speed where the direction is unknown); ``'measured'``: that speed;
        ``'standard'``: at least :data:`STANDARD_SPEED`.

    """
    pts = np.asarray(points, dtype=float)
    M, P = pts.shape[0], pts.shape[1]
    N = len(capsules)
    radii = np.asarray(point_radii, dtype=float)
    if radii.shape != (P,):
        radii = np.broadcast_to(radii, (P,))
    measured = (np.zeros(N) if capsules.speed is None
                else np.asarray(capsules.speed, dtype=float))
    if N == 0:
        return np.zeros((M, 0)), np.zeros((M, 0))
    d = segment_distances(pts.reshape(-1, 3), capsules.a, capsules.b).reshape(M, P, N)
    # sphere-major (P, M, N): the least over the spheres reduces over the outer axis (fast)
    gap_all = np.subtract(d.transpose(1, 0, 2), capsules.radius[None, None, :],
                          out=np.empty((P, M, N)))
    gap_all -= radii[:, None, None]
    k = np.argmin(gap_all, axis=0)                                      # (M, N)
    gap = gap_all.min(axis=0)
    if options.human_speed == 'measured' or capsules.velocity_a is None:
        speed = np.broadcast_to(measured, (M, N)).copy()
    else:
        near = pts.reshape(-1, 3)[k + (P * np.arange(M))[:, None]]         # (M, N, 3)
        a, ab = capsules.a, capsules.b - capsules.a
        den = np.einsum('ij,ij->i', ab, ab)
        t = np.clip(np.einsum('mnk,nk->mn', near - a, ab) / np.where(den > 0, den, 1.0),
                    0.0, 1.0)
        x = a + t[..., None] * ab
        u = near - x
        u /= np.maximum(row_norms(u)[..., None], 1e-9)
        v = ((1.0 - t)[..., None] * capsules.velocity_a[None]
             + t[..., None] * capsules.velocity_b[None])
        toward = np.einsum('mnk,mnk->mn', v, u)
        speed = np.minimum(np.maximum(toward, options.approach_floor), measured[None])
        np.copyto(speed, measured[None], where=~np.isfinite(toward))     # unknown direction
        if options.human_speed == 'standard':
            speed = np.maximum(speed, STANDARD_SPEED)
    return gap, speed


def protective_clearance(capsules: BodyCapsules, points: np.ndarray, point_radii: np.ndarray,
                         horizon, options: SsmOptions) -> np.ndarray:
    """
    Least ``gap_l - closing(v_l, horizon)`` over the links of each configuration, m, (M,).

    :func:`approach`'s clearance less each link's travel towards the configuration over
    ``horizon`` s (a scalar or per configuration, (M,); :func:`closing`: the approach may
    speed up at ``approach_acceleration``): the configurations keep S_p less their own travel
    where this is at least C + Z. :data:`FAR` without bodies.
    """
    pts = np.asarray(points, dtype=float)
    if len(capsules) == 0:
        return np.full(pts.shape[0], FAR)
    gap, speed = approach(capsules, pts, point_radii, options)
    h = np.asarray(horizon, dtype=float).reshape(-1, 1)
    return (gap - closing(speed, h, options.approach_acceleration)).min(axis=1)


@dataclass(frozen=True)
class SpeedCaps:
    """
    The largest admissible speed fraction along the remaining path.

    Attributes
    ----------
    taus
        Path times of the samples, s, (n,), from the first checked point to the path's end.
    caps
        Largest fraction of :data:`FRACTIONS` that keeps S_p from each sample (0: blocked).
    clearance
        Clearance of each sample's configuration to the bodies, m (less the sampling pad).
    human_speed
        v_h used, m/s.
    stop_time
        T_1 of each sample: the brake's time from the full nominal rate, without the
        ramps, s.
    floor
        C + Z, m.
    reaction_time
        T_r, s.

    """

    taus: np.ndarray
    caps: np.ndarray
    clearance: np.ndarray
    human_speed: float
    stop_time: np.ndarray
    floor: float = 0.0
    reaction_time: float = 0.0

    def cap_at(self, tau: float) -> float:
        """Cap at path time ``tau`` (s): the least of the two samples around it."""
        k = int(np.searchsorted(self.taus, tau, side='right'))
        lo, hi = max(k - 1, 0), min(k, len(self.taus) - 1)
        return float(min(self.caps[lo], self.caps[hi]))

    def caps_at(self, taus: np.ndarray) -> np.ndarray:
        """Caps at path times ``taus`` (s): the least of the samples around each (1 beyond)."""
        taus = np.asarray(taus, dtype=float)
        k = np.searchsorted(self.taus, taus, side='right')
        lo = self.caps[np.clip(k - 1, 0, len(self.caps) - 1)]
        hi = self.caps[np.clip(k, 0, len(self.caps) - 1)]
        out = np.minimum(lo, hi)
        return np.where(taus > self.taus[-1] + 1e-9, 1.0, out)

    def blocked(self) -> float | None:
        """Path time (s) of the first blocked sample, or None."""
        k = np.flatnonzero(self.caps <= 0.0)
        return float(self.taus[k[0]]) if k.size else None

    def required_distance(self, fraction: float, k: int = 0) -> float:
        """
        S_p less the robot's own travel, m: C + Z + v_h (T_r + T_s) at ``fraction``.

        At sample ``k``; the robot's travel is in the swept window (module docstring).
        """
        return float(_need(self.floor, self.human_speed, self.reaction_time,
                           np.array([fraction]), self.stop_time[k:k + 1])[0, 0])


def _need(floor: float, v_h: float, t_r: float, s: np.ndarray, t1: np.ndarray) -> np.ndarray:
    """C + Z + v_h (T_r + T_s(s)) with T_s(s) = s T_1 + ramps, m, (len(t1), len(s))."""
    return floor + v_h * (t_r + s[None, :] * t1[:, None] + STOP_RAMPS)


def _over_windows(ufunc: np.ufunc, taus: np.ndarray, values: np.ndarray, width) -> np.ndarray:
    """
    Reduce ``values`` over the path-time window [tau_i, tau_i + width] of each sample, (..., n).

    ``ufunc``: ``np.minimum`` or ``np.maximum``; ``width``: s of path time, a scalar or (K, 1)
    for K windows at once. A window holds its own sample and those after it up to the last
    within it (past the end the arm rests there).
    """
    n = len(taus)
    end = np.searchsorted(taus, taus + width + 1e-12, side='right')           # (..., n), > i
    # one reduceat over the pairs (i, end_i): every second result is a window's
    bounds = np.empty(end.shape + (2,), dtype=np.intp)
    bounds[..., 0] = np.arange(n)
    bounds[..., 1] = end
    return ufunc.reduceat(np.append(values, values[-1]), bounds.ravel())[::2].reshape(end.shape)


def path_samples(base: TimedTrajectory, tau_from: float, step: float = PATH_STEP
                 ) -> np.ndarray:
    """
    Path times (s) from ``tau_from`` to the end of ``base``, at most ``step`` apart.

    Every knot of ``base`` is a sample (each interval between two samples lies inside one of
    its quintics), so that the controller's quintic through the samples at the nominal rate
    is ``base`` itself.
    """
    tau_from = float(min(max(tau_from, 0.0), base.duration))
    # a knot just after the start would make a sliver the controller's quintic spikes on
    knots = base.times[base.times > tau_from + 0.25 * step]
    edges = np.r_[tau_from, knots] if len(knots) else np.array([tau_from, base.duration])
    if len(edges) < 2:
        edges = np.array([tau_from, base.duration])
    parts = np.maximum(1, np.ceil(np.diff(edges) / step - 1e-9).astype(int))
    frac = [np.arange(k) / k for k in parts]
    out = np.concatenate([edges[i] + f * (edges[i + 1] - edges[i])
                          for i, f in enumerate(frac)] + [edges[-1:]])
    return out


class _PathTable:
    """
    A base path's samples from every knot on, with their joint speeds and robot spheres.

    :func:`path_samples` from ``tau_from`` differs from it only before the first knot after
    ``tau_from``: a monitor computes the caps of the same running motion on every skeleton
    frame, so the rest is made once per base (measured: a third of the caps' time).
    """

    def __init__(self, base: TimedTrajectory, robot, step: float) -> None:
        self.base, self.robot, self.step = base, robot, step
        edges = np.asarray(base.times, dtype=float)
        parts = np.maximum(1, np.ceil(np.diff(edges) / step - 1e-9).astype(int))
        #: index in ``taus`` of each knot
        self.start = np.r_[0, np.cumsum(parts)]
        self.taus = np.concatenate([edges[i] + np.arange(k) / k * (edges[i + 1] - edges[i])
                                    for i, k in enumerate(parts)] + [edges[-1:]])
        _, self.qd, _ = base.sample(self.taus)
        self.pts = robot.sample_points(base.sample(self.taus)[0])
        #: m, the farthest any sphere moves from each sample to the next
        self.moved = _moved(self.pts)

    def samples(self, tau_from: float, horizon: float):
        """
        Return :func:`path_samples` within ``horizon`` s, or None.

        (taus, joint speeds, spheres, the farthest any sphere moves to the next sample).
        """
        base, step = self.base, self.step
        tau_from = float(min(max(tau_from, 0.0), base.duration))
        j = int(np.searchsorted(base.times, tau_from + 0.25 * step, side='right'))
        if j >= len(base.times):
            return None
        edge = float(base.times[j])
        k = max(1, int(np.ceil((edge - tau_from) / step - 1e-9)))
        head = tau_from + np.arange(k) / k * (edge - tau_from)
        lo = int(self.start[j])
        taus = np.concatenate((head, self.taus[lo:]))
        m = int(np.searchsorted(taus, taus[0] + horizon + 1e-9, side='right'))
        if m < 2:
            return None
        q_head, qd_head, _ = base.sample(head)
        n_rest = m - k
        if n_rest <= 0:
            return None
        qd = np.concatenate([qd_head, self.qd[lo:lo + n_rest]])
        pts_head = self.robot.sample_points(q_head)
        pts = np.concatenate([pts_head, self.pts[lo:lo + n_rest]])
        moved = np.concatenate((_moved(np.concatenate((pts_head, self.pts[lo:lo + 1]))),
                                self.moved[lo:lo + n_rest - 1]))
        return taus[:m], qd, pts, moved


def _moved(pts: np.ndarray) -> np.ndarray:
    """m, the farthest any sphere moves between consecutive samples, (n - 1,) of (n, P, 3)."""
    return row_norms(np.diff(pts, axis=0)).max(axis=-1)


#: The path tables of the last bases (:class:`_PathTable`), newest last.
_TABLES: list[_PathTable] = []


def _path_table(base: TimedTrajectory, robot, step: float) -> _PathTable:
    for table in _TABLES:
        if table.base is base and table.robot is robot and table.step == step:
            return table
    table = _PathTable(base, robot, step)
    _TABLES.append(table)
    del _TABLES[:-4]
    return table


def speed_caps(base: TimedTrajectory, tau_from: float, robot, capsules: BodyCapsules,
               amax: np.ndarray, options: SsmOptions, step: float = PATH_STEP) -> SpeedCaps:
    """
    Return the admissible speed fraction at each sample of ``base`` from ``tau_from`` (s) on.

    See the module docstring for the condition. ``amax`` (rad/s^2, per joint) is the brake's
    acceleration limit. Without bodies every cap is 1.
    """
    cached = _path_table(base, robot, step).samples(tau_from, options.horizon)
    if cached is not None:
        taus, qd, pts, moved = cached
    else:                       # at the path's end
        taus = path_samples(base, tau_from, step)
        taus = taus[taus <= taus[0] + options.horizon + 1e-9]
        if len(taus) < 2:
            taus = np.array([taus[0], min(taus[0] + step, base.duration)])
        q, qd, _ = base.sample(taus)
        pts = robot.sample_points(q)                                     # (n, P, 3)
        moved = _moved(pts)
    amax = np.asarray(amax, dtype=float)
    if amax.shape != (base.dof,):
        amax = np.broadcast_to(amax, (base.dof,))
    # T_1: the brake from the fastest nominal joint speed within a full-rate window ahead
    t1_local = np.max(np.abs(qd) / (0.9 * amax), axis=1)
    horizon = options.reaction_time + float(t1_local.max()) + STOP_RAMPS
    t1 = _over_windows(np.maximum, taus, t1_local, horizon)
    n = len(taus)
    c_z = float(capsules.separation) + options.position_uncertainty
    t_r = options.reaction_time
    if len(capsules) == 0:
        return SpeedCaps(taus, np.ones(n), np.full(n, np.inf), 0.0, t1, c_z, t_r)
    gap, v = approach(capsules, pts, robot.point_radii, options)         # (n, N)
    if n > 1:       # a sphere may move between two samples: half the largest step off
        pad = np.empty(n)
        pad[0], pad[-1] = moved[0], moved[-1]
        np.maximum(moved[1:], moved[:-1], out=pad[1:-1])
        pad *= 0.5
        gap -= pad[:, None]
    clearance = gap.min(axis=1)
    # time-resolved S_p (the integral form of ISO/TS 15066's): the configuration the arm is in
    # t s after the frame (at rate s for T_r, then braking over T_s(s) = s T_1 + ramps) must
    # keep C + Z (+ buffer) plus each link's approach over those t s; the arm at rest after
    # the stop is the protective stop. E(k, t) = least over the links of gap - v t, on a grid
    # of t (looked up at the grid time at or after t: E falls with t, so never optimistic)
    t_end = t_r + float(t1.max()) + STOP_RAMPS
    grid = np.linspace(0.0, t_end, _TIME_STEPS)
    acc = options.approach_acceleration
    # S_p at the full T_r + T_s (the scalar form) too, for the moving-away rule (only the
    # fractions up to RETREAT_FRACTION): E at those times, in the same pass
    # (links, times, samples): each link's row of samples is the inner loop of every term
    times = np.empty((_TIME_STEPS + len(_AWAY), n))
    times[:_TIME_STEPS] = grid[:, None]
    times[_TIME_STEPS:] = t_r + FRACTIONS[_AWAY][:, None] * t1[None, :] + STOP_RAMPS
    margins = _least_margin(np.ascontiguousarray(gap.T)[:, None, :],
                            np.ascontiguousarray(v.T)[:, None, :], times[None], acc)
    env = margins[:_TIME_STEPS]                                               # (T, n)
    eff = margins[_TIME_STEPS:]                                               # (A, n)
    s_ = FRACTIONS[:, None, None]                                             # (F, 1, 1)
    t_s = s_ * t1[None, :, None] + STOP_RAMPS                                 # (F, n, 1)
    # the path a stop from rate s sweeps: s T_r reacting, then on average s / 2 braking
    reach = s_ * (t_r + 0.5 * t_s)
    # a band of the samples ahead of each one (the widest window and one more): (F, n, w)
    w = min(int((np.searchsorted(taus, taus + float(reach.max()) + 1e-12, side='right')
                 - np.arange(n)).max()) + 2, n)
    band = np.arange(n)[:, None] + np.arange(w)[None, :]                      # (n, w)
    idx = np.minimum(band, n - 1)
    dtau = taus[idx] - taus[:, None]
    # the samples of each window, (F, n, w): a prefix of each band (j = 0 always)
    inside = (band < n)[None] & (dtau[None] <= reach + 1e-12)
    f, i, j = np.nonzero(inside)
    # at the time the arm reaches the *next* sample: between two samples it may be there
    # that late (their gap is padded for the distance, this for the time)
    nxt = (taus[np.minimum(idx + 1, n - 1)] - taus[:, None])[i, j]
    s_w = FRACTIONS[f]
    s_t_r = s_w * t_r
    t_at = np.where(nxt <= s_t_r, nxt / s_w, t_r + 2.0 * (nxt - s_t_r) / s_w)
    t_at = np.minimum(t_at, (t_r + t_s[:, :, 0])[f, i])
    g = _grid_index(grid, t_at - 1e-12)
    # the least over each window, (F, n): f, i run in order, each (f, i) has its j from 0 on
    lo = np.minimum.reduceat(env[g, i + j], np.flatnonzero(j == 0)).reshape(len(FRACTIONS), n)
    ok = (lo >= c_z + options.buffer).T                                       # (n, F)
    # moving away: a sample whose window never comes closer than it is (less the sampling
    # tolerance) needs no buffer, only S_p itself (C + Z + the person's approach during the
    # reaction and the stop), at up to RETREAT_FRACTION: the arm's own motion does not
    # shorten the separation (ISO/TS 15066 counts the robot's speed towards the person)
    widths = reach[_AWAY, :, 0].max(axis=1)                                   # (A,)
    away = (_over_windows(np.minimum, taus, clearance, widths[:, None])
            >= clearance - RETREAT_TOLERANCE)                                 # (A, n)
    ok[:, _AWAY] |= (away & (eff >= c_z)).T
    # the largest fraction that keeps S_p (FRACTIONS is fastest first), 0 when none does
    first = np.where(ok.any(axis=1), ok.argmax(axis=1), -1)
    caps = np.where(first >= 0, FRACTIONS[np.maximum(first, 0)], 0.0)
    # v_h reported: the approach speed of the link that binds at the first sample
    binding = int(np.argmin(gap[0] - v[0] * (t_r + FRACTIONS[0] * t1[0] + STOP_RAMPS)))
    v_h = float(v[0, binding])
    return SpeedCaps(taus, caps, clearance, v_h, t1, c_z, t_r)


def _grid_index(grid: np.ndarray, x: np.ndarray) -> np.ndarray:
    """
    ``np.searchsorted(grid, x)`` (the first grid time at or after each x), at most the last.

    ``grid``: ``np.linspace(0, t, T)``, t > 0. Its index from x / step is off by at most one
    (the rounding of the step and of the grid's times), so one comparison with the grid on
    each side makes it exact; 2x faster than the binary search of every x.
    """
    last = len(grid) - 1
    k = np.clip(np.ceil(x / grid[1]), 0, last + 1).astype(np.intp)
    ext = np.concatenate(([-np.inf], grid, [np.inf]))                    # ext[k + 1] = grid[k]
    k -= ext[k] >= x                                                    # grid[k - 1] >= x
    k += ext[k + 1] < x                                                 # grid[k] < x
    return np.minimum(k, last, out=k)


def _least_margin(gap: np.ndarray, speed: np.ndarray, t: np.ndarray, acceleration: float
                  ) -> np.ndarray:
    """
    Least ``gap - closing(speed, t, acceleration)`` over the first axis (the links).

    The links first, so that the least is taken over the outer axis (7x faster than over the
    last).
    """
    out = _closing(speed, t, acceleration)
    np.subtract(gap, out, out=out)
    return out.min(axis=0)


@dataclass(frozen=True)
class Retimed:
    """
    The base path from the join on, at the rates the caps allow.

    Attributes
    ----------
    trajectory
        Points from the join (time 0) on: to the base's end, or to rest on the path before
        a blocked sample (``stops_short``).
    taus
        Path time of each point, s.
    rates
        Speed fraction of each point.
    smoothing
        s of path time the rate profile was smoothed over.
    stops_short
        The motion comes to rest before the base's end.

    """

    trajectory: TimedTrajectory
    taus: np.ndarray
    rates: np.ndarray
    smoothing: float
    stops_short: bool = False


def _smoothstep(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the quintic smoothstep on [0, 1] and its derivative (flat at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u * u), 30 * u * u * (1 - u) ** 2


#: Largest rise of the speed fraction one continuation makes (a speed-up is not urgent: the
#: next check raises it further).
MAX_RISE = 0.3
#: Rate below which a profile that falls to a blocked sample counts as at rest there.
REST_RATE = 0.02
_GRID = 0.01


def rate_profile(taus: np.ndarray, caps: SpeedCaps, rate0: float, smoothing: float,
                 slope0: float = 0.0, blend: float | None = None) -> np.ndarray:
    """
    Speed fraction at each path time ``taus`` (s, from the join).

    The caps' lower envelope, smoothed over ``smoothing`` s of path time by a one-sided
    opening (the least cap over the window ahead, then its mean over the window behind:
    never above a cap, and it falls over the window before a lower cap), joined from the
    join's rate ``rate0`` by a quintic smoothstep over ``blend`` s of path time (default the
    same window; the running motion cannot change its rate at once, and the monitor's exact
    stop check covers that part),
    leaving the join with the running motion's ``slope0`` (d rate / d tau, 1/s) so that the
    acceleration there is continuous.
    """
    tau0, tau1 = float(taus[0]), float(taus[-1])
    w = max(int(round(smoothing / _GRID)), 1)
    u = np.arange(tau0, tau1 + _GRID, _GRID)
    env = caps.caps_at(u)
    # the least cap over the next w samples (beyond the end: the last), then the mean of
    # that over the previous w samples (before the join: the first): never above a cap, and
    # it falls over the ``smoothing`` s before a lower cap
    ahead = np.lib.stride_tricks.sliding_window_view(
        np.r_[env, np.full(w, env[-1])], w + 1).min(axis=1)
    c = np.cumsum(np.r_[0.0, np.full(w, ahead[0]), ahead])
    mean = (c[w + 1:] - c[:-w - 1]) / (w + 1)
    env_s = np.minimum(np.interp(taus, u, mean), caps.caps_at(taus))
    S, _ = _smoothstep((taus - tau0) / max(smoothing if blend is None else blend, 1e-6))
    rate = float(min(max(rate0, 0.0), 1.0))
    env_s = np.minimum(env_s, rate + MAX_RISE)      # a speed-up goes in steps
    start = rate + float(slope0) * (taus - tau0) * (1.0 - S)
    return np.clip(start + (env_s - rate) * S, 0.0, 1.0)


def join_slope(base: TimedTrajectory, tau: float, rate: float, acceleration: np.ndarray
               ) -> float:
    """
    Return d rate / d tau (1/s) of a motion along ``base`` at ``tau`` (s).

    With ``rate`` and this ``acceleration`` (rad/s^2): the least-squares k of
    q'' rate^2 + q' rate k = acceleration.
    """
    _, qd, qdd = base.sample(np.array([tau]))
    qd, qdd = qd[0], qdd[0]
    norm = float(qd @ qd)
    if rate < 0.05 or norm < 1e-12:
        return 0.0
    return float(qd @ (np.asarray(acceleration, dtype=float) - qdd * rate * rate)) / (
        rate * norm)


def retime(base: TimedTrajectory, tau0: float, rate0: float, caps: SpeedCaps,
           vmax: np.ndarray, amax: np.ndarray, lower: np.ndarray, upper: np.ndarray,
           smoothing: float = 0.6, step: float = PATH_STEP, slope0: float = 0.0,
           accel0: np.ndarray | None = None) -> Retimed | None:
    """
    Time ``base`` from path time ``tau0`` (s) on at the rates of :func:`rate_profile`.

    ``rate0`` and ``slope0``: the running motion's speed fraction and its d rate / d tau
    (1/s) at the join (:func:`join_slope`); ``accel0`` (rad/s^2): its acceleration there,
    kept at the first point (the controller's quintic continues the running motion).

    Each point is the base's state at its path time, its velocity ``q' rate`` and its
    acceleration ``q'' rate^2 + q' rate d rate / d tau``; the profile's ``smoothing`` grows
    by 1.5x (up to 6 times) until the controller's quintic through the points stays within
    ``vmax``, ``amax`` (rad/s, rad/s^2) and the position limits. Where the profile falls to
    :data:`REST_RATE` before a blocked sample the motion ends there at rest. None when no
    smoothing fits or the motion cannot leave the join (at rest before a blocked sample).
    """
    taus = path_samples(base, tau0, step)
    if len(taus) < 2 or taus[-1] - taus[0] <= 1e-9:
        return None
    q, qd, qdd = base.sample(taus)
    L = float(smoothing)
    for _ in range(6):
        # the join's blend covers less path the slower the arm goes (path time is rate x
        # time): from a crawl the arm speeds up in a fraction of a second
        rate = rate_profile(taus, caps, rate0, L, slope0, blend=L * max(rate0, 0.1))
        end = len(taus)
        slow = np.flatnonzero((rate <= REST_RATE) & (np.arange(len(taus)) > 0))
        if slow.size:
            end = int(slow[0]) + 1
            rate = rate[:end].copy()
            rate[-1] = 0.0
        if end < 2 or rate[0] + rate[1] <= 0.0:
            return None
        tk, r = taus[:end], rate
        dtau = np.diff(tk)
        times = np.r_[0.0, np.cumsum(2.0 * dtau / (r[:-1] + r[1:]))]
        slope = np.gradient(r, tk) if end > 2 else np.r_[np.diff(r) / dtau, np.diff(r) / dtau]
        vel = qd[:end] * r[:, None]
        acc = qdd[:end] * (r * r)[:, None] + qd[:end] * (r * slope)[:, None]
        vel[-1] = 0.0
        if accel0 is not None:
            acc[0] = accel0
        if np.all(np.isfinite(times)) and np.all(np.diff(times) > 0) and within_limits(
                times, q[:end], vel, acc, vmax, amax, lower, upper):
            traj = TimedTrajectory(times, q[:end], vel, acc, base.joint_names)
            return Retimed(traj, tk, r, L, end < len(taus))
        L *= 1.5
    return None


def monitored_duration(traj: TimedTrajectory, robot, capsules: BodyCapsules,
                       options: SsmOptions, limits) -> float:
    """
    Return s the monitor takes to run ``traj`` from its start against ``capsules`` now.

    The speed caps of ``traj`` from its start (:func:`speed_caps`) and the motion the monitor
    would send for it from rest (:func:`retime` leaving at the cap there), as a held arm's
    resume or a replan is sent. ``limits``: (vmax, amax, lower, upper) per joint (rad/s,
    rad/s^2, rad). ``inf`` when no speed along it keeps S_p or the retimed motion comes to
    rest before the end (blocked while the bodies stay as they are). Without bodies: the
    trajectory's own duration.
    """
    if len(capsules) == 0:
        return float(traj.duration)
    vmax, amax, lower, upper = limits
    sc = speed_caps(traj, 0.0, robot, capsules, amax, options)
    r = retime(traj, 0.0, float(sc.caps[0]), sc, vmax, amax, lower, upper)
    if r is None or r.stops_short:
        return float('inf')
    return float(r.trajectory.duration)


def live_constraint(robot, capsules: BodyCapsules, monitor: MonitorOptions,
                    options: SsmOptions, limits, arrival: bool = True,
                    speedup: bool = True) -> LiveConstraint:
    """
    Return the live bodies as the planning constraint of a plan the speed-scaled monitor runs.

    The passable distance (:meth:`SsmOptions.planning_capsules`: the monitor slows for the
    rest of S_p), the live cost from :meth:`SsmOptions.cost_margin` on, the retreat rule (a
    start inside the passable distance but outside C may leave when it moves away) and,
    with ``plan_selection`` ``'arrival'``, the candidates ranked by
    :func:`monitored_duration` against ``capsules`` (the bodies as measured, not inflated).
    Measured beside a held hand: the STOMP result with the least live cost went 2.6 rad
    around it for a 0.83 rad move (2.54 s), the straight line kept the passable distance and
    the monitor ran it at full speed in 0.92 s. ``limits``: (vmax, amax, lower, upper).
    ``arrival`` False: no ranking whatever ``plan_selection`` says (a goal's first plan,
    ``goal_run``: ranked by arrival, the mid-motion reach's first plan became an unoptimized
    detour whose halt rested 0.09 m from the held hand, inside C: the hold waited out, 3.3x).
    ``speedup`` False: the passable distance without ``approach_acceleration``'s speed-up (a
    goal's first plan when no path keeps it: the monitor slows or halts the arm where a hand
    that holds still close by could start towards it).
    """
    vmax, amax = limits[0], limits[1]
    margin = options.cost_margin(capsules, monitor.cost_margin, vmax, amax)
    opts = dataclasses.replace(monitor, retreat=True, cost_margin=margin)
    rank = (functools.partial(monitored_duration, robot=robot, capsules=capsules,
                              options=options, limits=tuple(limits))
            if arrival and options.plan_selection == 'arrival' else None)
    return LiveConstraint(robot, options.planning_capsules(capsules, speedup), opts,
                          execution_time=rank)
