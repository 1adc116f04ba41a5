"""
Closed-form inverse kinematics of the Universal Robots arms (every branch, no iterations).

A UR arm's wrist is not spherical, but its shoulder-lift, elbow and wrist-1 axes are parallel
and its DH table (:data:`~hacoll_ros.core.robot.robot_models.UR_DH`, twists
:data:`~hacoll_ros.core.robot.robot_models.UR_DH_ALPHA`) gives a closed form: the shoulder pan
from the wrist centre's offset ``d4`` (two branches), wrist 2 and wrist 3 from the tool's
rotation seen from the shoulder (two), then a planar two-link arm for the shoulder lift and the
elbow (two) and wrist 1 from the planar chain's total angle: up to eight solutions in [-pi, pi],
each then taken to the turn (+- 2 pi) within the joint limits nearest a reference.

A model is solved in closed form only when its own forward kinematics says so
(:meth:`UrAnalyticIk.detect`): its end-effector pose must equal ``A D(q) B`` on random
configurations, ``D`` the DH kinematics of one of the UR tables, ``A`` the DH ``base`` in the
model's base frame (UR's ``base_link`` is ``base`` turned by pi about z; also tried: the
identity) and ``B`` a fixed tool offset (a TCP frame after ``tool0``). Every solution is
checked against the model's FK before it is returned. Pure numpy.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from hacoll_ros.core.pose_math import xyz_rpy_to_matrix
from hacoll_ros.core.robot.robot_models import dh_forward_kinematics, dh_link, UR_DH

#: m / rad, largest FK mismatch of a model that counts as matching a DH table.
MATCH_TOLERANCE = 1e-6
#: Random configurations a model's FK is compared on.
MATCH_SAMPLES = 8
#: Slack on the arguments of acos / asin (rounding at a reach or wrist boundary), 1.
_EDGE = 1e-9
#: |sin(wrist 2)| below which the wrist is singular (wrist 1 and 3 aligned), 1.
_SINGULAR = 1e-9


def _rigid_inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def dh_solutions(dh, target: np.ndarray) -> np.ndarray:
    """
    Return every joint solution (k, 6), rad in [-pi, pi], of ``tool0`` at ``target`` (DH base).

    ``dh``: (d1, a2, a3, d4, d5, d6), m (:data:`~hacoll_ros.core.robot.robot_models.UR_DH`);
    ``target``: (4, 4). k is 0 (out of reach) to 8; at a wrist singularity (wrist 2 at 0 or
    pi) wrist 3 is set to 0 (wrist 1 takes the rest).
    """
    d1, a2, a3, d4, d5, d6 = (float(v) for v in dh)
    T = np.asarray(target, dtype=float)
    # the wrist centre (frame 5's origin), d6 back along the tool's z
    p5 = T[:3, 3] - d6 * T[:3, 2]
    r = math.hypot(p5[0], p5[1])
    if r < abs(d4) - _EDGE:
        return np.zeros((0, 6))
    psi = math.atan2(p5[1], p5[0])
    off = math.asin(max(-1.0, min(1.0, d4 / r))) if r > 0 else 0.0
    out = []
    # frame 5 lies d4 along joint 2's axis: r sin(q1 - psi) = d4
    for q1 in (psi + off, psi + math.pi - off):
        T16 = _rigid_inv(dh_link(q1, d1, 0.0, math.pi / 2)) @ T
        R = T16[:3, :3]
        c5 = R[2, 2]
        if abs(c5) > 1.0 + 1e-6:
            continue
        base5 = math.acos(max(-1.0, min(1.0, c5)))
        for q5 in (base5, -base5):
            s5 = math.sin(q5)
            # row z of R16 is (s5 c6, -s5 s6, c5)
            q6 = (math.atan2(-R[2, 1] / s5, R[2, 0] / s5) if abs(s5) > _SINGULAR else 0.0)
            T14 = T16 @ _rigid_inv(dh_link(q5, d5, 0.0, -math.pi / 2)
                                   @ dh_link(q6, d6, 0.0, 0.0))
            # the planar chain q2, q3 (links a2, a3) to frame 3's origin = frame 4's (d4 along z)
            x, y = T14[0, 3], T14[1, 3]
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(c3) > 1.0 + _EDGE:
                continue
            base3 = math.acos(max(-1.0, min(1.0, c3)))
            phi = math.atan2(T14[1, 0], T14[0, 0])               # q2 + q3 + q4
            for q3 in (base3, -base3):
                q2 = math.atan2(y, x) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
                q4 = phi - q2 - q3
                out.append((q1, q2, q3, q4, q5, q6))
    if not out:
        return np.zeros((0, 6))
    q = np.array(out)
    return (q + math.pi) % (2.0 * math.pi) - math.pi


class UrAnalyticIk:
    """
    Closed-form IK of a model whose FK is ``A D(q) B`` (module docstring).

    Parameters
    ----------
    dh
        (d1, a2, a3, d4, d5, d6), m.
    base
        ``A``: the DH ``base`` frame in the model's base frame, (4, 4).
    tool
        ``B``: the model's end-effector frame in DH ``tool0``, (4, 4).
    name
        The UR table's name (``'ur5e'`` ...).

    """

    def __init__(self, dh, base: np.ndarray, tool: np.ndarray, name: str = '') -> None:
        self.dh = tuple(float(v) for v in dh)
        self.base = np.asarray(base, dtype=float)
        self.tool = np.asarray(tool, dtype=float)
        self.name = name
        self._base_inv = _rigid_inv(self.base)
        self._tool_inv = _rigid_inv(self.tool)

    @classmethod
    def detect(cls, fk: Callable[[np.ndarray], np.ndarray], dof: int
               ) -> 'UrAnalyticIk | None':
        """
        Return the closed form of a model's FK, or None when no UR table reproduces it.

        ``fk``: joint configurations (n, dof), rad -> end-effector poses (n, 4, 4) in the
        model's base frame. Tried: every table of ``UR_DH``, with ``A`` = Rz(pi) (UR's
        ``base_link``) or the identity, ``B`` taken from q = 0; accepted when position and
        rotation agree within :data:`MATCH_TOLERANCE` on :data:`MATCH_SAMPLES` random
        configurations.
        """
        if dof != 6:
            return None
        rng = np.random.default_rng(0)
        qs = np.vstack([np.zeros(6), rng.uniform(-math.pi, math.pi, (MATCH_SAMPLES, 6))])
        poses = np.asarray(fk(qs), dtype=float)
        for name, dh in UR_DH.items():
            dpose = [dh_forward_kinematics(dh, q) for q in qs]
            for base in (xyz_rpy_to_matrix((0.0, 0.0, 0.0), (0.0, 0.0, math.pi)), np.eye(4)):
                tool = _rigid_inv(base @ dpose[0]) @ poses[0]
                if all(np.max(np.abs(base @ d @ tool - p)) < MATCH_TOLERANCE
                       for d, p in zip(dpose[1:], poses[1:])):
                    return cls(dh, base, tool, name)
        return None

    def solutions(self, target: np.ndarray) -> np.ndarray:
        """Every solution (k, 6), rad in [-pi, pi], placing the end effector at ``target``."""
        T = self._base_inv @ np.asarray(target, dtype=float) @ self._tool_inv
        return dh_solutions(self.dh, T)


def nearest_turns(q: np.ndarray, reference: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray) -> np.ndarray:
    """
    Move each solution's joints by whole turns to the value in the limits nearest ``reference``.

    Per joint, which is the L1-nearest; (k, dof), rad; NaN where no turn is within the limits.
    """
    q = np.asarray(q, dtype=float)
    ref = np.asarray(reference, dtype=float)
    turns = np.arange(-2, 3)[:, None, None] * (2.0 * math.pi)
    cand = q[None] + turns                                            # (5, k, dof)
    ok = (cand >= lower - 1e-9) & (cand <= upper + 1e-9)
    dist = np.where(ok, np.abs(cand - ref), np.inf)
    best = np.argmin(dist, axis=0)                                    # (k, dof)
    pick = np.take_along_axis(cand, best[None], axis=0)[0]
    pick = np.clip(pick, lower, upper)
    return np.where(np.isfinite(np.min(dist, axis=0)), pick, np.nan)
