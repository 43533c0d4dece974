"""The autopilot state machine of one vehicle kind: arming, modes, takeoff, land, return,
guided/offboard setpoints and the failsafes (setpoint loss, battery), as PX4 and ArduPilot do.

No I/O: ``endpoint`` feeds it decoded commands with the current time and sends what it returns.
Every rule is cited in docs/vehicle.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from swarm.vehicle import flavours as fl

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

LANDED_Z_M = 0.05  # at or below this height (m) with no climb commanded: on the ground
HOME_REACHED_M = 1.0  # return: descend once this close to home (horizontally)
BATTERY_CELLS = 3  # the mock's pack: 3S, 9.9 V empty .. 12.6 V full
# ArduPilot BATT_FS_LOW_ACT (AP_BattMonitor_Params.cpp; Copter and Rover differ)
# the geofence breach action by parameter value: PX4 GF_ACTION (navigator/geofence_params.c),
# ArduPilot FENCE_ACTION (libraries/AC_Fence/AC_Fence.cpp, Copter and Rover values differ);
# None = report only, "DISARM" = flight termination
PX4_FENCE_ACTIONS = {0: None, 1: None, 2: "hold", 3: "rtl", 4: "DISARM", 5: "land"}
# PX4 COM_OBL_RC_ACT, the setpoint-loss action (commander_params.c; failsafe/failsafe.cpp
# fromOffboardLossActParam): 0 Position (the firmware default), 1 Altitude, 2 Stabilized,
# 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm. The mock has an RC transmitter with its
# sticks centred, so the pilot modes can run (without RC, checkModeFallback would go on
# from them to Return)
PX4_OFFBOARD_LOSS_ACTIONS = {0: "POSCTL", 1: "ALTCTL", 2: "STABILIZED", 3: "rtl", 4: "land",
                             5: "hold", 6: "DISARM", 7: "DISARM"}
# PX4 NAV_RCL_ACT, the RC-loss action (commander_params.c, default 2; failsafe.cpp
# fromNavDllOrRclActParam): 0 none, 1 Hold (cleared when RC is back), 2 Return, 3 Land (both
# kept until a mode change or disarm), 5 Terminate, 6 Disarm; COM_RCL_EXCEPT bits: the modes in
# which RC loss is ignored (checkStateAndMode)
PX4_RC_LOSS_ACTIONS = {0: None, 1: "hold", 2: "rtl", 3: "land", 5: "DISARM", 6: "DISARM"}
PX4_RCL_EXCEPT_BITS = {"MISSION": 1, "HOLD": 2, "TAKEOFF": 2, "OFFBOARD": 4}
# ArduPilot's radio failsafe: RC gone RC_FS_TIMEOUT (1 s; RC_Channels_VarInfo.h, read by Copter
# radio.cpp read_radio and Rover radio.cpp radio_failsafe_check; older releases: a fixed 0.5 s,
# FS_RADIO_TIMEOUT_MS) with FS_THR_ENABLE set. Copter acts at once by FS_THR_ENABLE
# (events.cpp failsafe_radio_on_event, do_failsafe_action: 1, 2 RTL, 3 LAND, 4, 5 SmartRTL,
# 6 RTL without a DO_LAND_START mission, 7 BRAKE, any other LAND), unless FS_OPTIONS excepts
# the mode (bit 0 AUTO, bit 2 GUIDED, bit 3 a landing); Rover after FS_TIMEOUT more by
# FS_ACTION (failsafe.cpp failsafe_trigger: 0 nothing, 1 RTL, 2 HOLD, 3, 4 SmartRTL,
# 5 disarm, 6 LOITER), never in RTL, in HOLD only with FS_OPTIONS bit 0
ARDUPILOT_RADIO_ACTIONS = {"copter": {0: None, 1: "RTL", 2: "RTL", 3: "LAND", 4: "SMART_RTL",
                                      5: "SMART_RTL", 6: "RTL", 7: "BRAKE"},
                           "rover": {0: None, 1: "RTL", 2: "HOLD", 3: "SMART_RTL",
                                     4: "SMART_RTL", 5: "DISARM", 6: "LOITER"}}
ARDUPILOT_FS_CONTINUE = {"AUTO": 1, "GUIDED": 4, "LAND": 8}  # Copter FS_OPTIONS bits
ARDUPILOT_FENCE_ACTIONS = {"copter": {0: None, 1: "RTL", 2: "LAND", 3: "RTL", 4: "BRAKE",
                                      5: "LAND"},
                           "rover": {0: None, 1: "RTL", 2: "HOLD", 3: "RTL", 4: "HOLD",
                                     5: "DISARM", 6: "LOITER"}}
FENCE_POLYGON, FENCE_CIRCLE, FENCE_ALT_MAX = 4, 2, 1  # ArduPilot FENCE_TYPE bits
# the modes that need a position estimate to arm in, before the first fix: PX4 (multicopter and
# rover) ModeUtil/mode_requirements.cpp (POSCTL and TAKEOFF local, HOLD = AUTO_LOITER and
# MISSION global and local; RTL and LAND prevent arming at all: not modelled); ArduPilot
# Mode::requires_position (Rover) and requires_GPS (Copter), checked by AP_Arming_Rover and
# AP_Arming_Copter gps_checks
ARM_NEEDS_POSITION = {
    "px4": ("POSCTL", "HOLD", "TAKEOFF", "MISSION"),
    "ardupilot-rover": ("AUTO", "GUIDED", "LOITER", "FOLLOW", "RTL", "SMART_RTL"),
    "ardupilot-copter": ("AUTO", "GUIDED", "LOITER", "RTL", "CIRCLE", "DRIFT", "POSHOLD",
                         "BRAKE", "THROW", "SMART_RTL", "FOLLOW"),
}
ARDUPILOT_BATT_ACTIONS = {"copter": {1: "LAND", 2: "RTL", 3: "RTL", 4: "LAND", 7: "LAND"},
                          "rover": {1: "RTL", 2: "HOLD", 3: "RTL", 4: "HOLD"}}


@dataclass(frozen=True)
class Command:
    """What the vehicle should follow now: (v, w) forward speed and ENU turn rate, vz climb."""

    v: float = 0.0
    w: float = 0.0
    vz: float = 0.0


@dataclass
class Autopilot:
    flavour: fl.Flavour
    params: dict[str, float] = field(default_factory=dict)
    home_alt_m: float = 0.0  # AMSL of home (PX4's takeoff altitude is AMSL)
    battery_drain_per_s: float = 0.0  # fraction of the pack per armed second
    armed: bool = False
    mode: str = ""
    v_cmd: float = 0.0  # m/s forward
    w_cmd: float = 0.0  # rad/s counter-clockwise (ENU)
    vz_cmd: float = 0.0  # m/s up
    last_setpoint_t: float = -math.inf
    bearing_cmd: float | None = None  # PX4 rover: steer along this ENU heading (rad)
    bearing_slewed: float | None = None  # ... the yaw setpoint its controller acts on (rad)
    events: list[str] = field(default_factory=list)  # STATUSTEXTs to send
    mode_changed: bool = False  # the mode changed (ArduPilot announces it with a heartbeat)
    failsafe_active: bool = False
    # PX4: the setpoint-loss hold is a mode *fallback* (failsafe/failsafe.cpp checkModeFallback,
    # cleared when its condition clears: framework.h ClearCondition::WhenConditionClears); the
    # user's mode stays OFFBOARD and the next setpoint brings the vehicle back to it, unless
    # somebody changed the mode (or the arming) meanwhile
    offboard_fallback: bool = False
    landed: bool = True
    takeoff_alt_m: float | None = None  # climbing to this height (m above home)
    ground_since: float = 0.0  # armed and on the ground since (auto-disarm clock)
    home_xy: tuple[float, float] = (0.0, 0.0)  # where it armed (both autopilots set home there)
    battery: float = 1.0  # remaining fraction
    battery_failsafe: str = ""  # the mode the battery failsafe chose ('' = not triggered)
    flew: bool = False  # left the ground since arming (PX4: COM_DISARM_LAND, not _PRFLT)
    rtl_cruise: bool = False  # return: at the return altitude, flying home
    # ArduPilot's GUID_TIMEOUT guards velocity targets only: entering GUIDED holds position
    # until the first one (Rover and Copter mode_guided.cpp); PX4 needs the stream to enter
    guided_target: bool = False
    fence_xy: tuple[tuple[float, float], ...] = ()  # the uploaded inclusion polygon, ENU m
    fence_breach: str = ""  # what the vehicle breaches now ('' inside every fence)
    fence_due: float = 0.0  # s: the next geofence check (Flavour.fence_check_period_s)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the newest x, y, z (m, for arming)
    position_ok: bool = True  # the estimator has a position (False before the first fix)
    # PX4 RC (the mock's transmitter, sticks centred): when its signal went ('' = present)
    rc_lost_t: float | None = None
    rc_lost_at_arming: bool = False  # failsafe.cpp: then RC counts as optional until it is back
    rc_failsafe: str = ""  # the RC-loss action taken ('' none), until its clear condition
    rc_delay_until: float | None = None  # holding until then before rc_failsafe's mode
    rc_user_mode: str = ""  # the mode a cleared RC-loss Hold returns to
    rc_taken_over: bool = False  # a mode switch during the RC-loss action: no action again
    rc_ever_seen: bool = True  # a frame from the receiver since power-on (False: --no-rc)
    # ArduPilot AP_Arming::update (1 Hz): failing pre-arm checks said every 30 s while
    # disarmed, the first 30 s after boot (PREARM_DISPLAY_PERIOD)
    prearm_display_due: float = 30.0
    # ArduPilot's radio failsafe: its condition (RC gone RC_FS_TIMEOUT) since (s), whether it acted
    radio_fs_since: float | None = None
    radio_fs_triggered: bool = False

    def __post_init__(self) -> None:
        # the firmware's defaults, then the airframe's (PX4 SITL boots an airframe file), then
        # what the command line set
        merged = {**self.flavour.default_params, **self.flavour.airframe_params}
        merged.update(self.params)
        self.params = merged
        self.mode = self.mode or self.flavour.initial_mode

    @property
    def copter(self) -> bool:
        return self.flavour.is_copter

    @property
    def custom_mode(self) -> int:
        return self.flavour.modes[self.mode]

    @property
    def setpoint_timeout_s(self) -> float:
        return self.flavour.setpoint_timeout(self.params)

    @property
    def landed_state(self) -> int:
        """EXTENDED_SYS_STATE.landed_state."""
        if not self.copter or self.landed:
            return fl.LANDED_ON_GROUND
        if self.takeoff_alt_m is not None:
            return fl.LANDED_TAKEOFF
        if self.mode == self.flavour.land_mode:
            return fl.LANDED_LANDING
        return fl.LANDED_IN_AIR

    def _say(self, text: str) -> None:
        self.events.append(text)

    def _set_mode(self, mode: str) -> None:
        self.offboard_fallback = False  # any mode change is the user's new intended mode
        # ... and is the user's takeover from an RC-loss action (framework.cpp
        # getSelectedAction: a mode switch while it lasts), which then is not taken again
        self.rc_taken_over = bool(self.rc_failsafe) or self.rc_taken_over
        self.rc_failsafe, self.rc_delay_until = "", None
        if mode != self.mode:
            self.mode = mode
            self.mode_changed = True
            self.guided_target = False
        self.failsafe_active = False
        self.takeoff_alt_m = None if mode != self.flavour.takeoff_mode else self.takeoff_alt_m
        if mode != self.flavour.guided_mode:
            self.v_cmd = self.w_cmd = self.vz_cmd = 0.0
            self.bearing_cmd = None

    # ------------------------------------------------------------------ commands
    def arm(self, arm: bool, now: float = 0.0, xy: tuple[float, float] = (0.0, 0.0),
            force: bool = False) -> int:
        if arm == self.armed:
            return MAV_RESULT_ACCEPTED
        if arm and not force:
            result, texts = self.arming_refusal()
            for text in texts:
                self._say(text)
            if result != MAV_RESULT_ACCEPTED:
                return result
        if not arm and self.copter and not self.landed and not force:
            # PX4 Commander.cpp: "Disarming denied: not landed"; ArduCopter
            # AP_Arming_Copter::disarm refuses a GCS disarm unless land_complete
            if self.flavour.name == "px4":
                self._say("Disarming denied: not landed")
                return MAV_RESULT_TEMPORARILY_REJECTED
            return MAV_RESULT_FAILED
        self._set_armed(arm)
        self._say("Armed" if arm else "Disarmed")
        if arm:
            self.ground_since = now
            self.home_xy = xy
        return MAV_RESULT_ACCEPTED

    def arming_refusal(self, arm_checks: bool = True) -> tuple[int, list[str]]:
        """What an arm command would get now, in the current mode: (MAV_RESULT, the texts the
        autopilot says), (ACCEPTED, []) when its checks pass. ``arm_checks`` False: the
        pre-arm checks only (ArduCopter's armable-mode check is an arm check, run only on a
        command)."""
        px4 = self.flavour.name == "px4"
        if px4 and self.fence_violation(*self.pos):
            # PX4 geofenceCheck.cpp (arming check while GF_ACTION != none)
            return MAV_RESULT_DENIED, ["Geofence: approaching or outside geofence"]
        needs_position = not self.position_ok and self.mode in ARM_NEEDS_POSITION[
            "px4" if px4 else self.flavour.kind]
        if px4 and needs_position:
            # PX4 modeCheck.cpp (the mode's failing requirement is an arming check) and
            # Commander::arm
            return MAV_RESULT_TEMPORARILY_REJECTED, [
                "Preflight Fail: No valid global position estimate" if self.mode in
                ("HOLD", "MISSION") else "Preflight Fail: No valid local position estimate",
                "Arming denied: Resolve system health failures first"]
        if not px4:
            # AP_Arming::pre_arm_checks runs every check (and'ed with &, each reporting its
            # own "PreArm: " text): the RC ones, gps_checks (the mode's position), then
            # fence_checks
            failed = [t for t in [self._ardupilot_rc_prearm()] if t] + \
                (["Need Position Estimate"] if needs_position else []) + \
                [t for t in [self._ardupilot_fence_prearm()] if t]
            if failed:
                return MAV_RESULT_FAILED, [f"PreArm: {text}" for text in failed]
        if self.mode in self.flavour.no_arm_modes and (arm_checks or not self.copter or px4):
            # PX4 modeCheck.cpp checkArmingRequirement ("Mode not suitable for arming", an
            # arming check: Commander::arm's refusal); ArduCopter AP_Arming_Copter::arm_checks
            # ("%s mode not armable", an arm check); Rover AP_Arming_Rover::mode_checks (in
            # pre_arm_checks)
            if px4:
                return MAV_RESULT_TEMPORARILY_REJECTED, [
                    "Preflight Fail: Mode not suitable for arming",
                    "Arming denied: Resolve system health failures first"]
            return MAV_RESULT_FAILED, [f"Arm: {self.mode} mode not armable" if self.copter
                                       else "PreArm: Mode not armable"]
        return MAV_RESULT_ACCEPTED, []

    @property
    def prearm_ok(self) -> bool:
        """SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK health: armed, or the checks pass in the
        current mode (PX4 HealthAndArmingChecks/mavlink: can_arm_mode_flags for nav_state;
        ArduPilot GCS_Common.cpp: soft-armed or AP_Notify pre_arm_check, the 1 Hz
        pre_arm_checks)."""
        return self.armed or self.arming_refusal(arm_checks=False)[0] == MAV_RESULT_ACCEPTED

    def _set_armed(self, arm: bool) -> None:
        """Armed or disarmed (a command or a failsafe): PX4's failsafe actions cleared
        (framework.cpp: an arming change clears them), RC's state at arming kept
        (failsafe.cpp updateArmingState); a disarmed vehicle's commands zeroed."""
        self.armed = arm
        self.offboard_fallback = False
        self.rc_failsafe, self.rc_delay_until, self.rc_taken_over = "", None, False
        self.rc_lost_at_arming = self.rc_lost_t is not None
        if not arm:
            self.v_cmd = self.w_cmd = self.vz_cmd = 0.0
            self.takeoff_alt_m = None

    def set_mode(self, p2: float, p3: float, now: float) -> int:
        mode = self.flavour.mode_from_params(p2, p3)
        if mode is None:
            return MAV_RESULT_UNSUPPORTED
        return self.enter(mode, now)

    def enter(self, mode: str, now: float) -> int:
        streaming = now - self.last_setpoint_t <= self.setpoint_timeout_s
        guided = mode == self.flavour.guided_mode
        # PX4 offboardCheck.cpp: velocity setpoints with no valid local velocity (no fix yet)
        # leave the offboard signal unavailable, the same refusal as no stream
        if guided and self.flavour.needs_prestream and not (streaming and self.position_ok):
            self._say("Offboard mode rejected: no setpoint stream")
            return MAV_RESULT_TEMPORARILY_REJECTED
        if guided and not self.flavour.needs_prestream and self.armed and not self.position_ok:
            # ArduPilot checks a mode's position needs only when armed (Rover/mode.cpp
            # Mode::enter, Rover/system.cpp set_mode; ArduCopter mode.cpp mode_change_failed)
            self._say(f"Mode change to {mode} failed: requires position" if self.copter
                      else "Flight mode change failed")
            return MAV_RESULT_FAILED
        self._set_mode(mode)
        return MAV_RESULT_ACCEPTED

    def takeoff(self, param7: float, z: float, now: float) -> int:
        """MAV_CMD_NAV_TAKEOFF, the way each autopilot takes it."""
        if not self.copter:
            return MAV_RESULT_UNSUPPORTED
        if self.flavour.takeoff_amsl:
            # PX4: switch to AUTO.TAKEOFF (Commander.cpp), climb once armed to param7 AMSL or
            # MIS_TAKEOFF_ALT above home (navigator/takeoff.cpp)
            alt = (param7 - self.home_alt_m if math.isfinite(param7)
                   else float(self.params.get("MIS_TAKEOFF_ALT", 2.5)))
            self._set_mode(self.flavour.takeoff_mode)
            self.takeoff_alt_m = max(alt, 0.5)
            return MAV_RESULT_ACCEPTED
        # ArduCopter takeoff.cpp do_user_takeoff: armed, landed, a mode with user takeoff
        # (GUIDED), above the current height; otherwise MAV_RESULT_FAILED
        if not self.armed or not self.landed or self.mode != self.flavour.guided_mode or \
                not math.isfinite(param7) or param7 <= z:
            return MAV_RESULT_FAILED
        self.takeoff_alt_m = float(param7)
        self.landed = False
        self.flew = True
        return MAV_RESULT_ACCEPTED

    def pilot_takeover(self) -> None:
        """The pilot's RC mode switch: the kind's manual/position mode, sticks centred (not
        while the RC signal is lost)."""
        if self.rc_lost_t is None:
            self._set_mode(self.flavour.pilot_mode)

    def set_rc(self, present: bool, now: float) -> None:
        """The RC transmitter's signal comes or goes (fault injection)."""
        if not present and self.rc_lost_t is None:
            self.rc_lost_t = now
        elif present and self.rc_lost_t is not None:
            self.rc_lost_t = None
            self.rc_ever_seen = True
            self.rc_lost_at_arming = self.rc_taken_over = False
            if self.rc_failsafe == "hold":  # Hold clears with its condition: back to the user's
                self._set_mode(self.rc_user_mode or self.flavour.hold_mode)
                self.rc_taken_over = False
                self._say("Manual control regained")

    def _rc_loss(self, now: float) -> None:
        """PX4's RC-loss failsafe (failsafe.cpp checkStateAndMode, framework.cpp): RC gone for
        COM_RC_LOSS_T while armed, not already gone at arming, COM_RC_IN_MODE not 4 and the mode
        not excepted by COM_RCL_EXCEPT: NAV_RCL_ACT, after holding COM_FAIL_ACT_T (the delay
        for Hold, Return, Land; checkFailsafe, getSelectedAction)."""
        p = self.params
        if self.rc_delay_until is not None and now >= self.rc_delay_until:
            act = self.rc_failsafe
            mode = self._px4_mode(act)
            self._set_mode(mode)
            self.rc_failsafe, self.rc_taken_over = act, False
            self._say(f"Failsafe: manual control lost, switching to {mode}")
            return
        lost = (self.rc_lost_t is not None
                and now - self.rc_lost_t > float(p.get("COM_RC_LOSS_T", 0.5)))
        if (not lost or not self.armed or self.rc_failsafe or self.rc_lost_at_arming
                or self.rc_taken_over):
            return
        if int(p.get("COM_RC_IN_MODE", 3)) == 4:
            return
        # the user's intended mode: still OFFBOARD in the setpoint-loss fallback
        intended = self.flavour.guided_mode if self.offboard_fallback else self.mode
        if int(p.get("COM_RCL_EXCEPT", 0)) & PX4_RCL_EXCEPT_BITS.get(intended, 0):
            return
        act = PX4_RC_LOSS_ACTIONS.get(int(p.get("NAV_RCL_ACT", 2)), "rtl")
        if act is None:
            return
        if act == "DISARM":
            self._set_armed(False)
            self._say("Failsafe: manual control lost, disarming")
            return
        delay = float(p.get("COM_FAIL_ACT_T", 5.0))
        self.rc_user_mode = intended
        self._set_mode(self.flavour.hold_mode)
        self.rc_failsafe, self.rc_taken_over = act, False
        if delay > 0.1 and act != "hold":
            self.rc_delay_until = now + delay
            self._say(f"Failsafe activated: entering Hold for {int(delay + 0.5)} seconds")
        elif act != "hold":
            self.rc_delay_until = now  # no delay: the action at the next tick
        else:
            self._say("Failsafe: manual control lost, switching to HOLD")

    def _ardupilot_rc_prearm(self) -> str:
        """ArduPilot's RC pre-arm failure, '' if it passes (ARMING_CHECK's RC bit, on by
        default): "Radio failsafe on" while the radio failsafe is (AP_Arming
        manual_transmitter_checks); ArduCopter with FS_THR_ENABLE set and no receiver ever
        seen: "RC not found" (AP_Arming_Copter rc_throttle_failsafe_checks; a copter that
        never saw RC is in no failsafe while disarmed)."""
        if self.radio_fs_since is not None:
            return "Radio failsafe on"
        if self.copter and not self.rc_ever_seen and int(self.params.get("FS_THR_ENABLE", 1)):
            return "RC not found"
        return ""

    def _radio_failsafe(self, now: float) -> None:
        """ArduPilot's radio failsafe (ARDUPILOT_RADIO_ACTIONS): on when RC is gone
        RC_FS_TIMEOUT and FS_THR_ENABLE is not 0, "Radio Failsafe Cleared" when it is back; the
        mode it chose stays."""
        p = self.params
        on = (self.rc_lost_t is not None
              and now - self.rc_lost_t > float(p.get("RC_FS_TIMEOUT", 1.0))
              and int(p.get("FS_THR_ENABLE", 1)) != 0
              # Copter radio.cpp read_radio: none while disarmed if it never saw a receiver
              and (self.rc_ever_seen or self.armed or not self.copter))
        if not on:
            if self.radio_fs_since is not None and self.radio_fs_triggered:
                self._say("Radio Failsafe Cleared")
            self.radio_fs_since, self.radio_fs_triggered = None, False
            return
        if self.radio_fs_since is None:
            self.radio_fs_since = now
        if self.radio_fs_triggered:
            return
        if self.copter:
            self.radio_fs_triggered = True
            self._copter_radio_failsafe()
            return
        # Rover failsafe_trigger: checked on every loop until it acts once
        if (now - self.radio_fs_since <= float(p.get("FS_TIMEOUT", 1.5))
                or self.mode == self.flavour.rtl_mode
                or (self.mode == self.flavour.hold_mode and not int(p.get("FS_OPTIONS", 0)) & 1)):
            return
        self.radio_fs_triggered = True
        self._say("Radio Failsafe")
        if self.mode == "AUTO" and int(p.get("FS_THR_ENABLE", 1)) == 2:
            self._say("Failsafe - Continuing Auto Mode")
            return
        self._radio_action(ARDUPILOT_RADIO_ACTIONS["rover"].get(int(p.get("FS_ACTION", 2))))

    def _copter_radio_failsafe(self) -> None:
        """ArduCopter failsafe_radio_on_event: disarm on the ground, go on where FS_OPTIONS
        says so, else the FS_THR_ENABLE action."""
        p = self.params
        act = ARDUPILOT_RADIO_ACTIONS["copter"].get(int(p.get("FS_THR_ENABLE", 1)), "LAND")
        options = int(p.get("FS_OPTIONS", 16))
        if self.landed:
            self._say("Radio Failsafe - Disarming")
            act = "DISARM" if self.armed else None
        elif self.mode == self.flavour.land_mode and options & ARDUPILOT_FS_CONTINUE["LAND"]:
            self._say("Radio Failsafe - Continuing Landing")
            act = self.flavour.land_mode
        elif self.mode == "AUTO" and options & ARDUPILOT_FS_CONTINUE["AUTO"]:
            self._say("Radio Failsafe - Continuing Auto")
            act = None
        elif (self.mode == self.flavour.guided_mode
              and options & ARDUPILOT_FS_CONTINUE["GUIDED"]):
            self._say("Radio Failsafe - Continuing Guided Mode")
            act = None
        else:
            self._say("Radio Failsafe")
        self._radio_action(act)

    def _radio_action(self, act: str | None) -> None:
        """A radio failsafe's action: a mode, DISARM, or nothing (None)."""
        if act == "DISARM":
            self._set_armed(False)
            self._say("Disarmed")
        elif act is not None and act != self.mode:
            self._set_mode(act)

    def setpoint(self, v: float, w: float, now: float, bearing: float | None = None,
                 vz: float = 0.0) -> None:
        """A (forward speed, ENU turn rate, climb rate) setpoint arrived, or (speed, bearing)
        for a rover that steers by velocity; it drives only in the guided mode."""
        self.last_setpoint_t = now
        if self.offboard_fallback:  # (any other mode change ended it: _set_mode)
            # PX4: the offboard signal is back at once (Commander's hysteresis delays only its
            # loss, COM_OF_LOSS_T), the fallback clears, the vehicle is in OFFBOARD again
            self._set_mode(self.flavour.guided_mode)
        if self.mode == self.flavour.guided_mode:
            self.v_cmd, self.w_cmd, self.bearing_cmd, self.vz_cmd = v, w, bearing, vz
            self.guided_target = True
            if self.failsafe_active:
                self.failsafe_active = False
            if self.takeoff_alt_m is not None and self.flavour.name == "ardupilot":
                # ArduCopter: a velocity target switches Guided out of its takeoff sub-mode
                self.takeoff_alt_m = None

    # ------------------------------------------------------------------ time
    def tick(self, now: float, heading: float = 0.0, x: float = 0.0, y: float = 0.0,
             z: float = 0.0, dt: float = 0.0) -> Command:
        """Failsafes, then what the vehicle should follow now (heading: ENU rad, for a rover
        steering toward a bearing; x, y, z: ENU m, for takeoff, land and return)."""
        self.pos = (x, y, z)
        self._battery(dt)
        if self.flavour.name == "px4":
            self._rc_loss(now)
        else:
            self._radio_failsafe(now)
            if now >= self.prearm_display_due:
                self.prearm_display_due = now + 30.0
                if not self.armed:
                    for text in self.arming_refusal(arm_checks=False)[1]:
                        self._say(text)
        if now >= self.fence_due:  # at the autopilot's own rate, not every physics step
            self.fence_due = next_due(self.fence_due, self.flavour.fence_check_period_s, now)
            self._fence(x, y, z)
        guided = self.mode == self.flavour.guided_mode and (
            self.guided_target or self.flavour.failsafe_changes_mode)
        if guided and now - self.last_setpoint_t > self.setpoint_timeout_s and \
                self.takeoff_alt_m is None:
            if self.flavour.failsafe_changes_mode:
                act = self._px4_mode(PX4_OFFBOARD_LOSS_ACTIONS.get(
                    int(self.params.get("COM_OBL_RC_ACT", 0)), "POSCTL"))
                lost = f"Failsafe: offboard setpoints lost for {self.setpoint_timeout_s:g} s"
                if act == "DISARM":  # Terminate, Disarm: no fallback mode to come back from
                    if self.armed:
                        self._set_armed(False)
                        self._say(f"{lost}, disarming")
                else:
                    self._set_mode(act)
                    self.offboard_fallback = True
                    self._say(f"{lost}, switching to {self.mode}")
            elif not self.failsafe_active:
                self.failsafe_active = True
                self._say(f"target not received last {self.setpoint_timeout_s:.1f} secs, "
                          f"stopping")
                self.v_cmd = self.w_cmd = self.vz_cmd = 0.0
                self.bearing_cmd = None
        if self.copter:
            return self._copter(now, heading, x, y, z)
        if not self.armed or self.flavour.drive_faults(self.params):
            # PX4's rover modules stop an armed rover whose controllers fail their sanity
            # checks, in every mode, and say so only in the event log (not STATUSTEXT)
            return Command()
        if self.mode == self.flavour.rtl_mode:
            return self._go_home(heading, x, y, float(self.params.get("WP_SPEED", 3.0)))
        if self.mode != self.flavour.guided_mode or self.failsafe_active:
            return Command()
        if self.bearing_cmd is not None:
            gain = float(self.params.get("RO_YAW_P", self.flavour.rover_yaw_p))
            return Command(self.v_cmd, gain * _wrap(self._slew_bearing(heading, dt) - heading))
        self.bearing_slewed = None
        return Command(self.v_cmd, self.w_cmd)

    def _slew_bearing(self, heading: float, dt: float) -> float:
        """PX4 RoverControl::attitudeControl: the yaw setpoint its controller acts on moves
        toward the bearing it was sent at most at RO_YAW_RATE_LIM, and is the bearing itself
        whenever that is nearer the heading (a stale one is dropped, a lower turn is at
        once)."""
        target = self.bearing_cmd
        rate = math.radians(float(self.params.get("RO_YAW_RATE_LIM", 0.0)))
        adj = self.bearing_slewed
        if adj is not None and rate > 0.0:
            adj += max(-rate * dt, min(rate * dt, _wrap(target - adj)))
            if abs(_wrap(adj - heading)) > abs(_wrap(target - heading)):
                adj = target
        else:
            adj = target
        self.bearing_slewed = adj
        return adj

    def _go_home(self, heading: float, x: float, y: float, speed: float) -> Command:
        dx, dy = self.home_xy[0] - x, self.home_xy[1] - y
        if math.hypot(dx, dy) < HOME_REACHED_M:
            return Command()
        err = _wrap(math.atan2(dy, dx) - heading)
        return Command(speed * max(0.0, math.cos(err)), 2.0 * err)

    def _copter(self, now: float, heading: float, x: float, y: float, z: float) -> Command:
        f, p = self.flavour, self.params
        if not self.armed:
            self.landed = z <= LANDED_Z_M
            return Command()
        cmd = Command()  # hover: every mode not listed holds its position and height
        if self.takeoff_alt_m is not None:
            speed = (float(p.get("MPC_TKO_SPEED", 1.5)) if f.name == "px4"
                     else float(p.get("WPNAV_SPEED_UP", 250.0)) / 100.0)
            if z >= self.takeoff_alt_m - 0.05:
                self.takeoff_alt_m = None
                if f.name == "px4":  # navigator: takeoff done -> AUTO.LOITER
                    self._set_mode(f.hold_mode)
                    self._say("Takeoff complete, holding")
            else:
                cmd = Command(0.0, 0.0, min(speed, 2.0 * (self.takeoff_alt_m - z) + 0.2))
        elif self.mode == f.guided_mode and not self.failsafe_active:
            if self.landed and (f.name == "ardupilot" or self.vz_cmd <= 0.1):
                # ArduCopter: is_disarmed_or_landed() -> ground handling (needs a takeoff);
                # PX4 offboard keeps zero thrust on the ground unless asked to climb
                cmd = Command()
            else:
                cmd = Command(self.v_cmd, self.w_cmd, self.vz_cmd)
        elif self.mode == f.land_mode:
            cmd = Command(0.0, 0.0, -self._land_speed(z))
        elif self.mode == f.rtl_mode:
            cmd = self._copter_return(heading, x, y, z)
        if self.landed and cmd.vz > 0.1:
            self.landed = False
            self.flew = True
        elif not self.landed and z <= LANDED_Z_M and cmd.vz <= 0.0:
            self.landed = True
            self.ground_since = now
            self._say("Landing detected")
        if self.landed:
            self._auto_disarm(now)
            return Command(0.0, 0.0, max(0.0, cmd.vz))
        return cmd

    def _land_speed(self, z: float) -> float:
        """Descent rate at height z: PX4 MPC_Z_V_AUTO_DN above MPC_LAND_ALT2, MPC_LAND_SPEED
        below; ArduCopter WPNAV_SPEED_DN above LAND_ALT_LOW, LAND_SPEED below (cm, cm/s)."""
        p = self.params
        if self.flavour.name == "px4":
            high = z > float(p.get("MPC_LAND_ALT2", 5.0))
            return float(p.get("MPC_Z_V_AUTO_DN", 1.5) if high else p.get("MPC_LAND_SPEED", 0.7))
        high = z * 100.0 > float(p.get("LAND_ALT_LOW", 1000.0))
        return float(p.get("WPNAV_SPEED_DN", 150.0) if high else p.get("LAND_SPEED", 50.0)) / 100

    def _copter_return(self, heading: float, x: float, y: float, z: float) -> Command:
        """PX4 RTL / ArduCopter RTL: climb to the return altitude, fly home, descend, land."""
        p = self.params
        if self.flavour.name == "px4":
            ret_alt, speed = float(p.get("RTL_RETURN_ALT", 60.0)), float(p.get("MPC_XY_CRUISE", 5))
        else:
            ret_alt = float(p.get("RTL_ALT", 1500.0)) / 100.0
            speed = float(p.get("WPNAV_SPEED", 1000.0)) / 100.0
        home = math.hypot(self.home_xy[0] - x, self.home_xy[1] - y) < HOME_REACHED_M
        if home:
            return Command(0.0, 0.0, -self._land_speed(z))
        if z < ret_alt - 0.3 and not self.rtl_cruise:
            return Command(0.0, 0.0, min(2.0, 2.0 * (ret_alt - z) + 0.2))
        self.rtl_cruise = True
        c = self._go_home(heading, x, y, speed)
        return Command(c.v, c.w, 0.0)

    def _auto_disarm(self, now: float) -> None:
        """Armed on the ground: PX4 disarms after COM_DISARM_PRFLT (never took off) or
        COM_DISARM_LAND (after a landing); ArduCopter after DISARM_DELAY, and at once when its
        LAND or RTL completes (mode_land.cpp)."""
        f, p = self.flavour, self.params
        if f.name == "px4":
            delay = float(p.get("COM_DISARM_LAND" if self.flew else "COM_DISARM_PRFLT", 10.0))
            why = "landing" if self.flew else "auto preflight disarming"
        else:
            landing = self.mode in (f.land_mode, f.rtl_mode)
            delay = 0.0 if landing else float(p.get("DISARM_DELAY", 10.0))
            why = "landing" if landing else "auto disarm"
        if now - self.ground_since >= delay:
            self.armed = False
            self.flew = self.rtl_cruise = False
            self._say(f"Disarmed by {why}")

    def _battery(self, dt: float) -> None:
        """Drain while armed; below the low level the autopilot's battery failsafe acts once."""
        if self.armed and dt > 0:
            self.battery = max(0.0, self.battery - self.battery_drain_per_s * dt)
        if self.battery_failsafe or not self.armed:
            return
        f, p = self.flavour, self.params
        mode = ""
        if f.name == "px4":
            # COM_LOW_BAT_ACT: 0 warn, 2 land at critical, 3 return at critical (land at
            # emergency); thresholds BAT_CRIT_THR / BAT_EMERGEN_THR (commander_params.c)
            act = int(p.get("COM_LOW_BAT_ACT", 0))
            if self.battery <= float(p.get("BAT_CRIT_THR", 0.07)):
                mode = {2: f.land_mode or f.hold_mode, 3: f.rtl_mode}.get(act, "")
                if not mode:
                    self._say("Critical battery level!")
                    self.battery_failsafe = "warn"
        elif self.voltage() <= float(p.get("BATT_LOW_VOLT", 10.5)):
            act = int(p.get("BATT_FS_LOW_ACT", 0))
            mode = ARDUPILOT_BATT_ACTIONS[f.vehicle].get(act, "")
            if not mode:
                self._say(f"Battery 1 is low {self.voltage():.2f}V")
                self.battery_failsafe = "warn"
        if mode:
            self.battery_failsafe = mode
            self._set_mode(mode)
            self._say(f"Failsafe: battery low, {mode}")

    def fence_violation(self, x: float, y: float, z: float) -> str:
        """Which enabled fence (x, y, z: ENU m, z above home) is breached, '' if none: PX4's
        uploaded polygon (active while GF_ACTION is not 0), GF_MAX_HOR_DIST and
        GF_MAX_VER_DIST from home; ArduPilot's with FENCE_ENABLE = 1, by FENCE_TYPE (polygon,
        circle of FENCE_RADIUS about home, copters' FENCE_ALT_MAX)."""
        from swarm.core.fence import inside

        p = self.params
        if self.flavour.name == "px4":
            if int(p.get("GF_ACTION", 2)) == 0:
                return ""
            home = math.hypot(x - self.home_xy[0], y - self.home_xy[1])
            poly_out = bool(self.fence_xy) and not bool(inside((x, y), self.fence_xy))
            hor, ver = float(p.get("GF_MAX_HOR_DIST", 0)), float(p.get("GF_MAX_VER_DIST", 0))
            return ("polygon" if poly_out else "max distance" if 0 < hor < home
                    else "max altitude" if 0 < ver < z else "")
        if int(p.get("FENCE_ENABLE", 0)) != 1:
            return ""
        for bit, name in ((FENCE_POLYGON, "polygon"), (FENCE_CIRCLE, "circle"),
                          (FENCE_ALT_MAX, "max altitude")):
            if self._fence_breached(bit, x, y, z):
                return name
        return ""

    def _fence_breached(self, bit: int, x: float, y: float, z: float) -> bool:
        """Whether ArduPilot's fence ``bit`` (of FENCE_TYPE) is set and breached at x, y, z (ENU
        m, z above home): the uploaded polygon, the FENCE_RADIUS circle about home, a copter's
        FENCE_ALT_MAX."""
        from swarm.core.fence import inside

        p = self.params
        if not int(p.get("FENCE_TYPE", 0)) & bit:
            return False
        if bit == FENCE_POLYGON:
            return bool(self.fence_xy) and not bool(inside((x, y), self.fence_xy))
        if bit == FENCE_CIRCLE:
            home = math.hypot(x - self.home_xy[0], y - self.home_xy[1])
            return home > float(p.get("FENCE_RADIUS", 300.0))
        return self.copter and z > float(p.get("FENCE_ALT_MAX", 100.0))

    def _px4_mode(self, act: str | None) -> str | None:
        """A PX4 failsafe action's mode: hold, rtl, land as this kind has them (a rover has no
        land mode: it holds); a mode name or DISARM as it is."""
        f = self.flavour
        return {"hold": f.hold_mode, "rtl": f.rtl_mode,
                "land": f.land_mode or f.hold_mode}.get(act, act) if act else act

    def _ardupilot_fence_prearm(self) -> str:
        """ArduPilot's AC_Fence::pre_arm_check failure, '' if it passes: FENCE_ENABLE = 1 with
        no FENCE_TYPE bit set; a circle or polygon fence without a position relative to home
        (before the first fix); the fences breached now, named by get_fence_names (bit order:
        "Max Alt", "Circle", "Polygon", "... and ... fences"). FENCE_AUTOENABLE is taken as 0
        (its default)."""
        p = self.params
        if int(p.get("FENCE_ENABLE", 0)) != 1:
            return ""
        kinds = int(p.get("FENCE_TYPE", 0))
        if not kinds:
            return "Fences enabled, but none selected"
        if kinds & (FENCE_CIRCLE | FENCE_POLYGON) and not self.position_ok:
            return "Fence requires position"
        names = {FENCE_ALT_MAX: "Max Alt", FENCE_CIRCLE: "Circle", FENCE_POLYGON: "Polygon"}
        breached = [name for bit, name in sorted(names.items())
                    if self._fence_breached(bit, *self.pos)]
        if not breached:
            return ""
        listed = (", ".join(breached[:-1]) + " and " + breached[-1] if len(breached) > 1
                  else breached[0])
        return f"Vehicle breaching {listed} fence" + ("s" if len(breached) > 1 else "")

    def _fence(self, x: float, y: float, z: float) -> None:
        """While armed: on entering a breach, the configured action, once (again only after the
        vehicle came back inside)."""
        why = self.fence_violation(x, y, z) if self.armed else ""
        if why and not self.fence_breach:
            f, p = self.flavour, self.params
            if f.name == "px4":
                mode = self._px4_mode(PX4_FENCE_ACTIONS.get(int(p.get("GF_ACTION", 2))))
            else:
                mode = ARDUPILOT_FENCE_ACTIONS[f.vehicle].get(int(p.get("FENCE_ACTION", 1)))
            self._say(f"Geofence breached: {why}" + (f", {mode}" if mode else ""))
            if mode == "DISARM":
                self._set_armed(False)
            elif mode:
                self._set_mode(mode)
        self.fence_breach = why

    def voltage(self) -> float:
        return BATTERY_CELLS * (3.3 + 0.9 * self.battery)


def next_due(due: float, period: float, now: float) -> float:
    """When a periodic task that was due at ``due`` (s) runs next: one period on, or, if the
    loop fell behind that, one period from ``now`` (no burst of catch-up runs)."""
    nxt = due + period
    return nxt if nxt > now else now + period


def _wrap(a: float) -> float:
    """An angle in (-pi, pi], rad."""
    return math.atan2(math.sin(a), math.cos(a))
