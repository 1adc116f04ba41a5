"""The closed-loop experiment in results.md, in CSV, on the console and as figures."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
import re

import numpy as np

from hacoll_ros.evaluation.closed_loop import ClosedLoopResult, MODES, REACH
from hacoll_ros.evaluation.plotting import pyplot

_SHORT = {'rrt': 'RRT', 'occ': 'Occ', 'occ_sdf': 'Occ+SDF'}
#: Table names of the modes.
MODE_LABELS = {'none': 'none', 'stop': 'stop-only', 'ssm': 'SSM', 'ssm_map': 'SSM + map timing'}
_COLORS = {'none': '#c0504d', 'stop': '#9bbb59', 'ssm': '#4f81bd', 'ssm_map': '#8064a2'}
#: Title of the results.md section (:func:`replace_section` finds it by this prefix).
SECTION = '## Closed loop: '
#: File names written by :func:`write_closed_loop_files`.
RUNS_CSV, SUMMARY_CSV = 'closed_loop_runs.csv', 'closed_loop_summary.csv'
MODES_FIGURE, SEPARATION_FIGURE = 'fig_closed_loop_modes.png', 'fig_closed_loop_separation.png'
#: Run columns of the CSV (keys of ``ClosedLoopRun.to_dict``).
RUN_COLUMNS = ('method', 'mode', 'task', 'scenario', 'trial', 'start_offset_s', 'reached',
               'success', 'completion_time_s', 'duration_s', 'stretch', 'min_separation_m',
               'min_separation_moving_m', 'moving_within_c', 'failure', 'halts', 'replans',
               'pauses', 'resumes', 'reduced_speed_s', 'least_fraction', 'sp_violations',
               'slowdowns', 'speedups', 'appeared_within_sp', 'outcome', 'wall_s')


def _cm(x: float) -> str:
    return '-' if x is None or not math.isfinite(x) else f'{100 * x:.1f}'


def _pct(x: float) -> str:
    return '-' if x is None or not math.isfinite(x) else f'{100 * x:.0f}'


def _s(x: float) -> str:
    return '-' if x is None or not math.isfinite(x) else f'{x:.2f}'


def _n(x: float) -> str:
    return '-' if x is None or not math.isfinite(x) else f'{x:.0f}'


def _label(method: str) -> str:
    return _SHORT.get(method, method)


def _table(result: ClosedLoopResult, kind: str | None) -> list[str]:
    L = ['| Method | Mode | Runs | Undisturbed [s] | Completion [s] mean / median | '
         'Completion / undisturbed mean / median | Delay [s] | Reached [%] | '
         'Least sep. moving [cm] | Mean least sep. moving [cm] | Reduced speed [s] | '
         'Protective stops (runs) | '
         'S_p violations (runs) | appeared_within_sp | separation_violated | '
         'Moving within C | Success [%] |',
         '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for s in result.summaries(kind):
        if s.runs == 0:
            continue
        stops = '-' if not math.isfinite(s.halts) else \
            f'{s.halts:.0f} ({_n(s.halt_share * s.runs)})'
        spv = '-' if not math.isfinite(s.sp_violations) else \
            f'{s.sp_violations:.0f} ({_n(s.sp_violation_runs)})'
        sup = s.mode != 'none'
        L.append(f'| {_label(s.method)} | {MODE_LABELS.get(s.mode, s.mode)} | {s.runs} | '
                 f'{_s(s.duration)} | {_s(s.completion_time)} / {_s(s.completion_median)} | '
                 f'{_s(s.stretch)} / {_s(s.stretch_median)} | {_s(s.delay)} | '
                 f'{_pct(s.reached_share)} | '
                 f'{_cm(s.min_separation_moving)} | {_cm(s.mean_min_separation_moving)} | '
                 f'{_s(s.reduced_speed_s)} | {stops} | {spv} | '
                 f'{s.appeared_within_sp if sup else "-"} | '
                 f'{s.separation_violated if sup else "-"} | {s.moving_within_c} | '
                 f'{_pct(s.success_share)} |')
    return L


def _paired_table(result: ClosedLoopResult) -> list[str]:
    L = ['| Method | Mode vs base | Scenarios | Both reached | Completion diff. median / '
         'mean [s] | Completion ratio median | Faster / slower / tied | Reached only by '
         'mode / base | Undisturbed diff. mean [s] | Protective stops mode / base |',
         '|---|---|---|---|---|---|---|---|---|---|']
    for p in result.comparisons():
        L.append(f'| {_label(p["method"])} | {MODE_LABELS[p["mode"]]} vs '
                 f'{MODE_LABELS[p["base"]]} | {p["scenarios"]} | {p["both_reached"]} | '
                 f'{_s(p["completion_diff_median_s"])} / {_s(p["completion_diff_mean_s"])} | '
                 f'{_s(p["completion_ratio_median"])} | {p["faster"]} / {p["slower"]} / '
                 f'{p["tied"]} | {p["only_mode_reached"]} / {p["only_base_reached"]} | '
                 f'{_s(p["duration_diff_mean_s"])} | {p["halts_mode"]} / {p["halts_base"]} |')
    return L


def map_answer_lines(result: ClosedLoopResult) -> list[str]:
    """
    Return the data's answer to "does the map make monitored collaboration faster".

    Per method, mode ``ssm_map`` against ``ssm`` (and ``stop``) on the same scenarios; empty
    when those modes did not both run.
    """
    if not {'ssm', 'ssm_map'} <= set(result.modes):
        return []
    by = {(p['method'], p['mode'], p['base']): p for p in result.comparisons()}
    summ = {(s.method, s.mode): s for s in result.summaries()}
    L = ['### Does knowing where the person works make monitored collaboration faster?', '',
         'Mode *SSM + map timing* against *SSM* (monitoring alone, the same speed-scaled '
         'monitor) on the same scenarios, per method (completion: mean over the reached runs; '
         'differences paired per scenario):', '']
    for m in result.methods:
        p = by.get((m, 'ssm_map', 'ssm'))
        a, b = summ.get((m, 'ssm_map')), summ.get((m, 'ssm'))
        if p is None or a is None or b is None or not a.runs:
            continue
        line = (f'- {_label(m)}: undisturbed {_s(b.duration)} -> {_s(a.duration)} s; '
                f'completion {_s(b.completion_time)} -> {_s(a.completion_time)} s (median '
                f'{_s(b.completion_median)} -> {_s(a.completion_median)} s), time lost to '
                f'the person (completion - undisturbed) {_s(b.delay)} -> {_s(a.delay)} s, '
                f'paired difference '
                f'median {_s(p["completion_diff_median_s"])} s, faster in {p["faster"]}, slower '
                f'in {p["slower"]}, tied in {p["tied"]} of {p["both_reached"]}; reached '
                f'{_pct(b.reached_share)} -> {_pct(a.reached_share)} %; protective stops '
                f'{p["halts_base"]} -> {p["halts_mode"]}; least separation while moving '
                f'{_cm(b.min_separation_moving)} -> {_cm(a.min_separation_moving)} cm')
        s = by.get((m, 'ssm_map', 'stop'))
        if s is not None:
            line += (f'; against stop-only: median difference '
                     f'{_s(s["completion_diff_median_s"])} s ({s["faster"]} faster, '
                     f'{s["slower"]} slower)')
        L.append(line + '.')
    return L + ['']


def closed_loop_lines(result: ClosedLoopResult) -> list[str]:
    """Return the results.md section of the closed-loop experiment."""
    o = result.options
    rt = o.replan_time
    latency = (f'the measured wall time of each plan (a plan past the node\'s budget '
               f'{1e3 * o.replan_budget:.0f} ms is canceled there)'
               if rt == 'measured' else f'a fixed {1e3 * float(rt):.0f} ms of simulated time '
               'per replan or resume (the planner runs to its end, no wall-clock cancel)')
    tasks = ', '.join(f'`{t}`' for t in o.tasks)
    n_scen = len(result.scenarios) // max(1, len(result.methods))
    per_task = []
    for t in o.tasks:
        held = {(r.trial, round(r.start_offset, 6)) for r in result.runs
                if r.task == t and r.scenario == 'heldout'}
        trials = {tr for tr, _ in held}
        if trials:
            per_task.append(f'`{t}` {len(trials)} trials x {len(held) // len(trials)} starts')
    L = [f'{SECTION}monitoring modes none, stop-only, SSM, SSM + map timing (beyond the '
         'paper)', '',
         f'Human trials replayed as skeleton frames at their recorded times while the arm '
         f'executes each method\'s A -> B plan for the task (tasks {tasks}, planned once per '
         f'method and task on the task\'s map) in the mock controller\'s core (joint states at '
         f'{o.publish_rate:g} Hz), in process and in simulated time: {n_scen} scenarios per '
         f'method (the last {o.heldout_trials} held-out trials of each task at robot start '
         f'offsets {list(o.start_fractions)} of the trial, and {o.reach_trials} trials of '
         '`bags/reach` per task, where the arm would meet the hand at the reach target), each '
         f'in every mode: {len(result.runs)} runs'
         + (f' (held-out scenarios: {", ".join(per_task)})' if per_task else '')
         + '. Every mode executes the same path; only its timing and its monitor differ.', '',
         '- *none*: the plan runs open loop (the paper);',
         '- *stop-only*: stomp_planner\'s decision flow (`core/execution_supervisor`): every '
         'skeleton frame checks the remaining motion against the live bodies (protective '
         f'distance {o.separation_distance:g} m + body speed x ({o.prediction_horizon:g} s + '
         f'the lead time + the longest brake), the speed over {o.speed_window:g} s); on a '
         f'predicted intrusion a stop that joins the motion {o.lead_time:g} s ahead, a replan '
         'from its rest, a hold when no safe plan, resume when clear'
         + (' (retreat on)' if o.retreat else '') + ';',
         '- *SSM*: the same supervisor with speed and separation monitoring (`core/ssm`, '
         f'T_r {o.ssm_reaction_time:g} s): the arm is slowed along its path to keep S_p and '
         'halted only when no speed keeps it; the path is timed with '
         f'{o.ssm_headroom:g} of the acceleration limit;',
         '- *SSM + map timing*: SSM, with the path and every replan timed by the human-aware '
         'timing from the occupancy map (`core/map_timing`: the speed at which the arm could '
         'still stop before a person leaving the usual region reaches it).', '',
         f'Replan time: {latency}. Joint velocity limit of the plans: '
         + ('the planner\'s' if o.max_velocity is None else f'{o.max_velocity:g} rad/s') + '. '
         'The plans do not see the live person at planning time (they are made once, on the '
         'map); the replans do.', '',
         '*Undisturbed*: the executed trajectory\'s own duration in that mode (what the arm '
         'takes with nobody there). *Delay*: completion - undisturbed, mean over the reached '
         'runs (the time lost to the person). *Completion*: from the start of the motion '
         f'until the arm is within {o.goal_tolerance:g} rad of the goal at the end of a motion '
         f'(not reached within {o.execution_timeout:g} s after the planned end of the last '
         'trajectory = failure). *Least sep. moving*: the ground-truth separation (robot '
         'sample spheres with radii against the trial\'s body-model capsules at every '
         'joint-state instant, surface to surface) over the instants a joint moves. *Reduced '
         'speed*: the time the supervisor ran the motion below 0.99 of its planned rate (mean '
         'per run). *Protective stops*: stops to rest the supervisor sent (total, and the runs '
         'with one). *S_p violations*: checks where the running speed was above what S_p '
         'allows (SSM modes; each one halts the arm). *appeared_within_sp* / '
         '*separation_violated*: the supervisor\'s verdict on an arrival whose moving arm came '
         f'within {o.separation_distance:g} m of a body (a body first seen already within S_p, '
         'which no monitor could keep, or not). *Moving within C*: runs where the ground truth '
         f'was below {o.separation_distance:g} m while the arm moved (any mode). *Success*: '
         f'reached and the separation never below {o.separation_distance:g} m, held or '
         'moving.', '']
    L += ['### All closed-loop runs', ''] + _table(result, None) + ['']
    kinds = sorted({r.scenario for r in result.runs})
    for kind in kinds:
        title = {'heldout': f'Held-out trials of {tasks} (robot start at '
                            f'{list(o.start_fractions)} of the trial)',
                 REACH: 'Reach scenario `bags/reach` (the arm meets the hand at the reach '
                        'target when it arrives there)'}.get(kind, kind)
        L += [f'### {title}', ''] + _table(result, kind) + ['']
    if result.comparisons():
        L += ['### Paired by scenario', '',
              'Each scenario ran in every mode: the difference of the completion times (mode '
              '- base, s) over the scenarios both reached; faster / slower by more than '
              '0.05 s.', ''] + _paired_table(result) + ['']
    L += map_answer_lines(result)
    L += [f'![closed loop modes]({MODES_FIGURE})', '',
          f'Every run (events, outcome, counters): `{RUNS_CSV}`; these tables: '
          f'`{SUMMARY_CSV}`; `results.json` `closed_loop`.', '']
    plans = [x for r in result.runs for x in r.plan_times_ms]
    if plans:
        L += [f'Replans and resumes: {len(plans)} plans, wall time median '
              f'{np.median(plans):.0f} ms, p95 {np.percentile(plans, 95):.0f} ms, max '
              f'{max(plans):.0f} ms on this machine.', '']
    walls = [r.wall_s for r in result.runs if math.isfinite(r.wall_s)]
    L += [f'The closed loop took {result.seconds:.1f} s ({len(result.runs)} runs'
          + (f', per run median {np.median(walls):.2f} s, max {max(walls):.1f} s'
             if walls else '') + ').', '']
    return L


def closed_loop_summary_lines(result: ClosedLoopResult) -> list[str]:
    """Return the console lines of the closed loop: per method, every mode."""
    out = []
    for m in result.methods:
        parts = []
        for s in result.summaries():
            if s.method != m or s.runs == 0:
                continue
            parts.append(f'{s.mode} {_s(s.completion_time)} s / {_s(s.duration)} s, reached '
                         f'{_pct(s.reached_share)} %, stops {_n(s.halts)}, success '
                         f'{_pct(s.success_share)} %')
        if parts:
            out.append(f'closed loop {_label(m)}: ' + '; '.join(parts))
    out.append(f'closed loop: {len(result.runs)} runs, {result.seconds:.1f} s')
    return out


def _cell(v):
    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True)
    return '' if v is None else v


def write_closed_loop_files(result: ClosedLoopResult, out_dir: str | Path) -> list[Path]:
    """Write the runs and the summaries as CSV into ``out_dir``; return the paths."""
    out = Path(out_dir)
    runs = out / RUNS_CSV
    with runs.open('w', newline='', encoding='utf-8') as f:
        w = csv.writer(f)
        w.writerow(RUN_COLUMNS)
        for r in result.runs:
            d = r.to_dict()
            w.writerow([_cell(d.get(k)) for k in RUN_COLUMNS])
    summary = out / SUMMARY_CSV
    rows = [('all', s.to_dict()) for s in result.summaries()]
    rows += [(k, s.to_dict()) for k in sorted({r.scenario for r in result.runs})
             for s in result.summaries(k)]
    keys = list(rows[0][1]) if rows else []
    with summary.open('w', newline='', encoding='utf-8') as f:
        w = csv.writer(f)
        w.writerow(['scenarios'] + keys)
        for kind, d in rows:
            w.writerow([kind] + [_cell(d.get(k)) for k in keys])
    return [runs, summary]


def replace_section(markdown: str, lines: list[str]) -> str:
    """
    Return ``markdown`` with its closed-loop section replaced by ``lines``.

    The section runs from its ``## Closed loop: `` heading to the next ``## `` heading; it is
    inserted before ``## Timings`` (or appended) when there is none. The Timings line of the
    closed loop, if any, gets the new count and time.
    """
    text = '\n'.join(lines).rstrip('\n') + '\n\n'
    m = re.search(r'^## Closed loop: .*?(?=^## |\Z)', markdown, flags=re.M | re.S)
    if m:
        return markdown[:m.start()] + text + markdown[m.end():]
    t = re.search(r'^## Timings', markdown, flags=re.M)
    if t:
        return markdown[:t.start()] + text + markdown[t.start():]
    return markdown.rstrip('\n') + '\n\n' + text


def update_results(result: ClosedLoopResult, out_dir: str | Path,
                   figures: bool = True) -> list[Path]:
    """
    Write the closed loop alone into ``out_dir``, keeping the rest of an existing report.

    results.md: its closed-loop section replaced (the Timings line of the closed loop too);
    results.json: its ``closed_loop`` entry; the CSVs and (``figures``) the figures. Files
    that do not exist yet are made with the closed loop only. Returns the paths written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = out / 'results.md'
    text = md.read_text(encoding='utf-8') if md.exists() else \
        '# Evaluation: the closed loop\n\n'
    text = replace_section(text, closed_loop_lines(result))
    text = re.sub(r'^- closed loop: \d+ runs [\d.]+ s$',
                  f'- closed loop: {len(result.runs)} runs {result.seconds:.1f} s',
                  text, flags=re.M)
    md.write_text(text, encoding='utf-8')
    js = out / 'results.json'
    data = json.loads(js.read_text(encoding='utf-8')) if js.exists() else {}
    data['closed_loop'] = result.to_dict()
    js.write_text(json.dumps(data, separators=(',', ':'), allow_nan=False) + '\n',
                  encoding='utf-8')
    paths = [md, js] + write_closed_loop_files(result, out)
    if figures:
        paths += [modes_plot(result, out / MODES_FIGURE),
                  separation_plot(result, out / SEPARATION_FIGURE)]
    return paths


def modes_plot(result: ClosedLoopResult, out_path: str | Path) -> Path:
    """
    Plot completion against the undisturbed duration per mode, one panel per method.

    Per mode: every reached run's completion time (dots), the mean undisturbed duration (bar
    outline) and the mean completion (bar); not reached runs as crosses at the top.
    """
    plt = pyplot()
    methods = list(result.methods)
    modes = list(result.modes)
    fig, axes = plt.subplots(1, len(methods), figsize=(4.2 * len(methods), 3.8),
                             squeeze=False, sharey=True)
    summ = {(s.method, s.mode): s for s in result.summaries()}
    top = max([r.completion_time for r in result.runs if r.reached] + [1.0]) * 1.05
    rng = np.random.default_rng(0)
    for ax, m in zip(axes[0], methods):
        for i, mode in enumerate(modes):
            s = summ.get((m, mode))
            if s is None or not s.runs:
                continue
            c = _COLORS.get(mode, '0.5')
            ax.bar(i, s.completion_time if math.isfinite(s.completion_time) else 0.0, 0.6,
                   color=c, alpha=0.35)
            ax.bar(i, s.duration, 0.6, fill=False, edgecolor='k', lw=1.0, ls='--')
            rs = [r for r in result.runs if r.method == m and r.mode == mode]
            done = [r.completion_time for r in rs if r.reached]
            ax.plot(i + rng.uniform(-0.2, 0.2, len(done)), done, '.', color=c, ms=4)
            fail = sum(not r.reached for r in rs)
            if fail:
                ax.plot(i, top, 'x', color='k', ms=6)
                ax.annotate(str(fail), (i, top), textcoords='offset points', xytext=(5, -3),
                            fontsize=7)
        ax.set_xticks(range(len(modes)))
        ax.set_xticklabels([MODE_LABELS.get(x, x).replace(' + ', '\n+ ') for x in modes],
                           fontsize=8)
        ax.set_title(_label(m), fontsize=10)
        ax.grid(alpha=0.3, axis='y')
    axes[0][0].set_ylabel('completion time [s] (dashed: undisturbed duration)')
    fig.suptitle(f'Closed loop, {len(result.runs)} runs: completion per mode (dots: runs, '
                 'bar: mean, x: not reached)', fontsize=9)
    fig.tight_layout()
    path = Path(out_path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def separation_plot(result: ClosedLoopResult, out_path: str | Path,
                    kind: str = REACH) -> Path:
    """
    Plot the separation over time in every mode, one panel per method.

    Runs of scenario ``kind`` (default the reach scenario; every run when it has none): one
    line per run, the separation distance dashed, replan / pause / resume events marked.
    """
    plt = pyplot()
    runs = [r for r in result.runs if r.scenario == kind] or list(result.runs)
    methods = [m for m in result.methods if any(r.method == m for r in runs)]
    fig, axes = plt.subplots(1, len(methods), figsize=(5 * len(methods), 3.8), squeeze=False,
                             sharey=True)
    sep = result.options.separation_distance
    marks = {'replanned': 'o', 'paused': 'v', 'resumed': '^'}
    for ax, m in zip(axes[0], methods):
        seen = set()
        for r in (x for x in runs if x.method == m):
            c = _COLORS.get(r.mode, '0.5')
            label = None if r.mode in seen else MODE_LABELS.get(r.mode, r.mode)
            seen.add(r.mode)
            ax.plot(r.times, 100 * np.minimum(r.separation, 1.0), color=c, lw=1.0, alpha=0.7,
                    label=label)
            for e in r.events:
                k = int(np.clip(np.searchsorted(r.times, e['time_s']), 0, len(r.times) - 1))
                ax.plot(r.times[k], 100 * min(r.separation[k], 1.0), marks.get(e['state'], 'x'),
                        color=c, ms=4)
        ax.axhline(100 * sep, color='0.3', ls='--', lw=1, label=f'separation {100 * sep:g} cm')
        ax.axhline(0, color='k', lw=0.6)
        ax.set_title(_label(m), fontsize=10)
        ax.set_xlabel('time since the start of the motion [s]')
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel('robot-human separation [cm] (capped at 100)')
    axes[0][0].legend(fontsize=7, loc='upper right')
    fig.suptitle(f'Closed loop, {kind} trials: separation over time per mode (markers: o '
                 'replanned, v paused, ^ resumed)', fontsize=9)
    fig.tight_layout()
    path = Path(out_path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


__all__ = ['MODES', 'MODE_LABELS', 'closed_loop_lines', 'closed_loop_summary_lines',
           'map_answer_lines', 'modes_plot', 'replace_section', 'separation_plot',
           'update_results', 'write_closed_loop_files']
