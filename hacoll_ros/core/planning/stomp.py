"""
STOMP: stochastic trajectory optimization (Kalakrishnan et al., ICRA 2011).

The trajectory is W waypoints (default 30) in joint space with both ends fixed. Each iteration

1. draws K noisy rollouts ``theta + eps``, ``eps ~ N(0, sigma^2 R^-1)`` per joint, where
   ``R = A^T A`` and A is the finite-difference acceleration matrix of the free waypoints
   (R^-1 normalized to a peak of 1, so ``noise_stddev`` is the largest per-waypoint stddev and
   the noise vanishes towards the fixed ends);
2. evaluates the per-waypoint cost ``S = state + control`` of every rollout (state terms are
   composable batch callables ``(K, T, dof) -> (K, T)``; control = acceleration squared);
3. weights the rollouts per waypoint, ``P = exp(-h (S - min S) / (max S - min S))`` normalized
   over rollouts;
4. updates ``theta += step * M sum_k P_k eps_k`` with ``M = R^-1`` whose columns are scaled to
   a peak of 1/N (the smoothing projection of the paper) and keeps the update only if the
   total cost ``Q(theta) = sum_t state_t + control`` decreases (a non-improving update is
   reverted and the step halved; an accepted one grows it back towards ``step_size``);
5. reuses the best previous rollouts (``reused_rollouts``) and decays the noise.

It stops on the iteration limit, on convergence (best cost improving less than
``convergence_tol`` relatively over ``convergence_patience`` iterations), or when cancelled.
Several initial guesses can be optimized in one batched run (:meth:`Stomp.optimize_batch`):
their rollouts go through the cost terms together, which is how the planner runs its initial
guesses (the straight line, detours of it, RRT paths). Given one Generator per guess, each
guess draws its noise from its own, so its result does not depend on the other guesses; with
``abandon_iteration`` the poorer starts stop early (status ``'abandoned'``) and only the
``abandon_keep`` cheapest go on.

Public API: :class:`StompOptions`, :class:`StompResult`, :class:`Stomp`, the cost terms
:class:`JointLimitCost`, :class:`VelocityCost`, :class:`RobotMapCost`, :func:`sum_costs`,
:func:`straight_line`, :func:`control_cost`.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from hacoll_ros.core.cancellation import is_cancelled
from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid

LOG = logging.getLogger(__name__)

#: A state cost term: rollouts (K, T, dof) -> cost per waypoint (K, T).
CostTerm = Callable[[np.ndarray], np.ndarray]
#: Progress callback: (iteration, best total cost so far).
ProgressCallback = Callable[[int, float], None]

STATUS_CONVERGED = 'converged'
STATUS_MAX_ITERATIONS = 'max_iterations'
STATUS_CANCELED = 'canceled'
STATUS_ABANDONED = 'abandoned'


@dataclass(frozen=True)
class StompOptions:
    """
    STOMP settings (defaults tuned for the 30-waypoint UR task; MoveIt's in brackets).

    Parameters
    ----------
    num_waypoints
        W, waypoints including both fixed ends [40].
    num_rollouts
        K, new noisy rollouts per iteration [15].
    reused_rollouts
        Best rollouts of the previous iteration kept in the weighting [max_rollouts 25 - 15].
    max_iterations
        Iteration limit [1000].
    min_iterations
        Iterations before the convergence test may stop the run.
    convergence_tol
        Relative improvement of the best cost over ``convergence_patience`` iterations below
        which the run has converged.
    convergence_patience
        Window of the convergence test, iterations.
    noise_stddev
        Peak noise standard deviation, rad: one value or one per joint [0.1].
    noise_decay
        Factor applied to the noise after each iteration (1 = constant).
    min_noise_fraction
        Floor of the decayed noise as a fraction of ``noise_stddev``.
    sensitivity
        h of the exponentiated cost, dimensionless (Kalakrishnan: 10).
    control_cost_weight
        Weight of the control cost: 0.5 * w * sum of squared accelerations (rad/s^2, on a unit
        trajectory duration) times the waypoint spacing, per waypoint.
    step_size
        Largest factor on the smoothed update ``M sum_k P_k eps_k`` (1 = Kalakrishnan's
        update). Larger values move faster; a non-improving step is reverted and the factor
        halved, an improving one multiplies it by 1.5 (up to ``step_size``).
    abandon_iteration
        Early abandoning of poor starts in :meth:`Stomp.optimize_batch`: after this many
        iterations only the ``abandon_keep`` guesses with the lowest cost so far go on, the
        others stop with status ``'abandoned'`` (0 = never; every guess runs to its end).
    abandon_keep
        Guesses kept at ``abandon_iteration`` (>= 1).

    """

    num_waypoints: int = 30
    num_rollouts: int = 8
    reused_rollouts: int = 4
    max_iterations: int = 18
    min_iterations: int = 6
    convergence_tol: float = 1e-3
    convergence_patience: int = 4
    noise_stddev: float | tuple[float, ...] = 0.3
    noise_decay: float = 0.93
    min_noise_fraction: float = 0.15
    sensitivity: float = 20.0
    control_cost_weight: float = 0.015
    step_size: float = 4.0
    abandon_iteration: int = 0
    abandon_keep: int = 1

    def __post_init__(self) -> None:
        if int(self.num_waypoints) < 3:
            raise ConfigError(f'num_waypoints must be >= 3, got {self.num_waypoints!r}')
        if int(self.num_rollouts) < 2:
            raise ConfigError('num_rollouts must be >= 2')
        if int(self.reused_rollouts) < 0:
            raise ConfigError('reused_rollouts must be >= 0')
        if int(self.max_iterations) < 1 or int(self.min_iterations) < 0:
            raise ConfigError('max_iterations must be >= 1 and min_iterations >= 0')
        if int(self.convergence_patience) < 1 or not self.convergence_tol >= 0:
            raise ConfigError('convergence_patience must be >= 1 and convergence_tol >= 0')
        noise = np.atleast_1d(np.asarray(self.noise_stddev, dtype=float))
        if noise.ndim != 1 or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ConfigError(f'noise_stddev must be >= 0 rad, got {self.noise_stddev!r}')
        if not (0.0 < self.noise_decay <= 1.0) or not (0.0 <= self.min_noise_fraction <= 1.0):
            raise ConfigError('noise_decay must be in (0, 1] and min_noise_fraction in [0, 1]')
        if not (np.isfinite(self.sensitivity) and self.sensitivity > 0):
            raise ConfigError('sensitivity must be > 0')
        if not (np.isfinite(self.control_cost_weight) and self.control_cost_weight >= 0):
            raise ConfigError('control_cost_weight must be >= 0')
        if not (np.isfinite(self.step_size) and self.step_size > 0):
            raise ConfigError('step_size must be > 0')
        if int(self.abandon_iteration) < 0 or int(self.abandon_keep) < 1:
            raise ConfigError('abandon_iteration must be >= 0 and abandon_keep >= 1')
        for name in ('num_waypoints', 'num_rollouts', 'reused_rollouts', 'max_iterations',
                     'min_iterations', 'convergence_patience', 'abandon_iteration',
                     'abandon_keep'):
            object.__setattr__(self, name, int(getattr(self, name)))
        if isinstance(self.noise_stddev, (list, tuple, np.ndarray)):
            object.__setattr__(self, 'noise_stddev', tuple(float(v) for v in noise))
        else:
            object.__setattr__(self, 'noise_stddev', float(self.noise_stddev))


@dataclass(frozen=True)
class StompResult:
    """
    Outcome of one STOMP run.

    Attributes
    ----------
    status
        ``'converged'``, ``'max_iterations'``, ``'canceled'`` or ``'abandoned'`` (stopped
        early by ``abandon_iteration``: a poorer start than those kept).
    trajectory
        Best trajectory found, rad, (W, dof); ends equal the inputs.
    cost
        Its total cost Q = state + control.
    state_cost
        Sum over waypoints of the state cost terms.
    control_cost
        The control (acceleration) part.
    iterations
        Iterations run.
    cost_history
        Best total cost after each iteration, (iterations + 1,), starting with the initial.
    initial_cost
        Total cost of the initial trajectory.

    """

    status: str
    trajectory: np.ndarray
    cost: float
    state_cost: float
    control_cost: float
    iterations: int
    cost_history: np.ndarray = field(repr=False)
    initial_cost: float = float('nan')


def straight_line(start: np.ndarray, goal: np.ndarray, num_waypoints: int) -> np.ndarray:
    """Linear joint-space interpolation, (num_waypoints, dof), rad, both ends included."""
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    s = np.linspace(0.0, 1.0, int(num_waypoints))[:, None]
    return start[None] + s * (goal - start)[None]


def acceleration_matrix(num_waypoints: int) -> np.ndarray:
    """
    Finite-difference acceleration operator A, (W, W - 2), over the free waypoints.

    Row i gives the second difference at waypoint i of a trajectory whose ends are zero, on a
    unit duration (waypoint spacing dt = 1 / (W - 1)).
    """
    W = int(num_waypoints)
    N = W - 2
    dt = 1.0 / (W - 1)
    A = np.zeros((W, N))
    for i in range(N):
        A[i, i] = 1.0
        A[i + 1, i] = -2.0
        A[i + 2, i] = 1.0
    return A / dt ** 2


def control_cost(traj: np.ndarray, weight: float = 1.0) -> np.ndarray:
    """
    Per-waypoint control cost of trajectories (..., W, dof): 0.5 w |acc|^2 dt, (..., W).

    Accelerations are second differences on a unit duration (dt = 1 / (W - 1)); the ends get
    zero (they are fixed).
    """
    traj = np.asarray(traj, dtype=float)
    W = traj.shape[-2]
    dt = 1.0 / (W - 1)
    acc = (traj[..., 2:, :] - 2.0 * traj[..., 1:-1, :] + traj[..., :-2, :]) / dt ** 2
    out = np.zeros(traj.shape[:-1])
    out[..., 1:-1] = 0.5 * weight * np.sum(acc * acc, axis=-1) * dt
    return out


def sum_costs(terms: Sequence[CostTerm]) -> CostTerm:
    """One cost term that adds the given terms."""
    terms = tuple(terms)

    def total(rollouts: np.ndarray) -> np.ndarray:
        out = np.zeros(rollouts.shape[:-1])
        for term in terms:
            out += term(rollouts)
        return out

    return total


class JointLimitCost:
    """Penalty w * sum_j (excess over [lower + margin, upper - margin])^2 per waypoint (rad^2)."""

    def __init__(self, lower: np.ndarray, upper: np.ndarray, weight: float = 1000.0,
                 margin: float = 0.0) -> None:
        self.lower = np.asarray(lower, dtype=float) + margin
        self.upper = np.asarray(upper, dtype=float) - margin
        self.weight = float(weight)

    def __call__(self, rollouts: np.ndarray) -> np.ndarray:
        """Cost per waypoint (K, T) of rollouts (K, T, dof)."""
        over = np.maximum(rollouts - self.upper, 0.0) + np.maximum(self.lower - rollouts, 0.0)
        return self.weight * np.sum(over * over, axis=-1)


class VelocityCost:
    """
    Penalty on joint steps larger than ``max_step`` rad between neighbouring waypoints.

    Per waypoint t: w * sum_j max(0, |q_t - q_{t-1}| - max_step)^2 (t = 0 has none). With a
    nominal duration, ``max_step = v_max * duration / (W - 1)`` bounds the joint velocity; the
    time parameterization enforces the limits exactly afterwards.
    """

    def __init__(self, max_step: float | np.ndarray, weight: float = 1000.0) -> None:
        self.max_step = np.asarray(max_step, dtype=float)
        self.weight = float(weight)

    def __call__(self, rollouts: np.ndarray) -> np.ndarray:
        """Cost per waypoint (K, T) of rollouts (K, T, dof)."""
        out = np.zeros(rollouts.shape[:-1])
        step = np.abs(np.diff(rollouts, axis=-2))
        ex = np.maximum(step - self.max_step, 0.0)
        out[..., 1:] = self.weight * np.sum(ex * ex, axis=-1)
        return out


class VoxelLookup:
    """
    Nearest-voxel lookup of several grid layers at once, with a padded border.

    Each layer is padded by one voxel (a constant for cost maps with a constant
    ``outside`` value, or the edge values: distance fields and edge-extended cost maps), so
    out-of-grid points clamp onto the border and no mask is needed. Agrees with
    :meth:`CostMap.query` on every point.
    """

    def __init__(self, grid: VoxelGrid) -> None:
        self.grid = grid
        self._shape = np.asarray(grid.shape) + 2
        self._origin = np.asarray(grid.origin, dtype=float)
        self._inv = 1.0 / grid.resolution
        nx, ny, nz = (int(v) for v in self._shape)
        self._strides = np.array([ny * nz, nz, 1], dtype=float)
        self._hi = self._shape - 1.0

    def pad(self, values: np.ndarray, outside: float | None = None) -> np.ndarray:
        """Flat padded copy of ``values`` (grid shape): border = ``outside`` or edge values."""
        vals = np.asarray(self.grid.check_array(values, 'layer'), dtype=float)
        if outside is None:
            padded = np.pad(vals, 1, mode='edge')
        else:
            padded = np.pad(vals, 1, mode='constant', constant_values=float(outside))
        return np.ascontiguousarray(padded).reshape(-1)

    def index_xyz(self, pts: np.ndarray) -> np.ndarray:
        """Flat padded indices (...) of points in coordinate-major layout (3, ...), metres."""
        pts = np.asarray(pts, dtype=float)
        lead = pts.shape[1:]
        f = pts.reshape(3, -1) - self._origin[:, None]
        f *= self._inv
        np.floor(f, out=f)
        f += 1.0
        # fmax/fmin return the non-NaN operand: a NaN coordinate lands on the border layer 0
        # of its axis (the outside value of a cost map), with no separate NaN pass
        np.fmax(f, 0.0, out=f)
        np.fmin(f, self._hi[:, None], out=f)
        flat = self._strides @ f                       # one BLAS gemv for the 3 axes
        return flat.astype(np.intp).reshape(lead)

    def index(self, points: np.ndarray) -> np.ndarray:
        """Flat padded indices (...) of points (..., 3)."""
        pts = np.asarray(points, dtype=float)
        lead = pts.shape[:-1]
        return self.index_xyz(pts.reshape(-1, 3).T).reshape(lead)


#: How eq. (8) samples the cost map (:class:`RobotMapCost`).
STATE_COST_SAMPLES = ('volume', 'centres')


def ball_offsets(radius: float, resolution: float) -> np.ndarray:
    """
    Voxel offsets (n, 3) of the cubes a sphere of ``radius`` centred in voxel u may reach.

    Offset o is in the ball when ``|max(|o| - 1, 0)| * resolution < radius`` (per axis, then
    the Euclidean norm): the distance between the cubes of voxels u and u + o is below the
    radius, so for a centre anywhere in u's cube (the nearest-voxel lookup does not know where)
    every voxel the sphere enters is in the ball. Always holds (0, 0, 0).
    """
    w = int(math.ceil(float(radius) / float(resolution))) + 1
    o = np.arange(-w, w + 1)
    g = np.maximum(np.abs(o) - 1.0, 0.0) * float(resolution)
    d2 = g[:, None, None] ** 2 + g[None, :, None] ** 2 + g[None, None, :] ** 2
    idx = np.argwhere(d2 < float(radius) ** 2) - w
    if not len(idx):
        idx = np.zeros((1, 3), dtype=int)
    return idx.astype(int)


def dilate_max(values: np.ndarray, radii: Sequence[float], resolution: float,
               outside: float | None) -> list[np.ndarray]:
    """
    Return the largest value within each radius of every voxel (a grey dilation per radius).

    Parameters
    ----------
    values
        A layer (nx, ny, nz).
    radii
        Ball radii, metres (see :func:`ball_offsets` for which voxels a ball holds).
    resolution
        Voxel edge, metres.
    outside
        Value beyond the grid (the cost map's ``outside``); ``None``: the nearest grid voxel's
        value (the map extended beyond its edge, :class:`CostMap` ``outside='edge'``).

    Returns
    -------
    list of numpy.ndarray
        One array of ``values.shape`` per radius, in the order given; equal to the maximum over
        :func:`ball_offsets` of each radius. Computed separably: the ball is the 3x3x3 cube
        dilated by the voxel-centre ball {q : |q| res < r}, whose slices along z are unions of
        rectangles, each a separable running maximum (``scipy.ndimage.maximum_filter1d``),
        so a map costs tens of array passes instead of one per offset.

    """
    from scipy import ndimage

    vals = np.asarray(values, dtype=float)
    res = float(resolution)
    out_v = 0.0 if outside is None else float(outside)
    edge = outside is None
    if not len(radii):
        return []

    def run_max(arr: np.ndarray, half: int, axis: int) -> np.ndarray:
        if half == 0:
            return arr
        if edge:
            return ndimage.maximum_filter1d(arr, 2 * half + 1, axis=axis, mode='nearest')
        return ndimage.maximum_filter1d(arr, 2 * half + 1, axis=axis, mode='constant',
                                        cval=out_v)

    def inside(q2: int, r: float) -> bool:
        return q2 * res * res < r * r

    cube = vals
    for axis in range(3):
        cube = run_max(cube, 1, axis)
    wz = max(int(math.ceil(float(r) / res)) for r in radii)
    nz = vals.shape[2]
    rows: dict[int, np.ndarray] = {}
    rects: dict[tuple[int, int], np.ndarray] = {}

    def rect(a: int, b: int) -> np.ndarray:
        """Return the cube-dilated map's max over |ox| <= a, |oy| <= b, padded by wz in z."""
        if (a, b) not in rects:
            if a not in rows:
                rows[a] = run_max(cube, a, 0)
            pad = ((0, 0), (0, 0), (wz, wz))
            rm = run_max(rows[a], b, 1)
            rects[(a, b)] = np.pad(rm, pad, mode='edge') if edge else \
                np.pad(rm, pad, mode='constant', constant_values=out_v)
        return rects[(a, b)]

    out: list[np.ndarray] = []
    for r in (float(x) for x in radii):
        if not inside(0, r):          # r = 0: the voxel itself
            out.append(vals.copy())
            continue
        w = int(math.ceil(r / res))
        acc = None
        for dz in range(-w, w + 1):
            if not inside(dz * dz, r):
                continue
            spans = []                # (a, b): the largest b with dz^2 + a^2 + b^2 inside
            for a in range(w + 1):
                if not inside(dz * dz + a * a, r):
                    break
                b = 0
                while inside(dz * dz + a * a + (b + 1) ** 2, r):
                    b += 1
                spans.append((a, b))
            for k, (a, b) in enumerate(spans):
                if k + 1 < len(spans) and spans[k + 1][1] == b:
                    continue          # contained in the next, wider rectangle
                sl = rect(a, b)[:, :, wz + dz:wz + dz + nz]
                acc = sl.copy() if acc is None else np.maximum(acc, sl, out=acc)
        out.append(acc)
    return out


class RobotMapCost:
    """
    Eq. (8) as a batch cost term plus a static-obstacle clearance penalty.

    Per configuration s: ``weight * sum_p costmap_p(p(s)) + obstacle_weight * sum_p max(0,
    radius_p + margin - d(p(s)))^2 / margin^2`` where p(s) are the robot sample points and
    d the signed distance to the nearest static obstacle (looked up on the cost map's grid;
    nearest voxel, so +- half a voxel). The obstacle term is graded (not just the 0/1 of eq. 5)
    so that sampled rollouts can tell "deeper" from "shallower" collisions.

    ``samples`` says where eq. (8) reads the cost map for each sample sphere (centre p,
    radius r):

    * ``volume`` (default): the largest cost over the sphere's volume, i.e. the cost map
      grey-dilated by a ball of radius r (:func:`dilate_max`, one dilated map per distinct
      radius, computed once per map) read at the nearest voxel of p. The ball holds every voxel
      that a sphere centred anywhere in p's voxel can enter (:func:`ball_offsets`; so it is
      conservative by up to a voxel diagonal), so a sphere whose volume reaches into the
      human region pays for it although its centre is outside, and a waypoint whose spheres
      all read the map's free cost keeps the robot's volume out. Same lookup cost per sphere
      as ``centres``.
    * ``centres``: the cost at the centre only (the model of the paper's eq. 8 on the link
      axes; the arm's surface may sweep into the region while every centre stays out).

    Parameters
    ----------
    robot
        :class:`hacoll_ros.core.robot.robot_model.RobotModel`.
    cost_map
        The combined cost map (eq. 6 or 7), in the robot's workspace frame.
    weight
        Factor on the cost-map sum.
    obstacle_distance
        Signed distance to static obstacles on ``cost_map.grid``, metres (None = no term).
    obstacle_weight
        Weight of the clearance penalty.
    margin
        Clearance demanded beyond each sample sphere's radius, metres (> 0).
    samples
        ``volume`` or ``centres`` (see above).
    volume_margin
        With ``volume``: metres added to every sphere radius of the dilation (>= 0). The cost
        is read at the waypoints only; a margin keeps the spheres' sweep between neighbouring
        waypoints and the links' surface in the map's lowest-cost fringe out too.

    """

    def __init__(self, robot, cost_map: CostMap, weight: float = 1.0,
                 obstacle_distance: np.ndarray | None = None, obstacle_weight: float = 50.0,
                 margin: float = 0.02, samples: str = 'volume',
                 volume_margin: float = 0.0) -> None:
        if samples not in STATE_COST_SAMPLES:
            raise ConfigError(f'state cost samples must be one of {STATE_COST_SAMPLES}, got '
                              f'{samples!r}')
        if not (np.isfinite(volume_margin) and volume_margin >= 0):
            raise ConfigError(f'volume margin must be >= 0 m, got {volume_margin!r}')
        self.volume_margin = float(volume_margin)
        self.robot = robot
        self.cost_map = cost_map
        self.samples = samples
        self.lookup = VoxelLookup(cost_map.grid)
        self.weight = float(weight)
        radii = np.asarray(robot.point_radii, dtype=float)
        if samples == 'volume':
            levels, slot = np.unique(radii, return_inverse=True)
            maps = dilate_max(cost_map.values, (levels + self.volume_margin).tolist(),
                              cost_map.grid.resolution,
                              cost_map.outside)
            self._cost = np.concatenate([self.lookup.pad(m, cost_map.outside) for m in maps])
            #: offset of each sample point's dilated map in ``_cost``
            self._slot = (slot.reshape(-1) * int(np.prod(self.lookup._shape))).astype(np.intp)
        else:
            self._cost = self.lookup.pad(cost_map.values, cost_map.outside)
            self._slot = None
        self._dist = None if obstacle_distance is None else self.lookup.pad(obstacle_distance)
        self.obstacle_weight = float(obstacle_weight)
        if not margin > 0:
            raise ConfigError('clearance margin must be > 0 m')
        self.margin = float(margin)
        self._clear = radii + self.margin
        self._fused, self._fused_slot = self._fuse(radii)

    def _fuse(self, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Return one padded table per distinct sphere radius of the whole per-point cost.

        ``weight * costmap + obstacle_weight * max(0, r + margin - d)^2 / margin^2`` at every
        voxel, so :meth:`__call__` reads each sample point once (the same nearest voxel as
        :meth:`point_costs`, so the same values up to the order of the additions).
        """
        levels, slot = np.unique(radii, return_inverse=True)
        size = int(np.prod(self.lookup._shape))
        tables = []
        for i, r in enumerate(levels):
            if self._slot is None:
                cost = self._cost
            else:
                first = int(np.flatnonzero(slot.reshape(-1) == i)[0])
                cost = self._cost[self._slot[first]:self._slot[first] + size]
            table = self.weight * cost
            if self._dist is not None:
                pen = np.maximum(r + self.margin - self._dist, 0.0)
                table = table + self.obstacle_weight * (pen * pen * (1.0 / self.margin ** 2))
            tables.append(table)
        return np.concatenate(tables), (slot.reshape(-1) * size).astype(np.intp)

    def point_costs(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cost-map value and clearance penalty per sample point, each (n, P), of q (n, dof)."""
        q = np.asarray(q, dtype=float)
        pts = self.robot.sample_points_xyz(q.reshape(-1, self.robot.dof))
        idx = self.lookup.index_xyz(pts)
        cost = self._cost[idx if self._slot is None else idx + self._slot]
        if self._dist is None:
            return cost, np.zeros_like(cost)
        pen = np.maximum(self._clear - self._dist[idx], 0.0)
        return cost, pen * pen * (1.0 / self.margin ** 2)

    def __call__(self, rollouts: np.ndarray) -> np.ndarray:
        """Cost per waypoint (K, T) of rollouts (K, T, dof)."""
        lead = rollouts.shape[:-1]
        q = np.asarray(rollouts, dtype=float).reshape(-1, rollouts.shape[-1])
        return self.points_cost(self.robot.sample_points_xyz(q)).reshape(lead)

    def points_cost(self, pts: np.ndarray) -> np.ndarray:
        """Cost (n,) of n configurations from their sample points (3, n, P), metres."""
        idx = self.lookup.index_xyz(pts)
        idx += self._fused_slot
        return self._fused[idx].sum(axis=1)

    def with_points_terms(self, terms: Sequence[Callable[[np.ndarray], np.ndarray]]
                          ) -> CostTerm:
        """
        Return one cost term: this map's cost plus ``terms`` read from the same points.

        Each term maps the sample points (3, n, P) of n configurations to a cost (n,) (e.g.
        :meth:`hacoll_ros.core.execution.monitor.LiveConstraint.points_cost`), so the robot's
        forward kinematics is computed once per rollout batch for all of them.
        """
        terms = tuple(terms)

        def total(rollouts: np.ndarray) -> np.ndarray:
            lead = rollouts.shape[:-1]
            q = np.asarray(rollouts, dtype=float).reshape(-1, rollouts.shape[-1])
            pts = self.robot.sample_points_xyz(q)
            out = self.points_cost(pts)
            for term in terms:
                out = out + term(pts)
            return out.reshape(lead)

        return total


class Stomp:
    """
    The STOMP optimizer for a fixed number of waypoints and a state cost.

    Parameters
    ----------
    state_cost
        Batch cost term (K, T, dof) -> (K, T); use :func:`sum_costs` to combine terms.
    options
        :class:`StompOptions`.

    """

    def __init__(self, state_cost: CostTerm, options: StompOptions | None = None) -> None:
        self.state_cost = state_cost
        self.options = options or StompOptions()
        W = self.options.num_waypoints
        N = W - 2
        A = acceleration_matrix(W)
        R = A.T @ A
        Rinv = np.linalg.inv(R)
        Rinv = 0.5 * (Rinv + Rinv.T)
        self._noise_L = np.linalg.cholesky(Rinv / Rinv.max())  # (N, N)
        self._M = Rinv / Rinv.max(axis=0, keepdims=True) / N    # columns peak at 1/N
        self._N = N

    def total_cost(self, traj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State and control cost sums of trajectories (G, W, dof): two arrays (G,)."""
        state = self.state_cost(traj).sum(axis=-1)
        ctrl = control_cost(traj, self.options.control_cost_weight).sum(axis=-1)
        return state, ctrl

    def optimize(self, initial: np.ndarray, rng: np.random.Generator,
                 cancel: Callable[[], bool] | threading.Event | None = None,
                 progress: ProgressCallback | None = None) -> StompResult:
        """Optimize one trajectory (W, dof); its first and last waypoints stay fixed."""
        return self.optimize_batch(np.asarray(initial, dtype=float)[None], rng, cancel,
                                   progress)[0]

    def optimize_batch(self, initials: np.ndarray,
                       rng: np.random.Generator | Sequence[np.random.Generator],
                       cancel: Callable[[], bool] | threading.Event | None = None,
                       progress: ProgressCallback | None = None) -> list[StompResult]:
        """
        Optimize G independent trajectories (G, W, dof) in one batched run.

        Parameters
        ----------
        initials
            Initial trajectories, rad, (G, W, dof); W must equal ``options.num_waypoints``.
        rng
            Source of all noise (runs are reproducible by seed): one Generator for the whole
            batch, or one per initial trajectory - then each trajectory's noise comes from its
            own Generator only, and (without abandoning) its result equals
            :meth:`optimize` of it alone with that Generator.
        cancel
            A ``threading.Event`` or a callable returning True to stop; checked every
            iteration. The best trajectory so far is returned with status ``'canceled'``.
        progress
            Called after every iteration with (iteration, best cost over the guesses).

        Returns
        -------
        list of StompResult
            One per initial trajectory, in order.

        """
        opts = self.options
        theta = np.array(initials, dtype=float)
        if theta.ndim != 3 or theta.shape[1] != opts.num_waypoints:
            raise ConfigError(f'initial trajectories must be (G, {opts.num_waypoints}, dof), '
                              f'got {theta.shape}')
        if not np.all(np.isfinite(theta)):
            raise ConfigError('initial trajectories contain NaN or inf')
        G, W, D = theta.shape
        rngs = None
        if not isinstance(rng, np.random.Generator):
            rngs = list(rng) if isinstance(rng, (list, tuple)) else []
            if len(rngs) != G or not all(isinstance(r, np.random.Generator) for r in rngs):
                raise ConfigError('STOMP needs an explicit numpy.random.Generator (or one per '
                                  'initial trajectory)')
        K = opts.num_rollouts
        reuse = min(opts.reused_rollouts, K)
        sigma0 = np.broadcast_to(np.asarray(opts.noise_stddev, dtype=float), (D,)).copy()
        noise_scale = 1.0
        h = opts.sensitivity
        wc = opts.control_cost_weight

        state, ctrl = self.total_cost(theta)
        best_cost = state + ctrl
        best_state, best_ctrl = state.copy(), ctrl.copy()
        best_traj = theta.copy()
        initial_cost = best_cost.copy()
        history = [[float(c)] for c in best_cost]
        active = np.ones(G, dtype=bool)
        step = np.full(G, opts.step_size)
        status = [STATUS_MAX_ITERATIONS] * G
        iterations = np.zeros(G, dtype=int)
        prev_rollouts = None  # (G, reuse, W, D) parameters of the best previous rollouts
        prev_costs = None     # (G, reuse, W)
        it = 0
        for it in range(1, opts.max_iterations + 1):
            if is_cancelled(cancel):
                for g in np.flatnonzero(active):
                    status[g] = STATUS_CANCELED
                LOG.debug('STOMP cancelled at iteration %d', it)
                break
            act = np.flatnonzero(active)
            A_ = len(act)
            th = theta[act]                                               # (A, W, D)
            if rngs is None:
                z = rng.standard_normal((A_, K, D, self._N))
            else:
                z = (rngs[act[0]].standard_normal((1, K, D, self._N)) if A_ == 1 else
                     np.stack([rngs[g].standard_normal((K, D, self._N)) for g in act]))
            # eps = L z per joint: (A*K*D, N) @ L^T, then to (A, K, N, D)
            eps_int = (z.reshape(-1, self._N) @ self._noise_L.T).reshape(A_, K, D, self._N)
            eps_int = eps_int.transpose(0, 1, 3, 2) * (sigma0 * noise_scale)
            rollouts = np.repeat(th[:, None], K, axis=1)
            rollouts[:, :, 1:-1, :] += eps_int
            S = self.state_cost(rollouts.reshape(A_ * K, W, D)).reshape(A_, K, W)
            S = S + control_cost(rollouts, wc)
            if prev_rollouts is not None and reuse:
                rollouts = np.concatenate([rollouts, prev_rollouts[act]], axis=1)
                S = np.concatenate([S, prev_costs[act]], axis=1)
            eps = rollouts - th[:, None]                                  # (A, K', W, D)
            smin = S.min(axis=1, keepdims=True)
            smax = S.max(axis=1, keepdims=True)
            span = np.where(smax - smin > 1e-12, smax - smin, 1.0)
            P = np.exp(-h * (S - smin) / span)
            P /= P.sum(axis=1, keepdims=True)
            raw = np.sum(P[..., None] * eps, axis=1)[:, 1:-1, :]          # (A, N, D)
            delta = np.matmul(self._M, raw)                               # (A, N, D)
            cand = th.copy()
            cand[:, 1:-1, :] += step[act][:, None, None] * delta
            c_state, c_ctrl = self.total_cost(cand)
            c_total = c_state + c_ctrl
            # keep the best rollouts (by summed cost) for the next iteration
            if reuse:
                order = np.argsort(S.sum(axis=2), axis=1)[:, :reuse]
                rows = np.arange(A_)[:, None]
                keep_r = rollouts[rows, order]                             # (A, reuse, W, D)
                keep_s = S[rows, order]
                if prev_rollouts is None:
                    prev_rollouts = np.zeros((G, reuse, W, D))
                    prev_costs = np.zeros((G, reuse, W))
                prev_rollouts[act] = keep_r
                prev_costs[act] = keep_s
            for n, g in enumerate(act):
                iterations[g] = it
                if c_total[n] < best_cost[g]:
                    best_cost[g] = c_total[n]
                    best_state[g] = c_state[n]
                    best_ctrl[g] = c_ctrl[n]
                    best_traj[g] = cand[n]
                    theta[g] = cand[n]       # accept; otherwise revert (theta unchanged)
                    step[g] = min(opts.step_size, 1.5 * step[g])
                else:                        # overshoot: shorter steps until one improves
                    step[g] = max(opts.step_size * 1e-2, 0.5 * step[g])
                history[g].append(float(best_cost[g]))
                hist = history[g]
                if it >= max(opts.min_iterations, opts.convergence_patience):
                    old = hist[-1 - opts.convergence_patience]
                    if old - hist[-1] <= opts.convergence_tol * max(abs(old), 1e-12):
                        active[g] = False
                        status[g] = STATUS_CONVERGED
            if it == opts.abandon_iteration and active.sum() > opts.abandon_keep:
                act = np.flatnonzero(active)
                order = act[np.argsort(best_cost[act], kind='stable')]
                for g in order[opts.abandon_keep:]:
                    active[g] = False
                    status[g] = STATUS_ABANDONED
                LOG.debug('STOMP abandoned %d of %d starts at iteration %d',
                          len(order) - opts.abandon_keep, len(order), it)
            noise_scale = max(noise_scale * opts.noise_decay, opts.min_noise_fraction)
            if progress is not None:
                progress(it, float(best_cost.min()))
            if not active.any():
                break
        results = []
        for g in range(G):
            results.append(StompResult(
                status=status[g], trajectory=best_traj[g], cost=float(best_cost[g]),
                state_cost=float(best_state[g]), control_cost=float(best_ctrl[g]),
                iterations=int(iterations[g]), cost_history=np.asarray(history[g]),
                initial_cost=float(initial_cost[g])))
        return results
