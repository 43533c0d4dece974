"""Random feasible scenarios (``swarm montecarlo``) and a campaign's report (``swarm batch``,
``swarm.campaign``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from swarm import check
from swarm.config import parse_scenario
from swarm.core import formation
from swarm.core.geometry import turn_around_travel
from swarm.errors import ConfigError
from swarm.scenario import build

CONTROL_RATES_HZ = (10, 20, 25, 50)
REPORT_LIST = 50  # scenarios listed by name per kind of failure in the report


def _fmt(x: Any) -> str:
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in x) + "]"
    if isinstance(x, str):
        return json.dumps(x)
    return repr(float(x)) if isinstance(x, float) else str(x)


def to_toml(doc: dict[str, Any]) -> str:
    """Minimal TOML writer for the scenario layout (tables, one level of nesting, agent array)."""
    lines = [f"name = {_fmt(doc['name'])}", ""]
    for sec in ("formation", "limits", "control", "target", "vehicle", "sim"):
        lines.append(f"[{sec}]")
        for k, v in doc[sec].items():
            if isinstance(v, dict):
                continue
            lines.append(f"{k} = {_fmt(v)}")
        for k, v in doc[sec].items():
            if isinstance(v, dict):
                inner = ", ".join(f"{a} = {_fmt(b)}" for a, b in v.items())
                if sec == "target":
                    lines.append(f"[{sec}.{k}]")
                    lines += [f"{a} = {_fmt(b)}" for a, b in v.items()]
                else:
                    lines.append(f"{k} = {{ {inner} }}")
        lines.append("")
    for a in doc["agents"]:
        lines += ["[[agents]]", f"position = {_fmt(a['position'])}",
                  f"heading_deg = {_fmt(a['heading_deg'])}", ""]
    return "\n".join(lines)


def draw_scenario(rng: np.random.Generator, name: str, duration: float = 60.0,
                  rate_hz: int | None = None) -> dict[str, Any]:
    """One random scenario document (not yet checked); its control rate drawn too unless
    given."""
    n = int(rng.integers(3, 11))
    while True:
        w = rng.uniform(0.4, 1.0, n)
        c = w / w.sum() * 360.0
        if np.all(c < 170.0) and np.all(c > 8.0):
            break
    c = np.round(c, 6)
    c[-1] = 360.0 - c[:-1].sum()
    r = float(rng.uniform(3.0, 10.0))
    d_star = formation.desired_lengths(r, np.radians(c))
    ring = d_star[: n - 1]
    vmax = float(rng.uniform(1.5, 5.0))
    wmax = float(rng.uniform(60.0, 180.0))
    rate = int(rng.choice(CONTROL_RATES_HZ)) if rate_hz is None else int(rate_hz)
    nmin = ring * rng.uniform(0.15, 0.45, n - 1)
    nmax = ring * rng.uniform(1.7, 2.6, n - 1)
    tmin = r * float(rng.uniform(0.1, 0.4))
    tmax = r * float(rng.uniform(1.8, 2.6))
    # target: |v0| <= ~0.5 vmax so that the vehicles have margin to correct
    speed = float(rng.uniform(0.0, 0.45)) * vmax
    ang = float(rng.uniform(0, 2 * math.pi))
    amp = float(rng.uniform(0.0, 0.15)) * vmax
    offset = [speed * math.cos(ang), speed * math.sin(ang)]
    omega = [0.0, float(rng.uniform(0.0, 0.2))]
    p0 = rng.uniform(-5, 5, 2)
    # initial positions: the desired fan, rotated, scaled and jittered, arbitrary headings
    p_star = formation.desired_framework(r, np.radians(c))[:n]
    rot = float(rng.uniform(0, 2 * math.pi))
    R = np.array([[math.cos(rot), -math.sin(rot)], [math.sin(rot), math.cos(rot)]])
    scale = float(rng.uniform(0.7, 1.4))
    jitter = rng.normal(0.0, 0.12 * r, (n, 2))
    p = p0 + (p_star @ R.T) * scale + jitter
    heading = rng.uniform(0.0, 360.0, n)
    return {
        "name": name,
        "formation": {"radius": r, "separation_deg": c.tolist()},
        "limits": {"neighbor_max_range": nmax.tolist(), "neighbor_min_distance": nmin.tolist(),
                   "target_max_range": tmax, "target_min_distance": tmin},
        "control": {"edge_gain": float(rng.uniform(0.1, 0.5)),
                    "heading_gains": [float(rng.uniform(0.3, 1.0)),
                                      float(rng.uniform(0.3, 1.0))],
                    "heading_error_bound_deg": float(rng.uniform(40.0, 70.0)),
                    "mu": float(rng.uniform(1.0, 3.0)),
                    "performance": {"initial": 1.0, "final": float(rng.uniform(0.05, 0.3)),
                                    "rate": float(rng.uniform(0.05, 0.3))}},
        "target": {"position": p0.tolist(),
                   "velocity": {"offset": offset, "amplitude": [0.0, amp], "omega": omega,
                                "phase": [0.0, float(rng.uniform(0, 2 * math.pi))]}},
        "agents": [{"position": p[i].tolist(), "heading_deg": float(heading[i])}
                   for i in range(n)],
        "vehicle": {"max_speed": vmax, "max_turn_rate_deg": wmax, "control_rate_hz": rate},
        "sim": {"duration": duration, "log_rate_hz": 20.0},
    }


def is_deployable(doc: dict[str, Any]) -> bool:
    """Passes ``swarm check`` in deployed mode (heading errors beyond e_bar are recovered), and
    every agent starts at least the target's turn-around travel away from the target limits."""
    try:
        model = build(parse_scenario(doc))
    except (ConfigError, ValueError):
        return False
    if not check.run_checks(model, mode="deployed").go:
        return False
    veh = model.scenario.vehicle
    turn_room = turn_around_travel(model.target.max_speed(), veh.max_turn_rate_rad_s)
    tgt = model.edges[:, 1] == model.n
    margin0 = np.minimum(model.d_init - model.d_min, model.d_max - model.d_init)
    return bool(np.all(margin0[tgt] > turn_room))


MAX_DRAWS = 1000  # draws per scenario before it is given up (none deployable)


def scenario_name(seed: int, k: int) -> str:
    """The name of scenario k of the campaign ``seed`` (its file: name + .toml)."""
    return f"mc-{seed}-{k:07d}"


def rate_of(k: int) -> int:
    """Scenario k's control rate, Hz: the rates in turn (stratified), so that a campaign can be
    cut into batches of one rate without drawing a scenario."""
    return CONTROL_RATES_HZ[k % len(CONTROL_RATES_HZ)]


def draw_indexed(seed: int, k: int, duration: float = 60.0) -> dict[str, Any]:
    """Scenario k of the campaign ``seed``: drawn from its own stream (seed, k) until one is
    deployable, so that any scenario can be drawn alone, on any machine, in any order (a lazy
    campaign), and is the same scenario that ``generate`` writes."""
    if seed < 0 or k < 0:
        raise ValueError(f"seed and index must be >= 0, got {seed} and {k}")
    rng = np.random.default_rng([seed, k])
    for _ in range(MAX_DRAWS):
        doc = draw_scenario(rng, scenario_name(seed, k), duration, rate_of(k))
        if is_deployable(doc):
            return doc
    raise ValueError(f"{scenario_name(seed, k)}: no deployable scenario in {MAX_DRAWS} draws")


def generate(count: int, seed: int, out: Path, duration: float = 60.0) -> list[Path]:
    """Write scenarios 0 .. count-1 of the campaign ``seed`` as TOML into out; their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for k in range(count):
        doc = draw_indexed(seed, k, duration)
        p = out / f"{doc['name']}.toml"
        p.write_text(f"# swarm montecarlo --seed {seed}, scenario {k}\n" + to_toml(doc),
                     encoding="utf-8")
        paths.append(p)
    return paths


def _num(x: Any) -> float:
    """A results.jsonl number (null where it was not finite) as a float."""
    return float(x) if isinstance(x, (int, float)) else math.nan


def report_text(rows: list[dict[str, Any]]) -> str:
    """The campaign's report: counts, percentiles, and every scenario that broke a hard limit,
    collided or failed to run, by name (the safety evidence is in those lines)."""
    n = len(rows)
    ran = [r for r in rows if "error" not in r]

    def count(pred, among=rows) -> int:
        return sum(1 for r in among if pred(r))

    def pct(key: str) -> str:
        vals = np.array([r[key] for r in rows if isinstance(r.get(key), (int, float))])
        if vals.size == 0:
            return "n/a"
        q = np.percentile(vals, [0, 50, 95, 99, 100])
        return "  ".join(f"{x:.4g}" for x in q)

    broke = [r for r in ran if not r.get("hard_constraints_ok")]
    collided = [r for r in ran if r.get("collision_free") is False]
    errors = [r for r in rows if "error" in r]
    vehicles = sorted({str(r["vehicle"]) for r in ran if "vehicle" in r})
    lines = [f"scenarios                      {n}"
             + (f" (vehicles: {', '.join(vehicles)})" if vehicles else ""),
             f"hard-limit violations          {len(broke)}",
             f"collisions                     {len(collided)}",
             f"runs with NaN                  {count(lambda r: r.get('nan_count', 0) > 0, ran)}",
             f"errors                         {len(errors)}",
             f"converged                      {count(lambda r: r.get('converged'))} "
             f"({100.0 * count(lambda r: r.get('converged')) / max(n, 1):.1f} %)",
             f"runs with a fallback           {count(lambda r: r.get('fallback_count', 0) > 0)}",
             "",
             f"{'percentiles (min p50 p95 p99 max)':34s}",
             f"  final max |e| (m)              {pct('final_max_abs_distance_error_m')}",
             f"  final max |e_theta| (deg)      {pct('final_max_abs_heading_error_deg')}",
             f"  min hard margin (m)            {pct('min_hard_margin_m')}",
             f"  funnel relaxed (s)             {pct('funnel_relaxed_s')}",
             f"  saturated fraction             {pct('saturated_fraction')}",
             f"  wall time per run (s)          {pct('wall_s')}"]
    listed = [("hard limit broken", broke, lambda r: r.get("first_violation")
               or r.get("message") or ""),
              ("collision", collided, lambda r: f"vehicles {r.get('closest_vehicles')} at "
               f"{_num(r.get('min_vehicle_distance_m')):.3f} m, t = "
               f"{_num(r.get('closest_at_s')):.2f} s"),
              ("error", errors, lambda r: r["error"])]
    for what, these, why in listed:
        if these:
            lines += ["", f"{what} ({len(these)}):"]
            lines += [f"  {r['file']}: {why(r)}" for r in these[:REPORT_LIST]]
            if len(these) > REPORT_LIST:
                lines.append(f"  ... and {len(these) - REPORT_LIST} more in results.jsonl")
    failed = [r["file"] for r in rows if not r.get("converged")][:20]
    if failed:
        lines += ["", "not converged: " + ", ".join(failed)]
    return "\n".join(lines)
