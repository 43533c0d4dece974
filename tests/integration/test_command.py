"""`swarm command`: the operator's commands over a real Zenoh mesh to a SITL swarm left idle,
each agent's acknowledgement, and the replay protection."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import ZenohMesh, peer_config
from tests.conftest import ROOT
from tests.integration.procs import process

pytestmark = pytest.mark.integration
FIELD = ROOT / "configs" / "paper-field.toml"


def _command(eps: list[str], *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "swarm", "command", *args, "--listen", "tcp/127.0.0.1:0"]
    for e in eps:
        cmd += ["--connect", e]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


def _acks(mesh: ZenohMesh, seq: int, n: int, timeout_s: float = 5.0) -> list[msg.Ack]:
    got: list[msg.Ack] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        got += [m for m in (msg.decode(d) for _, d in mesh.poll())
                if isinstance(m, msg.Ack) and m.seq == seq]
        time.sleep(0.02)  # the subscriber's queue: a bounded wait
    return got


def test_commands_are_acknowledged_and_replays_refused(tmp_path):
    out = tmp_path / "run"
    with process([sys.executable, "-m", "swarm", "sitl", str(FIELD), "--duration", "15",
                  "--out", str(out), "--no-start"], stop_timeout_s=30) as p:
        rec = out / "recording.jsonl"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # the swarm is up once it sends telemetry
            if rec.exists() and '"Telemetry"' in rec.read_text():
                break
            assert p.poll() is None
            time.sleep(0.2)
        eps = [json.loads((out / "zenoh" / f"agent_{i}.json5").read_text())["listen"]
               ["endpoints"][0] for i in range(1, 6)]
        start = _command(eps, "start", "--config", str(FIELD))
        assert start.returncode == 0, start.stdout + start.stderr
        assert "start: accepted by all 5" in start.stdout
        hold2 = _command(eps, "hold", "--agent", "2", "--swarm", "paper-field")
        assert hold2.returncode == 0 and "holding" in hold2.stdout, hold2.stdout
        nobody = _command(eps, "hold", "--agent", "9", "--swarm", "paper-field", "--timeout",
                          "1.5")
        assert nobody.returncode == 1
        assert "NOT accepted by agent 9 (no answer: nothing within 1.5 s)" in nobody.stdout
        # a replayed (older) and a stale command from the operator are refused, saying why
        with ZenohMesh(peer_config(["tcp/127.0.0.1:0"], eps)) as mesh:
            mesh.subscribe(keys.ack("paper-field", "*"), impaired=False)
            now = time.time()
            for seq, t_s in ((5, now), (int(now * 1000) + 10**6, now - 60.0)):
                mesh.put(keys.command("paper-field", 3), msg.encode(msg.Command(
                    msg.SCHEMA_VERSION, seq, t_s, "stop", 3, 0.0, "operator")))
                a = _acks(mesh, seq, 1)
                assert len(a) == 1 and not a[0].accepted, a
                assert a[0].reason.startswith("replayed" if seq == 5 else "stale"), a[0]
        stop = _command(eps, "estop", "--config", str(FIELD))
        assert stop.returncode == 0, stop.stdout
        assert stop.stdout.count("stopped") == 5, stop.stdout  # rovers: stopped and disarmed
    # each agent's telemetry log: what it received and what it sent
    dump = subprocess.run([str(Path(sys.executable).parent / "mavlogdump.py"), "--types",
                           "SET_POSITION_TARGET_LOCAL_NED,GLOBAL_POSITION_INT",
                           str(out / "logs" / "agent_3.tlog")], capture_output=True, text=True,
                          timeout=60)
    assert "SET_POSITION_TARGET_LOCAL_NED" in dump.stdout and "GLOBAL_POSITION_INT" in dump.stdout
    log3 = (out / "logs" / "agent_3.log").read_text()
    assert "command stop from operator refused: replayed" in log3
    assert "EMERGENCY STOP from operator" in log3
