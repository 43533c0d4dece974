"""Random feasible scenarios (``swarm montecarlo``) and batch runs (``swarm batch``)."""

from __future__ import annotations

import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from swarm import check
from swarm.config import load_scenario, parse_scenario
from swarm.core import formation
from swarm.core.geometry import turn_around_travel
from swarm.errors import ConfigError
from swarm.scenario import build

CONTROL_RATES_HZ = (10, 20, 25, 50)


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


def draw_scenario(rng: np.random.Generator, name: str, duration: float = 60.0) -> dict[str, Any]:
    """One random scenario document (not yet checked)."""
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
    rate = int(rng.choice(CONTROL_RATES_HZ))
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


def generate(count: int, seed: int, out: Path, duration: float = 60.0) -> list[Path]:
    """Write ``count`` deployable random scenarios as TOML into out; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    paths: list[Path] = []
    tries = 0
    while len(paths) < count:
        tries += 1
        doc = draw_scenario(rng, f"mc-{seed}-{len(paths):05d}", duration)
        if not is_deployable(doc):
            continue
        p = out / f"{doc['name']}.toml"
        p.write_text(f"# swarm montecarlo --seed {seed}, scenario {len(paths)}, draw {tries}\n"
                     + to_toml(doc), encoding="utf-8")
        paths.append(p)
    return paths


def _summary_row(s: dict[str, Any], path: str, wall: float) -> dict[str, Any]:
    s.pop("final_abs_distance_error_m", None)
    s["file"] = Path(path).name
    s["wall_s"] = wall
    return s


def _run_exact(path: str) -> list[dict[str, Any]]:
    from swarm.sim import exact as sim
    from swarm.sim import summary as results

    t0 = time.perf_counter()
    try:
        s = results.summarize(sim.simulate_exact(build(load_scenario(path))))
    except Exception as exc:  # one bad scenario must not stop the batch; it is reported
        s = {"error": f"{type(exc).__name__}: {exc}", "completed": False, "converged": False,
             "hard_constraints_ok": False}
    return [_summary_row(s, path, time.perf_counter() - t0)]


def _run_deployed_chunk(paths: list[str]) -> list[dict[str, Any]]:
    """Scenarios of one control rate as one vectorised batch (swarm.deployed_sim)."""
    from swarm.sim import deployed as deployed_sim
    from swarm.sim import summary as results

    t0 = time.perf_counter()
    try:
        models = [build(load_scenario(p)) for p in paths]
        res = deployed_sim.simulate_deployed_many(models)
    except Exception as exc:  # reported per file, the batch goes on
        err = {"error": f"{type(exc).__name__}: {exc}", "completed": False,
               "converged": False, "hard_constraints_ok": False}
        return [_summary_row(dict(err), p, 0.0) for p in paths]
    wall = (time.perf_counter() - t0) / len(paths)
    return [_summary_row(results.summarize(r), p, wall) for r, p in zip(res, paths)]


def _chunks(files: list[str], size: int) -> list[list[str]]:
    by_rate: dict[float, list[str]] = {}
    for f in files:
        by_rate.setdefault(load_scenario(f).vehicle.control_rate_hz, []).append(f)
    out = []
    for group in by_rate.values():
        out += [group[i:i + size] for i in range(0, len(group), size)]
    return out


def run_batch(folder: Path, mode: str, out: Path, jobs: int = 2,
              chunk: int = 100) -> list[dict[str, Any]]:
    """Run every *.toml in folder; writes OUT/results.jsonl, report.txt and report.png.

    Deployed mode runs scenarios of the same control rate in vectorised chunks of ``chunk``;
    ``wall_s`` of a row is then its share of its chunk's wall time.
    """
    files = sorted(str(p) for p in folder.glob("*.toml"))
    if not files:
        raise ConfigError(str(folder), "no *.toml scenario files in this folder")
    out.mkdir(parents=True, exist_ok=True)
    tasks = [[f] for f in files] if mode == "exact" else _chunks(files, chunk)
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    with open(out / "results.jsonl", "w", encoding="utf-8") as fh, \
            ProcessPoolExecutor(max_workers=jobs) as pool:
        work = _run_exact_task if mode == "exact" else _run_deployed_chunk
        for part in pool.map(work, tasks):
            for s in part:
                rows.append(s)
                fh.write(json.dumps(s) + "\n")
            fh.flush()
            _progress(len(rows), len(files), time.perf_counter() - t0)
    sys.stderr.write("\n")
    rows.sort(key=lambda r: r["file"])
    text = report_text(rows) + f"\n\nbatch wall time {time.perf_counter() - t0:.1f} s"
    (out / "report.txt").write_text(text + "\n", encoding="utf-8")
    from swarm.sim import plot

    plot.campaign(rows, out / "report.png")
    print(text)
    return rows


def _run_exact_task(task: list[str]) -> list[dict[str, Any]]:
    return _run_exact(task[0])


def _progress(done: int, total: int, elapsed: float) -> None:
    width = 30
    filled = int(width * done / total)
    eta = elapsed / done * (total - done)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} "
                     f"{elapsed:6.1f}s elapsed, ~{eta:5.0f}s left")
    sys.stderr.flush()


def report_text(rows: list[dict[str, Any]]) -> str:
    n = len(rows)

    def count(pred) -> int:
        return sum(1 for r in rows if pred(r))

    def pct(key: str) -> str:
        vals = np.array([r[key] for r in rows if isinstance(r.get(key), (int, float))])
        if vals.size == 0:
            return "n/a"
        q = np.percentile(vals, [0, 50, 95, 99, 100])
        return "  ".join(f"{x:.4g}" for x in q)

    lines = [f"scenarios                      {n}",
             f"hard-limit violations          {count(lambda r: not r.get('hard_constraints_ok'))}",
             f"runs with NaN                  {count(lambda r: r.get('nan_count', 0) > 0)}",
             f"errors                         {count(lambda r: 'error' in r)}",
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
    failed = [r["file"] for r in rows if not r.get("converged")][:20]
    if failed:
        lines += ["", "not converged: " + ", ".join(failed)]
    return "\n".join(lines)
