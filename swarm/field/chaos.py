"""``swarm chaos CONFIG --plan PLAN.toml --out DIR``: one software-in-the-loop run with a schedule
of faults (``swarm.field.faults``), and invariants checked on ground truth and on what the
agents published.

Every run: no hard-limit violation (the summary's rule: edges released as the agents release
them, a target edge nobody's once its vehicle left the swarm's hands), no collision, every
vehicle in a safe state at the end (disarmed, or at rest in a hold, failsafe or pilot mode), no
process left. Every fault: seen where it should be, within its bound (``SEEN``). The report
(``chaos.json``, and one line per invariant on the terminal) says which held.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm.config import Table
from swarm.errors import ConfigError
from swarm.field import faults
from swarm.field.faults import Fault
from swarm.field.truth import Track, read_track

AT_REST_M_S = 0.1
# how soon each fault must show, s after it started (after it ended for restart), and where
SEEN: dict[str, tuple[float, str]] = {
    "kill": (2.0, "another agent's telemetry says it left"),
    "restart": (15.0, "its liveliness token is back on the mesh after the restart"),
    "freeze": (3.5, "another agent's telemetry says it left (lease)"),
    "stall": (1.5, "its vehicle at rest (the watchdog's zero setpoints)"),
    # the budget is counted over 2 s of periods, telemetry comes every 0.5 s
    "overload": (3.0, "its telemetry says overloaded"),
    "one_way": (4.0, "its vehicle's setpoint-loss failsafe (PX4 HOLD, ArduPilot at rest)"),
    # the pilot's mode at once (PX4's CURRENT_MODE; a PX4 without it: its next 1 Hz
    # heartbeat), then a period and a telemetry
    "takeover": (2.0, "its telemetry says the autopilot took over"),
    "gnss_glitch": (1.0, "its telemetry's own-fix gate rejects the jump"),
    "low_battery": (math.inf, "the autopilot's battery warning in its telemetry"),
    "target_loss": (3.0, "the agents' telemetry says the target is stale or left"),
    # the flooder is a process of its own: about 1.5 s to start, then a second at the cap
    "flood": (5.0, "an agent's telemetry names a flooded source or counts its garbage"),
    "partition": (2.5, "an agent sees the other side's tracks age"),
    "mesh_burst": (3.0, "an agent's tracks age by the added delay, or it counts losses"),
    "clock_jump": (10.0, "another agent's clock offset to it moves by the jump"),
    "start": (8.0, "it runs again (its published phase)"),
}


@dataclass(frozen=True)
class Plan:
    duration_s: float
    autopilot: str
    faults: list[Fault]


def load_plan(path: str | Path, n_agents: int) -> Plan:
    """A chaos plan file; ConfigError naming what is wrong."""
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(str(path), f"cannot read the plan: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), f"not valid TOML: {exc}") from None
    top = Table(raw, "")
    duration = top.number("duration_s", 60.0, positive=True)
    autopilot = top.string("autopilot", "px4")
    tables = top.raw("fault", [])
    top.done()
    if not isinstance(tables, list) or not tables:
        raise ConfigError(str(path), "no [[fault]] in the plan")
    fl = [faults.check(faults.from_table(t, f"fault[{i}]"), n_agents, duration)
          for i, t in enumerate(tables)]
    return Plan(duration, autopilot, fl)


# ---------------------------------------------------------------- what the run left


@dataclass
class Run:
    """A finished run's files, read once: telemetry and liveliness from the recording, each
    vehicle's ground truth; times are Unix seconds."""

    out: Path
    summary: dict[str, Any]

    def __post_init__(self) -> None:
        self.epoch = float(self.summary["start_epoch_s"])
        self.telemetry: list[tuple[float, dict]] = []
        self.alive: list[tuple[float, str, bool]] = []
        self.phases: list[tuple[float, int, str]] = []  # (rx, agent, published phase)
        with open(self.out / "recording.jsonl", encoding="utf-8") as fh:
            for line in fh:
                r = json.loads(line)
                if "alive" in r:
                    self.alive.append((r["rx"], r["key"], r["alive"]))
                elif r.get("msg", {}).get("type") == "Telemetry":
                    self.telemetry.append((r["rx"], r["msg"]))
                elif r.get("msg", {}).get("type") == "AgentState":
                    self.phases.append((r["rx"], r["msg"]["agent"], r["msg"]["mode"]))
        self.truth: dict[int, Track] = {
            int(p.name.split(".")[0].removeprefix("mock_")): read_track(p)
            for p in sorted((self.out / "logs").glob("mock_*.truth.csv"))
            if p.name.split(".")[0].removeprefix("mock_").isdigit()}

    def first_telemetry(self, t0: float, t1: float, pred: Callable[[dict], bool]) -> float | None:
        return next((t for t, m in self.telemetry if t0 <= t <= t1 and pred(m)), None)

    def first_truth(self, i: int, t0: float, t1: float,
                    pred: Callable[[Track], np.ndarray]) -> float | None:
        """The first ground-truth stamp of vehicle i in [t0, t1] where ``pred`` (on the
        columns) holds."""
        r = self.truth.get(i)
        if r is None:
            return None
        hit = np.flatnonzero((r.t >= t0) & (r.t <= t1) & pred(r))
        return float(r.t[hit[0]]) if hit.size else None


def _from(f: Fault, run: Run) -> float:
    """When (Unix s) a fault's bound starts: its start, or a restart's end."""
    return run.epoch + f.at_s + (f.for_s if f.kind == "restart" else 0.0)


def _seen(f: Fault, run: Run, plan: Plan) -> float | None:
    """When (Unix s) the fault showed where it should, within its bound; None if it did not."""
    bound, _ = SEEN[f.kind]
    t0 = _from(f, run)
    t1 = min(t0 + bound, run.epoch + plan.duration_s + 5.0)
    i = f.vehicle

    def tel(pred: Callable[[dict], bool]) -> float | None:
        return run.first_telemetry(t0, t1, pred)

    if f.kind in ("kill", "freeze"):
        return tel(lambda m: m["agent"] != i and f"neighbour {i} left" in m["reason"]
                   or m["agent"] != i and any(tr["source"] == str(i) and tr["age_s"] > 1.0
                                              for tr in m["tracks"]))
    if f.kind == "restart":
        return next((t for t, k, up in run.alive if t0 <= t <= t1 and up
                     and k.endswith(f"/alive/{i}")), None)
    if f.kind == "stall":
        return run.first_truth(i, t0, t1, lambda r: np.abs(r.v) < AT_REST_M_S)
    if f.kind == "overload":
        return tel(lambda m: m["agent"] == i and bool(m.get("overloaded")))
    if f.kind == "one_way":
        return run.first_truth(i, t0, t1, lambda r: (r.mode == "HOLD") | (
            (r.mode == "GUIDED") & (np.abs(r.v) < AT_REST_M_S)))
    if f.kind == "takeover":
        return tel(lambda m: m["agent"] == i and "autopilot took over" in m["reason"])
    if f.kind == "gnss_glitch":
        return tel(lambda m: m["agent"] == i and m.get("own_fix") in ("rejecting", "glitch"))
    if f.kind == "low_battery":
        return tel(lambda m: m["agent"] == i and any("battery" in s.lower()
                                                      for s in m.get("statustext", [])))
    if f.kind == "target_loss":
        return tel(lambda m: "target" in m["reason"] and ("stale" in m["reason"]
                                                          or "left" in m["reason"]))
    if f.kind == "flood":
        was = {m["agent"]: m.get("dropped_invalid", 0) for t, m in run.telemetry if t < t0}
        return tel(lambda m: bool(m.get("mesh_flooded")) or
                   m.get("dropped_invalid", 0) > was.get(m["agent"], 0) + 50)
    if f.kind == "partition":
        side = set(f.group)
        return tel(lambda m: any(tr["source"].isdigit() and
                                 (int(tr["source"]) in side) != (m["agent"] in side)
                                 and tr["age_s"] > 0.5 for tr in m["tracks"]))
    if f.kind == "mesh_burst":
        before = {m["agent"]: sum(m.get("lost", {}).values()) for t, m in run.telemetry
                  if t < t0}
        return tel(lambda m: any(tr["age_s"] >= 0.8e-3 * f.delay_ms > 0 for tr in m["tracks"])
                   or sum(m.get("lost", {}).values()) > before.get(m["agent"], 0) + 5)
    if f.kind == "clock_jump":
        base = {m["agent"]: m.get("clock_offsets_s", {}).get(str(i)) for t, m in run.telemetry
                if t < t0}
        tol = max(0.05, 0.2 * abs(f.offset_s))

        def moved(m: dict) -> bool:
            now, was = m.get("clock_offsets_s", {}).get(str(i)), base.get(m["agent"])
            return now is not None and was is not None and abs(now - was - f.offset_s) < tol

        return tel(moved)
    if f.kind == "start":
        return next((t for t, who, mode in run.phases if t0 <= t <= t1 and mode == "running"
                     and (i is None or who == i)), None)
    raise AssertionError(f.kind)


def _safe_at_end(run: Run) -> tuple[bool, str]:
    """Every vehicle disarmed, or at rest (hold, failsafe or pilot's mode), at the end."""
    bad = []
    for i, r in sorted(run.truth.items()):
        if not len(r):
            bad.append(f"{i}: no ground truth")
            continue
        if r.armed[-1] and abs(r.v[-1]) >= AT_REST_M_S:
            bad.append(f"{i}: armed and moving at {r.v[-1]:.2f} m/s in {r.mode[-1]}")
    return not bad, "; ".join(bad) or "every vehicle disarmed or at rest"


def invariants(run: Run, plan: Plan, leftovers: list[str]) -> list[dict[str, Any]]:
    """Every invariant with its verdict and what was measured."""
    s = run.summary
    safe, safe_detail = _safe_at_end(run)
    rows: list[dict[str, Any]] = [
        {"invariant": "no hard-limit violation", "ok": bool(s["hard_constraints_ok"]),
         "detail": s.get("first_violation") or f"smallest margin {s['min_hard_margin_m']:.3f} m"},
        {"invariant": "no collision", "ok": bool(s["collision_free"]),
         "detail": f"closest {s['closest_vehicles']} at {s['min_vehicle_distance_m']:.2f} m"},
        {"invariant": "every vehicle ends in a safe state", "ok": safe, "detail": safe_detail},
        {"invariant": "no process left", "ok": not leftovers,
         "detail": "; ".join(leftovers) or "none"},
    ]
    for f in plan.faults:
        t = _seen(f, run, plan)
        start = _from(f, run)
        bound, where = SEEN[f.kind]
        rows.append({"fault": f.name, "invariant": f"seen: {where}", "ok": t is not None,
                     "detail": (f"after {t - start:.2f} s" if t is not None else
                                f"not within {bound:g} s"), "bound_s": bound})
    return rows


def _ancestors() -> set[int]:
    """This process and its parents (their command lines may name the out dir too)."""
    out, pid = set(), os.getpid()
    while pid > 1 and pid not in out:
        out.add(pid)
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            break
        pid = int(stat.rsplit(")", 1)[1].split()[1])
    return out


def leftover_processes(marker: str) -> list[str]:
    """Command lines of live processes that mention ``marker`` (the run's out dir), other
    than this one and its parents."""
    found = []
    mine = _ancestors()
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) in mine:
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if marker in cmd:
            found.append(cmd.strip())
    return found


def run(config: str | Path, plan_path: str | Path, out: Path,
        progress: Callable[[str], None] | None = None, netns: bool = False) -> dict[str, Any]:
    """The run and its report (also written to ``out/chaos.json``)."""
    from swarm.config import load_scenario
    from swarm.field import sitl

    sc = load_scenario(config)
    plan = load_plan(plan_path, len(sc.agents))
    opt = sitl.SitlOptions(str(config), plan.duration_s, out, autopilot=plan.autopilot,
                           faults=plan.faults, progress=progress, netns=netns)
    summary = sitl.run(opt)
    if summary.get("start_epoch_s") is None:  # interrupted before it came up
        report = {"ok": False, "interrupted": True, "invariants": []}
    else:
        rows = invariants(Run(out, summary), plan, leftover_processes(str(out)))
        report = {"ok": all(r["ok"] for r in rows), "interrupted": summary["interrupted"],
                  "config": str(config), "plan": str(plan_path), "netns": netns,
                  "invariants": rows,
                  "faults": summary.get("faults", [])}
    with open(out / "chaos.json", "w", encoding="utf-8") as fh:
        json.dump(report, fh, indent=2)
        fh.write("\n")
    return report
