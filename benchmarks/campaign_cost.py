"""What a deployed-mode campaign costs per scenario, and a 1e6 campaign per worker core.

Runs ``swarm batch`` on a lazy seed-range campaign (``swarm montecarlo --lazy``: random N 3-10,
10-50 Hz, 60 s) on this machine's processes (``--jobs``), or on a Dask cluster
(``--scheduler ADDRESS``, its workers started with ``dask worker``), and prints the wall time,
the cost per scenario per worker core, and what 1e6 scenarios cost at that rate. Drawing each
scenario on the worker (its deployability check included) is part of the cost.

    python benchmarks/campaign_cost.py --count 400 --jobs 2 [--chunk 100] [--scheduler tcp://...]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from swarm import campaign


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=400)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--jobs", type=int, default=2, help="local worker processes")
    ap.add_argument("--chunk", type=int, help="scenarios per task (default: swarm batch's)")
    ap.add_argument("--scheduler", help="a Dask scheduler; its workers' cores: --cores")
    ap.add_argument("--cores", type=int, help="worker cores of the cluster (default: --jobs)")
    a = ap.parse_args()
    cores = a.cores or a.jobs
    with tempfile.TemporaryDirectory() as tmp:
        folder, out = Path(tmp) / "campaign", Path(tmp) / "out"
        campaign.write_lazy(folder, a.seed, a.count, 60.0)
        t0 = time.perf_counter()
        rows, _ = campaign.run(folder, "deployed", out, a.jobs, a.scheduler, a.chunk)
        wall = time.perf_counter() - t0
        rates = {}
        for r in rows:
            rates[r.get("control_rate_hz")] = rates.get(r.get("control_rate_hz"), 0) + 1
    per_core = wall * cores / a.count
    print(json.dumps({"scenarios": a.count, "wall_s": round(wall, 2), "worker_cores": cores,
                      "chunk": a.chunk or campaign.default_chunk("deployed", a.count),
                      "errors": sum("error" in r for r in rows),
                      "by_control_rate_hz": rates}))
    print(f"per scenario: {per_core:.3f} s of one worker core (60 s simulated, random N 3-10, "
          f"10-50 Hz)")
    hours = per_core * 1e6 / 3600
    print(f"1e6 scenarios: {hours:.0f} core-hours; on {cores} cores {hours / cores:.1f} h; "
          f"on 100 cores {hours / 100:.1f} h")


if __name__ == "__main__":
    main()
