import math

import pytest

from swarm.errors import MessageError
from swarm.mesh import keys
from swarm.mesh import messages as m


def state(**kw):
    base = dict(version=1, agent=2, seq=1, t_s=1.0, x_m=1.0, y_m=2.0, vx_m_s=0.1, vy_m_s=0.2,
                heading_rad=0.3, mode="running")
    base.update(kw)
    return m.AgentState(**base)


def test_round_trip():
    s = state()
    assert m.decode(m.encode(s)) == s
    c = m.Command(1, 1, 2.0, "start", 0, 5.0)
    assert m.decode(m.encode(c)) == c


@pytest.mark.parametrize("data, match", [
    (b"\x00\x01garbage", "undecodable"),
    (m.encode(state(version=2)), "schema version 2"),
    (m.encode(state(x_m=math.nan)), "non-finite"),
    (m.encode(state(vx_m_s=1e4)), "implausible"),
    (m.encode(state(coast_s=math.nan)), "non-finite"),
    (m.encode(state(cmd_w_rad_s=math.inf)), "non-finite"),
    (m.encode(state(cmd_v_m_s=1e4)), "implausible"),
    (m.encode(m.Command(1, 1, 2.0, "jump")), "not one of"),
    (m.encode(m.TargetObs(1, 1, math.inf, 0.0, 0.0)), "non-finite"),
    (m.encode(m.Telemetry(1, 3, 1, 1.0, "running", "nominal", "",
                          [m.EdgeTelemetry("3_0", 5.0, math.nan, 0.1)], [], 0.0, 0.05, 0.0, 0,
                          True)), "telemetry of agent 3: a non-finite edge"),
])
def test_bad_messages_are_message_errors(data, match):
    with pytest.raises(MessageError, match=match):
        m.decode(data)


def test_keys():
    assert keys.state("paper-field", 3) == "swarm/paper-field/agent/3/state"
    assert keys.target_obs("s") == "swarm/s/target/obs"
    assert keys.alive("s", "target") == "swarm/s/alive/target"
    assert keys.agent_of("swarm/s/agent/12/telemetry") == 12
    with pytest.raises(ValueError):
        keys.state("a/b", 1)


def test_a_state_says_what_its_vehicle_does_unheard():
    """The setpoint its autopilot holds and for how long reach the core's observation; a sender
    that does not say (coast_s -1, an older agent) gives NaN, and the core its defaults."""
    from swarm.field import inbox

    said = state(cmd_v_m_s=1.2, cmd_w_rad_s=-0.5, turn_s=0.5, coast_s=1.15)
    old = state()
    got = []
    for s in (said, old):
        d = inbox.decode([(keys.state("s", 2), m.encode(s))], [], 1, {2}, inbox.Counters())
        got.append(d.observations[0])
    o = got[0]
    assert (o.heading_rad, o.cmd_v_m_s, o.cmd_w_rad_s, o.turn_s, o.coast_s) == \
        (0.3, 1.2, -0.5, 0.5, 1.15)
    assert math.isnan(got[1].coast_s) and math.isnan(got[1].cmd_v_m_s)
