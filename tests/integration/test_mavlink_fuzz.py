"""Fuzz of the MAVLink ingress: 1e5 random and mutated datagrams on a link's port beside a real
autopilot stream (a noisy radio): the link's reader survives, every state it reports is
finite where it must be, the onboard core never commands a non-finite setpoint from it, and
the autopilot's own stream takes over again at once."""

from __future__ import annotations

import logging
import math
import os
import socket
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from swarm.config import load_scenario  # noqa: E402
from swarm.field.agent import own_state  # noqa: E402
from swarm.onboard.core import OnboardCore  # noqa: E402
from swarm.onboard.inputs import Action, Inputs  # noqa: E402
from swarm.scenario import build  # noqa: E402
from swarm.vehicle.mavlink_link import MavlinkLink  # noqa: E402
from tests.conftest import ROOT  # noqa: E402
from tests.integration.procs import free_udp_port, mock_vehicle  # noqa: E402

# alone: a swarm or a CPU load of its own, run one at a time (make test)
pytestmark = [pytest.mark.integration, pytest.mark.alone]
N = 100_000


def _frame(rng: np.random.Generator, mav: mavlink2.MAVLink) -> bytes:
    """One valid frame from the autopilot's system id (one of eight kinds, at random) with
    random, NaN and extreme fields."""
    f32 = [math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0]

    def pick(scale: float) -> float:
        return float(rng.choice(f32)) if rng.random() < 0.3 else float(rng.normal(0, scale))

    i32 = int(2**31 - 1)
    kinds = [
        lambda: mav.heartbeat_encode(int(rng.integers(0, 30)), int(rng.integers(0, 20)),
                                     int(rng.integers(0, 256)), int(rng.integers(0, 2**32)),
                                     int(rng.integers(0, 9))),
        lambda: mav.global_position_int_encode(int(rng.integers(0, 2**32)),
                                               *(int(v) for v in rng.integers(-i32, i32, 4)),
                                               *(int(v) for v in rng.integers(-32768, 32767, 3)),
                                               int(rng.integers(0, 65536))),
        lambda: mav.attitude_encode(int(rng.integers(0, 2**32)), *(pick(3.0) for _ in range(6))),
        lambda: mav.local_position_ned_encode(int(rng.integers(0, 2**32)),
                                              *(pick(50.0) for _ in range(6))),
        lambda: mav.sys_status_encode(*(int(v) for v in rng.integers(0, 2**31, 3)),
                                      int(rng.integers(0, 1001)), int(rng.integers(0, 65536)),
                                      int(rng.integers(-32768, 32767)),
                                      int(rng.integers(-128, 127)),
                                      *(int(v) for v in rng.integers(0, 65536, 6))),
        lambda: mav.gps_raw_int_encode(int(rng.integers(0, 2**63)), int(rng.integers(0, 9)),
                                       *(int(v) for v in rng.integers(-i32, i32, 3)),
                                       *(int(v) for v in rng.integers(0, 65536, 4)),
                                       int(rng.integers(0, 256))),
        lambda: mav.statustext_encode(int(rng.integers(0, 8)), bytes(rng.integers(0, 256, 50,
                                                                                    dtype=np.uint8))),
        lambda: mav.command_ack_encode(int(rng.integers(0, 65536)), int(rng.integers(0, 256))),
    ]
    return kinds[int(rng.integers(0, len(kinds)))]().pack(mav)


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no NaN arithmetic on what it reports
def test_a_hundred_thousand_bad_datagrams_on_the_autopilot_link(caplog):
    rng = np.random.default_rng(7)
    port = free_udp_port()
    m = build(load_scenario(ROOT / "configs" / "paper-field.toml"))
    core = OnboardCore(m, 2)
    with mock_vehicle(2, "px4", [f"udpout:127.0.0.1:{port}"]):
        link = MavlinkLink(f"udpin:127.0.0.1:{port}", sysid=2, watchdog_s=0.1)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            link.connect(10.0)
            sent = {"random": 0, "mutated": 0, "valid": 0}
            mav = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
            nonfinite_setpoints = 0
            t0 = time.monotonic()
            for k in range(N):
                if k % 2:
                    data = rng.integers(0, 256, int(rng.integers(1, 300)),
                                        dtype=np.uint8).tobytes()
                    sent["random"] += 1
                else:
                    frame = bytearray(_frame(rng, mav))
                    if rng.random() < 0.5:  # a bit error on the radio (the CRC catches it)
                        frame[int(rng.integers(0, len(frame)))] ^= 1 << int(rng.integers(0, 8))
                        sent["mutated"] += 1
                    else:
                        sent["valid"] += 1
                    data = bytes(frame)
                tx.sendto(data, ("127.0.0.1", port))
                if k % 500 == 0:  # the agent's view of it, through the onboard core
                    now = time.monotonic() - t0
                    st = link.state()
                    own = own_state(st, now, time.monotonic(), link.flavour)
                    r = core.step(Inputs(now, own, (), action=Action.START if k == 0 else
                                         Action.NONE))
                    sp = r.setpoint
                    nonfinite_setpoints += not all(math.isfinite(v) for v in
                                                   (sp.v_m_s, sp.w_rad_s, sp.vz_m_s))
                    time.sleep(0.001)  # the sender's own pacing: keep the socket from overflowing
            assert link.hub._thread.is_alive()  # the reader survived every one
            assert nonfinite_setpoints == 0
            # the autopilot's own stream takes over again: a plausible state within 2 s
            deadline = time.monotonic() + 2.0
            ok = False
            while not ok and time.monotonic() < deadline:
                s = link.state()
                ok = (s is not None and s.link_ok and all(math.isfinite(v) for v in (
                    s.x_m, s.y_m, s.heading_rad)) and math.hypot(s.x_m, s.y_m) < 100.0)
                time.sleep(0.05)  # polling the link's state, bounded by the deadline
            assert ok, link.state()
            errors = link.hub.conn.mav.total_receive_errors
            print(f"sent {sent}; pymavlink receive errors {errors}, packets "
                  f"{link.hub.conn.mav.total_packets_received}, implausible ignored "
                  f"{link.implausible}")
            assert errors > 0 and sum(sent.values()) == N
            assert link.implausible > 0  # NaN yaws and impossible positions, ignored
            # no handler raised on the reader thread (it would log "error handling ...")
            assert not [r for r in caplog.records if r.levelno >= logging.ERROR], \
                [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR][:3]
        finally:
            tx.close()
            link.close()
