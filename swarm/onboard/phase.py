"""The flight cycle of a vehicle, vectorised over K agents (pure).

    IDLE --start--> STARTING (rovers, copters in the air: arm, enter OFFBOARD / GUIDED;
                  refused, asked again up to ENGAGE_TRIES times in all, then back to IDLE)
         --start--> TAKING_OFF (copters on the ground: arm, take off to the layer)
    TAKING_OFF --at the layer--> STARTING --armed and guided--> RUNNING (enclosing)
    any --hold--> HOLDING (the autopilot's hold: copters hover, rovers stop)
    any --land--> LANDING (copters) --landed and disarmed--> STOPPED
    any --rtl---> RETURNING --landed and disarmed--> STOPPED
    any --stop--> STOPPED (hold and disarm; a copter in the air is held instead: no command
                  ever disarms a vehicle in the air)
    RUNNING, TAKING_OFF, HOLDING, LANDING, RETURNING --the autopilot takes over--> PREEMPTED

An operator command always wins and issues its vehicle request; the autopilot's own reports
(armed, mode, landed, height) move the cycle on. The autopilot leaving our control (a pilot's
mode switch, an autopilot failsafe, a disarm) hands the vehicle over at once: PREEMPTED sends
nothing and never re-enters the guided mode by itself; only a new operator start does. The
shell carries the requests out.
"""

from __future__ import annotations

import numpy as np

from swarm.onboard.inputs import Action, Phase, Request

LAYER_TOLERANCE_M = 0.5  # a copter within this of its layer has finished its takeoff
# an engage the autopilot refused is asked again on the next period, twice, before the cycle
# goes back to IDLE: PX4 answers TEMPORARILY_REJECTED for what passes a moment later (OFFBOARD
# before its setpoint stream is seen, a check still settling), MAVLink's "try again later"
ENGAGE_TRIES = 3


def on_action(phase: np.ndarray, action: np.ndarray, copter: np.ndarray,
              airborne: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(next phase, vehicle request, controller reset) for operator actions (K,)."""
    action = np.asarray(action, dtype=np.intp)
    flying = np.asarray(copter, dtype=bool) & np.asarray(airborne, dtype=bool)
    ground_copter = np.asarray(copter, dtype=bool) & ~flying
    nxt = np.asarray(phase, dtype=np.int8).copy()
    req = np.zeros(nxt.shape, dtype=np.int8)
    if not action.any():  # no command this period (nearly every one): nothing changes
        return nxt, req, np.zeros(nxt.shape, dtype=bool)

    def put(mask, ph, rq) -> None:
        nxt[mask] = np.broadcast_to(ph, nxt.shape)[mask]
        req[mask] = np.broadcast_to(rq, req.shape)[mask]

    start = action == Action.START
    put(start, np.where(ground_copter, Phase.TAKING_OFF, Phase.STARTING),
        np.where(ground_copter, Request.TAKEOFF, Request.ENGAGE))
    put(action == Action.HOLD, Phase.HOLDING, Request.HOLD)
    put(action == Action.STOP, np.where(flying, Phase.HOLDING, Phase.STOPPED),
        np.where(flying, Request.HOLD, Request.STOP))
    put(action == Action.LAND, np.where(flying, Phase.LANDING, Phase.STOPPED),
        np.where(flying, Request.LAND, Request.STOP))
    put(action == Action.RTL, Phase.RETURNING, Request.RTL)
    return nxt, req, start


def on_vehicle(phase: np.ndarray, armed: np.ndarray, guided: np.ndarray,
               failed: np.ndarray, landed: np.ndarray | None = None,
               pilot: np.ndarray | None = None, at_layer: np.ndarray | None = None,
               just: np.ndarray | None = None,
               retry: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(next phase, vehicle request) after the autopilot's report. ``just``: the phase was set
    by an operator command this step (its request not carried out yet: no verdict on it);
    ``retry``: a failed engage may be asked again (the caller counts the ENGAGE_TRIES)."""
    K = np.shape(phase)
    if np.all(phase == Phase.RUNNING) and np.all(np.logical_and(armed, guided)):
        # enclosing under our control (nearly every period): nothing changes, nothing to ask
        return np.asarray(phase, dtype=np.int8).copy(), np.zeros(K, dtype=np.int8)
    landed = np.ones(K, dtype=bool) if landed is None else np.asarray(landed, dtype=bool)
    pilot = np.zeros(K, dtype=bool) if pilot is None else np.asarray(pilot, dtype=bool)
    at_layer = np.zeros(K, dtype=bool) if at_layer is None else np.asarray(at_layer, dtype=bool)
    settled = np.ones(K, dtype=bool) if just is None else ~np.asarray(just, dtype=bool)
    again = np.zeros(K, dtype=bool) if retry is None else np.asarray(retry, dtype=bool)
    starting = phase == Phase.STARTING
    nxt = np.where(starting & armed & guided, Phase.RUNNING, phase)
    nxt = np.where((phase == Phase.RUNNING) & ~(armed & guided), Phase.PREEMPTED, nxt)
    nxt = np.where(starting & failed & ~again, Phase.IDLE, nxt)
    req = np.where(starting & failed & again, Request.ENGAGE, 0)
    tk = (phase == Phase.TAKING_OFF) & settled
    up = tk & armed & at_layer & ~failed
    nxt = np.where(up, Phase.STARTING, nxt)
    req = np.where(up, Request.ENGAGE, req)
    nxt = np.where(tk & failed, Phase.IDLE, nxt)
    nxt = np.where(tk & ~failed & (~armed | pilot), Phase.PREEMPTED, nxt)
    down = ((phase == Phase.LANDING) | (phase == Phase.RETURNING)) & settled
    nxt = np.where(down & ~failed & landed & ~armed, Phase.STOPPED, nxt)
    nxt = np.where(down & ~failed & pilot, Phase.PREEMPTED, nxt)
    nxt = np.where(down & failed, Phase.IDLE, nxt)
    nxt = np.where((phase == Phase.HOLDING) & settled & pilot, Phase.PREEMPTED, nxt)
    return nxt.astype(np.int8), req.astype(np.int8)
