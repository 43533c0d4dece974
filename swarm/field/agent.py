"""The onboard agent (``swarm agent CONFIG --agent i``): the I/O shell around the onboard core.

Each control period: the own vehicle's state from MAVLink, the mesh samples and liveliness
changes that arrived, decoded (``swarm.field.inbox``), one ``OnboardCore.step``, then the
core's vehicle request carried out (arm and enter OFFBOARD/GUIDED, hold, stop), its setpoint
streamed, the own state published on the mesh, telemetry at ``TELEMETRY_RATE_HZ``, and with
``--record`` every input and output written for ``swarm replay``. Every decision is the core's
(docs/onboard.md); this module only moves data. A clock-sync thread measures the neighbours'
clock offsets (inputs of the next step) and answers preflight queries from the core's
snapshot. SIGTERM/SIGINT: the vehicle is told to hold, the mesh closed, files flushed.
"""

from __future__ import annotations

import contextlib
import gc
import json
import logging
import math
import os
import random
import signal
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm.config import Scenario, scenario_sha256
from swarm.core import kernels
from swarm.core.controller import HOLD_PERIODS
from swarm.errors import ConfigError, LinkError
from swarm.field import geofence, inbox, recording
from swarm.mesh import keys, limits
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import Impairment, ZenohMesh
from swarm.onboard.core import MAX_AHEAD_S, OnboardCore, StepResult
from swarm.onboard.inputs import Inputs, OwnState, Request
from swarm.scenario import build
from swarm.vehicle.flavours import param_text

log = logging.getLogger("swarm.agent")

TELEMETRY_RATE_HZ = msg.TELEMETRY_RATE_HZ
CLOCK_SYNC_PERIOD_S = 5.0


@dataclass
class AgentOptions:
    scenario: Scenario
    agent: int  # 1..N
    vehicle_url: str
    zenoh: dict | str | Path
    backend: str = "pymavlink"
    sysid: int | None = None
    signing_key: bytes | None = None
    record: str | None = None  # input recording for swarm replay
    impaired: bool = True  # apply [network] impairment to what this agent receives
    baud: int = 57600
    clock_offset_s: float = 0.0  # fault injection for tests: this agent's clock runs ahead
    # fault injection, (S s after the drive-off, for D s): the control loop blocks while the
    # process and the link's transmit thread live; each period a random 0 to OVERLOAD_EXTRA
    # periods late
    stall: tuple[float, float] | None = None
    overload: tuple[float, float] | None = None
    kind: str | None = None  # the fleet file's vehicle kind ("px4", "px4-copter", ...)
    tlog: str | None = None  # a telemetry log of the autopilot link (MAVSDK: received only)
    gcs: str | None = None  # forward the autopilot link to a ground station (pymavlink)
    faults: str | None = None  # swarm chaos: a fault file read again whenever it changes


# the control period starts on a fresh vehicle position up to this many periods before or
# after its tick (the state-to-neighbour latency: issue 14)
ALIGN_PERIODS = 0.25
FAST_STREAM = 2  # positions per period (median): a faster stream is not locked to
STATUSTEXT_LINES = 3  # the autopilot's newest STATUSTEXT lines in each telemetry message
OVERLOAD_WINDOW = 40  # control periods (2 s at 20 Hz) the overload budget is counted over
OVERLOAD_BUDGET = 0.1  # overloaded: more than this fraction of them late (> 1.5 periods) ...
OVERLOAD_EXTRA = 1.5  # the overload knob: each period up to this many periods late


def overloaded(periods: list[float], dt: float) -> tuple[bool, str]:
    """Overload as a fault (issue 13): (overloaded, why) from the newest control periods (s).

    Overloaded when more than OVERLOAD_BUDGET of the last OVERLOAD_WINDOW periods were late
    (> 1.5 dt). The vehicle stays safe either way: every setpoint is proven for HOLD_PERIODS
    periods, and a period longer than that has the link's watchdog send zero (the vehicle
    brakes); this says why it stutters. One long period is a glitch, not an overload."""
    last = periods[-OVERLOAD_WINDOW:]
    late = sum(p > 1.5 * dt for p in last)
    if late > OVERLOAD_BUDGET * OVERLOAD_WINDOW:
        beyond = sum(p > HOLD_PERIODS * dt for p in last)
        return True, (f"{late} of the last {len(last)} control periods late, {beyond} beyond "
                      f"the watchdog, longest {max(last):.2f} s (period {dt:.2f} s)")
    return False, ""


def _or(x: float, missing: float) -> float:
    """x if it is a number, else the wire's 'not reported' value."""
    return x if math.isfinite(x) else missing


def own_state(st, now: float, now_m: float, flavour) -> OwnState | None:
    """The link's VehicleState on the agent's clock (its age kept), its mode classified."""
    if st is None:
        return None
    who = flavour.mode_class(st.mode) if flavour is not None else "unknown"
    return OwnState(now - max(0.0, now_m - st.t_s), st.x_m, st.y_m, st.heading_rad, st.vx_m_s,
                    st.vy_m_s, st.armed, st.guided, st.link_ok, st.mode, who, st.z_m, st.vz_m_s,
                    st.landed, st.fix_type, st.h_acc_m)


class Pacer:
    """The control loop's clock: each period's start, on the vehicle's position stream."""

    def __init__(self, dt: float, link) -> None:
        self.dt = dt
        self.link = link  # a VehicleLink: wait_state
        self.positions = 0  # vehicle positions seen
        self.counts: deque[int] = deque([1] * 8, maxlen=8)  # positions per period

    def wait(self, tick: float) -> float:
        """Wait for the period due at ``tick`` (monotonic s); the tick the next one counts
        from. With the autopilot streaming positions at the loop's rate (the link asks for
        that), the period starts on the next one from ALIGN_PERIODS before the tick to
        ALIGN_PERIODS after it and the schedule moves there: the loop locks to the stream, so
        the state the agent acts on and publishes is a step's compute old, not up to a period.
        Without one in that window, at its end: re-centred there while the stream runs (it
        drifted out of the window), the schedule kept when it has stopped (no stream does not
        slow the loop down). A stream of FAST_STREAM or more positions per period is
        not waited for (its newest is fresh enough; locking to it would speed the loop up). A
        late loop does not catch up: the period slips."""
        now = time.monotonic()
        if tick <= now:
            return now
        align = ALIGN_PERIODS * self.dt
        # the stream's positions per period: the median of the last few (a blocked period's
        # pile-up is not a fast stream)
        fast = statistics.median(self.counts) >= FAST_STREAM
        wake = tick if fast else tick - align
        if wake > now:
            time.sleep(wake - now)  # the loop's own pacing
        seen = self.positions
        self.positions = self.link.wait_state(seen, 0.0 if fast else
                                               tick + align - time.monotonic())
        self.counts.append(self.positions - seen)
        if fast or (self.positions == seen and not any(list(self.counts)[-3:])):
            return tick
        return time.monotonic()  # on the position, or re-centred on a stream that drifted


class Agent:
    def __init__(self, opt: AgentOptions) -> None:
        self.opt = opt
        sc = opt.scenario
        self.model = build(sc)
        self.name = sc.name
        self.i = opt.agent
        self.core = OnboardCore(self.model, self.i)  # raises for an agent outside 1..N
        if kernels.will_build():
            log.info("agent %d: compiling the onboard core's kernels once (about 25 s)", self.i)
        kernels.get()  # loaded (or compiled) now, not in the first control period
        if opt.backend == "mavsdk" and sc.copters:
            raise ConfigError("--backend", "the mavsdk backend drives PX4 rovers only: fly "
                                           "copters (takeoff, altitude hold, land) with pymavlink")
        try:
            self.expected_kind()
        except ValueError as exc:
            raise ConfigError("--kind", str(exc)) from None
        self.nbrs = self.core.neighbours
        self.sources = set(self.nbrs) | {0} | set(self.core.others)
        self.dt = 1.0 / sc.vehicle.control_rate_hz
        self.counters = inbox.Counters()
        self.gate = inbox.CommandGate()  # replay protection of the commands
        self.sha256 = scenario_sha256(sc.source)
        self.offsets: dict[str, tuple[float, float]] = {}  # neighbour -> (offset, jitter) s
        self.periods: deque[float] = deque(maxlen=200)
        self.driving_periods: deque[float] = deque(maxlen=OVERLOAD_WINDOW)
        self.missed = 0
        self._overloaded = False
        self._overload_on = False  # the overload knob acted (logged once)
        self._rng = random.Random(self.i)  # the overload knob's lateness
        self._fault_clock_s = 0.0  # swarm chaos: a clock jump from the fault file
        self._faults_mtime = -1
        self.running = True
        self.seq = 0
        self.tel_seq = 0
        self.request_failed = ""
        self.link = None
        self.coast_base_s = -1.0  # published as coast_s once the autopilot is read (-1: not)
        self.turn_s = 0.0  # how long of a coast the vehicle keeps turning (_coast_base)
        self.mesh: ZenohMesh | None = None
        self.recorder: recording.Writer | None = None
        self._sync_stop = threading.Event()
        self._preflight = None
        self._running_since: float | None = None

    def clock(self) -> float:
        """This agent's clock (Unix seconds), with the test-only injected offset."""
        return time.time() + self.opt.clock_offset_s + self._fault_clock_s

    # ------------------------------------------------------------------ wiring
    def _open_link(self):
        sysid = self.opt.sysid or self.i
        if self.opt.backend == "mavsdk":
            from swarm.vehicle.mavsdk_link import MavsdkLink

            if self.opt.gcs:
                log.warning("agent %d: --gcs needs the pymavlink backend: ignored", self.i)
            return MavsdkLink(self.opt.vehicle_url, sysid, self.opt.baud,
                              watchdog_s=HOLD_PERIODS * self.dt, datum=self.opt.scenario.site.datum,
                              tlog=self.opt.tlog,
                              position_rate_hz=max(10.0, self.opt.scenario.vehicle.control_rate_hz))
        from swarm.vehicle.mavlink_link import MavlinkLink

        # the stream stops HOLD_PERIODS control periods after the newest setpoint (the
        # watchdog): the controller proved each setpoint for that long
        return MavlinkLink(self.opt.vehicle_url, sysid, baud=self.opt.baud,
                           signing_key=self.opt.signing_key,
                           setpoint_rate_hz=max(10.0, self.opt.scenario.vehicle.control_rate_hz),
                           watchdog_s=HOLD_PERIODS * self.dt, expect_kind=self.expected_kind(),
                           datum=self.opt.scenario.site.datum, tlog=self.opt.tlog,
                           gcs=self.opt.gcs)

    def expected_kind(self) -> str:
        """The fleet file's kind, completed with the scenario's vehicle type."""
        kind, vtype = self.opt.kind, self.opt.scenario.vehicle.type
        if kind and "-" in kind:
            if not kind.endswith("-" + vtype):
                raise ValueError(f"the fleet file says {kind} but the scenario's [vehicle] "
                                 f"type is {vtype}")
            return kind
        return f"{kind}-{vtype}" if kind else vtype

    def run(self) -> int:
        """The process's life: returns the exit code."""

        def stop(signum, frame) -> None:
            self.running = False

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)
        net = self.opt.scenario.network
        imp = Impairment(net.delay_ms, net.jitter_ms, net.loss, net.seed * 1000 + self.i) \
            if self.opt.impaired else Impairment()
        with contextlib.ExitStack() as stack:
            if self.opt.record:
                self.recorder = stack.enter_context(recording.Writer(
                    self.opt.record, recording.Header(
                        recording.VERSION, self.i, self.name, self.sha256,
                        Path(self.opt.scenario.source).read_text(encoding="utf-8")
                        if self.opt.scenario.source else "")))
            sc = self.opt.scenario
            mesh = stack.enter_context(ZenohMesh(self.opt.zenoh, imp, limits.for_swarm(
                self.name, len(sc.agents), sc.vehicle.control_rate_hz)))
            self.mesh = mesh
            for j in self.nbrs:
                mesh.subscribe(keys.state(self.name, j))
                mesh.watch_alive(keys.alive(self.name, j))
            for j in self.core.others:  # rule 10: every vehicle is avoided, neighbour or not
                mesh.subscribe(keys.state(self.name, j))
                mesh.watch_alive(keys.alive(self.name, j))
            mesh.subscribe(keys.target_obs(self.name))
            mesh.watch_alive(keys.alive(self.name, "target"))
            mesh.subscribe(keys.command(self.name, self.i), impaired=False)
            mesh.subscribe(keys.command(self.name, "all"), impaired=False)
            try:
                self.link = self._open_link()
            except LinkError as exc:
                log.error("agent %d: %s", self.i, exc)
                return 1
            stack.callback(self._shutdown_vehicle)
            try:
                self.link.connect(timeout_s=20.0, wait_fix=self._wait_fix)
            except LinkError as exc:
                log.error("agent %d: %s", self.i, exc)
                return 1 if self.running else 0
            self.coast_base_s = self._coast_base()
            self._check_drive()
            self._check_braking()
            self._check_turning()
            self._check_turn_accel()
            self._check_speed()
            self._plan_ahead()
            self.pacer = Pacer(self.dt, self.link)
            try:
                for line in geofence.install(self.link, self.opt.scenario):
                    log.info("agent %d: %s", self.i, line)
            except (LinkError, ValueError) as exc:  # preflight shows it as a no-go
                log.error("agent %d: the autopilot's backstop geofence is not in place: %s",
                          self.i, exc)
            mesh.declare_alive(keys.alive(self.name, self.i))
            mesh.serve_clock(keys.time(self.name, self.i), self.clock)
            self._preflight = mesh.serve_deferred(keys.preflight(self.name, self.i))
            sync = threading.Thread(target=self._clock_sync, name="clock-sync", daemon=True)
            sync.start()
            stack.callback(sync.join, 2.0)
            stack.callback(self._sync_stop.set)
            # what is set up by now lives as long as the agent: kept out of the collector's
            # scans, a full collection looks at what the loop makes only (replayed steps: 13 ms
            # once in ~2900 periods without this, none with it; docs/onboard.md)
            gc.collect()
            gc.freeze()
            self._loop()
        return 0

    def _wait_fix(self, why: str) -> bool:
        """The autopilot is up without a position yet (a cold start): wait on unless asked
        to stop. Nothing is published meanwhile: the neighbours see no state of this agent."""
        if self.running:
            log.warning("agent %d: %s; waiting", self.i, why)
        return self.running

    def _intent(self, sp, age_s: float) -> tuple[float, float, float, float]:
        """What the vehicle does if this process stops now, for the neighbours to coast it
        (swarm.onboard.policy.coasted): the setpoint its autopilot holds (forward m/s, turn
        rad/s, turning for how long, s) and for how long after the state's stamp, s."""
        if self.coast_base_s < 0.0:
            return 0.0, 0.0, 0.0, -1.0
        coast = self.coast_base_s + max(0.0, age_s)
        v, w = (sp.v_m_s, sp.w_rad_s) if sp.stream else (0.0, 0.0)
        return v, w, min(self.turn_s, coast), coast

    def _coast_base(self) -> float:
        """How long the vehicle drives its last setpoint if this process stops (the autopilot's
        setpoint-loss timeout plus the link's watchdog), s: the neighbours coast it that long
        (swarm.onboard.policy.coasted). Read from the autopilot; its default if unreadable.
        Also sets ``turn_s``: how long of it the vehicle keeps turning (a PX4 rover steers to
        the bearing it was sent, w / RO_YAW_P ahead: 1 / RO_YAW_P s of the turn rate; others
        hold the turn rate)."""
        fl = self.link.flavour
        try:
            got = self.link.read_params([fl.setpoint_timeout_param], timeout_s=2.0)
        except (LinkError, ValueError) as exc:
            got = {}
            log.warning("agent %d: %s unreadable (%s)", self.i, fl.setpoint_timeout_param, exc)
        t = got.get(fl.setpoint_timeout_param, math.nan)
        if not (math.isfinite(t) and t > 0.0):
            log.warning("agent %d: %s not read: taking its default %g s", self.i,
                        fl.setpoint_timeout_param, fl.setpoint_timeout_s)
            t = fl.setpoint_timeout_s
        coast = float(t) + self.link.watchdog_s
        self.turn_s = coast
        if fl.rover_steers_by_velocity and self.opt.scenario.vehicle.type == "rover":
            yaw_p = getattr(self.link, "rover_yaw_p", fl.rover_yaw_p)
            self.turn_s = 1.0 / yaw_p if yaw_p > 0 else coast
        return coast

    def _autopilot_params(self, names: tuple[str, ...], what: str) -> dict[str, float] | None:
        """The autopilot's values of names (missing ones left out), or None (logged) when
        they cannot be read or none is reported: the limit checks below then keep the
        scenario's figures."""
        if not names:
            return None
        try:
            got = self.link.read_params(list(names), timeout_s=2.0)
        except (LinkError, ValueError) as exc:
            log.warning("agent %d: %s parameters unreadable (%s): planning with the "
                        "scenario's vehicle limits", self.i, what, exc)
            return None
        if not got:  # firmware without them (another release's names), or every reply lost
            log.warning("agent %d: %s parameters %s not reported by the autopilot: not "
                        "checked, planning with the scenario's vehicle limits", self.i, what,
                        ", ".join(names))
            return None
        return got

    def _check_braking(self) -> None:
        """The autopilot's own limit on slowing its setpoint (Flavour.speed_change_limits)
        against the scenario's vehicle.max_accel, which the safety filter plans every stop
        with: below it, the filter plans with the autopilot's (longer stops, slower
        formation) and says so; preflight shows it as a no-go."""
        fl = self.link.flavour
        want = self.opt.scenario.vehicle.max_accel_m_s2
        got = self._autopilot_params(fl.speed_change_params, "braking")
        if got is None:
            return
        decel = fl.speed_change_limits(got)[1]
        if decel < want:
            log.error("agent %d: the autopilot slows its setpoint at %g m/s^2 (%s), less than "
                      "vehicle.max_accel %g m/s^2: planning every stop at %g m/s^2; set the "
                      "autopilot's limit or the scenario's max_accel", self.i, decel,
                      param_text(got), want, decel)
            self.core.limit_braking(decel)

    def _check_turning(self) -> None:
        """The autopilot's turn-rate limit at the top speed (Flavour.turn_rate_limit) against
        vehicle.max_turn_rate: below it the controller turns and plans with the autopilot's
        and says so; preflight shows it as a no-go."""
        fl, veh = self.link.flavour, self.opt.scenario.vehicle
        got = self._autopilot_params(fl.turn_rate_params, "turn-rate")
        if got is None:
            return
        cap = fl.turn_rate_limit(got, veh.max_speed_m_s)
        if cap < veh.max_turn_rate_rad_s * (1.0 - 1e-6):
            log.error("agent %d: the autopilot turns at most %.1f deg/s at %g m/s (%s), less "
                      "than vehicle.max_turn_rate %g deg/s: turning at most that; set the "
                      "autopilot's limits or the scenario's max_turn_rate", self.i,
                      math.degrees(cap), veh.max_speed_m_s,
                      param_text(got),
                      math.degrees(veh.max_turn_rate_rad_s))
            self.core.limit_turn_rate(cap)

    def _check_turn_accel(self) -> None:
        """The autopilot's ramp on its turn-rate setpoint (Flavour.turn_accel_limit) against
        vehicle.max_turn_accel_deg: below it the heading law plans its approach with the
        autopilot's and says so; preflight shows it as a no-go (docs/controller.md rule 4:
        a slower ramp is more than the controller can make up for)."""
        fl, veh = self.link.flavour, self.opt.scenario.vehicle
        got = self._autopilot_params(fl.turn_accel_params, "turn-ramp")
        if got is None:
            return
        ramp = fl.turn_accel_limit(got)
        if ramp < veh.max_turn_accel_rad_s2 * (1.0 - 1e-6):
            log.error("agent %d: the autopilot changes its turn rate at most at %.0f deg/s^2 "
                      "(%s), less than vehicle.max_turn_accel_deg %g deg/s^2: planning turns "
                      "with that; set the autopilot's limit or the scenario's "
                      "max_turn_accel_deg", self.i, math.degrees(ramp), param_text(got),
                      math.degrees(veh.max_turn_accel_rad_s2))
            self.core.limit_turn_accel(ramp)

    def _check_speed(self) -> None:
        """The autopilot's own speed limit while turning at the controller's turn-rate limit
        (Flavour.speed_limit: a PX4 rover's RO_SPEED_LIM and its wheels' top speed) against
        vehicle.max_speed: below it the controller drives and plans with the autopilot's and
        says so; preflight shows it as a no-go."""
        fl, veh = self.link.flavour, self.opt.scenario.vehicle
        got = self._autopilot_params(fl.speed_limit_params, "speed-limit")
        if got is None:
            return
        top = fl.speed_limit(got, self.core.turn_rate_rad_s)
        if top < veh.max_speed_m_s * (1.0 - 1e-6):
            log.error("agent %d: the autopilot drives at most %.2f m/s turning at %.0f deg/s "
                      "(%s), less than vehicle.max_speed %g m/s: driving at most that; set the "
                      "autopilot's limits or the scenario's max_speed", self.i, top,
                      math.degrees(self.core.turn_rate_rad_s), param_text(got),
                      veh.max_speed_m_s)
            self.core.limit_speed(top)

    def _plan_ahead(self) -> None:
        """Plan each command for when the autopilot's loop acts on it: one loop period after
        it is sent at worst (Flavour.loop_delay_s; ArduPilot's SCHED_LOOP_RATE read, its
        default if unreadable). Measured in the deployed simulator (docs/controller.md): a
        20 ms delay planned for keeps most of the convergence a delay costs."""
        fl = self.link.flavour
        got = self._autopilot_params(fl.loop_rate_params, "loop-rate") or {}
        delay = min(fl.loop_delay_s(got), MAX_AHEAD_S)
        self.core.plan_ahead(delay)
        if delay > 0.0:
            log.info("agent %d: planning each command %.0f ms ahead (the autopilot's loop)",
                     self.i, delay * 1e3)

    def _check_drive(self) -> None:
        """Whether the autopilot will drive at all (Flavour.drive_faults: a PX4 rover's
        controllers fail their sanity checks on the firmware's defaults and keep the armed
        rover still); preflight shows it as a no-go."""
        fl = self.link.flavour
        got = self._autopilot_params(fl.drive_params, "drive")
        if got is None:
            return
        for fault in fl.drive_faults(got):
            log.error("agent %d: the autopilot will not drive: %s (%s); set it up as its "
                      "airframe needs", self.i, fault, param_text(got))

    def _shutdown_vehicle(self) -> None:
        if self.link is None:
            return
        try:
            snap = self.core.snapshot()
            if snap is not None and snap.phase in ("starting", "running", "taking_off"):
                self.link.hold()  # copters hover, rovers stop
        except (LinkError, ValueError) as exc:
            log.warning("agent %d: hold on shutdown failed: %s", self.i, exc)
        finally:
            self.link.close()

    # ------------------------------------------------------------------ background
    def _clock_sync(self) -> None:
        """Offsets to every graph neighbour's clock, re-estimated every few seconds; preflight
        queries answered from here (it may read autopilot parameters: never in a callback)."""
        next_sync = 0.0
        while not self._sync_stop.wait(0.2):
            self._answer_preflight()
            self._read_faults()
            if time.monotonic() < next_sync:
                continue
            missing = len(self.offsets) < len(self.nbrs)  # retry soon until every one answered
            next_sync = time.monotonic() + (0.5 if missing else CLOCK_SYNC_PERIOD_S)
            for j in self.nbrs:
                try:
                    r = self.mesh.clock_offset(keys.time(self.name, j), self.clock, agent=j)
                except Exception as exc:  # a failed query only leaves the old estimate
                    log.debug("agent %d: clock query to %d failed: %s", self.i, j, exc)
                    continue
                if r is not None:
                    self.offsets = {**self.offsets, str(j): (r[0], r[1])}

    def _read_faults(self) -> None:
        """swarm chaos: apply the fault file when it changed (mesh delay and loss, sources not
        heard, a clock jump); a missing or half-written file changes nothing."""
        if not self.opt.faults:
            return
        try:
            mtime = os.stat(self.opt.faults).st_mtime_ns
            if mtime == self._faults_mtime:
                return
            f = json.loads(Path(self.opt.faults).read_text(encoding="utf-8"))
            imp = Impairment(float(f["delay_ms"]), 0.0, float(f["loss"]),
                             self.opt.scenario.network.seed * 1000 + self.i)
            blocked = {keys.target_obs(self.name) if j == 0 else keys.state(self.name, j)
                       for j in f["blocked"]}
            clock = float(f["clock_offset_s"])
        except (OSError, ValueError, KeyError, TypeError):
            return
        self._faults_mtime = mtime
        self.mesh.impair(imp, blocked)
        if clock != self._fault_clock_s:
            log.warning("agent %d: fault injection: clock jumps by %+.3f s", self.i,
                        clock - self._fault_clock_s)
            self._fault_clock_s = clock
        log.warning("agent %d: fault injection: mesh delay %.0f ms, loss %.2f, not hearing %s",
                    self.i, imp.delay_ms, imp.loss, sorted(f["blocked"]) or "nobody")

    def _answer_preflight(self) -> None:
        from swarm.field import preflight

        for q in self._preflight.take():
            with q:  # dropping the query finalises it for the asker
                try:
                    body = preflight.agent_report(self.i, self.sha256, self.link,
                                                  self.core.snapshot(), self.offsets, self.nbrs,
                                                  self.opt.scenario)
                except Exception as exc:  # the report must answer, whatever fails inside it
                    body = {"agent": self.i, "sha256": self.sha256, "position": None,
                            "rows": [["agent report", f"failed: {exc}", "report", False]]}
                try:
                    self.mesh.reply(q, keys.preflight(self.name, self.i),
                                    json.dumps(body).encode())
                except Exception as exc:
                    log.warning("agent %d: preflight reply failed: %s", self.i, exc)

    # ------------------------------------------------------------------ loop
    def _loop(self) -> None:
        next_t = time.monotonic()
        next_tel = next_t
        last = None
        phase = before = ""
        while self.running:
            now_m = time.monotonic()
            if last is not None:
                self.periods.append(now_m - last)
                if now_m - last > 1.5 * self.dt:
                    self.missed += 1
                # the overload budget: periods while driving only (engaging blocks by design)
                if phase == before == "running":
                    self.driving_periods.append(now_m - last)
                else:
                    self.driving_periods.clear()
            last = now_m
            res = self._period(self.clock(), now_m)
            before, phase = phase, res.telemetry.phase
            if (phase == "running" and self._running_since is None
                    and self.clock() >= float(self.core.batch.go_at[0])):
                self._running_since = now_m  # the fault knobs count from the drive-off
            self._maybe_stall(now_m)
            if now_m >= next_tel:
                self._telemetry(self.clock(), res)
                next_tel += 1.0 / TELEMETRY_RATE_HZ
            next_t = self.pacer.wait(next_t + self.dt)
            if self._maybe_overload(time.monotonic()):
                next_t = time.monotonic()  # a starved loop does not catch up: the period slips

    def _maybe_overload(self, now_m: float) -> bool:
        """The overload knob: from overload[0] s after it drove off, for overload[1] s, each period
        ends a random 0 to OVERLOAD_EXTRA periods late, as on a starved companion computer."""
        if self.opt.overload is None or self._running_since is None:
            return False
        after, duration = self.opt.overload
        t = now_m - self._running_since - after
        if not 0.0 <= t < duration:
            return False
        if not self._overload_on:
            self._overload_on = True
            log.warning("agent %d: fault injection: control loop overloaded for %.1f s",
                        self.i, duration)
        time.sleep(self._rng.uniform(0.0, OVERLOAD_EXTRA * self.dt))
        return True

    def _maybe_stall(self, now_m: float) -> None:
        """The stall knob: stall[0] s after it drove off (RUNNING, at the start time), this
        loop blocks for stall[1] s while the process and the link's transmit thread go on (the
        watchdog then stops the stream)."""
        if self.opt.stall is None:
            return
        if self._running_since is None or now_m - self._running_since < self.opt.stall[0]:
            return
        after, duration = self.opt.stall
        self.opt.stall = None
        log.warning("agent %d: fault injection: control loop stalled for %.1f s", self.i,
                    duration)
        t_end = now_m + duration
        while time.monotonic() < t_end and self.running:  # the injected fault: no steps
            time.sleep(min(0.05, max(0.0, t_end - time.monotonic())))

    def _period(self, now: float, now_m: float) -> StepResult:
        st = self.link.state()
        samples = self.mesh.poll()
        alive = self.mesh.alive_events()
        d = inbox.decode(samples, alive, self.i, self.sources, self.counters, now, self.gate)
        offsets = {int(k): v[0] for k, v in self.offsets.items()}
        inp = Inputs(now, own_state(st, now, now_m, self.link.flavour), d.observations,
                     d.liveliness, d.action, self.request_failed, offsets, d.start_epoch_s)
        res = self.core.step(inp)
        sp = res.setpoint
        self.request_failed = self._carry_out(sp.request)
        if sp.stream:  # after a lapse past the autopilot's timeout the link waits for its mode
            self.link.send_setpoint(sp.v_m_s, sp.w_rad_s, sp.vz_m_s)
        self._publish_state(st, inp, sp, res, now)  # first: the neighbours' latency
        for e in res.events:
            log.info("agent %d: %s", self.i, e)
        self._ack(d.commands, now, res.telemetry.phase)
        if self.recorder is not None:
            self._record(inp, samples, alive, now, res)
        return res

    def _publish_state(self, st, inp: Inputs, sp, res: StepResult, now: float) -> None:
        """The own AgentState on the mesh, stamped with the vehicle state's time."""
        if st is not None and st.link_ok and math.isfinite(sp.x_m):
            # the position the core trusts (a rejected GNSS jump is not passed on), with the
            # receiver's accuracy for the neighbours' filters
            self.seq += 1
            acc = st.h_acc_m if math.isfinite(st.h_acc_m) else 0.0
            self.mesh.put(keys.state(self.name, self.i), msg.encode(msg.AgentState(
                msg.SCHEMA_VERSION, self.i, self.seq, inp.own.t_s, sp.x_m, sp.y_m, st.vx_m_s,
                st.vy_m_s, st.heading_rad, res.telemetry.phase, st.z_m, acc,
                *self._intent(sp, now - inp.own.t_s))))

    def _ack(self, commands, now: float, phase: str) -> None:
        """Answer every command addressed to us this period (accepted or refused, and why)."""
        for cmd, ok, why in commands:
            if cmd.action == "estop" and ok:
                log.warning("agent %d: EMERGENCY STOP from %s", self.i, cmd.sender)
            elif not ok:
                log.warning("agent %d: command %s from %s refused: %s", self.i, cmd.action,
                            cmd.sender, why)
            self.mesh.put(keys.ack(self.name, self.i), msg.encode(msg.Ack(
                msg.SCHEMA_VERSION, self.i, cmd.seq, now, cmd.action, cmd.sender, ok, why,
                phase)))

    def _carry_out(self, request: Request) -> str:
        """The core's vehicle request; '' on success, else why it failed (next step's input)."""
        try:
            if request == Request.ENGAGE:
                st = self.link.state()
                if st is None or not st.armed:
                    self.link.arm()
                self.link.start_guided()
            elif request == Request.HOLD:
                self.link.hold()
            elif request == Request.STOP:
                self.link.hold()
                self.link.disarm()  # the link itself refuses a vehicle in the air
            elif request == Request.TAKEOFF:
                self.link.takeoff(float(self.core.batch.layer[0]))
            elif request == Request.LAND:
                self.link.land()
            elif request == Request.RTL:
                self.link.return_to_launch()
        except LinkError as exc:
            log.error("agent %d: %s failed: %s", self.i, request.name.lower(), exc)
            return str(exc)
        return ""

    def _record(self, inp: Inputs, samples, alive, now: float, res: StepResult) -> None:
        o = inp.own
        own = None if o is None else recording.Own(o.t_s, o.x_m, o.y_m, o.heading_rad,
                                                   o.vx_m_s, o.vy_m_s, o.armed, o.guided,
                                                   o.link_ok, o.mode, o.mode_class, o.z_m,
                                                   o.vz_m_s, o.landed, o.fix_type, o.pos_std_m)
        sp = res.setpoint
        self.recorder.write(recording.Step(
            now, own, [recording.Sample(now, k, b) for k, b in samples],
            [(k, a) for k, a in alive], inp.request_failed,
            {str(k): v for k, v in inp.clock_offsets_s.items()}, sp.v_m_s, sp.w_rad_s,
            sp.stream, int(sp.request), sp.vz_m_s, self.core.batch.ahead_s,
            self.core.autopilot_limits))

    def _overload(self, per: list[float]) -> str:
        """The overload state for telemetry; its changes go to the log."""
        over, why = overloaded(per, self.dt)
        if over != self._overloaded:
            self._overloaded = over
            if over:
                log.warning("agent %d: overloaded: %s", self.i, why)
            else:
                log.info("agent %d: no longer overloaded", self.i)
        return why

    def _telemetry(self, now: float, res: StepResult) -> None:
        st = self.link.state() if self.link else None
        tel = res.telemetry
        per = list(self.periods)
        self.tel_seq += 1
        c = self.counters
        t = msg.Telemetry(
            msg.SCHEMA_VERSION, self.i, self.tel_seq, now, tel.phase, tel.status, tel.reason,
            [msg.EdgeTelemetry(e.name, e.d_m, e.margin_m, e.err_m) for e in tel.edges],
            [msg.TrackTelemetry(tr.source, tr.age_s, tr.pos_std_m, tr.x_m, tr.y_m, now)
             for tr in tel.tracks if tr.state != "never_seen"],
            tel.funnel_relaxed_s, statistics.fmean(per) if per else math.nan,
            float(np.std(per)) if len(per) > 1 else 0.0, self.missed,
            bool(st is not None and st.link_ok), dict(c.received), dict(c.lost), c.invalid,
            st.x_m if st else 0.0, st.y_m if st else 0.0, self.sha256,
            {k: v[0] for k, v in self.offsets.items()}, {k: v[1] for k, v in self.offsets.items()},
            tel.own_fix, tel.own_rejected, st.fix_type if st else -1,
            _or(st.h_acc_m if st else math.nan, 0.0), st.satellites if st else -1,
            st.mode if st else "", bool(st and st.armed),
            _or(st.battery_v if st else math.nan, 0.0),
            _or(st.battery_pct if st else math.nan, -1.0),
            st.heartbeat_age_s if st else -1.0,
            _or(st.link_loss_pct if st else math.nan, -1.0),
            list(getattr(self.link, "statustexts", ()))[-STATUSTEXT_LINES:], tel.e_theta_rad,
            *self.mesh.ingress(), overloaded=self._overload(list(self.driving_periods)))
        self.mesh.put(keys.telemetry(self.name, self.i), msg.encode(t))
