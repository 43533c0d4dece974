"""Deployed mode over seeded random scenarios, 60 s each at 20 Hz. Prints its figures.

The issue's target is 1000 scenarios in under 60 s wall on 2 cores; this prints what the
current per-scenario loop (2 worker processes) takes, and extrapolates nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from swarm import deployed_sim, montecarlo
from swarm.config import VehicleConfig, load_scenario
from swarm.scenario import build


def one(path: str) -> float:
    sc = load_scenario(path)
    sc = dataclasses.replace(sc, vehicle=VehicleConfig(sc.vehicle.max_speed_m_s,
                                                       sc.vehicle.max_turn_rate_rad_s, 20.0))
    t0 = time.perf_counter()
    deployed_sim.simulate_deployed(build(sc), 60.0)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        paths = [str(p) for p in montecarlo.generate(a.count, 99, Path(tmp))]
        t0 = time.perf_counter()
        with ProcessPoolExecutor(a.jobs) as pool:
            per = list(pool.map(one, paths))
        wall = time.perf_counter() - t0
    print(f"{a.count} scenarios x 60 s at 20 Hz, deployed mode, {a.jobs} workers: "
          f"{wall:.1f} s wall ({sum(per) / len(per):.2f} s per scenario per worker); "
          f"target: 1000 in < 60 s")


if __name__ == "__main__":
    main()
