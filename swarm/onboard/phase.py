"""The flight-phase machine of a vehicle, vectorised over K agents (pure, table-driven).

    any phase --start--> STARTING --armed and guided--> RUNNING --not guided or disarmed-->
    any phase --hold---> HOLDING          |                                     PREEMPTED
    any phase --stop---> STOPPED          +--request failed--> IDLE

An operator command always wins and issues its vehicle request; the autopilot's own reports
(armed, in the guided mode) move STARTING on, and the autopilot leaving the guided mode while
RUNNING (a pilot's mode switch, an autopilot failsafe) hands the vehicle over at once: PREEMPTED
sends nothing and never re-enters the guided mode by itself; only a new operator start does.
The shell carries the requests out.
"""

from __future__ import annotations

import numpy as np

from swarm.onboard.inputs import Action, Phase, Request

# NEXT[action][phase] and REQUEST[action] (Action.NONE keeps the phase)
_N = len(Phase)
NEXT = np.array([list(range(_N)),
                 [Phase.STARTING] * _N,
                 [Phase.HOLDING] * _N,
                 [Phase.STOPPED] * _N], dtype=np.int8)
REQUEST = np.array([Request.NONE, Request.ENGAGE, Request.HOLD, Request.STOP], dtype=np.int8)


def on_action(phase: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(next phase, vehicle request, controller reset) for operator actions (K,)."""
    action = np.asarray(action, dtype=np.intp)
    nxt = NEXT[action, np.asarray(phase, dtype=np.intp)]
    return nxt, REQUEST[action], action == Action.START


def on_vehicle(phase: np.ndarray, armed: np.ndarray, guided: np.ndarray,
               failed: np.ndarray) -> np.ndarray:
    """The phase after the autopilot's report: STARTING ends when armed and guided (RUNNING)
    or when the shell could not carry the start out (IDLE)."""
    starting = phase == Phase.STARTING
    nxt = np.where(starting & armed & guided, Phase.RUNNING, phase)
    nxt = np.where((phase == Phase.RUNNING) & ~(armed & guided), Phase.PREEMPTED, nxt)
    return np.where(starting & failed, Phase.IDLE, nxt).astype(np.int8)
