"""The run summary's convergence verdict, on synthetic trajectories with known errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from swarm.config import load_scenario
from swarm.core.geometry import edge_lengths
from swarm.scenario import build
from swarm.sim.result import Checks, SimResult, Trajectory
from swarm.sim.summary import CONVERGED_WINDOW_S, summarize

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper.toml"


@pytest.fixture(scope="module")
def model():
    return build(load_scenario(PAPER))


def _translating(model, heading_dev: np.ndarray, shape_err_m: float = 0.0) -> SimResult:
    """The desired framework carried east at 1 m/s for 60 s at 50 Hz, every agent's heading
    off the target's direction by heading_dev (T, N) rad; agents pushed out by shape_err_m."""
    t = np.arange(0.0, 60.0 + 1e-9, 0.02)
    p0 = np.stack([t, np.zeros_like(t)], axis=1)
    rel = model.p_star[:-1] - model.p_star[-1]
    rel = rel * (1.0 + shape_err_m / np.linalg.norm(rel, axis=1))[:, None]
    p = p0[:, None, :] + rel[None]
    P = np.concatenate([p, p0[:, None, :]], axis=1)
    d = edge_lengths(P, model.edges[:, 0], model.edges[:, 1])
    T, n = heading_dev.shape
    v0 = np.tile([1.0, 0.0], (T, 1))
    traj = Trajectory(t=t, p=p, theta=heading_dev, p0=p0, v0=v0, v=np.ones((T, n)),
                      w=np.zeros((T, n)), d=d, e_theta=heading_dev)
    return SimResult("sitl", model, traj, Checks(), True)


def test_noisy_headings_about_zero_converge_even_if_the_last_sample_is_off(model):
    rng = np.random.default_rng(1)
    dev = np.radians(rng.normal(0.0, 1.2, (3001, model.n)))
    dev[-1, 2] = math.radians(3.0)  # the old last-sample criterion said NOT converged here
    s = summarize(_translating(model, dev))
    assert s["final_max_heading_vs_target_deg"] == pytest.approx(3.0, abs=1e-9)
    assert s["window_s"] == CONVERGED_WINDOW_S
    last = dev[-int(round(CONVERGED_WINDOW_S / 0.02)) - 1:]  # 55.00 to 60.00 s: 251 samples
    rms = np.sqrt(np.mean(last * last, axis=0)).max()
    assert s["window_max_rms_heading_error_deg"] == pytest.approx(math.degrees(rms), rel=1e-12)
    # the case this test is about: inside the 2-deg criterion over the window, outside it at
    # the last sample
    assert s["window_max_rms_heading_error_deg"] < 2.0 < s["final_max_heading_vs_target_deg"]
    assert s["converged"]


def test_a_steady_heading_offset_or_shape_error_is_not_converged(model):
    off = np.full((3001, model.n), math.radians(0.5))
    off[:, 4] = math.radians(2.5)
    s = summarize(_translating(model, off))
    assert s["window_max_rms_heading_error_deg"] == pytest.approx(2.5, abs=1e-9)
    assert not s["converged"]
    s = summarize(_translating(model, np.zeros((3001, model.n)), shape_err_m=0.3))
    assert s["window_max_rms_distance_error_m"] > 0.1
    assert not s["converged"]


def test_an_error_only_in_the_window_counts(model):
    dev = np.zeros((3001, model.n))
    dev[:-int(CONVERGED_WINDOW_S / 0.02) - 1] = math.radians(30.0)  # early transient: ignored
    assert summarize(_translating(model, dev))["converged"]
    dev[-100:, 0] = math.radians(5.0)  # the last 2 s of a 5 s window at 5 deg: RMS 3.2 deg
    assert not summarize(_translating(model, dev))["converged"]
