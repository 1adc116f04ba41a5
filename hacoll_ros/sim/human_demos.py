"""
Simulated human demonstrations of the paper's two threading tasks, and the bundled bags.

Zhao and Pan (shared/paper, Sec. III-A) record a person threading a short (5 cm) string close
to the robot base and a long (20 cm) string over a larger region, 20 trials per task, and
build the occupancy map H from the recorded skeletons. This module generates such recordings
with a seeded kinematic human (:mod:`hacoll_ros.sim.kinematic_human`):

- the person stands across the table (``human:`` section of ``config/scene.yaml``);
- each trial: idle with the hands resting on the table edge, a reach to the work centre,
  threading cycles (the hands meet, the right hand pulls the string through and comes back,
  sometimes it fetches a part from the side), a retract to rest. Point-to-point hand moves
  follow the minimum-jerk profile of human reaching (Flash and Hogan, J. Neurosci. 1985) with
  durations growing with distance; a small smooth jitter rides on top. The trunk bends as far as
  the hands need, sways a little, the head looks at the hands;
- sensor effects: Gaussian joint noise (larger at the hands), positions quantized to 1/4096 m,
  the first frames of a trial without a tracked body (empty MarkerArray), dropped frames
  (single and in short bursts), a receive latency, and in some trials a second person walking
  by behind the worker;
- output: 30 Hz ``visualization_msgs/MarkerArray`` on ``body_tracking_data`` in the Azure Kinect
  driver's layout (32 SPHERE markers per body, id = body_id * 100 + K4ABT joint index, metres,
  frame_id = the camera frame, lifetime 0.25 s), positions in the camera frame (the inverse of
  the camera extrinsic of ``camera:`` in ``config/scene.yaml``).

Scenario ``reach`` (:data:`SCENARIOS`): the person works as in the short task and, mid-trial at
a seeded, recorded time, reaches across the robot's path: the hand nearer to it leaves the
work, moves (minimum jerk) onto the end-effector path of the scene's ``a_to_b`` straight joint
line (the point of it that is out of the usual work region and nearest to that shoulder), holds
there and goes back to work (:class:`Reach`, :func:`plan_reach`). When it happens is in each
trial's ``reach`` entry of ``bags/index.yaml`` and in the bag's ``custom_data``.

Command line: ``python -m hacoll_ros.sim.human_demos --out bags/`` regenerates ``bags/`` (one
rosbag2 MCAP bag directory per trial, ``bags/<task>/trial_NN/``; see ``bags/README.md``).
The same seed gives byte-identical bags with the same library versions.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.sim.kinematic_human import J, K4ABT_JOINTS, StandingHuman

LOG = logging.getLogger(__name__)

TOPIC = '/body_tracking_data'
MSGTYPE = 'visualization_msgs/msg/MarkerArray'
TASKS = ('short', 'long')
#: Scenarios built on a task of the scene: name -> the task the person works at.
SCENARIOS = {'reach': 'short'}
#: The robot motion whose path the ``reach`` scenario crosses (a task of the scene's ``tasks``).
REACH_ROBOT_TASK = 'a_to_b'
#: Trials of each scenario in the bundled set (kept small: the repository carries them).
SCENARIO_TRIALS = 4
DEFAULT_SEED = 20190520        # the paper's year and ICRA month; any int works
#: 2026-01-01T00:00:00Z: stamps of the generated recordings start here.
BASE_TIME_NS = 1_767_225_600 * 1_000_000_000
MARKER_LIFETIME_NS = 250_000_000
MARKER_SCALE = 0.05
#: RGBA of bodies 1, 2, ... (the driver colours bodies from a palette as well).
BODY_COLORS = ((0.0, 0.6, 1.0, 1.0), (1.0, 0.5, 0.0, 1.0), (0.2, 0.9, 0.2, 1.0))
HAND_JOINTS = tuple(J[n] for n in ('wrist_left', 'hand_left', 'handtip_left', 'thumb_left',
                                   'wrist_right', 'hand_right', 'handtip_right', 'thumb_right'))
TABLE_CLEARANCE = 0.015        # hand joints stay this far above the table top (z = 0), m


@dataclass(frozen=True)
class TaskRegion:
    """Where a threading task is worked (workspace frame, metres, seconds)."""

    name: str
    work_center: tuple[float, float, float]
    work_radius: float
    trial_duration: tuple[float, float]

    def __post_init__(self):
        if len(self.work_center) != 3 or not np.all(np.isfinite(self.work_center)):
            raise ConfigError(f'task {self.name}: work_center must be 3 finite numbers')
        if not (0.01 <= self.work_radius <= 0.5):
            raise ConfigError(f'task {self.name}: work_radius must be in [0.01, 0.5] m')
        lo, hi = self.trial_duration
        if not (2.0 <= lo <= hi <= 600.0):
            raise ConfigError(f'task {self.name}: trial_duration must be 2 <= lo <= hi <= 600 s')


@dataclass(frozen=True)
class DemoOptions:
    """
    Options of the demonstration generator.

    Attributes
    ----------
    rate_hz : float
        Skeleton frame rate (the Azure Kinect body tracker runs at 30 Hz).
    trials : int
        Trials per task (the paper: 20).
    joint_noise : float
        Standard deviation of the per-joint sensor noise, metres (trunk, legs, head).
    hand_noise : float
        The same for wrists, hands, hand tips and thumbs, metres.
    quantum : float
        Positions are rounded to multiples of this, metres (0 = off).
    drop_probability : float
        Probability that a single frame is lost.
    burst_probability : float
        Probability per trial of one burst of 3-8 lost frames.
    untracked_frames : tuple of int
        Range of empty frames at the start of a trial (body not yet tracked).
    latency_ns : tuple of int
        Mean and standard deviation of the receive latency (log time - stamp), nanoseconds.
    passerby_probability : float
        Probability per trial that a second person walks by behind the worker.
    jitter : float
        Amplitude of the smooth hand jitter, metres.

    """

    rate_hz: float = 30.0
    trials: int = 20
    joint_noise: float = 0.003
    hand_noise: float = 0.006
    quantum: float = 1.0 / 4096.0
    drop_probability: float = 0.01
    burst_probability: float = 0.3
    untracked_frames: tuple[int, int] = (2, 8)
    latency_ns: tuple[int, int] = (25_000_000, 3_000_000)
    passerby_probability: float = 0.2
    jitter: float = 0.004

    def __post_init__(self):
        if not (1.0 <= self.rate_hz <= 120.0):
            raise ConfigError(f'rate_hz must be in [1, 120], got {self.rate_hz}')
        if not (1 <= self.trials <= 100):
            raise ConfigError(f'trials must be in [1, 100], got {self.trials}')
        for name in ('joint_noise', 'hand_noise', 'quantum', 'jitter'):
            v = getattr(self, name)
            if not (0.0 <= v <= 0.05):
                raise ConfigError(f'{name} must be in [0, 0.05] m, got {v}')
        for name in ('drop_probability', 'burst_probability', 'passerby_probability'):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ConfigError(f'{name} must be a probability, got {v}')
        lo, hi = self.untracked_frames
        if not (0 <= lo <= hi <= 100):
            raise ConfigError('untracked_frames must be 0 <= lo <= hi <= 100')
        mean, std = self.latency_ns
        if std < 0 or mean - 3 * std < 0 or std * 6 > 1e9 / self.rate_hz:
            raise ConfigError('latency_ns must be (mean, std) with mean >= 3 std >= 0 and '
                              '6 std below a frame period')


@dataclass(frozen=True)
class Camera:
    """The skeleton sensor: its frame id and pose in the workspace (T_world_camera)."""

    frame: str
    T_world_camera: np.ndarray

    @classmethod
    def from_config(cls, cam: Mapping[str, Any]) -> 'Camera':
        """Build from a ``camera:`` section (``frame``, ``xyz``, ``rpy`` or ``quat``)."""
        from hacoll_ros.core.maps.scene import CameraExtrinsic
        return cls.from_extrinsic(CameraExtrinsic.from_config(cam))

    @classmethod
    def from_extrinsic(cls, cam: Any) -> 'Camera':
        """Build from a :class:`hacoll_ros.core.maps.scene.CameraExtrinsic`."""
        return cls(cam.frame_id, np.array(cam.camera_to_world, dtype=float))

    @classmethod
    def from_scene(cls, scene: Any) -> 'Camera':
        """Take the first camera of a :class:`~hacoll_ros.core.maps.scene.Scene` (or a mapping)."""
        return cls.from_extrinsic(_scene(scene).cameras[0])

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """Workspace points (..., 3) -> camera frame (..., 3)."""
        T = np.linalg.inv(self.T_world_camera)
        return np.asarray(points) @ T[:3, :3].T + T[:3, 3]

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Camera-frame points (..., 3) -> workspace frame (..., 3)."""
        T = self.T_world_camera
        return np.asarray(points) @ T[:3, :3].T + T[:3, 3]


@dataclass(frozen=True, eq=False)
class Trial:
    """
    One simulated trial.

    Attributes
    ----------
    task : str
        ``'short'`` or ``'long'``.
    index : int
        Trial number within the task, from 0.
    seed : tuple of int
        The seed sequence of this trial's generator.
    stamps_ns : ndarray, shape (F,)
        Capture stamps of the published frames (dropped frames removed), nanoseconds.
    log_times_ns : ndarray, shape (F,)
        Receive times, nanoseconds.
    bodies : list of dict
        Per published frame: body id -> (32, 3) joint positions in the camera frame, metres
        (noisy and quantized, as published). Empty for frames without a tracked body.
    world : ndarray, shape (F_all, 32, 3)
        Noise-free worker skeleton in the workspace frame at every frame time (incl. dropped).
    frame_times : ndarray, shape (F_all,)
        Time of every frame from the trial start, seconds.
    published : ndarray of bool, shape (F_all,)
        Which frames were published.

    """

    task: str
    index: int
    seed: tuple[int, ...]
    stamps_ns: np.ndarray
    log_times_ns: np.ndarray
    bodies: list[dict[int, np.ndarray]]
    world: np.ndarray
    frame_times: np.ndarray
    published: np.ndarray
    passerby: bool = False
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        """Trial length, seconds."""
        return float(self.frame_times[-1]) if len(self.frame_times) else 0.0


# ------------------------------------------------------------------------------------------------
# Scene

def task_regions(scene: Any) -> dict[str, TaskRegion]:
    """Task regions from the ``human.tasks`` section of a Scene (or a scene mapping)."""
    scene = _scene(scene)
    if scene.human is None or not scene.human.tasks:
        raise ConfigError(f'{scene.source}: the scene has no human.tasks')
    return {name: TaskRegion(name, t.work_center, t.work_radius, t.trial_duration)
            for name, t in scene.human.tasks.items()}


def _scene(scene: Any = None):
    """``scene`` as a :class:`~hacoll_ros.core.maps.scene.Scene`: None = bundled, a dict parsed."""
    from hacoll_ros.core.maps.scene import Scene
    if scene is None:
        return Scene.load()
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Mapping) and 'scene' in scene:
        return Scene.from_dict(scene['scene'], prefix='scene')
    return Scene.from_dict(scene)


def _standing_human(scene: Any) -> StandingHuman:
    h = _scene(scene).human
    if h is None:
        raise ConfigError('the scene has no human section')
    return StandingHuman(stand_xy=h.stand_xy, facing_yaw=h.facing_yaw, floor_z=h.floor_z,
                         **({} if h.height is None else {'height': h.height}))


# ------------------------------------------------------------------------------------------------
# The reach across the robot's path

@dataclass(frozen=True)
class Reach:
    """
    One reach of a hand onto the robot's path (workspace frame; s from the trial start).

    The hand blends from its work motion to ``target`` over [``start_s``, ``arrive_s``]
    (minimum jerk), holds there until ``leave_s`` and blends back by ``end_s``.
    """

    hand: str                        # 'left' or 'right'
    target: tuple[float, float, float]
    start_s: float
    arrive_s: float
    leave_s: float
    end_s: float
    path_fraction: float             # where on the robot task's straight joint line, 0..1

    def __post_init__(self):
        if self.hand not in ('left', 'right'):
            raise ConfigError(f'reach hand must be left or right, got {self.hand!r}')
        if not (0.0 <= self.start_s < self.arrive_s <= self.leave_s < self.end_s):
            raise ConfigError('reach times must be 0 <= start < arrive <= leave < end')

    def weight(self, t: np.ndarray) -> np.ndarray:
        """Return the blend (F,) in [0, 1] at times ``t``: 0 = the work motion, 1 = the target."""
        def ramp(x):
            x = np.clip(x, 0.0, 1.0)
            return x ** 3 * (10 - 15 * x + 6 * x ** 2)
        up = ramp((t - self.start_s) / (self.arrive_s - self.start_s))
        down = ramp((t - self.leave_s) / (self.end_s - self.leave_s))
        return up * (1.0 - down)

    def to_dict(self, path_distance: float | None = None) -> dict[str, Any]:
        """Return the index.yaml entry (times s from the first message's stamp)."""
        out = {'hand': self.hand, 'start_s': self.start_s, 'arrive_s': self.arrive_s,
               'leave_s': self.leave_s, 'end_s': self.end_s,
               'target_world': [round(float(v), 4) for v in self.target],
               'robot_task': REACH_ROBOT_TASK, 'path_fraction': self.path_fraction}
        if path_distance is not None:
            out['hand_to_path_m'] = round(float(path_distance), 4)
        return out


def robot_task_path(scene: Any, task: str = REACH_ROBOT_TASK, samples: int = 81
                    ) -> tuple[np.ndarray, np.ndarray]:
    """
    End-effector positions along a robot task's straight joint line.

    Returns
    -------
    s, points
        (samples,) fractions 0..1 and (samples, 3) workspace positions, metres.

    """
    from hacoll_ros.core.robot.robot_model import RobotModel
    scene = _scene(scene)
    if task not in scene.tasks:
        raise ConfigError(f'{scene.source}: no robot task {task!r} for the reach scenario '
                          f'(tasks: {sorted(scene.tasks)})')
    robot = RobotModel.from_scene(scene)
    t = scene.tasks[task]
    fractions = np.linspace(0.0, 1.0, samples)
    q = t.start[None, :] + fractions[:, None] * (t.goal - t.start)[None, :]
    return fractions, np.array([robot.ee_pose(qi)[:3, 3] for qi in q])


def plan_reach(scene: Any, region: TaskRegion, human: StandingHuman, duration: float,
               rng: np.random.Generator, min_clearance: float = 0.15) -> Reach:
    """
    Draw the reach of one trial: where on the robot's path, which hand, when.

    The target is the end-effector path point of :data:`REACH_ROBOT_TASK` that is at least
    ``min_clearance`` beyond the work region (``work_radius`` of ``work_center``) and nearest
    to a shoulder of the person leaning over the table (the nearest point overall when none
    is that far), moved by up to 2.5 % of the path; the hand is that shoulder's. The reach
    starts at 35-50 % of the trial and lasts about 2-3 s.
    """
    fractions, points = robot_task_path(scene)
    lean = np.array([0.6])
    zero = np.zeros(1)
    shoulders = human.shoulders(lean, zero, zero, np.zeros((1, 2)))
    dist = np.stack([np.linalg.norm(points - sh[0], axis=1) for sh in shoulders])  # (2, S)
    c = np.asarray(region.work_center, float)
    away = np.linalg.norm(points - c, axis=1) >= region.work_radius + min_clearance
    cost = np.where(away[None, :], dist, dist + 10.0)
    side, k = np.unravel_index(int(np.argmin(cost)), cost.shape)
    k = int(np.clip(k + rng.integers(-2, 3), 0, len(fractions) - 1))
    reach_in = float(rng.uniform(0.5, 0.7))
    hold = float(rng.uniform(1.0, 1.5))
    reach_out = float(rng.uniform(0.6, 0.8))
    total = reach_in + hold + reach_out
    latest = max(1.0, duration - 1.5 - total)
    start = min(float(rng.uniform(0.35, 0.5)) * duration, latest)
    r3 = lambda v: round(float(v), 3)  # noqa: E731 - recorded with ms resolution
    return Reach(hand=('left', 'right')[side], target=tuple(float(v) for v in points[k]),
                 start_s=r3(start), arrive_s=r3(start + reach_in),
                 leave_s=r3(start + reach_in + hold), end_s=r3(start + total),
                 path_fraction=round(float(fractions[k]), 4))


# ------------------------------------------------------------------------------------------------
# Hand motion

def _min_jerk(t: np.ndarray, knots: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Piecewise minimum-jerk interpolation through via points (zero velocity at each)."""
    k = np.clip(np.searchsorted(knots, t, side='right') - 1, 0, len(knots) - 2)
    t0, t1 = knots[k], knots[k + 1]
    tau = np.clip((t - t0) / np.maximum(t1 - t0, 1e-9), 0.0, 1.0)
    s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
    return points[k] + (points[k + 1] - points[k]) * s[:, None]


def _smooth_noise(rng: np.random.Generator, n: int, amplitude: float, sigma_frames: float
                  ) -> np.ndarray:
    from scipy.ndimage import gaussian_filter1d
    if amplitude <= 0:
        return np.zeros((n, 3))
    raw = rng.standard_normal((n, 3))
    sm = gaussian_filter1d(raw, sigma_frames, axis=0, mode='nearest')
    std = sm.std(axis=0, keepdims=True)
    return amplitude * sm / np.where(std > 0, std, 1.0)


class _Script:
    """Via points of both hands, appended move by move."""

    def __init__(self, left: np.ndarray, right: np.ndarray):
        self.t = [0.0]
        self.left = [np.asarray(left, float)]
        self.right = [np.asarray(right, float)]

    @property
    def now(self) -> float:
        return self.t[-1]

    def move(self, left: np.ndarray | None, right: np.ndarray | None, rng: np.random.Generator,
             speed: float = 1.0) -> None:
        left = self.left[-1] if left is None else np.asarray(left, float)
        right = self.right[-1] if right is None else np.asarray(right, float)
        dist = max(np.linalg.norm(left - self.left[-1]), np.linalg.norm(right - self.right[-1]))
        # duration grows with distance (Fitts-like), with individual variation
        dur = (0.30 + 1.6 * dist) / speed * rng.uniform(0.85, 1.2)
        self.t.append(self.now + dur)
        self.left.append(left)
        self.right.append(right)

    def hold(self, seconds: float) -> None:
        self.t.append(self.now + max(seconds, 0.02))
        self.left.append(self.left[-1])
        self.right.append(self.right[-1])

    def arrays(self):
        return np.asarray(self.t), np.asarray(self.left), np.asarray(self.right)


def _ellipsoid_point(rng: np.random.Generator, radius: float, vertical: float = 0.5
                     ) -> np.ndarray:
    v = rng.standard_normal(3)
    v /= np.linalg.norm(v)
    v *= rng.uniform() ** (1 / 3)
    return radius * v * np.array([1.0, 1.0, vertical])


def hand_script(region: TaskRegion, human: StandingHuman, duration: float,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Via points (times s, left (K,3), right (K,3)) of one threading trial.

    The hands start and end at rest on the table edge; in between they reach the work centre
    and repeat threading cycles within ``work_radius`` of it until the trial's time is up.
    """
    c = np.asarray(region.work_center, float)
    r = region.work_radius
    lft, fwd = human.left, human.forward
    rest_l, rest_r = human.rest_hands()
    rest_l = rest_l + rng.normal(0, 0.01, 3) * [1, 1, 0]
    rest_r = rest_r + rng.normal(0, 0.01, 3) * [1, 1, 0]
    # a parts tray on the worker's right, on the table, nearer to them than the work centre
    tray = c - (0.35 * r + 0.12) * lft - (0.3 * r + 0.08) * fwd
    tray[2] = 0.03
    script = _Script(rest_l, rest_r)
    script.hold(rng.uniform(0.3, 0.8))
    retract_time = 1.2
    # reach: the left hand takes the string near its post, the right hand fetches the part
    grip = c + 0.35 * r * lft + _ellipsoid_point(rng, 0.3 * r)
    script.move(grip, tray + rng.normal(0, 0.01, 3), rng)
    script.hold(rng.uniform(0.2, 0.5))
    while script.now < duration - retract_time - 2.0:
        meet = c + _ellipsoid_point(rng, 0.75 * r)
        sep = rng.uniform(0.03, 0.07)
        left_at = meet + 0.5 * sep * lft
        right_at = meet - 0.5 * sep * lft
        script.move(left_at, right_at, rng)
        script.hold(rng.uniform(0.25, 0.8))            # fine manipulation: push the tip through
        # pull through: the right hand draws the string away, the left slides along it
        pull = _ellipsoid_point(rng, 0.3 * r) - rng.uniform(0.4, 1.0) * r * lft \
            + rng.uniform(0.1, 0.5) * r * np.array([0.0, 0.0, 1.0])
        script.move(left_at + _ellipsoid_point(rng, 0.25 * r), right_at + pull, rng)
        script.hold(rng.uniform(0.1, 0.4))
        if rng.uniform() < 0.2 and script.now < duration - retract_time - 4.0:
            script.move(None, tray + rng.normal(0, 0.01, 3), rng, speed=1.2)
            script.hold(rng.uniform(0.2, 0.4))
    script.move(rest_l, rest_r, rng, speed=1.3)
    t, left, right = script.arrays()
    if t[-1] < duration:
        t = np.append(t, duration)
        left = np.vstack([left, left[-1]])
        right = np.vstack([right, right[-1]])
    return t, left, right


def simulate_worker(region: TaskRegion, human: StandingHuman, duration: float, rate_hz: float,
                    rng: np.random.Generator, jitter: float = 0.004, reach: Reach | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """
    Noise-free worker skeletons: (frame times (F,) s, skeletons (F, 32, 3) world, metres).

    With ``reach`` one hand leaves its work motion for the reach (the draws from ``rng`` are
    the same with and without it).
    """
    from scipy.ndimage import gaussian_filter1d
    knots, vl, vr = hand_script(region, human, duration, rng)
    n = int(np.floor(duration * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    hl = _min_jerk(t, knots, vl) + _smooth_noise(rng, n, jitter, 0.15 * rate_hz)
    hr = _min_jerk(t, knots, vr) + _smooth_noise(rng, n, jitter, 0.15 * rate_hz)
    if reach is not None:
        w = reach.weight(t)[:, None]
        target = np.asarray(reach.target, float)[None, :]
        if reach.hand == 'left':
            hl = hl + w * (target - hl)
        else:
            hr = hr + w * (target - hr)
    hl[:, 2] = np.maximum(hl[:, 2], TABLE_CLEARANCE + 0.02)
    hr[:, 2] = np.maximum(hr[:, 2], TABLE_CLEARANCE + 0.02)
    f1, f2 = rng.uniform(0.15, 0.35, 2)
    p1, p2, p3 = rng.uniform(0, 2 * np.pi, 3)
    tilt = 0.02 * np.sin(2 * np.pi * f1 * t + p1)
    mid = 0.5 * (hl + hr) - np.array([*human.stand_xy, 0.0])
    side = mid @ human.left
    ahead = np.maximum(mid @ human.forward, 0.2)
    twist = gaussian_filter1d(0.35 * np.arctan2(side, ahead), 0.3 * rate_hz, mode='nearest')
    shift = np.stack([0.012 * np.sin(2 * np.pi * f2 * t + p2),
                      0.006 * np.sin(2 * np.pi * 0.5 * f2 * t + p3)], axis=1)
    lean = human.lean_for(hl, hr, tilt, twist, shift)
    lean = gaussian_filter1d(lean, 0.25 * rate_hz, mode='nearest')
    sk = human.skeleton(hl, hr, lean=lean, tilt=tilt, twist=twist, shift=shift)
    # joints below the hands (tips, thumbs) never go through the table top
    for j in HAND_JOINTS:
        sk[:, j, 2] = np.maximum(sk[:, j, 2], TABLE_CLEARANCE)
    return t, sk


def simulate_passerby(human: StandingHuman, t: np.ndarray, rng: np.random.Generator
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Simulate a second person walking by behind the worker: visible (F,), skeletons (F,32,3)."""
    behind = np.array([*human.stand_xy, 0.0]) - rng.uniform(0.8, 1.1) * human.forward
    direction = human.left if rng.uniform() < 0.5 else -human.left
    speed = rng.uniform(1.0, 1.4)                                   # m/s
    cross = 2.8                                                     # metres walked in view
    t0 = rng.uniform(1.0, max(1.5, t[-1] - cross / speed - 1.0))
    visible = (t >= t0) & (t <= t0 + cross / speed)
    walker = StandingHuman(stand_xy=(float(behind[0]), float(behind[1])),
                           facing_yaw=float(np.arctan2(direction[1], direction[0])),
                           floor_z=human.floor_z, height=float(rng.uniform(1.6, 1.9)))
    n = len(t)
    swing = 0.18 * np.sin(2 * np.pi * 0.9 * (t - t0))
    base = np.array([*walker.stand_xy, walker.floor_z + 0.78 * walker.scale])
    hl = base + 0.2 * walker.left + swing[:, None] * walker.forward
    hr = base - 0.2 * walker.left - swing[:, None] * walker.forward
    sk = walker.skeleton(hl, hr, lean=np.full(n, 0.05))
    offset = ((t - t0) * speed - 0.5 * cross)[:, None, None] * direction
    return visible, sk + offset


# ------------------------------------------------------------------------------------------------
# Trials

def trial_seed(seed: int, task: str, index: int) -> tuple[int, int, int]:
    """Seed sequence of one trial: independent of the other trials and of the trial count."""
    return (int(seed), TASKS.index(task) if task in TASKS else 100 + sum(map(ord, task)),
            int(index))


def simulate_trial(task: str, index: int, *, seed: int = DEFAULT_SEED, scene: Any = None,
                   options: DemoOptions | None = None) -> Trial:
    """
    Simulate trial ``index`` of ``task`` ('short' or 'long').

    Parameters
    ----------
    task : str
        A task of ``human.tasks`` in the scene, or a scenario of :data:`SCENARIOS`
        (``'reach'``: the short task with a reach across the robot's path, in ``meta['reach']``).
    index : int
        Trial number (also selects the trial's start time).
    seed : int
        Base seed; each trial draws from ``numpy.random.default_rng(trial_seed(...))``.
    scene : Scene or mapping, optional
        The scene (default: the bundled ``config/scene.yaml``).
    options : DemoOptions, optional
        Generator options.

    """
    o = options if options is not None else DemoOptions()
    scene = _scene(scene)
    regions = task_regions(scene)
    base = SCENARIOS.get(task, task)
    if base not in regions:
        raise ConfigError(f'unknown task {task!r}; the scene has {sorted(regions)} (and the '
                          f'scenarios {sorted(SCENARIOS)})')
    region = regions[base]
    human = _standing_human(scene)
    camera = Camera.from_scene(scene)
    sseq = trial_seed(seed, task, index)
    rng = np.random.default_rng(sseq)
    duration = float(rng.uniform(*region.trial_duration))
    reach = None
    if task == 'reach':     # its own stream: the worker's draws are those of a plain trial
        reach = plan_reach(scene, region, human, duration, np.random.default_rng((*sseq, 1)))
    t, world = simulate_worker(region, human, duration, o.rate_hz, rng, o.jitter, reach=reach)
    n = len(t)
    # frames: untracked start, single drops, one burst
    published = np.ones(n, bool)
    tracked = np.ones(n, bool)
    tracked[:int(rng.integers(o.untracked_frames[0], o.untracked_frames[1] + 1))] = False
    published &= rng.uniform(size=n) >= o.drop_probability
    if rng.uniform() < o.burst_probability:
        length = int(rng.integers(3, 9))
        start = int(rng.integers(0, max(1, n - length)))
        published[start:start + length] = False
    published[0] = published[-1] = True
    passerby = rng.uniform() < o.passerby_probability
    visible2, world2 = (simulate_passerby(human, t, rng) if passerby
                        else (np.zeros(n, bool), None))
    # sensor: camera frame, noise, quantization
    cam1 = camera.to_camera(world)
    sigma = np.full(32, o.joint_noise)
    sigma[list(HAND_JOINTS)] = o.hand_noise
    cam1 = cam1 + rng.standard_normal(cam1.shape) * sigma[None, :, None]
    cam2 = None
    if world2 is not None:
        cam2 = camera.to_camera(world2)
        cam2 = cam2 + rng.standard_normal(cam2.shape) * sigma[None, :, None]
    if o.quantum > 0:
        cam1 = np.round(cam1 / o.quantum) * o.quantum
        if cam2 is not None:
            cam2 = np.round(cam2 / o.quantum) * o.quantum
    period_ns = int(round(1e9 / o.rate_hz))
    start_ns = BASE_TIME_NS + (TASKS.index(task) if task in TASKS else 2) * 3_600_000_000_000 \
        + index * 60_000_000_000
    stamps = start_ns + np.arange(n, dtype=np.int64) * period_ns
    latency = np.clip(rng.normal(o.latency_ns[0], o.latency_ns[1], n),
                      o.latency_ns[0] - 3 * o.latency_ns[1],
                      o.latency_ns[0] + 3 * o.latency_ns[1]).astype(np.int64)
    log_times = stamps + latency
    bodies: list[dict[int, np.ndarray]] = []
    for k in np.flatnonzero(published):
        frame: dict[int, np.ndarray] = {}
        if tracked[k]:
            frame[1] = cam1[k]
        if cam2 is not None and visible2[k]:
            frame[2] = cam2[k]
        bodies.append(frame)
    keep = np.flatnonzero(published)
    meta = {'duration_s': round(duration, 3), 'frames': int(n),
            'published': int(published.sum()), 'untracked': int((~tracked).sum())}
    if reach is not None:
        joints = [J[f'{n}_{reach.hand}'] for n in ('wrist', 'hand', 'handtip', 'thumb')]
        held = (t >= reach.arrive_s) & (t <= reach.leave_s)
        _s, path = robot_task_path(scene)
        hand = world[held][:, joints].reshape(-1, 3)
        gap = np.linalg.norm(hand[:, None, :] - path[None], axis=-1).min()
        meta['reach'] = reach.to_dict(path_distance=gap)
        meta['base_task'] = base
    return Trial(task=task, index=index, seed=sseq, stamps_ns=stamps[keep],
                 log_times_ns=log_times[keep], bodies=bodies, world=world, frame_times=t,
                 published=published, passerby=bool(passerby), meta=meta)


# ------------------------------------------------------------------------------------------------
# Messages and bags

class _MarkerArrayFactory:
    """Builds rosbags MarkerArray dataclasses in the Azure Kinect driver's layout."""

    def __init__(self, frame_id: str):
        from rosbags.typesys import Stores, get_typestore
        self.store = get_typestore(Stores.ROS2_JAZZY)
        self.types = self.store.types
        self.frame_id = frame_id

    def __call__(self, stamp_ns: int, bodies: Mapping[int, np.ndarray]):
        T = self.types
        stamp = T['builtin_interfaces/msg/Time'](sec=int(stamp_ns // 1_000_000_000),
                                                 nanosec=int(stamp_ns % 1_000_000_000))
        header = T['std_msgs/msg/Header'](stamp=stamp, frame_id=self.frame_id)
        empty = np.zeros(0, dtype=np.uint8)
        texture = T['sensor_msgs/msg/CompressedImage'](
            header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=0,
                                                                                   nanosec=0),
                                            frame_id=''), format='', data=empty)
        mesh = T['visualization_msgs/msg/MeshFile'](filename='', data=empty)
        lifetime = T['builtin_interfaces/msg/Duration'](sec=0, nanosec=MARKER_LIFETIME_NS)
        scale = T['geometry_msgs/msg/Vector3'](x=MARKER_SCALE, y=MARKER_SCALE, z=MARKER_SCALE)
        quat = T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)
        Marker = T['visualization_msgs/msg/Marker']
        Point = T['geometry_msgs/msg/Point']
        Pose = T['geometry_msgs/msg/Pose']
        markers = []
        for body_id in sorted(bodies):
            pos = bodies[body_id]
            rgba = BODY_COLORS[(body_id - 1) % len(BODY_COLORS)]
            color = T['std_msgs/msg/ColorRGBA'](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
            for j in range(len(K4ABT_JOINTS)):
                x, y, z = (float(v) for v in pos[j])
                markers.append(Marker(
                    header=header, ns='', id=body_id * 100 + j, type=2, action=0,
                    pose=Pose(position=Point(x=x, y=y, z=z), orientation=quat), scale=scale,
                    color=color, lifetime=lifetime, frame_locked=False, points=[], colors=[],
                    texture_resource='', texture=texture, uv_coordinates=[], text='',
                    mesh_resource='', mesh_file=mesh, mesh_use_embedded_materials=False))
        return T['visualization_msgs/msg/MarkerArray'](markers=markers)

    def serialize(self, stamp_ns: int, bodies: Mapping[int, np.ndarray]) -> bytes:
        return bytes(self.store.serialize_cdr(self(stamp_ns, bodies), MSGTYPE))


def write_trial_bag(path: str | Path, trial: Trial, camera_frame: str,
                    extra_custom_data: Mapping[str, str] | None = None) -> Path:
    """Write one trial as a rosbag2 MCAP bag directory; returns the directory."""
    from hacoll_ros.io.bags import BagWriter, BagWriterOptions, qos_profile_dict
    path = Path(path)
    custom = {'hacoll.generator': 'hacoll_ros.sim.human_demos', 'hacoll.task': trial.task,
              'hacoll.trial': str(trial.index), 'hacoll.seed': ','.join(map(str, trial.seed)),
              'hacoll.camera_frame': camera_frame}
    if 'reach' in trial.meta:
        r = trial.meta['reach']
        custom['hacoll.base_task'] = trial.meta['base_task']
        custom.update({f'hacoll.reach.{k}': str(r[k]) for k in
                       ('hand', 'start_s', 'arrive_s', 'leave_s', 'end_s')})
    custom.update(extra_custom_data or {})
    factory = _MarkerArrayFactory(camera_frame)
    qos = [qos_profile_dict(reliability='reliable', durability='volatile', depth=10)]
    with BagWriter(path, BagWriterOptions(chunk_size=1 << 20), custom_data=custom) as w:
        w.add_topic(TOPIC, MSGTYPE, qos)
        for stamp, log_t, bodies in zip(trial.stamps_ns, trial.log_times_ns, trial.bodies):
            w.write(TOPIC, int(log_t), factory.serialize(int(stamp), bodies),
                    publish_time_ns=int(stamp))
    return path


def generate_bundled_bags(out: str | Path, *, seed: int = DEFAULT_SEED, scene: Any = None,
                          options: DemoOptions | None = None,
                          tasks: Sequence[str] = TASKS + tuple(SCENARIOS),
                          overwrite: bool = False,
                          scenario_trials: int = SCENARIO_TRIALS) -> list[Path]:
    """
    Write ``out/<task>/trial_NN/`` bag directories and ``out/index.yaml``.

    Tasks get ``options.trials`` trials, scenarios (``reach``) ``scenario_trials``; a
    scenario's index entries carry its ``base_task`` and ``reach`` (when, which hand, where).
    Entries of tasks not generated now are kept from an existing ``index.yaml`` of the same
    seed. Existing trial directories are replaced only with ``overwrite``. Returns the bag
    paths.
    """
    o = options if options is not None else DemoOptions()
    scene = _scene(scene)
    camera = Camera.from_scene(scene)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    index: dict[str, Any] = {'generator': 'python -m hacoll_ros.sim.human_demos',
                             'seed': int(seed), 'topic': TOPIC, 'type': MSGTYPE,
                             'camera_frame': camera.frame, 'rate_hz': o.rate_hz, 'tasks': {}}
    old_index = out / 'index.yaml'
    if old_index.exists():
        old = yaml.safe_load(old_index.read_text(encoding='utf-8')) or {}
        if old.get('seed') == int(seed):
            index['tasks'].update({k: v for k, v in (old.get('tasks') or {}).items()
                                   if k not in tasks})
    for task in tasks:
        entries = []
        for i in range(scenario_trials if task in SCENARIOS else o.trials):
            trial = simulate_trial(task, i, seed=seed, scene=scene, options=o)
            path = out / task / f'trial_{i:02d}'
            if path.exists():
                if not overwrite:
                    raise ConfigError(f'{path} exists; pass overwrite=True (--force)')
                shutil.rmtree(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            write_trial_bag(path, trial, camera.frame)
            entries.append({'path': f'{task}/trial_{i:02d}', 'trial': i,
                            'duration_s': trial.meta['duration_s'],
                            'messages': len(trial.bodies),
                            'frames_dropped': trial.meta['frames'] - trial.meta['published'],
                            'untracked_frames': trial.meta['untracked'],
                            'passerby': trial.passerby})
            if 'reach' in trial.meta:
                entries[-1]['base_task'] = trial.meta['base_task']
                entries[-1]['reach'] = trial.meta['reach']
            paths.append(path)
            LOG.info('%s: %d messages, %.1f s', path, len(trial.bodies), trial.duration)
        index['tasks'][task] = entries
    (out / 'index.yaml').write_text(yaml.safe_dump(index, sort_keys=False), encoding='utf-8')
    return paths


def default_bags_dir() -> Path:
    """``bags/`` of the source tree, or ``share/hacoll_ros/bags`` of an install."""
    src = Path(__file__).resolve().parents[2] / 'bags'
    if (src / 'index.yaml').exists():
        return src
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('hacoll_ros')) / 'bags'
    except Exception:  # noqa: BLE001 - no ament index: the source layout
        return src


def trial_bags(task: str, root: str | Path | None = None,
               trials: Sequence[int] | None = None) -> list[Path]:
    """
    Bag directories of a task's bundled trials, in trial order.

    Parameters
    ----------
    task : str
        ``'short'``, ``'long'`` or a scenario (``'reach'``).
    root : path, optional
        The bags directory (default :func:`default_bags_dir`).
    trials : sequence of int, optional
        Only these trial numbers (e.g. the training split); default all.

    """
    root = Path(root) if root is not None else default_bags_dir()
    found = sorted(p for p in (root / task).glob('trial_*') if (p / 'metadata.yaml').exists())
    if trials is not None:
        wanted = {int(i) for i in trials}
        found = [p for p in found if int(p.name.split('_')[1]) in wanted]
    if not found:
        raise ConfigError(f'no bundled trials for task {task!r} under {root}')
    return found


def main(argv: list[str] | None = None) -> int:
    """Command line: regenerate the bundled bags."""
    parser = argparse.ArgumentParser(
        prog='python -m hacoll_ros.sim.human_demos',
        description='Generate the simulated human demonstration bags (bags/).')
    parser.add_argument('--out', default='bags', help='output directory (default: bags)')
    parser.add_argument('--seed', type=int, default=DEFAULT_SEED, help='base seed')
    parser.add_argument('--trials', type=int, default=20, help='trials per task')
    parser.add_argument('--tasks', nargs='+', default=list(TASKS) + list(SCENARIOS),
                        help='tasks and scenarios to generate (default: all)')
    parser.add_argument('--scenario-trials', type=int, default=SCENARIO_TRIALS,
                        help=f'trials per scenario (default {SCENARIO_TRIALS})')
    parser.add_argument('--scene', default=None, help='scene YAML (default config/scene.yaml)')
    parser.add_argument('--force', action='store_true', help='replace existing trials')
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format='%(message)s')
    from hacoll_ros.core.maps.scene import Scene
    try:
        scene = Scene.load(args.scene)
        paths = generate_bundled_bags(args.out, seed=args.seed, scene=scene,
                                      options=DemoOptions(trials=args.trials),
                                      tasks=args.tasks, overwrite=args.force,
                                      scenario_trials=args.scenario_trials)
    except ConfigError as exc:
        LOG.error('error: %s', exc)
        return 1
    total = sum(f.stat().st_size for p in paths for f in p.iterdir())
    LOG.info('wrote %d bags, %.2f MB', len(paths), total / 1e6)
    return 0


if __name__ == '__main__':
    sys.exit(main())
