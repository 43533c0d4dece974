"""Planar geometry shared by the law, the controller, the simulators and the mock vehicle.

One implementation each: angle wrapping, edge lengths, the unicycle's exact arc, and the
distance a target covers while a unicycle turns around. Planar ENU, metres, radians, heading
counter-clockwise from east.
"""

from __future__ import annotations

import math

import numpy as np

STRAIGHT_W = 1e-9  # rad/s: below this turn rate an arc is a straight line


def wrap_pi(a):
    """Pointwise wrap of float or float-array angles (rad) into (-pi, pi]: arithmetic only, so
    that numba compiles it on floats (``swarm.sim.exact_kernel``)."""
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    # mod maps +pi to -pi; the convention here is (-pi, pi]
    return w + 2.0 * np.pi * (w <= -np.pi)


def wrap_angle(a):
    """Wrap angles (rad) into (-pi, pi]; floats in, float out; arrays in, arrays out."""
    w = wrap_pi(np.asarray(a, dtype=float))
    return float(w) if np.ndim(w) == 0 else w


def edge_lengths(P: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|P[..., a, :] - P[..., b, :]| for vertex positions P (..., V, 2): shape (..., M), m."""
    rel = P[..., a, :] - P[..., b, :]
    return np.hypot(rel[..., 0], rel[..., 1])


def arc_integrals(theta: np.ndarray, w: np.ndarray,
                  tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Displacement per unit forward speed after driving turn rate w for times tau.

    theta, w: (K,) heading (rad) and turn rate (rad/s); tau: (S,) seconds. Returns (ix, iy),
    each (K, S) in m per (m/s): the integral of (cos, sin)(theta + w s) ds from 0 to tau.
    """
    theta = np.asarray(theta, dtype=float)[..., None]
    w = np.asarray(w, dtype=float)[..., None]
    straight = np.abs(w) < STRAIGHT_W
    safe_w = np.where(straight, 1.0, w)
    th = theta + w * tau
    ix = np.where(straight, np.cos(theta) * tau, (np.sin(th) - np.sin(theta)) / safe_w)
    iy = np.where(straight, np.sin(theta) * tau, (np.cos(theta) - np.cos(th)) / safe_w)
    return ix, iy


def arc(p: np.ndarray, theta: np.ndarray, v: np.ndarray, w: np.ndarray,
        tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle poses after driving (v, w) from (p, theta) for times tau (S,), exactly.

    p (K, 2) m, theta (K,) rad, v (K,) m/s, w (K,) rad/s. Returns positions (S, K, 2) and
    unwrapped headings (S, K).
    """
    ix, iy = arc_integrals(theta, w, tau)  # (K, S)
    disp = np.stack([v[:, None] * ix, v[:, None] * iy], axis=-1)  # (K, S, 2)
    th = theta[None, :] + w[None, :] * tau[:, None]
    return p[None] + disp.transpose(1, 0, 2), th


def arc_step(x: float, y: float, theta: float, v: float, w: float,
             dt: float) -> tuple[float, float, float]:
    """``arc`` for one pose and one duration in scalar arithmetic (the mock's physics step);
    the heading is wrapped into (-pi, pi]."""
    if abs(w) < STRAIGHT_W:
        x += v * math.cos(theta) * dt
        y += v * math.sin(theta) * dt
    else:
        x += v / w * (math.sin(theta + w * dt) - math.sin(theta))
        y += v / w * (math.cos(theta) - math.cos(theta + w * dt))
    th = math.atan2(math.sin(theta + w * dt), math.cos(theta + w * dt))
    return x, y, th if th > -math.pi else math.pi


def turn_around_travel(target_speed_m_s, max_turn_rate_rad_s):
    """Distance (m) the target covers while a forward-only unicycle turns through pi."""
    return target_speed_m_s * math.pi / max_turn_rate_rad_s


def closest_pairs(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closest two of N vehicles at each of T instants, edges or not: (distance (T,) m,
    i (T,), j (T,)) with i < j vehicle indices 0..N-1; p is (T, N, 2) m."""
    n = p.shape[1]
    if n < 2:
        inf = np.full(p.shape[0], np.inf)
        return inf, np.zeros(p.shape[0], int), np.zeros(p.shape[0], int)
    ii, jj = np.triu_indices(n, 1)
    gap = np.linalg.norm(p[:, ii] - p[:, jj], axis=-1)  # (T, N(N-1)/2)
    k = np.argmin(gap, axis=1)
    return gap[np.arange(p.shape[0]), k], ii[k], jj[k]
