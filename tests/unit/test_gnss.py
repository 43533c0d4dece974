"""GNSS presets, the margin rule, fault parsing and the mock's receiver model."""

from __future__ import annotations

import math
import random
import statistics

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mock_vehicle.gnss import Receiver
from swarm import gnss


def test_presets_report_what_their_errors_are():
    rtk, plain = gnss.preset("rtk"), gnss.preset("gnss")
    assert rtk.fix_type == gnss.FIX_RTK_FIXED and plain.fix_type == gnss.FIX_3D
    # what a receiver reports is no smaller than its true per-axis error (conservative)
    assert rtk.h_acc_m >= rtk.sigma_m and plain.h_acc_m >= plain.sigma_m
    # the mock's receivers (independent seeds, one fix each) err as much as the preset says,
    # and that is the field figures: 1-3 m plain, a few cm RTK
    for p, lo, hi in ((plain, 1.0, 3.0), (rtk, 0.0, 0.03)):
        errs = [Receiver(p, random.Random(seed)).sample(0.0, None).dx_m for seed in range(4000)]
        measured = statistics.pstdev(errs)
        assert measured == pytest.approx(p.sigma_m, rel=0.05) and lo <= measured <= hi
    with pytest.raises(ValueError, match="unknown GNSS preset 'dgps'"):
        gnss.preset("dgps")


@given(st.floats(0, 10), st.floats(0, 10))
def test_edge_margin_is_three_sigma_of_both_ends(a, b):
    assert gnss.edge_margin(a, b) == pytest.approx(3.0 * (a + b))
    assert gnss.edge_margin(a, b) == gnss.edge_margin(b, a)


def test_three_sigma_per_end_bounds_the_distance_error_at_99_percent():
    """The rule's evidence: two independent planar errors of per-axis sigma each change a
    distance by more than 3 (sigma + sigma) in fewer than 1 % of draws (a 2-D error exceeds
    3.03 sigma with probability 1 %; the sum of two is tighter than that)."""
    rng = random.Random(5)
    sig, n, over = 1.0, 20000, 0
    for _ in range(n):
        ex = rng.gauss(0, sig) - rng.gauss(0, sig)  # along the edge: the ends' difference
        ey = rng.gauss(0, sig) - rng.gauss(0, sig)
        over += math.hypot(ex, ey) > gnss.edge_margin(sig, sig)
    assert over / n < 0.001


def test_faults_parse_and_bad_ones_say_why():
    f = gnss.parse_fault("glitch:5,-2@20+3")
    assert (f.kind, f.at_s, f.for_s, f.value) == ("glitch", 20.0, 3.0, (5.0, -2.0))
    assert gnss.parse_fault("loss@1+2").value == ()
    assert f.active(20.0) and f.active(22.9) and not f.active(23.0) and not f.active(None)
    for bad, why in (("glitch:5@1+1", "takes 2 value"), ("jam@1+1", "kind must be"),
                     ("loss@x+1", "expected KIND"), ("degrade:1@1+0", "FOR > 0")):
        with pytest.raises(ValueError, match=why):
            gnss.parse_fault(bad)


def test_the_receiver_is_seeded_and_its_bias_has_the_preset_spread():
    p = gnss.preset("gnss")
    a = Receiver(p, random.Random(3))
    b = Receiver(p, random.Random(3))
    assert [a.sample(t * 0.2, None).dx_m for t in range(50)] == \
        [b.sample(t * 0.2, None).dx_m for t in range(50)]
    # the stationary bias spread over many receivers (one draw each at boot)
    biases = [Receiver(p, random.Random(s)).bias[0] for s in range(3000)]
    assert statistics.pstdev(biases) == pytest.approx(p.bias_m, rel=0.06)
    # and it wanders slowly: one receiver's bias 1 s apart is nearly the same
    r = Receiver(p, random.Random(9))
    r.sample(0.0, None)
    b0 = r.bias[0]
    r.sample(1.0, None)
    assert abs(r.bias[0] - b0) < 0.5


def test_faults_change_the_fix_only_while_active():
    faults = (gnss.parse_fault("glitch:5,0@10+2"), gnss.parse_fault("degrade:2.5@20+2"),
              gnss.parse_fault("loss@30+2"))
    r = Receiver(gnss.preset("exact"), random.Random(1), faults)
    before = r.sample(1.0, 9.0)
    assert (before.dx_m, before.valid, before.fix_type) == (0.0, True, gnss.FIX_RTK_FIXED)
    assert r.sample(2.0, 10.5).dx_m == 5.0
    assert r.sample(3.0, 12.0).dx_m == 0.0
    deg = r.sample(4.0, 20.5)
    assert deg.h_acc_m == 2.5 and deg.fix_type == gnss.FIX_3D
    lost = r.sample(5.0, 31.0)
    assert not lost.valid and lost.fix_type == gnss.FIX_NONE and lost.satellites == 0
    assert r.sample(6.0, 33.0).valid
