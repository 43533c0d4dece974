"""Deployed-mode simulation: the controller sampled with a zero-order hold, unicycles exact.

Between samples each unicycle drives the arc of its held (v, w) in closed form; every edge is
checked against its hard limits at every substep (``substeps`` per period), not only at the
samples. What each agent knows of the others and of the target goes through ``[sensing]``:
delay, Gaussian noise and dropout, seeded.
"""

from __future__ import annotations

import math

import numpy as np

from swarm import controller as ctl
from swarm.scenario import ScenarioModel
from swarm.sim import Checks, SimResult, Trajectory, funnel_margin

MAX_SUBSTEP_S = 0.005  # integration substep for the limit checks and the log


def _arc(p: np.ndarray, theta: np.ndarray, v: np.ndarray, w: np.ndarray,
         tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle poses after driving (v, w) for times tau (S,): (S, N, 2) and (S, N)."""
    th = theta[None, :] + w[None, :] * tau[:, None]
    straight = np.abs(w) < 1e-12
    safe_w = np.where(straight, 1.0, w)
    dx = np.where(straight, v * np.cos(theta) * tau[:, None],
                  v / safe_w * (np.sin(th) - np.sin(theta)))
    dy = np.where(straight, v * np.sin(theta) * tau[:, None],
                  v / safe_w * (np.cos(theta) - np.cos(th)))
    return p[None] + np.stack([dx, dy], axis=-1), th


class _Sensing:
    """Delayed, noisy, lossy copies of the true states, one per (receiver, source) link."""

    def __init__(self, model: ScenarioModel, rng: np.random.Generator, dt: float) -> None:
        sc = model.scenario.sensing
        self.cfg = sc
        self.rng = rng
        self.lag = int(round(sc.delay_s / dt))
        self.history: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.held: dict[tuple[int, int], tuple[float, np.ndarray, np.ndarray]] = {}

    def push(self, t: float, pos: np.ndarray, vel: np.ndarray) -> None:
        """Record true states (S, 2) of all sources (agents then target) at sample time t."""
        self.history.append((t, pos.copy(), vel.copy()))
        if len(self.history) > self.lag + 2:
            self.history.pop(0)

    def read(self, receiver: int, source: int) -> tuple[float, np.ndarray, np.ndarray]:
        """(stamp, position, velocity) that receiver holds for source after this sample."""
        t, pos, vel = self.history[max(0, len(self.history) - 1 - self.lag)]
        key = (receiver, source)
        if key in self.held and self.rng.random() < self.cfg.dropout:
            return self.held[key]
        p = pos[source] + self.rng.normal(0.0, self.cfg.position_noise_m, 2)
        v = vel[source] + self.rng.normal(0.0, self.cfg.velocity_noise_m_s, 2)
        self.held[key] = (t, p, v)
        return self.held[key]


def simulate_deployed(model: ScenarioModel, duration: float | None = None,
                      seed: int = 0) -> SimResult:
    """Run the deployed controller at vehicle.control_rate_hz on the scenario."""
    sc = model.scenario
    duration = sc.sim.duration_s if duration is None else duration
    n = model.n
    dt = 1.0 / sc.vehicle.control_rate_hz
    n_steps = int(round(duration / dt))
    n_sub = max(1, math.ceil(dt / min(MAX_SUBSTEP_S, 1.0 / sc.sim.log_rate_hz)))
    tau = np.arange(1, n_sub + 1) / n_sub * dt
    views = [model.local_view(i) for i in range(n)]
    batch = ctl.make_batch(views, model.d_min, model.d_max, sc.control.mu_m)
    limits = ctl.Limits(sc.vehicle.max_speed_m_s, sc.vehicle.max_turn_rate_rad_s, dt)
    c = ctl.BatchController(batch, limits)
    rng = np.random.default_rng(seed)
    sensing = _Sensing(model, rng, dt)

    p = model.p_init.copy()
    theta = model.theta_init.copy()
    v = np.zeros(n)
    w = np.zeros(n)
    T = n_steps * n_sub + 1
    log_t = np.empty(T)
    log_p = np.empty((T, n, 2))
    log_th = np.empty((T, n))
    log_v = np.empty((T, n))
    log_w = np.empty((T, n))
    log_e = np.empty((T, n))
    log_s = np.empty((T, n), dtype=int)
    checks = Checks()
    n_sat = n_fb = 0
    reinit = 0
    k_log = 0
    local_rows = [[i, *view.neighbours, n] for i, view in enumerate(views)]
    for k in range(n_steps):
        t = k * dt
        p0, v0, a0 = model.target.state(t)
        vel = np.vstack([v[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1), v0])
        sensing.push(t, np.vstack([p, p0]), vel)
        P = np.empty((batch.n_vertices, 2))
        Pd = np.zeros((batch.n_vertices, 2))
        stale = np.zeros(n, dtype=bool)
        for i, rows in enumerate(local_rows):
            base = int(batch.self_idx[i])
            P[base] = p[i]
            for off, src in enumerate(rows[1:], start=1):
                stamp, ps, vs = sensing.read(i, src)
                age = t - stamp
                stale[i] |= age > sc.sensing.stale_after_s
                # predict the estimate to the control instant with its own velocity
                P[base + off] = ps + vs * age
                Pd[base + off] = vs
        a0s = np.repeat(a0[None, :], n, axis=0)
        with np.errstate(all="ignore"):
            cmds = c.step_batch(P, Pd, theta, a0s)
        for i in np.flatnonzero(stale):
            cmds[i] = ctl.stale_command()
        v = np.array([cm.v_m_s for cm in cmds])
        w = np.array([cm.w_rad_s for cm in cmds])
        status = np.array([int(cm.status) for cm in cmds])
        e_th = np.array([cm.e_theta_rad for cm in cmds])
        n_sat += sum(cm.saturated for cm in cmds)
        n_fb += int(np.sum(status == ctl.Status.FALLBACK))
        reinit += sum(cm.reinitialised for cm in cmds)
        if k == 0:
            log_t[0], log_p[0], log_th[0] = 0.0, p, theta
            log_v[0], log_w[0], log_e[0], log_s[0] = v, w, e_th, status
            k_log = 1
        # exact arcs between samples; check every substep
        ps, ths = _arc(p, theta, v, w, tau)
        ts = t + tau
        P0s = model.target.position(ts)
        Vs = np.concatenate([ps, P0s[:, None, :]], axis=1)
        rel = Vs[:, model.edges[:, 0]] - Vs[:, model.edges[:, 1]]
        d = np.hypot(rel[..., 0], rel[..., 1])
        checks.update(ts, d, funnel_margin(model, ts, d), model.d_min, model.d_max, model.names)
        sl = slice(k_log, k_log + n_sub)
        log_t[sl], log_p[sl], log_th[sl] = ts, ps, ths
        log_v[sl], log_w[sl], log_e[sl], log_s[sl] = v, w, e_th, status
        k_log += n_sub
        p, theta = ps[-1], ths[-1]
    log_t = log_t[:k_log]
    P0 = model.target.position(log_t)
    Vall = np.concatenate([log_p[:k_log], P0[:, None, :]], axis=1)
    rel = Vall[:, model.edges[:, 0]] - Vall[:, model.edges[:, 1]]
    # heading error of the log: the controller's e_theta of the sample it held (NaN in fallback)
    e_log = np.nan_to_num(log_e[:k_log], nan=math.pi)
    traj = Trajectory(t=log_t, p=log_p[:k_log],
                      theta=np.mod(log_th[:k_log] + np.pi, 2 * np.pi) - np.pi, p0=P0,
                      v0=model.target.velocity(log_t), v=log_v[:k_log], w=log_w[:k_log],
                      d=np.hypot(rel[..., 0], rel[..., 1]), e_theta=e_log,
                      status=log_s[:k_log])
    agent_steps = max(1, n_steps * n)
    extras = {
        "control_rate_hz": sc.vehicle.control_rate_hz,
        "substeps_per_period": n_sub,
        "funnel_relaxed_s": float(np.max(c.relaxed_s)),
        "funnel_relaxed_s_per_agent": [float(x) for x in c.relaxed_s],
        "saturated_fraction": n_sat / agent_steps,
        "fallback_count": n_fb,
        "funnel_reinitialisations": int(reinit),
        "seed": seed,
    }
    return SimResult("deployed", model, traj, checks, True, "", extras)
