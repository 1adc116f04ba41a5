"""The numpy TOPP-RA for box constraints against the toppra library and the constraints."""

import numpy as np
import pytest

from hacoll_ros.core.planning import topp_box
from hacoll_ros.core.planning.timing import ToppraProblem

VMAX = np.full(6, np.pi)
AMAX = np.full(6, 5.0)


def _path(rng, kind, n=30):
    t = np.linspace(0.0, 1.0, n)[:, None]
    if kind == 'walk':
        return np.cumsum(rng.normal(0.0, 0.15, (n, 6)), axis=0)
    if kind == 'random':
        return rng.uniform(-1.0, 1.0, (n, 6))
    a, b = rng.uniform(-2.0, 2.0, (2, 6))
    return a + (b - a) * t + 0.3 * np.sin(np.pi * t * rng.integers(1, 4)) * rng.normal(size=6)


def _check_discrete_limits(problem, prof, vmax, amax, scale=None, bound=None):
    """Every gridpoint's velocity and each stage's acceleration (at both ends) within limits."""
    s = problem.gridpoints
    qs, qss = problem.path(s, 1), problem.path(s, 2)
    x = prof.sd ** 2
    assert np.all(prof.sd[[0, -1]] == 0.0)
    assert np.all(np.abs(qs) * prof.sd[:, None] <= vmax * (1 + 1e-9) + 1e-12)
    if bound is not None:
        assert np.all(prof.sd <= bound * (1 + 1e-9) + 1e-12)
    f = np.ones_like(qs) if scale is None else np.broadcast_to(
        scale if np.ndim(scale) == 2 else np.asarray(scale)[:, None], qs.shape)
    u = prof.sdd[:, None]
    for at, xs in ((slice(None, -1), x[:-1]), (slice(1, None), x[1:])):
        acc = qs[at] * u + qss[at] * xs[:, None]
        assert np.all(np.abs(acc) <= amax * f[at] * (1 + 1e-7) + 1e-9)
    # consistent kinematics: x_{i+1} = x_i + 2 delta u_i
    assert np.allclose(x[1:], x[:-1] + 2 * np.diff(s) * prof.sdd, atol=1e-9)


@pytest.mark.parametrize('kind', ['smooth', 'walk', 'random'])
def test_the_optimum_is_the_librarys_and_within_the_limits(kind):
    rng = np.random.default_rng({'smooth': 0, 'walk': 1, 'random': 2}[kind])
    for k in range(12):
        wp = _path(rng, kind, int(rng.integers(4, 40)))
        grid = int(rng.choice([20, 60, 100]))
        ours = ToppraProblem(wp, VMAX, AMAX, grid)
        lib = ToppraProblem(wp, VMAX, AMAX, grid, backend='toppra')
        prof, times = ours.solve()
        ref, _ = lib.solve()
        assert ref is not None
        if prof is None:
            # a stage at rest at both ends (a stop forced right before the end): the library
            # "solves" it at a crawl; ours says there is no profile
            assert ref.duration > 20.0, ref.duration
            continue
        # the same discretized problem: the same optimum, up to the library's solver tolerance
        assert prof.duration == pytest.approx(ref.duration, rel=2e-3)
        _check_discrete_limits(ours, prof, VMAX, AMAX)
        assert np.array_equal(times, prof.times)
        t = np.linspace(0.0, prof.duration, 25)
        assert np.allclose(prof(t[[0, -1]]), wp[[0, -1]], atol=1e-9)   # rest to rest
        assert np.allclose(prof(t[[0, -1]], 1), 0.0, atol=1e-9)


def test_scaled_accelerations_and_a_speed_bound_hold_and_match_the_library():
    rng = np.random.default_rng(3)
    wp = _path(rng, 'smooth')

    def bound(q, dq):
        return np.full(len(q), 0.6) / np.maximum(np.linalg.norm(dq, axis=1), 1e-9) * \
            np.linalg.norm(dq, axis=1)      # sdot <= 0.6 (any callable of q, q')

    ours = ToppraProblem(wp, VMAX, AMAX, 60, speed_bound=bound)
    lib = ToppraProblem(wp, VMAX, AMAX, 60, speed_bound=bound, backend='toppra')
    scale = rng.uniform(0.3, 1.0, (len(ours.gridpoints), 6))
    prof, _ = ours.solve(scale)
    ref, _ = lib.solve(scale)
    assert prof.duration == pytest.approx(ref.duration, rel=2e-3)
    _check_discrete_limits(ours, prof, VMAX, AMAX, scale=scale, bound=ours.bound)
    # slower than without them
    assert prof.duration > ToppraProblem(wp, VMAX, AMAX, 60).solve()[0].duration * 1.05
    per_point = rng.uniform(0.3, 1.0, len(ours.gridpoints))
    prof1, _ = ours.solve(per_point)
    _check_discrete_limits(ours, prof1, VMAX, AMAX, scale=per_point, bound=ours.bound)


def test_a_joint_at_rest_along_the_path_and_a_single_joint_motion():
    # joints whose derivative along s is exactly 0 give rows without u: no NaN, the limits hold
    wp = np.zeros((10, 6))
    wp[:, 2] = np.linspace(0.0, 1.5, 10)
    ours = ToppraProblem(wp, VMAX, AMAX, 40)
    prof, _ = ours.solve()
    _check_discrete_limits(ours, prof, VMAX, AMAX)
    # a straight one-joint line: bang-bang, duration of the triangular / trapezoid profile
    d, v, a = 1.5, np.pi, 5.0
    ideal = 2 * np.sqrt(d / a) if d < v * v / a else d / v + v / a
    assert prof.duration == pytest.approx(ideal, rel=2e-2)
    assert np.all(np.isfinite(prof(np.linspace(0, prof.duration, 50), 2)))


def test_degenerate_gridpoints_give_no_profile():
    def path(s, order):
        return np.zeros((len(s), 2))
    assert topp_box.solve(path, np.array([0.0]), np.ones(2), np.ones(2)) is None
    assert topp_box.solve(path, np.array([0.0, 0.0, 1.0]), np.ones(2), np.ones(2)) is None


def test_unknown_backend_is_refused():
    from hacoll_ros.core.errors import ConfigError
    with pytest.raises(ConfigError, match='backend'):
        ToppraProblem(np.eye(3, 6), VMAX, AMAX, backend='cvx')


def test_a_stop_forced_before_the_end_falls_back_to_spline_scaling_within_the_limits():
    # the random walk of seed 1 whose last stage starts at rest (a sharp bend right before
    # the goal): no constant-acceleration profile; time_parameterize uses spline scaling
    from hacoll_ros.core.planning.timing import TimingOptions, check_limits, time_parameterize
    rng = np.random.default_rng(1)
    found = None
    for _ in range(12):
        wp = _path(rng, 'walk', int(rng.integers(4, 40)))
        grid = int(rng.choice([20, 60, 100]))
        if ToppraProblem(wp, VMAX, AMAX, grid).solve()[0] is None:
            found = wp
            break
    assert found is not None
    opts = TimingOptions(grid_points=grid)
    traj = time_parameterize(found, opts)
    v, a = check_limits(traj, opts)
    assert v <= 1 + 1e-6 and a <= 1 + 1e-6
    assert traj.duration < 20.0
