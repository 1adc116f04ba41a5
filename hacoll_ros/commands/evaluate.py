"""``hacoll evaluate``: the paper's experiment end to end (results.json, results.md, figures)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
import shlex
import sys

from hacoll_ros.commands.flags import add_deprecated_config, add_scene_argument
from hacoll_ros.core.errors import ConfigError

HELP = ('reproduce the paper\'s experiment: maps from training trials, RRT / STOMP Occ / '
        'STOMP Occ+SDF plans, metrics, held-out human replay, clearance sweep, further robot '
        'tasks, eq. (3) unit ablation, closed loop in four monitoring modes; writes '
        'results.json, results.md, CSV and PNG figures')

_LOG = logging.getLogger(__name__)


def _tasks(text: str) -> tuple[str, ...]:
    names = tuple(t.strip() for t in text.split(',') if t.strip())
    if not names:
        raise argparse.ArgumentTypeError('give at least one task, e.g. short,long')
    return names


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not an integer: {text!r}') from None
    if v < 1:
        raise argparse.ArgumentTypeError(f'must be >= 1, got {v}')
    return v


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not an integer: {text!r}') from None
    if v < 0:
        raise argparse.ArgumentTypeError(f'must be >= 0, got {v}')
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the arguments of ``hacoll evaluate``."""
    parser.add_argument('-o', '--output', required=True, metavar='DIR',
                        help='directory for results.json, results.md and the figures')
    parser.add_argument('--tasks', type=_tasks, default=None, metavar='T1,T2',
                        help='threading tasks (default from the config: short,long)')
    parser.add_argument('--trials', type=_positive, default=None, metavar='N',
                        help='planner runs per method (default from the config: 15)')
    parser.add_argument('--holdout', type=_positive, default=None, metavar='N',
                        help='human trials per task held out of the map and replayed '
                             '(default from the config: 5)')
    parser.add_argument('--seed', type=_seed, default=None, metavar='N',
                        help='base seed (default from the config)')
    parser.add_argument('--eval-config', default=None, metavar='YAML',
                        help='evaluation config; default config/evaluation.yaml')
    add_deprecated_config(parser, '--eval-config', 'eval_config')
    add_scene_argument(parser, 'scene file; default the evaluation config\'s '
                               '(config/scene.yaml)')
    loop = parser.add_mutually_exclusive_group()
    loop.add_argument('--closed-loop', dest='closed_loop', action='store_const', const=True,
                      default=None, help='also run the closed-loop experiment: held-out and '
                      'reach trials replayed while the arm executes in the mock controller, '
                      'in the monitoring modes of closed_loop.modes (default: '
                      'closed_loop.enabled of the config)')
    loop.add_argument('--no-closed-loop', dest='closed_loop', action='store_const',
                      const=False, help='skip the closed-loop experiment')
    parser.add_argument('--sweep', action='append', default=None, metavar='KEY=V1,V2,...',
                        help='instead of the experiment, sweep cost settings and write the '
                             'trade-off table and figure (cost_sweep.md / .json, '
                             'fig_cost_sweep.png): KEY one of sdf_units (m | voxels | a '
                             'length in m), map_weight, control_weight, outside (edge | min); '
                             'repeat the flag to sweep the product')
    loop.add_argument('--closed-loop-only', dest='closed_loop', action='store_const',
                      const='only', help='run only the closed-loop experiment (its maps, no '
                      'planner runs or open-loop replay) and replace its section of an '
                      'existing results.md and its entry of results.json in --output')
    parser.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')


def run(args: argparse.Namespace) -> int:
    """Run ``hacoll evaluate``."""
    from hacoll_ros.evaluation.experiment import EvaluationOptions, run_evaluation
    from hacoll_ros.evaluation.report import (check_orderings, summary_lines, write_json,
                                              write_markdown)

    opts = EvaluationOptions.load(args.eval_config)
    changes = {k: v for k, v in (('tasks', args.tasks), ('trials', args.trials),
                                 ('holdout', args.holdout), ('seed', args.seed),
                                 ('scene', args.scene)) if v is not None}
    if args.closed_loop is not None:
        import dataclasses
        changes['closed_loop'] = dataclasses.replace(opts.closed_loop,
                                                     enabled=bool(args.closed_loop))
    opts = opts.replace(**changes) if changes else opts
    missing = [t for t in opts.closed_loop.tasks if t not in opts.tasks]
    if args.closed_loop and missing:
        flag = '--closed-loop-only' if args.closed_loop == 'only' else '--closed-loop'
        raise ConfigError(f'{flag}: its task(s) {", ".join(map(repr, missing))} (closed_loop '
                          f'tasks of the evaluation config) are not among --tasks '
                          f'{",".join(opts.tasks)}')
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise ConfigError(f'--output {out} exists and is not a directory')
    command = 'hacoll evaluate ' + ' '.join(shlex.quote(a) for a in sys.argv[2:]) \
        if len(sys.argv) > 1 and sys.argv[1] == 'evaluate' else ''
    if args.sweep:
        from hacoll_ros.evaluation.cost_sweep import parse_sweep, run_sweep, write_sweep
        sweep = parse_sweep(args.sweep)
        out.mkdir(parents=True, exist_ok=True)
        res = run_sweep(opts, sweep, None if args.no_progress else
                        (lambda text: print(f'sweep: {text}', file=sys.stderr)))
        paths = write_sweep(res, out, figure=not args.no_figures, command=command)
        print(f'wrote {", ".join(str(p) for p in paths)} ({res.seconds:.1f} s)')
        return 0
    out.mkdir(parents=True, exist_ok=True)

    bar = None

    def progress(ev) -> None:
        nonlocal bar
        if args.no_progress:
            return
        if bar is None:
            from tqdm import tqdm
            bar = tqdm(total=ev.total, unit='step', file=sys.stderr, desc='evaluate',
                       dynamic_ncols=True)
        bar.total = ev.total
        bar.n = ev.done
        bar.set_postfix_str(f'{ev.task} {ev.stage} {ev.detail}'.strip(), refresh=False)
        bar.refresh()

    if args.closed_loop == 'only':
        from hacoll_ros.evaluation.closed_loop_report import (closed_loop_summary_lines,
                                                              update_results)
        from hacoll_ros.evaluation.experiment import run_closed_loop_only
        try:
            closed = run_closed_loop_only(opts, progress)
        finally:
            if bar is not None:
                bar.close()
        paths = update_results(closed, out, figures=not args.no_figures)
        for line in closed_loop_summary_lines(closed):
            print(line)
        print(f'wrote {", ".join(str(p) for p in paths)} ({closed.seconds:.1f} s)')
        return 0
    try:
        result = run_evaluation(opts, progress)
    finally:
        if bar is not None:
            bar.close()
    figures = []
    if not args.no_figures:
        from hacoll_ros.evaluation.figures import write_figures
        figures = write_figures(result, out)
    jpath = write_json(result, out / 'results.json', figures)
    if result.closed_loop is not None:
        from hacoll_ros.evaluation.closed_loop_report import write_closed_loop_files
        write_closed_loop_files(result.closed_loop, out)
    mpath = write_markdown(result, out / 'results.md', figures, command)
    for c in check_orderings(result):
        state = {True: 'holds', False: 'does NOT hold', None: 'not tested'}[c.holds]
        print(f'{c.task}: {c.name}: {state}')
    for line in summary_lines(result):
        print(line)
    print(f'wrote {mpath}, {jpath} and {len(figures)} figures '
          f'({result.timings["total"]:.1f} s)')
    return 0
