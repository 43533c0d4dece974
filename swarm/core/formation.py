"""Formation geometry: the paper's edge order, desired lengths, Henneberg-built framework, rigidity.

Conventions (used everywhere in ``swarm``):

* agents are indexed 0..N-1 in code (the paper's 1..N); the target is vertex index N in a
  vertex array ``[p_1, ..., p_N, p_0]`` of shape (N+1, 2), as in the paper's ``p_bar``;
* edges are rows ``(a, b)`` of an int array of shape (2N-1, 2), in the paper's order
  (1,2), (2,3), ..., (N-1,N), (1,0), (2,0), ..., (N,0); ``b == N`` marks a target edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.core import geometry
from swarm.errors import InfeasibleFormation


def edge_list(n: int) -> np.ndarray:
    """Edges in the paper's order as an int array (2N-1, 2) over vertices 0..N (N = target)."""
    if n < 2:
        raise ValueError(f"need at least 2 agents, got {n}")
    ring = [(i, i + 1) for i in range(n - 1)]
    tgt = [(i, n) for i in range(n)]
    return np.array(ring + tgt, dtype=np.intp)


def edge_names(n: int) -> list[str]:
    """Paper-style edge labels (1-based agents, target 0): ``['1_2', ..., '1_0', ...]``."""
    names = []
    for a, b in edge_list(n):
        names.append(f"{a + 1}_{0 if b == n else b + 1}")
    return names


def desired_lengths(radius: float, separation_rad: np.ndarray) -> np.ndarray:
    """d* (2N-1,) in metres: 2 r sin(c_{i,i+1} / 2) for ring edges, r for target edges.

    ``separation_rad`` has N values (c_12, ..., c_N1); c_N1 is implied and not used.
    """
    c = np.asarray(separation_rad, dtype=float)
    n = c.size
    ring = 2.0 * radius * np.sin(c[: n - 1] / 2.0)
    return np.concatenate([ring, np.full(n, float(radius))])


def _henneberg_vertex(p0: np.ndarray, p_prev: np.ndarray, r: float, d: float) -> np.ndarray:
    """Henneberg I step: the point at distance r from p0 and d from p_prev, counter-clockwise.

    Intersects the circle (p0, r) with the circle (p_prev, d) and keeps the intersection on the
    counter-clockwise side of p_prev as seen from p0 (the fan continues in one direction).
    """
    base = p_prev - p0
    L = float(np.hypot(*base))
    # distance along base from p0 to the chord, and half-chord length
    a = (r * r - d * d + L * L) / (2.0 * L)
    h2 = r * r - a * a
    if h2 <= 0.0:
        raise InfeasibleFormation("Henneberg step is degenerate: the two circles do not cross")
    h = float(np.sqrt(h2))
    ex = base / L
    ey = np.array([-ex[1], ex[0]])  # ex turned +90 deg: counter-clockwise side
    return p0 + a * ex + h * ey


def desired_framework(radius: float, separation_rad: np.ndarray,
                      target: np.ndarray | None = None) -> np.ndarray:
    """p* (N+1, 2): agents then target, built by the incremental Henneberg I construction.

    Step i: triangle (p0, p1, p2); step ii: each new agent joins the target (length r) and its
    predecessor (length d*_{i-1,i}); agent 1 sits east of the target.
    """
    c = np.asarray(separation_rad, dtype=float)
    n = c.size
    p0 = np.zeros(2) if target is None else np.asarray(target, dtype=float)
    d = desired_lengths(radius, c)
    pts = np.empty((n + 1, 2))
    pts[n] = p0
    pts[0] = p0 + np.array([radius, 0.0])
    for i in range(1, n):
        pts[i] = _henneberg_vertex(p0, pts[i - 1], radius, d[i - 1])
    return pts


def rigidity_matrix(vertices: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """R(p_bar) = 1/2 d(phi)/d(p_bar), shape (M, 2V), columns [p_1 .. p_N, p_0] (x, y each)."""
    v = np.asarray(vertices, dtype=float)
    m = edges.shape[0]
    R = np.zeros((m, 2 * v.shape[0]))
    rel = v[edges[:, 0]] - v[edges[:, 1]]
    rows = np.arange(m)
    for k in range(2):
        R[rows, 2 * edges[:, 0] + k] = rel[:, k]
        R[rows, 2 * edges[:, 1] + k] = -rel[:, k]
    return R


@dataclass(frozen=True)
class RigidityReport:
    rank: int
    expected_rank: int  # 2(N+1) - 3 = 2N - 1
    singular_values: np.ndarray
    smallest_nonzero_sv: float  # the (2N-1)-th singular value

    @property
    def isostatic(self) -> bool:
        return self.rank == self.expected_rank


def rigidity(vertices: np.ndarray, edges: np.ndarray, rtol: float = 1e-9) -> RigidityReport:
    """Numerical rank of the rigidity matrix; isostatic iff rank = 2V - 3 with |E| = 2V - 3."""
    R = rigidity_matrix(vertices, edges)
    s = np.linalg.svd(R, compute_uv=False)
    tol = rtol * max(1.0, float(s[0]) if s.size else 1.0)
    rank = int(np.sum(s > tol))
    expected = 2 * vertices.shape[0] - 3
    sv = float(s[expected - 1]) if s.size >= expected else 0.0
    return RigidityReport(rank, expected, s, sv)


def feasibility_problems(d_star: np.ndarray, d_min: np.ndarray, d_max: np.ndarray,
                         separation_deg: np.ndarray, names: list[str]) -> list[str]:
    """Reasons the formation violates the paper's Definition 1 (empty list = feasible)."""
    out = []
    for nm, ds, lo, hi in zip(names, d_star, d_min, d_max):
        if not lo < ds < hi:
            out.append(f"edge {nm}: desired length {ds:.4f} m is not inside the hard limits "
                       f"({lo:g}, {hi:g}) m (Definition 1)")
    for i, c in enumerate(separation_deg):
        if not 0.0 < c < 180.0:
            out.append(f"separation angle {i + 1} = {c:g} deg is outside (0, 180) (Definition 1)")
    return out


def edge_lengths(vertices: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Edge lengths d (M,) in metres for vertex positions (V, 2)."""
    return geometry.edge_lengths(vertices, edges[:, 0], edges[:, 1])
