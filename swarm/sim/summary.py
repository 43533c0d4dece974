"""Run summaries (``summary.json``) and time series (``timeseries.csv``) from a ``SimResult``."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from swarm.check import trail_lag
from swarm.core.controller import side
from swarm.core.geometry import closest_pairs
from swarm.sim.result import SimResult, Trajectory

if TYPE_CHECKING:
    from swarm.scenario import ScenarioModel

HEADING_SETTLE_RAD = math.radians(0.1)  # heading_settle_time_s threshold
# converged: over the run's last CONVERGED_WINDOW_S, every edge's RMS distance error is below
# CONVERGED_DISTANCE_M and every agent's RMS heading error below CONVERGED_HEADING_RAD. RMS over
# a window, not the last sample: in SITL the headings carry ~1-1.5 deg of noise (GNSS, timing)
# about a zero mean, so the largest of five at one instant crossed 2 deg in 4 of 6 `make run`s
# of a formation that has converged.
CONVERGED_WINDOW_S = 5.0
CONVERGED_DISTANCE_M = 0.1
CONVERGED_HEADING_RAD = math.radians(2.0)


def settle_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """First logged time after which every |err| (T, K) stays below threshold; None if never."""
    above = np.any(~(np.abs(err) < threshold), axis=1)
    if above[-1]:
        return None
    idx = np.flatnonzero(above)
    return float(t[0]) if idx.size == 0 else float(t[idx[-1] + 1])


def summarize(res: SimResult) -> dict[str, Any]:
    """The summary keys of a run (SI units; angles in degrees where the key says ``_deg``)."""
    tr: Trajectory = res.traj
    m = res.model
    e = tr.d - m.d_star[None, :]
    heading = np.stack([np.cos(tr.theta), np.sin(tr.theta)], axis=-1)
    vel = tr.v[..., None] * heading
    vel_err = np.linalg.norm(vel - tr.v0[:, None, :], axis=-1)
    final_dist = float(np.max(np.abs(e[-1])))
    final_head = float(np.max(np.abs(tr.e_theta[-1])))
    # heading against the target's velocity direction: what every heading tends to once the
    # formation translates with the target (paper claim iii); independent of the command's jitter
    v0_dir = np.arctan2(tr.v0[-1, 1], tr.v0[-1, 0])
    final_vs_target = float(np.max(np.abs(np.mod(tr.theta[-1] - v0_dir + np.pi, 2 * np.pi)
                                          - np.pi)))
    w = tr.t >= tr.t[-1] - CONVERGED_WINDOW_S
    vs_target = np.mod(tr.theta[w] - np.arctan2(tr.v0[w, 1], tr.v0[w, 0])[:, None] + np.pi,
                       2 * np.pi) - np.pi
    rms_edges = _rms(e[w])
    rms_dist = float(np.max(rms_edges))
    rms_head = min(float(np.max(_rms(tr.e_theta[w]))), float(np.max(_rms(vs_target))))
    c = res.checks
    summary: dict[str, Any] = {
        "scenario": m.scenario.name,
        "mode": res.mode,
        "completed": res.completed,
        "message": res.message,
        "duration_s": float(tr.t[-1]),
        "n_agents": m.n,
        "hard_constraints_ok": c.hard_violations == 0 and c.nan_count == 0 and res.completed,
        "hard_violations": c.hard_violations,
        "first_violation": c.first_violation,
        "min_hard_margin_m": _finite(c.min_hard_margin_m),
        "funnel_ok": c.funnel_violations == 0 and res.completed,
        "checked_steps": c.steps,
        "nan_count": c.nan_count,
        "final_max_abs_distance_error_m": _finite(final_dist),
        "final_abs_distance_error_m": {nm: _finite(abs(float(x)))
                                       for nm, x in zip(m.names, e[-1])},
        "max_abs_heading_error_deg": _finite(math.degrees(float(np.max(np.abs(tr.e_theta))))),
        "final_max_abs_heading_error_deg": _finite(math.degrees(final_head)),
        "heading_settle_time_s": settle_time(tr.t, tr.e_theta, HEADING_SETTLE_RAD),
        "final_max_velocity_error_mps": _finite(float(np.max(vel_err[-1]))),
        "max_speed_mps": _finite(float(np.max(np.abs(tr.v)))),
        "max_turn_rate_dps": _finite(math.degrees(float(np.max(np.abs(tr.w))))),
        "final_max_heading_vs_target_deg": _finite(math.degrees(final_vs_target)),
        "window_s": CONVERGED_WINDOW_S,
        "window_max_rms_distance_error_m": _finite(rms_dist),
        "window_worst_edge": m.names[int(np.nanargmax(rms_edges))]
        if np.any(np.isfinite(rms_edges)) else None,
        # where a vehicle trailing the target at its top speed settles beyond d* (swarm check)
        "trail_lag_m": trail_lag(m)[0],
        "window_max_rms_heading_error_deg": _finite(math.degrees(rms_head)),
        "converged": bool(res.completed and rms_dist < CONVERGED_DISTANCE_M
                          and rms_head < CONVERGED_HEADING_RAD),
    }
    # every pair of vehicles, edges or not: the paper's limits bind only the edges, and a
    # framework that is rigid but not globally rigid can converge flipped onto a vehicle
    closest, ci, cj = closest_pairs(tr.p)
    k = int(np.argmin(closest)) if closest.size else 0
    coll = m.collision_distance_m
    summary.update({
        "min_vehicle_distance_m": _finite(float(closest[k])) if closest.size else None,
        "closest_vehicles": f"{ci[k] + 1}-{cj[k] + 1}" if closest.size else None,
        "closest_at_s": float(tr.t[k]) if closest.size else None,
        "collision_distance_m": coll,
        "collision_free": bool(closest.size == 0 or float(np.min(closest)) >= coll),
    })
    summary["flipped_at_end"] = flipped_triangles(m, tr.p[-1], tr.p0[-1])
    summary.update(res.extras)
    return summary


def flipped_triangles(m: ScenarioModel, p: np.ndarray, p0: np.ndarray) -> list[str]:
    """The inter-agent edges i_j whose triangle with the target has the opposite orientation
    to the desired framework's (the agents' positions p (N, 2), the target's p0 (2,), m)."""
    out = []
    for (a, b), nm in zip(m.edges, m.names):
        if a == m.n or b == m.n:
            continue
        if side(m.p_star[-1], m.p_star[b], m.p_star[a]) * side(p0, p[b], p[a]) < 0.0:
            out.append(nm)
    return out


def _rms(x: np.ndarray) -> np.ndarray:
    """Root mean square over axis 0 (the samples); NaN where any sample is not finite."""
    return np.sqrt(np.mean(x * x, axis=0))


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def timeseries_header(res: SimResult) -> list[str]:
    cols = ["t", "target_x", "target_y"]
    for i in range(1, res.model.n + 1):
        cols += [f"x_{i}", f"y_{i}", f"theta_{i}", f"v_{i}", f"w_{i}"]
    cols += [f"d_{nm}" for nm in res.model.names]
    if res.traj.status is not None:
        cols += [f"status_{i}" for i in range(1, res.model.n + 1)]
    return cols


def timeseries_rows(res: SimResult) -> np.ndarray:
    tr = res.traj
    T, n = tr.theta.shape
    per_agent = np.stack([tr.p[..., 0], tr.p[..., 1], tr.theta, tr.v, tr.w], axis=-1)
    parts = [tr.t[:, None], tr.p0, per_agent.reshape(T, 5 * n), tr.d]
    if tr.status is not None:
        parts.append(tr.status.astype(float))
    return np.hstack(parts)


def write_outputs(res: SimResult, out_dir: str | Path, summary: dict[str, Any]) -> None:
    """Write ``summary.json`` and ``timeseries.csv`` into out_dir (created if needed)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2)
        fh.write("\n")
    rows = timeseries_rows(res)
    n_status = res.model.n if res.traj.status is not None else 0
    with open(out / "timeseries.csv", "w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(timeseries_header(res))
        for r in rows:
            vals = [f"{x:.9g}" for x in r[: r.size - n_status]]
            vals += [str(int(x)) for x in r[r.size - n_status:]]
            w.writerow(vals)
