"""Copters over real MAVLink (UDP on 127.0.0.1): kinds detected and refused, each autopilot's
takeoff, no disarm in the air, land and auto-disarm, the climb rate in the setpoint."""

from __future__ import annotations

import time

import pytest

from swarm.errors import LinkError
from swarm.vehicle import flavours as fl
from swarm.vehicle.mavlink_link import MavlinkLink
from tests.integration.procs import Truth, free_udp_port, mock_vehicle

pytestmark = pytest.mark.integration


@pytest.fixture
def truth():
    t = Truth()
    yield t
    t.close()


def _z(truth, sysid: int) -> float:
    return truth.of(sysid)[-1]["z"]


@pytest.mark.parametrize("kind", ["px4-copter", "ardupilot-copter"])
def test_copter_takes_off_its_way_refuses_disarm_in_the_air_and_lands(truth, kind):
    port = free_udp_port()
    sysid = 7
    with mock_vehicle(sysid, kind, [f"udpout:127.0.0.1:{port}"], truth.port, "1,2,0"):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=sysid, watchdog_s=30.0,
                           expect_kind=kind)
        try:
            link.connect(10.0)
            assert link.flavour.kind == kind
            st = link.state()
            assert st.landed and st.z_m == pytest.approx(0.0, abs=0.01)
            link.takeoff(5.0)
            assert truth.wait_for(lambda s: s[-1]["z"] > 4.9, 15.0), _z(truth, sysid)
            # PX4 ends its takeoff in HOLD (AUTO.LOITER); ArduCopter stays in GUIDED
            with link._cv:
                assert link._cv.wait_for(lambda: link.state().mode ==
                                         ("HOLD" if kind == "px4-copter" else "GUIDED"), 5.0)
            assert not link.state().landed
            with pytest.raises(LinkError, match="in the air"):
                link.disarm()
            # and the autopilot itself refuses, whatever a client sends
            assert link.command(400, 0.0) != 0 and link.state().armed
            # in the guided mode, the climb rate is the setpoint's: hold 5 m, then climb
            if kind == "px4-copter":
                link.start_guided()
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2.0:
                link.send_setpoint(0.0, 0.0, 1.0)
                t1 = time.monotonic()
                truth.wait_for(lambda s, t1=t1: s[-1]["rx"] > t1 + 0.04, 1.0)
            assert _z(truth, sysid) > 6.0
            link.land()
            assert truth.wait_for(lambda s: not s[-1]["armed"], 30.0), truth.of(sysid)[-1]
            last = truth.of(sysid)[-1]
            assert last["landed"] and last["z"] < 0.1
        finally:
            link.close()


@pytest.mark.parametrize("kind, expect", [("ardupilot-copter", "ardupilot-rover"),
                                          ("ardupilot-copter", "px4"),
                                          ("px4-rover", "copter")])
def test_a_vehicle_contradicting_the_fleet_file_is_refused(truth, kind, expect):
    port = free_udp_port()
    with mock_vehicle(8, kind, [f"udpout:127.0.0.1:{port}"], truth.port):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=8, expect_kind=expect)
        try:
            with pytest.raises(LinkError, match=f"is a {kind} .* say {expect}"):
                link.connect(10.0)
        finally:
            link.close()


def test_ardupilot_copter_modes_are_copters_numbers(truth):
    """ArduCopter's GUIDED is 4 (Rover's 15 would be AUTOTUNE on a copter)."""
    port = free_udp_port()
    with mock_vehicle(9, "ardupilot-copter", [f"udpout:127.0.0.1:{port}"], truth.port):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=9)
        try:
            link.connect(10.0)
            assert link.flavour is fl.ARDUPILOT_COPTER
            link.set_mode("GUIDED")
            with link._cv:
                assert link._custom_mode == 4
            link.hold()
            assert link.state().mode == "BRAKE"
        finally:
            link.close()


@pytest.mark.parametrize("kind, param, good", [("px4-copter", "COM_LOW_BAT_ACT", 3),
                                               ("ardupilot-copter", "BATT_FS_LOW_ACT", 2)])
def test_preflight_wants_a_copter_battery_failsafe_that_acts(truth, kind, param, good):
    """Both autopilots default to a battery warning only: a no-go for a copter, naming the
    parameter; set to an action it is a go. The battery level is read from SYS_STATUS."""
    from swarm.config import load_scenario
    from swarm.field.preflight import autopilot_rows

    sc = load_scenario("configs/paper-field-copters.toml")
    for value, ok in ((0, False), (good, True)):
        port = free_udp_port()
        with mock_vehicle(6, kind, [f"udpout:127.0.0.1:{port}"], truth.port,
                          extra=["--param", f"{param}={value}"]):
            link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=6)
            try:
                link.connect(10.0)
                with link._cv:  # SYS_STATUS comes at 1 Hz
                    assert link._cv.wait_for(lambda lk=link: lk.state().battery_pct == 100.0, 5.0)
                rows, _ = autopilot_rows(link, kind, sc)
            finally:
                link.close()
        by = {r.check: r for r in rows}
        assert by[f"param {param}"].ok is ok, by[f"param {param}"]
        assert by["battery"].ok and by["battery"].value == "100 %"
        assert by["vehicle kind"].ok and by["vehicle kind"].value == kind
