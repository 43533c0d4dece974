"""Fuzz of the mesh ingress: 1e5 random and mutated messages at an agent's decoder, then its
onboard core: no exception, no non-finite setpoint, and the counters account for every one."""

import math

import numpy as np
import pytest

from swarm.config import load_scenario
from swarm.field import inbox
from swarm.mesh import keys
from swarm.mesh import messages as msg
from swarm.onboard.core import OnboardCore
from swarm.onboard.inputs import Action, Inputs, OwnState
from swarm.scenario import build
from tests.conftest import ROOT

N = 100_000


T0 = 1.8e9  # the agent's clock (Unix s)


def _stamp(rng: np.random.Generator) -> float:
    """Near our clock, or (one in ten) a clock decades off."""
    return float(T0 + (rng.normal(0, 20) if rng.random() < 0.9 else rng.choice([-1, 1]) * 1e9))


def _valid(rng: np.random.Generator, k: int) -> bytes:
    """One of the swarm's message kinds with plausible and implausible values."""
    x, y = (float(v) for v in rng.normal(0.0, 30.0, 2))
    kind = k % 5
    if kind == 0:
        return msg.encode(msg.AgentState(msg.SCHEMA_VERSION, int(rng.integers(-2, 8)), k,
                                         _stamp(rng), x, y,
                                         *(float(v) for v in rng.normal(0, 2, 3)),
                                         str(rng.choice(["running", "idle", "stopped", "??"]))))
    if kind == 1:
        return msg.encode(msg.TargetObs(msg.SCHEMA_VERSION, k, _stamp(rng), x, y,
                                        float(abs(rng.normal(0, 0.1)))))
    if kind == 2:
        return msg.encode(msg.Command(msg.SCHEMA_VERSION, k, _stamp(rng),
                                      str(rng.choice(msg.COMMANDS)), int(rng.integers(0, 7)),
                                      T0, "fuzz"))
    if kind == 3:
        return msg.encode(msg.Ack(msg.SCHEMA_VERSION, 2, k, T0, "start", "x", True))
    return msg.encode(msg.AgentState(msg.SCHEMA_VERSION, 3, k, T0, math.nan, math.inf, 0.0,
                                     0.0, 0.0, "running"))


def _mutate(rng: np.random.Generator, b: bytes) -> bytes:
    a = bytearray(b)
    op = rng.integers(0, 4)
    if op == 0 and a:  # flip bytes
        for i in rng.integers(0, len(a), int(rng.integers(1, 4))):
            a[i] = int(rng.integers(0, 256))
    elif op == 1:  # truncate
        a = a[: int(rng.integers(0, len(a) + 1))]
    elif op == 2:  # insert garbage
        i = int(rng.integers(0, len(a) + 1))
        a[i:i] = rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8).tobytes()
    else:  # pure noise
        a = bytearray(rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8).tobytes())
    return bytes(a)


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no overflow or NaN arithmetic either
def test_a_hundred_thousand_bad_messages_crash_nothing_and_are_all_counted():
    rng = np.random.default_rng(2026)
    name = "paper-field"
    m = build(load_scenario(ROOT / "configs" / "paper-field.toml"))
    core = OnboardCore(m, 2)
    sources = {0, *core.neighbours, *core.others}
    counters, gate = inbox.Counters(), inbox.CommandGate()
    key_pool = [keys.state(name, j) for j in range(1, 6)] + [keys.target_obs(name),
                                                             keys.command(name, "all")]
    accounted = 0
    steps = 0
    batch = 50  # messages per control period
    for start in range(0, N, batch):
        samples = []
        for k in range(start, start + batch):
            b = _valid(rng, k)
            samples.append((key_pool[k % len(key_pool)], b if k % 3 == 0 else _mutate(rng, b)))
        now = T0 + 0.05 * (start // batch)
        d = inbox.decode(samples, [], 2, sources, counters, now, gate)
        accounted += len(samples)
        for o in d.observations:  # what reaches the core is finite (velocity NaN: none sent)
            assert abs(o.t_s - now) <= inbox.STAMP_WINDOW_S
            assert math.isfinite(o.x_m) and math.isfinite(o.y_m)
            assert math.isfinite(o.vx_m_s) or (o.source == 0 and math.isnan(o.vx_m_s))
        if start % 500 == 0:  # through the core every tenth batch: 200 periods
            steps += 1
            own = OwnState(now, *m.p_init[1], 0.0, 0.0, 0.0, True, True, True)
            r = core.step(Inputs(now, own, d.observations,
                                 action=Action.START if steps == 1 else d.action))
            sp = r.setpoint
            assert all(math.isfinite(v) for v in (sp.v_m_s, sp.w_rad_s, sp.vz_m_s))
    assert accounted == N
    used = sum(counters.received.values())
    commands = N - used - counters.invalid - counters.ignored
    assert counters.invalid > 0.5 * N and counters.ignored > 0 and used > 0
    assert 0 <= commands < N / 5  # the rest were commands addressed to agent 2 (or all)
    assert steps == 200
