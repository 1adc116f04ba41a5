"""
PNG figures of ``hacoll evaluate`` like the paper's Figs. 3-6 (matplotlib, Agg backend).

* ``fig3_<task>_occH.png``, ``fig3_<task>_sdfH.png``, ``fig3_<task>_pencost.png``: horizontal
  slices of the cost layers (``hacoll plot-map``'s plotting);
* ``fig4_<task>_trajectories.png``: for each method the example run (trajcost nearest the
  method's median) - its end-effector path and the arm at start, middle and goal - over the
  human region (voxels with H > 0, coloured by occH), with the other runs' paths faint;
* ``fig5_cost_length.png``: trajcost (occ_sdf map) and trajlen bars, mean and std;
* ``fig6_success.png``: simulated task success per held-out trial and overall, per task;
* ``fig_clearance_sweep.png``: the simulated success (a geometric proxy) against the clearance
  of the block test, per method, one panel per threading task and robot task;
* ``fig4_<task>_<robot task>_trajectories.png``: Fig. 4 of each further robot task.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from hacoll_ros.evaluation.experiment import METHOD_LABELS, EvaluationResult, TaskResult
from hacoll_ros.evaluation.plotting import pyplot as _plt

#: One colour per method (baseline grey-red, Occ blue, Occ+SDF green).
COLORS = {'rrt': '#c0504d', 'occ': '#4f81bd', 'occ_sdf': '#9bbb59'}


def cost_map_slices(task: TaskResult, out_dir: str | Path, slices: int = 6) -> list[Path]:
    """Fig. 3: slices of occH, sdfH and pencost of a task's map; returns the PNG paths."""
    from hacoll_ros.evaluation.map_plots import plot_layers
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
                 methods: Sequence[str] | None = None, max_voxels: int = 2000) -> Path:
    """
    Fig. 4: example end-effector paths of each method over the human region.

    Top row: 3-D view (voxels with H > 0 thinned for drawing, coloured by occH); bottom row:
    top view over the largest occH of each (x, y) column.
    """
    plt = _plt()
    methods = list(methods or task.methods)
    grid = task.layers.grid
    H = np.asarray(task.counts)
    occ_layer = np.where(H > 0, task.layers.occ, np.nan)
    idx = np.argwhere(H > 0)
    rng = np.random.default_rng(0)  # only thins the scatter for drawing
    if len(idx) > max_voxels:
        idx = idx[np.sort(rng.choice(len(idx), max_voxels, replace=False))]
    centers = grid.centers(idx) if len(idx) else np.zeros((0, 3))
    occ = task.layers.occ[tuple(idx.T)] if len(idx) else np.zeros(0)
    with np.errstate(invalid='ignore'):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', RuntimeWarning)
            top = np.nanmax(occ_layer, axis=2)
    lo, hi = grid.origin, grid.upper
    fig = plt.figure(figsize=(4.6 * len(methods) + 0.8, 9.0))
    gs = fig.add_gridspec(2, len(methods), height_ratios=(1.0, 1.0), hspace=0.25, wspace=0.15,
                          left=0.04, right=0.92, top=0.9, bottom=0.06)
    im = None
    for c, m in enumerate(methods):
        ax = fig.add_subplot(gs[0, c], projection='3d')
        ax2 = fig.add_subplot(gs[1, c])
        im = ax2.imshow(top.T, origin='lower', extent=[lo[0], hi[0], lo[1], hi[1]],
                        cmap='jet', vmin=0.0, vmax=1.0, alpha=0.55, interpolation='nearest')
        if len(centers):
            ax.scatter(centers[:, 0], centers[:, 1], centers[:, 2], c=occ, cmap='jet', s=2,
                       alpha=0.12, vmin=0.0, vmax=1.0, depthshade=False)
        for r in task.runs_of(m):
            if r.success and r.ee_path is not None:
                ax.plot(*r.ee_path.T, color=COLORS.get(m, 'k'), alpha=0.35, lw=0.8)
                ax2.plot(r.ee_path[:, 0], r.ee_path[:, 1], color=COLORS.get(m, 'k'),
                         alpha=0.35, lw=0.8)
        ex = task.example_run(m)
        if ex is not None:
            tr = ex.trajectory
            dense = tr.sample(np.linspace(0.0, tr.duration, 120))[0]
            ee = robot.ee_position(dense)
            ax.plot(*ee.T, color='k', lw=2.0)
            ax2.plot(ee[:, 0], ee[:, 1], color='k', lw=2.0, label=f'example: run {ex.trial}')
            for frac, ls in ((0.0, '-'), (0.5, '--'), (1.0, '-')):
                q = tr.sample(np.array([frac * tr.duration]))[0][0]
                arm = _arm_polyline(robot, q)
                ax.plot(*arm.T, color='0.25', lw=1.2, ls=ls, marker='o', ms=2)
                ax2.plot(arm[:, 0], arm[:, 1], color='0.25', lw=1.0, ls=ls, marker='o', ms=2)
            for axx, pts in ((ax, ee), (ax2, ee[:, :2])):
                axx.scatter(*pts[0], color='k', marker='^', s=30)
                axx.scatter(*pts[-1], color='k', marker='s', s=30)
                axx.text(*pts[0], ' A', fontsize=9)
                axx.text(*pts[-1], ' B', fontsize=9)
            s = task.methods[m]
            ax.set_title(f'{METHOD_LABELS[m]}\ntrajcost {ex.trajcost:.1f}, trajlen '
                         f'{ex.trajlen:.2f} m, penetration {100 * ex.penetration:.1f} %\n'
                         f'method: success {100 * s.success.mean:.0f} %, penetration '
                         f'{100 * s.penetration.mean:.1f} %', fontsize=9)
            ax2.legend(fontsize=7, loc='lower left')
        ax.set_xlabel('x (m)')
        ax.set_ylabel('y (m)')
        ax.set_zlabel('z (m)')
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(max(lo[2], -0.1), hi[2])
        ax.view_init(elev=35, azim=-120)
        ax2.set_xlim(lo[0], hi[0])
        ax2.set_ylim(lo[1], hi[1])
        ax2.set_aspect('equal')
        ax2.set_xlabel('x (m)')
        if c == 0:
            ax2.set_ylabel('y (m)')
        ax2.set_title('top view (max occH over z)', fontsize=9)
    if im is not None:
        cax = fig.add_axes([0.94, 0.25, 0.012, 0.5])
        fig.colorbar(im, cax=cax, label='occH where H > 0')
    rt = f', robot task {task.robot_task}' if task.robot_task else ''
    fig.suptitle(f'Task {task.task}{rt}: example trajectory of each method (black; the arm at '
                 'start, middle, goal) and all runs (colour)')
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


def clearance_sweep_plot(result: EvaluationResult, out_path: str | Path) -> Path:
    """
    Plot the simulated success (mean over held-out trials) against the clearance, per method.

    One panel per threading task (columns) and robot task (rows: the primary one, then the
    ``extra_robot_tasks``); the configured clearance is marked. From the stored per-attempt
    minimum distances (:func:`hacoll_ros.evaluation.report.success_at_clearance`).
    """
    from hacoll_ros.evaluation.report import success_at_clearance
    plt = _plt()
    opts = result.options
    rows = [(opts.robot_task, result.tasks)] + [(rt, result.robot_tasks[rt])
                                                for rt in opts.extra_robot_tasks
                                                if rt in result.robot_tasks]
    tasks = list(result.tasks)
    cs = np.asarray(opts.clearance_sweep, dtype=float)
    fig, axes = plt.subplots(len(rows), len(tasks), figsize=(5 * len(tasks), 3.6 * len(rows)),
                             squeeze=False)
    for r, (rt, by_task) in enumerate(rows):
        for c, t in enumerate(tasks):
            ax = axes[r][c]
            tr = by_task.get(t)
            if tr is None:
                ax.set_axis_off()
                continue
            for m in tr.methods:
                ax.plot(100.0 * cs, [100.0 * success_at_clearance(tr, m, x) for x in cs],
                        marker='o', color=COLORS.get(m), label=METHOD_LABELS[m])
            ax.axvline(100.0 * opts.replay.clearance, color='0.5', ls='--', lw=1)
            ax.set_ylim(-3, 103)
            ax.set_xlabel('clearance of the block test [cm]')
            ax.set_ylabel('simulated success [%]')
            ax.set_title(f'{t} string, robot task {rt}', fontsize=10)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, loc='lower left')
    fig.suptitle('Simulated success is a geometric proxy (open-loop humans): an attempt fails '
                 'when the robot comes within the clearance of a held-out body', fontsize=9)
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
        from hacoll_ros.core.robot.robot_model import RobotModel
        from hacoll_ros.core.maps.scene import Scene
        robot = RobotModel.from_scene(Scene.load(result.options.scene))
    paths: list[Path] = []
    for name, task in result.tasks.items():
        paths += cost_map_slices(task, out)
        paths.append(trajectories(task, robot, out / f'fig4_{name}_trajectories.png'))
    paths.append(cost_length_bars(result, out / 'fig5_cost_length.png'))
    paths.append(success_bars(result, out / 'fig6_success.png'))
    paths.append(clearance_sweep_plot(result, out / 'fig_clearance_sweep.png'))
    for rt, by_task in result.robot_tasks.items():
        for name, task in by_task.items():
            paths.append(trajectories(task, robot, out / f'fig4_{name}_{rt}_trajectories.png'))
    if result.closed_loop is not None and result.closed_loop.runs:
        from hacoll_ros.evaluation.closed_loop_report import (MODES_FIGURE, modes_plot,
                                                              SEPARATION_FIGURE,
                                                              separation_plot)
        paths.append(separation_plot(result.closed_loop, out / SEPARATION_FIGURE))
        paths.append(modes_plot(result.closed_loop, out / MODES_FIGURE))
    return paths
