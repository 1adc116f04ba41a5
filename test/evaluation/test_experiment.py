"""The experiment of ``hacoll evaluate`` on a small setting (hacoll_ros.evaluation.experiment).

One task, 2 planner runs per method, 6 bundled trials of which 2 are held out. The numbers of
the result are recomputed here from the cost layers, the robot model and the held-out bags by
separate, plain code.
"""

import json
import math

import numpy as np
import pytest

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.robot.robot_model import RobotModel
from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.core.human.skeleton import SkeletonIngestor, get_profile
from hacoll_ros.evaluation.experiment import (METHODS, EvaluationOptions, Stat, run_evaluation,
                                              split_trials, start_offsets)
from hacoll_ros.evaluation.human_replay import load_trial, replay
from hacoll_ros.sim.human_demos import trial_bags

TRIALS = 6
HOLDOUT = 2


@pytest.fixture(scope='module')
def options(bags_root):
    return EvaluationOptions(tasks=('short',), trials=2, holdout=HOLDOUT,
                             start_fractions=(0.3,), random_starts=1, bags_root=str(bags_root))


@pytest.fixture(scope='module')
def result(options):
    events = []
    res = run_evaluation(options, events.append)
    return res, events


@pytest.fixture(scope='module')
def robot():
    return RobotModel.from_scene(Scene.load())


def test_progress_reports_every_step_once(result):
    res, events = result
    total = 1 + len(METHODS) * 2 + HOLDOUT
    assert [e.done for e in events] == list(range(0, total + 1))
    assert {e.total for e in events} == {total}
    assert [e.stage for e in events] == ['start', 'map'] + ['plan'] * 6 + ['replay'] * HOLDOUT


def test_split_holds_out_the_last_trials(result, bags_root):
    res, _ = result
    tr = res.tasks['short']
    assert tr.train_trials == tuple(range(TRIALS - HOLDOUT))
    assert tr.heldout_trials == tuple(range(TRIALS - HOLDOUT, TRIALS))
    with pytest.raises(ConfigError):
        split_trials('short', TRIALS, bags_root)
    with pytest.raises(ConfigError):
        split_trials('no_such_task', 1, bags_root)


def test_map_equals_build_map_of_the_training_bags(result, tmp_path, bags_root):
    """The map is hacoll build-map's, run here as its own process on the training bags."""
    import subprocess
    import sys
    res, _ = result
    out = tmp_path / 'MAP.npz'
    bags = [str(p) for p in trial_bags('short', bags_root, range(TRIALS - HOLDOUT))]
    proc = subprocess.run([sys.executable, '-m', 'hacoll_ros.cli', 'build-map', *bags, '-o',
                           str(out), '--no-progress'], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    H = np.load(out)['H']
    np.testing.assert_array_equal(res.tasks['short'].counts, H)
    assert res.tasks['short'].map_info['max_count'] == int(H.max())


def test_run_metrics_recomputed_from_the_layers(result, robot):
    res, _ = result
    tr = res.tasks['short']
    grid = tr.layers.grid
    cost = tr.layers.pencost + tr.layers.obstacle          # eq. (7)
    H = tr.counts
    assert len(tr.runs) == len(METHODS) * 2
    for run in tr.runs:
        assert run.success, run.reason
        traj = run.trajectory
        t = np.linspace(0.0, traj.duration, 30)
        q = np.array([traj.sample(np.array([ti]))[0][0] for ti in t])
        np.testing.assert_allclose(run.configurations, q, atol=1e-9)
        pts = robot.sample_points(q).reshape(-1, 3)
        ijk = np.floor((pts - grid.origin) / grid.resolution).astype(int)
        inside = np.all((ijk >= 0) & (ijk < np.array(grid.shape)), axis=1)
        vals = np.full(len(pts), cost.min())
        vals[inside] = cost[tuple(ijk[inside].T)]
        assert run.trajcost == pytest.approx(vals.sum(), rel=1e-9)
        pen = np.zeros(len(pts), dtype=bool)
        pen[inside] = H[tuple(ijk[inside].T)] > 0
        assert run.penetration == pytest.approx(pen.mean())
        ee = np.array([robot.ee_position(x) for x in q])
        assert run.trajlen == pytest.approx(np.linalg.norm(np.diff(ee, axis=0), axis=1).sum())
        assert run.exec_time == pytest.approx(traj.duration)
        np.testing.assert_allclose(traj.positions[0], Scene.load().tasks['a_to_b'].start)
        np.testing.assert_allclose(traj.positions[-1], Scene.load().tasks['a_to_b'].goal)


def test_volume_intrusion_of_each_run_and_its_summary(result, robot):
    from hacoll_ros.core.planning.metrics import sphere_depths
    res, _ = result
    tr = res.tasks['short']
    grid = tr.layers.grid
    occupied = tr.counts > 0
    for run in tr.runs:
        traj = run.trajectory
        # the executed motion at 2 ms (finer than the metric's 10 ms), by plain sampling
        t = np.linspace(0.0, traj.duration, int(traj.duration / 0.002) + 2)
        pts = robot.sample_points(traj.sample(t)[0])
        depth = sphere_depths(pts, robot.point_radii, occupied, grid).max(axis=1)
        assert run.intrusion == pytest.approx(depth.max(), abs=1e-3)
        assert run.intrusion_share == pytest.approx(np.mean(depth > 1e-9), abs=0.03)
    rrt = [r for r in tr.runs if r.method == 'rrt']
    assert all(r.intrusion > 0.05 for r in rrt)     # the straight line crosses the person
    for m in METHODS:
        s = tr.methods[m]
        depths = [r.intrusion for r in tr.runs_of(m)]
        assert s.intrusion.mean == pytest.approx(np.mean(depths))
        assert s.intrusion_max == max(depths)
        assert s.intrusion_runs == sum(d > 0 for d in depths)
        assert s.intrusion_share.mean == pytest.approx(
            np.mean([r.intrusion_share for r in tr.runs_of(m)]))
    data = res.to_dict()['tasks']['short']
    assert data['runs'][0]['intrusion'] == pytest.approx(tr.runs[0].intrusion)
    assert data['methods']['rrt']['intrusion_max'] == pytest.approx(
        tr.methods['rrt'].intrusion_max)


def test_same_seed_for_run_k_of_every_method(result):
    res, _ = result
    by = {}
    for r in res.tasks['short'].runs:
        by.setdefault(r.trial, set()).add(r.seed)
    assert all(len(s) == 1 for s in by.values()) and len(by) == 2


def test_summaries_follow_from_runs_and_attempts(result, options):
    res, _ = result
    tr = res.tasks['short']
    offsets = 1 + options.random_starts
    for m in METHODS:
        s = tr.methods[m]
        runs = tr.runs_of(m)
        att = [a for a in tr.attempts if a.method == m]
        assert s.plans == 2 and s.plans_failed == 0
        assert len(att) == s.attempts == 2 * HOLDOUT * offsets
        vals = [r.trajcost for r in runs]
        assert s.trajcost.mean == pytest.approx(np.mean(vals))
        assert s.trajcost.std == pytest.approx(np.std(vals, ddof=1))
        per = [np.mean([not a.blocked for a in att if a.human_trial == h['name']])
               for h in tr.heldout_info]
        assert s.success.mean == pytest.approx(np.mean(per))
        assert s.blocked == sum(a.blocked for a in att)
        assert s.min_distance == min(a.min_distance for a in att)
        for a in att:
            assert a.blocked == (a.min_distance < options.replay.clearance)
        assert s.straight_lines == sum(r.straight_line for r in runs)
    # the baseline is a sampled path, not STOMP's straight-line guess; the report says so
    assert tr.methods['rrt'].straight_lines == 0
    from hacoll_ros.evaluation.report import markdown
    text = markdown(res)
    assert 'its path equals the straight line (STOMP\'s first guess) in 0 of 2 runs' in text
    assert all('straight_line' in r.to_dict() for r in tr.runs)


def test_offsets_are_the_configured_fractions_and_seeded(result, options):
    res, _ = result
    tr = res.tasks['short']
    for h in tr.heldout_info:
        offs = tr.start_offsets[h['name']]
        assert len(offs) == 2
        assert offs[0] == pytest.approx(0.3 * h['duration_s'], abs=2e-3)
        lo, hi = options.random_start_range
        assert lo * h['duration_s'] - 2e-3 <= offs[1] <= hi * h['duration_s'] + 2e-3
    d = 10.0
    a = start_offsets(d, options, np.random.default_rng([1, 2, 3]))
    b = start_offsets(d, options, np.random.default_rng([1, 2, 3]))
    assert a == b and a[0] == pytest.approx(3.0)


def test_attempt_distance_against_a_brute_force_replay(result, robot, bags_root):
    """Recompute one attempt per method with the human's body-model surface points."""
    res, _ = result
    tr = res.tasks['short']
    scene = Scene.load()
    body_model = BodyModel.load()
    name = tr.heldout_info[0]['name']
    bag = trial_bags('short', bags_root, [tr.heldout_trials[0]])[0]
    trial = load_trial(bag, SkeletonIngestor.from_scene(scene, get_profile('azure_kinect')),
                       body_model)
    # the worker's skeleton frames, straight from the ingestion (no interpolation)
    for m in METHODS:
        att = next(a for a in tr.attempts if a.method == m and a.human_trial == name)
        run = next(r for r in tr.runs_of(m) if r.trial == att.trial)
        traj = run.trajectory
        worker = trial.worker
        t_h = worker.times[(worker.times >= att.start_offset)
                           & (worker.times <= att.start_offset + traj.duration)]
        q = traj.sample(t_h - att.start_offset)[0]
        rp = robot.sample_points(q)                            # (N, P, 3)
        a = worker.a[np.isin(worker.times, t_h)]
        b = worker.b[np.isin(worker.times, t_h)]
        s = np.linspace(0, 1, 25)
        axis = a[:, :, None, :] + s[None, None, :, None] * (b - a)[:, :, None, :]
        best = np.inf
        for n in range(len(t_h)):
            pts = axis[n].reshape(-1, 3)
            rad = np.repeat(worker.radius, len(s))
            ok = np.isfinite(pts).all(axis=1)
            d = np.linalg.norm(rp[n][:, None, :] - pts[ok][None], axis=-1) \
                - robot.point_radii[:, None] - rad[ok][None]
            best = min(best, float(d.min()))
        # the same instants through the replay: equal up to the axis sampling (< 1 mm)
        same = replay(trial, t_h - att.start_offset, rp, robot.point_radii, att.start_offset)
        if len(trial.tracks) == 1:
            assert same.min_distance == pytest.approx(best, abs=1e-3)
        else:
            assert same.min_distance <= best + 1e-3
        # the attempt samples every 0.02 s instead of at the 30 Hz frames: close to it
        assert att.min_distance == pytest.approx(same.min_distance, abs=0.03)


def test_results_serialize_to_strict_json(result):
    res, _ = result
    data = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert set(data['tasks']['short']['methods']) == set(METHODS)
    assert len(data['tasks']['short']['runs']) == 6


def test_stat_of_skips_nan_and_handles_small_samples():
    s = Stat.of([1.0, float('nan'), 3.0])
    assert (s.mean, s.std, s.n) == (2.0, pytest.approx(math.sqrt(2.0)), 2)
    assert Stat.of([5.0]).std == 0.0
    assert Stat.of([]).n == 0 and math.isnan(Stat.of([]).mean)


@pytest.mark.parametrize('bad', [{'trials': 0}, {'holdout': 0}, {'tasks': ()},
                                 {'methods': ('rrt', 'magic')}, {'start_fractions': (1.2,)},
                                 {'random_start_range': (0.5, 0.2)},
                                 {'start_fractions': (), 'random_starts': 0},
                                 {'map_mode': 'sometimes'}, {'seed': -1},
                                 {'replay': {'clearance': -1}},
                                 {'intrusion_min_count': 0}, {'intrusion_time_step': 0.0},
                                 {'intrusion_time_step': 'fast'}])
def test_options_refuse_bad_values(bad):
    with pytest.raises(ConfigError):
        EvaluationOptions(**bad)


def test_options_from_yaml_and_unknown_keys(tmp_path):
    bundled = EvaluationOptions.load()
    assert bundled.trials == 15 and bundled.holdout == 5 and bundled.tasks == ('short', 'long')
    bad = tmp_path / 'e.yaml'
    bad.write_text('evaluation:\n  trails: 3\n')
    with pytest.raises(ConfigError, match='trails'):
        EvaluationOptions.load(bad)
    bad.write_text('evaluation:\n  replay: {clearence: 0.1}\n')
    with pytest.raises(ConfigError, match='clearence'):
        EvaluationOptions.load(bad)
    with pytest.raises(ConfigError):
        EvaluationOptions.load(tmp_path / 'missing.yaml')


def test_unknown_robot_task_is_a_config_error(options):
    with pytest.raises(ConfigError, match='robot task'):
        run_evaluation(options.replace(robot_task='c_to_d'))


def test_outside_share_of_the_heldout_bodies(result, bags_root):
    from hacoll_ros.evaluation.experiment import outside_share
    res, _ = result
    tr = res.tasks['short']
    scene = Scene.load()
    body_model = BodyModel.load()
    bag = trial_bags('short', bags_root, [tr.heldout_trials[0]])[0]
    trial = load_trial(bag, SkeletonIngestor.from_scene(scene, get_profile('azure_kinect')),
                       body_model)
    assert trial.worker.skeletons.shape == (trial.worker.times.size, 32, 3)
    share = outside_share(trial, body_model, tr.counts, scene.grid)
    assert share == pytest.approx(tr.heldout_info[0]['outside_training_share'])
    assert 0.0 <= share < 0.5
    assert outside_share(trial, body_model, np.zeros(scene.grid.shape), scene.grid) == 1.0
    assert outside_share(trial, body_model, np.ones(scene.grid.shape), scene.grid) == 0.0


def test_report_sensitivity_and_orderings_agree_with_the_summaries(result, options):
    from hacoll_ros.evaluation.report import (check_orderings, clearance_sensitivity,
                                              success_at_clearance)
    res, _ = result
    tr = res.tasks['short']
    c = options.replay.clearance
    for m in METHODS:
        assert success_at_clearance(tr, m, c) == pytest.approx(tr.methods[m].success.mean)
        assert success_at_clearance(tr, m, -1.0) == 1.0
        assert success_at_clearance(tr, m, 1e9) == 0.0
    sens = clearance_sensitivity(res)['short']
    vals = [[sens[k][m] for k in sorted(sens, key=float)] for m in METHODS]
    assert all(np.all(np.diff(v) <= 1e-12) for v in vals)   # larger clearance, fewer successes
    checks = {c.name: c for c in check_orderings(res)}
    s = tr.methods
    assert checks['trajcost RRT > Occ > Occ+SDF'].holds == (
        s['rrt'].trajcost.mean > s['occ'].trajcost.mean > s['occ_sdf'].trajcost.mean)
    pairs = (('success STOMP Occ > RRT', 'occ'), ('success STOMP Occ+SDF > RRT', 'occ_sdf'))
    for name, m in pairs:
        assert checks[name].holds == (s[m].success.mean > s['rrt'].success.mean)
        assert checks[name].holds or checks[name].explanation
