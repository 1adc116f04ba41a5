"""`hacoll evaluate` as a process: outputs, progress bar, errors (commands/evaluate.py)."""

import json
from pathlib import Path
import shutil
import subprocess
import sys

import pytest

from hacoll_ros.sim.human_demos import trial_bags
from support.cli import hacoll_here


def _hacoll(*args, timeout=180):
    return subprocess.run([sys.executable, '-m', 'hacoll_ros.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope='module')
def small_config(tmp_path_factory):
    """An evaluation config over 4 bundled short trials (symlinked) with 2 start offsets.

    With the further robot task a_to_c, the eq. (3) unit ablation and a 3-clearance sweep.
    """
    root = tmp_path_factory.mktemp('eval')
    bags = root / 'bags' / 'short'
    bags.mkdir(parents=True)
    for src in trial_bags('short', trials=range(4)):
        (bags / src.name).symlink_to(src, target_is_directory=True)
    cfg = root / 'evaluation.yaml'
    cfg.write_text('evaluation:\n'
                   '  tasks: [long]\n'            # overridden by --tasks below
                   '  trials: 9\n'                # overridden by --trials below
                   '  start_fractions: [0.25]\n'
                   '  random_starts: 1\n'
                   f'  bags_root: {root / "bags"}\n'
                   '  replay: {clearance: 0.04}\n'
                   '  clearance_sweep: [0.0, 0.1]\n'
                   '  extra_robot_tasks: [a_to_c]\n'
                   '  units_ablation: true\n')
    return cfg


@pytest.fixture(scope='module')
def run_dir(small_config, tmp_path_factory):
    out = tmp_path_factory.mktemp('out') / 'results'
    proc = _hacoll('evaluate', '--config', small_config, '--tasks', 'short', '--trials', 2,
                   '--holdout', 1, '--seed', 7, '-o', out)
    return proc, out


def test_evaluate_writes_results_and_figures(run_dir):
    proc, out = run_dir
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / 'results.json').read_text())
    opts = data['options']
    assert (opts['tasks'], opts['trials'], opts['holdout'], opts['seed']) == (['short'], 2, 1, 7)
    assert opts['replay']['clearance'] == 0.04
    assert opts['clearance_sweep'] == [0.0, 0.04, 0.1]
    task = data['tasks']['short']
    assert task['heldout_trials'] == [3] and task['train_trials'] == [0, 1, 2]
    assert len(task['runs']) == 6
    assert all(r['intrusion'] >= 0.0 for r in task['runs'])
    assert len(task['attempts']) == 6 * 2
    assert len(data['orderings']) == 4
    md = (out / 'results.md').read_text()
    for label in ('Baseline (RRT)', 'STOMP Occ', 'STOMP Occ and SDF', 'trajcost RRT > Occ > '
                  'Occ+SDF', 'trajlen RRT < Occ < Occ+SDF', 'Protocol',
                  'Volume intrusion (short) [cm]', 'volume intrusion [cm]'):
        assert label in md
    for c in data['orderings']:
        assert f'| {c["task"]} | {c["ordering"]} |' in md
    free = data['robot_tasks']['a_to_c']['short']
    assert len(free['runs']) == 6 and len(free['attempts']) == 6 * 2
    assert free['straight_line']['intrusion'] == 0.0
    assert [r['method'] for r in data['ablation']['short']['runs']] == ['occ_sdf'] * 2
    assert set(data['clearance_sweep']) == {'a_to_b', 'a_to_c'}
    assert list(data['clearance_sweep']['a_to_b']['short']) == ['0.000', '0.040', '0.100']
    assert {r['quantity'] for r in data['table_i']} >= {'Execution time [s]',
                                                        'Task success (short) [%]'}
    for label in ('clearance sweep', '| 0 cm | 4 cm * | 10 cm |', 'Robot task `a_to_c`',
                  'Ablation: the unit of the sdf in eq. (3)', 'Table I side by side'):
        assert label in md
    pngs = sorted(p.name for p in out.glob('*.png'))
    assert pngs == sorted(['fig3_short_occH.png', 'fig3_short_sdfH.png',
                           'fig3_short_pencost.png', 'fig4_short_trajectories.png',
                           'fig5_cost_length.png', 'fig6_success.png',
                           'fig_clearance_sweep.png', 'fig4_short_a_to_c_trajectories.png'])
    assert data['figures'] == [p for p in data['figures'] if p in pngs]
    for p in pngs:
        assert (out / p).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_evaluate_progress_bar_on_stderr_and_orderings_on_stdout(run_dir):
    proc, _ = run_dir
    # map + 6 plans + 6 plans of a_to_c + 2 ablation plans + 1 held-out trial
    assert 'evaluate:' in proc.stderr and '16/16' in proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert sum(': holds' in ln or 'does NOT hold' in ln for ln in lines) == 4
    assert any(ln.startswith('short a_to_b: straight line: ee ') for ln in lines)
    assert any(ln.startswith('short a_to_c: Occ+SDF: success % at clearance 0/4/10 cm: ')
               for ln in lines)
    assert any(ln.startswith('short: ablation Occ+SDF sdf in metres vs the default units')
               for ln in lines)
    assert lines[-1].startswith('wrote ')


def test_ordering_verdicts_agree_with_the_numbers(run_dir):
    _, out = run_dir
    data = json.loads((out / 'results.json').read_text())
    methods = data['tasks']['short']['methods']
    verdict = {c['ordering']: c['holds'] for c in data['orderings']}
    cost = [methods[m]['trajcost']['mean'] for m in ('rrt', 'occ', 'occ_sdf')]
    length = [methods[m]['trajlen']['mean'] for m in ('rrt', 'occ', 'occ_sdf')]
    succ = [methods[m]['success']['mean'] for m in ('rrt', 'occ', 'occ_sdf')]
    assert verdict['trajcost RRT > Occ > Occ+SDF'] == (cost[0] > cost[1] > cost[2])
    assert verdict['trajlen RRT < Occ < Occ+SDF'] == (length[0] < length[1] < length[2])
    assert verdict['success STOMP Occ > RRT'] == (succ[1] > succ[0])
    assert verdict['success STOMP Occ+SDF > RRT'] == (succ[2] > succ[0])


def test_evaluate_errors(small_config, tmp_path, capsys):
    proc = _hacoll('evaluate', '--config', small_config, '--tasks', 'nosuch', '-o', tmp_path)
    assert proc.returncode == 1 and 'nosuch' in proc.stderr        # the real process too
    proc = hacoll_here(capsys, 'evaluate', '--config', small_config, '--holdout', 4,
                       '--tasks', 'short', '-o', tmp_path)
    assert proc.returncode == 1 and 'hold out' in proc.stderr
    proc = hacoll_here(capsys, 'evaluate', '--trials', 0, '-o', tmp_path)
    assert proc.returncode == 2 and '--trials' in proc.stderr
    proc = hacoll_here(capsys, 'evaluate', '--config', tmp_path / 'missing.yaml', '-o',
                       tmp_path)
    assert proc.returncode == 1 and 'missing.yaml' in proc.stderr
    f = tmp_path / 'file'
    f.write_text('')
    proc = hacoll_here(capsys, 'evaluate', '--config', small_config, '--tasks', 'short',
                       '-o', f)
    assert proc.returncode == 1 and 'not a directory' in proc.stderr
    assert not list(Path(tmp_path).glob('*.json'))


def _with_reach_bag(small_config):
    """Add the first bundled reach trial (and the bags index) beside the short trials."""
    bags = small_config.parent / 'bags'
    reach = bags / 'reach'
    if not reach.exists():
        reach.mkdir()
        src = trial_bags('reach', trials=[0])[0]
        (reach / src.name).symlink_to(src, target_is_directory=True)
        (bags / 'index.yaml').symlink_to(src.parent.parent / 'index.yaml')


def test_evaluate_closed_loop_only_adds_its_section_to_a_run(run_dir, small_config, tmp_path):
    """The cheap representative of the campaign below (one process, one closed-loop run):
    --closed-loop-only over an earlier run's results adds the closed-loop section, the runs'
    JSON and CSV, and keeps the rest of the report."""
    _with_reach_bag(small_config)
    out = tmp_path / 'results'
    shutil.copytree(run_dir[1], out)
    md = (out / 'results.md').read_text()
    tasks = json.loads((out / 'results.json').read_text())['tasks']
    cfg = tmp_path / 'evaluation.yaml'
    cfg.write_text(small_config.read_text() + '  closed_loop: {enabled: false, heldout_trials: 1, '
                   'reach_trials: 0, start_fractions: [0.3], tasks: [short], modes: [stop]}\n'
                   '  methods: [occ]\n')
    proc = _hacoll('evaluate', '--eval-config', cfg, '--tasks', 'short', '--holdout', 1,
                   '--closed-loop-only', '--no-progress', '--no-figures', '-o', out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((out / 'results.json').read_text())
    assert data['tasks'] == tasks
    runs = data['closed_loop']['runs']
    assert [(r['method'], r['mode'], r['monitor'], r['trial']) for r in runs] == [
        ('occ', 'stop', True, 'short/trial_03')]
    md2 = (out / 'results.md').read_text()
    assert '## Closed loop: monitoring modes' in md2 and '| Occ | stop-only | 1 |' in md2
    head, section = md2.split('## Closed loop: ', 1)
    rest = section[section.index('\n## '):] if '\n## ' in section else ''
    assert (head + rest).split() == md.split()          # the rest of the report as it was
    assert len((out / 'closed_loop_runs.csv').read_text().splitlines()) == 1 + 1
    assert 'closed loop: 1 runs' in proc.stdout


@pytest.mark.slow
def test_evaluate_closed_loop(small_config, tmp_path):
    """--closed-loop: runs per method and mode, the results.md section, CSV, figures; then
    --closed-loop-only replaces that section and keeps the rest of the report.

    A campaign of 14 closed-loop runs in two processes (about 45 s): `make test-all`.
    """
    _with_reach_bag(small_config)
    cfg = tmp_path / 'evaluation.yaml'
    cfg.write_text(small_config.read_text() + '  closed_loop: {enabled: false, heldout_trials: 1, '
                   'reach_trials: 1, start_fractions: [0.3], tasks: [short], '
                   'modes: [none, stop]}\n')
    out = tmp_path / 'results'
    proc = _hacoll('evaluate', '--eval-config', cfg, '--tasks', 'short', '--trials', 1,
                   '--holdout', 1, '--closed-loop', '--no-progress', '-o', out, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((out / 'results.json').read_text())
    cl = data['closed_loop']
    runs = cl['runs']
    assert len(runs) == 3 * 2 * 2                       # methods x (held-out, reach) x modes
    assert {(r['method'], r['mode'], r['monitor']) for r in runs} == {
        (m, mode, mode != 'none') for m in ('rrt', 'occ', 'occ_sdf') for mode in ('none', 'stop')}
    assert {r['trial'] for r in runs} == {'short/trial_03', 'reach/trial_00'}
    for s in cl['summary']:
        mine = [r for r in runs if r['method'] == s['method'] and r['mode'] == s['mode']]
        assert s['min_separation'] == pytest.approx(min(r['min_separation_m'] for r in mine),
                                                    abs=1e-4)
        assert s['success_share'] == pytest.approx(
            sum(r['success'] for r in mine) / len(mine))
    assert not any(r['replans'] or r['pauses'] for r in runs if not r['monitor'])
    md = (out / 'results.md').read_text()
    assert '## Closed loop: monitoring modes' in md and '| Occ | stop-only | 2 |' in md
    assert (out / 'fig_closed_loop_separation.png').stat().st_size > 10_000
    assert (out / 'fig_closed_loop_modes.png').stat().st_size > 10_000
    assert len((out / 'closed_loop_runs.csv').read_text().splitlines()) == 1 + 12
    assert 'closed loop: 12 runs' in proc.stdout
    # the closed loop alone, another mode, one method: only its section changes
    only = tmp_path / 'only.yaml'
    only.write_text(cfg.read_text().replace('modes: [none, stop]', 'modes: [ssm]')
                    + '  methods: [occ]\n')
    proc = _hacoll('evaluate', '--eval-config', only, '--tasks', 'short', '--holdout', 1,
                   '--closed-loop-only', '--no-progress', '--no-figures', '-o', out,
                   timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    md2 = (out / 'results.md').read_text()
    assert md2.split('## Closed loop: ')[0] == md.split('## Closed loop: ')[0]
    assert '| Occ | SSM | 2 |' in md2 and '| Occ | stop-only |' not in md2
    data2 = json.loads((out / 'results.json').read_text())
    assert data2['tasks'] == data['tasks']
    assert {(r['method'], r['mode']) for r in data2['closed_loop']['runs']} == {('occ', 'ssm')}
    assert 'closed loop: 2 runs' in proc.stdout
    bad = _hacoll('evaluate', '--eval-config', cfg, '--tasks', 'long', '--closed-loop',
                  '-o', tmp_path / 'bad')
    assert bad.returncode != 0 and '--closed-loop' in bad.stderr and "'short'" in bad.stderr


@pytest.mark.slow
def test_evaluate_sweep_writes_the_trade_off_table(small_config, tmp_path):
    """
    --sweep KEY=V1,V2 (issue 16): one row per method and value, in a table and JSON.

    Slow (a sweep campaign); in `make test` the sweep is test_honest_experiment's
    test_sweep_of_the_run_is_monotone_and_matches_the_replay.
    """
    out = tmp_path / 'sweep'
    proc = _hacoll('evaluate', '--eval-config', small_config, '--tasks', 'short', '--trials', 1,
                   '--holdout', 1, '--sweep', 'control_weight=0.015,0.05', '--sweep',
                   'sdf_units=0.05', '--no-figures', '--no-progress', '-o', out)
    assert proc.returncode == 0, proc.stderr
    md = (out / 'cost_sweep.md').read_text()
    assert '| Task | control_weight | sdf_units | Method | trajlen [m] | trajlen / RRT |' in md
    doc = json.loads((out / 'cost_sweep.json').read_text())
    rows = doc['rows']
    assert len(rows) == 2 * 3 and {r['method'] for r in rows} == {'rrt', 'occ', 'occ_sdf'}
    assert [r['values']['control_weight'] for r in rows] == [0.015] * 3 + [0.05] * 3
    for r in rows:
        assert r['failed'] == 0 and r['trajlen'] > 0 and r['clearance'] is not None
        assert f"| short | {r['values']['control_weight']:g} | 0.05 |" in md
    assert not (out / 'results.md').exists()
    for bad, words in (('nosuch=1', 'unknown key'), ('control_weight=0', 'control_weight'),
                       ('sdf_units=cm', 'sdf_units'), ('map_weight', 'KEY=V1,V2')):
        proc = _hacoll('evaluate', '--eval-config', small_config, '--sweep', bad, '-o', out)
        assert proc.returncode == 1 and words in proc.stderr, (bad, proc.stderr)
