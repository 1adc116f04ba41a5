"""
The paper's RRT baseline (OMPL RRTConnect, static obstacles only) and OMPL's optimizers.

* :class:`CollisionChecker` - a configuration is valid when it is inside the joint limits and
  no robot sample sphere (:attr:`RobotModel.point_radii`, plus ``margin``) reaches into a static
  obstacle (signed distance from :meth:`ObstacleSet.distance`). Batched over configurations;
  motions are checked at a joint-space resolution in one batch.
* :func:`plan_rrt` - OMPL RRTConnect or RRT in the joint box (one dimension per joint), the
  path simplified (by :func:`shortcut_path`, OMPL's ``PathSimplifier.simplify`` or its
  metric-space steps :func:`simplify_ompl_steps`), then resampled to W waypoints
  (:func:`resample_path`, keeping the simplified path's vertices when it has at most W, and
  thinning it validly with :func:`decimate_path` when an even resampling would cut a corner
  into an obstacle). ``RrtResult.straight_line`` tells whether the path is the straight
  start-goal line (:func:`straight_line_deviation`). The planner's method ``rrt`` (the
  paper's baseline) uses RRTConnect with a 0.25 rad step and ``'ompl_steps'``: a different,
  near-straight path per seed; with static obstacles only, ``'shortcut'`` and OMPL's full
  ``simplify`` both return the straight line whenever it is free (their first step is the
  direct start-goal motion), which is STOMP's own first guess.
* :func:`plan_optimizing` - RRT*, Informed RRT* or BIT* with :class:`CostMapObjective`, an
  ``ob.OptimizationObjective`` subclass whose ``motionCost`` integrates a batch state cost
  (e.g. eq. (8) in a cost map) along each motion. Used by the benchmark against STOMP.

OMPL 2.0.1 wheel notes: states come from ``space.allocState()``; a plain Python callable works as
the state validity checker; motions use a Python ``ob.MotionValidator`` subclass (one batched
check per motion instead of one Python call per state). Overriding ``stateCost`` on
``ob.StateCostIntegralObjective`` is ignored, so the objective subclasses
``ob.OptimizationObjective`` directly. PRM* with a Python objective hangs: not offered.

Reproducibility: OMPL draws from its own RNGs, each seeded at creation from a global seed
generator. :func:`seed_ompl` reseeds that generator (``ompl.util.RNG.setSeed``) right before a
planner is set up, so a plan with a given ``seed`` is reproducible within and across processes
(tested for RRTConnect). Not reproducible: a run that hits ``time_limit`` (how far it got depends
on machine speed - the optimizing planners always run to their limit, so their results vary
with load), and OMPL's ``PathSimplifier.simplify`` with a time budget. ``'ompl_steps'`` creates
its ``PathSimplifier`` after the seeded planner and runs a bounded number of steps, so it is
reproducible by seed (tested) unless its ``simplify_time`` runs out first.
The ``'shortcut'`` simplifier, resampling and STOMP are deterministic given their numpy
Generator.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from hacoll_ros.core.cancellation import is_cancelled
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.obstacles import ObstacleSet

LOG = logging.getLogger(__name__)

_OMPL = None

#: Planners of :func:`plan_optimizing`.
OPTIMIZING_PLANNERS = ('RRTstar', 'InformedRRTstar', 'BITstar')

#: Planners of :func:`plan_rrt`.
RRT_PLANNERS = ('RRTConnect', 'RRT')

#: Path simplifiers of :func:`plan_rrt`.
SIMPLIFIERS = ('shortcut', 'ompl', 'ompl_steps', 'none')

#: A path whose vertices are all within this (rad, joint-space distance) of the straight
#: start-goal segment counts as the straight line (:func:`straight_line_deviation`).
STRAIGHT_LINE_TOLERANCE = 1e-3


def _ompl():
    """Import OMPL lazily (it is slow to import) and silence its console logging."""
    global _OMPL
    if _OMPL is None:
        from ompl import base as ob, geometric as og, util as ou
        ou.setLogLevel(ou.LogLevel.LOG_ERROR)
        _OMPL = (ob, og, ou)
    return _OMPL


def seed_ompl(seed: int) -> None:
    """
    Seed OMPL's RNG seed generator, so that the planners set up next sample reproducibly.

    OMPL logs an error when this happens after random numbers were drawn ("changing seed now
    will not lead to deterministic sampling") but still reseeds the generator that seeds every
    new RNG instance; the planners here create theirs at setup, after this call. The log is
    silenced for the call.
    """
    _, _, ou = _ompl()
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed) % 0x7FFFFFFE + 1)     # > 0, distinct for 0 and 1
    finally:
        ou.setLogLevel(level)


@dataclass(frozen=True)
class RrtOptions:
    """
    Settings of :func:`plan_rrt` and :func:`plan_optimizing`.

    Parameters
    ----------
    time_limit
        Planning time limit, s (RRTConnect and RRT stop at the first solution).
    planner
        ``'RRTConnect'`` (STOMP's RRT initial guesses) or ``'RRT'`` (the paper's baseline,
        LaValle's RRT with OMPL's goal bias).
    simplifier
        ``'shortcut'`` (:func:`shortcut_path`: greedy vertex reduction then random shortcuts
        drawn from the numpy Generator - fast and reproducible; its first step is the direct
        start-goal motion), ``'ompl'`` (OMPL's ``PathSimplifier.simplify`` for
        ``simplify_time``: ends with ``reduceVertices``, whose first step is also the direct
        start-goal motion), ``'ompl_steps'`` (the metric-space steps of OMPL's ``simplify``
        - ``partialShortcutPath`` rounds while they improve, at most 6, then
        ``smoothBSpline(3, length / 100)`` - without the final ``reduceVertices``: shortcuts
        of at most a third of the path length each, so a path stays a sampled one instead of
        becoming the straight line whenever that is free; see :func:`simplify_ompl_steps`) or
        ``'none'``.
    simplify_time
        Time budget of OMPL's path simplifier, s (``'ompl'``; an upper bound for
        ``'ompl_steps'``, which stops earlier when no step improves).
    shortcut_attempts
        Random shortcut attempts of the ``'shortcut'`` simplifier.
    resolution
        Joint-space step of motion collision checks, rad.
    margin
        Extra clearance around each robot sample sphere, metres.
    range
        RRT step length, rad (0 = OMPL's automatic choice).
    num_waypoints
        W, waypoints of the resampled output.

    """

    time_limit: float = 1.0
    planner: str = 'RRTConnect'
    simplifier: str = 'shortcut'
    simplify_time: float = 0.02
    shortcut_attempts: int = 20
    resolution: float = 0.05
    margin: float = 0.0
    range: float = 0.0
    num_waypoints: int = 30

    def __post_init__(self) -> None:
        if not (self.time_limit > 0 and self.simplify_time >= 0):
            raise ConfigError('time_limit must be > 0 s and simplify_time >= 0 s')
        if not (self.resolution > 0 and self.margin >= 0 and self.range >= 0):
            raise ConfigError('resolution must be > 0 rad, margin and range >= 0')
        if int(self.num_waypoints) < 2:
            raise ConfigError('num_waypoints must be >= 2')
        if self.simplifier not in SIMPLIFIERS:
            raise ConfigError(f'simplifier must be one of {SIMPLIFIERS}, got '
                              f'{self.simplifier!r}')
        if self.planner not in RRT_PLANNERS:
            raise ConfigError(f'planner must be one of {RRT_PLANNERS}, got {self.planner!r}')
        if int(self.shortcut_attempts) < 0:
            raise ConfigError('shortcut_attempts must be >= 0')
        object.__setattr__(self, 'shortcut_attempts', int(self.shortcut_attempts))
        object.__setattr__(self, 'num_waypoints', int(self.num_waypoints))


@dataclass(frozen=True)
class RrtResult:
    """
    Outcome of an OMPL plan.

    ``status`` is ``'succeeded'``, ``'failed'`` or ``'canceled'``; ``path`` the (simplified)
    OMPL path (M, dof) and ``waypoints`` its resampling to W points (both None on failure);
    ``plan_time`` in s; ``cost`` the objective value for optimizing planners (else NaN);
    ``straight_line`` True when the path is the straight start-goal line (every vertex within
    :data:`STRAIGHT_LINE_TOLERANCE`), ``deviation`` its largest distance from that line, rad.
    """

    status: str
    reason: str
    path: np.ndarray | None
    waypoints: np.ndarray | None
    plan_time: float
    cost: float = float('nan')
    straight_line: bool = False
    deviation: float = float('nan')

    @property
    def success(self) -> bool:
        """Return True on success."""
        return self.status == 'succeeded'


class CollisionChecker:
    """
    Batched validity of configurations against joint limits and static obstacles.

    Parameters
    ----------
    robot
        :class:`hacoll_ros.core.robot.robot_model.RobotModel` (sample spheres and limits).
    obstacles
        Static obstacles in the robot's workspace frame.
    margin
        Extra clearance, metres, added to every sphere radius.

    """

    def __init__(self, robot, obstacles: ObstacleSet, margin: float = 0.0) -> None:
        self.robot = robot
        self.obstacles = obstacles
        self.margin = float(margin)
        self._clear = np.asarray(robot.point_radii, dtype=float) + self.margin
        self.checks = 0

    def colliding(self, q: np.ndarray) -> np.ndarray:
        """Mask (...,) of configurations (..., dof) with a sample sphere in an obstacle."""
        q = np.asarray(q, dtype=float)
        lead = q.shape[:-1]
        flat = q.reshape(-1, self.robot.dof)
        self.checks += flat.shape[0]
        if len(self.obstacles) == 0:
            return np.zeros(lead, dtype=bool)
        pts = self.robot.sample_points(flat)                       # (n, P, 3)
        hit = np.any(self.obstacles.distance(pts) < self._clear, axis=1)
        return hit.reshape(lead)

    def valid(self, q: np.ndarray) -> np.ndarray:
        """Mask (...,) of finite configurations inside the limits and collision-free."""
        q = np.asarray(q, dtype=float)
        ok = np.all(np.isfinite(q), axis=-1) & self.robot.within_limits(np.nan_to_num(q))
        out = ok.copy()
        if ok.any():
            out[ok] = ~self.colliding(q[ok])
        return out

    def densify(self, waypoints: np.ndarray, resolution: float) -> np.ndarray:
        """Return configurations along a polyline (M, dof) at most ``resolution`` rad apart."""
        w = np.asarray(waypoints, dtype=float)
        out = [w[:1]]
        for a, b in zip(w[:-1], w[1:]):
            n = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / resolution)))
            s = np.arange(1, n + 1)[:, None] / n
            out.append(a[None] + s * (b - a)[None])
        return np.concatenate(out)

    def path_valid(self, waypoints: np.ndarray, resolution: float = 0.05) -> bool:
        """Tell whether the whole polyline is valid at the checking resolution (rad)."""
        return bool(np.all(self.valid(self.densify(waypoints, resolution))))

    def first_invalid(self, waypoints: np.ndarray,
                      resolution: float = 0.05) -> tuple[int, np.ndarray] | None:
        """Index of the first invalid densified configuration and that configuration, or None."""
        dense = self.densify(waypoints, resolution)
        bad = np.flatnonzero(~self.valid(dense))
        return None if bad.size == 0 else (int(bad[0]), dense[bad[0]])


def resample_path(path: np.ndarray, num: int) -> np.ndarray:
    """
    Resample a joint-space polyline (M, dof) to ``num`` waypoints evenly by arc length.

    When ``num >= M`` every vertex is kept (so the resampled polyline is the original one) and
    the remaining points are spread over the segments in proportion to their length; when
    ``num < M`` the points are placed evenly by arc length.
    """
    p = np.asarray(path, dtype=float)
    if p.ndim != 2 or p.shape[0] < 1:
        raise ConfigError('path must be (M >= 1, dof)')
    num = int(num)
    if p.shape[0] == 1:
        return np.repeat(p, num, axis=0)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    total = float(seg.sum())
    M = p.shape[0]
    if total <= 0.0:
        return np.repeat(p[:1], num, axis=0)
    if num < M:
        s = np.concatenate([[0.0], np.cumsum(seg)])
        target = np.linspace(0.0, float(s[-1]), num)
        out = np.stack([np.interp(target, s, p[:, j]) for j in range(p.shape[1])], axis=1)
        out[0], out[-1] = p[0], p[-1]
        return out
    extra = num - M
    share = seg / total * extra
    counts = np.floor(share).astype(int)
    rest = extra - int(counts.sum())
    if rest > 0:
        counts[np.argsort(-(share - counts))[:rest]] += 1
    out = [p[:1]]
    for i in range(M - 1):
        n = counts[i] + 1
        s = np.arange(1, n + 1)[:, None] / n
        out.append(p[i][None] + s * (p[i + 1] - p[i])[None])
    return np.concatenate(out)


def decimate_path(checker: CollisionChecker, path: np.ndarray, num: int,
                  resolution: float = 0.05) -> np.ndarray:
    """
    Drop vertices of a valid polyline (M, dof) until at most ``num`` remain, staying valid.

    Repeatedly removes the interior vertex that lies closest to the chord of its neighbours
    (the least change of shape: a B-spline-smoothed path keeps its curve) when the motion
    between the neighbours is valid at ``resolution`` rad. Returns fewer than M but possibly
    more than ``num`` vertices when no further vertex can go; start and goal always stay.
    """
    p = [np.asarray(v, dtype=float) for v in np.asarray(path, dtype=float)]
    blocked: set[int] = set()          # ids of vertices whose removal was found invalid
    ids = list(range(len(p)))
    while len(p) > max(int(num), 2):
        arr = np.stack(p)
        a, m, b = arr[:-2], arr[1:-1], arr[2:]
        d = b - a
        n2 = np.maximum(np.sum(d * d, axis=1), 1e-300)
        lam = np.clip(np.sum((m - a) * d, axis=1) / n2, 0.0, 1.0)
        dev = np.linalg.norm(m - (a + lam[:, None] * d), axis=1)
        removed = False
        for k in np.argsort(dev, kind='stable'):
            if ids[k + 1] in blocked:
                continue
            if checker.path_valid(np.stack([p[k], p[k + 2]]), resolution):
                del p[k + 1]
                del ids[k + 1]
                blocked.clear()           # the neighbours' chords changed
                removed = True
                break
            blocked.add(ids[k + 1])
        if not removed:
            break
    return np.stack(p)


def shortcut_path(checker: CollisionChecker, path: np.ndarray, rng: np.random.Generator,
                  resolution: float = 0.05, attempts: int = 20) -> np.ndarray:
    """
    Shorten a valid joint-space polyline (M, dof) without leaving the valid set.

    First greedy vertex reduction (from each kept vertex jump to the farthest vertex reachable
    by a valid straight motion), then ``attempts`` random shortcuts between two points drawn
    uniformly along the path (kept when the straight motion between them is valid). Every
    accepted motion is checked at ``resolution`` rad, so the result is valid whenever the
    input was.
    """
    p = np.asarray(path, dtype=float)
    if p.shape[0] <= 2:
        return p.copy()
    # greedy reduction
    out = [p[0]]
    i = 0
    M = p.shape[0]
    while i < M - 1:
        j = M - 1
        while j > i + 1 and not checker.path_valid(np.stack([p[i], p[j]]), resolution):
            j -= 1
        out.append(p[j])
        i = j
    p = np.stack(out)
    for _ in range(attempts):
        if p.shape[0] <= 2:
            break
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        a, b = np.sort(rng.uniform(0.0, cum[-1], 2))
        ia = int(np.searchsorted(cum, a, side='right') - 1)
        ib = int(np.searchsorted(cum, b, side='right') - 1)
        ia = min(ia, len(seg) - 1)
        ib = min(ib, len(seg) - 1)
        if ib <= ia:
            continue  # both on one segment: nothing to gain
        qa = p[ia] + (a - cum[ia]) / max(seg[ia], 1e-12) * (p[ia + 1] - p[ia])
        qb = p[ib] + (b - cum[ib]) / max(seg[ib], 1e-12) * (p[ib + 1] - p[ib])
        if checker.path_valid(np.stack([qa, qb]), resolution):
            p = np.concatenate([p[:ia + 1], qa[None], qb[None], p[ib + 1:]])
            # drop duplicate neighbours created at segment ends
            keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
            p = p[keep]
    return p


def straight_line_deviation(path: np.ndarray, start: np.ndarray | None = None,
                            goal: np.ndarray | None = None) -> float:
    """
    Largest joint-space distance (rad) of the path's vertices (M, dof) from the segment.

    The segment runs from ``start`` to ``goal`` (default: the path's first and last vertex).
    A polyline through points all within a tolerance of the segment is, within it, the
    straight line (its parameterization aside).
    """
    p = np.asarray(path, dtype=float)
    a = p[0] if start is None else np.asarray(start, dtype=float)
    b = p[-1] if goal is None else np.asarray(goal, dtype=float)
    d = b - a
    n2 = float(d @ d)
    lam = np.zeros(len(p)) if n2 <= 0.0 else np.clip((p - a) @ d / n2, 0.0, 1.0)
    return float(np.max(np.linalg.norm(p - (a + lam[:, None] * d), axis=1)))


def simplify_ompl_steps(si, space, path, time_budget: float, checker: CollisionChecker,
                        resolution: float, to_np: Callable) -> int:
    """
    Simplify an OMPL path in place with the metric-space steps of ``PathSimplifier.simplify``.

    ``partialShortcutPath`` (OMPL 2's successor of ``shortcutPath``: random shortcuts between
    two points at most a third of the path length apart) is repeated while it improves, at
    most 6 times, then ``smoothBSpline(path, 3, length / 100)``: the order of OMPL's
    ``simplify``, without its closing ``reduceVertices`` (which first tries the direct
    start-goal motion and so returns the straight line whenever that is free of the static
    obstacles). In the OMPL 2.0.1 wheel ``partialShortcutPath`` was seen to leave invalid
    states on paths near obstacles (``simplify`` repairs them with ``checkAndRepair``, which the
    bindings cannot return): every step is therefore checked with ``checker`` at ``resolution``
    rad and undone if the path became invalid. Stops when ``time_budget`` (s) is used up. The
    simplifier's RNG is seeded from OMPL's seed generator (:func:`seed_ompl`), so a seeded plan
    simplifies reproducibly while the budget holds. Returns the number of kept shortcut rounds.
    """
    _, og, _ = _ompl()
    deadline = time.perf_counter() + float(time_budget)
    simplifier = og.PathSimplifier(si)

    def checked(step) -> bool:
        before = _path_array(path, to_np)
        changed = bool(step())
        if checker.path_valid(_path_array(path, to_np), resolution):
            return changed
        path.clear()
        for q in before:
            path.append(_set_state(space, q))
        return False

    rounds = 0
    for _ in range(6):
        if time.perf_counter() >= deadline:
            break
        if checked(lambda: simplifier.partialShortcutPath(path)):
            rounds += 1
        elif checker.path_valid(_path_array(path, to_np), resolution):
            break                                            # no improvement: done
    if time.perf_counter() < deadline:
        checked(lambda: simplifier.smoothBSpline(path, 3, float(path.length()) / 100.0)
                or True)
    return rounds


def _joint_vector(q, robot, what: str) -> np.ndarray:
    """``q`` as (dof,) floats of ``robot`` (ConfigError naming ``what`` otherwise)."""
    arr = np.asarray(q, dtype=float).reshape(-1)
    if arr.shape != (robot.dof,):
        raise ConfigError(f'{what} needs {robot.dof} joint values (one per joint of '
                          f'{robot.name}), got {arr.size}')
    return arr


def _make_space(robot, checker: CollisionChecker, resolution: float):
    ob, og, _ = _ompl()
    dof = int(robot.dof)
    space = ob.RealVectorStateSpace(dof)
    bounds = ob.RealVectorBounds(dof)
    for j in range(dof):
        bounds.setLow(j, float(robot.limits.lower[j]))
        bounds.setHigh(j, float(robot.limits.upper[j]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)

    def to_np(state) -> np.ndarray:
        return np.array([state[j] for j in range(dof)])

    def is_valid(state) -> bool:
        return bool(checker.valid(to_np(state)[None])[0])

    class _BatchMotionValidator(ob.MotionValidator):
        """Checks a whole motion in one batched FK call."""

        def checkMotion(self, s1, s2, *rest) -> bool:  # noqa: N802 - OMPL's name
            a, b = to_np(s1), to_np(s2)
            n = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / resolution)))
            s = np.arange(1, n + 1)[:, None] / n
            return bool(np.all(checker.valid(a[None] + s * (b - a)[None])))

    si.setStateValidityChecker(is_valid)
    mv = _BatchMotionValidator(si)
    si.setMotionValidator(mv)
    si.setup()
    return space, si, mv, to_np


def _set_state(space, values: np.ndarray):
    st = space.allocState()
    for j in range(len(values)):
        st[j] = float(values[j])
    return st


def _path_array(path, to_np) -> np.ndarray:
    return np.stack([to_np(path.getState(i)) for i in range(path.getStateCount())])


def _termination(time_limit: float, cancel):
    ob, _, _ = _ompl()
    timed = ob.timedPlannerTerminationCondition(float(time_limit))
    if cancel is None:
        return timed
    if isinstance(cancel, threading.Event):
        fn = cancel.is_set
    else:
        fn = cancel
    return ob.plannerOrTerminationCondition(timed, ob.PlannerTerminationCondition(
        lambda: bool(fn())))


def _invalid_endpoint(checker: 'CollisionChecker', start: np.ndarray,
                      goal: np.ndarray) -> str:
    """Return why the start or goal cannot be planned from or to ('' when both are valid)."""
    if not checker.valid(start[None])[0]:
        return 'start is invalid (limits or collision)'
    if not checker.valid(goal[None])[0]:
        return 'goal is invalid (limits or collision)'
    return ''


def _problem(robot, checker: 'CollisionChecker', opts: 'RrtOptions', start: np.ndarray,
             goal: np.ndarray, seed: int | None):
    """Seed OMPL and build the space and problem definition from ``start`` to ``goal``."""
    if seed is not None:
        seed_ompl(seed)
    ob, og, _ = _ompl()
    space, si, _mv, to_np = _make_space(robot, checker, opts.resolution)
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(_set_state(space, start), _set_state(space, goal))
    return og, si, to_np, pdef


def plan_rrt(robot, obstacles: ObstacleSet, start: np.ndarray, goal: np.ndarray,
             options: RrtOptions | None = None, seed: int | None = None,
             cancel: Callable[[], bool] | threading.Event | None = None,
             checker: CollisionChecker | None = None,
             rng: np.random.Generator | None = None) -> RrtResult:
    """
    OMPL RRTConnect or RRT from ``start`` to ``goal`` (rad, (dof,)) avoiding static obstacles.

    ``seed`` seeds OMPL's RNG (see the module notes); ``rng`` draws the shortcuts of the
    ``'shortcut'`` simplifier (default: a Generator seeded with ``seed`` or 0).

    Returns
    -------
    RrtResult
        ``waypoints`` (W, dof) on success: the simplified path resampled by
        :func:`resample_path` (evenly by arc length when it has more than W vertices; if that
        polyline cuts into an obstacle, the path is first thinned by :func:`decimate_path`,
        keeping it valid); start and goal exactly as given.

    """
    opts = options or RrtOptions()
    t0 = time.perf_counter()
    checker = checker or CollisionChecker(robot, obstacles, opts.margin)
    start = _joint_vector(start, robot, 'start')
    goal = _joint_vector(goal, robot, 'goal')
    invalid = _invalid_endpoint(checker, start, goal)
    if invalid:
        return RrtResult('failed', invalid, None, None, time.perf_counter() - t0)
    og, si, to_np, pdef = _problem(robot, checker, opts, start, goal, seed)
    space = si.getStateSpace()
    planner = getattr(og, opts.planner)(si)
    if opts.range > 0:
        planner.setRange(opts.range)
    planner.setProblemDefinition(pdef)
    planner.setup()
    solved = planner.solve(_termination(opts.time_limit, cancel))
    elapsed = time.perf_counter() - t0
    if is_cancelled(cancel):
        return RrtResult('canceled', 'canceled', None, None, elapsed)
    if not pdef.hasExactSolution():
        return RrtResult('failed', f'{opts.planner} found no path within {opts.time_limit} s '
                         f'({solved})', None, None, elapsed)
    path = pdef.getSolutionPath()
    if opts.simplifier == 'ompl' and opts.simplify_time > 0:
        og.PathSimplifier(si).simplify(path, float(opts.simplify_time))
    elif opts.simplifier == 'ompl_steps' and opts.simplify_time > 0:
        simplify_ompl_steps(si, space, path, opts.simplify_time, checker, opts.resolution,
                            to_np)
    arr = _path_array(path, to_np)
    arr[0], arr[-1] = start, goal
    if opts.simplifier == 'shortcut':
        gen = rng if rng is not None else np.random.default_rng(0 if seed is None else seed)
        arr = shortcut_path(checker, arr, gen, opts.resolution, opts.shortcut_attempts)
    waypoints = resample_path(arr, opts.num_waypoints)
    if len(arr) > opts.num_waypoints and not checker.path_valid(waypoints, opts.resolution):
        # the paper's W waypoints evenly along a densely smoothed path cut a corner into an
        # obstacle: drop vertices of the checked path instead, keeping it valid
        arr = decimate_path(checker, arr, opts.num_waypoints, opts.resolution)
        if len(arr) > opts.num_waypoints:
            arr = shortcut_path(checker, arr, np.random.default_rng(0), opts.resolution, 0)
        waypoints = resample_path(arr, opts.num_waypoints)
    dev = straight_line_deviation(arr)
    return RrtResult('succeeded', '', arr, waypoints, time.perf_counter() - t0,
                     straight_line=dev <= STRAIGHT_LINE_TOLERANCE, deviation=dev)


_OBJECTIVE_CLASS: list = []


def _objective_class():
    if _OBJECTIVE_CLASS:
        return _OBJECTIVE_CLASS[0]
    ob, _, _ = _ompl()

    class CostMapObjective(ob.OptimizationObjective):
        """
        Path integral of a batch state cost: motionCost = sum_k c(q_k) * step (rad).

        ``state_cost`` maps configurations (n, dof) to costs (n,); each motion is split into
        steps of at most ``resolution`` rad (inf-norm) and evaluated in one batch, the cost
        weighted by the Euclidean joint-space length of each step, plus ``length_weight``
        times the motion length (keeps the objective positive in cost-free space).
        """

        def __init__(self, si, state_cost: Callable[[np.ndarray], np.ndarray],
                     resolution: float = 0.05, length_weight: float = 0.0) -> None:
            super().__init__(si)
            self._fn = state_cost
            self._res = float(resolution)
            self._lw = float(length_weight)
            self._dof = int(si.getStateDimension())
            self.evaluations = 0

        def stateCost(self, s):  # noqa: N802 - OMPL's name
            q = np.array([s[j] for j in range(self._dof)])[None]
            self.evaluations += 1
            return ob.Cost(float(self._fn(q)[0]))

        def motionCost(self, s1, s2):  # noqa: N802 - OMPL's name
            a = np.array([s1[j] for j in range(self._dof)])
            b = np.array([s2[j] for j in range(self._dof)])
            length = float(np.linalg.norm(b - a))
            n = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / self._res)))
            s = (np.arange(n) + 0.5)[:, None] / n
            c = self._fn(a[None] + s * (b - a)[None])
            self.evaluations += n
            return ob.Cost(float(np.sum(c)) * length / n + self._lw * length)

    _OBJECTIVE_CLASS.append(CostMapObjective)
    return CostMapObjective


def make_objective(si, state_cost: Callable[[np.ndarray], np.ndarray], resolution: float = 0.05,
                   length_weight: float = 0.0):
    """Make a :class:`CostMapObjective` (``ob.OptimizationObjective`` subclass) on ``si``."""
    return _objective_class()(si, state_cost, resolution, length_weight)


def plan_optimizing(robot, obstacles: ObstacleSet, start: np.ndarray, goal: np.ndarray,
                    state_cost: Callable[[np.ndarray], np.ndarray], planner: str = 'RRTstar',
                    options: RrtOptions | None = None, seed: int | None = None,
                    length_weight: float = 0.0,
                    cancel: Callable[[], bool] | threading.Event | None = None) -> RrtResult:
    """
    Plan with an OMPL optimizing planner minimizing the path integral of ``state_cost``.

    Runs for the whole ``options.time_limit`` (no early stop), then resamples the best path to
    W waypoints without simplification (simplifying would undo the optimization).
    """
    if planner not in OPTIMIZING_PLANNERS:
        raise ConfigError(f'planner must be one of {OPTIMIZING_PLANNERS}, got {planner!r}')
    opts = options or RrtOptions()
    t0 = time.perf_counter()
    checker = CollisionChecker(robot, obstacles, opts.margin)
    start = _joint_vector(start, robot, 'start')
    goal = _joint_vector(goal, robot, 'goal')
    invalid = _invalid_endpoint(checker, start, goal)
    if invalid:
        return RrtResult('failed', invalid, None, None, time.perf_counter() - t0)
    og, si, to_np, pdef = _problem(robot, checker, opts, start, goal, seed)
    objective = make_objective(si, state_cost, opts.resolution, length_weight)
    pdef.setOptimizationObjective(objective)
    algo = getattr(og, planner)(si)
    if opts.range > 0 and hasattr(algo, 'setRange'):
        algo.setRange(opts.range)
    algo.setProblemDefinition(pdef)
    algo.setup()
    algo.solve(_termination(opts.time_limit, cancel))
    elapsed = time.perf_counter() - t0
    if not pdef.hasExactSolution():
        return RrtResult('failed', f'{planner} found no path within {opts.time_limit} s', None,
                         None, elapsed)
    path = pdef.getSolutionPath()
    arr = _path_array(path, to_np)
    arr[0], arr[-1] = start, goal
    cost = float(path.cost(objective).value())
    return RrtResult('succeeded', '', arr, resample_path(arr, opts.num_waypoints), elapsed,
                     cost)
