"""SITL timing: state-to-neighbour-setpoint latency, control-loop jitter, largest real-time swarm.

Runs `swarm sitl` on generated circle scenarios of N agents and prints, from the agents' input
recordings and telemetry: the latency from a vehicle's state (its stamp) to the neighbour's
next control step that used it, which sends the setpoint at once (p50, p99); the control-period
jitter; missed periods (a period longer than 1.5 x nominal). Everything on 127.0.0.1.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from swarm.field import recording
from swarm.mesh import messages

ROOT = Path(__file__).resolve().parents[1]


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


def run(n: int, duration: float, tmp: Path) -> None:
    cfg = tmp / f"bench-{n}.toml"
    cfg.write_text(circle_config(n))
    out = tmp / f"run-{n}"
    subprocess.run([sys.executable, "-m", "swarm", "sitl", str(cfg), "--duration", str(duration),
                    "--out", str(out)], check=False, capture_output=True, timeout=duration + 180)
    s = json.loads((out / "summary.json").read_text())
    lat = []
    for i in range(1, n + 1):
        _, steps = recording.read(out / "inputs" / f"agent_{i}.inputs")
        for st in steps:
            for smp in st.samples:
                m = messages.decode(smp.payload)
                if isinstance(m, messages.AgentState):
                    lat.append(st.now - m.t_s)
    lat_ms = np.array(lat) * 1000
    jit = [a["loop_jitter_s"] * 1000 for a in s["agents"].values() if a["loop_jitter_s"]]
    missed = sum(a["missed_periods"] or 0 for a in s["agents"].values())
    print(f"N = {n:2d}: state -> neighbour's next setpoint p50 {np.percentile(lat_ms, 50):6.1f} ms"
          f", p99 {np.percentile(lat_ms, 99):6.1f} ms; loop jitter (std) median "
          f"{np.median(jit):.2f} ms, max {max(jit):.2f} ms; missed periods {missed} "
          f"(in {duration:g} s at 20 Hz); hard limits ok: {s['hard_constraints_ok']}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="5,10,20")
    ap.add_argument("--duration", type=float, default=20.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in a.sizes.split(",")):
            run(n, a.duration, Path(tmp))
