"""Scheduled faults of a software-in-the-loop run: what each does to which process, and when.

One schedule serves ``swarm sitl``'s single-fault options (``--kill-agent``, ``--sigstop``,
``--deafen``, ``--takeover``) and ``swarm chaos`` plans. A fault starts at ``at_s`` after the
start and, where it has a duration, ends ``for_s`` later. How each kind acts:

============  ===============================================================================
kill          SIGKILL agent I (its vehicle's own failsafe takes it)
restart       SIGKILL agent I, start it again ``for_s`` later (it comes back idle: a start
              command is the operator's decision)
freeze        SIGSTOP agent I, SIGCONT ``for_s`` later (a hung process, a radio gone silent)
stall         agent I's control loop blocks ``for_s`` (its process and transmit thread live)
overload      agent I's control loop is late for ``for_s``: each period a random 0 to 1.5
              periods longer (a starved companion computer: a third beyond the watchdog)
one_way       vehicle I's autopilot hears nothing for ``for_s`` (its telemetry still flows)
takeover      vehicle I's pilot takes it over (mode change on the transmitter)
gnss_glitch   vehicle I's receiver jumps ``offset_m`` (east, north) for ``for_s``
low_battery   vehicle I's battery drains at ``drain_pct_min`` % per armed minute
target_loss   the target source freezes (SIGSTOP) for ``for_s``: no observations, its
              liveliness lapses after the lease
flood         a mesh peer publishes on the agents' keys for ``for_s``, ``rate_hz`` messages a
              second on each (25 to 100 times the caps; 0: as fast as it can, which on a
              machine that also runs the whole swarm starves it of CPU rather than flooding)
partition     agents in ``group`` and the others stop hearing each other for ``for_s``
mesh_burst    every agent's mesh delays (``delay_ms``) and drops (``loss``) for ``for_s``
clock_jump    agent I's clock jumps by ``offset_s`` (and stays)
start         not a fault: the operator's start command to agent I (all without a vehicle),
              as an operator re-engages a vehicle that was handed off
============  ===============================================================================

The last three act through each agent's fault file (``--faults FILE``, polled once a second
by the agent: ``swarm.field.agent``); they are in-process impairments of what the agent's
mesh receives: a partition drops the other side's states and observations, not liveliness or
queries. With ``--netns`` (root: ``swarm.field.netns``) partitions and burst loss are real
instead, on the links between the vehicles' network namespaces; burst delay stays in-process
(this machine's kernel has no netem).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from swarm.config import Table
from swarm.errors import ConfigError

# kinds that need a vehicle, a duration; kinds that act through the agents' fault files
KINDS = ("kill", "restart", "freeze", "stall", "overload", "one_way", "takeover", "gnss_glitch",
         "low_battery", "target_loss", "flood", "partition", "mesh_burst", "clock_jump",
         "start")
NEEDS_VEHICLE = frozenset({"kill", "restart", "freeze", "stall", "overload", "one_way",
                           "takeover",
                           "gnss_glitch", "low_battery", "clock_jump"})
NEEDS_DURATION = frozenset({"restart", "freeze", "stall", "overload", "one_way", "gnss_glitch",
                            "target_loss", "flood", "partition", "mesh_burst"})
VIA_FILE = frozenset({"partition", "mesh_burst", "clock_jump"})


@dataclass(frozen=True)
class Fault:
    kind: str
    at_s: float  # after the start (scenario time 0)
    for_s: float = 0.0
    vehicle: int | None = None
    group: tuple[int, ...] = ()  # partition: the agents on one side
    offset_m: tuple[float, float] = (0.0, 0.0)  # gnss_glitch: east, north
    offset_s: float = 0.0  # clock_jump
    delay_ms: float = 0.0  # mesh_burst
    loss: float = 0.0  # mesh_burst: fraction dropped
    drain_pct_min: float = 0.0  # low_battery
    rate_hz: float = 2000.0  # flood: messages per second on each key (0: as fast as it can)

    @property
    def name(self) -> str:
        who = f" {self.vehicle}" if self.vehicle is not None else ""
        return f"{self.kind}{who} at {self.at_s:g} s"


def check(f: Fault, n_agents: int, duration_s: float) -> Fault:
    """The fault, or a ConfigError that says what is wrong with it."""
    where = f"fault {f.name}"
    if f.kind not in KINDS:
        raise ConfigError(where, f"unknown kind {f.kind!r}; one of {', '.join(KINDS)}")
    if not (math.isfinite(f.at_s) and 0.0 <= f.at_s < duration_s):
        raise ConfigError(where, f"at_s must be within the run (0 to {duration_s:g} s)")
    if f.kind in NEEDS_VEHICLE and not (f.vehicle is not None and 1 <= f.vehicle <= n_agents):
        raise ConfigError(where, f"needs vehicle = 1..{n_agents}")
    if f.kind in NEEDS_DURATION and not (math.isfinite(f.for_s) and f.for_s > 0.0):
        raise ConfigError(where, "needs for_s > 0")
    if f.kind == "partition" and not (f.group and all(1 <= i <= n_agents for i in f.group)
                                      and len(set(f.group)) < n_agents):
        raise ConfigError(where, f"needs group = a proper subset of 1..{n_agents}")
    if f.kind == "mesh_burst" and not (0.0 <= f.loss < 1.0 and f.delay_ms >= 0.0):
        raise ConfigError(where, "needs 0 <= loss < 1 and delay_ms >= 0")
    if f.kind == "low_battery" and not f.drain_pct_min > 0.0:
        raise ConfigError(where, "needs drain_pct_min > 0")
    return f


def from_table(t: Any, where: str = "fault") -> Fault:
    """One ``[[fault]]`` table of a plan; a ConfigError naming the key (``where``.key) that is
    missing, unknown or of the wrong type (a vehicle of 2.7 or inf is not truncated)."""
    tb = Table(t, where)
    group = tb.raw("group", [])
    if not isinstance(group, list) or any(isinstance(i, bool) or not isinstance(i, int)
                                          for i in group):
        raise ConfigError(tb.key("group"), f"expected a list of agent numbers, got {group!r}")
    f = Fault(tb.string("kind"), tb.number("at_s"), tb.number("for_s", 0.0),
              tb.integer("vehicle") if tb.has("vehicle") else None, tuple(group),
              tb.vector("offset_m", 2, [0.0, 0.0], scalar_ok=False),  # type: ignore[arg-type]
              tb.number("offset_s", 0.0), tb.number("delay_ms", 0.0), tb.number("loss", 0.0),
              tb.number("drain_pct_min", 0.0), tb.number("rate_hz", 2000.0, nonneg=True))
    tb.done()
    return f


def agent_args(faults: list[Fault], i: int, fault_file: Path | None) -> list[str]:
    """Agent i's command-line part of the schedule."""
    out: list[str] = []
    for f in faults:
        if f.kind == "stall" and f.vehicle == i:
            out += ["--inject-stall", f"{f.at_s:g}", f"{f.for_s:g}"]
        if f.kind == "overload" and f.vehicle == i:
            out += ["--inject-overload", f"{f.at_s:g}", f"{f.for_s:g}"]
    if fault_file is not None and any(f.kind in VIA_FILE for f in faults):
        out += ["--faults", str(fault_file)]
    return out


def mock_args(faults: list[Fault], i: int) -> list[str]:
    """Vehicle i's mock's command-line part of the schedule (the mock times these itself)."""
    out: list[str] = []
    for f in faults:
        if f.vehicle != i:
            continue
        if f.kind == "gnss_glitch":
            e, n = f.offset_m
            out += ["--gnss-fault", f"glitch:{e:g},{n:g}@{f.at_s:g}+{f.for_s:g}"]
        elif f.kind == "low_battery":
            out += ["--battery-drain", f"{f.drain_pct_min:g}"]
    return out


@dataclass
class FileState:
    """What one agent's fault file says now (written by the runner, read by the agent)."""

    delay_ms: float = 0.0
    loss: float = 0.0
    blocked: list[int] = field(default_factory=list)  # sources not heard (0 = the target)
    clock_offset_s: float = 0.0

    def as_json(self) -> dict[str, Any]:
        return {"delay_ms": self.delay_ms, "loss": self.loss, "blocked": self.blocked,
                "clock_offset_s": self.clock_offset_s}


def _active(f: Fault, t: float) -> bool:
    return t >= f.at_s and (f.kind == "clock_jump" or t < f.at_s + f.for_s)


def kernel_state(faults: list[Fault], t: float) -> tuple[frozenset[int], float]:
    """With vehicles in network namespaces: the group partitioned off at ``t`` (the union of
    the active partitions) and the links' packet loss (the active bursts' combined)."""
    group: set[int] = set()
    keep = 1.0
    for f in faults:
        if f.kind == "partition" and _active(f, t):
            group |= set(f.group)
        elif f.kind == "mesh_burst" and _active(f, t):
            keep *= 1.0 - f.loss
    return frozenset(group), 1.0 - keep


def file_states(faults: list[Fault], t: float, n_agents: int,
                kernel: bool = False) -> dict[int, FileState]:
    """Every agent's fault-file contents at ``t`` s after the start; ``kernel``: partitions
    and burst loss are the namespaces' real links' (``kernel_state``), not the files'."""
    out = {i: FileState() for i in range(1, n_agents + 1)}
    for f in faults:
        if f.kind not in VIA_FILE or not _active(f, t):
            continue
        if f.kind == "clock_jump":
            out[f.vehicle].clock_offset_s += f.offset_s  # type: ignore[index]
        elif f.kind == "mesh_burst":
            for s in out.values():
                s.delay_ms = max(s.delay_ms, f.delay_ms)
                if not kernel:
                    s.loss = 1.0 - (1.0 - s.loss) * (1.0 - f.loss)
        elif not kernel:  # partition
            side = set(f.group)
            for i, s in out.items():
                other = [j for j in range(1, n_agents + 1) if (j in side) != (i in side)]
                s.blocked = sorted(set(s.blocked) | set(other))
    return out
