"""Wall time of the exact Section VI run (50 s of simulated time). Prints its figures."""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

from swarm.config import load_scenario
from swarm.scenario import build
from swarm.sim.exact import simulate_exact
from swarm.sim.summary import summarize

ROOT = Path(__file__).resolve().parents[1]
WHOLE = ("import sys; from swarm.config import load_scenario; from swarm.scenario import build; "
         "from swarm.sim.exact import simulate_exact; "
         "simulate_exact(build(load_scenario(sys.argv[1])))")


def main(repeats: int = 5) -> None:
    model = build(load_scenario(ROOT / "configs" / "paper.toml"))
    simulate_exact(model, 1.0)  # warm-up (imports, caches)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = simulate_exact(model)
        walls.append(time.perf_counter() - t0)
    s = summarize(res)
    print(f"exact Section VI run, {s['duration_s']:.0f} s simulated, {repeats} repeats")
    print(f"  in process: median {statistics.median(walls):.3f} s, min {min(walls):.3f} s, "
          f"max {max(walls):.3f} s")
    whole = []
    for _ in range(3):  # the whole process, imports counted (issue 14's figure)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", WHOLE, str(ROOT / "configs" / "paper.toml")],
                       check=True)
        whole.append(time.perf_counter() - t0)
    print(f"  whole process (python -c: import, build, integrate): median "
          f"{statistics.median(whole):.3f} s against the goal of 1 s")
    print(f"  integrator steps {s['integrator_steps']}, rhs evaluations {s['rhs_evaluations']}")
    print(f"  final max |e| {s['final_max_abs_distance_error_m']:.3e} m, heading settled at "
          f"{s['heading_settle_time_s']} s")


if __name__ == "__main__":
    main()
