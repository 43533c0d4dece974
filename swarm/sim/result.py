"""What every simulator returns: the logged trajectory, the constraint checks, the result."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarm.core import law
from swarm.errors import ConfigError
from swarm.scenario import ScenarioModel

MEMORY_SHARE = 0.5  # a run's log may take this share of the machine's memory


@dataclass
class Trajectory:
    """Logged samples: T rows. Positions m, angles rad (wrapped), speeds m/s, rates rad/s."""

    t: np.ndarray  # (T,)
    p: np.ndarray  # (T, N, 2)
    theta: np.ndarray  # (T, N)
    p0: np.ndarray  # (T, 2)
    v0: np.ndarray  # (T, 2)
    v: np.ndarray  # (T, N) forward speed applied
    w: np.ndarray  # (T, N) turn rate applied
    d: np.ndarray  # (T, M) edge lengths
    e_theta: np.ndarray  # (T, N) heading error against the law's theta_id
    status: np.ndarray | None = None  # (T, N) controller status codes (deployed only)


@dataclass
class Checks:
    """Constraint checks over every integration (sub)step."""

    steps: int = 0
    hard_violations: int = 0  # (step, edge) pairs outside (d_min, d_max)
    min_hard_margin_m: float = np.inf
    funnel_violations: int = 0  # (step, edge) pairs outside the nominal prescribed funnel
    nan_count: int = 0
    first_violation: str | None = None

    def update(self, t: np.ndarray, d: np.ndarray, xi_margin: np.ndarray | None,
               d_min: np.ndarray, d_max: np.ndarray, names: list[str]) -> None:
        """d (K, M) edge lengths at K instants t (K,); xi_margin (K, M) > 0 inside the funnel;
        d_min, d_max (M,) or (K, M) (-inf, inf where an edge's limit is not checked)."""
        d_min = np.broadcast_to(d_min, d.shape)
        d_max = np.broadcast_to(d_max, d.shape)
        bad_nan = ~np.isfinite(d)
        self.nan_count += int(bad_nan.sum())
        margin = np.minimum(d - d_min, d_max - d)
        margin = np.where(bad_nan, -np.inf, margin)
        self.steps += d.shape[0]
        self.min_hard_margin_m = min(self.min_hard_margin_m, float(margin.min()))
        viol = margin <= 0.0
        n_viol = int(viol.sum())
        if n_viol and self.first_violation is None:
            k, e = np.argwhere(viol)[0]
            self.first_violation = (f"edge {names[e]} at t = {t[k]:.4f} s: d = {d[k, e]:.4f} m "
                                    f"outside ({d_min[k, e]:g}, {d_max[k, e]:g})")
        self.hard_violations += n_viol
        if xi_margin is not None:
            self.funnel_violations += int((~(xi_margin > 0.0)).sum())


@dataclass
class SimResult:
    mode: str
    model: ScenarioModel
    traj: Trajectory
    checks: Checks
    completed: bool  # integrated to the end (False: the law left its domain)
    message: str = ""
    extras: dict[str, Any] = field(default_factory=dict)


def check_duration(duration_s: float, log_rate_hz: float, n_agents: int, n_edges: int,
                   what: str = "--duration") -> None:
    """A clear error, before anything is allocated, for a duration (s) that is not a finite
    positive number or whose log (every agent's samples at ``log_rate_hz``) would not fit in
    ``MEMORY_SHARE`` of this machine's memory (found: ``swarm sim --duration 1e9`` died in
    numpy asking for 373 GiB)."""
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ConfigError(what, f"must be a finite positive number of seconds, got {duration_s}")
    per_sample = 8 * (8 + 8 * n_agents + n_edges)  # t, p0, v0; p, theta, v, w, e, status; d
    need = (duration_s * log_rate_hz + 1) * per_sample
    try:
        have = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not reported here: no bound
        return
    if need > MEMORY_SHARE * have:
        raise ConfigError(what, f"a {duration_s:g} s run logs {need / 2**30:.1f} GiB at "
                                f"{log_rate_hz:g} Hz, more than {MEMORY_SHARE:.0%} of this "
                                f"machine's {have / 2**30:.1f} GiB: shorten it, or lower "
                                f"[sim] log_rate_hz")


def funnel_margin(model: ScenarioModel, t: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance of xi = eta / beta(t) to the nominal funnel (-xi_under, xi_over), (K, M)."""
    p = model.edge_params
    beta, _ = law.performance(t[:, None], p.beta0, p.beta_inf, p.gamma)
    xi = (d * d - p.d_star**2) / beta
    return np.minimum(xi + p.xi_under, p.xi_over - xi)
