"""A control loop as a process of its own, for tests that freeze it (SIGSTOP): it connects a
link (either backend) to a PX4 rover mock, takes offboard, and sends (1 m/s, 0) every 50 ms
for SECONDS without ever looking at the mode, as a thawed agent's first step does not.

    python -m tests.integration.link_driver BACKEND URL SYSID SECONDS

Prints ``driving`` once in offboard, then at the end one JSON line: refused setpoints and
watchdog trips.
"""

from __future__ import annotations

import json
import sys
import time


def main(backend: str, url: str, sysid: int, seconds: float) -> int:
    if backend == "mavsdk":
        from swarm.vehicle.mavsdk_link import MavsdkLink as Link
    else:
        from swarm.vehicle.mavlink_link import MavlinkLink as Link
    link = Link(url, sysid, watchdog_s=0.1)
    try:
        link.connect(15.0)
        link.arm()
        link.send_setpoint(1.0, 0.0)
        link.start_guided()
        print("driving", flush=True)
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            link.send_setpoint(1.0, 0.0)
            time.sleep(0.05)  # the loop's period
        print(json.dumps({"refused": link.refused_setpoints,
                          "watchdog_trips": link.watchdog_trips}), flush=True)
    finally:
        link.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])))
