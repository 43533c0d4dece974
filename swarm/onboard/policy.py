"""The one loss and staleness policy, for the agent and the simulator alike (pure).

Per track: FRESH, NEVER_SEEN (no measurement yet), STALE (newest measurement older than
``stale_after_s``), LEFT (its liveliness token went away). Per agent:

* a neighbour that is STALE or LEFT is **kept at its last estimated position, standing still**:
  its vehicle's own failsafe stops it (PX4 HOLD after COM_OF_LOSS_T, ArduPilot stop after
  GUID_TIMEOUT), the edge stays protected by the safety filter, and the agent keeps enclosing
  the target. Evidence (docs/onboard.md): holding instead let the target run into a stopped
  agent in the SITL kill test (edge 2_0 at 0.78 m against a 0.8 m limit, 3.5 s after the kill);
* the target STALE or LEFT, or any track NEVER_SEEN, makes the agent **hold**: zero setpoint,
  still streamed (the vehicle stays in its guided mode and stops), reason STALE, because it
  cannot follow what it does not see.
"""

from __future__ import annotations

import numpy as np

from swarm.onboard.inputs import TrackState

HOLD_NONE, HOLD_NEVER_SEEN, HOLD_TARGET_LOST = 0, 1, 2
HOLD_OWN_FIX = 3  # the own position is not trustworthy (swarm.onboard.ownfix)
HOLD_FENCE_TARGET = 4  # the target's estimate is outside the geofence
HOLD_START_TIME = 5  # engaged before the start command's common start time: waiting for it
HOLD_NAMES = {HOLD_NONE: "none", HOLD_NEVER_SEEN: "never_seen", HOLD_TARGET_LOST: "target_lost",
              HOLD_OWN_FIX: "own_fix", HOLD_FENCE_TARGET: "fence_target",
              HOLD_START_TIME: "start_time"}


def track_states(initialised: np.ndarray, left: np.ndarray, age_s: np.ndarray,
                 stale_after_s: np.ndarray) -> np.ndarray:
    """TrackState (T,) from each track's measurement state."""
    st = np.full(initialised.shape, TrackState.FRESH, dtype=np.int8)
    st[age_s > stale_after_s] = TrackState.STALE
    st[left] = TrackState.LEFT
    st[~initialised] = TrackState.NEVER_SEEN
    return st


def hold_causes(states: np.ndarray, is_target: np.ndarray, owner: np.ndarray,
                n_agents: int) -> np.ndarray:
    """Why each agent must hold (K,): HOLD_NONE, HOLD_NEVER_SEEN or HOLD_TARGET_LOST."""
    never = np.bincount(owner, states == TrackState.NEVER_SEEN, n_agents) > 0
    lost = (states == TrackState.STALE) | (states == TrackState.LEFT)
    target_lost = np.bincount(owner, lost & is_target, n_agents) > 0
    cause = np.where(target_lost, HOLD_TARGET_LOST, HOLD_NONE)
    return np.where(never, HOLD_NEVER_SEEN, cause).astype(np.int8)


def kept_still(states: np.ndarray, is_target: np.ndarray) -> np.ndarray:
    """Tracks (T,) replaced by their last position with zero velocity: lost neighbours."""
    lost = (states == TrackState.STALE) | (states == TrackState.LEFT)
    return lost & ~is_target
