"""The SITL summary's judge of which edges the swarm answers for (swarm.field.sitl._released)."""

from __future__ import annotations

import numpy as np

from swarm.config import load_scenario
from swarm.field.sitl import _handed_back, _released
from swarm.scenario import build


def test_a_silent_agents_target_edge_is_nobodys_until_it_publishes_again():
    """A frozen agent (SIGSTOP) publishes nothing at once; its liveliness lapses only after the
    lease. Its vehicle is nobody's from stale_after_s of silence, not from the lease."""
    m = build(load_scenario("configs/paper-field.toml"))
    epoch = 1000.0
    rx = np.r_[np.arange(1.0, 10.0, 0.05), np.arange(13.0, 20.0, 0.05)] + epoch  # 10-13 s mute
    states = {3: [{"rx": epoch + 1.0, "mode": "running"}]}
    t = np.arange(0.0, 20.0, 0.1)
    _, _, nobody, first = _released(m, states, t, epoch, {}, None, {3: rx})
    e = m.names.index("3_0")
    stale = m.scenario.sensing.stale_after_s
    assert not nobody[t < 10.0 + stale - 0.05, e].any()
    assert nobody[(t > 10.0 + stale + 0.05) & (t < 13.0), e].all()
    assert not nobody[t > 13.1, e].any()
    assert abs(first["3_0"] - (10.0 + stale)) < 0.11
    assert not nobody[:, m.names.index("2_0")].any()  # only its own target edge


def test_a_target_edge_handed_back_near_a_limit_is_the_swarms_once_inside_the_turn_room():
    """Handed back at 13 m (d_max 15) with the target leaving at 1.5 m/s: the turn-around room
    is 1.5 m/s * pi / (pi/2 rad/s) = 3 m, so the edge is the swarm's again below 12 m, not at
    once (it may break 15 m first, as a vehicle facing away must)."""
    m = build(load_scenario("configs/paper-field.toml"))
    e = m.names.index("1_0")
    t = np.arange(0.0, 10.0, 0.1)
    d = np.full((t.size, len(m.names)), 5.0)
    d[:, e] = np.interp(t, [0.0, 2.0, 3.0, 6.0, 8.0], [13.0, 13.0, 15.2, 11.5, 11.0])
    nobody = np.zeros_like(d, dtype=bool)
    nobody[t < 2.0, e] = True  # handed back at 2 s
    v0 = np.tile([1.5, 0.0], (t.size, 1))
    wmax = np.pi / 2
    got = _handed_back(m, nobody, d, v0, wmax)
    assert got[t < 2.0, e].all()
    inside = d[:, e] < m.d_max[e] - 3.0
    first_in = t[np.argmax(inside & (t > 2.0))]
    assert got[(t >= 2.0) & (t < first_in - 1e-9), e].all()
    assert not got[t >= first_in, e].any()
    # at rest the room is none: the swarm's again as soon as it is inside the limits
    still = _handed_back(m, nobody, d, np.zeros_like(v0), wmax)
    assert not still[t >= 2.0, e].any()
