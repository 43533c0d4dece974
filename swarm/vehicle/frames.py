"""Angles, frames and units: the one place where planar ENU meets NED and MAVLink integers.

Inside ``swarm`` everything is planar ENU: x east, y north (metres), heading theta
counter-clockwise from east (radians), turn rate omega positive counter-clockwise (rad/s).
NED, yaw clockwise from north, degrees, centi-degrees, degE7 and cm/s exist only at the
MAVLink boundary and are converted here.
"""

from __future__ import annotations

import math
import struct

from swarm.core.geometry import wrap_angle

# WGS-84 <-> the site plane: one implementation (swarm.geodesy), re-exported for the boundary
from swarm.geodesy import (  # noqa: F401
    Datum,
    EnuToGeodetic,
    enu_to_geodetic,
    geodetic_to_enu,
    geodetic_to_ned,
)


def heading_to_yaw(theta_rad: float) -> float:
    """ENU heading (CCW from east, rad) -> NED yaw (CW from north, rad), wrapped to (-pi, pi]."""
    return wrap_angle(math.pi / 2.0 - theta_rad)


def yaw_to_quaternion(yaw_rad: float) -> tuple[float, float, float, float]:
    """NED yaw (rad), level -> the body-to-NED attitude quaternion (w, x, y, z) of MAVLink's
    ATTITUDE_QUATERNION and ODOMETRY."""
    return math.cos(yaw_rad / 2.0), 0.0, 0.0, math.sin(yaw_rad / 2.0)


def yaw_to_heading(yaw_rad: float) -> float:
    """NED yaw (CW from north, rad) -> ENU heading (CCW from east, rad), wrapped to (-pi, pi]."""
    return wrap_angle(math.pi / 2.0 - yaw_rad)


def turn_rate_to_yaw_rate(omega_rad_s: float) -> float:
    """ENU turn rate (CCW positive) -> NED yaw rate (CW positive), rad/s."""
    return -omega_rad_s


def yaw_rate_to_turn_rate(yaw_rate_rad_s: float) -> float:
    """NED yaw rate (CW positive) -> ENU turn rate (CCW positive), rad/s."""
    return -yaw_rate_rad_s


def enu_to_ned(x_east_m: float, y_north_m: float,
               z_up_m: float = 0.0) -> tuple[float, float, float]:
    """ENU position or velocity -> NED (north, east, down)."""
    return y_north_m, x_east_m, -z_up_m


def ned_to_enu(n_m: float, e_m: float, d_m: float = 0.0) -> tuple[float, float, float]:
    """NED position or velocity -> ENU (east, north, up)."""
    return e_m, n_m, -d_m


def yaw_to_cdeg(yaw_rad: float) -> int:
    """NED yaw (rad) -> GLOBAL_POSITION_INT.hdg in centi-degrees, 0..35999."""
    return int(round(math.degrees(yaw_rad) % 360.0 * 100.0)) % 36000


def cdeg_to_yaw(hdg_cdeg: int) -> float:
    """GLOBAL_POSITION_INT.hdg (cdeg, 0..35999) -> NED yaw (rad) in (-pi, pi]; NaN for 65535."""
    if hdg_cdeg == 65535:
        return math.nan
    return wrap_angle(math.radians(hdg_cdeg / 100.0))


def mps_to_cmps(v_m_s: float) -> int:
    """m/s -> cm/s as the int16 MAVLink uses, saturated to the int16 range."""
    return int(max(-32768, min(32767, round(v_m_s * 100.0))))


def cmps_to_mps(v_cm_s: int) -> float:
    """cm/s -> m/s."""
    return v_cm_s / 100.0


def deg_to_e7(deg: float) -> int:
    """Degrees -> degE7 integer (MAVLink lat/lon)."""
    return int(round(deg * 1e7))


def e7_to_deg(e7: int) -> float:
    """degE7 integer -> degrees."""
    return e7 / 1e7


def no_position(lat: float, lon: float) -> bool:
    """Latitude and longitude both 0 (degE7 or degrees): no position yet, never a site. ArduPilot
    sends the zero Location it caches before its first fix (GCS.h global_position_current_loc;
    Location::is_zero); FOLLOW_TARGET and GLOBAL_POSITION_INT senders use it for "unknown"."""
    return lat == 0 and lon == 0


_PARAM_CODE = {1: "B", 2: "b", 3: "H", 4: "h", 5: "I", 6: "i"}  # MAV_PARAM_TYPE -> struct


def param_to_wire(value: float, param_type: int, bytewise: bool) -> float:
    """A parameter value -> PARAM_VALUE/PARAM_SET's float field: REAL32 as is; integers
    bytewise (PX4: the integer's little-endian bytes memcpy'd into the float, zero-padded) or
    as a numeric cast (ArduPilot)."""
    code = _PARAM_CODE.get(param_type)
    if code is None or not bytewise:
        return float(value)
    return struct.unpack("<f", struct.pack("<" + code, int(value)).ljust(4, b"\0"))[0]


def param_from_wire(raw: float, param_type: int, bytewise: bool) -> float:
    """The inverse of ``param_to_wire``: the parameter's value from the float field."""
    code = _PARAM_CODE.get(param_type)
    if code is None or not bytewise:
        return float(raw)
    size = struct.calcsize(code)
    return float(struct.unpack("<" + code, struct.pack("<f", raw)[:size])[0])


BEARING_SPEED_M_S = 0.01  # the least speed that still carries a bearing (a turn on the spot)


HEADING_LEAD_MAX_S = 0.2  # a heading sample older than this is not carried further


def rover_velocity_ned(v_m_s: float, w_rad_s: float, heading_rad: float, yaw_p: float,
                       heading_rate_rad_s: float = 0.0,
                       heading_age_s: float = 0.0) -> tuple[float, float]:
    """(v, w) for a rover that steers along its velocity vector with a proportional yaw
    controller of gain yaw_p (1/s): speed v along the bearing heading + w / yaw_p, so that the
    controller's yaw rate yaw_p * (bearing - heading) is w. The heading is the sample's
    carried forward at its measured turn rate over its age (at most HEADING_LEAD_MAX_S): the
    rover compares the bearing with its heading of now, and a sample one 20 Hz period old
    would slow the turn by yaw_p x 50 ms (25 % at PX4's SIH rover's RO_YAW_P 5). A turn on
    the spot (v = 0, w != 0) has no velocity direction: it is sent at BEARING_SPEED_M_S, which
    a differential rover turns toward on the spot. Returns (north, east) m/s."""
    if abs(v_m_s) < BEARING_SPEED_M_S and w_rad_s != 0.0:
        v_m_s = BEARING_SPEED_M_S
    lead = min(max(heading_age_s, 0.0), HEADING_LEAD_MAX_S) * heading_rate_rad_s
    bearing = heading_rad + lead + w_rad_s / yaw_p
    n, e, _ = enu_to_ned(v_m_s * math.cos(bearing), v_m_s * math.sin(bearing))
    return n, e


def m_to_mm(x_m: float) -> int:
    """Metres -> the uint32 millimetres of GPS_RAW_INT.h_acc (saturated; 0 = unknown)."""
    return int(max(1, min(0xFFFFFFFE, round(x_m * 1000.0))))


def mm_to_m(x_mm: int) -> float:
    """GPS_RAW_INT.h_acc (mm) -> metres; NaN for 0, the field's 'unknown' (or a MAVLink 1
    message without the extension)."""
    return math.nan if not x_mm else x_mm / 1000.0


def dop_to_wire(dop: float) -> int:
    """HDOP -> GPS_RAW_INT.eph (dimensionless x 100, UINT16_MAX = unknown)."""
    return int(max(0, min(65534, round(dop * 100.0))))


def dop_from_wire(eph: int) -> float:
    """GPS_RAW_INT.eph -> HDOP; NaN for UINT16_MAX (unknown)."""
    return math.nan if eph == 65535 else eph / 100.0


MAV_SYS_STATUS_PREARM_CHECK = 0x10000000  # SYS_STATUS onboard_control_sensors_* bit


def prearm_ok(present: int, enabled: int, health: int) -> bool | None:
    """SYS_STATUS's pre-arm check: True when the autopilot would arm in its current mode (the
    check disabled counts as passing: ArduPilot with ARMING_CHECK 0 leaves it present, not
    enabled), None when it is not reported."""
    bit = MAV_SYS_STATUS_PREARM_CHECK
    if not present & bit:
        return None
    return not enabled & bit or bool(health & bit)
