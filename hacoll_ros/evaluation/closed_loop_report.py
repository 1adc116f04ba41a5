"""The closed-loop experiment in results.md, on the console and as a figure."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hacoll_ros.evaluation.closed_loop import ClosedLoopResult, REACH

_SHORT = {'rrt': 'RRT', 'occ': 'Occ', 'occ_sdf': 'Occ+SDF'}
_COLORS = {False: '#c0504d', True: '#4f81bd'}


def _cm(x: float) -> str:
    return '-' if x is None or not math.isfinite(x) else f'{100 * x:.1f}'


def _pct(x: float) -> str:
    return '-' if x is None or not math.isfinite(x) else f'{100 * x:.0f}'


def _s(x: float) -> str:
    return '-' if x is None or not math.isfinite(x) else f'{x:.2f}'


def _table(result: ClosedLoopResult, kind: str | None) -> list[str]:
    L = ['| Method | Monitoring | Runs | Min. separation [cm] | Mean min. sep. [cm] | '
         'Min. sep. while moving [cm] | Replan or stop [%] | Replan [%] | Stop [%] | '
         'Completion [s] | Reached [%] | Success [%] |',
         '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for s in result.summaries(kind):
        if s.runs == 0:
            continue
        L.append(f'| {_SHORT.get(s.method, s.method)} | {"on" if s.monitor else "off"} | '
                 f'{s.runs} | {_cm(s.min_separation)} | {_cm(s.mean_min_separation)} | '
                 f'{_cm(s.min_separation_moving)} | {_pct(s.intervention_share)} | '
                 f'{_pct(s.replan_share)} | {_pct(s.stop_share)} | {_s(s.completion_time)} | '
                 f'{_pct(s.reached_share)} | {_pct(s.success_share)} |')
    return L


def closed_loop_lines(result: ClosedLoopResult) -> list[str]:
    """Return the results.md section of the closed-loop experiment."""
    o = result.options
    rt = o.replan_time
    latency = (f'the measured wall time of each plan (a plan past the node\'s budget '
               f'{1e3 * o.replan_budget:.0f} ms is canceled there)'
               if rt == 'measured' else f'a fixed {1e3 * float(rt):.0f} ms of simulated time '
               'per replan or resume (the planner runs to its end, no wall-clock cancel)')
    L = ['## Closed loop: execution monitoring on and off (beyond the paper)', '',
         f'Human trials replayed as skeleton frames at their recorded times while the arm '
         f'executes each method\'s plan (task `{o.task}`, planned once per method) in the mock '
         f'controller\'s core (joint states at {o.publish_rate:g} Hz), in process and in '
         'simulated time. *Monitoring on*: stomp_planner\'s decision flow '
         '(`hacoll_ros.core.execution_supervisor`): every skeleton frame checks the remaining '
         'motion against the live bodies (protective distance '
         f'{o.separation_distance:g} m + body speed x ({o.prediction_horizon:g} s + the '
         'lead time + the longest brake), the speed of the fastest joint over '
         f'{o.speed_window:g} s): on a predicted intrusion it sends at once a stop '
         f'that joins the motion {o.lead_time:g} s ahead, replans from where it comes to rest '
         'and continues it, holds when no safe plan is found, resumes when the way is clear'
         + (' (retreat on: a stop inside a protective distance may replan moving away)'
            if o.retreat else ' (a stop inside a protective distance holds)') + '. '
         '*Off*: the plan runs open loop. Replan time: '
         f'{latency}. Joint velocity limit of the plans: '
         + ('the planner\'s' if o.max_velocity is None else f'{o.max_velocity:g} rad/s') + '.',
         '',
         'Separation: the robot\'s sample spheres (with radii) against the trial\'s body-model '
         'capsules interpolated to every joint-state instant (the ground truth, not what the '
         'monitor saw), surface to surface. *While moving*: only the instants a joint moves '
         '(speed and separation monitoring stops the arm; it cannot keep a person away from a '
         'held arm). Completion: from the start of the motion until the arm is within '
         f'{o.goal_tolerance:g} rad of the goal at the end of a motion (mean over the reached '
         f'runs; not reached within {o.execution_timeout:g} s after the planned end of the last '
         'trajectory = failure). Success: reached and the separation never below '
         f'{o.separation_distance:g} m.', '']
    kinds = sorted({r.scenario for r in result.runs})
    for kind in kinds:
        title = {'heldout': f'Held-out `{o.task}` trials (robot start at '
                            f'{list(o.start_fractions)} of the trial)',
                 REACH: 'Reach scenario `bags/reach` (the arm meets the hand at the reach '
                        'target when it arrives there)'}.get(kind, kind)
        L += [f'### {title}', ''] + _table(result, kind) + ['']
    L += ['### All closed-loop runs', ''] + _table(result, None) + ['']
    L += ['Runs (min. separation cm; events: time s after the start):', '']
    for r in result.runs:
        ev = '; '.join(f'{e["state"]} {e["time_s"]:.2f}' for e in r.events) or 'none'
        L.append(f'- {_SHORT.get(r.method, r.method)} {r.trial} monitoring '
                 f'{"on" if r.monitor else "off"}: start {r.start_offset:.2f} s, '
                 f'min. {_cm(r.min_separation)} at {_s(r.time_of_min)} s, '
                 + (f'reached after {r.completion_time:.2f} s' if r.reached else
                    f'not reached ({r.outcome})') + f'; events: {ev}')
    plans = [x for r in result.runs for x in r.plan_times_ms]
    if plans:
        L += ['', f'Replans and resumes: {len(plans)} plans, wall time median '
                  f'{np.median(plans):.0f} ms, p95 {np.percentile(plans, 95):.0f} ms, max '
                  f'{max(plans):.0f} ms on this machine.']
    L += ['', f'The closed loop took {result.seconds:.1f} s ({len(result.runs)} runs).', '']
    return L


def closed_loop_summary_lines(result: ClosedLoopResult) -> list[str]:
    """Return the console lines of the closed loop: per method, monitoring off vs on."""
    out = []
    for m in result.methods:
        by = {s.monitor: s for s in result.summaries() if s.method == m}
        off, on = by.get(False), by.get(True)
        if off is None or on is None or on.runs == 0:
            continue
        out.append(f'closed loop {_SHORT.get(m, m)}: min separation off {_cm(off.min_separation)}'
                   f' / on {_cm(on.min_separation)} cm, replan or stop on '
                   f'{_pct(on.intervention_share)} %, completion off {_s(off.completion_time)} / '
                   f'on {_s(on.completion_time)} s, success off {_pct(off.success_share)} / on '
                   f'{_pct(on.success_share)} %')
    out.append(f'closed loop: {len(result.runs)} runs, {result.seconds:.1f} s')
    return out


def separation_plot(result: ClosedLoopResult, out_path: str | Path,
                    kind: str = REACH) -> Path:
    """
    Plot the separation over time, monitoring off and on, one panel per method.

    Runs of scenario ``kind`` (default the reach scenario; every run when it has none): one
    line per run, the separation distance dashed, replan / pause / resume events marked.
    """
    from hacoll_ros.evaluation.figures import _plt
    plt = _plt()
    runs = [r for r in result.runs if r.scenario == kind] or list(result.runs)
    methods = [m for m in result.methods if any(r.method == m for r in runs)]
    fig, axes = plt.subplots(1, len(methods), figsize=(5 * len(methods), 3.8), squeeze=False,
                             sharey=True)
    sep = result.options.separation_distance
    marks = {'replanned': 'o', 'paused': 'v', 'resumed': '^'}
    for ax, m in zip(axes[0], methods):
        seen = set()
        for r in (x for x in runs if x.method == m):
            label = None if r.monitor in seen else f'monitoring {"on" if r.monitor else "off"}'
            seen.add(r.monitor)
            ax.plot(r.times, 100 * np.minimum(r.separation, 1.0), color=_COLORS[r.monitor],
                    lw=1.2, alpha=0.8, label=label)
            for e in r.events:
                k = int(np.clip(np.searchsorted(r.times, e['time_s']), 0, len(r.times) - 1))
                ax.plot(r.times[k], 100 * min(r.separation[k], 1.0), marks.get(e['state'], 'x'),
                        color=_COLORS[r.monitor], ms=5)
        ax.axhline(100 * sep, color='0.3', ls='--', lw=1, label=f'separation {100 * sep:g} cm')
        ax.axhline(0, color='k', lw=0.6)
        ax.set_title(_SHORT.get(m, m), fontsize=10)
        ax.set_xlabel('time since the start of the motion [s]')
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel('robot-human separation [cm] (capped at 100)')
    axes[0][0].legend(fontsize=8, loc='upper right')
    fig.suptitle(f'Closed loop, {kind} trials: separation over time (markers: o replanned, '
                 'v paused, ^ resumed)', fontsize=9)
    fig.tight_layout()
    path = Path(out_path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
