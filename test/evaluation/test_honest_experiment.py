"""Issue 10 §5 on small inputs: clearance sweep, further robot task, eq. (3) ablation, Table I.

A small run (one task, 2 planner runs per method, 6 bundled trials of which 2 are held out)
with the robot task ``a_to_c`` and the unit ablation; hand-made attempts for the sweep; the
bundled maps for the claim that ``a_to_c``'s straight line is free of the human region. The
numbers are recomputed here by separate, plain code.
"""

import json
import math

import numpy as np
import pytest

from hacoll_ros.core.maps.cost_layers import build_cost_layers, CostLayerOptions
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.planning.planner import Planner
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.evaluation.experiment import (EvaluationOptions, line_deviation, METHODS,
                                              ReplayAttempt, run_evaluation, split_trials,
                                              straight_line_facts, TaskResult, VOXEL_VARIANT)
from hacoll_ros.evaluation import report

TRIALS = 6
HOLDOUT = 2


@pytest.fixture(scope='module')
def scene():
    return Scene.load()


@pytest.fixture(scope='module')
def robot(scene):
    return RobotModel.from_scene(scene)


@pytest.fixture(scope='module')
def options(bags_root):
    return EvaluationOptions(tasks=('short',), trials=2, holdout=HOLDOUT,
                             start_fractions=(0.3,), random_starts=1, bags_root=str(bags_root),
                             extra_robot_tasks=('a_to_c',), units_ablation=True,
                             clearance_sweep=(0.0, 0.02, 0.1))


@pytest.fixture(scope='module')
def result(options):
    events = []
    return run_evaluation(options, events.append), events


# -- the clearance sweep ----------------------------------------------------------------------
def _task_with(attempts):
    return TaskResult('t', (0,), (1, 2), {}, (), {}, {'rrt': None, 'occ': None}, (),
                      tuple(attempts), {})


def test_sweep_of_hand_made_attempts():
    # two held-out trials; success per trial is the unblocked share, then the mean over trials
    at = [ReplayAttempt('rrt', 0, 'A', 0.0, d, 0.0, d < 0.05) for d in (-0.01, 0.03, 0.08)]
    at += [ReplayAttempt('rrt', 0, 'B', 0.0, d, 0.0, d < 0.05) for d in (0.06,)]
    at += [ReplayAttempt('occ', 0, 'A', 0.0, 0.2, 0.0, False)]
    tr = _task_with(at)
    expect = {0.0: (2 / 3 + 1) / 2, 0.02: (2 / 3 + 1) / 2, 0.05: (1 / 3 + 1) / 2,
              0.07: (1 / 3 + 0) / 2, 0.1: 0.0}
    for c, v in expect.items():
        assert report.success_at_clearance(tr, 'rrt', c) == pytest.approx(v)
        assert report.success_at_clearance(tr, 'occ', c) == 1.0
    sw = report.sweep_of(tr, sorted(expect))
    assert list(sw) == ['0.000', '0.020', '0.050', '0.070', '0.100']
    assert [sw[k]['rrt'] for k in sw] == pytest.approx([expect[c] for c in sorted(expect)])
    assert math.isnan(report.success_at_clearance(tr, 'occ_sdf', 0.05))


def test_sweep_options_are_validated_and_hold_the_configured_clearance():
    o = EvaluationOptions(clearance_sweep=(0.1, 0.0, 0.02), replay={'clearance': 0.04})
    assert o.clearance_sweep == (0.0, 0.02, 0.04, 0.1)
    assert EvaluationOptions.load().clearance_sweep == (0.0, 0.02, 0.05, 0.1)
    for bad in ((-0.01,), (float('nan'),), (2.0,), ('wide',), 'wide', ([0.1],)):
        with pytest.raises(ConfigError, match='clearance_sweep|list of float'):
            EvaluationOptions(clearance_sweep=bad)


def test_sweep_of_the_run_is_monotone_and_matches_the_replay(result, options):
    res, _ = result
    sweep = report.clearance_sweep(res)
    assert set(sweep) == {'a_to_b', 'a_to_c'}
    c = options.replay.clearance
    groups = {'a_to_b': res.tasks['short'], 'a_to_c': res.robot_tasks['a_to_c']['short']}
    for rt, tr in groups.items():
        by_c = sweep[rt]['short']
        assert [float(k) for k in by_c] == [0.0, 0.02, 0.05, 0.1]
        for m in METHODS:
            vals = [by_c[k][m] for k in by_c]
            assert all(b <= a + 1e-12 for a, b in zip(vals, vals[1:]))   # more clearance, less
            # the configured clearance gives the replay's own blocked flags
            assert by_c[f'{c:.3f}'][m] == pytest.approx(tr.methods[m].success.mean)
            per = {}
            for a in tr.attempts:
                if a.method == m:
                    per.setdefault(a.human_trial, []).append(a.min_distance >= 0.1)
            assert by_c['0.100'][m] == pytest.approx(np.mean([np.mean(v) for v in per.values()]))


# -- the straight line and the further robot task -----------------------------------------
def test_line_deviation_by_hand():
    line = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 0]])
    assert line_deviation(np.array([[0.5, 0.3, 0.0]]), line) == pytest.approx(0.3)
    assert line_deviation(np.array([[0.5, 0.0, 0.0], [1.4, 0.5, 0.0]]), line) == \
        pytest.approx(0.4)
    assert line_deviation(np.array([[-1.0, 0.0, 0.0]]), line) == pytest.approx(1.0)
    assert line_deviation(line, line) == pytest.approx(0.0)


def _brute_clearance(robot, start, goal, H, grid, configs=40):
    """Smallest sphere-surface distance to the occupied voxel cubes, by brute force."""
    q = start + np.linspace(0.0, 1.0, configs)[:, None] * (goal - start)
    c = robot.sample_points(q).reshape(-1, 3)
    r = np.broadcast_to(robot.point_radii, (configs, len(robot.point_radii))).reshape(-1)
    lo = grid.centers(np.argwhere(H >= 1)) - 0.5 * grid.resolution
    best = np.inf
    for i in range(0, len(c), 64):
        gap = np.maximum(np.maximum(lo[None] - c[i:i + 64, None], c[i:i + 64, None]
                                    - (lo[None] + grid.resolution)), 0.0)
        d = np.sqrt((gap ** 2).sum(-1)).min(axis=1) - r[i:i + 64]
        best = min(best, float(d.min()))
    return best


@pytest.mark.parametrize('task', ['short', 'long'])
def test_a_to_c_line_is_free_of_the_human_region_in_the_bundled_maps(scene, robot, task):
    from hacoll_ros.core.human.body_model import BodyModel
    from hacoll_ros.core.human.skeleton import get_profile
    from hacoll_ros.evaluation.experiment import build_task_map
    train, _ = split_trials(task, 5)          # the bundled evaluation's map
    occ, _ = build_task_map(train, scene, BodyModel.load(), get_profile('azure_kinect'),
                            'points')
    H = occ.counts
    layers = build_cost_layers(H, scene.grid, scene.obstacles)
    wc = scene.human.tasks[task].work_center
    free = scene.tasks['a_to_c']
    f = straight_line_facts(free.start, free.goal, robot, H, layers.sdf, scene.grid, wc)
    assert f['penetration'] == 0.0 and f['intrusion'] == 0.0 and f['intrusion_share'] == 0.0
    assert f['clearance'] > 0.0
    brute = _brute_clearance(robot, free.start, free.goal, H, scene.grid)
    assert brute > 0.0 and abs(f['clearance'] - brute) <= scene.grid.resolution
    # the primary task's line crosses the region; on short it passes ~5 cm from the centre
    ab = scene.tasks['a_to_b']
    g = straight_line_facts(ab.start, ab.goal, robot, H, layers.sdf, scene.grid, wc)
    assert g['intrusion'] > 0.02 and g['penetration'] > 0.0 and g['clearance'] < 0.0
    q = ab.start + np.linspace(0, 1, 400)[:, None] * (ab.goal - ab.start)
    assert g['ee_to_work_center'] == pytest.approx(
        np.linalg.norm(robot.ee_position(q) - np.asarray(wc), axis=1).min())
    if task == 'short':
        assert 0.03 < g['ee_to_work_center'] < 0.07


def test_run_reports_the_further_robot_task(result, robot, scene):
    res, events = result
    total = 1 + (3 + 3 + 1) * 2 + HOLDOUT
    assert [e.done for e in events] == list(range(0, total + 1))
    tr = res.robot_tasks['a_to_c']['short']
    assert tr.robot_task == 'a_to_c' and res.tasks['short'].robot_task == 'a_to_b'
    free = scene.tasks['a_to_c']
    for r in tr.runs:
        assert r.success
        np.testing.assert_allclose(r.configurations[0], free.start, atol=1e-9)
        np.testing.assert_allclose(r.configurations[-1], free.goal, atol=1e-9)
        q = free.start + np.linspace(0, 1, 400)[:, None] * (free.goal - free.start)
        assert r.line_deviation == pytest.approx(line_deviation(r.ee_path,
                                                                robot.ee_position(q)))
        if r.straight_line:
            assert r.line_deviation < 1e-3
    assert tr.straight_line['intrusion'] == 0.0
    assert len(tr.attempts) == 3 * 2 * HOLDOUT * 2
    # own seeds, not the primary task's
    assert {r.seed for r in tr.runs}.isdisjoint({r.seed for r in res.tasks['short'].runs})


# -- the eq. (3) unit ablation ----------------------------------------------------------------
def test_ablation_plans_in_the_metre_map_with_the_same_seeds(result, scene):
    res, _ = result
    main, ab = res.tasks['short'], res.ablation['short']
    assert list(ab.methods) == ['occ_sdf'] and ab.variant == VOXEL_VARIANT
    assert [r.seed for r in ab.runs] == [r.seed for r in main.runs_of('occ_sdf')]
    vox = build_cost_layers(main.counts, scene.grid, scene.obstacles, CostLayerOptions(
        sdf_units='m'))
    metres = build_cost_layers(main.counts, scene.grid, scene.obstacles)   # the default
    np.testing.assert_allclose(vox.sdfH, report_eq3(metres.sdf), atol=1e-12)
    # replanning run 0 in the metre map with its seed gives the ablation's trajectory
    planner = Planner.from_scene(scene, res.options.planner or _bundled_planner())
    task = scene.tasks['a_to_b']
    run = ab.runs[0]
    again = planner.plan(task.start, task.goal, method='occ_sdf',
                         cost_map=vox.preset_map('occ_sdf'),
                         metric_map=metres.preset_map('occ_sdf'),
                         rng=np.random.default_rng(list(run.seed)))
    assert again.success
    np.testing.assert_allclose(again.trajectory.positions, run.trajectory.positions, atol=1e-9)
    assert not np.allclose(run.configurations, main.runs_of('occ_sdf')[0].configurations)


def report_eq3(sdf):
    top, bottom = math.atan(sdf.max()), math.atan(sdf.min())
    return (top - np.arctan(sdf)) / (top - bottom)


def _bundled_planner():
    from hacoll_ros.core.planning.planner import PlannerOptions
    from hacoll_ros.core.maps.scene import default_config_dir
    return PlannerOptions.load(default_config_dir() / 'planner.yaml')


def test_options_of_the_new_parts_are_validated(options):
    for bad in ({'extra_robot_tasks': ('a_to_c', 'a_to_c')},
                {'extra_robot_tasks': ('a_to_b',)}, {'extra_robot_tasks': ('',)},
                {'units_ablation': 'yes'}):
        with pytest.raises(ConfigError):
            EvaluationOptions(**bad)
    with pytest.raises(ConfigError, match="robot task 'c_to_d' .of extra_robot_tasks"):
        run_evaluation(options.replace(extra_robot_tasks=('c_to_d',)))


# -- Table I side by side and the report ------------------------------------------------------
def test_side_by_side_table_holds_the_paper_and_the_run(result):
    res, _ = result
    rows = {(r['method'], r['quantity']): r for r in report.table_i_side_by_side(res)}
    s = res.tasks['short'].methods
    # the paper's numbers (Table I and Sec. III-B of shared/paper)
    paper = {('rrt', 'Execution time [s]'): 2.462, ('occ', 'Execution time [s]'): 3.083,
             ('occ_sdf', 'Execution time [s]'): 3.969,
             ('rrt', 'Task success (short) [%]'): 75.00,
             ('occ', 'Task success (short) [%]'): 95.00,
             ('occ_sdf', 'Task success (short) [%]'): 93.75,
             ('rrt', 'trajcost (eq. 9)'): 8272.30, ('occ_sdf', 'trajcost (eq. 9)'): 8215.83,
             ('occ', 'trajlen (eq. 10) [m]'): 0.76,
             ('occ', 'Human preference (1-5 Likert)'): 3.625}
    for key, v in paper.items():
        assert rows[key]['paper'][0] == v
    for m in METHODS:
        assert rows[(m, 'Execution time [s]')]['ours']['short'][0] == s[m].exec_time.mean
        assert rows[(m, 'Task success (short) [%]')]['ours']['short'][0] == \
            pytest.approx(100 * s[m].success.mean)
        assert rows[(m, 'trajcost (eq. 9)')]['ours']['short'][0] == s[m].trajcost.mean
        assert rows[(m, 'trajlen (eq. 10) [m]')]['ours']['short'][0] == s[m].trajlen.mean
        assert all(r['note'] for (mm, _), r in rows.items() if mm == m)
    ratio = s['occ_sdf'].trajcost.mean / s['rrt'].trajcost.mean
    assert f'{ratio:.3f}' in rows[('occ_sdf', 'trajcost (eq. 9)')]['note']
    md = report.markdown(res)
    assert f'| Baseline (RRT) | Execution time [s] | 2.462 | short: ' \
           f'{s["rrt"].exec_time.mean:.3f} ± {s["rrt"].exec_time.std:.3f} |' in md
    data = report.results_dict(res)
    json.dumps(data, allow_nan=False)
    assert len(data['table_i']) == len(rows)


def test_markdown_shows_sweep_line_facts_robot_task_and_ablation(result):
    res, _ = result
    md = report.markdown(res)
    f = res.tasks['short'].straight_line
    assert 'geometric proxy with open-loop humans' in md
    assert '| Robot task | Task | Method | 0 cm | 2 cm | 5 cm * | 10 cm |' in md
    assert f'passes {f["ee_to_work_center"]:.3f} m from the work centre' in md
    assert f'volume intrusion {100 * f["intrusion"]:.2f} cm' in md
    assert '## Robot task `a_to_c`: where avoiding the human costs nothing' in md
    assert '## Ablation: the unit of the sdf in eq. (3)' in md
    ab = res.ablation['short'].methods['occ_sdf']
    assert f'| short | metres | {ab.trajcost.mean:.2f} ± {ab.trajcost.std:.2f} |' in md
    assert '## Planner fidelity: path length, clearance and trajcost (issue 16)' in md
    assert '## Table I side by side' in md
    lines = report.summary_lines(res)
    assert any(ln.startswith('short a_to_c: straight line:') for ln in lines)
    assert any('ablation Occ+SDF sdf in metres vs the default units' in ln for ln in lines)
