"""The operator's view of one autopilot link: a .tlog that mavlogdump.py reads (both
directions), and a ground station forwarded through the agent's link, both ways."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from swarm.vehicle.mavlink_link import MavlinkLink  # noqa: E402
from tests.integration.procs import free_udp_ports, mock_vehicle  # noqa: E402

pytestmark = pytest.mark.integration


def test_a_tlog_of_both_directions_and_a_forwarded_ground_station(tmp_path):
    port, gcs_port = free_udp_ports(2)
    tlog = tmp_path / "agent.tlog"
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255,
                                     source_component=190)
    with mock_vehicle(14, "px4", [f"udpout:127.0.0.1:{port}"], None, "0,0,90"):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=14, tlog=str(tlog),
                           gcs=f"udpout:127.0.0.1:{gcs_port}")
        try:
            link.connect(10.0)
            link.arm()  # a command we send: in the log too
            hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert hb is not None and hb.get_srcSystem() == 14  # the autopilot, forwarded
            value = None
            deadline = time.monotonic() + 5
            while value is None and time.monotonic() < deadline:  # the GCS asks the autopilot
                gcs.mav.param_request_read_send(14, 1, b"COM_OF_LOSS_T", -1)
                m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
                # (the agent's own reads, RO_YAW_P at connect, are forwarded too)
                if m is not None and m.param_id.rstrip("\x00") == "COM_OF_LOSS_T":
                    value = m
            assert value is not None and value.param_value == pytest.approx(1.0)
            assert link.hub.forwarded[0] > 0 and link.hub.forwarded[1] > 0
        finally:
            link.close()
            gcs.close()
    dump = subprocess.run([str(Path(sys.executable).parent / "mavlogdump.py"), "--types",
                           "HEARTBEAT,COMMAND_LONG,GLOBAL_POSITION_INT", str(tlog)],
                          capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0, dump.stderr
    out = dump.stdout
    assert "GLOBAL_POSITION_INT" in out  # received
    assert "COMMAND_LONG" in out and "'command' : 400" in out.replace('"', "'") or \
        "command : 400" in out  # sent: the arm command
    assert out.count("HEARTBEAT") >= 2  # the autopilot's and the companion's
