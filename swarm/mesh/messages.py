"""Versioned mesh messages (msgspec msgpack); decode + validate -> value or MessageError.

Field names carry units; positions and velocities are planar ENU; times are the sender's clock
in seconds (Unix epoch). A message of another schema version, with a non-finite number or an
implausible value is a MessageError, never a crash.
"""

from __future__ import annotations

import math

import msgspec

from swarm.errors import MessageError

SCHEMA_VERSION = 1
MAX_ABS_POSITION_M = 1e6
MAX_SPEED_M_S = 200.0
COMMANDS = ("start", "hold", "stop", "land", "rtl", "estop")


class AgentState(msgspec.Struct, tag="state"):
    version: int
    agent: int  # 1..N
    seq: int
    t_s: float
    x_m: float
    y_m: float
    vx_m_s: float
    vy_m_s: float
    heading_rad: float
    mode: str  # the agent's phase: idle, starting, taking_off, running, holding, ...
    z_m: float = 0.0  # height above home, up (copters)
    pos_std_m: float = 0.0  # the sender's GNSS accuracy (per-axis 1-sigma), m; 0 = not known
    # what this vehicle does if nothing more is heard from its agent: its autopilot drives the
    # last setpoint (forward m/s, turn rad/s CCW, turning for turn_s of it) for coast_s after
    # t_s (its setpoint timeout, the link's watchdog, the report's age), then stops;
    # coast_s -1 = not said (a sender from before these fields)
    cmd_v_m_s: float = 0.0
    cmd_w_rad_s: float = 0.0
    turn_s: float = 0.0
    coast_s: float = -1.0


class TargetObs(msgspec.Struct, tag="target"):
    version: int
    seq: int
    t_s: float
    x_m: float
    y_m: float
    pos_std_m: float = 0.0  # the tracker's accuracy, m; 0 = not known


class Command(msgspec.Struct, tag="cmd"):
    version: int
    seq: int
    t_s: float
    action: str  # start | hold | stop | land | rtl | estop
    agent: int = 0  # 0 = all
    start_epoch_s: float = 0.0  # scenario t = 0 on the senders' clock (start only)
    sender: str = "operator"


class Ack(msgspec.Struct, tag="ack"):
    """An agent's answer to a command: accepted, or refused with the reason."""

    version: int
    agent: int
    seq: int  # the command's
    t_s: float  # the agent's clock when it answered
    action: str
    sender: str
    accepted: bool
    reason: str = ""  # why refused, or what it did ("duplicate: already accepted", ...)
    phase: str = ""  # the agent's phase after the command


class EdgeTelemetry(msgspec.Struct):
    name: str
    d_m: float
    margin_m: float  # to the nearer hard limit, m
    err_m: float = 0.0  # distance error d - d*, m


class TrackTelemetry(msgspec.Struct):
    source: str  # "2" or "target"
    age_s: float
    pos_std_m: float
    x_m: float
    y_m: float
    t_s: float  # the instant the estimate is for


TELEMETRY_RATE_HZ = 5.0  # every agent publishes its Telemetry at this rate


class Telemetry(msgspec.Struct, tag="telemetry"):
    version: int
    agent: int
    seq: int
    t_s: float
    mode: str
    status: str
    reason: str
    edges: list[EdgeTelemetry]
    tracks: list[TrackTelemetry]
    funnel_relaxed_s: float
    loop_period_mean_s: float
    loop_jitter_s: float  # std of the control period
    missed_periods: int
    link_ok: bool
    received: dict[str, int] = {}
    lost: dict[str, int] = {}
    dropped_invalid: int = 0
    x_m: float = 0.0
    y_m: float = 0.0
    scenario_sha256: str = ""
    clock_offsets_s: dict[str, float] = {}  # neighbour -> its clock minus ours (s)
    clock_jitter_s: dict[str, float] = {}
    own_fix: str = "ok"  # ok, rejecting, glitch, no_fix, degraded (swarm.onboard.ownfix)
    own_rejected: int = 0  # own GNSS reports the gate rejected
    fix_type: int = -1  # the own receiver's fix type, accuracy (m; 0 unknown), satellites
    h_acc_m: float = 0.0
    satellites: int = -1
    # what the operator needs of the autopilot (swarm monitor): its mode and arming, battery,
    # link quality, its last STATUSTEXT lines
    autopilot_mode: str = ""
    armed: bool = False
    battery_v: float = 0.0  # 0 = not reported
    battery_pct: float = -1.0  # -1 = not reported
    link_age_s: float = -1.0  # since the autopilot's last heartbeat
    link_loss_pct: float = -1.0
    statustext: list[str] = []
    heading_err_rad: float = math.nan  # the controller's e_theta (NaN: no law step)
    # the mesh's ingress limits (swarm.mesh.limits): messages they dropped, sources at their cap
    mesh_dropped: int = 0
    mesh_flooded: list[str] = []
    overloaded: str = ""  # why the agent's loop is over its budget of late periods ("": it is not)


Message = AgentState | TargetObs | Command | Telemetry | Ack
_decoder = msgspec.msgpack.Decoder(Message)
_encoder = msgspec.msgpack.Encoder()


def encode(msg: Message) -> bytes:
    return _encoder.encode(msg)


def _finite(*vals: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals)


def validate(msg: Message) -> Message:
    if msg.version != SCHEMA_VERSION:
        raise MessageError(f"schema version {msg.version}, expected {SCHEMA_VERSION}")
    if isinstance(msg, AgentState):
        if not _finite(msg.t_s, msg.x_m, msg.y_m, msg.vx_m_s, msg.vy_m_s, msg.heading_rad,
                       msg.z_m, msg.pos_std_m, msg.cmd_v_m_s, msg.cmd_w_rad_s, msg.turn_s,
                       msg.coast_s) or msg.pos_std_m < 0:
            raise MessageError(f"state of agent {msg.agent}: non-finite value")
        if max(abs(msg.x_m), abs(msg.y_m)) > MAX_ABS_POSITION_M or \
                max(math.hypot(msg.vx_m_s, msg.vy_m_s), abs(msg.cmd_v_m_s)) > MAX_SPEED_M_S:
            raise MessageError(f"state of agent {msg.agent}: implausible position or speed")
    elif isinstance(msg, TargetObs):
        if not _finite(msg.t_s, msg.x_m, msg.y_m, msg.pos_std_m) or msg.pos_std_m < 0:
            raise MessageError("target observation: non-finite value")
        if max(abs(msg.x_m), abs(msg.y_m)) > MAX_ABS_POSITION_M:
            raise MessageError("target observation: implausible position")
    elif isinstance(msg, Command) and (msg.action not in COMMANDS
                                       or not _finite(msg.t_s, msg.start_epoch_s)):
        raise MessageError(f"command {msg.action!r} is not one of {COMMANDS}")
    elif isinstance(msg, Ack) and (msg.action not in COMMANDS or not _finite(msg.t_s)):
        raise MessageError(f"ack of {msg.action!r}: not a command, or a non-finite time")
    elif isinstance(msg, Telemetry) and not all(_finite(e.d_m, e.margin_m, e.err_m)
                                                for e in msg.edges):
        # an agent reports only the edges it can measure: a NaN margin would be the operator's
        # "smallest margin" (NaN compares false with every other)
        raise MessageError(f"telemetry of agent {msg.agent}: a non-finite edge")
    return msg


def decode(data: bytes) -> Message:
    """Bytes -> validated message; MessageError for anything undecodable or implausible."""
    try:
        msg = _decoder.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise MessageError(f"undecodable message: {exc}") from None
    return validate(msg)
