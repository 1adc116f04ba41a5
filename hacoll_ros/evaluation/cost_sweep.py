"""
The cost trade-off sweep of ``hacoll evaluate --sweep KEY=V1,V2,...`` (issue 16).

For each threading task it builds the map of the training trials (as the experiment does), plans
the primary robot task with the RRT baseline once per seed and, for every combination of the swept
values, with STOMP Occ and STOMP Occ+SDF (the same seeds), and measures per method: trajlen (eq.
10) and its ratio to the baseline's mean, the least robot-volume clearance to H > 0
(:func:`hacoll_ros.core.planning.metrics.volume_clearance`), trajcost (eq. 9) in the combination's
Occ+SDF map (the baseline's too, so the ordering reads along a row) and the share of configurations
with a sample sphere outside the grid.

Keys: the task cost settings (:class:`hacoll_ros.core.maps.task_cost.TaskCost`) ``sdf_units``,
``map_weight``, ``control_weight``, and ``outside`` (``edge`` | ``min``, how the planning map
prices the space outside the grid; ``min`` is the behaviour before issue 16). Several keys
sweep their product. A value not swept is the scene task's (``tasks.NAME.cost``), else the
evaluation's ``cost``, else the planner's default.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import itertools
import json
import logging
import math
from pathlib import Path
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from hacoll_ros.core.errors import ConfigError

_LOG = logging.getLogger(__name__)

#: Keys ``--sweep`` accepts.
SWEEP_KEYS = ('sdf_units', 'map_weight', 'control_weight', 'outside')


def parse_sweep(items: Sequence[str]) -> dict[str, tuple]:
    """
    Parse ``KEY=V1,V2,...`` strings into ``{key: values}`` (checked, in the given order).

    Raises
    ------
    ConfigError
        Malformed item, unknown or repeated key, a value the key does not accept.

    """
    from hacoll_ros.core.maps.cost_layers import check_sdf_units
    from hacoll_ros.core.maps.costmap import OUTSIDE_POLICIES
    from hacoll_ros.core.maps.task_cost import TaskCost
    out: dict[str, tuple] = {}
    for item in items:
        key, sep, text = str(item).partition('=')
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f'--sweep expects KEY=V1,V2,..., got {item!r}')
        if key not in SWEEP_KEYS:
            raise ConfigError(f'--sweep: unknown key {key!r} (one of {", ".join(SWEEP_KEYS)})')
        if key in out:
            raise ConfigError(f'--sweep: key {key} given twice')
        raw = [v.strip() for v in text.split(',') if v.strip()]
        if not raw:
            raise ConfigError(f'--sweep {key}: no values')
        values: list[Any] = []
        for v in raw:
            if key == 'sdf_units':
                values.append(check_sdf_units(v, f'--sweep {key}'))
            elif key == 'outside':
                if v not in OUTSIDE_POLICIES:
                    raise ConfigError(f'--sweep outside: one of {OUTSIDE_POLICIES}, got {v!r}')
                values.append(v)
            else:
                try:
                    num = float(v)
                except ValueError:
                    raise ConfigError(f'--sweep {key}: {v!r} is not a number') from None
                TaskCost(**{key: num})    # the same checks as a scene's cost settings
                values.append(num)
        out[key] = tuple(values)
    if not out:
        raise ConfigError('--sweep needs at least one KEY=V1,V2,...')
    return out


@dataclass(frozen=True)
class SweepRow:
    """One method under one combination of swept values on one threading task."""

    task: str
    values: Mapping[str, Any]
    method: str
    plans: int
    failed: int
    trajlen: float
    trajlen_std: float
    ratio: float                  # trajlen / the baseline's mean trajlen
    clearance: float              # m: least over the runs
    clearance_mean: float         # m: mean of each run's least
    trajcost: float               # eq. (9) in this combination's Occ+SDF map
    trajcost_std: float
    outside: float                # share of configurations with a sphere outside the grid
    guesses: Mapping[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        def num(x):
            ok = isinstance(x, (int, str)) or (isinstance(x, float) and math.isfinite(x))
            return x if ok else None
        return {'task': self.task, 'values': {k: v for k, v in self.values.items()},
                'method': self.method, 'plans': self.plans, 'failed': self.failed,
                'trajlen': num(self.trajlen), 'trajlen_std': num(self.trajlen_std),
                'ratio': num(self.ratio), 'clearance': num(self.clearance),
                'clearance_mean': num(self.clearance_mean), 'trajcost': num(self.trajcost),
                'trajcost_std': num(self.trajcost_std), 'outside': num(self.outside),
                'guesses': dict(self.guesses)}


@dataclass(frozen=True)
class SweepResult:
    """Rows of every task and combination, the swept keys, the run's facts."""

    sweep: Mapping[str, tuple]
    rows: tuple[SweepRow, ...]
    trials: int
    robot_task: str
    seconds: float

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        return {'sweep': {k: list(v) for k, v in self.sweep.items()},
                'trials': self.trials, 'robot_task': self.robot_task,
                'seconds': round(self.seconds, 2), 'rows': [r.to_dict() for r in self.rows]}


def _outside_share(traj, robot, grid) -> float:
    from hacoll_ros.core.planning import metrics
    q = metrics.metric_configurations(traj)
    pts = robot.sample_points(q)
    _, inside = grid.flat_index(pts.reshape(-1, 3))
    return float(np.mean(~inside.reshape(pts.shape[:-1]).all(axis=1)))


def run_sweep(options, sweep: Mapping[str, Sequence[Any]],
              progress: Callable[[str], None] | None = None) -> SweepResult:
    """
    Run the sweep (see the module docstring) with the evaluation ``options``.

    Parameters
    ----------
    options
        :class:`hacoll_ros.evaluation.experiment.EvaluationOptions`: tasks, trials, holdout,
        seed, robot task, scene, planner options and ``cost``.
    sweep
        ``{key: values}`` from :func:`parse_sweep`.
    progress
        Called with a short text after each combination.

    """
    from hacoll_ros.core.planning import metrics
    from hacoll_ros.core.human.body_model import BodyModel
    from hacoll_ros.core.maps.cost_layers import CostLayerOptions
    from hacoll_ros.core.maps.costmap import CostMap
    from hacoll_ros.core.planning.planner import Planner
    from hacoll_ros.core.maps.scene import Scene
    from hacoll_ros.core.human.skeleton import get_profile
    from hacoll_ros.core.maps.task_cost import build_task_layers, TaskCost
    from hacoll_ros.evaluation.experiment import (_planner_options, build_task_map,
                                                  split_trials)

    t_all = time.perf_counter()
    opts = options
    scene = Scene.load(opts.scene)
    if opts.robot_task not in scene.tasks:
        raise ConfigError(f'robot task {opts.robot_task!r} is not in the scene')
    td = scene.tasks[opts.robot_task]
    base_cost = td.cost.merged(opts.cost)
    popts, _ = _planner_options(opts)
    planner = Planner.from_scene(scene, base_cost.planner_options(popts))
    robot = planner.robot
    body_model = BodyModel.load(opts.body_model)
    profile = get_profile(opts.profile)
    keys = list(sweep)
    combos = [dict(zip(keys, vals)) for vals in itertools.product(*(sweep[k] for k in keys))]
    base_layers = CostLayerOptions(occupied_min_count=opts.occupied_min_count)
    rows: list[SweepRow] = []
    for ti, task in enumerate(opts.tasks):
        train, _ = split_trials(task, opts.holdout, opts.bags_root)
        occupancy, _ = build_task_map(train, scene, body_model, profile, opts.map_mode)
        H = occupancy.counts
        default = build_task_layers(H, scene.grid, scene.obstacles, base_cost, 'occ_sdf',
                                    base_layers)
        sdf = default.sdf
        seeds = [(opts.seed, ti, k) for k in range(opts.trials)]
        rrt = [planner.plan(td.start, td.goal, method='rrt',
                            rng=np.random.default_rng(list(s))) for s in seeds]
        rrt_ok = [r for r in rrt if r.success]
        rrt_len = float(np.mean([metrics.trajlen(r.trajectory, robot) for r in rrt_ok])) \
            if rrt_ok else float('nan')
        for combo in combos:
            cost = base_cost.merged(TaskCost(**{k: v for k, v in combo.items()
                                                if k != 'outside'}))
            outside = combo.get('outside', 'edge')
            pl = Planner.from_scene(scene, cost.planner_options(popts), robot=robot)
            occ_sdf = build_task_layers(H, scene.grid, scene.obstacles, cost, 'occ_sdf',
                                        base_layers, obstacle=default.obstacle)
            metric = occ_sdf.preset_map('occ_sdf')
            results = {'rrt': rrt_ok}
            for m in ('occ', 'occ_sdf'):
                lay = occ_sdf if m == 'occ_sdf' else build_task_layers(
                    H, scene.grid, scene.obstacles, cost, m, base_layers,
                    obstacle=default.obstacle)
                plan_map = CostMap(scene.grid, lay.cost, outside=outside, mode=m)
                out = [pl.plan(td.start, td.goal, method=m, cost_map=plan_map,
                               metric_map=metric, rng=np.random.default_rng(list(s)))
                       for s in seeds]
                results[m] = [r for r in out if r.success]
            for m, ok in results.items():
                lens = [metrics.trajlen(r.trajectory, robot) for r in ok]
                cl = [metrics.volume_clearance(r.trajectory, robot, sdf, scene.grid,
                                               opts.intrusion_time_step) for r in ok]
                tc = [metrics.trajcost(r.trajectory, robot, metric) for r in ok]
                guesses: dict[str, int] = {}
                for r in ok:
                    guesses[r.guess] = guesses.get(r.guess, 0) + 1
                mean_len = float(np.mean(lens)) if lens else float('nan')
                rows.append(SweepRow(
                    task, dict(combo), m, len(seeds), len(seeds) - len(ok), mean_len,
                    float(np.std(lens, ddof=1)) if len(lens) > 1 else 0.0,
                    mean_len / rrt_len if rrt_len > 0 else float('nan'),
                    float(min(cl)) if cl else float('nan'),
                    float(np.mean(cl)) if cl else float('nan'),
                    float(np.mean(tc)) if tc else float('nan'),
                    float(np.std(tc, ddof=1)) if len(tc) > 1 else 0.0,
                    float(np.mean([_outside_share(r.trajectory, robot, scene.grid)
                                   for r in ok])) if ok else float('nan'),
                    guesses))
            if progress is not None:
                progress(f'{task} {combo}')
    return SweepResult(dict(sweep), tuple(rows), opts.trials, opts.robot_task,
                       time.perf_counter() - t_all)


def _fmt(x: float, nd: int = 3) -> str:
    return 'n/a' if x is None or not math.isfinite(x) else f'{x:.{nd}f}'


def _value(v: Any) -> str:
    return f'{v:g}' if isinstance(v, float) else str(v)


def sweep_table(result: SweepResult) -> list[str]:
    """Return the markdown table: one row per task, combination and method."""
    keys = list(result.sweep)
    head = ['Task'] + keys + ['Method', 'trajlen [m]', 'trajlen / RRT',
                              'least volume clearance [m]', 'per-run least [m]',
                              'trajcost (its Occ+SDF map)', 'outside the grid [%]',
                              'winning starts']
    L = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    label = {'rrt': 'RRT', 'occ': 'Occ', 'occ_sdf': 'Occ+SDF'}
    for r in result.rows:
        L.append('| ' + ' | '.join(
            [r.task] + [_value(r.values[k]) for k in keys] + [
                label.get(r.method, r.method), _fmt(r.trajlen), _fmt(r.ratio, 2),
                _fmt(r.clearance), _fmt(r.clearance_mean), _fmt(r.trajcost, 2),
                _fmt(100 * r.outside, 1),
                ', '.join(f'{g} {n}' for g, n in sorted(r.guesses.items()))]) + ' |')
    return L


def write_sweep(result: SweepResult, out_dir: str | Path, figure: bool = True,
                command: str = '') -> list[Path]:
    """Write ``cost_sweep.md``, ``cost_sweep.json`` and ``fig_cost_sweep.png``; return paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    jpath = out / 'cost_sweep.json'
    jpath.write_text(json.dumps(result.to_dict(), indent=1) + '\n', encoding='utf-8')
    paths.append(jpath)
    fig = None
    if figure:
        fig = write_sweep_figure(result, out / 'fig_cost_sweep.png')
        paths.append(fig)
    L = ['# Cost trade-off sweep (issue 16)', '']
    if command:
        L += [f'Command: `{command}`', '']
    L += [f'Robot task `{result.robot_task}`, {result.trials} seeds per method and combination '
          '(the RRT baseline planned once per seed; it ignores the cost), maps from the '
          'training trials of each threading task. trajlen: eq. (10), the mean; trajlen / '
          'RRT: to the baseline\'s mean; least volume clearance: the smallest distance of any '
          'robot sample sphere (with its radius) to the voxels with H > 0 over the executed '
          'motion (negative: inside), least over the runs and the mean of each run\'s least; '
          'trajcost: eq. (9) in the combination\'s Occ+SDF map (so RRT > Occ > Occ+SDF reads '
          'along a combination); outside the grid: the share of the 30 metric configurations '
          'with a sample sphere outside the grid.', '']
    L += sweep_table(result)
    L += ['', f'{len(result.rows)} rows in {result.seconds:.1f} s.', '']
    if fig is not None:
        L += [f'![{fig.stem}]({fig.name})', '']
    mpath = out / 'cost_sweep.md'
    mpath.write_text('\n'.join(L) + '\n', encoding='utf-8')
    paths.insert(0, mpath)
    return paths


def write_sweep_figure(result: SweepResult, path: str | Path) -> Path:
    """Plot trajlen / RRT against the least clearance (left) and trajcost (right)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    keys = list(result.sweep)
    tasks = list(dict.fromkeys(r.task for r in result.rows))
    fig, axes = plt.subplots(len(tasks), 2, figsize=(11, 4.2 * len(tasks)), squeeze=False)
    style = {'occ': ('tab:blue', 'o'), 'occ_sdf': ('tab:green', 's'), 'rrt': ('tab:red', 'x')}
    label = {'rrt': 'RRT', 'occ': 'Occ', 'occ_sdf': 'Occ+SDF'}
    for ax_row, task in zip(axes, tasks):
        rows = [r for r in result.rows if r.task == task]
        for m in ('rrt', 'occ', 'occ_sdf'):
            mine = [r for r in rows if r.method == m]
            if not mine:
                continue
            c, mk = style[m]
            xs = [r.ratio for r in mine]
            ax_row[0].scatter(xs, [r.clearance for r in mine], c=c, marker=mk, label=label[m])
            ax_row[1].scatter(xs, [r.trajcost for r in mine], c=c, marker=mk, label=label[m])
            if m != 'rrt':
                for r in mine:
                    text = ', '.join(_value(r.values[k]) for k in keys)
                    ax_row[0].annotate(text, (r.ratio, r.clearance), fontsize=6,
                                       xytext=(2, 2), textcoords='offset points')
                    ax_row[1].annotate(text, (r.ratio, r.trajcost), fontsize=6,
                                       xytext=(2, 2), textcoords='offset points')
        ax_row[0].axhline(0.05, color='grey', lw=0.8, ls='--')
        ax_row[0].axhline(0.0, color='grey', lw=0.8)
        for ax in ax_row:
            ax.axvline(1.2, color='tab:blue', lw=0.6, ls=':')
            ax.axvline(1.7, color='tab:green', lw=0.6, ls=':')
            ax.set_xlabel('trajlen / RRT')
            ax.legend(fontsize=7)
        ax_row[0].set_ylabel('least volume clearance to H > 0 [m]')
        ax_row[1].set_ylabel('trajcost (its Occ+SDF map)')
        ax_row[0].set_title(f'{task}: labels = {", ".join(keys)}', fontsize=9)
        ax_row[1].set_title(f'{task}: trajcost (RRT in each map)', fontsize=9)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
