"""Simulators: the exact continuous closed loop, and (``deployed``) the sampled controller.

Both integrate unicycles plus the closed-form target, check every edge against its hard limits
at every integration step, log at ``log_rate_hz`` and return a ``SimResult``. The law is the
one in ``swarm.law``; nothing here re-implements an equation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import LSODA

from swarm import law
from swarm.frames import wrap_angle
from swarm.scenario import ScenarioModel

# heading tolerance of the exact integrator (rad): the fixed-time term |sigma_e|^(1/2) is not
# Lipschitz at e = 0, so a tighter heading tolerance only makes the step size chatter (h ~
# sqrt(tol)/k_h2) without changing any observable; 1e-4 rad = 0.006 deg.
HEADING_ATOL_RAD = 1e-4


@dataclass
class Trajectory:
    """Logged samples: T rows. Positions m, angles rad (wrapped), speeds m/s, rates rad/s."""

    t: np.ndarray  # (T,)
    p: np.ndarray  # (T, N, 2)
    theta: np.ndarray  # (T, N)
    p0: np.ndarray  # (T, 2)
    v0: np.ndarray  # (T, 2)
    v: np.ndarray  # (T, N) forward speed applied
    w: np.ndarray  # (T, N) turn rate applied
    d: np.ndarray  # (T, M) edge lengths
    e_theta: np.ndarray  # (T, N) heading error against the law's theta_id
    status: np.ndarray | None = None  # (T, N) controller status codes (deployed only)


@dataclass
class Checks:
    """Constraint checks over every integration (sub)step."""

    steps: int = 0
    hard_violations: int = 0  # (step, edge) pairs outside (d_min, d_max)
    min_hard_margin_m: float = np.inf
    funnel_violations: int = 0  # (step, edge) pairs outside the nominal prescribed funnel
    nan_count: int = 0
    first_violation: str | None = None

    def update(self, t: np.ndarray, d: np.ndarray, xi_margin: np.ndarray | None,
               d_min: np.ndarray, d_max: np.ndarray, names: list[str]) -> None:
        """d (K, M) edge lengths at K instants t (K,); xi_margin (K, M) > 0 inside the funnel."""
        bad_nan = ~np.isfinite(d)
        self.nan_count += int(bad_nan.sum())
        margin = np.minimum(d - d_min, d_max - d)
        margin = np.where(bad_nan, -np.inf, margin)
        self.steps += d.shape[0]
        self.min_hard_margin_m = min(self.min_hard_margin_m, float(margin.min()))
        viol = margin <= 0.0
        n_viol = int(viol.sum())
        if n_viol and self.first_violation is None:
            k, e = np.argwhere(viol)[0]
            self.first_violation = (f"edge {names[e]} at t = {t[k]:.4f} s: d = {d[k, e]:.4f} m "
                                    f"outside ({d_min[e]:g}, {d_max[e]:g})")
        self.hard_violations += n_viol
        if xi_margin is not None:
            self.funnel_violations += int((~(xi_margin > 0.0)).sum())


@dataclass
class SimResult:
    mode: str
    model: ScenarioModel
    traj: Trajectory
    checks: Checks
    completed: bool  # integrated to the end (False: the law left its domain)
    message: str = ""
    extras: dict[str, Any] = field(default_factory=dict)


def funnel_margin(model: ScenarioModel, t: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance of xi = eta / beta(t) to the nominal funnel (-xi_under, xi_over), (K, M)."""
    p = model.edge_params
    beta, _ = law.performance(t[:, None], p.beta0, p.beta_inf, p.gamma)
    xi = (d * d - p.d_star**2) / beta
    return np.minimum(xi + p.xi_under, p.xi_over - xi)


def evaluate_samples(model: ScenarioModel, t: np.ndarray, p: np.ndarray,
                     theta: np.ndarray) -> law.LawOutput:
    """The exact law at T instants in one vectorised call: (T, N, 2) positions, (T, N) headings."""
    T, n = theta.shape
    V = n + 1
    ep, hp = law.tile(model.edge_params, model.heading_params, T, V)
    P = np.concatenate([p, model.target.position(t)[:, None, :]], axis=1).reshape(T * V, 2)
    v0 = model.target.velocity(t)
    a0 = model.target.acceleration(t)
    Pdot = np.zeros((T, V, 2))
    Pdot[:, n] = v0
    agents = (np.arange(T)[:, None] * V + np.arange(n)[None, :]).ravel()
    t_edge = np.repeat(t, model.edges.shape[0])
    t_agent = np.repeat(np.arange(T), n)
    return law.evaluate(P, Pdot.reshape(T * V, 2), theta.ravel(), agents, ep, hp, t_edge,
                        v0[t_agent], a0[t_agent])


class _ExactClosedLoop:
    """dy/dt of the closed loop for y = [p (2N), theta (N)], batched over K states at once.

    The batched form evaluates the law once for K states; it gives the right-hand side (K = 1)
    and a forward-difference Jacobian in a single vectorised call (K = 3N + 1), which keeps the
    stiff solver's Jacobian cheap.
    """

    def __init__(self, model: ScenarioModel) -> None:
        self.model = model
        n = model.n
        self.n = n
        self._tiles = {k: law.tile(model.edge_params, model.heading_params, k, n + 1)
                       for k in (1, 3 * n + 1)}
        self.nfev = 0

    def batch(self, t: float, Y: np.ndarray) -> np.ndarray:
        K = Y.shape[0]
        n = self.n
        ep, hp = self._tiles[K]
        p0, v0, a0 = self.model.target.state(t)
        P = np.empty((K, n + 1, 2))
        P[:, :n] = Y[:, : 2 * n].reshape(K, n, 2)
        P[:, n] = p0
        Pdot = np.zeros((K, n + 1, 2))
        Pdot[:, n] = v0
        agents = (np.arange(K)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
        out = law.evaluate(P.reshape(-1, 2), Pdot.reshape(-1, 2), Y[:, 2 * n:].ravel(), agents,
                           ep, hp, t, v0, a0)
        self.nfev += K
        return np.concatenate([out.pdot.reshape(K, 2 * n), out.w.reshape(K, n)], axis=1)

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        return self.batch(t, y[None, :])[0]

    def jac(self, t: float, y: np.ndarray) -> np.ndarray:
        m = y.size
        h = 1e-7 * np.maximum(np.abs(y), 1.0)
        Y = np.repeat(y[None, :], m + 1, axis=0)
        Y[1:] += np.diag(h)
        F = self.batch(t, Y)
        return ((F[1:] - F[0]) / h[:, None]).T


def simulate_exact(model: ScenarioModel, duration: float | None = None) -> SimResult:
    """Integrate the published closed loop (unicycles + target) with LSODA, checking each step."""
    sc = model.scenario.sim
    duration = sc.duration_s if duration is None else duration
    n = model.n
    y0 = np.concatenate([model.p_init.ravel(), model.theta_init])
    atol = np.concatenate([np.full(2 * n, sc.atol), np.full(n, HEADING_ATOL_RAD)])
    loop = _ExactClosedLoop(model)
    solver = LSODA(loop.rhs, 0.0, y0, duration, rtol=sc.rtol, atol=atol, jac=loop.jac)
    log_t = np.arange(0.0, duration + 1e-9, 1.0 / sc.log_rate_hz)
    log_y = np.empty((log_t.size, y0.size))
    log_y[0] = y0
    k_log = 1
    checks = Checks()
    # steps are checked in vectorised chunks; a chunk that leaves the domain ends the run there
    buf_t: list[float] = [0.0]
    buf_y: list[np.ndarray] = [y0]
    completed, message = True, ""
    while solver.status == "running":
        msg = solver.step()
        if solver.status == "failed":
            completed, message = False, f"integrator failed at t = {solver.t:.4f} s: {msg}"
            break
        buf_t.append(solver.t)
        buf_y.append(solver.y.copy())
        k_end = int(np.searchsorted(log_t, solver.t, side="right"))
        if k_end > k_log:
            dense = solver.dense_output()
            log_y[k_log:k_end] = dense(log_t[k_log:k_end]).T
            k_log = k_end
        if len(buf_t) >= 128 or solver.status != "running":
            t_left = _check_states(model, checks, np.array(buf_t), np.array(buf_y))
            buf_t, buf_y = [], []
            if t_left is not None:
                completed = False
                message = f"the law left its domain at t = {t_left:.4f} s"
                k_log = int(np.searchsorted(log_t, t_left, side="left"))
                break
    if buf_t and completed:
        _check_states(model, checks, np.array(buf_t), np.array(buf_y))
    log_t, log_y = log_t[:k_log], log_y[:k_log]
    traj = _exact_trajectory(model, log_t, log_y)
    return SimResult("exact", model, traj, checks, completed, message,
                     {"integrator": "LSODA", "integrator_steps": checks.steps - 1,
                      "rhs_evaluations": loop.nfev,
                      "rtol": sc.rtol, "atol_m": sc.atol, "atol_heading_rad": HEADING_ATOL_RAD})


def _check_states(model: ScenarioModel, checks: Checks, t: np.ndarray,
                  y: np.ndarray) -> float | None:
    """Record hard-limit and funnel checks for states y (K, 3N) at times t (K,).

    Returns the first time the law's domain was left, or None.
    """
    n = model.n
    p = y[:, : 2 * n].reshape(-1, n, 2)
    P = np.concatenate([p, model.target.position(t).reshape(-1, 1, 2)], axis=1)
    rel = P[:, model.edges[:, 0]] - P[:, model.edges[:, 1]]
    d = np.hypot(rel[..., 0], rel[..., 1])
    fm = funnel_margin(model, t, d)
    # in exact mode the law's domain is the funnel: stop counting at the first step outside it
    outside = np.flatnonzero(np.any(~(fm > 0.0), axis=1))
    k = outside[0] + 1 if outside.size else t.size
    checks.update(t[:k], d[:k], fm[:k], model.d_min, model.d_max, model.names)
    return float(t[outside[0]]) if outside.size else None


def _exact_trajectory(model: ScenarioModel, t: np.ndarray, y: np.ndarray) -> Trajectory:
    n = model.n
    p = y[:, : 2 * n].reshape(-1, n, 2)
    theta = y[:, 2 * n:]
    out = evaluate_samples(model, t, p, theta)
    T = t.size
    P = np.concatenate([p, model.target.position(t)[:, None, :]], axis=1)
    rel = P[:, model.edges[:, 0]] - P[:, model.edges[:, 1]]
    return Trajectory(t=t, p=p, theta=wrap_angle(theta), p0=model.target.position(t),
                      v0=model.target.velocity(t), v=out.v.reshape(T, n), w=out.w.reshape(T, n),
                      d=np.hypot(rel[..., 0], rel[..., 1]), e_theta=out.e_theta.reshape(T, n))
