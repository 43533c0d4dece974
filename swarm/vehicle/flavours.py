"""Vehicle kinds as data: px4-rover, px4-copter, ardupilot-rover, ardupilot-copter.

A ``Flavour`` is one kind: its autopilot (``name``: px4 or ardupilot) and vehicle class
(``vehicle``: rover or copter), mode table, setpoint masks and frames, takeoff/land/return
commands, timeouts and failsafe parameters. Values read from the MAVSDK, PX4 and ArduPilot
sources (docs/vehicle.md cites them). The kind is detected from HEARTBEAT.autopilot + type. The
mock vehicle and the vehicle link both read these tables; nothing else branches on the kind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

GRAVITY_M_S2 = 9.80665
# the parameters Flavour.speed_change_limits reads, per kind
SPEED_CHANGE_PARAMS = {"ardupilot-rover": ("ATC_ACCEL_MAX", "ATC_DECEL_MAX"),
                       "ardupilot-copter": ("WPNAV_ACCEL",),
                       "px4-rover": ("RO_ACCEL_LIM", "RO_DECEL_LIM"),
                       "px4-copter": ("MPC_TILTMAX_AIR",)}
# ... Flavour.turn_rate_limit, turn_accel_limits and speed_limit (rovers only)
TURN_RATE_PARAMS = {"ardupilot-rover": ("ATC_STR_RAT_MAX", "ATC_TURN_MAX_G"),
                    "px4-rover": ("RO_YAW_RATE_LIM",)}
TURN_ACCEL_PARAMS = {"ardupilot-rover": ("ATC_STR_ACC_MAX",),
                     "px4-rover": ("RO_YAW_ACCEL_LIM", "RO_YAW_DECEL_LIM")}
SPEED_LIMIT_PARAMS = {"px4-rover": ("RO_SPEED_LIM", "RO_MAX_THR_SPEED", "RD_WHEEL_TRACK",
                                    "RO_YAW_RATE_CORR")}
# ... and Flavour.drive_faults: PX4's rover modules drive only with these set (their
# runSanityChecks: src/modules/rover_differential/Differential*Control/*.cpp)
DRIVE_PARAMS = {"px4-rover": ("RO_YAW_P", "RO_YAW_RATE_LIM", "RO_SPEED_LIM", "RO_MAX_THR_SPEED",
                              "RO_SPEED_P", "RD_WHEEL_TRACK", "RO_YAW_RATE_P")}

# MAVLink enums used here (common.xml)
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GROUND_ROVER = 10
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_GUIDED_ENABLED = 8
MODE_FLAG_AUTO_ENABLED = 4
MODE_FLAG_SAFETY_ARMED = 128
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_OFFSET_NED = 7
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_OFFSET_NED = 9
SETPOINT_FRAMES = (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_OFFSET_NED, MAV_FRAME_BODY_NED,
                   MAV_FRAME_BODY_OFFSET_NED)
MAV_TYPE_SURFACE_BOAT = 11
ROVER_TYPES = (MAV_TYPE_GROUND_ROVER, MAV_TYPE_SURFACE_BOAT)
# multirotors and helicopters: ArduPilot's Copter firmware, PX4's multicopter
COPTER_TYPES = (MAV_TYPE_QUADROTOR, 3, 4, 13, 14, 15)  # coaxial, heli, hexa, octo, tri
MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND, MAV_CMD_NAV_RETURN_TO_LAUNCH = 22, 21, 20
MAV_CMD_REQUEST_MESSAGE = 512
# PX4 sends HEARTBEAT at a constant 1 Hz, never early (streams/HEARTBEAT.hpp): a mode or arming
# change it acknowledged shows in a heartbeat up to 1 s later. Asked for (REQUEST_MESSAGE, both
# autopilots answer it), the heartbeat comes at once; the links ask again this often while it
# still shows the old state (the ACK may come before the autopilot published the new one)
HEARTBEAT_ASK_S = 0.2
MSG_CURRENT_MODE = 436  # PX4 1.14+: the mode as it changes (Flavour.mode_stream)
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MESSAGE_INTERVAL_OFF = -1.0  # its param2 for "stop sending" (0 is the default rate)
# the streamed messages the links ask for (MAVLink common ids)
MSG_SYS_STATUS, MSG_GPS_RAW_INT, MSG_ATTITUDE = 1, 24, 30
MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT, MSG_EXTENDED_SYS_STATE = 32, 33, 245
# streamed by PX4's onboard set at high rates and read by neither link (MAVLink common ids)
MSG_ATTITUDE_QUATERNION, MSG_RC_CHANNELS, MSG_VFR_HUD = 31, 65, 74
MSG_HIGHRES_IMU, MSG_ODOMETRY = 105, 331
PX4_UNREAD_STREAMS = (MSG_ATTITUDE_QUATERNION, MSG_HIGHRES_IMU, MSG_ODOMETRY, MSG_RC_CHANNELS,
                      MSG_VFR_HUD)
# the links ask for CURRENT_MODE at their control period; it then comes at 2 Hz and at each
# change. Slower than this or none this long: ask again (mode_stream_slow), at most this often
# (a firmware without the message answers each ask with FAILED)
MODE_STREAM_STALE_S = 1.5
MODE_STREAM_RETRY_S = 5.0

FORCE_DISARM_MAGIC = 21196  # ARM_DISARM param2: disarm even in the air (never sent by us)
# EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4
# SET_POSITION_TARGET_LOCAL_NED type_mask bits
IGNORE_PX, IGNORE_PY, IGNORE_PZ = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048
ACCEL_IGNORE = IGNORE_AX | IGNORE_AY | IGNORE_AZ
VELOCITY_YAWRATE_MASK = 1479  # 0x05C7: vx, vy, vz and yaw_rate used (what MAVSDK sends)
# vx, vy only: position, vz, acceleration, yaw and yaw rate ignored (a PX4 rover's velocity)
VELOCITY_XY_MASK = (IGNORE_PX | IGNORE_PY | IGNORE_PZ | IGNORE_VZ | ACCEL_IGNORE | IGNORE_YAW
                    | IGNORE_YAW_RATE)
# SET_ATTITUDE_TARGET type_mask bits
ATT_BODY_ROLL_RATE_IGNORE, ATT_BODY_PITCH_RATE_IGNORE, ATT_BODY_YAW_RATE_IGNORE = 1, 2, 4
ATT_THROTTLE_IGNORE, ATT_ATTITUDE_IGNORE = 64, 128
ATT_YAWRATE_SPEED_MASK = 131  # attitude, roll and pitch rates ignored: yaw rate + thrust
# MAV_PARAM_TYPE
PARAM_UINT8, PARAM_INT8, PARAM_UINT16, PARAM_INT16 = 1, 2, 3, 4
PARAM_UINT32, PARAM_INT32, PARAM_REAL32 = 5, 6, 9
# MAV_PROTOCOL_CAPABILITY bits (AUTOPILOT_VERSION.capabilities)
CAP_MISSION_FLOAT, CAP_PARAM_FLOAT, CAP_MISSION_INT, CAP_COMMAND_INT = 1, 2, 4, 8
CAP_PARAM_ENCODE_BYTEWISE, CAP_FTP, CAP_SET_ATTITUDE_TARGET = 16, 32, 64
CAP_SET_POSITION_TARGET_LOCAL_NED, CAP_MAVLINK2, CAP_MISSION_FENCE = 128, 8192, 16384
CAP_MISSION_RALLY, CAP_PARAM_ENCODE_C_CAST = 32768, 131072


def mode_stream_slow(now: float, newest_t: float, gap_s: float) -> bool:
    """Whether CURRENT_MODE is not (or no longer) at the rate the links ask for: none for
    MODE_STREAM_STALE_S, or its two newest that far apart (PX4's 0.5 Hz default, as at the start
    and after a reboot; a stream that merely exists is not one at our rate). Times in s."""
    return now - newest_t > MODE_STREAM_STALE_S or gap_s > MODE_STREAM_STALE_S


@dataclass(frozen=True)
class Flavour:
    """What differs between autopilots, as data."""

    name: str  # the autopilot: px4 or ardupilot
    autopilot_id: int
    vehicle: str = "rover"  # rover or copter
    modes: dict[str, int] = field(default_factory=dict)  # name -> custom_mode
    guided_mode: str = ""  # the mode the companion drives in
    hold_mode: str = ""
    initial_mode: str = ""
    setpoint_timeout_param: str = ""
    setpoint_timeout_s: float = 1.0
    failsafe_changes_mode: bool = True  # PX4: -> HOLD; ArduPilot: stop, stay in GUIDED
    needs_prestream: bool = True  # refuse the guided mode unless setpoints are streaming
    default_params: dict[str, float] = field(default_factory=dict)  # the firmware's defaults
    # what a simulated airframe sets on top at boot (PX4 SITL's airframe file): the mock's
    airframe_params: dict[str, float] = field(default_factory=dict)
    param_types: dict[str, int] = field(default_factory=dict)  # MAV_PARAM_TYPE; REAL32 if absent
    # integer parameters travel in PARAM_VALUE's float field bytewise (PX4) or numerically cast
    # (ArduPilot): the autopilot says which in AUTOPILOT_VERSION.capabilities
    param_bytewise: bool = False
    capabilities: int = 0
    pilot_modes: tuple[str, ...] = ()
    failsafe_modes: tuple[str, ...] = ()
    pilot_mode: str = ""  # what a pilot's RC mode switch selects in the mock (takeover)
    # PX4 streams its onboard-mode set on a companion port by itself; ArduPilot streams on a
    # port only what its SRx_ parameters or a REQUEST_DATA_STREAM / SET_MESSAGE_INTERVAL ask
    streams_by_default: bool = True
    # what that set streams fast that the agent does not read (turned off unless the link
    # forwards to a ground station, which shows them): PX4 mavlink_main.cpp streams_mode_onboard
    # ATTITUDE_QUATERNION 50 Hz, HIGHRES_IMU 50, ODOMETRY 30, RC_CHANNELS 20, VFR_HUD 10
    unread_streams: tuple[int, ...] = ()
    # PX4 (1.14+) streams CURRENT_MODE (436) on each vehicle_status update, which Commander
    # publishes at 2 Hz and at once on a mode or arming change (Commander.cpp), no more often
    # than the stream's interval (0.5 Hz by default; SET_MESSAGE_INTERVAL raises it, unlike
    # the HEARTBEAT's 1 Hz): streams/CURRENT_MODE.hpp, mavlink_stream.cpp. ArduPilot announces
    # a mode change with a heartbeat instead (Rover/system.cpp, ArduCopter/mode.cpp)
    mode_stream: bool = False
    setpoint_frames: tuple[int, ...] = SETPOINT_FRAMES  # SET_POSITION_TARGET_LOCAL_NED frames
    # PX4 differential/Ackermann rovers ignore yaw and yaw rate in offboard and steer along the
    # velocity vector (PX4 user guide, offboard mode, "MAVLink Offboard Control: Rover")
    rover_steers_by_velocity: bool = False
    # 1/s: the rover's proportional yaw controller (PX4 RO_YAW_P) where it cannot be read
    rover_yaw_p: float = 5.0
    land_mode: str = ""  # the autopilot's land mode (rovers: none)
    rtl_mode: str = "RTL"
    takeoff_mode: str = ""  # PX4: NAV_TAKEOFF switches to this mode, which ends in hold_mode
    takeoff_amsl: bool = False  # NAV_TAKEOFF param7: PX4 AMSL, ArduCopter above home
    takeoff_needs_guided: bool = False  # ArduCopter: NAV_TAKEOFF only in a mode with takeoff
    # armed on the ground without taking off: the autopilot disarms itself after this long
    auto_disarm_param: str = ""
    auto_disarm_s: float = 10.0
    # modes the autopilot refuses to arm in (PX4 ModeUtil/mode_requirements.cpp
    # mode_req_prevent_arming, checked by modeCheck.cpp checkArmingRequirement; ArduPilot
    # Mode::allows_arming, Rover/mode.h and ArduCopter/mode.h), and the mode the links switch
    # to before arming in one: a vehicle landed by RTL or LAND stays in it, disarmed
    no_arm_modes: tuple[str, ...] = ()
    arm_mode: str = ""
    # s between the autopilot's geofence checks: PX4's navigator every 200 ms
    # (navigator_main.cpp GEOFENCE_CHECK_INTERVAL_US), ArduPilot's fence_check task at 10 Hz
    # on Rover (Rover/Rover.cpp) and 25 Hz on Copter (ArduCopter/Copter.cpp)
    fence_check_period_s: float = 0.2

    @property
    def kind(self) -> str:
        return f"{self.name}-{self.vehicle}"

    def loop_rate_hz(self, params: dict[str, float]) -> float | None:
        """Hz of the autopilot's loop that takes a setpoint to the motors, runs the failsafes
        and (ArduPilot) sends the streams: ArduPilot's scheduler at SCHED_LOOP_RATE, 50 Hz on
        Rover and 400 on Copter out of the box, held to 50-2000 at boot
        (libraries/AP_Scheduler/AP_Scheduler.cpp); PX4's differential rover module every
        10 ms (src/modules/rover_differential/RoverDifferential.cpp, ScheduleOnInterval); None
        for a PX4 copter, whose controllers run at the estimator's rate."""
        if self.name == "ardupilot":
            return min(max(self._param(params, "SCHED_LOOP_RATE"), 50.0), 2000.0)
        return 100.0 if self.vehicle == "rover" else None

    @property
    def loop_rate_params(self) -> tuple[str, ...]:
        """The parameters ``loop_rate_hz`` reads."""
        return ("SCHED_LOOP_RATE",) if self.name == "ardupilot" else ()

    def loop_delay_s(self, params: dict[str, float]) -> float:
        """The longest a setpoint waits for the loop's next pass (one loop period), s; 0 for
        a loop not modelled (a PX4 copter's)."""
        rate = self.loop_rate_hz(params)
        return 1.0 / rate if rate else 0.0

    @property
    def speed_change_params(self) -> tuple[str, ...]:
        """The parameters that limit how fast the autopilot changes the speed it is sent in
        the guided/offboard velocity control (``speed_change_limits``)."""
        return SPEED_CHANGE_PARAMS[self.kind]

    @property
    def turn_rate_params(self) -> tuple[str, ...]:
        """The parameters ``turn_rate_limit`` reads (none: no limit modelled)."""
        return TURN_RATE_PARAMS.get(self.kind, ())

    @property
    def turn_accel_params(self) -> tuple[str, ...]:
        """The parameters ``turn_accel_limits`` reads (none: no limit modelled)."""
        return TURN_ACCEL_PARAMS.get(self.kind, ())

    @property
    def speed_limit_params(self) -> tuple[str, ...]:
        """The parameters ``speed_limit`` reads (none: no limit modelled)."""
        return SPEED_LIMIT_PARAMS.get(self.kind, ())

    @property
    def drive_params(self) -> tuple[str, ...]:
        """The parameters ``drive_faults`` reads (none: nothing keeps the vehicle still)."""
        return DRIVE_PARAMS.get(self.kind, ())

    def _param(self, params: dict[str, float], name: str) -> float:
        """A parameter as read back, else the kind's default (no copy of either table: the
        mock asks for its turn limit every physics step)."""
        return params.get(name, self.default_params[name])

    def speed_change_limits(self, params: dict[str, float]) -> tuple[float, float]:
        """(acceleration, deceleration) m/s^2 that the autopilot allows its velocity setpoint
        from these parameters (inf: no limit), the kind's default for a missing one:
        ArduPilot Rover ATC_ACCEL_MAX, and ATC_DECEL_MAX when positive for slowing down (0
        ATC_ACCEL_MAX: no limit; AR_AttitudeControl::get_desired_speed_accel_limited, used
        by every mode's Mode::calc_throttle); ArduCopter GUIDED WPNAV_ACCEL cm/s^2
        (ModeGuided::pva_control_start); PX4 rover RO_ACCEL_LIM / RO_DECEL_LIM (-1: none,
        rovercontrol_params.yaml); PX4 multicopter offboard: no setpoint limit, the tilt
        limit MPC_TILTMAX_AIR bounds the horizontal acceleration at g tan(tilt)
        (PositionControl::_accelerationControl)."""
        p = lambda name: self._param(params, name)  # noqa: E731
        if self.kind == "ardupilot-rover":
            acc, dec = p("ATC_ACCEL_MAX"), p("ATC_DECEL_MAX")
            if acc <= 0.0:
                return math.inf, math.inf
            return acc, dec if dec > 0.0 else acc
        if self.kind == "ardupilot-copter":
            a = p("WPNAV_ACCEL") / 100.0
            return (a, a) if a > 0.0 else (math.inf, math.inf)
        if self.kind == "px4-rover":
            acc, dec = p("RO_ACCEL_LIM"), p("RO_DECEL_LIM")
            return acc if acc > 0.0 else math.inf, dec if dec > 0.0 else math.inf
        tilt = math.radians(min(max(p("MPC_TILTMAX_AIR"), 0.0), 89.0))
        a = GRAVITY_M_S2 * math.tan(tilt)
        return a, a

    def turn_rate_limit(self, params: dict[str, float], speed_m_s: float) -> float:
        """rad/s: the fastest turn the autopilot lets its setpoint ask for at this forward
        speed (inf: none modelled): ArduPilot Rover ATC_STR_RAT_MAX deg/s (0: none) and
        ATC_TURN_MAX_G, the lateral acceleration at most that many g (at least 0.1), the
        speed taken as at least 1 m/s (AR_AttitudeControl::get_steering_out_rate,
        get_turn_rate_from_lat_accel, used by Mode::calc_steering_from_turn_rate in
        GUIDED); PX4 rover RO_YAW_RATE_LIM deg/s, its yaw controller's output limit (0, the
        firmware's default: no rate, and the rover does not drive, ``drive_faults``;
        DifferentialAttControl::updateAttControl)."""
        if self.kind == "px4-rover":
            return math.radians(max(self._param(params, "RO_YAW_RATE_LIM"), 0.0))
        if self.kind != "ardupilot-rover":
            return math.inf
        rate_deg = self._param(params, "ATC_STR_RAT_MAX")
        rate = math.radians(rate_deg) if rate_deg > 0.0 else math.inf
        lat = max(self._param(params, "ATC_TURN_MAX_G"), 0.1) * GRAVITY_M_S2
        return min(rate, lat / max(abs(speed_m_s), 1.0))

    def turn_accel_limits(self, params: dict[str, float]) -> tuple[float, float]:
        """rad/s^2: how fast the autopilot lets its turn-rate setpoint grow and shrink in
        magnitude (inf: none modelled): ArduPilot Rover ATC_STR_ACC_MAX deg/s^2, 120 by
        default, 0 none, as fast up as down (AR_AttitudeControl::get_steering_out_rate, every
        GUIDED turn-rate and heading command); PX4 rover RO_YAW_ACCEL_LIM / RO_YAW_DECEL_LIM
        deg/s^2, -1 none (RoverControl::rateControl: growing while the setpoint's magnitude is
        at least the measured rate's)."""
        if self.kind == "px4-rover":
            up, down = (self._param(params, n) for n in TURN_ACCEL_PARAMS["px4-rover"])
            return (math.radians(up) if up > 0.0 else math.inf,
                    math.radians(down) if down > 0.0 else math.inf)
        if self.kind != "ardupilot-rover":
            return math.inf, math.inf
        a = self._param(params, "ATC_STR_ACC_MAX")
        a = math.radians(a) if a > 0.0 else math.inf
        return a, a

    def turn_accel_limit(self, params: dict[str, float]) -> float:
        """rad/s^2: the slower of ``turn_accel_limits`` (the heading law plans one ramp)."""
        return min(self.turn_accel_limits(params))

    def speed_limit(self, params: dict[str, float], turn_rate_rad_s: float) -> float:
        """m/s: the fastest forward speed the autopilot lets its setpoint ask for while
        turning at turn_rate_rad_s (inf: none modelled): PX4 rover RO_SPEED_LIM (-1, the
        firmware's default: none, and the rover does not drive, ``drive_faults``), and the
        wheels' share left by the turn, RO_MAX_THR_SPEED - |w| RD_WHEEL_TRACK / 2 x
        RO_YAW_RATE_CORR, where both are set (DifferentialSpeedControl::calcSpeedSetpoint,
        the rate controller's feed-forward; its feedback term is not modelled)."""
        if self.kind != "px4-rover":
            return math.inf
        p = lambda name: self._param(params, name)  # noqa: E731
        cap = max(p("RO_SPEED_LIM"), 0.0)
        top, track = p("RO_MAX_THR_SPEED"), p("RD_WHEEL_TRACK")
        if top > 0.0 and track > 0.0:
            cap = min(cap, max(top - abs(turn_rate_rad_s) * track / 2.0 * p("RO_YAW_RATE_CORR"),
                               0.0))
        return cap

    def drive_faults(self, params: dict[str, float]) -> tuple[str, ...]:
        """Why the autopilot will not drive in the guided mode with these parameters (empty:
        it will): PX4's differential-rover modules stop an armed rover whose velocity,
        attitude or rate controller fails its sanity check (RoverDifferential::
        runSanityChecks; the firmware's defaults fail: an airframe file sets them)."""
        if self.kind != "px4-rover":
            return ()
        p = lambda name: self._param(params, name)  # noqa: E731
        eps = 1.19e-7  # FLT_EPSILON
        out = []
        if (p("RD_WHEEL_TRACK") < eps or p("RO_MAX_THR_SPEED") < eps) and \
                p("RO_YAW_RATE_P") < eps:
            out.append("rate control: neither feed forward (RD_WHEEL_TRACK, RO_MAX_THR_SPEED) "
                       "nor feedback (RO_YAW_RATE_P) is set up")
        if p("RO_YAW_RATE_LIM") < eps:
            out.append("attitude control: RO_YAW_RATE_LIM is not set")
        if p("RO_YAW_P") < eps:
            out.append("attitude control: RO_YAW_P is not set")
        if p("RO_SPEED_LIM") < eps:
            out.append("speed control: RO_SPEED_LIM is not set")
        if p("RO_MAX_THR_SPEED") < eps and p("RO_SPEED_P") < eps:
            out.append("speed control: neither feed forward (RO_MAX_THR_SPEED) nor feedback "
                       "(RO_SPEED_P) is set up")
        return tuple(out)

    def tuned_params(self, accel_m_s2: float, speed_m_s: float, turn_rate_rad_s: float,
                     turn_accel_rad_s2: float) -> dict[str, float]:
        """The parameters that let the autopilot accelerate and brake its setpoint at
        accel_m_s2, turn at turn_rate_rad_s up to speed_m_s and change its turn rate at
        turn_accel_rad_s2: what a vehicle set up for a scenario's [vehicle] carries (PX4
        multicopters: nothing to set)."""
        a = float(accel_m_s2)
        if self.kind == "ardupilot-rover":
            lat_g = speed_m_s * turn_rate_rad_s / GRAVITY_M_S2  # rounded up to 0.01 g
            return {"ATC_ACCEL_MAX": a, "ATC_DECEL_MAX": a,
                    "ATC_STR_ACC_MAX": math.degrees(turn_accel_rad_s2),
                    "ATC_STR_RAT_MAX": math.degrees(turn_rate_rad_s),
                    "ATC_TURN_MAX_G": max(self.default_params["ATC_TURN_MAX_G"],
                                          math.ceil(lat_g * 100.0) / 100.0)}
        if self.kind == "ardupilot-copter":
            return {"WPNAV_ACCEL": 100.0 * a}
        if self.kind == "px4-rover":
            top = rover_top_speed(speed_m_s, turn_rate_rad_s,
                                  self._param(self.airframe_params, "RD_WHEEL_TRACK"))
            ramp = math.degrees(turn_accel_rad_s2)
            return {"RO_ACCEL_LIM": a, "RO_DECEL_LIM": a, "RO_SPEED_LIM": float(speed_m_s),
                    "RO_MAX_THR_SPEED": max(top, self._param(self.airframe_params,
                                                             "RO_MAX_THR_SPEED")),
                    "RO_YAW_RATE_LIM": math.degrees(turn_rate_rad_s),
                    "RO_YAW_ACCEL_LIM": ramp, "RO_YAW_DECEL_LIM": ramp}
        return {}

    @property
    def is_copter(self) -> bool:
        return self.vehicle == "copter"

    def steers_by_velocity(self, mav_type: int) -> bool:
        """Whether a vehicle of this MAV_TYPE takes a velocity vector instead of a yaw rate."""
        return self.rover_steers_by_velocity and mav_type in ROVER_TYPES

    def mode_class(self, mode: str) -> str:
        """Whose mode it is: guided (ours), pilot (a manual mode on the RC switch), failsafe
        (an automatic mode the autopilot enters by itself: hold, return, land), or unknown."""
        if mode == self.guided_mode:
            return "guided"
        if mode and mode == self.takeoff_mode:
            return "takeoff"
        if mode in self.pilot_modes:
            return "pilot"
        return "failsafe" if mode in self.failsafe_modes else "unknown"

    def setpoint_timeout(self, params: dict[str, float]) -> float:
        """The autopilot's own setpoint timeout (COM_OF_LOSS_T, GUID_TIMEOUT) from its
        parameters, else the firmware default, s."""
        return float(params.get(self.setpoint_timeout_param, self.setpoint_timeout_s))

    def mode_name(self, custom_mode: int) -> str:
        for k, v in self.modes.items():
            if v == custom_mode:
                return k
        return f"UNKNOWN({custom_mode})"

    def base_mode(self, armed: bool, mode: str) -> int:
        bm = MODE_FLAG_CUSTOM_MODE_ENABLED
        if armed:
            bm |= MODE_FLAG_SAFETY_ARMED
        if mode in (self.guided_mode,) or mode.startswith("AUTO"):
            bm |= MODE_FLAG_GUIDED_ENABLED | MODE_FLAG_AUTO_ENABLED
        return bm

    def set_mode_params(self, mode: str, armed: bool) -> tuple[float, float, float]:
        """DO_SET_MODE (176) params 1-3 for this flavour."""
        cm = self.modes[mode]
        base = float(self.base_mode(armed, mode))
        if self.autopilot_id == MAV_AUTOPILOT_PX4:
            return base, float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF)
        return base, float(cm), 0.0

    def mode_from_params(self, p2: float, p3: float) -> str | None:
        """Inverse of ``set_mode_params`` (None if the mode is not one of ours)."""
        if self.autopilot_id == MAV_AUTOPILOT_PX4:
            cm = (int(p2) & 0xFF) << 16 | (int(p3) & 0xFF) << 24
        else:
            cm = int(p2)
        for k, v in self.modes.items():
            if v == cm:
                return k
        return None


def _px4(main: int, sub: int = 0) -> int:
    return (sub << 24) | (main << 16)


PX4_MODES = {"MANUAL": _px4(1), "ALTCTL": _px4(2), "POSCTL": _px4(3), "TAKEOFF": _px4(4, 2),
             "HOLD": _px4(4, 3), "MISSION": _px4(4, 4), "RTL": _px4(4, 5), "LAND": _px4(4, 6),
             "ACRO": _px4(5), "OFFBOARD": _px4(6), "STABILIZED": _px4(7)}
PX4_CAPABILITIES = (CAP_MISSION_INT | CAP_COMMAND_INT | CAP_PARAM_ENCODE_BYTEWISE
                    | CAP_SET_ATTITUDE_TARGET | CAP_SET_POSITION_TARGET_LOCAL_NED | CAP_MAVLINK2
                    | CAP_MISSION_FENCE | CAP_MISSION_RALLY)
# PX4 parameter definitions: the INT32 ones; src/modules/mavlink/mavlink_parameters.cpp
# send_param() copies the value's bytes into the float field
PX4_INT_PARAMS = ("COM_OBL_RC_ACT", "MAV_SYS_ID", "COM_RCL_EXCEPT", "COM_RC_IN_MODE",
                  "MAV_FWDEXTSP", "COM_LOW_BAT_ACT", "GF_ACTION")

ROVER_FIRMWARE_DEFAULTS = {"RO_YAW_P": 0.0, "RO_YAW_RATE_P": 0.0, "RO_YAW_RATE_LIM": 0.0,
                           "RO_YAW_ACCEL_LIM": -1.0, "RO_YAW_DECEL_LIM": -1.0,
                           "RO_YAW_RATE_CORR": 1.0, "RO_ACCEL_LIM": -1.0, "RO_DECEL_LIM": -1.0,
                           "RO_SPEED_LIM": -1.0, "RO_MAX_THR_SPEED": 0.0, "RO_SPEED_P": 0.0,
                           "RD_WHEEL_TRACK": 0.5}
# the SIH differential rover's airframe (ROMFS/px4fmu_common/init.d-posix/airframes/
# 10048_sihsim_rover_differential): what `make px4_sitl sihsim_rover_differential` boots with
PX4_SIH_ROVER_AIRFRAME = {"RD_WHEEL_TRACK": 0.6, "RO_YAW_RATE_P": 0.25, "RO_YAW_RATE_LIM": 180.0,
                          "RO_YAW_ACCEL_LIM": 400.0, "RO_YAW_DECEL_LIM": 800.0,
                          "RO_YAW_RATE_CORR": 1.0, "RO_YAW_P": 5.0, "RO_ACCEL_LIM": 3.0,
                          "RO_DECEL_LIM": 4.0, "RO_MAX_THR_SPEED": 2.0, "RO_SPEED_LIM": 1.8,
                          "RO_SPEED_P": 0.01}

PX4 = Flavour(
    name="px4",
    autopilot_id=MAV_AUTOPILOT_PX4,
    modes=PX4_MODES,
    guided_mode="OFFBOARD",
    hold_mode="HOLD",
    initial_mode="HOLD",  # UserModeIntention.hpp: AUTO_LOITER until a mode change
    setpoint_timeout_param="COM_OF_LOSS_T",
    setpoint_timeout_s=1.0,
    failsafe_changes_mode=True,
    needs_prestream=True,
    # commander_params.c: COM_OBL_RC_ACT 0 (Position mode) and COM_RCL_EXCEPT 0 out of the
    # box (a vehicle set up for the swarm carries 5, Hold, and 4: param_file.FAILSAFES);
    # COM_RC_IN_MODE 3 (RC or joystick, the first kept) since its values became 0-4
    default_params={"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "MAV_SYS_ID": 1.0,
                    "GND_SPEED_MAX": 3.0, "COM_RCL_EXCEPT": 0.0, "COM_RC_IN_MODE": 3.0,
                    "MAV_FWDEXTSP": 1.0, "COM_LOW_BAT_ACT": 0.0,
                    # lib/rover_control/rovercontrol_params.yaml (-1: no limit; 0 and -1
                    # leave the rover modules' sanity checks failing, drive_faults) and
                    # modules/rover_differential/module.yaml (RD_WHEEL_TRACK)
                    **ROVER_FIRMWARE_DEFAULTS,
                    "BAT_LOW_THR": 0.15, "BAT_CRIT_THR": 0.07, "BAT_EMERGEN_THR": 0.05,
                    # navigator/geofence_params.c
                    "GF_ACTION": 2.0, "GF_MAX_HOR_DIST": 0.0, "GF_MAX_VER_DIST": 0.0},
    param_types={k: PARAM_INT32 for k in PX4_INT_PARAMS},
    param_bytewise=True,
    pilot_modes=("MANUAL", "ALTCTL", "POSCTL", "STABILIZED", "ACRO"),
    failsafe_modes=("HOLD", "RTL", "LAND"),
    pilot_mode="POSCTL",
    mode_stream=True,
    unread_streams=PX4_UNREAD_STREAMS,
    no_arm_modes=("RTL", "LAND"),  # and DESCEND, TERMINATION, ORBIT, ...: not in the mock
    arm_mode="HOLD",
    # mavlink_receiver.cpp: any other frame is "SET_POSITION_TARGET_LOCAL_NED coordinate frame
    # %d unsupported" (mavlink_log_critical) and dropped
    setpoint_frames=(MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED),
    rover_steers_by_velocity=True,
    airframe_params=PX4_SIH_ROVER_AIRFRAME,
    capabilities=PX4_CAPABILITIES,
)

# PX4 multicopter: the same commander; takeoff by MAV_CMD_NAV_TAKEOFF (AUTO.TAKEOFF, param7 AMSL,
# then AUTO.LOITER), disarm refused in the air, auto-disarm COM_DISARM_PRFLT / COM_DISARM_LAND
PX4_COPTER = Flavour(
    **{**PX4.__dict__, "vehicle": "copter", "rover_steers_by_velocity": False,
       "airframe_params": {},
       "land_mode": "LAND", "takeoff_mode": "TAKEOFF", "takeoff_amsl": True,
       "auto_disarm_param": "COM_DISARM_PRFLT", "auto_disarm_s": 10.0,
       "default_params": {**{k: v for k, v in PX4.default_params.items()
                             if k not in ("GND_SPEED_MAX", "MAV_FWDEXTSP",
                                          *ROVER_FIRMWARE_DEFAULTS)},
                          "MPC_TILTMAX_AIR": 45.0,  # mc_pos_control_params.c
                          "COM_DISARM_PRFLT": 10.0, "COM_DISARM_LAND": 2.0,
                          "MIS_TAKEOFF_ALT": 2.5, "MPC_TKO_SPEED": 1.5, "MPC_LAND_SPEED": 0.7,
                          "MPC_Z_V_AUTO_DN": 1.5, "MPC_LAND_ALT2": 5.0,
                          "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
                          "MPC_XY_CRUISE": 5.0, "RTL_RETURN_ALT": 60.0,
                          "RTL_DESCEND_ALT": 30.0}})

ARDUPILOT = Flavour(
    name="ardupilot",
    autopilot_id=MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes={"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6,
           "SIMPLE": 7, "AUTO": 10, "RTL": 11, "SMART_RTL": 12, "GUIDED": 15},
    guided_mode="GUIDED",
    hold_mode="HOLD",
    initial_mode="MANUAL",  # Rover/Parameters.cpp: INITIAL_MODE 0 (Manual)
    setpoint_timeout_param="GUID_TIMEOUT",
    setpoint_timeout_s=3.0,
    fence_check_period_s=0.1,
    failsafe_changes_mode=False,
    needs_prestream=False,
    default_params={"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0.0, "SYSID_THISMAV": 1.0,
                    "CRUISE_SPEED": 3.0, "WP_SPEED": 3.0, "BATT_LOW_VOLT": 10.5,
                    "BATT_FS_LOW_ACT": 0.0,
                    # Rover/Parameters.cpp: the radio failsafe on, Hold 1.5 s after it starts;
                    # RC_Channels_VarInfo.h: RC_FS_TIMEOUT 1 s without RC starts it
                    "FS_THR_ENABLE": 1.0, "FS_ACTION": 2.0, "FS_TIMEOUT": 1.5, "FS_OPTIONS": 0.0,
                    "RC_FS_TIMEOUT": 1.0,
                    # AC_Fence.cpp: off by default; Rover's FENCE_TYPE circle + polygon
                    "FENCE_ENABLE": 0.0, "FENCE_TYPE": 6.0, "FENCE_ACTION": 1.0,
                    "FENCE_RADIUS": 300.0, "FENCE_MARGIN": 2.0,
                    # AR_AttitudeControl.cpp: AR_ATTCONTROL_THR_ACCEL_MAX 1 m/s^2; 0 decel:
                    # the accel limit
                    "ATC_ACCEL_MAX": 1.0, "ATC_DECEL_MAX": 0.0,
                    # ... AR_ATTCONTROL_STEER_RATE_MAX 120 deg/s, _TURN_MAX_G 0.6,
                    # AR_ATTCONTROL_STEER_ACCEL_MAX 120 deg/s^2
                    "ATC_STR_RAT_MAX": 120.0, "ATC_TURN_MAX_G": 0.6, "ATC_STR_ACC_MAX": 120.0,
                    # AP_Scheduler.cpp: SCHEDULER_DEFAULT_LOOP_RATE 50 but on Copter (400)
                    "SCHED_LOOP_RATE": 50.0},
    # AP_Param types (Rover/Parameters.h: FS_GCS_ENABLE, FS_THR_ENABLE, FS_ACTION AP_Int8,
    # SYSID_THISMAV AP_Int16, FS_OPTIONS AP_Int32; AP_BattMonitor_Params.cpp: BATT_FS_LOW_ACT
    # AP_Int8; AC_Fence.h: ENABLE, TYPE, ACTION AP_Int8; AP_Scheduler.h: _loop_rate_hz
    # AP_Int16); GCS_Param.cpp sends cast_to_float()
    param_types={"FS_GCS_ENABLE": PARAM_INT8, "SYSID_THISMAV": PARAM_INT16,
                 "FS_THR_ENABLE": PARAM_INT8, "FS_ACTION": PARAM_INT8, "FS_OPTIONS": PARAM_INT32,
                 "BATT_FS_LOW_ACT": PARAM_INT8, "FENCE_ENABLE": PARAM_INT8,
                 "FENCE_TYPE": PARAM_INT8, "FENCE_ACTION": PARAM_INT8,
                 "SCHED_LOOP_RATE": PARAM_INT16},
    param_bytewise=False,
    pilot_modes=("MANUAL", "ACRO", "STEERING"),
    failsafe_modes=("HOLD", "RTL", "SMART_RTL"),
    pilot_mode="MANUAL",
    no_arm_modes=("RTL", "SMART_RTL"),  # Rover/mode.h: ModeRTL, ModeSmartRTL
    arm_mode="HOLD",
    streams_by_default=False,
    capabilities=(CAP_MISSION_FLOAT | CAP_PARAM_FLOAT | CAP_MISSION_INT | CAP_COMMAND_INT
                  | CAP_SET_ATTITUDE_TARGET | CAP_SET_POSITION_TARGET_LOCAL_NED | CAP_MAVLINK2
                  | CAP_MISSION_FENCE | CAP_MISSION_RALLY | CAP_FTP | CAP_PARAM_ENCODE_C_CAST),
)

# ArduCopter (ArduCopter/mode.h Mode::Number): GUIDED is 4, not Rover's 15; takeoff by
# MAV_CMD_NAV_TAKEOFF in GUIDED after arming (ArduCopter/takeoff.cpp do_user_takeoff), param7
# above home; MAVLink disarm refused unless landed (AP_Arming_Copter.cpp); DISARM_DELAY
ARDUPILOT_COPTER = Flavour(
    **{**ARDUPILOT.__dict__, "vehicle": "copter", "fence_check_period_s": 0.04,
       "modes": {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
                 "RTL": 6, "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14,
                 "AUTOTUNE": 15, "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "SMART_RTL": 21,
                 "FOLLOW": 23},
       # ArduCopter/system.cpp init_ardupilot: INITIAL_MODE, 0 (STABILIZE) by default
       "hold_mode": "BRAKE", "initial_mode": "STABILIZE", "land_mode": "LAND",
       "takeoff_needs_guided": True, "auto_disarm_param": "DISARM_DELAY",
       "auto_disarm_s": 10.0,
       "default_params": {**{k: v for k, v in ARDUPILOT.default_params.items()
                             if k not in ("CRUISE_SPEED", "WP_SPEED", "FS_ACTION", "FS_TIMEOUT")
                             and not k.startswith("ATC_")},
                          # ArduCopter/Parameters.cpp: FS_THR_ENABLE 1 (always RTL), FS_OPTIONS
                          # 16 (continue in pilot modes on a GCS failsafe); no FS_ACTION
                          "FS_OPTIONS": 16.0,
                          "WPNAV_ACCEL": 250.0,  # AC_WPNav.cpp: WPNAV_ACCELERATION_MS 2.5
                          "DISARM_DELAY": 10.0, "WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0,
                          "LAND_SPEED": 50.0, "RTL_ALT": 1500.0, "PILOT_SPEED_UP": 250.0,
                          "WPNAV_SPEED_DN": 150.0, "LAND_ALT_LOW": 1000.0,
                          # AC_Fence.cpp: Copter's FENCE_TYPE max altitude + circle + polygon
                          "FENCE_TYPE": 7.0, "FENCE_ALT_MAX": 100.0,
                          "SCHED_LOOP_RATE": 400.0},
       # ArduCopter/Parameters.cpp: DISARM_DELAY AP_Int8, RTL_ALT AP_Int32, LAND_SPEED AP_Int16
       "param_types": {**{k: t for k, t in ARDUPILOT.param_types.items() if k != "FS_ACTION"},
                       "DISARM_DELAY": PARAM_INT8,
                       "RTL_ALT": PARAM_INT32, "LAND_SPEED": PARAM_INT16},
       "pilot_modes": ("STABILIZE", "ACRO", "ALT_HOLD", "LOITER", "POSHOLD", "SPORT", "DRIFT"),
       "failsafe_modes": ("RTL", "LAND", "SMART_RTL", "BRAKE"),
       "pilot_mode": "LOITER",
       # ArduCopter/mode.h: ModeRTL, ModeLand (ModeSmartRTL is a ModeRTL); GUIDED, where the
       # links take off from, is armable from a GCS
       "no_arm_modes": ("RTL", "LAND", "SMART_RTL"), "arm_mode": "GUIDED"})

KINDS = {f.kind: f for f in (PX4, PX4_COPTER, ARDUPILOT, ARDUPILOT_COPTER)}
# an autopilot name alone means its rover (what the rover-only releases called a flavour)
FLAVOURS = {**KINDS, "px4": PX4, "ardupilot": ARDUPILOT}
BY_AUTOPILOT_ID = {PX4.autopilot_id: PX4, ARDUPILOT.autopilot_id: ARDUPILOT}


def rover_top_speed(speed_m_s: float, turn_rate_rad_s: float, track_m: float) -> float:
    """m/s, rounded up to 0.01: the wheel speed a differential rover of this wheel track
    needs to drive speed_m_s while turning at turn_rate_rad_s (what its PX4 RO_MAX_THR_SPEED,
    the speed at full throttle, must be at least: Flavour.speed_limit)."""
    return math.ceil((speed_m_s + abs(turn_rate_rad_s) * track_m / 2.0) * 100.0 - 1e-9) / 100.0


def param_text(params: dict[str, float]) -> str:
    """Parameters as read back, for a log line or a preflight row: "NAME value, ...", or
    that none was (the autopilot did not report them: its defaults are assumed)."""
    return ", ".join(f"{k} {v:g}" for k, v in sorted(params.items())) or "none read: defaults"


def vehicle_class(mav_type: int) -> str | None:
    """rover or copter for a HEARTBEAT.type we drive, None for any other airframe."""
    if mav_type in ROVER_TYPES:
        return "rover"
    return "copter" if mav_type in COPTER_TYPES else None


def detect(autopilot_id: int, mav_type: int) -> Flavour | None:
    """The kind a HEARTBEAT describes (autopilot + type), None if we do not drive it."""
    auto = BY_AUTOPILOT_ID.get(autopilot_id)
    cls = vehicle_class(mav_type)
    if auto is None or cls is None:
        return None
    return KINDS[f"{auto.name}-{cls}"]


def flavour(name: str) -> Flavour:
    """A kind by name (px4-copter, ...); a bare autopilot name means its rover."""
    try:
        return FLAVOURS[name]
    except KeyError:
        raise ValueError(f"unknown vehicle kind {name!r}; use one of "
                         f"{', '.join(FLAVOURS)}") from None
