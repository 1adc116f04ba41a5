"""The live human layer: capsules, speeds, protective distance, staleness, batched distances."""

import numpy as np
import pytest

from hacoll_ros.core.human.body_model import BodyModel
from hacoll_ros.core.maps.cost_layers import LayerContext
from hacoll_ros.core.errors import ConfigError, SkeletonError
from hacoll_ros.core.grid import VoxelGrid
from hacoll_ros.core.maps.layers import layer_class, LayerSpec
from hacoll_ros.core.maps.layers.live_human import (FAR, LiveHumanOptions, LiveHumans, rasterize,
                                                    segment_distances)
from hacoll_ros.core.human.skeleton import JOINT_INDEX
from support.people import standing_person


def _point_segment(p, a, b):
    ab = b - a
    den = ab @ ab
    t = 0.0 if den == 0 else min(max((p - a) @ ab / den, 0.0), 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


def test_segment_distances_batch_equals_loop():
    rng = np.random.default_rng(3)
    p = rng.uniform(-1, 1, (2500, 3))          # more than one chunk
    a = rng.uniform(-1, 1, (7, 3))
    b = rng.uniform(-1, 1, (7, 3))
    b[2] = a[2]                                # a degenerate segment is its point
    d = segment_distances(p, a, b)
    assert d.shape == (2500, 7)
    for i in range(0, 2500, 97):
        for j in range(7):
            assert d[i, j] == pytest.approx(_point_segment(p[i], a[j], b[j]), abs=1e-9)


def test_speed_protective_distance_and_staleness():
    opts = LiveHumanOptions(separation_distance=0.2, prediction_horizon=0.5,
                            staleness_timeout=0.3, max_human_speed=1.5)
    humans = LiveHumans(opts)
    skel = standing_person([1.0, 0.0], [0.0, 0.0])
    humans.update({4: skel}, stamp=10.0, now=100.0)
    (body,) = humans.bodies
    assert body.speed == 0.0 and humans.protective_distance(body) == pytest.approx(0.2)
    moved = skel.copy()
    moved[JOINT_INDEX['hand_right']] += [0.05, 0.0, 0.0]       # the fastest joint: 0.5 m/s
    humans.update({4: moved}, stamp=10.1, now=100.1)
    (body,) = humans.bodies
    assert body.speed == pytest.approx(0.5)
    assert humans.protective_distance(body) == pytest.approx(0.2 + 0.5 * 0.5)
    # stamps that do not advance: the receive time is the clock
    humans.update({4: moved + [0.1, 0, 0]}, stamp=10.1, now=100.3)
    assert humans.bodies[0].speed == pytest.approx(0.5)
    # a jump is clipped at max_human_speed
    humans.update({4: moved + [3.0, 0, 0]}, stamp=10.4, now=100.4)
    assert humans.bodies[0].speed == pytest.approx(1.5)
    # a second body; the first goes stale and is dropped (counted)
    humans.update({5: skel}, stamp=10.6, now=100.6)
    assert len(humans) == 2
    assert humans.prune(100.75) == 1 and [b.body_id for b in humans.bodies] == [5]
    assert humans.counts == {'frames': 5, 'bodies': 2, 'dropped_stale': 1, 'silences': 0}
    assert humans.prune(101.0) == 1 and len(humans) == 0


def test_a_silent_tracker_is_unknown_not_empty():
    humans = LiveHumans(LiveHumanOptions(staleness_timeout=0.5))
    assert humans.tracking(0.0) == 'never' and humans.since_frame(0.0) is None
    humans.update({}, stamp=1.0, now=10.0)              # an empty frame: nobody there, known
    assert humans.tracking(10.4) == 'ok' and len(humans) == 0
    humans.update({4: standing_person([1.0, 0.0], [0.0, 0.0])}, stamp=1.1, now=10.1)
    assert humans.tracking(10.6) == 'ok' and humans.since_frame(10.6) == pytest.approx(0.5)
    # no frame for longer than the timeout: silent, also once the body went stale
    assert humans.tracking(10.61) == 'silent'
    assert humans.prune(10.7) == 1 and len(humans) == 0
    assert humans.tracking(10.7) == 'silent' and humans.since_frame(10.7) == pytest.approx(0.6)
    assert humans.counts['silences'] == 0
    humans.update({}, stamp=2.0, now=11.0)              # frames again: ok, one silence ended
    assert humans.tracking(11.0) == 'ok' and humans.counts['silences'] == 1
    humans.clear()
    assert humans.tracking(11.0) == 'never'


def test_prune_hold_silent_keeps_the_last_bodies_until_frames_resume():
    humans = LiveHumans(LiveHumanOptions(staleness_timeout=0.5))
    skel = standing_person([1.0, 0.0], [0.0, 0.0])
    humans.update({4: skel}, stamp=1.0, now=10.0)
    assert humans.prune(20.0, hold_silent=True) == 0 and len(humans) == 1   # silent: held
    assert humans.tracking(20.0) == 'silent'
    humans.update({}, stamp=11.0, now=20.0)             # the tracker sees nobody now
    assert humans.prune(20.0, hold_silent=True) == 1 and len(humans) == 0
    # while frames come, hold_silent changes nothing: a body not in them goes stale
    humans.update({4: skel}, stamp=11.1, now=20.1)
    humans.update({}, stamp=11.7, now=20.7)
    assert humans.prune(20.7, hold_silent=True) == 1


def test_speed_is_measured_over_the_speed_window_so_tracking_jitter_is_not_speed():
    skel = standing_person([1.0, 0.0], [0.0, 0.0])
    rng = np.random.default_rng(1)
    frames = [(k / 30.0, skel + rng.normal(0.0, 0.015, skel.shape)) for k in range(60)]
    speeds = {}
    for window in (0.0, 0.2):
        humans = LiveHumans(LiveHumanOptions(speed_window=window))
        seen = []
        for t, frame in frames:
            humans.update({1: frame}, stamp=t, now=t)
            seen.append(humans.bodies[0].speed)
        speeds[window] = np.median(seen[10:])
        # the frames kept for the speed cover the window, no more
        assert len(humans.bodies[0].history) <= max(1, round(window * 30) + 1)
    # 1.5 cm per coordinate and frame at 30 Hz: the cap (2 m/s) between two frames
    assert speeds[0.0] > 1.5 and speeds[0.2] < 0.4, speeds
    # a body moving at a constant 0.8 m/s reads 0.8 m/s either way
    for window in (0.0, 0.2):
        humans = LiveHumans(LiveHumanOptions(speed_window=window))
        for k in range(20):
            humans.update({1: skel + [0.8 * k / 30.0, 0.0, 0.0]}, stamp=k / 30.0, now=k / 30.0)
        assert humans.bodies[0].speed == pytest.approx(0.8)
    # irregular frames: measured from the newest frame at least 0.2 s old
    humans = LiveHumans(LiveHumanOptions(speed_window=0.2))
    for t, x in ((0.0, 0.0), (0.05, 0.1), (0.3, 0.1), (0.35, 0.1)):
        humans.update({1: skel + [x, 0.0, 0.0]}, stamp=t, now=t)
    assert humans.bodies[0].speed == pytest.approx(0.0)        # from the frame at 0.05 s
    humans.update({1: skel + [0.3, 0.0, 0.0]}, stamp=0.55, now=0.55)
    assert humans.bodies[0].speed == pytest.approx(0.2 / 0.2)  # from the frame at 0.35 s
    with pytest.raises(ConfigError, match='speed_window'):
        LiveHumanOptions(speed_window=-1.0)


def test_query_equals_brute_force_over_the_body_model_links():
    humans = LiveHumans(LiveHumanOptions(separation_distance=0.1, prediction_horizon=0.0))
    skel = standing_person([0.8, 0.2], [0.0, 0.0], target=[0.3, 0.1, 0.4], reach=0.8)
    skel[JOINT_INDEX['knee_left']] = np.nan     # a missing joint: its links are skipped
    humans.update({1: skel}, 0.0, 0.0)
    a, b, r = BodyModel.default().cylinders(skel)
    ok = ~np.isnan(a[0, :, 0])
    assert len(humans.capsules()) == ok.sum() < 24
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.5, -0.8, -0.2], [1.5, 1.0, 1.6], (5, 40, 3))   # 5 configs, 40 spheres
    radii = rng.uniform(0.03, 0.08, 40)
    clearance, margin = humans.query(pts, radii)
    assert clearance.shape == margin.shape == (5,)
    for m in range(5):
        exact = min(_point_segment(pts[m, i], a[0, j], b[0, j]) - r[j] - radii[i]
                    for i in range(40) for j in np.flatnonzero(ok))
        # exact where it matters (within NEAR of the protective distance), a lower bound above
        if exact < 0.5:
            assert clearance[m] == pytest.approx(exact, abs=1e-9)
        else:
            assert clearance[m] <= exact + 1e-9
        assert margin[m] == pytest.approx(clearance[m] - 0.1, abs=1e-9)
    empty = LiveHumans()
    c, m = empty.query(pts, radii)
    assert np.all(c == FAR) and np.all(m == FAR)


def test_bad_inputs_are_clear_errors():
    with pytest.raises(ConfigError, match='separation_distance'):
        LiveHumanOptions(separation_distance=-0.1)
    with pytest.raises(ConfigError, match='staleness_timeout'):
        LiveHumanOptions(staleness_timeout=0.0)
    with pytest.raises(ConfigError, match='prediction_horizon'):
        LiveHumanOptions(prediction_horizon=float('nan'))
    with pytest.raises(SkeletonError, match='32, 3'):
        LiveHumans().update({1: np.zeros((25, 3))}, 0.0, 0.0)


def test_registered_grid_layer_marks_the_inflated_links():
    grid = VoxelGrid(origin=np.array([-0.5, -1.0, -1.0]), shape=(40, 40, 60), resolution=0.05,
                     frame='world')
    humans = LiveHumans(LiveHumanOptions(separation_distance=0.15))
    skel = standing_person([0.5, 0.0, -0.9], [0.0, 0.0])
    humans.update({1: skel}, 0.0, 0.0)
    layer = layer_class('live_human')(LayerSpec('live_human', options={'cost': 3.0}))
    assert layer.rule == 'max'
    ctx = LayerContext(grid)
    with pytest.raises(ConfigError, match='live_humans'):
        ctx.get('live_humans')
    ctx.set('live_humans', humans)
    assert layer.update(ctx) and not layer.update(ctx)           # current until set again
    values, known = layer.values, layer.known
    assert set(np.unique(values)) == {0.0, 3.0} and np.array_equal(values == 3.0, known)
    centres = grid.centers().reshape(-1, 3)
    caps = humans.capsules()
    reach = (segment_distances(centres, caps.a, caps.b) - caps.radius - caps.protective).min(1)
    assert np.array_equal(known.reshape(-1), reach <= 0)
    assert known.sum() > 100
    with pytest.raises(ConfigError, match='cost'):
        layer_class('live_human')(LayerSpec('live_human', options={'cost': 'x'}))


def test_rasterize_windows_equal_every_voxel_measured():
    """Bodies measured in their own boxes: the same voxels as every centre against every link."""
    grid = VoxelGrid(origin=np.array([-1.0, -1.0, -1.0]), shape=(36, 44, 40), resolution=0.05,
                     frame='world')
    humans = LiveHumans(LiveHumanOptions(separation_distance=0.1, prediction_horizon=0.3))
    inside = standing_person([0.2, 0.1, -1.0], [0.0, 0.0], [0.0, 0.0, 0.0], reach=0.7)
    border = standing_person([0.75, -0.9, -1.0], [0.0, 0.0])       # partly outside the grid
    outside = standing_person([5.0, 5.0, -1.0], [0.0, 0.0])        # wholly outside
    inside[JOINT_INDEX['handtip_left']] = inside[JOINT_INDEX['hand_left']]   # a zero-length link
    humans.update({1: inside, 2: border, 3: outside}, 0.0, 0.0)
    humans.update({1: inside + [0.05, 0.0, 0.0], 2: border}, 0.1, 0.1)   # body 1 moves
    assert humans.protective_distance(humans.bodies[0]) > 0.1
    values, known = rasterize(humans, grid, 2.5)
    centres = grid.centers().reshape(-1, 3)
    caps = humans.capsules()
    brute = np.any(segment_distances(centres, caps.a, caps.b)
                   <= (caps.radius + caps.protective)[None], axis=1).reshape(grid.shape)
    assert np.array_equal(known, brute)
    assert known[0].any() or known[:, 0].any()         # the border body is in the map
    assert np.array_equal(values, np.where(brute, 2.5, 0.0))
    assert known.sum() > 1000


def test_rasterize_a_link_to_a_far_away_joint():
    """A joint 1e20 m away (beyond the int64 voxel index): no overflow, the same voxels."""
    grid = VoxelGrid(origin=np.array([-1.0, -1.0, -1.0]), shape=(20, 20, 20), resolution=0.1,
                     frame='world')
    skel = standing_person([0.0, 0.0, -1.0], [1.0, 0.0])
    skel[JOINT_INDEX['handtip_right']] = [1e20, 0.0, 0.0]
    humans = LiveHumans()
    humans.update({1: skel}, 0.0, 0.0)
    with np.errstate(over='raise', invalid='raise'):
        _, known = rasterize(humans, grid, 1.0)
    centres = grid.centers().reshape(-1, 3)
    caps = humans.capsules()
    brute = np.any(segment_distances(centres, caps.a, caps.b)
                   <= (caps.radius + caps.protective)[None], axis=1).reshape(grid.shape)
    assert known.any() and np.array_equal(known, brute)
