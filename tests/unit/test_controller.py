import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.core import controller as ctl

LIMITS = ctl.Limits(max_speed_m_s=3.0, max_turn_rate_rad_s=math.radians(90), dt_s=0.05)

coord = st.one_of(st.floats(-1e4, 1e4), st.sampled_from([0.0, 1e-12, -1e-12, 1e9, -1e9]))
maybe_nan = st.one_of(coord, st.sampled_from([math.nan, math.inf, -math.inf]))


def _controller(paper_model, i):
    m = paper_model
    return ctl.Controller(m.local_view(i), m.d_min, m.d_max, m.scenario.control.mu_m, LIMITS)


def _assert_valid(cmd):
    assert math.isfinite(cmd.v_m_s) and math.isfinite(cmd.w_rad_s)
    assert 0.0 <= cmd.v_m_s <= LIMITS.max_speed_m_s
    assert abs(cmd.w_rad_s) <= LIMITS.max_turn_rate_rad_s
    assert isinstance(cmd.status, ctl.Status) and isinstance(cmd.reason, ctl.Reason)
    if cmd.status == ctl.Status.FALLBACK:
        assert cmd.reason != ctl.Reason.NONE
        # only these fallbacks still move: the best worst-case margin, back inside (rule 12),
        # or back across a triangle's line (rule 13)
        if cmd.reason not in (ctl.Reason.NO_SAFE_SPEED, ctl.Reason.BEYOND_LIMITS,
                              ctl.Reason.MIRRORED):
            assert cmd.v_m_s == 0.0 and cmd.w_rad_s == 0.0


@settings(max_examples=300, deadline=None)
@given(data=st.data(), agent=st.integers(0, 4))
def test_any_finite_or_nan_input_gives_a_valid_command(paper_model, data, agent):
    c = _controller(paper_model, agent)
    k = len(c.view.neighbours)
    p = [data.draw(maybe_nan) for _ in range(2)]
    theta = data.draw(st.one_of(st.floats(-1e3, 1e3), st.just(math.nan)))
    nb = [[data.draw(maybe_nan) for _ in range(2)] for _ in range(k)]
    vn = [[data.draw(maybe_nan) for _ in range(2)] for _ in range(k)]
    p0 = [data.draw(maybe_nan) for _ in range(2)]
    v0 = [data.draw(st.floats(-5, 5)) for _ in range(2)]
    for _ in range(3):  # the funnel memory must not break anything either
        cmd = c.step(p, theta, nb, vn, p0, v0)
        _assert_valid(cmd)
    bad_own = not (all(map(math.isfinite, p)) and math.isfinite(theta))
    if bad_own:
        assert cmd.reason == ctl.Reason.INVALID_OWN_STATE


def test_nan_neighbour_falls_back_with_reason(paper_model):
    c = _controller(paper_model, 2)
    m = paper_model
    nb = m.p_init[[1, 3]].copy()
    nb[1, 0] = math.nan
    cmd = c.step(m.p_init[2], m.theta_init[2], nb, np.zeros((2, 2)), m.target.p_init,
                 m.target.velocity(0.0))
    assert cmd.status == ctl.Status.FALLBACK and cmd.reason == ctl.Reason.INVALID_NEIGHBOUR
    assert cmd.v_m_s == 0.0 and cmd.w_rad_s == 0.0


def test_neighbour_on_top_of_agent(paper_model):
    c = _controller(paper_model, 0)
    m = paper_model
    cmd = c.step(m.p_init[0], 0.3, m.p_init[[0]], np.zeros((1, 2)), m.target.p_init,
                 np.array([1.0, 0.0]))
    _assert_valid(cmd)
    assert cmd.reason == ctl.Reason.COINCIDENT


def test_nominal_inputs_give_nominal_structure(paper_model):
    # at the paper's initial state the law saturates: the command is limited, not a fallback
    m = paper_model
    c = _controller(paper_model, 1)
    cmd = c.step(m.p_init[1], m.theta_init[1], m.p_init[[0, 2]], np.zeros((2, 2)),
                 m.target.p_init, m.target.velocity(0.0))
    _assert_valid(cmd)
    assert cmd.status in (ctl.Status.SATURATED, ctl.Status.FUNNEL_RELAXED)
    assert cmd.saturated


def test_heading_recovery_when_facing_away(paper_model):
    m = paper_model
    c = _controller(paper_model, 0)  # agent 1: far enough from every limit to turn in place
    cmd = c.step(m.p_init[0], m.theta_init[0] + math.pi, m.p_init[[1]], np.zeros((1, 2)),
                 m.target.p_init, m.target.velocity(0.0))
    assert cmd.status == ctl.Status.HEADING_RECOVERY
    assert abs(cmd.w_rad_s) == pytest.approx(LIMITS.max_turn_rate_rad_s)


def test_per_agent_equals_batch(paper_model):
    m = paper_model
    views = [m.local_view(i) for i in range(m.n)]
    b = ctl.BatchController(ctl.make_batch(views, m.d_min, m.d_max, m.scenario.control.mu_m),
                            LIMITS)
    P = np.zeros((b.b.n_vertices, 2))
    Pd = np.zeros_like(P)
    v0 = m.target.velocity(0.0)
    rng = np.random.default_rng(3)
    vel = rng.normal(0, 1, (m.n, 2))
    for i, v in enumerate(views):
        base = int(b.b.self_idx[i])
        P[base] = m.p_init[i]
        for k, j in enumerate(v.neighbours, start=1):
            P[base + k], Pd[base + k] = m.p_init[j], vel[j]
        P[base + len(v.neighbours) + 1] = m.target.p_init
        Pd[base + len(v.neighbours) + 1] = v0
    cmds = b.step_batch(P, Pd, m.theta_init, np.zeros((m.n, 2)))
    for i, v in enumerate(views):
        one = _controller(m, i).step(m.p_init[i], m.theta_init[i], m.p_init[list(v.neighbours)],
                                     vel[list(v.neighbours)], m.target.p_init, v0)
        assert one.v_m_s == pytest.approx(cmds[i].v_m_s, abs=1e-12)
        assert one.w_rad_s == pytest.approx(cmds[i].w_rad_s, abs=1e-12)
        assert one.status == cmds[i].status


def _one_with_others(m, i):
    """Agent i's controller with the vehicles it shares no edge with (rule 10)."""
    others = m.others(i)
    b = ctl.BatchController(ctl.make_batch([m.local_view(i)], m.d_min, m.d_max,
                                           m.scenario.control.mu_m, [len(others)],
                                           m.collision_lo_m), LIMITS)
    v = m.local_view(i)
    P = np.full((b.b.n_vertices, 2), 100.0)  # the others far away unless placed
    Pd = np.zeros_like(P)
    P[0] = m.p_init[i]
    for k, j in enumerate(v.neighbours, start=1):
        P[k] = m.p_init[j]
    t = len(v.neighbours) + 1
    P[t], Pd[t] = m.target.p_init, m.target.velocity(0.0)
    for k in range(len(others)):
        P[t + 1 + k] += 10.0 * k  # distinct, far
    return b, P, Pd, t + 1


@pytest.mark.parametrize("gap", [0.02, 0.3, 1.0])
def test_a_vehicle_without_an_edge_is_not_run_into(paper_model, gap):
    """Rule 10: another vehicle just ahead on the own arc, sharing no edge with the agent:
    the speed leaves it at least its share of the collision distance after the command is held
    for HOLD_PERIODS periods (a late loop) and a stop; far away, or never heard of (NaN), it
    changes nothing."""
    m = paper_model
    i = 0
    theta = np.array([m.theta_init[i]])
    b, P, Pd, first_other = _one_with_others(m, i)
    free = b.step_arrays(P, Pd, theta, np.zeros((1, 2)))
    assert free.v[0] > 0.5  # the law wants to move
    b2, P2, Pd2, _ = _one_with_others(m, i)
    # one period's arc from the own position at the free command, then the gap beyond
    ahead = np.array([math.cos(theta[0]), math.sin(theta[0])])
    d_lo = m.collision_lo_m
    P2[first_other] = P2[0] + ahead * (d_lo + gap)
    near = b2.step_arrays(P2, Pd2, theta, np.zeros((1, 2)))
    assert near.v[0] < free.v[0]
    # held for the whole proof horizon, then a stop at the deceleration limit: outside its share
    assert LIMITS.horizon_s == ctl.HOLD_PERIODS * LIMITS.dt_s == pytest.approx(0.1)
    dt, amax = LIMITS.horizon_s, 3.0
    travel = near.v[0] * dt + near.v[0] ** 2 / (2 * amax)
    keep = (d_lo + gap) - ctl.SAFETY_SHARE * max(gap - ctl.SAFETY_FLOOR_M, 0.0)
    assert (d_lo + gap) - travel >= keep - 0.05  # the arc bends; the filter checks 4 points
    b3, P3, Pd3, _ = _one_with_others(m, i)
    P3[first_other] = np.nan  # never heard of: not avoided, and no fallback either
    unknown = b3.step_arrays(P3, Pd3, theta, np.zeros((1, 2)))
    assert unknown.v[0] == free.v[0] and unknown.status[0] == free.status[0]


@pytest.mark.parametrize("gap", [0.3, 0.6, 1.0, 1.5, 2.0])
def test_follow_speed_is_what_the_filter_allows_behind_a_vehicle(paper_model, gap):
    """``follow_speed`` (what ``swarm check`` judges a formation by) is the filter's own
    limit: behind another vehicle ``gap`` beyond the collision distance, straight ahead, the
    filter picks the fastest candidate of its grid at or below it."""
    m = paper_model
    theta = np.array([m.theta_init[0]])
    b, P, Pd, first_other = _one_with_others(m, 0)
    ahead = np.array([math.cos(theta[0]), math.sin(theta[0])])
    P[first_other] = P[0] + ahead * (m.collision_lo_m + gap)
    near = b.step_arrays(P, Pd, theta, np.zeros((1, 2)))
    top = ctl.follow_speed(gap, LIMITS.max_accel_m_s2, LIMITS.dt_s)
    step = LIMITS.max_speed_m_s / (ctl.N_SPEED_CANDIDATES - 1)  # the candidates' spacing
    assert top - step < near.v[0] <= top


def test_follow_room_known_value_and_inverse():
    # 1.8 m/s, 3 m/s^2, 20 Hz: (0.1 s of horizon + 0.1 s of lag) * 1.8 + 1.8^2 / 6, doubled
    assert ctl.follow_room(1.8, 3.0, 0.05) == pytest.approx((0.36 + 0.54) / 0.5 + 0.02)
    assert ctl.follow_speed(ctl.SAFETY_FLOOR_M, 3.0, 0.05) == 0.0


@given(st.floats(0.0, 20.0), st.floats(0.5, 10.0), st.sampled_from([0.02, 0.04, 0.05, 0.1]))
def test_follow_speed_inverts_follow_room(v, amax, dt):
    assert ctl.follow_speed(ctl.follow_room(v, amax, dt), amax, dt) == pytest.approx(v, abs=1e-9)


def test_trail_room_known_value_and_inverse():
    # 1.8 m/s, 3 m/s^2, 90 deg/s: 2 cm floor + 1.8 * 2 s turning round + 0.18 lag + 1.8^2 / 6
    assert ctl.trail_room(1.8, 3.0, math.radians(90)) == pytest.approx(0.02 + 3.6 + 0.18 + 0.54)
    assert ctl.trail_speed(ctl.SAFETY_FLOOR_M, 0.0, 3.0, 1.0, 0.05) == 0.0


@given(st.floats(0.0, 5.0), st.floats(0.5, 10.0), st.floats(0.3, 6.0),
       st.sampled_from([0.02, 0.05, 0.1]), st.sampled_from([None, 0.25, 0.5]))
def test_trail_speed_is_the_targets_own_at_the_trail_room(v0, amax, wmax, dt, horizon):
    room = ctl.trail_room(v0, amax, wmax)
    assert ctl.trail_speed(room, v0, amax, wmax, dt, horizon) == pytest.approx(v0, abs=1e-9)


def _trailing(m, room, v0):
    """Agent 1 straight behind the target, which moves straight away at v0: its target edge's
    d_min set ``room`` below the distance, its neighbours on their desired spots and moving
    with the target. Returns the filtered speed and the free one (the paper's d_min)."""
    i, k, d, heading = 0, m.names.index("1_0"), 6.0, 0.3
    ahead = np.array([math.cos(heading), math.sin(heading)])
    out = []
    for d_min_t in (m.d_min[k], d - room):
        d_min = m.d_min.copy()
        d_min[k] = d_min_t
        view, others = m.local_view(i), m.others(i)
        b = ctl.BatchController(ctl.make_batch([view], d_min, m.d_max, m.scenario.control.mu_m,
                                               [len(others)], m.collision_lo_m), LIMITS)
        P = np.full((b.b.n_vertices, 2), 100.0)
        Pd = np.zeros_like(P)
        t = len(view.neighbours) + 1
        P[0], P[t], Pd[t] = 0.0, ahead * d, ahead * v0
        for q, j in enumerate(view.neighbours, start=1):
            P[q], Pd[q] = P[t] + (m.p_star[j] - m.p_star[-1]), Pd[t]
        for q in range(len(others)):
            P[t + 1 + q] += 10.0 * q
        out.append(b.step_arrays(P, Pd, np.array([heading]), Pd[t][None, :]).v[0])
    return out[1], out[0]


@pytest.mark.parametrize("gap", [-0.4, -0.1, 0.0, 0.05, 0.3])
def test_trail_speed_is_what_the_filter_allows_behind_the_target(paper_model, gap):
    """``trail_speed`` (what ``swarm check``'s trailing figure comes from) is the filter's own
    limit: behind the target, which moves away at 1.5 m/s, ``gap`` beyond ``trail_room``
    above the target edge's d_min, the filter picks the fastest candidate of its grid at or
    below it; at the trail room that is the target's own speed (found in SITL: a copter
    trailing a 1.8 m/s target was held to 1.7 m/s and its target edge opened by 0.26 m)."""
    v0, amax, wmax = 1.5, LIMITS.max_accel_m_s2, LIMITS.max_turn_rate_rad_s
    room = ctl.trail_room(v0, amax, wmax) + gap
    v, free = _trailing(paper_model, room, v0)
    top = ctl.trail_speed(room, v0, amax, wmax, LIMITS.dt_s)
    assert free > top  # the law wants to close in faster than the filter lets it
    step = LIMITS.max_speed_m_s / (ctl.N_SPEED_CANDIDATES - 1)
    assert top - step < v <= top
    assert top == pytest.approx(v0) if gap == 0.0 else (top > v0) == (gap > 0.0)


def test_every_vehicle_is_either_a_neighbour_or_avoided(paper_model):
    m = paper_model
    for i in range(m.n):
        nbrs = set(m.local_view(i).neighbours)
        assert nbrs | set(m.others(i)) == set(range(m.n)) - {i}
        assert not nbrs & set(m.others(i))
    assert m.collision_distance_m == pytest.approx(min(
        m.d_min[k] for k, nm in enumerate(m.names) if not nm.endswith("_0")))


def _orientation_case(paper_model, h: float, heading_to_line: bool, with_frame: bool = True):
    """Agent 1 (index 0) h m from the line target -> neighbour (agent 2), on its desired side
    if h > 0; the candidates' verdicts and worst distances to the line (rule 11)."""
    from swarm.core.geometry import arc_integrals

    m = paper_model
    v = m.local_view(0)
    b = ctl.BatchController(ctl.make_batch([v], m.d_min, m.d_max, m.scenario.control.mu_m,
                                           p_star=m.p_star if with_frame else None), LIMITS)
    sgn = ctl.side(m.p_star[-1], m.p_star[v.neighbours[0]], m.p_star[0])
    P = np.zeros((b.b.n_vertices, 2))
    P[1] = (5.0, 0.0)  # the neighbour; the target at the origin: the line is the x axis
    P[0] = (2.5, sgn * h)
    theta = np.array([-sgn * math.pi / 2 if heading_to_line else sgn * math.pi / 2])
    frac = np.arange(1, ctl.N_ARC_POINTS + 1) / ctl.N_ARC_POINTS * LIMITS.dt_s
    ix, iy = arc_integrals(theta, np.zeros(1), frac)
    cand = np.linspace(0.0, 3.0, 13)[None, :]
    ok, worst = b._orientation_ok(P, np.zeros_like(P), ix, iy, cand,
                                  (np.cos(theta), np.sin(theta)), frac)
    return cand[0], ok[0], worst[0]


def test_an_agent_does_not_cross_the_line_of_its_triangle(paper_model):
    """Rule 11: heading for the line 2 m away, only the speeds that can still stop before
    half the way to ORIENT_FLOOR_M pass; heading away every speed does; on the wrong side,
    or without a desired framework, nothing is constrained."""
    h = ctl.ORIENT_FLOOR_M + 1.0
    cand, ok, worst = _orientation_case(paper_model, h, heading_to_line=True)
    allowed = h - ctl.SAFETY_SHARE * (h - ctl.ORIENT_FLOOR_M)
    travel = cand * (LIMITS.dt_s + ctl.RESPONSE_S) + cand**2 / (2 * 3.0)  # period, lag, brake
    assert ok[0] and ok[1] and not ok[-1]
    assert np.all(ok == (h - travel >= allowed - 1e-9))
    assert np.all(np.diff(worst) < 0)  # faster toward the line: less distance left
    _, ok_away, _ = _orientation_case(paper_model, 1.0, heading_to_line=False)
    assert ok_away.all()
    _, ok_wrong, worst_wrong = _orientation_case(paper_model, -1.0, heading_to_line=True)
    assert ok_wrong.all() and np.isinf(worst_wrong).all()
    _, ok_none, _ = _orientation_case(paper_model, 1.0, True, with_frame=False)
    assert ok_none.all()


def _mirror_case(paper_model, agent: int, nbr: int, h: float, mirrored_before: bool = False):
    """Agent ``agent`` (0-based) h m from the line target -> agent ``nbr``, on its desired
    side if h > 0, its other neighbours where the desired framework puts them; one step of
    rule 13's state and velocity."""
    m = paper_model
    v = m.local_view(agent)
    b = ctl.BatchController(ctl.make_batch([v], m.d_min, m.d_max, m.scenario.control.mu_m,
                                           p_star=m.p_star, degrees=m.degrees), LIMITS)
    sgn = ctl.side(m.p_star[-1], m.p_star[nbr], m.p_star[agent])
    P = np.zeros((b.b.n_vertices, 2))  # [agent, neighbours..., target at the origin]
    for k, j in enumerate(v.neighbours):
        P[1 + k] = m.p_star[j] - m.p_star[-1]
    P[1 + v.neighbours.index(nbr)] = (5.0, 0.0)  # the line target -> nbr is the x axis
    P[0] = (2.5, sgn * h)
    b.mirrored[:] = mirrored_before
    mirror, pick = b._mirrored(P, np.ones(1, bool), np.zeros(1, bool))
    u = b._cross_back(P, np.zeros_like(P), pick, np.zeros((1, 2)))
    return b, P, sgn, bool(mirror[0]), u[0]


def test_an_agent_on_the_mirror_side_of_its_triangle_crosses_back(paper_model):
    """Rule 13: agent 3, on the wrong side of the line target -> agent 2 (the triangle is
    its to restore: both have two neighbours, and agent 2 comes first), drives straight back
    across it at the command's speed, toward its mirror image, and keeps doing so until
    ORIENT_FLOOR_M on its own side; a step says why (MIRRORED) and still moves. On its side
    it is left to the law."""
    b, P, sgn, mirror, u = _mirror_case(paper_model, 2, 1, -3.0)
    assert mirror and b.mirrored[0]
    assert sgn * u[1] == pytest.approx(ctl.SPEED_HEADROOM * LIMITS.max_speed_m_s)
    assert u[0] == pytest.approx(0.0, abs=1e-12)  # straight at its mirror image (2.5, 3 sgn)
    out = b.step_arrays(P, np.zeros_like(P), np.array([sgn * math.pi / 2]), np.zeros((1, 2)))
    assert out.reason[0] == ctl.Reason.MIRRORED and out.status[0] == ctl.Status.FALLBACK
    assert out.v[0] > 0.0 and out.paused[0]
    # just across: still crossing while below the floor, then free
    assert _mirror_case(paper_model, 2, 1, 0.5 * ctl.ORIENT_FLOOR_M, mirrored_before=True)[3]
    assert not _mirror_case(paper_model, 2, 1, 1.2 * ctl.ORIENT_FLOOR_M, True)[3]
    assert not _mirror_case(paper_model, 2, 1, 0.5 * ctl.ORIENT_FLOOR_M)[3]


def test_one_end_of_a_flipped_triangle_crosses_back(paper_model):
    """Rule 13 gives each triangle to one end, so that the two do not chase each other: the
    one with fewer formation neighbours (agent 1, beside agent 2 which is held by agent 3 as
    well), between equals the later one (agent 3, not agent 2)."""
    assert paper_model.degrees.tolist() == [1, 2, 2, 2, 1]
    assert _mirror_case(paper_model, 0, 1, -3.0)[3]  # agent 1 for target-1-2
    assert not _mirror_case(paper_model, 1, 0, -3.0)[3]  # ... not agent 2
    assert not _mirror_case(paper_model, 1, 2, -3.0)[3]  # agent 3 for target-2-3
    assert _mirror_case(paper_model, 4, 3, -3.0)[3]  # agent 5 for target-4-5
    assert ctl.restorer(1, 2, None) == 2 and ctl.restorer(0, 1, np.array([1, 2])) == 0


def test_the_heading_feed_forward_is_the_rate_of_the_sent_command(paper_model):
    """Rule 3: du_cmd is u_cmd's period-to-period rate, low-passed over RATE_FILTER_S: zero on
    the first active period, the ramp's rate once settled, and it starts again from zero after
    a period the agent was not active or a reset."""
    m = paper_model
    b = ctl.BatchController(ctl.make_batch([m.local_view(0), m.local_view(1)], m.d_min,
                                           m.d_max, m.scenario.control.mu_m), LIMITS)
    dt = LIMITS.dt_s
    rate = np.array([[0.4, -0.2], [1.0, 0.5]])  # m/s^2
    act = np.array([True, True])
    first = b._command_rate(np.array([[1.0, 0.0], [0.0, 1.0]]), act)
    assert np.all(first == 0.0)
    u = np.array([[1.0, 0.0], [0.0, 1.0]])
    for _ in range(int(10 * ctl.RATE_FILTER_S / dt)):  # ten time constants
        u = u + rate * dt
        du = b._command_rate(u, act)
    np.testing.assert_allclose(du, rate, rtol=1e-3)
    # agent 1 skips a period: its memory starts again; agent 0 goes on
    b._command_rate(u + rate * dt, np.array([True, False]))
    du = b._command_rate(u + 2 * rate * dt, act)
    np.testing.assert_allclose(du[0], rate[0], rtol=1e-3)
    assert np.all(du[1] == 0.0)
    b.reset(np.array([True, False]))
    du = b._command_rate(u + 3 * rate * dt, act)
    assert np.all(du[0] == 0.0) and np.all(du[1] != 0.0)
    # a non-finite command leaves no memory
    du = b._command_rate(np.array([[np.nan, 0.0], [0.0, 1.0]]), act)
    assert np.all(np.isfinite(du))
    assert np.all(b._command_rate(u, act)[0] == 0.0)


def _target_run_off_case(paper_model, gap: float):
    """Agent 1 with its target edge at its limit and the target driving straight ahead, away
    from it at 1.5 m/s, and another vehicle ``gap`` beyond the collision distance straight
    ahead: nothing keeps every limit (the edge grows standing still, the other is in the way)."""
    m = paper_model
    b, P, Pd, first_other = _one_with_others(m, 0)
    t = first_other - 1
    theta = np.array([0.0])
    P[0] = (0.0, 0.0)
    for k in range(1, t):  # the neighbours to the side, well inside their limits
        P[k] = (0.0, 3.0 * k)
    P[t] = (b.b.d_max[b.b.is_target_edge][0] - 0.02, 0.0)
    Pd[t] = (1.5, 0.0)
    P[first_other] = (m.collision_lo_m + gap, 0.0)
    return b, P, Pd, theta


def test_with_nothing_safe_no_collision_is_traded_for_a_stretched_edge(paper_model, monkeypatch):
    """Rule 5's fallback: the best worst-case margin among the speeds that keep every lower
    limit with room to stop. Found in a chaos run: ranked with the edge's upper margin, the
    fallback drove at 3 m/s into a vehicle its pilot had stopped (0.04 m)."""
    gap = 0.6
    b, P, Pd, theta = _target_run_off_case(paper_model, gap)
    out = b.step_arrays(P, Pd, theta, np.zeros((1, 2)))
    assert out.reason[0] in (ctl.Reason.NO_SAFE_SPEED, ctl.Reason.BEYOND_LIMITS)
    v = out.v[0]
    assert v * LIMITS.horizon_s + v**2 / (2 * 3.0) <= gap  # it can still stop short
    monkeypatch.setattr(ctl, "LOWER_PENALTY_M", 0.0)  # without the rule: it drives on
    b2, P2, Pd2, _ = _target_run_off_case(paper_model, gap)
    v2 = b2.step_arrays(P2, Pd2, theta, np.zeros((1, 2))).v[0]
    assert v2 * LIMITS.horizon_s + v2**2 / (2 * 3.0) > gap


def test_an_unheard_vehicle_is_kept_off_with_its_own_motion(paper_model):
    """A vehicle that does not avoid anyone (unheard, coasted on its last setpoint) is kept off
    with its predicted motion over the proof horizon; a heard one is taken to do its share."""
    m = paper_model
    theta = np.array([m.theta_init[0]])
    ahead = np.array([math.cos(theta[0]), math.sin(theta[0])])
    gap, closing = 1.0, 7.0  # m beyond the collision distance; m/s toward the agent
    b, P, Pd, first_other = _one_with_others(m, 0)
    P[first_other] = P[0] + ahead * (m.collision_lo_m + gap)
    Pd[first_other] = -closing * ahead
    h, a = LIMITS.horizon_s, 3.0

    def left(v: float) -> float:  # the gap after the horizon (both moving) and the own stop
        return gap - closing * h - (v * h + v**2 / (2 * a))

    heard = b.step_arrays(P, Pd, theta, np.zeros((1, 2)))
    assert left(heard.v[0]) < ctl.SAFETY_FLOOR_M  # it counts on the other braking too
    lone = np.zeros(b.b.n_vertices, dtype=bool)
    lone[first_other] = True
    b2, _, _, _ = _one_with_others(m, 0)
    unheard = b2.step_arrays(P, Pd, theta, np.zeros((1, 2)), lone=lone)
    assert left(unheard.v[0]) >= ctl.SAFETY_FLOOR_M - 0.05  # the arc bends: 4 points checked
    assert unheard.v[0] < heard.v[0]


def test_an_unheard_neighbour_spans_no_triangle(paper_model):
    """Rule 11 does not bind to the line through a neighbour that is coasted (a guess)."""
    from swarm.core.geometry import arc_integrals

    m = paper_model
    v = m.local_view(0)
    b = ctl.BatchController(ctl.make_batch([v], m.d_min, m.d_max, m.scenario.control.mu_m,
                                           p_star=m.p_star), LIMITS)
    sgn = ctl.side(m.p_star[-1], m.p_star[v.neighbours[0]], m.p_star[0])
    P = np.zeros((b.b.n_vertices, 2))
    P[1] = (5.0, 0.0)
    P[0] = (2.5, sgn * (ctl.ORIENT_FLOOR_M + 1.0))
    theta = np.array([-sgn * math.pi / 2])  # heading for the line
    frac = np.arange(1, ctl.N_ARC_POINTS + 1) / ctl.N_ARC_POINTS * LIMITS.dt_s
    ix, iy = arc_integrals(theta, np.zeros(1), frac)
    cand = np.linspace(0.0, 3.0, 13)[None, :]
    ok, _ = b._orientation_ok(P, np.zeros_like(P), ix, iy, cand,
                              (np.cos(theta), np.sin(theta)), frac)
    assert not ok[0].all()
    b._lone = np.zeros(b.b.n_vertices, dtype=bool)
    b._lone[1] = True
    ok, worst = b._orientation_ok(P, np.zeros_like(P), ix, iy, cand,
                                  (np.cos(theta), np.sin(theta)), frac)
    assert ok[0].all() and np.isinf(worst[0]).all()


@settings(max_examples=200, deadline=None)
@given(e=st.floats(-3.1, 3.1), accel=st.floats(0.05, 50.0))
def test_a_turn_ramp_caps_the_heading_approach_so_it_can_stop_on_it(paper_model, e, accel):
    """Rule 4 with vehicle.max_turn_accel_deg: the heading law (or its recovery turn) turns
    towards the desired heading at most at sqrt(2 a |e|), the rate a ramp of a rad/s^2 can
    still bring to rest there (ArduPilot's own heading controller's rule); otherwise the
    command is the unramped one. Here the desired heading is still (du = 0)."""
    m = paper_model
    ramped = ctl.Controller(m.local_view(0), m.d_min, m.d_max, m.scenario.control.mu_m,
                            ctl.Limits(3.0, math.radians(90), 0.05,
                                       max_turn_accel_rad_s2=accel))._c
    free = _controller(m, 0)._c
    u = np.array([[1.0, 0.0]])  # desired heading 0
    act = np.ones(1, dtype=bool)
    w_free = free._heading(u, np.zeros((1, 2)), np.array([e]), act)[2][0]
    e_c, _, w_out = ramped._heading(u, np.zeros((1, 2)), np.array([e]), act)[:3]
    w = w_out[0]
    # the controller's own error: e wrapped to (-pi, pi] (a rounding near pi's ulp when tiny)
    cap = math.sqrt(2.0 * accel * abs(e_c[0]))
    assert w == pytest.approx(math.copysign(min(abs(w_free), cap), w_free), abs=1e-12)
    assert abs(w) <= cap + 1e-12


def test_the_proof_horizon_follows_the_latest_late_period():
    """HOLD_PERIODS periods (exactly the Limits' horizon) while every period of the window kept
    time; after a late one, that period and one more, capped; forgotten LATE_WINDOW periods on."""
    dt = LIMITS.dt_s
    on_time = np.full(ctl.LATE_WINDOW, dt) + np.linspace(-0.01, 0.02, ctl.LATE_WINDOW)
    assert ctl.proof_horizon(on_time, dt) == LIMITS.horizon_s
    assert ctl.proof_horizon(np.array([]), dt) == LIMITS.horizon_s
    late = np.concatenate([on_time, [0.2], np.full(5, dt)])
    assert ctl.proof_horizon(late, dt) == pytest.approx(0.25)
    assert ctl.proof_horizon(np.concatenate([late, [math.nan]]), dt) == pytest.approx(0.25)
    assert ctl.proof_horizon(np.array([3.0, dt]), dt) == pytest.approx(ctl.MAX_HOLD_PERIODS * dt)
    later = np.concatenate([late, np.full(ctl.LATE_WINDOW - 6, dt)])
    assert ctl.proof_horizon(later, dt) == pytest.approx(0.25)  # the late one still in it
    assert ctl.proof_horizon(np.append(later, dt), dt) == LIMITS.horizon_s


@pytest.mark.parametrize("gap", [0.3, 1.0, 2.0])
def test_a_late_loop_proves_each_command_for_as_long_as_it_was_late(paper_model, gap):
    """Behind another vehicle ``gap`` beyond the collision distance, the filter's speed is
    ``follow_speed`` for the horizon it proves commands for: after a 0.2 s period (the whole
    process stood still, the link's watchdog with it) 0.25 s, and slower than on time."""
    m = paper_model
    theta = np.array([m.theta_init[0]])
    ahead = np.array([math.cos(theta[0]), math.sin(theta[0])])
    step = LIMITS.max_speed_m_s / (ctl.N_SPEED_CANDIDATES - 1)
    speeds = []
    for horizon in (LIMITS.horizon_s, 0.25):
        b, P, Pd, first_other = _one_with_others(m, 0)
        b.prove_for(horizon)
        P[first_other] = P[0] + ahead * (m.collision_lo_m + gap)
        v = b.step_arrays(P, Pd, theta, np.zeros((1, 2))).v[0]
        top = ctl.follow_speed(gap, LIMITS.max_accel_m_s2, LIMITS.dt_s, horizon)
        assert top - step < v <= top
        speeds.append(v)
    assert speeds[1] < speeds[0]
