"""swarm.vehicle.boot_clock: a sample's measurement time from its sender's boot clock."""

from __future__ import annotations

import pytest

from swarm.vehicle.boot_clock import CLOCK_DRIFT, BootClock


def test_the_smallest_delay_seen_sets_the_offset():
    c = BootClock()
    assert c.measured_at(100.0, 5_000) == pytest.approx(100.0)  # first: as received
    # received 10 ms sooner after its stamp than the first: the first was late by that much
    assert c.measured_at(100.09, 5_100) == pytest.approx(100.09)
    assert c.measured_at(100.25, 5_200) == pytest.approx(100.19)  # 60 ms late: stamped back


def test_a_backlog_read_after_a_freeze_keeps_its_old_times():
    c = BootClock()
    for k in range(10):  # 10 Hz, 5 ms after each measurement
        c.measured_at(10.005 + 0.1 * k, 1_000 + 100 * k)
    # frozen 3 s: thirty samples queued, all read at once at t = 14.0
    stamps = [c.measured_at(14.0, 2_000 + 100 * k) for k in range(30)]
    assert stamps[0] == pytest.approx(11.005, abs=1e-3)  # 3 s old, not fresh
    assert stamps[-1] == pytest.approx(13.905, abs=1e-3)


def test_drift_cannot_make_fresh_data_look_old_and_a_reboot_starts_again():
    c = BootClock()
    c.measured_at(0.0, 0)
    # the sender's clock runs 100 ppm slow: after 1000 s its stamps lag ours by 0.1 s, which
    # the allowed drift (CLOCK_DRIFT s/s) covers: a fresh sample still looks fresh
    assert 1000 * CLOCK_DRIFT >= 0.1
    assert c.measured_at(1000.0, 999_900) == pytest.approx(1000.0)
    assert c.reboots == 0
    assert c.measured_at(2000.0, 500) == pytest.approx(2000.0)  # rebooted: as received
    assert c.reboots == 1  # counted: the link asks for its streams again (they were reset)
