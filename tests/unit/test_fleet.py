"""Fleet file, bundles, unit files and the install script."""

from __future__ import annotations

import json
import re
import shutil
import stat
import subprocess

import pytest

from swarm.cli import main
from swarm.errors import ConfigError
from swarm.field import fleet
from tests.conftest import ROOT

FLEET = ROOT / "configs" / "fleet-local.toml"


def test_render_example_fleet(tmp_path, capsys):
    out = tmp_path / "bundles"
    assert main(["deploy", "render", str(FLEET), "--out", str(out)]) == 0
    assert "mTLS + ACL" in capsys.readouterr().out
    for i in range(1, 6):
        b = out / f"rover{i}"
        names = {p.name for p in b.iterdir()}
        assert {"scenario.toml", "zenoh.json5", "agent.env", "ca.pem", f"rover{i}.pem",
                f"rover{i}.key", "mavlink.key"} <= names
        for k in (f"rover{i}.key", "mavlink.key"):
            assert stat.S_IMODE((b / k).stat().st_mode) == 0o600
        cfg = json.loads((b / "zenoh.json5").read_text())
        assert cfg["listen"]["endpoints"] == [f"tls/127.0.0.1:{17600 + i}"]
        assert all("0.0.0.0" not in e for e in cfg["listen"]["endpoints"] + cfg["connect"]
                   ["endpoints"])
        # every pair linked, each dialed once: rover i dials the rovers after it
        assert cfg["connect"]["endpoints"] == [f"tls/127.0.0.1:{17600 + j}"
                                               for j in range(i + 1, 6)]
        assert cfg["scouting"]["multicast"]["enabled"] is False
        assert cfg["scouting"]["gossip"]["enabled"] is False
        assert cfg["transport"]["link"]["tls"]["verify_name_on_connect"] is True
        assert cfg["access_control"]["default_permission"] == "deny"
        assert cfg["transport"]["link"]["tls"]["enable_mtls"] is True
        env = dict(line.split("=", 1) for line in (b / "agent.env").read_text().splitlines()
                   if line and not line.startswith("#"))
        assert env["SWARM_AGENT"] == str(i) and env["SWARM_SYSID"] == str(i)
        # the autopilot's parameters for the scenario, in its own tools' format
        from swarm.vehicle import param_file

        pfile = param_file.bundle_file(b)
        px4 = env["SWARM_FLAVOUR"] == "px4"
        assert pfile is not None and pfile.name == ("autopilot.params" if px4
                                                    else "autopilot.param")
        assert ("RO_SPEED_LIM" if px4 else "ATC_STR_ACC_MAX") in param_file.load(pfile)
    assert "MAVSDK cannot sign" in (out / "rover5" / "agent.env").read_text()
    for who in ("operator", "target"):
        assert (out / who / f"{who}.pem").exists()
        assert stat.S_IMODE((out / who / f"{who}.key").stat().st_mode) == 0o600
    assert "SWARM_SIGNING_KEY" in (out / "rover1" / "agent.env").read_text()
    # private keys never printed
    assert "PRIVATE KEY" not in capsys.readouterr().out


def _fleet_variant(tmp_path, old: str, new: str):
    p = tmp_path / "fleet.toml"
    p.write_text(FLEET.read_text().replace(old, new, 1))
    shutil.copy(ROOT / "configs" / "paper-field.toml", tmp_path / "paper-field.toml")
    return p


BAD_FLEETS = [
    ("sysid = 2", "sysid = 1", r"duplicate sysid 1: vehicles 'rover1' and 'rover2'"),
    ("agent = 2", "agent = 1", r"duplicate agent 1"),
    ('peers = ["rover2", "rover3", "rover4", "rover5"]', 'peers = ["rover9"]',
     r"vehicle 'rover1': peer 'rover9' does not exist"),
    ('peers = ["rover2", "rover3", "rover4", "rover5"]', 'peers = ["rover3"]',
     r"vehicle 'rover1' \(agent 1\) and its graph neighbour 'rover2' \(agent 2\) are not peers"),
    ('peers = ["rover4", "rover5"]', 'peers = ["rover4"]',  # 3 and 5 share no edge
     r"vehicles 'rover3' \(agent 3\) and 'rover5' \(agent 5\) are not peers: every pair"),
    ('flavour = "px4"', 'flavour = "inav"', r"vehicles\[0\]\.flavour: 'inav' is not one of"),
    ('address = "127.0.0.1"\nport = 17601', 'address = "rover1.local"\nport = 17601',
     r"vehicles\[0\]\.address: 'rover1.local' is not an IP address"),
    ("port = 17602", "port = 17601", r"duplicate endpoint"),
    ('[operator]', '[target]\nsource = "serial"\n\n[operator]',
     r"target\.source: expected script, mavlink:URL or nmea:SOURCE, got 'serial'"),
    ('[operator]', '[target]\nsource = "mavlink:/dev/ttyUSB0"\n\n[operator]',
     r"target\.sysid: a mavlink target source needs the tracker's sysid"),
    # an id names files, the certificate and swarm-agent@ID.service: a space rendered a bundle
    # whose unit systemd cannot start
    ('id = "rover1"', 'id = "rover 1"', r"vehicles\[0\]\.id: 'rover 1' is not a usable identity"),
    ('id = "rover1"', 'id = "../rover1"', r"vehicles\[0\]\.id: '../rover1' is not a usable"),
]


@pytest.mark.parametrize("old, new, message", BAD_FLEETS)
def test_inconsistent_fleets_rejected(tmp_path, old, new, message):
    with pytest.raises(ConfigError, match=message):
        fleet.load_fleet(_fleet_variant(tmp_path, old, new))


def test_cli_bad_fleet_exit_2(tmp_path, capsys):
    p = _fleet_variant(tmp_path, "sysid = 2", "sysid = 1")
    assert main(["deploy", "render", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "duplicate sysid" in capsys.readouterr().err


def test_the_target_bundle_names_its_source(tmp_path):
    p = _fleet_variant(tmp_path, "[operator]", '[target]\nsource = "mavlink:/dev/ttyUSB0"\n'
                       'sysid = 42\nbaud = 115200\n\n[operator]')
    out = tmp_path / "b"
    fleet.render(fleet.load_fleet(p), out)
    env = dict(line.split("=", 1) for line in (out / "target" / "target.env").read_text()
               .splitlines())
    assert (env["SWARM_TARGET_SOURCE"], env["SWARM_TARGET_SYSID"], env["SWARM_TARGET_BAUD"]) == \
        ("mavlink:/dev/ttyUSB0", "42", "115200")
    assert (out / "target" / "scenario.toml").read_text() == \
        (ROOT / "configs" / "paper-field.toml").read_text()


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze here")
def test_unit_files_verify():
    r = subprocess.run(["systemd-analyze", "verify", str(ROOT / "deploy" / "swarm-agent@.service"),
                        str(ROOT / "deploy" / "swarm-router.service"),
                        str(ROOT / "deploy" / "swarm-target.service")],
                       capture_output=True, text=True, timeout=60)
    # the one complaint allowed: the venv does not exist on this machine
    other = [ln for ln in (r.stdout + r.stderr).splitlines()
             if ln.strip() and not re.search(r"Command /opt/swarm/venv/bin/swarm is not "
                                             r"executable", ln)]
    assert other == []


@pytest.mark.parametrize("flavour, params, bad", [
    ("px4-rover", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5, "COM_RCL_EXCEPT": 4,
             "COM_RC_IN_MODE": 0, "MAV_FWDEXTSP": 1}, []),
    ("px4-rover", {"COM_OF_LOSS_T": 5.0, "COM_OBL_RC_ACT": 5, "COM_RCL_EXCEPT": 4,
             "COM_RC_IN_MODE": 0, "MAV_FWDEXTSP": 1}, ["COM_OF_LOSS_T"]),
    ("px4-rover", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "COM_RCL_EXCEPT": 4,
             "COM_RC_IN_MODE": 0, "MAV_FWDEXTSP": 1}, ["COM_OBL_RC_ACT"]),
    ("px4-rover", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5, "COM_RCL_EXCEPT": 0,
             "COM_RC_IN_MODE": 0, "MAV_FWDEXTSP": 1}, ["COM_RCL_EXCEPT"]),
    ("px4-rover", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5, "COM_RCL_EXCEPT": 0,
             "COM_RC_IN_MODE": 4, "MAV_FWDEXTSP": 1}, []),
    ("px4-rover", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5, "COM_RCL_EXCEPT": 4,
             "COM_RC_IN_MODE": 0, "MAV_FWDEXTSP": 0}, ["MAV_FWDEXTSP"]),
    ("ardupilot-rover", {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0, "FS_ACTION": 0,
                         "FS_THR_ENABLE": 1}, []),
    ("ardupilot-rover", {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 1, "FS_ACTION": 0,
                         "FS_THR_ENABLE": 1}, ["FS_GCS_ENABLE"]),
    ("ardupilot-rover", {"GUID_TIMEOUT": 5.0, "FS_GCS_ENABLE": 0, "FS_ACTION": 0,
                         "FS_THR_ENABLE": 1}, ["GUID_TIMEOUT"]),
    # the radio failsafe: Rover's factory Hold ends a GUIDED run, unless it is off
    ("ardupilot-rover", {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0, "FS_ACTION": 2,
                         "FS_THR_ENABLE": 1}, ["FS_ACTION"]),
    ("ardupilot-rover", {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0, "FS_ACTION": 2,
                         "FS_THR_ENABLE": 0}, []),
    # copters: the battery failsafe must act (both default to a warning only)
    ("px4-copter", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5, "COM_RCL_EXCEPT": 4,
                    "COM_RC_IN_MODE": 0, "COM_LOW_BAT_ACT": 0}, ["COM_LOW_BAT_ACT"]),
    ("px4-copter", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5, "COM_RCL_EXCEPT": 4,
                    "COM_RC_IN_MODE": 0, "COM_LOW_BAT_ACT": 3}, []),
    ("ardupilot-copter", {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0, "FS_OPTIONS": 20,
                          "FS_THR_ENABLE": 1, "BATT_FS_LOW_ACT": 0}, ["BATT_FS_LOW_ACT"]),
    ("ardupilot-copter", {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0, "FS_OPTIONS": 20,
                          "FS_THR_ENABLE": 1, "BATT_FS_LOW_ACT": 2}, []),
    # ... and RC loss must not end GUIDED: Copter's factory FS_OPTIONS 16 returns home
    ("ardupilot-copter", {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0, "FS_OPTIONS": 16,
                          "FS_THR_ENABLE": 1, "BATT_FS_LOW_ACT": 2}, ["FS_OPTIONS"]),
    ("ardupilot-copter", {"GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0, "FS_OPTIONS": 16,
                          "FS_THR_ENABLE": 0, "BATT_FS_LOW_ACT": 2}, []),
])
def test_each_wrong_failsafe_setting_is_a_no_go_naming_the_parameter(flavour, params, bad):
    from swarm.field.preflight import EXPECTED

    failed = [name for name, test, _ in EXPECTED[flavour] if not test(params[name], params)]
    assert failed == bad
