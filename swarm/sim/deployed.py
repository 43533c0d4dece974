"""Deployed-mode simulation: every agent's onboard core, simulated sensing, exact unicycles.

Each control period: every agent and the target tracker publish (``swarm.sim.sensing``), the
mesh delivers what has arrived, and one ``swarm.onboard.core.BatchCore`` steps every agent of
every scenario in the batch, the same code the onboard agent runs (Kalman tracks, loss and
staleness policy, phase machine, controller). The commanded (v, w) is held for the period and
each unicycle drives its exact arc; every edge is checked against its hard limits at every
substep (at most ``MAX_SUBSTEP_S``), not only at the samples. Many scenarios with one control
rate run as one batch; a single scenario is a batch of one.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from swarm.core.controller import Status
from swarm.core.geometry import arc, edge_lengths, wrap_angle
from swarm.core.motion import TargetMotion
from swarm.onboard.core import MAX_AHEAD_S, BatchCore, BatchInputs
from swarm.onboard.inputs import Action
from swarm.scenario import ScenarioModel
from swarm.sim.result import Checks, SimResult, Trajectory, check_duration
from swarm.sim.sensing import DelayLine, LinkParams

MAX_SUBSTEP_S = 0.005  # integration substep for the limit checks


@dataclass(frozen=True)
class Response:
    """How the simulated vehicles follow a command and report back: the commanded (v, w) takes
    effect ``delay_periods`` control periods late (the link's latency) and the vehicle's speed
    and turn rate follow it with a first-order lag of ``lag_s`` (s), as the mock vehicle's do,
    the speed changing at most at the scenario's ``vehicle.max_accel`` and the turn rate at
    its ``vehicle.max_turn_accel_deg`` where ``accel_limited`` (the mock's rule too: no
    vehicle stops or swings round at once); each agent gets its own
    pose ``own_age_periods`` periods old, stamped so (the telemetry's age). The default is the
    paper's exact unicycle, known at once."""

    lag_s: float = 0.0
    delay_periods: int = 0
    own_age_periods: int = 0
    accel_limited: bool = False
    # > 0: a PX4 rover's steering (docs/vehicle.md): the turn is sent as a bearing led by
    # w / bearing_gain (RO_YAW_P, 1/s) from the heading at the send; its yaw setpoint slews to
    # it at the scenario's max_turn_rate (RO_YAW_RATE_LIM as the scenario's mocks carry) and
    # its yaw controller asks bearing_gain x (slewed setpoint - heading), within that rate
    bearing_gain: float = 0.0
    # s: within its period a command acts this much after it is sent (the autopilot's loop
    # takes a setpoint at its next pass: up to one loop period; the worst case is taken)
    loop_delay_s: float = 0.0

    @property
    def plan_ahead_s(self) -> float:
        """What the agents' cores plan ahead for it (the agent's ``_plan_ahead``: the loop
        delay, at most MAX_AHEAD_S), s."""
        return min(self.loop_delay_s, MAX_AHEAD_S)


# the vehicle responses a campaign can run with: the paper's exact unicycle, the mock
# vehicle's (mock_vehicle --lag default 0.1 s, braking at the scenario's max_accel, turning
# up to its max_turn_accel_deg, a setpoint taken at the next pass of ArduPilot Rover's 50 Hz
# loop, the slower of the two), and the mock's PX4 rover (the SIH airframe's RO_YAW_P 5, its
# rover module's 100 Hz loop)
VEHICLES = {"exact": Response(),
            "mock": Response(lag_s=0.1, accel_limited=True, loop_delay_s=0.02),
            "px4-rover": Response(lag_s=0.1, accel_limited=True, bearing_gain=5.0,
                                  loop_delay_s=0.01)}


@dataclass
class _Layout:
    """Index arrays of a batch of scenarios (A agents, B targets, E edges, T tracks)."""

    agent_off: np.ndarray  # (B,) first global agent index of each scenario
    n_agents: int
    edge_a: np.ndarray  # (E,) global vertex indices (agents 0..A-1, targets A..A+B-1)
    edge_b: np.ndarray
    edge_scn: np.ndarray  # (E,) scenario of each edge
    agent_scn: np.ndarray  # (A,)
    edge_off: list[int]  # first edge of each scenario
    track_src: np.ndarray  # (T,) global publisher of each track (agent, or A + target)


def _layout(models: list[ScenarioModel], core: BatchCore) -> _Layout:
    ns = [m.n for m in models]
    agent_off = np.cumsum([0] + ns[:-1])
    A = int(sum(ns))
    agent_scn = np.repeat(np.arange(len(models)), ns)
    ea = [m.edges[:, 0] + off for m, off in zip(models, agent_off)]
    eb = [np.where(m.edges[:, 1] == m.n, A + s, m.edges[:, 1] + agent_off[s])
          for s, m in enumerate(models)]
    es = [np.full(m.edges.shape[0], s) for s, m in enumerate(models)]
    scn = agent_scn[core.track_owner]
    src = np.where(core.track_source == 0, A + scn, agent_off[scn] + core.track_source - 1)
    cat = np.concatenate
    return _Layout(agent_off, A, cat(ea), cat(eb), cat(es), agent_scn,
                   list(np.cumsum([0] + [m.edges.shape[0] for m in models])), src)


def _stack_targets(models: list[ScenarioModel]) -> TargetMotion:
    t = [m.target for m in models]
    return TargetMotion(np.array([x.p_init for x in t]), np.array([x.offset for x in t]),
                        np.array([x.amplitude for x in t]), np.array([x.omega for x in t]),
                        np.array([x.phase for x in t]))


class _Log:
    """Logged samples of every agent, and the running constraint checks per scenario."""

    def __init__(self, models, lay: _Layout, n_steps: int, n_sub: int, log_every: int):
        A, B = lay.n_agents, len(models)
        T = n_steps * n_sub // log_every + 1
        self.t = np.empty(T)
        self.p = np.empty((T, A, 2))
        self.th, self.v, self.w, self.e = (np.empty((T, A)) for _ in range(4))
        self.s = np.empty((T, A), dtype=np.int8)
        self.k = 0
        self.sub = 0
        self.every = log_every
        cat = np.concatenate
        self.d_min = cat([m.d_min for m in models])
        self.d_max = cat([m.d_max for m in models])
        p = [m.edge_params for m in models]
        self.d_star, self.xi_u, self.xi_o = (cat([getattr(x, f) for x in p])
                                             for f in ("d_star", "xi_under", "xi_over"))
        self.beta0, self.beta_inf, self.gamma = (cat([getattr(x, f) for x in p])
                                                 for f in ("beta0", "beta_inf", "gamma"))
        self.min_margin = np.full(lay.edge_a.size, np.inf)
        self.hard = np.zeros(B, dtype=np.int64)
        self.funnel = np.zeros(B, dtype=np.int64)
        self.nans = np.zeros(B, dtype=np.int64)
        self.first: list[str | None] = [None] * B

    def sample(self, t, p, th, v, w, e, s) -> None:
        k = self.k
        self.t[k], self.p[k], self.th[k] = t, p, th
        self.v[k], self.w[k], self.e[k], self.s[k] = v, w, e, s
        self.k += 1

    def substeps(self, ts, ps, ths, v, w, e, s) -> None:
        for j in range(ts.size):
            self.sub += 1
            if self.sub % self.every == 0:
                self.sample(ts[j], ps[j], ths[j], v, w, e, s)

    def check(self, models, lay: _Layout, ts: np.ndarray, d: np.ndarray) -> None:
        """Hard limits and the nominal funnel at substep times ts (S,), lengths d (S, E)."""
        B = len(models)
        margin = np.minimum(d - self.d_min, self.d_max - d)
        finite = np.isfinite(d)
        margin = np.where(finite, margin, -np.inf)
        self.min_margin = np.minimum(self.min_margin, margin.min(axis=0))
        bad = margin <= 0.0
        if bad.any():
            per_scn = np.bincount(lay.edge_scn, bad.sum(axis=0), B).astype(np.int64)
            for s in np.flatnonzero(per_scn):
                if self.first[s] is None:
                    j, e = np.argwhere(bad[:, lay.edge_scn == s])[0]
                    ee = lay.edge_off[s] + e
                    self.first[s] = (f"edge {models[s].names[e]} at t = {ts[j]:.4f} s: d = "
                                     f"{d[j, ee]:.4f} m outside ({self.d_min[ee]:g}, "
                                     f"{self.d_max[ee]:g})")
            self.hard += per_scn
        self.nans += np.bincount(lay.edge_scn, (~finite).sum(axis=0), B).astype(np.int64)
        beta = (self.beta0 - self.beta_inf) * np.exp(-self.gamma * ts[:, None]) + self.beta_inf
        xi = (d * d - self.d_star**2) / beta
        out_f = ~((xi > -self.xi_u) & (xi < self.xi_o))
        self.funnel += np.bincount(lay.edge_scn, out_f.sum(axis=0), B).astype(np.int64)


def simulate_deployed(model: ScenarioModel, duration: float | None = None,
                      seed: int = 0, response: Response = Response()) -> SimResult:
    """Run every agent's onboard core at vehicle.control_rate_hz on one scenario."""
    return simulate_deployed_many([model], duration, seed, response)[0]


def _publish(lay: _Layout, p, theta, v, p0, noise_p, noise_v, rng) -> tuple:
    """This period's message to every track: (z (T, 2, 2), has_vel (T,))."""
    A = lay.n_agents
    vel = np.concatenate([v[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1),
                          np.full((p0.shape[0], 2), np.nan)])
    pos = np.concatenate([p, p0])
    pos = pos + rng.standard_normal(pos.shape) * noise_p[:, None]
    vel = vel + rng.standard_normal(vel.shape) * noise_v[:, None]
    z = np.stack([pos, vel], axis=-1)[lay.track_src]  # (T, axis, p/v)
    return z, lay.track_src < A


@dataclass
class Bearing:
    """A PX4 rover's steering state over one period (Response.bearing_gain): the bearing it
    was sent (K,) rad, its slewed yaw setpoint (K,) rad (carried from period to period), the
    gain (1/s) and the slew rate = turn-rate limit (K,) rad/s."""

    target: np.ndarray
    slewed: np.ndarray
    gain: float
    rate: np.ndarray

    def turn_rate(self, theta: np.ndarray, h: float) -> np.ndarray:
        """The yaw-rate setpoint after h s at headings theta (RoverControl::attitudeControl:
        the setpoint slews toward the bearing, or is the bearing when that is nearer)."""
        adj = self.slewed + np.clip(wrap_angle(self.target - self.slewed), -self.rate * h,
                                    self.rate * h)
        nearer = np.abs(wrap_angle(adj - theta)) > np.abs(wrap_angle(self.target - theta))
        self.slewed = np.where(nearer, self.target, adj)
        return np.clip(self.gain * wrap_angle(self.slewed - theta), -self.rate, self.rate)


@dataclass
class Held:
    """The command a vehicle still follows for the first ``until_s`` of a period (the one sent
    a period before, which the autopilot's loop has not replaced yet): (v, w) (K,) m/s, rad/s,
    and a PX4 rover's bearing then (K,) rad, or None."""

    v: np.ndarray
    w: np.ndarray
    until_s: float
    bearing_target: np.ndarray | None = None


def _respond(p: np.ndarray, theta: np.ndarray, va: np.ndarray, wa: np.ndarray,
             v: np.ndarray, w: np.ndarray, tau: np.ndarray, lag_s: float,
             amax: np.ndarray | None = None, wacc: np.ndarray | None = None,
             bearing: Bearing | None = None, held: Held | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Poses (S, K, 2), headings (S, K) at the substep times tau of a period commanded (v, w)
    from actual speed and turn rate (va, wa), which follow with the first-order lag (the speed
    by at most amax (K,) m/s^2, the turn rate by at most wacc (K,) rad/s^2, where given; the
    turn rate toward a PX4 rover's yaw controller's instead of w, with a bearing); with
    ``held``, its command until held.until_s and (v, w) after it. Returns the poses with the
    actual (va, wa) at the period's end. Exact arcs when lag_s is 0 and amax, wacc, bearing
    and held are None."""
    if lag_s <= 0.0 and amax is None and wacc is None and bearing is None and held is None:
        ps, ths = arc(p, theta, v, w, tau)
        return ps, ths, v, w
    ps, ths = np.empty((tau.size, *p.shape)), np.empty((tau.size, theta.size))
    target = bearing.target if bearing is not None else None
    prev = 0.0
    for k, tk in enumerate(tau):
        # a substep the held command's end falls in is driven in two pieces
        cuts = [held.until_s] if held is not None and prev < held.until_s < tk else []
        for t0, t1 in zip([prev, *cuts], [*cuts, tk]):
            old = held is not None and t1 <= held.until_s
            vc, wc = (held.v, held.w) if old else (v, w)
            if bearing is not None:
                bearing.target = held.bearing_target if old else target
            p, theta, va, wa = _follow(p, theta, va, wa, vc, wc, t1 - t0, lag_s, amax, wacc,
                                       bearing)
        ps[k], ths[k] = p, theta
        prev = tk
    if bearing is not None:
        bearing.target = target
    return ps, ths, va, wa


def _follow(p, theta, va, wa, v, w, h: float, lag_s: float, amax, wacc, bearing):
    """One piece of ``_respond``: h s toward (v, w) from (va, wa); the pose and (va, wa)."""
    a = 1.0 - math.exp(-h / lag_s) if lag_s > 0.0 else 1.0
    dv = a * (v - va)
    if amax is not None:
        dv = np.clip(dv, -amax * h, amax * h)
    if bearing is not None:
        w = bearing.turn_rate(theta, h)
    dw = a * (w - wa)
    if wacc is not None:
        dw = np.clip(dw, -wacc * h, wacc * h)
    va, wa = va + dv, wa + dw
    q, th = arc(p, theta, va, wa, np.array([h]))
    return q[0], th[0], va, wa


def simulate_deployed_many(models: list[ScenarioModel], duration: float | None = None,
                           seed: int = 0, response: Response = Response()) -> list[SimResult]:
    """Run several scenarios with the same control rate as one vectorised batch."""
    core = BatchCore([(m, list(range(m.n))) for m in models])
    core.ahead_s = response.plan_ahead_s
    dt = core.dt
    what = "sim.duration" if duration is None else "--duration"
    if duration is None and len({m.scenario.sim.duration_s for m in models}) > 1:
        raise ValueError("scenarios of one batch must share their duration (or give one)")
    duration = models[0].scenario.sim.duration_s if duration is None else duration
    check_duration(duration, max(m.scenario.sim.log_rate_hz for m in models),
                   sum(m.n for m in models), sum(len(m.names) for m in models), what)
    n_steps = int(round(duration / dt))
    n_sub = max(1, math.ceil(dt / MAX_SUBSTEP_S))
    log_rate = max(m.scenario.sim.log_rate_hz for m in models)
    log_every = max(1, int(round(n_sub / max(1.0, log_rate * dt))))
    tau = np.arange(1, n_sub + 1) / n_sub * dt
    lay = _layout(models, core)
    A = lay.n_agents
    scn = lay.agent_scn[core.track_owner]
    line = DelayLine(LinkParams.of([m.scenario for m in models], scn), dt, duration)
    src_scn = np.r_[lay.agent_scn, np.arange(len(models))]
    noise_p = np.array([m.scenario.sensing.position_noise_m for m in models])[src_scn]
    noise_v = np.array([m.scenario.sensing.velocity_noise_m_s for m in models])[src_scn]
    targets = _stack_targets(models)
    amax = np.array([m.scenario.vehicle.max_accel_m_s2 for m in models])[lay.agent_scn]
    wacc = np.array([m.scenario.vehicle.max_turn_accel_rad_s2 for m in models])[lay.agent_scn]
    rng = np.random.default_rng(seed)
    p = np.concatenate([m.p_init for m in models])
    theta = np.concatenate([m.theta_init for m in models])
    steer = None
    if response.bearing_gain > 0.0:
        wmax = np.array([m.scenario.vehicle.max_turn_rate_rad_s for m in models])[lay.agent_scn]
        steer = Bearing(theta.copy(), theta.copy(), response.bearing_gain, wmax)
    v = np.zeros(A)
    va, wa = np.zeros(A), np.zeros(A)  # the vehicles' actual speed and turn rate
    late = deque([(np.zeros(A), np.zeros(A))] * response.delay_periods)
    taken = (np.zeros(A), np.zeros(A))  # the command the autopilots' loops act on
    seen = deque()  # the poses the agents are told, oldest first
    log = _Log(models, lay, n_steps, n_sub, log_every)
    n_sat = np.zeros(A, dtype=np.int64)
    n_fb = np.zeros(A, dtype=np.int64)
    ones = np.ones(A, dtype=bool)
    for k in range(n_steps):
        t = k * dt
        z, hv = _publish(lay, p, theta, va, targets.position(t), noise_p, noise_v, rng)
        line.send(k, t, z, hv, rng)
        track, ts, zz, hvv = line.deliver(t)
        seen.append((t, p, theta, va))
        if len(seen) > response.own_age_periods + 1:
            seen.popleft()
        t_own, p_own, th_own, v_own = seen[0]
        aged = response.own_age_periods > 0
        moving = aged or core.ahead_s > 0.0  # the own velocity: the pose carried with it
        out = core.step(BatchInputs(
            now=t, x=p_own[:, 0], y=p_own[:, 1], heading=th_own, armed=ones, guided=ones,
            link_ok=ones, own_age=np.full(A, t - t_own) if aged else None,
            own_vx=v_own * np.cos(th_own) if moving else None,
            own_vy=v_own * np.sin(th_own) if moving else None,
            z=core.layer, landed=~core.copter,  # planar: copters fly at their layers
            obs_track=track, obs_t=ts, obs_z=zz, obs_has_vel=hvv,
            action=np.full(A, Action.START if k == 0 else Action.NONE)))
        v = np.where(out.stream, out.v, 0.0)
        w = np.where(out.stream, out.w, 0.0)
        n_sat += (out.status == Status.SATURATED) | (out.status == Status.FUNNEL_RELAXED)
        n_fb += out.status == Status.FALLBACK
        if k == 0:
            log.sample(0.0, p, theta, v, w, out.e_theta, out.status)
        late.append((v, w))
        vc, wc = late.popleft()
        held = None
        if response.loop_delay_s > 0.0:  # the previous command until the loop takes this one
            # at most a period: a loop slower than the control rate acts a period late
            held = Held(*taken, min(response.loop_delay_s, dt),
                        None if steer is None else steer.target.copy())
            taken = (vc, wc)
        if steer is not None:  # sent as a bearing led from the heading of now (the link's)
            steer.target = theta + wc / response.bearing_gain
        ps, ths, va, wa = _respond(p, theta, va, wa, vc, wc, tau, response.lag_s,
                                   *((amax, wacc) if response.accel_limited else (None, None)),
                                   steer, held)
        # every substep is checked
        sub_t = t + tau
        Vs = np.concatenate([ps, np.stack([targets.position(x) for x in sub_t])], axis=1)
        log.check(models, lay, sub_t, edge_lengths(Vs, lay.edge_a, lay.edge_b))
        log.substeps(sub_t, ps, ths, v, w, out.e_theta, out.status)
        p, theta = ps[-1], wrap_angle(ths[-1])
    extras = {"control_rate_hz": 1.0 / dt, "substeps_per_period": n_sub, "seed": seed,
              "batch_size": len(models), "messages_sent": line.sent,
              "messages_dropped": line.dropped, "messages_overflowed": line.overflowed}
    return [_result(m, s, lay, log, core, n_steps * n_sub, n_steps, n_sat, n_fb, extras)
            for s, m in enumerate(models)]


def _result(m: ScenarioModel, s: int, lay: _Layout, log: _Log, core: BatchCore, steps: int,
            n_steps: int, n_sat, n_fb, extras) -> SimResult:
    a = slice(int(lay.agent_off[s]), int(lay.agent_off[s]) + m.n)
    es = slice(lay.edge_off[s], lay.edge_off[s + 1])
    lt = log.t[:log.k]
    P0 = m.target.position(lt)
    Vall = np.concatenate([log.p[:log.k, a], P0[:, None, :]], axis=1)
    checks = Checks(steps=steps, hard_violations=int(log.hard[s]),
                    min_hard_margin_m=float(log.min_margin[es].min()),
                    funnel_violations=int(log.funnel[s]), nan_count=int(log.nans[s]),
                    first_violation=log.first[s])
    traj = Trajectory(t=lt, p=log.p[:log.k, a], theta=wrap_angle(log.th[:log.k, a]), p0=P0,
                      v0=m.target.velocity(lt), v=log.v[:log.k, a], w=log.w[:log.k, a],
                      d=edge_lengths(Vall, m.edges[:, 0], m.edges[:, 1]),
                      # the controller's e_theta of the held sample (fallback, hold: pi)
                      e_theta=np.nan_to_num(log.e[:log.k, a], nan=math.pi),
                      status=log.s[:log.k, a].astype(int))
    c = core.controller
    tr = core.tracks
    mine = (lay.agent_scn[core.track_owner] == s)
    agent_steps = max(1, n_steps * m.n)
    out = {**extras,
           "funnel_relaxed_s": float(np.max(c.relaxed_s[a])),
           "funnel_relaxed_s_per_agent": [float(x) for x in c.relaxed_s[a]],
           "saturated_fraction": float(n_sat[a].sum()) / agent_steps,
           "fallback_count": int(n_fb[a].sum()),
           "funnel_reinitialisations": int(c.reinit_count[a].sum()),
           "track_rejected": int(tr.rejected[mine].sum()),
           "track_replayed": int(tr.replayed[mine].sum()),
           "track_restarts": int(tr.restarts[mine].sum())}
    return SimResult("deployed", m, traj, checks, True, "", out)
