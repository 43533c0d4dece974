"""``VehicleLink`` for PX4 offboard through MAVSDK (``mavsdk`` 4.x, the native binding).

Pinned to mavsdk>=4.1,<5 deliberately: 4.x calls the C++ library in-process (no mavsdk_server,
no gRPC port on 0.0.0.0). MAVSDK cannot sign MAVLink 2 traffic (MAVSDK#1060): a vehicle that
requires signing needs the pymavlink backend. The asyncio API runs on a private event loop
thread so that this backend offers the same synchronous interface as ``MavlinkLink``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future

from swarm.config import DEFAULT_DATUM
from swarm.errors import LinkError, NoPositionYet
from swarm.vehicle import flavours as fl
from swarm.vehicle import frames
from swarm.vehicle.lapse import Lapse, Verdict
from swarm.vehicle.ports import STATUSTEXT_KEPT, VehicleState

log = logging.getLogger("swarm.vehicle")

# MAVSDK's Telemetry.FlightMode names where they differ from the flavour's (PX4 custom modes);
# a custom mode it does not know is UNKNOWN
MAVSDK_MODE_NAMES = {"RTL": "RETURN_TO_LAUNCH"}


def mavsdk_url(url: str, baud: int = 57600) -> str:
    """pymavlink-style URLs in MAVSDK's form: udpin:H:P, udpout:H:P, udp:H:P (pymavlink's
    listen), tcp:H:P (connect), tcpin:H:P, /dev/ttyX or /dev/ttyX,BAUD, serial:/dev/ttyX."""
    if "://" in url:
        return url
    aliases = {"udp": "udpin", "tcp": "tcpout"}
    scheme, sep, rest = url.partition(":")
    if sep and scheme in ("udpin", "udpout", "tcpin", "tcpout", "udp", "tcp"):
        return f"{aliases.get(scheme, scheme)}://{rest}"
    dev = rest if scheme == "serial" else url
    if dev.startswith("/dev/"):
        dev, _, b = dev.partition(",")
        return f"serial://{dev}:{int(b) if b.isdigit() else baud}"
    raise ValueError(f"cannot express {url!r} as a MAVSDK connection URL")


class MavsdkLink:
    """PX4 OFFBOARD with VelocityBodyYawspeed(v, 0, 0, yaw rate) through MAVSDK 4."""

    def __init__(self, url: str, sysid: int = 1, baud: int = 57600,
                 watchdog_s: float = math.inf,
                 datum: frames.Datum = DEFAULT_DATUM, tlog: str | None = None,
                 position_rate_hz: float = 20.0) -> None:
        self.url = mavsdk_url(url, baud)
        self.position_rate_hz = position_rate_hz  # asked of the autopilot (the agent's rate)
        self.datum = datum
        self.sysid = sysid
        self.flavour = fl.PX4  # this backend drives PX4 offboard only
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="mavsdk",
                                        daemon=True)
        self._thread.start()
        self._sdk = None
        self._system = None
        self._lock = threading.Lock()
        self._fresh = threading.Condition(self._lock)  # a new position (wait_state)
        self._positions = 0
        self.tlog = TlogWriter(tlog) if tlog else None
        self.statustexts: deque[str] = deque(maxlen=STATUSTEXT_KEPT)  # the newest ones
        self._xy: tuple[float, float] | None = None  # ENU about the site datum
        self._vxy = (0.0, 0.0)
        self._heading: float | None = None
        self._armed = False
        self._mode = "UNKNOWN"
        self._t = -math.inf
        self._pending: Future | None = None
        self._rover = False
        self._heading_rate = 0.0  # rad/s, CCW
        self._heading_t = -math.inf  # when the heading arrived, monotonic s
        self.rover_yaw_p = self.flavour.rover_yaw_p  # read from the rover (RO_YAW_P) at connect
        self._battery = math.nan
        self._battery_v = math.nan
        self._prearm: bool | None = None  # MAVSDK's Health.is_armable (None: none yet)
        self._fix = (-1, -1)  # GPS_RAW_INT fix type, satellites (-1: not reported)
        self._h_acc = math.nan  # m
        self.setpoint_errors = 0
        # the setpoint watchdog: MAVSDK repeats the last setpoint at 20 Hz by itself and cannot
        # pause that in offboard, so the link zeroes it after watchdog_s (the filter proved it
        # for one period only) and leaves offboard to HOLD after COM_OF_LOSS_T, as PX4 would
        # once a stream stops (``_watchdog``)
        self.watchdog_s = watchdog_s
        self.watchdog_trips = 0
        self._fresh_until = -math.inf
        self._active = False
        self._zeroed = False
        # offboard.start was acknowledged but no heartbeat has said OFFBOARD since (PX4's come
        # at 1 Hz): the mode seen until then is the one before it, not a fallback
        self._unconfirmed = False
        self._asked_t = -math.inf  # the newest REQUEST_MESSAGE(HEARTBEAT), monotonic
        self._direct = None  # MAVSDK's MavlinkDirect: the tlog, and asking for heartbeats
        # MAVSDK's repeats stop only when the whole process stands still: the watchdog's last
        # round (every 20 ms) dates that; then swarm.vehicle.lapse decides when to resume
        self._lapse = Lapse()
        self._tick_t = -math.inf
        self._mode_t = -math.inf  # when the newest flight mode (heartbeat, CURRENT_MODE) was read
        self._mode_msg_t = -math.inf  # the newest CURRENT_MODE (Flavour.mode_stream)
        self._mode_gap = math.inf  # s between the two newest CURRENT_MODE
        self._next_mode_req = -math.inf
        self.refused_setpoints = 0

    def _run(self, coro, timeout_s: float):
        """Run a coroutine on the MAVSDK loop; every failure is a LinkError (a refused arm,
        an offboard error, a timeout), never MAVSDK's own exception types."""
        fut = asyncio.run_coroutine_threadsafe(coro, self._loop)
        try:
            return fut.result(timeout=timeout_s)
        except TimeoutError:
            fut.cancel()
            raise LinkError(f"MAVSDK call timed out after {timeout_s:g} s") from None
        except LinkError:
            raise
        except Exception as exc:  # ActionError, OffboardError, ParamError, MavsdkError ...
            raise LinkError(f"MAVSDK: {type(exc).__name__}: {exc}") from None

    async def _autopilot(self, timeout_s: float):
        """The autopilot with our system id (first_autopilot would take any)."""
        deadline = self._loop.time() + timeout_s
        while self._loop.time() < deadline:
            for s in await self._sdk.get_systems():
                if await s.get_system_id() == self.sysid and await s.has_autopilot() \
                        and await s.is_connected():
                    return s
            await asyncio.sleep(0.05)  # bounded by the deadline: MAVSDK discovers in the bg
        return None

    async def _connect(self, timeout_s: float) -> None:
        from mavsdk.asyncio import Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        # the companion computer on the vehicle's own system id, component 191
        self._sdk = Mavsdk(Configuration.create_manual(self.sysid, 191, True))
        await self._sdk.add_any_connection(self.url)
        system = await self._autopilot(timeout_s)
        if system is None:
            raise LinkError(f"MAVSDK found no autopilot with system id {self.sysid} on "
                            f"{self.url} within {timeout_s:g} s")
        self._system = system
        from mavsdk.asyncio import Vehicle

        self._rover = (await system.vehicle_type()) == Vehicle.ROVER
        self.telemetry = TelemetryAsync(system)
        try:  # the position at the control rate: the agent's loop steps on each (wait_state)
            await asyncio.wait_for(self.telemetry.set_rate_position(self.position_rate_hz), 3.0)
        except Exception as exc:  # the autopilot's own rate then; the loop copes with either
            log.warning("vehicle %d: position rate %g Hz not set: %s", self.sysid,
                        self.position_rate_hz, exc)
        try:  # the turn rate (ATTITUDE) too: PX4's onboard set streams it at 100 Hz, each a
            # Python callback here for nothing (the loop reads one a period)
            await asyncio.wait_for(self.telemetry.set_rate_attitude_euler(
                self.position_rate_hz), 3.0)
        except Exception as exc:
            log.warning("vehicle %d: attitude rate %g Hz not set: %s", self.sysid,
                        self.position_rate_hz, exc)
        try:  # ... and ATTITUDE_QUATERNION (50 Hz there) off: MAVSDK calls the same watcher
            # for it (telemetry_impl.cpp process_attitude_quaternion); -1 stops a stream
            # (system_impl.cpp make_command_msg_rate)
            await asyncio.wait_for(self.telemetry.set_rate_attitude_quaternion(-1.0), 3.0)
        except Exception as exc:  # not streamed at all (the mock sends none): nothing to stop
            log.debug("vehicle %d: ATTITUDE_QUATERNION not stopped: %s", self.sysid, exc)
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self._loop.create_task(self._watch_position())
        self._loop.create_task(self._watch_velocity())
        self._loop.create_task(self._watch_heading())
        self._loop.create_task(self._watch_turn_rate())
        self._loop.create_task(self._watch_armed())
        self._loop.create_task(self._watch_mode())
        self._loop.create_task(self._watch_battery())
        self._loop.create_task(self._watch_health())
        self._loop.create_task(self._watch_gps_info())
        self._loop.create_task(self._watch_raw_gps())
        self._loop.create_task(self._watch_status_text())
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        self._direct = MavlinkDirectAsync(system)
        if self.tlog is not None:
            self._loop.create_task(self._record())
        self._loop.create_task(self._watch_current_mode())
        self._loop.create_task(self._watchdog())

    async def _watch_position(self) -> None:
        """The site frame from the global position (GLOBAL_POSITION_INT): MAVSDK's
        position_velocity_ned is about the autopilot's own EKF origin, not the site's."""
        async for p in self.telemetry.subscribe_position():
            if frames.no_position(p.latitude_deg, p.longitude_deg):
                continue
            x, y, _ = frames.geodetic_to_enu(p.latitude_deg, p.longitude_deg,
                                             p.absolute_altitude_m, self.datum)
            with self._lock:
                self._xy = (x, y)
                self._t = time.monotonic()
                self._positions += 1
                self._fresh.notify_all()

    async def _watch_velocity(self) -> None:
        async for v in self.telemetry.subscribe_velocity_ned():
            vx, vy, _ = frames.ned_to_enu(v.north_m_s, v.east_m_s, v.down_m_s)
            with self._lock:
                self._vxy = (vx, vy)

    async def _watch_heading(self) -> None:
        async for h in self.telemetry.subscribe_heading():
            with self._lock:
                self._heading = frames.yaw_to_heading(math.radians(h.heading_deg))
                self._heading_t = time.monotonic()  # MAVSDK's heading carries no stamp

    async def _watch_turn_rate(self) -> None:
        async for a in self.telemetry.subscribe_attitude_angular_velocity_body():
            with self._lock:
                rate = frames.yaw_rate_to_turn_rate(a.yaw_rad_s)  # FRD: level, NED's yaw rate
                self._heading_rate = rate if math.isfinite(rate) else 0.0

    async def _watch_armed(self) -> None:
        async for a in self.telemetry.subscribe_armed():
            with self._lock:
                self._armed = bool(a)

    async def _watchdog(self) -> None:
        """No setpoint for watchdog_s while in OFFBOARD: a zero setpoint replaces the last one
        (the next send_setpoint goes on as before); none for the autopilot's own setpoint
        timeout (COM_OF_LOSS_T) either, or the vehicle in its hold already: leave offboard
        (``offboard.stop``: MAVSDK stops repeating and sets HOLD, which also keeps PX4 from
        taking the next setpoint as the end of its setpoint-loss fallback). A vehicle in a
        mode somebody else chose (a pilot's, a failsafe's return or landing) keeps it:
        ``offboard.stop`` would switch it to HOLD, so MAVSDK is left repeating a zero
        setpoint, which PX4 ignores outside OFFBOARD."""
        while True:
            await asyncio.sleep(0.02)
            self._tick_t = time.monotonic()
            self._ask_mode_stream(self._tick_t)
            if self._unconfirmed:
                self._ask_heartbeat()  # OFFBOARD shown now, not in the next 1 Hz heartbeat
            if not self._active or time.monotonic() <= self._fresh_until:
                continue
            gap = time.monotonic() - self._fresh_until + self.watchdog_s
            with self._lock:
                mode = self._mode
            ours = mode == "OFFBOARD" or self._unconfirmed
            if not self._zeroed and (ours and gap < self.flavour.setpoint_timeout_s
                                     or mode not in ("OFFBOARD", "HOLD")):
                self._zeroed = True
                self.watchdog_trips += 1
                log.warning("vehicle %d: no fresh setpoint for %.2f s: zero setpoint", self.sysid,
                            gap)
                try:
                    await self._velocity(0.0, 0.0)
                except Exception as exc:  # logged; the next stage still leaves offboard
                    log.warning("vehicle %d: zero setpoint failed: %s", self.sysid, exc)
            elif not ours and mode != "HOLD":
                self._active = False
                log.warning("vehicle %d: in %s, not ours: MAVSDK goes on repeating a zero "
                            "setpoint (leaving offboard would switch the vehicle to HOLD)",
                            self.sysid, mode)
            elif gap >= self.flavour.setpoint_timeout_s or not ours:
                self._active = False
                if not self._zeroed:
                    self.watchdog_trips += 1  # a stall the autopilot's own timeout caught
                log.warning("vehicle %d: no fresh setpoint for %.2f s, the vehicle in %s: "
                            "leaving offboard (HOLD)", self.sysid, gap, mode)
                try:
                    await self.offboard.stop()
                except Exception as exc:  # the vehicle's own COM_OF_LOSS_T failsafe remains
                    log.warning("vehicle %d: offboard stop failed: %s", self.sysid, exc)

    async def _watch_battery(self) -> None:
        async for b in self.telemetry.subscribe_battery():  # percent, NaN if not reported
            with self._lock:
                self._battery = float(b.remaining_percent)
                self._battery_v = float(b.voltage_v)

    async def _watch_health(self) -> None:
        # MAVSDK telemetry_impl.cpp process_sys_status: is_armable is SYS_STATUS's
        # MAV_SYS_STATUS_PREARM_CHECK health bit
        async for h in self.telemetry.subscribe_health():
            with self._lock:
                self._prearm = bool(h.is_armable)

    async def _watch_gps_info(self) -> None:
        async for g in self.telemetry.subscribe_gps_info():  # GPS_RAW_INT fix type, satellites
            with self._lock:
                self._fix = (int(getattr(g.fix_type, "value", g.fix_type)), int(g.num_satellites))

    async def _watch_raw_gps(self) -> None:
        async for r in self.telemetry.subscribe_raw_gps():  # GPS_RAW_INT h_acc, m
            with self._lock:
                self._h_acc = float(r.horizontal_uncertainty_m) or math.nan

    def _ask_heartbeat(self) -> None:
        """REQUEST_MESSAGE(HEARTBEAT) through MavlinkDirect, at most every HEARTBEAT_ASK_S and
        not waited for (MAVSDK drops the ACK of a command it did not send): PX4 sends its
        heartbeat at 1 Hz only, and MAVSDK's flight mode is the newest heartbeat's."""
        now = time.monotonic()
        if self._direct is None or now - self._asked_t < fl.HEARTBEAT_ASK_S:
            return
        self._asked_t = now
        self._command_long(fl.MAV_CMD_REQUEST_MESSAGE, 0.0)

    def _ask_mode_stream(self, now: float) -> None:
        """SET_MESSAGE_INTERVAL for CURRENT_MODE at the control period, while it is not at that
        rate (flavours.mode_stream_slow: at the start, after an autopilot reboot), at most every
        MODE_STREAM_RETRY_S: a pilot's or a failsafe's mode is then read as it changes, not in
        the next 1 Hz heartbeat."""
        if self._direct is None or not self.flavour.mode_stream or now < self._next_mode_req:
            return
        with self._lock:
            if not fl.mode_stream_slow(now, self._mode_msg_t, self._mode_gap):
                return
        self._next_mode_req = now + fl.MODE_STREAM_RETRY_S
        self._command_long(fl.MAV_CMD_SET_MESSAGE_INTERVAL, float(fl.MSG_CURRENT_MODE),
                           1e6 / self.position_rate_hz)

    def _command_long(self, command: int, *params: float) -> None:
        """A COMMAND_LONG to the autopilot through MavlinkDirect, not waited for."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        p = list(params) + [0.0] * (7 - len(params))
        fields = {"target_system": self.sysid, "target_component": fl.MAV_COMP_ID_AUTOPILOT1,
                  "command": command, "confirmation": 0,
                  **{f"param{k + 1}": p[k] for k in range(7)}}
        msg = MavlinkMessage("COMMAND_LONG", 0, 0, self.sysid, fl.MAV_COMP_ID_AUTOPILOT1,
                             json.dumps(fields))
        fut = asyncio.run_coroutine_threadsafe(self._direct.send_message(msg), self._loop)
        fut.add_done_callback(self._sent)

    def _sent(self, fut: Future) -> None:
        if not fut.cancelled() and fut.exception() is not None:
            log.debug("vehicle %d: command failed: %s", self.sysid, fut.exception())

    async def _watch_current_mode(self) -> None:
        """PX4's CURRENT_MODE: the mode as it changes (Flavour.mode_stream), named as MAVSDK
        names the heartbeat's."""
        async for m in self._direct.subscribe_message("CURRENT_MODE"):
            if m.system_id != self.sysid or m.component_id != fl.MAV_COMP_ID_AUTOPILOT1:
                continue
            try:
                custom = int(json.loads(m.fields_json)["custom_mode"])
            except (ValueError, KeyError, TypeError):
                continue
            name = self.flavour.mode_name(custom)
            name = "UNKNOWN" if name.startswith("UNKNOWN") else MAVSDK_MODE_NAMES.get(name, name)
            with self._lock:
                self._mode = name
                self._unconfirmed = self._unconfirmed and self._mode != "OFFBOARD"
                now = time.monotonic()
                self._mode_gap = now - self._mode_msg_t
                self._mode_t = self._mode_msg_t = now

    async def _record(self) -> None:
        async for m in self._direct.subscribe_message(""):  # every message received
            self.tlog.write(m.system_id, m.component_id, m.fields_json)

    async def _watch_status_text(self) -> None:
        async for st in self.telemetry.subscribe_status_text():  # the autopilot's STATUSTEXT
            text = str(st.text)
            with self._lock:
                self.statustexts.append(text)
            log.info("vehicle %d: %s", self.sysid, text)

    async def _watch_mode(self) -> None:
        async for m in self.telemetry.subscribe_flight_mode():
            with self._lock:
                self._mode = str(getattr(m, "name", m)).split(".")[-1]
                self._unconfirmed = self._unconfirmed and self._mode != "OFFBOARD"
                self._mode_t = time.monotonic()  # MAVSDK yields it on every heartbeat

    def connect(self, timeout_s: float = 10.0,
                wait_fix: Callable[[str], bool] | None = None) -> None:
        """The autopilot and its first position and heading; one that is up without a
        position (a cold start) is waited for while ``wait_fix(why)`` returns True."""
        self._run(self._connect(timeout_s), timeout_s + 2.0)
        while True:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                if self.state() is not None:
                    self._read_yaw_gain()
                    return
                time.sleep(0.05)  # polling our own telemetry cache, bounded by the deadline
            with self._lock:
                fix, sats = self._fix
            if fix < 0:  # no GNSS report either: not a cold start
                raise LinkError(f"MAVSDK: {self.url} is up but sends no position or GNSS "
                                f"report within {timeout_s:g} s")
            why = (f"MAVSDK: {self.url} is up but has no position and heading within "
                   f"{timeout_s:g} s (GNSS fix type {fix}, {max(sats, 0)} satellites): its "
                   "first fix after a cold start can take a minute")
            if wait_fix is None or not wait_fix(why):
                raise NoPositionYet(why)

    def _read_yaw_gain(self) -> None:
        """A rover steers to the velocity's bearing at its RO_YAW_P (frames.rover_velocity_ned
        needs it to turn at the rate asked for): the rover's own, where it can be read."""
        if not self._rover:
            return
        try:
            gain = self.read_params(["RO_YAW_P"], timeout_s=2.0).get("RO_YAW_P")
        except LinkError:
            gain = None
        if gain is not None and gain > 0:
            self.rover_yaw_p = gain

    def state(self) -> VehicleState | None:
        with self._lock:
            if self._xy is None or self._heading is None:
                return None
            (x, y), (vx, vy) = self._xy, self._vxy
            age = time.monotonic() - self._t
            return VehicleState(self._t, x, y, self._heading, vx, vy, self._armed, self._mode,
                                age < 3.0, age, self._mode == "OFFBOARD",
                                battery_pct=self._battery, fix_type=self._fix[0],
                                h_acc_m=self._h_acc, satellites=self._fix[1],
                                battery_v=self._battery_v, prearm_ok=self._prearm)

    def wait_state(self, seen: int, timeout_s: float) -> int:
        """Block until the position count exceeds ``seen`` or timeout_s passes; the count."""
        with self._fresh:
            self._fresh.wait_for(lambda: self._positions > seen, timeout=max(0.0, timeout_s))
            return self._positions

    def arm(self, timeout_s: float = 3.0) -> None:
        self._run(self.action.arm(), timeout_s)

    def disarm(self, timeout_s: float = 3.0) -> None:
        self._run(self.action.disarm(), timeout_s)

    def _velocity(self, v: float, w: float):
        """The offboard call for (v, w): a PX4 rover steers along a NED velocity (it ignores yaw
        and yaw rate, frames.rover_velocity_ned), anything else flies VelocityBodyYawspeed."""
        from mavsdk.asyncio.plugins.offboard import VelocityBodyYawspeed, VelocityNedYaw

        if self._rover and self._heading is not None:
            vn, ve = frames.rover_velocity_ned(v, w, self._heading, self.rover_yaw_p,
                                               self._heading_rate,
                                               time.monotonic() - self._heading_t)
            yaw = math.degrees(frames.heading_to_yaw(self._heading))
            return self.offboard.set_velocity_ned(VelocityNedYaw(vn, ve, 0.0, yaw))
        # yawspeed is NED (clockwise positive), degrees: the ENU turn rate with its sign flipped
        return self.offboard.set_velocity_body(
            VelocityBodyYawspeed(v, 0.0, 0.0, math.degrees(frames.turn_rate_to_yaw_rate(w))))

    def start_guided(self, timeout_s: float = 5.0) -> None:
        self._fresh_until = time.monotonic() + 2 * timeout_s
        self._run(self._velocity(0.0, 0.0), timeout_s)
        self._run(self.offboard.start(), timeout_s)
        with self._lock:
            self._unconfirmed = self._mode != "OFFBOARD"
        self._lapse.clear()
        self._active = True

    def send_setpoint(self, v_m_s: float, w_rad_s: float, vz_m_s: float = 0.0) -> None:
        """Hand (v, w) to MAVSDK without waiting (it repeats the last setpoint at 20 Hz): the
        control loop never blocks here; a setpoint still queued is replaced by the newer one."""
        if not (math.isfinite(v_m_s) and math.isfinite(w_rad_s)):
            raise ValueError(f"setpoint must be finite, got ({v_m_s}, {w_rad_s})")
        if self._resume_refused(time.monotonic()):
            self.refused_setpoints += 1
            return
        self._fresh_until = time.monotonic() + self.watchdog_s
        self._zeroed = False
        if self._pending is not None and not self._pending.done():
            self._pending.cancel()
        self._pending = asyncio.run_coroutine_threadsafe(self._velocity(v_m_s, w_rad_s),
                                                         self._loop)
        self._pending.add_done_callback(self._setpoint_done)

    def _resume_refused(self, now: float) -> bool:
        """Whether a setpoint at monotonic ``now`` must not be sent: the process stood still
        past COM_OF_LOSS_T and no heartbeat read since shows OFFBOARD (``swarm.vehicle.lapse``:
        it would end PX4's setpoint-loss hold)."""
        with self._lock:
            mode, mode_t = self._mode, self._mode_t
        v = self._lapse.check(now, now - self._tick_t if self._active else 0.0,
                              self.flavour.setpoint_timeout_s, mode_t, mode == "OFFBOARD")
        if v in (Verdict.LAPSED, Verdict.WAIT):
            self._ask_heartbeat()  # the mode now, not at the next 1 Hz heartbeat
        if v is Verdict.LAPSED:
            log.warning("vehicle %d: the link stood still for %.2f s, past the autopilot's "
                        "setpoint timeout: setpoints resume only when a heartbeat read from now "
                        "on shows OFFBOARD", self.sysid, now - self._tick_t)
        elif v is Verdict.RESUMED:
            log.info("vehicle %d: still in OFFBOARD after the lapse: setpoints resume",
                     self.sysid)
        return v in (Verdict.LAPSED, Verdict.WAIT)

    def _setpoint_done(self, fut: Future) -> None:
        if not fut.cancelled() and fut.exception() is not None:
            self.setpoint_errors += 1
            log.warning("MAVSDK setpoint failed: %s", fut.exception())

    def stop_stream(self) -> None:
        """MAVSDK resends the last setpoint at 20 Hz by itself and cannot pause that short of
        leaving offboard (``hold``): the nearest safe thing is a zero setpoint."""
        if self._system is not None:
            self._run(self._velocity(0.0, 0.0), 2.0)

    def hold(self, timeout_s: float = 3.0) -> None:
        self._active = False
        self._run(self._velocity(0.0, 0.0), timeout_s)
        self._run(self.offboard.stop(), timeout_s)  # MAVSDK sends DO_SET_MODE HOLD

    def takeoff(self, altitude_m: float, timeout_s: float = 5.0) -> None:
        raise LinkError("the mavsdk backend drives PX4 rovers only: fly copters with pymavlink")

    def land(self, timeout_s: float = 3.0) -> None:
        raise LinkError("the mavsdk backend drives PX4 rovers only: fly copters with pymavlink")

    def return_to_launch(self, timeout_s: float = 3.0) -> None:
        self._run(self.action.return_to_launch(), timeout_s)

    def read_params(self, names: list[str], timeout_s: float = 3.0) -> dict[str, float]:
        """Parameters through MAVSDK's param plugin (float first, then int)."""
        from mavsdk.asyncio.plugins.param import ParamAsync

        async def read() -> dict[str, float]:
            p = ParamAsync(self._system)
            out: dict[str, float] = {}
            for n in names:
                for getter in (p.get_param_float, p.get_param_int):
                    try:
                        out[n] = float(await getter(n))
                        break
                    except Exception:  # wrong type or missing: try the other, else leave out
                        continue
            return out

        return self._run(read(), timeout_s * max(1, len(names)))

    def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> None:
        """A parameter through the param plugin: an integer parameter as int, else float."""
        from mavsdk.asyncio.plugins.param import ParamAsync

        integer = self.flavour is not None and name in self.flavour.param_types

        async def write() -> None:
            p = ParamAsync(self._system)
            if integer:
                await p.set_param_int(name, int(value))
            else:
                await p.set_param_float(name, float(value))

        self._run(write(), timeout_s)

    def ekf_origin(self, timeout_s: float = 2.0) -> tuple[float, float, float] | None:
        """GPS_GLOBAL_ORIGIN through the telemetry plugin; None without one."""
        try:
            o = self._run(self.telemetry.get_gps_global_origin(), timeout_s)
        except LinkError:
            return None
        return (float(o.latitude_deg), float(o.longitude_deg), float(o.altitude_m))

    def upload_fence(self, vertices_deg, timeout_s: float = 10.0) -> None:
        """One inclusion polygon through the geofence plugin (MAVSDK's mission protocol)."""
        from mavsdk.asyncio.plugins.geofence import (
            FenceType,
            GeofenceAsync,
            GeofenceData,
            Point,
            Polygon,
        )

        poly = Polygon([Point(la, lo) for la, lo in vertices_deg], FenceType.INCLUSION)
        self._run(GeofenceAsync(self._system).upload_geofence(GeofenceData([poly], [])),
                  timeout_s)

    def download_fence(self, timeout_s: float = 10.0) -> list[tuple[float, float]]:
        from mavsdk.asyncio.plugins.geofence import GeofenceAsync

        data = self._run(GeofenceAsync(self._system).download_geofence(), timeout_s)
        polys = list(getattr(data, "polygons", []) or [])
        if len(polys) > 1 or getattr(data, "circles", None):
            raise ValueError("not one inclusion polygon")
        return [(p.latitude_deg, p.longitude_deg) for p in polys[0].points] if polys else []

    def close(self) -> None:
        async def shutdown() -> None:
            for t in asyncio.all_tasks(self._loop):
                if t is not asyncio.current_task():
                    t.cancel()
            if self._sdk is not None:
                self._sdk.destroy()

        try:
            self._run(shutdown(), 5.0)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5.0)
            if self.tlog is not None:  # flushed and closed on every exit path
                self.tlog.close()


class TlogWriter:
    """A .tlog (pymavlink's format: an 8-byte big-endian microsecond stamp before each
    message) from MAVSDK's MavlinkDirect messages. MAVSDK hands over decoded fields, not bytes,
    so each received message is re-encoded as MAVLink 2 with its sender's ids (its sequence
    numbers and any signature are not the original ones), and what MAVSDK sends itself is not
    in it; ``unencodable`` counts the messages pymavlink's dialect could not rebuild."""

    def __init__(self, path: str) -> None:
        from pymavlink.dialects.v20 import all as dialect  # mavlink_env's

        self._d = dialect
        self._mav: dict[tuple[int, int], object] = {}
        self._lock = threading.Lock()
        self.fh = open(path, "ab")  # noqa: SIM115 - closed in close()
        self.written = 0
        self.unencodable = 0

    def write(self, sysid: int, compid: int, fields_json: str) -> None:
        import json
        import struct

        try:
            f = json.loads(fields_json)
            cls = self._d.mavlink_map[int(f["message_id"])]
            args = [f.get(name, 0) for name in cls.fieldnames]
            mav = self._mav.get((sysid, compid))
            if mav is None:
                mav = self._mav[(sysid, compid)] = self._d.MAVLink(None, sysid, compid)
            buf = cls(*args).pack(mav)
        except Exception:  # a message the dialect lacks, or a field it cannot pack
            self.unencodable += 1
            return
        with self._lock:
            if not self.fh.closed:
                self.fh.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)
                self.written += 1

    def close(self) -> None:
        with self._lock:
            if not self.fh.closed:
                self.fh.close()
