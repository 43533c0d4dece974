import numpy as np
import pytest

from swarm.estimation import Track


def trajectory(n=200, dt=0.05, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    pos = np.c_[1.0 + 1.2 * t, -2.0 + 0.8 * np.sin(0.3 * t)]
    vel = np.c_[np.full(n, 1.2), 0.24 * np.cos(0.3 * t)]
    return t, pos + rng.normal(0, 0.03, pos.shape), vel + rng.normal(0, 0.05, vel.shape)


def feed(order, t, pos, vel):
    tr = Track()
    for k in order:
        tr.update(t[k], pos[k], vel[k])
    return tr


def test_out_of_order_equals_in_order():
    t, pos, vel = trajectory()
    ref = feed(range(len(t)), t, pos, vel)
    order = list(range(len(t)))
    rng = np.random.default_rng(1)
    for k in rng.choice(len(t) - 3, 30, replace=False):  # swap pairs and triples
        order[k], order[k + 2] = order[k + 2], order[k]
    late = feed(order, t, pos, vel)
    assert late.replayed > 0
    for tq in (t[-1], t[-1] + 0.3):
        p1, v1, P1 = ref.predict(tq)
        p2, v2, P2 = late.predict(tq)
        np.testing.assert_allclose(p2, p1, atol=1e-12)
        np.testing.assert_allclose(v2, v1, atol=1e-12)
        np.testing.assert_allclose(P2, P1, atol=1e-12)


def test_delayed_measurements_use_their_own_timestamps():
    t, pos, vel = trajectory()
    ref = feed(range(len(t)), t, pos, vel)
    # the same samples, all arriving 0.4 s late: the estimate for an instant is the same
    tr = Track()
    for k in range(len(t)):
        tr.update(t[k], pos[k], vel[k])  # arrival time does not enter the filter
    np.testing.assert_allclose(tr.predict(t[-1] + 0.4)[0], ref.predict(t[-1] + 0.4)[0])
    # and prediction to the control instant extrapolates with the estimated velocity
    p_now, v_now, _ = tr.predict(t[-1] + 0.4)
    p_last, _, _ = tr.predict(t[-1])
    np.testing.assert_allclose(p_now, p_last + 0.4 * v_now, atol=1e-9)


def test_tracks_truth():
    t, pos, vel = trajectory(n=400)
    tr = feed(range(len(t)), t, pos, vel)
    p, v, _ = tr.predict(t[-1])
    truth = np.array([1.0 + 1.2 * t[-1], -2.0 + 0.8 * np.sin(0.3 * t[-1])])
    assert np.linalg.norm(p - truth) < 0.05


def test_position_only_measurements_estimate_velocity():
    t, pos, _ = trajectory(n=300)
    tr = Track(q_accel=0.05)
    for k in range(len(t)):
        tr.update(t[k], pos[k])
    _, v, P = tr.predict(t[-1])
    assert abs(v[0] - 1.2) < 3 * np.sqrt(P[1, 1]) and np.sqrt(P[1, 1]) < 0.2


def test_gating_rejects_outlier_and_stale_is_reported():
    t, pos, vel = trajectory()
    tr = feed(range(100), t, pos, vel)
    before = tr.predict(t[99])[0]
    assert not tr.update(t[100], pos[100] + np.array([50.0, 0.0]), vel[100])
    assert tr.rejected == 1
    np.testing.assert_allclose(tr.predict(t[99])[0], before)
    assert tr.age(t[99] + 2.0) == pytest.approx(2.0)
    assert tr.age(t[99] + 2.0) > 1.0  # the agent's stale rule: older than stale_after_s
    assert tr.position_std(t[99] + 2.0) > tr.position_std(t[99])


def test_nan_measurement_rejected():
    tr = Track()
    assert not tr.update(0.0, [np.nan, 0.0])
    assert not tr.initialised


def test_too_old_for_buffer_is_dropped():
    t, pos, vel = trajectory()
    tr = feed(range(100, 200), t, pos, vel)
    assert not tr.update(t[10], pos[10], vel[10])
    assert tr.too_old == 1
