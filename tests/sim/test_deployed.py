"""Deployed mode on the paper's scenario and a small seeded Monte Carlo (the full one: docs)."""

import json

import numpy as np
import pytest

from swarm.cli import main
from swarm.sim import deployed as deployed_sim
from swarm.sim import montecarlo
from swarm.sim.summary import flipped_triangles, summarize
from tests.conftest import PAPER


def test_paper_deployed_converges_without_violation(paper_model):
    res = deployed_sim.simulate_deployed(paper_model, 60.0)
    s = summarize(res)
    assert s["hard_constraints_ok"] and s["hard_violations"] == 0 and s["nan_count"] == 0
    # the error at the last sample is a snapshot of a tracking error that swings with the
    # target's lateral motion: 0.03-0.10 m over the last 10 s (proof horizon of one period or
    # two alike); the claim is the whole last 10 s
    last = res.traj.t >= 50.0
    e = np.abs(res.traj.d[last] - paper_model.edge_params.d_star).max(axis=1)
    assert e.max() < 0.15 and e.mean() < 0.1 and s["final_max_abs_distance_error_m"] < 0.1
    assert s["max_speed_mps"] <= 3.0 + 1e-12
    assert s["max_turn_rate_dps"] <= 90.0 + 1e-9
    assert s["converged"]
    assert s["substeps_per_period"] >= 10  # the limits are checked between samples too
    # the stiff start and the estimates' jitter limit the command often, never always
    assert 0.0 < s["funnel_relaxed_s"] < 60.0
    assert 0.0 < s["saturated_fraction"] < 1.0
    assert s["fallback_count"] == 0
    # 25 tracks: each of 5 agents tracks the 4 others (2 or 1 neighbours, the rest avoided
    # only, rule 10) and the target, at 20 Hz
    assert s["messages_sent"] == 1200 * 25 and s["messages_dropped"] == 0


def test_deployed_with_noisy_delayed_lossy_sensing(paper_model, tmp_path):
    import dataclasses

    from swarm.config import SensingConfig
    from swarm.scenario import build

    sc = dataclasses.replace(paper_model.scenario,
                             sensing=SensingConfig(0.02, 0.05, 0.1, 0.2, 1.0))
    s = summarize(deployed_sim.simulate_deployed(build(sc), 60.0, seed=4))
    assert s["hard_constraints_ok"]
    assert s["final_max_abs_distance_error_m"] < 0.3


def test_small_monte_carlo(tmp_path, capsys):
    folder = tmp_path / "mc"
    assert main(["montecarlo", "--count", "12", "--seed", "7", "--out", str(folder)]) == 0
    assert len(list(folder.glob("*.toml"))) == 12
    out = tmp_path / "out"
    assert main(["batch", str(folder), "--mode", "deployed", "--out", str(out)]) == 0
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert len(rows) == 12 and all("file" in r for r in rows)
    assert all(r["hard_constraints_ok"] for r in rows)
    assert all(r["nan_count"] == 0 for r in rows)
    assert sum(r["converged"] for r in rows) >= 11
    assert (out / "report.png").stat().st_size > 5000
    assert "hard-limit violations          0" in (out / "report.txt").read_text()


def test_generated_scenarios_are_deployable(tmp_path):
    import numpy as np

    rng = np.random.default_rng(11)
    docs = [montecarlo.draw_scenario(rng, f"x{i}") for i in range(30)]
    ok = [d for d in docs if montecarlo.is_deployable(d)]
    assert len(ok) >= 5
    paths = montecarlo.generate(3, 5, tmp_path)
    assert main(["check", str(paths[0]), "--mode", "deployed"]) == 0


def test_cli_sim_deployed(tmp_path, capsys):
    assert main(["sim", str(PAPER), "--mode", "deployed", "--out", str(tmp_path), "--duration",
                 "2"]) == 0
    hdr = (tmp_path / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert hdr[-5:] == [f"status_{i}" for i in range(1, 6)]


def test_batched_scenarios_equal_separate_runs(tmp_path):
    import dataclasses

    import numpy as np

    from swarm.config import VehicleConfig, load_scenario
    from swarm.scenario import build

    models = []
    for p in montecarlo.generate(3, 21, tmp_path):
        sc = load_scenario(p)
        v = sc.vehicle
        models.append(build(dataclasses.replace(
            sc, vehicle=VehicleConfig(v.max_speed_m_s, v.max_turn_rate_rad_s, 20.0))))
    many = deployed_sim.simulate_deployed_many(models, 10.0)
    for m, r in zip(models, many):
        one = deployed_sim.simulate_deployed(m, 10.0)
        np.testing.assert_array_equal(r.traj.p, one.traj.p)
        np.testing.assert_array_equal(r.traj.v, one.traj.v)
        assert r.checks.min_hard_margin_m == one.checks.min_hard_margin_m
        assert r.checks.hard_violations == one.checks.hard_violations == 0


def test_an_agent_started_on_the_mirror_side_crosses_back_and_the_swarm_converges():
    """Rule 13 on paper-field: agent 4 starts mirrored across the line target -> agent 3,
    a metre beside agent 2 (the mirror image lands on 2's place: 3_4 and 2_3 are both
    75 deg), every edge within its limits. The law alone keeps that realization (every
    distance but 4_0 fits, and rule 10 keeps 4 off 2): measured stuck at 0.90 m, the
    pattern of two CI failures. Crossing back, the swarm converges."""
    import dataclasses

    from swarm.config import load_scenario
    from swarm.scenario import build

    base = build(load_scenario(str(PAPER.parent / "paper-field.toml")))
    p = base.p_star[:-1] - base.p_star[-1]
    u = p[2] / np.linalg.norm(p[2])
    m = 2 * (p[3] @ u) * u - p[3]
    p[3] = m * (1 + 1.0 / np.linalg.norm(m))
    assert np.linalg.norm(p[3] - p[1]) == pytest.approx(1.0)
    model = dataclasses.replace(base, p_init=p + np.array([1.9, 1.9]),
                                theta_init=np.full(5, np.arctan2(1.5, 1.0)))
    # its triangles with 3 and with 5 start flipped (5 restores the second: one neighbour)
    assert flipped_triangles(model, model.p_init, np.array([1.9, 1.9])) == ["3_4", "4_5"]
    assert flipped_triangles(model, model.p_star[:-1], model.p_star[-1]) == []
    res = deployed_sim.simulate_deployed(model, 50.0)
    s = summarize(res)
    assert s["hard_constraints_ok"] and s["collision_free"] and s["flipped_at_end"] == []
    # it crossed back in fallback (reason MIRRORED): measured 0-3.6 s; 0.13 m over 40-45 s
    assert np.any(res.traj.status[:, 3] == 4)
    last = res.traj.t >= 40.0
    assert np.abs(res.traj.d[last] - model.edge_params.d_star).max() < 0.15


def test_vehicles_that_answer_late_track_a_circling_target_without_a_limit_cycle():
    """Vehicles whose speed and turn rate lag 0.1 s behind a command that takes effect two
    periods late, and whose agents learn their own pose a period late (the mock's response,
    the telemetry's age), follow a target circling at 1 m/s for two laps. Without controller
    rule 3's feed-forward (the rate of the sent command) or without the own pose carried to
    now (the onboard core), agents 3 and 4 fell into a heading limit cycle once a lap, as they
    did in SITL (0.79 m and 0.89 m)."""
    from swarm.config import load_scenario
    from swarm.core.controller import Status
    from swarm.scenario import build

    m = build(load_scenario("configs/soak.toml"))
    res = deployed_sim.simulate_deployed(m, 150.0,
                                         response=deployed_sim.Response(0.1, 2, 1))
    tr = res.traj
    late = tr.t >= 30.0
    err = np.abs(tr.d[late] - m.d_star[None, :])
    assert res.checks.hard_violations == 0
    assert err.max() < 0.2, (err.max(), m.names[int(err.max(axis=0).argmax())])
    assert not np.any(tr.status[late] == Status.HEADING_RECOVERY)
