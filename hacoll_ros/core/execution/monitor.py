"""
Execution monitoring against the live bodies: progress, predicted separation, replan and stop.

While a trajectory executes, every skeleton frame asks: over the *remaining* motion (from the
progress matched to ``joint_states`` to the end), does any robot sample sphere come closer to a
live body than that body's protective distance (:mod:`hacoll_ros.core.maps.layers.live_human`)?
If so the node replans from the state ``lead_time`` s ahead (the *join*) to the same goal and
splices the new plan onto the running motion (:func:`splice`), or, without a safe plan within
the budget, sends :func:`stop_trajectory`, a deceleration within the joint limits that holds.

Pieces (no ROS; the node ``stomp_planner`` wires them):

- :class:`ProgressTracker`: the trajectory time of a measured joint state (the nearest
  sample in a window that moves forward with the wall clock, so a state at rest before the
  start or at a hold is not matched to a later instant of a path that crosses it);
- :func:`predict`: least clearance and margin over the remaining motion, sampled every
  ``check_step`` s; between two samples a sphere can move, so half the largest sphere
  displacement between neighbouring samples is taken off the margin (conservative). With
  the opt-in ``retreat``, a motion that starts inside a protective distance but outside the
  separation distance may go on when it moves away (it must not lose margin until it is
  out, then stay out, and keep the separation distance throughout);
- :class:`LiveConstraint`: the hook :meth:`hacoll_ros.core.planning.planner.Planner.plan` takes as
  ``constraint``: a hinge cost on the margin (beyond ``cost_margin``) in the STOMP state cost,
  the start and goal checks (outside every protective distance, or with ``retreat`` a start
  outside the separation distance and a goal with no less margin than it) and the final
  check of the timed trajectory;
- :func:`stop_trajectory` and :func:`splice`: replacement trajectories whose first point is
  the state of the running motion when they are made (time 0; the node stamps the message
  with the clock time of that point, so the controller takes over where that motion has
  moved on) and whose points up to the join at ``lead_time`` are the running motion's
  states (same position, velocity and acceleration: the controller's quintic through them
  is its continuation, so the join is smooth); from the join every joint brakes to rest
  within the limits with a continuous acceleration (:func:`brake`), and a splice continues
  from there with the new plan, planned from that rest point (:func:`brake_end`): a replan
  that brakes along the old path before it turns away (the brake is part of what the safety
  check of the replacement sees). :func:`continue_moving` instead turns at the join onto a
  plan made from the join's position, without stopping, when one quintic from the join's
  state reaches the plan's first points within the limits.
"""

from __future__ import annotations

from dataclasses import dataclass
import logging
import math
from typing import Callable

import numpy as np
from scipy.ndimage import map_coordinates

from hacoll_ros.core.config import checked_flag, checked_number
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.layers.live_human import BodyCapsules, FAR
from hacoll_ros.core.planning.timing import (quintic_coefficients, quintic_sample,
                                             quintic_states, TimedTrajectory)

LOG = logging.getLogger(__name__)
#: m, cell of the local margin field behind the STOMP cost (the hard checks are exact).
FIELD_RESOLUTION = 0.06
#: s, the longest step between the running motion's points a replacement starts with.
PREFIX_STEP = 0.04
#: m of margin a retreating motion (:attr:`MonitorOptions.retreat`) may lose from one sample
#: to the next and still count as moving away (the sampling's jitter, not an approach).
RETREAT_TOLERANCE = 0.005
#: rad, the longest step of :meth:`LiveConstraint.retreat_path` (its samples are checked
#: every ``RETREAT_STEP / 4``).
RETREAT_STEP = 0.1
#: m of margin :meth:`LiveConstraint.retreat_path` leads out to beyond the protective
#: distance (room for the rest of the plan to stay out).
RETREAT_OUT = 0.03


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
    retreat
        Opt-in (default False, ISO/TS 15066's speed and separation monitoring: inside the
        protective distance the arm stays in a protective stop). True lets a motion that
        starts inside a protective distance (but outside the separation distance C) move
        when it moves away: its sampled margin never drops more than
        :data:`RETREAT_TOLERANCE` below its best so far (capped at 0) and its clearance
        stays >= C, or once it is outside, it stays outside (:func:`predict`). A stop that
        comes to rest inside the speed-inflated distance then replans (and a held arm
        resumes) away from the person. The arm then moves while a person is inside its
        protective distance: a person who keeps reaching for it can come within C of the
        moving arm (the goal then fails ``separation_violated``), though the gap is larger
        than at a held arm.

    """

    lead_time: float = 0.1
    check_step: float = 0.04
    replan_budget: float = 0.5
    resume_margin: float = 0.05
    cost_weight: float = 2000.0
    cost_margin: float = 0.1
    goal_tolerance: float = 0.01
    retreat: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, 'retreat', checked_flag('monitor', 'retreat', self.retreat))
        for name in ('lead_time', 'check_step', 'replan_budget', 'resume_margin',
                     'cost_weight', 'cost_margin', 'goal_tolerance'):
            strict = name in ('check_step', 'replan_budget', 'goal_tolerance')
            object.__setattr__(self, name, checked_number('monitor', name, getattr(self, name),
                                                          strict))


@dataclass(frozen=True)
class Prediction:
    """
    Separation over the remaining motion.

    Attributes
    ----------
    margin
        Least (clearance - protective distance), m (< 0: the motion is inside a protective
        distance somewhere).
    clearance
        Least surface-to-surface distance robot/body, m.
    time
        Trajectory time of the least margin, s (of the worst ``excess`` when retreating).
    excess
        m by which the motion keeps what it must (>= 0: safe): the least margin, or, for a
        motion that starts inside a protective distance and retreats (``retreating``), the
        least of its margin against its best margin so far and its clearance against C.
    retreating
        The motion starts inside a protective distance and was judged by the retreat rule.

    """

    margin: float
    clearance: float
    time: float
    excess: float | None = None
    retreating: bool = False

    @property
    def safe(self) -> bool:
        """Return True when the motion keeps every protective distance (or retreats)."""
        return (self.margin if self.excess is None else self.excess) >= 0.0


def predict(traj: TimedTrajectory, t_from: float, robot, capsules: BodyCapsules,
            check_step: float = 0.04, retreat: bool = False) -> Prediction:
    """
    Separation of the motion of ``traj`` from ``t_from`` (s) to its end against ``capsules``.

    Samples every ``check_step`` s (ends included); half the largest sphere displacement
    between neighbouring samples is taken off the margin and the clearance.

    ``retreat`` (:attr:`MonitorOptions.retreat`): when the motion starts inside a protective
    distance but at least the separation distance C (``capsules.separation``) from every
    body, each sample must either be outside (padded margin >= 0) or not have lost margin:
    its margin at least its best so far (capped at 0) minus :data:`RETREAT_TOLERANCE`, with
    its padded clearance >= C. A start within C, or ``retreat`` False, keeps the plain rule
    (padded margin >= 0 everywhere).
    """
    t_from = float(min(max(t_from, 0.0), traj.duration))
    if len(capsules) == 0:
        return Prediction(FAR, FAR, t_from)
    n = max(2, int(math.ceil((traj.duration - t_from) / check_step)) + 1)
    times = np.linspace(t_from, traj.duration, n)
    q = traj.sample(times)[0]
    return _configurations(q, times, robot, capsules, retreat)


def _configurations(q: np.ndarray, times: np.ndarray, robot, capsules: BodyCapsules,
                    retreat: bool = False) -> Prediction:
    pts = robot.sample_points(q)                                     # (n, P, 3)
    raw_clearance, raw_margin = capsules.query(pts, robot.point_radii)
    clearance, margin = raw_clearance, raw_margin
    if len(q) > 1:
        step = np.linalg.norm(np.diff(pts, axis=0), axis=-1).max(axis=-1)   # (n-1,)
        pad = 0.5 * np.maximum(np.r_[step, 0.0], np.r_[0.0, step])
        clearance = clearance - pad
        margin = margin - pad
    i = int(np.argmin(margin))
    if not (retreat and raw_margin[0] < 0.0
            and raw_clearance[0] >= float(capsules.separation)):
        return Prediction(float(margin[i]), float(clearance.min()), float(times[i]))
    # inside d_p at the start, outside C: each sample outside, or no margin lost and >= C
    best = np.minimum(np.maximum.accumulate(raw_margin), 0.0)
    kept = np.minimum(raw_margin - best + RETREAT_TOLERANCE,
                      clearance - float(capsules.separation))
    excess = np.maximum(margin, kept)
    k = int(np.argmin(excess))
    return Prediction(float(margin[i]), float(clearance.min()), float(times[k]),
                      float(excess[k]), True)


def _retreat_directions(dof: int) -> np.ndarray:
    """Return unit joint-space directions (D, dof): each joint and each pair, both signs."""
    eye = np.eye(dof)
    pairs = [s0 * eye[i] + s1 * eye[j] for i in range(dof) for j in range(i + 1, dof)
             for s0 in (1.0, -1.0) for s1 in (1.0, -1.0)]
    return np.concatenate([eye, -eye, np.asarray(pairs).reshape(-1, dof) / math.sqrt(2.0)])


def _reach(robot) -> float:
    """Largest distance (m) of a sample sphere's surface from the base origin (cached)."""
    cached = getattr(robot, '_hacoll_reach', None)
    if cached is None:
        q = np.random.default_rng(0).uniform(robot.limits.lower, robot.limits.upper,
                                             (256, robot.dof))
        pts = robot.sample_points(q) - robot.base_pose[:3, 3]
        cached = float((np.linalg.norm(pts, axis=-1) + robot.point_radii).max()) + 0.05
        try:
            robot._hacoll_reach = cached
        except AttributeError:
            pass
    return cached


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
    execution_time
        Optional ``execution_time(timed)`` -> s the monitor would take to run a timed plan
        from its start against the bodies now (``inf``: no speed along it keeps the
        protective distance): with it the planner chooses, among the candidates that pass
        every check, the one that arrives first (the speed and separation monitor's:
        :func:`hacoll_ros.core.execution.ssm.live_constraint`).

    """

    def __init__(self, robot, capsules: BodyCapsules,
                 options: MonitorOptions | None = None,
                 execution_time: Callable[[TimedTrajectory], float] | None = None) -> None:
        self.robot = robot
        self.capsules = capsules
        self.options = options or MonitorOptions()
        self.execution_time = execution_time
        self._field: tuple | None = None

    def _margin_field(self) -> tuple:
        """
        Margin of a point (radius 0) on a local grid around the bodies, for the cost.

        The grid covers the links' box grown by the largest protective distance, the cost
        margin, the largest robot sphere and two cells; outside it the cost is 0. Cell size
        :data:`FIELD_RESOLUTION`; values at the cell corners, read trilinearly.
        """
        if self._field is None:
            caps = self.capsules
            grow = (float(caps.protective.max()) + self.options.cost_margin
                    + float(np.max(self.robot.point_radii)) + 2 * FIELD_RESOLUTION)
            ends = np.concatenate([caps.a, caps.b])
            reach = _reach(self.robot)
            base = self.robot.base_pose[:3, 3]
            lo = np.maximum(ends.min(axis=0) - grow, base - reach)
            hi = np.maximum(np.minimum(ends.max(axis=0) + grow, base + reach), lo)
            n = np.ceil((hi - lo) / FIELD_RESOLUTION).astype(int) + 2
            axes = [lo[i] + FIELD_RESOLUTION * np.arange(n[i]) for i in range(3)]
            values = self._link_boxes_field(lo, n, axes).astype(np.float32)
            # the least corner value of each cell: a trilinear read inside it is no lower
            v = values
            cell_min = np.minimum.reduce([v[a:a + n[0] - 1, b:b + n[1] - 1, c:c + n[2] - 1]
                                          for a in (0, 1) for b in (0, 1) for c in (0, 1)])
            self._field = (lo, n, values, cell_min.reshape(-1))
        return self._field

    def _link_boxes_field(self, lo: np.ndarray, n: np.ndarray, axes: list) -> np.ndarray:
        """
        Least margin ``d - radius - protective`` over the links at the grid corners, m.

        Exact where it is below ``ceiling`` = ``cost_margin`` + the largest sphere radius + a
        cell diagonal, ``ceiling`` elsewhere: each link is measured only at the corners of its
        box grown by ``ceiling`` + its radius + protective distance (a corner outside is more
        than ``ceiling`` from it). The cost reads the same: a cell with a corner below
        ``cost_margin`` + the largest radius (the only cells whose read can cost, and the
        only ones :meth:`points_cost` reads) has every corner within a cell diagonal of it
        (the margin is 1-Lipschitz), so below ``ceiling`` and exact. Measured on a standing
        person: a quarter of the link-corner pairs, 10 -> 3 ms per live constraint.
        """
        caps = self.capsules
        ceiling = (self.options.cost_margin + float(np.max(self.robot.point_radii))
                   + FIELD_RESOLUTION * math.sqrt(3.0) + 1e-6)
        values = np.full(tuple(n), ceiling)
        box_lo, box_hi = np.minimum(caps.a, caps.b), np.maximum(caps.a, caps.b)
        for k in range(len(caps)):
            grow = ceiling + float(caps.radius[k]) + float(caps.protective[k])
            i0 = np.clip(np.ceil((box_lo[k] - grow - lo) / FIELD_RESOLUTION), 0, n).astype(int)
            i1 = np.clip(np.floor((box_hi[k] + grow - lo) / FIELD_RESOLUTION) + 1, 0,
                         n).astype(int)
            if np.any(i1 <= i0):
                continue
            # the grid is separable: (p - a).(b - a) and |p - a|^2 are sums of one term per
            # axis, broadcast over the box (no corner list, no matrix product)
            a, ab = caps.a[k], caps.b[k] - caps.a[k]
            rel = [axes[i][i0[i]:i1[i]] - a[i] for i in range(3)]
            shape = [(-1, 1, 1), (1, -1, 1), (1, 1, -1)]
            s_ = sum((rel[i] * ab[i]).reshape(shape[i]) for i in range(3))
            sq = sum((rel[i] * rel[i]).reshape(shape[i]) for i in range(3))
            den = float(ab @ ab)
            t = np.clip(s_ * (1.0 / den), 0.0, 1.0) if den > 0 else np.zeros_like(s_)
            # d^2 = |p - a|^2 - t (2 s - t |b - a|^2)
            sq -= t * (2.0 * s_ - t * den)
            d = np.sqrt(np.maximum(sq, 0.0, out=sq), out=sq)
            d -= float(caps.radius[k])
            d -= float(caps.protective[k])
            block = values[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]
            np.minimum(block, d, out=block)
        return values

    def field_margins(self, q: np.ndarray) -> np.ndarray:
        """Approximate :meth:`margins` (m) from the local field: for the STOMP cost."""
        q = np.asarray(q, dtype=float)
        pts = self.robot.sample_points_xyz(q.reshape(-1, q.shape[-1]))
        return self.field_margins_xyz(pts).reshape(q.shape[:-1])

    def field_margins_xyz(self, pts: np.ndarray) -> np.ndarray:
        """
        :meth:`field_margins` (n,) of the sample points of n configurations, m.

        ``pts`` (3, n, P) in coordinate-major layout
        (:meth:`~hacoll_ros.core.robot.robot_model.RobotModel.sample_points_xyz`), so the
        planner's cost reads the robot's forward kinematics once for the map and the bodies.
        """
        return (self._field_reads(pts, skip_far=False) - self.robot.point_radii).min(axis=-1)

    def _field_reads(self, pts: np.ndarray, skip_far: bool) -> np.ndarray:
        """
        Return the field's trilinear read (n, P) at the sample points (3, n, P), m.

        Points outside the local grid read ``cost_margin`` + 1 m; so do, with ``skip_far``,
        the points in a cell whose least corner value keeps the largest sphere
        ``cost_margin`` away (a trilinear read is no lower than its corners: their margin is
        ``cost_margin`` or more either way).
        """
        lo, n, values, cell_min = self._margin_field()
        u = (pts - lo[:, None, None]) * (1.0 / FIELD_RESOLUTION)       # (3, n, P)
        top = n - 1
        inside = (u[0] >= 0) & (u[0] <= top[0])
        for i in (1, 2):
            inside &= u[i] >= 0
            inside &= u[i] <= top[i]
        # trilinear read of the corner values, only for the points inside the local grid
        # (often under half of them: the field read was half of a live replan); the axes
        # compared one by one and the points taken by compress: 6x faster than np.all and a
        # 2-D boolean index
        far = self.options.cost_margin + 1.0
        ui = np.compress(inside.ravel(), u.reshape(3, -1), axis=1)
        if skip_far:
            cell = np.minimum(ui.astype(np.intp), (n - 2)[:, None])    # u >= 0: floor
            m = n - 1
            near = cell_min[(cell[0] * m[1] + cell[1]) * m[2] + cell[2]] \
                < self.options.cost_margin + float(np.max(self.robot.point_radii))
            read = np.full(ui.shape[1], far)
            read[near] = map_coordinates(values, ui[:, near], order=1, mode='nearest',
                                         output=np.float64)
        else:
            read = map_coordinates(values, ui, order=1, mode='nearest', output=np.float64)
        out = np.full(inside.shape, far)
        out[inside] = read
        return out

    def margins(self, q: np.ndarray) -> np.ndarray:
        """Margin (m) of configurations (..., dof)."""
        q = np.asarray(q, dtype=float)
        return self.capsules.query(self.robot.sample_points(q), self.robot.point_radii)[1]

    def retreat_path(self, start: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                     max_steps: int = 12) -> np.ndarray | None:
        """
        Return the way out of the protective distance from a start the retreat rule lets leave.

        ``start`` (dof,) rad within a protective distance but at least C from every body,
        with :attr:`MonitorOptions.retreat`: steps of :data:`RETREAT_STEP` rad (or half of
        it) along the best of a fixed set of joint-space directions (each joint and each pair
        of joints, both signs: the margin is a minimum over links, whose gradient flips
        between two close links, so the step that raises the minimum is searched), each
        within ``[lower, upper]`` and gaining margin at each of its samples (so the path keeps
        the retreat rule), until the margin is :data:`RETREAT_OUT` m. Returns the polyline
        (m, dof) from ``start``, or None (no such start, no step that gains, a body it would
        come within C of, or still inside after ``max_steps``). A planner prefixes its guesses
        with it: a way round a person beside the arm that first approaches them is refused
        by the rule, and STOMP's guesses all head for the goal.
        """
        q = np.asarray(start, dtype=float).reshape(-1)
        lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        c_sep = float(self.capsules.separation)
        if not self.options.retreat or len(self.capsules) == 0:
            return None
        clearance, margin = (float(v[0]) for v in self.capsules.query(
            self.robot.sample_points(q[None]), self.robot.point_radii))
        if margin >= 0.0 or clearance < c_sep:
            return None
        dirs = _retreat_directions(q.size)
        s = np.linspace(0.0, 1.0, 5)[1:]                   # the samples of a step
        path = [q]
        for _ in range(max_steps):
            if margin >= RETREAT_OUT:
                return np.stack(path)
            for step in (RETREAT_STEP, RETREAT_STEP / 2):
                ends = np.clip(q + step * dirs, lower, upper)                   # (D, dof)
                probe = q + s[None, :, None] * (ends - q)[:, None, :]          # (D, 4, dof)
                c, m = self.capsules.query(self.robot.sample_points(probe),
                                           self.robot.point_radii)               # (D, 4)
                ok = (np.all(np.diff(np.c_[np.full(len(m), margin), m], axis=1)
                             > -RETREAT_TOLERANCE, axis=1)
                      & (c.min(axis=1) >= c_sep) & (m[:, -1] > margin + 1e-4))
                if ok.any():
                    best = int(np.flatnonzero(ok)[np.argmax(m[ok, -1])])
                    q, margin = ends[best], float(m[best, -1])
                    path.append(q)
                    break
            else:
                return None
        return np.stack(path) if margin >= RETREAT_OUT else None

    def config_ok(self, q: np.ndarray) -> np.ndarray:
        """Mask (...,) of configurations (..., dof) outside every protective distance."""
        return self.margins(q) >= 0.0

    def endpoint_problem(self, start: np.ndarray, goal: np.ndarray) -> tuple[str, str] | None:
        """
        Why a motion from ``start`` to ``goal`` (rad, (dof,)) cannot be planned, or None.

        Both must be outside every protective distance (failures ``start_in_live_body``,
        ``goal_in_live_body``). With :attr:`MonitorOptions.retreat`, a start inside one may
        retreat when it is at least the separation distance C from every body, and then the
        goal may be inside one too when it keeps C and has no less margin than the start
        (the motion must not lose margin on the way: :meth:`trajectory_ok`).
        """
        q = np.stack([np.asarray(start, dtype=float), np.asarray(goal, dtype=float)])
        clearance, margin = self.capsules.query(self.robot.sample_points(q),
                                                self.robot.point_radii)
        c_sep = float(self.capsules.separation)
        retreat = self.options.retreat and margin[0] < 0.0 and clearance[0] >= c_sep
        if margin[0] < 0.0 and not retreat:
            return ('start_in_live_body', 'the start is within the protective distance of a '
                    'live body' + (f' and within the separation distance {c_sep:g} m (no '
                                   'retreat from there)' if self.options.retreat else ''))
        if margin[1] < 0.0 and not (retreat and clearance[1] >= c_sep
                                    and margin[1] >= margin[0]):
            return ('goal_in_live_body', 'the goal is within the protective distance of a '
                    'live body' + (' (closer to it than the start: no retreat leads there)'
                                   if retreat else ''))
        return None

    def cost(self, rollouts: np.ndarray) -> np.ndarray:
        """Return w max(0, cost_margin - margin)^2 per waypoint (K, T) of (K, T, dof) rollouts."""
        if len(self.capsules) == 0:
            return np.zeros(np.shape(rollouts)[:-1])
        short = np.maximum(self.options.cost_margin - self.field_margins(rollouts), 0.0)
        return self.options.cost_weight * short * short

    def points_cost(self, pts: np.ndarray) -> np.ndarray:
        """
        :meth:`cost` (n,) from the sample points (3, n, P) of n configurations.

        The same cost as from :meth:`field_margins_xyz`, with the field read only where it
        can matter: a point in a cell whose least corner value keeps the largest sphere
        ``cost_margin`` away has a margin of at least ``cost_margin`` (a trilinear read is no
        lower than its corners) and adds nothing, so it is not read (about a fifth of the
        points are read in a live replan, against the half inside the local grid).
        """
        if len(self.capsules) == 0:
            return np.zeros(pts.shape[1])
        margin = (self._field_reads(pts, skip_far=True) - self.robot.point_radii).min(axis=-1)
        short = np.maximum(self.options.cost_margin - margin, 0.0)
        return self.options.cost_weight * short * short

    def check(self, traj: TimedTrajectory, t_from: float = 0.0) -> Prediction:
        """:func:`predict` of ``traj`` from ``t_from`` against the snapshot (with retreat)."""
        return predict(traj, t_from, self.robot, self.capsules, self.options.check_step,
                       self.options.retreat)

    def trajectory_ok(self, traj: TimedTrajectory) -> bool:
        """Return True when the timed motion keeps every protective distance (or retreats)."""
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

    def __init__(self, traj: TimedTrajectory, resolution: float = 0.002) -> None:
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
        clock, and the progress never goes back. Where several times match equally (the arm
        at rest on a part that holds still, e.g. a hold or a stop's rest), the latest of them
        not after ``elapsed`` is taken: a rest that lasts is progress, not time 0.
        """
        hi = np.searchsorted(self.times, max(elapsed, self.time) + slack, side='right')
        lo = np.searchsorted(self.times, self.time, side='left')
        lo = min(lo, len(self.times) - 1)
        hi = max(hi, lo + 1)
        d = np.abs(self.positions[lo:hi] - np.asarray(q, dtype=float)).max(axis=1)
        k = int(np.argmin(d))
        ties = np.flatnonzero(d <= d[k] + 1e-9)
        if len(ties) > 1:
            due = ties[self.times[lo + ties] <= max(elapsed, self.time) + 1e-9]
            k = int(due[-1]) if len(due) else k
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


def within_limits(times, pos, vel, acc, vmax, amax, lower, upper) -> bool:
    """Return True when the controller's quintic through the points keeps every limit."""
    t = np.linspace(times[0], times[-1], 24 * (len(times) - 1) + 1)
    q, v, a = quintic_sample(times, pos, vel, acc, t)
    return bool(np.all(_kept(q, v, a, vmax, amax, lower, upper)))


def _kept(q, v, a, vmax, amax, lower, upper) -> np.ndarray:
    """Mask of the samples (positions, velocities, accelerations) within every limit."""
    return ((np.abs(v) <= vmax * (1 + 1e-6)) & (np.abs(a) <= amax * (1 + 1e-6))
            & (q >= lower - 1e-9) & (q <= upper + 1e-9))


def _prefix(old: TimedTrajectory, t_send: float, t_join: float
            ) -> tuple[list, list, list, list]:
    """
    Points of the running motion from the send time (time 0) to the join (time last).

    States of ``old`` every <= :data:`PREFIX_STEP` s, so that the controller's quintic
    through them is the running motion (two far points would cut its corners).
    """
    if not t_join > t_send:
        raise ConfigError(f'the join ({t_join:.3f} s) must come after the send time '
                          f'({t_send:.3f} s)')
    n = max(1, int(math.ceil((t_join - t_send) / PREFIX_STEP)))
    t = np.linspace(t_send, t_join, n + 1)
    q, v, a = old.sample(t)
    after = t >= old.duration           # the running motion has ended there: at rest
    v[after], a[after] = 0.0, 0.0
    return list(t - t_send), list(q), list(v), list(a)


def _brake_profile(q, v, a, tau: float, T2: float, t: np.ndarray):
    """Positions, velocities, accelerations (len(t), dof) of the three-phase brake."""
    a_d = -(v + a * tau / 2) / T2
    t = t[:, None]
    # phase 1 [0, tau]: acceleration ramps from a to a_d
    t1 = np.minimum(t, tau)
    p = q + v * t1 + a * t1 ** 2 / 2 + (a_d - a) * t1 ** 3 / (6 * tau)
    vel = v + a * t1 + (a_d - a) * t1 ** 2 / (2 * tau)
    acc = a + (a_d - a) * t1 / tau
    # phase 2 [tau, T2]: constant a_d
    t2 = np.clip(t - tau, 0.0, T2 - tau)
    p = p + vel * t2 + a_d * t2 ** 2 / 2
    vel = vel + a_d * t2
    acc = np.where(t > tau, a_d, acc)
    # phase 3 [T2, T2 + tau]: acceleration ramps from a_d to 0, the velocity to 0
    t3 = np.clip(t - T2, 0.0, tau)
    p = p + vel * t3 + a_d * t3 ** 2 / 2 - a_d * t3 ** 3 / (6 * tau)
    vel = vel + a_d * t3 - a_d * t3 ** 2 / (2 * tau)
    acc = np.where(t > T2, a_d * (1 - t3 / tau), acc)
    return p, vel, acc


def brake(q: np.ndarray, v: np.ndarray, a: np.ndarray, vmax: np.ndarray, amax: np.ndarray,
          lower: np.ndarray, upper: np.ndarray, step: float = 0.05, tau: float = 0.1
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """
    Points (times from the join, s; positions; velocities; accelerations) from (q, v, a) to rest.

    Every joint brakes over the same time T = T2 + ``tau`` along its current velocity: its
    acceleration ramps from ``a`` to a_d = -(v + a tau / 2) / T2 in ``tau`` s, stays there,
    and ramps to 0 in the last ``tau`` s, when the velocity reaches 0 (continuous
    acceleration, bounded jerk). Points every ``step`` s, exact values of that profile.
    T2 starts at ``max |v + a tau / 2| / (0.9 a_max)`` and grows by 20 % until the
    controller's quintic through the points stays within ``vmax``, ``amax`` and the position
    limits. A joint near ``vmax`` still accelerating overshoots it during the first ramp
    (by about a tau / 2) whatever T2 is: the ramp is then shortened (``tau`` / 2, / 5, / 10:
    a higher jerk, the limits kept). ConfigError when no ramp fits.
    """
    q, v, a = (np.asarray(x, dtype=float) for x in (q, v, a))
    vmax = np.asarray(vmax, dtype=float)
    ramps = [r for r in (tau, tau / 2, tau / 5, tau / 10)
             if np.all(np.abs(v + a * r / 2) <= vmax)] or [tau / 10]
    for ramp in ramps:
        T2 = max(float(np.max(np.abs(v + a * ramp / 2) / (0.9 * amax))), ramp)
        for _ in range(30):
            T = T2 + ramp
            t = np.linspace(0.0, T, max(2, int(math.ceil(T / step))) + 1)
            pos, vel, acc = _brake_profile(q, v, a, ramp, T2, t)
            vel[-1], acc[-1] = 0.0, 0.0
            if within_limits(t, pos, vel, acc, vmax, amax, lower, upper):
                return t, pos, vel, acc
            T2 *= 1.2
    raise ConfigError(f'no stop within the joint limits up to T = {T2 + ramp:.2f} s')


def stop_trajectory(old: TimedTrajectory, t_send: float, t_join: float, vmax: np.ndarray,
                    amax: np.ndarray, lower: np.ndarray, upper: np.ndarray
                    ) -> TimedTrajectory:
    """
    Decelerate from the running motion to rest within the joint limits, and hold.

    Times are trajectory times of ``old`` (s). The points: the running motion's states from
    ``t_send`` (time 0) to the join at ``t_join`` (time ``lead = t_join - t_send``), every
    <= :data:`PREFIX_STEP` s, then :func:`brake` from the join.
    """
    times, pos, vel, acc = _prefix(old, t_send, t_join)
    if not np.any(vel[-1]) and not np.any(acc[-1]):        # at rest at the join: no brake
        return TimedTrajectory(np.array(times), np.array(pos), np.array(vel), np.array(acc),
                               old.joint_names)
    t, p, v, a = brake(pos[-1], vel[-1], acc[-1], vmax, amax, lower, upper)
    return TimedTrajectory(np.r_[times, times[-1] + t[1:]], np.vstack([pos, p[1:]]),
                           np.vstack([vel, v[1:]]), np.vstack([acc, a[1:]]), old.joint_names)


def brake_end(old: TimedTrajectory, t_join: float, vmax: np.ndarray, amax: np.ndarray,
              lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Where (rad) a stop from the join at ``t_join`` comes to rest: the replan's start."""
    q, v, a = state_at(old, t_join)
    if t_join >= old.duration:
        return q
    return brake(q, v, a, vmax, amax, lower, upper)[1][-1]


def _blend(q: np.ndarray, v: np.ndarray, a: np.ndarray, new: TimedTrajectory, vmax, amax,
           lower, upper) -> tuple[int, float] | None:
    """
    (k, T_b): the earliest arrival on ``new`` by one quintic from (q, v, a) to its point k.

    k in 1..9 and T_b a multiple of ``new.times[k]`` (the controller's quintic between the two
    points must stay within the limits); None when no pair fits.
    """
    factors = (1.0, 1.1, 1.25, 1.4, 1.6, 1.8, 2.0, 2.5, 3.0)
    if np.any(v) or np.any(a):                 # already moving: it may get there sooner
        factors = (0.5, 0.7, 0.85) + factors
    ks = np.arange(1, min(len(new.times), 10))
    if ks.size == 0:
        return None
    f = np.asarray(factors)
    T_b = f[None, :] * new.times[ks][:, None]                          # (k, f)
    arrive = T_b + new.duration - new.times[ks][:, None]
    fits = (T_b > 0) & _single_quintics_within(
        q, v, a, new.positions[ks], new.velocities[ks], new.accelerations[ks], T_b,
        vmax, amax, lower, upper)
    if not fits.any():
        return None
    # per point k the first factor that fits (the soonest arrival there); the soonest of
    # those, the lowest k on a tie
    first = np.argmax(fits, axis=1)
    arrival = np.where(fits.any(axis=1), arrive[np.arange(len(ks)), first], np.inf)
    i = int(np.argmin(arrival))
    return int(ks[i]), float(T_b[i, first[i]])


def _single_quintics_within(q, v, a, pos, vel, acc, T, vmax, amax, lower, upper,
                            samples: int = 24) -> np.ndarray:
    """
    :func:`within_limits` of many one-segment quintics from (q, v, a) at once.

    ``pos``, ``vel``, ``acc`` (K, dof): the end states; ``T`` (K, F) the durations (> 0 where
    it matters). Returns (K, F): the quintic from (q, v, a) to end k in ``T[k, f]`` s keeps
    every limit at ``samples`` + 1 instants (as :func:`within_limits` samples one segment).
    """
    Tn = np.where(T > 0, T, 1.0)[:, :, None]                           # (K, F, 1)
    p0 = q[None, None]
    v0, v1 = v[None, None] * Tn, vel[:, None] * Tn
    a0, a1 = a[None, None] * Tn ** 2, acc[:, None] * Tn ** 2
    c3, c4, c5 = quintic_coefficients(pos[:, None] - p0, v0, v1, a0, a1)
    u = np.linspace(0.0, 1.0, samples + 1)[:, None, None, None]        # (S, 1, 1, 1)
    pq, dq, ddq = quintic_states(p0, v0, a0, c3, c4, c5, u)
    return np.all(_kept(pq, dq / Tn, ddq / Tn ** 2, vmax, amax, lower, upper), axis=(0, 3))


def _continued(head: tuple, T_b: float, k: int, new: TimedTrajectory, joint_names
               ) -> TimedTrajectory:
    times, pos, vel, acc = head
    return TimedTrajectory(np.r_[times, times[-1] + T_b + new.times[k:] - new.times[k]],
                           np.vstack([pos, new.positions[k:]]),
                           np.vstack([vel, new.velocities[k:]]),
                           np.vstack([acc, new.accelerations[k:]]),
                           new.joint_names or joint_names)


def splice(old: TimedTrajectory, t_send: float, t_join: float, new: TimedTrajectory,
           vmax: np.ndarray, amax: np.ndarray, lower: np.ndarray, upper: np.ndarray
           ) -> TimedTrajectory:
    """
    Brake the running motion from the join and continue with ``new``.

    ``new`` is planned from :func:`brake_end` (at rest); the result is
    :func:`stop_trajectory` followed by ``new`` from its point ``k`` on, reached from the
    rest point in ``T_b`` s (the controller's quintic from rest: a time-optimal plan starts
    with full acceleration, which a point at rest cannot carry); (k, T_b) is the pair with the
    earliest arrival whose quintic stays within the limits. Position, velocity and
    acceleration are continuous at the join (the running motion's) and at the brake's end
    (rest). ConfigError when ``new`` does not start at the brake's end or no pair fits.
    """
    stop = stop_trajectory(old, t_send, t_join, vmax, amax, lower, upper)
    rest = stop.positions[-1]
    if np.max(np.abs(rest - new.positions[0])) > 1e-6:
        raise ConfigError('the new plan does not start where the brake from the join ends')
    zero = np.zeros_like(rest)
    fit = _blend(rest, zero, zero, new, vmax, amax, lower, upper)
    if fit is None:
        raise ConfigError('no blend from rest onto the new plan within the joint limits')
    k, T_b = fit
    head = (stop.times, stop.positions, stop.velocities, stop.accelerations)
    return _continued(head, T_b, k, new, old.joint_names)


def continue_moving(old: TimedTrajectory, t_send: float, t_join: float, new: TimedTrajectory,
                    vmax: np.ndarray, amax: np.ndarray, lower: np.ndarray, upper: np.ndarray
                    ) -> TimedTrajectory:
    """
    Return the running motion up to the join, then ``new`` without stopping.

    ``new`` is planned from the join's position (``old`` at ``t_join``) or from where a brake
    from the join comes to rest (:func:`brake_end`, the plan :func:`splice` takes); the result
    is the running motion's states from ``t_send`` (time 0) to the join
    (:func:`stop_trajectory`'s prefix), then one quintic from the join's position, velocity
    and acceleration onto one of ``new``'s first points ``k`` (1..9: its start, the rest
    point, is passed by, not stopped at), reached in ``T_b`` s (the earliest arrival within
    the limits), then ``new`` from there: a replan that turns away while moving. The quintic
    leaves the planned path between the join and point ``k``: the caller checks the result
    (obstacles, live bodies). ConfigError when ``new`` starts elsewhere or no blend fits (the
    caller then brakes: :func:`splice`).
    """
    head = _prefix(old, t_send, t_join)
    q, v, a = head[1][-1], head[2][-1], head[3][-1]
    starts = [q]
    if np.any(v) or np.any(a):
        starts.append(brake(q, v, a, vmax, amax, lower, upper)[1][-1])
    if min(np.max(np.abs(s - new.positions[0])) for s in starts) > 1e-6:
        raise ConfigError('the new plan starts neither at the join nor where a brake from it '
                          'comes to rest')
    fit = _blend(q, v, a, new, vmax, amax, lower, upper)
    if fit is None:
        raise ConfigError('no blend from the moving join onto the new plan within the joint '
                          'limits')
    k, T_b = fit
    return _continued(tuple(np.array(x) for x in head), T_b, k, new, old.joint_names)


def protective_horizon(prediction_horizon: float, lead_time: float, max_velocity,
                       max_acceleration) -> float:
    """
    Time (s) a body's speed is projected over in its protective distance: T_r + T_s.

    ISO/TS 15066's v_h (T_r + T_s): the person moves on while the arm reacts (the tracking and
    decision delay ``prediction_horizon`` plus the join ``lead_time``, where the stop's brake
    starts) and brakes (at most ``max_velocity / (0.9 max_acceleration)``, the longest
    :func:`brake` from full speed, plus 0.2 s for its two 0.1 s acceleration ramps). The
    limits (rad/s, rad/s^2) may be per joint: the longest brake counts. The horizon of
    ``stomp_planner``'s live bodies and of the closed-loop evaluation.
    """
    vmax = np.asarray(max_velocity, dtype=float)
    amax = np.asarray(max_acceleration, dtype=float)
    stop = float(np.max(vmax / (0.9 * amax))) + 0.2
    return float(prediction_horizon) + float(lead_time) + stop


def hold_trajectory(q: np.ndarray, joint_names=(), duration: float = 0.05) -> TimedTrajectory:
    """Return a trajectory that holds ``q`` (rad): two points at rest."""
    q = np.asarray(q, dtype=float)
    z = np.zeros((2, q.size))
    return TimedTrajectory(np.array([0.0, duration]), np.vstack([q, q]), z, z, joint_names)
