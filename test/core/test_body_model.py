"""The 24-link cylinder body model and its sample points."""

from pathlib import Path

import numpy as np
import pytest

from hacoll_ros.core.human.body_model import DEFAULT_RADII, LINK_NAMES, BodyModel, BodyModelOptions
from hacoll_ros.core.errors import ConfigError, SkeletonError
from hacoll_ros.core.human.skeleton import JOINT_INDEX, get_profile, neutral_skeleton

REPO = Path(__file__).resolve().parents[2]


def point_segment_distance(p, a, b):
    d = b - a
    t = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - a - t[:, None] * d, axis=1), t


def test_24_links_between_canonical_joints():
    bm = BodyModel.default()
    assert bm.num_links == 24 == len(LINK_NAMES) == len(set(LINK_NAMES))
    for ln in bm.links:
        assert 0 <= ln.joint_a < 32 and 0 <= ln.joint_b < 32 and ln.joint_a != ln.joint_b
        assert ln.radius == DEFAULT_RADII[ln.name]
    names = {ln.name: ln for ln in bm.links}
    assert names['thigh_left'].joint_a == JOINT_INDEX['hip_left']
    assert names['thigh_left'].joint_b == JOINT_INDEX['knee_left']


def test_bundled_config_loads_and_matches_defaults():
    cfg = BodyModel.load(REPO / 'config' / 'body_model.yaml')
    default = BodyModel.default()
    assert cfg.num_points == default.num_points
    assert np.array_equal(cfg.radii, default.radii)


def test_sample_points_lie_on_axis_or_surface_of_their_link():
    bm = BodyModel(BodyModelOptions(points_per_metre=30, radial_layers=2))
    skel = neutral_skeleton([0.2, -0.1, 0.5], yaw=0.7)
    pts = bm.sample_points(skel)
    assert pts.shape == (1, bm.num_points, 3) and np.all(np.isfinite(pts))
    a, b, r = bm.cylinders(skel)
    for n, sl in enumerate(bm.link_slices):
        dist, t = point_segment_distance(pts[0, sl], a[0, n], b[0, n])
        # axis points at 0, rings at r/2 and r, all within the segment's extent
        rel = dist / r[n]
        assert np.all(np.isclose(rel, 0.0, atol=1e-9) | np.isclose(rel, 0.5)
                      | np.isclose(rel, 1.0)), bm.links[n].name
        assert np.any(np.isclose(rel, 1.0))
        assert t.min() == pytest.approx(0.0, abs=1e-9) and t.max() == pytest.approx(1.0)


def test_sampling_density_from_options():
    coarse = BodyModel(BodyModelOptions(points_per_metre=10))
    fine = BodyModel(BodyModelOptions(points_per_metre=40))
    assert fine.num_points > 3 * coarse.num_points
    thick = BodyModel(BodyModelOptions(radii={'chest': 0.3}))
    assert thick.num_points > BodyModel().num_points


def test_batch_equals_loop():
    bm = BodyModel()
    rng = np.random.default_rng(0)
    frames = np.stack([neutral_skeleton(rng.normal(size=3), rng.uniform(-3, 3))
                       for _ in range(5)])
    batch = bm.sample_points(frames)
    for f in range(5):
        assert np.array_equal(batch[f], bm.sample_points(frames[f])[0])


def test_missing_joints_give_nan_links_and_fallbacks():
    bm = BodyModel()
    k2 = get_profile('kinect_v2')
    skel = neutral_skeleton()
    skel[~k2.canonical_mask] = np.nan          # a Kinect v2 skeleton: no clavicles
    pts = bm.sample_points(skel)[0]
    a, b, _ = bm.cylinders(skel)
    names = [ln.name for ln in bm.links]
    clav = names.index('clavicle_left')
    assert np.all(np.isnan(pts[bm.link_slices[clav]]))
    sh = names.index('shoulder_left')           # falls back to spine_chest -> shoulder
    np.testing.assert_allclose(a[0, sh], skel[JOINT_INDEX['spine_chest']])
    assert np.all(np.isfinite(pts[bm.link_slices[sh]]))
    on = get_profile('openni')
    skel = neutral_skeleton()
    skel[~on.canonical_mask] = np.nan
    a, b, _ = bm.cylinders(skel)
    fa = names.index('forearm_left')             # OpenNI: no wrist, ends at the hand
    np.testing.assert_allclose(b[0, fa], skel[JOINT_INDEX['hand_left']])
    assert np.isnan(a[0, names.index('abdomen')]).all()


def test_degenerate_zero_length_link_is_finite():
    bm = BodyModel()
    skel = neutral_skeleton()
    skel[JOINT_INDEX['handtip_left']] = skel[JOINT_INDEX['hand_left']]
    assert np.all(np.isfinite(bm.sample_points(skel)))


def test_options_and_config_validated():
    with pytest.raises(ConfigError, match='unknown links'):
        BodyModelOptions(radii={'tail': 0.1})
    with pytest.raises(ConfigError):
        BodyModelOptions(radii={'chest': -0.1})
    with pytest.raises(ConfigError):
        BodyModelOptions(points_per_metre=0)
    with pytest.raises(ConfigError, match='unknown body model keys'):
        BodyModel.from_config({'density': 3})
    with pytest.raises(SkeletonError):
        BodyModel().sample_points(np.zeros((2, 25, 3)))
    with pytest.raises(ConfigError):
        BodyModel.load('/nonexistent/body.yaml')
