"""results.jsonl as the campaign runner reads it back (swarm.campaign)."""

from __future__ import annotations

import json

import pytest

from swarm import campaign
from swarm.errors import ConfigError


def test_a_torn_last_row_is_cut_and_a_bad_row_before_it_is_an_error(tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text('{"file": "a.toml", "x": 1}\n{"file": "b.toml", "x"', encoding="utf-8")
    assert [r["file"] for r in campaign.read_results(path)] == ["a.toml"]
    assert path.read_text() == '{"file": "a.toml", "x": 1}\n'  # cut back to the whole row
    path.write_text('{"file": "a.toml"}\ngarbage\n{"file": "c.toml"}\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="line 2 is not a result row"):
        campaign.read_results(path)


def test_a_lazy_campaign_opens_by_its_folder_or_its_campaign_file(tmp_path):
    spec = campaign.write_lazy(tmp_path, seed=7, count=12, duration_s=30.0)
    assert spec.name == campaign.CAMPAIGN_FILE
    for path in (tmp_path, spec):
        src = campaign.open_source(path)
        assert (src.seed, src.count, src.duration_s) == (7, 12, 30.0)
    with pytest.raises(ConfigError, match="no \\*.toml scenario files"):
        campaign.open_source(tmp_path / "elsewhere")


def test_the_report_names_every_broken_limit_collision_and_error():
    from swarm.sim.montecarlo import report_text

    ok = {"hard_constraints_ok": True, "collision_free": True, "converged": True,
          "nan_count": 0}
    rows = [{**ok, "file": f"ok-{k}.toml"} for k in range(3)]
    rows.append({**ok, "file": "broke.toml", "hard_constraints_ok": False, "converged": False,
                 "first_violation": "edge 8_0 at t = 12.0850 s"})
    rows.append({**ok, "file": "hit.toml", "collision_free": False, "closest_vehicles": "1-5",
                 "min_vehicle_distance_m": 0.2, "closest_at_s": 3.5})
    rows.append({"file": "bad.toml", "error": "config error: x", "completed": False,
                 "converged": False})
    text = report_text(rows)
    assert "hard-limit violations          1" in text  # the error is not counted as one
    assert "collisions                     1" in text and "errors                         1" in text
    assert "broke.toml: edge 8_0 at t = 12.0850 s" in text
    assert "hit.toml: vehicles 1-5 at 0.200 m, t = 3.50 s" in text
    assert "bad.toml: config error: x" in text


def test_a_campaign_runs_with_the_mock_vehicles_response_and_keeps_it_on_resume(tmp_path):
    chunk = ("seeds", (5, 4.0, (1, 5)))  # two scenarios at 20 Hz, 4 s each
    exact = campaign.run_chunk("deployed", chunk)
    mock = campaign.run_chunk("deployed", chunk, "mock")
    assert [r["vehicle"] for r in exact + mock] == ["exact"] * 2 + ["mock"] * 2
    assert [r["file"] for r in exact] == [r["file"] for r in mock]
    # a lagged, braking-limited vehicle does not follow the law's commands at once
    assert all(a["final_max_abs_distance_error_m"] != b["final_max_abs_distance_error_m"]
               for a, b in zip(exact, mock))
    folder = tmp_path / "camp"
    campaign.write_lazy(folder, seed=5, count=2, duration_s=4.0)
    out = tmp_path / "out"
    out.mkdir()
    (out / campaign.RESULTS).write_text("".join(json.dumps(r) + "\n" for r in exact))
    with pytest.raises(ConfigError, match="was run with --vehicle exact"):
        campaign.run(folder, "deployed", out, jobs=1, vehicle="mock")
    with pytest.raises(ConfigError, match="one of exact, mock, px4-rover"):
        campaign.run(folder, "deployed", out, jobs=1, vehicle="truck")
    # each row keeps the response's definition: a mock campaign of an older release (its
    # rows without one, or another) is not resumed with today's
    assert all(r["response"] == campaign.response_of("mock") for r in mock)
    assert mock[0]["response"]["loop_delay_s"] == 0.02
    older = [{k: v for k, v in r.items() if k != "response"} for r in mock]
    (out / campaign.RESULTS).write_text("".join(json.dumps(r) + "\n" for r in older))
    with pytest.raises(ConfigError, match="another definition of --vehicle mock"):
        campaign.run(folder, "deployed", out, jobs=1, vehicle="mock")
    # the PX4 rover's steering (a bearing, its yaw setpoint slewed) is a response of its own
    px4 = campaign.run_chunk("deployed", chunk, "px4-rover")
    assert [r["vehicle"] for r in px4] == ["px4-rover"] * 2
    assert all(a["final_max_abs_distance_error_m"] != b["final_max_abs_distance_error_m"]
               for a, b in zip(mock, px4))


def test_a_campaign_with_a_collision_does_not_pass(tmp_path, capsys):
    from swarm.cli import main
    from swarm.sim import montecarlo

    folder = tmp_path / "camp"
    campaign.write_lazy(folder, seed=5, count=1, duration_s=4.0)
    out = tmp_path / "out"
    out.mkdir()
    row = {"file": montecarlo.scenario_name(5, 0) + ".toml", "hard_constraints_ok": True,
           "collision_free": False, "converged": True, "closest_vehicles": "1-2",
           "min_vehicle_distance_m": 0.1, "closest_at_s": 2.0}
    (out / campaign.RESULTS).write_text(json.dumps(row) + "\n")
    assert main(["batch", str(folder), "--out", str(out), "--jobs", "1"]) == 1  # all done
    assert "collisions                     1" in capsys.readouterr().out
    row["collision_free"] = True
    (out / campaign.RESULTS).write_text(json.dumps(row) + "\n")
    assert main(["batch", str(folder), "--out", str(out), "--jobs", "1"]) == 0


def test_exact_mode_reports_a_scenario_outside_the_laws_assumptions_and_goes_on(tmp_path):
    """The published law cannot start beyond its initial heading bound (Theorem 1): such a
    scenario is an error row at once, as `swarm sim --mode exact` refuses it, not a grind on
    e = +-pi; the next one runs."""
    from pathlib import Path

    from swarm.config import parse_scenario
    from swarm.scenario import build
    from swarm.sim import exact, montecarlo

    assert exact.cannot_start(build(parse_scenario(montecarlo.draw_indexed(2026, 0))))
    paper = Path(__file__).resolve().parents[2] / "configs" / "paper.toml"
    short = tmp_path / "paper-2s.toml"
    short.write_text(paper.read_text().replace("duration = 50.0", "duration = 2.0", 1))
    rows = campaign.run_chunk("exact", ("seeds", (2026, 2.0, (0,))))
    rows += campaign.run_chunk("exact", ("files", (str(short),)))
    assert "outside the published law's assumptions" in rows[0]["error"]
    assert "Theorem 1" in rows[0]["error"] and rows[0]["wall_s"] == 0.0
    assert "error" not in rows[1] and rows[1]["completed"] and rows[1]["hard_constraints_ok"]


def test_scenarios_of_different_durations_each_run_their_own(tmp_path):
    """A folder of hand-written scenarios at one control rate but with different ``[sim]
    duration``s ran as one batch, every one for the first's duration (montecarlo folders share
    one, which hid it)."""
    from tests.conftest import PAPER

    text = PAPER.read_text()
    assert "duration = 50.0" in text
    files = []
    for d in (3.0, 5.0):
        p = tmp_path / f"d{d:g}.toml"
        p.write_text(text.replace("duration = 50.0", f"duration = {d}"))
        files.append(str(p))
    rows = campaign.run_chunk("deployed", ("files", tuple(files)))
    assert [r["duration_s"] for r in rows] == pytest.approx([3.0, 5.0])
    from swarm.config import load_scenario
    from swarm.scenario import build
    from swarm.sim import deployed

    with pytest.raises(ValueError, match="must share their duration"):
        deployed.simulate_deployed_many([build(load_scenario(f)) for f in files])
