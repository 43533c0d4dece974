"""The ``VehicleLink`` port and the plain data that crosses it (planar ENU, SI)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from swarm.vehicle.flavours import Flavour

STATUSTEXT_KEPT = 100  # the autopilot STATUSTEXT lines a link keeps (the newest)


@dataclass(frozen=True)
class VehicleState:
    """Latest own-vehicle state, converted from MAVLink at the adapter."""

    t_s: float  # local monotonic time of the newest telemetry
    x_m: float  # east of home
    y_m: float  # north of home
    heading_rad: float  # counter-clockwise from east, (-pi, pi]
    vx_m_s: float  # east
    vy_m_s: float  # north
    armed: bool
    mode: str
    link_ok: bool  # a heartbeat from the autopilot within the last 3 s
    heartbeat_age_s: float
    guided: bool = False  # in the mode the agent drives in (PX4 OFFBOARD, ArduPilot GUIDED)
    z_m: float = 0.0  # height above home, up
    vz_m_s: float = 0.0  # climb rate, up
    landed: bool = True  # on the ground (EXTENDED_SYS_STATE; rovers always)
    battery_pct: float = math.nan  # SYS_STATUS battery_remaining (NaN: not reported)
    fix_type: int = -1  # GPS_RAW_INT fix type (swarm.gnss.FIX_*; -1: not reported)
    h_acc_m: float = math.nan  # GPS_RAW_INT h_acc: the receiver's horizontal accuracy, m
    satellites: int = -1
    battery_v: float = math.nan  # SYS_STATUS voltage_battery, V (NaN: not reported)
    link_loss_pct: float = math.nan  # MAVLink sequence gaps on the autopilot link, percent
    # SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK: the autopilot would arm in its current mode
    # (None: not reported yet)
    prearm_ok: bool | None = None


class VehicleLink(Protocol):
    """What the onboard agent and preflight need of an autopilot, whatever the backend.

    ``flavour`` is the vehicle kind's table (None until its first heartbeat); every wait is
    bounded by its timeout and a refusal or timeout raises ``LinkError``. ``disarm`` refuses
    a copter in the air itself, before asking the autopilot.
    """

    flavour: Flavour | None
    watchdog_s: float  # the last setpoint is streamed this long without a new one, s

    def connect(self, timeout_s: float = 10.0,
                wait_fix: Callable[[str], bool] | None = None) -> None: ...
    def state(self) -> VehicleState | None: ...
    def wait_state(self, seen: int, timeout_s: float) -> int: ...
    def arm(self, timeout_s: float = 3.0) -> None: ...
    def disarm(self, timeout_s: float = 3.0) -> None: ...
    def start_guided(self, timeout_s: float = 5.0) -> None: ...
    def send_setpoint(self, v_m_s: float, w_rad_s: float, vz_m_s: float = 0.0) -> None: ...
    def takeoff(self, altitude_m: float, timeout_s: float = 5.0) -> None: ...
    def land(self, timeout_s: float = 3.0) -> None: ...
    def return_to_launch(self, timeout_s: float = 3.0) -> None: ...
    def stop_stream(self) -> None: ...
    def hold(self, timeout_s: float = 3.0) -> None: ...
    def read_params(self, names: list[str], timeout_s: float = 3.0) -> dict[str, float]: ...
    def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> None: ...
    def ekf_origin(self, timeout_s: float = 2.0) -> tuple[float, float, float] | None: ...
    def upload_fence(self, vertices_deg, timeout_s: float = 10.0) -> None: ...
    def download_fence(self, timeout_s: float = 10.0) -> list[tuple[float, float]]: ...
    def close(self) -> None: ...
