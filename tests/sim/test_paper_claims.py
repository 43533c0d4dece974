"""The paper's Section VI claims on configs/paper.toml, exact mode, 50 s."""

import math

import numpy as np

from swarm.core import law
from swarm.sim.summary import summarize


def test_exact_run_reproduces_section_vi(paper_exact, paper_model):
    s = summarize(paper_exact)
    assert s["completed"] and s["duration_s"] == 50.0
    assert s["hard_constraints_ok"] and s["hard_violations"] == 0
    assert s["funnel_ok"]
    assert s["final_max_abs_distance_error_m"] < 1e-4
    assert s["max_abs_heading_error_deg"] < 50.0
    t_max = law.fixed_time_bound(0.5, 0.5)
    assert s["heading_settle_time_s"] is not None and s["heading_settle_time_s"] < t_max
    assert s["final_max_velocity_error_mps"] < 1e-3
    assert s["converged"]
    # the stiff start: speeds far beyond any vehicle in the first instants (issue 3's premise)
    assert s["max_speed_mps"] > 100.0


def test_funnel_respected_on_the_log(paper_exact, paper_model):
    tr = paper_exact.traj
    lo, hi = law.error_funnel(tr.t[:, None], paper_model.edge_params)
    e = tr.d - paper_model.d_star
    assert np.all(e > lo) and np.all(e < hi)


def test_initial_heading_errors_inside_bound(paper_exact):
    e0 = np.abs(paper_exact.traj.e_theta[0])
    assert np.all(e0 < math.radians(50))
