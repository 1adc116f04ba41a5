"""
Held-out human trials replayed in time against an executed robot trajectory.

The simulated task success of ``hacoll evaluate`` (shared/paper, Sec. III: "if the robot blocks
the human worker, the task will be counted as fail"). A held-out demonstration bag goes through
the same decoding, ingestion (frame check, camera extrinsic, validity checks) and 24-cylinder
body model as the map building; the result is, per tracked body, the capsules (axis end points
and radii) of every frame stamped in seconds from the start of the trial. At any instant the
capsules are interpolated linearly between the two neighbouring frames (dropped frames are
bridged), and the clearance between the robot's sample spheres (``RobotModel.point_radii``) and
the human capsules is the surface-to-surface distance.

Time base: the trial starts at the first message's log time minus the receive latency (median of
log time minus header stamp over the trial); body frames are placed at their header stamps. The
worker (the body with the most frames) is held at their first pose before their first frame
(the tracker needs a few frames to lock on) and at their last pose after the recording ends;
other bodies (a passer-by) exist only between their first and last frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import logging
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.errors import ConfigError, SkeletonError
from hacoll_ros.core.human.skeleton import SkeletonIngestor

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayOptions:
    """
    How a held-out trial is replayed against a robot trajectory.

    Parameters
    ----------
    clearance
        A robot-human surface distance below this blocks the human (task failure), metres (>= 0).
    time_step
        Sampling period of the robot motion during the check, seconds (> 0).
    chunk
        Time samples evaluated per vectorized block (memory bound), >= 1.

    """

    clearance: float = 0.05
    time_step: float = 0.02
    chunk: int = 64

    def __post_init__(self) -> None:
        c = float(self.clearance)
        if not (np.isfinite(c) and 0.0 <= c <= 1.0):
            raise ConfigError(f'clearance must be in [0, 1] m, got {self.clearance!r}')
        object.__setattr__(self, 'clearance', c)
        dt = float(self.time_step)
        if not (np.isfinite(dt) and 1e-4 <= dt <= 0.5):
            raise ConfigError(f'time_step must be in [1e-4, 0.5] s, got {self.time_step!r}')
        object.__setattr__(self, 'time_step', dt)
        if int(self.chunk) < 1 or int(self.chunk) != self.chunk:
            raise ConfigError(f'chunk must be an integer >= 1, got {self.chunk!r}')
        object.__setattr__(self, 'chunk', int(self.chunk))


@dataclass(frozen=True, eq=False)
class HumanTrack:
    """
    One tracked body of a trial as body-model capsules over time.

    Attributes
    ----------
    body_id
        Tracker body id.
    times
        Frame times from the trial start, s, (F,), strictly increasing.
    a, b
        Capsule axis end points in the workspace frame, metres, (F, L, 3); NaN rows for links
        whose joints the frame lacks.
    radius
        Capsule radii, metres, (L,).
    hold
        True for the worker: held at the first/last pose outside ``times``.
    skeletons
        The canonical skeletons the capsules come from, metres, (F, 32, 3), if kept.

    """

    body_id: int
    times: np.ndarray
    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    hold: bool = False
    skeletons: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float)
        if t.ndim != 1 or t.size < 1 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
            raise ConfigError('track times must be finite, non-empty and strictly increasing')
        F = t.size
        a = np.asarray(self.a, dtype=float)
        b = np.asarray(self.b, dtype=float)
        r = np.asarray(self.radius, dtype=float)
        if a.shape != b.shape or a.ndim != 3 or a.shape[0] != F or a.shape[2] != 3 \
                or r.shape != (a.shape[1],):
            raise ConfigError('track capsules must be (F, L, 3) with radii (L,)')
        for name, val in (('times', t), ('a', a), ('b', b), ('radius', r)):
            val.setflags(write=False)
            object.__setattr__(self, name, val)

    @property
    def start(self) -> float:
        """Time of the first frame, s."""
        return float(self.times[0])

    @property
    def end(self) -> float:
        """Time of the last frame, s."""
        return float(self.times[-1])

    def capsules_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Capsule ends at times t (N,), s: a, b each (N, L, 3); NaN where the body is absent."""
        t = np.asarray(t, dtype=float).reshape(-1)
        F = self.times.size
        if F == 1:
            a = np.repeat(self.a, t.size, axis=0)
            b = np.repeat(self.b, t.size, axis=0)
        else:
            i = np.clip(np.searchsorted(self.times, t, side='right') - 1, 0, F - 2)
            t0, t1 = self.times[i], self.times[i + 1]
            w = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)[:, None, None]
            a = self.a[i] * (1.0 - w) + self.a[i + 1] * w
            b = self.b[i] * (1.0 - w) + self.b[i + 1] * w
        if not self.hold:
            absent = (t < self.start) | (t > self.end)
            if absent.any():
                a = a.copy()
                b = b.copy()
                a[absent] = np.nan
                b[absent] = np.nan
        return a, b


@dataclass(frozen=True, eq=False)
class HumanTrial:
    """
    A held-out demonstration: its bodies over time.

    Attributes
    ----------
    name
        Label (e.g. ``short/trial_17``).
    duration
        Time from the trial start to its last message, s.
    tracks
        One :class:`HumanTrack` per body, the worker first.
    frames
        Accepted skeleton frames over all bodies.
    rejected
        Rejected bodies by reason (counter keys of ``RejectReason``).
    messages
        Messages read.

    """

    name: str
    duration: float
    tracks: tuple[HumanTrack, ...]
    frames: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    messages: int = 0

    @property
    def worker(self) -> HumanTrack:
        """Return the main body (most frames)."""
        return self.tracks[0]

    def capsules_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Capsules of every body at times t (N,): a, b (N, sum L, 3) and radii (sum L,)."""
        parts = [tr.capsules_at(t) for tr in self.tracks]
        a = np.concatenate([p[0] for p in parts], axis=1)
        b = np.concatenate([p[1] for p in parts], axis=1)
        r = np.concatenate([tr.radius for tr in self.tracks])
        return a, b, r


def trial_from_messages(messages: Iterable[Any], ingestor: SkeletonIngestor,
                        body_model: BodyModel, name: str = 'trial') -> HumanTrial:
    """
    Decode, ingest and model one trial's skeleton messages.

    Parameters
    ----------
    messages
        Items with ``log_time_ns`` and ``msg`` (:class:`hacoll_ros.io.bags.BagMessage`), in
        log-time order; the messages are MarkerArray or PoseArray skeletons.
    ingestor
        The map building's ingestion (frame, extrinsic, checks); its stats are updated.
    body_model
        The map building's body model.
    name
        Label of the trial.

    Returns
    -------
    HumanTrial

    Raises
    ------
    SkeletonError
        No usable skeleton frame in the trial.

    """
    from hacoll_ros.io.skeleton_decode import decode_message

    first_log: int | None = None
    last_log: int | None = None
    latencies: list[int] = []
    per_body: dict[int, list[tuple[int, np.ndarray]]] = {}
    n_msgs = 0
    undecodable = 0
    before = dict(ingestor.stats.rejected)
    accepted = 0
    for item in messages:
        log_ns = int(getattr(item, 'log_time_ns'))
        msg = getattr(item, 'msg', item)
        n_msgs += 1
        first_log = log_ns if first_log is None else min(first_log, log_ns)
        last_log = log_ns if last_log is None else max(last_log, log_ns)
        try:
            bodies = decode_message(msg, ingestor.profile)
        except ConfigError:
            raise
        except Exception as exc:  # noqa: BLE001 - a malformed message is counted, not fatal
            undecodable += 1
            _LOG.debug('%s: cannot decode a %s: %s', name, type(msg).__name__, exc)
            continue
        for skel in ingestor.ingest(bodies):
            accepted += 1
            if skel.stamp_ns > 0:
                latencies.append(log_ns - skel.stamp_ns)
            per_body.setdefault(skel.body_id, []).append((skel.stamp_ns, skel.joints))
    if not per_body or first_log is None or last_log is None:
        raise SkeletonError(f'{name}: no usable skeleton frame in {n_msgs} messages')
    if undecodable:
        _LOG.warning('%s: %d messages were not skeletons', name, undecodable)
    latency = int(np.median(latencies)) if latencies else 0
    origin = first_log - latency
    tracks = []
    for body_id, frames in per_body.items():
        frames.sort(key=lambda x: x[0])
        stamps = np.array([f[0] for f in frames], dtype=np.int64)
        keep = np.concatenate([[True], np.diff(stamps) > 0])  # duplicate stamps: first wins
        sk = np.stack([f[1] for f, k in zip(frames, keep) if k])
        t = (stamps[keep] - origin) * 1e-9
        a, b, r = body_model.cylinders(sk)
        tracks.append((len(t), body_id, t, a, b, r, sk))
    tracks.sort(key=lambda x: (-x[0], x[1]))
    out = tuple(HumanTrack(bid, t, a, b, r, hold=(k == 0), skeletons=sk)
                for k, (_, bid, t, a, b, r, sk) in enumerate(tracks))
    rejected = {k: v - before.get(k, 0) for k, v in ingestor.stats.rejected.items()
                if v - before.get(k, 0)}
    duration = max((last_log - origin) * 1e-9, max(tr.end for tr in out))
    return HumanTrial(name, float(duration), out, accepted, rejected, n_msgs)


def load_trial(bag: str | Path, ingestor: SkeletonIngestor, body_model: BodyModel,
               topics: Sequence[str] | None = None, name: str | None = None) -> HumanTrial:
    """
    Read one trial bag (:func:`hacoll_ros.io.bags.read_messages`) into a :class:`HumanTrial`.

    ``topics`` default: every MarkerArray / PoseArray topic of the bag.
    """
    from hacoll_ros.io.map_builder import SKELETON_TYPES
    from hacoll_ros.io import bags

    path = Path(bag)
    if topics is None:
        info = bags.bag_info(path)
        topics = [t for t, (mt, _) in info.topics.items() if mt in SKELETON_TYPES]
        if not topics:
            raise SkeletonError(f'{path}: no skeleton topic')
    report = bags.BagReadReport()
    label = name or f'{path.parent.name}/{path.name}'
    trial = trial_from_messages(bags.read_messages(path, list(topics), report), ingestor,
                                body_model, label)
    if not report.ok:
        _LOG.warning('%s: %s', path, report.summary())
    return trial


def sphere_capsule_distance(centers: np.ndarray, radii: np.ndarray, a: np.ndarray,
                            b: np.ndarray, cap_radius: np.ndarray) -> np.ndarray:
    """
    Surface distances between spheres and capsules at N instants.

    Parameters
    ----------
    centers
        Sphere centres, metres, (N, P, 3).
    radii
        Sphere radii, metres, (P,).
    a, b
        Capsule axis ends, metres, (N, L, 3); NaN for absent capsules.
    cap_radius
        Capsule radii, metres, (L,).

    Returns
    -------
    numpy.ndarray
        (N,) smallest surface distance per instant (negative = overlap), metres; ``inf`` where
        no capsule is present.

    """
    c = np.asarray(centers, dtype=float)[:, :, None, :]                   # (N, P, 1, 3)
    a_ = np.asarray(a, dtype=float)[:, None, :, :]                        # (N, 1, L, 3)
    d = np.asarray(b, dtype=float)[:, None, :, :] - a_
    dd = np.einsum('nplk,nplk->npl', d, d)
    s = np.einsum('nplk,nplk->npl', c - a_, d)
    with np.errstate(invalid='ignore', divide='ignore'):
        u = np.where(dd > 1e-18, np.clip(s / dd, 0.0, 1.0), 0.0)
    diff = c - (a_ + u[..., None] * d)
    dist = np.sqrt(np.einsum('nplk,nplk->npl', diff, diff))
    dist = dist - np.asarray(radii, dtype=float)[None, :, None] \
        - np.asarray(cap_radius, dtype=float)[None, None, :]
    dist = np.where(np.isnan(dist), np.inf, dist)
    return dist.min(axis=(1, 2))


@dataclass(frozen=True)
class ReplayOutcome:
    """
    One replay of a human trial against one robot motion.

    Attributes
    ----------
    start_offset
        Time into the human trial at which the robot starts moving, s.
    min_distance
        Smallest robot-human surface distance during the motion, metres (inf: nobody there).
    time_of_min
        When it occurred, s from the robot's start.
    blocked
        ``min_distance < clearance``: the robot blocks the human (a failed task).

    """

    start_offset: float
    min_distance: float
    time_of_min: float
    blocked: bool


def robot_motion_samples(trajectory: Any, robot: Any, time_step: float
                         ) -> tuple[np.ndarray, np.ndarray]:
    """
    Sample a timed trajectory: times (N,), s, and robot sample points (N, P, 3).

    ``trajectory`` is a :class:`hacoll_ros.core.planning.timing.TimedTrajectory` (``duration``,
    ``sample(t)``); the samples cover [0, duration] with both ends.
    """
    T = float(trajectory.duration)
    n = max(int(np.ceil(T / time_step)), 1)
    tau = np.linspace(0.0, T, n + 1)
    q = trajectory.sample(tau)[0]
    return tau, robot.sample_points(q)


def replay(trial: HumanTrial, tau: np.ndarray, robot_points: np.ndarray,
           robot_radii: np.ndarray, start_offset: float,
           options: ReplayOptions | None = None) -> ReplayOutcome:
    """
    Replay ``trial`` with the robot starting its motion ``start_offset`` s into it.

    Parameters
    ----------
    trial
        The held-out human trial.
    tau
        Robot motion times from its start, s, (N,).
    robot_points
        Robot sample-sphere centres at ``tau``, metres, (N, P, 3).
    robot_radii
        Sphere radii, metres, (P,).
    start_offset
        Offset of the robot's start into the human trial, s (>= 0).
    options
        Clearance and block size.

    Returns
    -------
    ReplayOutcome

    """
    opts = options or ReplayOptions()
    if not (np.isfinite(start_offset) and start_offset >= 0.0):
        raise ConfigError(f'start offset must be >= 0 s, got {start_offset!r}')
    tau = np.asarray(tau, dtype=float)
    pts = np.asarray(robot_points, dtype=float)
    if pts.ndim != 3 or pts.shape[0] != tau.shape[0] or pts.shape[2] != 3:
        raise ConfigError('robot points must be (N, P, 3) with N = len(tau)')
    best = np.inf
    best_t = float('nan')
    for lo in range(0, tau.size, opts.chunk):
        sl = slice(lo, lo + opts.chunk)
        a, b, r = trial.capsules_at(start_offset + tau[sl])
        d = sphere_capsule_distance(pts[sl], robot_radii, a, b, r)
        k = int(np.argmin(d))
        if d[k] < best:
            best, best_t = float(d[k]), float(tau[sl][k])
    return ReplayOutcome(float(start_offset), best, best_t, bool(best < opts.clearance))
