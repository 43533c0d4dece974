"""Fault plans: validation with clear errors, and what each agent's fault file says when."""

import pytest

from swarm.errors import ConfigError
from swarm.field import chaos, faults
from swarm.field.faults import Fault


def test_the_fault_files_follow_the_schedule():
    plan = [Fault("partition", 5.0, 3.0, group=(1, 2)),
            Fault("mesh_burst", 6.0, 2.0, delay_ms=100.0, loss=0.5),
            Fault("clock_jump", 7.0, vehicle=4, offset_s=0.3)]
    before = faults.file_states(plan, 4.9, 5)
    assert all(s.as_json() == faults.FileState().as_json() for s in before.values())
    mid = faults.file_states(plan, 7.5, 5)
    assert mid[1].blocked == [3, 4, 5] and mid[4].blocked == [1, 2]
    assert mid[3].delay_ms == 100.0 and mid[3].loss == 0.5
    assert mid[4].clock_offset_s == 0.3 and mid[1].clock_offset_s == 0.0
    after = faults.file_states(plan, 9.0, 5)
    assert after[1].blocked == [] and after[1].loss == 0.0
    assert after[4].clock_offset_s == 0.3  # a jump stays


def test_process_arguments_of_the_schedule():
    plan = [Fault("stall", 3.0, 2.0, vehicle=1), Fault("gnss_glitch", 4.0, 1.5, vehicle=2,
                                                      offset_m=(5.0, -1.0)),
            Fault("low_battery", 0.0, vehicle=2, drain_pct_min=50.0),
            Fault("mesh_burst", 1.0, 1.0, loss=0.1), Fault("overload", 0.5, 2.0, vehicle=3)]
    assert faults.agent_args(plan, 1, None) == ["--inject-stall", "3", "2"]
    assert faults.agent_args(plan, 3, None) == ["--inject-overload", "0.5", "2"]
    assert faults.agent_args(plan, 2, "f.json") == ["--faults", "f.json"]
    assert faults.mock_args(plan, 2) == ["--gnss-fault", "glitch:5,-1@4+1.5",
                                         "--battery-drain", "50"]


@pytest.mark.parametrize("table, message", [
    ({"kind": "explode", "at_s": 1}, "unknown kind 'explode'"),
    ({"kind": "kill", "at_s": 1}, "needs vehicle = 1..5"),
    ({"kind": "kill", "at_s": 99, "vehicle": 1}, "at_s must be within the run"),
    ({"kind": "freeze", "at_s": 1, "vehicle": 1}, "needs for_s > 0"),
    ({"kind": "overload", "at_s": 1, "for_s": 2}, "needs vehicle = 1..5"),
    ({"kind": "partition", "at_s": 1, "for_s": 1, "group": [1, 2, 3, 4, 5]},
     "a proper subset"),
    ({"kind": "mesh_burst", "at_s": 1, "for_s": 1, "loss": 1.5}, "0 <= loss < 1"),
    ({"kind": "kill", "at_s": 1, "vehicle": 1, "vehicel": 2},
     r"fault: unknown key\(s\): vehicel \(did you mean vehicle\?\)"),
    ({"kind": "kill", "vehicle": 1}, r"fault\.at_s: missing key"),
    ({"kind": "kill", "at_s": "soon", "vehicle": 1}, "fault.at_s: expected a number, got 'soon'"),
    # found by fuzzing the plan: these were tracebacks, or a vehicle truncated
    ({"kind": "kill", "at_s": 1, "vehicle": float("inf")}, "fault.vehicle: expected an integer"),
    ({"kind": "kill", "at_s": 1, "vehicle": 2.7}, "fault.vehicle: expected an integer, got 2.7"),
    ({"kind": "kill", "at_s": 1, "vehicle": True}, "fault.vehicle: expected an integer"),
    ({"kind": 3, "at_s": 1, "vehicle": 1}, "fault.kind: expected a non-empty string"),
    ({"kind": "partition", "at_s": 1, "for_s": 1, "group": [1, "2"]},
     "fault.group: expected a list of agent numbers"),
    ({"kind": "gnss_glitch", "at_s": 1, "for_s": 1, "vehicle": 1, "offset_m": [1.0]},
     r"fault.offset_m: wrong length"),
    ({"kind": "freeze", "at_s": 1, "for_s": float("nan"), "vehicle": 1},
     "fault.for_s: must be finite"),
])
def test_a_bad_fault_is_named_with_what_is_wrong(table, message):
    with pytest.raises(ConfigError, match=message):
        faults.check(faults.from_table(table), 5, 60.0)


def test_a_bad_plan_file_is_a_clear_error(tmp_path):
    p = tmp_path / "plan.toml"
    p.write_text("duration_s = 30\n")
    with pytest.raises(ConfigError, match="no \\[\\[fault\\]\\]"):
        chaos.load_plan(p, 5)
    p.write_text("duration_s = [\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        chaos.load_plan(p, 5)
    with pytest.raises(ConfigError, match="cannot read the plan"):
        chaos.load_plan(tmp_path / "missing.toml", 5)
    # found by fuzzing the plan: tracebacks before
    for text, message in (('duration_s = "x"\n', "duration_s: expected a number, got 'x'"),
                          ("duration_s = [1]\n", "duration_s: expected a number"),
                          ("duration_s = -5\n", "duration_s: must be positive"),
                          ("autopilot = 4\n", "autopilot: expected a non-empty string"),
                          ("fault = 3\n", "no \\[\\[fault\\]\\]"),
                          ('[[fault]]\nkind = "kill"\nat_s = 1\nvehicle = 1\n'
                           '[[fault]]\nkind = "kill"\nat_s = 2\nvehicle = "x"\n',
                           "fault\\[1\\].vehicle: expected an integer, got 'x'")):
        p.write_text(text)
        with pytest.raises(ConfigError, match=message):
            chaos.load_plan(p, 5)


def test_the_shipped_plans_load():
    from tests.conftest import ROOT

    for p in (ROOT / "configs" / "chaos" / "default.toml",
              ROOT / "tests" / "configs" / "chaos_short.toml"):
        plan = chaos.load_plan(p, 5)
        assert plan.faults and all(f.kind in chaos.SEEN for f in plan.faults)
