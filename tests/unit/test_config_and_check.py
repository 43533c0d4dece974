import math

import pytest

from swarm import check
from swarm.cli import main
from swarm.config import load_scenario
from swarm.errors import ConfigError
from swarm.scenario import build
from tests.conftest import PAPER, ROOT

CFG = ROOT / "tests" / "configs"

BAD = [
    ("bad_angle_sum", r"formation\.separation_deg: angles must sum to 360 deg \(within 0\.001\), "
                      r"they sum to 355\.000000"),
    ("bad_angle_range", r"separation_deg\[0\]: angle 185 deg is outside \(0, 180\)"),
    ("bad_length", r"limits\.neighbor_max_range: wrong length: expected 4 values, got 3"),
    ("bad_min_ge_max", r"limits\.target_min_distance\[0\]: min 16 m >= max 15 m"),
    ("bad_negative", r"limits\.neighbor_min_distance\[1\]: must not be negative"),
    ("bad_missing", r"control\.mu: missing key"),
    ("bad_unknown_key", r"control: unknown key\(s\): mu_typo"),
    ("bad_misspelt_key", r"formation\.radius: missing key \(found 'raduis': a misspelling of "
                         r"'radius'\?\)"),
    ("bad_misspelt_optional", r"vehicle: unknown key\(s\): max_speeed \(did you mean "
                              r"max_speed\?\)"),
    ("bad_toml", r"not valid TOML"),
    ("bad_agents", r"agents: wrong length: .* 5 \[\[agents\]\] tables are needed, got 4"),
    ("bad_gnss_preset", r"gnss\.preset: unknown GNSS preset 'dgps'"),
    ("bad_fence", r"fence\.polygon_m: the fence (crosses itself|encloses 0 m\^2)"),
]

NOGO = [
    ("nogo_initial_distance", r"edge 2_0: initial distance 0\.566 m is outside the hard limits"),
    ("nogo_heading", r"agent 2: initial heading error 140\.7 deg is not inside the bound 50"),
    ("nogo_infeasible", r"edge 1_2: desired length 5\.3730 m is not inside the hard limits"),
    ("nogo_fast_target", r"target too fast: \|v0\| up to 3\.35 m/s"),
    ("nogo_follow", r"formation too tight to follow the target: its tightest pair, edge 1_2, has "
                    r"1\.173 m of room at d\*"
                    r".* at most 1\.35 m/s, and the target moves at up to 1\.80 m/s"),
    ("fence_exit_target", r"target's planned path comes within .* of the fence at t = 18\.4 s"),
]


@pytest.mark.parametrize("name, message", BAD)
def test_bad_config_names_key(name, message):
    with pytest.raises(ConfigError, match=message):
        load_scenario(CFG / f"{name}.toml")


@pytest.mark.parametrize("name, message", BAD)
def test_cli_check_bad_config_exits_2(name, message, capsys):
    assert main(["check", str(CFG / f"{name}.toml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarm: config error: ")
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("name, message", NOGO)
def test_nogo_reasons(name, message):
    rep = check.run_checks(build(load_scenario(CFG / f"{name}.toml")))
    assert not rep.go
    assert any(__import__("re").search(message, r) for r in rep.reasons), rep.reasons


@pytest.mark.parametrize("name, message", NOGO)
def test_cli_check_nogo_exits_1(name, message, capsys):
    assert main(["check", str(CFG / f"{name}.toml")]) == 1
    assert "NO-GO" in capsys.readouterr().out


def test_paper_is_go(capsys):
    assert main(["check", str(PAPER)]) == 0
    out = capsys.readouterr().out
    assert "GO: every check passed" in out
    # one row per edge, with the paper's d*
    for name, dstar in [("1_2", "5.3730"), ("4_5", "6.4279"), ("5_0", "5.0000")]:
        assert any(line.split()[:2] == [name, dstar] for line in out.splitlines())
    assert "T_max = 5.257 s" in out
    assert "follow a target at up to 3.223 m/s (tightest: edge 1_2)" in out
    assert "a vehicle trailing the target at its top speed settles up to 0.147 m beyond d*" in out


def test_the_trailing_lag_is_the_filters_trail_room_beyond_d_star():
    """Paper: target at up to sqrt(1 + 1.5^2) m/s, d_min 0.8 m, d* 5 m, 90 deg/s, 3 m/s^2: a
    vehicle straight behind it keeps 0.02 + v pi / (pi / 2) + 0.1 v + v^2 / 6 above d_min."""
    v = math.sqrt(3.25)
    rep = check.run_checks(build(load_scenario(PAPER)))
    assert rep.trail_lag_m == pytest.approx(0.8 + 0.02 + 2.0 * v + 0.1 * v + v * v / 6.0 - 5.0,
                                            abs=1e-4)
    assert rep.trail_edge == "1_0"  # every target edge alike: the first


def test_missing_file_is_config_error():
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario(CFG / "does_not_exist.toml")


def test_paper_values_parsed(paper_model):
    sc = paper_model.scenario
    assert sc.limits.d_max == (12, 15, 15, 12, 15, 15, 15, 15, 15)
    assert sc.control.edge_gain == (0.2,) * 9
    assert sc.vehicle.control_rate_hz == 20


def test_angles_with_six_decimals_are_accepted(tmp_path):
    """Separations rounded to 1e-6 deg (as generators write them) still close the circle."""
    text = PAPER.read_text().replace("separation_deg = [65, 75, 75, 80, 65]",
                                     "separation_deg = [65.000001, 74.999999, 75.000002, "
                                     "79.999997, 65.000003]")
    assert "65.000001" in text
    (tmp_path / "six.toml").write_text(text)
    assert abs(sum(load_scenario(tmp_path / "six.toml").formation.separation_deg) - 360) < 1e-5


def test_vehicles_sharing_no_edge_must_not_start_within_the_collision_distance(tmp_path):
    """Agents 1 and 3 share no edge: rule 10 keeps them apart, but not from inside its
    distance, and every pair is judged by it (a generated campaign had three such starts)."""
    model = build(load_scenario(PAPER))
    assert check.start_too_close(model) == []
    lo = model.collision_lo_m
    text = PAPER.read_text().replace("position = [-6.5, 4.3]", "position = [7.9, 1.6]")
    assert "[7.9, 1.6]" in text
    (tmp_path / "close.toml").write_text(text)
    rep = check.run_checks(build(load_scenario(tmp_path / "close.toml")))
    assert not rep.go
    assert (f"vehicles 1 and 3 start 0.300 m apart, within the collision distance {lo:.3f} m"
            in " ".join(rep.reasons)), rep.reasons


def test_the_turn_ramp_is_read_in_degrees_and_must_be_positive(tmp_path):
    assert load_scenario(PAPER).vehicle.max_turn_accel_rad_s2 == pytest.approx(
        math.radians(360.0))  # the default: the mock vehicle's own
    text = PAPER.read_text().replace("[vehicle]", "[vehicle]\nmax_turn_accel_deg = 120")
    (tmp_path / "ramp.toml").write_text(text)
    assert load_scenario(tmp_path / "ramp.toml").vehicle.max_turn_accel_rad_s2 == \
        pytest.approx(math.radians(120.0))
    (tmp_path / "bad.toml").write_text(text.replace("= 120", "= -5"))
    with pytest.raises(ConfigError, match=r"vehicle\.max_turn_accel_deg: .*positive"):
        load_scenario(tmp_path / "bad.toml")


@pytest.mark.parametrize("rate", ["1e-300", "2", "0.5", "101", "1e6"])
def test_the_control_rate_must_be_one_an_autopilot_and_the_agent_can_keep(tmp_path, rate):
    """A positive but absurd rate reached the simulator, which died allocating its substeps
    (found by fuzzing the config: 1e-300 Hz); PX4 leaves offboard at 2 Hz and below."""
    text = PAPER.read_text().replace("control_rate_hz = 20", f"control_rate_hz = {rate}")
    assert f"control_rate_hz = {rate}" in text
    (tmp_path / "rate.toml").write_text(text)
    with pytest.raises(ConfigError, match=r"vehicle\.control_rate_hz: must be above 2 Hz .* "
                                          r"at most 100 Hz, got "):
        load_scenario(tmp_path / "rate.toml")
    ok = text.replace(f"control_rate_hz = {rate}", "control_rate_hz = 2.5")
    (tmp_path / "ok.toml").write_text(ok)
    assert load_scenario(tmp_path / "ok.toml").vehicle.control_rate_hz == 2.5


@pytest.mark.parametrize("old, new, key", [
    ("edge_gain = 0.2", "edge_gain = 1e308", r"control\.edge_gain\[0\]"),
    ("heading_gains = [0.5, 0.5]", "heading_gains = [0.5, 2e6]", r"control\.heading_gains\[1\]"),
    ("initial = 1.0", "initial = 1e308", r"control\.performance\.initial"),
    ("rate = 0.1", "rate = 1e7", r"control\.performance\.rate"),
])
def test_a_gain_the_law_cannot_compute_with_is_refused(tmp_path, old, new, key):
    """Found by fuzzing: at 1e308 the law's products overflow (NaN headings in the check, a
    ZeroDivisionError out of the exact integrator)."""
    text = PAPER.read_text()
    assert old in text
    (tmp_path / "gain.toml").write_text(text.replace(old, new))
    with pytest.raises(ConfigError, match=key + r": must be at most 1e\+06, got "):
        load_scenario(tmp_path / "gain.toml")
    (tmp_path / "ok.toml").write_text(text.replace(old, old.replace("0.5]", "1e6]")))
    load_scenario(tmp_path / "ok.toml")


def test_a_latency_past_the_stale_limit_is_a_no_go_and_still_simulates(tmp_path):
    """Every estimate would arrive stale and the controller stop: a study of a slow mesh may
    still simulate it (a 1e9 s delay asked the simulator for 3.6 TiB of in-flight slots)."""
    from swarm.sim.deployed import simulate_deployed

    text = PAPER.read_text() + "\n[sensing]\ndelay_s = 1e9\n"
    (tmp_path / "slow.toml").write_text(text)
    model = build(load_scenario(tmp_path / "slow.toml"))
    rep = check.run_checks(model, "deployed")
    assert not rep.go
    assert any("every state arrives 1e+09 s old" in r and "stale_after_s 1 s" in r
               for r in rep.reasons), rep.reasons
    res = simulate_deployed(model, 1.0)  # nothing arrives: every agent stands (stale)
    assert res.traj.t[-1] == pytest.approx(1.0) and not res.traj.v[1:].any()
