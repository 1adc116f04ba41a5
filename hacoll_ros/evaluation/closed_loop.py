"""
The experiment closed loop: humans replayed while the arm executes, in four monitoring modes.

In process, no DDS, simulated time. One *run* is a human trial (a held-out trial of one of the
threading tasks, or a trial of the bundled reach scenario ``bags/reach``) replayed as skeleton
frames at their recorded times while the arm executes a planned trajectory in the mock controller's
core (:class:`hacoll_ros.core.execution.jtc_execution.TrajectoryExecutor`, joint states every 1 /
``publish_rate`` s), in one of the :data:`MODES`:

- ``none``: no monitoring, the trajectory runs as planned (the paper's open loop);
- ``stop``: the stop-only monitor: every skeleton frame and joint state goes through
  :class:`hacoll_ros.core.execution.execution_supervisor.ExecutionSupervisor`, the decision flow of
  ``stomp_planner`` (check per skeleton frame, replan from the join and splice, stop when no
  safe plan, resume), against the live layer
  (:class:`hacoll_ros.core.maps.layers.live_human.LiveHumans`) fed with the same frames;
- ``ssm``: the same supervisor with speed and separation monitoring
  (:mod:`hacoll_ros.core.execution.ssm`: slowed along its path, halted only when no speed keeps
  S_p); the plan's path timed again with ``ssm_headroom`` of the acceleration limit;
- ``ssm_map``: ``ssm`` with the plan's path and every replan timed by the human-aware timing
  from the occupancy map (:mod:`hacoll_ros.core.planning.map_timing`, a planner with ``map_timing``
  on).

Every mode executes the same path (the method's plan for the task); only its timing and the
monitor differ. A run's *undisturbed duration* is that trajectory's own duration in its mode.

The live bodies' protective distance is the node's: C + v_h H with H =
:func:`~hacoll_ros.core.execution.monitor.protective_horizon` (``prediction_horizon`` +
``lead_time`` + the longest brake at the plans' joint limits + 0.2 s).

Replan compute time (``replan_time``): a number of seconds of simulated time that every
replan and resume takes (default 0.06 s, the issue's replan p95 target, inside the node's
``replan_budget``, 0.5 s); the planner itself runs to the end
without a wall-clock cancel, so the runs are reproducible. ``measured``: the simulated time
advances by the measured wall time of each plan, and a plan longer than the node's budget is
canceled at that budget, as in the node (machine dependent). The arm and the bodies move on
while it plans.

Measured per run (the ground truth, not what the monitor saw): the human-robot separation at
every joint-state instant, the robot's sample spheres with their radii against the trial's
body-model capsules interpolated to that instant (the open-loop replay's
:func:`~hacoll_ros.evaluation.human_replay.sphere_capsule_distance`); its minimum, also over
the instants the arm moves (a person may come close to a held arm: speed and separation
monitoring stops the arm, it cannot keep the person away); whether
a replan or a stop was needed; the completion time (from the start of the motion until the
arm is within ``goal_tolerance`` of the goal at the end of a motion; a timeout is a failure);
success = the goal reached and the separation never below ``separation_distance``. From the
supervisor (monitored modes): the protective stops (``halts``), the time at reduced speed, the
S_p violations (``sp_violations``: checks where the running speed was above what S_p allows;
ssm modes), and how an arrival that came within C while moving is classified:
``appeared_within_sp`` (a body first seen already within S_p of the moving arm: no monitor could
keep it) or ``separation_violated``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import logging
import math
from pathlib import Path
import time
from typing import Any, Mapping, Sequence

import numpy as np

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.execution.execution_supervisor import ExecutionSupervisor, SUCCEEDED
from hacoll_ros.core.execution.jtc_execution import (ExecutionOptions, JointTrajectoryData,
                                                     TrajectoryExecutor, TrajectoryRejected)
from hacoll_ros.core.maps.layers.live_human import LiveHumanOptions, LiveHumans
from hacoll_ros.core.execution.monitor import MonitorOptions, protective_horizon
from hacoll_ros.core.planning.planner import PlanResult, STATUS_CANCELED
from hacoll_ros.core.execution.ssm import SsmOptions
from hacoll_ros.core.planning.timing import time_parameterize
from hacoll_ros.evaluation.human_replay import HumanTrial, sphere_capsule_distance

_LOG = logging.getLogger(__name__)

#: Scenario name of the bundled reach bags.
REACH = 'reach'
#: rad between two joint states above which the arm counts as moving (ISO/TS 15066 speed and
#: separation monitoring asks for a stopped arm, not for a gap, once a person is that close).
MOVING_STEP = 1e-5
#: Monitoring modes, in table order: no monitoring, stop-only, speed-scaled SSM, SSM with the
#: map-aware timing.
MODES = ('none', 'stop', 'ssm', 'ssm_map')
#: The modes whose supervisor scales the speed (ISO/TS 15066 speed and separation monitoring).
SSM_MODES = ('ssm', 'ssm_map')
#: Supervisor failures of an arrival at the goal (the goal was reached; not a success).
ARRIVAL_FAILURES = ('separation_violated', 'appeared_within_sp')


def mode_of(monitor: bool | str) -> str:
    """Return the mode of ``monitor``: a mode name, or a bool (True = ``'stop'``, the old on)."""
    if isinstance(monitor, bool):
        return 'stop' if monitor else 'none'
    if monitor not in MODES:
        raise ConfigError(f'closed_loop mode must be one of {", ".join(MODES)}, got '
                          f'{monitor!r}')
    return monitor


@dataclass(frozen=True)
class ClosedLoopOptions:
    """
    Options of the closed-loop experiment (``closed_loop:`` of config/evaluation.yaml).

    Parameters
    ----------
    enabled
        Run it as part of ``hacoll evaluate`` (``--closed-loop`` / ``--no-closed-loop``).
    tasks
        Threading tasks whose maps, planned trajectories and held-out trials are used (each
        among the evaluation's ``tasks``); the old single ``task`` key is read as
        ``tasks: [task]``.
    modes
        Monitoring modes of every scenario (:data:`MODES`, no repeats, at least one).
    heldout_trials
        How many of each task's held-out trials are replayed (the last ones), >= 0.
    start_fractions
        Robot start offsets into a held-out trial, fractions of its duration.
    reach_trials
        How many trials of ``bags/reach`` are replayed against each task's plans (>= 0); the
        robot starts so that the planned motion passes the reach target when the hand arrives
        there (:func:`reach_start`).
    publish_rate
        Hz of the mock controller's joint states (the decision loop's wake-ups).
    replan_time
        s of simulated time a replan or resume takes, or ``'measured'``.
    max_velocity
        rad/s joint velocity limit of the closed loop's plans (None: the experiment's
        planner's, the UR's pi); the stop's braking distance grows with it.
    execution_timeout
        s after the planned end of the last trajectory before the goal fails.
    seed
        Seed of the replans (the node's ``seed``).
    separation_distance, prediction_horizon, staleness_timeout, max_human_speed, speed_window
        The live human layer (:class:`LiveHumanOptions`; as ``stomp_planner``'s parameters,
        the body speed is projected over :func:`protective_horizon`, not over
        ``prediction_horizon`` alone).
    lead_time, replan_budget, resume_margin, check_step, goal_tolerance, retreat
        The monitor (:class:`MonitorOptions`).
    ssm_reaction_time, ssm_headroom, ssm_human_speed, ssm_approach_floor, ssm_plan_selection
        :class:`~hacoll_ros.core.execution.ssm.SsmOptions` ``reaction_time`` (T_r, s),
        ``headroom``, ``human_speed`` (directed | measured | standard), ``approach_floor`` (m/s)
        and ``plan_selection`` (arrival | cost: how a replan beside the bodies is chosen)
        of the ``ssm`` and ``ssm_map`` modes (the old ``ssm`` and ``map_timing`` switches are these
        modes now).
    ssm_approach_acceleration
        Their ``approach_acceleration`` (m/s^2: how fast a still link may start towards the
        arm during the reaction and the stop).

    """

    enabled: bool = True
    tasks: tuple[str, ...] = ('short', 'long')
    modes: tuple[str, ...] = MODES
    heldout_trials: int = 5
    start_fractions: tuple[float, ...] = (0.2, 0.35, 0.5)
    reach_trials: int = 2
    publish_rate: float = 125.0
    replan_time: Any = 0.06
    max_velocity: float | None = None
    execution_timeout: float = 10.0
    seed: int = 0
    separation_distance: float = 0.15
    prediction_horizon: float = 0.1
    staleness_timeout: float = 0.5
    max_human_speed: float = 2.0
    speed_window: float = 0.2
    lead_time: float = 0.1
    replan_budget: float = 0.5
    resume_margin: float = 0.05
    check_step: float = 0.04
    goal_tolerance: float = 0.01
    retreat: bool = False
    ssm_reaction_time: float = 0.2
    ssm_headroom: float = 0.8
    ssm_human_speed: str = 'directed'
    ssm_approach_floor: float = 0.1
    ssm_approach_acceleration: float = 0.75
    ssm_plan_selection: str = 'arrival'

    def __post_init__(self) -> None:
        for name in ('enabled',):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f'closed_loop {name} must be true or false, got '
                                  f'{getattr(self, name)!r}')
        for name in ('heldout_trials', 'reach_trials', 'seed'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f'closed_loop {name} must be an integer >= 0, got {v!r}')
        try:
            fr = tuple(float(f) for f in self.start_fractions)
        except (TypeError, ValueError):
            raise ConfigError('closed_loop start_fractions must be a list of numbers in '
                              f'[0, 1], got {self.start_fractions!r}') from None
        if not all(0.0 <= f <= 1.0 for f in fr):
            raise ConfigError(f'closed_loop start_fractions must be in [0, 1], got {fr}')
        object.__setattr__(self, 'start_fractions', fr)
        for name in ('publish_rate', 'execution_timeout'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v > 0):
                raise ConfigError(f'closed_loop {name} must be a number > 0, got {v!r}')
            object.__setattr__(self, name, float(v))
        rt = self.replan_time
        if rt != 'measured' and (isinstance(rt, bool) or not isinstance(rt, (int, float))
                                 or not (math.isfinite(rt) and rt >= 0)):
            raise ConfigError("closed_loop replan_time must be a number of seconds >= 0 or "
                              f"'measured', got {rt!r}")
        mv = self.max_velocity
        if mv is not None and (isinstance(mv, bool) or not isinstance(mv, (int, float))
                               or not (math.isfinite(mv) and mv > 0)):
            raise ConfigError(f'closed_loop max_velocity must be null or a number > 0 rad/s, '
                              f'got {mv!r}')
        for name, known in (('tasks', None), ('modes', MODES)):
            v = getattr(self, name)
            if isinstance(v, str) or not isinstance(v, (list, tuple)) or not v or not all(
                    isinstance(x, str) and x for x in v) or len(set(v)) != len(v):
                raise ConfigError(f'closed_loop {name} must be a non-empty list of distinct '
                                  f'names, got {v!r}')
            bad = [x for x in v if known is not None and x not in known]
            if bad:
                raise ConfigError(f'closed_loop modes: unknown mode(s) {", ".join(bad)} '
                                  f'(known: {", ".join(MODES)})')
            object.__setattr__(self, name, tuple(v))
        self.live_options()
        self.monitor_options()
        self.ssm_options()

    @property
    def task(self) -> str:
        """Return the first of ``tasks`` (the old single closed-loop task)."""
        return self.tasks[0]

    def ssm_options(self, enabled: bool = True) -> SsmOptions:
        """Return the speed and separation monitor's options (the ``ssm`` modes: enabled)."""
        return SsmOptions(enabled=enabled, reaction_time=self.ssm_reaction_time,
                          headroom=self.ssm_headroom, human_speed=self.ssm_human_speed,
                          approach_floor=self.ssm_approach_floor,
                          approach_acceleration=self.ssm_approach_acceleration,
                          plan_selection=self.ssm_plan_selection)

    def live_options(self, max_velocity=math.pi, max_acceleration=5.0) -> LiveHumanOptions:
        """
        Return the live human layer's options for an arm with these joint limits.

        ``max_velocity`` (rad/s) and ``max_acceleration`` (rad/s^2), scalars or per joint:
        the longest brake in the horizon (:func:`protective_horizon`, as ``stomp_planner``).
        """
        horizon = protective_horizon(self.prediction_horizon, self.lead_time, max_velocity,
                                     max_acceleration)
        return LiveHumanOptions(self.separation_distance, horizon, self.staleness_timeout,
                                self.max_human_speed, self.speed_window)

    def monitor_options(self) -> MonitorOptions:
        """Return the monitor's options."""
        return MonitorOptions(lead_time=self.lead_time, check_step=self.check_step,
                              replan_budget=self.replan_budget,
                              resume_margin=self.resume_margin,
                              goal_tolerance=self.goal_tolerance, retreat=self.retreat)

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any] | None) -> 'ClosedLoopOptions':
        """Build from the ``closed_loop:`` mapping; unknown keys are a ConfigError."""
        cfg = dict(cfg or {})
        replaced = sorted({'ssm', 'map_timing'} & set(cfg))
        if replaced:
            raise ConfigError(f'closed_loop: {", ".join(replaced)} were replaced by modes '
                              f'(a list of {", ".join(MODES)}; ssm: true is mode ssm, '
                              'map_timing: true mode ssm_map)')
        if 'task' in cfg:
            if 'tasks' in cfg:
                raise ConfigError('closed_loop: give tasks (a list), not task as well')
            _LOG.warning('closed_loop task is deprecated: use tasks: [%s]', cfg['task'])
            cfg['tasks'] = [cfg.pop('task')]
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ConfigError(f'closed_loop: unknown option(s) {", ".join(unknown)} '
                              f'(known: {", ".join(sorted(known))})')
        if 'start_fractions' in cfg and not isinstance(cfg['start_fractions'], (list, tuple)):
            raise ConfigError('closed_loop start_fractions must be a list of numbers, got '
                              f'{cfg["start_fractions"]!r}')
        return cls(**cfg)

    def to_dict(self) -> dict:
        """Plain mapping (YAML / JSON)."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in ('start_fractions', 'tasks', 'modes'):
            out[k] = list(out[k])
        return out


@dataclass(frozen=True, eq=False)
class Scenario:
    """One human trial and where the robot starts in it (s from the trial start)."""

    kind: str                      # 'heldout' or 'reach'
    trial: HumanTrial
    start: float
    reach: Mapping[str, Any] | None = None
    task: str = ''                 # threading task of the map and the plan


@dataclass(frozen=True, eq=False)
class ClosedLoopRun:
    """
    One closed-loop run (times s from the robot's start; separations m).

    ``times``/``separation``: the ground-truth separation at every joint-state instant;
    ``states``: the executed joint positions there (rad). ``duration``: the undisturbed
    duration, the executed trajectory's own in this mode; ``failure``: the supervisor's
    failure code ('' when it succeeded or in mode ``none``); ``halts``: protective stops
    (the arm braked to rest); ``reduced_speed_s``, ``least_fraction``, ``sp_violations``,
    ``slowdowns``, ``speedups``, ``appeared``: the supervisor's ``execution`` and ``counts``
    (``appeared``: the ``appeared_within_sp`` record, a body first seen within S_p, or None);
    None in mode ``none``. ``wall_s``: the run's wall time.
    """

    method: str
    scenario: str
    trial: str
    mode: str
    start_offset: float
    reached: bool
    completion_time: float
    min_separation: float
    time_of_min: float
    min_separation_moving: float
    replans: int
    pauses: int
    resumes: int
    outcome: str
    events: tuple[dict, ...] = ()
    plan_times_ms: tuple[float, ...] = ()
    rejected: int = 0
    separation_distance: float = 0.15
    task: str = ''
    duration: float = math.nan
    failure: str = ''
    halts: int | None = None
    reduced_speed_s: float | None = None
    least_fraction: float | None = None
    sp_violations: int | None = None
    slowdowns: int | None = None
    speedups: int | None = None
    appeared: Mapping[str, Any] | None = None
    wall_s: float = math.nan
    times: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    separation: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    states: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)), repr=False)

    @property
    def monitor(self) -> bool:
        """Return True when a monitor watched the run (every mode but ``none``)."""
        return self.mode != 'none'

    @property
    def stretch(self) -> float:
        """Completion time over the undisturbed duration (NaN when not reached)."""
        if not self.reached or not (self.duration > 0):
            return math.nan
        return self.completion_time / self.duration

    @property
    def moving_within_c(self) -> bool:
        """Return True when the moving arm came within the separation distance (ground truth)."""
        return self.min_separation_moving < self.separation_distance

    @property
    def intervened(self) -> bool:
        """Return True when the run needed a replan or a stop."""
        return self.replans > 0 or self.pauses > 0

    @property
    def success(self) -> bool:
        """Goal reached and the separation never below the separation distance."""
        return self.reached and self.min_separation >= self.separation_distance

    def to_dict(self) -> dict:
        """JSON-friendly mapping (without the time series)."""
        return {'method': self.method, 'mode': self.mode, 'task': self.task,
                'scenario': self.scenario, 'trial': self.trial,
                'monitor': self.monitor, 'start_offset_s': round(self.start_offset, 3),
                'reached': self.reached, 'success': self.success,
                'completion_time_s': _num(self.completion_time),
                'duration_s': _num(self.duration), 'stretch': _num(self.stretch),
                'failure': self.failure, 'halts': self.halts,
                'reduced_speed_s': self.reduced_speed_s,
                'least_fraction': self.least_fraction, 'sp_violations': self.sp_violations,
                'slowdowns': self.slowdowns, 'speedups': self.speedups,
                'appeared_within_sp': dict(self.appeared) if self.appeared else None,
                'moving_within_c': self.moving_within_c,
                'wall_s': _num(self.wall_s),
                'min_separation_m': _num(self.min_separation),
                'time_of_min_s': _num(self.time_of_min),
                'min_separation_moving_m': _num(self.min_separation_moving),
                'replans': self.replans, 'pauses': self.pauses, 'resumes': self.resumes,
                'outcome': self.outcome,
                'rejected_by_controller': self.rejected,
                'plan_times_ms': [round(x, 1) for x in self.plan_times_ms],
                'events': list(self.events)}


def _num(x: float) -> float | None:
    return round(float(x), 4) if x is not None and math.isfinite(x) else None


class _Clock:
    def __init__(self, t: float) -> None:
        self.now = float(t)


class _World:
    """The simulated cell: the controller core, the live layer and the replayed frames."""

    def __init__(self, trial: HumanTrial, start: float, q0: np.ndarray, rate: float,
                 live: LiveHumanOptions, body_model) -> None:
        self.clock = _Clock(start)
        self.frames = skeleton_frames(trial)
        self.fi = 0
        self.humans = LiveHumans(live, body_model)
        self.executor = TrajectoryExecutor(q0, ExecutionOptions(), now_ns=_ns(start))
        self.dt = 1.0 / rate
        self.start = start
        self.k = 0                        # next joint-state tick
        self.js: tuple[np.ndarray, float] = (np.asarray(q0, float), start)
        self.log_t: list[float] = []
        self.log_q: list[np.ndarray] = []
        self.rejected = 0
        self.version = None
        self._take_frames(start)

    def _take_frames(self, t: float) -> bool:
        took = False
        while self.fi < len(self.frames) and self.frames[self.fi][0] <= t:
            ft, bodies = self.frames[self.fi]
            self.humans.update(bodies, ft, ft)
            self.fi += 1
            took = True
        return took

    def next_time(self) -> float:
        tick = self.start + self.k * self.dt
        if self.fi < len(self.frames):
            return min(tick, self.frames[self.fi][0])
        return tick

    def advance_to(self, t: float) -> None:
        """Apply every frame and joint-state tick up to ``t`` (s); the clock is then ``t``."""
        t = max(t, self.clock.now)
        while True:
            tick = self.start + self.k * self.dt
            frame = self.frames[self.fi][0] if self.fi < len(self.frames) else math.inf
            if min(tick, frame) > t + 1e-12:
                break
            if frame <= tick:
                self._take_frames(frame)
            else:
                self.executor.advance(_ns(tick), 1.0)
                q = self.executor.positions
                self.js = (q, tick)
                self.log_t.append(tick)
                self.log_q.append(q)
                self.k += 1
        self.clock.now = t
        self.executor.advance(_ns(t), 1.0)

    def capsules(self):
        self.humans.prune(self.clock.now)
        return self.humans.capsules()

    def send(self, traj, stamp_ns: int | None) -> list[str]:
        now = _ns(self.clock.now)
        self.executor.advance(now, 1.0)
        data = JointTrajectoryData(traj.times, traj.positions, traj.velocities,
                                   traj.accelerations, start_ns=stamp_ns or 0)
        try:
            self.executor.accept(self.executor.prepare(data, now))
        except TrajectoryRejected as exc:
            self.executor.reject(exc.reason, str(exc))
            self.rejected += 1
            return [str(exc)]
        return []


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def skeleton_frames(trial: HumanTrial) -> list[tuple[float, dict[int, np.ndarray]]]:
    """Return the trial's skeleton frames in time order: (time s, {body id: (32, 3) joints, m})."""
    by_time: dict[int, dict[int, np.ndarray]] = {}
    for track in trial.tracks:
        if track.skeletons is None:
            raise ConfigError(f'{trial.name}: the trial keeps no skeletons to replay')
        for t, sk in zip(track.times, track.skeletons):
            by_time.setdefault(int(round(t * 1e9)), {})[track.body_id] = sk
    return [(k * 1e-9, by_time[k]) for k in sorted(by_time)]


def ground_truth_separation(trial: HumanTrial, times: np.ndarray, states: np.ndarray, robot,
                            chunk: int = 256) -> np.ndarray:
    """Return the separation (m) of the robot's spheres at ``states``, bodies at ``times``."""
    out = np.empty(len(times))
    for lo in range(0, len(times), chunk):
        t = np.asarray(times[lo:lo + chunk], dtype=float)
        a, b, r = trial.capsules_at(t)
        pts = robot.sample_points(np.asarray(states[lo:lo + chunk], dtype=float))
        out[lo:lo + chunk] = sphere_capsule_distance(pts, robot.point_radii, a, b, r)
    return out


def simulate(scenario: Scenario, trajectory, goal_q: np.ndarray, planner, method: str,
             cost_map, mode: str | bool, options: ClosedLoopOptions, body_model=None,
             max_time: float = 120.0) -> ClosedLoopRun:
    """
    Execute ``trajectory`` (planned from the arm's start) while ``scenario`` replays.

    ``planner``: the :class:`~hacoll_ros.core.planning.planner.Planner` of the replans (method
    ``method`` on ``cost_map``, the live bodies as constraint); for mode ``ssm_map`` one with
    ``map_timing`` on for ``method`` (a ConfigError otherwise). ``mode``: one of
    :data:`MODES` (a bool: True = ``'stop'``, False = ``'none'``). In the ssm modes the path of
    ``trajectory`` is timed again by ``planner`` with ``ssm_headroom`` of its acceleration
    limit (and with its map speed bound in ``ssm_map``; the replans too). ``max_time``: s of
    simulated time after which a run is cut off (a failure, as a timeout).
    """
    wall0 = time.perf_counter()
    mode = mode_of(mode)
    monitor = mode != 'none'
    robot = planner.robot
    opts = options.monitor_options()
    ssm = options.ssm_options(mode in SSM_MODES)
    vmax, amax = planner.timing.limits(robot.dof)
    if mode == 'ssm_map' and not planner.options.map_timing.applies_to(method):
        raise ConfigError(f'closed loop mode ssm_map: the planner has no map_timing for '
                          f'{method} (planner map_timing enabled, methods)')
    if ssm.enabled:
        # a monitored plan keeps acceleration headroom to slow along its path: the same
        # path, timed again (the replans' planner too), with the map's speed bound when the
        # planner has map_timing (mode ssm_map)
        timing = dataclasses.replace(planner.timing, max_acceleration=tuple(
            (ssm.headroom * amax).tolist()))
        planner = planner.with_timing(timing)
        timed = planner.time_path(trajectory.positions, method, cost_map)
        trajectory = timed if timed is not None else time_parameterize(
            trajectory.positions, timing, trajectory.joint_names,
            planner.speed_bound(method, cost_map))
    world = _World(scenario.trial, scenario.start, trajectory.positions[0],
                   options.publish_rate, options.live_options(vmax, amax), body_model)
    clock = world.clock
    limits = (vmax, amax, robot.limits.lower, robot.limits.upper)
    goal_q = np.asarray(goal_q, dtype=float)
    plan_ms: list[float] = []
    events: list[dict] = []
    n_plans = [0]

    def plan(q_start, q_goal, constraint, budget):
        t0 = time.perf_counter()
        n_plans[0] += 1
        result = planner.plan(q_start, q_goal, method=method, cost_map=cost_map,
                              rng=np.random.default_rng([options.seed, n_plans[0]]),
                              constraint=constraint)
        wall = time.perf_counter() - t0
        plan_ms.append(1e3 * wall)
        if options.replan_time != 'measured':
            latency = float(options.replan_time)
        elif budget is not None and wall > budget:
            # the node cancels the planner at its budget: canceled, that much later
            latency = budget
            result = PlanResult(STATUS_CANCELED, f'canceled at the budget {1e3 * budget:.0f} ms '
                                f'(the plan took {1e3 * wall:.0f} ms)', 'canceled')
        else:
            latency = wall
        world.advance_to(clock.now + latency)     # the arm and the bodies move on meanwhile
        return result

    def event(state, reason, separation, margin, trigger):
        events.append({'state': state, 'time_s': round(clock.now - scenario.start, 3),
                       'reason': reason, 'separation': _num(separation),
                       'margin': _num(margin)})

    problems = world.send(trajectory, None)
    if problems:
        raise ConfigError(f'the planned trajectory was refused: {problems[0]}')
    sup = None
    if monitor:
        sup = ExecutionSupervisor(
            trajectory, goal_q, robot, limits, opts, options.execution_timeout,
            clock=lambda: clock.now, stamp_ns=lambda: _ns(clock.now), plan=plan,
            send=world.send, capsules=world.capsules,
            trajectory_valid=planner.trajectory_valid, event=event,
            separation_distance=options.separation_distance, ssm=ssm)
    end = scenario.start + max_time
    deadline = scenario.start + trajectory.duration + options.execution_timeout
    reached, outcome, failure = False, '', ''
    while True:
        t = world.next_time()
        if t > end:
            failure = 'cut_off'
            outcome = f'cut off after {max_time:g} s of simulated time'
            break
        world.advance_to(t)
        if sup is not None:
            res = sup.step(world.js[0], world.js[1], world.humans.version)
            if res is not None:
                # a separation_violated / appeared_within_sp arrival reached the goal; the
                # success below is judged on the ground-truth separation, not on what the
                # monitor saw
                reached = res.state == SUCCEEDED or res.failure in ARRIVAL_FAILURES
                failure = res.failure
                outcome = res.state if res.state == SUCCEEDED else f'{res.failure}: {res.reason}'
                break
        else:
            q = world.js[0]
            if not world.executor.busy and float(np.max(np.abs(q - goal_q))) \
                    <= opts.goal_tolerance:
                reached, outcome = True, SUCCEEDED
                break
            if clock.now > deadline:
                failure = 'execution_timeout'
                outcome = 'execution_timeout: the arm did not reach the goal'
                break
    times = np.asarray(world.log_t)
    states = np.asarray(world.log_q)
    sep = ground_truth_separation(scenario.trial, times, states, robot)
    i = int(np.argmin(sep)) if len(sep) else 0
    moving = np.zeros(len(times), dtype=bool)
    if len(times) > 1:      # a joint moved since the previous or to the next joint state
        step = np.abs(np.diff(states, axis=0)).max(axis=1) > MOVING_STEP
        moving[1:] |= step
        moving[:-1] |= step
    ex = sup.execution if sup else {}
    counts = sup.counts if sup else {}
    ssm_count = (lambda key: counts.get(key, 0)) if ssm.enabled else (lambda key: None)
    return ClosedLoopRun(
        method=method, scenario=scenario.kind, trial=scenario.trial.name, mode=mode,
        start_offset=scenario.start, reached=reached,
        completion_time=(world.js[1] - scenario.start) if reached else math.nan,
        min_separation=float(sep[i]) if len(sep) else math.inf,
        time_of_min=float(times[i] - scenario.start) if len(sep) else math.nan,
        min_separation_moving=float(sep[moving].min()) if moving.any() else math.inf,
        replans=sup.execution['replans'] if sup else 0,
        pauses=sup.execution['pauses'] if sup else 0,
        resumes=sup.counts.get('resumes', 0) if sup else 0, outcome=outcome,
        events=tuple(events), plan_times_ms=tuple(plan_ms), rejected=world.rejected,
        separation_distance=options.separation_distance, task=scenario.task,
        duration=float(trajectory.duration), failure=failure,
        halts=counts.get('stops', 0) if sup else None,
        reduced_speed_s=ex.get('reduced_speed_s') if sup else None,
        least_fraction=ex.get('least_fraction') if sup else None,
        sp_violations=ssm_count('sp_violations'), slowdowns=ssm_count('slowdowns'),
        speedups=ssm_count('speedups'), appeared=ex.get('appeared_within_sp'),
        wall_s=time.perf_counter() - wall0, times=times - scenario.start,
        separation=sep, states=states)


# -- the experiment ----------------------------------------------------------------------------

@dataclass(frozen=True)
class ClosedLoopSummary:
    """
    Per method and mode over the runs of one scenario kind (or all).

    Times s, separations m; means over the reached runs where so marked; counts are runs
    unless named otherwise (``halts``, ``sp_violations``: totals over the runs). The ssm-only
    and monitor-only fields are NaN where they do not apply (``sp_violations`` outside the ssm
    modes, the supervisor's in mode ``none``).
    """

    method: str
    mode: str
    runs: int
    min_separation: float           # m, least over the runs
    mean_min_separation: float      # m
    min_separation_moving: float    # m, least over the instants the arm moves
    intervention_share: float       # runs with a replan or a stop
    replan_share: float
    stop_share: float
    completion_time: float          # s, mean over the reached runs
    reached_share: float
    success_share: float
    completion_median: float = math.nan      # s, median over the reached runs
    duration: float = math.nan               # s, mean undisturbed duration
    stretch: float = math.nan                # mean completion / duration (reached runs)
    stretch_median: float = math.nan
    delay: float = math.nan                  # s, mean completion - duration (reached runs)
    mean_min_separation_moving: float = math.nan
    reduced_speed_s: float = math.nan        # s, mean time at reduced speed
    halts: float = math.nan                  # protective stops, total
    halt_share: float = math.nan             # runs with a protective stop
    sp_violations: float = math.nan          # total
    sp_violation_runs: float = math.nan      # runs with one
    moving_within_c: int = 0                 # runs where the moving arm came within C
    separation_violated: int = 0             # the supervisor's outcome
    appeared_within_sp: int = 0              # the supervisor's outcome
    appeared_seen: int = 0                   # runs where a body first appeared within S_p
    timeouts: int = 0                        # not reached (execution_timeout, cut off)

    @property
    def monitor(self) -> bool:
        """Return True for a monitored mode (every mode but ``none``)."""
        return self.mode != 'none'

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        out = {k: (_num(v) if isinstance(v, float) else v) for k, v in self.__dict__.items()}
        out['monitor'] = self.monitor
        return out


def summarize(runs: Sequence[ClosedLoopRun], method: str, mode: str | bool) -> ClosedLoopSummary:
    """Summary of the ``runs`` of ``method`` in ``mode`` (a bool: True = ``'stop'``)."""
    mode = mode_of(mode)
    rs = [r for r in runs if r.method == method and r.mode == mode]
    n = len(rs)
    nan = math.nan
    if n == 0:
        return ClosedLoopSummary(method, mode, 0, nan, nan, nan, nan, nan, nan, nan, nan,
                                 nan)
    done = [r for r in rs if r.reached]
    sup = [r for r in rs if r.halts is not None]
    ssm = [r for r in rs if r.sp_violations is not None]

    def mean(xs):
        xs = [x for x in xs if x is not None and math.isfinite(x)]
        return float(np.mean(xs)) if xs else nan

    def median(xs):
        xs = [x for x in xs if x is not None and math.isfinite(x)]
        return float(np.median(xs)) if xs else nan

    return ClosedLoopSummary(
        method, mode, n, float(min(r.min_separation for r in rs)),
        float(np.mean([r.min_separation for r in rs])),
        float(min(r.min_separation_moving for r in rs)),
        sum(r.intervened for r in rs) / n, sum(r.replans > 0 for r in rs) / n,
        sum(r.pauses > 0 for r in rs) / n,
        mean([r.completion_time for r in done]), len(done) / n, sum(r.success for r in rs) / n,
        completion_median=median([r.completion_time for r in done]),
        duration=mean([r.duration for r in rs]), stretch=mean([r.stretch for r in done]),
        stretch_median=median([r.stretch for r in done]),
        delay=mean([r.completion_time - r.duration for r in done]),
        mean_min_separation_moving=mean([min(r.min_separation_moving, 10.0) for r in rs]),
        reduced_speed_s=mean([r.reduced_speed_s for r in sup]) if sup else nan,
        halts=float(sum(r.halts for r in sup)) if sup else nan,
        halt_share=sum(r.halts > 0 for r in sup) / len(sup) if sup else nan,
        sp_violations=float(sum(r.sp_violations for r in ssm)) if ssm else nan,
        sp_violation_runs=float(sum(r.sp_violations > 0 for r in ssm)) if ssm else nan,
        moving_within_c=sum(r.moving_within_c for r in rs),
        separation_violated=sum(r.failure == 'separation_violated' for r in rs),
        appeared_within_sp=sum(r.failure == 'appeared_within_sp' for r in rs),
        appeared_seen=sum(r.appeared is not None for r in rs),
        timeouts=n - len(done))


def scenario_key(run: ClosedLoopRun) -> tuple:
    """Return what identifies a run's scenario across modes (task, trial, start)."""
    return (run.task, run.scenario, run.trial, round(run.start_offset, 6))


def paired(runs: Sequence[ClosedLoopRun], method: str, mode: str, base: str,
           tie: float = 0.05) -> dict:
    """
    Compare ``mode`` with ``base`` on the same scenarios of ``method`` (paired runs).

    Over the scenarios both reached: the median and mean of the completion-time difference
    (mode - base, s) and ratio, how many were faster / slower by more than ``tie`` s, and the
    same for the undisturbed durations; plus the scenarios only one of them reached.
    """
    a = {scenario_key(r): r for r in runs if r.method == method and r.mode == mode}
    b = {scenario_key(r): r for r in runs if r.method == method and r.mode == base}
    keys = sorted(set(a) & set(b))
    both = [k for k in keys if a[k].reached and b[k].reached]
    diff = np.array([a[k].completion_time - b[k].completion_time for k in both])
    ratio = np.array([a[k].completion_time / b[k].completion_time for k in both])
    dur = np.array([a[k].duration - b[k].duration for k in keys])
    return {'method': method, 'mode': mode, 'base': base, 'scenarios': len(keys),
            'both_reached': len(both),
            'only_mode_reached': sum(a[k].reached and not b[k].reached for k in keys),
            'only_base_reached': sum(b[k].reached and not a[k].reached for k in keys),
            'completion_diff_median_s': _num(float(np.median(diff))) if len(diff) else None,
            'completion_diff_mean_s': _num(float(np.mean(diff))) if len(diff) else None,
            'completion_ratio_median': _num(float(np.median(ratio))) if len(ratio) else None,
            'faster': int(np.sum(diff < -tie)), 'slower': int(np.sum(diff > tie)),
            'tied': int(np.sum(np.abs(diff) <= tie)),
            'duration_diff_mean_s': _num(float(np.mean(dur))) if len(dur) else None,
            'halts_mode': sum(a[k].halts or 0 for k in keys),
            'halts_base': sum(b[k].halts or 0 for k in keys)}


#: The paired comparisons reported (mode, base): what each step of monitoring changes.
PAIRS = (('stop', 'none'), ('ssm', 'stop'), ('ssm_map', 'ssm'), ('ssm_map', 'stop'))


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """All closed-loop runs with their summaries and the wall time (s)."""

    options: ClosedLoopOptions
    methods: tuple[str, ...]
    runs: tuple[ClosedLoopRun, ...]
    seconds: float
    scenarios: tuple[dict, ...] = ()

    @property
    def modes(self) -> tuple[str, ...]:
        """Return the modes that ran, in :data:`MODES` order."""
        present = {r.mode for r in self.runs} | set(self.options.modes)
        return tuple(m for m in MODES if m in present)

    def summaries(self, kind: str | None = None) -> list[ClosedLoopSummary]:
        """Summaries per method and mode (:data:`MODES` order), over ``kind`` or every run."""
        runs = [r for r in self.runs if kind is None or r.scenario == kind]
        return [summarize(runs, m, mode) for m in self.methods for mode in self.modes]

    def comparisons(self) -> list[dict]:
        """Return the :data:`PAIRS` per method whose modes both ran (:func:`paired`)."""
        return [paired(self.runs, m, a, b) for m in self.methods for a, b in PAIRS
                if a in self.modes and b in self.modes]

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        kinds = sorted({r.scenario for r in self.runs})
        return {'options': self.options.to_dict(), 'seconds': round(self.seconds, 2),
                'replan_time': self.options.replan_time, 'modes': list(self.modes),
                'scenarios': list(self.scenarios),
                'summary': [s.to_dict() for s in self.summaries()],
                'summary_by_scenario': {k: [s.to_dict() for s in self.summaries(k)]
                                        for k in kinds},
                'paired': self.comparisons(),
                'runs': [r.to_dict() for r in self.runs]}


def reach_entries(root: str | Path | None = None) -> list[tuple[Path, dict]]:
    """Trials of the bundled reach scenario with their ``reach`` entry of ``index.yaml``."""
    import yaml
    from hacoll_ros.sim.human_demos import trial_bags
    try:
        bags = trial_bags(REACH, root)
    except ConfigError as exc:
        raise ConfigError(f'{exc} (the closed loop replays the reach scenario: set '
                          'closed_loop reach_trials: 0 to run without it)') from None
    index_path = bags[0].parent.parent / 'index.yaml' if bags else None
    index = {}
    if index_path is not None and index_path.exists():
        data = yaml.safe_load(index_path.read_text(encoding='utf-8')) or {}
        index = {e['path']: e for e in (data.get('tasks', {}).get(REACH) or [])}
    out = []
    for bag in bags:
        entry = index.get(f'{REACH}/{bag.name}')
        if entry is None or 'reach' not in entry:
            raise ConfigError(f'{bag}: no reach entry in {index_path} (regenerate the reach '
                              'bags: python -m hacoll_ros.sim.human_demos)')
        out.append((bag, entry['reach']))
    return out


def reach_start(trajectory, robot, reach: Mapping[str, Any]) -> float:
    """
    Robot start (s into the trial) at which the planned motion meets the hand at the target.

    The instant of the motion nearest the target (the end effector, sampled every 10 ms) is
    placed at ``arrive_s``, when the hand arrives there: the reach starts while the arm moves
    (mid-motion) and, without monitoring, the arm passes through the hand. Never before the
    trial start.
    """
    t = np.linspace(0.0, trajectory.duration, max(2, int(trajectory.duration / 0.01) + 1))
    ee = robot.ee_position(trajectory.sample(t)[0])
    target = np.asarray(reach['target_world'], dtype=float)
    t_near = float(t[int(np.argmin(np.linalg.norm(ee - target, axis=1)))])
    return max(0.0, float(reach['arrive_s']) - t_near)


def campaign(options: ClosedLoopOptions, plans: Mapping[str, Mapping[str, Any]],
             heldout: Mapping[str, Sequence[HumanTrial]],
             reach: Sequence[tuple[HumanTrial, Mapping[str, Any]]], robot) -> list[tuple]:
    """
    Return the runs' (task, method, scenario) in order: every task x method x scenario.

    A task's scenarios: its last ``heldout_trials`` held-out trials at every start fraction,
    then the first ``reach_trials`` reach trials (started by :func:`reach_start` on that
    method's plan). ``plans``: task -> method -> trajectory.
    """
    out = []
    for task, by_method in plans.items():
        trials = list(heldout.get(task, ()))
        held = trials[-options.heldout_trials:] if options.heldout_trials else []
        for method, traj in by_method.items():
            scenarios = [Scenario('heldout', tr, f * tr.duration, task=task)
                         for tr in held for f in options.start_fractions]
            scenarios += [Scenario(REACH, tr, reach_start(traj, robot, r), r, task=task)
                          for tr, r in reach[:options.reach_trials]]
            out += [(task, method, sc) for sc in scenarios]
    return out


def run_closed_loop(options: ClosedLoopOptions, planner, cost_maps: Mapping[str, Any],
                    plans: Mapping[str, Mapping[str, Any]], goal_q: np.ndarray,
                    heldout: Mapping[str, Sequence[HumanTrial]],
                    reach: Sequence[tuple[HumanTrial, Mapping[str, Any]]], body_model=None,
                    progress=None, map_planner=None) -> ClosedLoopResult:
    """
    Every task x method x scenario x mode (:func:`campaign`, ``options.modes``).

    ``cost_maps``: task -> the map its plans and replans use; ``plans``: task -> method -> the
    trajectory it planned for the task (the same path runs in every mode); ``heldout``: task ->
    its held-out trials (the last ``options.heldout_trials`` are used); ``reach``: reach trials
    with their index entries. ``planner``: the replans' planner; ``map_planner``: the same
    with ``map_timing`` on for every method (needed for mode ``ssm_map``).
    ``progress(detail)`` is called after each run.
    """
    if 'ssm_map' in options.modes and map_planner is None:
        raise ConfigError('closed loop mode ssm_map needs a planner with map_timing '
                          '(map_planner)')
    t0 = time.perf_counter()
    runs: list[ClosedLoopRun] = []
    info: list[dict] = []
    methods: list[str] = []
    for task, method, sc in campaign(options, plans, heldout, reach, planner.robot):
        if method not in methods:
            methods.append(method)
        traj = plans[task][method]
        for mode in options.modes:
            run = simulate(sc, traj, goal_q, map_planner if mode == 'ssm_map' else planner,
                           method, cost_maps[task], mode, options, body_model)
            runs.append(run)
            if progress is not None:
                progress(f'{method} {sc.trial.name} {mode}')
        info.append({'task': task, 'method': method, 'kind': sc.kind, 'trial': sc.trial.name,
                     'start_offset_s': round(sc.start, 3)})
    return ClosedLoopResult(options, tuple(methods), tuple(runs), time.perf_counter() - t0,
                            tuple(info))
