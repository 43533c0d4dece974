"""CPU of 20 mock vehicles streaming what an agent asks (each read by a socket, as by its
agent, which asks it for the link's streams: ``mavlink_link.wanted_streams``), the CPU
of one pass of a mock's loop, and setpoint-to-motion latency of one mock.

Prints its figures. Everything on 127.0.0.1; every process is stopped at the end.
"""

from __future__ import annotations

import os
import select
import socket
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from swarm.vehicle.mavlink_link import MavlinkLink  # noqa: E402
from tests.integration.procs import Truth, free_udp_port, mock_vehicle  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / TICK


def _requests(autopilot: str, sysid: int) -> bytes:
    """The stream requests an agent's link sends this autopilot (``wanted_streams``), encoded."""
    from swarm.vehicle import flavours as fl
    from swarm.vehicle.mavlink_env import mavutil
    from swarm.vehicle.mavlink_link import wanted_streams

    mav = mavutil.mavlink.MAVLink(None, srcSystem=200, srcComponent=191)
    groups, intervals = wanted_streams(fl.flavour(autopilot), 20.0)
    out = [mav.request_data_stream_encode(sysid, 1, s, hz, 1).pack(mav) for s, hz in groups]
    out += [mav.command_long_encode(sysid, 1, fl.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(m),
                                    float(us), 0, 0, 0, 0, 0).pack(mav) for m, us in intervals]
    return b"".join(out)


def _drain(socks: list[socket.socket], done: threading.Event,
           ask: dict[socket.socket, bytes], got: list[int]) -> None:
    """Read every mock's telemetry, as its agent would (a port nobody reads makes each send
    an ICMP error, a cost no SITL run has), having asked each for the streams its agent
    asks for (``ask``) at its first datagram; ``got[0]`` counts the datagrams."""
    while not done.is_set():
        for s in select.select(socks, [], [], 0.2)[0]:
            _, addr = s.recvfrom(65536)
            got[0] += 1
            if s in ask:
                s.sendto(ask.pop(s), addr)


def cpu_of_mocks(n: int = 20, seconds: float = 10.0) -> None:
    from contextlib import ExitStack

    with ExitStack() as stack:
        socks = []
        for _ in range(n):
            s = stack.enter_context(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        done = threading.Event()
        ask = {s: _requests("px4", i + 1) for i, s in enumerate(socks)}
        got = [0]
        reader = threading.Thread(target=_drain, args=(socks, done, ask, got), daemon=True)
        reader.start()
        stack.callback(reader.join)
        stack.callback(done.set)
        procs = [stack.enter_context(mock_vehicle(i + 1, "px4",
                                                  [f"udpout:127.0.0.1:{s.getsockname()[1]}"]))
                 for i, s in enumerate(socks)]
        time.sleep(2.0)  # let them start (benchmark pacing, not test synchronisation)
        c0, g0 = [cpu_seconds(p.pid) for p in procs], got[0]
        t0 = time.monotonic()
        time.sleep(seconds)
        c1, g1 = [cpu_seconds(p.pid) for p in procs], got[0]
        wall = time.monotonic() - t0
    per = [(b - a) / wall * 100 for a, b in zip(c0, c1)]
    print(f"{n} mock vehicles streaming what an agent asks ({(g1 - g0) / wall / n:.0f} "
          f"datagrams a second each), 200 Hz physics, {wall:.1f} s:")
    print(f"  CPU per process: median {statistics.median(per):.1f} %, max {max(per):.1f} % "
          f"of one core; total {sum(per):.0f} % (machine: {os.cpu_count()} cores = "
          f"{100 * os.cpu_count()} %)")


def loop_cost(seconds: float = 5.0) -> None:
    """CPU per pass of one mock's loop (receive, autopilot, physics, streams) run without
    sleeping, in this process: the loop's own work, without the wake-ups and the cold caches
    a 200 Hz loop also pays (those show in the per-process figure above)."""
    from mock_vehicle import cli
    from mock_vehicle.endpoint import MockVehicle

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        args = ["--sysid", "1", "--autopilot", "px4", "--start", "0,0,90", "--telemetry-rate",
                "20", "--loop-rate", "100000",
                "--mavlink", f"udpout:127.0.0.1:{sink.getsockname()[1]}"]
        v = MockVehicle(cli.options_from_args(cli.build_parser().parse_args(args)))
        timer = threading.Timer(seconds, lambda: setattr(v, "running", False))
        timer.start()
        t0 = time.thread_time()
        v.run()
        cpu = time.thread_time() - t0
        timer.cancel()
    loops = v.counters["loops"]
    print(f"one loop pass, never sleeping: {cpu / loops * 1e6:.1f} us of CPU ({loops} passes; "
          f"at 200 Hz that is {cpu / loops * 200 * 100:.2f} % of a core)")


def latency(trials: int = 20) -> None:
    truth = Truth()
    port = free_udp_port()
    lat = []
    try:
        with mock_vehicle(1, "ardupilot", [f"udpout:127.0.0.1:{port}"], truth.port,
                          # no lag, and ArduPilot Rover's speed ramp (ATC_ACCEL_MAX, 1 m/s^2 by
                          # default) off: the figure is the link and the physics step only
                          extra=["--lag", "0.0", "--max-accel", "1000",
                                 "--param", "ATC_ACCEL_MAX=0"]):
            link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=1)
            try:
                link.connect(10.0)
                link.arm()
                link.start_guided()
                for _ in range(trials):
                    link.send_setpoint(0.0, 0.0)
                    truth.wait_for(lambda s: s and abs(s[-1]["v"]) < 1e-6, 2.0)
                    t0 = time.monotonic()
                    link.send_setpoint(1.0, 0.0)
                    ok = truth.wait_for(
                        lambda s, t0=t0: s and s[-1]["rx"] > t0 and s[-1]["v"] > 0.5, 2.0)
                    if ok:
                        lat.append((truth.samples[-1]["rx"] - t0) * 1000)
            finally:
                link.close()
    finally:
        truth.close()
    lat.sort()
    print(f"setpoint-to-motion latency (send -> first ground-truth sample moving), {len(lat)} "
          f"trials: median {statistics.median(lat):.1f} ms, p90 {lat[int(0.9 * len(lat)) - 1]:.1f}"
          f" ms, max {lat[-1]:.1f} ms (ArduPilot Rover's loop at SCHED_LOOP_RATE 50 Hz: a "
          f"setpoint waits up to 20 ms for the next pass)")


if __name__ == "__main__":
    cpu_of_mocks()
    loop_cost()
    latency()
