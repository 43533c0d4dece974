"""The mock autopilot's copter and battery rules, each as PX4 or ArduPilot does it (pure: the
state machine and the dynamics stepped together, no sockets; docs/vehicle.md cites each)."""

from __future__ import annotations

import math

import pytest

from mock_vehicle import dynamics
from mock_vehicle.autopilot import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    Autopilot,
)
from swarm.vehicle import flavours as fl

HOME_AMSL = 488.0
DT = 0.01


class Sim:
    """One vehicle: the autopilot and the dynamics stepped at 100 Hz."""

    def __init__(self, kind: str, **params: float) -> None:
        self.ap = Autopilot(fl.flavour(kind), dict(params), home_alt_m=HOME_AMSL)
        self.s = dynamics.State(0.0, 0.0, 0.0, 0.0, 0.0)
        self.t = 0.0

    def run(self, seconds: float, setpoint: tuple[float, float, float] | None = None,
            until=None) -> None:
        for _ in range(int(round(seconds / DT))):
            if setpoint is not None:
                self.ap.setpoint(setpoint[0], setpoint[1], self.t, vz=setpoint[2])
            c = self.ap.tick(self.t, self.s.theta_rad, self.s.x_m, self.s.y_m, self.s.z_m, DT)
            self.s = dynamics.step(self.s, c.v, c.w, DT, dynamics.Limits(), c.vz)
            self.t += DT
            if until is not None and until(self):
                return

    def mode(self, name: str) -> int:
        return self.ap.enter(name, self.t)

    def arm(self) -> int:
        return self.ap.arm(True, self.t, (self.s.x_m, self.s.y_m))


def _flying(kind: str, alt: float = 5.0, **params: float) -> Sim:
    sim = Sim(kind, **params)
    sim.arm()
    if kind == "px4-copter":
        assert sim.ap.takeoff(HOME_AMSL + alt, sim.s.z_m, sim.t) == MAV_RESULT_ACCEPTED
    else:
        sim.mode("GUIDED")
        assert sim.ap.takeoff(alt, sim.s.z_m, sim.t) == MAV_RESULT_ACCEPTED
    sim.run(15.0, until=lambda s: s.ap.takeoff_alt_m is None)
    assert not sim.ap.landed and sim.s.z_m == pytest.approx(alt, abs=0.15)
    return sim


def test_px4_takeoff_goes_to_the_amsl_altitude_then_holds():
    sim = _flying("px4-copter", 6.0)
    assert sim.ap.mode == "HOLD"  # navigator: takeoff done -> AUTO.LOITER
    sim.run(3.0)
    assert sim.s.z_m == pytest.approx(6.0, abs=0.15) and sim.ap.armed


def test_ardupilot_takeoff_only_armed_in_guided_and_upwards():
    sim = Sim("ardupilot-copter")
    sim.mode("GUIDED")
    assert sim.ap.takeoff(5.0, 0.0, sim.t) == MAV_RESULT_FAILED  # not armed
    sim.mode("STABILIZE")
    sim.arm()
    assert sim.ap.takeoff(5.0, 0.0, sim.t) == MAV_RESULT_FAILED  # no user takeoff here
    sim.mode("GUIDED")
    assert sim.ap.takeoff(0.0, 0.0, sim.t) == MAV_RESULT_FAILED  # not downwards
    assert sim.ap.takeoff(5.0, 0.0, sim.t) == MAV_RESULT_ACCEPTED
    sim.run(10.0, until=lambda s: s.ap.takeoff_alt_m is None)
    assert sim.ap.mode == "GUIDED" and sim.s.z_m == pytest.approx(5.0, abs=0.15)


@pytest.mark.parametrize("kind, refusal", [("px4-copter", MAV_RESULT_TEMPORARILY_REJECTED),
                                           ("ardupilot-copter", MAV_RESULT_FAILED)])
def test_no_disarm_in_the_air_unless_forced(kind, refusal):
    sim = _flying(kind)
    assert sim.ap.arm(False, sim.t) == refusal and sim.ap.armed
    if kind == "px4-copter":
        assert "Disarming denied: not landed" in sim.ap.events
    assert sim.ap.arm(False, sim.t, force=True) == MAV_RESULT_ACCEPTED and not sim.ap.armed


def test_px4_offboard_on_the_ground_climbs_only_when_asked():
    sim = Sim("px4-copter")
    sim.arm()
    sim.ap.setpoint(0.0, 0.0, sim.t)
    assert sim.mode("OFFBOARD") == MAV_RESULT_ACCEPTED
    sim.run(2.0, (1.0, 0.3, 0.0))  # forward and turning, no climb: zero thrust on the ground
    assert sim.ap.landed and sim.s.z_m == 0.0 and math.hypot(sim.s.x_m, sim.s.y_m) < 0.01
    sim.run(3.0, (0.0, 0.0, 1.0))
    assert not sim.ap.landed and sim.s.z_m > 2.0


def test_ardupilot_velocity_on_the_ground_needs_a_takeoff():
    sim = Sim("ardupilot-copter")
    sim.mode("GUIDED")
    sim.arm()
    sim.run(2.0, (1.0, 0.0, 1.0))  # is_disarmed_or_landed(): ground handling
    assert sim.ap.landed and sim.s.z_m == 0.0


@pytest.mark.parametrize("kind, param", [("px4-copter", "COM_DISARM_PRFLT"),
                                         ("ardupilot-copter", "DISARM_DELAY")])
def test_armed_on_the_ground_disarms_itself(kind, param):
    sim = Sim(kind, **{param: 4.0})
    sim.arm()
    sim.run(3.5)
    assert sim.ap.armed
    sim.run(1.0)
    assert not sim.ap.armed


@pytest.mark.parametrize("kind", ["px4-copter", "ardupilot-copter"])
def test_land_mode_lands_and_disarms(kind):
    sim = _flying(kind, 6.0)
    assert sim.mode("LAND") == MAV_RESULT_ACCEPTED
    sim.run(30.0, until=lambda s: not s.ap.armed)
    assert not sim.ap.armed and sim.ap.landed and sim.s.z_m < 0.1
    # PX4 waits COM_DISARM_LAND (2 s) on the ground, ArduCopter disarms at land complete
    assert sim.ap.landed_state == fl.LANDED_ON_GROUND


@pytest.mark.parametrize("kind, params", [
    ("px4-copter", {"COM_LOW_BAT_ACT": 3.0, "RTL_RETURN_ALT": 10.0}),
    ("ardupilot-copter", {"BATT_FS_LOW_ACT": 2.0, "RTL_ALT": 1000.0})])
def test_low_battery_returns_home_and_lands(kind, params):
    sim = _flying(kind, 5.0)
    sim.ap.params.update(params)
    sim.ap.setpoint(0.0, 0.0, sim.t)
    if kind == "px4-copter":
        sim.mode("OFFBOARD")
    sim.run(4.0, (2.0, 0.0, 0.0))  # fly 8 m away from home
    away = math.hypot(sim.s.x_m, sim.s.y_m)
    assert away > 5.0
    sim.ap.battery_drain_per_s = 0.2
    sim.run(60.0, (2.0, 0.0, 0.0), until=lambda s: not s.ap.armed)
    assert sim.ap.battery_failsafe == "RTL"
    assert not sim.ap.armed and sim.ap.landed
    assert math.hypot(sim.s.x_m, sim.s.y_m) < 1.0  # at home


def test_battery_failsafe_off_by_default_only_warns():
    sim = _flying("px4-copter")
    sim.ap.battery_drain_per_s = 0.5
    sim.run(3.0)
    assert sim.ap.battery_failsafe == "warn" and sim.ap.mode == "HOLD"
    assert "Critical battery level!" in sim.ap.events


def test_ardupilot_guided_timeout_only_after_a_velocity_target():
    sim = _flying("ardupilot-copter")
    sim.run(5.0)  # entering GUIDED holds position: no timeout without a target
    assert not sim.ap.failsafe_active
    sim.run(0.5, (1.0, 0.0, 0.0))
    sim.run(3.2)
    assert sim.ap.failsafe_active and sim.ap.mode == "GUIDED"  # stop, stay in GUIDED


def test_px4_copter_offboard_loss_holds():
    sim = _flying("px4-copter", COM_OBL_RC_ACT=5)
    sim.ap.setpoint(0.0, 0.0, sim.t)
    sim.mode("OFFBOARD")
    sim.run(0.5, (1.0, 0.0, 0.0))
    sim.run(1.2)
    assert sim.ap.mode == "HOLD" and not sim.ap.landed


def _driving_offboard(kind: str, **params: float) -> Sim:
    """A PX4 rover (armed) or copter (in the air) driven 0.5 s in OFFBOARD."""
    sim = _flying(kind, **params) if kind == "px4-copter" else Sim(kind, **params)
    if kind == "px4-rover":
        sim.arm()
    sim.ap.setpoint(0.0, 0.0, sim.t)
    assert sim.mode("OFFBOARD") == MAV_RESULT_ACCEPTED
    sim.run(0.5, (1.0, 0.0, 0.0))
    return sim


@pytest.mark.parametrize("kind", ["px4-copter", "px4-rover"])
@pytest.mark.parametrize("act, mode", [(None, "POSCTL"), (0, "POSCTL"), (1, "ALTCTL"),
                                       (2, "STABILIZED"), (3, "RTL"), (4, "LAND"),
                                       (5, "HOLD"), (6, None), (7, None)])
def test_px4_offboard_loss_action_is_com_obl_rc_act(kind, act, mode):
    """COM_OBL_RC_ACT (failsafe.cpp fromOffboardLossActParam; 0, Position mode, out of the
    box): the fallback mode, a rover holding for Land (it has none); 6 and 7 disarm."""
    sim = _driving_offboard(kind, **({} if act is None else {"COM_OBL_RC_ACT": act}))
    sim.run(1.2)
    if mode is None:
        assert not sim.ap.armed and sim.ap.events[-1].endswith("disarming")
    else:
        want = "HOLD" if mode == "LAND" and kind == "px4-rover" else mode
        assert sim.ap.armed and sim.ap.mode == want and sim.ap.offboard_fallback
        sim.run(0.2, (1.0, 0.0, 0.0))  # any fallback clears with the next setpoint
        assert sim.ap.mode == "OFFBOARD"


@pytest.mark.parametrize("kind", ["px4-copter", "px4-rover"])
def test_px4_offboard_loss_is_a_fallback_the_next_setpoint_clears(kind):
    """PX4's setpoint-loss hold keeps OFFBOARD as the user's mode: the next setpoint is obeyed
    in OFFBOARD again (failsafe.cpp checkModeFallback, WhenConditionClears); after a mode
    change meanwhile (the pilot's, an operator's) a setpoint changes nothing."""
    sim = _driving_offboard(kind, COM_OBL_RC_ACT=5)
    sim.run(1.5)
    assert sim.ap.mode == "HOLD"
    sim.run(0.5, (1.0, 0.0, 0.0))
    assert sim.ap.mode == "OFFBOARD" and sim.s.v_m_s > 0.5
    sim.run(1.5)  # lost again: hold again; then the mode is set to HOLD by a command
    assert sim.ap.mode == "HOLD"
    assert sim.mode("HOLD") == MAV_RESULT_ACCEPTED
    sim.run(0.5, (1.0, 0.0, 0.0))
    assert sim.ap.mode == "HOLD"


@pytest.mark.parametrize("kind", ["px4-copter", "px4-rover"])
def test_px4_rc_loss_in_offboard_is_ignored_only_when_excepted(kind):
    """An RC transmitter lost while driving in OFFBOARD (failsafe.cpp checkStateAndMode): with
    COM_RCL_EXCEPT bit 2 (the swarm's) nothing happens; out of the box (0) the vehicle holds
    COM_FAIL_ACT_T (5 s) then returns (NAV_RCL_ACT 2), which RC coming back does not undo."""
    sim = _driving_offboard(kind, COM_RCL_EXCEPT=4)
    sim.ap.set_rc(False, sim.t)
    sim.run(2.0, (1.0, 0.0, 0.0))
    assert sim.ap.mode == "OFFBOARD" and sim.ap.armed
    sim.ap.pilot_takeover()  # no transmitter, no mode switch
    assert sim.ap.mode == "OFFBOARD"

    sim = _driving_offboard(kind)
    sim.ap.set_rc(False, sim.t)
    t_lost = sim.t
    sim.run(1.0, (1.0, 0.0, 0.0))  # COM_RC_LOSS_T 0.5 s: then Hold, setpoints or not
    assert sim.ap.mode == "HOLD" and not sim.ap.offboard_fallback
    assert "Failsafe activated: entering Hold for 5 seconds" in sim.ap.events
    sim.ap.set_rc(True, sim.t)
    sim.run(5.0, (1.0, 0.0, 0.0), until=lambda s: s.ap.mode != "HOLD")
    assert sim.ap.mode == "RTL" and 5.4 <= sim.t - t_lost <= 5.6, sim.t - t_lost
    sim.run(0.5, (1.0, 0.0, 0.0))
    assert sim.ap.mode == "RTL"


def test_px4_rc_loss_actions_delay_takeover_and_exceptions():
    """NAV_RCL_ACT 1 holds at once and clears when RC is back; COM_FAIL_ACT_T 0 returns at
    once; 6 disarms; a mode switch during the action is the user's takeover (no second action
    while RC stays lost); RC already lost at arming, or COM_RC_IN_MODE 4, is no failsafe; the
    setpoint-loss fallback keeps OFFBOARD as the mode RC loss is excepted in."""
    hold = _driving_offboard("px4-rover", NAV_RCL_ACT=1)
    hold.ap.set_rc(False, hold.t)
    hold.run(1.0)
    assert hold.ap.mode == "HOLD"
    hold.ap.set_rc(True, hold.t)
    assert hold.ap.mode == "OFFBOARD"

    now = _driving_offboard("px4-rover", COM_FAIL_ACT_T=0)
    now.ap.set_rc(False, now.t)
    now.run(1.0)
    assert now.ap.mode == "RTL"

    disarm = _driving_offboard("px4-rover", NAV_RCL_ACT=6)
    disarm.ap.set_rc(False, disarm.t)
    disarm.run(1.0)
    assert not disarm.ap.armed

    taken = _driving_offboard("px4-rover")
    taken.ap.set_rc(False, taken.t)
    taken.run(1.0)
    assert taken.ap.mode == "HOLD"
    assert taken.mode("MANUAL") == MAV_RESULT_ACCEPTED  # a ground station's switch
    taken.run(6.0)
    assert taken.ap.mode == "MANUAL"

    for params in ({"COM_RC_IN_MODE": 4}, {}):
        sim = Sim("px4-rover", **params)
        if not params:
            sim.ap.set_rc(False, sim.t)  # lost before arming: optional until it is back
        sim.arm()
        sim.ap.setpoint(0.0, 0.0, sim.t)
        assert sim.mode("OFFBOARD") == MAV_RESULT_ACCEPTED
        sim.ap.set_rc(False, sim.t)
        sim.run(2.0, (1.0, 0.0, 0.0))
        assert sim.ap.mode == "OFFBOARD", params

    fallback = _driving_offboard("px4-rover", COM_RCL_EXCEPT=4, COM_OBL_RC_ACT=5)
    fallback.run(1.5)  # setpoints lost: the HOLD fallback, OFFBOARD still the user's mode
    assert fallback.ap.mode == "HOLD" and fallback.ap.offboard_fallback
    fallback.ap.set_rc(False, fallback.t)
    fallback.run(1.0)
    assert fallback.ap.offboard_fallback and not fallback.ap.rc_failsafe


def test_ardupilot_setpoint_loss_is_no_mode_change_to_clear():
    """ArduPilot stops in GUIDED on GUID_TIMEOUT; the next target drives again, in GUIDED."""
    sim = _flying("ardupilot-copter")
    sim.run(0.5, (1.0, 0.0, 0.0))
    sim.run(3.2)
    assert sim.ap.failsafe_active and sim.ap.mode == "GUIDED"
    sim.run(0.5, (1.0, 0.0, 0.0))
    assert not sim.ap.failsafe_active and sim.ap.mode == "GUIDED" and sim.s.v_m_s > 0.5



def _guided_radio_lost(kind: str, **params: float) -> tuple[Sim, float]:
    """An ArduPilot rover (armed) or copter (in the air) driving in GUIDED, its RC transmitter
    then lost: (the sim, when)."""
    sim = _flying(kind, **params) if kind == "ardupilot-copter" else Sim(kind, **params)
    if kind == "ardupilot-rover":
        sim.arm()
        assert sim.mode("GUIDED") == MAV_RESULT_ACCEPTED
    sim.run(0.5, (1.0, 0.0, 0.0))
    sim.ap.set_rc(False, sim.t)
    return sim, sim.t


def _left_guided_at(sim: Sim, lost: float, seconds: float) -> float | None:
    """Drive on in GUIDED for ``seconds``: when (s after the loss) the mode left it, or None."""
    sim.run(seconds, (1.0, 0.0, 0.0), until=lambda s: s.ap.mode != "GUIDED")
    return None if sim.ap.mode == "GUIDED" else sim.t - lost


def test_ardupilot_copter_rc_loss_in_guided_returns_unless_fs_options_continues():
    """ArduCopter's radio failsafe (radio.cpp, events.cpp failsafe_radio_on_event): RC_FS_TIMEOUT
    (1 s) after the RC went, FS_THR_ENABLE's action (1 out of the box: RTL), unless FS_OPTIONS bit 2
    (the swarm's 20) continues in Guided; RC back clears it, the mode stays."""
    sim, lost = _guided_radio_lost("ardupilot-copter")
    assert 1.0 <= _left_guided_at(sim, lost, 2.0) <= 1.03
    assert sim.ap.mode == "RTL" and "Radio Failsafe" in sim.ap.events
    sim.ap.set_rc(True, sim.t)
    sim.run(0.1)
    assert sim.ap.mode == "RTL" and sim.ap.events[-1] == "Radio Failsafe Cleared"

    go_on, lost = _guided_radio_lost("ardupilot-copter", FS_OPTIONS=20)
    assert _left_guided_at(go_on, lost, 2.0) is None and go_on.s.v_m_s > 0.9
    assert "Radio Failsafe - Continuing Guided Mode" in go_on.ap.events

    off, lost = _guided_radio_lost("ardupilot-copter", FS_THR_ENABLE=0)
    assert _left_guided_at(off, lost, 2.0) is None
    assert not any("Radio" in t for t in off.ap.events)

    land, lost = _guided_radio_lost("ardupilot-copter", FS_THR_ENABLE=3)
    assert _left_guided_at(land, lost, 2.0) is not None and land.ap.mode == "LAND"

    ground = Sim("ardupilot-copter")  # armed in GUIDED, not yet taken off: disarmed
    ground.arm()
    ground.mode("GUIDED")
    ground.ap.set_rc(False, ground.t)
    ground.run(1.5)
    assert not ground.ap.armed and "Radio Failsafe - Disarming" in ground.ap.events


def test_ardupilot_rover_rc_loss_holds_after_fs_timeout_unless_fs_action_is_none():
    """ArduRover's radio failsafe (radio.cpp radio_failsafe_check, failsafe.cpp
    failsafe_trigger): on RC_FS_TIMEOUT (1 s) after the RC went, acting FS_TIMEOUT (1.5 s)
    later by FS_ACTION (2 out of the box: HOLD); 0 (the swarm's) says so and drives on; never
    in HOLD (without FS_OPTIONS bit 0), so a switch to GUIDED while RC is still gone acts
    then."""
    manual = Sim("ardupilot-rover")  # it boots in MANUAL (INITIAL_MODE 0): not exempt
    manual.arm()
    manual.ap.set_rc(False, manual.t)
    manual.run(3.0)
    assert manual.ap.mode == "HOLD" and "Radio Failsafe" in manual.ap.events

    sim, lost = _guided_radio_lost("ardupilot-rover")
    assert 2.5 <= _left_guided_at(sim, lost, 3.0) <= 2.53
    assert sim.ap.mode == "HOLD" and "Radio Failsafe" in sim.ap.events
    assert sim.mode("GUIDED") == MAV_RESULT_ACCEPTED  # acted once: not again while it lasts
    assert _left_guided_at(sim, lost, 1.0) is None
    sim.ap.set_rc(True, sim.t)
    sim.run(0.1, (1.0, 0.0, 0.0))
    assert sim.ap.mode == "GUIDED" and sim.ap.events[-1] == "Radio Failsafe Cleared"

    go_on, lost = _guided_radio_lost("ardupilot-rover", FS_ACTION=0)
    assert _left_guided_at(go_on, lost, 3.0) is None and go_on.s.v_m_s > 0.9
    assert "Radio Failsafe" in go_on.ap.events

    for act, want in ((1, "RTL"), (5, None)):
        other, lost = _guided_radio_lost("ardupilot-rover", FS_ACTION=act)
        other.run(2.7, (1.0, 0.0, 0.0))
        assert (other.ap.mode == want) if want else not other.ap.armed, act

    held = Sim("ardupilot-rover")  # lost while holding: nothing until the mode leaves HOLD
    held.mode("HOLD")
    held.arm()
    held.ap.set_rc(False, held.t)
    held.run(3.0)
    assert held.ap.mode == "HOLD" and not held.ap.radio_fs_triggered
    assert held.mode("GUIDED") == MAV_RESULT_ACCEPTED
    held.run(0.1, (1.0, 0.0, 0.0))
    assert held.ap.mode == "HOLD" and held.ap.radio_fs_triggered



def _without_rc(kind: str, **params: float) -> Sim:
    """A vehicle whose RC receiver never had a signal (mock_vehicle --no-rc), 3 s after boot."""
    sim = Sim(kind, **params)
    sim.ap.rc_ever_seen = False
    sim.ap.set_rc(False, 0.0)
    sim.run(3.0)
    return sim


@pytest.mark.parametrize("kind, text", [("ardupilot-rover", "PreArm: Radio failsafe on"),
                                        ("ardupilot-copter", "PreArm: RC not found")])
def test_ardupilot_without_rc_arms_only_with_the_radio_failsafe_off(kind, text):
    """No transmitter at all: ArduRover's radio failsafe is on from power-on and its pre-arm
    check refuses (AP_Arming manual_transmitter_checks); ArduCopter, which never saw a
    receiver, refuses with "RC not found" (rc_throttle_failsafe_checks). With FS_THR_ENABLE 0
    both arm and drive in GUIDED; PX4 arms (RC is optional when it was absent at arming)."""
    sim = _without_rc(kind)
    assert sim.arm() == MAV_RESULT_FAILED and text in sim.ap.events and not sim.ap.armed
    off = _without_rc(kind, FS_THR_ENABLE=0)
    assert off.arm() == MAV_RESULT_ACCEPTED
    assert off.mode("GUIDED") == MAV_RESULT_ACCEPTED
    off.run(3.0, (1.0, 0.0, 0.0))
    assert off.ap.armed and off.ap.mode == "GUIDED"
    assert not any("Radio" in t or "RC" in t for t in off.ap.events)
    px4 = _without_rc("px4-rover")
    assert px4.arm() == MAV_RESULT_ACCEPTED
    px4.ap.setpoint(0.0, 0.0, px4.t)
    assert px4.mode("OFFBOARD") == MAV_RESULT_ACCEPTED
    px4.run(3.0, (1.0, 0.0, 0.0))
    assert px4.ap.mode == "OFFBOARD" and px4.s.v_m_s > 0.9


def test_the_prearm_check_bit_says_whether_an_arm_would_pass_and_ardupilot_repeats_why():
    """SYS_STATUS's pre-arm health (Autopilot.prearm_ok): False where an arm would be refused
    in the current mode (no RC on ArduPilot, PX4 in HOLD before its first fix), True once
    armed; ArduPilot says the failing checks every 30 s while disarmed, the first 30 s after
    boot (AP_Arming::update)."""
    rover = _without_rc("ardupilot-rover")
    assert not rover.ap.prearm_ok
    assert not any(t.startswith("PreArm") for t in rover.ap.events)
    rover.run(27.5)
    assert rover.ap.events.count("PreArm: Radio failsafe on") == 1
    rover.run(30.0)
    assert rover.ap.events.count("PreArm: Radio failsafe on") == 2
    assert _without_rc("ardupilot-rover", FS_THR_ENABLE=0).ap.prearm_ok
    px4 = Sim("px4-rover")
    px4.ap.position_ok = False
    assert not px4.ap.prearm_ok
    px4.ap.position_ok = True
    assert px4.ap.prearm_ok and px4.arm() == MAV_RESULT_ACCEPTED and px4.ap.prearm_ok
    rtl = Sim("ardupilot-copter")  # RTL is not armable, but that is an arm check in Copter
    rtl.mode("RTL")
    assert rtl.ap.prearm_ok and rtl.arm() == MAV_RESULT_FAILED


def test_ardupilot_does_not_rearm_while_its_radio_failsafe_is_on():
    """RC lost after a run, the vehicle disarmed: "PreArm: Radio failsafe on" until it is back."""
    sim, _ = _guided_radio_lost("ardupilot-rover", FS_ACTION=0)
    sim.run(1.5)
    assert sim.ap.arm(False, sim.t) == MAV_RESULT_ACCEPTED
    assert sim.arm() == MAV_RESULT_FAILED and "PreArm: Radio failsafe on" in sim.ap.events
    sim.ap.set_rc(True, sim.t)
    sim.run(0.1)
    assert sim.arm() == MAV_RESULT_ACCEPTED


# ---------------------------------------------------------------- geofence

SQUARE_FENCE = ((-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0))


def _fenced(kind: str, **params: float) -> Sim:
    s = Sim(kind, **params)
    s.ap.fence_xy = SQUARE_FENCE
    return s


@pytest.mark.parametrize("kind, params, mode", [
    ("px4-rover", {}, "HOLD"),  # GF_ACTION 2 (hold) by default
    ("px4-rover", {"GF_ACTION": 3}, "RTL"),
    ("ardupilot-rover", {"FENCE_ENABLE": 1}, "RTL"),  # FENCE_ACTION 1: RTL or hold
    ("ardupilot-rover", {"FENCE_ENABLE": 1, "FENCE_ACTION": 2}, "HOLD")])
def test_a_rover_driven_out_of_its_fence_gets_the_breach_action(kind, params, mode):
    s = _fenced(kind, **params)
    assert s.ap.arm(True, 0.0) == MAV_RESULT_ACCEPTED
    s.ap.setpoint(0.0, 0.0, 0.0)
    assert s.ap.enter(s.ap.flavour.guided_mode, 0.0) == MAV_RESULT_ACCEPTED
    s.run(8.0, setpoint=(2.0, 0.0, 0.0), until=lambda x: x.ap.mode != x.ap.flavour.guided_mode)
    assert s.ap.mode == mode and 9.9 < s.s.x_m < 10.5
    assert any(e.startswith("Geofence breached: polygon") for e in s.ap.events)


@pytest.mark.parametrize("kind, params, period", [
    ("px4-rover", {}, 0.2),  # navigator: GEOFENCE_CHECK_INTERVAL_US
    ("ardupilot-rover", {"FENCE_ENABLE": 1}, 0.1),  # Rover's fence_check task, 10 Hz
    ("ardupilot-copter", {"FENCE_ENABLE": 1}, 0.04)])  # Copter's, 25 Hz
def test_the_fence_is_checked_at_the_autopilots_own_rate(kind, params, period):
    s = _fenced(kind, **params)
    assert s.ap.arm(True, 0.0) == MAV_RESULT_ACCEPTED
    s.ap.tick(0.0)  # a check, inside
    t = 0.001
    while t < period - 1e-9:  # outside from just after it: not noticed before the next
        s.ap.tick(t, 0.0, 15.0, 0.0, 0.0, 0.005)
        assert s.ap.fence_breach == ""
        t += 0.005
    s.ap.tick(period, 0.0, 15.0, 0.0, 0.0, 0.005)
    assert s.ap.fence_breach == "polygon"


def test_ardupilot_ignores_its_fence_until_enabled_and_px4_when_gf_action_is_none():
    for kind, params in (("ardupilot-rover", {}), ("px4-rover", {"GF_ACTION": 0})):
        s = _fenced(kind, **params)
        assert s.ap.fence_violation(20.0, 0.0, 0.0) == ""


def test_arming_outside_the_fence_is_refused_each_autopilot_its_way():
    px4 = _fenced("px4-rover")
    px4.ap.pos = (15.0, 0.0, 0.0)
    assert px4.ap.arm(True, 0.0) == MAV_RESULT_DENIED
    assert "Geofence: approaching or outside geofence" in px4.ap.events
    ap = _fenced("ardupilot-rover", FENCE_ENABLE=1)
    ap.ap.pos = (15.0, 0.0, 0.0)
    assert ap.ap.arm(True, 0.0) == MAV_RESULT_FAILED
    assert ap.ap.events[-1] == "PreArm: Vehicle breaching Polygon fence"
    ap.ap.pos = (0.0, 0.0, 0.0)
    assert ap.ap.arm(True, 0.0) == MAV_RESULT_ACCEPTED


def test_ardupilot_fence_prearm_texts_as_ac_fence_words_them():
    """AC_Fence::pre_arm_check through AP_Arming::fence_checks ("PreArm: " + its text); every
    failing pre-arm check says its own text (AP_Arming::pre_arm_checks and's them with &)."""
    ap = _fenced("ardupilot-rover", FENCE_ENABLE=1, FENCE_RADIUS=10.0)
    ap.ap.pos = (15.0, 0.0, 0.0)  # outside the 10 m square and the 10 m circle
    assert ap.ap.arm(True, 0.0) == MAV_RESULT_FAILED
    assert ap.ap.events[-1] == "PreArm: Vehicle breaching Circle and Polygon fences"
    none = _fenced("ardupilot-rover", FENCE_ENABLE=1, FENCE_TYPE=0)
    assert none.ap.arm(True, 0.0) == MAV_RESULT_FAILED
    assert none.ap.events[-1] == "PreArm: Fences enabled, but none selected"
    # before the first fix a circle or polygon fence cannot be checked: no arming even in
    # HOLD, which needs no position by itself; in GUIDED both checks fail and both say so
    cold = _fenced("ardupilot-rover", FENCE_ENABLE=1)
    cold.ap.position_ok = False
    assert cold.ap.arm(True, 0.0) == MAV_RESULT_FAILED
    assert cold.ap.events == ["PreArm: Fence requires position"]
    cold.ap.events.clear()
    assert cold.mode("GUIDED") == MAV_RESULT_ACCEPTED
    assert cold.ap.arm(True, 0.0) == MAV_RESULT_FAILED
    assert cold.ap.events == ["PreArm: Need Position Estimate", "PreArm: Fence requires position"]
    # the altitude fence alone needs none; without FENCE_ENABLE nothing is checked
    alt = Sim("ardupilot-copter", FENCE_ENABLE=1, FENCE_TYPE=1)
    alt.ap.position_ok = False
    assert alt.ap.arm(True, 0.0) == MAV_RESULT_ACCEPTED
    off = _fenced("ardupilot-rover")
    off.ap.position_ok = False
    assert off.ap.arm(True, 0.0) == MAV_RESULT_ACCEPTED


def test_copter_ceilings_px4_gf_max_ver_dist_and_ardupilot_fence_alt_max():
    px4 = Sim("px4-copter", GF_MAX_VER_DIST=8.0)
    assert px4.ap.fence_violation(0.0, 0.0, 8.5) == "max altitude"
    assert px4.ap.fence_violation(0.0, 0.0, 7.5) == ""
    ap = Sim("ardupilot-copter", FENCE_ENABLE=1, FENCE_ALT_MAX=8.0)  # FENCE_TYPE 7 for Copter
    assert ap.ap.fence_violation(0.0, 0.0, 8.5) == "max altitude"
    # and Copter's circle fence of FENCE_RADIUS (300 m) about home
    assert ap.ap.fence_violation(301.0, 0.0, 2.0) == "circle"


def test_dynamics_slow_down_at_the_deceleration_limit():
    lim = dynamics.Limits(lag_s=0.0, max_accel_m_s2=1.0, max_decel_m_s2=3.0)
    s = dynamics.State(0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(100):  # 1 s toward 2 m/s at 1 m/s^2
        s = dynamics.step(s, 2.0, 0.0, DT, lim)
    assert s.v_m_s == pytest.approx(1.0)
    for _ in range(20):  # 0.2 s toward 0 at 3 m/s^2
        s = dynamics.step(s, 0.0, 0.0, DT, lim)
    assert s.v_m_s == pytest.approx(0.4)


def test_a_px4_rovers_yaw_setpoint_slews_at_ro_yaw_rate_lim_and_drops_at_once():
    """RoverControl::attitudeControl: the setpoint its yaw controller acts on moves toward a
    new bearing at RO_YAW_RATE_LIM (so a sudden 0.5 rad lead builds the turn over time) and
    is the bearing itself as soon as that is nearer the heading (a smaller turn at once)."""
    ap = Autopilot(fl.flavour("px4-rover"), {"RO_YAW_RATE_LIM": 90.0, "RO_YAW_P": 5.0},
                   home_alt_m=HOME_AMSL)
    ap.armed, ap.mode = True, "OFFBOARD"
    ap.setpoint(1.0, 0.0, 0.0, 0.0)  # straight along the heading 0
    assert ap.tick(0.0, 0.0, dt=DT).w == 0.0
    ap.setpoint(1.0, 0.0, 0.0, 0.5)  # a lead of 0.5 rad: 2.5 rad/s at RO_YAW_P 5 unslewed
    c = ap.tick(0.0, 0.0, dt=DT)
    assert c.w == pytest.approx(5.0 * math.radians(90.0) * DT)  # one step of 90 deg/s
    for _ in range(40):
        c = ap.tick(0.0, 0.0, dt=DT)
    assert c.w == pytest.approx(2.5)  # reached the bearing (heading held still here)
    ap.setpoint(1.0, 0.0, 0.0, 0.1)  # nearer the heading: taken at once
    assert ap.tick(0.0, 0.0, dt=DT).w == pytest.approx(0.5)


@pytest.mark.parametrize("kind, mode, result, text", [
    ("px4-rover", "RTL", MAV_RESULT_TEMPORARILY_REJECTED,
     "Preflight Fail: Mode not suitable for arming"),
    ("px4-copter", "LAND", MAV_RESULT_TEMPORARILY_REJECTED,
     "Preflight Fail: Mode not suitable for arming"),
    ("ardupilot-rover", "RTL", MAV_RESULT_FAILED, "PreArm: Mode not armable"),
    ("ardupilot-rover", "SMART_RTL", MAV_RESULT_FAILED, "PreArm: Mode not armable"),
    ("ardupilot-copter", "LAND", MAV_RESULT_FAILED, "Arm: LAND mode not armable"),
    ("ardupilot-copter", "RTL", MAV_RESULT_FAILED, "Arm: RTL mode not armable")])
def test_no_arming_in_a_return_or_land_mode_each_autopilot_its_way(kind, mode, result, text):
    """PX4's modes that prevent arming (mode_requirements.cpp) refuse it as an arming check;
    ArduPilot's modes that do not allow arming (Rover/mode.h, ArduCopter/mode.h) as a pre-arm
    (Rover) or arm (Copter) check; the flavour's arm mode arms, as the links switch to it."""
    sim = Sim(kind)
    assert sim.mode(mode) == MAV_RESULT_ACCEPTED
    assert sim.ap.arm(True, sim.t) == result
    assert text in sim.ap.events and not sim.ap.armed
    assert sim.ap.arm(True, sim.t, force=True) == MAV_RESULT_ACCEPTED  # forced: no checks
    sim.ap.arm(False, sim.t, force=True)
    assert sim.mode(sim.ap.flavour.arm_mode) == MAV_RESULT_ACCEPTED
    assert sim.ap.arm(True, sim.t) == MAV_RESULT_ACCEPTED and sim.ap.armed
