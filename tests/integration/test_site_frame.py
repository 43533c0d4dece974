"""One world frame: every mock boots with its own EKF origin where it powers up (as a real
autopilot does), and the link puts every vehicle in the site's frame from its global position."""

from __future__ import annotations

import os
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from swarm.vehicle import frames  # noqa: E402
from swarm.vehicle.mavlink_link import MavlinkLink  # noqa: E402
from tests.integration.procs import free_udp_port, mock_vehicle  # noqa: E402

pytestmark = pytest.mark.integration
SITE = (-33.8688, 151.2093, 20.0)  # not the default site: the datum really is used


def test_each_vehicle_has_its_own_ekf_origin_and_the_link_uses_the_site_frame():
    port = free_udp_port()
    site = ",".join(str(v) for v in SITE)
    with mock_vehicle(4, "ardupilot", [f"udpout:127.0.0.1:{port}"], None, "20,-10,0",
                      extra=[f"--site={site}"]):  # = : a negative latitude is no option
        raw = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=200)
        try:
            raw.wait_heartbeat(timeout=10)
            deadline = time.monotonic() + 10
            local = origin = None
            while (local is None or origin is None) and time.monotonic() < deadline:
                # an ArduPilot port streams nothing until asked; the origin comes on request
                raw.mav.command_long_send(4, 1, 511, 0, 32, 100000, 0, 0, 0, 0, 0)
                raw.mav.command_long_send(4, 1, 512, 0, 49, 0, 0, 0, 0, 0, 0)
                m = raw.recv_match(type=["LOCAL_POSITION_NED", "GPS_GLOBAL_ORIGIN"],
                                   blocking=True, timeout=1.0)
                if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                    local = m
                elif m is not None:
                    origin = m
        finally:
            raw.close()
        # LOCAL_POSITION_NED is about the vehicle's own origin: (0, 0) where it powered up
        assert local is not None and abs(local.x) < 0.01 and abs(local.y) < 0.01
        # ... which is its start point, 20 m east and 10 m south of the site datum
        assert origin is not None
        e, n, _ = frames.geodetic_to_enu(frames.e7_to_deg(origin.latitude),
                                         frames.e7_to_deg(origin.longitude),
                                         origin.altitude / 1000.0, SITE)
        assert (e, n) == pytest.approx((20.0, -10.0), abs=0.02)
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=4, datum=SITE)
        try:
            link.connect(10.0)
            st = link.state()
            assert (st.x_m, st.y_m) == pytest.approx((20.0, -10.0), abs=0.02)
        finally:
            link.close()
        # another datum 100 m east: the same vehicle 100 m further west in its frame
        other = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=4,
                            datum=frames.enu_to_geodetic(100.0, 0.0, 0.0, SITE))
        try:
            other.connect(10.0)
            assert other.state().x_m == pytest.approx(-80.0, abs=0.05)
        finally:
            other.close()
