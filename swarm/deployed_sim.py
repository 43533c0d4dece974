"""Deployed-mode simulation: the controller sampled with a zero-order hold, unicycles exact.

Between samples each unicycle drives the arc of its held (v, w) in closed form; every edge is
checked against its hard limits at every substep (``substeps`` per period), not only at the
samples. What each agent knows of the others and of the target goes through ``[sensing]``:
delay, Gaussian noise and dropout (seeded). Many scenarios with the same control rate run as one
batch (``simulate_deployed_many``): their agents, edges and links are stacked and every step is
one vectorised controller call; a single scenario is a batch of one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm import controller as ctl
from swarm.motion import TargetMotion
from swarm.scenario import ScenarioModel
from swarm.sim import Checks, SimResult, Trajectory

MAX_SUBSTEP_S = 0.005  # integration substep for the limit checks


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


@dataclass
class _Layout:
    """Index arrays of a batch of scenarios."""

    agent_off: np.ndarray  # (B,) first global agent index of each scenario
    n_agents: int  # A
    edge_a: np.ndarray  # (E,) global vertex indices (agents 0..A-1, targets A..A+B-1)
    edge_b: np.ndarray
    edge_scn: np.ndarray  # (E,) scenario of each edge
    agent_scn: np.ndarray  # (A,)
    row_src: np.ndarray  # (V,) controller-batch row -> source (agent or A + target)
    row_self: np.ndarray  # (V,) bool: the agent's own row
    row_recv: np.ndarray  # (V,) receiving agent (global)


def _layout(models: list[ScenarioModel]) -> _Layout:
    ns = [m.n for m in models]
    agent_off = np.cumsum([0] + ns[:-1])
    A = int(sum(ns))
    ea, eb, es, rs, rself, rrecv = [], [], [], [], [], []
    for s, m in enumerate(models):
        off = agent_off[s]
        ea.append(m.edges[:, 0] + off)
        eb.append(np.where(m.edges[:, 1] == m.n, A + s, m.edges[:, 1] + off))
        es.append(np.full(m.edges.shape[0], s))
        for i, view in enumerate(m.local_view(i) for i in range(m.n)):
            srcs = [off + i] + [off + j for j in view.neighbours] + [A + s]
            rs += srcs
            rself += [True] + [False] * (len(srcs) - 1)
            rrecv += [off + i] * len(srcs)
    cat = np.concatenate
    return _Layout(agent_off, A, cat(ea), cat(eb), cat(es),
                   np.repeat(np.arange(len(models)), ns), np.array(rs), np.array(rself),
                   np.array(rrecv))


def _stack_targets(models: list[ScenarioModel]) -> TargetMotion:
    t = [m.target for m in models]
    return TargetMotion(np.array([x.p_init for x in t]), np.array([x.offset for x in t]),
                        np.array([x.amplitude for x in t]), np.array([x.omega for x in t]),
                        np.array([x.phase for x in t]))


def simulate_deployed(model: ScenarioModel, duration: float | None = None,
                      seed: int = 0) -> SimResult:
    """Run the deployed controller at vehicle.control_rate_hz on one scenario."""
    return simulate_deployed_many([model], duration, seed)[0]


def simulate_deployed_many(models: list[ScenarioModel], duration: float | None = None,
                           seed: int = 0) -> list[SimResult]:
    """Run several scenarios with the same control rate as one vectorised batch."""
    rates = {m.scenario.vehicle.control_rate_hz for m in models}
    if len(rates) != 1:
        raise ValueError(f"one batch needs one control rate, got {sorted(rates)}")
    rate = rates.pop()
    B = len(models)
    duration = models[0].scenario.sim.duration_s if duration is None else duration
    dt = 1.0 / rate
    n_steps = int(round(duration / dt))
    log_rate = max(m.scenario.sim.log_rate_hz for m in models)
    n_sub = max(1, math.ceil(dt / MAX_SUBSTEP_S))
    log_every = max(1, int(round(n_sub / max(1.0, log_rate * dt))))
    tau = np.arange(1, n_sub + 1) / n_sub * dt

    batches = [ctl.make_batch([m.local_view(i) for i in range(m.n)], m.d_min, m.d_max,
                              m.scenario.control.mu_m) for m in models]
    lay = _layout(models)
    batch = ctl.concat_batches(batches)
    vmax = np.concatenate([np.full(m.n, m.scenario.vehicle.max_speed_m_s) for m in models])
    wmax = np.concatenate([np.full(m.n, m.scenario.vehicle.max_turn_rate_rad_s)
                           for m in models])
    c = ctl.BatchController(batch, ctl.Limits(vmax, wmax, dt))
    targets = _stack_targets(models)
    A = lay.n_agents
    cat = np.concatenate
    d_min = cat([m.d_min for m in models])
    d_max = cat([m.d_max for m in models])
    nominal = [m.edge_params for m in models]
    d_star = cat([p.d_star for p in nominal])
    xi_u, xi_o = cat([p.xi_under for p in nominal]), cat([p.xi_over for p in nominal])
    beta0, beta_inf = cat([p.beta0 for p in nominal]), cat([p.beta_inf for p in nominal])
    gamma = cat([p.gamma for p in nominal])

    # sensing, per controller row
    sens = [m.scenario.sensing for m in models]
    row_scn = lay.agent_scn[lay.row_recv]
    lag = np.array([int(round(s.delay_s / dt)) for s in sens])[row_scn]
    noise_p = np.array([s.position_noise_m for s in sens])[row_scn]
    noise_v = np.array([s.velocity_noise_m_s for s in sens])[row_scn]
    dropout = np.array([s.dropout for s in sens])[row_scn]
    stale_after = np.array([s.stale_after_s for s in sens])[lay.agent_scn]
    L = int(lag.max()) + 1
    V = lay.row_src.size
    hist_p = np.zeros((L, A + B, 2))
    hist_v = np.zeros((L, A + B, 2))
    hist_t = np.zeros(L)
    held_p = np.zeros((V, 2))
    held_v = np.zeros((V, 2))
    held_t = np.full(V, -np.inf)
    rng = np.random.default_rng(seed)

    p = cat([m.p_init for m in models])
    theta = cat([m.theta_init for m in models])
    v = np.zeros(A)
    w = np.zeros(A)
    T = n_steps * n_sub // log_every + 1
    log_t = np.empty(T)
    log_p = np.empty((T, A, 2))
    log_th, log_v, log_w, log_e = (np.empty((T, A)) for _ in range(4))
    log_s = np.empty((T, A), dtype=np.int8)
    E = lay.edge_a.size
    min_margin = np.full(E, np.inf)
    hard_viol = np.zeros(B, dtype=np.int64)
    funnel_viol = np.zeros(B, dtype=np.int64)
    nan_count = np.zeros(B, dtype=np.int64)
    first: list[str | None] = [None] * B
    n_sat = np.zeros(A, dtype=np.int64)
    n_fb = np.zeros(A, dtype=np.int64)
    reinit = np.zeros(A, dtype=np.int64)
    k_log = 0
    sub = 0
    names_off = [0]
    for m in models:
        names_off.append(names_off[-1] + m.edges.shape[0])
    for k in range(n_steps):
        t = k * dt
        p0, v0, a0 = targets.position(t), targets.velocity(t), targets.acceleration(t)
        heading = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        slot = k % L
        hist_p[slot, :A], hist_p[slot, A:] = p, p0
        hist_v[slot, :A], hist_v[slot, A:] = v[:, None] * heading, v0
        hist_t[slot] = t
        delayed = (np.maximum(k - lag, 0)) % L
        fresh = (rng.random(V) >= dropout) | ~np.isfinite(held_t)
        sp = hist_p[delayed, lay.row_src] + rng.normal(0.0, 1.0, (V, 2)) * noise_p[:, None]
        sv = hist_v[delayed, lay.row_src] + rng.normal(0.0, 1.0, (V, 2)) * noise_v[:, None]
        held_p = np.where(fresh[:, None], sp, held_p)
        held_v = np.where(fresh[:, None], sv, held_v)
        held_t = np.where(fresh, hist_t[delayed], held_t)
        age = t - held_t
        P = held_p + held_v * age[:, None]  # estimates predicted to the control instant
        P[lay.row_self] = p[lay.row_recv[lay.row_self]]
        Pd = np.where(lay.row_self[:, None], 0.0, held_v)
        agent_age = np.zeros(A)
        np.maximum.at(agent_age, lay.row_recv, np.where(lay.row_self, 0.0, age))
        stale = agent_age > stale_after
        with np.errstate(all="ignore"):
            out = c.step_arrays(P, Pd, theta, a0[lay.agent_scn])
        v = np.where(stale, 0.0, out.v)
        w = np.where(stale, 0.0, out.w)
        status = np.where(stale, int(ctl.Status.FALLBACK), out.status)
        e_th = np.where(stale, np.nan, out.e_theta)
        n_sat += out.saturated & ~stale
        n_fb += status == ctl.Status.FALLBACK
        reinit += out.reinit
        if k == 0:
            log_t[0], log_p[0], log_th[0] = 0.0, p, theta
            log_v[0], log_w[0], log_e[0], log_s[0] = v, w, e_th, status
            k_log = 1
        ps, ths = _arc(p, theta, v, w, tau)  # exact arcs; every substep is checked
        ts = t + tau
        P0s = np.stack([targets.position(x) for x in ts])  # (S, B, 2)
        Vs = np.concatenate([ps, P0s], axis=1)
        rel = Vs[:, lay.edge_a] - Vs[:, lay.edge_b]
        d = np.hypot(rel[..., 0], rel[..., 1])  # (S, E)
        margin = np.minimum(d - d_min, d_max - d)
        finite = np.isfinite(d)
        margin = np.where(finite, margin, -np.inf)
        min_margin = np.minimum(min_margin, margin.min(axis=0))
        bad = margin <= 0.0
        if bad.any():
            per_scn = np.bincount(lay.edge_scn, bad.sum(axis=0), B).astype(np.int64)
            for s in np.flatnonzero(per_scn):
                if first[s] is None:
                    j, e = np.argwhere(bad[:, lay.edge_scn == s])[0]
                    ee = names_off[s] + e
                    first[s] = (f"edge {models[s].names[e]} at t = {ts[j]:.4f} s: d = "
                                f"{d[j, ee]:.4f} m outside ({d_min[ee]:g}, {d_max[ee]:g})")
            hard_viol += per_scn
        nan_count += np.bincount(lay.edge_scn, (~finite).sum(axis=0), B).astype(np.int64)
        beta = (beta0 - beta_inf) * np.exp(-gamma * ts[:, None]) + beta_inf
        xi = (d * d - d_star**2) / beta
        out_f = ~((xi > -xi_u) & (xi < xi_o))
        funnel_viol += np.bincount(lay.edge_scn, out_f.sum(axis=0), B).astype(np.int64)
        for j in range(n_sub):
            sub += 1
            if sub % log_every == 0:
                log_t[k_log], log_p[k_log], log_th[k_log] = ts[j], ps[j], ths[j]
                log_v[k_log], log_w[k_log], log_e[k_log], log_s[k_log] = v, w, e_th, status
                k_log += 1
        p, theta = ps[-1], ths[-1]

    results = []
    lt = log_t[:k_log]
    steps_checked = n_steps * n_sub
    for s, m in enumerate(models):
        a = slice(int(lay.agent_off[s]), int(lay.agent_off[s]) + m.n)
        es = slice(names_off[s], names_off[s + 1])
        P0 = m.target.position(lt)
        Vall = np.concatenate([log_p[:k_log, a], P0[:, None, :]], axis=1)
        rel = Vall[:, m.edges[:, 0]] - Vall[:, m.edges[:, 1]]
        checks = Checks(steps=steps_checked, hard_violations=int(hard_viol[s]),
                        min_hard_margin_m=float(min_margin[es].min()),
                        funnel_violations=int(funnel_viol[s]), nan_count=int(nan_count[s]),
                        first_violation=first[s])
        traj = Trajectory(t=lt, p=log_p[:k_log, a],
                          theta=np.mod(log_th[:k_log, a] + np.pi, 2 * np.pi) - np.pi, p0=P0,
                          v0=m.target.velocity(lt), v=log_v[:k_log, a], w=log_w[:k_log, a],
                          d=np.hypot(rel[..., 0], rel[..., 1]),
                          # the controller's e_theta of the held sample (fallback: pi)
                          e_theta=np.nan_to_num(log_e[:k_log, a], nan=math.pi),
                          status=log_s[:k_log, a].astype(int))
        agent_steps = max(1, n_steps * m.n)
        extras = {
            "control_rate_hz": rate,
            "substeps_per_period": n_sub,
            "funnel_relaxed_s": float(np.max(c.relaxed_s[a])),
            "funnel_relaxed_s_per_agent": [float(x) for x in c.relaxed_s[a]],
            "saturated_fraction": float(n_sat[a].sum()) / agent_steps,
            "fallback_count": int(n_fb[a].sum()),
            "funnel_reinitialisations": int(reinit[a].sum()),
            "seed": seed,
            "batch_size": B,
        }
        results.append(SimResult("deployed", m, traj, checks, True, "", extras))
    return results
