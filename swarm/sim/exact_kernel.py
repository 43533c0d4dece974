"""The exact simulator's compiled path: the closed loop's right-hand side and DOP853, in numba.

The right-hand side calls the law's own pointwise equations (``swarm.core.law``,
``geometry.wrap_pi``, ``motion.axis_state``), compiled here through numba's
``register_jitable``; the loop around them only gathers the vertices of each edge and sums the
edge terms per agent, in the order ``law.evaluate`` sums them. The integrator is SciPy's DOP853
(``solve_ivp(method="DOP853")``) step for step: the same tableau, initial step, error norm,
step-size control and dense output, so both give the same trajectory to rounding
(tests/unit/test_exact_kernel.py checks both against SciPy and ``law.evaluate``).

numba is optional (``pip install 'swarm-enclose[fast]'``). The first use compiles an extension
module ahead of time (numba's pycc, about 20 s, needs a C compiler) into a cache folder keyed by
the sources it is compiled from and numpy's version; later processes import that module without
importing numba (numba's own start-up and cache loading cost 0.5-0.7 s, more than the whole
integration). Where pycc or the compiler is missing, numba compiles the same functions just in
time, cached on disk. ``python -m swarm.sim.exact_kernel`` builds the module (``make setup``
does).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm import compiled
from swarm.core import geometry, law, motion
from swarm.sim import dop853_tableau as tab

# status codes of integrate()
FINISHED, LEFT_DOMAIN, STEP_TOO_SMALL, TOO_MANY_STEPS = 0, 1, 2, 3

_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0  # scipy.integrate._ivp.rk
_ERROR_EXPONENT = -1.0 / 8.0  # DOP853: error estimator of order 7
_N_STAGES = tab.N_STAGES
_A = np.ascontiguousarray(tab.A)
_B = np.ascontiguousarray(tab.B)
_C = np.ascontiguousarray(tab.C)
_E3 = np.ascontiguousarray(tab.E3)
_E5 = np.ascontiguousarray(tab.E5)
_D = np.ascontiguousarray(tab.D)


_PURE = (law.performance, law.sigma_of_xi, law.dsigma_dxi, law.d2sigma_dxi2,
         law.transformed_errors, law.input_gain, law.input_gain_rate, law.heading_demand,
         law.heading_demand_rate, law.forward_speed, law.sigma_heading, law.turn_rate,
         geometry.wrap_pi, motion.axis_state)
# signatures of the ahead-of-time module (the types numba infers for the jitted functions)
_SIG_CLOSED_LOOP = ("b1(f8, f8[::1], f8[::1], i8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], "
                    "f8[:, ::1], f8[:, ::1])")
_SIG_INTEGRATE = ("Tuple((i8, f8[::1], f8[:, ::1], f8[:, ::1], i8, i8))(f8, f8[::1], f8, f8, "
                  "f8[::1], f8[::1], i8, i8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1])")


def _rms(x):
    return np.sqrt(np.sum(x * x) / x.size)


EDGE_ROWS, AGENT_ROWS = 12, 8  # the closed loop's scratch rows per edge and per agent


def scratch(n_edges, n_agents):
    """The closed loop's scratch arrays (ew, aw) for n_edges edges and n_agents agents."""
    return np.empty((EDGE_ROWS, n_edges)), np.empty((AGENT_ROWS, n_agents))


def _scatter(aw, row, ends, n, gx, gy):
    """aw[row], aw[row + 1] = sum over edges of +(gx, gy) at end a, -(gx, gy) at end b, for
    the agents (index < n): per edge term, in the order law._scatter sums them."""
    aw[row:row + 2, :] = 0.0
    for e in range(ends.shape[1]):
        if ends[0, e] < n:
            aw[row, ends[0, e]] += gx[e]
            aw[row + 1, ends[0, e]] += gy[e]
    for e in range(ends.shape[1]):
        if ends[1, e] < n:
            aw[row, ends[1, e]] += -gx[e]
            aw[row + 1, ends[1, e]] += -gy[e]


def _closed_loop(t, y, out, ends, ep, hp, tg, ew, aw):
    """dy/dt of y = [p (2N), theta (N)] into ``out``; True while every edge is in the law's domain.

    ends (2, M) int vertex indices (N is the target); ep (7, M) rows d*, xi_under, xi_over, k,
    beta0, beta_inf, gamma; hp (3, N) rows e_bar, k_h1, k_h2; tg (5, 2) the target's p_init,
    offset, amplitude, omega, phase per axis; ew, aw scratch (``scratch``).
    """
    n = hp.shape[1]
    m = ends.shape[1]
    p0x, v0x, a0x = motion.axis_state(t, tg[0, 0], tg[1, 0], tg[2, 0], tg[3, 0], tg[4, 0])
    p0y, v0y, a0y = motion.axis_state(t, tg[0, 1], tg[1, 1], tg[2, 1], tg[3, 1], tg[4, 1])
    inside = True
    for e in range(m):
        a, b = ends[0, e], ends[1, e]
        px = (y[2 * a] if a < n else p0x) - (y[2 * b] if b < n else p0x)
        py = (y[2 * a + 1] if a < n else p0y) - (y[2 * b + 1] if b < n else p0y)
        beta, beta_dot = law.performance(t, ep[4, e], ep[5, e], ep[6, e])
        _, _, xi, sig, s1, s2, zeta = law.transformed_errors(px, py, ep[0, e], ep[1, e],
                                                             ep[2, e], beta)
        if not (xi > -ep[1, e] and xi < ep[2, e]):
            inside = False
        ew[0, e], ew[1, e], ew[2, e], ew[3, e], ew[4, e] = px, py, xi, sig, s1
        ew[5, e], ew[6, e], ew[7, e], ew[8, e] = s2, zeta, beta, beta_dot
        ew[9, e] = law.input_gain(ep[3, e], zeta, sig)
        ew[10, e], ew[11, e] = ew[9, e] * px, ew[9, e] * py
    _scatter(aw, 0, ends, n, ew[10], ew[11])  # sum_j g (p_i - p_j)
    for i in range(n):
        ux, uy = v0x - aw[0, i], v0y - aw[1, i]
        th = y[2 * n + i]
        err = geometry.wrap_pi(th - law.heading_demand(ux, uy))
        v = law.forward_speed(ux, uy, err)
        aw[0, i], aw[1, i], aw[2, i] = ux, uy, err
        aw[3, i], aw[4, i] = v * np.cos(th), v * np.sin(th)
    for e in range(m):
        a, b = ends[0, e], ends[1, e]
        vx = (aw[3, a] if a < n else v0x) - (aw[3, b] if b < n else v0x)
        vy = (aw[4, a] if a < n else v0y) - (aw[4, b] if b < n else v0y)
        px, py, g = ew[0, e], ew[1, e], ew[9, e]
        c1 = law.input_gain_rate(px, py, vx, vy, ew[2, e], ew[3, e], ew[4, e], ew[5, e],
                                 ew[6, e], ew[7, e], ew[8, e], ep[3, e])
        ew[0, e], ew[1, e] = c1 * px + g * vx, c1 * py + g * vy  # d/dt (g p_ab)
    _scatter(aw, 5, ends, n, ew[0], ew[1])
    for i in range(n):
        dux, duy = a0x - aw[5, i], a0y - aw[6, i]
        rate = law.heading_demand_rate(aw[0, i], aw[1, i], dux, duy)
        out[2 * i] = aw[3, i]
        out[2 * i + 1] = aw[4, i]
        out[2 * n + i] = law.turn_rate(aw[2, i], rate, hp[0, i], hp[1, i], hp[2, i])
    return inside


def _stages(first, last, t, h, y, K, stage, ends, ep, hp, tg, ew, aw):
    """DOP853's stages first..last-1 into K from y over the step h (SciPy's rk_step)."""
    for s in range(first, last):
        stage[:] = y
        for j in range(s):
            stage += (_A[s, j] * h) * K[j]
        _closed_loop(t + _C[s] * h, stage, K[s], ends, ep, hp, tg, ew, aw)


def _integrate(t0, y0, t_end, rtol, atol, log_t, max_steps, ends, ep, hp, tg):
    """DOP853 (SciPy's algorithm) on the closed loop from t0 to t_end (s), at most max_steps
    accepted steps (then TOO_MANY_STEPS).

    Returns (status, the times of every accepted state (S,), those states (S, 3N), the states
    at log_t (L, 3N) of which the first n_log are filled, n_log, right-hand side evaluations).
    """
    m = y0.size
    ew, aw = scratch(ends.shape[1], hp.shape[1])
    K = np.empty((16, m))
    cap = 4096
    ts = np.empty(cap)
    ys = np.empty((cap, m))
    log_y = np.empty((log_t.size, m))
    y = y0.copy()
    f = np.empty(m)
    _closed_loop(t0, y, f, ends, ep, hp, tg, ew, aw)
    nfev = 1
    t = t0
    ts[0] = t
    ys[0] = y
    count = 1
    log_y[0] = y
    n_log = 1
    # the initial step (scipy.integrate._ivp.common.select_initial_step, order 7)
    scale = atol + np.abs(y) * rtol
    d0, d1 = _rms(y / scale), _rms(f / scale)
    h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    h0 = min(h0, abs(t_end - t0))
    y1 = y + h0 * f
    f1 = np.empty(m)
    _closed_loop(t0 + h0, y1, f1, ends, ep, hp, tg, ew, aw)
    nfev += 1
    d2 = _rms((f1 - f) / scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 8.0)
    h_abs = min(100.0 * h0, h1, abs(t_end - t0))
    y_new = np.empty(m)
    f_new = np.empty(m)
    stage = np.empty(m)
    err5, err3, acc = np.empty(m), np.empty(m), np.empty(m)  # reused: no allocation per step
    F = np.empty((7, m))
    status = FINISHED
    while t < t_end:
        if count > max_steps:
            status = TOO_MANY_STEPS
            break
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        h_abs = max(h_abs, min_step)
        rejected = False
        while True:
            if h_abs < min_step:
                status = STEP_TOO_SMALL
                break
            t_new = min(t + h_abs, t_end)
            h = t_new - t
            h_abs = abs(h)
            K[0] = f
            _stages(1, _N_STAGES, t, h, y, K, stage, ends, ep, hp, tg, ew, aw)
            y_new[:] = y
            for j in range(_N_STAGES):
                y_new += (h * _B[j]) * K[j]
            inside = _closed_loop(t_new, y_new, f_new, ends, ep, hp, tg, ew, aw)
            nfev += _N_STAGES
            K[_N_STAGES] = f_new
            scale = atol + np.maximum(np.abs(y), np.abs(y_new)) * rtol
            err5[:] = 0.0
            err3[:] = 0.0
            for j in range(_N_STAGES + 1):
                err5 += _E5[j] * K[j]
                err3 += _E3[j] * K[j]
            e5 = np.sum((err5 / scale) ** 2)
            e3 = np.sum((err3 / scale) ** 2)
            if e5 == 0.0 and e3 == 0.0:
                error = 0.0
            else:
                error = abs(h) * e5 / np.sqrt((e5 + 0.01 * e3) * m)
            if error < 1.0:
                factor = _MAX_FACTOR if error == 0.0 else min(
                    _MAX_FACTOR, _SAFETY * error ** _ERROR_EXPONENT)
                if rejected:
                    factor = min(1.0, factor)
                h_abs *= factor
                break
            # a NaN error (a stage outside the law's domain) shrinks the step the most
            factor = _SAFETY * error ** _ERROR_EXPONENT if np.isfinite(error) else 0.0
            h_abs *= max(_MIN_FACTOR, factor)
            rejected = True
        if status != FINISHED:
            break
        k_end = np.searchsorted(log_t, t_new, side="right")
        if k_end > n_log:
            # DOP853's dense output: three more stages, then the interpolant's F
            _stages(_N_STAGES + 1, 16, t, h, y, K, stage, ends, ep, hp, tg, ew, aw)
            nfev += 3
            dy = y_new - y
            F[0] = dy
            F[1] = h * K[0] - dy
            F[2] = 2.0 * dy - h * (f_new + K[0])
            for r in range(4):
                F[3 + r] = 0.0
                for j in range(16):
                    F[3 + r] += _D[r, j] * K[j]
                F[3 + r] *= h
            for q in range(n_log, k_end):
                x = (log_t[q] - t) / h
                acc[:] = 0.0
                for i in range(7):
                    acc += F[6 - i]
                    acc *= x if i % 2 == 0 else 1.0 - x
                log_y[q] = acc + y
            n_log = k_end
        t = t_new
        y[:] = y_new
        f[:] = f_new
        if count == cap:
            cap *= 2
            ts2 = np.empty(cap)
            ys2 = np.empty((cap, m))
            ts2[:count] = ts[:count]
            ys2[:count] = ys[:count]
            ts, ys = ts2, ys2
        ts[count] = t
        ys[count] = y
        count += 1
        if not inside:
            status = LEFT_DOMAIN
            break
    return status, ts[:count].copy(), ys[:count].copy(), log_y, n_log, nfev


def pack(ep: law.EdgeParams, hp: law.HeadingParams, target: motion.TargetMotion) -> tuple:
    """The kernel's array arguments (ends, ep, hp, tg) of ``_closed_loop`` from the law's
    parameters and the target's motion."""
    ends = np.ascontiguousarray(np.stack([ep.a, ep.b]), dtype=np.int64)
    edges = np.ascontiguousarray(np.stack([ep.d_star, ep.xi_under, ep.xi_over, ep.k, ep.beta0,
                                           ep.beta_inf, ep.gamma]), dtype=float)
    agents = np.ascontiguousarray(np.stack([hp.e_bar, hp.kh1, hp.kh2]), dtype=float)
    tg = np.ascontiguousarray(np.stack([target.p_init, target.offset, target.amplitude,
                                        target.omega, target.phase]), dtype=float)
    return ends, edges, agents, tg


_MODULE = compiled.CompiledModule(
    "exact", {"closed_loop": (_closed_loop, _SIG_CLOSED_LOOP),
              "integrate": (_integrate, _SIG_INTEGRATE)},
    helpers=(*_PURE, _rms, _scatter, _closed_loop, _stages, scratch),
    sources=tuple(m.__file__ for m in (law, geometry, motion, tab)) + (__file__,))


def available() -> bool:
    """True when the compiled exact path can run: built already, or numba is installed."""
    return _MODULE.available()


def needs_build() -> bool:
    """True when the first use here will compile (no module built for these sources yet)."""
    return _MODULE.needs_build()


def cache_dir() -> Path:
    """Where the module is built (``swarm.compiled.cache_root()``, per source version)."""
    return _MODULE.cache_dir()


def build() -> Path:
    """Compile the ahead-of-time module unless it is built; its path."""
    return _MODULE.build()


def _jit() -> tuple:
    """The same functions compiled just in time."""
    j = _MODULE.jit()
    return j.closed_loop, j.integrate


def kernels() -> tuple:
    """(closed_loop, integrate): the built module's, building it on first use, else jitted."""
    mod = _MODULE.load()
    return mod.closed_loop, mod.integrate


if __name__ == "__main__":
    print(build())
