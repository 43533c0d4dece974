"""The ``swarm`` command's surface: every argument explained, a version, one-line verdicts."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from swarm.cli import build_parser, main, sitl_verdict


def _parsers(p: argparse.ArgumentParser):
    yield p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub in a.choices.values():
                yield from _parsers(sub)


def test_every_argument_of_every_command_has_help():
    missing = [f"{p.prog} {a.dest}" for p in _parsers(build_parser()) for a in p._actions
               if a.help is None and not isinstance(a, (argparse._HelpAction,
                                                        argparse._SubParsersAction))]
    assert missing == []


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("swarm ")


def test_sitl_verdicts_say_why():
    ok = {"hard_constraints_ok": True, "collision_free": True, "converged": True,
          "window_s": 5.0, "window_max_rms_distance_error_m": 0.05,
          "window_max_rms_heading_error_deg": 1.2}
    assert sitl_verdict(ok).startswith("verdict: converged")
    assert "last 5 s" in sitl_verdict(ok) and "1.2 deg" in sitl_verdict(ok)
    slow = {**ok, "converged": False, "window_max_rms_distance_error_m": 0.4,
            "window_max_rms_heading_error_deg": 12.0}
    assert "NOT converged" in sitl_verdict(slow) and "0.400 m" in sitl_verdict(slow)
    assert "12.0 deg" in sitl_verdict(slow)
    # a target edge within where a vehicle trailing the target settles (swarm check) says so
    trailing = {**slow, "window_max_rms_distance_error_m": 0.186, "window_worst_edge": "3_0",
                "trail_lag_m": 0.267}
    assert "(on 3_0, a target edge: a vehicle trailing the target at its top speed settles " \
           "up to 0.267 m beyond d*" in sitl_verdict(trailing)
    for other in ({"window_worst_edge": "2_3"}, {"window_max_rms_distance_error_m": 0.4},
                  {"trail_lag_m": 0.0}):
        assert "trailing" not in sitl_verdict({**trailing, **other})
    hit = {**ok, "collision_free": False, "closest_vehicles": "2-4",
           "min_vehicle_distance_m": 0.07, "closest_at_s": 37.9, "collision_distance_m": 0.6}
    assert "collision: vehicles 2-4 came within 0.07 m at t = 37.90 s" in sitl_verdict(hit)
    broken = {**ok, "hard_constraints_ok": False, "first_violation": "edge 3_0 at t = 1 s"}
    assert "FAILED: a hard limit was broken: edge 3_0" in sitl_verdict(broken)
    assert sitl_verdict({"hard_constraints_ok": None, "message": "interrupted before the "
                         "swarm came up"}).startswith("verdict: no result (interrupted")
    assert sitl_verdict({**ok, "interrupted": True}).startswith("verdict: INTERRUPTED")


def test_a_verdict_says_when_the_machine_did_not_hold_real_time():
    ok = {"hard_constraints_ok": True, "collision_free": True, "converged": False,
          "window_s": 5.0, "window_max_rms_distance_error_m": 0.234,
          "window_max_rms_heading_error_deg": 6.1}
    quiet = {**ok, "missed_period_share": 0.002, "host_steal": 0.01}
    assert "real time" not in sitl_verdict(quiet)
    assert "real time" not in sitl_verdict(ok)  # figures unknown: nothing claimed
    starved = {**ok, "missed_period_share": 0.057, "host_steal": 0.23}
    assert sitl_verdict(starved).endswith("; this machine did not hold real time: 5.7% of the "
                                          "control periods missed, 23% of the CPU taken by the "
                                          "host (steal)")
    late = {**ok, "missed_period_share": 0.03, "host_steal": None}
    assert sitl_verdict(late).endswith("real time: 3.0% of the control periods missed")
    quota = {**ok, "missed_period_share": 0.001, "host_steal": 0.0, "host_throttled": 0.4}
    assert sitl_verdict(quota).endswith("0.1% of the control periods missed, 0% of the CPU "
                                        "taken by the host (steal), held back 40% of the time "
                                        "by a CPU quota (cgroup throttling)")
    broken = {**starved, "hard_constraints_ok": False, "first_violation": "edge 3_0"}
    assert "broken: edge 3_0; this machine did not hold real time" in sitl_verdict(broken)
    # an agent that never engaged (PX4 refused OFFBOARD): the swarm ran without it
    phases = {"1": {"idle": -3.0, "running": -2.1}, "3": {"idle": -3.0, "starting": -2.4},
              "4": {"idle": -3.0}}
    absent = {**broken, "missed_period_share": 0.0, "host_steal": 0.0, "phases": phases}
    assert sitl_verdict(absent).endswith("broken: edge 3_0; agents 3, 4 never drove (never "
                                         "RUNNING: why is in logs/agent_3.log, "
                                         "logs/agent_4.log)")
    assert "never drove" not in sitl_verdict({**ok, "phases": phases}, idle=True)
    assert "never drove" not in sitl_verdict({**ok, "phases": {"1": phases["1"]}})
    converged = {**starved, "converged": True}
    assert "real time" not in sitl_verdict(converged)


def test_monitor_keys_confirm_start_and_land_but_not_estop():
    from swarm.field.monitor import Keyboard

    kb = Keyboard()
    assert kb.action("e") == "estop" and kb.action("h") == "hold" and kb.action("x") == "stop"
    assert kb.action("s") == "" and "y to confirm" in kb.prompt  # start waits for y
    assert kb.action("y") == "start"
    assert kb.action("l") == "" and kb.action("n") == "" and "cancelled" in kb.prompt
    assert kb.action("l") == "" and kb.action("y") == "land"
    assert kb.action("q") == "quit" and kb.action("z") == "" and kb.action("") == ""


def test_an_output_folder_that_cannot_be_made_is_a_clear_error(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    paper = str(Path(__file__).resolve().parents[2] / "configs" / "paper.toml")
    for argv in (["montecarlo", "--count", "2", "--out", str(blocker)],
                 ["sim", paper, "--duration", "1", "--out", str(blocker / "sub")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("swarm: cannot use ") and str(blocker) in err
        assert "Traceback" not in err


def test_every_number_on_the_command_line_is_checked():
    """No float argument takes nan, inf or a negative where a time or rate is meant (found:
    ``swarm sim --duration nan`` died in numpy, ``swarm sitl --duration 0`` ran and judged an
    empty run, ``swarm monitor --once -3`` waited -3 s)."""
    from mock_vehicle.cli import build_parser as mock_parser

    plain = [f"{p.prog} {a.dest}" for par in (build_parser(), mock_parser())
             for p in _parsers(par) for a in p._actions if a.type is float]
    assert plain == []


@pytest.mark.parametrize("args, message", [
    (["sim", "x.toml", "--out", "o", "--duration", "nan"], "--duration: expected a finite"),
    (["sim", "x.toml", "--out", "o", "--duration", "inf"], "--duration: expected a finite"),
    (["sitl", "x.toml", "--out", "o", "--duration", "0"], "--duration: must be positive"),
    (["monitor", "--once", "-3"], "--once: must be positive"),
    (["target", "x.toml", "--dropout", "1"], r"--dropout: must be in \[0, 1\)"),
    (["sitl", "x.toml", "--out", "o", "--stall", "1", "-1", "2"], "--stall: must not be "),
    (["command", "stop", "--timeout", "abc"], "--timeout: expected a number, got 'abc'"),
    # MAVLink system ids are 1..255 (0 broadcasts); --sysid 0 silently became the agent number
    (["agent", "x.toml", "--agent", "1", "--vehicle", "u", "--sysid", "0"],
     "--sysid: must be in 1..255, got 0"),
    (["target", "x.toml", "--sysid", "300"], "--sysid: must be in 1..255, got 300"),
    (["batch", "d", "--out", "o", "--jobs", "0"], "--jobs: must be >= 1, got 0"),
    (["monitor", "--foxglove", "70000"], "--foxglove: must be in 0..65535"),
])
def test_a_bad_number_is_a_usage_error_naming_the_argument(args, message, capsys):
    import re

    assert main(args) == 2
    assert re.search(f"argument {message}", capsys.readouterr().err)


def test_a_run_whose_log_cannot_fit_in_memory_is_refused_before_it_starts():
    from swarm.errors import ConfigError
    from swarm.sim.result import check_duration

    check_duration(60.0, 50.0, 5, 9)
    with pytest.raises(ConfigError, match=r"--duration: a 1e\+09 s run logs .* GiB at 50 Hz, "
                                          r"more than 50% of this machine's"):
        check_duration(1e9, 50.0, 5, 9)
    with pytest.raises(ConfigError, match="sim.duration: must be a finite positive"):
        check_duration(float("nan"), 50.0, 5, 9, "sim.duration")


def test_an_agent_number_outside_the_scenario_is_refused_before_anything_opens(capsys):
    from tests.conftest import ROOT

    cfg = str(ROOT / "configs" / "paper-field.toml")
    assert main(["agent", cfg, "--agent", "9", "--vehicle", "udpin:127.0.0.1:1"]) == 2
    assert "--agent: must be in 1..5 (the scenario's agents), got 9" in capsys.readouterr().err


@pytest.mark.parametrize("extra, message", [
    (["--vehicle", "9=udpin:127.0.0.1:14550"], "--vehicle: vehicle 9 is not one of the "
                                                "scenario's 1..5"),
    (["--gnss-fault", "9", "loss@1+1"], "--gnss-fault: vehicle 9 is not one"),
    (["--cold-start", "9", "30"], "--cold-start: vehicle 9 is not one"),
    (["--cold-start", "2", "-1"], "--cold-start: seconds to the first fix: must not be negative"),
    (["--cold-start", "x", "30"], "--cold-start: expected a vehicle number"),
    (["--vehicle", "2=udpin:127.0.0.1:14550", "--cold-start", "2", "30"],
     "--cold-start: vehicle 2 is external (--vehicle 2=URL): there is no mock"),
    (["--vehicle", "2=udpin:127.0.0.1:14550", "--takeover", "2", "--takeover-at", "1"],
     "fault takeover: vehicle 2 is external"),
    (["--battery-drain", "9", "5"], "--battery-drain: vehicle 9 is not one"),
    (["--battery-drain", "1.5", "5"], "--battery-drain: expected a vehicle number"),
    (["--mock-param", "COM_LOW_BAT_ACT"], "--mock-param: expected NAME=NUMBER"),
    (["--mock-param", "COM_LOW_BAT_ACT=three"], "--mock-param: expected NAME=NUMBER"),
    (["--takeover", "0", "--takeover-at", "1"], "fault takeover 0 at 1 s: needs vehicle"),
    (["--target-config", "/nonexistent.toml"], "cannot read /nonexistent.toml"),
])
def test_a_sitl_option_naming_no_vehicle_is_refused_before_anything_starts(tmp_path, capsys,
                                                                            extra, message):
    """Found: each of these ran (draining, faulting or driving nothing; vehicle 0 is falsy and
    ``--takeover 0`` was dropped) or killed every mock at start."""
    from tests.conftest import ROOT

    out = tmp_path / "run"
    assert main(["sitl", str(ROOT / "configs" / "paper-field.toml"), "--duration", "5",
                 "--out", str(out), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()  # nothing started, nothing written


def test_preflight_of_a_folder_that_is_no_bundle_says_so(tmp_path, capsys):
    """It said "cannot use .../agent.env: No such file or directory"."""
    assert main(["preflight", str(tmp_path)]) == 2
    assert "not a vehicle bundle (no agent.env): render the bundles with swarm deploy render" \
        in capsys.readouterr().err
