"""The compiled exact path (swarm.sim.exact_kernel) against the numpy law and SciPy's DOP853."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from swarm.errors import ConfigError
from swarm.sim import exact, exact_kernel
from tests.conftest import PAPER, ROOT


@pytest.fixture(scope="module")
def kernels():
    return exact_kernel.kernels()


def _args(m):
    return exact_kernel.pack(m.edge_params, m.heading_params, m.target)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), t=st.floats(0.0, 60.0))
def test_closed_loop_equals_the_numpy_law(paper_model, kernels, seed, t):
    m = paper_model
    closed_loop, _ = kernels
    rng = np.random.default_rng(seed)
    # states near the start (inside the law's domain), headings anywhere
    y = np.concatenate([(m.p_init + rng.normal(0, 0.05, m.p_init.shape)).ravel(),
                        rng.uniform(-np.pi, np.pi, m.n)])
    out = np.empty_like(y)
    ew, aw = exact_kernel.scratch(m.edges.shape[0], m.n)
    inside = closed_loop(t, y, out, *_args(m), ew, aw)
    want = exact._ExactClosedLoop(m).rhs(t, y)
    np.testing.assert_allclose(out, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    p = np.vstack([y[: 2 * m.n].reshape(m.n, 2), m.target.position(t)])
    from swarm.core import law

    assert inside == bool(law.edge_state(p, m.edge_params, t).in_domain.all())


def test_integrate_follows_scipys_dop853_step_for_step(paper_model, kernels):
    """The stiff start (0.3 s): SciPy's accepted steps, and its dense output at the log times.

    Not bit for bit: numpy's and libm's sin/cos/atan2 differ in the last bit, which the initial
    step's difference quotient lifts to ~1e-10 s in the step times; the logged states, at fixed
    times, agree to 1e-12 of their range.
    """
    m = paper_model
    _, integrate = kernels
    y0, atol = exact._start(m)
    rtol, t_end = 1e-9, 0.3
    log_t = np.arange(0.0, t_end + 1e-9, 0.01)
    status, ts, ys, log_y, n_log, _ = integrate(0.0, y0, t_end, rtol, atol, log_t, 10**6, *_args(m))
    ref = solve_ivp(exact._ExactClosedLoop(m).rhs, (0.0, t_end), y0, method="DOP853",
                    rtol=rtol, atol=atol, dense_output=True)
    assert status == exact_kernel.FINISHED
    assert ts.size == ref.t.size
    assert np.abs(ts - ref.t).max() < 1e-8
    assert n_log == log_t.size
    scale = np.abs(ref.y).max(axis=1)
    assert np.all(np.abs(log_y - ref.sol(log_t).T) <= 1e-12 * scale)
    assert np.all(np.abs(ys[-1] - ref.y[:, -1]) <= 1e-12 * scale)


def test_both_integrators_give_the_same_run(paper_model):
    """LSODA on the numpy law and the compiled DOP853, 4 s at the default tolerances."""
    a = exact.simulate_exact(paper_model, 4.0, integrator="lsoda")
    b = exact.simulate_exact(paper_model, 4.0, integrator="dop853")
    assert a.completed and b.completed
    assert (a.extras["integrator"], b.extras["integrator"]) == ("LSODA", "DOP853")
    np.testing.assert_array_equal(a.traj.t, b.traj.t)
    assert np.abs(a.traj.p - b.traj.p).max() < 1e-6
    assert np.abs(a.traj.e_theta - b.traj.e_theta).max() < 1e-4
    assert a.checks.hard_violations == b.checks.hard_violations == 0
    assert a.checks.funnel_violations == b.checks.funnel_violations == 0


@pytest.mark.parametrize("integrator", ["dop853", "lsoda"])
def test_a_start_outside_the_laws_domain_ends_the_run_there(paper_model, integrator):
    far = paper_model.target.p_init + 3.0 * (paper_model.p_init - paper_model.target.p_init)
    m = dataclasses.replace(paper_model, p_init=far)
    res = exact.simulate_exact(m, 1.0, integrator=integrator)
    assert not res.completed
    assert res.message == "the law left its domain at t = 0.0000 s"
    assert res.traj.t.size == 1


@pytest.mark.parametrize("integrator", ["dop853", "lsoda"])
def test_a_loop_too_stiff_to_integrate_stops_at_the_step_budget(paper_model, integrator,
                                                               monkeypatch):
    """k_h2 = 1e6 makes the step ~1e-8 s: the run once went on for hours, saying nothing."""
    assert exact.step_budget(50.0) == 1_000_000 and exact.step_budget(0.1) == 20_000
    monkeypatch.setattr(exact, "MAX_STEPS", 2000)
    hp = dataclasses.replace(paper_model.heading_params,
                             kh2=np.full_like(paper_model.heading_params.kh2, 1e6))
    res = exact.simulate_exact(dataclasses.replace(paper_model, heading_params=hp), 10.0,
                               integrator=integrator)
    assert not res.completed
    assert res.message.startswith("the integrator took 2000 steps by t = 0.00")
    assert "too stiff at these gains" in res.message
    assert res.checks.steps == 2001 and res.checks.hard_violations == 0


def test_an_unknown_integrator_is_a_config_error():
    with pytest.raises(ConfigError, match="expected auto, dop853 or lsoda"):
        exact.resolve_integrator("rk4")


def test_the_built_module_runs_without_numba_or_scipy(paper_model):
    """What makes the whole process fast: neither numba nor scipy.integrate is imported."""
    exact_kernel.build()
    code = ("import sys; from swarm.config import load_scenario; from swarm.scenario import build; "
            "from swarm.sim.exact import simulate_exact; "
            f"r = simulate_exact(build(load_scenario({str(PAPER)!r})), 2.0); "
            "print(r.extras['integrator'], r.completed, "
            "sorted(m for m in ('numba', 'scipy.integrate') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    assert out == ["DOP853", "True", "[]"]


def test_the_just_in_time_fallback_computes_the_same(paper_model, kernels):
    """Where pycc cannot build, numba jits the same function: the same numbers."""
    aot_closed_loop, _ = kernels
    jit_closed_loop, _ = exact_kernel._jit()
    m = paper_model
    y = np.concatenate([m.p_init.ravel(), m.theta_init])
    a, b = np.empty_like(y), np.empty_like(y)
    ew, aw = exact_kernel.scratch(m.edges.shape[0], m.n)
    assert aot_closed_loop(0.3, y, a, *_args(m), ew, aw)
    assert jit_closed_loop(0.3, y, b, *_args(m), ew, aw)
    np.testing.assert_array_equal(a, b)


def test_without_numba_or_a_built_module_auto_is_lsoda_and_dop853_says_what_to_install(tmp_path):
    code = ("import sys; sys.modules['numba'] = None; "
            "from swarm.errors import ConfigError; from swarm.sim import exact; "
            "print(exact.resolve_integrator('auto')); "
            "exact.resolve_integrator('dop853')")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=60, env={**os.environ, "SWARM_NUMBA_CACHE": str(tmp_path)})
    assert r.stdout.split() == ["lsoda"]
    assert "pip install 'swarm-enclose[fast]'" in r.stderr and "ConfigError" in r.stderr
