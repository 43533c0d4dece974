"""The SITL summary's judge of which edges the swarm answers for (swarm.field.sitl._released)."""

from __future__ import annotations

import numpy as np

from swarm.config import load_scenario
from swarm.field.sitl import _released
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
