"""Raw mesh samples -> the onboard core's inputs: the one decoder the agent and replay share.

A sample that does not decode or validate (``swarm.mesh.messages.decode``), or a state stamped
more than STAMP_WINDOW_S from our clock, is counted and dropped, never raised, and warned about
once per key and WARN_EVERY_S (a garbled flood must not become a log flood on the companion's
disk); a message about a source this agent does not track is counted as ignored. Sequence gaps
per source are counted as lost messages.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

from swarm.errors import MessageError
from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.onboard.inputs import Action, Liveliness, Observation

log = logging.getLogger("swarm.inbox")

ACTIONS = {"start": Action.START, "hold": Action.HOLD, "stop": Action.STOP,
           "land": Action.LAND, "rtl": Action.RTL,
           # the fastest safe stop of each kind: a copter descends in its land mode where it is
           # (its autopilot brakes first), a rover stops and disarms: exactly land's transitions
           "estop": Action.LAND}
WARN_EVERY_S = 5.0  # undecodable messages on one key: one warning, then one per this period
STAMP_WINDOW_S = 60.0  # a state or observation stamped further from our clock is implausible
COMMAND_WINDOW_S = 10.0  # a command stamped further from our clock than this is refused
# a neighbour publishing one of these phases has left the formation (its autopilot took over,
# or it is landing, returning or on the ground): its states still count (where it is matters
# for collisions) but its edges are released (docs/onboard.md) until it publishes a formation
# phase again
DEPARTED = frozenset({"preempted", "landing", "returning", "stopped"})


@dataclass
class Counters:
    """Per source ("2", "target"): messages received and sequence gaps; undecodable total."""

    received: dict[str, int] = field(default_factory=dict)
    lost: dict[str, int] = field(default_factory=dict)
    last_seq: dict[str, int] = field(default_factory=dict)
    invalid: int = 0
    ignored: int = 0  # valid, but about nothing this agent tracks (or not a kind it reads)
    invalid_by_key: dict[str, int] = field(default_factory=dict)
    _warned: dict[str, tuple[float, int]] = field(default_factory=dict)  # key -> (when, count)

    def bad(self, key: str, now: float) -> int | None:
        """Count an undecodable message on ``key``; the number to report in a warning (the
        first one on a key, then at most one summary per WARN_EVERY_S), else None."""
        self.invalid += 1
        n = self.invalid_by_key[key] = self.invalid_by_key.get(key, 0) + 1
        when, at = self._warned.get(key, (-math.inf, 0))
        if now - when < WARN_EVERY_S:
            return None
        self._warned[key] = (now, n)
        return n - at

    def count(self, src: str, seq: int) -> None:
        last = self.last_seq.get(src, -1)
        if last >= 0 and seq > last + 1:
            self.lost[src] = self.lost.get(src, 0) + seq - last - 1
        self.last_seq[src] = max(last, seq)
        self.received[src] = self.received.get(src, 0) + 1


@dataclass
class CommandGate:
    """Replay protection per sender: a command whose sequence number is below the last one
    accepted from its sender, or stamped more than COMMAND_WINDOW_S from our clock, is refused;
    the same sequence number again (a sender repeating until acknowledged) is acknowledged
    again without acting twice."""

    last_seq: dict[str, int] = field(default_factory=dict)

    def check(self, cmd: msg.Command, now: float) -> tuple[bool, bool, str]:
        """(accepted, act, reason) for one command received at ``now`` (our clock, s)."""
        last = self.last_seq.get(cmd.sender)
        if last is not None and cmd.seq == last:
            return True, False, "duplicate: already accepted"
        if last is not None and cmd.seq < last:
            return False, False, f"replayed: seq {cmd.seq} is older than {last} from {cmd.sender}"
        if abs(now - cmd.t_s) > COMMAND_WINDOW_S:
            return False, False, (f"stale: stamped {now - cmd.t_s:+.1f} s from our clock "
                                  f"(window {COMMAND_WINDOW_S:g} s)")
        self.last_seq[cmd.sender] = cmd.seq
        return True, True, ""


@dataclass(frozen=True)
class Decoded:
    observations: tuple[Observation, ...]
    liveliness: tuple[Liveliness, ...]
    action: Action
    start_epoch_s: float
    # every command addressed to us this period, with the gate's answer (for the acks)
    commands: tuple[tuple[msg.Command, bool, str], ...] = ()


def decode(samples: list[tuple[str, bytes]], alive: list[tuple[str, bool]], agent: int,
           sources: set[int], counters: Counters, now: float | None = None,
           gate: CommandGate | None = None) -> Decoded:
    """The core's view of one period's mesh samples (key, payload) and liveliness changes.

    ``sources`` are the agent numbers this agent tracks (0 = the target). With a ``gate`` (and
    ``now``, our clock) commands pass its replay protection; without one every command acts.
    """
    obs: list[Observation] = []
    action, epoch = Action.NONE, math.nan
    commands = []
    for key, data in samples:
        try:
            m = msg.decode(data)
        except MessageError as exc:
            n = counters.bad(key, time.monotonic())
            if n is not None:
                log.warning("agent %d: dropped %d message(s) on %s, the last: %s", agent, n,
                            key, exc, extra={"agent": agent})
            continue
        if now is not None and isinstance(m, (msg.AgentState, msg.TargetObs)) and \
                abs(m.t_s - now) > STAMP_WINDOW_S:
            # a clock (or a forger) decades off would blow the tracks' covariance up; clock
            # offsets within the window are measured and corrected (docs/mesh.md, Time)
            n = counters.bad(key, time.monotonic())
            if n is not None:
                log.warning("agent %d: dropped %d message(s) on %s, the last stamped %+.0f s "
                            "from our clock", agent, n, key, m.t_s - now,
                            extra={"agent": agent})
            continue
        if isinstance(m, msg.AgentState) and m.agent in sources and m.agent != 0:
            counters.count(str(m.agent), m.seq)
            obs.append(Observation(m.agent, m.t_s, m.x_m, m.y_m, m.vx_m_s, m.vy_m_s,
                                   m.mode not in DEPARTED, m.pos_std_m or math.nan,
                                   m.heading_rad, *_intent(m)))
        elif isinstance(m, msg.TargetObs) and 0 in sources:
            counters.count("target", m.seq)
            obs.append(Observation(0, m.t_s, m.x_m, m.y_m, pos_std_m=m.pos_std_m or math.nan))
        elif isinstance(m, msg.Command) and m.agent in (0, agent):
            ok, act, why = (True, True, "") if gate is None else gate.check(m, now)
            commands.append((m, ok, why))
            if act:
                action, epoch = ACTIONS[m.action], m.start_epoch_s
        else:
            counters.ignored += 1
    live = []
    for key, up in alive:
        src = keys.alive_source(key)
        if src is not None and src in sources:
            live.append(Liveliness(src, up))
    return Decoded(tuple(obs), tuple(live), action, epoch, tuple(commands))


def _intent(m: msg.AgentState) -> tuple[float, float, float, float]:
    """(cmd_v, cmd_w, turn_s, coast_s) of a state; NaN for a sender that does not say."""
    if m.coast_s < 0.0:
        return (math.nan,) * 4
    return m.cmd_v_m_s, m.cmd_w_rad_s, m.turn_s, m.coast_s
