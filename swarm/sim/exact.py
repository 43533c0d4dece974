"""The exact simulator: the paper's continuous closed loop, integrated to tight tolerances.

Unicycles plus the closed-form target; every edge is checked against its hard limits and the
funnel at every integration step; logged at ``log_rate_hz``; returns a ``SimResult``. The law is
``swarm.core.law``; nothing here re-implements an equation. Two integrators (``[sim]
integrator``): ``dop853``, SciPy's DOP853 algorithm compiled with numba around the law's own
pointwise equations (``swarm.sim.exact_kernel``, needs the ``fast`` extra), and ``lsoda``,
SciPy's LSODA on the numpy law; ``auto`` (the default) takes dop853 when numba is installed.
"""

from __future__ import annotations

import numpy as np

from swarm.core import law
from swarm.core.geometry import edge_lengths, wrap_angle
from swarm.errors import ConfigError
from swarm.scenario import ScenarioModel
from swarm.sim import exact_kernel
from swarm.sim.result import Checks, SimResult, Trajectory, check_duration, funnel_margin

# heading tolerance of the exact integrator (rad): the fixed-time term |sigma_e|^(1/2) is not
# Lipschitz at e = 0, so a tighter heading tolerance only makes the step size chatter (h ~
# sqrt(tol)/k_h2) without changing any observable; 1e-4 rad = 0.006 deg.
HEADING_ATOL_RAD = 1e-4
# the accepted steps an exact run may take: the Section VI run takes 168 a second (8383 in 50 s,
# docs/law.md), so 20000 a second is 120 times that; a stiffer loop (k_h2 = 1e6: by the
# chattering above a step of ~1e-8 s, a 10 s run was still silent after 300 s) stops with a
# message. The total bounds the steps' memory (128 B each at N = 5) and the run's time.
STEPS_PER_S = 20_000
MAX_STEPS = 1_000_000


def cannot_start(model: ScenarioModel) -> str | None:
    """Why the published law cannot start from this scenario (its Assumptions, Theorem 1's
    initial heading bound), or None. Integrating it anyway is nonsense, and slow: a heading
    error beyond the bound is a singular barrier, and the headings settle on e = +-pi (driving
    backwards), where the wrapped error jumps (seen: a random N = 4 scenario, 2.5 s per 0.3 s)."""
    from swarm import check

    reasons = [r for r in check.run_checks(model, "exact").reasons
               if "(Assumption" in r or "(Theorem 1)" in r]
    if not reasons:
        return None
    return ("outside the published law's assumptions: " + "; ".join(reasons)
            + "; --mode deployed runs the deployed controller from here")


def evaluate_samples(model: ScenarioModel, t: np.ndarray, p: np.ndarray,
                     theta: np.ndarray) -> law.LawOutput:
    """The exact law at T instants in one vectorised call: (T, N, 2) positions, (T, N) headings."""
    T, n = theta.shape
    V = n + 1
    ep, hp = law.tile(model.edge_params, model.heading_params, T, V)
    P = np.concatenate([p, model.target.position(t)[:, None, :]], axis=1).reshape(T * V, 2)
    v0 = model.target.velocity(t)
    a0 = model.target.acceleration(t)
    Pdot = np.zeros((T, V, 2))
    Pdot[:, n] = v0
    agents = (np.arange(T)[:, None] * V + np.arange(n)[None, :]).ravel()
    t_edge = np.repeat(t, model.edges.shape[0])
    t_agent = np.repeat(np.arange(T), n)
    return law.evaluate(P, Pdot.reshape(T * V, 2), theta.ravel(), agents, ep, hp, t_edge,
                        v0[t_agent], a0[t_agent])


class _ExactClosedLoop:
    """dy/dt of the closed loop for y = [p (2N), theta (N)], batched over K states at once.

    The batched form evaluates the law once for K states; it gives the right-hand side (K = 1)
    and a forward-difference Jacobian in a single vectorised call (K = 3N + 1), which keeps the
    stiff solver's Jacobian cheap.
    """

    def __init__(self, model: ScenarioModel) -> None:
        self.model = model
        n = model.n
        self.n = n
        self._tiles = {k: law.tile(model.edge_params, model.heading_params, k, n + 1)
                       for k in (1, 3 * n + 1)}
        self.nfev = 0

    def batch(self, t: float, Y: np.ndarray) -> np.ndarray:
        K = Y.shape[0]
        n = self.n
        ep, hp = self._tiles[K]
        p0, v0, a0 = self.model.target.state(t)
        P = np.empty((K, n + 1, 2))
        P[:, :n] = Y[:, : 2 * n].reshape(K, n, 2)
        P[:, n] = p0
        Pdot = np.zeros((K, n + 1, 2))
        Pdot[:, n] = v0
        agents = (np.arange(K)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
        out = law.evaluate(P.reshape(-1, 2), Pdot.reshape(-1, 2), Y[:, 2 * n:].ravel(), agents,
                           ep, hp, t, v0, a0)
        self.nfev += K
        return np.concatenate([out.pdot.reshape(K, 2 * n), out.w.reshape(K, n)], axis=1)

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        return self.batch(t, y[None, :])[0]

    def jac(self, t: float, y: np.ndarray) -> np.ndarray:
        m = y.size
        h = 1e-7 * np.maximum(np.abs(y), 1.0)
        Y = np.repeat(y[None, :], m + 1, axis=0)
        Y[1:] += np.diag(h)
        F = self.batch(t, Y)
        return ((F[1:] - F[0]) / h[:, None]).T


def simulate_exact(model: ScenarioModel, duration: float | None = None,
                   integrator: str | None = None) -> SimResult:
    """Integrate the published closed loop (unicycles + target), checking each step.

    ``integrator`` overrides the scenario's ``[sim] integrator``: "auto", "dop853" or "lsoda".
    """
    sc = model.scenario.sim
    what = "sim.duration" if duration is None else "--duration"
    duration = sc.duration_s if duration is None else duration
    check_duration(duration, sc.log_rate_hz, model.n, len(model.names), what)
    name = resolve_integrator(sc.integrator if integrator is None else integrator)
    run = _run_dop853 if name == "dop853" else _run_lsoda
    return run(model, duration)


def step_budget(duration: float) -> int:
    """The accepted steps an exact run of ``duration`` s may take."""
    return int(min(MAX_STEPS, STEPS_PER_S * max(duration, 1.0)))


def _too_many_steps(steps: int, t: float) -> str:
    return (f"the integrator took {steps} steps by t = {t:.4f} s ({STEPS_PER_S} a second at "
            f"most, {MAX_STEPS} in all): the closed loop is too stiff at these gains to "
            "integrate (its step is about 0.01/k_h2 s); lower control.heading_gains, or run "
            "--mode deployed")


def resolve_integrator(name: str) -> str:
    """The integrator that ``name`` ("auto", "dop853", "lsoda") runs here; a clear error for
    dop853 without numba."""
    if name == "auto":
        return "dop853" if exact_kernel.available() else "lsoda"
    if name == "dop853" and not exact_kernel.available():
        raise ConfigError("sim.integrator", "dop853 is compiled with numba, which is not "
                          "installed: pip install 'swarm-enclose[fast]', or integrator = "
                          "\"lsoda\"")
    if name not in ("dop853", "lsoda"):
        raise ConfigError("sim.integrator", f"expected auto, dop853 or lsoda, got {name!r}")
    return name


def _start(model: ScenarioModel) -> tuple[np.ndarray, np.ndarray]:
    """The initial state y0 = [p (2N) m, theta (N) rad] and its absolute tolerances."""
    sc, n = model.scenario.sim, model.n
    y0 = np.concatenate([model.p_init.ravel(), model.theta_init])
    atol = np.concatenate([np.full(2 * n, sc.atol), np.full(n, HEADING_ATOL_RAD)])
    return y0, atol


def _log_times(model: ScenarioModel, duration: float) -> np.ndarray:
    return np.arange(0.0, duration + 1e-9, 1.0 / model.scenario.sim.log_rate_hz)


def _run_dop853(model: ScenarioModel, duration: float) -> SimResult:
    """The compiled DOP853: every accepted step comes back, then all are checked at once."""
    sc = model.scenario.sim
    y0, atol = _start(model)
    log_t = _log_times(model, duration)
    _, integrate = exact_kernel.kernels()
    status, ts, ys, log_y, n_log, nfev = integrate(
        0.0, y0, float(duration), float(sc.rtol), atol, log_t, step_budget(duration),
        *exact_kernel.pack(model.edge_params, model.heading_params, model.target))
    checks = Checks()
    completed, message = True, ""
    t_left = _check_states(model, checks, ts, ys)
    if status == exact_kernel.LEFT_DOMAIN and t_left is None:
        t_left = float(ts[-1])  # the kernel's own domain test, at the step it stopped on
    if t_left is not None:
        completed = False
        message = f"the law left its domain at t = {t_left:.4f} s"
        n_log = min(n_log, max(1, int(np.searchsorted(log_t, t_left, side="left"))))
    elif status == exact_kernel.STEP_TOO_SMALL:
        completed = False
        message = f"integrator failed at t = {ts[-1]:.4f} s: the step size became too small"
    elif status == exact_kernel.TOO_MANY_STEPS:
        completed = False
        message = _too_many_steps(ts.size - 1, float(ts[-1]))
    traj = _exact_trajectory(model, log_t[:n_log], log_y[:n_log])
    return _result(model, traj, checks, completed, message, "DOP853", int(nfev))


def _run_lsoda(model: ScenarioModel, duration: float) -> SimResult:
    """LSODA on the numpy law, steps checked in chunks as they come."""
    from scipy.integrate import LSODA  # 0.4-0.7 s to import: only on this path

    sc = model.scenario.sim
    y0, atol = _start(model)
    loop = _ExactClosedLoop(model)
    solver = LSODA(loop.rhs, 0.0, y0, duration, rtol=sc.rtol, atol=atol, jac=loop.jac)
    log_t = _log_times(model, duration)
    log_y = np.empty((log_t.size, y0.size))
    log_y[0] = y0
    k_log = 1
    checks = Checks()
    # steps are checked in vectorised chunks; a chunk that leaves the domain ends the run there
    buf_t: list[float] = [0.0]
    buf_y: list[np.ndarray] = [y0]
    completed, message = True, ""
    budget, steps = step_budget(duration), 0
    while solver.status == "running":
        msg = solver.step()
        steps += 1
        if solver.status == "failed":
            completed, message = False, f"integrator failed at t = {solver.t:.4f} s: {msg}"
            break
        buf_t.append(solver.t)
        buf_y.append(solver.y.copy())
        k_end = int(np.searchsorted(log_t, solver.t, side="right"))
        if k_end > k_log:
            dense = solver.dense_output()
            log_y[k_log:k_end] = dense(log_t[k_log:k_end]).T
            k_log = k_end
        out_of_steps = steps >= budget and solver.status == "running"
        if len(buf_t) >= 128 or solver.status != "running" or out_of_steps:
            t_left = _check_states(model, checks, np.array(buf_t), np.array(buf_y))
            buf_t, buf_y = [], []
            if t_left is not None:
                completed = False
                message = f"the law left its domain at t = {t_left:.4f} s"
                k_log = max(1, int(np.searchsorted(log_t, t_left, side="left")))
                break
        if out_of_steps:
            completed, message = False, _too_many_steps(steps, solver.t)
            break
    if buf_t and completed:
        _check_states(model, checks, np.array(buf_t), np.array(buf_y))
    log_t, log_y = log_t[:k_log], log_y[:k_log]
    traj = _exact_trajectory(model, log_t, log_y)
    return _result(model, traj, checks, completed, message, "LSODA", loop.nfev)


def _result(model: ScenarioModel, traj: Trajectory, checks: Checks, completed: bool,
            message: str, integrator: str, nfev: int) -> SimResult:
    sc = model.scenario.sim
    return SimResult("exact", model, traj, checks, completed, message,
                     {"integrator": integrator, "integrator_steps": checks.steps - 1,
                      "rhs_evaluations": nfev, "rtol": sc.rtol, "atol_m": sc.atol,
                      "atol_heading_rad": HEADING_ATOL_RAD})


def _check_states(model: ScenarioModel, checks: Checks, t: np.ndarray,
                  y: np.ndarray) -> float | None:
    """Record hard-limit and funnel checks for states y (K, 3N) at times t (K,).

    Returns the first time the law's domain was left, or None.
    """
    n = model.n
    p = y[:, : 2 * n].reshape(-1, n, 2)
    P = np.concatenate([p, model.target.position(t).reshape(-1, 1, 2)], axis=1)
    d = edge_lengths(P, model.edges[:, 0], model.edges[:, 1])
    fm = funnel_margin(model, t, d)
    # in exact mode the law's domain is the funnel: stop counting at the first step outside it
    outside = np.flatnonzero(np.any(~(fm > 0.0), axis=1))
    k = outside[0] + 1 if outside.size else t.size
    checks.update(t[:k], d[:k], fm[:k], model.d_min, model.d_max, model.names)
    return float(t[outside[0]]) if outside.size else None


def _exact_trajectory(model: ScenarioModel, t: np.ndarray, y: np.ndarray) -> Trajectory:
    n = model.n
    p = y[:, : 2 * n].reshape(-1, n, 2)
    theta = y[:, 2 * n:]
    out = evaluate_samples(model, t, p, theta)
    T = t.size
    P = np.concatenate([p, model.target.position(t)[:, None, :]], axis=1)
    return Trajectory(t=t, p=p, theta=wrap_angle(theta), p0=model.target.position(t),
                      v0=model.target.velocity(t), v=out.v.reshape(T, n), w=out.w.reshape(T, n),
                      d=edge_lengths(P, model.edges[:, 0], model.edges[:, 1]),
                      e_theta=out.e_theta.reshape(T, n))
