"""Inclusion polygons in the site plane (pure, vectorised): containment and clearance.

A fence is a simple polygon of V vertices (V, 2), ENU metres, either winding. ``clearance``
is the signed distance of points to its boundary: positive inside, negative outside, so a
disc of radius r about p is inside the fence exactly when ``clearance(p) >= r``.
"""

from __future__ import annotations

import numpy as np


def _segments(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each edge's start and end vertex, (V, 2) each."""
    a = np.asarray(poly, dtype=float)
    return a, np.concatenate([a[1:], a[:1]])  # np.roll(a, -1, axis=0), a tenth of its cost


def _inside(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ay, by = a[:, 1], b[:, 1]
    crosses = (ay > p[..., 1]) != (by > p[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (p[..., 1] - ay) * (b[:, 0] - a[:, 0]) / (by - ay)
    hits = crosses & (p[..., 0] < x_at)
    return (np.count_nonzero(hits, axis=-1) % 2) == 1


def _boundary_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    L2 = ab[:, 0] * ab[:, 0] + ab[:, 1] * ab[:, 1]
    rel = p - a
    t = np.clip((rel[..., 0] * ab[:, 0] + rel[..., 1] * ab[:, 1]) / np.where(L2 > 0, L2, 1.0),
                0.0, 1.0)
    rel = p - (a + t[..., None] * ab)
    return np.min(np.hypot(rel[..., 0], rel[..., 1]), axis=-1)


def inside(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Points (..., 2) strictly inside the polygon (even-odd ray casting): bool (...)."""
    return _inside(np.asarray(points, dtype=float)[..., None, :], *_segments(poly))


def boundary_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance (m) of points (..., 2) to the nearest edge of the polygon: (...)."""
    return _boundary_distance(np.asarray(points, dtype=float)[..., None, :], *_segments(poly))


def clearance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed distance (m) to the boundary: > 0 inside, < 0 outside."""
    p = np.asarray(points, dtype=float)[..., None, :]
    a, b = _segments(poly)
    d = _boundary_distance(p, a, b)
    return np.where(_inside(p, a, b), d, -d)


def polygon_problem(poly: np.ndarray) -> str:
    """Why ``poly`` (V, 2) is not a usable fence, or '' (finite, >= 3 vertices, non-zero
    area, no two non-adjacent edges crossing)."""
    poly = np.asarray(poly, dtype=float)
    if poly.ndim != 2 or poly.shape[0] < 3 or poly.shape[1] != 2:
        return "a fence needs at least 3 vertices"
    if not np.all(np.isfinite(poly)):
        return "a fence vertex is not finite"
    a, b = _segments(poly)
    area = 0.5 * abs(float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])))
    if area < 1.0:
        return f"the fence encloses {area:.3g} m^2: not a polygon"
    v = poly.shape[0]
    for i in range(v):
        for j in range(i + 2, v):
            if i == 0 and j == v - 1:
                continue  # adjacent through the closing edge
            if _cross(a[i], b[i], a[j], b[j]):
                return f"the fence crosses itself (edges {i + 1} and {j + 1})"
    return ""


def _cross(p1, p2, q1, q2) -> bool:
    def orient(a, b, c) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    return (orient(p1, p2, q1) * orient(p1, p2, q2) < 0) and \
        (orient(q1, q2, p1) * orient(q1, q2, p2) < 0)
