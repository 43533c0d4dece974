"""The deployed controller: the paper's law sampled at 10-50 Hz within speed and turn-rate limits.

``BatchController`` computes the commands of K agents at once; the onboard core runs it with
K = 1 and the deployed simulator with every agent of every scenario in a batch (the same code:
``swarm.onboard``). ``Controller`` is the one-agent convenience wrapper. No I/O, no clock reads:
time is an argument. The rules are documented in docs/controller.md:

1. managed funnel: per-edge performance clocks tau_ij that pause while the command saturates or
   the next sample would come within FUNNEL_GUARD of the barrier; an edge whose xi reaches the
   guard is re-initialised around its current error (never beyond the hard limits);
2. the law's u_i from ``swarm.core.law`` with those bounds and clocks;
3. feed-forward priority: u_cmd = v0 + s g with g = u - v0, s in [0, 1] the largest factor with
   |u_cmd| <= SPEED_HEADROOM * max_speed and s |g| dt <= STEP_FRACTION * max_j |e_ij|;
4. heading: the paper's w (and v = |u_cmd| / cos e) while |e| < e_bar; outside, heading recovery:
   turn at the turn-rate limit toward theta_id and drive only the forward component of u_cmd;
5. safety filter on v over the next HOLD_PERIODS periods (as long as a late loop leaves a
   setpoint on the vehicle before the watchdog's zero): each agent keeps, for every edge, its
   own share of the motion within half the margin left to the hard limit (the whole margin
   minus the target's predicted motion on target edges), checked along the arc it will drive;
6. invalid input (NaN, inf, coincident points) -> stop (v = w = 0) with a reason; stale or lost
   estimates are the onboard core's policy (``swarm.onboard.policy``), which uses
   ``stale_command``;
7. released edges (to a neighbour that left the formation): no law term, no funnel, no upper
   limit; the lower limit (collision) is kept by the safety filter;
8. geofence: a candidate speed is safe only if, after the period and a stop from it, the
   vehicle is still its fence margin inside (or no closer than now); when no candidate is
   safe the fallback (best worst-case margin to the limits) may use that margin to give way,
   but crosses the fence line only if nothing inside it is left;
9. a hold that must still give way (``hold_safely``; the onboard core uses it for the fence
   and GNSS-glitch holds): zero through the safety filter with the
   target edges' upper limits released: the vehicle stands still unless something closes
   within a lower limit (or a neighbour drifts toward an upper one), then it moves away as
   best it can, inside its fence.
10-11. every vehicle avoided, and each agent on its side of its triangles (docs/controller.md);
12. an agent with an edge beyond a hard limit (``_back_inside``): no law term (it is not
   defined there), the target's velocity plus feedback along the breached edges, through the
   safety filter, which lets no edge get worse.
13. an agent on the mirror side of a triangle target-neighbour-self that is its to restore
   (``_mirrored``): no law term, the target's velocity plus feedback to its mirror image across
   the line target-neighbour (``_cross_back``), through the heading law and safety filter.

The safety filter's limit rows and rule 11 run compiled where numba is installed
(``swarm.core.kernels``), bit for bit what the numpy code here computes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from swarm.core import fence, kernels, law
from swarm.core.codes import Code
from swarm.core.folds import finite_rows, max_last, min_last
from swarm.core.geometry import arc_integrals, edge_lengths, turn_around_travel, wrap_angle

GIVE_WAY_LANE_M = 2.5  # rule 9: within this of the target's line of motion, get off it
GIVE_WAY_SPEED = 1.5  # ... at this multiple of the target's speed
GIVE_WAY_MIN_SPEED = 0.2  # m/s: a target slower than this has no line of motion
LINE_PENALTY_M = 1e6  # ranks fallback candidates beyond the fence line below every other
# ranks fallback candidates that break a lower limit (collision, an edge's d_min) with room to
# stop below every one that keeps them all, the fence line included: a collision is damage, a
# stretched edge is not
LOWER_PENALTY_M = 1e9
TURN_TIE_M = 0.05  # m: a hard turn against the law's way must beat the other by this much
FUNNEL_GUARD = 0.9  # re-initialise an edge when xi reaches this fraction of its bound
SPEED_HEADROOM = 0.95  # fraction of max_speed the command may use
STEP_FRACTION = 0.25  # one period's feedback motion <= this fraction of the largest edge error
FEEDBACK_RATE = 1.0  # 1/s: and the feedback speed <= this rate times the largest edge error,
# so the formation loop stays slower than the heading loop the unicycle needs to follow it
RECOVERY_EXIT = 0.8  # leave heading recovery once |e| < RECOVERY_EXIT * e_bar
RATE_FILTER_S = 0.1  # s: time constant of the low-pass on the command's period-to-period rate
SAFETY_SHARE = 0.5  # each end of an inter-agent edge may use this share of its margin per period
SAFETY_FLOOR_M = 0.02  # keep at least this much of every margin after a period
ORIENT_FLOOR_M = 1.0  # rule 11: an agent approaches the line of its triangle down to this (m)
N_SPEED_CANDIDATES = 24  # grid of forward speeds the safety filter considers
N_ARC_POINTS = 4  # points along the period's arc at which the filter checks
_SPEED_FRACTIONS = np.linspace(0.0, 1.0, N_SPEED_CANDIDATES)  # of max_speed: the grid
RESPONSE_S = 0.1  # s: a vehicle reaches a new speed command this much later (first-order lag)
# a command may be held this many control periods: a late loop leaves the vehicle on its last
# setpoint until the link's watchdog sends zero (swarm.field.agent uses the same number), so the
# safety filter proves each command for that long, not for one period (issue 13, overload)
HOLD_PERIODS = 2
# ... but the watchdog cannot end a setpoint while the whole process stands still (a throttled
# or swapping computer stops its transmit thread too): then the command stays on the vehicle
# until the next step. So while one of the last LATE_WINDOW control periods took more than
# LATE_PERIODS periods, each command is proven for the longest of them and one period more
# (at most MAX_HOLD_PERIODS periods): a computer that stalled drives as if it may stall again
LATE_WINDOW = 40
LATE_PERIODS = 1.5
MAX_HOLD_PERIODS = 10
# m: a limit row whose distance cannot come this close to its bounds at the fastest candidate
# is safe for every candidate and not evaluated (far beyond the rounding of the arc's quadratic)
CLEAR_M = 1e-4


class Status(Code):
    """Primary status of one control step (higher = more severe)."""

    NOMINAL = 0
    SATURATED = 1
    FUNNEL_RELAXED = 2
    HEADING_RECOVERY = 3
    FALLBACK = 4


class Reason(Code):
    """Why a step fell back, or what limited it."""

    NONE = 0
    INVALID_OWN_STATE = 1
    INVALID_NEIGHBOUR = 2
    INVALID_TARGET = 3
    COINCIDENT = 4
    NO_SAFE_SPEED = 5
    STALE = 6
    BEYOND_LIMITS = 7  # rule 12: an edge beyond a hard limit, driven back inside
    MIRRORED = 8  # rule 13: on the mirror side of a triangle it restores, crossing back


@dataclass(frozen=True)
class Limits:
    max_speed_m_s: float
    max_turn_rate_rad_s: float
    dt_s: float  # control period
    max_accel_m_s2: float = 3.0  # the vehicle's braking: the safety filter keeps room to stop
    # how fast the vehicle's turn rate can change (rad/s^2; inf: at once): the heading law
    # turns towards its desired heading no faster than it can stop on it at this
    max_turn_accel_rad_s2: float = math.inf

    @property
    def horizon_s(self) -> float:
        """How long the safety filter proves a command for: HOLD_PERIODS control periods (s)."""
        return HOLD_PERIODS * self.dt_s


@dataclass(frozen=True)
class Command:
    """Output of one control step for one agent."""

    v_m_s: float
    w_rad_s: float
    status: Status
    reason: Reason
    e_theta_rad: float  # heading error against theta_id of u_cmd (NaN in fallback)
    funnel_paused: bool
    reinitialised: int  # edges re-initialised this step
    saturated: bool  # a speed, turn-rate, step or safety limit shaped the command


@dataclass(frozen=True)
class BatchOutput:
    """One control step of K agents as arrays (K,), fields as in ``Command``."""

    v: np.ndarray
    w: np.ndarray
    status: np.ndarray
    reason: np.ndarray
    e_theta: np.ndarray
    paused: np.ndarray
    reinit: np.ndarray
    saturated: np.ndarray


@dataclass
class FunnelState:
    """Per local edge: constant xi bounds, the performance clock tau (s), and whether the
    bounds were set yet (at an agent's first active step)."""

    xi_under: np.ndarray
    xi_over: np.ndarray
    tau: np.ndarray
    initialised: np.ndarray  # (M,) bool


def _bounds_from_errors(d: np.ndarray, d_star: np.ndarray, d_min: np.ndarray,
                        d_max: np.ndarray, mu: float,
                        beta0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """xi bounds around the current lengths d, capped by the hard limits (paper Section III)."""
    e_under, e_over = law.error_bounds(d_star, d_min, d_max, d - d_star, mu)
    eta_under, eta_over = law.squared_bounds(e_under, e_over, d_star)
    return eta_under / beta0, eta_over / beta0


@dataclass(frozen=True)
class Batch:
    """K agents' local graphs stacked: vertex blocks [self, neighbours..., target] per agent.

    ``self_idx`` (K,) vertex index of each agent; ``target_idx`` (K,) of its target copy; edge
    arrays are the law's ``EdgeParams`` on the stacked vertex array plus hard limits and owner.
    """

    edges: law.EdgeParams
    heading: law.HeadingParams
    d_min: np.ndarray  # (M,)
    d_max: np.ndarray  # (M,)
    owner: np.ndarray  # (M,) which agent (0..K-1) the edge copy belongs to
    is_target_edge: np.ndarray  # (M,) bool
    self_idx: np.ndarray  # (K,)
    target_idx: np.ndarray  # (K,)
    n_vertices: int
    mu: np.ndarray  # (M,) m
    # rule 10: every other vehicle that is not a neighbour, kept at least coll_dmin away by the
    # safety filter only (no law term): vertex of self, of the other, owner, distance (m)
    coll_a: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    coll_b: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    coll_owner: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    coll_dmin: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # rule 11: per edge, the side (+1 / -1) of the line target-neighbour the agent is on in
    # the desired framework (0: a target edge, or no framework given: no constraint)
    orient: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # rule 13: per edge, whether the triangle is this agent's to restore (``restorer``)
    restores: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))


def make_batch(views: list[law.LocalView], d_min: np.ndarray, d_max: np.ndarray,
               mu: float, others: list[int] | None = None,
               collision_m: float = 0.0, p_star: np.ndarray | None = None,
               degrees: np.ndarray | None = None) -> Batch:
    """Stack local views (one per agent) into one batch; d_min/d_max are global per edge.

    Each agent's vertex block is [self, neighbours..., target, others...]: ``others[k]``
    vehicles that are not agent k's neighbours (default none), each kept ``collision_m`` away
    (rule 10). ``p_star`` (N+1, 2), the desired framework with the target last, gives each
    inter-agent edge the side of its triangle with the target that rule 11 keeps; ``degrees``
    (N,), each agent's number of formation neighbours, which end restores it (rule 13)."""
    rows, owner, tgt, self_idx, target_idx, offs = [], [], [], [], [], []
    ca, cb, co, orient, restores = [], [], [], [], []
    off = 0
    for k, v in enumerate(views):
        n_other = others[k] if others else 0
        t_local = len(v.neighbours) + 1
        offs.append(off)
        rows.append(v.edge_rows)
        owner.append(np.full(v.edge_rows.size, k))
        tgt.append(v.edges.b == t_local)
        self_idx.append(off)
        target_idx.append(off + t_local)
        ca += [off] * n_other
        cb += range(off + t_local + 1, off + t_local + 1 + n_other)
        co += [k] * n_other
        off += t_local + 1 + n_other
        glob = (v.agent, *v.neighbours)  # local vertex -> agent index (target: t_local)
        for la, lb in zip(v.edges.a, v.edges.b):
            if p_star is None or lb == t_local or la == t_local:
                orient.append(0.0)
                restores.append(False)
                continue
            other = glob[lb] if la == 0 else glob[la]
            orient.append(side(p_star[-1], p_star[other], p_star[v.agent]))
            restores.append(restorer(v.agent, other, degrees) == v.agent)
    cat = np.concatenate
    edges, heading = law.stack([v.edges for v in views], [v.heading for v in views], offs)
    r = cat(rows)
    return Batch(edges, heading, d_min[r], d_max[r], cat(owner), cat(tgt),
                 np.array(self_idx), np.array(target_idx), off, np.full(r.size, float(mu)),
                 np.array(ca, dtype=np.intp), np.array(cb, dtype=np.intp),
                 np.array(co, dtype=np.intp), np.full(len(ca), float(collision_m)),
                 np.array(orient, dtype=float), np.array(restores, dtype=bool))


def restorer(i: int, j: int, degrees: np.ndarray | None) -> int:
    """Rule 13: which end of the edge i-j (agents, 0-based) crosses back when their triangle
    with the target is flipped: the one with fewer formation neighbours (its neighbour is held
    by its other edges and does not drive away from it as it comes), between equals (or
    without ``degrees``) the later one in the formation's order."""
    if degrees is not None and degrees[i] != degrees[j]:
        return i if degrees[i] < degrees[j] else j
    return max(i, j)


def side(p0: np.ndarray, q: np.ndarray, p: np.ndarray) -> float:
    """+1 if p is left of the directed line p0 -> q, -1 if right, 0 on it."""
    u, r = q - p0, p - p0
    return float(np.sign(u[0] * r[1] - u[1] * r[0]))


def concat_batches(batches: list[Batch]) -> Batch:
    """Several batches (e.g. one per scenario) as one, on a stacked vertex array."""
    cat = np.concatenate
    v_off = np.cumsum([0] + [b.n_vertices for b in batches[:-1]])
    k_off = np.cumsum([0] + [b.self_idx.size for b in batches[:-1]])
    edges, heading = law.stack([b.edges for b in batches], [b.heading for b in batches], v_off)
    return Batch(edges, heading, cat([b.d_min for b in batches]),
                 cat([b.d_max for b in batches]),
                 cat([b.owner + o for b, o in zip(batches, k_off)]),
                 cat([b.is_target_edge for b in batches]),
                 cat([b.self_idx + o for b, o in zip(batches, v_off)]),
                 cat([b.target_idx + o for b, o in zip(batches, v_off)]),
                 int(sum(b.n_vertices for b in batches)), cat([b.mu for b in batches]),
                 cat([b.coll_a + o for b, o in zip(batches, v_off)]),
                 cat([b.coll_b + o for b, o in zip(batches, v_off)]),
                 cat([b.coll_owner + o for b, o in zip(batches, k_off)]),
                 cat([b.coll_dmin for b in batches]), cat([b.orient for b in batches]),
                 cat([b.restores for b in batches]))


class BatchController:
    """The deployed controller for K agents at once (K = 1 onboard). Holds funnel memory.

    ``limits`` may hold one value for all agents or (K,) arrays (agents of several scenarios);
    the control period is common. Every operation is elementwise or a reduction over one
    agent's own edges, so an agent's command does not depend on the other agents in the batch.
    """

    def __init__(self, batch: Batch, limits: Limits) -> None:
        self.b = batch
        self.lim = limits
        m = batch.edges.d_star.size
        k = batch.self_idx.size
        self.vmax = np.broadcast_to(np.asarray(limits.max_speed_m_s, float), (k,)).copy()
        own = batch.owner
        if np.any(np.diff(own) < 0) or np.unique(own).size != k:
            raise ValueError("batch edges must be grouped by owner, every agent owning one")
        self.wmax = np.broadcast_to(np.asarray(limits.max_turn_rate_rad_s, float), (k,)).copy()
        self.amax = np.broadcast_to(np.asarray(limits.max_accel_m_s2, float), (k,)).copy()
        self.wacc = np.broadcast_to(np.asarray(limits.max_turn_accel_rad_s2, float), (k,)).copy()
        self.funnel = FunnelState(np.ones(m), np.ones(m), np.zeros(m), np.zeros(m, dtype=bool))
        self.recovering = np.zeros(k, dtype=bool)
        self.mirrored = np.zeros(k, dtype=bool)  # rule 13: crossing back to its side
        self.u_prev = np.full((k, 2), np.nan)  # rule 3: last period's u_cmd (NaN: none)
        self.du_rate = np.zeros((k, 2))  # rule 3: its low-passed rate, m/s^2
        self.relaxed_s = np.zeros(k)
        self.reinit_count = np.zeros(k, dtype=int)
        self._released = np.zeros(m, dtype=bool)  # this step's released edges (rule 7)
        # this step's vertices that do not avoid us (unheard neighbours, coasted): their edges
        # are kept like target edges, their predicted motion counted, the whole margin ours
        self._lone = np.zeros(batch.n_vertices, dtype=bool)
        self._coll_known = np.ones(batch.coll_b.size, dtype=bool)  # rule 10's heard-of
        # rule 8: (inclusion polygon (V, 2), agent rows, margin m) per fenced group
        self.fences: list[tuple[np.ndarray, np.ndarray, float]] = []
        self.fence_limited = np.zeros(k, dtype=bool)  # the fence cut this step's speed
        # rule 5's arc points: times (S,) s along the horizon the commands are proven for
        self.horizon_s = limits.horizon_s
        self._frac = np.arange(1, N_ARC_POINTS + 1) / N_ARC_POINTS * limits.horizon_s

    def prove_for(self, horizon_s: float) -> None:
        """Prove every command from now on for horizon_s (s; ``proof_horizon``)."""
        if horizon_s != self.horizon_s:
            self.horizon_s = float(horizon_s)
            self._frac = np.arange(1, N_ARC_POINTS + 1) / N_ARC_POINTS * self.horizon_s

    def reset(self, agents: np.ndarray) -> None:
        """Forget the funnel memory of the agents in the boolean mask (K,): a fresh start."""
        e = np.asarray(agents, dtype=bool)[self.b.owner]
        fs = self.funnel
        fs.initialised = fs.initialised & ~e
        fs.tau = np.where(e, 0.0, fs.tau)
        self.recovering = self.recovering & ~agents
        self.mirrored = self.mirrored & ~agents
        self.u_prev = np.where(np.asarray(agents, dtype=bool)[:, None], np.nan, self.u_prev)
        self.relaxed_s = np.where(agents, 0.0, self.relaxed_s)
        self.reinit_count = np.where(agents, 0, self.reinit_count)

    # -------------------------------------------------------------- one period
    def step_batch(self, P: np.ndarray, Pdot: np.ndarray, theta: np.ndarray,
                   a0: np.ndarray) -> list[Command]:
        """``step_arrays`` as one ``Command`` per agent."""
        o = self.step_arrays(P, Pdot, theta, a0)
        return [Command(float(o.v[k]), float(o.w[k]), Status(int(o.status[k])),
                        Reason(int(o.reason[k])), float(o.e_theta[k]), bool(o.paused[k]),
                        int(o.reinit[k]), bool(o.saturated[k])) for k in range(o.v.size)]

    def step_arrays(self, P: np.ndarray, Pdot: np.ndarray, theta: np.ndarray, a0: np.ndarray,
                    active: np.ndarray | None = None,
                    released: np.ndarray | None = None,
                    lone: np.ndarray | None = None) -> BatchOutput:
        """Commands for all K agents from the stacked vertex positions P and velocities Pdot.

        P, Pdot (V, 2): each agent's own row holds its pose position (velocity row ignored), its
        neighbour rows the neighbours' estimates, its target row the target estimate. theta (K,),
        a0 (K, 2) the target acceleration estimate. Rows that are not finite make their agent
        fall back. Only agents in ``active`` (K,) bool, default all, update their funnel memory:
        the others' commands are computed and discarded by the caller. ``released`` (M,) bool:
        edges to a neighbour that left the formation (rule 7). ``lone`` (V,) bool: vertices
        that do not avoid anyone (unheard neighbours, coasted on their last setpoint): the
        safety filter counts their motion and takes the whole margin (rule 5).
        """
        b = self.b
        K = b.self_idx.size
        act = np.ones(K, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        rel = (np.zeros(b.edges.d_star.size, dtype=bool) if released is None
               else np.asarray(released, dtype=bool))
        self._released = rel
        self._lone = (np.zeros(b.n_vertices, dtype=bool) if lone is None
                      else np.asarray(lone, dtype=bool))
        reason, Pc, Pdc, d = self._validate(P, Pdot, theta, a0)
        fallback = reason != Reason.NONE
        reinit, params = self._managed_funnel(d, ~fallback & act)
        if rel.any():  # rule 7: no law term on a released edge
            params = replace(params, k=np.where(rel, 0.0, params.k))
        u_cmd, s_speed, out, du_cmd = self._command(Pc, Pdc, d, params, rel, act)
        v0 = Pdc[b.target_idx]
        back = out & ~fallback
        if back.any():  # rule 12: no law beyond a hard limit; drive back inside instead
            u_cmd = np.where(back[:, None], self._back_inside(Pc, d, v0, rel), u_cmd)
            du_cmd = np.where(back[:, None], 0.0, du_cmd)
            s_speed = np.where(back, 1.0, s_speed)
        mirror, pick = self._mirrored(Pc, act, fallback | back)
        if mirror.any():  # rule 13: no law on the mirror side; cross back to the own side
            u_cmd = self._cross_back(Pc, Pdc, pick, u_cmd)
            du_cmd = np.where(mirror[:, None], 0.0, du_cmd)
            s_speed = np.where(mirror, 1.0, s_speed)
        e, v_nom, w, rec, turn_sat, v_sat = self._heading(u_cmd, du_cmd, theta, act)
        v, w, unsafe, filtered = self._safe_command(Pc, Pdc, d, theta, v_nom, w, fallback)
        v, w, fb, limited, clocks = self._verdict(reason, unsafe, back, mirror, v, w, s_speed,
                                                  turn_sat, v_sat, filtered, rec)
        paused = self._advance_clocks(d, clocks, act)
        status, e = self._status(limited, paused, rec, reason, fb, e)
        return BatchOutput(v, w, status, reason, e, paused, reinit, limited)

    def _verdict(self, reason, unsafe, back, mirror, v, w, s_speed, turn_sat, v_sat, filtered,
                 rec) -> tuple[np.ndarray, ...]:
        """Before the clocks, (K,): ``reason`` (in place) with the safety filter's, rule 12's
        and rule 13's where none came before; the command (m/s, rad/s), zero for a fallback;
        fell back; limited (speed, turn or filter); the funnel clocks to pause."""
        fast = kernels.get()
        if fast is not None:
            return fast.verdict(reason, unsafe, back, mirror, v, w, s_speed, turn_sat, v_sat,
                                filtered, rec, _VERDICT_CODES)
        reason[unsafe & (reason == Reason.NONE)] = Reason.NO_SAFE_SPEED
        reason[back & (reason == Reason.NONE)] = Reason.BEYOND_LIMITS
        reason[mirror & (reason == Reason.NONE)] = Reason.MIRRORED
        fb = (reason != Reason.NONE) & (reason != Reason.NO_SAFE_SPEED) & \
            (reason != Reason.BEYOND_LIMITS) & (reason != Reason.MIRRORED)
        speed_sat = s_speed < 1.0
        limited = speed_sat | turn_sat | v_sat | filtered
        return (np.where(fb, 0.0, v), np.where(fb, 0.0, w), fb, limited,
                limited | rec | fb | mirror)

    def _status(self, limited, paused, rec, reason, fb, e) -> tuple[np.ndarray, np.ndarray]:
        """(K,) the step's Status (the most severe that applies) and heading error (rad; NaN
        for a fallback)."""
        fast = kernels.get()
        if fast is not None:
            return fast.status(limited, paused, rec, reason, fb, e, _STATUS_CODES)
        status = np.full(reason.shape, Status.NOMINAL, dtype=int)
        status[limited] = Status.SATURATED
        status[paused & (status < Status.FUNNEL_RELAXED)] = Status.FUNNEL_RELAXED
        status[rec] = Status.HEADING_RECOVERY
        status[reason != Reason.NONE] = Status.FALLBACK
        return status, np.where(fb, np.nan, e)

    def _command(self, Pc: np.ndarray, Pdc: np.ndarray, d: np.ndarray, params: law.EdgeParams,
                 rel: np.ndarray, act: np.ndarray):
        """Rules 1-3 at the funnel's bounds ``params``: (K, 2) the command u_cmd (m/s), (K,) its
        scale toward the speed cap, (K,) the agents with an edge beyond the funnel's domain
        (a hard-limit breach), (K, 2) the command's rate (m/s^2)."""
        b = self.b
        K = b.self_idx.size
        fast = kernels.get()
        if fast is not None:
            dt = self.lim.dt_s
            beta, _ = law.performance(self.funnel.tau, params.beta0, params.beta_inf,
                                      params.gamma)
            return fast.feedforward(
                Pc, Pdc, params.a, params.b, params.d_star, params.xi_under, params.xi_over,
                params.k, beta, b.self_idx, b.target_idx, b.owner, rel, d,
                SPEED_HEADROOM * self.vmax, min(STEP_FRACTION / dt, FEEDBACK_RATE),
                dt / (RATE_FILTER_S + dt), dt, self.u_prev, self.du_rate, act)
        st = law.edge_state(Pc, params, self.funnel.tau)
        # outside the (re-initialised) box only for hard-limit breaches: fall back
        out = np.bincount(b.owner, ~st.in_domain & ~rel, K) > 0
        u_cmd, s_speed = self._feedforward(st, params, Pdc, d)
        return u_cmd, s_speed, out, self._command_rate(u_cmd, act)

    def _back_inside(self, P: np.ndarray, d: np.ndarray, v0: np.ndarray,
                     released: np.ndarray) -> np.ndarray:
        """Rule 12: the velocity (K, 2) for agents with an edge beyond a hard limit (a vehicle
        re-engaged far from the target, or left behind while it was not driven): the target's
        velocity fed forward plus FEEDBACK_RATE times each breached edge's error along it,
        within the command's speed; the safety filter then lets no edge get worse. Without
        it such an agent stood still (the law is not defined there) while the target drove
        away (seen in a chaos run: 1_0 from 18 m to 31 m after vehicle 1 was started again)."""
        b = self.b
        ep = b.edges
        K = b.self_idx.size
        own = b.owner
        other = np.where(ep.a == b.self_idx[own], ep.b, ep.a)
        unit = (P[other] - P[b.self_idx[own]]) / np.maximum(d, 1e-9)[:, None]
        breach = ((d > b.d_max) & ~released) | (d < b.d_min)
        g = np.where(breach[:, None], (d - ep.d_star)[:, None] * unit, 0.0)
        u = v0 + FEEDBACK_RATE * np.stack([np.bincount(own, g[:, 0], K),
                                           np.bincount(own, g[:, 1], K)], axis=1)
        speed = np.hypot(u[:, 0], u[:, 1])
        cap = SPEED_HEADROOM * self.vmax
        return u * np.minimum(1.0, cap / np.maximum(speed, 1e-12))[:, None]

    def _mirrored(self, P: np.ndarray, act: np.ndarray,
                  skip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rule 13: (K,) the agents on the mirror side of a triangle they restore (below 0 m
        from the line target-neighbour to enter, until ORIENT_FLOOR_M on their own side), and
        (K,) the edge row of each one's worst such triangle (-1 for the others)."""
        b = self.b
        K = b.self_idx.size
        pick = np.full(K, -1)
        rows = np.flatnonzero(b.restores & ~self._released)
        if rows.size == 0:
            return np.zeros(K, dtype=bool), pick
        fast = kernels.get()
        if fast is not None:
            return fast.mirrored(rows, b.owner, b.self_idx, b.target_idx, b.edges.a, b.edges.b,
                                 b.orient, np.ascontiguousarray(P), self.mirrored,
                                 ORIENT_FLOOR_M, act, skip)
        own = b.owner[rows]
        me = b.self_idx[own]
        ep = b.edges
        other = np.where(ep.a[rows] == me, ep.b[rows], ep.a[rows])
        h, un = _height(P[me], P[other], P[b.target_idx[own]], b.orient[rows])
        limit = np.where(self.mirrored[own], ORIENT_FLOOR_M, 0.0)
        score = np.where((un > 1e-6) & (h < limit), h, np.inf)
        order = np.lexsort((score, own))  # per agent, its worst row first
        first = order[np.concatenate(([True], own[order][1:] != own[order][:-1]))]
        first = first[np.isfinite(score[first])]
        pick[own[first]] = rows[first]
        mirror = (pick >= 0) & ~skip
        self.mirrored = np.where(act, mirror, self.mirrored)
        return mirror, np.where(mirror, pick, -1)

    def _cross_back(self, P: np.ndarray, Pdot: np.ndarray, pick: np.ndarray,
                    u_cmd: np.ndarray) -> np.ndarray:
        """Rule 13's velocity (K, 2) for the agents with a row in ``pick`` (the others keep
        ``u_cmd``): the target's plus FEEDBACK_RATE times the way to the agent's mirror image
        across the line target-neighbour (which keeps both of the triangle's distances), at
        least 2 ORIENT_FLOOR_M beyond the line, within the command's speed."""
        b = self.b
        k = np.flatnonzero(pick >= 0)
        out = u_cmd.copy()
        if k.size == 0:
            return out
        r = pick[k]
        ep = b.edges
        me = b.self_idx[k]
        other = np.where(ep.a[r] == me, ep.b[r], ep.a[r])
        tv = b.target_idx[k]
        h, un = _height(P[me], P[other], P[tv], b.orient[r])
        uh = (P[other] - P[tv]) / np.maximum(un, 1e-9)[:, None]
        n = b.orient[r][:, None] * np.stack([-uh[:, 1], uh[:, 0]], axis=1)  # to its side
        along = ((P[me] - P[tv]) * uh).sum(axis=1)
        goal = P[tv] + along[:, None] * uh + np.maximum(-h, 2.0 * ORIENT_FLOOR_M)[:, None] * n
        v = Pdot[tv] + FEEDBACK_RATE * (goal - P[me])
        speed = np.hypot(v[:, 0], v[:, 1])
        cap = SPEED_HEADROOM * self.vmax[k]
        out[k] = v * np.minimum(1.0, cap / np.maximum(speed, 1e-12))[:, None]
        return out

    def hold_safely(self, P: np.ndarray, Pdot: np.ndarray, theta: np.ndarray,
                    agents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rule 9: (v, w) (K,) for the ``agents`` that hold (zeros for the rest); their funnel
        memory is untouched."""
        K = self.b.self_idx.size
        saved = self._released
        self._released = saved | self.b.is_target_edge
        try:
            reason, Pc, Pdc, d = self._validate(P, Pdot, theta, np.zeros((K, 2)))
            skip = ~np.asarray(agents, dtype=bool) | (reason != Reason.NONE)
            v_nom, w_nom = self._give_way(Pc, Pdc, theta)
            v, w, _, _ = self._safe_command(Pc, Pdc, d, theta, v_nom, w_nom, skip)
        finally:
            self._released = saved
        return np.where(skip, 0.0, v), np.where(skip, 0.0, w)

    def _give_way(self, P: np.ndarray, Pdot: np.ndarray,
                  theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rule 9's nominal command: zero, unless the vehicle is in the target's way (ahead of
        it, within GIVE_WAY_LANE_M of its line of motion): then off that line, sideways, at
        GIVE_WAY_SPEED of the target's speed (turning on the spot first), so that it is clear
        before the target arrives instead of dodging at the last moment (found: the agent ahead
        of a target leaving the fence, standing still, was run into in 1 of 6 SITL runs)."""
        b = self.b
        p = P[b.self_idx]
        p0, v0 = P[b.target_idx], Pdot[b.target_idx]
        speed0 = np.hypot(v0[:, 0], v0[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            u = v0 / speed0[:, None]
            rel = p - p0
            ahead = rel[:, 0] * u[:, 0] + rel[:, 1] * u[:, 1]
            side = u[:, 0] * rel[:, 1] - u[:, 1] * rel[:, 0]  # > 0: left of the target's line
        in_way = (speed0 > GIVE_WAY_MIN_SPEED) & (ahead > 0.0) & (np.abs(side) < GIVE_WAY_LANE_M)
        sgn = np.where(side >= 0.0, 1.0, -1.0)
        escape = np.arctan2(u[:, 1], u[:, 0]) + sgn * np.pi / 2  # perpendicular, away
        err = wrap_angle(escape - theta)
        w = np.clip(2.0 * err, -self.wmax, self.wmax)
        v = np.where(np.abs(err) < np.pi / 4, GIVE_WAY_SPEED * speed0, 0.0)
        return (np.where(in_way, np.minimum(v, self.vmax), 0.0),
                np.where(in_way, w, 0.0))

    def _validate(self, P, Pdot, theta, a0):
        """Rule 6's input checks: a bad row stops only the agents that use it."""
        b = self.b
        K = b.self_idx.size
        ep = b.edges
        fast = kernels.get()
        if fast is not None:
            reason, Pc, Pdc, d, self._coll_known = fast.validate(
                np.ascontiguousarray(P, dtype=float), np.ascontiguousarray(Pdot, dtype=float),
                np.ascontiguousarray(theta, dtype=float),
                np.ascontiguousarray(a0, dtype=float), b.self_idx, b.target_idx, ep.a, ep.b,
                b.owner, b.coll_b, _VALIDATE_CODES)
            return reason, Pc, Pdc, d
        reason = np.full(K, Reason.NONE, dtype=int)
        finite_v = finite_rows(P) & finite_rows(Pdot)
        bad = ~np.isfinite(theta) | ~finite_v[b.self_idx]
        reason[bad] = Reason.INVALID_OWN_STATE
        bad_t = ~finite_v[b.target_idx] | ~finite_rows(a0)
        reason[bad_t & ~bad] = Reason.INVALID_TARGET
        bad_edge = ~(finite_v[ep.a] & finite_v[ep.b])
        bad_n = np.bincount(b.owner, bad_edge, K) > 0
        reason[bad_n & ~bad & ~bad_t] = Reason.INVALID_NEIGHBOUR
        Pc = np.where(finite_v[:, None], P, 0.0)
        Pdc = np.where(finite_v[:, None], Pdot, 0.0)
        # rule 10: a vehicle never heard of (or with a bad row) is not avoided, nor in the way
        self._coll_known = finite_v[b.coll_b]
        d = edge_lengths(Pc, ep.a, ep.b)
        coincident = np.bincount(b.owner, d < 1e-9, K) > 0
        reason[coincident & (reason == Reason.NONE)] = Reason.COINCIDENT
        return reason, Pc, Pdc, d

    def _managed_funnel(self, d: np.ndarray, ok: np.ndarray):
        """Rule 1: bounds at the first step; re-initialisation of edges that reach the guard."""
        b, fs = self.b, self.funnel
        ep = b.edges
        K = b.self_idx.size
        first = ~fs.initialised & ok[b.owner]
        near = np.zeros_like(first)
        fast = kernels.get()
        if fast is not None:
            beta, _ = law.performance(fs.tau, ep.beta0, ep.beta_inf, ep.gamma)
            near, reinit = fast.funnel_near(d, ep.d_star, beta, fs.xi_under, fs.xi_over,
                                            fs.initialised, ok, self._released, b.owner, K,
                                            FUNNEL_GUARD)
        elif np.any(first | fs.initialised):
            beta, _ = law.performance(fs.tau, ep.beta0, ep.beta_inf, ep.gamma)
            xi = (d * d - ep.d_star**2) / beta
            near = (xi >= FUNNEL_GUARD * fs.xi_over) | (xi <= -FUNNEL_GUARD * fs.xi_under)
            near &= fs.initialised & ok[b.owner] & ~self._released
        renew = first | near
        if renew.any():
            xu, xo = _bounds_from_errors(d, ep.d_star, b.d_min, b.d_max, b.mu, ep.beta0)
            fs.xi_under = np.where(renew, xu, fs.xi_under)
            fs.xi_over = np.where(renew, xo, fs.xi_over)
            fs.tau = np.where(renew, 0.0, fs.tau)
            fs.initialised = fs.initialised | first
        if fast is None:
            reinit = np.bincount(b.owner, near, K).astype(int)
        self.reinit_count += reinit
        return reinit, ep.with_bounds(fs.xi_under, fs.xi_over)

    def _feedforward(self, st, params, Pdc, d):
        """Rule 3: u_cmd = v0 + s (u - v0) within the speed, step and rate caps."""
        b, dt = self.b, self.lim.dt_s
        K = b.self_idx.size
        v0 = Pdc[b.target_idx]
        u = law.virtual_input(st, params, b.n_vertices, b.self_idx, v0)
        g = u - v0
        gn = np.hypot(g[:, 0], g[:, 1])
        s_speed = _max_scale(v0, g, SPEED_HEADROOM * self.vmax)
        e_max = np.zeros(K)
        np.maximum.at(e_max, b.owner, np.where(self._released, 0.0, np.abs(d - params.d_star)))
        with np.errstate(divide="ignore", invalid="ignore"):
            cap = min(STEP_FRACTION / dt, FEEDBACK_RATE) * e_max
            s_step = np.where(gn > 0, cap / gn, 1.0)
        s = np.clip(np.minimum(np.minimum(s_speed, s_step), 1.0), 0.0, 1.0)
        s = np.where(np.isfinite(s), s, 0.0)
        return v0 + s[:, None] * np.where(np.isfinite(g), g, 0.0), s_speed

    def _command_rate(self, u_cmd: np.ndarray, act: np.ndarray) -> np.ndarray:
        """Rule 3's feed-forward rate (K, 2), m/s^2: the period-to-period rate of u_cmd itself,
        low-passed over RATE_FILTER_S; zero on an agent's first active period. Only the active
        agents' memory advances (the others' commands are discarded)."""
        dt = self.lim.dt_s
        raw = (u_cmd - self.u_prev) / dt
        fresh = finite_rows(raw)[:, None]
        a = dt / (RATE_FILTER_S + dt)
        du = np.where(fresh, self.du_rate + a * (np.where(fresh, raw, 0.0) - self.du_rate), 0.0)
        ok = act[:, None] & finite_rows(u_cmd)[:, None]
        self.u_prev = np.where(ok, u_cmd, np.nan)
        self.du_rate = np.where(ok, du, 0.0)
        return du

    def _heading(self, u_cmd, du_cmd, theta, act):
        """Rule 4: the paper's heading law inside the bound, heading recovery outside it."""
        h = self.b.heading
        e = wrap_angle(theta - law.desired_heading(u_cmd))
        fast = kernels.get()
        if fast is not None:
            return e, *fast.heading(np.ascontiguousarray(u_cmd), np.ascontiguousarray(du_cmd),
                                    e, np.cos(e), self.recovering, act, h.e_bar, h.kh1, h.kh2,
                                    self.wmax, self.wacc, self.vmax, RECOVERY_EXIT,
                                    law.EPS_U**2)
        rec = np.where(self.recovering, np.abs(e) >= RECOVERY_EXIT * h.e_bar,
                       np.abs(e) >= h.e_bar)
        self.recovering = np.where(act, rec, self.recovering)
        e_in = np.where(rec, 0.0, e)
        rate_d = law.desired_heading_rate(u_cmd, du_cmd)
        w_nom = law.angular_velocity(e_in, rate_d, h)
        w = np.where(rec, -np.sign(e) * self.wmax, w_nom)
        # a turn-rate ramp (wacc) must be able to bring the heading to rest on the desired one:
        # turning towards it at most sqrt(2 wacc |e|) (ArduPilot's heading controller's rule;
        # found: at a 120 deg/s^2 ramp turns overshot, in mc-2026-0000000 two vehicles spent
        # 8.1 and 9.3 s of the first 20 beyond e_bar, 4.5 and 5.7 s with the cap)
        ramp = np.isfinite(self.wacc)
        cap = np.sqrt(2.0 * np.where(ramp, self.wacc, 0.0) * np.abs(e))
        w = np.where(ramp & np.isfinite(cap), rate_d + np.clip(w - rate_d, -cap, cap), w)
        ucn = np.hypot(u_cmd[:, 0], u_cmd[:, 1])
        v_nom = np.where(rec, np.maximum(ucn * np.cos(e), 0.0), ucn / np.cos(e_in))
        turn_sat = np.abs(w) > self.wmax
        w = np.clip(np.where(np.isfinite(w), w, 0.0), -self.wmax, self.wmax)
        v_sat = v_nom > self.vmax
        v_nom = np.clip(np.where(np.isfinite(v_nom), v_nom, 0.0), 0.0, self.vmax)
        return e, v_nom, w, rec, turn_sat, v_sat

    def _safe_command(self, Pc, Pdc, d, theta, v_nom, w, skip):
        """Rule 5: the safety filter on the nominal arc, then hard turns if nothing is safe."""
        frac = self._frac
        rows = self._limit_rows(Pc, Pdc, d, frac)
        v, unsafe, worst = self._safety_filter(Pc, Pdc, rows, frac, theta, v_nom, w, skip)
        w_nominal = w.copy()
        if unsafe.any():
            # no safe speed on this arc: try turning hard either way (escape a closing target),
            # the way the law turns first; the other way only if it is clearly better (found:
            # standing 33 deg off the target's bearing, an agent turned the other way round on
            # the spot for 2.5 s, its margins level either way, while its target edge broke).
            # Only the agents without a safe speed are evaluated again.
            first = np.where(w_nominal < 0.0, -1.0, 1.0)
            for k, w_try in enumerate((first * self.wmax, -first * self.wmax)):
                v2, unsafe2, worst2 = self._safety_filter(Pc, Pdc, rows, frac, theta, v_nom,
                                                          w_try, skip | ~unsafe, nominal=False)
                margin = 0.0 if k == 0 else TURN_TIE_M
                better = unsafe & (~unsafe2 | (worst2 > worst + margin))
                v = np.where(better, v2, v)
                w = np.where(better, w_try, w)
                worst = np.where(better, worst2, worst)
                unsafe = unsafe & unsafe2
        filtered = (np.abs(v - v_nom) > 1e-9) | (np.abs(w - w_nominal) > 1e-12)
        return v, w, unsafe, filtered

    def _advance_clocks(self, d, limited, act):
        """Clocks advance unless the command was limited or the next sample nears the guard."""
        b, fs, dt = self.b, self.funnel, self.lim.dt_s
        ep = b.edges
        beta_next, _ = law.performance(fs.tau + dt, ep.beta0, ep.beta_inf, ep.gamma)
        fast = kernels.get()
        if fast is not None:
            return fast.advance_clocks(d, ep.d_star, beta_next, fs.xi_under, fs.xi_over, fs.tau,
                                       limited, self._released, act, b.owner, self.relaxed_s,
                                       dt, FUNNEL_GUARD)
        xi_next = (d * d - ep.d_star**2) / beta_next
        tight = (xi_next >= FUNNEL_GUARD * fs.xi_over) | (xi_next <= -FUNNEL_GUARD * fs.xi_under)
        pause = limited[b.owner] | (tight & ~self._released)
        fs.tau = np.where(pause | ~act[b.owner], fs.tau, fs.tau + dt)
        paused = np.bincount(b.owner, pause, b.self_idx.size) > 0
        self.relaxed_s += np.where(paused & act, dt, 0.0)
        return paused

    def _room_to_stop(self, r_end, ix_end, iy_end, V, cos_end, sin_end, own, lo_ok,
                      hi_ok) -> np.ndarray:
        """(M, C): after the period the vehicle still moves at the candidate speed; what it
        covers while stopping, along the edge, must fit inside the same share of the margin.
        Without this a vehicle at 3 m/s reached a limit with 1.5 m of braking still to go
        (seen in SITL: edge 1_2 7.5 cm beyond d_max next to a held neighbour)."""
        rx = r_end[:, None, 0] + V * ix_end[:, None]  # (M, C) relative position at the end
        ry = r_end[:, None, 1] + V * iy_end[:, None]
        d_end = np.maximum(np.hypot(rx, ry), 1e-9)
        along = (rx * cos_end[:, None] + ry * sin_end[:, None]) / d_end
        stop = _stopping_distance(V, self.amax[own][:, None])
        return (d_end + stop * np.maximum(along, 0.0) <= hi_ok[:, None]) & \
            (d_end - stop * np.maximum(-along, 0.0) >= lo_ok[:, None])

    def _limit_rows(self, P: np.ndarray, Pdot: np.ndarray, d: np.ndarray,
                    frac: np.ndarray) -> _Rows:
        """Every distance the safety filter keeps, as rows: each own edge (d_min, d_max) and
        each known other vehicle (rule 10: its collision distance as a lower limit, no upper),
        with the share of the margin each end may use and the other end's predicted motion
        where it does not avoid us (the target, an unheard vehicle). Rule 10 because the
        paper's limits bind only the edges: a rigid but not globally rigid framework can
        converge flipped, with two vehicles that share no edge on one spot (seen in SITL: 1-5
        at 0.11 m). A vehicle never heard of (or with a bad row) is not avoided."""
        b = self.b
        fast = kernels.get()
        if fast is not None:
            o = fast.limit_rows(b.edges.a, b.edges.b, b.owner, b.self_idx, b.is_target_edge,
                                self._lone, self._released, np.ascontiguousarray(P),
                                np.ascontiguousarray(Pdot), self.wmax, d, b.d_min, b.d_max,
                                self._coll_known, b.coll_a, b.coll_b, b.coll_owner, b.coll_dmin,
                                float(frac[-1]), SAFETY_SHARE, SAFETY_FLOOR_M)
            return _Rows(o[0], o[1], o[2], frac, *o[3:])
        ep = b.edges
        own = b.owner
        sign = np.where(ep.a == b.self_idx[own], 1.0, -1.0)  # p_self enters rel with this sign
        other = np.where(sign > 0, ep.b, ep.a)
        rel0 = (P[ep.a] - P[ep.b]) * sign[:, None]  # p_self - p_other, (M, 2)
        # target edges and those to a vehicle that does not avoid us (unheard, coasted): its
        # predicted motion is included, the whole margin ours; inter-agent: own share only
        tgt = b.is_target_edge | self._lone[other]
        v_other = np.hypot(Pdot[other][:, 0], Pdot[other][:, 1])
        share = np.where(tgt, 1.0, SAFETY_SHARE)
        # a target edge keeps, beyond the floor, the distance the target covers while the
        # unicycle turns around (pi / max_turn_rate): a forward-only vehicle needs that to escape
        floor = SAFETY_FLOOR_M + np.where(tgt, turn_around_travel(v_other, self.wmax[own]), 0.0)
        # each end may use its share of the margin toward a limit (moving away is always
        # allowed): d_next >= d - share (m_lo - floor)^+ and d_next <= d + share (m_hi - floor)^+
        lo_ok = d - share * np.maximum(d - b.d_min - floor, 0.0)
        hi_ok = np.where(self._released, np.inf, d + share * np.maximum(b.d_max - d - floor, 0.0))
        d_max = np.where(self._released, np.inf, b.d_max)
        # rule 10: every other vehicle ever heard of; the other held where it is (own share)
        # unless it does not avoid us (unheard, coasted): then its motion counts, the whole
        # margin ours
        c = np.flatnonzero(self._coll_known)
        ca, cb = b.coll_a[c], b.coll_b[c]
        r0 = P[ca] - P[cb]
        dc = np.sqrt(r0[:, 0] ** 2 + r0[:, 1] ** 2)
        lone = self._lone[cb]
        share_c = np.where(lone, 1.0, SAFETY_SHARE)
        lo_c = dc - share_c * np.maximum(dc - b.coll_dmin[c] - SAFETY_FLOOR_M, 0.0)
        cat = np.concatenate
        moves = cat([tgt, lone])
        vel = np.where(moves[:, None], cat([Pdot[other], Pdot[cb]]), 0.0)
        return _Rows(cat([own, b.coll_owner[c]]), cat([rel0, r0]), vel, frac,
                     cat([d, dc]), cat([lo_ok, lo_c]),
                     cat([hi_ok, np.full(c.size, np.inf)]), cat([b.d_min, b.coll_dmin[c]]),
                     cat([d_max, np.full(c.size, np.inf)]),
                     np.hypot(vel[:, 0], vel[:, 1]) * frac[-1])

    def _rows_ok(self, rows: _Rows, live: np.ndarray, ix: np.ndarray, iy: np.ndarray,
                 cand: np.ndarray, end: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """(K, C): the candidate speeds (cand[:, 0] nominal, cand[:, -1] the fastest) that keep
        every limit row of their agent, for the agents ``live`` (K,) (the others all True);
        ``end``: cos and sin (K,) of each agent's heading after the horizon."""
        fast = kernels.get()
        if fast is not None:
            return fast.rows_ok(rows.own, rows.rel, rows.vel, rows.frac, rows.d, rows.lo,
                                rows.hi, rows.travel, live, ix, iy, cand, *end, self.amax,
                                RESPONSE_S, self.horizon_s, CLEAR_M, cand.shape[1])
        # a row no candidate can bring near its limits (its distance moves at most the own
        # travel and stop at the fastest candidate, plus the other end's predicted motion) is
        # safe for all of them: only the others are evaluated (most of rule 10's pairs)
        v_top = np.maximum(cand[:, 0], cand[:, -1])
        reach = (v_top * self.horizon_s + _stopping_distance(v_top, self.amax))[rows.own] + \
            rows.travel
        clear = (rows.d - reach >= rows.lo + CLEAR_M) & (rows.d + reach <= rows.hi - CLEAR_M)
        near = np.flatnonzero(live[rows.own] & ~clear)
        ok_row, _ = self._row_check(rows, near, ix, iy, cand, end)
        return _all_by_owner(ok_row, rows.own[near], cand.shape[0])

    def _row_check(self, rows: _Rows, sel: np.ndarray, ix: np.ndarray, iy: np.ndarray,
                   cand: np.ndarray, end: tuple[np.ndarray, np.ndarray], upper: bool = True):
        """For the rows ``sel``: (R', C) which candidate speeds keep each row's limits along
        the arc (|r + v I|^2 = c0 + v c1 + v^2 c2 at each arc point, I the own unit-speed
        displacement) and with room to stop after it (only the lower limits unless ``upper``),
        and (R', C, S) the squared distances (only if not ``upper``: else an empty array)."""
        fast = kernels.get()
        if fast is not None:
            return fast.row_check(rows.own[sel], rows.rel[sel], rows.vel[sel], rows.frac, ix, iy,
                                  cand, *end, self.amax, RESPONSE_S,
                                  rows.lo[sel], rows.hi[sel], upper, not upper)
        own = rows.own[sel]
        r = rows.r(sel)
        Ix, Iy = ix[own], iy[own]  # (R', S)
        c0 = r[..., 0] ** 2 + r[..., 1] ** 2
        c1 = 2.0 * (r[..., 0] * Ix + r[..., 1] * Iy)
        c2 = Ix * Ix + Iy * Iy
        V = cand[own][:, :, None]  # (R', C, 1)
        dn2 = c0[:, None, :] + V * (c1[:, None, :] + V * c2[:, None, :])  # (R', C, S)
        lo, hi = rows.lo[sel], rows.hi[sel] if upper else np.full(sel.size, np.inf)
        ok = (min_last(dn2) >= (lo**2)[:, None]) & self._room_to_stop(
            r[:, -1, :], Ix[:, -1], Iy[:, -1], V[..., 0], end[0][own], end[1][own], own, lo, hi)
        if upper:
            ok &= max_last(dn2) <= (hi**2)[:, None]
        return ok, dn2

    def _safety_filter(self, P: np.ndarray, Pdot: np.ndarray, rows: _Rows, frac: np.ndarray,
                       theta: np.ndarray, v_nom: np.ndarray, w: np.ndarray, skip: np.ndarray,
                       nominal: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forward speed closest to v_nom that keeps every limit row inside its share of margin.

        theta, v_nom, w (K,): headings (rad), nominal speeds (m/s), turn rates (rad/s).
        Returns (v, no_safe_candidate, worst margin along the chosen arc), each (K,); the
        agents in ``skip`` get v = 0 and are not evaluated. ``nominal``: the law's own arc
        (its fence verdict is the step's).
        """
        K = theta.size
        dt = self.horizon_s  # the command may be held this long (a late loop), then a stop
        C = N_SPEED_CANDIDATES + 1
        grid = _SPEED_FRACTIONS[None, :] * self.vmax[:, None]
        cand = np.concatenate([v_nom[:, None], grid], axis=1)  # (K, C)
        live = ~skip
        # own displacement along the arc for each candidate speed: v * integral of heading,
        # and the heading after the horizon, for every check; a hard-turn retry evaluates only
        # the agents still without a safe speed (a few of a batch), so only theirs are computed
        ix, iy, end = _arcs(theta, w, frac, dt, None if nominal else np.flatnonzero(live))
        fast = kernels.get()
        if fast is not None:
            return self._safety_filter_compiled(fast, P, Pdot, rows, frac, theta, w, cand, ix,
                                                iy, end, v_nom, skip, nominal)
        ok = self._rows_ok(rows, live, ix, iy, cand, end)
        ok_o, _ = self._orientation_ok(P, Pdot, ix, iy, cand, end, frac, live,
                                       margins=False)
        ok &= ok_o
        on_line = np.ones_like(ok)  # candidates that keep inside the fence line itself
        if self.fences:
            in_fence, on_line = self._fence_ok(P, theta, w, cand, ix[:, -1], iy[:, -1])
            if nominal:
                self.fence_limited = ok[:, 0] & ~in_fence[:, 0]
            ok &= in_fence
        none_ok = ~np.any(ok, axis=1)
        need = none_ok & live
        rank = np.full((K, C), np.inf)
        if np.any(need):
            # nothing safe: the candidate with the best worst-case margin to the limits; it may
            # use the fence margin to give way, but not cross the fence line while a candidate
            # stays inside it (beyond it the autopilot's breach action takes over, and nothing
            # gives way); and never one that breaks a lower limit while another keeps them all
            # (found: with nothing safe, the best worst-case margin traded a collision margin
            # for a connectivity one and drove a vehicle at 3 m/s into one its pilot had
            # stopped: 2-3 at 0.04 m, the target edge 3_0 at 15.002 m)
            sel = np.flatnonzero(need[rows.own])
            lower, dn2 = self._row_check(rows, sel, ix, iy, cand, end, upper=False)
            dn = np.sqrt(np.maximum(dn2, 0.0))
            wm = min_last(np.minimum(dn - rows.d_min[sel][:, None, None],
                                     rows.d_max[sel][:, None, None] - dn))
            worst = np.full((K, C), np.inf)
            np.minimum.at(worst, rows.own[sel], wm)
            worst = np.minimum(worst, self._orientation_ok(P, Pdot, ix, iy, cand, end,
                                                           frac, need)[1])
            rank = np.where(on_line, worst, worst - LINE_PENALTY_M)
            rank = np.where(_all_by_owner(lower, rows.own[sel], K), rank, rank - LOWER_PENALTY_M)
        dist = np.abs(cand - v_nom[:, None])
        best = np.where(none_ok, np.argmax(rank, axis=1),
                        np.argmin(np.where(ok, dist, np.inf), axis=1))
        v = np.where(skip, 0.0, cand[np.arange(K), best])
        # the fallback's rank (penalties included) so that the hard-turn escapes
        # (_safe_command) compare like with like
        return v, need, rank[np.arange(K), best]

    def _safety_filter_compiled(self, fast, P, Pdot, rows: _Rows, frac, theta, w, cand, ix, iy,
                                end, v_nom, skip, nominal: bool):
        """``_safety_filter`` from its arcs on, in one call of the compiled kernels."""
        if self.fences:
            in_fence, on_line = self._fence_ok(P, theta, w, cand, ix[:, -1], iy[:, -1])
        else:
            in_fence = on_line = np.ones(cand.shape, dtype=bool)
        b = self.b
        v, need, rank, ok0 = fast.safety_filter(
            rows.own, rows.rel, rows.vel, rows.frac, rows.d, rows.lo, rows.hi, rows.d_min,
            rows.d_max, rows.travel, ~skip, ix, iy, cand, *end, self.amax, RESPONSE_S,
            self.horizon_s, CLEAR_M, b.owner, b.self_idx, b.target_idx, b.edges.a, b.edges.b,
            b.orient, self._released, self._lone, np.ascontiguousarray(P),
            np.ascontiguousarray(Pdot), self.mirrored, SAFETY_SHARE, ORIENT_FLOOR_M, in_fence,
            on_line, v_nom, skip, LINE_PENALTY_M, LOWER_PENALTY_M)
        if self.fences and nominal:
            self.fence_limited = ok0 & ~in_fence[:, 0]
        return v, need, rank

    def _orientation_ok(self, P: np.ndarray, Pdot: np.ndarray, ix: np.ndarray, iy: np.ndarray,
                        cand: np.ndarray, end: tuple[np.ndarray, np.ndarray],
                        frac: np.ndarray, agents: np.ndarray | None = None,
                        margins: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Rule 11: (K, C) candidates that keep the agent on the desired side of the line from
        the target through each formation neighbour. Two distances place an agent, and so does
        their mirror image across that line; a vehicle that crosses it converges flipped, onto
        a spot where the rest of the framework may put another vehicle (seen in SITL: flipped
        at 3.8-7 s in 3 of 4 PX4 runs, never in the simulators). The agent may use its share of
        the distance to the line per period down to ORIENT_FLOOR_M, with room to stop; the
        neighbour's motion is its own share, the target's is predicted. An agent already on
        the wrong side is left free to come back. Also (K, C) the worst distance to the line
        along the arc and a stop, which the fallback weighs like a margin to a hard limit
        (without it the fallback, blind to the line, drove two SITL vehicles across it).
        Only the rows of ``agents`` (K,) bool (default all) are evaluated; without ``margins``
        the worst distances are not wanted, and a row no candidate can bring near its floor
        is not evaluated either."""
        b = self.b
        K, C = cand.shape
        ok = np.ones((K, C), dtype=bool)
        worst = np.full((K, C), np.inf)
        rows = np.flatnonzero(b.orient != 0.0) if b.orient.size else np.zeros(0, np.intp)
        # a neighbour that left the formation (rule 7) spans no triangle: held to a line swept
        # by the target past a vehicle its pilot took over, an agent found no safe speed at all
        # and stood while the target drove away (chaos run, 3_0 at 15.002 m)
        ep = b.edges
        # ... nor does one unheard (coasted): the line through a guess, swept by the target,
        # held an agent 33 deg off the target's bearing to a crawl while its target edge broke
        # (chaos run, 2_0 at 15.011 m, neighbour 3 killed)
        me_all = b.self_idx[b.owner[rows]]
        far = np.where(ep.a[rows] == me_all, ep.b[rows], ep.a[rows])
        keep = ~self._released[rows] & ~self._lone[far]
        if agents is not None:
            keep &= agents[b.owner[rows]]
        rows = rows[keep]
        if rows.size == 0:
            return ok, worst
        fast = kernels.get()
        if fast is not None:
            return fast.orientation(rows, b.owner, b.self_idx, b.target_idx, ep.a, ep.b,
                                    b.orient, np.ascontiguousarray(P), np.ascontiguousarray(Pdot),
                                    frac, ix, iy, *end, self.mirrored, cand,
                                    self.amax, RESPONSE_S, SAFETY_SHARE, ORIENT_FLOOR_M, CLEAR_M,
                                    margins, C)
        own = b.owner[rows]
        me = b.self_idx[own]
        other = np.where(ep.a[rows] == me, ep.b[rows], ep.a[rows])
        tv = b.target_idx[own]
        sgn = b.orient[rows]
        p0 = P[tv][:, None, :] + Pdot[tv][:, None, :] * frac[None, :, None]  # (R, S, 2)
        u = P[other][:, None, :] - p0  # the line's direction from the target
        un = np.maximum(np.hypot(u[..., 0], u[..., 1]), 1e-9)
        r = P[me][:, None, :] - p0
        # signed distance from the line, positive on the desired side: h = h0 + V h1
        h0 = sgn[:, None] * (u[..., 0] * r[..., 1] - u[..., 1] * r[..., 0]) / un  # (R, S)
        h1 = sgn[:, None] * (u[..., 0] * iy[own] - u[..., 1] * ix[own]) / un
        now, _ = _height(P[me], P[other], P[tv], sgn)
        lo = now - SAFETY_SHARE * np.maximum(now - ORIENT_FLOOR_M, 0.0)
        # while stopping from the candidate speed: the heading's component toward the line
        n_x, n_y = -u[:, -1, 1] / un[:, -1], u[:, -1, 0] / un[:, -1]  # left normal of the line
        toward = -sgn * (end[0][own] * n_x + end[1][own] * n_y)  # > 0: closing on it
        # on the wrong side (or unknown), or crossing back (rule 13): free to come back
        free = ~(now > 0.0) | self.mirrored[own]
        if not margins:  # h >= h0 + v_top min(h1, 0) for every candidate speed v in [0, v_top]
            v_top = cand[own].max(axis=1)[:, None]
            h_lb = h0 + v_top * np.minimum(h1, 0.0)
            reach = _stopping_distance(v_top[:, 0], self.amax[own]) * np.maximum(toward, 0.0)
            clear = np.minimum(min_last(h_lb), h_lb[:, -1] - reach) >= lo + CLEAR_M
            pick = np.flatnonzero(~free & ~clear)
            own, h0, h1, lo, toward = own[pick], h0[pick], h1[pick], lo[pick], toward[pick]
            free = free[pick]
        return self._orient_rows(own, h0, h1, lo, toward, free, cand, margins)

    def _orient_rows(self, own: np.ndarray, h0: np.ndarray, h1: np.ndarray, lo: np.ndarray,
                     toward: np.ndarray, free: np.ndarray, cand: np.ndarray,
                     margins: bool) -> tuple[np.ndarray, np.ndarray]:
        """Rule 11's rows (R,) of agents ``own``: the height above the line at the arc points
        is h0 + V h1 (R, S) for a candidate speed V, and a stop from V closes on it by
        ``toward`` (R,) of its travel; (K, C) the candidates all an agent's rows allow (h never
        below lo (R,) m, or the row ``free``), and (K, C) the least heights (inf without
        ``margins``)."""
        K = cand.shape[0]
        worst = np.full(cand.shape, np.inf)
        V = cand[own]  # (R, C)
        h = h0[:, None, :] + V[:, :, None] * h1[:, None, :]  # (R, C, S)
        stop = _stopping_distance(V, self.amax[own][:, None])
        h_low = np.minimum(min_last(h), h[..., -1] - stop * np.maximum(toward, 0.0)[:, None])
        ok = _all_by_owner((h_low >= lo[:, None]) | free[:, None], own, K)
        if margins:
            np.minimum.at(worst, own, np.where(free[:, None], np.inf, h_low))
        return ok, worst

    def _fence_ok(self, P: np.ndarray, theta: np.ndarray, w: np.ndarray, cand: np.ndarray,
                  ix_end: np.ndarray, iy_end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rule 8, (K, C) twice: where each candidate speed leaves the vehicle after the period
        and a stop from it (along the heading it then has): its fence margin inside, and inside
        the fence line at all (each: or no closer than now)."""
        ok = np.ones(cand.shape, dtype=bool)
        line = np.ones(cand.shape, dtype=bool)
        th_end = theta + w * self.horizon_s
        for poly, agents, margin in self.fences:
            p0 = P[self.b.self_idx[agents]]
            V = cand[agents]
            stop = _stopping_distance(np.abs(V), self.amax[agents][:, None]) * np.sign(V)
            ex = p0[:, 0, None] + V * ix_end[agents, None] + stop * np.cos(th_end[agents])[:, None]
            ey = p0[:, 1, None] + V * iy_end[agents, None] + stop * np.sin(th_end[agents])[:, None]
            with np.errstate(invalid="ignore"):  # now and the candidates' ends in one call
                c = fence.clearance(np.concatenate([np.stack([ex, ey], axis=-1),
                                                    p0[:, None, :]], axis=1), poly)
            c_end, c_now = c[:, :-1], c[:, -1:]
            # inside with the margin, or no closer than now (a vehicle starting near the fence)
            ok[agents] = (c_end >= margin) | (c_end >= c_now)
            line[agents] = (c_end >= 0.0) | (c_end >= c_now)
        return ok, line


@dataclass(frozen=True)
class _Rows:
    """The distances the safety filter keeps (R rows: own edges first, then rule 10's pairs)."""

    own: np.ndarray  # (R,) agent
    rel: np.ndarray  # (R, 2) m: p_self - p_other now
    vel: np.ndarray  # (R, 2) m/s: the other's velocity where its motion counts, else 0
    frac: np.ndarray  # (S,) s: the arc points' times
    d: np.ndarray  # (R,) m: the distance now
    lo: np.ndarray  # (R,) m: the least distance this period may leave (its share of margin)
    hi: np.ndarray  # (R,) m: the greatest (inf: no upper limit)
    d_min: np.ndarray  # (R,) m: the hard limits, for the fallback's margins
    d_max: np.ndarray  # (R,)
    travel: np.ndarray  # (R,) m: the other end's predicted travel over the horizon

    def r(self, sel: np.ndarray) -> np.ndarray:
        """(R', S, 2) m: p_self - p_other of the rows ``sel`` at each arc point."""
        return self.rel[sel][:, None, :] - self.vel[sel][:, None, :] * self.frac[None, :, None]


def _arcs(theta: np.ndarray, w: np.ndarray, frac: np.ndarray, horizon_s: float,
          agents: np.ndarray | None):
    """(ix, iy) (K, S), the arc integrals at the times frac (S,) s, and (cos, sin) (K,) of the
    heading after horizon_s, for the ``agents`` (indices; None: all); the others' rows are
    the straight-ahead zero arc and heading east, never read."""
    if agents is None or agents.size == theta.size:
        ix, iy = arc_integrals(theta, w, frac)
        th_end = theta + w * horizon_s
        return ix, iy, (np.cos(th_end), np.sin(th_end))
    K = theta.size
    ix, iy = np.zeros((K, frac.size)), np.zeros((K, frac.size))
    cos_end, sin_end = np.ones(K), np.zeros(K)
    th, wk = theta[agents], w[agents]
    ix[agents], iy[agents] = arc_integrals(th, wk, frac)
    th_end = th + wk * horizon_s
    cos_end[agents], sin_end[agents] = np.cos(th_end), np.sin(th_end)
    return ix, iy, (cos_end, sin_end)


# the compiled step end's codes, in their order (swarm.core.kernels.verdict, status)
_VERDICT_CODES = np.array([Reason.NONE, Reason.NO_SAFE_SPEED, Reason.BEYOND_LIMITS,
                           Reason.MIRRORED], dtype=np.int64)
_STATUS_CODES = np.array([Status.NOMINAL, Status.SATURATED, Status.FUNNEL_RELAXED,
                          Status.HEADING_RECOVERY, Status.FALLBACK, Reason.NONE], dtype=np.int64)
# the compiled input checks' reasons, in their order (swarm.core.kernels.validate)
_VALIDATE_CODES = np.array([Reason.NONE, Reason.INVALID_OWN_STATE, Reason.INVALID_TARGET,
                            Reason.INVALID_NEIGHBOUR, Reason.COINCIDENT], dtype=np.int64)


def _all_by_owner(ok_row: np.ndarray, own: np.ndarray, K: int) -> np.ndarray:
    """(K, C): True where every row of the agent (rows ``own`` (R,)) is True (no row: True)."""
    C = ok_row.shape[1]
    bad = np.zeros(K * C, dtype=bool)
    bad[(own[:, None] * C + np.arange(C))[~ok_row]] = True
    return ~bad.reshape(K, C)


def _height(p: np.ndarray, q: np.ndarray, p0: np.ndarray,
            sgn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance (m) of points p (R, 2) from the lines p0 -> q, positive on the side
    sgn (R,) (+1 left), and the lines' lengths |q - p0| (m)."""
    u = q - p0
    un = np.hypot(u[:, 0], u[:, 1])
    r = p - p0
    return sgn * (u[:, 0] * r[:, 1] - u[:, 1] * r[:, 0]) / np.maximum(un, 1e-9), un


def _stopping_distance(v: np.ndarray, amax: np.ndarray) -> np.ndarray:
    """Travel (m) of a vehicle commanded to stop from v (m/s): its response lag, then braking
    at amax (m/s^2)."""
    return v * RESPONSE_S + v * v / (2.0 * amax)


def proof_horizon(periods: np.ndarray, dt_s: float) -> float:
    """How long (s) the safety filter proves a command for, given the newest control periods
    (s; the last LATE_WINDOW count): HOLD_PERIODS periods while each kept time (at most
    LATE_PERIODS periods), else the longest and one period more, at most MAX_HOLD_PERIODS."""
    # plain floats: a few dozen, once a period (numpy's calls cost more than the work here)
    longest = max(0.0, float(max(filter(math.isfinite, list(periods)[-LATE_WINDOW:]),
                                 default=0.0)))
    if longest <= LATE_PERIODS * dt_s:
        return HOLD_PERIODS * dt_s
    return min(longest + dt_s, MAX_HOLD_PERIODS * dt_s)


def follow_room(v: float, amax: float, dt_s: float, horizon_s: float | None = None) -> float:
    """m: the room between an inter-agent distance and its hard limit that the safety filter
    (rule 5, or rule 10 for a pair without an edge) needs to let one end drive toward the
    limit at v m/s, e.g. follow the other, or lead it, along the edge: its share of that room
    must hold the horizon's travel (HOLD_PERIODS periods of dt_s unless ``horizon_s``, s) and a
    stop at amax m/s^2, the other end held where it is."""
    h = HOLD_PERIODS * dt_s if horizon_s is None else horizon_s
    return (v * h + float(_stopping_distance(v, amax))) / SAFETY_SHARE + SAFETY_FLOOR_M


def follow_speed(room: float, amax: float, dt_s: float,
                 horizon_s: float | None = None) -> float:
    """m/s: the fastest v with ``follow_room(v, amax, dt_s, horizon_s) <= room`` (0 if none)."""
    h = HOLD_PERIODS * dt_s if horizon_s is None else horizon_s
    return _speed_within((room - SAFETY_FLOOR_M) * SAFETY_SHARE, h, amax)


def _speed_within(c: float, h: float, amax: float) -> float:
    """m/s: the v >= 0 whose travel over the horizon h (s) and a stop, v h + v RESPONSE_S +
    v^2 / (2 amax), is c m (0 if c <= 0)."""
    if c <= 0.0:
        return 0.0
    b = h + RESPONSE_S
    return amax * (math.sqrt(b * b + 2.0 * c / amax) - b)


def trail_room(v0: float, amax: float, wmax: float) -> float:
    """m: the room above a target edge's d_min that the safety filter (rule 5) needs to let a
    vehicle straight behind the target keep the target's speed v0 (m/s) toward it: the 2 cm
    floor, the turn-around reserve (the target's travel while the vehicle turns through pi at
    wmax rad/s) and a stop from v0 at amax m/s^2. The horizon's travel cancels (the target's
    predicted motion counts on a target edge), so a trailing vehicle settles this far above
    d_min whatever the horizon."""
    return SAFETY_FLOOR_M + turn_around_travel(v0, wmax) + float(_stopping_distance(v0, amax))


def trail_speed(room: float, v0: float, amax: float, wmax: float, dt_s: float,
                horizon_s: float | None = None) -> float:
    """m/s: the fastest the safety filter lets a vehicle drive straight at the target that
    moves straight away at v0 m/s, ``room`` m above the target edge's d_min (0 if none):
    c h + c RESPONSE_S + c^2 / (2 amax) = room - floor - turn-around + v0 h, h the horizon."""
    h = HOLD_PERIODS * dt_s if horizon_s is None else horizon_s
    return _speed_within(room - SAFETY_FLOOR_M - turn_around_travel(v0, wmax) + v0 * h, h, amax)


def _max_scale(v0: np.ndarray, g: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Largest s >= 0 with |v0 + s g| <= vmax (inf if g = 0; 0 if |v0| > vmax already)."""
    A = g[:, 0] * g[:, 0] + g[:, 1] * g[:, 1]
    B = 2.0 * (v0[:, 0] * g[:, 0] + v0[:, 1] * g[:, 1])
    C = v0[:, 0] * v0[:, 0] + v0[:, 1] * v0[:, 1] - vmax * vmax
    disc = B * B - 4 * A * C
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (-B + np.sqrt(np.maximum(disc, 0.0))) / (2 * A)
    s = np.where(A > 0, s, np.inf)
    return np.where(C > 0, 0.0, np.maximum(s, 0.0))


class Controller:
    """The deployed controller of one agent: the onboard agent's call, once per control period."""

    def __init__(self, view: law.LocalView, d_min: np.ndarray, d_max: np.ndarray, mu: float,
                 limits: Limits) -> None:
        self.view = view
        self._c = BatchController(make_batch([view], d_min, d_max, mu), limits)

    @property
    def relaxed_s(self) -> float:
        return float(self._c.relaxed_s[0])

    def step(self, p_i: np.ndarray, theta_i: float, p_nbrs: np.ndarray, v_nbrs: np.ndarray,
             p0: np.ndarray, v0: np.ndarray, a0: np.ndarray | None = None) -> Command:
        """(v, w) and status from own pose, neighbours' (k, 2) estimates in ``view.neighbours``
        order, and the target estimate (p0, v0, a0), all planar ENU SI."""
        P = np.vstack([np.reshape(np.asarray(p_i, float), (1, 2)),
                       np.reshape(np.asarray(p_nbrs, float), (-1, 2)),
                       np.reshape(np.asarray(p0, float), (1, 2))])
        Pd = np.vstack([np.zeros((1, 2)), np.reshape(np.asarray(v_nbrs, float), (-1, 2)),
                        np.reshape(np.asarray(v0, float), (1, 2))])
        a = np.zeros((1, 2)) if a0 is None else np.reshape(np.asarray(a0, float), (1, 2))
        with np.errstate(all="ignore"):
            return self._c.step_batch(P, Pd, np.array([float(theta_i)]), a)[0]


def stale_command() -> Command:
    """The defined safe command when estimates are stale: stop, with the reason."""
    return Command(0.0, 0.0, Status.FALLBACK, Reason.STALE, math.nan, True, 0, False)
