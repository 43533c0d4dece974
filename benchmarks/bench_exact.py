"""Wall time and accuracy of the exact Section VI run (50 s simulated). Prints its figures.

Both integrators at the default tolerances (rtol 1e-9, atol 1e-11 m), and LSODA at the old
default (rtol 1e-7, atol 1e-9 m, session 1-16's figure) as the before. Accuracy: the largest
distance of the final positions from a much tighter compiled run (rtol 1e-12).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from swarm.config import load_scenario
from swarm.scenario import build
from swarm.sim import exact_kernel
from swarm.sim.exact import simulate_exact
from swarm.sim.summary import summarize

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.toml"
WHOLE = ("import sys, dataclasses; from swarm.config import load_scenario; "
         "from swarm.scenario import build; from swarm.sim.exact import simulate_exact; "
         "m = build(load_scenario(sys.argv[1])); sim = m.scenario.sim; "
         "tol = (dict(rtol=float(sys.argv[3]), atol=float(sys.argv[4])) "
         "       if len(sys.argv) > 3 else {}); "
         "sim = dataclasses.replace(sim, **tol); "
         "m = dataclasses.replace(m, scenario=dataclasses.replace(m.scenario, sim=sim)); "
         "simulate_exact(m, integrator=sys.argv[2])")


def _with_tolerances(model, rtol: float, atol: float):
    sim = dataclasses.replace(model.scenario.sim, rtol=rtol, atol=atol)
    return dataclasses.replace(model, scenario=dataclasses.replace(model.scenario, sim=sim))


def _in_process(model, integrator: str, repeats: int):
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = simulate_exact(model, integrator=integrator)
        walls.append(time.perf_counter() - t0)
    return res, statistics.median(walls)


def _whole(integrator: str, repeats: int, tol: tuple[str, str] | None = None) -> float:
    walls = []
    for _ in range(repeats):  # the whole process, imports counted (issue 14's figure)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", WHOLE, str(PAPER), integrator, *(tol or ())],
                       check=True)
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5, help="runs of the compiled path")
    args = ap.parse_args()
    model = build(load_scenario(PAPER))
    exact_kernel.build()
    simulate_exact(model, 1.0, integrator="dop853")  # warm-up (imports, loading)
    ref = simulate_exact(_with_tolerances(model, 1e-12, 1e-14), integrator="dop853")
    p_ref = ref.traj.p[-1]
    old = _with_tolerances(model, 1e-7, 1e-9)
    rows = [("dop853", model, args.repeats, None), ("lsoda", model, 1, None),
            ("lsoda", old, 1, ("1e-7", "1e-9"))]
    print(f"exact Section VI run, {model.scenario.sim.duration_s:.0f} s simulated "
          f"(whole process: python -c, imports, build, integrate; goal < 1 s)")
    whole = {}
    for name, m, repeats, tol in rows:
        res, wall = _in_process(m, name, repeats)
        w = _whole(name, 3 if repeats > 1 else 1, tol)
        whole[(name, tol)] = w
        s = summarize(res)
        err = float(np.abs(res.traj.p[-1] - p_ref).max())
        print(f"  {res.extras['integrator']:6s} rtol {m.scenario.sim.rtol:g}: in process "
              f"{wall:.3f} s, whole process {w:.3f} s; steps {s['integrator_steps']}, rhs "
              f"evaluations {s['rhs_evaluations']}; final positions {err:.1e} m from the "
              f"rtol 1e-12 run; final max |e| {s['final_max_abs_distance_error_m']:.2e} m, "
              f"heading settled at {s['heading_settle_time_s']} s")
    before = whole[("lsoda", ("1e-7", "1e-9"))]
    now = whole[("dop853", None)]
    print(f"  whole process: {now:.3f} s against the goal of 1 s; {before / now:.1f}x faster "
          f"than LSODA at the old default ({before:.3f} s)")


if __name__ == "__main__":
    main()
