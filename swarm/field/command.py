"""``swarm command ACTION``: an operator's command to the swarm, and every agent's answer.

The command goes on ``swarm/<name>/cmd/all`` (or ``cmd/<i>``) and is repeated every
``REPEAT_S`` until every addressed agent has acknowledged it on ``agent/<i>/ack`` (accepted, or
refused with its reason) or the timeout passes: an agent acts once on a sequence number and
answers every repeat (``swarm.field.inbox.CommandGate``), so a lost datagram costs a repeat,
never a second action. The addressed agents are ``--agent I``, or 1..N of the scenario, or
(with ``--swarm`` alone) the agents alive on the mesh. ``start`` carries a start epoch
``lead_s`` (``START_LEAD_S``, 2.5 s) ahead (arming and the prestream come first).
``estop`` is the fastest safe stop of each kind: copters land where they are, rovers stop and
disarm.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from swarm.errors import MessageError, SwarmError
from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.mesh.zenoh_mesh import ZenohMesh

REPEAT_S = 0.25
# the start epoch's lead: arming and PX4's offboard prestream come first. Measured (SITL,
# 2-core machine, with the 1 s prestream of then): a PX4 agent engages 1.1 s after the command
# when the machine is quiet, 2.1 s when all 12 processes share one core; with 1.5 s the PX4
# agents started late on a loaded machine while ArduPilot and MAVSDK ones drove off at the
# start time
START_LEAD_S = 2.5
DISCOVER_S = 1.5  # with --swarm alone: how long to collect the liveliness tokens


@dataclass(frozen=True)
class Answer:
    agent: int
    result: str  # accepted, refused, no answer
    reason: str
    phase: str
    latency_s: float | None


def send(name: str, zenoh_cfg, action: str, agent: int = 0, expected: list[int] | None = None,
         timeout_s: float = 5.0, lead_s: float = START_LEAD_S,
         sender: str = "operator") -> tuple[bool, list[Answer]]:
    """Send ``action`` and collect the answers; (every addressed agent accepted, answers)."""
    with ZenohMesh(zenoh_cfg) as mesh:
        mesh.subscribe(keys.ack(name, "*"), impaired=False)
        return send_on(mesh, name, action, agent, expected, timeout_s, lead_s, sender)


def send_on(mesh: ZenohMesh, name: str, action: str, agent: int = 0,
            expected: list[int] | None = None, timeout_s: float = 5.0,
            lead_s: float = START_LEAD_S,
            sender: str = "operator",
            observe: Callable[[str, bytes], None] | None = None) -> tuple[bool, list[Answer]]:
    """``send`` on an open session subscribed to the acks; ``observe`` sees every other
    sample that arrives meanwhile (the monitor keeps its view)."""
    if action not in msg.COMMANDS:
        raise SwarmError(f"unknown action {action!r}: one of {', '.join(msg.COMMANDS)}")
    if agent:
        addressed = [agent]
    elif expected:
        addressed = list(expected)
    else:
        addressed = _alive_agents(mesh, name)
        if not addressed:
            raise SwarmError(f"no agent of swarm {name!r} is alive on the mesh (wrong "
                             f"--swarm or Zenoh endpoints?)")
    t0 = time.time()
    seq = int(t0 * 1000)  # rises from one operator command to the next
    cmd = msg.Command(msg.SCHEMA_VERSION, seq, t0, action, agent,
                      t0 + lead_s if action == "start" else 0.0, sender)
    key = keys.command(name, agent or "all")
    got: dict[int, msg.Ack] = {}
    when: dict[int, float] = {}
    deadline = time.monotonic() + timeout_s
    next_put = 0.0
    while time.monotonic() < deadline and len(got) < len(addressed):
        if time.monotonic() >= next_put:
            mesh.put(key, msg.encode(cmd))
            next_put = time.monotonic() + REPEAT_S
        for k, data in mesh.poll():
            if observe is not None:
                observe(k, data)
            try:
                m = msg.decode(data)
            except MessageError:
                continue
            if isinstance(m, msg.Ack) and m.seq == seq and m.sender == sender and \
                    m.agent in addressed and m.agent not in got:
                got[m.agent] = m
                when[m.agent] = time.time() - t0
        time.sleep(0.01)  # the answers queue in the subscriber: a bounded wait
    answers = []
    for i in addressed:
        a = got.get(i)
        if a is None:
            answers.append(Answer(i, "no answer", f"nothing within {timeout_s:g} s", "", None))
        else:
            answers.append(Answer(i, "accepted" if a.accepted else "refused", a.reason, a.phase,
                                  when[i]))
    return all(a.result == "accepted" for a in answers), answers


def _alive_agents(mesh: ZenohMesh, name: str) -> list[int]:
    mesh.watch_alive(keys.alive(name, "*"))
    seen: set[int] = set()
    t_end = time.monotonic() + DISCOVER_S
    while time.monotonic() < t_end:
        for key, up in mesh.alive_events():
            src = keys.alive_source(key)
            if src:  # agents only, not the target (0)
                (seen.add if up else seen.discard)(src)
        time.sleep(0.02)  # tokens arrive in the liveliness subscriber: a bounded window
    return sorted(seen)


def render(action: str, ok: bool, answers: list[Answer]) -> str:
    lines = [f"{'agent':>5}  {'result':10}  {'phase':12}  {'ms':>6}  reason"]
    for a in answers:
        ms = f"{a.latency_s * 1000:6.0f}" if a.latency_s is not None else "     -"
        lines.append(f"{a.agent:>5}  {a.result:10}  {a.phase:12}  {ms}  {a.reason}")
    bad = [a for a in answers if a.result != "accepted"]
    lines.append("")
    lines.append(f"{action}: accepted by all {len(answers)}" if ok else
                 f"{action}: NOT accepted by " + ", ".join(f"agent {a.agent} ({a.result}: "
                                                           f"{a.reason})" for a in bad))
    return "\n".join(lines)


def expected_agents(config: str | Path | None) -> tuple[str | None, list[int] | None]:
    """(swarm name, agents 1..N) of a scenario file, or (None, None)."""
    if config is None:
        return None, None
    from swarm.config import load_scenario

    sc = load_scenario(config)
    return sc.name, list(range(1, sc.n_agents + 1))
