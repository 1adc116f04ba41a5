"""
Evaluation metrics of Section III: trajcost (eq. 9), trajlen (eq. 10), execution time.

All metrics look at the trajectory at ``num`` instants evenly spaced in execution time (the
paper: 30), both ends included, so trajectories of different planners are compared on the same
footing whatever their waypoint count or timing:

* ``trajcost = sum_i cost(s_i)`` with cost(s) of eq. (8), the cost map summed over the robot's
  sample points (:meth:`CostMap.query`; the paper measures it in the ``occ_sdf`` map);
* ``trajlen = sum_i |x_e(s_i) - x_e(s_{i-1})|``, the end-effector path length, metres;
* execution time, s;
* penetration share: the fraction of robot sample points (over those instants) in voxels with
  H > 0, i.e. inside the region the human was seen in.

Robot-volume intrusion (:func:`volume_intrusion`) instead looks at the executed motion densely
(the timed splines every ``time_step`` s, refined until no sample point moves more than half a
voxel between samples) and at the robot's volume, its sample spheres with their radii:

* the human region O is the union of the closed voxel cubes (edge = the grid resolution,
  centred on the voxel centres) with ``H >= min_count`` (default 1: H > 0); so O's boundary lies
  half a voxel from the centres of its outermost voxels, the convention of the sdf layer
  (:func:`hacoll_ros.core.maps.cost_layers.signed_distance`). Outside the grid nothing is occupied.
* d(c) is the exact Euclidean distance from a sphere centre c to O when c is outside O, and
  minus its distance to the complement of O (free voxels and everything outside the grid) when
  c is inside; the intrusion depth of a sphere of radius r is ``max(0, r - d(c))``, metres.
* ``depth`` is the largest intrusion of any sphere over the motion, ``fraction`` the share of
  time samples in which some sphere intrudes (depth > 1e-9 m).

The distance is computed over the voxels within ceil(r_max / resolution) voxels of the centre's
voxel, which holds every cube closer than r_max; a centre buried deeper than that inside O gets
the lower bound r + that reach.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from hacoll_ros.core.maps.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.planning.timing import TimedTrajectory

#: Waypoints of the paper's metrics.
METRIC_WAYPOINTS = 30

#: Sampling step of the executed motion for :func:`volume_intrusion`, s.
INTRUSION_TIME_STEP = 0.01

#: Depth (m) above which a sphere counts as intruding in :attr:`VolumeIntrusion.fraction`.
INTRUSION_TOLERANCE = 1e-9


def metric_configurations(traj: TimedTrajectory | np.ndarray,
                          num: int = METRIC_WAYPOINTS) -> np.ndarray:
    """
    Return configurations (num, dof) evenly spaced in time.

    A :class:`TimedTrajectory` is sampled on its splines; a plain waypoint array (W, dof) is
    taken as evenly timed and interpolated linearly.
    """
    if int(num) < 2:
        raise ConfigError('metrics need at least 2 waypoints')
    if isinstance(traj, TimedTrajectory):
        return traj.evenly_spaced(int(num))
    q = np.asarray(traj, dtype=float)
    if q.ndim != 2 or q.shape[0] < 2:
        raise ConfigError(f'waypoints must be (W >= 2, dof), got {q.shape}')
    if q.shape[0] == int(num):
        return q.copy()
    s = np.linspace(0.0, 1.0, q.shape[0])
    t = np.linspace(0.0, 1.0, int(num))
    return np.stack([np.interp(t, s, q[:, j]) for j in range(q.shape[1])], axis=1)


def state_costs(robot, cost_map: CostMap, q: np.ndarray) -> np.ndarray:
    """Eq. (8) per configuration: the cost map summed over the sample points, shape (...)."""
    return cost_map.query(robot.sample_points(np.asarray(q, dtype=float))).sum(axis=-1)


def trajcost(traj: TimedTrajectory | np.ndarray, robot, cost_map: CostMap,
             num: int = METRIC_WAYPOINTS) -> float:
    """Eq. (9): the sum of eq. (8) over ``num`` configurations evenly spaced in time."""
    return float(state_costs(robot, cost_map, metric_configurations(traj, num)).sum())


def trajlen(traj: TimedTrajectory | np.ndarray, robot, num: int = METRIC_WAYPOINTS) -> float:
    """Eq. (10): end-effector path length, metres, over ``num`` instants evenly spaced in time."""
    ee = robot.ee_pose(metric_configurations(traj, num))[:, :3, 3]
    return float(np.linalg.norm(np.diff(ee, axis=0), axis=1).sum())


def execution_time(traj: TimedTrajectory) -> float:
    """Duration of a timed trajectory, s."""
    return traj.duration


def penetration_share(traj: TimedTrajectory | np.ndarray, robot, counts: np.ndarray,
                      grid: VoxelGrid, num: int = METRIC_WAYPOINTS) -> float:
    """Fraction of robot sample points (over ``num`` instants) in voxels with H > 0."""
    H = np.asarray(grid.check_array(counts, 'H'))
    pts = robot.sample_points(metric_configurations(traj, num))
    flat, inside = grid.flat_index(pts)
    occupied = np.zeros(flat.shape, dtype=bool)
    occupied[inside] = H.reshape(-1)[flat[inside]] > 0
    return float(occupied.mean())


@dataclass(frozen=True)
class TrajectoryMetrics:
    """The paper's numbers for one trajectory (NaN where the input was not given)."""

    trajcost: float
    trajlen: float
    exec_time: float
    penetration: float = float('nan')

    def line(self) -> str:
        """``trajcost=... trajlen=... exec_time=...`` (the CLI's summary format)."""
        return (f'trajcost={self.trajcost:.3f} trajlen={self.trajlen:.4f} '
                f'exec_time={self.exec_time:.3f}')


def evaluate(traj: TimedTrajectory, robot, cost_map: CostMap | None = None,
             counts: np.ndarray | None = None, grid: VoxelGrid | None = None,
             num: int = METRIC_WAYPOINTS) -> TrajectoryMetrics:
    """All metrics of a timed trajectory; trajcost needs a cost map, penetration H and grid."""
    cost = trajcost(traj, robot, cost_map, num) if cost_map is not None else float('nan')
    pen = float('nan')
    if counts is not None:
        g = grid if grid is not None else (cost_map.grid if cost_map is not None else None)
        if g is None:
            raise ConfigError('penetration share needs the grid of H')
        pen = penetration_share(traj, robot, counts, g, num)
    return TrajectoryMetrics(cost, trajlen(traj, robot, num), execution_time(traj), pen)


@dataclass(frozen=True)
class VolumeIntrusion:
    """
    Robot-volume intrusion into the human region over a motion (:func:`volume_intrusion`).

    Attributes
    ----------
    depth
        Largest depth (m) by which any sample sphere enters the region (0 = none).
    fraction
        Share of time samples with some sphere intruding.
    samples
        Number of time samples.
    time_of_max
        Time (s; for a waypoint array: path parameter in [0, 1]) of the deepest intrusion.
    point_of_max
        Index of the deepest sphere in ``robot.point_radii`` (-1 when nothing intrudes).

    """

    depth: float
    fraction: float
    samples: int
    time_of_max: float = float('nan')
    point_of_max: int = -1


def sphere_depths(centres: np.ndarray, radii: np.ndarray, occupied: np.ndarray,
                  grid: VoxelGrid) -> np.ndarray:
    """
    Intrusion depth ``max(0, r - d(c))`` (m) of spheres into the occupied voxels.

    Parameters
    ----------
    centres
        Sphere centres, metres, (..., 3) in the grid frame.
    radii
        Their radii, metres, broadcastable to ``centres.shape[:-1]`` (>= 0).
    occupied
        Boolean grid (``grid.shape``): the voxels of the region (see the module docstring for
        the cube convention and d).
    grid
        Geometry of ``occupied``.

    Returns
    -------
    numpy.ndarray
        Depths, shape ``centres.shape[:-1]``; 0 for spheres that do not reach the region.

    """
    occ = np.asarray(grid.check_array(occupied, 'occupied'), dtype=bool)
    c = np.asarray(centres, dtype=float)
    if c.shape[-1:] != (3,):
        raise ConfigError(f'centres must be (..., 3), got {c.shape}')
    lead = c.shape[:-1]
    r = np.broadcast_to(np.asarray(radii, dtype=float), lead).reshape(-1)
    c = c.reshape(-1, 3)
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r)) and np.all(r >= 0)):
        raise ConfigError('sphere centres must be finite and radii >= 0')
    out = np.zeros(len(c))
    if not occ.any() or len(c) == 0:
        return out.reshape(lead)
    res = float(grid.resolution)
    w = max(1, int(math.ceil(float(r.max()) / res - 1e-12)))
    pad = 2 * w + 1
    padded = np.pad(occ, pad, mode='constant', constant_values=False)
    shape = np.asarray(occ.shape)
    off = np.arange(-w, w + 1)
    origin = np.asarray(grid.origin, dtype=float)
    for s in range(0, len(c), 2048):
        cc = c[s:s + 2048]
        rr = r[s:s + 2048]
        u = np.floor((cc - origin) / res).astype(np.int64)
        u = np.clip(u, -(w + 1), shape + w)                       # far points: all-free window
        v = u[:, :, None] + off[None, None, :]                    # (n, 3, 2w+1) voxel indices
        lo = origin[None, :, None] + v * res
        gap = np.maximum(np.maximum(lo - cc[:, :, None], cc[:, :, None] - (lo + res)), 0.0)
        g2 = gap * gap
        d2 = g2[:, 0, :, None, None] + g2[:, 1, None, :, None] + g2[:, 2, None, None, :]
        vi = v + pad
        win = padded[vi[:, 0, :, None, None], vi[:, 1, None, :, None], vi[:, 2, None, None, :]]
        inside = win[:, w, w, w]
        d_out = np.sqrt(np.where(win, d2, np.inf).reshape(len(cc), -1).min(axis=1))
        d_in = np.sqrt(np.where(win, np.inf, d2).reshape(len(cc), -1).min(axis=1))
        d_in = np.minimum(d_in, w * res)       # nothing free within reach: a lower bound
        d = np.where(inside, -d_in, d_out)
        out[s:s + 2048] = np.maximum(rr - d, 0.0)
    return out.reshape(lead)


def _dense_configurations(traj: TimedTrajectory | np.ndarray, robot, time_step: float,
                          max_move: float) -> tuple[np.ndarray, np.ndarray]:
    """Return times and sample points along the motion, none moving > max_move per step."""
    if isinstance(traj, TimedTrajectory):
        end = traj.duration

        def at(t):
            return traj.sample(t)[0]
    else:
        wp = np.asarray(traj, dtype=float)
        if wp.ndim != 2 or wp.shape[0] < 2:
            raise ConfigError(f'waypoints must be (W >= 2, dof), got {wp.shape}')
        end = 1.0
        s = np.linspace(0.0, 1.0, wp.shape[0])

        def at(t):
            return np.stack([np.interp(t, s, wp[:, j]) for j in range(wp.shape[1])], axis=1)
        time_step = 1.0 / (4 * (wp.shape[0] - 1))
    n = max(2, int(math.ceil(end / time_step - 1e-9)) + 1)
    for _ in range(4):
        t = np.linspace(0.0, end, n)
        q = at(t)
        pts = robot.sample_points(q)
        move = float(np.max(np.linalg.norm(np.diff(pts, axis=0), axis=-1))) if n > 1 else 0.0
        if move <= max_move:
            break
        n = int(math.ceil((n - 1) * move / max_move * 1.05)) + 1
    return t, pts


def volume_intrusion(traj: TimedTrajectory | np.ndarray, robot, counts: np.ndarray,
                     grid: VoxelGrid, min_count: int = 1,
                     time_step: float = INTRUSION_TIME_STEP) -> VolumeIntrusion:
    """
    Robot-volume intrusion of a motion into the voxels with ``H >= min_count``.

    Parameters
    ----------
    traj
        The executed motion (a :class:`TimedTrajectory`, sampled on its splines every
        ``time_step`` s or finer) or waypoints (W, dof), interpolated linearly.
    robot
        The arm: ``sample_points`` and ``point_radii`` (its sample spheres).
    counts
        Occupancy counts H on ``grid``.
    grid
        Geometry of H.
    min_count
        H at which a voxel belongs to the human region (1: H > 0).
    time_step
        Largest sampling step of a timed motion, s; refined so that no sample point moves more
        than half a voxel between two samples.

    Returns
    -------
    VolumeIntrusion

    """
    if isinstance(min_count, bool) or int(min_count) != min_count or int(min_count) < 1:
        raise ConfigError(f'min_count must be an integer >= 1, got {min_count!r}')
    if not (np.isfinite(time_step) and time_step > 0):
        raise ConfigError(f'time_step must be > 0 s, got {time_step!r}')
    H = np.asarray(grid.check_array(counts, 'H'))
    t, pts = _dense_configurations(traj, robot, float(time_step), 0.5 * grid.resolution)
    depth = sphere_depths(pts, np.asarray(robot.point_radii, dtype=float), H >= int(min_count),
                          grid)
    per_sample = depth.max(axis=1)
    if not np.any(per_sample > INTRUSION_TOLERANCE):
        return VolumeIntrusion(0.0, 0.0, len(t))
    i, p = np.unravel_index(int(np.argmax(depth)), depth.shape)
    return VolumeIntrusion(float(depth[i, p]),
                           float(np.mean(per_sample > INTRUSION_TOLERANCE)), len(t),
                           float(t[i]), int(p))


def volume_clearance(traj: TimedTrajectory | np.ndarray, robot, sdf: np.ndarray,
                     grid: VoxelGrid, time_step: float = INTRUSION_TIME_STEP) -> float:
    """
    Least clearance (m) of the robot's volume to the human region over a motion.

    The smallest ``sdf(c) - r`` over every sample sphere (centre c, radius r) of the motion
    sampled as :func:`volume_intrusion` does; ``sdf`` is the signed distance to the region
    (:func:`hacoll_ros.core.maps.cost_layers.signed_distance`, m), read by trilinear interpolation
    of its voxel-centre values (exact on the boundary faces, within a few mm elsewhere) and,
    outside the grid, at the nearest grid point. Negative: a sphere reaches into the region.

    Parameters
    ----------
    traj
        The executed motion (:class:`TimedTrajectory`) or waypoints (W, dof).
    robot
        The arm: ``sample_points`` and ``point_radii``.
    sdf
        Signed distance to the human region on ``grid``, metres.
    grid
        Geometry of ``sdf``.
    time_step
        Largest sampling step of a timed motion, s (refined to half a voxel per step).

    Returns
    -------
    float
        Metres; ``inf`` when the map has no human region (sdf positive and constant).

    """
    from scipy import ndimage
    field = np.asarray(grid.check_array(sdf, 'sdf'), dtype=float)
    if not (np.isfinite(time_step) and time_step > 0):
        raise ConfigError(f'time_step must be > 0 s, got {time_step!r}')
    if field.size and field.min() == field.max() and field.min() > 0:
        return float('inf')
    _, pts = _dense_configurations(traj, robot, float(time_step), 0.5 * grid.resolution)
    coords = (pts.reshape(-1, 3) - np.asarray(grid.origin, dtype=float)) / grid.resolution - 0.5
    d = ndimage.map_coordinates(field, coords.T, order=1, mode='nearest')
    radii = np.broadcast_to(np.asarray(robot.point_radii, dtype=float),
                            pts.shape[:-1]).reshape(-1)
    return float(np.min(d - radii))
