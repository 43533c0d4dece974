"""Deployed mode over seeded random scenarios, 60 s each at 20 Hz, batched. Prints its figures.

The scenarios come from `swarm montecarlo` (seed 99) with the control rate forced to 20 Hz,
and run as vectorised batches (`simulate_deployed_many`) on `--jobs` worker processes. The goal
(issue 14): 1000 scenarios in under 11 s on the 2-core CI machine. ``--against DIR`` runs the
same benchmark on another checkout (e.g. a `git worktree` of an older commit) first, in the same
sitting, and prints the ratio.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

GOAL_S = 11.0  # 1000 scenarios x 60 s at 20 Hz on 2 cores (issue 14)


def chunk(paths: list[str]) -> tuple[int, str]:
    import hashlib

    import numpy as np

    from swarm.config import VehicleConfig, load_scenario
    from swarm.scenario import build
    from swarm.sim import deployed as deployed_sim

    models = []
    for p in paths:
        sc = load_scenario(p)
        v = sc.vehicle
        sc = dataclasses.replace(sc, vehicle=VehicleConfig(v.max_speed_m_s,
                                                           v.max_turn_rate_rad_s, 20.0))
        models.append(build(sc))
    res = deployed_sim.simulate_deployed_many(models, 60.0)
    h = hashlib.sha256()
    for r in res:  # the trajectories, to show two trees give the same results
        h.update(np.ascontiguousarray(r.traj.p).tobytes())
        h.update(np.ascontiguousarray(r.traj.v).tobytes())
    return sum(r.checks.hard_violations == 0 for r in res), h.hexdigest()


def measure(count: int, jobs: int, size: int) -> tuple[float, int, str]:
    from swarm.sim import montecarlo

    with tempfile.TemporaryDirectory() as tmp:
        paths = [str(p) for p in montecarlo.generate(count, 99, Path(tmp))]
        parts = [paths[i:i + size] for i in range(0, len(paths), size)]
        t0 = time.perf_counter()
        with ProcessPoolExecutor(jobs) as pool:
            out = list(pool.map(chunk, parts))
        wall = time.perf_counter() - t0
    return wall, sum(o[0] for o in out), "".join(o[1][:8] for o in out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=1000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=250)
    ap.add_argument("--against", help="another checkout to measure first (the reference)")
    ap.add_argument("--raw", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.raw:
        wall, ok, digest = measure(a.count, a.jobs, a.chunk)
        print(f"{wall} {ok} {digest}")
        return
    ref = None
    if a.against:
        env = {**os.environ, "PYTHONPATH": str(Path(a.against).resolve())}
        r = subprocess.run([sys.executable, __file__, "--raw", "--count", str(a.count),
                            "--jobs", str(a.jobs), "--chunk", str(a.chunk)], env=env,
                           capture_output=True, text=True, check=True)
        w, ok, digest = r.stdout.split()
        ref = (float(w), int(ok), digest)
        print(f"reference {a.against}: {ref[0]:.1f} s wall ({ref[0] / a.count * 1000:.0f} ms per "
              f"scenario), {ref[1]} without a hard-limit violation")
    wall, ok, digest = measure(a.count, a.jobs, a.chunk)
    per = wall / a.count
    print(f"{a.count} scenarios x 60 s at 20 Hz, deployed mode, batches of {a.chunk} on "
          f"{a.jobs} workers: {wall:.1f} s wall ({per * 1000:.0f} ms per scenario); "
          f"{ok} without a hard-limit violation")
    print(f"  1000 scenarios: {per * 1000:.1f} s against the goal of {GOAL_S:g} s "
          f"({'met' if per * 1000 <= GOAL_S else f'{per * 1000 / GOAL_S:.1f}x over'})")
    if ref is not None:
        print(f"  {ref[0] / wall:.2f}x faster than the reference; results "
              f"{'bit-identical' if ref[2] == digest else 'DIFFERENT'} (trajectory digests)")


if __name__ == "__main__":
    main()
