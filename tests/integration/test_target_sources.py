"""Real target sources: a tracker mock over MAVLink (GLOBAL_POSITION_INT + GPS_RAW_INT), a GNSS
receiver's NMEA over UDP, and ``swarm target --source mavlink:`` publishing on a real Zenoh
session on 127.0.0.1."""

from __future__ import annotations

import os
import sys
import time

import pynmea2
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from swarm.config import load_scenario  # noqa: E402
from swarm.field.nmea_source import NmeaTarget, accuracy  # noqa: E402
from swarm.geodesy import enu_to_geodetic  # noqa: E402
from swarm.mesh import keys  # noqa: E402
from swarm.mesh import messages as msg  # noqa: E402
from swarm.mesh.zenoh_mesh import ZenohMesh, peer_config  # noqa: E402
from swarm.vehicle.target_link import MavlinkTarget  # noqa: E402
from tests.conftest import ROOT  # noqa: E402
from tests.integration.procs import (  # noqa: E402
    free_tcp_port,
    free_udp_port,
    free_udp_ports,
    process,
)

pytestmark = pytest.mark.integration
FIELD = ROOT / "configs" / "paper-field.toml"
SITE = load_scenario(FIELD).site.datum


def _tracker(ports: list[int]):
    args = [sys.executable, "-m", "mock_vehicle", "--sysid", "200", "--role", "target",
            "--config", str(FIELD)]
    for p in ports:
        args += ["--mavlink", f"udpout:127.0.0.1:{p}"]
    return process(args)


def _fixes(src, n: int, timeout_s: float = 10.0) -> list:
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out += src.poll()
        time.sleep(0.02)  # the reader thread queues them: a bounded wait for n
    return out


def test_a_tracker_over_mavlink_sits_until_its_mission_starts_then_moves():
    src_port, ctl_port = free_udp_ports(2)
    with _tracker([src_port, ctl_port]):
        target = MavlinkTarget(f"udpin:127.0.0.1:{src_port}", 200, SITE, rate_hz=10.0)
        ctl = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ctl_port}", source_system=255)
        try:
            before = _fixes(target, 5)
            assert len(before) == 5
            for f in before:  # the scenario's initial target position, with the rtk accuracy
                assert (f.x_m, f.y_m) == pytest.approx((1.9, 1.9), abs=0.1)
            assert before[-1].pos_std_m == pytest.approx(0.02)
            ctl.wait_heartbeat(timeout=10)
            ack = None
            deadline = time.monotonic() + 5
            while ack is None and time.monotonic() < deadline:
                ctl.mav.command_long_send(200, 1, 300, 0, 0, 0, 0, 0, 0, 0, 0)
                ack = ctl.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            assert ack is not None and ack.command == 300 and ack.result == 0
            target.poll()
            t0 = time.time()
            moving = _fixes(target, 20)
            f = moving[-1]
            # v0 = (1, 1.5) m/s at t = 0: about that far along after the elapsed time
            dt = f.t_s - t0
            assert f.x_m - 1.9 == pytest.approx(1.0 * dt, abs=0.3)
            assert f.y_m - 1.9 == pytest.approx(1.5 * dt, abs=0.3)
        finally:
            target.close()
            ctl.close()


def _gga(lat: float, lon: float, quality: int) -> str:
    def dm(v: float, width: int) -> str:
        d = int(abs(v))
        return f"{d:0{width}d}{(abs(v) - d) * 60:010.7f}"

    return str(pynmea2.GGA("GP", "GGA", ("120000.00", dm(lat, 2), "N" if lat >= 0 else "S",
                                         dm(lon, 3), "E" if lon >= 0 else "W", str(quality),
                                         "20", "0.6", "488.0", "M", "47.0", "M", "", "")))


def test_a_tracker_is_asked_for_its_fixes_at_the_sources_rate():
    """A PX4 tracker streams GLOBAL_POSITION_INT at 50 Hz by itself (its onboard set; the mock
    the same): the source asks it for its own rate once it hears it, or every agent would get
    the target five times as often as meant (it did: the source asked only while no fix
    came)."""
    src_port = free_udp_port()
    with _tracker([src_port]):
        target = MavlinkTarget(f"udpin:127.0.0.1:{src_port}", 200, SITE, rate_hz=10.0)
        try:
            assert _fixes(target, 5)
            t_end = time.monotonic() + 1.0  # the request taken by then
            while time.monotonic() < t_end:
                target.poll()
                time.sleep(0.05)  # draining the queue while the stream settles
            n, t0, heard0 = 0, time.monotonic(), target.heard
            while time.monotonic() < t0 + 3.0:
                n += len(target.poll())
                time.sleep(0.05)  # draining the queue over the measured window
            rate = n / (time.monotonic() - t0)
            heard = (target.heard - heard0) / (time.monotonic() - t0)
        finally:
            target.close()
    assert 8.0 <= rate <= 12.0, f"{rate:.1f} fixes a second at a 10 Hz source"
    # and nothing it does not read comes fast: ATTITUDE (100 Hz) and PX4's other fast onboard
    # streams (160 a second) asked off; left: the fixes, GPS_RAW_INT 5, SYS_STATUS and
    # EXTENDED_SYS_STATE 5 each, CURRENT_MODE, HEARTBEAT (about 27 a second)
    assert heard < 45.0, f"{heard:.0f} messages a second from the tracker"


def test_an_nmea_receiver_over_udp_gives_site_metres_and_its_accuracy():
    import socket

    port = free_udp_port()
    src = NmeaTarget(f"udp:127.0.0.1:{port}", SITE)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        lat, lon, _ = enu_to_geodetic(12.0, -7.0, 0.0, SITE)
        gst = str(pynmea2.GST("GP", "GST", ("120000.00", "0.01", "0.012", "0.010", "45.0",
                                            "0.013", "0.011", "0.02")))
        for line in (gst, _gga(lat, lon, 4), "$GPGGA,broken*00", _gga(lat, lon, 4)):
            tx.sendto((line + "\r\n").encode(), ("127.0.0.1", port))
        got = _fixes(src, 2)
        assert len(got) == 2 and src.bad_lines == 1
        assert (got[0].x_m, got[0].y_m) == pytest.approx((12.0, -7.0), abs=0.005)
        assert got[0].pos_std_m == pytest.approx(0.013)  # GST's larger axis
    finally:
        tx.close()
        src.close()



def test_a_receiver_sending_impossible_values_neither_stops_the_source_nor_moves_the_target():
    """Sentences with valid checksums but values no receiver reports (found by fuzzing the
    parser): a latitude field 'abc' raised out of the reader thread and ended the source (the
    swarm would have lost its target); an altitude of inf gave a NaN fix; a longitude of
    47 deg E at a site at 8.5 deg E a fix 2700 km off; a negative GST an accuracy below 0.
    Each is dropped and counted; the next good sentence is still a fix."""
    import math
    import socket

    port = free_udp_port()
    src = NmeaTarget(f"udp:127.0.0.1:{port}", SITE)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lat, lon, _ = enu_to_geodetic(3.0, 4.0, 0.0, SITE)
    good = _gga(lat, lon, 4)
    f = good.split("*")[0][1:].split(",")

    def gga(**change) -> str:
        g = list(f)
        for i, v in change.items():
            g[int(i[1:])] = v
        return str(pynmea2.GGA("GP", "GGA", tuple(g[1:])))

    bad_gst = str(pynmea2.GST("GP", "GST", ("120000.00", "0.01", "0.01", "0.01", "45.0",
                                            "-0.5", "-0.4", "0.02")))
    try:
        for line in (gga(f2="abc"), gga(f9="inf"), gga(f4="04700.0000000"), bad_gst, good):
            tx.sendto((line + "\r\n").encode(), ("127.0.0.1", port))
        got = _fixes(src, 1)
        assert len(got) == 1, got
        assert (got[0].x_m, got[0].y_m) == pytest.approx((3.0, 4.0), abs=0.005)
        assert got[0].pos_std_m == 0.02  # the negative GST ignored: RTK fixed's accuracy
        assert src.bad_lines == 2 and src.implausible == 1  # 'abc' and inf; 2700 km
        assert src._thread.is_alive() and all(math.isfinite(x.x_m) for x in got)
    finally:
        tx.close()
        src.close()


def test_a_serial_receiver_that_goes_away_is_waited_for_not_the_end_of_the_source():
    """A USB receiver unplugged: reading its tty fails with EIO (here: a pty whose other side
    closed). The reader ended with that error (the target lost for the rest of the run); now
    it reopens the device once a second until it is back or the source is closed."""
    import os

    master, slave = os.openpty()
    src = NmeaTarget(os.ttyname(slave), SITE)
    try:
        lat, lon, _ = enu_to_geodetic(1.0, 2.0, 0.0, SITE)
        os.write(master, (_gga(lat, lon, 4) + "\r\n").encode())
        got = _fixes(src, 1)
        assert len(got) == 1 and got[0].x_m == pytest.approx(1.0, abs=0.005)
        os.close(master)  # the device goes away: the next read is EIO
        os.close(slave)
        deadline = time.monotonic() + 5.0
        while src._fh.closed is False and time.monotonic() < deadline:
            time.sleep(0.02)  # a bounded wait for the reader to meet the error
        assert src._fh.closed, "the reader never met the failed device"
        assert src._thread.is_alive()  # waiting to reopen it, not dead
    finally:
        src.close()
    assert not src._thread.is_alive()


def test_an_nmea_server_that_closes_the_connection_is_connected_again():
    """A caster or receiver restarted: the reader ended at the closed connection (the target
    lost for the rest of the run); now it connects again once a second."""
    import socket

    port = free_tcp_port()
    srv = socket.create_server(("127.0.0.1", port))
    srv.settimeout(10.0)
    src = NmeaTarget(f"tcp:127.0.0.1:{port}", SITE)
    try:
        for east in (1.0, 6.0):  # one connection each, the first closed by the server
            conn, _ = srv.accept()
            lat, lon, _ = enu_to_geodetic(east, 0.0, 0.0, SITE)
            conn.sendall((_gga(lat, lon, 4) + "\r\n").encode())
            got = _fixes(src, 1)
            conn.close()
            assert len(got) == 1 and got[0].x_m == pytest.approx(east, abs=0.005)
    finally:
        src.close()
        srv.close()

def test_nmea_accuracy_without_gst_follows_the_fix_quality():
    rtk = pynmea2.parse(_gga(47.0, 8.0, 4))
    plain = pynmea2.parse(_gga(47.0, 8.0, 1))
    assert accuracy(rtk, float("nan")) == 0.02
    assert accuracy(plain, float("nan")) == pytest.approx(1.5 * 0.6)


def test_swarm_target_publishes_the_trackers_position_on_the_mesh():
    src_port = free_udp_port()
    zport = free_tcp_port()
    sc = load_scenario(FIELD)
    with _tracker([src_port]), process([
            sys.executable, "-m", "swarm", "target", str(FIELD), "--source",
            f"mavlink:udpin:127.0.0.1:{src_port}", "--sysid", "200", "--listen",
            f"tcp/127.0.0.1:{zport}"]):
        with ZenohMesh(peer_config([], [f"tcp/127.0.0.1:{zport}"])) as mesh:
            mesh.subscribe(keys.target_obs(sc.name), impaired=False)
            seen: list[msg.TargetObs] = []
            deadline = time.monotonic() + 20
            # the accuracy comes with the tracker's first GPS_RAW_INT (1 Hz until the source's
            # 5 Hz request is served): fixes before it say 0, not known
            while (len(seen) < 5 or seen[-1].pos_std_m == 0.0) and time.monotonic() < deadline:
                seen += [m for m in (msg.decode(d) for _, d in mesh.poll())
                         if isinstance(m, msg.TargetObs)]
                time.sleep(0.02)  # the subscriber's queue: a bounded wait
    assert len(seen) >= 5
    assert (seen[-1].x_m, seen[-1].y_m) == pytest.approx((1.9, 1.9), abs=0.1)
    assert seen[-1].pos_std_m == pytest.approx(0.02)
    assert [m.seq for m in seen] == sorted(m.seq for m in seen)


def test_follow_target_from_a_ground_station_is_a_fix():
    """A GCS's FOLLOW_TARGET (its own GNSS: a phone or a handheld tracker) of system 42."""
    port = free_udp_port()
    target = MavlinkTarget(f"udpin:127.0.0.1:{port}", 42, SITE)
    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=42,
                                     source_component=190)
    try:
        lat, lon, alt = enu_to_geodetic(-4.0, 9.0, 0.0, SITE)
        got: list = []
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            gcs.mav.follow_target_send(int(time.time() * 1000), 1, int(round(lat * 1e7)),
                                       int(round(lon * 1e7)), alt, [0, 0, 0], [0, 0, 0],
                                       [1, 0, 0, 0], [0, 0, 0], [0, 0, 0], 0)
            got = _fixes(target, 1, 0.5)
        assert got and (got[0].x_m, got[0].y_m) == pytest.approx((-4.0, 9.0), abs=0.02)
    finally:
        target.close()
        gcs.close()
