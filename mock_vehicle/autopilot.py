"""The flavour state machine: arming, modes, guided/offboard setpoints and their failsafes.

No I/O: ``endpoint`` feeds it decoded commands with the current time and sends what it returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from swarm.vehicle import flavours as fl

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3


@dataclass
class Autopilot:
    flavour: fl.Flavour
    params: dict[str, float] = field(default_factory=dict)
    armed: bool = False
    mode: str = ""
    v_cmd: float = 0.0  # m/s forward
    w_cmd: float = 0.0  # rad/s counter-clockwise (ENU)
    last_setpoint_t: float = -math.inf
    bearing_cmd: float | None = None  # PX4 rover: steer along this ENU heading (rad)
    events: list[str] = field(default_factory=list)  # STATUSTEXTs to send
    changed: bool = False  # mode or arming changed: send an extra heartbeat
    failsafe_active: bool = False

    def __post_init__(self) -> None:
        merged = dict(self.flavour.default_params)
        merged.update(self.params)
        self.params = merged
        self.mode = self.mode or self.flavour.initial_mode

    @property
    def custom_mode(self) -> int:
        return self.flavour.modes[self.mode]

    @property
    def setpoint_timeout_s(self) -> float:
        return float(self.params.get(self.flavour.setpoint_timeout_param,
                                     self.flavour.setpoint_timeout_s))

    def _say(self, text: str) -> None:
        self.events.append(text)

    # ------------------------------------------------------------------ commands
    def arm(self, arm: bool) -> int:
        if self.armed != arm:
            self.armed = arm
            self.changed = True
            self._say("Armed" if arm else "Disarmed")
            if not arm:
                self.v_cmd = self.w_cmd = 0.0
        return MAV_RESULT_ACCEPTED

    def set_mode(self, p2: float, p3: float, now: float) -> int:
        mode = self.flavour.mode_from_params(p2, p3)
        if mode is None:
            return MAV_RESULT_UNSUPPORTED
        streaming = now - self.last_setpoint_t <= self.setpoint_timeout_s
        if mode == self.flavour.guided_mode and self.flavour.needs_prestream and not streaming:
            self._say("Offboard mode rejected: no setpoint stream")
            return MAV_RESULT_TEMPORARILY_REJECTED
        if mode != self.mode:
            self.mode = mode
            self.changed = True
            self.failsafe_active = False
            if mode != self.flavour.guided_mode:
                self.v_cmd = self.w_cmd = 0.0
        return MAV_RESULT_ACCEPTED

    def pilot_takeover(self) -> None:
        """The pilot's RC mode switch: the flavour's manual mode, sticks centred (stop)."""
        self.mode = self.flavour.pilot_mode
        self.changed = True
        self.failsafe_active = False
        self.v_cmd = self.w_cmd = 0.0

    def setpoint(self, v: float, w: float, now: float, bearing: float | None = None) -> None:
        """A (forward speed, ENU turn rate) setpoint arrived, or (speed, bearing) for a rover
        that steers by velocity; it drives only in the guided mode."""
        self.last_setpoint_t = now
        if self.mode == self.flavour.guided_mode:
            self.v_cmd, self.w_cmd, self.bearing_cmd = v, w, bearing
            if self.failsafe_active:
                self.failsafe_active = False

    # ------------------------------------------------------------------ time
    def tick(self, now: float, heading: float = 0.0) -> tuple[float, float]:
        """Failsafes, then the (v, w) the vehicle should follow now (heading: ENU rad, for a
        rover steering toward a bearing with its proportional yaw controller)."""
        guided = self.mode == self.flavour.guided_mode
        if guided and now - self.last_setpoint_t > self.setpoint_timeout_s:
            if self.flavour.failsafe_changes_mode:
                self.mode = self.flavour.hold_mode
                self.changed = True
                self._say(f"Failsafe: offboard setpoints lost for {self.setpoint_timeout_s:g} s, "
                          f"switching to {self.mode}")
                self.v_cmd = self.w_cmd = 0.0
            elif not self.failsafe_active:
                self.failsafe_active = True
                self._say(f"target not received last {self.setpoint_timeout_s:.1f} secs, "
                          f"stopping")
                self.v_cmd = self.w_cmd = 0.0
                self.bearing_cmd = None
        if not (self.armed and self.mode == self.flavour.guided_mode) or self.failsafe_active:
            return 0.0, 0.0
        if self.bearing_cmd is not None:
            err = math.atan2(math.sin(self.bearing_cmd - heading),
                             math.cos(self.bearing_cmd - heading))
            return self.v_cmd, float(self.params.get("RO_YAW_P", self.flavour.rover_yaw_p)) * err
        return self.v_cmd, self.w_cmd
