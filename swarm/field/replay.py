"""``swarm replay RUN_DIR --agent i``: an agent's recorded inputs through the onboard core again.

Without ``--config`` the core is built from the scenario stored in the recording and every
setpoint (v, w, stream flag, vehicle request) must come out bit for bit as recorded: the count
of mismatches is the result. With ``--config OTHER.toml`` the same inputs go through a core
tuned by OTHER (same agent count) and ``--out DIR`` gets both setpoint histories as
``whatif.csv`` and ``whatif.png``. A recording from a field run replays the same way.
"""

from __future__ import annotations

import csv
import struct
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarm.config import Scenario, load_scenario, parse_scenario
from swarm.errors import ConfigError, RecordingError
from swarm.field import inbox, recording
from swarm.onboard.core import OnboardCore
from swarm.onboard.inputs import Inputs, OwnState, Setpoint
from swarm.scenario import build


@dataclass
class ReplayResult:
    agent: int
    steps: int
    mismatches: int
    first_mismatch: str | None
    t: np.ndarray  # (S,) agent clock, s
    recorded: np.ndarray  # (S, 2) v, w
    replayed: np.ndarray  # (S, 2) v, w


def recording_path(run: Path, agent: int) -> Path:
    """The recording of agent i in a sitl run folder (or the file itself)."""
    if run.is_file():
        return run
    return run / "inputs" / f"agent_{agent}.inputs"


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def core_inputs(run: Path, agent: int,
                config: str | None = None) -> tuple[OnboardCore, list[tuple[Inputs, Any]]]:
    """A fresh core for the recording's agent (its stored scenario, or ``config``) and every
    recorded step as (the core's Inputs, the recorded step), decoded as the agent did."""
    path = recording_path(run, agent)
    header, frames = recording.read(path)
    steps = list(frames)
    if header.agent != agent:
        raise RecordingError(f"the recording is of agent {header.agent}, not {agent}")
    sc = load_scenario(config) if config else _stored_scenario(header)
    if config:
        n_rec = _stored_scenario(header).formation.n_agents
        if sc.formation.n_agents != n_rec:
            raise ConfigError(config, f"{sc.formation.n_agents} agents, the recording's swarm "
                                      f"{n_rec}: a what-if retunes the same swarm (its "
                                      f"neighbours' recorded states would not fit)")
    core = OnboardCore(build(sc), agent)
    if steps:  # set once, at the autopilot's connect, before the first step
        try:
            core.plan_ahead(steps[0].plan_ahead_s)
            core.limit_to(steps[0].autopilot_limits)
        except ValueError as exc:
            raise RecordingError(f"{path}: its first step's settings cannot be replayed: "
                                 f"{exc}") from None
    sources = set(core.neighbours) | {0} | set(core.others)
    counters = inbox.Counters()
    gate = inbox.CommandGate()  # the agent's replay protection, from the same start
    out = []
    for s in steps:
        d = inbox.decode([(x.key, x.payload) for x in s.samples], [tuple(a) for a in s.alive],
                         agent, sources, counters, s.now, gate)
        own = None if s.own is None else OwnState(*(getattr(s.own, f)
                                                    for f in s.own.__struct_fields__))
        out.append((Inputs(s.now, own, d.observations, d.liveliness, d.action,
                           s.request_failed, {int(k): v for k, v in s.offsets.items()},
                           d.start_epoch_s), s))
    return core, out


def same_setpoint(sp: Setpoint, s: Any) -> bool:
    """The core's setpoint is the recorded step's, bit for bit."""
    return (_bits(sp.v_m_s) == _bits(s.v_m_s) and _bits(sp.w_rad_s) == _bits(s.w_rad_s)
            and _bits(sp.vz_m_s) == _bits(s.vz_m_s) and sp.stream == s.stream
            and int(sp.request) == s.request)


def replay(run: Path, agent: int, config: str | None = None) -> ReplayResult:
    """Feed the recording through a fresh core; compare setpoints bit for bit."""
    core, steps = core_inputs(run, agent, config)
    ts, rec, out = [], [], []
    mismatches, first = 0, None
    for inp, s in steps:
        sp = core.step(inp).setpoint
        if not same_setpoint(sp, s):
            mismatches += 1
            if first is None:
                first = (f"t = {s.now:.3f}: recorded ({s.v_m_s!r}, {s.w_rad_s!r}, {s.stream}, "
                         f"{s.request}), replayed ({sp.v_m_s!r}, {sp.w_rad_s!r}, {sp.stream}, "
                         f"{int(sp.request)})")
        ts.append(s.now)
        rec.append((s.v_m_s, s.w_rad_s))
        out.append((sp.v_m_s, sp.w_rad_s))
    return ReplayResult(agent, len(ts), mismatches, first, np.array(ts),
                        np.array(rec).reshape(-1, 2), np.array(out).reshape(-1, 2))


def _stored_scenario(header: recording.Header) -> Scenario:
    try:
        return parse_scenario(tomllib.loads(header.scenario), "recording")
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("recording", f"the stored scenario is not valid TOML: {exc}") from None


def write_whatif(res: ReplayResult, out: Path, label: str) -> list[Path]:
    """whatif.csv (t, v and w recorded and replayed) and whatif.png."""
    from swarm.sim import plot

    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "whatif.csv"
    with open(csv_path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "v_recorded", "w_recorded", "v_replayed", "w_replayed"])
        t0 = res.t[0] if res.t.size else 0.0
        for t, a, b in zip(res.t, res.recorded, res.replayed):
            w.writerow([f"{t - t0:.4f}", *(f"{x:.9g}" for x in (*a, *b))])
    png = out / "whatif.png"
    plot.setpoint_comparison(res.t - (res.t[0] if res.t.size else 0.0), res.recorded,
                             res.replayed, ("recorded (as flown)", f"replayed with {label}"),
                             f"agent {res.agent}: the same inputs, two tunings", png)
    return [csv_path, png]
