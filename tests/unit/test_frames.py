import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from swarm.vehicle import frames


@pytest.mark.parametrize("a, expected", [(0.0, 0.0), (math.pi, math.pi), (-math.pi, math.pi),
                                         (3 * math.pi, math.pi), (2 * math.pi + 0.1, 0.1),
                                         (-0.1, -0.1)])
def test_wrap_angle(a, expected):
    assert frames.wrap_angle(a) == pytest.approx(expected)


def test_wrap_angle_array():
    w = frames.wrap_angle(np.array([0.0, 4.0, -4.0]))
    np.testing.assert_allclose(w, [0.0, 4.0 - 2 * math.pi, -4.0 + 2 * math.pi])


@pytest.mark.parametrize("theta_deg, yaw_deg", [(90, 0), (0, 90), (180, -90), (-90, 180),
                                                (45, 45), (135, -45)])
def test_heading_yaw_known_values(theta_deg, yaw_deg):
    yaw = frames.heading_to_yaw(math.radians(theta_deg))
    assert frames.wrap_angle(yaw - math.radians(yaw_deg)) == pytest.approx(0.0, abs=1e-12)
    assert frames.wrap_angle(frames.yaw_to_heading(yaw) - math.radians(theta_deg)) == \
        pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("yaw_deg, q", [(0, (1, 0, 0, 0)),
                                        (90, (math.sqrt(0.5), 0, 0, math.sqrt(0.5))),
                                        (180, (0, 0, 0, 1)), (-90, (math.sqrt(0.5), 0, 0,
                                                                    -math.sqrt(0.5)))])
def test_a_level_yaw_is_its_quaternion(yaw_deg, q):
    """MAVLink's attitude quaternion (w, x, y, z), body to NED: a level vehicle turned by yaw
    about the down axis."""
    assert frames.yaw_to_quaternion(math.radians(yaw_deg)) == pytest.approx(q, abs=1e-12)


@given(st.floats(-math.pi, math.pi))
def test_a_level_quaternion_is_a_unit_one_back_to_its_yaw(yaw):
    w, x, y, z = frames.yaw_to_quaternion(yaw)
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0) and x == y == 0.0
    assert frames.wrap_angle(2.0 * math.atan2(z, w) - yaw) == pytest.approx(0.0, abs=1e-12)


def test_turn_rate_sign():
    # counter-clockwise (left) turn in ENU is a negative (anticlockwise) NED yaw rate
    assert frames.turn_rate_to_yaw_rate(0.5) == -0.5
    assert frames.yaw_rate_to_turn_rate(-0.5) == 0.5


def test_enu_ned():
    assert frames.enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert frames.ned_to_enu(2.0, 1.0, -3.0) == (1.0, 2.0, 3.0)


@pytest.mark.parametrize("yaw_deg, cdeg", [(0, 0), (90, 9000), (-90, 27000), (359.996, 0),
                                           (180, 18000)])
def test_cdeg(yaw_deg, cdeg):
    assert frames.yaw_to_cdeg(math.radians(yaw_deg)) == cdeg


def test_cdeg_unknown():
    assert math.isnan(frames.cdeg_to_yaw(65535))
    assert frames.cdeg_to_yaw(27000) == pytest.approx(-math.pi / 2)


def test_cm_s():
    assert frames.mps_to_cmps(1.234) == 123
    assert frames.mps_to_cmps(1e6) == 32767
    assert frames.cmps_to_mps(-150) == -1.5


def test_geodesy_known_values():
    # one arc-minute of latitude at the equator is 1842.9 m of WGS-84 meridian
    e, n, u = frames.geodetic_to_enu(1.0 / 60.0, 0.0, 0.0, (0.0, 0.0, 0.0))
    assert n == pytest.approx(1842.9, abs=0.1) and abs(e) < 1e-6 and u < 0.0  # below the plane
    # one arc-minute of longitude at 60 deg N: N(60) cos 60 pi / 10800 = 930.0 m (N the prime
    # vertical radius of curvature, 6394209 m)
    e, n, _ = frames.geodetic_to_enu(60.0, 1.0 / 60.0, 0.0, (60.0, 0.0, 0.0))
    # (the parallel curves away from the tangent plane: 0.12 m north of it at 930 m)
    assert e == pytest.approx(930.0, abs=0.1) and 0.0 < n < 0.2
    # NED about an EKF origin is ENU with the axes swapped and up negated
    n2, e2, d2 = frames.geodetic_to_ned(*frames.enu_to_geodetic(30.0, 40.0, 5.0, (47.4, 8.5, 500)),
                                        (47.4, 8.5, 500))
    assert (n2, e2, d2) == pytest.approx((40.0, 30.0, -5.0), abs=1e-6)
    assert frames.deg_to_e7(47.3977419) == 473977419
    assert frames.e7_to_deg(473977419) == pytest.approx(47.3977419)


@given(st.floats(-2000, 2000), st.floats(-2000, 2000), st.floats(-50, 200),
       st.floats(-80, 80), st.floats(-179, 179))
def test_geodesy_round_trip(x, y, z, lat0, lon0):
    datum = (lat0, lon0, 100.0)
    assert frames.geodetic_to_enu(*frames.enu_to_geodetic(x, y, z, datum), datum) == \
        pytest.approx((x, y, z), abs=1e-6)


@given(st.floats(-3000, 3000), st.floats(-3000, 3000), st.floats(-50, 200),
       st.floats(-80, 80), st.floats(-180, 180), st.floats(-10, 10), st.floats(-10, 10),
       st.floats(-10, 10))
@example(0.0, 0.0, 0.0, 0.0, 179.99995, 9.9, 0.0, 0.0)  # across the antimeridian from its anchor
@example(0.0, 0.0, 0.0, 0.0, 180.0, 0.0, 1.0, 10.0)  # a hair below -180: % rounds it to +180
def test_a_moving_point_converts_as_the_exact_conversion(x, y, z, lat0, lon0, dx, dy, dz):
    """Near its anchor the expansion is within 1e-4 m of pymap3d's conversion (mapped back to
    ENU exactly, the antimeridian included); beyond the radius it is the exact conversion."""
    from swarm.geodesy import EnuToGeodetic

    datum = (lat0, lon0, 100.0)
    conv = EnuToGeodetic(datum)
    assert conv(x, y, z) == frames.enu_to_geodetic(x, y, z, datum)  # the anchor: exact
    p = (x + dx, y + dy, z + dz)
    lat, lon, alt = conv(*p)
    assert -180.0 <= lon < 180.0
    if math.dist((x, y, z), p) <= 10.0:
        assert math.dist(frames.geodetic_to_enu(lat, lon, alt, datum), p) < 1e-4
    else:
        assert (lat, lon, alt) == frames.enu_to_geodetic(*p, datum)


@pytest.mark.parametrize("value, ptype, wire_hex", [
    (5, 6, "05000000"),  # PX4 INT32 COM_OBL_RC_ACT = 5: 7.0e-45 as a float
    (-3, 6, "fdffffff"),
    (70000, 5, "70110100"),
    (200, 1, "c8000000"),
    (-2, 4, "feff0000"),
])
def test_px4_integer_parameters_travel_bytewise(value, ptype, wire_hex):
    import struct

    wire = frames.param_to_wire(value, ptype, bytewise=True)
    assert struct.pack("<f", wire).hex() == wire_hex
    assert frames.param_from_wire(wire, ptype, bytewise=True) == value
    # read as a plain float, the way a C-cast decoder would, it is nonsense
    assert frames.param_from_wire(wire, ptype, bytewise=False) != value


def test_ardupilot_parameters_are_numeric_casts_and_floats_pass_through():
    assert frames.param_to_wire(5, 2, bytewise=False) == 5.0
    assert frames.param_from_wire(5.0, 2, bytewise=False) == 5.0
    assert frames.param_to_wire(1.25, 9, bytewise=True) == 1.25
    assert frames.param_from_wire(1.25, 9, bytewise=True) == 1.25


@pytest.mark.parametrize("url, expected", [
    ("udpin:127.0.0.1:14540", "udpin://127.0.0.1:14540"),
    ("udp:127.0.0.1:14540", "udpin://127.0.0.1:14540"),  # pymavlink's udp: listens
    ("udpout:10.0.0.2:14550", "udpout://10.0.0.2:14550"),
    ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("/dev/ttyACM0", "serial:///dev/ttyACM0:57600"),
    ("/dev/ttyAMA0,921600", "serial:///dev/ttyAMA0:921600"),
    ("serial:/dev/ttyUSB0", "serial:///dev/ttyUSB0:57600"),
    ("udpin://0.0.0.0:1", "udpin://0.0.0.0:1"),
])
def test_mavsdk_urls_from_pymavlink_style(url, expected):
    from swarm.vehicle.mavsdk_link import mavsdk_url

    assert mavsdk_url(url) == expected


def test_mavsdk_url_rejects_what_it_cannot_express():
    from swarm.vehicle.mavsdk_link import mavsdk_url

    with pytest.raises(ValueError, match="cannot express 'COM3'"):
        mavsdk_url("COM3")


def test_rover_velocity_leads_the_heading_by_w_over_k_and_turns_on_the_spot():
    # heading east, w = +0.5 rad/s, k = 2: bearing 0.25 rad north of east, speed kept
    n, e = frames.rover_velocity_ned(2.0, 0.5, 0.0, 2.0)
    assert (n, e) == pytest.approx((2.0 * math.sin(0.25), 2.0 * math.cos(0.25)))
    # a turn on the spot still carries a bearing, at the least speed
    n, e = frames.rover_velocity_ned(0.0, -1.0, math.pi / 2, 2.0)
    assert math.hypot(n, e) == pytest.approx(frames.BEARING_SPEED_M_S)
    assert math.atan2(n, e) == pytest.approx(math.pi / 2 - 0.5)
    assert frames.rover_velocity_ned(0.0, 0.0, 1.0, 2.0) == (0.0, 0.0)
    # the heading sample carried forward: 40 ms at 1 rad/s is 0.04 rad more lead; an age
    # beyond HEADING_LEAD_MAX_S (a stale sample) is carried no further than that
    n, e = frames.rover_velocity_ned(2.0, 0.5, 0.0, 5.0, 1.0, 0.04)
    assert math.atan2(n, e) == pytest.approx(0.04 + 0.1)  # ENU bearing from east
    n, e = frames.rover_velocity_ned(2.0, 0.0, 0.0, 5.0, -1.0, 3.0)
    assert math.atan2(n, e) == pytest.approx(-frames.HEADING_LEAD_MAX_S)


def test_latitude_and_longitude_zero_is_no_position_in_either_unit():
    assert frames.no_position(0, 0) and frames.no_position(0.0, 0.0)
    assert not frames.no_position(0, 1) and not frames.no_position(473977420, 0)


def test_the_prearm_check_bit_of_sys_status():
    """MAV_SYS_STATUS_PREARM_CHECK (0x10000000): not present, not reported; present but not
    enabled (ArduPilot with ARMING_CHECK 0), passing; enabled, its health bit."""
    bit = 0x10000000
    assert frames.prearm_ok(0x21, 0x21, 0x21) is None
    assert frames.prearm_ok(bit | 0x21, 0x21, 0x21) is True
    assert frames.prearm_ok(bit, bit, bit) is True
    assert frames.prearm_ok(bit | 0x21, bit | 0x21, 0x21) is False
