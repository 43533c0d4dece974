"""A validated ``Scenario`` turned into the arrays the law and the simulators use."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm import gnss
from swarm.config import Scenario
from swarm.core import formation, law
from swarm.core.geometry import turn_around_travel
from swarm.core.motion import TargetMotion


@dataclass(frozen=True)
class ScenarioModel:
    """Everything numeric about one scenario; vertex N is the target."""

    scenario: Scenario
    n: int
    edges: np.ndarray  # (2N-1, 2)
    names: list[str]  # edge labels "1_2", ..., "N_0"
    d_star: np.ndarray  # (M,) m
    d_min: np.ndarray  # (M,) m
    d_max: np.ndarray  # (M,) m
    margin: np.ndarray  # (M,) m the controller keeps from each hard limit (GNSS accuracy)
    p_star: np.ndarray  # (N+1, 2) desired framework (target at the origin)
    target: TargetMotion
    p_init: np.ndarray  # (N, 2) m
    theta_init: np.ndarray  # (N,) rad
    d_init: np.ndarray  # (M,) m
    edge_params: law.EdgeParams
    heading_params: law.HeadingParams

    @property
    def agents(self) -> np.ndarray:
        return np.arange(self.n)

    def vertices(self, p: np.ndarray, p0: np.ndarray) -> np.ndarray:
        """Stack agents (N, 2) and target (2,) into the vertex array (N+1, 2)."""
        return np.vstack([p, np.reshape(p0, (1, 2))])

    @property
    def d_lo(self) -> np.ndarray:
        """The lower limit the controller works to: d_min plus the uncertainty margin, m."""
        return self.d_min + self.margin

    @property
    def d_hi(self) -> np.ndarray:
        """The upper limit the controller works to: d_max minus the uncertainty margin, m."""
        return self.d_max - self.margin

    @property
    def collision_distance_m(self) -> float:
        """Two vehicles closer than this have collided, edges or not: the smallest d_min of the
        edges between vehicles (the target's d_min is a distance to keep from the target)."""
        inter = self.edges[:, 1] != self.n
        return float(np.min(self.d_min[inter] if np.any(inter) else self.d_min))

    @property
    def collision_lo_m(self) -> float:
        """What rule 10 keeps between vehicles that share no edge: the collision distance plus
        the GNSS margin of two vehicles (as ``d_lo`` of an edge between them), m."""
        acc = self.scenario.gnss.accuracy_m
        return self.collision_distance_m + float(gnss.edge_margin(acc, acc))

    @property
    def degrees(self) -> np.ndarray:
        """(N,) how many formation neighbours (edges to other agents) each agent has."""
        inter = self.edges[self.edges[:, 1] != self.n]
        return np.bincount(inter.ravel(), minlength=self.n)

    def others(self, i: int) -> list[int]:
        """The vehicles (0..N-1) that are not agent i's neighbours and not i (rule 10)."""
        nbrs = set(self.local_view(i).neighbours)
        return [j for j in range(self.n) if j != i and j not in nbrs]

    @property
    def fence_ring_m(self) -> float:
        """How far inside its fence the target must stay for the enclosure to fit, m: the
        largest desired target distance, the funnel's final width, the fence margin, and the
        distance the target covers while a vehicle turns around (the agent ahead of the target
        needs that to get out of its way before the fence pins it)."""
        tgt = self.edges[:, 1] == self.n
        sc = self.scenario
        return (float(np.max(self.d_star[tgt])) + sc.control.performance.final
                + gnss.fence_margin(sc.gnss.accuracy_m)
                + turn_around_travel(self.target.max_speed(), sc.vehicle.max_turn_rate_rad_s))

    def local_view(self, i: int) -> law.LocalView:
        return law.local_view(i, self.edge_params, self.heading_params, self.n)


def build(sc: Scenario) -> ScenarioModel:
    """Compute d*, p*, the law's bound constants (from the initial state) and gains."""
    n = sc.n_agents
    edges = formation.edge_list(n)
    sep = np.radians(np.array(sc.formation.separation_deg))
    d_star = formation.desired_lengths(sc.formation.radius_m, sep)
    d_min = np.array(sc.limits.d_min)
    d_max = np.array(sc.limits.d_max)
    p_star = formation.desired_framework(sc.formation.radius_m, sep)
    tv = sc.target.velocity
    target = TargetMotion(np.array(sc.target.position_m), np.array(tv.offset),
                          np.array(tv.amplitude), np.array(tv.omega), np.array(tv.phase))
    p_init = np.array([a.position_m for a in sc.agents], dtype=float)
    theta_init = np.array([a.heading_rad for a in sc.agents], dtype=float)
    V = np.vstack([p_init, target.p_init[None, :]])
    d_init = formation.edge_lengths(V, edges)
    m = edges.shape[0]
    # both ends' position errors add on an edge (swarm.gnss.edge_margin); the target is vertex n
    acc = np.array([sc.gnss.accuracy_m] * n + [sc.gnss.target_accuracy_m])
    margin = gnss.edge_margin(acc[edges[:, 0]], acc[edges[:, 1]])
    perf = sc.control.performance
    ep = law.make_edge_params(edges[:, 0], edges[:, 1], d_star, d_min + margin, d_max - margin,
                              d_init,
                              sc.control.mu_m, np.array(sc.control.edge_gain),
                              np.full(m, perf.initial), np.full(m, perf.final),
                              np.full(m, perf.rate))
    kh1, kh2 = sc.control.heading_gains
    hp = law.HeadingParams(np.full(n, sc.control.heading_error_bound_rad), np.full(n, kh1),
                           np.full(n, kh2))
    return ScenarioModel(sc, n, edges, formation.edge_names(n), d_star, d_min, d_max, margin,
                         p_star,
                         target, p_init, theta_init, d_init, ep, hp)
