"""Tracking of a circling target by vehicles that answer late: the deployed simulator on
configs/soak.toml (a target circling at 1 m/s, radius 12.5 m, a lap in 79 s) with each
vehicle's speed and turn rate following its command through a first-order lag after a delay of
whole control periods, and each agent told its own pose a period late (the telemetry's age),
as with the mock vehicles and real autopilots. Prints, per 10 s window, the largest distance
error (edge) and each agent's time in heading recovery.

    .venv/bin/python benchmarks/lag_tracking.py [CONFIG] --lag 0.1 --delay 2 --own-age 1
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from swarm.config import load_scenario
from swarm.core.controller import Status
from swarm.scenario import build
from swarm.sim.deployed import Response, simulate_deployed


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("config", nargs="?", default="configs/soak.toml")
    ap.add_argument("--lag", type=float, default=0.1, help="s, first-order (the mock's 0.1 s)")
    ap.add_argument("--delay", type=int, default=2, help="control periods")
    ap.add_argument("--own-age", type=int, default=1, help="control periods")
    ap.add_argument("--duration", type=float, default=150.0, help="s")
    ap.add_argument("--window", type=float, default=10.0, help="s per printed row")
    a = ap.parse_args()
    m = build(load_scenario(a.config))
    t0 = time.perf_counter()
    res = simulate_deployed(m, a.duration, response=Response(a.lag, a.delay, a.own_age))
    wall = time.perf_counter() - t0
    tr = res.traj
    err = np.abs(tr.d - m.d_star[None, :])
    rec = tr.status == Status.HEADING_RECOVERY
    per_s = tr.t.size / max(tr.t[-1], 1e-9)  # log samples per second
    print(f"{a.config}: lag {a.lag} s, command delay {a.delay} periods, own pose {a.own_age} "
          f"periods old, {a.duration:.0f} s simulated in {wall:.1f} s")
    print("window (s)   max |d - d*| (m)  edge   heading recovery per agent (s)")
    for lo in np.arange(0.0, a.duration, a.window):
        k = (tr.t >= lo) & (tr.t < lo + a.window)
        if not k.any():
            continue
        e = err[k].max(axis=0)
        r = " ".join(f"{x / per_s:4.1f}" for x in rec[k].sum(axis=0))
        worst = m.names[int(e.argmax())]
        print(f"{lo:5.0f}-{lo + a.window:<5.0f}  {e.max():15.3f}  {worst:5s}  {r}")
    late = tr.t >= 30.0
    print(f"after 30 s: max |d - d*| {err[late].max():.3f} m, heading recovery "
          f"{rec[late].sum() / per_s:.1f} agent-s; hard-limit violations "
          f"{res.checks.hard_violations}")


if __name__ == "__main__":
    main()
