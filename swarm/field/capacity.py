"""How many vehicles this machine runs in real time under ``swarm sitl`` (issue 14).

Each simulated vehicle is two processes: its agent (the control loop, the mesh, the MAVLink
link, telemetry) and its mock autopilot. Their cost was measured with
``benchmarks/bench_sitl.py`` on the project's 2-core CI machine (30 s runs, circle scenarios at
20 Hz, 2026-12-25, with the compiled kernels): an agent 0.075-0.084 of a core at N = 5,
0.113-0.115 at N = 8 and 10 (the machine shared), a mock 0.031-0.032 (2026-12-24: MOCK_CORES).
At N = 5 every period held but the start's; at N = 8 0.17 % were missed, at N = 10 0.3-0.7 %.
Another machine, or a heavier scenario, is measured against that by timing this scenario's own
control step (``calibrate``) and scaling. (Until 2026-12-25 the figures were those of the
numpy path, 0.16 of a core against a 0.96 ms step: the compiled kernels made the timed step
3x faster and the agent 1.3x, so this check took the machine for twice as big as it is.)
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from swarm.core import controller as ctl
from swarm.core import kernels
from swarm.scenario import ScenarioModel

AGENT_CORES = 0.12  # of a core per agent at REF_RATE_HZ on the reference machine (shared)
# the same on the numpy path (no numba: a field install; 2026-12-18, 40 s runs: 0.13-0.18)
AGENT_CORES_NUMPY = 0.16
# per mock vehicle (its cost does not follow the control step): benchmarks/bench_mock.py
# 2026-12-24, PX4 rovers at their 100 Hz loop, 0.031-0.032 each with 20 running (0.06
# when the mock ran every kind at 200 Hz); copters, at 200 Hz, cost more
MOCK_CORES = 0.04
REF_RATE_HZ = 20.0
# the calibration step (``calibrate``) of benchmarks/bench_sitl.py's 5-vehicle circle on the
# reference machine, the same day (s; 0.28-0.30 ms quiet, 0.48-0.62 ms in minutes the VM was
# slower: 18 runs in three processes)
REF_STEP_S = 0.0003
REF_STEP_S_NUMPY = 0.00096  # on the numpy path (2026-12-18: 0.90-0.96 ms in 5 runs)
USABLE = 0.75  # of the cores: the supervisor, the recorder, the target and the kernel need the rest
# refused beyond this many times the cores: the estimate moves by up to 2x with a shared
# machine's momentary speed (a CI run timed the step at 2.0 ms, twice its usual), and a
# swarm that only may run late is warned about, not refused
OVER = 1.5
CALIBRATION_STEPS = 20
CALIBRATION_BATCHES = 5
# the share of this machine's CPU time the hypervisor gave to others during a run (steal)
# above which the machine did not hold real time, whatever our processes did: measured
# 2026-12-20 on the 2-core CI VM, about 1 % idle and 5-9 % under two busy loops, and 35-40 %
# over SITL runs in a contended hour, when a 5-vehicle run missed 12 % of its periods and lost
# 20 % of its messages with this tree and the previous one alike
STEAL_LIMIT = 0.15


def cpu_times() -> list[int]:
    """/proc/stat's machine-wide user .. steal ticks ([] where there is none)."""
    try:
        with open("/proc/stat") as fh:
            return [int(x) for x in fh.readline().split()[1:9]]
    except (OSError, ValueError):
        return []


def steal_share(before: list[int], after: list[int]) -> float:
    """The share of the machine's CPU time between two ``cpu_times`` that the hypervisor gave to
    others (steal: a VM's vCPU runnable but not running); NaN where unknown."""
    d = [b - a for a, b in zip(before, after)]
    return d[7] / sum(d) if len(d) == 8 and sum(d) > 0 else math.nan


def _cgroup_cpu_stat() -> str | None:
    """The cpu.stat of this process's cgroup (v2, or v1's cpu controller); None if none."""
    try:
        with open("/proc/self/cgroup") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return None
    paths = []
    for ln in lines:
        parts = ln.split(":", 2)
        if len(parts) != 3:
            continue
        _, ctrl, path = parts
        if ctrl == "":
            paths.append(f"/sys/fs/cgroup{path}")
        elif "cpu" in ctrl.split(","):
            paths += [f"/sys/fs/cgroup/{ctrl}{path}", f"/sys/fs/cgroup/cpu{path}"]
    for p in paths:
        f = os.path.join(p.rstrip("/"), "cpu.stat")
        if os.path.exists(f):
            return f
    return None


def throttled_s(stat_path: str | None = None) -> float:
    """Seconds this process's cgroup (or the cpu.stat at ``stat_path``) has been held back by a
    CPU quota so far (throttled_usec, v2, or throttled_time, v1, ns); NaN where there is no
    quota accounting. Like steal, time the machine's owner did not give us, whatever our
    processes did."""
    f = _cgroup_cpu_stat() if stat_path is None else stat_path
    try:
        with open(f) as fh:  # type: ignore[arg-type]
            stat = dict(ln.split() for ln in fh if len(ln.split()) == 2)
        if "throttled_usec" in stat:
            return int(stat["throttled_usec"]) / 1e6
        if "throttled_time" in stat:
            return int(stat["throttled_time"]) / 1e9
    except (OSError, TypeError, ValueError):
        pass
    return math.nan


def throttled_share(since_s: float, seconds: float) -> float:
    """The share of the last ``seconds`` that a CPU quota held us back, from the
    ``throttled_s`` reading ``since_s`` taken at their start; NaN where unknown."""
    return (throttled_s() - since_s) / seconds if seconds > 0.0 else math.nan


def calibrate(model: ScenarioModel) -> float:
    """CPU time (s) of one control step of agent 1, alone, from the initial poses: the least
    of CALIBRATION_BATCHES batches' medians, in this thread's CPU time (other processes' time
    slices are not this machine's speed)."""
    view = model.local_view(0)
    sc = model.scenario
    lim = ctl.Limits(sc.vehicle.max_speed_m_s, sc.vehicle.max_turn_rate_rad_s,
                     1.0 / sc.vehicle.control_rate_hz, sc.vehicle.max_accel_m_s2,
                     sc.vehicle.max_turn_accel_rad_s2)
    c = ctl.Controller(view, model.d_min, model.d_max, sc.control.mu_m, lim)
    p = model.p_init
    nb = p[list(view.neighbours)]
    p0, v0 = model.target.position(0.0), model.target.velocity(0.0)
    times = np.empty((CALIBRATION_BATCHES, CALIBRATION_STEPS))
    for k in range(times.size):
        t0 = time.thread_time()
        c.step(p[0], float(model.theta_init[0]), nb, np.zeros_like(nb), p0, v0)
        times.flat[k] = time.thread_time() - t0
    return float(np.median(times, axis=1).min())


def reference() -> tuple[float, float]:
    """(an agent's cores, the calibration step s) on the reference machine, for the path this
    process's controller runs: the compiled kernels make the timed step 3x faster and an agent
    only 1.3x cheaper, so each path is scaled against its own."""
    if kernels.get() is not None:
        return AGENT_CORES, REF_STEP_S
    return AGENT_CORES_NUMPY, REF_STEP_S_NUMPY


def cores_per_vehicle(model: ScenarioModel, step_s: float | None = None) -> float:
    """Estimated cores one vehicle (agent and mock) of this scenario takes on this machine."""
    step_s = calibrate(model) if step_s is None else step_s
    rate = model.scenario.vehicle.control_rate_hz / REF_RATE_HZ
    agent, ref = reference()
    return agent * rate * step_s / ref + MOCK_CORES


def check(model: ScenarioModel, n: int, cores: int | None = None,
          step_s: float | None = None) -> tuple[str, str]:
    """(verdict, why) for ``n`` vehicles on this machine: "ok"; "tight" (beyond USABLE of the
    cores: it will likely run late); "over" (beyond OVER times them: it will)."""
    cores = cores or os.cpu_count() or 1
    per = cores_per_vehicle(model, step_s)
    held = max(0, math.floor(USABLE * cores / per))
    need = n * per
    if n <= held:
        return "ok", ""
    why = (f"{n} vehicles need about {need:.1f} cores of this machine ({per:.2f} each, agent "
           f"and mock, measured at start); it has {cores} and holds about {held} in real time")
    if need <= OVER * cores:
        return "tight", why + ": periods will likely run late (missed periods, then stutter)"
    return "over", (why + f". Beyond that periods run late (the safety filter proves each "
                    f"setpoint for {ctl.HOLD_PERIODS} periods only). Run fewer vehicles, or "
                    f"on more machines (docs/field-guide.md), or pass --allow-late")
