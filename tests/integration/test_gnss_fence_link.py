"""GNSS and the geofence over real MAVLink to mock_vehicle, both autopilots: GPS_RAW_INT in the
link's state, a fix loss each autopilot's way, the fence round trip by the mission protocol,
what arming and a breach do, and the preflight rows."""

from __future__ import annotations

import math
import time

import pytest

from swarm.config import load_scenario
from swarm.errors import LinkError, NoPositionYet
from swarm.field import geofence
from swarm.field.preflight import autopilot_rows
from swarm.vehicle.mavlink_link import MavlinkLink
from tests.conftest import ROOT
from tests.integration.procs import free_udp_port, mock_vehicle

pytestmark = pytest.mark.integration
FENCED = ROOT / "tests" / "configs" / "fence_exit.toml"  # x in [-20, 30], y in [-25, 30] m


def _link(port: int, sysid: int) -> MavlinkLink:
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=sysid)
    link.connect(10.0)
    return link


def _wait(pred, timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)  # polling the link's cache under a deadline
    return False


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_cold_start_is_waited_for_and_never_taken_for_a_position(autopilot):
    """Before its first fix an autopilot has no EKF origin: PX4 sends no position, ArduPilot
    the zero Location it caches, which the link took for a vehicle 4,717 km from the site;
    neither arms in a mode that needs a position, nor enters its guided mode armed."""
    port = free_udp_port()
    with mock_vehicle(7, autopilot, [f"udpout:127.0.0.1:{port}"], None, "3,4,0",
                      extra=["--gnss-ttff", "8"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=7)
        try:
            assert _wait(lambda: link.link_ok, 10.0)
            # no arming in a mode that needs a position: PX4's HOLD (AUTO_LOITER); ArduPilot's
            # GUIDED (its HOLD needs none)
            if autopilot == "ardupilot":
                link.set_mode("GUIDED")  # disarmed: any mode is taken
            with pytest.raises(LinkError, match="arm refused: (TEMPORARILY_REJECTED|FAILED)"):
                link.arm()
            assert _wait(lambda: ("Arming denied: Resolve system health failures first" if
                                  autopilot == "px4" else "PreArm: Need Position Estimate")
                         in link.statustexts)
            # and no guided mode: PX4's offboard signal needs a local velocity, ArduPilot
            # checks the mode's position needs once armed
            if autopilot == "ardupilot":
                link.set_mode("HOLD")
                link.arm()
            with pytest.raises(LinkError, match="refused: (TEMPORARILY_REJECTED|FAILED)"):
                link.start_guided(timeout_s=1.0)
            assert _wait(lambda: ("Offboard mode rejected: no setpoint stream" if autopilot ==
                                  "px4" else "Flight mode change failed") in link.statustexts)
            if autopilot == "ardupilot":
                link.disarm()
            # GPS_RAW_INT comes at 1 Hz: within 2.5 s there is one (no fix)
            with pytest.raises(NoPositionYet, match=r"system 7 is up but has no position "
                                                    r"within 2.5 s \(GNSS fix type 1, 0 sat"):
                link.connect(2.5)
            assert link.state() is None
            assert link.ekf_origin(timeout_s=0.5) is None
            waited: list[str] = []
            link.connect(1.0, wait_fix=lambda why: waited.append(why) is None)
            st = link.state()
            assert math.hypot(st.x_m - 3.0, st.y_m - 4.0) < 0.1
            assert _wait(lambda: link.state().fix_type == 6)
            assert waited and all("no position" in w for w in waited)
            if autopilot == "ardupilot":
                assert link.no_position > 0 and "zero positions" in waited[0]
            else:
                assert link.no_position == 0
            assert link.ekf_origin() is not None
        finally:
            link.close()


def test_the_mavsdk_link_waits_for_a_px4_cold_start():
    from swarm.vehicle.mavsdk_link import MavsdkLink

    port = free_udp_port()
    with mock_vehicle(7, "px4", [f"udpout:127.0.0.1:{port}"], None, "3,4,0",
                      extra=["--gnss-ttff", "6"]):
        link = MavsdkLink(f"udpin://127.0.0.1:{port}", sysid=7)
        try:
            waited: list[str] = []
            link.connect(2.5, wait_fix=lambda why: waited.append(why) is None)
            st = link.state()
            assert math.hypot(st.x_m - 3.0, st.y_m - 4.0) < 0.1
            assert waited and "(GNSS fix type 1, 0 satellites)" in waited[0]
        finally:
            link.close()


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_gps_raw_int_reaches_the_link_and_a_fix_loss_is_each_autopilots(autopilot):
    port = free_udp_port()
    with mock_vehicle(7, autopilot, [f"udpout:127.0.0.1:{port}"], None, "0,0,0",
                      extra=["--gnss", "rtk", "--gnss-fault", "loss@0.5+3"]):
        link = _link(port, 7)
        try:
            assert _wait(lambda: link.state().fix_type == 6)
            st = link.state()
            assert (st.h_acc_m, st.satellites) == (0.02, 22)
            link.arm()  # faults are timed from the first arming
            assert _wait(lambda: link.state().fix_type == 1)
            t_lost = link.state().t_s
            time.sleep(1.0)  # the loss lasts 3 s: look at what comes meanwhile
            st = link.state()
            if autopilot == "px4":  # EKF2 stops publishing the global position
                assert st.t_s == t_lost
            else:  # ArduPilot goes on sending its dead-reckoned estimate
                assert st.t_s > t_lost + 0.5
            assert _wait(lambda: link.state().fix_type == 6, 5.0)
            assert link.state().t_s > t_lost + 2.0
        finally:
            link.close()


@pytest.mark.parametrize("autopilot, breach_mode", [("px4", "HOLD"), ("ardupilot", "RTL")])
def test_the_fence_round_trips_and_a_breach_gets_the_autopilots_action(autopilot, breach_mode):
    sc = load_scenario(FENCED)
    port = free_udp_port()
    with mock_vehicle(8, autopilot, [f"udpout:127.0.0.1:{port}"], None, "27,0,0",
                      extra=["--config", str(FENCED), "--agent", "1"]):
        link = _link(port, 8)
        try:
            rows = {r.check: r for r in autopilot_rows(link, autopilot, sc)[0]}
            assert not rows["geofence on the vehicle"].ok  # nothing uploaded yet
            assert rows["geofence on the vehicle"].value == "0 vertices (differs)"
            done = geofence.install(link, sc)
            assert done[0] == "fence of 4 vertices uploaded and read back"
            rows = {r.check: r for r in autopilot_rows(link, autopilot, sc)[0]}
            assert rows["geofence on the vehicle"].ok, rows["geofence on the vehicle"]
            assert rows["EKF origin"].ok and rows["EKF origin"].value.startswith("27.0 m")
            assert rows["GNSS fix"].ok and rows["GNSS accuracy"].ok
            if autopilot == "ardupilot":  # install enabled the fence
                assert rows["param FENCE_ENABLE"].ok and rows["param FENCE_TYPE"].ok
                assert link.read_params(["FENCE_ENABLE"])["FENCE_ENABLE"] == 1.0
            else:
                assert rows["param GF_ACTION"].ok
            # 3 m from the east side, driving east: the autopilot's breach action takes over
            link.arm()
            link.start_guided()
            deadline = time.monotonic() + 10
            while link.state().mode == link.flavour.guided_mode and time.monotonic() < deadline:
                link.send_setpoint(1.5, 0.0)
                time.sleep(0.05)  # the setpoint stream's own rate
            assert link.state().mode == breach_mode
            assert any(t.startswith("Geofence breached: polygon") for t in link.statustexts)
        finally:
            link.close()


@pytest.mark.parametrize("autopilot, breach_mode", [("px4", "HOLD"), ("ardupilot", "RTL")])
def test_a_breach_is_the_estimates_not_the_truths(autopilot, breach_mode):
    """Both autopilots check the fence on their estimate (PX4's navigator position, ArduPilot's
    AHRS): a GNSS glitch of 5 m east, 1 s after arming, takes a vehicle standing 3 m inside the
    east side over it, and the breach action comes although it has not moved."""
    sc = load_scenario(FENCED)
    port = free_udp_port()
    with mock_vehicle(10, autopilot, [f"udpout:127.0.0.1:{port}"], None, "27,0,0",
                      extra=["--config", str(FENCED), "--agent", "1",
                             "--gnss-fault", "glitch:5,0@1+60"]):
        link = _link(port, 10)
        try:
            geofence.install(link, sc)
            link.arm()
            link.start_guided()
            deadline = time.monotonic() + 8
            while link.state().mode == link.flavour.guided_mode and time.monotonic() < deadline:
                link.send_setpoint(0.0, 0.0)  # standing still
                time.sleep(0.05)  # the setpoint stream's own rate
            st = link.state()
            assert st.mode == breach_mode
            assert any(t.startswith("Geofence breached: polygon") for t in link.statustexts)
            assert st.x_m == pytest.approx(32.0, abs=0.3)  # the estimate it reports, outside
        finally:
            link.close()


@pytest.mark.parametrize("autopilot, refusal", [("px4", "DENIED"), ("ardupilot", "FAILED")])
def test_arming_outside_the_fence_is_refused(autopilot, refusal):
    sc = load_scenario(FENCED)
    port = free_udp_port()
    with mock_vehicle(9, autopilot, [f"udpout:127.0.0.1:{port}"], None, "35,0,0",
                      extra=["--config", str(FENCED), "--agent", "1"]):
        link = _link(port, 9)
        try:
            geofence.install(link, sc)
            with pytest.raises(LinkError, match=f"arm refused: {refusal}"):
                link.arm()
        finally:
            link.close()
