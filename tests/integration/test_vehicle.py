"""mock_vehicle and the vehicle links as real processes over UDP on 127.0.0.1."""

from __future__ import annotations

import contextlib
import math
import time

import numpy as np
import pytest

from swarm.errors import LinkError
from swarm.vehicle.mavlink_link import MavlinkHub, MavlinkLink
from tests.integration.procs import Truth, free_udp_port, mock_vehicle

pytestmark = pytest.mark.integration
# these tests are the control loop and hold one setpoint for seconds: the link's setpoint
# watchdog (which stops the stream 0.1 s after the newest setpoint by default) is set long
HELD = 30.0


@pytest.fixture
def truth():
    t = Truth()
    yield t
    t.close()


def fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares circle (centre, radius)."""
    A = np.c_[2 * xy, np.ones(len(xy))]
    b = (xy**2).sum(1)
    c, *_ = np.linalg.lstsq(A, b, rcond=None)
    centre = c[:2]
    return centre, float(np.sqrt(c[2] + centre @ centre))


def _circle_check(samples: list[dict], v: float, w: float) -> None:
    xy = np.array([[s["x"], s["y"]] for s in samples])
    th = np.unwrap([s["theta"] for s in samples])
    _, r = fit_circle(xy)
    assert r == pytest.approx(v / abs(w), rel=0.05)
    # the right way round: heading grows for w > 0 (counter-clockwise, ENU)
    assert np.sign(th[-1] - th[0]) == np.sign(w)


def _steady(samples: list[dict], v: float) -> list[dict]:
    return [s for s in samples if s["armed"] and abs(s["v"] - v) < 0.02 * v + 1e-3]


def _every_period(truth, seconds: float, send) -> None:
    """Call send() about every 40 ms for ``seconds``: a control loop, paced by the arrival of
    ground-truth samples (a bounded wait on each), not by sleeping."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        send()
        t1 = time.monotonic()
        truth.wait_for(lambda s, t1=t1: s[-1]["rx"] > t1 + 0.04, 1.0)


def _make_link(backend: str, port: int, sysid: int):
    if backend == "mavsdk":
        from swarm.vehicle.mavsdk_link import MavsdkLink

        return MavsdkLink(f"udpin://127.0.0.1:{port}", sysid=sysid)
    return MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=sysid, watchdog_s=HELD)


@pytest.mark.parametrize("backend", ["mavsdk", "pymavlink"])
def test_px4_rover_turns_by_velocity_vector_with_either_backend(truth, backend):
    """A PX4 rover ignores yaw rate in offboard: both links send (v, w) as a velocity whose
    bearing leads the heading by w / yaw_p, streamed every period as the agent does; the rover
    drives a circle of radius about v / |w|, turning the right way."""
    port = free_udp_port()
    with mock_vehicle(1, "px4", [f"udpout:127.0.0.1:{port}"], truth.port, "2,3,0"):
        link = _make_link(backend, port, 1)
        try:
            link.connect(15.0)
            st = link.state()
            assert (st.x_m, st.y_m) == pytest.approx((2.0, 3.0), abs=0.05)
            assert st.heading_rad == pytest.approx(0.0, abs=0.02)
            link.arm()
            v, w = 1.0, -0.5  # a right turn: clockwise in ENU
            link.send_setpoint(v, w)
            link.start_guided()
            t0 = time.monotonic()
            _every_period(truth, 6.0, lambda: link.send_setpoint(v, w))  # the control loop
            st = link.state()
            assert st.mode == "OFFBOARD" and st.armed
            link.hold()
        finally:
            link.close()
    samples = [s for s in _steady(truth.of(1), v) if s["rx"] > t0 + 1.5]
    assert len(samples) > 200
    xy = np.array([[s["x"], s["y"]] for s in samples])
    th = np.unwrap([s["theta"] for s in samples])
    _, r = fit_circle(xy)
    # the bearing leads the heading sample carried forward to the send (frames.rover_velocity_
    # ned): measured radii 2.12-2.23 m for v / |w| = 2 m at the SIH airframe's RO_YAW_P 5,
    # 2.45-2.48 m with the heading up to a telemetry period old
    assert r == pytest.approx(v / abs(w), rel=0.2)
    assert np.sign(th[-1] - th[0]) == np.sign(w)


def test_px4_rover_ignores_yaw_rate_and_px4_rejects_offset_frames(truth):
    """Raw MAVLink: BODY_NED forward 1 m/s with a yaw rate drives a PX4 rover straight; frame 9
    (BODY_OFFSET_NED, which ArduPilot takes) is dropped with PX4's critical STATUSTEXT."""
    port = free_udp_port()
    with mock_vehicle(24, "px4", [f"udpout:127.0.0.1:{port}"], truth.port, "0,0,0",
                      extra=["--lag", "0.02", "--max-accel", "50"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=24, watchdog_s=HELD)
        try:
            link.connect(10.0)
            link.arm()
            link.start_guided()
            link.stop_stream()
            _every_period(truth, 2.0, lambda: link.hub.send(24, lambda m: (
                m.set_position_target_local_ned_send(0, 24, 1, 8, 1479, 0, 0, 0, 1.0, 0, 0, 0, 0,
                                                     0, 0, 0.8))))
            last = truth.of(24)[-1]
            assert last["v"] == pytest.approx(1.0, abs=0.05) and abs(last["w"]) < 1e-6
            assert abs(last["theta"]) < 1e-6
            link.hub.send(24, lambda m: m.set_position_target_local_ned_send(
                0, 24, 1, 9, 1479, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0.0))
            with link._cv:
                assert link._cv.wait_for(lambda: any(
                    t == "SET_POSITION_TARGET_LOCAL_NED coordinate frame 9 unsupported"
                    for t in link.statustexts), 3.0)  # 58 characters: two chunks
        finally:
            link.close()


def test_pymavlink_ardupilot_guided_circle(truth):
    port = free_udp_port()
    with mock_vehicle(2, "ardupilot", [f"udpout:127.0.0.1:{port}"], truth.port, "0,0,45"):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=2, watchdog_s=HELD)
        try:
            link.connect(10.0)
            assert link.flavour.name == "ardupilot"
            st = link.state()
            assert st.heading_rad == pytest.approx(math.radians(45), abs=0.02)
            link.arm()
            link.start_guided()
            assert link.state().mode == "GUIDED"
            v, w = 1.5, 0.6  # counter-clockwise
            link.send_setpoint(v, w)
            t0 = time.monotonic()
            assert truth.wait_for(lambda s: len([x for x in s if x["rx"] > t0 + 1.0]) > 500,
                                  timeout_s=15.0)
            link.hold()
            assert link.state().mode == "HOLD"
        finally:
            link.close()
    samples = [s for s in _steady(truth.of(2), v) if s["rx"] > t0 + 1.0]
    assert len(samples) > 200
    _circle_check(samples, v, w)


def _last_setpoint_then_stop(truth, link, sysid: int, v: float) -> tuple[float, float]:
    """Stream, stop streaming, return (time of last setpoint, time the vehicle stopped), wall
    clock s: the stop at the instant of the mock's state (its truth stamp ``t``), not when the
    test's receiver got it (under load that came up to 0.2 s later)."""
    link.send_setpoint(v, 0.0)
    assert truth.wait_for(lambda s: any(x["sysid"] == sysid and x["v"] > 0.9 * v for x in s),
                          timeout_s=10.0)
    link.stop_stream()
    t_last = time.time()
    assert truth.wait_for(lambda s: any(x["sysid"] == sysid and x["t"] > t_last and
                                        x["v"] < 0.8 * v for x in s), timeout_s=10.0)
    stopped = next(x["t"] for x in truth.of(sysid) if x["t"] > t_last and x["v"] < 0.8 * v)
    return t_last, stopped


def test_px4_failsafe_hold_after_1s(truth):
    port = free_udp_port()
    with mock_vehicle(3, "px4", [f"udpout:127.0.0.1:{port}"], truth.port,
                      extra=["--lag", "0.02", "--max-accel", "50"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=3, watchdog_s=HELD)
        try:
            link.connect(10.0)
            link.arm()
            link.start_guided()
            t_last, stopped = _last_setpoint_then_stop(truth, link, 3, 1.0)
            assert truth.wait_for(lambda s: any(x["sysid"] == 3 and x["mode"] == "HOLD"
                                                and x["t"] > t_last for x in s), 5.0)
            t_hold = next(x["t"] for x in truth.of(3) if x["t"] > t_last and x["mode"] == "HOLD")
            with link._cv:
                assert link._cv.wait_for(
                    lambda: any("Failsafe" in s for s in link.statustexts), timeout=2.0)
        finally:
            link.close()
    assert t_hold - t_last == pytest.approx(1.0, abs=0.15)
    assert stopped - t_last == pytest.approx(1.0, abs=0.2)


def _modes_while_driving(truth, link, t0: float, until: float) -> tuple[list, list[str]]:
    """Send (1 m/s, 0) every period until ``until`` (monotonic s): the modes the link read,
    each with its time after t0, and the autopilot's texts by then."""
    modes = []
    while time.monotonic() < until:  # a control loop, paced by the ground truth
        link.send_setpoint(1.0, 0.0)
        modes.append((time.monotonic() - t0, link.state().mode))
        t1 = time.monotonic()
        truth.wait_for(lambda s, t1=t1: s[-1]["rx"] > t1 + 0.04, 1.0)
    with link._cv:
        return modes, list(link.statustexts)


@pytest.mark.parametrize("except_offboard", [True, False])
def test_a_px4_rovers_rc_lost_in_offboard_fails_safe_unless_excepted(truth, except_offboard):
    """The pilot's transmitter goes out of range 1 s after arming while the rover drives in
    OFFBOARD. With the swarm's COM_RCL_EXCEPT (bit 2, what preflight requires) it drives on;
    with PX4's own 0 it holds after COM_RC_LOSS_T (0.5 s), says so, and returns after
    COM_FAIL_ACT_T (1 s here): the link reads both modes."""
    port = free_udp_port()
    extra = ["--rc-loss", "1", "--param", "COM_FAIL_ACT_T=1"]
    if not except_offboard:
        extra += ["--param", "COM_RCL_EXCEPT=0"]
    with mock_vehicle(5, "px4", [f"udpout:127.0.0.1:{port}"], truth.port, extra=extra):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=5, watchdog_s=HELD)
        try:
            link.connect(10.0)
            link.send_setpoint(1.0, 0.0)
            link.arm()
            t_armed = time.monotonic()
            link.start_guided()
            modes, texts = _modes_while_driving(truth, link, t_armed, t_armed + 4.0)
        finally:
            link.close()
    if except_offboard:
        assert all(m == "OFFBOARD" for t, m in modes if t > 1.0), modes
        assert not any("Failsafe" in t for t in texts), texts
        return
    # t_armed is the arm's confirmation, up to a heartbeat request (0.2 s) after the mock's
    t_hold = next(t for t, m in modes if m == "HOLD" and t > 1.0)
    t_rtl = next(t for t, m in modes if m == "RTL")
    assert 1.2 <= t_hold <= 2.0 and 0.8 <= t_rtl - t_hold <= 1.3, (t_hold, t_rtl)
    assert all(m == "RTL" for t, m in modes if t > t_rtl), modes
    assert "Failsafe activated: entering Hold for 1 seconds" in texts, texts


@pytest.mark.parametrize("kind", ["ardupilot-rover", "ardupilot-copter"])
@pytest.mark.parametrize("set_up", [True, False])
def test_an_ardupilot_vehicles_rc_lost_in_guided_fails_safe_unless_set_up(truth, kind, set_up):
    """The pilot's transmitter goes out of range while the vehicle drives in GUIDED (a copter
    3 s after arming, in the air). Set up for the swarm (Rover FS_ACTION 0, Copter FS_OPTIONS
    20, what preflight requires) it drives on and says so; out of the box ArduCopter returns
    RC_FS_TIMEOUT (1 s) after the loss and ArduRover holds FS_TIMEOUT (1.5 s) later: the link
    reads the mode."""
    port = free_udp_port()
    copter = kind == "ardupilot-copter"
    at = 3.0 if copter else 1.0
    with mock_vehicle(6, kind, [f"udpout:127.0.0.1:{port}"], truth.port,
                      extra=["--rc-loss", f"{at:g}"], factory=not set_up):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=6, watchdog_s=HELD)
        try:
            link.connect(10.0)
            if copter:
                link.takeoff(2.0)
                t_armed = time.monotonic()
                assert truth.wait_for(lambda s: s[-1]["z"] > 1.9, 10.0)  # then set points
            else:
                link.arm()
                t_armed = time.monotonic()
                link.start_guided()
            modes, texts = _modes_while_driving(truth, link, t_armed + at, t_armed + at + 3.0)
        finally:
            link.close()
    if set_up:
        assert all(m == "GUIDED" for t, m in modes), modes
        assert ("Radio Failsafe - Continuing Guided Mode" if copter else "Radio Failsafe") \
            in texts, texts
        return
    # t_armed is the arm's confirmation, up to a heartbeat request (0.2 s) after the mock's
    left = next(t for t, m in modes if m != "GUIDED")
    want, mode = (1.0, "RTL") if copter else (2.5, "HOLD")
    assert want - 0.25 <= left <= want + 0.35, (left, modes)
    assert all(m == mode for t, m in modes if t > left), modes
    assert "Radio Failsafe" in texts, texts



@pytest.mark.parametrize("kind, text", [("ardupilot-rover", "PreArm: Radio failsafe on"),
                                        ("ardupilot-copter", "PreArm: RC not found")])
@pytest.mark.parametrize("fs_thr", [1, 0])
def test_an_ardupilot_vehicle_without_a_transmitter_arms_only_with_fs_thr_enable_0(
        truth, kind, text, fs_thr):
    """No RC transmitter at all (a swarm flown without one): ArduPilot's pre-arm checks fail,
    preflight's pre-arm row (SYS_STATUS) is a no-go, the link's arm is refused and the
    autopilot says why; with FS_THR_ENABLE 0 the same vehicle passes, arms and drives."""
    from swarm.config import load_scenario
    from swarm.field.preflight import autopilot_rows

    copter = kind == "ardupilot-copter"
    sc = load_scenario(f"configs/paper-field{'-copters' if copter else ''}.toml")
    port = free_udp_port()
    with mock_vehicle(8, kind, [f"udpout:127.0.0.1:{port}"], truth.port,
                      extra=["--no-rc", "--param", f"FS_THR_ENABLE={fs_thr}"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=8, watchdog_s=HELD)
        try:
            link.connect(10.0)
            # the radio failsafe comes on RC_FS_TIMEOUT (1 s) after power-on; SYS_STATUS at 1 Hz
            assert truth.wait_for(lambda s: s[-1]["t"] - s[0]["t"] > 1.5, 10.0)
            with link._cv:
                assert link._cv.wait_for(lambda: link.state().prearm_ok is (not fs_thr), 3.0)
            row = next(r for r in autopilot_rows(link, kind, sc)[0]
                       if r.check == "autopilot pre-arm checks")
            assert row.ok is (not fs_thr) and row.value.startswith(
                "failing" if fs_thr else "passing"), row
            if fs_thr:
                with pytest.raises(LinkError, match="arm refused: FAILED"):
                    link.arm()
                with link._cv:
                    assert link._cv.wait_for(lambda: text in link.statustexts, 2.0), \
                        list(link.statustexts)
            elif copter:
                link.takeoff(2.0)
                assert truth.wait_for(lambda s: s[-1]["z"] > 1.9, 10.0)
            else:
                link.arm()
                link.start_guided()
                _every_period(truth, 1.0, lambda: link.send_setpoint(1.0, 0.0))
                assert truth.wait_for(lambda s: s[-1]["v"] > 0.9, 5.0)
        finally:
            link.close()

def test_ardupilot_failsafe_stop_after_3s_stays_guided(truth):
    port = free_udp_port()
    with mock_vehicle(4, "ardupilot", [f"udpout:127.0.0.1:{port}"], truth.port,
                      extra=["--lag", "0.02", "--max-accel", "50"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=4, watchdog_s=HELD)
        try:
            link.connect(10.0)
            link.arm()
            link.start_guided()
            t_last, stopped = _last_setpoint_then_stop(truth, link, 4, 1.0)
            assert truth.wait_for(lambda s: any(x["sysid"] == 4 and x["t"] > stopped + 0.3
                                                for x in s), 5.0)
            assert link.state().mode == "GUIDED"
            assert any("target not received" in s for s in link.statustexts)
        finally:
            link.close()
    assert stopped - t_last == pytest.approx(3.0, abs=0.2)


def _braking(truth, link, sysid: int, v: float) -> float:
    """Drive at v m/s, then command 0: the deceleration (m/s^2) over the middle of the stop,
    from the ground truth."""
    _every_period(truth, 0.1, lambda: link.send_setpoint(v, 0.0))
    assert truth.wait_for(lambda s: s[-1]["v"] > 0.98 * v, 10.0)
    t_stop = time.monotonic()
    _every_period(truth, 0.1, lambda: link.send_setpoint(0.0, 0.0))
    assert truth.wait_for(lambda s: s[-1]["v"] < 0.02 * v, 10.0)
    fall = [(x["rx"], x["v"]) for x in truth.of(sysid)
            if x["rx"] > t_stop and 0.2 * v < x["v"] < 0.8 * v]
    (t0, v0), (t1, v1) = fall[0], fall[-1]
    return (v0 - v1) / (t1 - t0)


@pytest.mark.parametrize("params, decel", [([], 1.0), (["ATC_DECEL_MAX=3"], 3.0),
                                           (["ATC_ACCEL_MAX=2.5"], 2.5)])
def test_ardupilot_rover_slows_its_setpoint_at_atc_decel_max(truth, params, decel):
    """ArduPilot Rover ramps the speed it is sent at ATC_ACCEL_MAX (1 m/s^2 by default), and
    slows down at ATC_DECEL_MAX where that is set, whatever the motors could do (here 50
    m/s^2): what the agent's safety filter must be told (vehicle.max_accel)."""
    port = free_udp_port()
    with mock_vehicle(26, "ardupilot", [f"udpout:127.0.0.1:{port}"], truth.port,
                      extra=["--lag", "0.02", "--max-accel", "50",
                             *[x for p in params for x in ("--param", p)]]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=26, watchdog_s=HELD)
        try:
            link.connect(10.0)
            link.arm()
            link.start_guided()
            got = _braking(truth, link, 26, 2.0)
            link.hold()
        finally:
            link.close()
    # 20 Hz ground truth, UDP arrival times: a few percent
    assert got == pytest.approx(decel, rel=0.1)


@pytest.mark.parametrize("params, w", [([], 0.6 * 9.80665 / 3.0),
                                       (["ATC_TURN_MAX_G=2", "ATC_STR_RAT_MAX=60"],
                                        math.radians(60.0))])
def test_ardupilot_rover_turn_rate_is_capped_by_its_parameters(truth, params, w):
    """ArduPilot Rover caps the turn rate it is sent at ATC_STR_RAT_MAX and at the lateral
    acceleration ATC_TURN_MAX_G g (0.6 by default: 1.96 rad/s at 3 m/s), whatever is asked
    (here 3 rad/s): the agent's arcs must be planned with what it turns."""
    port = free_udp_port()
    with mock_vehicle(27, "ardupilot", [f"udpout:127.0.0.1:{port}"], truth.port,
                      extra=["--lag", "0.02", "--max-accel", "50", "--max-turn-rate", "360",
                             "--param", "ATC_ACCEL_MAX=0",
                             *[x for p in params for x in ("--param", p)]]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=27, watchdog_s=HELD)
        try:
            link.connect(10.0)
            link.arm()
            link.start_guided()
            _every_period(truth, 1.0, lambda: link.send_setpoint(3.0, 3.0))
            last = truth.of(27)[-1]
            link.hold()
        finally:
            link.close()
    assert last["v"] == pytest.approx(3.0, abs=0.05)
    assert last["w"] == pytest.approx(w, rel=0.03)


@pytest.mark.parametrize("params, accel_deg", [([], 120.0), (["ATC_STR_ACC_MAX=360"], 360.0)])
def test_ardupilot_rover_ramps_its_turn_rate_at_atc_str_acc_max(truth, params, accel_deg):
    """ArduPilot Rover changes the turn rate it is sent at most at ATC_STR_ACC_MAX deg/s^2
    (120 by default), whatever the steering could do (here 5000): what the agent's heading
    law must be planned with (vehicle.max_turn_accel_deg)."""
    port = free_udp_port()
    w = 3.0
    with mock_vehicle(28, "ardupilot", [f"udpout:127.0.0.1:{port}"], truth.port,
                      extra=["--lag", "0.02", "--max-turn-rate", "360", "--max-turn-accel",
                             "5000", "--param", "ATC_ACCEL_MAX=0", "--param",
                             "ATC_STR_RAT_MAX=0", *[x for p in params for x in ("--param", p)]]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=28, watchdog_s=HELD)
        try:
            link.connect(10.0)
            link.arm()
            link.start_guided()
            t_turn = time.monotonic()
            _every_period(truth, 0.1, lambda: link.send_setpoint(0.5, w))
            assert truth.wait_for(lambda s: s[-1]["w"] > 0.98 * w, 10.0)
            link.hold()
        finally:
            link.close()
    rise = [(x["rx"], x["w"]) for x in truth.of(28)
            if x["rx"] > t_turn and 0.2 * w < x["w"] < 0.8 * w]
    (t0, w0), (t1, w1) = rise[0], rise[-1]
    # 20 Hz ground truth, UDP arrival times
    assert (w1 - w0) / (t1 - t0) == pytest.approx(math.radians(accel_deg), rel=0.15)


def test_a_px4_rover_drives_only_set_up_and_within_its_rover_limits(truth):
    """PX4's rover modules over real MAVLink, the parameters set as a ground station does:
    with RO_YAW_RATE_LIM 0 (the firmware's default) the armed rover in OFFBOARD does not
    move; set, it drives; RO_SPEED_LIM caps the speed, RO_YAW_RATE_LIM the turn, and its
    turn rate grows at RO_YAW_ACCEL_LIM and shrinks at RO_YAW_DECEL_LIM."""
    port = free_udp_port()
    with mock_vehicle(30, "px4", [f"udpout:127.0.0.1:{port}"], truth.port, "0,0,0",
                      extra=["--lag", "0.02", "--max-turn-rate", "360", "--max-turn-accel",
                             "5000", "--max-accel", "50", "--param", "RO_YAW_RATE_LIM=0",
                             "--param", "RO_ACCEL_LIM=-1", "--param", "RO_DECEL_LIM=-1"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=30, watchdog_s=HELD)
        try:
            link.connect(10.0)
            link.arm()
            link.send_setpoint(1.0, 0.0)
            link.start_guided()
            _every_period(truth, 1.5, lambda: link.send_setpoint(1.0, 0.0))
            last = truth.of(30)[-1]
            assert last["mode"] == "OFFBOARD" and last["armed"] and last["v"] == 0.0
            link.set_param("RO_YAW_RATE_LIM", 60.0)
            link.set_param("RO_SPEED_LIM", 0.8)
            _every_period(truth, 1.5, lambda: link.send_setpoint(2.0, 0.0))
            assert truth.of(30)[-1]["v"] == pytest.approx(0.8, abs=0.01)
            link.set_param("RO_YAW_ACCEL_LIM", 90.0)
            link.set_param("RO_YAW_DECEL_LIM", 360.0)
            t_turn = time.monotonic()
            _every_period(truth, 2.0, lambda: link.send_setpoint(0.5, 3.0))
            w_cap = truth.of(30)[-1]["w"]
            t_straight = time.monotonic()
            _every_period(truth, 1.0, lambda: link.send_setpoint(0.5, 0.0))
            link.hold()
        finally:
            link.close()
    assert w_cap == pytest.approx(math.radians(60.0), rel=0.05)

    def slope(t_from: float, t_to: float, lo: float, hi: float) -> float:
        pts = [(x["rx"], x["w"]) for x in truth.of(30) if t_from < x["rx"] < t_to and
               lo * w_cap < x["w"] < hi * w_cap]
        (t0, w0), (t1, w1) = pts[0], pts[-1]
        return abs(w1 - w0) / (t1 - t0)

    # 20 Hz ground truth, UDP arrival times
    assert slope(t_turn, t_straight, 0.2, 0.8) == pytest.approx(math.radians(90.0), rel=0.2)
    assert slope(t_straight, math.inf, 0.05, 0.95) == pytest.approx(math.radians(360.0),
                                                                    rel=0.25)


@pytest.mark.parametrize("params, go", [([], False), (["ATC_STR_ACC_MAX=360"], True)])
def test_preflight_reads_an_ardupilot_rovers_limits_back(params, go):
    """Preflight's braking, turning and turn ramp rows from an ArduPilot rover's parameters
    read over MAVLink: out of the box it ramps turns at 120 deg/s^2, below the scenario's
    360 (a no-go); braking at 1 m/s^2 against the paper's 3 and 0.6 g at 3 m/s against 90
    deg/s are the others."""
    from swarm.config import load_scenario
    from swarm.field.preflight import braking_row, turn_ramp_row, turning_row
    from tests.conftest import PAPER

    sc = load_scenario(PAPER)
    port = free_udp_port()
    with mock_vehicle(29, "ardupilot", [f"udpout:127.0.0.1:{port}"],
                      extra=[x for p in params for x in ("--param", p)]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=29, watchdog_s=HELD)
        try:
            link.connect(10.0)
            f = link.flavour
            ramp, brake, turn = (turn_ramp_row(link, f, sc), braking_row(link, f, sc),
                                 turning_row(link, f, sc))
        finally:
            link.close()
    assert ramp.value == ("360 deg/s^2 (ATC_STR_ACC_MAX 360)" if go
                          else "120 deg/s^2 (ATC_STR_ACC_MAX 120)")
    assert ramp.expected == ">= vehicle.max_turn_accel_deg 360 deg/s^2" and ramp.ok == go
    assert brake.value == "1 m/s^2 (ATC_ACCEL_MAX 1, ATC_DECEL_MAX 0)" and not brake.ok
    assert turn.value.startswith("112.4 deg/s (ATC_STR_RAT_MAX 120") and turn.ok


def test_px4_refuses_offboard_without_stream():
    port = free_udp_port()
    with mock_vehicle(5, "px4", [f"udpout:127.0.0.1:{port}"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=5, watchdog_s=HELD)
        try:
            link.connect(10.0)
            link.arm()
            with pytest.raises(LinkError, match="TEMPORARILY_REJECTED"):
                link.set_mode("OFFBOARD")
            link.start_guided()  # prestreams first: accepted
            assert link.state().mode == "OFFBOARD"
        finally:
            link.close()


def test_the_link_asks_for_the_heartbeat_that_confirms_a_change():
    """PX4 shows an acknowledged mode or arming change only in its next 1 Hz heartbeat; the link
    asks for one (REQUEST_MESSAGE) instead of waiting up to 1 s for it."""
    port = free_udp_port()
    with mock_vehicle(6, "px4", [f"udpout:127.0.0.1:{port}"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=6, watchdog_s=HELD)
        try:
            link.connect(10.0)
            for change in (lambda: link.set_mode("MANUAL", timeout_s=0.7),
                           lambda: link.arm(timeout_s=0.7)):
                with link._cv:  # right after a periodic heartbeat: the next is 1 s away
                    t0 = link._hb_t
                    assert link._cv.wait_for(lambda t0=t0: link._hb_t > t0, timeout=3.0)
                change()
            assert link.state().mode == "MANUAL" and link._armed
        finally:
            link.close()


def test_the_prestream_counts_setpoints_not_time():
    """PX4 takes OFFBOARD only once setpoints arrive; the link's prestream waits for them to
    have gone out, not only for PRESTREAM_S to pass (found on a throttled machine: a process
    stalled through the whole prestream sent its mode request before any setpoint, PX4 refused
    OFFBOARD and the agent never engaged). A stream slower than the prestream (2 Hz: its first
    setpoint 0.5 s after the start, past PRESTREAM_S) shows the difference."""
    from swarm.vehicle.mavlink_link import PRESTREAM_S, PRESTREAM_SETPOINTS

    port = free_udp_port()
    with mock_vehicle(7, "px4", [f"udpout:127.0.0.1:{port}"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=7, watchdog_s=HELD,
                           setpoint_rate_hz=2.0)
        try:
            assert PRESTREAM_S < 1.0 / 2.0  # the first setpoint comes after it
            link.connect(10.0)
            link.arm()
            link.start_guided()
            assert link.state().mode == "OFFBOARD"
            assert link.sent_setpoints >= PRESTREAM_SETPOINTS
        finally:
            link.close()


def _until(cond, timeout_s: float) -> float:
    """Poll a link's own cache until cond() (bounded); the time it took, s."""
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout_s
        time.sleep(0.002)
    return time.monotonic() - t0


def test_the_mavsdk_link_asks_for_the_heartbeat_that_confirms_offboard():
    """MAVSDK's flight mode is the newest heartbeat's; PX4 sends one a second: the link asks
    for one (REQUEST_MESSAGE through MavlinkDirect) right after offboard.start (measured: OFFBOARD
    seen 1.0 s after it without asking, 0.01-0.02 s with)."""
    from swarm.vehicle.mavsdk_link import MavsdkLink

    port = free_udp_port()
    with mock_vehicle(5, "px4", [f"udpout:127.0.0.1:{port}"]):
        link = MavsdkLink(f"udpin://127.0.0.1:{port}", sysid=5)
        try:
            link.connect(10.0)
            link.arm()
            t_mode = link._mode_t
            _until(lambda: link._mode_t != t_mode, 3.0)  # a periodic heartbeat just came
            link.start_guided()
            assert _until(lambda: not link._unconfirmed, 3.0) < 0.5
            assert link._mode == "OFFBOARD"
        finally:
            link.close()


def test_several_mocks_one_port_no_cross_talk(truth):
    port = free_udp_port()
    hub = MavlinkHub(f"udpin:127.0.0.1:{port}")
    links = []
    try:
        with mock_vehicle(11, "ardupilot", [f"udpout:127.0.0.1:{port}"], truth.port, "0,0,0"), \
                mock_vehicle(12, "ardupilot", [f"udpout:127.0.0.1:{port}"], truth.port,
                             "10,0,90"):
            links = [MavlinkLink(sysid=s, hub=hub, watchdog_s=HELD) for s in (11, 12)]
            for ln in links:
                ln.connect(10.0)
            assert links[0].state().x_m == pytest.approx(0.0, abs=0.05)
            assert links[1].state().x_m == pytest.approx(10.0, abs=0.05)
            links[0].arm()
            links[0].start_guided()
            links[0].send_setpoint(1.0, 0.0)
            t0 = time.monotonic()
            assert truth.wait_for(lambda s: any(x["sysid"] == 11 and x["rx"] > t0 + 2.0
                                                for x in s), 10.0)
            # an ArduPilot rover boots in MANUAL (INITIAL_MODE 0)
            assert links[1].state().mode == "MANUAL" and not links[1].state().armed
    finally:
        for ln in links:
            ln.close()
        hub.close()
    moved = truth.of(11)[-1]
    still = truth.of(12)[-1]
    assert moved["x"] > 1.0
    assert (still["x"], still["y"]) == pytest.approx((10.0, 0.0), abs=1e-9)


def test_link_notices_killed_mock_and_reconnects():
    port = free_udp_port()
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=7, watchdog_s=HELD)
    try:
        with mock_vehicle(7, "px4", [f"udpout:127.0.0.1:{port}"]) as p:
            link.connect(10.0)
            assert link.link_ok
            p.kill()
            p.wait(5)
            t_kill = time.monotonic()
            with link._cv:
                assert link._cv.wait_for(lambda: link.lost_count == 1, timeout=5.0)
            # lost = 3 s after the last heartbeat, which came before the kill; checks at 20 Hz
            assert time.monotonic() - t_kill <= 3.1
        with mock_vehicle(7, "px4", [f"udpout:127.0.0.1:{port}"]):
            with link._cv:
                assert link._cv.wait_for(lambda: link.recovered_count == 1, timeout=10.0)
            assert link.link_ok
    finally:
        link.close()


def test_signing_vehicle_ignores_unsigned_obeys_signed(tmp_path, truth):
    key = bytes(range(32))
    kf = tmp_path / "key.bin"
    kf.write_bytes(key)
    port = free_udp_port()
    with mock_vehicle(8, "ardupilot", [f"udpout:127.0.0.1:{port}"], truth.port,
                      extra=["--signing-key", str(kf)]):
        unsigned = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=8, watchdog_s=HELD)
        try:
            # a receiver without a key reads the signed heartbeats, but ArduPilot streams
            # nothing more on this port until asked, and it ignores the unsigned request
            with pytest.raises(LinkError, match="sends heartbeats but no position or GNSS "):
                unsigned.connect(4.0)
            assert unsigned.flavour is not None and unsigned.state() is None
        finally:
            unsigned.close()
        _unsigned_refused_signed_obeyed(port, 8, key)


def _unsigned_refused_signed_obeyed(port: int, sysid: int, key: bytes) -> None:
    unsigned = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=sysid, watchdog_s=HELD)
    try:
        with pytest.raises(LinkError, match="not acknowledged"):
            unsigned.arm()
    finally:
        unsigned.close()
    signed = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=sysid, signing_key=key,
                         watchdog_s=HELD)
    try:
        signed.connect(10.0)
        signed.arm()
        assert signed.state().armed
    finally:
        signed.close()


def test_ardupilot_setpoint_rules_raw_mavlink(truth):
    """Accel not masked -> ignored with a STATUSTEXT; SET_ATTITUDE_TARGET = thrust x speed."""
    port = free_udp_port()
    with mock_vehicle(9, "ardupilot", [f"udpout:127.0.0.1:{port}"], truth.port,
                      extra=["--lag", "0.02", "--max-accel", "50", "--param", "CRUISE_SPEED=2",
                             "--param", "ATC_ACCEL_MAX=0"]):  # no setpoint ramp: at once
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=9, watchdog_s=HELD)
        try:
            link.connect(10.0)
            link.arm()
            link.start_guided()
            link.stop_stream()

            def raw(fn) -> None:
                link.hub.send(9, fn)

            raw(lambda m: m.set_position_target_local_ned_send(
                0, 9, 1, 8, 1479 & ~64, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0))  # ax not masked
            with link._cv:
                assert link._cv.wait_for(lambda: any("Ignoring SET_POSITION" in s for s in
                                                     link.statustexts), timeout=3.0)
            assert truth.of(9)[-1]["v"] == 0.0
            t0 = time.monotonic()
            for _ in range(20):  # thrust 0.5 of CRUISE_SPEED 2 m/s, yaw rate 0.4 rad/s NED
                raw(lambda m: m.set_attitude_target_send(0, 9, 1, 131, [1, 0, 0, 0], 0, 0, 0.4,
                                                         0.5))
                truth.wait_for(lambda s, t0=t0: s[-1]["rx"] > t0 + 0.03, 1.0)
                t0 = time.monotonic()
            last = truth.of(9)[-1]
            assert last["v"] == pytest.approx(1.0, abs=0.02)
            assert last["w"] == pytest.approx(-0.4, abs=0.01)  # NED clockwise = ENU negative
        finally:
            link.close()


def test_px4_takes_a_parameter_only_in_its_own_type():
    """PX4 refuses a PARAM_SET whose type is not the parameter's (a REAL32 write of the INT32
    COM_OBL_RC_ACT: "[pm] param types mismatch", nothing set) and one for a parameter it does
    not have; the link's typed set_param is taken. ArduPilot casts a REAL32 write of an
    integer parameter."""
    port, port2 = free_udp_port(), free_udp_port()
    with mock_vehicle(31, "px4", [f"udpout:127.0.0.1:{port}"]), \
            mock_vehicle(32, "ardupilot", [f"udpout:127.0.0.1:{port2}"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=31, watchdog_s=HELD)
        ap = MavlinkLink(f"udpin:127.0.0.1:{port2}", sysid=32, watchdog_s=HELD)
        try:
            link.connect(10.0)
            ap.connect(10.0)
            for name, value in (("COM_OBL_RC_ACT", 2.0), ("NO_SUCH_PARAM", 1.0)):
                link.hub.send(31, lambda m, n=name, v=value: m.param_set_send(
                    31, 1, n.encode(), v, 9))  # REAL32, as pymavlink's MAVParmDict sends
            with link._cv:
                assert link._cv.wait_for(lambda: sum(
                    "param types mismatch param: COM_OBL_RC_ACT" in t or
                    "unknown param: NO_SUCH_PARAM" in t for t in link.statustexts) == 2, 3.0)
            assert link.read_params(["COM_OBL_RC_ACT"]) == {"COM_OBL_RC_ACT": 5.0}  # unchanged
            link.set_param("COM_OBL_RC_ACT", 2.0)  # INT32, its bytes in the float field
            assert link.read_params(["COM_OBL_RC_ACT"]) == {"COM_OBL_RC_ACT": 2.0}
            ap.hub.send(32, lambda m: m.param_set_send(32, 1, b"FS_GCS_ENABLE", 1.0, 9))
            with ap._cv:
                assert ap._cv.wait_for(lambda: ap.params.get("FS_GCS_ENABLE") == 1.0, 3.0)
        finally:
            link.close()
            ap.close()


@pytest.mark.parametrize("autopilot, name, value, ptype, bytewise", [
    ("px4", "COM_OBL_RC_ACT", 5, 6, True), ("px4", "COM_OF_LOSS_T", 0.5, 9, False),
    ("ardupilot", "FS_GCS_ENABLE", 2, 2, False), ("ardupilot", "GUID_TIMEOUT", 2.5, 9, False)])
def test_typed_parameters_read_back_as_each_autopilot_encodes_them(autopilot, name, value, ptype,
                                                                  bytewise):
    """PX4 puts an INT32's bytes into PARAM_VALUE's float (5 arrives as 7e-45), ArduPilot casts;
    the link decodes both to the value that was set."""
    import struct

    port = free_udp_port()
    with mock_vehicle(21, autopilot, [f"udpout:127.0.0.1:{port}"],
                      extra=["--param", f"{name}={value}"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=21, watchdog_s=HELD)
        raw = []
        try:
            link.connect(10.0)
            orig = link._handle

            def spy(msg):
                if msg.get_type() == "PARAM_VALUE":
                    raw.append((msg.param_value, msg.param_type))
                orig(msg)

            link._handle = spy
            assert link.read_params([name]) == {name: value}
        finally:
            link.close()
    wire, wire_type = raw[-1]
    assert wire_type == ptype
    if bytewise:
        assert struct.pack("<f", wire) == struct.pack("<i", value)
    else:
        assert wire == pytest.approx(value)


@pytest.mark.parametrize("autopilot, timeout_s", [("px4", 1.0), ("ardupilot", 3.0)])
def test_a_stalled_control_loop_stops_the_vehicle_then_trips_the_failsafe(truth, autopilot,
                                                                          timeout_s):
    """The caller stops producing setpoints while the link's transmit thread lives: after the
    watchdog (0.1 s) two zero setpoints stop the vehicle at once (either autopilot would drive
    the last setpoint for its whole setpoint timeout, which the safety filter never proved),
    then the stream stops and the autopilot's own failsafe acts: PX4 HOLD after COM_OF_LOSS_T,
    ArduPilot "target not received" after GUID_TIMEOUT (still GUIDED). Then the caller sends
    again: the link resumes only once it has read the guided mode (swarm.vehicle.lapse)."""
    port = free_udp_port()
    # the autopilot's setpoint ramp off (ArduPilot ATC_ACCEL_MAX 0, PX4 RO_DECEL_LIM -1 for the
    # SIH airframe's 4 m/s^2): the vehicle brakes at once
    ramp = (["--param", "ATC_ACCEL_MAX=0"] if autopilot == "ardupilot"
            else ["--param", "RO_DECEL_LIM=-1"])
    with mock_vehicle(22, autopilot, [f"udpout:127.0.0.1:{port}"], truth.port,
                      extra=["--lag", "0.02", "--max-accel", "50", *ramp]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=22, watchdog_s=0.1)
        try:
            link.connect(10.0)
            link.arm()
            link.start_guided()
            _every_period(truth, 1.0, lambda: link.send_setpoint(1.0, 0.0))  # a healthy loop
            t_last = time.monotonic()  # ... then the loop stalls
            assert truth.wait_for(lambda s: any(x["sysid"] == 22 and x["rx"] > t_last and
                                                x["v"] < 0.1 for x in s), 2.0)
            stopped = next(x["rx"] for x in truth.of(22) if x["rx"] > t_last and x["v"] < 0.1)
            # the healthy loop kept it driving (a loaded machine may trip the 0.1 s watchdog
            # once in the healthy phase too; the next setpoint restarts the stream)
            assert all(x["v"] > 0.5 for x in truth.of(22) if t_last - 0.5 < x["rx"] < t_last)
            assert link.watchdog_trips >= 1
            if autopilot == "px4":
                assert truth.wait_for(lambda s: any(x["sysid"] == 22 and x["rx"] > t_last and
                                                    x["mode"] == "HOLD" for x in s), 3.0)
                t_fs = next(x["rx"] for x in truth.of(22) if x["rx"] > t_last and
                            x["mode"] == "HOLD")
            else:
                with link._cv:  # STATUSTEXT and mode arrive on the link's reader thread
                    assert link._cv.wait_for(lambda: any("target not received" in m for m in
                                                         link.statustexts), timeout_s + 2.0)
                t_fs = time.monotonic()
            want = "HOLD" if autopilot == "px4" else "GUIDED"
            with link._cv:
                assert link._cv.wait_for(lambda: link.state().mode == want, 1.0)
            # the loop comes back without having read the mode (a thawed process): PX4's hold
            # is a mode fallback the next setpoint would end, so the link does not resume the
            # stream; ArduPilot, still GUIDED, drives again once a heartbeat read after the
            # lapse shows it (1 Hz)
            t_back = time.monotonic()
            _every_period(truth, 2.5, lambda: link.send_setpoint(1.0, 0.0))
            back = [x for x in truth.of(22) if x["rx"] > t_back]
            if autopilot == "px4":
                assert {x["mode"] for x in back} == {"HOLD"}
            else:
                assert any(x["v"] > 0.5 for x in back), [x["v"] for x in back]
            assert link.refused_setpoints >= 1
        finally:
            link.close()
    # stopped within the watchdog, the zeros' period and the mock's braking and lag
    assert stopped - t_last <= 0.1 + 0.05 + 0.15
    # the failsafe after the autopilot's timeout from the last zero (watchdog + 2 periods)
    assert timeout_s <= t_fs - t_last <= timeout_s + 0.1 + 0.1 + 0.3


def test_mavsdk_takes_the_autopilot_with_its_own_system_id():
    """Two PX4 mocks on one port: the link for system 2 reads system 2, not the first heard;
    a system id nobody has is a LinkError naming it."""
    from swarm.vehicle.mavsdk_link import MavsdkLink

    port = free_udp_port()
    with mock_vehicle(1, "px4", [f"udpout:127.0.0.1:{port}"], start="0,0,0"), \
            mock_vehicle(2, "px4", [f"udpout:127.0.0.1:{port}"], start="7,3,0"):
        link = MavsdkLink(f"udpin:127.0.0.1:{port}", sysid=2)
        try:
            link.connect(15.0)
            assert (link.state().x_m, link.state().y_m) == pytest.approx((7.0, 3.0), abs=0.05)
        finally:
            link.close()
        nobody = MavsdkLink(f"udpin:127.0.0.1:{port}", sysid=9)
        try:
            with pytest.raises(LinkError, match="no autopilot with system id 9"):
                nobody.connect(3.0)
        finally:
            nobody.close()


def _count(conn, msg_type: str, window_s: float) -> int:
    """Messages of msg_type received within a window (a bounded wait on each one)."""
    n, t_end = 0, time.monotonic() + window_s
    while time.monotonic() < t_end:
        if conn.recv_match(type=msg_type, blocking=True,
                           timeout=max(0.01, t_end - time.monotonic())) is not None:
            n += 1
    return n


@contextlib.contextmanager
def _ground_station(sysid: int, autopilot: str):
    """A mock vehicle and a raw pymavlink port on it, as a ground station's, from the
    autopilot's first heartbeat on; both closed at the end."""
    from swarm.vehicle.mavlink_env import mavutil

    port = free_udp_port()
    with mock_vehicle(sysid, autopilot, [f"udpout:127.0.0.1:{port}"]):
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid,
                                          source_component=191)
        try:
            assert _next(conn, ["HEARTBEAT"], 10.0) is not None
            yield conn
        finally:
            conn.close()


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_streams_on_a_companion_port_follow_each_autopilot(autopilot):
    """ArduPilot sends only HEARTBEAT on a port until asked (SRx rates 0); PX4 streams its
    onboard set by itself; both honour SET_MESSAGE_INTERVAL, ArduPilot REQUEST_DATA_STREAM."""
    with _ground_station(23, autopilot) as conn:
        unasked = _count(conn, "LOCAL_POSITION_NED", 1.5)
        if autopilot == "ardupilot":
            assert unasked == 0
            conn.mav.request_data_stream_send(23, 1, 6, 4, 1)  # POSITION at 4 Hz
            assert conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=3)
        else:
            assert unasked > 20  # 20 Hz by default
        conn.mav.command_long_send(23, 1, 511, 0, 32, 100_000, 0, 0, 0, 0, 0)  # 10 Hz
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        assert ack is not None and ack.command == 511 and ack.result == 0
        assert 12 <= _count(conn, "LOCAL_POSITION_NED", 2.0) <= 22
        conn.mav.command_long_send(23, 1, 511, 0, 32, -1, 0, 0, 0, 0, 0)  # off
        conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.2)  # in flight
        assert _count(conn, "LOCAL_POSITION_NED", 1.0) == 0


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_a_stream_leaves_on_the_autopilots_own_loop(autopilot):
    """ArduPilot Rover sends its streams from its scheduler's loop, SCHED_LOOP_RATE 50 Hz, and
    no faster than 0.8 of it (40 Hz); PX4's rover module and its streams run at 100 Hz. A 20 Hz
    position stream keeps its rate on both, on 20 ms loop boundaries on ArduPilot (its samples
    40 and 60 ms apart), 50 ms apart on PX4; 100 Hz asked is 40 Hz on ArduPilot."""
    with _ground_station(24, autopilot) as conn:
        conn.mav.command_long_send(24, 1, 511, 0, 33, 50_000, 0, 0, 0, 0, 0)  # 20 Hz
        conn.mav.command_long_send(24, 1, 511, 0, 30, 10_000, 0, 0, 0, 0, 0)  # 100 Hz
        stamps, t_end = [], time.monotonic() + 2.5
        while time.monotonic() < t_end:
            m = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True,
                                timeout=max(0.01, t_end - time.monotonic()))
            if m is not None:
                stamps.append(m.time_boot_ms)
        attitude = _count(conn, "ATTITUDE", 1.0)
    gaps = np.diff(stamps[5:])  # ms between samples, from the sample stamps (the pass's time)
    assert gaps.size >= 30 and abs(gaps.mean() - 50.0) < 5.0
    off = np.median(np.abs(gaps - 50.0))
    if autopilot == "ardupilot":
        assert off >= 7.0, gaps
        assert 25 <= attitude <= 45
    else:
        assert off <= 3.0, gaps
        assert attitude >= 60


def _next(conn, types: list[str], timeout_s: float = 3.0):
    """The next message of one of ``types`` from the autopilot (component 1), or None."""
    t_end = time.monotonic() + timeout_s
    while (left := t_end - time.monotonic()) > 0:
        m = conn.recv_match(type=types, blocking=True, timeout=left)
        if m is not None and m.get_srcComponent() == 1:
            return m
    return None


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_request_message_sends_what_it_streams_and_refuses_the_rest_its_way(autopilot):
    """REQUEST_MESSAGE (512) for a message the autopilot streams: ACCEPTED and sent once on the
    asking port (PX4's CURRENT_MODE too); one it has no stream for: PX4 DENIED
    (handle_request_message_command), ArduPilot FAILED (no ap_message for it)."""
    from swarm.vehicle import flavours as fl

    with _ground_station(25, autopilot) as conn:  # an ArduPilot streams nothing but heartbeats
        asked = [(30, "ATTITUDE", 0)]  # ATTITUDE
        asked += ([(fl.MSG_CURRENT_MODE, "CURRENT_MODE", 0), (74, "VFR_HUD", 0), (66, None, 2)]
                  if autopilot == "px4" else [(fl.MSG_CURRENT_MODE, None, 4), (66, None, 4)])
        # 74 VFR_HUD: in PX4's onboard set (the mock's PX4 streams it); 66
        # REQUEST_DATA_STREAM: a request, no autopilot streams it
        for msg_id, name, result in asked:
            conn.mav.command_long_send(25, 1, 512, 0, msg_id, 0, 0, 0, 0, 0, 0)
            got = {}  # PX4 sends the message before its ACK, ArduPilot after
            while (m := _next(conn, ["COMMAND_ACK"] + ([name] if name else []), 1.0)):
                got.setdefault(m.get_type(), m)
                if "COMMAND_ACK" in got and (not name or name in got):
                    break
            ack = got.get("COMMAND_ACK")
            assert ack is not None and ack.command == 512 and ack.result == result, \
                (msg_id, ack)
            assert not name or name in got, (name, got)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_heartbeats_show_a_change_each_autopilots_way(autopilot):
    """PX4 sends HEARTBEAT at 1 Hz only: an acknowledged mode change shows in the next periodic
    one. ArduPilot sends one more from set_mode at once; neither sends one for arming. Both
    answer REQUEST_MESSAGE(HEARTBEAT) on the asking port: PX4 before its ACK, ArduPilot
    after."""
    from swarm.vehicle import flavours as fl

    kind = fl.flavour(f"{autopilot}-rover")
    other = "HOLD" if autopilot == "ardupilot" else "MANUAL"  # it boots in MANUAL, PX4 in HOLD
    with _ground_station(24, autopilot) as conn:
        _next(conn, ["HEARTBEAT"])  # a periodic one: the next is 1 s away
        conn.mav.command_long_send(24, 1, 512, 0, 0, 0, 0, 0, 0, 0, 0)
        order = []
        while (m := _next(conn, ["HEARTBEAT", "COMMAND_ACK"], 0.5)) is not None:
            order.append(m.get_type())
        assert order == (["HEARTBEAT", "COMMAND_ACK"] if autopilot == "px4"
                         else ["COMMAND_ACK", "HEARTBEAT"])
        for what in ("mode", "arm"):
            # the next heartbeat is a periodic one (the extra ones were read): the one
            # after it comes 1 s later unless the change is announced at once
            assert _next(conn, ["HEARTBEAT"]) is not None
            t_hb = time.monotonic()
            if what == "mode":
                p1, p2, p3 = kind.set_mode_params(other, False)
                conn.mav.command_long_send(24, 1, 176, 0, p1, p2, p3, 0, 0, 0, 0)
            else:
                conn.mav.command_long_send(24, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = _next(conn, ["COMMAND_ACK"])
            assert ack is not None and ack.result == 0
            hb = _next(conn, ["HEARTBEAT"])
            early = time.monotonic() - t_hb < 0.7
            if what == "mode":
                assert hb.custom_mode == kind.modes[other]
            else:
                assert hb.base_mode & fl.MODE_FLAG_SAFETY_ARMED
            assert early == (what == "mode" and autopilot == "ardupilot")


def test_px4_sends_current_mode_on_a_change_only_as_often_as_its_interval(truth):
    """PX4's CURRENT_MODE goes with each vehicle_status (2 Hz, and at once on a change) but no
    more often than its interval: 0.5 Hz by default, so a mode change waits up to 2 s; at a
    50 ms interval it comes at 2 Hz and at once on a change. ArduPilot has no such stream: its
    SET_MESSAGE_INTERVAL for it FAILS, as for any message an autopilot does not stream."""
    from swarm.vehicle import flavours as fl
    from swarm.vehicle.mavlink_env import mavutil

    port, ap_port = free_udp_port(), free_udp_port()
    with mock_vehicle(26, "px4", [f"udpout:127.0.0.1:{port}"], truth.port), \
            mock_vehicle(27, "ardupilot", [f"udpout:127.0.0.1:{ap_port}"], truth.port):
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=26,
                                          source_component=191)
        ap = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ap_port}", source_system=27,
                                        source_component=191)
        try:
            assert _next(conn, ["CURRENT_MODE"], 10.0) is not None
            t_cm = time.monotonic()
            conn.mav.command_long_send(26, 1, 176, 0, *fl.PX4.set_mode_params("MANUAL", False),
                                       0, 0, 0, 0)
            assert _next(conn, ["COMMAND_ACK"]).result == 0
            cm = _next(conn, ["CURRENT_MODE"])
            assert cm.custom_mode == fl.PX4.modes["MANUAL"]
            assert time.monotonic() - t_cm > 1.5  # the default interval held it back
            conn.mav.command_long_send(26, 1, fl.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                       fl.MSG_CURRENT_MODE, 50_000, 0, 0, 0, 0, 0)
            assert _next(conn, ["COMMAND_ACK"]).result == 0
            assert 1 <= _count(conn, "CURRENT_MODE", 1.6) <= 4  # vehicle_status's 2 Hz
            conn.mav.command_long_send(26, 1, 176, 0, *fl.PX4.set_mode_params("HOLD", False),
                                       0, 0, 0, 0)
            assert _next(conn, ["COMMAND_ACK"]).result == 0
            t_ack = time.monotonic()
            cm = _next(conn, ["CURRENT_MODE"])
            assert cm.custom_mode == fl.PX4.modes["HOLD"]
            assert time.monotonic() - t_ack < 0.1, time.monotonic() - t_ack
            assert _next(ap, ["HEARTBEAT"], 10.0) is not None
            ap.mav.command_long_send(27, 1, fl.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     fl.MSG_CURRENT_MODE, 50_000, 0, 0, 0, 0, 0)
            assert _next(ap, ["COMMAND_ACK"]).result == 4  # MAV_RESULT_FAILED
        finally:
            conn.close()
            ap.close()


def test_signing_key_provisioned_into_an_ardupilot_autopilot(tmp_path):
    """`swarm keys provision BUNDLE` sends SETUP_SIGNING over the trusted link; from then on the
    autopilot obeys only signed commands, and a reboot keeps the key (its storage)."""
    import subprocess
    import sys

    key = bytes(range(1, 33))
    bundle = tmp_path / "rover3"
    bundle.mkdir()
    (bundle / "mavlink.key").write_text(key.hex() + "\n")
    port = free_udp_port()
    (bundle / "agent.env").write_text(f"SWARM_VEHICLE=udpin:127.0.0.1:{port}\nSWARM_SYSID=26\n")
    store = tmp_path / "storage.bin"
    mock = ["--signing-store", str(store)]
    with mock_vehicle(26, "ardupilot", [f"udpout:127.0.0.1:{port}"], extra=mock):
        r = subprocess.run([sys.executable, "-m", "swarm", "keys", "provision", str(bundle)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "a signed request was answered" in r.stdout
    assert store.read_bytes() == key
    with mock_vehicle(26, "ardupilot", [f"udpout:127.0.0.1:{port}"], extra=mock):  # rebooted
        _unsigned_refused_signed_obeyed(port, 26, key)


def test_a_px4_autopilot_is_refused_naming_the_fix(tmp_path):
    import subprocess
    import sys

    bundle = tmp_path / "rover1"
    bundle.mkdir()
    (bundle / "mavlink.key").write_text(bytes(32).hex() + "\n")
    port = free_udp_port()
    (bundle / "agent.env").write_text(f"SWARM_VEHICLE=udpin:127.0.0.1:{port}\nSWARM_SYSID=27\n")
    with mock_vehicle(27, "px4", [f"udpout:127.0.0.1:{port}"]):
        r = subprocess.run([sys.executable, "-m", "swarm", "keys", "provision", str(bundle)],
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "is not ArduPilot" in r.stderr and "PX4's own tools" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_loop_stepping_at_the_stream_rate_sends_each_setpoint_once(tmp_path, autopilot):
    """A control loop that steps on each new position (``wait_state``, the 20 Hz stream) and
    sends a setpoint each time is the setpoint stream: the transmit thread repeats the held
    setpoint only when no step sent one for 1.5 of its periods. It used to repeat every
    period anyway: ~39 setpoints/s on the wire for a 20 Hz loop (a SITL agent's tlog), twice
    the traffic on a telemetry radio. Without steps the stream still repeats (the watchdog's
    own tests above)."""
    from pymavlink import mavutil

    port = free_udp_port()
    tlog = tmp_path / "link.tlog"
    with mock_vehicle(3, autopilot, [f"udpout:127.0.0.1:{port}"], None, "0,0,0"):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=3, tlog=str(tlog))
        try:
            link.connect(10.0)
            link.arm()
            link.start_guided()
            seen = link.wait_state(0, 1.0)
            t0 = time.time()
            steps = 0
            while time.time() < t0 + 3.0:
                seen = link.wait_state(seen, 1.0)
                link.send_setpoint(0.5, 0.0)
                steps += 1
            t1 = time.time()
            assert link.state().guided and link.watchdog_trips == 0
            link.hold()
        finally:
            link.close()
    log = mavutil.mavlink_connection(str(tlog))
    sent = 0
    while (m := log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        sent += t0 + 0.5 <= m._timestamp <= t1
    rate = sent / (t1 - t0 - 0.5)
    assert 50 <= steps <= 70, steps  # the loop did follow the 20 Hz position stream
    assert 17.0 <= rate <= 24.0, f"{rate:.1f} setpoints/s for a 20 Hz loop"


def _stream_rates(link, tlog, sysid: int) -> dict[str, float]:
    """Connect the link, then the rates (msg/s) of the autopilot's messages in its tlog over a
    3 s window, from 1 s after the first position (the requests taken by then: the first
    ACKs come within 0.1 s); the streams are read as they come meanwhile."""
    from pymavlink import mavutil

    try:
        link.connect(10.0)
        seen = link.wait_state(0, 1.0)
        t0 = time.time() + 1.0
        while time.time() < t0 + 3.0:
            seen = link.wait_state(seen, 1.0)
        t1 = time.time()
    finally:
        link.close()
    log = mavutil.mavlink_connection(str(tlog))
    counts: dict[str, int] = {}
    while (m := log.recv_match()) is not None:
        if t0 <= m._timestamp <= t1 and m.get_srcSystem() == sysid:
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    return {k: v / (t1 - t0) for k, v in counts.items()}


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_the_link_gets_what_it_reads_at_its_rates_and_not_the_local_position(tmp_path,
                                                                             autopilot):
    """What the link asks for is what comes, on both autopilots: the global position and the
    attitude at the control rate, GPS_RAW_INT at 5 Hz, and no LOCAL_POSITION_NED (not read:
    about each vehicle's own EKF origin). ArduPilot's REQUEST_DATA_STREAM sets each message of
    its group again, so it goes before the intervals: asked the other way round GPS_RAW_INT
    came at the status group's 1 Hz and the local position at 20 Hz. PX4 is asked too: its
    onboard set streams ATTITUDE at 100 Hz, GLOBAL_POSITION_INT at 50 (the mock the same)."""
    port = free_udp_port()
    tlog = tmp_path / "link.tlog"
    with mock_vehicle(5, autopilot, [f"udpout:127.0.0.1:{port}"], None, "0,0,0"):
        rate = _stream_rates(MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=5, tlog=str(tlog),
                                         setpoint_rate_hz=20.0), tlog, 5)
    assert 17.0 <= rate.get("GLOBAL_POSITION_INT", 0) <= 23.0, rate
    assert 17.0 <= rate.get("ATTITUDE", 0) <= 23.0, rate
    assert 4.0 <= rate.get("GPS_RAW_INT", 0) <= 6.0, rate
    assert "LOCAL_POSITION_NED" not in rate, rate
    # nor PX4's other fast onboard streams (160 a second; ArduPilot sends none unasked)
    assert not set(rate) & set(PX4_UNREAD), rate


# PX4's fast onboard streams no link reads (Flavour.unread_streams), as pymavlink names them
PX4_UNREAD = ("ATTITUDE_QUATERNION", "HIGHRES_IMU", "ODOMETRY", "RC_CHANNELS", "VFR_HUD")


def test_a_link_forwarding_to_a_ground_station_leaves_px4s_other_streams_on(tmp_path):
    """With a ground station behind the agent (``--gcs``), PX4's other onboard streams are
    what it shows (attitude, IMU, sticks): the link leaves them at PX4's rates (the mock's
    PX4 streams them as PX4 does: 50, 50, 30, 20 and 10 Hz) and asks only its own."""
    port = free_udp_port()
    tlog = tmp_path / "link.tlog"
    with mock_vehicle(5, "px4", [f"udpout:127.0.0.1:{port}"], None, "0,0,0"):
        rate = _stream_rates(MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=5, tlog=str(tlog),
                                         setpoint_rate_hz=20.0,
                                         gcs=f"udpout:127.0.0.1:{free_udp_port()}"), tlog, 5)
    assert 17.0 <= rate.get("ATTITUDE", 0) <= 23.0, rate
    for name, hz in zip(PX4_UNREAD, (50, 50, 30, 20, 10)):
        assert 0.8 * hz <= rate.get(name, 0) <= 1.2 * hz, (name, rate)


def test_the_mavsdk_link_gets_position_and_attitude_at_its_rate(tmp_path):
    """MAVSDK asks PX4 for the position and the attitude at the control rate: PX4's onboard
    set streams ATTITUDE at 100 Hz and GLOBAL_POSITION_INT at 50 (the mock the same until
    asked), each a Python callback of the link's for nothing."""
    from swarm.vehicle.mavsdk_link import MavsdkLink

    port = free_udp_port()
    tlog = tmp_path / "link.tlog"
    with mock_vehicle(6, "px4", [f"udpout:127.0.0.1:{port}"], None, "0,0,0"):
        rate = _stream_rates(MavsdkLink(f"udpin://127.0.0.1:{port}", sysid=6, tlog=str(tlog),
                                        position_rate_hz=20.0), tlog, 6)
    assert 17.0 <= rate.get("GLOBAL_POSITION_INT", 0) <= 23.0, rate
    assert 17.0 <= rate.get("ATTITUDE", 0) <= 23.0, rate
    # and ATTITUDE_QUATERNION off (50 Hz in PX4's onboard set; MAVSDK runs the same callback)
    assert "ATTITUDE_QUATERNION" not in rate, rate
