"""Compiled twins of the onboard core's heaviest batched equations, optional (numba).

Each function here computes, with loops over the same floats, exactly what its numpy original
computes with array operations: the same operations in the same order, no fused multiply-add,
NaN where numpy gives NaN; so both give bit-identical results (``tests/unit/test_kernels.py``
checks it on random inputs, the deployed simulator's trajectories with and without them, and
agents' recordings replay bit for bit either way). The numpy original stays the reference and
the path where numba is not installed; ``SWARM_KERNELS=numpy`` forces it.

- ``row_check``: the safety filter's limit rows (``BatchController._row_check`` and
  ``_room_to_stop`` in ``swarm.core.controller``);
- ``orient_check``: rule 11's candidate speeds (the end of ``BatchController._orientation_ok``);
- ``filter_step``: a Kalman predict and update (``estimation.predict`` then
  ``estimation.update``);
- ``append``: a measurement and its posterior into the tracks' rings (``Tracks._append``).

Transcendental functions (sin, cos, exp) stay outside: numpy may use its own SIMD versions
where libm's would differ in the last bit; the callers pass their values in. ``math.hypot`` and
``np.hypot`` are both the C library's.
"""

from __future__ import annotations

import math
import os

import numpy as np

from swarm import compiled


def _maximum(a, b):
    """``np.maximum`` of two floats: NaN on either side is the result."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


def _minimum(a, b):
    """``np.minimum`` of two floats: NaN on either side is the result."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


def row_check(own, rel, vel, frac, ix, iy, cand, cos_end, sin_end, amax, response_s,
              lo, hi, upper, want_dn2):
    """The safety filter's rows (R,): which candidate speeds (R, C) keep each row's limits
    along the arc and leave room to stop (the upper limits only if ``upper``), and the
    squared distances (R, C, S) at the arc points if ``want_dn2`` (else an empty array).

    own (R,) agent of each row; rel, vel (R, 2) m, m/s; frac (S,) s; ix, iy (K, S) m per m/s;
    cand (K, C) m/s; cos_end, sin_end (K,) of the heading after the horizon; amax (K,) m/s^2;
    response_s s; lo, hi (R,) m."""
    R, S, C = own.shape[0], frac.shape[0], cand.shape[1]
    ok = np.empty((R, C), dtype=np.bool_)
    dn2 = np.empty((R if want_dn2 else 0, C, S))
    c0, c1, c2 = np.empty(S), np.empty(S), np.empty(S)
    for i in range(R):
        k = own[i]
        for s in range(S):
            r0 = rel[i, 0] - vel[i, 0] * frac[s]
            r1 = rel[i, 1] - vel[i, 1] * frac[s]
            c0[s] = r0 * r0 + r1 * r1
            c1[s] = 2.0 * (r0 * ix[k, s] + r1 * iy[k, s])
            c2[s] = ix[k, s] * ix[k, s] + iy[k, s] * iy[k, s]
        re0 = rel[i, 0] - vel[i, 0] * frac[S - 1]
        re1 = rel[i, 1] - vel[i, 1] * frac[S - 1]
        lo_i = lo[i]
        hi_i = hi[i] if upper else np.inf
        lo2, hi2 = lo_i * lo_i, hi_i * hi_i
        for c in range(C):
            V = cand[k, c]
            mn, mx, nan = np.inf, -np.inf, False
            for s in range(S):
                d = c0[s] + V * (c1[s] + V * c2[s])
                if want_dn2:
                    dn2[i, c, s] = d
                nan |= d != d  # numpy's min and max are NaN then: every comparison False
                mn = d if d < mn else mn
                mx = d if d > mx else mx
            good = not nan and mn >= lo2 and (not upper or mx <= hi2)
            if good:  # the room to stop, only where the arc keeps the limits
                rx = re0 + V * ix[k, S - 1]
                ry = re1 + V * iy[k, S - 1]
                d_end = _maximum(math.hypot(rx, ry), 1e-9)
                along = (rx * cos_end[k] + ry * sin_end[k]) / d_end
                stop = V * response_s + V * V / (2.0 * amax[k])
                good = (d_end + stop * _maximum(along, 0.0) <= hi_i) and \
                    (d_end - stop * _maximum(-along, 0.0) >= lo_i)
            ok[i, c] = good
    return ok, dn2


def filter_step(x, P, dt, q, z, hv, r_pos, r_vel):
    """``estimation.update(*estimation.predict(x, P, dt, q), z, hv, r_pos, r_vel)``: K tracks,
    x (K, 2, 2), P (K, 2, 3), z (K, 2, 2); dt, q, r_pos, r_vel (K,); hv (K,) bool."""
    K = x.shape[0]
    xo, Po, d2 = np.empty_like(x), np.empty_like(P), np.empty(K)
    for j in range(K):
        t, qj, h = dt[j], q[j], hv[j]
        rp2, rv2 = r_pos[j] * r_pos[j], r_vel[j] * r_vel[j]
        total = 0.0
        for a in range(2):
            # predict
            p0, v0 = x[j, a, 0], x[j, a, 1]
            pp0, pv0, vv0 = P[j, a, 0], P[j, a, 1], P[j, a, 2]
            p = p0 + t * v0
            v = v0
            pp = pp0 + t * (2.0 * pv0 + t * vv0) + qj * t * t * t / 3.0
            pv = pv0 + t * vv0 + qj * t * t / 2.0
            vv = vv0 + qj * t
            # update
            yp = z[j, a, 0] - p
            yv = z[j, a, 1] - v if h else 0.0
            s00 = pp + rp2
            s01 = pv if h else 0.0
            s11 = vv + rv2 if h else 1.0
            det = s00 * s11 - s01 * s01
            i00, i01, i11 = s11 / det, -s01 / det, s00 / det
            da = yp * (i00 * yp + i01 * yv) + yv * (i01 * yp + i11 * yv)
            total = da if a == 0 else total + da
            k_pp = pp * i00 + pv * i01
            k_pv = pp * i01 + pv * i11 if h else 0.0
            k_vp = pv * i00 + vv * i01
            k_vv = pv * i01 + vv * i11 if h else 0.0
            xo[j, a, 0] = p + k_pp * yp + k_pv * yv
            xo[j, a, 1] = v + k_vp * yp + k_vv * yv
            Po[j, a, 0] = pp - (k_pp * pp + k_pv * pv)
            Po[j, a, 1] = pv - (k_pp * pv + k_pv * vv)
            Po[j, a, 2] = vv - (k_vp * pv + k_vv * vv)
        d2[j] = total
    return xo, Po, d2


def orient_check(own, h0, h1, lo, toward, free, cand, amax, response_s, K, margins):
    """Rule 11 for the rows (R,) of agents ``own``: (K, C) the candidate speeds every row of
    an agent allows, and (K, C) the least height over its rows (inf if none; only if
    ``margins``, else all inf). h0, h1 (R, S) m and m per m/s: the height above the line at
    the arc points is h0 + V h1; lo (R,) m the least allowed; toward (R,) the heading's
    closing share; free (R,) bool rows that allow anything."""
    R, S, C = own.shape[0], h0.shape[1], cand.shape[1]
    ok = np.ones((K, C), dtype=np.bool_)
    worst = np.full((K, C), np.inf)
    for i in range(R):
        k = own[i]
        closing = _maximum(toward[i], 0.0)
        for c in range(C):
            V = cand[k, c]
            mn, nan = np.inf, False
            for s in range(S):
                h = h0[i, s] + V * h1[i, s]
                nan |= h != h
                mn = h if h < mn else mn
            if nan:
                mn = np.nan
            stop = V * response_s + V * V / (2.0 * amax[k])
            h_low = _minimum(mn, (h0[i, S - 1] + V * h1[i, S - 1]) - stop * closing)
            if not (h_low >= lo[i] or free[i]):
                ok[k, c] = False
            if margins:
                worst[k, c] = _minimum(worst[k, c], np.inf if free[i] else h_low)
    return ok, worst


def append(idx, t, z, hv, x, P, head, n, last_t, last_x, last_P, ht, hz, hhv, hx, hcov):
    """``Tracks._append`` in place: the measurements (J,) t, z, hv with their posteriors
    x, P into tracks ``idx`` (unique): each ring's next slot (the oldest once full) and the
    newest posterior."""
    L = ht.shape[1]
    for j in range(idx.shape[0]):
        k = idx[j]
        slot = (head[k] + n[k]) % L
        if n[k] >= L:
            head[k] = (head[k] + 1) % L
        n[k] = min(n[k] + 1, L)
        ht[k, slot] = t[j]
        hhv[k, slot] = hv[j]
        last_t[k] = t[j]
        for a in range(2):
            for m in range(2):
                hz[k, slot, a, m] = z[j, a, m]
                hx[k, slot, a, m] = x[j, a, m]
                last_x[k, a, m] = x[j, a, m]
            for m in range(3):
                hcov[k, slot, a, m] = P[j, a, m]
                last_P[k, a, m] = P[j, a, m]


_SIG_ROW_CHECK = ("Tuple((b1[:, ::1], f8[:, :, ::1]))(i8[::1], f8[:, ::1], f8[:, ::1], f8[::1], "
                  "f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8, f8[::1], "
                  "f8[::1], b1, b1)")
_SIG_FILTER_STEP = ("Tuple((f8[:, :, ::1], f8[:, :, ::1], f8[::1]))(f8[:, :, ::1], f8[:, :, ::1], "
                    "f8[::1], f8[::1], f8[:, :, ::1], b1[::1], f8[::1], f8[::1])")

_SIG_ORIENT_CHECK = ("Tuple((b1[:, ::1], f8[:, ::1]))(i8[::1], f8[:, ::1], f8[:, ::1], f8[::1], "
                     "f8[::1], b1[::1], f8[:, ::1], f8[::1], f8, i8, b1)")
_SIG_APPEND = ("void(i8[::1], f8[::1], f8[:, :, ::1], b1[::1], f8[:, :, ::1], f8[:, :, ::1], "
               "i8[::1], i8[::1], f8[::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, ::1], "
               "f8[:, :, :, ::1], b1[:, ::1], f8[:, :, :, ::1], f8[:, :, :, ::1])")

MODULE = compiled.CompiledModule(
    "core", {"row_check": (row_check, _SIG_ROW_CHECK),
             "orient_check": (orient_check, _SIG_ORIENT_CHECK),
             "filter_step": (filter_step, _SIG_FILTER_STEP),
             "append": (append, _SIG_APPEND)},
    helpers=(_maximum, _minimum), sources=(__file__,))

_state: dict[str, object] = {}


def _wanted() -> bool:
    return os.environ.get("SWARM_KERNELS", "auto") != "numpy" and MODULE.available()


def will_build() -> bool:
    """True when the first ``get()`` here compiles the module (about 10 s, once per version)."""
    return "k" not in _state and _wanted() and MODULE.needs_build()


def get():
    """The compiled kernels (a module with the functions above), or None: the
    numpy path (``SWARM_KERNELS=numpy``, or no module built and numba not installed)."""
    if "k" not in _state:
        _state["k"] = MODULE.load() if _wanted() else None
    return _state["k"]


def use(compiled_kernels: bool) -> None:
    """Choose the path for this process from now on (tests compare the two)."""
    _state["k"] = MODULE.load() if compiled_kernels else None


if __name__ == "__main__":
    print(MODULE.build())
