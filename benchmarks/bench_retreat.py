"""The monitor's opt-in ``retreat`` against its default (a protective stop), in closed loop.

A grid of synthetic reaches (the closed-loop test's person: a right hand reaching in
``reach_time`` s for the point ``target_at`` of the way along the arm's path, starting when the
arm is ``reach_at`` along it, holding 6 s, withdrawing) replayed in simulated time while a UR5e
at 1 rad/s executes the same plan with monitoring on, once with ``retreat: false`` (default,
ISO/TS 15066's protective stop: an arm inside a protective distance stays stopped) and once
with ``retreat: true`` (it may move away). Printed per reach and in total: success (reached,
never within C = 0.15 m), the least separation while the arm moves and over the whole run
(m, the ground truth: robot spheres against the body capsules), completion time, replans and
pauses, and the ratios retreat / default.

Run: ``python benchmarks/bench_retreat.py``.
"""

from __future__ import annotations

import itertools
from pathlib import Path
import sys

import numpy as np

from hacoll_ros.evaluation.closed_loop import ClosedLoopOptions, Scenario, simulate

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))
from evaluation.test_closed_loop import _trial, make_cell, START  # noqa: E402 - the test's cell


def main() -> int:
    """Run the grid; print per reach and the totals."""
    _, planner, task, cost, trajectory = make_cell()
    rows = {False: [], True: []}
    print('reach_time reach_at target_at | retreat: success, moving / least separation m, '
          'completion s, replans, pauses')
    for rt, ra, ta in itertools.product((1.5, 2.0, 3.0), (0.0, 0.1, 0.2, 0.3),
                                        (0.4, 0.5, 0.6)):
        trial, _ = _trial(planner.robot, trajectory, reach_at=ra, target_at=ta,
                          reach_time=rt, hold=6.0, duration=14.0, name='synthetic/reach')
        line = f'{rt:4.1f} {ra:4.1f} {ta:4.1f}'
        for retreat in (False, True):
            run = simulate(Scenario('reach', trial, START), trajectory, task.goal, planner,
                           'occ', cost, True, ClosedLoopOptions(retreat=retreat))
            rows[retreat].append(run)
            line += (f' | {"on " if retreat else "off"} {"ok " if run.success else "no "} '
                     f'{run.min_separation_moving:6.3f} {run.min_separation:6.3f} '
                     f'{run.completion_time:6.2f} s {run.replans} {run.pauses}')
        print(line)
    print()
    for retreat in (False, True):
        runs = rows[retreat]
        moving = np.array([r.min_separation_moving for r in runs])
        print(f'retreat {"on " if retreat else "off"}: success {sum(r.success for r in runs)}/'
              f'{len(runs)}, moving arm within C in {int(np.sum(moving < 0.15))} '
              f'(least {moving.min():.3f} m), least separation of a run < C in '
              f'{sum(r.min_separation < 0.15 for r in runs)}, mean completion '
              f'{np.nanmean([r.completion_time for r in runs]):.2f} s')
    off, on = rows[False], rows[True]
    completion = [np.nanmean([r.completion_time for r in runs]) for runs in (off, on)]
    least = [np.mean([r.min_separation for r in runs]) for runs in (off, on)]
    print(f'ratio retreat/default: mean completion {completion[1] / completion[0]:.2f}, '
          f'mean least separation {least[1] / least[0]:.2f}')
    return 0


if __name__ == '__main__':
    from hacoll_ros.core.blas import single_threaded_blas
    single_threaded_blas()      # one BLAS thread, as the nodes and hacoll (core/blas.py)
    raise SystemExit(main())
