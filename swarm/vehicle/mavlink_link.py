"""``VehicleLink`` over pymavlink: ArduPilot GUIDED and PX4 OFFBOARD by raw MAVLink.

A ``MavlinkHub`` owns one pymavlink connection (UDP URL or serial device) and one reader thread,
and hands each message to the link of its source system, so several vehicles can share a port
without cross-talk. A ``MavlinkLink`` is one vehicle: its state in planar ENU, commands that wait
for their COMMAND_ACK under a timeout (retries with an incremented confirmation), its companion
heartbeat (component 191, the vehicle's system id), a steady setpoint stream, lost-link
detection (no autopilot heartbeat for 3 s) and automatic recovery when heartbeats return.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from swarm.config import DEFAULT_DATUM
from swarm.errors import LinkError, NoPositionYet
from swarm.vehicle import fence_items, frames, signing
from swarm.vehicle import flavours as fl
from swarm.vehicle.boot_clock import BootClock
from swarm.vehicle.lapse import Lapse, Verdict
from swarm.vehicle.mavlink_env import mavutil
from swarm.vehicle.ports import STATUSTEXT_KEPT, VehicleState
from swarm.vehicle.statustext import Reassembler

log = logging.getLogger("swarm.vehicle")

HEARTBEAT_TIMEOUT_S = 3.0  # MAVSDK's value: no autopilot heartbeat this long = link lost
STREAM_RETRY_S = 1.0  # no telemetry this long while heartbeats arrive: request the streams
COMMAND_TIMEOUT_S = 0.5
COMMAND_RETRIES = 3
ZERO_SETPOINTS = 2  # sent when the setpoint watchdog trips (one may be lost on the link)
REPEAT_AFTER = 1.5  # stream periods without a setpoint sent before the stream repeats one
# PX4 takes OFFBOARD once a setpoint arrived within COM_OF_LOSS_T (commander's
# HealthAndArmingChecks/checks/offboardCheck.cpp: offboard_control_mode recent); 0.3 s is six
# setpoints at 20 Hz, room for lost ones. It was 1 s: a vehicle re-engaged 13 m from a target
# driving away stood that long and the edge broke 15 m (chaos run, 1_0 at 15.0005 m)
PRESTREAM_S = 0.3
# the prestream counts setpoints sent, not time slept: a process stalled for the whole 0.3 s
# (a throttled machine, measured) woke with none sent, its mode request went out first and
# PX4 refused OFFBOARD ("no setpoint stream"); the agent never engaged
PRESTREAM_SETPOINTS = 3
MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
                    4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}


class _ClientSet(set):
    """pymavlink's udpin client addresses, iterated over a copy: its ``mavudp.write`` loops
    over the set in Python while our reader thread's ``recv`` adds a new sender's address (a
    second vehicle on the port, an autopilot rebooted onto a new source port), and the
    "Set changed size during iteration" killed a link's transmit thread (found in CI: no
    heartbeat sent, the link never came up). The copy is taken in C, under the GIL."""

    def __iter__(self):
        return iter(tuple(set.__iter__(self)))


class MavlinkHub:
    """One pymavlink connection shared by the links of several vehicles.

    ``tlog``: a telemetry log of the link (pymavlink's format: an 8-byte big-endian microsecond
    stamp before each message, what mavlogdump.py, MAVExplorer and QGroundControl read), with
    both directions in it. ``gcs``: a pymavlink URL (e.g. udpout:192.168.1.10:14550) to which
    everything the autopilot sends is forwarded and from which everything a ground station
    sends goes on to the autopilot, so QGroundControl or MAVProxy can watch the vehicle while
    the agent drives it (a signing autopilot rejects an unsigned ground station's messages).
    """

    def __init__(self, url: str, baud: int = 57600, source_system: int = 255,
                 signing_key: bytes | None = None, tlog: str | None = None,
                 gcs: str | None = None) -> None:
        self.url = url
        try:
            self.conn = mavutil.mavlink_connection(
                url, baud=baud, source_system=source_system,
                source_component=fl.MAV_COMP_ID_ONBOARD_COMPUTER, autoreconnect=True)
        except OSError as exc:  # a port in use, a serial device missing: say which
            raise LinkError(f"cannot open the autopilot link {url}: {exc.strerror or exc}") \
                from None
        except ValueError as exc:  # pymavlink took it for HOST:PORT (e.g. a typo'd scheme)
            raise LinkError(f"cannot open the autopilot link {url!r}: not a MAVLink address "
                            f"({exc}); expected udpin:HOST:PORT, udpout:HOST:PORT, "
                            f"tcp:HOST:PORT or a serial device") from None
        if isinstance(getattr(self.conn, "clients", None), set):
            self.conn.clients = _ClientSet(self.conn.clients)
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
            signing.share_between_threads(self.conn.mav)  # our reader and senders share it
        self._links: dict[int, MavlinkLink] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._tlog_lock = threading.Lock()
        # written here, both directions (pymavlink's own logfile misses what a UDP link
        # receives); a restarted agent appends
        self.tlog = open(tlog, "ab") if tlog else None  # noqa: SIM115 - closed in close()
        if self.tlog is not None:
            self.conn.mav.set_send_callback(self._log)
        self.gcs = (mavutil.mavlink_connection(gcs, source_system=source_system,
                                               source_component=fl.MAV_COMP_ID_ONBOARD_COMPUTER)
                    if gcs else None)
        self.forwarded = [0, 0]  # messages to the ground station, from it
        self._thread = threading.Thread(target=self._read, name=f"mavlink-rx {url}", daemon=True)
        self._thread.start()
        self._gcs_thread = None
        if self.gcs is not None:
            self._gcs_thread = threading.Thread(target=self._from_gcs, name="mavlink-gcs",
                                                daemon=True)
            self._gcs_thread.start()

    def _log(self, m) -> None:
        """One message into the .tlog: an 8-byte big-endian microsecond stamp, its bytes."""
        with self._tlog_lock:
            if self.tlog is not None and not self.tlog.closed:
                self.tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + m.get_msgbuf())

    def _from_gcs(self) -> None:
        """The ground station's messages, as they are, on to the autopilot."""
        while not self._stop.is_set():
            try:
                m = self.gcs.recv_match(blocking=True, timeout=0.2)
            except (OSError, ConnectionError):
                continue
            if m is None or m.get_type() == "BAD_DATA":
                continue
            with self._lock:
                try:
                    self.conn.write(m.get_msgbuf())
                    self.forwarded[1] += 1
                except OSError as exc:
                    log.debug("forward to %s failed: %s", self.url, exc)

    def register(self, link: MavlinkLink) -> None:
        self._links[link.sysid] = link

    def unregister(self, link: MavlinkLink) -> None:
        self._links.pop(link.sysid, None)

    def send(self, sysid: int, fn) -> None:
        """Send with this vehicle's source system id (serialised: the connection is shared)."""
        with self._lock:
            self.conn.mav.srcSystem = sysid
            self.conn.mav.srcComponent = fl.MAV_COMP_ID_ONBOARD_COMPUTER
            try:
                fn(self.conn.mav)
            except OSError as exc:
                log.debug("send to %s failed: %s", self.url, exc)

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ConnectionError) as exc:
                log.debug("receive error on %s: %s", self.url, exc)
                time.sleep(0.05)
                continue
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if self.tlog is not None:
                self._log(msg)
            if self.gcs is not None:
                try:
                    self.gcs.write(msg.get_msgbuf())
                    self.forwarded[0] += 1
                except OSError:  # no ground station there (udpout before anyone listens)
                    pass
            link = self._links.get(msg.get_srcSystem())
            if link is not None:
                try:
                    link._handle(msg)
                except Exception:  # a handler error must not stop the reader
                    log.exception("error handling %s from %d", msg.get_type(),
                                  msg.get_srcSystem())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._gcs_thread is not None:
            self._gcs_thread.join(timeout=2.0)
            with contextlib.suppress(OSError):
                self.gcs.close()
        with self._tlog_lock:  # flushed and closed on every exit path
            if self.tlog is not None and not self.tlog.closed:
                self.tlog.close()
        try:
            self.conn.close()
        except OSError:
            pass


@dataclass
class _Waiter:
    command: int
    event: threading.Event
    result: int | None = None


def wanted_streams(flavour: fl.Flavour | None, rate_hz: float, forwarding: bool = False
                   ) -> tuple[list[tuple[int, int]], list[tuple[int, float]]]:
    """What the link asks of an autopilot, in its order (``MavlinkLink.request_streams``):
    ArduPilot's REQUEST_DATA_STREAM groups (stream id, Hz), then SET_MESSAGE_INTERVAL
    (message id, interval us; -1 off) for GLOBAL_POSITION_INT and ATTITUDE at the control rate,
    SYS_STATUS and EXTENDED_SYS_STATE at 1 Hz, GPS_RAW_INT at 5 Hz, LOCAL_POSITION_NED off,
    PX4's CURRENT_MODE at the control rate and, unless ``forwarding`` to a ground station,
    PX4's other fast onboard streams off (``Flavour.unread_streams``)."""
    groups = []
    if flavour is not None and not flavour.streams_by_default:
        rate = int(round(rate_hz))
        groups = [(6, rate), (10, rate), (2, 1)]  # POSITION, EXTRA1, EXTENDED_STATUS
    period_us = 1e6 / rate_hz
    intervals = [(fl.MSG_GLOBAL_POSITION_INT, period_us), (fl.MSG_ATTITUDE, period_us),
                 (fl.MSG_SYS_STATUS, 1e6), (fl.MSG_EXTENDED_SYS_STATE, 1e6),
                 (fl.MSG_GPS_RAW_INT, 2e5), (fl.MSG_LOCAL_POSITION_NED, fl.MESSAGE_INTERVAL_OFF)]
    if flavour is not None and flavour.mode_stream:
        # a mode change (a pilot's switch, a failsafe) heard within a control period
        intervals.append((fl.MSG_CURRENT_MODE, period_us))
    if flavour is not None and not forwarding:
        intervals += [(m, fl.MESSAGE_INTERVAL_OFF) for m in flavour.unread_streams]
    return groups, intervals


class MavlinkLink:
    """One vehicle's autopilot over pymavlink (the pymavlink backend of ``VehicleLink``)."""

    def __init__(self, url: str | None = None, sysid: int = 1, *, hub: MavlinkHub | None = None,
                 baud: int = 57600, signing_key: bytes | None = None,
                 setpoint_rate_hz: float = 20.0, watchdog_s: float = 0.1,
                 expect_kind: str | None = None,
                 datum: frames.Datum = DEFAULT_DATUM, tlog: str | None = None,
                 gcs: str | None = None) -> None:
        if hub is None and url is None:
            raise ValueError("give a connection url or a shared hub")
        self.sysid = sysid
        self._own_hub = hub is None
        self.hub = hub or MavlinkHub(url, baud, sysid, signing_key,  # type: ignore[arg-type]
                                     tlog=tlog, gcs=gcs)
        self.setpoint_rate_hz = setpoint_rate_hz
        self.flavour: fl.Flavour | None = None
        # what the fleet file and scenario say this vehicle is: "px4-copter", or "px4" / a
        # class alone ("copter") when only that is known; connect() refuses a contradiction
        self.expect_kind = expect_kind
        self.datum = datum  # the site: state() is ENU metres about it
        self._seen: tuple[int, int] | None = None  # HEARTBEAT (autopilot, type)
        self._z = (0.0, 0.0)  # height, climb rate (m, m/s, up)
        self._landed_state: int | None = None
        self._home_amsl: float | None = None
        self._battery = math.nan  # percent
        self._gps = (-1, math.nan, -1)  # fix type, h_acc (m), satellites (GPS_RAW_INT)
        self._battery_v = math.nan
        self._prearm: bool | None = None  # SYS_STATUS's pre-arm check (None: not reported)
        self._cv = threading.Condition()
        self._hb_t = -math.inf
        self._custom_mode: int | None = None
        self._mode_t = -math.inf  # when the mode was last read (HEARTBEAT or CURRENT_MODE)
        self._mode_msg_t = -math.inf  # the newest CURRENT_MODE (Flavour.mode_stream)
        self._mode_gap = math.inf  # s between the two newest CURRENT_MODE
        self._next_mode_req = -math.inf
        self._armed = False
        self._pos: tuple[float, float, float, float] | None = None  # x, y, vx, vy (ENU)
        self._heading: float | None = None
        self._heading_rate = 0.0  # rad/s, CCW (ATTITUDE.yawspeed)
        self._heading_t = -math.inf  # when the heading was measured, our monotonic s
        self._mav_type = 0
        self._boot = BootClock()  # the autopilot's time_boot_ms on our monotonic clock
        self._att_boot = BootClock()  # ... of ATTITUDE (its own: stamps of two streams interleave)
        self.rover_yaw_p = fl.PX4.rover_yaw_p  # read from the rover (RO_YAW_P) at connect
        self._tel_t = -math.inf
        self._positions = 0  # GLOBAL_POSITION_INT messages taken (wait_state)
        self._waiters: list[_Waiter] = []
        self._setpoint = (0.0, 0.0, 0.0)
        self._streaming = False
        # the setpoint watchdog: when nobody called send_setpoint for this long, a few zero
        # setpoints (the vehicle stops at once), then the stream stops, so that a stalled
        # control loop trips the autopilot's own failsafe
        self.watchdog_s = watchdog_s
        self._zeros_left = ZERO_SETPOINTS
        self.implausible = 0  # received messages with impossible values, ignored
        self.no_position = 0  # positions of an autopilot that has none yet (lat = lon = 0)
        self._fresh_until = -math.inf
        self.watchdog_trips = 0
        # the stream lapsed past the autopilot's setpoint timeout (swarm.vehicle.lapse)
        self._lapse = Lapse()
        self._asked_t = -math.inf  # the newest REQUEST_MESSAGE(HEARTBEAT), monotonic
        self._stream_t = -math.inf  # the newest setpoint sent (or the stream's start), monotonic
        self.sent_setpoints = 0  # every setpoint that went out on the link
        self._repeated = False  # the newest was the stream's repeat, not a step's
        self._ended_by_watchdog = False
        self.refused_setpoints = 0  # not sent: the stream lapsed and the mode was not read again
        self.tx_errors = 0  # transmit rounds that failed (logged; the thread goes on)
        self._next_stream_req = -math.inf
        self._streams_for = -1  # the autopilot boot (BootClock.reboots) our streams were asked of
        self._stop = threading.Event()
        self._was_ok = False
        self.lost_count = 0
        self.recovered_count = 0
        self.statustexts: deque[str] = deque(maxlen=STATUSTEXT_KEPT)  # the newest ones
        self._texts = Reassembler()  # a long STATUSTEXT comes in chunks
        self.params: dict[str, float] = {}
        self._mission: queue.Queue = queue.Queue()  # MISSION_* of the fence transfers
        self._origin: tuple[float, float, float] | None = None  # GPS_GLOBAL_ORIGIN
        self.hub.register(self)
        self._thread = threading.Thread(target=self._tx, name=f"mavlink-tx {sysid}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ receive side
    def _handle(self, msg) -> None:
        t = msg.get_type()
        now = time.monotonic()
        comp = msg.get_srcComponent()
        with self._cv:
            if t == "HEARTBEAT" and comp == fl.MAV_COMP_ID_AUTOPILOT1:
                if msg.type == fl.MAV_TYPE_ONBOARD_CONTROLLER:
                    return
                self._seen = (msg.autopilot, msg.type)
                self.flavour = fl.detect(msg.autopilot, msg.type) or self.flavour
                self._mav_type = msg.type
                self._hb_t = self._mode_t = now
                self._custom_mode = msg.custom_mode
                self._armed = bool(msg.base_mode & fl.MODE_FLAG_SAFETY_ARMED)
                if not self._was_ok:
                    if self.lost_count:
                        self.recovered_count += 1
                        log.warning("vehicle %d: link recovered", self.sysid)
                    self._was_ok = True
            elif t == "CURRENT_MODE" and comp == fl.MAV_COMP_ID_AUTOPILOT1 and \
                    self._seen is not None:
                # PX4's mode at its change, not at the next 1 Hz heartbeat (Flavour.mode_stream)
                self._custom_mode = msg.custom_mode
                self._mode_gap = now - self._mode_msg_t
                self._mode_t = self._mode_msg_t = now
            elif t == "GLOBAL_POSITION_INT" and not (abs(msg.lat) <= 900_000_000
                                                      and abs(msg.lon) <= 1_800_000_000):
                self.implausible += 1  # a corrupted frame that passed the CRC: ignored
            elif t == "GLOBAL_POSITION_INT" and frames.no_position(msg.lat, msg.lon):
                self.no_position += 1  # an autopilot without its first fix
            elif t == "ATTITUDE" and not math.isfinite(msg.yaw):
                self.implausible += 1
            elif t == "GLOBAL_POSITION_INT":
                # the site frame from the global position: every autopilot's LOCAL_POSITION_NED
                # is about its own EKF origin (where it first had a fix), never a shared one
                x, y, _ = frames.geodetic_to_enu(frames.e7_to_deg(msg.lat),
                                                 frames.e7_to_deg(msg.lon), msg.alt / 1000.0,
                                                 self.datum)
                vx, vy, vz = frames.ned_to_enu(frames.cmps_to_mps(msg.vx),
                                               frames.cmps_to_mps(msg.vy),
                                               frames.cmps_to_mps(msg.vz))
                self._pos = (x, y, vx, vy)
                self._z = (msg.relative_alt / 1000.0, vz)
                self._home_amsl = (msg.alt - msg.relative_alt) / 1000.0
                self._tel_t = self._boot.measured_at(now, msg.time_boot_ms)
                self._positions += 1
            elif t == "ATTITUDE":
                self._heading = frames.yaw_to_heading(msg.yaw)
                rate = frames.yaw_rate_to_turn_rate(msg.yawspeed)
                self._heading_rate = rate if math.isfinite(rate) else 0.0
                self._heading_t = self._att_boot.measured_at(now, msg.time_boot_ms)
            elif t == "EXTENDED_SYS_STATE":
                self._landed_state = msg.landed_state
            elif t == "GPS_RAW_INT":
                sats = msg.satellites_visible
                self._gps = (msg.fix_type, frames.mm_to_m(getattr(msg, "h_acc", 0)),
                             -1 if sats == 255 else sats)
            elif t == "SYS_STATUS":
                self._battery = (float(msg.battery_remaining) if msg.battery_remaining >= 0
                                 else math.nan)
                self._battery_v = (msg.voltage_battery / 1000.0
                                   if msg.voltage_battery != 65535 else math.nan)
                self._prearm = frames.prearm_ok(msg.onboard_control_sensors_present,
                                                msg.onboard_control_sensors_enabled,
                                                msg.onboard_control_sensors_health)
            elif t == "COMMAND_ACK":
                for w in self._waiters:
                    if w.command == msg.command and msg.result != 5:  # 5 = IN_PROGRESS
                        w.result = msg.result
                        w.event.set()
            elif t == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
                for whole in self._texts.add(text, getattr(msg, "id", 0),
                                             getattr(msg, "chunk_seq", 0)):
                    self.statustexts.append(whole)
                    log.info("vehicle %d: %s", self.sysid, whole)
            elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_COUNT",
                       "MISSION_ITEM_INT") and \
                    getattr(msg, "mission_type", 0) == fence_items.MAV_MISSION_TYPE_FENCE:
                self._mission.put(msg)
            elif t == "GPS_GLOBAL_ORIGIN":
                self._origin = (frames.e7_to_deg(msg.latitude), frames.e7_to_deg(msg.longitude),
                                msg.altitude / 1000.0)
            elif t == "PARAM_VALUE":
                pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                bytewise = self.flavour.param_bytewise if self.flavour else False
                self.params[pid.rstrip("\x00")] = frames.param_from_wire(
                    float(msg.param_value), msg.param_type, bytewise)
            self._cv.notify_all()

    # ------------------------------------------------------------------ transmit side
    def _tx(self) -> None:
        """The transmit thread: our heartbeat at 1 Hz, the setpoint stream and its watchdog at
        setpoint_rate_hz, and a repeat of the held setpoint when ``REPEAT_AFTER`` periods pass
        without one sent. A failed round is logged and the next one goes on: a dead transmit
        thread would leave the vehicle without setpoints behind a link that looks alive."""
        period = 1.0 / self.setpoint_rate_hz
        next_hb = time.monotonic()
        next_sp = next_hb
        while not self._stop.is_set():
            now = time.monotonic()
            due = self._repeat_due()
            try:
                if now >= next_hb:
                    next_hb += 1.0
                    self.hub.send(self.sysid, lambda m: m.heartbeat_send(
                        fl.MAV_TYPE_ONBOARD_CONTROLLER, fl.MAV_AUTOPILOT_INVALID, 0, 0, 4))
                if now >= next_sp:
                    next_sp += period
                    if next_sp < now:
                        next_sp = now + period
                    self._check_health(now)
                    self._stream(now)
                elif now >= due and now <= self._fresh_until:
                    self._stream(now)  # a repeat between ticks; the watchdog acts on ticks
            except Exception:
                self.tx_errors += 1
                if self.tx_errors % 100 == 1:  # the first, then every 100th (5 s at 20 Hz)
                    log.exception("vehicle %d: transmit round failed (%d so far)", self.sysid,
                                  self.tx_errors)
            due = self._repeat_due()
            wake = min(next_hb, next_sp, due if due > time.monotonic() else math.inf)
            self._stop.wait(max(0.0, wake - time.monotonic()))

    def _repeat_due(self) -> float:
        """Monotonic s when the stream repeats the held setpoint: ``REPEAT_AFTER`` periods
        after a step's own send, one period after a repeat (inf when not streaming)."""
        if not self._streaming:
            return math.inf
        return self._stream_t + (1.0 if self._repeated else REPEAT_AFTER) / self.setpoint_rate_hz

    def _stream(self, now: float) -> None:
        """One round of the setpoint stream, or of its watchdog. A held setpoint is repeated
        only when none went out for ``REPEAT_AFTER`` periods: with the control loop at the
        stream's rate each step's own send is the stream (repeating every period as well
        doubled the setpoint traffic to ~39 Hz: measured in a SITL tlog, 2.5 kB/s, 44 % of a
        57600-baud telemetry radio)."""
        if self._streaming and now <= self._fresh_until:
            if now >= self._repeat_due() - 1e-3:
                self._send_setpoint_now(*self._setpoint, until=self._fresh_until)
                self._repeated = True
        elif self._streaming and self._zeros_left == ZERO_SETPOINTS and \
                (why := self._zeros_unwanted(now)):
            # a setpoint now would not stop the vehicle: it would take a PX4 back from its
            # setpoint-loss hold into OFFBOARD (a mode fallback, cleared by the next
            # setpoint; docs/vehicle.md), driving it for COM_OF_LOSS_T more
            self.watchdog_trips += 1
            log.warning("vehicle %d: no fresh setpoint for %.2f s and %s: the stream stops "
                        "without zero setpoints", self.sysid,
                        self._gap(now), why)
            self._streaming, self._ended_by_watchdog = False, True
        elif self._streaming and self._zeros_left > 0:
            # the last setpoint was proven safe for one period, not for the autopilot's
            # setpoint timeout (PX4 1 s, ArduPilot 3 s at that velocity): stop it now
            if self._zeros_left == ZERO_SETPOINTS:
                self.watchdog_trips += 1
                log.warning("vehicle %d: no fresh setpoint for %.2f s: zero setpoint, then the "
                            "stream stops and the autopilot's own failsafe takes over",
                            self.sysid, self._gap(now))
            self._zeros_left -= 1
            self._send_setpoint_now(0.0, 0.0, 0.0, until=now - self._gap(now) +
                                    self._setpoint_timeout())
        elif self._streaming:
            self._streaming, self._ended_by_watchdog = False, True

    def _zeros_unwanted(self, now: float) -> str:
        """Why the watchdog must not send its zero setpoints ('' when it should): the vehicle
        already left the guided mode (a failsafe, a pilot), or the gap is past the autopilot's
        own setpoint timeout, so it has (our whole process stood still: its heartbeats are
        not read yet either)."""
        f = self.flavour
        if f is None:
            return ""
        with self._cv:
            mode = f.mode_name(self._custom_mode) if self._custom_mode is not None else None
        timeout = self._setpoint_timeout()
        if mode is not None and mode != f.guided_mode:
            return f"the vehicle is in {mode}"
        gap = self._gap(now)
        if gap >= timeout:
            return f"past the autopilot's setpoint timeout ({timeout:g} s)"
        return ""

    def _gap(self, now: float) -> float:
        """Seconds since the newest fresh setpoint (send_setpoint), at monotonic ``now``."""
        return now - self._fresh_until + self.watchdog_s

    def _setpoint_timeout(self) -> float:
        """The autopilot's own setpoint timeout (COM_OF_LOSS_T, GUID_TIMEOUT) as read from it,
        else the firmware default, s."""
        f = self.flavour
        if f is None:
            return math.inf
        with self._cv:
            return f.setpoint_timeout(self.params)

    def _check_health(self, now: float) -> None:
        with self._cv:
            ok = now - self._hb_t <= HEARTBEAT_TIMEOUT_S
            if self._was_ok and not ok:
                self._was_ok = False
                self.lost_count += 1
                log.warning("vehicle %d: link lost (no heartbeat for %.1f s)", self.sysid,
                            now - self._hb_t)
                self._cv.notify_all()
            # asked once an autopilot is heard, and again after its reboot: PX4 streams its
            # onboard set by itself (ATTITUDE at 100 Hz, GLOBAL_POSITION_INT at 50, ...: more
            # than the loop reads), ArduPilot its saved SRx groups; and once a second while
            # heartbeats come without telemetry (an ArduPilot port whose SRx rates are 0)
            ask = ok and now >= self._next_stream_req and (
                self._streams_for != self._boot.reboots or now - self._tel_t > STREAM_RETRY_S)
            # PX4 sends CURRENT_MODE at 2 Hz once asked (vehicle_status's rate); older than
            # that: a reboot reset its interval, or (rarely) a firmware without it
            f = self.flavour
            ask_mode = (ok and not ask and f is not None and f.mode_stream
                        and fl.mode_stream_slow(now, self._mode_msg_t, self._mode_gap)
                        and now >= self._next_mode_req)
        if ask:
            self._next_stream_req = now + STREAM_RETRY_S
            self._streams_for = self._boot.reboots
            self.request_streams()
        elif ask_mode:
            self._next_mode_req = now + fl.MODE_STREAM_RETRY_S
            self._set_interval(fl.MSG_CURRENT_MODE, 1e6 / self.setpoint_rate_hz)

    def request_streams(self) -> None:
        """ArduPilot's REQUEST_DATA_STREAM groups (for firmware without SET_MESSAGE_INTERVAL),
        then SET_MESSAGE_INTERVAL for what the agent reads (both autopilots honour it) and off
        for LOCAL_POSITION_NED, which it does not read (about each vehicle's own EKF origin:
        the site frame comes from GLOBAL_POSITION_INT). In that order: a group request sets
        every message of its group again (ArduPilot GCS_Common.cpp handle_request_data_stream
        -> initialise_message_intervals_for_stream), so the intervals after it are the ones
        kept; the other way round GPS_RAW_INT fell to the status group's 1 Hz and the unread
        local position took 20 messages a second of a telemetry radio. PX4's other fast
        onboard streams are turned off too unless the link forwards to a ground station
        (160 messages a second the agent's receive thread would parse for nothing). Not
        waited for: the telemetry arriving is the acknowledgement (``_check_health`` repeats
        it)."""
        groups, intervals = wanted_streams(self.flavour, self.setpoint_rate_hz,
                                           self.hub.gcs is not None)
        for stream_id, hz in groups:
            self.hub.send(self.sysid, lambda m, s=stream_id, r=hz: m.request_data_stream_send(
                self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, s, r, 1))
        if self.flavour is not None and self.flavour.mode_stream:
            self._next_mode_req = time.monotonic() + fl.MODE_STREAM_RETRY_S
        for msg_id, us in intervals:
            self._set_interval(msg_id, us)

    def _set_interval(self, msg_id: int, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL, not waited for."""
        self.hub.send(self.sysid, lambda m: m.command_long_send(
            self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, fl.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            float(msg_id), float(interval_us),
            0, 0, 0, 0, 0))

    def _send_setpoint_now(self, v: float, w: float, vz: float = 0.0,
                           until: float = math.inf) -> None:
        """Send (v, w, vz) now, unless the monotonic clock is past ``until`` when the shared
        connection is ours: the check is made at the last moment because a process frozen
        between its decision and the send (SIGSTOP, a stolen vCPU) would otherwise send a
        stale setpoint at the thaw, which on PX4 ends the setpoint-loss hold (found in CI: a
        thawed transmit thread resent the last setpoint, taken 3 s before)."""
        f = self.flavour
        if f is not None and f.steers_by_velocity(self._mav_type) and self._heading is not None:
            # a PX4 rover ignores yaw rate: the turn is a bearing lead (frames.rover_velocity_ned)
            vn, ve = frames.rover_velocity_ned(v, w, self._heading, self.rover_yaw_p,
                                               self._heading_rate,
                                               time.monotonic() - self._heading_t)
            frame, mask, vel, yaw_rate = (fl.MAV_FRAME_LOCAL_NED, fl.VELOCITY_XY_MASK,
                                          (vn, ve, 0.0), 0.0)
        else:
            down = -vz if f is not None and f.is_copter else 0.0  # BODY_NED z is down
            frame, mask, vel, yaw_rate = (fl.MAV_FRAME_BODY_NED, fl.VELOCITY_YAWRATE_MASK,
                                          (v, 0.0, down), frames.turn_rate_to_yaw_rate(w))

        def send(m) -> None:
            t = time.monotonic()
            if t > until:
                return
            m.set_position_target_local_ned_send(0, self.sysid, fl.MAV_COMP_ID_AUTOPILOT1,
                                                 frame, mask, 0.0, 0.0, 0.0, *vel, 0.0, 0.0,
                                                 0.0, 0.0, yaw_rate)
            self._stream_t = t
            self.sent_setpoints += 1

        self.hub.send(self.sysid, send)

    # ------------------------------------------------------------------ VehicleLink
    @property
    def link_ok(self) -> bool:
        return time.monotonic() - self._hb_t <= HEARTBEAT_TIMEOUT_S

    def connect(self, timeout_s: float = 10.0,
                wait_fix: Callable[[str], bool] | None = None) -> None:
        """Wait for the autopilot's heartbeat and the first position; refuse a vehicle whose
        kind (HEARTBEAT autopilot + type) we do not drive or that contradicts ``expect_kind``.
        An autopilot that is up but has no position yet (a cold start) is waited for another
        ``timeout_s`` while ``wait_fix(why)`` returns True; else NoPositionYet."""
        while True:
            with self._cv:
                if self._cv.wait_for(lambda: self._seen is not None and self._pos is not None
                                     and self._heading is not None and self.link_ok,
                                     timeout=timeout_s):
                    break
                up = self._seen is not None and self.link_ok
                fix, _, sats = self._gps
            if not up:
                raise LinkError(f"no heartbeat and position from system {self.sysid} on "
                                f"{self.hub.url} within {timeout_s:g} s")
            if fix < 0 and not self.no_position:  # no GNSS report either: not a cold start
                raise LinkError(f"system {self.sysid} sends heartbeats but no position or GNSS "
                                f"report within {timeout_s:g} s: it ignores our stream "
                                "requests (signing? a port that streams nothing?)")
            why = (f"system {self.sysid} is up but has no position within {timeout_s:g} s "
                   f"(GNSS fix type {fix}, {max(sats, 0)} satellites"
                   + (f", {self.no_position} zero positions" if self.no_position else "")
                   + "): its first fix after a cold start can take a minute")
            if wait_fix is None or not wait_fix(why):
                raise NoPositionYet(why)
        check_kind(self.flavour, self._seen, self.expect_kind, self.sysid)
        if self.flavour.steers_by_velocity(self._mav_type):
            gain = self.read_params(["RO_YAW_P"], timeout_s=2.0).get("RO_YAW_P")
            if gain is not None and gain > 0:
                self.rover_yaw_p = gain

    def state(self) -> VehicleState | None:
        with self._cv:
            if self._pos is None or self._heading is None or self.flavour is None:
                return None
            now = time.monotonic()
            mode = (self.flavour.mode_name(self._custom_mode)
                    if self._custom_mode is not None else "UNKNOWN")
            x, y, vx, vy = self._pos
            z, vz = self._z
            return VehicleState(self._tel_t, x, y, self._heading, vx, vy, self._armed, mode,
                                now - self._hb_t <= HEARTBEAT_TIMEOUT_S, now - self._hb_t,
                                mode == self.flavour.guided_mode, z, vz, self._on_ground(z),
                                self._battery, *self._gps, self._battery_v,
                                float(self.hub.conn.packet_loss()), self._prearm)

    def wait_state(self, seen: int, timeout_s: float) -> int:
        """Block until the vehicle's position count exceeds ``seen`` or timeout_s passes;
        the count (the agent steps on a fresh position, aligned with the autopilot's stream)."""
        with self._cv:
            self._cv.wait_for(lambda: self._positions > seen, timeout=max(0.0, timeout_s))
            return self._positions

    def _on_ground(self, z: float) -> bool:
        """EXTENDED_SYS_STATE's landed state; without one, a copter below 0.3 m."""
        if self.flavour is None or not self.flavour.is_copter:
            return True
        if self._landed_state in (fl.LANDED_ON_GROUND, fl.LANDED_IN_AIR, fl.LANDED_TAKEOFF,
                                  fl.LANDED_LANDING):
            return self._landed_state == fl.LANDED_ON_GROUND
        return z < 0.3

    def command(self, command: int, *params: float, timeout_s: float = COMMAND_TIMEOUT_S,
                retries: int = COMMAND_RETRIES) -> int:
        """COMMAND_LONG with an ACK wait; returns MAV_RESULT or raises LinkError on timeout."""
        p = list(params) + [0.0] * (7 - len(params))
        w = _Waiter(command, threading.Event())
        with self._cv:
            self._waiters.append(w)
        try:
            for confirmation in range(retries + 1):
                self.hub.send(self.sysid, lambda m, c=confirmation: m.command_long_send(
                    self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, command, c, *p))
                if w.event.wait(timeout_s):
                    assert w.result is not None
                    return w.result
        finally:
            with self._cv:
                self._waiters.remove(w)
        raise LinkError(f"system {self.sysid}: command {command} not acknowledged after "
                        f"{retries + 1} tries (state unknown: the vehicle may have acted)")

    def _expect(self, ok, what: str, timeout_s: float) -> None:
        """Wait until a heartbeat shows ``ok()``, asking for heartbeats meanwhile."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._cv:
                if ok():
                    return
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkError(f"system {self.sysid}: {what} not confirmed by heartbeat "
                                f"within {timeout_s:g} s")
            self._ask_heartbeat()
            with self._cv:
                self._cv.wait_for(ok, timeout=min(left, fl.HEARTBEAT_ASK_S))

    def _ask_heartbeat(self) -> None:
        """REQUEST_MESSAGE(HEARTBEAT), not waited for: its ACK finds no waiter, the heartbeat
        is what counts."""
        self._asked_t = time.monotonic()
        self.hub.send(self.sysid, lambda m: m.command_long_send(
            self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, fl.MAV_CMD_REQUEST_MESSAGE, 0,
            0, 0, 0, 0, 0, 0, 0))

    def _accepted(self, result: int, what: str) -> None:
        if result != 0:
            raise LinkError(f"system {self.sysid}: {what} refused: "
                            f"{MAV_RESULT_NAMES.get(result, result)}")

    def arm(self, timeout_s: float = 3.0) -> None:
        """Arm; from a mode the autopilot will not arm in (a vehicle landed by RTL or LAND
        stays in it) by way of the flavour's ``arm_mode``."""
        f = self.flavour
        with self._cv:
            mode = self._custom_mode
        if f is not None and mode is not None and f.mode_name(mode) in f.no_arm_modes:
            log.info("vehicle %d: %s does not arm in %s: switching to %s first", self.sysid,
                     f.name, f.mode_name(mode), f.arm_mode)
            self.set_mode(f.arm_mode, timeout_s)
        self._accepted(self.command(400, 1.0), "arm")
        self._expect(lambda: self._armed, "arming", timeout_s)

    def disarm(self, timeout_s: float = 3.0) -> None:
        st = self.state()
        if st is not None and not st.landed:
            raise LinkError(f"system {self.sysid}: not disarming a vehicle in the air "
                            f"({st.z_m:.1f} m): land or return first")
        self._accepted(self.command(400, 0.0), "disarm")
        self._expect(lambda: not self._armed, "disarming", timeout_s)

    def set_mode(self, mode: str, timeout_s: float = 3.0) -> None:
        if self.flavour is None:
            raise LinkError(f"system {self.sysid}: not connected")
        p1, p2, p3 = self.flavour.set_mode_params(mode, self._armed)
        self._accepted(self.command(176, p1, p2, p3), f"mode {mode}")
        target = self.flavour.modes[mode]
        self._expect(lambda: self._custom_mode == target, f"mode {mode}", timeout_s)

    def start_guided(self, timeout_s: float = 5.0, prestream_s: float = PRESTREAM_S) -> None:
        """Stream zero setpoints (PX4 needs them: for prestream_s and at least
        PRESTREAM_SETPOINTS sent), then enter OFFBOARD/GUIDED."""
        if self.flavour is None:
            raise LinkError(f"system {self.sysid}: not connected")
        self._setpoint = (0.0, 0.0, 0.0)
        self._fresh_until = time.monotonic() + prestream_s + timeout_s  # the link streams
        self._streaming = True
        self._lapse.clear()  # the vehicle taken anew, by its mode
        self._ended_by_watchdog, self._stream_t = False, time.monotonic()
        self._repeated = True  # the stream's own zeros, one per period from now
        if self.flavour.needs_prestream:
            self._prestream(prestream_s, timeout_s)
        self.set_mode(self.flavour.guided_mode, timeout_s)

    def _prestream(self, prestream_s: float, timeout_s: float) -> None:
        """Wait prestream_s, then on until the stream has sent PRESTREAM_SETPOINTS since the
        call (within timeout_s, else LinkError)."""
        n0, t0 = self.sent_setpoints, time.monotonic()
        self._stop.wait(prestream_s)
        while self.sent_setpoints - n0 < PRESTREAM_SETPOINTS:
            if time.monotonic() - t0 > timeout_s:
                raise LinkError(f"system {self.sysid}: the setpoint stream did not start within "
                                f"{timeout_s:g} s ({self.sent_setpoints - n0} sent)")
            if self._stop.wait(0.5 / self.setpoint_rate_hz):
                raise LinkError(f"system {self.sysid}: link closed")

    def send_setpoint(self, v_m_s: float, w_rad_s: float, vz_m_s: float = 0.0) -> None:
        """Hold (v, w, vz: forward m/s, ENU turn rad/s, climb m/s up) and stream it at
        setpoint_rate_hz; sent at once too. Rovers ignore vz."""
        if not (math.isfinite(v_m_s) and math.isfinite(w_rad_s) and math.isfinite(vz_m_s)):
            raise ValueError(f"setpoint must be finite, got ({v_m_s}, {w_rad_s}, {vz_m_s})")
        if self._resume_refused(time.monotonic()):
            self.refused_setpoints += 1
            return
        self._setpoint = (v_m_s, w_rad_s, vz_m_s)
        self._fresh_until = time.monotonic() + self.watchdog_s
        self._streaming = True
        self._zeros_left = ZERO_SETPOINTS
        self._send_setpoint_now(v_m_s, w_rad_s, vz_m_s)
        self._repeated = False

    def _resume_refused(self, now: float) -> bool:
        """Whether a setpoint at monotonic ``now`` must not be sent: the stream lapsed past the
        autopilot's setpoint timeout and no heartbeat read since shows the guided mode
        (``swarm.vehicle.lapse``: on PX4 it would end the setpoint-loss hold)."""
        f = self.flavour
        if f is None:
            return False
        engaged = self._streaming or self._ended_by_watchdog
        with self._cv:
            read_t, mode = self._mode_t, self._custom_mode
        v = self._lapse.check(now, now - self._stream_t if engaged else 0.0,
                              self._setpoint_timeout(), read_t,
                              mode is not None and f.mode_name(mode) == f.guided_mode)
        if v in (Verdict.LAPSED, Verdict.WAIT) and now - self._asked_t >= fl.HEARTBEAT_ASK_S:
            self._ask_heartbeat()  # the mode now, not at the next 1 Hz heartbeat
        if v is Verdict.LAPSED:
            log.warning("vehicle %d: no setpoint sent for %.2f s, past the autopilot's setpoint "
                        "timeout: the stream resumes only when a heartbeat read from now on "
                        "shows the vehicle still in %s", self.sysid, now - self._stream_t,
                        f.guided_mode)
        elif v is Verdict.RESUMED:
            log.info("vehicle %d: still in %s after the lapse: the stream resumes", self.sysid,
                     f.guided_mode)
            self._ended_by_watchdog = False
        return v in (Verdict.LAPSED, Verdict.WAIT)

    def takeoff(self, altitude_m: float, timeout_s: float = 5.0) -> None:
        """Arm and climb to altitude_m above home, each autopilot's way: ArduCopter in GUIDED
        (arm, then MAV_CMD_NAV_TAKEOFF with param7 above home), PX4 from its hold (arm, then
        MAV_CMD_NAV_TAKEOFF with param7 AMSL: AUTO.TAKEOFF, which ends in AUTO.LOITER)."""
        f = self._need_copter("take off")
        self._ended_by_watchdog = False  # a new phase: what follows is the takeoff's mode
        if f.takeoff_needs_guided and self.state().mode != f.guided_mode:
            self.set_mode(f.guided_mode, timeout_s)
        if not self._armed:
            self.arm()
        if f.takeoff_amsl:
            with self._cv:
                if not self._cv.wait_for(lambda: self._home_amsl is not None, timeout_s):
                    raise LinkError(f"system {self.sysid}: no GLOBAL_POSITION_INT: the home "
                                    f"altitude (PX4's takeoff altitude is AMSL) is unknown")
            p7 = self._home_amsl + altitude_m
        else:
            p7 = altitude_m
        nan = math.nan
        self._accepted(self.command(fl.MAV_CMD_NAV_TAKEOFF, nan if f.takeoff_amsl else 0.0,
                                    0.0, 0.0, nan, nan, nan, p7), "takeoff")

    def land(self, timeout_s: float = 3.0) -> None:
        """The autopilot's land mode (PX4 AUTO.LAND, ArduCopter LAND): it disarms on the ground."""
        f = self._need_copter("land")
        self._let_go()
        self.set_mode(f.land_mode, timeout_s)

    def return_to_launch(self, timeout_s: float = 3.0) -> None:
        if self.flavour is None:
            raise LinkError(f"system {self.sysid}: not connected")
        self._let_go()
        self.set_mode(self.flavour.rtl_mode, timeout_s)

    def _need_copter(self, what: str) -> fl.Flavour:
        if self.flavour is None:
            raise LinkError(f"system {self.sysid}: not connected")
        if not self.flavour.is_copter:
            raise LinkError(f"system {self.sysid}: a {self.flavour.kind} cannot {what}")
        return self.flavour

    def stop_stream(self) -> None:
        self._let_go()

    def _let_go(self) -> None:
        """The stream stopped on purpose (hold, land, RTL, stop): no lapse follows from it."""
        self._streaming, self._ended_by_watchdog = False, False

    def hold(self, timeout_s: float = 3.0) -> None:
        """Zero setpoint, then the kind's hold mode (copters hover, rovers stop)."""
        self._setpoint = (0.0, 0.0, 0.0)
        if self.flavour is not None:
            self.set_mode(self.flavour.hold_mode, timeout_s)
        self._let_go()

    def read_params(self, names: list[str], timeout_s: float = 3.0) -> dict[str, float]:
        for n in names:
            self.hub.send(self.sysid, lambda m, n=n: m.param_request_read_send(
                self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, n.encode(), -1))
        with self._cv:
            self._cv.wait_for(lambda: all(n in self.params for n in names), timeout=timeout_s)
        return {n: self.params[n] for n in names if n in self.params}

    def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> None:
        """PARAM_SET in the autopilot's encoding, confirmed by its PARAM_VALUE echo."""
        if self.flavour is None:
            raise LinkError(f"system {self.sysid}: not connected")
        ptype = self.flavour.param_types.get(name, fl.PARAM_REAL32)
        raw = frames.param_to_wire(value, ptype, self.flavour.param_bytewise)
        deadline = time.monotonic() + timeout_s
        with self._cv:
            self.params.pop(name, None)
        while time.monotonic() < deadline:
            self.hub.send(self.sysid, lambda m: m.param_set_send(
                self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, name.encode(), raw, ptype))
            with self._cv:
                if self._cv.wait_for(lambda: name in self.params, timeout=COMMAND_TIMEOUT_S):
                    if abs(self.params[name] - value) > 1e-6 * max(1.0, abs(value)):
                        raise LinkError(f"system {self.sysid}: {name} stayed "
                                        f"{self.params[name]:g}, not {value:g}")
                    return
        raise LinkError(f"system {self.sysid}: no PARAM_VALUE for {name} within {timeout_s:g} s")

    def ekf_origin(self, timeout_s: float = 2.0) -> tuple[float, float, float] | None:
        """The autopilot's EKF origin (GPS_GLOBAL_ORIGIN: lat, lon deg, alt m AMSL), asked for
        with MAV_CMD_REQUEST_MESSAGE; None if it has none or does not answer."""
        with self._cv:
            self._origin = None
        try:
            self.command(fl.MAV_CMD_REQUEST_MESSAGE, 49.0)
        except LinkError:
            return None
        with self._cv:
            self._cv.wait_for(lambda: self._origin is not None, timeout=timeout_s)
            return self._origin

    def _mission_wait(self, types: tuple[str, ...], timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                m = self._mission.get(timeout=left)
            except queue.Empty:
                return None
            if m.get_type() in types:
                return m

    def upload_fence(self, vertices_deg, timeout_s: float = 10.0) -> None:
        """One inclusion polygon by the mission protocol (MISSION_TYPE_FENCE): MISSION_COUNT,
        the items the autopilot requests, its MISSION_ACK. Replaces the vehicle's fence."""
        items = fence_items.to_items(vertices_deg)
        ft = fence_items.MAV_MISSION_TYPE_FENCE
        while not self._mission.empty():
            self._mission.get_nowait()
        deadline = time.monotonic() + timeout_s
        sent_count = -math.inf
        while time.monotonic() < deadline:
            if time.monotonic() - sent_count > 1.0:  # a lost COUNT or first request: resend
                self.hub.send(self.sysid, lambda m: m.mission_count_send(
                    self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, len(items), ft))
                sent_count = time.monotonic()
            m = self._mission_wait(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                                   0.5)
            if m is None:
                continue
            if m.get_type() == "MISSION_ACK":
                if m.type != fence_items.MAV_MISSION_ACCEPTED:
                    raise LinkError(f"system {self.sysid}: fence upload refused "
                                    f"(MAV_MISSION_RESULT {m.type})")
                log.info("vehicle %d: fence of %d vertices uploaded", self.sysid, len(items))
                return
            sent_count = math.inf  # the transfer is under way: no more COUNTs
            if not 0 <= m.seq < len(items):
                continue
            it = items[m.seq]
            self.hub.send(self.sysid, lambda mm, it=it: mm.mission_item_int_send(
                self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, it.seq, it.frame, it.command, 0, 1,
                it.param1, 0.0, 0.0, 0.0, it.x, it.y, 0.0, ft))
        raise LinkError(f"system {self.sysid}: fence upload not acknowledged within "
                        f"{timeout_s:g} s")

    def download_fence(self, timeout_s: float = 10.0) -> list[tuple[float, float]]:
        """The vehicle's fence read back (MISSION_REQUEST_LIST, then each item) as (lat, lon)
        vertices; LinkError if it does not answer, ValueError if it is not one polygon."""
        ft = fence_items.MAV_MISSION_TYPE_FENCE
        while not self._mission.empty():
            self._mission.get_nowait()
        count = None
        for _ in range(3):
            self.hub.send(self.sysid, lambda m: m.mission_request_list_send(
                self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, ft))
            count = self._mission_wait(("MISSION_COUNT",), 1.0)
            if count is not None:
                break
        if count is None:
            raise LinkError(f"system {self.sysid}: no fence MISSION_COUNT")
        items: dict[int, fence_items.FenceItem] = {}
        deadline = time.monotonic() + timeout_s
        for seq in range(count.count):
            while seq not in items:
                if time.monotonic() > deadline:
                    raise LinkError(f"system {self.sysid}: fence item {seq} not received")
                self.hub.send(self.sysid, lambda m, s=seq: m.mission_request_int_send(
                    self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, s, ft))
                m = self._mission_wait(("MISSION_ITEM_INT",), 0.5)
                if m is not None and m.seq == seq:
                    items[seq] = fence_items.FenceItem(m.seq, m.frame, m.command, m.param1,
                                                       m.x, m.y)
        self.hub.send(self.sysid, lambda m: m.mission_ack_send(
            self.sysid, fl.MAV_COMP_ID_AUTOPILOT1, fence_items.MAV_MISSION_ACCEPTED, ft))
        return fence_items.from_items([items[k] for k in sorted(items)])

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.hub.unregister(self)
        if self._own_hub:
            self.hub.close()


def check_kind(flavour: fl.Flavour | None, seen: tuple[int, int] | None, expect: str | None,
               sysid: int) -> None:
    """LinkError unless the HEARTBEAT's kind is one we drive and matches ``expect`` (a kind,
    an autopilot name or a vehicle class)."""
    auto, mav_type = seen if seen is not None else (-1, -1)
    if flavour is None:
        raise LinkError(f"system {sysid}: HEARTBEAT autopilot {auto}, type {mav_type} is not a "
                        f"vehicle kind we drive ({', '.join(fl.KINDS)})")
    if not expect:
        return
    ok = (flavour.kind == expect if "-" in expect
          else expect in (flavour.name, flavour.vehicle))
    if not ok:
        raise LinkError(f"system {sysid} is a {flavour.kind} (HEARTBEAT autopilot {auto}, type "
                        f"{mav_type}) but the fleet file and scenario say {expect}: fix the "
                        f"fleet file's flavour or the scenario's [vehicle] type")


SIGNING_EPOCH_S = 1420070400  # 2015-01-01T00:00:00Z: MAVLink 2 signing timestamps count from it


def provision_signing(url: str, sysid: int, key: bytes, baud: int = 57600,
                      timeout_s: float = 10.0) -> str:
    """Put a MAVLink 2 signing key into an ArduPilot autopilot (SETUP_SIGNING over a trusted
    link: USB, or the companion port before signing is on) and prove it works: a signed
    request is answered. Returns the autopilot's flavour name; LinkError says what failed.

    ArduPilot saves the key to storage and enables signing on every port at once
    (GCS_Signing.cpp); PX4 takes its key another way, so a PX4 autopilot is refused here with
    the fix named.
    """
    if len(key) != 32:
        raise LinkError("a MAVLink signing key is 32 bytes")
    conn = mavutil.mavlink_connection(url, baud=baud, source_system=sysid,
                                      source_component=fl.MAV_COMP_ID_ONBOARD_COMPUTER)
    try:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s,
                             condition=f"HEARTBEAT.get_srcSystem() == {sysid} and "
                                       f"HEARTBEAT.get_srcComponent() == 1")
        if hb is None:
            raise LinkError(f"no heartbeat from system {sysid} on {url} within {timeout_s:g} s")
        if hb.autopilot != fl.MAV_AUTOPILOT_ARDUPILOTMEGA:
            raise LinkError(f"system {sysid} is not ArduPilot (autopilot id {hb.autopilot}): "
                            f"provision a PX4 key with PX4's own tools, or use this vehicle "
                            f"unsigned (bundle backend mavsdk or no signing key)")
        stamp = int((time.time() - SIGNING_EPOCH_S) * 1e5)
        for _ in range(3):  # no acknowledgement exists for SETUP_SIGNING: send it a few times
            conn.mav.setup_signing_send(sysid, fl.MAV_COMP_ID_AUTOPILOT1, key, stamp)
        conn.setup_signing(key, sign_outgoing=True, initial_timestamp=stamp + 1000)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            conn.mav.command_long_send(sysid, fl.MAV_COMP_ID_AUTOPILOT1,
                                       fl.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
            if ack is not None and ack.command == fl.MAV_CMD_REQUEST_MESSAGE and ack.result == 0:
                return "ardupilot"
        raise LinkError(f"system {sysid} did not answer a signed request after SETUP_SIGNING")
    finally:
        conn.close()
