"""The paper's enclosing law (Sections III-IV), exactly as published, on flat arrays.

Array convention, stated once: positions and velocities are (V, 2) arrays over a *vertex*
array (agents and targets, metres and m/s, planar ENU); edges are index pairs ``(a, b)`` into
that array, one row per edge; agents whose inputs are computed are listed by their vertex
indices ``agents`` (n,). Per-edge parameters are (M,) arrays, per-agent ones (n,).

The same functions serve every use:

* all agents of a scenario at once: vertices ``[p_1..p_N, p_0]``, edges from
  ``formation.edge_list``, ``agents = 0..N-1`` (see ``swarm.sim.exact``);
* one agent onboard: vertices ``[p_i, neighbours..., p_0]``, its own 2-3 edges, ``agents=[0]``
  (see ``local_view``);
* many scenarios batched: their vertex and edge arrays concatenated.

Symbols follow the paper: eta = d^2 - d*^2, xi = eta / beta, sigma(xi), zeta = sigma'(xi)/beta,
u_i (virtual input), theta_id, e_theta, v_i, w_i.

Each equation is written once, as a *pointwise* function of floats or same-shape arrays
(arithmetic and numpy ufuncs only, masks as 0/1 factors rather than ``np.where``): the array
functions below call them on whole edge and agent arrays, and ``swarm.sim.exact_kernel``
compiles the very same functions with numba for the exact simulator's scalar loop.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from swarm.core.geometry import wrap_pi

EPS_U = 1e-12  # |u| below this: theta_id = 0 and theta_id_dot = 0 (the paper's u_i = 0 case)


# ---------------------------------------------------------------- Section III: bounds


def error_bounds(d_star: np.ndarray, d_min: np.ndarray, d_max: np.ndarray, e0: np.ndarray,
                 mu: float) -> tuple[np.ndarray, np.ndarray]:
    """(e*_under, e*_over), both (M,) positive, metres.

    e*_under = min(d* - d_min, |e(0)| + mu), e*_over = min(d_max - d*, |e(0)| + mu).
    """
    e_under = np.minimum(d_star - d_min, np.abs(e0) + mu)
    e_over = np.minimum(d_max - d_star, np.abs(e0) + mu)
    return e_under, e_over


def squared_bounds(e_under: np.ndarray, e_over: np.ndarray,
                   d_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eta_under, eta_over) in m^2: e*_u (2 d* - e*_u) and e*_o (2 d* + e*_o)."""
    return e_under * (2.0 * d_star - e_under), e_over * (2.0 * d_star + e_over)


def performance(t: float | np.ndarray, beta0: np.ndarray, beta_inf: np.ndarray,
                gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """beta(t) = (beta0 - beta_inf) exp(-gamma t) + beta_inf and its time derivative."""
    decay = (beta0 - beta_inf) * np.exp(-gamma * t)
    return decay + beta_inf, -gamma * decay


def error_funnel(t: float | np.ndarray, p: EdgeParams) -> tuple[np.ndarray, np.ndarray]:
    """Time-varying distance-error bounds (-e_under(t), e_over(t)) in metres (paper eq. 40).

    e_over(t) = -d* + sqrt(d*^2 + xi_over beta(t)), e_under(t) = d* - sqrt(d*^2 - xi_under beta(t)).
    """
    beta, _ = performance(t, p.beta0, p.beta_inf, p.gamma)
    upper = -p.d_star + np.sqrt(p.d_star**2 + p.xi_over * beta)
    lower = p.d_star - np.sqrt(np.maximum(p.d_star**2 - p.xi_under * beta, 0.0))
    return -lower, upper


# ---------------------------------------------------------------- parameters


@dataclass(frozen=True)
class EdgeParams:
    """Per-edge constants of the law. Shapes (M,); ``a``, ``b`` index the vertex array."""

    a: np.ndarray
    b: np.ndarray
    d_star: np.ndarray  # m
    xi_under: np.ndarray  # eta_under / beta0, m^2 (positive)
    xi_over: np.ndarray  # eta_over / beta0, m^2 (positive)
    k: np.ndarray  # k_ij
    beta0: np.ndarray
    beta_inf: np.ndarray
    gamma: np.ndarray  # 1/s

    @cached_property
    def _scatter_index(self) -> np.ndarray:
        # flat (vertex, axis) slots for +f at end a and -f at end b: one bincount per scatter
        a2 = np.stack([2 * self.a, 2 * self.a + 1], axis=1).ravel()
        b2 = np.stack([2 * self.b, 2 * self.b + 1], axis=1).ravel()
        return np.concatenate([a2, b2])

    def take(self, rows: np.ndarray, a: np.ndarray, b: np.ndarray) -> EdgeParams:
        """The subset ``rows`` of these edges, re-indexed onto a new vertex array."""
        return EdgeParams(a=np.asarray(a, dtype=np.intp), b=np.asarray(b, dtype=np.intp),
                          d_star=self.d_star[rows], xi_under=self.xi_under[rows],
                          xi_over=self.xi_over[rows], k=self.k[rows], beta0=self.beta0[rows],
                          beta_inf=self.beta_inf[rows], gamma=self.gamma[rows])

    def with_bounds(self, xi_under: np.ndarray, xi_over: np.ndarray) -> EdgeParams:
        """The same edges with other funnel bounds (the scatter index kept: same ends)."""
        out = EdgeParams(self.a, self.b, self.d_star, xi_under, xi_over, self.k, self.beta0,
                         self.beta_inf, self.gamma)
        # built once per edge set (here, on the original), not once per step on each copy
        out.__dict__["_scatter_index"] = self._scatter_index
        return out


@dataclass(frozen=True)
class HeadingParams:
    """Per-agent heading-law constants, shapes (n,): bound e_bar (rad), gains k_h1, k_h2."""

    e_bar: np.ndarray
    kh1: np.ndarray
    kh2: np.ndarray

    def take(self, rows: np.ndarray) -> HeadingParams:
        return HeadingParams(self.e_bar[rows], self.kh1[rows], self.kh2[rows])


def make_edge_params(a: np.ndarray, b: np.ndarray, d_star: np.ndarray, d_min: np.ndarray,
                     d_max: np.ndarray, d0: np.ndarray, mu: float, k: np.ndarray,
                     beta0: np.ndarray, beta_inf: np.ndarray, gamma: np.ndarray) -> EdgeParams:
    """Build the law's edge constants from the hard limits and the initial lengths d(0)."""
    e_under, e_over = error_bounds(d_star, d_min, d_max, d0 - d_star, mu)
    eta_under, eta_over = squared_bounds(e_under, e_over, d_star)
    return EdgeParams(np.asarray(a, dtype=np.intp), np.asarray(b, dtype=np.intp), d_star,
                      eta_under / beta0, eta_over / beta0, k, beta0, beta_inf, gamma)


# ---------------------------------------------------------------- Section IV-A: transformed errors


def sigma_of_xi(xi, xu, xo):
    """sigma = xo xu xi / ((xo - xi)(xu + xi)) on (-xu, xo) (eq. 13)."""
    return xo * xu * xi / ((xo - xi) * (xu + xi))


def dsigma_dxi(xi, xu, xo):
    """d sigma / d xi = xo xu (xo xu + xi^2) / ((xo - xi)^2 (xu + xi)^2) > 0."""
    A = xo * xu
    den = (xo - xi) * (xu + xi)
    return A * (A + xi * xi) / (den * den)


def d2sigma_dxi2(xi, xu, xo):
    """d^2 sigma / d xi^2 = zeta_bar of the paper's remark (eq. 28)."""
    A = xo * xu
    den = (xo - xi) * (xu + xi)
    return 2.0 * A * (xi**3 + 3.0 * A * xi - A * (xo - xu)) / den**3


@dataclass(frozen=True)
class EdgeState:
    """Per-edge quantities at one instant, shapes (M,) or (M, 2)."""

    p_ab: np.ndarray  # p_a - p_b, (M, 2), m
    d: np.ndarray  # |p_ab|, m
    eta: np.ndarray  # d^2 - d*^2, m^2
    xi: np.ndarray  # eta / beta
    sigma: np.ndarray
    s1: np.ndarray  # d sigma / d xi
    s2: np.ndarray  # d^2 sigma / d xi^2
    zeta: np.ndarray  # s1 / beta
    beta: np.ndarray
    beta_dot: np.ndarray
    in_domain: np.ndarray  # bool (M,): -xi_under < xi < xi_over


def transformed_errors(px, py, d_star, xu, xo, beta):
    """Pointwise, per edge from p_a - p_b = (px, py) m and beta(t):
    (d^2, eta, xi, sigma, sigma', sigma'', zeta) of eqs. 11-13 and 28."""
    d2 = px**2 + py**2
    eta = d2 - d_star**2  # eq. 11
    xi = eta / beta
    s1 = dsigma_dxi(xi, xu, xo)
    return d2, eta, xi, sigma_of_xi(xi, xu, xo), s1, d2sigma_dxi2(xi, xu, xo), s1 / beta


def input_gain(k, zeta, sigma):
    """Pointwise k_ij zeta_ij sigma_ij: the weight of (p_i - p_j) in u_i (eq. 20)."""
    return k * zeta * sigma


def input_gain_rate(px, py, vx, vy, xi, sigma, s1, s2, zeta, beta, beta_dot, k):
    """Pointwise d/dt (k zeta sigma), from p_ab = (px, py) and its rate v_ab = (vx, vy).

    eta_dot = 2 p_ab . v_ab, xi_dot = (eta_dot - beta_dot xi) / beta, sigma_dot = s1 xi_dot,
    zeta_dot = (s2 xi_dot - s1 beta_dot / beta) / beta (eq. 28).
    """
    eta_dot = 2.0 * (px * vx + py * vy)
    xi_dot = (eta_dot - beta_dot * xi) / beta
    sigma_dot = s1 * xi_dot
    zeta_dot = (s2 * xi_dot - s1 * beta_dot / beta) / beta
    return k * (zeta_dot * sigma + zeta * sigma_dot)


def edge_state(P: np.ndarray, p: EdgeParams, t: float) -> EdgeState:
    """Transformed errors of every edge for vertex positions P (V, 2) at performance time t (s)."""
    p_ab = P[p.a] - P[p.b]
    beta, beta_dot = performance(t, p.beta0, p.beta_inf, p.gamma)
    xu, xo = p.xi_under, p.xi_over
    d2, eta, xi, sigma, s1, s2, zeta = transformed_errors(p_ab[:, 0], p_ab[:, 1], p.d_star, xu,
                                                          xo, beta)
    inside = (xi > -xu) & (xi < xo)
    return EdgeState(p_ab, np.sqrt(d2), eta, xi, sigma, s1, s2, zeta, beta, beta_dot, inside)


def _scatter(values: np.ndarray, p: EdgeParams, n_vertices: int,
             agents: np.ndarray) -> np.ndarray:
    """sum_j over edges of +values at end a and -values at end b, for the rows ``agents``."""
    flat = values.ravel()
    summed = np.bincount(p._scatter_index, np.concatenate([flat, -flat]), 2 * n_vertices)
    return summed.reshape(n_vertices, 2)[agents]


def virtual_input(st: EdgeState, p: EdgeParams, n_vertices: int, agents: np.ndarray,
                  v0: np.ndarray) -> np.ndarray:
    """u_i = v0 - sum_j k_ij zeta_ij sigma_ij (p_i - p_j) (eq. 20), (n, 2) m/s."""
    f = input_gain(p.k, st.zeta, st.sigma)[:, None] * st.p_ab
    return v0 - _scatter(f, p, n_vertices, agents)


def virtual_input_rate(st: EdgeState, p: EdgeParams, Pdot: np.ndarray, agents: np.ndarray,
                       a0: np.ndarray) -> np.ndarray:
    """du_i/dt, analytic (n, 2) m/s^2, from vertex velocities Pdot (V, 2) and target accel a0.

    Chain rule: d/dt [k zeta sigma p_ab] = d/dt (k zeta sigma) p_ab + k zeta sigma (pdot_a - pdot_b)
    (``input_gain_rate``).
    """
    v_ab = Pdot[p.a] - Pdot[p.b]
    c1 = input_gain_rate(st.p_ab[:, 0], st.p_ab[:, 1], v_ab[:, 0], v_ab[:, 1], st.xi, st.sigma,
                         st.s1, st.s2, st.zeta, st.beta, st.beta_dot, p.k)
    c2 = input_gain(p.k, st.zeta, st.sigma)
    fdot = c1[:, None] * st.p_ab + c2[:, None] * v_ab
    return a0 - _scatter(fdot, p, Pdot.shape[0], agents)


# ---------------------------------------------------------------- Section IV-C: v_i and w_i


def heading_demand(ux, uy):
    """Pointwise theta_id = atan2(u_y, u_x), 0 where |u| < 1e-12 (eq. 21), rad."""
    return np.arctan2(uy, ux) * (np.hypot(ux, uy) >= EPS_U)


def heading_demand_rate(ux, uy, dux, duy):
    """Pointwise theta_id_dot = (u_x du_y - u_y du_x) / |u|^2, 0 where u = 0, rad/s."""
    n2 = ux**2 + uy**2
    small = n2 < EPS_U**2
    return (ux * duy - uy * dux) / (n2 + small * (1.0 - n2)) * (1.0 - small)


def forward_speed(ux, uy, e):
    """Pointwise v_i = |u_i| / cos(e_theta) (eq. 23), m/s."""
    return np.hypot(ux, uy) / np.cos(e)


def desired_heading(u: np.ndarray) -> np.ndarray:
    """theta_id = atan2(u_y, u_x), 0 where u = 0 (eq. 21), (n,) rad."""
    return heading_demand(u[:, 0], u[:, 1])


def desired_heading_rate(u: np.ndarray, du: np.ndarray) -> np.ndarray:
    """theta_id_dot = (u_x du_y - u_y du_x) / |u|^2, 0 where u = 0, (n,) rad/s."""
    return heading_demand_rate(u[:, 0], u[:, 1], du[:, 0], du[:, 1])


def sigma_heading(e: np.ndarray, e_bar: np.ndarray) -> np.ndarray:
    """sigma_e = e_bar^2 e / (e_bar^2 - e^2) (eq. 25)."""
    eb2 = e_bar * e_bar
    return eb2 * e / (eb2 - e * e)


def turn_rate(e, theta_id_dot, e_bar, kh1, kh2):
    """Pointwise w_i (eq. 26), rad/s.

    w = -k_h1 e_bar^2 sigma_e - k_h2 ((e_bar^2 - e^2) / e_bar^2)^2 sign(sigma_e) |sigma_e|^(1/2)
    + theta_id_dot.
    """
    eb2 = e_bar * e_bar
    s = sigma_heading(e, e_bar)
    shrink = ((eb2 - e * e) / eb2) ** 2
    return -kh1 * eb2 * s - kh2 * shrink * np.sign(s) * np.sqrt(np.abs(s)) + theta_id_dot


def angular_velocity(e: np.ndarray, theta_id_dot: np.ndarray, h: HeadingParams) -> np.ndarray:
    """w_i (eq. 26) for headings errors e (n,) with the agents' constants h, rad/s."""
    return turn_rate(e, theta_id_dot, h.e_bar, h.kh1, h.kh2)


def fixed_time_bound(kh1: float, kh2: float) -> float:
    """T_max = 1/(4 k_h1) + 4/(2^(3/4) k_h2) seconds (Lemma 4 with alpha=4k_h1, p=2, q=3/4)."""
    return 1.0 / (4.0 * kh1) + 4.0 / (2.0**0.75 * kh2)


# ---------------------------------------------------------------- the whole law at one instant


@dataclass(frozen=True)
class LawOutput:
    """The law evaluated at one instant; per-agent arrays have n rows."""

    edges: EdgeState
    u: np.ndarray  # (n, 2) m/s
    du: np.ndarray  # (n, 2) m/s^2
    theta_id: np.ndarray  # (n,) rad
    theta_id_dot: np.ndarray  # (n,) rad/s
    e_theta: np.ndarray  # (n,) rad, wrap(theta - theta_id)
    v: np.ndarray  # (n,) m/s, |u| / cos(e_theta)
    w: np.ndarray  # (n,) rad/s
    pdot: np.ndarray  # (n, 2) m/s, v (cos theta, sin theta)


def evaluate(P: np.ndarray, Pdot: np.ndarray, theta: np.ndarray, agents: np.ndarray,
             p: EdgeParams, h: HeadingParams, t: float, v0: np.ndarray,
             a0: np.ndarray) -> LawOutput:
    """The published law for the agents ``agents`` (vertex indices) at performance time t.

    P, Pdot: (V, 2) vertex positions and velocities; the rows of ``agents`` in Pdot are
    ignored and replaced by each agent's own velocity v_i (cos theta_i, sin theta_i), which the
    feed-forward needs. theta (n,) headings; v0, a0: target velocity and acceleration seen by
    each agent, (n, 2) or (2,).
    """
    st = edge_state(P, p, t)
    u = virtual_input(st, p, P.shape[0], agents, v0)
    theta_id = desired_heading(u)
    e = wrap_pi(theta - theta_id)
    v = forward_speed(u[:, 0], u[:, 1], e)
    pdot = np.empty((theta.size, 2))
    pdot[:, 0] = v * np.cos(theta)
    pdot[:, 1] = v * np.sin(theta)
    Pd = np.array(Pdot, dtype=float, copy=True)
    Pd[agents] = pdot
    du = virtual_input_rate(st, p, Pd, agents, a0)
    thd = desired_heading_rate(u, du)
    w = angular_velocity(e, thd, h)
    return LawOutput(st, u, du, theta_id, thd, e, v, w, pdot)


# ---------------------------------------------------------------- per-agent view


@dataclass(frozen=True)
class LocalView:
    """What agent i needs of the graph: its edges re-indexed onto [self, neighbours..., target].

    ``neighbours`` lists the graph neighbours' agent indices (0-based) in the order their
    positions go into the local vertex array; ``edge_rows`` are the global edge rows used.
    """

    agent: int
    neighbours: tuple[int, ...]
    edge_rows: np.ndarray
    edges: EdgeParams
    heading: HeadingParams


def local_view(i: int, p: EdgeParams, h: HeadingParams, n_agents: int) -> LocalView:
    """Agent i's slice of scenario-level parameters (vertex N is the target)."""
    rows = np.flatnonzero((p.a == i) | (p.b == i))
    nbrs: list[int] = []
    for r in rows:
        other = int(p.b[r] if p.a[r] == i else p.a[r])
        if other != n_agents and other not in nbrs:
            nbrs.append(other)
    local_index = {i: 0, n_agents: len(nbrs) + 1}
    local_index.update({j: k + 1 for k, j in enumerate(nbrs)})
    a = np.array([local_index[int(x)] for x in p.a[rows]], dtype=np.intp)
    b = np.array([local_index[int(x)] for x in p.b[rows]], dtype=np.intp)
    return LocalView(i, tuple(nbrs), rows, p.take(rows, a, b), h.take(np.array([i])))


def evaluate_local(view: LocalView, p_i: np.ndarray, theta_i: float, p_nbrs: np.ndarray,
                   v_nbrs: np.ndarray, p0: np.ndarray, v0: np.ndarray, a0: np.ndarray,
                   t: float) -> LawOutput:
    """The law for one agent from its own pose, its neighbours' and the target's states.

    p_nbrs, v_nbrs: (k, 2) in ``view.neighbours`` order; p0, v0, a0: (2,) target position,
    velocity and acceleration. The same ``evaluate`` runs underneath.
    """
    P = np.vstack([np.reshape(p_i, (1, 2)), np.reshape(p_nbrs, (-1, 2)), np.reshape(p0, (1, 2))])
    Pdot = np.vstack([np.zeros((1, 2)), np.reshape(v_nbrs, (-1, 2)), np.reshape(v0, (1, 2))])
    return evaluate(P, Pdot, np.array([theta_i], dtype=float), np.array([0]), view.edges,
                    view.heading, t, np.reshape(v0, (1, 2)), np.reshape(a0, (1, 2)))


def stack(edges: list[EdgeParams], headings: list[HeadingParams],
          vertex_offsets: list[int] | np.ndarray) -> tuple[EdgeParams, HeadingParams]:
    """Several graphs as one: edge indices shifted by each graph's vertex offset, every other
    per-edge and per-agent array concatenated in order."""
    cat = np.concatenate
    fields = [f.name for f in dataclasses.fields(EdgeParams) if f.name not in ("a", "b")]
    ep = EdgeParams(cat([e.a + o for e, o in zip(edges, vertex_offsets)]),
                    cat([e.b + o for e, o in zip(edges, vertex_offsets)]),
                    *(cat([getattr(e, f) for e in edges]) for f in fields))
    hp = HeadingParams(*(cat([getattr(h, f.name) for h in headings])
                         for f in dataclasses.fields(HeadingParams)))
    return ep, hp


def tile(p: EdgeParams, h: HeadingParams, count: int,
         n_vertices: int) -> tuple[EdgeParams, HeadingParams]:
    """``count`` independent copies of one graph on a stacked vertex array (count * V, 2).

    Used to evaluate the law at many instants (or many scenarios of the same shape) in one call.
    """
    return stack([p] * count, [h] * count, np.arange(count, dtype=np.intp) * n_vertices)
