"""Go/no-go checks of a scenario before anything moves (pure; rendering is plain text).

Checks, each with its source:
* Definition 1 (feasible formation): d_min < d* < d_max on every edge, every c in (0, 180);
* isostatic desired framework: rank R(p*) = 2N - 1 (Lemmas 5-6), smallest singular value shown;
* Assumption 1 (infinitesimal rigidity at t = 0): rank R(p(0)) = 2N - 1; Psi_bar reported;
* Assumption 2: -e*_under < e(0) < e*_over, i.e. d_min < d(0) < d_max on every edge;
* Theorem 1: |e_theta(0)| < e_bar < 90 deg for every agent; T_max reported;
* deployability (the sampled, rate-limited controller; docs/controller.md): the target must be
  slower than the vehicles with margin, every hard limit must leave room for the motion of
  both ends during one control period, and the desired formation must let a vehicle follow
  another along any of its edges (and pairs without one) at the target's top speed within the
  safety filter's share of the margin (``controller.follow_speed``); how far beyond d* a
  vehicle trailing the target at its top speed settles is reported (``controller.trail_room``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swarm import gnss
from swarm.core import fence as fence_math
from swarm.core import formation, law
from swarm.core.controller import follow_room, follow_speed, trail_room
from swarm.core.geometry import turn_around_travel
from swarm.scenario import ScenarioModel

TARGET_SPEED_FRACTION = 0.8  # max |v0| must not exceed this fraction of the vehicle top speed
TARGET_TURN_FRACTION = 0.8  # nor the target's turn rate this fraction of the vehicle's
LIMIT_PERIODS = 2.0  # hard-limit room needed: both ends moving this many control periods
MIN_SINGULAR_VALUE = 1e-3  # below this the framework is numerically flexible (m)


@dataclass(frozen=True)
class EdgeRow:
    name: str
    d_star: float
    d_min: float
    d_max: float
    d0: float
    e0: float
    lower: float  # -e*_under (m)
    upper: float  # e*_over (m)
    margin: float  # min(d0 - d_min, d_max - d0) (m)


@dataclass
class CheckReport:
    scenario: str
    edges: list[EdgeRow]
    heading_errors_deg: list[float]
    heading_bound_deg: float
    t_max_s: float
    rank_star: int
    sv_star: float
    rank_init: int
    sv_init: float
    psi_bar: float
    target_max_speed: float
    vehicle_max_speed: float
    reasons: list[str] = field(default_factory=list)
    layers_m: list[float] = field(default_factory=list)  # copters: each agent's layer
    gnss_margin_m: float = 0.0  # the largest margin the controller keeps from a hard limit
    fence_vertices: int = 0
    follow_speed: float = math.inf  # m/s: fastest a vehicle can follow another (tightest pair)
    follow_tightest: str = ""  # which pair that is
    trail_lag_m: float = 0.0  # m beyond d* a vehicle trailing the target at top speed settles
    trail_edge: str = ""  # the target edge where that is largest

    @property
    def go(self) -> bool:
        return not self.reasons


def target_max_turn_rate(model: ScenarioModel, samples: int = 2001) -> float:
    """max over one period (or 100 s) of |v0 x a0| / |v0|^2, rad/s."""
    w = model.target.omega[model.target.omega > 0]
    horizon = float(2 * np.pi / w.min()) if w.size else 1.0
    t = np.linspace(0.0, min(horizon, 100.0), samples)
    v = model.target.velocity(t)
    a = model.target.acceleration(t)
    n2 = np.einsum("ij,ij->i", v, v)
    cross = np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where(n2 > 1e-12, cross / np.where(n2 > 1e-12, n2, 1.0), 0.0)
    return float(rate.max())


def run_checks(model: ScenarioModel, mode: str = "exact") -> CheckReport:
    """Every go/no-go check on the scenario's formation, limits and initial state.

    In ``deployed`` mode an initial heading error beyond e_bar is not a no-go: the deployed
    controller's heading recovery handles it (docs/controller.md).
    """
    sc = model.scenario
    reasons: list[str] = []
    # the controller works to the hard limits less the GNSS margin: check against those
    lo, hi = model.d_lo, model.d_hi
    reasons += formation.feasibility_problems(model.d_star, lo, hi,
                                              np.array(sc.formation.separation_deg), model.names)
    rig_star = formation.rigidity(model.p_star, model.edges)
    if not rig_star.isostatic or rig_star.smallest_nonzero_sv < MIN_SINGULAR_VALUE:
        reasons.append(f"desired framework is not isostatic: rank {rig_star.rank} "
                       f"(need {rig_star.expected_rank}), smallest singular value "
                       f"{rig_star.smallest_nonzero_sv:.3g}")
    V0 = model.vertices(model.p_init, model.target.p_init)
    rig0 = formation.rigidity(V0, model.edges)
    if not rig0.isostatic or rig0.smallest_nonzero_sv < MIN_SINGULAR_VALUE:
        reasons.append(f"initial framework is not infinitesimally rigid (Assumption 1): rank "
                       f"{rig0.rank} (need {rig0.expected_rank}), smallest singular value "
                       f"{rig0.smallest_nonzero_sv:.3g}")
    e0 = model.d_init - model.d_star
    e_under, e_over = law.error_bounds(model.d_star, lo, hi, e0, sc.control.mu_m)
    rows = []
    for k, nm in enumerate(model.names):
        margin = float(min(model.d_init[k] - lo[k], hi[k] - model.d_init[k]))
        rows.append(EdgeRow(nm, float(model.d_star[k]), float(lo[k]),
                            float(hi[k]), float(model.d_init[k]), float(e0[k]),
                            float(-e_under[k]), float(e_over[k]), margin))
        if not -e_under[k] < e0[k] < e_over[k]:
            reasons.append(f"edge {nm}: initial distance {model.d_init[k]:.3f} m is outside the "
                           f"hard limits ({lo[k]:g}, {hi[k]:g}) m (Assumption 2)")
    reasons += start_too_close(model)
    psi_bar = float(np.sum(np.abs(e0) + sc.control.mu_m))

    # heading errors at t = 0 need the law's u_i(0); outside the limits it is undefined
    ebar = sc.control.heading_error_bound_rad
    head_deg: list[float] = []
    if all(r.lower < r.e0 < r.upper for r in rows):
        Pdot = np.zeros_like(V0)
        Pdot[-1] = model.target.velocity(0.0)
        out = law.evaluate(V0, Pdot, model.theta_init, model.agents, model.edge_params,
                           model.heading_params, 0.0, model.target.velocity(0.0),
                           model.target.acceleration(0.0))
        head_deg = [math.degrees(float(x)) for x in out.e_theta]
        for i, e in enumerate(out.e_theta):
            if not abs(e) < ebar and mode == "exact":
                reasons.append(f"agent {i + 1}: initial heading error {math.degrees(e):.1f} deg "
                               f"is not inside the bound {math.degrees(ebar):g} deg (Theorem 1); "
                               f"the exact law cannot start (the deployed controller recovers)")
    kh1, kh2 = sc.control.heading_gains
    t_max = law.fixed_time_bound(kh1, kh2)

    # deployability of the sampled, rate-limited controller
    veh = sc.vehicle
    vt = model.target.max_speed()
    if vt > TARGET_SPEED_FRACTION * veh.max_speed_m_s:
        reasons.append(f"target too fast: |v0| up to {vt:.2f} m/s, vehicles need a margin: at "
                       f"most {TARGET_SPEED_FRACTION:.0%} of max_speed {veh.max_speed_m_s:g} m/s")
    wt = target_max_turn_rate(model)
    if wt > TARGET_TURN_FRACTION * veh.max_turn_rate_rad_s:
        reasons.append(f"target turns too fast: up to {math.degrees(wt):.1f} deg/s, at most "
                       f"{TARGET_TURN_FRACTION:.0%} of max_turn_rate "
                       f"{math.degrees(veh.max_turn_rate_rad_s):g} deg/s")
    room = LIMIT_PERIODS * 2.0 * veh.max_speed_m_s / veh.control_rate_hz
    turn_room = turn_around_travel(vt, veh.max_turn_rate_rad_s)
    for k, nm in enumerate(model.names):
        slack = min(model.d_star[k] - lo[k], hi[k] - model.d_star[k])
        # on a target edge one end is the vehicle's, the other the target's (turn_room)
        if model.edges[k, 1] == model.n and slack < room / 2 + turn_room:
            reasons.append(f"edge {nm}: hard limits too tight for the vehicles: only {slack:.3f} m "
                           f"between d* and a limit, need {room / 2 + turn_room:.3f} m (the "
                           f"target covers {turn_room:.3f} m while a vehicle turns around, plus "
                           f"{LIMIT_PERIODS:g} control periods of the vehicle at top speed)")
        elif slack < room:
            reasons.append(f"edge {nm}: hard limits too tight for the vehicles: only {slack:.3f} m "
                           f"between d* and a limit, need {room:.3f} m (both ends at "
                           f"{veh.max_speed_m_s:g} m/s for {LIMIT_PERIODS:g} control periods of "
                           f"{1.0 / veh.control_rate_hz:.3f} s)")
    v_follow, tightest, room = follow_limit(model)
    if vt > v_follow:
        need = follow_room(vt, veh.max_accel_m_s2, 1.0 / veh.control_rate_hz)
        reasons.append(f"formation too tight to follow the target: its tightest pair, "
                       f"{tightest}, has {room:.3f} m of room at d*; a vehicle following another "
                       f"along it keeps room to stop (max_accel {veh.max_accel_m_s2:g} m/s^2) "
                       f"within its share, which allows at most {v_follow:.2f} m/s, and the "
                       f"target moves at up to {vt:.2f} m/s (needs {need:.3f} m): widen the "
                       f"limits, slow the target, or raise vehicle.max_accel if the vehicles "
                       f"brake harder")
    # the target-edge room above keeps the turn-around reserve on both sides of d*, so where a
    # trailing vehicle settles (d_min + reserve + a stop) stays inside d_max: only reported
    lag, trail_edge = trail_lag(model)
    if reasons and np.any(model.margin > 0):
        reasons.insert(0, gnss_words(model))
    se, nw = sc.sensing, sc.network
    latency = se.delay_s + nw.delay_ms / 1000.0
    if latency >= se.stale_after_s:
        reasons.append(f"every state arrives {latency:g} s old (sensing.delay_s "
                       f"{se.delay_s:g} s + network.delay_ms {nw.delay_ms:g}), not younger than "
                       f"sensing.stale_after_s {se.stale_after_s:g} s: the controller would stop "
                       f"on stale estimates")
    reasons += layer_reasons(sc.layers_m, veh.min_vertical_separation_m) if sc.copters else []
    reasons += fence_reasons(model)
    return CheckReport(sc.name, rows, head_deg, math.degrees(ebar), t_max, rig_star.rank,
                       rig_star.smallest_nonzero_sv, rig0.rank, rig0.smallest_nonzero_sv,
                       psi_bar, vt, veh.max_speed_m_s, reasons,
                       layers_m=list(sc.layers_m) if sc.copters else [],
                       gnss_margin_m=float(np.max(model.margin)),
                       fence_vertices=len(sc.fence.polygon_m),
                       follow_speed=v_follow, follow_tightest=tightest,
                       trail_lag_m=lag, trail_edge=trail_edge)


def trail_lag(model: ScenarioModel) -> tuple[float, str]:
    """How far beyond d* (m, at least 0) a vehicle straight behind the target at its top speed
    settles, and on which target edge that is largest (the first of equals; "" if the target
    stands still)."""
    held = trail_distances(model)
    lag, edge = max(((d - model.d_star[k], model.names[k]) for k, d in held.items()),
                    key=lambda x: x[0], default=(0.0, ""))
    return max(float(lag), 0.0), edge


def trail_distances(model: ScenarioModel) -> dict[int, float]:
    """Each target edge's distance (m, by edge index) at which a vehicle straight behind the
    target at its top speed settles: the safety filter lets it keep the target's speed toward
    it only ``trail_room`` above the edge's d_min (rule 5: the turn-around reserve and room to
    stop), so it trails there until the target slows. Empty if the target stands still."""
    veh = model.scenario.vehicle
    vt = model.target.max_speed()
    if vt <= 0.0:
        return {}
    room = trail_room(vt, veh.max_accel_m_s2, veh.max_turn_rate_rad_s)
    return {int(k): float(model.d_lo[k] + room)
            for k in np.flatnonzero(model.edges[:, 1] == model.n)}


def follow_limit(model: ScenarioModel) -> tuple[float, str, float]:
    """The fastest (m/s) the safety filter lets a vehicle follow (or lead) another straight
    along the tightest distance of the desired formation: an inter-agent edge (the room
    between d* and its nearer limit) or a pair without one (rule 10: the room beyond the
    collision distance); returns (speed, which, room m). The target may move any way, so any
    of them may end up along its motion."""
    veh = model.scenario.vehicle
    dt = 1.0 / veh.control_rate_hz
    inter = model.edges[:, 1] != model.n
    rooms = [(float(min(model.d_star[k] - model.d_lo[k], model.d_hi[k] - model.d_star[k])),
              f"edge {model.names[k]}") for k in np.flatnonzero(inter)]
    linked = {tuple(sorted(e)) for e in model.edges[inter].tolist()}
    p = model.p_star[:model.n]
    lo = model.collision_lo_m
    rooms += [(float(np.hypot(*(p[i] - p[j]))) - lo, f"vehicles {i + 1} and {j + 1} (no edge)")
              for i in range(model.n) for j in range(i + 1, model.n) if (i, j) not in linked]
    if not rooms:
        return math.inf, "", math.inf
    room, which = min(rooms)
    return follow_speed(room, veh.max_accel_m_s2, dt), which, room


def start_too_close(model: ScenarioModel) -> list[str]:
    """Vehicles that share no edge but start closer than rule 10 keeps them (the collision
    distance plus the GNSS margin): the run would begin as a collision (every pair is judged
    by that distance, edges or not); the edges are Assumption 2's."""
    n = model.n
    linked = {(int(min(a, b)), int(max(a, b))) for a, b in model.edges if a < n and b < n}
    lo = model.collision_lo_m
    out = []
    for i, j in zip(*np.triu_indices(n, 1)):
        gap = float(np.hypot(*(model.p_init[i] - model.p_init[j])))
        if (int(i), int(j)) not in linked and not gap > lo:
            out.append(f"vehicles {i + 1} and {j + 1} start {gap:.3f} m apart, within the "
                       f"collision distance {lo:.3f} m (the least d_min between vehicles plus "
                       f"the GNSS margin): place them further apart")
    return out


FENCE_PATH_SAMPLES = 2001
FENCE_CEILING_ROOM_M = 1.0  # a copter layer at least this below the fence's ceiling


def fence_reasons(model: ScenarioModel) -> list[str]:
    """No-go when a start position, the target's planned path over the run or the enclosing
    ring about it (the largest desired target distance, plus the funnel's final width and the
    GNSS margin) leaves the fence, or a copter layer is above its ceiling."""
    sc = model.scenario
    f = sc.fence
    if not f.present:
        return []
    poly = np.array(f.polygon_m)
    out = []
    acc = gnss.fence_margin(sc.gnss.accuracy_m)
    c0 = fence_math.clearance(model.p_init, poly)
    for i in np.flatnonzero(c0 < acc):
        out.append(f"agent {i + 1} starts {'outside' if c0[i] < 0 else 'on'} the fence "
                   f"(clearance {c0[i]:.2f} m, need {acc:.2f} m)")
    ring = model.fence_ring_m
    t = np.linspace(0.0, sc.sim.duration_s, FENCE_PATH_SAMPLES)
    path = np.array([model.target.position(x) for x in t])
    c = fence_math.clearance(path, poly)
    if np.any(c < ring):
        k = int(np.argmax(c < ring))  # the first instant
        where = "leaves the fence" if c[k] < 0 else f"comes within {c[k]:.2f} m of the fence"
        out.append(f"target's planned path {where} at t = {t[k]:.1f} s: the enclosing ring "
                   f"needs {ring:.2f} m inside it (largest desired target distance + final "
                   f"funnel + the fence margin + the target's travel while a vehicle turns "
                   f"around)")
    if sc.copters and f.max_altitude_m > 0:
        for i, z in enumerate(sc.layers_m):
            if z > f.max_altitude_m - FENCE_CEILING_ROOM_M:
                out.append(f"agent {i + 1}: layer {z:g} m is not {FENCE_CEILING_ROOM_M:g} m "
                           f"below the fence ceiling {f.max_altitude_m:g} m")
    return out


def gnss_words(model: ScenarioModel) -> str:
    """The no-go line naming the GNSS accuracy behind the limits' margins."""
    g = model.scenario.gnss
    return (f"GNSS accuracy {g.accuracy_m:g} m per vehicle and {g.target_accuracy_m:g} m for the "
            f"target (preset {g.preset}) leaves too little room between the hard limits: the "
            f"controller keeps {float(np.max(model.margin)):.3g} m ({gnss.MARGIN_SIGMAS:g} sigma "
            f"of both ends) from each limit; the edges below fail with those margins")


def layer_reasons(layers: tuple[float, ...], min_sep: float) -> list[str]:
    """Copters in different layers must be at least min_sep apart vertically (the planar law
    keeps d_min within a layer; two layers closer than that would be neither)."""
    out = []
    for i in range(len(layers)):
        for j in range(i + 1, len(layers)):
            dz = abs(layers[i] - layers[j])
            if 0.0 < dz < min_sep:
                out.append(f"agents {i + 1} and {j + 1}: layers {layers[i]:g} m and "
                           f"{layers[j]:g} m are {dz:g} m apart, less than the minimum vertical "
                           f"separation {min_sep:g} m (use one layer or separate them)")
    return out


def render(rep: CheckReport) -> str:
    """The readable report: one row per edge, then headings, T_max and every no-go reason."""
    lines = [f"scenario {rep.scenario}: {'GO' if rep.go else 'NO-GO'}", ""]
    hdr = (f"{'edge':>5} {'d*':>8} {'d_min':>7} {'d_max':>7} {'d(0)':>8} {'e(0)':>8} "
           f"{'-e*_u':>8} {'e*_o':>8} {'margin':>8}")
    lines += [hdr, "-" * len(hdr)]
    for r in rep.edges:
        lines.append(f"{r.name:>5} {r.d_star:8.4f} {r.d_min:7.3f} {r.d_max:7.3f} {r.d0:8.4f} "
                     f"{r.e0:8.4f} {r.lower:8.4f} {r.upper:8.4f} {r.margin:8.4f}")
    lines.append("(metres; the error bounds are -e*_under < e(0) < e*_over; margin = distance "
                 "of d(0) to the nearer hard limit)")
    if rep.gnss_margin_m > 0:
        lines.append(f"(d_min and d_max include the GNSS margin, up to {rep.gnss_margin_m:.3g} m: "
                     f"the limits the controller works to)")
    if rep.fence_vertices:
        lines.append(f"geofence: {rep.fence_vertices}-vertex polygon checked against the start "
                     f"positions and the target's planned path")
    lines.append("")
    if rep.heading_errors_deg:
        he = "  ".join(f"{i + 1}: {e:+.2f}" for i, e in enumerate(rep.heading_errors_deg))
        lines.append(f"heading errors at t = 0 (deg, bound {rep.heading_bound_deg:g}): {he}")
    else:
        lines.append("heading errors at t = 0: not computed (initial distances outside the "
                     "limits)")
    lines.append(f"fixed-time heading bound T_max = {rep.t_max_s:.3f} s")
    lines.append(f"rigidity: desired rank {rep.rank_star}, smallest singular value "
                 f"{rep.sv_star:.4f}; initial rank {rep.rank_init}, smallest singular value "
                 f"{rep.sv_init:.4f}; Psi_bar = {rep.psi_bar:.3f} m")
    lines.append(f"target top speed {rep.target_max_speed:.3f} m/s, vehicle top speed "
                 f"{rep.vehicle_max_speed:g} m/s")
    if rep.follow_tightest:
        lines.append(f"the formation can follow a target at up to {rep.follow_speed:.3f} m/s "
                     f"(tightest: {rep.follow_tightest})")
    if rep.trail_edge and rep.trail_lag_m > 0.0:
        lines.append(f"a vehicle trailing the target at its top speed settles up to "
                     f"{rep.trail_lag_m:.3f} m beyond d* on its target edge ({rep.trail_edge}; "
                     f"the target's travel while it turns around, and room to stop), until "
                     f"the target slows")
    elif rep.trail_edge:
        lines.append("a vehicle trailing the target at its top speed can hold d* on its "
                     "target edge")
    if rep.layers_m:
        lines.append("copter layers (m above home): " + ", ".join(f"{z:g}" for z in rep.layers_m))
    lines.append("")
    if rep.go:
        lines.append("GO: every check passed")
    else:
        lines.append(f"NO-GO: {len(rep.reasons)} reason(s)")
        lines += [f"  - {r}" for r in rep.reasons]
    return "\n".join(lines)
