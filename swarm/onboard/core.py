"""The whole decision of a vehicle as one pure step, for one agent or a batch of agents.

``BatchCore`` holds, for K agents (of one or many scenarios, one control rate), their Kalman
tracks of neighbours and target (``swarm.core.estimation``), the loss/staleness policy
(``swarm.onboard.policy``), the flight-phase machine (``swarm.onboard.phase``) and the deployed
controller (``swarm.core.controller``). ``step`` takes plain arrays and returns plain arrays: no
clock, no sockets, no threads. ``OnboardCore`` is one agent: the onboard agent's shell and the
replay tool call it with ``Inputs`` and get a ``Setpoint``, telemetry and events; underneath it
is a ``BatchCore`` of one, so the deployed simulator (which steps every agent of a batch of
scenarios through one ``BatchCore``) runs the same arithmetic: every operation is elementwise
or reduces over one agent's own tracks and edges, and the setpoints are bit-identical
(``tests/unit/test_onboard.py``).

One step, in order: operator action -> phase; autopilot report -> phase; observations into the
tracks (arrival order, stamps minus the measured clock offsets), then liveliness; the policy;
estimates predicted to ``now`` (lost neighbours kept at their last position, still); the
controller for the agents that are RUNNING and need not hold; the setpoint.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from swarm.core import controller as ctl
from swarm.core import fence, kernels
from swarm.core.estimation import make_tracks
from swarm.core.geometry import wrap_angle
from swarm.core.kernels import as_vector
from swarm.gnss import FIX_NAMES, fence_margin
from swarm.onboard import ownfix, policy
from swarm.onboard import phase as ph
from swarm.onboard.inputs import Action, Inputs, Phase, Request, Setpoint, TrackState
from swarm.onboard.ownfix import OwnFix
from swarm.scenario import ScenarioModel

# Track noise. Neighbours publish their autopilot's position and velocity; a unicycle at 3 m/s
# turning at 90 deg/s accelerates 4.7 m/s^2 sideways, so the acceleration intensity is
# q = 20 m^2/s^3 (with q = 1 the chi-square gate rejected 765 of a 41-scenario campaign's
# neighbour states, with 20 it rejected 9; docs/onboard.md). The target tracker sends positions
# only; q = 1 suits a target that accelerates gently. r_pos here is the floor of R (message
# jitter, quantisation); the configured GNSS accuracy and each sender's reported one raise it.
NEIGHBOUR_NOISE = dict(q=20.0, r_pos=0.05, r_vel=0.1, init_vel_std=3.0)
OWN_STALE_S = 0.5  # s: an own state older than this is not commanded from (link lost)
# s: the longest plan-ahead (an autopilot loop's delay; ArduPilot's slowest loop, 50 Hz, is 20 ms)
MAX_AHEAD_S = 0.1
# the vehicle limits an autopilot may lower (OnboardCore.limit_<name>), in a recording's order
AUTOPILOT_LIMITS = ("speed", "turn_rate", "braking", "turn_accel")
_STALE = ctl.stale_command()  # what a holding agent reports
TURN_RATE_GAP_S = 0.5  # s: two own reports further apart give no turn rate
ALTITUDE_GAIN = 1.0  # 1/s: a copter's climb rate toward its layer (limited by max_climb_rate)
TARGET_NOISE = dict(q=1.0, r_pos=0.1, r_vel=0.1, init_vel_std=3.0)
# s: a start's common start time further ahead than this is not waited for (a wrong clock)
MAX_START_WAIT_S = 10.0
# an unheard neighbour drives on (policy.coasted) for what its newest state says, before its
# first state for the longest setpoint-loss timeout a preflight lets through (ArduPilot's
# GUID_TIMEOUT <= 3 s), and never longer than MAX_COAST_S whatever a state says
DEFAULT_COAST_S = 3.0
MAX_COAST_S = 5.0


@dataclass
class BatchInputs:
    """One step's inputs for K agents and their T tracks (arrays; see ``BatchCore.step``)."""

    now: np.ndarray | float  # (K,) or scalar, agent clock s
    x: np.ndarray  # (K,) own position, heading, armed, guided, autopilot link healthy
    y: np.ndarray
    heading: np.ndarray
    armed: np.ndarray
    guided: np.ndarray
    link_ok: np.ndarray
    own_age: np.ndarray | None = None  # (K,) s since the own state was measured (None: 0)
    z: np.ndarray | None = None  # (K,) m above home, up (None: on the ground, rovers)
    landed: np.ndarray | None = None  # (K,) bool on the ground (None: rovers, all True)
    pilot: np.ndarray | None = None  # (K,) bool: the autopilot is in a pilot's mode
    obs_track: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))  # (J,)
    obs_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (J,) sender stamps
    obs_z: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))  # (J, axis, p/v)
    obs_has_vel: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    obs_formation: np.ndarray | None = None  # (J,) bool: the sender is in the formation
    left: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))  # tracks
    joined: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    action: np.ndarray | None = None  # (K,) Action codes
    failed: np.ndarray | None = None  # (K,) bool: the last request could not be carried out
    offsets: np.ndarray | None = None  # (T,) s, source clock minus ours
    own_vx: np.ndarray | None = None  # (K,) reported own velocity east, north, m/s (None: 0)
    own_vy: np.ndarray | None = None
    fix_type: np.ndarray | None = None  # (K,) own GNSS fix type (-1 / None: not reported)
    own_acc: np.ndarray | None = None  # (K,) own reported accuracy, m (NaN / None: not reported)
    obs_std: np.ndarray | None = None  # (J,) the sender's reported accuracy, m (NaN: none)
    # (J, 5) what the sender's vehicle does unheard (policy.coasted): heading rad, setpoint
    # forward m/s, turn rad/s, turning s, coast s (NaN: not said)
    obs_intent: np.ndarray | None = None
    start_epoch: np.ndarray | None = None  # (K,) with a START: the common start time, s


@dataclass
class BatchOutputs:
    v: np.ndarray  # (K,) m/s
    w: np.ndarray  # (K,) rad/s
    vz: np.ndarray  # (K,) m/s up (copters hold their layer)
    stream: np.ndarray  # (K,) bool
    request: np.ndarray  # (K,) Request
    phase: np.ndarray  # (K,) Phase
    status: np.ndarray  # (K,) controller Status (FALLBACK while holding)
    reason: np.ndarray  # (K,) controller Reason (STALE while holding)
    hold: np.ndarray  # (K,) policy hold cause
    e_theta: np.ndarray  # (K,) rad
    track_state: np.ndarray  # (T,) TrackState
    P: np.ndarray  # (V, 2) what the controller saw: own positions and estimates
    own_xy: np.ndarray  # (K, 2) the trusted own position (published to the neighbours)
    own_fix: np.ndarray  # (K,) ownfix cause (OK, GLITCH, NO_FIX, DEGRADED)


class BatchCore:
    """The onboard decision of K agents; ``groups`` lists (scenario model, agent indices)."""

    def __init__(self, groups: list[tuple[ScenarioModel, list[int]]]) -> None:
        rates = {m.scenario.vehicle.control_rate_hz for m, _ in groups}
        if len(rates) != 1:
            raise ValueError(f"one batch needs one control rate, got {sorted(rates)}")
        self.dt = 1.0 / rates.pop()
        batches, self.views, sources, stale = [], [], [], []
        self.others: list[list[int]] = []  # per agent: the vehicles (1..N) rule 10 avoids
        coll_only: list[bool] = []  # per track: a vehicle tracked only to be avoided
        vmax, wmax, amax, wacc, layer, copter, climb, acc = [], [], [], [], [], [], [], []
        r_cfg = []
        self.fences: list[tuple[np.ndarray, np.ndarray, float]] = []  # polygon, agents, margin
        self.rings: list[float] = []  # per fence: how far inside the target must stay, m
        k0 = 0
        for m, idx in groups:
            g = m.scenario.gnss
            if m.scenario.fence.present:
                self.fences.append((np.array(m.scenario.fence.polygon_m),
                                    np.arange(k0, k0 + len(idx)),
                                    fence_margin(g.accuracy_m)))
                self.rings.append(m.fence_ring_m)
            k0 += len(idx)
            acc += [g.accuracy_m] * len(idx)
            views = [m.local_view(i) for i in idx]
            others = [m.others(i) for i in idx]  # rule 10: avoided, no edge
            batches.append(ctl.make_batch(views, m.d_lo, m.d_hi, m.scenario.control.mu_m,
                                          [len(o) for o in others], m.collision_lo_m,
                                          m.p_star, m.degrees))
            for v, oth in zip(views, others):
                self.views.append(v)
                self.others.append([j + 1 for j in oth])
                sources += [j + 1 for j in v.neighbours] + [0] + [j + 1 for j in oth]
                coll_only += [False] * (len(v.neighbours) + 1) + [True] * len(oth)
                r_cfg += ([g.accuracy_m] * len(v.neighbours) + [g.target_accuracy_m]
                          + [g.accuracy_m] * len(oth))
                stale += [m.scenario.sensing.stale_after_s] * (len(v.neighbours) + 1 + len(oth))
            vmax += [m.scenario.vehicle.max_speed_m_s] * len(idx)
            wmax += [m.scenario.vehicle.max_turn_rate_rad_s] * len(idx)
            amax += [m.scenario.vehicle.max_accel_m_s2] * len(idx)
            wacc += [m.scenario.vehicle.max_turn_accel_rad_s2] * len(idx)
            layer += [m.scenario.layers_m[i] for i in idx]
            copter += [m.scenario.copters] * len(idx)
            climb += [m.scenario.vehicle.max_climb_rate_m_s] * len(idx)
        b = ctl.concat_batches(batches)
        self.batch = b
        self.K = b.self_idx.size
        self.controller = ctl.BatchController(b, ctl.Limits(np.array(vmax), np.array(wmax),
                                                            self.dt, np.array(amax),
                                                            np.array(wacc)))
        self.controller.fences = self.fences  # rule 8: every candidate speed stays inside
        self._last_now = math.nan  # the previous step's now, s
        self._periods: deque[float] = deque(maxlen=ctl.LATE_WINDOW)  # the newest periods, s
        own = np.zeros(b.n_vertices, dtype=bool)
        own[b.self_idx] = True
        self.track_vertex = np.flatnonzero(~own)  # tracks are the non-self vertex rows
        vertex_owner = np.cumsum(own) - 1
        self.track_owner = vertex_owner[self.track_vertex]
        self.track_source = np.array(sources, dtype=np.intp)  # agent number, 0 = target
        self.track_is_target = self.track_source == 0
        self.track_coll_only = np.array(coll_only, dtype=bool)
        self.stale_after = np.array(stale)
        T = self.track_vertex.size
        noise = {k: np.where(self.track_is_target, TARGET_NOISE[k], NEIGHBOUR_NOISE[k])
                 for k in NEIGHBOUR_NOISE}
        # R: the configured accuracy, raised per message by what the sender reports; never
        # below the floor (noise["r_pos"]) that message jitter and quantisation set
        self.r_floor = noise["r_pos"].copy()
        self.r_cfg = np.maximum(np.array(r_cfg, dtype=float), self.r_floor)
        noise["r_pos"] = self.r_cfg.copy()
        self.tracks = make_tracks(noise["q"], noise["r_pos"], noise["r_vel"],
                                  noise["init_vel_std"])
        self.left = np.zeros(T, dtype=bool)
        self._no_offsets = np.zeros(T)  # s: no clock offsets given
        self.departed = np.zeros(T, dtype=bool)  # the neighbour left the formation
        # what each unheard vehicle does (policy.coasted), from its newest state: heading,
        # setpoint forward speed, turn rate, turning time, coast time (the longest setpoint
        # timeout a preflight lets through while a sender does not say)
        self.intent = np.full((T, 5), np.nan)
        self.intent[:, 4] = DEFAULT_COAST_S
        self._intent_t = np.full(T, -np.inf)
        self.track_amax = np.array(amax)[self.track_owner]
        b_edges = b.edges
        self._edge_a, self._edge_b = b_edges.a, b_edges.b
        self.phase = np.full(self.K, Phase.IDLE, dtype=np.int8)
        self.engage_left = np.zeros(self.K, dtype=np.int8)  # refused engages still to retry
        self.layer = np.array(layer, dtype=float)  # (K,) m above home (rovers 0)
        self.copter = np.array(copter, dtype=bool)
        self.max_climb = np.array(climb, dtype=float)
        self._a0 = np.zeros((self.K, 2))  # the CV tracks estimate no target acceleration
        self.own = OwnFix(np.array(acc, dtype=float))
        self.go_at = np.full(self.K, -np.inf)  # the last start's common start time, s
        # s: every agent plans for this much after now, when its autopilot's loop will act on
        # the command (``plan_ahead``); 0: at now
        self.ahead_s = 0.0
        self._head = np.full(self.K, np.nan)  # the newest own heading report, rad
        self._head_t = np.full(self.K, -np.inf)  # ... its stamp, s
        self._head_w = np.zeros(self.K)  # the turn rate of the last two reports, rad/s
        n = self.tracks.size
        self.estimates = (np.full((n, 2), np.nan), np.full(n, np.inf))  # (pos, std) at a step
        self.target_track = np.array([int(np.flatnonzero(self.track_is_target
                                                         & (self.track_owner == k))[0])
                                      for k in range(self.K)], dtype=np.intp)

    # -------------------------------------------------------------- one step
    def step(self, inp: BatchInputs) -> BatchOutputs:
        """Advance every agent by one control period (see the module docstring)."""
        if self.ahead_s > 0.0:
            inp = self._ahead(inp)
        K = self.K
        action = np.zeros(K, dtype=np.intp) if inp.action is None else inp.action
        failed = np.zeros(K, dtype=bool) if inp.failed is None else inp.failed
        z = np.zeros(K) if inp.z is None else np.asarray(inp.z, dtype=float)
        landed = np.ones(K, dtype=bool) if inp.landed is None else np.asarray(inp.landed, bool)
        request, reset = self._flight_cycle(inp, action, failed, z, landed)
        now_k = (np.full(K, float(inp.now)) if np.ndim(inp.now) == 0
                 else np.broadcast_to(np.asarray(inp.now, dtype=float), (K,)))
        self._prove_for_lateness(float(np.max(now_k)))
        if reset.any():
            self.controller.reset(reset)
            self._start_time(reset, now_k, inp.start_epoch)
        self._observe(inp)
        own_fix = self._own_fix(inp, now_k)
        now_t = now_k[self.track_owner]
        states, hold, age, still = self._policy(now_t, own_fix)
        heading = self._own_now(inp, now_k)
        P, Pd, lone = self._vertices(inp, still, age, now_t, now_k)
        hold = self._fence_target(P, hold)
        hold, fresh, running, active, held, give_way, released = self._gate(inp, hold, now_k,
                                                                            own_fix)
        with np.errstate(all="ignore"):
            out = self.controller.step_arrays(P, Pd, heading, self._a0, active, released, lone)
        # rule 9: a holding agent that still knows where it is gives way to the target: held
        # for the fence, or dead-reckoning through a GNSS glitch (found: standing still for a
        # glitch, vehicle 2 was run into by the target, 0.798 m against a 0.8 m limit). With no
        # fix, a degraded one or a lost track there is nothing trustworthy to move by.
        if give_way.any():
            with np.errstate(all="ignore"):
                hv, hw = self.controller.hold_safely(P, Pd, heading, give_way)
        else:
            hv = hw = np.zeros(K)
        v, w, vz, stream, status, reason, e_theta = self._setpoints(out, active, held, fresh,
                                                                    hv, hw, z)
        return BatchOutputs(v=v, w=w, vz=vz, stream=stream, request=request,
                            phase=self.phase.copy(), status=status, reason=reason, hold=hold,
                            e_theta=e_theta, track_state=states, P=P,
                            own_xy=self.own.xy.copy(), own_fix=own_fix)

    def _ahead(self, inp: BatchInputs) -> BatchInputs:
        """The inputs as of ``ahead_s`` after now: the command sent now acts from then (the
        autopilot's loop takes it at its next pass), the one before is driven until then,
        proven by its own step. So the tracks are estimated then, and the own state is that
        much older: carried there by its velocity and turn rate, as a late one is."""
        age = 0.0 if inp.own_age is None else inp.own_age
        return replace(inp, now=inp.now + self.ahead_s, own_age=age + self.ahead_s)

    def _flight_cycle(self, inp: BatchInputs, action: np.ndarray, failed: np.ndarray,
                      z: np.ndarray, landed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The flight phases after the operator's actions and the autopilot's reports
        (``swarm.onboard.phase``), each new engage (a start, a copter at its layer) retried up
        to ENGAGE_TRIES - 1 times: (K,) this step's vehicle request, the agents started."""
        fast = kernels.get()
        if fast is not None:
            K = self.K
            self.phase, request, reset, self.engage_left = fast.flight_cycle(
                self.phase, as_vector(action, K, np.int64), self.copter,
                as_vector(landed, K, np.bool_), as_vector(inp.armed, K, np.bool_),
                as_vector(inp.guided, K, np.bool_), as_vector(failed, K, np.bool_),
                as_vector(False if inp.pilot is None else inp.pilot, K, np.bool_),
                as_vector(z, K, np.float64), self.layer, ph.LAYER_TOLERANCE_M,
                self.engage_left, ph.ENGAGE_TRIES, _CYCLE_CODES)
            return request, reset
        nxt, request, reset = ph.on_action(self.phase, action, self.copter, ~landed)
        at_layer = z >= self.layer - ph.LAYER_TOLERANCE_M
        just = request != Request.NONE
        retry = self.engage_left > 0
        self.phase, vehicle_request = ph.on_vehicle(
            nxt, inp.armed, inp.guided, failed, landed, inp.pilot, at_layer, just=just,
            retry=retry)
        again = (nxt == Phase.STARTING) & failed & retry & (vehicle_request == Request.ENGAGE)
        fresh_engage = (just & (nxt == Phase.STARTING)) | \
            ((vehicle_request == Request.ENGAGE) & ~again)
        self.engage_left = np.where(fresh_engage, ph.ENGAGE_TRIES - 1,
                                    self.engage_left - again).astype(np.int8)
        request = np.where(request != Request.NONE, request, vehicle_request).astype(np.int8)
        return request, reset

    def _policy(self, now_t: np.ndarray, own_fix: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The loss/staleness policy at the tracks' owners' clocks now_t (T,) s: each track's
        TrackState (T,), each agent's hold cause (K,; the own fix's included), the tracks' ages
        (T,) s and the tracks coasted (T,) (``swarm.onboard.policy``)."""
        tr = self.tracks
        fast = kernels.get()
        if fast is not None:
            return fast.track_policy(tr.n, self.left, tr.t, now_t, self.track_owner,
                                     self.stale_after, self.track_coll_only,
                                     self.track_is_target, own_fix, self.K,
                                     policy.COAST_AFTER_S, _POLICY_CODES)
        age = tr.age(now_t)
        states = policy.track_states(tr.initialised, self.left, age, self.stale_after)
        # a vehicle tracked only to be avoided (rule 10) never makes an agent hold: not heard
        # of, it is not avoided (it may be out of radio range, or not started)
        hold = policy.hold_causes(np.where(self.track_coll_only, TrackState.FRESH, states),
                                  self.track_is_target, self.track_owner, self.K)
        hold = np.where((hold == policy.HOLD_NONE) & (own_fix != ownfix.OK),
                        policy.HOLD_OWN_FIX, hold).astype(np.int8)
        return states, hold, age, policy.coasting(states, self.track_is_target, age)

    def _gate(self, inp: BatchInputs, hold: np.ndarray, now: np.ndarray, own_fix: np.ndarray
              ) -> tuple[np.ndarray, ...]:
        """Who the controller commands: (K,) the hold cause (the start time's added), the own
        state fresh, running, active (running, not holding), held (running, holding), giving
        way (rule 9), and (M,) the edges released (a neighbour that left the formation)."""
        b = self.batch
        fast = kernels.get()
        if fast is not None:
            K = self.K
            has_age = inp.own_age is not None
            return fast.gate(hold, as_vector(now, K, np.float64), self.go_at,
                             as_vector(inp.link_ok, K, np.bool_),
                             as_vector(inp.own_age if has_age else 0.0, K, np.float64), has_age,
                             self.phase, own_fix, self.departed, self.track_vertex,
                             b.n_vertices, self._edge_a, self._edge_b, OWN_STALE_S,
                             _GATE_CODES)
        hold = np.where((hold == policy.HOLD_NONE) & (now < self.go_at), policy.HOLD_START_TIME,
                        hold).astype(np.int8)
        # never command from a stale own state (after a freeze the link's cache is old)
        fresh = inp.link_ok if inp.own_age is None else inp.link_ok & (inp.own_age <= OWN_STALE_S)
        running = (self.phase == Phase.RUNNING) & fresh
        active = running & (hold == policy.HOLD_NONE)
        rv = np.zeros(b.n_vertices, dtype=bool)
        rv[self.track_vertex] = self.departed
        released = rv[self._edge_a] | rv[self._edge_b]
        held = running & ~active
        give_way = held & ((hold == policy.HOLD_FENCE_TARGET)
                           | ((hold == policy.HOLD_OWN_FIX) & (own_fix == ownfix.GLITCH)))
        return hold, fresh, running, active, held, give_way, released

    def _setpoints(self, out: ctl.BatchOutput, active: np.ndarray, held: np.ndarray,
                   fresh: np.ndarray, hv: np.ndarray, hw: np.ndarray, z: np.ndarray
                   ) -> tuple[np.ndarray, ...]:
        """(K,) what is sent and reported: v (m/s), w (rad/s), vz (m/s up: copters hold their
        layer), streamed, status, reason, e_theta (rad): the controller's for the active
        agents, the hold's (give way or stand still) for the held ones."""
        fast = kernels.get()
        if fast is not None:
            return fast.setpoints(out.v, out.w, out.status, out.reason, out.e_theta, active,
                                  held, fresh, hv, hw, as_vector(z, self.K, np.float64),
                                  self.copter, self.layer, self.max_climb, ALTITUDE_GAIN,
                                  self.phase, int(_STALE.status), int(_STALE.reason),
                                  _SETPOINT_CODES)
        with np.errstate(invalid="ignore"):
            vz = np.where(self.copter, np.clip(ALTITUDE_GAIN * (self.layer - z), -self.max_climb,
                                               self.max_climb), 0.0)
        stream = ((self.phase == Phase.STARTING) | (self.phase == Phase.RUNNING)) & fresh
        return (np.where(active, out.v, hv), np.where(active, out.w, hw),
                np.where(stream & np.isfinite(vz), vz, 0.0), stream,
                np.where(held, int(_STALE.status), out.status),
                np.where(held, int(_STALE.reason), out.reason),
                np.where(active, out.e_theta, np.nan))

    def _prove_for_lateness(self, now: float) -> None:
        """The safety filter's proof horizon from the newest control periods (the steps' own
        clock, so a replay proves as the agent did): longer after a late loop."""
        last, self._last_now = self._last_now, now
        if not now > last:  # the first step, or a clock that went back: no period to judge
            self._periods.clear()
            return
        self._periods.append(now - last)
        self.controller.prove_for(ctl.proof_horizon(self._periods, self.dt))

    def _start_time(self, started: np.ndarray, now: np.ndarray,
                    epoch: np.ndarray | None) -> None:
        """Rule 13: the agents started this step drive off together at the start command's
        common start time (scenario t = 0, when the target's own clock starts), not each when
        its autopilot is ready: PX4 enters OFFBOARD after a 1 s setpoint prestream, ArduPilot
        and MAVSDK at once, and the vehicles that went first had closed 1.5 s on a target
        standing still (then, in 5 of 14 SITL runs of such mixes, one vehicle was squeezed
        between its neighbours and circled for a minute). No start time, one in the past or one
        more than MAX_START_WAIT_S ahead (a clock that is off): at once."""
        at = np.full(self.K, -np.inf) if epoch is None else np.asarray(epoch, dtype=float)
        ok = np.isfinite(at) & (at > now) & (at - now <= MAX_START_WAIT_S)
        self.go_at = np.where(started, np.where(ok, at, -np.inf), self.go_at)

    def _own_fix(self, inp: BatchInputs, now: np.ndarray) -> np.ndarray:
        """The own-position gate (swarm.onboard.ownfix) on this period's reports (now (K,) s)."""
        K = self.K
        t = now if inp.own_age is None else now - np.where(np.isfinite(inp.own_age),
                                                           inp.own_age, 0.0)
        zero = np.zeros(K)
        return self.own.step(t, np.asarray(inp.x, float), np.asarray(inp.y, float),
                             zero if inp.own_vx is None else inp.own_vx,
                             zero if inp.own_vy is None else inp.own_vy,
                             np.full(K, -1) if inp.fix_type is None else inp.fix_type,
                             np.full(K, np.nan) if inp.own_acc is None else inp.own_acc, now)

    def _fence_target(self, P: np.ndarray, hold: np.ndarray) -> np.ndarray:
        """Hold the agents whose target estimate is closer to their fence than the enclosing
        ring needs (or outside it): the enclosure no longer fits inside, and the agent ahead of
        the target must have the time to give way before the fence pins it (evidence in
        docs/onboard.md)."""
        for (poly, agents, _), ring in zip(self.fences, self.rings):
            tp = P[self.track_vertex[self.target_track[agents]]]
            with np.errstate(invalid="ignore"):
                out = np.isfinite(tp).all(axis=1) & (fence.clearance(tp, poly) < ring)
            hold[agents] = np.where(out & (hold[agents] == policy.HOLD_NONE),
                                    policy.HOLD_FENCE_TARGET, hold[agents])
        return hold

    def _observe(self, inp: BatchInputs) -> None:
        """Observations into the tracks in arrival order (round r = each track's r-th message of
        this step), then liveliness."""
        k = np.asarray(inp.obs_track, dtype=np.intp)
        fast = kernels.get()
        if k.size and fast is not None:
            J = k.size
            has_std = inp.obs_std is not None
            t, rank, rounds = fast.observe(
                np.ascontiguousarray(k), as_vector(inp.obs_t, J, np.float64),
                self._no_offsets if inp.offsets is None
                else as_vector(inp.offsets, self.tracks.size, np.float64),
                inp.offsets is not None,
                as_vector(inp.obs_std if has_std else 0.0, J, np.float64), has_std,
                self.r_floor, self.tracks.r_pos,
                as_vector(True if inp.obs_formation is None else inp.obs_formation, J, np.bool_),
                self.left, self.departed)
            if inp.obs_intent is not None:
                self._take_intent(k, t, np.asarray(inp.obs_intent, dtype=float))
            if rounds == 1:  # one message per track (nearly every period)
                self.tracks.add(k, t, inp.obs_z, inp.obs_has_vel)
            else:
                for r in range(rounds):
                    j = rank == r
                    self.tracks.add(k[j], t[j], inp.obs_z[j], inp.obs_has_vel[j])
        elif k.size:
            t = np.asarray(inp.obs_t, dtype=float)
            if inp.offsets is not None:
                t = t - inp.offsets[k]
            self.left[k] = False
            order = np.argsort(k, kind="stable")
            ks = k[order]
            new_track = ks[1:] != ks[:-1]
            if new_track.all():  # one message per track (nearly every period): one round
                rank = np.zeros(k.size, dtype=np.intp)
            else:
                first = np.flatnonzero(np.concatenate(([True], new_track)))
                rank = np.empty(k.size, dtype=np.intp)
                runs = np.concatenate((first[1:], [k.size])) - first  # each agent's count
                rank[order] = np.arange(k.size) - np.repeat(first, runs)
            formation = (np.ones(k.size, dtype=bool) if inp.obs_formation is None
                         else np.asarray(inp.obs_formation, dtype=bool))
            if inp.obs_std is not None:  # the newest reported accuracy sets each track's R
                std = np.asarray(inp.obs_std, dtype=float)
                ok = np.isfinite(std)
                self.tracks.r_pos[k[ok]] = np.maximum(std[ok], self.r_floor[k[ok]])
            if inp.obs_intent is not None:
                self._take_intent(k, t, np.asarray(inp.obs_intent, dtype=float))
            for r in range(int(rank.max()) + 1):
                j = rank == r
                self.tracks.add(k[j], t[j], inp.obs_z[j], inp.obs_has_vel[j])
                self.departed[k[j]] = ~formation[j]  # the newest message says
        self.left[np.asarray(inp.joined, dtype=np.intp)] = False
        self.left[np.asarray(inp.left, dtype=np.intp)] = True

    def _take_intent(self, k: np.ndarray, t: np.ndarray, intent: np.ndarray) -> None:
        """The newest state's word on what each track's vehicle does unheard (a late state
        does not overwrite a newer one); coast times capped at MAX_COAST_S."""
        # plain floats: a handful of messages a period, where numpy's calls cost the most
        tl, kl, rows = t.tolist(), k.tolist(), intent.tolist()
        seen = self._intent_t
        for j in np.argsort(t, kind="stable").tolist():  # in time order: the newest last
            if tl[j] >= seen[kl[j]]:
                row = rows[j]
                if not (math.isfinite(row[4]) and row[4] >= 0.0):
                    row[1] = row[2] = row[3] = math.nan
                    row[4] = DEFAULT_COAST_S
                row[4] = min(row[4], MAX_COAST_S)
                self.intent[kl[j]] = row
                seen[kl[j]] = tl[j]

    def _own_now(self, inp: BatchInputs, now: np.ndarray) -> np.ndarray:
        """The own heading (K,) carried from its report's stamp to ``now`` with the turn rate
        of the last two reports (at most OWN_STALE_S ahead; reports TURN_RATE_GAP_S or more
        apart give no rate). The report is as old as the telemetry (up to a stream period,
        plus the link): acting on a 50 ms old own pose against neighbour and target estimates
        predicted to now, the deployed simulator's agents 3 and 4 fell into the heading limit
        cycle that SITL showed once a lap (0.89 m; carried to now: 0.11 m)."""
        h = np.asarray(inp.heading, dtype=float)
        if inp.own_age is None:
            return h
        fast = kernels.get()
        if fast is not None:
            K = self.K
            return fast.own_heading(as_vector(h, K, np.float64),
                                    as_vector(inp.own_age, K, np.float64),
                                    as_vector(now, K, np.float64), self._head, self._head_t,
                                    self._head_w, TURN_RATE_GAP_S, OWN_STALE_S)
        with np.errstate(invalid="ignore", divide="ignore"):  # gap 0: not a new report
            age = np.where(np.isfinite(inp.own_age), inp.own_age, 0.0)
            t_rep = now - age
            new = np.isfinite(h) & (t_rep > self._head_t + 1e-9)
            gap = t_rep - self._head_t
            w = np.where(gap < TURN_RATE_GAP_S, wrap_angle(h - self._head) / gap, 0.0)
        self._head_w = np.where(new, np.where(np.isfinite(w), w, 0.0), self._head_w)
        self._head = np.where(new, h, self._head)
        self._head_t = np.where(new, t_rep, self._head_t)
        return h + self._head_w * np.clip(age, 0.0, OWN_STALE_S)

    def _vertices(self, inp: BatchInputs, coasting: np.ndarray, age: np.ndarray,
                  now_t: np.ndarray, now: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The controller's vertex arrays: own positions (carried to now) and the policy's
        estimates (the tracks ``coasting`` (T,) coasted ``age`` (T,) s after their newest
        state), and (V,) the vertices coasted (unheard: they avoid nobody)."""
        b = self.batch
        tr = self.tracks
        pos, vel, std = tr.estimate(now_t)
        self.estimates = (pos, std)  # this step's track estimates, before coasting (telemetry)
        still = np.flatnonzero(coasting) if coasting.any() else _NONE
        if still.size:
            pos, vel = pos.copy(), vel.copy()
            it = self.intent[still]
            with np.errstate(invalid="ignore"):
                pos[still], vel[still] = policy.coasted(
                    tr.x[still, :, 0], tr.x[still, :, 1], it[:, 0], it[:, 1], it[:, 2],
                    it[:, 3], it[:, 4], self.track_amax[still], age[still])
        fast = kernels.get()
        if fast is not None:
            own = self.own
            return fast.vertices(b.self_idx, self.track_vertex, b.n_vertices, own.xy, own.v,
                                 own.t, as_vector(now, self.K, np.float64),
                                 inp.own_age is not None, OWN_STALE_S, pos, vel, coasting)
        P = np.empty((b.n_vertices, 2))
        Pd = np.zeros((b.n_vertices, 2))
        # the trusted own position (ownfix), carried to now like the estimates
        P[b.self_idx] = self.own.at(now, OWN_STALE_S) if inp.own_age is not None else self.own.xy
        P[self.track_vertex] = pos
        Pd[self.track_vertex] = vel
        lone = np.zeros(b.n_vertices, dtype=bool)
        lone[self.track_vertex[still]] = True
        return P, Pd, lone


# ---------------------------------------------------------------- one agent


@dataclass(frozen=True)
class EdgeView:
    name: str
    d_m: float
    margin_m: float  # to the nearer hard limit, m
    err_m: float = 0.0  # distance error d - d*, m


@dataclass(frozen=True)
class TrackView:
    source: str  # "2" or "target"
    state: str  # fresh, never_seen, stale, left
    age_s: float
    pos_std_m: float
    x_m: float
    y_m: float


@dataclass(frozen=True)
class CoreTelemetry:
    """What the core knows after a step, for telemetry, preflight and the monitor."""

    phase: str
    status: str
    reason: str
    e_theta_rad: float
    edges: tuple[EdgeView, ...]
    tracks: tuple[TrackView, ...]
    funnel_relaxed_s: float
    accepted: int
    rejected: int
    replayed: int
    too_old: int
    own_fix: str = "ok"  # ok, rejecting (dead reckoning), glitch, no_fix, degraded
    own_rejected: int = 0  # own GNSS reports rejected by the gate so far
    own_jump_m: float = 0.0  # the newest rejected report's distance from the estimate
    hold: str = "none"  # why the core holds while running (policy.HOLD_NAMES)
    fence_limited: bool = False  # rule 8 cut the speed this step


@dataclass(frozen=True)
class StepResult:
    setpoint: Setpoint
    telemetry: CoreTelemetry
    events: tuple[str, ...]


class OnboardCore:
    """One agent's core (agent numbers 1..N at this boundary; source 0 is the target)."""

    def __init__(self, model: ScenarioModel, agent: int) -> None:
        if not 1 <= agent <= model.n:
            raise ValueError(f"agent must be in 1..{model.n}, got {agent}")
        self.model = model
        self.agent = agent
        self.batch = BatchCore([(model, [agent - 1])])
        self.neighbours = [j + 1 for j in self.batch.views[0].neighbours]
        self.others = self.batch.others[0]  # tracked only to be avoided (rule 10)
        self._track_of = {int(s): k for k, s in enumerate(self.batch.track_source)}
        self.last: StepResult | None = None
        # what the telemetry names and compares, once (plain values: a few a period)
        self._sources = self.batch.track_source.tolist()  # each track's source (ints)
        self._track_names = [self._names(s) for s in self._sources]
        self._track_words = [("target" if s == 0 else f"neighbour {s}", coll) for s, coll
                             in zip(self._sources, self.batch.track_coll_only.tolist())]
        view = self.batch.views[0]
        self._edge_rows = [(model.names[r], float(model.d_min[r]), float(model.d_max[r]),
                            float(model.d_star[r])) for r in view.edge_rows]
        # what the limit_* calls lowered, in AUTOPILOT_LIMITS' order (speed m/s, turn rate
        # rad/s, braking m/s^2, turn acceleration rad/s^2; inf where not lowered): what a
        # replay of this core's steps needs besides its inputs (recorded every step)
        self.autopilot_limits: tuple[float, ...] = (math.inf,) * len(AUTOPILOT_LIMITS)

    def limit_to(self, limits: tuple[float, ...]) -> None:
        """Lower the core as ``autopilot_limits`` says another core was."""
        if len(limits) != len(AUTOPILOT_LIMITS):
            raise ValueError(f"{len(AUTOPILOT_LIMITS)} autopilot limits "
                             f"({', '.join(AUTOPILOT_LIMITS)}) expected, got {limits!r}")
        for name, value in zip(AUTOPILOT_LIMITS, limits):
            if math.isfinite(value):
                getattr(self, f"limit_{name}")(value)

    def _lower(self, name: str, limit: np.ndarray, value: float) -> None:
        """Lower the vehicle's entry of a controller limit (K = 1) to value where that is
        positive and below it (an autopilot that allows more changes nothing), and note it
        in ``autopilot_limits``."""
        if value > 0.0:
            limit[0] = min(limit[0], float(value))
            i = AUTOPILOT_LIMITS.index(name)
            lowered = list(self.autopilot_limits)
            lowered[i] = min(lowered[i], float(value))
            self.autopilot_limits = tuple(lowered)

    def plan_ahead(self, delay_s: float) -> None:
        """Plan each command for delay_s after it is sent (the autopilot's loop delay: a
        setpoint waits for its loop's next pass), 0 <= delay_s <= MAX_AHEAD_S."""
        if not (math.isfinite(delay_s) and 0.0 <= delay_s <= MAX_AHEAD_S):
            raise ValueError(f"a plan-ahead delay must be 0 to {MAX_AHEAD_S:g} s, "
                             f"got {delay_s!r}")
        self.batch.ahead_s = float(delay_s)

    @property
    def braking_m_s2(self) -> float:
        """The deceleration (m/s^2) the safety filter's room to stop assumes for this vehicle."""
        return float(self.batch.controller.amax[0])

    def limit_braking(self, decel_m_s2: float) -> None:
        """Plan every stop at no more than decel_m_s2 (what the autopilot lets its setpoint
        slow down at, when that is less than the scenario's vehicle.max_accel)."""
        self._lower("braking", self.batch.controller.amax, decel_m_s2)

    @property
    def speed_m_s(self) -> float:
        """The speed limit (m/s) the controller commands and plans with."""
        return float(self.batch.controller.vmax[0])

    def limit_speed(self, v_m_s: float) -> None:
        """Drive at no more than v_m_s (the autopilot's own limit, when below the scenario's
        vehicle.max_speed)."""
        self._lower("speed", self.batch.controller.vmax, v_m_s)

    @property
    def turn_rate_rad_s(self) -> float:
        """The turn-rate limit (rad/s) the controller commands and plans with."""
        return float(self.batch.controller.wmax[0])

    def limit_turn_rate(self, w_rad_s: float) -> None:
        """Turn at no more than w_rad_s (the autopilot's own limit, when below the scenario's
        vehicle.max_turn_rate)."""
        self._lower("turn_rate", self.batch.controller.wmax, w_rad_s)

    @property
    def turn_accel_rad_s2(self) -> float:
        """The turn acceleration (rad/s^2) the heading law's approach is planned with."""
        return float(self.batch.controller.wacc[0])

    def limit_turn_accel(self, a_rad_s2: float) -> None:
        """Plan the heading law's approach with no more than a_rad_s2 (the autopilot's own
        turn-rate ramp, when below the scenario's vehicle.max_turn_accel_deg)."""
        self._lower("turn_accel", self.batch.controller.wacc, a_rad_s2)

    def _names(self, source: int) -> str:
        return "target" if source == 0 else str(source)

    def step(self, inp: Inputs) -> StepResult:
        """One control period: plain data in, setpoint, telemetry and events out."""
        bc = self.batch
        own = inp.own
        track_of = self._track_of
        obs = [o for o in inp.observations if o.source in track_of]
        # one array each of the messages' and the own state's numbers, sliced (a few values
        # a period: numpy's calls cost more than the work)
        m = np.array([(track_of[o.source], o.t_s, o.x_m, o.vx_m_s, o.y_m, o.vy_m_s, o.formation,
                       o.pos_std_m, o.heading_rad, o.cmd_v_m_s, o.cmd_w_rad_s, o.turn_s,
                       o.coast_s) for o in obs], dtype=float).reshape(-1, 13)
        get = inp.clock_offsets_s.get
        offsets = np.array([get(s, 0.0) for s in self._sources], dtype=float)
        live = [lv for lv in inp.liveliness if lv.source in track_of]
        nan = math.nan
        f = np.array([own.x_m, own.y_m, own.heading_rad, inp.now - own.t_s, own.z_m,
                      own.vx_m_s, own.vy_m_s, own.pos_std_m] if own
                     else [nan, nan, nan, math.inf, nan, 0.0, 0.0, nan])
        flag = np.array([*((own.armed, own.guided, own.link_ok, own.landed,
                            own.mode_class == "pilot") if own
                           else (False, False, False, True, False)),
                         bool(inp.request_failed)], dtype=bool)
        code = np.array([int(inp.action), own.fix_type if own else -1])
        bi = BatchInputs(
            now=inp.now, x=f[0:1], y=f[1:2], heading=f[2:3], armed=flag[0:1],
            guided=flag[1:2], link_ok=flag[2:3], own_age=f[3:4], z=f[4:5], landed=flag[3:4],
            pilot=flag[4:5], obs_track=m[:, 0].astype(np.intp), obs_t=m[:, 1],
            obs_z=m[:, 2:6].reshape(-1, 2, 2),
            obs_has_vel=np.isfinite(m[:, 3]) & np.isfinite(m[:, 5]),
            obs_formation=m[:, 6] != 0.0,
            left=np.array([track_of[lv.source] for lv in live if not lv.alive], dtype=np.intp),
            joined=np.array([track_of[lv.source] for lv in live if lv.alive], dtype=np.intp),
            action=code[0:1], failed=flag[5:6], offsets=offsets, own_vx=f[5:6],
            own_vy=f[6:7], fix_type=code[1:2], own_acc=f[7:8], obs_std=m[:, 7],
            obs_intent=m[:, 8:13], start_epoch=np.array([inp.start_epoch_s]))
        prev = self.last
        out = bc.step(bi)
        sp = Setpoint(float(out.v[0]), float(out.w[0]), bool(out.stream[0]),
                      Request(int(out.request[0])), float(out.vz[0]),
                      float(out.own_xy[0, 0]), float(out.own_xy[0, 1]))
        tel = self._telemetry(inp, out)
        res = StepResult(sp, tel, self._events(prev, tel, inp))
        self.last = res
        return res

    def _telemetry(self, inp: Inputs, out: BatchOutputs) -> CoreTelemetry:
        bc = self.batch
        tr = bc.tracks
        pos, std = bc.estimates
        age = tr.age(inp.now)
        tracks = tuple(TrackView(name, _TRACK_STATES[st], a, sd, p[0], p[1])
                       for name, st, a, sd, p in zip(self._track_names,
                                                     out.track_state.tolist(), age.tolist(),
                                                     std.tolist(), pos.tolist()))
        edges = []
        b = bc.batch
        rel = out.P[b.edges.a] - out.P[b.edges.b]
        for (name, d_min, d_max, d_star), d in zip(self._edge_rows,
                                                   np.hypot(rel[:, 0], rel[:, 1]).tolist()):
            if math.isfinite(d):
                edges.append(EdgeView(name, d, min(d - d_min, d_max - d), d - d_star))
        return CoreTelemetry(_PHASE_NAMES[int(out.phase[0])],
                             _STATUS_NAMES[int(out.status[0])],
                             self._reason(inp, out), float(out.e_theta[0]), tuple(edges), tracks,
                             float(bc.controller.relaxed_s[0]), sum(tr.accepted.tolist()),
                             sum(tr.rejected.tolist()), sum(tr.replayed.tolist()),
                             sum(tr.too_old.tolist()), self._own_fix_state(int(out.own_fix[0])),
                             int(bc.own.rejected[0]), float(bc.own.jump_m[0]),
                             policy.HOLD_NAMES[int(out.hold[0])],
                             bool(bc.controller.fence_limited[0]))

    def _own_fix_state(self, cause: int) -> str:
        if cause != ownfix.OK:
            return {ownfix.GLITCH: "glitch", ownfix.NO_FIX: "no_fix",
                    ownfix.DEGRADED: "degraded"}[cause]
        return "rejecting" if self.batch.own.dead_reckoning()[0] else "ok"

    def _reason(self, inp: Inputs, out: BatchOutputs) -> str:
        phase = Phase(int(out.phase[0]))
        if inp.request_failed:
            return f"request failed: {inp.request_failed}"
        if inp.own is None or not inp.own.link_ok:
            return "vehicle link lost (no autopilot heartbeat)"
        if inp.now - inp.own.t_s > OWN_STALE_S:
            return f"own state {inp.now - inp.own.t_s:.1f} s old: not commanding"
        if phase != Phase.RUNNING:
            if phase == Phase.PREEMPTED:
                own = inp.own
                who = own.mode_class or "unknown"
                state = f"mode {own.mode or '?'}" if own.armed else "disarmed"
                return f"autopilot took over ({who}): {state}; waiting for a new start"
            z = inp.own.z_m
            layer = float(self.batch.layer[0])
            return {Phase.IDLE: "waiting for start", Phase.STARTING: "arming, entering guided",
                    Phase.HOLDING: "operator hold", Phase.STOPPED: "on the ground, disarmed",
                    Phase.TAKING_OFF: f"taking off: {z:.1f} of {layer:.1f} m",
                    Phase.LANDING: f"landing: {z:.1f} m",
                    Phase.RETURNING: f"returning to launch: {z:.1f} m"}[phase]
        parts = []
        bc = self.batch
        for (what, coll), st in zip(self._track_words, out.track_state.tolist()):
            if coll:  # avoided only (rule 10): its loss does not change what the agent does
                continue
            if st == TrackState.NEVER_SEEN:
                parts.append(f"no estimate of {what} yet")
            elif st == TrackState.LEFT:
                parts.append(f"{what} left the mesh")
            elif st == TrackState.STALE:
                parts.append(f"{what} estimate stale")
        gone = [f"{what} left the formation (its edges released, collision kept)"
                for (what, _), dep in zip(self._track_words, bc.departed.tolist()) if dep]
        hold = int(out.hold[0])
        if hold == policy.HOLD_OWN_FIX:
            parts.append(self._own_fix_words(inp, int(out.own_fix[0])))
        elif hold == policy.HOLD_START_TIME:
            parts.append(f"engaged; driving off with the others at the start time, in "
                         f"{float(self.batch.go_at[0]) - inp.now:.1f} s")
        elif hold == policy.HOLD_FENCE_TARGET:
            parts.append(f"target closer than {self.batch.rings[0]:.2f} m to the geofence "
                         f"(the enclosure no longer fits): holding inside it")
        elif bc.own.dead_reckoning()[0]:
            parts.append(f"own GNSS report {bc.own.jump_m[0]:.1f} m off the estimate: rejected, "
                         f"dead reckoning")
        if int(out.hold[0]) == policy.HOLD_NONE and bc.controller.fence_limited[0]:
            parts.append("at the geofence: speed limited to stay inside")
        if int(out.hold[0]) == policy.HOLD_NONE:
            parts = [p + ", coasted on its last setpoint to a stop" for p in parts]
            return "; ".join([_REASON_NAMES[int(out.reason[0])]] + parts + gone)
        return "holding: " + "; ".join(parts + gone)

    def _own_fix_words(self, inp: Inputs, cause: int) -> str:
        own = self.batch.own
        if cause == ownfix.GLITCH:
            return (f"own GNSS report {own.jump_m[0]:.1f} m off the estimate for more than "
                    f"{ownfix.DEAD_RECKON_S:g} s (a glitch): position not trusted")
        if cause == ownfix.NO_FIX:
            fix = inp.own.fix_type if inp.own else -1
            return f"own GNSS has no 3D fix ({FIX_NAMES.get(fix, fix)})"
        acc = inp.own.pos_std_m if inp.own else math.nan
        return (f"own GNSS accuracy {acc:.2f} m beyond the {float(own.limit_m()[0]):.2f} m the "
                f"limits allow")

    def _events(self, prev: StepResult | None, tel: CoreTelemetry,
                inp: Inputs) -> tuple[str, ...]:
        ev = []
        if inp.action != Action.NONE:
            ev.append(f"command {inp.action.name.lower()}")
            if inp.action == Action.STOP and tel.phase == "holding":
                ev.append("stop in the air: holding instead (no command disarms a flying "
                          "vehicle); send land or rtl")
        if prev is None or prev.telemetry.phase != tel.phase:
            ev.append(f"phase {prev.telemetry.phase if prev else 'none'} -> {tel.phase}")
        was = prev.telemetry.own_fix if prev else "ok"
        if was != tel.own_fix:
            what = {"ok": "own GNSS agrees with the estimate again",
                    "rejecting": f"own GNSS report {tel.own_jump_m:.2f} m off the estimate: "
                                 f"rejected, dead reckoning",
                    "glitch": f"own GNSS off the estimate for {ownfix.DEAD_RECKON_S:g} s: "
                              f"holding",
                    "no_fix": "own GNSS lost its 3D fix: holding",
                    "degraded": "own GNSS accuracy beyond the limits' margin: holding"}
            ev.append(f"own fix {was} -> {tel.own_fix}: {what[tel.own_fix]}")
        if tel.phase == "running" and (prev.telemetry.hold if prev else "none") != tel.hold \
                and "never_seen" not in (tel.hold, prev.telemetry.hold if prev else ""):
            ev.append(f"hold {prev.telemetry.hold if prev else 'none'} -> {tel.hold}: "
                      f"{tel.reason}")
        if (prev is not None and prev.telemetry.fence_limited) != tel.fence_limited:
            ev.append("at the geofence: speed limited to stay inside" if tel.fence_limited
                      else "clear of the geofence again")
        before = {t.source: t.state for t in prev.telemetry.tracks} if prev else {}
        for t in tel.tracks:
            if before.get(t.source, "never_seen") != t.state:
                ev.append(f"{'target' if t.source == 'target' else 'neighbour ' + t.source}: "
                          f"{before.get(t.source, 'never_seen')} -> {t.state}")
        return tuple(ev)

    def snapshot(self) -> CoreTelemetry | None:
        """The newest step's telemetry (preflight reads this, never the agent's attributes)."""
        return self.last.telemetry if self.last else None


__all__ = ["Action", "BatchCore", "BatchInputs", "BatchOutputs", "Inputs", "OnboardCore",
           "Phase", "Request", "Setpoint", "StepResult"]


_TRACK_STATES = {int(st): st.name.lower() for st in TrackState}
_NONE = np.zeros(0, dtype=np.intp)  # no tracks (indices)
_PHASE_NAMES = {int(p): p.name.lower() for p in Phase}
_STATUS_NAMES = {int(st): st.name.lower() for st in ctl.Status}
_REASON_NAMES = {int(r): r.name.lower() for r in ctl.Reason}
# the compiled twins' constants (swarm.core.kernels track_policy, gate, setpoints), in order
_POLICY_CODES = np.array([TrackState.FRESH, TrackState.NEVER_SEEN, TrackState.STALE,
                          TrackState.LEFT, policy.HOLD_NONE, policy.HOLD_NEVER_SEEN,
                          policy.HOLD_TARGET_LOST, policy.HOLD_OWN_FIX, ownfix.OK],
                         dtype=np.int64)
_GATE_CODES = np.array([policy.HOLD_NONE, policy.HOLD_START_TIME, policy.HOLD_FENCE_TARGET,
                        policy.HOLD_OWN_FIX, ownfix.GLITCH, Phase.RUNNING], dtype=np.int64)
_SETPOINT_CODES = np.array([Phase.STARTING, Phase.RUNNING], dtype=np.int64)
_CYCLE_CODES = np.array([Phase.IDLE, Phase.STARTING, Phase.RUNNING, Phase.HOLDING,
                         Phase.STOPPED, Phase.PREEMPTED, Phase.TAKING_OFF, Phase.LANDING,
                         Phase.RETURNING, Action.START, Action.HOLD, Action.STOP,
                         Action.LAND, Action.RTL, Request.NONE, Request.ENGAGE, Request.HOLD,
                         Request.STOP, Request.TAKEOFF, Request.LAND, Request.RTL],
                        dtype=np.int64)

