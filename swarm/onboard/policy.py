"""The one loss and staleness policy, for the agent and the simulator alike (pure).

Per track: FRESH, NEVER_SEEN (no measurement yet), STALE (newest measurement older than
``stale_after_s``), LEFT (its liveliness token went away). Per agent:

* a neighbour that is STALE or LEFT is **coasted, then kept still**: its vehicle drives its last
  setpoint until its autopilot's setpoint-loss failsafe stops it (PX4 HOLD after COM_OF_LOSS_T,
  ArduPilot stop after GUID_TIMEOUT; each agent publishes that timeout and the setpoint it sent
  with its state), so the estimate drives that setpoint from the newest state for that long,
  then brakes at the vehicles' acceleration limit and stands where that ends (``coasted``).
  The edge stays protected by the safety filter, and the agent keeps enclosing the target.
  Evidence
  (docs/onboard.md): holding instead let the target run into a stopped agent in the SITL kill
  test (edge 2_0 at 0.78 m against a 0.8 m limit, 3.5 s after the kill); kept still at once
  where it was last heard, a frozen ArduPilot vehicle drove on for 3 s unseen (3-4 at 0.53 m
  in a chaos run); coasted on its last velocity instead of its setpoint, a vehicle frozen while
  braking from 2.7 to 1 m/s became a phantom 2 m off that its neighbour fled from, breaking
  its target edge (3_0 at 15.016 m). A neighbour's estimate is coasted from ``COAST_AFTER_S``
  without a state, before it is STALE: the filter's constant velocity is the wrong guess then;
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
COAST_AFTER_S = 0.25  # s without a state (five 20 Hz periods): a neighbour is coasted
COAST_STEP_S = 0.05  # s: the integration step of ``coasted``
COAST_TAIL_S = 3.0  # s: at most this long braking after the coast (then it stands)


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


def coasting(states: np.ndarray, is_target: np.ndarray, age_s: np.ndarray) -> np.ndarray:
    """Tracks (T,) whose estimate is the coasted one (``coasted``): neighbours STALE, LEFT, or
    without a state for COAST_AFTER_S."""
    lost = (states == TrackState.STALE) | (states == TrackState.LEFT)
    late = (states == TrackState.FRESH) & (age_s > COAST_AFTER_S)
    return (lost | late) & ~is_target


def coasted(xy: np.ndarray, v: np.ndarray, heading: np.ndarray, v_cmd: np.ndarray,
            w_cmd: np.ndarray, turn_s: np.ndarray, coast_s: np.ndarray, a_max: np.ndarray,
            age_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where an unheard vehicle is ``age_s`` (T,) after its newest state: position xy (T, 2) m,
    velocity v (T, 2) m/s and heading (T,) rad then (NaN: along v). For ``coast_s`` its
    autopilot drives the last setpoint, forward speed ``v_cmd`` (reached at ``a_max`` m/s^2;
    NaN: the speed it had) turning at ``w_cmd`` rad/s for the first ``turn_s`` of it (NaN: 0;
    a PX4 rover holds the bearing it was sent, an ArduPilot one the turn rate); then it brakes
    at ``a_max`` and stands. Positions (T, 2) and velocities (T, 2)."""
    speed = np.hypot(v[:, 0], v[:, 1])
    th = np.where(np.isfinite(heading), heading, np.arctan2(v[:, 1], v[:, 0]))
    vc = np.maximum(np.where(np.isfinite(v_cmd), v_cmd, speed), 0.0)
    w = np.where(np.isfinite(w_cmd), w_cmd, 0.0)
    c = np.maximum(np.where(np.isfinite(coast_s), coast_s, 0.0), 0.0)
    turn = np.minimum(np.maximum(np.where(np.isfinite(turn_s), turn_s, 0.0), 0.0), c)
    a = np.maximum(a_max, 1e-6)
    # nothing changes once it stands: integrate no further than the coast and a stop
    end = c + np.minimum(np.maximum(speed, vc) / a, COAST_TAIL_S)
    age = np.maximum(np.where(np.isfinite(age_s), age_s, 0.0), 0.0)
    stands = age >= end  # braked to a stop, or braking longer than COAST_TAIL_S: it stands
    age = np.minimum(age, end)
    p = xy.astype(float).copy()
    for k in range(int(np.ceil(float(age.max(initial=0.0)) / COAST_STEP_S))):
        t0 = k * COAST_STEP_S
        h = np.clip(age - t0, 0.0, COAST_STEP_S)
        hc = np.clip(c - t0, 0.0, h)  # the part of the step still coasting, then braking
        for goal, dt, t_in in ((vc, hc, t0), (0.0, h - hc, t0 + hc)):
            dv = goal - speed
            tg = np.minimum(np.abs(dv) / a, dt)  # reaching the goal speed within it
            s_new = speed + np.sign(dv) * a * tg
            turning = w * np.clip(turn - t_in, 0.0, dt)  # heading change in it
            mid = th + 0.5 * turning
            ds = 0.5 * (speed + s_new) * tg + s_new * (dt - tg)
            p[:, 0] += ds * np.cos(mid)
            p[:, 1] += ds * np.sin(mid)
            th = th + turning
            speed = s_new
    speed = np.where(stands, 0.0, speed)
    return p, np.stack([speed * np.cos(th), speed * np.sin(th)], axis=1)
