"""`swarm sitl` end to end: separate processes, real Zenoh on 127.0.0.1, real MAVLink over UDP."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarm.field.capacity import cpu_times, steal_share, throttled_s, throttled_share
from tests.conftest import ROOT
from tests.integration.procs import judge_timing, process, run_together

# alone: a swarm or a CPU load of its own, run one at a time (make test)
pytestmark = [pytest.mark.integration, pytest.mark.alone]
FIELD = ROOT / "configs" / "paper-field.toml"


def leftovers(marker: str) -> list[str]:
    """Command lines of live processes that mention marker (our out dir or config)."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if marker in cmd and "pytest" not in cmd:
            found.append(cmd)
    return found


def sitl(out: Path, config: Path, duration: float, *extra: str) -> dict:
    """The run's summary, and under ``host_steal`` the share of CPU time stolen meanwhile,
    under ``host_throttled`` the share of the time a CPU quota held us back."""
    c0, q0, t0 = cpu_times(), throttled_s(), time.monotonic()
    r = subprocess.run([sys.executable, "-m", "swarm", "sitl", str(config), "--duration",
                        str(duration), "--out", str(out), *extra], capture_output=True,
                       text=True, timeout=duration + 120)
    steal = steal_share(c0, cpu_times())
    throttled = throttled_share(q0, time.monotonic() - t0)
    assert (out / "summary.json").exists(), r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    s["host_steal"], s["host_throttled"] = steal, throttled
    return s


def _judge_timing(s: dict, claims: list[tuple[bool, str]]) -> None:
    """The run's claims that need real time (the enclosing's final error, the neighbours'
    estimates), judged after every other claim of the run (``judge_timing``)."""
    judge_timing(s["host_steal"], claims, s["host_throttled"])


def _report(s: dict) -> str:
    """What a failed convergence claim needs to be understood from CI's output alone."""
    edges = {e: round(x, 2) for e, x in s["final_abs_distance_error_m"].items()}
    agents = {i: (a["status"], a["missed_periods"], round(a["message_loss"] or 0.0, 3))
              for i, a in s["agents"].items()}
    running = {i: round(ph.get("running", float("nan")), 2) for i, ph in s["phases"].items()}
    return (f"final edge errors {edges}; per agent (status, missed periods, loss) {agents}; "
            f"RUNNING at (s from the start time) {running}; triangles flipped at the end "
            f"{s.get('flipped_at_end')}")


def _assert_limits(s: dict, out: Path) -> None:
    """Every hard limit held; otherwise everything CI's output needs to tell why (a violation
    seen in CI once could not be explained from its first sample alone): each agent's last
    telemetry before the violation, and the run's figures."""
    if s["hard_constraints_ok"]:
        return
    said: dict[int, str] = {}
    try:
        first = str(s.get("first_violation"))  # None when only NaNs broke the run
        t_bad = s["start_epoch_s"] + float(first.split("t = ")[1].split(" s")[0])
        edge = first.split()[1] if first.startswith("edge ") else ""
        for ln in (out / "recording.jsonl").read_text().splitlines():
            m = json.loads(ln).get("msg", {})
            if m.get("type") == "Telemetry" and m["t_s"] <= t_bad:
                # the agent's own view of the broken edge: a distance it believed (or a margin
                # it chose to spend) tells an estimate's error from the safety filter's trade
                seen = [f"; {edge} believed {e['d_m']:.3f} m, margin {e['margin_m']:.3f} m"
                        for e in m.get("edges", []) if e.get("name") == edge]
                said[m["agent"]] = (f"{m['t_s'] - s['start_epoch_s']:.2f} s {m['mode']}: "
                                    f"{m['reason']}{''.join(seen)}")
    except (OSError, ValueError, IndexError, KeyError, TypeError) as exc:
        said[0] = f"recording not read: {exc!r}"
    pytest.fail(f"{s['first_violation']}; host steal {s.get('host_steal', math.nan):.1%}, "
                f"throttled {s.get('host_throttled', math.nan):.1%}; "
                f"{_report(s)}; released {s['released_edges_s']}; unowned "
                f"{s['unowned_edges_s']}; phases {s['phases']}; each agent's telemetry just "
                f"before {said}")


def _check_clean_stop(s: dict, out: Path) -> None:
    assert s["all_stopped_within_s"] < 5.0
    assert not any(p["killed"] for p in s["processes"].values())
    assert leftovers(str(out)) == []


def _replays_exactly(out: Path, tmp_path: Path, timing: list[tuple[bool, str]]) -> None:
    """The recorded inputs of a PX4 (1), an ArduPilot (3) and a MAVSDK-driven (5) agent give
    its recorded setpoints again, bit for bit; another tuning on agent 3's inputs gives other
    setpoints and the what-if files. (Each replay costs about 7 s here; the four run at once.)
    The own state's age goes to ``timing`` (it needs a machine that holds real time)."""
    import csv
    import statistics

    from swarm.field import recording

    other = tmp_path / "other.toml"
    other.write_text(FIELD.read_text().replace("max_speed = 3.0 ", "max_speed = 2.0 "))
    replay = [sys.executable, "-m", "swarm", "replay", str(out), "--agent"]
    *plain, r = run_together([replay + [str(i)] for i in (1, 3, 5)]
                             + [replay + ["3", "--config", str(other), "--out",
                                          str(tmp_path / "whatif")]], timeout_s=180)
    steps = {}
    for i, p in zip((1, 3, 5), plain):
        assert p.returncode == 0, p.stdout + p.stderr
        steps[i] = int(p.stdout.split(":")[1].split()[0])
        # 45 s at 20 Hz: 900 periods when the loop keeps time (fewer, never under half, on a
        # starved machine: 664 of a 60 s run's 1200 in a CI run)
        assert steps[i] > 450 and " 0 setpoint mismatches" in p.stdout, p.stdout
        # each period starts on the vehicle's fresh position (through either backend): the
        # own state a step acts on is a few ms old, not up to a 50 ms stream period
        _, recorded = recording.read(out / "inputs" / f"agent_{i}.inputs")
        age = statistics.median([s.now - s.own.t_s for s in recorded if s.own is not None])
        timing.append((age < 0.01, f"agent {i}'s own state {age * 1000:.1f} ms old (median)"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "whatif" / "whatif.png").stat().st_size > 20_000
    with open(tmp_path / "whatif" / "whatif.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == steps[3]  # one row per recorded step
    # the comparison sees a different tuning: the slower one never goes beyond its 2 m/s
    assert sum(r["v_recorded"] != r["v_replayed"] for r in rows) > 100
    assert max(float(r["v_replayed"]) for r in rows) <= 2.0 < max(float(r["v_recorded"])
                                                                    for r in rows)


COPTERS = ROOT / "configs" / "paper-field-copters.toml"


def test_mixed_copters_enclose_in_their_layers_and_a_low_battery_one_returns(tmp_path):
    """Five copters, PX4 (1, 3, 5) and ArduCopter (2, 4) mocks: each takes off its own way to
    its layer. PX4 copter 3 drains its battery (COM_LOW_BAT_ACT = 3: return at the critical
    level): its own failsafe flies it home above every layer and lands it; its agent hands
    off (failsafe, RTL), its neighbours count it as gone, and every edge without it keeps its
    hard limits. The other four enclose holding their layers, and on land each lands and
    disarms. (One run for both claims: each copter run costs CI about 80 s.)"""
    from swarm.check import run_checks
    from swarm.config import load_scenario
    from swarm.scenario import build

    out = tmp_path / "run"
    s = sitl(out, COPTERS, 35, "--autopilot", "mixed", "--battery-drain", "3", "200",
             "--mock-param", "COM_LOW_BAT_ACT=3", "--mock-param", "RTL_RETURN_ALT=16")
    m = build(load_scenario(COPTERS))
    # the summary judges every edge without 3, and 3's edges from their release on
    _assert_limits(s, out)
    assert set(s["released_edges_s"]) == {"2_3", "3_4", "3_0"}, s["released_edges_s"]
    rest = {e: x for e, x in s["final_abs_distance_error_m"].items() if "3" not in e}
    # the target is back at its top speed (1.8 m/s) around 31 s: a copter behind it is held where it
    # can keep that speed toward it (the turn-around reserve and room to stop, rule 5), and its
    # target edge opens by up to what swarm check reports (0.267 m: 0.26-0.29 m measured at
    # 32 s, 0.12-0.21 m at the end, 35 s; it closes by 37 s); 0.1 m for the noise in the
    # target's estimated speed, which sets the reserve (pi / max_turn_rate s of it)
    lag = run_checks(m).trail_lag_m
    timing = [(max(rest.values()) < lag + 0.1,
               f"final edge errors without 3: {rest} (trailing lag {lag:.3f} m); {_report(s)}")]
    for i, alt in s["altitude"].items():
        assert alt["reached_layer_after_start_s"] is not None, (i, alt)
        assert alt["max_altitude_error_enclosing_m"] < 0.5, (i, alt)
    end = s["end"]
    assert end["command"] == "land" and end["all_disarmed_on_ground"], end
    for i, ph in s["phases"].items():
        assert ph["taking_off"] < ph["running"], (i, ph)
        # PX4 holds STARTING while it streams setpoints before OFFBOARD; an ArduCopter, armed
        # and GUIDED for its take-off, leaves it in the period it enters it, which the
        # recording may miss (found in a CI run: ArduCopter 4's phases without it)
        assert i not in ("1", "3", "5") or ph["taking_off"] < ph["starting"] < ph["running"], \
            (i, ph)
        assert i == "3" or "landing" in ph, (i, ph)
    # each autopilot's own way: PX4 switched to TAKEOFF, ArduCopter took off in GUIDED
    truth = (out / "logs" / "mock_1.truth.csv").read_text()
    assert ",TAKEOFF," in truth and ",LAND," in truth
    truth2 = (out / "logs" / "mock_2.truth.csv").read_text()
    assert ",TAKEOFF," not in truth2 and ",GUIDED," in truth2 and ",LAND," in truth2
    rows = _truth(out, 3)
    rtl = [r for r in rows if r["mode"] == "RTL"]
    assert rtl, "no return"
    t_rtl = rtl[0]["t"]
    # the failsafe came during the enclosing, after the start
    assert s["start_epoch_s"] < t_rtl < s["start_epoch_s"] + 30
    # it brakes (1 s), climbs, and flies home above every layer (12 m + the 2 m separation)
    moving = [r for r in rtl if r["v"] > 0.5 and r["t"] > t_rtl + 1.0]
    assert moving and min(r["z"] for r in moving) > 14.0
    last = rows[-1]
    assert not last["armed"] and last["z"] < 0.1
    home = m.scenario.agents[2].position_m
    assert math.hypot(last["x"] - home[0], last["y"] - home[1]) < 1.5
    reasons = [json.loads(ln)["msg"].get("reason", "") for ln in
               (out / "recording.jsonl").read_text().splitlines()
               if '"agent": 3' in ln and "Telemetry" in ln]
    assert any("autopilot took over (failsafe): mode RTL" in r for r in reasons)
    assert _min_margins(out, exclude={n: t_rtl - s["start_epoch_s"] for n in m.names
                                      if "3" in n}, config=COPTERS) > 0.0
    _check_clean_stop(s, out)
    _judge_timing(s, timing)


def test_plain_gnss_with_limits_widened_for_it_keeps_every_limit(tmp_path):
    """Receivers of 1-3 m (preset gnss, biases wandering over minutes) on every mock and the
    tracker: paper-field is a no-go for them (swarm check), paper-field-gnss runs clean."""
    out = tmp_path / "run"
    s = sitl(out, ROOT / "configs" / "paper-field-gnss.toml", 20, "--autopilot", "mixed")
    _assert_limits(s, out)
    assert s["min_hard_margin_m"] > 0.0
    for a in s["agents"].values():
        assert (a["gnss"]["fix_type"], a["gnss"]["h_acc_m"]) == (3, 1.5), a["gnss"]
    _check_clean_stop(s, out)


def test_a_target_leaving_the_fence_holds_the_swarm_inside_it(tmp_path):
    """The agents fly fence_exit.toml (its planned path stays inside); the tracker mock drives
    the paper's faster target, which comes within the agents' enclosing ring (9.21 m) of the
    fence at about 19 s and leaves it at 28 s: every agent holds from 19 s, the ones in the
    target's way getting off its line (controller rules 8, 9), every vehicle stays inside on
    ground truth, no autopilot's breach action fires, and no limit is violated (the target
    edges' upper limits released from 19 s, as the agents release them)."""
    cfg = ROOT / "tests" / "configs"
    out = tmp_path / "run"
    s = sitl(out, cfg / "fence_exit.toml", 40, "--autopilot", "mixed", "--target-config",
             str(cfg / "fence_exit_target.toml"))
    f = s["fence"]
    assert f["enclosure_ended_s"] == pytest.approx(19.0, abs=1.5), f  # 9.21 m from the fence
    assert f["target_left_fence_s"] == pytest.approx(28.0, abs=1.5), f
    assert f["vehicles_inside"], f
    _assert_limits(s, out)
    for i in range(1, 6):
        log = (out / "logs" / f"agent_{i}.log").read_text()
        assert "fence of 4 vertices uploaded and read back" in log
        assert "hold none -> fence_target: holding: target closer than 9.21 m to the " \
            "geofence (the enclosure no longer fits)" in log
    # from the start on (before it, an ArduPilot rover is in its power-on MANUAL)
    modes = {}
    for i in range(1, 6):
        rows = _truth(out, i)
        first = next(k for k, r in enumerate(rows) if r["mode"] in ("OFFBOARD", "GUIDED"))
        modes[i] = {r["mode"] for r in rows[first:]}
    assert all(m <= {"HOLD", "OFFBOARD", "GUIDED"} for m in modes.values()), modes
    _check_clean_stop(s, out)


def test_lossy_delayed_mesh_keeps_hard_limits(tmp_path):
    cfg = tmp_path / "lossy.toml"
    cfg.write_text(FIELD.read_text() + "\n[network]\ndelay_ms = 100\njitter_ms = 10\n"
                   "loss = 0.2\nseed = 3\n")
    out = tmp_path / "run"
    s = sitl(out, cfg, 20)  # the start transient, the hardest part, is in the first 20 s
    _assert_limits(s, out)
    losses = [a["message_loss"] for a in s["agents"].values() if a["message_loss"] is not None]
    assert losses and sum(losses) / len(losses) > 0.1  # the impairment was applied
    _check_clean_stop(s, out)
    # ... and not much more lost: a starved host loses more (0.33-0.35 seen at 18.5 % steal)
    _judge_timing(s, [(sum(losses) / len(losses) < 0.3, f"message loss {losses} (20 % set)")])


def test_killed_agent_neighbours_hold(tmp_path):
    out = tmp_path / "run"
    s = sitl(out, FIELD, 16, "--kill-agent", "3", "--kill-at", "10")
    killed = s["start_epoch_s"] + s["killed_at_s"]
    seen = {}
    with open(out / "recording.jsonl") as fh:
        for line in fh:
            r = json.loads(line)
            m = r.get("msg", {})
            if m.get("type") == "Telemetry" and m["agent"] in (2, 4) and \
                    "neighbour 3 left" in m["reason"]:
                seen.setdefault(m["agent"], r["rx"])
    assert set(seen) == {2, 4}, seen
    took = {k: round(v - killed, 2) for k, v in seen.items()}
    # every edge keeps its limits but the dead vehicle's own target edge: its PX4 vehicle holds
    # where it is and nobody controls both ends (found: 3_0 at 15.02 m against 15 at 15.6 s,
    # 5.6 s after the kill, as the target moved on); its ring edges are the neighbours' to keep
    assert _min_margins(out, exclude={"3_0": s["killed_at_s"]}) > 0.0
    # the summary judges so too, from when the mesh saw agent 3 leave
    _assert_limits(s, out)
    assert set(s["unowned_edges_s"]) == {"3_0"}, s["unowned_edges_s"]
    assert leftovers(str(out)) == []
    # both neighbours said so within 2 s of the kill (Zenoh's liveliness: the closed socket)
    _judge_timing(s, [(all(t < 2.0 for t in took.values()), f"neighbour 3 left seen {took} s "
                                                              "after the kill")])


def test_rc_takeover_hands_the_vehicle_over_at_once(tmp_path):
    """The pilot of vehicle 2 switches to POSCTL at 8 s: from the first step its agent sees the
    mode (in PX4's next heartbeat), it stops streaming, says who took over, never re-enters
    OFFBOARD; the others keep every hard limit and nothing collides."""
    from swarm.field import recording

    out = tmp_path / "run"
    s = sitl(out, FIELD, 14, "--takeover", "2", "--takeover-at", "8")
    # vehicle 2's own target edge is the pilot's from 8 s: the mock in POSCTL holds where it is
    # and nobody in the swarm controls either end (found: 2_0 at 0.794 m against 0.8 at 10.1 s,
    # the target driving onto it); its ring edges the neighbours release once they hear it left
    # (rule 7: no upper limit, the collision distance kept; found in CI: 1_2 at 12.22 m against
    # 12 at the end of the run, the pilot holding 2 while 1 followed the target). The summary
    # judges it so from the hand-off its agent published; checked here from the takeover on.
    _assert_limits(s, out)
    assert set(s["unowned_edges_s"]) == {"2_0"}, s["unowned_edges_s"]
    assert set(s["released_edges_s"]) <= {"1_2", "2_3", "2_0"}, s["released_edges_s"]
    assert _min_margins(out, exclude={"2_0": s["takeover_at_s"]},
                        released=s["released_edges_s"]) > 0.0
    assert s["collision_free"], (s["closest_vehicles"], s["min_vehicle_distance_m"])
    taken = s["start_epoch_s"] + s["takeover_at_s"]
    _, steps = recording.read(out / "inputs" / "agent_2.inputs")
    steps = [st for st in steps if st.own is not None]
    ran = [st for st in steps if st.own.guided]
    after = [st for st in steps if st.now > ran[-1].now]
    assert ran and after and after[0].own.mode == "POSCTL" and after[0].own.mode_class == "pilot"
    assert not any(st.stream for st in after)  # hands off from the first step that saw it
    # PX4 shows the pilot's mode only in its next 1 Hz heartbeat (none is sent at a mode change,
    # streams/HEARTBEAT.hpp): up to 1 s, then one 50 ms period, on 2 busy cores
    assert after[0].now - taken < 1.3
    assert not any(st.own.guided for st in after)  # never fought back
    reasons = [json.loads(ln)["msg"].get("reason", "") for ln in
               (out / "recording.jsonl").read_text().splitlines()
               if '"agent": 2' in ln and "Telemetry" in ln]
    assert any("autopilot took over (pilot): mode POSCTL" in r for r in reasons)
    assert leftovers(str(out)) == []


def test_monitor_shows_every_agent(tmp_path):
    """The monitor command sitl prints, as printed, shows every agent; a wrong swarm name says
    nothing was heard; Ctrl-C (SIGINT) ends the run cleanly and says it was interrupted."""
    out = tmp_path / "run"
    with process([sys.executable, "-m", "swarm", "sitl", str(FIELD), "--duration", "60",
                  "--out", str(out)], stop_timeout_s=20) as p:
        rec = out / "recording.jsonl"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait for the swarm's first telemetry
            if rec.exists() and '"Telemetry"' in rec.read_text():
                break
            assert p.poll() is None
            time.sleep(0.2)
        from swarm.field.sitl import monitor_command

        printed = monitor_command(FIELD, out / "zenoh" / "recorder.json5", secure=False)
        args = [sys.executable, "-m", *printed.split(), "--once", "3"]
        r = subprocess.run(args, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        wrong = subprocess.run(args[:4] + ["--swarm", "no-such-swarm"] + args[4:],
                               capture_output=True, text=True, timeout=60)
        os.killpg(p.pid, signal.SIGINT)
        said = p.communicate(timeout=60)[0].decode()
    assert p.returncode == 130, said
    assert f"watch it with: {printed}" in said
    assert "sitl: interrupted at t = " in said and "verdict: INTERRUPTED" in said, said
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["end"]["all_disarmed_on_ground"]
    rows = [ln for ln in r.stdout.splitlines() if ln.strip().startswith("│")]
    shown = {ln.split("│")[1].strip() for ln in rows}
    assert {"1", "2", "3", "4", "5"} <= shown, r.stdout
    assert "running" in r.stdout
    # what the operator needs of each autopilot, and of the swarm
    assert "OFFBOARD armed" in r.stdout and "fix 6 0.02 m" in r.stdout, r.stdout
    assert "smallest margin" in r.stdout and "100 %" in r.stdout
    # a wrong swarm name is not an empty table
    assert wrong.returncode == 1 and "no agent heard from swarm 'no-such-swarm'" in wrong.stderr
    assert leftovers(str(out)) == []


def test_secured_mixed_fleet_converges(tmp_path):
    """The bundles of configs/fleet-local.toml: mTLS + ACL mesh, signed MAVLink for the pymavlink
    vehicles, PX4 rovers 1, 2 and 5 (5 on MAVSDK) steering by velocity, ArduPilot 3 and 4 by
    turn rate, each mock booted at its start with its own EKF origin and an RTK receiver (the
    scenario's preset), the target a tracker mock read over MAVLink. They drive off together at
    the start time and enclose it within 0.3 m on ground truth, inside the fence; at the end
    each stops and disarms; every agent's recorded inputs replay to its setpoints bit for bit.
    Each mock boots with its bundle's autopilot parameter file, as a vehicle set up from it.
    (One run for the secured and the mixed claims: each 60 s run cost CI 80 s. 45 s: on
    paper-field.toml the largest edge error is under 0.1 m from about 36 s on, after the
    target's speed-up at 31 s; measured 2026-12-25 on a 60 s `make run`.)"""
    b = tmp_path / "bundles"
    r = subprocess.run([sys.executable, "-m", "swarm", "deploy", "render",
                        str(ROOT / "configs" / "fleet-local.toml"), "--out", str(b),
                        "--install-prefix", str(b)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "run"
    s = sitl(out, FIELD, 45, "--bundles", str(b))
    _assert_limits(s, out)
    # from about 5 m at the start; measured 0.09-0.17 m when the agents missed under 10 periods
    # in the minute, 0.21-0.23 m when this machine was slower (45-110 missed, 4-7 % message
    # loss, the same tree): the tracking error follows the lateness, the claim is the enclosing
    # (judged last, with the estimates)
    timing = [(s["final_max_abs_distance_error_m"] < 0.3, _report(s))]
    # they drove off together: every agent engaged before the start time (rule 14)
    assert all(ph["running"] < 0.0 for ph in s["phases"].values()), _report(s)
    assert s["target_source"].startswith("tracker mock over MAVLink")
    assert s["truth_source"]["target"] == "tracker mock ground truth"
    assert s["target_started_s"] is not None and abs(s["target_started_s"]) < 0.5
    for i, a in s["agents"].items():
        assert a["gnss"]["fix_type"] == 6 and a["gnss"]["h_acc_m"] == pytest.approx(0.02)
        timing.append((a["estimate_error_m"] < 0.2,
                       f"agent {i}'s estimate error {a['estimate_error_m']:.3f} m"))
        assert a["loop_jitter_s"] is not None and a["missed_periods"] is not None
    assert s["fence"]["vehicles_inside"] and s["fence"]["target_left_fence_s"] is None
    _check_clean_stop(s, out)
    # the recorder keeps up with the mesh (873 of a minute's messages seen at 18.5 % steal)
    timing.append((s["recorded_messages"] > 1000,
                   f"recorded messages {s['recorded_messages']} (> 1000)"))
    assert (out / "timeseries.csv").exists()
    for i in (1, 2, 3, 4):  # signing vehicles: every setpoint the agent sent was signed
        last = (out / "logs" / f"mock_{i}.log").read_text().strip().splitlines()[-1]
        assert "rejected unsigned: 0;" in last and "'setpoints': 0" not in last, last
    # every agent ran until the end, then stopped and disarmed on the end command
    assert all("running" in ph and "stopped" in ph for ph in s["phases"].values()), s["phases"]
    assert s["end"]["all_disarmed_on_ground"], s["end"]
    # each mock carried its bundle's parameter file: no agent found its autopilot short of
    # the scenario's [vehicle] (a bare PX4 SIH rover drives 1.8 m/s, an ArduPilot one brakes
    # at 1 m/s^2) nor unset up
    for i in range(1, 6):
        log = (out / "logs" / f"agent_{i}.log").read_text()
        assert "less than vehicle." not in log and "will not drive" not in log, log
    _replays_exactly(out, tmp_path, timing)
    _judge_timing(s, timing)


def _min_margins(out: Path, exclude: dict[str, float], config: Path = FIELD,
                 released: dict[str, float] | None = None) -> float:
    """The smallest margin to a hard limit of ``config`` over the run (ground truth at 50 Hz),
    each edge in ``exclude`` left out from that time (s from the start) on, and each in
    ``released`` held to its lower limit only from then on (controller rule 7: the neighbours
    release every edge to a vehicle that left the formation, a pilot's or a failsafe's, and keep
    only its collision distance)."""
    import numpy as np

    from swarm.config import load_scenario
    from swarm.scenario import build

    m = build(load_scenario(config))
    rows = (out / "timeseries.csv").read_text().splitlines()
    hdr = rows[0].split(",")
    data = np.array([[float(x) for x in r.split(",")] for r in rows[1:]])
    worst = np.inf
    t = data[:, hdr.index("t")]
    released = released or {}
    for k, name in enumerate(m.names):
        keep = t < exclude.get(name, np.inf)
        d = data[keep, hdr.index(f"d_{name}")]
        upper = np.where(t[keep] < released.get(name, np.inf), m.d_max[k] - d, np.inf)
        worst = min(worst, float(np.min(np.minimum(d - m.d_min[k], upper))))
    return worst


def _truth(out: Path, i: int) -> list[dict]:
    """A mock's ground-truth file (written for every sitl run)."""
    lines = (out / "logs" / f"mock_{i}.truth.csv").read_text().splitlines()
    hdr = lines[0].split(",")
    rows = []
    for ln in lines[1:]:
        r = dict(zip(hdr, ln.split(",")))
        rows.append({"t": float(r["t_s"]), "v": float(r["v_m_s"]), "z": float(r["z_m"]),
                     "x": float(r["x_m"]), "y": float(r["y_m"]), "mode": r["mode"],
                     "armed": r["armed"] == "1"})
    return rows


def test_a_stalled_and_a_frozen_agent_let_their_vehicles_failsafe(tmp_path):
    """Agent 1's control loop blocks at 5 s for 3 s (its process and transmit thread live);
    agent 4 is SIGSTOPped at 5 s for 3 s. Agent 1's link zeroes its setpoint (the vehicle stops
    at once) and stops the stream, agent 4's stream just stops (its transmit thread is frozen
    too); the PX4 vehicles' own failsafe (HOLD) acts within COM_OF_LOSS_T + 0.5 s of the last
    setpoint; then each agent
    finds its vehicle in HOLD and hands off; the swarm keeps every hard limit. (ArduPilot's
    GUID_TIMEOUT stop under the same watchdog: tests/integration/test_vehicle.py.)"""
    autopilot = "px4"
    out = tmp_path / "run"
    s = sitl(out, FIELD, 12, "--autopilot", autopilot, "--stall", "1", "5", "3", "--sigstop",
             "4", "5", "3")
    # every edge keeps its limits until its held vehicle's agent publishes the hand-off
    # (preempted, about 2.5 s after the fault); from then on that vehicle's edges are released
    # (controller rule 7: nobody chases a vehicle the autopilot has; the lower limits stay),
    # which the summary's check applies as the agents do (found: edge 4_5 opened to 12.17 m
    # against 12 m at the end of a run, 4 s after agent 4 handed off)
    _assert_limits(s, out)
    assert {"1_2", "1_0", "3_4", "4_5", "4_0"} <= set(s["released_edges_s"])
    assert min(s["released_edges_s"].values()) > 6.5
    # the last setpoint each vehicle got before the fault, from the agents' recordings
    from swarm.config import load_scenario
    from swarm.field import recording

    # the autopilot's timeout after the watchdog's zeros (2 periods + 2 periods), + 0.3 s
    bound = {"px4": 1.0, "ardupilot": 3.0}[autopilot] + 0.2 + 0.3
    decel = load_scenario(FIELD).vehicle.max_accel_m_s2
    for agent in (1, 4):
        _, steps = recording.read(out / "inputs" / f"agent_{agent}.inputs")
        steps = list(steps)
        k = max(i for i, st in enumerate(steps) if st.stream)  # the last setpoint it produced
        last = steps[k].now  # the agent's clock is the host's here
        assert steps[k + 1].now - last > 2.5  # the fault interrupted the loop right after it
        rows = _truth(out, agent)
        t_fs = next((r["t"] for r in rows if r["t"] > last and r["mode"] == "HOLD"), None)
        assert t_fs is not None and t_fs - last <= bound, (agent, t_fs and t_fs - last)
        if agent == 1:  # its transmit thread lived: the watchdog's zero setpoints stop it
            # at once, where the autopilot would drive the last setpoint for COM_OF_LOSS_T
            v0 = next(r["v"] for r in reversed(rows) if r["t"] <= last)
            rest = next((r["t"] for r in rows if r["t"] > last and abs(r["v"]) < 0.05), None)
            took = 2 * 0.05 + 0.1 + v0 / decel + 0.3  # watchdog, zeros, braking, lag's tail
            assert v0 > 0.3 and rest is not None and rest - last < took, (v0, rest, last)
        # and after the fault the agent found its vehicle in HOLD: hands off (PREEMPTED),
        # sending nothing more: PX4's setpoint-loss hold is a mode fallback that the next
        # setpoint ends (found: agent 4's link, thawed, sent its watchdog's zero setpoints and
        # took the vehicle back into OFFBOARD for COM_OF_LOSS_T)
        assert steps[-1].own.mode == "HOLD" and steps[-1].own.mode_class == "failsafe"
        after = [r["mode"] for r in rows if r["t"] > t_fs]
        assert "OFFBOARD" not in after, (agent, sorted(set(after)))
    assert leftovers(str(out)) == []


def test_a_one_way_link_lets_the_vehicle_failsafe_and_its_agent_hand_off(tmp_path):
    """From 4 s PX4 rover 2 hears nothing for 3 s while its telemetry still arrives: its
    COM_OF_LOSS_T failsafe holds it 1.0-1.3 s after the last setpoint it heard; its agent sees
    HOLD and hands off (stops streaming, failsafe); the other edges keep their limits."""
    from swarm.field import recording

    out = tmp_path / "run"
    s = sitl(out, FIELD, 10, "--deafen", "2", "4", "3")
    t_deaf = s["start_epoch_s"] + s["deafened_s"][0]
    rows = _truth(out, 2)
    t_hold = next(r["t"] for r in rows if r["t"] > t_deaf and r["mode"] == "HOLD")
    # COM_OF_LOSS_T after the last setpoint heard (up to one 50 ms period before the signal)
    assert 0.9 <= t_hold - t_deaf <= 1.4
    _, steps = recording.read(out / "inputs" / "agent_2.inputs")
    seen = [st for st in steps if st.own is not None and st.now > t_deaf
            and st.own.mode == "HOLD"]
    assert seen and seen[0].own.mode_class == "failsafe"
    assert not any(st.stream for st in steps if st.now >= seen[0].now)
    # PX4 heartbeats at 1 Hz and sends none early (the mock as PX4: streams/HEARTBEAT.hpp), and a
    # deaf vehicle drops the link's ask for one: HOLD is heard at the next heartbeat, up to 1 s
    # late, then one period (found: 0.64 s in a CI run; the bound was 0.5 s from when the mock
    # sent a heartbeat at every mode change, which PX4 does not)
    assert seen[0].now - t_hold < 1.0 + 0.1, seen[0].now - t_hold
    assert _min_margins(out, exclude={"2_0": s["deafened_s"][0]},
                        released=s["released_edges_s"]) > 0.0
    _check_clean_stop(s, out)


def test_an_external_vehicle_joins_a_sitl_run(tmp_path):
    """`--vehicle 5=URL`: agent 5 flies a vehicle sitl did not start (here an ArduPilot rover
    emulator started by the test, standing in for an autopilot's own SITL); the summary takes
    vehicle 5 from its agent's published states and says so. Vehicle 5 cold-starts (no GNSS
    fix for 6 s, ArduPilot's zero positions meanwhile, never to be taken for a position): its
    link waits for the fix, the swarm starts once it is up."""
    from tests.integration.procs import free_udp_port, mock_vehicle

    port, port4 = free_udp_port(), free_udp_port()
    out = tmp_path / "run"
    with mock_vehicle(5, "ardupilot", [f"udpout:127.0.0.1:{port}"], None, None,
                      extra=["--config", str(FIELD), "--agent", "5", "--gnss-ttff", "6"]), \
            mock_vehicle(4, "px4", [f"udpout:127.0.0.1:{port4}"], None, None,
                         extra=["--config", str(FIELD), "--agent", "4"]):
        s = sitl(out, FIELD, 20, "--vehicle", f"5=udpin:127.0.0.1:{port}",
                 "--vehicle", f"4=udpin:127.0.0.1:{port4}")
    assert s["truth_source"]["5"].startswith("agent telemetry")
    assert s["truth_source"]["1"] == "mock ground truth"
    assert "mock_5" not in s["processes"]
    _assert_limits(s, out)
    assert "running" in s["phases"]["5"]
    assert s["end"]["vehicles"]["5"]["disarmed_on_ground_after_s"] is not None
    # an autopilot out of the box, not tuned by sitl: its agent says what it plans with
    log5 = (out / "logs" / "agent_5.log").read_text()
    assert "slows its setpoint at 1 m/s^2" in log5
    assert ("changes its turn rate at most at 120 deg/s^2 (ATC_STR_ACC_MAX 120), less than "
            "vehicle.max_turn_accel_deg 360 deg/s^2") in log5
    # a PX4 rover on the SIH airframe's parameters: RO_SPEED_LIM 1.8 m/s
    log4 = (out / "logs" / "agent_4.log").read_text()
    assert "the autopilot drives at most 1.80 m/s turning at 90 deg/s" in log4, log4
    assert "will not drive" not in log4
    _check_clean_stop(s, out)
    # their cores planned with their autopilots' lower limits; a replay does too (found: the
    # recordings kept the inputs but not the limits, and both replays mismatched)
    replay = [sys.executable, "-m", "swarm", "replay", str(out), "--agent"]
    for p in run_together([replay + ["4"], replay + ["5"]], timeout_s=120):
        assert p.returncode == 0 and " 0 setpoint mismatches" in p.stdout, p.stdout + p.stderr
