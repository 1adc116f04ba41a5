"""PNG figures of ``hacoll evaluate`` like the paper's Figs. 3-6 (matplotlib, Agg backend).

* ``fig3_<task>_occH.png``, ``fig3_<task>_sdfH.png``, ``fig3_<task>_pencost.png``: horizontal
  slices of the cost layers (``hacoll plot-map``'s plotting);
* ``fig4_<task>_trajectories.png``: for each method the example run (trajcost nearest the
  method's median) - its end-effector path and the arm at start, middle and goal - over the
  human region (voxels with H > 0, coloured by occH), with the other runs' paths faint;
* ``fig5_cost_length.png``: trajcost (occ_sdf map) and trajlen bars, mean and std;
* ``fig6_success.png``: simulated task success per held-out trial and overall, per task.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from hacoll_ros.evaluation.experiment import METHOD_LABELS, EvaluationResult, TaskResult

#: One colour per method (baseline grey-red, Occ blue, Occ+SDF green).
COLORS = {'rrt': '#c0504d', 'occ': '#4f81bd', 'occ_sdf': '#9bbb59'}


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def cost_map_slices(task: TaskResult, out_dir: str | Path, slices: int = 6) -> list[Path]:
    """Fig. 3: slices of occH, sdfH and pencost of a task's map; returns the PNG paths."""
    from hacoll_ros.commands.plot_map import plot_layers
    out = Path(out_dir)
    tmp = out / f'.fig3_{task.task}'
    paths = []
    for p in plot_layers(task.layers, task.counts, tmp, 'z', slices):
        dest = out / f'fig3_{task.task}_{p.name}'
        p.replace(dest)
        paths.append(dest)
    try:
        tmp.rmdir()
    except OSError:
        pass
    return paths


def _arm_polyline(robot, q: np.ndarray) -> np.ndarray:
    """Return base, joint origins and end effector of configuration q: (8, 3) metres."""
    _, p = robot.joint_frames(np.asarray(q, dtype=float))
    base = robot.base_pose[:3, 3]
    return np.vstack([base, p, robot.ee_position(q)])


def trajectories(task: TaskResult, robot, out_path: str | Path,
                 methods: Sequence[str] | None = None, max_voxels: int = 2500) -> Path:
    """Fig. 4: example end-effector paths of each method over the human region."""
    plt = _plt()
    methods = list(methods or task.methods)
    grid = task.layers.grid
    H = np.asarray(task.counts)
    idx = np.argwhere(H > 0)
    rng = np.random.default_rng(0)  # only thins the scatter for drawing
    if len(idx) > max_voxels:
        idx = idx[np.sort(rng.choice(len(idx), max_voxels, replace=False))]
    centers = grid.centers(idx) if len(idx) else np.zeros((0, 3))
    occ = task.layers.occ[tuple(idx.T)] if len(idx) else np.zeros(0)
    fig = plt.figure(figsize=(5.2 * len(methods), 5.0))
    for c, m in enumerate(methods):
        ax = fig.add_subplot(1, len(methods), c + 1, projection='3d')
        if len(centers):
            sc = ax.scatter(centers[:, 0], centers[:, 1], centers[:, 2], c=occ, cmap='jet',
                            s=3, alpha=0.15, vmin=0.0, vmax=1.0, depthshade=False)
        for r in task.runs_of(m):
            if r.success and r.ee_path is not None:
                ax.plot(*r.ee_path.T, color=COLORS.get(m, 'k'), alpha=0.25, lw=0.8)
        ex = task.example_run(m)
        if ex is not None:
            tr = ex.trajectory
            dense = tr.sample(np.linspace(0.0, tr.duration, 120))[0]
            ee = robot.ee_position(dense)
            ax.plot(*ee.T, color='k', lw=2.0, label=f'run {ex.trial}')
            for frac, ls in ((0.0, '-'), (0.5, '--'), (1.0, '-')):
                q = tr.sample(np.array([frac * tr.duration]))[0][0]
                arm = _arm_polyline(robot, q)
                ax.plot(*arm.T, color='0.3', lw=1.2, ls=ls, marker='o', ms=2)
            ax.scatter(*ee[0], color='k', marker='^', s=30)
            ax.scatter(*ee[-1], color='k', marker='s', s=30)
            ax.text(*ee[0], ' A', fontsize=9)
            ax.text(*ee[-1], ' B', fontsize=9)
            s = task.methods[m]
            ax.set_title(f'{METHOD_LABELS[m]}\ntrajcost {ex.trajcost:.1f}, trajlen '
                         f'{ex.trajlen:.2f} m, pen. {100 * ex.penetration:.1f} %\n'
                         f'(success {100 * s.success.mean:.0f} %)', fontsize=9)
        ax.set_xlabel('x (m)')
        ax.set_ylabel('y (m)')
        ax.set_zlabel('z (m)')
        lo, hi = grid.origin, grid.upper
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(max(lo[2], -0.1), hi[2])
        ax.view_init(elev=35, azim=-120)
    if len(centers):
        fig.colorbar(sc, ax=fig.axes, shrink=0.6, label='occH (voxels with H > 0)')
    fig.suptitle(f'Task {task.task}: example trajectories (black) and all runs (faint)')
    path = Path(out_path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def cost_length_bars(result: EvaluationResult, out_path: str | Path) -> Path:
    """Fig. 5: trajcost in the occ_sdf map (left) and trajlen (right), mean and std."""
    plt = _plt()
    tasks = list(result.tasks)
    methods = list(result.options.methods)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    width = 0.8 / len(methods)
    x = np.arange(len(tasks))
    for ax, metric, label in ((axes[0], 'trajcost', 'trajcost (eq. 9, Occ+SDF map)'),
                              (axes[1], 'trajlen', 'trajlen (eq. 10) [m]')):
        for k, m in enumerate(methods):
            st = [getattr(result.tasks[t].methods[m], metric) for t in tasks]
            ax.bar(x + (k - (len(methods) - 1) / 2) * width, [s.mean for s in st], width,
                   yerr=[s.std for s in st], capsize=4, color=COLORS.get(m),
                   label=METHOD_LABELS[m])
        ax.set_xticks(x, [f'{t} string' for t in tasks])
        ax.set_ylabel(label)
        ax.grid(axis='y', alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f'{result.options.trials} planner runs per method (mean ± std)')
    fig.tight_layout()
    path = Path(out_path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def success_bars(result: EvaluationResult, out_path: str | Path) -> Path:
    """Fig. 6: simulated task success per held-out trial and overall (mean ± std), per task."""
    plt = _plt()
    tasks = list(result.tasks)
    methods = list(result.options.methods)
    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 4), squeeze=False)
    width = 0.8 / len(methods)
    for ax, t in zip(axes[0], tasks):
        tr = result.tasks[t]
        names = [h['name'] for h in tr.heldout_info]
        x = np.arange(len(names) + 1)
        for k, m in enumerate(methods):
            vals = []
            for n in names:
                mine = [a for a in tr.attempts if a.method == m and a.human_trial == n]
                vals.append(100.0 * (1 - sum(a.blocked for a in mine) / len(mine))
                            if mine else np.nan)
            s = tr.methods[m].success
            vals.append(100.0 * s.mean)
            err = [0.0] * len(names) + [100.0 * s.std]
            ax.bar(x + (k - (len(methods) - 1) / 2) * width, vals, width, yerr=err, capsize=3,
                   color=COLORS.get(m), label=METHOD_LABELS[m])
        ax.set_xticks(x, [n.split('/')[-1].replace('trial_', 'T') for n in names] + ['all'])
        ax.set_ylim(0, 105)
        ax.set_ylabel('task success [%]')
        ax.set_title(f'{t} string: held-out trials, clearance '
                     f'{result.options.replay.clearance:.2f} m')
        ax.grid(axis='y', alpha=0.3)
    axes[0][0].legend(fontsize=8, loc='lower right')
    fig.tight_layout()
    path = Path(out_path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_figures(result: EvaluationResult, out_dir: str | Path, robot=None) -> list[Path]:
    """All figures into ``out_dir``; returns their paths. ``robot`` defaults to the scene's."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if robot is None:
        from hacoll_ros.core.robot_model import RobotModel
        from hacoll_ros.core.scene import Scene
        robot = RobotModel.from_scene(Scene.load(result.options.scene))
    paths: list[Path] = []
    for name, task in result.tasks.items():
        paths += cost_map_slices(task, out)
        paths.append(trajectories(task, robot, out / f'fig4_{name}_trajectories.png'))
    paths.append(cost_length_bars(result, out / 'fig5_cost_length.png'))
    paths.append(success_bars(result, out / 'fig6_success.png'))
    return paths
