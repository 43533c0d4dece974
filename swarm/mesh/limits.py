"""Ingress limits of a mesh session: a rate cap per key, enforced twice, and counted.

A peer that publishes as fast as it can (a bug, or a compromised vehicle on its own keys) must
not stall the control loop that drains the inbox, nor grow its memory. Two layers:

* **in Zenoh, before Python**: ingress downsampling rules (Zenoh's ``downsampling`` config,
  one rule per key: a message on a key is let through only if at least 1/cap s have passed
  since the last one let through on the same link). A rule per key, because a wildcard rule
  is one throttle shared by every key it matches (measured, eclipse-zenoh 1.10: with
  ``state/*`` at 100 Hz, a flood on ``state/3`` starved ``state/1`` completely), and no
  catch-all rule beside them: with ``swarm/<name>/**`` at 10 Hz next to the exact rules,
  ``cmd/all``, ``cmd/2`` and ``target/obs`` shared the catch-all's 10 Hz while
  ``agent/3/state`` kept its own 80 Hz (measured). Zenoh keeps one throttle per link, so a
  flood from one peer does not throttle the same key arriving from another. Only the keys a
  session subscribes to reach it at all; the cost is at most one message per key per 1/cap s
  reaching Python, whatever the flood's rate.
* **here, counted**: a token bucket per key at the same cap (for floods arriving over several
  links at once; every key without a cap shares one bucket at OTHER_RATE_HZ, so that a flood
  over many keys grows no table), an inbox of bounded length, and per-source counters:
  messages admitted, dropped by the bucket, dropped because the inbox was full, and the seconds
  each source spent at its cap (Zenoh's own drops are not visible to Python; a key arriving at
  >= SATURATED of its cap for a whole second is a flood: twice the nominal rate, which a
  legitimate sender never keeps up for a second, while a flood thinned by Zenoh on a starved
  host still reaches it).

A legitimate burst (a Wi-Fi link that stalled and delivers its queue at once) loses all but the
first message of each 1/cap s: a track is refreshed one period later. The caps are FLOOD_FACTOR
times the rate the sender is meant to use, never below MIN_RATE_HZ.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from swarm.mesh import keys
from swarm.mesh.messages import TELEMETRY_RATE_HZ

FLOOD_FACTOR = 4.0  # cap = this x the sender's nominal rate
MIN_RATE_HZ = 50.0  # ... never lower (a target source may publish faster than the agents)
# per command and ack key: Zenoh's throttle keeps the first message of each 1/cap s, so a
# second command within 5 ms of another is dropped (the command tool repeats until it is
# acknowledged); found: at 20 Hz a command sent 30 ms after another was lost
COMMAND_RATE_HZ = 200.0
OTHER_RATE_HZ = 10.0  # every key without a cap of its own, together (Python layer only)
OTHER = "other"
INBOX_CAPACITY = 4096  # messages waiting for the owner's poll
# a key admitted at >= this fraction of its cap for a whole second is a flood. Not near 1:
# Zenoh's downsampler keeps the first message of each 1/cap s *as its receive thread sees
# them*, and a descheduled receiver gets the flood in batches, one let through per batch: with
# the receiver stopped 10 ms of every 40 (emulated host steal) an 80 Hz key got 68-73/s, 20 of
# 60: 56-65/s, 40 of 80: 44-51/s (a quiet host: 79-80/s); CI's host once gave 62/s, and the
# old 0.9 never named the flood
SATURATED = 0.5
WINDOW_S = 1.0
BURST_S = 0.25  # the bucket holds this many seconds of its rate


@dataclass(frozen=True)
class IngressLimits:
    """Per-key caps (msg/s) of one session; every other key shares ``other_hz``."""

    rates: dict[str, float]
    other_hz: float = OTHER_RATE_HZ
    capacity: int = INBOX_CAPACITY

    def zenoh(self) -> dict[str, Any]:
        """The ``downsampling`` item that enforces the caps inside Zenoh (ingress, puts)."""
        rules = [{"key_expr": k, "freq": float(f)} for k, f in sorted(self.rates.items())]
        return {"id": "swarm-ingress", "flows": ["ingress"], "messages": ["put"],
                "rules": rules}

    def bucket(self, key: str) -> str:
        """The key's own bucket, or the shared one."""
        return key if key in self.rates else OTHER

    def cap(self, key: str) -> float:
        return self.rates.get(key, self.other_hz)


def for_swarm(name: str, n_agents: int, control_rate_hz: float) -> IngressLimits:
    """The caps of every key a member of swarm ``name`` may receive."""
    state = max(FLOOD_FACTOR * control_rate_hz, MIN_RATE_HZ)
    tel = max(FLOOD_FACTOR * TELEMETRY_RATE_HZ, MIN_RATE_HZ)
    rates = {keys.target_obs(name): state, keys.command(name, "all"): COMMAND_RATE_HZ}
    for i in range(1, n_agents + 1):
        rates[keys.state(name, i)] = state
        rates[keys.telemetry(name, i)] = tel
        rates[keys.ack(name, i)] = COMMAND_RATE_HZ
        rates[keys.command(name, i)] = COMMAND_RATE_HZ
    return IngressLimits(rates)


def source_of(key: str) -> str:
    """A short name for the counters: the agent number, "target", "cmd" or the key."""
    if key.endswith("/target/obs"):
        return "target"
    if "/cmd/" in key:
        return "cmd"
    i = keys.agent_of(key)
    return str(i) if i is not None else key


@dataclass
class IngressMeter:
    """The Python-side layer: token buckets, the inbox bound, and the counters."""

    limits: IngressLimits
    admitted: dict[str, int] = field(default_factory=dict)
    limited: dict[str, int] = field(default_factory=dict)  # dropped by the bucket
    overflow: int = 0  # dropped: the inbox was full
    flooded_s: dict[str, float] = field(default_factory=dict)  # seconds at the cap
    _tokens: dict[str, float] = field(default_factory=dict)
    _last: dict[str, float] = field(default_factory=dict)
    _window: dict[str, tuple[float, int]] = field(default_factory=dict)
    _flooding: dict[str, float] = field(default_factory=dict)  # key -> when last seen at cap

    def admit(self, key: str, now: float, queued: int) -> bool:
        """Whether a message on ``key`` arriving at ``now`` (s, monotonic) joins an inbox that
        holds ``queued`` messages."""
        cap = self.limits.cap(key)
        key = self.limits.bucket(key)
        src = source_of(key)
        burst = max(cap * BURST_S, 1.0)
        tokens = min(burst, self._tokens.get(key, burst) + (now - self._last.get(key, now)) * cap)
        self._last[key] = now
        if tokens < 1.0:
            self._tokens[key] = tokens
            self.limited[src] = self.limited.get(src, 0) + 1
            return False
        self._tokens[key] = tokens - 1.0
        if queued >= self.limits.capacity:
            self.overflow += 1
            return False
        self.admitted[src] = self.admitted.get(src, 0) + 1
        start, n = self._window.get(key, (now, 0))
        if now - start >= WINDOW_S:
            if n >= SATURATED * cap * (now - start):
                self.flooded_s[src] = self.flooded_s.get(src, 0.0) + (now - start)
                self._flooding[src] = now
            start, n = now, 0
        self._window[key] = (start, n + 1)
        return True

    def flooding(self, now: float) -> list[str]:
        """The sources seen at their cap within the last two windows."""
        return sorted(s for s, t in self._flooding.items() if now - t <= 2.0 * WINDOW_S)

    def dropped(self) -> int:
        return sum(self.limited.values()) + self.overflow
