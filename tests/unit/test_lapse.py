"""The rule for resuming a setpoint stream that lapsed past the autopilot's timeout."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from swarm.vehicle.lapse import MODE_READ_AFTER_S, Lapse, Verdict


def test_a_quiet_spell_within_the_timeout_is_no_lapse():
    lap = Lapse()
    assert lap.check(10.0, 0.99, 1.0, 9.5, True) is Verdict.SEND and not lap.lapsed


def test_after_a_lapse_only_a_heartbeat_read_later_in_the_guided_mode_resumes():
    lap = Lapse()
    # thawed after 3 s: the newest heartbeat was read before the freeze, in OFFBOARD
    assert lap.check(10.0, 3.0, 1.0, 7.0, True) is Verdict.LAPSED
    # the queued heartbeats, read at the thaw, still show OFFBOARD: not proof
    assert lap.check(10.05, 3.05, 1.0, 10.01, True) is Verdict.WAIT
    # one read after the drain shows HOLD (PX4's setpoint-loss hold): refused
    assert lap.check(10.6, 3.6, 1.0, 10.5, False) is Verdict.WAIT
    # ArduPilot stays GUIDED: the next heartbeat resumes the stream, and then it is ours
    assert lap.check(11.0, 4.0, 1.0, 10.0 + MODE_READ_AFTER_S, True) is Verdict.RESUMED
    assert not lap.lapsed and lap.check(11.05, 0.05, 1.0, 11.0, True) is Verdict.SEND


def test_clear_takes_the_vehicle_anew():
    lap = Lapse()
    lap.check(5.0, 2.0, 1.0, 0.0, False)
    lap.clear()
    assert lap.check(5.1, 0.0, 1.0, 0.0, False) is Verdict.SEND


@given(st.floats(0.0, 100.0), st.floats(1.0, 10.0), st.floats(0.0, 0.2), st.booleans())
def test_nothing_read_before_the_lapse_plus_the_drain_ever_resumes(quiet, timeout, read_after,
                                                                   guided):
    lap = Lapse()
    first = lap.check(50.0, timeout + quiet, timeout, 49.0, True)
    assert first is Verdict.LAPSED
    # whatever the mode, a heartbeat read within MODE_READ_AFTER_S of the lapse is not proof
    assert lap.check(50.0 + read_after, 0.0, timeout, 50.0 + read_after, guided) is Verdict.WAIT
