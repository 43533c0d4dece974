import csv
import json

from swarm.cli import main
from tests.conftest import PAPER


def test_sim_exact_writes_outputs_and_plots(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sim", str(PAPER), "--mode", "exact", "--out", str(out), "--duration", "3",
                 "--plots"]) == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("mode", "duration_s", "hard_constraints_ok", "min_hard_margin_m", "funnel_ok",
                "final_max_abs_distance_error_m", "max_abs_heading_error_deg",
                "heading_settle_time_s", "final_max_velocity_error_mps", "max_speed_mps",
                "max_turn_rate_dps", "converged"):
        assert key in s
    assert s["mode"] == "exact" and s["duration_s"] == 3.0
    with open(out / "timeseries.csv") as fh:
        rows = list(csv.reader(fh))
    hdr = rows[0]
    assert hdr[:8] == ["t", "target_x", "target_y", "x_1", "y_1", "theta_1", "v_1", "w_1"]
    assert hdr[-9:] == ["d_1_2", "d_2_3", "d_3_4", "d_4_5", "d_1_0", "d_2_0", "d_3_0", "d_4_0",
                        "d_5_0"]
    assert len(rows) == 1 + 301  # 100 Hz over 3 s, both ends
    assert float(rows[1][0]) == 0.0 and float(rows[1][3]) == 7.9
    for name in ("positions", "heading_errors", "velocities", "formation_errors"):
        assert (out / f"{name}.png").stat().st_size > 10_000


def test_sim_rejects_bad_duration(tmp_path, capsys):
    assert main(["sim", str(PAPER), "--out", str(tmp_path), "--duration", "-1"]) == 2
    assert "--duration" in capsys.readouterr().err
