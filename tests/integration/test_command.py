"""The operator's console on a secured SITL swarm left idle (the rendered bundles of
configs/fleet-local.toml: mTLS, ACL, signed MAVLink): ``swarm command`` with the operator's
identity and each agent's acknowledgement, ground truth of every action, a vehicle identity's
command refused by the mesh, replayed and stale commands refused, the emergency stop's
latency; meanwhile ``swarm monitor --foxglove --mcap`` serves a real WebSocket client, and the
run's MCAP and every agent's .tlog are read back with their own readers."""

from __future__ import annotations

import json
import math
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from swarm.field import command
from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import FileConfig, ZenohMesh
from tests.conftest import ROOT
from tests.integration.procs import process, stop

# alone: a swarm or a CPU load of its own, run one at a time (make test)
pytestmark = [pytest.mark.integration, pytest.mark.alone]
MOVING_M_S = 0.2
STOPPED_M_S = 0.05


def _swarm(*args: str, timeout_s: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm", *args], capture_output=True,
                          text=True, timeout=timeout_s)


class Watch:
    """The test's own operator session: every agent's newest state, phase and acks."""

    def __init__(self, mesh: ZenohMesh) -> None:
        self.mesh = mesh
        self.speed: dict[int, float] = {}
        self.phase: dict[int, str] = {}
        self.acks: list[msg.Ack] = []

    def sample(self, key: str, data: bytes) -> None:
        m = msg.decode(data)
        if isinstance(m, msg.AgentState):
            self.speed[m.agent] = math.hypot(m.vx_m_s, m.vy_m_s)
        elif isinstance(m, msg.Telemetry):
            self.phase[m.agent] = m.mode
        elif isinstance(m, msg.Ack):
            self.acks.append(m)

    def until(self, cond, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for k, d in self.mesh.poll():
                self.sample(k, d)
            if cond():
                return
            time.sleep(0.02)  # samples queue in the subscriber: a bounded wait
        pytest.fail(f"not within {timeout_s} s: {what} (speeds {self.speed}, "
                    f"phases {self.phase})")


class FoxgloveClient(threading.Thread):
    """A Foxglove WebSocket client (subprotocol foxglove.sdk.v1, the SDK server's):
    subscribes to every advertised channel and keeps what arrives per topic."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.channels: dict[int, dict] = {}
        self.data: dict[str, list[bytes]] = {}
        self.times: dict[str, list[float]] = {}  # each message's log time, s
        self.error: str | None = None

    def run(self) -> None:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect

        try:
            with connect(self.url, subprotocols=["foxglove.sdk.v1"],
                         open_timeout=10) as ws:
                while True:
                    frame = ws.recv(timeout=15)
                    if isinstance(frame, str):
                        m = json.loads(frame)
                        if m.get("op") == "advertise":
                            new = [c for c in m["channels"] if c["id"] not in self.channels]
                            self.channels.update({c["id"]: c for c in new})
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": c["id"], "channelId": c["id"]} for c in new]}))
                    elif frame[0] == 0x01:  # message data: sub id, log time, payload
                        sub, t_ns = struct.unpack_from("<IQ", frame, 1)
                        topic = self.channels[sub]["topic"]
                        self.data.setdefault(topic, []).append(bytes(frame[13:]))
                        self.times.setdefault(topic, []).append(t_ns * 1e-9)
        except ConnectionClosed:
            pass  # the monitor ended its --once window
        except Exception as exc:  # reported by the test, not lost in the thread
            self.error = repr(exc)

    def newest(self, topic: str) -> dict | None:
        rows = self.data.get(topic)
        return json.loads(rows[-1]) if rows else None

    def until(self, cond, timeout_s: float, what: str) -> None:
        """Wait for cond() on what this client's thread has received (a deadline, not a
        guess at how long the swarm takes)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if cond():
                return
            time.sleep(0.05)  # the receiving thread fills data; the deadline decides
        pytest.fail(f"Foxglove: not within {timeout_s} s: {what}")


def _truth(out: Path, i: int) -> list[tuple[float, float, bool]]:
    """(t, speed, armed) of a mock's ground truth."""
    lines = (out / "logs" / f"mock_{i}.truth.csv").read_text().splitlines()
    hdr = lines[0].split(",")
    rows = [dict(zip(hdr, ln.split(","))) for ln in lines[1:]]
    return [(float(r["t_s"]), abs(float(r["v_m_s"])), r["armed"] == "1") for r in rows]


def _speed_at(rows, t0: float) -> float:
    return min(rows, key=lambda r: abs(r[0] - t0))[1]


def _stopped_after(rows, t0: float) -> float | None:
    """The time after t0 from which the vehicle stays below STOPPED_M_S, or None."""
    after = [r for r in rows if r[0] >= t0]
    for k, r in enumerate(after):
        if all(x[1] < STOPPED_M_S for x in after[k:]):
            return r[0] - t0
    return None


def test_operator_commands_on_a_secured_swarm(tmp_path):
    b = tmp_path / "bundles"
    r = _swarm("deploy", "render", str(ROOT / "configs" / "fleet-local.toml"), "--out", str(b),
               "--install-prefix", str(b))
    assert r.returncode == 0, r.stderr
    field = str(b / "rover1" / "scenario.toml")
    operator = ["--zenoh", str(b / "operator" / "zenoh.json5"), "--listen", "tls/127.0.0.1:0"]
    # a fleet member's certificate in a config without its own ACL: only the others' ACL
    # stands between it and the command keys
    attacker = json.loads((b / "rover2" / "zenoh.json5").read_text())
    attacker.pop("access_control")
    attacker["listen"]["endpoints"] = ["tls/127.0.0.1:0"]
    # ... dialing every vehicle, as an attacker would (its bundle dials only those after it)
    attacker["connect"]["endpoints"] = json.loads(
        (b / "operator" / "zenoh.json5").read_text())["connect"]["endpoints"]
    (tmp_path / "attacker.json5").write_text(json.dumps(attacker))
    out = tmp_path / "run"
    with process([sys.executable, "-m", "swarm", "sitl", field, "--duration", "90", "--out",
                  str(out), "--bundles", str(b), "--no-start"], stop_timeout_s=60) as sitl, \
            ZenohMesh(FileConfig(b / "operator" / "zenoh.json5", ["tls/127.0.0.1:0"])) as op:
        op.subscribe(keys.everything("paper-field"), impaired=False)
        w = Watch(op)
        w.until(lambda: len(w.phase) == 5 or sitl.poll() is not None, 60, "the idle swarm up")
        assert set(w.phase.values()) == {"idle"}, w.phase
        mon_log = tmp_path / "monitor.err"
        mon = subprocess.Popen([sys.executable, "-m", "swarm", "monitor", "--config", field,
                                *operator, "--once", "90", "--foxglove", "0", "--mcap",
                                str(tmp_path / "monitor.mcap")],
                               stdout=open(tmp_path / "monitor.out", "w"),  # noqa: SIM115
                               stderr=open(mon_log, "w"), start_new_session=True)  # noqa: SIM115
        try:
            url = None
            deadline = time.monotonic() + 30
            while url is None and time.monotonic() < deadline and mon.poll() is None:
                for ln in mon_log.read_text().splitlines():
                    if ln.startswith("Foxglove: open ws://"):
                        url = ln.split()[2]
                time.sleep(0.1)  # the monitor's start-up; it writes the URL once serving
            assert url, mon_log.read_text()
            fox = FoxgloveClient(url)
            fox.start()

            start = _swarm("command", "start", "--config", field, *operator)
            assert start.returncode == 0, start.stdout + start.stderr
            assert "start: accepted by all 5" in start.stdout
            w.until(lambda: len(w.speed) == 5 and min(w.speed.values()) > MOVING_M_S, 30,
                    "every vehicle moving after start")

            # rover2's session is on the mesh (it sees the agents' liveliness: --swarm alone
            # addresses the agents alive) but its command reaches nobody
            forged = _swarm("command", "hold", "--swarm", "paper-field", "--zenoh",
                            str(tmp_path / "attacker.json5"), "--timeout", "2")
            assert forged.returncode == 1, forged.stdout + forged.stderr
            assert sum(ln.split()[1:3] == ["no", "answer"] for ln in forged.stdout.splitlines()
                       if ln.strip()[:1].isdigit()) == 5, forged.stdout
            w.until(lambda: set(w.phase.values()) == {"running"}, 3, "nobody held by rover2")

            hold2 = _swarm("command", "hold", "--agent", "2", "--config", field, *operator)
            assert hold2.returncode == 0 and "holding" in hold2.stdout, hold2.stdout
            w.until(lambda: w.speed[2] < STOPPED_M_S and w.phase[2] == "holding", 3,
                    "vehicle 2 holding")
            assert all(ph == "running" for i, ph in w.phase.items() if i != 2), w.phase

            # a replayed (older) and a stale command from the operator are refused, saying why
            now = time.time()
            for seq, t_s in ((5, now), (int(now * 1000) + 10**6, now - 60.0)):
                op.put(keys.command("paper-field", 3), msg.encode(msg.Command(
                    msg.SCHEMA_VERSION, seq, t_s, "stop", 3, 0.0, "operator")))
                w.until(lambda s=seq: any(a.seq == s for a in w.acks), 5, f"ack of {seq}")
                a = next(a for a in w.acks if a.seq == seq)
                assert not a.accepted, a
                assert a.reason.startswith("replayed" if seq == 5 else "stale"), a
            assert w.phase[3] == "running", w.phase

            stop1 = _swarm("command", "stop", "--agent", "1", "--config", field, *operator)
            assert stop1.returncode == 0, stop1.stdout
            t_stop1 = time.time()

            t_estop = time.time()
            ok, answers = command.send_on(op, "paper-field", "estop", expected=[1, 2, 3, 4, 5],
                                          timeout_s=3.0, observe=w.sample)
            assert ok, answers
            assert max(a.latency_s for a in answers) < 1.0, answers
            # the monitor's window ends once it has shown all of it (not at a fixed 30 s that a
            # slow machine ran out of before the emergency stop): every vehicle disarmed and the
            # estop in its log, then SIGTERM, on which --once renders its snapshot and exits
            fox.until(lambda: all((a := fox.newest(f"/agent/{i}")) is not None and not a["armed"]
                                  for i in range(1, 6))
                      and b"estop" in b"".join(fox.data.get("/log", [])), 30,
                      "every vehicle disarmed and the estop logged")
            mon.send_signal(signal.SIGTERM)
            mon.wait(timeout=40)
            assert mon.returncode == 0, mon_log.read_text()
        finally:
            stop(mon)
        fox.join(timeout=20)
    assert fox.error is None, fox.error
    snapshot = (tmp_path / "monitor.out").read_text()

    # ground truth: vehicle 1 stopped and disarmed on its command; after the emergency stop
    # every vehicle brakes at once: at rest within the command's latency (< 0.3 s) plus its
    # braking time at the vehicle's deceleration limit (the mocks': the scenario's
    # max_accel) plus the response lag's tail; and disarmed (rovers)
    from swarm.config import load_scenario

    decel = load_scenario(field).vehicle.max_accel_m_s2
    for i in range(1, 6):
        rows = _truth(out, i)
        t_ref = t_stop1 if i == 1 else t_estop
        took = _stopped_after(rows, t_ref)
        bound = 0.3 + _speed_at(rows, t_ref) / decel + 0.4
        assert took is not None and took < bound, (i, took, bound)
        assert not rows[-1][2], f"vehicle {i} still armed"

    # Foxglove: the advertised channels with plausible data
    topics = {c["topic"] for c in fox.channels.values()}
    want = ({f"/vehicle/{i}/fix" for i in range(1, 6)} | {f"/agent/{i}" for i in range(1, 6)}
            | {"/target/fix", "/formation", "/swarm", "/log", "/edge/3_0"})
    assert want <= topics, topics
    assert want <= set(fox.data), set(fox.data)
    agent3 = [json.loads(d) for d in fox.data["/agent/3"]]
    assert {"idle", "running"} <= {a["phase"] for a in agent3}
    assert all(a["fix_type"] == 6 and a["battery_pct"] > 0 for a in agent3)
    edge = [json.loads(d) for d, t in zip(fox.data["/edge/3_0"], fox.times["/edge/3_0"])
            if t < t_stop1]  # after the stops the target leaves: the limit is released
    assert edge and all(e["d_min_m"] < e["d_m"] < e["d_max_m"] for e in edge), edge[:3]
    logs = b"".join(fox.data["/log"])
    assert b"estop" in logs and b"accepted" in logs

    # the monitor's snapshot: mode, arming, battery, GNSS and STATUSTEXT of every agent
    rows = [ln for ln in snapshot.splitlines() if ln.strip().startswith("│")]
    for i in range(1, 6):
        row = next(ln for ln in rows if ln.split("│")[1].strip() == str(i))
        assert "disarmed" in row and "%" in row and "fix 6" in row, row
        assert row.split("│")[13].strip(), f"no STATUSTEXT for agent {i}: {row}"
    assert "last STATUSTEXT" in snapshot and "largest distance error" in snapshot

    # the run's MCAP and the monitor's, read back with the mcap reader: every channel
    from mcap.reader import make_reader

    for path in (out / "run.mcap", tmp_path / "monitor.mcap"):
        with open(path, "rb") as fh:
            seen = {ch.topic for _, ch, _ in make_reader(fh).iter_messages()}
        assert want <= seen, (path, want - seen)

    # every agent's .tlog read by mavlogdump: both directions for the pymavlink agents, what
    # the autopilot sent (re-encoded from MAVSDK's MavlinkDirect) for rover5's MAVSDK agent
    for i in range(1, 6):
        dump = subprocess.run([str(Path(sys.executable).parent / "mavlogdump.py"), "--types",
                               "SET_POSITION_TARGET_LOCAL_NED,HEARTBEAT,GLOBAL_POSITION_INT",
                               str(out / "logs" / f"agent_{i}.tlog")], capture_output=True,
                              text=True, timeout=60)
        assert "HEARTBEAT" in dump.stdout and "GLOBAL_POSITION_INT" in dump.stdout, i
        if i < 5:
            assert "SET_POSITION_TARGET_LOCAL_NED" in dump.stdout
    log3 = (out / "logs" / "agent_3.log").read_text()
    assert "command stop from operator refused: replayed" in log3
    assert "EMERGENCY STOP from operator" in log3
