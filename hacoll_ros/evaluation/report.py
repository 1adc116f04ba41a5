"""
``results.json`` and ``results.md`` of ``hacoll evaluate`` (the paper's Table I and Fig. 5).

The markdown holds a table shaped like the paper's Table I (execution time, task success per
task) with the simulated columns beside it, the per-task trajectory metrics (Fig. 5's numbers),
and for each task whether each of the paper's orderings holds:

* trajcost RRT > Occ > Occ+SDF,
* trajlen RRT < Occ < Occ+SDF,
* task success of STOMP Occ above the baseline and of STOMP Occ+SDF above the baseline,

each with the numbers it rests on (means, stds, Welch's t-test p-value) and, where it does not
hold, the facts from the data that explain it (penetration shares, distances, spreads).

Beside them: the paper's Table I numbers next to ours method by method with the differences
explained (:func:`table_i_side_by_side`), the clearance sweep of the simulated success (a
geometric proxy, :func:`clearance_sweep`), why the baseline scores what it does (the straight
line measured in each map, :func:`baseline_notes`), the further robot tasks
(:func:`robot_task_lines`) and the eq. (3) unit ablation (:func:`ablation_lines`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from hacoll_ros.evaluation.experiment import (METHOD_LABELS, METHODS, EvaluationResult,
                                              MethodSummary, TaskResult)

#: The paper's reported numbers (Sec. III-B and Table I) for the comparison section.
PAPER = {
    'trajcost': {'rrt': (8272.30, 23.18), 'occ': (8254.23, 8.21), 'occ_sdf': (8215.83, 14.47)},
    'trajlen': {'rrt': (0.68, 0.01), 'occ': (0.76, 0.09), 'occ_sdf': (1.11, 0.20)},
    'exec_time': {'rrt': 2.462, 'occ': 3.083, 'occ_sdf': 3.969},
    'success': {'short': {'rrt': (75.00, 14.14), 'occ': (95.00, 5.00),
                          'occ_sdf': (93.75, 21.18)},
                'long': {'rrt': (43.75, 26.43), 'occ': (92.50, 6.61),
                         'occ_sdf': (86.25, 15.76)}},
    'preference': {'rrt': (1.125, 0.331), 'occ': (3.625, 0.857), 'occ_sdf': (2.250, 0.661)},
}

SHORT = {'rrt': 'RRT', 'occ': 'Occ', 'occ_sdf': 'Occ+SDF'}


@dataclass(frozen=True)
class OrderingCheck:
    """
    Whether one of the paper's orderings holds on one task.

    Attributes
    ----------
    task, name
        Task and ordering label (e.g. ``trajcost RRT > Occ > Occ+SDF``).
    holds
        True when every pairwise relation holds on the means; None when a method is missing.
    pairs
        Per relation ``(a, b)`` meaning "a > b" for the stated metric: means, stds, p-value.
    explanation
        Facts from the data (always given; the reasons when it does not hold).

    """

    task: str
    name: str
    holds: bool | None
    pairs: tuple[dict, ...]
    explanation: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict:
        """JSON-friendly mapping."""
        return {'task': self.task, 'ordering': self.name, 'holds': self.holds,
                'pairs': list(self.pairs), 'explanation': list(self.explanation)}


def _f(x: float, nd: int = 3) -> str:
    return 'n/a' if x is None or not math.isfinite(x) else f'{x:.{nd}f}'


def _ablation_pairs(result):
    """Yield (task, Occ+SDF in metres, Occ+SDF in voxels) method results of the ablation."""
    for t, ab in result.ablation.items():
        main = result.tasks.get(t)
        if main is not None and 'occ_sdf' in main.methods and 'occ_sdf' in ab.methods:
            yield t, main.methods['occ_sdf'], ab.methods['occ_sdf']


def _pm(stat, nd: int = 3, scale: float = 1.0) -> str:
    if stat.n == 0:
        return 'n/a'
    return f'{stat.mean * scale:.{nd}f} ± {stat.std * scale:.{nd}f}'


def _values(task: TaskResult, method: str, metric: str) -> list[float]:
    if metric == 'success':
        per = {}
        for a in task.attempts:
            if a.method == method:
                per.setdefault(a.human_trial, []).append(0.0 if a.blocked else 1.0)
        return [float(np.mean(v)) for v in per.values()]
    return [getattr(r, metric) for r in task.runs_of(method)
            if r.success and math.isfinite(getattr(r, metric))]


def _welch_p(a: Sequence[float], b: Sequence[float]) -> float:
    """Two-sided Welch t-test p-value (NaN when it is undefined)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.size < 2 or b.size < 2:
        return float('nan')
    scale = max(float(np.abs(np.concatenate([a, b])).max()), 1e-300)
    if a.std() <= 1e-12 * scale and b.std() <= 1e-12 * scale:
        return 0.0 if abs(a.mean() - b.mean()) > 1e-12 * scale else 1.0
    import warnings
    from scipy import stats
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        p = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
    return p


def _stat(summary: MethodSummary, metric: str):
    return getattr(summary, metric)


def _pair(task: TaskResult, metric: str, hi: str, lo: str) -> dict:
    """Test the relation mean(hi) > mean(lo) of a metric."""
    s_hi, s_lo = _stat(task.methods[hi], metric), _stat(task.methods[lo], metric)
    p = _welch_p(_values(task, hi, metric), _values(task, lo, metric))
    holds = bool(s_hi.n and s_lo.n and s_hi.mean > s_lo.mean)
    return {'greater': hi, 'smaller': lo, 'metric': metric,
            'greater_mean': s_hi.mean, 'greater_std': s_hi.std,
            'smaller_mean': s_lo.mean, 'smaller_std': s_lo.std,
            'p_value': None if not math.isfinite(p) else p, 'holds': holds}


def _intrusion(summary: MethodSummary) -> str:
    """Deepest robot-volume intrusion (cm), then mean over runs (cm) and time share (%)."""
    s = summary.intrusion
    if not s.n:
        return 'n/a'
    return (f'max {_f(100.0 * summary.intrusion_max, 2)} (mean {_f(100.0 * s.mean, 2)}; '
            f'{_f(100.0 * summary.intrusion_share.mean, 2)} % of time)')


def _pen(task: TaskResult, m: str) -> str:
    s = task.methods[m].penetration
    return f'{100 * s.mean:.2f} %' if s.n else 'n/a'


def _explain_cost_or_length(task: TaskResult, metric: str, pair: dict) -> list[str]:
    hi, lo = pair['greater'], pair['smaller']
    A, B = task.methods[hi], task.methods[lo]
    unit = '' if metric == 'trajcost' else ' m'
    out = []
    if pair['holds']:
        return out
    diff = pair['smaller_mean'] - pair['greater_mean']
    spread = max(pair['greater_std'], pair['smaller_std'])
    rel = f'{SHORT[lo]} {_f(pair["smaller_mean"])}{unit} vs {SHORT[hi]} ' \
        f'{_f(pair["greater_mean"])}{unit}'
    if spread > 0 and diff <= spread:
        out.append(f'{rel}: the reversal ({_f(diff)}{unit}) is within the run-to-run spread '
                   f'(std up to {_f(spread)}{unit}; Welch p = {_f(pair["p_value"], 3)}).')
    else:
        out.append(f'{rel}: a reversal of {_f(diff)}{unit} (Welch p = '
                   f'{_f(pair["p_value"], 3)}).')
    out.append(f'Penetration (robot sample points in voxels with H > 0): {SHORT[hi]} '
               f'{_pen(task, hi)}, {SHORT[lo]} {_pen(task, lo)}; mean trajlen {SHORT[hi]} '
               f'{_f(A.trajlen.mean)} m, {SHORT[lo]} {_f(B.trajlen.mean)} m.')
    pa, pb = A.penetration.mean, B.penetration.mean
    if metric == 'trajcost':
        if A.penetration.n and B.penetration.n and pa < 1e-9 and pb < 1e-9:
            out.append('Neither enters the observed human region: the whole difference comes '
                       'from the background of the occ_sdf map (the unvisited-voxel occH times '
                       'sdfH, which falls off with distance from the region), summed over the '
                       '30 waypoints and the robot\'s sample points.')
        elif lo != 'rrt' and pb > pa:
            out.append(f'{SHORT[lo]} enters the human region more often than {SHORT[hi]} '
                       f'({100 * pb:.2f} % vs {100 * pa:.2f} %): its optimum in its own map '
                       'is not the optimum of the occ_sdf map the metric uses.')
        if hi == 'rrt':
            out.append('The RRT baseline is planned without the human map; its trajcost is '
                       'low when its path happens to pass outside the human region.')
    else:
        if hi != 'rrt' and B.penetration.n and A.penetration.n:
            out.append(f'{SHORT[hi]} reaches a penetration of {_pen(task, hi)} with a path of '
                       f'{_f(A.trajlen.mean)} m; {SHORT[lo]} needs {_f(B.trajlen.mean)} m for '
                       f'{_pen(task, lo)}: in this scene the avoiding detour of the '
                       f'{SHORT[lo]} cost is not longer.')
        if lo == 'rrt' or hi == 'rrt':
            r = task.methods['rrt']
            out.append(f'The baseline path is {_f(r.trajlen.mean)} ± {_f(r.trajlen.std)} m '
                       f'long with penetration {_pen(task, "rrt")}.')
    if A.fallbacks or B.fallbacks:
        out.append(f'STOMP fell back to the collision-free RRT path in {A.fallbacks} '
                   f'({SHORT[hi]}) and {B.fallbacks} ({SHORT[lo]}) runs.')
    return out


def _explain_success(task: TaskResult, pair: dict, clearance: float) -> list[str]:
    hi, lo = pair['greater'], pair['smaller']
    A, B = task.methods[hi], task.methods[lo]
    if pair['holds']:
        return []
    out = [f'Success {SHORT[hi]} {100 * A.success.mean:.1f} % vs {SHORT[lo]} '
           f'{100 * B.success.mean:.1f} % ({A.blocked}/{A.attempts} and {B.blocked}/'
           f'{B.attempts} attempts blocked).']
    if A.blocked == 0 and B.blocked == 0:
        out.append(f'No attempt of either method came closer than the clearance of '
                   f'{clearance:.3f} m (smallest distances {_f(A.min_distance)} m and '
                   f'{_f(B.min_distance)} m): with these held-out motions and start offsets '
                   'the baseline does not block the human either, so the rates tie.')
    elif A.attempts and B.attempts and A.blocked == A.attempts and B.blocked == B.attempts:
        out.append(f'Every attempt of both methods was blocked (smallest distances '
                   f'{_f(A.min_distance)} m and {_f(B.min_distance)} m): the robot cannot move '
                   'from A to B without coming within the clearance of the held-out motions.')
    out.append(f'Penetration {SHORT[hi]} {_pen(task, hi)}, {SHORT[lo]} {_pen(task, lo)}; mean '
               f'per-attempt minimum distance {SHORT[hi]} {_f(A.min_distance_mean)} m, '
               f'{SHORT[lo]} {_f(B.min_distance_mean)} m.')
    if A.plans_failed:
        out.append(f'{A.plans_failed} {SHORT[hi]} plans failed and were not replayed.')
    return out


def data_notes(task: TaskResult, clearance: float, robot: Mapping[str, Any]) -> list[str]:
    """Facts of one task's data worth stating beside the tables (identical runs, near misses)."""
    out = []
    shares = [h.get('outside_training_share') for h in task.heldout_info]
    shares = [x for x in shares if x is not None and math.isfinite(x)]
    if shares:
        out.append(f'{100 * float(np.mean(shares)):.1f} % of the held-out workers\' body-model '
                   'points (in the grid) lie in voxels no training trial occupied (per trial: '
                   + ', '.join(f'{100 * x:.1f} %' for x in shares) + ').')
    for m, s in task.methods.items():
        ok = [r for r in task.runs_of(m) if r.success]
        if len(ok) > 1:
            first = ok[0].configurations
            same = all(r.configurations is not None and first is not None
                       and np.allclose(r.configurations, first, atol=1e-9) for r in ok)
            if same:
                out.append(f'All {len(ok)} {SHORT[m]} runs gave the same trajectory (guess '
                           f'`{ok[0].guess}`): its spread is zero, not its uncertainty.')
        if s.plans_failed:
            out.append(f'{s.plans_failed} of {s.plans} {SHORT[m]} plans failed and are '
                       'excluded from the metrics and the replay.')
        near = s.blocked - s.overlaps
        if m != 'rrt' and s.blocked and s.penetration.n and s.penetration.mean < 0.005:
            rmax = robot.get('radius_max')
            rtxt = f' (radius up to {rmax:.3f} m)' if rmax else ''
            out.append(
                f'{SHORT[m]} keeps its sample-sphere centres out of the training region '
                f'(penetration {100 * s.penetration.mean:.2f} % at the metric waypoints), yet '
                f'{s.blocked} of {s.attempts} attempts came within the {clearance:.3f} m '
                f'clearance ({s.overlaps} overlapping, {near} near misses): penetration counts '
                f'sphere centres, while a block needs only the spheres{rtxt} within the '
                'clearance of a held-out body' + (
                    ', and the held-out bodies also move where no training trial went'
                    if shares and float(np.mean(shares)) > 0.01 else
                    ' - the held-out bodies stay inside the training region, so these are paths '
                    'that run along its boundary') + (
                    '; occH (eq. 2) is flat outside the region, so nothing in the Occ cost keeps '
                    'a path away from its boundary (the sdfH term of Occ+SDF does).'
                    if m == 'occ' else
                    '; the sdfH term (eq. 3) falls off with the distance from the region, so it '
                    'keeps paths only a limited distance away.'))
    return out


#: Clearances (m) of the sweep table when the options give none (the default of the options).
SENSITIVITY_CLEARANCES = (0.0, 0.02, 0.05, 0.1)


def success_at_clearance(task: TaskResult, method: str, clearance: float) -> float:
    """
    Success rate (mean over held-out trials) had the clearance been ``clearance`` m.

    Recomputed from the stored per-attempt minimum distances, no new replay: an attempt is
    unblocked when its minimum robot-human distance is at least the clearance (the replay's
    ``blocked`` is ``min_distance < clearance``).
    """
    per = {}
    for a in task.attempts:
        if a.method == method:
            per.setdefault(a.human_trial, []).append(a.min_distance >= clearance)
    return float(np.mean([np.mean(v) for v in per.values()])) if per else float('nan')


def _sweep(result: EvaluationResult) -> list[float]:
    cs = getattr(result.options, 'clearance_sweep', None) or SENSITIVITY_CLEARANCES
    return sorted(set(float(c) for c in cs) | {result.options.replay.clearance})


def sweep_of(task: TaskResult, clearances: Sequence[float]) -> dict:
    """Clearance (``'%.3f'`` m) -> method -> success of one task result."""
    return {f'{c:.3f}': {m: success_at_clearance(task, m, c) for m in task.methods}
            for c in clearances}


def clearance_sensitivity(result: EvaluationResult) -> dict:
    """Task -> clearance -> method -> success of the primary robot task (``clearance_sweep``)."""
    cs = _sweep(result)
    return {t: sweep_of(tr, cs) for t, tr in result.tasks.items()}


def clearance_sweep(result: EvaluationResult) -> dict:
    """Robot task -> task -> clearance -> method -> success, every robot task of the run."""
    cs = _sweep(result)
    out = {result.options.robot_task: clearance_sensitivity(result)}
    for rt, by in result.robot_tasks.items():
        out[rt] = {t: sweep_of(tr, cs) for t, tr in by.items()}
    return out


def _ratio(a: float, b: float) -> str:
    return 'n/a' if not (math.isfinite(a) and math.isfinite(b) and b != 0) else f'{a / b:.3f}'


def _order_holds(vals: Sequence[float]) -> bool | None:
    if any(not math.isfinite(v) for v in vals):
        return None
    return all(x < y for x, y in zip(vals, vals[1:]))


def table_i_side_by_side(result: EvaluationResult) -> list[dict]:
    """
    Put the paper's Table I (and Sec. III-B) beside ours, method by method.

    One row per method and quantity: ``paper`` (mean, std or None), ``ours`` (task -> mean,
    std of the primary robot task), ``note`` (the difference, from the data). The quantities:
    execution time, task success per task, trajcost, trajlen, human preference (not simulated).
    """
    methods = [m for m in METHODS if m in result.options.methods]
    tasks = list(result.tasks)
    c = result.options.replay.clearance
    sweep = clearance_sensitivity(result)

    def ours(metric: str, m: str, scale: float = 1.0) -> dict:
        out = {}
        for t in tasks:
            s = getattr(result.tasks[t].methods[m], metric)
            out[t] = (s.mean * scale, s.std * scale) if s.n else (float('nan'), float('nan'))
        return out

    def mean_of(metric: str, m: str, t: str) -> float:
        s = getattr(result.tasks[t].methods[m], metric)
        return s.mean if s.n else float('nan')

    rows = []
    have = all(k in methods for k in METHODS)
    for m in methods:
        # execution time
        order = {t: _order_holds([mean_of('exec_time', k, t) for k in METHODS])
                 for t in tasks} if have else {}
        rat = ', '.join(f'{t} {_ratio(mean_of("exec_time", m, t), PAPER["exec_time"][m])}'
                        for t in tasks)
        note = f'ours / paper: {rat}. TOPP-RA time-optimal at the planner\'s limits (a).'
        if m == 'rrt' and order:
            note += ' Ordering RRT < Occ < Occ+SDF (paper: holds): ' + ', '.join(
                f'{t} {_yes(order[t]).replace("**", "")}' for t in tasks) + '.'
        rows.append({'method': m, 'quantity': 'Execution time [s]',
                     'paper': (PAPER['exec_time'][m], None), 'ours': ours('exec_time', m),
                     'note': note})
        # success per task
        for t in tasks:
            if t not in PAPER['success']:
                continue
            s = result.tasks[t].methods[m]
            pv = PAPER['success'][t][m]
            by_c = sweep.get(t, {})
            vals = [100.0 * v[m] for v in by_c.values() if m in v]
            rng = (f'{min(vals):.0f}-{max(vals):.0f} % over clearances '
                   f'{min(float(k) for k in by_c) * 100:g}-{max(float(k) for k in by_c) * 100:g}'
                   ' cm') if vals else ''
            note = f'proxy (b): blocked within {100 * c:g} cm; {rng}.'
            if s.success.n and 100.0 * s.success.mean < pv[0] - 20.0:
                note += (f' {s.overlaps} of {s.attempts} attempts overlap a held-out body: the '
                         'replayed person never makes room, the paper\'s subjects adapted.')
            elif s.success.n and 100.0 * s.success.mean > pv[0] + 5.0:
                note += (' No hesitation or misjudged timing is simulated, only geometric '
                         'blocks.')
            rows.append({'method': m, 'quantity': f'Task success ({t}) [%]', 'paper': pv,
                         'ours': {t: (100.0 * s.success.mean, 100.0 * s.success.std)
                                  if s.success.n else (float('nan'), float('nan'))},
                         'note': note})
        # trajcost and trajlen: scale-free comparison as ratios to the baseline
        for metric, label, unit in (('trajcost', 'trajcost (eq. 9)', ''),
                                    ('trajlen', 'trajlen (eq. 10) [m]', ' m')):
            pv = PAPER[metric][m]
            if m == 'rrt' or 'rrt' not in methods:
                note = ('absolute scale differs (c).' if metric == 'trajcost' else
                        'a different A -> B (d).')
            else:
                pr = pv[0] / PAPER[metric]['rrt'][0]
                ours_r = ', '.join(
                    f'{t} {_ratio(mean_of(metric, m, t), mean_of(metric, "rrt", t))}'
                    for t in tasks)
                note = f'ratio to RRT: paper {pr:.3f}, ours {ours_r} ' + \
                    ('(c).' if metric == 'trajcost' else '(d).')
            rows.append({'method': m, 'quantity': label, 'paper': pv, 'ours': ours(metric, m),
                         'note': note})
        rows.append({'method': m, 'quantity': 'Human preference (1-5 Likert)',
                     'paper': PAPER['preference'][m], 'ours': {},
                     'note': 'not simulated: no subjects (b).'})
    return rows


#: The general notes (a)-(d) under the side-by-side table.
TABLE_I_NOTES = (
    '(a) Execution time: the paper measured its trajectories on the real UR arm with a time '
    'parameterization it does not state; ours are timed by the planner (TOPP-RA, time-optimal '
    'within the joint velocity and acceleration limits of config/planner.yaml) on a different '
    'A -> B, so only the ordering between methods compares.',
    '(b) Task success: the paper\'s rates are 8 real subjects x 10 trials per task and method, '
    'people who saw the robot and adapted to it; ours is a geometric proxy: open-loop replayed '
    'held-out human trials, an attempt blocked when a robot sample sphere comes within the '
    'clearance of a body capsule. The std is over held-out trials (the paper\'s over '
    'subjects). Human preference needs people and is not simulated.',
    '(c) trajcost: the paper sums the cost over the voxels each configuration occupies in its '
    'own map (about 8272 per trajectory); ours sums eq. (8) over the 34 sample-sphere centres '
    'at 30 waypoints in our Occ+SDF map. The absolute numbers do not compare; the ratios to '
    'the baseline do.',
    '(d) trajlen: the paper does not give its A and B (its baseline moves 0.68 m); ours is the '
    'bundled a_to_b, a 2.7 rad turn of the shoulder pan. The ratios to the baseline compare.',
)


def _cell(v: tuple | None, nd: int) -> str:
    if not v:
        return 'n/a'
    mean, std = v
    if mean is None or not math.isfinite(mean):
        return 'n/a'
    return f'{mean:.{nd}f}' + ('' if std is None or not math.isfinite(std) else
                               f' ± {std:.{nd}f}')


def _side_by_side_lines(result: EvaluationResult) -> list[str]:
    rows = table_i_side_by_side(result)
    L = ['| Method | Quantity | Paper | Ours | Difference explained |', '|---|---|---|---|---|']
    for r in rows:
        nd = 2 if ('success' in r['quantity'] or 'trajcost' in r['quantity']) else 3
        paper = _cell(r['paper'], nd)
        ours = '; '.join(f'{t}: {_cell(v, nd)}' for t, v in r['ours'].items()) or 'n/a'
        L.append(f'| {METHOD_LABELS[r["method"]]} | {r["quantity"]} | {paper} | {ours} | '
                 f'{r["note"]} |')
    return L + [''] + [f'{n}' for n in TABLE_I_NOTES] + ['']


def _line_text(f: Mapping[str, Any]) -> str:
    """One sentence of :func:`straight_line_facts`."""
    parts = []
    if f.get('ee_to_work_center') is not None:
        parts.append(f'its end effector passes {_f(f["ee_to_work_center"])} m from the work '
                     f'centre {f.get("work_center")} (the nearest sphere surface '
                     f'{_f(f["body_to_work_center"])} m)')
    parts.append(f'penetration {100 * f["penetration"]:.2f} %')
    parts.append(f'volume intrusion {100 * f["intrusion"]:.2f} cm in '
                 f'{100 * f["intrusion_share"]:.1f} % of the line')
    if f.get('clearance') is not None:
        parts.append(f'clearance of the arm\'s volume to the human region {_f(f["clearance"])} m '
                     '(to within a voxel; negative: inside)')
    return ', '.join(parts)


def _deviation(task: TaskResult, m: str) -> tuple[float, float]:
    d = [r.line_deviation for r in task.runs_of(m) if r.success and math.isfinite(
        r.line_deviation)]
    return (float(np.mean(d)), float(np.max(d))) if d else (float('nan'), float('nan'))


def baseline_notes(task: TaskResult, clearance: float) -> list[str]:
    """Why the baseline scores what it does on one task: the straight line and the RRT runs."""
    f = task.straight_line
    out = []
    if f:
        out.append(f'The straight joint line A -> B in this map: {_line_text(f)}.')
    if 'rrt' in task.methods:
        r = task.methods['rrt']
        mean_d, max_d = _deviation(task, 'rrt')
        txt = (f'The RRT baseline plans without the human map: its end effector stays within '
               f'{_f(mean_d)} m of the line\'s path on average (at most {_f(max_d)} m), so it '
               f'crosses the region as the line does (volume intrusion max '
               f'{_f(100 * r.intrusion_max, 2)} cm, penetration {100 * r.penetration.mean:.2f} '
               f'%); {r.overlaps} of {r.attempts} attempts overlap a held-out body and '
               f'{r.blocked} come within {clearance:.3f} m')
        if r.success.n and r.success.mean == 0.0:
            txt += (', so it scores 0 %: the held-out person works at that spot throughout '
                    'and, replayed open loop, never makes room.')
        else:
            txt += '.'
        out.append(txt)
    return out


def _method_rows(task: TaskResult, label=None) -> list[str]:
    out = []
    for m, s in task.methods.items():
        mean_d, max_d = _deviation(task, m)
        out.append('| ' + ' | '.join([
            label or METHOD_LABELS[m], _pm(s.trajcost, 2), _pm(s.trajlen), _pm(s.exec_time),
            _pm(s.penetration, 2, 100.0), _intrusion(s), _pm(s.success, 2, 100.0),
            f'{s.blocked} / {s.attempts}', _f(s.min_distance),
            f'{_f(mean_d)} (max {_f(max_d)})', f'{s.straight_lines} / {s.plans - s.plans_failed}',
            str(s.plans_failed)]) + ' |')
    return out


_METHOD_HEAD = ['trajcost', 'trajlen [m]', 'exec. time [s]', 'penetration [%]',
                'volume intrusion [cm]', 'success [%]', 'blocked / attempts', 'min. dist. [m]',
                'ee distance from the line [m]', 'straight-line runs', 'failed plans']


def robot_task_lines(result: EvaluationResult) -> list[str]:
    """Sections of the ``extra_robot_tasks``: the straight line's facts and every method."""
    L: list[str] = []
    rb = result.robot.get('tasks', {})
    for rt, by in result.robot_tasks.items():
        info = rb.get(rt, {})
        L += [f'## Robot task `{rt}`: where avoiding the human costs nothing', '']
        if info:
            L += [f'From A = {[round(x, 4) for x in info["start"]]} to the goal '
                  f'{[round(x, 4) for x in info["goal"]]} rad (end effector '
                  f'{[round(x, 3) for x in info["start_ee"]]} -> '
                  f'{[round(x, 3) for x in info["goal_ee"]]} m), on the same maps, with the '
                  'same planner options and held-out trials as above; not part of Table I or '
                  'the orderings.', '']
        for t, tr in by.items():
            f = tr.straight_line
            L += [f'### `{rt}` on task `{t}`', '']
            if f:
                free = f['penetration'] == 0.0 and f['intrusion'] == 0.0
                L += [f'The straight joint line: {_line_text(f)}; its end-effector path is '
                      f'{_f(f["ee_path_length"])} m. '
                      + ('It is free of the human region: the line is the cheapest answer a '
                         'human-aware planner could give.' if free else
                         '**It is not free of the human region in this map.**'), '']
            L += ['| Method | ' + ' | '.join(_METHOD_HEAD) + ' |',
                  '|' + '---|' * (len(_METHOD_HEAD) + 1)]
            L += _method_rows(tr)
            L.append('')
            notes = []
            if f:
                for m, s in tr.methods.items():
                    if s.trajlen.n:
                        ratio = _ratio(s.trajlen.mean, f['ee_path_length'])
                        notes.append(f'{SHORT[m]}: trajlen {ratio}x the line\'s, success '
                                     f'{100 * s.success.mean:.1f} %.')
            if 'occ' in tr.methods and 'occ_sdf' in tr.methods and f:
                o, sd = tr.methods['occ'], tr.methods['occ_sdf']
                if sd.trajlen.n and o.trajlen.n and sd.trajlen.mean > 1.2 * o.trajlen.mean:
                    notes.append('Occ+SDF leaves the line even here: sdfH (eq. 3) still falls '
                                 'off with the distance from the region where the line runs '
                                 '(the sdf units decide how far: results/cost_sweep.md), so '
                                 'its cost rewards moving farther away, while occH (Occ) is '
                                 'flat outside the region.')
            if notes:
                L += ['Notes from the data:', ''] + [f'- {n}' for n in notes] + ['']
    return L


def _units_label(units) -> str:
    return 'metres' if units == 'm' else ('voxels' if units == 'voxels' else f'{units:g} m')


def _main_units(result: EvaluationResult):
    costs = result.planner_options.get('task_costs', {})
    task = result.robot.get('task')
    units = (costs.get(task) or {}).get('sdf_units')
    if units is None:
        for tr in result.tasks.values():
            if tr.layers is not None:
                return getattr(tr.layers, 'sdf_units', None) or 'm'
    return units


def ablation_lines(result: EvaluationResult) -> list[str]:
    """Return the eq. (3) unit ablation: Occ+SDF with the default sdf units and in metres."""
    if not result.ablation:
        return []
    main_u = _units_label(_main_units(result))
    L = ['## Ablation: the unit of the sdf in eq. (3)', '',
         f'STOMP Occ+SDF with the sdf of eq. (3) in units of {main_u} (the default, the rows '
         'above) and in metres (the paper\'s literal reading and the default before issue '
         '16; `sdf_units`, docs/cost_layers.md), same seeds; trajcost is measured in the '
         'default Occ+SDF map for both.', '',
         '| Task | sdf unit | ' + ' | '.join(_METHOD_HEAD) + ' |',
         '|---|---|' + '---|' * len(_METHOD_HEAD)]
    for t, ab in result.ablation.items():
        main = result.tasks.get(t)
        if main is not None and 'occ_sdf' in main.methods:
            sub = TaskResultView(main, ('occ_sdf',))
            L += [f'| {t} | ' + row[2:] for row in _method_rows(sub, main_u)]
        L += [f'| {t} | ' + row[2:] for row in _method_rows(ab, 'metres')]
    L.append('')
    notes = []
    for t, a, v in _ablation_pairs(result):
        notes.append(f'{t}: metres vs {main_u}: trajlen {_f(v.trajlen.mean)} vs '
                     f'{_f(a.trajlen.mean)} m, trajcost {_f(v.trajcost.mean, 2)} vs '
                     f'{_f(a.trajcost.mean, 2)}, least volume clearance '
                     f'{_f(v.clearance_min)} vs {_f(a.clearance_min)} m, success '
                     f'{100 * v.success.mean:.1f} vs {100 * a.success.mean:.1f} %.')
    notes.append('In metres the grid\'s distances (-0.13 .. 1.41 m) stay on the near-linear '
                 'part of atan, so sdfH keeps falling all the way to the grid\'s edge and '
                 'rewards every further centimetre away from the person: the arm swings wide. '
                 f'In units of {main_u} atan saturates within a few units: sdfH falls off '
                 'within ~0.2 m of the region and is nearly flat beyond (results/cost_sweep.md).')
    L += ['Notes from the data:', ''] + [f'- {n}' for n in notes] + ['']
    return L


#: Issue 16's conditions: trajlen ratio to RRT at most this per method ...
FIDELITY_RATIO = {'occ': 1.2, 'occ_sdf': 1.7}
#: ... and the least robot-volume clearance to H > 0 at least this (m).
FIDELITY_CLEARANCE = {'occ': 0.0, 'occ_sdf': 0.05}


def fidelity_lines(result: EvaluationResult) -> list[str]:
    """Return the planner-fidelity table: trajlen ratio to RRT, least clearance, trajcost."""
    rows = []
    for t, tr in result.tasks.items():
        if 'rrt' not in tr.methods:
            continue
        rrt = tr.methods['rrt']
        for m, s in tr.methods.items():
            ratio = s.trajlen.mean / rrt.trajlen.mean if rrt.trajlen.n and s.trajlen.n \
                else float('nan')
            ok = ''
            if m in FIDELITY_RATIO and math.isfinite(ratio):
                good = ratio <= FIDELITY_RATIO[m] and math.isfinite(s.clearance_min) and \
                    s.clearance_min >= FIDELITY_CLEARANCE[m]
                ok = 'yes' if good else 'no'
            rows.append(f'| {t} | {METHOD_LABELS[m]} | {_ratio(s.trajlen.mean, rrt.trajlen.mean)}'
                        f' | {_f(s.clearance_min)} | {_pm(s.clearance)} | {_pm(s.trajcost, 2)}'
                        f' | {ok or "-"} |')
    if not rows:
        return []
    units = _units_label(_main_units(result))
    return ['## Planner fidelity: path length, clearance and trajcost (issue 16)', '',
            'trajlen as a ratio to the RRT baseline\'s mean (the paper: Occ 1.118, Occ+SDF '
            '1.632); least volume clearance: the smallest distance (m) of any robot sample '
            'sphere, with its radius, to the voxels with H > 0 over the executed motion (the '
            'sdf of H interpolated trilinearly; negative: inside), the least over the runs and '
            'the mean of each run\'s least; trajcost (eq. 9) in the task\'s Occ+SDF map (sdf '
            f'in units of {units}; outside the grid a point costs its nearest grid voxel). '
            'Conditions: Occ <= 1.2x and clearance >= 0 (out of H > 0), Occ+SDF <= 1.7x and '
            'clearance >= 0.05 m. The sweep behind the defaults: results/cost_sweep.md.', '',
            '| Task | Method | trajlen / RRT | least volume clearance [m] | per-run least '
            '[m] | trajcost | conditions hold |',
            '|---|---|---|---|---|---|---|'] + rows + ['']


class TaskResultView:
    """A task result restricted to some methods (for table rows), read-only."""

    def __init__(self, task: TaskResult, methods: Sequence[str]) -> None:
        self._task = task
        self.methods = {m: task.methods[m] for m in methods if m in task.methods}

    def runs_of(self, method: str):
        """Return the runs of one method."""
        return self._task.runs_of(method)


def map_timing_lines(result: EvaluationResult) -> list[str]:
    """
    Return the cost of the human-aware timing from the map in execution time (a section).

    Per task and method, the duration of the same planned waypoints timed without and with
    the map's speed bound (``map_timing_comparison``; :mod:`hacoll_ros.core.planning.map_timing`).
    Empty when no run was timed both ways.
    """
    rows = []
    for t, task in result.tasks.items():
        for m in task.methods:
            pairs = [(r.exec_time, r.exec_time_map) for r in task.runs
                     if r.method == m and r.success and math.isfinite(r.exec_time_map)]
            if not pairs:
                continue
            off, on = (np.array(v) for v in zip(*pairs))
            rows.append(f'| {t} | {METHOD_LABELS[m]} | {len(pairs)} | '
                        f'{off.mean():.2f} +- {off.std(ddof=1) if len(off) > 1 else 0.0:.2f} | '
                        f'{on.mean():.2f} +- {on.std(ddof=1) if len(on) > 1 else 0.0:.2f} | '
                        f'{np.mean(on / off):.2f} ({np.min(on / off):.2f} - '
                        f'{np.max(on / off):.2f}) |')
    if not rows:
        return []
    mt = dict(result.planner_options.get('map_timing') or {})
    keys = ('human_speed', 'reaction_time', 'separation_distance', 'uncertainty',
            'min_speed_fraction')
    params = ', '.join(f'{k} {mt[k]}' for k in keys if k in mt)
    return ['## Human-aware timing from the map: its cost in execution time', '',
            'Each successful plan\'s waypoints timed without (the time-optimal TOPP-RA timing '
            'of the rows above) and with the map\'s speed bound (planner `map_timing`, ISO/TS '
            '15066 S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z <= d, d the distance of the '
            'robot\'s spheres to the region H > 0; ' + (params or 'defaults') + '). Same '
            'paths; duration in s, mean +- std over the runs; ratio = with / without per run, '
            'mean (min - max).', '',
            '| Task | Method | runs | without [s] | with [s] | ratio |',
            '|---|---|---|---|---|---|'] + rows + ['']


def _beats(by_m: Mapping[str, float]) -> str:
    """``yes`` when both STOMP variants beat the baseline, ``tie`` when all three are equal."""
    if by_m['occ'] == by_m['occ_sdf'] == by_m['rrt']:
        return 'tie'
    return 'yes' if min(by_m['occ'], by_m['occ_sdf']) > by_m['rrt'] else 'no'


def sweep_lines(result: EvaluationResult) -> list[str]:
    """Return the clearance sweep table (every robot task) and what it shows."""
    opts = result.options
    cs = _sweep(result)
    sw = clearance_sweep(result)
    L = ['### The simulated success is a proxy: clearance sweep', '',
         'The success rate here is a geometric proxy with open-loop humans, not a measured task '
         'outcome: a held-out attempt counts as blocked when a robot sample sphere comes within '
         'the clearance of a held-out body capsule, and the replayed person never reacts to the '
         'robot (the paper\'s subjects did). The same attempts scored at other clearances, from '
         f'their stored minimum distances (one replay; the results above use '
         f'{opts.replay.clearance:.3f} m, marked *). "STOMP > RRT" marks where both STOMP '
         'variants beat the baseline ("tie": all three equal). Figure: fig_clearance_sweep.png.',
         '',
         '| Robot task | Task | Method | ' + ' | '.join(
             f'{100 * c:g} cm' + (' *' if c == opts.replay.clearance else '') for c in cs)
         + ' |', '|---|---|---|' + '---|' * len(cs)]
    for rt, by_t in sw.items():
        for t, by_c in by_t.items():
            keys = list(by_c)
            ms = list(next(iter(by_c.values())).keys()) if by_c else []
            for m in ms:
                L.append(f'| {rt} | {t} | {METHOD_LABELS[m]} | '
                         + ' | '.join(f'{100 * by_c[k][m]:.1f} %' for k in keys) + ' |')
            if all(k in ms for k in ('rrt', 'occ', 'occ_sdf')):
                L.append(f'| {rt} | {t} | STOMP > RRT | ' + ' | '.join(
                    _beats(by_c[k]) for k in keys) + ' |')
    L.append('')
    return L


def summary_lines(result: EvaluationResult) -> list[str]:
    """
    Return the console summary of ``hacoll evaluate`` beyond the orderings.

    Per robot task and threading task: the straight line's distance to the work centre and its
    volume intrusion, then each method's success at the clearances of the sweep and its volume
    intrusion; per task of the ablation: Occ+SDF in voxels against metres.
    """
    out = []
    groups = [(result.options.robot_task, result.tasks)] + list(result.robot_tasks.items())
    cs = _sweep(result)
    for rt, by in groups:
        for t, tr in by.items():
            f = tr.straight_line
            if f:
                wc = '' if f.get('ee_to_work_center') is None else \
                    f'ee {f["ee_to_work_center"]:.3f} m from the work centre, '
                out.append(f'{t} {rt}: straight line: {wc}volume intrusion '
                           f'{100 * f["intrusion"]:.2f} cm, penetration '
                           f'{100 * f["penetration"]:.2f} %')
            for m, s in tr.methods.items():
                sweep = ', '.join(f'{100 * success_at_clearance(tr, m, c):.0f}'
                                  for c in cs)
                out.append(f'{t} {rt}: {SHORT[m]}: success % at clearance '
                           f'{"/".join(f"{100 * c:g}" for c in cs)} cm: {sweep}; volume '
                           f'intrusion max {_f(100 * s.intrusion_max, 2)} cm')
    if result.closed_loop is not None:
        from hacoll_ros.evaluation.closed_loop_report import closed_loop_summary_lines
        out += closed_loop_summary_lines(result.closed_loop)
    for t, a, v in _ablation_pairs(result):
        out.append(f'{t}: ablation Occ+SDF sdf in metres vs the default units: trajcost '
                   f'{_f(v.trajcost.mean, 2)} vs {_f(a.trajcost.mean, 2)}, trajlen '
                   f'{_f(v.trajlen.mean)} vs {_f(a.trajlen.mean)} m, success '
                   f'{100 * v.success.mean:.1f} vs {100 * a.success.mean:.1f} %')
    return out


def check_orderings(result: EvaluationResult) -> list[OrderingCheck]:
    """Check the paper's orderings on every task of ``result``."""
    out = []
    clearance = result.options.replay.clearance
    for task_name, task in result.tasks.items():
        have = set(task.methods)
        specs = (
            ('trajcost RRT > Occ > Occ+SDF', 'trajcost', (('rrt', 'occ'), ('occ', 'occ_sdf'))),
            ('trajlen RRT < Occ < Occ+SDF', 'trajlen', (('occ', 'rrt'), ('occ_sdf', 'occ'))),
            ('success STOMP Occ > RRT', 'success', (('occ', 'rrt'),)),
            ('success STOMP Occ+SDF > RRT', 'success', (('occ_sdf', 'rrt'),)),
        )
        for name, metric, rels in specs:
            if not all(a in have and b in have for a, b in rels):
                out.append(OrderingCheck(task_name, name, None, (),
                                         ('not every method of this ordering was run',)))
                continue
            pairs = tuple(_pair(task, metric, a, b) for a, b in rels)
            expl: list[str] = []
            for p in pairs:
                if metric == 'success':
                    expl += _explain_success(task, p, clearance)
                else:
                    expl += _explain_cost_or_length(task, metric, p)
            out.append(OrderingCheck(task_name, name, all(p['holds'] for p in pairs), pairs,
                                     tuple(expl)))
    return out


# -- writing --------------------------------------------------------------------------------
def _clean(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return _clean(obj.item())
    return obj


def results_dict(result: EvaluationResult, figures: Sequence[Path] = ()) -> dict:
    """Everything of ``results.json``: options, per-task summaries, runs, attempts, orderings."""
    data = result.to_dict(include_runs=True)
    data['orderings'] = [c.to_dict() for c in check_orderings(result)]
    data['clearance_sensitivity'] = clearance_sensitivity(result)
    data['clearance_sweep'] = clearance_sweep(result)
    data['table_i'] = [{**r, 'ours': {t: list(v) for t, v in r['ours'].items()},
                        'paper': list(r['paper'])} for r in table_i_side_by_side(result)]
    data['figures'] = [Path(f).name for f in figures]
    data['paper'] = PAPER
    return _clean(data)


def write_json(result: EvaluationResult, path: str | Path,
               figures: Sequence[Path] = ()) -> Path:
    """Write ``results.json``; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'w', encoding='utf-8') as fh:
        json.dump(results_dict(result, figures), fh, separators=(',', ':'), allow_nan=False)
        fh.write('\n')
    return path


def _yes(h: bool | None) -> str:
    return {True: 'holds', False: '**does not hold**', None: 'not tested'}[h]


def markdown(result: EvaluationResult, figures: Sequence[Path] = (),
             command: str = '') -> str:
    """Return the text of ``results.md``."""
    opts = result.options
    tasks = list(result.tasks)
    methods = list(opts.methods)
    L: list[str] = ['# Evaluation: human-behaviour-aware planning on the bundled threading tasks',
                    '']
    if command:
        L += [f'Command: `{command}`', '']
    L += ['Reproduction of Zhao & Pan, Sec. III, in simulation: three methods (RRT baseline, '
          'STOMP with the Occ map, STOMP with the Occ+SDF map), '
          f'{opts.trials} planner runs each (seeds `({opts.seed}, task, k)`), maps built from '
          f'the training trials of each task, the last {opts.holdout} trials held out and '
          'replayed against the executed trajectories. The paper\'s trajcost and trajlen come '
          'from its simulated environment with recorded human data, its success rates from '
          'real subjects working beside a real UR arm; here the human is the bundled '
          'simulated demonstrations (bags/) throughout.', '']
    rb = result.robot
    if rb.get('start') and rb.get('goal'):
        L += [f'Robot: {rb.get("model", "?")}, {rb.get("sample_points", "?")} sample spheres '
              f'(radius {_f(rb.get("radius_min"))}-{_f(rb.get("radius_max"))} m); task '
              f'`{rb.get("task")}` from A = {[round(x, 4) for x in rb["start"]]} to B = '
              f'{[round(x, 4) for x in rb["goal"]]} rad (end effector '
              f'{[round(x, 3) for x in rb["start_ee"]]} -> {[round(x, 3) for x in rb["goal_ee"]]}'
              ' m).', '']

    # Table I
    L += ['## Table I (shape of the paper\'s) with the simulated columns', '']
    head = ['Method'] + [f'Execution time ({t}) [s]' for t in tasks] + \
        [f'Task success ({t}) [%]' for t in tasks] + \
        [f'trajcost ({t})' for t in tasks] + [f'trajlen ({t}) [m]' for t in tasks] + \
        [f'Penetration ({t}) [%]' for t in tasks] + \
        [f'Volume intrusion ({t}) [cm]' for t in tasks] + \
        [f'Min. distance ({t}) [m]' for t in tasks]
    L += ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for m in methods:
        row = [METHOD_LABELS[m]]
        S = [result.tasks[t].methods[m] for t in tasks]
        row += [_pm(s.exec_time) for s in S]
        row += [_pm(s.success, 2, 100.0) for s in S]
        row += [_pm(s.trajcost, 2) for s in S]
        row += [_pm(s.trajlen) for s in S]
        row += [_pm(s.penetration, 2, 100.0) for s in S]
        row += [_intrusion(s) for s in S]
        row += [_f(s.min_distance) for s in S]
        L.append('| ' + ' | '.join(row) + ' |')
    L += ['', 'Mean ± sample std. Execution time, trajcost (eq. 9, in the task\'s Occ+SDF map, '
          f'{opts.metric_waypoints} waypoints evenly spaced in time), trajlen (eq. 10) and '
          'penetration (share of robot sample points in voxels with H > 0 over those waypoints) '
          f'are over the {opts.trials} planner runs; volume intrusion is the largest depth by '
          'which a robot sample sphere (with its radius) enters the voxels with H >= '
          f'{opts.intrusion_min_count} over the executed motion sampled every '
          f'{1000 * opts.intrusion_time_step:g} ms or finer: the deepest run, then the mean '
          'over runs and the mean share of intruding time samples; task success is over the '
          'held-out human trials (each trial\'s share of unblocked attempts, the std across '
          'trials as the paper\'s is across subjects); min. distance is the smallest '
          'robot-human surface '
          'distance over all attempts (negative: the bodies overlap).', '']
    L += ['## Table I side by side: the paper\'s numbers and ours', '',
          'Ours: the primary robot task, mean ± std per threading task. Paper: Table I (real '
          'subjects) and Sec. III-B (its simulated environment). Orderings below.', '']
    L += _side_by_side_lines(result)

    # per task details
    for t in tasks:
        tr = result.tasks[t]
        mi = tr.map_info
        L += [f'## Task `{t}`', '',
              f'Map: training trials {_ranges(tr.train_trials)} ({mi["frames"]} skeleton frames, '
              f'max H {mi["max_count"]}, {mi["occupied_voxels"]} voxels with H > 0); held out: '
              f'{_ranges(tr.heldout_trials)}. Robot start offsets per held-out trial: '
              + '; '.join(f'{n.split("/")[-1]}: ' + ', '.join(f'{o:.2f}' for o in offs) + ' s'
                          for n, offs in tr.start_offsets.items()) + '.', '']
        head = ['Method', 'trajcost', 'trajlen [m]', 'exec. time [s]', 'penetration [%]',
                'volume intrusion [cm]', 'intruding runs', 'success [%]', 'blocked / attempts',
                'overlaps', 'min. dist. [m]',
                'mean min. dist. [m]',
                'plan time [s]', 'failed plans', 'STOMP fallbacks']
        L += ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
        for m in methods:
            s = tr.methods[m]
            L.append('| ' + ' | '.join([
                METHOD_LABELS[m], _pm(s.trajcost, 2), _pm(s.trajlen), _pm(s.exec_time),
                _pm(s.penetration, 2, 100.0), _intrusion(s),
                f'{s.intrusion_runs} / {s.intrusion.n}', _pm(s.success, 2, 100.0),
                f'{s.blocked} / {s.attempts}', str(s.overlaps), _f(s.min_distance),
                _f(s.min_distance_mean),
                _pm(s.plan_time, 3), str(s.plans_failed), str(s.fallbacks)]) + ' |')
        L.append('')
        if 'rrt' in methods:
            r = tr.methods['rrt']
            L += [f'The RRT baseline is OMPL RRTConnect (seeded per run, 0.25 rad step) with '
                  'the metric-space steps of OMPL\'s PathSimplifier, resampled to the '
                  'planner\'s W waypoints (the paper: 30) and planned without the human map; '
                  f'its path equals the straight line (STOMP\'s first guess) in '
                  f'{r.straight_lines} of {r.plans - r.plans_failed} runs. Every method\'s '
                  'trajectory is timed by the planner\'s time parameterization (default: '
                  'time-optimal, TOPP-RA within the joint limits).', '']
        notes = baseline_notes(tr, opts.replay.clearance) + \
            data_notes(tr, opts.replay.clearance, result.robot)
        if notes:
            L += ['Notes from the data:', ''] + [f'- {n}' for n in notes] + ['']

    # orderings
    checks = check_orderings(result)
    L += ['## The paper\'s orderings', '',
          '| Task | Ordering | Result | Every relation significant (Welch p < 0.05) | '
          'Means (p per relation) |', '|---|---|---|---|---|']
    for c in checks:
        rels = []
        for p in c.pairs:
            nd = 1 if p['metric'] == 'success' else 3
            sc = 100.0 if p['metric'] == 'success' else 1.0
            rels.append(f'{SHORT[p["greater"]]} {p["greater_mean"] * sc:.{nd}f} vs '
                        f'{SHORT[p["smaller"]]} {p["smaller_mean"] * sc:.{nd}f} '
                        f'(p = {_f(p["p_value"], 3)})')
        ps = [p['p_value'] for p in c.pairs]
        sig = 'n/a' if not ps or any(p is None for p in ps) else \
            ('yes' if all(p < 0.05 for p in ps) else 'no')
        L.append(f'| {c.task} | {c.name} | {_yes(c.holds)} | {sig} | {"; ".join(rels)} |')
    L.append('')
    failing = [c for c in checks if c.holds is False]
    if failing:
        L += ['### Where an ordering does not hold, and why (from the data)', '']
        for c in failing:
            L.append(f'- **{c.task}: {c.name}.** ' + ' '.join(c.explanation))
        L.append('')
    else:
        L += ['Every ordering holds on the means for every task (the significance column says '
              'where the difference could still be chance).', '']
    L += sweep_lines(result)
    L += ['No planner parameter differs between the methods: all three use the same '
          f'planner options ({result.planner_options.get("source", "defaults")}); the methods '
          'differ only in the cost map (none, eq. 6, eq. 7).', '']

    L += fidelity_lines(result)
    L += robot_task_lines(result)
    L += ablation_lines(result)
    L += map_timing_lines(result)

    # protocol
    L += ['## Protocol of the simulated task success', '',
          '- Each held-out trial (bag) is decoded and ingested like the map\'s trials (frame '
          'check, camera extrinsic, skeleton checks) and turned into the 24 body-model capsules '
          'per frame, stamped with the header time from the trial start (first message log '
          'time minus the median receive latency); between frames the capsules are '
          'interpolated linearly. The worker is held at their first pose before the tracker '
          'locks on and at their last pose after the recording; a passer-by exists only while '
          'tracked.',
          '- The robot starts its motion at each offset (fractions '
          f'{list(opts.start_fractions)} of the trial duration plus {opts.random_starts} '
          f'seeded uniform draws in {list(opts.random_start_range)}) and is checked every '
          f'{opts.replay.time_step} s from its start at A to its arrival at B.',
          f'- An attempt fails when any robot sample sphere comes within {opts.replay.clearance}'
          ' m of any human capsule (surface to surface): the robot blocks the human.',
          '- The human is replayed open loop (no adaptation to the robot, unlike the paper\'s '
          'subjects); the robot executes its timed trajectory open loop as in the paper.',
          '- The same offsets are used for every method and planner run; planner run k uses the '
          'same seed for every method.', '']

    if result.closed_loop is not None:
        from hacoll_ros.evaluation.closed_loop_report import closed_loop_lines
        L += closed_loop_lines(result.closed_loop)

    # timings
    L += ['## Timings', '']
    for t in tasks:
        tm = result.tasks[t].timings
        n_plans = sum(len(tr.runs) for tr in [result.tasks[t]] + [
            by[t] for by in result.robot_tasks.values() if t in by] + (
            [result.ablation[t]] if t in result.ablation else []))
        L.append(f'- {t}: map {tm["map"]:.1f} s, {n_plans} plans '
                 f'{tm["plan"]:.1f} s, replay {tm["replay"]:.1f} s')
    if 'closed_loop' in result.timings:
        L.append(f'- closed loop: {len(result.closed_loop.runs)} runs '
                 f'{result.timings["closed_loop"]:.1f} s')
    L.append(f'- total {result.timings.get("total", float("nan")):.1f} s on '
             f'{result.environment.get("cpus", "?")} CPU(s)')
    env = result.environment
    if env.get('git_commit'):
        dirty = env.get('uncommitted') or []
        L.append(f'- source: commit `{env["git_commit"][:12]}`'
                 + (f', uncommitted changes in {", ".join(dirty)}' if dirty else
                    ', no uncommitted code or config'))
    L.append('')
    if figures:
        L += ['## Figures', '']
        for f in figures:
            L.append(f'- ![{Path(f).stem}]({Path(f).name})')
        L.append('')
    return '\n'.join(L)


def _ranges(nums: Sequence[int]) -> str:
    nums = sorted(int(n) for n in nums)
    if not nums:
        return 'none'
    parts = []
    start = prev = nums[0]
    for n in nums[1:] + [None]:
        if n is not None and n == prev + 1:
            prev = n
            continue
        parts.append(f'{start}' if start == prev else f'{start}-{prev}')
        if n is not None:
            start = prev = n
    return ', '.join(parts)


def write_markdown(result: EvaluationResult, path: str | Path, figures: Sequence[Path] = (),
                   command: str = '') -> Path:
    """Write ``results.md``; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(markdown(result, figures, command), encoding='utf-8')
    return path
