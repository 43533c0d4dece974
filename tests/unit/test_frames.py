import math

import numpy as np
import pytest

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


def test_latlon_round_trip_and_known_value():
    lat, lon = frames.enu_to_latlon(0.0, 111.319, 0.0, 0.0)
    assert lat == pytest.approx(0.001, rel=1e-3)  # ~111 m per milli-degree of latitude
    x, y = frames.latlon_to_enu(*frames.enu_to_latlon(120.0, -35.0, 47.4, 8.5), 47.4, 8.5)
    assert (x, y) == pytest.approx((120.0, -35.0), abs=1e-6)
    assert frames.deg_to_e7(47.3977419) == 473977419
    assert frames.e7_to_deg(473977419) == pytest.approx(47.3977419)
