"""The mesh's ingress limits: caps per key, the token bucket, the inbox bound, flood counters."""

import pytest

from swarm.mesh import keys
from swarm.mesh.limits import (
    COMMAND_RATE_HZ,
    OTHER_RATE_HZ,
    IngressLimits,
    IngressMeter,
    for_swarm,
    source_of,
)


def test_every_key_a_member_receives_has_its_own_cap_and_the_rest_one_together():
    lim = for_swarm("s", 3, 20.0)
    assert lim.cap(keys.state("s", 2)) == 80.0  # 4 x 20 Hz
    assert lim.cap(keys.target_obs("s")) == 80.0
    assert lim.cap(keys.telemetry("s", 3)) == 50.0  # 4 x 5 Hz is below the 50 Hz floor
    assert lim.cap(keys.command("s", "all")) == COMMAND_RATE_HZ
    assert lim.cap(keys.state("s", 9)) == OTHER_RATE_HZ  # no such agent
    z = lim.zenoh()
    assert z["flows"] == ["ingress"] and z["messages"] == ["put"]
    exprs = [r["key_expr"] for r in z["rules"]]
    # one exact rule per key, no wildcard (a wildcard rule is one throttle for all it matches)
    assert len(exprs) == len(set(exprs)) == 4 * 3 + 2
    assert not any("*" in e for e in exprs)


def test_sources_are_named_for_the_counters():
    assert source_of(keys.state("s", 4)) == "4"
    assert source_of(keys.target_obs("s")) == "target"
    assert source_of(keys.command("s", 2)) == "cmd"
    assert source_of("swarm/s/other") == "swarm/s/other"


def test_a_sender_at_its_nominal_rate_is_never_limited_nor_called_a_flood():
    lim = for_swarm("s", 2, 20.0)
    m = IngressMeter(lim)
    k = keys.state("s", 1)
    assert all(m.admit(k, 0.05 * i, 0) for i in range(400))  # 20 s at 20 Hz
    assert m.dropped() == 0 and m.flooding(20.0) == [] and m.flooded_s == {}
    assert m.admitted == {"1": 400}


def test_a_flood_is_cut_to_the_cap_counted_and_named_while_others_pass():
    lim = for_swarm("s", 2, 20.0)
    m = IngressMeter(lim)
    flood, other = keys.state("s", 2), keys.state("s", 1)
    t, n_other, ok_other = 0.0, 0, 0
    for i in range(30000):  # 3 s at 10 kHz on agent 2's key, agent 1 at 20 Hz beside it
        t = i * 1e-4
        m.admit(flood, t, 0)
        if i % 500 == 0:
            n_other += 1
            ok_other += m.admit(other, t, 0)
    assert ok_other == n_other
    # admitted: the burst (0.25 s of the cap) + the cap per second
    assert m.admitted["2"] == pytest.approx(80.0 * 3 + 20, abs=2)
    assert m.limited["2"] == 30000 - m.admitted["2"]
    assert m.flooding(t) == ["2"] and m.flooded_s["2"] >= 2.0
    assert m.flooding(t + 2.5) == []  # it stopped


def test_a_flood_thinned_by_a_starved_receiver_is_still_named():
    # Zenoh lets one message per batch through to a descheduled receiver: 44-65/s of an 80 Hz
    # cap measured under emulated host steal; 0.6 of the cap here, one message per 1/48 s
    m = IngressMeter(for_swarm("s", 2, 20.0))
    k = keys.state("s", 2)
    t = [i / 48.0 for i in range(48 * 4)]
    assert all(m.admit(k, ti, 0) for ti in t)
    assert m.flooding(t[-1]) == ["2"]


def test_twice_the_nominal_rate_is_where_a_flood_begins():
    lim = for_swarm("s", 2, 20.0)  # states: 20 Hz nominal, 80 Hz cap
    for rate, named in ((38.0, []), (42.0, ["1"])):
        m = IngressMeter(lim)
        t = [i / rate for i in range(int(rate * 4))]
        assert all(m.admit(keys.state("s", 1), ti, 0) for ti in t)
        assert m.flooding(t[-1]) == named, rate


def test_keys_without_a_cap_share_one_bucket():
    m = IngressMeter(for_swarm("s", 2, 20.0))
    # a flood over a thousand distinct keys: one shared bucket, no table growing per key
    ok = sum(m.admit(f"swarm/s/x/{k}", 1e-4 * k, 0) for k in range(1000))
    assert ok == pytest.approx(OTHER_RATE_HZ * 0.25 + OTHER_RATE_HZ * 0.1, abs=1.5)
    assert len(m._tokens) == 1 and set(m.limited) == {"other"}


def test_a_full_inbox_drops_and_counts():
    m = IngressMeter(IngressLimits({"k": 1000.0}, capacity=10))
    assert m.admit("k", 0.0, 9)
    assert not m.admit("k", 0.001, 10)
    assert m.overflow == 1 and m.dropped() == 1
