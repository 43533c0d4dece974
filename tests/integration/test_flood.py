"""A mesh peer flooding an agent as fast as it can: the agent's control loop keeps its period,
its memory stays flat, and its telemetry names the flooded sources (swarm.mesh.limits)."""

from __future__ import annotations

import json
import select
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from swarm.field.capacity import cpu_times, steal_share, throttled_s, throttled_share
from swarm.mesh import keys, limits
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import ZenohMesh, peer_config
from tests.conftest import ROOT
from tests.integration.procs import (
    free_tcp_port,
    free_udp_port,
    judge_timing,
    mock_vehicle,
    process,
)

# alone: a swarm or a CPU load of its own, run one at a time (make test)
pytestmark = [pytest.mark.integration, pytest.mark.alone]

FIELD = ROOT / "configs" / "paper-field.toml"
FLOOD_S = 10.0


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


class _Telemetry:
    """Agent 2's telemetry as it arrives on a real Zenoh session."""

    def __init__(self, mesh: ZenohMesh) -> None:
        self.mesh = mesh
        self.rows: list[tuple[float, msg.Telemetry]] = []
        mesh.subscribe(keys.telemetry("paper-field", 2), impaired=False)

    def wait(self, cond, timeout_s: float) -> msg.Telemetry:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for _, data in self.mesh.poll():
                self.rows.append((time.monotonic(), msg.decode(data)))
            if self.rows and cond(self.rows[-1][1]):
                return self.rows[-1][1]
            time.sleep(0.02)  # polling an inbox, not synchronising: the deadline decides
        raise AssertionError(f"telemetry condition not met in {timeout_s} s "
                             f"(last: {self.rows[-1][1] if self.rows else None})")


def test_a_flooding_peer_neither_stalls_the_loop_nor_grows_memory(tmp_path):
    mav, z_agent = free_udp_port(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{z_agent}"
    with ExitStack() as st:
        st.enter_context(mock_vehicle(2, "px4", [f"udpout:127.0.0.1:{mav}"]))
        agent = st.enter_context(process(
            [sys.executable, "-m", "swarm", "agent", str(FIELD), "--agent", "2", "--vehicle",
             f"udpin:127.0.0.1:{mav}", "--listen", endpoint], output=tmp_path / "agent.log"))
        mesh = st.enter_context(ZenohMesh(peer_config(["tcp/127.0.0.1:0"], [endpoint])))
        tel = _Telemetry(mesh)
        before = tel.wait(lambda m: m.link_ok, 30.0)
        rss0 = _rss_kb(agent.pid)
        flooder = st.enter_context(process(
            [sys.executable, "-m", "swarm.field.flood", "paper-field", str(FLOOD_S),
             "--victim", "3", endpoint]))
        # from the flood's start (the flooder's own start-up is not counted: a slow spell
        # once took most of 8 s), the 80 Hz keys (3's state, the target's) named flooded; the
        # commands' 200 Hz cap is not always reached by a flooder sharing two cores with the
        # agent (counted below)
        ready, _, _ = select.select([flooder.stdout], [], [], 30.0)
        assert ready and b"flooding" in flooder.stdout.readline(), "the flooder did not start"
        c0, q0, t0 = cpu_times(), throttled_s(), time.monotonic()
        at_cap = tel.wait(lambda m: {"3", "target"} <= set(m.mesh_flooded), 8.0)
        t_flood, rss1 = time.monotonic(), _rss_kb(agent.pid)
        missed1 = at_cap.missed_periods
        flooder.wait(timeout=FLOOD_S + 20)
        sent = json.loads(flooder.stdout.read().decode().strip().splitlines()[-1])
        last = tel.wait(lambda m: True, 2.0)
        rss2, t_end = _rss_kb(agent.pid), time.monotonic()
        steal = steal_share(c0, cpu_times())
        throttled = throttled_share(q0, time.monotonic() - t0)
    during = [m for t, m in tel.rows if t_flood <= t <= t_end]
    rate = sent["put"] / sent["seconds"]
    print(f"flood {rate:.0f} msg/s; agent RSS {rss0} -> {rss1} -> {rss2} kB; missed periods "
          f"{before.missed_periods} -> {missed1} -> {last.missed_periods}; loop "
          f"{1e3 * last.loop_period_mean_s:.2f} +- {1e3 * last.loop_jitter_s:.2f} ms; "
          f"invalid {last.dropped_invalid}; received from 3: {last.received.get('3')}; host steal "
          f"{steal:.1%}")
    assert rate > 20_000, sent  # it was a flood (thousands of times the 20 Hz a peer uses)
    # memory flat (not growing with the 1e5+ messages)
    assert rss2 - rss1 < 4096, (rss1, rss2)
    # what reached Python was cut to the caps: agent 3's states at most 80/s, the garbage at
    # most the target's and the commands' caps, not the flood's rate
    lim = limits.for_swarm("paper-field", 5, 20.0)
    garbage_cap = lim.cap(keys.target_obs("paper-field")) + lim.cap(keys.command("paper-field",
                                                                                 "all"))
    assert last.received["3"] <= 80 * (FLOOD_S + 2)
    assert last.dropped_invalid <= garbage_cap * (FLOOD_S + 2)
    log = (tmp_path / "agent.log").read_text()
    assert log.count("dropped") <= 2 * 2 * (FLOOD_S / 5 + 1)  # a summary per key per 5 s
    # the loop kept its 50 ms period: no more than 2 missed periods (> 75 ms) in 100 during the
    # flood, with the flooder using one of this machine's two cores; telemetry kept its 5 Hz
    missed = last.missed_periods - missed1
    judge_timing(steal, [
        (missed <= (t_end - t_flood) * 20 * 2 / 100, f"{missed} missed periods"),
        (abs(last.loop_period_mean_s - 0.05) < 0.0025 and last.loop_jitter_s < 0.01,
         f"loop {1e3 * last.loop_period_mean_s:.2f} +- {1e3 * last.loop_jitter_s:.2f} ms"),
        (len(during) >= 0.8 * 5 * (t_end - t_flood),
         f"{len(during)} telemetry messages in {t_end - t_flood:.1f} s")], throttled)
