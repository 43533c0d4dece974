import csv
import json

import pytest

from swarm.cli import main
from tests.conftest import PAPER


def test_sim_exact_writes_outputs_and_plots(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sim", str(PAPER), "--mode", "exact", "--out", str(out), "--duration", "3",
                 "--plots"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["mode"] == "exact" and s["duration_s"] == 3.0 and s["completed"]
    assert s["hard_constraints_ok"] and s["funnel_ok"] and s["hard_violations"] == 0
    assert 0.0 < s["min_hard_margin_m"] < 2.0  # edge 2_0 starts 1.7 m from its limit
    assert s["max_speed_mps"] > 100.0  # the paper's stiff start
    with open(out / "timeseries.csv") as fh:
        rows = list(csv.reader(fh))
    hdr = rows[0]
    assert hdr[:8] == ["t", "target_x", "target_y", "x_1", "y_1", "theta_1", "v_1", "w_1"]
    assert hdr[-9:] == ["d_1_2", "d_2_3", "d_3_4", "d_4_5", "d_1_0", "d_2_0", "d_3_0", "d_4_0",
                        "d_5_0"]
    assert len(rows) == 1 + 301  # 100 Hz over 3 s, both ends
    assert float(rows[1][0]) == 0.0 and float(rows[1][3]) == 7.9
    # the summary is computed from what the time series holds
    d_star = [5.373, 6.0876, 6.0876, 6.4279] + [5.0] * 5
    final = [abs(float(x) - ds) for x, ds in zip(rows[-1][-9:], d_star)]
    assert s["final_max_abs_distance_error_m"] == pytest.approx(max(final), abs=1e-4)
    for name in ("positions", "heading_errors", "velocities", "formation_errors"):
        assert (out / f"{name}.png").stat().st_size > 10_000


def test_sim_rejects_bad_duration(tmp_path, capsys):
    assert main(["sim", str(PAPER), "--out", str(tmp_path), "--duration", "-1"]) == 2
    assert "--duration" in capsys.readouterr().err


def test_sim_exact_refuses_a_start_outside_the_laws_assumptions(tmp_path, capsys):
    """A heading error beyond the bound is a singular barrier for the published law: a clear
    error naming the agent (LSODA used to grind on it for minutes); deployed mode runs it."""
    from tests.conftest import ROOT

    cfg = str(ROOT / "tests" / "configs" / "nogo_heading.toml")
    assert main(["sim", cfg, "--mode", "exact", "--out", str(tmp_path / "x"),
                 "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "outside the published law's assumptions: agent 2: initial heading error" in err
    assert "--mode deployed" in err and not (tmp_path / "x").exists()
    assert main(["sim", cfg, "--mode", "deployed", "--out", str(tmp_path / "d"),
                 "--duration", "1"]) == 0
