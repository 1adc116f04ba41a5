"""
Pictures of cost layers: PNG slices of occH, sdfH and pencost (the paper's Fig. 3).

Used by ``hacoll plot-map``, ``hacoll demo`` and the evaluation figures; matplotlib (Agg) is
imported only when a plot is drawn.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hacoll_ros.core.errors import ConfigError

#: Layer name -> (title, file stem).
PLOTTED = {'occ': ('occH(H, p)', 'occH'), 'sdfH': ('sdfH(H, p)', 'sdfH'),
           'pencost': ('pencost(H, p)', 'pencost')}
#: Slice normal name -> axis index.
AXES = {'x': 0, 'y': 1, 'z': 2}


def slice_indices(H: np.ndarray, axis: int, count: int) -> np.ndarray:
    """Evenly spread slice indices along ``axis`` over the layers that hold counts."""
    if count < 1:
        raise ConfigError(f'--slices must be >= 1, got {count}')
    other = tuple(a for a in range(3) if a != axis)
    used = np.nonzero(np.asarray(H).sum(axis=other) > 0)[0]
    lo, hi = (int(used[0]), int(used[-1])) if used.size else (0, H.shape[axis] - 1)
    return np.unique(np.round(np.linspace(lo, hi, count)).astype(int))


def plot_layers(layers, H: np.ndarray, out_dir: str | Path, axis: str = 'z',
                slices: int = 6) -> list[Path]:
    """Write one PNG per plotted layer, each a row of slices; returns the paths."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ax_i = AXES[axis]
    idx = slice_indices(H, ax_i, slices)
    g = layers.grid
    other = [a for a in range(3) if a != ax_i]
    extent = [g.origin[other[0]], g.upper[other[0]], g.origin[other[1]], g.upper[other[1]]]
    names = 'xyz'
    paths = []
    for key, (title, stem) in PLOTTED.items():
        data = getattr(layers, key)
        cols = len(idx)
        fig, axes = plt.subplots(1, cols, figsize=(3.2 * cols + 1.0, 3.4), squeeze=False,
                                 layout='constrained')
        vmin, vmax = float(data.min()), float(data.max())
        if vmax <= vmin:
            vmax = vmin + 1e-9
        im = None
        for c, k in enumerate(idx):
            img = np.take(data, int(k), axis=ax_i).T
            ax = axes[0, c]
            im = ax.imshow(img, origin='lower', extent=extent, cmap='jet', vmin=vmin,
                           vmax=vmax, interpolation='nearest')
            level = g.origin[ax_i] + (k + 0.5) * g.resolution
            ax.set_title(f'{axis} = {level:.3f} m', fontsize=9)
            ax.set_xlabel(f'{names[other[0]]} (m)')
            if c == 0:
                ax.set_ylabel(f'{names[other[1]]} (m)')
        fig.suptitle(f'{title}, frame {g.frame}')
        fig.colorbar(im, ax=axes[0].tolist(), shrink=0.85)
        path = out / f'{stem}.png'
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths
