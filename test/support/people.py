"""A standing person who reaches with the right hand: canonical skeletons for the live layer."""

from __future__ import annotations

import numpy as np

from hacoll_ros.core.human.skeleton import JOINT_INDEX, NUM_JOINTS


def standing_person(feet, toward, target=None, reach: float = 0.0,
                    floor: float | None = None) -> np.ndarray:
    """Return (32, 3) joints (m) of an adult standing at ``feet`` (x, y[, z]), facing ``toward``.

    The right arm hangs at the side (``reach`` 0) or points at ``target`` (x, y, z) with the
    hand tip ``reach`` (0..1) of the way from the hanging pose to the target (1: at it; the
    arm is stretched as far as needed, a test person is not bound by bone lengths).
    """
    feet = np.asarray(feet, dtype=float)
    z0 = float(feet[2]) if feet.size == 3 else (0.0 if floor is None else float(floor))
    base = np.array([feet[0], feet[1], z0])
    fwd = np.asarray(toward, dtype=float)[:2] - base[:2]
    fwd = np.r_[fwd / np.linalg.norm(fwd), 0.0]
    left = np.array([-fwd[1], fwd[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    pos = np.full((NUM_JOINTS, 3), np.nan)

    def put(name, h, side=0.0, ahead=0.0):
        pos[JOINT_INDEX[name]] = base + h * up + side * left + ahead * fwd

    put('pelvis', 0.95)
    put('spine_navel', 1.15)
    put('spine_chest', 1.35)
    put('neck', 1.5)
    put('head', 1.65)
    put('nose', 1.65, 0.0, 0.1)
    for s, sign in (('left', 1.0), ('right', -1.0)):
        put(f'eye_{s}', 1.7, sign * 0.03, 0.08)
        put(f'ear_{s}', 1.67, sign * 0.07)
        put(f'clavicle_{s}', 1.45, sign * 0.05)
        put(f'shoulder_{s}', 1.42, sign * 0.19)
        put(f'hip_{s}', 0.92, sign * 0.1)
        put(f'knee_{s}', 0.5, sign * 0.1)
        put(f'ankle_{s}', 0.08, sign * 0.1)
        put(f'foot_{s}', 0.02, sign * 0.1, 0.12)
        put(f'elbow_{s}', 1.12, sign * 0.21)
        put(f'wrist_{s}', 0.87, sign * 0.22)
        put(f'hand_{s}', 0.8, sign * 0.22)
        put(f'handtip_{s}', 0.72, sign * 0.22)
        put(f'thumb_{s}', 0.8, sign * 0.2, 0.04)
    if target is not None and reach > 0.0:
        shoulder = pos[JOINT_INDEX['shoulder_right']]
        rest = pos[JOINT_INDEX['handtip_right']].copy()
        tip = rest + reach * (np.asarray(target, dtype=float) - rest)
        for name, f in (('elbow_right', 0.45), ('wrist_right', 0.85), ('hand_right', 0.93),
                        ('handtip_right', 1.0), ('thumb_right', 0.9)):
            pos[JOINT_INDEX[name]] = shoulder + f * (tip - shoulder)
    assert not np.isnan(pos).any()
    return pos
