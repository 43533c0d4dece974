"""SITL timing: state-to-neighbour-setpoint latency, control-loop jitter, largest real-time swarm.

Runs `swarm sitl` on generated circle scenarios of N agents and prints, from the agents' input
recordings and telemetry: the latency from a vehicle's state (its stamp) to the neighbour's
next control step that used it, which sends the setpoint at once (p50, p99: of the newest state
of each neighbour in each step while running, and of every state received); each agent's CPU
(share of a core, from /proc, over the middle of the run) and memory; the control-period
jitter; missed periods (a period longer than 1.5 x nominal). Each against issue 14's goal.
And the host's steal over the run: on a VM, the share of CPU time its hypervisor gave to
others, which turns every figure here into the host's. Everything on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from swarm.field import recording  # noqa: E402
from swarm.field.capacity import STEAL_LIMIT, cpu_times, steal_share  # noqa: E402
from swarm.mesh import messages  # noqa: E402


def circle_config(n: int) -> str:
    import math

    sep = [360.0 / n] * n
    r = max(5.0, 1.2 * n / math.pi)
    d = 2 * r * math.sin(math.radians(180.0 / n))
    agents = []
    for i in range(n):
        a = math.radians(i * 360.0 / n)
        agents.append(f"[[agents]]\nposition = [{1.2 * r * math.cos(a):.3f}, "
                      f"{1.2 * r * math.sin(a):.3f}]\nheading_deg = {math.degrees(a) + 90:.1f}\n")
    return f"""name = "bench-{n}"
[formation]
radius = {r:.3f}
separation_deg = {sep}
[limits]
neighbor_max_range = {3 * d:.3f}
neighbor_min_distance = {0.3 * d:.3f}
target_max_range = {3 * r:.3f}
target_min_distance = {0.3 * r:.3f}
[control]
edge_gain = 0.2
heading_gains = [0.5, 0.5]
heading_error_bound_deg = 50
mu = 3.0
performance = {{ initial = 1.0, final = 0.15, rate = 0.1 }}
[target]
position = [0.0, 0.0]
[target.velocity]
offset = [0.5, 0.0]
[vehicle]
max_speed = 3.0
max_turn_rate_deg = 90
control_rate_hz = 20
""" + "\n".join(agents)


def _agents(tag: str) -> list[int]:
    """The pids of this run's agent processes (their command line names its config)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"agent" in cmd and any(tag.encode() in c for c in cmd):
                out.append(int(d.name))
    return out


def _cpu_s(pid: int) -> float:
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return math.nan


def _latencies(out: Path, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(every received state, the newest of each sender per step while running): ms from
    the vehicle state's stamp to the receiving agent's control step."""
    every, used = [], []
    for i in range(1, n + 1):
        _, steps = recording.read(out / "inputs" / f"agent_{i}.inputs")
        for st in steps:
            newest: dict[int, float] = {}
            for smp in st.samples:
                m = messages.decode(smp.payload)
                if isinstance(m, messages.AgentState):
                    every.append(st.now - m.t_s)
                    if m.mode == "running":
                        newest[m.agent] = max(newest.get(m.agent, -math.inf), m.t_s)
            used += [st.now - t for t in newest.values()]
    return np.array(every) * 1000, np.array(used) * 1000


def run(n: int, duration: float, tmp: Path, allow_late: bool) -> None:
    cfg = tmp / f"bench-{n}.toml"
    cfg.write_text(circle_config(n))
    out = tmp / f"run-{n}"
    proc = subprocess.Popen([sys.executable, "-m", "swarm", "sitl", str(cfg), "--duration",
                             str(duration), "--out", str(out),
                             *(["--allow-late"] if allow_late else [])],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    times0 = cpu_times()
    # the agents' CPU over the middle of the run (after the start, before the end)
    window = max(2.0, duration - 15.0)
    cpu, rss = [], []
    try:
        proc.wait(10.0)
    except subprocess.TimeoutExpired:
        pids = _agents(str(cfg))
        t0, c0 = time.monotonic(), {p: _cpu_s(p) for p in pids}
        try:
            proc.wait(window)
        except subprocess.TimeoutExpired:
            dt = time.monotonic() - t0
            for p in pids:
                with contextlib.suppress(OSError):
                    cpu.append((_cpu_s(p) - c0[p]) / dt * 100)
                    rss.append(_rss_mb(p))
    err = proc.communicate(timeout=duration + 180)[1]
    steal = steal_share(times0, cpu_times())
    if proc.returncode == 2 and not (out / "summary.json").exists():
        print(f"N = {n:2d}: refused at start: {err.strip().splitlines()[-1]}")
        return
    s = json.loads((out / "summary.json").read_text())
    every, used = _latencies(out, n)
    jit = [a["loop_jitter_s"] * 1000 for a in s["agents"].values() if a["loop_jitter_s"]]
    missed = sum(a["missed_periods"] or 0 for a in s["agents"].values())
    share = s["missed_period_share"] or 0.0  # over the periods since the swarm came up
    print(f"N = {n:2d}: state -> neighbour's next step: newest used p50 "
          f"{np.percentile(used, 50):5.1f} ms, p99 {np.percentile(used, 99):5.1f} ms (goal "
          f"< 60 at N = 5); every state received p50 {np.percentile(every, 50):5.1f}, p99 "
          f"{np.percentile(every, 99):5.1f} ms")
    if cpu:
        print(f"        agent CPU {np.median(cpu):.1f} % of a core median, {max(cpu):.1f} % max "
              f"(goal < 3 %); RSS {np.median(rss):.0f} MB")
    print(f"        loop jitter (std) median {np.median(jit):.2f} ms, max {max(jit):.2f} ms; "
          f"missed periods {missed} ({share * 100:.2f} %, goal < 0.1 %); hard limits ok: "
          f"{s['hard_constraints_ok']}")
    print(f"        host steal {steal * 100:.1f} % of the machine's CPU during the run (a VM's "
          f"hypervisor running others; above {STEAL_LIMIT:.0%} these figures are the host's, "
          f"not ours)")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="5,10,20")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--allow-late", action="store_true",
                    help="run sizes beyond what swarm sitl's start check allows")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in a.sizes.split(",")):
            run(n, a.duration, Path(tmp), a.allow_late)
