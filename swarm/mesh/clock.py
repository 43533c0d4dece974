"""The offset of another process's clock from NTP-style exchanges (pure).

Each exchange is (t0, t1, t3): our clock when the question left, the other's reading in its
answer, our clock when the answer arrived. Its offset estimate ``t1 - (t0 + t3) / 2`` is off
by half the difference of the two legs' delays, at most half the round trip, so the exchanges
with the shortest round trips are the trustworthy ones (RFC 5905's clock filter keeps the
shortest). A round trip stretched by a descheduled process (a busy companion computer, a
stolen vCPU) or a queued radio frame is dropped instead of dragging the estimate and its
jitter (found: 4.9 ms of jitter between processes on one machine, with sub-millisecond round
trips, from the standard deviation of every exchange).
"""

from __future__ import annotations

import statistics


def offset_estimate(exchanges: list[tuple[float, float, float]]) -> tuple[float, float, float]:
    """(offset: their clock minus ours, jitter: the spread (std) of the offsets, round trip
    median), seconds, the first two from the half of the exchanges (rounded up) with the
    shortest round trips, from at least one exchange."""
    if not exchanges:
        raise ValueError("no exchange")
    rows = sorted(((t3 - t0, t1 - (t0 + t3) / 2.0) for t0, t1, t3 in exchanges))
    kept = [off for _, off in rows[:(len(rows) + 1) // 2]]
    return (statistics.median(kept), statistics.pstdev(kept),
            statistics.median(r for r, _ in rows))
