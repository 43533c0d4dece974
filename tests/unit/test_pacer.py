"""The control loop's clock (swarm.field.agent.Pacer) against position streams in real time.

The stream is a thread counting positions at a fixed rate behind the link's ``wait_state``
interface (the real links' own tests cover their side: tests/integration/test_link_contract.py).
"""

from __future__ import annotations

import statistics
import threading
import time

import pytest

from swarm.field.agent import Pacer

DT = 0.05


class Stream:
    """Positions at ``rate_hz`` (0: none), with their arrival times; ``wait_state`` as a link's."""

    def __init__(self, rate_hz: float) -> None:
        self.cv = threading.Condition()
        self.count = 0
        self.arrivals: list[float] = []
        self.done = threading.Event()
        self.rate = rate_hz
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        if self.rate <= 0:
            return
        t = time.monotonic() + 0.013  # a phase of its own
        while not self.done.wait(max(0.0, t - time.monotonic())):  # the stream's own clock
            with self.cv:
                self.count += 1
                self.arrivals.append(time.monotonic())
                self.cv.notify_all()
            t += 1.0 / self.rate

    def wait_state(self, seen: int, timeout_s: float) -> int:
        with self.cv:
            self.cv.wait_for(lambda: self.count > seen, timeout=max(0.0, timeout_s))
            return self.count

    def __enter__(self) -> Stream:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.done.set()
        self.thread.join(2.0)


def _loop(stream: Stream, periods: int) -> list[float]:
    pacer = Pacer(DT, stream)
    starts, tick = [], time.monotonic()
    for _ in range(periods):
        tick = pacer.wait(tick + DT)
        starts.append(time.monotonic())
    return starts


@pytest.mark.parametrize("rate", [20.0, 50.0, 0.0])
def test_the_loop_keeps_its_rate_whatever_the_stream(rate):
    with Stream(rate) as s:
        starts = _loop(s, 40)
    periods = [b - a for a, b in zip(starts[10:], starts[11:])]
    assert statistics.mean(periods) == pytest.approx(DT, rel=0.05)


def test_a_stream_at_the_loops_rate_is_locked_to():
    with Stream(20.0) as s:
        starts = _loop(s, 40)
        arrivals = list(s.arrivals)
    # after the lock, each period starts within a few ms of a position's arrival
    ages = [min(t - a for a in arrivals if a <= t) for t in starts[10:]]
    assert statistics.median(ages) < 0.005
