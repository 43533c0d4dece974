"""Compiled twins of the onboard core's heaviest batched equations, optional (numba).

Each function here computes, with loops over the same floats, exactly what its numpy original
computes with array operations: the same operations in the same order, no fused multiply-add,
NaN where numpy gives NaN; so both give bit-identical results (``tests/unit/test_kernels.py``
checks it on random inputs, the deployed simulator's trajectories with and without them, and
agents' recordings replay bit for bit either way). The numpy original stays the reference and
the path where numba is not installed; ``SWARM_KERNELS=numpy`` forces it.

- ``limit_rows``: the distances the safety filter keeps, as rows
  (``BatchController._limit_rows``);
- ``row_check``, ``rows_ok``: the safety filter's limit rows (``BatchController._row_check``
  and ``_room_to_stop`` in ``swarm.core.controller``; ``rows_ok`` the rows near their limits
  of the live agents, and-ed per agent: ``_rows_ok``);
- ``orientation``: rule 11's lines and heights and the candidate speeds they allow
  (``BatchController._orientation_ok`` and ``_orient_rows``);
- ``safety_filter``: the safety filter from its arcs and fence verdicts on, with the ones
  above and the fallback's ranking (``BatchController._safety_filter``);
- ``validate``, ``mirrored``: rule 6's input checks and rule 13's mirror test
  (``BatchController._validate``, ``_mirrored``);
- ``funnel_near``, ``advance_clocks``: rule 1's guard and clocks
  (``BatchController._managed_funnel``, ``_advance_clocks``; beta from numpy's exp);
- ``feedforward``: rule 3 from the funnel on: the edges' transformed errors, the law's input,
  the command within its caps and its rate (``law.edge_state``, ``law.virtual_input``,
  ``BatchController._feedforward``, ``_command_rate``);
- ``heading``: rule 4's heading law and recovery from the heading errors and their cosines on
  (``BatchController._heading``; ``law.heading_demand_rate``, ``law.turn_rate``);
- ``verdict``, ``status``: the controller step's end (``BatchController._verdict``,
  ``_status``);
- ``own_fix``: the gate on the own reported position (``swarm.onboard.ownfix.OwnFix.step``);
- ``flight_cycle``, ``observe``, ``track_policy``, ``vertices``, ``gate``, ``setpoints``,
  ``own_heading``: the onboard core's bookkeeping around the controller: the flight phases, the
  messages, the loss/staleness policy, the vertex arrays, who is commanded, what is sent, the
  own heading carried to now (``swarm.onboard.core.BatchCore._flight_cycle``, ``_observe``,
  ``_policy``, ``_vertices``, ``_gate``, ``_setpoints``, ``_own_now``);
- ``estimate``: the tracks predicted to now (``Tracks.estimate``);
- ``filter_step``: a Kalman predict and update (``estimation.predict`` then
  ``estimation.update``);
- ``append``: a measurement and its posterior into the tracks' rings (``Tracks._append``);
- ``add``: the tracks' measurements that start a track or come in time order, gated and
  counted (``Tracks.add`` but its out-of-sequence replay, which stays numpy's).

Transcendental functions (sin, cos, exp, arctan2) stay outside: numpy may use its own SIMD
versions where libm's would differ in the last bit; the callers pass their values in. Compiled,
``math.hypot`` and ``np.hypot`` are both the C library's (CPython's own ``math.hypot`` is not).
Compiled code raises ZeroDivisionError where numpy divides by zero into an infinity or NaN
(the ahead-of-time compiler's error model is Python's): a division whose divisor is not kept
from zero by construction goes through ``_div``.
"""

from __future__ import annotations

import logging
import math
import os

import numpy as np

from swarm import compiled
from swarm.core import geometry
from swarm.core.geometry import wrap_pi

log = logging.getLogger(__name__)


def as_vector(a, K: int, dtype) -> np.ndarray:
    """A kernel's argument: a as a contiguous (K,) array of dtype (a scalar repeated)."""
    a = np.asarray(a, dtype=dtype)
    return np.ascontiguousarray(a if a.shape == (K,) else np.broadcast_to(a, (K,)))


def _maximum(a, b):
    """``np.maximum`` of two floats: NaN on either side is the result; b where they are equal
    (np.maximum(-0.0, 0.0) is 0.0, np.maximum(0.0, -0.0) is -0.0)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a > b else b


def _minimum(a, b):
    """``np.minimum`` of two floats: NaN on either side is the result; b where they are
    equal."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a < b else b


def _div(a, b):
    """a / b as numpy divides: by zero an infinity or NaN, where compiled code would raise."""
    if b != 0.0:
        return a / b
    if a != a or a == 0.0:
        return np.nan
    return math.copysign(np.inf, a) * math.copysign(1.0, b)


def _sign(a):
    """``np.sign`` of a float: NaN for NaN, 0 for either zero."""
    if a != a:
        return a
    return 1.0 if a > 0.0 else (-1.0 if a < 0.0 else 0.0)


def _nan_to_num(a):
    """``np.nan_to_num`` of a float: NaN is 0, an infinity the largest float of its sign."""
    if a != a:
        return 0.0
    if a == np.inf:
        return np.finfo(np.float64).max
    return -np.finfo(np.float64).max if a == -np.inf else a


def _at_guard(d, d_star, beta, xi_under, xi_over, guard):
    """Rule 1: an edge of length d whose error at beta has reached ``guard`` of a bound."""
    xi = _div(d * d - d_star * d_star, beta)
    return xi >= guard * xi_over or xi <= -guard * xi_under


def _row(i, k, rel, vel, frac, ix, iy, cand, cos_end, sin_end, amax, response_s, lo_i, hi_i,
         upper, ok, o, combine, dn2, want_dn2, c0, c1, c2, nc):
    """Row i (of agent k) of ``row_check``: its first ``nc`` candidates' verdicts into row o of
    ok (and-ed into it if ``combine``), its squared distances into dn2[i] if ``want_dn2``;
    c0, c1, c2 scratch (S,)."""
    S = frac.shape[0]
    for s in range(S):
        r0 = rel[i, 0] - vel[i, 0] * frac[s]
        r1 = rel[i, 1] - vel[i, 1] * frac[s]
        c0[s] = r0 * r0 + r1 * r1
        c1[s] = 2.0 * (r0 * ix[k, s] + r1 * iy[k, s])
        c2[s] = ix[k, s] * ix[k, s] + iy[k, s] * iy[k, s]
    re0 = rel[i, 0] - vel[i, 0] * frac[S - 1]
    re1 = rel[i, 1] - vel[i, 1] * frac[S - 1]
    if not upper:
        hi_i = np.inf
    lo2, hi2 = lo_i * lo_i, hi_i * hi_i
    for c in range(nc):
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
        ok[o, c] = (ok[o, c] and good) if combine else good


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
        _row(i, own[i], rel, vel, frac, ix, iy, cand, cos_end, sin_end, amax, response_s,
             lo[i], hi[i], upper, ok, i, False, dn2, want_dn2, c0, c1, c2, C)
    return ok, dn2


def rows_ok(own, rel, vel, frac, d, lo, hi, travel, live, ix, iy, cand, cos_end, sin_end,
            amax, response_s, horizon_s, clear, nc):
    """(K, C): the candidate speeds that keep every limit row of their agent (``row_check``
    with upper limits, and-ed per agent), the agents ``live`` (K,) only, the others all True;
    only the first ``nc`` candidates (the others left True). A row that no candidate can
    bring within ``clear`` (CLEAR_M) of its limits (its distance d moves at most the fastest
    candidate's travel over ``horizon_s`` and stop, plus the other end's ``travel``) is not
    evaluated."""
    K, S, C = cand.shape[0], frac.shape[0], cand.shape[1]
    ok = np.ones((K, C), dtype=np.bool_)
    dn2 = np.empty((0, C, S))
    c0, c1, c2 = np.empty(S), np.empty(S), np.empty(S)
    for i in range(own.shape[0]):
        k = own[i]
        if not live[k]:
            continue
        v_top = _maximum(cand[k, 0], cand[k, C - 1])  # the nominal speed or the grid's top
        reach = v_top * horizon_s + (v_top * response_s + v_top * v_top / (2.0 * amax[k])) \
            + travel[i]
        if d[i] - reach >= lo[i] + clear and d[i] + reach <= hi[i] - clear:
            continue
        _row(i, k, rel, vel, frac, ix, iy, cand, cos_end, sin_end, amax, response_s, lo[i],
             hi[i], True, ok, k, True, dn2, False, c0, c1, c2, nc)
    return ok


def _kalman(x, P, k, z, j, t, q, h, r_pos, r_vel, xo, Po, o):
    """Track k of (x, P) predicted t s ahead with noise q, then updated with measurement j of
    z (its velocity only if h), into row o of (xo, Po); the squared Mahalanobis distance."""
    rp2, rv2 = r_pos * r_pos, r_vel * r_vel
    total = 0.0
    for a in range(2):
        # predict
        p0, v0 = x[k, a, 0], x[k, a, 1]
        pp0, pv0, vv0 = P[k, a, 0], P[k, a, 1], P[k, a, 2]
        p = p0 + t * v0
        v = v0
        pp = pp0 + t * (2.0 * pv0 + t * vv0) + q * t * t * t / 3.0
        pv = pv0 + t * vv0 + q * t * t / 2.0
        vv = vv0 + q * t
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
        xo[o, a, 0] = p + k_pp * yp + k_pv * yv
        xo[o, a, 1] = v + k_vp * yp + k_vv * yv
        Po[o, a, 0] = pp - (k_pp * pp + k_pv * pv)
        Po[o, a, 1] = pv - (k_pp * pv + k_pv * vv)
        Po[o, a, 2] = vv - (k_vp * pv + k_vv * vv)
    return total


def estimate(now, t, x, P, q, n):
    """``Tracks.estimate``: each track's position (K, 2), velocity (K, 2) and position std (K,)
    predicted from its newest posterior (x, P at t (K,) s, noise q) to now (K,) s; NaN and inf
    for tracks without a measurement (n == 0)."""
    K = t.shape[0]
    pos, vel, std = np.empty((K, 2)), np.empty((K, 2)), np.empty(K)
    for k in range(K):
        dt = _maximum(now[k] - t[k], 0.0)
        if not math.isfinite(dt):
            dt = 0.0
        if n[k] == 0:
            pos[k, 0] = pos[k, 1] = vel[k, 0] = vel[k, 1] = np.nan
            std[k] = np.inf
            continue
        var = 0.0
        for a in range(2):
            pos[k, a] = x[k, a, 0] + dt * x[k, a, 1]
            vel[k, a] = x[k, a, 1]
            pp = P[k, a, 0] + dt * (2.0 * P[k, a, 1] + dt * P[k, a, 2]) + q[k] * dt * dt * dt / 3.0
            var = pp if a == 0 else var + pp
        std[k] = np.sqrt(var)
    return pos, vel, std


def filter_step(x, P, dt, q, z, hv, r_pos, r_vel):
    """``estimation.update(*estimation.predict(x, P, dt, q), z, hv, r_pos, r_vel)``: K tracks,
    x (K, 2, 2), P (K, 2, 3), z (K, 2, 2); dt, q, r_pos, r_vel (K,); hv (K,) bool."""
    K = x.shape[0]
    xo, Po, d2 = np.empty_like(x), np.empty_like(P), np.empty(K)
    for j in range(K):
        d2[j] = _kalman(x, P, j, z, j, dt[j], q[j], hv[j], r_pos[j], r_vel[j], xo, Po, j)
    return xo, Po, d2


def _orient_row(i, k, h0, h1, lo, toward, free, cand, amax, response_s, margins, ok, worst,
                nc):
    """Rule 11's row i (of agent k) into ok and worst (K, C): the first ``nc`` candidate
    speeds whose heights h0 + V h1 (row i of (R, S)) and a stop closing on the line by
    ``toward`` of its travel stay above lo (or any, if ``free``); the least heights if
    ``margins``."""
    S = h0.shape[1]
    closing = _maximum(toward, 0.0)
    for c in range(nc):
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
        if not (h_low >= lo or free):
            ok[k, c] = False
        if margins:
            worst[k, c] = _minimum(worst[k, c], np.inf if free else h_low)


def limit_rows(ea, eb, owner, self_idx, is_target, lone, released, P, Pdot, wmax, d, d_min,
               d_max, coll_known, coll_a, coll_b, coll_owner, coll_dmin, t_last, share,
               floor):
    """``BatchController._limit_rows``: the safety filter's rows, each own edge (M,) and then
    each known other vehicle of rule 10 (of coll_known (Mc,)), as (own, rel, vel, d, lo, hi,
    d_min, d_max, travel); ``share`` and ``floor`` are SAFETY_SHARE and SAFETY_FLOOR_M, t_last
    the arc's last time (s)."""
    M = ea.shape[0]
    R = M
    for c in range(coll_known.shape[0]):
        if coll_known[c]:
            R += 1
    own = np.empty(R, dtype=np.int64)
    rel, vel = np.empty((R, 2)), np.empty((R, 2))
    dd, lo, hi = np.empty(R), np.empty(R), np.empty(R)
    dmn, dmx, travel = np.empty(R), np.empty(R), np.empty(R)
    for e in range(M):
        k = owner[e]
        mine = ea[e] == self_idx[k]
        sign = 1.0 if mine else -1.0
        other = eb[e] if mine else ea[e]
        tgt = is_target[e] or lone[other]
        v_other = math.hypot(Pdot[other, 0], Pdot[other, 1])
        sh = 1.0 if tgt else share
        fl = floor + (v_other * math.pi / wmax[k] if tgt else 0.0)
        own[e] = k
        rel[e, 0] = (P[ea[e], 0] - P[eb[e], 0]) * sign
        rel[e, 1] = (P[ea[e], 1] - P[eb[e], 1]) * sign
        vel[e, 0] = Pdot[other, 0] if tgt else 0.0
        vel[e, 1] = Pdot[other, 1] if tgt else 0.0
        dd[e] = d[e]
        lo[e] = d[e] - sh * _maximum(d[e] - d_min[e] - fl, 0.0)
        hi[e] = np.inf if released[e] else d[e] + sh * _maximum(d_max[e] - d[e] - fl, 0.0)
        dmn[e] = d_min[e]
        dmx[e] = np.inf if released[e] else d_max[e]
    i = M
    for c in range(coll_known.shape[0]):
        if not coll_known[c]:
            continue
        a, b = coll_a[c], coll_b[c]
        r0, r1 = P[a, 0] - P[b, 0], P[a, 1] - P[b, 1]
        dc = math.sqrt(r0 * r0 + r1 * r1)
        sh = 1.0 if lone[b] else share
        own[i] = coll_owner[c]
        rel[i, 0], rel[i, 1] = r0, r1
        vel[i, 0] = Pdot[b, 0] if lone[b] else 0.0
        vel[i, 1] = Pdot[b, 1] if lone[b] else 0.0
        dd[i] = dc
        lo[i] = dc - sh * _maximum(dc - coll_dmin[c] - floor, 0.0)
        hi[i] = np.inf
        dmn[i] = coll_dmin[c]
        dmx[i] = np.inf
        i += 1
    for r in range(R):
        travel[r] = math.hypot(vel[r, 0], vel[r, 1]) * t_last
    return own, rel, vel, dd, lo, hi, dmn, dmx, travel


def orientation(rows, owner, self_idx, target_idx, ea, eb, orient, P, Pdot, frac, ix, iy,
                cos_end, sin_end, mirrored, cand, amax, response_s, share, floor, clear,
                margins, nc):
    """Rule 11 whole (``BatchController._orientation_ok`` from its rows on): for each edge row
    in ``rows`` (its agent ``owner``, ends ``ea``/``eb``, side ``orient``) the line from the
    agent's target copy (P, Pdot (V, 2): moving along the arc's times frac (S,)) through the
    neighbour, the agent's heights above it for its arc (ix, iy (K, S)) and a stop along its
    heading then (cos_end, sin_end (K,)); ``share``, ``floor`` and ``clear`` are SAFETY_SHARE,
    ORIENT_FLOOR_M and CLEAR_M. Returns (K, C) the candidate speeds all an agent's rows allow,
    and (K, C) the least heights over its rows (inf if none, or without ``margins``); only
    the first ``nc`` candidates are evaluated (the others left True and inf)."""
    K, C, S = cand.shape[0], cand.shape[1], frac.shape[0]
    R = rows.shape[0]
    ok = np.ones((K, C), dtype=np.bool_)
    worst = np.full((K, C), np.inf)
    h0, h1 = np.empty((1, S)), np.empty((1, S))
    for i in range(R):
        e = rows[i]
        k = owner[e]
        me = self_idx[k]
        other = eb[e] if ea[e] == me else ea[e]
        tv = target_idx[k]
        sgn = orient[e]
        u0 = u1 = un = 0.0
        for s in range(S):
            p00 = P[tv, 0] + Pdot[tv, 0] * frac[s]
            p01 = P[tv, 1] + Pdot[tv, 1] * frac[s]
            u0 = P[other, 0] - p00
            u1 = P[other, 1] - p01
            un = _maximum(math.hypot(u0, u1), 1e-9)
            r0 = P[me, 0] - p00
            r1 = P[me, 1] - p01
            h0[0, s] = sgn * (u0 * r1 - u1 * r0) / un
            h1[0, s] = sgn * (u0 * iy[k, s] - u1 * ix[k, s]) / un
        # now: the height of the agent above the line through the present positions
        w0, w1 = P[other, 0] - P[tv, 0], P[other, 1] - P[tv, 1]
        now = sgn * (w0 * (P[me, 1] - P[tv, 1]) - w1 * (P[me, 0] - P[tv, 0])) / _maximum(
            math.hypot(w0, w1), 1e-9)
        lo = now - share * _maximum(now - floor, 0.0)
        n_x, n_y = -u1 / un, u0 / un  # the left normal of the line at the arc's end
        toward = -sgn * (cos_end[k] * n_x + sin_end[k] * n_y)
        free = not (now > 0.0) or mirrored[k]
        if not margins:  # a row no candidate brings near its floor is not evaluated
            if free:
                continue
            v_top = cand[k, 0]
            for c in range(1, C):
                v_top = _maximum(v_top, cand[k, c])
            mn, nan = np.inf, False
            for s in range(S):
                hl = h0[0, s] + v_top * _minimum(h1[0, s], 0.0)
                nan |= hl != hl
                mn = hl if hl < mn else mn
            if nan:
                mn = np.nan
            stop = v_top * response_s + v_top * v_top / (2.0 * amax[k])
            last = h0[0, S - 1] + v_top * _minimum(h1[0, S - 1], 0.0)
            if _minimum(mn, last - stop * _maximum(toward, 0.0)) >= lo + clear:
                continue
        _orient_row(0, k, h0, h1, lo, toward, free, cand, amax, response_s, margins, ok,
                    worst, nc)
    return ok, worst


def _line_rows(owner, self_idx, ea, eb, orient, released, lone, agents):
    """Rule 11's edge rows of the ``agents`` (K,) bool: those with a side (orient != 0) to a
    neighbour in the formation (not ``released``) and heard (not ``lone``)."""
    M = ea.shape[0]
    rows = np.empty(M, dtype=np.int64)
    n = 0
    for e in range(M):
        if orient[e] == 0.0 or released[e] or not agents[owner[e]]:
            continue
        me = self_idx[owner[e]]
        if lone[eb[e] if ea[e] == me else ea[e]]:
            continue
        rows[n] = e
        n += 1
    return rows[:n]


def safety_filter(own, rel, vel, frac, d, lo, hi, d_min, d_max, travel, live, ix, iy, cand,
                  cos_end, sin_end, amax, response_s, horizon_s, clear, owner, self_idx,
                  target_idx, ea, eb, orient, released, lone, P, Pdot, mirrored, share,
                  floor, in_fence, on_line, v_nom, skip, line_penalty, lower_penalty):
    """``BatchController._safety_filter`` from its arcs and fence verdicts on: the limit rows
    (own, ..., travel: ``_Rows``) and rule 11 for the agents ``live``, the candidates also
    inside the fence (in_fence, on_line (K, C)), and the fallback's ranking where none is
    safe. Returns (K,) the speed (m/s; 0 where ``skip``), whether the agent needed the
    fallback, the chosen candidate's rank, and whether the nominal speed kept every row and
    line (before the fence)."""
    K, C = cand.shape[0], cand.shape[1]
    S = frac.shape[0]
    # the nominal speed first: an agent it keeps safe (most, most of the time) takes it
    # whatever the others give, so only the rest evaluate them all (the same choice)
    ok = rows_ok(own, rel, vel, frac, d, lo, hi, travel, live, ix, iy, cand, cos_end,
                 sin_end, amax, response_s, horizon_s, clear, 1)
    ok_o, _ = orientation(_line_rows(owner, self_idx, ea, eb, orient, released, lone, live),
                          owner, self_idx, target_idx, ea, eb, orient, P, Pdot, frac, ix, iy,
                          cos_end, sin_end, mirrored, cand, amax, response_s, share, floor,
                          clear, False, 1)
    ok0 = np.empty(K, dtype=np.bool_)
    rest = np.empty(K, dtype=np.bool_)
    any_rest = False
    for k in range(K):
        ok0[k] = ok[k, 0] and ok_o[k, 0]
        rest[k] = not (ok0[k] and in_fence[k, 0])
        any_rest |= rest[k]
    if any_rest:
        live_rest = live & rest
        ok = rows_ok(own, rel, vel, frac, d, lo, hi, travel, live_rest, ix, iy, cand, cos_end,
                     sin_end, amax, response_s, horizon_s, clear, C)
        ok_o, _ = orientation(_line_rows(owner, self_idx, ea, eb, orient, released, lone,
                                         live_rest),
                              owner, self_idx, target_idx, ea, eb, orient, P, Pdot, frac, ix,
                              iy, cos_end, sin_end, mirrored, cand, amax, response_s, share,
                              floor, clear, False, C)
    need = np.zeros(K, dtype=np.bool_)
    none_ok = np.zeros(K, dtype=np.bool_)
    any_need = False
    for k in range(K):
        if not rest[k]:
            continue
        some = False
        for c in range(C):
            ok[k, c] = ok[k, c] and ok_o[k, c] and in_fence[k, c]
            some |= ok[k, c]
        none_ok[k] = not some
        need[k] = not some and live[k]
        any_need |= need[k]
    rank = np.full((K, C), np.inf)
    if any_need:
        n = 0
        for i in range(own.shape[0]):
            n += need[own[i]]
        sel = np.empty(n, dtype=np.int64)
        n = 0
        for i in range(own.shape[0]):
            if need[own[i]]:
                sel[n] = i
                n += 1
        lower, dn2 = row_check(own[sel], rel[sel], vel[sel], frac, ix, iy, cand, cos_end,
                               sin_end, amax, response_s, lo[sel], hi[sel], False, True)
        worst = np.full((K, C), np.inf)
        low_ok = np.ones((K, C), dtype=np.bool_)
        for j in range(sel.shape[0]):
            r = sel[j]
            k = own[r]
            for c in range(C):
                wm = 0.0
                for s in range(S):
                    dn = np.sqrt(_maximum(dn2[j, c, s], 0.0))
                    m = _minimum(dn - d_min[r], d_max[r] - dn)
                    wm = m if s == 0 else _minimum(wm, m)
                worst[k, c] = _minimum(worst[k, c], wm)
                low_ok[k, c] = low_ok[k, c] and lower[j, c]
        _, worst_o = orientation(_line_rows(owner, self_idx, ea, eb, orient, released, lone,
                                            need),
                                 owner, self_idx, target_idx, ea, eb, orient, P, Pdot, frac,
                                 ix, iy, cos_end, sin_end, mirrored, cand, amax, response_s,
                                 share, floor, clear, True, C)
        for k in range(K):
            for c in range(C):
                w = _minimum(worst[k, c], worst_o[k, c])
                w = w if on_line[k, c] else w - line_penalty
                rank[k, c] = w if low_ok[k, c] else w - lower_penalty
    v, rb = np.empty(K), np.empty(K)
    for k in range(K):
        if not rest[k]:
            best = 0
        elif none_ok[k]:  # np.argmax: the first NaN, else the first largest
            best = 0
            for c in range(C):
                if rank[k, c] != rank[k, c]:
                    best = c
                    break
                if rank[k, c] > rank[k, best]:
                    best = c
        else:  # the safe candidate closest to the nominal speed (np.argmin: NaN first)
            best, gap = 0, np.inf
            for c in range(C):
                dist = abs(cand[k, c] - v_nom[k]) if ok[k, c] else np.inf
                if dist != dist:
                    best = c
                    break
                if c == 0 or dist < gap:
                    best, gap = c, dist
        v[k] = 0.0 if skip[k] else cand[k, best]
        rb[k] = rank[k, best]
    return v, need, rb, ok0


def own_fix(t, x, y, vx, vy, fix_type, acc_m, now, use_now, configured, xy, v, tt,
            rejecting_since, jump_m, rejected, cause, last_step, settle_until, c, codes):
    """``OwnFix.step`` in place on its state (xy, v (K, 2), tt, ..., settle_until (K,)): this
    period's reports, stamped t (K,) s; ``now`` our clock (read only if ``use_now``); c the
    module's constants (FREEZE_S, SETTLE_S, REANCHOR_S, GATE_FLOOR_M, GATE_SIGMAS,
    DEAD_RECKON_S, ACCURACY_FACTOR, ACCURACY_FLOOR_M, ACCURACY_RELEASE), ``codes`` its integer
    ones (FIX_3D and the causes OK, GLITCH, NO_FIX, DEGRADED). Returns the hold causes (K,),
    a new array."""
    K = t.shape[0]
    out = np.empty(K, dtype=np.int8)
    for k in range(K):
        settling = False
        if use_now:
            if math.isfinite(last_step[k]) and now[k] - last_step[k] > c[0]:
                settle_until[k] = now[k] + c[1]
            last_step[k] = now[k]
            settling = now[k] < settle_until[k]
        have = math.isfinite(x[k]) and math.isfinite(y[k])
        dt = t[k] - tt[k] if math.isfinite(tt[k]) else np.inf
        vx_k, vy_k = _nan_to_num(vx[k]), _nan_to_num(vy[k])
        held_for = _minimum(_maximum(dt, 0.0), c[2])  # np.clip: NaN stays NaN
        px = xy[k, 0] + vx_k * held_for
        py = xy[k, 1] + vy_k * held_for
        acc = acc_m[k] if math.isfinite(acc_m[k]) else configured[k]
        gate = _maximum(c[3], c[4] * acc)
        d = math.hypot(x[k] - px, y[k] - py)
        fresh = not (math.isfinite(xy[k, 0]) and math.isfinite(xy[k, 1])) or dt > c[2] or \
            settling
        accept = have and (fresh or d <= gate)
        reject = have and not accept
        if accept:
            xy[k, 0], xy[k, 1] = x[k], y[k]
            rejecting_since[k] = np.nan
            jump_m[k] = 0.0
        elif reject:
            xy[k, 0], xy[k, 1] = px, py
            if rejecting_since[k] != rejecting_since[k]:
                rejecting_since[k] = t[k]
            jump_m[k] = d
            rejected[k] += 1
        if have:
            tt[k] = t[k]
            v[k, 0], v[k, 1] = vx_k, vy_k
        glitch = reject and t[k] - rejecting_since[k] > c[5]
        no_fix = fix_type[k] >= 0 and fix_type[k] < codes[0]
        limit = _maximum(c[6] * configured[k], c[7])
        held = cause[k] == codes[4]
        degraded = math.isfinite(acc_m[k]) and acc_m[k] > (c[8] * limit if held else limit)
        code = codes[2] if glitch else codes[1]
        code = codes[4] if degraded else code
        out[k] = codes[3] if no_fix else code
        cause[k] = out[k]
    return out


def validate(P, Pdot, theta, a0, self_idx, target_idx, ea, eb, owner, coll_b, codes):
    """``BatchController._validate``: (K,) each agent's reason (codes: NONE, INVALID_OWN_STATE,
    INVALID_TARGET, INVALID_NEIGHBOUR, COINCIDENT), the vertex positions and velocities (V, 2)
    with the rows that are not finite zeroed, (M,) the edge lengths (m) and (Mc,) rule 10's
    vehicles heard of (a finite row)."""
    V, K, M = P.shape[0], theta.shape[0], ea.shape[0]
    finite = np.empty(V, dtype=np.bool_)
    Pc, Pdc = np.empty((V, 2)), np.empty((V, 2))
    for i in range(V):
        finite[i] = (math.isfinite(P[i, 0]) and math.isfinite(P[i, 1])
                     and math.isfinite(Pdot[i, 0]) and math.isfinite(Pdot[i, 1]))
        for j in range(2):
            Pc[i, j] = P[i, j] if finite[i] else 0.0
            Pdc[i, j] = Pdot[i, j] if finite[i] else 0.0
    reason = np.empty(K, dtype=np.int64)
    bad_n = np.zeros(K, dtype=np.bool_)
    close = np.zeros(K, dtype=np.bool_)
    d = np.empty(M)
    for e in range(M):
        bad_n[owner[e]] |= not (finite[ea[e]] and finite[eb[e]])
        d[e] = math.hypot(Pc[ea[e], 0] - Pc[eb[e], 0], Pc[ea[e], 1] - Pc[eb[e], 1])
        close[owner[e]] |= d[e] < 1e-9
    for k in range(K):
        bad = not math.isfinite(theta[k]) or not finite[self_idx[k]]
        bad_t = not finite[target_idx[k]] or not (math.isfinite(a0[k, 0])
                                                  and math.isfinite(a0[k, 1]))
        if bad:
            reason[k] = codes[1]
        elif bad_t:
            reason[k] = codes[2]
        elif bad_n[k]:
            reason[k] = codes[3]
        elif close[k]:
            reason[k] = codes[4]
        else:
            reason[k] = codes[0]
    known = np.empty(coll_b.shape[0], dtype=np.bool_)
    for c in range(coll_b.shape[0]):
        known[c] = finite[coll_b[c]]
    return reason, Pc, Pdc, d, known


def mirrored(rows, owner, self_idx, target_idx, ea, eb, orient, P, was, floor, act, skip):
    """Rule 13 (``BatchController._mirrored``) on the restoring edge rows ``rows``: (K,) the
    agents on the mirror side of a triangle they restore and their worst such row (-1 for
    the others); ``was`` (K,) the agents crossing back already (updated in place where
    ``act``)."""
    K = self_idx.shape[0]
    best = np.full(K, np.inf)
    pick = np.full(K, -1, dtype=np.int64)
    for i in range(rows.shape[0]):
        e = rows[i]
        k = owner[e]
        me = self_idx[k]
        other = eb[e] if ea[e] == me else ea[e]
        tv = target_idx[k]
        u0, u1 = P[other, 0] - P[tv, 0], P[other, 1] - P[tv, 1]
        un = math.hypot(u0, u1)
        r0, r1 = P[me, 0] - P[tv, 0], P[me, 1] - P[tv, 1]
        h = orient[e] * (u0 * r1 - u1 * r0) / _maximum(un, 1e-9)
        limit = floor if was[k] else 0.0
        score = h if un > 1e-6 and h < limit else np.inf
        if score < best[k]:  # per agent the first lowest
            best[k] = score
            pick[k] = e
    mirror = np.empty(K, dtype=np.bool_)
    for k in range(K):
        if not math.isfinite(best[k]):  # a lowest of -inf (an overflow) picks nothing
            pick[k] = -1
        mirror[k] = pick[k] >= 0 and not skip[k]
        if act[k]:
            was[k] = mirror[k]
        if not mirror[k]:
            pick[k] = -1
    return mirror, pick


def heading(u, du, e, cos_e, recovering, act, e_bar, kh1, kh2, wmax, wacc, vmax, exit_frac,
            eps_u2):
    """Rule 4 (``BatchController._heading``) from the heading errors e (K,) rad and their
    cosines on: (K,) the speed (m/s) and turn rate (rad/s) demanded, whether in heading
    recovery (``recovering`` updated in place where ``act``), turn rate and speed saturated.
    u, du (K, 2) the commanded velocity and its rate; exit_frac RECOVERY_EXIT; eps_u the
    law's zero-u threshold, squared."""
    K = e.shape[0]
    v_nom, w = np.empty(K), np.empty(K)
    rec = np.empty(K, dtype=np.bool_)
    turn_sat, v_sat = np.empty(K, dtype=np.bool_), np.empty(K, dtype=np.bool_)
    for k in range(K):
        ek = e[k]
        rec[k] = abs(ek) >= exit_frac * e_bar[k] if recovering[k] else abs(ek) >= e_bar[k]
        if act[k]:
            recovering[k] = rec[k]
        e_in = 0.0 if rec[k] else ek
        # law.heading_demand_rate
        ux, uy, dux, duy = u[k, 0], u[k, 1], du[k, 0], du[k, 1]
        n2 = ux * ux + uy * uy
        small = 1.0 if n2 < eps_u2 else 0.0
        rate_d = _div(ux * duy - uy * dux, n2 + small * (1.0 - n2)) * (1.0 - small)
        # law.turn_rate
        eb2 = e_bar[k] * e_bar[k]
        s = _div(eb2 * e_in, eb2 - e_in * e_in)
        q = (eb2 - e_in * e_in) / eb2
        w_nom = -kh1[k] * eb2 * s - kh2[k] * (q * q) * _sign(s) * np.sqrt(abs(s)) + rate_d
        if rec[k]:
            wk = -_sign(ek) * wmax[k]
        else:
            wk = w_nom
        # the turn-rate ramp's cap (ArduPilot's heading controller's rule)
        ramp = math.isfinite(wacc[k])
        cap = np.sqrt(2.0 * (wacc[k] if ramp else 0.0) * abs(ek))
        if ramp and math.isfinite(cap):
            wk = rate_d + _clip(wk - rate_d, -cap, cap)
        ucn = math.hypot(ux, uy)
        if rec[k]:
            vk = _maximum(ucn * cos_e[k], 0.0)
        else:
            vk = _div(ucn, cos_e[k])
        turn_sat[k] = abs(wk) > wmax[k]
        w[k] = _clip(wk if math.isfinite(wk) else 0.0, -wmax[k], wmax[k])
        v_sat[k] = vk > vmax[k]
        v_nom[k] = _clip(vk if math.isfinite(vk) else 0.0, 0.0, vmax[k])
    return v_nom, w, rec, turn_sat, v_sat


def verdict(reason, unsafe, back, mirror, v, w, s_speed, turn_sat, v_sat, filtered, rec,
            codes):
    """The controller's verdict before its clocks (``BatchController._verdict``), (K,): reason
    (in place) with the safety filter's, rule 12's and rule 13's where none came before; the
    command (m/s, rad/s) zeroed for a fallback; fell back, limited, and the clocks paused
    (limited, in recovery, fallen back or mirrored). codes: Reason.NONE, NO_SAFE_SPEED,
    BEYOND_LIMITS, MIRRORED."""
    none = codes[0]
    K = reason.shape[0]
    vo, wo = np.empty(K), np.empty(K)
    fb, limited, clocks = (np.empty(K, dtype=np.bool_), np.empty(K, dtype=np.bool_),
                           np.empty(K, dtype=np.bool_))
    for k in range(K):
        r = reason[k]
        if unsafe[k] and r == none:
            r = codes[1]
        if back[k] and r == none:
            r = codes[2]
        if mirror[k] and r == none:
            r = codes[3]
        reason[k] = r
        fb[k] = r != none and r != codes[1] and r != codes[2] and r != codes[3]
        vo[k] = 0.0 if fb[k] else v[k]
        wo[k] = 0.0 if fb[k] else w[k]
        limited[k] = s_speed[k] < 1.0 or turn_sat[k] or v_sat[k] or filtered[k]
        clocks[k] = limited[k] or rec[k] or fb[k] or mirror[k]
    return vo, wo, fb, limited, clocks


def status(limited, paused, rec, reason, fb, e, codes):
    """The controller's status (``BatchController._status``) and heading error (K,; NaN for a
    fallback). codes: Status.NOMINAL, SATURATED, FUNNEL_RELAXED, HEADING_RECOVERY, FALLBACK,
    Reason.NONE."""
    K = reason.shape[0]
    st, eo = np.empty(K, dtype=np.int64), np.empty(K)
    for k in range(K):
        s = codes[1] if limited[k] else codes[0]
        if paused[k] and s < codes[2]:
            s = codes[2]
        if rec[k]:
            s = codes[3]
        if reason[k] != codes[5]:
            s = codes[4]
        st[k] = s
        eo[k] = np.nan if fb[k] else e[k]
    return st, eo


def _clip(x, lo, hi):
    """``np.clip`` of a float: NaN stays NaN, x kept where it equals a bound."""
    if x != x:
        return x
    x = lo if x < lo else x
    return hi if x > hi else x


def feedforward(P, Pdot, ea, eb, d_star, xu, xo, gain_k, beta, self_idx, target_idx, owner,
                released, d, vcap, step_cap, alpha, dt, u_prev, du_rate, act):
    """Rule 3 from the funnel on (``law.edge_state``'s errors, ``law.virtual_input``,
    ``BatchController._feedforward`` and ``_command_rate``): the edges' transformed errors at
    beta (M,), the law's u, the command u_cmd (K, 2) m/s within the speed cap vcap (K,) and the
    step cap step_cap (1/s) times the largest edge error, its scale toward the speed cap (K,),
    the agents with an edge outside the funnel's domain (K,) and the command's low-passed rate
    (K, 2) m/s^2 (alpha = dt / (RATE_FILTER_S + dt)); u_prev and du_rate (K, 2) updated in
    place for the agents ``act``."""
    M, K, V = ea.shape[0], self_idx.shape[0], P.shape[0]
    summed = np.zeros(2 * V)
    fx, fy = np.empty(M), np.empty(M)
    out = np.zeros(K, dtype=np.bool_)
    e_max = np.zeros(K)
    for e in range(M):
        px = P[ea[e], 0] - P[eb[e], 0]
        py = P[ea[e], 1] - P[eb[e], 1]
        d2 = px * px + py * py
        eta = d2 - d_star[e] * d_star[e]
        xi = _div(eta, beta[e])
        A = xo[e] * xu[e]
        den = (xo[e] - xi) * (xu[e] + xi)
        s1 = _div(A * (A + xi * xi), den * den)
        sigma = _div(A * xi, den)  # law.sigma_of_xi: (xo xu) xi / ((xo - xi)(xu + xi))
        zeta = _div(s1, beta[e])
        if not (xi > -xu[e] and xi < xo[e]) and not released[e]:
            out[owner[e]] = True
        gain = gain_k[e] * zeta * sigma
        fx[e], fy[e] = gain * px, gain * py
        err = 0.0 if released[e] else abs(d[e] - d_star[e])
        e_max[owner[e]] = _maximum(e_max[owner[e]], err)
    for e in range(M):  # np.bincount's order: every edge's end a, then every edge's end b
        summed[2 * ea[e]] += fx[e]
        summed[2 * ea[e] + 1] += fy[e]
    for e in range(M):
        summed[2 * eb[e]] += -fx[e]
        summed[2 * eb[e] + 1] += -fy[e]
    u_cmd, du, s_speed = np.empty((K, 2)), np.empty((K, 2)), np.empty(K)
    for k in range(K):
        v00, v01 = Pdot[target_idx[k], 0], Pdot[target_idx[k], 1]
        me = self_idx[k]
        g0 = (v00 - summed[2 * me]) - v00
        g1 = (v01 - summed[2 * me + 1]) - v01
        gn = math.hypot(g0, g1)
        # _max_scale: the largest s >= 0 with |v0 + s g| <= vcap
        A = g0 * g0 + g1 * g1
        B = 2.0 * (v00 * g0 + v01 * g1)
        C = v00 * v00 + v01 * v01 - vcap[k] * vcap[k]
        disc = B * B - 4.0 * A * C
        sk = _div(-B + np.sqrt(_maximum(disc, 0.0)), 2.0 * A) if A > 0 else np.inf
        s_speed[k] = 0.0 if C > 0 else _maximum(sk, 0.0)
        s_step = _div(step_cap * e_max[k], gn) if gn > 0 else 1.0
        sc = _clip(_minimum(_minimum(s_speed[k], s_step), 1.0), 0.0, 1.0)
        sc = sc if math.isfinite(sc) else 0.0
        u_cmd[k, 0] = v00 + sc * (g0 if math.isfinite(g0) else 0.0)
        u_cmd[k, 1] = v01 + sc * (g1 if math.isfinite(g1) else 0.0)
        # _command_rate
        r0 = _div(u_cmd[k, 0] - u_prev[k, 0], dt)
        r1 = _div(u_cmd[k, 1] - u_prev[k, 1], dt)
        fresh = math.isfinite(r0) and math.isfinite(r1)
        du[k, 0] = du_rate[k, 0] + alpha * (r0 - du_rate[k, 0]) if fresh else 0.0
        du[k, 1] = du_rate[k, 1] + alpha * (r1 - du_rate[k, 1]) if fresh else 0.0
        ok = act[k] and math.isfinite(u_cmd[k, 0]) and math.isfinite(u_cmd[k, 1])
        for a in range(2):
            u_prev[k, a] = u_cmd[k, a] if ok else np.nan
            du_rate[k, a] = du[k, a] if ok else 0.0
    return u_cmd, s_speed, out, du


def funnel_near(d, d_star, beta, xi_under, xi_over, initialised, ok, released, owner, K,
                guard):
    """Rule 1's guard (``BatchController._managed_funnel``): (M,) the initialised edges of the
    agents ``ok`` (K,) whose error at beta (M,) reached ``guard`` (FUNNEL_GUARD) of a bound,
    not released, and (K,) their count per agent."""
    M = d.shape[0]
    near = np.zeros(M, dtype=np.bool_)
    count = np.zeros(K, dtype=np.int64)
    for e in range(M):
        if not (initialised[e] and ok[owner[e]] and not released[e]):
            continue
        near[e] = _at_guard(d[e], d_star[e], beta[e], xi_under[e], xi_over[e], guard)
        count[owner[e]] += near[e]
    return near, count


def advance_clocks(d, d_star, beta_next, xi_under, xi_over, tau, limited, released, act, owner,
                   relaxed_s, dt, guard):
    """Rule 1's clocks (``BatchController._advance_clocks``): each edge's tau (M,) advances by
    dt unless its agent's command was ``limited`` (K,) or its next sample (at beta_next (M,))
    nears the guard; in place, the active agents' only; (K,) the agents paused, whose
    ``relaxed_s`` grows by dt (in place, where ``act``)."""
    M, K = d.shape[0], act.shape[0]
    paused = np.zeros(K, dtype=np.bool_)
    for e in range(M):
        tight = _at_guard(d[e], d_star[e], beta_next[e], xi_under[e], xi_over[e], guard)
        pause = limited[owner[e]] or (tight and not released[e])
        if not (pause or not act[owner[e]]):
            tau[e] = tau[e] + dt
        paused[owner[e]] |= pause
    for k in range(K):
        if paused[k] and act[k]:
            relaxed_s[k] = relaxed_s[k] + dt
        else:
            relaxed_s[k] = relaxed_s[k] + 0.0
    return paused


def track_policy(n, left, t, now_t, owner, stale_after, coll_only, is_target, own_fix, K,
                 coast_after, codes):
    """The onboard core's loss/staleness policy (``BatchCore._policy``: ``policy.track_states``,
    ``hold_causes``, ``coasting``) for T tracks with n (T,) measurements, newest at t (T,) s,
    at their owners' clocks now_t (T,) s: (T,) TrackState, (K,) hold cause (the own fix's
    included), (T,) age s, (T,) coasted. codes: FRESH, NEVER_SEEN, STALE, LEFT, HOLD_NONE,
    HOLD_NEVER_SEEN, HOLD_TARGET_LOST, HOLD_OWN_FIX, the own fix's OK."""
    fresh, never_seen, stale, gone = codes[0], codes[1], codes[2], codes[3]
    T = n.shape[0]
    states = np.empty(T, dtype=np.int8)
    age = np.empty(T)
    coast = np.empty(T, dtype=np.bool_)
    never = np.zeros(K, dtype=np.bool_)
    lost = np.zeros(K, dtype=np.bool_)
    for j in range(T):
        a = now_t[j] - t[j]
        age[j] = a
        st = fresh
        if a > stale_after[j]:
            st = stale
        if left[j]:
            st = gone
        if not n[j] > 0:
            st = never_seen
        states[j] = st
        unheard = st in (stale, gone)
        coast[j] = (unheard or (st == fresh and a > coast_after)) and not is_target[j]
        if not coll_only[j]:  # tracked only to be avoided: never a cause to hold
            never[owner[j]] |= st == never_seen
            lost[owner[j]] |= unheard and is_target[j]
    hold = np.empty(K, dtype=np.int8)
    for k in range(K):
        cause = codes[6] if lost[k] else codes[4]
        cause = codes[5] if never[k] else cause
        hold[k] = codes[7] if cause == codes[4] and own_fix[k] != codes[8] else cause
    return states, hold, age, coast


def gate(hold, now, go_at, link_ok, own_age, has_age, phase, own_fix, departed, track_vertex,
         V, ea, eb, stale_s, codes):
    """Who the onboard core's controller commands (``BatchCore._gate``): (K,) the hold cause
    with the start time's, the own state fresh (own_age (K,) s at most stale_s, where
    ``has_age``), running, active, held, giving way; (M,) the edges released by a departed
    track's vertex. codes: HOLD_NONE, HOLD_START_TIME, HOLD_FENCE_TARGET, HOLD_OWN_FIX, the own
    fix's GLITCH, Phase.RUNNING."""
    K = hold.shape[0]
    out = np.empty(K, dtype=np.int8)
    fresh, running, active = (np.empty(K, dtype=np.bool_), np.empty(K, dtype=np.bool_),
                              np.empty(K, dtype=np.bool_))
    held, give_way = np.empty(K, dtype=np.bool_), np.empty(K, dtype=np.bool_)
    for k in range(K):
        h = codes[1] if hold[k] == codes[0] and now[k] < go_at[k] else hold[k]
        out[k] = h
        fresh[k] = link_ok[k] and (own_age[k] <= stale_s if has_age else True)
        running[k] = phase[k] == codes[5] and fresh[k]
        active[k] = running[k] and h == codes[0]
        held[k] = running[k] and not active[k]
        give_way[k] = held[k] and (h == codes[2] or (h == codes[3] and own_fix[k] == codes[4]))
    gone = np.zeros(V, dtype=np.bool_)
    for j in range(track_vertex.shape[0]):
        gone[track_vertex[j]] = departed[j]
    M = ea.shape[0]
    released = np.empty(M, dtype=np.bool_)
    for e in range(M):
        released[e] = gone[ea[e]] or gone[eb[e]]
    return out, fresh, running, active, held, give_way, released


def setpoints(v_c, w_c, status_c, reason_c, e_c, active, held, fresh, hv, hw, z, copter, layer,
              max_climb, gain, phase, stale_status, stale_reason, codes):
    """What the onboard core sends and reports (``BatchCore._setpoints``), (K,): v m/s, w
    rad/s (the controller's where ``active``, else the hold's hv, hw), vz m/s up (copters:
    gain (1/s) times the height to the layer, within max_climb), streamed, status, reason and
    e_theta rad (the stale command's where ``held``). codes: Phase.STARTING, Phase.RUNNING."""
    K = v_c.shape[0]
    v, w, vz, e_theta = np.empty(K), np.empty(K), np.empty(K), np.empty(K)
    stream = np.empty(K, dtype=np.bool_)
    status, reason = np.empty(K, dtype=np.int64), np.empty(K, dtype=np.int64)
    for k in range(K):
        climb = _clip(gain * (layer[k] - z[k]), -max_climb[k], max_climb[k]) if copter[k] \
            else 0.0
        stream[k] = (phase[k] == codes[0] or phase[k] == codes[1]) and fresh[k]
        v[k] = v_c[k] if active[k] else hv[k]
        w[k] = w_c[k] if active[k] else hw[k]
        vz[k] = climb if stream[k] and math.isfinite(climb) else 0.0
        status[k] = stale_status if held[k] else status_c[k]
        reason[k] = stale_reason if held[k] else reason_c[k]
        e_theta[k] = e_c[k] if active[k] else np.nan
    return v, w, vz, stream, status, reason, e_theta


def vertices(self_idx, track_vertex, V, own_xy, own_v, own_t, now, carry, max_s, pos, vel,
             coasting):
    """The onboard core's vertex arrays (``BatchCore._vertices`` from the estimates on): (V, 2)
    positions, each agent's own (own_xy (K, 2) m, carried with own_v (K, 2) m/s from own_t to
    now (K,) s, at most max_s, where ``carry``: ``OwnFix.at``) and each track's (pos (T, 2)),
    (V, 2) velocities (vel (T, 2); zero at the agents' own rows), (V,) the tracks coasted."""
    P, Pd = np.empty((V, 2)), np.zeros((V, 2))
    lone = np.zeros(V, dtype=np.bool_)
    for k in range(self_idx.shape[0]):
        r = self_idx[k]
        if carry:
            dt = now[k] - own_t[k] if math.isfinite(own_t[k]) else 0.0
            dt = _minimum(_maximum(dt, 0.0), max_s)
            for a in range(2):
                P[r, a] = own_xy[k, a] + own_v[k, a] * dt
        else:
            for a in range(2):
                P[r, a] = own_xy[k, a]
    for j in range(track_vertex.shape[0]):
        r = track_vertex[j]
        for a in range(2):
            P[r, a] = pos[j, a]
            Pd[r, a] = vel[j, a]
        lone[r] = coasting[j]
    return P, Pd, lone


def observe(k, t, offsets, has_offsets, std, has_std, r_floor, r_pos, formation, left,
            departed):
    """The onboard core's messages (``BatchCore._observe`` but the tracks' updates and the
    intents): (J,) their stamps less their sources' clock offsets (T,) s where
    ``has_offsets``, their rounds (a track's r-th message of this step is in round r) and the
    number of rounds; in place, per track: heard (``left`` False), the newest reported
    accuracy (std (J,) m, where finite and ``has_std``) as r_pos, at least r_floor (T,), and
    ``departed`` as the newest message's ``formation`` says."""
    J = k.shape[0]
    tt = np.empty(J)
    rank = np.empty(J, dtype=np.int64)
    count = np.zeros(r_floor.shape[0], dtype=np.int64)
    rounds = 0
    for j in range(J):
        kj = k[j]
        tt[j] = t[j] - offsets[kj] if has_offsets else t[j]
        left[kj] = False
        rank[j] = count[kj]
        count[kj] += 1
        rounds = max(rounds, count[kj])
        if has_std and math.isfinite(std[j]):
            r_pos[kj] = _maximum(std[j], r_floor[kj])
        departed[kj] = not formation[j]
    return tt, rank, rounds


def flight_cycle(phase, action, copter, landed, armed, guided, failed, pilot, z, layer, tol,
                 engage_left, tries, codes):
    """The onboard core's flight cycle (``BatchCore._flight_cycle``: ``phase.on_action``, then
    ``phase.on_vehicle``, the engage retries): (K,) the next phase, the vehicle request, the
    agents started, the engages left to retry (tries in all). A copter is at its layer within
    tol of it (z, layer (K,) m). codes: Phase IDLE, STARTING, RUNNING, HOLDING, STOPPED,
    PREEMPTED, TAKING_OFF, LANDING, RETURNING; Action START, HOLD, STOP, LAND, RTL; Request
    NONE, ENGAGE, HOLD, STOP, TAKEOFF, LAND, RTL."""
    idle, starting, running, holding, stopped = codes[0], codes[1], codes[2], codes[3], codes[4]
    preempted, taking_off, landing, returning = codes[5], codes[6], codes[7], codes[8]
    a_start, a_hold, a_stop, a_land, a_rtl = codes[9], codes[10], codes[11], codes[12], codes[13]
    r_none, r_engage, r_hold, r_stop = codes[14], codes[15], codes[16], codes[17]
    r_takeoff, r_land, r_rtl = codes[18], codes[19], codes[20]
    K = phase.shape[0]
    out, req_out = np.empty(K, dtype=np.int8), np.empty(K, dtype=np.int8)
    reset, left = np.empty(K, dtype=np.bool_), np.empty(K, dtype=np.int8)
    for k in range(K):
        # the operator's action
        flying = copter[k] and not landed[k]
        ground_copter = copter[k] and not flying
        nxt, req, act = phase[k], r_none, action[k]
        if act == a_start:
            nxt = taking_off if ground_copter else starting
            req = r_takeoff if ground_copter else r_engage
        elif act == a_hold:
            nxt, req = holding, r_hold
        elif act == a_stop:
            nxt = holding if flying else stopped
            req = r_hold if flying else r_stop
        elif act == a_land:
            nxt = landing if flying else stopped
            req = r_land if flying else r_stop
        elif act == a_rtl:
            nxt, req = returning, r_rtl
        reset[k] = act == a_start
        # the autopilot's report
        settled = req == r_none
        retry = engage_left[k] > 0
        ag = armed[k] and guided[k]
        is_starting = nxt == starting
        n = running if is_starting and ag else nxt
        if nxt == running and not ag:
            n = preempted
        if is_starting and failed[k] and not retry:
            n = idle
        vreq = r_engage if is_starting and failed[k] and retry else 0
        tk = nxt == taking_off and settled
        if tk and armed[k] and z[k] >= layer[k] - tol and not failed[k]:
            n, vreq = starting, r_engage
        if tk and failed[k]:
            n = idle
        if tk and not failed[k] and (not armed[k] or pilot[k]):
            n = preempted
        down = nxt in (landing, returning) and settled
        if down and not failed[k] and landed[k] and not armed[k]:
            n = stopped
        if down and not failed[k] and pilot[k]:
            n = preempted
        if down and failed[k]:
            n = idle
        if nxt == holding and settled and pilot[k]:
            n = preempted
        out[k] = n
        # each new engage may be retried tries - 1 times
        again = is_starting and failed[k] and retry and vreq == r_engage
        fresh = (not settled and is_starting) or (vreq == r_engage and not again)
        left[k] = tries - 1 if fresh else engage_left[k] - (1 if again else 0)
        req_out[k] = req if req != r_none else vreq
    return out, req_out, reset, left


def own_heading(h, own_age, now, head, head_t, head_w, gap_s, stale_s):
    """``BatchCore._own_now``: the own headings h (K,) rad reported own_age (K,) s before now
    (K,) s, carried to now with the turn rate of the last two reports (head, head_t, head_w
    (K,) updated in place; reports gap_s or more apart give no rate), at most stale_s ahead."""
    K = h.shape[0]
    out = np.empty(K)
    for k in range(K):
        age = own_age[k] if math.isfinite(own_age[k]) else 0.0
        t_rep = now[k] - age
        new = math.isfinite(h[k]) and t_rep > head_t[k] + 1e-9
        gap = t_rep - head_t[k]
        w = _div(wrap_pi(h[k] - head[k]), gap) if gap < gap_s else 0.0
        if new:
            head_w[k] = w if math.isfinite(w) else 0.0
            head[k] = h[k]
            head_t[k] = t_rep
        out[k] = h[k] + head_w[k] * _clip(age, 0.0, stale_s)
    return out


def _append_one(k, t, z, j, hv, x, P, o, head, n, last_t, last_x, last_P, ht, hz, hhv, hx,
                hcov):
    """Measurement j of (t, z, hv) and its posterior, row o of (x, P), into track k's ring
    (its next slot, the oldest once full) and as its newest posterior."""
    L = ht.shape[1]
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
            hx[k, slot, a, m] = x[o, a, m]
            last_x[k, a, m] = x[o, a, m]
        for m in range(3):
            hcov[k, slot, a, m] = P[o, a, m]
            last_P[k, a, m] = P[o, a, m]


def append(idx, t, z, hv, x, P, head, n, last_t, last_x, last_P, ht, hz, hhv, hx, hcov):
    """``Tracks._append`` in place: the measurements (J,) t, z, hv with their posteriors
    x, P into tracks ``idx`` (unique)."""
    for j in range(idx.shape[0]):
        _append_one(idx[j], t, z, j, hv, x, P, j, head, n, last_t, last_x, last_P, ht, hz, hhv,
                    hx, hcov)


def _start_one(k, t, z, j, hv, r_pos, r_vel, init_vel_std, xs, Ps, head, n, streak, last_t,
               last_x, last_P, ht, hz, hhv, hx, hcov):
    """``Tracks._start`` for measurement j into track k (``estimation.initial_state``); xs, Ps
    are scratch (1, 2, 2) and (1, 2, 3)."""
    vstd = r_vel[k] if hv[j] else init_vel_std[k]
    for a in range(2):
        xs[0, a, 0] = z[j, a, 0]
        xs[0, a, 1] = z[j, a, 1] if hv[j] else 0.0
        Ps[0, a, 0] = r_pos[k] * r_pos[k]
        Ps[0, a, 1] = 0.0
        Ps[0, a, 2] = vstd * vstd
    n[k] = 0
    head[k] = 0
    streak[k] = 0
    _append_one(k, t, z, j, hv, xs, Ps, 0, head, n, last_t, last_x, last_P, ht, hz, hhv, hx,
                hcov)


def add(idx, t, z, hv, q, r_pos, r_vel, init_vel_std, gate_pos, gate_pos_vel, max_rejects,
        head, n, streak, accepted, rejected, restarts, last_t, last_x, last_P, ht, hz, hhv, hx,
        hcov):
    """``Tracks.add`` in place for the measurements that start a track or come in time order
    (J,; tracks ``idx`` unique; z's velocity already zeroed where not ``hv``): finite or
    rejected, gated, restarted after ``max_rejects`` rejections in a row. Returns (J,) bool:
    the late ones, left for the caller's replay."""
    J = idx.shape[0]
    late = np.zeros(J, dtype=np.bool_)
    xs, Ps = np.empty((1, 2, 2)), np.empty((1, 2, 3))
    for j in range(J):
        k = idx[j]
        finite = math.isfinite(t[j])
        for a in range(2):
            for m in range(2):
                finite = finite and math.isfinite(z[j, a, m])
        if not finite:
            rejected[k] += 1
            continue
        if n[k] == 0:
            _start_one(k, t, z, j, hv, r_pos, r_vel, init_vel_std, xs, Ps, head, n, streak,
                       last_t, last_x, last_P, ht, hz, hhv, hx, hcov)
            accepted[k] += 1
            continue
        if t[j] < last_t[k]:
            late[j] = True
            continue
        dt = _maximum(t[j] - last_t[k], 0.0)
        d2 = _kalman(last_x, last_P, k, z, j, dt, q[k], hv[j], r_pos[k], r_vel[k], xs, Ps, 0)
        if d2 <= (gate_pos_vel if hv[j] else gate_pos):
            _append_one(k, t, z, j, hv, xs, Ps, 0, head, n, last_t, last_x, last_P, ht, hz,
                        hhv, hx, hcov)
            accepted[k] += 1
            streak[k] = 0
            continue
        rejected[k] += 1
        streak[k] += 1
        if streak[k] > max_rejects:
            restarts[k] += 1
            _start_one(k, t, z, j, hv, r_pos, r_vel, init_vel_std, xs, Ps, head, n, streak,
                       last_t, last_x, last_P, ht, hz, hhv, hx, hcov)
    return late


_SIG_ROW_CHECK = ("Tuple((b1[:, ::1], f8[:, :, ::1]))(i8[::1], f8[:, ::1], f8[:, ::1], f8[::1], "
                  "f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8, f8[::1], "
                  "f8[::1], b1, b1)")
_SIG_ROWS_OK = ("b1[:, ::1](i8[::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[::1], "
                "f8[::1], b1[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], "
                "f8[::1], f8, f8, f8, i8)")
_SIG_ESTIMATE = ("Tuple((f8[:, ::1], f8[:, ::1], f8[::1]))(f8[::1], f8[::1], f8[:, :, ::1], "
                 "f8[:, :, ::1], f8[::1], i8[::1])")
_SIG_FILTER_STEP = ("Tuple((f8[:, :, ::1], f8[:, :, ::1], f8[::1]))(f8[:, :, ::1], f8[:, :, ::1], "
                    "f8[::1], f8[::1], f8[:, :, ::1], b1[::1], f8[::1], f8[::1])")
_SIG_ADD = ("b1[::1](i8[::1], f8[::1], f8[:, :, ::1], b1[::1], f8[::1], f8[::1], f8[::1], "
            "f8[::1], f8, f8, i8, i8[::1], i8[::1], i8[::1], i8[::1], i8[::1], i8[::1], f8[::1], "
            "f8[:, :, ::1], f8[:, :, ::1], f8[:, ::1], f8[:, :, :, ::1], b1[:, ::1], "
            "f8[:, :, :, ::1], f8[:, :, :, ::1])")
_SIG_ORIENTATION = ("Tuple((b1[:, ::1], f8[:, ::1]))(i8[::1], i8[::1], i8[::1], i8[::1], "
                    "i8[::1], i8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[:, ::1], "
                    "f8[:, ::1], f8[::1], f8[::1], b1[::1], f8[:, ::1], f8[::1], f8, f8, f8, f8, "
                    "b1, i8)")
_SIG_LIMIT_ROWS = ("Tuple((i8[::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[::1], "
                   "f8[::1], f8[::1]))(i8[::1], i8[::1], i8[::1], i8[::1], b1[::1], b1[::1], "
                   "b1[::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[::1], "
                   "b1[::1], i8[::1], i8[::1], i8[::1], f8[::1], f8, f8, f8)")
_SIG_SAFETY_FILTER = ("Tuple((f8[::1], b1[::1], f8[::1], b1[::1]))(i8[::1], f8[:, ::1], "
                      "f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], "
                      "f8[::1], b1[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], "
                      "f8[::1], f8, f8, f8, i8[::1], i8[::1], i8[::1], i8[::1], i8[::1], "
                      "f8[::1], b1[::1], b1[::1], f8[:, ::1], f8[:, ::1], b1[::1], f8, f8, "
                      "b1[:, ::1], b1[:, ::1], f8[::1], b1[::1], f8, f8)")
_SIG_OWN_FIX = ("i1[::1](f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], i8[::1], f8[::1], f8[::1], "
                "b1, f8[::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], i8[::1], "
                "i1[::1], f8[::1], f8[::1], f8[::1], i8[::1])")
_SIG_VALIDATE = ("Tuple((i8[::1], f8[:, ::1], f8[:, ::1], f8[::1], b1[::1]))(f8[:, ::1], "
                 "f8[:, ::1], f8[::1], f8[:, ::1], i8[::1], i8[::1], i8[::1], i8[::1], i8[::1], "
                 "i8[::1], i8[::1])")
_SIG_MIRRORED = ("Tuple((b1[::1], i8[::1]))(i8[::1], i8[::1], i8[::1], i8[::1], i8[::1], "
                 "i8[::1], f8[::1], f8[:, ::1], b1[::1], f8, b1[::1], b1[::1])")
_SIG_HEADING = ("Tuple((f8[::1], f8[::1], b1[::1], b1[::1], b1[::1]))(f8[:, ::1], f8[:, ::1], "
                "f8[::1], f8[::1], b1[::1], b1[::1], f8[::1], f8[::1], f8[::1], f8[::1], "
                "f8[::1], f8[::1], f8, f8)")
_SIG_FEEDFORWARD = ("Tuple((f8[:, ::1], f8[::1], b1[::1], f8[:, ::1]))(f8[:, ::1], f8[:, ::1], "
                    "i8[::1], i8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], i8[::1], "
                    "i8[::1], i8[::1], b1[::1], f8[::1], f8[::1], f8, f8, f8, f8[:, ::1], "
                    "f8[:, ::1], b1[::1])")
_SIG_FUNNEL_NEAR = ("Tuple((b1[::1], i8[::1]))(f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], "
                    "b1[::1], b1[::1], b1[::1], i8[::1], i8, f8)")
_SIG_ADVANCE_CLOCKS = ("b1[::1](f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], b1[::1], "
                       "b1[::1], b1[::1], i8[::1], f8[::1], f8, f8)")
_SIG_TRACK_POLICY = ("Tuple((i1[::1], i1[::1], f8[::1], b1[::1]))(i8[::1], b1[::1], f8[::1], "
                     "f8[::1], i8[::1], f8[::1], b1[::1], b1[::1], i1[::1], i8, f8, i8[::1])")
_SIG_GATE = ("Tuple((i1[::1], b1[::1], b1[::1], b1[::1], b1[::1], b1[::1], b1[::1]))(i1[::1], "
             "f8[::1], f8[::1], b1[::1], f8[::1], b1, i1[::1], i1[::1], b1[::1], i8[::1], i8, "
             "i8[::1], i8[::1], f8, i8[::1])")
_SIG_SETPOINTS = ("Tuple((f8[::1], f8[::1], f8[::1], b1[::1], i8[::1], i8[::1], f8[::1]))("
                  "f8[::1], f8[::1], i8[::1], i8[::1], f8[::1], b1[::1], b1[::1], b1[::1], "
                  "f8[::1], f8[::1], f8[::1], b1[::1], f8[::1], f8[::1], f8, i1[::1], i8, i8, "
                  "i8[::1])")
_SIG_VERDICT = ("Tuple((f8[::1], f8[::1], b1[::1], b1[::1], b1[::1]))(i8[::1], b1[::1], b1[::1], "
                "b1[::1], f8[::1], f8[::1], f8[::1], b1[::1], b1[::1], b1[::1], b1[::1], "
                "i8[::1])")
_SIG_STATUS = ("Tuple((i8[::1], f8[::1]))(b1[::1], b1[::1], b1[::1], i8[::1], b1[::1], f8[::1], "
               "i8[::1])")
_SIG_VERTICES = ("Tuple((f8[:, ::1], f8[:, ::1], b1[::1]))(i8[::1], i8[::1], i8, f8[:, ::1], "
                 "f8[:, ::1], f8[::1], f8[::1], b1, f8, f8[:, ::1], f8[:, ::1], b1[::1])")
_SIG_OBSERVE = ("Tuple((f8[::1], i8[::1], i8))(i8[::1], f8[::1], f8[::1], b1, f8[::1], b1, "
                "f8[::1], f8[::1], b1[::1], b1[::1], b1[::1])")
_SIG_FLIGHT_CYCLE = ("Tuple((i1[::1], i1[::1], b1[::1], i1[::1]))(i1[::1], i8[::1], b1[::1], "
                     "b1[::1], b1[::1], b1[::1], b1[::1], b1[::1], f8[::1], f8[::1], f8, "
                     "i1[::1], i8, i8[::1])")
_SIG_OWN_HEADING = ("f8[::1](f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8, f8)")
_SIG_APPEND = ("void(i8[::1], f8[::1], f8[:, :, ::1], b1[::1], f8[:, :, ::1], f8[:, :, ::1], "
               "i8[::1], i8[::1], f8[::1], f8[:, :, ::1], f8[:, :, ::1], f8[:, ::1], "
               "f8[:, :, :, ::1], b1[:, ::1], f8[:, :, :, ::1], f8[:, :, :, ::1])")

MODULE = compiled.CompiledModule(
    "core", {"limit_rows": (limit_rows, _SIG_LIMIT_ROWS),
             "row_check": (row_check, _SIG_ROW_CHECK),
             "rows_ok": (rows_ok, _SIG_ROWS_OK),
             "orientation": (orientation, _SIG_ORIENTATION),
             "safety_filter": (safety_filter, _SIG_SAFETY_FILTER),
             "own_fix": (own_fix, _SIG_OWN_FIX),
             "validate": (validate, _SIG_VALIDATE),
             "mirrored": (mirrored, _SIG_MIRRORED),
             "heading": (heading, _SIG_HEADING),
             "feedforward": (feedforward, _SIG_FEEDFORWARD),
             "funnel_near": (funnel_near, _SIG_FUNNEL_NEAR),
             "advance_clocks": (advance_clocks, _SIG_ADVANCE_CLOCKS),
             "verdict": (verdict, _SIG_VERDICT),
             "status": (status, _SIG_STATUS),
             "track_policy": (track_policy, _SIG_TRACK_POLICY),
             "gate": (gate, _SIG_GATE),
             "setpoints": (setpoints, _SIG_SETPOINTS),
             "own_heading": (own_heading, _SIG_OWN_HEADING),
             "vertices": (vertices, _SIG_VERTICES),
             "observe": (observe, _SIG_OBSERVE),
             "flight_cycle": (flight_cycle, _SIG_FLIGHT_CYCLE),
             "estimate": (estimate, _SIG_ESTIMATE),
             "filter_step": (filter_step, _SIG_FILTER_STEP),
             "append": (append, _SIG_APPEND),
             "add": (add, _SIG_ADD)},
    helpers=(_maximum, _minimum, _clip, _div, _sign, _nan_to_num, _at_guard, wrap_pi, _row,
             _orient_row, _kalman, _append_one, _start_one, _line_rows, row_check, rows_ok,
             orientation),
    sources=(__file__, geometry.__file__),
    # the per-row and per-measurement helpers, called in the batch's innermost loops
    inline=(_row, _orient_row, _kalman, _append_one))

_state: dict[str, object] = {}


def _wanted() -> bool:
    return os.environ.get("SWARM_KERNELS", "auto") != "numpy" and MODULE.available()


def will_build() -> bool:
    """True when the first ``get()`` here compiles the module (about 25 s, once per version)."""
    return "k" not in _state and _wanted() and MODULE.needs_build()


def get():
    """The compiled kernels (a module with the functions above), or None: the numpy path
    (``SWARM_KERNELS=numpy``; no module built and numba not installed; or it cannot be built
    nor loaded here, which is logged: the numpy path computes the same)."""
    if "k" not in _state:
        _state["k"] = None
        if _wanted():
            try:
                _state["k"] = MODULE.load()
            except Exception as exc:  # a cache folder not writable, a broken module, ...
                log.warning("the compiled kernels cannot be used here (%s): numpy computes the "
                            "same, slower", exc)
    return _state["k"]


def use(compiled_kernels: bool) -> None:
    """Choose the path for this process from now on (tests compare the two)."""
    _state["k"] = MODULE.load() if compiled_kernels else None


if __name__ == "__main__":
    print(MODULE.build())
