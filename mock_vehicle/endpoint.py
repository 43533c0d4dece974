"""pymavlink I/O of the mock vehicle: heartbeats, telemetry, commands, setpoints, signing, truth.

The only I/O module of ``mock_vehicle``. One loop, driven by the monotonic clock, at the
autopilot's own loop rate (``Flavour.loop_rate_hz``): setpoints taken, failsafes, streams due,
the world integrated to the pass in steps of at most 1 / ``physics_rate_hz``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import select
import socket
import time
from dataclasses import dataclass, field, replace

from mock_vehicle import dynamics, gnss
from mock_vehicle.autopilot import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
    Autopilot,
    next_due,
)
from swarm.gnss import Fault
from swarm.gnss import preset as gnss_preset
from swarm.vehicle import fence_items, frames
from swarm.vehicle import flavours as fl
from swarm.vehicle.mavlink_env import mavutil

log = logging.getLogger("mock_vehicle")

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_CMD_GET_HOME_POSITION = 410
MAV_CMD_MISSION_START = 300
MSG_SYS_STATUS, MSG_ATTITUDE = fl.MSG_SYS_STATUS, fl.MSG_ATTITUDE
MSG_LOCAL_POSITION_NED = fl.MSG_LOCAL_POSITION_NED
MSG_GLOBAL_POSITION_INT = fl.MSG_GLOBAL_POSITION_INT
MSG_EXTENDED_SYS_STATE = fl.MSG_EXTENDED_SYS_STATE
MSG_HEARTBEAT = 0
MSG_GPS_GLOBAL_ORIGIN = 49
MSG_GPS_RAW_INT = fl.MSG_GPS_RAW_INT
MSG_CURRENT_MODE = fl.MSG_CURRENT_MODE
MSG_ATTITUDE_QUATERNION, MSG_HIGHRES_IMU = fl.MSG_ATTITUDE_QUATERNION, fl.MSG_HIGHRES_IMU
MSG_ODOMETRY, MSG_RC_CHANNELS, MSG_VFR_HUD = fl.MSG_ODOMETRY, fl.MSG_RC_CHANNELS, fl.MSG_VFR_HUD
# PX4's fast onboard streams no link reads (flavours.PX4_UNREAD_STREAMS): sent by the PX4
# flavour, as PX4 sends them, so that their cost and their turning off are those of PX4
PX4_EXTRA = fl.PX4_UNREAD_STREAMS
MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD = 1, 12
GRAVITY_M_S2 = 9.80665
STREAMED = (MSG_SYS_STATUS, MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT,
            MSG_EXTENDED_SYS_STATE, MSG_GPS_GLOBAL_ORIGIN, MSG_GPS_RAW_INT)
# PX4 Commander publishes vehicle_status at 2 Hz and at once on a change (Commander.cpp: "publish
# states ... at 2 Hz or immediately when changed"); CURRENT_MODE is sent on each publication
STATUS_PERIOD_S = 0.5
# PX4 src/lib/modes/standard_modes.hpp getStandardModeFromNavState (MAV_STANDARD_MODE); the
# mock's other modes are NON_STANDARD (0)
PX4_STANDARD_MODES = {"RTL": 5, "MISSION": 7, "LAND": 8, "TAKEOFF": 9}
POSITION_MSGS = (MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT)
# REQUEST_DATA_STREAM groups, as ArduPilot's GCS_MAVLink streams them (of what the mock sends;
# GPS_RAW_INT is in EXTENDED_STATUS, libraries/GCS_MAVLink/GCS_Common.cpp STREAM_EXTENDED_STATUS)
STREAM_GROUPS = {2: (MSG_SYS_STATUS, MSG_GPS_RAW_INT),
                 6: (MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED), 10: (MSG_ATTITUDE,)}
# PX4 src/modules/mavlink/mavlink_main.cpp streams_mode_onboard (Hz there), of the messages the
# mock sends; GPS_RAW_INT is "unlimited" there (each receiver report): the mock's receiver
# reports at 5 Hz (an assumed, common rate)
PX4_ONBOARD_INTERVALS = {MSG_ATTITUDE: 1 / 100.0, MSG_GLOBAL_POSITION_INT: 1 / 50.0,
                         MSG_LOCAL_POSITION_NED: 1 / 30.0, MSG_SYS_STATUS: 1 / 5.0,
                         MSG_EXTENDED_SYS_STATE: 1 / 5.0, MSG_GPS_RAW_INT: 1 / 5.0,
                         MSG_CURRENT_MODE: 1 / 0.5, MSG_ATTITUDE_QUATERNION: 1 / 50.0,
                         MSG_HIGHRES_IMU: 1 / 50.0, MSG_ODOMETRY: 1 / 30.0,
                         MSG_RC_CHANNELS: 1 / 20.0, MSG_VFR_HUD: 1 / 10.0}
MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242
PREARM_CHECK = frames.MAV_SYS_STATUS_PREARM_CHECK  # healthy when the vehicle would arm
SENSORS = 0x1 | 0x2 | 0x4 | 0x20 | PREARM_CHECK  # gyro, accel, mag, gps, prearm check


def _wall(monotonic_s: float) -> float:
    """The wall-clock time (Unix s) of a monotonic instant."""
    return time.time() + monotonic_s - time.monotonic()


@dataclass
class Options:
    sysid: int
    flavour: fl.Flavour
    endpoints: list[str]
    vehicle_type: int = fl.MAV_TYPE_GROUND_ROVER
    site: tuple[float, float, float] = (47.397742, 8.545594, 488.0)  # the site datum
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y (m, ENU about the site), heading
    # where it powers up: its home and EKF origin (None: its start position, at site altitude)
    home: tuple[float, float, float] | None = None
    limits: dynamics.Limits = field(default_factory=dynamics.Limits)
    # the position and attitude streams' rate before anyone asks (None: the autopilot's own)
    telemetry_rate_hz: float | None = None
    physics_rate_hz: float = 200.0  # the world's integration steps (at least this many a second)
    # the loop's rate (None: the autopilot's, Flavour.loop_rate_hz, at most physics_rate_hz)
    loop_rate_hz: float | None = None
    gnss: str = "exact"  # a swarm.gnss preset: the receiver's error model
    gnss_faults: tuple[Fault, ...] = ()
    gnss_ttff_s: float = 0.0  # a cold start: no fix (no EKF origin, no home) for this long
    # role target: a tracker on the target, moving along this swarm.core.motion.TargetMotion
    # from MAV_CMD_MISSION_START on (before it, at its initial position); setpoints ignored
    target_motion: object | None = None
    signing_key: bytes | None = None  # a key already in the autopilot's storage
    signing_store: str | None = None  # the autopilot's storage for a provisioned key
    truth: tuple[str, int] | None = None  # UDP (host, port) for ground truth
    truth_rate_hz: float | None = None  # its datagrams' rate (None: every loop pass)
    truth_file: str | None = None  # every physics step
    params: dict[str, float] = field(default_factory=dict)
    battery_drain_per_min: float = 0.0  # percent of the pack per armed minute
    # the RC transmitter's signal lost AT s after the first arming, for FOR s (inf: to the
    # end): (AT, FOR), or None
    rc_loss: tuple[float, float] | None = None
    no_rc: bool = False  # no RC receiver signal ever (a swarm without transmitters)
    seed: int = 0


@dataclass
class _Port:
    """One MAVLink port's stream rates (message id -> interval s, None = off)."""

    intervals: dict[int, float | None]
    due: dict[int, float] = field(default_factory=dict)
    status_sent: int = -1  # the vehicle_status publication CURRENT_MODE last carried
    # s: ArduPilot streams a message at most at 0.8 x its loop rate (GCS_Common.cpp
    # set_ap_message_interval: "send messages out at most 80% of main loop rate"); PX4: 0
    min_interval_s: float = 0.0

    def set_interval(self, msg_id: int, interval_us: float,
                     defaults: dict[int, float | None], streamed: tuple[int, ...]) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 the default rate, else microseconds. FAILED
        for a message not streamed (PX4 mavlink_receiver.cpp set_message_interval: PX4_ERROR
        for HEARTBEAT and a message without a stream; ArduPilot GCS_Common.cpp
        set_message_interval: a message it cannot map)."""
        if msg_id not in streamed:
            return MAV_RESULT_FAILED
        if interval_us < 0:
            self.intervals[msg_id] = None
        elif interval_us == 0:
            self.intervals[msg_id] = defaults.get(msg_id)
        else:
            self.intervals[msg_id] = max(interval_us / 1e6, self.min_interval_s)
        self.due.pop(msg_id, None)
        return MAV_RESULT_ACCEPTED

    def request_stream(self, stream_id: int, rate_hz: int, start: int) -> None:
        """REQUEST_DATA_STREAM (ArduPilot's SRx groups; 0 = every group)."""
        groups = STREAM_GROUPS.values() if stream_id == 0 else [STREAM_GROUPS.get(stream_id, ())]
        for msg_id in (m for g in groups for m in g):
            self.intervals[msg_id] = (max(1.0 / rate_hz, self.min_interval_s)
                                      if start and rate_hz > 0 else None)
            self.due.pop(msg_id, None)


class MockVehicle:
    def __init__(self, opt: Options) -> None:
        import random

        self.opt = opt
        self.rng = random.Random(opt.seed)
        params = {("SYSID_THISMAV" if opt.flavour.name == "ardupilot" else "MAV_SYS_ID"):
                  float(opt.sysid)}
        if "RO_MAX_THR_SPEED" in opt.flavour.airframe_params:
            # the airframe's calibration of this vehicle: its wheels can drive its speed and
            # turn-rate limits at once
            lim, track = opt.limits, opt.flavour.airframe_params["RD_WHEEL_TRACK"]
            params["RO_MAX_THR_SPEED"] = fl.rover_top_speed(lim.max_speed_m_s,
                                                            lim.max_turn_rate_rad_s, track)
        params.update(opt.params)
        x, y, th = opt.start
        # each autopilot sets its EKF origin and home where it first has a fix: at power-on
        self.home = opt.home or frames.enu_to_geodetic(x, y, 0.0, opt.site)
        self.ap = Autopilot(opt.flavour, params, home_alt_m=self.home[2],
                            battery_drain_per_s=opt.battery_drain_per_min / 100.0 / 60.0)
        if opt.no_rc:  # never a frame from power-on
            self.ap.rc_ever_seen = False
            self.ap.set_rc(False, 0.0)
        self.state = dynamics.State(x, y, th, 0.0, 0.0)
        self._limits_stale = True  # _limits to read the parameters again
        self._limits_cached = opt.limits
        self.t0 = time.monotonic()
        self.conns = [mavutil.mavlink_connection(url, source_system=opt.sysid,
                                                 source_component=fl.MAV_COMP_ID_AUTOPILOT1,
                                                 autoreconnect=True)
                      for url in opt.endpoints]
        rate = opt.flavour.loop_rate_hz(self.ap.params)  # read at boot (SCHED_LOOP_RATE)
        self.loop_rate_hz = opt.loop_rate_hz or min(rate or math.inf, opt.physics_rate_hz)
        least = 1.0 / (0.8 * self.loop_rate_hz) if opt.flavour.name == "ardupilot" else 0.0
        self.ports = [_Port(self._default_intervals(), min_interval_s=least) for _ in self.conns]
        self._streams_next = -math.inf  # monotonic s: the next message any port streams
        self._reported = None  # (state, position): the receiver's fix of this loop pass
        # the site frame to WGS-84 for a vehicle that moves a little between fixes (0.1 mm)
        self._to_geodetic = frames.EnuToGeodetic(opt.site)
        self.receiver = gnss.Receiver(gnss_preset(opt.gnss), self.rng, opt.gnss_faults,
                                      opt.gnss_ttff_s)
        self.fix: gnss.Fix | None = None
        # both autopilots set their EKF origin (and home) at the first fix: until then PX4 has
        # no position at all and ArduPilot sends its cached, zero Location (_unsendable)
        self.origin_set = opt.gnss_ttff_s <= 0.0
        self.first_armed: float | None = None  # boot time s of the first arming (faults)
        self.motion_t0: float | None = None  # role target: boot time s of MISSION_START
        self.fence_items: list[fence_items.FenceItem] = []  # the stored MISSION_TYPE_FENCE
        self._upload: dict | None = None  # a fence upload under way
        self.rejected_unsigned = 0
        key = opt.signing_key
        if key is None and opt.signing_store and os.path.exists(opt.signing_store):
            with open(opt.signing_store, "rb") as fh:  # provisioned before this boot
                key = fh.read()[:32]
        self._activate_signing(key)
        self.truth_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM) if opt.truth else None
        self._truth_due = -math.inf  # monotonic s: the next truth datagram
        # kept open for the vehicle's life and closed (flushed) in close() on every exit path
        self.truth_fh = (open(opt.truth_file, "w", encoding="utf-8")  # noqa: SIM115
                         if opt.truth_file else None)
        if self.truth_fh:
            self.truth_fh.write("t_s,sysid,x_m,y_m,z_m,theta_rad,v_m_s,w_rad_s,mode,armed,"
                                "landed,battery\n")
        self.running = True
        self.takeover_requested = False
        self.deaf = False  # fault injection: a one-way link, nothing received is handled
        self.asked: list = []  # (port, message id) of ArduPilot's queued REQUEST_MESSAGEs
        # PX4's vehicle_status publications (CURRENT_MODE): a count, when and what armed
        self.status_seq, self._status_t, self._status_armed = 0, -math.inf, False
        self._text_id = 0  # STATUSTEXT.id of the next long text
        self.counters = {"commands": 0, "setpoints": 0, "ignored_other_target": 0,
                         "ignored_setpoints": 0, "deaf_dropped": 0, "loops": 0}

    # ------------------------------------------------------------------ helpers
    def _activate_signing(self, key: bytes | None) -> None:
        """Signing on every port (an all-zero key turns it off), as ArduPilot's
        load_signing_key does (libraries/GCS_MAVLink/GCS_Signing.cpp)."""
        for c in self.conns:
            if key is None or not any(key):
                c.disable_signing()
            else:
                c.setup_signing(key, sign_outgoing=True,
                                allow_unsigned_callback=self._allow_unsigned)

    def _setup_signing(self, msg) -> None:
        """SETUP_SIGNING: ArduPilot saves the key to storage and activates it at once; the
        PX4 flavour does not take keys this way (its signing is provisioned with PX4's tools)."""
        if self.opt.flavour.name != "ardupilot":
            log.info("SETUP_SIGNING ignored (PX4 flavour)")
            return
        key = bytes(msg.secret_key)
        if self.opt.signing_store:
            with open(self.opt.signing_store, "wb") as fh:
                fh.write(key)
        self._activate_signing(key)
        log.info("signing %s by SETUP_SIGNING", "disabled" if not any(key) else "enabled")

    def _allow_unsigned(self, mav, msg_id: int) -> bool:
        # like MAVProxy's default: only radio status may come unsigned
        ok = msg_id in (109, 166)  # RADIO_STATUS, RADIO
        if not ok:
            self.rejected_unsigned += 1
        return ok

    def now(self) -> float:
        return time.monotonic() - self.t0

    def boot_ms(self) -> int:
        return int(self.now() * 1000) & 0xFFFFFFFF

    def _all(self, fn, conns=None) -> None:
        for c in self.conns if conns is None else conns:
            try:
                fn(c.mav)
            except OSError as exc:  # peer not there yet (udpout) or gone
                log.debug("send failed: %s", exc)

    def _statustext(self, text: str, severity: int = 4) -> None:
        """A text in 50-byte chunks sharing an id. PX4 numbers every text, from 0, and sends no
        empty chunk after a full last one (streams/STATUSTEXT.hpp); ArduPilot numbers only a
        text longer than a chunk (never 0) and ends a full last chunk with an empty one
        (GCS_Common.cpp send_textv)."""
        log.info("STATUSTEXT: %s", text)
        raw = text.encode()
        chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)] or [b""]
        if self.opt.flavour.name == "px4":
            text_id, self._text_id = self._text_id, (self._text_id + 1) & 0xFFFF
        elif len(chunks) > 1:
            self._text_id = self._text_id % 0xFFFF + 1
            text_id = self._text_id
            if len(chunks[-1]) == 50:
                chunks.append(b"")
        else:
            text_id = 0
        for seq, chunk in enumerate(chunks):
            self._all(lambda m, c=chunk, s=seq: m.statustext_send(severity, c, text_id, s))

    # ------------------------------------------------------------------ sending
    def heartbeat(self) -> None:
        self._all(self._heartbeat_to)

    def _heartbeat_to(self, mav) -> None:
        ap = self.ap
        mav.heartbeat_send(self.opt.vehicle_type, ap.flavour.autopilot_id,
                           ap.flavour.base_mode(ap.armed, ap.mode), ap.custom_mode,
                           4 if ap.armed else 3)

    def _reported_position(self) -> tuple[float, float, float, float, float, float]:
        """The position estimate of this instant (true position + the receiver's error) as
        WGS-84 (lat, lon, alt AMSL) and NED about the EKF origin: one fix per loop pass, so
        LOCAL_POSITION_NED, GLOBAL_POSITION_INT, GPS_RAW_INT and every port agree. Without a
        valid fix the estimate keeps the last fix's error (dead reckoning)."""
        if self._reported is None or self._reported[0] is not self.state:
            s = self.state
            now = self.now()
            fix = self.receiver.sample(now, None if self.first_armed is None
                                       else now - self.first_armed)
            if not fix.valid and self.fix is not None:
                fix = gnss.Fix(self.fix.dx_m, self.fix.dy_m, False, fix.fix_type, fix.h_acc_m,
                               fix.satellites, fix.hdop)
            self.origin_set = self.origin_set or fix.valid
            self.fix = fix
            lat, lon, alt = self._to_geodetic(s.x_m + fix.dx_m, s.y_m + fix.dy_m,
                                              self.home[2] - self.opt.site[2] + s.z_m)
            self._reported = (s, (lat, lon, alt, *frames.geodetic_to_ned(lat, lon, alt,
                                                                         self.home)))
        return self._reported[1]

    def _estimate_xy(self) -> tuple[float, float]:
        """Where the autopilot believes it is (ENU m): the true position plus the newest fix's
        error, as reported. The autopilot's own checks and guidance run on this, not on the
        truth: the fence, home set at arming, RTL and landing (PX4 navigator/geofence.cpp
        checks the navigator's global position, the EKF's; ArduPilot AC_Fence.cpp the AHRS's
        get_relative_position_NE_home). Between fixes the newest one's error is kept."""
        s, f = self.state, self.fix
        return (s.x_m, s.y_m) if f is None else (s.x_m + f.dx_m, s.y_m + f.dy_m)

    def _message(self, msg_id: int, tb: int):
        """A sender for one streamed message (planar state converted at the MAVLink edge)."""
        s = self.state
        if msg_id in (MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT, MSG_GPS_RAW_INT):
            lat, lon, alt, n, e, d = self._reported_position()
            vn, ve, vd = frames.enu_to_ned(s.v_m_s * math.cos(s.theta_rad),
                                           s.v_m_s * math.sin(s.theta_rad), s.vz_m_s)
        yaw = frames.heading_to_yaw(s.theta_rad)
        if msg_id == MSG_LOCAL_POSITION_NED:
            return lambda m: m.local_position_ned_send(tb, n, e, d, vn, ve, vd)
        if msg_id == MSG_ATTITUDE:
            rate = frames.turn_rate_to_yaw_rate(s.w_rad_s)
            return lambda m: m.attitude_send(tb, 0.0, 0.0, yaw, 0.0, 0.0, rate)
        if msg_id == MSG_GLOBAL_POSITION_INT and not self.origin_set:
            # ArduPilot before its first position: the Location it caches is still zero
            # (GCS.h global_position_current_loc: "send it even if the AHRS has no idea where
            # we are"); velocity unknown (zero), the heading its compass's
            return lambda m: m.global_position_int_send(tb, 0, 0, 0, 0, 0, 0, 0,
                                                        frames.yaw_to_cdeg(yaw))
        if msg_id == MSG_GLOBAL_POSITION_INT:
            alt_mm = int(round(alt * 1000))
            return lambda m: m.global_position_int_send(
                tb, frames.deg_to_e7(lat), frames.deg_to_e7(lon), alt_mm,
                int(round(s.z_m * 1000)), frames.mps_to_cmps(vn),
                frames.mps_to_cmps(ve), frames.mps_to_cmps(vd), frames.yaw_to_cdeg(yaw))
        if msg_id == MSG_SYS_STATUS:
            mv = int(round(self.ap.voltage() * 1000))
            pct = int(round(self.ap.battery * 100))
            health = SENSORS if self.ap.prearm_ok else SENSORS & ~PREARM_CHECK
            return lambda m: m.sys_status_send(SENSORS, SENSORS, health, 200, mv, -1, pct, 0,
                                               0, 0, 0, 0, 0)
        if msg_id == MSG_GPS_RAW_INT:
            f = self.fix
            course = yaw if s.v_m_s > 0.05 else 0.0
            g = (lat, lon, alt) if self.origin_set else (0.0, 0.0, 0.0)  # never had a fix
            return lambda m: m.gps_raw_int_send(
                tb * 1000, f.fix_type, frames.deg_to_e7(g[0]), frames.deg_to_e7(g[1]),
                int(round(g[2] * 1000)), frames.dop_to_wire(f.hdop), frames.dop_to_wire(f.hdop),
                frames.mps_to_cmps(abs(s.v_m_s)), frames.yaw_to_cdeg(course), f.satellites,
                0, frames.m_to_mm(f.h_acc_m), frames.m_to_mm(2.0 * f.h_acc_m))
        if msg_id == MSG_GPS_GLOBAL_ORIGIN:
            o = self.home
            return lambda m: m.gps_global_origin_send(
                frames.deg_to_e7(o[0]), frames.deg_to_e7(o[1]), int(round(o[2] * 1000)), 0)
        if msg_id in PX4_EXTRA:
            return self._px4_extra(msg_id, tb, yaw)
        if msg_id == MSG_CURRENT_MODE:
            ap = self.ap
            std = PX4_STANDARD_MODES.get(ap.mode, 0)
            # the user's intention: still OFFBOARD in the setpoint-loss fallback (failsafe.cpp
            # checkModeFallback leaves user_intended_mode alone); otherwise the mode itself (the
            # other failsafes' intention is not modelled: the links do not read it)
            intended = (ap.flavour.modes[ap.flavour.guided_mode] if ap.offboard_fallback
                        else ap.custom_mode)
            return lambda m: m.current_mode_send(std, ap.custom_mode, intended)
        landed = self.ap.landed_state
        return lambda m: m.extended_sys_state_send(0, landed)

    def _px4_extra(self, msg_id: int, tb: int, yaw: float):
        """A sender for one of PX4's fast onboard streams no link reads (PX4_EXTRA), with
        plausible values for a level vehicle: the link's cost of them is their parsing."""
        s = self.state
        _, _, alt, n, e, d = self._reported_position()
        rate = frames.turn_rate_to_yaw_rate(s.w_rad_s)
        q = frames.yaw_to_quaternion(yaw)
        if msg_id == MSG_ATTITUDE_QUATERNION:
            return lambda m: m.attitude_quaternion_send(tb, *q, 0.0, 0.0, rate)
        if msg_id == MSG_HIGHRES_IMU:  # body FRD: at rest the accelerometer reads -g on z
            return lambda m: m.highres_imu_send(tb * 1000, 0.0, 0.0, -GRAVITY_M_S2, 0.0, 0.0,
                                                rate, 0.2, 0.0, 0.4, 1013.25, 0.0, alt, 20.0,
                                                0x1FFF)
        if msg_id == MSG_ODOMETRY:  # the local position (its EKF origin), body-frame velocity
            unknown = [math.nan] + [0.0] * 20  # MAVLink: NaN first, the covariance unknown
            return lambda m: m.odometry_send(tb * 1000, MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD,
                                             n, e, d, q, s.v_m_s, 0.0, -s.vz_m_s, 0.0, 0.0,
                                             rate, unknown, unknown)
        if msg_id == MSG_RC_CHANNELS:  # centred sticks (none while the receiver sends nothing)
            return lambda m: m.rc_channels_send(tb, 8, *([1500] * 8), *([65535] * 10), 255)
        heading = int(round(math.degrees(yaw))) % 360
        return lambda m: m.vfr_hud_send(0.0, abs(s.v_m_s), heading, 0, alt, s.vz_m_s)

    def _publish_status(self, now_m: float, changed: bool) -> None:
        """PX4's vehicle_status: at STATUS_PERIOD_S, and at once on a mode or arming change."""
        armed = self.ap.armed
        if self.opt.flavour.mode_stream and (changed or armed != self._status_armed
                                             or now_m >= self._status_t + STATUS_PERIOD_S):
            self.status_seq += 1
            self._streams_next = -math.inf
            self._status_t, self._status_armed = now_m, armed

    def streams(self, now_m: float) -> None:
        """Every port's due messages: each port streams what it was asked for (PX4 starts with
        its onboard-mode defaults, ArduPilot with nothing, its SRx rates being 0). Stamped
        with ``now_m``, the instant the state was integrated to, as an autopilot stamps a
        sample with its estimator's time (found: the mock descheduled for 0.68 s between its
        physics step and sending stamped a 0.7 s old position as new; the agent's gate took
        the next, true one for a 1.2 m GNSS jump and held for good)."""
        if now_m < self._streams_next:  # nothing due (most of the loop's passes)
            return
        tb = int((now_m - self.t0) * 1000) & 0xFFFFFFFF
        soonest = math.inf
        for c, port in zip(self.conns, self.ports):
            for msg_id, interval in port.intervals.items():
                if interval is None:
                    continue
                if now_m < port.due.get(msg_id, 0.0):
                    soonest = min(soonest, port.due[msg_id])
                    continue
                if msg_id == MSG_CURRENT_MODE:
                    # sent only on a new vehicle_status; until one comes the stream stays due
                    # (streams/CURRENT_MODE.hpp send() returns false, mavlink_stream.cpp)
                    if port.status_sent == self.status_seq:
                        continue  # a new publication resets _streams_next
                    port.status_sent = self.status_seq
                port.due[msg_id] = next_due(port.due.get(msg_id, now_m), interval, now_m)
                soonest = min(soonest, port.due[msg_id])
                if self._unsendable(msg_id):
                    continue
                try:
                    self._message(msg_id, tb)(c.mav)
                except OSError as exc:  # peer not there yet (udpout) or gone
                    log.debug("send failed: %s", exc)
        self._streams_next = soonest

    def _limits(self) -> dynamics.Limits:
        """The vehicle's own limits, its speed and turn rate changed no faster than its
        autopilot's parameters let the setpoint change (Flavour.speed_change_limits,
        turn_accel_limits: a default ArduPilot rover brakes at 1 m/s^2 and ramps its turn
        rate at 120 deg/s^2 whatever its motors could do)."""
        if self._limits_stale:  # read again after a PARAM_SET, not every pass
            fl = self.opt.flavour
            acc, dec = fl.speed_change_limits(self.ap.params)
            up, down = fl.turn_accel_limits(self.ap.params)
            base = self.opt.limits
            self._limits_cached = replace(
                base, max_accel_m_s2=min(base.max_accel_m_s2, acc),
                max_decel_m_s2=min(base.max_accel_m_s2, dec),
                max_turn_accel_rad_s2=min(base.max_turn_accel_rad_s2, up),
                max_turn_decel_rad_s2=min(base.max_turn_accel_rad_s2, down))
            self._limits_stale = False
        return self._limits_cached

    def _capped(self, v: float, w: float) -> tuple[float, float]:
        """(v, w) within the autopilot's own turn-rate limit at this speed and its speed
        limit at that turn rate (Flavour.turn_rate_limit, speed_limit: ArduPilot Rover's
        ATC_STR_RAT_MAX and ATC_TURN_MAX_G, a PX4 rover's RO_YAW_RATE_LIM, RO_SPEED_LIM and
        its wheels' top speed)."""
        fl, params = self.opt.flavour, self.ap.params
        cap = fl.turn_rate_limit(params, self.state.v_m_s)
        w = max(-cap, min(cap, w))
        top = fl.speed_limit(params, w)
        return max(-top, min(top, v)), w

    def _target_state(self) -> dynamics.State:
        """Role target: the scripted motion at the time since MISSION_START (ground truth)."""
        t = 0.0 if self.motion_t0 is None else self.now() - self.motion_t0
        p, v, a = self.opt.target_motion.state(t)
        speed = math.hypot(v[0], v[1])
        th = math.atan2(v[1], v[0]) if speed > 1e-6 else self.state.theta_rad
        w = (v[0] * a[1] - v[1] * a[0]) / (speed * speed) if speed > 1e-6 else 0.0
        return dynamics.State(float(p[0]), float(p[1]), th, speed if self.motion_t0 else 0.0,
                              w if self.motion_t0 else 0.0)

    def _position_invalid(self) -> bool:
        """PX4 stops publishing the global and local position when the estimator loses its
        position (no fix): the stream sends only on a new vehicle_global_position
        (src/modules/mavlink/streams/GLOBAL_POSITION_INT.hpp), which EKF2 publishes only while
        its global position is valid; ArduPilot goes on sending its dead-reckoned estimate."""
        self._reported_position()
        return self.opt.flavour.name == "px4" and self.fix is not None and not self.fix.valid

    def _send_asked(self, conn, msg_id: int) -> None:
        """One requested message on one port (a heartbeat, or a streamed message)."""
        send = self._heartbeat_to if msg_id == MSG_HEARTBEAT else self._message(msg_id,
                                                                               self.boot_ms())
        self._all(send, [conn])

    def _unsendable(self, msg_id: int) -> bool:
        """A message the autopilot has nothing for now: the positions while PX4 has none,
        and before the first fix the EKF origin (both), the home, and ArduPilot's local
        position (GCS_Common.cpp send_local_position and send_gps_global_origin return
        without an origin; its GLOBAL_POSITION_INT is sent, zero); PX4's RC_CHANNELS while its
        receiver sends nothing (no input_rc publication)."""
        if msg_id in (*POSITION_MSGS, MSG_ODOMETRY) and self._position_invalid():
            return True
        if msg_id == MSG_RC_CHANNELS and self.ap.rc_lost_t is not None:
            return True
        if self.origin_set:
            return False
        return msg_id in (MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION, MSG_LOCAL_POSITION_NED)

    def truth(self, now_m: float) -> None:
        """Ground truth of the state integrated to ``now_m`` (monotonic), stamped with that
        instant on the wall clock: a process descheduled after the physics step must not
        stamp an old state as new."""
        if self.truth_sock is not None and now_m >= self._truth_due:
            if self.opt.truth_rate_hz:
                self._truth_due = next_due(self._truth_due, 1.0 / self.opt.truth_rate_hz, now_m)
            s = self.state
            rec = {"sysid": self.opt.sysid, "t": _wall(now_m), "x": s.x_m, "y": s.y_m,
                   "z": s.z_m, "theta": s.theta_rad, "v": s.v_m_s, "w": s.w_rad_s,
                   "mode": self.ap.mode, "armed": self.ap.armed, "landed": self.ap.landed,
                   "battery": self.ap.battery}
            try:
                self.truth_sock.sendto(json.dumps(rec).encode(), self.opt.truth)
            except OSError:
                pass
        if self.truth_fh is not None:
            self._truth_row(now_m)

    def _truth_row(self, now_m: float) -> None:
        """The truth file's row of the state at ``now_m`` (monotonic s)."""
        s = self.state
        self.truth_fh.write(f"{_wall(now_m):.6f},{self.opt.sysid},{s.x_m:.6f},{s.y_m:.6f},"
                            f"{s.z_m:.6f},{s.theta_rad:.6f},{s.v_m_s:.6f},{s.w_rad_s:.6f},"
                            f"{self.ap.mode},{int(self.ap.armed)},{int(self.ap.landed)},"
                            f"{self.ap.battery:.4f}\n")

    # ------------------------------------------------------------------ receiving
    def _for_me(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        if ts not in (0, self.opt.sysid):
            self.counters["ignored_other_target"] += 1
            return False
        return True

    def _ack(self, conn, msg, result: int) -> None:
        conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(),
                                  msg.get_srcComponent())

    def handle(self, conn, msg) -> None:
        t = msg.get_type()
        if t == "BAD_DATA" or not self._for_me(msg):
            return
        self._streams_next = -math.inf  # a command may have changed a port's streams
        now = self.now()
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            self.counters["commands"] += 1
            self._ack(conn, msg, self._command(conn, msg, now))
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self._position_target(msg, now)
        elif t == "SET_ATTITUDE_TARGET":
            self._attitude_target(msg, now)
        elif t == "PARAM_REQUEST_LIST":
            for k in sorted(self.ap.params):
                self._param_value(conn, k)
        elif t == "PARAM_REQUEST_READ":
            names = sorted(self.ap.params)
            name = _param_name(msg.param_id)
            if 0 <= msg.param_index < len(names) and not name:
                name = names[msg.param_index]
            if name in self.ap.params:
                self._param_value(conn, name)
        elif t == "PARAM_SET":
            # both autopilots store the value in the parameter's own type: PX4 copies the
            # float field's bytes (param_set), ArduPilot casts it (GCS_Param.cpp)
            name = _param_name(msg.param_id)
            fl_ = self.opt.flavour
            ptype = fl_.param_types.get(name, fl.PARAM_REAL32)
            if fl_.name == "px4" and name not in self.ap.params:
                # PX4 mavlink_parameters.cpp: told, nothing set, no PARAM_VALUE
                self._statustext(f"[pm] unknown param: {name}", 6)
                return
            if fl_.name == "px4" and int(msg.param_type) != ptype:
                # ... only (INT32, INT32) or (FLOAT, REAL32): an untyped write of an integer
                # parameter (pymavlink's MAVParmDict, a plain NAME VALUE file) changes nothing
                self._statustext(f"[pm] param types mismatch param: {name}", 6)
                return
            self.ap.params[name] = frames.param_from_wire(float(msg.param_value), ptype,
                                                          fl_.param_bytewise)
            self._limits_stale = True
            self._param_value(conn, name)
        elif t == "SETUP_SIGNING":
            self._setup_signing(msg)
        elif t == "REQUEST_DATA_STREAM":
            self._port(conn).request_stream(msg.req_stream_id, msg.req_message_rate,
                                            msg.start_stop)
        elif t.startswith("MISSION_"):
            self._mission(conn, msg, t)

    def _mission(self, conn, msg, t: str) -> None:
        """The mission protocol for MISSION_TYPE_FENCE (one inclusion polygon, stored and
        active at once: PX4 MavlinkMissionManager + navigator geofence, ArduPilot
        AC_PolyFence_loader); the vehicles carry no missions or rally points (count 0)."""
        mtype = getattr(msg, "mission_type", 0)
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        ft = fence_items.MAV_MISSION_TYPE_FENCE
        if t == "MISSION_REQUEST_LIST":
            n = len(self.fence_items) if mtype == ft else 0
            conn.mav.mission_count_send(src, comp, n, mtype)
        elif mtype != ft:
            if t in ("MISSION_COUNT", "MISSION_CLEAR_ALL"):
                conn.mav.mission_ack_send(src, comp, fence_items.MAV_MISSION_UNSUPPORTED, mtype)
        elif t == "MISSION_CLEAR_ALL":
            self.fence_items = []
            self.ap.fence_xy = ()
            conn.mav.mission_ack_send(src, comp, fence_items.MAV_MISSION_ACCEPTED, ft)
        elif t == "MISSION_COUNT":
            self._upload = {"count": msg.count, "items": {}}
            if msg.count == 0:
                self._finish_upload(conn, src, comp)
            else:
                conn.mav.mission_request_int_send(src, comp, 0, ft)
        elif t == "MISSION_ITEM_INT" and self._upload is not None:
            up = self._upload
            up["items"][msg.seq] = fence_items.FenceItem(msg.seq, msg.frame, msg.command,
                                                         msg.param1, msg.x, msg.y)
            nxt = next((k for k in range(up["count"]) if k not in up["items"]), None)
            if nxt is None:
                self._finish_upload(conn, src, comp)
            else:
                conn.mav.mission_request_int_send(src, comp, nxt, ft)
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and \
                0 <= msg.seq < len(self.fence_items):
            it = self.fence_items[msg.seq]
            conn.mav.mission_item_int_send(src, comp, it.seq, it.frame, it.command, 0, 1,
                                           it.param1, 0, 0, 0, it.x, it.y, 0.0, ft)

    def _finish_upload(self, conn, src: int, comp: int) -> None:
        up, self._upload = self._upload, None
        items = [up["items"][k] for k in range(up["count"])]
        ft = fence_items.MAV_MISSION_TYPE_FENCE
        try:
            verts = fence_items.from_items(items)
        except ValueError as exc:
            self._statustext(f"Fence upload rejected: {exc}")
            conn.mav.mission_ack_send(src, comp, fence_items.MAV_MISSION_ERROR, ft)
            return
        self.fence_items = items
        site = self.opt.site
        self.ap.fence_xy = tuple(frames.geodetic_to_enu(la, lo, site[2], site)[:2]
                                 for la, lo in verts)
        conn.mav.mission_ack_send(src, comp, fence_items.MAV_MISSION_ACCEPTED, ft)
        log.info("fence of %d vertices stored", len(verts))

    def _default_intervals(self) -> dict[int, float | None]:
        """What a port streams before anyone asks (s per message): PX4's onboard set
        (mavlink_main.cpp streams_mode_onboard) of what the mock sends, ArduPilot nothing."""
        if not self.opt.flavour.streams_by_default:
            return {}
        out = dict(PX4_ONBOARD_INTERVALS)
        if self.opt.telemetry_rate_hz is not None:
            tel = 1.0 / self.opt.telemetry_rate_hz
            out.update({MSG_LOCAL_POSITION_NED: tel, MSG_ATTITUDE: tel,
                        MSG_GLOBAL_POSITION_INT: tel})
        if not self.opt.flavour.mode_stream:
            out.pop(MSG_CURRENT_MODE)
        return out

    def _streamed(self) -> tuple[int, ...]:
        """The messages SET_MESSAGE_INTERVAL may set on this autopilot: PX4's onboard set
        (PX4_EXTRA among them) where it streams by default."""
        f = self.opt.flavour
        return (STREAMED + ((MSG_CURRENT_MODE,) if f.mode_stream else ())
                + (PX4_EXTRA if f.streams_by_default else ()))

    def _port(self, conn) -> _Port:
        return self.ports[self.conns.index(conn)]

    def _param_value(self, conn, name: str) -> None:
        """PARAM_VALUE in the autopilot's encoding: its type, integers bytewise on PX4."""
        names = sorted(self.ap.params)
        ptype = self.opt.flavour.param_types.get(name, fl.PARAM_REAL32)
        raw = frames.param_to_wire(self.ap.params[name], ptype, self.opt.flavour.param_bytewise)
        conn.mav.param_value_send(name.encode(), raw, ptype, len(names), names.index(name))

    def _command(self, conn, msg, now: float) -> int:
        c = msg.command
        if c == MAV_CMD_COMPONENT_ARM_DISARM:
            return self.ap.arm(msg.param1 > 0.5, now, self._estimate_xy(),
                               force=msg.param2 == fl.FORCE_DISARM_MAGIC)  # NaN from MAVSDK
        if c == MAV_CMD_DO_SET_MODE:
            return self.ap.set_mode(msg.param2, msg.param3, now)
        if c == MAV_CMD_MISSION_START:
            if self.opt.target_motion is None:
                return MAV_RESULT_UNSUPPORTED  # no missions on the vehicles
            if self.motion_t0 is None:
                self.motion_t0 = now
                self._statustext("target: motion started")
            return MAV_RESULT_ACCEPTED
        if c == fl.MAV_CMD_NAV_TAKEOFF:
            return self.ap.takeoff(float(msg.param7), self.state.z_m, now)
        if c == fl.MAV_CMD_NAV_LAND and self.opt.flavour.land_mode:
            return self.ap.enter(self.opt.flavour.land_mode, now)
        if c == fl.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.ap.enter(self.opt.flavour.rtl_mode, now)
        if c in (MAV_CMD_REQUEST_MESSAGE, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                 MAV_CMD_GET_HOME_POSITION):
            what = int(msg.param1) if c == MAV_CMD_REQUEST_MESSAGE else (
                MSG_AUTOPILOT_VERSION if c == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
                else MSG_HOME_POSITION)
            if what == MSG_AUTOPILOT_VERSION:
                conn.mav.autopilot_version_send(self.opt.flavour.capabilities, 0x01100000, 0,
                                                0, 0, b"\0" * 8,
                                                b"\0" * 8, b"\0" * 8, 0, 0, self.opt.sysid)
                return MAV_RESULT_ACCEPTED
            px4 = self.opt.flavour.name == "px4"
            if what in (MSG_HOME_POSITION, *self._streamed()) and self._unsendable(what):
                # PX4 MavlinkReceiver::handle_request_message_command: DENIED when the stream
                # sent nothing; ArduPilot (GCS_Common.cpp handle_command_request_message)
                # queues the message, ACCEPTED, and its sender returns with nothing to send
                return MAV_RESULT_DENIED if px4 else MAV_RESULT_ACCEPTED
            if what == MSG_GPS_GLOBAL_ORIGIN:
                self._message(MSG_GPS_GLOBAL_ORIGIN, self.boot_ms())(conn.mav)
                return MAV_RESULT_ACCEPTED
            if what == MSG_HOME_POSITION:
                h = self.home
                conn.mav.home_position_send(frames.deg_to_e7(h[0]), frames.deg_to_e7(h[1]),
                                            int(h[2] * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
                return MAV_RESULT_ACCEPTED
            if what == MSG_HEARTBEAT or what in self._streamed():
                # once, on the asking port: PX4's stream request_message at once, before the
                # ACK; ArduPilot's send_message queues it, so it follows the ACK
                if px4:
                    self._send_asked(conn, what)
                else:
                    self.asked.append((conn, what))
                return MAV_RESULT_ACCEPTED
            # PX4: no stream of that id (get_stream_name): DENIED; ArduPilot: no ap_message
            # for it (mavlink_id_to_ap_message_id gives MSG_LAST): FAILED. The mock streams
            # fewer messages than either: it answers so for the ones it lacks too
            return MAV_RESULT_DENIED if px4 else MAV_RESULT_FAILED
        if c == MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._port(conn).set_interval(int(msg.param1), msg.param2,
                                                 self._default_intervals(), self._streamed())
        return MAV_RESULT_UNSUPPORTED

    def _position_target(self, msg, now: float) -> None:
        mask = msg.type_mask
        if msg.coordinate_frame not in self.opt.flavour.setpoint_frames:
            self.counters["ignored_setpoints"] += 1
            if self.opt.flavour.name == "px4":  # ArduPilot drops other frames silently
                self._statustext(f"SET_POSITION_TARGET_LOCAL_NED coordinate frame "
                                 f"{msg.coordinate_frame} unsupported", severity=2)
            return
        if self.opt.flavour.steers_by_velocity(self.opt.vehicle_type):
            self._rover_velocity(msg, now)
            return
        if self.opt.flavour.name == "ardupilot" and (mask & fl.ACCEL_IGNORE) != fl.ACCEL_IGNORE:
            self.counters["ignored_setpoints"] += 1
            self._statustext("Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask")
            return
        if mask & fl.IGNORE_VX:
            self.counters["ignored_setpoints"] += 1
            return
        body = msg.coordinate_frame in (fl.MAV_FRAME_BODY_NED, fl.MAV_FRAME_BODY_OFFSET_NED)
        if body:
            v = float(msg.vx)
        else:  # a NED velocity: speed along it, turn toward its course
            v = math.hypot(msg.vx, msg.vy)
        vz = 0.0 if mask & fl.IGNORE_VZ else -float(msg.vz)  # NED down -> up
        if mask & fl.IGNORE_YAW_RATE:
            if body:
                w = 0.0
            else:
                course = frames.yaw_to_heading(math.atan2(msg.vy, msg.vx))
                err = frames.wrap_angle(course - self.state.theta_rad)
                w = 2.0 * err
        else:
            w = frames.yaw_rate_to_turn_rate(float(msg.yaw_rate))
        if not (math.isfinite(v) and math.isfinite(w) and math.isfinite(vz)):
            self.counters["ignored_setpoints"] += 1
            return
        self.counters["setpoints"] += 1
        self.ap.setpoint(v, w, now, vz=vz)

    def _rover_velocity(self, msg, now: float) -> None:
        """PX4 differential/Ackermann rover offboard: vx, vy (LOCAL_NED, or BODY_NED rotated by
        the yaw) give speed and bearing; yaw, yaw rate and accelerations are ignored."""
        if msg.type_mask & (fl.IGNORE_VX | fl.IGNORE_VY) or \
                int(self.ap.params.get("MAV_FWDEXTSP", 1)) == 0:  # not forwarded to the rover
            self.counters["ignored_setpoints"] += 1
            return
        vx, vy = float(msg.vx), float(msg.vy)
        if not (math.isfinite(vx) and math.isfinite(vy)):
            self.counters["ignored_setpoints"] += 1
            return
        speed = math.hypot(vx, vy)
        if msg.coordinate_frame == fl.MAV_FRAME_BODY_NED:  # forward, right
            bearing = self.state.theta_rad - math.atan2(vy, vx)
        else:  # north, east
            bearing = frames.yaw_to_heading(math.atan2(vy, vx))
        self.counters["setpoints"] += 1
        self.ap.setpoint(speed, 0.0, now, bearing if speed > 1e-3 else None)

    def _attitude_target(self, msg, now: float) -> None:
        mask = msg.type_mask
        # Rover: thrust is a speed fraction; ArduCopter takes it as a climb rate (not ours)
        if self.opt.flavour.kind != "ardupilot-rover" or mask & fl.ATT_THROTTLE_IGNORE:
            self.counters["ignored_setpoints"] += 1
            return
        speed = max(-1.0, min(1.0, float(msg.thrust))) * float(
            self.ap.params.get("CRUISE_SPEED", self.opt.limits.max_speed_m_s))
        w = 0.0 if mask & fl.ATT_BODY_YAW_RATE_IGNORE else frames.yaw_rate_to_turn_rate(
            float(msg.body_yaw_rate))
        self.counters["setpoints"] += 1
        self.ap.setpoint(speed, w, now)

    # ------------------------------------------------------------------ loop
    def _readable(self) -> list:
        """The ports with something to read, by one select() over their sockets (a port
        without one is always read): pymavlink's non-blocking read of an empty port costs
        ~0.1 ms, and the loop reads every port every pass. Every read drains its port
        to the last whole message, so a port with nothing new to read has nothing to parse."""
        fds = [c.fd for c in self.conns]
        try:
            ready = set(select.select([fd for fd in fds if fd is not None], [], [], 0)[0])
        except (OSError, ValueError):  # a socket closed under us: read all, as before
            return self.conns
        return [c for c, fd in zip(self.conns, fds) if fd is None or fd in ready]

    def _integrate(self, v: float, w: float, vz: float, t0: float, t1: float) -> None:
        """The world from t0 to t1 (monotonic s) with this pass's output (v m/s, w rad/s, vz
        m/s) held, in steps of at most 1 / physics_rate_hz; the truth file gets every step
        but the last (``truth``)."""
        n = max(1, math.ceil((t1 - t0) * self.opt.physics_rate_hz - 1e-9))
        h = (t1 - t0) / n
        lim = self._limits()
        for k in range(1, n + 1):
            self.state = dynamics.step(self.state, v, w, h, lim, vz)
            if k < n and self.truth_fh is not None:
                self._truth_row(t0 + k * h)

    def run(self) -> None:
        dt = 1.0 / self.loop_rate_hz
        t_next = time.monotonic()
        next_hb = t_next
        last_phys = t_next
        self.heartbeat()
        try:
            while self.running:
                for c in self._readable():
                    while True:
                        try:
                            msg = c.recv_match(blocking=False)
                        except (OSError, ConnectionError):
                            msg = None
                        if msg is None:
                            break
                        if self.deaf:
                            self.counters["deaf_dropped"] += 1
                            continue
                        try:
                            self.handle(c, msg)
                        except Exception:  # a bad message must never kill the vehicle
                            log.exception("error handling %s", msg.get_type())
                for c, what in self.asked:
                    self._send_asked(c, what)
                self.asked.clear()
                now_m = time.monotonic()
                if self.takeover_requested:
                    self.takeover_requested = False
                    self.ap.pilot_takeover()
                if self.first_armed is None and self.ap.armed:
                    self.first_armed = self.now()
                if self.opt.rc_loss is not None and self.first_armed is not None:
                    at, span = self.opt.rc_loss
                    since = self.now() - self.first_armed
                    self.ap.set_rc(not at <= since < at + span, self.now())
                s = self.state
                self.ap.position_ok = self.origin_set
                cmd = self.ap.tick(self.now(), s.theta_rad, *self._estimate_xy(), s.z_m,
                                   now_m - last_phys)
                for text in self.ap.events:
                    self._statustext(text)
                self.ap.events.clear()
                changed, self.ap.mode_changed = self.ap.mode_changed, False
                if changed and self.opt.flavour.name == "ardupilot":
                    # ArduPilot sends a heartbeat from set_mode (Rover/system.cpp,
                    # ArduCopter/mode.cpp); PX4's is a constant 1 Hz stream, never sent early
                    # (streams/HEARTBEAT.hpp const_rate, mavlink_main.cpp): its mode is in
                    # CURRENT_MODE at once (_publish_status), the arming only in the heartbeat
                    self.heartbeat()
                self._publish_status(now_m, changed)
                if self.opt.target_motion is not None:
                    self.state = self._target_state()
                else:
                    v, w = self._capped(cmd.v, cmd.w)
                    self._integrate(v, w, cmd.vz, last_phys, now_m)
                last_phys = now_m
                self.truth(now_m)
                self.streams(now_m)
                if now_m >= next_hb:
                    self.heartbeat()
                    next_hb += 1.0
                self.counters["loops"] += 1
                t_next += dt
                sleep = t_next - time.monotonic()
                if sleep > 0:
                    time.sleep(sleep)
                else:
                    t_next = time.monotonic()
        finally:
            self.close()

    def close(self) -> None:
        if self.truth_fh is not None:
            self.truth_fh.flush()
            self.truth_fh.close()
            self.truth_fh = None
        for c in self.conns:
            try:
                c.close()
            except OSError:
                pass
        log.info("mock vehicle %d stopped; rejected unsigned: %d; counters %s", self.opt.sysid,
                 self.rejected_unsigned, self.counters)


def _param_name(raw) -> str:
    name = raw if isinstance(raw, str) else raw.decode(errors="replace")
    return name.rstrip("\x00")
