"""The start check of swarm sitl: how many vehicles this machine holds in real time."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarm.config import load_scenario
from swarm.core import kernels
from swarm.field import capacity
from swarm.scenario import build
from tests.conftest import ROOT

MODEL = build(load_scenario(ROOT / "configs" / "paper-field.toml"))


def test_the_reference_machine_holds_eight_warns_of_ten_and_refuses_nineteen():
    if not kernels.MODULE.available():
        pytest.skip("no numba: the compiled path's figures do not apply")
    kernels.use(True)  # the compiled path's figures (the dev install's)
    try:
        _reference_machine_verdicts()
    finally:
        kernels._state.clear()


def test_on_the_numpy_path_the_reference_machine_holds_seven_and_refuses_sixteen():
    kernels.use(False)  # a field install's (no numba): its own figures, 0.20 cores a vehicle
    try:
        ref = capacity.reference()[1]
        assert capacity.check(MODEL, 7, cores=2, step_s=ref) == ("ok", "")
        assert capacity.check(MODEL, 15, cores=2, step_s=ref)[0] == "tight"
        assert capacity.check(MODEL, 16, cores=2, step_s=ref)[0] == "over"
    finally:
        kernels._state.clear()


def _reference_machine_verdicts():
    ref = capacity.reference()[1]  # the machine the costs were measured on: 0.16 cores a vehicle
    assert capacity.check(MODEL, 5, cores=2, step_s=ref) == ("ok", "")
    assert capacity.check(MODEL, 8, cores=2, step_s=ref) == ("ok", "")
    verdict, why = capacity.check(MODEL, 10, cores=2, step_s=ref)
    assert verdict == "tight" and "holds about 9" in why and "run late" in why
    assert capacity.check(MODEL, 18, cores=2, step_s=ref)[0] == "tight"
    verdict, why = capacity.check(MODEL, 19, cores=2, step_s=ref)
    assert verdict == "over" and "--allow-late" in why
    # a machine twice as slow for the moment (seen in CI) still runs the five
    assert capacity.check(MODEL, 5, cores=2, step_s=2 * ref)[0] != "over"


@given(st.integers(1, 64), st.integers(1, 64), st.floats(1e-4, 1e-2))
def test_more_vehicles_or_a_slower_step_never_fit_better(n, cores, step):
    order = ["ok", "tight", "over"]
    v = order.index(capacity.check(MODEL, n, cores, step)[0])
    assert order.index(capacity.check(MODEL, n + 1, cores, step)[0]) >= v
    assert order.index(capacity.check(MODEL, n, cores, 2 * step)[0]) >= v
    assert order.index(capacity.check(MODEL, n, cores + 1, step)[0]) <= v


def test_the_calibration_times_this_scenario_step():
    assert 1e-5 < capacity.calibrate(MODEL) < 0.05


def test_sitl_refuses_at_start_a_swarm_this_machine_cannot_hold(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from bench_sitl import circle_config
    finally:
        sys.path.pop(0)
    # beyond OVER x the cores even at a mock's cost alone, however fast the control step
    n = math.ceil(capacity.OVER * (os.cpu_count() or 1) / capacity.MOCK_CORES) + 1
    cfg = tmp_path / "big.toml"
    cfg.write_text(circle_config(n))
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "swarm", "sitl", str(cfg), "--duration", "5",
                        "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert f"{n} vehicles need about" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()  # nothing started, nothing written


def test_host_steal_is_the_hypervisors_share_of_the_machines_time():
    assert capacity.steal_share([0] * 8, [10, 0, 5, 60, 5, 0, 0, 20]) == 0.2
    assert math.isnan(capacity.steal_share([], [1] * 8))
    assert math.isnan(capacity.steal_share([0] * 8, [0] * 8))
    t = capacity.cpu_times()
    assert t == [] or (len(t) == 8 and all(x >= 0 for x in t))


def test_cgroup_throttling_is_read_from_either_cgroup_version(tmp_path):
    v1, v2 = tmp_path / "v1.stat", tmp_path / "v2.stat"
    v1.write_text("nr_periods 317\nnr_throttled 305\nthrottled_time 34009519561\n")
    v2.write_text("usage_usec 9\nnr_throttled 2\nthrottled_usec 1500000\nnr_bursts 0\n")
    assert capacity.throttled_s(str(v1)) == pytest.approx(34.009519561)
    assert capacity.throttled_s(str(v2)) == pytest.approx(1.5)
    assert math.isnan(capacity.throttled_s(str(tmp_path / "none")))
    (tmp_path / "bad.stat").write_text("throttled_time many\n")
    assert math.isnan(capacity.throttled_s(str(tmp_path / "bad.stat")))
    here = capacity.throttled_s()
    assert math.isnan(here) or here >= 0.0
