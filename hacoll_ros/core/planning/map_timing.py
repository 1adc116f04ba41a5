"""
Human-aware timing from the occupancy map: a speed bound where the arm passes the person's region.

ISO/TS 15066 speed and separation monitoring (REFERENCES.md) applied at plan time to the region
the person usually occupies (H > 0; with the cost layers' ``occupied_min_count`` the region
H >= that count, the region of the sdf of eq. 3): at every configuration of the path the arm
moves no faster than it may and still come to rest before a person stepping out of that region
at ``human_speed`` reaches it. With the robot's speed v (the fastest sample sphere's Cartesian
speed, m/s) and the protective separation distance

    S_p(v) = v_h (T_r + T_s) + v T_r + S_s + C + Z,

the allowed speed is the largest v with S_p(v) <= d, d being the distance from the robot's volume
(each sample sphere with its radius) to the region. The stop is modelled as the live monitor's
brake (:func:`hacoll_ros.core.execution.monitor.brake`): every joint decelerates at 0.9 of its
acceleration limit, T2 = max_j |qdot_j| / (0.9 a_j), with two 0.1 s acceleration ramps, so T_s = T2
+ 0.2 s (as :func:`hacoll_ros.core.execution.monitor.protective_horizon`) and the distance
travelled while braking is S_s = v (T2 + 0.2 s) / 2 (the brake's velocity falls linearly over T2,
smoothed by the ramps; half of the ramps' 0.2 s is the profile's exact extra time, the other half a
margin). Along a path q(s) with path speed sdot, v = c_v sdot and T2 = c_T sdot, so S_p is a
quadratic in sdot and the bound on sdot its positive root.

Floor (``min_speed_fraction``): where the region is nearer than even the reaction at rest allows
(d <= v_h (T_r + 0.2 s) + C + Z, the constant part of S_p, or d < 0 inside it), the map cannot
promise a stop at any speed; the bound is then the speed at which the fastest joint moves at
``min_speed_fraction`` of its velocity limit (never zero, so the parameterization stays
feasible) and the live monitor (``stomp_planner``'s execution monitoring) protects the person.

d is the signed distance field of the cost layers (``CostLayers.sdf``, the one EDT:
:func:`hacoll_ros.core.maps.cost_layers.signed_distance`) read trilinearly at the sphere centres,
minus the radii; a centre outside the grid reads the nearest border value minus its distance to
the grid (the distance to the region is 1-Lipschitz, so that is a lower bound).

:func:`speed_limit` is the pure bound of one or many configurations with their velocities;
:class:`MapSpeedBound` binds it to a robot, a distance field and the joint limits, and is what
:func:`hacoll_ros.core.planning.timing.time_parameterize` takes as ``speed_bound``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import map_coordinates

from hacoll_ros.core.config import checked_flag, checked_number
from hacoll_ros.core.errors import ConfigError

#: Planner methods the bound may apply to (``MapTimingOptions.methods``).
MAP_TIMING_METHODS = ('rrt', 'occ', 'occ_sdf')
#: Fraction of the acceleration limit the monitor's brake decelerates at.
BRAKE_DECELERATION = 0.9
#: s, the brake's two acceleration ramps (0.1 s each, as the monitor's brake and horizon).
BRAKE_RAMPS = 0.2
#: rad, step of the finite difference of the sample spheres along a velocity.
_FD_STEP = 1e-4


@dataclass(frozen=True)
class MapTimingOptions:
    """
    Options of the human-aware timing from the map (``planner.map_timing``).

    Parameters
    ----------
    enabled
        Bound the speed near the person's usual region (default False: the timing is the
        unconstrained time-optimal one, exactly as without this option).
    human_speed
        v_h, m/s, the person's speed towards the arm (ISO/TS 15066's default 1.6 m/s).
    reaction_time
        T_r, s: from the person leaving the region to the arm starting to brake. Default
        0.2 s = the live monitor's ``prediction_horizon`` (0.1 s, tracking and decision) +
        its ``lead_time`` (0.1 s, where the stop joins the running motion).
    separation_distance
        C, m, the least gap kept (the live monitor's ``separation_distance``, 0.15 m).
    uncertainty
        Z_d + Z_r, m, sensing and robot position uncertainty (default 0: the map's distance
        field and the robot's spheres already include their voxel and radius margins).
    min_speed_fraction
        The floor in (0, 1]: the bound never asks the fastest joint to move slower than this
        fraction of its velocity limit (0.1: pi / 10 rad/s for a UR; where the region is too
        near for any stop from the map, the live monitor takes over).
    methods : tuple of str
        Planner methods (``rrt``, ``occ``, ``occ_sdf``) whose plans get the bound when
        ``enabled``; default all three.

    """

    enabled: bool = False
    human_speed: float = 1.6
    reaction_time: float = 0.2
    separation_distance: float = 0.15
    uncertainty: float = 0.0
    min_speed_fraction: float = 0.1
    methods: tuple[str, ...] = MAP_TIMING_METHODS

    def __post_init__(self) -> None:
        object.__setattr__(self, 'enabled', checked_flag('map_timing', 'enabled',
                                                         self.enabled))
        for name, strict in (('human_speed', False), ('reaction_time', False),
                             ('separation_distance', False), ('uncertainty', False),
                             ('min_speed_fraction', True)):
            object.__setattr__(self, name, checked_number('map_timing', name,
                                                          getattr(self, name), strict))
        if self.min_speed_fraction > 1.0:
            raise ConfigError('map_timing min_speed_fraction must be in (0, 1], got '
                              f'{self.min_speed_fraction!r}')
        methods = (self.methods,) if isinstance(self.methods, str) else self.methods
        try:
            methods = tuple(methods)
        except TypeError:
            methods = (methods,)
        bad = [m for m in methods if m not in MAP_TIMING_METHODS]
        if bad or len(set(methods)) != len(methods):
            raise ConfigError(f'map_timing methods must be distinct names of '
                              f'{MAP_TIMING_METHODS}, got {self.methods!r}')
        object.__setattr__(self, 'methods', methods)

    def applies_to(self, method: str) -> bool:
        """Tell whether a plan of ``method`` gets the bound."""
        return self.enabled and method in self.methods

    @property
    def rest_distance(self) -> float:
        """Return the constant part of S_p, m: v_h (T_r + ramps) + C + Z (the floor below it)."""
        return self.human_speed * (self.reaction_time + BRAKE_RAMPS) + \
            self.separation_distance + self.uncertainty


class HumanDistance:
    """
    Signed distance (m) to the person's usual region on a voxel grid, queried at points.

    ``sdf`` is the field of :func:`hacoll_ros.core.maps.cost_layers.signed_distance` (negative
    inside, positive outside, at the voxel centres); :meth:`query` reads it trilinearly.
    """

    def __init__(self, grid, sdf: np.ndarray) -> None:
        self.grid = grid
        self.sdf = np.ascontiguousarray(grid.check_array(sdf, 'human distance'), dtype=float)
        if not np.all(np.isfinite(self.sdf)):
            raise ConfigError('human distance field must be finite')
        res = float(grid.resolution)
        self._lo = np.asarray(grid.origin, dtype=float) + 0.5 * res
        self._hi = self._lo + (np.asarray(grid.shape, dtype=float) - 1.0) * res
        #: True when the grid holds some of the region (else the bound never binds).
        self.occupied = bool(np.any(self.sdf < 0.0))

    @classmethod
    def from_layers(cls, layers: Any) -> 'HumanDistance':
        """From :class:`~hacoll_ros.core.maps.cost_layers.CostLayers` (their sdf and grid)."""
        return cls(layers.grid, layers.sdf)

    @classmethod
    def from_counts(cls, counts: np.ndarray, grid, min_count: int = 1,
                    threads: int = 2) -> 'HumanDistance':
        """From occupancy counts H: the region H >= ``min_count`` (the cost layers' EDT)."""
        from hacoll_ros.core.maps.cost_layers import signed_distance
        H = np.asarray(grid.check_array(counts, 'occupancy counts'))
        return cls(grid, signed_distance(H >= int(min_count), grid.resolution, threads))

    def query(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) at points (..., 3) in the grid frame; shape (...)."""
        p = np.asarray(points, dtype=float)
        flat = p.reshape(-1, 3)
        clamped = np.clip(flat, self._lo, self._hi)
        u = (clamped - self._lo) / float(self.grid.resolution)
        out = map_coordinates(self.sdf, u.T, order=1, mode='nearest')
        out -= np.linalg.norm(flat - clamped, axis=1)
        return out.reshape(p.shape[:-1])


def speed_limit(distance: np.ndarray, sphere_speed: np.ndarray, brake_time: np.ndarray,
                joint_speed: np.ndarray, options: MapTimingOptions) -> np.ndarray:
    """
    Largest factor k (..,) by which a motion may be sped up (k < 1: must be slowed).

    For a configuration moving with joint velocities v (any magnitude): ``distance`` d (m)
    from its spheres to the region, ``sphere_speed`` c_v (m/s) of its fastest sphere,
    ``brake_time`` c_T = max_j |v_j| / (0.9 a_j) (s) and ``joint_speed`` max_j |v_j| / vmax_j
    (the fraction of the velocity limit). Returns max(k_ssm, k_floor): k_ssm the positive
    root of S_p(k) = d (module notes; 0 when d is at or below the rest distance, inf for a
    configuration at rest), k_floor = ``min_speed_fraction`` / joint_speed.
    """
    d = np.asarray(distance, dtype=float)
    cv = np.asarray(sphere_speed, dtype=float)
    ct = np.asarray(brake_time, dtype=float)
    o = options
    a = 0.5 * cv * ct
    b = o.human_speed * ct + cv * (o.reaction_time + 0.5 * BRAKE_RAMPS)
    slack = d - o.rest_distance
    with np.errstate(divide='ignore', invalid='ignore'):
        root = np.where(a > 1e-300,
                        2.0 * slack / (b + np.sqrt(b * b + 4.0 * a * np.maximum(slack, 0.0))),
                        np.where(b > 1e-300, slack / b, np.inf))
        k = np.where(slack > 0.0, root, 0.0)
        floor = np.where(np.asarray(joint_speed) > 1e-300,
                         o.min_speed_fraction / np.asarray(joint_speed, dtype=float), np.inf)
    return np.maximum(k, floor)


class MapSpeedBound:
    """
    The bound of :mod:`map_timing` for one robot, distance field and set of joint limits.

    Calling it with configurations q (N, dof) and joint velocities v (N, dof) returns the largest
    factor (N,) by which each v may be multiplied and keep S_p <= d (or the floor):
    :func:`hacoll_ros.core.planning.timing.time_parameterize` calls it with the path tangent dq/ds
    to get the path-speed bound, and with the timed velocities to check the result.
    """

    def __init__(self, robot, distance: HumanDistance, options: MapTimingOptions,
                 max_velocity: np.ndarray, max_acceleration: np.ndarray) -> None:
        self.robot = robot
        self.distance = distance
        self.options = options
        self.vmax = np.broadcast_to(np.asarray(max_velocity, dtype=float), (robot.dof,))
        self.amax = np.broadcast_to(np.asarray(max_acceleration, dtype=float), (robot.dof,))
        self.radii = np.asarray(robot.point_radii, dtype=float)

    def clearance(self, q: np.ndarray) -> np.ndarray:
        """Return d (N,), m: least (sdf at a sphere centre - its radius) per configuration."""
        pts = self.robot.sample_points(np.asarray(q, dtype=float).reshape(-1, self.robot.dof))
        return np.min(self.distance.query(pts) - self.radii, axis=1)

    def terms(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """Return (d, c_v, c_T, joint speed fraction), each (N,), of (q, v) pairs (N, dof)."""
        q = np.asarray(q, dtype=float).reshape(-1, self.robot.dof)
        v = np.asarray(v, dtype=float).reshape(-1, self.robot.dof)
        n = np.linalg.norm(v, axis=1)
        unit = v / np.maximum(n, 1e-300)[:, None]
        both = np.concatenate([q, q + _FD_STEP * unit, q - _FD_STEP * unit])
        pts = self.robot.sample_points(both).reshape(3, len(q), -1, 3)
        d = np.min(self.distance.query(pts[0]) - self.radii, axis=1)
        cv = np.max(np.linalg.norm(pts[1] - pts[2], axis=2), axis=1) / (2 * _FD_STEP) * n
        ct = np.max(np.abs(v) / (BRAKE_DECELERATION * self.amax), axis=1)
        frac = np.max(np.abs(v) / self.vmax, axis=1)
        return d, cv, ct, frac

    def __call__(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return the largest speed-up factor (N,) of velocities v (N, dof) at q (N, dof)."""
        return speed_limit(*self.terms(q, v), self.options)
