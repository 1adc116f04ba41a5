"""
The experiment closed loop: humans replayed while the arm executes, monitoring on and off.

In process, no DDS, simulated time. One *run* is a human trial (a held-out trial of the map's
task, or a trial of the bundled reach scenario ``bags/reach``) replayed as skeleton frames at
their recorded times while the arm executes a planned trajectory in the mock controller's core
(:class:`hacoll_ros.core.jtc_execution.TrajectoryExecutor`, joint states every
1 / ``publish_rate`` s):

- **monitoring off**: the trajectory runs as planned (the paper's open loop);
- **monitoring on**: every skeleton frame and joint state goes through
  :class:`hacoll_ros.core.execution_supervisor.ExecutionSupervisor`, the decision flow of
  ``stomp_planner`` (check per skeleton frame, replan from the join and splice, stop when no
  safe plan, resume), against the live layer
  (:class:`hacoll_ros.core.layers.live_human.LiveHumans`) fed with the same frames.

The live bodies' protective distance is the node's: C + v_h H with H =
:func:`~hacoll_ros.core.monitor.protective_horizon` (``prediction_horizon`` + ``lead_time`` +
the longest brake at the plans' joint limits + 0.2 s).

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
success = the goal reached and the separation never below ``separation_distance``.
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
from hacoll_ros.core.execution_supervisor import ExecutionSupervisor, SUCCEEDED
from hacoll_ros.core.jtc_execution import (ExecutionOptions, JointTrajectoryData,
                                           TrajectoryExecutor, TrajectoryRejected)
from hacoll_ros.core.layers.live_human import LiveHumanOptions, LiveHumans
from hacoll_ros.core.monitor import MonitorOptions, protective_horizon
from hacoll_ros.core.planner import PlanResult, STATUS_CANCELED
from hacoll_ros.core.ssm import SsmOptions
from hacoll_ros.core.timing import time_parameterize
from hacoll_ros.evaluation.human_replay import HumanTrial, sphere_capsule_distance

_LOG = logging.getLogger(__name__)

#: Scenario name of the bundled reach bags.
REACH = 'reach'
#: rad between two joint states above which the arm counts as moving (ISO/TS 15066 speed and
#: separation monitoring asks for a stopped arm, not for a gap, once a person is that close).
MOVING_STEP = 1e-5


@dataclass(frozen=True)
class ClosedLoopOptions:
    """
    Options of the closed-loop experiment (``closed_loop:`` of config/evaluation.yaml).

    Parameters
    ----------
    enabled
        Run it as part of ``hacoll evaluate`` (``--closed-loop`` / ``--no-closed-loop``).
    task
        Threading task whose map, planned trajectories and held-out trials are used.
    heldout_trials
        How many of the task's held-out trials are replayed (the last ones), >= 0.
    start_fractions
        Robot start offsets into a held-out trial, fractions of its duration.
    reach_trials
        How many trials of ``bags/reach`` are replayed (>= 0); the robot starts so that the
        planned motion passes the reach target when the hand arrives there
        (:func:`reach_start`).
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
    ssm
        True: speed and separation monitoring (:mod:`hacoll_ros.core.ssm`: the motion is
        slowed along its path, stopped only when no speed keeps S_p; its plans timed with
        ``ssm_headroom`` of the acceleration limit); False: the stop-only monitor.
    ssm_reaction_time, ssm_headroom
        :class:`~hacoll_ros.core.ssm.SsmOptions` ``reaction_time`` (T_r, s) and
        ``headroom``.
    map_timing
        True: the closed loop's plans and replans are timed with the human-aware timing from
        the map (the planner options' ``map_timing`` values, switched on for every method;
        :mod:`hacoll_ros.core.map_timing`), e.g. for a "speed-scaled SSM + map-aware timing"
        mode; default False (the planner options as given).

    """

    enabled: bool = True
    task: str = 'short'
    heldout_trials: int = 1
    start_fractions: tuple[float, ...] = (0.35,)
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
    ssm: bool = False
    ssm_reaction_time: float = 0.2
    ssm_headroom: float = 0.8
    map_timing: bool = False

    def __post_init__(self) -> None:
        for name in ('enabled', 'map_timing', 'ssm'):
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
        if not isinstance(self.task, str) or not self.task:
            raise ConfigError(f'closed_loop task must be a task name, got {self.task!r}')
        self.live_options()
        self.monitor_options()
        self.ssm_options()

    def ssm_options(self) -> SsmOptions:
        """Return the speed and separation monitor's options (``enabled`` = ``ssm``)."""
        return SsmOptions(enabled=self.ssm, reaction_time=self.ssm_reaction_time,
                          headroom=self.ssm_headroom)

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
        out['start_fractions'] = list(self.start_fractions)
        return out


@dataclass(frozen=True, eq=False)
class Scenario:
    """One human trial and where the robot starts in it (s from the trial start)."""

    kind: str                      # 'heldout' or 'reach'
    trial: HumanTrial
    start: float
    reach: Mapping[str, Any] | None = None


@dataclass(frozen=True, eq=False)
class ClosedLoopRun:
    """
    One closed-loop run (times s from the robot's start; separations m).

    ``times``/``separation``: the ground-truth separation at every joint-state instant;
    ``states``: the executed joint positions there (rad).
    """

    method: str
    scenario: str
    trial: str
    monitor: bool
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
    times: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    separation: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    states: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)), repr=False)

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
        return {'method': self.method, 'scenario': self.scenario, 'trial': self.trial,
                'monitor': self.monitor, 'start_offset_s': round(self.start_offset, 3),
                'reached': self.reached, 'success': self.success,
                'completion_time_s': _num(self.completion_time),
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
             cost_map, monitor: bool, options: ClosedLoopOptions, body_model=None,
             max_time: float = 120.0) -> ClosedLoopRun:
    """
    Execute ``trajectory`` (planned from the arm's start) while ``scenario`` replays.

    ``planner``: the :class:`~hacoll_ros.core.planner.Planner` of the replans (method
    ``method`` on ``cost_map``, the live bodies as constraint). ``max_time``: s of simulated
    time after which a run is cut off (a failure, as a timeout).
    """
    robot = planner.robot
    opts = options.monitor_options()
    ssm = options.ssm_options()
    vmax, amax = planner.timing.limits(robot.dof)
    if monitor and ssm.enabled:
        # a monitored plan keeps acceleration headroom to slow along its path: the same
        # path, timed again (the replans' planner too)
        timing = dataclasses.replace(planner.timing, max_acceleration=tuple(
            (ssm.headroom * amax).tolist()))
        trajectory = time_parameterize(trajectory.positions, timing, trajectory.joint_names)
        planner = planner.with_timing(timing)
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
    reached, outcome = False, ''
    while True:
        t = world.next_time()
        if t > end:
            outcome = f'cut off after {max_time:g} s of simulated time'
            break
        world.advance_to(t)
        if sup is not None:
            res = sup.step(world.js[0], world.js[1], world.humans.version)
            if res is not None:
                # a separation_violated arrival reached the goal; the success below is
                # judged on the ground-truth separation, not on what the monitor saw
                reached = res.state == SUCCEEDED or res.failure == 'separation_violated'
                outcome = res.state if reached else f'{res.failure}: {res.reason}'
                break
        else:
            q = world.js[0]
            if not world.executor.busy and float(np.max(np.abs(q - goal_q))) \
                    <= opts.goal_tolerance:
                reached, outcome = True, SUCCEEDED
                break
            if clock.now > deadline:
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
    return ClosedLoopRun(
        method=method, scenario=scenario.kind, trial=scenario.trial.name, monitor=monitor,
        start_offset=scenario.start, reached=reached,
        completion_time=(world.js[1] - scenario.start) if reached else math.nan,
        min_separation=float(sep[i]) if len(sep) else math.inf,
        time_of_min=float(times[i] - scenario.start) if len(sep) else math.nan,
        min_separation_moving=float(sep[moving].min()) if moving.any() else math.inf,
        replans=sup.execution['replans'] if sup else 0,
        pauses=sup.execution['pauses'] if sup else 0,
        resumes=sup.counts.get('resumes', 0) if sup else 0, outcome=outcome,
        events=tuple(events), plan_times_ms=tuple(plan_ms), rejected=world.rejected,
        separation_distance=options.separation_distance, times=times - scenario.start,
        separation=sep, states=states)


# -- the experiment ----------------------------------------------------------------------------

@dataclass(frozen=True)
class ClosedLoopSummary:
    """Per method and monitoring on/off over the runs of one scenario kind (or all)."""

    method: str
    monitor: bool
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

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        return {k: (_num(v) if isinstance(v, float) else v)
                for k, v in self.__dict__.items()}


def summarize(runs: Sequence[ClosedLoopRun], method: str, monitor: bool) -> ClosedLoopSummary:
    """Summary of the ``runs`` of ``method`` with monitoring ``monitor``."""
    rs = [r for r in runs if r.method == method and r.monitor == monitor]
    n = len(rs)
    if n == 0:
        nan = math.nan
        return ClosedLoopSummary(method, monitor, 0, nan, nan, nan, nan, nan, nan, nan, nan,
                                 nan)
    done = [r.completion_time for r in rs if r.reached]
    return ClosedLoopSummary(
        method, monitor, n, float(min(r.min_separation for r in rs)),
        float(np.mean([r.min_separation for r in rs])),
        float(min(r.min_separation_moving for r in rs)),
        sum(r.intervened for r in rs) / n, sum(r.replans > 0 for r in rs) / n,
        sum(r.pauses > 0 for r in rs) / n,
        float(np.mean(done)) if done else math.nan, sum(r.reached for r in rs) / n,
        sum(r.success for r in rs) / n)


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """All closed-loop runs with their summaries and the wall time (s)."""

    options: ClosedLoopOptions
    methods: tuple[str, ...]
    runs: tuple[ClosedLoopRun, ...]
    seconds: float
    scenarios: tuple[dict, ...] = ()

    def summaries(self, kind: str | None = None) -> list[ClosedLoopSummary]:
        """Summaries per method and monitoring (off first), over ``kind`` or every run."""
        runs = [r for r in self.runs if kind is None or r.scenario == kind]
        return [summarize(runs, m, mon) for m in self.methods for mon in (False, True)]

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        kinds = sorted({r.scenario for r in self.runs})
        return {'options': self.options.to_dict(), 'seconds': round(self.seconds, 2),
                'replan_time': self.options.replan_time, 'scenarios': list(self.scenarios),
                'summary': [s.to_dict() for s in self.summaries()],
                'summary_by_scenario': {k: [s.to_dict() for s in self.summaries(k)]
                                        for k in kinds},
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


def run_closed_loop(options: ClosedLoopOptions, planner, cost_map, plans: Mapping[str, Any],
                    goal_q: np.ndarray, heldout: Sequence[HumanTrial],
                    reach: Sequence[tuple[HumanTrial, Mapping[str, Any]]], body_model=None,
                    progress=None) -> ClosedLoopResult:
    """
    Every scenario x method x monitoring off/on.

    ``plans``: method -> the trajectory it planned for the task (the same one runs with
    monitoring off and on); ``heldout``: the held-out trials (the last
    ``options.heldout_trials`` are used); ``reach``: reach trials with their index entries.
    ``progress(detail)`` is called after each run.
    """
    t0 = time.perf_counter()
    runs: list[ClosedLoopRun] = []
    info: list[dict] = []
    held = list(heldout)[-options.heldout_trials:] if options.heldout_trials else []
    for method, traj in plans.items():
        scenarios = [Scenario('heldout', tr, f * tr.duration)
                     for tr in held for f in options.start_fractions]
        scenarios += [Scenario(REACH, tr, reach_start(traj, planner.robot, r), r)
                      for tr, r in reach[:options.reach_trials]]
        for sc in scenarios:
            for monitor in (False, True):
                run = simulate(sc, traj, goal_q, planner, method, cost_map, monitor, options,
                               body_model)
                runs.append(run)
                if progress is not None:
                    progress(f'{method} {sc.trial.name} monitor {"on" if monitor else "off"}')
            info.append({'method': method, 'kind': sc.kind, 'trial': sc.trial.name,
                         'start_offset_s': round(sc.start, 3)})
    return ClosedLoopResult(options, tuple(plans), tuple(runs), time.perf_counter() - t0,
                            tuple(info))
