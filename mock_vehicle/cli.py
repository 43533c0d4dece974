"""``mock-vehicle``: the documented options, parsed into one ``Options``; runs until SIGTERM/SIGINT.

Example: ``mock-vehicle --sysid 3 --autopilot px4 --mavlink udpout:127.0.0.1:14540 --start 0,0,90``
(``--start`` = x, y in ENU metres and heading in degrees counter-clockwise from east).
SIGUSR1 is an RC takeover: the pilot switches to the kind's manual mode (PX4 POSCTL, ArduPilot
Rover MANUAL, ArduCopter LOITER) and centres the sticks. SIGUSR2 toggles a one-way link: the
vehicle hears nothing (every received message is dropped) but goes on sending.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys

from swarm import argtypes as num
from swarm.field import lifeline
from swarm.gnss import PRESETS
from swarm.vehicle import flavours as fl


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: expected {n} comma-separated numbers, "
                                         f"got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{what}: expected {n} finite numbers, got {text!r}")
    return vals


def _hostport(text: str) -> tuple[str, int]:
    body = text.split(":", 1)[1] if text.startswith("udp:") else text
    host, _, port = body.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"--truth: expected udp:HOST:PORT, got {text!r}")
    return host, int(port)


def _param(text: str) -> tuple[str, float]:
    name, _, val = text.partition("=")
    try:
        return name.strip(), float(val)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param: expected NAME=VALUE, got {text!r}") from None


def _fault(text: str):
    from swarm.gnss import parse_fault

    try:
        return parse_fault(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _rc_loss(text: str) -> tuple[float, float]:
    at, plus, span = text.partition("+")
    try:
        out = (float(at), float(span) if plus else math.inf)
    except ValueError:
        out = (-1.0, 0.0)
    if not (math.isfinite(out[0]) and out[0] >= 0 and out[1] > 0):
        raise argparse.ArgumentTypeError(
            f"--rc-loss: expected AT or AT+FOR (s after the first arming, AT >= 0, FOR > 0), "
            f"got {text!r}")
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mock-vehicle", description=__doc__.splitlines()[0])
    ap.add_argument("--sysid", type=int, required=True, help="MAVLink system id (1-250)")
    ap.add_argument("--autopilot", choices=sorted(fl.FLAVOURS), default="px4",
                    help="px4 or ardupilot, or a whole kind (px4-copter, ardupilot-rover, ...)")
    ap.add_argument("--type", choices=("rover", "copter"), default=None,
                    help="vehicle class (default: the kind's, else the config's, else rover)")
    ap.add_argument("--mavlink", action="append", required=True,
                    help="pymavlink URL, e.g. udpout:127.0.0.1:14540 (repeatable)")
    ap.add_argument("--site", type=lambda s: _floats(s, 3, "--site"), default=None,
                    help="the site datum lat,lon,alt (deg, deg, m AMSL) that --start is about "
                         "(default: the config's [site], else the SITL default site)")
    ap.add_argument("--home", type=lambda s: _floats(s, 3, "--home"), default=None,
                    help="where it powers up: its home and EKF origin, lat,lon,alt (default: "
                         "its start position)")
    ap.add_argument("--start", type=lambda s: _floats(s, 3, "--start"), default=None,
                    help="x,y,heading: ENU metres, degrees counter-clockwise from east")
    ap.add_argument("--config", help="scenario TOML to read the start pose from")
    ap.add_argument("--agent", type=int, help="agent number (1..N) in --config")
    ap.add_argument("--max-speed", type=num.positive, default=None,
                    help="m/s (default: config or 3)")
    ap.add_argument("--max-turn-rate", type=num.positive, default=None, help="deg/s (default 90)")
    ap.add_argument("--max-accel", type=num.positive, default=None,
                    help="m/s^2 (default: config or 3)")
    ap.add_argument("--max-turn-accel", type=num.positive, default=None,
                    help="how fast the turn rate can change, deg/s^2 (default: config or 360)")
    ap.add_argument("--lag", type=num.nonneg, default=0.1, help="response time constant, s")
    ap.add_argument("--telemetry-rate", type=num.positive, default=None,
                    help="Hz of the position and attitude streams before anyone asks for "
                         "another (default: the autopilot's own: PX4's onboard set, "
                         "ATTITUDE 100, GLOBAL_POSITION_INT 50, LOCAL_POSITION_NED 30; "
                         "ArduPilot streams nothing until asked)")
    ap.add_argument("--physics-rate", type=num.positive, default=200.0,
                    help="Hz (>= 100): the world is integrated in steps of at most 1/this")
    ap.add_argument("--loop-rate", type=num.positive, default=None,
                    help="Hz of the autopilot's loop (setpoints, failsafes, streams; default "
                         "its own: ArduPilot SCHED_LOOP_RATE, 50 on Rover; PX4 rover 100; at "
                         "most the physics rate)")
    ap.add_argument("--gnss", choices=sorted(PRESETS), default=None,
                    help="the receiver's error model (default: the config's [gnss] preset, "
                         "else exact)")
    ap.add_argument("--gnss-fault", type=_fault, action="append", default=[],
                    help="KIND[:VALUES]@AT+FOR, seconds after the first arming: glitch:DX,DY "
                         "(m), degrade:H_ACC (m), loss (repeatable)")
    ap.add_argument("--gnss-ttff", type=num.nonneg, default=0.0, metavar="S",
                    help="a cold start: the receiver's first fix S seconds after boot (until "
                         "then no EKF origin, no home, no position; default 0)")
    ap.add_argument("--role", choices=("vehicle", "target"), default="vehicle",
                    help="target: drive the config's target motion (from MAV_CMD_MISSION_START) "
                         "instead of taking setpoints")
    ap.add_argument("--battery-drain", type=num.nonneg, default=0.0,
                    help="battery use, percent per armed minute (low-battery failsafe tests)")
    ap.add_argument("--signing-key", help="file with the 32-byte MAVLink 2 signing key (one "
                                          "already provisioned into the autopilot)")
    ap.add_argument("--signing-store", help="the autopilot's key storage: SETUP_SIGNING writes "
                                            "it, the next boot reads it (ArduPilot flavour)")
    ap.add_argument("--truth", type=_hostport, help="udp:HOST:PORT for ground-truth JSON")
    ap.add_argument("--truth-rate", type=num.positive, default=None,
                    help="Hz of the ground-truth datagrams (default: every loop pass; the "
                         "truth file always has every physics step)")
    ap.add_argument("--truth-file", help="CSV file for ground truth")
    ap.add_argument("--rc-loss", type=_rc_loss, default=None, metavar="AT[+FOR]",
                    help="the RC transmitter's signal lost AT s after the first arming, for "
                         "FOR s (default: to the end); its failsafe follows PX4's NAV_RCL_ACT, "
                         "COM_RCL_EXCEPT, COM_FAIL_ACT_T or ArduPilot's FS_THR_ENABLE, "
                         "FS_OPTIONS (Copter), FS_ACTION, FS_TIMEOUT (Rover)")
    ap.add_argument("--no-rc", action="store_true",
                    help="no RC transmitter at all (from power-on): PX4 flies without it (RC "
                         "optional when it was absent at arming); ArduPilot's pre-arm checks "
                         "refuse to arm unless FS_THR_ENABLE is 0")
    ap.add_argument("--param", type=_param, action="append", default=[],
                    help="override an autopilot parameter, NAME=VALUE (repeatable)")
    ap.add_argument("--log-level", default="WARNING")
    return ap


def options_from_args(a: argparse.Namespace):
    from mock_vehicle import dynamics
    from mock_vehicle.endpoint import Options

    if not 1 <= a.sysid <= 250:
        raise SystemExit(f"mock-vehicle: --sysid must be in 1..250, got {a.sysid}")
    if a.physics_rate < 100:
        raise SystemExit("mock-vehicle: --physics-rate must be at least 100 Hz")
    max_speed, max_turn, max_accel, max_turn_accel = 3.0, 90.0, 3.0, 360.0
    start = a.start
    from swarm.config import DEFAULT_DATUM

    site = DEFAULT_DATUM
    gnss_name = "exact"
    motion = None
    kind = fl.flavour(a.autopilot)
    vtype = a.type or (kind.vehicle if "-" in a.autopilot else None)
    if a.config:
        from swarm.config import load_scenario
        from swarm.errors import ConfigError

        try:
            sc = load_scenario(a.config)
        except ConfigError as exc:
            raise SystemExit(f"mock-vehicle: config error: {exc}") from None
        if a.role != "target" and (a.agent is None or not 1 <= a.agent <= sc.n_agents):
            raise SystemExit(f"mock-vehicle: --agent must be in 1..{sc.n_agents} with --config")
        if a.role == "target":
            from swarm.scenario import build

            motion = build(sc).target
            a.agent = a.agent or 1
        ag = sc.agents[a.agent - 1]
        if a.role == "target":
            start = (float(motion.p_init[0]), float(motion.p_init[1]),
                     math.degrees(math.atan2(*motion.velocity(0.0)[::-1])))
        if start is None:
            start = (ag.position_m[0], ag.position_m[1], math.degrees(ag.heading_rad))
        max_speed = sc.vehicle.max_speed_m_s
        max_turn = math.degrees(sc.vehicle.max_turn_rate_rad_s)
        max_accel = sc.vehicle.max_accel_m_s2
        max_turn_accel = math.degrees(sc.vehicle.max_turn_accel_rad_s2)
        vtype = vtype or (sc.vehicle.type if a.role == "vehicle" else "rover")
        site = sc.site.datum
        gnss_name = sc.gnss.preset
    if a.role == "target" and motion is None:
        raise SystemExit("mock-vehicle: --role target needs --config (the target's motion)")
    start = start or (0.0, 0.0, 0.0)
    key = None
    if a.signing_key:
        with open(a.signing_key, "rb") as fh:
            key = fh.read().strip()
        if len(key) == 64:  # hex text
            key = bytes.fromhex(key.decode())
        if len(key) != 32:
            raise SystemExit("mock-vehicle: --signing-key must hold 32 bytes (or 64 hex digits)")
    lim = dynamics.Limits(
        max_speed_m_s=a.max_speed if a.max_speed is not None else max_speed,
        max_turn_rate_rad_s=math.radians(a.max_turn_rate if a.max_turn_rate is not None
                                         else max_turn),
        max_accel_m_s2=a.max_accel if a.max_accel is not None else max_accel,
        max_turn_accel_rad_s2=math.radians(a.max_turn_accel if a.max_turn_accel is not None
                                           else max_turn_accel), lag_s=a.lag)
    vtype = vtype or "rover"
    if a.no_rc and a.rc_loss is not None:
        raise SystemExit("mock-vehicle: --no-rc has no transmitter to lose: drop --rc-loss")
    if "-" in a.autopilot and vtype != kind.vehicle:
        raise SystemExit(f"mock-vehicle: --autopilot {a.autopilot} is not a {vtype}")
    return Options(sysid=a.sysid, flavour=fl.flavour(f"{kind.name}-{vtype}"), endpoints=a.mavlink,
                   vehicle_type=fl.MAV_TYPE_GROUND_ROVER if vtype == "rover"
                   else fl.MAV_TYPE_QUADROTOR,
                   site=a.site or site, home=a.home,
                   start=(start[0], start[1], math.radians(start[2])), limits=lim,
                   telemetry_rate_hz=a.telemetry_rate, physics_rate_hz=a.physics_rate,
                   loop_rate_hz=a.loop_rate,
                   gnss=a.gnss or gnss_name, gnss_faults=tuple(a.gnss_fault),
                   gnss_ttff_s=a.gnss_ttff,
                   target_motion=motion, signing_key=key, signing_store=a.signing_store,
                   truth=a.truth, truth_rate_hz=a.truth_rate,
                   truth_file=a.truth_file,
                   params=dict(a.param), seed=a.sysid, battery_drain_per_min=a.battery_drain,
                   rc_loss=a.rc_loss, no_rc=a.no_rc)


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    logging.basicConfig(level=a.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s mock_vehicle[%(process)d] %(message)s")
    from mock_vehicle.endpoint import MockVehicle

    vehicle = MockVehicle(options_from_args(a))

    def stop(signum, frame) -> None:
        vehicle.running = False

    def takeover(signum, frame) -> None:  # fault injection: the pilot flips the mode switch
        vehicle.takeover_requested = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGUSR1, takeover)

    def deafen(signum, frame) -> None:  # fault injection: a one-way link (toggles)
        vehicle.deaf = not vehicle.deaf

    signal.signal(signal.SIGUSR2, deafen)
    lifeline.bind_to_parent()  # started by swarm sitl: stop (SIGTERM, as above) with it
    vehicle.run()
    return 0
