"""One agent's control step (``OnboardCore.step``) on recorded inputs. Prints its figures.

The inputs are a `swarm sitl` run's recordings (``--run DIR``; without it a 5-vehicle circle
runs for 30 s first, Zenoh and MAVLink on 127.0.0.1), decoded as the agent decoded them and fed
to a fresh core (``swarm.field.replay``): every setpoint must come out bit for bit as recorded.
Per step: thread CPU time, so a preempted step does not count its wait. Against issue 14's goal
(step p99 under 0.3 ms). ``--against DIR`` times another checkout on the same recordings in
interleaved rounds (this VM's speed drifts by tens of percent over minutes: only same-sitting
ratios mean anything) and prints the ratio.

Back to back, a step runs with warm caches; a running agent steps once a period and sleeps in
between, and each step then costs about twice as much (measured: 2.9 ms paced at 50 ms against
1.25 ms back to back, the same recording, an otherwise quiet machine; as in live agents). So one
agent is replayed once more on its recorded schedule, and that figure is the one to hold
against the goal.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_P99_MS = 0.3


def measure(run: Path, agents: list[int], reps: int, paced: bool = False) -> dict:
    """Per agent: least mean and p99 over ``reps`` replays (ms), and the mismatched steps.
    ``paced``: each step at its recorded time after the first (the loop sleeping between
    steps as a running agent does), not back to back."""
    import numpy as np

    replay = _replay()
    out = {}
    for agent in agents:
        means, p99s, p50s, bad = [], [], [], 0
        for _ in range(reps):
            core, steps = replay.core_inputs(run, agent)
            ts = np.empty(len(steps))
            start = time.monotonic() - (steps[0][0].now if steps else 0.0)
            for j, (inp, rec) in enumerate(steps):
                if paced:  # benchmark pacing: the recorded schedule, not synchronisation
                    time.sleep(max(0.0, start + inp.now - time.monotonic()))
                t0 = time.thread_time_ns()
                sp = core.step(inp).setpoint
                ts[j] = (time.thread_time_ns() - t0) / 1e6
                bad += not replay.same_setpoint(sp, rec)
            means.append(ts.mean())
            p50s.append(float(np.median(ts)))
            p99s.append(float(np.percentile(ts, 99)))
        out[agent] = {"steps": len(steps), "mean": min(means), "p50": min(p50s),
                      "p99": min(p99s), "mismatches": bad}
    return out


def _figures(m: dict) -> str:
    """One measurement's figures against the goal."""
    return (f"step mean {m['mean']:.3f} ms, p50 {m['p50']:.3f}, p99 {m['p99']:.3f} ms (goal p99 "
            f"< {GOAL_P99_MS} ms: {m['p99'] / GOAL_P99_MS:.1f}x over); setpoints not as "
            f"recorded: {m['mismatches']}")


def _replay():
    """swarm.field.replay; for an older checkout without ``core_inputs``, this tree's replay
    module run on that checkout's core (the same decoding, the other core timed)."""
    import importlib.util

    from swarm.field import replay

    if hasattr(replay, "core_inputs"):
        return replay
    here = Path(__file__).resolve().parents[1] / "swarm" / "field" / "replay.py"
    spec = importlib.util.spec_from_file_location("bench_step_replay", here)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def _sitl(tmp: Path) -> Path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_sitl

    cfg = tmp / "bench-5.toml"
    cfg.write_text(bench_sitl.circle_config(5))
    subprocess.run([sys.executable, "-m", "swarm", "sitl", str(cfg), "--duration", "30",
                    "--out", str(tmp / "run")], check=True, stdout=subprocess.DEVNULL)
    return tmp / "run"


def _other(checkout: str, run: Path, agents: list[int], reps: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(Path(checkout).resolve())}
    r = subprocess.run([sys.executable, __file__, "--raw", "--run", str(run), "--agents",
                        ",".join(map(str, agents)), "--reps", str(reps)], env=env,
                       capture_output=True, text=True, check=True)
    return {int(k): v for k, v in json.loads(r.stdout).items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run", help="a swarm sitl output folder (default: run one, 30 s)")
    ap.add_argument("--agents", default="1,3")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds with --against")
    ap.add_argument("--against", help="another checkout to time in the same sitting")
    ap.add_argument("--paced-agent", type=int, default=1,
                    help="the agent replayed once more on its recorded schedule (0: none)")
    ap.add_argument("--raw", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    agents = [int(x) for x in a.agents.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(a.run) if a.run else _sitl(Path(tmp))
        if a.raw:
            print(json.dumps(measure(run, agents, a.reps)))
            return
        ratios = []
        for r in range(a.rounds if a.against else 1):
            ref = _other(a.against, run, agents, a.reps) if a.against else None
            new = measure(run, agents, a.reps)
            for k, m in new.items():
                print(f"agent {k}: {m['steps']} steps; {_figures(m)}")
                if ref is not None:
                    ratios.append(ref[k]["mean"] / m["mean"])
                    print(f"         reference {a.against}: mean {ref[k]['mean']:.3f} ms, p99 "
                          f"{ref[k]['p99']:.3f} ms; {ratios[-1]:.2f}x faster (round {r + 1}); "
                          f"its setpoints not as recorded: {ref[k]['mismatches']}")
        if ratios:
            ratios.sort()
            print(f"  median of {len(ratios)} same-sitting ratios: {ratios[len(ratios) // 2]:.2f}x"
                  f" (range {ratios[0]:.2f}-{ratios[-1]:.2f})")
        if a.paced_agent and not a.against:
            k = a.paced_agent
            m = measure(run, [k], 1, paced=True)[k]
            print(f"agent {k} paced (each step at its recorded time, the loop asleep between, "
                  f"as in a running agent): {_figures(m)}")


if __name__ == "__main__":
    main()
