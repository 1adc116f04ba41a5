"""
Layer ``live_human``: the people who are there now, inflated by a speed-dependent distance.

The paper plans in a map of where people *usually* are; this layer holds where they are *now*:
the current bodies of ``human/skeleton`` through the 24-link cylinder body model
(:class:`hacoll_ros.core.human.body_model.BodyModel`), each link a capsule (axis segment + radius).

Protective distance (in the spirit of ISO/TS 15066 speed and separation monitoring, S_p =
S_h + S_r + S_s + C; here the robot's own stopping distance is not a term because the monitor
checks the robot's *planned* motion, so the robot's travel is in the check itself)::

    d_p = separation_distance + v_h * prediction_horizon          [m]

``separation_distance`` (C, m, default 0.15) is the smallest surface-to-surface gap between a robot
sphere and a body capsule; ``v_h`` (m/s) is the body's measured speed, the fastest of its joints
over the last ``speed_window`` s (from the newest earlier frame at least that old; default 0.2 s:
tracking jitter is not speed; on the bundled 30 Hz recordings the fastest joint reads a median 0.7
m/s between two frames and 0.15 m/s over 0.2 s; 0 = between the last two frames), clipped at
``max_human_speed`` (ISO 13855's 2.0 m/s for reaching by default); ``prediction_horizon`` (s,
default 0.4) is the time the person may keep moving before the robot has reacted and stopped (T_r +
T_s: a skeleton frame period, the check, the replan lead time and the stop trajectory;
``stomp_planner`` and the closed-loop evaluation pass
:func:`hacoll_ros.core.execution.monitor.protective_horizon` of their parameters, its
``prediction_horizon`` plus the lead time and the longest brake). A body not seen for
``staleness_timeout`` s (default 0.5) is dropped.

A tracker that has gone silent is unknown, not empty: an empty frame (zero bodies) means nobody
is there, no frame at all for ``staleness_timeout`` s means it is not known who is there.
:meth:`LiveHumans.tracking` tells the two apart ('ok', 'silent', 'never'), whether or not
the bodies were dropped as stale meanwhile; :meth:`LiveHumans.prune` with ``hold_silent`` keeps
the last bodies while the tracker is silent (what a map for a planner must show: the person
may still be there). The same timeout judges bodies and the tracker, so a body is never
dropped as stale, by silence, while the tracker still looks 'ok'.

:class:`LiveHumans` tracks the bodies (by body id) and answers batched queries: for robot
sample spheres of many configurations, the clearance (surface to surface, m) and the margin
(clearance minus the protective distance, m) to the nearest body. Pure numpy.

As a grid layer (``layers: [penetration, obstacles, live_human]``), it rasterizes the inflated
capsules: ``cost`` (default 2.0) in every voxel whose centre is within link radius + d_p of a
link axis (known there only; default rule ``max``). Its input is the context entry
``live_humans`` (``LayerContext.set('live_humans', LiveHumans)``; ``costmap_publisher`` feeds
it from ``human/skeleton`` when ``live_human`` is in its ``layers``); the planner node does
not need the grid: it uses :class:`LiveHumans` directly as a hard constraint and a cost
(:mod:`hacoll_ros.core.execution.monitor`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import math
from typing import Any, Mapping

import numpy as np

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.config import checked_number
from hacoll_ros.core.errors import ConfigError, SkeletonError
from hacoll_ros.core.maps.layers import Layer, register
from hacoll_ros.core.human.skeleton import NUM_JOINTS
from hacoll_ros.core.pose_math import row_norms

DEFAULT_COST = 2.0
#: Clearance reported when no body is live, m (a large finite number keeps JSON valid).
FAR = 1e3
#: Spheres whose margin is surely above this (m, by the box around the links) are not measured
#: link by link: their clearance and margin are lower bounds (conservative), exact below it.
NEAR = 0.5
_CHUNK = 1024


@dataclass(frozen=True)
class LiveHumanOptions:
    """
    Options of :class:`LiveHumans`.

    Parameters
    ----------
    separation_distance
        C, the least surface-to-surface gap robot/body, m (>= 0).
    prediction_horizon
        Time the person's speed is projected over (reaction + stopping time), s (>= 0).
    staleness_timeout
        A body not seen for this long is dropped, s (> 0); a tracker that sent no frame (not
        even an empty one) for this long is 'silent' (:meth:`LiveHumans.tracking`).
    max_human_speed
        Upper bound of the measured body speed, m/s (> 0); a faster jump is tracking noise.
    speed_window
        s (>= 0) the speed is measured over: each joint's displacement from the newest
        earlier frame at least this old (the oldest kept one until there is one), per the
        time between the two; 0 = from the previous frame.

    """

    separation_distance: float = 0.15
    prediction_horizon: float = 0.4
    staleness_timeout: float = 0.5
    max_human_speed: float = 2.0
    speed_window: float = 0.2

    def __post_init__(self) -> None:
        for name, lo, strict in (('separation_distance', 0.0, False),
                                 ('prediction_horizon', 0.0, False),
                                 ('staleness_timeout', 0.0, True),
                                 ('max_human_speed', 0.0, True),
                                 ('speed_window', 0.0, False)):
            object.__setattr__(self, name, checked_number('live human', name,
                                                          getattr(self, name), strict, lo))


@dataclass
class LiveBody:
    """
    One tracked body.

    Attributes
    ----------
    body_id
        The skeleton's body id.
    skeleton
        Canonical joints of the last frame, m, (32, 3) (NaN rows: not provided).
    a, b, radius
        Capsules of the usable links: axis ends (L, 3), m, and radii (L,), m.
    speed
        Measured speed, m/s (0 on the first frame).
    stamp
        Source time of the last frame, s.
    seen
        Receive time of the last frame (the caller's clock), s.
    history
        The earlier frames the speed is measured from, oldest first: (stamp, seen,
        skeleton), the last frame not included.
    velocity_a, velocity_b
        Velocities of the link axis ends ``a`` and ``b`` over the same window as ``speed``,
        m/s, (L, 3); NaN rows where a link's end was not in the reference frame (its
        direction is unknown: the monitor then takes the full ``speed``); None on the first
        frame.

    """

    body_id: int
    skeleton: np.ndarray
    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    speed: float
    stamp: float
    seen: float
    history: tuple = ()
    velocity_a: np.ndarray | None = None
    velocity_b: np.ndarray | None = None


def segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """
    Distances (m) of points (N, 3) to segments a-b (L, 3): shape (N, L).

    A degenerate segment (a == b) is its point. Written with matrix products (no (N, L, 3)
    temporaries): with s = (p - a).(b - a) and t = clip(s / |b - a|^2, 0, 1),
    d^2 = |p - a|^2 - 2 t s + t^2 |b - a|^2.
    """
    p = np.asarray(points, dtype=float)
    a = np.asarray(a, dtype=float)
    ab = np.asarray(b, dtype=float) - a
    den = np.einsum('ij,ij->i', ab, ab)                               # (L,)
    inv = 1.0 / np.where(den > 0, den, 1.0)
    aa = np.einsum('ij,ij->i', a, a)
    aab = np.einsum('ij,ij->i', a, ab)
    out = np.empty((p.shape[0], a.shape[0]))
    # chunks stay in the cache (3x faster); their work arrays are reused from chunk to chunk
    pa, s, t = (np.empty((min(_CHUNK, p.shape[0]), a.shape[0])) for _ in range(3))
    for lo in range(0, p.shape[0], _CHUNK):
        q = p[lo:lo + _CHUNK]
        m = q.shape[0]
        pa_, s_, t_ = pa[:m], s[:m], t[:m]
        np.matmul(q, a.T, out=pa_)
        np.multiply(pa_, 2.0, out=pa_)
        np.subtract(np.einsum('ij,ij->i', q, q)[:, None], pa_, out=pa_)
        pa_ += aa                                                      # |p - a|^2
        np.matmul(q, ab.T, out=s_)
        s_ -= aab
        np.clip(np.multiply(s_, inv, out=t_), 0.0, 1.0, out=t_)
        # d^2 = |p - a|^2 - t (2 s - t |b - a|^2)
        np.multiply(s_, 2.0, out=s_)
        s_ -= np.multiply(t_, den, out=out[lo:lo + m])
        s_ *= t_
        pa_ -= s_
        np.sqrt(np.maximum(pa_, 0.0, out=pa_), out=out[lo:lo + m])
    return out


class LiveHumans:
    """
    The live bodies from ``human/skeleton`` with speeds, staleness and distance queries.

    Parameters
    ----------
    options
        :class:`LiveHumanOptions`.
    body_model
        The body model whose link radii make the capsules (default: the bundled one).

    """

    def __init__(self, options: LiveHumanOptions | None = None,
                 body_model: BodyModel | None = None) -> None:
        self.options = options or LiveHumanOptions()
        self.body_model = body_model or BodyModel.default()
        self._bodies: dict[int, LiveBody] = {}
        #: Counters: frames, bodies seen, bodies dropped as stale, silences of the tracker
        #: that ended (a frame after more than ``staleness_timeout`` s without one).
        self.counts = {'frames': 0, 'bodies': 0, 'dropped_stale': 0, 'silences': 0}
        self.version = 0
        self._heard: float | None = None    # receive time of the last frame (empty or not)

    def __len__(self) -> int:
        return len(self._bodies)

    @property
    def bodies(self) -> tuple[LiveBody, ...]:
        """Live bodies, oldest first (call :meth:`prune` first to drop stale ones)."""
        return tuple(self._bodies.values())

    def update(self, bodies: Mapping[int, np.ndarray], stamp: float, now: float) -> None:
        """
        Take one skeleton frame.

        Parameters
        ----------
        bodies
            ``{body_id: (32, 3) canonical joints, m}`` (NaN rows: not provided).
        stamp
            Source time of the frame, s (the message header); the speed is measured over it,
            or over ``now`` when the stamps do not advance.
        now
            Receive time, s (any monotonic clock, the same for :meth:`prune` and
            :meth:`tracking`). An empty ``bodies`` is a frame too: the tracker sees nobody.

        """
        self.counts['frames'] += 1
        if self._heard is not None and now - self._heard > self.options.staleness_timeout:
            self.counts['silences'] += 1
        self._heard = float(now)
        for body_id, skel in bodies.items():
            skel = np.asarray(skel, dtype=float)
            if skel.shape != (NUM_JOINTS, 3):
                raise SkeletonError(f'body {body_id}: joints must be ({NUM_JOINTS}, 3), got '
                                    f'{skel.shape}')
            a, b, r = self.body_model.cylinders(skel)
            ok = ~np.isnan(a[0]).any(-1)
            speed = 0.0
            va = vb = None
            old = self._bodies.get(int(body_id))
            history: tuple = ()
            if old is None:
                self.counts['bodies'] += 1
            else:
                history = old.history + ((old.stamp, old.seen, old.skeleton),)
                k, dt = self._reference(history, float(stamp), float(now))
                history = history[k:]          # older frames are never a reference again
                ref = history[0][2]
                both = ~np.isnan(skel[:, 0]) & ~np.isnan(ref[:, 0])
                if dt > 0 and both.any():
                    moved = row_norms(skel[both] - ref[both]).max()
                    speed = min(float(moved / dt), self.options.max_human_speed)
                    va, vb = self._link_velocities(a[0, ok], b[0, ok], ok, ref, dt, speed)
                else:
                    speed = old.speed
                    va, vb = old.velocity_a, old.velocity_b
                    if va is not None and len(va) != int(ok.sum()):
                        va = vb = None
            self._bodies[int(body_id)] = LiveBody(int(body_id), skel, a[0, ok], b[0, ok],
                                                  r[ok], speed, float(stamp), float(now),
                                                  history, va, vb)
        self.version += 1

    def _link_velocities(self, a: np.ndarray, b: np.ndarray, ok: np.ndarray, ref: np.ndarray,
                         dt: float, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """
        Velocities (m/s, (L, 3)) of the usable links' ends ``a``, ``b`` since ``ref``.

        ``ok``: which of the model's links are usable now; a link end missing in the reference
        frame ``ref`` (32, 3) gets NaN (unknown direction). A velocity faster than ``speed``
        (the body's clipped speed) is scaled down to it: the directed speed is never above
        the measured one.
        """
        a0, b0, _ = self.body_model.cylinders(ref)
        va = (a - a0[0, ok]) / dt
        vb = (b - b0[0, ok]) / dt
        for v in (va, vb):
            norm = row_norms(v)
            fast = norm > speed
            v[fast] *= (speed / norm[fast])[:, None]
        return va, vb

    def _reference(self, history: tuple, stamp: float, now: float) -> tuple[int, float]:
        """
        Index in ``history`` of the frame the speed is measured from, and the time since it.

        The newest frame at least ``speed_window`` s older than (``stamp``, ``now``), else the
        oldest; the age is by the source stamps, or by the receive times where the stamps
        do not advance.
        """
        def age(frame) -> float:
            dt = stamp - frame[0]
            return dt if dt > 0 else now - frame[1]

        window = self.options.speed_window
        for k in range(len(history) - 1, -1, -1):
            if age(history[k]) >= window:
                return k, age(history[k])
        return 0, age(history[0])

    def tracking(self, now: float) -> str:
        """
        State of the tracker at ``now`` (the clock of :meth:`update`).

        Returns
        -------
        str
            ``'ok'``: a frame (possibly empty) within ``staleness_timeout`` s; ``'silent'``:
            frames were seen, then none for longer (who is there is unknown, whatever
            :attr:`bodies` holds); ``'never'``: no frame yet (since :meth:`clear`).

        """
        if self._heard is None:
            return 'never'
        return 'ok' if now - self._heard <= self.options.staleness_timeout else 'silent'

    def since_frame(self, now: float) -> float | None:
        """Seconds since the last frame (empty or not) at ``now``; None before the first."""
        return None if self._heard is None else float(now - self._heard)

    def prune(self, now: float, hold_silent: bool = False) -> int:
        """
        Drop the bodies not seen for ``staleness_timeout`` s; returns how many.

        ``hold_silent``: while the tracker is silent (:meth:`tracking`) nothing is dropped: the
        last bodies stay until frames come again (then a body not in them goes at once).
        """
        if hold_silent and self.tracking(now) == 'silent':
            return 0
        stale = [k for k, body in self._bodies.items()
                 if now - body.seen > self.options.staleness_timeout]
        for k in stale:
            del self._bodies[k]
        if stale:
            self.counts['dropped_stale'] += len(stale)
            self.version += 1
        return len(stale)

    def clear(self) -> None:
        """Forget every body and the tracker (:meth:`tracking` is 'never' again)."""
        self._heard = None
        if self._bodies:
            self._bodies.clear()
            self.version += 1

    def protective_distance(self, body: LiveBody) -> float:
        """d_p = separation_distance + v_h * prediction_horizon, m, of one body."""
        o = self.options
        return o.separation_distance + body.speed * o.prediction_horizon

    def capsules(self) -> 'BodyCapsules':
        """Return a snapshot of every live link as a :class:`BodyCapsules` (not updated)."""
        bodies = self.bodies
        if not bodies:
            z = np.zeros((0, 3))
            return BodyCapsules(z, z, np.zeros(0), np.zeros(0), (),
                                self.options.separation_distance)

        def velocity(bd: LiveBody, v: np.ndarray | None) -> np.ndarray:
            return np.full((len(bd.radius), 3), np.nan) if v is None else v

        return BodyCapsules(
            np.concatenate([bd.a for bd in bodies]), np.concatenate([bd.b for bd in bodies]),
            np.concatenate([bd.radius for bd in bodies]),
            np.concatenate([np.full(len(bd.radius), self.protective_distance(bd))
                            for bd in bodies]),
            tuple(bd.body_id for bd in bodies), float(self.options.separation_distance),
            np.concatenate([np.full(len(bd.radius), bd.speed) for bd in bodies]),
            np.concatenate([np.full(len(bd.radius), i) for i, bd in enumerate(bodies)]),
            np.concatenate([velocity(bd, bd.velocity_a) for bd in bodies]),
            np.concatenate([velocity(bd, bd.velocity_b) for bd in bodies]))

    def query(self, points: np.ndarray, point_radii: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`BodyCapsules.query` on the current bodies."""
        return self.capsules().query(points, point_radii)


@dataclass(frozen=True, eq=False)
class BodyCapsules:
    """
    The live links at one instant: a plan or a check uses one snapshot throughout.

    Attributes
    ----------
    a, b
        Link axis ends, m, (N, 3).
    radius
        Link radii, m, (N,).
    protective
        Protective distance d_p of each link's body, m, (N,).
    body_ids
        Ids of the bodies in the snapshot.
    separation
        The separation distance C, m, the part of every d_p that holds for a body at rest:
        the floor a motion that starts inside a protective distance must keep
        (:func:`hacoll_ros.core.execution.monitor.predict` with ``retreat``).
    speed
        Measured speed of each link's body, m/s, (N,) (None: 0).
    owner
        Index into ``body_ids`` of each link's body, (N,) (None: all the first body's).
    velocity_a, velocity_b
        Velocities of each link's axis ends ``a`` and ``b``, m/s, (N, 3) (NaN rows or None:
        the direction is unknown; the speed and separation monitor then takes ``speed`` as
        the approach speed, :func:`hacoll_ros.core.execution.ssm.approach`).

    """

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    protective: np.ndarray
    body_ids: tuple[int, ...]
    separation: float = 0.0
    speed: np.ndarray | None = None
    owner: np.ndarray | None = None
    velocity_a: np.ndarray | None = None
    velocity_b: np.ndarray | None = None

    @property
    def max_speed(self) -> float:
        """Return the fastest body's measured speed, m/s (0 without bodies)."""
        if self.speed is None or len(self.speed) == 0:
            return 0.0
        return float(np.max(self.speed))

    def with_horizon(self, horizon: float, extra: float = 0.0) -> 'BodyCapsules':
        """
        Return the same links with d_p = C + ``extra`` + speed * ``horizon`` (s, m).

        The speed and separation monitor's passable distance: its planning constraint
        projects the speed over the reaction time only (the arm slows for the rest).
        """
        speed = np.zeros(len(self.radius)) if self.speed is None else self.speed
        return dataclasses.replace(
            self, protective=self.separation + float(extra) + speed * float(horizon))

    def body(self, index: int) -> 'BodyCapsules':
        """Return the links of body ``body_ids[index]`` alone."""
        owner = np.zeros(len(self.radius), dtype=int) if self.owner is None else self.owner
        k = owner == index
        return BodyCapsules(self.a[k], self.b[k], self.radius[k], self.protective[k],
                            (self.body_ids[index],), self.separation,
                            None if self.speed is None else self.speed[k],
                            np.zeros(int(k.sum()), dtype=int),
                            None if self.velocity_a is None else self.velocity_a[k],
                            None if self.velocity_b is None else self.velocity_b[k])

    def __len__(self) -> int:
        return len(self.radius)

    def query(self, points: np.ndarray, point_radii: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """
        Clearance and margin of robot sample spheres against the bodies.

        Parameters
        ----------
        points
            Sphere centres, m, (..., P, 3) (e.g. ``robot.sample_points(q)`` of (M, dof)).
        point_radii
            Sphere radii, m, (P,).

        Returns
        -------
        clearance
            Least surface-to-surface distance of each configuration to any body, m,
            shape (...); :data:`FAR` without bodies (negative: overlap).
        margin
            Least (clearance minus that body's protective distance), m, shape (...); >= 0
            is safe.

        Both are exact up to :data:`NEAR` m of margin; above it they are lower bounds (the
        distance to the box around every link).

        """
        pts = np.asarray(points, dtype=float)
        lead = pts.shape[:-2]
        if len(self.radius) == 0:
            return np.full(lead, FAR), np.full(lead, FAR)
        P = pts.shape[-2]
        flat = pts.reshape(-1, 3)
        radii = np.broadcast_to(np.asarray(point_radii, dtype=float), lead + (P,)).reshape(-1)
        # lower bound of every sphere's gap: its distance to the box around all the links
        lo, hi = self._box
        out = np.maximum(np.maximum(lo - flat, flat - hi), 0.0)
        bound = np.sqrt(np.einsum('ij,ij->i', out, out)) - self._reach - radii
        gap_min = bound.copy()                       # clearance lower bound of far spheres
        margin_min = bound - self._dp_max
        near = np.flatnonzero(bound - self._dp_max < NEAR)
        if near.size:
            d = segment_distances(flat[near], self.a, self.b)           # (n, N)
            gap = d - self.radius[None] - radii[near, None]
            gap_min[near] = gap.min(axis=1)
            margin_min[near] = (gap - self.protective[None]).min(axis=1)
        clearance = gap_min.reshape(lead + (P,)).min(axis=-1)
        margin = margin_min.reshape(lead + (P,)).min(axis=-1)
        return clearance, margin

    def __post_init__(self) -> None:
        if len(self.radius):
            ends = np.concatenate([self.a, self.b])
            object.__setattr__(self, '_box', (ends.min(axis=0), ends.max(axis=0)))
            object.__setattr__(self, '_reach', float(self.radius.max()))
            object.__setattr__(self, '_dp_max', float(self.protective.max()))


def _window(lo: np.ndarray, hi: np.ndarray, grid) -> tuple[slice, ...] | None:
    """Index window of the voxels whose centres can lie in the box [lo, hi] (None: none)."""
    res, origin = float(grid.resolution), np.asarray(grid.origin, dtype=float)
    shape = np.asarray(grid.shape)
    # voxel i has its centre at origin + (i + 0.5) res; one voxel of slack each side (exact
    # distances decide)
    # (clipped as floats: a far-away joint must not overflow the integer cast)
    i0 = np.clip(np.floor((lo - origin) / res - 0.5), 0, shape).astype(int)
    i1 = np.clip(np.ceil((hi - origin) / res - 0.5) + 1, 0, shape).astype(int)
    if np.any(i1 <= i0):
        return None
    return tuple(slice(int(i0[k]), int(i1[k])) for k in range(3))


def rasterize(humans: LiveHumans, grid, cost: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (values, known) on ``grid``: ``cost`` within radius + d_p of a live link axis.

    Each link is measured only on the voxels of the box around its inflated capsule (a body
    covers a few percent of a workspace grid, a link much less); the result is that of
    measuring every voxel centre against every link.
    """
    values = np.zeros(grid.shape)
    known = np.zeros(grid.shape, dtype=bool)
    res, origin = float(grid.resolution), np.asarray(grid.origin, dtype=float)
    for body in humans.bodies:
        dp = humans.protective_distance(body)
        for a, b, r in zip(body.a, body.b, body.radius):
            reach = float(r) + dp
            window = _window(np.minimum(a, b) - reach, np.maximum(a, b) + reach, grid)
            if window is None:
                continue                                # the link is outside the grid
            # the window's centres minus a, per axis, broadcast to the window (nx, ny, nz)
            dx, dy, dz = (origin[k] + (np.arange(window[k].start, window[k].stop) + 0.5) * res
                          - a[k] for k in range(3))
            dx, dy, dz = dx[:, None, None], dy[None, :, None], dz[None, None, :]
            ab = b - a
            den = float(ab @ ab)
            along = dx * ab[0] + dy * ab[1] + dz * ab[2]                  # (p - a).(b - a)
            t = np.clip(along / den, 0.0, 1.0) if den > 0 else np.zeros_like(along)
            d2 = (dx - t * ab[0]) ** 2 + (dy - t * ab[1]) ** 2 + (dz - t * ab[2]) ** 2
            known[window] |= d2 <= reach * reach
    values[known] = cost
    return values, known


@register
class LiveHumanLayer(Layer):
    """``cost`` inside the inflated capsules of the live bodies (context input live_humans)."""

    name = 'live_human'
    default_rule = 'max'
    inputs = ('live_humans',)
    options = ('cost',)

    def configure(self, options: Mapping[str, Any]) -> None:
        """Read ``cost`` (default 2.0)."""
        cost = options.get('cost', DEFAULT_COST)
        try:
            c = float(cost)
        except (TypeError, ValueError):
            c = math.nan
        if isinstance(cost, bool) or not math.isfinite(c):
            raise ConfigError(f'layer live_human: cost must be a finite number, got {cost!r}')
        self.cost = c

    def compute(self, ctx) -> tuple[np.ndarray, np.ndarray]:
        """Rasterize the live bodies of ``ctx.get('live_humans')``."""
        humans = ctx.get('live_humans')
        if not isinstance(humans, LiveHumans):
            raise ConfigError('layer live_human needs the context input live_humans (a '
                              f'LiveHumans), got {type(humans).__name__}')
        return rasterize(humans, ctx.grid, self.cost)
