"""PX4 and ArduPilot as data: autopilot ids, mode encodings, setpoint masks, timeouts.

Values read from the MAVSDK, PX4 and ArduPilot sources (docs/vehicle.md cites them). The mock
vehicle and the vehicle link both read these tables; nothing else branches on the flavour.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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


@dataclass(frozen=True)
class Flavour:
    """What differs between autopilots, as data."""

    name: str
    autopilot_id: int
    modes: dict[str, int] = field(default_factory=dict)  # name -> custom_mode
    guided_mode: str = ""  # the mode the companion drives in
    hold_mode: str = ""
    initial_mode: str = ""
    setpoint_timeout_param: str = ""
    setpoint_timeout_s: float = 1.0
    failsafe_changes_mode: bool = True  # PX4: -> HOLD; ArduPilot: stop, stay in GUIDED
    needs_prestream: bool = True  # refuse the guided mode unless setpoints are streaming
    default_params: dict[str, float] = field(default_factory=dict)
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
    setpoint_frames: tuple[int, ...] = SETPOINT_FRAMES  # SET_POSITION_TARGET_LOCAL_NED frames
    # PX4 differential/Ackermann rovers ignore yaw and yaw rate in offboard and steer along the
    # velocity vector (PX4 user guide, offboard mode, "MAVLink Offboard Control: Rover")
    rover_steers_by_velocity: bool = False
    rover_yaw_p: float = 2.0  # 1/s: the rover's proportional yaw controller (PX4 RO_YAW_P)

    def steers_by_velocity(self, mav_type: int) -> bool:
        """Whether a vehicle of this MAV_TYPE takes a velocity vector instead of a yaw rate."""
        return self.rover_steers_by_velocity and mav_type in ROVER_TYPES

    def mode_class(self, mode: str) -> str:
        """Whose mode it is: guided (ours), pilot (a manual mode on the RC switch), failsafe
        (an automatic mode the autopilot enters by itself: hold, return, land), or unknown."""
        if mode == self.guided_mode:
            return "guided"
        if mode in self.pilot_modes:
            return "pilot"
        return "failsafe" if mode in self.failsafe_modes else "unknown"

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


PX4 = Flavour(
    name="px4",
    autopilot_id=MAV_AUTOPILOT_PX4,
    modes={"MANUAL": _px4(1), "ALTCTL": _px4(2), "POSCTL": _px4(3), "HOLD": _px4(4, 3),
           "MISSION": _px4(4, 4), "RTL": _px4(4, 5), "LAND": _px4(4, 6), "OFFBOARD": _px4(6),
           "STABILIZED": _px4(7)},
    guided_mode="OFFBOARD",
    hold_mode="HOLD",
    initial_mode="HOLD",
    setpoint_timeout_param="COM_OF_LOSS_T",
    setpoint_timeout_s=1.0,
    failsafe_changes_mode=True,
    needs_prestream=True,
    default_params={"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5.0, "MAV_SYS_ID": 1.0,
                    "GND_SPEED_MAX": 3.0, "COM_RCL_EXCEPT": 4.0, "COM_RC_IN_MODE": 0.0,
                    "MAV_FWDEXTSP": 1.0, "RO_YAW_P": 2.0},
    # PX4 parameter definitions: COM_OBL_RC_ACT and MAV_SYS_ID are INT32, the others FLOAT;
    # src/modules/mavlink/mavlink_parameters.cpp send_param() copies the value's bytes
    param_types={"COM_OBL_RC_ACT": PARAM_INT32, "MAV_SYS_ID": PARAM_INT32,
                 "COM_RCL_EXCEPT": PARAM_INT32, "COM_RC_IN_MODE": PARAM_INT32,
                 "MAV_FWDEXTSP": PARAM_INT32},
    param_bytewise=True,
    pilot_modes=("MANUAL", "ALTCTL", "POSCTL", "STABILIZED"),
    failsafe_modes=("HOLD", "RTL", "LAND"),
    pilot_mode="POSCTL",
    # mavlink_receiver.cpp: any other frame is "SET_POSITION_TARGET_LOCAL_NED coordinate frame
    # %d unsupported" (mavlink_log_critical) and dropped
    setpoint_frames=(MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED),
    rover_steers_by_velocity=True,
    capabilities=(CAP_MISSION_INT | CAP_COMMAND_INT | CAP_PARAM_ENCODE_BYTEWISE
                  | CAP_SET_ATTITUDE_TARGET | CAP_SET_POSITION_TARGET_LOCAL_NED | CAP_MAVLINK2
                  | CAP_MISSION_FENCE | CAP_MISSION_RALLY),
)

ARDUPILOT = Flavour(
    name="ardupilot",
    autopilot_id=MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes={"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6,
           "SIMPLE": 7, "AUTO": 10, "RTL": 11, "SMART_RTL": 12, "GUIDED": 15},
    guided_mode="GUIDED",
    hold_mode="HOLD",
    initial_mode="HOLD",
    setpoint_timeout_param="GUID_TIMEOUT",
    setpoint_timeout_s=3.0,
    failsafe_changes_mode=False,
    needs_prestream=False,
    default_params={"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0.0, "SYSID_THISMAV": 1.0,
                    "CRUISE_SPEED": 3.0, "WP_SPEED": 3.0},
    # AP_Param types (Rover/Parameters.cpp: FS_GCS_ENABLE AP_Int8, SYSID_THISMAV AP_Int16);
    # libraries/GCS_MAVLink/GCS_Param.cpp sends cast_to_float(): a numeric cast
    param_types={"FS_GCS_ENABLE": PARAM_INT8, "SYSID_THISMAV": PARAM_INT16},
    param_bytewise=False,
    pilot_modes=("MANUAL", "ACRO", "STEERING"),
    failsafe_modes=("HOLD", "RTL", "SMART_RTL"),
    pilot_mode="MANUAL",
    streams_by_default=False,
    capabilities=(CAP_MISSION_FLOAT | CAP_PARAM_FLOAT | CAP_MISSION_INT | CAP_COMMAND_INT
                  | CAP_SET_ATTITUDE_TARGET | CAP_SET_POSITION_TARGET_LOCAL_NED | CAP_MAVLINK2
                  | CAP_MISSION_FENCE | CAP_MISSION_RALLY | CAP_FTP | CAP_PARAM_ENCODE_C_CAST),
)

FLAVOURS = {"px4": PX4, "ardupilot": ARDUPILOT}
BY_AUTOPILOT_ID = {PX4.autopilot_id: PX4, ARDUPILOT.autopilot_id: ARDUPILOT}


def flavour(name: str) -> Flavour:
    try:
        return FLAVOURS[name]
    except KeyError:
        raise ValueError(f"unknown autopilot flavour {name!r}; use one of "
                         f"{', '.join(FLAVOURS)}") from None
