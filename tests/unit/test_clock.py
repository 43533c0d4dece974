"""The clock-offset estimate from NTP-style exchanges: known values and properties."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarm.mesh.clock import offset_estimate


def test_symmetric_exchanges_give_the_offset_exactly():
    # their clock 0.25 s ahead; 2 ms each way
    ex = [(t, t + 0.002 + 0.25, t + 0.004) for t in (10.0, 11.0, 12.0)]
    off, jit, rtt = offset_estimate(ex)
    assert off == pytest.approx(0.25) and jit == pytest.approx(0.0, abs=1e-12)
    assert rtt == pytest.approx(0.004)


def test_a_stretched_round_trip_moves_neither_offset_nor_jitter():
    """Four exchanges of 1 ms each way; one whose answer waited 100 ms in a descheduled
    responder (the question's leg 100 ms long): the std of all five was 20 ms."""
    ex = [(t, t + 0.001, t + 0.002) for t in (1.0, 2.0, 3.0, 4.0)]
    ex.append((5.0, 5.1, 5.101))
    off, jit, _ = offset_estimate(ex)
    assert off == pytest.approx(0.0, abs=1e-9) and jit == pytest.approx(0.0, abs=1e-9)


def test_no_exchange_is_an_error():
    with pytest.raises(ValueError):
        offset_estimate([])


@given(st.lists(st.tuples(st.floats(0.0, 0.05), st.floats(0.0, 0.05)), min_size=1, max_size=9),
       st.floats(-10.0, 10.0))
def test_the_error_is_within_half_the_longest_kept_round_trip(legs, true_offset):
    """Whatever the two legs' delays, each kept offset is off by at most half its round trip,
    and the kept ones are the shortest: the estimate is within half the median round trip
    (and never beyond the largest one)."""
    ex = [(float(k), k + up + true_offset, k + up + down) for k, (up, down) in enumerate(legs)]
    off, jit, rtt = offset_estimate(ex)
    rtts = sorted(up + down for up, down in legs)
    assert abs(off - true_offset) <= rtts[(len(rtts) - 1) // 2] / 2 + 1e-9
    assert jit >= 0.0 and rtt <= rtts[-1] + 1e-12
