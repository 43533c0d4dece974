"""Plain data into and out of the onboard core (planar ENU, SI, times on the agent's clock).

The agent's shell builds these from MAVLink and Zenoh (``swarm.field.inbox``); the replay tool
builds them from a recording; the deployed simulator builds their array form directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from swarm.core.codes import Code


class Phase(Code):
    """The flight phase of one vehicle (``swarm.onboard.phase``)."""

    IDLE = 0  # waiting for an operator start; nothing is sent to the autopilot
    STARTING = 1  # arming and entering the guided mode; zero setpoints stream (copters: hold
    # their layer)
    RUNNING = 2  # enclosing: the controller's setpoints stream
    HOLDING = 3  # operator hold: the autopilot's own hold mode (copters hover), no setpoints
    STOPPED = 4  # on the ground and disarmed: after stop (rovers, landed copters), land, return
    PREEMPTED = 5  # the autopilot left our control (pilot, failsafe, disarm): hands off
    TAKING_OFF = 6  # copters: armed and climbing to the layer the autopilot's own way
    LANDING = 7  # copters: the autopilot's land mode, until landed and disarmed
    RETURNING = 8  # the autopilot's return-to-launch, until landed and disarmed


class Action(Code):
    """Operator commands, as the core sees them."""

    NONE = 0
    START = 1
    HOLD = 2
    STOP = 3  # rovers and landed copters: hold and disarm; a flying copter only holds
    LAND = 4  # copters: land where they are; rovers: as stop
    RTL = 5  # return to launch (and land)


class Request(Code):
    """What the core asks the shell to do on the vehicle this step (at most one)."""

    NONE = 0
    ENGAGE = 1  # arm if needed, stream zero setpoints, enter OFFBOARD / GUIDED
    HOLD = 2  # the autopilot's hold mode
    STOP = 3  # hold, then disarm (never sent for a copter in the air)
    TAKEOFF = 4  # copters: arm and take off to the layer, the autopilot's documented way
    LAND = 5  # copters: the autopilot's land mode
    RTL = 6  # the autopilot's return to launch


class TrackState(Code):
    """The loss/staleness policy's view of one track (``swarm.onboard.policy``)."""

    FRESH = 0
    NEVER_SEEN = 1
    STALE = 2
    LEFT = 3  # liveliness said the source left the mesh


@dataclass(frozen=True)
class OwnState:
    """The own vehicle, as the autopilot reports it."""

    t_s: float  # agent clock time the telemetry describes
    x_m: float
    y_m: float
    heading_rad: float
    vx_m_s: float
    vy_m_s: float
    armed: bool
    guided: bool  # in the mode the agent drives in (OFFBOARD / GUIDED)
    link_ok: bool  # autopilot heartbeat fresh
    mode: str = ""
    mode_class: str = ""  # who the current mode belongs to: guided, pilot, failsafe, unknown
    z_m: float = 0.0  # height above home, up
    vz_m_s: float = 0.0  # climb rate, up
    landed: bool = True  # on the ground (EXTENDED_SYS_STATE; rovers always)
    fix_type: int = -1  # GNSS fix type (swarm.gnss.FIX_*; -1 not reported)
    pos_std_m: float = math.nan  # the receiver's reported accuracy, m (NaN not reported)


@dataclass(frozen=True)
class Observation:
    """A neighbour's state or a target observation, decoded from the mesh.

    ``source`` is the neighbour's agent number (1..N) or 0 for the target; ``t_s`` is the
    sender's stamp (sender's clock; the core subtracts the measured offset); velocity NaN when
    the message carries none (target observations).
    """

    source: int
    t_s: float
    x_m: float
    y_m: float
    vx_m_s: float = math.nan
    vy_m_s: float = math.nan
    formation: bool = True  # False: the neighbour left the formation (its edges are released)
    pos_std_m: float = math.nan  # the sender's reported position accuracy, m (NaN: none)
    # what the sender's vehicle does if nothing more is heard from it (policy.coasted): its
    # heading then, rad; the setpoint its autopilot holds (forward m/s, turn rad/s, for how
    # long of the coast it keeps turning, s); how long after t_s it drives that (its
    # autopilot's setpoint timeout and its link's), s. NaN: not said
    heading_rad: float = math.nan
    cmd_v_m_s: float = math.nan
    cmd_w_rad_s: float = math.nan
    turn_s: float = math.nan
    coast_s: float = math.nan


@dataclass(frozen=True)
class Liveliness:
    source: int  # agent number or 0 for the target
    alive: bool


@dataclass(frozen=True)
class Inputs:
    """Everything one step of one agent depends on."""

    now: float  # agent clock, s
    own: OwnState | None  # None: no telemetry from the autopilot yet
    observations: tuple[Observation, ...] = ()  # in arrival order
    liveliness: tuple[Liveliness, ...] = ()
    action: Action = Action.NONE  # the operator's command, if one arrived
    request_failed: str = ""  # the shell could not carry out the last request: why
    clock_offsets_s: dict[int, float] = field(default_factory=dict)  # source -> its - ours
    start_epoch_s: float = 0.0  # with a START: when the formation drives off (0: at once)


@dataclass(frozen=True)
class Setpoint:
    v_m_s: float
    w_rad_s: float
    stream: bool  # send it (and keep the autopilot's setpoint watchdog fed)
    request: Request = Request.NONE
    vz_m_s: float = 0.0  # climb rate, up (copters hold their layer with it)
    x_m: float = math.nan  # the own position the core trusts (published to the neighbours)
    y_m: float = math.nan
