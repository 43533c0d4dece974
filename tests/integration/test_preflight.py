"""`swarm preflight BUNDLE` on purpose-built good and bad setups, over a secured mesh."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.integration.procs import mock_vehicle, process

# alone: a swarm or a CPU load of its own, run one at a time (make test)
pytestmark = [pytest.mark.integration, pytest.mark.alone]


@pytest.fixture(scope="module")
def bundles(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bundles")
    r = subprocess.run([sys.executable, "-m", "swarm", "deploy", "render",
                        str(ROOT / "configs" / "fleet-local.toml"), "--out", str(out),
                        "--install-prefix", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return out


def env(b: Path) -> dict[str, str]:
    from swarm.field.preflight import read_env

    return read_env(b / "agent.env")


def setup(stack: ExitStack, bundles: Path, *, mock1_extra=(), agent2=True, agent2_extra=(),
          scenario2: Path | None = None, factory1: bool = False) -> None:
    """Vehicle 1's mock (preflight connects to it; ``factory1``: on PX4's own defaults, not the
    swarm's failsafes), neighbour 2 (mock + agent), the target."""
    port1 = env(bundles / "rover1")["SWARM_VEHICLE"].rsplit(":", 1)[1]
    stack.enter_context(mock_vehicle(1, "px4", [f"udpout:127.0.0.1:{port1}"], start=None,
                                     extra=["--config", str(bundles / "rover1" / "scenario.toml"),
                                            "--agent", "1", *mock1_extra], factory=factory1))
    if agent2:
        e2 = env(bundles / "rover2")
        port2 = e2["SWARM_VEHICLE"].rsplit(":", 1)[1]
        stack.enter_context(mock_vehicle(2, "px4", [f"udpout:127.0.0.1:{port2}"], start=None,
                                         extra=["--config", str(bundles / "rover2" /
                                                               "scenario.toml"), "--agent", "2"]))
        stack.enter_context(process([
            sys.executable, "-m", "swarm", "agent",
            str(scenario2 or bundles / "rover2" / "scenario.toml"), "--agent", "2",
            "--vehicle", e2["SWARM_VEHICLE"], "--zenoh", str(bundles / "rover2" / "zenoh.json5"),
            *agent2_extra]))
    stack.enter_context(process([sys.executable, "-m", "swarm", "target",
                                 str(bundles / "rover1" / "scenario.toml"), "--zenoh",
                                 str(bundles / "target" / "zenoh.json5")]))


def preflight(bundles: Path, *extra: str) -> subprocess.CompletedProcess:
    # no synchronisation by sleeping: preflight itself waits up to 10 s for the autopilot and
    # listens 4 s on the mesh
    return subprocess.run([sys.executable, "-m", "swarm", "preflight", str(bundles / "rover1"),
                           "--wait", "4", *extra], capture_output=True, text=True, timeout=90)


def test_good_setup_is_go(bundles):
    """A PX4 rover out of the box: no fence before its agent runs, at most RO_SPEED_LIM
    1.8 m/s on its airframe's parameters, and the firmware's failsafes (a setpoint loss puts
    it in Position mode, COM_OBL_RC_ACT 0; an RC loss in offboard is not excepted,
    COM_RCL_EXCEPT 0): four no-gos naming them; --install-fence puts the fence there as the
    agent would, --apply-params writes the bundle's parameter file (the scenario's limits and
    the failsafes, each read back), and everything is a go."""
    with ExitStack() as st:
        setup(st, bundles, factory1=True)
        before = preflight(bundles)
        r = preflight(bundles, "--install-fence", "--apply-params")
    assert before.returncode == 1 and "NO-GO: 4 check(s) failed" in before.stdout, before.stdout
    assert "geofence on the vehicle: 0 vertices (differs)" in before.stdout
    nogo = before.stdout.split("NO-GO:", 1)[1]
    assert "param COM_OBL_RC_ACT: 0" in nogo and "param COM_RCL_EXCEPT: 0" in nogo, nogo
    assert re.search(r"speed limit: 1\.80 m/s \(RD_WHEEL_TRACK 0\.6, RO_MAX_THR_SPEED 3\.48, "
                     r"RO_SPEED_LIM 1\.8, RO_YAW_RATE_CORR 1\)", before.stdout), before.stdout
    assert r.returncode == 0, r.stdout + r.stderr
    assert "GO: every check passed" in r.stdout
    for row in ("autopilot heartbeat", "autopilot pre-arm checks", "param COM_OF_LOSS_T",
                "neighbour 2",
                "scenario hash of 2", "clock offset to 2", "target",
                "swarm check at actual positions", "GNSS fix", "GNSS accuracy", "EKF origin",
                "geofence install", "geofence on the vehicle", "param GF_ACTION",
                "drive setup", "turning", "turn ramp"):
        assert row in r.stdout
    # 5 limits and 2 failsafes written; COM_OF_LOSS_T 1, MAV_FWDEXTSP 1 (the firmware's) and
    # RO_ACCEL_LIM 3 were the vehicle's already
    assert re.search(r"parameters applied +7 written, read back; 3 already set", r.stdout), \
        r.stdout
    assert re.search(r"braking +3 m/s\^2 \(RO_ACCEL_LIM 3, RO_DECEL_LIM 3\) +>= "
                     r"vehicle\.max_accel 3 m/s\^2 +ok", r.stdout), r.stdout
    assert re.search(r"speed limit +3\.00 m/s", r.stdout), r.stdout


@pytest.mark.parametrize("case, kwargs, reason", [
    ("wrong failsafe", {"mock1_extra": ["--param", "COM_OF_LOSS_T=5"]},
     r"param COM_OF_LOSS_T: 5 \(expected in \(0, 1\] s\)"),
    ("wrong RC-loss exception", {"mock1_extra": ["--param", "COM_RCL_EXCEPT=0"]},
     r"param COM_RCL_EXCEPT: 0 \(expected bit 2 \(Offboard\) set"),
    ("slow braking", {"mock1_extra": ["--param", "RO_DECEL_LIM=1"]},
     r"braking: 1 m/s\^2 \(RO_ACCEL_LIM 3, RO_DECEL_LIM 1\) \(expected >= "
     r"vehicle\.max_accel 3 m/s\^2\)"),
    ("rover not set up", {"mock1_extra": ["--param", "RO_YAW_RATE_LIM=0"]},
     r"drive setup: attitude control: RO_YAW_RATE_LIM is not set"),
    ("dead neighbour", {"agent2": False}, r"neighbour 2: not heard"),
    ("no first fix", {"agent2": False, "mock1_extra": ["--gnss-ttff", "60"]},
     r"autopilot position: system 1 is up but has no position within 10 s \(GNSS fix type 1"),
    ("clock offset", {"agent2_extra": ["--inject-clock-offset", "0.5"]},
     r"clock offset to 2: \+(49\d|50\d)\.\d ms"),  # 0.5 s, measured
    ("scenario hash", {"scenario2": "MODIFIED"}, r"scenario hash of 2"),
])
def test_bad_setups_are_no_go_with_their_cause(bundles, tmp_path, case, kwargs, reason):
    if kwargs.get("scenario2") == "MODIFIED":
        changed = tmp_path / "scenario.toml"
        changed.write_text((bundles / "rover2" / "scenario.toml").read_text()
                           .replace("edge_gain = 0.2", "edge_gain = 0.25"))
        kwargs = {"scenario2": changed}
    with ExitStack() as st:
        setup(st, bundles, **kwargs)
        r = preflight(bundles, "--install-fence")
    assert r.returncode == 1, r.stdout + r.stderr
    nogo = r.stdout.split("NO-GO:", 1)[1]
    assert re.search(reason, nogo), r.stdout


def test_fleet_preflight_over_the_mesh(bundles, tmp_path):
    """`swarm preflight --fleet` asks every running agent (idle secured swarm) for its report."""
    import json

    op = json.loads((bundles / "operator" / "zenoh.json5").read_text())
    op["listen"]["endpoints"] = []  # sitl's recorder already holds the operator's port
    opcfg = tmp_path / "operator.json5"
    opcfg.write_text(json.dumps(op))
    out = tmp_path / "run"
    with process([sys.executable, "-m", "swarm", "sitl", str(ROOT / "configs" /
                  "paper-field.toml"), "--bundles", str(bundles), "--no-start", "--duration", "40",
                  "--out", str(out)], stop_timeout_s=20) as p:
        rec = out / "recording.jsonl"
        seen: set[int] = set()
        n_nbrs = {1: 1, 2: 2, 3: 2, 4: 2, 5: 1}  # the paper's ring
        deadline = time.monotonic() + 60
        while len(seen) < 5 and time.monotonic() < deadline:
            # wait until every agent reports an offset to each of its neighbours
            assert p.poll() is None
            if rec.exists():
                # the recorder is still writing: only whole lines
                for line in rec.read_text().split("\n")[:-1]:
                    m = json.loads(line).get("msg", {})
                    if m.get("type") == "Telemetry" and \
                            len(m.get("clock_offsets_s", {})) == n_nbrs[m["agent"]]:
                        seen.add(m["agent"])
            time.sleep(0.2)
        assert len(seen) == 5, seen
        r = subprocess.run([sys.executable, "-m", "swarm", "preflight", "--fleet",
                            str(ROOT / "configs" / "fleet-local.toml"), "--zenoh", str(opcfg)],
                           capture_output=True, text=True, timeout=120)
    # the verdict and the failed checks first: CI's output may keep only the start
    assert r.returncode == 0, r.stdout.rpartition("\n\n")[2] + "\n" + r.stderr + r.stdout
    for v in ("rover1", "rover3", "rover5"):
        assert f"{v}: param" in r.stdout and f"{v}: scenario hash" in r.stdout
    assert "GO: every check passed" in r.stdout
