"""
The paper's planning pipeline for one request (Zhao & Pan, Sections II-C and III).

Stable public API (the ``stomp_planner`` node and ``hacoll plan`` build on it):

``Planner(robot: RobotModel, obstacles: ObstacleSet, options: PlannerOptions | None = None)``
    ``Planner.from_scene(scene, options=None)`` builds robot and obstacles from a Scene.

``Planner.prepare(cost_map, method=None)`` optionally precomputes per-map data (obstacle
    distance field on the map's grid) so that it is not part of the first ``plan_time``.

``Planner.warm_up()`` runs one small plan so that the first real one pays no first-use cost
    (imports, the timing's constraints); the node calls it at configure, ``hacoll plan`` before
    its plan.

``Planner.initial_guesses(start, goal, cost_map, method=None, rng=None)`` the named guesses
    a plan with the same arguments starts STOMP from.

``Planner.plan(start, goal=None, *, goal_pose=None, method=None, cost_map=None,
metric_map=None, rng=None, cancel=None, progress=None, empty_map=None) -> PlanResult``
    ``start``/``goal`` joint configurations (dof,) in ``robot.joint_names`` order (rad; a UR:
    6 in driver order, the Panda: 7); or ``goal_pose``
    ``x y z qx qy qz qw`` / (4, 4) of the end effector (UR ``tool0``) in the workspace frame
    (IK through
    pinocchio, the solution nearest to the start). ``method`` ``'rrt' | 'occ' | 'occ_sdf'``
    (default ``options.method``). ``cost_map`` a :class:`CostLayers` (the planner picks eq. 6
    or 7 by method and measures trajcost in occ_sdf) or a :class:`CostMap` used as is (and for
    trajcost unless ``metric_map`` is given); methods ``occ``/``occ_sdf`` need one, ``rrt``
    does not. ``rng`` a numpy Generator or an int seed. ``cancel`` a threading.Event or a
    callable returning True. ``progress(iteration, cost)`` is called by STOMP.
    Never raises for planning failures: the result carries ``status`` and ``reason``.
    Edge cases: a goal within ``options.hold_tolerance`` rad (every joint) of the start is
    answered at once with a hold (succeeded, ``guess`` ``'already_there'``: a rest trajectory
    of two points at the start, ``options.timing.min_segment`` s, trajlen 0); in a map that
    holds no person (``empty_map`` True, or None and CostLayers whose occupancy is uniform:
    H all zero) the straight line is the plan when it is collision-free (``guess``
    ``'straight_line'``, no STOMP: the objective there has nothing of the person to avoid).

``PlanResult`` fields: ``status`` ('succeeded' | 'failed' | 'canceled'), ``reason`` (text),
``failure`` (code, '' on success, see ``FAILURE_CODES``), ``method``, ``trajectory``
(:class:`TimedTrajectory`: times, positions, velocities, accelerations, joint_names; checked
collision-free along its splines, so it may hold 3x or 9x the W points where the spline through
the W waypoints would cut a corner; the time-optimal timing adds up to
``timing.num_points`` - 1 points in its longer gaps), ``waypoints`` (W, dof), ``start``,
``goal`` (dof,), ``trajcost``, ``trajlen`` (m), ``exec_time`` (s), ``plan_time`` (s),
``stomp_cost``, ``iterations``, ``guess`` (which initial guess won: 'straight_line',
'detour_1'.., 'route_over'.., 'rrt_1'.., 'retreat_line'.. (below), 'already_there' (a hold)
or, for method rrt, 'rrt'),
``candidates`` (guess -> final STOMP cost, or its cost when it was abandoned early; an RRT
path identical to an earlier guess - e.g. simplified to the straight line - is run once),
``fallback`` (True when every STOMP result collided and a collision-free initial guess - the
straight line, a detour or an RRT path, the cheapest first - was kept),
``straight_line`` (True when the waypoints lie on the straight start-goal line within
``rrt_baseline.STRAIGHT_LINE_TOLERANCE`` rad: how often the baseline is STOMP's own first guess),
``map_timing`` (True when the timing kept the map's speed bound, ``options.map_timing``),
``by_arrival`` (True when the constraint's ``execution_time`` chose the plan: below) and
``unoptimized`` (True when that choice was an initial guess as it was, not its STOMP result).

A ``constraint`` with an ``execution_time(timed)`` (s; the speed-scaled monitor's
:func:`hacoll_ros.core.execution.ssm.live_constraint`) changes the selection: every STOMP result
and every initial guess that passes the checks is ranked by the time the monitor would take to
run it, and the soonest wins (within ``ARRIVAL_TOLERANCE``, the cheaper STOMP result); none
with a finite time: the cost order below. Beside a body the live cost alone prefers a long way
round (measured: 2.6 rad of joint travel for a 0.83 rad move past a held hand). A constraint
with a ``retreat_path(start, lower, upper)`` (the way out of a protective distance the start is
inside, :meth:`hacoll_ros.core.execution.monitor.LiveConstraint.retreat_path`) adds the
guesses ``retreat_line``, ``retreat_over``, ``retreat_left``, ``retreat_right``: that way out,
then the line or a route to the goal (every other guess heads for the goal and loses margin
at once, which the retreat rule refuses).

Pipeline (methods ``occ``/``occ_sdf``): initial guesses = the straight joint-space line,
``guesses.count`` smooth detours of it chosen where STOMP's objective is low
(:mod:`hacoll_ros.core.planning.initial_guesses`; they keep the multi-start real when the line is
free) and ``rrt_guesses`` OMPL RRTConnect paths (static obstacles only; skipped when the line is
free, they would shortcut to it), STOMP from each - batched in one run, every guess with its own
noise stream, the poorer starts abandoned after ``stomp.abandon_iteration`` iterations - with state
cost eq. (8) in the chosen cost map plus a static-obstacle clearance penalty, joint-limit and
joint-step penalties; the lowest-cost result that passes the hard collision check (joint limits and
no sample sphere inside a static obstacle, checked densely) is timed within ``options.timing``
capped per joint at the model's velocity and acceleration limits (``Planner.timing``; UR: pi rad/s
and 5 rad/s^2, the Panda: its URDF and Franka's limits). With ``options.map_timing`` on for the
method, the timing also keeps the human-aware speed bound from the map
(:mod:`hacoll_ros.core.planning.map_timing`: near the region H > 0 of the CostLayers' sdf, or of
``human_distance``, no faster than lets the arm stop before a person leaving it arrives). Method
``rrt`` is the paper's baseline (``options.baseline``): an OMPL RRTConnect path seeded from ``rng``
(a different path per seed), simplified by OMPL's PathSimplifier steps (partial shortcuts and
B-spline smoothing, not the direct start-goal jump) and resampled to W waypoints, timed the same
way.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from hacoll_ros.core.cancellation import is_cancelled
from hacoll_ros.core.config import load_yaml_mapping
from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.planning.initial_guesses import detour_guesses, GuessOptions, route_guesses
from hacoll_ros.core.planning.map_timing import HumanDistance, MapSpeedBound, MapTimingOptions
from hacoll_ros.core.planning.metrics import trajcost as metric_trajcost, trajlen as metric_trajlen
from hacoll_ros.core.maps.obstacles import ObstacleSet
from hacoll_ros.core.robot.robot_model import IkOptions, RobotModel, pose_from_xyz_quat
from hacoll_ros.core.planning.rrt_baseline import (CollisionChecker, RrtOptions,
                                                   STRAIGHT_LINE_TOLERANCE, plan_rrt,
                                                   resample_path, seed_ompl,
                                                   straight_line_deviation)
from hacoll_ros.core.planning.stomp import (JointLimitCost, RobotMapCost, Stomp, StompOptions,
                                            VelocityCost, straight_line, sum_costs)
from hacoll_ros.core.planning.timing import TimedTrajectory, TimingOptions, time_parameterize

LOG = logging.getLogger(__name__)

METHODS = ('rrt', 'occ', 'occ_sdf')

STATUS_SUCCEEDED = 'succeeded'
STATUS_FAILED = 'failed'
STATUS_CANCELED = 'canceled'
#: s: a candidate that arrives within this of the soonest counts as tied with it
#: (:meth:`Planner._soonest`; the STOMP cost then decides).
ARRIVAL_TOLERANCE = 0.02
#: Most candidates :meth:`Planner._soonest` times (the quickest by :func:`least_duration`).
ARRIVAL_CANDIDATES = 5

#: Failure codes of PlanResult.failure.
FAILURE_CODES = ('invalid_input', 'start_out_of_limits', 'start_in_collision',
                 'goal_out_of_limits', 'goal_in_collision', 'ik_no_solution', 'no_cost_map',
                 'no_path', 'canceled')


@dataclass(frozen=True)
class PlannerOptions:
    """
    Options of :class:`Planner` (``config/planner.yaml``, section ``planner``).

    Parameters
    ----------
    method
        Default method: ``rrt`` (baseline), ``occ`` (eq. 6) or ``occ_sdf`` (eq. 7).
    num_waypoints
        W of STOMP and of the resampled RRT path (the paper: 30).
    straight_line_guess
        Use the straight joint-space line as an initial guess.
    rrt_guesses
        Number of RRTConnect paths used as further initial guesses (the paper: 2).
    map_weight
        Weight of eq. (8) in the STOMP state cost.
    state_cost_samples
        Where eq. (8) reads the cost map per sample sphere: ``volume`` (the largest cost
        over the sphere's volume, so the links' surface keeps out of the human region) or
        ``centres`` (at the centres on the link axes only); see
        :class:`hacoll_ros.core.planning.stomp.RobotMapCost`.
    state_cost_margin
        With ``volume``: metres added to each sphere's radius in eq. (8) (>= 0; the default,
        half a voxel of the bundled 2.5 cm grid, also covers the sweep between waypoints).
    obstacle_weight
        Weight of the static-obstacle clearance penalty (per point, per squared margin).
    clearance_margin
        Clearance beyond each sample sphere that the penalty asks for, metres.
    joint_limit_weight, joint_limit_margin
        Penalty on positions closer than the margin (rad) to the joint limits.
    velocity_weight, max_joint_step
        Penalty on joint steps between waypoints above ``max_joint_step`` rad.
    collision_margin
        Extra clearance of the hard collision check, metres (RRT and final check).
    check_resolution
        Joint-space resolution of the hard collision check along the trajectory, rad.
    ik_attempts
        IK calls (each with its own random restarts) to find a collision-free goal.
    hold_tolerance
        A goal within this many rad of the start on every joint is answered with a hold
        (``guess`` ``'already_there'``), not planned (>= 0; 0: only an identical goal).
    guesses
        :class:`hacoll_ros.core.planning.initial_guesses.GuessOptions`: the smooth detours of the
        straight line chosen where STOMP's objective is low (``count: 0`` turns them off).
    stomp, rrt, timing, ik
        Options of the parts (``rrt``: STOMP's RRT initial guesses).
    map_timing
        :class:`hacoll_ros.core.planning.map_timing.MapTimingOptions`: the human-aware timing from
        the map (off by default): a speed bound near the region H > 0 that TOPP-RA respects, for
        the plans of ``map_timing.methods`` given CostLayers (or a ``human_distance``).
    baseline
        Options of method ``rrt``, the paper's baseline: OMPL RRTConnect with a 0.25 rad step
        (OMPL's automatic step, a fifth of the joint box, ~6 rad for a UR, makes the first
        extension towards the goal the straight line or a far detour), simplified by the
        metric-space steps of OMPL's PathSimplifier (``'ompl_steps'``), resampled to W.

    """

    method: str = 'occ_sdf'
    num_waypoints: int = 30
    straight_line_guess: bool = True
    rrt_guesses: int = 2
    map_weight: float = 1.0
    state_cost_samples: str = 'volume'
    state_cost_margin: float = 0.0125
    obstacle_weight: float = 50.0
    clearance_margin: float = 0.02
    joint_limit_weight: float = 1000.0
    joint_limit_margin: float = 0.05
    velocity_weight: float = 100.0
    max_joint_step: float = 0.35
    collision_margin: float = 0.0
    check_resolution: float = 0.05
    ik_attempts: int = 3
    hold_tolerance: float = 1e-3
    guesses: GuessOptions = field(default_factory=GuessOptions)
    stomp: StompOptions = field(default_factory=lambda: StompOptions(abandon_iteration=3))
    rrt: RrtOptions = field(default_factory=RrtOptions)
    timing: TimingOptions = field(default_factory=TimingOptions)
    ik: IkOptions = field(default_factory=IkOptions)
    map_timing: MapTimingOptions = field(default_factory=MapTimingOptions)
    baseline: RrtOptions = field(default_factory=lambda: RrtOptions(
        planner='RRTConnect', simplifier='ompl_steps', simplify_time=1.0, range=0.25))

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f'method must be one of {METHODS}, got {self.method!r}')
        if int(self.num_waypoints) < 3:
            raise ConfigError('num_waypoints must be >= 3')
        object.__setattr__(self, 'num_waypoints', int(self.num_waypoints))
        from hacoll_ros.core.planning.stomp import STATE_COST_SAMPLES
        if self.state_cost_samples not in STATE_COST_SAMPLES:
            raise ConfigError(f'state_cost_samples must be one of {STATE_COST_SAMPLES}, got '
                              f'{self.state_cost_samples!r}')
        if int(self.rrt_guesses) < 0 or int(self.ik_attempts) < 1:
            raise ConfigError('rrt_guesses must be >= 0 and ik_attempts >= 1')
        for name in ('map_weight', 'obstacle_weight', 'joint_limit_weight', 'velocity_weight',
                     'joint_limit_margin', 'collision_margin', 'state_cost_margin',
                     'hold_tolerance'):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f'{name} must be >= 0, got {getattr(self, name)!r}')
        for name in ('clearance_margin', 'max_joint_step', 'check_resolution'):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f'{name} must be > 0, got {getattr(self, name)!r}')
        for name, cls in (('guesses', GuessOptions), ('stomp', StompOptions),
                          ('rrt', RrtOptions), ('timing', TimingOptions), ('ik', IkOptions),
                          ('map_timing', MapTimingOptions), ('baseline', RrtOptions)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f'{name} must be a {cls.__name__}')
        if not self.straight_line_guess and int(self.rrt_guesses) == 0 \
                and self.guesses.count == 0:
            raise ConfigError('at least one initial guess is needed')
        W = self.num_waypoints
        if self.stomp.num_waypoints != W:
            object.__setattr__(self, 'stomp', dataclasses.replace(self.stomp, num_waypoints=W))
        if self.rrt.num_waypoints != W:
            object.__setattr__(self, 'rrt', dataclasses.replace(self.rrt, num_waypoints=W))
        if self.baseline.num_waypoints != W:
            object.__setattr__(self, 'baseline',
                               dataclasses.replace(self.baseline, num_waypoints=W))

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any] | None) -> 'PlannerOptions':
        """
        Build from a mapping like ``config/planner.yaml``'s ``planner`` section.

        Nested sections ``guesses``, ``stomp``, ``rrt``, ``timing``, ``ik``, ``map_timing``,
        ``baseline`` map to the part
        options (``baseline``: keys over the defaults of :class:`PlannerOptions`); an unknown
        key raises ConfigError (typos must not pass silently).
        """
        cfg = dict(cfg or {})
        if 'planner' in cfg and isinstance(cfg['planner'], Mapping):
            cfg = dict(cfg['planner'])
        parts = {'guesses': GuessOptions, 'stomp': StompOptions, 'rrt': RrtOptions,
                 'timing': TimingOptions, 'ik': IkOptions, 'map_timing': MapTimingOptions,
                 'baseline': RrtOptions}
        kwargs: dict[str, Any] = {}
        own = {f.name for f in dataclasses.fields(cls)}
        for key, value in cfg.items():
            if key in parts:
                sub = parts[key]
                names = {f.name for f in dataclasses.fields(sub)}
                bad = set(value or {}) - names
                if bad:
                    raise ConfigError(f'unknown {key} option(s): {sorted(bad)}')
                vals = {k: (tuple(v) if isinstance(v, list) else v)
                        for k, v in (value or {}).items()}
                if key == 'baseline':
                    kwargs[key] = dataclasses.replace(cls().baseline, **vals)
                else:
                    kwargs[key] = sub(**vals)
            elif key in own:
                kwargs[key] = value
            else:
                raise ConfigError(f'unknown planner option {key!r}')
        try:
            return cls(**kwargs)
        except TypeError as exc:
            raise ConfigError(f'bad planner options: {exc}') from None

    @classmethod
    def load(cls, path) -> 'PlannerOptions':
        """Read a YAML file (``config/planner.yaml`` layout)."""
        return cls.from_dict(load_yaml_mapping(path, 'planner config'))


@dataclass(frozen=True)
class PlanResult:
    """Outcome of :meth:`Planner.plan` (see the module docstring for the fields)."""

    status: str
    reason: str = ''
    failure: str = ''
    method: str = ''
    trajectory: TimedTrajectory | None = None
    waypoints: np.ndarray | None = None
    start: np.ndarray | None = None
    goal: np.ndarray | None = None
    trajcost: float = float('nan')
    trajlen: float = float('nan')
    exec_time: float = float('nan')
    plan_time: float = float('nan')
    stomp_cost: float = float('nan')
    iterations: int = 0
    guess: str = ''
    candidates: Mapping[str, float] = field(default_factory=dict)
    fallback: bool = False
    straight_line: bool = False
    map_timing: bool = False
    unoptimized: bool = False
    by_arrival: bool = False

    @property
    def success(self) -> bool:
        """Return True when a trajectory was produced."""
        return self.status == STATUS_SUCCEEDED

    def summary(self) -> str:
        """``trajcost=... trajlen=... exec_time=... plan_time=...`` (the CLI's last line)."""
        return (f'trajcost={self.trajcost:.3f} trajlen={self.trajlen:.4f} '
                f'exec_time={self.exec_time:.3f} plan_time={self.plan_time:.4f}')


def least_duration(waypoints: np.ndarray, max_velocity, max_acceleration) -> float:
    """
    Return a lower bound, s, of any rest-to-rest timing of the joint path ``waypoints``.

    Per joint its total travel ``L`` (rad, the sum of its steps: a reversal stops it, so a
    back-and-forth takes no less than one move of the whole length) at ``max_velocity``
    (rad/s) and ``max_acceleration`` (rad/s^2): ``2 sqrt(L / a)`` below ``v^2 / a``, else
    ``L / v + v / a`` (the bang-bang and trapezoidal profiles); the largest over the joints.
    """
    wp = np.asarray(waypoints, dtype=float)
    travel = np.abs(np.diff(wp, axis=0)).sum(axis=0)
    v = np.broadcast_to(np.asarray(max_velocity, dtype=float), travel.shape)
    a = np.broadcast_to(np.asarray(max_acceleration, dtype=float), travel.shape)
    t = np.where(travel < v * v / a, 2.0 * np.sqrt(travel / a), travel / v + v / a)
    return float(t.max()) if t.size else 0.0


def _generator(rng: np.random.Generator | int | None) -> tuple[np.random.Generator, int]:
    """Return the Generator of a plan and its int seed (for OMPL) from a Generator or seed."""
    if isinstance(rng, np.random.Generator):
        return rng, int(rng.integers(0, 2 ** 31 - 1))
    seed = None if rng is None else int(rng)
    gen = np.random.default_rng(seed)
    if seed is None:
        seed = int(gen.integers(0, 2 ** 31 - 1))
    return gen, seed


def holds_no_person(cost_map) -> bool:
    """
    Return True when ``cost_map`` is CostLayers whose occupancy layer is uniform (H all zero).

    A plain CostMap cannot tell the person's cost from the obstacles' (False: unknown).
    """
    occ = getattr(cost_map, 'occ', None)
    if cost_map is None or isinstance(cost_map, CostMap) or occ is None:
        return False
    occ = np.asarray(occ)
    return occ.size == 0 or float(occ.max()) == float(occ.min())


def _objective(stomp: Stomp) -> Callable[[np.ndarray], np.ndarray]:
    """Return STOMP's objective (state + control cost) of trajectories (C, W, dof) -> (C,)."""
    def score(trajs: np.ndarray) -> np.ndarray:
        state, ctrl = stomp.total_cost(trajs)
        return state + ctrl
    return score


class Planner:
    """
    Plans one request at a time; caches per-grid data between requests.

    Parameters
    ----------
    robot
        The arm (base pose, limits, sample points).
    obstacles
        Static obstacles in the workspace frame.
    options
        :class:`PlannerOptions`.

    """

    def __init__(self, robot: RobotModel, obstacles: ObstacleSet,
                 options: PlannerOptions | None = None) -> None:
        self.robot = robot
        self.obstacles = obstacles
        self.options = options or PlannerOptions()
        self.checker = CollisionChecker(robot, obstacles, self.options.collision_margin)
        #: options.timing capped at the model's velocity and acceleration limits, per joint
        self.timing = self.options.timing.capped(robot.limits.velocity,
                                                 robot.limits.acceleration)
        self._dist_cache: dict = {}
        self._map_cache: dict = {}
        self._layer_maps: dict = {}

    def with_timing(self, timing: TimingOptions) -> 'Planner':
        """Return a planner sharing this one's caches whose plans are timed with ``timing``."""
        other = copy.copy(self)
        other.options = dataclasses.replace(self.options, timing=timing)
        other.timing = timing.capped(self.robot.limits.velocity, self.robot.limits.acceleration)
        return other

    @classmethod
    def from_scene(cls, scene, options: PlannerOptions | None = None,
                   robot: RobotModel | None = None) -> 'Planner':
        """Planner for a :class:`hacoll_ros.core.maps.scene.Scene` (its robot and obstacles)."""
        return cls(robot or RobotModel.from_scene(scene), scene.obstacles, options)

    # -- cost maps --------------------------------------------------------------------------
    def obstacle_distance(self, grid) -> np.ndarray:
        """Signed distance (m) to the static obstacles at the voxel centres of ``grid``."""
        key = hash(grid)
        if key not in self._dist_cache:
            if len(self.obstacles) == 0:
                dist = np.full(grid.shape, 10.0)
            else:
                dist = self.obstacles.distance(grid.centers())
            self._dist_cache = {key: dist}
        return self._dist_cache[key]

    def select_maps(self, cost_map, method: str, metric_map: CostMap | None = None
                    ) -> tuple[CostMap | None, CostMap | None]:
        """
        Return (planning map, metric map) for a method from CostLayers or a CostMap.

        CostLayers combined from a preset give their preset map by method
        (:meth:`CostLayers.preset_map`): eq. (6) for ``occ``, eq. (7) for ``occ_sdf``; CostLayers
        combined from a custom layer list (``mode`` ``custom``: a task's or the CLI's
        ``layers``) plan in their own combined ``cost`` whatever the STOMP method (it is the
        cost asked for). The metric map is the ``occ_sdf`` preset of the layers' arrays (eq. 7
        in their sdf units) unless ``metric_map`` is passed. A CostMap is used as given, and as
        the metric map unless ``metric_map`` is passed.
        """
        if cost_map is None:
            return None, metric_map
        if isinstance(cost_map, CostMap):
            return cost_map, metric_map if metric_map is not None else cost_map
        layers = cost_map  # duck-typed CostLayers: preset_map(name) -> CostMap
        cached = self._layer_maps.get(method)
        if cached is None or cached[0] is not layers:
            occ_sdf = layers.preset_map('occ_sdf')
            if getattr(layers, 'mode', None) == 'custom':
                plan_map = layers.cost_map()
            else:
                plan_map = layers.preset_map('occ') if method == 'occ' else occ_sdf
            self._layer_maps = {k: v for k, v in self._layer_maps.items() if v[0] is layers}
            cached = (layers, plan_map, occ_sdf)
            self._layer_maps[method] = cached
        _, plan_map, occ_sdf = cached
        return plan_map, metric_map if metric_map is not None else occ_sdf

    def prepare(self, cost_map, method: str | None = None) -> None:
        """
        Precompute what a plan in ``cost_map`` needs (obstacle distances on its grid, lookups).

        Optional: :meth:`plan` does it on first use; a node calls it when a new map arrives so
        that the first plan's ``plan_time`` does not include it.
        """
        plan_map, _ = self.select_maps(cost_map, method or self.options.method)
        if plan_map is not None:
            self._map_term(plan_map)

    def warm_up(self, seed: int = 0) -> float:
        """
        Run one small plan so that later plans pay no first-use cost; return its wall time, s.

        It runs every step of an ``occ_sdf`` plan (IK of a pose goal,
        guesses, STOMP, timing, the dense check, metrics) between nearby collision-free
        configurations (drawn from ``seed``) on a uniform 4 x 4 x 4 map, in a copy of this
        planner with four STOMP iterations and without RRT guesses: this planner's caches
        (obstacle distances, map terms) stay as they were and OMPL is not used.
        """
        t0 = time.perf_counter()
        gen = np.random.default_rng(seed)
        lo, hi = self.robot.limits.lower, self.robot.limits.upper
        lo, hi = np.maximum(lo, -np.pi), np.minimum(hi, np.pi)
        other = copy.copy(self)
        # a few STOMP iterations (the options may ask for a million), no RRT guesses
        stomp = dataclasses.replace(self.options.stomp, max_iterations=4, min_iterations=4)
        try:
            other.options = dataclasses.replace(self.options, rrt_guesses=0, stomp=stomp)
        except ConfigError:     # the RRT guesses are the only ones
            other.options = dataclasses.replace(self.options, stomp=stomp)
        grid = VoxelGrid(np.zeros(3), 0.05, (4, 4, 4), 'warm_up')
        cost_map = CostMap(grid, np.ones(grid.shape))
        for _ in range(200):
            q0 = gen.uniform(lo, hi)
            q1 = np.clip(q0 + gen.uniform(-0.3, 0.3, q0.shape), lo, hi)
            if other.checker.path_valid(np.stack([q0, q1]), self.options.check_resolution):
                # a pose goal: the IK too (the ~/plan service's goals are poses)
                other.plan(q0, goal_pose=self.robot.ee_pose(q1), method='occ_sdf',
                           cost_map=cost_map, rng=seed)
                break
        else:
            time_parameterize(np.stack([np.zeros(self.robot.dof),
                                        np.full(self.robot.dof, 0.1)]), self.timing)
        return time.perf_counter() - t0

    def _map_term(self, cost_map: CostMap) -> RobotMapCost:
        key = id(cost_map)
        cached = self._map_cache.get(key)
        if cached is not None and cached[0] is cost_map:
            return cached[1]
        o = self.options
        term = RobotMapCost(self.robot, cost_map, weight=o.map_weight,
                            obstacle_distance=self.obstacle_distance(cost_map.grid),
                            obstacle_weight=o.obstacle_weight, margin=o.clearance_margin,
                            samples=o.state_cost_samples,
                            volume_margin=o.state_cost_margin)
        self._map_cache = {key: (cost_map, term)}
        return term

    def state_cost(self, cost_map: CostMap, points_terms: Sequence[Callable] = ()
                   ) -> Callable[[np.ndarray], np.ndarray]:
        """
        Build the STOMP state cost of this planner in ``cost_map``: (K, T, dof) -> (K, T).

        ``points_terms``: further costs read from the robot's sample points (3, n, P) -> (n,)
        (a live constraint's ``points_cost``), computed from the map term's kinematics.
        """
        o = self.options
        map_term = self._map_term(cost_map)
        terms = [map_term.with_points_terms(points_terms) if points_terms else map_term]
        if o.joint_limit_weight > 0:
            terms.append(JointLimitCost(self.robot.limits.lower, self.robot.limits.upper,
                                        o.joint_limit_weight, o.joint_limit_margin))
        if o.velocity_weight > 0:
            terms.append(VelocityCost(o.max_joint_step, o.velocity_weight))
        return sum_costs(terms)

    # -- validation -------------------------------------------------------------------------
    def _check_config(self, q, what: str) -> tuple[np.ndarray | None, str, str]:
        try:
            arr = np.asarray(q, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return None, 'invalid_input', f'{what} is not a list of numbers'
        dof = self.robot.dof
        if arr.shape != (dof,):
            return None, 'invalid_input', f'{what} needs {dof} joint values (one per joint of ' \
                f'{self.robot.name}), got {arr.size}'
        if not np.all(np.isfinite(arr)):
            return None, 'invalid_input', f'{what} contains NaN or inf'
        if not self.robot.within_limits(arr):
            return None, f'{what}_out_of_limits', f'{what} {np.round(arr, 4).tolist()} is ' \
                'outside the joint limits'
        if self.checker.colliding(arr[None])[0]:
            return None, f'{what}_in_collision', f'{what} {np.round(arr, 4).tolist()} is in ' \
                'collision with a static obstacle'
        return arr, '', ''

    def _goal_from_pose(self, goal_pose, start: np.ndarray,
                        rng: np.random.Generator) -> tuple[np.ndarray | None, str, str]:
        try:
            T = np.asarray(goal_pose, dtype=float)
            if T.shape == (7,) or T.size == 7:
                T = pose_from_xyz_quat(T.reshape(7))
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ConfigError('goal pose must be x y z qx qy qz qw or a 4x4 transform')
        except (ConfigError, TypeError, ValueError) as exc:
            return None, 'invalid_input', f'goal pose: {exc}'
        ik = self.options.ik
        if ik.closed_form and self.robot.closed_form_ik is not None:
            sols = self.robot.ik_solutions(T, start, ik)      # nearest the start first
            if len(sols):
                free = ~self.checker.colliding(sols)
                if free.any():
                    return sols[int(np.argmax(free))], '', ''
                return None, 'goal_in_collision', f'every IK solution of the goal pose (all ' \
                    f'{len(sols)} closed-form branches within the joint limits) is in ' \
                    'collision with a static obstacle'
            # no branch within the tolerances: the iterative IK's best error says how far
        last = None
        for attempt in range(self.options.ik_attempts):
            res = self.robot.ik(T, seeds=start, rng=rng, options=self.options.ik,
                                reference=start)
            if not res.success:
                last = res
                continue
            if self.checker.colliding(res.q[None])[0]:
                last = res
                LOG.debug('IK solution %s collides, retrying', res.q)
                continue
            return res.q, '', ''
        if last is not None and last.success:
            return None, 'goal_in_collision', 'every IK solution found for the goal pose is ' \
                'in collision with a static obstacle'
        err = '' if last is None else f' (best error {last.position_error:.4f} m, ' \
            f'{last.orientation_error:.4f} rad)'
        return None, 'ik_no_solution', f'IK found no joint solution for the goal pose{err}'

    # -- planning ---------------------------------------------------------------------------
    def plan(self, start, goal=None, *, goal_pose=None, method: str | None = None,
             cost_map=None, metric_map: CostMap | None = None,
             rng: np.random.Generator | int | None = None,
             cancel: Callable[[], bool] | threading.Event | None = None,
             progress: Callable[[int, float], None] | None = None,
             constraint: Any = None,
             human_distance: HumanDistance | None = None,
             empty_map: bool | None = None) -> PlanResult:
        """
        Plan from ``start`` to ``goal`` (joints) or ``goal_pose``; see the module docstring.

        ``constraint`` (optional, e.g. :class:`hacoll_ros.core.execution.monitor.LiveConstraint`,
        the live bodies): ``endpoint_problem(start, goal)`` must be None (else its failure,
        ``start_in_live_body`` or ``goal_in_live_body``), ``cost(rollouts)`` is added to the STOMP
        state cost and ``trajectory_ok(timed)`` must hold for the result. ``human_distance``
        (optional): the distance field of the person's usual region for ``options.map_timing``;
        default the ``sdf`` of ``cost_map`` when it is CostLayers (:meth:`speed_bound`).
        ``empty_map``: True when the map is known to hold no person (the node knows it from the
        message's history), None to judge it from CostLayers (:func:`holds_no_person`).
        """
        t0 = time.perf_counter()
        method = method or self.options.method

        def failed(code: str, reason: str, status: str = STATUS_FAILED, **kw) -> PlanResult:
            LOG.info('planning %s: %s', status, reason)
            return PlanResult(status=status, reason=reason, failure=code, method=method,
                              plan_time=time.perf_counter() - t0, **kw)

        if method not in METHODS:
            return failed('invalid_input', f'method must be one of {METHODS}, got {method!r}')
        gen, seed = _generator(rng)
        q0, code, reason = self._check_config(start, 'start')
        if q0 is None:
            return failed(code, reason)
        if (goal is None) == (goal_pose is None):
            return failed('invalid_input', 'give exactly one of goal (joints) and goal_pose')
        if goal is not None:
            q1, code, reason = self._check_config(goal, 'goal')
        else:
            q1, code, reason = self._goal_from_pose(goal_pose, q0, gen)
        if q1 is None:
            return failed(code, reason, start=q0)
        # -- live constraint hook (hacoll_ros.core.execution.monitor.LiveConstraint) --
        if constraint is not None:
            problem = constraint.endpoint_problem(q0, q1)
            if problem is not None:
                return failed(*problem, start=q0, goal=q1)
        plan_map, score_map = self.select_maps(cost_map, method, metric_map)
        if method != 'rrt' and plan_map is None:
            return failed('no_cost_map', f'method {method} needs a cost map and none was given',
                          start=q0, goal=q1)
        if is_cancelled(cancel):
            return failed('canceled', 'canceled', STATUS_CANCELED, start=q0, goal=q1)
        o = self.options
        bound = self.speed_bound(method, cost_map, human_distance)
        if float(np.max(np.abs(q1 - q0))) <= o.hold_tolerance:
            # already there: a hold at the start, not a loop out and back
            rest = np.zeros((2, self.robot.dof))
            hold = TimedTrajectory(np.array([0.0, self.timing.min_segment]),
                                   np.stack([q0, q0]), rest, rest,
                                   tuple(self.robot.joint_names))
            return self._finish(t0, method, np.repeat(q0[None], o.num_waypoints, axis=0),
                                hold, q0, q1, score_map, guess='already_there')
        if method == 'rrt':
            rrt = plan_rrt(self.robot, self.obstacles, q0, q1, o.baseline, seed=seed,
                           cancel=cancel, checker=self.checker, rng=gen)
            if not rrt.success:
                code = 'canceled' if rrt.status == 'canceled' else 'no_path'
                return failed(code, rrt.reason, rrt.status if rrt.status == 'canceled'
                              else STATUS_FAILED, start=q0, goal=q1)
            timed = self._timed(rrt.waypoints, constraint, bound)
            if timed is None:
                return failed('no_path', 'the timed RRT path cuts into an obstacle even when '
                              'densified' + (' (or comes within the protective distance of a '
                                             'live body, or loses margin retreating from one)'
                                             if constraint is not None else ''),
                              start=q0, goal=q1)
            return self._finish(t0, method, rrt.waypoints, timed, q0, q1, score_map,
                                guess='rrt', map_timing=bound is not None)
        if constraint is None and (holds_no_person(cost_map) if empty_map is None
                                   else empty_map):
            # nothing of a person to avoid: the straight line when it is collision-free
            line = straight_line(q0, q1, o.num_waypoints)
            timed = self._timed(line, None, bound)
            if timed is not None:
                return self._finish(t0, method, line, timed, q0, q1, score_map,
                                    guess='straight_line', map_timing=bound is not None)
        if constraint is not None and hasattr(constraint, 'points_cost'):
            state_cost = self.state_cost(plan_map, [constraint.points_cost])
        else:
            state_cost = self.state_cost(plan_map)
            if constraint is not None:
                state_cost = sum_costs([state_cost, constraint.cost])
        stomp = Stomp(state_cost, o.stomp)
        # one draw fixes every STOMP noise stream and the detour sampling: a guess's noise
        # depends only on the seed and its place in the list (the straight line first), not
        # on how many other guesses there are
        stomp_seed = int(gen.integers(0, 2 ** 63 - 1))
        guesses, failure = self._initial_guesses(q0, q1, stomp, stomp_seed, seed, gen, cancel)
        if failure is not None:
            return failed(*failure, start=q0, goal=q1)
        guesses.update(self._retreat_guesses(q0, q1, constraint, stomp))
        names = list(guesses)
        streams = [np.random.default_rng([stomp_seed, 2, i]) for i in range(len(names))]
        results = stomp.optimize_batch(np.stack([guesses[n] for n in names]), streams,
                                       cancel, progress)
        if any(r.status == 'canceled' for r in results):
            return failed('canceled', 'canceled', STATUS_CANCELED, start=q0, goal=q1)
        candidates = {n: r.cost for n, r in zip(names, results)}
        order = sorted(range(len(names)), key=lambda i: results[i].cost)
        rank = getattr(constraint, 'execution_time', None)
        # (index, optimized) -> the timed check of that STOMP result / initial guess: each
        # candidate is timed (TOPP-RA, dense checks) at most once across the three loops
        timed_cache: dict[tuple[int, bool], TimedTrajectory | None] = {}
        if callable(rank):
            chosen = self._soonest(names, guesses, results, order, constraint, bound, rank,
                                   timed_cache)
            if chosen is not None:
                name, traj, timed, optimized = chosen
                i = names.index(name)
                return self._finish(t0, method, traj, timed, q0, q1, score_map, guess=name,
                                    stomp_cost=results[i].cost if optimized else float('nan'),
                                    iterations=results[i].iterations if optimized else 0,
                                    candidates=candidates, map_timing=bound is not None,
                                    unoptimized=not optimized, by_arrival=True)
        for i in order:
            traj = results[i].trajectory
            # checks the executed splines densely
            timed = (timed_cache[i, True] if (i, True) in timed_cache
                     else self._timed(traj, constraint, bound))
            if timed is not None:
                return self._finish(t0, method, traj, timed, q0, q1, score_map,
                                    guess=names[i], stomp_cost=results[i].cost,
                                    iterations=results[i].iterations, candidates=candidates,
                                    map_timing=bound is not None)
            LOG.info('STOMP result from %s collides with a static obstacle', names[i])
        # every optimized trajectory collides: keep the cheapest collision-free initial guess
        # (the straight line, a detour or an RRT path), in the order of their initial cost
        for i in sorted(range(len(names)), key=lambda i: results[i].initial_cost):
            name = names[i]
            timed = (timed_cache[i, False] if (i, False) in timed_cache
                     else self._timed(guesses[name], constraint, bound))
            if timed is None:
                continue
            LOG.warning('every STOMP result collides; returning the initial guess %s', name)
            return self._finish(t0, method, guesses[name], timed, q0, q1, score_map,
                                guess=name, candidates=candidates, fallback=True,
                                map_timing=bound is not None)
        live = (' or comes within the protective distance of a live body (or, retreating '
                'from one, loses margin)' if constraint is not None else '')
        return failed('no_path', 'no collision-free trajectory: every STOMP result and every '
                      f'initial guess ({", ".join(names)}) collides{live}', start=q0, goal=q1,
                      candidates=candidates)

    def _soonest(self, names: list[str], guesses: Mapping[str, np.ndarray], results,
                 order: list[int], constraint: Any, bound, rank: Callable,
                 timed_cache: dict) -> tuple | None:
        """
        Return (name, waypoints, timed, optimized) of the candidate that arrives first, or None.

        The candidates are every STOMP result (in cost order) and every initial guess
        unoptimized (smooth by construction: beside a body the live cost may pull STOMP into a
        long way round); each must pass the timed checks (:meth:`_timed`, with the constraint)
        and is ranked by ``rank(timed)`` (s, the constraint's ``execution_time``). The first
        in that order within :data:`ARRIVAL_TOLERANCE` s of the soonest wins (the cheaper STOMP
        result on a tie). They are timed in the order of :func:`least_duration` (a lower
        bound of any timing of the path), at most :data:`ARRIVAL_CANDIDATES` of them, and
        none whose bound is later than the soonest so far. ``timed_cache`` collects every
        timed candidate by (index, optimized) (the cost order's loops reuse them). None when
        no candidate has a finite rank (the caller keeps the cost order).
        """
        pool = [(names[i], results[i].trajectory, i, True) for i in order]
        pool += [(names[i], guesses[names[i]], i, False)
                 for i in sorted(range(len(names)), key=lambda i: results[i].initial_cost)]
        vmax, amax = self.timing.limits(self.robot.dof)
        lower = [least_duration(w, vmax, amax) for _, w, _, _ in pool]
        ranked: dict[int, float] = {}
        soonest = float('inf')
        for k in np.argsort(lower, kind='stable')[:ARRIVAL_CANDIDATES]:
            if lower[k] > soonest + ARRIVAL_TOLERANCE:
                break
            name, waypoints, i, optimized = pool[k]
            timed = self._timed(waypoints, constraint, bound)
            timed_cache[i, optimized] = timed
            if timed is None:
                continue
            arrival = float(rank(timed))
            if np.isfinite(arrival):
                ranked[int(k)] = arrival
                soonest = min(soonest, arrival)
        if not ranked:
            return None
        k = min(k for k, a in ranked.items() if a <= soonest + ARRIVAL_TOLERANCE)
        name, waypoints, i, optimized = pool[k]
        LOG.info('plan beside the live bodies: %s%s arrives in %.2f s (of %s)', name,
                 '' if optimized else ' (unoptimized)', ranked[k],
                 ', '.join(f'{pool[j][0]}{"" if pool[j][3] else "*"} {a:.2f}'
                           for j, a in ranked.items()))
        return name, waypoints, timed_cache[i, optimized], optimized

    def initial_guesses(self, start, goal, cost_map, method: str | None = None,
                        rng: np.random.Generator | int | None = None
                        ) -> dict[str, np.ndarray]:
        """
        Return the named initial guesses (W, dof), rad, that :meth:`plan` starts STOMP from.

        For joint ``start``/``goal`` and an int seed ``rng`` these are exactly the guesses of
        ``plan(start, goal, method=method, cost_map=cost_map, rng=rng)`` (with a Generator:
        of a plan given a Generator in the same state). Raises ConfigError on a bad request.
        """
        method = method or self.options.method
        if method == 'rrt':
            raise ConfigError('method rrt has no STOMP initial guesses')
        gen, seed = _generator(rng)
        q0, _, reason = self._check_config(start, 'start')
        q1, _, reason1 = self._check_config(goal, 'goal') if q0 is not None else (None, '', '')
        plan_map, _ = self.select_maps(cost_map, method)
        if q0 is None or q1 is None or plan_map is None:
            raise ConfigError(reason or reason1 or f'method {method} needs a cost map')
        stomp = Stomp(self.state_cost(plan_map), self.options.stomp)
        guesses, failure = self._initial_guesses(q0, q1, stomp, int(gen.integers(0, 2 ** 63 - 1)),
                                                 seed, gen, None)
        if failure is not None:
            raise ConfigError(failure[1])
        return guesses

    def _initial_guesses(self, q0: np.ndarray, q1: np.ndarray, stomp: Stomp,
                         stomp_seed: int, seed: int, gen: np.random.Generator,
                         cancel) -> tuple[dict[str, np.ndarray], tuple | None]:
        """
        Return the named initial guesses (W, dof) and None, or {} and (code, reason, status).

        Order: ``straight_line``, ``detour_1``.. (:func:`detour_guesses`, scored by STOMP's
        objective), ``route_over``, ``route_left``, ``route_right`` (:func:`route_guesses`:
        the end effector over, left and right of the line's costliest stretch), ``rrt_1``..
        (RRTConnect on the static obstacles; skipped when the straight line is free and the
        ``shortcut`` simplifier would return it).
        """
        o = self.options
        line = straight_line(q0, q1, o.num_waypoints)
        guesses: dict[str, np.ndarray] = {}
        if o.straight_line_guess:
            guesses['straight_line'] = line
        lower, upper = self._guess_limits()
        if o.guesses.count:
            detours, _ = detour_guesses(line, _objective(stomp),
                                        np.random.default_rng([stomp_seed, 1]), o.guesses,
                                        lower, upper)
            for i, d in enumerate(detours):
                guesses[f'detour_{i + 1}'] = d
        for name, d in self._routes(line, stomp, lower, upper).items():
            guesses[f'route_{name}'] = d
        rrt_count = o.rrt_guesses
        if rrt_count and o.rrt.simplifier == 'shortcut' and self.checker.path_valid(
                line[[0, -1]], o.rrt.resolution):
            # the shortcut simplifier first tries the direct motion: every RRT path would
            # collapse to the straight line, so the RRT runs are skipped
            LOG.debug('straight line is collision-free: RRT guesses equal it')
            if not o.straight_line_guess:
                guesses['rrt_1'] = line
            rrt_count = 0
        for i in range(rrt_count):
            seed_ompl(seed + 7919 * i)     # each RRT guess its own (reproducible) sequence
            rrt = plan_rrt(self.robot, self.obstacles, q0, q1, o.rrt, cancel=cancel,
                           checker=self.checker, rng=gen)
            if rrt.status == 'canceled':
                return {}, ('canceled', 'canceled', STATUS_CANCELED)
            if not rrt.success:
                LOG.warning('RRT initial guess %d failed: %s', i + 1, rrt.reason)
                continue
            # identical guesses (an RRT path simplified to the straight line) run once
            if any(np.max(np.abs(rrt.waypoints - g)) < 1e-6 for g in guesses.values()):
                LOG.debug('RRT initial guess %d equals an earlier guess', i + 1)
                continue
            guesses[f'rrt_{i + 1}'] = rrt.waypoints
        if not guesses:
            return {}, ('no_path', 'no initial guess: the straight line is off, no detour was '
                        'found and every RRT initial guess failed', STATUS_FAILED)
        return guesses, None

    def _retreat_guesses(self, q0: np.ndarray, q1: np.ndarray, constraint: Any,
                         stomp: Stomp) -> dict[str, np.ndarray]:
        """
        Guesses that first leave a live body's protective distance the start is inside.

        With a constraint that has ``retreat_path`` (:class:`~hacoll_ros.core.execution.
        monitor.LiveConstraint`) and a start it lets retreat: its way out (resampled to the
        share of the waypoints its length is of the whole), then the straight line
        (``retreat_line``) and the routes (``retreat_over``, ...) from where it is out, each W
        waypoints. Empty otherwise. (Measured: a person standing still 0.3 m beside the
        start, 0.24 m from the arm, kept every plan from leaving: each guess heading for the
        goal lost margin at once.)
        """
        retreat = getattr(constraint, 'retreat_path', None)
        o = self.options
        if not callable(retreat) or o.num_waypoints < 7:    # 3 + 3 waypoints and a join
            return {}
        lower, upper = self._guess_limits()
        way = retreat(q0, lower, upper)
        if way is None:
            return {}
        W = o.num_waypoints
        out_len = float(np.linalg.norm(np.diff(way, axis=0), axis=1).sum())
        rest_len = float(np.linalg.norm(q1 - way[-1]))
        k = int(np.clip(round((W - 1) * out_len / max(out_len + rest_len, 1e-9)) + 1, 3, W - 3))
        prefix = resample_path(way, k)[:-1]
        rest = straight_line(way[-1], q1, W - k + 1)
        out = {'retreat_line': np.vstack([prefix, rest])}
        for name, d in self._routes(rest, stomp, lower, upper).items():
            out[f'retreat_{name}'] = np.vstack([prefix, d])
        LOG.debug('retreat guesses: out in %.3f rad (%d of %d waypoints)', out_len, k, W)
        return out

    def _guess_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the joint limits (rad) guesses are clipped into: ``joint_limit_margin`` in."""
        margin = self.options.joint_limit_margin
        return self.robot.limits.lower + margin, self.robot.limits.upper - margin

    def _routes(self, line: np.ndarray, stomp: Stomp, lower: np.ndarray,
                upper: np.ndarray) -> dict[str, np.ndarray]:
        """Return :func:`route_guesses` of ``line`` past its costliest waypoint ({} if none)."""
        if not self.options.guesses.routes:
            return {}
        per_wp = stomp.state_cost(line[None])[0]
        return route_guesses(line, self.robot, _objective(stomp), self.options.guesses,
                             lower, upper, per_wp)

    def trajectory_valid(self, traj: TimedTrajectory) -> bool:
        """
        Check the executed motion: the timed splines sampled densely (<= check_resolution).

        The controller interpolates between the points (quintic = the cubic pieces here), so
        this checks what the robot will do, not only the polyline through the waypoints.
        """
        vmax = float(np.max(self.timing.limits(traj.dof)[0]))
        n = max(2 * len(traj.times), int(np.ceil(traj.duration * vmax
                                                 / self.options.check_resolution)) + 1)
        q = traj.sample(np.linspace(0.0, traj.duration, n))[0]
        return bool(np.all(self.checker.valid(q)))

    def speed_bound(self, method: str, cost_map=None,
                    human_distance: HumanDistance | None = None) -> MapSpeedBound | None:
        """
        Return the map's speed bound of a plan of ``method``, or None (timing unbounded).

        None when ``options.map_timing`` is off or not for this method, or when the region is
        empty. The distance field is ``human_distance`` or the ``sdf`` of CostLayers given as
        ``cost_map``; with neither (a plain CostMap carries no H) a warning is logged and the
        plan is timed without the bound (``PlanResult.map_timing`` False).
        """
        o = self.options.map_timing
        if not o.applies_to(method):
            return None
        if human_distance is None:
            if cost_map is None or isinstance(cost_map, CostMap) or \
                    getattr(cost_map, 'sdf', None) is None:
                LOG.warning('map_timing is on but the plan has no distance field of the '
                            'region H > 0 (CostLayers or human_distance): timed without the '
                            'map speed bound')
                return None
            human_distance = HumanDistance.from_layers(cost_map)
        if not human_distance.occupied:
            return None
        vmax, amax = self.timing.limits(self.robot.dof)
        return MapSpeedBound(self.robot, human_distance, o, vmax, amax)

    def time_path(self, waypoints: np.ndarray, method: str | None = None, cost_map=None,
                  human_distance: HumanDistance | None = None) -> TimedTrajectory | None:
        """
        Time a path (W, dof) as :meth:`plan` times its result for ``method`` in ``cost_map``.

        The same densification and checks (None when it collides even densified); with
        ``options.map_timing`` on for the method, the map's speed bound (the evaluation retimes
        each plan's waypoints with and without it).
        """
        method = method or self.options.method
        return self._timed(waypoints, None, self.speed_bound(method, cost_map, human_distance))

    def _timed(self, waypoints: np.ndarray, constraint: Any = None,
               bound: MapSpeedBound | None = None) -> TimedTrajectory | None:
        """
        Time the waypoints; densify them (vertex-preserving) if the spline cuts a corner.

        With a ``constraint``, a timed motion it refuses (``trajectory_ok``) is None; with a
        ``bound`` the timing keeps the map's speed bound.
        """
        wp = np.asarray(waypoints, dtype=float)
        for factor in (1, 3, 9):
            pts = wp if factor == 1 else resample_path(wp, factor * (len(wp) - 1) + 1)
            traj = time_parameterize(pts, self.timing, self.robot.joint_names, bound)
            if self.trajectory_valid(traj):
                if factor > 1:
                    LOG.info('timed trajectory densified x%d to stay collision-free', factor)
                if constraint is not None and not constraint.trajectory_ok(traj):
                    return None
                return traj
        return None

    def _finish(self, t0: float, method: str, waypoints: np.ndarray, traj: TimedTrajectory,
                q0: np.ndarray, q1: np.ndarray, score_map: CostMap | None, guess: str,
                stomp_cost: float = float('nan'), iterations: int = 0,
                candidates: Mapping[str, float] | None = None,
                fallback: bool = False, map_timing: bool = False, unoptimized: bool = False,
                by_arrival: bool = False) -> PlanResult:
        plan_time = time.perf_counter() - t0
        cost = metric_trajcost(traj, self.robot, score_map) if score_map is not None \
            else float('nan')
        straight = straight_line_deviation(waypoints, q0, q1) <= STRAIGHT_LINE_TOLERANCE
        return PlanResult(status=STATUS_SUCCEEDED, method=method, trajectory=traj,
                          waypoints=np.array(waypoints, dtype=float), start=q0, goal=q1,
                          trajcost=cost, trajlen=metric_trajlen(traj, self.robot),
                          exec_time=traj.duration, plan_time=plan_time, stomp_cost=stomp_cost,
                          iterations=iterations, guess=guess,
                          candidates=dict(candidates or {}), fallback=fallback,
                          straight_line=straight, map_timing=map_timing,
                          unoptimized=unoptimized, by_arrival=by_arrival)
