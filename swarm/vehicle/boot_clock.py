"""When an autopilot (or a tracker) measured a sample, on our monotonic clock, from the
sample's ``time_boot_ms`` (pure arithmetic; receive times are arguments).

The estimate is the sample's boot time plus the smallest receive delay seen so far: a sample
read late, from a backlog after a freeze of our process or a congested link, keeps its old
time instead of looking fresh (found twice: the SIGSTOP test sent a setpoint from a 3 s old
vehicle state; a chaos run's target source, frozen 3 s, then published its backlog of target
positions as new, and an agent steered by a target estimate 5.6 m behind the target). The
smallest delay may rise by ``CLOCK_DRIFT`` per second, so that the two clocks' drift cannot
make fresh data look old; a reboot (boot time going back) starts again.
"""

from __future__ import annotations

import math

CLOCK_DRIFT = 2e-4  # s/s: more than two crystal clocks drift apart (100 ppm each)


class BootClock:
    """One sender's boot clock mapped onto our monotonic clock."""

    def __init__(self) -> None:
        self._offset = math.inf  # our monotonic time minus the sender's boot time, s
        self._last_boot_s = -math.inf
        self._offset_rx = -math.inf
        self.reboots = 0  # times the sender's boot time went back

    def measured_at(self, rx: float, time_boot_ms: float) -> float:
        """Our monotonic time (s) at which a sample received at ``rx`` (monotonic s) and
        stamped ``time_boot_ms`` by its sender was measured."""
        boot = float(time_boot_ms) / 1000.0
        if boot < self._last_boot_s:
            self._offset = math.inf
            self.reboots += 1
        self._last_boot_s = boot
        allowed = self._offset + CLOCK_DRIFT * max(0.0, rx - self._offset_rx)
        self._offset = min(allowed, rx - boot)
        self._offset_rx = rx
        return self._offset + boot
