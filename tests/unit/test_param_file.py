"""The autopilot parameter file of a bundle: what it holds, both formats, read back."""

from __future__ import annotations

import math

import pytest
from pymavlink import mavparm

from swarm.config import VehicleConfig, load_scenario
from swarm.errors import ConfigError
from swarm.field.preflight import EXPECTED
from swarm.vehicle import flavours as fl
from swarm.vehicle import param_file
from tests.conftest import ROOT


@pytest.mark.parametrize("kind", sorted(fl.KINDS))
def test_the_file_sets_the_scenario_limits_and_failsafes_preflight_checks(kind):
    """On top of what the vehicle boots with, the file's values pass every preflight parameter
    row and every limit row for the scenario's [vehicle]; a PX4 rover's RO_MAX_THR_SPEED (its
    own speed at full throttle) is never in it."""
    f = fl.flavour(kind)
    veh = VehicleConfig(type=f.vehicle, max_speed_m_s=2.5, max_turn_rate_rad_s=math.radians(80),
                        max_accel_m_s2=2.0, max_turn_accel_rad_s2=math.radians(300))
    req = param_file.required_params(f, veh)
    assert "RO_MAX_THR_SPEED" not in req
    on = {**f.default_params, **f.airframe_params, **req}
    if kind == "px4-rover":  # a rover whose wheels can do it: preflight checks that
        on["RO_MAX_THR_SPEED"] = fl.rover_top_speed(2.5, math.radians(80), on["RD_WHEEL_TRACK"])
    for name, test, desc in EXPECTED[kind]:
        assert test(on[name], on), (name, on[name], desc)
    assert f.speed_change_limits(on)[1] >= 2.0
    assert f.turn_rate_limit(on, 2.5) >= math.radians(80) - 1e-9
    assert f.turn_accel_limit(on) >= math.radians(300) - 1e-9
    assert f.speed_limit(on, math.radians(80)) >= 2.5 - 1e-9
    assert f.drive_faults(on) == ()


def test_px4_file_is_qgroundcontrols_typed_format(tmp_path):
    f = fl.flavour("px4-rover")
    req = param_file.required_params(f, load_scenario(ROOT / "configs" / "paper.toml").vehicle)
    text = param_file.render(f, 3, req, "rover3")
    rows = [ln.split("\t") for ln in text.splitlines() if not ln.startswith("#")]
    assert all(len(r) == 5 and r[0] == "3" and r[1] == "1" for r in rows)
    by = {r[2]: r for r in rows}
    assert by["COM_OBL_RC_ACT"][3:] == ["5", "6"]  # INT32: an integer, its type
    assert by["RO_SPEED_LIM"][3:] == ["3.0", "9"]  # REAL32
    path = tmp_path / "autopilot.params"
    path.write_text(text)
    assert param_file.load(path) == req


def test_ardupilot_file_loads_in_mavproxys_parser(tmp_path):
    """Mission Planner's NAME,VALUE lines: pymavlink's MAVParmDict.load (MAVProxy's `param
    load`) and ours read the same values."""
    f = fl.flavour("ardupilot-rover")
    req = param_file.required_params(f, load_scenario(ROOT / "configs" / "paper.toml").vehicle)
    path = tmp_path / "autopilot.param"
    path.write_text(param_file.render(f, 3, req, "rover3"))
    theirs = mavparm.MAVParmDict()
    assert theirs.load(str(path))
    assert dict(theirs) == pytest.approx(req)
    assert param_file.load(path) == pytest.approx(req)
    assert req["ATC_DECEL_MAX"] == 3.0 and req["FS_GCS_ENABLE"] == 0.0


def test_a_bad_line_is_a_clear_error(tmp_path):
    path = tmp_path / "autopilot.param"
    path.write_text("GUID_TIMEOUT,3\nFS_GCS_ENABLE zero\n")
    with pytest.raises(ConfigError, match=r"autopilot.param:2.*FS_GCS_ENABLE zero"):
        param_file.load(path)
    path.write_text("1\t1\tCOM_OF_LOSS_T\n")
    with pytest.raises(ConfigError, match="3 columns"):
        param_file.load(path)
    # a value or name no autopilot can take would have been sent as it was
    for text, message in (("GUID_TIMEOUT,nan\n", r":1.*GUID_TIMEOUT: the value must be finite"),
                          ("COM_OF_LOSS_T inf\n", "must be finite"),
                          ("A_NAME_OF_17_CHAR,1\n", "1 to 16 ASCII characters"),
                          ("GUID_TIMEOUT_\u00e9,1\n", "1 to 16 ASCII characters")):
        path.write_text(text, encoding="utf-8")
        with pytest.raises(ConfigError, match=message):
            param_file.load(path)
    path.write_bytes(b"GUID_TIMEOUT,3\n\xff\xfe\n")
    with pytest.raises(ConfigError, match="cannot read the parameter file"):
        param_file.load(path)
    path.write_text("A_NAME_OF_16_CHR,1\n")
    assert param_file.load(path) == {"A_NAME_OF_16_CHR": 1.0}


class _Answers:
    """What an autopilot answered to PARAM_REQUEST_READ (the rows' only use of the link)."""

    def __init__(self, values: dict[str, float]) -> None:
        self.values = values

    def read_params(self, names: list[str]) -> dict[str, float]:
        return {n: self.values[n] for n in names if n in self.values}


def test_a_limit_row_with_nothing_reported_is_a_no_go_saying_so_not_a_judged_default():
    """A firmware that reports none of a row's parameters (another release's names) is not
    judged on the defaults: the row says they were not reported."""
    from swarm.field.preflight import drive_row, speed_row

    f = fl.flavour("px4-rover")
    sc = load_scenario(ROOT / "configs" / "paper.toml")
    row = speed_row(_Answers({}), f, sc)
    assert not row.ok and row.value.startswith("not reported: RO_SPEED_LIM, RO_MAX_THR_SPEED")
    assert not drive_row(_Answers({}), f).ok
    tuned = {**f.airframe_params, "RO_SPEED_LIM": 3.0, "RO_MAX_THR_SPEED": 3.48,
             "RO_YAW_RATE_LIM": 90.0}
    assert speed_row(_Answers(tuned), f, sc).ok
    assert drive_row(_Answers(tuned), f).value.startswith("set up")
