"""
The paper's experiment end to end (shared/paper, Sec. III; issue 5): ``hacoll evaluate``.

For each bundled threading task (``short``, ``long``):

1. **Map.** The occupancy map H (eq. 1) is accumulated from the training trials with the same
   bag -> skeleton -> body model logic as ``hacoll build-map``
   (:func:`hacoll_ros.io.map_builder.accumulate`); the last ``holdout`` trials of the task
   are held out. Cost layers (eqs. 2-7) are built from H and the scene's static obstacles.
2. **Plan.** The configured robot task (``a_to_b`` of ``config/scene.yaml``) is planned with the
   three methods of the paper - ``rrt`` (OMPL RRTConnect baseline, static obstacles only),
   ``occ`` (STOMP in eq. 6) and ``occ_sdf`` (STOMP in eq. 7) - ``trials`` times each. Trial k
   of every method uses the same seed, ``numpy.random.default_rng([seed, task, k])`` (common
   random numbers; the methods differ only by their cost). The planner options are the same for
   every method.
3. **Metrics** of each trajectory (:mod:`hacoll_ros.core.planning.metrics`): trajcost (eq. 9) in
the
   ``occ_sdf`` map over 30 waypoints evenly spaced in time, trajlen (eq. 10), execution time,
   penetration share (robot sample points in voxels with H > 0 over those waypoints), and the
   robot-volume intrusion (:func:`hacoll_ros.core.planning.metrics.volume_intrusion`): over the
   executed motion sampled every ``intrusion_time_step`` s (or finer), the largest depth (m) by
   which a sample sphere with its radius enters the voxels with H >= ``intrusion_min_count`` and
   the share of time samples with some intrusion.
4. **Simulated task success.** Every held-out human trial is replayed in time
   (:mod:`hacoll_ros.evaluation.human_replay`) against every executed trajectory, with the
   robot starting at several offsets into the human trial: the fixed ``start_fractions`` of the
   trial's duration plus ``random_starts`` offsets drawn uniformly from ``random_start_range``
   (fractions of the duration) with ``default_rng([seed, task, 1000 + trial number])``; the same
   offsets for every method and planner trial. An attempt fails (the robot blocks the human) when
   the robot's sample spheres and the human's body capsules come closer than ``clearance``
   during the motion (from the robot's start to its arrival at B). The human is replayed open
   loop: unlike the paper's subjects, they do not adapt to the robot. The success rate of a
   method is the mean over held-out trials of each trial's unblocked share (its std is over
   held-out trials, as the paper's is over subjects).

The success rate is a geometric proxy, not a measured task outcome: an attempt counts as
blocked when a robot sample sphere comes within the clearance of a held-out body, and the human
does not react to the robot. Every attempt stores its minimum distance, so the success at the
other clearances of ``clearance_sweep`` follows from the same replay (no second pass).

5. **More robot tasks** (``extra_robot_tasks``, the bundled ``a_to_c``): planned with the same
   methods on the same maps and replayed against the same held-out trials; reported in their
   own section (not in Table I or the orderings). For every robot task the straight joint line
   start -> goal is measured in each map (:func:`straight_line_facts`: penetration, volume
   intrusion, clearance to the human region, distance to the work centre), and every run its
   end effector's largest distance from the line's path.
6. **Eq. (3) unit ablation** (``units_ablation``): ``occ_sdf`` planned once more with the sdf in
   voxels inside eq. (3) (the ``units: voxels`` option of the ``penetration`` layer), same
   seeds, metrics in the same metres occ_sdf map, replayed like the others.

7. **Closed loop** (``closed_loop``, issues 11 §4 and 15;
   :mod:`hacoll_ros.evaluation.closed_loop`):
   the held-out trials of each closed-loop task at several robot start offsets and the reach
   scenario ``bags/reach`` replayed as skeleton frames while the arm executes each method's plan
   for that task in the mock controller's core, in each monitoring mode (none, stop-only,
   speed-scaled SSM, SSM with the map-aware timing): completion time against the undisturbed
   duration, separation, stops, time at reduced speed, S_p violations, success.
   :func:`run_closed_loop_only` runs this part alone (``hacoll evaluate --closed-loop-only``).

Results are dataclasses (:class:`EvaluationResult`); the core never prints, progress goes
through a callback.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import logging
import math
from pathlib import Path
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from hacoll_ros.core.config import load_yaml_mapping
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.evaluation.closed_loop import ClosedLoopOptions
from hacoll_ros.evaluation.human_replay import ReplayOptions

_LOG = logging.getLogger(__name__)

#: The paper's methods, in table order.
METHODS = ('rrt', 'occ', 'occ_sdf')
#: Row labels of the paper's Table I.
METHOD_LABELS = {'rrt': 'Baseline (RRT)', 'occ': 'STOMP Occ', 'occ_sdf': 'STOMP Occ and SDF'}
#: Bundled threading tasks.
TASKS = ('short', 'long')
#: Variant label of the eq. (3) unit ablation (occ_sdf with the sdf in metres, the paper's
#: literal reading and the default before issue 16).
VOXEL_VARIANT = 'sdf in metres'
#: The sdf units of the ablation's occ_sdf map.
ABLATION_UNITS = 'm'


def default_evaluation_config() -> Path:
    """Path of the bundled ``config/evaluation.yaml``."""
    from hacoll_ros.core.maps.scene import default_config_dir
    return default_config_dir() / 'evaluation.yaml'


def _tuple(value: Any, cast=float) -> tuple:
    if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
        value = [value]
    try:
        return tuple(cast(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f'expected a list of {cast.__name__} values, got {value!r}') from None


@dataclass(frozen=True)
class EvaluationOptions:
    """
    Settings of :func:`run_evaluation` (``config/evaluation.yaml``, section ``evaluation``).

    Parameters
    ----------
    tasks
        Threading tasks to evaluate (bag sub-directories: ``short``, ``long``).
    trials
        Planner runs per method (different seeds; the paper: 15).
    holdout
        Human trials per task held out of the map for the replay (the last ones by number).
    seed
        Base seed of the planner runs and the random start offsets.
    robot_task
        Robot task of the scene (start and goal joints), default ``a_to_b``.
    methods : tuple of str
        Subset of :data:`METHODS`, in table order.
    profile
        Skeleton joint profile of the bags.
    map_mode
        Occupancy update: ``points`` (eq. 1) or ``voxels_once``.
    occupied_min_count
        H >= this count is the human-occupied region of the sdf (eq. 3).
    metric_waypoints
        Waypoints evenly spaced in time for trajcost, trajlen and penetration (the paper: 30).
    intrusion_min_count
        H at which a voxel counts for the robot-volume intrusion (1: every voxel with H > 0).
    intrusion_time_step
        Largest sampling step (s) of the executed motion for the robot-volume intrusion.
    start_fractions
        Robot start offsets into each held-out human trial, fractions of its duration in [0, 1).
    random_starts
        Further seeded offsets per held-out trial, uniform in ``random_start_range``.
    random_start_range
        (low, high) fractions of the trial duration, 0 <= low <= high < 1.
    replay
        Clearance (m) and sampling of the replay.
    clearance_sweep
        Clearances (m) at which the success is also reported, from the stored per-attempt
        minimum distances (the configured ``replay.clearance`` is always among them).
    extra_robot_tasks
        Further robot tasks of the scene, planned and replayed on the same maps (reported apart
        from Table I and the orderings); ``()`` = none.
    units_ablation
        Also plan ``occ_sdf`` with the sdf of eq. (3) in voxels instead of metres.
    planner
        Planner options, the same for every method (a mapping of ``config/planner.yaml``'s
        layout); empty = ``planner_config`` or the planner's defaults.
    planner_config
        Planner YAML used when ``planner`` is empty; ``None`` = ``config/planner.yaml`` if it
        exists.
    scene
        Scene YAML; ``None`` = ``config/scene.yaml``.
    bags_root
        Directory of the demonstration bags; ``None`` = the bundled ``bags/``.
    body_model
        Body model YAML; ``None`` = ``config/body_model.yaml``.
    closed_loop
        The closed-loop experiment (:class:`ClosedLoopOptions`, ``closed_loop:`` section; off
        unless ``enabled``).
    map_timing_comparison
        Also time each successful plan's waypoints with the human-aware timing from the map
        (the planner options' ``map_timing`` values, switched on for every method;
        :mod:`hacoll_ros.core.planning.map_timing`): ``PlanRun.exec_time_map`` and the report's
        section on its cost in execution time. The plans themselves and every other metric
        keep the planner options as given.

    """

    tasks: tuple[str, ...] = TASKS
    trials: int = 15
    holdout: int = 5
    seed: int = 20190520
    robot_task: str = 'a_to_b'
    methods: tuple[str, ...] = METHODS
    profile: str = 'azure_kinect'
    map_mode: str = 'points'
    occupied_min_count: int = 1
    metric_waypoints: int = 30
    intrusion_min_count: int = 1
    intrusion_time_step: float = 0.01
    start_fractions: tuple[float, ...] = (0.2, 0.35, 0.5)
    random_starts: int = 2
    random_start_range: tuple[float, float] = (0.1, 0.6)
    replay: ReplayOptions = field(default_factory=ReplayOptions)
    clearance_sweep: tuple[float, ...] = (0.0, 0.02, 0.05, 0.10)
    extra_robot_tasks: tuple[str, ...] = ()
    units_ablation: bool = False
    planner: Mapping[str, Any] = field(default_factory=dict)
    planner_config: str | None = None
    scene: str | None = None
    bags_root: str | None = None
    body_model: str | None = None
    closed_loop: ClosedLoopOptions = field(
        default_factory=lambda: ClosedLoopOptions(enabled=False))
    map_timing_comparison: bool = False
    cost: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        tasks = _tuple(self.tasks, str)
        if not tasks or len(set(tasks)) != len(tasks) or any(not t for t in tasks):
            raise ConfigError(f'tasks must be distinct non-empty names, got {self.tasks!r}')
        object.__setattr__(self, 'tasks', tasks)
        methods = _tuple(self.methods, str)
        bad = [m for m in methods if m not in METHODS]
        if not methods or bad or len(set(methods)) != len(methods):
            raise ConfigError(f'methods must be distinct names of {METHODS}, got {self.methods!r}')
        object.__setattr__(self, 'methods', tuple(m for m in METHODS if m in methods))
        for name, low in (('trials', 1), ('holdout', 1), ('metric_waypoints', 2),
                          ('occupied_min_count', 1), ('random_starts', 0),
                          ('intrusion_min_count', 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or int(v) < low:
                raise ConfigError(f'{name} must be an integer >= {low}, got {v!r}')
            object.__setattr__(self, name, int(v))
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or int(self.seed) < 0:
            raise ConfigError(f'seed must be an integer >= 0, got {self.seed!r}')
        object.__setattr__(self, 'seed', int(self.seed))
        its = self.intrusion_time_step
        if isinstance(its, bool) or not (isinstance(its, (int, float)) and np.isfinite(its)
                                         and 0.0 < its <= 1.0):
            raise ConfigError(f'intrusion_time_step must be in (0, 1] s, got {its!r}')
        object.__setattr__(self, 'intrusion_time_step', float(its))
        fr = _tuple(self.start_fractions)
        if any(not (np.isfinite(f) and 0.0 <= f < 1.0) for f in fr):
            raise ConfigError(f'start_fractions must be in [0, 1), got {self.start_fractions!r}')
        object.__setattr__(self, 'start_fractions', fr)
        rr = _tuple(self.random_start_range)
        if len(rr) != 2 or not (0.0 <= rr[0] <= rr[1] < 1.0):
            raise ConfigError('random_start_range must be (low, high) with 0 <= low <= high < 1, '
                              f'got {self.random_start_range!r}')
        object.__setattr__(self, 'random_start_range', rr)
        if not fr and self.random_starts == 0:
            raise ConfigError('no robot start offset: give start_fractions or random_starts')
        if isinstance(self.replay, Mapping):
            object.__setattr__(self, 'replay', ReplayOptions(**dict(self.replay)))
        if not isinstance(self.replay, ReplayOptions):
            raise ConfigError('replay must be ReplayOptions or a mapping')
        from hacoll_ros.core.human.occupancy import MODES
        if self.map_mode not in MODES:
            raise ConfigError(f'map_mode must be one of {MODES}, got {self.map_mode!r}')
        if not isinstance(self.planner, Mapping):
            raise ConfigError('planner must be a mapping of planner options')
        object.__setattr__(self, 'planner', dict(self.planner))
        from hacoll_ros.core.maps.task_cost import TaskCost
        if not isinstance(self.cost, (Mapping, TaskCost)):
            raise ConfigError('cost must be a mapping of task cost settings (layers, sdf_units, '
                              f'map_weight, control_weight), got {self.cost!r}')
        cost = self.cost if isinstance(self.cost, TaskCost) else TaskCost.from_dict(self.cost)
        object.__setattr__(self, 'cost', cost)
        if not self.robot_task:
            raise ConfigError('robot_task must be named')
        sweep = _tuple(self.clearance_sweep) if self.clearance_sweep is not None else ()
        if any(not (math.isfinite(c) and 0.0 <= c <= 1.0) for c in sweep):
            raise ConfigError('clearance_sweep must be clearances in [0, 1] m, got '
                              f'{self.clearance_sweep!r}')
        object.__setattr__(self, 'clearance_sweep',
                           tuple(sorted(set(sweep) | {self.replay.clearance})))
        extra = _tuple(self.extra_robot_tasks or (), str)
        if any(not t for t in extra) or len(set(extra)) != len(extra) \
                or self.robot_task in extra:
            raise ConfigError('extra_robot_tasks must be distinct task names other than '
                              f'robot_task {self.robot_task!r}, got {self.extra_robot_tasks!r}')
        object.__setattr__(self, 'extra_robot_tasks', extra)
        for name in ('units_ablation', 'map_timing_comparison'):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f'{name} must be true or false, got '
                                  f'{getattr(self, name)!r}')
        if self.closed_loop is None or isinstance(self.closed_loop, Mapping):
            object.__setattr__(self, 'closed_loop', ClosedLoopOptions.from_dict(
                {'enabled': False} if self.closed_loop is None else self.closed_loop))
        if not isinstance(self.closed_loop, ClosedLoopOptions):
            raise ConfigError('closed_loop must be a mapping of closed-loop options')

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any] | None) -> 'EvaluationOptions':
        """Build from a mapping (``config/evaluation.yaml``); unknown keys raise ConfigError."""
        cfg = dict(cfg or {})
        if 'evaluation' in cfg and isinstance(cfg['evaluation'], Mapping):
            cfg = dict(cfg['evaluation'])
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(cfg) - names)
        if bad:
            raise ConfigError(f'unknown evaluation option(s): {bad}')
        if isinstance(cfg.get('replay'), Mapping):
            rnames = {f.name for f in dataclasses.fields(ReplayOptions)}
            rbad = sorted(set(cfg['replay']) - rnames)
            if rbad:
                raise ConfigError(f'unknown replay option(s): {rbad}')
            cfg['replay'] = ReplayOptions(**cfg['replay'])
        cfg['planner'] = cfg.get('planner') or {}
        try:
            return cls(**cfg)
        except TypeError as exc:
            raise ConfigError(f'bad evaluation options: {exc}') from None

    @classmethod
    def load(cls, path: str | Path | None = None) -> 'EvaluationOptions':
        """Read a YAML file; ``None`` reads the bundled ``config/evaluation.yaml``."""
        path = Path(path) if path else default_evaluation_config()
        return cls.from_dict(load_yaml_mapping(path, 'evaluation config'))

    def replace(self, **changes: Any) -> 'EvaluationOptions':
        """Copy with fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        out = dataclasses.asdict(self)
        out['tasks'] = list(self.tasks)
        out['methods'] = list(self.methods)
        out['start_fractions'] = list(self.start_fractions)
        out['random_start_range'] = list(self.random_start_range)
        out['clearance_sweep'] = list(self.clearance_sweep)
        out['extra_robot_tasks'] = list(self.extra_robot_tasks)
        out['closed_loop'] = self.closed_loop.to_dict()
        out['cost'] = self.cost.to_dict()
        return out


# -- results --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Stat:
    """Mean and sample standard deviation (ddof 1; 0 for a single value) of n finite values."""

    mean: float
    std: float
    n: int

    @classmethod
    def of(cls, values: Sequence[float]) -> 'Stat':
        """Statistics of the finite entries of ``values`` (NaN mean when there are none)."""
        v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
        if v.size == 0:
            return cls(float('nan'), float('nan'), 0)
        return cls(float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0, int(v.size))

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        return {'mean': _num(self.mean), 'std': _num(self.std), 'n': self.n}


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class PlanRun:
    """
    One planner run of one method.

    ``trajcost`` is eq. (9) in the task's occ_sdf map, ``penetration`` the share of robot sample
    points in voxels with H > 0, both over ``ee_path``'s instants (evenly spaced in time);
    ``intrusion`` the robot-volume intrusion depth (m) over the densely sampled motion and
    ``intrusion_share`` the share of its time samples with some sphere intruding;
    ``exec_time_map`` the duration (s) of the same waypoints with the human-aware timing from
    the map (``map_timing_comparison``; NaN otherwise).
    """

    task: str
    method: str
    trial: int
    seed: tuple[int, ...]
    status: str
    reason: str
    trajcost: float
    trajlen: float
    exec_time: float
    plan_time: float
    penetration: float
    intrusion: float = float('nan')
    intrusion_share: float = float('nan')
    guess: str = ''
    fallback: bool = False
    straight_line: bool = False            # waypoints on the straight start-goal line
    line_deviation: float = float('nan')   # m: largest ee distance from the line's ee path
    configurations: np.ndarray | None = field(default=None, repr=False)   # (W, dof) rad
    ee_path: np.ndarray | None = field(default=None, repr=False)          # (W, 3) m
    trajectory: Any = field(default=None, repr=False)                     # TimedTrajectory
    exec_time_map: float = float('nan')
    clearance: float = float('nan')        # m: least robot-volume clearance to H > 0

    @property
    def success(self) -> bool:
        """Return True when the planner produced a trajectory."""
        return self.status == 'succeeded'

    def to_dict(self) -> dict:
        """JSON-friendly mapping (trajectory as its waypoints and times)."""
        out = {'task': self.task, 'method': self.method, 'trial': self.trial,
               'seed': list(self.seed), 'status': self.status, 'reason': self.reason,
               'trajcost': _num(self.trajcost), 'trajlen': _num(self.trajlen),
               'exec_time': _num(self.exec_time), 'plan_time': _num(self.plan_time),
               'penetration': _num(self.penetration),
               'intrusion': _num(self.intrusion), 'intrusion_share': _num(self.intrusion_share),
               'guess': self.guess,
               'fallback': self.fallback, 'straight_line': self.straight_line,
               'line_deviation': _num(self.line_deviation),
               'clearance': _num(self.clearance)}
        if math.isfinite(self.exec_time_map):
            out['exec_time_map'] = _num(self.exec_time_map)
        if self.configurations is not None:
            out['configurations'] = np.round(self.configurations, 6).tolist()
        if self.ee_path is not None:
            out['ee_path'] = np.round(self.ee_path, 5).tolist()
        if self.trajectory is not None:
            out['trajectory'] = {'times': np.round(self.trajectory.times, 6).tolist(),
                                 'positions': np.round(self.trajectory.positions, 6).tolist()}
        return out


@dataclass(frozen=True)
class ReplayAttempt:
    """One held-out human trial replayed against one planner run at one start offset."""

    method: str
    trial: int
    human_trial: str
    start_offset: float
    min_distance: float
    time_of_min: float
    blocked: bool

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        return {'method': self.method, 'trial': self.trial, 'human_trial': self.human_trial,
                'start_offset': round(self.start_offset, 4),
                'min_distance': _num(round(self.min_distance, 5)),
                'time_of_min': _num(self.time_of_min), 'blocked': self.blocked}


@dataclass(frozen=True)
class MethodSummary:
    """
    Aggregates of one method on one task.

    ``success`` is over held-out human trials (each trial's unblocked share of its attempts);
    ``success_all`` the unblocked share of all attempts; ``overlaps`` the attempts in which the
    bodies interpenetrate (distance < 0, a subset of ``blocked``); ``min_distance`` the smallest
    robot-human distance of any attempt and ``min_distance_mean`` the mean of the per-attempt
    minima (metres); ``intrusion`` and ``intrusion_share`` the runs' robot-volume intrusion
    depth (m) and share of intruding time samples, ``intrusion_max`` the deepest of any run and
    ``intrusion_runs`` the runs with any intrusion.
    """

    method: str
    plans: int
    plans_failed: int
    fallbacks: int
    trajcost: Stat
    trajlen: Stat
    exec_time: Stat
    plan_time: Stat
    penetration: Stat
    attempts: int
    blocked: int
    overlaps: int
    success: Stat
    success_all: float
    min_distance: float
    min_distance_mean: float
    intrusion: Stat = field(default_factory=lambda: Stat.of([]))
    intrusion_share: Stat = field(default_factory=lambda: Stat.of([]))
    intrusion_max: float = float('nan')
    intrusion_runs: int = 0
    straight_lines: int = 0                # successful plans equal to the straight line
    clearance: Stat = field(default_factory=lambda: Stat.of([]))   # m, per run
    clearance_min: float = float('nan')    # m: the least robot-volume clearance of any run

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to_dict() if isinstance(v, Stat) else (
                _num(v) if isinstance(v, float) else v)
        return out


@dataclass(frozen=True, eq=False)
class TaskResult:
    """
    Everything measured on one threading task.

    ``robot_task`` names the robot task planned, ``variant`` a variant of the methods ('' for
    the paper's, e.g. ``sdf in voxels`` for the ablation); ``straight_line`` holds
    :func:`straight_line_facts` of the robot task in this map. ``layers`` (the task's cost
    layers, occ_sdf mode) and ``counts`` (H) are kept for the figures and are not serialized.
    """

    task: str
    train_trials: tuple[int, ...]
    heldout_trials: tuple[int, ...]
    map_info: Mapping[str, Any]
    heldout_info: tuple[Mapping[str, Any], ...]
    start_offsets: Mapping[str, tuple[float, ...]]
    methods: Mapping[str, MethodSummary]
    runs: tuple[PlanRun, ...]
    attempts: tuple[ReplayAttempt, ...]
    timings: Mapping[str, float]
    layers: Any = field(default=None, repr=False)
    counts: np.ndarray | None = field(default=None, repr=False)
    robot_task: str = ''
    variant: str = ''
    straight_line: Mapping[str, Any] = field(default_factory=dict)

    def runs_of(self, method: str) -> list[PlanRun]:
        """Return the runs of one method, in trial order."""
        return [r for r in self.runs if r.method == method]

    def example_run(self, method: str) -> PlanRun | None:
        """Return the successful run whose trajcost is nearest the method's median (for Fig. 4)."""
        ok = [r for r in self.runs_of(method) if r.success and np.isfinite(r.trajcost)]
        if not ok:
            return None
        med = float(np.median([r.trajcost for r in ok]))
        return min(ok, key=lambda r: (abs(r.trajcost - med), r.trial))

    def to_dict(self, include_runs: bool = True) -> dict:
        """JSON-friendly mapping."""
        out = {'task': self.task, 'train_trials': list(self.train_trials),
               'heldout_trials': list(self.heldout_trials), 'map': dict(self.map_info),
               'heldout': [dict(h) for h in self.heldout_info],
               'start_offsets': {k: [round(x, 4) for x in v]
                                 for k, v in self.start_offsets.items()},
               'methods': {m: s.to_dict() for m, s in self.methods.items()},
               'examples': {m: (r.trial if r is not None else None)
                            for m, r in ((m, self.example_run(m)) for m in self.methods)},
               'timings_s': {k: round(v, 3) for k, v in self.timings.items()},
               'robot_task': self.robot_task, 'variant': self.variant,
               'straight_line': dict(self.straight_line)}
        if include_runs:
            out['runs'] = [r.to_dict() for r in self.runs]
            out['attempts'] = [a.to_dict() for a in self.attempts]
        return out


@dataclass(frozen=True, eq=False)
class EvaluationResult:
    """
    The whole experiment: options, per-task results, wall-clock timings (s).

    ``tasks`` holds the primary robot task (``options.robot_task``) per threading task: Table I
    and the orderings. ``robot_tasks`` holds the ``extra_robot_tasks`` (robot task -> threading
    task -> result), ``ablation`` the ``occ_sdf`` runs with the sdf in voxels (threading task ->
    result, method ``occ_sdf`` only).
    """

    options: EvaluationOptions
    tasks: Mapping[str, TaskResult]
    timings: Mapping[str, float]
    planner_options: Mapping[str, Any] = field(default_factory=dict)
    environment: Mapping[str, Any] = field(default_factory=dict)
    robot: Mapping[str, Any] = field(default_factory=dict)
    robot_tasks: Mapping[str, Mapping[str, TaskResult]] = field(default_factory=dict)
    ablation: Mapping[str, TaskResult] = field(default_factory=dict)
    closed_loop: Any = None          # ClosedLoopResult when the closed loop ran

    def to_dict(self, include_runs: bool = True) -> dict:
        """JSON-friendly mapping."""
        out = {'options': self.options.to_dict(),
               'planner_options': dict(self.planner_options),
               'robot': dict(self.robot),
               'environment': dict(self.environment),
               'timings_s': {k: round(v, 3) for k, v in self.timings.items()},
               'tasks': {t: r.to_dict(include_runs) for t, r in self.tasks.items()},
               'robot_tasks': {rt: {t: r.to_dict(include_runs) for t, r in by.items()}
                               for rt, by in self.robot_tasks.items()},
               'ablation': {t: r.to_dict(include_runs) for t, r in self.ablation.items()}}
        if self.closed_loop is not None:
            out['closed_loop'] = self.closed_loop.to_dict()
        return out


@dataclass(frozen=True)
class ProgressEvent:
    """
    Progress of :func:`run_evaluation`: ``done`` of ``total`` steps (maps, plans, replays).

    Stage ``start`` (a task begins, ``done`` unchanged) precedes ``map``, ``plan`` and ``replay``
    (each a finished step).
    """

    task: str
    stage: str
    done: int
    total: int
    detail: str = ''


ProgressCallback = Callable[[ProgressEvent], None]


# -- the experiment -------------------------------------------------------------------------
def _planner_options(opts: EvaluationOptions):
    from hacoll_ros.core.planning.planner import PlannerOptions
    from hacoll_ros.core.maps.scene import PACKAGE_ROOT, default_config_dir
    if opts.planner:
        return PlannerOptions.from_dict(opts.planner), 'evaluation config planner section'
    path = Path(opts.planner_config) if opts.planner_config else \
        default_config_dir() / 'planner.yaml'
    if opts.planner_config or path.exists():
        try:
            label = str(path.resolve().relative_to(PACKAGE_ROOT))
        except ValueError:
            label = str(path)
        return PlannerOptions.load(path), label
    return PlannerOptions(), 'planner defaults'


def split_trials(task: str, holdout: int, root: str | Path | None = None
                 ) -> tuple[list[Path], list[Path]]:
    """Training and held-out bag directories of a task: the last ``holdout`` trials held out."""
    from hacoll_ros.sim.human_demos import trial_bags
    bags = trial_bags(task, root)
    if holdout >= len(bags):
        raise ConfigError(f'task {task!r} has {len(bags)} trials: cannot hold out {holdout} '
                          'and still build a map')
    return bags[:-holdout], bags[-holdout:]


def _trial_number(path: Path) -> int:
    try:
        return int(path.name.split('_')[-1])
    except ValueError:
        return -1


def start_offsets(duration: float, options: EvaluationOptions,
                  rng: np.random.Generator) -> tuple[float, ...]:
    """Robot start offsets (s) into a human trial of ``duration`` s (see the module docstring)."""
    lo, hi = options.random_start_range
    fr = list(options.start_fractions) + list(rng.uniform(lo, hi, options.random_starts))
    return tuple(float(f) * float(duration) for f in fr)


def build_task_map(bags: Sequence[Path], scene, body_model, profile, mode: str):
    """
    Occupancy map of the training bags with ``hacoll build-map``'s reading and accumulation.

    Returns (OccupancyMap, BuildMapSummary). Raises SkeletonError when build-map would refuse
    the map (:func:`hacoll_ros.io.map_builder.refusal`: no frame accepted, or one rejection
    reason took nearly all bodies), so no result is computed on a map that cannot be right.
    """
    from hacoll_ros.io.map_builder import accumulate, bag_messages, refusal
    from hacoll_ros.core.errors import SkeletonError
    from hacoll_ros.core.human.occupancy import OccupancyMap
    from hacoll_ros.core.human.skeleton import SkeletonCheckOptions, SkeletonIngestor

    occupancy = OccupancyMap(scene.grid)
    ingestor = SkeletonIngestor.from_scene(scene, profile, SkeletonCheckOptions())
    summary = accumulate(bag_messages([str(p) for p in bags], None, progress=False),
                         occupancy, ingestor, body_model, mode)
    why = refusal(summary, ingestor)
    if why is not None:
        raise SkeletonError(f'map of {len(bags)} training bags ({bags[0]} ...): {why}')
    return occupancy, summary


def outside_share(trial, body_model, counts: np.ndarray, grid) -> float:
    """
    Share of a held-out worker's body-model sample points (in the grid) where H = 0.

    How much of the held-out motion lies outside the region the training trials occupied.
    """
    sk = trial.worker.skeletons
    if sk is None or len(sk) == 0:
        return float('nan')
    flat, inside = grid.flat_index(body_model.sample_points(sk).reshape(-1, 3))
    if not inside.any():
        return float('nan')
    return float(np.mean(np.asarray(counts).reshape(-1)[flat[inside]] == 0))


def _summarize(method: str, runs: Sequence[PlanRun], attempts: Sequence[ReplayAttempt],
               heldout: Sequence[str]) -> MethodSummary:
    ok = [r for r in runs if r.success]
    per_trial = []
    for name in heldout:
        mine = [a for a in attempts if a.human_trial == name]
        if mine:
            per_trial.append(1.0 - sum(a.blocked for a in mine) / len(mine))
    dists = [a.min_distance for a in attempts]
    finite = [d for d in dists if np.isfinite(d)]
    depths = [r.intrusion for r in ok if np.isfinite(r.intrusion)]
    return MethodSummary(
        method=method, plans=len(runs), plans_failed=len(runs) - len(ok),
        fallbacks=sum(r.fallback for r in ok),
        straight_lines=sum(r.straight_line for r in ok),
        trajcost=Stat.of([r.trajcost for r in ok]), trajlen=Stat.of([r.trajlen for r in ok]),
        exec_time=Stat.of([r.exec_time for r in ok]),
        plan_time=Stat.of([r.plan_time for r in runs]),
        penetration=Stat.of([r.penetration for r in ok]),
        attempts=len(attempts), blocked=int(sum(a.blocked for a in attempts)),
        overlaps=int(sum(a.min_distance < 0 for a in attempts)),
        success=Stat.of(per_trial),
        success_all=(1.0 - sum(a.blocked for a in attempts) / len(attempts)
                     if attempts else float('nan')),
        min_distance=float(min(dists)) if dists else float('nan'),
        min_distance_mean=float(np.mean(finite)) if finite else float('nan'),
        intrusion=Stat.of(depths), intrusion_share=Stat.of([r.intrusion_share for r in ok]),
        intrusion_max=float(max(depths)) if depths else float('nan'),
        intrusion_runs=int(sum(d > 0 for d in depths)),
        clearance=Stat.of([r.clearance for r in ok if np.isfinite(r.clearance)]),
        clearance_min=float(min((r.clearance for r in ok if np.isfinite(r.clearance)),
                                default=float('nan'))))


#: Configurations along the straight line for :func:`straight_line_facts` and the deviation.
LINE_SAMPLES = 400


def straight_line_facts(start: np.ndarray, goal: np.ndarray, robot, counts: np.ndarray,
                        sdf: np.ndarray, grid, work_center: Sequence[float] | None = None,
                        min_count: int = 1, num: int = 30,
                        samples: int = LINE_SAMPLES) -> dict:
    """
    Measure the straight joint line start -> goal in one map (why the baseline fails or not).

    Parameters
    ----------
    start, goal
        Joint configurations, rad.
    robot
        The arm (``sample_points``, ``point_radii``, ``ee_position``).
    counts
        Occupancy counts H on ``grid``.
    sdf
        Signed distance to the human region (m, :func:`hacoll_ros.core.maps.cost_layers.
        signed_distance` of H >= ``min_count``) on ``grid``.
    grid
        Geometry of both.
    work_center
        The human's work centre (m), or ``None`` when the scene has none.
    min_count
        H at which a voxel belongs to the human region.
    num
        Instants of the penetration share (the metric waypoints).
    samples
        Configurations along the line for the distances.

    Returns
    -------
    dict
        ``penetration`` (share of sample points in voxels with H > 0 over ``num`` instants),
        ``intrusion`` (m) and ``intrusion_share`` (:func:`hacoll_ros.core.planning.metrics.
        volume_intrusion` of the line), ``clearance`` (m: the smallest sdf at a sphere centre
        minus its radius, to within a voxel; negative: the arm's volume is inside the region;
        ``None`` when no sphere is in the grid), ``ee_to_work_center`` and
        ``body_to_work_center`` (m: the end effector's and the nearest sphere surface's
        smallest distance from the work centre; ``None`` without one), ``ee_path_length`` (m).

    """
    from hacoll_ros.core.planning import metrics
    a = np.asarray(start, dtype=float)
    b = np.asarray(goal, dtype=float)
    line = np.stack([a, b])
    q = a + np.linspace(0.0, 1.0, int(samples))[:, None] * (b - a)
    pts = robot.sample_points(q)
    radii = np.asarray(robot.point_radii, dtype=float)
    vi = metrics.volume_intrusion(line, robot, counts, grid, min_count)
    flat, inside = grid.flat_index(pts.reshape(-1, 3))
    clearance = None
    if inside.any():
        d = np.asarray(sdf, dtype=float).reshape(-1)[flat[inside]] \
            - np.broadcast_to(radii, pts.shape[:-1]).reshape(-1)[inside]
        clearance = float(d.min())
    ee = robot.ee_position(q)
    out = {'penetration': metrics.penetration_share(line, robot, counts, grid, num),
           'intrusion': float(vi.depth), 'intrusion_share': float(vi.fraction),
           'clearance': clearance, 'ee_to_work_center': None, 'body_to_work_center': None,
           'ee_path_length': float(np.linalg.norm(np.diff(ee, axis=0), axis=1).sum()),
           'work_center': None}
    if work_center is not None:
        wc = np.asarray(work_center, dtype=float)
        out['work_center'] = [float(x) for x in wc]
        out['ee_to_work_center'] = float(np.linalg.norm(ee - wc, axis=1).min())
        out['body_to_work_center'] = float((np.linalg.norm(pts - wc, axis=-1) - radii).min())
    return out


def line_deviation(ee_path: np.ndarray, line_ee: np.ndarray) -> float:
    """Largest distance (m) of the points of ``ee_path`` from the polyline ``line_ee`` (M, 3)."""
    p = np.asarray(ee_path, dtype=float)[:, None, :]
    a = np.asarray(line_ee, dtype=float)[None, :-1, :]
    d = np.asarray(line_ee, dtype=float)[None, 1:, :] - a
    t = np.clip(np.einsum('nmk,nmk->nm', p - a, d)
                / np.maximum(np.einsum('nmk,nmk->nm', d, d), 1e-300), 0.0, 1.0)
    dist = np.linalg.norm(p - (a + t[..., None] * d), axis=-1).min(axis=1)
    return float(dist.max())


def _work_center(scene, task: str):
    human = getattr(scene, 'human', None)
    area = human.tasks.get(task) if human is not None else None
    return None if area is None else area.work_center


def run_evaluation(options: EvaluationOptions | None = None,
                   progress: ProgressCallback | None = None) -> EvaluationResult:
    """
    Run the experiment (see the module docstring).

    Parameters
    ----------
    options
        :class:`EvaluationOptions` (default: the built-in defaults, not the YAML).
    progress
        Called when a task starts and after each step (a task's map, a planner run, a
        held-out trial's replay).

    Returns
    -------
    EvaluationResult

    Raises
    ------
    ConfigError
        Bad options, unknown task, too few trials to hold some out.

    """
    from hacoll_ros.core.planning import metrics
    from hacoll_ros.core.human.body_model import BodyModel
    from hacoll_ros.core.maps.cost_layers import CostLayerOptions
    from hacoll_ros.core.planning.planner import Planner
    from hacoll_ros.core.maps.scene import Scene
    from hacoll_ros.core.human.skeleton import SkeletonCheckOptions, SkeletonIngestor, get_profile
    from hacoll_ros.core.maps.task_cost import build_task_layers, TaskCost
    from hacoll_ros.evaluation.human_replay import load_trial, replay, robot_motion_samples

    opts = options or EvaluationOptions()
    t_all = time.perf_counter()
    scene = Scene.load(opts.scene)
    robot_tasks = (opts.robot_task,) + opts.extra_robot_tasks
    missing = [rt for rt in robot_tasks if rt not in scene.tasks]
    if missing:
        extra = '' if missing[0] == opts.robot_task else \
            ' (of extra_robot_tasks: remove it there for this scene)'
        raise ConfigError(f'robot task {missing[0]!r}{extra} is not in the scene '
                          f'(tasks: {", ".join(scene.tasks) or "none"})')
    task_def = scene.tasks[opts.robot_task]
    body_model = BodyModel.load(opts.body_model)
    profile = get_profile(opts.profile)
    popts, psource = _planner_options(opts)
    planner = Planner.from_scene(scene, popts)
    # the task's cost settings (scene tasks.NAME.cost), the evaluation's `cost` over them
    task_costs = {rt: scene.tasks[rt].cost.merged(opts.cost) for rt in robot_tasks}
    planners = {rt: Planner.from_scene(scene, task_costs[rt].planner_options(popts),
                                       robot=planner.robot) for rt in robot_tasks}
    map_planner = None
    if opts.map_timing_comparison:
        map_planner = Planner.from_scene(scene, dataclasses.replace(
            popts, map_timing=dataclasses.replace(popts.map_timing, enabled=True,
                                                  methods=METHODS)))
    robot = planner.robot
    splits = {t: split_trials(t, opts.holdout, opts.bags_root) for t in opts.tasks}
    # planner groups per threading task: (key, robot task, methods, variant)
    groups = [('main', opts.robot_task, opts.methods, '')]
    groups += [(f'robot:{rt}', rt, opts.methods, '') for rt in opts.extra_robot_tasks]
    if opts.units_ablation:
        groups.append(('ablation', opts.robot_task, ('occ_sdf',), VOXEL_VARIANT))
    plans_per_task = sum(len(m) for _, _, m, _ in groups) * opts.trials
    total = sum(1 + plans_per_task + len(h) for _, h in splits.values())
    cl_opts, reach_bags = _closed_loop_setup(opts)
    if cl_opts.enabled:
        total += _closed_loop_steps(opts, cl_opts, reach_bags)
    heldout_trials: dict[str, list] = {}
    done = 0

    def step(task: str, stage: str, detail: str = '') -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(ProgressEvent(task, stage, done, total, detail))

    results: dict[str, TaskResult] = {}
    extra: dict[str, dict[str, TaskResult]] = {rt: {} for rt in opts.extra_robot_tasks}
    ablation: dict[str, TaskResult] = {}
    timings: dict[str, float] = {}
    for ti, task in enumerate(opts.tasks):
        train, heldout = splits[task]
        if progress is not None:
            progress(ProgressEvent(task, 'start', done, total,
                                   f'building the map of {len(train)} trials'))
        t0 = time.perf_counter()
        occupancy, summary = build_task_map(train, scene, body_model, profile, opts.map_mode)
        base_layers = CostLayerOptions(mode='occ_sdf',
                                       occupied_min_count=opts.occupied_min_count)
        main_cost = task_costs[opts.robot_task]
        layers = build_task_layers(occupancy.counts, scene.grid, scene.obstacles, main_cost,
                                   'occ_sdf', base_layers)
        # trajcost (eq. 9) of every group: the primary robot task's Occ+SDF map
        occ_sdf_map = layers.preset_map('occ_sdf')
        # per group and method the map it plans in (the task's layers and sdf units)
        plan_maps: dict[tuple[str, str], Any] = {}
        for key, rt, methods, _ in groups:
            cost = task_costs[rt]
            if key == 'ablation':
                cost = cost.merged(TaskCost(sdf_units=ABLATION_UNITS))
            for m in methods:
                if m != 'rrt':
                    plan_maps[(key, m)] = build_task_layers(
                        occupancy.counts, scene.grid, scene.obstacles, cost, m, base_layers,
                        obstacle=layers.obstacle)
        H = occupancy.counts
        map_info = {'frames': int(summary.skeletons_used), 'max_count': int(occupancy.max_count),
                    'occupied_voxels': int(np.count_nonzero(H)),
                    'points_added': int(summary.points_added),
                    'points_dropped': int(summary.points_dropped),
                    'rejected': {k: v for k, v in summary.rejected.items() if v},
                    'mode': opts.map_mode}
        t_map = time.perf_counter() - t0
        if summary.skeletons_used == 0:
            raise ConfigError(f'task {task}: no usable skeleton frame in the training bags')
        step(task, 'map', f'{len(train)} trials, {map_info["frames"]} frames')

        wc = _work_center(scene, task)
        lines = {}
        for rt in robot_tasks:
            td = scene.tasks[rt]
            facts = straight_line_facts(td.start, td.goal, robot, H, layers.sdf, scene.grid,
                                        wc, opts.occupied_min_count, opts.metric_waypoints)
            q = td.start + np.linspace(0.0, 1.0, LINE_SAMPLES)[:, None] * (td.goal - td.start)
            lines[rt] = (facts, robot.ee_position(q))

        runs_by_group: dict[str, list[PlanRun]] = {}
        t0 = time.perf_counter()
        for gi, (key, rt, methods, variant) in enumerate(groups):
            td = scene.tasks[rt]
            runs = runs_by_group.setdefault(key, [])
            for method in methods:
                cost_map = plan_maps.get((key, method), layers)
                for k in range(opts.trials):
                    # the primary group keeps the seeds (seed, task, k); the ablation shares
                    # them (common random numbers); other robot tasks get their own
                    seed = (opts.seed, ti, k) if not key.startswith('robot:') else \
                        (opts.seed, ti, k, 1 + opts.extra_robot_tasks.index(rt))
                    res = planners[rt].plan(td.start, td.goal, method=method,
                                            cost_map=cost_map, metric_map=occ_sdf_map,
                                            rng=np.random.default_rng(list(seed)))
                    if res.success:
                        traj = res.trajectory
                        q = metrics.metric_configurations(traj, opts.metric_waypoints)
                        vi = metrics.volume_intrusion(traj, robot, H, scene.grid,
                                                      opts.intrusion_min_count,
                                                      opts.intrusion_time_step)
                        ee = robot.ee_position(q)
                        run = PlanRun(
                            task, method, k, seed, res.status, res.reason,
                            trajcost=metrics.trajcost(traj, robot, occ_sdf_map,
                                                      opts.metric_waypoints),
                            trajlen=metrics.trajlen(traj, robot, opts.metric_waypoints),
                            exec_time=float(traj.duration), plan_time=float(res.plan_time),
                            penetration=metrics.penetration_share(traj, robot, H, scene.grid,
                                                                  opts.metric_waypoints),
                            intrusion=vi.depth, intrusion_share=vi.fraction, guess=res.guess,
                            fallback=bool(res.fallback), straight_line=bool(res.straight_line),
                            line_deviation=line_deviation(ee, lines[rt][1]),
                            configurations=q, ee_path=ee, trajectory=traj,
                            exec_time_map=_map_timed_duration(map_planner, res, method,
                                                              layers),
                            clearance=metrics.volume_clearance(
                                traj, robot, layers.sdf, scene.grid,
                                opts.intrusion_time_step))
                    else:
                        _LOG.warning('%s %s %s%s trial %d: planning %s: %s', task, rt, method,
                                     f' ({variant})' if variant else '', k, res.status,
                                     res.reason)
                        run = PlanRun(task, method, k, seed, res.status, res.reason,
                                      float('nan'), float('nan'), float('nan'),
                                      float(res.plan_time), float('nan'))
                    runs.append(run)
                    label = f'{rt} {method}' + (f' ({variant})' if variant else '')
                    step(task, 'plan', f'{label} {k + 1}/{opts.trials}')
        t_plan = time.perf_counter() - t0

        t0 = time.perf_counter()
        motions = {}
        for key, runs in runs_by_group.items():
            for run in runs:
                if run.success:
                    motions[(key, run.method, run.trial)] = robot_motion_samples(
                        run.trajectory, robot, opts.replay.time_step)
        attempts_by_group: dict[str, list[ReplayAttempt]] = {k: [] for k in runs_by_group}
        heldout_info = []
        offsets_by_trial: dict[str, tuple[float, ...]] = {}
        heldout_names = []
        for path in heldout:
            ingestor = SkeletonIngestor.from_scene(scene, profile, SkeletonCheckOptions())
            trial = load_trial(path, ingestor, body_model, name=f'{task}/{path.name}')
            heldout_names.append(trial.name)
            heldout_trials.setdefault(task, []).append(trial)
            rng = np.random.default_rng([opts.seed, ti, 1000 + _trial_number(path)])
            offsets = start_offsets(trial.duration, opts, rng)
            offsets_by_trial[trial.name] = offsets
            heldout_info.append({'name': trial.name, 'duration_s': round(trial.duration, 3),
                                 'frames': trial.frames, 'bodies': len(trial.tracks),
                                 'rejected': trial.rejected,
                                 'outside_training_share': outside_share(
                                     trial, body_model, H, scene.grid)})
            for key, runs in runs_by_group.items():
                for run in runs:
                    if not run.success:
                        continue
                    tau, pts = motions[(key, run.method, run.trial)]
                    for off in offsets:
                        out = replay(trial, tau, pts, robot.point_radii, off, opts.replay)
                        attempts_by_group[key].append(ReplayAttempt(
                            run.method, run.trial, trial.name, out.start_offset,
                            out.min_distance, out.time_of_min, out.blocked))
            step(task, 'replay', trial.name)
        t_replay = time.perf_counter() - t0

        for key, rt, methods, variant in groups:
            runs = runs_by_group[key]
            attempts = attempts_by_group[key]
            summaries = {m: _summarize(m, [r for r in runs if r.method == m],
                                       [a for a in attempts if a.method == m], heldout_names)
                         for m in methods}
            tr = TaskResult(
                task=task, train_trials=tuple(_trial_number(p) for p in train),
                heldout_trials=tuple(_trial_number(p) for p in heldout), map_info=map_info,
                heldout_info=tuple(heldout_info), start_offsets=offsets_by_trial,
                methods=summaries, runs=tuple(runs), attempts=tuple(attempts),
                timings={'map': t_map, 'plan': t_plan, 'replay': t_replay},
                layers=layers, counts=np.array(H), robot_task=rt, variant=variant,
                straight_line=lines[rt][0])
            if key == 'main':
                results[task] = tr
            elif key == 'ablation':
                ablation[task] = tr
            else:
                extra[rt][task] = tr
        timings[task] = t_map + t_plan + t_replay
        _LOG.info('task %s: map %.1f s, plans %.1f s, replay %.1f s', task, t_map, t_plan,
                  t_replay)
    closed = None
    if cl_opts.enabled:
        t0 = time.perf_counter()
        closed = _closed_loop(dataclasses.replace(opts, closed_loop=cl_opts), scene, popts,
                              {t: results[t].layers for t in cl_opts.tasks},
                              heldout_trials, reach_bags, body_model, profile,
                              lambda detail: step('closed loop', 'run', detail))
        timings['closed_loop'] = time.perf_counter() - t0
        _LOG.info('closed loop: %d runs, %.1f s', len(closed.runs), timings['closed_loop'])
    timings['total'] = time.perf_counter() - t_all
    return EvaluationResult(opts, results, timings,
                            planner_options={'source': psource, **_jsonable(popts),
                                             'task_costs': {rt: c.to_dict() for rt, c in
                                                            task_costs.items()}},
                            environment=_environment(),
                            robot={'model': robot.name, 'sample_points': int(robot.num_points),
                                   'radius_min': float(np.min(robot.point_radii)),
                                   'radius_max': float(np.max(robot.point_radii)),
                                   'task': opts.robot_task,
                                   'start': [float(x) for x in task_def.start],
                                   'goal': [float(x) for x in task_def.goal],
                                   'start_ee': robot.ee_position(task_def.start).tolist(),
                                   'goal_ee': robot.ee_position(task_def.goal).tolist(),
                                   'tasks': {rt: {'start': [float(x) for x in
                                                            scene.tasks[rt].start],
                                                  'goal': [float(x) for x in
                                                           scene.tasks[rt].goal],
                                                  'start_ee': robot.ee_position(
                                                      scene.tasks[rt].start).tolist(),
                                                  'goal_ee': robot.ee_position(
                                                      scene.tasks[rt].goal).tolist()}
                                             for rt in robot_tasks}},
                            robot_tasks=extra, ablation=ablation, closed_loop=closed)


def _map_timed_duration(planner, res, method: str, cost_map) -> float:
    """Duration (s) of a plan's waypoints with the map-aware timing; NaN without a planner."""
    if planner is None:
        return float('nan')
    timed = planner.time_path(res.waypoints, method, cost_map)
    return float(timed.duration) if timed is not None else float('nan')


def _closed_loop_setup(opts: EvaluationOptions):
    """Return (the closed-loop options over the evaluated tasks only, the reach bags)."""
    cl_opts = opts.closed_loop
    missing = [t for t in cl_opts.tasks if t not in opts.tasks]
    if cl_opts.enabled and missing:
        kept = tuple(t for t in cl_opts.tasks if t in opts.tasks)
        _LOG.warning('closed loop: its task(s) %s are not among the evaluated tasks %s '
                     '(closed_loop tasks, --tasks)%s', missing, list(opts.tasks),
                     '' if kept else ': skipped')
        cl_opts = dataclasses.replace(cl_opts, enabled=False) if not kept else \
            dataclasses.replace(cl_opts, tasks=kept)
    reach_bags = []
    if cl_opts.enabled and cl_opts.reach_trials:
        from hacoll_ros.evaluation.closed_loop import reach_entries
        reach_bags = reach_entries(opts.bags_root)[:cl_opts.reach_trials]
        if len(reach_bags) < cl_opts.reach_trials:
            _LOG.warning('closed loop: %d reach trials asked for, %d bundled',
                         cl_opts.reach_trials, len(reach_bags))
    return cl_opts, reach_bags


def _closed_loop_steps(opts: EvaluationOptions, cl_opts, reach_bags) -> int:
    """Progress steps of the closed loop: one per run."""
    return len(cl_opts.modes) * len(opts.methods) * len(cl_opts.tasks) * (
        len(cl_opts.start_fractions) * min(cl_opts.heldout_trials, opts.holdout)
        + len(reach_bags))


def _closed_loop(opts: EvaluationOptions, scene, popts, layers: Mapping[str, Any],
                 heldout: Mapping[str, Sequence], reach_bags, body_model, profile, progress):
    """
    Plan each method once per closed-loop task and run the closed-loop experiment.

    ``layers``: task -> its CostLayers; ``heldout``: task -> its held-out trials. The plans are
    made without the map-aware timing (the planner options as given, at ``max_velocity``);
    mode ``ssm_map`` times the same paths and its replans with ``map_timing`` on for every
    method.
    """
    from hacoll_ros.core.planning.planner import Planner
    from hacoll_ros.core.human.skeleton import SkeletonCheckOptions, SkeletonIngestor
    from hacoll_ros.evaluation.closed_loop import REACH, run_closed_loop
    from hacoll_ros.evaluation.human_replay import load_trial

    cl = opts.closed_loop
    if cl.max_velocity is not None:
        popts = dataclasses.replace(popts, timing=dataclasses.replace(
            popts.timing, max_velocity=float(cl.max_velocity)))
    map_popts = dataclasses.replace(popts, map_timing=dataclasses.replace(
        popts.map_timing, enabled=True, methods=METHODS))
    popts = dataclasses.replace(popts, map_timing=dataclasses.replace(popts.map_timing,
                                                                      enabled=False))
    planner = Planner.from_scene(scene, popts)
    map_planner = Planner.from_scene(scene, map_popts) if 'ssm_map' in cl.modes else None
    td = scene.tasks[opts.robot_task]
    plans: dict[str, dict[str, Any]] = {}
    for ti, task in enumerate(cl.tasks):
        for i, method in enumerate(opts.methods):
            # the first task keeps the seeds of the single-task closed loop
            seed = [opts.seed, 2000 + i] if ti == 0 else [opts.seed, 2000 + i, ti]
            res = planner.plan(td.start, td.goal, method=method, cost_map=layers[task],
                               rng=np.random.default_rng(seed))
            if not res.success:
                raise ConfigError(f'closed loop: {method} found no plan for '
                                  f'{opts.robot_task} on the {task} map: {res.reason}')
            plans.setdefault(task, {})[method] = res.trajectory
    reach = []
    for path, entry in reach_bags:
        ingestor = SkeletonIngestor.from_scene(scene, profile, SkeletonCheckOptions())
        reach.append((load_trial(path, ingestor, body_model, name=f'{REACH}/{path.name}'),
                      entry))
    return run_closed_loop(cl, planner, layers, plans, td.goal, heldout, reach, body_model,
                           progress, map_planner=map_planner)


def run_closed_loop_only(options: EvaluationOptions | None = None,
                         progress: Callable[[ProgressEvent], None] | None = None):
    """
    Run the closed-loop experiment alone (no planner runs, no open-loop replay).

    For each closed-loop task: its map from the training trials (as :func:`run_evaluation`),
    its held-out trials; then :func:`_closed_loop`. Returns the
    :class:`~hacoll_ros.evaluation.closed_loop.ClosedLoopResult` (``seconds``: the runs' wall
    time, without the maps).
    """
    from hacoll_ros.core.human.body_model import BodyModel
    from hacoll_ros.core.maps.cost_layers import CostLayerOptions, build_cost_layers
    from hacoll_ros.core.maps.scene import Scene
    from hacoll_ros.core.human.skeleton import SkeletonCheckOptions, SkeletonIngestor, get_profile
    from hacoll_ros.evaluation.human_replay import load_trial

    opts = options or EvaluationOptions.load()
    opts = dataclasses.replace(opts, closed_loop=dataclasses.replace(opts.closed_loop,
                                                                     enabled=True))
    cl_opts, reach_bags = _closed_loop_setup(opts)
    if not cl_opts.enabled:
        raise ConfigError('closed loop: none of its tasks is among the evaluated tasks')
    scene = Scene.load(opts.scene)
    body_model = BodyModel.load(opts.body_model)
    profile = get_profile(opts.profile)
    popts, _ = _planner_options(opts)
    total = len(cl_opts.tasks) + _closed_loop_steps(opts, cl_opts, reach_bags)
    done = 0

    def step(task: str, stage: str, detail: str = '') -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(ProgressEvent(task, stage, done, total, detail))

    layers, heldout = {}, {}
    for task in cl_opts.tasks:
        t0 = time.perf_counter()
        train, held = split_trials(task, opts.holdout, opts.bags_root)
        occupancy, summary = build_task_map(train, scene, body_model, profile, opts.map_mode)
        if summary.skeletons_used == 0:
            raise ConfigError(f'task {task}: no usable skeleton frame in the training bags')
        layers[task] = build_cost_layers(
            occupancy.counts, scene.grid, scene.obstacles,
            CostLayerOptions(mode='occ_sdf', occupied_min_count=opts.occupied_min_count))
        heldout[task] = [load_trial(path, SkeletonIngestor.from_scene(
            scene, profile, SkeletonCheckOptions()), body_model, name=f'{task}/{path.name}')
            for path in held[-cl_opts.heldout_trials:]] if cl_opts.heldout_trials else []
        _LOG.info('closed loop: %s map and %d held-out trials, %.1f s', task,
                  len(heldout[task]), time.perf_counter() - t0)
        step(task, 'map', f'{len(train)} trials')
    return _closed_loop(dataclasses.replace(opts, closed_loop=cl_opts), scene, popts, layers,
                        heldout, reach_bags, body_model, profile,
                        lambda detail: step('closed loop', 'run', detail))


def _jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(x) for x in obj]
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def _environment() -> dict:
    import platform
    out = {'python': platform.python_version(), 'numpy': np.__version__,
           'machine': platform.machine(), 'cpus': _cpus()}
    try:
        import pinocchio
        out['pinocchio'] = pinocchio.__version__
    except Exception:  # noqa: BLE001 - informational only
        pass
    out.update(_git_state())
    return out


def _git_state() -> dict:
    """Commit of the source tree and its uncommitted code/config files (provenance)."""
    import subprocess
    from hacoll_ros.core.maps.scene import PACKAGE_ROOT
    try:
        head = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=PACKAGE_ROOT, text=True,
                              capture_output=True, timeout=10)
        dirty = subprocess.run(['git', 'status', '--porcelain', '--', 'hacoll_ros', 'config'],
                               cwd=PACKAGE_ROOT, text=True, capture_output=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {}
    if head.returncode != 0:
        return {}
    return {'git_commit': head.stdout.strip(),
            'uncommitted': [ln[3:] for ln in dirty.stdout.splitlines() if ln.strip()]}


def _cpus() -> int:
    import os
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1
