"""``swarm preflight BUNDLE``: go/no-go on a companion computer before anything moves.

Checks, one table row each: the autopilot link and heartbeat; the vehicle kind (HEARTBEAT
autopilot + type against the fleet file) and mode list; the battery level; the autopilot's
own pre-arm verdict (SYS_STATUS) with its newest reason; the failsafe
parameters of that kind read back against what the agent expects; the autopilot's braking of
its setpoint against vehicle.max_accel, its turn-rate cap against vehicle.max_turn_rate and
its turn-rate ramp against vehicle.max_turn_accel_deg; position validity; the GNSS
fix type and accuracy against the scenario's margins; the EKF origin and its distance from the
site datum; the geofence read back against the scenario's and its breach action; the mesh
certificate's validity (more than two days left); every graph
neighbour and the target heard on the mesh with fresh data; the same scenario (sha256) on every
neighbour; clock offsets and their jitter to every neighbour; chrony's tracking report when
chrony is there; and ``swarm check`` at the actual positions. Exit 0 go, 1 no-go.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from swarm import check
from swarm.config import AgentConfig, Scenario, load_scenario, scenario_sha256
from swarm.errors import ConfigError, LinkError, MessageError, NoPositionYet
from swarm.field import geofence
from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import ZenohMesh
from swarm.scenario import build
from swarm.vehicle import param_file
from swarm.vehicle.flavours import param_text

# what the agent expects of the autopilot's failsafes: (parameter, test, description)
# PX4: COM_OF_LOSS_T and COM_OBL_RC_ACT from commander_params.c (the offboard-loss failsafe);
# COM_RCL_EXCEPT bit 2 = Offboard (RC loss ignored while offboard), COM_RC_IN_MODE 4 = no stick
# input (a swarm without a transmitter): either keeps an absent transmitter from failing every
# vehicle out of offboard at once. ArduPilot: GUID_TIMEOUT (Rover/Parameters.cpp); the GCS
# failsafe counts only heartbeats from SYSID_MYGCS, not the agent's, so FS_GCS_ENABLE must be 0
# (GUID_TIMEOUT is what catches a lost agent). ArduPilot's radio failsafe (FS_THR_ENABLE, on
# by default) leaves GUIDED on an RC loss unless ArduCopter's FS_OPTIONS bit 2 continues in
# Guided (events.cpp failsafe_radio_on_event); ArduRover has no such bit (failsafe.cpp
# failsafe_trigger) but FS_ACTION 0 takes no action, and a rover a pilot drives still stops
# (Mode::get_pilot_input: no throttle while the radio failsafe is on). FS_THR_ENABLE 0 (no
# radio failsafe: a swarm without transmitters) also does.
_PX4_OFFBOARD = [
    ("COM_OF_LOSS_T", lambda v, p: 0.0 < v <= 1.0, "in (0, 1] s"),
    ("COM_OBL_RC_ACT", lambda v, p: int(v) == 5, "5 (Hold)"),
    ("COM_RCL_EXCEPT", lambda v, p: int(v) & 4 or int(p.get("COM_RC_IN_MODE", 0)) == 4,
     "bit 2 (Offboard) set, or COM_RC_IN_MODE = 4"),
    ("COM_RC_IN_MODE", lambda v, p: 0 <= int(v) <= 4, "0-4 (reported)")]
_ARDUPILOT_GUIDED = [
    ("GUID_TIMEOUT", lambda v, p: 0.0 < v <= 3.0, "in (0, 3] s"),
    ("FS_GCS_ENABLE", lambda v, p: int(v) == 0, "0 (the agent is not SYSID_MYGCS)")]
# a copter whose battery runs flat falls: its low-battery failsafe must act (both autopilots
# default to a warning only); a rover with a flat battery stops where it is
EXPECTED = {
    "px4-rover": _PX4_OFFBOARD + [
        ("MAV_FWDEXTSP", lambda v, p: int(v) == 1, "1 (setpoints reach the rover modules)")],
    "px4-copter": _PX4_OFFBOARD + [
        ("COM_LOW_BAT_ACT", lambda v, p: int(v) in (2, 3), "2 (land) or 3 (return)")],
    "ardupilot-rover": _ARDUPILOT_GUIDED + [
        ("FS_ACTION", lambda v, p: int(v) == 0 or int(p.get("FS_THR_ENABLE", 1)) == 0,
         "0 (RC loss ends no GUIDED run), or FS_THR_ENABLE = 0"),
        ("FS_THR_ENABLE", lambda v, p: 0 <= int(v) <= 2, "0-2 (reported)")],
    "ardupilot-copter": _ARDUPILOT_GUIDED + [
        ("FS_OPTIONS", lambda v, p: int(v) & 4 or int(p.get("FS_THR_ENABLE", 1)) == 0,
         "bit 2 (continue in Guided on RC loss) set, or FS_THR_ENABLE = 0"),
        ("FS_THR_ENABLE", lambda v, p: 0 <= int(v) <= 7, "0-7 (reported)"),
        ("BATT_FS_LOW_ACT", lambda v, p: int(v) != 0, "an action (1 land, 2 RTL, ...), not 0")],
}
MIN_BATTERY_PCT = 50.0  # below this a vehicle does not start a mission
BATTERY_WAIT_S = 3.0  # for the first SYS_STATUS (1 Hz) after connecting


@dataclass
class Row:
    check: str
    value: str
    expected: str
    ok: bool


def read_env(path: Path) -> dict[str, str]:
    env = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.strip() and not line.startswith("#") and "=" in line:
            k, v = line.split("=", 1)
            env[k.strip()] = v.strip()
    return env


MAX_ORIGIN_DISTANCE_M = 2000.0  # an EKF origin farther from the datum: the wrong site


def autopilot_rows(link, flavour: str,
                   sc: Scenario) -> tuple[list[Row], tuple[float, float, float] | None]:
    """Rows for a connected vehicle link: heartbeat, flavour, modes, failsafes, position,
    GNSS fix and accuracy, EKF origin, geofence."""
    rows: list[Row] = []
    st = link.state()
    if st is None:
        return [Row("autopilot heartbeat", "no state", "heartbeat and position", False)], None
    from swarm.vehicle.flavours import flavour as get_flavour

    f = link.flavour or get_flavour(flavour)
    rows.append(Row("autopilot heartbeat", f"age {st.heartbeat_age_s:.2f} s", "< 3 s",
                    st.link_ok))
    # the fleet file names an autopilot (px4) or a whole kind (px4-copter)
    same = f.kind == flavour if "-" in flavour else f.name == flavour
    rows.append(Row("vehicle kind", f.kind, flavour, bool(link.flavour) and same))
    rows.append(Row("mode list", ", ".join(f.modes), f"has {f.guided_mode} and {f.hold_mode}",
                    True))
    deadline = time.monotonic() + BATTERY_WAIT_S
    while ((not math.isfinite(st.battery_pct) or st.prearm_ok is None)
           and time.monotonic() < deadline):
        time.sleep(0.1)  # SYS_STATUS comes at 1 Hz: a bounded wait for the first one
        st = link.state() or st
    bat = st.battery_pct
    rows.append(Row("battery", "not reported" if not math.isfinite(bat) else f"{bat:.0f} %",
                    f">= {MIN_BATTERY_PCT:g} %", math.isfinite(bat) and bat >= MIN_BATTERY_PCT))
    rows.append(prearm_row(link, st))
    names = [n for n, _, _ in EXPECTED[f.kind]]
    try:
        params = link.read_params(names)
    except (LinkError, AttributeError) as exc:
        params = {}
        rows.append(Row("parameters", f"not readable: {exc}", "read back", False))
    for name, test, desc in EXPECTED[f.kind]:
        val = params.get(name)
        rows.append(Row(f"param {name}", "missing" if val is None else f"{val:g}", desc,
                        bool(val is not None and test(val, params))))
    if f.drive_params:
        rows.append(drive_row(link, f))
    rows.append(braking_row(link, f, sc))
    if f.turn_rate_params:
        rows.append(turning_row(link, f, sc))
    if f.turn_accel_params:
        rows.append(turn_ramp_row(link, f, sc))
    if f.speed_limit_params:
        rows.append(speed_row(link, f, sc))
    valid = all(math.isfinite(x) for x in (st.x_m, st.y_m, st.heading_rad))
    rows.append(Row("position", f"({st.x_m:.2f}, {st.y_m:.2f}) m, heading "
                    f"{math.degrees(st.heading_rad):.1f} deg", "finite, fresh", valid))
    rows += gnss_rows(link, st, sc)
    rows += [Row(*r) for r in geofence.preflight_rows(link, sc)]
    return rows, (st.x_m, st.y_m, st.heading_rad)


PREARM_TEXTS = ("PreArm:", "Arm:", "Preflight Fail:")  # the reasons (not "Arming denied")


def prearm_row(link, st) -> Row:
    """The autopilot's own pre-arm verdict (SYS_STATUS MAV_SYS_STATUS_PREARM_CHECK) in its
    current mode, with its newest reason when failing: a vehicle that will refuse the
    agent's arm (an ArduPilot without a transmitter and its radio failsafe on, a fence it is
    outside, ...) is a no-go here rather than at the start."""
    ok = st.prearm_ok
    value = {True: "passing", False: "failing", None: "not reported"}[ok]
    why = [t for t in getattr(link, "statustexts", ()) if t.startswith(PREARM_TEXTS)]
    if ok is False:  # ArduPilot says its reasons every 30 s while disarmed, both at an arm
        value += f" ({why[-1]})" if why else " (no reason sent yet)"
    return Row("autopilot pre-arm checks", value, f"passing in {st.mode}", ok is True)


def _limit_row(link, name: str, names: tuple[str, ...], expected: str, judge) -> Row:
    """A row of an autopilot limit: its parameters read back, judge(values) -> (value text,
    ok; a parameter not reported taken at its default); a no-go when they cannot be read or
    none is reported."""
    try:
        got = link.read_params(list(names))
    except (LinkError, AttributeError) as exc:
        return Row(name, f"not readable: {exc}", expected, False)
    if not got:  # not the autopilot's defaults: a firmware without them, or replies lost
        return Row(name, f"not reported: {', '.join(names)} (another firmware release's "
                   "names, or the replies were lost: try again)", expected, False)
    value, ok = judge(got)
    return Row(name, f"{value} ({param_text(got)})", expected, ok)


def braking_row(link, f, sc: Scenario) -> Row:
    """How fast the autopilot lets its velocity setpoint slow down (Flavour.speed_change_limits)
    against vehicle.max_accel, the braking every stop of the safety filter is planned with."""
    want = sc.vehicle.max_accel_m_s2

    def judge(got):
        decel = f.speed_change_limits(got)[1]
        return ("no limit" if math.isinf(decel) else f"{decel:g} m/s^2"), decel >= want

    return _limit_row(link, "braking", f.speed_change_params,
                      f">= vehicle.max_accel {want:g} m/s^2", judge)


def turning_row(link, f, sc: Scenario) -> Row:
    """The autopilot's own turn-rate limit at the top speed (Flavour.turn_rate_limit) against
    vehicle.max_turn_rate, which the controller commands and plans its arcs with."""
    veh = sc.vehicle
    want = veh.max_turn_rate_rad_s

    def judge(got):
        cap = f.turn_rate_limit(got, veh.max_speed_m_s)
        return f"{math.degrees(cap):.1f} deg/s", cap >= want * (1.0 - 1e-6)

    return _limit_row(link, "turning", f.turn_rate_params,
                      f">= vehicle.max_turn_rate {math.degrees(want):g} deg/s at max_speed "
                      f"{veh.max_speed_m_s:g} m/s", judge)


def turn_ramp_row(link, f, sc: Scenario) -> Row:
    """How fast the autopilot lets its turn-rate setpoint change (Flavour.turn_accel_limit)
    against vehicle.max_turn_accel_deg, what the formation was simulated and planned with."""
    want = sc.vehicle.max_turn_accel_rad_s2

    def judge(got):
        ramp = f.turn_accel_limit(got)
        value = "no limit" if math.isinf(ramp) else f"{math.degrees(ramp):.0f} deg/s^2"
        return value, ramp >= want * (1.0 - 1e-6)

    return _limit_row(link, "turn ramp", f.turn_accel_params,
                      f">= vehicle.max_turn_accel_deg {math.degrees(want):g} deg/s^2", judge)


def speed_row(link, f, sc: Scenario) -> Row:
    """The autopilot's own speed limit turning at vehicle.max_turn_rate (Flavour.speed_limit)
    against vehicle.max_speed, which the controller commands and plans its arcs with."""
    veh = sc.vehicle

    def judge(got):
        top = f.speed_limit(got, veh.max_turn_rate_rad_s)
        return f"{top:.2f} m/s", top >= veh.max_speed_m_s * (1.0 - 1e-6)

    return _limit_row(link, "speed limit", f.speed_limit_params,
                      f">= vehicle.max_speed {veh.max_speed_m_s:g} m/s turning at "
                      f"max_turn_rate {math.degrees(veh.max_turn_rate_rad_s):g} deg/s", judge)


def drive_row(link, f) -> Row:
    """Whether the autopilot's controllers are set up to drive at all (Flavour.drive_faults:
    a PX4 rover on the firmware's defaults arms and stays still)."""

    def judge(got):
        faults = f.drive_faults(got)
        return ("; ".join(faults) or "set up"), not faults

    return _limit_row(link, "drive setup", f.drive_params,
                      "the rover controllers' sanity checks pass", judge)


def gnss_rows(link, st, sc: Scenario) -> list[Row]:
    """The receiver's fix type and accuracy against what the scenario's margins assume (the
    agent holds beyond ``ownfix`` 's limit), and the EKF origin against the site datum."""
    from swarm.gnss import FIX_3D, FIX_NAMES
    from swarm.onboard.ownfix import ACCURACY_FACTOR, ACCURACY_FLOOR_M

    deadline = time.monotonic() + BATTERY_WAIT_S
    while st.fix_type < 0 and time.monotonic() < deadline:
        time.sleep(0.1)  # GPS_RAW_INT may come at 1 Hz: a bounded wait for the first one
        st = link.state() or st
    rows = [Row("GNSS fix", FIX_NAMES.get(st.fix_type, "not reported") +
                (f", {st.satellites} satellites" if st.satellites >= 0 else ""),
                ">= 3D", st.fix_type >= FIX_3D)]
    limit = max(ACCURACY_FACTOR * sc.gnss.accuracy_m, ACCURACY_FLOOR_M)
    acc = st.h_acc_m
    rows.append(Row("GNSS accuracy", "not reported" if not math.isfinite(acc) else f"{acc:.3f} m",
                    f"<= {limit:.3g} m ([gnss] accuracy {sc.gnss.accuracy_m:g} m)",
                    math.isfinite(acc) and acc <= limit))
    origin = link.ekf_origin()
    if origin is None:
        rows.append(Row("EKF origin", "not set", "GPS_GLOBAL_ORIGIN set", False))
    else:
        from swarm.geodesy import geodetic_to_enu

        e, n, _ = geodetic_to_enu(origin[0], origin[1], origin[2], sc.site.datum)
        dist = math.hypot(e, n)
        rows.append(Row("EKF origin", f"{dist:.1f} m from the site datum",
                        f"set, within {MAX_ORIGIN_DISTANCE_M:g} m", dist <= MAX_ORIGIN_DISTANCE_M))
    return rows


def agent_report(agent: int, sha256: str, link, snapshot, offsets: dict[str, tuple[float, float]],
                 neighbours: list[int], sc: Scenario) -> dict:
    """What a running agent answers on its preflight queryable (plain JSON-able data), from its
    link and the onboard core's snapshot (``OnboardCore.snapshot``)."""
    rows, pos = autopilot_rows(link, link.flavour.name if link.flavour else "px4", sc)
    tracks = {t.source: t for t in snapshot.tracks} if snapshot else {}
    stale_after_s = sc.sensing.stale_after_s
    for src in [str(j) for j in neighbours] + ["target"]:
        what = "target" if src == "target" else f"neighbour {src}"
        tr = tracks.get(src)
        age = tr.age_s if tr is not None else math.inf
        rows.append(Row(what, "not heard" if not math.isfinite(age) else f"age {age:.2f} s",
                        f"< {stale_after_s:g} s", age < stale_after_s))
    for src, (off, jit) in sorted(offsets.items()):
        rows.append(Row(f"clock offset to {src}", f"{off * 1000:+.1f} ms, jitter "
                        f"{jit * 1000:.1f} ms", "|offset| <= 50 ms, jitter <= 20 ms",
                        abs(off) <= 0.05 and jit <= 0.02))
    for j in neighbours:
        if str(j) not in offsets:
            rows.append(Row(f"clock offset to {j}", "not measured", "measured", False))
    return {"agent": agent, "sha256": sha256, "position": pos,
            "rows": [dataclasses.astuple(r) for r in rows]}


def run_fleet(fleet_path: Path, zenoh_cfg, timeout_s: float = 15.0) -> tuple[bool, list[Row]]:
    """``swarm preflight --fleet``: every agent's own report over the mesh, plus the fleet-wide
    checks (every vehicle answers, one scenario hash, ``swarm check`` at the actual positions)."""
    import json

    from swarm.field.fleet import load_fleet

    f = load_fleet(fleet_path)
    sc = f.scenario
    mine = scenario_sha256(str(f.scenario_path))
    rows: list[Row] = []
    reports: dict[int, dict] = {}
    with ZenohMesh(zenoh_cfg) as mesh:
        for v in f.vehicles:
            # under mTLS only an answer signed by vehicle v's own certificate counts
            got = mesh.ask(keys.preflight(sc.name, v.agent), v.agent, timeout_s)
            if got is not None:
                try:
                    reports[v.agent] = json.loads(got[0])
                except ValueError:
                    pass
    agents = list(sc.agents)
    for v in f.vehicles:
        rep = reports.get(v.agent)
        if rep is None:
            rows.append(Row(f"{v.id}: preflight", "no answer", f"answer within {timeout_s:g} s",
                            False))
            continue
        rows += [Row(f"{v.id}: {c}", val, exp, bool(ok)) for c, val, exp, ok in rep["rows"]]
        rows.append(Row(f"{v.id}: scenario hash", rep["sha256"][:12], mine[:12],
                        rep["sha256"] == mine))
        if rep["position"]:
            x, y, th = rep["position"]
            agents[v.agent - 1] = AgentConfig((x, y), th)
    live = dataclasses.replace(sc, agents=tuple(agents))
    chk = check.run_checks(build(live), mode="deployed")
    rows.append(Row("swarm check at actual positions", "go" if chk.go else "; ".join(chk.reasons),
                    "go", chk.go))
    return all(r.ok for r in rows), rows


@dataclass
class _Heard:
    """What the mesh said during the collection window."""

    states: dict[int, msg.AgentState]
    telemetry: dict[int, msg.Telemetry]
    target: msg.TargetObs | None
    offsets: dict[int, tuple[float, float, float] | None]


def run(bundle: Path, wait_s: float = 3.0, max_offset_s: float = 0.05,
        max_jitter_s: float = 0.02, install_fence: bool = False,
        apply_params: bool = False) -> tuple[bool, list[Row]]:
    """Every check of one companion computer's bundle; (go, rows). apply_params: write the
    bundle's autopilot parameter file to the vehicle first (swarm deploy render wrote it)."""
    if not (bundle / "agent.env").is_file():
        raise ConfigError(str(bundle), "not a vehicle bundle (no agent.env): render the bundles "
                                       "with swarm deploy render, and give one vehicle's folder")
    env = read_env(bundle / "agent.env")
    try:
        sc_path = bundle / "scenario.toml"
        sc = load_scenario(sc_path)
        i = int(env["SWARM_AGENT"])
        sysid = int(env["SWARM_SYSID"])
        flavour = env.get("SWARM_FLAVOUR", "px4")
    except (KeyError, ValueError) as exc:
        raise ConfigError(str(bundle / "agent.env"), f"incomplete bundle: {exc}") from None
    params: dict[str, float] | None = None
    if apply_params:
        path = param_file.bundle_file(bundle)
        if path is None:
            raise ConfigError(str(bundle), "no autopilot parameter file in the bundle: "
                                           "render it again with swarm deploy render")
        params = param_file.load(path)
    rows, own_pos = _autopilot(env, sysid, flavour, sc, install_fence, params)
    if (bundle / "ca.pem").exists():
        rows.append(certificate_row(bundle))
    nbrs = [j + 1 for j in build(sc).local_view(i - 1).neighbours]
    heard = _listen(bundle / "zenoh.json5", sc.name, nbrs, wait_s)
    rows += _mesh_rows(heard, nbrs, sc.sensing.stale_after_s, scenario_sha256(str(sc_path)),
                       wait_s, max_offset_s, max_jitter_s)
    if shutil.which("chronyc"):
        out = subprocess.run(["chronyc", "tracking"], capture_output=True, text=True, timeout=5)
        line = next((ln for ln in out.stdout.splitlines() if ln.startswith("System time")),
                    out.stdout.strip()[:60] or out.stderr.strip()[:60])
        rows.append(Row("chrony", line, "reported", True))
    # swarm check at the actual positions: own from the autopilot, the others' from the mesh
    agents = list(sc.agents)
    if own_pos is not None:
        agents[i - 1] = AgentConfig((own_pos[0], own_pos[1]), own_pos[2])
    for j, st in heard.states.items():
        if 1 <= j <= len(agents) and j != i:
            agents[j - 1] = AgentConfig((st.x_m, st.y_m), st.heading_rad)
    rep = check.run_checks(build(dataclasses.replace(sc, agents=tuple(agents))), mode="deployed")
    rows.append(Row("swarm check at actual positions", "go" if rep.go else "; ".join(rep.reasons),
                    "go", rep.go))
    return all(r.ok for r in rows), rows


def certificate_row(bundle: Path, now: dt.datetime | None = None) -> Row:
    """The bundle's mesh certificate: valid now and for RENEW_WITHIN_DAYS more (an expired
    one is refused at every peer's TLS handshake: the vehicle would fly alone)."""
    from swarm.field import pki

    cert = pki.bundle_certificate(bundle)
    start, end = pki.validity(cert)
    now = now or dt.datetime.now(dt.UTC)
    left = (end - now).total_seconds() / 86400.0
    ok = start <= now and left > pki.RENEW_WITHIN_DAYS
    value = (f"{cert.stem}: not valid before {start:%Y-%m-%d %H:%M} UTC" if start > now else
             f"{cert.stem}: valid until {end:%Y-%m-%d %H:%M} UTC ({left:.1f} days)")
    if not ok:
        value += f"; renew: swarm keys renew {bundle} --keys FLEET-KEYS"
    return Row("mesh certificate", value, f"valid, > {pki.RENEW_WITHIN_DAYS:g} days left", ok)


def _autopilot(env: dict[str, str], sysid: int, flavour: str, sc: Scenario,
               install_fence: bool = False, params: dict[str, float] | None = None,
               ) -> tuple[list[Row], tuple[float, float, float] | None]:
    from swarm.vehicle.mavlink_link import MavlinkLink

    link = MavlinkLink(env["SWARM_VEHICLE"], sysid, baud=int(env.get("SWARM_BAUD", "57600")),
                       datum=sc.site.datum)
    try:
        link.connect(timeout_s=10.0)
        done = [] if params is None else [_apply_params(link, params)]
        if install_fence:
            try:
                done.append(Row("geofence install", "; ".join(geofence.install(link, sc)) or
                                "no fence configured", "uploaded, read back", True))
            except (LinkError, ValueError) as exc:
                done.append(Row("geofence install", str(exc), "uploaded, read back", False))
        rows, pos = autopilot_rows(link, flavour, sc)
        return done + rows, pos
    except NoPositionYet as exc:
        return [Row("autopilot position", str(exc), "a position within 10 s", False)], None
    except LinkError as exc:
        return [Row("autopilot heartbeat", str(exc), "heartbeat within 10 s", False)], None
    finally:
        link.close()


def _apply_params(link, params: dict[str, float]) -> Row:
    """Write each parameter that differs in the autopilot's own encoding and read it back
    (set_param); one already at its value is left alone (every write is a flash write)."""
    try:
        now = link.read_params(list(params))
    except LinkError:
        now = {}
    todo = {k: v for k, v in params.items()
            if k not in now or abs(now[k] - v) > 1e-6 * max(1.0, abs(v))}
    failed = []
    for name, value in todo.items():
        try:
            link.set_param(name, value)
        except LinkError as exc:
            failed.append(str(exc))
    done = f"{len(todo)} written, read back; {len(params) - len(todo)} already set"
    return Row("parameters applied", "; ".join(failed) or done, f"the bundle's {len(params)}",
               not failed)


def _listen(zenoh_cfg: Path, name: str, nbrs: list[int], wait_s: float) -> _Heard:
    heard = _Heard({}, {}, None, {})
    with ZenohMesh(zenoh_cfg) as mesh:
        mesh.subscribe(keys.state(name, "*"), impaired=False)
        mesh.subscribe(keys.telemetry(name, "*"), impaired=False)
        mesh.subscribe(keys.target_obs(name), impaired=False)
        t_end = time.monotonic() + wait_s
        while time.monotonic() < t_end:
            for _, data in mesh.poll():
                try:
                    m = msg.decode(data)
                except MessageError:
                    continue
                if isinstance(m, msg.AgentState):
                    heard.states[m.agent] = m
                elif isinstance(m, msg.Telemetry):
                    heard.telemetry[m.agent] = m
                elif isinstance(m, msg.TargetObs):
                    heard.target = m
            time.sleep(0.05)  # the collection window's own pacing
        for j in nbrs:
            heard.offsets[j] = mesh.clock_offset(keys.time(name, j), time.time, agent=j)
    return heard


def _mesh_rows(heard: _Heard, nbrs: list[int], stale: float, mine: str, wait_s: float,
               max_offset_s: float, max_jitter_s: float) -> list[Row]:
    rows = []
    now = time.time()
    for j in nbrs:
        s = heard.states.get(j)
        if s is None:
            rows.append(Row(f"neighbour {j}", "not heard", f"state within {wait_s:g} s", False))
            continue
        off = heard.offsets.get(j)
        age = now - s.t_s - (off[0] if off else 0.0)
        rows.append(Row(f"neighbour {j}", f"state age {age:.2f} s, mode {s.mode}",
                        f"< {stale:g} s", age < stale))
        h = heard.telemetry[j].scenario_sha256 if j in heard.telemetry else ""
        rows.append(Row(f"scenario hash of {j}", h[:12] or "no telemetry", mine[:12],
                        h == mine))
        if off is None:
            rows.append(Row(f"clock offset to {j}", "no answer", "answer", False))
        else:
            rows.append(Row(f"clock offset to {j}", f"{off[0] * 1000:+.1f} ms, jitter "
                            f"{off[1] * 1000:.1f} ms, rtt {off[2] * 1000:.1f} ms",
                            f"|offset| <= {max_offset_s * 1000:g} ms, jitter <= "
                            f"{max_jitter_s * 1000:g} ms",
                            abs(off[0]) <= max_offset_s and off[1] <= max_jitter_s))
    t = heard.target
    if t is None:
        rows.append(Row("target", "not heard", f"observation within {wait_s:g} s", False))
    else:
        rows.append(Row("target", f"observation age {now - t.t_s:.2f} s", f"< {stale:g} s",
                        now - t.t_s < stale))
    return rows


def render(go: bool, rows: list[Row]) -> str:
    w1 = max(len(r.check) for r in rows)
    w2 = min(60, max(len(r.value) for r in rows))
    lines = [f"{'check':{w1}}  {'value':{w2}}  {'expected':28}  result", "-" * (w1 + w2 + 40)]
    for r in rows:
        lines.append(f"{r.check:{w1}}  {r.value[:w2]:{w2}}  {r.expected[:28]:28}  "
                     f"{'ok' if r.ok else 'NO-GO'}")
    bad = [r for r in rows if not r.ok]
    lines += ["", "GO: every check passed" if go else f"NO-GO: {len(bad)} check(s) failed"]
    lines += [f"  - {r.check}: {r.value} (expected {r.expected})" for r in bad]
    return "\n".join(lines)
