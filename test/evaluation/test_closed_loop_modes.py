"""The closed-loop campaign's monitoring modes (issue 15 item 6): options, runs, summaries, report.

One small campaign over the bundled data: the map of the first short trial, the second held out
and replayed at one robot start offset, STOMP Occ's plan, every mode (none, stop-only, SSM,
SSM + map timing). No full campaign here. The campaign (~35 CPU-s) is `slow`: in `make test`
the modes are test_closed_loop's and test_ssm_closed_loop's runs, and the report section
test_evaluate_cli's test_evaluate_closed_loop_only_adds_its_section_to_a_run.
"""

import csv
import dataclasses
import math

import pytest

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.evaluation.closed_loop import (ClosedLoopOptions, MODES, mode_of, paired,
                                               summarize)
from hacoll_ros.evaluation.closed_loop_report import (closed_loop_lines, MODE_LABELS,
                                                      replace_section, RUNS_CSV, SUMMARY_CSV,
                                                      update_results)
from hacoll_ros.evaluation.experiment import EvaluationOptions, run_closed_loop_only

TRIALS = 2


def test_modes_are_validated_and_replace_the_old_switches():
    assert ClosedLoopOptions().modes == MODES == ('none', 'stop', 'ssm', 'ssm_map')
    assert ClosedLoopOptions().tasks == ('short', 'long')
    assert ClosedLoopOptions.from_dict({'modes': ['ssm', 'stop']}).modes == ('ssm', 'stop')
    for bad in (['stop', 'fast'], [], 'stop', ['stop', 'stop'], [1]):
        with pytest.raises(ConfigError, match='modes'):
            ClosedLoopOptions.from_dict({'modes': bad})
    with pytest.raises(ConfigError, match='tasks'):
        ClosedLoopOptions(tasks=())
    for old in ('ssm', 'map_timing'):
        with pytest.raises(ConfigError, match='replaced by modes'):
            ClosedLoopOptions.from_dict({old: True})
    # the old single task is read as a list of one
    legacy = ClosedLoopOptions.from_dict({'task': 'long'})
    assert legacy.tasks == ('long',) and legacy.task == 'long'
    with pytest.raises(ConfigError, match='not task as well'):
        ClosedLoopOptions.from_dict({'task': 'long', 'tasks': ['short']})
    assert ClosedLoopOptions().to_dict()['modes'] == list(MODES)
    # a run's old monitor boolean
    assert (mode_of(True), mode_of(False), mode_of('ssm')) == ('stop', 'none', 'ssm')
    with pytest.raises(ConfigError, match='mode'):
        mode_of('on')
    bundled = EvaluationOptions.load().closed_loop
    assert bundled.modes == MODES and bundled.tasks == ('short', 'long')


@pytest.fixture(scope='module')
def small(bags_root):
    opts = EvaluationOptions(
        tasks=('short',), trials=1, holdout=1, methods=('occ',), bags_root=str(bags_root),
        closed_loop={'tasks': ['short'], 'heldout_trials': 1, 'start_fractions': [0.35],
                     'reach_trials': 0})
    return run_closed_loop_only(opts)


@pytest.mark.slow
def test_a_small_campaign_has_a_run_and_a_row_per_mode(small):
    assert [r.mode for r in small.runs] == list(MODES)
    assert {(r.task, r.trial, r.method) for r in small.runs} == {('short', 'short/trial_01',
                                                                  'occ')}
    assert len({r.start_offset for r in small.runs}) == 1       # the same scenario
    by = {r.mode: r for r in small.runs}
    none, stop, ssm, ssm_map = (by[m] for m in MODES)
    assert not none.monitor and all(r.monitor for r in (stop, ssm, ssm_map))
    # the supervisor's numbers only where a supervisor ran, the SSM counters only in SSM
    assert none.halts is None and none.reduced_speed_s is None and none.sp_violations is None
    assert stop.halts is not None and stop.sp_violations is None
    for r in (ssm, ssm_map):
        assert r.sp_violations is not None and r.halts is not None and r.slowdowns is not None
        assert r.halts >= 0 and r.sp_violations >= 0
    # undisturbed durations: the plan's own in none / stop, timed again in the SSM modes
    assert none.duration == stop.duration
    assert ssm.duration >= none.duration - 1e-9             # acceleration headroom
    assert ssm_map.duration >= ssm.duration - 1e-9          # and the map's speed bound
    for r in small.runs:
        assert math.isfinite(r.duration) and r.duration > 0
        if r.reached:
            assert r.stretch == pytest.approx(r.completion_time / r.duration)
            assert r.completion_time >= r.duration - 0.05
        assert r.failure in ('', 'separation_violated', 'appeared_within_sp',
                             'execution_timeout', 'cut_off')
        d = r.to_dict()
        assert d['mode'] == r.mode and d['monitor'] == r.monitor and d['task'] == 'short'
        assert d['duration_s'] == pytest.approx(r.duration, abs=1e-4)


@pytest.mark.slow
def test_summaries_count_what_the_runs_say(small):
    rows = small.summaries()
    assert [(s.method, s.mode) for s in rows] == [('occ', m) for m in MODES]
    for s in rows:
        rs = [r for r in small.runs if r.mode == s.mode]
        assert s.runs == len(rs) == 1
        assert s.reached_share == sum(r.reached for r in rs) / len(rs)
        assert s.timeouts == sum(not r.reached for r in rs)
        assert s.moving_within_c == sum(r.min_separation_moving < 0.15 for r in rs)
        assert s.separation_violated == sum(r.failure == 'separation_violated' for r in rs)
        assert s.appeared_within_sp == sum(r.failure == 'appeared_within_sp' for r in rs)
        assert s.appeared_seen == sum(r.appeared is not None for r in rs)
        assert s.duration == pytest.approx(rs[0].duration)
        if s.mode == 'none':
            assert math.isnan(s.halts) and math.isnan(s.sp_violations)
        else:
            assert s.halts == sum(r.halts for r in rs)
            assert s.reduced_speed_s == pytest.approx(rs[0].reduced_speed_s)
        if s.mode in ('ssm', 'ssm_map'):
            assert s.sp_violations == sum(r.sp_violations for r in rs)
        if rs[0].reached:
            assert s.completion_time == pytest.approx(rs[0].completion_time)
            assert s.stretch == pytest.approx(rs[0].stretch)
            assert s.delay == pytest.approx(rs[0].completion_time - rs[0].duration)
    # the bool of the old code is the stop-only mode
    assert summarize(small.runs, 'occ', True) == summarize(small.runs, 'occ', 'stop')
    p = paired(small.runs, 'occ', 'ssm_map', 'ssm')
    assert p['scenarios'] == 1
    assert p['faster'] + p['slower'] + p['tied'] == p['both_reached']
    pairs = {(c['mode'], c['base']) for c in small.comparisons()}
    assert ('ssm_map', 'ssm') in pairs and ('stop', 'none') in pairs
    d = small.to_dict()
    assert d['modes'] == list(MODES) and len(d['summary']) == len(MODES) and d['paired']


@pytest.mark.slow
def test_report_tables_csv_and_an_existing_report_updated_in_place(small, tmp_path):
    lines = closed_loop_lines(small)
    text = '\n'.join(lines)
    for m in MODES:
        assert f'| Occ | {MODE_LABELS[m]} | 1 |' in text
    assert '### Does knowing where the person works' in text
    assert 'appeared_within_sp' in text and 'S_p violations' in text
    old = ('# Evaluation\n\n## Table I\n\nkeep me\n\n## Closed loop: old\n\nold rows\n\n'
           '## Timings\n\n- closed loop: 18 runs 5.3 s\n- total 1 s\n')
    (tmp_path / 'results.md').write_text(old)
    (tmp_path / 'results.json').write_text('{"tasks": {"short": 1}, "closed_loop": {}}\n')
    update_results(small, tmp_path, figures=False)
    md = (tmp_path / 'results.md').read_text()
    assert 'keep me' in md and 'old rows' not in md and '- total 1 s' in md
    assert md.index('## Table I') < md.index('## Closed loop: ') < md.index('## Timings')
    assert f'- closed loop: {len(small.runs)} runs' in md
    import json
    data = json.loads((tmp_path / 'results.json').read_text())
    assert data['tasks'] == {'short': 1} and len(data['closed_loop']['runs']) == len(MODES)
    with open(tmp_path / RUNS_CSV, newline='') as f:
        rows = list(csv.DictReader(f))
    assert [r['mode'] for r in rows] == list(MODES)
    with open(tmp_path / SUMMARY_CSV, newline='') as f:
        summary = list(csv.DictReader(f))
    assert {r['mode'] for r in summary if r['scenarios'] == 'all'} == set(MODES)
    # a report without a closed-loop section gets one before its timings
    assert replace_section('# R\n\n## Timings\n', ['## Closed loop: x', '']).startswith(
        '# R\n\n## Closed loop: x')


@pytest.mark.slow
def test_a_campaign_without_the_map_mode_needs_no_map_planner(small):
    opts = dataclasses.replace(small.options, modes=('none', 'stop'))
    assert 'ssm_map' not in opts.modes
    with pytest.raises(ConfigError, match='ssm_map'):
        from hacoll_ros.evaluation.closed_loop import run_closed_loop
        run_closed_loop(small.options, None, {}, {}, None, {}, [])
