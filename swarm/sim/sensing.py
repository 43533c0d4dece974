"""Simulated sensing for the deployed simulator: what each agent's mesh would deliver.

Every control period each agent publishes its state (position and velocity, as an
``AgentState`` does) and the target tracker the target's position (a ``TargetObs``), each with
the Gaussian noise of ``[sensing]``. Every receiving track gets a copy with probability
1 - (1 - sensing.dropout)(1 - network.loss), after a delay max(0, sensing.delay_s +
network.delay_ms / 1000 + N(0, network.jitter_ms / 1000)); copies are delivered at the first
control instant at or after their arrival, in arrival order, which is how the agent drains its
mesh inbox once per period. A copy still in flight when its slot of the delay line is reused is
counted in ``overflowed`` (it would need a delay beyond six jitter deviations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm.config import Scenario


@dataclass(frozen=True)
class LinkParams:
    """Per receiving track (T,): delay (s), jitter std (s), loss probability."""

    delay: np.ndarray
    jitter: np.ndarray
    loss: np.ndarray

    @staticmethod
    def of(scenarios: list[Scenario], track_scenario: np.ndarray) -> LinkParams:
        d = [s.sensing.delay_s + s.network.delay_ms / 1000.0 for s in scenarios]
        j = [s.network.jitter_ms / 1000.0 for s in scenarios]
        loss = [1.0 - (1.0 - s.sensing.dropout) * (1.0 - s.network.loss) for s in scenarios]
        return LinkParams(np.array(d)[track_scenario], np.array(j)[track_scenario],
                          np.array(loss)[track_scenario])


class DelayLine:
    """Messages in flight to T tracks, one slot per control period of sending."""

    def __init__(self, links: LinkParams, dt: float, horizon_s: float = math.inf) -> None:
        """``horizon_s``: the run's length; nothing sent arrives later than that in it, so no
        slot needs to live longer (a 1e9 s delay asked for 3.6 TiB of slots)."""
        T = links.delay.size
        worst = min(float(np.max(links.delay + 6.0 * links.jitter, initial=0.0)), horizon_s)
        self.depth = int(math.ceil(worst / dt)) + 2
        self.links = links
        self.t = np.zeros((self.depth, T))
        self.arrival = np.full((self.depth, T), np.inf)
        self.z = np.zeros((self.depth, T, 2, 2))
        self.has_vel = np.zeros((self.depth, T), dtype=bool)
        self.overflowed = 0
        self.sent = 0
        self.dropped = 0

    def send(self, k: int, t: float, z: np.ndarray, has_vel: np.ndarray,
             rng: np.random.Generator) -> None:
        """Period k's messages (one per track, z (T, 2, 2)) sent at t: impaired, queued."""
        slot = k % self.depth
        self.overflowed += int(np.isfinite(self.arrival[slot]).sum())
        L = self.links
        delay = np.maximum(L.delay + rng.standard_normal(L.delay.size) * L.jitter, 0.0)
        lost = rng.random(L.delay.size) < L.loss
        self.sent += L.delay.size
        self.dropped += int(lost.sum())
        self.t[slot] = t
        self.arrival[slot] = np.where(lost, np.inf, t + delay)
        self.z[slot] = z
        self.has_vel[slot] = has_vel

    def deliver(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(track, stamp, z, has_vel) of every copy due by ``now``, in arrival order."""
        slot, track = np.nonzero(self.arrival <= now)
        order = np.lexsort((slot, self.arrival[slot, track]))
        slot, track = slot[order], track[order]
        out = track, self.t[slot, track], self.z[slot, track], self.has_vel[slot, track]
        self.arrival[slot, track] = np.inf
        return out
