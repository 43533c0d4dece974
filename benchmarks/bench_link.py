"""CPU of one agent's vehicle link (``MavlinkLink``) against a mock autopilot. Prints its figures.

One process holds the link, steps on each position as the agent's loop does (``wait_state``)
and sends no setpoints; the mock runs in its own process on 127.0.0.1 with its autopilot's own
stream rates (PX4 streams its onboard set until asked: ATTITUDE 100 Hz, GLOBAL_POSITION_INT 50,
...; ArduPilot nothing). The figure is this process's CPU (the link's receive and transmit
threads and the stepping) per second of wall time, and the positions a second it took.
``--against DIR`` runs the same on another checkout (e.g. a `git worktree` of an older commit)
first, alternating, with that checkout's mock too: only same-sitting ratios mean anything on a
VM whose speed drifts.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def measure(autopilot: str, seconds: float) -> tuple[float, float]:
    """(share of a core, positions a second) of a link stepping on a mock's positions."""
    sys.path.insert(0, os.environ.get("PYTHONPATH") or str(ROOT))
    from swarm.vehicle.mavlink_link import MavlinkLink
    from tests.integration.procs import free_udp_port, mock_vehicle

    port = free_udp_port()
    with mock_vehicle(5, autopilot, [f"udpout:127.0.0.1:{port}"], None, "0,0,0"):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=5, setpoint_rate_hz=20.0)
        try:
            link.connect(10.0)
            seen = link.wait_state(0, 1.0)
            t_end = time.monotonic() + 3.0  # past the stream requests' first second
            while time.monotonic() < t_end:
                seen = link.wait_state(seen, 1.0)
            c0, t0, s0 = time.process_time(), time.monotonic(), seen
            while time.monotonic() < t0 + seconds:
                seen = link.wait_state(seen, 1.0)
            wall = time.monotonic() - t0
            return (time.process_time() - c0) / wall, (seen - s0) / wall
        finally:
            link.close()


def _run(tree: Path, autopilot: str, seconds: float) -> tuple[float, float]:
    env = {**os.environ, "PYTHONPATH": str(tree.resolve())}
    r = subprocess.run([sys.executable, __file__, "--raw", "--autopilot", autopilot,
                        "--seconds", str(seconds)], env=env, cwd=tree, capture_output=True,
                       text=True, check=True)
    cpu, pos = r.stdout.split()
    return float(cpu), float(pos)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"], action="append")
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--against", help="another checkout to measure in turn (the reference)")
    ap.add_argument("--raw", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    aps = a.autopilot or ["px4", "ardupilot"]
    if a.raw:
        cpu, pos = measure(aps[0], a.seconds)
        print(f"{cpu} {pos}")
        return
    for autopilot in aps:
        for k in range(a.rounds):
            trees = ([Path(a.against)] if a.against else []) + [ROOT]
            for tree in trees:
                cpu, pos = _run(tree, autopilot, a.seconds)
                name = "reference" if tree != ROOT else "this tree"
                print(f"{autopilot:9s} round {k + 1} {name:9s}: the link {100 * cpu:.2f} % of a "
                      f"core, {pos:.1f} positions a second")


if __name__ == "__main__":
    main()
