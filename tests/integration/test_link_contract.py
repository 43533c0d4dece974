"""The ``VehicleLink`` contract, the same tests for both backends (pymavlink and MAVSDK 4)
against a PX4 rover mock over real MAVLink on 127.0.0.1."""

from __future__ import annotations

import json
import math
import os
import select
import signal
import sys
import time

import pytest

from swarm.errors import LinkError
from tests.integration.procs import Truth, free_udp_port, mock_vehicle, process

pytestmark = pytest.mark.integration
BACKENDS = ["pymavlink", "mavsdk"]


@pytest.fixture
def truth():
    t = Truth()
    yield t
    t.close()


def _link(backend: str, port: int, sysid: int, watchdog_s: float):
    if backend == "mavsdk":
        from swarm.vehicle.mavsdk_link import MavsdkLink

        return MavsdkLink(f"udpin:127.0.0.1:{port}", sysid, watchdog_s=watchdog_s)
    from swarm.vehicle.mavlink_link import MavlinkLink

    return MavlinkLink(f"udpin:127.0.0.1:{port}", sysid, watchdog_s=watchdog_s)


def _line(proc, marker: bytes, timeout_s: float) -> bool:
    """Read proc's output (MAVSDK logs there too) until a line holding marker, or timeout_s."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        ready, _, _ = select.select([proc.stdout], [], [], left)
        if not ready:
            return False
        line = proc.stdout.readline()
        if not line:
            return False
        if marker in line:
            return True
    return False


def _until(pred, timeout_s: float) -> bool:
    """Poll the link's own state cache (both backends update it on their threads)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)  # polling a cache, bounded by the deadline
    return pred()


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_link_contract(truth, backend):
    """connect -> ENU state -> typed parameters -> arm -> guided -> moves -> a refusal is a
    LinkError -> the watchdog hands over when setpoints stop -> hold -> disarm."""
    port = free_udp_port()
    sysid = 11
    with mock_vehicle(sysid, "px4", [f"udpout:127.0.0.1:{port}"], truth.port, "3,-2,90"):
        link = _link(backend, port, sysid, watchdog_s=0.1)
        try:
            link.connect(15.0)
            assert link.flavour.kind == "px4-rover"
            st = link.state()
            assert (st.x_m, st.y_m) == pytest.approx((3.0, -2.0), abs=0.05)
            assert st.heading_rad == pytest.approx(math.pi / 2, abs=0.02)  # north, ENU
            # SYS_STATUS (1 Hz): the autopilot's pre-arm verdict, passing in HOLD with a fix
            assert _until(lambda: link.state().prearm_ok is True, 3.0), link.state().prearm_ok
            # the loop steps on a fresh position: wait_state counts them, and times out
            seen = link.wait_state(0, 2.0)
            assert seen >= 1 and link.wait_state(seen, 2.0) > seen
            t0 = time.monotonic()
            assert link.wait_state(10**9, 0.05) < 10**9 and time.monotonic() - t0 < 1.0
            assert link.read_params(["COM_OBL_RC_ACT"])["COM_OBL_RC_ACT"] == 5.0  # an INT32
            link.arm()
            assert _until(lambda: link.state().armed, 3.0)
            link.send_setpoint(1.0, 0.0)
            link.start_guided()
            assert _until(lambda: link.state().guided and link.state().mode == "OFFBOARD", 3.0)
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:  # the control loop
                link.send_setpoint(1.0, 0.0)
                t1 = time.monotonic()
                truth.wait_for(lambda s, t1=t1: s[-1]["rx"] > t1 + 0.04, 1.0)
            assert truth.of(sysid)[-1]["v"] > 0.8
            with pytest.raises(LinkError):
                link.takeoff(5.0)  # a rover: refused, as a LinkError
            t_last = time.monotonic()  # the loop stalls: no more setpoints
            assert truth.wait_for(lambda s: any(x["rx"] > t_last and x["mode"] == "HOLD"
                                                for x in s), 3.0)
            t_hold = next(x["rx"] for x in truth.of(sysid) if x["rx"] > t_last and
                          x["mode"] == "HOLD")
            # pymavlink sends two zero setpoints and stops streaming, and PX4's COM_OF_LOSS_T
            # acts; MAVSDK, which cannot pause its stream, zeroes it and leaves offboard
            # itself: either way within the watchdog + 2 periods + 1 s + 0.3 s
            assert t_hold - t_last <= 0.1 + 0.1 + 1.3
            assert link.watchdog_trips >= 1
            assert _until(lambda: link.state().mode == "HOLD" and not link.state().guided, 3.0)
            link.hold()
            link.disarm()
            assert _until(lambda: not link.state().armed, 3.0)
        finally:
            link.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_mode_the_link_did_not_choose_is_kept(truth, backend):
    """The pilot flips the mode switch (POSCTL) while the link streams; the control loop then
    stops, as the agent does once it sees the takeover. Neither backend's watchdog may change
    the mode: MAVSDK's offboard.stop() would switch the vehicle to HOLD under the pilot."""
    port = free_udp_port()
    sysid = 14
    with mock_vehicle(sysid, "px4", [f"udpout:127.0.0.1:{port}"], truth.port,
                      "3,-2,90") as mock:
        link = _link(backend, port, sysid, watchdog_s=0.1)
        try:
            link.connect(15.0)
            link.arm()
            link.send_setpoint(1.0, 0.0)
            link.start_guided()
            assert _until(lambda: link.state().mode == "OFFBOARD", 3.0)
            t_end = time.monotonic() + 0.5
            while time.monotonic() < t_end:  # the control loop drives
                link.send_setpoint(1.0, 0.0)
                link.wait_state(link.wait_state(0, 1.0), 1.0)
            os.kill(mock.pid, signal.SIGUSR1)  # the pilot's mode switch
            deadline = time.monotonic() + 3.0
            while True:  # the loop runs until it sees the takeover
                link.send_setpoint(1.0, 0.0)
                if _until(lambda: link.state().mode == "POSCTL", 0.05):
                    break
                assert time.monotonic() < deadline, link.state().mode
            t_stop = time.monotonic()
            # past the watchdog and the autopilot's setpoint timeout (1 s), with a margin
            changed = truth.wait_for(lambda s: any(x["rx"] > t_stop and x["mode"] != "POSCTL"
                                                   for x in s if x["sysid"] == sysid), 2.5)
            assert not changed, [x["mode"] for x in truth.of(sysid) if x["rx"] > t_stop]
            assert link.state().mode == "POSCTL"
        finally:
            link.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_frozen_control_process_does_not_take_its_vehicle_back(truth, backend):
    """The whole control process stands still (SIGSTOP) for 2.5 s while it drives: PX4 holds
    after COM_OF_LOSS_T. Thawed, the loop sends again without looking at the mode (as an
    agent's first step after a freeze does: the heartbeats are not read yet). PX4's hold is a
    mode fallback that a setpoint ends, so the link must refuse them until it has read the
    mode: the vehicle stays in HOLD. (MAVSDK's own thread may resend its last setpoint at the
    thaw before anything of ours runs: a known gap, given 0.5 s here.)"""
    port = free_udp_port()
    sysid = 15
    with mock_vehicle(sysid, "px4", [f"udpout:127.0.0.1:{port}"], truth.port), \
            process([sys.executable, "-m", "tests.integration.link_driver", backend,
                     f"udpin:127.0.0.1:{port}", str(sysid), "6"]) as driver:
        assert _line(driver, b"driving", 30.0), "the driver did not start"
        assert truth.wait_for(lambda s: any(x["sysid"] == sysid and x["mode"] == "OFFBOARD" and
                                            x["v"] > 0.5 for x in s), 5.0)
        os.kill(driver.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        try:
            assert truth.wait_for(lambda s: any(x["rx"] > t_stop and x["mode"] == "HOLD"
                                                for x in s if x["sysid"] == sysid), 3.0)
            # the freeze's length, paced by ground-truth samples
            truth.wait_for(lambda s: s[-1]["rx"] > t_stop + 2.5, 5.0)
        finally:
            os.kill(driver.pid, signal.SIGCONT)
        t_thaw = time.monotonic()
        driver.wait(timeout=30.0)
        report = json.loads(next(ln for ln in driver.stdout.read().decode().splitlines()[::-1]
                                 if ln.startswith("{")))
    grace = 0.5 if backend == "mavsdk" else 0.0
    after = [x for x in truth.of(sysid) if x["rx"] > t_thaw + grace]
    assert after and {x["mode"] for x in after} == {"HOLD"}, sorted({x["mode"] for x in after})
    # the pymavlink link's watchdog never leaves offboard by itself: its refusals kept the
    # hold; MAVSDK's watchdog, if it runs first at the thaw, leaves offboard (HOLD, chosen)
    assert backend == "mavsdk" or report["refused"] >= 1, report


@pytest.mark.parametrize("backend", BACKENDS)
def test_no_autopilot_is_a_link_error(backend):
    link = _link(backend, free_udp_port(), 12, watchdog_s=0.1)
    try:
        t0 = time.monotonic()
        with pytest.raises(LinkError, match="12|autopilot|heartbeat"):
            link.connect(2.0)
        assert time.monotonic() - t0 < 6.0
    finally:
        link.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_gnss_origin_and_fence_through_either_backend(backend):
    """GPS_RAW_INT's fix, accuracy and satellites; the EKF origin; a fence uploaded and read
    back by the mission protocol (pymavlink by hand, MAVSDK by its geofence plugin)."""
    port = free_udp_port()
    fence = [(47.3975, 8.5453), (47.3975, 8.5466), (47.3981, 8.5466), (47.3981, 8.5453)]
    with mock_vehicle(13, "px4", [f"udpout:127.0.0.1:{port}"], None, "3,-2,90",
                      extra=["--gnss", "rtk"]):
        link = _link(backend, port, 13, watchdog_s=0.1)
        try:
            link.connect(15.0)
            # MAVSDK hands GPS_RAW_INT's fix and its accuracy to two subscriptions, one after
            # the other: wait for both
            assert _until(lambda: link.state().fix_type == 6
                          and math.isfinite(link.state().h_acc_m), 5.0)
            st = link.state()
            assert st.h_acc_m == pytest.approx(0.02) and st.satellites == 22
            origin = link.ekf_origin()
            assert origin is not None
            from swarm.config import DEFAULT_DATUM
            from swarm.geodesy import geodetic_to_enu

            e, n, _ = geodetic_to_enu(*origin, DEFAULT_DATUM)
            assert (e, n) == pytest.approx((3.0, -2.0), abs=0.02)  # where it powered up
            link.upload_fence(fence)
            from swarm.vehicle.fence_items import same_polygon

            assert same_polygon(link.download_fence(), fence)
        finally:
            link.close()


@pytest.mark.parametrize("autopilot, backend", [("px4", "pymavlink"), ("px4", "mavsdk"),
                                                ("ardupilot", "pymavlink")])
def test_a_vehicle_left_in_rtl_is_armed_by_way_of_its_arm_mode(truth, autopilot, backend):
    """A vehicle that came back by RTL stays in it, disarmed, and neither autopilot arms there
    (PX4: "Mode not suitable for arming", ArduPilot Rover: "Mode not armable"): the pymavlink
    link switches to the flavour's arm mode (HOLD) first, so the agent's next engage arms;
    MAVSDK's Action.arm does the same by itself (action_impl.cpp need_hold_before_arm)."""
    from pymavlink import mavutil

    from swarm.vehicle import flavours as fl

    port, gcs_port = free_udp_port(), free_udp_port()
    sysid = 16
    f = fl.FLAVOURS[autopilot]
    with mock_vehicle(sysid, autopilot, [f"udpout:127.0.0.1:{port}",
                                         f"udpout:127.0.0.1:{gcs_port}"], truth.port, "1,1,0"):
        gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
        link = _link(backend, port, sysid, watchdog_s=0.1)
        try:
            assert gcs.wait_heartbeat(timeout=10) is not None
            gcs.mav.command_long_send(sysid, 1, 176, 0, *f.set_mode_params("RTL", False),
                                      0, 0, 0, 0)  # the operator's RTL, as after a return
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            assert ack is not None and ack.command == 176 and ack.result == 0, ack
            link.connect(15.0)
            assert _until(lambda: link.state().mode in ("RTL", "RETURN_TO_LAUNCH"), 3.0)
            link.arm()
            assert _until(lambda: link.state().armed, 3.0)
            assert link.state().mode == f.arm_mode
            assert truth.wait_for(lambda s: any(x["sysid"] == sysid and x["armed"]
                                                and x["mode"] == f.arm_mode for x in s), 3.0)
        finally:
            link.close()
            gcs.close()


@pytest.mark.parametrize("autopilot, backend", [("px4", "pymavlink"), ("px4", "mavsdk"),
                                                ("ardupilot", "pymavlink")])
def test_a_mode_somebody_else_sets_is_read_as_it_changes(truth, autopilot, backend):
    """A pilot's switch or a failsafe changes the mode under the agent: the link must read it
    within a control period or so, not at the next 1 Hz heartbeat. PX4 sends its heartbeat at
    1 Hz only, but CURRENT_MODE on every mode change once the link raised its interval
    (0.5 Hz by default); ArduPilot announces a mode change with a heartbeat. Six changes from
    a second MAVLink port (a ground station's), each timed from its COMMAND_ACK; by the 1 Hz
    heartbeat alone each would wait up to 1 s (about 0.5 s on average)."""
    from swarm.vehicle import flavours as fl
    from swarm.vehicle.mavlink_env import mavutil

    port, gcs_port = free_udp_port(), free_udp_port()
    sysid = 17
    f = fl.FLAVOURS[autopilot]
    modes = (["POSCTL", "HOLD", "MANUAL", "HOLD", "POSCTL", "HOLD"] if autopilot == "px4"
             else ["MANUAL", "HOLD", "ACRO", "HOLD", "MANUAL", "HOLD"])
    names = {"RTL": ("RTL", "RETURN_TO_LAUNCH")}
    with mock_vehicle(sysid, autopilot, [f"udpout:127.0.0.1:{port}",
                                         f"udpout:127.0.0.1:{gcs_port}"], truth.port):
        gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
        link = _link(backend, port, sysid, watchdog_s=0.1)
        try:
            assert gcs.wait_heartbeat(timeout=10) is not None
            link.connect(15.0)
            late = []
            for k, mode in enumerate(["MANUAL"] + modes):  # the first warms the stream up
                gcs.mav.command_long_send(sysid, 1, 176, 0, *f.set_mode_params(mode, False),
                                          0, 0, 0, 0)
                ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
                assert ack is not None and ack.command == 176 and ack.result == 0, ack
                t_ack = time.monotonic()
                assert _until(lambda m=mode: link.state().mode in names.get(m, (m,)), 3.0), \
                    (mode, link.state().mode)
                if k:
                    late.append(time.monotonic() - t_ack)
            print("mode read after its ACK, s:", [round(x, 3) for x in late])
            assert max(late) < 0.25, late
        finally:
            link.close()
            gcs.close()
