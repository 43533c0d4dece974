"""Unicycle with speed, turn-rate and acceleration limits and a first-order response lag, plus
a vertical axis for copters (climb rate lagged and limited, the ground at z = 0) (pure)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarm.core.geometry import arc_step


@dataclass(frozen=True)
class Limits:
    max_speed_m_s: float = 3.0
    max_turn_rate_rad_s: float = math.radians(90.0)
    max_accel_m_s2: float = 3.0
    max_turn_accel_rad_s2: float = math.radians(360.0)
    lag_s: float = 0.1  # first-order time constant of speed and turn rate
    max_climb_m_s: float = 3.0  # up and down
    max_vert_accel_m_s2: float = 4.0
    max_decel_m_s2: float | None = None  # slowing down (None: max_accel_m_s2)
    max_turn_decel_rad_s2: float | None = None  # turning less (None: max_turn_accel_rad_s2)


@dataclass(frozen=True)
class State:
    x_m: float  # east
    y_m: float  # north
    theta_rad: float  # counter-clockwise from east
    v_m_s: float  # forward speed
    w_rad_s: float  # turn rate, counter-clockwise positive
    z_m: float = 0.0  # height above home, up
    vz_m_s: float = 0.0  # climb rate, up


def _approach(x: float, target: float, dt: float, lag: float, rate_limit: float,
             slowing_limit: float | None = None) -> float:
    """x after dt toward target: the lag, then at most rate_limit per second (slowing_limit
    while the magnitude drops, where given)."""
    desired = (target - x) * (1.0 - math.exp(-dt / lag)) if lag > 0 else target - x
    if slowing_limit is not None and abs(target) < abs(x):
        rate_limit = slowing_limit
    return x + max(-rate_limit * dt, min(rate_limit * dt, desired))


def step(s: State, v_cmd: float, w_cmd: float, dt: float, lim: Limits,
         vz_cmd: float = 0.0) -> State:
    """Advance by dt (s): lagged, rate-limited (v, w, vz) toward the clamped command, exact arc;
    the ground stops a descent."""
    v_c = max(-lim.max_speed_m_s, min(lim.max_speed_m_s, v_cmd))
    w_c = max(-lim.max_turn_rate_rad_s, min(lim.max_turn_rate_rad_s, w_cmd))
    vz_c = max(-lim.max_climb_m_s, min(lim.max_climb_m_s, vz_cmd))
    v = _approach(s.v_m_s, v_c, dt, lim.lag_s, lim.max_accel_m_s2, lim.max_decel_m_s2)
    w = _approach(s.w_rad_s, w_c, dt, lim.lag_s, lim.max_turn_accel_rad_s2,
                  lim.max_turn_decel_rad_s2)
    vz = _approach(s.vz_m_s, vz_c, dt, lim.lag_s, lim.max_vert_accel_m_s2)
    x, y, th = arc_step(s.x_m, s.y_m, s.theta_rad, v, w, dt)
    z = s.z_m + vz * dt
    if z <= 0.0:
        z, vz = 0.0, max(0.0, vz)
    return State(x, y, th, v, w, z, vz)
