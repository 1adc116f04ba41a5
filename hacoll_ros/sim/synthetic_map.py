"""A synthetic occupancy map H of a person at the scene's work centres (tests, benchmarks)."""

from __future__ import annotations

import numpy as np

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.maps.scene import Scene


def synthetic_counts(scene: Scene, peak: float = 200.0) -> np.ndarray:
    """
    Make H of a person working at the scene's work centres: Gaussian blobs plus a forearm.

    Parameters
    ----------
    scene
        Its grid and its ``human:`` section (``stand_xy``, ``tasks.*.work_center`` and
        ``work_radius``, metres) place the person.
    peak
        Count at a work centre.

    Returns
    -------
    numpy.ndarray
        Integer counts of ``scene.grid.shape``.

    """
    c = scene.grid.centers()
    H = np.zeros(scene.grid.shape)
    human = scene.human
    if human is None or 'short' not in human.tasks:
        raise ConfigError(f'{scene.source}: synthetic_counts needs a human section with a '
                          'short task')
    for task in human.tasks.values():
        wc = np.asarray(task.work_center, float)
        r = task.work_radius
        d = np.linalg.norm(c - wc, axis=-1)
        H += peak * np.exp(-0.5 * (d / (0.6 * r)) ** 2) * (d < 1.5 * r)
    wc = np.asarray(human.tasks['short'].work_center, float)
    shoulder = np.array([human.stand_xy[0], human.stand_xy[1] - 0.15, 0.35])
    u = (shoulder - wc) / np.linalg.norm(shoulder - wc)
    s = np.clip((c - wc) @ u, 0.0, np.linalg.norm(shoulder - wc))
    H += 0.3 * peak * (np.linalg.norm(c - (wc + s[..., None] * u), axis=-1) < 0.08)
    return np.floor(H).astype(np.int64)
