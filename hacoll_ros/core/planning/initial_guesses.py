"""
Diverse initial guesses for STOMP: smooth joint-space detours chosen where the cost is low.

STOMP is a local optimizer: from the straight joint line alone it stops in the local minimum
next to it (issue 10 §2). The paper seeds it with several guesses and keeps the cheapest
result; when the straight line is collision-free, RRT paths simplify back to it, so the guesses
here are built to differ from the line and from each other:

* A *detour* is the straight line plus a smooth bump, ``q(s) = line(s) + b(s) d`` with
  ``b(s) = 16 s^2 (1 - s)^2`` (zero value and slope at both ends, 1 at the midpoint) and a
  joint-space offset ``d`` (rad, one per joint): the trajectory through the via point
  ``mid + d`` with zero deviation velocity at start and goal, so STOMP can refine it.
* ``candidates`` offsets are drawn from the Generator, each joint moved with probability
  ``joint_probability`` by ``N(0, spread^2)`` (sparse offsets: lifting the shoulder and
  elbow, or turning the wrist, are separate detours), the result clipped into the joint limits.
  Every candidate is scored by the planner's own STOMP objective in one batched call (the
  state cost - eq. (8), clearance, joint limit and step penalties - plus the control cost).
* ``rounds`` - 1 refinement rounds draw as many candidates again around the best ones with the
  spread halved each round (a cross-entropy step).
* The ``count`` cheapest candidates that lie at least ``min_separation`` rad (largest joint
  difference over the waypoints) from the straight line and from each other are returned,
  cheapest first.

Everything is drawn from the Generator passed in: the same seed gives the same guesses.

*Routes* (:func:`route_guesses`, issue 16 §5): sampled detours that score well are alike
(on a UR both lifted the arm, and the RRT guesses collapse to the free straight line), so
three detours are also built by direction, one per way around the costly stretch of the line:
``over`` (the end effector raised), ``left`` and ``right`` (moved sideways, horizontally and
across its path). At the waypoint where the line's state cost is highest, the end-effector
displacement of ``route_distances`` metres in that direction is turned into a joint offset by
the damped pseudo-inverse of the position Jacobian (finite differences of the model's
forward kinematics; any serial arm), applied through the bump; per direction the cheapest
distance by the same batched objective is kept. They need no sampling (deterministic).

Public API: :class:`GuessOptions`, :func:`detour`, :func:`detour_guesses`,
:func:`route_guesses`, :data:`ROUTES`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from hacoll_ros.core.errors import ConfigError


@dataclass(frozen=True)
class GuessOptions:
    """
    Settings of :func:`detour_guesses` (``config/planner.yaml``, ``planner.guesses``).

    Parameters
    ----------
    count
        Detour guesses returned (0 = none: STOMP starts from the line and RRT paths only).
    candidates
        Candidate offsets drawn per round.
    rounds
        Sampling rounds (>= 1); each after the first samples around the best candidates so
        far with half the spread.
    spread
        Standard deviation of a moved joint's offset at the midpoint, rad.
    joint_probability
        Probability that a joint is moved in a candidate (at least one always is).
    min_separation
        Smallest largest-joint difference, rad, of a returned guess from the straight line and
        from every other returned guess.
    routes
        Directed detours (:func:`route_guesses`) among ``over``, ``left``, ``right``; empty =
        none.
    route_distances
        End-effector displacements tried per route, metres (> 0); the cheapest is kept.

    """

    count: int = 2
    candidates: int = 24
    rounds: int = 2
    spread: float = 1.0
    joint_probability: float = 0.5
    min_separation: float = 0.3
    routes: Sequence[str] = ('over', 'left', 'right')
    route_distances: Sequence[float] = (0.15, 0.3, 0.45)

    def __post_init__(self) -> None:
        routes = (self.routes,) if isinstance(self.routes, str) else tuple(self.routes or ())
        bad = [r for r in routes if r not in ROUTES]
        if bad or len(set(routes)) != len(routes):
            raise ConfigError(f'guesses.routes must be distinct names of {ROUTES}, got '
                              f'{self.routes!r}')
        object.__setattr__(self, 'routes', routes)
        try:
            dist = tuple(float(d) for d in (self.route_distances or ()))
        except (TypeError, ValueError):
            dist = (float('nan'),)
        if (routes and not dist) or any(not (np.isfinite(d) and d > 0) for d in dist):
            raise ConfigError('guesses.route_distances must be distances > 0 m, got '
                              f'{self.route_distances!r}')
        object.__setattr__(self, 'route_distances', dist)
        for name, low in (('count', 0), ('candidates', 1), ('rounds', 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or int(v) < low:
                raise ConfigError(f'guesses.{name} must be an integer >= {low}, got {v!r}')
            object.__setattr__(self, name, int(v))
        for name in ('spread', 'min_separation'):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f'guesses.{name} must be > 0 rad, got {getattr(self, name)!r}')
        p = float(self.joint_probability)
        if not (0.0 < p <= 1.0):
            raise ConfigError(f'guesses.joint_probability must be in (0, 1], got {p!r}')


#: The directed detours of :func:`route_guesses`.
ROUTES = ('over', 'left', 'right')


def bump(num_waypoints: int) -> np.ndarray:
    """Return the detour profile ``b(s) = 16 s^2 (1 - s)^2`` at W evenly spaced s, (W,)."""
    s = np.linspace(0.0, 1.0, int(num_waypoints))
    return 16.0 * s ** 2 * (1.0 - s) ** 2


def detour(line: np.ndarray, offsets: np.ndarray, lower: np.ndarray | None = None,
           upper: np.ndarray | None = None) -> np.ndarray:
    """
    Detours of a straight line (W, dof) by joint offsets (C, dof) at the midpoint: (C, W, dof).

    The ends stay exactly on the line's ends; with ``lower``/``upper`` (rad) the waypoints are
    clipped into the joint limits.
    """
    line = np.asarray(line, dtype=float)
    d = np.atleast_2d(np.asarray(offsets, dtype=float))
    out = line[None] + bump(line.shape[0])[None, :, None] * d[:, None, :]
    if lower is not None and upper is not None:
        out = np.clip(out, lower, upper)
    out[:, 0], out[:, -1] = line[0], line[-1]
    return out


def _separated(trajs: np.ndarray, costs: np.ndarray, line: np.ndarray, count: int,
               min_separation: float) -> list[int]:
    """Pick the ``count`` cheapest trajectories far enough from the line and each other."""
    chosen: list[int] = []
    for i in np.argsort(costs, kind='stable'):
        if not np.isfinite(costs[i]):
            break
        if np.max(np.abs(trajs[i] - line)) < min_separation:
            continue
        if any(np.max(np.abs(trajs[i] - trajs[j])) < min_separation for j in chosen):
            continue
        chosen.append(int(i))
        if len(chosen) == count:
            break
    return chosen


def detour_guesses(line: np.ndarray, score: Callable[[np.ndarray], np.ndarray],
                   rng: np.random.Generator, options: GuessOptions | None = None,
                   lower: np.ndarray | None = None, upper: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """
    Choose diverse low-cost detours of the straight line (see the module notes).

    Parameters
    ----------
    line
        The straight joint-space line, rad, (W, dof).
    score
        Batch objective of trajectories (C, W, dof) -> (C,) (lower is better; the planner
        passes STOMP's state + control cost).
    rng
        Source of every random draw.
    options
        :class:`GuessOptions`.
    lower, upper
        Joint limits, rad (dof,), to clip the detours into.

    Returns
    -------
    (guesses, costs)
        Up to ``options.count`` detours (n, W, dof), cheapest first, and their scores (n,).

    """
    o = options or GuessOptions()
    line = np.asarray(line, dtype=float)
    if o.count == 0:
        return np.zeros((0,) + line.shape), np.zeros(0)
    if not isinstance(rng, np.random.Generator):
        raise ConfigError('detour_guesses needs an explicit numpy.random.Generator')
    dof = line.shape[1]
    all_d = np.zeros((0, dof))
    all_t = np.zeros((0,) + line.shape)
    all_c = np.zeros(0)
    centres = np.zeros((1, dof))
    spread = o.spread
    for _ in range(o.rounds):
        n = o.candidates
        mask = rng.random((n, dof)) < o.joint_probability
        mask[np.arange(n), rng.integers(0, dof, n)] = True     # at least one joint moves
        base = centres[rng.integers(0, len(centres), n)]
        d = base + mask * rng.normal(0.0, spread, (n, dof))
        trajs = detour(line, d, lower, upper)
        costs = np.asarray(score(trajs), dtype=float).reshape(n)
        all_d = np.concatenate([all_d, d])
        all_t = np.concatenate([all_t, trajs])
        all_c = np.concatenate([all_c, np.where(np.isfinite(costs), costs, np.inf)])
        keep = _separated(all_t, all_c, line, max(o.count, 2), o.min_separation)
        if not keep:
            break
        centres = all_d[keep]
        spread *= 0.5
    chosen = _separated(all_t, all_c, line, o.count, o.min_separation)
    return all_t[chosen], all_c[chosen]


def _position_jacobian(robot, q: np.ndarray, step: float = 1e-4) -> np.ndarray:
    """Return the end-effector position Jacobian (3, dof) at q by central differences."""
    dof = q.shape[0]
    qs = np.repeat(q[None], 2 * dof, axis=0)
    idx = np.arange(dof)
    qs[2 * idx, idx] += step
    qs[2 * idx + 1, idx] -= step
    p = np.asarray(robot.ee_position(qs), dtype=float)
    return ((p[0::2] - p[1::2]) / (2.0 * step)).T


def route_directions(robot, line: np.ndarray, at: int) -> dict[str, np.ndarray]:
    """
    Return the unit end-effector directions of the routes at waypoint ``at`` of the line.

    ``over``: +z; ``left`` / ``right``: horizontal, perpendicular to the end effector's path
    there (left = z x path direction); a vertical path takes the x axis instead.
    """
    ee = np.asarray(robot.ee_position(line), dtype=float)
    lo, hi = max(at - 1, 0), min(at + 1, len(line) - 1)
    t = ee[hi] - ee[lo]
    t[2] = 0.0
    n = float(np.linalg.norm(t))
    t = t / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
    up = np.array([0.0, 0.0, 1.0])
    left = np.cross(up, t)
    left /= np.linalg.norm(left)
    return {'over': up, 'left': left, 'right': -left}


def route_guesses(line: np.ndarray, robot, score: Callable[[np.ndarray], np.ndarray],
                  options: GuessOptions | None = None, lower: np.ndarray | None = None,
                  upper: np.ndarray | None = None,
                  waypoint_cost: np.ndarray | None = None, damping: float = 1e-3
                  ) -> dict[str, np.ndarray]:
    """
    Build the directed detours ``over``, ``left``, ``right`` of the line (module notes).

    Parameters
    ----------
    line
        The straight joint-space line, rad, (W, dof).
    robot
        The arm (``ee_position`` of configurations (n, dof)).
    score
        Batch objective (C, W, dof) -> (C,), lower is better.
    options
        :class:`GuessOptions` (``routes``, ``route_distances``).
    lower, upper
        Joint limits, rad, to clip into.
    waypoint_cost
        The line's state cost per waypoint (W,): the routes pass the costliest one; ``None``
        or flat = the midpoint.
    damping
        Damping of the pseudo-inverse, m^2.

    Returns
    -------
    dict
        Route name -> detour (W, dof), in ``options.routes`` order; a route whose every
        distance scores non-finite is left out.

    """
    o = options or GuessOptions()
    line = np.asarray(line, dtype=float)
    W = line.shape[0]
    if not o.routes or W < 3:
        return {}
    at = W // 2
    if waypoint_cost is not None:
        c = np.asarray(waypoint_cost, dtype=float).reshape(-1)
        if c.shape == (W,) and np.all(np.isfinite(c)) and np.ptp(c[1:-1]) > 0:
            # the costliest stretch, kept where the bump still lifts by >= 0.7 of its peak
            at = int(np.clip(1 + np.argmax(c[1:-1]), round(0.3 * (W - 1)),
                             round(0.7 * (W - 1))))
    b = float(bump(W)[at])
    J = _position_jacobian(robot, line[at])
    pinv = J.T @ np.linalg.inv(J @ J.T + damping * np.eye(3))
    dirs = route_directions(robot, line, at)
    names, offsets = [], []
    for name in o.routes:
        for dist in o.route_distances:
            names.append(name)
            offsets.append(pinv @ (dirs[name] * dist) / b)
    trajs = detour(line, np.asarray(offsets), lower, upper)
    costs = np.asarray(score(trajs), dtype=float).reshape(len(names))
    out: dict[str, np.ndarray] = {}
    for name in o.routes:
        idx = [i for i, n in enumerate(names) if n == name and np.isfinite(costs[i])]
        if idx:
            out[name] = trajs[min(idx, key=lambda i: costs[i])]
    return out
