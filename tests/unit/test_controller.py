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
        if cmd.reason != ctl.Reason.NO_SAFE_SPEED:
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
