"""Trajectory execution with the JTC rules (hacoll_ros.core.execution.jtc_execution)."""

import numpy as np
import pytest

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.execution.jtc_execution import (ExecutionOptions, JointTrajectoryData, Spline,
                                                     START_MISMATCH, TrajectoryExecutor,
                                                     TrajectoryRejected)

S = 1_000_000_000    # ns per s


def _knots(rng, M=5, dof=3):
    times = np.cumsum(rng.uniform(0.3, 1.0, M)) - 0.3
    times[0] = 0.0
    return (times, rng.uniform(-1, 1, (M, dof)), rng.uniform(-1, 1, (M, dof)),
            rng.uniform(-2, 2, (M, dof)))


def _numeric(spline, t, h=1e-6):
    p1, v1, _ = spline.sample(t + h)
    p0, v0, _ = spline.sample(t - h)
    return (p1 - p0) / (2 * h), (v1 - v0) / (2 * h)


def test_quintic_matches_positions_velocities_accelerations_at_the_knots():
    times, pos, vel, acc = _knots(np.random.default_rng(1))
    sp = Spline(times, pos, vel, acc)
    assert sp.kinds == ('quintic',) * 4
    for i, t in enumerate(times):
        # from the right at every knot but the last (held there), from the left at the last
        at = t if i < len(times) - 1 else t - 1e-9
        p, v, a = sp.sample(at)
        np.testing.assert_allclose(p, pos[i], atol=1e-6)
        if i < len(times) - 1:
            np.testing.assert_allclose(v, vel[i], atol=1e-6)
            np.testing.assert_allclose(a, acc[i], atol=1e-6)
    # and from the left at the inner knots: continuous in p, v and a
    for i in range(1, len(times) - 1):
        p, v, a = sp.sample(times[i] - 1e-9)
        np.testing.assert_allclose(p, pos[i], atol=1e-6)
        np.testing.assert_allclose(v, vel[i], atol=1e-5)
        np.testing.assert_allclose(a, acc[i], atol=1e-4)


def test_cubic_matches_positions_and_velocities_and_linear_positions_only():
    times, pos, vel, _acc = _knots(np.random.default_rng(2))
    cubic = Spline(times, pos, vel)
    linear = Spline(times, pos)
    assert cubic.kinds == ('cubic',) * 4 and linear.kinds == ('linear',) * 4
    for i in range(1, len(times) - 1):
        for side in (-1e-9, 0.0):
            np.testing.assert_allclose(cubic.sample(times[i] + side)[0], pos[i], atol=1e-6)
            np.testing.assert_allclose(cubic.sample(times[i] + side)[1], vel[i], atol=1e-5)
            np.testing.assert_allclose(linear.sample(times[i] + side)[0], pos[i], atol=1e-6)
    # linear: constant velocity per segment, the slope of the chord; acceleration zero
    mid = 0.5 * (times[1] + times[2])
    np.testing.assert_allclose(linear.sample(mid)[1], (pos[2] - pos[1]) / (times[2] - times[1]))
    np.testing.assert_allclose(linear.sample(mid)[2], 0.0)


def test_the_segment_kind_follows_the_fields_of_both_of_its_points():
    times, pos, vel, acc = _knots(np.random.default_rng(3), M=4)
    vel[2] = np.nan                     # point 2 has positions only
    acc[1] = np.nan                     # point 1 has positions and velocities
    assert Spline(times, pos, vel, acc).kinds == ('cubic', 'linear', 'linear')


def test_sampled_velocity_and_acceleration_are_the_derivatives_of_the_position():
    times, pos, vel, acc = _knots(np.random.default_rng(4))
    for sp in (Spline(times, pos, vel, acc), Spline(times, pos, vel)):
        for t in np.linspace(0.05, times[-1] - 0.05, 23):
            dv, da = _numeric(sp, t)
            _p, v, a = sp.sample(t)
            np.testing.assert_allclose(v, dv, atol=1e-4)
            np.testing.assert_allclose(a, da, atol=1e-3)


def test_batched_sampling_equals_the_loop():
    times, pos, vel, acc = _knots(np.random.default_rng(5))
    sp = Spline(times, pos, vel, acc)
    ts = np.linspace(-0.5, times[-1] + 0.5, 41)
    P, V, A = sp.sample(ts)
    for k, t in enumerate(ts):
        p, v, a = sp.sample(t)
        np.testing.assert_allclose(P[k], p)
        np.testing.assert_allclose(V[k], v)
        np.testing.assert_allclose(A[k], a)


def test_the_spline_is_the_one_the_validator_checks():
    """check_jtc_trajectory samples the same polynomials the executor runs."""
    from hacoll_ros.ros.trajectory_conversions import _interpolated_derivatives
    times, pos, vel, acc = _knots(np.random.default_rng(6))
    sp = Spline(times, pos, vel, acc)
    v_check, a_check = _interpolated_derivatives(times, pos, vel, acc, 9)
    for seg in range(len(times) - 1):
        ts = np.linspace(times[seg], times[seg + 1], 9)[1:-1]
        _p, v, a = sp.sample(ts)
        np.testing.assert_allclose(v, v_check[seg, 1:-1], atol=1e-9)
        np.testing.assert_allclose(a, a_check[seg, 1:-1], atol=1e-9)


# -- executor --------------------------------------------------------------------------------
def _run(ex, t0_ns, t1_ns, scaling=1.0, dt_ns=S // 125):
    """Advance ``ex`` from t0 to t1 in publish_rate steps; return times (s) and positions."""
    ts, qs, events = [], [], []
    for t in range(t0_ns, t1_ns + 1, dt_ns):
        events += ex.advance(t, scaling)
        ts.append(t * 1e-9)
        qs.append(ex.positions)
    return np.array(ts), np.array(qs), events


def _move(q0, q1, T=1.0, M=11):
    """A rest-to-rest quintic trajectory q0 -> q1 in T s (M points, zero end velocity)."""
    s = np.linspace(0, 1, M)
    blend = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    dblend = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T
    ddblend = (60 * s - 180 * s ** 2 + 120 * s ** 3) / T ** 2
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    d = q1 - q0
    return s * T, q0 + blend[:, None] * d, dblend[:, None] * d, ddblend[:, None] * d


def test_executes_to_the_last_point_and_holds_there():
    ex = TrajectoryExecutor([0.0, 0.0], ExecutionOptions(), now_ns=0)
    ex.accept(ex.prepare(JointTrajectoryData(*_move([0, 0], [1.0, -0.5])), 0))
    ts, qs, events = _run(ex, 0, 2 * S)
    assert events.count('completed') == 1
    np.testing.assert_allclose(qs[-1], [1.0, -0.5], atol=1e-9)
    np.testing.assert_allclose(ex.velocities, 0.0)
    assert ex.goal['state'] == 'succeeded' and ex.counts['completed'] == 1
    # reached at 1 s, not before
    assert np.all(np.abs(qs[ts < 0.95][:, 0] - 1.0) > 1e-4)


def test_speed_scaling_one_half_takes_twice_as_long():
    done = {}
    for scaling in (1.0, 0.5):
        ex = TrajectoryExecutor([0.0], ExecutionOptions(), now_ns=0)
        ex.accept(ex.prepare(JointTrajectoryData(*_move([0], [1.0], T=2.0)), 0))
        ts, qs, _events = _run(ex, 0, 6 * S, scaling=scaling)
        done[scaling] = ts[np.argmax(np.abs(qs[:, 0] - 1.0) < 1e-9)]
        # the reported velocity is the wall-time one: its peak scales with the slider
        ex2 = TrajectoryExecutor([0.0], ExecutionOptions(), now_ns=0)
        ex2.accept(ex2.prepare(JointTrajectoryData(*_move([0], [1.0], T=2.0)), 0))
        ex2.advance(int(1.0 / scaling * S), scaling)
        assert ex2.velocities[0] == pytest.approx(scaling * 15 / 8 / 2.0, rel=1e-6)
    assert done[0.5] == pytest.approx(2 * done[1.0], abs=0.02)


def test_speed_scaling_zero_pauses():
    ex = TrajectoryExecutor([0.0], ExecutionOptions(), now_ns=0)
    ex.accept(ex.prepare(JointTrajectoryData(*_move([0], [1.0])), 0))
    ex.advance(S // 2, 1.0)
    q = ex.positions
    ex.advance(3 * S, 0.0)
    np.testing.assert_allclose(ex.positions, q)
    assert ex.goal['state'] == 'executing'


def test_a_first_point_in_the_future_starts_from_the_current_state():
    """time_from_start > 0 at the first point: the controller interpolates from the state."""
    ex = TrajectoryExecutor([0.0], ExecutionOptions(), now_ns=0)
    data = JointTrajectoryData([0.5, 1.0], [[0.4], [1.0]], [[0.8], [0.0]], [[0.0], [0.0]])
    prepared = ex.prepare(data, 0)
    assert prepared.prepended and prepared.spline.kinds == ('quintic', 'quintic')
    ex.accept(prepared)
    ts, qs, _ = _run(ex, 0, 2 * S)
    assert qs[0, 0] == pytest.approx(0.0, abs=1e-3)
    assert np.max(np.abs(np.diff(qs[:, 0]))) < 0.03        # no jump at 125 Hz
    np.testing.assert_allclose(qs[-1], [1.0])


def test_replacement_mid_motion_is_continuous():
    ex = TrajectoryExecutor([0.0, 0.0], ExecutionOptions(), now_ns=0)
    ex.accept(ex.prepare(JointTrajectoryData(*_move([0, 0], [1.0, 1.0], T=2.0)), 0))
    _ts, q_a, _ = _run(ex, 0, S)
    q_now, v_now = ex.positions, ex.velocities
    assert np.all(np.abs(v_now) > 0.1)                      # really moving
    # stamp 0, first point 0.3 s ahead: from the current state on, to a new goal
    times, pos, vel, acc = _move(q_now, [-0.5, 0.5], T=1.5)
    ex.accept(ex.prepare(JointTrajectoryData(times[1:] + 0.3, pos[1:], vel[1:], acc[1:]), S))
    assert ex.counts['replaced'] == 1
    _ts, q_b, events = _run(ex, S + S // 125, 4 * S)
    assert 'completed' in events and ex.counts['completed'] == 1
    steps = np.abs(np.diff(np.vstack([q_a, q_b]), axis=0))
    assert steps.max() < 2.0 * np.abs(v_now).max() / 125 + 1e-3   # no jump in position
    np.testing.assert_allclose(ex.positions, [-0.5, 0.5])


def test_a_trajectory_far_from_the_current_state_is_rejected_and_the_motion_goes_on():
    ex = TrajectoryExecutor([0.0, 0.0], ExecutionOptions(start_tolerance=0.05), now_ns=0)
    ex.accept(ex.prepare(JointTrajectoryData(*_move([0, 0], [1.0, 1.0])), 0))
    ex.advance(S // 2, 1.0)
    far = JointTrajectoryData(*_move([0.0, 0.0], [0.0, 0.0]))    # starts at 0, the arm at ~0.5
    with pytest.raises(TrajectoryRejected) as info:
        ex.prepare(far, S // 2)
    assert info.value.reason == START_MISMATCH and 'start_tolerance' in str(info.value)
    close = JointTrajectoryData(*_move(ex.positions + 0.01, [0.2, 0.2]))
    assert not ex.prepare(close, S // 2).prepended
    ex.advance(2 * S, 1.0)
    np.testing.assert_allclose(ex.positions, [1.0, 1.0])     # the first motion completed
    assert ex.goal['id'] == 1 and ex.goal['state'] == 'succeeded'


def test_a_future_stamp_takes_over_then_and_the_running_motion_goes_on_until_then():
    ex = TrajectoryExecutor([0.0], ExecutionOptions(), now_ns=0)
    ex.accept(ex.prepare(JointTrajectoryData(*_move([0], [1.0], T=2.0)), 0))
    ex.advance(S // 2, 1.0)
    start = int(1.2 * S)
    q_then = ex.predicted_state(start)[0]
    times, pos, vel, acc = _move(q_then, [0.0], T=1.0)
    vel[0] = ex.predicted_state(start)[1]
    ex.accept(ex.prepare(JointTrajectoryData(times, pos, vel, acc, start_ns=start), S // 2))
    assert ex.goal['state'] == 'pending'
    ex.advance(S, 1.0)
    assert ex.positions[0] == pytest.approx(0.5)        # the old motion, half-way at 1 s
    assert ex.goal['state'] == 'pending'
    events = ex.advance(int(1.3 * S), 1.0)
    assert 'started' in events and ex.goal['state'] == 'executing'
    assert ex.counts['replaced'] == 1
    ex.advance(4 * S, 1.0)
    np.testing.assert_allclose(ex.positions, [0.0], atol=1e-9)


def test_points_in_the_past_are_dropped():
    ex = TrajectoryExecutor([0.0], ExecutionOptions(), now_ns=10 * S)
    times, pos, vel, acc = _move([0.0], [1.0], T=2.0, M=21)
    # stamped 5 ms ago: the controller starts 5 ms into it (close to the state: accepted)
    prepared = ex.prepare(JointTrajectoryData(times, pos, vel, acc, start_ns=10 * S - 5_000_000),
                          10 * S)
    assert prepared.tau0 == pytest.approx(0.005)
    # stamped 1 s ago: the commanded position is half-way, far from the state: refused
    with pytest.raises(TrajectoryRejected) as info:
        ex.prepare(JointTrajectoryData(times, pos, vel, acc, start_ns=9 * S), 10 * S)
    assert info.value.reason == START_MISMATCH
    # ended before now: in_past
    with pytest.raises(TrajectoryRejected) as info:
        ex.prepare(JointTrajectoryData(times, pos, vel, acc, start_ns=7 * S), 10 * S)
    assert info.value.reason == 'in_past'


def test_stop_holds_the_current_position():
    ex = TrajectoryExecutor([0.0], ExecutionOptions(), now_ns=0)
    ex.accept(ex.prepare(JointTrajectoryData(*_move([0], [1.0])), 0))
    ex.advance(S // 2, 1.0)
    q = ex.positions
    ex.stop()
    ex.advance(3 * S, 1.0)
    np.testing.assert_allclose(ex.positions, q)
    np.testing.assert_allclose(ex.velocities, 0.0)
    assert ex.goal['state'] == 'stopped' and ex.counts['stops'] == 1
    assert ex.counts['completed'] == 0


def test_bad_input_is_a_clear_error():
    with pytest.raises(ConfigError):
        JointTrajectoryData([0.0, 0.0], [[0.0], [1.0]])             # not increasing
    with pytest.raises(ConfigError):
        JointTrajectoryData([0.0, 1.0], [[0.0], [np.nan]])
    with pytest.raises(ConfigError):
        TrajectoryExecutor([np.nan], ExecutionOptions())
    with pytest.raises(ConfigError):
        ExecutionOptions(start_tolerance=0.0)
    ex = TrajectoryExecutor([0.0], ExecutionOptions())
    with pytest.raises(ConfigError):
        ex.advance(1, 1.5)
    with pytest.raises(TrajectoryRejected):
        ex.prepare(JointTrajectoryData([1.0], [[0.0, 0.0]]), 0)    # two joints for one


def test_a_scheduled_trajectory_is_checked_again_when_it_takes_over():
    """Predicted at 1.0 speed, but the slider went to 0 (paused): the start no longer fits."""
    ex = TrajectoryExecutor([0.0], ExecutionOptions(start_tolerance=0.05), now_ns=0)
    ex.accept(ex.prepare(JointTrajectoryData(*_move([0], [1.0], T=2.0)), 0))
    ex.advance(S // 2, 1.0)
    start = S
    q_then = ex.predicted_state(start)[0]
    times, pos, vel, acc = _move(q_then, [0.0], T=1.0)
    ex.accept(ex.prepare(JointTrajectoryData(times, pos, vel, acc, start_ns=start), S // 2))
    events = ex.advance(int(1.1 * S), 0.0)                  # paused: the arm stayed behind
    assert events == ['rejected'] and ex.counts['rejected'] == {START_MISMATCH: 1}
    assert ex.last_rejection[0] == START_MISMATCH and 'start_tolerance' in ex.last_rejection[1]
    assert ex.goal['id'] == 1 and ex.goal['state'] == 'executing'   # the running one
    ex.advance(4 * S, 1.0)                                   # the first motion goes on
    np.testing.assert_allclose(ex.positions, [1.0])
    assert ex.counts['completed'] == 1 and ex.counts['replaced'] == 0
    assert ex.goal['id'] == 1 and ex.goal['state'] == 'succeeded'


def _loop_coefficients(sp):
    """The per-segment coefficients as the loop before the vectorization computed them."""
    out = np.zeros((len(sp.kinds), 6, sp.positions.shape[1]))
    for i, kind in enumerate(sp.kinds):
        T = sp.times[i + 1] - sp.times[i]
        p0, p1 = sp.positions[i], sp.positions[i + 1]
        c = out[i]
        c[0] = p0
        if kind == 'linear':
            c[1] = p1 - p0
            continue
        v0, v1 = sp.velocities[i] * T, sp.velocities[i + 1] * T
        if kind == 'cubic':
            c[1], c[2], c[3] = v0, 3 * (p1 - p0) - 2 * v0 - v1, 2 * (p0 - p1) + v0 + v1
            continue
        a0, a1 = sp.accelerations[i] * T ** 2, sp.accelerations[i + 1] * T ** 2
        c[1], c[2] = v0, 0.5 * a0
        c[3] = 10 * (p1 - p0) - 6 * v0 - 4 * v1 - 1.5 * a0 + 0.5 * a1
        c[4] = -15 * (p1 - p0) + 8 * v0 + 7 * v1 + 1.5 * a0 - a1
        c[5] = 6 * (p1 - p0) - 3 * v0 - 3 * v1 - 0.5 * a0 + 0.5 * a1
    return out


def test_spline_coefficients_of_mixed_segments_equal_the_loop():
    rng = np.random.default_rng(3)
    M, dof = 40, 3
    times = np.cumsum(rng.uniform(0.05, 0.5, M))
    pos = rng.normal(size=(M, dof))
    vel = rng.normal(size=(M, dof))
    acc = rng.normal(size=(M, dof))
    vel[rng.random(M) < 0.3] = np.nan          # linear segments around these knots
    acc[rng.random(M) < 0.4] = np.nan          # cubic ones
    sp = Spline(times, pos, vel, acc)
    assert {'linear', 'cubic', 'quintic'} <= set(sp.kinds)
    np.testing.assert_allclose(sp._coeffs, _loop_coefficients(sp), rtol=0, atol=1e-12)
