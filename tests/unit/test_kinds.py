"""Vehicle kinds as data, copter scenarios (layers, separation) and the copter core cycle."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from swarm.check import layer_reasons, run_checks
from swarm.config import AgentConfig, load_scenario, parse_scenario
from swarm.errors import ConfigError, LinkError
from swarm.onboard.core import OnboardCore
from swarm.onboard.inputs import Action, Inputs, OwnState, Phase, Request
from swarm.scenario import build
from swarm.vehicle import flavours as fl
from swarm.vehicle.mavlink_link import check_kind
from tests.conftest import ROOT

COPTERS = ROOT / "configs" / "paper-field-copters.toml"


@pytest.mark.parametrize("autopilot, mav_type, kind", [
    (12, 10, "px4-rover"), (12, 2, "px4-copter"), (12, 13, "px4-copter"),
    (3, 10, "ardupilot-rover"), (3, 11, "ardupilot-rover"), (3, 2, "ardupilot-copter"),
    (3, 14, "ardupilot-copter")])
def test_kind_from_heartbeat_autopilot_and_type(autopilot, mav_type, kind):
    assert fl.detect(autopilot, mav_type).kind == kind


@pytest.mark.parametrize("autopilot, mav_type", [(0, 2), (8, 10), (12, 1), (3, 19)])
def test_kinds_we_do_not_drive(autopilot, mav_type):
    assert fl.detect(autopilot, mav_type) is None
    with pytest.raises(LinkError, match="not a vehicle kind we drive"):
        check_kind(None, (autopilot, mav_type), None, 1)


def test_mode_tables_per_kind():
    # the bug this fixes: a Rover table on a copter sent GUIDED as 15 (AUTOTUNE)
    assert fl.ARDUPILOT_COPTER.set_mode_params("GUIDED", True)[1] == 4.0
    assert fl.ARDUPILOT.set_mode_params("GUIDED", True)[1] == 15.0
    assert fl.ARDUPILOT_COPTER.mode_name(15) == "AUTOTUNE"
    assert fl.PX4_COPTER.modes["TAKEOFF"] == (2 << 24) | (4 << 16)
    assert fl.PX4_COPTER.mode_class("TAKEOFF") == "takeoff"
    assert fl.ARDUPILOT_COPTER.mode_class("LOITER") == "pilot"
    assert fl.ARDUPILOT_COPTER.mode_class("RTL") == "failsafe"
    assert fl.flavour("px4") is fl.PX4 and fl.flavour("px4-copter").is_copter
    with pytest.raises(ValueError, match="unknown vehicle kind"):
        fl.flavour("inav")


@pytest.mark.parametrize("expect, ok", [(None, True), ("px4", True), ("copter", True),
                                        ("px4-copter", True), ("ardupilot", False),
                                        ("rover", False), ("px4-rover", False)])
def test_kind_expectations(expect, ok):
    if ok:
        check_kind(fl.PX4_COPTER, (12, 2), expect, 3)
    else:
        with pytest.raises(LinkError, match="px4-copter"):
            check_kind(fl.PX4_COPTER, (12, 2), expect, 3)


def test_copter_config_layers_and_separation():
    sc = load_scenario(COPTERS)
    assert sc.copters and sc.layers_m == (4.0, 6.0, 8.0, 10.0, 12.0)
    assert run_checks(build(sc), mode="deployed").go
    assert layer_reasons((5.0, 5.0, 7.0), 2.0) == []  # one layer, or 2 m apart
    r = layer_reasons((5.0, 6.0, 9.0), 2.0)
    assert len(r) == 1 and "agents 1 and 2" in r[0]
    close = dataclasses.replace(sc, agents=tuple(
        dataclasses.replace(a, altitude_m=4.0 + 0.5 * k) for k, a in enumerate(sc.agents)))
    rep = run_checks(build(close), mode="deployed")
    assert not rep.go and any("vertical separation" in x for x in rep.reasons)


def test_bad_vehicle_type_is_a_config_error():
    import tomllib

    data = tomllib.loads(COPTERS.read_text())
    data["vehicle"]["type"] = "boat"
    with pytest.raises(ConfigError, match="vehicle.type"):
        parse_scenario(data)
    data["vehicle"]["type"] = "copter"
    data["agents"][0]["altitude"] = -3
    with pytest.raises(ConfigError, match="agents"):
        parse_scenario(data)


def _own(t: float, z: float, landed: bool, armed: bool, guided: bool, mode: str = "",
         who: str = "") -> OwnState:
    return OwnState(t, 7.9, 1.3, math.radians(110), 0.0, 0.0, armed, guided, True, mode, who,
                    z, 0.0, landed)


def test_copter_core_takes_off_then_holds_its_layer_then_lands():
    sc = load_scenario(COPTERS)
    core = OnboardCore(build(sc), 1)  # layer 4 m
    r = core.step(Inputs(0.0, _own(0.0, 0.0, True, False, False), action=Action.START))
    assert r.setpoint.request == Request.TAKEOFF and not r.setpoint.stream
    assert r.telemetry.phase == "taking_off"
    r = core.step(Inputs(0.05, _own(0.05, 2.0, False, True, False, "TAKEOFF", "takeoff")))
    assert r.telemetry.phase == "taking_off" and r.setpoint.request == Request.NONE
    assert "taking off: 2.0 of 4.0 m" in r.telemetry.reason
    r = core.step(Inputs(0.10, _own(0.10, 3.6, False, True, False, "HOLD", "failsafe")))
    assert r.telemetry.phase == "starting" and r.setpoint.request == Request.ENGAGE
    assert r.setpoint.stream and r.setpoint.vz_m_s == pytest.approx(0.4)  # 1/s x 0.4 m
    r = core.step(Inputs(0.15, _own(0.15, 3.9, False, True, True, "OFFBOARD", "guided")))
    assert r.telemetry.phase == "running" and r.setpoint.vz_m_s == pytest.approx(0.1)
    r = core.step(Inputs(0.20, _own(0.20, 9.0, False, True, True, "OFFBOARD", "guided")))
    assert r.setpoint.vz_m_s == -1.0  # limited by max_climb_rate
    # stop in the air: held, never disarmed
    r = core.step(Inputs(0.25, _own(0.25, 4.0, False, True, True), action=Action.STOP))
    assert r.setpoint.request == Request.HOLD and r.telemetry.phase == "holding"
    assert any("no command disarms a flying vehicle" in e for e in r.events)
    r = core.step(Inputs(0.30, _own(0.30, 4.0, False, True, False), action=Action.LAND))
    assert r.setpoint.request == Request.LAND and r.telemetry.phase == "landing"
    r = core.step(Inputs(0.35, _own(0.35, 0.0, True, True, False, "LAND", "failsafe")))
    assert r.telemetry.phase == "landing"  # landed, not yet disarmed by the autopilot
    r = core.step(Inputs(0.40, _own(0.40, 0.0, True, False, False, "LAND", "failsafe")))
    assert r.telemetry.phase == "stopped" and r.telemetry.reason == "on the ground, disarmed"


def test_rover_scenario_vz_is_zero_and_deployed_copters_start_in_the_air():
    from swarm.onboard.core import BatchCore, BatchInputs

    sc = load_scenario(COPTERS)
    m = build(sc)
    core = BatchCore([(m, list(range(m.n)))])
    p = np.array([a.position_m for a in sc.agents])
    ones = np.ones(m.n, bool)
    out = core.step(BatchInputs(0.0, p[:, 0], p[:, 1], np.zeros(m.n), ones, ones, ones,
                                z=core.layer, landed=~core.copter,
                                action=np.full(m.n, Action.START)))
    assert np.all(out.phase == Phase.RUNNING) and np.all(out.vz == 0.0)
    rover = build(dataclasses.replace(sc, vehicle=dataclasses.replace(sc.vehicle, type="rover"),
                                      agents=tuple(AgentConfig(a.position_m, a.heading_rad)
                                                   for a in sc.agents)))
    assert rover.scenario.layers_m == (0.0,) * 5


def test_a_neighbour_that_left_the_formation_is_tracked_with_its_edges_released():
    from swarm.field import inbox
    from swarm.mesh import messages as msg

    def state(mode: str, seq: int) -> tuple[str, bytes]:
        return ("k", msg.encode(msg.AgentState(msg.SCHEMA_VERSION, 3, seq, 1.0, 2.0, 3.0, 0.0,
                                               0.0, 0.0, mode, 8.0)))

    c = inbox.Counters()
    d = inbox.decode([state("running", 1)], [], 2, {1, 3, 0}, c)
    assert [(o.source, o.formation) for o in d.observations] == [(3, True)]
    for mode in ("preempted", "landing", "returning", "stopped"):
        d = inbox.decode([state(mode, 2)], [], 2, {1, 3, 0}, c)
        assert [(o.source, o.formation) for o in d.observations] == [(3, False)], mode
    d = inbox.decode([state("holding", 3)], [], 2, {1, 3, 0}, c)  # held in place: still in it
    assert [(o.source, o.formation) for o in d.observations] == [(3, True)]


def test_positions_as_latitude_and_longitude_about_the_site():
    """[[agents]] and [target] take latlon = [lat, lon] instead of position (metres about the
    site): the same point gives the same scenario to the millimetre; one of the two, never
    both or neither."""
    import tomllib

    from swarm.geodesy import enu_to_geodetic

    data = tomllib.loads(COPTERS.read_text())
    site = (data["site"]["latitude"], data["site"]["longitude"], data["site"]["altitude"])
    ref = parse_scenario(tomllib.loads(COPTERS.read_text()))
    for t in [data["target"], *data["agents"]]:
        x, y = t.pop("position")
        t["latlon"] = list(enu_to_geodetic(x, y, 0.0, site)[:2])
    got = parse_scenario(data)
    assert got.target.position_m == pytest.approx(ref.target.position_m, abs=1e-3)
    for a, b in zip(got.agents, ref.agents):
        assert a.position_m == pytest.approx(b.position_m, abs=1e-3)
    data["agents"][0]["position"] = [1.0, 2.0]
    with pytest.raises(ConfigError, match="exactly one of position"):
        parse_scenario(data)
    del data["agents"][0]["position"], data["agents"][0]["latlon"]
    with pytest.raises(ConfigError, match="exactly one of position"):
        parse_scenario(data)


@pytest.mark.parametrize("kind, params, limits", [
    ("ardupilot-rover", {}, (1.0, 1.0)),  # AR_ATTCONTROL_THR_ACCEL_MAX, decel 0: the same
    ("ardupilot-rover", {"ATC_DECEL_MAX": 3.0}, (1.0, 3.0)),
    ("ardupilot-rover", {"ATC_ACCEL_MAX": 0.0, "ATC_DECEL_MAX": 3.0}, (math.inf, math.inf)),
    ("ardupilot-copter", {}, (2.5, 2.5)),  # WPNAV_ACCEL 250 cm/s^2
    ("ardupilot-copter", {"WPNAV_ACCEL": 400.0}, (4.0, 4.0)),
    ("px4-rover", {}, (math.inf, math.inf)),  # RO_ACCEL_LIM / RO_DECEL_LIM -1
    ("px4-rover", {"RO_DECEL_LIM": 2.0}, (math.inf, 2.0)),
    ("px4-copter", {}, (pytest.approx(9.80665), pytest.approx(9.80665))),  # g tan 45 deg
    ("px4-copter", {"MPC_TILTMAX_AIR": 20.0},
     (pytest.approx(9.80665 * math.tan(math.radians(20))),) * 2),
])
def test_speed_change_limits_per_kind(kind, params, limits):
    assert fl.flavour(kind).speed_change_limits(params) == limits


@pytest.mark.parametrize("kind, params, rate", [
    ("ardupilot-rover", {}, 50.0),  # SCHEDULER_DEFAULT_LOOP_RATE
    ("ardupilot-copter", {}, 400.0),
    ("ardupilot-rover", {"SCHED_LOOP_RATE": 10.0}, 50.0),  # held to 50-2000 at boot
    ("ardupilot-rover", {"SCHED_LOOP_RATE": 5000.0}, 2000.0),
    ("px4-rover", {}, 100.0),  # RoverDifferential: ScheduleOnInterval(10_ms)
    ("px4-copter", {}, None),
])
def test_loop_rate_per_kind(kind, params, rate):
    assert fl.flavour(kind).loop_rate_hz(params) == rate


@pytest.mark.parametrize("kind", sorted(fl.KINDS))
def test_tuned_params_give_the_asked_braking_and_turning(kind):
    f = fl.flavour(kind)
    tuned = f.tuned_params(2.0, 4.0, math.radians(150.0), math.radians(400.0))
    acc, dec = f.speed_change_limits(tuned)
    assert dec >= 2.0 - 1e-12 and acc >= 2.0 - 1e-12
    assert all(f.turn_rate_limit(tuned, v) >= math.radians(150.0) - 1e-9 for v in (0, 2, 4))
    assert f.turn_accel_limit(tuned) >= math.radians(400.0) - 1e-9
    assert f.speed_limit(tuned, math.radians(150.0)) >= 4.0 - 1e-9
    assert f.drive_faults({**f.airframe_params, **tuned}) == ()
    assert set(tuned) <= (set(f.speed_change_params) | set(f.turn_rate_params)
                          | set(f.turn_accel_params) | set(f.speed_limit_params))


@pytest.mark.parametrize("kind, params, limit", [
    ("ardupilot-rover", {}, math.radians(120.0)),  # AR_ATTCONTROL_STEER_ACCEL_MAX
    ("ardupilot-rover", {"ATC_STR_ACC_MAX": 360.0}, math.radians(360.0)),
    ("ardupilot-rover", {"ATC_STR_ACC_MAX": 0.0}, math.inf),  # 0: no ramp
    ("px4-rover", {}, math.inf),  # RO_YAW_ACCEL_LIM / RO_YAW_DECEL_LIM -1: none
    ("px4-rover", fl.PX4_SIH_ROVER_AIRFRAME, math.radians(400.0)),  # the slower of 400, 800
    ("px4-rover", {"RO_YAW_ACCEL_LIM": -1.0, "RO_YAW_DECEL_LIM": 90.0}, math.radians(90.0)),
    ("ardupilot-copter", {}, math.inf),
])
def test_turn_accel_limit_per_kind(kind, params, limit):
    assert fl.flavour(kind).turn_accel_limit(params) == pytest.approx(limit)


def test_px4_rover_turn_ramp_is_split_into_growing_and_shrinking():
    up, down = fl.flavour("px4-rover").turn_accel_limits(fl.PX4_SIH_ROVER_AIRFRAME)
    assert (up, down) == (pytest.approx(math.radians(400.0)), pytest.approx(math.radians(800.0)))
    a = fl.flavour("ardupilot-rover").turn_accel_limits({"ATC_STR_ACC_MAX": 200.0})
    assert a == (pytest.approx(math.radians(200.0)),) * 2


def test_px4_rover_speed_limit_is_ro_speed_lim_and_what_the_wheels_leave_a_turn():
    f = fl.flavour("px4-rover")
    air = fl.PX4_SIH_ROVER_AIRFRAME  # RO_SPEED_LIM 1.8, RO_MAX_THR_SPEED 2, track 0.6
    assert f.speed_limit(air, 0.0) == pytest.approx(1.8)
    assert f.speed_limit(air, 1.0) == pytest.approx(2.0 - 0.3)  # 1 rad/s x 0.6 m / 2
    assert f.speed_limit(air, -4.0) == pytest.approx(0.8)
    assert f.speed_limit({**air, "RO_YAW_RATE_CORR": 2.0}, 1.0) == pytest.approx(1.4)
    assert f.speed_limit({**air, "RO_MAX_THR_SPEED": 0.0}, 3.0) == pytest.approx(1.8)
    assert f.speed_limit({}, 0.0) == 0.0  # the firmware's RO_SPEED_LIM -1: it does not drive
    assert fl.flavour("ardupilot-rover").speed_limit({}, 1.0) == math.inf


def test_px4_rover_drives_only_with_its_controllers_set_up():
    """The firmware's defaults fail PX4's rover sanity checks (the airframe file sets them);
    each missing parameter is named."""
    f = fl.flavour("px4-rover")
    assert len(f.drive_faults({})) == 5
    air = fl.PX4_SIH_ROVER_AIRFRAME
    assert f.drive_faults(air) == ()
    for name, words in [("RO_YAW_RATE_LIM", "RO_YAW_RATE_LIM is not set"),
                        ("RO_YAW_P", "RO_YAW_P is not set"),
                        ("RO_SPEED_LIM", "RO_SPEED_LIM is not set")]:
        assert f.drive_faults({**air, name: 0.0}) == (f"{'attitude' if 'YAW' in name else 'speed'}"
                                                      f" control: {words}",)
    # feed forward or feedback: either is enough
    assert f.drive_faults({**air, "RD_WHEEL_TRACK": 0.0}) == ()
    assert "rate control" in f.drive_faults({**air, "RD_WHEEL_TRACK": 0.0,
                                             "RO_YAW_RATE_P": 0.0})[0]
    assert f.drive_faults({**air, "RO_MAX_THR_SPEED": 0.0}) == ()  # RO_SPEED_P, RO_YAW_RATE_P
    assert fl.flavour("ardupilot-rover").drive_faults({}) == ()


def test_ardupilot_rover_turn_rate_limits():
    f = fl.flavour("ardupilot-rover")
    assert f.turn_rate_limit({}, 0.5) == pytest.approx(math.radians(120))  # ATC_STR_RAT_MAX
    assert f.turn_rate_limit({}, 3.0) == pytest.approx(0.6 * 9.80665 / 3.0)  # ATC_TURN_MAX_G
    assert f.turn_rate_limit({"ATC_STR_RAT_MAX": 0.0}, 0.2) == pytest.approx(0.6 * 9.80665)
    px4 = fl.flavour("px4-rover")
    assert px4.turn_rate_limit({}, 3.0) == 0.0  # RO_YAW_RATE_LIM 0: it does not drive
    assert px4.turn_rate_limit({"RO_YAW_RATE_LIM": 180.0}, 3.0) == pytest.approx(math.pi)


def test_the_core_plans_its_stops_with_the_autopilot_braking_when_it_is_lower():
    core = OnboardCore(build(load_scenario(ROOT / "configs" / "paper.toml")), 1)
    assert core.braking_m_s2 == 3.0
    core.limit_braking(5.0)  # an autopilot that brakes harder changes nothing
    assert core.braking_m_s2 == 3.0
    core.limit_braking(1.0)
    assert core.braking_m_s2 == 1.0
    w = core.turn_rate_rad_s
    core.limit_turn_rate(2 * w)
    assert core.turn_rate_rad_s == w
    core.limit_turn_rate(0.5 * w)
    assert core.turn_rate_rad_s == 0.5 * w
    assert core.turn_accel_rad_s2 == pytest.approx(math.radians(360.0))  # the scenario's
    core.limit_turn_accel(math.inf)  # an autopilot without a ramp (ATC_STR_ACC_MAX 0)
    assert core.turn_accel_rad_s2 == pytest.approx(math.radians(360.0))
    core.limit_turn_accel(fl.flavour("ardupilot-rover").turn_accel_limit({}))
    assert core.turn_accel_rad_s2 == pytest.approx(math.radians(120.0))
    assert core.speed_m_s == 3.0
    core.limit_speed(0.0)  # a limit that is not one changes nothing
    assert core.speed_m_s == 3.0
    core.limit_speed(1.8)  # a PX4 rover at its airframe's RO_SPEED_LIM
    assert core.speed_m_s == 1.8
    # what a replay needs: the values the autopilot lowered (those that changed nothing too,
    # which lower nothing again), and a fresh core lowered by them plans the same
    lowered = core.autopilot_limits
    assert lowered == (1.8, 0.5 * w, 1.0, fl.flavour("ardupilot-rover").turn_accel_limit({}))
    again = OnboardCore(build(load_scenario(ROOT / "configs" / "paper.toml")), 1)
    assert again.autopilot_limits == (math.inf,) * 4
    again.limit_to(lowered)
    assert (again.speed_m_s, again.turn_rate_rad_s, again.braking_m_s2,
            again.turn_accel_rad_s2) == (core.speed_m_s, core.turn_rate_rad_s,
                                         core.braking_m_s2, core.turn_accel_rad_s2)
    assert again.autopilot_limits == lowered
    with pytest.raises(ValueError, match="4 autopilot limits"):
        again.limit_to((1.0,))


def test_param_text_names_what_was_read_or_that_nothing_was():
    assert fl.param_text({"ATC_STR_ACC_MAX": 120.0, "ATC_ACCEL_MAX": 1.5}) == \
        "ATC_ACCEL_MAX 1.5, ATC_STR_ACC_MAX 120"
    assert fl.param_text({}) == "none read: defaults"


def test_current_mode_counts_as_at_our_rate_only_when_two_came_close_together():
    """PX4 streams CURRENT_MODE at 0.5 Hz by default: one fresh message is not yet our rate."""
    mode_stream_slow = fl.mode_stream_slow
    assert mode_stream_slow(10.0, -math.inf, math.inf)  # none yet
    assert mode_stream_slow(10.0, 9.9, math.inf)  # the first: the rate is not known
    assert mode_stream_slow(10.0, 9.9, 2.0)  # the default 0.5 Hz
    assert not mode_stream_slow(10.0, 9.9, 0.5)  # vehicle_status's 2 Hz
    assert mode_stream_slow(11.6, 10.0, 0.5)  # stopped (a reboot, a lost link)
