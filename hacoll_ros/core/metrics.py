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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hacoll_ros.core.costmap import CostMap
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.timing import TimedTrajectory

#: Waypoints of the paper's metrics.
METRIC_WAYPOINTS = 30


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
