"""Synthetic skeletons for the tests."""

from __future__ import annotations

import numpy as np

from hacoll_ros.core.human.skeleton import BONES, JOINT_INDEX


def plausible_skeleton(rng: np.random.Generator, root) -> np.ndarray:
    """Return (32, 3) joint positions (m): pelvis at ``root``, every bone 0.1 m long.

    Each bone points in a random direction drawn from ``rng``. Asserts that every joint got a
    position (no NaN left).
    """
    pos = np.full((32, 3), np.nan)
    pos[JOINT_INDEX['pelvis']] = root
    for a, b in BONES:
        d = rng.normal(size=3)
        pos[JOINT_INDEX[b]] = pos[JOINT_INDEX[a]] + 0.1 * d / np.linalg.norm(d)
    assert not np.isnan(pos).any()
    return pos
