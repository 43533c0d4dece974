"""Deployed mode over seeded random scenarios, 60 s each at 20 Hz, batched. Prints its figures.

The scenarios come from `swarm montecarlo` (seed 99) with the control rate forced to 20 Hz,
and run as vectorised batches (`simulate_deployed_many`) on `--jobs` worker processes.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from swarm.config import VehicleConfig, load_scenario
from swarm.scenario import build
from swarm.sim import deployed as deployed_sim
from swarm.sim import montecarlo


def chunk(paths: list[str]) -> int:
    models = []
    for p in paths:
        sc = load_scenario(p)
        v = sc.vehicle
        sc = dataclasses.replace(sc, vehicle=VehicleConfig(v.max_speed_m_s,
                                                           v.max_turn_rate_rad_s, 20.0))
        models.append(build(sc))
    res = deployed_sim.simulate_deployed_many(models, 60.0)
    return sum(r.checks.hard_violations == 0 for r in res)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=250)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        paths = [str(p) for p in montecarlo.generate(a.count, 99, Path(tmp))]
        parts = [paths[i:i + a.chunk] for i in range(0, len(paths), a.chunk)]
        t0 = time.perf_counter()
        with ProcessPoolExecutor(a.jobs) as pool:
            ok = sum(pool.map(chunk, parts))
        wall = time.perf_counter() - t0
    print(f"{a.count} scenarios x 60 s at 20 Hz, deployed mode, batches of {a.chunk} on "
          f"{a.jobs} workers: {wall:.1f} s wall ({wall / a.count * 1000:.0f} ms per scenario); "
          f"{ok} without a hard-limit violation; target: 1000 in < 60 s")


if __name__ == "__main__":
    main()
