"""
Time-optimal path parameterization under joint velocity and acceleration bounds (TOPP-RA).

The reachability analysis of Pham & Pham (2018), "A New Approach to Time-Optimal Path
Parameterization Based on Reachability Analysis", for the constraints a planner times with:
per-joint velocity bounds (plus an optional path-speed bound per gridpoint) and per-joint
acceleration bounds (optionally scaled per gridpoint and joint). It is the algorithm of the
``toppra`` library with its first-order interpolation discretization, written for these box
constraints in numpy: every stage's 2-D linear program (variables ``x = sdot^2``, ``u = sddot``)
is solved in closed form from the pairs of its constraint rows. The parts that do not depend on
the next stage's controllable set are computed for all stages at once, and the rows that
cannot bind are dropped before the two sequential passes, which then run on plain floats. A
solve of a planner's path (about 130 gridpoints) takes 1.2-1.5 ms, 3.0-3.8x faster than the
library's per-stage LP calls, with the library's optimum to 1e-4
(``benchmarks/bench_timing.py``, ``test/core/test_topp_box.py``).

Problem, on gridpoints ``s_0 < ... < s_N`` of a path ``q(s)`` (any twice differentiable
callable ``path(s, order)``), ``x_i = sdot(s_i)^2 >= 0``, constant ``u_i`` on
``[s_i, s_{i+1}]`` so that ``x_{i+1} = x_i + 2 (s_{i+1} - s_i) u_i``, rest to rest
(``x_0 = x_N = 0``):

* velocity: ``q'_j(s_i)^2 x_i <= vmax_j^2`` and ``x_i <= bound_i^2``;
* acceleration at stage i: ``|q'_j(s_i) u_i + q''_j(s_i) x_i| <= f_ij amax_j`` and, the
  interpolation scheme, the same at ``s_{i+1}`` with ``x_{i+1} = x_i + 2 delta_i u_i``.

The backward pass computes the controllable sets ``K_i`` (every ``x_i`` from which the end is
reachable at rest; with box constraints ``x = u = 0`` is always allowed, so each starts at 0
and only its upper end is computed), the forward pass takes the largest ``u_i`` that keeps
``x_{i+1}`` in ``K_{i+1}``. The profile is exact for the discretized problem; a path's
continuous limits can still be exceeded slightly between gridpoints (which the caller checks,
as it does with the library).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

#: ``path(s, order)``: positions (order 0), first (1) or second (2) derivative along s, (n, dof).
PathFunction = Callable[[np.ndarray, int], np.ndarray]

#: Below this |coefficient of u| a constraint row bounds x alone.
_TINY = 1e-12

#: Stands for 'no bound' where an inf would meet a 0 (inf * 0 is NaN).
_HUGE = 1e300


@dataclass(frozen=True)
class ConstAccelProfile:
    """
    A rest-to-rest profile with constant path acceleration between gridpoints.

    Attributes
    ----------
    path
        The geometric path ``path(s, order)``.
    gridpoints
        ``s_i``, (N+1,), path parameter.
    sd
        Path speed ``sdot`` at each gridpoint, (N+1,).
    sdd
        Path acceleration on each stage ``[s_i, s_{i+1}]``, (N,).
    times
        Time at each gridpoint, s, (N+1,), from 0.

    """

    path: PathFunction
    gridpoints: np.ndarray
    sd: np.ndarray
    sdd: np.ndarray
    times: np.ndarray

    @property
    def duration(self) -> float:
        """Return the profile's duration, s."""
        return float(self.times[-1])

    def __call__(self, t: np.ndarray, order: int = 0) -> np.ndarray:
        """Joint positions (order 0), velocities (1) or accelerations (2) at times t, (n, dof)."""
        t = np.clip(np.asarray(t, dtype=float).reshape(-1), 0.0, self.duration)
        k = np.clip(np.searchsorted(self.times, t, side='right') - 1, 0, len(self.sdd) - 1)
        tau = t - self.times[k]
        u = self.sdd[k]
        s = self.gridpoints[k] + self.sd[k] * tau + 0.5 * u * tau * tau
        s = np.minimum(s, self.gridpoints[-1])
        if order == 0:
            return np.asarray(self.path(s, 0))
        sdot = self.sd[k] + u * tau
        if order == 1:
            return np.asarray(self.path(s, 1)) * sdot[:, None]
        if order == 2:
            return (np.asarray(self.path(s, 2)) * (sdot * sdot)[:, None]
                    + np.asarray(self.path(s, 1)) * u[:, None])
        raise ValueError(f'order must be 0, 1 or 2, got {order!r}')


def _rows(first: np.ndarray, second: np.ndarray, keep: np.ndarray
          ) -> tuple[list, list, list]:
    """Return the kept entries of two (N, R) arrays as flat lists and the stage offsets (N+1)."""
    off = np.concatenate([[0], np.cumsum(np.count_nonzero(keep, axis=1))]).tolist()
    return first[keep].tolist(), second[keep].tolist(), off


def solve(path: PathFunction, gridpoints: np.ndarray, vmax: np.ndarray, amax: np.ndarray,
          scale: np.ndarray | None = None, speed_bound: np.ndarray | None = None
          ) -> ConstAccelProfile | None:
    """
    Return the time-optimal rest-to-rest profile (module notes), or None if none exists.

    None also when the profile would stand still over a whole stage (both of its gridpoints
    at rest: infinitely slow with constant path acceleration; the ``toppra`` library returns
    hundreds of seconds there), so that the caller falls back to another timing.

    Parameters
    ----------
    path
        ``path(s, order)`` -> (n, dof): the geometric path and its derivatives along s.
    gridpoints
        Strictly increasing path parameters (N+1,), N >= 1, from the path's start to its end.
    vmax, amax
        Joint velocity (rad/s) and acceleration (rad/s^2) bounds, (dof,), > 0.
    scale
        Factors (0, 1] on the acceleration bound: (N+1,) per gridpoint or (N+1, dof).
    speed_bound
        Optional bound on the path speed sdot per gridpoint, (N+1,), > 0.

    """
    s = np.asarray(gridpoints, dtype=float)
    n = len(s) - 1
    if n < 1 or np.any(np.diff(s) <= 0.0):
        return None
    vmax = np.asarray(vmax, dtype=float)
    amax = np.asarray(amax, dtype=float)
    qs = np.asarray(path(s, 1), dtype=float)
    qss = np.asarray(path(s, 2), dtype=float)
    if scale is not None:
        f = np.asarray(scale, dtype=float)
        f = f[:, None] if f.ndim == 1 else f
        qs_a, qss_a = qs / f, qss / f
    else:
        qs_a, qss_a = qs, qss
    delta = np.diff(s)                                                  # (N,)

    # velocity: x_i <= min_j vmax_j^2 / q'_j^2 (and the path-speed bound squared)
    with np.errstate(divide='ignore', over='ignore'):
        xv = np.min(np.where(np.abs(qs) > _TINY, (vmax / np.abs(qs)) ** 2, np.inf), axis=1)
    if speed_bound is not None:
        xv = np.minimum(xv, np.asarray(speed_bound, dtype=float) ** 2)
    xv = np.where(np.isfinite(xv), xv, _HUGE)           # a joint-free stretch: no velocity row

    # acceleration per stage i < N and joint j, the rows |a u + b x| <= g: at s_i (a, b) =
    # (q', q'') (collocation) and at s_{i+1} with x_{i+1} = x_i + 2 delta u (interpolation)
    # (a, b) = (q'_{i+1} + 2 delta q''_{i+1}, q''_{i+1}); (N, 2 dof). Each row is the band
    # -w - beta x <= u <= w - beta x with beta = b / a, w = g / |a| (a row with a = 0 bounds
    # x alone: x <= g / |b|)
    a = np.concatenate([qs_a[:-1], qs_a[1:] + 2.0 * delta[:, None] * qss_a[1:]], axis=1)
    b = np.concatenate([qss_a[:-1], qss_a[1:]], axis=1)
    g = np.concatenate([amax, amax])
    flat = np.abs(a) <= _TINY * (np.abs(b) + 1.0)
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        beta = np.where(flat, 0.0, b / np.where(flat, 1.0, a))
        w = np.where(flat, _HUGE, g / np.abs(np.where(flat, 1.0, a)))
        x_flat = np.min(np.where(flat & (b != 0.0), g / np.abs(np.where(b == 0.0, 1.0, b)),
                                 np.inf), axis=1)
    # two bands leave some u only while (beta_r - beta_s) x <= w_r + w_s: x <= that ratio
    r, c = np.triu_indices(a.shape[1], 1)
    gap = np.abs(beta[:, r] - beta[:, c])
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        pair = np.where(gap > 0.0, (w[:, r] + w[:, c]) / np.where(gap > 0.0, gap, 1.0),
                        np.inf)
    stat_hi = np.minimum(np.minimum(np.min(pair, axis=1), x_flat), xv[:-1])  # (N,)

    # with the next stage's set [0, H] (x = 0, u = 0 is always allowed, so every K_i starts
    # at 0): u <= (H - x) / (2 delta) meets each band's lower edge where gamma x <= e + H
    # (gamma = 1 - 2 delta beta, e = 2 delta w): x <= P + Q H for gamma > 0; u >= -x /
    # (2 delta) meets the upper edge where -gamma x <= e: x <= e / -gamma for gamma < 0
    two_d = 2.0 * delta[:, None]
    gamma = 1.0 - two_d * beta
    e = two_d * w
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        rising = gamma > _TINY
        P = np.where(rising, e / np.where(rising, gamma, 1.0), _HUGE)
        Q = np.where(rising, 1.0 / np.where(rising, gamma, 1.0), 0.0)
        falling = gamma < -_TINY
        stat_hi = np.minimum(stat_hi, np.min(np.where(falling, e / np.where(
            falling, -gamma, 1.0), np.inf), axis=1))
    stat_hi = np.maximum(stat_hi, 0.0)

    # backward pass (sequential, a few rows per stage: plain floats beat numpy calls). A row
    # can lower K_i only where it is below the static bound for some H in [0, H_max], H_max
    # the static bound of the next stage (K_N = {0}); the rest are dropped beforehand.
    h_max = np.concatenate([stat_hi[1:], [0.0]])
    keep = (P < stat_hi[:, None]) | (P + Q * h_max[:, None] < stat_hi[:, None])
    P_l, Q_l, off = _rows(P, Q, keep)
    K_hi = [0.0] * (n + 1)
    stat_l = stat_hi.tolist()
    for i in range(n - 1, -1, -1):
        H = K_hi[i + 1]
        hi = stat_l[i]
        for j in range(off[i], off[i + 1]):
            v = P_l[j] + Q_l[j] * H
            if v < hi:
                hi = v
        K_hi[i] = hi

    # forward pass: the largest u that keeps x_{i+1} in [0, K_{i+1}] (u <= w - beta x; a
    # row matters only where it is below (K_{i+1} - x) / (2 delta) for some x in [0, K_i])
    K = np.asarray(K_hi)
    d2a = 2.0 * delta
    keep = (w < (K[1:] / d2a)[:, None]) | \
        (w - beta * K[:-1, None] < ((K[1:] - K[:-1]) / d2a)[:, None])
    w_l, b_l, off = _rows(w, beta, keep)
    x = [0.0] * (n + 1)
    u = [0.0] * n
    for i, d2 in enumerate(d2a.tolist()):
        xi = x[i]
        u_hi = (K_hi[i + 1] - xi) / d2
        for j in range(off[i], off[i + 1]):
            v = w_l[j] - b_l[j] * xi
            if v < u_hi:
                u_hi = v
        nxt = xi + d2 * u_hi
        nxt = 0.0 if nxt < 0.0 else (K_hi[i + 1] if nxt > K_hi[i + 1] else nxt)
        x[i + 1] = nxt
        u[i] = (nxt - xi) / d2
    xa = np.asarray(x)
    sd = np.sqrt(np.maximum(xa, 0.0))
    ends = sd[:-1] + sd[1:]
    if np.any(ends <= 1e-9):
        # a stage entered and left at rest (a stop forced just before the end, or a cusp
        # the discretization cannot pass): no finite profile of constant path acceleration
        return None
    dt = 2.0 * delta / ends
    times = np.concatenate([[0.0], np.cumsum(dt)])
    return ConstAccelProfile(path, s, sd, np.asarray(u), times)
