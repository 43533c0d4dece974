"""The batched CV Kalman tracks: against filterpy, out of sequence, gating, batching."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.core import estimation as est


def trajectory(n=200, dt=0.05, seed=0, jitter=0.0):
    rng = np.random.default_rng(seed)
    t = np.cumsum(np.full(n, dt) + rng.uniform(0, jitter, n)) if jitter else np.arange(n) * dt
    pos = np.c_[1.0 + 1.2 * t, -2.0 + 0.8 * np.sin(0.3 * t)]
    vel = np.c_[np.full(n, 1.2), 0.24 * np.cos(0.3 * t)]
    return t, pos + rng.normal(0, 0.03, pos.shape), vel + rng.normal(0, 0.05, vel.shape)


def z_of(pos, vel=None):
    vel = np.full_like(pos, np.nan) if vel is None else vel
    return np.stack([pos, vel], axis=-1)  # (axis, p/v)


def one_track(**kw) -> est.Tracks:
    p = dict(q=1.0, r_pos=0.05, r_vel=0.1, init_vel_std=3.0) | kw
    return est.make_tracks(*(np.array([p[k]]) for k in ("q", "r_pos", "r_vel", "init_vel_std")))


def feed(tr, k, t, pos, vel=None):
    z = z_of(pos, vel)[None]
    tr.add(np.array([k]), np.array([t]), z, np.array([vel is not None]))


def filterpy_reference(t, pos, vel, q, r_pos, r_vel, init_vel_std):
    """The same model on filterpy's 4-state KalmanFilter ([x, vx, y, vy], Joseph form)."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=4, dim_z=4 if vel is not None else 2)
    if vel is not None:
        kf.H = np.eye(4)
        kf.R = np.diag([r_pos**2, r_vel**2] * 2)
        kf.x = np.array([pos[0, 0], vel[0, 0], pos[0, 1], vel[0, 1]])
        kf.P = np.diag([r_pos**2, r_vel**2] * 2)
    else:
        kf.H = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
        kf.R = np.eye(2) * r_pos**2
        kf.x = np.array([pos[0, 0], 0.0, pos[0, 1], 0.0])
        kf.P = np.diag([r_pos**2, init_vel_std**2] * 2)
    out = []
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1.0]])
        a = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        Q = np.zeros((4, 4))
        Q[:2, :2] = a
        Q[2:, 2:] = a
        kf.predict(F=F, Q=Q)
        z = (np.array([pos[k, 0], vel[k, 0], pos[k, 1], vel[k, 1]]) if vel is not None
             else pos[k])
        kf.update(z)
        out.append((kf.x.copy(), kf.P.copy()))
    return out


@pytest.mark.parametrize("with_vel", [True, False])
def test_equals_filterpy_step_by_step(with_vel):
    t, pos, vel = trajectory(n=120, jitter=0.02, seed=3)
    v = vel if with_vel else None
    tr = one_track(q=0.7)
    ref = filterpy_reference(t, pos, v, 0.7, 0.05, 0.1, 3.0)
    feed(tr, 0, t[0], pos[0], None if v is None else v[0])
    for k in range(1, t.size):
        feed(tr, 0, t[k], pos[k], None if v is None else v[k])
        x_ref, P_ref = ref[k - 1]
        x = tr.x[0]  # [axis, (p, v)]
        np.testing.assert_allclose([x[0, 0], x[0, 1], x[1, 0], x[1, 1]], x_ref, atol=1e-9)
        P = tr.P[0]
        np.testing.assert_allclose([P[0, 0], P[0, 1], P[0, 2]], [P_ref[0, 0], P_ref[0, 1],
                                                                 P_ref[1, 1]], atol=1e-9)
        np.testing.assert_allclose([P[1, 0], P[1, 2]], [P_ref[2, 2], P_ref[3, 3]], atol=1e-9)
    assert tr.rejected[0] == 0 and tr.accepted[0] == t.size


def test_out_of_order_delivery_equals_in_order():
    """Measurements delivered late (a permutation of arrival order, stamps unchanged) give the
    same estimate as the same measurements delivered in time order."""
    t, pos, vel = trajectory()
    ref = one_track()
    for k in range(t.size):
        feed(ref, 0, t[k], pos[k], vel[k])
    order = list(range(t.size))
    rng = np.random.default_rng(1)
    for k in rng.choice(t.size - 3, 30, replace=False):  # some arrive 1-2 messages late
        order[k], order[k + 2] = order[k + 2], order[k]
    assert order != sorted(order)
    late = one_track()
    for k in order:
        feed(late, 0, t[k], pos[k], vel[k])
    assert late.replayed[0] > 0
    for tq in (t[-1], t[-1] + 0.3):
        p1, v1, s1 = ref.estimate(tq)
        p2, v2, s2 = late.estimate(tq)
        np.testing.assert_allclose(p2, p1, atol=1e-12)
        np.testing.assert_allclose(v2, v1, atol=1e-12)
        np.testing.assert_allclose(s2, s1, atol=1e-12)


def test_a_late_message_changes_the_estimate_like_it_should():
    """Dropping the late message instead of replaying it gives a different estimate: the
    replay is doing something."""
    t, pos, vel = trajectory(n=50)
    full, dropped = one_track(), one_track()
    for k in range(t.size):
        if k != 40:
            feed(full, 0, t[k], pos[k], vel[k])
            feed(dropped, 0, t[k], pos[k], vel[k])
    feed(full, 0, t[40], pos[40] + 0.05, vel[40])  # late, and different from the truth
    assert full.replayed[0] == 9
    assert not np.allclose(full.estimate(t[-1])[0], dropped.estimate(t[-1])[0], atol=1e-6)


def test_estimate_extrapolates_with_the_velocity():
    t, pos, vel = trajectory()
    tr = one_track()
    for k in range(t.size):
        feed(tr, 0, t[k], pos[k], vel[k])
    p_now, v_now, s_now = tr.estimate(t[-1] + 0.4)
    p_last, _, s_last = tr.estimate(t[-1])
    np.testing.assert_allclose(p_now, p_last + 0.4 * v_now, atol=1e-9)
    assert s_now[0] > s_last[0]
    assert tr.age(t[-1] + 0.4)[0] == pytest.approx(0.4)


def test_tracks_truth_and_estimates_velocity_from_positions():
    t, pos, _ = trajectory(n=300)
    tr = one_track(q=0.05)
    for k in range(t.size):
        feed(tr, 0, t[k], pos[k])
    p, v, _ = tr.estimate(t[-1])
    truth = np.array([1.0 + 1.2 * t[-1], -2.0 + 0.8 * np.sin(0.3 * t[-1])])
    assert np.linalg.norm(p[0] - truth) < 0.05
    assert abs(v[0, 0] - 1.2) < 0.1


def test_gating_rejects_an_outlier_and_restarts_after_a_real_jump():
    t, pos, vel = trajectory()
    tr = one_track()
    for k in range(100):
        feed(tr, 0, t[k], pos[k], vel[k])
    before = tr.estimate(t[99])[0].copy()
    feed(tr, 0, t[100], pos[100] + [50.0, 0.0], vel[100])
    assert tr.rejected[0] == 1
    np.testing.assert_array_equal(tr.estimate(t[99])[0], before)
    for k in range(101, 104):  # the vehicle really is 50 m away: after 4 in a row, restart
        feed(tr, 0, t[k], pos[k] + [50.0, 0.0], vel[k])
    assert tr.restarts[0] == 1
    assert tr.estimate(t[103])[0][0, 0] == pytest.approx(pos[103, 0] + 50.0, abs=0.01)


def test_nan_and_too_old_measurements_are_dropped_and_counted():
    tr = one_track()
    feed(tr, 0, 0.0, np.array([np.nan, 0.0]))
    assert not tr.initialised[0] and tr.rejected[0] == 1
    t, pos, vel = trajectory()
    for k in range(100, 100 + est.HISTORY + 5):
        feed(tr, 0, t[k], pos[k], vel[k])
    feed(tr, 0, t[10], pos[10], vel[10])
    assert tr.too_old[0] == 1


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.integers(2, 40))
def test_a_track_in_a_batch_is_bit_identical_to_the_track_alone(seed, k):
    rng = np.random.default_rng(seed)
    t, pos, vel = trajectory(n=60, jitter=0.03, seed=seed)
    batch = est.make_tracks(np.full(k, 1.0), np.full(k, 0.05), np.full(k, 0.1), np.full(k, 3.0))
    alone = one_track()
    probe = int(rng.integers(k))
    for j in rng.permutation(t.size):  # arrival order shuffled: replays included
        others = np.arange(k)
        z = np.repeat(z_of(pos[j], vel[j])[None], k, axis=0)
        z[others != probe] += rng.normal(0, 0.05, (k - 1, 2, 2))
        batch.add(others, np.full(k, t[j]), z, np.ones(k, dtype=bool))
        feed(alone, 0, t[j], pos[j], vel[j])
    np.testing.assert_array_equal(batch.x[probe], alone.x[0])
    np.testing.assert_array_equal(batch.P[probe], alone.P[0])
    np.testing.assert_array_equal(batch.estimate(t.max() + 0.1)[0][probe],
                                  alone.estimate(t.max() + 0.1)[0][0])
