"""A real MAVProxy ground station connects to a mock and sees its mode and arming state."""

from __future__ import annotations

import shutil
import sys
import threading
from pathlib import Path

import pytest

from swarm.vehicle.mavlink_link import MavlinkLink
from tests.integration.procs import free_udp_ports, mock_vehicle, process

pytestmark = pytest.mark.integration


class Lines:
    """Reads a process's output in a thread; waits for a line containing a text."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self.cv = threading.Condition()
        self._t = threading.Thread(target=self._run, args=(stream,), daemon=True)
        self._t.start()

    def _run(self, stream) -> None:
        for raw in iter(stream.readline, b""):
            with self.cv:
                self.lines.append(raw.decode(errors="replace"))
                self.cv.notify_all()

    def wait(self, text: str, timeout_s: float) -> bool:
        with self.cv:
            return self.cv.wait_for(lambda: any(text in ln for ln in self.lines), timeout_s)


def test_mavproxy_sees_mode_and_arming(tmp_path):
    exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
    assert exe, "MAVProxy is a dev dependency (pyproject.toml)"
    gcs, agent = free_udp_ports(2)
    with mock_vehicle(1, "ardupilot", [f"udpout:127.0.0.1:{gcs}", f"udpout:127.0.0.1:{agent}"]):
        with process([sys.executable, exe, f"--master=udpin:127.0.0.1:{gcs}", "--daemon",
                      "--non-interactive", "--default-modules=arm,mode,param",
                      f"--state-basedir={tmp_path}"]) as mp:
            out = Lines(mp.stdout)
            assert out.wait("online system 1", 15.0), out.lines
            assert out.wait("Mode MANUAL", 10.0), out.lines  # Rover's INITIAL_MODE 0
            assert out.wait("Received", 10.0), out.lines  # parameter download finished
            link = MavlinkLink(f"udpin:127.0.0.1:{agent}", sysid=1)
            try:
                link.connect(10.0)
                link.arm()
                assert out.wait("ARMED", 10.0), out.lines
                link.start_guided()
                assert out.wait("Mode GUIDED", 10.0), out.lines
            finally:
                link.close()
