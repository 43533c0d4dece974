import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from swarm.core import law
from swarm.sim.exact import _ExactClosedLoop

pos = st.floats(0.05, 50.0)


@settings(max_examples=200, deadline=None)
@given(xu=pos, xo=pos, a=st.floats(0.0, 1.0), b=st.floats(0.0, 1.0))
def test_sigma_zero_and_monotone(xu, xo, a, b):
    assert law.sigma_of_xi(0.0, xu, xo) == 0.0
    x1 = -xu + (xu + xo) * min(a, b)
    x2 = -xu + (xu + xo) * max(a, b)
    assume(-xu < x1 < x2 < xo)
    assert law.sigma_of_xi(x1, xu, xo) <= law.sigma_of_xi(x2, xu, xo)
    assert law.dsigma_dxi(x1, xu, xo) > 0.0


@settings(max_examples=100, deadline=None)
@given(xu=pos, xo=pos)
def test_sigma_barrier_limits(xu, xo):
    # simple poles at both barriers: eps * sigma tends to the residues, so |sigma| -> inf
    eps = 1e-9 * min(xu, xo)
    assert eps * law.sigma_of_xi(xo - eps, xu, xo) == pytest.approx(xo**2 * xu / (xo + xu),
                                                                    rel=1e-4)
    assert eps * law.sigma_of_xi(-xu + eps, xu, xo) == pytest.approx(-(xu**2) * xo / (xo + xu),
                                                                     rel=1e-4)
    # sign follows xi inside the domain
    assert law.sigma_of_xi(0.5 * xo, xu, xo) > 0 > law.sigma_of_xi(-0.5 * xu, xu, xo)


@settings(max_examples=100, deadline=None)
@given(xu=st.floats(0.5, 20.0), xo=st.floats(0.5, 20.0), a=st.floats(0.05, 0.95))
def test_derivatives_match_finite_differences(xu, xo, a):
    xi = -xu + (xu + xo) * a
    h = 1e-6 * (xu + xo)
    fd1 = (law.sigma_of_xi(xi + h, xu, xo) - law.sigma_of_xi(xi - h, xu, xo)) / (2 * h)
    fd2 = (law.dsigma_dxi(xi + h, xu, xo) - law.dsigma_dxi(xi - h, xu, xo)) / (2 * h)
    assert law.dsigma_dxi(xi, xu, xo) == pytest.approx(fd1, rel=1e-5)
    assert law.d2sigma_dxi2(xi, xu, xo) == pytest.approx(fd2, rel=1e-4, abs=1e-6)
    # the paper's zeta_bar, written as printed (eq. 28)
    zbar = ((2 * xo * xu * xi**3 + 6 * xo**2 * xu**2 * xi - 2 * xo**3 * xu**2
             + 2 * xo**2 * xu**3) / ((xo - xi) ** 3 * (xu + xi) ** 3))
    assert law.d2sigma_dxi2(xi, xu, xo) == pytest.approx(zbar, rel=1e-9, abs=1e-12)


def test_zeta_is_dsigma_over_beta(paper_model):
    m = paper_model
    V = m.vertices(m.p_init, m.target.p_init)
    for t in (0.0, 3.0, 40.0):
        st_ = law.edge_state(V, m.edge_params, t)
        beta, _ = law.performance(t, m.edge_params.beta0, m.edge_params.beta_inf,
                                  m.edge_params.gamma)
        p = m.edge_params
        h = 1e-6
        fd = (law.sigma_of_xi(st_.xi + h, p.xi_under, p.xi_over)
              - law.sigma_of_xi(st_.xi - h, p.xi_under, p.xi_over)) / (2 * h)
        np.testing.assert_allclose(st_.zeta, fd / beta, rtol=1e-6)


def test_performance_function():
    b, bd = law.performance(np.array([0.0, 1e9]), 1.0, 0.15, 0.1)
    np.testing.assert_allclose(b, [1.0, 0.15])
    assert bd[0] == pytest.approx(-0.085)


def test_fixed_time_bound_paper():
    assert law.fixed_time_bound(0.5, 0.5) == pytest.approx(0.5 + 8 / 2**0.75)


def _law_at(m, t, y):
    n = m.n
    V = m.vertices(y[: 2 * n].reshape(n, 2), m.target.position(t))
    Pdot = np.zeros_like(V)
    Pdot[-1] = m.target.velocity(t)
    return law.evaluate(V, Pdot, y[2 * n:], m.agents, m.edge_params, m.heading_params, t,
                        m.target.velocity(t), m.target.acceleration(t))


@pytest.mark.parametrize("t1", [0.05, 0.7, 4.0])
def test_analytic_du_equals_central_difference_along_trajectory(paper_model, paper_exact, t1):
    m = paper_model
    loop = _ExactClosedLoop(m)
    # a state on the closed-loop trajectory at t1, then a tightly integrated step either side
    k = int(np.argmin(np.abs(paper_exact.traj.t - t1)))
    t1 = float(paper_exact.traj.t[k])
    y1 = np.concatenate([paper_exact.traj.p[k].ravel(), paper_exact.traj.theta[k]])
    kw = dict(method="DOP853", rtol=1e-12, atol=1e-12)
    h = 1e-5
    yp = solve_ivp(loop.rhs, (t1, t1 + h), y1, **kw).y[:, -1]
    ym = solve_ivp(loop.rhs, (t1, t1 - h), y1, **kw).y[:, -1]
    du = _law_at(m, t1, y1).du
    fd = (_law_at(m, t1 + h, yp).u - _law_at(m, t1 - h, ym).u) / (2 * h)
    scale = np.abs(du).max()
    np.testing.assert_allclose(du, fd, rtol=1e-5, atol=1e-6 * scale)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), t=st.floats(0.0, 60.0))
def test_vectorised_and_per_agent_agree(paper_model, seed, t):
    m = paper_model
    rng = np.random.default_rng(seed)
    # perturb the initial state a little so that it stays inside the law's domain
    p = m.p_init + rng.normal(0, 0.05, m.p_init.shape)
    theta = m.theta_init + rng.normal(0, 0.05, m.n)
    V = m.vertices(p, m.target.position(t))
    assume(np.all(law.edge_state(V, m.edge_params, 0.0).in_domain))
    Pdot = np.zeros_like(V)
    v0, a0 = m.target.velocity(t), m.target.acceleration(t)
    Pdot[-1] = v0
    full = law.evaluate(V, Pdot, theta, m.agents, m.edge_params, m.heading_params, t, v0, a0)
    for i in range(m.n):
        view = m.local_view(i)
        nb = list(view.neighbours)
        one = law.evaluate_local(view, p[i], theta[i], p[nb], full.pdot[nb],
                                 m.target.position(t), v0, a0, t)
        for name in ("u", "du", "v", "w", "e_theta", "theta_id_dot"):
            np.testing.assert_allclose(getattr(one, name)[0], getattr(full, name)[i],
                                       rtol=1e-12, atol=1e-12, err_msg=name)


def test_local_view_of_paper_graph(paper_model):
    assert paper_model.local_view(0).neighbours == (1,)
    assert paper_model.local_view(2).neighbours == (1, 3)
    assert paper_model.local_view(4).neighbours == (3,)
    assert paper_model.local_view(2).edge_rows.tolist() == [1, 2, 6]


def test_u_zero_gives_zero_heading():
    u = np.zeros((1, 2))
    assert law.desired_heading(u)[0] == 0.0
    assert law.desired_heading_rate(u, np.ones((1, 2)))[0] == 0.0


def test_tile_equals_separate_calls(paper_model):
    m = paper_model
    V = m.vertices(m.p_init, m.target.p_init)
    st1 = law.edge_state(V, m.edge_params, 0.0)
    ep, _ = law.tile(m.edge_params, m.heading_params, 3, V.shape[0])
    st3 = law.edge_state(np.vstack([V, V, V]), ep, 0.0)
    np.testing.assert_array_equal(np.tile(st1.sigma, 3), st3.sigma)


def test_renewed_bounds_share_one_scatter_index(paper_model):
    """The controller renews the funnel bounds every step (``with_bounds`` on the same edge
    set): the scatter index is built once for the edge set, not once per copy (found: every
    step rebuilt it, the original never having built its own), and scatters the same."""
    ep = paper_model.edge_params
    a = ep.with_bounds(ep.xi_under * 2.0, ep.xi_over * 2.0)
    b = ep.with_bounds(ep.xi_under * 3.0, ep.xi_over * 3.0)
    assert a._scatter_index is b._scatter_index is ep._scatter_index
    fresh = law.EdgeParams(ep.a, ep.b, ep.d_star, ep.xi_under, ep.xi_over, ep.k, ep.beta0,
                           ep.beta_inf, ep.gamma)
    np.testing.assert_array_equal(a._scatter_index, fresh._scatter_index)
